"""The help screen: every key the console binds, generated from the bindings themselves."""
from __future__ import annotations

from rich.table import Table
from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import VerticalScroll
from textual.screen import ModalScreen
from textual.widgets import Static

TUNING_HELP = (
    "Tuning: select a setpoint or gain with up/down (or j/k); +/- step it by the increment "
    "shown, [ and ] divide or multiply the increment by 10; e or Enter types a value in the "
    "entry box (Enter applies, Esc cancels). Values are checked against the core's bounds "
    "before they are sent; the table shows what the core applies, read back from telemetry.\n"
    "Sonar fan: first returns green (inliers) and red (outliers); yellow the accepted fit "
    "(red if rejected), dashed over the wall's visible extent, a magenta tick at each end the "
    "fan sees past; white a second line (another wall) and a magenta diamond at its corner; "
    "cyan the desired wall (x_d, psi_d); the second legend row gives the extent (m along the "
    "wall), the ends seen, the second line's distance and angle and the corner. o adds least "
    "squares (magenta) and Hough (blue) with their x and psi in the legend above the fan.\n"
    "Modes: WALL END, TOO NEAR, LOST WALL and FAILSAFE stand out in the mode bar (bold, "
    "orange to red, the reason in the same colour); LOST WALL counts towards FAILSAFE. The "
    "estimate panel gives the 1-sigma of x and psi and the consistency monitor's state.\n"
    "Tuning session: every setpoint or gain change starts a segment; g shows the segments side "
    "by side in the fan's place (what differs from the first, RMS/max error after 5 s, "
    "settling, overshoot, effort, saturation, fixes rejected). t / T step the selected setpoint "
    "up / down (x_d 0.5 m, psi_d 10 deg, z_d 0.25 m, ydot_d 0.05 m/s), hold 20 s and return; "
    "the core refuses it unless SERVOING or nearer than the standoff. The error plots shade the "
    "paper's bounds; b cycles their scale: auto, the bounds, the last segment.\n"
    "ctrl+p opens the command palette (every action, plus 'set <key>' and 'step test <key>')."
)


def key_label(key: str) -> str:
    """Readable key names: 'ctrl+x' -> 'Ctrl+X', 'question_mark' -> '?'."""
    names = {"question_mark": "?", "plus": "+", "minus": "-", "equals_sign": "=",
             "left_square_bracket": "[", "right_square_bracket": "]", "enter": "Enter",
             "escape": "Esc", "up": "\u2191", "down": "\u2193", "left": "\u2190", "right": "\u2192",
             "space": "Space", "full_stop": ".", "comma": ","}
    out = []
    for k in key.split(","):
        k = k.strip()
        if k in names:
            out.append(names[k])
        elif "+" in k:
            out.append("+".join(p.capitalize() if len(p) > 1 else p.upper() for p in k.split("+")))
        else:
            out.append(k.upper() if k.startswith("f") and k[1:].isdigit() else k)
    return " / ".join(out)


class HelpScreen(ModalScreen[None]):
    """Lists every binding of the app (key, what it does, binding id)."""

    DEFAULT_CSS = """
    HelpScreen { align: center middle; }
    HelpScreen > VerticalScroll { width: 90; max-width: 95%; height: auto; max-height: 90%;
        border: thick $accent; background: $surface; padding: 0 1; }
    """
    BINDINGS = [Binding("escape,q,question_mark,f1", "close_help", "Close help", id="help_close")]

    def __init__(self, bindings: list[Binding]):
        super().__init__()
        self.key_list = bindings

    def compose(self) -> ComposeResult:
        self.table = table = Table(title="sonarservo console keys", expand=True, show_edge=False)
        table.add_column("key", style="bold cyan", no_wrap=True)
        table.add_column("action")
        table.add_column("id", style="grey50")
        for b in self.key_list:
            what = (b.description or b.action) + (f": {b.tooltip}" if b.tooltip else "")
            table.add_row(key_label(b.key), what, b.id or "")
        table.add_row(key_label("escape,q,question_mark,f1"), "close this help", "help_close")
        with VerticalScroll():
            yield Static(table)
            yield Static(Text(TUNING_HELP, style="grey85"))

    def action_close_help(self) -> None:
        self.dismiss(None)
