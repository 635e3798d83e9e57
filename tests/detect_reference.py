"""The wall detector's readable numpy references (tests only): each is what a compiled
kernel of core/detect computes, written plainly, and a test compares the two bit for bit
(tests/test_detect.py). They live here, not in core/, which keeps one form of each step:
the one that runs.

* :func:`first_crossings_numpy` (and :func:`smooth_numpy`): core.detect.search._first_crossings
  (the compiled ``_search``);
* :func:`points_numpy`: core.detect.search._points;
* :func:`beam_ranges_numpy`: core.detect.extent.beam_ranges (``_beam_ranges_nb``);
* :func:`ends_seen_numpy`: core.detect.extent.ends_seen (``_ends_seen_nb``).
"""
from __future__ import annotations

import math

import numpy as np

from core.detect.config import DetectorConfig
from core.detect.extent import END_BEAMS, END_MARGIN_M, END_MAX_INCIDENCE_DEG, ON_LINE_TOLS, along_axis
from core.detect.search import _kernels


def smooth_numpy(img: np.ndarray, kr: np.ndarray, kb: np.ndarray) -> np.ndarray:
    """Separable smoothing of a whole image, float32, replicated border: across beams with
    ``kb``, then along range with ``kr`` (each a symmetric odd kernel, a pair of taps at a
    time, as :func:`core.detect.search._search` adds them).

    Parameters
    ----------
    img : ndarray, shape (n_bins, n_beams), uint8
    kr, kb : ndarray, shape (k,), float32

    Returns
    -------
    ndarray, shape (n_bins, n_beams), float32
    """
    n, m = img.shape
    HB, HR = kb.size // 2, kr.size // 2
    p = np.pad(img.astype(np.float32), ((0, 0), (HB, HB)), mode="edge")
    across = kb[HB] * p[:, HB:HB + m]
    for t in range(1, HB + 1):
        across += kb[HB + t] * (p[:, HB - t:HB - t + m] + p[:, HB + t:HB + t + m])
    q = np.pad(across, ((HR, HR), (0, 0)), mode="edge")
    out = kr[HR] * q[HR:HR + n]
    for t in range(1, HR + 1):
        out += kr[HR + t] * (q[HR - t:HR - t + n] + q[HR + t:HR + t + n])
    return out


def first_crossings_numpy(range_major: np.ndarray, cfg: DetectorConfig, c0: int = 0,
                           c1: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The readable reference for :func:`core.detect.search._first_crossings` (what runs is
    the compiled :func:`core.detect.search._search`): same arguments, same results.

    Smooth the whole crop (:func:`smooth_numpy`), then in each beam take the first bin
    ``k >= 1`` above the threshold whose bin before is at or below it: a beam that starts
    above the threshold (ring-down, the vehicle's own structure) counts a return only after
    it has dropped below once.

    Returns
    -------
    idx : ndarray (c1 - c0,) int64   bin of the first crossing, -1 if none
    i0, i1 : ndarray (c1 - c0,) float64   smoothed intensity of the bin before and at idx
    """
    img = np.asarray(range_major)
    c1 = img.shape[1] if c1 is None else c1
    if not 0 <= c0 < c1 <= img.shape[1] or img.shape[0] < 1:
        raise ValueError(f"columns {c0}..{c1} of an image of shape {img.shape}")
    kr, kb = _kernels(cfg)
    s = smooth_numpy(img[:, c0:c1], kr, kb).astype(np.float64)
    above = s > float(cfg.threshold)
    crossing = above[1:] & ~above[:-1]              # (n_bins - 1, n_beams): bin k + 1 crosses
    found = crossing.any(axis=0)
    k = np.where(found, crossing.argmax(axis=0) + 1, -1).astype(np.int64)
    beams = np.arange(s.shape[1])
    i0 = np.where(found, s[np.maximum(k - 1, 0), beams], 0.0)
    i1 = np.where(found, s[np.maximum(k, 0), beams], 0.0)
    return k, i0, i1


def points_numpy(idx: np.ndarray, i0: np.ndarray, i1: np.ndarray, cos_b: np.ndarray,
                  sin_b: np.ndarray, thr: float, k0: int, range_start: float, bin_m: float
                  ) -> np.ndarray:
    """The readable reference of :func:`core.detect.search._points` (same arguments, same
    points)."""
    rows = np.flatnonzero(idx >= 0)
    idx, i0, i1 = idx[rows], i0[rows], i1[rows]
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(idx > 0, (thr - i0) / (i1 - i0), 1.0)
    frac = np.clip(frac, 0.0, 1.0)
    # crossing between centre of bin (k-1) and centre of bin k: k - 1 + 0.5 + frac
    r = range_start + (k0 + idx - 0.5 + frac) * bin_m
    pts = np.empty((r.size, 2), np.float32)
    pts[:, 0] = r * cos_b[rows]
    pts[:, 1] = r * sin_b[rows]
    return pts


def beam_ranges_numpy(points: np.ndarray, bearings: np.ndarray,
                       elsewhere: np.ndarray | None = None) -> np.ndarray:
    """The readable reference of :func:`core.detect.extent.beam_ranges` (what runs is
    :func:`core.detect.extent._beam_ranges_nb`)."""
    out = np.full(bearings.shape[0], math.nan)
    if points.shape[0] == 0 or bearings.shape[0] == 0:
        return out
    pb = np.arctan2(points[:, 1], points[:, 0])
    last = bearings.shape[0] - 1
    k = np.clip(np.searchsorted(bearings, pb), 0, last)
    k0 = np.maximum(k - 1, 0)
    idx = np.where(np.abs(bearings[k] - pb) < np.abs(bearings[k0] - pb), k, k0)
    r = np.hypot(points[:, 0], points[:, 1])
    if elsewhere is not None:
        r = np.where(elsewhere, -math.inf, r)
    out[idx] = r
    return out


def ends_seen_numpy(n: np.ndarray, c: float, extent: tuple[float, float], ranges: np.ndarray,
                     bearings: np.ndarray, r_min: float, r_max: float, tol: float,
                     n_beams: int = END_BEAMS, origins: np.ndarray | None = None
                     ) -> tuple[bool, bool]:
    """The readable reference of :func:`core.detect.extent.ends_seen` (same arguments, same
    result)."""
    if not (math.isfinite(extent[0]) and math.isfinite(extent[1])):
        return False, False
    a = along_axis(n)
    d = np.stack([np.cos(bearings), np.sin(bearings)], axis=1)
    nd = d @ n
    c_o = c if origins is None else c - origins @ n        # the line seen from each ray's start
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = np.where(nd > 1e-3, c_o / nd, math.inf)
    s_hit = rho * (d @ a) if origins is None else origins @ a + rho * (d @ a)
    usable = (rho >= r_min) & (rho <= r_max) & (nd >= math.cos(math.radians(END_MAX_INCIDENCE_DEG)))
    off = ~(np.abs(ranges - rho) <= ON_LINE_TOLS * tol)   # NaN range (absent) counts as off
    seen = []
    for side, lim in ((-1, extent[0]), (1, extent[1])):
        past = usable & (side * (s_hit - lim) > END_MARGIN_M)
        idx = np.flatnonzero(past)
        if idx.size < n_beams:
            seen.append(False)
            continue
        nearest = idx[np.argsort(side * s_hit[idx])][:n_beams]
        seen.append(bool(off[nearest].all()))
    return seen[0], seen[1]
