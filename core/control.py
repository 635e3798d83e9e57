"""Sonar-servo wall-following control: kinematic law (paper eq. 7) and model-based dynamic law (eq. 8).

Frames and points (docs/ARCHITECTURE.md)
----------------------------------------
* The paper's state ``x`` is the {I} coordinate of the body origin O_B. Here ``x`` is the
  *distance* from the sonar to the wall, and {I}'s x axis points *into* the wall, so the {I}
  coordinate is ``X_I = -x``. Every function below works in {I} coordinates, so eqs. 7 and 8
  hold exactly as printed: ``e_x = X_I - X_I,d = -(x - x_d)``. User-facing telemetry reports
  the distance error ``x - x_d`` instead (positive = too far from the wall).
* ``psi`` is the wall-relative yaw (0 facing the wall, clockwise positive), ``e_psi`` wrapped.
* The paper puts O_B at the sonar; our dynamics (and the nominal model) are at CO, with the
  sonar at the lever arm ``r_s = (l, 0, 0)``, ``l = 0.35`` m. Rigid-body velocity transfer:
  ``v_sonar = v_CO + omega x r_s = v_CO + (0, l r, -l q)``. Eq. 7 yields the desired velocity
  of the *sonar* point; we move it to CO with ``v_d,CO = v_d,s - l r_d`` (surge and heave are
  unchanged; the pitch-rate term ``-l q`` is dropped because q is unactuated and not
  estimated -- the paper's ISS argument treats q as a bounded input, eq. 6). The
  ``J1^T [e_x, 0, e_z]`` term of eq. 8 is a force acting at the sonar point; moved to CO it
  carries the moment ``r_s x F``, i.e. ``N += l F_y``, which is what keeps the Lyapunov
  cross-terms cancelled when the errors are written with CO velocities.
* Depth: ``z`` is the depth of CO (the depth sensor), which is what an operator means by z_d;
  it differs from the sonar's depth by ``l sin(theta)`` (< 3 mm at the pitch seen here).

Desired-velocity derivatives
----------------------------
``u_d_dot .. r_d_dot`` are needed by the feed-forward ``M_bar nu_d_dot`` of eq. 8. Differencing
eq. 7's output would differentiate the 2 Hz sonar-fix jumps and the DVL noise. Instead they
are computed *analytically* by differentiating eq. 7 along the estimated motion:
``d/dt(J1^T w) = -S(omega) J1^T w + J1^T w_dot`` with ``w = [-k_x e_x, ydot_d, -k_z e_z]`` and
``w_dot = [-k_x X_I_dot, 0, -k_z z_dot]``, where ``[X_I_dot, Y_I_dot, z_dot] = J1 v_sonar`` uses
the *estimated* velocities (smooth between fixes: DVL at 5-10 Hz, fused), and
``r_d_dot = -2 k_psi (c theta / c phi) psi_dot`` with ``psi_dot ~= (c phi / c theta) r``
(the slowly varying ``c theta / c phi`` factor and the unmeasured q are neglected).
Setpoint steps therefore produce no derivative impulse.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Mapping

import numpy as np
from numba import njit

from core.blas import gemv
from core.fossen import (SONAR_LEVER_ARM, J1_nb, J1_rows_nb, coriolis_matrix, damping_matrix,
                         restoring_forces, rigid_body_mass, terminal_speed, wrap, wrap_nb)
from core.fusion import along_wall_rate
from core.actuator_monitor import surge_step_sonar
from core.tuning import segment_update
from core.validate import ParameterError, bounded as _bounded, number as _number

ACTUATED = (0, 1, 2, 5)  # rows/DOFs u, v, w, r of the 6-DOF model

_empty = np.empty

# --------------------------------------------------------------------------------------------
# gains and setpoint

#: bounds of each gain: (lo, hi), both closed. The paper's gains must be positive (Thm 1), and a
#: gain too small to act is the loop switched off in effect (kx = 1e-300 passed before): the
#: kinematic gains are at least 0.01 1/s (a 100 s time constant), the dynamic ones at least
#: 0.1 N s/m (0.01 N m s/rad in yaw), about 1 % of the vehicle's own linear damping.
GAIN_BOUNDS: dict[str, tuple[float, float]] = {
    "kx": (0.01, 5.0),     # 1/s
    "kz": (0.01, 5.0),     # 1/s
    "kpsi": (0.01, 5.0),   # 1/s
    "ku": (0.1, 500.0),    # N s/m
    "kv": (0.1, 500.0),    # N s/m
    "kw": (0.1, 500.0),    # N s/m
    "kr": (0.01, 100.0),   # N m s/rad
    # integral action (not in the paper; 0 = off, the paper's controller): N/(m s) on the
    # time integral of e_x and e_z (m s) and N/m on that of the along-wall speed error (m)
    "ki_x": (0.0, 50.0),
    "ki_y": (0.0, 50.0),
    "ki_z": (0.0, 50.0),
}

#: integral action: the integrators run only while the error is inside this band (distance m,
#: along-wall speed m/s, depth m), so that the approach to the wall does not wind them up ...
INTEGRAL_BAND = (0.3, 0.05, 0.2)
#: ... and each integral force is clipped to this fraction of its axis' actuator limit
INTEGRAL_LIMIT_FRACTION = 0.25
#: The along-wall speed's band has a way out that the other two have not. The band keeps an
#: approach (a distance or depth error that is large because the vehicle is still getting
#: there) from winding the integrators up; along the wall there is no approach: a speed error
#: that stays beyond the band is a steady push the proportional loop cannot answer, a current
#: along the wall (eq. 8's feed-forward damps the ground speed, the water moves: the sway
#: loop leaves ``Yv c / (kv + Yv)`` ~ 0.6 c, 0.06 m/s in 0.1 m/s, beyond the band for good:
#: campaign #841 ran at 0.09 m/s against 0.025 asked). So the along-wall error's low-pass
#: over this time constant, s, is the evidence of a current: while it is beyond
#: :data:`ALONG_WALL_GATE_MPS` the speed integrator runs on the whole error, conditional on
#: saturation alone (the integrator's own time constant then takes the error back within the
#: band, where the band would have let it run anyway; a current that stops is unwound at the
#: error's own rate). Without that evidence the rule is the band's alone, so that a run in
#: calm water or in waves alone integrates to the bit as it did (check4). 30 s (session 19;
#: 10 s before): the paper's waves (1.5 s) swing the error by up to 0.37 m/s, a 300 s run's
#: 30 s low-pass peaks at 0.010-0.015 m/s (seeds 1-3; the 10 s one's 0.028-0.035).
ALONG_WALL_STEADY_S = 30.0
#: ... the gate on that low-pass, m/s (session 18's was the band's 0.05): waves that swing the
#: error beyond the band leave the band's rule integrating only the ticks inside it, which
#: stalls the integrator with the mean error off ("band unevenly"); campaign #841 (waves
#: 0.28 m / 2.0 s, 0.096 m/s of current along the wall): its 10 s low-pass 0.030-0.034 under the
#: 0.05 gate, SERVOING at 0.0575 m/s against 0.025; with 30 s and 0.025, 0.0355 m/s (the
#: low-pass then hovers about the gate, the band's rule between). 1.7 x paper-waves' peaks.
ALONG_WALL_GATE_MPS = 0.025
#: ... and the along-wall integral force is clipped to this fraction of the sway limit, not
#: INTEGRAL_LIMIT_FRACTION: holding the paper's 0.025 m/s against a 0.2 m/s current takes
#: ~8 N of the 20 N (the damping of 0.175-0.225 m/s through the water; 5 N held the vehicle
#: at 0.09 m/s and -0.04 m/s). The force points along the wall, never at it, and a current
#: that stops leaves at most this push, unwound at the error's rate.
ALONG_WALL_LIMIT_FRACTION = 0.6


def _saturation_flags(bits: int) -> np.ndarray:
    a = np.array([bool(bits >> i & 1) for i in range(4)])
    a.flags.writeable = False
    return a


#: the saturation flags of X, Y, Z, N (bool, (4,)) by their bits 1, 2, 4, 8: the 16 read-only
#: arrays the compiled tick's flags (:func:`control_tick`) are handed out as, none made per tick
SATURATION_FLAGS = tuple(_saturation_flags(bits) for bits in range(16))


#: the paper's §III gains as printed (no units given)
PAPER_GAINS_PRINTED = {"kx": 0.7, "kz": 0.5, "kpsi": 0.35, "ku": 0.5, "kv": 0.2, "kw": 0.5, "kr": 0.5}


@dataclass(frozen=True, slots=True)
class Gains:
    """Control gains of eqs. 7 and 8, SI.

    Defaults (docs/SCENARIOS.md, "Why these default gains"): the kinematic gains are the paper's
    (1/s, unambiguous). The paper prints ku 0.5, kv 0.2, kw 0.5, kr 0.5 without units; read
    in SI (N s/m) they are ~1 % of this vehicle's own damping (Yv = 15 N s/m), so eq. 8
    degenerates to pure feed-forward and a 20 % model error passes 1:1 into the sway-velocity
    error (steady ``e_v = err ydot_d D / (D + k_v)`` = 4.9 mm/s, the whole calm-water budget).
    Read as normalised-thrust gains (fraction of tau_max per m/s, as a thruster command
    is) they are ku = 0.5*40 = 20, kv = 0.2*20 = 4, kw = 0.5*40 = 20, kr = 0.5*8 = 4;
    kv is then raised to 0.5*20 = 10 N s/m like the other three, which brings the
    model-error bound to 3.3 mm/s.

    Attributes
    ----------
    kx, kz, kpsi : float
        Kinematic gains of eq. 7, 1/s, each in (0, 5].
    ku, kv, kw : float
        Velocity-error gains of eq. 8 in surge, sway, heave, N s/m, each in (0, 500].
    kr : float
        Yaw-rate error gain of eq. 8, N m s/rad, in (0, 100].
    ki_x, ki_z : float
        Integral action on the distance and depth errors, N/(m s), in [0, 50]; 0 = off.
    ki_y : float
        Integral action on the along-wall speed error, N/m, in [0, 50]; 0 = off.
        Not in the paper (its eq. 8 has none): without it a buoyancy or thrust bias, or a
        damping mismatch, leaves a steady error (0.6 N of buoyancy breaks the 3 cm depth
        bound; docs/SCENARIOS.md "Robustness sweeps"). Defaults: integral times of about 8-10 s against
        the loops' stiffness (depth ~23 N/m: ki_z 3; distance ~22 N/m: ki_x 2) and a critically
        damped along-wall loop (ki_y = (kv + Yv)^2 / (4 m_y) ~ 2 N/m). See :class:`WallFollower`.
    """

    kx: float = 0.7
    kz: float = 0.5
    kpsi: float = 0.35
    ku: float = 20.0
    kv: float = 10.0
    kw: float = 20.0
    kr: float = 4.0
    ki_x: float = 2.0
    ki_y: float = 2.0
    ki_z: float = 3.0

    def __post_init__(self) -> None:
        for f in fields(self):
            lo, hi = GAIN_BOUNDS[f.name]
            object.__setattr__(self, f.name, _bounded(f.name, getattr(self, f.name), lo, hi))

    @property
    def kinematic(self) -> tuple[float, float, float]:
        """(k_x, k_z, k_psi), 1/s: eq. 7's gains as its compiled law takes them."""
        return (self.kx, self.kz, self.kpsi)

    @property
    def dynamic(self) -> tuple[float, float, float, float]:
        """(k_u, k_v, k_w, k_r), N s/m and N m s/rad: eq. 8's gains as its compiled law
        takes them."""
        return (self.ku, self.kv, self.kw, self.kr)

    @property
    def integral(self) -> tuple[float, float, float]:
        """(k_i_x, k_i_y, k_i_z), N/(m s), N/m, N/(m s): the integral action's gains as its
        compiled law (:func:`integral_action`) takes them."""
        return (self.ki_x, self.ki_y, self.ki_z)

    def replace(self, **changes: Any) -> "Gains":
        """A copy with ``changes`` applied (validated as a whole; unknown keys rejected)."""
        unknown = set(changes) - set(GAIN_BOUNDS)
        if unknown:
            raise ValueError(f"unknown gain key(s) {sorted(unknown)}; known: {sorted(GAIN_BOUNDS)}")
        return replace(self, **changes)

    def as_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}


