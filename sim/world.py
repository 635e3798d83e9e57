"""The world the simulated vehicle moves in: walls, floor, free surface, current, waves.

Positions are NED (x north, y east, z down, the free surface at z = 0). Walls are vertical
planes, infinite or finite segments, each described in its own wall frame {I} (paper Fig. 2):
x along the normal *into* the wall, z down, y = z x x along the wall.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.fossen import wrap


@dataclass(frozen=True, slots=True)
class Wall:
    """A vertical planar wall.

    Attributes
    ----------
    point : tuple[float, float]
        A point on the wall face (NED x, y), m. For a finite wall, its centre.
    normal_deg : float
        Direction of the wall normal pointing from the water *into* the wall, degrees
        clockwise from north (the yaw at which a vehicle faces the wall square on).
    half_length : float
        Half the wall's length along its face, m; ``inf`` for an infinite wall.
    reflectivity : float
        Backscatter strength relative to a concrete tank wall (1.0).
    """

    point: tuple[float, float] = (0.0, 0.0)
    normal_deg: float = 0.0
    half_length: float = math.inf
    reflectivity: float = 1.0

    @property
    def n(self) -> np.ndarray:
        """Unit normal into the wall, NED (x, y), shape (2,)."""
        a = math.radians(self.normal_deg)
        return np.array([math.cos(a), math.sin(a)])

    @property
    def along(self) -> np.ndarray:
        """Unit vector along the wall face, the {I} y axis (z x n), shape (2,)."""
        a = math.radians(self.normal_deg)
        return np.array([-math.sin(a), math.cos(a)])

    def distance(self, p_xy: np.ndarray) -> float:
        """Perpendicular distance from a point (NED x, y; further items ignored) to the wall
        plane, m (positive on the water side): ``n . (point - p)``."""
        nx, ny, px, py = _face(self)
        return nx * (px - float(p_xy[0])) + ny * (py - float(p_xy[1]))

    def relative_yaw(self, psi: float) -> float:
        """Yaw in the wall frame {I}: 0 facing the wall square on, clockwise positive, rad."""
        return wrap(psi - math.radians(self.normal_deg))

    def along_coordinate(self, p_xy: np.ndarray) -> float:
        """A point's coordinate along the wall from its ``point`` ({I} y), m:
        ``along . (p - point)``."""
        nx, ny, px, py = _face(self)
        return -ny * (float(p_xy[0]) - px) + nx * (float(p_xy[1]) - py)

    def clearance(self, p_xy: np.ndarray) -> float:
        """Distance from a point to the wall's face, m: perpendicular while the point is
        beside the wall, else to its nearer end (a finite wall)."""
        d = abs(self.distance(p_xy))
        if self.half_length == math.inf:
            return d
        s = abs(self.along_coordinate(p_xy))
        if s <= self.half_length:
            return d
        return math.hypot(d, s - self.half_length)

    def endpoints(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The two ends of a finite wall (NED x, y), or None for an infinite wall."""
        if math.isinf(self.half_length):
            return None
        c = np.asarray(self.point, dtype=float)
        return c - self.half_length * self.along, c + self.half_length * self.along


@dataclass(frozen=True, slots=True)
class Post:
    """A vertical cylinder (pile, post, pipe) standing from the floor through the surface.

    Seen by the sonar as a bright arc that shadows the wall behind it (``sim.sonar``).

    Attributes
    ----------
    point : tuple[float, float]
        Axis position (NED x, y), m.
    radius : float
        Radius, m.
    reflectivity : float
        Backscatter strength relative to a concrete tank wall (1.0).
    """

    point: tuple[float, float] = (0.0, 0.0)
    radius: float = 0.1
    reflectivity: float = 1.0


@dataclass(frozen=True, slots=True)
class Current:
    """A constant, uniform current, NED. speed m/s, direction it flows *towards*, degrees."""

    speed: float = 0.0
    direction_deg: float = 0.0

    def velocity_ned(self) -> np.ndarray:
        a = math.radians(self.direction_deg)
        return np.array([self.speed * math.cos(a), self.speed * math.sin(a), 0.0])


