"""The navigation intake's gates on evidence of trouble (safety review 15, findings 2, 6, 7):
a DVL sample the vehicle cannot have is refused (a dropout), not dead-reckoned into metres
of false distance; a surge fault's cut needs the sonar not to disagree; the depth gate takes a
moved depth only from refused samples that agree with each other, and only a sample taken
refreshes a device's age (the navigation watchdog's).

Each flight has its disturbance: a 0.1 m/s current into the wall, the faulty samples. The
figures of the code before these gates are in the tests' comments ("before: ...").
"""
from __future__ import annotations

import dataclasses
import math
import random
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.control import NominalModel
from core.engine import Engine
from core.fusion import WallEstimator
from core.limits import DVL_SAMPLE_NOISE_MPS, vehicle_velocity_bounds
from core.messages import DepthSample, DvlSample
from core.modes import FAILSAFE
from flights import Polled
from sim.scenario import BUILTINS, build, parse_scenario
from sim.truth import followed_wall, true_wall_state_and_sonar

#: paper-calm with a 0.1 m/s current into the wall (the review's calm_current)
CALM_CURRENT = parse_scenario(BUILTINS["paper-calm"] + "\n[current]\nspeed_mps = 0.1\n"
                              "direction_deg = 0.0\n", "calm-current", "test")


def fly(seconds: float, change=None, quiet: bool = False, sc=CALM_CURRENT, faults=None,
        config=None):
    """Fly ``sc`` at fix fidelity, seed 1, armed at 0 s, for ``seconds``; ``change(eng,
    samples)`` may alter a tick's samples. ``quiet``: the ticks without a sonar detection
    through the compiled quiet tick (``Engine.quiet_tick``, the stretch's), else every tick
    ``Engine.tick``. Returns the engine, the simulator, the closest sonar clearance (m), the
    largest true depth error (m) and every tick's (mode, thrust). ``config``: EngineConfig
    fields replaced (a dict)."""
    from core.sample_rows import rows_of_samples
    if faults:
        from sim.faults import parse_faults
        sc = dataclasses.replace(sc, faults=parse_faults(list(faults), seconds))
    sim, link, cfg = build(sc, 1, "fix")
    if config:
        cfg = dataclasses.replace(cfg, **config)
    polled = Polled(link)
    eng = Engine(polled, cfg)
    assert eng.command({"op": "arm"})["ok"]
    closest, dz, ticks, rows = math.inf, 0.0, [], np.zeros((16, 8))
    for _ in range(int(round(seconds / cfg.period_s))):
        link.advance(cfg.period_s)
        samples = link.poll()
        if change is not None:
            samples = change(eng, list(samples))
        got = rows_of_samples(samples, rows) if quiet else None
        if got is None:
            polled.__dict__["pending"] = samples
            eng.tick()
        else:
            rows = got[0]
            eng.quiet_tick(rows, got[1])
        x, psi, z, _, p = true_wall_state_and_sonar(sim.eta, sim.nu,
                                                    followed_wall(sim.world, sim.eta))
        closest = min(closest, sim.world.clearance(np.asarray(p)))
        if math.isfinite(eng.estimate.z):
            dz = max(dz, abs(eng.estimate.z - z))
        ticks.append((eng.mode, tuple(float(v) for v in eng.tau)))
    return eng, sim, closest, dz, ticks


def dvl_spike(u: float, at_s: float):
    """One DVL sample's surge velocity replaced by ``u`` (m/s) at ``at_s``."""
    done = [False]

    def change(eng, samples):
        for i, s in enumerate(samples):
            if type(s) is DvlSample and not done[0] and s.t >= at_s:
                done[0] = True
                samples[i] = dataclasses.replace(s, u=u)
        return samples
    return change


def alert_texts(eng):
    return [a["text"] for a in eng.alerts]


# -- the DVL's physics gate -----------------------------------------------------------------

def test_the_reference_vehicles_bounds_from_its_nominal_model():
    speed, accel, noise = vehicle_velocity_bounds(NominalModel.from_params())
    # 1.5 x the terminal speeds 0.72, 0.32, 0.44 m/s, plus 1 m/s of water
    assert np.allclose(speed, (2.084, 1.478, 1.660), atol=1e-3)
    assert np.allclose(accel, (7.50, 6.37, 5.82), atol=1e-2)
    assert noise == DVL_SAMPLE_NOISE_MPS
    # far inside the data sheet's +-20 m/s (core.limits.DVL_VELOCITY)
    assert max(speed) < 20.0 / 5


