"""What a fitted wall line covers: its visible extent along the wall, whether the fan sees
past either end, and further lines among the leftover returns (a second wall, a corner).

Sonar frame {s}: X forward, Y starboard. A line is ``n . p = c`` with ``|n| = 1``, ``c >= 0``
(``n`` points from the sonar into the wall). Along the wall the coordinate is

    s = a . p,     a = z x n = (-n_Y, n_X)

which is the wall frame's y axis seen from the sonar (docs/ARCHITECTURE.md), so ``s``
grows in the direction a positive ``ydot_d`` moves the vehicle, and ``s = 0`` is the foot of
the perpendicular from the sonar onto the wall.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from core.blas import gemv
from core.fossen import wrap

#: a return counts as on the line within this many inlier tolerances
ON_LINE_TOLS = 3.0
#: beams just past an end that must all miss the line for the end to count as seen
END_BEAMS = 3
#: a beam's hit on the extended line must lie at least this far past the end, m
END_MARGIN_M = 0.1
#: beams meeting the extended line more obliquely than this tell nothing about an end (weak
#: grazing returns go missing where the wall goes on), deg from the wall's normal
END_MAX_INCIDENCE_DEG = 60.0
#: the extent leaves out this many extreme inliers at each end (stray returns on the line)
EXTENT_TRIM = 2

# What a further line must be to be reported as a wall across the way (:func:`across_the_way`)
#: a line within this of parallel to the wall is not a wall across the way, deg
SECOND_MIN_ANGLE_DEG = 30.0
#: returns nearer the head than this (their median range) are clutter, not a wall: the
#: engine's default standoff (core.control.DEFAULT_STANDOFF_M; a test holds them equal),
#: or the detector's ``min_range_m`` if that is farther, m
SECOND_NEAR_FIELD_M = 1.0
#: the corner may lie this far outside the fan (its reach and bearing span), m
SECOND_CORNER_MARGIN_M = 1.0
#: the corner may lie this far inside the wall's visible extent, and a line's returns, seen
#: along their beams, this far inside it, m (the extent's trimmed inliers, the line's spread)
SECOND_END_TOL_M = 0.5
#: at least this share of a line's returns must lie in beams past the wall's visible end
SECOND_PAST_END_SHARE = 0.9
#: a line's returns must come within this of its corner (plus how far the corner lies
#: outside the fan), m: the engine's corner gap (core.engine.CORNER_GAP_M)
SECOND_GAP_M = 0.5


@dataclass(frozen=True, slots=True, eq=False)
class WallLine:
    """A further line among the returns the wall's line leaves (a second wall).

    Attributes
    ----------
    x : float
        Distance from the sonar to this line, m.
    psi : float
        Yaw relative to this line's normal, rad (as ``WallFix.psi``).
    inliers : int
        Returns within the inlier tolerance of it.
    angle : float
        ``wrap(psi_wall - psi)``, rad: the turn from the wall's normal to this line's normal
        (+pi/2 for an inner corner ahead in +s, -pi/2 for one in -s).
    corner : (float, float)
        Where this line meets the wall's line, sonar frame (X, Y), m (NaN if parallel).
    corner_s : float
        The corner's along-wall coordinate ``s`` on the wall's line, m (NaN if parallel).
    corner_gap_m : float
        Distance from the corner to this line's nearest inlier, m: small when the line is a
        wall that really meets the first one there (NaN if parallel).
    inlier_mask : ndarray, shape (N,), bool
        Which first-return points belong to this line.
    """

    x: float
    psi: float
    inliers: int
    angle: float
    corner: tuple[float, float]
    corner_s: float
    corner_gap_m: float
    inlier_mask: np.ndarray

    @property
    def inner_corner_side(self) -> int:
        """+1 or -1: the side (sign of s) on which this line closes an inner corner with the
        wall (its normal points that way along the wall), 0 if it does not."""
        if not math.isfinite(self.corner_s):
            return 0
        side = 1 if math.sin(self.angle) > 0.0 else -1
        return side if side * self.corner_s > 0.0 else 0


def along_axis(n: np.ndarray) -> np.ndarray:
    """The along-wall unit vector ``a = z x n`` in {s}, shape (2,)."""
    return np.array([-float(n[1]), float(n[0])])


def visible_extent(points: np.ndarray, mask: np.ndarray, n: np.ndarray, trim: int = EXTENT_TRIM
                   ) -> tuple[float, float]:
    """(s_min, s_max), m: the interval along the wall covered by the inlier returns, leaving
    out the ``EXTENT_TRIM`` extreme ones at each end, so a stray return that happens to lie
    on the line far past the wall's end does not stretch it (with fewer than
    ``2 EXTENT_TRIM + 1`` inliers: all of them).

    Parameters
    ----------
    points : ndarray, shape (N, 2), m;  mask : ndarray, shape (N,), bool;  n : line normal (2,)
    trim : int
        Inliers left out at each end (a scanning sonar's sweep of a dozen beams: 0).
    """
    if not mask.any():
        return math.nan, math.nan
    s = np.sort(points[mask] @ along_axis(n))
    k = trim if s.size > 2 * trim else 0
    return float(s[k]), float(s[s.size - 1 - k])


def beam_directions(bearings: np.ndarray) -> np.ndarray:
    """Unit direction ``(cos b, sin b)`` of every beam in {s}, shape (n_beams, 2) float64,
    read-only: made once for a fan and kept while the frames' bearings stay the same
    (looked up by value, a few fans at most: a frame decoded from a recording brings its own
    array; the detector's beam limit makes a second fan).

    Parameters
    ----------
    bearings : ndarray, shape (n_beams,), float64, rad
    """
    key = bearings.tobytes()
    d = _DIRECTIONS.get(key)
    if d is None:
        d = np.stack([np.cos(bearings), np.sin(bearings)], axis=1)
        d.flags.writeable = False
        if len(_DIRECTIONS) >= 8:
            _DIRECTIONS.clear()
        _DIRECTIONS[key] = d
    return d


#: fans' beam directions by their bearings' bytes (:func:`beam_directions`)
_DIRECTIONS: dict[bytes, np.ndarray] = {}
_NO_MASK = np.zeros(0, np.bool_)


def beam_ranges(points: np.ndarray, bearings: np.ndarray, elsewhere: np.ndarray | None = None
                ) -> np.ndarray:
    """First-return range of every beam, m, shape (n_beams,): NaN where a beam had none, and
    -inf where its return belongs to another fitted line (``elsewhere``, (N,) bool).

    Each return is put on the beam whose bearing is nearest its own (``atan2(Y, X)``), its
    range ``hypot(X, Y)``; of two returns on one beam the later one's. Compiled
    (:func:`_beam_ranges_nb`); tests/detect_reference.py's ``beam_ranges_numpy`` is the
    readable reference (a test compares the two)."""
    p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
    b = np.ascontiguousarray(bearings, dtype=np.float64).view()
    b.flags.writeable = False     # one compiled signature whether the frame's array is or not
    if elsewhere is None:
        return _beam_ranges_nb(p, b, _NO_MASK, False)
    return _beam_ranges_nb(p, b, np.ascontiguousarray(elsewhere, dtype=np.bool_), True)


@njit(cache=True, nogil=True)
def _beam_ranges_nb(p, bearings, elsewhere, use_elsewhere):  # pragma: no cover - compiled
    """Compiled :func:`beam_ranges`: p (N, 2) float64, bearings (M,) float64 ascending,
    elsewhere (N,) bool (read when ``use_elsewhere``). Returns (M,) float64."""
    M = bearings.shape[0]
    out = np.full(M, np.nan)
    if p.shape[0] == 0 or M == 0:
        return out
    last = M - 1
    for i in range(p.shape[0]):
        pb = math.atan2(p[i, 1], p[i, 0])
        k = min(max(np.searchsorted(bearings, pb), 0), last)
        k0 = max(k - 1, 0)
        j = k if abs(bearings[k] - pb) < abs(bearings[k0] - pb) else k0
        out[j] = -math.inf if use_elsewhere and elsewhere[i] else math.hypot(p[i, 0], p[i, 1])
    return out


def ray_ranges(points: np.ndarray, origins: np.ndarray, point_beam: np.ndarray,
               elsewhere: np.ndarray | None = None) -> np.ndarray:
    """First-return range of every beam of a scanning sonar's sweep, m, shape (n_beams,), from
    where its ray began: each return's beam known (``point_beam``, (N,) indices into the
    beams, -1: none), its range the distance from that beam's ``origins`` row ((n_beams, 2), m,
    the head at the beam's capture time in the sweep's sonar frame); NaN where a beam had none,
    -inf where its return belongs to another fitted line (``elsewhere``, (N,) bool)."""
    out = np.full(origins.shape[0], math.nan)
    k = np.asarray(point_beam, dtype=np.int64)
    ok = k >= 0
    if points.shape[0] == 0 or not ok.any():
        return out
    o = origins[np.maximum(k, 0)]
    r = np.hypot(points[:, 0] - o[:, 0], points[:, 1] - o[:, 1])
    if elsewhere is not None:
        r = np.where(elsewhere, -math.inf, r)
    out[k[ok]] = r[ok]
    return out


def ends_seen(n: np.ndarray, c: float, extent: tuple[float, float], ranges: np.ndarray,
              bearings: np.ndarray, r_min: float, r_max: float, tol: float,
              n_beams: int = END_BEAMS, origins: np.ndarray | None = None) -> tuple[bool, bool]:
    """Whether the fan sees past the (low, high) end of the visible extent.

    ``origins`` ((n_beams, 2), m; None: every ray from the sonar): where each beam's ray began,
    a scanning sonar's head at the beam's capture time in the sweep's frame (a moving head's
    rays do not start where the sweep's frame is: 0.1 m apart after 0.5 s at 0.2 m/s, as much
    as ``END_MARGIN_M``), with ``ranges`` measured from there (:func:`ray_ranges`).

    An end counts as seen when the ``n_beams`` (``END_BEAMS``) beams nearest past it whose ray
    would meet
    the extended line inside ``[r_min, r_max]`` all miss it: no return there (absent), or a
    first return off the line or on another fitted line (something else, e.g. the wall
    across a corner, which near the corner is hardly nearer than the extended line).
    Beams whose ray would meet the line out of range or more obliquely than
    ``END_MAX_INCIDENCE_DEG`` (grazing returns go missing where the wall goes on), or no
    beams past the end at all (the line runs to the edge of the fan), tell nothing: not seen.

    The products with the line's normal and along-axis are numpy's (BLAS: their last bit
    is the kernel's, not a float sum's); the rest is compiled (:func:`_ends_seen_nb`).
    tests/detect_reference.py's ``ends_seen_numpy`` is the readable reference (a test
    compares the two).
    """
    if not (math.isfinite(extent[0]) and math.isfinite(extent[1])):
        return False, False
    a = along_axis(n)
    d = beam_directions(np.ascontiguousarray(bearings, dtype=np.float64))
    nd, da = d @ n, d @ a
    if origins is None:
        c_o, s_o, has_o = np.full(nd.shape[0], float(c)), nd, False
    else:
        c_o, s_o, has_o = c - origins @ n, origins @ a, True
    lo, hi = _ends_seen_nb(nd, da, c_o, s_o, has_o, np.ascontiguousarray(ranges, np.float64),
                           float(extent[0]), float(extent[1]), float(r_min), float(r_max),
                           ON_LINE_TOLS * tol, _COS_MAX_INCIDENCE, END_MARGIN_M, int(n_beams))
    return bool(lo), bool(hi)


_COS_MAX_INCIDENCE = math.cos(math.radians(END_MAX_INCIDENCE_DEG))


@njit(cache=True, nogil=True)
def _ends_seen_nb(nd, da, c_o, s_o, has_o, ranges, lo, hi, r_min, r_max, on_tol, cos_max,
                  margin, n_beams):  # pragma: no cover - compiled
    """Compiled :func:`ends_seen` after its products: each beam's ``n . d`` (``nd``), ``a . d``
    (``da``), the line's offset seen from the ray's start (``c_o``) and, with ``has_o``, the
    start's along coordinate (``s_o``); all (M,) float64. Returns (low seen, high seen)."""
    M = nd.shape[0]
    rho = np.empty(M)
    s_hit = np.empty(M)
    usable = np.empty(M, np.bool_)
    off = np.empty(M, np.bool_)
    for i in range(M):
        rho[i] = c_o[i] / nd[i] if nd[i] > 1e-3 else math.inf
        s_hit[i] = s_o[i] + rho[i] * da[i] if has_o else rho[i] * da[i]
        usable[i] = rho[i] >= r_min and rho[i] <= r_max and nd[i] >= cos_max
        off[i] = not abs(ranges[i] - rho[i]) <= on_tol      # NaN range (absent) counts as off
    seen = [False, False]
    for e in range(2):
        side, lim = (-1.0, lo) if e == 0 else (1.0, hi)
        idx = np.empty(M, np.int64)
        m = 0
        for i in range(M):
            if usable[i] and side * (s_hit[i] - lim) > margin:
                idx[m] = i
                m += 1
        if m < n_beams:
            continue
        key = np.empty(m)
        for q in range(m):
            key[q] = side * s_hit[idx[q]]
        order = np.argsort(key)
        ok = True
        for q in range(n_beams):
            ok = ok and off[idx[order[q]]]
        seen[e] = ok
    return seen[0], seen[1]


