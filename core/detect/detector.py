"""The wall detector's facade: :class:`WallDetector` turns a sonar frame into a
:class:`WallFix` (search, fits, gates), and :class:`WallFix` is what it hands on.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.detect.config import FITS, DetectorConfig
from core.detect.extent import (END_BEAMS, EXTENT_TRIM, WallLine, across_the_way, beam_ranges,
                                ends_between, ends_seen, extent_and_ends,
                                make_line, ray_ranges, visible_extent)
from core.detect.fits import _normal_to_pose, fit_hough, fit_lsq, fit_ransac
from core.detect.gating import FixGate
from core.fossen import wrap
from core.limits import SONAR_MAX_RANGE_M, check_sonar_frame
from core.messages import SonarDetection, SonarFrame

#: a judged detection's points and masks (:meth:`WallDetector.judge`: no returns were kept)
_NO_POINTS = np.zeros((0, 2), np.float32)
_NO_MASK = np.zeros(0, bool)
_NO_POINTS.flags.writeable = False
_NO_MASK.flags.writeable = False


@dataclass(frozen=True, slots=True, eq=False)
class WallFix:
    """The wall pose measured in one sonar frame.

    Attributes
    ----------
    t : float
        Capture time of the frame, s.
    x : float
        Distance from the sonar to the wall along its normal, m (NaN if no fit).
    psi : float
        Wall-relative yaw, rad (0 facing the wall, clockwise positive; NaN if no fit).
    inliers : int
        Points within ``ransac_tol_m`` of the chosen line.
    inlier_ratio : float
        ``inliers / len(points)`` (0 if there are no points).
    rms_m : float
        RMS perpendicular distance of the inliers to the line, m.
    points : ndarray, shape (N, 2), float32
        First returns (X forward, Y starboard), m, one per beam that had one.
    inlier_mask : ndarray, shape (N,), bool
        Which points are inliers of the chosen line.
    method : str
        The fit that produced x, psi ("ransac", "lsq", "hough").
    accepted : bool
        True when the fix may drive the controller.
    reason : str
        "ok" when accepted, else why not (e.g. "too few points (12 < 20)", "jump 1.02 m > 0.50 m").
    alternatives : dict[str, tuple[float, float]]
        The other two fits' (x, psi), m and rad (NaN when that fit failed); empty when
        the detector's ``compare_fits`` is False.
    compute_ms : float
        Wall-clock time spent in :meth:`WallDetector.detect`, ms.
    extent : (float, float)
        Visible extent of the wall: the interval (s_min, s_max) along it covered by the
        inliers, m, with ``s`` along the wall frame's y axis from the foot of the
        perpendicular from the sonar (:mod:`core.detect.extent`); NaN without a fit.
    end_seen : (bool, bool)
        Whether the fan sees past the low / high end of the extent (returns beyond it absent
        or belonging to something else): the wall ends there.
    others : tuple of WallLine
        Further lines among the returns the wall's line leaves that can be a wall across the
        way (a second wall; its angle to the wall and the corner;
        :func:`core.detect.extent.across_the_way`), most inliers first; empty when none has
        ``min_inliers`` or none passes.
    nis : float
        Normalised innovation squared against the prediction and its variance (NaN when no
        variance was given): what the innovation gate judged.
    """

    t: float
    x: float
    psi: float
    inliers: int
    inlier_ratio: float
    rms_m: float
    points: np.ndarray
    inlier_mask: np.ndarray
    method: str
    accepted: bool
    reason: str
    alternatives: dict[str, tuple[float, float]] = field(default_factory=dict)
    compute_ms: float = 0.0
    extent: tuple[float, float] = (math.nan, math.nan)
    end_seen: tuple[bool, bool] = (False, False)
    others: tuple[WallLine, ...] = ()
    nis: float = math.nan

    @property
    def psi_deg(self) -> float:
        return math.degrees(self.psi)

    @property
    def second(self) -> WallLine | None:
        """The second line (most inliers among :attr:`others`), or None."""
        return self.others[0] if self.others else None


#: WallFix's slots' setters in its fields' order (:func:`_wall_fix`)
_FIX_SLOTS = tuple(WallFix.__dict__[f.name].__set__ for f in dataclasses.fields(WallFix))


def _wall_fix(t, x, psi, inliers, inlier_ratio, rms_m, points, inlier_mask, method, accepted,
              reason, alternatives, compute_ms, extent, end_seen, others, nis) -> WallFix:
    """The :class:`WallFix` of these fields (every one given, in its order), as its
    constructor makes it at about half the cost: its slots set straight (the frozen
    dataclass's ``__init__`` takes keywords and sets each field through
    ``object.__setattr__``); the judging of every fix (:meth:`WallDetector._judged`) makes one.
    tests/test_fix_tick.py checks it equal to the constructor's."""
    fix = object.__new__(WallFix)
    for put, v in zip(_FIX_SLOTS, (t, x, psi, inliers, inlier_ratio, rms_m, points,
                                   inlier_mask, method, accepted, reason, alternatives,
                                   compute_ms, extent, end_seen, others, nis)):
        put(fix, v)
    return fix


