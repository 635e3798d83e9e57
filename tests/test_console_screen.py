"""The operator's screen tells the truth (issue 24): messages and alerts in words and whole,
the alert history, stale data marked as stale, the connect hint, the replay screen's keys,
readouts that follow the mode, and a layout that degrades at 80x24.

Against a REAL core process (``sonarservo core``, as tests/test_console.py) where the point
is about a core: the no-op stop, the acknowledgements, CORE LOST / CORE STARTING (the core
frozen with SIGSTOP), the identification manoeuvre, WALL END. The layout and the history
from the recorded channel traffic of tests/test_console_snapshot.py. Every test waits on
what the screen shows (with a timeout), never on the clock; the snapshot tests hand the
view a clock of their own, so the ages they show are fixed.
"""
from __future__ import annotations

import asyncio
import io
import os
import re
import signal

import pytest
from rich.console import Console

from test_console import (IDENT_LEAD_S, SIZE, Core, _app, _start, _stop, _telemetry, core_heard, core_silent,
                          press, run_async, run_from_palette, until, until_due)
from test_console_snapshot import REPLAY, RecordedTraffic, _rows, _with, load

from console.app import ConsoleApp
from console.main_screen import MainScreen
from console.messages import CoreLost, TelemetryReceived
from console.screens import AlertHistoryScreen, HelpScreen
from console.widgets.bars import IdentPanel
from console.widgets.panels import EstimatePanel, LinksPanel, ModeBar, TuningTable
from core.server import free_port_pair

LABEL = "replay paper-calm seed 1"


def _alert_rows(app) -> list[str]:
    """The alerts pane's rows, as text."""
    return [strip.text.rstrip() for strip in app.query_one("#alerts").lines]


def _alerts(view, level: str | None = None) -> list[str]:
    """The whole text of every alert the view logged (of ``level``)."""
    return [text for _, lv, text in view.alert_log if level is None or lv == level]


def _silent_for(view, s: float) -> bool:
    """The view's own clock says no telemetry came for ``s`` seconds (its ``check_clock``,
    twice a second, acts on it: the stale age, a start-up pause turned CORE LOST)."""
    return view._last_rx is not None and view.clock() - view._last_rx >= s


def _styles(text) -> set[str]:
    return {str(sp.style) for sp in text.spans}


@pytest.fixture(scope="module")
def core(tmp_path_factory):
    """A real core (tests/test_console.py's: paper-calm, armed, the identification manoeuvre's
    lead IDENT_LEAD_S long), shared by this module's live tests."""
    from sim.scenario import PAPER_CALM
    tmp = tmp_path_factory.mktemp("core")
    scenario = tmp / "paper_calm_long_ident_lead.toml"
    # (6 m of water: the default plan's heave, 2.6 m below z_d 0.75, is refused over the 4 m
    # floor, tests/test_ident_floor.py)
    scenario.write_text(PAPER_CALM + f"\n[ident]\nlead_s = {IDENT_LEAD_S}\n\n[world]\ndepth_m = 6.0\n")
    proc, addr = _start(tmp, scenario=str(scenario))
    c = Core(proc, addr)
    try:
        _telemetry(c.probe)
        yield c
    finally:
        c.probe.close()
        _stop(proc)


# ---------------------------------------------------------------------- messages, acks, no-op
@run_async
async def test_arm_and_disarm_are_acknowledged_in_words_and_each_mode_change_is_an_alert(core):
    app = _app(core.address)
    view = app.main_screen.view
    async with app.run_test(size=SIZE) as pilot:
        assert await until(pilot, lambda: view.core_state == "ok", 30)
        await press(pilot, "d")
        assert await until(pilot, lambda: (view.last_ack or {}).get("op") == "disarm")
        assert view.message.plain == "disarmed: thrust zero, DISARMED", view.message.plain
        assert await until(pilot, lambda: "DISARMED: disarmed by operator" in _alerts(view, "info"))
        await press(pilot, "a")
        assert await until(pilot, lambda: (view.last_ack or {}).get("op") == "arm")
        assert view.message.plain == "armed by the core: SEARCHING", view.message.plain
        assert await until(pilot, lambda: "SEARCHING: armed by operator" in _alerts(view, "info"))
        assert await until(pilot, lambda: view.telemetry["mode"] == "SERVOING", 30)
        # the return to SERVOING, which the core raises no alert for, is in the pane too
        assert await until(pilot, lambda: any(a.startswith("SERVOING: ") for a in _alerts(view)))
        assert not [a for a in _alerts(view) if "{" in a or "acknowledged" in a], _alerts(view)
        await app.action_quit()


