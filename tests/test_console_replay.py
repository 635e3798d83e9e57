"""The console's replay mode: the real Textual app under Pilot on a real recording (the core's
MCAP writer on a lockstep engine) through :class:`console.source.RecordingSource`, its player
on an injected clock: the poll the app's timer makes is called by the test after moving the
clock, so no test waits on the wall clock."""
from __future__ import annotations

import asyncio
import functools
import io
import subprocess
import sys
from pathlib import Path

import pytest
from rich.console import Console

from flights import session_recording_begun_mid_step
from helpers import FakeClock
from test_console import until, open_palette, palette_titles
from test_recording_player import KX_AT_S, write_recording

from console.app import ConsoleApp, main
from console.replay_screen import ReplayScreen
from console.screens import HelpScreen
from console.source import RecordingSource, open_player
from console.widgets.panels import PARAMS
from core.recording.reader import read_recording

SIZE = (160, 50)
KX = [p.key for p in PARAMS].index("kx")


def run_async(fn):
    @functools.wraps(fn)
    def wrapper(*a, **kw):
        return asyncio.run(fn(*a, **kw))
    return wrapper


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    return write_recording(tmp_path_factory.mktemp("console_replay") / "trial.mcap")


def _app(path: Path, clock: FakeClock) -> ConsoleApp:
    source = RecordingSource(open_player(path, clock=clock))
    return ConsoleApp(source, ReplayScreen(source), poll=False, owns_source=True)


async def _poll(pilot) -> None:
    """What the app's poll timer does, then let the screen take the messages."""
    pilot.app.poll_source()
    await pilot.pause()
    await pilot.pause()


@run_async
async def test_pausing_stops_the_time_and_space_plays_on(recording):
    clock = FakeClock()
    app = _app(recording, clock)
    async with app.run_test(size=SIZE) as pilot:
        screen, player = app.main_screen, app.source.player
        view = screen.view
        await pilot.press("space")  # play
        clock.advance(2.0)
        await _poll(pilot)
        t_playing = view.telemetry["t"]
        assert t_playing == pytest.approx(player.start_s + 2.0, abs=0.02)
        await pilot.press("space")  # pause
        clock.advance(5.0)
        await _poll(pilot)
        assert view.telemetry["t"] == t_playing and not player.playing
        assert "PAUSED" in screen.transport.line.text.plain
        await pilot.press("space")
        clock.advance(1.0)
        await _poll(pilot)
        assert view.telemetry["t"] == pytest.approx(t_playing + 1.0, abs=0.02)
        assert "PLAYING" in screen.transport.line.text.plain


@run_async
async def test_step_keys_move_exactly_one_frame(recording):
    app = _app(recording, FakeClock())
    async with app.run_test(size=SIZE) as pilot:
        screen, player = app.main_screen, app.source.player
        view = screen.view
        player.seek(2.0)
        await _poll(pilot)
        first = view.fan.frame.frame_id
        await pilot.press("full_stop")
        await _poll(pilot)
        assert view.fan.frame.frame_id == first + 1
        assert view.telemetry["t"] == pytest.approx(view.fan.frame.t, abs=0.02)
        await pilot.press("full_stop", "comma", "comma", "comma")  # 2 on, 3 back
        await _poll(pilot)
        assert view.fan.frame.frame_id == first - 1
        await pilot.press("left")  # to the start, before the first frame: none shown
        await _poll(pilot)
        assert view.fan.frame is None
        await pilot.press("full_stop")
        for _ in range(3):  # back from the first frame: stays on it
            await pilot.press("comma")
        await _poll(pilot)
        assert view.fan.frame.frame_id == 1 and "first frame" in view.message.plain


@run_async
async def test_speed_keys_change_the_speed_within_0_1_to_10x(recording):
    app = _app(recording, FakeClock())
    async with app.run_test(size=SIZE) as pilot:
        screen, player = app.main_screen, app.source.player
        await pilot.press("right_square_bracket")
        assert player.speed == 2.0 and "2x" in screen.transport.line.text.plain
        for _ in range(8):
            await pilot.press("right_square_bracket")
        assert player.speed == 10.0
        for _ in range(12):
            await pilot.press("left_square_bracket")
        assert player.speed == 0.1
        await pilot.pause()
        assert " 0.1x " in screen.transport.line.text.plain


@run_async
async def test_go_to_time_and_jumps_land_where_asked(recording):
    app = _app(recording, FakeClock())
    async with app.run_test(size=SIZE) as pilot:
        screen, player = app.main_screen, app.source.player
        view = screen.view
        await pilot.press("g", *"3.3", "enter")
        await _poll(pilot)
        assert player.t == 3.3 and view.telemetry["t"] == pytest.approx(3.3, abs=0.02)
        assert view.fan.frame.t <= 3.3 and player.frame_index(3.3) == view.fan.frame.frame_id - 1
        assert len(view.plots.t) > 10  # the plots hold the history up to the new time
        await pilot.press("g", *"abc", "enter")
        await pilot.pause()
        assert "go to time 'abc'" in view.message.plain and player.t == 3.3
        assert player.end_s - player.start_s < 10.0  # a short recording: the jumps clamp
        await pilot.press("right")
        assert player.t == player.end_s
        await pilot.press("b")
        assert player.t == player.start_s
        await pilot.press("f")
        assert player.t == player.end_s
        await pilot.press("g", *"1:02", "enter")  # 62 s: past the end, clamped and said so
        assert player.t == player.end_s and "spans" in view.message.plain
        await pilot.press("g", *"2", "enter", "left")
        assert player.t == player.start_s


