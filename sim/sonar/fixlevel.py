"""The fix-level sonar (``--fidelity fix``): wall detections drawn from error statistics
measured on the image path, without rendering or detecting an image.

At image fidelity (the default) the simulator renders every frame (:class:`sim.sonar.
SonarRenderer`) and the engine's detector finds the wall in it (:mod:`core.detect`). At fix
fidelity :class:`FixLevelSonar` takes the renderer's place: per ping it works out, from the
world's geometry, which wall each of the fan's beams would meet first (walls only: posts are
not modelled), then draws what the detector's search and fits would have found there from
:data:`FIX_MODEL_PATH` (``sim/sonar/fix_model.json``, written by ``python -m tools.fix_model``
from renders and detections at a grid of poses) and hands the engine a
:class:`core.messages.SonarDetection`. The engine's gates, fusion, wall-end and corner
perception and modes are the same in both fidelities (:meth:`core.detect.WallDetector.judge`).

Per ping, for the wall the head faces most squarely among those its beams meet (the wall a
tracking detector keeps, :meth:`sim.world.World.facing_wall`):

* the statistics of the grid cell nearest the head's true distance ``x`` (1-8 m), wall-relative
  yaw ``psi`` (the incidence, -40..40 deg; beyond, the nearest cell) and pitch (its
  magnitude's band: the waves' clutter of floor and surface returns);
* **failure**: with the cell's ``p_fail`` the fit finds no credible wall (too few points or
  inliers), drawn as a detection with the cell's failure counts;
* **outlier**: with ``p_outlier`` one of the outliers the image path gave in that pitch band
  (nearest in ``x``) is replayed: its distance and yaw errors and its counts;
* otherwise the fix is the truth plus errors drawn from the cell's quantiles of the distance
  and yaw errors (``x_q``, ``psi_q``; bias ``x_bias_m``, ``psi_bias_deg`` and spread
  ``x_sd_m``, ``psi_sd_deg`` are those quantiles' mean and sd) with their correlation ``rho``
  (a Gaussian copula); inliers per beam on the wall and points off the line from the cell's
  quantiles too (heavy-tailed: a fish shadows a few beams now and then);
* **extent**: the along-wall interval the wall's beams cover (its geometric extent) plus the
  cell's bias and spread at a fan or range edge, or the measured end statistics where the
  wall's end bounds it (``end``), where the fan then sees past the end with ``p_end_seen``;
* **second line**: another wall its beams meet (a corner ahead) is reported with
  ``second.p`` when it has at least ``second.min_beams`` beams, with the measured errors of
  its distance, yaw and corner gap.

Ranges are the head's (true range x ``sound_speed / water_sound_speed``) and bearings the
head's (the mount yaw turns the fan), as a frame's are: the engine's mount correction is the
same for both fidelities. Randomness: the simulator's ``sonar`` stream, as the renderer's.
"""
from __future__ import annotations

import bisect
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numba import njit

from core.detect.extent import END_BEAMS, END_MARGIN_M, END_MAX_INCIDENCE_DEG
from core.fossen import wrap
from core.messages import DetectedLine, SonarDetection, WallTruth
from sim.sonar.config import SonarConfig
from sim.world import World

#: the error statistics the fix-level sonar draws from (``python -m tools.fix_model`` writes it)
FIX_MODEL_PATH = Path(__file__).with_name("fix_model.json")
#: the model file's format version
FIX_MODEL_VERSION = 1
_END_COS = math.cos(math.radians(END_MAX_INCIDENCE_DEG))
#: a wall line with |psi| beyond this is not in front (the detector's gate, core.detect.gating)
_FRONT = math.radians(85.0)
#: a further line within this of parallel to the wall is no wall across the way
#: (core.detect.extent.SECOND_MIN_ANGLE_DEG)
_ACROSS = math.radians(30.0)


