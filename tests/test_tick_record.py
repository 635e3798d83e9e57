"""The engine's tick as a recording keeps it (core/engine/__init__.py, core/engine/telemetry.py):
the intake refuses non-finite samples once, where they enter, so the tick record's estimate
is JSON without NaN; a non-finite thrust is alarmed and zero thrust sent. Each in paper-calm
with a 0.1 m/s current across the wall (the disturbance), armed."""
from __future__ import annotations

import json
import math

import numpy as np

from core.clock import run_lockstep
from core.engine import Engine
from core.engine.telemetry import Telemetry, _f
from core.messages import AttitudeSample, DepthSample, DvlSample, GyroSample
from core.recording.base import EngineRecorder
from helpers import armed_in_a_current

#: the estimate's fields the intake's checks make finite (0 without a sample)
FROM_THE_SENSORS = ("u", "v", "w", "r", "phi", "theta")


class Keep(EngineRecorder):
    """A recorder keeping the tick records (their times in ``tick_t``) and the alerts' texts."""

    def __init__(self) -> None:
        self.ticks, self.tick_t, self.alerts = [], [], []

    def write(self, kind, t, payload):
        if kind == "tick":
            self.ticks.append(payload)
            self.tick_t.append(t)
        elif kind == "alert":
            self.alerts.append(payload["text"])


class Poisoned:
    """A link whose gyro, DVL, attitude and depth also send NaN, +inf and -inf (in turn)
    after their good samples, every poll."""

    def __init__(self, link) -> None:
        self.link, self.n = link, 0

    def __getattr__(self, name):
        return getattr(self.link, name)

    def poll(self):
        good = self.link.poll()
        t, self.n = self.link.now(), self.n + 1
        bad = (math.nan, math.inf, -math.inf)[self.n % 3]
        return good + [GyroSample(t, bad), DvlSample(t, bad, 0.1, bad),
                       AttitudeSample(t, bad, bad, 0.0), DepthSample(t, bad)]


def test_tick_record_has_no_nan_when_every_navigation_sensor_also_sends_nan_and_inf():
    link, eng, _ = armed_in_a_current(Engine, "poisoned")
    eng.recorder, eng.link = Keep(), Poisoned(link)
    run_lockstep(eng, link, 20.0)
    ticks = eng.recorder.ticks
    assert len(ticks) == 1000
    for rec in ticks:
        json.dumps(rec, allow_nan=False)   # raises on a NaN or an infinity
        est = rec["estimate"]
        assert all(type(est[k]) is float and math.isfinite(est[k]) for k in FROM_THE_SENSORS)
    # the good samples were taken (the dead reckoning lives on them) and the wall followed
    late = ticks[-250:]
    assert all(r["estimate"]["valid"] for r in late)
    assert max(abs(r["estimate"]["r"]) for r in late) > 0.0
    assert all(abs(r["errors"]["e_x"]) < 1.0 for r in late)
    assert eng.mode == "SERVOING"
    assert any(r["tau"] != [0.0, 0.0, 0.0, 0.0] for r in late)
    # each refused depth is counted, and said (every 10 s at most)
    assert eng.fusion.depth_refused >= 1000
    said = [a for a in eng.recorder.alerts if "is not a number" in a]
    assert said == ["depth inf is not a number (1 so far)",
                    "depth nan is not a number (501 so far)"]


def test_tick_record_estimate_equals_each_field_made_json_safe_alone():
    """The record's estimate written out equals the per-field form it replaced (``_f`` on each
    field: NaN and infinities None), from before the first fix (x, psi NaN; the fix's age and
    the variances infinite) to servoing."""
    link, eng, _ = armed_in_a_current(Engine, "estimate_dict")
    seen, propagate = [], eng.fusion.propagate

    def kept(t):
        est = propagate(t)
        seen.append(est)
        return est
    eng.fusion.propagate = kept
    run_lockstep(eng, link, 12.0)
    assert any(math.isnan(e.x) for e in seen) and any(math.isinf(e.var_x) for e in seen)
    assert any(math.isfinite(e.x) for e in seen)
    fields = ("x", "psi", "z", "ydot", "u", "v", "w", "r", "phi", "theta", "fix_age_s",
              "var_x", "var_psi")
    for est in seen:
        want = {k: _f(getattr(est, k)) for k in fields} | {"valid": bool(est.valid)}
        got = Telemetry._estimate_dict(est)
        assert got == want and list(got) == list(want)
        assert all(type(got[k]) is type(want[k]) for k in want)


