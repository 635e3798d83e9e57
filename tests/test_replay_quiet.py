"""sonarservo replay through the engine's quiet tick (core.engine.stretch): the recorded
samples as rows (tools.replay.sample_row, tick_rows), the runs of ticks rows carry handed to
the compiled quiet tick (tools.replay.quiet_ticks_nb) from the engine's kit, a tick it breaks
on finished in Python, the others ticked the Python way, and the same report, to the bit,
either way (quiet ticks on and off), for a fresh recording, a recording begun in mid-session
and the recordings tests/data keeps."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from flights import session_recording_begun_mid_step
from core.engine.stretch import BREAK_INTAKE, K_T
from core.messages import AttitudeSample, DepthSample, DvlSample, GyroSample, SonarFrame
from sim.experiments.run import run_scenario
from sim.scenario import load_scenario
from tools.replay import ROW_COLUMNS, load_inputs, quiet_enabled, replay, sample_row, tick_rows

#: the report's fields that differ between two replays of one recording whatever they do
TIMING = ("replay_wall_s", "x_real_time", "jobs", "frames_detected_ahead", "quiet", "quiet_ticks",
          "quiet_after_health_check")


def _sample_of_row(r: list):
    """The test's own reading of a row (the layout of sim.sensors' rows): the sample it says."""
    kind = r[0]
    if kind == 0.0:
        return DvlSample(r[1], r[2], r[3], r[4], r[6] != 0.0, r[5])
    if kind == 1.0:
        return GyroSample(r[1], r[2], True)
    if kind == 2.0:
        return AttitudeSample(r[1], r[2], r[3], r[4])
    assert kind == 3.0, r
    return DepthSample(r[1], r[2])


def _bits(s) -> tuple:
    """A sample's fields, each float as its 8 bytes (NaN to the bit), the others as they are."""
    return (type(s),) + tuple(struct.pack("<d", v) if type(v) is float else v
                              for v in (getattr(s, f) for f in type(s).__slots__))


def always_breaks(kit, rows, spans, ts, i, j, tau, recs):
    """A stand-in for the compiled run of quiet ticks that breaks on its first tick, before
    its intake (the contract's "always breaks" case): every tick finished by Python
    (``Engine.finish_tick``). As the compiled tick does before its intake, it notes the
    tick's time in the kit's figures (``ke[K_T]``), where ``finish_tick`` reads it."""
    kit[8][K_T] = ts[i]
    return 0, BREAK_INTAKE


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay_quiet") / "run.mcap"
    run_scenario(load_scenario("paper-waves"), 2, 8.0, record=str(path), keep_series=False)
    return load_inputs(path)


@pytest.fixture(scope="module")
def mid_session(tmp_path_factory):
    """A recording begun in mid-session by the core's record command (test_engine_state's
    Session: paper-calm in a current, the sonar silent 9.5-13.5 s): setpoints and a gain set and
    a step test holding when it began; a gain set and a setpoint stepped while it records
    (commands between quiet runs); through a lost wall."""
    s = session_recording_begun_mid_step(tmp_path_factory.mktemp("mid_session"))
    s.run_to(8.0)
    s.cmd({"op": "set", "key": "kv", "value": 11.0})
    s.run_to(8.6)
    s.cmd({"op": "step", "key": "psi_d_deg", "size": 3.0, "hold_s": 1.0})
    s.run_to(12.0)
    s.svc.close_recording()
    inp = load_inputs(s.path)
    assert sum(1 for tk in inp.ticks for kind, _ in tk.after if kind == "command") >= 2
    return inp


def _same(a: dict, b: dict) -> None:
    assert a["series"] == b["series"]
    assert {k: v for k, v in a.items() if k not in TIMING + ("series",)} == \
        {k: v for k, v in b.items() if k not in TIMING + ("series",)}


def test_every_sample_a_row_carries_comes_back_from_its_row_to_the_bit(fresh, mid_session):
    for inp in (fresh, mid_session):
        if inp.rows is None:   # (made by the first replay through the quiet tick)
            inp.rows, inp.row_spans = tick_rows(inp.ticks)
        n_rows = 0
        for tk in inp.ticks:
            if tk.rows is None:
                assert any(sample_row(s) is None for s in tk.samples)
                continue
            assert tk.rows.shape == (len(tk.samples), ROW_COLUMNS) and tk.rows.dtype == np.float64
            assert [_bits(_sample_of_row(r)) for r in tk.rows.tolist()] == [_bits(s) for s in tk.samples]
            n_rows += len(tk.samples)
        assert inp.rows.shape == (n_rows, ROW_COLUMNS)
        # the frames' ticks go the Python way, nearly all the others take rows
        with_frame = sum(any(type(s) is SonarFrame for s in tk.samples) for tk in inp.ticks)
        assert with_frame > 5 and sum(tk.rows is None for tk in inp.ticks) == with_frame