@run_async
async def test_ident_shows_its_progress_in_place_of_the_wall_errors_and_a_second_stop_is_no_error(core):
    """IDENT: the error plots (meaningless open loop) give way to the manoeuvre's progress
    from the core's telemetry; stopping it brings them back; a Stop identification with none
    under way changes nothing and says "nothing to stop" as information, not as a failure."""
    app = _app(core.address)
    view = app.main_screen.view
    async with app.run_test(size=SIZE) as pilot:
        assert await until(pilot, lambda: view.core_state == "ok", 30)
        if not view.telemetry["armed"]:
            await press(pilot, "a")
        assert await until(pilot, lambda: view.telemetry["mode"] == "SERVOING", 30)
        panel, plots = app.query_one(IdentPanel), app.query_one("#plots")
        assert plots.display and not panel.display
        await run_from_palette(pilot, "Identification", "Identification manoeuvre")
        assert await until(pilot, lambda: view.telemetry["mode"] == "IDENT" and panel.display, 5)
        assert not plots.display
        total = 485 - 5 + IDENT_LEAD_S
        idn = view.telemetry["ident"]
        rows = _rows(panel)
        assert re.match(rf" *\d+ / {total:g} s +\d+ %", rows[0]), rows
        assert idn["step"] == "lead" and rows[1].startswith("now   lead") and "s left" in rows[1]  # (60 s)
        assert "surge" in rows[2] and "yaw" in rows[2] and "open loop" in rows[3], rows
        await run_from_palette(pilot, "Stopid", "Stop identification")
        assert await until(pilot, lambda: (view.last_ack or {}).get("op") == "ident_stop")
        assert await until(pilot, lambda: view.telemetry["mode"] != "IDENT" and plots.display, 5)
        assert not panel.display
        view.last_ack = None
        await run_from_palette(pilot, "Stopid", "Stop identification")   # none under way now
        assert await until(pilot, lambda: (view.last_ack or {}).get("op") == "ident_stop")
        ack = view.last_ack
        assert ack["ok"] and ack["changed"] is False
        assert view.message.plain.startswith("nothing to stop: no identification manoeuvre under way")
        assert "bold red" not in _styles(view.message)
        assert not [r for r in _alert_rows(app) if " ERROR " in r], _alert_rows(app)
        assert any(a.startswith("nothing to stop") for a in _alerts(view, "info"))
        await app.action_quit()


# ---------------------------------------------------------------------- stale data
def _links_ok_green(app) -> bool:
    links = app.query_one(LinksPanel)
    return " ok" in links.text.plain and "green" in _styles(links.text)


