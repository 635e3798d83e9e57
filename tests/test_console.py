"""The console under Textual's Pilot against a REAL core process (``sonarservo core``).

A core subprocess runs the paper-calm simulator paced to the wall clock, armed; the app talks
to it over the real channel (ZMQ on loopback) through :class:`console.source.LiveSource`. What
the core applies is read back from its telemetry with a second, independent client. The tests
wait on what the screen shows (with a timeout), never on the clock.
"""
from __future__ import annotations

import asyncio
import os
import signal
import time
from pathlib import Path

import pytest

from console.app import ConsoleApp
from console.commands import CommandQueue
from console.main_screen import MainScreen
from console.messages import CommandRequested
from console.screens import HelpScreen
from console.source import LOST_AFTER_S, LiveSource
from console.widgets.panels import PARAMS, ModeBar
from core.channel import CoreClient
from core.server import free_port_pair, start_core_process

SIZE = (160, 50)


def run_async(fn):
    """Run an async Pilot test body on a fresh event loop (no pytest-asyncio needed)."""
    import functools

    @functools.wraps(fn)
    def wrapper(*a, **kw):
        return asyncio.run(fn(*a, **kw))
    return wrapper
KX = [p.key for p in PARAMS].index("kx")


#: the identification manoeuvre's lead (zero thrust) on the shared core: long enough that the
#: palette's stop comes while it is still in its lead, however loaded the machine (the
#: default 5 s lead runs into surge doublets that bring the wall within 1.5 m in ~7 s more)
IDENT_LEAD_S = 60.0


def _start(tmp_path, address=None, name="core", scenario="paper-calm"):
    proc, addr = start_core_process(scenario, address=address, speed=1.0, arm=True, seed=3,
                                    log_path=tmp_path / f"{name}.log",
                                    extra=["--defaults", str(tmp_path / "defaults.toml"),
                                           "--record-dir", str(tmp_path / "recordings")])
    return proc, addr


def _stop(proc):
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except Exception:
        proc.kill()
        proc.wait()


def _telemetry(client, timeout=120.0):
    """The first telemetry once the core has accepted a fix. On a fresh checkout (no numba
    cache: CI's clone) the core compiles the simulator and the detector as it starts; a
    command sent while it does is answered after the console's 1.5 s timeout, and the first
    test failed with 'no answer from core ... to set'."""
    end = time.monotonic() + timeout
    tel = None
    while time.monotonic() < end:
        tel = client.poll_telemetry() or tel
        if tel is not None and tel.get("fixes_accepted", 0) >= 1:
            return tel
        time.sleep(0.05)
    raise AssertionError("no telemetry from the core")


class Core:
    def __init__(self, proc, address):
        self.proc, self.address = proc, address
        self.probe = CoreClient(address)

    def telemetry(self, fresh_after: float | None = None, timeout: float = 10.0) -> dict:
        """Newest telemetry (waiting for one newer than core time ``fresh_after``)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            tel = self.probe.poll_telemetry()
            if tel is not None and (fresh_after is None or tel["t"] > fresh_after):
                return tel
            time.sleep(0.05)
        raise AssertionError("no fresh telemetry from the core")


@pytest.fixture(scope="module")
def core(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("core")
    from sim.scenario import PAPER_CALM
    scenario = tmp / "paper_calm_long_ident_lead.toml"
    # (6 m of water: the default plan's heave, 2.6 m below z_d 0.75, is refused over the 4 m
    # floor, tests/test_ident_floor.py)
    scenario.write_text(PAPER_CALM + f"\n[ident]\nlead_s = {IDENT_LEAD_S}\n\n[world]\ndepth_m = 6.0\n")
    proc, addr = _start(tmp, scenario=str(scenario))
    c = Core(proc, addr)
    c.record_dir = tmp / "recordings"
    try:
        _telemetry(c.probe)
        yield c
    finally:
        c.probe.close()
        _stop(proc)


async def press(pilot, *keys):
    """Press ``keys`` one at a time, as the operator would (Pilot.press)."""
    for k in keys:
        await pilot.press(k)


async def type_value(pilot, text, submit=True):
    """Open the entry box with 'e', type ``text`` and (by default) press Enter."""
    app = pilot.app
    entry = app.query_one("#entry")
    await press(pilot, "e")
    assert await until(pilot, lambda: app.focused is entry, 30), "'e' did not open the entry box"
    await press(pilot, *text)
    assert await until(pilot, lambda: entry.value == text, 30), f"typed {entry.value!r}, not {text!r}"
    if submit:
        await press(pilot, "enter")
        assert await until(pilot, lambda: app.focused is None, 30), "Enter did not leave the entry box"


async def until(pilot, pred, timeout=30.0):
    """Pause the app until ``pred()`` is true (True), or False after ``timeout`` s: generous,
    since the wait ends as soon as it is true (under load 20 an 8 s wait for a re-arm failed once)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        await pilot.pause(0.05)
    return False