@dataclass(frozen=True)
class FixModel:
    """The measured error statistics (:data:`FIX_MODEL_PATH`), read once.

    ``x_m``, ``psi_deg``, ``pitch_deg`` are the grid's axes (cell centres; pitch: the upper
    edges of the |pitch| bands); ``cells[field]`` arrays of shape (n_x, n_psi, n_pitch), and
    (n_x, n_psi, n_pitch, n_q) for the ``*_q`` fields, quantiles at ``quantiles``;
    ``outliers[band]`` rows (x_true, dx, dpsi_rad, points, inliers); ``end`` and ``second``
    the pooled end and second-line statistics; ``meta`` how it was measured.
    """

    x_m: np.ndarray
    psi_deg: np.ndarray
    pitch_deg: np.ndarray
    cells: dict
    outliers: tuple
    end: dict
    second: dict
    meta: dict
    quantiles: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @staticmethod
    def load(path: str | Path = FIX_MODEL_PATH) -> "FixModel":
        """Read a model file; ValueError naming the file and what is wrong with it."""
        p = Path(path)
        try:
            d = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"fix model {p}: cannot read: {exc}") from None
        try:
            if d.get("version") != FIX_MODEL_VERSION:
                raise ValueError(f"version {d.get('version')!r}, expected {FIX_MODEL_VERSION}")
            x, psi, pitch = (np.asarray(d[k], float) for k in ("x_m", "psi_deg", "pitch_deg"))
            quantiles = np.asarray(d["quantiles"], float)
            shape = (x.size, psi.size, pitch.size)
            cells = {}
            missing = [k for k in CELL_FIELDS if k not in d["cells"]]
            if missing:
                raise ValueError(f"cells: no {', '.join(missing)}")
            for k, v in d["cells"].items():
                a = np.asarray(v, float)
                want = shape + ((quantiles.size,) if k.endswith("_q") else ())
                if a.shape != want:
                    raise ValueError(f"cells.{k}: shape {a.shape}, expected {want}")
                cells[k] = a
            outliers = tuple(np.asarray(o, float).reshape(-1, 5) for o in d["outliers"])
            if len(outliers) != pitch.size:
                raise ValueError(f"outliers: {len(outliers)} bands, expected {pitch.size}")
            return FixModel(x, psi, pitch, cells, outliers, dict(d["end"]), dict(d["second"]),
                            dict(d.get("meta", {})), quantiles)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"fix model {p}: {exc}") from None

    def cell(self, x: float, psi: float, pitch: float) -> tuple[int, int, int]:
        """The grid cell (i, j, k) nearest a pose: distance m, yaw rad, pitch rad (the first
        of two equally near, as ``argmin``; the pitch's band as ``searchsorted``)."""
        tables = self.tables()
        if tables is not None:
            return _cell_nb(tables[0], tables[1], tables[2], float(x), float(psi), float(pitch))
        xs, psis, pitches, _ = self._axes()
        rising = self.__dict__["_rising"]
        i = _nearest(xs, x, rising[0])
        j = _nearest(psis, math.degrees(psi), rising[1])
        a = abs(math.degrees(pitch))
        band = bisect.bisect_left(pitches, a) if a == a else len(pitches)   # NaN: past the end
        return i, j, min(band, len(pitches) - 1)

    def tables(self) -> tuple[np.ndarray, ...] | None:
        """The arrays of the compiled draws (:func:`_cell_nb`, :func:`_good_fix_nb`): the
        axes x_m, psi_deg, pitch_deg, the quantiles' levels and the quantile table (n_x,
        n_psi, n_pitch, 6, n_q) of :data:`_Q_FIELDS`, contiguous; None when an axis or the
        levels do not rise or there are fewer than two levels (then the Python draws, made
        once)."""
        if "_tables" not in self.__dict__:
            rising = (self._axes(), self.__dict__["_rising"])[1]
            ok = rising[0] and rising[1] and rising[3] and self.quantiles.size >= 2
            t = None if not ok else (
                np.ascontiguousarray(self.x_m, float), np.ascontiguousarray(self.psi_deg, float),
                np.ascontiguousarray(self.pitch_deg, float),
                np.ascontiguousarray(self.quantiles, float),
                np.ascontiguousarray(np.stack([self.cells[f] for f in _Q_FIELDS], axis=3)))
            object.__setattr__(self, "_tables", t)
        return self.__dict__["_tables"]

    def _axes(self) -> tuple[list[float], list[float], list[float], list[float]]:
        """The grid's axes and the quantiles' levels as lists of floats (made once)."""
        axes = self.__dict__.get("_axes_f")
        if axes is None:
            axes = (self.x_m.tolist(), self.psi_deg.tolist(), self.pitch_deg.tolist(),
                    self.quantiles.tolist())
            object.__setattr__(self, "_axes_f", axes)
            object.__setattr__(self, "_rising", tuple(_rising(a) for a in axes))
        return axes

    def _quantiles_of(self, name: str, c: tuple[int, int, int]) -> list[float]:
        """A cell's quantiles of the figure ``name`` as floats (each made once)."""
        rows = self.__dict__.get("_q_rows")
        if rows is None:
            rows = {}
            object.__setattr__(self, "_q_rows", rows)
        q = rows.get((name, c))
        if q is None:
            q = rows[(name, c)] = self.cells[name][c].tolist()
        return q

    def end_grid(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list] | None:
        """The wall-end chances' grid (``end["wall_end"]["grid"]``): its axes x_m, psi_deg,
        off_m as arrays and its p_seen table, or None when the model has none (made once)."""
        if "_end_grid" not in self.__dict__:
            g = self.end.get("wall_end", {}).get("grid")
            grid = None if g is None else (np.asarray(g["x_m"]), np.asarray(g["psi_deg"]),
                                           np.asarray(g["off_m"]), g["p_seen"])
            object.__setattr__(self, "_end_grid", grid)
        return self.__dict__["_end_grid"]

    def at(self, name: str, c: tuple[int, int, int]) -> float:
        """One figure of a cell."""
        return float(self.cells[name][c])

    def row(self, c: tuple[int, int, int]) -> dict[str, float]:
        """Every figure of a cell (:data:`CELL_FIELDS`), as floats (a new dict; each cell's
        made once)."""
        rows = self.__dict__.get("_rows")
        if rows is None:
            rows = {}
            object.__setattr__(self, "_rows", rows)
        r = rows.get(c)
        if r is None:
            table = self.__dict__.get("_table")
            if table is None:   # the cells stacked once: (n_x, n_psi, n_pitch, fields)
                table = np.stack([self.cells[k] for k in CELL_FIELDS], axis=-1)
                object.__setattr__(self, "_table", table)
            r = rows[c] = dict(zip(CELL_FIELDS, table[c].tolist()))
        return dict(r)

    def draw(self, name: str, c: tuple[int, int, int], u: float) -> float:
        """A draw of a figure kept as quantiles (``x_q``, ``psi_q`` (deg), ``lo_q``, ``hi_q``:
        continuous, linear between the quantiles; ``inl_q``, ``extra_q``: counts, the
        quantile at or above ``u``, so that their atoms stay atoms) of a cell at the uniform
        ``u``: :func:`_count_nb` and :func:`_interp_nb` (np.interp itself where the levels
        do not rise)."""
        tables = self.tables()
        if tables is not None and name in _Q_FIELDS:
            q = tables[4][c[0], c[1], c[2], _Q_FIELDS.index(name)]
            if name in _COUNTS:
                return float(_count_nb(float(u), tables[3], q))
            return float(_interp_nb(float(u), tables[3], q))
        q = np.asarray(self._quantiles_of(name, c), float)
        if name in _COUNTS:
            return float(_count_nb(float(u), np.asarray(self.quantiles, float), q))
        if self.__dict__["_rising"][3] and q.size >= 2:
            return _interp(u, self._axes()[3], q)
        return float(np.interp(u, self.quantiles, q))


