"""The engine's quiet tick compiled (core.engine.stretch): the same flight tick by tick.

Each test flies a scenario twice from the same seed at fix fidelity: once the Python way
(``Engine.tick`` polling the link), once feeding the same samples, polled from the link and
turned into the sensors' rows, through ``Engine.quiet_tick`` (a tick with a sonar detection
goes ``Engine.tick``: a stretch ends at a frame). Every tick's thrust, mode, reason, estimate,
errors and along-wall speed, and at the end ``core.engine.state.snapshot``, must be the same
(but the fix's ``compute_ms``, a timing figure); the ticks a calm breaks (a saturated axis,
the surge monitor's news, a depth refusal) are finished in Python with the same result.
"""
from __future__ import annotations

import dataclasses
from collections import Counter

import numpy as np
import pytest

import core.engine.stretch as stretch
from flights import Polled, quiet_step, untimed as _untimed
from core.engine import Engine
from core.engine.state import snapshot
from core.fusion import _HEAD, _N
from core.engine.stretch import BREAK_HEALTH, BREAK_INTAKE, BREAK_LAW, BREAK_LOOK, QUIET
from core.messages import AttitudeSample, DepthSample, DvlSample, GyroSample
from core.sample_rows import rows_of_samples, samples_of_rows
from sim.faults import parse_faults
from core.modes import FAILSAFE, LOST_WALL, TOO_NEAR, WALL_END as WALL_END_MODE
from sim.scenario import WALL_END, build, load_scenario, parse_scenario


def fly(name, seconds: float, quiet: bool, faults=(), seed: int = 3, at=None,
        fidelity: str = "fix"):
    """Fly ``name`` (a scenario's name, or a Scenario) for ``seconds`` (``at``: tick index ->
    a callable of the engine, run before that tick); returns (each tick's record, the end
    state, ticks quiet, the engine; its ``quiet_modes``: the quiet ticks by mode)."""
    sc = load_scenario(name) if isinstance(name, str) else name
    if faults:
        sc = dataclasses.replace(sc, faults=parse_faults(list(faults), seconds))
    _, link, cfg = build(sc, seed, fidelity)
    polled = Polled(link)
    eng = Engine(polled, cfg)
    assert eng.command({"op": "arm"})["ok"]
    period = cfg.period_s
    records, n_quiet, rows, quiet_modes = [], 0, np.zeros((16, 8)), Counter()
    for k in range(int(round(seconds / period))):
        if at and k in at:
            at[k](eng)
        link.advance(period)
        if quiet:
            rows, mode = quiet_step(eng, polled, rows)
            if mode is not None:
                n_quiet += 1
                quiet_modes[mode] += 1
        else:
            eng.tick()
        records.append((eng.t, eng.tau.tolist(), eng.mode, eng.mode_reason, repr(eng.estimate),
                        repr(eng.errors), eng.ydot_d_in_force, eng._tick_samples))
    state = snapshot(eng)
    eng.quiet_modes = quiet_modes
    return records, {k: _untimed(v) for k, v in state.parts.items()}, n_quiet, eng


@pytest.fixture
def codes(monkeypatch):
    """The stage codes the compiled quiet tick returned (counted around it)."""
    seen = Counter()
    nb = stretch.quiet_tick_nb

    def counted(*args):
        code = nb(*args)
        seen[code] += 1
        return code

    monkeypatch.setattr(stretch, "quiet_tick_nb", counted)
    return seen


def assert_same_flight(name, seconds, faults=(), at=None, fidelity="fix"):
    ref, ref_state, _, _ = fly(name, seconds, False, faults, at=at, fidelity=fidelity)
    got, got_state, n_quiet, eng = fly(name, seconds, True, faults, at=at, fidelity=fidelity)
    for i, (a, b) in enumerate(zip(ref, got)):
        assert a == b, f"tick {i} (t = {a[0]:.2f} s) differs"
    assert len(ref) == len(got)
    for part in ref_state:
        assert got_state[part] == ref_state[part], f"state part {part} differs"
    return n_quiet, len(ref), eng


def test_quiet_ticks_fly_paper_calm_as_the_python_ticks(codes):
    n_quiet, n, _ = assert_same_flight("paper-calm", 20.0)
    assert n_quiet == codes[QUIET] and n_quiet > 0.8 * n   # most ticks of a calm run are quiet
    assert codes[BREAK_HEALTH] > 0   # the 4 Hz health check: run in Python, the tick goes on