@run_async
async def test_core_lost_greys_every_panel_with_its_age_and_the_reconnect_clears_it(core):
    """The core frozen (SIGSTOP): CORE LOST with how long; every panel grey with STALE and the
    age in its title, the links not "ok", no thrust bars, the consistency "unknown"; a
    command meanwhile fails in red. Thawed: live again, the red message gone."""
    app = _app(core.address)
    view = app.main_screen.view
    view.start_grace_s = 0.0   # a loss, not a pause while the core starts
    async with app.run_test(size=SIZE) as pilot:
        assert await until(pilot, lambda: view.core_state == "ok" and _links_ok_green(app), 30)
        assert "consistent" in app.query_one(EstimatePanel).text.plain
        os.kill(core.proc.pid, signal.SIGSTOP)
        try:
            assert await until_due(pilot, lambda: view.core_state == "lost", lambda: core_silent(app))
            assert await until_due(pilot, lambda: view.stale_s is not None and view.stale_s >= 2.0,
                                   lambda: _silent_for(view, 2.0))
            bar = app.query_one(ModeBar).text.plain
            assert bar.startswith(" CORE LOST ") and re.search(r"no telemetry for \d+ s from \S+", bar), bar
            for sel in ("#estimate", "#tuning", "#thrust", "#links"):
                assert re.search(r"STALE \d+ s", app.query_one(sel).border_title), sel
            assert view.has_class("-stale") and app.query_one("#stale-note").display
            for w in (EstimatePanel, TuningTable, LinksPanel):
                text = app.query_one(w).text
                assert _styles(text) <= {"grey42"} and "green" not in str(text.style), w.__name__
            links = app.query_one(LinksPanel).text.plain.splitlines()[1:]
            assert links and not [ln for ln in links if ln.split()[-1:] == ["ok"]], links
            thrust = app.query_one("#thrust").text.plain
            assert "unknown: no telemetry for" in thrust and "\u2588" not in thrust, thrust
            est = app.query_one(EstimatePanel).text.plain
            assert "unknown" in est and "consistent" not in est
            assert any(a.startswith("core lost: no telemetry for") for a in _alerts(view, "alarm"))
            await press(pilot, "d")   # no answer from a frozen core: refused in red
            # the command's COMMAND_TIMEOUT_S wait for an answer from the frozen core, then the message
            assert await until_due(pilot, lambda: "bold red" in _styles(view.message),
                                   lambda: core_silent(app), 400)
        finally:
            os.kill(core.proc.pid, signal.SIGCONT)
        assert await until_due(pilot, lambda: view.core_state == "ok", lambda: core_heard(app))
        assert await until_due(pilot, lambda: _links_ok_green(app), lambda: core_heard(app), 400)
        assert view.stale_s is None and not view.has_class("-stale")
        assert "bold red" not in _styles(view.message) and view.message.plain.startswith("core back at")
        assert not any("STALE" in app.query_one(sel).border_title for sel in ("#estimate", "#links"))
        assert "consistent" in app.query_one(EstimatePanel).text.plain
        assert any(a.startswith("core back at") for a in _alerts(view, "info"))
        await app.action_quit()


@run_async
async def test_a_pause_while_the_core_starts_is_no_alarm_unless_it_lasts(core):
    """A silence soon after the first telemetry (a cold core compiling on its first frames) is
    CORE STARTING, grey, info; a start-up pause that lasts start_lost_s is CORE LOST and an
    alarm after all."""
    app = _app(core.address)
    view = app.main_screen.view
    view.start_grace_s, view.start_lost_s = 1e9, 1e9   # every pause is the start's, none lasts
    async with app.run_test(size=SIZE) as pilot:
        assert await until(pilot, lambda: view.core_state == "ok", 30)
        os.kill(core.proc.pid, signal.SIGSTOP)
        try:
            assert await until_due(pilot, lambda: view.core_state == "starting", lambda: core_silent(app))
            bar = app.query_one(ModeBar).text
            assert bar.plain.startswith(" CORE STARTING ") and "bold red" not in _styles(bar), bar.plain
            assert view.has_class("-stale")
        finally:
            os.kill(core.proc.pid, signal.SIGCONT)
        assert await until_due(pilot, lambda: view.core_state == "ok", lambda: core_heard(app))
        # (the core's own alarms on waking from the freeze aside: a stale link, a failsafe)
        assert not [a for a in _alerts(view, "alarm") if a.startswith("core lost")], _alerts(view, "alarm")
        assert any(a.startswith("core starting: no telemetry") for a in _alerts(view, "info"))
        view.start_lost_s = 2.0
        infos = len(_alerts(view, "info"))
        os.kill(core.proc.pid, signal.SIGSTOP)
        try:
            # CORE STARTING, then CORE LOST at start_lost_s; or CORE LOST at once when the
            # source's first report of the silence already says start_lost_s or more (a loaded
            # host's late poll: LOST_AFTER_S 1.5 s leaves the pause 0.5 s to be reported in)
            assert await until_due(pilot, lambda: view.core_state in ("starting", "lost"),
                                   lambda: core_silent(app))
            assert await until_due(pilot, lambda: view.core_state == "lost",
                                   lambda: _silent_for(view, view.start_lost_s))
            assert app.query_one(ModeBar).text.plain.startswith(" CORE LOST ")
            lost = [a for a in _alerts(view, "alarm") if a.startswith("core lost: no telemetry")]
            assert lost, _alerts(view)
            if not [a for a in _alerts(view, "info")[infos:] if a.startswith("core starting")]:
                assert float(re.search(r"no telemetry for ([\d.]+) s", lost[-1]).group(1)) >= 2.0, lost
        finally:
            os.kill(core.proc.pid, signal.SIGCONT)
        assert await until_due(pilot, lambda: view.core_state == "ok", lambda: core_heard(app))
        assert core.proc.poll() is None   # stopped and continued twice, the core lives (core.lifetime)
        await app.action_quit()


