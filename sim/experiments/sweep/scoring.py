"""Bounds and scoring: does a case meet the paper's steady-state figures, and which fails first."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from core.tuning import PAPER_BOUNDS, Bounds  # the paper's bounds: their home is the core
from sim.experiments.sweep.cases import Case


#: (summary key, --bounds key, table name, display scale, display unit)
METRICS: tuple[tuple[str, str, str, float, str], ...] = (
    ("ex_max_m", "ex", "ex", 100.0, "cm"),
    ("epsi_max_deg", "epsi_deg", "epsi", 1.0, "deg"),
    ("ez_max_m", "ez", "ez", 100.0, "cm"),
    ("eydot_max_mps", "eydot", "eydot", 1000.0, "mm/s"),
)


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
    """One run of one case: ``summary`` from :func:`sim.experiments.run.run_scenario`, or ``error``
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