def test_dvl_samples_the_vehicle_cannot_have_are_refused_as_dropouts():
    fu = WallEstimator()
    fu.set_vehicle_bounds(*vehicle_velocity_bounds(NominalModel.from_params()))
    assert fu.on_dvl(DvlSample(0.0, 0.2, 0.0, 0.0, valid=True))
    assert fu.on_dvl(DvlSample(0.2, 0.3, 0.01, 0.0, valid=True))
    # within the speed bound, a change no thrust and drag make in 0.1 s
    assert not fu.on_dvl(DvlSample(0.3, 0.3, -1.2, 0.0, valid=True))
    assert fu.last_dvl_refusal == ("DVL sample v -1.20 m/s refused: -1.21 m/s from the last "
                                   "taken 0.10 s before; the vehicle changes it by 0.69 m/s "
                                   "at most")
    # beyond the speed bound (within the data sheet's): refused, the last one held
    assert not fu.on_dvl(DvlSample(0.4, -12.0, 0.0, 0.0, valid=True))
    assert "u -12.00 m/s refused: beyond the vehicle's 2.08 m/s" in fu.last_dvl_refusal
    assert fu._dvl.t == 0.2 and fu._dvl_lost_t is None   # a dropout, not a lost bottom lock
    assert fu.on_dvl(DvlSample(0.6, 0.3, -1.2, 0.0, valid=True))   # (0.4 s: possible)
    assert fu.on_dvl(DvlSample(0.8, 0.3, -1.4, 0.0, valid=True))
    assert fu.dvl_refused == 2
    est = fu.propagate(1.0)
    assert est.v == -1.4
    # a lost bottom lock is as before
    assert not fu.on_dvl(DvlSample(1.2, math.nan, math.nan, math.nan, valid=False))
    assert fu._dvl_lost_t == 1.2 and fu.dvl_refused == 2


def test_without_bounds_the_estimator_takes_any_finite_sample():
    fu = WallEstimator()
    assert fu.on_dvl(DvlSample(0.0, 0.2, 0.0, 0.0, valid=True))
    assert fu.on_dvl(DvlSample(0.0, -12.0, 0.0, 0.0, valid=True))   # (same time: dt 0)


@pytest.mark.parametrize("u", [-12.0, -5.0, -2.0])
def test_one_dvl_spike_in_a_current_gives_no_failsafe_and_no_contact(u):
    # -2 m/s is within the speed bound: the acceleration bound refuses it. Fails without the
    # gate (this flight, bounds unset): -12 m/s: 40 fixes rejected, LOST WALL at 12.5 s, the
    # sonar 0.03 m from the wall; -5: LOST WALL at 13.0 s, 1.48 m; -2: LOST WALL 13.0-22.7 s.
    # The review's flight (the spike at 60 s, to 100 s): FAILSAFE "surge not responding
    # (pushed astern ...); opening at 0.90 m/s at 4.33 m from the wall: disarmed" at 61.6 s
    # (true x 1.97 m), 352 hull contacts from 70.7 s
    eng, sim, closest, _, ticks = fly(30.0, dvl_spike(u, 10.0))
    assert not sim.contacts
    assert {m for m, _ in ticks[int(12.0 / eng.config.period_s):]} == {"SERVOING"}
    assert closest > 2.0
    assert eng.fusion.dvl_refused == 1
    assert any(t.startswith(f"DVL sample u {u:+.2f} m/s refused") for t in alert_texts(eng))
    assert eng.fixes_rejected == 0   # the estimate never left the sonar's wall


def test_a_dvl_spike_breaks_the_quiet_tick_into_python_with_the_same_flight():
    a = fly(14.0, dvl_spike(-12.0, 10.0))
    b = fly(14.0, dvl_spike(-12.0, 10.0), quiet=True)
    assert a[4] == b[4]
    assert a[0].fusion.dvl_refused == b[0].fusion.dvl_refused == 1
    assert alert_texts(a[0]) == alert_texts(b[0])


