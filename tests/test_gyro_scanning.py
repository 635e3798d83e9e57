"""A scanning sonar's gyro judged by the autopilot's yaw (core.fusion
``WallEstimator.judge_gyro_by_attitude``, called each tick by ``Scanning._scan_tick``).

The fixes' verdict (``_judge_gyro_by_fix``, test_gyro_verdict.py) needs two fixes in a row;
a Ping360's sector is planned about the estimate's psi, so a gyro that turns psi away (its
sign flipped, 3 rad/s added) turned the sector off the wall within a sweep or two and no fix
ever judged it: bluerov2-wall in a 0.1 m/s current into the wall, the fault from 40 s: LOST
WALL 3-4 s later, FAILSAFE "wall lost for 30 s", 35-54 contact ticks (closest 0.00-0.13 m),
with either fit ("deskew", "beam"). Now the attitude's absolute yaw judges the integrated
yaw rate over 0.5 s windows; the gyro is refused as the fixes' verdict refuses it, psi set
back to the last fix's turned by the attitude since, then turned with the attitude tick by
tick; the navigation FAILSAFE keeps clear on the sonar's sweeps: no contact.

Image fidelity (the Ping360's beams are rendered), tick by tick: a scanning sonar's run
never goes through the compiled stretch (its beams come every tick), so there is no second
path to compare. The fault from 30 s (SERVOING since 1 s, settled), 45 s flights.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from core.engine import Engine
from core.modes import FAILSAFE
from sim.scenario import BUILTINS, build, parse_scenario
from sim.truth import followed_wall, true_wall_state_and_sonar
from test_gyro_verdict import FAULTS, _Faulty

FAULT_S, SECONDS = 30.0, 45.0


def fly(fault: str | None, fit: str):
    text = (BUILTINS["bluerov2-wall"] + "\n[current]\nspeed_mps = 0.1\ndirection_deg = 0.0\n"
            + f'\n[scan]\nfix = "{fit}"\n')
    sim, link, cfg = build(parse_scenario(text, f"bluerov2-wall-gyro-{fit}", "test"), None, "image")
    eng = Engine(_Faulty(link, FAULT_S, FAULTS[fault]) if fault else link, cfg)
    assert eng.command({"op": "arm"})["ok"]
    records, closest = [], math.inf
    for _ in range(int(round(SECONDS / cfg.period_s))):
        link.advance(cfg.period_s)
        eng.tick()
        _, psi, *_, p = true_wall_state_and_sonar(sim.eta, sim.nu, followed_wall(sim.world, sim.eta))
        records.append((eng.t, eng.mode, eng.mode_reason, psi, eng.fixes_accepted))
        closest = min(closest, sim.world.clearance(np.asarray(p)))
    return records, closest, eng, sim


@pytest.mark.parametrize("fit", ["deskew", "beam"])
@pytest.mark.parametrize("fault", ["flipped", "biased"])
def test_a_faulty_gyro_with_a_scanning_sonar_is_refused_by_the_attitude_in_a_current(fault, fit):
    records, closest, eng, sim = fly(fault, fit)
    fu = eng.fusion
    assert fu.gyro_contradicted_t is not None and FAULT_S < fu.gyro_contradicted_t < FAULT_S + 5.0
    assert "the autopilot's yaw contradicts the gyro" in fu.gyro_verdict_words()
    assert any(a["text"].startswith("gyro refused: the autopilot's yaw") for a in eng.alerts)
    fs = [r for r in records if r[1] == FAILSAFE]
    assert fs and "its samples refused: the autopilot's yaw contradicts the gyro" in fs[0][2], fs[:1]
    assert not sim.contacts and closest > 0.8, (len(sim.contacts), closest)
    assert "keeping clear of the wall on the sonar" in eng.mode_reason or any(
        "keeping clear of the wall on the sonar" in r[2] for r in fs), eng.mode_reason
    # the estimate's yaw rate the autopilot's once the gyro is refused (it was 0:
    # WallEstimator.yaw_rate_in_force): the FAILSAFE's heading held (it swung +-28-57 deg about
    # the wall), its sweeps de-skewed on it: seconds without an accepted sweep beyond its 1.6 s
    # sweep period, from the fault on, were 6.8-11.3 s (17-37 deg jumps refused), from 8 s
    # after the verdict every sweep taken (the longest gap was 2.5-3.2 s)
    lost, late = _sweeps_lost(records, fu.gyro_contradicted_t)
    assert lost < 5.0 and late is not None and late <= 2.0, (lost, late)
    assert max(abs(r[3]) for r in records if r[0] >= SECONDS - 3.0) < math.radians(6.0)


def _sweeps_lost(records, verdict_t: float, period_s: float = 1.6):
    """The seconds from the fault to the flight's end not within ``period_s`` (the FAILSAFE's
    sweep) of an accepted fix, and the longest gap between accepted fixes from 8 s after the
    verdict (None: fewer than two)."""
    taken = [t for (t, *_, n), (_, *_, n0) in zip(records[1:], records) if n != n0 and t >= FAULT_S]
    gaps = np.diff([FAULT_S] + taken + [records[-1][0]])
    late = [b - a for a, b in zip(taken, taken[1:]) if a >= verdict_t + 8.0]
    return float(sum(g - period_s for g in gaps if g > period_s)), (max(late) if late else None)


def test_the_estimates_yaw_rate_is_the_autopilots_once_the_gyro_is_refused():
    """``WallEstimator.yaw_rate_in_force`` (the estimate's r, :meth:`propagate`): the dead
    reckoning's r while the gyro is taken; refused (or fallen silent), the autopilot's yaw rate
    over its last two ATTITUDE samples, fresh within the gyro's timeout; else r (0) as before."""
    from core.fusion import WallEstimator, _GY_AGAINST_T
    from core.messages import AttitudeSample, GyroSample
    fu = WallEstimator()
    fu.on_gyro(GyroSample(t=0.0, r=0.1))
    for k, psi in enumerate((0.50, 0.52, 0.55)):
        fu.on_attitude(AttitudeSample(t=0.05 * k, phi=0.0, theta=0.0, psi=psi))
        fu.judge_gyro_by_attitude(0.05 * k)
    assert fu.yaw_rate_in_force(0.1, 0.1) == 0.1 and fu.propagate(0.1).r == 0.1   # the gyro's
    fu._st[_GY_AGAINST_T] = 0.1                                    # (a verdict refused it)
    assert fu.yaw_rate_in_force(0.1, 0.0) == pytest.approx(0.03 / 0.05)
    assert fu.propagate(0.12).r == pytest.approx(0.03 / 0.05)
    for t, psi in ((0.15, math.pi - 0.01), (0.20, -math.pi + 0.01)):
        fu.on_attitude(AttitudeSample(t=t, phi=0.0, theta=0.0, psi=psi))
        fu.judge_gyro_by_attitude(t)   # (kept while the gyro is refused too)
    assert fu.yaw_rate_in_force(0.2, 0.0) == pytest.approx(0.02 / 0.05)   # across +-pi: wrapped
    assert fu.yaw_rate_in_force(0.8, 0.0) == 0.0 == fu.propagate(0.8).r   # the attitude stale
    fu._st[_GY_AGAINST_T] = 0.0
    fu.on_attitude(AttitudeSample(t=0.85, phi=0.0, theta=0.0, psi=-math.pi + 0.03))
    fu.judge_gyro_by_attitude(0.85)
    assert fu.yaw_rate_in_force(0.85, 0.0) == pytest.approx(0.02 / 0.65)   # the gyro silent


def test_a_healthy_gyro_with_a_scanning_sonar_is_never_judged():
    records, closest, eng, sim = fly(None, "deskew")
    assert eng.fusion.gyro_contradicted_t is None and eng.fusion.gyro_refused == 0
    assert {r[1] for r in records[100:]} == {"SERVOING"} and closest > 1.2


# ---------------------------------------------------------------------------- the verdict as state
#: the recorded flight's fault and end, s (the verdict ~1 s after the fault: two 0.5 s windows)
REC_FAULT_S, REC_TO_S = 12.0, 16.0


@pytest.fixture(scope="module")
def recorded_mid_verdict(tmp_path_factory):
    """bluerov2-wall in 0.1 m/s, its gyro flipped from 12 s, recorded with the core's record
    command from inside the attitude's verdict (its first window beyond the bound closed, the
    gyro not yet refused) to 16 s; a snapshot taken once the verdict refused the gyro."""
    from core.fusion import _AW_ON, _AW_RUN
    from core.server import CoreService
    from core.engine.state import snapshot
    tmp = tmp_path_factory.mktemp("gyroscan")
    text = BUILTINS["bluerov2-wall"] + "\n[current]\nspeed_mps = 0.1\ndirection_deg = 0.0\n"
    sc = parse_scenario(text, "bluerov2-wall-gyro-rec", "test")
    sim, link, cfg = build(sc, 1, "image")
    eng = Engine(_Faulty(link, REC_FAULT_S, FAULTS["flipped"]), cfg)
    svc = CoreService(eng, None, tmp / "defaults.toml", record_dir=tmp,
                      source={"scenario": sc.name, "seed": 1})
    assert eng.command({"op": "arm"})["ok"]
    st, begun, after = eng.fusion._st, None, None
    while eng.t < REC_TO_S - 1e-9:
        link.advance(cfg.period_s)
        eng.tick()
        if begun is None and st[_AW_ON] != 0.0 and st[_AW_RUN] != 0.0:
            assert eng.fusion.gyro_contradicted_t is None
            begun = (eng.t, float(st[_AW_RUN]))
            assert svc.handle({"op": "record", "path": "mid.mcap"})["ok"]
        if after is None and eng.fusion.gyro_contradicted_t is not None:
            after = snapshot(eng), eng.fusion.gyro_verdict_words(), eng.t
    assert begun is not None and REC_FAULT_S < begun[0] < REC_FAULT_S + 2.0, begun
    assert after is not None and after[2] > begun[0]
    assert svc.recording.status()["records_dropped"] == 0
    svc.close_recording()
    return tmp / "mid.mcap", begun, after, eng, cfg


def test_a_recording_begun_inside_the_attitude_verdict_replays_exactly(recorded_mid_verdict):
    """The verdict's window, its run, whose word refused the gyro, the attitude's yaw psi turns
    with and the attitude's yaw kept are state (core.fusion ``_AW_*`` ... ``_ATT_PSI``,
    ``_att_hist``): a recording begun with a window's run of one under way replays every tick
    (the verdict on the same tick, the FAILSAFE after it); without them (a recording of the
    time before: core.engine.state.ADDED_SINCE) it is not exact."""
    from dataclasses import replace
    from core.fusion import ATT_VERDICT_STATE
    from tools.replay import format_report, load_inputs, replay
    path, begun, after, eng, cfg = recorded_mid_verdict
    inp = load_inputs(path)
    rep = replay(inp)
    assert rep["state_restored"] and rep["exact"], format_report(rep)
    modes = [r["mode"] for r in rep["series"]["recorded"]]
    assert modes[0] == "SERVOING" and FAILSAFE in modes
    parts = dict(inp.state["parts"])
    parts["fusion"] = {k: v for k, v in parts["fusion"].items()
                       if k not in ATT_VERDICT_STATE + ("_att_hist",)}
    old = replay(replace(inp, state={**inp.state, "parts": parts}))
    assert old["state_restored"] and not old["exact"]


def test_an_engine_restored_after_the_attitude_verdict_names_it(recorded_mid_verdict):
    """Restored after the verdict, the engine's words on the gyro (the FAILSAFE's reason) are
    the autopilot's yaw's, as the recorded engine's, and psi goes on turning with it."""
    from core.engine.state import restore
    from tools.replay import ReplayLink
    path, begun, (state, words, t), eng, cfg = recorded_mid_verdict
    fresh = Engine(ReplayLink(state.t, armed=True), cfg)
    restore(fresh, state)
    assert words.startswith("the autopilot's yaw contradicts the gyro")
    assert fresh.fusion.gyro_verdict_words() == words
    assert fresh._stale_because("gyro") == f", its samples refused: {words}"   # (the FAILSAFE's)
    assert fresh.fusion._gyro_verdict_by_att == 1.0 and fresh.fusion._att_psi != 0.0
