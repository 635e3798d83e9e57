"""The fix-fidelity delivery's own work in the engine made cheaper with every answer kept:
the consistency monitor's alert, the detector's judging of a detection, the fix taken."""
from __future__ import annotations

import math

import numpy as np

from core.fusion import ConsistencyMonitor


def _windows_near_limit(rng, limit, n, count):
    """Windows of ``n`` NIS values whose mean sits within a few ulps of ``limit``."""
    for _ in range(count):
        w = rng.uniform(0.0, 2.0 * limit, n)
        w[-1] += n * limit - w.sum()   # the mean at the limit, to rounding
        w[-1] += rng.integers(-8, 9) * math.ulp(w[-1])
        if w[-1] >= 0.0:
            yield w.tolist()


def test_consistency_alert_agrees_with_numpys_mean_at_the_limit():
    rng = np.random.default_rng(7)
    limit, n = 6.0, 10
    split = 0   # windows where Python's running sum and numpy's pairwise one disagree
    for w in _windows_near_limit(rng, limit, n, 3000):
        mon = ConsistencyMonitor(window=n, limit=limit)
        for v in w:
            mon.add(v)
        want = float(np.mean(np.array(w))) > limit   # numpy's mean, the reference
        assert mon.alert is want, w
        split += (sum(w) / n > limit) != want
    assert split > 0   # the near-limit case really met (numpy's mean decides it)


def test_consistency_alert_far_from_the_limit_and_window_not_full():
    mon = ConsistencyMonitor(window=4, limit=6.0)
    for v in (20.0, 20.0, 20.0):
        mon.add(v)
    assert mon.alert is False   # not full yet
    mon.add(20.0)
    assert mon.alert is True
    for v in (1.0, 2.0, 0.5, 3.0):
        mon.add(v)
    assert mon.alert is False
    mon.add(float("nan"))   # skipped, as before
    assert mon.alert is False and len(mon._nis) == 4
    for v in (1e308, 1e308, 1e308, 1e308):   # the sum overflows: numpy's mean decides
        mon.add(v)
    with np.errstate(over="ignore"):
        assert mon.alert is (float(np.mean(np.array([1e308] * 4))) > 6.0)


def _same(a, b):
    return len(a) == len(b) and all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b))


def test_prediction_at_is_predicted_at_and_variance_at_bit_for_bit():
    """One compiled call for the fix's judging: the prediction and its variance at a capture
    time are the floats the two queries give, before any fix (NaN, inf), at a time before the
    last fix's capture (no dead-reckoning time), inside the history and beyond its end."""
    from core.fusion import WallEstimator
    from tests.test_fusion import DT, feed, fix
    est = WallEstimator(dr_sigma_v_mps=0.03, dr_sigma_r_deg_s=0.7)
    checked = 0
    for k in range(80):
        t = k * DT
        feed(est, t, 0.2 + 0.05 * math.sin(t), 0.1, 0.04 * math.cos(0.9 * t), w=0.01,
             phi=0.03 * math.sin(2.0 * t), theta=-0.02 * math.cos(1.1 * t), z=1.0)
        est.propagate(t)
        if k in (10, 45):
            assert est.on_fix(fix(t - 0.07, 2.5 - 0.01 * k, 0.05))
        for tq in (t - 0.5, t - 0.13, t - 0.07, t, t + 0.04, t + 1.3):
            got = est.prediction_at(tq)
            want = (*est.predicted_at(tq), *est.variance_at(tq))
            assert _same(got, want), (k, tq, got, want)
            checked += 1
    assert math.isnan(WallEstimator().prediction_at(1.0)[0])
    assert WallEstimator().prediction_at(1.0)[2:] == (math.inf, math.inf)
    assert checked == 480


