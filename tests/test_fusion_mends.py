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