@run_async
async def test_connect_to_a_port_where_nothing_listens_says_what_to_check():
    """--connect to a port with no core: after connect_hint_s of CONNECTING the mode bar names
    the address and what to check (and the alerts pane keeps it whole); the tuning table's
    missing values keep their columns ("--", never "m--")."""
    address = f"tcp://127.0.0.1:{free_port_pair()}"
    app = _app(address)
    view = app.main_screen.view
    view.connect_hint_s = 1.0
    async with app.run_test(size=SIZE) as pilot:
        bar = app.query_one(ModeBar)
        # (a slow first frame may pass connect_hint_s before it: the bar then shows the hint at once)
        assert await until_due(pilot, lambda: "waiting for the core" in bar.text.plain
                               or view.waited_s is not None, lambda: True)
        assert await until_due(pilot, lambda: view.waited_s is not None, lambda: view._start_t is not None
                               and view.clock() - view._start_t >= view.connect_hint_s)
        plain = bar.text.plain
        assert plain.startswith(" CONNECTING  no core answers at " + address), plain
        hint = _alerts(view, "warning")
        assert len(hint) == 1 and f"sonarservo core --listen {address}" in hint[0]
        assert "--authkey-file" in hint[0] and "host and port" in hint[0]
        table = app.query_one(TuningTable).text.plain.splitlines()
        assert table[1].split()[:3] == ["\u25b6", "x_d", "m"] and "--" in table[1]
        assert not [ln for ln in table if re.search(r"\S--", ln)], table
        await app.action_quit()


# ---------------------------------------------------------------------- the alert history
def _recorded_app(size_label: str = LABEL) -> ConsoleApp:
    return ConsoleApp(RecordedTraffic(load(REPLAY), size_label), MainScreen(size_label), poll=False)


async def _fed(pilot) -> None:
    view = pilot.app.main_screen.view
    pilot.app.poll_source()
    assert await until(pilot, lambda: view.telemetry is not None and view.telemetry is view.received
                       and view.fan.frame is not None, 20)   # the newest on the panels
    await pilot.pause()


LONG = ("step test x_d +0.5: ABORTED mode FAILSAFE after 12.3 s of the 20 s hold, the setpoint "
        "returned to 2.5 m; rise 1.23 s overshoot 4.5 % settled -- s; the fix captured at the "
        "wall's end was rejected as an outlier and the estimate kept dead reckoning for 3.1 s")


def test_alert_history_lists_every_alert_whole_and_is_in_help_and_palette():
    async def main():
        app = _recorded_app()
        async with app.run_test(size=(80, 24)) as pilot:
            await _fed(pilot)
            view = app.main_screen.view
            view.alert("warning", LONG)
            await pilot.press("l")
            assert await until(pilot, lambda: isinstance(app.screen, AlertHistoryScreen), 5)
            out = Console(width=80, record=True, file=io.StringIO())
            out.print(app.screen.table)
            lines = out.export_text().splitlines()
            assert max(len(ln.rstrip()) for ln in lines) <= 80
            what = " ".join(ln.split("\u2502")[-1].strip() for ln in lines if ln.count("\u2502") == 2)
            text = " ".join(lines)
            assert " ".join(LONG.split()) in what, what   # whole, wrapped, not cut
            assert "SERVOING: wall acquired" in text   # the console's mode-change alert
            assert f"alert history: {len(view.alert_log)} alerts" in text
            await pilot.press("escape")
            assert await until(pilot, lambda: app.screen is app.main_screen, 5)
            await pilot.press("question_mark")
            assert await until(pilot, lambda: isinstance(app.screen, HelpScreen), 5)
            out = Console(width=160, record=True, file=io.StringIO())
            out.print(app.screen.table)
            assert any(ln.split()[:1] == ["l"] and ln.split()[-1] == "alert_history"
                       for ln in out.export_text().splitlines())
            await pilot.press("escape")
            titles = [t for t, _, _ in app.main_screen.palette_entries()]
            assert titles.count("Alert history") == 1
    asyncio.run(main())


