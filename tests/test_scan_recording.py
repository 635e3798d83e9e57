"""Issue 23: a BlueROV2 recording keeps every Ping360 beam (/sonarservo/in/sonar_beam,
sonarservo.SonarBeam in core.recording.schemas) and ``sonarservo replay`` re-runs the scanning
sonar's estimator on them bit for bit; a changed scan setting changes the replay. A real
Engine on the simulated BlueROV2 (bluerov2-wall, its lockstep Ping360), recorded through the
MCAP writer (the core's record command, and ``sonarservo run --record``), read back from the file."""
from __future__ import annotations

import asyncio
from dataclasses import replace

import numpy as np
import pytest

from core.engine import Engine
from core.messages import DepthSample, SonarBeam
from core.recording import codec
from core.recording import schemas as S
from core.recording.reader import message_value
from core.recording.writer import item_messages, message_bytes
from core.server import CoreService
from sim.scanning import ScanningSonar
from sim.scenario import build, load_scenario
from tools.replay import format_report, load_inputs, replay

RECORD_FROM_S, RECORD_TO_S = 5.0, 11.0


def _beam_messages(samples):
    """What the recorder writes for one poll holding ``samples``, as it reads back (JSON)."""
    out = list(item_messages(("poll", 1.0, True, samples, 0, 0), lambda t: int(t * 1e9)))
    return [(topic, message_value(*S.schema_record(schema)[::3], message_bytes(msg)))
            for topic, schema, _, msg, _ in out]


def test_a_ping360_beam_is_recorded_with_every_sample_and_reads_back_bit_for_bit():
    """The simulated head's beams (1200-odd samples, its even bins), a real head's profile through
    its driver's conversion, and one of uneven ranges
    (listed): angle, capture time, gain, sound speed and every sample identical, the depth
    sample beside it kept."""
    sonar = ScanningSonar(np.random.default_rng(3), range_m=6.0)
    world = load_scenario("bluerov2-wall")
    sim, _, _ = build(world, 1)
    beams = []
    t = 0.0
    while len(beams) < 3:
        t += 0.02
        beams += sonar.on_tick(t, sim.sonar_pose(), sim.world)
    # and a real head's profile as its driver converts it (core.protocols.ping360)
    from core.protocols import ping360 as P
    head = P.to_sonar_beam(P.DeviceData(1, 1, 137, 20, 100, 750, 600, bytes(range(200)) * 3), 4.25, 1487.5)
    beams.append(head)
    odd = SonarBeam(t=2.5, angle=-0.3, ranges=np.geomspace(0.1, 5.0, 50),
                    intensities=np.arange(50, dtype=np.uint8) * 5, gain=2, speed_of_sound=1481.25)
    msgs = _beam_messages(beams + [odd, DepthSample(1.0, 0.75)])
    topics = [tp for tp, _ in msgs]
    assert topics.count(f"{S.INPUT}/sonar_beam") == 5 and f"{S.INPUT}/depth" in topics
    recs = [d for tp, d in msgs if tp.endswith("/sonar_beam")]
    back = [codec.sample_from_json("SonarBeam", d) for d in recs]
    for a, b in zip(beams + [odd], back):
        assert (a.t, a.angle, a.gain, a.speed_of_sound, a.source) == (b.t, b.angle, b.gain, b.speed_of_sound, b.source)
        assert a.intensities.tobytes() == b.intensities.tobytes() and b.intensities.dtype == np.uint8
        assert a.ranges.tobytes() == b.ranges.tobytes()
    assert beams[0].n_samples > 500 and recs[0]["bin_m"] is not None and "ranges" not in recs[0]
    assert recs[3]["bin_m"] is not None and recs[3]["n_samples"] == 600 and recs[3]["source"] == "ping360"
    assert recs[4]["bin_m"] is None and len(recs[4]["ranges"]) == 50   # uneven: each range


def test_a_damaged_beam_record_is_refused_naming_what_is_wrong():
    d = codec.beam_to_json(SonarBeam(t=1.0, angle=0.0, ranges=(np.arange(10) + 0.5) * 0.01,
                                     intensities=np.zeros(10, np.uint8), gain=1, speed_of_sound=1500.0))
    with pytest.raises(ValueError, match="9 samples, its n_samples says 10"):
        codec.beam_from_json({**d, "samples": codec.beam_to_json(SonarBeam(
            1.0, 0.0, np.ones(9), np.zeros(9, np.uint8), 1, 1500.0))["samples"]})
    with pytest.raises(ValueError, match="not base64"):
        codec.beam_from_json({**d, "samples": "***"})


class _Session:
    """bluerov2-wall flown in lockstep, recorded with the core's record command from 5 s (mid
    sweep, servoing) to 11 s."""

    def __init__(self, tmp):
        sc = load_scenario("bluerov2-wall")
        self.sim, self.link, self.cfg = build(sc, 1)
        self.eng = Engine(self.link, self.cfg)
        self.svc = CoreService(self.eng, None, tmp / "defaults.toml", record_dir=tmp,
                               source={"scenario": sc.name, "seed": 1})
        self.path = tmp / "rov.mcap"

    def run_to(self, t_s):
        while self.eng.t < t_s - 1e-9:
            self.link.advance(self.cfg.period_s)
            self.eng.tick()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    s = _Session(tmp_path_factory.mktemp("scanrec"))
    assert s.eng.command({"op": "arm"})["ok"]
    s.run_to(RECORD_FROM_S)
    assert s.eng.sweeps > 0 and s.eng._sweep, "no sweep under way when the recording begins"
    ack = s.svc.handle({"op": "record", "path": s.path.name})
    assert ack["ok"], ack
    s.run_to(RECORD_TO_S)
    st = s.svc.recording.status()
    assert st["records_dropped"] == 0, st
    s.svc.close_recording()
    return s