def test_a_sample_a_row_cannot_say_exactly_makes_its_tick_a_python_tick():
    nan = math.nan
    ok = [GyroSample(1.0, 0.01), DvlSample(1.0, 0.1, 0.0, 0.0, True, 2.5),
          DvlSample(1.02, nan, nan, nan, False, nan), AttitudeSample(1.0, 0.0, 0.1, 3.0),
          DepthSample(1.0, 1.5)]
    assert all(sample_row(s) is not None for s in ok)
    for bad in (GyroSample(1.0, 0.01, valid=False),             # a row's gyro is valid
                DvlSample(1.0, 0.1, 0.0, 0.0, False, 2.5),       # invalid, yet its numbers
                DvlSample(1.0, nan, nan, nan, False, 2.5),       # an altitude without lock
                DvlSample(1.0, 0.1, 0.0, 0.0, 1, 2.5),           # a lock that is not a bool
                SonarFrame(1.0, np.zeros((4, 3), np.uint8), np.zeros(3), 0.5, 0.1)):
        from tools.replay import _Tick
        ticks = [_Tick(1.0, True, ok[:2]), _Tick(1.02, True, [ok[2], bad]), _Tick(1.04, True, ok[3:])]
        block, spans = tick_rows(ticks)
        assert sample_row(bad) is None and ticks[1].rows is None
        assert block.shape == (4, ROW_COLUMNS) and spans.tolist() == [[0, 2], [-1, -1], [2, 4]]
        assert ticks[0].rows.tolist() == [list(sample_row(s)) for s in ok[:2]]
        assert ticks[2].rows.tolist() == [list(sample_row(s)) for s in ok[3:]]


def test_a_replay_through_the_quiet_tick_gives_the_report_of_one_ticked_the_python_way(
        fresh, mid_session):
    """Quiet ticks on and off, for a fresh recording (paper-waves) and one begun in
    mid-session (a step test, a lost wall): exact both ways, the same series, fixes, figures."""
    for inp in (fresh, mid_session):
        off = replay(inp, quiet=False)
        on = replay(inp, quiet=True)
        assert off["exact"] and on["exact"]
        assert not off["quiet"] and off["quiet_ticks"] == 0 and on["quiet"]
        rowed = sum(tk.rows is not None for tk in inp.ticks)
        assert rowed > 0.9 * len(inp.ticks) and 0.5 * rowed < on["quiet_ticks"] < rowed
        # (the 4 Hz health check in Python, the tick then done compiled)
        assert on["quiet_after_health_check"] > 0.5 * len(inp.ticks) / 12.5
        _same(on, off)


def test_every_tick_finished_in_python_from_a_broken_quiet_tick_gives_the_same_report(
        fresh, mid_session, monkeypatch):
    monkeypatch.setattr("tools.replay.quiet_ticks_nb", always_breaks)
    for inp in (fresh, mid_session):
        on = replay(inp, quiet=True)
        assert on["quiet"] and on["quiet_ticks"] == on["quiet_after_health_check"] == 0
        assert on["exact"]
        _same(on, replay(inp, quiet=False))


def test_a_changed_setting_replays_the_same_through_the_quiet_tick(fresh):
    off = replay(fresh, {"kx": 1.3, "threshold": 150.0}, quiet=False)
    on = replay(fresh, {"kx": 1.3, "threshold": 150.0}, quiet=True)
    assert not off["exact"] and off["differences"]["tau_X"]["max"] > 0.0
    assert on["quiet_ticks"] > 0
    _same(on, off)


def test_progress_is_said_through_the_quiet_runs_up_to_every_tick(fresh, monkeypatch):
    monkeypatch.setattr("tools.replay.PROGRESS_EVERY", 50)
    said: list[tuple[int, int]] = []
    rep = replay(fresh, progress=lambda n, missing: said.append((n, missing)), quiet=True)
    counts = [n for n, _ in said]
    assert rep["quiet_ticks"] > 0 and counts[-1] == rep["ticks"] == len(fresh.ticks)
    assert counts == sorted(counts) and len(counts) >= rep["ticks"] // 50
    assert all(b - a <= 50 + 25 for a, b in zip([0] + counts, counts))   # (a run may overshoot)
    assert all(m == 0 for _, m in said)   # a lockstep recording lacks no frame


def test_the_environment_switch_turns_the_quiet_tick_off(fresh, monkeypatch):
    monkeypatch.delenv("SONARSERVO_STRETCH", raising=False)
    assert quiet_enabled() and not quiet_enabled(False)
    monkeypatch.setenv("SONARSERVO_STRETCH", "0")
    assert not quiet_enabled() and quiet_enabled(True)
    off = replay(fresh)
    assert not off["quiet"] and off["quiet_ticks"] == off["quiet_after_health_check"] == 0
    on = replay(fresh, quiet=True)   # (the keyword over the environment, the engine's too)
    assert on["quiet"] and on["quiet_ticks"] > 0


@pytest.mark.parametrize("name", ["recording_core_time_log_times.mcap", "recording_flip_base.mcap"])
def test_the_kept_recordings_replay_the_same_through_the_quiet_tick(data_dir, name):
    inp = load_inputs(data_dir / name)
    _same(replay(inp, quiet=True), replay(inp, quiet=False))