def test_a_long_alert_wraps_in_the_pane_and_is_never_cut():
    async def main():
        app = _recorded_app()
        async with app.run_test(size=(160, 50)) as pilot:
            await _fed(pilot)
            app.main_screen.view.alert("warning", LONG)
            await pilot.pause()
            rows = _alert_rows(app)
            width = app.query_one("#alerts").scrollable_content_region.width
            assert all(len(r) <= width for r in rows)
            joined = " ".join(" ".join(rows).split())
            assert " ".join(LONG.split()) in joined, rows
    asyncio.run(main())


# ---------------------------------------------------------------------- the replay screen
def test_the_replay_screen_names_its_own_keys_in_titles_and_help(tmp_path):
    from helpers import FakeClock
    from test_recording_player import write_recording
    from console.replay_screen import ReplayScreen
    from console.source import RecordingSource, open_player

    path = write_recording(tmp_path / "trial.mcap", seconds=3.0)

    async def main():
        source = RecordingSource(open_player(path, clock=FakeClock()))
        app = ConsoleApp(source, ReplayScreen(source), poll=False, owns_source=True)
        async with app.run_test(size=SIZE) as pilot:
            await pilot.pause()
            assert app.query_one("#segments-box").border_title == "tuning segments (s: the fan)"
            shown = {b.id for _, b, _, _ in app.screen.active_bindings.values() if b.show}
            assert "stop" not in shown and {"replay_pause", "replay_goto", "help"} <= shown
            await pilot.press("question_mark")
            assert await until(pilot, lambda: isinstance(app.screen, HelpScreen), 5)
            help_text = " ".join(w.content.plain for w in app.screen.query("Static")
                                 if hasattr(w.content, "plain"))
            assert "s shows the segments" in help_text and "p cycles their scale" in help_text
            assert "g shows the segments" not in help_text and "b cycles" not in help_text
        live = _recorded_app()
        async with live.run_test(size=SIZE) as pilot:
            await pilot.pause()
            assert live.query_one("#segments-box").border_title == "tuning segments (g: the fan)"
    asyncio.run(main())


# ---------------------------------------------------------------------- WALL END on a real core
SHORT_WALL = ('\n[world]\nkind = "wall"\nlength_m = 10.0\n\n[modes]\nwall_end = "hold"\n')


def test_telemetry_names_the_along_wall_speed_a_mode_holds_and_only_then():
    """ydot_d_in_force is in the telemetry while the mode holds another along-wall speed than
    ydot_d (WALL END), and absent while SERVOING flies ydot_d (the recorded layout)."""
    from core.clock import run_lockstep
    from core.engine import Engine
    from sim.scenario import PAPER_CALM, build, parse_scenario
    text = PAPER_CALM.replace("ydot_d = 0.025", "ydot_d = 0.3") + SHORT_WALL
    simulator, link, cfg = build(parse_scenario(text, "short-wall", "test"), 1)
    eng = Engine(link, cfg)
    assert eng.command({"op": "arm"})["ok"]
    seen = {}
    for _ in range(60):
        run_lockstep(eng, link, 1.0)
        tel = eng.telemetry()
        seen.setdefault(tel["mode"], tel)
        if tel["mode"] == "WALL END":
            break
    link.close()
    assert "ydot_d_in_force" not in seen["SERVOING"]
    we = seen["WALL END"]
    assert abs(we["ydot_d_in_force"] - eng.ydot_d_in_force) < 1e-12
    assert abs(we["ydot_d_in_force"]) < 0.3 and we["setpoint"]["ydot_d"] == 0.3