class NaNThrust(Engine):
    """An engine whose control law gives one axis non-finite thrust from 4 s on."""

    bad = math.nan

    def _control(self, est):
        tau = super()._control(est)
        if self.t >= 4.0:
            tau = tau.copy()
            tau[3] = self.bad
        return tau


def test_non_finite_thrust_is_alarmed_and_zero_thrust_sent():
    for bad in (math.nan, math.inf, -math.inf):
        link, eng, _ = armed_in_a_current(type("Bad", (NaNThrust,), {"bad": bad}), "nan_thrust")
        eng.recorder = Keep()
        run_lockstep(eng, link, 3.9)
        assert np.any(eng.tau != 0.0) and link.sim.tau_command.tolist() != [0.0] * 4   # thrusting
        run_lockstep(eng, link, 1.0)
        assert eng.tau.tolist() == [0.0] * 4 and link.sim.tau_command.tolist() == [0.0] * 4
        rec = eng.recorder
        bad_ticks = [r for t, r in zip(rec.tick_t, rec.ticks) if t >= 4.0]
        assert len(bad_ticks) >= 45 and all(r["tau"] == [0.0] * 4 for r in bad_ticks)
        assert all(r["tau"] != [0.0] * 4 for t, r in zip(rec.tick_t, rec.ticks) if 1.0 <= t < 4.0)
        alarms = [a for a in rec.alerts if a.startswith("non-finite thrust")]
        assert len(alarms) == len(bad_ticks) and alarms[0].endswith(f"{bad}] replaced by zero")


def test_estimator_inconsistency_alerted_once_and_again_only_after_it_recovered():
    """The consistency watch of each judged fix (``Engine._watch_consistency``): an alert when
    the window of 10 fixes is full and its mean NIS is over 6, not again while it stays over,
    again once it came back under and went over anew; a NaN NIS (no prediction) is skipped."""
    from types import SimpleNamespace
    link, eng, _ = armed_in_a_current(Engine, "consistency")
    eng.recorder = Keep()

    def fixes(*nis):
        for v in nis:
            eng._watch_consistency(SimpleNamespace(nis=v))
        return [a for a in eng.recorder.alerts if a.startswith("estimator inconsistent")]
    assert fixes(*[20.0] * 9, math.nan) == []               # the window not full yet
    assert fixes(20.0) == ["estimator inconsistent: mean NIS 20.0 over 10 fixes > 6"]
    assert len(fixes(*[20.0] * 5)) == 1                     # still over: said once
    assert len(fixes(*[0.0] * 8)) == 1                      # mean 4 (2 x 20, 8 x 0): under
    assert len(fixes(30.0, 30.0)) == 1                      # 5, then 6 (8 x 0, 2 x 30): not over
    assert fixes(30.0) == ["estimator inconsistent: mean NIS 20.0 over 10 fixes > 6",
                           "estimator inconsistent: mean NIS 9.0 over 10 fixes > 6"]


def test_consistency_mean_equals_numpys_mean_of_the_window_to_the_bit():
    """The monitor's mean NIS (what the alert compares and says) equals ``np.mean`` of its
    window, every bit, for windows filling and rolling (20 000 fixes, NIS over six decades)."""
    from core.fusion import ConsistencyMonitor
    rng = np.random.default_rng(25)
    for window in (1, 7, 10, 16):
        mon = ConsistencyMonitor(window=window)
        assert math.isnan(mon.mean)
        for v in 10.0 ** rng.uniform(-3, 3, 5000):
            mon.add(float(v))
            want = float(np.mean(np.array(list(mon._nis))))
            assert mon.mean == want and type(mon.mean) is float
