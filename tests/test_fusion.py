"""Sensor fusion (core.fusion, paper II-B-2) against closed-form kinematics."""
from __future__ import annotations

import math

import numpy as np
import pytest

from core import fossen
from core.detect import WallFix
from core.fusion import Estimate, WallEstimator, along_wall_rate, distance_rate
from core.messages import AttitudeSample, DepthSample, DvlSample, GyroSample

L = fossen.SONAR_LEVER_ARM[0]  # the default lever arm, m
DT = 0.02


def fix(t: float, x: float, psi: float, accepted: bool = True) -> WallFix:
    n = np.zeros((0, 2), np.float32)
    return WallFix(t=t, x=x, psi=psi, inliers=100, inlier_ratio=0.9, rms_m=0.01, points=n,
                   inlier_mask=np.zeros(0, bool), method="ransac", accepted=accepted,
                   reason="ok" if accepted else "jump 1.00 m > 0.50 m")


def feed(est: WallEstimator, t: float, u: float, v: float, r: float, w: float = 0.0,
         phi: float = 0.0, theta: float = 0.0, z: float = 1.0) -> None:
    est.on_dvl(DvlSample(t, u, v, w))
    est.on_gyro(GyroSample(t, r))
    est.on_attitude(AttitudeSample(t, phi, theta, 0.0))
    est.on_depth(DepthSample(t, z))


def closed_form(t: float, x0: float, psi0: float, u: float, v_s: float, r: float):
    """Constant r and body velocity (u, v_s) of the sonar point, level vehicle:
    psi = psi0 + r t,  dx/dt = -(u cos psi - v_s sin psi)
    =>  x = x0 - [u (sin psi - sin psi0) + v_s (cos psi - cos psi0)] / r
        ydot = u sin psi + v_s cos psi."""
    psi = psi0 + r * t
    x = x0 - (u * (math.sin(psi) - math.sin(psi0)) + v_s * (math.cos(psi) - math.cos(psi0))) / r
    return x, psi, u * math.sin(psi) + v_s * math.cos(psi)


def test_psi_exact_and_distance_within_1e5_m_of_closed_form_over_10s_of_turning():
    u, v_co, r = 0.30, 0.10, 0.05          # m/s, m/s (at CO), rad/s
    v_s = v_co + L * r                     # sonar-point sway: v + (0, 0, r) x (L, 0, 0)
    x0, psi0 = 3.0, math.radians(-10.0)
    est = WallEstimator(max_fix_age_s=20.0)
    feed(est, 0.0, u, v_co, r)
    est.propagate(0.0)
    assert est.on_fix(fix(0.0, x0, psi0))
    worst_x = worst_psi = worst_ydot = 0.0
    for k in range(1, 501):
        t = k * DT
        feed(est, t, u, v_co, r)
        e = est.propagate(t)
        x, psi, _ = closed_form(t, x0, psi0, u, v_s, r)
        ydot = u * math.sin(psi) + v_co * math.cos(psi)  # the vehicle's (CO's), not the sonar's
        worst_x = max(worst_x, abs(e.x - x))
        worst_psi = max(worst_psi, abs(e.psi - psi))
        worst_ydot = max(worst_ydot, abs(e.ydot - ydot))
    assert e.valid and e.status == "ok"
    assert worst_psi < 1e-12                # trapezoid of a constant rate is exact
    assert worst_x < 1e-5                   # measured 1.8e-7 m: O(dt^2) trapezoid error
    assert worst_ydot < 1e-12
    # the vehicle really moved: 10 s at 0.3 m/s while turning 29 degrees
    assert abs(e.x - x0) > 2.0 and e.psi == pytest.approx(psi0 + 0.5)


def test_lever_arm_turns_yaw_rate_into_sway_of_the_sonar_but_not_of_the_vehicle():
    est = WallEstimator()
    feed(est, 0.0, 0.0, 0.0, 0.2)
    est.propagate(0.0)
    est.on_fix(fix(0.0, 2.0, 0.0))
    feed(est, DT, 0.0, 0.0, 0.2)
    e = est.propagate(DT)
    # turning on the spot: the sonar head swings along the wall at L r, so x changes as
    # -J1^1 (0, L r, 0) (trapezoid over one tick), but the vehicle's speed along the wall is 0
    assert e.x == pytest.approx(2.0 + L * 0.2 * 0.5 * (math.sin(0.0) + math.sin(e.psi)) * DT, rel=1e-9)
    assert e.ydot == 0.0
    assert e.u == 0.0 and e.v == 0.0 and e.r == 0.2   # velocities reported at CO


