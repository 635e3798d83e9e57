"""The console's main screen: the layout, what it shows, and the operator's keys.

The screen holds what is shown as reactives (the newest telemetry, the core's state, the
selected parameter, the step increments, the session's start values, the message line);
the panels are bound to them (``data_bind``) and redraw themselves. Telemetry, frames, a
silent or exited core and the core's acks arrive as messages (:mod:`console.messages`)
from the app, which owns the link to the core; commands go back through
:meth:`console.app.ConsoleApp.send_command`.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

from rich.text import Text
from textual import on
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical, VerticalScroll
from textual.geometry import Region
from textual.reactive import var
from textual.screen import Screen
from textual.widgets import Footer, Input, RichLog

from console.messages import CommandAnswered, CoreExited, CoreLost, FrameReceived, TelemetryReceived
from console.screens import HelpScreen
from console.widgets.bars import ThrustBars
from console.widgets.panels import (PARAMS, EstimatePanel, LinksPanel, ModeBar, TextPanel,
                                    TuningTable)
from console.widgets.plots import SCALES, ErrorPlots
from console.widgets.sonar import SonarFan
from console.widgets.tuning import SegmentsPanel, step_line
from core.control import GAIN_BOUNDS, SETPOINT_BOUNDS, Gains, Setpoint
from core.validate import parse_number

if TYPE_CHECKING:
    from console.app import ConsoleApp

MESSAGE_STYLES = {True: "green", False: "bold red", None: "grey70"}
ALERT_STYLES = {"alarm": "bold red", "warning": "yellow", "error": "red"}
#: the step test's size for each setpoint (operator units; t adds it, T subtracts it) and hold
STEP_TEST_SIZES = {"x_d": 0.5, "psi_d_deg": 10.0, "z_d": 0.25, "ydot_d": 0.05}
STEP_TEST_HOLD_S = 20.0


def validate(key: str, text: str) -> float:
    """Check an operator entry with the core's own validation (core.control Gains/Setpoint).

    Returns the value; raises ValueError with the core's reason, so a value the console lets
    through is one the core accepts, and a refused one is never sent.
    """
    value = parse_number(key, text)  # the typed text, as a number (core.validate)
    if key in GAIN_BOUNDS:
        return float(getattr(Gains().replace(**{key: value}), key))
    if key in SETPOINT_BOUNDS:
        return float(Setpoint().with_key(key, value).as_dict()[key])
    raise ValueError(f"{key}: unknown setpoint or gain")


class MainScreen(Screen):
    """Sonar fan and thrust (left), estimate, tuning and links (right), plots and alerts.

    Parameters
    ----------
    address : str
        The core's address, shown in the mode bar.
    """

    AUTO_FOCUS = ""  # nothing: keys go to the bindings until the operator opens the entry box
    # wide (>= 160 columns) and tall (>= 36 rows) is the layout's target; .-narrow hides the
    # alerts and narrows the right column, .-short shortens the plots and hides the links
    HORIZONTAL_BREAKPOINTS = [(0, "-narrow"), (120, "-wide")]
    VERTICAL_BREAKPOINTS = [(0, "-short"), (36, "-tall")]
    BINDINGS = [
        # descriptions are the footer's (short: all of them fit 120 columns); the help
        # screen and the palette add the tooltip. STOP is listed here (first in the footer)
        # and is the app's action: the app binds the same key, so it works on every screen.
        Binding("ctrl+x", "app.stop", "STOP", priority=True, id="stop",
                tooltip="thrust to zero, disarms and latches FAILSAFE, whatever has the focus"),
        Binding("question_mark,f1", "help", "Help", id="help", tooltip="every key, with its binding id"),
        Binding("a", "send('arm')", "Arm", id="arm"),
        Binding("d", "send('disarm')", "Disarm", id="disarm"),
        Binding("up,k", "select(-1)", "Previous setpoint/gain", show=False, id="select_prev"),
        Binding("down,j", "select(1)", "Next setpoint/gain", show=False, id="select_next"),
        Binding("plus,equals_sign", "step(1)", "+step", id="step_up",
                tooltip="add the increment to the value the core acked"),
        Binding("minus", "step(-1)", "-step", id="step_down",
                tooltip="subtract the increment from the value the core acked"),
        Binding("left_square_bracket", "scale_step(0.1)", "Step increment /10", show=False, id="step_finer"),
        Binding("right_square_bracket", "scale_step(10)", "Step increment x10", show=False, id="step_coarser"),
        Binding("e,enter", "edit", "Type value", id="edit", tooltip="in the entry box; Enter applies"),
        Binding("escape", "cancel_edit", "Leave the entry box", show=False, id="cancel_edit"),
        Binding("r", "send('revert')", "Revert", id="revert",
                tooltip="setpoints and gains back to the run's start values"),
        Binding("S", "send('save_defaults')", "Save defaults", id="save_defaults",
                tooltip="the current setpoints, gains and detector settings, as the core's defaults"),
        Binding("R", "record", "Record", show=False, id="record",
                tooltip="start or stop the core's MCAP recording (in its --record-dir, named by "
                        "the UTC time); the links panel shows the file and its size"),
        Binding("o", "toggle_fits", "LSQ/Hough", id="toggle_fits",
                tooltip="overlay the least-squares and Hough fits beside RANSAC"),
        Binding("t", "step_test(1)", "Step test", show=False, id="step_test",
                tooltip="step the selected setpoint up by its test size (x_d 0.5 m, psi_d 10 deg, "
                        "z_d 0.25 m, ydot_d 0.05 m/s), hold 20 s, return; SERVOING only"),
        Binding("T", "step_test(-1)", "Step test down", show=False, id="step_test_down",
                tooltip="the same step, downwards"),
        Binding("g", "toggle_segments", "Segments", show=False, id="toggle_segments",
                tooltip="the tuning segments side by side in place of the sonar fan (again: the fan)"),
        Binding("b", "cycle_scale", "Plot scale", show=False, id="plot_scale",
                tooltip="error plots: auto, fixed to the paper's bounds, or the last segment's errors"),
        Binding("q", "app.quit", "Quit", id="quit"),
    ]

    #: the newest telemetry snapshot (None until the first)
    telemetry: var[dict | None] = var(None)
    #: "connecting", "ok" or "lost"
    core_state: var[str] = var("connecting")
    #: index into PARAMS of the parameter the keys act on
    selected: var[int] = var(0, init=False)
    #: each parameter's step increment
    steps: var[dict] = var(dict)
    #: each parameter's value in the session's first telemetry (the 'start' column)
    start_values: var[dict] = var(dict)
    #: the line under the entry box: what became of the last entry or command
    message: var[Text] = var(Text)

    def __init__(self, address: str = "", **kw):
        super().__init__(**kw)
        self.address = address
        self.set_reactive(MainScreen.steps, {p.key: p.step for p in PARAMS})
        self.last_ack: dict | None = None
        self._seen_alerts: set[tuple] = set()
        self._prev_params: dict[str, float] = {}

    app: "ConsoleApp"

    # ------------------------------------------------------------------ layout
    def compose(self) -> ComposeResult:
        yield ModeBar(self.address, id="modebar").data_bind(MainScreen.telemetry, MainScreen.core_state)
        with Horizontal(id="main"):
            with Vertical(id="left"):
                yield SonarFan(id="fan")
                with VerticalScroll(id="segments-box", classes="box"):
                    yield SegmentsPanel(id="segments").data_bind(MainScreen.telemetry)
                yield ThrustBars(id="thrust", classes="box").data_bind(MainScreen.telemetry)
            with VerticalScroll(id="right"):
                yield EstimatePanel(id="estimate", classes="box").data_bind(MainScreen.telemetry)
                with Vertical(id="tuning", classes="box"):
                    yield TuningTable(id="tuning-table").data_bind(
                        MainScreen.telemetry, MainScreen.selected, MainScreen.steps, MainScreen.start_values)
                    yield Input(placeholder=self._placeholder(), id="entry",
                                restrict=r"[0-9eE+\-.a-zA-Z ]*")
                    yield TextPanel(id="tuning-msg").data_bind(text=MainScreen.message)
                yield LinksPanel(id="links", classes="box").data_bind(MainScreen.telemetry)
        with Horizontal(id="bottom"):
            yield ErrorPlots(id="plots")
            yield RichLog(id="alerts", max_lines=500, wrap=True, markup=False, auto_scroll=True)
        yield Footer()

    def on_mount(self) -> None:
        for w in (self.query_one("#right"), self.query_one("#alerts")):
            w.can_focus = False  # they would swallow up/down (the parameter selection)
        self.query_one("#alerts", RichLog).border_title = "alerts"
        self.query_one("#segments-box").border_title = "tuning segments (g: the fan)"
        self.query_one("#segments-box").display = False
        self._plots_title()
        self.query_one("#tuning").border_title = "setpoints & gains"
        self.query_one("#estimate").border_title = "estimate"
        self.query_one("#thrust").border_title = "thrust (tau / tau_max)"
        self.query_one("#links").border_title = "links & loop"
        self.fan, self.plots = self.query_one(SonarFan), self.query_one(ErrorPlots)
        self.alerts = self.query_one("#alerts", RichLog)

    def on_resize(self, event) -> None:
        # compact, every key fits from 120 columns; narrower, the keys run under the palette
        # key, which covers them cleanly only in the regular style (? Help comes second)
        self.query_one(Footer).compact = 120 <= event.size.width < 160

    # ------------------------------------------------------------------ from the core
    @on(FrameReceived)
    def show_frame(self, event: FrameReceived) -> None:
        self.fan.frame = event.frame

    @on(TelemetryReceived)
    def show_telemetry(self, event: TelemetryReceived) -> None:
        tel = event.telemetry
        prev = self.telemetry
        if prev is not None and tel.get("t", 0.0) < prev.get("t", 0.0) - 1e-9:
            self.alert("info", "core time went back: a new core session")
            self.start_values = {}
            self._prev_params = {}
            self.plots.clear()
        if self.core_state == "lost":
            self.alert("info", f"core back at {self.address}")
        params = {p.key: (tel.get(p.table) or {}).get(p.key) for p in PARAMS}
        if not self.start_values:
            self.start_values = dict(params)
        elif self._prev_params:
            changed = [f"{k}={v:.4g}" for k, v in params.items()
                       if v is not None and self._prev_params.get(k) is not None
                       and abs(v - self._prev_params[k]) > 1e-12]
            if changed:
                self.plots.mark(tel.get("t", 0.0), " ".join(changed))
        self._prev_params = params
        for a in tel.get("alerts") or []:
            k = (a.get("t"), a.get("text"))
            if k not in self._seen_alerts:
                self._seen_alerts.add(k)
                self.alert(a.get("level", "info"), a.get("text", ""), a.get("t"))
        tun = tel.get("tuning") or {}
        segs = tun.get("segments") or []
        self.plots.set_view(bounds=tun.get("bounds"),  # "segment" scale: from the segment's settle
                            segment_t=segs[-1]["start_s"] + tun.get("settle_s", 0.0) if segs else None)
        self._watch_step((prev or {}).get("tuning"), tun)
        self.plots.add(tel.get("t", 0.0), tel.get("errors") or {})
        sp = tel.get("setpoint") or {}
        if sp.get("x_d") is not None and sp.get("psi_d_deg") is not None:
            self.fan.wall_d = (sp["x_d"], math.radians(sp["psi_d_deg"]))
        self.core_state = "ok"
        self.telemetry = tel

    @on(CoreLost)
    def show_core_lost(self, event: CoreLost) -> None:
        if self.core_state == "ok":
            self.core_state = "lost"
            self.alert("alarm", f"core lost: no telemetry for {event.silent_s:.1f} s from {self.address}")

    @on(CoreExited)
    def show_core_exited(self, event: CoreExited) -> None:
        self.alert("alarm", f"embedded core exited (code {event.returncode}); log: {event.log}")

    @on(CommandAnswered)
    def show_answer(self, event: CommandAnswered) -> None:
        cmd, ack = event.command, event.ack
        self.last_ack = ack
        op = cmd.get("op")
        if ack.get("ok"):
            if op == "set":
                self.set_message(f"{cmd['key']} = {ack.get('applied')!r} applied by the core", True)
            elif op == "step":
                a = ack.get("applied") or {}
                self.set_message(f"step test: {a.get('key')} {a.get('from'):.4g} -> {a.get('to'):.4g} "
                                 f"for {a.get('hold_s'):g} s", True)
            elif op in ("ident", "ident_stop"):
                a = ack.get("applied") or {}
                text = (f"identification manoeuvre: {a.get('duration_s', 0.0):g} s, "
                        f"{', '.join(a.get('axes') or ())}" if op == "ident" else
                        f"identification stopped after {a.get('elapsed_s') or 0.0:.0f} s")
                self.set_message(text, True)
                self.alert("info", text)
            elif op == "save_defaults":
                self.set_message(f"defaults saved to {(ack.get('applied') or {}).get('path')}", True)
            elif op in ("record", "record_stop"):
                a = ack.get("applied") or {}
                text = (f"recording to {a.get('path')}" if op == "record" else
                        f"recording stopped: {a.get('path')}")
                self.set_message(text, True)
                self.alert("info", text)
            else:
                self.set_message(f"{op}: ok", True)
                if op in ("stop", "arm", "disarm"):
                    self.alert("info", f"{op} acknowledged: {ack.get('applied')}")
        else:
            err = ack.get("error", "refused")
            # the mode bar names the core: the message line leaves its address out (one row
            # at 160x50); the alerts pane keeps the whole text
            short = err.replace(f"core at {self.address}", "core") if self.address else err
            self.set_message(f"refused by core: {err}" if "core at" not in err else short, False)
            self.alert("error", f"{op} failed: {err}")

    # ------------------------------------------------------------------ shown here
    def alert(self, level: str, text: str, t: float | None = None) -> None:
        """Append to the alerts pane (kept for the whole session)."""
        if t is None:
            t = (self.telemetry or {}).get("t")
        stamp = f"{t:8.1f}" if t is not None else "       -"
        self.alerts.write(Text(f"{stamp} {level.upper():<7} {text}", style=ALERT_STYLES.get(level, "grey70")))

    def set_message(self, text: str, ok: bool | None = None) -> None:
        """The message line: what became of an entry or command (``ok``: applied, refused,
        or None for under way or information)."""
        # styled as a span: Textual drops a Text's own whole-text style, so a refusal showed
        # in the default colour instead of bold red
        msg = Text()
        msg.append(text, style=MESSAGE_STYLES[ok])
        self.message = msg

    def stop_sent(self) -> None:
        """Say that STOP went out (the app sends it, from any screen)."""
        self.set_message("STOP sent: thrust to zero, disarming", False)
        self.alert("alarm", "emergency STOP pressed")

    # ------------------------------------------------------------------ operator
    def _param(self):
        return PARAMS[self.selected]

    def _core_value(self, key: str) -> float | None:
        p = next(p for p in PARAMS if p.key == key)
        return ((self.telemetry or {}).get(p.table) or {}).get(key)

    def apply_value(self, key: str, text: str) -> bool:
        """Validate and send ``set key`` (nothing is sent if the value is refused)."""
        try:
            v = validate(key, text)
        except ValueError as e:
            self.set_message(f"refused: {e}; nothing changed", False)
            return False
        self.set_message(f"{key} = {v:g} sent...")
        self.app.send_command({"op": "set", "key": key, "value": v})
        return True

    def action_send(self, op: str) -> None:
        """arm, disarm, revert, save_defaults: commands with no argument."""
        self.app.send_command({"op": op})

    def _placeholder(self) -> str:
        return f"{self._param().key}: Enter applies, Esc leaves"  # fits the narrow column

    def watch_selected(self) -> None:
        self.query_one("#entry", Input).placeholder = self._placeholder()
        self._show_selected()

    def action_select(self, delta: int) -> None:
        self.selected = (self.selected + delta) % len(PARAMS)

    def choose(self, index: int) -> None:
        """Select ``PARAMS[index]`` and open the entry box for it (the palette's 'set key')."""
        self.selected = index
        self.action_edit()

    def _show_selected(self) -> None:
        """Scroll the right column (when it scrolls, on a short screen) to the selected row."""
        right, table = self.query_one("#right"), self.query_one(TuningTable)
        if right.max_scroll_y <= 0 or not table.region:
            return
        y = (table.region.y - right.region.y + int(right.scroll_offset.y)
             + table.row_of(self.selected))
        right.scroll_to_region(Region(0, y, 1, 1), animate=False, immediate=True)

    def action_step(self, sign: int) -> None:
        p = self._param()
        cur = self._core_value(p.key)
        if cur is None:
            self.set_message(f"{p.key}: no value from the core yet", False)
            return
        self.apply_value(p.key, repr(round(cur + sign * self.steps[p.key], 10)))

    def action_scale_step(self, factor: float) -> None:
        k = self._param().key
        self.steps = {**self.steps, k: float(f"{min(max(self.steps[k] * factor, 1e-4), 100.0):.4g}")}

    def action_edit(self) -> None:
        self.query_one("#entry", Input).focus()

    def action_cancel_edit(self) -> None:
        self.query_one("#entry", Input).value = ""
        self.set_focus(None)

    def action_record(self) -> None:
        """Start the core's recording, or stop the one under way (the telemetry's
        ``recorder`` block says which); the core chooses the file."""
        recording = (self.telemetry or {}).get("recorder") is not None
        self.set_message("stopping the recording..." if recording else "starting a recording...")
        self.app.send_command({"op": "record_stop" if recording else "record"})

    def action_toggle_fits(self) -> None:
        self.fan.show_alternatives = on = not self.fan.show_alternatives
        self.set_message(f"least-squares and Hough fits {'shown' if on else 'hidden'}")

    def action_step_test(self, sign: int, key: str | None = None) -> None:
        """A step test of ``key`` (default: the selected setpoint) by ``sign`` times its
        :data:`STEP_TEST_SIZES` size; the core refuses it unless SERVOING."""
        key = key or self._param().key
        if key not in STEP_TEST_SIZES:
            self.set_message(f"step test: {key} is a gain; select a setpoint "
                             f"({', '.join(STEP_TEST_SIZES)})", False)
            return
        size = sign * STEP_TEST_SIZES[key]
        self.set_message(f"step test {key} {size:+g} sent...")
        self.app.send_command({"op": "step", "key": key, "size": size, "hold_s": STEP_TEST_HOLD_S})

    def _watch_step(self, old: dict | None, new: dict) -> None:
        """Say so when a step test ends (done or aborted)."""
        s0, s1 = (old or {}).get("step") or {}, new.get("step") or {}
        if s1.get("state") in ("done", "aborted") and (s0.get("state") != s1.get("state")
                                                       or s0.get("t0") != s1.get("t0")):
            text = step_line(s1)
            self.set_message(text, s1["state"] == "done")
            self.alert("info" if s1["state"] == "done" else "warning", text)

    def action_toggle_segments(self) -> None:
        box = self.query_one("#segments-box")
        box.display = not box.display
        self.fan.display = not box.display

    def action_cycle_scale(self) -> None:
        scale = SCALES[(SCALES.index(self.plots.scale) + 1) % len(SCALES)]
        self.plots.set_view(scale=scale)
        self._plots_title()
        self.set_message(f"error plots: scale {scale}")

    def _plots_title(self) -> None:
        plots = self.query_one(ErrorPlots)
        plots.border_title = f"errors 60 s, {plots.scale} scale, band = paper bounds"

    def action_help(self) -> None:
        self.app.push_screen(HelpScreen(list(self.BINDINGS)))

    @on(Input.Submitted, "#entry")
    def apply_entry(self, event: Input.Submitted) -> None:
        self.apply_value(self._param().key, event.value)
        event.input.value = ""  # refused or sent, the message line says which
        self.set_focus(None)  # keys go back to the bindings (+/-, stop, ...)