#: the figures of every grid cell (tools.fix_model, :func:`tools.fix_model.pose_statistics`)
CELL_FIELDS = ("p_fail", "fail_points_mean", "fail_points_sd", "fail_inliers_mean",
               "fail_inliers_sd", "p_outlier", "x_bias_m", "x_sd_m", "psi_bias_deg", "psi_sd_deg",
               "rho", "inl_per_beam_mean", "inl_per_beam_sd", "extra_points_mean",
               "extra_points_sd", "lo_bias_m", "lo_sd_m", "hi_bias_m", "hi_sd_m", "rms_m")

_MODEL: FixModel | None = None


#: the quantile fields that are counts (drawn as steps, :meth:`FixModel.draw`)
_COUNTS = ("inl_q", "extra_q")


def _rising(axis: list[float]) -> bool:
    """Whether ``axis`` is finite and strictly increasing (a grid's axes and the quantiles'
    levels are: then :func:`_nearest` and :func:`_interp` bisect it)."""
    return all(map(math.isfinite, axis)) and all(a < b for a, b in zip(axis, axis[1:]))


def _nearest(axis: list[float], v: float, rising: bool = False) -> int:
    """The index of the item of ``axis`` nearest ``v``, the first of equals (``argmin`` of
    ``|axis - v|``; NaN: 0, as argmin's). ``rising``: ``axis`` is strictly increasing
    (:func:`_rising`), so the nearest is one of the two either side of ``v``'s place
    (:func:`_nearest_rising_nb`)."""
    if rising:
        return _nearest_rising_nb(np.asarray(axis, float), v)
    best, d_best = 0, abs(axis[0] - v)
    for i, a in enumerate(axis):
        d = abs(a - v)
        if d < d_best:
            best, d_best = i, d
    return best


@njit(cache=True, nogil=True)
def _bisect_left_nb(a, v):  # pragma: no cover - compiled
    """``bisect.bisect_left(a, v)``: the first index whose item is not below ``v`` (its
    steps: a NaN ``v`` gives 0), ``a`` sorted (an array or a list)."""
    lo, hi = 0, len(a)
    while lo < hi:
        mid = (lo + hi) // 2
        if a[mid] < v:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True, nogil=True)
def _bisect_right_nb(a, v):  # pragma: no cover - compiled
    """``bisect.bisect_right(a, v)``: the first index whose item is above ``v`` (its steps:
    a NaN ``v`` gives ``len(a)``), ``a`` sorted."""
    lo, hi = 0, len(a)
    while lo < hi:
        mid = (lo + hi) // 2
        if v < a[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@njit(cache=True, nogil=True)
def _nearest_rising_nb(axis, v):  # pragma: no cover - compiled
    """:func:`_nearest` on a strictly increasing ``axis`` (compiled; ``py_func`` on a
    list): the nearer of the two items either side of ``v``'s place, the lower of equals;
    0 for an infinite or NaN ``v`` (every distance infinite or NaN: argmin's first)."""
    if not math.isfinite(v):
        return 0
    i = _bisect_left_nb(axis, v)
    if i == 0:
        return 0
    if i == len(axis):
        return i - 1
    return i - 1 if abs(axis[i - 1] - v) <= abs(axis[i] - v) else i


@njit(cache=True, nogil=True)
def _interp_nb(x, xp, fp):  # pragma: no cover - compiled
    """``np.interp(x, xp, fp)`` of one float ``x`` on a strictly increasing ``xp`` (two or
    more points), to the bit: numpy's own steps on plain floats (the interval ``xp[j] <= x <
    xp[j + 1]``, ``fp`` at or beyond the ends and at a point itself, else ``slope * (x -
    xp[j]) + fp[j]``, taken from the right end when that is NaN; NaN for NaN). Compiled;
    :func:`_interp` is the same on lists."""
    if x != x:
        return x
    j = _bisect_right_nb(xp, x) - 1
    if j < 0:
        return fp[0]
    if j >= len(xp) - 1:
        return fp[len(fp) - 1]
    if xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    r = slope * (x - xp[j]) + fp[j]
    if r != r:
        r = slope * (x - xp[j + 1]) + fp[j + 1]
        if r != r and fp[j] == fp[j + 1]:
            r = fp[j]
    return r


def _interp(x: float, xp: list[float], fp: list[float]) -> float:
    """:func:`_interp_nb` on lists of floats (``x`` may be a numpy float: a float as
    np.interp's ``float()``)."""
    return _interp_nb(float(x), np.asarray(xp, float), np.asarray(fp, float))


@njit(cache=True, nogil=True)
def _count_nb(u, levels, q):  # pragma: no cover - compiled
    """A count kept as quantiles ``q`` at ``levels`` (``inl_q``, ``extra_q``) drawn at the
    uniform ``u``: the quantile at or above ``u`` (searchsorted's index; NaN: the last), so
    that its atoms stay atoms."""
    at = _bisect_left_nb(levels, u) if u == u else len(q)
    return q[min(len(q) - 1, at)]


@njit(cache=True, nogil=True)
def _phi_nb(z):  # pragma: no cover - compiled
    """The standard normal CDF (compiled: numba's ``math.erf`` is libm's, as Python's)."""
    return 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))