def test_a_dvl_giving_only_implausible_samples_goes_stale():
    # every DVL sample from 10 s 3 m/s astern: refused, the DVL's age grows, the watchdog's
    # FAILSAFE names the DVL (before: taken, nav fresh, the estimate carried off the wall)
    def change(eng, samples):
        return [dataclasses.replace(s, u=-3.0) if type(s) is DvlSample and s.t >= 10.0 else s
                for s in samples]
    eng, sim, _, _, ticks = fly(13.0, change)
    assert eng.mode == FAILSAFE and "dvl" in eng.mode_reason
    modes = [m for m, _ in ticks]
    first = modes.index(FAILSAFE) * eng.config.period_s
    assert 10.7 < first < 11.2, first   # (the last sample taken at 9.8 s; stale after 1 s)


# -- the surge fault's cut and the sonar --------------------------------------------------

def test_dvl_spike_that_fools_the_surge_monitor_is_overruled_by_the_sonar_near_the_wall():
    # three DVL samples of u -1.4 m/s at 10 s (each within the vehicle's physics: taken; the
    # true one after them is not, +1.74 m/s in 0.2 s, so the last wrong one is held): the
    # estimate runs 1 m off the wall and the surge monitor would read "pushed astern,
    # opening". Before the session-15 mends: FAILSAFE, disarmed at 11.58 s, and the current
    # drifted the hull onto the wall from 22.17 s (155 contacts by 30 s). Session 15: the
    # sonar's strong fix, which the innovation gate rejects against the wrong estimate, puts
    # the wall nearer than the distance held: the sonar outranks the estimate
    # (ModeLadder._sonar_outranks) before the surge monitor's verdict, so neither the alarm
    # nor the cut comes (the surge cut's own sonar guard, evasion.sonar_disagrees, is the
    # second line behind it, for a fix beyond the distance held). Session 16: the fixes at
    # 10.5 and 11.0 s both contradict the dead reckoning the same way (the held sample): the
    # sonar's word refuses the DVL (WallEstimator._judge_dvl_by_fix); TOO NEAR on the widened
    # sigma, then the navigation FAILSAFE keeps clear on the sonar (no disarm, no cut).
    # Session 17: the fixes of 12.0-13.0 s agree with the DVL again and take it again at
    # 13.0 s (_retest_dvl); the FAILSAFE stays latched until an arm
    def change(eng, samples):
        return [dataclasses.replace(s, u=-1.4) if type(s) is DvlSample and 10.0 <= s.t < 10.5
                else s for s in samples]
    eng, sim, closest, _, ticks = fly(28.0, change)
    assert not sim.contacts and closest > 1.5
    assert not [a for a in eng.alerts if "surge not responding" in a["text"]]
    taken = [a["text"] for a in eng.alerts if "the sonar outranks the estimate" in a["text"]]
    assert taken and taken[0].startswith("fix at 10.50 s taken against the estimate: 256 inliers")
    # (the spike's last samples move the estimate off again by less than max_jump_x_m: the
    # next strong near fixes beyond the gate are taken once the fix before agrees, session 16)
    assert all("confirmed by the fix before" in a for a in taken[1:]), taken
    assert any("the sonar contradicts the DVL since 11.00 s" in t for t in alert_texts(eng))
    assert eng.mode == FAILSAFE and "keeping clear of the wall on the sonar" in eng.mode_reason
    assert any(t.startswith("DVL taken again: 3 sonar fixes in a row to 13.00 s")
               for t in alert_texts(eng))
    assert eng.link.armed


# -- the depth gate -------------------------------------------------------------------------

def test_depth_gate_takes_no_random_depth():
    # the review's probe: 10 s of a depth sensor's noise between -5 and +20 m
    # (before: 8 of 100 taken, "depth moved +15.14 m and stayed for 1.0 s")
    fu = WallEstimator()
    t = 0.0
    for _ in range(20):
        assert fu.on_depth(DepthSample(t=t, z=0.75))
        t += 0.1
    rng = random.Random(1)
    taken = []
    for _ in range(100):
        z = rng.uniform(-5.0, 20.0)
        if fu.on_depth(DepthSample(t=t, z=z)):
            taken.append(z)
        t += 0.1
    # none as a move; one landed within the 0.25 m gate of the true depth in the run's first
    # second (a spike's end is taken so) and is no further off than that
    assert fu.depth_jumps == 0 and len(taken) == 1 and abs(taken[0] - 0.75) < 0.25
    assert "disagree with each other" in fu.last_depth_refusal
    # the sensor back: taken within the gate as it stood at the first refusal, once two
    # samples agree (the run is older than depth_reacquire_s)
    assert not fu.on_depth(DepthSample(t=t, z=0.80))
    assert fu.on_depth(DepthSample(t=t + 0.1, z=0.79))
    assert fu._depth_refused_since is None