def test_a_bluerov2_recording_replays_with_every_tick_identical(recorded):
    inp = load_inputs(recorded.path)
    beams = [b for tk in inp.ticks for b in tk.samples if isinstance(b, SonarBeam)]
    assert len(beams) > 100 and inp.state is not None
    rep = replay(inp)
    n = round((RECORD_TO_S - RECORD_FROM_S) / recorded.cfg.period_s)
    assert rep["ticks"] == n and rep["exact"], format_report(rep)
    assert all(s["identical"] == s["compared"] == n for q, s in rep["differences"].items()
               if not q.startswith("fix"))
    assert rep["fixes"]["recorded"]["accepted"] >= 5 and rep["fixes"]["changed"] == 0
    assert {r["mode"] for r in rep["series"]["recorded"]} == {"SERVOING"}
    # the sweep and dead reckoning under way at the start are state: without it, not exact
    assert not replay(replace(inp, state=None))["exact"]


def test_a_higher_scan_threshold_changes_the_replayed_fixes(recorded):
    inp = load_inputs(recorded.path)
    rep = replay(inp, {"scan.threshold": 200.0})
    assert not rep["exact"] and rep["fixes"]["changed"] > 0
    assert rep["differences"]["x"]["identical"] < rep["differences"]["x"]["compared"]
    with pytest.raises(ValueError, match="scan.nope: no such scan setting"):
        replay(inp, {"scan.nope": 1.0})


@pytest.fixture(scope="module")
def run_recorded(tmp_path_factory):
    """``sonarservo run bluerov2-wall --duration 8 --record`` (its function)."""
    from sim.experiments.run import run_scenario
    path = tmp_path_factory.mktemp("scanrun") / "run.mcap"
    run_scenario(load_scenario("bluerov2-wall"), 1, 8.0, record=str(path), keep_series=False)
    return path


def test_a_bluerov2_run_recording_replays_open_and_closed_loop_bit_for_bit(run_recorded):
    from tools.closed_loop import closed_loop
    rep = replay(load_inputs(run_recorded))
    assert rep["exact"] and rep["ticks"] == 400, format_report(rep)
    again = closed_loop(run_recorded)
    assert again["exact"] and again["ticks"] == 400, format_report(again)
    # closed loop, the scan's threshold changes where the vehicle goes
    moved = closed_loop(run_recorded, {"scan.threshold": 200.0})
    assert not moved["exact"] and moved["set"] == {"scan.threshold": 200.0}
    assert moved["differences"]["tau_Y"]["identical"] < moved["differences"]["tau_Y"]["compared"]


def test_the_player_gives_the_recorded_beams_as_the_live_core_gave_its_sweep(recorded):
    """The recording player (the console's replay) rebuilds the telemetry's ``sweep`` from the
    recorded beams, with the first return the recorded engine took: the live engine's last 16
    beams at the recording's end, field for field (the numbering starts with the recording)."""
    from tools.player import RecordingPlayer
    p = RecordingPlayer(recorded.path)
    tel = p.telemetry(p.end_s)
    live = recorded.eng.sweep_trace.telemetry()
    assert [b[1:] for b in tel["sweep"]["beams"]] == [b[1:] for b in live["beams"]]
    assert tel["sweep"]["head_deg"] == live["head_deg"] and tel["sonar_beams"]["sector"]["step_grad"] >= 1
    assert tel["sweep"]["seq"] == tel["sonar_beams"]["received"] > 100 and not p.damage


def test_the_console_replay_of_a_bluerov2_recording_shows_the_sweep(recorded):
    """The console's replay screen (the real app under Pilot, the player on an injected clock)
    shows the sweep in the fan's place and fills it as the recording plays."""
    from console.app import ConsoleApp
    from console.replay_screen import ReplayScreen
    from console.source import RecordingSource, open_player
    from console.widgets.sonar import FIT
    from helpers import FakeClock
    from test_console_sweep import _colours

    async def run():
        clock = FakeClock()
        source = RecordingSource(open_player(recorded.path, clock=clock))
        app = ConsoleApp(source, ReplayScreen(source), poll=False, owns_source=True)
        async with app.run_test(size=(160, 50)) as pilot:
            view = app.main_screen.view
            await pilot.press("space")   # play
            merged = []
            for _ in range(30):          # 3 s of the recording, a poll every 0.1 s
                clock.advance(0.1)
                app.poll_source()
                await pilot.pause()
                merged.append(view.sweep.beams_merged)
            assert view.sweep.display and not view.fan.display
            assert merged[-1] > merged[5] > 0 and view.sweep.seen.sum() >= 20
            assert FIT in _colours(view.sweep)
    asyncio.run(run())