@dataclass(frozen=True, slots=True, eq=False)
class FrameStages:
    """What :meth:`WallDetector.detect` finds in one frame before the prediction enters
    (:meth:`WallDetector.frame_stages`): the returns, the fits and the further lines.

    Attributes
    ----------
    t : float
        The frame's capture time, s.
    pts : ndarray, shape (N, 2), float32
        First returns (X forward, Y starboard), m.
    p64 : ndarray, shape (N, 2), float64
        The same as float64 (what the fits and the extent take).
    method : str
        The driving fit.
    pose : (float, float)
        The driving fit's (x, psi), m and rad (NaN when it failed).
    alternatives : dict[str, tuple[float, float]]
        The other fits' (x, psi) (empty without ``compare_fits``).
    cands : tuple of (ndarray (2,), float, ndarray (N,) bool)
        The lines ``n . p = c`` with their inlier masks: the driving fit's first, then the
        further lines (empty when the driving fit failed).
    dist1 : ndarray, shape (N,), or None
        The points' distances to the driving line, m (None: none, or not kept; worked out
        again where needed).
    bearings : ndarray, shape (M,), float64
        The frame's bearings, rad.
    r_max : float
        The far range the beams were sampled to, m.
    wall : tuple or None
        The driving line's extent as the wall (:meth:`WallDetector._wall`), or None: not
        worked out (the prediction chooses the wall first).
    """

    t: float
    pts: np.ndarray
    p64: np.ndarray
    method: str
    pose: tuple[float, float]
    alternatives: dict
    cands: tuple
    dist1: np.ndarray | None
    bearings: np.ndarray
    r_max: float
    wall: tuple | None = None


def normalised_innovation(x: float, psi: float, ref: tuple[float, float],
                          var: tuple[float, float], cfg: DetectorConfig) -> float:
    """Normalised innovation squared of a fix, 2 degrees of freedom:
    ``dx^2 / (P_x + R_x) + dpsi^2 / (P_psi + R_psi)`` with the prediction ``ref`` = (x, psi)
    (m, rad), its variance ``var`` = (P_x m^2, P_psi rad^2) and the fix noise figures R of
    ``cfg`` (``fix_sigma_x_m``, ``fix_sigma_psi_deg``). NaN if anything is not finite."""
    rx, rpsi = cfg.fix_sigma_x_m ** 2, math.radians(cfg.fix_sigma_psi_deg) ** 2
    dx, dpsi = x - float(ref[0]), wrap(psi - float(ref[1]))
    v = dx * dx / (float(var[0]) + rx) + dpsi * dpsi / (float(var[1]) + rpsi)
    return v if math.isfinite(v) else math.nan