#: default minimum standoff, m: closer than this the engine backs off (TOO NEAR, core.engine)
DEFAULT_STANDOFF_M = 1.0


def check_standoff(x_d: float, standoff_m: float) -> float:
    """``x_d`` if it is at least the minimum standoff, else a ParameterError naming x_d: a
    setpoint nearer the wall than the standoff is refused (the engine would back off from it).
    Returns x_d, m."""
    if x_d < standoff_m:
        raise ParameterError(f"x_d: {x_d:g} m is below the minimum standoff {standoff_m:g} m")
    return x_d


#: x_d is held at most this fraction of the sonar's range (:func:`check_reach`): the wall must
#: stay inside the fan, with the beams either side of the normal (at ``x_d / cos(bearing)``)
#: and the approach's overshoot still in range, or the fixes stop and dead reckoning steers
SONAR_REACH_FRACTION = 0.9


def check_reach(x_d: float, range_m: float, source: str = "") -> float:
    """``x_d`` if it is within :data:`SONAR_REACH_FRACTION` of the sonar's range ``range_m``
    (m; ``inf``: not known), else a ParameterError naming x_d, the reach and where the range
    is known from (``source``): a setpoint beyond what the sonar sees would send the vehicle
    away from the wall until it leaves the fan, then on dead reckoning (LOST WALL, TOO NEAR's
    back-off towards x_d) into whatever lies behind it. Returns x_d, m."""
    reach = sonar_reach(range_m)
    if not x_d <= reach:
        whence = f", {source}" if source else ""
        raise ParameterError(f"x_d: {x_d:g} m is beyond the sonar's usable reach {reach:g} m "
                             f"({SONAR_REACH_FRACTION:g} x its range {range_m:g} m{whence}): "
                             f"the wall would leave the fan")
    return x_d


#: z_d is held at least this far above the floor the core knows, m (:func:`check_floor`,
#: :func:`depth_limit`; safety review 19, finding 3): the DVL's bottom lock is lost nearer than
#: its least altitude (0.5 m for the simulator's Explorer-like DVL, 0.05 m an A50's), then
#: the hull's 0.15 m below CO, and the depth law's overshoot of a step (about 0.1 m)
FLOOR_MARGIN_M = 1.0


@njit("float64(float64)", cache=True)
def depth_limit(water_m: float) -> float:
    """The deepest z_d the depth law asks for in water ``water_m`` deep (m; ``inf``: not
    known, no limit): ``water_m - FLOOR_MARGIN_M``, m, and no higher than the surface (0 m:
    water shallower than the margin leaves the vehicle only the surface). Compiled for the engine's quiet tick
    (core.engine.stretch: whether a DVL sample's floor holds z_d off, which breaks the
    stretch); the Python (:func:`check_floor`, the engine's law) calls its ``py_func``."""
    deepest = water_m - FLOOR_MARGIN_M
    return deepest if deepest > 0.0 else 0.0


depth_limit_py = depth_limit.py_func


#: the floor the DVL showed is known this long after its last showing, s (safety review 20,
#: finding 3: a floor seen once was kept for good, however far the vehicle went since): past
#: it, with no floor stated, a z_d deeper than the present depth is refused
#: (:func:`check_floor_age`; the DVL's bottom lock lost, or its altitudes disagreeing)
FLOOR_FRESH_S = 5.0


def check_floor_age(z_d: float, depth_m: float, seen: tuple[float, float] | None,
                    t: float) -> float:
    """``z_d`` unless the floor the DVL showed (``seen``: its depth, m, and time, s; None:
    never) is older than :data:`FLOOR_FRESH_S` at ``t`` (s) and ``z_d`` is deeper than the
    present depth ``depth_m`` (m; NaN: none taken): then a ParameterError naming the
    floor's age (no floor is known now, so no deeper setpoint is). A stated floor
    (``floor_depth_m``) is the caller's: it bounds z_d as :func:`check_floor` does, whatever
    the DVL. Returns z_d, m."""
    if seen is None or not t - seen[1] > FLOOR_FRESH_S or z_d <= depth_m:
        return z_d
    now = f"the present depth {depth_m:.2f} m" if math.isfinite(depth_m) else "no depth taken"
    raise ParameterError(f"z_d: {z_d:g} m is deeper than {now}, and the floor is not known now: "
                         f"the DVL last showed it {t - seen[1]:.1f} s ago ({seen[0]:.2f} m deep "
                         f"at {seen[1]:.2f} s; over {FLOOR_FRESH_S:g} s: its bottom lock lost or "
                         f"its altitudes disagreeing), and no floor_depth_m is stated")


def check_floor(z_d: float, water_m: float, source: str = "") -> float:
    """``z_d`` if it is at least :data:`FLOOR_MARGIN_M` above the floor of water ``water_m``
    deep (m; ``inf``: not known), else a ParameterError naming z_d, the floor and where it is
    known from (``source``): a setpoint below it would drive the vehicle at full heave into
    the floor (the DVL's bottom lock lost there, the navigation FAILSAFE holding z_d under
    it). Returns z_d, m."""
    deepest = depth_limit_py(water_m)
    if not z_d <= deepest:
        whence = f", {source}" if source else ""
        raise ParameterError(f"z_d: {z_d:g} m is below the deepest the floor allows, {deepest:g} m "
                             f"({FLOOR_MARGIN_M:g} m above the floor, the water {water_m:g} m "
                             f"deep{whence}): the vehicle would hit the floor")
    return z_d


#: the standoff rules judge the estimate this many standard deviations towards the wall: the
#: wall is taken to be as near as ``x - STANDOFF_SIGMAS sigma_x`` (one-sided, about 97.7 %)
STANDOFF_SIGMAS = 2.0
#: LOST WALL holds the dead-reckoned wall at least this far beyond the standoff, m (plus
#: STANDOFF_SIGMAS sigma_x; more than the engine's TOO NEAR hysteresis, so that a TOO NEAR on
#: dead reckoning ends once it has backed off to that distance)
LOST_HOLD_MARGIN_M = 0.5


@njit("float64(float64, float64)", cache=True)
def nearest_wall(x: float, var_x: float) -> float:
    """The nearest the wall may be, ``x - STANDOFF_SIGMAS sqrt(var_x)``, m: what the standoff
    rules (TOO NEAR, ``min_standoff_m``) judge, so that a dead-reckoned estimate, whose
    variance grows with the time since the last fix (:mod:`core.fusion`), counts as nearer
    the longer it coasts. NaN when ``x`` or ``var_x`` is not finite.

    Parameters
    ----------
    x : float
        Estimated sonar-to-wall distance, m.
    var_x : float
        Its variance, m^2 (:attr:`core.fusion.Estimate.var_x`).

    Notes
    -----
    Compiled for the engine's quiet tick (core.engine.stretch); the engine's Python calls its
    ``py_func`` (:data:`nearest_wall_py`: a compiled call from Python costs more than it).
    """
    if not (math.isfinite(x) and math.isfinite(var_x)):
        return math.nan
    return float(x) - STANDOFF_SIGMAS * math.sqrt(max(0.0, float(var_x)))


#: :func:`nearest_wall` as Python (the engine's ladder and lost-wall rules)
nearest_wall_py = nearest_wall.py_func


@njit(cache=True)
def hold_off_distance(x_d: float, standoff_m: float, var_x: float, reach_m: float) -> float:
    """The distance held off the last known wall on dead reckoning (LOST WALL, TOO NEAR with
    no fresh fix, FAILSAFE "hold" / "surface", the FAILSAFE keeping clear on the sonar), m:
    ``max(x_d, standoff + LOST_HOLD_MARGIN_M + STANDOFF_SIGMAS sigma_x)``, so that
    :func:`nearest_wall` stays beyond the standoff by the margin as the uncertainty grows
    (with ``sigma_x`` growing 0.01 m/s, :class:`core.fusion.WallEstimator`, the vehicle backs
    off 2 cm/s once it is beyond x_d); at most ``reach_m``, the sonar's usable reach
    (:func:`sonar_reach`: 0.9 of its range, at most x_d's 30 m bound), the rule x_d is held
    to (:func:`check_reach`): backed off beyond it, the wall leaves the fan, the sonar cannot
    give the fix that ends the hold, and the hold drives on dead reckoning for good (a
    current then sets the vehicle where it will). Compiled for the engine's quiet tick
    (core.engine.stretch, its ``K_REACH``); the engine's Python calls its ``py_func``
    (:data:`hold_off_distance_py`, ``LostWall._hold_off_m``)."""
    sigma = math.sqrt(max(0.0, float(var_x))) if math.isfinite(var_x) else 0.0
    hold = max(float(x_d), float(standoff_m) + LOST_HOLD_MARGIN_M + STANDOFF_SIGMAS * sigma)
    return min(hold, float(reach_m))


