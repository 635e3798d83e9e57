"""Imaging-sonar frame rendering: a forward-looking multibeam (Tritech Gemini 720i-like).

The model follows VEHICLE.md §6. Per frame:

1. **Geometry.** Every beam (``n_beams`` over ``fov_deg``, bearing positive to starboard,
   increasing with the column) is sampled by ``n_elevation_rays`` rays across the vertical
   aperture. Each ray is intersected with every wall of the world (vertical planes; a
   finite segment is hit only between its ends; walls reach from the surface to the floor),
   the floor plane, the free surface and every :class:`sim.world.Post` (vertical cylinder).
   The nearest hit wins, so a nearer wall or post shadows what lies behind it.
2. **Backscatter.** Each hit returns ``reflectivity * cos(incidence)**n * w(e)`` where
   ``cos(incidence) = |n . d|`` and ``w(e) = sinc^2(0.884 pi sin(e) / BW)`` is the elevation
   pattern (-3 dB at the aperture edges). The transmitted pulse is one bin long: the echo
   of a hit at range ``r`` fills ``[r, r + bin_m]`` and is shared between the two bins it
   overlaps. A ray stands for its slice of the aperture: when that slice spans more than a
   bin in range (floor, surface at grazing incidence) its echo is spread evenly over the
   span. Hits are accumulated per (bin, beam) by a compiled scatter-add (what
   ``np.bincount`` does, without filling a dense float64 image every frame), divided by
   the number of elevation rays. There is no spreading loss (the sonar's TVG keeps the
   image about flat in range).
3. **Fixed returns.** Receiver background (mean ``background_level``), the transducer
   ring-down ``ringdown_level * exp(-3 (r - range_start) / ringdown_length)`` and fixed
   bright bins where the vehicle's own structure is in view (:class:`BodyReturn`).
4. **Clutter.** With probability ``fish_probability`` per frame and slot (``max_fish``
   slots), a small bright blob (a fish) nearer than the first hit of its beam.
5. **Speckle.** The mean intensity is multiplied by Exp(1) (single look: Rayleigh amplitude)
   or Gamma(L, 1/L). Signal and noise add in intensity before the speckle, as for fully
   developed speckle of a diffuse target in circular Gaussian noise. Fast path
   (``speckle_pool``): bins holding a ray hit get fresh draws every frame; the static
   part (background, ring-down, body) takes its speckle from a pool of ``4 n_bins n_beams``
   draws made at start-up, at a random offset per frame.
6. **Sidelobes** (optional): each beam of a range bin picks up ``sidelobe_level`` x the
   bin's summed echo over all beams (arcs across the fan at bright walls).
7. **Beam overlap** (adjacent beams share ~2/3 of their speckle, as measured on the real
   Oculus ping in ``shared/data/sonar``): a [1, 2, 1] / 4 kernel across beams; optional 5x5
   Gaussian blur (Stonefish); then log 8-bit quantisation over ``[db_min, db_max]`` dB by
   a 17-bit float lookup table. Overlap and quantisation run in one numba pass.

Intensities are relative: a square-on wall of reflectivity 1 at ``reference_range`` peaks
at a mean of 1 (0 dB) before speckle.

Range bias (kept on purpose, VEHICLE.md §6): rays across the vertical aperture meet a wall
at slant range ``r0 / cos(e)`` and the one-bin pulse puts the echo centroid ``bin_m / 2``
beyond the hit; a wall at 2.5 m with 500 bins over 0.3-8 m reads about +1.7 cm long.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, fields
from typing import Any

import cv2
import numpy as np
from numba import njit

from core.messages import SonarFrame, WallTruth
from sim.world import World

__all__ = ["BodyReturn", "SonarConfig", "SonarRenderer", "sonar_rotation"]


@dataclass(frozen=True, slots=True)
class BodyReturn:
    """A fixed bright patch in the image where the vehicle's own structure is in view.

    Attributes
    ----------
    range_m : float
        Range of the structure from the sonar head, m.
    bearing_min_deg, bearing_max_deg : float
        Bearing span it covers, degrees (positive to starboard).
    level : float
        Mean intensity relative to a square-on wall (1.0).
    thickness_m : float
        Radial extent, m.
    """

    range_m: float
    bearing_min_deg: float
    bearing_max_deg: float
    level: float = 1.5
    thickness_m: float = 0.03


def _default_body_returns() -> tuple[BodyReturn, ...]:
    # Thruster guards / frame tubes at the edges of the fan, just beyond the ring-down
    # (an assumption for a Nessie-like frame: the paper only says short ranges are body).
    return (BodyReturn(0.45, -60.0, -47.0), BodyReturn(0.45, 47.0, 60.0))


@dataclass(frozen=True, slots=True)
class SonarConfig:
    """Imaging sonar parameters. Defaults: Gemini 720i as used in the paper (VEHICLE.md §6).

    Attributes
    ----------
    n_beams : int
        Number of beams (256).
    fov_deg : float
        Horizontal field of view, degrees (120); beams equally spaced, first and last beam
        at -fov/2 and +fov/2.
    vertical_aperture_deg : float
        Vertical beam width between the -3 dB points, degrees (20; uncertain for this head).
    n_elevation_rays : int
        Rays per beam across the vertical aperture (16).
    tilt_deg : float
        Mounting tilt of the head, degrees, positive pitched *down* towards the floor (0).
    range_start : float
        Near edge of bin 0, m (0.3).
    range_max : float
        Far range, m (8.0; Gemini 720i up to 120 m). The last bin may end up to one bin past it.
    bin_m : float
        Range bin size, m (0.0154: 500 bins over 0.3-8 m; the Gemini's raw 120 bins/m is
        ``1/120``).
    rate_hz : float
        Ping rate, Hz (2, as in the paper; at most 30).
    latency_s : float
        Delay from capture to delivery, s (0.2).
    cos_exponent : float
        n in the cos^n(incidence) backscatter law (1: Stonefish; 2: Lambert / DAVE).
    reference_range : float
        Range at which a square-on wall of reflectivity 1 peaks at intensity 1, m (2.5).
    floor_reflectivity, surface_reflectivity : float
        Backscatter strength of the floor and of the free surface seen from below (1.0, 0.5).
        At 20 deg grazing a floor of 1.0 is about 20 dB below a square-on wall per bin
        (its echo spreads over many bins), as the ensonified areas say.
    speckle_looks : int
        1: Exp(1) speckle; L > 1: Gamma(L, 1/L); 0: no speckle (the mean image).
    speckle_pool : bool
        True: bins that hold a ray hit get fresh speckle every frame (up to ``2 n_rays``
        values) and all other bins take theirs from a pre-drawn pool at a random offset
        (fast); False: fresh speckle for every pixel (about 3x slower, for statistics).
    background_level : float
        Mean receiver-noise intensity (0.001, -30 dB re a square-on wall: with the default
        window about 45/255, like the far field of the real Oculus ping). Must be > 0.
    ringdown_level : float
        Transducer ring-down intensity at ``range_start`` (0.05: 17 dB over the background,
        into it after 0.45 m; the prototype's 0.6 over 0.04).
    ringdown_length : float
        Ring-down length, m (0.35): exp(-3 (r - range_start) / ringdown_length).
    body_returns : tuple of BodyReturn
        Fixed bright bins of the vehicle's own structure.
    fish_probability : float
        Probability per frame and clutter slot that a fish is in view (0.05).
    max_fish : int
        Clutter slots per frame (3).
    fish_level : float
        Mean peak intensity of a fish (0.3, about -5 dB re a wall).
    sidelobe_level : float
        Azimuth sidelobe leakage (0: off): every beam of a range bin receives this fraction
        of the summed echo of all beams in that bin, so bright walls draw faint arcs across
        the fan ("azimuth streaks"). 3e-4 (-35 dB) gives visible arcs at a square-on wall.
    beam_overlap : bool
        Share speckle between adjacent beams with a [1, 2, 1] / 4 kernel (True).
    blur : bool
        Apply a 5x5 Gaussian blur to the intensity before quantisation (False).
    db_min, db_max : float
        Intensity in dB mapped to 8-bit levels 0 and 255 (-38, 4): a square-on wall reads
        about 215 and its speckle peaks saturate, a floor at 20 deg grazing about 100,
        as in real tank images.
    """

    n_beams: int = 256
    fov_deg: float = 120.0
    vertical_aperture_deg: float = 20.0
    n_elevation_rays: int = 16
    tilt_deg: float = 0.0
    range_start: float = 0.3
    range_max: float = 8.0
    bin_m: float = 0.0154
    rate_hz: float = 2.0
    latency_s: float = 0.2
    cos_exponent: float = 1.0
    reference_range: float = 2.5
    floor_reflectivity: float = 1.0
    surface_reflectivity: float = 0.5
    speckle_looks: int = 1
    speckle_pool: bool = True
    background_level: float = 0.001
    ringdown_level: float = 0.05
    ringdown_length: float = 0.35
    body_returns: tuple[BodyReturn, ...] = _default_body_returns()
    fish_probability: float = 0.05
    max_fish: int = 3
    fish_level: float = 0.3
    sidelobe_level: float = 0.0
    beam_overlap: bool = True
    blur: bool = False
    db_min: float = -38.0
    db_max: float = 4.0

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ValueError:
            return ValueError(f"SonarConfig.{name}: {getattr(self, name)!r} {why}")

        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "body_returns":
                continue
            if isinstance(v, bool):
                if f.type not in ("bool", bool):
                    raise bad(f.name, "must be a number, not a bool")
                continue
            if f.type in ("bool", bool):
                raise bad(f.name, "must be true or false")
            if not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
                raise bad(f.name, "is not a finite number")
            if f.type in ("int", int):
                if int(v) != v:
                    raise bad(f.name, "must be an integer")
                object.__setattr__(self, f.name, int(v))
        if self.n_beams < 2 or self.n_beams > 4096:
            raise bad("n_beams", "must be in 2..4096")
        if not 0.0 < self.fov_deg < 180.0:
            raise bad("fov_deg", "must be in (0, 180) degrees")
        if not 0.0 < self.vertical_aperture_deg < 90.0:
            raise bad("vertical_aperture_deg", "must be in (0, 90) degrees")
        if not 1 <= self.n_elevation_rays <= 256:
            raise bad("n_elevation_rays", "must be in 1..256")
        if not -90.0 < self.tilt_deg < 90.0:
            raise bad("tilt_deg", "must be in (-90, 90) degrees")
        if self.range_start < 0.0:
            raise bad("range_start", "must be >= 0 m")
        if self.range_max <= self.range_start:
            raise bad("range_max", f"must exceed range_start ({self.range_start} m)")
        if self.range_max > 120.0:
            raise bad("range_max", "must be <= 120 m (Gemini 720i maximum)")
        if self.bin_m <= 0.0:
            raise bad("bin_m", "must be > 0 m")
        n = self.n_bins
        if n > 16384:
            raise bad("bin_m", f"gives {n} bins over {self.range_start}-{self.range_max} m (max 16384)")
        if not 0.0 < self.rate_hz <= 30.0:
            raise bad("rate_hz", "must be in (0, 30] Hz")
        if self.latency_s < 0.0:
            raise bad("latency_s", "must be >= 0 s")
        if self.cos_exponent < 0.0:
            raise bad("cos_exponent", "must be >= 0")
        if self.reference_range <= 0.0:
            raise bad("reference_range", "must be > 0 m")
        for name in ("floor_reflectivity", "surface_reflectivity", "ringdown_level", "fish_level",
                     "sidelobe_level"):
            if getattr(self, name) < 0.0:
                raise bad(name, "must be >= 0")
        if not 0 <= self.speckle_looks <= 64:
            raise bad("speckle_looks", "must be in 0..64 (0 = no speckle)")
        if self.background_level <= 0.0:
            raise bad("background_level", "must be > 0 (a receiver always has noise)")
        if self.ringdown_length <= 0.0:
            raise bad("ringdown_length", "must be > 0 m")
        if not 0.0 <= self.fish_probability <= 1.0:
            raise bad("fish_probability", "must be in [0, 1]")
        if not 0 <= self.max_fish <= 64:
            raise bad("max_fish", "must be in 0..64")
        if self.db_max <= self.db_min:
            raise bad("db_max", f"must exceed db_min ({self.db_min} dB)")
        if not isinstance(self.body_returns, tuple) or not all(
                isinstance(b, BodyReturn) for b in self.body_returns):
            raise bad("body_returns", "must be a tuple of BodyReturn")
        for i, b in enumerate(self.body_returns):
            vals = (b.range_m, b.bearing_min_deg, b.bearing_max_deg, b.level, b.thickness_m)
            if not all(isinstance(x, (int, float)) and math.isfinite(x) for x in vals):
                raise bad("body_returns", f"entry {i} has a non-finite value")
            if b.range_m <= 0 or b.thickness_m <= 0 or b.level < 0 or b.bearing_max_deg < b.bearing_min_deg:
                raise bad("body_returns", f"entry {i} needs range_m > 0, thickness_m > 0, "
                                          "level >= 0, bearing_min_deg <= bearing_max_deg")

    @property
    def n_bins(self) -> int:
        """Number of range bins: enough to reach ``range_max``."""
        return max(1, math.ceil((self.range_max - self.range_start) / self.bin_m - 1e-9))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "SonarConfig":
        """Build from a plain mapping (scenario TOML table); unknown keys are an error.

        ``body_returns`` may be a list of mappings with the :class:`BodyReturn` fields.
        """
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"SonarConfig: unknown key(s) {', '.join(unknown)}")
        kw = dict(d)
        if "body_returns" in kw:
            try:
                kw["body_returns"] = tuple(b if isinstance(b, BodyReturn) else BodyReturn(**b)
                                           for b in kw["body_returns"])
            except TypeError as e:
                raise ValueError(f"SonarConfig.body_returns: {e}") from None
        return cls(**kw)


def sonar_rotation(phi: float, theta: float, psi: float) -> np.ndarray:
    """Rotation from the sonar head frame to NED, ZYX Euler (Fossen's J1 rotation).

    Parameters
    ----------
    phi, theta, psi : float
        Roll, pitch, yaw of the head, rad.

    Returns
    -------
    ndarray, shape (3, 3)
        R = Rz(psi) Ry(theta) Rx(phi).
    """
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array([
        [cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st],
        [sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf],
        [-st, ct * sf, ct * cf],
    ])


def _elevation_pattern(e: np.ndarray, bw: float) -> np.ndarray:
    """sinc^2 elevation pattern, -3 dB at +-bw/2 (VEHICLE.md §6); e and bw in rad."""
    x = 0.884 * math.pi * np.sin(e) / bw
    return np.sinc(x / math.pi) ** 2  # np.sinc(y) = sin(pi y)/(pi y)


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
        tilt = sonar_rotation(0.0, -math.radians(cfg.tilt_deg), 0.0)  # pitched down
        self._dirs = tilt @ dirs               # (3, n_rays), head frame
        self._ddirs = tilt @ ddirs             # d(dirs)/d(elevation), (3, n_rays)
        self._ray_beam = np.repeat(np.arange(nb), ne)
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
        self._static_flat = self._static.reshape(-1)
        self._pool = None
        if cfg.speckle_pool and cfg.speckle_looks > 0:
            self._pool = self._speckle(self._rng_speckle, 4 * nr * nb + 1)

    @property
    def rate_hz(self) -> float:
        """Ping rate, Hz."""
        return self.config.rate_hz

    @property
    def latency_s(self) -> float:
        """Delay from capture to delivery, s."""
        return self.config.latency_s

    # ----------------------------------------------------------------- set-up
    def _speckle(self, rng: np.random.Generator, n: int | tuple[int, ...]) -> np.ndarray:
        """Unit-mean speckle: Exp(1) for 1 look, Gamma(L, 1/L) for L looks, float32."""
        L = self.config.speckle_looks
        if L == 1:
            return rng.standard_exponential(n, dtype=np.float32)
        g = rng.standard_gamma(L, n, dtype=np.float32)
        g *= np.float32(1.0 / L)
        return g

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
    def _hits_numpy(self, p: np.ndarray, d: np.ndarray, dd: np.ndarray, world: World
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest hit of every ray (ray/plane and ray/cylinder intersections), numpy.

        The readable reference for :func:`_hits_nb` (what :meth:`_hits` runs).

        Parameters
        ----------
        p : ndarray (3,)
            Sonar position, NED, m.
        d : ndarray (3, n_rays)
            Unit ray directions, NED.
        dd : ndarray (3, n_rays)
            Derivative of the directions with respect to elevation, NED, per rad.
        world : World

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
        cfg = self.config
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
                            t_best * np.abs(nde_best) / np.maximum(cos_best, 1e-9) * self._de, 0.0)
        if cfg.cos_exponent == 1.0:
            strength = refl_best * cos_best
        else:
            strength = refl_best * cos_best ** cfg.cos_exponent
        return t_best, strength, span

    def _deposits_numpy(self, t_hit: np.ndarray, strength: np.ndarray, span: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
        """Flat pixel indices and intensities of every ray's echo (before speckle), numpy.

        The readable reference for :func:`_deposits_nb` (what :meth:`_deposits` runs).

        A ray's echo is spread uniformly over its slice's range span (sub-sampled, at most
        ``_MAX_SPLAT`` points) and each point's one-bin pulse ``[r, r + bin_m]`` is shared
        between the two bins it overlaps.

        Returns
        -------
        idx : ndarray (m,) int64
            Flat index ``bin * n_beams + beam`` (duplicates allowed).
        val : ndarray (m,) float32
            Intensity to add at each index.
        """
        cfg = self.config
        nr, nb = self.n_bins, self.n_beams
        f = (t_hit - cfg.range_start) / cfg.bin_m            # hit position, bins
        ok = np.isfinite(f) & (f > -1.0) & (f < nr)
        amp = strength[ok] * self._ray_weight[ok]
        beam = self._ray_beam[ok]
        f = f[ok]
        sb = span[ok] / cfg.bin_m                               # span, bins
        m = np.clip(np.ceil(sb), 1, self._MAX_SPLAT).astype(np.int64)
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

    def _hits(self, p: np.ndarray, d: np.ndarray, dd: np.ndarray, world: World
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest hit of every ray: see :meth:`_hits_numpy` (same result, compiled)."""
        cfg = self.config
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
        n = d.shape[1]
        t_hit, strength, span = np.empty(n), np.empty(n), np.empty(n)
        _hits_nb(np.ascontiguousarray(p, dtype=np.float64), np.ascontiguousarray(d), np.ascontiguousarray(dd),
                 np.array(walls, dtype=np.float64).reshape(-1, 8),
                 np.array(posts, dtype=np.float64).reshape(-1, 4), float(world.floor_depth),
                 float(cfg.floor_reflectivity), float(cfg.surface_reflectivity),
                 float(cfg.cos_exponent), float(self._de), t_hit, strength, span)
        return t_hit, strength, span

    def _deposits(self, t_hit: np.ndarray, strength: np.ndarray, span: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
        """Echo deposits: see :meth:`_deposits_numpy` (same deposits, compiled, interleaved)."""
        cfg = self.config
        return _deposits_nb(t_hit, strength, span, self._ray_weight, self._ray_beam,
                            float(cfg.range_start), float(cfg.bin_m), self.n_bins, self.n_beams,
                            self._MAX_SPLAT)

    def _fish(self, t_hit: np.ndarray) -> list[tuple[slice, slice, np.ndarray]]:
        """Fish blobs nearer than their beam's first hit (fixed-size draws).

        Returns
        -------
        list of (rows, cols, patch)
            Mean intensity ``patch`` (float32) to add at ``image[rows, cols]``.
        """
        cfg = self.config
        out: list[tuple[slice, slice, np.ndarray]] = []
        if cfg.max_fish == 0:
            return out
        u = self._rng_clutter.random((cfg.max_fish, 6))
        if cfg.fish_probability == 0.0:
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

    # ----------------------------------------------------------------- render
    def mean_image(self, eta_sonar: np.ndarray, world: World) -> np.ndarray:
        """Mean intensity (no speckle, no clutter), shape (n_bins, n_beams), float32, linear.

        Useful to check the geometry; :meth:`render` is what the simulator uses.
        """
        eta = self._check_pose(eta_sonar)
        R = sonar_rotation(eta[3], eta[4], eta[5])
        idx, val = self._deposits(*self._hits(eta[:3], R @ self._dirs, R @ self._ddirs, world))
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
        p = eta[:3]
        R = sonar_rotation(eta[3], eta[4], eta[5])
        t_hit, strength, span = self._hits(p, R @ self._dirs, R @ self._ddirs, world)
        idx, val = self._deposits(t_hit, strength, span)
        fish = self._fish(t_hit)
        leak = self._sidelobes(idx, val)
        inten = self._inten
        if self._pool is not None:
            # pool speckle on the static part, fresh speckle on the (sparse) hit bins
            off = int(self._rng_speckle.integers(0, self._pool.size - nr * nb + 1))
            fresh = self._speckle(self._rng_speckle, 2 * self.n_rays)
            speck = self._pool[off: off + nr * nb]
            speck2 = speck.reshape(nr, nb)
            # pixel = col[row] * speck + extra; extra holds the sparse part: body bins, hit
            # bins (fresh speckle), fish, sidelobes; flag marks the rows that have any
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
            if not cfg.blur:
                image = np.empty((nr, nb), np.uint8)
                _fused_quantise_nb(self._col, speck2, extra, flag, self._lut,
                                   cfg.beam_overlap and nb >= 3, image)
                extra[flag] = 0.0
                flag[:] = False
                return self._frame(t, eta, world, image)
            np.multiply(self._col[:, None], speck2, out=inten)
            inten += extra
            extra[flag] = 0.0
            flag[:] = False
        else:
            mean = self._mean
            np.copyto(mean, self._static)
            _scatter_add_nb(mean.reshape(-1), idx, val)
            for rows, cols, patch in fish:
                mean[rows, cols] += patch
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

    def _frame(self, t: float, eta: np.ndarray, world: World, image: np.ndarray) -> SonarFrame:
        """Wrap an image as a SonarFrame with the truth of the wall the head faces."""
        p_xy, psi = eta[:2], float(eta[5])
        wall = world.nearest_wall_ahead(p_xy, psi)
        truth = None if wall is None else WallTruth(wall.distance(p_xy), wall.relative_yaw(psi))
        return SonarFrame(t=float(t), image=image, bearings=self.bearings,
                          range_start=self.config.range_start, bin_m=self.config.bin_m,
                          truth=truth, source="sim")


@njit(cache=True, nogil=True)
def _hits_nb(p, d, dd, walls, posts, floor, floor_refl, surf_refl, cos_n, de,
             t_out, s_out, span_out):  # pragma: no cover - compiled
    """Compiled :meth:`SonarRenderer._hits_numpy`.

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
    """Compiled :meth:`SonarRenderer._deposits_numpy`: (idx int64, val float32) per deposit."""
    n = t_hit.shape[0]
    m = np.zeros(n, np.int64)
    total = 0
    for i in range(n):
        f = (t_hit[i] - range_start) / bin_m
        if f > -1.0 and f < n_r:      # False for inf and NaN
            mi = int(np.ceil(span[i] / bin_m))
            m[i] = min(max(mi, 1), max_splat)
            total += m[i]
    idx = np.empty(2 * total, np.int64)
    val = np.empty(2 * total, np.float32)
    n_pix = n_r * n_b
    c = 0
    for i in range(n):
        mi = m[i]
        if mi == 0:
            continue
        f0 = (t_hit[i] - range_start) / bin_m
        sb = span[i] / bin_m
        amp = strength[i] * ray_weight[i] / mi
        beam = ray_beam[i]
        for s in range(mi):
            f = f0 + sb * ((s + 0.5) / mi - 0.5) if mi > 1 else f0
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