def test_distance_rate_is_minus_first_row_of_J1_with_roll_and_pitch():
    phi, theta, psi = 0.1, -0.2, 0.3
    v1 = np.array([0.4, -0.1, 0.2])
    J1 = fossen.J1(phi, theta, psi)   # eq. 2 (tests/test_dynamics.py checks it is ZYX Euler)
    assert distance_rate(psi, phi, theta, tuple(v1)) == pytest.approx(-(J1 @ v1)[0], abs=1e-15)
    assert along_wall_rate(psi, phi, theta, tuple(v1)) == pytest.approx((J1 @ v1)[1], abs=1e-15)
    # facing the wall and moving forward closes the distance
    assert distance_rate(0.0, 0.0, 0.0, (0.5, 0.0, 0.0)) == -0.5


def _run(apply_at: float, capture: float, fix_t: float | None = None, t_end: float = 3.0):
    """Time-varying motion; a fix captured at ``capture`` is handed over at ``apply_at``."""
    est = WallEstimator()
    out = {}
    n = int(round(t_end / DT))
    applied = False
    for k in range(n + 1):
        t = k * DT
        feed(est, t, 0.3 + 0.1 * math.sin(t), 0.05 * math.cos(2 * t), 0.1 * math.sin(1.5 * t),
             w=0.02, phi=0.03 * math.sin(t), theta=-0.02)
        if k == 0:
            est.propagate(t)
            est.on_fix(fix(0.0, 4.0, 0.1))
        if not applied and t >= apply_at - 1e-12:
            assert est.on_fix(fix(capture if fix_t is None else fix_t, 3.5, -0.05))
            applied = True
        out[k] = est.propagate(t)
    return out


def test_fix_applied_0p3s_late_gives_same_estimate_as_applied_at_capture():
    capture = 1.0                          # on a tick
    now = _run(apply_at=capture, capture=capture)
    late = _run(apply_at=capture + 0.3, capture=capture)
    ks = [k for k in now if k * DT >= capture + 0.3]
    diff = max(max(abs(now[k].x - late[k].x), abs(now[k].psi - late[k].psi)) for k in ks)
    assert diff < 1e-12
    # the state did move in those 0.3 s: ignoring the capture time would be centimetres off
    naive = _run(apply_at=capture + 0.3, capture=capture, fix_t=capture + 0.3)
    k = ks[0]
    assert abs(naive[k].x - now[k].x) > 0.05


def test_fix_captured_between_ticks_and_applied_late_matches_immediate_within_1e4():
    capture = 1.01                         # half-way between two ticks
    now = _run(apply_at=capture, capture=capture)   # applied after the tick before it
    late = _run(apply_at=capture + 0.3, capture=capture)
    ks = [k for k in now if k * DT >= capture + 0.3]
    diff = max(abs(now[k].x - late[k].x) for k in ks)
    assert diff < 1e-4


def test_predicted_at_interpolates_history_and_extrapolates_ahead():
    est = WallEstimator()
    feed(est, 0.0, 0.5, 0.0, 0.0)
    est.propagate(0.0)
    est.on_fix(fix(0.0, 5.0, 0.0))
    for k in range(1, 26):
        feed(est, k * DT, 0.5, 0.0, 0.0)
        est.propagate(k * DT)
    x, psi = est.predicted_at(0.25)        # half a second of 0.5 m/s straight at the wall
    assert x == pytest.approx(5.0 - 0.125, abs=1e-12) and psi == 0.0
    x, _ = est.predicted_at(0.5 + 0.1)     # 0.1 s beyond the last tick
    assert x == pytest.approx(5.0 - 0.30, abs=1e-12)
    assert math.isnan(WallEstimator().predicted_at(1.0)[0])


