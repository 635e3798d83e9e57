"""Beam overlap and log 8-bit quantisation (docs/VEHICLE.md §6, step 7), one compiled pass."""
from __future__ import annotations

import functools

import numpy as np
from numba import njit


@functools.lru_cache(maxsize=8)
def _log_lut(db_min: float, db_max: float) -> np.ndarray:
    """8-bit level of every float32 by its top 17 bits (sign, exponent, 8 mantissa bits).

    level = round(255 (10 log10 I - db_min) / (db_max - db_min)), clipped to 0..255, taken
    at the centre of each cell (relative width 2^-8, 0.017 dB: within one level of the
    exact value). Zero, negative and NaN map to 0, +inf to 255.

    Returns
    -------
    ndarray, shape (131072,), uint8
    """
    i = np.arange(1 << 17, dtype=np.uint32)
    with np.errstate(all="ignore"):     # the NaN cells
        v = ((i << np.uint32(15)) | np.uint32(1 << 14)).view(np.float32).astype(np.float64)
        lvl = 255.0 * (10.0 * np.log10(v) - db_min) / (db_max - db_min)
    lvl = np.where(np.isnan(lvl), 0.0, lvl)             # NaN and negative values
    lut = np.clip(np.rint(lvl), 0.0, 255.0).astype(np.uint8)
    lut[i >> np.uint32(16) == 1] = 0                       # sign bit set
    lut.flags.writeable = False
    return lut


@njit(cache=True, nogil=True)
def _fused_quantise_nb(col, speck, extra, flag, lut, overlap, out):  # pragma: no cover - compiled
    """Speckled intensity ``col[k] * speck[k, b] (+ extra[k, b] where flag[k])``, then the
    [1, 2, 1] / 4 beam overlap and log 8-bit quantisation, in one pass.

    col (n_bins,) float32; speck, extra (n_bins, n_beams) float32; flag (n_bins,) bool;
    out (n_bins, n_beams) uint8.
    """
    n_r, n_b = speck.shape
    src = np.empty(n_b, np.float32)
    row = np.empty(n_b, np.float32)
    bits = row.view(np.uint32)
    q, h = np.float32(0.25), np.float32(0.5)
    for k in range(n_r):
        c = col[k]
        sp = speck[k]
        if flag[k]:
            ex = extra[k]
            for b in range(n_b):
                src[b] = c * sp[b] + ex[b]
        else:
            for b in range(n_b):
                src[b] = c * sp[b]
        if overlap:
            row[0] = np.float32(0.75) * src[0] + q * src[1]
            for b in range(1, n_b - 1):
                row[b] = q * (src[b - 1] + src[b + 1]) + h * src[b]
            row[n_b - 1] = q * src[n_b - 2] + np.float32(0.75) * src[n_b - 1]
        else:
            for b in range(n_b):
                row[b] = src[b]
        o = out[k]
        for b in range(n_b):
            o[b] = lut[bits[b] >> 15]


@njit(cache=True, nogil=True)
def _overlap_quantise_nb(inten, lut, overlap, out):  # pragma: no cover - compiled
    """[1, 2, 1] / 4 beam overlap (edges reflected) and log 8-bit quantisation, one pass.

    inten (n_bins, n_beams) float32 C-contiguous, lut from :func:`_log_lut`,
    out (n_bins, n_beams) uint8.
    """
    n_r, n_b = inten.shape
    row = np.empty(n_b, np.float32)
    bits = row.view(np.uint32)
    q, h = np.float32(0.25), np.float32(0.5)
    for k in range(n_r):
        src = inten[k]
        if overlap:
            row[0] = np.float32(0.75) * src[0] + q * src[1]
            for b in range(1, n_b - 1):
                row[b] = q * (src[b - 1] + src[b + 1]) + h * src[b]
            row[n_b - 1] = q * src[n_b - 2] + np.float32(0.75) * src[n_b - 1]
        else:
            for b in range(n_b):
                row[b] = src[b]
        o = out[k]
        for b in range(n_b):
            o[b] = lut[bits[b] >> 15]


_BEAM_KERNEL = np.array([0.25, 0.5, 0.25], np.float32)
_ONE = np.array([1.0], np.float32)
