"""Reference vehicle parameter set (docs/VEHICLE.md §2): a Nessie-like hovering AUV.

The keys are those of ``tests/data/reference/pvs_nessie_openloop_40s.json`` ("params") plus
:data:`SIM_ONLY_KEYS`, true-vehicle keys the reference run does not have (their defaults are
neutral, so the reference set is complete without them). Added-mass and damping entries are **positive magnitudes** (Fossen's -X_udot, -X_u, ...).
The set is an engineering estimate, not identified on Nessie VI (see docs/VEHICLE.md).

Units: SI. ``r_bg`` / ``r_bb`` are the CG / CB positions from the body origin CO (the centre
of buoyancy), body frame, m. ``buoy_excess_N`` is B - W, N (positive: the vehicle floats up).
``tau_max`` are the actuator limits in surge, sway, heave (N) and yaw (N m).
``T_thr`` is the first-order thruster time constant, s (0 disables the lag).
``thrust_gain`` (dimensionless, > 0, default 1) scales the thrust the vehicle actually produces
on every actuated axis: produced = gain x the saturated (and lagged) command. It is applied by
:class:`sim.simulator.Simulator` (the actuator model), not by :mod:`sim.dynamics`, whose
``tau`` is the produced force; the controller's nominal model never sees it (docs/VEHICLE.md §2.2
sweeps it +-20 %).
"""
from __future__ import annotations

import math
from typing import Any

from core.fossen import SONAR_LEVER_ARM  # noqa: F401  (the sonar mount; its home is the core's)

DEFAULT_PARAMS: dict[str, Any] = {
    "rho": 1000.0,
    "g": 9.81,
    "m": 40.0,
    "Ix": 1.5,
    "Iy": 1.6,
    "Iz": 1.8,
    "r_bg": (0.0, 0.0, 0.04),
    "r_bb": (0.0, 0.0, 0.0),
    "buoy_excess_N": 0.0,
    "Xud": 12.0,
    "Yvd": 40.0,
    "Zwd": 45.0,
    "Kpd": 1.1,
    "Mqd": 0.95,
    "Nrd": 1.1,
    "Xu": 12.0,
    "Yv": 15.0,
    "Zw": 25.0,
    "Kp": 2.0,
    "Mq": 2.0,
    "Nr": 2.0,
    "Xuu": 60.0,
    "Yvv": 150.0,
    "Zww": 150.0,
    "Kpp": 7.0,
    "Mqq": 3.0,
    "Nrr": 9.0,
    "tau_max": (40.0, 20.0, 40.0, 8.0),
    "T_thr": 0.15,
    "thrust_gain": 1.0,
}

#: Keys of :data:`DEFAULT_PARAMS` that are not in the reference JSON (true vehicle only).
SIM_ONLY_KEYS: tuple[str, ...] = ("thrust_gain",)

# key -> (vector length or None for a scalar, lower bound, lower bound strict?)
_SPEC: dict[str, tuple[int | None, float | None, bool]] = {
    "rho": (None, 0.0, True),
    "g": (None, 0.0, True),
    "m": (None, 0.0, True),
    "Ix": (None, 0.0, True),
    "Iy": (None, 0.0, True),
    "Iz": (None, 0.0, True),
    "r_bg": (3, None, False),
    "r_bb": (3, None, False),
    "buoy_excess_N": (None, None, False),
    **{k: (None, 0.0, False) for k in (
        "Xud", "Yvd", "Zwd", "Kpd", "Mqd", "Nrd",
        "Xu", "Yv", "Zw", "Kp", "Mq", "Nr",
        "Xuu", "Yvv", "Zww", "Kpp", "Mqq", "Nrr")},
    "tau_max": (4, 0.0, True),
    "T_thr": (None, 0.0, False),
    "thrust_gain": (None, 0.0, True),
}
assert set(_SPEC) == set(DEFAULT_PARAMS)


def _number(key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{key}: {value!r} is not a number")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{key}: {value!r} is not finite")
    return v


def _check_one(key: str, value: Any) -> Any:
    n, lo, strict = _SPEC[key]
    if n is None:
        vals = (_number(key, value),)
    else:
        if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
            raise ValueError(f"{key}: expected a sequence of {n} numbers, got {value!r}")
        if len(value) != n:
            raise ValueError(f"{key}: expected {n} numbers, got {len(value)}")
        vals = tuple(_number(f"{key}[{i}]", x) for i, x in enumerate(value))
    if lo is not None:
        for x in vals:
            if (strict and x <= lo) or (not strict and x < lo):
                rel = ">" if strict else ">="
                raise ValueError(f"{key}: {value!r} must be {rel} {lo:g}")
    return vals[0] if n is None else vals


def make_params(overrides: dict | None = None) -> dict[str, Any]:
    """A validated copy of :data:`DEFAULT_PARAMS` with ``overrides`` applied.

    Parameters
    ----------
    overrides : dict or None
        Any subset of the keys of :data:`DEFAULT_PARAMS`. A complete dict (such as the
        reference JSON's "params") is accepted as well.

    Returns
    -------
    dict
        A new dict with every key; scalars as float, vectors as tuples of float.

    Raises
    ------
    ValueError
        On an unknown key (named in the message), a non-numeric or non-finite value, a vector
        of the wrong length, or a value out of range (e.g. a negative mass). Nothing is applied
        unless every override is valid.
    """
    overrides = {} if overrides is None else overrides
    if not isinstance(overrides, dict):
        raise ValueError(f"params overrides must be a dict, got {type(overrides).__name__}")
    unknown = sorted(k for k in overrides if k not in DEFAULT_PARAMS)
    if unknown:
        raise ValueError(f"unknown vehicle parameter(s): {', '.join(map(str, unknown))}")
    checked = {k: _check_one(k, v) for k, v in overrides.items()}
    out = dict(DEFAULT_PARAMS)
    out.update(checked)
    return out