async def until_due(pilot, pred, due, turns: int = 100) -> bool:
    """Pause the app until ``pred()`` is true (True), or False once ``due()`` (the app's own
    state says ``pred`` must follow: e.g. the silence its source measures is past the
    threshold the console acts on) has held for ``turns`` turns of the Pilot's pause loop
    without it (each turn lets the app handle its pending messages and timers). No window on
    the wall clock: under load the turns come as slowly as the app runs, so a loaded host
    cannot fail the wait while the app keeps up (the 10 s and 5 s windows of CORE STARTING,
    CORE LOST and the connect hint failed at load 15); a ``due`` that never comes is ended
    by pytest's timeout."""
    held = 0
    while not pred():
        if due():
            held += 1
            if held > turns:
                return False
        await pilot.pause(0.05)
    return True


def core_silent(app) -> bool:
    """The live source's own reason to report the core lost: its client heard no telemetry
    for :data:`console.source.LOST_AFTER_S` (a CoreLost message follows at its next poll)."""
    return app.source.client.telemetry_age() > LOST_AFTER_S


def core_heard(app) -> bool:
    """The live source's client heard telemetry within :data:`console.source.LOST_AFTER_S`
    (the view shows the core back at its next poll)."""
    return app.source.client.telemetry_age() < LOST_AFTER_S


def _app(address):
    return ConsoleApp(LiveSource(CoreClient(address), address), owns_source=True)


async def open_palette(pilot, query: str = ""):
    """Ctrl+P, then ``query`` typed into the palette; returns its list of commands."""
    from textual.command import CommandList, CommandPalette
    await pilot.press("ctrl+p")
    assert await until(pilot, lambda: isinstance(pilot.app.screen, CommandPalette), 30), "no palette"
    if query:
        await pilot.press(*query)
    return pilot.app.screen.query_one(CommandList)


def palette_titles(commands) -> list[str]:
    """What the palette lists, top first."""
    return [commands.get_option_at_index(i).hit.text for i in range(commands.option_count)]


async def run_from_palette(pilot, query: str, title: str) -> None:
    """Open the palette, type ``query``, and run the entry ``title`` (the top hit) with Enter."""
    commands = await open_palette(pilot, query)
    assert await until(pilot, lambda: commands.option_count and palette_titles(commands)[0] == title, 30), \
        palette_titles(commands)
    await pilot.press("enter")
    assert await until(pilot, lambda: pilot.app.screen is pilot.app.main_screen, 30), "the palette stayed open"


async def _select(pilot, main, index):
    for _ in range(len(PARAMS)):
        if main.selected == index:
            return
        await press(pilot, "down")
    assert main.selected == index, "down arrow does not move the parameter selection"


@run_async
async def test_gain_typed_in_ui_is_the_gain_the_core_applies(core):
    app = _app(core.address)
    main = app.main_screen.view
    async with app.run_test(size=SIZE) as pilot:
        assert await until(pilot, lambda: main.core_state == "ok")
        await _select(pilot, main, KX)
        await type_value(pilot, "0.93")
        assert await until(pilot, lambda: (main.telemetry or {}).get("gains", {}).get("kx") == 0.93)
        assert main.last_ack == {"ok": True, "op": "set", "key": "kx", "applied": 0.93}
        assert core.telemetry(fresh_after=main.telemetry["t"])["gains"]["kx"] == 0.93
        # step keys: + adds the increment shown (0.05) to the acked value
        await press(pilot, "plus")
        assert await until(pilot, lambda: main.telemetry["gains"]["kx"] == pytest.approx(0.98))
        assert core.telemetry(fresh_after=main.telemetry["t"])["gains"]["kx"] == pytest.approx(0.98)
        # the change is marked on the error plots
        assert any("kx=0.98" in lab for _, lab in app.query_one("#plots").marks)
        # revert: back to the run's starting values
        await press(pilot, "r")
        assert await until(pilot, lambda: main.telemetry["gains"]["kx"] == 0.7)
        assert core.telemetry(fresh_after=main.telemetry["t"])["gains"]["kx"] == 0.7
        await app.action_quit()