#: :func:`hold_off_distance` as Python (the engine's lost-wall rules)
hold_off_distance_py = hold_off_distance.py_func


#: setpoint bounds in operator units (psi_d in degrees)
SETPOINT_BOUNDS: dict[str, tuple[float, float, str]] = {
    "x_d": (0.5, 30.0, "m"),          # inside the sonar's usable range
    "psi_d_deg": (-45.0, 45.0, "deg"),  # wall must stay inside the 120 deg fan
    "z_d": (0.0, 100.0, "m"),
    "ydot_d": (-0.5, 0.5, "m/s"),      # within the vehicle's sway capability
}
#: the upper bound of x_d, m (:func:`sonar_reach`'s)
_X_D_MAX = SETPOINT_BOUNDS["x_d"][1]


def sonar_reach(range_m: float) -> float:
    """The sonar's usable reach, m: :data:`SONAR_REACH_FRACTION` of its range ``range_m`` (m;
    ``inf``: not known), at most x_d's upper bound (30 m). The one bound on every distance
    the engine asks of the wall: x_d (:func:`check_reach`), the hold-off distance
    (:func:`hold_off_distance`), WALL END's hold off a wall across the way and the evasion's
    clear distance (``Engine.reach_m``)."""
    return min(_X_D_MAX, SONAR_REACH_FRACTION * range_m)


@dataclass(frozen=True, slots=True)
class Setpoint:
    """Wall-following setpoint (paper II-A): distance, wall-relative yaw, depth, along-wall speed.

    Attributes
    ----------
    x_d : float
        Desired sonar-to-wall distance, m, in [0.5, 30].
    psi_d : float
        Desired wall-relative yaw, rad, within +-45 deg (``psi_d_deg`` at the edges).
    z_d : float
        Desired depth of CO, m, in [0, 100].
    ydot_d : float
        Desired velocity along the wall ({I} y, positive to starboard when facing the wall),
        m/s, in [-0.5, 0.5].
    """

    x_d: float = 2.5
    psi_d: float = 0.0
    z_d: float = 0.75
    ydot_d: float = 0.025

    def __post_init__(self) -> None:
        object.__setattr__(self, "x_d", _bounded("x_d", self.x_d, *SETPOINT_BOUNDS["x_d"][:2], unit="m"))
        lo, hi, _ = SETPOINT_BOUNDS["psi_d_deg"]
        psi = _number("psi_d", self.psi_d)
        _bounded("psi_d_deg", math.degrees(psi), lo, hi, unit="deg")
        object.__setattr__(self, "psi_d", psi)
        object.__setattr__(self, "z_d", _bounded("z_d", self.z_d, *SETPOINT_BOUNDS["z_d"][:2], unit="m"))
        object.__setattr__(self, "ydot_d", _bounded("ydot_d", self.ydot_d, *SETPOINT_BOUNDS["ydot_d"][:2], unit="m/s"))

    @property
    def psi_d_deg(self) -> float:
        return math.degrees(self.psi_d)

    def with_key(self, key: str, value: Any) -> "Setpoint":
        """A copy with one operator key changed (``psi_d_deg`` in degrees)."""
        if key == "psi_d_deg":
            v = _bounded(key, value, *SETPOINT_BOUNDS[key][:2], unit="deg")
            return replace(self, psi_d=math.radians(v))
        if key in ("x_d", "z_d", "ydot_d"):
            return replace(self, **{key: value})
        raise ValueError(f"unknown setpoint key {key!r}; known: {sorted(SETPOINT_BOUNDS)}")

    def as_dict(self) -> dict[str, float]:
        """Operator view: x_d, psi_d_deg, z_d, ydot_d."""
        return {"x_d": self.x_d, "psi_d_deg": self.psi_d_deg, "z_d": self.z_d, "ydot_d": self.ydot_d}


# --------------------------------------------------------------------------------------------
# nominal model

NOMINAL_KEYS = ("rho", "g", "m", "Ix", "Iy", "Iz", "r_bg", "r_bb", "buoy_excess_N",
                "Xud", "Yvd", "Zwd", "Kpd", "Mqd", "Nrd", "Xu", "Yv", "Zw", "Kp", "Mq", "Nr",
                "Xuu", "Yvv", "Zww", "Kpp", "Mqq", "Nrr", "tau_max")

#: the reference vehicle figures (docs/VEHICLE.md §2), used when nothing else is given.
#: Kept here, not imported from sim/, because the core never depends on the simulator: this is
#: "the model the controller believes", identified offline.
REFERENCE_NOMINAL: dict[str, Any] = {
    "rho": 1000.0, "g": 9.81, "m": 40.0, "Ix": 1.5, "Iy": 1.6, "Iz": 1.8,
    "r_bg": (0.0, 0.0, 0.04), "r_bb": (0.0, 0.0, 0.0), "buoy_excess_N": 0.0,
    "Xud": 12.0, "Yvd": 40.0, "Zwd": 45.0, "Kpd": 1.1, "Mqd": 0.95, "Nrd": 1.1,
    "Xu": 12.0, "Yv": 15.0, "Zw": 25.0, "Kp": 2.0, "Mq": 2.0, "Nr": 2.0,
    "Xuu": 60.0, "Yvv": 150.0, "Zww": 150.0, "Kpp": 7.0, "Mqq": 3.0, "Nrr": 9.0,
    "tau_max": (40.0, 20.0, 40.0, 8.0),
}

# terms that `perturbed` scales by (1 +- error); geometry of CB, rho, g and tau_max are kept
_PERTURBED = ("m", "Ix", "Iy", "Iz", "Xud", "Yvd", "Zwd", "Kpd", "Mqd", "Nrd", "Xu", "Yv", "Zw",
              "Kp", "Mq", "Nr", "Xuu", "Yvv", "Zww", "Kpp", "Mqq", "Nrr", "zg")


@dataclass(frozen=True, slots=True, eq=False)
class NominalModel:
    """The controller's rough vehicle model (M, C, D, G bars of eq. 8), at CO.

    Built from a parameter dict with the keys of ``tests/data/reference/pvs_nessie_openloop_40s.json``
    (docs/VEHICLE.md §2) independently of the simulator's true vehicle.

    Attributes
    ----------
    M : ndarray, shape (6, 6)
        Rigid-body plus added inertia at CO (docs/VEHICLE.md §3), kg, kg m, kg m^2.
    Dl, Dq : ndarray, shape (6,)
        Linear (N s/m, N m s/rad) and quadratic (N s^2/m^2, N m s^2/rad^2) damping magnitudes.
    W, B : float
        Weight and buoyancy, N.
    r_g, r_b : ndarray, shape (3,)
        CG and CB from CO, m.
    tau_max : ndarray, shape (4,)
        Actuator limits X, Y, Z (N), N (N m).
    params : dict
        The parameters it was built from.
    terms : tuple
        ``(M, Dl, Dq, W, B, r_g, r_b)``: what the compiled laws read (eq. 8,
        :func:`dynamic_control`; the surge monitor's row), set on construction.
    """

    M: np.ndarray
    Dl: np.ndarray
    Dq: np.ndarray
    W: float
    B: float
    r_g: np.ndarray
    r_b: np.ndarray
    tau_max: np.ndarray
    params: dict
    terms: tuple = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "terms", (self.M, self.Dl, self.Dq, float(self.W),
                                           float(self.B), self.r_g, self.r_b))

    @staticmethod
    def from_params(params: Mapping[str, Any] | None = None) -> "NominalModel":
        """Build from a parameter dict (missing keys take the reference values; unknown keys are
        ignored, so a full simulator parameter set can be passed)."""
        p = dict(REFERENCE_NOMINAL)
        if params:
            p.update({k: v for k, v in params.items() if k in NOMINAL_KEYS})
        for k in NOMINAL_KEYS:
            if k in ("r_bg", "r_bb", "tau_max"):
                arr = np.asarray(p[k], dtype=float)
                if arr.shape != ((4,) if k == "tau_max" else (3,)) or not np.all(np.isfinite(arr)):
                    raise ValueError(f"nominal model: {k} = {p[k]!r} has the wrong shape or is not finite")
                if k == "tau_max" and np.any(arr <= 0):
                    raise ValueError(f"nominal model: tau_max = {p[k]!r} must be positive")
            else:
                v = _number(f"nominal model: {k}", p[k])
                if v < 0 and k != "buoy_excess_N":
                    raise ValueError(f"nominal model: {k} = {v:g} must be >= 0")
        m = float(p["m"])
        rg = np.asarray(p["r_bg"], dtype=float)
        rb = np.asarray(p["r_bb"], dtype=float)
        M_rb = rigid_body_mass(m, p["Ix"], p["Iy"], p["Iz"], rg)
        M_a = np.diag([p["Xud"], p["Yvd"], p["Zwd"], p["Kpd"], p["Mqd"], p["Nrd"]]).astype(float)
        W = m * float(p["g"])
        M = M_rb + M_a
        M.flags.writeable = False   # read-only: no caller changes the M the laws read (terms)
        return NominalModel(
            M=M,
            Dl=np.array([p["Xu"], p["Yv"], p["Zw"], p["Kp"], p["Mq"], p["Nr"]], dtype=float),
            Dq=np.array([p["Xuu"], p["Yvv"], p["Zww"], p["Kpp"], p["Mqq"], p["Nrr"]], dtype=float),
            W=W, B=W + float(p["buoy_excess_N"]), r_g=rg, r_b=rb,
            tau_max=np.asarray(p["tau_max"], dtype=float), params=p,
        )

    def perturbed(self, error: float, rng: np.random.Generator) -> "NominalModel":
        """The same model with every mass, inertia, added-mass, damping term and BG off by
        ``+-error`` (relative), the sign drawn per term from ``rng`` (seeded by the caller).

        Parameters
        ----------
        error : float
            Relative error in [0, 0.9], e.g. 0.2 for the paper's "rough" model.
        rng : numpy.random.Generator
        """
        error = _bounded("model error", error, 0.0, 0.9)
        signs = rng.choice(np.array([-1.0, 1.0]), size=len(_PERTURBED))
        p = dict(self.params)
        for s, k in zip(signs, _PERTURBED):
            if k == "zg":
                rg = list(np.asarray(p["r_bg"], dtype=float))
                rg[2] *= 1.0 + s * error
                p["r_bg"] = tuple(rg)
            else:
                p[k] = float(p[k]) * (1.0 + s * error)
        return NominalModel.from_params(p)

    def C(self, nu: np.ndarray) -> np.ndarray:
        """Coriolis-centripetal matrix C(nu) of the whole M (rigid body + added), shape (6, 6).

        Fossen 2021 Thm 3.2 rule on the symmetrised M: ``[[0, -S(M11 v1 + M12 v2)],
        [-S(M11 v1 + M12 v2), -S(M21 v1 + M22 v2)]]``; skew-symmetric.
        """
        return coriolis_matrix(self.M, np.asarray(nu, dtype=float))

    def D(self, nu: np.ndarray) -> np.ndarray:
        """Damping matrix diag(Dl + Dq |nu|), shape (6, 6)."""
        return damping_matrix(self.Dl, self.Dq, np.asarray(nu, dtype=float))

    def G(self, phi: float, theta: float) -> np.ndarray:
        """Restoring forces g(eta) (Fossen eq. 4.6), shape (6,)."""
        return restoring_forces(float(self.W), float(self.B), self.r_g, self.r_b, float(phi),
                                float(theta))


