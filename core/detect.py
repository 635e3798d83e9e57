"""Wall detection from one imaging-sonar frame (paper II-B-1).

Per frame: optional Gaussian smoothing (the paper's 7x7 Gaussian as a cheap stand-in for a
median filter), a threshold, a minimum-range gate that drops the vehicle's own returns, the
first bin above the threshold in each beam (the wall is assumed to be the closest reflector),
polar to Cartesian with the per-beam bearings, and three line fits on the same points:
RANSAC (drives the controller by default), ordinary least squares and a Hough transform.

Sonar frame {s}: X forward, Y starboard, origin at the sonar head. The wall, at distance
``x`` and wall-relative yaw ``psi`` (0 facing the wall square on, clockwise positive, as
:meth:`sim.world.Wall.relative_yaw`), is the line::

    X cos(psi) - Y sin(psi) = x      <=>      X = Y tan(psi) + x / cos(psi)

so with the slope form ``X = s Y + d0``: ``x = d0 / sqrt(1 + s^2)``, ``psi = atan(s)``.
Internally lines are kept in normal form ``n . p = c`` with ``|n| = 1`` and ``c >= 0``;
then ``n = (cos psi, -sin psi)`` and ``x = c``.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields, replace as _dc_replace
from typing import Any

import cv2
import numpy as np
from numba import njit

from core.messages import SonarFrame

FITS = ("ransac", "lsq", "hough")
SMOOTH_MODES = ("2d", "range")

# Hough accumulator resolution (documented in the README): a coarse pass over psi in
# [-HOUGH_PSI_MAX, +HOUGH_PSI_MAX] then a fine pass around the coarse peak.
HOUGH_PSI_MAX_DEG = 85.0
HOUGH_COARSE_DEG, HOUGH_COARSE_M = 2.0, 0.10
HOUGH_FINE_DEG, HOUGH_FINE_M = 0.1, 0.005
HOUGH_FINE_SPAN_DEG, HOUGH_FINE_SPAN_M = 2.0, 0.15
_HOUGH_COARSE_PSIS = np.radians(np.arange(-HOUGH_PSI_MAX_DEG, HOUGH_PSI_MAX_DEG + 1e-9,
                                          HOUGH_COARSE_DEG))
_HOUGH_FINE_OFFSETS = np.radians(np.arange(-HOUGH_FINE_SPAN_DEG, HOUGH_FINE_SPAN_DEG + 1e-9,
                                           HOUGH_FINE_DEG))


# --------------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------------
def _number(name: str, value: Any) -> float:
    """Coerce a config value to float or raise ValueError naming the field."""
    if isinstance(value, bool):
        raise ValueError(f"{name}: {value!r} is not a number")
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            raise ValueError(f"{name}: {value!r} is not a number") from None
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: {value!r} is not a number") from None
    if math.isnan(out):
        raise ValueError(f"{name}: NaN is not allowed")
    return out


def _integer(name: str, value: Any) -> int:
    out = _number(name, value)
    if not math.isfinite(out) or out != int(out):
        raise ValueError(f"{name}: {value!r} is not an integer")
    return int(out)


def _in_range(name: str, v: float, lo: float, hi: float, *, lo_open: bool = False,
              unit: str = "") -> None:
    ok = (v > lo if lo_open else v >= lo) and v <= hi
    if not ok:
        lb = "(" if lo_open else "["
        raise ValueError(f"{name}: {v:g} is out of range, allowed {lb}{lo:g}, {hi:g}]{unit}")


@dataclass(frozen=True, slots=True)
class DetectorConfig:
    """Wall-detector parameters (validated; bad values raise ValueError naming the field).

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
        Reject a fix whose distance differs from the prediction by more, (0, inf] m.
    max_jump_psi_deg : float, default 15
        Reject a fix whose angle differs from the prediction by more, (0, 180] deg.
    reacquire_frames : int, default 3
        After this many jump rejections in a row that agree with each other (within the jump
        limits; frames rejected for other reasons in between do not break the count), the
        next agreeing fix is accepted: the prediction, not the sonar, is then wrong.
        0 = never, [0, 1000].
    seed : int, default 0
        Seed of the RANSAC sampler, [0, 2**63 - 1].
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

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        k = _integer("smooth_px", self.smooth_px)
        if k != 0 and (k < 3 or k > 31 or k % 2 == 0):
            raise ValueError(f"smooth_px: {k} is not allowed, use 0 (none) or an odd size "
                             "in [3, 31]")
        set_(self, "smooth_px", k)
        if self.smooth_mode not in SMOOTH_MODES:
            raise ValueError(f"smooth_mode: {self.smooth_mode!r} is not one of {SMOOTH_MODES}")
        v = _number("threshold", self.threshold)
        _in_range("threshold", v, 0.0, 255.0)
        set_(self, "threshold", v)
        v = _number("min_range_m", self.min_range_m)
        _in_range("min_range_m", v, 0.0, 100.0, unit=" m")
        set_(self, "min_range_m", v)
        if self.max_range_m is not None:
            v = _number("max_range_m", self.max_range_m)
            _in_range("max_range_m", v, self.min_range_m, 1000.0, lo_open=True, unit=" m")
            set_(self, "max_range_m", v)
        if self.beam_limit_deg is not None:
            v = _number("beam_limit_deg", self.beam_limit_deg)
            _in_range("beam_limit_deg", v, 0.0, 90.0, lo_open=True, unit=" deg")
            set_(self, "beam_limit_deg", v)
        v = _number("ransac_tol_m", self.ransac_tol_m)
        _in_range("ransac_tol_m", v, 0.0, 5.0, lo_open=True, unit=" m")
        set_(self, "ransac_tol_m", v)
        n = _integer("ransac_iters", self.ransac_iters)
        _in_range("ransac_iters", n, 1, 10000)
        set_(self, "ransac_iters", n)
        n = _integer("min_inliers", self.min_inliers)
        _in_range("min_inliers", n, 2, 100000)
        set_(self, "min_inliers", n)
        v = _number("min_inlier_ratio", self.min_inlier_ratio)
        _in_range("min_inlier_ratio", v, 0.0, 1.0)
        set_(self, "min_inlier_ratio", v)
        if self.fit not in FITS:
            raise ValueError(f"fit: {self.fit!r} is not one of {FITS}")
        v = _number("max_jump_x_m", self.max_jump_x_m)
        _in_range("max_jump_x_m", v, 0.0, math.inf, lo_open=True, unit=" m")
        set_(self, "max_jump_x_m", v)
        v = _number("max_jump_psi_deg", self.max_jump_psi_deg)
        _in_range("max_jump_psi_deg", v, 0.0, 180.0, lo_open=True, unit=" deg")
        set_(self, "max_jump_psi_deg", v)
        n = _integer("reacquire_frames", self.reacquire_frames)
        _in_range("reacquire_frames", n, 0, 1000)
        set_(self, "reacquire_frames", n)
        n = _integer("seed", self.seed)
        _in_range("seed", n, 0, 2**63 - 1)
        set_(self, "seed", n)

    def replace(self, **changes: Any) -> "DetectorConfig":
        """A validated copy with ``changes`` applied; raises ValueError and changes nothing
        on an unknown key or a bad value."""
        known = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise ValueError(f"unknown detector key(s) {unknown}; known: {sorted(known)}")
        return _dc_replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