def test_a_malformed_detection_in_a_wavy_run_is_rejected_with_its_alert_and_changes_nothing():
    """At fix fidelity under waves (a disturbance), a detection whose inliers exceed its
    points goes to the engine as the sonar's would: rejected with a one-line alert naming
    its counts; the estimate, the last fix and the accepted count are untouched; the next
    good detection is judged and taken as before."""
    import dataclasses

    from core.clock import run_lockstep
    from core.engine import Engine
    from core.messages import SonarDetection
    from sim.scenario import build, load_scenario
    sim, link, cfg = build(load_scenario("paper-waves"), 1, fidelity="fix")
    eng = Engine(link, cfg)
    eng.command({"op": "arm"})
    run_lockstep(eng, link, 4.0)
    assert eng.fixes_accepted > 0 and type(eng.last_fix.reason) is str
    last, acc, rej = eng.last_fix, eng.fixes_accepted, eng.fixes_rejected
    before = eng.fusion.prediction_at(eng.t)
    bad = SonarDetection(t=eng.t - 0.05, x=2.5, psi=0.0, points=10, inliers=20)
    eng._process_frame(bad)
    assert eng.fixes_rejected == rej + 1 and eng.fixes_accepted == acc
    assert eng.last_fix is last
    assert _same(eng.fusion.prediction_at(eng.t), before)
    text = eng.alerts[-1]["text"]
    assert eng.alerts[-1]["level"] == "warning"
    assert text.startswith(f"sonar frame at {bad.t:.2f} s rejected: detection at")
    assert "points 10 and inliers 20" in text and "\n" not in text
    good = dataclasses.replace(bad, x=float(before[0]), psi=float(before[1]), points=200,
                               inliers=190, rms_m=0.01)
    eng._process_frame(good)
    assert eng.last_fix.accepted and eng.last_fix.reason == "ok"
    assert eng.fixes_accepted == acc + 1


def test_a_judged_detections_fix_is_the_wallfix_its_constructor_makes():
    """The fix the judging builds (its slots set straight) holds what the constructor gives
    the same fields, stays frozen, and carries the detection's pose, counts and gate."""
    import dataclasses

    import pytest

    from core.detect import DetectorConfig, WallDetector, WallFix
    from core.detect.detector import _wall_fix
    from core.messages import SonarDetection
    names = [f.name for f in dataclasses.fields(WallFix)]
    vals = dict(zip(names, (1.5, 2.4, -0.03, 180, 0.9, 0.01, np.zeros((0, 2), np.float32),
                            np.zeros(0, bool), "ransac", True, "ok", {"lsq": (2.4, 0.0)}, 0.2,
                            (-3.0, 4.0), (False, True), (), 1.25)))
    made, built = WallFix(**vals), _wall_fix(**vals)
    assert type(built) is WallFix
    assert all(getattr(built, k) is getattr(made, k) for k in names)
    with pytest.raises(dataclasses.FrozenInstanceError):
        built.x = 3.0
    with pytest.raises(TypeError):
        _wall_fix(**{k: v for k, v in vals.items() if k != "nis"})   # every field given
    det = WallDetector(DetectorConfig(min_range_m=0.8))
    d = SonarDetection(t=2.0, x=2.52, psi=0.02, points=200, inliers=170, rms_m=0.012,
                       extent=(-3.5, 4.1), end_seen=(True, False))
    fix = det.judge(d, (2.5, 0.0), (0.01, 0.001))
    cfg = det.config
    want_nis = (0.02 ** 2 / (0.01 + cfg.fix_sigma_x_m ** 2)
                + 0.02 ** 2 / (0.001 + math.radians(cfg.fix_sigma_psi_deg) ** 2))
    assert (fix.t, fix.x, fix.psi, fix.inliers, fix.rms_m) == (2.0, 2.52, 0.02, 170, 0.012)
    assert fix.inlier_ratio == 170 / 200 and fix.method == cfg.fit and fix.alternatives == {}
    assert fix.accepted and fix.reason == "ok" and fix.extent == (-3.5, 4.1)
    assert fix.end_seen == (True, False) and fix.others == () and fix.points.shape == (0, 2)
    assert fix.nis == pytest.approx(want_nis, rel=1e-9) and fix.compute_ms >= 0.0