@run_async
async def test_the_fan_shows_the_recorded_fix_line_and_the_plots_the_recorded_kx_change(recording):
    fixes = [m.data for m in read_recording(recording).topic("/sonarservo/fix")]
    app = _app(recording, FakeClock())
    async with app.run_test(size=SIZE) as pilot:
        screen, player = app.main_screen, app.source.player
        view = screen.view
        player.seek(KX_AT_S + 1.0)
        await _poll(pilot)
        fix = next(f for f in fixes if f["t"] == view.fan.frame.fix["t"])
        assert view.fan.frame.fix["x"] == fix["x"] and len(view.fan.frame.points) == len(fix["points"])
        assert f"x {fix['x']:5.2f} m" in view.fan.legend[0]
        assert any("kx=1.2" in label and abs(t - KX_AT_S) < 0.05 for t, label in view.plots.marks)
        assert view.telemetry["gains"]["kx"] == 1.2 and view.start_values["kx"] == 0.7


@run_async
async def test_setpoint_gain_arm_record_and_stop_keys_are_refused_read_only_and_nothing_sent(recording):
    app = _app(recording, FakeClock())
    async with app.run_test(size=SIZE) as pilot:
        view = app.main_screen.view
        await _poll(pilot)
        for _ in range(KX):
            await pilot.press("down")
        async def refused_on(*keys):
            before = len(view.refused)
            await pilot.press(*keys)
            assert await until(pilot, lambda: len(view.refused) == before + 1), f"{keys} was not refused"
            assert view.message.plain.startswith("replay: read-only"), keys
        for key in ("plus", "minus", "e", "a", "d", "r", "R", "ctrl+x"):
            await refused_on(key)
        await pilot.press(*["up"] * KX)  # back to x_d: a setpoint, which a step test takes
        await refused_on("t")
        assert [c.get("op") for c in view.refused] == ["set", "set", "set", "arm", "disarm", "revert",
                                                       "record", "stop", "step"]
        assert view.refused[0]["key"] == "kx" and view.refused[-1]["key"] == "x_d"
        assert app.focused is None  # e did not open the entry box
        assert app.commands.get(timeout_s=0) is None  # nothing queued
        assert not [w for w in app.workers if w.group == "commands"]  # and no command worker started
        assert view.telemetry["gains"]["kx"] == 0.7


@run_async
async def test_help_and_palette_list_the_replay_keys(recording):
    app = _app(recording, FakeClock())
    async with app.run_test(size=SIZE) as pilot:
        commands = await open_palette(pilot)
        await app.workers.wait_for_complete()  # the palette's search (a replay starts no other worker)
        await pilot.pause()
        palette = palette_titles(commands)
        assert sorted(palette) == sorted(t for t, _, _ in app.main_screen.palette_entries())
        for want in ("Pause/play", "Next frame", "Prev frame", "Slower", "Faster", "-10 s", "+10 s", "Go to time"):
            assert want in palette
        assert palette.count("Quit") == 1 and "Theme" not in palette
        await pilot.press("escape")
        await pilot.press("question_mark")
        await pilot.pause()
        assert isinstance(app.screen, HelpScreen)
        shown = Console(width=160, record=True, file=io.StringIO())
        shown.print(app.screen.table)  # the help table as rich renders it, every row
        ids = {line.split()[-1] for line in shown.export_text().splitlines() if line.strip()}
        for want in ("replay_pause", "replay_step_next", "replay_step_prev", "replay_slower",
                     "replay_faster", "replay_back", "replay_forward", "replay_goto"):
            assert want in ids


@run_async
async def test_footer_shows_the_replay_keys_and_not_the_refused_commands(recording):
    from textual.widgets import Footer
    app = _app(recording, FakeClock())
    async with app.run_test(size=SIZE) as pilot:
        await pilot.pause()
        shown = {b.id for _, b, enabled, _ in app.screen.active_bindings.values() if b.show}
        assert {"help", "replay_pause", "replay_step_next", "replay_goto"} <= shown
        # STOP too is refused (no vehicle): bound, not offered
        assert not shown & {"stop", "arm", "disarm", "step_up", "step_down", "edit", "revert", "save_defaults"}
        assert app.screen.query_one(Footer).display


@run_async
async def test_a_recording_without_frames_shows_the_returns_and_says_no_frames(tmp_path):
    path = write_recording(tmp_path / "noframes.mcap", frame_every=0, seconds=2.0)
    app = _app(path, FakeClock())
    async with app.run_test(size=SIZE) as pilot:
        player = app.source.player
        player.seek(player.end_s)
        await _poll(pilot)
        view = app.main_screen.view
        assert view.fan.frame.image.max() == 0 and len(view.fan.frame.points) > 10
        assert "no frames recorded" in app.main_screen.transport.line.text.plain


