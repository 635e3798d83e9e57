"""The imaging-sonar renderer: :class:`SonarRenderer` puts together the geometry, the fixed
returns, clutter, speckle, sidelobes and quantisation of docs/VEHICLE.md §6 into one frame."""
from __future__ import annotations

import math

import cv2
import numpy as np
from numba import njit

from core.fossen import J1
from core.messages import SonarFrame, WallTruth
from sim.sonar.config import SonarConfig
from sim.sonar.geometry import (_deposits_nb, _elevation_pattern, _hits_nb, _scatter_add_nb, deposits,
                                hit_tables, hits)
from sim.sonar.quantise import _BEAM_KERNEL, _ONE, _fused_quantise_nb, _log_lut, _overlap_quantise_nb
from sim.sonar.speckle import speckle
from sim.world import World


class SonarRenderer:
    """Render :class:`core.messages.SonarFrame` images of a :class:`sim.world.World`.

    Parameters
    ----------
    config : SonarConfig or None
        Sonar parameters (defaults if None).
    rng : numpy.random.Generator
        Parent generator. Two child streams are spawned from it in this order: speckle,
        clutter. Each frame draws a fixed amount from each (``2 n_rays`` speckle values
        plus one pool offset with the pool, or one per pixel without; ``max_fish x 6`` clutter uniforms) so the
        streams stay aligned.

    Notes
    -----
    A renderer keeps scratch buffers between frames: use one renderer per thread.
    """

    _MAX_SPLAT = 256  # sub-samples per ray for returns spread over many bins (floor, surface)

    def __init__(self, config: SonarConfig | None, rng: np.random.Generator) -> None:
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"SonarRenderer.rng: expected numpy.random.Generator, got {type(rng).__name__}")
        self.config = cfg = config if config is not None else SonarConfig()
        if not isinstance(cfg, SonarConfig):
            raise ValueError(f"SonarRenderer.config: expected SonarConfig, got {type(cfg).__name__}")
        self._rng_speckle, self._rng_clutter = rng.spawn(2)
        nb, ne, nr = cfg.n_beams, cfg.n_elevation_rays, cfg.n_bins
        self.n_bins, self.n_beams = nr, nb
        self.n_rays = nb * ne
        half = math.radians(cfg.fov_deg) / 2.0
        bearings = np.linspace(-half, half, nb)
        bearings.flags.writeable = False
        self.bearings = bearings
        bw = math.radians(cfg.vertical_aperture_deg)
        self._de = bw / ne
        elev = -bw / 2.0 + (np.arange(ne) + 0.5) * self._de  # up positive
        self._elev = elev
        b = np.repeat(bearings, ne)            # ray i = beam * ne + j
        e = np.tile(elev, nb)
        dirs = np.stack([np.cos(e) * np.cos(b), np.cos(e) * np.sin(b), -np.sin(e)])
        ddirs = np.stack([-np.sin(e) * np.cos(b), -np.sin(e) * np.sin(b), -np.cos(e)])
        # pitched down, then turned by the head's mounting yaw on the body (0: none)
        tilt = J1(0.0, 0.0, math.radians(cfg.mount_yaw_deg)) @ J1(0.0, -math.radians(cfg.tilt_deg), 0.0)
        self._dirs = tilt @ dirs               # (3, n_rays), body axes at the head
        self._ddirs = tilt @ ddirs             # d(dirs)/d(elevation), (3, n_rays)
        self._ray_beam = np.repeat(np.arange(nb), ne)
        # echoes travel at the water's speed and are read at the head's (1.0: the same)
        c_water = cfg.water_sound_speed if cfg.water_sound_speed is not None else cfg.sound_speed
        self._range_read = cfg.sound_speed / c_water
        w = _elevation_pattern(elev, bw) / ne
        self._gain = 1.0 / self._reference_peak(w)
        self._ray_weight = np.tile(w, nb) * self._gain
        self._static = self._static_image()
        r = cfg.range_start + (np.arange(nr) + 0.5) * cfg.bin_m
        self._col = (cfg.background_level + cfg.ringdown_level * np.exp(
            -3.0 * (r - cfg.range_start) / cfg.ringdown_length)).astype(np.float32)
        body = self._static - self._col[:, None]
        self._body_idx = np.flatnonzero(body > 0.0)
        self._body_val = body.reshape(-1)[self._body_idx]
        self._extra = np.zeros((nr, nb), np.float32)    # sparse additions, reset after use
        self._flag = np.zeros(nr, np.bool_)              # rows with additions
        self._mean = np.empty((nr, nb), np.float32)
        self._inten = np.empty((nr, nb), np.float32)
        self._lut = _log_lut(cfg.db_min, cfg.db_max)
        self._sig = np.zeros(nr * nb, np.float32)       # sparse signal, reset after use
        self._seen = np.zeros(nr * nb, np.uint8)        # the bins done (_pooled_image_nb)
        self._static_flat = self._static.reshape(-1)
        # every ray's hit (range, strength, span), written by _ping_nb each frame
        self._t_hit, self._strength, self._span = (np.empty(self.n_rays) for _ in range(3))
        self._pool = None
        if cfg.speckle_pool and cfg.speckle_looks > 0:
            self._pool = self._speckle(self._rng_speckle, 4 * nr * nb + 1, stride=nb)

    @property
    def rate_hz(self) -> float:
        """Ping rate, Hz."""
        return self.config.rate_hz

    @property
    def latency_s(self) -> float:
        """Delay from capture to delivery, s."""
        return self.config.latency_s

    # ----------------------------------------------------------------- set-up
    def _speckle(self, rng: np.random.Generator, n: int | tuple[int, ...],
                 stride: int | None = None) -> np.ndarray:
        """Unit-mean speckle of this config's looks and range correlation
        (:func:`sim.sonar.speckle.speckle`; ``stride`` = n_beams for a flat pool of frames)."""
        return speckle(rng, self.config.speckle_looks, n, self.config.speckle_range_mix, stride)

    def _reference_peak(self, w: np.ndarray) -> float:
        """Mean (over sub-bin positions) peak bin of a square-on wall at reference_range."""
        cfg = self.config
        peaks = []
        for off in np.arange(8) / 8.0:
            r0 = cfg.reference_range + off * cfg.bin_m
            f = r0 / np.cos(self._elev) / cfg.bin_m
            k = np.floor(f).astype(np.int64)
            fr = f - k
            k0 = k - k.min()
            acc = np.bincount(np.concatenate([k0, k0 + 1]), np.concatenate([w * (1 - fr), w * fr]))
            peaks.append(acc.max())
        return float(np.mean(peaks))

    def _static_image(self) -> np.ndarray:
        """Background + ring-down + body returns, shape (n_bins, n_beams), float32."""
        cfg = self.config
        r = cfg.range_start + (np.arange(self.n_bins) + 0.5) * cfg.bin_m
        col = cfg.background_level + cfg.ringdown_level * np.exp(
            -3.0 * (r - cfg.range_start) / cfg.ringdown_length)
        img = np.repeat(col[:, None], self.n_beams, axis=1)
        deg = np.degrees(self.bearings)
        for br in cfg.body_returns:
            rows = np.abs(r - br.range_m) <= max(br.thickness_m / 2.0, cfg.bin_m / 2.0)
            cols = (deg >= br.bearing_min_deg) & (deg <= br.bearing_max_deg)
            img[np.ix_(rows, cols)] += br.level
        return img.astype(np.float32)

    # ----------------------------------------------------------------- geometry
    def _hits(self, p: np.ndarray, d: np.ndarray, dd: np.ndarray, world: World
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest hit of every ray, compiled: :func:`sim.sonar.geometry.hits`."""
        return hits(p, d, dd, world, self.config, self._de)

    def _hits_read(self, eta: np.ndarray, world: World
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every ray's hit from the head at ``eta`` (the body's pose; the rays turned by the
        head's mounting yaw), its range as the head reads it (true range x sound_speed /
        water_sound_speed)."""
        R = J1(eta[3], eta[4], eta[5])
        t_hit, strength, span = self._hits(eta[:3], R @ self._dirs, R @ self._ddirs, world)
        if self._range_read != 1.0:
            t_hit, span = t_hit * self._range_read, span * self._range_read
        return t_hit, strength, span

    def _deposits(self, t_hit: np.ndarray, strength: np.ndarray, span: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
        """Echo deposits, compiled: :func:`sim.sonar.geometry.deposits`."""
        cfg = self.config
        return deposits(t_hit, strength, span, self._ray_weight, self._ray_beam,
                        cfg.range_start, cfg.bin_m, self.n_bins, self.n_beams, self._MAX_SPLAT)

    def _fish(self, t_hit: np.ndarray) -> list[tuple[slice, slice, np.ndarray]]:
        """Fish blobs nearer than their beam's first hit (fixed-size draws).

        Returns
        -------
        list of (rows, cols, patch)
            Mean intensity ``patch`` (float32) to add at ``image[rows, cols]``.
        """
        return self._fish_at(t_hit, self._fish_draws())

    def _fish_draws(self) -> np.ndarray | None:
        """This frame's clutter draws, (max_fish, 6) uniforms (none with ``max_fish`` 0), or
        None when no slot has a fish (most frames): the draws are made either way."""
        cfg = self.config
        if cfg.max_fish == 0:
            return None
        u = self._rng_clutter.random((cfg.max_fish, 6))
        if cfg.fish_probability == 0.0 or not (u[:, 0] < cfg.fish_probability).any():
            return None
        return u

    def _fish_at(self, t_hit: np.ndarray, u: np.ndarray | None
                 ) -> list[tuple[slice, slice, np.ndarray]]:
        """The fish of the clutter draws ``u`` (:meth:`_fish_draws`; None: none) nearer than
        their beam's first hit: :meth:`_fish`."""
        cfg = self.config
        out: list[tuple[slice, slice, np.ndarray]] = []
        if u is None:
            return out
        nr, nb = self.n_bins, self.n_beams
        first = np.min(t_hit.reshape(nb, cfg.n_elevation_rays), axis=1)
        first = np.minimum(first, cfg.range_start + nr * cfg.bin_m)
        dbeam = math.radians(cfg.fov_deg) / (nb - 1)
        for ui in u:
            if ui[0] >= cfg.fish_probability:
                continue
            beam = min(int(ui[1] * nb), nb - 1)
            near = cfg.range_start + 0.3
            if first[beam] <= near + 0.1:
                continue
            r = near + ui[2] * 0.9 * (first[beam] - near)
            size = 0.08 + 0.2 * ui[3]                          # m
            level = cfg.fish_level * (0.5 + ui[4])
            sr = max(size / 2.0 / cfg.bin_m, 0.7)             # sigma, bins
            sb = max(size / 2.0 / (r * dbeam), 0.7)            # sigma, beams
            kc = (r - cfg.range_start) / cfg.bin_m
            k0, k1 = max(0, int(kc - 3 * sr)), min(nr, int(kc + 3 * sr) + 1)
            b0, b1 = max(0, int(beam - 3 * sb)), min(nb, int(beam + 3 * sb) + 1)
            if k0 >= k1 or b0 >= b1:
                continue
            gk = np.exp(-0.5 * ((np.arange(k0, k1) + 0.5 - kc) / sr) ** 2)
            gb = np.exp(-0.5 * ((np.arange(b0, b1) - beam) / sb) ** 2)
            out.append((slice(k0, k1), slice(b0, b1), (level * np.outer(gk, gb)).astype(np.float32)))
        return out

    def _sidelobes(self, idx: np.ndarray, val: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Azimuth sidelobe leakage: every beam sees ``sidelobe_level`` x the row's echo sum.

        Returns
        -------
        (rows, level) or None
            Range rows with signal, shape (m,), and the intensity to add to every beam of
            each, shape (m,), float32; None when ``sidelobe_level`` is 0.
        """
        eps = self.config.sidelobe_level
        if eps == 0.0 or idx.size == 0:
            return None
        row_sum = np.bincount(idx // self.n_beams, val, minlength=self.n_bins)
        rows = np.flatnonzero(row_sum)
        return rows, (eps * row_sum[rows]).astype(np.float32)

    def _fish_arrays(self, fish: list[tuple[slice, slice, np.ndarray]]
                     ) -> tuple[np.ndarray, np.ndarray]:
        """The fish of :meth:`_fish` for :func:`_pooled_image_nb`: boxes (n, 4) int64 rows
        k0, k1, beams b0, b1, and their patches flattened one after the other, float32."""
        if not fish:
            return _NO_BOXES, _NO_PATCHES
        boxes = np.array([(r.start, r.stop, c.start, c.stop) for r, c, _ in fish], np.int64)
        return boxes, np.concatenate([p.ravel() for _, _, p in fish])

    def _pooled_extra(self, off: int, fresh: np.ndarray, idx: np.ndarray, val: np.ndarray,
                      fish: list[tuple[slice, slice, np.ndarray]],
                      leak: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
        """The pooled-speckle image's sparse part, numpy: the blurred path's, and the readable
        reference of :func:`_pooled_image_nb` (what :meth:`render` runs; a test compares the
        two, tests/sonar_reference.py). Fills ``self._extra`` and ``self._flag`` (pixel = col[row] *
        speck + extra; extra holds the body bins, the hit bins (fresh speckle), fish and
        sidelobes; flag marks the rows that have any) and returns the pool's speckle at
        ``off``, shape (n_bins, n_beams); the caller resets extra and flag after use."""
        nr, nb = self.n_bins, self.n_beams
        speck = self._pool[off: off + nr * nb]
        speck2 = speck.reshape(nr, nb)
        extra, flag = self._extra, self._flag
        ex = extra.reshape(-1)
        b_idx = self._body_idx
        ex[b_idx] = self._body_val * speck[b_idx]
        flag[b_idx // nb] = True
        sig = self._sig
        _scatter_add_nb(sig, idx, val)
        sel, rest = idx[: fresh.size], idx[fresh.size:]
        col_sel = self._col[sel // nb]
        ex[sel] = (self._static_flat[sel] + sig[sel]) * fresh[: sel.size] - col_sel * speck[sel]
        if rest.size:       # hits beyond the fresh budget (wide floor returns): pool speckle
            ex[rest] = (self._static_flat[rest] - self._col[rest // nb] + sig[rest]) * speck[rest]
        flag[idx // nb] = True
        sig[idx] = 0.0
        for rows, cols, patch in fish:
            extra[rows, cols] += patch * speck2[rows, cols]
            flag[rows] = True
        if leak is not None:
            extra[leak[0]] += leak[1][:, None] * speck2[leak[0]]
            flag[leak[0]] = True
        return speck2

    # ----------------------------------------------------------------- render
    def mean_image(self, eta_sonar: np.ndarray, world: World) -> np.ndarray:
        """Mean intensity (no speckle, no clutter), shape (n_bins, n_beams), float32, linear.

        Useful to check the geometry; :meth:`render` is what the simulator uses.
        """
        eta = self._check_pose(eta_sonar)
        idx, val = self._deposits(*self._hits_read(eta, world))
        mean = self._static.copy()
        _scatter_add_nb(mean.reshape(-1), idx, val)
        leak = self._sidelobes(idx, val)
        if leak is not None:
            mean[leak[0]] += leak[1][:, None]
        return mean

    @staticmethod
    def _check_pose(eta_sonar: np.ndarray) -> np.ndarray:
        eta = np.asarray(eta_sonar, dtype=float)
        if eta.shape != (6,):
            raise ValueError(f"SonarRenderer.render: eta_sonar must have shape (6,), got {eta.shape}")
        if not np.all(np.isfinite(eta)):
            raise ValueError(f"SonarRenderer.render: eta_sonar has non-finite values {eta.tolist()}")
        return eta

    def render(self, t: float, eta_sonar: np.ndarray, world: World) -> SonarFrame:
        """Render one frame.

        Parameters
        ----------
        t : float
            Capture time, s (stamped on the frame).
        eta_sonar : ndarray, shape (6,)
            Pose of the sonar head, NED: x, y, z (m), phi, theta, psi (rad).
        world : sim.world.World
            Walls, floor, posts.

        Returns
        -------
        SonarFrame
            Image (n_bins, n_beams) uint8, bearings (rad), range_start, bin_m, and
            ``truth = WallTruth(x, psi)`` for ``world.nearest_wall_ahead`` (None if none).
        """
        eta = self._check_pose(eta_sonar)
        if not isinstance(world, World):
            raise ValueError(f"SonarRenderer.render: world must be a sim.world.World, got {type(world).__name__}")
        if isinstance(t, bool) or not isinstance(t, (int, float, np.integer, np.floating)) \
                or not math.isfinite(t):
            raise ValueError(f"SonarRenderer.render: t={t!r} is not a finite number")
        cfg = self.config
        nr, nb = self.n_bins, self.n_beams
        if self._pool is not None and not cfg.blur:
            return self._frame(t, eta, world, self._pooled_ping(eta, world))
        t_hit, strength, span = self._hits_read(eta, world)
        idx, val = self._deposits(t_hit, strength, span)
        fish = self._fish(t_hit)
        inten = self._inten
        if self._pool is not None:
            # pool speckle on the static part, fresh speckle on the (sparse) hit bins
            off = int(self._rng_speckle.integers(0, self._pool.size - nr * nb + 1))
            fresh = self._speckle(self._rng_speckle, 2 * self.n_rays)
            speck2 = self._pooled_extra(off, fresh, idx, val, fish, self._sidelobes(idx, val))
            np.multiply(self._col[:, None], speck2, out=inten)
            inten += self._extra
            self._extra[self._flag] = 0.0
            self._flag[:] = False
        else:
            mean = self._mean
            np.copyto(mean, self._static)
            _scatter_add_nb(mean.reshape(-1), idx, val)
            for rows, cols, patch in fish:
                mean[rows, cols] += patch
            leak = self._sidelobes(idx, val)
            if leak is not None:
                mean[leak[0]] += leak[1][:, None]
            if cfg.speckle_looks == 0:
                np.copyto(inten, mean)
            else:
                np.multiply(mean, self._speckle(self._rng_speckle, (nr, nb)), out=inten)
        overlap = cfg.beam_overlap and nb >= 3
        if cfg.blur:
            if overlap:
                inten = cv2.sepFilter2D(inten, -1, _BEAM_KERNEL, _ONE, borderType=cv2.BORDER_REFLECT)
            inten = np.ascontiguousarray(cv2.GaussianBlur(inten, (5, 5), 0, borderType=cv2.BORDER_REFLECT))
            overlap = False
        image = np.empty((nr, nb), np.uint8)
        _overlap_quantise_nb(inten, self._lut, overlap, image)
        return self._frame(t, eta, world, image)

    def _pooled_ping(self, eta: np.ndarray, world: World) -> np.ndarray:
        """The 8-bit image of a pooled-speckle frame without blur (what :meth:`render` makes
        of most frames): the rays turned to the head's pose (numpy's products), then their
        hits, deposits, the composition and the 8-bit levels in one compiled call
        (:func:`_ping_nb`); a frame with a fish in view in two (the fish need the hits). The
        same draws, in each stream's order, and the same image as the separate steps."""
        cfg = self.config
        nr, nb = self.n_bins, self.n_beams
        u = self._fish_draws()
        off = int(self._rng_speckle.integers(0, self._pool.size - nr * nb + 1))
        fresh = self._speckle(self._rng_speckle, 2 * self.n_rays)
        R = J1(eta[3], eta[4], eta[5])
        p = np.ascontiguousarray(eta[:3])
        walls, posts = hit_tables(p, world)
        image = np.empty((nr, nb), np.uint8)
        boxes, patches = _NO_BOXES, _NO_PATCHES
        args = (p, R @ self._dirs, R @ self._ddirs, walls, posts, float(world.floor_depth),
                float(cfg.floor_reflectivity), float(cfg.surface_reflectivity),
                float(cfg.cos_exponent), self._de, self._range_read, self._t_hit,
                self._strength, self._span, self._ray_weight, self._ray_beam,
                float(cfg.range_start), float(cfg.bin_m), self._MAX_SPLAT, self._col,
                self._static_flat, self._pool, off, fresh, self._body_idx, self._body_val)
        scratch = (float(cfg.sidelobe_level), self._sig, self._seen, self._extra, self._flag,
                   self._lut, cfg.beam_overlap and nb >= 3, image)
        stage = 0
        if u is not None:                       # a fish, perhaps: it needs the hits first
            _ping_nb(1, *args, boxes, patches, *scratch)
            boxes, patches = self._fish_arrays(self._fish_at(self._t_hit, u))
            stage = 2
        _ping_nb(stage, *args, boxes, patches, *scratch)
        return image

    def _frame(self, t: float, eta: np.ndarray, world: World, image: np.ndarray) -> SonarFrame:
        """Wrap an image as a SonarFrame with the truth of the wall the head faces."""
        p_xy, psi = eta[:2], float(eta[5])
        wall = world.nearest_wall_ahead(p_xy, psi)
        truth = None if wall is None else WallTruth(wall.distance(p_xy), wall.relative_yaw(psi))
        return SonarFrame(t=float(t), image=image, bearings=self.bearings,
                          range_start=self.config.range_start, bin_m=self.config.bin_m,
                          truth=truth, source="sim", sound_speed=self.config.sound_speed)


#: no fish this frame (:meth:`SonarRenderer._fish_arrays`)
_NO_BOXES = np.zeros((0, 4), np.int64)
_NO_PATCHES = np.zeros(0, np.float32)


@njit(cache=True, nogil=True)
def _pooled_image_nb(col, static, pool, off, fresh, body_idx, body_val, idx, val, boxes,
                     patches, sidelobe, sig, seen, extra, flag, lut, overlap, out
                     ):  # pragma: no cover - compiled
    """One pooled-speckle frame composed and quantised (what :meth:`SonarRenderer.render`
    runs): pixel = ``col[row] * speck + extra`` with ``speck`` the pool at ``off``, and the
    sparse ``extra`` of :meth:`SonarRenderer._pooled_extra` (its readable numpy reference,
    the same operations in the same order, float32): the body bins on the pool's speckle,
    the hit bins (signal summed first) on fresh speckle, the hits past the fresh budget on
    the pool's, the fish patches, the azimuth sidelobes (``sidelobe`` x the row's echo sum,
    summed in float64 as ``np.bincount`` does); then the beam overlap and log 8-bit
    quantisation (:func:`sim.sonar.quantise._fused_quantise_nb`), and the scratch
    ``sig``, ``seen`` (the bins done), ``extra``, ``flag`` left zero for the next frame.

    col (n_bins,) float32; static, sig (n_bins n_beams,) float32; pool (P,) float32;
    seen (n_bins n_beams,) uint8; fresh (F,) float32; body_idx, idx (m,) int64 flat
    indices, body_val, val float32;
    boxes (n_fish, 4) int64 (k0, k1, b0, b1) and patches their (k1 - k0) (b1 - b0) values
    one fish after the other, float32; extra (n_bins, n_beams) float32; flag (n_bins,) bool;
    out (n_bins, n_beams) uint8.
    """
    n_r, n_b = extra.shape
    speck = pool[off:off + n_r * n_b]
    speck2 = speck.reshape((n_r, n_b))
    ex = extra.reshape(-1)
    for i in range(body_idx.shape[0]):
        j = body_idx[i]
        ex[j] = body_val[i] * speck[j]
        flag[j // n_b] = True
    leak = sidelobe != 0.0 and idx.shape[0] > 0
    row_sum = np.zeros(n_r if leak else 0)
    for i in range(idx.shape[0]):
        sig[idx[i]] += val[i]
        if leak:
            row_sum[idx[i] // n_b] += np.float64(val[i])
    n_sel = min(idx.shape[0], fresh.shape[0])
    # a bin hit several times takes the value of its last deposit (numpy's fancy assignment:
    # the last write wins), so the deposits are taken last first and a bin done is skipped
    for i in range(idx.shape[0] - 1, -1, -1):
        j = idx[i]
        if seen[j]:
            continue
        seen[j] = 1
        k = j // n_b
        if i < n_sel:     # the hit bins: fresh speckle
            ex[j] = (static[j] + sig[j]) * fresh[i] - col[k] * speck[j]
        else:             # past the fresh budget (wide floor returns): the pool's speckle
            ex[j] = (static[j] - col[k] + sig[j]) * speck[j]
        flag[k] = True
    for i in range(idx.shape[0]):
        sig[idx[i]] = 0.0
        seen[idx[i]] = 0
    c = 0
    for f in range(boxes.shape[0]):
        k0, k1, b0, b1 = boxes[f, 0], boxes[f, 1], boxes[f, 2], boxes[f, 3]
        for k in range(k0, k1):
            for b in range(b0, b1):
                extra[k, b] += patches[c] * speck2[k, b]
                c += 1
            flag[k] = True
    if leak:
        for k in range(n_r):
            if row_sum[k] != 0.0:
                level = np.float32(sidelobe * row_sum[k])
                for b in range(n_b):
                    extra[k, b] += level * speck2[k, b]
                flag[k] = True
    _fused_quantise_nb(col, speck2, extra, flag, lut, overlap, out)
    for k in range(n_r):
        if flag[k]:
            for b in range(n_b):
                extra[k, b] = 0.0
            flag[k] = False


@njit(cache=True, nogil=True)
def _ping_nb(stage, p, d, dd, walls, posts, floor, floor_refl, surf_refl, cos_n, de,
             range_read, t_hit, strength, span, ray_weight, ray_beam, range_start, bin_m,
             max_splat, col, static, pool, off, fresh, body_idx, body_val, boxes, patches,
             sidelobe, sig, seen, extra, flag, lut, overlap, out):  # pragma: no cover - compiled
    """One pooled-speckle frame in one call (:meth:`SonarRenderer._pooled_ping`): every
    ray's hit (:func:`sim.sonar.geometry._hits_nb`, into ``t_hit``, ``strength``, ``span``),
    its range as the head reads it (``x range_read`` when not 1), the echo deposits
    (:func:`sim.sonar.geometry._deposits_nb`) and the composed, quantised image
    (:func:`_pooled_image_nb`, into ``out``). ``stage`` 1: the hits only; 2: the rest, from
    the hits already in ``t_hit``, ``strength``, ``span``; 0: all of it. The arguments are
    those of the three kernels, in their order."""
    n_r, n_b = out.shape
    if stage != 2:
        _hits_nb(p, d, dd, walls, posts, floor, floor_refl, surf_refl, cos_n, de,
                 t_hit, strength, span)
        if range_read != 1.0:
            for i in range(t_hit.shape[0]):
                t_hit[i] = t_hit[i] * range_read
                span[i] = span[i] * range_read
        if stage == 1:
            return
    idx, val = _deposits_nb(t_hit, strength, span, ray_weight, ray_beam, range_start, bin_m,
                            n_r, n_b, max_splat)
    _pooled_image_nb(col, static, pool, off, fresh, body_idx, body_val, idx, val, boxes,
                     patches, sidelobe, sig, seen, extra, flag, lut, overlap, out)
