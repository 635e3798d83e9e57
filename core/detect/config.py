"""Wall-detector parameters (:class:`DetectorConfig`) and their validation."""
from __future__ import annotations

from dataclasses import dataclass, fields, replace as _dc_replace
from typing import Any

from core.fields import setting, validate
from core.validate import ParameterError, integer

FITS = ("ransac", "lsq", "hough")
SMOOTH_MODES = ("2d", "range")


def _smooth_px(key: str, value: Any) -> int:
    """The smoothing kernel: 0 (none) or an odd size in [3, 31] pixels."""
    k = integer(key, value)
    if k != 0 and (k < 3 or k > 31 or k % 2 == 0):
        raise ParameterError(f"{key}: {k} is not allowed, use 0 (none) or an odd size "
                             "in [3, 31]")
    return k


@dataclass(frozen=True, slots=True)
class DetectorConfig:
    """Wall-detector parameters, each declared once below (:mod:`core.fields`: type, bounds,
    unit, default, meaning; docs/DETECTION.md's table is rendered from it). A bad value raises
    ParameterError, a ValueError, naming the field.

    Notes
    -----
    ``fix_sigma_x_m`` was measured on the simulator: fixes 1.7 cm long (range bias) with
    0.5 mm spread, innovations 1.1 mm (calm) and 11 mm (medium waves) standard deviation;
    ``fix_sigma_psi_deg``: 0.02 deg spread, innovations 0.03 deg. ``reacquire_frames``: counts both
    the jump rule's and the innovation gate's rejections (core.detect.gating: fixes refused
    against a wrong estimate but agreeing with each other re-acquire the wall); frames rejected
    for other reasons between the agreeing rejections do not break the count; the prediction,
    not the sonar, is then wrong. ``innovation_chi2``: the normalised
    innovation squared has 2 degrees of freedom, ``dx^2 / S_x + dpsi^2 / S_psi`` with
    ``S = P + R``.
    """

    smooth_px: int = setting(7, check=_smooth_px, allowed="0 (none) or odd 3..31",
                             doc="Gaussian smoothing kernel, pixels (paper: 7x7)")
    smooth_mode: str = setting("2d", choices=SMOOTH_MODES,
                               doc='"2d": `smooth_px` x `smooth_px` (range x beams) as in the '
                               'paper; "range": along range only, about half the cost')
    threshold: float = setting(115.0, lo=0.0, hi=255.0,
                               doc="intensity a smoothed bin must exceed to count as a return "
                               "(the renderer's wall reads ~215, background ~45)")
    min_range_m: float = setting(0.6, lo=0.0, hi=100.0, unit="m",
                                 doc="returns nearer (bin centre) are dropped: ring-down and "
                                 "body returns at 0.3-0.5 m")
    max_range_m: float | None = setting(None, lo="min_range_m", lo_open=True, hi=1000.0,
                                        unit="m", doc="returns beyond are dropped; none = all")
    beam_limit_deg: float | None = setting(None, lo=0.0, lo_open=True, hi=90.0, unit="deg",
                                           doc="only beams with abs(bearing) <= this; none = all")
    ransac_tol_m: float = setting(0.05, lo=0.0, lo_open=True, hi=5.0, unit="m",
                                  doc="RANSAC inlier tolerance on the perpendicular distance; "
                                  "also the inlier tolerance of the lsq and Hough fits")
    ransac_iters: int = setting(200, lo=1, hi=10000, doc="RANSAC hypotheses (point pairs)")
    min_inliers: int = setting(20, lo=2, hi=100000,
                               doc="a fix needs at least this many inliers (and points)")
    min_inlier_ratio: float = setting(0.3, lo=0.0, hi=1.0,
                                      doc="a fix needs inliers / points at least this")
    fit: str = setting("ransac", choices=FITS,
                       doc="the fit that gives the fix's x, psi (the others go to "
                       "`WallFix.alternatives`)")
    max_jump_x_m: float = setting(0.5, lo=0.0, lo_open=True, unit="m",
                                  doc="reject a fix whose distance differs from the "
                                  "prediction by more")
    max_jump_psi_deg: float = setting(15.0, lo=0.0, lo_open=True, hi=180.0, unit="deg",
                                      doc="reject a fix whose angle differs from the "
                                      "prediction by more")
    reacquire_frames: int = setting(3, lo=0, hi=1000,
                                    doc="after this many jump or innovation-gate rejections in a "
                                    "row that agree with each other, the next agreeing fix is "
                                    "accepted; 0 = never")
    seed: int = setting(0, lo=0, hi=2**63 - 1, doc="seed of the RANSAC sampler")
    fix_sigma_x_m: float = setting(0.02, lo=0.0, lo_open=True, hi=5.0, unit="m",
                                   doc="noise of a fix's distance (1 sigma): the variance the "
                                   "fused estimate restarts from, the fix's share of the "
                                   "innovation variance")
    fix_sigma_psi_deg: float = setting(1.0, lo=0.0, lo_open=True, hi=45.0, unit="deg",
                                       doc="noise of a fix's angle (1 sigma)")
    innovation_chi2: float = setting(9.21, lo=0.0, hi=1000.0,
                                     doc="innovation gate on the normalised innovation squared "
                                     "(9.21: chi-square 99 %, 2 degrees of freedom); 0 = off, "
                                     "the jump limits only")
    second_line: bool = setting(True, doc="also fit up to two further lines on the returns the "
                                "wall's line leaves (sequential RANSAC), for corners: "
                                "`WallFix.others`")

    def __post_init__(self) -> None:
        validate(self)

    def replace(self, **changes: Any) -> "DetectorConfig":
        """A validated copy with ``changes`` applied; raises ValueError and changes nothing
        on an unknown key or a bad value."""
        known = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise ParameterError(f"unknown detector key(s) {unknown}; known: {sorted(known)}")
        return _dc_replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}
