"""A gain-tuning session: segments (one per setpoint and gain set) and step tests.

The engine hands :class:`TuningJournal` every tick (:meth:`TuningJournal.on_tick`) and the
``step`` command (:meth:`TuningJournal.start_step`); the journal computes, the console shows.

Segments
--------
Every setpoint or gain change starts a *segment*: from the first tick controlled with the new
values to the first tick of the next change (``start_s``, ``duration_s``). Per axis (x, psi,
z, ydot: the engine's ``errors`` e_x m, e_psi_deg deg, e_z m, e_ydot m/s, each against the
setpoint in force, on the estimate):

* ``rms`` and ``max`` (of |e|) over the ticks from ``settle_s`` (:data:`SEGMENT_SETTLE_S`,
  5 s) after the segment's start, ticks with an error only (e_x, e_psi, e_ydot exist while
  steering on the wall);
* ``settling_s``: from the start to the start of the last stretch of ticks with |e| inside
  the axis' *band* to the segment's end (None while the last tick is outside);
* for an axis whose setpoint changed by Delta at the start (a step): ``overshoot_pct``
  = 100 max(0, max sign(Delta) e) / |Delta| (the peak past the new setpoint, relative to the
  step) and ``rise_s`` (10-90 %: from the first tick with 1 + e/Delta >= 0.1 to the first
  with >= 0.9);
* ``band``: max(:data:`SETTLING_FRACTION` (2 %) of |Delta|, the axis' paper bound
  (:data:`BAND_BOUNDS`, paper-calm's 5 cm, 5 deg, 3 cm, 5 mm/s)). A band tighter than the
  bound is crossed by the sonar's noise alone (e_x: 8 mm standard deviation in paper-calm),
  so the settling time would measure the noise, not the loop.

And over the whole segment: ``effort`` (mean |tau| per axis X, Y, Z, N: N, N, N, N m),
``effort_pct`` (the mean over the axes of mean |tau| / tau_max, %), ``saturation`` (share of
ticks with an axis saturated) and ``fixes_rejected`` (in the segment). ``changes`` are the
setpoints and gains that differ from the first segment's; ``cause`` what started it.

A closed segment is written to the recording (kind ``segment``); telemetry shows the last
:data:`SEGMENTS_SHOWN`, the open one last (``open`` true).

Step tests
----------
``{"op": "step", "key": K, "size": S, "hold_s": H}`` (K one of x_d, psi_d_deg, z_d,
ydot_d; S in K's units, non-zero; H in [1, 120] s, default 20) adds S to K's setpoint, holds
it H seconds, then returns it to the value before (a ``set`` command, recorded as such). It
is refused unless the mode is SERVOING, while another step runs, or if K + S is outside K's
bounds or (x_d) nearer the wall than the minimum standoff; the ack names why. The step is
the segment it starts: its ``result`` (rise_s, overshoot_pct, settling_s, band, over the
hold) is that segment's figures for K's axis, written to the recording (kind ``step``). It is
aborted (the setpoint returned, unless the operator set K himself) when the mode leaves
SERVOING or the operator changes a setpoint or gain during the hold.
"""
from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from numba import njit

from core.validate import ParameterError, bounded, number

#: the axes, their error keys in the engine's ``errors`` and their setpoint keys
AXES = ("x", "psi", "z", "ydot")
ERROR_KEYS = {"x": "e_x", "psi": "e_psi_deg", "z": "e_z", "ydot": "e_ydot"}
STEP_KEYS = {"x_d": "x", "psi_d_deg": "psi", "z_d": "z", "ydot_d": "ydot"}
#: segment error statistics start this long after a segment's start, s
SEGMENT_SETTLE_S = 5.0
#: the settling band's fraction of a step
SETTLING_FRACTION = 0.02
#: segments in telemetry (the recording keeps every one)
SEGMENTS_SHOWN = 8
#: a step test's hold, s: bounds and default
STEP_HOLD_S = (1.0, 120.0)
STEP_DEFAULT_HOLD_S = 20.0
#: a value change smaller than this is no change
_EPS = 1e-12


