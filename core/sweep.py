"""``sonarservo sweep``: robustness of the closed loop to the true vehicle (docs/VEHICLE.md §2.2).

    sonarservo sweep SCENARIO [--single] [--lhs N] [--lhs-seed S] [--factors A,B,...]
                     [--seeds 1-3] [--duration S] [--bounds ex=0.05,epsi_deg=5,ez=0.03,eydot=0.005]
                     [--json PATH|-] [--csv PATH] [--jobs N]

The controller keeps its nominal model (the reference set plus the scenario's ``[model]
error``); only the TRUE simulated vehicle changes: each case merges its ``[vehicle]``
overrides over the scenario's own and runs through :func:`core.runner.run_scenario`, scored on
the simulator's true state. :data:`FACTORS` is the §2.2 table: added mass, linear damping,
quadratic damping, BG, buoyancy, thruster gain, mass, inertia.

* ``--single``: one nominal case, then every factor at its two extremes with the others
  nominal (2 x 8 + 1 = 17 cases).
* ``--lhs N``: N Latin-hypercube samples over all the factors together (:func:`latin_hypercube`,
  seeded by ``--lhs-seed``).

A case passes when every seed meets every bound (:class:`Bounds`: the paper's steady-state
figures, ``paper-calm`` 5 cm / 5 deg / 3 cm / 5 mm/s, ``paper-waves`` 8 cm / 10 deg / 5 cm /
20 mm/s; a TOML scenario takes paper-calm's unless ``--bounds`` says otherwise). A run whose
vehicle state leaves the valid range (the simulator raises) fails the case as "diverged".

*First to fail* is the failing case nearest the nominal vehicle: the smallest
:meth:`Case.distance` (0 at nominal, 1 at the edge of every range it touches; every
``--single`` extreme is at 1), ties broken by the largest ratio of a metric to its bound. For a
Latin-hypercube sweep it answers "how much uncertainty, all factors together, breaks the
bounds"; for ``--single`` it is the factor whose extreme breaks them worst.

Runs are independent and seeded, so the results do not depend on ``--jobs``.
"""
from __future__ import annotations

import argparse
import concurrent.futures
import csv
import dataclasses
import json
import math
import multiprocessing
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from core.recorder import jsonable

PROG = "sonarservo sweep"


# --------------------------------------------------------------------------------------------
# factors (docs/VEHICLE.md §2.2)

def _scaled(*keys: str) -> Callable[[Mapping[str, Any], float], dict]:
    """Overrides that multiply ``keys`` of the base parameters by the factor's value."""
    def apply(base: Mapping[str, Any], value: float) -> dict:
        return {k: float(base[k]) * value for k in keys}
    return apply


def _set(key: str) -> Callable[[Mapping[str, Any], float], dict]:
    """Overrides that set scalar ``key`` to the factor's value."""
    def apply(base: Mapping[str, Any], value: float) -> dict:
        return {key: float(value)}
    return apply


def _set_bg(base: Mapping[str, Any], value: float) -> dict:
    """CG straight below CB by ``value`` m (r_bg z; x, y kept)."""
    rg = base["r_bg"]
    return {"r_bg": (float(rg[0]), float(rg[1]), float(value))}