_phi = _phi_nb.py_func


@njit(cache=True, nogil=True)
def _cell_nb(xs, psis, pitches, x, psi, pitch):  # pragma: no cover - compiled
    """:meth:`FixModel.cell` on rising axes (compiled): the nearest distance and yaw (deg)
    of the grid, the |pitch|'s band (``searchsorted``; NaN: past the end, the last)."""
    i = _nearest_rising_nb(xs, x)
    j = _nearest_rising_nb(psis, math.degrees(psi))
    a = abs(math.degrees(pitch))
    band = _bisect_left_nb(pitches, a) if a == a else len(pitches)
    return i, j, min(band, len(pitches) - 1)


@njit(cache=True, nogil=True)
def _good_fix_nb(Q, levels, i, j, k, rho, z0, z1, u_inl, u_extra, u_lo, u_hi
                 ):  # pragma: no cover - compiled
    """A good fix's draws from cell (i, j, k)'s quantiles (compiled, :meth:`FixLevelSonar.
    render`): the distance error m and yaw error deg with their correlation ``rho`` (a
    Gaussian copula: ``z_psi = rho z0 + sqrt(1 - rho^2) z1``, both through the normal CDF),
    the inliers' fraction and the points off the line (counts, :func:`_count_nb`) and the
    extent's errors at the fan's or range's edges (``lo_q``, ``hi_q``).

    ``Q``: (n_x, n_psi, n_pitch, 6, n_q), the quantiles of ``x_q``, ``psi_q``, ``inl_q``,
    ``extra_q``, ``lo_q``, ``hi_q`` (:data:`_Q_FIELDS`) at ``levels`` (n_q,), rising.
    Returns (dx, dpsi_deg, inl_fraction, extra, lo_err, hi_err)."""
    rho = max(-0.99, min(0.99, rho))
    z_psi = rho * z0 + math.sqrt(1.0 - rho * rho) * z1
    return (_interp_nb(_phi_nb(z0), levels, Q[i, j, k, 0]),
            _interp_nb(_phi_nb(z_psi), levels, Q[i, j, k, 1]),
            _count_nb(u_inl, levels, Q[i, j, k, 2]),
            _count_nb(u_extra, levels, Q[i, j, k, 3]),
            _interp_nb(u_lo, levels, Q[i, j, k, 4]),
            _interp_nb(u_hi, levels, Q[i, j, k, 5]))


#: the quantile fields of :func:`_good_fix_nb`'s table, in its order
_Q_FIELDS = ("x_q", "psi_q", "inl_q", "extra_q", "lo_q", "hi_q")


def default_model() -> FixModel:
    """The shipped model (:data:`FIX_MODEL_PATH`), read on first use."""
    global _MODEL
    if _MODEL is None:
        _MODEL = FixModel.load()
    return _MODEL


@dataclass(frozen=True, slots=True)
class BeamWall:
    """What the fan's beams meet of one wall: its pose from the head, how many beams meet it
    first and the along-wall interval they cover (``s`` from the foot of the perpendicular,
    :mod:`core.detect.extent`), and whether that interval ends at the wall's end (the beam
    past it in the fan meets nothing or another wall) rather than the fan's edge or range."""

    index: int
    x: float
    psi: float
    beams: int
    s_lo: float
    s_hi: float
    #: what bounds the interval at each end: OPEN_EDGE (the fan's edge or its range),
    #: WALL_END (the wall ends, the beam past it meets nothing) or CORNER (another wall)
    end_lo: int
    end_hi: int


#: :class:`BeamWall` ``end_lo`` / ``end_hi``: what bounds the wall's beams there; a wall's
#: end is WALL_END when the detector could see past it (its rule, :func:`core.detect.extent.
#: ends_seen`: ``END_BEAMS`` beams past it meet the extended line in range, no more obliquely
#: than ``END_MAX_INCIDENCE_DEG``), else HIDDEN_END
OPEN_EDGE, WALL_END, CORNER, HIDDEN_END = 0, 1, 2, 3
#: the end statistics of each kind (:attr:`FixModel.end`)
END_KINDS = {WALL_END: "wall_end", CORNER: "corner", HIDDEN_END: "hidden_end"}


