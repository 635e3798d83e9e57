"""Plausibility gates of a wall fix: enough points and inliers, a wall in front, an
innovation that the prediction's variance explains (chi-square) and no implausible jump from
the prediction; every rejection comes with its reason.
"""
from __future__ import annotations

import math

from core.fossen import wrap
from core.detect.config import DetectorConfig


class FixGate:
    """Judges one frame's fit; keeps the runs of jump and of innovation rejections that the
    re-acquisition rules (:attr:`DetectorConfig.reacquire_frames`) count."""

    def __init__(self) -> None:
        self._jumps: list[tuple[float, float]] = []
        #: the run of innovation rejections: (x, psi, psi's innovation) each
        self._gated: list[tuple[float, float, float]] = []

    def state(self) -> dict:
        """The runs of rejections (a recording's start, :mod:`core.engine.state`)."""
        return {"_jumps": list(self._jumps), "_gated": list(self._gated)}

    def restore(self, state: dict) -> None:
        """Take back what :meth:`state` gave."""
        self._jumps = list(state["_jumps"])
        self._gated = list(state["_gated"])

    def reset(self) -> None:
        """Forget the runs of rejections."""
        self._jumps = []
        self._gated = []

    def judge(self, cfg: DetectorConfig, N: int, inl: int, ratio: float, x: float,
              psi: float, ref: tuple[float, float] | None, nis: float = math.nan) -> str:
        """"ok" when the fix may drive the controller, else why not.

        Parameters
        ----------
        cfg : DetectorConfig
        N : int  first-return points
        inl : int  inliers of the driving line
        ratio : float  ``inl / N``
        x, psi : float  the driving fit's pose, m and rad (NaN if no fit)
        ref : (x, psi) or None
            What the fix is compared with for the jump gate, m and rad (the prediction or
            the last accepted fix); None: no jump gate.
        nis : float
            Normalised innovation squared against the prediction's variance
            (:func:`core.detect.detector.normalised_innovation`); NaN: no innovation gate.
            Above ``cfg.innovation_chi2`` the fix is rejected. Such rejections do not count
            towards the jump rule's re-acquisition (the variance grows with dead-reckoning
            time, so the gate widens by itself when the prediction is old), but they have a
            rule of their own (:meth:`_innovation_run`): the variance grows slowly, and an
            estimate wrong with a small variance (one re-referenced to a false corner: image
            campaign run 105 refused every fix of the real wall, 175-254 inliers, at NIS
            6300-9030, for 150 s) must give way to fixes that agree with each other.
        """
        if N < cfg.min_inliers:
            return f"too few points ({N} < {cfg.min_inliers})"
        if not (math.isfinite(x) and math.isfinite(psi)):
            return "no line fit"
        if inl < cfg.min_inliers:
            return f"too few inliers ({inl} < {cfg.min_inliers})"
        if ratio < cfg.min_inlier_ratio:
            return f"inlier ratio {ratio:.2f} < {cfg.min_inlier_ratio:.2f}"
        if abs(psi) >= math.radians(85.0):
            return f"wall not in front (psi {math.degrees(psi):.1f} deg)"
        if ref is None or not (math.isfinite(ref[0]) and math.isfinite(ref[1])):
            self._jumps, self._gated = [], []
            return "ok"
        if cfg.innovation_chi2 > 0.0 and math.isfinite(nis) and nis > cfg.innovation_chi2:
            if self._innovation_run(cfg, x, psi, float(ref[1])):
                self._jumps = []
                return "ok"
            return f"innovation {nis:.1f} > chi2 {cfg.innovation_chi2:.2f}"
        self._gated = []
        dx = abs(x - float(ref[0]))
        dpsi = abs(wrap(psi - float(ref[1])))
        lim_psi = math.radians(cfg.max_jump_psi_deg)
        if dx <= cfg.max_jump_x_m and dpsi <= lim_psi:
            self._jumps = []
            return "ok"
        # implausible jump: accept only if the last few rejected fixes agree with this one
        if self._jumps:
            px, ppsi = self._jumps[-1]
            if abs(x - px) > cfg.max_jump_x_m or abs(wrap(psi - ppsi)) > lim_psi:
                self._jumps = []
        self._jumps.append((x, psi))
        if cfg.reacquire_frames and len(self._jumps) > cfg.reacquire_frames:
            self._jumps = []
            return "ok"
        if dx > cfg.max_jump_x_m:
            return f"jump {dx:.2f} m > {cfg.max_jump_x_m:.2f} m"
        return f"jump {math.degrees(dpsi):.1f} deg > {cfg.max_jump_psi_deg:.1f} deg"

    def _innovation_run(self, cfg: DetectorConfig, x: float, psi: float, ref_psi: float) -> bool:
        """The re-acquisition rule of the innovation gate: a refused fix goes on the run of
        innovation rejections when it agrees with the one before it, its distance within
        ``max_jump_x_m`` and its angle's innovation (``psi - ref_psi``: a wrong estimate's
        error in angle stays while the vehicle yaws, the fixes' own angles do not) within
        ``max_jump_psi_deg``; else it begins a run. True (accept: the estimate is what is
        wrong, the fix restarts it) when more than ``reacquire_frames`` agree. Fixes refused
        before the innovation gate (too few points, no fit) neither count nor break the run;
        one the innovation gate passes ends it (it agrees with the estimate)."""
        d = wrap(psi - ref_psi)
        self._gated = innovation_run(cfg, self._gated, x, d, (x, psi, d))
        if cfg.reacquire_frames and len(self._gated) > cfg.reacquire_frames:
            self._gated = []
            return True
        return False


def innovation_run(cfg: DetectorConfig, run: list, x: float, d: float, entry: tuple) -> list:
    """The run of fixes refused by the innovation gate alone, with the fix ``entry`` (its
    distance ``x`` m first, its angle's innovation ``d`` rad last: ``psi`` less the
    prediction's) added: on the run when it agrees with the one before it, the distance within
    ``max_jump_x_m`` and the angle's innovation within ``max_jump_psi_deg`` (a wrong
    estimate's error in angle stays while the vehicle yaws, the fixes' own angles do not),
    else beginning a new one. The one rule of the innovation gate's re-acquisition, for an
    imaging frame (:meth:`FixGate._innovation_run`) and a scanning sonar's sweep
    (``core.engine.scanning``'s ``Scanning._reacquire``); each caller counts the run."""
    if run and (abs(x - run[-1][0]) > cfg.max_jump_x_m
                or abs(wrap(d - run[-1][-1])) > math.radians(cfg.max_jump_psi_deg)):
        run = []
    return run + [entry]