# --------------------------------------------------------------------------------------------
# the laws
#
# Each law is one readable function, compiled in place (numba, cached: tests/warm_numba.py
# compiles them before the suite). They take plain numbers, arrays and tuples: the gains as
# the tuples :attr:`Gains.kinematic` (k_x, k_z, k_psi) and :attr:`Gains.dynamic` (k_u, k_v,
# k_w, k_r), the nominal model as :attr:`NominalModel.terms`. A matrix-vector product is
# numpy's own dgemv (:func:`core.blas.gemv`), a sum of three products plain floats in index
# order (as numpy's ``J1.T @ w`` sums it); every result is the one the numpy form of these
# laws gave, to the bit (tests/test_control.py), so recordings made before replay exactly.


@njit(cache=True)
def kinematic_control(e_x: float, e_z: float, e_psi: float, phi: float, theta: float, psi: float,
                      ydot_d: float, k: tuple, v_max: float = 0.0) -> tuple[tuple, float]:
    """Desired velocities of the sonar point, paper eq. 7.

    ``[u_d, v_d, w_d]^T = J1^-1(eta2) [-k_x e_x, ydot_d, -k_z e_z]^T`` (J1 of eq. 2 is a
    rotation, so ``J1^-1 = J1^T``), ``r_d = -2 k_psi (c theta / c phi) e_psi``.

    Parameters
    ----------
    e_x : float
        {I} position error ``X_I - X_I,d = -(x - x_d)``, m (x the distance to the wall).
    e_z, e_psi : float
        Depth error z - z_d (m) and wrapped yaw error psi - psi_d (rad).
    phi, theta, psi : float
        Roll, pitch, wall-relative yaw, rad.
    ydot_d : float
        Desired along-wall velocity, m/s.
    k : tuple of 3 floats
        (k_x, k_z, k_psi), 1/s (:attr:`Gains.kinematic`).
    v_max : float
        The speed towards or away from the wall eq. 7 may ask, m/s: ``-k_x e_x`` clipped to
        +-v_max (:func:`approach_saturated`); 0 = unbounded, the paper's eq. 7.

    Returns
    -------
    v1_d : tuple of 3 floats
        u_d, v_d, w_d of the sonar point in {B}, m/s.
    r_d : float
        Desired yaw rate, rad/s.
    """
    k_x, k_z, k_psi = k
    vx = -k_x * e_x
    if approach_saturated(e_x, k_x, v_max):
        vx = v_max if vx > 0.0 else -v_max
    v1_d = _J1T_times(J1_rows_nb(phi, theta, psi), (vx, ydot_d, -k_z * e_z))
    r_d = -2.0 * k_psi * (math.cos(theta) / math.cos(phi)) * e_psi
    return v1_d, r_d


@njit(cache=True)
def approach_saturated(e_x: float, k_x: float, v_max: float) -> bool:
    """Whether eq. 7's wall-normal speed ``-k_x e_x`` is beyond ``v_max`` (m/s; 0: never).

    A bound on the approach for a vehicle that cannot take eq. 7's full speed: the BlueROV2
    Heavy, whose 1 cm metacentric height loses its pitch to the Munk moment of a fast approach
    (docs/PERFORMANCE.md, the BlueROV2 campaign); while it holds, eq. 7's wall-normal speed is
    constant, so its rate (:func:`kinematic_control_rates`) has no ``k_x`` term.
    """
    return v_max > 0.0 and abs(k_x * e_x) > v_max


@njit(cache=True)
def _J1T_times(R: tuple, w) -> tuple[float, float, float]:
    """``J1^T w`` for J1 given as rows (:func:`core.fossen.J1_rows`): column i of J1 dotted
    with w, summed in index order (numpy's ``J1.T @ w`` on a 3 x 3 sums the same way, so the
    last bit agrees: tests/test_control.py checks it)."""
    a, b, c = w[0], w[1], w[2]
    return (R[0][0] * a + R[1][0] * b + R[2][0] * c,
            R[0][1] * a + R[1][1] * b + R[2][1] * c,
            R[0][2] * a + R[1][2] * b + R[2][2] * c)


@njit(cache=True)
def kinematic_control_rates(v1_d, phi: float, theta: float, psi: float, v1_sonar: np.ndarray,
                            r: float, k: tuple, x_saturated: bool = False) -> tuple[tuple, float]:
    """Time derivative of eq. 7 along the estimated motion (analytic, no differencing).

    ``d/dt v1_d = -S(omega) v1_d + J1^T [-k_x X_I_dot, 0, -k_z z_dot]`` with
    ``[X_I_dot, Y_I_dot, z_dot] = J1 v1_sonar`` and ``omega = (0, 0, r)`` (q neglected);
    ``r_d_dot = -2 k_psi r`` (``psi_dot = (c phi / c theta) r``, the slow ``c theta / c phi``
    factor held).

    Parameters
    ----------
    v1_d : tuple or ndarray, shape (3,)
        Eq. 7's desired velocity of the sonar point (:func:`kinematic_control`), m/s.
    phi, theta, psi : float
        rad.
    v1_sonar : ndarray, shape (3,)
        Estimated body velocity of the sonar point, m/s.
    r : float
        Estimated yaw rate, rad/s.
    k : tuple of 3 floats
        (k_x, k_z, k_psi), 1/s (:attr:`Gains.kinematic`).
    x_saturated : bool
        Eq. 7's wall-normal speed held at its bound (:func:`approach_saturated`): its rate
        has no ``-k_x X_I_dot`` term.

    Returns
    -------
    v1_d_dot : tuple of 3 floats
        m/s^2.
    r_d_dot : float
        rad/s^2.

    Notes
    -----
    ``J1 v1_sonar`` is numpy's dgemv (:func:`core.blas.gemv`: its 3 x 3 kernel fuses
    multiply-adds); ``-S(omega) v1_d = (r v_d, -r u_d, 0)`` and ``J1^T w_dot`` are plain
    floats, equal to the bit to the matrix products they stand for.
    """
    k_x, k_z, k_psi = k
    eta1_dot = gemv(J1_nb(phi, theta, psi), np.asarray(v1_sonar))   # the sonar point's {I} velocity
    w_dot = (0.0 if x_saturated else -k_x * eta1_dot[0], 0.0, -k_z * eta1_dot[2])
    jt = _J1T_times(J1_rows_nb(phi, theta, psi), w_dot)
    u_d, v_d = v1_d[0], v1_d[1]
    v1_d_dot = (r * v_d + jt[0], -r * u_d + jt[1], jt[2])   # -S((0, 0, r)) v1_d + J1^T w_dot
    return v1_d_dot, -2.0 * k_psi * r


@njit(cache=True)
def sonar_to_co(v1_s, r: float, lever_x: float) -> tuple[float, float, float, float]:
    """A desired motion of the sonar point as (u, v, w, r) of CO: ``v_CO = v_s - l r``.

    Rigid-body transfer ``v_s = v_CO + omega x r_s`` with ``omega = (0, 0, r)`` and
    ``r_s = (l, 0, 0)`` (module docstring); the same for the derivatives.

    Returns
    -------
    tuple of 4 floats
        m/s and rad/s (or m/s^2 and rad/s^2).
    """
    return (v1_s[0], v1_s[1] - lever_x * r, v1_s[2], r)