# --------------------------------------------------------------------------------------------
# the fix
# --------------------------------------------------------------------------------------------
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

    @property
    def psi_deg(self) -> float:
        return math.degrees(self.psi)


# --------------------------------------------------------------------------------------------
# stages
# --------------------------------------------------------------------------------------------
def _check_frame(frame: SonarFrame) -> None:
    img = frame.image
    if not isinstance(img, np.ndarray) or img.ndim != 2:
        raise ValueError(f"frame.image: expected a 2-D (n_bins, n_beams) array, got "
                         f"{getattr(img, 'shape', type(img))}")
    if img.dtype != np.uint8:
        raise ValueError(f"frame.image: expected dtype uint8, got {img.dtype}")
    b = np.asarray(frame.bearings)
    if b.ndim != 1 or b.shape[0] != img.shape[1]:
        raise ValueError(f"frame.bearings: expected shape ({img.shape[1]},) to match "
                         f"image {img.shape}, got {b.shape}")
    if b.size and not (np.all(np.isfinite(b)) and np.all(np.diff(b) > 0.0)):
        raise ValueError("frame.bearings: must be finite and increasing with the column (rad)")
    if not (frame.bin_m > 0.0 and math.isfinite(frame.bin_m)):
        raise ValueError(f"frame.bin_m: {frame.bin_m!r} must be a positive range step, m")
    if not math.isfinite(frame.range_start) or frame.range_start < 0.0:
        raise ValueError(f"frame.range_start: {frame.range_start!r} must be >= 0 m")