def extent_and_ends(points: np.ndarray, mask: np.ndarray, n: np.ndarray, c: float,
                    bearings: np.ndarray, elsewhere: np.ndarray | None, r_min: float,
                    r_max: float, tol: float, trim: int = EXTENT_TRIM,
                    n_beams: int = END_BEAMS) -> tuple[tuple[float, float], tuple[bool, bool]]:
    """An imaging frame's :func:`visible_extent` of the line ``n . p = c`` and the
    :func:`ends_seen` of it on the :func:`beam_ranges` of every beam (rays from the sonar),
    in one compiled call (:func:`_extent_and_ends_nb`): what
    :meth:`core.detect.WallDetector.detect_points` asks of each frame, with the same
    results as the three calls (the products with the normal and the along-axis are
    numpy's BLAS products, :func:`core.blas.gemv`).

    Parameters
    ----------
    points : ndarray, shape (N, 2), float64, m;  mask : ndarray, shape (N,), bool, at least
    two inliers;  n : ndarray, shape (2,), float64, the line's unit normal;  c : its offset, m
    bearings : ndarray, shape (M,), float64, rad, ascending, M >= 2
    elsewhere : ndarray, shape (N,), bool, or None (as :func:`beam_ranges`)
    r_min, r_max, tol, n_beams : as :func:`ends_seen`;  trim : as :func:`visible_extent`

    Returns
    -------
    ((s_min, s_max), (low end seen, high end seen))
    """
    d = beam_directions(bearings)
    b = bearings.view()
    b.flags.writeable = False     # one compiled signature whether the frame's array is or not
    if elsewhere is None:
        got = _extent_and_ends_nb(points, mask, n, float(c), d, b, _NO_MASK, False,
                                  float(r_min), float(r_max), ON_LINE_TOLS * tol,
                                  _COS_MAX_INCIDENCE, END_MARGIN_M, int(trim), int(n_beams))
    else:
        got = _extent_and_ends_nb(points, mask, n, float(c), d, b, elsewhere, True,
                                  float(r_min), float(r_max), ON_LINE_TOLS * tol,
                                  _COS_MAX_INCIDENCE, END_MARGIN_M, int(trim), int(n_beams))
    return (got[0], got[1]), (got[2], got[3])