@run_async
async def test_wall_end_says_the_along_wall_speed_it_holds(tmp_path):
    """A real core on a 10 m wall at 0.3 m/s (4x the wall clock): in WALL END the estimate's
    set column gives the speed the core holds and a line says so; the engine's WALL END alert
    once (the console adds none for a change the core announced)."""
    from sim.scenario import PAPER_CALM
    scenario = tmp_path / "short_wall.toml"
    scenario.write_text(PAPER_CALM.replace("ydot_d = 0.025", "ydot_d = 0.3") + SHORT_WALL)
    from core.server import start_core_process
    proc, address = start_core_process(str(scenario), speed=4.0, arm=True, seed=1,
                                       log_path=tmp_path / "core.log",
                                       extra=["--defaults", str(tmp_path / "defaults.toml")])
    try:
        app = _app(address)
        view = app.main_screen.view
        async with app.run_test(size=SIZE) as pilot:
            assert await until(pilot, lambda: view.core_state == "ok", 120)
            assert await until(pilot, lambda: (view.telemetry or {}).get("mode") == "WALL END"
                               and "ydot_d_in_force" in view.telemetry, 90)
            tel = view.telemetry
            plain = app.query_one(EstimatePanel).text.plain
            held = f"{tel['ydot_d_in_force']:+.3f}"
            assert f"WALL END: ydot_d held at {held} m/s (set +0.300)" in plain, plain
            ydot = next(ln for ln in plain.splitlines() if ln.split()[:1] == ["ydot"])
            assert ydot.split()[3] == f"{tel['ydot_d_in_force']:.3f}", ydot
            alerts = _alerts(view)
            assert sum(a.startswith("WALL END: ") for a in alerts) == 1, alerts   # the core's, once
            await app.action_quit()
    finally:
        _stop(proc)


# ---------------------------------------------------------------------- snapshots
class Clock:
    """A clock the test moves by hand (the view's ages and waits)."""

    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


def _stale_run_before(lost_s: float = 12.0):
    async def run_before(pilot):
        view = pilot.app.main_screen.view
        await _fed(pilot)
        view.start_grace_s = 0.0
        view.clock.t += lost_s
        view.post_message(CoreLost(lost_s))
        assert await until(pilot, lambda: view.stale_s == lost_s, 5)
        await pilot.pause()
    return run_before


def _clocked_app() -> ConsoleApp:
    app = _recorded_app()
    app.main_screen.view.clock = Clock()
    return app


@pytest.mark.parametrize("size", [(160, 50), (80, 24)], ids=lambda s: f"{s[0]}x{s[1]}")
def test_core_lost_screen(snap_compare, size):
    """CORE LOST for 12 s: the panels grey with STALE 12 s, the fan and plots tinted."""
    assert snap_compare(_clocked_app(), terminal_size=size, run_before=_stale_run_before())


def test_connecting_hint_screen_80x24(snap_compare):
    """No core after 6 s: the hint in the mode bar, the panels with no values."""
    app = ConsoleApp(RecordedTraffic(None, "tcp://127.0.0.1:47800"), MainScreen("tcp://127.0.0.1:47800"),
                     poll=False)
    view = app.main_screen.view
    view.clock = Clock()
    view._start_t = view.clock()   # the console started at 1000 s on its clock

    async def run_before(pilot):
        assert await until(pilot, lambda: getattr(view, "alerts", None) is not None, 5)   # mounted
        view.clock.t += 6.0
        view.check_clock()
        assert await until(pilot, lambda: view.waited_s == 6.0, 5)
        await pilot.pause()
    assert snap_compare(app, terminal_size=(80, 24), run_before=run_before)


IDENT = {"active": True, "axis": "surge", "step": "doublet +0.25", "elapsed_s": 123.0, "total_s": 485.0,
         "axes": ["surge", "sway", "heave", "yaw"]}


@pytest.mark.parametrize("size", [(160, 50), (80, 24)], ids=lambda s: f"{s[0]}x{s[1]}")
def test_ident_screen(snap_compare, size):
    """IDENT 123 of 485 s: the progress in the plots' place."""
    async def run_before(pilot):
        view = pilot.app.main_screen.view
        await _fed(pilot)
        tel = _with(view.telemetry, t=view.telemetry["t"] + 0.2, mode="IDENT",
                    mode_reason="identification manoeuvre started by operator", ident=dict(IDENT))
        view.post_message(TelemetryReceived(tel))
        assert await until(pilot, lambda: pilot.app.query_one(IdentPanel).display, 5)
        await pilot.pause()
    assert snap_compare(_clocked_app(), terminal_size=size, run_before=run_before)