def test_depth_outliers_both_ways_are_not_a_move():
    # depth_spikes' +-1 m at probability 1: a long same-sign run agrees, but the run has
    # disagreed before: nothing taken
    fu = WallEstimator()
    fu.on_depth(DepthSample(t=0.0, z=0.75))
    signs = [1, -1] + [1] * 30
    for i, sg in enumerate(signs):
        assert not fu.on_depth(DepthSample(t=0.1 * (i + 1), z=0.75 + sg))


def test_depth_that_moved_and_stayed_is_taken_with_its_samples_named():
    fu = WallEstimator()
    fu.on_depth(DepthSample(t=0.0, z=0.75))
    taken = [fu.on_depth(DepthSample(t=0.1 * (i + 1), z=1.25 + 0.01 * (i % 2)))
             for i in range(12)]
    assert taken == [False] * 10 + [True, True]
    assert fu.depth_jumps == 1
    assert fu.last_depth_refusal == ("depth moved +0.50 m and stayed for 1.0 s: taken (11 "
                                     "refused samples agreeing with each other)")


def test_depth_garbage_fails_safe_instead_of_a_metre_of_heave():
    # the review's depth_garbage: every depth sample +-1 m off (p 1) from 10 s; before: the
    # depth error 1.03 m in SERVOING, no mode change. Now the refused samples do not keep the
    # depth fresh: the watchdog's FAILSAFE names it, the depth never taken wrong
    faults = [{"kind": "depth_spikes", "start_s": 10.0, "duration_s": 10.0,
               "probability": 1.0, "magnitude_m": 1.0}]
    eng, sim, _, dz, ticks = fly(16.0, faults=faults, sc=parse_scenario(
        BUILTINS["paper-calm"], "paper-calm", "test"))
    assert dz < 0.1
    assert eng.mode == FAILSAFE and "depth" in eng.mode_reason
    assert not sim.contacts


def test_refused_depth_samples_do_not_keep_the_depth_fresh():
    # the review's probe_depth_nan: only NaN depths from 10 s (before: 20 s never stale)
    def change(eng, samples):
        return [DepthSample(s.t, math.nan) if type(s) is DepthSample and s.t >= 10.0 else s
                for s in samples]
    eng, _, _, _, ticks = fly(12.0, change)
    assert eng.mode == FAILSAFE and "depth" in eng.mode_reason
    first = [m for m, _ in ticks].index(FAILSAFE) * eng.config.period_s
    assert 10.8 < first < 11.5, first


# -- the sonar's word on the DVL: a slow bias inside the physics bounds ----------------------

def dvl_bias(bias_mps: float, over_s: float, at_s: float = 10.0, until_s: float = math.inf,
             arm_at_s: float = math.inf):
    """Every valid DVL sample's surge velocity less a bias grown linearly from 0 at ``at_s``
    to ``bias_mps`` (m/s) over ``over_s`` and kept (to ``until_s``, then none): a drift each
    sample of which the physics gate takes (0.45 m/s^2 against the vehicle's 7.5), astern:
    the estimate opens from the wall the vehicle closes. The operator arms at ``arm_at_s``."""
    armed = [False]

    def change(eng, samples):
        if not armed[0] and eng.t >= arm_at_s:
            armed[0] = True
            assert eng.command({"op": "arm"})["ok"]
        return [dataclasses.replace(s, u=s.u - bias_mps * min(1.0, (s.t - at_s) / over_s))
                if type(s) is DvlSample and s.valid and at_s <= s.t < until_s else s
                for s in samples]
    return change


def _fix(t, x):
    """An accepted fix at ``t`` s putting the wall ``x`` m away, facing it."""
    return SimpleNamespace(t=t, x=x, psi=0.0, accepted=True)


def _bounded_estimator() -> WallEstimator:
    """An estimator with the reference vehicle's DVL bounds, the DVL still at 0 s and a fix
    at 2.5 m then."""
    fu = WallEstimator()
    fu.set_vehicle_bounds(*vehicle_velocity_bounds(NominalModel.from_params()))
    fu.on_dvl(DvlSample(0.0, 0.0, 0.0, 0.0, valid=True))
    fu.propagate(0.0)
    assert fu.on_fix(_fix(0.0, 2.5), (1e-4, 1e-4))
    return fu