@dataclass(frozen=True, slots=True)
class Factor:
    """One uncertain property of the true vehicle and its §2.2 range.

    Attributes
    ----------
    name : str
        Identifier (``--factors``, JSON and CSV keys), e.g. ``"linear_damping"``.
    label : str
        Words for the table, e.g. ``"linear damping"``.
    short : str
        Column header when several factors vary at once, e.g. ``"Dlin"``.
    lo, hi : float
        Range, in the factor's own unit: a multiplier of the base parameters when
        ``relative``, else the parameter's value in SI (m, N, kg).
    relative : bool
        The value multiplies the base parameters (nominal 1) rather than setting them.
    log : bool
        Latin-hypercube samples are uniform in log(value) (for ranges like x0.3 to x3).
    unit : str
        Display unit for absolute factors ("m", "N", "kg"; "" for multipliers).
    keys : tuple of str
        The :data:`sim.params.DEFAULT_PARAMS` keys it changes.
    apply : callable
        ``apply(base_params, value) -> dict`` of ``[vehicle]`` overrides.
    """

    name: str
    label: str
    short: str
    lo: float
    hi: float
    relative: bool
    log: bool
    unit: str
    keys: tuple[str, ...]
    apply: Callable[[Mapping[str, Any], float], dict]

    def nominal(self, base: Mapping[str, Any] | None = None) -> float:
        """The factor's value for the base parameters (1 for a multiplier), factor units."""
        if self.relative:
            return 1.0
        base = _base(base)
        return float(base["r_bg"][2]) if self.name == "bg" else float(base[self.keys[0]])

    def overrides(self, value: float, base: Mapping[str, Any] | None = None) -> dict:
        """``[vehicle]`` overrides for ``value`` (factor units) applied to ``base``.

        ``base`` defaults to :data:`sim.params.DEFAULT_PARAMS`.
        """
        return self.apply(_base(base), float(value))

    def from_unit(self, u: float) -> float:
        """Map u in [0, 1] onto the range (log-uniform when :attr:`log`)."""
        if self.log:
            return self.lo * (self.hi / self.lo) ** u
        return self.lo + (self.hi - self.lo) * u

    def distance(self, value: float, nominal: float) -> float:
        """How far ``value`` is from ``nominal`` towards the range edge on its side, 0..1
        (in log units when :attr:`log`); > 1 outside the range."""
        f = math.log if self.log else (lambda v: v)
        v, n = f(value), f(nominal)
        edge = f(self.hi) if v >= n else f(self.lo)
        span = abs(edge - n) or abs(f(self.hi) - f(self.lo))
        return abs(v - n) / span

    def fmt_bare(self, value: float) -> str:
        """The value without its unit, for a table column: "0.3", "0.020", "+2", "60"."""
        if self.name == "bg":
            return f"{value:.3f}"
        if self.name == "buoyancy":
            return f"{value:+.2g}"
        return f"{value:.3g}"

    def fmt(self, value: float) -> str:
        """The value for a person: "x0.3", "0.020 m", "+2 N", "60 kg"."""
        if self.relative:
            return f"x{value:.3g}"
        if self.name == "bg":
            return f"{value:.3f} m"
        if self.name == "buoyancy":
            return f"{value:+.2g} N"
        return f"{value:.3g} {self.unit}"


def _base(base: Mapping[str, Any] | None) -> Mapping[str, Any]:
    from sim.params import make_params
    return make_params() if base is None else base


_ADDED = ("Xud", "Yvd", "Zwd", "Kpd", "Mqd", "Nrd")
_LINEAR = ("Xu", "Yv", "Zw", "Kp", "Mq", "Nr")
_QUADRATIC = ("Xuu", "Yvv", "Zww", "Kpp", "Mqq", "Nrr")

#: docs/VEHICLE.md §2.2, in its order. Mass: sim.dynamics takes B = W + buoy_excess_N, so changing
#: m moves the buoyancy with the weight and B - W stays buoy_excess_N (the vehicle stays as
#: neutral as the base set says; the buoyancy factor is the one that changes B - W).
FACTORS: tuple[Factor, ...] = (
    Factor("added_mass", "added mass", "Ma", 0.5, 1.5, True, False, "", _ADDED, _scaled(*_ADDED)),
    Factor("linear_damping", "linear damping", "Dlin", 0.3, 3.0, True, True, "", _LINEAR,
           _scaled(*_LINEAR)),
    Factor("quadratic_damping", "quadratic damping", "Dquad", 0.5, 1.5, True, False, "", _QUADRATIC,
           _scaled(*_QUADRATIC)),
    Factor("bg", "BG", "BG m", 0.02, 0.08, False, False, "m", ("r_bg",), _set_bg),
    Factor("buoyancy", "buoyancy", "B-W N", -2.0, 2.0, False, False, "N", ("buoy_excess_N",),
           _set("buoy_excess_N")),
    Factor("thrust_gain", "thruster gain", "Kthr", 0.8, 1.2, True, False, "", ("thrust_gain",),
           _scaled("thrust_gain")),
    Factor("mass", "mass", "m kg", 30.0, 60.0, False, False, "kg", ("m",), _set("m")),
    Factor("inertia", "inertia", "I", 0.7, 1.3, True, False, "", ("Ix", "Iy", "Iz"),
           _scaled("Ix", "Iy", "Iz")),
)
FACTOR_NAMES = tuple(f.name for f in FACTORS)
_BY_NAME = {f.name: f for f in FACTORS}