@njit(cache=True)
def dynamic_control(nu_d, nu_d_dot, nu, phi: float, theta: float, psi: float,
                    e_x: float, e_z: float, e_psi: float, model: tuple, k: tuple,
                    lever_x: float = SONAR_LEVER_ARM[0]) -> np.ndarray:
    """Model-based force/torque law, paper eq. 8 (before saturation), at CO.

    ``[X, Y, Z, N] = M_bar nu_d_dot + (C_bar(nu) + D_bar(nu)) nu_d + G_bar(eta)
    - [k_u e_u, k_v e_v, k_w e_w, k_r e_r] - [J1^T [e_x, 0, e_z]; (c phi / c theta) e_psi]``
    where the bars are the u, v, w, r rows of the nominal model and ``nu_d``, ``nu_d_dot``
    have zero roll/pitch entries. The position-error force acts at the sonar point; moved to
    CO it adds ``l F_y`` to N (module docstring).

    Parameters
    ----------
    nu_d, nu_d_dot : tuple or ndarray of 4 floats
        Desired u, v, w, r at CO and their derivatives (m/s, rad/s; m/s^2, rad/s^2).
    nu : tuple or ndarray of 6 floats
        Estimated velocity at CO [u, v, w, p, q, r] (p, q = 0 when not measured).
    phi, theta, psi : float
        rad (psi wall-relative).
    e_x, e_z, e_psi : float
        {I} errors as in :func:`kinematic_control`.
    model : tuple
        The nominal model's :attr:`NominalModel.terms` (M, Dl, Dq, W, B, r_g, r_b).
    k : tuple of 4 floats
        (k_u, k_v, k_w in N s/m, k_r in N m s/rad) (:attr:`Gains.dynamic`).
    lever_x : float
        The sonar's x from CO, m (:data:`core.fossen.SONAR_LEVER_ARM`).

    Returns
    -------
    tau : ndarray, shape (4,)
        X, Y, Z (N), N (N m), unsaturated.

    Notes
    -----
    The 6 x 6 products are numpy's dgemv (:func:`core.blas.gemv`); the rest is plain floats
    on the four actuated rows (:data:`ACTUATED`), in the order numpy took.
    """
    M, Dl, Dq, W, B, r_g, r_b = model
    nu = np.asarray(nu)
    u_d, v_d, w_d, r_d = nu_d[0], nu_d[1], nu_d[2], nu_d[3]
    ud_dot, vd_dot, wd_dot, rd_dot = nu_d_dot[0], nu_d_dot[1], nu_d_dot[2], nu_d_dot[3]
    Mv = gemv(M, np.array((ud_dot, vd_dot, wd_dot, 0.0, 0.0, rd_dot)))
    CDv = gemv(coriolis_matrix(M, nu) + damping_matrix(Dl, Dq, nu),
               np.array((u_d, v_d, w_d, 0.0, 0.0, r_d)))
    g = restoring_forces(W, B, r_g, r_b, phi, theta)
    e_nu = (nu[0] - u_d, nu[1] - v_d, nu[2] - w_d, nu[5] - r_d)
    F = _J1T_times(J1_rows_nb(phi, theta, psi), (e_x, 0.0, e_z))   # at the sonar point
    position = (F[0], F[1], F[2], (math.cos(phi) / math.cos(theta)) * e_psi + lever_x * F[1])
    tau = np.empty(4)
    for i in range(4):
        row = ACTUATED[i]
        feed_forward = Mv[row] + CDv[row] + g[row]
        tau[i] = feed_forward - k[i] * e_nu[i] - position[i]
    return tau


@njit(cache=True)
def integral_force_at_co(f_I: np.ndarray, phi: float, theta: float, psi: float) -> np.ndarray:
    """The integral action's {I} force ``f_I`` (N, at CO) as body X, Y, Z and N: ``J1^T f_I``
    and no moment (the bias it cancels, buoyancy, thrust or damping error, acts at CO).

    Returns
    -------
    ndarray, shape (4,)
        N, N m.
    """
    fx, fy, fz = _J1T_times(J1_rows_nb(phi, theta, psi), f_I)
    return np.array((fx, fy, fz, 0.0))


#: the law's thrust box may exceed what the link delivers by this fraction before an arm is
#: refused (the rounding of a full-scale figure)
AUTHORITY_MARGIN = 0.005
AXES = ("X", "Y", "Z", "N")


def authority_shortfall(tau_max, delivered) -> list[tuple[str, float, float]]:
    """The axes on which the vehicle delivers less than the law's box: ``tau_max`` (X, Y, Z,
    N: N, N m; shape (4,)) against ``delivered``, the most the link gives on each at full
    stick (the autopilot's gains applied). Returns (axis, delivered, tau_max) for each axis
    short by more than :data:`AUTHORITY_MARGIN`, [] when the box fits: a law that counts on
    thrust that never arrives winds its integrators up and misjudges its thrusters (the surge
    monitor) and its evasions (review 20, finding 5)."""
    return [(a, float(d), float(m)) for a, d, m in zip(AXES, delivered, tau_max)
            if not float(d) >= float(m) * (1.0 - AUTHORITY_MARGIN)]


