"""The docs/VEHICLE.md §2.2 factors: what a sweep varies in the true vehicle."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping

from sim.params import make_params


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
        base = base_params(base)
        return float(base["r_bg"][2]) if self.name == "bg" else float(base[self.keys[0]])

    def overrides(self, value: float, base: Mapping[str, Any] | None = None) -> dict:
        """``[vehicle]`` overrides for ``value`` (factor units) applied to ``base``.

        ``base`` defaults to :data:`sim.params.DEFAULT_PARAMS`.
        """
        return self.apply(base_params(base), float(value))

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


def base_params(base: Mapping[str, Any] | None) -> Mapping[str, Any]:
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