# --------------------------------------------------------------------------------------------
# stages
# --------------------------------------------------------------------------------------------
def _check_frame(frame: SonarFrame) -> None:
    """Refuse a frame no sonar can make before any work on it (:func:`core.limits.
    check_sonar_frame`: the image's shape and size, bearings, bin size, ranges), so that
    detection cannot take unbounded time or memory whatever a frame says: the search is
    linear in the image (at most ``SONAR_FRAME.samples``), RANSAC in the beams (at most
    ``SONAR_FRAME.beams``) and the Hough accumulator in the range (at most
    ``SONAR_MAX_RANGE_M``). Raises :class:`core.limits.OutOfBounds`, a ValueError."""
    check_sonar_frame(frame, "frame")


class WallDetector:
    """Turns sonar frames into wall fixes (paper II-B-1), with plausibility gates.

    Parameters
    ----------
    config : DetectorConfig, optional
    compare_fits : bool, default True
        Also run the two fits that do not drive the fix (``config.fit`` decides which one
        does), for ``WallFix.alternatives``: the console's overlay and the comparison. False:
        only the driving fit runs and ``alternatives`` is empty; the fix, its inliers and its
        gates are the same either way. Settable at any time (:attr:`compare_fits`), e.g.
        only while a console shows the overlay.
    """

    def __init__(self, config: DetectorConfig | None = None, *,
                 compare_fits: bool = True) -> None:
        self.compare_fits = compare_fits
        self._config = config if config is not None else DetectorConfig()
        if not isinstance(self._config, DetectorConfig):
            raise ValueError(f"config: expected a DetectorConfig, got {type(config).__name__}")
        self._rng = np.random.default_rng(self._config.seed)
        self._rng2 = np.random.default_rng((self._config.seed, 1))  # further lines only
        self._last: WallFix | None = None
        self._gate = FixGate()
        #: where :meth:`detect` may take a frame's :meth:`frame_stages` from instead of
        #: working them out: ``ahead(frame, detector) -> (FrameStages, rng_states) | None``,
        #: the stages a detector in this one's state (settings, ``compare_fits``, the two
        #: generators' states: :meth:`rng_states`) found in that frame and the generators'
        #: states after them; None (the default, or returned): worked out here
        self.ahead: Any = None

    def warm(self) -> None:
        """Load every compiled kernel of the image path from numba's cache (compiling one
        if none is cached): the first-return search and its points, RANSAC, the Hough votes,
        the beam ranges and the ends, and the config's smoothing kernel (OpenCV, imported then).

        A throwaway detector with this one's settings detects a wall in a synthetic frame,
        within the settings' range gate and beam limit; this detector's generators, gate and
        last fix are untouched. Not done at
        construction: a run that sees no image frame (fix fidelity, a scanning sonar) never
        pays it. A real-time loop calls it before its first tick
        (:func:`core.clock.run_realtime`), so that no frame loads or compiles a kernel
        mid-trial; in a lockstep run the first :meth:`detect` loads them.
        """
        from core.detect.search import _warm_search
        _warm_search(self._config)
        cfg = self._config
        half = min(0.5, math.radians(cfg.beam_limit_deg or 90.0))
        bearings = np.linspace(-half, half, 64)
        lo = cfg.min_range_m
        hi = min(cfg.max_range_m if cfg.max_range_m is not None else lo + 10.0,
                 SONAR_MAX_RANGE_M / 1.25)             # the frame's range within the limit
        x = 0.5 * (lo + hi * math.cos(half))          # the wall's ranges x .. x / cos(half)
        bin_m = 1.2 * hi / 400
        image = np.zeros((400, bearings.size), np.uint8)
        rows = np.minimum((x / np.cos(bearings) / bin_m).astype(int), 395)
        for k in range(4):
            image[rows + k, np.arange(bearings.size)] = 255
        WallDetector(cfg, compare_fits=True).detect(
            SonarFrame(0.0, image, bearings, 0.0, bin_m, source="warm-up"))
        # a frame's line with fewer than two inliers takes the extent's separate calls
        ranges = beam_ranges(np.array([[x, 0.0]]), bearings)
        ends_seen(np.array([1.0, 0.0]), x, (-0.1, 0.1), ranges, bearings, lo, hi, 0.05)

    @property
    def compare_fits(self) -> bool:
        """Whether :meth:`detect` also runs the alternative fits (see the class docstring)."""
        return self._compare_fits

    @compare_fits.setter
    def compare_fits(self, on: bool) -> None:
        if not isinstance(on, (bool, np.bool_)):
            raise ValueError(f"compare_fits: {on!r} is not a bool")
        self._compare_fits = bool(on)

    @property
    def config(self) -> DetectorConfig:
        return self._config

    @property
    def last_accepted(self) -> WallFix | None:
        return self._last

    def update(self, **changes: Any) -> DetectorConfig:
        """Change parameters while running: validated and atomic (on error nothing changes).

        Returns the new config.
        """
        new = self._config.replace(**changes)
        if new.seed != self._config.seed:
            self._rng = np.random.default_rng(new.seed)
            self._rng2 = np.random.default_rng((new.seed, 1))
        self._config = new
        return new

    def reset(self) -> None:
        """Forget the last accepted fix (the jump gate then accepts the next credible wall)."""
        self._last = None
        self._gate.reset()

    def state(self) -> dict:
        """The detector's state: its settings, its RANSAC generators' states and the last
        accepted fix (the gate is its own part; a recording's start, :mod:`core.engine.state`)."""
        return {"_config": self._config, "_rng": self._rng.bit_generator.state,
                "_rng2": self._rng2.bit_generator.state, "_last": self._last}

    def rng_states(self) -> tuple[dict, dict]:
        """The two RANSAC generators' states (the driving fit's, the further lines')."""
        return self._rng.bit_generator.state, self._rng2.bit_generator.state

    def restore(self, state: dict) -> None:
        """Take back what :meth:`state` gave."""
        rng, rng2 = np.random.default_rng(), np.random.default_rng()
        rng.bit_generator.state, rng2.bit_generator.state = state["_rng"], state["_rng2"]
        self._config, self._rng, self._rng2, self._last = state["_config"], rng, rng2, state["_last"]

    def detect(self, frame: SonarFrame, predicted: tuple[float, float] | None = None,
               predicted_var: tuple[float, float] | None = None) -> WallFix:
        """Detect the wall in one frame.

        Parameters
        ----------
        frame : SonarFrame
            image (n_bins, n_beams) uint8; bearings (n_beams,) rad.
        predicted : (x, psi) or None
            Fused estimate at the frame's capture time, m and rad, for the gates; if None
            the last accepted fix is used (no gate before the first one). When further lines
            are found, the one nearest the prediction is the wall.
        predicted_var : (P_x, P_psi) or None
            Variance of ``predicted``, m^2 and rad^2: with it the innovation gate
            (``innovation_chi2``) judges the fix; None: the fixed jump limits only.

        Returns
        -------
        WallFix
            ``accepted`` False with the ``reason`` when there is no credible wall (too few
            points or inliers, low inlier ratio, wall not in front), its innovation is
            implausible against the prediction's variance, or it jumps beyond the fixed
            limits.

        Notes
        -----
        Two halves: :meth:`frame_stages` (the search, the fits, the further lines: nothing
        of the prediction) and the choice of the wall among the lines, its extent and the
        gates (the prediction and the last accepted fix). With :attr:`ahead` set, the first
        half may come from elsewhere (a replay's second core, ``tools.replay_ahead``).
        """
        t0 = time.perf_counter()
        got = self.ahead(frame, self) if self.ahead is not None else None
        if got is not None:
            st, rng_after = got
            self._rng.bit_generator.state, self._rng2.bit_generator.state = rng_after
        else:
            st = self.frame_stages(frame)
        return self._finish(st, predicted, predicted_var, t0, self._config)

    def frame_stages(self, frame: SonarFrame, wall: bool = False) -> FrameStages:
        """The half of :meth:`detect` the prediction does not enter: the frame checked
        (:func:`core.limits.check_sonar_frame`), its first returns, the fits (RANSAC's draws
        taken from this detector's generators) and the further lines; with ``wall``, also
        the extent and ends of the driving fit's line as the wall (what :meth:`detect` uses
        unless the prediction picks a further line).

        Raises ValueError (:class:`core.limits.OutOfBounds`) for a frame no sonar can make.
        """
        cfg = self._config
        _check_frame(frame)
        from core.detect.search import first_returns  # the image path's: imported at its first frame
        pts = first_returns(frame, cfg)
        r_max = frame.range_start + frame.image.shape[0] * frame.bin_m
        st = self._point_stages(pts, float(frame.t), np.asarray(frame.bearings, dtype=np.float64),
                                r_max, cfg)
        if wall:
            st = dataclasses.replace(st, wall=self._wall(st, list(st.cands), cfg, EXTENT_TRIM,
                                                         END_BEAMS, None))
        return st

    def detect_points(self, pts: np.ndarray, t: float, bearings: np.ndarray, r_max: float,
                      predicted: tuple[float, float] | None = None,
                      predicted_var: tuple[float, float] | None = None, *,
                      config: DetectorConfig | None = None,
                      extent_trim: int = EXTENT_TRIM, end_beams: int = END_BEAMS,
                      rays: tuple[np.ndarray, np.ndarray] | None = None) -> WallFix:
        """The fit, extent, further lines and gates of :meth:`detect` on first returns already
        found: an imaging frame's (:func:`first_returns`), or a scanning sonar's beams placed in
        one sonar frame (:mod:`core.detect.scan`).

        Parameters
        ----------
        pts : ndarray, shape (N, 2), m
            First returns, X forward, Y starboard, in the sonar frame at ``t``.
        t : float
            The time the points stand for, s (the fix's ``t``).
        bearings : ndarray, shape (M,), rad
            Every beam looked along (with a return or not): what the wall's ends are judged on.
        r_max : float
            The far range the beams were sampled to, m.
        predicted, predicted_var
            As :meth:`detect`.
        config : DetectorConfig or None
            Settings for this call only (e.g. fewer ``min_inliers`` for a sector of a few
            beams); None: the detector's own.
        extent_trim : int
            Extreme inliers the visible extent leaves out at each end
            (:func:`core.detect.extent.visible_extent`; a sweep of a dozen beams: 0).
        end_beams : int
            Beams just past an end that must all miss the line for the end to count as seen
            (:func:`core.detect.extent.ends_seen`; a sweep at coarse steps: fewer,
            :func:`core.detect.scan.end_beams`).
        rays : (origins, point_beam) or None
            A scanning sonar's sweep: where each beam's ray began, (M, 2) m in the frame at
            ``t`` (the head at the beam's time: :func:`core.detect.scan.beam_origins`), and the
            beam of each point, (N,) indices into ``bearings``; the ends are judged on those
            rays (:func:`core.detect.extent.ends_seen`). None: every ray from the sonar, each
            point on the beam nearest its bearing (an imaging frame).
        """
        t0 = time.perf_counter()
        cfg = self._config if config is None else config
        st = self._point_stages(pts, float(t), bearings, r_max, cfg)
        return self._finish(st, predicted, predicted_var, t0, cfg, extent_trim, end_beams, rays)

    def _point_stages(self, pts: np.ndarray, t: float, bearings: np.ndarray, r_max: float,
                      cfg: DetectorConfig) -> FrameStages:
        """The fits on the first returns ``pts`` and the further lines (sequential RANSAC
        fits on the returns the driving line leaves): :class:`FrameStages` without the wall."""
        pts = np.asarray(pts, dtype=np.float32).reshape(-1, 2)
        N = pts.shape[0]
        p64 = pts.astype(np.float64)

        method = cfg.fit
        lines: dict[str, tuple[np.ndarray, float] | None] = {}
        for m in (FITS if self._compare_fits else (method,)):
            if N < 2:
                lines[m] = None
            elif m == "ransac":
                rs = fit_ransac(p64, cfg.ransac_tol_m, cfg.ransac_iters, self._rng)
                lines[m] = None if rs is None else (rs[0], rs[1])
            else:
                lines[m] = fit_lsq(p64) if m == "lsq" else fit_hough(p64)
        poses = {m: (_normal_to_pose(*ln) if ln is not None else (math.nan, math.nan))
                 for m, ln in lines.items()}
        alternatives = {m: poses[m] for m in lines if m != method}

        # the wall's line and any further lines (sequential fits on the leftover returns)
        cands: list[tuple[np.ndarray, float, np.ndarray]] = []
        line = lines[method]
        dist1 = None         # the driving line's distances to every point
        if line is not None:
            n1, c1 = (-line[0], -line[1]) if line[1] < 0.0 else (line[0], line[1])
            dist1 = np.abs(p64 @ n1 - c1)
            cands.append((n1, c1, dist1 < cfg.ransac_tol_m))
            if cfg.second_line:
                left = ~cands[0][2]
                for _ in range(2):
                    if np.count_nonzero(left) < cfg.min_inliers:
                        break
                    idx = np.flatnonzero(left)
                    rs = fit_ransac(p64[idx], cfg.ransac_tol_m, cfg.ransac_iters, self._rng2)
                    if rs is None:
                        break
                    n2, c2 = rs[0], rs[1]
                    m2 = left & (np.abs(p64 @ n2 - c2) < cfg.ransac_tol_m)
                    if np.count_nonzero(m2) < cfg.min_inliers:
                        break
                    cands.append((n2, c2, m2))
                    left &= ~m2
        return FrameStages(t, pts, p64, method, poses[method], alternatives, tuple(cands), dist1,
                           np.asarray(bearings, dtype=np.float64), float(r_max))

    def _finish(self, st: FrameStages, predicted: tuple[float, float] | None,
                predicted_var: tuple[float, float] | None, t0: float, cfg: DetectorConfig,
                extent_trim: int = EXTENT_TRIM, end_beams: int = END_BEAMS,
                rays: tuple[np.ndarray, np.ndarray] | None = None) -> WallFix:
        """The half of :meth:`detect` the prediction enters: the wall chosen among the
        lines (the one nearest the prediction), its extent and ends (``st.wall`` when the
        driving line stays the wall), the gates (:meth:`_judged`)."""
        ref, var = self._reference(predicted, predicted_var)
        cands = list(st.cands)
        if ref is not None and len(cands) > 1:
            def score(cand):
                x_c, psi_c = _normal_to_pose(cand[0], cand[1])
                if var is not None:
                    return normalised_innovation(x_c, psi_c, ref, var, cfg)
                return (((x_c - ref[0]) / cfg.max_jump_x_m) ** 2
                        + (wrap(psi_c - ref[1]) / math.radians(cfg.max_jump_psi_deg)) ** 2)
            best = min(range(len(cands)), key=lambda i: (score(cands[i]), i))
            cands.insert(0, cands.pop(best))
        if (st.wall is not None and rays is None and extent_trim == EXTENT_TRIM
                and end_beams == END_BEAMS and (not cands or cands[0] is st.cands[0])):
            wall = st.wall
        else:
            wall = self._wall(st, cands, cfg, extent_trim, end_beams, rays)
        x, psi, mask, inl, rms, extent, end_seen, others = wall
        return self._judged(st.t, x, psi, st.p64.shape[0], inl, rms, st.pts, mask, st.method,
                            st.alternatives, extent, end_seen, others, ref, var, t0, cfg)

    @staticmethod
    def _wall(st: FrameStages, cands: list, cfg: DetectorConfig, extent_trim: int,
              end_beams: int, rays: tuple[np.ndarray, np.ndarray] | None) -> tuple:
        """The wall's line ``cands[0]`` (the others further lines) of the stages ``st``: its
        pose, inliers, RMS, visible extent, ends seen and the further lines that can be a
        wall across the way; ``(x, psi, mask, inliers, rms, extent, end_seen, others)``."""
        p64, N = st.p64, st.p64.shape[0]
        if not cands:
            x, psi = st.pose
            return (x, psi, np.zeros(N, bool), 0, math.nan, (math.nan, math.nan), (False, False), ())
        n1, c1, mask = cands[0]
        x, psi = _normal_to_pose(n1, c1)
        dist = (st.dist1 if cands[0] is st.cands[0] and st.dist1 is not None
                else np.abs(p64 @ n1 - c1))
        inl = int(np.count_nonzero(mask))
        # the RMS as np.mean gives it: numpy's (pairwise) sum over the count
        rms = math.sqrt(float(np.add.reduce(np.square(dist[mask]))) / inl) if inl else math.nan
        bearings = st.bearings
        r_max = st.r_max
        if cfg.max_range_m is not None:
            r_max = min(r_max, cfg.max_range_m)
        origins = point_beam = None
        if rays is not None:
            origins = np.asarray(rays[0], dtype=np.float64).reshape(-1, 2)
            point_beam = np.asarray(rays[1], dtype=np.int64)
        if cfg.beam_limit_deg is not None:
            keep = np.abs(bearings) <= math.radians(cfg.beam_limit_deg) + 1e-12
            bearings = bearings[keep]
            if origins is not None:
                origins = origins[keep]
                new_index = np.where(keep, np.cumsum(keep) - 1, -1)
                point_beam = np.where(point_beam >= 0, new_index[np.maximum(point_beam, 0)], -1)
        lines2 = [make_line(p64, m2, n2, c2, n1, c1, psi) for n2, c2, m2 in cands[1:]]
        elsewhere = None      # the returns on the further lines, not on the wall's
        if lines2:
            elsewhere = np.zeros(N, bool)
            for ln in lines2:
                elsewhere |= ln.inlier_mask
            elsewhere &= ~mask
        if origins is None and inl >= 2 and bearings.shape[0] >= 2:
            # an imaging frame: the extent, the beams' ranges and the ends in one call
            extent, end_seen = extent_and_ends(p64, mask, np.ascontiguousarray(n1, np.float64),
                                               c1, bearings, elsewhere, cfg.min_range_m,
                                               r_max, cfg.ransac_tol_m, extent_trim, end_beams)
        else:
            extent = visible_extent(p64, mask, n1, extent_trim)
            ranges = (beam_ranges(p64, bearings, elsewhere) if origins is None
                      else ray_ranges(p64, origins, point_beam, elsewhere))
            end_seen = ends_seen(n1, c1, extent, ranges, bearings, cfg.min_range_m, r_max,
                                 cfg.ransac_tol_m, end_beams, origins)
        # only a line that can be a wall across the way is reported (extent.across_the_way)
        others = tuple(sorted((ln for ln in lines2 if not across_the_way(
            p64, ln, n1, c1, extent, bearings, r_max, cfg.min_range_m)),
            key=lambda ln: -ln.inliers))
        if origins is not None:   # a sweep's few beams: the end between them
            extent = ends_between(n1, c1, extent, ranges, bearings, cfg.ransac_tol_m,
                                  end_seen, origins)
        return x, psi, mask, inl, rms, extent, end_seen, others

    def _reference(self, predicted: tuple[float, float] | None,
                   predicted_var: tuple[float, float] | None
                   ) -> tuple[tuple[float, float] | None, tuple[float, float] | None]:
        """What the gates compare a fix with: (ref, var), the prediction (else the last
        accepted fix; None if neither is finite) and its variance (None unless both the
        prediction and a finite variance were given)."""
        ref = predicted
        if ref is None and self._last is not None:
            ref = (self._last.x, self._last.psi)
        if ref is not None and not (math.isfinite(ref[0]) and math.isfinite(ref[1])):
            ref = None
        var = None
        if (predicted is not None and predicted_var is not None
                and math.isfinite(predicted_var[0]) and math.isfinite(predicted_var[1])):
            var = (float(predicted_var[0]), float(predicted_var[1]))
        return ref, var

    def _judged(self, t: float, x: float, psi: float, N: int, inl: int, rms: float,
                pts: np.ndarray, mask: np.ndarray, method: str, alternatives: dict,
                extent: tuple[float, float], end_seen: tuple[bool, bool],
                others: tuple[WallLine, ...], ref: tuple[float, float] | None,
                var: tuple[float, float] | None, t0: float,
                cfg: DetectorConfig | None = None) -> WallFix:
        """The gates on one frame's fit (:class:`core.detect.gating.FixGate`) and the
        :class:`WallFix` they give: what :meth:`detect_points` and :meth:`judge` share
        (``cfg``: the settings of this call, None: the detector's own)."""
        cfg = self._config if cfg is None else cfg
        # returns on the other walls are not clutter: the ratio counts the rest (those on a
        # line that cannot be a wall across the way are)
        explained = sum(ln.inliers for ln in others) if others else 0
        ratio = inl / (N - explained) if N - explained > 0 else 0.0
        nis = (normalised_innovation(x, psi, ref, var, cfg)
               if ref is not None and var is not None else math.nan)
        reason = self._gate.judge(cfg, N, inl, ratio, x, psi, ref, nis)
        accepted = reason == "ok"
        fix = _wall_fix(t=float(t), x=x, psi=psi, inliers=inl, inlier_ratio=ratio,
                        rms_m=rms, points=pts, inlier_mask=mask, method=method,
                        accepted=accepted, reason=reason, alternatives=alternatives,
                        compute_ms=(time.perf_counter() - t0) * 1e3, extent=extent,
                        end_seen=end_seen, others=others, nis=nis)
        if accepted:
            self._last = fix
        return fix

    def judge(self, det: SonarDetection, predicted: tuple[float, float] | None = None,
              predicted_var: tuple[float, float] | None = None) -> WallFix:
        """Judge a detection made without an image (:class:`core.messages.SonarDetection`,
        the simulator's fix-fidelity sonar) as :meth:`detect` judges its own fit: the same
        reference, innovation and gates (:class:`core.detect.gating.FixGate`), the same
        :class:`WallFix` (``points`` empty: there were no returns to keep; ``method`` the
        configured fit's; no ``alternatives``). Its line is the wall's (the detection chose
        it), so unlike :meth:`detect` no further line is swapped in by the prediction.

        Raises
        ------
        ValueError
            When ``det`` is not a SonarDetection or its counts are not whole numbers >= 0.
        """
        t0 = time.perf_counter()
        if type(det) is not SonarDetection:
            raise ValueError(f"judge: expected a SonarDetection, got {type(det).__name__}")
        N, inl = det.points, det.inliers
        if (not isinstance(N, (int, np.integer)) or not isinstance(inl, (int, np.integer))
                or N < 0 or not 0 <= inl <= N):
            raise ValueError(f"detection at {det.t:.2f} s: points {N!r} and inliers {inl!r} "
                             f"must be whole numbers, 0 <= inliers <= points")
        ref, var = self._reference(predicted, predicted_var)
        others = tuple(WallLine(x=ln.x, psi=ln.psi, inliers=int(ln.inliers), angle=ln.angle,
                                corner=ln.corner, corner_s=ln.corner_s,
                                corner_gap_m=ln.corner_gap_m, inlier_mask=_NO_MASK)
                       for ln in det.others) if det.others else ()
        x, psi = float(det.x), float(det.psi)
        return self._judged(float(det.t), x, psi, int(N), int(inl), float(det.rms_m), _NO_POINTS,
                            _NO_MASK, self._config.fit, {}, det.extent, det.end_seen, others,
                            ref, var, t0)
