"""Tuning segments and step tests (core/tuning.py), on real lockstep runs of the simulator.

The figures the engine's journal reports are checked against ones computed here, from the
JSON-lines recording (``--record``) of the same run, by plain numpy over the recorded ticks:
the segment boundaries come from the recorded commands (the first tick after an applied
``set``), not from the journal's own rows.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from core.clock import run_lockstep
from core.recording import open_recorder
from tools.jsonl import engine_records
from core.server import make_engine
from core.tuning import (AXES, BAND_BOUNDS, ERROR_KEYS, SEGMENT_SETTLE_S, SETTLING_FRACTION,
                         PAPER_BOUNDS)
from sim.experiments.run import run_scenario
from sim.scenario import ScheduleItem, load_scenario
from sim.serve import scenario_parts

SCHEDULE = (ScheduleItem(25.0, {"kx": 1.2}), ScheduleItem(40.0, {"x_d": 3.0}),
            ScheduleItem(55.0, {"kv": 30.0, "psi_d_deg": 4.0}))


def ticks_of(records):
    """(t, errors (n, 4) NaN where absent, |tau| (n, 4)) of the recorded ticks."""
    ticks = [r for r in records if r["kind"] == "tick"]
    t = np.array([r["t"] for r in ticks])
    e = np.array([[np.nan if r["errors"].get(ERROR_KEYS[a]) is None else r["errors"][ERROR_KEYS[a]]
                   for a in AXES] for r in ticks])
    tau = np.abs(np.array([r["tau"] for r in ticks]))
    return t, e, tau


def boundaries(records, t):
    """Segment starts: the first tick, and the first tick after each applied set command."""
    starts = [t[0]]
    for r in records:
        if r["kind"] == "command" and r["command"]["op"] == "set" and r["ack"]["ok"]:
            later = t[t > r["t"] + 1e-9]
            starts.append(float(later[0]))
    return starts


def independent_axis(t, e, t0, t1, settle_s):
    """RMS and max |e| over [t0 + settle_s, t1), ticks with an error."""
    m = (t >= t0 + settle_s - 1e-9) & (t < t1 - 1e-9) & np.isfinite(e)
    return float(np.sqrt(np.mean(e[m] ** 2))), float(np.abs(e[m]).max())


def independent_step(t, e, t0, t1, delta, band):
    """Overshoot %, 10-90 % rise time and settling time (last entry into the band) of the
    error ``e`` over [t0, t1) after a setpoint step ``delta``."""
    m = (t >= t0 - 1e-9) & (t < t1 - 1e-9)
    ts, es = t[m], e[m]
    overshoot = 100.0 * max(0.0, float(np.max(np.sign(delta) * es))) / abs(delta)
    progress = 1.0 + es / delta
    rise = ts[np.argmax(progress >= 0.9)] - ts[np.argmax(progress >= 0.1)]
    outside = np.flatnonzero(np.abs(es) > band)
    settling = ts[outside[-1] + 1] - t0 if outside.size else 0.0
    return overshoot, rise, settling


@pytest.fixture(scope="module")
def scheduled_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("tuning") / "run.mcap"
    sc = replace(load_scenario("paper-calm"), schedule=SCHEDULE)
    run_scenario(sc, seed=1, duration=70.0, record=str(path), keep_series=False)
    return engine_records(path)


def test_segment_metrics_equal_those_computed_from_the_recorded_run(scheduled_run):
    records = scheduled_run
    t, e, tau = ticks_of(records)
    starts = boundaries(records, t)
    rows = [r for r in records if r["kind"] == "segment"]
    assert len(starts) == 4 and len(rows) == 3  # the last segment is still open at the end
    assert [r["start_s"] for r in rows] == pytest.approx(starts[:3], abs=1e-9)
    for row, t0, t1 in zip(rows, starts, starts[1:]):
        assert row["duration_s"] == pytest.approx(t1 - t0)
        for k, a in enumerate(AXES):
            rms, mx = independent_axis(t, e[:, k], t0, t1, SEGMENT_SETTLE_S)
            got = row["axes"][a]
            assert got["rms"] == pytest.approx(rms, rel=1e-9), (row["n"], a)
            assert got["max"] == pytest.approx(mx, rel=1e-9), (row["n"], a)
        m = (t >= t0 - 1e-9) & (t < t1 - 1e-9)
        assert row["effort"] == pytest.approx(tau[m].mean(axis=0).tolist(), rel=1e-9)
    # what differs from the first segment, and what started each
    assert rows[0]["cause"] == "start" and rows[0]["changes"] == {}
    assert rows[1]["cause"] == "kx=1.2" and rows[1]["changes"] == {"kx": 1.2}
    assert rows[2]["cause"] == "x_d +0.5" and rows[2]["changes"] == {"kx": 1.2, "x_d": 3.0}
    # the x_d step at 40 s: overshoot, rise and settling as computed from the ticks
    t0, t1 = starts[2], starts[3]
    band = max(SETTLING_FRACTION * 0.5, BAND_BOUNDS.ex_max_m)
    overshoot, rise, settling = independent_step(t, e[:, 0], t0, t1, 0.5, band)
    x = rows[2]["axes"]["x"]
    assert x["delta"] == pytest.approx(0.5) and x["band"] == band
    assert x["overshoot_pct"] == pytest.approx(overshoot, rel=1e-9) and overshoot > 1.0
    assert x["rise_s"] == pytest.approx(rise, abs=1e-9)
    assert x["settling_s"] == pytest.approx(settling, abs=1e-9)
    assert rows[2]["axes"]["psi"]["overshoot_pct"] is None  # psi_d did not change there


def test_paper_bounds_have_one_home_in_core():
    from sim.experiments.sweep import scoring
    assert scoring.PAPER_BOUNDS is PAPER_BOUNDS
    assert BAND_BOUNDS.by_axis() == {"x": 0.05, "psi": 5.0, "z": 0.03, "ydot": 0.005}


class Lockstep:
    """The real engine on the paper-calm simulator, in lockstep, recorded, with the truth
    of every tick kept."""

    def __init__(self, path, seed=1):
        self.parts = scenario_parts("paper-calm", seed)
        self.rec = open_recorder(path, lossless=True)
        self.engine = make_engine(self.parts, None, recorder=self.rec)
        self.truth: list[tuple[float, float]] = []

    def run(self, seconds):
        run_lockstep(self.engine, self.parts.link, seconds,
                     lambda eng: self.truth.append((eng.t, self.parts.truth()["x"])))

    def close(self):
        self.rec.close()
        self.parts.link.close()


@pytest.fixture()
def lockstep(tmp_path):
    ls = Lockstep(tmp_path / "step.mcap")
    try:
        yield ls
    finally:
        ls.close()


def test_step_test_reports_the_overshoot_of_the_simulated_step(lockstep, tmp_path):
    eng = lockstep.engine
    assert eng.command({"op": "arm"})["ok"]
    lockstep.run(30.0)
    assert eng.mode == "SERVOING"
    ack = eng.command({"op": "step", "key": "x_d", "size": 0.5, "hold_s": 15.0})
    assert ack == {"ok": True, "op": "step", "applied": {"key": "x_d", "from": 2.5, "to": 3.0,
                                                          "hold_s": 15.0}}
    lockstep.run(20.0)
    step = eng.telemetry()["tuning"]["step"]
    assert step["state"] == "done" and eng.follower.setpoint.x_d == 2.5  # held, then returned
    lockstep.close()
    records = engine_records(tmp_path / "step.mcap")
    t, e, _ = ticks_of(records)
    t0 = step["t0"]
    ret = next(r for r in records if r["kind"] == "command" and r["command"] == {
        "op": "set", "key": "x_d", "value": 2.5})
    assert ret["ack"]["ok"] and ret["t"] == pytest.approx(t0 + 15.0)
    t1 = float(t[t > ret["t"] + 1e-9][0])  # the first tick on the old setpoint again
    band = max(0.02 * 0.5, 0.05)
    overshoot, rise, settling = independent_step(t, e[:, 0], t0, t1, 0.5, band)
    res = step["result"]
    assert res["overshoot_pct"] == pytest.approx(overshoot, abs=1e-9)
    assert res["rise_s"] == pytest.approx(rise, abs=1e-9)
    assert res["settling_s"] == pytest.approx(settling, abs=1e-9)
    assert 2.0 < res["overshoot_pct"] < 20.0 and 1.0 < res["rise_s"] < 10.0
    # and it is the overshoot of the vehicle, not of the estimate alone: the true distance
    # over the same ticks, past where it stood before the step (the last second's mean: the
    # estimate's bias of a centimetre or two cancels) plus the step, within 1.5 points
    tt = np.array(lockstep.truth)
    before = tt[(tt[:, 0] >= t0 - 1.0) & (tt[:, 0] < t0 - 1e-9), 1].mean()
    m = (tt[:, 0] >= t0 - 1e-9) & (tt[:, 0] < t1 - 1e-9)
    true_overshoot = 100.0 * max(0.0, float((tt[m, 1] - before - 0.5).max())) / 0.5
    assert res["overshoot_pct"] == pytest.approx(true_overshoot, abs=1.5)
    # the result is in the recording
    rec = [r for r in records if r["kind"] == "step"]
    assert len(rec) == 1 and rec[0]["result"] == pytest.approx(res)


def test_step_refused_unless_servoing_and_the_ack_names_why(lockstep):
    eng = lockstep.engine
    ack = eng.command({"op": "step", "key": "x_d", "size": 0.3})
    assert ack["ok"] is False and ack["error"] == "mode: the vehicle is DISARMED, a step test needs SERVOING"
    eng.command({"op": "arm"})
    lockstep.run(0.1)
    assert eng.mode == "SEARCHING"
    ack = eng.command({"op": "step", "key": "psi_d_deg", "size": 5})
    assert "the vehicle is SEARCHING, a step test needs SERVOING" in ack["error"]
    assert eng.follower.setpoint.psi_d_deg == 0.0 and eng.telemetry()["tuning"]["step"]["state"] == "idle"


def test_step_refused_nearer_than_the_standoff_or_outside_the_bounds(lockstep):
    eng = lockstep.engine
    eng.command({"op": "arm"})
    lockstep.run(20.0)
    assert eng.mode == "SERVOING"
    ack = eng.command({"op": "step", "key": "x_d", "size": -1.6})
    assert ack["error"] == "size: x_d 2.5 -1.6 = 0.9 m is below the minimum standoff 1 m"
    ack = eng.command({"op": "step", "key": "psi_d_deg", "size": 50})
    assert ack["error"] == "size: psi_d_deg 0 +50: psi_d_deg: 50 is out of bounds [-45, 45] deg"
    assert "key: 'kx' cannot be stepped" in eng.command({"op": "step", "key": "kx", "size": 1})["error"]
    assert eng.command({"op": "step", "key": "z_d", "size": 0})["error"] == "size: 0 is no step"
    assert "hold_s: 500 is out of bounds [1, 120] s" in eng.command(
        {"op": "step", "key": "z_d", "size": 0.1, "hold_s": 500})["error"]
    assert eng.follower.setpoint.as_dict() == {"x_d": 2.5, "psi_d_deg": 0.0, "z_d": 0.75, "ydot_d": 0.025}
    assert eng.command({"op": "step", "key": "z_d", "size": 0.1, "hold_s": 5})["ok"]
    ack = eng.command({"op": "step", "key": "z_d", "size": 0.1})
    assert ack["error"] == "a step test is running (z_d +0.1); wait for it to end"


def test_step_aborted_and_returned_when_the_mode_leaves_servoing(lockstep):
    eng = lockstep.engine
    eng.command({"op": "arm"})
    lockstep.run(20.0)
    assert eng.command({"op": "step", "key": "z_d", "size": 0.2, "hold_s": 10})["ok"]
    lockstep.run(2.0)
    assert eng.follower.setpoint.z_d == pytest.approx(0.95)
    eng.command({"op": "stop"})
    lockstep.run(0.1)
    step = eng.telemetry()["tuning"]["step"]
    assert step["state"] == "aborted" and step["reason"] == "mode FAILSAFE"
    assert eng.follower.setpoint.z_d == pytest.approx(0.75)


def test_operator_change_during_a_step_aborts_it_and_starts_a_segment(lockstep):
    eng = lockstep.engine
    eng.command({"op": "arm"})
    lockstep.run(20.0)
    assert eng.command({"op": "step", "key": "x_d", "size": 0.4, "hold_s": 10})["ok"]
    lockstep.run(2.0)
    eng.command({"op": "set", "key": "kx", "value": 0.9})
    lockstep.run(0.1)
    tun = eng.telemetry()["tuning"]
    assert tun["step"]["state"] == "aborted" and tun["step"]["reason"] == "kx changed during the step"
    assert eng.follower.setpoint.x_d == pytest.approx(2.5)  # returned
    causes = [r["cause"] for r in tun["segments"]]
    assert causes[:3] == ["start", "step x_d +0.4", "kx=0.9"]
    assert causes[3] == "step return x_d" and tun["segments"][-1]["open"]
    assert tun["segments"][-1]["changes"] == {"kx": 0.9}


class _AxisRef:
    """One axis' running figures as core/tuning.py kept them in Python before they were
    one compiled array (issue 25): the reference the compiled update must equal to the bit,
    and the layout (``_AxisStats``' slots) recordings made before hold."""

    def __init__(self, t0, settle_s, delta, band):
        self.t0, self.settle_from, self.delta, self.band = t0, t0 + settle_s, delta, band
        self.n, self.sumsq, self.max, self.peak = 0, 0.0, 0.0, 0.0
        self.t10 = self.t90 = self.inside_from = None
        self.last_inside = False

    def add(self, t, e):
        if e is None or not np.isfinite(e):
            return
        e = float(e)
        a = abs(e)
        if t >= self.settle_from - 1e-9:
            self.n += 1
            self.sumsq += e * e
            self.max = max(self.max, a)
        if a <= self.band:
            if not self.last_inside:
                self.inside_from = t
            self.last_inside = True
        else:
            self.last_inside = False
        if self.delta:
            self.peak = max(self.peak, float(np.copysign(1.0, self.delta)) * e)
            p = 1.0 + e / self.delta
            if self.t10 is None and p >= 0.1:
                self.t10 = t
            if self.t90 is None and p >= 0.9:
                self.t90 = t

    def row(self):
        step = bool(self.delta)
        return {"rms": float(np.sqrt(self.sumsq / self.n)) if self.n else None,
                "max": self.max if self.n else None,
                "settling_s": (self.inside_from - self.t0) if self.last_inside else None,
                "overshoot_pct": 100.0 * max(0.0, self.peak) / abs(self.delta) if step and (
                    self.t10 is not None or self.peak > 0.0) else None,
                "rise_s": (self.t90 - self.t10) if step and self.t10 is not None
                and self.t90 is not None else None,
                "band": self.band, "delta": self.delta if step else None}


class _SegmentRef:
    """A segment's reference figures: each axis' :class:`_AxisRef` and the ticks, saturated
    ticks and |tau| sums, taken a tick at a time; ``check(row)`` asserts a telemetry row."""

    def __init__(self, axes):
        self.axes, self.tau_abs, self.ticks, self.sat_ticks = axes, [0.0] * 4, 0, 0

    def take(self, t, errors, tau, sat):
        for a in AXES:
            self.axes[a].add(t, errors[ERROR_KEYS[a]])
        self.ticks += 1
        self.sat_ticks += bool(sat.any())
        for k in range(4):
            self.tau_abs[k] += abs(float(tau[k]))

    def check(self, row):
        assert row["axes"] == {a: self.axes[a].row() for a in AXES}
        assert row["effort"] == [v / self.ticks for v in self.tau_abs]
        assert row["saturation"] == self.sat_ticks / self.ticks


def _random_ticks(rng, n, t0):
    """n ticks of errors (some None, some NaN, a step's approach), thrust and saturation."""
    for i in range(n):
        t = t0 + 0.02 * (i + 1)
        errors = {}
        for a, k in ERROR_KEYS.items():
            u = rng.uniform()
            errors[k] = (None if u < 0.05 else float("nan") if u < 0.07
                         else float(rng.normal(scale=0.1) - 0.5 * np.exp(-0.02 * i)))
        tau = rng.normal(scale=20.0, size=4)
        yield t, errors, tau, rng.uniform(size=4) < 0.05


def test_segment_figures_equal_the_python_running_statistics_to_the_bit():
    """A segment's figures, one compiled update a tick (issue 25), against the Python
    running statistics they were before (the reference above): 3000 random ticks, a step on
    two axes, errors missing or NaN now and then, the settle time crossed; every figure of
    the row equal (==), and the effort and saturation share."""
    from core.tuning import TuningJournal
    from core.control import Gains, Setpoint
    rng = np.random.default_rng(2512)
    j = TuningJournal((40.0, 20.0, 40.0, 8.0), settle_s=5.0)
    sp, g = Setpoint(), Gains()
    j.on_tick(0.0, "SERVOING", sp, g, {}, np.zeros(4), np.zeros(4, bool), 0)
    sp2 = sp.with_key("x_d", 3.0).with_key("psi_d_deg", 4.0)   # a step on x and psi
    band = BAND_BOUNDS.by_axis()
    deltas = {"x": 0.5, "psi": 4.0, "z": 0.0, "ydot": 0.0}
    t_start = 0.02
    ref = _SegmentRef({a: _AxisRef(t_start, 5.0, deltas[a],
                                   max(SETTLING_FRACTION * abs(deltas[a]), band[a]))
                       for a in AXES})
    first = True
    for t, errors, tau, sat in _random_ticks(rng, 3000, 0.0):
        j.on_tick(t, "SERVOING", sp2, g, errors, tau, sat, 0)
        if first:   # the segment the step starts begins at its first tick
            first = False
            assert j._seg.t0 == t_start
        ref.take(t, errors, tau, sat)
    row = j.telemetry()["segments"][-1]
    ref.check(row)
    assert row["axes"]["x"]["rise_s"] is not None and row["axes"]["psi"]["overshoot_pct"] > 0


def test_a_segment_recorded_in_the_layout_before_restores_and_goes_on_to_the_same_figures():
    """A recording begun in mid-session before the segment's figures were one array holds
    them as ``_AxisStats`` objects and the segment's ``ticks``, ``sat_ticks``, ``tau_abs``:
    restored (core.engine.state's encoding, decoded), the journal turns them into its array
    and, 500 ticks on, gives the figures the Python statistics give over all the ticks."""
    from core.engine.state import decode, encode
    from core.tuning import TuningJournal, _AxisStats, _Segment
    from core.control import Gains, Setpoint
    rng = np.random.default_rng(7)
    sp, g = Setpoint(), Gains()
    params = {**sp.as_dict(), **g.as_dict()}
    band = BAND_BOUNDS.by_axis()
    ref = _SegmentRef({a: _AxisRef(10.0, 5.0, 0.0, band[a]) for a in AXES})
    gen = _random_ticks(rng, 900, 10.0)
    for _ in range(400):
        ref.take(*next(gen))
    old = object.__new__(_Segment)   # the layout before, as its recording holds it
    axes = {}
    for a in AXES:
        ax = axes[a] = object.__new__(_AxisStats)
        for k in _AxisStats.__slots__:
            setattr(ax, k, getattr(ref.axes[a], k))
    old.__dict__.update(n=0, t0=10.0, t_last=18.0, params=params, cause="start", settle_s=5.0,
                        axes=axes, ticks=ref.ticks, sat_ticks=ref.sat_ticks,
                        tau_abs=list(ref.tau_abs), fixes0=0, fixes1=0, end=None)
    j = TuningJournal((40.0, 20.0, 40.0, 8.0), settle_s=5.0)
    j.restore(decode(encode({"_seg": old, "_first": dict(params)})))
    for t, errors, tau, sat in gen:
        j.on_tick(t, "SERVOING", sp, g, errors, tau, sat, 0)
        ref.take(t, errors, tau, sat)
    row = j.telemetry()["segments"][-1]
    assert row["start_s"] == 10.0 and row["cause"] == "start"
    ref.check(row)


def _journal_run(engine_cls):
    """paper-calm in a 0.1 m/s current across the wall, armed, 64 s of lockstep with the
    operator's changes (a gain, then a step test of x_d, a depth change during the next
    one: aborted), the link disarmed by another station for 2 s (thrust off, the engine
    still armed), re-armed; returns the engine and which ticks the law took into the
    journal itself."""
    from helpers import armed_in_a_current
    taken = []
    link, eng, _ = armed_in_a_current(engine_cls, "journal")
    journal_on_tick = eng.tuning.on_tick

    def counted(*a):
        taken.append(a[-1])
        return journal_on_tick(*a)
    eng.tuning.on_tick = counted
    run_lockstep(eng, link, 20.0)
    assert eng.command({"op": "set", "key": "kx", "value": 0.9})["ok"]
    run_lockstep(eng, link, 6.0)
    assert eng.command({"op": "step", "key": "x_d", "size": 0.4, "hold_s": 8.0})["ok"]
    run_lockstep(eng, link, 12.0)
    assert eng.command({"op": "step", "key": "z_d", "size": 0.1, "hold_s": 8.0})["ok"]
    run_lockstep(eng, link, 3.0)
    assert eng.command({"op": "set", "key": "x_d", "value": 2.7})["ok"]
    run_lockstep(eng, link, 9.0)
    link.sim.armed = False   # disarmed by another station: no thrust, the core still armed
    run_lockstep(eng, link, 2.0)
    link.sim.armed = True
    run_lockstep(eng, link, 12.0)
    return eng, taken


def test_the_law_taking_its_tick_into_the_journal_gives_the_figures_of_the_journal_alone():
    """The control law's compiled call takes the tick into the open segment (issue 25,
    core.control.control_tick) while the setpoint and gains are the journal's: over a run
    with gain and setpoint changes, a step test returned and one aborted, thrust off for
    2 s, in a current, every closed segment's row, the step results and the open segment's
    figures equal, to the bit, those of the journal taking every tick itself (an engine
    whose law is never handed the journal)."""
    import math
    from core.engine import Engine

    class JournalAlone(Engine):
        def _follow(self, est, x_d=None, z_d=None, ydot_d=None):
            # the law is not handed the journal (the tick's time hidden from it, then put
            # back: the tick sees that the law did not take it): on_tick takes it
            t, self._journal_t = self._journal_t, math.nan
            try:
                return super()._follow(est, x_d, z_d, ydot_d)
            finally:
                self._journal_t = t

    fused, taken = _journal_run(Engine)
    alone, taken_alone = _journal_run(JournalAlone)
    assert not any(taken_alone) and len(taken) == len(taken_alone) == 3200
    assert sum(taken) > 2000   # every tick on the wall but each change's first
    assert [s["cause"] for s in fused.tuning.segments] == [
        "start", "kx=0.9", "step x_d +0.4", "step return x_d", "step z_d +0.1", "x_d +0.2"]
    assert fused.tuning._seg.cause == "step return z_d"
    assert list(fused.tuning.segments) == list(alone.tuning.segments)
    assert fused.tuning.step == alone.tuning.step and fused.tuning.step["state"] == "aborted"
    assert fused.tuning._seg.stats.tobytes() == alone.tuning._seg.stats.tobytes()
    assert fused.tuning.telemetry() == alone.tuning.telemetry()
    # and the engines flew the same: the law's figures are the journal's business only
    assert fused.tau.tolist() == alone.tau.tolist() and fused.t == alone.t


def test_a_setpoint_whose_figures_raise_leaves_the_journal_as_before_the_tick():
    """``as_dict`` raising on the first tick: the journal holds no setpoint it has no segment
    for (law_segment none, not an AttributeError), and the next tick raises the same error
    again instead of a missing segment's; a good setpoint after it opens the segment."""
    from core.tuning import TuningJournal
    from core.control import Gains, Setpoint

    class _Broken:
        def as_dict(self):
            raise ValueError("setpoint: x_d 'abc' is not a number")

    j = TuningJournal((40.0, 20.0, 40.0, 8.0), settle_s=5.0)
    bad, g = _Broken(), Gains()
    for t in (0.0, 0.02):
        with pytest.raises(ValueError, match="x_d"):
            j.on_tick(t, "SERVOING", bad, g, {}, np.zeros(4), np.zeros(4, bool), 0)
        assert j.law_segment == (None, None, None)
    sp = Setpoint()
    j.on_tick(0.04, "SERVOING", sp, g, {}, np.zeros(4), np.zeros(4, bool), 0)
    held_sp, held_g, stats = j.law_segment
    assert held_sp is sp and held_g is g and j._seg.t0 == 0.04 and stats is j._seg.stats