def test_quiet_ticks_fly_paper_waves_current_and_waves_as_the_python_ticks(codes):
    n_quiet, n, _ = assert_same_flight("paper-waves", 20.0)
    assert n_quiet > 0.7 * n
    assert codes[BREAK_LAW] > 0   # a saturated tick finished in Python after its law


def test_stuck_thruster_news_breaks_the_stretch_and_evades_the_same(codes):
    # the surge thruster stuck in the waves: the monitor's news comes on a quiet tick, which
    # Python finishes (the walk on the news, TOO NEAR's evasion), the same as the Python way
    faults = [{"kind": "thruster", "axis": "X", "mode": "stuck", "start_s": 8.03,
               "duration_s": 6.0}]
    _, _, eng = assert_same_flight("paper-waves", 20.0, faults)
    assert codes[BREAK_LOOK] >= 1
    assert eng.surge_monitor.state()  # (the monitor's state compared in the snapshot above)


def test_depth_spikes_and_dvl_loss_break_to_python_with_the_same_result(codes):
    faults = [{"kind": "depth_spikes", "start_s": 6.0, "duration_s": 4.0, "probability": 0.3},
              {"kind": "dvl_lock_loss", "start_s": 12.0, "duration_s": 0.6}]
    _, _, eng = assert_same_flight("paper-waves", 16.0, faults)
    assert codes[BREAK_INTAKE] >= 1          # a refused depth: the Python intake alerts
    assert eng.fusion.depth_refused >= 1


def test_quiet_ticks_fly_the_same_between_imaged_frames():
    # image fidelity: each frame rendered and detected on its Python tick, the ticks between
    # quiet
    n_quiet, n, _ = assert_same_flight("paper-calm", 5.0, fidelity="image")
    assert n_quiet > 0.6 * n


def test_wall_end_quiet_ticks_hold_at_the_end_the_same(codes):
    # WALL END's law (eqs. 7-8, its along-wall speed of the visible end: constant through a
    # calm) quiet too: the wall-end scenario at 0.25 m/s along the wall, the end reached ~59 s
    sc = parse_scenario(WALL_END.replace("ydot_d = 0.05", "ydot_d = 0.25"), "wall-end-fast",
                        "tests/test_stretch_engine.py")
    _, _, eng = assert_same_flight(sc, 66.0)
    assert eng.mode == WALL_END_MODE and eng.quiet_modes[WALL_END_MODE] > 250


def test_too_near_quiet_ticks_back_off_the_same(codes):
    # x_d set to the standoff in the waves: TOO NEAR (eqs. 7-8 with no along-wall motion,
    # no evasion) flown quiet, the same tick by tick
    at = {250: lambda e: e.command({"op": "set", "key": "x_d", "value": 1.0})}
    _, _, eng = assert_same_flight("paper-waves", 25.0, at=at)
    assert eng.mode == TOO_NEAR and eng.quiet_modes[TOO_NEAR] > 300


def test_lost_wall_and_its_failsafe_hold_quiet_on_dead_reckoning_the_same(codes):
    # the sonar blacked out in the waves: LOST WALL holds off the last known wall on dead
    # reckoning (its hold-off distance growing with sigma_x each tick, the journal's tick
    # after the law), then the lost-wall FAILSAFE's hold (no tick look): quiet, the same
    # (LOST WALL 3 s after the last fix, its FAILSAFE 30 s later, zero thrust on guard, the
    # hold once 2 sigma_x brings the last known wall within the standoff: ~57 s)
    faults = [{"kind": "sonar_blackout", "start_s": 2.0, "duration_s": 62.0}]
    _, _, eng = assert_same_flight("paper-waves", 62.0, faults)
    assert eng.quiet_modes[LOST_WALL] > 500 and eng.quiet_modes[FAILSAFE] > 100
    assert eng.mode == FAILSAFE and eng.mode_state.failsafe.keep_clear == "hold"


def test_switched_off_every_tick_goes_the_python_way(monkeypatch, codes):
    monkeypatch.setenv("SONARSERVO_STRETCH", "0")
    n_quiet, _, eng = assert_same_flight("paper-calm", 4.0)
    assert n_quiet == 0 and not codes and eng.stretch_kit() is None


def test_rows_give_back_the_samples_they_were_made_of():
    samples = [DvlSample(1.0, 0.1, -0.2, 0.03, True, 4.5), GyroSample(1.0, 0.01),
               AttitudeSample(1.01, 0.02, -0.01, 1.5), DepthSample(1.02, 0.8),
               GyroSample(1.01, float("nan"))]
    rows, m = rows_of_samples(samples)
    assert m == 5 and repr(samples_of_rows(rows, m)) == repr(samples)   # (NaN: by repr)
    lost = samples_of_rows(*rows_of_samples([DvlSample(2.0, float("nan"), float("nan"),
                                                       float("nan"), False, float("nan"))]))[0]
    assert lost.valid is False and lost.t == 2.0
    assert rows_of_samples([GyroSample(1.0, 0.0, False)]) is None   # a row cannot say invalid