@dataclass(frozen=True, slots=True)
class World:
    """Walls, floor, surface, current and waves.

    floor_depth : depth of the tank floor, m (z of the floor plane)
    waves : a wave field from :mod:`sim.waves` or None for calm water
    posts : vertical cylinders in the water (obstacles that shadow the walls for the sonar)
    """

    walls: tuple[Wall, ...] = (Wall(),)
    floor_depth: float = 4.0
    current: Current = field(default_factory=Current)
    waves: Any = None
    posts: tuple[Post, ...] = ()

    @staticmethod
    def tank(length: float, width: float, depth: float, *, waves: Any = None,
             current: Current | None = None) -> "World":
        """A rectangular tank centred on the origin, ``length`` along north, ``width`` east."""
        hl, hw = length / 2.0, width / 2.0
        walls = (
            Wall((hl, 0.0), 0.0, hw),
            Wall((0.0, hw), 90.0, hl),
            Wall((-hl, 0.0), 180.0, hw),
            Wall((0.0, -hw), 270.0, hl),
        )
        return World(walls, depth, current or Current(), waves)

    def facing_wall(self, p_xy: np.ndarray, psi: float) -> Wall | None:
        """The wall the vehicle faces most squarely (smallest ``|relative_yaw|``) among those
        it is on the water side of: the wall it is following, for scoring runs."""
        best, best_a = None, math.inf
        for w in self.walls:
            if w.distance(p_xy) <= 0.0:
                continue
            a = abs(w.relative_yaw(psi))
            if a < best_a:
                best, best_a = w, a
        return best

    def clearance(self, p_xy: np.ndarray) -> float:
        """Distance from a point to the nearest wall face, m (:meth:`Wall.clearance`)."""
        return min((w.clearance(p_xy) for w in self.walls), default=math.inf)

    def nearest_wall_ahead(self, p_xy: np.ndarray, psi: float) -> Wall | None:
        """The wall the vehicle is facing most squarely among those in front of it."""
        best, best_d = None, math.inf
        for w in self.walls:
            d = w.distance(p_xy)
            if d <= 0.0 or abs(w.relative_yaw(psi)) > math.radians(90.0):
                continue
            if d < best_d:
                best, best_d = w, d
        return best


# --------------------------------------------------------------------------- solid walls
#: The hull for contact: a capsule along body x, centred on CO, 0.70 m long overall (the
#: Nessie IV envelope, sim.dynamics.HULL_LENGTH_M) with a 0.15 m radius, so its nose is at the
#: sonar head (0.35 m ahead of CO). Its axis runs from -0.20 to +0.20 m.
HULL_RADIUS_M = 0.15
HULL_HALF_AXIS_M = 0.20
#: Points along the capsule axis at which contact is evaluated (ends included): exact against a
#: wall face (the nearest point of a segment to a plane is an end), within 5 mm at an edge.
HULL_CONTACT_POINTS = 5


@dataclass(frozen=True, slots=True)
class Contact:
    """The deepest overlap of the hull with one obstacle at one instant.

    Attributes
    ----------
    penetration_m : float
        How far the hull reaches into the obstacle, m (> 0).
    normal : ndarray, shape (2,)
        Unit push-out direction, NED (x, y): from the obstacle towards the vehicle.
    obstacle : str
        "wall #i" or "post #i" (1-based, in the world's order).
    """

    penetration_m: float
    normal: np.ndarray
    obstacle: str


#: id(wall) -> (wall, face): the faces of the walls seen, the wall kept so that its id is not
#: reused while it is in the table (cleared past 1024 walls)
_FACES: dict[int, tuple[Wall, tuple[float, float, float, float]]] = {}


def _face(w: Wall) -> tuple[float, float, float, float]:
    """A wall's unit normal and face point as plain floats (nx, ny, px, py), computed once
    per wall (a frozen Wall is looked up by identity: hashing its fields every physics tick
    cost more than the test it serves)."""
    hit = _FACES.get(id(w))
    if hit is not None and hit[0] is w:
        return hit[1]
    a = math.radians(w.normal_deg)
    face = (math.cos(a), math.sin(a), float(w.point[0]), float(w.point[1]))
    if len(_FACES) >= 1024:
        _FACES.clear()
    _FACES[id(w)] = (w, face)
    return face


