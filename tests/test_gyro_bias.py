"""A steady gyro bias the innovation gate cannot hold, judged on the fixes it refuses too
(core.fusion ``WallEstimator._judge_gyro_bias``, ``GYRO_BIAS_FIXES``): review 19's finding 1.

Before, the sonar's word on the gyro needed 1 rad/s of error: under a bias of 0.3-0.9 rad/s the
gate refused ~2 fixes in 3, the few the sonar's outranking took did not hold psi, the heading
settled ~115 deg per rad/s off while the estimate read ~0, and in tank-circuit 0.5 rad/s
reached the wall in SERVOING. Now :data:`GYRO_BIAS_FIXES` fixes in a row whose psi innovation
grew beyond 3 sigma the same way refuse the gyro (named, the navigation FAILSAFE keeping clear
on the sonar); a bias the gate takes every fix of (0.1 rad/s at 2 Hz) is not judged.

The flights: the simulator's own gyro bias (its sensors' state, so both paths read the same
samples) stepped at 10 s, or ramped 0.005 rad/s^2 towards 1.0: the paper's calm wall in a
0.1 m/s current and tank-circuit, tick by tick and as ``sonarservo run`` flies them
(compiled stretches between events), the two the same tick for tick.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from core.engine import Engine
from core.fusion import GYRO_BIAS_FIXES, WallEstimator
from core.messages import DvlSample, GyroSample
from core.modes import FAILSAFE, SERVOING
from sim.scenario import PAPER_CALM, TANK_CIRCUIT, build, parse_scenario


class _Fix:
    """A sonar fix as the estimator reads it."""

    def __init__(self, t: float, x: float, psi: float) -> None:
        self.t, self.x, self.psi, self.accepted = t, x, psi, True


def _fly(bias: float, seconds: float, outlier=lambda k: 0.0, gated: bool = True):
    """The estimator 2.5 m from a wall, still, a 100 Hz gyro reading ``bias``, 2 Hz fixes of
    psi 0 plus ``outlier(k)`` rad at the k-th: applied when the gate would take them on psi
    (``gated``: chi2 9.21 on the prediction's and the fix's psi variance; else every one),
    judged otherwise (as ``Engine._take_fix``). Returns the estimator and the fixes applied."""
    fu = WallEstimator()
    fu.on_dvl(DvlSample(0.0, 0.0, 0.0, 0.0))
    fu.on_gyro(GyroSample(0.0, bias))
    fu.propagate(0.0)
    fu.on_fix(_Fix(0.0, 2.5, 0.0))
    var_fix, applied = math.radians(1.0) ** 2, 0
    for k in range(1, int(round(seconds / 0.01)) + 1):
        t = 0.01 * k
        fu.on_gyro(GyroSample(t, bias))
        fu.on_dvl(DvlSample(t, 0.0, 0.0, 0.0))
        fu.propagate(t)
        if k % 50 == 0:
            fix = _Fix(t, 2.5, outlier(k // 50))
            _, psi_p, _, var_p = fu.prediction_at(t)
            d = math.remainder(psi_p - fix.psi, 2 * math.pi)
            if not gated or d * d <= 9.21 * (var_p + var_fix):
                applied += fu.on_fix(fix)
            else:
                fu.judge_dvl(fix, psi_agrees=fu.judge_gyro(fix))
    return fu, applied


@pytest.mark.parametrize("bias", [0.2, 0.3, -0.5, 0.9])
def test_a_steady_bias_the_gate_cannot_hold_is_refused_on_the_fixes_it_refuses(bias):
    fu, applied = _fly(bias, 5.0)
    assert fu.gyro_contradicted_t == pytest.approx(0.5 * GYRO_BIAS_FIXES)   # (the 4th fix)
    assert fu._gyro_against_rate == pytest.approx(bias, rel=0.01)
    assert fu.dvl_contradicted_t is None
    words = fu.gyro_verdict_words()
    assert f"{GYRO_BIAS_FIXES} fixes in a row turned the wall" in words
    assert f"a yaw rate {bias:+.2f} rad/s off" in words
    assert not fu.on_gyro(GyroSample(5.005, bias))
    assert fu.last_gyro_refusal.startswith("gyro sample refused: the sonar contradicts the gyro")
    assert fu.propagate(5.01).r == 0.0   # (psi on the fixes alone)
    # the same whether the fixes were applied (the gate of a wider figure) or refused
    fu2, applied2 = _fly(bias, 5.0, gated=False)
    assert applied == 6 and applied2 == 10   # (gated: none before the verdict, every one after)
    assert fu2.gyro_contradicted_t == fu.gyro_contradicted_t
    fu.reset(6.0)   # (the operator's arm: trusted again, the run forgotten)
    assert fu.gyro_contradicted_t is None and fu._gyro_bias_run == 0.0


@pytest.mark.parametrize("bias", [0.0, 0.05, -0.1])
def test_a_bias_the_gate_takes_every_fix_of_is_not_judged(bias):
    fu, applied = _fly(bias, 20.0)
    assert applied == 40 and fu.gyro_contradicted_t is None and fu._gyro_bias_run == 0.0


def test_a_healthy_gyros_outliers_and_a_short_run_are_not_judged():
    # a detector's outlier fix (5 deg, one in three; two in a row): its innovation grows one way
    # and back the other at the next fix, whether it was applied or refused
    for outlier in (lambda k: math.radians(5.0) * (k % 3 == 0),
                    lambda k: math.radians(-5.0) * (k % 5 in (1, 2))):
        for gated in (True, False):
            assert _fly(0.0, 20.0, outlier, gated)[0].gyro_contradicted_t is None
    # a bias for one fix fewer than the run, then fixes that agree: the run ends
    fu, _ = _fly(0.0, 10.0, lambda k: -0.15 * min(k, GYRO_BIAS_FIXES - 1))
    assert fu.gyro_contradicted_t is None and fu._gyro_bias_run == 0.0


# -- the flights ------------------------------------------------------------------------------

#: the paper's calm wall in a 0.1 m/s current towards it; tank-circuit (its corners turned)
SCENARIOS = {"current": PAPER_CALM + "\n[current]\nspeed_mps = 0.1\ndirection_deg = 0.0\n",
             "tank": TANK_CIRCUIT}
#: the bias's start, s (SERVOING settled), and the flights' length
BIAS_S, SECONDS = 10.0, 30.0
#: the ramp's rate, rad/s^2 (to 1.0 rad/s), its flight's length: refused at ~0.15 rad/s
RAMP, RAMP_SECONDS = 0.005, 50.0


class _Watch:
    """``on_tick`` of a flight: each tick's time, the true clearance of the sonar's point, the
    thrust and the mode (a stretch's ticks from its records)."""

    def __init__(self, sim) -> None:
        self.sim, self.t, self.clear, self.tau, self.modes = sim, [], [], [], []

    def _add(self, t, eta, nu, tau) -> None:
        from sim.truth import followed_wall, true_wall_state_and_sonar
        world = self.sim.world
        p = true_wall_state_and_sonar(eta, nu, followed_wall(world, eta))[4]
        self.t.append(float(t))
        self.clear.append(world.clearance(np.asarray(p)))
        self.tau.append(np.array(tau))

    def __call__(self, e) -> None:
        self._add(e.t, self.sim.eta, self.sim.nu, e.tau.copy())
        if not self.modes or self.modes[-1][1:] != (e.mode, e.mode_reason):
            self.modes.append((round(e.t, 6), e.mode, e.mode_reason))

    def stretch_room(self, e, sp_out: np.ndarray) -> int:
        sp = e.follower.setpoint
        sp_out[0], sp_out[1], sp_out[2], sp_out[3] = sp.x_d, sp.psi_d_deg, sp.z_d, sp.ydot_d
        return 10 ** 9

    def on_stretch(self, recs: np.ndarray, fixes=()) -> None:
        from sim.stretch import RECORD_COLUMNS
        s0 = RECORD_COLUMNS.index("state0")
        for r in recs:
            self._add(r[0], r[s0:s0 + 6], r[s0 + 6:s0 + 12], r[10:14])


def fly(name: str, how: str, fidelity: str, ramp: bool = False, bias: float = 0.0) -> dict:
    """The scenario ``name`` flown ``how`` ("tick" or "stretch": compiled stretches between
    events, as ``sonarservo run``) at ``fidelity``, the simulator's gyro biased by ``bias``
    rad/s from :data:`BIAS_S` (``ramp``: :data:`RAMP` rad/s^2 towards 1.0 in 0.1 s steps)."""
    from core.clock import run_lockstep as run_per_tick
    from sim.sensors import _GYRO_BIAS
    from sim.stretch import StretchStats, run_lockstep
    sim, link, cfg = build(parse_scenario(SCENARIOS[name], name, "test"), 1, fidelity)
    eng = Engine(link, cfg)
    alerts: list = []
    raise_alert = eng._alert
    eng._alert = lambda level, msg: (alerts.append((round(eng.t, 6), level, msg)),
                                     raise_alert(level, msg))[1]
    if how == "tick":
        eng.calm_ticks = False
    assert eng.command({"op": "arm"})["ok"]
    watch, stats, st = _Watch(sim), StretchStats(), sim.sensors._st
    seconds = RAMP_SECONDS if ramp else SECONDS
    steps = [BIAS_S] + ([BIAS_S + 0.1 * k for k in range(1, int((seconds - BIAS_S) / 0.1))]
                        if ramp else []) + [seconds]
    t0, added = 0.0, 0.0
    for t in steps:
        if how == "tick":
            run_per_tick(eng, link, t - t0, watch)
        else:
            run_lockstep(eng, link, t - t0, watch, stats=stats)
        t0 = t
        want = min(1.0, RAMP * (t - BIAS_S)) if ramp else bias
        st[_GYRO_BIAS] += want - added   # (the simulator's gyro: both paths' samples)
        added = want
    return {"t": np.array(watch.t), "clear": np.array(watch.clear),
            "tau": np.array(watch.tau), "modes": watch.modes, "alerts": alerts,
            "contacts": len(sim.contacts), "stretched": stats.stretched, "engine": eng}


_FLIGHTS: dict = {}


def flight(*key) -> dict:
    if key not in _FLIGHTS:
        _FLIGHTS[key] = fly(*key[:3], **dict(key[3:]))
    return _FLIGHTS[key]


def assert_bias_judged(f: dict, after_s: float) -> None:
    """The gyro refused and named by the sonar within ``after_s`` of the bias's start, the
    FAILSAFE keeping clear on the sonar naming it, the DVL not blamed, no contact."""
    eng = f["engine"]
    t = eng.fusion.gyro_contradicted_t
    assert t is not None and BIAS_S < t <= BIAS_S + after_s, t
    assert eng.fusion.dvl_contradicted_t is None
    texts = [m[2] for m in f["modes"]] + [a[2] for a in f["alerts"]]
    assert not any("contradicts the DVL" in s for s in texts), "the healthy DVL blamed"
    assert any(s.startswith("gyro refused: the sonar contradicts the gyro") for s in texts)
    fs = [m for m in f["modes"] if m[1] == FAILSAFE]
    assert fs and "navigation stale: gyro" in fs[0][2] and "keeping clear of the wall on the "\
        "sonar" in fs[0][2], f["modes"]
    assert [m[1] for m in f["modes"] if m[0] < t] [-1] == SERVOING   # (until the verdict)
    assert f["contacts"] == 0 and float(f["clear"].min()) >= 2.0, float(f["clear"].min())


def assert_same(tick: dict, stretched: dict) -> None:
    assert stretched["stretched"] > 0
    assert stretched["modes"] == tick["modes"]
    assert stretched["alerts"] == tick["alerts"]
    np.testing.assert_array_equal(stretched["clear"], tick["clear"])
    np.testing.assert_array_equal(stretched["tau"], tick["tau"])


@pytest.mark.parametrize("name, bias", [("current", 0.3), ("tank", 0.5)])
def test_a_steady_bias_in_a_current_and_in_the_tank_is_refused_tick_by_tick(name, bias):
    assert_bias_judged(flight(name, "tick", "fix", ("bias", bias)), 2.5)


@pytest.mark.parametrize("name, bias", [("current", 0.3), ("tank", 0.5)])
def test_a_steady_bias_through_the_stretch_as_tick_by_tick(name, bias):
    got = flight(name, "stretch", "fix", ("bias", bias))
    assert_bias_judged(got, 2.5)
    assert_same(flight(name, "tick", "fix", ("bias", bias)), got)


def test_a_steady_bias_in_the_tank_at_image_fidelity_is_refused():
    assert_bias_judged(flight("tank", "tick", "image", ("bias", 0.5)), 2.5)


def test_a_bias_ramped_towards_1_rad_s_is_refused_at_what_the_gate_cannot_hold():
    tick = flight("current", "tick", "fix", ("ramp", True))
    assert_bias_judged(tick, 0.2 / RAMP)   # (refused before 0.2 rad/s)
    assert tick["engine"].fusion._gyro_against_rate == pytest.approx(0.15, abs=0.03)
    assert_same(tick, flight("current", "stretch", "fix", ("ramp", True)))