@dataclass(frozen=True, slots=True)
class Bounds:
    """Steady-state error bounds (paper §III), on the true state after settle_s.

    Attributes
    ----------
    ex_max_m : float
        Sonar-to-wall distance error, m.
    epsi_max_deg : float
        Wall-relative yaw error, deg.
    ez_max_m : float
        Depth error, m.
    eydot_max_mps : float
        Along-wall velocity error (1 s averages), m/s.
    """

    ex_max_m: float
    epsi_max_deg: float
    ez_max_m: float
    eydot_max_mps: float

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    def by_axis(self) -> dict[str, float]:
        """{"x": m, "psi": deg, "z": m, "ydot": m/s}: the bound of each of :data:`AXES`."""
        return {"x": self.ex_max_m, "psi": self.epsi_max_deg, "z": self.ez_max_m,
                "ydot": self.eydot_max_mps}


#: The paper's figures, as tests/test_paper_runs.py asserts them for seeds 1-10.
PAPER_BOUNDS: dict[str, Bounds] = {
    "paper-calm": Bounds(0.05, 5.0, 0.03, 0.005),
    "paper-waves": Bounds(0.08, 10.0, 0.05, 0.02),
}
#: the bounds of the settling band and of the console's error plots (the tighter, calm set)
BAND_BOUNDS = PAPER_BOUNDS["paper-calm"]


# The running figures of a segment (O(1) memory, any length) are one array, ``_Segment.stats``,
# shape (5, 12): a row per axis of AXES, then the segment's own (:func:`segment_update` takes
# a tick's errors and thrust into it in one compiled call). An axis' row:
_T0, _SETTLE_FROM, _DELTA, _BAND = 0, 1, 2, 3   # start (s), statistics from (s), step, band
_N, _SUMSQ, _MAX = 4, 5, 6                      # ticks counted, sum of e^2, max |e|
_PEAK = 7                                       # max sign(delta) e, past the new setpoint
_T10, _T90 = 8, 9                               # first ticks 10 % / 90 % of the way (NaN: none)
_INSIDE_FROM, _LAST_INSIDE = 10, 11             # start of the stretch inside the band (NaN: none),
#                                                 the last tick inside it (1.0) or not (0.0)
#: the segment's row (index 4): ticks, ticks with an axis saturated, then sum |tau| X, Y, Z, N
_TICKS, _SAT_TICKS, _TAU_ABS = 0, 1, 2
_SEG_ROW = len(AXES)
_F8 = np.dtype(np.float64)


@njit("void(float64[:, ::1], float64, optional(float64), optional(float64), optional(float64), "
      "optional(float64), float64[::1], boolean)", cache=True)
def segment_update(stats: np.ndarray, t: float, e_x, e_psi_deg, e_z, e_ydot, tau: np.ndarray,
                   saturated: bool) -> None:
    """Take one tick into a segment's running figures (module docstring), in place.

    For each axis with an error this tick (not None, finite): the RMS and max count it from
    the axis' ``settle_from`` (less 1 ns) on; the stretch inside the band starts (or ends)
    here; for a step (``delta`` != 0) the peak past the new setpoint and the first ticks
    10 % and 90 % of the way (``1 + e / delta``). Then the tick, its saturation and its
    |tau| per axis.

    Parameters
    ----------
    stats : ndarray, shape (5, 12)
        ``_Segment.stats`` (the column layout above); updated.
    t : float
        The tick's time, s.
    e_x, e_psi_deg, e_z, e_ydot : float or None
        The engine's errors (m, deg, m, m/s; None: none this tick).
    tau : ndarray, shape (4,)
        The thrust sent, X, Y, Z (N), N (N m).
    saturated : bool
        An axis was clipped this tick.
    """
    for k, e in enumerate((e_x, e_psi_deg, e_z, e_ydot)):
        if e is None or not math.isfinite(e):
            continue
        s = stats[k]
        a = abs(e)
        if t >= s[_SETTLE_FROM] - 1e-9:
            s[_N] += 1.0
            s[_SUMSQ] += e * e
            if a > s[_MAX]:
                s[_MAX] = a
        if a <= s[_BAND]:
            if s[_LAST_INSIDE] == 0.0:
                s[_INSIDE_FROM] = t
            s[_LAST_INSIDE] = 1.0
        else:
            s[_LAST_INSIDE] = 0.0
        delta = s[_DELTA]
        if delta != 0.0:
            v = math.copysign(1.0, delta) * e
            if v > s[_PEAK]:   # max(peak, v), as Python's max keeps the first of equals
                s[_PEAK] = v
            p = 1.0 + e / delta   # the way from the old setpoint to the new
            if math.isnan(s[_T10]) and p >= 0.1:
                s[_T10] = t
            if math.isnan(s[_T90]) and p >= 0.9:
                s[_T90] = t
    g = stats[_SEG_ROW]
    g[_TICKS] += 1.0
    for i in range(4):
        g[_TAU_ABS + i] += abs(tau[i])
    if saturated:
        g[_SAT_TICKS] += 1.0


