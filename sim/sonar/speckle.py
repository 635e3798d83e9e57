"""Speckle (docs/VEHICLE.md §6, step 5): unit-mean multiplicative noise of a fully developed
diffuse echo, correlated between neighbouring range bins.

A transmit pulse somewhat longer than a range bin makes each bin's echo share scatterers
with the bin before it, so the real Oculus ping's neighbouring bins correlate (0.26 in the
8-bit image of its far field) while independent draws would not. Modelled as a two-tap
moving average along range of independent unit-mean draws e:

    s[k] = (1 - m) e[k] + m e[k - 1]

which keeps the unit mean and gives the intensity a lag-1 range correlation
m (1 - m) / ((1 - m)^2 + m^2) (0.25 at the default m = :data:`RANGE_MIX`; the log 8-bit
image, beam overlap and background added, then reads 0.26 like the real ping, see
``tests/test_sonar_render.py``).
"""
from __future__ import annotations

import numpy as np

#: Default weight m of the previous range bin's draw (SonarConfig.speckle_range_mix),
#: calibrated on the real ping's 8-bit neighbouring-bin correlation.
RANGE_MIX = 0.21


def speckle(rng: np.random.Generator, looks: int, n: int | tuple[int, ...],
            range_mix: float = 0.0, stride: int | None = None) -> np.ndarray:
    """Unit-mean speckle: Exp(1) for 1 look, Gamma(L, 1/L) for L looks, float32.

    Parameters
    ----------
    rng : numpy Generator
    looks : int
        1: exponential; L > 1: Gamma(L, 1/L).
    n : int or tuple of int
        Shape of the result; a tuple is (n_bins, n_beams), range-major.
    range_mix : float
        Weight m in [0, 1) of the previous range bin's draw (module docstring); 0: every bin
        independent.
    stride : int or None
        Elements from one range bin to the next in the flattened result (n_beams for a
        range-major image or a flat pool of them; a tuple ``n`` implies its last axis).
        None with an int ``n``: no range structure, ``range_mix`` is ignored.

    Returns
    -------
    ndarray, shape n, float32
        Draws: ``prod(n) + stride`` values when correlated, ``prod(n)`` otherwise.
    """
    shape = (n,) if isinstance(n, (int, np.integer)) else tuple(n)
    if stride is None and len(shape) > 1:
        stride = shape[-1]
    if not (range_mix > 0.0 and stride):
        return _draw(rng, looks, shape)
    size = int(np.prod(shape))
    e = _draw(rng, looks, size + int(stride))
    s = e[stride:] * np.float32(1.0 - range_mix)
    s += np.float32(range_mix) * e[:-stride]
    return s.reshape(shape)


def _draw(rng: np.random.Generator, looks: int, shape) -> np.ndarray:
    if looks == 1:
        return rng.standard_exponential(shape, dtype=np.float32)
    g = rng.standard_gamma(looks, shape, dtype=np.float32)
    g *= np.float32(1.0 / looks)
    return g