def test_dvl_bottom_lock_lost_holds_velocity_1s_then_invalid():
    est = WallEstimator(dvl_hold_s=1.0)
    feed(est, 0.0, 0.2, 0.0, 0.0)
    est.propagate(0.0)
    est.on_fix(fix(0.0, 3.0, 0.0))
    states = {}
    for k in range(1, 101):
        t = k * DT
        est.on_dvl(DvlSample(t, math.nan, math.nan, math.nan, valid=False))
        est.on_gyro(GyroSample(t, 0.0))
        est.on_depth(DepthSample(t, 1.0))
        states[k] = est.propagate(t)
    held = states[40]                      # 0.8 s after the last valid sample
    assert held.valid and held.x == pytest.approx(3.0 - 0.2 * 0.8, abs=1e-9)
    lost = states[60]                      # 1.2 s
    assert not lost.valid and "DVL bottom lock lost" in lost.status
    assert lost.u == 0.0
    # after the hold, the distance stops drifting instead of extrapolating forever
    assert states[100].x == pytest.approx(states[60].x, abs=0.005)
    est.on_dvl(DvlSample(2.02, 0.1, 0.0, 0.0))
    est.on_gyro(GyroSample(2.02, 0.0))
    assert est.propagate(2.02).valid


def test_rejected_stale_and_out_of_order_fixes_are_refused():
    est = WallEstimator(history_s=1.0)
    feed(est, 0.0, 0.0, 0.0, 0.0)
    est.propagate(0.0)
    assert not est.on_fix(fix(0.0, 3.0, 0.0, accepted=False))
    assert est.on_fix(fix(0.0, 3.0, 0.0))
    for k in range(1, 151):
        feed(est, k * DT, 0.0, 0.0, 0.0)
        est.propagate(k * DT)
    assert not est.on_fix(fix(0.5, 3.1, 0.0))            # 2.5 s old, history is 1 s
    assert "older than the kept history" in est.last_refusal
    assert est.on_fix(fix(2.9, 3.2, 0.0))
    assert not est.on_fix(fix(2.8, 3.3, 0.0))            # older than the one applied
    assert "not newer" in est.last_refusal
    assert est.propagate(3.0).x == pytest.approx(3.2)
    assert est.fix_age(3.0) == pytest.approx(0.1)


def test_invalid_before_first_fix_and_time_cannot_go_backwards():
    est = WallEstimator()
    feed(est, 0.0, 0.0, 0.0, 0.0)
    e = est.propagate(0.0)
    assert isinstance(e, Estimate) and not e.valid and e.status == "no sonar fix yet"
    assert math.isnan(e.x) and est.fix_age(0.0) == math.inf
    est.propagate(1.0)
    with pytest.raises(ValueError, match="propagate: t = 0.5"):
        est.propagate(0.5)
    with pytest.raises(ValueError, match="lever_arm"):
        WallEstimator(lever_arm=(0.35, 0.0))


def test_gyro_timeout_and_old_fix_make_estimate_invalid():
    est = WallEstimator(gyro_timeout_s=0.5, max_fix_age_s=5.0)
    feed(est, 0.0, 0.0, 0.0, 0.1)
    est.propagate(0.0)
    est.on_fix(fix(0.0, 3.0, 0.0))
    est.on_dvl(DvlSample(0.6, 0.0, 0.0, 0.0))
    e = est.propagate(0.6)
    assert not e.valid and e.status.startswith("gyro stale 0.6")
    for k in range(1, 7):
        feed(est, 0.6 + k, 0.0, 0.0, 0.0)
        e = est.propagate(0.6 + k)
    assert not e.valid and e.status.startswith("last fix 6.6 s old")


def test_psi_reported_wrapped_after_a_full_turn():
    est = WallEstimator(max_fix_age_s=100.0)
    r = 0.5
    feed(est, 0.0, 0.0, 0.0, r)
    est.propagate(0.0)
    est.on_fix(fix(0.0, 3.0, 0.0))
    for k in range(1, 701):                 # 14 s at 0.5 rad/s = 7 rad
        feed(est, k * DT, 0.0, 0.0, r)
        e = est.propagate(k * DT)
    assert -math.pi <= e.psi < math.pi
    assert e.psi == pytest.approx(7.0 - 2 * math.pi, abs=1e-9)


