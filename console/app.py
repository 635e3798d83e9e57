"""``sonarservo console``: the Textual operator console.

::

    sonarservo console [--scenario NAME|FILE] [--link LINK.toml] [--connect ADDRESS]
                       [--authkey-file F] [--speed S] [--no-arm] [--seed N]

Without ``--connect`` it first starts an embedded core (``sonarservo core`` in a process of
its own, :func:`core.server.start_core_process`) on the simulator (scenario ``paper-calm``,
paced to the wall clock, ``--speed`` faster; armed unless ``--no-arm``) or on ``--link``
hardware (always disarmed), and only then the Textual app. The app renders telemetry and sends
commands over :mod:`core.channel`; it computes nothing and never touches hardware.
"""
from __future__ import annotations

import argparse
import math
import os
import queue
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from rich.text import Text
from textual.app import App, ComposeResult, SystemCommand
from textual.binding import Binding
from textual.containers import Horizontal, Vertical, VerticalScroll
from textual.geometry import Region
from textual.widgets import Footer, Input, RichLog

from core.channel import ChannelError, CommandTimeout, CoreClient, read_authkey
from core.control import GAIN_BOUNDS, SETPOINT_BOUNDS, Gains, Setpoint
from console.screens import HelpScreen
from console.widgets.bars import ThrustBars
from console.widgets.panels import (PARAMS, EstimatePanel, LinksPanel, ModeBar, TextPanel,
                                    TuningTable)
from console.widgets.plots import ErrorPlots
from console.widgets.sonar import SonarFan

LOST_AFTER_S = 1.5  # no telemetry for this long -> "core lost"
POLL_S = 0.1


def validate(key: str, text: str) -> float:
    """Check an operator entry with the core's own validation (core.control Gains/Setpoint).

    Returns the value; raises ValueError with the core's reason, so a value the console lets
    through is one the core accepts, and a refused one is never sent.
    """
    if key in GAIN_BOUNDS:
        return float(getattr(Gains().replace(**{key: text}), key))
    if key in SETPOINT_BOUNDS:
        return float(Setpoint().with_key(key, text).as_dict()[key])
    raise ValueError(f"{key}: unknown setpoint or gain")


class _CommandThread(threading.Thread):
    """Sends commands one at a time off the UI thread; ``stop`` jumps the queue."""

    def __init__(self, app: "ConsoleApp", client: Any):
        super().__init__(name="console-commands", daemon=True)
        self.app, self.client = app, client
        self.q: queue.PriorityQueue = queue.PriorityQueue()
        self._n = 0
        self._lock = threading.Lock()

    def put(self, cmd: dict) -> None:
        with self._lock:
            self._n += 1
            self.q.put((0 if cmd.get("op") == "stop" else 1, self._n, cmd))

    def run(self) -> None:
        while True:
            _, _, cmd = self.q.get()
            if cmd is None:
                return
            try:
                ack = self.client.command(cmd, timeout_s=1.5)
            except (CommandTimeout, ChannelError) as e:
                ack = {"ok": False, "op": cmd.get("op"), "key": cmd.get("key"), "error": str(e)}
            try:
                self.app.call_from_thread(self.app.on_ack, cmd, ack)
            except RuntimeError:  # app already gone
                return

    def close(self) -> None:
        self.q.put((-1, 0, None))


class _Widgets:
    """References to the console's widgets, taken once after compose."""

    def __init__(self, app: "ConsoleApp"):
        q = app.query_one
        self.modebar, self.estimate = q(ModeBar), q(EstimatePanel)
        self.tuning, self.thrust, self.links = q(TuningTable), q(ThrustBars), q(LinksPanel)
        self.msg = q("#tuning-msg", TextPanel)
        self.fan, self.plots = q(SonarFan), q(ErrorPlots)
        self.alerts = q("#alerts", RichLog)