def gaussian_kernel(k: int) -> np.ndarray:
    """1-D Gaussian smoothing kernel of odd size k, shape (k,) float32, summing to 1, with
    OpenCV's default sigma for that size, ``0.3 ((k - 1) / 2 - 1) + 0.8`` (1.4 px for 7).

    Applied along range and across beams it is the paper's k x k Gaussian (separable).
    """
    return _GAUSS.setdefault(k, cv2.getGaussianKernel(k, 0).astype(np.float32).ravel())


_GAUSS: dict[int, np.ndarray] = {}
_ONE_TAP = np.ones(1, np.float32)


@njit(cache=True, nogil=True, fastmath=True, boundscheck=False)
def _search(img, c0, c1, kr, kb, thr, idx, i0, i1):
    """Smooth and search beams ``c0..c1`` of a range-major image, a row at a time (see
    :func:`_first_crossings`); results into ``idx``, ``i0``, ``i1`` (one per beam).

    Loops run over 1-D slices indexed from 0, so that LLVM vectorises them across beams; the
    kernels are symmetric (a Gaussian), so each pass adds a pair of taps.
    """
    K, KB = kr.size, kb.size
    HR, HB = K // 2, KB // 2
    n = img.shape[0]
    m = c1 - c0
    R = K + 1                                # ring slots: source rows r - 1 - HR .. r + HR
    ring = np.zeros((2 * R, m), np.float32)  # beam-smoothed rows, each at slot s and s + R
    peak = np.zeros(2 * R, np.float32)       # their maxima over the open beams, likewise
    pad = np.zeros(m + 2 * HB, np.float32)   # one source row as float, edges replicated
    bufs = np.zeros((2, m), np.float32)      # smoothed rows r and r - 1
    openf = np.ones(m, np.float32)           # beam still without a return
    armed = np.zeros(m, np.uint8)            # a bin at or below the threshold seen
    live = np.zeros(m, np.float32)           # open and armed: a crossing counts
    lo, hi = 0, m                            # span of the open beams
    n_open = m
    n_unarmed = 0
    wslot = 0                                # ring slot of the next beam-smoothed row
    ci = 0
    have_prev = False                        # bufs[1 - ci] holds smoothed row r - 1
    # a row is skipped when its bound is this far under the threshold: far more than the
    # float32 rounding of either sum
    cut = thr - 1e-3 * (1.0 + abs(thr))
    for rr in range(-HR, n + HR):            # source row; smoothed row r = rr - HR
        src = img[min(max(rr, 0), n - 1)]
        a = max(lo - HB, 0)
        b = min(hi + HB, m)
        pv = pad[a + HB:b + HB]
        sv = src[c0 + a:c0 + b]
        for c in range(b - a):
            pv[c] = np.float32(sv[c])
        if a == 0:
            for t in range(HB):
                pad[t] = pad[HB]
        if b == m:
            for t in range(HB):
                pad[m + HB + t] = pad[m + HB - 1]
        # across beams, over the span of the open beams
        L = hi - lo
        d1 = ring[wslot][lo:hi]
        d2 = ring[wslot + R][lo:hi]
        pc = pad[lo + HB:hi + HB]
        w = kb[HB]
        for j in range(L):
            d1[j] = w * pc[j]
        for t in range(1, HB + 1):
            pl = pad[lo + HB - t:hi + HB - t]
            pr = pad[lo + HB + t:hi + HB + t]
            w = kb[HB + t]
            for j in range(L):
                d1[j] += w * (pl[j] + pr[j])
        of = openf[lo:hi]
        mx = np.int32(0)  # an integer max reduction vectorises, a float one does not
        for j in range(L):
            d2[j] = d1[j]
            iv = np.int32(d1[j] * of[j])
            mx = iv if iv > mx else mx
        peak[wslot] = mx + 1.0                # > the float maximum it truncates
        peak[wslot + R] = mx + 1.0
        wslot += 1
        if wslot == R:
            wslot = 0
        r = rr - HR
        if r < 0:
            continue
        base = r % R                          # slot of source row r - HR
        bound = np.float32(0.0)               # >= every open beam's smoothed value in row r
        for t in range(K):
            bound += kr[t] * peak[base + t]
        if r > 0 and bound < cut:
            # nothing crosses in row r, and every beam not yet armed is at or below the
            # threshold, so it is armed now
            if n_unarmed:
                for j in range(lo, hi):
                    if openf[j] and not armed[j]:
                        armed[j] = 1
                        live[j] = 1.0
                n_unarmed = 0
            have_prev = False
            continue
        # along range, from the ring: source rows r - HR .. r + HR are slots base ..
        cur = bufs[ci]
        prev = bufs[1 - ci]
        c = cur[lo:hi]
        q = ring[base + HR][lo:hi]
        w = kr[HR]
        for j in range(L):
            c[j] = w * q[j]
        for t in range(1, HR + 1):
            ql = ring[base + HR - t][lo:hi]
            qr = ring[base + HR + t][lo:hi]
            w = kr[HR + t]
            for j in range(L):
                c[j] += w * (ql[j] + qr[j])
        lv = live[lo:hi]
        hits = np.float32(0.0)
        for j in range(L):
            hits += lv[j] if c[j] > thr else np.float32(0.0)
        if r == 0:
            for j in range(m):
                if cur[j] <= thr:
                    armed[j] = 1
                    live[j] = 1.0
                else:
                    n_unarmed += 1
        else:
            if hits > 0.0:
                pb = base - 1 if base > 0 else R - 1  # first slot of smoothed row r - 1
                for j in range(lo, hi):
                    if live[j] and cur[j] > thr:
                        idx[j] = r
                        if have_prev:
                            i0[j] = prev[j]
                        else:                         # row r - 1 was skipped: rebuild it
                            acc = np.float32(0.0)
                            for t in range(K):
                                acc += kr[t] * ring[pb + t, j]
                            i0[j] = acc
                        i1[j] = cur[j]
                        openf[j] = 0.0
                        live[j] = 0.0
                        n_open -= 1
                if n_open == 0:
                    break
                while not openf[lo]:
                    lo += 1
                while not openf[hi - 1]:
                    hi -= 1
            if n_unarmed:
                for j in range(lo, hi):
                    if openf[j] and not armed[j] and cur[j] <= thr:
                        armed[j] = 1
                        live[j] = 1.0
                        n_unarmed -= 1
        have_prev = True
        ci = 1 - ci