def _fly_to(fu, t0, t1, u, take=None):
    """DVL samples of surge ``u`` m/s every 0.02 s from ``t0`` to ``t1`` (each taken, or not,
    as ``take`` says: None, either), the estimate propagated to each."""
    for k in range(int(round((t1 - t0) / 0.02))):
        t = t0 + 0.02 * (k + 1)
        got = fu.on_dvl(DvlSample(t, u, 0.0, 0.0, valid=True))
        assert take is None or got is take
        fu.propagate(t)


def test_the_sonar_contradicting_the_dead_reckoning_refuses_the_dvl():
    fu = _bounded_estimator()
    fix = _fix

    def fly_to(t0, t1, u):
        _fly_to(fu, t0, t1, u)
    fly_to(0.0, 0.5, -0.5)           # the DVL: opening at 0.5 m/s; the sonar: not moving
    assert fu.on_fix(fix(0.5, 2.5), (1e-4, 1e-4))
    assert fu._dvl_against_run == 1.0 and fu._dvl_against_t == 0.0
    fly_to(0.5, 1.0, -0.5)
    assert fu.on_dvl(DvlSample(1.0, -0.5, 0.0, 0.0, valid=True))
    assert fu.on_fix(fix(1.0, 2.5), (1e-4, 1e-4))   # the second in a row: the verdict
    assert fu._dvl_against_t == 1.0 and abs(fu._dvl_against_rate - 0.5) < 0.05
    assert not fu.on_dvl(DvlSample(1.1, -0.5, 0.0, 0.0, valid=True))
    assert fu.last_dvl_refusal.startswith("DVL sample refused: the sonar contradicts the DVL "
                                          "since 1.00 s (2 fixes in a row put the wall nearer "
                                          "than dead-reckoned, a distance rate +0.50 m/s off)")
    assert fu._dvl.t == 1.0 and fu._dvl_lost_t is None   # a dropout: the DVL goes stale
    fu.reset(1.2)   # the operator's arm: the DVL trusted again
    assert fu.on_dvl(DvlSample(1.2, -0.5, 0.0, 0.0, valid=True))
    assert fu._dvl_against_run == 0.0 and fu._dvl_against_t == 0.0


def test_fixes_that_agree_with_the_dead_reckoning_leave_the_dvl_alone():
    fu = WallEstimator()
    fu.set_vehicle_bounds(*vehicle_velocity_bounds(NominalModel.from_params()))
    fu.on_dvl(DvlSample(0.0, 0.2, 0.0, 0.0, valid=True))
    fu.propagate(0.0)
    for k in range(40):   # closing at 0.2 m/s on the DVL and on the sonar alike
        t = 0.5 * k
        for j in range(25):
            tt = t - 0.5 + 0.02 * (j + 1)
            if tt > 0.0:
                fu.on_dvl(DvlSample(tt, 0.2, 0.0, 0.0, valid=True))
                fu.propagate(tt)
        assert fu.on_fix(SimpleNamespace(t=t, x=4.0 - 0.2 * t + 0.01 * (-1) ** k, psi=0.0,
                                 accepted=True), (1e-4, 1e-4))
    assert fu._dvl_against_run == 0.0 and fu._dvl_against_t == 0.0 and fu.dvl_refused == 0