@run_async
async def test_invalid_entries_refused_with_reason_and_nothing_applied(core):
    app = _app(core.address)
    main = app.main_screen.view
    async with app.run_test(size=SIZE) as pilot:
        assert await until(pilot, lambda: main.core_state == "ok")
        before = core.telemetry()
        await _select(pilot, main, KX)
        await type_value(pilot, "abc")
        assert "kx: 'abc' is not a number" in main.message.plain and "nothing changed" in main.message.plain
        await type_value(pilot, "7")  # bounds of kx are (0, 5]
        assert "kx: 7 is out of bounds [0.01, 5]" in main.message.plain
        await type_value(pilot, "-0.1")
        assert "out of bounds" in main.message.plain
        await _select(pilot, main, 0)  # x_d in [0.5, 30] m
        await type_value(pilot, "0.2")
        assert "x_d: 0.2 is out of bounds [0.5, 30] m" in main.message.plain
        assert main.last_ack is None
        # nothing was sent: a command asked for now goes out behind anything the entries had
        # queued, in order, and the core (which refuses the same values) would have said
        # "set failed" for each; it is the only command the alerts pane names
        app.main_screen.post_message(CommandRequested({"op": "record_stop"}))
        assert await until(pilot, lambda: (main.last_ack or {}).get("op") == "record_stop")
        assert main.last_ack["error"] == "not recording"
        assert await until(pilot, lambda: _failed_ops(app) == ["record_stop"], 30), _failed_ops(app)
        after = core.telemetry(fresh_after=before["t"])
        assert after["gains"] == before["gains"] and after["setpoint"] == before["setpoint"]
        await app.action_quit()


@run_async
async def test_stop_key_zeros_thrust_while_typing_in_the_entry_box(core):
    app = _app(core.address)
    main = app.main_screen.view
    async with app.run_test(size=SIZE) as pilot:
        assert await until(pilot, lambda: main.core_state == "ok")
        if not main.telemetry["armed"]:
            await press(pilot, "a")
        assert await until(pilot, lambda: main.telemetry["armed"]
                            and any(abs(v) > 1e-3 for v in main.telemetry["tau"]))
        await type_value(pilot, "1.2", submit=False)
        entry = app.query_one("#entry")
        assert app.focused is entry and entry.value == "1.2"
        t_press = main.telemetry["t"]
        await press(pilot, "ctrl+x")
        assert entry.value == "1.2"  # the key went to the stop action, not into the box
        assert await until(pilot, lambda: main.telemetry["t"] > t_press and not main.telemetry["armed"], 30)
        tel = core.telemetry(fresh_after=t_press)
        assert tel["tau"] == [0.0, 0.0, 0.0, 0.0] and tel["armed"] is False
        assert tel["mode"] == "FAILSAFE" and tel["mode_reason"] == "stop command"
        # re-arm from the keyboard for the other tests (Esc leaves the box first)
        await press(pilot, "escape", "a")
        assert await until(pilot, lambda: main.telemetry["armed"] is True)
        await app.action_quit()


@run_async
async def test_help_screen_lists_every_binding(core):
    app = _app(core.address)
    main = app.main_screen.view
    async with app.run_test(size=SIZE) as pilot:
        await press(pilot, "question_mark")
        assert isinstance(app.screen, HelpScreen)
        from rich.console import Console
        con = Console(width=120, record=True, file=open(os.devnull, "w"))
        con.print(app.screen.table)
        text = con.export_text()
        for b in MainScreen.BINDINGS:  # every key, what it does, and its id
            line = next((ln for ln in text.splitlines() if ln.rstrip().endswith(f" {b.id}")), None)  # id column
            assert line is not None, b.id
            assert b.description in line
        await press(pilot, "ctrl+x")  # the stop key works on the help screen too
        assert await until(pilot, lambda: main.last_ack is not None and main.last_ack["op"] == "stop")
        await press(pilot, "escape")
        assert not isinstance(app.screen, HelpScreen)
        await press(pilot, "a")
        assert await until(pilot, lambda: main.telemetry and main.telemetry["armed"] is True)
        await app.action_quit()


