"""The sonar renderer's readable numpy references (tests only): each is what a compiled
kernel of sim/sonar computes, written plainly, and a test compares the two
(tests/test_sonar_render.py). They live here, beside the tests, not in sim/sonar, which keeps
one form of each step: the one that runs.

* :func:`hits_numpy`: sim.sonar.geometry.hits (``_hits_nb``);
* :func:`deposits_numpy`: sim.sonar.geometry.deposits (``_deposits_nb``);
* :func:`pooled_image_numpy`: the frame sim.sonar.renderer._pooled_image_nb composes and
  quantises (by the renderer's ``_pooled_extra``, which its blurred path also runs).
"""
from __future__ import annotations

import math

import numpy as np

from sim.sonar.config import SonarConfig
from sim.sonar.quantise import _fused_quantise_nb
from sim.world import World


def hits_numpy(p: np.ndarray, d: np.ndarray, dd: np.ndarray, world: World, cfg: SonarConfig,
               de: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest hit of every ray (ray/plane and ray/cylinder intersections), numpy.

    The readable reference for ``sim.sonar.geometry._hits_nb`` (what ``hits`` runs).

    Parameters
    ----------
    p : ndarray (3,)
        Sonar position, NED, m.
    d : ndarray (3, n_rays)
        Unit ray directions, NED.
    dd : ndarray (3, n_rays)
        Derivative of the directions with respect to elevation, NED, per rad.
    world : World
    cfg : SonarConfig
        floor_reflectivity, surface_reflectivity, cos_exponent.
    de : float
        Elevation step between the rays of a beam, rad.

    Returns
    -------
    t_hit : ndarray (n_rays,)
        Range of the nearest hit, m (inf for none). For a plane with unit normal ``n``
        (into the surface) at distance ``D``: ``t = D / (n . d)``.
    strength : ndarray (n_rays,)
        reflectivity * cos(incidence)**n of that hit, cos(incidence) = n . d.
    span : ndarray (n_rays,)
        Range extent of the elevation slice the ray stands for,
        ``|dt/de| de = t |n . dd| / (n . d) de``, m.
    """
    n = d.shape[1]
    t_best = np.full(n, np.inf)
    cos_best = np.zeros(n)
    nde_best = np.zeros(n)
    refl_best = np.zeros(n)
    floor = float(world.floor_depth)

    def keep(t: np.ndarray, cos: np.ndarray, nde: np.ndarray, refl: float) -> None:
        nearer = t < t_best
        np.copyto(t_best, t, where=nearer)
        np.copyto(cos_best, cos, where=nearer)
        np.copyto(nde_best, nde, where=nearer)
        np.copyto(refl_best, refl, where=nearer)

    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for wall in world.walls:
            dist = wall.distance(p[:2])
            if dist <= 0.0:
                continue  # behind the face: walls are seen from the water side only
            nx, ny = wall.n
            den = nx * d[0] + ny * d[1]
            t = np.where(den > 1e-9, dist / den, np.inf)
            qz = p[2] + t * d[2]
            ok = (qz >= 0.0) & (qz <= floor)
            if not math.isinf(wall.half_length):
                ax, ay = wall.along
                s = (ax * (p[0] - wall.point[0]) + ay * (p[1] - wall.point[1])
                     + t * (ax * d[0] + ay * d[1]))
                ok &= np.abs(s) <= wall.half_length
            keep(np.where(ok, t, np.inf), den, nx * dd[0] + ny * dd[1], wall.reflectivity)
        for post in getattr(world, "posts", ()):
            ox, oy = p[0] - post.point[0], p[1] - post.point[1]
            c = ox * ox + oy * oy - post.radius ** 2
            if c <= 0.0:
                continue  # inside the post
            a = d[0] ** 2 + d[1] ** 2
            bq = 2.0 * (d[0] * ox + d[1] * oy)
            disc = bq * bq - 4.0 * a * c
            t = np.where((disc >= 0.0) & (a > 1e-12), (-bq - np.sqrt(disc)) / (2.0 * a), np.inf)
            t = np.where(t > 0.0, t, np.inf)
            qx, qy, qz = ox + t * d[0], oy + t * d[1], p[2] + t * d[2]
            ok = (qz >= 0.0) & (qz <= floor) & np.isfinite(t)
            nx, ny = -qx / post.radius, -qy / post.radius   # normal into the post
            den = np.where(ok, nx * d[0] + ny * d[1], 0.0)
            nde = np.where(ok, nx * dd[0] + ny * dd[1], 0.0)
            keep(np.where(ok, t, np.inf), np.abs(den), nde, post.reflectivity)
        if p[2] < floor:
            t = np.where(d[2] > 1e-9, (floor - p[2]) / d[2], np.inf)
            keep(t, d[2], dd[2], cfg.floor_reflectivity)
        if p[2] > 0.0:
            t = np.where(d[2] < -1e-9, -p[2] / d[2], np.inf)
            keep(t, -d[2], -dd[2], cfg.surface_reflectivity)
        span = np.where(np.isfinite(t_best),
                        t_best * np.abs(nde_best) / np.maximum(cos_best, 1e-9) * de, 0.0)
    if cfg.cos_exponent == 1.0:
        strength = refl_best * cos_best
    else:
        strength = refl_best * cos_best ** cfg.cos_exponent
    return t_best, strength, span


def deposits_numpy(t_hit: np.ndarray, strength: np.ndarray, span: np.ndarray,
                   ray_weight: np.ndarray, ray_beam: np.ndarray, range_start: float,
                   bin_m: float, nr: int, nb: int, max_splat: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Flat pixel indices and intensities of every ray's echo (before speckle), numpy.

    The readable reference for ``sim.sonar.geometry._deposits_nb`` (what ``deposits`` runs).

    A ray's echo is spread uniformly over its slice's range span (sub-sampled, at most
    ``max_splat`` points) and each point's one-bin pulse ``[r, r + bin_m]`` is shared
    between the two bins it overlaps.

    Parameters
    ----------
    t_hit, strength, span : ndarray (n_rays,)
        What :func:`hits_numpy` returns.
    ray_weight : ndarray (n_rays,)
        Elevation-pattern weight of each ray (over the rays of a beam, times the gain).
    ray_beam : ndarray (n_rays,) int
        Beam of each ray.
    range_start, bin_m : float
        Near edge of bin 0 and the bin size, m.
    nr, nb : int
        Bins and beams of the image.
    max_splat : int
        Sub-samples per ray at most.

    Returns
    -------
    idx : ndarray (m,) int64
        Flat index ``bin * n_beams + beam`` (duplicates allowed).
    val : ndarray (m,) float32
        Intensity to add at each index.
    """
    f = (t_hit - range_start) / bin_m            # hit position, bins
    ok = np.isfinite(f) & (f > -1.0) & (f < nr)
    amp = strength[ok] * ray_weight[ok]
    beam = ray_beam[ok]
    f = f[ok]
    sb = span[ok] / bin_m                               # span, bins
    m = np.clip(np.ceil(sb), 1, max_splat).astype(np.int64)
    if m.size and m.max() > 1:
        rep = np.repeat(np.arange(m.size), m)
        first = np.cumsum(m) - m
        i = np.arange(rep.size) - first[rep]
        mm = m[rep]
        f = f[rep] + sb[rep] * ((i + 0.5) / mm - 0.5)
        amp = amp[rep] / mm
        beam = beam[rep]
    k = np.floor(f).astype(np.int64)
    frac = f - k
    idx = np.concatenate([k * nb + beam, (k + 1) * nb + beam])
    val = np.concatenate([amp * (1.0 - frac), amp * frac])
    keep = (idx >= 0) & (idx < nr * nb)
    return idx[keep], val[keep].astype(np.float32)


def renderer_hits_numpy(r, p: np.ndarray, d: np.ndarray, dd: np.ndarray, world: World
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`hits_numpy` with the renderer ``r``'s config and elevation step."""
    return hits_numpy(p, d, dd, world, r.config, r._de)


def renderer_deposits_numpy(r, t_hit: np.ndarray, strength: np.ndarray, span: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`deposits_numpy` with the renderer ``r``'s rays and image."""
    cfg = r.config
    return deposits_numpy(t_hit, strength, span, r._ray_weight, r._ray_beam, cfg.range_start,
                          cfg.bin_m, r.n_bins, r.n_beams, r._MAX_SPLAT)


def pooled_image_numpy(r, off: int, fresh: np.ndarray, idx: np.ndarray, val: np.ndarray,
                       fish: list) -> np.ndarray:
    """The 8-bit image ``sim.sonar.renderer._pooled_image_nb`` makes for the renderer ``r``,
    by its numpy ``_pooled_extra`` and ``sim.sonar.quantise._fused_quantise_nb``; the
    renderer's scratch buffers are left zero, as the compiled pass leaves them."""
    nr, nb = r.n_bins, r.n_beams
    speck2 = r._pooled_extra(off, fresh, idx, val, fish, r._sidelobes(idx, val))
    image = np.empty((nr, nb), np.uint8)
    _fused_quantise_nb(r._col, speck2, r._extra, r._flag, r._lut,
                       r.config.beam_overlap and nb >= 3, image)
    r._extra[r._flag] = 0.0
    r._flag[:] = False
    return image


def pooled_image_compiled(r, off: int, fresh: np.ndarray, idx: np.ndarray, val: np.ndarray,
                          fish: list, out: np.ndarray) -> None:
    """The same frame by the compiled pass itself, ``sim.sonar.renderer._pooled_image_nb``, on
    the renderer ``r``'s own arrays (its fish as boxes and patches, overlap on), into ``out``."""
    from sim.sonar.renderer import _pooled_image_nb
    boxes, patches = r._fish_arrays(fish)
    _pooled_image_nb(r._col, r._static_flat, r._pool, off, fresh, r._body_idx, r._body_val,
                     idx, val, boxes, patches, r.config.sidelobe_level, r._sig, r._seen,
                     r._extra, r._flag, r._lut, True, out)