def test_detector_and_fusion_track_rendered_wall_within_3cm_while_turning_toward_it():
    """Frames rendered at 2 Hz and delivered 0.2 s late, DVL and gyro at 50 Hz: the fused x
    and psi follow the true sonar pose between and across fixes."""
    from core.detect import WallDetector
    from sim.sonar import SonarConfig, SonarRenderer
    from sim.world import Wall, World

    world = World(walls=(Wall((0.0, 0.0), 0.0),), floor_depth=30.0)
    renderer = SonarRenderer(SonarConfig(range_max=10.0), np.random.default_rng(3))
    u, v, r = 0.25, -0.05, 0.04             # body velocity at CO, yaw rate
    p = np.array([-4.0, 0.0])               # CO, NED; the wall is the plane north = 0
    yaw = math.radians(-15.0)
    sub = 20                                # 1 ms integration sub-steps per 20 ms tick

    def sonar_truth(p, yaw):
        s = p + L * np.array([math.cos(yaw), math.sin(yaw)])
        return s, -s[0], yaw                # distance to the wall, wall-relative yaw

    det, est = WallDetector(), WallEstimator()
    pending = []                            # (delivery time, frame)
    errs_x, errs_psi = [], []
    for k in range(0, 301):                 # 6 s
        t = k * DT
        s, x_true, psi_true = sonar_truth(p, yaw)
        if k % 25 == 0:                     # 2 Hz capture
            eta = np.array([s[0], s[1], 3.0, 0.0, 0.0, yaw])
            pending.append((t + 0.2, renderer.render(t, eta, world)))
        feed(est, t, u, v, r)
        while pending and pending[0][0] <= t + 1e-9:
            _, frame = pending.pop(0)
            f = det.detect(frame, est.predicted_at(frame.t))
            assert f.accepted, f.reason
            est.on_fix(f)
        e = est.propagate(t)
        if t >= 0.2:
            assert e.valid
            errs_x.append(e.x - x_true)
            errs_psi.append(math.degrees(e.psi - psi_true))
        for _ in range(sub):                # move the true vehicle on
            c, sn = math.cos(yaw), math.sin(yaw)
            p = p + (DT / sub) * np.array([c * u - sn * v, sn * u + c * v])
            yaw += (DT / sub) * r
    x_err = np.abs(errs_x)
    assert x_err.max() < 0.03, x_err.max()             # measured 1.7 cm (edge bias)
    assert np.abs(errs_psi).max() < 0.5                # measured 0.08 deg
    # the vehicle closed on the wall by more than a metre meanwhile
    assert sonar_truth(p, yaw)[1] < 3.0


def test_fix_stamped_ahead_of_the_control_clock_is_taken_as_now():
    est = WallEstimator()
    feed(est, 0.0, 0.1, 0.0, 0.0)
    est.propagate(0.0)
    est.propagate(DT)
    assert est.on_fix(fix(DT + 0.05, 3.0, 0.1))   # sonar clock 50 ms ahead
    e = est.propagate(2 * DT)                      # before the fix's stamp: no exception
    assert e.x == pytest.approx(3.0) and e.psi == pytest.approx(0.1)
    assert est.fix_age(2 * DT) == 0.0
    e = est.propagate(3 * DT)
    assert e.x == pytest.approx(3.0 - 0.1 * math.cos(0.1) * DT, abs=1e-12)


def test_variance_grows_with_dead_reckoning_time_and_a_fix_sets_it_back():
    from core.fusion import DEFAULT_FIX_VARIANCE
    est = WallEstimator(dr_sigma_v_mps=0.01, dr_sigma_r_deg_s=0.05)
    feed(est, 0.0, 0.0, 0.0, 0.0)
    e = est.propagate(0.0)
    assert math.isinf(e.var_x) and math.isinf(e.var_psi)          # no fix yet
    assert est.on_fix(fix(0.0, 2.5, 0.0))
    t = 0.0
    for _ in range(500):                                           # 10 s of dead reckoning
        t += DT
        feed(est, t, 0.0, 0.0, 0.0)
        e = est.propagate(t)
    assert e.var_x == pytest.approx(DEFAULT_FIX_VARIANCE[0] + (0.01 * 10.0) ** 2, rel=1e-9)
    assert e.var_psi == pytest.approx(DEFAULT_FIX_VARIANCE[1] + math.radians(0.05 * 10.0) ** 2,
                                      rel=1e-9)
    assert est.on_fix(fix(t, 2.5, 0.0), variance=(1e-4, 1e-5))
    e = est.propagate(t)
    assert (e.var_x, e.var_psi) == (pytest.approx(1e-4), pytest.approx(1e-5))