def test_commands_between_quiet_ticks_end_the_stretch_the_same(codes):
    # a setpoint change and a step test between ticks (the step's hold: no stretch while it
    # holds, the journal watching it tick by tick), the same tick by tick
    at = {300: lambda e: e.command({"op": "set", "key": "x_d", "value": 2.8}),
          500: lambda e: e.command({"op": "step", "key": "x_d", "size": 0.2, "hold_s": 2.0})}
    n_quiet, n, eng = assert_same_flight("paper-waves", 16.0, at=at)
    assert eng.follower.setpoint.x_d == pytest.approx(2.8)
    assert len(eng.tuning.segments) >= 2 and n_quiet > 0.5 * n


def test_a_full_history_ring_breaks_to_python_which_grows_it(codes):
    # the estimator's history ring cut to the rows it holds in both flights before the same
    # ticks: a quiet tick that finds it full leaves the estimate to Python's propagate
    def cut(e):
        fu = e.fusion
        h, n = int(fu._st[_HEAD]), int(fu._st[_N])
        fu._ring = np.ascontiguousarray(fu._ring[h:h + n])
        fu._st[_HEAD] = 0.0
    at = {201: cut, 233: cut, 264: cut}
    assert_same_flight("paper-calm", 6.0, at=at)
    assert codes[stretch.BREAK_PROPAGATE] >= 1


def test_link_disarmed_and_armed_again_between_quiet_ticks_stays_disarmed_with_zero_thrust():
    # the autopilot disarms for four ticks in the waves' current, then reports armed again
    # (no operator arm): the per-tick ladder sees the link's arm change in the calm's key and
    # goes DISARMED, "the operator must arm again"; a kit reused across the change must not
    # keep flying (the kit is handed out only while the calm's key holds)
    def disarm(eng):
        eng.link.sim.disarm()

    def arm(eng):
        eng.link.sim.arm()

    _, n, eng = assert_same_flight("paper-waves", 12.0, at={400: disarm, 404: arm})
    assert eng.mode == "DISARMED" and not eng.armed
    assert np.all(eng.tau == 0.0)


def _fly_reading(quiet: bool, seconds: float, ticks) -> list:
    """paper-calm flown per tick, or (``quiet``) as a compiled driver flies it: the kit's
    quiet ticks one after another, no object made between them (a broken tick finished by
    ``finish_tick``); the telemetry read before each of ``ticks``."""
    keys = ("t", "mode", "estimate", "errors", "tau", "tau_i", "saturated")
    _, link, cfg = build(load_scenario("paper-calm"), 3, "fix")
    polled = Polled(link)
    eng = Engine(polled, cfg)
    assert eng.command({"op": "arm"})["ok"]
    seen, rows, n_quiet = [], np.zeros((16, 8)), 0
    for k in range(int(round(seconds / cfg.period_s))):
        if k in ticks:
            tel = eng.telemetry()
            seen.append({key: tel[key] for key in keys})
        link.advance(cfg.period_s)
        if not quiet:
            eng.tick()
            continue
        samples = link.poll()
        got = rows_of_samples(samples, rows)
        kit = eng.stretch_kit() if got is not None else None
        if kit is None:
            polled.__dict__["pending"] = samples
            eng.tick()
            continue
        rows, m = got
        tau = np.empty(4)
        code = stretch.quiet_tick_nb(kit, rows, m, float(link.now()), tau, np.empty(9))
        if code:
            eng.finish_tick(code, rows, m)
        else:
            polled.send_tau(tau)
            n_quiet += 1
    assert not quiet or n_quiet > 100
    return seen


def test_telemetry_read_mid_stretch_shows_the_stretch_last_tick_not_the_last_python_one():
    # a console reading the engine's telemetry between two quiet ticks of a compiled driver
    # sees the clock, estimate, errors and thrust of the per-tick path's engine at that tick
    # (end_stretch first, as snapshot does); without it the last Python tick's would show
    ticks = (140, 160, 230)
    quiet, per_tick = _fly_reading(True, 5.0, ticks), _fly_reading(False, 5.0, ticks)
    assert repr(quiet) == repr(per_tick)
    assert all(s["mode"] == "SERVOING" for s in quiet)