def test_alert_history_screen_80x24(snap_compare):
    async def run_before(pilot):
        await _fed(pilot)
        pilot.app.main_screen.view.alert("warning", LONG)
        await pilot.press("l")
        assert await until(pilot, lambda: isinstance(pilot.app.screen, AlertHistoryScreen), 5)
        await pilot.pause()
    assert snap_compare(_clocked_app(), terminal_size=(80, 24), run_before=run_before)


def test_a_reason_too_long_for_the_mode_bar_ends_after_a_whole_word_with_an_ellipsis():
    from console.widgets.panels import cut_at_word
    reason = "wall ends 1.31 m ahead (look-ahead 1.5 m): holding x_d, psi_d, z_d"
    assert cut_at_word(reason, 80) == reason
    assert cut_at_word(reason, 30) == "wall ends 1.31 m ahead\u2026"
    assert cut_at_word(reason, 42) == "wall ends 1.31 m ahead (look-ahead 1.5\u2026"
    assert len(cut_at_word(reason, 30)) <= 30 and cut_at_word(reason, 1) == ""
    assert cut_at_word("identification_manoeuvre_stopped", 12) == "identificat\u2026"   # one long word


def test_every_mode_change_of_a_corner_turn_is_in_the_alerts_pane_once():
    """The real engine turning the tank's corner in lockstep (tests/test_modes.py's run: the
    west wall, 3.5 m before the north one), its telemetry every 0.2 s to the console: CORNER
    in the pane once (the core's alert) and the return to SERVOING (which the core raises no
    alert for) after it."""
    from core.clock import run_lockstep
    from core.engine import Engine
    from sim.scenario import build, parse_scenario
    from test_modes import _corner_ahead
    simulator, link, cfg = build(parse_scenario(_corner_ahead("turn"), "corner", "test"), 1)
    eng = Engine(link, cfg)
    assert eng.command({"op": "arm"})["ok"]
    tels = []
    while eng.t < 60.0 and not (tels and tels[-1]["mode_reason"].startswith("corner turned")):
        run_lockstep(eng, link, 0.2)
        tels.append(eng.telemetry())
    link.close()
    assert [t["mode"] for t in tels].count("CORNER") > 0 and tels[-1]["mode"] == "SERVOING"

    async def main():
        app = ConsoleApp(RecordedTraffic((tels, None), LABEL), MainScreen(LABEL), poll=False)
        async with app.run_test(size=SIZE) as pilot:
            view = app.main_screen.view
            app.poll_source()
            assert await until(pilot, lambda: view.telemetry is tels[-1], 20)
            alerts = _alerts(view)
            corner = [i for i, a in enumerate(alerts) if a.startswith("CORNER: inner corner")]
            back = [i for i, a in enumerate(alerts) if a == "SERVOING: corner turned (1)"]
            assert len(corner) == 1 and len(back) == 1 and corner[0] < back[0], alerts
            assert any(a == "SERVOING: wall acquired" for a in alerts[:corner[0]]), alerts
    asyncio.run(main())


def test_at_80x24_a_long_message_wraps_and_is_scrolled_into_view():
    """At 80x24 a message of several rows (a refusal naming the setpoints) wraps at words
    and the right column shows all of it."""
    async def main():
        app = _recorded_app()
        async with app.run_test(size=(80, 24)) as pilot:
            await _fed(pilot)
            view = app.main_screen.view
            await pilot.press(*["down"] * 4, "t")   # kx selected: a gain, no step test
            text = "step test: kx is a gain; select a setpoint (x_d, psi_d_deg, z_d, ydot_d)"
            assert await until(pilot, lambda: view.message.plain == text, 5)
            view.set_message(text + "; " + text, False)   # three rows in the narrow column
            msg, right = app.query_one("#tuning-msg"), app.query_one("#right")
            assert await until(pilot, lambda: msg.size.height >= 3 and right.region.contains_region(
                msg.region.intersection(right.region)) and msg.region.bottom <= right.region.bottom, 5)
            assert " ".join(" ".join(_rows(msg)).split()) == text + "; " + text
    asyncio.run(main())