@njit(cache=True, nogil=True)
def _extent_and_ends_nb(p, mask, n, c, d, bearings, elsewhere, use_elsewhere, r_min, r_max,
                        on_tol, cos_max, margin, trim, n_beams):  # pragma: no cover - compiled
    """Compiled :func:`extent_and_ends`: the inliers' along coordinates ``p[mask] @ a``
    (``a = z x n``) sorted and trimmed (:func:`visible_extent`), every beam's first-return
    range (:func:`_beam_ranges_nb`), its ``d @ n`` and ``d @ a`` (``d`` the beams'
    directions, (M, 2)) and the ends (:func:`_ends_seen_nb`). Returns (s_min, s_max, low
    seen, high seen)."""
    a = np.empty(2)
    a[0] = -n[1]
    a[1] = n[0]
    k = 0
    for i in range(mask.shape[0]):
        k += mask[i]
    pm = np.empty((k, 2))
    j = 0
    for i in range(mask.shape[0]):
        if mask[i]:
            pm[j, 0] = p[i, 0]
            pm[j, 1] = p[i, 1]
            j += 1
    s = np.sort(gemv(pm, a))
    t = trim if s.shape[0] > 2 * trim else 0
    lo, hi = s[t], s[s.shape[0] - 1 - t]
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return lo, hi, False, False
    ranges = _beam_ranges_nb(p, bearings, elsewhere, use_elsewhere)
    nd = gemv(d, n)
    da = gemv(d, a)
    c_o = np.full(nd.shape[0], c)
    lo_seen, hi_seen = _ends_seen_nb(nd, da, c_o, nd, False, ranges, lo, hi, r_min, r_max,
                                     on_tol, cos_max, margin, n_beams)
    return lo, hi, lo_seen, hi_seen


