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
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.core.extending import intrinsic

from core.detect.extent import END_BEAMS, END_MARGIN_M, END_MAX_INCIDENCE_DEG
from core.fossen import wrap, wrap_nb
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
    dist, normal = dist.tolist(), normal.tolist()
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
        out.append(BeamWall(i, float(dist[i]), wrap(psi_head - float(normal[i])), int(beams[i]), lo, hi,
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


# ------------------------------------------------------------------ the compiled capture
# One ping of :meth:`FixLevelSonar.render` from arrays (the lockstep stretch's capture,
# sim.simulator.sim_tick_nb, renders it without a break): the walls the beams meet
# (:func:`beam_walls_nb`, the geometry of :func:`beam_walls`), the wall ahead and the wall
# faced (:func:`_nearest_ahead_nb`, :func:`_facing_nb`: sim.world.World's rules) and the
# detection's draws (:func:`_detection_nb`), which :meth:`FixLevelSonar.render` calls too:
# the one rule, two callers. Its numbers go into a fixed layout (:data:`DET_SIZE`), which
# :func:`detection_of` makes into the SonarDetection.

@intrinsic
def _fma(typingctx, a, b, c):  # pragma: no cover - compiled
    """``a * b + c`` rounded once (LLVM's fma: the FMA instruction the BLAS kernels use)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(d, [d, d, d]),
                                            "llvm.fma.f64")
        return builder.call(fn, [context.cast(builder, v, t, types.float64)
                                 for v, t in zip(args, signature.args)])
    return sig, codegen


@njit(cache=True, nogil=True)
def _beam_products_nb(D, V):  # pragma: no cover - compiled
    """``D @ V.T`` ((B, 2) by (W, 2): (B, W)) as numpy's matmul gives it here, to the bit:
    one wall (W = 1) is a matrix-vector product, OpenBLAS's dgemv (``fma(d0, v0, d1 v1)``),
    more are its dgemm (``fma(d1, v1, d0 v0)``): the Haswell kernels' order of their fused
    multiply-adds over the two terms (tests/test_stretch_sim_capture.py checks both against
    numpy on random fans and walls)."""
    n_b, n_w = D.shape[0], V.shape[0]
    out = np.empty((n_b, n_w))
    for b in range(n_b):
        d0, d1 = D[b, 0], D[b, 1]
        for w in range(n_w):
            if n_w == 1:
                out[b, w] = _fma(d0, V[w, 0], d1 * V[w, 1])
            else:
                out[b, w] = _fma(d1, V[w, 1], d0 * V[w, 0])
    return out


#: a wall met, as :func:`beam_walls_nb` writes it (a row of ``met``): :class:`BeamWall`'s
#: index, x, psi, beams, s_lo, s_hi, end_lo, end_hi
MET_WIDTH = 8


@njit(cache=True, nogil=True)
def beam_walls_nb(p0, p1, psi_head, bearings, N, P, A, H, normal, r_min, r_max, met
                  ):  # pragma: no cover - compiled
    """:func:`beam_walls` compiled: the walls the beams meet into ``met`` ((W, 8), a row a
    wall, :data:`MET_WIDTH`), most beams first (a stable sort, as ``list.sort``); returns
    how many, or -1 where an interval ends at a zero (its sign is numpy's reduction's:
    :func:`_beam_walls_signed_zero`, Python's). ``normal``: the walls' normal directions
    (rad, :func:`wall_arrays`'); the other arrays as :func:`_walls_met` takes them."""
    if N.shape[0] == 0:
        return 0
    D = _beam_directions_nb(psi_head, bearings)
    nd = _beam_products_nb(D, N)
    da = _beam_products_nb(D, A)
    dist, found = _walls_met(nd, da, P, N, A, H, p0, p1, r_min, r_max)
    if found is None:
        return -1
    m = 0
    for item in found:
        i = item[0]
        met[m, 0] = i
        met[m, 1] = dist[i]
        met[m, 2] = wrap_nb(psi_head - normal[i])
        met[m, 3] = item[1]
        met[m, 4] = item[2]
        met[m, 5] = item[3]
        met[m, 6] = item[4]
        met[m, 7] = item[5]
        j = m                         # (insertion: a wall after those with as many beams)
        while j > 0 and met[j - 1, 3] < met[j, 3]:
            for c in range(MET_WIDTH):
                met[j - 1, c], met[j, c] = met[j, c], met[j - 1, c]
            j -= 1
        m += 1
    return m


@njit(cache=True, nogil=True)
def _face_distance_nb(F, w, p0, p1):  # pragma: no cover - compiled
    """:meth:`sim.world.Wall.distance` of wall ``w`` (``F``: (W, 4) its ``_face``, nx, ny,
    px, py) from the point (p0, p1), m."""
    return F[w, 0] * (F[w, 2] - p0) + F[w, 1] * (F[w, 3] - p1)


@njit(cache=True, nogil=True)
def _facing_nb(F, normal_m, p0, p1, psi):  # pragma: no cover - compiled
    """:meth:`sim.world.World.facing_wall`'s wall's index (-1: none): the smallest
    ``|relative_yaw|`` among the walls the point is on the water side of. ``normal_m``: the
    walls' ``math.radians(normal_deg)``."""
    best, best_a = -1, np.inf
    for w in range(F.shape[0]):
        if _face_distance_nb(F, w, p0, p1) <= 0.0:
            continue
        a = abs(wrap_nb(psi - normal_m[w]))
        if a < best_a:
            best, best_a = w, a
    return best


#: math.radians(90.0): sim.world.World.nearest_wall_ahead's bound
_AHEAD = math.radians(90.0)


@njit(cache=True, nogil=True)
def _nearest_ahead_nb(F, normal_m, p0, p1, psi):  # pragma: no cover - compiled
    """:meth:`sim.world.World.nearest_wall_ahead`'s wall's index (-1: none)."""
    best, best_d = -1, np.inf
    for w in range(F.shape[0]):
        d = _face_distance_nb(F, w, p0, p1)
        if d <= 0.0 or abs(wrap_nb(psi - normal_m[w])) > _AHEAD:
            continue
        if d < best_d:
            best, best_d = w, d
    return best


#: a detection's numbers (:func:`_detection_nb`, :func:`detection_of`): t s, x m, psi rad,
#: points, inliers, rms_m, the extent (lo, hi) m, end_seen (lo, hi; 1.0/0.0), the further
#: lines (0 or 1) and the line's x, psi, inliers, angle, corner (X, Y), corner_s,
#: corner_gap_m, a truth (1.0/0.0) and its x, psi, the sound speed m/s
(D_T, D_X, D_PSI, D_POINTS, D_INLIERS, D_RMS, D_LO, D_HI, D_SEEN_LO, D_SEEN_HI, D_OTHERS,
 D_OX, D_OPSI, D_OINL, D_OANGLE, D_OCX, D_OCY, D_OCS, D_OGAP, D_TRUTH, D_TX, D_TPSI,
 D_SOUND) = range(23)
DET_SIZE = 23
#: a ping's pre-drawn numbers: ``rng.random(10)`` then ``rng.standard_normal(8)``, the
#: order :meth:`FixLevelSonar.render` draws them (every ping, whatever its outcome)
DRAW_U, DRAW_Z = 10, 8
DRAW_WIDTH = DRAW_U + DRAW_Z

# the capture's tables (:func:`capture_tables`, one float64 array): scalars, then the
# offsets of its arrays
(_S_K, _S_YAW, _S_RMIN, _S_RMAX, _S_SOUND, _S_PFALSE, _S_END, _S_SECOND, _S_EMPTY) = (
    0, 1, 2, 3, 4, 5, 6, 15, 24)
# (the end kinds' p_seen, s_bias_m, s_sd_m at _S_END + 3 (kind - 1); the second line's
# min_beams, inl_per_beam, p, x_bias_m, x_sd_m, psi_bias_deg, psi_sd_deg, gap_mean_m,
# gap_sd_m; the empty search's points' mean and sd)
_SECOND_KEYS = ("min_beams", "inl_per_beam", "p", "x_bias_m", "x_sd_m", "psi_bias_deg",
                "psi_sd_deg", "gap_mean_m", "gap_sd_m")
(_S_NX, _S_NPSI, _S_NPITCH, _S_NQ, _S_NW, _S_NB, _S_GRID, _S_GNX, _S_GNPSI, _S_GNOFF) = range(26, 36)
(_S_XS, _S_PSIS, _S_PITCHES, _S_LEVELS, _S_Q, _S_CELLS, _S_POOLS, _S_WALLS, _S_BEARINGS,
 _S_GX, _S_GPSI, _S_GOFF, _S_GP, _S_POOLAT) = range(36, 50)
_S_HEAD = 50


def capture_tables(sonar: "FixLevelSonar", world: World) -> np.ndarray | None:
    """The arrays :func:`capture_nb` renders a ping of ``sonar`` in ``world`` from, as one
    float64 array: the head's figures, the walls (:func:`wall_arrays`, their faces and
    ``math.radians(normal_deg)``), the fan's bearings and the model's tables (the grid's
    axes, quantile levels and :func:`_good_fix_nb`'s table, every cell's figures in
    :data:`CELL_FIELDS`' order, the outliers' pools, the end and second-line statistics,
    the wall-end grid's chances, NaN where it has none). None where the compiled render
    cannot take the ping: the model's axes or levels not rising (its Python draws), a
    wall twice in the world (the render tells walls apart by identity)."""
    m = sonar.model
    tables = m.tables()
    walls = tuple(world.walls)
    if tables is None or len({id(w) for w in walls}) != len(walls):
        return None
    from sim.world import _face
    xs, psis, pitches, levels, Q = tables
    cells = np.stack([m.cells[f] for f in CELL_FIELDS], axis=-1)
    N, P, A, H, normal = wall_arrays(world)
    F = np.array([_face(w) for w in walls], float).reshape(-1, 4)
    normal_m = np.array([math.radians(w.normal_deg) for w in walls], float)
    W = len(walls)
    wall_block = np.concatenate([N.ravel(), P.ravel(), A.ravel(), H, normal, F.ravel(), normal_m])
    pools = [np.asarray(p, float).reshape(-1, 5) for p in m.outliers]
    pool_at = np.array([(0.0, 0.0)] * len(pools)).reshape(-1, 2)
    at = 0
    for b, p in enumerate(pools):
        pool_at[b] = (at, p.shape[0])
        at += p.shape[0]
    pool_rows = np.concatenate([p.ravel() for p in pools]) if pools else np.zeros(0)
    grid = m.end_grid()
    if grid is None:
        gx = gpsi = goff = np.zeros(0)
        gp = np.zeros(0)
    else:
        gx, gpsi, goff = (np.asarray(a, float) for a in grid[:3])
        gp = np.array([[[[math.nan if v is None else float(v) for v in pair] for pair in row]
                        for row in plane] for plane in grid[3]], float).reshape(
                            gx.size, gpsi.size, goff.size, 2)
    parts = [(_S_XS, xs), (_S_PSIS, psis), (_S_PITCHES, pitches), (_S_LEVELS, levels), (_S_Q, Q),
             (_S_CELLS, cells), (_S_POOLS, pool_rows), (_S_POOLAT, pool_at), (_S_WALLS, wall_block),
             (_S_BEARINGS, sonar.bearings), (_S_GX, gx), (_S_GPSI, gpsi), (_S_GOFF, goff),
             (_S_GP, gp)]
    S = np.zeros(_S_HEAD + sum(np.asarray(a).size for _, a in parts))
    at = _S_HEAD
    for where, a in parts:
        a = np.ascontiguousarray(a, float).ravel()
        S[where] = at
        S[at:at + a.size] = a
        at += a.size
    k = sonar._range_read
    S[_S_K], S[_S_YAW] = k, sonar._mount_yaw
    S[_S_RMIN], S[_S_RMAX] = sonar.min_range_m / k, sonar._r_max / k
    S[_S_SOUND] = sonar.config.sound_speed
    S[_S_PFALSE] = m.end["p_false_end"]
    for kind, name in END_KINDS.items():
        e = m.end[name]
        S[_S_END + 3 * (kind - 1):_S_END + 3 * kind] = (e["p_seen"], e["s_bias_m"], e["s_sd_m"])
    S[_S_SECOND:_S_SECOND + 9] = [m.second[key] for key in _SECOND_KEYS]
    S[_S_EMPTY] = m.meta.get("empty_points_mean", 0.0)
    S[_S_EMPTY + 1] = m.meta.get("empty_points_sd", 0.0)
    S[_S_NX], S[_S_NPSI], S[_S_NPITCH], S[_S_NQ] = xs.size, psis.size, pitches.size, levels.size
    S[_S_NW], S[_S_NB] = W, sonar.bearings.size
    S[_S_GRID] = 0.0 if grid is None else 1.0
    S[_S_GNX], S[_S_GNPSI], S[_S_GNOFF] = gx.size, gpsi.size, goff.size
    return S


@njit(cache=True, nogil=True)
def _part(S, where, size):  # pragma: no cover - compiled
    """The ``size`` items of :func:`capture_tables`' array at its offset ``S[where]``."""
    a = np.int64(S[where])
    return S[a:a + size]


@njit(cache=True, nogil=True)
def _walls_of(S):  # pragma: no cover - compiled
    """The walls' N, P, A (W, 2), H, normal (W,), faces F (W, 4), normal_m (W,)."""
    W = np.int64(S[_S_NW])
    b = _part(S, _S_WALLS, 13 * W)
    return (b[0:2 * W].reshape((W, 2)), b[2 * W:4 * W].reshape((W, 2)),
            b[4 * W:6 * W].reshape((W, 2)), b[6 * W:7 * W], b[7 * W:8 * W],
            b[8 * W:12 * W].reshape((W, 4)), b[12 * W:13 * W])


@njit(cache=True, nogil=True)
def _above0(v):  # pragma: no cover - compiled
    """Python's ``max(0.0, v)``: ``v`` where it is above 0, else 0.0 (-0.0 and NaN too)."""
    return v if v > 0.0 else 0.0


@njit(cache=True, nogil=True)
def _edge_nb(S, s, kind, side, z, u, e_open, wx, wpsi):  # pragma: no cover - compiled
    """One end of the extent (``side`` -1 low, +1 high; :meth:`FixLevelSonar._edge`'s rule):
    the beams' edge ``s`` (true m) plus the measured error there (``e_open`` at the fan's
    edge or range; the end kind's bias and spread at a wall's end or corner, outwards
    positive), and whether the fan sees past it (1.0/0.0): at a wall's end with the
    chance measured at the nearest end pose of the grid (the wall's distance ``wx`` m and
    yaw ``wpsi`` rad, the end's offset), else the kind's pooled chance."""
    if kind == OPEN_EDGE:
        return s + e_open, 1.0 if u < S[_S_PFALSE] else 0.0
    e = _S_END + 3 * (kind - 1)
    p = S[e]
    if kind == WALL_END and S[_S_GRID] != 0.0:
        nx, npsi, noff = np.int64(S[_S_GNX]), np.int64(S[_S_GNPSI]), np.int64(S[_S_GNOFF])
        i = _argmin_abs(_part(S, _S_GX, nx), wx)
        j = _argmin_abs(_part(S, _S_GPSI, npsi), math.degrees(wpsi))
        k = _argmin_abs(_part(S, _S_GOFF, noff), side * s)
        q = _part(S, _S_GP, nx * npsi * noff * 2)[((i * npsi + j) * noff + k) * 2
                                                   + (0 if side < 0 else 1)]
        if math.isfinite(q):
            p = q
    return s + side * (S[e + 1] + S[e + 2] * z), 1.0 if u < p else 0.0


@njit(cache=True, nogil=True)
def _argmin_abs(a, v):  # pragma: no cover - compiled
    """``int(np.abs(a - v).argmin())``: the first index of the smallest distance (a NaN
    distance: the first NaN's, as argmin)."""
    best, d_best = 0, abs(a[0] - v)
    if d_best != d_best:
        return 0
    for i in range(1, a.shape[0]):
        d = abs(a[i] - v)
        if d != d:
            return i
        if d < d_best:
            best, d_best = i, d
    return best


@njit(cache=True, nogil=True)
def _second_nb(S, met, n_met, f_main, x1, psi1, k, u, zx, zpsi, ugap, out
               ):  # pragma: no cover - compiled
    """The further line (:meth:`FixLevelSonar._second`'s rule: a wall met at an angle across
    the way, beside the drawn wall line ``x1`` m, ``psi1`` rad) into ``out``'s
    :data:`D_OTHERS` ...; returns its points."""
    sm = _S_SECOND
    for f in range(n_met):
        if f == f_main or met[f, 3] < S[sm]:
            continue
        if abs(wrap_nb(met[f_main, 2] - met[f, 2])) < _ACROSS:
            continue
        inl = round(S[sm + 1] * met[f, 3])
        if u >= S[sm + 2]:
            return inl
        x2 = k * met[f, 1] + S[sm + 3] + S[sm + 4] * zx
        psi2 = met[f, 2] + math.radians(S[sm + 5] + S[sm + 6] * zpsi)
        c1, s1, c2, s2 = math.cos(psi1), math.sin(psi1), math.cos(psi2), math.sin(psi2)
        det = -c1 * s2 + s1 * c2
        if abs(det) < 1e-6:
            return 0
        X = (x1 * -s2 + s1 * x2) / det
        Y = (c1 * x2 - c2 * x1) / det
        out[D_OTHERS] = 1.0
        out[D_OX] = x2
        out[D_OPSI] = psi2
        out[D_OINL] = inl
        out[D_OANGLE] = wrap_nb(psi1 - psi2)
        out[D_OCX] = X
        out[D_OCY] = Y
        out[D_OCS] = s1 * X + c1 * Y
        out[D_OGAP] = _above0(S[sm + 7] + S[sm + 8] * (2.0 * ugap - 1.0) * math.sqrt(3.0))
        return inl
    return 0


@njit(cache=True, nogil=True)
def _detection_nb(S, met, n_met, facing, pitch, t, u, z, out):  # pragma: no cover - compiled
    """A ping's detection (:meth:`FixLevelSonar.render`'s draws, module docstring) into
    ``out`` (:data:`DET_SIZE`, all but the truth): from the walls met (``met[:n_met]``,
    :func:`beam_walls_nb`'s rows), the index of the wall faced (``facing``, -1: none), the
    head's pitch (rad), the capture time ``t`` s and the ping's draws ``u`` (10 uniform),
    ``z`` (8 standard normal)."""
    k = S[_S_K]
    out[D_T] = t
    out[D_RMS] = np.nan
    out[D_LO] = np.nan
    out[D_HI] = np.nan
    out[D_SEEN_LO] = 0.0
    out[D_SEEN_HI] = 0.0
    out[D_OTHERS] = 0.0
    for c in range(D_OX, D_OGAP + 1):
        out[c] = np.nan
    out[D_SOUND] = S[_S_SOUND]
    f_main = -1
    for f in range(n_met):            # the front walls: the faced one, else the first
        if abs(met[f, 2]) < _FRONT:
            if f_main < 0 or (met[f, 0] == facing and met[f_main, 0] != facing):
                f_main = f
            if met[f, 0] == facing:
                break
    if f_main < 0:                    # nothing but clutter in the fan: a failed search
        out[D_X] = np.nan
        out[D_PSI] = np.nan
        pts = round(S[_S_EMPTY] + S[_S_EMPTY + 1] * z[0])
        out[D_POINTS] = pts if pts > 0 else 0
        out[D_INLIERS] = 0
        return
    mx, mpsi, mbeams = met[f_main, 1], met[f_main, 2], met[f_main, 3]
    nx, npsi, npitch, nq = (np.int64(S[_S_NX]), np.int64(S[_S_NPSI]), np.int64(S[_S_NPITCH]),
                            np.int64(S[_S_NQ]))
    levels = _part(S, _S_LEVELS, nq)
    ci, cj, ck = _cell_nb(_part(S, _S_XS, nx), _part(S, _S_PSIS, npsi),
                          _part(S, _S_PITCHES, npitch), mx, mpsi, pitch)
    nf = len(CELL_FIELDS)
    r = _part(S, _S_CELLS, nx * npsi * npitch * nf)[((ci * npsi + cj) * npitch + ck) * nf:][:nf]
    p_fail, p_outlier, rms = r[0], r[5], r[19]
    if u[0] < p_fail:
        pts = round(r[1] + r[2] * z[0])
        pts = pts if pts > 0 else 0
        inl = round(r[3] + r[4] * z[1])
        inl = inl if inl > 0 else 0
        inl = inl if inl < pts else pts
        dx = r[6] + (3.0 * r[7] + 0.05) * z[2]
        dpsi = math.radians(r[8] + (3.0 * r[9] + 2.0) * z[3])
        out[D_X] = k * mx + dx if inl >= 2 else np.nan
        out[D_PSI] = mpsi + dpsi if inl >= 2 else np.nan
        out[D_POINTS] = pts
        out[D_INLIERS] = inl
        out[D_RMS] = rms
        return
    pa = _part(S, _S_POOLAT, 2 * npitch)
    p0, n_pool = np.int64(pa[2 * ck]), np.int64(pa[2 * ck + 1])
    if u[0] < p_fail + p_outlier and n_pool:
        pool = _part(S, _S_POOLS, 5 * (p0 + n_pool))[5 * p0:].reshape((n_pool, 5))
        n_near = 0
        for i in range(n_pool):
            if abs(pool[i, 0] - mx) <= 1.5:
                n_near += 1
        n_pick = n_near if n_near else n_pool
        at = int(u[1] * n_pick)
        at = at if at < n_pick - 1 else n_pick - 1
        row = at
        if n_near:                    # the at-th of the near ones
            seen = -1
            for i in range(n_pool):
                if abs(pool[i, 0] - mx) <= 1.5:
                    seen += 1
                    if seen == at:
                        row = i
                        break
        out[D_X] = k * mx + pool[row, 1]
        out[D_PSI] = mpsi + pool[row, 2]
        out[D_POINTS] = int(pool[row, 3])
        out[D_INLIERS] = int(pool[row, 4])
        out[D_RMS] = rms
        return
    # a good fix: the truth plus the cell's errors (a Gaussian copula, :func:`_good_fix_nb`)
    Q = _part(S, _S_Q, nx * npsi * npitch * 6 * nq).reshape((nx, npsi, npitch, 6, nq))
    dx, dpsi, f_inl, f_extra, e_lo, e_hi = _good_fix_nb(Q, levels, ci, cj, ck, r[10], z[0],
                                                        z[1], u[6], u[7], u[8], u[9])
    x, psi = k * mx + dx, mpsi + math.radians(dpsi)
    fi = _above0(f_inl)
    inl = round((fi if fi < 1.0 else 1.0) * mbeams)
    extra = round(f_extra)
    extra = extra if extra > 0 else 0
    lo, seen_lo = _edge_nb(S, met[f_main, 4], np.int64(met[f_main, 6]), -1.0, z[4], u[2], e_lo,
                           mx, mpsi)
    hi, seen_hi = _edge_nb(S, met[f_main, 5], np.int64(met[f_main, 7]), 1.0, z[5], u[3], e_hi,
                           mx, mpsi)
    points_other = _second_nb(S, met, n_met, f_main, x, psi, k, u[4], z[6], z[7], u[5], out)
    out[D_X] = x
    out[D_PSI] = psi
    out[D_POINTS] = inl + extra + points_other
    out[D_INLIERS] = inl
    out[D_RMS] = rms
    if hi > lo:
        out[D_LO], out[D_HI] = k * lo, k * hi
    else:
        out[D_LO], out[D_HI] = k * hi, k * lo
    out[D_SEEN_LO] = seen_lo
    out[D_SEEN_HI] = seen_hi


@njit(cache=True, nogil=True)
def capture_nb(S, pose, t, u, z, out):  # pragma: no cover - compiled
    """One ping of :meth:`FixLevelSonar.render` from the head's ``pose`` (6,), NED m and rad,
    at ``t`` s with its draws ``u`` (10), ``z`` (8), compiled from :func:`capture_tables`'
    ``S``: the walls its beams meet (:func:`beam_walls_nb`), the wall ahead for the truth
    and the wall faced, the detection (:func:`_detection_nb`) into ``out``
    (:data:`DET_SIZE`). Returns 0, or -1 having written nothing the caller may use (a
    beams' interval ending at a zero: the ping is Python's, :meth:`FixLevelSonar.render`)."""
    p0, p1, psi_body = pose[0], pose[1], pose[5]
    psi_h = psi_body + S[_S_YAW]
    N, P, A, H, normal, F, normal_m = _walls_of(S)
    met = np.empty((N.shape[0], MET_WIDTH))
    n_met = beam_walls_nb(p0, p1, psi_h, _part(S, _S_BEARINGS, np.int64(S[_S_NB])), N, P, A, H,
                          normal, S[_S_RMIN], S[_S_RMAX], met)
    if n_met < 0:
        return -1
    w = _nearest_ahead_nb(F, normal_m, p0, p1, psi_body)
    if w >= 0:
        out[D_TRUTH] = 1.0
        out[D_TX] = _face_distance_nb(F, w, p0, p1)
        out[D_TPSI] = wrap_nb(psi_body - normal_m[w])
    else:
        out[D_TRUTH] = 0.0
        out[D_TX] = np.nan
        out[D_TPSI] = np.nan
    _detection_nb(S, met, n_met, _facing_nb(F, normal_m, p0, p1, psi_h), pose[4], t, u, z, out)
    return 0


def detection_of(d: np.ndarray) -> SonarDetection:
    """The :class:`core.messages.SonarDetection` of a detection's numbers (:data:`DET_SIZE`,
    :func:`_detection_nb`'s layout): the object :meth:`FixLevelSonar.render` hands over,
    field for field."""
    v = d.tolist()
    others = () if not v[D_OTHERS] else (DetectedLine(
        x=v[D_OX], psi=v[D_OPSI], inliers=int(v[D_OINL]), angle=v[D_OANGLE],
        corner=(v[D_OCX], v[D_OCY]), corner_s=v[D_OCS], corner_gap_m=v[D_OGAP]),)
    return SonarDetection(t=v[D_T], x=v[D_X], psi=v[D_PSI], points=int(v[D_POINTS]),
                          inliers=int(v[D_INLIERS]), rms_m=v[D_RMS], extent=(v[D_LO], v[D_HI]),
                          end_seen=(v[D_SEEN_LO] != 0.0, v[D_SEEN_HI] != 0.0), others=others,
                          truth=WallTruth(v[D_TX], v[D_TPSI]) if v[D_TRUTH] else None,
                          sound_speed=v[D_SOUND])


def detection_numbers(det: SonarDetection, out: np.ndarray) -> bool:
    """A fix-level detection's numbers into ``out`` (:data:`DET_SIZE`), :func:`detection_of`'s
    inverse; False (nothing written that counts) for one the layout cannot hold (more than
    one further line, a source not the fix-level sonar's)."""
    if type(det) is not SonarDetection or len(det.others) > 1 or det.source != "sim-fix":
        return False
    out[D_T:D_RMS + 1] = (det.t, det.x, det.psi, det.points, det.inliers, det.rms_m)
    out[D_LO], out[D_HI] = det.extent
    out[D_SEEN_LO], out[D_SEEN_HI] = (1.0 if det.end_seen[0] else 0.0), (1.0 if det.end_seen[1] else 0.0)
    out[D_OTHERS] = len(det.others)
    if det.others:
        o = det.others[0]
        out[D_OX:D_OGAP + 1] = (o.x, o.psi, o.inliers, o.angle, o.corner[0], o.corner[1],
                                o.corner_s, o.corner_gap_m)
    else:
        out[D_OX:D_OGAP + 1] = math.nan
    tr = det.truth
    out[D_TRUTH:D_TPSI + 1] = (0.0, math.nan, math.nan) if tr is None else (1.0, tr.x, tr.psi)
    out[D_SOUND] = det.sound_speed
    return True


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
        #: the pings' draws drawn ahead (:meth:`draw_ahead`): rows of :data:`DRAW_WIDTH`
        #: (the ping's ``random(10)`` then ``standard_normal(8)``), the first ``_ahead_at``
        #: taken
        self._ahead = np.zeros((0, DRAW_WIDTH))
        self._ahead_at = 0
        #: (world, capture_tables(self, world)) of the last ask (:meth:`tables_for`)
        self._tables: tuple = (None, None)

    @property
    def rate_hz(self) -> float:
        return self.config.rate_hz

    @property
    def latency_s(self) -> float:
        return self.config.latency_s

    def draw_ahead(self, pings: int) -> np.ndarray:
        """At least ``pings`` pings' draws drawn ahead and not yet taken, as rows
        (:data:`DRAW_WIDTH`: the ping's ``random(10)`` then ``standard_normal(8)`` from the
        sonar's stream, in the order :meth:`render` draws them, so a ping takes the same
        numbers drawn ahead or at its time): the rows not taken, a view. The stretch's
        compiled capture takes them (``sim.simulator.sim_tick_nb``) and :meth:`take_ahead`
        marks them taken."""
        left = self._ahead.shape[0] - self._ahead_at
        if left < pings:
            rng = self._rng
            new = np.empty((self._ahead.shape[0] - self._ahead_at + max(pings - left, 8),
                            DRAW_WIDTH))
            new[:left] = self._ahead[self._ahead_at:]
            for i in range(left, new.shape[0]):
                new[i, :DRAW_U] = rng.random(DRAW_U)
                new[i, DRAW_U:] = rng.standard_normal(DRAW_Z)
            self._ahead, self._ahead_at = new, 0
        return self._ahead[self._ahead_at:]

    def take_ahead(self, n: int) -> None:
        """The first ``n`` rows :meth:`draw_ahead` returned taken (pings rendered from them)."""
        if not 0 <= n <= self._ahead.shape[0] - self._ahead_at:
            raise ValueError(f"take_ahead: {n} of {self._ahead.shape[0] - self._ahead_at} rows")
        self._ahead_at += int(n)

    def _draws(self) -> tuple[np.ndarray, np.ndarray]:
        """The next ping's draws (u (10), z (8)): the next row drawn ahead, else drawn now."""
        at = self._ahead_at
        if at < self._ahead.shape[0]:
            self._ahead_at = at + 1
            row = self._ahead[at]
            return row[:DRAW_U], row[DRAW_U:]
        rng = self._rng
        return rng.random(DRAW_U), rng.standard_normal(DRAW_Z)

    def tables_for(self, world: World) -> np.ndarray | None:
        """:func:`capture_tables` of this sonar in ``world`` (made once a world), or None."""
        if self._tables[0] is not world:
            self._tables = (world, capture_tables(self, world))
        return self._tables[1]

    def render(self, t: float, eta_sonar: np.ndarray, world: World) -> SonarDetection:
        """One ping's detection from the head at ``eta_sonar`` (NED pose (6,), m and rad):
        the walls met (:func:`beam_walls`), then the draws of :func:`_detection_nb` (the
        stretch's compiled capture's, :func:`capture_nb`), or of the model's Python draws
        where it has no compiled tables (:func:`capture_tables` None)."""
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
        m, sound, t = self.model, self.config.sound_speed, float(t)
        u, z = self._draws()
        S = self.tables_for(world)
        if S is not None:             # the compiled draws (the stretch's capture's rule)
            facing = world.facing_wall(p, psi_h)
            rows = np.array([(b.index, b.x, b.psi, b.beams, b.s_lo, b.s_hi, b.end_lo, b.end_hi)
                             for b in met], float).reshape(-1, MET_WIDTH)
            fi = -1 if facing is None else next(i for i, w in enumerate(world.walls) if w is facing)
            out = np.empty(DET_SIZE)
            if truth is None:
                out[D_TRUTH:D_TPSI + 1] = (0.0, math.nan, math.nan)
            else:
                out[D_TRUTH:D_TPSI + 1] = (1.0, truth.x, truth.psi)
            _detection_nb(S, rows, rows.shape[0], fi, float(eta[4]), t, u, z, out)
            return detection_of(out)
        u, z = u.tolist(), z.tolist()   # (Python floats: the compiled draws' types)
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
