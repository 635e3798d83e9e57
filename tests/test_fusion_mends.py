"""The estimator's rarer paths (review mends, session 12): each against the path a user
relies on, figures compared with an estimator fed the same samples the common way."""
from __future__ import annotations

import math

import pytest

from core.fusion import WallEstimator
from tests.test_fusion import DT, feed, fix


def _run(est: WallEstimator, t0: float, n: int, u: float = 0.3, r: float = 0.05) -> float:
    t = t0
    for _ in range(n):
        t += DT
        feed(est, t, u, 0.0, r)
        est.propagate(t)
    return t


def test_a_fix_with_a_malformed_variance_is_refused_with_nothing_changed():
    est = WallEstimator()
    feed(est, 0.0, 0.3, 0.0, 0.05)
    est.propagate(0.0)
    assert est.on_fix(fix(0.0, 2.5, 0.0))
    t = _run(est, 0.0, 20)
    before = est.state()
    with pytest.raises(ValueError):
        est.on_fix(fix(t - 0.1, 2.4, 0.01), variance=("abc", 1e-4))
    after = est.state()
    assert list(after["_ticks"]) == list(before["_ticks"])   # the history not restarted
    assert after["_fix_t"] == before["_fix_t"] and after["fixes_applied"] == 1
    assert est.propagate(t + DT).x == _ref_after(t).x


def _ref_after(t: float):
    ref = WallEstimator()
    feed(ref, 0.0, 0.3, 0.0, 0.05)
    ref.propagate(0.0)
    ref.on_fix(fix(0.0, 2.5, 0.0))
    _run(ref, 0.0, 20)
    feed(ref, t + DT, 0.3, 0.0, 0.05)
    est = ref.propagate(t + DT)
    assert math.isfinite(est.x)
    return est


@pytest.mark.parametrize("name, value", [("dr_sigma_v_mps", 0.05), ("dr_sigma_r", 0.004),
                                         ("dvl_hold_s", 0.1), ("gyro_timeout_s", 0.1),
                                         ("max_fix_age_s", 0.3), ("history_s", 0.2),
                                         ("lever_arm", (0.3, -0.2, 0.1))])
def test_a_figure_set_after_construction_changes_propagate_and_variance_at_alike(name, value):
    """One copy of each figure: set on a made estimator, propagate, predicted_at and
    variance_at give what an estimator made with it gives, bit for bit (the DVL and gyro
    falling silent at 0.5 s, so the holds and the fix age count)."""
    kw = {"dr_sigma_r_deg_s": math.degrees(value)} if name == "dr_sigma_r" else (
        {} if name == "lever_arm" else {name: value})
    made = WallEstimator(value, **kw) if name == "lever_arm" else WallEstimator(**kw)
    later = WallEstimator()
    setattr(later, name, value)
    assert getattr(later, name) == getattr(made, name)
    for est in (made, later):
        feed(est, 0.0, 0.3, 0.1, 0.05)
        est.propagate(0.0)
        assert est.on_fix(fix(0.0, 2.5, 0.1))
    t, out = 0.0, {id(made): [], id(later): []}
    for i in range(60):
        t += DT
        for est in (made, later):
            if t < 0.5:
                feed(est, t, 0.3, 0.1, 0.05)
            e = est.propagate(t)
            out[id(est)].append((e.x, e.psi, e.ydot, e.var_x, e.var_psi, e.status,
                                 est.variance_at(t + 0.3), est.predicted_at(t - 0.15),
                                 len(est.state()["_ticks"])))
    ref, got = out[id(made)], out[id(later)]
    assert got == ref
    default = WallEstimator()
    assert getattr(default, name) != getattr(later, name)   # (the figure did change)


def _estimate_fields(e) -> tuple:
    return (e.t, e.x, e.psi, e.z, e.ydot, e.u, e.v, e.w, e.r, e.fix_age_s, e.valid, e.status,
            e.var_x, e.var_psi, e.dead_reckoning)


def test_a_fix_stamped_ahead_of_the_control_clock_is_taken_as_captured_now():
    """The sonar's clock 30 ms ahead of the core's: the fix's capture time is after the tick
    the control clock then asks for; the estimate is that of the same fix captured at the
    tick itself, every figure, and the ticks after it go on alike."""
    ahead, ref = WallEstimator(), WallEstimator()
    for est in (ahead, ref):
        feed(est, 0.0, 0.3, 0.1, 0.05)
        est.propagate(0.0)
        _run(est, 0.0, 10)
    t = 10 * DT
    assert ahead.on_fix(fix(t + 0.03, 2.4, 0.02))   # captured "after" the next tick
    assert ref.on_fix(fix(t + DT, 2.4, 0.02))
    for i in range(1, 30):
        ti = t + i * DT
        got, want = [], []
        for est, out in ((ahead, got), (ref, want)):
            feed(est, ti, 0.3, 0.1, 0.05)
            out.append(_estimate_fields(est.propagate(ti)))
        assert got == want, i
    assert ahead.fix_age(t + 30 * DT) == ref.fix_age(t + 30 * DT)


def test_a_fix_into_a_full_history_ring_grows_it_and_restarts_as_into_a_large_one():
    """256 ticks kept (history_s 10 s): the ring is full when a fix falls between two of
    them; on_fix grows it and restarts there, giving the history and estimates of an
    estimator whose ring had room (the same state restored into a fresh one)."""
    full = WallEstimator(history_s=10.0)
    feed(full, 0.0, 0.3, 0.1, 0.05)
    full.propagate(0.0)
    assert full.on_fix(fix(0.0, 2.5, 0.0))
    t = _run(full, 0.0, 255)
    assert full._ring.shape[0] == len(full.state()["_ticks"]) == 256   # full, from its start
    roomy = WallEstimator(history_s=10.0)
    roomy.restore(full.state())
    assert roomy._ring.shape[0] > 256 and roomy.state()["_ticks"] == full.state()["_ticks"]
    for est in (full, roomy):
        assert est.on_fix(fix(100 * DT + 0.01, 2.45, 0.01))
    assert full._ring.shape[0] > 256
    assert list(full.state()["_ticks"]) == list(roomy.state()["_ticks"])
    for i in range(1, 20):
        ti = t + i * DT
        out = []
        for est in (full, roomy):
            feed(est, ti, 0.3, 0.1, 0.05)
            out.append(_estimate_fields(est.propagate(ti)))
        assert out[0] == out[1], i


def test_samples_taken_in_or_restored_hold_the_same_floats_and_estimate():
    """Each kind's floats written in one place: an estimator given the samples through its
    intake and one given them back through its state (the descriptors) hold the same floats
    and propagate to the same estimate, bit for bit; a sample set to None clears its flag."""
    from core.messages import GyroSample
    taken = WallEstimator()
    feed(taken, 0.0, 0.3, 0.1, 0.05, w=0.02, phi=0.01, theta=-0.02, z=1.4)
    taken.propagate(0.0)
    assert taken.on_fix(fix(0.0, 2.5, 0.0))
    taken.on_gyro(GyroSample(0.01, 0.07))
    restored = WallEstimator()
    restored.restore(taken.state())
    assert restored._st[17:32].tobytes() == taken._st[17:32].tobytes()
    assert _estimate_fields(restored.propagate(0.02)) == _estimate_fields(taken.propagate(0.02))
    restored._gyro = None
    e = restored.propagate(0.04)
    assert restored._gyro is None and e.r == 0.0 and e.status == "no gyro yet"
