"""The gyro judged (core.fusion): a yaw rate beyond the gyros' rated range refused at the
intake (``gyro_plausible``, ``core.limits.YAW_RATE_MAX_RAD_S``), and the sonar's word on the
gyro (``WallEstimator._judge_gyro_by_fix``: the fixes' change of psi against the integrated
yaw rate, the DVL's verdict's shape), its re-test (``_retest_gyro``), the DVL not judged on a
fix whose psi disputes the estimate's, and only a sample taken refreshing the gyro's age.

The flights: the paper's calm wall in a 0.1 m/s current, the gyro's sign flipped or 3 rad/s
added from 10 s (before this, the vehicle spun to 0.15 m from the wall and the FAILSAFE
blamed the healthy DVL); every sample 1e308 rad/s (before, the estimate NaN while fixes were
accepted): tick by tick (``Engine.tick``) and through the compiled quiet tick
(``Engine.quiet_tick`` between the frames), the two the same tick for tick.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from flights import Polled, quiet_step
from core.engine import Engine
from core.fusion import (GYRO_AGAINST_RAD_S, GYRO_RETAKE_FIXES, WallEstimator, intake_gyro,
                         _N_STATE)
from core.limits import YAW_RATE_MAX_RAD_S
from core.messages import DvlSample, GyroSample
from core.modes import FAILSAFE
from sim.scenario import PAPER_CALM, build, parse_scenario
from sim.truth import followed_wall, true_wall_state_and_sonar


class _Fix:
    """A sonar fix as the estimator reads it."""

    def __init__(self, t: float, x: float, psi: float) -> None:
        self.t, self.x, self.psi, self.accepted = t, x, psi, True


def test_a_yaw_rate_beyond_the_gyros_rated_range_is_refused_named_and_counted():
    fu = WallEstimator()
    assert YAW_RATE_MAX_RAD_S == pytest.approx(math.radians(2000.0))
    assert fu.on_gyro(GyroSample(0.01, 0.2))
    for r in (1e308, -40.0):
        assert not fu.on_gyro(GyroSample(0.02, r))
        assert "beyond the gyros' rated 34.9 rad/s" in fu.last_gyro_refusal
    for r in (math.nan, math.inf):
        assert not fu.on_gyro(GyroSample(0.03, r))
        assert "not finite" in fu.last_gyro_refusal
    assert not fu.on_gyro(GyroSample(0.04, 1e308, valid=False))   # (invalid: not counted)
    assert fu.gyro_refused == 4 and fu._gyro.r == 0.2
    # the compiled rule and its Python take the same samples and store the same floats
    for r, valid in ((0.3, True), (1e308, True), (math.nan, True), (0.3, False), (-34.0, True)):
        a, b = np.zeros(_N_STATE), np.zeros(_N_STATE)
        assert intake_gyro(a, 1.0, r, valid) == intake_gyro.py_func(b, 1.0, r, valid)
        assert np.array_equal(a, b)


def test_every_gyro_sample_1e308_leaves_the_estimate_finite_on_the_fixes():
    fu = WallEstimator()
    fu.on_dvl(DvlSample(0.0, 0.0, 0.0, 0.0))
    fu.propagate(0.0)
    assert fu.on_fix(_Fix(0.0, 2.5, 0.0))
    for k in range(1, 301):
        t = 0.01 * k
        fu.on_gyro(GyroSample(t, 1e308))
        fu.on_dvl(DvlSample(t, 0.0, 0.0, 0.0))
        est = fu.propagate(t)
        if k % 50 == 0:
            fu.on_fix(_Fix(t, 2.5, 0.0))
        assert math.isfinite(est.x) and math.isfinite(est.psi), t
    assert not est.valid and est.status.startswith("no gyro")
    assert fu.gyro_refused == 300


def _fly_estimator(bias: float, seconds: float, turn: float = 0.0, scale: float = 1.0,
                   fu: WallEstimator | None = None, t0: float = 0.0):
    """The estimator 2.5 m from a wall, still but for a turn of ``turn`` rad/s (the fixes'
    psi, 0 at ``t0``), a 100 Hz gyro reading ``scale`` x the turn + ``bias``, 2 Hz fixes
    applied when the gate would take them (within 3 sigma of the prediction, 15 deg at
    least) and judged otherwise."""
    if fu is None:
        fu = WallEstimator()
        fu.on_dvl(DvlSample(t0, 0.0, 0.0, 0.0))
        fu.on_gyro(GyroSample(t0, scale * turn + bias))
        fu.propagate(t0)
        fu.on_fix(_Fix(t0, 2.5, 0.0))
    for k in range(1, int(round(seconds / 0.01)) + 1):
        t = t0 + 0.01 * k
        fu.on_gyro(GyroSample(t, scale * turn + bias))
        fu.on_dvl(DvlSample(t, 0.0, 0.0, 0.0))
        fu.propagate(t)
        if k % 50 == 0:
            psi = math.remainder(turn * (t - t0), 2 * math.pi)
            fix = _Fix(t, 2.5, psi)
            _, psi_p, _, var_p = fu.prediction_at(t)   # (the gate: 3 sigma, 15 deg at least)
            if abs(math.remainder(psi_p - psi, 2 * math.pi)) <= max(math.radians(15.0),
                                                                    3.0 * math.sqrt(var_p)):
                fu.on_fix(fix)
            else:
                fu.judge_dvl(fix, psi_agrees=fu.judge_gyro(fix))
    return fu


@pytest.mark.parametrize("bias", [3.0, -3.0, 1.5])
def test_a_gyro_biased_by_rad_s_is_refused_by_the_sonars_fixes_and_the_dvl_is_not(bias):
    fu = _fly_estimator(bias, 5.0)
    assert fu.gyro_contradicted_t == pytest.approx(1.0)   # (the second fix)
    assert fu.dvl_contradicted_t is None
    assert not fu.on_gyro(GyroSample(5.005, bias))
    assert "the sonar contradicts the gyro since 1.00 s" in fu.last_gyro_refusal
    est = fu.propagate(5.01)   # (psi on the fixes alone: the gate takes them again)
    assert est.r == 0.0 and est.psi == 0.0 and est.fix_age_s == pytest.approx(0.01)
    assert est.status == "no depth yet"   # (not "gyro stale": refused, psi on the fixes)


@pytest.mark.parametrize("bias", [0.05, 0.1, -0.1])   # (0.2 and 0.5: test_gyro_bias.py)
def test_a_small_bias_the_fixes_correct_is_not_judged(bias):
    fu = _fly_estimator(bias, 20.0)
    assert fu.gyro_contradicted_t is None and fu.gyro_refused == 0
    assert fu.dvl_contradicted_t is None


def test_a_sign_flipped_gyro_is_refused_once_the_vehicle_turns():
    fu = _fly_estimator(0.0, 3.0, turn=0.05, scale=-1.0)   # (a 0.1 rad/s error: the fixes correct it)
    assert fu.gyro_contradicted_t is None
    fu = _fly_estimator(0.0, 3.0, turn=0.6, scale=-1.0)   # (1.2 rad/s)
    assert fu.gyro_contradicted_t is not None
    assert fu.dvl_contradicted_t is None


def test_the_refused_gyro_is_taken_again_on_fixes_over_a_turn_that_agree():
    fu = _fly_estimator(3.0, 2.0)
    assert fu.gyro_contradicted_t is not None
    # healthy again, the vehicle still: its samples agree, but a flipped sign would too
    fu = _fly_estimator(0.0, 5.0, fu=fu, t0=2.0)
    assert fu.gyro_contradicted_t is not None and not fu.gyro_retaken
    # flipped, turning: disagrees
    fu = _fly_estimator(0.0, 4.0, turn=0.3, scale=-1.0, fu=fu, t0=7.0)
    assert fu.gyro_contradicted_t is not None and not fu.gyro_retaken
    # healthy and turning: taken again after GYRO_RETAKE_FIXES fixes (the first judged one
    # the reference: the fixes' psi starts again at 0)
    fu = _fly_estimator(0.0, 0.5 * GYRO_RETAKE_FIXES + 0.5, turn=0.3, fu=fu, t0=11.0)
    assert fu.gyro_contradicted_t is None
    assert fu.gyro_retaken.startswith(f"gyro taken again: {GYRO_RETAKE_FIXES} sonar fixes")
    assert fu.on_gyro(GyroSample(20.0, 0.3))
    # and judged again: a bias back is refused again
    fu = _fly_estimator(3.0, 2.0, fu=fu, t0=20.0)
    assert fu.gyro_contradicted_t is not None
    fu.reset(30.0)   # (the operator's arm)
    assert fu.gyro_contradicted_t is None and fu.on_gyro(GyroSample(30.01, 0.0))
    assert GYRO_AGAINST_RAD_S > 0.5


# -- the flights ------------------------------------------------------------------------------

#: the paper's calm wall in a 0.1 m/s current towards it
CALM_CURRENT = parse_scenario(PAPER_CALM + """
[current]
speed_mps = 0.1
direction_deg = 0.0
""", "calm-current", "tests/test_gyro_verdict.py")

#: the faults from 10 s (SERVOING settled 2.44 m off the wall): the sign flipped; +3 rad/s;
#: 1e308 rad/s
FAULTS = {"flipped": lambda r: -r, "biased": lambda r: r + 3.0, "huge": lambda r: 1e308}
FAULT_S = 10.0
#: the flights, s: the verdict comes at 15.5 s (flipped: once the vehicle turns, 4 fixes that
#: cannot hold psi: WallEstimator._judge_gyro_bias), 11 s (biased)
SECONDS = 30.0


class _Faulty:
    """The link, its gyro samples from ``t0`` on as ``f`` makes them."""

    def __init__(self, link, t0: float, f) -> None:
        self.__dict__.update(_l=link, t0=t0, f=f)

    def __getattr__(self, name):
        return getattr(self._l, name)

    def poll(self):
        t0, f = self.t0, self.f
        return [dataclasses.replace(s, r=f(s.r)) if type(s) is GyroSample and s.t >= t0 else s
                for s in self._l.poll()]


def fly(fault: str, quiet: bool, seconds: float):
    """The flight (``quiet``: through the compiled quiet tick between frames): each tick's
    (t, mode, reason, tau, the estimate's x and psi), the true clearance of the sonar's point, the engine, the
    simulator."""
    sim, link, cfg = build(CALM_CURRENT, 1, "fix")
    polled = Polled(_Faulty(link, FAULT_S, FAULTS[fault]))
    eng = Engine(polled, cfg)
    assert eng.command({"op": "arm"})["ok"]
    rows = np.zeros((16, 8))
    records, clear = [], []
    eng.quiet_ticks = [0, 0]   # (flown compiled: before the fault, from it on)
    for _ in range(int(round(seconds / cfg.period_s))):
        link.advance(cfg.period_s)
        if quiet:
            rows, mode = quiet_step(eng, polled, rows)
            eng.quiet_ticks[eng.t >= FAULT_S] += mode is not None
        else:
            eng.tick()
        est = eng.estimate
        records.append((eng.t, eng.mode, eng.mode_reason, eng.tau.tolist(), est.x, est.psi))
        x, psi, z, yd, p = true_wall_state_and_sonar(sim.eta, sim.nu,
                                                     followed_wall(sim.world, sim.eta))
        clear.append(sim.world.clearance(np.asarray(p)))
    return records, np.array(clear), eng, sim


_FLIGHTS: dict = {}


def flight(fault: str, quiet: bool, seconds: float):
    key = (fault, quiet, seconds)
    if key not in _FLIGHTS:
        _FLIGHTS[key] = fly(fault, quiet, seconds)
    return _FLIGHTS[key]


def assert_gyro_judged(records, clear, eng, sim, fault: str):
    texts = [r[2] for r in records] + [a["text"] for a in eng.alerts]
    assert not any("contradicts the DVL" in s for s in texts), "the healthy DVL blamed"
    assert eng.fusion.dvl_contradicted_t is None
    named = ("beyond the gyros' rated" if fault == "huge" else "the sonar contradicts the gyro")
    assert any(named in s for s in texts), sorted(set(r[1] for r in records))
    assert eng.fusion.gyro_refused > 0
    fs = [r for r in records if r[1] == FAILSAFE]
    assert fs and "navigation stale: gyro" in fs[0][2], fs[:1]
    assert not sim.contacts, sim.contacts[:3]
    assert float(clear.min()) >= 2.0, float(clear.min())
    assert all(math.isfinite(r[4]) and math.isfinite(r[5]) for r in records if r[0] > 1.0)


@pytest.mark.parametrize("fault", ["flipped", "biased", "huge"])
def test_a_faulty_gyro_in_a_current_is_refused_and_named_tick_by_tick(fault):
    assert_gyro_judged(*flight(fault, False, SECONDS), fault)


@pytest.mark.parametrize("fault", ["flipped", "biased", "huge"])
def test_a_faulty_gyro_in_a_current_through_the_stretch_as_tick_by_tick(fault):
    got = flight(fault, True, SECONDS)
    assert_gyro_judged(*got, fault)
    ref = flight(fault, False, SECONDS)
    for i, (a, b) in enumerate(zip(ref[0], got[0])):
        assert repr(a) == repr(b), f"tick {i} (t = {a[0]:.2f} s) differs"   # (NaN: repr)
    before, after = got[2].quiet_ticks   # (SERVOING's calm ticks flown compiled; the flipped
    assert before > 300 and (after > 200 or fault != "flipped"), got[2].quiet_ticks   # gyro's
    # samples taken by the compiled intake until the verdict at 15.5 s; a refused one is the
    # Python tick's)


@pytest.mark.slow
@pytest.mark.parametrize("fault", ["flipped", "biased"])
def test_a_faulty_gyro_in_a_current_keeps_clear_for_160_s(fault):
    assert_gyro_judged(*flight(fault, False, 160.0), fault)


@pytest.mark.parametrize("quiet", [False, True])
def test_a_gyro_refused_for_its_range_is_named_at_once_in_lost_wall(quiet):
    """Every sample 1e308 rad/s from 10 s: the estimate's gyro goes stale at 10.5 s (LOST
    WALL, 0.5 s before the navigation FAILSAFE): its reason names the samples' refusal at
    once, not a bare "gyro stale"."""
    records = flight("huge", quiet, SECONDS)[0]
    lost = [r for r in records if r[1] == "LOST WALL"]
    assert lost and lost[0][2].startswith("estimate invalid: gyro stale 0.5 s, its samples "
                                          "refused: gyro sample +1e+308 rad/s refused: beyond "
                                          "the gyros' rated"), lost[:1]
