"""The search space of ``sonarservo tune``: ``--param kx=0.3:1.5`` (``:log`` for a log scale)."""
from __future__ import annotations

from dataclasses import dataclass

from core.control import GAIN_BOUNDS
from core.validate import parse_number


@dataclass(frozen=True, slots=True)
class Param:
    """One gain searched over ``[lo, hi]`` (SI, :class:`core.control.Gains` units).

    Attributes
    ----------
    name : str
        A gain key (:data:`core.control.GAIN_BOUNDS`).
    lo, hi : float
        The range, inside the gain's own bounds, lo < hi.
    log : bool
        Sample on a log scale (lo > 0).
    """

    name: str
    lo: float
    hi: float
    log: bool = False

    def contains(self, value: float) -> bool:
        return self.lo <= value <= self.hi

    def text(self) -> str:
        """Back to the ``--param`` form: ``kv=2:40:log``."""
        return f"{self.name}={self.lo:g}:{self.hi:g}" + (":log" if self.log else "")


def parse_param(text: str) -> Param:
    """``"kx=0.3:1.5"`` or ``"kv=2:40:log"`` -> :class:`Param`; ValueError naming ``--param``."""
    name, eq, rng = text.partition("=")
    name = name.strip()
    if not eq:
        raise ValueError(f"--param: {text!r} is not GAIN=LO:HI (e.g. kx=0.3:1.5, kv=2:40:log)")
    if name not in GAIN_BOUNDS:
        raise ValueError(f"--param: {name!r} is not a gain; known: {', '.join(GAIN_BOUNDS)}")
    parts = [p.strip() for p in rng.split(":")]
    log = len(parts) == 3 and parts[2] == "log"
    if len(parts) not in (2, 3) or (len(parts) == 3 and not log):
        raise ValueError(f"--param: {text!r}: the range is LO:HI or LO:HI:log")
    lo, hi = (parse_number(f"--param {name}", p) for p in parts[:2])
    glo, ghi = GAIN_BOUNDS[name]
    if not lo < hi:
        raise ValueError(f"--param: {name}: {lo:g}:{hi:g} is empty (LO must be below HI)")
    if lo < glo or hi > ghi:
        raise ValueError(f"--param: {name}: {lo:g}:{hi:g} leaves the gain's bounds [{glo:g}, {ghi:g}]")
    if log and lo <= 0:
        raise ValueError(f"--param: {name}: a log range needs LO > 0")
    return Param(name, lo, hi, log)


def parse_params(texts: list[str]) -> tuple[Param, ...]:
    """Every ``--param``; a gain given twice is refused."""
    params = tuple(parse_param(t) for t in texts)
    names = [p.name for p in params]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"--param: {', '.join(dup)} given more than once")
    if not params:
        raise ValueError("--param: give at least one gain to tune (e.g. --param kx=0.3:1.5)")
    return params
