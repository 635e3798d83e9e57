"""Speckle (docs/VEHICLE.md §6, step 5): unit-mean multiplicative noise of a fully developed
diffuse echo."""
from __future__ import annotations

import numpy as np


def speckle(rng: np.random.Generator, looks: int, n: int | tuple[int, ...]) -> np.ndarray:
    """Unit-mean speckle: Exp(1) for 1 look, Gamma(L, 1/L) for L looks, float32."""
    L = looks
    if L == 1:
        return rng.standard_exponential(n, dtype=np.float32)
    g = rng.standard_gamma(L, n, dtype=np.float32)
    g *= np.float32(1.0 / L)
    return g