def factor(name: str) -> Factor:
    """The factor called ``name`` (ValueError naming the known ones otherwise)."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise ValueError(f"unknown factor {name!r}; known: {', '.join(FACTOR_NAMES)}") from None


# --------------------------------------------------------------------------------------------
# cases

@dataclass(frozen=True, slots=True)
class Case:
    """One true vehicle of the sweep.

    Attributes
    ----------
    index : int
        Position in the sweep, from 0.
    label : str
        "nominal", "linear damping x0.3" (single) or "lhs 3" (Latin hypercube, from 1).
    values : dict
        factor name -> value (factor units) for every swept factor.
    nominal : dict
        factor name -> nominal value, same keys.
    vehicle : dict
        The ``[vehicle]`` overrides of the case (merged over the scenario's own).
    """

    index: int
    label: str
    values: dict
    nominal: dict
    vehicle: dict

    def changed(self) -> dict:
        """factor name -> value for the factors away from nominal."""
        return {k: v for k, v in self.values.items() if not math.isclose(v, self.nominal[k], rel_tol=1e-12, abs_tol=1e-12)}

    def distance(self) -> float:
        """Largest :meth:`Factor.distance` over the factors (0 = nominal, 1 = a range edge)."""
        return max((factor(k).distance(v, self.nominal[k]) for k, v in self.values.items()), default=0.0)

    def describe(self) -> str:
        """The factor values that differ from nominal, e.g. "linear damping x0.3"."""
        ch = self.changed()
        if not ch:
            return "nominal"
        return ", ".join(f"{factor(k).label} {factor(k).fmt(v)}" for k, v in ch.items())


def _make_case(index: int, label: str, values: Mapping[str, float], base: Mapping[str, Any],
               factors: Sequence[Factor]) -> Case:
    vehicle: dict = {}
    nominal = {f.name: f.nominal(base) for f in factors}
    for f in factors:
        if not math.isclose(values[f.name], nominal[f.name], rel_tol=1e-12, abs_tol=1e-12):
            vehicle.update(f.overrides(values[f.name], base))
    return Case(index, label, {f.name: float(values[f.name]) for f in factors}, nominal, vehicle)


def single_cases(factors: Sequence[Factor] = FACTORS, base: Mapping[str, Any] | None = None,
                 start: int = 0) -> list[Case]:
    """The nominal case, then each factor at ``lo`` and at ``hi`` with the others nominal.

    Parameters
    ----------
    factors : sequence of Factor
        What to sweep (default all of :data:`FACTORS`): 2 len(factors) + 1 cases.
    base : mapping, optional
        The true vehicle the factors act on (default the reference set).
    start : int
        Index of the first case.
    """
    base = _base(base)
    nom = {f.name: f.nominal(base) for f in factors}
    cases = [_make_case(start, "nominal", nom, base, factors)]
    for f in factors:
        for v in (f.lo, f.hi):
            vals = dict(nom, **{f.name: v})
            cases.append(_make_case(start + len(cases), f"{f.label} {f.fmt(v)}", vals, base, factors))
    return cases


def latin_hypercube(n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """Latin-hypercube sample of the unit cube.

    Parameters
    ----------
    n : int
        Number of samples (>= 1).
    k : int
        Number of dimensions.
    rng : numpy.random.Generator

    Returns
    -------
    ndarray, shape (n, k)
        In each column, exactly one sample falls in each stratum [i/n, (i+1)/n): a random
        permutation of the strata, uniformly jittered inside each.
    """
    if n < 1:
        raise ValueError(f"latin_hypercube: n = {n} must be >= 1")
    u = np.empty((n, k))
    for j in range(k):
        u[:, j] = (rng.permutation(n) + rng.random(n)) / n
    return u


def lhs_cases(n: int, seed: int, factors: Sequence[Factor] = FACTORS,
              base: Mapping[str, Any] | None = None, start: int = 0) -> list[Case]:
    """``n`` Latin-hypercube cases over ``factors`` together (reproducible for ``seed``)."""
    base = _base(base)
    u = latin_hypercube(n, len(factors), np.random.default_rng(seed))
    return [_make_case(start + i, f"lhs {i + 1}", {f.name: f.from_unit(u[i, j]) for j, f in enumerate(factors)},
                       base, factors)
            for i in range(n)]


# --------------------------------------------------------------------------------------------
# bounds and scoring

#: (summary key, --bounds key, table name, display scale, display unit)
METRICS: tuple[tuple[str, str, str, float, str], ...] = (
    ("ex_max_m", "ex", "ex", 100.0, "cm"),
    ("epsi_max_deg", "epsi_deg", "epsi", 1.0, "deg"),
    ("ez_max_m", "ez", "ez", 100.0, "cm"),
    ("eydot_max_mps", "eydot", "eydot", 1000.0, "mm/s"),
)


@dataclass(frozen=True, slots=True)
class Bounds:
    """Steady-state bounds a run must meet (paper §III), on the true state after settle_s.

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


#: The paper's figures, as tests/test_paper_runs.py asserts them for seeds 1-10.
PAPER_BOUNDS: dict[str, Bounds] = {
    "paper-calm": Bounds(0.05, 5.0, 0.03, 0.005),
    "paper-waves": Bounds(0.08, 10.0, 0.05, 0.02),
}


def parse_bounds(text: str, default: Bounds) -> Bounds:
    """``"ex=0.05,epsi_deg=5,ez=0.03,eydot=0.005"`` (any subset; SI, epsi in deg) over ``default``."""
    keys = {opt: key for key, opt, *_ in METRICS}
    vals = default.as_dict()
    for item in filter(None, (s.strip() for s in text.split(","))):
        k, eq, v = item.partition("=")
        k = k.strip()
        if not eq:
            raise ValueError(f"--bounds: {item!r} is not KEY=VALUE")
        if k not in keys:
            raise ValueError(f"--bounds: unknown key {k!r}; known: {', '.join(keys)}")
        try:
            x = float(v)
        except ValueError:
            raise ValueError(f"--bounds: {k}={v.strip()!r} is not a number") from None
        if not (math.isfinite(x) and x > 0):
            raise ValueError(f"--bounds: {k}={v.strip()} must be a positive number")
        vals[keys[k]] = x
    return Bounds(**vals)


@dataclass(frozen=True, slots=True)
class SeedRun:
    """One run of one case: ``summary`` from :func:`core.runner.run_scenario`, or ``error``
    when the true vehicle's state left the valid range (the simulator raised)."""

    seed: int
    summary: dict | None
    error: str | None = None


@dataclass(frozen=True, slots=True)
class Failure:
    """A bound a case broke: ``metric`` (summary key), worst ``value`` over seeds and ``bound``,
    SI (epsi in deg); ``metric`` "diverged" with NaN value and bound for a run that raised."""

    metric: str
    value: float
    bound: float

    @property
    def ratio(self) -> float:
        """value / bound (inf for a diverged run)."""
        return math.inf if self.metric == "diverged" else self.value / self.bound

    def text(self) -> str:
        """E.g. "eydot 6.1 mm/s > 5"."""
        if self.metric == "diverged":
            return "diverged"
        _, _, name, scale, unit = next(m for m in METRICS if m[0] == self.metric)
        return f"{name} {self.value * scale:.3g} {unit} > {self.bound * scale:.3g}"


@dataclass(frozen=True, slots=True)
class CaseResult:
    """A case with its runs: ``worst`` metric over seeds (summary keys, SI), ``ratio`` the
    largest metric / bound, ``failures`` worst first, ``passed`` when there are none."""

    case: Case
    runs: tuple[SeedRun, ...]
    worst: dict
    ratio: float
    failures: tuple[Failure, ...]

    @property
    def passed(self) -> bool:
        return not self.failures


def score(case: Case, runs: Sequence[SeedRun], bounds: Bounds) -> CaseResult:
    """Worst metric over seeds of a case and the bounds it broke (NaN counts as broken)."""
    worst: dict = {}
    fails: list[Failure] = []
    ok = [r.summary for r in runs if r.summary is not None]
    ratio = -math.inf
    for key, *_ in METRICS:
        vals = [float(s[key]) for s in ok]
        w = math.nan if not vals or any(math.isnan(v) for v in vals) else max(vals)
        worst[key] = w
        b = getattr(bounds, key)
        if not ok:
            continue
        if math.isnan(w) or w > b:
            fails.append(Failure(key, w, b))
        ratio = max(ratio, w / b if not math.isnan(w) else math.inf)
    if len(ok) < len(runs):
        fails.insert(0, Failure("diverged", math.nan, math.nan))
        ratio = math.inf
    fails.sort(key=lambda f: -f.ratio if not math.isnan(f.ratio) else -math.inf)
    return CaseResult(case, tuple(runs), worst, ratio, tuple(fails))


def first_to_fail(results: Sequence[CaseResult]) -> CaseResult | None:
    """The failing case nearest nominal (:meth:`Case.distance`), ties: largest ratio."""
    failed = [r for r in results if not r.passed]
    if not failed:
        return None
    return min(failed, key=lambda r: (round(r.case.distance(), 9), -r.ratio))


# --------------------------------------------------------------------------------------------
# running

def case_scenario(scenario: Any, case: Case) -> Any:
    """A copy of ``scenario`` with the case's ``[vehicle]`` overrides merged over its own."""
    return dataclasses.replace(scenario, vehicle={**scenario.vehicle, **case.vehicle})


def case_params(scenario: Any, case: Case) -> dict:
    """The true vehicle parameters a case runs with (validated, every key)."""
    from sim.params import make_params
    return make_params(case_scenario(scenario, case).vehicle)


def _run_one(task: tuple[Any, Case, int, float | None]) -> SeedRun:
    """Worker: one case, one seed (top level so that a process pool can pickle it)."""
    from core.runner import run_scenario
    scenario, case, seed, duration = task
    try:
        s = run_scenario(case_scenario(scenario, case), seed, duration, keep_series=False)["summary"]
    except ArithmeticError as exc:  # FloatingPointError: the state left the valid range
        return SeedRun(seed, None, f"{type(exc).__name__}: {exc}")
    return SeedRun(seed, s)


def run_sweep(scenario: Any, cases: Sequence[Case], seeds: Sequence[int], bounds: Bounds,
              duration: float | None = None, jobs: int = 1,
              progress: Callable[[int, int, Case, SeedRun], None] | None = None) -> list[CaseResult]:
    """Run every case for every seed and score it.

    Parameters
    ----------
    scenario : sim.scenario.Scenario
    cases : sequence of Case
    seeds : sequence of int
    bounds : Bounds
    duration : float, optional
        Simulated seconds per run (default the scenario's).
    jobs : int
        Worker processes (1: in this process). The workers are spawned (not forked), so a
        script that calls this with ``jobs > 1`` needs the ``if __name__ == "__main__":``
        guard, as for any :mod:`multiprocessing` program; ``sonarservo sweep`` has it.
    progress : callable, optional
        ``progress(done, total, case, run)`` after each run.

    Returns
    -------
    list of CaseResult, in the order of ``cases``.
    """
    tasks = [(scenario, c, int(s), duration) for c in cases for s in seeds]
    out: list[SeedRun | None] = [None] * len(tasks)
    if jobs <= 1 or len(tasks) <= 1:
        for i, t in enumerate(tasks):
            out[i] = _run_one(t)
            if progress:
                progress(i + 1, len(tasks), t[1], out[i])
    else:
        ctx = multiprocessing.get_context("spawn")  # no fork of a process with threads
        with concurrent.futures.ProcessPoolExecutor(min(jobs, len(tasks)), mp_context=ctx) as ex:
            futs = {ex.submit(_run_one, t): i for i, t in enumerate(tasks)}
            try:
                for n, fut in enumerate(concurrent.futures.as_completed(futs), 1):
                    i = futs[fut]
                    out[i] = fut.result()
                    if progress:
                        progress(n, len(tasks), tasks[i][1], out[i])
            except BaseException:
                ex.shutdown(wait=False, cancel_futures=True)
                raise
    ns = len(seeds)
    return [score(c, out[i * ns:(i + 1) * ns], bounds) for i, c in enumerate(cases)]


# --------------------------------------------------------------------------------------------
# reports

def _cell(v: float, scale: float) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v * scale:.2f}"