def _none(v: float) -> float | None:
    return None if math.isnan(v) else v


def _axis_row(s: np.ndarray) -> dict:
    """One axis' figures from its row of ``_Segment.stats`` (module docstring)."""
    t0, n, delta, peak = float(s[_T0]), float(s[_N]), float(s[_DELTA]), float(s[_PEAK])
    t10, t90 = _none(float(s[_T10])), _none(float(s[_T90]))
    step = bool(delta)
    return {
        "rms": math.sqrt(float(s[_SUMSQ]) / n) if n else None,
        "max": float(s[_MAX]) if n else None,
        "settling_s": (float(s[_INSIDE_FROM]) - t0) if s[_LAST_INSIDE] else None,
        "overshoot_pct": 100.0 * max(0.0, peak) / abs(delta) if step and (
            t10 is not None or peak > 0.0) else None,
        "rise_s": (t90 - t10) if step and t10 is not None and t90 is not None else None,
        "band": float(s[_BAND]), "delta": delta if step else None,
    }


class _AxisStats:
    """One axis' running figures as recordings made before 2026-12-24 hold them (a
    ``_Segment``'s ``axes``), kept to read them: :meth:`_Segment.from_layout_before` turns
    them into ``_Segment.stats``. (None: no such tick yet.)"""

    __slots__ = ("t0", "settle_from", "delta", "band", "n", "sumsq", "max", "peak", "t10",
                 "t90", "inside_from", "last_inside")


