"""Wall-detector parameters (:class:`DetectorConfig`) and their validation."""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace as _dc_replace
from typing import Any

from core.validate import ParameterError, bounded, choice, flag, integer

FITS = ("ransac", "lsq", "hough")
SMOOTH_MODES = ("2d", "range")


@dataclass(frozen=True, slots=True)
class DetectorConfig:
    """Wall-detector parameters (validated by :mod:`core.validate`; a bad value raises its
    ParameterError, a ValueError, naming the field).

    Attributes
    ----------
    smooth_px : int, default 7
        Gaussian smoothing kernel, pixels: 0 = none, else odd in [3, 31] (paper: 7x7).
    smooth_mode : {"2d", "range"}, default "2d"
        "2d": ``smooth_px`` x ``smooth_px`` (range x beams) as in the paper; "range": along
        range only (``smooth_px`` x 1), about half the cost.
    threshold : float, default 115
        Intensity a smoothed bin must exceed to count as a return, [0, 255].
    min_range_m : float, default 0.6
        Returns nearer than this (bin centre) are dropped (vehicle body, ring-down), [0, 100] m.
    max_range_m : float or None, default None
        Returns beyond this are dropped; None keeps the whole frame. (min_range_m, 1000] m.
    beam_limit_deg : float or None, default None
        Use only beams with ``|bearing| <= beam_limit_deg``; None = all. (0, 90] deg.
    ransac_tol_m : float, default 0.05
        RANSAC inlier tolerance on the perpendicular distance, (0, 5] m. Also the tolerance
        for the inlier count/ratio of the lsq and Hough fits.
    ransac_iters : int, default 200
        RANSAC hypotheses (point pairs), [1, 10000].
    min_inliers : int, default 20
        A fix needs at least this many inliers (and points), [2, 100000].
    min_inlier_ratio : float, default 0.3
        A fix needs inliers / points at least this, [0, 1].
    fit : {"ransac", "lsq", "hough"}, default "ransac"
        Which fit gives the fix's x, psi (the other two go to ``WallFix.alternatives``).
    max_jump_x_m : float, default 0.5
        Reject a fix whose distance differs from the prediction by more, (0, inf) m.
    max_jump_psi_deg : float, default 15
        Reject a fix whose angle differs from the prediction by more, (0, 180] deg.
    reacquire_frames : int, default 3
        After this many jump rejections in a row that agree with each other (within the jump
        limits; frames rejected for other reasons in between do not break the count), the
        next agreeing fix is accepted: the prediction, not the sonar, is then wrong.
        0 = never, [0, 1000].
    seed : int, default 0
        Seed of the RANSAC sampler, [0, 2**63 - 1].
    fix_sigma_x_m : float, default 0.02
        Noise figure of a fix's distance (one standard deviation), (0, 5] m: the variance
        the fused estimate restarts from at each fix and the fix's share of the innovation
        variance. Measured on the simulator: fixes 1.7 cm long (range bias) with 0.5 mm
        spread, innovations 1.1 mm (calm) and 11 mm (medium waves) standard deviation.
    fix_sigma_psi_deg : float, default 1.0
        Noise figure of a fix's angle, (0, 45] deg (measured: 0.02 deg spread, innovations
        0.03 deg).
    innovation_chi2 : float, default 9.21
        Innovation gate: a fix whose normalised innovation squared (2 degrees of freedom,
        ``dx^2 / S_x + dpsi^2 / S_psi`` with ``S = P + R``) exceeds this is rejected; 9.21
        is the chi-square 99 % point. 0 = off (the fixed jump limits only), [0, 1000].
    second_line : bool, default True
        Also fit up to two further lines on the returns the wall's line leaves (sequential
        RANSAC), for corners: ``WallFix.others``.
    """

    smooth_px: int = 7
    smooth_mode: str = "2d"
    threshold: float = 115.0
    min_range_m: float = 0.6
    max_range_m: float | None = None
    beam_limit_deg: float | None = None
    ransac_tol_m: float = 0.05
    ransac_iters: int = 200
    min_inliers: int = 20
    min_inlier_ratio: float = 0.3
    fit: str = "ransac"
    max_jump_x_m: float = 0.5
    max_jump_psi_deg: float = 15.0
    reacquire_frames: int = 3
    seed: int = 0
    fix_sigma_x_m: float = 0.02
    fix_sigma_psi_deg: float = 1.0
    innovation_chi2: float = 9.21
    second_line: bool = True

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        k = integer("smooth_px", self.smooth_px)
        if k != 0 and (k < 3 or k > 31 or k % 2 == 0):
            raise ParameterError(f"smooth_px: {k} is not allowed, use 0 (none) or an odd size "
                                 "in [3, 31]")
        set_(self, "smooth_px", k)
        choice("smooth_mode", self.smooth_mode, SMOOTH_MODES)
        set_(self, "threshold", bounded("threshold", self.threshold, 0.0, 255.0))
        set_(self, "min_range_m", bounded("min_range_m", self.min_range_m, 0.0, 100.0, unit="m"))
        if self.max_range_m is not None:
            set_(self, "max_range_m", bounded("max_range_m", self.max_range_m, self.min_range_m,
                                              1000.0, lo_open=True, unit="m"))
        if self.beam_limit_deg is not None:
            set_(self, "beam_limit_deg", bounded("beam_limit_deg", self.beam_limit_deg, 0.0, 90.0,
                                                 lo_open=True, unit="deg"))
        set_(self, "ransac_tol_m", bounded("ransac_tol_m", self.ransac_tol_m, 0.0, 5.0,
                                           lo_open=True, unit="m"))
        set_(self, "ransac_iters", integer("ransac_iters", self.ransac_iters, 1, 10000))
        set_(self, "min_inliers", integer("min_inliers", self.min_inliers, 2, 100000))
        set_(self, "min_inlier_ratio", bounded("min_inlier_ratio", self.min_inlier_ratio, 0.0, 1.0))
        choice("fit", self.fit, FITS)
        set_(self, "max_jump_x_m", bounded("max_jump_x_m", self.max_jump_x_m, 0.0, math.inf,
                                           lo_open=True, unit="m", hi_open=True))
        set_(self, "max_jump_psi_deg", bounded("max_jump_psi_deg", self.max_jump_psi_deg, 0.0,
                                               180.0, lo_open=True, unit="deg"))
        set_(self, "reacquire_frames", integer("reacquire_frames", self.reacquire_frames, 0, 1000))
        set_(self, "seed", integer("seed", self.seed, 0, 2**63 - 1))
        set_(self, "fix_sigma_x_m", bounded("fix_sigma_x_m", self.fix_sigma_x_m, 0.0, 5.0,
                                            lo_open=True, unit="m"))
        set_(self, "fix_sigma_psi_deg", bounded("fix_sigma_psi_deg", self.fix_sigma_psi_deg, 0.0,
                                                45.0, lo_open=True, unit="deg"))
        set_(self, "innovation_chi2", bounded("innovation_chi2", self.innovation_chi2, 0.0, 1000.0))
        set_(self, "second_line", flag("second_line", self.second_line))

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
