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
        """Perpendicular distance from a point to the wall plane, m (positive on the water side)."""
        return float(self.n @ (np.asarray(self.point) - np.asarray(p_xy)[:2]))

    def relative_yaw(self, psi: float) -> float:
        """Yaw in the wall frame {I}: 0 facing the wall square on, clockwise positive, rad."""
        return wrap(psi - math.radians(self.normal_deg))

    def along_coordinate(self, p_xy: np.ndarray) -> float:
        """A point's coordinate along the wall from its ``point`` ({I} y), m."""
        return float(self.along @ (np.asarray(p_xy, dtype=float)[:2] - np.asarray(self.point)))

    def clearance(self, p_xy: np.ndarray) -> float:
        """Distance from a point to the wall's face, m: perpendicular while the point is
        beside the wall, else to its nearer end (a finite wall)."""
        d = abs(self.distance(p_xy))
        s = abs(self.along_coordinate(p_xy))
        if math.isinf(self.half_length) or s <= self.half_length:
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