class _Segment:
    """One segment's bookkeeping (see the module docstring): its running figures in one
    array, ``stats`` (:func:`segment_update`)."""

    def __init__(self, n: int, t0: float, params: dict, deltas: dict, cause: str, settle_s: float,
                 bounds: dict, fixes_rejected: int) -> None:
        self.n, self.t0, self.t_last, self.params, self.cause = n, t0, t0, params, cause
        self.settle_s = settle_s
        stats = np.zeros((len(AXES) + 1, 12))
        for k, a in enumerate(AXES):
            delta = deltas.get(a, 0.0)
            s = stats[k]
            s[_T0], s[_SETTLE_FROM], s[_DELTA] = t0, t0 + settle_s, delta
            s[_BAND] = max(SETTLING_FRACTION * abs(delta), bounds[a])
            s[_T10] = s[_T90] = s[_INSIDE_FROM] = math.nan
        self.stats = stats
        self.fixes0 = self.fixes1 = fixes_rejected
        self.end: float | None = None

    @staticmethod
    def from_layout_before(seg: "_Segment") -> "_Segment":
        """A segment restored from a recording made before its figures were one array (its
        ``axes`` of :class:`_AxisStats`, ``ticks``, ``sat_ticks``, ``tau_abs``): the same
        figures in ``stats``, in place; a segment of today's layout as it is."""
        d = seg.__dict__
        if "stats" in d:
            return seg
        stats = np.zeros((len(AXES) + 1, 12))
        for k, a in enumerate(AXES):
            ax, s = d["axes"][a], stats[k]
            for col, name in ((_T0, "t0"), (_SETTLE_FROM, "settle_from"), (_DELTA, "delta"),
                              (_BAND, "band"), (_N, "n"), (_SUMSQ, "sumsq"), (_MAX, "max"),
                              (_PEAK, "peak"), (_T10, "t10"), (_T90, "t90"),
                              (_INSIDE_FROM, "inside_from")):
                v = getattr(ax, name)
                s[col] = math.nan if v is None else v
            s[_LAST_INSIDE] = 1.0 if ax.last_inside else 0.0
        g = stats[_SEG_ROW]
        g[_TICKS], g[_SAT_TICKS] = d.pop("ticks"), d.pop("sat_ticks")
        g[_TAU_ABS:_TAU_ABS + 4] = d.pop("tau_abs")
        del d["axes"]
        seg.stats = stats
        return seg

    def axis_row(self, axis: str) -> dict:
        """One axis' figures (rms, max, settling_s, overshoot_pct, rise_s, band, delta)."""
        return _axis_row(self.stats[AXES.index(axis)])

    def row(self, first: dict, tau_max: tuple) -> dict:
        g = self.stats[_SEG_ROW]
        ticks = float(g[_TICKS])
        n = max(ticks, 1.0)
        effort = [float(v) / n for v in g[_TAU_ABS:_TAU_ABS + 4]]
        end = self.end if self.end is not None else self.t_last
        return {
            "n": self.n, "start_s": self.t0, "duration_s": end - self.t0, "open": self.end is None,
            "cause": self.cause, "settle_s": self.settle_s,
            "changes": {k: v for k, v in self.params.items()
                        if k in first and abs(v - first[k]) > _EPS},
            "axes": {a: _axis_row(self.stats[k]) for k, a in enumerate(AXES)},
            "effort": effort,
            "effort_pct": 100.0 * sum(e / m for e, m in zip(effort, tau_max)) / 4.0,
            "saturation": float(g[_SAT_TICKS]) / n if ticks else 0.0,
            "fixes_rejected": self.fixes1 - self.fixes0,
        }


def _fmt_change(key: str, old: float | None, new: float) -> str:
    if old is None:
        return f"{key}={new:.4g}"
    return f"{key} {new - old:+.4g}" if key in STEP_KEYS else f"{key}={new:.4g}"


