"""Sweep cases: the nominal vehicle, single-factor extremes and Latin-hypercube samples."""
from __future__ import annotations

import math
import numpy as np
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

from sim.experiments.sweep.factors import FACTORS, Factor, base_params, factor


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
    base = base_params(base)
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
    base = base_params(base)
    u = latin_hypercube(n, len(factors), np.random.default_rng(seed))
    return [_make_case(start + i, f"lhs {i + 1}", {f.name: f.from_unit(u[i, j]) for j, f in enumerate(factors)},
                       base, factors)
            for i in range(n)]