@run_async
async def test_palette_lists_the_console_entries_only_and_quit_once():
    """Ctrl+P lists every console entry (each key but the selection, set <key>, the step
    tests, the identification manoeuvre) and none of Textual's own (no second Quit)."""
    address = f"tcp://127.0.0.1:{free_port_pair()}"  # no core needed: nothing is sent
    app = _app(address)
    async with app.run_test(size=SIZE) as pilot:
        want = [title for title, _, _ in app.main_screen.palette_entries()]
        commands = await open_palette(pilot)
        await app.workers.wait_for_complete()  # the palette's search (the only worker: no command sent)
        await pilot.pause()
        titles = palette_titles(commands)
        assert sorted(titles) == sorted(want) and len(titles) == 19 + 5 + len(PARAMS) + 8 + 2  # 5: the sonar picture keys
        assert titles.count("Quit") == 1 and not {"Theme", "Keys", "Screenshot", "Maximize"} & set(titles)
        for entry in ("STOP", "Arm", "Record", "set kx", "step test x_d +0.5", "step test ydot_d -0.05",
                      "Identification manoeuvre", "Stop identification", "Alert history"):
            assert entry in titles, entry
        await pilot.press("escape")
        await app.action_quit()


def _tuning(tel) -> dict:
    return (tel or {}).get("tuning") or {}


@run_async
async def test_tuning_panel_shows_the_segment_a_gain_change_starts(core):
    from console.widgets.tuning import SegmentsPanel
    app = _app(core.address)
    main = app.main_screen.view
    async with app.run_test(size=SIZE) as pilot:
        assert await until(pilot, lambda: main.core_state == "ok")
        await _select(pilot, main, KX)
        await type_value(pilot, "0.85")
        assert await until(pilot, lambda: any(r["changes"].get("kx") == 0.85 and r["open"]
                                               for r in _tuning(main.telemetry).get("segments", [])))
        await press(pilot, "g")  # the segments take the fan's place
        box, panel = app.query_one("#segments-box"), app.query_one(SegmentsPanel)
        assert box.display and not app.query_one("#fan").display
        assert await until(pilot, lambda: "kx=0.85" in panel.text.plain)
        rows = panel.text.plain.split("\n")
        kx_row = next(r for r in rows if r.split()[:1] == ["kx"])
        assert kx_row.split()[-1] == "0.85"  # the open segment, on the right
        seg = _tuning(core.telemetry(fresh_after=main.telemetry["t"]))["segments"][-1]
        assert seg["changes"]["kx"] == 0.85 and seg["cause"].endswith("kx=0.85")
        await press(pilot, "g", "r")  # the fan back; gains back to the start values
        assert await until(pilot, lambda: main.telemetry["gains"]["kx"] == 0.7)
        assert app.query_one("#fan").display and not box.display
        await app.action_quit()


@run_async
async def test_step_key_starts_a_step_test_on_the_core(core):
    app = _app(core.address)
    main = app.main_screen.view
    async with app.run_test(size=SIZE) as pilot:
        assert await until(pilot, lambda: main.core_state == "ok")
        if not main.telemetry["armed"]:
            await press(pilot, "a")
        assert await until(pilot, lambda: main.telemetry["mode"] == "SERVOING", 30)
        await _select(pilot, main, KX)
        await press(pilot, "t")  # a gain selected: nothing sent
        assert "kx is a gain; select a setpoint" in main.message.plain
        await _select(pilot, main, 0)  # x_d
        await press(pilot, "t")
        assert await until(pilot, lambda: (main.last_ack or {}).get("op") == "step")
        assert main.last_ack == {"ok": True, "op": "step", "applied": {
            "key": "x_d", "from": 2.5, "to": 3.0, "hold_s": 20.0}}
        tel = core.telemetry(fresh_after=main.telemetry["t"])
        assert tel["setpoint"]["x_d"] == 3.0 and _tuning(tel)["step"]["state"] in ("applied", "holding")
        assert "step test: x_d 2.5 -> 3 for 20 s" in main.message.plain
        # STOP aborts it: the core returns x_d, and the console says so
        await press(pilot, "ctrl+x")
        assert await until(pilot, lambda: _tuning(main.telemetry)["step"].get("state") == "aborted")
        assert await until(pilot, lambda: main.telemetry["setpoint"]["x_d"] == 2.5)
        # said in the alerts pane; the message line says it too unless STOP's ack came after the
        # telemetry that ended the step (it then says "STOP done": the two race on the channel)
        assert await until(pilot, lambda: any("ABORTED mode FAILSAFE" in text for _, level, text in main.alert_log
                                              if level == "warning")), main.alert_log[-5:]
        await press(pilot, "a")
        assert await until(pilot, lambda: main.telemetry["armed"] is True)
        await app.action_quit()