class TuningJournal:
    """Segments and step tests of one core session (module docstring).

    Parameters
    ----------
    tau_max : (4,) actuator limits X, Y, Z, N (N, N m), for ``effort_pct``.
    settle_s : float
        Segment statistics from this long after a segment's start, s (default 5).
    bounds : Bounds
        The settling band's floor (default :data:`BAND_BOUNDS`).
    record : callable or None
        ``record(kind, t, payload)``: where closed segments and step results go (the
        engine's recorder).
    """

    def __init__(self, tau_max: Any, settle_s: float = SEGMENT_SETTLE_S,
                 bounds: Bounds = BAND_BOUNDS,
                 record: Callable[[str, float, dict], Any] | None = None) -> None:
        self.tau_max = tuple(float(v) for v in tau_max)
        self.settle_s = bounded("settle_s", settle_s, 0.0, 600.0, unit="s")
        self.bounds = bounds
        self._band = bounds.by_axis()
        self._record = record
        self.segments: deque[dict] = deque(maxlen=200)  # closed rows, oldest first
        self._seg: _Segment | None = None
        self._first: dict | None = None
        #: the setpoint and gains the last tick saw (by identity; (None, None) after a
        #: restore: compared by value at the next tick)
        self._objs: tuple = (None, None)
        self._errors_prev: dict = {}
        #: the step test: {"state": idle|holding|done|aborted, ...} (telemetry ``step``)
        self.step: dict = {"state": "idle"}
        self._step_pending = False   # applied, not yet seen by a tick
        self._return_pending = False  # a step's return sent, not yet seen by a tick
        self._command: dict | None = None  # for the engine to apply after this tick

    _STATE = ("segments", "_seg", "_first", "_errors_prev", "step", "_step_pending",
              "_return_pending", "_command")

    def state(self) -> dict:
        """The closed segments, the open one, the step test and its pending flags (a
        recording's start, :mod:`core.engine.state`)."""
        return {k: getattr(self, k) for k in self._STATE}

    def restore(self, state: dict) -> None:
        """Take back what :meth:`state` gave (the setpoint and gains are then compared by value)."""
        for k, v in state.items():
            setattr(self, k, v)
        if self._seg is not None:   # (a recording made before the figures were one array)
            self._seg = _Segment.from_layout_before(self._seg)
        self._objs = (None, None)

    @property
    def law_segment(self) -> tuple:
        """(setpoint, gains, the open segment's figures) as the last tick left them: a control
        law that takes a tick into the journal in its own compiled call does so only while
        the setpoint and gains in force are these (:func:`core.control.control_tick`; the
        engine's ``_follow``), else the journal's :meth:`on_tick` takes the tick itself;
        (None, None, None) before the first tick and after a restore."""
        sp, gains = self._objs
        return (None, None, None) if sp is None else (sp, gains, self._seg.stats)

    # ------------------------------------------------------------------ per tick
    def on_tick(self, t: float, mode: str, setpoint: Any, gains: Any, errors: dict, tau: Any,
                saturated: Any, fixes_rejected: int, taken: bool = False) -> dict | None:
        """Take one tick. ``setpoint`` / ``gains``: the engine's Setpoint and Gains (their
        ``as_dict``); ``errors``: the engine's errors dict. ``taken``: the tick's errors,
        thrust and saturation were taken into the open segment already, by the control law's
        compiled call (:attr:`law_segment`: only while this setpoint and these gains are the
        ones the journal holds). Returns a command for the engine to apply (a step test's
        return) or None."""
        if setpoint is not self._objs[0] or gains is not self._objs[1]:  # replaced on a change
            params = {**setpoint.as_dict(), **gains.as_dict()}
            if self._seg is None or any(abs(v - self._seg.params.get(k, math.inf)) > _EPS
                                        for k, v in params.items()):
                self._new_segment(t, params, fixes_rejected)
            self._objs = (setpoint, gains)   # (after: an as_dict that raised leaves it as was)
        seg = self._seg
        seg.t_last = t
        if not taken:
            # the tick into the segment (:func:`segment_update`, compiled): its errors (the
            # axes of AXES by their ERROR_KEYS), thrust X, Y, Z, N and saturation flags
            # (arrays or sequences of 4)
            get = errors.get
            if type(tau) is not np.ndarray or tau.dtype is not _F8:   # (a sequence of 4)
                tau = np.ascontiguousarray(tau, dtype=np.float64)
            segment_update(seg.stats, t, get("e_x"), get("e_psi_deg"), get("e_z"),
                           get("e_ydot"), tau,
                           any(saturated.tolist() if hasattr(saturated, "tolist") else saturated))
        seg.fixes1 = fixes_rejected
        cmd = self._watch_step(t, mode) if self.step.get("state") == "holding" else None
        if self._command is not None:   # an abort's return, made when a segment began
            cmd, self._command = cmd or self._command, None
        if cmd is not None:
            self._return_pending = True
        return cmd

    def _new_segment(self, t: float, params: dict, fixes_rejected: int) -> None:
        old = self._seg
        prev = old.params if old is not None else {}
        deltas = {STEP_KEYS[k]: params[k] - prev[k] for k in STEP_KEYS
                  if k in prev and abs(params[k] - prev[k]) > _EPS}
        changed = [k for k, v in params.items() if k in prev and abs(v - prev[k]) > _EPS]
        cause = "start" if old is None else " ".join(_fmt_change(k, prev.get(k), params[k]) for k in changed)
        if self._step_pending:
            cause = f"step {self.step['key']} {self.step['size']:+g}"
        elif self._return_pending:
            self._return_pending = False
            cause = f"step return {self.step['key']}"
        elif self.step.get("state") == "holding":
            self._command = self._abort(t, f"{', '.join(changed)} changed during the step",
                                        operator_set=self.step["key"] in changed)
        if old is not None:
            old.end = t
            row = old.row(self._first, self.tau_max)
            self.segments.append(row)
            if self._record is not None:
                self._record("segment", t, row)
        self._seg = _Segment(old.n + 1 if old is not None else 0, t, params, deltas, cause,
                             self.settle_s, self._band, fixes_rejected)
        if self._first is None:
            self._first = dict(params)
        if self._step_pending:
            self._step_pending = False
            self.step.update(t0=t, state="holding", segment=self._seg.n)

    # ------------------------------------------------------------------ step tests
    def start_step(self, cmd: dict, t: float, mode: str, setpoint: dict, min_standoff_m: float,
                   apply: Callable[[dict], dict]) -> dict:
        """The ``step`` command: validate, apply the step with ``apply({key: value})`` (the
        engine's validated set) and answer an ack naming what was applied or why not."""
        def refuse(msg: str) -> dict:
            return {"ok": False, "op": "step", "error": msg}
        key = cmd.get("key")
        if key not in STEP_KEYS:
            return refuse(f"key: {key!r} cannot be stepped; known: {', '.join(STEP_KEYS)}")
        try:
            size = number("size", cmd.get("size"))
            if size == 0.0:
                raise ParameterError("size: 0 is no step")
            hold = bounded("hold_s", cmd.get("hold_s", STEP_DEFAULT_HOLD_S), *STEP_HOLD_S, unit="s")
        except ValueError as exc:
            return refuse(str(exc))
        if self.step.get("state") == "holding" or self._step_pending:
            s = self.step
            return refuse(f"a step test is running ({s['key']} {s['size']:+g}); wait for it to end")
        if mode != "SERVOING":
            return refuse(f"mode: the vehicle is {mode}, a step test needs SERVOING")
        old = float(setpoint[key])
        target = old + size
        if key == "x_d" and target < min_standoff_m:
            return refuse(f"size: x_d {old:g} {size:+g} = {target:g} m is below the minimum "
                          f"standoff {min_standoff_m:g} m")
        try:
            applied = apply({key: target})[key]
        except ValueError as exc:
            return refuse(f"size: {key} {old:g} {size:+g}: {exc}")
        self.step = {"state": "applied", "key": key, "size": size, "hold_s": hold, "from": old,
                     "to": applied, "t_cmd": t, "t0": None, "elapsed_s": 0.0, "result": None,
                     "reason": ""}
        self._step_pending = True
        return {"ok": True, "op": "step", "applied": {"key": key, "from": old, "to": applied,
                                                      "hold_s": hold}}

    def _watch_step(self, t: float, mode: str) -> dict | None:
        s = self.step
        if s.get("state") != "holding":
            return None
        s["elapsed_s"] = t - s["t0"]
        if mode != "SERVOING":
            return self._abort(t, f"mode {mode}")
        if s["elapsed_s"] >= s["hold_s"] - 1e-9:
            s["result"] = self._step_result()
            s["state"], s["reason"] = "done", f"held {s['hold_s']:g} s, returned"
            if self._record is not None:
                self._record("step", t, dict(s))
            return {"op": "set", "key": s["key"], "value": s["from"]}
        return None

    def _step_result(self) -> dict:
        r = self._seg.axis_row(STEP_KEYS[self.step["key"]]) if self._seg is not None else {}
        return {k: r.get(k) for k in ("rise_s", "overshoot_pct", "settling_s", "band")}

    def _abort(self, t: float, reason: str, operator_set: bool = False) -> dict | None:
        s = self.step
        s["result"] = self._step_result()
        s["state"], s["reason"] = "aborted", reason
        s["returned"] = not operator_set
        if self._record is not None:
            self._record("step", t, dict(s))
        return None if operator_set else {"op": "set", "key": s["key"], "value": s["from"]}

    # ------------------------------------------------------------------ telemetry
    def telemetry(self) -> dict:
        """``{"segments": [last SEGMENTS_SHOWN rows, the open one last], "step": {...},
        "settle_s", "bounds": {x, psi, z, ydot}}`` (telemetry ``tuning``)."""
        rows = list(self.segments)[-(SEGMENTS_SHOWN - 1):] if SEGMENTS_SHOWN > 1 else []
        if self._seg is not None:
            rows.append(self._seg.row(self._first or {}, self.tau_max))
        step = {k: v for k, v in self.step.items() if k != "returned"}
        return {"segments": rows, "step": step, "settle_s": self.settle_s,
                "bounds": self._band}
