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