def ends_between(n: np.ndarray, c: float, extent: tuple[float, float], ranges: np.ndarray,
                 bearings: np.ndarray, tol: float, seen: tuple[bool, bool],
                 origins: np.ndarray | None = None) -> tuple[float, float]:
    """The extent with each seen end moved halfway to the nearest beam past it that misses the
    line (a scanning sonar's sweep, :meth:`core.detect.WallDetector.detect_points` with rays):
    the wall ends somewhere between its last return on the line and that beam, and the last
    return alone puts the end up to a step short (0.4 m at 7.2 deg steps 45 deg off the
    normal at 1.5 m), which WALL END's hold then backs away from until the end is out of
    sight. Arguments as :func:`ends_seen`; the ends not seen are left as they are."""
    lo, hi = extent
    if not (seen[0] or seen[1]) or not (math.isfinite(lo) and math.isfinite(hi)):
        return extent
    a = along_axis(n)
    d = np.stack([np.cos(bearings), np.sin(bearings)], axis=1)
    nd = d @ n
    c_o = c if origins is None else c - origins @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = np.where(nd > 1e-3, c_o / nd, math.inf)
    s_hit = rho * (d @ a) if origins is None else origins @ a + rho * (d @ a)
    off = np.isfinite(s_hit) & ~(np.abs(ranges - rho) <= ON_LINE_TOLS * tol)
    out = [lo, hi]
    for i, (side, lim) in enumerate(((-1, lo), (1, hi))):
        past = off & (side * (s_hit - lim) > 0.0)
        if seen[i] and past.any():
            nearest = float(s_hit[past][np.argmin(side * s_hit[past])])
            out[i] = 0.5 * (lim + nearest)
    return out[0], out[1]