@pytest.mark.parametrize("quiet", [False, True])
def test_a_slow_dvl_bias_in_a_current_is_refused_on_the_sonar_and_keeps_clear(quiet):
    # 0.9 m/s of surge bias grown over 2 s from 10 s (each sample within the physics gate),
    # a 0.1 m/s current into the wall. Before (7db5acb): the estimate opened 0.5 m from the
    # sonar's wall between fixes, every fix or two taken against it, the sonar 0.95 m from
    # the wall (inside the 1 m standoff, no TOO NEAR: the estimate said 1.56 m) at 15.5 s,
    # LOST WALL three times in 60 s (21.5, 33.0, 47.0 s: the fan off the wall); at image
    # fidelity LOST WALL at 59 s with the true distance 0.66 m and the estimate 3.36 m.
    # Now the second contradicting fix (11.5 s) refuses the DVL: stale 1 s later, the
    # navigation FAILSAFE keeps clear of the wall on the sonar, its fixes taken (the estimate's
    # variance grows at the rate found wrong: 1 fix rejected, 51 before), closest 1.43 m
    eng, sim, closest, _, ticks = fly(40.0, dvl_bias(0.9, 2.0), quiet=quiet)
    assert not sim.contacts
    assert closest > 1.3, closest
    assert eng.fixes_rejected <= 2
    modes = [m for m, _ in ticks]
    first = modes.index(FAILSAFE) * eng.config.period_s
    assert 12.0 < first < 13.0, first
    assert set(modes[int(first / eng.config.period_s):]) == {FAILSAFE}
    assert "dvl" in eng.mode_reason and "keeping clear of the wall on the sonar" in eng.mode_reason
    # the FAILSAFE's reason names the verdict (before: "navigation stale: dvl 1.02 s old")
    assert eng.mode_reason.startswith("navigation stale: dvl 1.02 s old, its samples refused: "
                                      "the sonar contradicts the DVL since 11.50 s")
    assert any("the sonar contradicts the DVL" in t for t in alert_texts(eng))
    # a bias that stays: the re-test never takes it again (each fix 0.56 m/s off)
    assert eng.fusion._dvl_against_t > 10.0
    assert not any(t.startswith("DVL taken again") for t in alert_texts(eng))
    assert eng.fusion._dvl_sh_agree == 0.0 and eng.fusion.dvl_refused > 100


#: the bias's flight of the re-test: 0.9 m/s over 2 s from 10 s, ended at 14 s; the operator
#: arms at 20 s
BIAS_ENDED = dict(bias_mps=0.9, over_s=2.0, until_s=14.0, arm_at_s=20.0)


@pytest.mark.parametrize("quiet", [False, True])
def test_a_dvl_bias_that_ends_is_taken_again_on_the_sonars_fixes(quiet):
    # before: refused until the operator's arm (the arm excused the DVL's staleness: its
    # samples refused by the verdict alone). Now the refused samples are re-tested on every
    # fix (the verdict's own statistic): the bias ends at 14 s, the fixes of 14.5, 15.0 and
    # 15.5 s agree with the samples (within 0.3 m/s), and the DVL is taken again at 15.5 s with
    # a warning; the FAILSAFE, latched, keeps clear on the sonar until the arm at 20 s, which
    # needs no excuse (the DVL is live) and flies on SERVOING; 0.1 m/s into the wall throughout
    eng, sim, closest, _, ticks = fly(40.0, dvl_bias(**BIAS_ENDED), quiet=quiet)
    assert not sim.contacts and closest > 1.3, closest
    dt = eng.config.period_s
    modes = [m for m, _ in ticks]
    first = modes.index(FAILSAFE) * dt
    assert 12.0 < first < 13.0, first
    assert set(modes[int(first / dt):int(20.0 / dt)]) == {FAILSAFE}   # (latched to the arm)
    back = [a for a in eng.alerts if a["text"].startswith("DVL taken again")]
    assert len(back) == 1 and back[0]["level"] == "warning"
    assert 15.5 <= back[0]["t"] < 16.0
    assert back[0]["text"].startswith("DVL taken again: 3 sonar fixes in a row to 15.50 s agree "
                                      "with its samples")
    assert "refused since the sonar's verdict of 11.50 s" in back[0]["text"]
    assert back[0]["text"].endswith("the FAILSAFE stays latched until the operator's arm")
    assert eng.fusion.dvl_contradicted_t is None and eng.fusion._dvl_sh_agree == 0.0
    assert eng.mode == "SERVOING" and set(modes[int(21.0 / dt):]) == {"SERVOING"}
    assert "navigation stale" not in eng.mode_reason


def test_an_arm_ends_a_verdict_in_force_and_a_bias_that_stays_is_refused_again():
    # the bias kept; the operator arms at 20 s while the verdict is in force: the arm excuses
    # the DVL's staleness (its samples refused by the verdict alone) and says it ends the
    # verdict; the next fixes judge the DVL again and refuse it again: FAILSAFE again, named
    eng, sim, closest, _, ticks = fly(30.0, dvl_bias(0.9, 2.0, arm_at_s=20.0))
    assert not sim.contacts and closest > 1.3, closest
    dt = eng.config.period_s
    modes = [m for m, _ in ticks]
    assert modes[int(20.0 / dt)] == "SEARCHING"
    assert FAILSAFE in modes[int(20.0 / dt):] and eng.mode == FAILSAFE
    against = eng.fusion.dvl_contradicted_t
    assert against is not None and 20.0 < against < 25.0, against
    assert eng.mode_reason.startswith("navigation stale: dvl 1.0")
    assert f"its samples refused: the sonar contradicts the DVL since {against:.2f} s" \
        in eng.mode_reason
    assert not any(t.startswith("DVL taken again") for t in alert_texts(eng))