def format_table(results: Sequence[CaseResult], factors: Sequence[Factor]) -> str:
    """One row per case: what differs from nominal, worst metric over seeds, PASS/FAIL.

    When every case changes at most one factor the first column names it ("linear damping
    x0.3"); otherwise there is one column per factor ("-" where nominal) and a legend.
    """
    multi = any(len(r.case.changed()) > 1 for r in results)
    header = ["case"] + ([f.short for f in factors] if multi else [])
    header += [f"{name} {unit}" for _, _, name, _, unit in METRICS] + ["worst/bound", "result"]
    rows: list[list[str]] = []
    for r in results:
        ch = r.case.changed()
        if multi:
            lead = [r.case.label] + [f.fmt_bare(ch[f.name]) if f.name in ch else "-" for f in factors]
        else:
            lead = [r.case.describe()]
        cells = [_cell(r.worst[key], scale) for key, _, _, scale, _ in METRICS]
        ratio = f"{r.ratio:.2f}" if math.isfinite(r.ratio) else "-"
        verdict = "PASS" if r.passed else "FAIL " + "; ".join(f.text() for f in r.failures)
        rows.append(lead + cells + [ratio, verdict])
    widths = [max(len(x[i]) for x in rows + [header]) for i in range(len(header) - 1)]

    def line(cols: list[str]) -> str:
        body = [cols[0].ljust(widths[0])] + [c.rjust(w) for c, w in zip(cols[1:-1], widths[1:])]
        return "  ".join(body + [cols[-1]]).rstrip()

    out = [line(header)] + [line(r) for r in rows]
    if multi:
        legend = ", ".join(f"{f.short} = {f.label}" + (" (multiplier)" if f.relative else "")
                           for f in factors)
        out.append(f"({legend})")
    return "\n".join(out)


