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