@njit(cache=True)
def saturate(tau: np.ndarray, tau_max: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Clip X, Y, Z, N to +-tau_max, per DOF.

    Returns
    -------
    tau_sat : ndarray, shape (4,)
    saturated : ndarray of bool, shape (4,)
        True where the command was clipped.
    """
    n = len(tau)
    out, sat = np.empty(n), np.empty(n, np.bool_)
    for i in range(n):
        t, m = float(tau[i]), float(tau_max[i])
        clipped = abs(t) > m   # (NaN passes through unclipped, as np.clip passes it)
        out[i] = math.copysign(m, t) if clipped else t
        sat[i] = clipped
    return out, sat


@njit(cache=True)
def integral_action(I: np.ndarray, fi: np.ndarray, sat: np.ndarray, steady: np.ndarray,
                    errors: tuple, dt: float, ki: tuple, tau_max: np.ndarray,
                    axes: tuple) -> None:
    """The integral action's integrators advanced by one tick, in place (not in the paper:
    :class:`WallFollower`'s docstring): conditional integration with a clamp.

    For each axis k (distance, along-wall speed, depth): with ``ki[k] <= 0`` its integral and
    force are 0; else ``I[k] += e_k dt`` while ``axes[k]``, ``dt > 0``, ``|e_k| <`` the axis'
    :data:`INTEGRAL_BAND` and the axis was not saturated this tick (``sat[k]``), then ``I[k]``
    is clipped to ``+-INTEGRAL_LIMIT_FRACTION tau_max[k] / ki[k]`` and ``fi[k] = ki[k] I[k]``.
    The along-wall speed (k = 1) also keeps the low-pass of its error, ``steady[0]`` (time
    constant :data:`ALONG_WALL_STEADY_S`, on every tick its axis integrates, a finite
    error); while that is beyond :data:`ALONG_WALL_GATE_MPS` (a current along the wall: the comment of
    :data:`ALONG_WALL_STEADY_S`) its integrator runs on any error, its axis not saturated;
    its clamp is :data:`ALONG_WALL_LIMIT_FRACTION`'s.

    Parameters
    ----------
    I : ndarray, shape (3,)
        The integrals of e_x ({I} sign, m s), e_ydot (m) and e_z (m s); updated.
    fi : ndarray, shape (3,)
        ``ki I``, N (the force added is ``-J1^T fi``, at CO); updated.
    sat : ndarray of bool (or of 1.0 / 0.0), shape (3,)
        X, Y, Z clipped this tick (:func:`saturate`): those axes hold.
    steady : ndarray, shape (1,)
        The along-wall speed error's low-pass, m/s; updated.
    errors : tuple of 3 floats
        (e_x in {I} sign, m; e_ydot, m/s; e_z, m). (A NaN fails the band test.)
    dt : float
        s.
    ki : tuple of 3 floats
        :attr:`Gains.integral`.
    tau_max : ndarray, shape (4,)
        Actuator limits, N and N m (the first three are read).
    axes : tuple of 3 bools
        The axes that integrate this tick (station keeping: depth only).
    """
    for k in range(3):
        if ki[k] <= 0.0:
            I[k] = 0.0
            fi[k] = 0.0
            continue
        e = errors[k]
        band = INTEGRAL_BAND[k]
        inside = abs(e) < band
        if k == 1 and axes[k] and dt > 0.0 and math.isfinite(e):
            steady[0] += (e - steady[0]) * (dt / (ALONG_WALL_STEADY_S + dt))
            inside = inside or abs(steady[0]) >= ALONG_WALL_GATE_MPS   # a current along the wall: no band
        if axes[k] and dt > 0.0 and inside and not sat[k]:
            I[k] += e * dt
        frac = ALONG_WALL_LIMIT_FRACTION if k == 1 else INTEGRAL_LIMIT_FRACTION
        lim = frac * tau_max[k] / ki[k]
        i_k = I[k]
        i_k = i_k if i_k > -lim else -lim   # min(lim, max(-lim, I)), as Python's min and max
        I[k] = i_k if i_k < lim else lim
        fi[k] = ki[k] * I[k]


#: where each constant sits in the compiled tick's ``law`` array (:func:`law_constants`): the
#: nominal model's M (6 x 6, row-major), Dl, Dq, W, B, r_g, r_b, tau_max; the gains' kinematic,
#: dynamic and integral tuples; the sonar's lever arm x and eq. 7's approach bound
_LAW_M, _LAW_DL, _LAW_DQ, _LAW_W, _LAW_B, _LAW_RG, _LAW_RB = 0, 36, 42, 48, 49, 50, 53
_LAW_TAU_MAX, _LAW_KIN, _LAW_DYN, _LAW_KI, _LAW_LEVER, _LAW_VMAX, _LAW_N = 56, 60, 63, 67, 70, 71, 72


def law_constants(model: NominalModel, gains: Gains, lever_x: float, v_max: float) -> np.ndarray:
    """What :func:`control_tick` reads that does not change from tick to tick, as one array
    (one argument to hand to the compiled tick, not a dozen): :attr:`NominalModel.terms`,
    its tau_max, :attr:`Gains.kinematic`, :attr:`Gains.dynamic`, :attr:`Gains.integral`,
    the sonar's x from CO (m) and eq. 7's approach bound (m/s, 0: unbounded), at the
    offsets ``_LAW_*``. Shape (72,), the same floats."""
    M, Dl, Dq, W, B, r_g, r_b = model.terms
    law = np.concatenate((np.ravel(M), Dl, Dq, (W, B), r_g, r_b, model.tau_max, gains.kinematic,
                          gains.dynamic, gains.integral, (lever_x, v_max))).astype(np.float64)
    assert law.shape == (_LAW_N,)
    return law


#: where each part of the follower's array (:attr:`WallFollower._work`, the compiled tick's
#: ``work``) sits: the integrals I, the forces fi, the saturation sat (1.0 / 0.0) of the
#: integrators and the along-wall error's low-pass (:func:`integral_action`'s ``steady``);
#: the tick's tau_raw and f_I
_WORK_I, _WORK_FI, _WORK_SAT, _WORK_STEADY, _WORK_RAW, _WORK_F_I, _WORK_N = 0, 3, 6, 9, 10, 14, 17


#: the compiled tick's one signature (given: a caller's int converts, nothing compiles again
#: in the control loop): the state and setpoint floats, the follower's array (its
#: integrators, and the raw thrust and integral force the tick writes), the law's constants,
#: dt, the thrust array it writes, the tuning journal's segment, the tick's time for it and
#: whether the thrust is sent
_TICK_SIGNATURE = ("(" + ", ".join(["float64"] * 13) + ", float64[::1], float64[::1], "
                   "float64, float64[::1], float64[:, ::1], float64, boolean)")

#: the segment :func:`control_tick` is handed when no journal takes the tick (never written:
#: its ``seg_t`` is then NaN)
NO_SEGMENT = np.zeros((5, 12))


@njit(cache=True)
def thrust_sent(tau, thrust_on: bool) -> bool:
    """The rule of what a tick sends: its thrust ``tau`` (X, Y, Z, N) when its thrust is on
    (armed, a mode that flies) and all four are finite; else zero thrust (the engine alarms a
    non-finite one).

    Parameters
    ----------
    tau : sequence of 4 floats
        The tick's saturated thrust, N and N m.
    thrust_on : bool
        The tick's thrust is sent (``core.engine.Engine.tick``'s judgement before its law).

    Notes
    -----
    The one rule for both: :func:`control_tick` calls it compiled (the thrust the tuning
    journal takes), the engine's tick as Python on the thrust's floats (``py_func``: a
    compiled call from Python costs more than the four ``isfinite``).
    """
    return thrust_on and (math.isfinite(tau[0]) and math.isfinite(tau[1])
                          and math.isfinite(tau[2]) and math.isfinite(tau[3]))


@njit(_TICK_SIGNATURE, cache=True)
def control_tick(x: float, psi: float, z: float, phi: float, theta: float, u: float, v: float,
                 w: float, r: float, x_d: float, z_d: float, psi_d: float, ydot_d: float,
                 work: np.ndarray, law: np.ndarray, dt: float, tau: np.ndarray,
                 seg: np.ndarray, seg_t: float, thrust_on: bool):
    """One control tick's laws from the estimated state, in the order :meth:`WallFollower.step`
    applies them: the errors (the {I} distance and depth errors, the wrapped yaw error, the
    vehicle's along-wall speed error: :func:`core.fusion.along_wall_rate`), eq. 7, its rate,
    both moved to CO, eq. 8 plus the integral force of the ticks before, saturation; then the
    integrators advance (:func:`integral_action`, when ``dt > 0``); then, when ``seg_t`` is a
    time, the tick taken into the tuning journal's open segment (:func:`core.tuning.segment_update`:
    the errors as the engine reports them, the thrust sent, the saturation), so that the
    engine's steady tick makes one compiled call for its law and its journal, not two.

    Parameters
    ----------
    x, psi, z : float
        Estimated distance to the wall (m), wall-relative yaw (rad), depth of CO (m).
    phi, theta : float
        rad.
    u, v, w, r : float
        Estimated body velocity at CO (m/s) and yaw rate (rad/s).
    x_d, z_d, psi_d, ydot_d : float
        The setpoint this tick flies to (m, m, rad, m/s).
    work : ndarray, shape (17,)
        The follower's array (:attr:`WallFollower._work`), at the offsets ``_WORK_*``: the
        integrators' state, updated in place, ``I``, ``fi``, ``sat`` and ``steady`` of
        :func:`integral_action` (``sat`` 1.0 where X, Y, Z were clipped, 0.0 where not;
        it takes this tick's saturation of X, Y, Z); then written, ``tau_raw`` (4: the
        unsaturated X, Y, Z (N), N (N m)) and ``f_I`` (3: the integral force this tick's
        command carries, ``-fi`` before the update, {I}, N).
    law : ndarray, shape (72,)
        :func:`law_constants`: the nominal model, its limits, the gains, the lever arm and
        eq. 7's approach bound.
    dt : float
        Control period, s (0: the integrators hold).
    tau : ndarray, shape (4,)
        Written: the saturated X, Y, Z (N), N (N m). (The caller's new array: an array made
        here costs more to hand back to Python than one passed in.)
    seg : ndarray, shape (5, 12)
        The tuning journal's open segment (``core.tuning._Segment.stats``), updated when
        ``seg_t`` is not NaN (else untouched: :data:`NO_SEGMENT`).
    seg_t : float
        The tick's time for the journal, s; NaN: the journal is not taken here.
    thrust_on : bool
        The engine sends this tick's thrust (armed, a mode that flies): the journal takes
        ``tau`` when it is also finite, else zero thrust (:func:`thrust_sent`, the rule the
        engine's tick sends by, :meth:`core.engine.Engine.tick`).

    Returns
    -------
    flags : int
        X, Y, Z, N clipped, bits 1, 2, 4, 8 (:data:`SATURATION_FLAGS` holds them as arrays).
    e_x : float
        The distance error ``x - x_d``, m (operator sign).
    e_psi, e_z, e_ydot : float
        The wrapped yaw error (rad), the depth error (m), the along-wall speed error (m/s).
    nu_d, nu_d_dot : tuple of 4 floats
        Desired (u, v, w, r) at CO and their rates.
    """
    model = (law[_LAW_M:_LAW_DL].reshape((6, 6)), law[_LAW_DL:_LAW_DQ], law[_LAW_DQ:_LAW_W],
             law[_LAW_W], law[_LAW_B], law[_LAW_RG:_LAW_RB], law[_LAW_RB:_LAW_TAU_MAX])
    tau_max = law[_LAW_TAU_MAX:_LAW_KIN]
    k_kin = (law[_LAW_KIN], law[_LAW_KIN + 1], law[_LAW_KIN + 2])
    k_dyn = (law[_LAW_DYN], law[_LAW_DYN + 1], law[_LAW_DYN + 2], law[_LAW_DYN + 3])
    k_i = (law[_LAW_KI], law[_LAW_KI + 1], law[_LAW_KI + 2])
    lever_x, v_max = law[_LAW_LEVER], law[_LAW_VMAX]
    I, fi, sat = work[_WORK_I:_WORK_FI], work[_WORK_FI:_WORK_SAT], work[_WORK_SAT:_WORK_STEADY]
    steady = work[_WORK_STEADY:_WORK_RAW]
    tau_raw, f_I = work[_WORK_RAW:_WORK_F_I], work[_WORK_F_I:_WORK_N]
    e_x = -(x - x_d)                                # {I} coordinate error (X_I = -x)
    e_z = z - z_d
    e_psi = wrap_nb(psi - psi_d)
    # the vehicle's (CO's) speed along the wall, as its DVL measures it (the paper's Fig. 9):
    # the sonar head's own swing l r under wave-frequency yaw stays out of it
    e_ydot = along_wall_rate(psi, phi, theta, (u, v, w)) - ydot_d
    for k in range(3):
        f_I[k] = -fi[k]                             # the integral force applied this tick, {I}
    v1_sonar = np.array((u, v + lever_x * r, w))     # sonar-point velocity (q dropped)
    v1_d, r_d = kinematic_control(e_x, e_z, e_psi, phi, theta, psi, ydot_d, k_kin, v_max)
    v1_d_dot, r_d_dot = kinematic_control_rates(v1_d, phi, theta, psi, v1_sonar, r, k_kin,
                                                approach_saturated(e_x, k_kin[0], v_max))
    nu_d, nu_d_dot = sonar_to_co(v1_d, r_d, lever_x), sonar_to_co(v1_d_dot, r_d_dot, lever_x)
    tau_raw[:] = (dynamic_control(nu_d, nu_d_dot, (u, v, w, 0.0, 0.0, r), phi, theta, psi,
                                  e_x, e_z, e_psi, model, k_dyn, lever_x)
                  + integral_force_at_co(f_I, phi, theta, psi))
    saturated_tau, saturated = saturate(tau_raw, tau_max)
    tau[:] = saturated_tau
    flags = 0
    for k in range(4):
        flags |= saturated[k] << k
    sat[0], sat[1], sat[2] = saturated[0], saturated[1], saturated[2]
    if dt > 0.0:
        integral_action(I, fi, sat, steady, (e_x, e_ydot, e_z), dt, k_i, tau_max,
                        (True, True, True))
    if not math.isnan(seg_t):   # the tick into the journal's segment, as the engine sends it
        sent = tau if thrust_sent(tau, thrust_on) else np.zeros(4)
        segment_update(seg, seg_t, x - x_d, math.degrees(e_psi), e_z, e_ydot, sent, flags != 0)
    return flags, x - x_d, e_psi, e_z, e_ydot, nu_d, nu_d_dot


#: :func:`looked_control_tick`'s signature: the surge monitor's step's (its window, state and
#: constants, then 10 floats), then :func:`control_tick`'s
_LOOKED_SIGNATURE = ("(float64[:, ::1], float64[::1], float64[:, ::1], "
                     + ", ".join(["float64"] * 10) + ", " + _TICK_SIGNATURE[1:])


@njit(_LOOKED_SIGNATURE, cache=True)
def looked_control_tick(ring: np.ndarray, st: np.ndarray, k: np.ndarray, t_look: float,
                        X: float, u_l: float, v_l: float, w_l: float, r_l: float,
                        phi_l: float, theta_l: float, psi_l: float, lever_x_l: float,
                        x: float, psi: float, z: float, phi: float, theta: float, u: float,
                        v: float, w: float, r: float, x_d: float, z_d: float, psi_d: float,
                        ydot_d: float, work: np.ndarray, law: np.ndarray, dt: float,
                        tau: np.ndarray, seg: np.ndarray, seg_t: float, thrust_on: bool):
    """A calm tick's look and law in one compiled call (the engine's steady tick): the surge
    monitor's step (:func:`core.actuator_monitor.surge_step_sonar`, the ladder's tick look,
    ``core.engine.evasion``), then, when it has nothing to say, :func:`control_tick`.

    Parameters
    ----------
    ring, st, k, t_look, X, u_l, v_l, w_l, r_l, phi_l, theta_l, psi_l, lever_x_l
        :func:`core.actuator_monitor.surge_step_sonar`'s arguments.
    x, ..., thrust_on
        :func:`control_tick`'s.

    Returns
    -------
    code : int
        The monitor's step's code: 0, nothing to say, and the law ran; any other (news, or
        the tick left to the monitor's own update), the law did not run (nothing of it
        written): the ladder judges the news first.
    flags, e_x, e_psi, e_z, e_ydot, nu_d, nu_d_dot
        :func:`control_tick`'s (zero and NaN when the law did not run).
    """
    code = surge_step_sonar(ring, st, k, t_look, X, u_l, v_l, w_l, r_l, phi_l, theta_l, psi_l,
                            lever_x_l)
    if code != 0:
        nan4 = (math.nan, math.nan, math.nan, math.nan)
        return code, 0, math.nan, math.nan, math.nan, math.nan, nan4, nan4
    flags, e_x, e_psi, e_z, e_ydot, nu_d, nu_d_dot = control_tick(
        x, psi, z, phi, theta, u, v, w, r, x_d, z_d, psi_d, ydot_d, work, law, dt, tau, seg,
        seg_t, thrust_on)
    return 0, flags, e_x, e_psi, e_z, e_ydot, nu_d, nu_d_dot


# --------------------------------------------------------------------------------------------
# a surge thruster that does not respond (core.actuator_monitor): evade with sway and yaw

#: the evasion heading: atan(u_F / v_max) plus this margin, within EVADE_HEADING_DEG
EVADE_MARGIN_DEG = 20.0
EVADE_HEADING_DEG = (45.0, 80.0)
#: surge command while evading, a fraction of the limit astern: it backs off if the thruster
#: answers, and the monitor sees that it answers
EVADE_ASTERN_FRACTION = 0.5
#: natural frequency of the evasion's yaw loop, rad/s (critically damped)
EVADE_YAW_OMEGA = 4.0


def evasion_heading(surge_force_N: float, model: "NominalModel", side: int,
                    current_mps: float = 0.0) -> float:
    """Wall-relative heading (rad) at which full sway carries the vehicle off the wall
    although its surge is pushed ahead by a force ``F`` it cannot cancel.

    At heading ``psi = s a`` (s = +1 or -1) with surge force F and sway ``s Y_max``, the
    body settles at the terminal speeds ``u_F`` and ``v_max`` of the nominal model's damping
    (:func:`terminal_speed`: the anisotropic drag, not the thrust vector, sets the course),
    and the speed into the wall is ``u_F cos a - v_max sin a`` (eq. 2's first row): away from
    the wall for ``a > atan(u_F / v_max)``. The heading is that angle plus
    :data:`EVADE_MARGIN_DEG`, within :data:`EVADE_HEADING_DEG`. Reference vehicle: 10 N
    stuck ahead gives u_F = 0.32 m/s against v_max = 0.32 m/s (20 N), 45 + 20 = 65 deg,
    0.15 m/s away; 40 N gives 0.72 m/s, 66 deg + 20 clipped to 80 deg, 0.19 m/s away
    (the 120 deg fan still sees the wall on its port or starboard beams).

    A current setting the vehicle onto the wall at ``c`` = ``current_mps`` (over ground,
    the terminal speeds being through the water) adds ``c`` to the speed into the wall: away
    for ``sqrt(u_F^2 + v_max^2) sin(a - atan(u_F / v_max)) > c``, the angle
    ``atan(u_F / v_max) + asin(c / sqrt(u_F^2 + v_max^2))`` plus the margin (0.2 m/s with
    10 N stuck: 45 + 26 + 20 deg clipped to 80 deg, 0.06 m/s away). ``c`` 0: the heading as
    before, to the bit.
    """
    u_f = terminal_speed(max(float(surge_force_N), 0.0), float(model.Dl[0]), float(model.Dq[0]))
    v_max = terminal_speed(float(model.tau_max[1]), float(model.Dl[1]), float(model.Dq[1]))
    a = math.degrees(math.atan2(u_f, v_max)) + EVADE_MARGIN_DEG
    if current_mps > 0.0:
        a += math.degrees(math.asin(min(1.0, current_mps / math.hypot(u_f, v_max))))
    lo, hi = EVADE_HEADING_DEG
    return (1.0 if side >= 0 else -1.0) * math.radians(min(hi, max(lo, a)))


def evasion_control(psi: float, nu: np.ndarray, psi_e: float, model: "NominalModel") -> np.ndarray:
    """Surge, sway and yaw of the evasion (the heave row is the caller's), before saturation.

    ``X = -EVADE_ASTERN_FRACTION X_max``; ``Y = sign(psi_e) Y_max`` (full sway away from the
    wall once turned: its {I} x component is ``-Y_max sin|psi|``); yaw to ``psi_e`` with the
    nominal model's yaw row as eq. 8 writes it, ``N = I_z (-w^2 e_psi - 2 w r) + (C(nu) nu)_N
    + (D(nu) nu)_N`` (w = :data:`EVADE_YAW_OMEGA`): the C term cancels the Munk moment
    ``(M_22 - M_11) u v`` of the crabbing hull (6.5 N m of the 8 N m limit with 40 N stuck
    ahead and full sway), which would otherwise hold the heading 10 deg short.

    Parameters
    ----------
    psi : float
        Wall-relative yaw, rad.
    nu : ndarray, shape (6,)
        Body velocity at CO [u, v, w, p, q, r], m/s and rad/s.
    psi_e : float
        Evasion heading, rad (:func:`evasion_heading`).
    model : NominalModel

    Returns
    -------
    ndarray, shape (4,)
        X, Y (N), Z = 0, N (N m).
    """
    nu = np.asarray(nu, dtype=float)
    w, r = EVADE_YAW_OMEGA, float(nu[5])
    e = wrap(psi - psi_e)
    iz = float(model.M[5, 5])
    n = iz * (-w * w * e - 2.0 * w * r) + float(((model.C(nu) + model.D(nu)) @ nu)[5])
    tm = model.tau_max
    return np.array([-EVADE_ASTERN_FRACTION * float(tm[0]), math.copysign(float(tm[1]), psi_e),
                     0.0, n])


# --------------------------------------------------------------------------------------------
# one control tick


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """What one control tick produced.

    tau : (4,) saturated X, Y, Z (N), N (N m); tau_raw : (4,) before saturation
    saturated : (4,) bool, read-only (one of :data:`SATURATION_FLAGS`, shared between ticks)
    nu_d, nu_d_dot : tuples of 4, desired u, v, w, r at CO and derivatives
    e_x : distance error x - x_d (m, operator sign); e_psi : rad; e_z : m
    e_ydot : along-wall velocity error of the vehicle (CO), m/s
    tau_i : (3,) the force integral action added this tick, in {I} (into the wall, along it,
    down), N, at CO (zeros when it is off)
    """

    tau: np.ndarray
    tau_raw: np.ndarray
    saturated: np.ndarray
    nu_d: tuple
    nu_d_dot: tuple
    e_x: float
    e_psi: float
    e_z: float
    e_ydot: float
    tau_i: np.ndarray


class WallFollower:
    """Eq. 7, its derivative, eq. 8, the integral action and saturation, once per control tick.

    Parameters
    ----------
    model : NominalModel
    gains : Gains
    setpoint : Setpoint
    lever_arm : (3,) sonar position from CO, m (only the x component is used).

    ``setpoint``, ``gains`` and ``model`` may be reassigned at any time (the engine does so on
    operator commands); the next :meth:`step` uses them.

    Integral action (gains ``ki_x``, ``ki_y``, ``ki_z``, on in the default :class:`Gains`;
    0 turns each off): the integrals of the distance error ``e_x`` ({I} sign, m s), of the
    vehicle's along-wall speed error (CO's, m) and of the depth error (m s) add
    ``- J1^T [ki_x I_x, ki_y I_y, ki_z I_z]`` to eq. 8's X, Y, Z (a force at CO: applied at
    the sonar, as eq. 8's position term is, its moment would turn the vehicle off the wall to
    cancel a sway bias). Each integrator advances (explicit Euler, ``dt`` of :meth:`step`)
    only while its error is inside :data:`INTEGRAL_BAND` and its axis was not saturated on
    the previous tick, and its force is clipped to :data:`INTEGRAL_LIMIT_FRACTION` of that
    axis' limit (conditional integration with a clamp: no wind-up on the approach or against
    saturation); the along-wall speed's also beyond its band while its error's low-pass says
    a current holds it there (:data:`ALONG_WALL_STEADY_S`; its clamp
    :data:`ALONG_WALL_LIMIT_FRACTION`'s).
    :meth:`reset_integral` clears them (and that low-pass); a gain set to 0 clears its integrator.
    ``step`` without ``dt`` (as the closed-loop tests of the paper's eq. 8 call it) leaves
    them at zero.
    """

    def __init__(self, model: NominalModel, gains: Gains | None = None,
                 setpoint: Setpoint | None = None,
                 lever_arm: tuple[float, float, float] = SONAR_LEVER_ARM) -> None:
        self.lever_arm = tuple(float(a) for a in lever_arm)
        self._model = model
        self._gains = gains or Gains()
        self._setpoint = setpoint or Setpoint()
        # the integrators' state, as the compiled law updates it in place (integral_action),
        # and the tick's raw thrust and integral force: one array (one argument of the
        # compiled tick, control_tick's ``work``), its parts views of it made here once
        w = self._work = np.zeros(_WORK_N)
        self._I = w[_WORK_I:_WORK_FI]        # integrals of e_x (m s), e_ydot (m), e_z (m s)
        self._fi = w[_WORK_FI:_WORK_SAT]     # ki * I, N: the force added is -J1^T of it, at CO
        self._sat = w[_WORK_SAT:_WORK_STEADY]   # X, Y, Z saturated on the last tick (1.0, 0.0)
        self._steady = w[_WORK_STEADY:_WORK_RAW]   # the along-wall error's low-pass, m/s
        self._tau_raw = w[_WORK_RAW:_WORK_F_I]   # the last tick's tau_raw (4,) and f_I (3,)
        self._f_I = w[_WORK_F_I:_WORK_N]
        # (the Gains, their (kinematic, dynamic, integral); the model, the approach bound and
        # the compiled tick's law_constants of them): kept while the same objects are in force
        self._k: tuple = (None, None, None, None, None)
        #: eq. 7's speed towards or away from the wall at most, m/s (0: unbounded;
        #: :func:`approach_saturated`); the engine sets it from EngineConfig.approach_speed_mps
        self.approach_speed_mps = 0.0
        #: when the integrators last started over from zero with the integral gains in force,
        #: s of the caller's clock (:meth:`reset_integral`'s ``t``); NaN: not known (never
        #: reset on a clock, or an integral gain changed since): what they hold then is not
        #: known to be learnt (core.engine.evasion ``sea_calm``)
        self.integral_from = math.nan
        #: the deepest z_d the law asks for, m (``inf``: no limit): the engine holds it at
        #: :func:`depth_limit` of the water's depth it knows (a floor risen under the vehicle
        #: holds the depth law off it; the setpoint itself unchanged)
        self.depth_limit = math.inf

    def z_d_held(self, z_d: float | None = None) -> float:
        """The depth the law asks for: ``z_d`` (m; None: the setpoint's), no deeper than
        :attr:`depth_limit`."""
        z_d = self._setpoint.z_d if z_d is None else z_d
        return z_d if z_d <= self.depth_limit else self.depth_limit

    @property
    def setpoint(self) -> Setpoint:
        return self._setpoint

    @setpoint.setter
    def setpoint(self, sp: Setpoint) -> None:
        if not isinstance(sp, Setpoint):
            raise ValueError(f"setpoint: expected a Setpoint, got {type(sp).__name__}")
        self._setpoint = sp

    @property
    def gains(self) -> Gains:
        return self._gains

    @gains.setter
    def gains(self, g: Gains) -> None:
        if not isinstance(g, Gains):
            raise ValueError(f"gains: expected a Gains, got {type(g).__name__}")
        if g.integral != self._gains.integral:   # (the force held is ki I: no longer learnt)
            self.integral_from = math.nan
        self._gains = g

    @property
    def model(self) -> NominalModel:
        return self._model

    @model.setter
    def model(self, m: NominalModel) -> None:
        self._model = m

    @property
    def integral(self) -> np.ndarray:
        """(3,) the integrals of e_x (m s), e_ydot (m) and e_z (m s); a copy."""
        return self._I.copy()

    @property
    def integral_force(self) -> np.ndarray:
        """(3,) the force the integrators add, ``-[ki_x I_x, ki_y I_y, ki_z I_z]``, N, in {I}
        (into the wall, along it, down), at CO; a copy."""
        return -self._fi

    def state(self) -> dict:
        """The follower's state: setpoint, gains, integrators and the saturation they saw
        (a recording's start, :mod:`core.engine.state`: the integrals and the saturation as
        lists of floats and bools, the force an array)."""
        return {"_setpoint": self._setpoint, "_gains": self._gains, "_I": self._I.tolist(),
                "_fi": self._fi.copy(), "_sat": [s != 0.0 for s in self._sat.tolist()],
                "_steady": float(self._steady[0]), "integral_from": self.integral_from}

    def restore(self, state: dict) -> None:
        """Take back what :meth:`state` gave (the integrators into their one array)."""
        for k, v in state.items():
            if k == "_I" or k == "_fi":
                getattr(self, k)[:] = np.asarray(v, dtype=float)
            elif k == "_steady":
                self._steady[0] = float(v)
            elif k == "_sat":
                self._sat[:] = [1.0 if s else 0.0 for s in v]
            else:
                setattr(self, k, v)

    def reset_integral(self, t: float = math.nan) -> None:
        """Clear the integrators (the engine does so when disarmed); ``t``, s: when (they
        learn from then on: :attr:`integral_from`; NaN: not known)."""
        self._work[_WORK_I:_WORK_RAW] = 0.0
        self.integral_from = float(t)

    def _gain_tuples(self) -> tuple:
        """(kinematic, dynamic, integral) of the gains in force (:class:`Gains`), kept while
        the same Gains object is (a change replaces it)."""
        g, k = self._gains, self._k
        if k[0] is not g:
            k = self._k = (g, (g.kinematic, g.dynamic, g.integral), None, None, None)
        return k[1]

    def integrate(self, errors: tuple, dt: float, axes: tuple = (True, True, True)) -> None:
        """Advance the integrators by ``dt`` (s) with ``errors`` = (e_x in {I} sign, m;
        e_ydot, m/s; e_z, m), only on ``axes`` and within the band (see the class docstring),
        then recompute the clipped integral force (:func:`integral_action`, compiled)."""
        integral_action(self._I, self._fi, self._sat, self._steady,
                        (float(errors[0]), float(errors[1]), float(errors[2])), float(dt),
                        self._gain_tuples()[2], self._model.tau_max,
                        (bool(axes[0]), bool(axes[1]), bool(axes[2])))

    def note_saturation(self, saturated) -> None:
        """Record which of X, Y, Z were clipped this tick (integration pauses on those)."""
        sat = self._sat
        sat[0], sat[1], sat[2] = (1.0 if saturated[0] else 0.0, 1.0 if saturated[1] else 0.0,
                                  1.0 if saturated[2] else 0.0)

    def warm(self) -> None:
        """Load the compiled laws called with signatures of their first call
        (:func:`integral_action`, and station keeping's :func:`kinematic_control`,
        :func:`dynamic_control`, :func:`integral_force_at_co`, :func:`saturate`) from numba's
        cache, compiling them if none is cached: one tick and one integration of a throwaway
        follower with this one's model, gains and setpoint (this one's integrators untouched),
        and one call of each law. (:func:`control_tick`, whose one signature is given, loads
        when this module is imported.)

        A real-time loop calls it before its first tick (:func:`core.clock.run_realtime`):
        otherwise the first tick of station keeping loads them (~20 ms CPU, a whole 50 Hz
        period) mid-trial. A lockstep run leaves it to that first tick.
        """
        f = WallFollower(self._model, self._gains, self._setpoint, self.lever_arm)
        f.tick(self._setpoint.x_d, 0.0, self._setpoint.z_d, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.02)
        f.integrate((0.0, 0.0, 0.0), 0.02)
        # station keeping's laws (core.engine.laws, SEARCHING), called with the types it passes
        g, terms = f.gains, self._model.terms
        kinematic_control(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, g.kinematic, 0.0)
        tau_raw = dynamic_control(np.zeros(4), np.zeros(4), np.zeros(6), 0.0, 0.0, 0.0, 0.0, 0.0,
                                  0.0, terms, g.dynamic, self.lever_arm[0])
        saturate(tau_raw + integral_force_at_co(np.zeros(3), 0.0, 0.0, 0.0), self._model.tau_max)

    def _law_k(self) -> tuple:
        """(gains, their parts, model, approach bound, :func:`law_constants`) in force: made
        again when the gains, the model or the bound changed (the law's constants array is
        ``[4]``, what :func:`control_tick` takes; the engine's quiet tick takes it too)."""
        k, g, m, v_max = self._k, self._gains, self._model, self.approach_speed_mps
        if k[0] is not g or k[2] is not m or k[3] != v_max:   # a change replaces them
            k = self._k = (g, (g.kinematic, g.dynamic, g.integral), m, v_max,
                           law_constants(m, g, self.lever_arm[0], float(v_max)))
        return k

    def tick(self, x: float, psi: float, z: float, phi: float, theta: float, u: float,
             v: float, w: float, r: float, dt: float = 0.0, x_d: float | None = None,
             z_d: float | None = None, ydot_d: float | None = None,
             segment: np.ndarray | None = None, t: float = math.nan,
             thrust_on: bool = False, keep: bool = False, look: tuple | None = None
             ) -> tuple | int:
        """One tick from the estimated state, as a tuple in the order of
        :class:`ControlOutput`'s fields (what :meth:`step` returns, without building it: the
        engine's tick reads this). ``x_d``, ``z_d``, ``ydot_d``: the setpoint's replaced for
        this tick only (the engine's hold-off distance, WALL END's along-wall speed, 0 for
        TOO NEAR; each within :data:`SETPOINT_BOUNDS` by its making: not checked again),
        m, m, m/s. ``segment``, ``t``, ``thrust_on``: the tuning journal's open segment
        that takes this tick at time ``t`` (s) in the same compiled call, with the thrust if
        it is sent (:func:`control_tick`); None: no journal. ``keep``: the tick's tau_raw
        and tau_i returned as the follower's own two arrays, which the next tick writes
        again (the engine's, read within its tick), not as copies. ``look``: the surge
        monitor's step's arguments (the engine's calm tick: its tick look in the law's
        compiled call, :func:`looked_control_tick`); when that step has something to say, its
        code (an int) is returned and nothing else is done. Other parameters as
        :meth:`step`."""
        sp = self._setpoint
        k = self._law_k()
        tau = _empty(4)
        # the errors, eq. 7, its rate, eq. 8 with the integral force, saturation, then the
        # integrators (compiled: control_tick; the saturation flags one of SATURATION_FLAGS)
        if look is None:
            flags, e_x, e_psi, e_z, e_ydot, nu_d, nu_d_dot = control_tick(
                x, psi, z, phi, theta, u, v, w, r, sp.x_d if x_d is None else x_d,
                self.z_d_held(z_d), sp.psi_d,
                sp.ydot_d if ydot_d is None else ydot_d, self._work, k[4], dt, tau,
                NO_SEGMENT if segment is None else segment, math.nan if segment is None else t,
                thrust_on)
        else:
            code, flags, e_x, e_psi, e_z, e_ydot, nu_d, nu_d_dot = looked_control_tick(
                *look, x, psi, z, phi, theta, u, v, w, r, sp.x_d if x_d is None else x_d,
                self.z_d_held(z_d), sp.psi_d,
                sp.ydot_d if ydot_d is None else ydot_d, self._work, k[4], dt, tau,
                NO_SEGMENT if segment is None else segment, math.nan if segment is None else t,
                thrust_on)
            if code:
                return code
        tau_raw, f_I = (self._tau_raw, self._f_I) if keep else (self._tau_raw.copy(),
                                                                self._f_I.copy())
        return (tau, tau_raw, SATURATION_FLAGS[flags], nu_d, nu_d_dot, e_x, e_psi, e_z, e_ydot,
                f_I)

    def step(self, x: float, psi: float, z: float, phi: float, theta: float,
             u: float, v: float, w: float, r: float, dt: float = 0.0) -> ControlOutput:
        """One tick from the estimated state.

        Parameters
        ----------
        x : float  distance sonar-wall, m
        psi : float  wall-relative yaw, rad
        z : float  depth of CO, m
        phi, theta : float  rad
        u, v, w, r : float  body velocity at CO (m/s) and yaw rate (rad/s)
        dt : float
            Control period, s: the integrators advance by it after this tick's command
            (0: they hold). The command uses the integral force of the previous ticks.
        """
        return ControlOutput(*self.tick(x, psi, z, phi, theta, u, v, w, r, dt))