@run_async
async def test_palette_flies_and_stops_the_identification_manoeuvre(core):
    from console.widgets.panels import IDENT_PROGRESS_STYLE, MODE_STYLES, ModeBar
    app = _app(core.address)
    main = app.main_screen.view
    async with app.run_test(size=SIZE) as pilot:
        assert await until(pilot, lambda: main.core_state == "ok")
        if not main.telemetry["armed"]:
            await press(pilot, "a")
        assert await until(pilot, lambda: main.telemetry["mode"] == "SERVOING", 30)
        await run_from_palette(pilot, "Identification", "Identification manoeuvre")
        assert await until(pilot, lambda: (main.last_ack or {}).get("op") == "ident")
        total = f"{485 - 5 + IDENT_LEAD_S:g} s"  # the default plan's 485 s, with the longer lead
        assert main.last_ack["ok"] and f"identification manoeuvre: {total}" in main.message.plain
        bar = app.query_one(ModeBar)
        assert await until(pilot, lambda: bar.text.plain.startswith(" IDENT  lead "), 30), bar.text.plain
        spans = {bar.text.plain[sp.start:sp.end].strip(): str(sp.style) for sp in bar.text.spans}
        assert spans["IDENT"] == MODE_STYLES["IDENT"]
        assert any(k.startswith("lead ") and k.endswith(f"/{total}") and v == IDENT_PROGRESS_STYLE
                   for k, v in spans.items()), spans
        await run_from_palette(pilot, "Stopid", "Stop identification")  # (still in its lead: zero thrust)
        assert await until(pilot, lambda: (main.last_ack or {}).get("op") == "ident_stop")
        assert main.last_ack["ok"] and "identification stopped after" in main.message.plain, main.last_ack
        assert await until(pilot, lambda: main.telemetry["mode"] == "SERVOING", 30)
        assert main.telemetry["ident"]["reason"] == "identification stopped by operator"
        await app.action_quit()


@run_async
async def test_core_lost_is_shown_and_a_restarted_core_is_picked_up(tmp_path):
    address = f"tcp://127.0.0.1:{free_port_pair()}"
    proc, _ = _start(tmp_path, address, "first")
    app = _app(address)
    main = app.main_screen.view
    main.start_grace_s = 0.0  # a loss, not a pause while the core starts (tests/test_console_screen.py)
    try:
        async with app.run_test(size=SIZE) as pilot:
            assert await until(pilot, lambda: main.core_state == "ok", 120)  # may JIT-compile
            await asyncio.get_running_loop().run_in_executor(None, _stop, proc)
            assert await until_due(pilot, lambda: main.core_state == "lost", lambda: core_silent(app))
            assert "CORE LOST" in app.query_one(ModeBar).text.plain
            proc, _ = _start(tmp_path, address, "second")
            assert await until_due(pilot, lambda: main.core_state == "ok", lambda: core_heard(app))
            assert "CORE LOST" not in app.query_one(ModeBar).text.plain
            # commands reach the new core too
            await press(pilot, "d")
            assert await until(pilot, lambda: main.last_ack is not None and main.last_ack.get("op") == "disarm"
                                and main.last_ack["ok"], 30)
            await app.action_quit()
    finally:
        _stop(proc)