def wall_arrays(world: World) -> tuple[np.ndarray, ...]:
    """The walls as arrays for :func:`beam_walls`: normals N, points P, along-axes A (W, 2),
    half lengths H (W,), and the walls' normal directions, rad (W,)."""
    walls = world.walls
    N = np.array([w.n for w in walls], float).reshape(-1, 2)
    P = np.array([w.point for w in walls], float).reshape(-1, 2)
    A = np.array([w.along for w in walls], float).reshape(-1, 2)
    H = np.array([w.half_length for w in walls], float)
    return N, P, A, H, np.radians([w.normal_deg for w in walls])


def beam_walls(p_xy: np.ndarray, psi_head: float, world: World, bearings: np.ndarray,
               r_min: float, r_max: float, arrays: tuple | None = None) -> list[BeamWall]:
    """Which wall each beam (bearings (n,), rad) meets first within ``r_min``-``r_max`` m
    from the head at ``p_xy`` (NED, m) yawed ``psi_head`` (rad): one :class:`BeamWall` per
    wall met, most beams first. ``arrays``: :func:`wall_arrays` of ``world`` (made if None).

    The beams' directions and their products with the walls' normals and along-axes are
    numpy's (``D @ N.T``: the BLAS product, whose rounding a loop would not repeat); the
    head's distance into each wall and its along-wall coordinate (two-term dot products,
    which ``np.einsum`` sums as plain arithmetic does), which wall each beam meets and what
    bounds each wall's beams are :func:`_first_walls` and :func:`_end_kind`, compiled, in
    one call (:func:`_walls_met`)."""
    if not world.walls:
        return []
    N, P, A, H, normal = arrays if arrays is not None else wall_arrays(world)
    D = _beam_directions_nb(float(psi_head), bearings)            # (B, 2) NED
    nd = D @ N.T                                                  # (B, W)
    da = D @ A.T
    p0, p1 = float(p_xy[0]), float(p_xy[1])
    dist, met = _walls_met(nd, da, P, N, A, H, p0, p1, r_min, r_max)
    if met is None:                   # a signed zero at an end: the interval made again here
        return _beam_walls_signed_zero(np.array([p0, p1]), psi_head, nd, da, N, P, A, H, normal,
                                       r_min, r_max)
    dist = dist.tolist()
    out = [BeamWall(i, dist[i], wrap(psi_head - normal[i]), n, lo, hi, e_lo, e_hi)
           for i, n, lo, hi, e_lo, e_hi in met]
    if len(out) > 1:
        out.sort(key=lambda b: -b.beams)
    return out


def _beam_walls_signed_zero(p, psi_head, nd, da, N, P, A, H, normal, r_min, r_max):
    """:func:`beam_walls` where a wall's beams' interval ends at a zero, whose sign is the
    numpy reduction's (``min``, ``max``) own choice between 0 and -0 (rare: a beam exactly
    at the head's foot)."""
    dist = np.einsum("ij,ij->i", P - p, N)                       # (W,) into each wall
    s0 = np.einsum("ij,ij->i", p - P, A)                          # the head's along-coordinate
    who, beams, s_lo, s_hi, first, last = _first_walls(nd, da, dist, s0, H, r_min, r_max)
    out = []
    for i in [i for i, n in enumerate(beams.tolist()) if n]:
        lo, hi = float(s_lo[i]), float(s_hi[i])
        if lo == 0.0 or hi == 0.0:
            idx = np.flatnonzero(who == i)
            s = (dist[i] / nd[idx, i]) * da[idx, i]
            lo, hi = float(s.min()), float(s.max())
        out.append(BeamWall(i, float(dist[i]), wrap(psi_head - normal[i]), int(beams[i]), lo, hi,
                            _end_kind(int(first[i]) - 1, i, -1.0, lo, nd, da, dist, who, r_min, r_max),
                            _end_kind(int(last[i]) + 1, i, 1.0, hi, nd, da, dist, who, r_min, r_max)))
    out.sort(key=lambda b: -b.beams)
    return out


@njit(cache=True, nogil=True)
def _beam_directions_nb(psi_head, bearings):  # pragma: no cover - compiled
    """The beams' unit directions (B, 2), NED: ``(cos, sin)(psi_head + bearing)`` (compiled:
    numba's cos and sin are libm's, as numpy's float64 ones on this build: equal on 8
    million angles, and tests/test_sim_loop.py's numpy reference checks the geometry)."""
    D = np.empty((bearings.shape[0], 2))
    for b in range(bearings.shape[0]):
        head = psi_head + bearings[b]
        D[b, 0] = math.cos(head)
        D[b, 1] = math.sin(head)
    return D