def test_the_dvl_retest_counts_only_fixes_that_agree_in_a_row():
    fu = _bounded_estimator()
    fix = _fix

    def fly_to(t0, t1, u, take=None):
        _fly_to(fu, t0, t1, u, take)
    for t in (0.5, 1.0):   # the DVL: opening at 0.5 m/s; the sonar: not moving
        fly_to(t - 0.5, t, -0.5)
        assert fu.on_fix(fix(t, 2.5), (1e-4, 1e-4))
    assert fu.dvl_contradicted_t == 1.0
    x, t = 2.5, 1.0
    # the first fix after the verdict only begins the re-test (its reference)
    fly_to(t, t + 0.5, -0.5, take=False); t += 0.5
    fu.on_fix(fix(t, x), (1e-4, 1e-4))
    assert fu._dvl_sh_agree == 0.0 and fu._dvl_sh_ref_t == t
    fly_to(t, t + 0.5, -0.5, take=False); t += 0.5   # still 0.5 m/s off: no agreement
    fu.on_fix(fix(t, x), (1e-4, 1e-4))
    assert fu._dvl_sh_agree == 0.0 and abs(fu._dvl_sh_err - 0.5) < 0.05
    for n in (1, 2):   # the DVL mended: the fixes agree, two in a row
        fly_to(t, t + 0.5, -0.1, take=False); t += 0.5
        x += 0.05       # the sonar: opening 0.1 m/s as the DVL says
        fu.on_fix(fix(t, x), (1e-4, 1e-4))
        assert fu._dvl_sh_agree == n and fu.dvl_contradicted_t == 1.0
    fly_to(t, t + 0.5, -0.5, take=False); t += 0.5   # one more off: the count starts again
    fu.on_fix(fix(t, x), (1e-4, 1e-4))
    assert fu._dvl_sh_agree == 0.0 and fu.dvl_contradicted_t == 1.0
    for n in (1, 2):
        fly_to(t, t + 0.5, 0.0, take=False); t += 0.5
        fu.on_fix(fix(t, x), (1e-4, 1e-4))
        assert fu._dvl_sh_agree == n and not fu.dvl_retaken
    # the third in a row, refused by the gate (judged only): counted, not taken on it
    fly_to(t, t + 0.5, 0.0, take=False); t += 0.5
    fu.judge_dvl(fix(t, x), (1e-4, 1e-4))
    assert fu._dvl_sh_agree == 3 and fu.dvl_contradicted_t == 1.0
    fly_to(t, t + 0.5, 0.0, take=False); t += 0.5   # the fourth, applied: taken again
    assert fu.on_fix(fix(t, x), (1e-4, 1e-4))
    assert fu.dvl_contradicted_t is None and fu.dvl_retaken.startswith(
        f"DVL taken again: 4 sonar fixes in a row to {t:.2f} s agree with its samples (the last "
        f"a distance rate +0.00 m/s off, within 0.30), refused since the sonar's verdict of "
        f"1.00 s against it (a rate +0.50 m/s off)")
    assert fu.on_dvl(DvlSample(t + 0.02, 0.0, 0.0, 0.0, valid=True))   # taken, as always
    assert fu._dvl_ref_t == t and fu._dvl_against_run == 0.0