def _kernels(cfg: DetectorConfig) -> tuple[np.ndarray, np.ndarray]:
    """(along range, across beams) 1-D smoothing kernels of a config, float32."""
    if not cfg.smooth_px:
        return _ONE_TAP, _ONE_TAP
    g = gaussian_kernel(cfg.smooth_px)
    return g, (g if cfg.smooth_mode == "2d" else _ONE_TAP)


def _first_crossings(range_major: np.ndarray, cfg: DetectorConfig, c0: int = 0,
                     c1: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First bin above the threshold in beams (columns) ``c0..c1`` of a range-major image,
    smoothed (the image's edges there are the crop's: columns outside are not read).

    One compiled pass (:func:`_search`) walks the image outwards in range a row at a
    time: it smooths the row across beams into a ring of the last ``k`` rows, smooths along
    range from the ring, and tests the result against the threshold, only over the span of
    beams that have no return yet, and stops when every beam has one. Cost therefore scales
    with the range of the farthest first return, and the working set (a few rows) stays in
    the first-level cache. Values are exactly those of smoothing the whole image with a
    replicated border (float32, not rounded). A beam whose gated range starts above the
    threshold (ring-down or the vehicle's own structure running past ``min_range_m``) only
    counts a return after it has dropped below the threshold once.

    Parameters
    ----------
    range_major : ndarray, shape (n_bins, n_beams), uint8
    cfg : DetectorConfig  (smooth_px, smooth_mode, threshold)
    c0, c1 : int
        Columns searched (default all).

    Returns
    -------
    idx : ndarray (c1 - c0,) int64   bin of the first crossing, -1 if none
    i0, i1 : ndarray (c1 - c0,) float64   smoothed intensity of the bin before and at idx
    """
    img = np.ascontiguousarray(range_major)  # one compiled layout; a no-op for a C frame
    c1 = img.shape[1] if c1 is None else c1
    if not 0 <= c0 < c1 <= img.shape[1] or img.shape[0] < 1:
        raise ValueError(f"columns {c0}..{c1} of an image of shape {img.shape}")
    nbeam = c1 - c0
    kr, kb = _kernels(cfg)
    idx = np.full(nbeam, -1, np.int64)
    i0 = np.zeros(nbeam)
    i1 = np.zeros(nbeam)
    _search(img, c0, c1, kr, kb, float(cfg.threshold), idx, i0, i1)
    return idx, i0, i1


def _warm_search(cfg: DetectorConfig) -> None:
    """Compile, or load from numba's cache, the search (one kernel for every config)."""
    _first_crossings(np.zeros((2, 1), np.uint8), cfg)


def first_returns(frame: SonarFrame, cfg: DetectorConfig) -> np.ndarray:
    """Leading edge of the first return above the threshold in each beam, as (X, Y) points.

    Smoothing (:func:`gaussian_kernel`, separable) of the gated, beam-limited crop of the
    frame and the search for the first bin above the threshold are one compiled pass that
    stops at the farthest first return (:func:`_first_crossings`). The range of a return is
    the linear interpolation of the threshold crossing between the last bin below and the
    first bin above it (sub-bin), converted to Cartesian with the beam's own bearing:
    ``X = r cos b`` (forward), ``Y = r sin b`` (starboard).

    Parameters
    ----------
    frame : SonarFrame
        image (n_bins, n_beams) uint8, bearings (n_beams,) rad.
    cfg : DetectorConfig

    Returns
    -------
    ndarray, shape (N, 2), float32
        One point per beam with a return, m, ordered by beam.
    """
    img = frame.image
    bearings = np.asarray(frame.bearings, dtype=np.float64)
    n_bins, n_beams = img.shape
    centres0 = frame.range_start + 0.5 * frame.bin_m
    k0 = max(0, int(math.ceil((cfg.min_range_m - centres0) / frame.bin_m - 1e-9)))
    k1 = n_bins
    if cfg.max_range_m is not None:
        k1 = min(n_bins, int(math.floor((cfg.max_range_m - centres0) / frame.bin_m + 1e-9)) + 1)
    if cfg.beam_limit_deg is not None:
        sel = np.flatnonzero(np.abs(bearings) <= math.radians(cfg.beam_limit_deg) + 1e-12)
        c0, c1 = (int(sel[0]), int(sel[-1]) + 1) if sel.size else (0, 0)
    else:
        c0, c1 = 0, n_beams
    if k1 - k0 < 1 or c1 - c0 < 1:
        return np.zeros((0, 2), np.float32)
    idx, i0, i1 = _first_crossings(img[k0:k1], cfg, c0, c1)
    rows = np.flatnonzero(idx >= 0)
    idx, i0, i1 = idx[rows], i0[rows], i1[rows]
    thr = cfg.threshold
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(idx > 0, (thr - i0) / (i1 - i0), 1.0)
    frac = np.clip(frac, 0.0, 1.0)
    # crossing between centre of bin (k-1) and centre of bin k: k - 1 + 0.5 + frac
    r = frame.range_start + (k0 + idx - 0.5 + frac) * frame.bin_m
    b = bearings[c0:c1][rows]
    pts = np.empty((r.size, 2), np.float32)
    pts[:, 0] = r * np.cos(b)
    pts[:, 1] = r * np.sin(b)
    return pts


def _normal_to_pose(n: np.ndarray, c: float) -> tuple[float, float]:
    """Line ``n . p = c`` (|n| = 1) -> (x, psi): ``x = |c|``, ``n = (cos psi, -sin psi)``."""
    if c < 0.0:
        n, c = -n, -c
    return float(c), float(math.atan2(-n[1], n[0]))


def tls_line(pts: np.ndarray, w: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """(Weighted) total-least-squares line through points: the normal is the eigenvector of
    the 2x2 (weighted) scatter matrix with the smallest eigenvalue.

    Parameters
    ----------
    pts : ndarray, shape (N, 2), N >= 2, m
    w : ndarray, shape (N,), optional
        Non-negative weights (default all 1).

    Returns
    -------
    n : ndarray, shape (2,)  unit normal
    c : float  offset, m, with ``n . p = c`` on the line
    """
    p = np.asarray(pts, dtype=np.float64)
    if w is None:
        mean = p.mean(axis=0)
        d = p - mean
        dw = d
    else:
        mean = (w @ p) / w.sum()
        d = p - mean
        dw = d * w[:, None]
    sxx, syy, sxy = float(dw[:, 0] @ d[:, 0]), float(dw[:, 1] @ d[:, 1]), float(dw[:, 0] @ d[:, 1])
    # smallest-eigenvalue eigenvector of [[sxx, sxy], [sxy, syy]] in closed form
    theta = 0.5 * math.atan2(2.0 * sxy, sxx - syy)  # direction of the largest spread
    n = np.array([-math.sin(theta), math.cos(theta)])
    return n, float(n @ mean)


@njit(cache=True, nogil=True)
def _tls(p, mask):
    """Total-least-squares line through the points ``p[mask]`` (compiled :func:`tls_line`):
    returns (n_x, n_y, c) with unit normal n and ``n . p = c``."""
    m = 0
    mx = 0.0
    my = 0.0
    for i in range(p.shape[0]):
        if mask[i]:
            m += 1
            mx += p[i, 0]
            my += p[i, 1]
    mx /= m
    my /= m
    sxx = 0.0
    syy = 0.0
    sxy = 0.0
    for i in range(p.shape[0]):
        if mask[i]:
            dx, dy = p[i, 0] - mx, p[i, 1] - my
            sxx += dx * dx
            syy += dy * dy
            sxy += dx * dy
    theta = 0.5 * math.atan2(2.0 * sxy, sxx - syy)  # direction of the largest spread
    nx, ny = -math.sin(theta), math.cos(theta)
    return nx, ny, nx * mx + ny * my


@njit(cache=True, nogil=True)
def _ransac(p, ij, tol):
    """RANSAC on points p (N, 2) float64 with the hypotheses' point pairs ``ij`` (2, iters)
    (compiled; see :func:`fit_ransac`). Returns (n_x, n_y, c, inlier_mask, ok)."""
    N = p.shape[0]
    iters = ij.shape[1]
    p32 = p.astype(np.float32)
    tol32 = np.float32(tol)
    best, best_cost = -1, math.inf
    bx, by, bc = np.float32(0.0), np.float32(0.0), np.float32(0.0)
    for h in range(iters):
        ax, ay = p32[ij[0, h], 0], p32[ij[0, h], 1]
        dx, dy = p32[ij[1, h], 0] - ax, p32[ij[1, h], 1] - ay
        norm = np.float32(math.sqrt(np.float64(dx) * dx + np.float64(dy) * dy))
        if not norm > 1e-6:
            continue
        lx, ly = -dy / norm, dx / norm             # unit normal of the hypothesis
        ch = lx * ax + ly * ay
        count = 0
        for i in range(N):
            count += abs(lx * p32[i, 0] + ly * p32[i, 1] - ch) < tol32
        if count < best:
            continue
        cost = 0.0                                 # ties: the smaller inlier distance sum
        for i in range(N):
            r = abs(lx * p32[i, 0] + ly * p32[i, 1] - ch)
            if r < tol32:
                cost += r
        if count > best or cost < best_cost:
            best, best_cost, bx, by, bc = count, cost, lx, ly, ch
    mask = np.zeros(N, np.bool_)
    if best < 2:
        return 0.0, 0.0, 0.0, mask, False
    for i in range(N):
        mask[i] = abs(bx * p32[i, 0] + by * p32[i, 1] - bc) < tol32
    nx, ny, c = _tls(p, mask)
    for _ in range(2):  # local optimisation: re-select inliers of the refit, refit
        m2 = np.empty(N, np.bool_)
        n2 = 0
        same = True
        for i in range(N):
            m2[i] = abs(p[i, 0] * nx + p[i, 1] * ny - c) < tol
            n2 += m2[i]
            same = same and m2[i] == mask[i]
        if n2 < 2 or same:
            break
        mask = m2
        nx, ny, c = _tls(p, mask)
    return nx, ny, c, mask, True


def fit_ransac(pts: np.ndarray, tol: float, iters: int, rng: np.random.Generator
               ) -> tuple[np.ndarray, float, np.ndarray] | None:
    """RANSAC line fit, compiled: ``iters`` point pairs drawn at once from ``rng``.

    Every hypothesis (the line through a random pair) is scored on the float32
    perpendicular distances of all points; the hypothesis with the most inliers (ties: the
    smallest sum of inlier distances) wins, and its consensus set is refitted by total least
    squares, then the inliers of the refitted line are refitted up to twice more.

    Parameters
    ----------
    pts : ndarray, shape (N, 2), m
    tol : float  inlier tolerance on the perpendicular distance, m
    iters : int  number of hypotheses
    rng : numpy Generator

    Returns
    -------
    (n, c, inlier_mask) with ``n . p = c`` or None when fewer than 2 distinct points.
    """
    p = np.ascontiguousarray(pts, dtype=np.float64)
    N = p.shape[0]
    if N < 2:
        return None
    ij = rng.integers(0, N, size=(2, iters))
    nx, ny, c, mask, ok = _ransac(p, ij, float(tol))
    if not ok:
        return None
    return np.array([nx, ny]), float(c), mask


def fit_lsq(pts: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Ordinary least squares of X on Y over all points: ``X = s Y + d0``.

    Returns the line in normal form (n, c): ``n = (1, -s) / sqrt(1 + s^2)``,
    ``c = d0 / sqrt(1 + s^2)``; None with fewer than 2 points or no spread in Y.
    """
    p = np.asarray(pts, dtype=np.float64)
    if p.shape[0] < 2:
        return None
    X, Y = p[:, 0], p[:, 1]
    ym = Y.mean()
    dy = Y - ym
    syy = float(dy @ dy)
    if syy <= 1e-12:
        return None
    s = float(dy @ (X - X.mean())) / syy
    d0 = float(X.mean()) - s * ym
    h = math.sqrt(1.0 + s * s)
    return np.array([1.0 / h, -s / h]), d0 / h


@njit(cache=True, nogil=True)
def _hough_votes(p, cs, rho_lo, inv_drho, n_rho):
    """Accumulate the votes of points p (N, 2) float32 at the angles of ``cs`` (2, n_psi)
    float32 (rows cos psi, -sin psi) in rho cells ``floor((rho - rho_lo) * inv_drho)`` of
    ``[0, n_rho)``; returns the flat index ``ipsi * n_rho + irho`` of the first peak cell and
    its votes (compiled)."""
    n_psi = cs.shape[1]
    acc = np.zeros(n_psi * n_rho, np.int32)
    for i in range(p.shape[0]):
        x, y = p[i, 0], p[i, 1]
        for k in range(n_psi):
            v = (x * cs[0, k] + y * cs[1, k] - rho_lo) * inv_drho
            if v >= 0.0 and v < n_rho:          # then int() truncates = floor
                acc[k * n_rho + int(v)] += 1
    k = int(np.argmax(acc))
    return k, int(acc[k])


def _hough_table(psis: np.ndarray) -> np.ndarray:
    """(2, n_psi) float32 rows cos psi, -sin psi."""
    return np.stack([np.cos(psis), -np.sin(psis)]).astype(np.float32)


def _hough_pass(p: np.ndarray, psis: np.ndarray, rho_lo: float, rho_hi: float, drho: float,
                cs: np.ndarray | None = None) -> tuple[float, float, int]:
    """One Hough accumulation of points p (N, 2) float32 over angles psis (n_psi,) and rho
    cells of ``drho`` in [rho_lo, rho_hi); returns the peak cell's (psi, rho centre, votes).
    ``cs`` is ``_hough_table(psis)`` when precomputed."""
    if cs is None:
        cs = _hough_table(psis)
    n_rho = max(1, int(math.ceil((rho_hi - rho_lo) / drho)))
    k, votes = _hough_votes(p, cs, np.float32(rho_lo), np.float32(1.0 / drho), n_rho)
    ipsi, irho = divmod(k, n_rho)
    return float(psis[ipsi]), rho_lo + (irho + 0.5) * drho, votes


_HOUGH_COARSE_CS = _hough_table(_HOUGH_COARSE_PSIS)


def fit_hough(pts: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Standard (unweighted) Hough transform in (psi, rho), rho = X cos psi - Y sin psi.

    Two passes over the same points: coarse 2 deg x 10 cm over psi in [-85, 85] deg, then
    fine 0.1 deg x 5 mm over +-2 deg, +-15 cm around the coarse peak. The answer is the
    centre of the fine peak cell (no refit: a plain Hough line does not weigh the noise).
    """
    p = np.asarray(pts, dtype=np.float32)
    if p.shape[0] < 2:
        return None
    r = np.hypot(p[:, 0], p[:, 1])
    psi0, rho0, _ = _hough_pass(p, _HOUGH_COARSE_PSIS, 0.0, float(r.max()) + HOUGH_COARSE_M,
                                HOUGH_COARSE_M, _HOUGH_COARSE_CS)
    psis = psi0 + _HOUGH_FINE_OFFSETS
    psi1, rho1, _ = _hough_pass(p, psis, rho0 - HOUGH_FINE_SPAN_M, rho0 + HOUGH_FINE_SPAN_M,
                                HOUGH_FINE_M)
    return np.array([math.cos(psi1), -math.sin(psi1)]), rho1


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# --------------------------------------------------------------------------------------------
# the detector
# --------------------------------------------------------------------------------------------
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
        _warm_search(self._config)  # compiled (or loaded) now, not on the first frame
        self._last: WallFix | None = None
        self._jumps: list[tuple[float, float]] = []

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
        self._config = new
        return new

    def reset(self) -> None:
        """Forget the last accepted fix (the jump gate then accepts the next credible wall)."""
        self._last = None
        self._jumps = []

    def detect(self, frame: SonarFrame, predicted: tuple[float, float] | None = None
               ) -> WallFix:
        """Detect the wall in one frame.

        Parameters
        ----------
        frame : SonarFrame
            image (n_bins, n_beams) uint8; bearings (n_beams,) rad.
        predicted : (x, psi) or None
            Fused estimate at the frame's capture time, m and rad, for the jump gate; if
            None the last accepted fix is used (no gate before the first one).

        Returns
        -------
        WallFix
            ``accepted`` False with the ``reason`` when there is no credible wall (too few
            points or inliers, low inlier ratio, wall not in front) or the fix jumps
            implausibly from the prediction.
        """
        t0 = time.perf_counter()
        cfg = self._config
        _check_frame(frame)
        pts = first_returns(frame, cfg)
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
        x, psi = poses[method]
        line = lines[method]
        if line is not None:
            dist = np.abs(p64 @ line[0] - line[1])
            mask = dist < cfg.ransac_tol_m
            inl = int(mask.sum())
            rms = float(np.sqrt(np.mean(dist[mask] ** 2))) if inl else math.nan
        else:
            mask = np.zeros(N, bool)
            inl, rms = 0, math.nan
        ratio = inl / N if N else 0.0
        alternatives = {m: poses[m] for m in lines if m != method}

        reason = self._judge(cfg, N, inl, ratio, x, psi, predicted)
        accepted = reason == "ok"
        fix = WallFix(t=float(frame.t), x=x, psi=psi, inliers=inl, inlier_ratio=ratio,
                      rms_m=rms, points=pts, inlier_mask=mask, method=method,
                      accepted=accepted, reason=reason, alternatives=alternatives,
                      compute_ms=(time.perf_counter() - t0) * 1e3)
        if accepted:
            self._last = fix
        return fix

    def _judge(self, cfg: DetectorConfig, N: int, inl: int, ratio: float, x: float,
               psi: float, predicted: tuple[float, float] | None) -> str:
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
        ref = predicted
        if ref is None and self._last is not None:
            ref = (self._last.x, self._last.psi)
        if ref is None or not (math.isfinite(ref[0]) and math.isfinite(ref[1])):
            self._jumps = []
            return "ok"
        dx = abs(x - float(ref[0]))
        dpsi = abs(_wrap(psi - float(ref[1])))
        lim_psi = math.radians(cfg.max_jump_psi_deg)
        if dx <= cfg.max_jump_x_m and dpsi <= lim_psi:
            self._jumps = []
            return "ok"
        # implausible jump: accept only if the last few rejected fixes agree with this one
        if self._jumps:
            px, ppsi = self._jumps[-1]
            if abs(x - px) > cfg.max_jump_x_m or abs(_wrap(psi - ppsi)) > lim_psi:
                self._jumps = []
        self._jumps.append((x, psi))
        if cfg.reacquire_frames and len(self._jumps) > cfg.reacquire_frames:
            self._jumps = []
            return "ok"
        if dx > cfg.max_jump_x_m:
            return f"jump {dx:.2f} m > {cfg.max_jump_x_m:.2f} m"
        return f"jump {math.degrees(dpsi):.1f} deg > {cfg.max_jump_psi_deg:.1f} deg"