def corner_with(n1: np.ndarray, c1: float, n2: np.ndarray, c2: float
                ) -> tuple[tuple[float, float], float]:
    """Where line 2 meets line 1: ((X, Y) in {s}, its along coordinate s on line 1); NaN
    when the lines are (nearly) parallel."""
    A = np.array([n1, n2], dtype=float)
    if abs(np.linalg.det(A)) < 1e-6:
        return (math.nan, math.nan), math.nan
    p = np.linalg.solve(A, np.array([c1, c2]))
    return (float(p[0]), float(p[1])), float(p @ along_axis(n1))


def make_line(points: np.ndarray, mask: np.ndarray, n2: np.ndarray, c2: float,
              n1: np.ndarray, c1: float, psi1: float) -> WallLine:
    """A :class:`WallLine` for line 2 (``n2 . p = c2``) beside the wall's line 1."""
    if c2 < 0.0:
        n2, c2 = -n2, -c2
    psi2 = float(math.atan2(-n2[1], n2[0]))
    corner, cs = corner_with(n1, c1, n2, c2)
    gap = math.nan
    if math.isfinite(cs) and mask.any():
        gap = float(np.hypot(points[mask, 0] - corner[0], points[mask, 1] - corner[1]).min())
    return WallLine(x=float(c2), psi=psi2, inliers=int(mask.sum()), angle=wrap(psi1 - psi2),
                    corner=corner, corner_s=cs, corner_gap_m=gap, inlier_mask=mask)