def test_a_lost_lock_or_an_impossible_sample_starts_the_dvl_retest_again():
    fu = WallEstimator()
    fu.set_vehicle_bounds(*vehicle_velocity_bounds(NominalModel.from_params()))
    fu._dvl_against_t = 1.0   # (the sonar's verdict in force)
    assert not fu.on_dvl(DvlSample(2.0, 0.1, 0.0, 0.0, valid=True))
    assert fu._dvl_sh_t == 2.0 and fu._dvl_sh_rate == pytest.approx(-0.1)
    assert not fu.on_dvl(DvlSample(2.5, 0.1, 0.0, 0.0, valid=True))
    assert fu._dvl_sh_s == pytest.approx(-0.05)
    assert not fu.on_dvl(DvlSample(2.4, 0.3, 0.0, 0.0, valid=True))   # older: not summed
    assert fu._dvl_sh_t == 2.5 and fu._dvl_sh_s == pytest.approx(-0.05)
    assert not fu.on_dvl(DvlSample(2.6, 0.1, 0.0, 0.0, valid=False))  # a lost lock
    assert fu._dvl_sh_t == 0.0
    assert not fu.on_dvl(DvlSample(2.7, 0.1, 0.0, 0.0, valid=True))
    assert fu._dvl_sh_t == 2.7 and fu._dvl_sh_s == 0.0 and fu._dvl_sh_ref_t == 0.0
    assert not fu.on_dvl(DvlSample(2.8, 12.0, 0.0, 0.0, valid=True))  # beyond the vehicle
    assert fu._dvl_sh_t == 0.0


def test_a_slow_dvl_bias_flies_the_same_per_tick_and_through_the_quiet_tick():
    a = fly(16.0, dvl_bias(0.9, 2.0))
    b = fly(16.0, dvl_bias(0.9, 2.0), quiet=True)
    assert a[4] == b[4]
    assert alert_texts(a[0]) == alert_texts(b[0])


# -- DVL samples out of order ----------------------------------------------------------------

@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(order=st.permutations(range(12)), u=st.lists(st.floats(-0.3, 0.3), min_size=12,
                                                     max_size=12))
def test_a_dvl_sample_older_than_the_last_taken_is_refused_as_out_of_order(order, u):
    # before: an older sample was judged by the acceleration bound on its noise allowance
    # alone (its dt clamped to 0) and, within it, taken: the DVL's time set back (its age,
    # the hold timer) and its velocity of the past taken as the latest
    fu = WallEstimator()
    fu.set_vehicle_bounds(*vehicle_velocity_bounds(NominalModel.from_params()))
    last = -math.inf
    for k in order:   # 12 samples 0.2 s apart, delivered shuffled
        t = 0.2 * (k + 1)
        refused = fu.dvl_refused
        taken = fu.on_dvl(DvlSample(t, u[k], 0.0, 0.0, valid=True))
        if t < last:
            assert not taken and fu.dvl_refused == refused + 1
            assert fu.last_dvl_refusal == (f"DVL sample at {t:.3f} s refused: out of order "
                                           f"(older than the last taken, at {last:.3f} s)")
        if taken:
            assert t >= last
            last = t
        assert fu._dvl.t == last if math.isfinite(last) else fu._dvl is None


def dvl_late(every: int, by: int = 1):
    """Every ``every``-th valid DVL sample delivered ``by`` samples late (after the newer
    ones: out of order), its own time kept."""
    held, n = [], [0]

    def change(eng, samples):
        out = []
        for s in samples:
            if type(s) is DvlSample:
                n[0] += 1
                if n[0] % every == 0 and s.t > 5.0:
                    held.append((n[0] + by, s))
                    continue
                out.append(s)
                for h in [h for h in held if h[0] <= n[0]]:   # (after the newer one)
                    held.remove(h)
                    out.append(h[1])
                continue
            out.append(s)
        return out
    return change


@pytest.mark.parametrize("quiet", [False, True])
def test_late_dvl_samples_in_a_current_are_dropouts_not_navigation(quiet):
    # every 4th DVL sample from 5 s delivered after the next, in 0.1 m/s into the wall.
    # Before (fd9ce2e): all 31 taken, each setting the DVL's time back. Now each is refused
    # as out of order (a dropout: the DVL's age from the newer one), the flight in SERVOING
    # as without them, no FAILSAFE, no contact, per tick and through the quiet tick alike
    eng, sim, closest, _, ticks = fly(30.0, dvl_late(4), quiet=quiet)
    assert not sim.contacts and closest > 1.3
    assert FAILSAFE not in {m for m, _ in ticks}
    assert eng.fusion.dvl_refused > 20
    assert any("out of order (older than the last taken" in t for t in alert_texts(eng))
    assert fly_same_as(ticks, quiet)


_LATE_TICKS = {}


def fly_same_as(ticks, quiet):
    """The per-tick and the quiet tick's flights alike (whichever comes second compares)."""
    other = _LATE_TICKS.get(not quiet)
    _LATE_TICKS[quiet] = ticks
    return other is None or other == ticks