def test_stop_goes_out_before_commands_already_queued():
    q = CommandQueue()
    q.put({"op": "set", "key": "kx", "value": 0.9})
    q.put({"op": "arm"})
    q.put({"op": "stop"})
    q.put({"op": "revert"})
    assert [q.get(0)["op"] for _ in range(4)] == ["stop", "set", "arm", "revert"]
    assert q.get(0) is None and not q.closed  # empty, still open
    q.close()
    assert q.closed and q.get(0) is None and q.get(0) is None


def _failed_ops(app) -> list[str]:
    """The ops the alerts pane says failed, in the order their answers came back."""
    rows = [strip.text.split() for strip in app.query_one("#alerts").lines]
    return [r[2] for r in rows if len(r) > 3 and r[1] == "ERROR" and r[3] == "failed:"]


@run_async
async def test_stop_jumps_commands_queued_behind_a_frozen_core(tmp_path):
    """With the core frozen (SIGSTOP) each command waits out its ack timeout; a STOP pressed
    after 'revert' is sent before it (the worker sends one at a time, in queue order)."""
    address = f"tcp://127.0.0.1:{free_port_pair()}"
    proc, _ = _start(tmp_path, address, "frozen")
    app = _app(address)
    main = app.main_screen.view
    try:
        async with app.run_test(size=SIZE) as pilot:
            assert await until(pilot, lambda: main.core_state == "ok", 120)  # may JIT-compile
            os.kill(proc.pid, signal.SIGSTOP)
            try:
                await press(pilot, "d", "r", "ctrl+x")
                assert await until(pilot, lambda: len(_failed_ops(app)) == 3, 30), _failed_ops(app)
            finally:
                os.kill(proc.pid, signal.SIGCONT)
            failed = _failed_ops(app)
            assert sorted(failed) == ["disarm", "revert", "stop"]
            assert failed.index("stop") < failed.index("revert"), failed
            await app.action_quit()
    finally:
        _stop(proc)


@run_async
async def test_a_start_inside_the_standoff_shows_too_near_until_the_operator_sets_x_d(tmp_path):
    """A core whose vehicle starts 0.6 m from the wall with x_d at the 1 m standoff (so it stays
    TOO NEAR: it leaves at 1.2 m): the mode bar shows TOO NEAR with the core's reason, bold on
    orange (a mode to act on), the alerts pane the core's alert; the estimate panel's 1-sigma
    is the core's own var_x. The operator types x_d 2.5: backed off, SERVOING."""
    import math

    from console.widgets.panels import ACT_MODES, MODE_STYLES, EstimatePanel
    from sim.scenario import PAPER_CALM
    scenario = tmp_path / "too_near.toml"
    scenario.write_text(PAPER_CALM.replace("x = 4.0", "x = 0.6").replace("psi_deg = 25.0", "psi_deg = 0.0")
                        .replace("x_d = 2.5", "x_d = 1.0"))
    proc, addr = start_core_process(str(scenario), speed=2.0, arm=True, seed=1, log_path=tmp_path / "core.log")
    app = _app(addr)
    main = app.main_screen.view
    try:
        async with app.run_test(size=SIZE) as pilot:
            bar = app.query_one(ModeBar)
            assert await until(pilot, lambda: bar.text.plain.startswith(" TOO NEAR "), 120), bar.text.plain
            tel, plain = main.telemetry, bar.text.plain
            assert plain.startswith(" TOO NEAR ") and tel["mode_reason"][:30] in plain
            spans = {plain[s.start:s.end].strip(): str(s.style) for s in bar.text.spans}
            assert spans["TOO NEAR"] == MODE_STYLES["TOO NEAR"]
            assert spans[tel["mode_reason"]] == ACT_MODES["TOO NEAR"]
            alerts = app.query_one("#alerts")
            assert await until(pilot, lambda: any("WARNING TOO NEAR: " in ln.text for ln in alerts.lines), 30)
            e = main.telemetry["estimate"]
            assert f"1\u03c3 {100 * math.sqrt(e['var_x']):.1f} cm" in app.query_one(EstimatePanel).text.plain
            assert main.selected == 0 and PARAMS[0].key == "x_d"
            await type_value(pilot, "2.5")
            assert await until(pilot, lambda: bar.text.plain.startswith(" SERVOING  backed off to "), 60), \
                bar.text.plain
            await app.action_quit()
    finally:
        _stop(proc)


