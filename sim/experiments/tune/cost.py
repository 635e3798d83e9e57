"""The cost of a run and of a trial: what ``sonarservo tune`` minimises (docs/SCENARIOS.md "Tuning").

Per run (one scenario, one seed), on the simulator's TRUE state as ``sonarservo run`` scores
it, with the four errors e_x (m), e_psi (deg), e_z (m) and e_ydot (1 s averages, m/s), each
divided by the scenario's paper bound B (:data:`sim.experiments.sweep.scoring.PAPER_BOUNDS`:
paper-waves 8 cm, 10 deg, 5 cm, 20 mm/s; a TOML scenario takes paper-calm's)::

    J = w_max    * mean over axes of  max|e| / B          (after settle_s)
      + w_rms    * mean over axes of  rms(e) / B          (after settle_s)
      + w_settle * t_settle / settle_s
      + w_effort * mean over axes of  rms(tau / tau_max)  (after settle_s)
      + w_sat    * saturation share                       (ticks with a saturated axis)

``t_settle`` is the time from which all four errors stay inside their bounds to the end of the
run (the run's duration if they are outside at the end). tau_max is the nominal model's
(40 N, 20 N, 40 N, 8 N m). Weights :data:`WEIGHTS`: 1, 1, 0.25, 0.25, 1.

A trial's cost is the mean of its runs' J over every scenario and seed. The constraint: the
vehicle never comes closer to the wall than the standoff (``min_wall_distance_m`` of every
run >= ``standoff_m``); a trial that breaks it, or whose run diverged (the simulator raised),
is infeasible and scored :data:`INFEASIBLE_COST` + 100 per metre too close
(:data:`DIVERGED_COST` if diverged), so it ranks after every feasible trial.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Sequence

import numpy as np

from core.control import REFERENCE_NOMINAL
from core.fossen import wrap
from sim.experiments.run import CSV_COLUMNS, _moving_average
from sim.experiments.sweep.scoring import PAPER_BOUNDS, Bounds

#: the series columns of :func:`sim.experiments.run.run_scenario` (its CSV columns but ``mode``)
SERIES_COLUMNS: tuple[str, ...] = tuple(c for c in CSV_COLUMNS if c != "mode")
_C = {name: i for i, name in enumerate(SERIES_COLUMNS)}

#: error axes: name, summary max key, summary rms key, Bounds attribute
AXES: tuple[tuple[str, str, str, str], ...] = (
    ("x", "ex_max_m", "ex_rms_m", "ex_max_m"),
    ("psi", "epsi_max_deg", "epsi_rms_deg", "epsi_max_deg"),
    ("z", "ez_max_m", "ez_rms_m", "ez_max_m"),
    ("ydot", "eydot_max_mps", "eydot_rms_mps", "eydot_max_mps"),
)

#: cost of an infeasible trial before its violation (m closer than the standoff) x 100
INFEASIBLE_COST = 1000.0
#: cost of a trial one of whose runs diverged
DIVERGED_COST = 10000.0


@dataclass(frozen=True, slots=True)
class Weights:
    """Weights of the cost terms (module docstring)."""

    max: float = 1.0
    rms: float = 1.0
    settle: float = 0.25
    effort: float = 0.25
    saturation: float = 1.0

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


WEIGHTS = Weights()
TERMS: tuple[str, ...] = tuple(WEIGHTS.as_dict())


def bounds_for(scenario: Any) -> Bounds:
    """The paper bounds a scenario is scored against (a TOML file: paper-calm's, as in sweep)."""
    return PAPER_BOUNDS.get(scenario.name, PAPER_BOUNDS["paper-calm"])


@dataclass(frozen=True, slots=True)
class ErrorSeries:
    """The four errors of a run over time (true state minus the setpoint in force).

    Attributes
    ----------
    t : ndarray, shape (n,)
        Time of each control tick, s.
    e_x, e_psi_deg, e_z : ndarray, shape (n,)
        Distance error (m), wall-relative yaw error (deg, wrapped), depth error (m).
    t_ydot : ndarray, shape (m,)
        End time of each 1 s window of the along-wall error, s (m = n - rate + 1).
    e_ydot : ndarray, shape (m,)
        Along-wall velocity error, 1 s moving averages, m/s.
    tau : ndarray, shape (n, 4)
        Commanded X, Y, Z, N (N, N m).
    """

    t: np.ndarray
    e_x: np.ndarray
    e_psi_deg: np.ndarray
    e_z: np.ndarray
    t_ydot: np.ndarray
    e_ydot: np.ndarray
    tau: np.ndarray

    def axis(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(time, error) of axis ``x``, ``psi``, ``z`` or ``ydot``."""
        if name == "ydot":
            return self.t_ydot, self.e_ydot
        return self.t, {"x": self.e_x, "psi": self.e_psi_deg, "z": self.e_z}[name]


def error_series(series: np.ndarray) -> ErrorSeries:
    """The errors of a run from :func:`run_scenario`'s ``series`` (rows of :data:`SERIES_COLUMNS`),
    computed as its summary computes them (so their maxima after settle_s are the summary's)."""
    s = np.asarray(series, float)
    t = s[:, _C["t"]]
    rate = round(1.0 / float(np.median(np.diff(t)))) if len(t) > 1 else 1
    nav = max(1, int(rate))  # 1 s of ticks
    eyd = _moving_average(s[:, _C["ydot_true"]] - s[:, _C["ydot_d"]], nav)
    return ErrorSeries(
        t=t,
        e_x=s[:, _C["x_true"]] - s[:, _C["x_d"]],
        e_psi_deg=np.degrees(wrap(np.radians(s[:, _C["psi_true_deg"]] - s[:, _C["psi_d_deg"]]))),
        e_z=s[:, _C["z_true"]] - s[:, _C["z_d"]],
        t_ydot=t[nav - 1:] if len(t) >= nav else t[-1:],
        e_ydot=eyd,
        tau=s[:, [_C["X"], _C["Y"], _C["Z"], _C["N"]]],
    )


def settling_time(errors: ErrorSeries, bounds: Bounds, duration_s: float) -> float:
    """Time from which all four errors stay within their bounds to the end, s.

    0 if they never leave them; ``duration_s`` if any is outside at the end of the run.
    """
    t_s = 0.0
    for name, _, _, bkey in AXES:
        t, e = errors.axis(name)
        out = np.flatnonzero(np.abs(e) > getattr(bounds, bkey))
        if len(out) == 0:
            continue
        last = int(out[-1])
        t_s = max(t_s, duration_s if last == len(t) - 1 else float(t[last + 1]))
    return t_s


def effort(errors: ErrorSeries, settle_s: float) -> float:
    """Mean over the four axes of rms(tau / tau_max) after ``settle_s`` (dimensionless)."""
    m = errors.t >= settle_s - 1e-9
    tau_max = np.asarray(REFERENCE_NOMINAL["tau_max"], float)
    u = errors.tau[m] / tau_max
    return float(np.mean(np.sqrt(np.mean(u ** 2, axis=0)))) if m.any() else math.nan


def cost_terms(summary: dict, errors: ErrorSeries, bounds: Bounds) -> dict[str, float]:
    """The unweighted terms of J (module docstring) of one run; ``settling_time_s`` as well."""
    t_s = settling_time(errors, bounds, summary["duration_s"])
    return {
        "max": float(np.mean([summary[k] / getattr(bounds, b) for _, k, _, b in AXES])),
        "rms": float(np.mean([summary[k] / getattr(bounds, b) for _, _, k, b in AXES])),
        "settle": t_s / summary["settle_s"] if summary["settle_s"] > 0 else 0.0,
        "effort": effort(errors, summary["settle_s"]),
        "saturation": float(summary["saturation_fraction"]),
        "settling_time_s": t_s,
    }


def weighted(terms: dict[str, float], weights: Weights = WEIGHTS) -> float:
    """J: the weighted sum of the terms (NaN if any term is NaN)."""
    return float(sum(w * terms[k] for k, w in weights.as_dict().items()))


@dataclass(frozen=True, slots=True)
class RunCost:
    """One run of a trial, scored.

    Attributes
    ----------
    scenario : str
    seed : int
    cost : float
        J (NaN if diverged).
    terms : dict
        Unweighted terms (:data:`TERMS`) and ``settling_time_s``; empty if diverged.
    metrics : dict
        The summary's max and rms errors and ``min_wall_distance_m`` (SI, epsi in deg).
    error : str or None
        Why the run diverged (the simulator raised), else None.
    """

    scenario: str
    seed: int
    cost: float
    terms: dict
    metrics: dict
    error: str | None = None

    @property
    def min_wall_distance_m(self) -> float:
        return float(self.metrics.get("min_wall_distance_m", math.nan))


METRIC_KEYS = tuple(k for _, a, b, _ in AXES for k in (a, b)) + ("min_wall_distance_m",)


def run_cost(scenario: str, seed: int, summary: dict, series: np.ndarray, bounds: Bounds,
             weights: Weights = WEIGHTS) -> RunCost:
    """Score one run from its summary and series (:func:`run_scenario` with ``keep_series``)."""
    terms = cost_terms(summary, error_series(series), bounds)
    return RunCost(scenario, seed, weighted(terms, weights), terms,
                   {k: float(summary[k]) for k in METRIC_KEYS})


@dataclass(frozen=True, slots=True)
class TrialCost:
    """A trial's runs aggregated (module docstring).

    Attributes
    ----------
    value : float
        What the optimiser minimises: the mean J if feasible, else the penalty.
    cost : float
        Mean J over the runs (NaN if a run diverged).
    terms : dict
        Mean of each term over the runs; ``settling_time_s`` the largest.
    worst : dict
        Largest max error of each axis over the runs, and the smallest ``min_wall_distance_m``.
    feasible : bool
    violation_m : float
        How much closer than the standoff the closest run came (0 when it did not), m.
    """

    value: float
    cost: float
    terms: dict
    worst: dict
    feasible: bool
    violation_m: float
    diverged: bool


def trial_cost(runs: Sequence[RunCost], standoff_m: float) -> TrialCost:
    """Aggregate a trial's runs and apply the standoff constraint."""
    diverged = any(r.error is not None for r in runs)
    ok = [r for r in runs if r.error is None]
    min_wall = min((r.min_wall_distance_m for r in ok), default=math.nan)
    violation = max(0.0, standoff_m - min_wall) if ok else math.inf
    worst = {k: max(r.metrics[k] for r in ok) if ok else math.nan for _, k, _, _ in AXES}
    worst["min_wall_distance_m"] = min_wall
    if diverged:
        return TrialCost(DIVERGED_COST, math.nan, {}, worst, False, violation, True)
    terms = {k: float(np.mean([r.terms[k] for r in runs])) for k in TERMS}
    terms["settling_time_s"] = max(r.terms["settling_time_s"] for r in runs)
    cost = float(np.mean([r.cost for r in runs]))
    feasible = violation <= 0.0 and math.isfinite(cost)
    value = cost if feasible else INFEASIBLE_COST + 100.0 * violation
    return TrialCost(value, cost, terms, worst, feasible, violation, False)