def fan_distance(p: tuple[float, float], bearings: np.ndarray, r_max: float) -> float:
    """Distance from the point ``p`` (X, Y) in {s}, m, to the fan: the sector of radius
    ``r_max`` between the first and last of ``bearings`` (rad, ascending); 0 inside it."""
    X, Y = float(p[0]), float(p[1])
    r, b = math.hypot(X, Y), math.atan2(Y, X)
    b0, b1 = float(bearings[0]), float(bearings[-1])
    if b0 <= b <= b1:
        return max(0.0, r - r_max)
    best = math.inf
    for e in (b0, b1):                       # the nearer edge ray, a segment 0..r_max
        d = np.array([math.cos(e), math.sin(e)])
        t = min(max(X * d[0] + Y * d[1], 0.0), r_max)
        best = min(best, math.hypot(X - t * d[0], Y - t * d[1]))
    return best


def across_the_way(points: np.ndarray, ln: WallLine, n1: np.ndarray, c1: float,
                   extent: tuple[float, float], bearings: np.ndarray, r_max: float,
                   r_min: float) -> str:
    """Why the further line ``ln`` cannot be a wall across the way of the wall ``n1 . p =
    c1`` (visible over ``extent`` = (s_min, s_max)), or "" when it can. A wall across the way:

    * is not within ``SECOND_MIN_ANGLE_DEG`` of parallel to the wall (a line parallel to the
      wall in front of it is clutter: a shoal, a sidelobe arc);
    * is not near-field clutter: the median range of its returns is at least
      ``max(SECOND_NEAR_FIELD_M, r_min)`` (``r_min`` the detector's ``min_range_m``);
    * meets the wall at a corner within the fan's reach and bearing span, or no more than
      ``SECOND_CORNER_MARGIN_M`` beyond its edge (a corner 500 m away is no corner), and its
      returns come within ``SECOND_GAP_M`` of that corner (plus the corner's distance
      outside the fan): a wall across the way runs to it, a fish beyond a wall's end does not;
    * is seen past the wall's visible end: at least ``SECOND_PAST_END_SHARE`` of its returns
      lie in beams that would meet the wall's line beyond one end of the extent (less
      ``SECOND_END_TOL_M``), all past the same end, and the corner is not inside the extent
      by more than that: a wall across the way hides the wall beyond it, so a line whose
      beams see the wall on both sides of it is something in front of the wall.

    Parameters
    ----------
    points : (N, 2) first returns, m;  ln : the further line (its ``inlier_mask`` into points)
    n1, c1 : the wall's line;  extent : its visible extent, m
    bearings : (n_beams,) the beams searched, rad, ascending;  r_max, r_min : the range gate, m
    """
    if not (math.radians(SECOND_MIN_ANGLE_DEG) <= abs(ln.angle)
            <= math.pi - math.radians(SECOND_MIN_ANGLE_DEG)):
        return f"near-parallel to the wall ({math.degrees(ln.angle):.0f} deg)"
    p = points[ln.inlier_mask].astype(np.float64)
    r = np.hypot(p[:, 0], p[:, 1])
    near = max(SECOND_NEAR_FIELD_M, r_min)
    if float(np.median(r)) < near:
        return f"near-field clutter (returns at {float(np.median(r)):.2f} m < {near:g} m)"
    if not math.isfinite(ln.corner_s):
        return "no corner"
    off = fan_distance(ln.corner, bearings, r_max) if bearings.size else math.inf
    if off > SECOND_CORNER_MARGIN_M:
        return f"corner {off:.1f} m outside the fan"
    if not ln.corner_gap_m <= SECOND_GAP_M + off:
        return f"returns {ln.corner_gap_m:.2f} m from the corner"
    lo, hi = extent
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return "no visible extent"
    # where each of the line's beams would meet the wall's line (inf: it would not)
    a = along_axis(n1)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = p / r[:, None]
        nd = d @ n1
        s_hit = np.where(nd > 1e-6, c1 / nd * (d @ a), np.sign(d @ a) * math.inf)
    past_hi = s_hit > hi - SECOND_END_TOL_M
    past_lo = s_hit < lo + SECOND_END_TOL_M
    for past, end, side in ((past_hi, hi, 1), (past_lo, lo, -1)):
        if (float(past.mean()) >= SECOND_PAST_END_SHARE
                and side * (ln.corner_s - end) >= -SECOND_END_TOL_M):
            return ""
    return "seen in front of the wall, not past its end"
