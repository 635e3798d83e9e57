"""Sonar geometry (docs/VEHICLE.md §6, steps 1-2): the beams' elevation pattern, every ray's
nearest hit on walls, posts, floor and surface, and the echo deposits per (bin, beam).

Each compiled kernel (``*_nb``) has its readable numpy reference in tests/sonar_reference.py
(``hits_numpy``, ``deposits_numpy``); a test compares them.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from sim.sonar.config import SonarConfig
from sim.world import World


def _elevation_pattern(e: np.ndarray, bw: float) -> np.ndarray:
    """sinc^2 elevation pattern, -3 dB at +-bw/2 (docs/VEHICLE.md §6); e and bw in rad."""
    x = 0.884 * math.pi * np.sin(e) / bw
    return np.sinc(x / math.pi) ** 2  # np.sinc(y) = sin(pi y)/(pi y)


def hit_tables(p: np.ndarray, world: World) -> tuple[np.ndarray, np.ndarray]:
    """The walls and posts a head at ``p`` can see, as :func:`_hits_nb` reads them.

    Returns
    -------
    walls : ndarray (n_w, 8)
        nx, ny, distance, ax, ay, s0 (the head's along-wall coordinate), half length,
        reflectivity of every wall the head is in front of (walls are seen from the water
        side only).
    posts : ndarray (n_p, 4)
        ox, oy (head - axis), radius, reflectivity of every post the head is not inside.
    """
    walls = []
    for w in world.walls:
        dist = w.distance(p[:2])
        if dist <= 0.0:
            continue  # behind the face: walls are seen from the water side only
        nx, ny = w.n
        ax, ay = w.along
        s0 = ax * (p[0] - w.point[0]) + ay * (p[1] - w.point[1])
        walls.append((nx, ny, dist, ax, ay, s0, w.half_length, w.reflectivity))
    posts = []
    for post in getattr(world, "posts", ()):
        ox, oy = p[0] - post.point[0], p[1] - post.point[1]
        if ox * ox + oy * oy - post.radius ** 2 > 0.0:   # not inside the post
            posts.append((ox, oy, post.radius, post.reflectivity))
    return (np.array(walls, dtype=np.float64).reshape(-1, 8),
            np.array(posts, dtype=np.float64).reshape(-1, 4))


def hits(p: np.ndarray, d: np.ndarray, dd: np.ndarray, world: World, cfg: SonarConfig,
         de: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest hit of every ray (ray/plane and ray/cylinder intersections), compiled
    (:func:`_hits_nb`; its numpy reference is tests/sonar_reference.py's ``hits_numpy``, whose
    docstring gives the equations)."""
    walls, posts = hit_tables(p, world)
    n = d.shape[1]
    t_hit, strength, span = np.empty(n), np.empty(n), np.empty(n)
    _hits_nb(np.ascontiguousarray(p, dtype=np.float64), np.ascontiguousarray(d), np.ascontiguousarray(dd),
             walls, posts, float(world.floor_depth),
             float(cfg.floor_reflectivity), float(cfg.surface_reflectivity),
             float(cfg.cos_exponent), float(de), t_hit, strength, span)
    return t_hit, strength, span


def deposits(t_hit: np.ndarray, strength: np.ndarray, span: np.ndarray, ray_weight: np.ndarray,
             ray_beam: np.ndarray, range_start: float, bin_m: float, nr: int, nb: int,
             max_splat: int) -> tuple[np.ndarray, np.ndarray]:
    """Echo deposits: flat pixel indices (int64) and intensities (float32) of every ray's
    echo, spread over its range span and shared between the two bins each point overlaps
    (compiled, :func:`_deposits_nb`; the numpy reference is tests/sonar_reference.py's
    ``deposits_numpy``)."""
    return _deposits_nb(t_hit, strength, span, ray_weight, ray_beam, float(range_start),
                        float(bin_m), nr, nb, max_splat)


@njit(cache=True, nogil=True)
def _hits_nb(p, d, dd, walls, posts, floor, floor_refl, surf_refl, cos_n, de,
             t_out, s_out, span_out):  # pragma: no cover - compiled
    """Compiled :func:`hits` (tests/sonar_reference.py's ``hits_numpy`` is its reference).

    walls (n_w, 8): nx, ny, dist, ax, ay, s0 (along-wall coordinate of the head), half
    length, reflectivity; posts (n_p, 4): ox, oy (head - axis), radius, reflectivity.
    Outputs (n_rays,): range of the nearest hit (inf for none), strength, span.
    """
    n = d.shape[1]
    pz = p[2]
    for i in range(n):
        dx, dy, dz = d[0, i], d[1, i], d[2, i]
        ex, ey, ez = dd[0, i], dd[1, i], dd[2, i]
        t_best = np.inf
        cos_b = 0.0
        nde_b = 0.0
        refl_b = 0.0
        for j in range(walls.shape[0]):
            nx, ny = walls[j, 0], walls[j, 1]
            den = nx * dx + ny * dy
            if den <= 1e-9:
                continue
            t = walls[j, 2] / den
            qz = pz + t * dz
            if qz < 0.0 or qz > floor:
                continue
            hl = walls[j, 6]
            if hl < np.inf and abs(walls[j, 5] + t * (walls[j, 3] * dx + walls[j, 4] * dy)) > hl:
                continue
            if t < t_best:
                t_best, cos_b, nde_b, refl_b = t, den, nx * ex + ny * ey, walls[j, 7]
        a = dx * dx + dy * dy
        for j in range(posts.shape[0]):
            if a <= 1e-12:
                break
            ox, oy, rad = posts[j, 0], posts[j, 1], posts[j, 2]
            bq = 2.0 * (dx * ox + dy * oy)
            c = ox * ox + oy * oy - rad * rad
            disc = bq * bq - 4.0 * a * c
            if disc < 0.0:
                continue
            t = (-bq - np.sqrt(disc)) / (2.0 * a)
            if t <= 0.0:
                continue
            qz = pz + t * dz
            if qz < 0.0 or qz > floor:
                continue
            nx, ny = -(ox + t * dx) / rad, -(oy + t * dy) / rad
            if t < t_best:
                t_best, cos_b, nde_b, refl_b = t, abs(nx * dx + ny * dy), nx * ex + ny * ey, posts[j, 3]
        if pz < floor and dz > 1e-9:
            t = (floor - pz) / dz
            if t < t_best:
                t_best, cos_b, nde_b, refl_b = t, dz, ez, floor_refl
        if pz > 0.0 and dz < -1e-9:
            t = -pz / dz
            if t < t_best:
                t_best, cos_b, nde_b, refl_b = t, -dz, -ez, surf_refl
        t_out[i] = t_best
        if t_best < np.inf:
            span_out[i] = t_best * abs(nde_b) / max(cos_b, 1e-9) * de
            s_out[i] = refl_b * (cos_b if cos_n == 1.0 else cos_b ** cos_n)
        else:
            span_out[i] = 0.0
            s_out[i] = 0.0


@njit(cache=True, nogil=True)
def _deposits_nb(t_hit, strength, span, ray_weight, ray_beam, range_start, bin_m, n_r, n_b,
                 max_splat):  # pragma: no cover - compiled
    """Compiled :func:`deposits`: (idx int64, val float32) per deposit.

    A first pass, without branches so that it vectorises (its divisions several at a time),
    takes every ray's hit position and span in bins and its sub-sample count (0: out of
    range); the second spreads each ray's echo."""
    n = t_hit.shape[0]
    m = np.empty(n, np.int64)
    f0 = np.empty(n)
    sb = np.empty(n)
    for i in range(n):
        f = (t_hit[i] - range_start) / bin_m
        s = span[i] / bin_m
        mi = min(max(int(np.ceil(min(s, max_splat))), 1), max_splat)
        m[i] = mi if f > -1.0 and f < n_r else 0      # False for inf and NaN
        f0[i] = f
        sb[i] = s
    total = 0
    for i in range(n):
        total += m[i]
    idx = np.empty(2 * total, np.int64)
    val = np.empty(2 * total, np.float32)
    n_pix = n_r * n_b
    c = 0
    for i in range(n):
        mi = m[i]
        if mi == 0:
            continue
        amp = strength[i] * ray_weight[i] / mi
        beam = ray_beam[i]
        for s in range(mi):
            f = f0[i] + sb[i] * ((s + 0.5) / mi - 0.5) if mi > 1 else f0[i]
            k = int(np.floor(f))
            frac = f - k
            j = k * n_b + beam
            if 0 <= j < n_pix:
                idx[c] = j
                val[c] = amp * (1.0 - frac)
                c += 1
            j += n_b
            if 0 <= j < n_pix:
                idx[c] = j
                val[c] = amp * frac
                c += 1
    return idx[:c], val[:c]


@njit(cache=True, nogil=True)
def _scatter_add_nb(target, idx, val):  # pragma: no cover - compiled
    """``np.add.at(target, idx, val)`` for a flat float32 target, compiled."""
    for i in range(idx.shape[0]):
        target[idx[i]] += val[i]