def _wall_signed_distance(w: Wall, q: np.ndarray) -> tuple[float, np.ndarray]:
    """Signed distance of point ``q`` (2,) from the solid behind a wall face, and the unit
    push-out direction (2,). The solid is the half-strip beyond the face (``distance <= 0``)
    over the wall's length: a wall is the face of a solid block, passable round its ends."""
    n, a = w.n, w.along
    rel = q - np.asarray(w.point)
    d = -float(n @ rel)                  # > 0 on the water side
    s = float(a @ rel)
    over = abs(s) - w.half_length
    if over <= 0.0:
        return d, -n
    side = a if s > 0 else -a
    if d <= 0.0:                          # beside the block, behind the face's plane
        return over, side
    r = math.hypot(d, over)               # round the edge
    return r, (-n * d + side * over) / r


def hull_axis(eta: np.ndarray, half_axis_m: float = HULL_HALF_AXIS_M,
              n_points: int = HULL_CONTACT_POINTS) -> np.ndarray:
    """Points along the hull capsule's axis, NED (x, y), shape (n_points, 2), from the pose
    of CO ``eta`` (6,) (horizontal: walls and posts are vertical, through the full depth)."""
    c, s = math.cos(float(eta[5])), math.sin(float(eta[5]))
    ct = math.cos(float(eta[4]))           # pitch shortens the horizontal projection
    xi = np.linspace(-half_axis_m, half_axis_m, n_points) * ct
    return np.column_stack([eta[0] + xi * c, eta[1] + xi * s])


def floor_contact(world: World, eta: np.ndarray, radius_m: float = HULL_RADIUS_M,
                  half_axis_m: float = HULL_HALF_AXIS_M) -> float:
    """How far the hull capsule reaches into the floor, m (> 0), or 0: its lowest point, CO's
    depth plus the axis' half length times ``|sin theta|`` (pitch tilts it) plus the radius,
    below ``world.floor_depth`` (safety review 19, finding 3: a run through the floor was
    counted a success)."""
    low = float(eta[2]) + half_axis_m * abs(math.sin(float(eta[4]))) + radius_m
    pen = low - float(world.floor_depth)
    return pen if pen > 0.0 else 0.0


def hull_contact(world: World, eta: np.ndarray, radius_m: float = HULL_RADIUS_M,
                 half_axis_m: float = HULL_HALF_AXIS_M) -> Contact | None:
    """The deepest contact of the hull capsule with any wall or post, or None.

    Parameters
    ----------
    world : World
    eta : ndarray, shape (6,)
        Pose of CO, NED m and rad.
    radius_m, half_axis_m : float
        The capsule (module constants :data:`HULL_RADIUS_M`, :data:`HULL_HALF_AXIS_M`).
    """
    reach = half_axis_m + radius_m
    x, y = float(eta[0]), float(eta[1])
    best: Contact | None = None
    pts = None
    for i, w in enumerate(world.walls):
        nx, ny, px, py = _face(w)
        if nx * (px - x) + ny * (py - y) > reach:
            continue                      # CO more than the hull's reach in front of the face's plane
        pts = hull_axis(eta, half_axis_m) if pts is None else pts
        for q in pts:
            sd, nrm = _wall_signed_distance(w, q)
            pen = radius_m - sd
            if pen > 0.0 and (best is None or pen > best.penetration_m):
                best = Contact(pen, nrm, f"wall #{i + 1}")
    for i, post in enumerate(world.posts):
        if math.hypot(x - post.point[0], y - post.point[1]) > reach + post.radius:
            continue
        c = np.asarray(post.point, dtype=float)
        pts = hull_axis(eta, half_axis_m) if pts is None else pts
        dv = pts - c
        dist = np.hypot(dv[:, 0], dv[:, 1])
        j = int(np.argmin(dist))
        pen = radius_m + post.radius - float(dist[j])
        if pen > 0.0 and (best is None or pen > best.penetration_m):
            nrm = dv[j] / dist[j] if dist[j] > 0 else np.array([1.0, 0.0])
            best = Contact(pen, nrm, f"post #{i + 1}")
    return best