@njit(cache=True, nogil=True)
def _walls_met(nd, da, P, N, A, H, p0, p1, r_min, r_max):  # pragma: no cover - compiled
    """The head's (at ``p0``, ``p1``, NED m) distance into each wall ``dist`` (W,) and, by
    :func:`_first_walls` and :func:`_end_kind` at both ends, the walls its beams meet, in
    one compiled call: (dist, a list of (wall, beams, s_lo, s_hi, end_lo, end_hi), walls in
    order), the list None when an interval ends at a zero (its sign is then
    :func:`beam_walls`' to choose). ``P``, ``N``, ``A``, ``H``: :func:`wall_arrays`."""
    n_w = P.shape[0]
    dist = np.empty(n_w)
    s0 = np.empty(n_w)
    for w in range(n_w):     # n . (point - p) and along . (p - point)
        dist[w] = (P[w, 0] - p0) * N[w, 0] + (P[w, 1] - p1) * N[w, 1]
        s0[w] = (p0 - P[w, 0]) * A[w, 0] + (p1 - P[w, 1]) * A[w, 1]
    who, beams, s_lo, s_hi, first, last = _first_walls(nd, da, dist, s0, H, r_min, r_max)
    out = [(0, 0, 0.0, 0.0, 0, 0)]
    out.pop()
    for i in range(beams.shape[0]):
        if beams[i] == 0:
            continue
        lo = s_lo[i]
        hi = s_hi[i]
        if lo == 0.0 or hi == 0.0:
            return dist, None
        out.append((i, beams[i], lo, hi,
                    _end_kind(first[i] - 1, i, -1.0, lo, nd, da, dist, who, r_min, r_max),
                    _end_kind(last[i] + 1, i, 1.0, hi, nd, da, dist, who, r_min, r_max)))
    return dist, out


@njit(cache=True, nogil=True)
def _first_walls(nd, da, dist, s0, H, r_min, r_max):  # pragma: no cover - compiled
    """The wall each beam meets first, and what each wall's beams cover (compiled).

    Beam b meets wall w at the range ``t = dist[w] / nd[b, w]`` (facing it: ``nd > 1e-9``,
    the head on its water side: ``dist > 0``) where the hit's along-wall coordinate ``s0[w]
    + t da[b, w]`` is on the wall (``|s| <= H[w]``), else never (inf); its first wall is the
    nearest (the first of equals), kept when that range is within ``r_min``-``r_max``.

    Parameters
    ----------
    nd, da : ndarray (B, W)
        Each beam's direction dotted with each wall's normal and along-axis.
    dist, s0, H : ndarray (W,)
        The head's distance into each wall, its along-wall coordinate, the half lengths, m.
    r_min, r_max : float
        The range window, m.

    Returns
    -------
    who : ndarray (B,) int
        Each beam's first wall, -1 for none.
    beams : ndarray (W,) int
        How many beams meet each wall first.
    s_lo, s_hi : ndarray (W,)
        The along-wall interval those beams cover, from the head's foot (``t da``), m.
    first, last : ndarray (W,) int
        The first and last beam on each wall.
    """
    n_b, n_w = nd.shape
    who = np.full(n_b, -1, np.int64)
    beams = np.zeros(n_w, np.int64)
    s_lo = np.full(n_w, np.inf)
    s_hi = np.full(n_w, -np.inf)
    first = np.full(n_w, -1, np.int64)
    last = np.full(n_w, -1, np.int64)
    for b in range(n_b):
        w_best, t_best = 0, np.inf
        for w in range(n_w):
            t = dist[w] / nd[b, w] if nd[b, w] > 1e-9 and dist[w] > 0.0 else np.inf
            s_hit = s0[w] + (t if np.isfinite(t) else 0.0) * da[b, w]
            if not abs(s_hit) <= H[w]:
                t = np.inf
            if t < t_best or w == 0:
                w_best, t_best = w, t
        if t_best >= r_min and t_best <= r_max:
            who[b] = w_best
            s = t_best * da[b, w_best]
            beams[w_best] += 1
            if s < s_lo[w_best]:
                s_lo[w_best] = s
            if s > s_hi[w_best]:
                s_hi[w_best] = s
            if first[w_best] < 0:
                first[w_best] = b
            last[w_best] = b
    return who, beams, s_lo, s_hi, first, last


@njit(cache=True, nogil=True)
def _end_kind(k, i, side, edge, nd, da, dist, who, r_min, r_max):  # pragma: no cover - compiled
    """What bounds wall ``i``'s beams at ``edge`` (its along-wall end m, ``side`` -1 low, +1
    high) seen from beam ``k``, the one past it in the fan (compiled): OPEN_EDGE (no such
    beam, or it would not meet the wall's line within ``r_max``, or it meets the wall
    itself), CORNER (it meets another wall), else WALL_END when ``END_BEAMS`` beams see the
    extended line in range past the end by ``END_MARGIN_M``, no more obliquely than
    ``END_MAX_INCIDENCE_DEG`` (:func:`core.detect.extent.ends_seen`), else HIDDEN_END."""
    if k < 0 or k >= nd.shape[0]:
        return OPEN_EDGE
    if not (nd[k, i] > 1e-9 and dist[i] / nd[k, i] <= r_max) or who[k] == i:
        return OPEN_EDGE
    if who[k] >= 0:
        return CORNER
    n_past = 0
    for b in range(nd.shape[0]):
        col = nd[b, i]
        rho = dist[i] / col if col > 1e-3 else np.inf
        if (rho >= r_min and rho <= r_max and col >= _END_COS
                and side * (rho * da[b, i] - edge) > END_MARGIN_M):
            n_past += 1
    return WALL_END if n_past >= END_BEAMS else HIDDEN_END