class ConsoleApp(App):
    """The operator console.

    Parameters
    ----------
    client : CoreClient-like
        ``poll_telemetry()``, ``poll_frame()``, ``telemetry_age()``, ``command(cmd)``.
    address : str
        Shown in the mode bar.
    core_proc : subprocess.Popen or None
        The embedded core, if this console started one (watched, terminated on exit).
    """

    CSS_PATH = "console.tcss"
    TITLE = "sonarservo"
    AUTO_FOCUS = None  # keys go to the app's bindings until the operator opens the entry box
    BINDINGS = [
        # descriptions are the footer's (short: all of them fit 120 columns); the help
        # screen and the palette add the tooltip
        Binding("ctrl+x", "stop", "STOP", priority=True, id="stop",
                tooltip="thrust to zero, disarms and latches FAILSAFE, whatever has the focus"),
        Binding("question_mark,f1", "help", "Help", id="help", tooltip="every key, with its binding id"),
        Binding("a", "arm", "Arm", id="arm"),
        Binding("d", "disarm", "Disarm", id="disarm"),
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
        Binding("r", "revert", "Revert", id="revert", tooltip="setpoints and gains back to the run's start values"),
        Binding("S", "save_defaults", "Save defaults", id="save_defaults",
                tooltip="the current setpoints, gains and detector settings, as the core's defaults"),
        Binding("o", "toggle_fits", "LSQ/Hough", id="toggle_fits",
                tooltip="overlay the least-squares and Hough fits beside RANSAC"),
        Binding("q", "quit", "Quit", id="quit"),
    ]

    def __init__(self, client: Any, address: str = "", core_proc: Any = None,
                 core_log: str | None = None, poll: bool = True, owns_client: bool = False):
        super().__init__()
        self.client = client
        self.owns_client = owns_client
        self.address = address
        self.core_proc = core_proc
        self.core_log = core_log
        self._poll_enabled = poll
        self.telemetry: dict | None = None
        self.core_state = "connecting"  # connecting | ok | lost
        self.selected = 0
        self.steps = {p.key: p.step for p in PARAMS}
        self.start_values: dict[str, float] = {}
        self.last_ack: dict | None = None
        self.message = ""
        self._seen_alerts: set[tuple] = set()
        self._prev_params: dict[str, float] = {}
        self._core_exit_reported = False
        self._cmd = _CommandThread(self, client)
        self._widgets: _Widgets | None = None

    # ------------------------------------------------------------------ layout
    def compose(self) -> ComposeResult:
        yield ModeBar(id="modebar")
        with Horizontal(id="main"):
            with Vertical(id="left"):
                yield SonarFan(id="fan")
                yield ThrustBars(id="thrust", classes="box")
            with VerticalScroll(id="right"):
                yield EstimatePanel(id="estimate", classes="box")
                with Vertical(id="tuning", classes="box"):
                    yield TuningTable(id="tuning-table")
                    yield Input(placeholder=self._placeholder(), id="entry",
                                restrict=r"[0-9eE+\-.a-zA-Z ]*")
                    yield TextPanel(id="tuning-msg")
                yield LinksPanel(id="links", classes="box")
        with Horizontal(id="bottom"):
            yield ErrorPlots(id="plots")
            yield RichLog(id="alerts", max_lines=500, wrap=True, markup=False, auto_scroll=True)
        yield Footer()

    def on_mount(self) -> None:
        for w in (self.query_one("#right"), self.query_one("#alerts")):
            w.can_focus = False  # they would swallow up/down (the parameter selection)
        self.query_one("#alerts", RichLog).border_title = "alerts"
        self.query_one("#plots").border_title = "errors (60 s)"
        self.query_one("#tuning").border_title = "setpoints & gains"
        self.query_one("#estimate").border_title = "estimate"
        self.query_one("#thrust").border_title = "thrust (tau / tau_max)"
        self.query_one("#links").border_title = "links & loop"
        self._cmd.start()
        self._render_all()
        if self._poll_enabled:
            self.set_interval(POLL_S, self.poll_core)

    @property
    def w(self) -> "_Widgets":
        """The main screen's widgets, looked up once (no DOM query per telemetry update)."""
        if self._widgets is None:
            self._widgets = _Widgets(self)
        return self._widgets

    def on_resize(self, event) -> None:
        self.screen.set_class(event.size.width < 120, "-narrow")
        self.screen.set_class(event.size.height < 36, "-short")
        # compact, every key fits from 120 columns; narrower, the keys run under the palette
        # key, which covers them cleanly only in the regular style (? Help comes second)
        self.query_one(Footer).compact = 120 <= event.size.width < 160

    # ------------------------------------------------------------------ telemetry in
    def poll_core(self) -> None:
        """Timer: take the newest telemetry and frame, watch for a lost core."""
        tel = self.client.poll_telemetry()
        frame = self.client.poll_frame()
        if frame is not None:
            self.ingest_frame(frame)
        if tel is not None:
            self.ingest_telemetry(tel)
        elif self.core_state == "ok" and self.client.telemetry_age() > LOST_AFTER_S:
            self.core_state = "lost"
            self.alert("alarm", f"core lost: no telemetry for {LOST_AFTER_S:.1f} s from {self.address}")
            self._render_all()
        if self.core_proc is not None and not self._core_exit_reported and self.core_proc.poll() is not None:
            self._core_exit_reported = True
            self.alert("alarm", f"embedded core exited (code {self.core_proc.returncode}); log: {self.core_log}")

    def ingest_frame(self, frame: Any) -> None:
        self.w.fan.set_frame(frame)

    def ingest_telemetry(self, tel: dict) -> None:
        """Show one telemetry snapshot (also the entry point for replays)."""
        prev = self.telemetry
        if prev is not None and tel.get("t", 0.0) < prev.get("t", 0.0) - 1e-9:
            self.alert("info", "core time went back: a new core session")
            self.start_values = {}
            self._prev_params = {}
            self.w.plots.clear()
        if self.core_state == "lost":
            self.alert("info", f"core back at {self.address}")
        self.core_state = "ok"
        self.telemetry = tel
        params = {p.key: (tel.get(p.table) or {}).get(p.key) for p in PARAMS}
        if not self.start_values:
            self.start_values = dict(params)
        elif self._prev_params:
            changed = [f"{k}={v:.4g}" for k, v in params.items()
                       if v is not None and self._prev_params.get(k) is not None
                       and abs(v - self._prev_params[k]) > 1e-12]
            if changed:
                self.w.plots.mark(tel.get("t", 0.0), " ".join(changed))
        self._prev_params = params
        for a in tel.get("alerts") or []:
            k = (a.get("t"), a.get("text"))
            if k not in self._seen_alerts:
                self._seen_alerts.add(k)
                self.alert(a.get("level", "info"), a.get("text", ""), a.get("t"))
        self.w.plots.add(tel.get("t", 0.0), tel.get("errors") or {})
        sp = tel.get("setpoint") or {}
        if sp.get("x_d") is not None and sp.get("psi_d_deg") is not None:
            self.w.fan.set_setpoint(sp["x_d"], math.radians(sp["psi_d_deg"]))
        self._render_all()

    def _render_all(self) -> None:
        tel, w = self.telemetry, self.w
        w.modebar.show(tel, self.core_state, self.address)
        w.estimate.show(tel)
        w.tuning.show(tel, self.selected, self.steps, self.start_values)
        w.thrust.show(tel)
        w.links.show(tel)
        w.msg.set_text(Text(self.message, style=self._msg_style))

    _msg_style = "grey70"

    def alert(self, level: str, text: str, t: float | None = None) -> None:
        """Append to the alerts pane (kept for the whole session)."""
        if t is None:
            t = (self.telemetry or {}).get("t")
        stamp = f"{t:8.1f}" if t is not None else "       -"
        style = {"alarm": "bold red", "warning": "yellow", "error": "red"}.get(level, "grey70")
        self.w.alerts.write(Text(f"{stamp} {level.upper():<7} {text}", style=style))

    def set_message(self, text: str, ok: bool | None = None) -> None:
        self.message = text
        self._msg_style = "green" if ok else ("bold red" if ok is False else "grey70")
        self.w.msg.set_text(Text(text, style=self._msg_style))

    # ------------------------------------------------------------------ commands out
    def send(self, cmd: dict) -> None:
        self._cmd.put(cmd)

    def on_ack(self, cmd: dict, ack: dict) -> None:
        """A command's answer from the core (UI thread)."""
        self.last_ack = ack
        op = cmd.get("op")
        if ack.get("ok"):
            if op == "set":
                self.set_message(f"{cmd['key']} = {ack.get('applied')!r} applied by the core", True)
            elif op == "save_defaults":
                self.set_message(f"defaults saved to {(ack.get('applied') or {}).get('path')}", True)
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
        self.send({"op": "set", "key": key, "value": v})
        return True

    def action_stop(self) -> None:
        self.send({"op": "stop"})
        self.set_message("STOP sent: thrust to zero, disarming", False)
        self.alert("alarm", "emergency STOP pressed")

    def action_arm(self) -> None:
        self.send({"op": "arm"})

    def action_disarm(self) -> None:
        self.send({"op": "disarm"})

    def action_revert(self) -> None:
        self.send({"op": "revert"})

    def action_save_defaults(self) -> None:
        self.send({"op": "save_defaults"})

    def _placeholder(self) -> str:
        return f"{self._param().key}: Enter applies, Esc leaves"  # fits the narrow column

    def action_select(self, delta: int) -> None:
        self.selected = (self.selected + delta) % len(PARAMS)
        self.query_one("#entry", Input).placeholder = self._placeholder()
        self._render_all()
        self._show_selected()

    def _show_selected(self) -> None:
        """Scroll the right column (when it scrolls, on a short screen) to the selected row."""
        right, table = self.query_one("#right"), self.w.tuning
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
        self.steps[k] = float(f"{min(max(self.steps[k] * factor, 1e-4), 100.0):.4g}")
        self._render_all()

    def action_edit(self) -> None:
        self.query_one("#entry", Input).focus()

    def action_cancel_edit(self) -> None:
        entry = self.query_one("#entry", Input)
        entry.value = ""
        self.set_focus(None)

    def action_toggle_fits(self) -> None:
        on = self.query_one(SonarFan).toggle_alternatives()
        self.set_message(f"least-squares and Hough fits {'shown' if on else 'hidden'}")

    def action_help(self) -> None:
        if not isinstance(self.screen, HelpScreen):
            self.push_screen(HelpScreen(list(self.BINDINGS)))

    def on_input_submitted(self, event: Input.Submitted) -> None:
        if event.input.id == "entry":
            self.apply_value(self._param().key, event.value)
            event.input.value = ""  # refused or sent, the message line says which
            self.set_focus(None)  # keys go back to the app's bindings (+/-, stop, ...)

    def get_system_commands(self, screen):
        yield from super().get_system_commands(screen)
        for b in self.BINDINGS:
            if b.action.startswith(("select", "cancel")):
                continue
            yield SystemCommand(b.description, f"key {b.key}" + (f": {b.tooltip}" if b.tooltip else ""),
                                lambda a=b.action: self.run_action(a))
        for i, p in enumerate(PARAMS):
            def choose(i=i):
                self.selected = i
                self.action_select(0)
                self.action_edit()
            yield SystemCommand(f"set {p.key}", f"type a new {p.key} ({p.unit})", choose)

    async def action_quit(self) -> None:
        self.exit()

    def on_unmount(self) -> None:
        if self._cmd.is_alive():
            self._cmd.close()
            self._cmd.join(timeout=2.0)
        if self.owns_client:
            self.client.close()


