"""The operator's saved defaults: setpoints, gains and detector settings ("save as defaults").

The console's "save as defaults" makes the core write a TOML file with ``[setpoint]`` (x_d,
psi_d_deg, z_d, ydot_d), ``[gains]`` (kx kz kpsi ku kv kw kr) and ``[detector]`` tables (the
layout :meth:`core.engine.Engine.command` ``save_defaults`` writes). ``sonarservo core``,
``sonarservo console`` (through its embedded core) and ``sonarservo run`` load it, where it
overrides the scenario's values. Its path is ``--defaults FILE``, else
``$SONARSERVO_DEFAULTS``, else ``~/.config/sonarservo/defaults.toml``.
"""
from __future__ import annotations

import os
import tomllib
from dataclasses import replace
from pathlib import Path
from typing import Any

from core.validate import number


def defaults_path(explicit: str | os.PathLike | None = None) -> Path:
    """Where the defaults file lives (see the module docstring)."""
    if explicit:
        return Path(explicit)
    env = os.environ.get("SONARSERVO_DEFAULTS")
    if env:
        return Path(env)
    return Path.home() / ".config" / "sonarservo" / "defaults.toml"


def load_defaults(path: str | os.PathLike) -> dict[str, dict[str, Any]]:
    """Read a defaults file: ``{"setpoint": {...}, "gains": {...}, "detector": {...}}``.

    Raises
    ------
    ValueError
        Naming the file (and table) when it cannot be read or has an unknown table.
    """
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise ValueError(f"defaults file {p}: {e}") from None
    unknown = sorted(set(data) - {"setpoint", "gains", "detector"})
    if unknown:
        raise ValueError(f"defaults file {p}: unknown table(s) {unknown}; known: setpoint, gains, detector")
    for k, v in data.items():
        if not isinstance(v, dict):
            raise ValueError(f"defaults file {p}: [{k}] must be a table")
    return {k: dict(data.get(k, {})) for k in ("setpoint", "gains", "detector")}


def apply_defaults(config: Any, defaults: dict[str, dict[str, Any]], source: str = "defaults") -> Any:
    """An EngineConfig with the defaults' setpoint, gains and detector values applied.

    Everything is validated before anything is applied (numbers must be numbers,
    :mod:`core.validate`); a bad value raises ValueError naming ``source``, the table and the
    key: ``defaults file d.toml: [gains] kx: '0.5' is not a number``.
    """
    sp, g, det = config.setpoint, config.gains, config.detector
    table = "setpoint"
    try:
        for key, value in defaults.get("setpoint", {}).items():
            sp = sp.with_key(key, number(key, value))
        table = "gains"
        if defaults.get("gains"):
            g = g.replace(**{k: number(k, v) for k, v in defaults["gains"].items()})
        table = "detector"
        if defaults.get("detector"):
            det = det.replace(**defaults["detector"])
    except (ValueError, TypeError) as e:
        raise ValueError(f"{source}: [{table}] {e}") from None
    return replace(config, setpoint=sp, gains=g, detector=det)
