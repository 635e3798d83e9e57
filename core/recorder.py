"""Recorder: everything the engine sees and does, timestamped, as JSON lines.

One JSON object per line: ``{"t": <core time, s>, "kind": <str>, ...payload}``. Kinds written
by the engine: ``tick`` (per control tick: mode, sample counts by device, estimate, tau,
errors), ``fix`` (every wall fix, accepted or not, with its reason), ``command`` (the command
and its ack), ``mode`` (from, to, reason), ``alert``; the runner adds ``header`` and
``summary``. NaN/inf are written as null so every line is strict JSON.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import IO, Any

import numpy as np


def jsonable(obj: Any) -> Any:
    """``obj`` as strict-JSON values: numpy scalars and arrays to Python ones, NaN/inf to None,
    dict keys to str, tuples to lists, anything else to its repr (used by the recorder, the
    engine's telemetry and the sweep's JSON)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if obj is None or isinstance(obj, str):
        return obj
    return repr(obj)


class Recorder:
    """Append-only JSON-lines log.

    Parameters
    ----------
    path : str or Path, or "-" for stdout
    """

    def __init__(self, path: str | Path) -> None:
        self.path = str(path)
        if self.path == "-":
            import sys
            self._fh: IO[str] = sys.stdout
            self._own = False
        else:
            try:
                self._fh = open(self.path, "w", encoding="utf-8")
            except OSError as exc:
                raise ValueError(f"--record: cannot open {self.path!r} for writing: {exc}") from None
            self._own = True
        self.lines = 0

    def write(self, kind: str, t: float, payload: dict | None = None) -> None:
        rec = {"t": jsonable(t), "kind": kind}
        if payload:
            rec.update(jsonable(payload))
        self._fh.write(json.dumps(rec, separators=(",", ":")) + "\n")
        self.lines += 1

    def close(self) -> None:
        if self._own and not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def read_log(path: str | Path) -> list[dict]:
    """All records of a log, in order."""
    with open(path, encoding="utf-8") as fh:
        return [json.loads(line) for line in fh if line.strip()]