def summary_line(results: Sequence[CaseResult]) -> str:
    """E.g. "14/17 cases pass; first to fail: linear damping x0.3 (eydot 6.1 mm/s > 5)"."""
    n_ok = sum(r.passed for r in results)
    s = f"{n_ok}/{len(results)} cases pass"
    first = first_to_fail(results)
    if first is None:
        return s + "; none fails"
    c = first.case
    what = c.describe() if len(c.changed()) <= 1 else f"{c.label}: {c.describe()}"
    extra = f", {c.distance():.2f} of the way to the range edges" if len(c.changed()) > 1 else ""
    return f"{s}; first to fail: {what} ({first.failures[0].text()}{extra})"


def to_json(scenario: Any, results: Sequence[CaseResult], *, seeds: Sequence[int], bounds: Bounds,
            factors: Sequence[Factor], duration: float | None, lhs_seed: int | None,
            wall_time_s: float, jobs: int) -> dict:
    """Everything: the sweep's settings, and each case with its factor values, vehicle
    overrides, worst metrics, verdict and every seed's run summary (NaN/inf as null)."""
    first = first_to_fail(results)
    doc = {
        "scenario": scenario.name, "source": scenario.source,
        "duration_s": scenario.duration_s if duration is None else duration,
        "seeds": list(seeds), "bounds": bounds.as_dict(), "lhs_seed": lhs_seed, "jobs": jobs,
        "factors": [{"name": f.name, "label": f.label, "lo": f.lo, "hi": f.hi, "relative": f.relative,
                     "log": f.log, "unit": f.unit, "keys": list(f.keys)} for f in factors],
        "cases": [{
            "index": r.case.index, "label": r.case.label, "description": r.case.describe(),
            "values": r.case.values, "nominal": r.case.nominal, "distance": r.case.distance(),
            "vehicle": r.case.vehicle, "result": "PASS" if r.passed else "FAIL",
            "failures": [{"metric": f.metric, "value": f.value, "bound": f.bound, "text": f.text()}
                         for f in r.failures],
            "worst": r.worst, "worst_ratio": r.ratio,
            "seeds": [{"seed": s.seed, "error": s.error, "summary": s.summary} for s in r.runs],
        } for r in results],
        "passed": sum(r.passed for r in results), "total": len(results),
        "first_to_fail": None if first is None else first.case.index,
        "summary": summary_line(results), "wall_time_s": wall_time_s,
    }
    return jsonable(doc)