def test_reset_forgets_the_fix_and_keeps_the_sensors():
    est = WallEstimator()
    feed(est, 0.0, 0.1, 0.0, 0.0)
    est.propagate(0.0)
    assert est.on_fix(fix(0.0, 2.5, 0.0))
    est.reset(0.2)
    e = est.propagate(0.22)
    assert math.isnan(e.x) and e.status == "no sonar fix yet" and e.u == 0.1


def test_consistency_monitor_alerts_when_fixes_keep_disagreeing():
    from core.fusion import ConsistencyMonitor
    mon = ConsistencyMonitor(window=10, limit=6.0)
    for _ in range(9):
        mon.add(20.0)
    assert not mon.alert                              # the window is not full yet
    mon.add(float("nan"))                             # skipped
    assert not mon.alert
    mon.add(20.0)
    assert mon.alert and mon.mean == 20.0
    for _ in range(10):
        mon.add(1.5)                                  # consistent again (mean 2 expected)
    assert not mon.alert and mon.mean == 1.5


def _depth_run(est: WallEstimator, zs, t0: float = 0.0, dt: float = 0.1) -> list[bool]:
    return [est.on_depth(DepthSample(t0 + i * dt, z)) for i, z in enumerate(zs)]


def test_depth_spike_of_1m_refused_and_depth_kept():
    est = WallEstimator()
    taken = _depth_run(est, [2.0, 2.01, 3.01, 2.02, 1.02, 2.03])
    assert taken == [True, True, False, True, False, True]
    assert est.depth_refused == 2 and est.depth_jumps == 0
    assert "-1.00 m from the last accepted one" in est.last_depth_refusal
    assert est.propagate(0.5).z == 2.03


def test_depth_gate_widens_by_the_rate_allowance_since_the_last_accepted_sample():
    # gate 0.15 m + 1 m/s: after a 0.5 s gap a 0.6 m move is possible (0.65 m allowed)
    est = WallEstimator()
    assert est.on_depth(DepthSample(0.0, 2.0))
    assert est.on_depth(DepthSample(0.5, 2.6))
    assert not est.on_depth(DepthSample(0.6, 2.9))  # 0.3 m in 0.1 s: over 0.25 m


def test_depth_that_really_steps_is_taken_after_1s_of_refusals():
    est = WallEstimator()
    taken = _depth_run(est, [2.0] * 5 + [4.0] * 15)  # a sensor re-zeroed: +2 m for good
    first = taken.index(True, 5)
    assert first == 15  # 10 refusals at 10 Hz = 1.0 s, then the step is taken
    assert all(taken[first:]) and est.depth_jumps == 1 and est.depth_refused == 10
    assert "stayed for 1.0 s: taken" in est.last_depth_refusal


def test_non_finite_depth_refused_with_its_reason():
    est = WallEstimator()
    assert not est.on_depth(DepthSample(0.0, math.nan))
    assert "not a number" in est.last_depth_refusal
    assert math.isnan(est.propagate(0.0).z)


def _waves_run(est: WallEstimator, t0: float, n: int, fixes: dict) -> list:
    """``n`` ticks of a yawing, rolling vehicle from ``t0`` (fixes delivered a few ticks
    after their capture: {tick index: (capture t, x, psi)}); the estimates and predictions."""
    out = []
    for k in range(n):
        t = t0 + k * DT
        feed(est, t, 0.1 + 0.02 * math.sin(t), 0.2, 0.05 * math.cos(0.7 * t), w=0.01,
             phi=0.05 * math.sin(2.0 * t), theta=-0.03 * math.cos(1.3 * t), z=1.0 + 0.01 * t)
        out.append(est.propagate(t))
        if k in fixes:
            tc, x, psi = fixes[k]
            out.append((est.on_fix(fix(tc, x, psi)), est.predicted_at(tc - 0.013),
                        est.variance_at(tc)))
    return out