class FixLevelSonar:
    """The sonar at fix fidelity: :meth:`render` gives a :class:`core.messages.SonarDetection`
    per ping (module docstring), as :class:`sim.sonar.SonarRenderer` gives a frame.

    Parameters
    ----------
    config : SonarConfig or None
        Rate, latency, fan, range and the head's truths (sound speeds, mount yaw).
    rng : numpy.random.Generator
        The simulator's ``sonar`` stream.
    model : FixModel or None
        The error statistics (None: :func:`default_model`).
    min_range_m : float
        The detector's minimum range (returns nearer are the vehicle's own), m.
    """

    def __init__(self, config: SonarConfig | None, rng: np.random.Generator,
                 model: FixModel | None = None, min_range_m: float = 0.8) -> None:
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"FixLevelSonar.rng: expected numpy.random.Generator, got {type(rng).__name__}")
        self.config = cfg = config if config is not None else SonarConfig()
        if not isinstance(cfg, SonarConfig):
            raise ValueError(f"FixLevelSonar.config: expected SonarConfig, got {type(cfg).__name__}")
        self.model = model if model is not None else default_model()
        self._rng = rng
        half = math.radians(cfg.fov_deg) / 2.0
        self.bearings = np.linspace(-half, half, cfg.n_beams)
        c_water = cfg.water_sound_speed if cfg.water_sound_speed is not None else cfg.sound_speed
        self._range_read = cfg.sound_speed / c_water
        self._mount_yaw = math.radians(cfg.mount_yaw_deg)
        self.min_range_m = float(min_range_m)
        self._r_max = cfg.range_start + cfg.n_bins * cfg.bin_m
        self._arrays: tuple | None = None   # (world, wall_arrays(world)) of the last ping

    @property
    def rate_hz(self) -> float:
        return self.config.rate_hz

    @property
    def latency_s(self) -> float:
        return self.config.latency_s

    def render(self, t: float, eta_sonar: np.ndarray, world: World) -> SonarDetection:
        """One ping's detection from the head at ``eta_sonar`` (NED pose (6,), m and rad)."""
        eta = np.asarray(eta_sonar, float)
        # the head's position as two floats (what the world's look-ups and beam_walls read of
        # it, without indexing an array each time)
        p, psi_body = (float(eta[0]), float(eta[1])), float(eta[5])
        psi_h = psi_body + self._mount_yaw
        k = self._range_read
        if self._arrays is None or self._arrays[0] is not world:
            self._arrays = (world, wall_arrays(world))
        # the walls, met in true ranges (the head reads them k times as far)
        met = beam_walls(p, psi_h, world, self.bearings, self.min_range_m / k, self._r_max / k,
                         self._arrays[1])
        wall = world.nearest_wall_ahead(p, psi_body)
        truth = None if wall is None else WallTruth(wall.distance(p), wall.relative_yaw(psi_body))
        rng, m, sound, t = self._rng, self.model, self.config.sound_speed, float(t)
        u = rng.random(10)
        z = rng.standard_normal(8)
        front = [b for b in met if abs(b.psi) < _FRONT]
        if not front:   # nothing but clutter in the fan: a failed search
            pts = max(0, round(m.meta.get("empty_points_mean", 0.0)
                               + m.meta.get("empty_points_sd", 0.0) * z[0]))
            return SonarDetection(t=t, x=math.nan, psi=math.nan, points=int(pts), inliers=0,
                                  truth=truth, sound_speed=sound)
        facing = world.facing_wall(p, psi_h)
        main = next((b for b in front if world.walls[b.index] is facing), front[0])
        c = m.cell(main.x, main.psi, float(eta[4]))
        r = m.row(c)
        if u[0] < r["p_fail"]:
            pts = max(0, round(r["fail_points_mean"] + r["fail_points_sd"] * z[0]))
            inl = min(pts, max(0, round(r["fail_inliers_mean"] + r["fail_inliers_sd"] * z[1])))
            fitted = inl >= 2
            dx = r["x_bias_m"] + (3.0 * r["x_sd_m"] + 0.05) * z[2]
            dpsi = math.radians(r["psi_bias_deg"] + (3.0 * r["psi_sd_deg"] + 2.0) * z[3])
            return SonarDetection(t=t, x=k * main.x + dx if fitted else math.nan,
                                  psi=main.psi + dpsi if fitted else math.nan, points=int(pts),
                                  inliers=int(inl), rms_m=r["rms_m"], truth=truth, sound_speed=sound)
        pool = m.outliers[c[2]]
        if u[0] < r["p_fail"] + r["p_outlier"] and pool.shape[0]:
            near = np.flatnonzero(np.abs(pool[:, 0] - main.x) <= 1.5)
            pick = near if near.size else np.arange(pool.shape[0])
            row = pool[int(pick[min(pick.size - 1, int(u[1] * pick.size))])]
            return SonarDetection(t=t, x=k * main.x + float(row[1]), psi=main.psi + float(row[2]),
                                  points=int(row[3]), inliers=int(row[4]), rms_m=r["rms_m"],
                                  truth=truth, sound_speed=sound)
        # a good fix: the truth plus the cell's errors, drawn from their quantiles with their
        # correlation (a Gaussian copula: correlated normals through the normal CDF)
        # (:func:`_good_fix_nb`, compiled where the model's axes rise)
        tables = m.tables()
        if tables is not None:
            dx, dpsi, f_inl, f_extra, e_lo, e_hi = _good_fix_nb(
                tables[4], tables[3], c[0], c[1], c[2], r["rho"], z[0], z[1], u[6], u[7],
                u[8], u[9])
        else:
            rho = max(-0.99, min(0.99, r["rho"]))
            z_psi = rho * z[0] + math.sqrt(1.0 - rho * rho) * z[1]
            dx = m.draw("x_q", c, _phi(z[0]))
            dpsi = m.draw("psi_q", c, _phi(z_psi))
            f_inl, f_extra = m.draw("inl_q", c, u[6]), m.draw("extra_q", c, u[7])
            e_lo, e_hi = m.draw("lo_q", c, u[8]), m.draw("hi_q", c, u[9])
        x, psi = k * main.x + dx, main.psi + math.radians(dpsi)
        inl = round(min(1.0, max(0.0, f_inl)) * main.beams)
        extra = max(0, round(f_extra))
        # the extent: the beams' interval, its edges as measured there (the fan's edge or
        # range, the wall's end, a corner)
        lo, seen_lo = self._edge(main.s_lo, main.end_lo, -1.0, c, z[4], u[2], e_lo, main)
        hi, seen_hi = self._edge(main.s_hi, main.end_hi, 1.0, c, z[5], u[3], e_hi, main)
        others, points_other = self._second(main, met, x, psi, k, u[4], z[6], z[7], u[5])
        return SonarDetection(t=t, x=x, psi=psi, points=int(inl + extra + points_other),
                              inliers=int(inl), rms_m=r["rms_m"],
                              extent=(k * lo, k * hi) if hi > lo else (k * hi, k * lo),
                              end_seen=(seen_lo, seen_hi), others=others, truth=truth,
                              sound_speed=sound)

    def _edge(self, s: float, kind: int, side: float, c: tuple[int, int, int], z: float,
              u: float, e_open: float, wall: BeamWall | None = None) -> tuple[float, bool]:
        """One end of the extent (``side`` -1 low, +1 high): the beams' edge ``s`` (true m)
        plus the measured error there (at the fan's edge or range ``e_open``, the cell's
        ``lo_q`` or ``hi_q`` drawn; outwards positive at an end or corner), and whether the
        fan sees past it; ``z`` a standard normal, ``u`` a uniform draw."""
        if kind == OPEN_EDGE:
            return s + e_open, bool(u < self.model.end["p_false_end"])
        e = self.model.end[END_KINDS[kind]]
        p = e["p_seen"]
        g = self.model.end_grid() if kind == WALL_END else None
        if g is not None and wall is not None:
            # measured at the nearest end pose: the head's distance and yaw, the end's offset
            # along the wall from the head's foot, on this side (an end is seen or missed
            # ping after ping at a pose: the pooled chance would scatter its misses)
            gx, gpsi, goff, p_seen = g
            i = int(np.abs(gx - wall.x).argmin())
            j = int(np.abs(gpsi - math.degrees(wall.psi)).argmin())
            k = int(np.abs(goff - side * s).argmin())
            q = p_seen[i][j][k][0 if side < 0 else 1]
            if q is not None and math.isfinite(q):
                p = q
        return s + side * (e["s_bias_m"] + e["s_sd_m"] * z), bool(u < p)

    def _second(self, main: BeamWall, met: list[BeamWall], x1: float, psi1: float, k: float,
                u: float, zx: float, zpsi: float, ugap: float
                ) -> tuple[tuple[DetectedLine, ...], int]:
        """The further line (a wall met at an angle across the way) and its points, beside
        the drawn wall line ``x1`` (m, head's), ``psi1`` (rad)."""
        sm = self.model.second
        for b in met:
            if b is main or b.beams < sm["min_beams"]:
                continue
            if abs(wrap(main.psi - b.psi)) < _ACROSS:
                continue
            inl = int(round(sm["inl_per_beam"] * b.beams))
            if u >= sm["p"]:
                return (), inl
            x2 = k * b.x + sm["x_bias_m"] + sm["x_sd_m"] * zx
            psi2 = b.psi + math.radians(sm["psi_bias_deg"] + sm["psi_sd_deg"] * zpsi)
            c1, s1, c2, s2 = math.cos(psi1), math.sin(psi1), math.cos(psi2), math.sin(psi2)
            det = -c1 * s2 + s1 * c2        # |n1 n2| with n = (cos psi, -sin psi)
            if abs(det) < 1e-6:
                return (), 0
            X = (x1 * -s2 + s1 * x2) / det
            Y = (c1 * x2 - c2 * x1) / det
            cs = s1 * X + c1 * Y            # along the wall's line: a = (-n_Y, n_X)
            gap = max(0.0, sm["gap_mean_m"] + sm["gap_sd_m"] * (2.0 * ugap - 1.0) * math.sqrt(3.0))
            return (DetectedLine(x=float(x2), psi=float(psi2), inliers=inl,
                                 angle=wrap(psi1 - psi2), corner=(float(X), float(Y)),
                                 corner_s=float(cs), corner_gap_m=float(gap)),), inl
        return (), 0