def test_cli_refuses_clashing_flags_and_bad_files_naming_them(recording, tmp_path, capsys):
    assert main(["--replay", str(recording), "--connect", "tcp://127.0.0.1:1"]) == 2
    assert "not with --connect" in capsys.readouterr().err
    assert main(["--replay", str(recording), "--speed", "20"]) == 2
    assert "20x: must be 0.1x to 10x" in capsys.readouterr().err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x00" * 64)
    r = subprocess.run([sys.executable, "-m", "console.app", "--replay", str(junk)],
                       capture_output=True, text=True, timeout=60, cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 2 and "junk.mcap: not an MCAP recording" in r.stderr and "Traceback" not in r.stderr


def test_a_live_core_and_a_recording_are_one_source_and_only_the_recording_refuses(recording):
    """Both satisfy console.source.Source; the recording refuses every command, the one place
    it is refused, with the read-only text; a live source's channel failure is an ack too."""
    from console.source import LiveSource, Source
    from core.channel import CoreClient
    from tools.player import READ_ONLY
    from core.server import free_port_pair
    rec = RecordingSource(open_player(recording, clock=FakeClock()))
    address = f"tcp://127.0.0.1:{free_port_pair()}"  # nobody listens there
    live = LiveSource(CoreClient(address), address)
    try:
        assert isinstance(rec, Source) and isinstance(live, Source)
        assert rec.read_only and not live.read_only and rec.label == "REPLAY trial.mcap"
        for cmd in ({"op": "arm"}, {"op": "set", "key": "kx", "value": 0.9}, {"op": "stop"}):
            assert rec.command(cmd) == {"ok": False, "op": cmd["op"], "key": cmd.get("key"), "error": READ_ONLY}
        ack = live.command({"op": "arm"}, timeout_s=0.2)
        assert ack == {"ok": False, "op": "arm", "key": None, "error": f"core at {address} not connected; arm not sent"}
        first = rec.poll()  # the snapshot at the start, then where the transport stands
        assert [type(m).__name__ for m in first] == ["TelemetryReceived", "TransportMoved"]
        assert first[0].telemetry["t"] == rec.player.start_s and first[1].state.name == "trial.mcap"
        assert live.poll() == []  # nothing heard, so nothing lost either
    finally:
        rec.close()
        live.close()


@pytest.fixture(scope="module")
def mid_session(tmp_path_factory) -> Path:
    """A recording begun in mid-session with the core's record command (test_engine_state's
    Session: paper-calm in a current): after x_d 3.0, psi_d 10 deg and kv 12 were set and with
    a step of x_d +0.3 m holding; it runs on through the step's end."""
    s = session_recording_begun_mid_step(tmp_path_factory.mktemp("mid_session"))
    s.run_to(9.0)
    s.svc.close_recording()
    return s.path


@run_async
async def test_a_recording_begun_in_mid_session_shows_its_setpoints_reason_and_step_once(mid_session):
    """The screen at the recording's start shows what the live screen showed then: the
    setpoints and gains in force (psi_d 10 deg, not the scenario's 0), the mode's reason (from
    the recording's start state: it was blank), the estimate rows in their columns (they read
    '0.750--' where the truth is not known) and the fix count on from the core's; the step
    test's end is said once however often a seek passes it."""
    clock = FakeClock()
    app = _app(mid_session, clock)
    async with app.run_test(size=SIZE) as pilot:
        await _poll(pilot)
        screen = app.main_screen
        bar = screen.query_one("#modebar").make_text().plain
        assert "SERVOING" in bar and "wall acquired" in bar
        ok = int(bar.split("fixes ")[1].split(" ok")[0])
        assert ok >= 8     # the fixes before the recording (2 Hz from about 1 s) are counted
        rows = {ln.split()[0]: ln.split() for ln in
                screen.query_one("#tuning-table").make_text().plain.splitlines()[1:] if ln.split()}
        assert rows["psi_d_deg"][2:4] == ["10", "10"]          # core, start
        assert rows["\u25b6"][1:5] == ["x_d", "m", "3.3", "3.3"] and rows["kv"][3] == "12"
        est = screen.query_one("#estimate").make_text().plain.splitlines()
        psi = next(ln for ln in est if ln.split()[:1] == ["psi"])
        assert psi.split()[3] == "10.000" and psi.split()[4] == "--"
        assert not any(ch.isdigit() and nxt == "-" for ln in est for ch, nxt in zip(ln, ln[1:])
                       if ln.split()[:1] in (["x"], ["psi"], ["z"], ["ydot"]))
        player = app.source.player
        for t in (8.5, 6.0, 8.9, 5.6, 8.9):
            player.seek(t)
            await _poll(pilot)
        step_said = [ln.text for ln in screen.view.alerts.lines if "step x_d +0.3 m" in ln.text]
        assert len(step_said) == 1, step_said