CSV_METRICS = ("ex_max_m", "epsi_max_deg", "ez_max_m", "eydot_max_mps", "ex_rms_m", "epsi_rms_deg",
               "ez_rms_m", "eydot_rms_mps", "min_wall_distance_m", "saturation_fraction",
               "servoing_fraction_after_settle", "final_mode")


def write_csv(path: str, results: Sequence[CaseResult], factors: Sequence[Factor], bounds: Bounds) -> None:
    """One row per case and seed: case, label, seed, factor values, metrics, verdicts."""
    from core.runner import open_csv
    with open_csv(path) as fh:
        wr = csv.writer(fh)
        wr.writerow(["case", "label", "seed", *(f.name for f in factors), *CSV_METRICS,
                     "seed_result", "case_result", "error"])
        for r in results:
            for run in r.runs:
                s = run.summary or {}
                seed_ok = bool(s) and not score(r.case, [run], bounds).failures
                vals = []
                for k in CSV_METRICS:
                    v = s.get(k)
                    vals.append("" if v is None or (isinstance(v, float) and not math.isfinite(v))
                                else (f"{v:.6g}" if isinstance(v, float) else v))
                wr.writerow([r.case.index, r.case.label, run.seed,
                             *(f"{r.case.values[f.name]:.6g}" for f in factors), *vals,
                             "PASS" if seed_ok else "FAIL", "PASS" if r.passed else "FAIL", run.error or ""])