def test_each_ticks_estimate_equals_the_one_its_constructor_makes_and_stays_frozen():
    import dataclasses
    import pickle

    from core.engine.state import decode, encode
    est = WallEstimator()
    ests = [e for e in _waves_run(est, 0.0, 60, {20: (0.31, 2.5, 0.1)}) if isinstance(e, Estimate)]
    names = [f.name for f in dataclasses.fields(Estimate)]
    assert ests[-1].valid and ests[-1].status == "ok" and ests[0].status == "no sonar fix yet"
    for e in (ests[0], ests[-1]):
        made = Estimate(**{k: getattr(e, k) for k in names})
        assert type(e) is Estimate and e == made and repr(e) == repr(made)
        assert list(vars(e)) == names   # every field, nothing else
        assert repr(pickle.loads(pickle.dumps(e))) == repr(e)   # (NaN != NaN: by repr)
        back = decode(encode(e))   # a recording's start state ($d)
        assert type(back) is Estimate and repr(back) == repr(e)
        with pytest.raises(dataclasses.FrozenInstanceError):
            e.x = 1.0


def test_a_start_state_recorded_with_named_tuple_ticks_goes_on_to_the_same_bits():
    """A recording made before the history held plain tuples decodes its ticks as the named
    tuples _Tick and _Inputs: an estimator restored from them goes on exactly as one that
    made them (ticks, a late fix replayed over them, predictions)."""
    from collections import deque

    from core.engine.state import decode, encode
    from core.fusion import _Inputs, _Tick
    a = WallEstimator()
    _waves_run(a, 0.0, 80, {30: (0.53, 2.5, 0.1), 70: (1.31, 2.45, 0.12)})
    state = decode(encode(a.state()))
    old = dict(state, _ticks=deque(_Tick(t, _Inputs(*inp), x, psi, xdot)
                                   for t, inp, x, psi, xdot in state["_ticks"]))
    assert len(old["_ticks"]) == 82 and type(old["_ticks"][0]) is _Tick
    b = WallEstimator()
    b.restore(decode(encode(old)))
    # (the history held as the ring's rows: the same floats as the recorded tuples, by repr)
    assert repr(list(b._ticks)) == repr(list(state["_ticks"]))
    fixes = {5: (1.61, 2.4, 0.11), 40: (2.3, 2.42, 0.09)}   # the first 3 ticks late
    ra, rb = _waves_run(a, 1.6, 60, fixes), _waves_run(b, 1.6, 60, fixes)
    assert ra[6][0] is True and ra[-1].valid and len(ra) == len(rb) == 62
    assert [repr(e) for e in ra] == [repr(e) for e in rb]   # every float's repr is its bits


def test_a_history_longer_than_its_ring_grows_and_a_restored_copy_goes_on_to_the_same_bits():
    """The tick history is a ring of rows in the estimator's arrays (issue 25): with 12 s of
    history (600 ticks, more than the ring's first 256 rows: it grows, and moves its rows to
    its start as the old ones are dropped), late fixes captured between ticks and at a tick
    are re-integrated over it; an estimator restored from a recording's start state made
    half way (its history as the tuples recordings hold) goes on to the same bits."""
    from core.engine.state import decode, encode
    a = WallEstimator(history_s=12.0)
    fixes = {k: (DT * (k - 3) + (0.007 if k % 2 else 0.0), 2.5 + 0.01 * (k % 5), 0.1)
             for k in range(20, 1200, 47)}
    first = _waves_run(a, 0.0, 800, fixes)
    assert len(a._ticks) > 600 and a._ring.shape[0] > 256
    b = WallEstimator(history_s=12.0)
    b.restore(decode(encode(a.state())))
    later = {k - 800: (tc, x, psi) for k, (tc, x, psi) in fixes.items() if k >= 800}
    ra, rb = _waves_run(a, 800 * DT, 400, later), _waves_run(b, 800 * DT, 400, later)
    applied = [e[0] for e in first + ra if isinstance(e, tuple)]
    assert len(applied) == 26 and all(applied)
    assert ra[-1].valid and [repr(e) for e in ra] == [repr(e) for e in rb]
    assert repr(a.state()) == repr(b.state())