def _closed_recording(path):
    """The official (seeking) reader's summary once the core has closed the file, else None."""
    from mcap.reader import make_reader
    try:
        with open(path, "rb") as fh:
            return make_reader(fh).get_summary()
    except Exception:  # still being written: no footer yet
        return None


@run_async
async def test_record_key_starts_a_recording_the_mcap_reader_opens_and_stops_it(core):
    from mcap.reader import make_reader
    from core.recording.reader import message_value
    from console.widgets.panels import LinksPanel
    app = _app(core.address)
    main = app.main_screen.view
    async with app.run_test(size=SIZE) as pilot:
        assert await until(pilot, lambda: main.core_state == "ok")
        assert main.telemetry["recorder"] is None
        await press(pilot, "R")
        assert await until(pilot, lambda: (main.last_ack or {}).get("op") == "record")
        assert main.last_ack["ok"], main.last_ack
        path = Path(main.last_ack["applied"]["path"])
        assert path.parent == core.record_dir.resolve() and path.suffix == ".mcap"
        assert f"recording to {path}" in main.message.plain
        # the core's telemetry names the file and its size; the links panel shows them
        # (the writer flushes its chunks within 0.5 s, so the size on disk follows the frames)
        assert await until(pilot, lambda: ((main.telemetry or {}).get("recorder") or {}).get("frames", 0) >= 2
                            and main.telemetry["recorder"].get("bytes", 0) > 0, 20)
        rec = main.telemetry["recorder"]
        assert rec["path"] == str(path) and rec["bytes"] > 0 and rec["dropped"] == 0
        links = app.query_one(LinksPanel).text.plain
        assert f"REC {path.name} {rec['bytes'] / 1e6:.1f} MB  0 dropped" in links
        await press(pilot, "R")
        assert await until(pilot, lambda: (main.last_ack or {}).get("op") == "record_stop")
        assert main.last_ack["ok"] and main.last_ack["applied"]["path"] == str(path)
        assert await until(pilot, lambda: main.telemetry["recorder"] is None)
        assert "REC " not in app.query_one(LinksPanel).text.plain
        summary = None

        def closed():
            nonlocal summary
            summary = _closed_recording(path)
            return summary is not None
        assert await until(pilot, closed, 30), "the core did not finish the file"
        await app.action_quit()
    with open(path, "rb") as fh:
        msgs = [(ch.topic, message_value(sch.name, ch.message_encoding, m.data))   # (JSON, or CDR: the tick...)
                for sch, ch, m in make_reader(fh).iter_messages()]
    topics = {t for t, _ in msgs}
    assert {"/sonarservo/config", "/sonarservo/tick", "/sonarservo/in/sonar", "/sonarservo/fix"} <= topics
    assert summary.statistics.message_count == len(msgs)
    ops = [d["command"]["op"] for t, d in msgs if t == "/sonarservo/journal/command"]
    assert ops[0] == "record" and ops[-1] == "record_stop"


def test_a_console_cannot_make_the_core_record_outside_its_folder(core, tmp_path):
    for bad in (str(tmp_path / "x.mcap"), "../x.mcap", ".hidden.mcap", "x.txt", 7):
        ack = core.probe.command({"op": "record", "path": bad}, timeout_s=5)
        assert not ack["ok"] and ack["error"].startswith(f"path: the core records only into {core.record_dir}")
    assert not list(tmp_path.iterdir()) and not (core.record_dir.parent / "x.mcap").exists()
    assert core.probe.command({"op": "record_stop"}, timeout_s=5) == {
        "ok": False, "op": "record_stop", "error": "not recording"}


def test_links_panel_counts_the_depth_samples_the_fusion_refused():
    from console.widgets.panels import LinksPanel
    panel = LinksPanel()
    links = {"depth": {"rate_hz": 10.0, "age_s": 0.05, "decode_errors": 0},
             "dvl": {"rate_hz": 5.0, "age_s": 0.1, "decode_errors": 0}}
    panel.set_reactive(LinksPanel.telemetry, {"links": links, "depth_refused": 7})
    rows = panel.make_text().plain.split("\n")
    assert rows[1].split()[-3:] == ["ok", "7", "refused"] and rows[2].split()[-1] == "ok"
    panel.set_reactive(LinksPanel.telemetry, {"links": links, "depth_refused": 0})
    assert "refused" not in panel.make_text().plain