# --------------------------------------------------------------------------------------------
# command line

class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``sonarservo sweep: ...``), exit status 2."""

    def error(self, message: str):  # noqa: D102 - argparse's hook
        print(f"{PROG}: {message}", file=sys.stderr)
        raise SystemExit(2)


def parse_seeds(text: str) -> list[int]:
    """``"1-3"`` -> [1, 2, 3]; ``"1,4,7"``; ``"2"``; mixed ``"1-3,9"``. Seeds >= 0, no repeats."""
    seeds: list[int] = []
    for part in filter(None, (s.strip() for s in text.split(","))):
        a, dash, b = part.partition("-")
        try:
            lo = int(a)
            hi = int(b) if dash else lo
        except ValueError:
            raise ValueError(f"--seeds: {part!r} is not N or N-M (non-negative integers)") from None
        if lo < 0:
            raise ValueError(f"--seeds: {part!r}: seeds must be >= 0")
        if hi < lo:
            raise ValueError(f"--seeds: {part!r}: the range ends ({hi}) before it starts ({lo})")
        seeds.extend(range(lo, hi + 1))
    if not seeds:
        raise ValueError(f"--seeds: {text!r} names no seed")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds: {text!r} repeats a seed")
    return seeds


def _int_at_least(lo: int, opt: str) -> Callable[[str], int]:
    """argparse type: an integer >= ``lo`` ("a positive" / "a non-negative integer")."""
    what = "a positive integer" if lo == 1 else "a non-negative integer" if lo == 0 else f"an integer >= {lo}"

    def conv(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{s!r} is not {what}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"{s!r} is not {what}")
        return v
    conv.__name__ = opt
    return conv


def _duration(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{s!r} is not a number of seconds") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"{s!r} must be a positive number of seconds")
    return v


def main(argv: list[str] | None = None) -> int:
    ap = _Parser(
        prog=PROG,
        description="Robustness sweep of the TRUE vehicle (docs/VEHICLE.md §2.2) over a scenario: the "
                    "controller keeps its nominal model; each case changes the simulated vehicle "
                    "and is scored on the true state against the paper's bounds.")
    ap.add_argument("scenario", help="built-in name (paper-calm, paper-waves) or a TOML file")
    ap.add_argument("--single", action="store_true",
                    help="nominal, then each factor at its two extremes, others nominal (the default "
                         "when --lhs is not given)")
    ap.add_argument("--lhs", type=_int_at_least(1, "--lhs"), default=None, metavar="N",
                    help="N Latin-hypercube samples over all factors together")
    ap.add_argument("--lhs-seed", type=_int_at_least(0, "--lhs-seed"), default=1, metavar="S",
                    help="seed of the Latin hypercube (default 1)")
    ap.add_argument("--factors", default=None, metavar="A,B,...",
                    help=f"sweep only these factors (others nominal); known: {', '.join(FACTOR_NAMES)}")
    ap.add_argument("--seeds", default=None, metavar="1-3",
                    help="run seeds: N, N-M or a comma list (default: the scenario's [run] seed)")
    ap.add_argument("--duration", type=_duration, default=None, metavar="S",
                    help="simulated seconds per run (default: the scenario's)")
    ap.add_argument("--bounds", default=None, metavar="ex=M,epsi_deg=D,ez=M,eydot=MPS",
                    help="pass bounds, any subset, SI with epsi in deg (default: the built-in's, "
                         "paper-calm's for a TOML file)")
    ap.add_argument("--json", metavar="PATH|-", default=None, help="write every case and seed as JSON ('-' = stdout)")
    ap.add_argument("--csv", metavar="PATH", default=None, help="write one row per case and seed")
    ap.add_argument("--jobs", type=_int_at_least(1, "--jobs"), default=1, metavar="N",
                    help="run cases in N processes (default 1)")
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:  # -h, or a usage error already reported on one line
        return int(exc.code or 0)

    from sim.params import make_params
    from sim.scenario import ScenarioError, load_scenario
    try:
        sc = load_scenario(args.scenario)
        seeds = parse_seeds(args.seeds) if args.seeds is not None else [sc.seed]
        if args.factors is not None:
            names = [s.strip() for s in args.factors.split(",") if s.strip()]
            if not names:
                raise ValueError("--factors: names no factor")
            try:
                factors = [factor(n) for n in dict.fromkeys(names)]
            except ValueError as exc:
                raise ValueError(f"--factors: {exc}") from None
        else:
            factors = list(FACTORS)
        bounds = PAPER_BOUNDS.get(args.scenario, PAPER_BOUNDS["paper-calm"])
        if args.bounds is not None:
            bounds = parse_bounds(args.bounds, bounds)
        base = make_params(sc.vehicle)
        cases: list[Case] = []
        if args.single or args.lhs is None:
            cases += single_cases(factors, base)
        if args.lhs is not None:
            cases += lhs_cases(args.lhs, args.lhs_seed, factors, base, start=len(cases))
    except (ScenarioError, ValueError) as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2

    dur = sc.duration_s if args.duration is None else args.duration
    to_stdout = args.json == "-"
    print(f"{PROG}: {sc.name}, {len(cases)} cases x {len(seeds)} seed(s) of {dur:g} s, "
          f"{args.jobs} job(s); bounds ex {bounds.ex_max_m * 100:g} cm, epsi {bounds.epsi_max_deg:g} deg, "
          f"ez {bounds.ez_max_m * 100:g} cm, eydot {bounds.eydot_max_mps * 1000:g} mm/s", file=sys.stderr)

    def progress(done: int, total: int, case: Case, run: SeedRun) -> None:
        what = "diverged" if run.error else (
            f"ex {run.summary['ex_max_m'] * 100:.2f} cm, eydot {run.summary['eydot_max_mps'] * 1000:.2f} mm/s")
        print(f"  [{done}/{total}] {case.label}, seed {run.seed}: {what}", file=sys.stderr, flush=True)

    w0 = time.perf_counter()
    results = run_sweep(sc, cases, seeds, bounds, args.duration, args.jobs, progress)
    wall = time.perf_counter() - w0
    doc = to_json(sc, results, seeds=seeds, bounds=bounds, factors=factors, duration=args.duration,
                  lhs_seed=args.lhs_seed if args.lhs is not None else None, wall_time_s=wall, jobs=args.jobs)
    report = (f"sweep {sc.name}  seeds {','.join(map(str, seeds))}  {dur:g} s runs (worst over seeds, "
              f"true state after settle)\n{format_table(results, factors)}\n{summary_line(results)}\n"
              f"{len(cases) * len(seeds)} runs in {wall:.1f} s wall ({args.jobs} job(s))")
    try:
        if args.csv:
            write_csv(args.csv, results, factors, bounds)
        if args.json and not to_stdout:
            try:
                with open(args.json, "w", encoding="utf-8") as fh:
                    json.dump(doc, fh, indent=1)
            except OSError as exc:
                raise ValueError(f"--json: cannot write {args.json!r}: {exc}") from None
    except ValueError as exc:
        print(report, file=sys.stderr if to_stdout else sys.stdout)
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    if to_stdout:
        print(report, file=sys.stderr)
        print(json.dumps(doc, indent=1))
    else:
        print(report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
