"""First-return search (paper II-B-1): smoothing, threshold and the first bin above it in
each beam, as (X, Y) points in the sonar frame {s} (X forward, Y starboard).

:func:`_search` is the compiled streaming kernel that runs; its readable numpy reference is
tests/detect_reference.py's ``first_crossings_numpy`` (a test compares the two).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from core.detect.config import DetectorConfig
from core.detect.extent import beam_directions
from core.messages import SonarFrame


def gaussian_kernel(k: int) -> np.ndarray:
    """1-D Gaussian smoothing kernel of odd size k, shape (k,) float32, summing to 1, with
    OpenCV's default sigma for that size, ``0.3 ((k - 1) / 2 - 1) + 0.8`` (1.4 px for 7).

    Applied along range and across beams it is the paper's k x k Gaussian (separable).
    """
    g = _GAUSS.get(k)
    if g is None:
        import cv2  # here, not at import: a run without image frames never loads OpenCV
        g = _GAUSS.setdefault(k, cv2.getGaussianKernel(k, 0).astype(np.float32).ravel())
    return g


_GAUSS: dict[int, np.ndarray] = {}
_ONE_TAP = np.ones(1, np.float32)


@njit(cache=True, nogil=True, fastmath=True, boundscheck=False)
def _search(img, c0, c1, kr, kb, thr, idx, i0, i1):
    """Smooth and search beams ``c0..c1`` of a range-major image, a row at a time (see
    :func:`_first_crossings`); results into ``idx``, ``i0``, ``i1`` (one per beam).

    Loops run over 1-D slices indexed from 0, so that LLVM vectorises them across beams; the
    kernels are symmetric (a Gaussian), so each pass adds a pair of taps. The readable
    reference, with the same results, is tests/detect_reference.py's ``first_crossings_numpy``.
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
    counts a return after it has dropped below the threshold once. What it computes is
    written plainly in tests/detect_reference.py (``first_crossings_numpy``; a test compares
    the two).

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
    """Compile, or load from numba's cache, the search (one kernel for every config) and
    its points (:meth:`core.detect.detector.WallDetector.warm`), with the types
    :func:`first_returns` passes: the beams' cosines and sines are columns of
    :func:`beam_directions`' (n_beams, 2) array, strided (numba's layout 'A'; a one-beam
    slice would be contiguous, 'C', a second specialization that no frame of two or more
    beams calls)."""
    d = beam_directions(np.zeros(2))
    kr, kb = _kernels(cfg)
    _returns(np.zeros((2, 2), np.uint8), 0, 2, kr, kb, 1.0, d[:, 0], d[:, 1], 0, 0.0, 1.0)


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
    d = beam_directions(bearings)[c0:c1]
    kr, kb = _kernels(cfg)
    return _returns(np.ascontiguousarray(img[k0:k1]), c0, c1, kr, kb, float(cfg.threshold),
                    d[:, 0], d[:, 1], k0, float(frame.range_start), float(frame.bin_m))


@njit(cache=True, nogil=True)
def _returns(img, c0, c1, kr, kb, thr, cos_b, sin_b, k0, range_start, bin_m
             ):  # pragma: no cover - compiled
    """:func:`first_returns`' one compiled call: the search of beams ``c0..c1`` of the gated
    crop ``img`` (:func:`_search`, as :func:`_first_crossings` calls it) and the points of
    its crossings (:func:`_points`). Returns (N, 2) float32."""
    m = c1 - c0
    idx = np.full(m, -1, np.int64)
    i0 = np.zeros(m)
    i1 = np.zeros(m)
    _search(img, c0, c1, kr, kb, thr, idx, i0, i1)
    return _points(idx, i0, i1, cos_b, sin_b, thr, k0, range_start, bin_m)


@njit(cache=True, nogil=True)
def _points(idx, i0, i1, cos_b, sin_b, thr, k0, range_start, bin_m):  # pragma: no cover - compiled
    """The (X, Y) points of :func:`first_returns` from the search's crossings (compiled):
    for each beam with one (``idx >= 0``, bins counted from ``k0``), the threshold
    ``thr`` crossed at the fraction ``(thr - i0) / (i1 - i0)`` of the way from the centre
    of bin ``idx - 1`` to that of ``idx`` (1 at the gate's first bin; clipped to [0, 1]),
    the range ``r = range_start + (k0 + idx - 0.5 + frac) bin_m`` and
    ``X = r cos b``, ``Y = r sin b``: float64 arithmetic in the order numpy's arrays did it,
    rounded to float32 at the end (tests/detect_reference.py's ``points_numpy`` is the
    readable reference; a test compares the two).

    idx (n,) int64; i0, i1 (n,) float64; cos_b, sin_b (n,) float64. Returns (N, 2) float32.
    """
    n = 0
    for j in range(idx.shape[0]):
        if idx[j] >= 0:
            n += 1
    pts = np.empty((n, 2), np.float32)
    c = 0
    for j in range(idx.shape[0]):
        k = idx[j]
        if k < 0:
            continue
        frac = (thr - i0[j]) / (i1[j] - i0[j]) if k > 0 else 1.0
        if frac < 0.0:
            frac = 0.0
        elif frac > 1.0:
            frac = 1.0
        r = range_start + (np.float64(k0 + k) - 0.5 + frac) * bin_m
        pts[c, 0] = r * cos_b[j]
        pts[c, 1] = r * sin_b[j]
        c += 1
    return pts