# ---------------------------------------------------------------------- entry point
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sonarservo console", description="The operator console.")
    p.add_argument("--scenario", default=None, help="NAME or FILE for the embedded simulator (default paper-calm)")
    p.add_argument("--link", metavar="LINK.toml", help="embedded core on hardware (starts disarmed)")
    p.add_argument("--connect", metavar="ADDRESS", help="attach to a running core (tcp://HOST:PORT)")
    p.add_argument("--authkey-file", metavar="F", help="the core's shared secret (non-loopback cores)")
    p.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second")
    p.add_argument("--seed", type=int, default=None, help="simulator seed")
    p.add_argument("--no-arm", action="store_true", help="do not arm the simulated vehicle at start")
    p.add_argument("--record", metavar="PATH", help="the embedded core records the session (JSON "
                   "lines; `sonarservo export PATH OUT.mcap` for Foxglove)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)

    def fail(msg: str) -> int:
        print(f"sonarservo console: {msg}", file=sys.stderr)
        return 2

    if args.connect and (args.scenario or args.link or args.record):
        return fail("--connect attaches to a running core: no --scenario/--link/--record with it "
                    "(record with `sonarservo core --record`)")
    if args.scenario and args.link:
        return fail("give --scenario or --link, not both")
    if not (0 < args.speed <= 1000) or (args.link and args.speed != 1.0):
        return fail(f"--speed {args.speed}: must be in (0, 1000], and 1 on hardware")
    try:
        key = read_authkey(args.authkey_file) if args.authkey_file else None
    except ChannelError as e:
        return fail(str(e))
    proc = log = None
    if args.connect:
        address = args.connect
    else:
        from core.server import start_core_process
        fd, log = tempfile.mkstemp(prefix="sonarservo-core-", suffix=".log")
        os.close(fd)
        proc, address = start_core_process(args.scenario or "paper-calm", args.link, speed=args.speed,
                                           arm=not args.no_arm and not args.link, seed=args.seed,
                                           log_path=log,
                                           extra=["--record", args.record] if args.record else None)
        # wait (up to 20 s) for the core to say it listens; one that cannot start (bad
        # scenario, link file, defaults) fails here with its message, before any UI
        end = time.monotonic() + 20.0
        while (rc := proc.poll()) is None and time.monotonic() < end:
            if "listening on" in Path(log).read_text(errors="replace"):
                break
            time.sleep(0.05)
        if rc is not None:
            tail = Path(log).read_text(errors="replace").strip().splitlines()[-5:]
            return fail(f"embedded core exited with code {rc}:\n  " + "\n  ".join(tail))
    try:
        client = CoreClient(address, key)
    except ChannelError as e:
        if proc is not None:
            proc.terminate()
        return fail(str(e))
    app = ConsoleApp(client, address, proc, log)
    try:
        app.run()
    finally:
        client.close()
        if proc is not None:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except Exception:
                proc.kill()
    if proc is not None and proc.returncode not in (0, -15, None):
        tail = Path(log).read_text(errors="replace").strip().splitlines()[-5:] if log else []
        if tail:
            print("embedded core log:\n  " + "\n  ".join(tail), file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
