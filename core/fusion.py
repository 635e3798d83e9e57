"""Sensor fusion between sonar fixes (paper II-B-2): trapezoidal dead reckoning of the wall
distance ``x`` and the wall-relative yaw ``psi`` from DVL velocity and gyro yaw rate,
restarted at every accepted sonar fix, aware of the fix's capture time.

Conventions (docs/ARCHITECTURE.md): ``x`` is the *distance* from the sonar to the wall, the
{I} x axis points into the wall, so the sonar's {I} coordinate is ``-x`` and

    d x / dt = - J1^1(eta2) v1,      d y_I / dt = J1^2(eta2) v1,      d psi / dt = r

with ``J1^k`` the k-th row of eq. 2, ``eta2 = (phi, theta, psi)`` (psi wall-relative) and
``v1`` the velocity of the *sonar point*: the DVL's body velocity at CO plus
``omega x r_s`` with ``omega = (0, 0, r)`` (roll and pitch rates are not measured; eq. 6
treats them as bounded inputs), i.e. ``v1 = (u - l_y r, v + l_x r, w)``. The DVL sample is
taken as the velocity of CO: a DVL mounted elsewhere must be moved to CO upstream
(``v_CO = v_DVL - omega x r_DVL``).

Uncertainty: the estimate carries a variance for x and psi. A fix restarts the dead
reckoning, so it sets the variance back to the fix's own noise figure ``R`` (the detector's
``fix_sigma_x_m``, ``fix_sigma_psi_deg``); from there it grows with the dead-reckoning time
``a`` since the fix's capture, as a velocity and a yaw-rate error held over ``a``::

    P_x(a) = R_x + (sigma_v a)^2,      P_psi(a) = R_psi + (sigma_r a)^2

with ``sigma_v`` = 0.01 m/s (DVL noise and bias, the sonar point's unmeasured roll/pitch
motion in waves) and ``sigma_r`` = 0.05 deg/s (gyro), :class:`WallEstimator`'s
``dr_sigma_v_mps`` and ``dr_sigma_r_deg_s``. The detector's innovation gate judges each fix
against it; :class:`ConsistencyMonitor` watches the mean normalised innovation.

Depth: a depth sample is taken as it comes unless it jumps from the last accepted one by
more than ``depth_gate_m + depth_rate_max_mps * dt`` (a vehicle cannot change depth faster
than that; a pressure sensor's spike or a garbled frame can): such a sample is refused and
counted. Within a run of refusals the gate stops widening (it stays as it was at the run's
first refusal: else a sensor giving only outliers has one taken as soon as the vehicle could
have moved so far). If the refused samples agree with each other (each within the gate of the
one before) for ``depth_reacquire_s``, the depth really moved (a sensor re-zeroed, a fast
dive): the newest sample is accepted and the jump reported. Refused samples that disagree
are outliers both ways, not a move: that run re-acquires nothing, and the depth's age grows
until a sample is back within the gate (the navigation watchdog's, ``Engine._nav_t``).

DVL: a sample is taken only if the vehicle can have that velocity (:func:`dvl_plausible`:
its speed and acceleration bounds from the nominal model, ``core.limits.
vehicle_velocity_bounds``); else it is a dropout (the last one held, its age growing). A DVL
the sonar's fixes contradict is refused (:meth:`WallEstimator._judge_dvl_by_fix`) and
re-tested on them, taken again once they agree (:meth:`WallEstimator._retest_dvl`).

Gyro: a yaw rate is taken only within the gyros' rated range (:func:`gyro_plausible`,
``core.limits.YAW_RATE_MAX_RAD_S``). A gyro the sonar's fixes contradict (their change of psi
against the integrated yaw rate: :meth:`WallEstimator._judge_gyro_by_fix`, the DVL's verdict's
shape; a steady bias the innovation gate cannot hold, on the fixes it refuses too:
:meth:`WallEstimator._judge_gyro_bias`) is refused, psi then from the fixes alone, and
re-tested on them over a turn (:meth:`WallEstimator._retest_gyro`); the DVL is not judged
on a fix whose psi disputes the estimate's.

Timing: every control tick :meth:`WallEstimator.propagate` integrates from the previous
tick with the trapezoidal rule on the latest sensor values and keeps a short history of
(tick time, inputs, state). A fix captured at ``fix.t`` and delivered later restarts the
state at ``fix.t`` (inputs interpolated between the two ticks around it) and re-integrates
the stored ticks after ``fix.t`` on top of it, so a late fix gives the same estimate as one
applied at its capture time.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from core.detect.config import DetectorConfig
from core.fossen import SONAR_LEVER_ARM, J1_rows_nb, wrap_nb
from core.limits import YAW_RATE_MAX_RAD_S
from core.messages import AttitudeSample, DepthSample, DvlSample, GyroSample
from core.validate import positive

_DEFAULT_DETECTOR = DetectorConfig()
_TWO_PI = 2.0 * math.pi
#: a fix's variance (x m^2, psi rad^2) from the detector's default noise figures
DEFAULT_FIX_VARIANCE = (_DEFAULT_DETECTOR.fix_sigma_x_m ** 2,
                        math.radians(_DEFAULT_DETECTOR.fix_sigma_psi_deg) ** 2)


@dataclass(frozen=True)
class Estimate:
    """The fused state at one control tick.

    (No ``__slots__``: :meth:`WallEstimator.propagate` makes one a tick by setting its
    ``__dict__`` at once.)

    Attributes
    ----------
    t : float
        Time of the estimate, s.
    x : float
        Distance sonar-wall along the wall normal, m (NaN before the first fix).
    psi : float
        Wall-relative yaw, rad (0 facing the wall, clockwise positive; NaN before a fix).
    z : float
        Depth of CO, m (latest depth sample; NaN if none).
    ydot : float
        Velocity of the vehicle (CO) along the wall ({I} y), m/s: second row of eq. 2 times the
        DVL's body velocity, as the paper's Fig. 9 shows it (the sonar head adds its own
        ``l_x r`` swing when the vehicle yaws, which is not the vehicle's speed).
    u, v, w : float
        Body velocity of CO over the ground, m/s (DVL, held through short dropouts; 0 after
        the DVL timeout).
    r : float
        Yaw rate, rad/s (gyro).
    phi, theta : float
        Roll and pitch, rad (attitude; 0 until the first attitude sample).
    fix_age_s : float
        Time since the capture of the last applied sonar fix, s (inf if none).
    valid : bool
        True when x and psi can be trusted: a fix has been applied, it is younger than
        ``max_fix_age_s``, the DVL and gyro are live and the depth is known.
    status : str
        "ok", or what makes the estimate invalid.
    var_x, var_psi : float
        Variance of x (m^2) and psi (rad^2): the last fix's noise figure grown with the
        dead-reckoning time since (module docstring); inf before the first fix.
    dead_reckoning : bool
        True when x and psi are being dead-reckoned from a fix on live DVL and gyro inputs,
        however old the fix (``valid`` then fails only on the fix's age, or on the depth):
        what LOST WALL holds the last known wall on (core.engine); False before the first
        fix and while the DVL or the gyro is lost or stale.
    """

    t: float
    x: float
    psi: float
    z: float
    ydot: float
    u: float
    v: float
    w: float
    r: float
    phi: float
    theta: float
    fix_age_s: float
    valid: bool
    status: str = "ok"
    var_x: float = math.inf
    var_psi: float = math.inf
    dead_reckoning: bool = False


#: the compiled rates' one signature: (psi, phi, theta, v1) floats and a tuple of 3 floats
#: (given, so that a caller's int or numpy float converts, never compiles again mid-loop)
_RATE_SIGNATURE = "float64(float64, float64, float64, UniTuple(float64, 3))"


@njit(_RATE_SIGNATURE, cache=True)
def distance_rate(psi: float, phi: float, theta: float, v1: tuple) -> float:
    """Rate of change of the wall distance, ``dx/dt = -J1^1(eta2) v1`` (paper eq. 2 and the
    x-dot relation of II-B-2, sign flipped because x here is a distance and {I}'s x axis
    points into the wall).

    Parameters
    ----------
    psi, phi, theta : float
        Wall-relative yaw, roll, pitch, rad.
    v1 : tuple of 3 floats
        Body velocity of the sonar point (u, v, w), m/s.

    Returns
    -------
    float, m/s

    Notes
    -----
    Plain floats summed in index order, as numpy's dot of a row with ``v1`` sums them (the
    same to the bit). Compiled (numba, cached: the dead reckoning's step and the control
    law call it compiled, once a tick each); J1 is eq. 2's formula compiled
    (:func:`core.fossen.J1_rows_nb`).
    """
    J = J1_rows_nb(phi, theta, psi)[0]
    u, v, w = v1
    return -float(J[0] * u + J[1] * v + J[2] * w)


@njit(_RATE_SIGNATURE, cache=True)
def along_wall_rate(psi: float, phi: float, theta: float, v1: tuple) -> float:
    """Velocity along the wall, ``ydot = J1^2(eta2) v1`` (second row of paper eq. 2).

    Parameters as :func:`distance_rate` (``v1`` the velocity of the point whose speed along
    the wall is wanted: the estimate's ``ydot`` is CO's); returns m/s. Compiled, as
    :func:`distance_rate`.
    """
    J = J1_rows_nb(phi, theta, psi)[1]
    u, v, w = v1
    return float(J[0] * u + J[1] * v + J[2] * w)


@njit("UniTuple(float64, 3)(float64, float64, float64, float64, float64, float64, float64, "
      "float64, UniTuple(float64, 3))", cache=True)
def dead_reckoning_step(x: float, psi: float, xdot: float, r0: float, dt: float, r1: float,
                        phi: float, theta: float, v1) -> tuple[float, float, float]:
    """One tick of the dead reckoning: the paper's fusion sums (II-B-2) on eq. 2,
    ``delta psi_k = (r_k + r_{k-1}) dt / 2``, ``delta x_k = (xdot_k + xdot_{k-1}) dt / 2``
    with ``xdot_k = -J1^1(eta2_k) v1_k`` (:func:`distance_rate`) at the new yaw ``psi_k``.

    Parameters
    ----------
    x, psi, xdot : float
        The previous tick's distance (m), wall-relative yaw (rad, unwrapped) and distance
        rate (m/s).
    r0 : float
        The previous tick's yaw rate, rad/s.
    dt : float
        Time since the previous tick, s.
    r1, phi, theta : float
        This tick's yaw rate (rad/s), roll and pitch (rad).
    v1 : tuple of 3 floats
        This tick's body velocity of the sonar point, m/s.

    Returns
    -------
    (x, psi, xdot) : floats
        This tick's distance (m), yaw (rad, unwrapped) and distance rate (m/s).

    Notes
    -----
    Compiled (numba, cached) with the rate: one call a tick. Plain floats, the same
    operations in the same order as the Python they were (the same bits: bench/bench_fusion.py
    replays a run's calls against the tree before).
    """
    psi1 = psi + 0.5 * dt * (r0 + r1)
    xdot1 = distance_rate(psi1, phi, theta, v1)
    return x + 0.5 * dt * (xdot + xdot1), psi1, xdot1


@njit("UniTuple(float64, 5)(float64, float64, float64, float64, float64, float64, float64, "
      "float64, UniTuple(float64, 3), UniTuple(float64, 3))", cache=True)
def dead_reckoning_tick(x: float, psi: float, xdot: float, r0: float, dt: float, r1: float,
                        phi: float, theta: float, v1, v_co) -> tuple:
    """A tick of :meth:`WallEstimator.propagate`'s arithmetic in one compiled call: the step
    (:func:`dead_reckoning_step`), then at the new yaw the along-wall speed of CO
    (:func:`along_wall_rate` of ``v_co``, the estimate's ``ydot``) and the yaw wrapped
    (:func:`core.fossen.wrap`).

    Parameters as :func:`dead_reckoning_step`; ``v_co`` the DVL's body velocity of CO,
    m/s (tuple of 3 floats).

    Returns
    -------
    (x, psi, xdot, ydot, psi_wrapped) : floats
        m, rad (unwrapped), m/s, m/s, rad in [-pi, pi).
    """
    x, psi, xdot = dead_reckoning_step(x, psi, xdot, r0, dt, r1, phi, theta, v1)
    return x, psi, xdot, along_wall_rate(psi, phi, theta, v_co), wrap_nb(psi)


#: the variance's exponent (:func:`dead_reckoning_variance`), read by the compiled propagate
#: from the estimator's array at run time: a power whose exponent numba cannot see is libm's
#: ``pow``, the one CPython's ``**`` calls (a constant 2 it compiles to ``x * x``, which
#: differs in the last bit in ~1 case in 1000: 776 of 900 000 random squares; none with the
#: exponent given so)
VARIANCE_POWER = 2.0


@njit("UniTuple(float64, 2)(UniTuple(float64, 2), float64, float64, float64, float64)",
      cache=True)
def dead_reckoning_variance(fix_var: tuple[float, float], sigma_v: float, sigma_r: float,
                            a: float, power: float = VARIANCE_POWER) -> tuple[float, float]:
    """The covariance step between fixes (module docstring): the fix's noise figure grown as
    a velocity and a yaw-rate error held over the dead-reckoning time ``a``,
    ``P_x(a) = R_x + (sigma_v a)^2``, ``P_psi(a) = R_psi + (sigma_r a)^2``.

    Parameters
    ----------
    fix_var : (float, float)
        The fix's ``(R_x, R_psi)``, m^2 and rad^2.
    sigma_v, sigma_r : float
        The velocity (m/s) and yaw-rate (rad/s) errors.
    a : float
        Time since the fix's capture, s (>= 0; inf: no fix).
    power : float
        2 (:data:`VARIANCE_POWER`), given at run time: the square as libm's ``pow``, as
        Python's ``** 2`` gives it.

    Returns
    -------
    (P_x, P_psi) : floats, m^2 and rad^2; (inf, inf) when ``a`` is not finite.

    Notes
    -----
    Compiled (numba, cached): :func:`propagate_state` calls it, and
    :meth:`WallEstimator.variance_at` from Python.
    """
    if not math.isfinite(a):
        return math.inf, math.inf
    return fix_var[0] + (sigma_v * a) ** power, fix_var[1] + (sigma_r * a) ** power


#: the estimate's status as a code (its text built when asked, :func:`status_text`): what
#: makes the dead reckoning not live (:func:`dead_reckoning_inputs`), else the estimate invalid
STATUS_OK, NO_DVL, DVL_STALE, DVL_LOST, NO_GYRO, GYRO_STALE, NO_FIX, FIX_OLD, NO_DEPTH = range(9)
_STATUS_TEXTS = {NO_DVL: "no DVL velocity yet", NO_GYRO: "no gyro yet",
                 NO_FIX: "no sonar fix yet", NO_DEPTH: "no depth yet"}


def status_text(code: int, num: float) -> str:
    """The estimate's ``status`` from its code (:data:`STATUS_OK` ...) and the age it names
    (s: the DVL's, the gyro's, the fix's)."""
    if code == STATUS_OK:
        return "ok"
    if code == DVL_STALE:
        return f"DVL stale {num:.1f} s"
    if code == DVL_LOST:
        return f"DVL bottom lock lost {num:.1f} s"
    if code == GYRO_STALE:
        return f"gyro stale {num:.1f} s"
    if code == FIX_OLD:
        return f"last fix {num:.1f} s old"
    return _STATUS_TEXTS[code]


# The estimator's state, one float64 array (:attr:`WallEstimator._st`): the estimate of the last
# tick first (its fields in Estimate's order but for ``valid`` and ``status``, which are the
# code), then the latest samples (a flag 1.0 where there is one), the estimator's figures, the
# last applied fix and where the history is in its ring (:attr:`WallEstimator._ring`).
(_T, _X, _PSI, _Z, _YDOT, _U, _V, _W, _R, _PHI, _THETA, _AGE, _VAR_X, _VAR_PSI, _CODE, _NUM,
 _DR) = range(17)
_N_EST = 17
(_HAS_DVL, _DVL_T, _DU, _DV, _DW, _DVL_LOST, _DVL_LOST_T, _HAS_GYRO, _GYRO_T, _GR, _HAS_ATT,
 _APHI, _ATHETA, _HAS_DEPTH, _DZ) = range(17, 32)
(_DVL_HOLD, _GYRO_TIMEOUT, _MAX_FIX_AGE, _HISTORY, _SIGMA_V, _SIGMA_R, _LX, _LY,
 _POWER) = range(32, 41)
_FIX_T, _FIX_VX, _FIX_VPSI, _HEAD, _N = range(41, 46)
#: the latest accepted depth sample's time (its depth is ``_DZ``: the depth gate's reference)
_DEPTH_T = 46
#: the DVL's physics gate (:func:`dvl_plausible`): the fastest the vehicle moves over the
#: ground along body x, y, z (m/s) and the most its velocity changes a second on each (m/s^2)
#: plus the noise allowance of one sample (m/s); infinite (no gate) unless set
(_DVL_VMAX_U, _DVL_VMAX_V, _DVL_VMAX_W, _DVL_AMAX_U, _DVL_AMAX_V, _DVL_AMAX_W,
 _DVL_DV_NOISE) = range(47, 54)
#: the sonar's word on the DVL (:meth:`WallEstimator._judge_dvl_by_fix`): the run of fixes
#: that contradicted the dead-reckoned distance (signed: + the estimate farther than the
#: sonar), the capture time of the fix that ended the run (0: none; from then every DVL
#: sample is refused, :func:`dvl_plausible`, until the estimator's reset) and the run's
#: distance-rate error then (m/s); the last judged fix's capture time and its innovation
#: (the prediction less the fix, m: 0 for one applied, the estimate restarted on it)
_DVL_AGAINST_RUN, _DVL_AGAINST_T, _DVL_AGAINST_RATE, _DVL_REF_T, _DVL_REF_D = range(54, 59)
#: the re-test of a DVL the sonar contradicted (:meth:`WallEstimator._retest_dvl`; all 0 while
#: it is trusted): its refused samples' distance rate integrated (:func:`_shadow_dvl`: the last
#: one's time, 0 none, its rate m/s, the integral up to it m), the last re-tested fix (its
#: capture time, 0 none, x m, the integral at it m, its variance m^2), the fixes in a row that
#: agreed with the DVL and the last one's distance-rate error (m/s)
(_SH_T, _SH_RATE, _SH_S, _SH_REF_T, _SH_REF_X, _SH_REF_S, _SH_REF_VAR, _SH_AGREE,
 _SH_ERR) = range(59, 68)
#: the sonar's word on the gyro (:meth:`WallEstimator._judge_gyro_by_fix`, the DVL's shape on
#: psi): the run of fixes whose psi contradicted the integrated yaw rate (signed: + the
#: estimate's psi beyond the fixes'), the capture time of the fix that ended the run (0: none;
#: from then every gyro sample is refused, :func:`gyro_plausible`) and the run's yaw-rate error
#: then (rad/s); the last judged fix's capture time and its psi innovation (rad: 0 for one
#: applied); then its re-test (:meth:`WallEstimator._retest_gyro`; all 0 while it is trusted):
#: the refused samples' yaw rate integrated (:func:`intake_gyro`: the last one's time, 0 none,
#: its rate rad/s, the integral up to it rad), the last re-tested fix (its capture time, 0
#: none, psi rad, the integral at it rad, its variance rad^2), the fixes in a row that agreed
#: and the last one's yaw-rate error (rad/s)
(_GY_AGAINST_RUN, _GY_AGAINST_T, _GY_AGAINST_RATE, _GY_REF_T, _GY_REF_D, _GSH_T, _GSH_RATE,
 _GSH_S, _GSH_REF_T, _GSH_REF_PSI, _GSH_REF_S, _GSH_REF_VAR, _GSH_AGREE, _GSH_ERR) = range(68, 82)
#: ... and its word on a steady bias (:meth:`WallEstimator._judge_gyro_bias`): the run of fixes
#: whose psi innovation grew beyond 3 sigma the same way at any rate (signed), the capture
#: time of the fix before its first (the run's start) and its growths summed (rad)
_GYB_RUN, _GYB_T, _GYB_S = range(82, 85)
#: (the end of the gyro verdict's figures: all 0 while it is trusted and none is under way)
_GY_END = 85
#: the water's depth the core knows (:func:`water_depth`; safety review 19, finding 3): the
#: floor the DVL last showed (the depth of CO taken then plus its altitude, m; ``inf`` none
#: yet) and that sample's time (s), and the floor stated by the configuration (a link
#: file's or scenario's, m; ``inf`` none: ``EngineConfig.floor_depth_m``)
_FLOOR_SEEN, _FLOOR_SEEN_T, _FLOOR_STATED = range(85, 88)
#: the autopilot's yaw's word on the gyro (:meth:`WallEstimator.judge_gyro_by_attitude`, a
#: scanning sonar's): its window (1.0 while one is begun; its start's time, the attitude's yaw
#: and the estimate's psi then, the yaw rate integrated since, the last tick's time; the run
#: of windows beyond the bound, signed, and the run's first window's attitude yaw and psi);
#: whose word refused the gyro (1.0 the attitude's, 0.0 the sonar's fixes') and the attitude's
#: yaw psi last turned with (:meth:`WallEstimator._turn_with_attitude`): state, so that an
#: engine restored mid-verdict goes on as the one recorded (all 0: none begun, the sonar's)
(_AW_ON, _AW_T0, _AW_ATT, _AW_PSI, _AW_TURN, _AW_LAST, _AW_RUN, _AW_ATT0, _AW_PSI0, _GY_BY_ATT,
 _ATT_PSI) = range(88, 99)
_ATT_END = 99
#: ... the run of altitudes agreeing now (:func:`note_floor`; safety review 20, finding 3):
#: its shallowest floor (m), its samples and its first sample's time (s); and the DVL's
#: rated bottom-tracking altitude (m: a report beyond it shows no floor; the configuration's,
#: ``EngineConfig.dvl_max_altitude_m``)
_FLOOR_RUN_M, _FLOOR_RUN_N, _FLOOR_RUN_T, _FLOOR_ALT_MAX = range(99, 103)
_N_STATE = 103
#: the history's ring, a row a tick: its time, inputs (v1, r, phi, theta) and state (x, psi
#: unwrapped, xdot), oldest at ``_HEAD``, ``_N`` rows
_RT, _RV1X, _RV1Y, _RV1Z, _RR, _RPHI, _RTHETA, _RXX, _RPSI, _RXDOT = range(10)
_RING_COLUMNS = 10
_RING_ROWS = 256
#: the compiled calls' codes for what they leave to Python (:func:`propagate_state`,
#: :func:`restart_at_fix`; 0, done): the ring full (nothing changed: to be grown), a time
#: before the last tick's (propagate), a fix older than the history (restart)
_FULL, _BACKWARDS, _BEFORE_HISTORY = 1, 2, 3


@njit(cache=True)
def dead_reckoning_inputs(t: float, st: np.ndarray) -> tuple:
    """The dead reckoning's inputs at ``t`` from the latest samples in ``st``
    (:attr:`WallEstimator._st`): the DVL's velocity of CO held through a loss up to
    ``dvl_hold_s`` (0 after it), the gyro's yaw rate while it is no older than
    ``gyro_timeout_s`` (0 after; 0 while the sonar's verdict refuses it, not stale: psi on the
    fixes alone, :meth:`WallEstimator._judge_gyro_by_fix`), roll and pitch (0 before the
    first attitude sample), and the sonar point's body velocity ``v1 = v_CO + (0, 0, r) x r_s``.

    Returns
    -------
    (v1x, v1y, v1z, r, phi, theta, u, v, w, code, num)
        m/s, rad/s, rad, m/s; :data:`STATUS_OK` or what makes the dead reckoning not live
        (:data:`NO_DVL` ... :data:`GYRO_STALE`) and the age it names, s.
    """
    code, num = STATUS_OK, 0.0
    if st[_HAS_DVL] == 0.0:
        u, v, w, code = 0.0, 0.0, 0.0, NO_DVL
    else:
        held_for = t - st[_DVL_T]
        if held_for > st[_DVL_HOLD]:
            u, v, w = 0.0, 0.0, 0.0
            if st[_DVL_LOST] != 0.0:
                code, num = DVL_LOST, t - st[_DVL_LOST_T]
            else:
                code, num = DVL_STALE, held_for
        else:
            u, v, w = st[_DU], st[_DV], st[_DW]
    if st[_GY_AGAINST_T] != 0.0:   # (the sonar's verdict refuses the gyro: psi from the
        r = 0.0                    # fixes alone, its age the navigation watchdog's)
    elif st[_HAS_GYRO] != 0.0 and t - st[_GYRO_T] <= st[_GYRO_TIMEOUT]:
        r = st[_GR]
    else:
        r = 0.0
        if code == STATUS_OK:
            if st[_HAS_GYRO] != 0.0:
                code, num = GYRO_STALE, t - st[_GYRO_T]
            else:
                code = NO_GYRO
    if st[_HAS_ATT] != 0.0:
        phi, theta = st[_APHI], st[_ATHETA]
    else:
        phi, theta = 0.0, 0.0
    return (u - st[_LY] * r, v + st[_LX] * r, w, r, phi, theta, u, v, w, code, num)


@njit(cache=True)
def dr_sigma_v(st: np.ndarray) -> float:
    """The dead reckoning's velocity noise figure, m/s: ``dr_sigma_v_mps`` (``_SIGMA_V``), or
    the distance-rate error the sonar's fixes measured against the DVL when that is larger
    (the DVL contradicted and refused: :meth:`WallEstimator._judge_dvl_by_fix`; 0 until
    then): the estimate's variance grows as fast as its rate was found wrong, so that the
    gate takes the sonar's next fixes instead of a prediction the DVL made, and the standoff
    rule's 2 sigma widens (a healthy run: ``_SIGMA_V`` itself, the same float)."""
    s, e = st[_SIGMA_V], abs(st[_DVL_AGAINST_RATE])
    return e if e > s else s


@njit(cache=True)
def dr_sigma_r(st: np.ndarray) -> float:
    """The dead reckoning's yaw-rate noise figure, rad/s: ``dr_sigma_r_deg_s`` (``_SIGMA_R``),
    or the yaw-rate error the sonar's fixes measured against the gyro when that is larger (the
    gyro contradicted and refused: :meth:`WallEstimator._judge_gyro_by_fix`; 0 until then),
    as :func:`dr_sigma_v` for the DVL: psi's variance grows as fast as its rate was found
    wrong, so that the gate takes the sonar's next fixes, psi's only source then (a healthy
    run: ``_SIGMA_R`` itself, the same float)."""
    s, e = st[_SIGMA_R], abs(st[_GY_AGAINST_RATE])
    return e if e > s else s


_dr_sigma_v, _dr_sigma_r = dr_sigma_v.py_func, dr_sigma_r.py_func


@njit(cache=True)
def _room(st: np.ndarray, ring: np.ndarray) -> bool:
    """Room for one more row at the ring's end: the rows moved to its start when they do not
    begin there (False: the ring is full, to be grown)."""
    h, n = int(st[_HEAD]), int(st[_N])
    if h + n < ring.shape[0]:
        return True
    if h == 0:
        return False
    for i in range(n):
        for c in range(_RING_COLUMNS):
            ring[i, c] = ring[h + i, c]
    st[_HEAD] = 0.0
    return True


@njit(cache=True)
def _append(st: np.ndarray, ring: np.ndarray, t: float, v1x: float, v1y: float, v1z: float,
            r: float, phi: float, theta: float, x: float, psi: float, xdot: float) -> None:
    """A tick at the history's end (:func:`_room` made room for it)."""
    k = int(st[_HEAD]) + int(st[_N])
    ring[k, _RT], ring[k, _RV1X], ring[k, _RV1Y], ring[k, _RV1Z] = t, v1x, v1y, v1z
    ring[k, _RR], ring[k, _RPHI], ring[k, _RTHETA] = r, phi, theta
    ring[k, _RXX], ring[k, _RPSI], ring[k, _RXDOT] = x, psi, xdot
    st[_N] += 1.0


@njit("int64(float64, float64[::1], float64[:, ::1])", cache=True)
def propagate_state(t: float, st: np.ndarray, ring: np.ndarray) -> int:
    """:meth:`WallEstimator.propagate` in one compiled call, in place: the inputs
    (:func:`dead_reckoning_inputs`), the tick from the history's last
    (:func:`dead_reckoning_tick`; the same instant again keeps that tick's state with the new
    inputs' distance rate), the tick at the history's end and the ticks older than
    ``history_s`` dropped (two kept), and the estimate in ``st``: its validity as a code,
    along-wall speed, wrapped yaw, fix age and variance (:func:`dead_reckoning_variance`).

    Parameters
    ----------
    t : float
        The tick's time, s.
    st, ring : ndarray
        :attr:`WallEstimator._st` and ``_ring``, updated in place.

    Returns
    -------
    int
        0; or, nothing changed, ``_FULL`` (the ring to be grown) or ``_BACKWARDS`` (``t``
        before the last tick's: :meth:`WallEstimator._restamp_fix`).
    """
    h, n = int(st[_HEAD]), int(st[_N])
    prev, x0, psi0, xdot0, r0, t0 = 0, 0.0, 0.0, 0.0, 0.0, 0.0
    if n > 0:
        last = h + n - 1
        t0 = ring[last, _RT]
        if t < t0:
            return _BACKWARDS
        r0, x0 = ring[last, _RR], ring[last, _RXX]
        psi0, xdot0 = ring[last, _RPSI], ring[last, _RXDOT]
        if t == t0:   # same instant again (or a fix was just applied at t): the state kept,
            prev = 1  # the inputs refreshed
        elif math.isfinite(x0):
            prev = 2
    if prev != 1 and not _room(st, ring):
        return _FULL
    v1x, v1y, v1z, r, phi, theta, u, v, w, why, num = dead_reckoning_inputs(t, st)
    v1 = (v1x, v1y, v1z)
    ydot, psi_w = math.nan, math.nan
    if prev == 1:
        st[_N] -= 1.0
        x, psi = x0, psi0
        xdot = distance_rate(psi, phi, theta, v1) if math.isfinite(x) else 0.0
    elif prev == 2:
        x, psi, xdot, ydot, psi_w = dead_reckoning_tick(x0, psi0, xdot0, r0, t - t0, r, phi,
                                                        theta, v1, (u, v, w))
    else:
        x, psi, xdot = math.nan, math.nan, 0.0
    _append(st, ring, t, v1x, v1y, v1z, r, phi, theta, x, psi, xdot)
    cut = t - st[_HISTORY]
    h, n = int(st[_HEAD]), int(st[_N])
    while n > 2 and ring[h + 1, _RT] < cut:
        h += 1
        n -= 1
    st[_HEAD], st[_N] = h, n
    # the estimate
    age = t - st[_FIX_T]
    z = st[_DZ] if st[_HAS_DEPTH] != 0.0 else math.nan
    has_x = math.isfinite(x)
    code = why
    if code == STATUS_OK:
        if not has_x:
            code = NO_FIX
        elif age > st[_MAX_FIX_AGE]:
            code, num = FIX_OLD, age
        elif not math.isfinite(z):
            code = NO_DEPTH
    if prev != 2:   # (the dead reckoning's tick above gave both)
        if math.isfinite(psi):
            ydot = along_wall_rate(psi, phi, theta, (u, v, w))
            psi_w = wrap_nb(psi)   # integrated unwrapped
        else:
            psi_w = psi
    if has_x:
        var_x, var_psi = dead_reckoning_variance((st[_FIX_VX], st[_FIX_VPSI]), dr_sigma_v(st),
                                                 dr_sigma_r(st), age if age > 0.0 else 0.0,
                                                 st[_POWER])   # variance_at(t)
    else:
        var_x, var_psi = math.inf, math.inf
    st[_T], st[_X], st[_PSI], st[_Z], st[_YDOT] = t, x, psi_w, z, ydot
    st[_U], st[_V], st[_W], st[_R], st[_PHI], st[_THETA] = u, v, w, r, phi, theta
    st[_AGE], st[_VAR_X], st[_VAR_PSI], st[_CODE], st[_NUM] = age, var_x, var_psi, code, num
    st[_DR] = 1.0 if why == STATUS_OK and has_x else 0.0
    return 0


@njit("int64(float64, float64, float64, float64[::1], float64[:, ::1])", cache=True)
def restart_at_fix(tc: float, x: float, psi: float, st: np.ndarray, ring: np.ndarray) -> int:
    """:meth:`WallEstimator.on_fix`'s restart, compiled, in place: the state at the capture
    time ``tc`` becomes ``(x, psi)`` with the inputs there (the latest samples' when ``tc`` is
    at or after the last tick, that tick's when it is the same instant, else interpolated
    between the two ticks around it), and the ticks after ``tc`` are integrated again on top
    of it with their own inputs (:func:`dead_reckoning_step`).

    Returns
    -------
    int
        0, restarted; ``_BEFORE_HISTORY``, ``tc`` older than the history (nothing changed);
        ``_FULL``, the ring full (nothing changed: to be grown).
    """
    h, n = int(st[_HEAD]), int(st[_N])
    if n == 0 or tc >= ring[h + n - 1, _RT]:
        if n > 0 and tc == ring[h + n - 1, _RT]:
            k = h + n - 1
            v1x, v1y, v1z = ring[k, _RV1X], ring[k, _RV1Y], ring[k, _RV1Z]
            phi, theta = ring[k, _RPHI], ring[k, _RTHETA]
            r = ring[k, _RR]
            st[_N] -= 1.0
        else:
            if not _room(st, ring):
                return _FULL
            v1x, v1y, v1z, r, phi, theta, _, _, _, _, _ = dead_reckoning_inputs(tc, st)
        _append(st, ring, tc, v1x, v1y, v1z, r, phi, theta, x, psi,
                distance_rate(psi, phi, theta, (v1x, v1y, v1z)))
        return 0
    if tc < ring[h, _RT]:
        return _BEFORE_HISTORY
    if not _room(st, ring):   # (one row more than before when tc falls between two ticks)
        return _FULL
    h = int(st[_HEAD])
    k = h
    while ring[k, _RT] < tc:   # first tick at/after tc (times ascend; the last is after it)
        k += 1
    later = ring[k:h + n].copy()   # the ticks from k on, off the end
    st[_N] = k - h
    j = 0
    if later[0, _RT] == tc:
        row = later[0]
        v1x, v1y, v1z, r, phi, theta = (row[_RV1X], row[_RV1Y], row[_RV1Z], row[_RR],
                                        row[_RPHI], row[_RTHETA])
        j = 1
    else:
        a, b = ring[k - 1], later[0]
        f = (tc - a[_RT]) / (b[_RT] - a[_RT])
        v1x = a[_RV1X] + f * (b[_RV1X] - a[_RV1X])
        v1y = a[_RV1Y] + f * (b[_RV1Y] - a[_RV1Y])
        v1z = a[_RV1Z] + f * (b[_RV1Z] - a[_RV1Z])
        r = a[_RR] + f * (b[_RR] - a[_RR])
        phi = a[_RPHI] + f * (b[_RPHI] - a[_RPHI])
        theta = a[_RTHETA] + f * (b[_RTHETA] - a[_RTHETA])
    xdot = distance_rate(psi, phi, theta, (v1x, v1y, v1z))
    _append(st, ring, tc, v1x, v1y, v1z, r, phi, theta, x, psi, xdot)   # (room: rows left)
    t_prev, r0 = tc, r
    for i in range(j, later.shape[0]):   # re-integrated on top of the fix, their own inputs
        row = later[i]
        t1, r1 = row[_RT], row[_RR]
        x, psi, xdot = dead_reckoning_step(x, psi, xdot, r0, t1 - t_prev, r1, row[_RPHI],
                                           row[_RTHETA], (row[_RV1X], row[_RV1Y], row[_RV1Z]))
        _append(st, ring, t1, row[_RV1X], row[_RV1Y], row[_RV1Z], r1, row[_RPHI],
                row[_RTHETA], x, psi, xdot)
        t_prev, r0 = t1, r1
    return 0


@njit("UniTuple(float64, 2)(float64, float64[::1], float64[:, ::1])", cache=True)
def predicted_state(t: float, st: np.ndarray, ring: np.ndarray) -> tuple:
    """:meth:`WallEstimator.predicted_at`, compiled: (x, psi) at ``t`` interpolated in the
    history, extrapolated with the last rates beyond the last tick; (nan, nan) before the
    first fix."""
    h, n = int(st[_HEAD]), int(st[_N])
    if n == 0 or not math.isfinite(ring[h + n - 1, _RXX]):
        return math.nan, math.nan
    last = h + n - 1
    t1, r1, x1, psi1, xdot1 = (ring[last, _RT], ring[last, _RR], ring[last, _RXX],
                               ring[last, _RPSI], ring[last, _RXDOT])
    if t >= t1:
        dt = t - t1
        return x1 + dt * xdot1, wrap_nb(psi1 + dt * r1)
    if t <= ring[h, _RT]:
        return ring[h, _RXX], wrap_nb(ring[h, _RPSI])
    k = h
    while ring[k, _RT] < t:   # first tick at/after t (times ascend)
        k += 1
    ta, xa, psia = ring[k - 1, _RT], ring[k - 1, _RXX], ring[k - 1, _RPSI]
    tb, xb, psib = ring[k, _RT], ring[k, _RXX], ring[k, _RPSI]
    if not (math.isfinite(xa) and math.isfinite(xb)):
        return (xb, psib) if math.isfinite(xb) else (math.nan, math.nan)
    f = (t - ta) / (tb - ta)
    return xa + f * (xb - xa), wrap_nb(psia + f * (psib - psia))


@njit("UniTuple(float64, 4)(float64, float64[::1], float64[:, ::1])", cache=True)
def prediction_state(t: float, st: np.ndarray, ring: np.ndarray) -> tuple:
    """:meth:`WallEstimator.prediction_at`, compiled: :func:`predicted_state`'s (x, psi) at
    ``t`` and the variance there (:func:`dead_reckoning_variance` of the time since the last
    fix's capture, ``max(0, a)``, NaN taken as 0), in one call: (x, psi, P_x, P_psi)."""
    x, psi = predicted_state(t, st, ring)
    a = t - st[_FIX_T]
    var_x, var_psi = dead_reckoning_variance((st[_FIX_VX], st[_FIX_VPSI]), dr_sigma_v(st),
                                             dr_sigma_r(st), a if a > 0.0 else 0.0, st[_POWER])
    return x, psi, var_x, var_psi


# A recording's start state holds the history as tuples ``(t, (v1, r, phi, theta), x, psi,
# xdot)`` (:attr:`WallEstimator._ticks`, made from the ring and back); one made before
# session 9's plain tuples holds them as these named tuples, the same layout.
class _Inputs(NamedTuple):
    v1: tuple[float, float, float]   # sonar-point body velocity, m/s
    r: float                         # yaw rate, rad/s
    phi: float
    theta: float


class _Tick(NamedTuple):
    t: float
    inp: _Inputs
    x: float
    psi: float
    xdot: float


#: an Estimate is made as its frozen dataclass' ``__init__`` would make it, with its fields'
#: ``__dict__`` set at once instead of 17 ``object.__setattr__`` calls (1.0 against 2.5 us;
#: tests/test_fusion.py checks it equal to the constructor's)
_new = object.__new__
_set = object.__setattr__


class _Kept:
    """An attribute of :class:`WallEstimator`'s state kept (also) in its array: read and set
    through its getter and setter (a data descriptor, as ``core.actuator_monitor._Slot``)."""

    __slots__ = ("get", "set")

    def __init__(self, get, set) -> None:
        self.get, self.set = get, set

    def __get__(self, obj, cls=None):
        return self if obj is None else self.get(obj)

    def __set__(self, obj, value) -> None:
        self.set(obj, value)


# A latest sample's floats into the estimator's array (its flag 1.0, then its fields; a
# memoryview of _st or _st itself): what the _Latest descriptors store (a restore, a depth
# step taken); the intake's rules below (intake_dvl ...) store the same fields of the samples
# they take, each rule compiled once for both paths


def _put_dvl(st, s: DvlSample) -> None:
    st[_HAS_DVL], st[_DVL_T], st[_DU], st[_DV], st[_DW] = 1.0, s.t, s.u, s.v, s.w


def _put_gyro(st, s: GyroSample) -> None:
    st[_HAS_GYRO], st[_GYRO_T], st[_GR] = 1.0, s.t, s.r


def _put_att(st, s: AttitudeSample) -> None:
    st[_HAS_ATT], st[_APHI], st[_ATHETA] = 1.0, s.phi, s.theta


def _put_depth(st, s: DepthSample) -> None:
    st[_HAS_DEPTH], st[_DZ], st[_DEPTH_T] = 1.0, s.z, s.t


# The intake's rules (each ONE compiled function on the estimator's array: the Python intake,
# WallEstimator.on_dvl ..., calls its Python, ``py_func``, a compiled call from Python costing
# more than its few stores; the engine's compiled quiet tick, core.engine.stretch, calls it
# compiled on the sensors' rows). Each takes a sample's floats, writes the latest sample into
# ``st`` as the _put_* stores do and says whether it was taken.

#: :func:`dvl_plausible`'s verdicts: plausible (0); a component not finite; beyond the speed
#: bound on u, v, w (``DVL_FAST + axis``); beyond the acceleration bound since the last taken
#: sample on u, v, w (``DVL_JUMP + axis``): :meth:`WallEstimator._dvl_refusal` words them
DVL_PLAUSIBLE, DVL_NOT_FINITE, DVL_FAST, DVL_JUMP = 0, 1, 2, 5
#: ... and contradicted by the sonar (``_DVL_AGAINST_T`` set: every sample refused); older
#: than the last taken sample (out of order: its time would move the DVL's age back)
DVL_AGAINST, DVL_OUT_OF_ORDER = 8, 9
#: the sonar's word on the DVL (:meth:`WallEstimator._judge_dvl_by_fix`): fixes in a row
#: that contradict the dead-reckoned distance the same way, each by more than this distance
#: rate (m/s: 0.15 m between two 2 Hz fixes, 3 sigma of a good fix's noise), each at most
#: this long after the last applied fix (s: three 2 Hz fixes' span)
DVL_AGAINST_FIXES, DVL_AGAINST_MPS, DVL_JUDGED_SPAN_S = 2, 0.3, 1.5
#: ... and the re-test that takes it again (:meth:`WallEstimator._retest_dvl`): fixes in a row
#: whose distance from the last one agrees with the refused samples' distance rate within the
#: verdict's own bounds (3 sigma of the two fixes' noise and :data:`DVL_AGAINST_MPS`), the
#: last of them applied
DVL_RETAKE_FIXES = 3


@njit(cache=True)
def dvl_plausible(st, t: float, u: float, v: float, w: float) -> int:
    """The DVL's physics gate: a finite body velocity (m/s) at ``t`` (s) the vehicle can have,
    each component within the vehicle's speed bound (``_DVL_VMAX_*``) and within what its
    acceleration bound (``_DVL_AMAX_*``) allows since the last taken sample, plus one sample's
    noise (``_DVL_DV_NOISE``; no last sample: the speed bound alone). The bounds are the
    vehicle's (:func:`core.limits.vehicle_velocity_bounds`), not the DVL's data sheet: one
    sample of -12 m/s, within the data sheet's +-20, moves the dead-reckoned x by metres.

    Returns :data:`DVL_PLAUSIBLE` (0), or the first test failed: :data:`DVL_NOT_FINITE`,
    ``DVL_FAST + i`` (the speed bound, axis ``i`` of u, v, w; the three tested before any
    acceleration), ``DVL_JUMP + i`` (the acceleration bound), :data:`DVL_AGAINST` (the
    sonar's fixes contradicted the DVL: :meth:`WallEstimator._judge_dvl_by_fix`),
    :data:`DVL_OUT_OF_ORDER` (``t`` before the last taken sample's: a sample delivered late;
    taken, it would set the DVL's time back, and the acceleration bound would judge it on its
    noise allowance alone). ``st`` is not written."""
    if not (math.isfinite(u) and math.isfinite(v) and math.isfinite(w)):
        return DVL_NOT_FINITE
    if st[_HAS_DVL] != 0.0 and t < st[_DVL_T]:
        return DVL_OUT_OF_ORDER
    if st[_DVL_AGAINST_T] != 0.0:   # (the sonar's fixes contradicted it: refused until reset)
        return DVL_AGAINST
    vel = (u, v, w)
    for i in range(3):
        if abs(vel[i]) > st[_DVL_VMAX_U + i]:
            return DVL_FAST + i
    noise = st[_DVL_DV_NOISE]
    if st[_HAS_DVL] == 0.0 or noise == math.inf:   # (no last sample, or no gate set)
        return DVL_PLAUSIBLE
    dt = t - st[_DVL_T]   # (an older sample is out of order, above)
    dt = dt if dt > 0.0 else 0.0
    for i in range(3):
        if not abs(vel[i] - st[_DU + i]) <= st[_DVL_AMAX_U + i] * dt + noise:
            return DVL_JUMP + i
    return DVL_PLAUSIBLE


@njit(cache=True)
def _shadow_dvl(st, t: float, u: float, v: float, w: float) -> None:
    """A valid sample (s, m/s) that the sonar's verdict refused, kept for its re-test
    (:meth:`WallEstimator._retest_dvl`): the distance rate it says (eq. 2 on the sonar point's
    velocity, :func:`distance_rate`, at the last tick's yaw, roll and pitch and the latest yaw
    rate, as the dead reckoning would take it) held since the last such sample and summed
    (``_SH_S``). One beyond the vehicle's speed bound, or the first since a lost lock, starts
    the sum again (the next fix only begins the re-test); one not newer than the last is not
    summed."""
    if not (abs(u) <= st[_DVL_VMAX_U] and abs(v) <= st[_DVL_VMAX_V]
            and abs(w) <= st[_DVL_VMAX_W]):
        st[_SH_T] = 0.0
        return
    if st[_SH_T] == 0.0:
        st[_SH_S], st[_SH_REF_T] = 0.0, 0.0
    elif t > st[_SH_T]:
        st[_SH_S] += st[_SH_RATE] * (t - st[_SH_T])
    else:
        return
    r = st[_GR] if st[_HAS_GYRO] != 0.0 else 0.0
    phi, theta = (st[_APHI], st[_ATHETA]) if st[_HAS_ATT] != 0.0 else (0.0, 0.0)
    st[_SH_RATE] = distance_rate(st[_PSI], phi, theta, (u - st[_LY] * r, v + st[_LX] * r, w))
    st[_SH_T] = t


@njit(cache=True)
def intake_dvl(st, t: float, u: float, v: float, w: float, valid: bool) -> bool:
    """A DVL sample (time s, body velocity m/s, bottom lock): taken when valid with a velocity
    the vehicle can have (:func:`dvl_plausible`; the bottom lock's loss cleared); else, when
    invalid (or not finite), the first after a valid one starts the hold timer
    (``_DVL_LOST_T``). A valid finite sample refused by the physics gate is a dropout: the
    last one taken is held as through a lost ping (its age grows: ``dvl_hold_s``, the
    navigation watchdog). Returns whether it was taken."""
    if valid:
        code = dvl_plausible(st, t, u, v, w)
        if code == DVL_PLAUSIBLE:
            st[_HAS_DVL], st[_DVL_T], st[_DU], st[_DV], st[_DW] = 1.0, t, u, v, w
            st[_DVL_LOST] = 0.0
            return True
        if code != DVL_NOT_FINITE:   # (refused by the physics gate: a dropout, no loss of lock)
            if code == DVL_AGAINST:   # (the sonar's verdict: the sample re-tested on its fixes)
                _shadow_dvl(st, t, u, v, w)
            return False
    st[_SH_T] = 0.0   # (a lost lock: a re-test under way starts again on the next sample)
    if st[_DVL_LOST] == 0.0:
        st[_DVL_LOST], st[_DVL_LOST_T] = 1.0, t
    return False


#: :func:`gyro_plausible`'s verdicts: plausible (0); not finite; beyond the gyros' rated range
#: (:data:`core.limits.YAW_RATE_MAX_RAD_S`); contradicted by the sonar (``_GY_AGAINST_T`` set:
#: every sample refused until the re-test takes it again or the estimator's reset)
GYRO_PLAUSIBLE, GYRO_NOT_FINITE, GYRO_BEYOND_RANGE, GYRO_AGAINST = 0, 1, 2, 3
#: the sonar's word on the gyro (:meth:`WallEstimator._judge_gyro_by_fix`): fixes in a row whose
#: psi contradicts the integrated yaw rate the same way, each by more than this yaw-rate error
#: (rad/s: an error so large that two fixes are evidence enough: a sign-flipped gyro once the
#: vehicle turns at 0.5 rad/s; a smaller one is :data:`GYRO_BIAS_FIXES`'s), each at most
#: :data:`DVL_JUDGED_SPAN_S` after the last judged fix; and the re-test's fixes in a row that
#: agree again (the DVL's counts)
GYRO_AGAINST_FIXES, GYRO_AGAINST_RAD_S, GYRO_RETAKE_FIXES = 2, 1.0, DVL_RETAKE_FIXES
#: the sonar's word on a steady bias (:meth:`WallEstimator._judge_gyro_bias`): fixes in a row
#: whose psi innovation grew beyond 3 sigma the same way, whatever the rate. The fixes alone
#: correct a bias only while the innovation gate takes them, i.e. while it turns psi by less
#: than about 3 sigma of two fixes' psi between them: 0.15 rad/s at the paper's 2 Hz and 1 deg
#: (measured in 0.1 m/s: 0.14 rad/s every fix taken, the heading held 10.8 deg off by the yaw
#: loop's rate on the biased gyro, the estimate knowing it; 0.15 refused at 11.5 s, 0.16 and
#: beyond at the 4th fix). Beyond that the gate refuses most fixes and the few the sonar's
#: outranking takes do not hold psi (the heading settled ~115 deg per rad/s off, 0.5 rad/s
#: reaching the tank's wall): these fixes are the evidence
GYRO_BIAS_FIXES = 4
#: the autopilot's yaw's word on the gyro, a scanning sonar's (:meth:`WallEstimator.judge_gyro_by_attitude`):
#: the window over which the integrated yaw rate is held against the attitude's change of yaw, s
#: (the attitude's 0.5 deg of yaw noise: 0.02 rad/s over it, against GYRO_AGAINST_RAD_S)
GYRO_ATT_WINDOW_S = 0.5
#: ... and the attitude's yaw kept so long, s (psi set back at the verdict from the last fix's)
GYRO_ATT_HISTORY_S = 5.0


@njit(cache=True)
def gyro_plausible(st, r: float) -> int:
    """The gyro's intake gate: a yaw rate (rad/s) that is finite, within the gyros' rated range
    (:data:`core.limits.YAW_RATE_MAX_RAD_S`: one sample of 1e308 rad/s makes psi, then x,
    not a number) and from a gyro the sonar's fixes do not contradict
    (:meth:`WallEstimator._judge_gyro_by_fix`). Returns :data:`GYRO_PLAUSIBLE` (0) or the
    first test failed. ``st`` is not written."""
    if not math.isfinite(r):
        return GYRO_NOT_FINITE
    if not abs(r) <= YAW_RATE_MAX_RAD_S:
        return GYRO_BEYOND_RANGE
    if st[_GY_AGAINST_T] != 0.0:
        return GYRO_AGAINST
    return GYRO_PLAUSIBLE


@njit(cache=True)
def intake_gyro(st, t: float, r: float, valid: bool) -> bool:
    """A yaw-rate sample (s, rad/s): taken when valid and plausible (:func:`gyro_plausible`).
    A valid one the sonar's verdict refuses is kept for its re-test (its rate integrated:
    ``_GSH_*``, :meth:`WallEstimator._retest_gyro`); one beyond the range starts that sum
    again. Returns whether it was taken."""
    if not valid:
        return False
    code = gyro_plausible(st, r)
    if code == GYRO_PLAUSIBLE:
        st[_HAS_GYRO], st[_GYRO_T], st[_GR] = 1.0, t, r
        return True
    if code == GYRO_AGAINST:   # (held since the last such sample and summed)
        if st[_GSH_T] == 0.0:
            st[_GSH_S], st[_GSH_REF_T] = 0.0, 0.0
        elif t > st[_GSH_T]:
            st[_GSH_S] += st[_GSH_RATE] * (t - st[_GSH_T])
        else:
            return False
        st[_GSH_T], st[_GSH_RATE] = t, r
    elif code == GYRO_BEYOND_RANGE or code == GYRO_NOT_FINITE:
        st[_GSH_T] = 0.0
    return False


@njit(cache=True)
def intake_attitude(st, t: float, phi: float, theta: float) -> bool:
    """Roll and pitch (rad; the absolute yaw is not used): taken when both are finite.
    Returns whether they were."""
    if math.isfinite(phi) and math.isfinite(theta):
        st[_HAS_ATT], st[_APHI], st[_ATHETA] = 1.0, phi, theta
        return True
    return False


#: :func:`depth_gate`'s verdicts: within the gate (taken: a run of refusals ends), the first
#: sample (taken), not a number (refused), outside the gate (not taken: the reacquire rule's,
#: WallEstimator.on_depth)
DEPTH_IN_GATE, DEPTH_FIRST, DEPTH_NAN, DEPTH_OUTSIDE = 0, 1, 2, 3


@njit(cache=True)
def depth_gate(st, t: float, z: float, gate_m: float, rate_max_mps: float) -> int:
    """The depth gate (module docstring): a depth of CO ``z`` (m) at ``t`` (s) against the
    last accepted sample's (``_DZ``, ``_DEPTH_T``): within ``gate_m`` plus ``rate_max_mps``
    per second since it, or the first sample, taken (written into ``st``). Returns
    :data:`DEPTH_IN_GATE`, :data:`DEPTH_FIRST`, :data:`DEPTH_NAN` or :data:`DEPTH_OUTSIDE`
    (nothing written for the last two)."""
    if not math.isfinite(z):
        return DEPTH_NAN
    if st[_HAS_DEPTH] == 0.0:
        st[_HAS_DEPTH], st[_DZ], st[_DEPTH_T] = 1.0, z, t
        return DEPTH_FIRST
    jump = z - st[_DZ]
    dt = t - st[_DEPTH_T]
    allowed = gate_m + rate_max_mps * (dt if dt > 0.0 else 0.0)
    if abs(jump) <= allowed:
        st[_HAS_DEPTH], st[_DZ], st[_DEPTH_T] = 1.0, z, t
        return DEPTH_IN_GATE
    return DEPTH_OUTSIDE


#: the most altitude over the floor a DVL's report is taken as evidence of, m, when the DVL's
#: own rated range is not known (the deepest rated bottom tracking, an RDI's 1000 m at 38 kHz:
#: ``core.limits.DVL_BOTTOM_RANGE``); a known DVL's is ``EngineConfig.dvl_max_altitude_m``
#: (``core.limits.dvl_rated_altitude_m``: an A50's 50 m)
FLOOR_ALTITUDE_MAX_M = 1000.0
#: the floor is taken only from this many altitudes in a row that agree (safety review 20,
#: finding 3: one false altitude, a second echo or a fish school, set the floor for good)...
FLOOR_AGREE_N = 3
#: ... within this of the run's shallowest, m (the altitude's noise is about 1 cm, the
#: depth's a few; a false bottom is metres off) ...
FLOOR_AGREE_M = 0.5
#: ... within this time of the run's first, s (a 2-15 Hz DVL gives 3 in 0.2-1.5 s)
FLOOR_AGREE_S = 3.0


@njit(cache=True)
def note_floor(st, t: float, altitude: float) -> None:
    """The floor a DVL sample taken (:func:`intake_dvl` True: its bottom lock valid) shows:
    the depth of CO last taken (``_DZ``, the depth gate's) plus its ``altitude`` (m) at ``t``
    (s). An altitude that is not a number in (0, the DVL's rated altitude ``_FLOOR_ALT_MAX``]
    m, or no depth yet, shows none (nothing written). The floor is taken into
    ``_FLOOR_SEEN`` (:func:`water_depth`) only from :data:`FLOOR_AGREE_N` samples in a row
    within :data:`FLOOR_AGREE_S` s that agree within :data:`FLOOR_AGREE_M` m: their
    shallowest (a lone false altitude neither deepens the floor nor raises it; one that
    disagrees begins a new run); the run then begins again. The one rule of both intakes
    (``WallEstimator.on_dvl`` and the engine's compiled quiet tick, core.engine.stretch),
    after the sample's :func:`intake_dvl`."""
    if not (st[_HAS_DEPTH] != 0.0 and 0.0 < altitude <= st[_FLOOR_ALT_MAX]):
        return
    floor = st[_DZ] + altitude
    n = st[_FLOOR_RUN_N]
    if (n > 0.0 and t - st[_FLOOR_RUN_T] <= FLOOR_AGREE_S
            and abs(floor - st[_FLOOR_RUN_M]) <= FLOOR_AGREE_M):
        n += 1.0
        if floor < st[_FLOOR_RUN_M]:
            st[_FLOOR_RUN_M] = floor
    else:
        n, st[_FLOOR_RUN_M], st[_FLOOR_RUN_T] = 1.0, floor, t
    if n >= FLOOR_AGREE_N:
        st[_FLOOR_SEEN], st[_FLOOR_SEEN_T] = st[_FLOOR_RUN_M], t
        n = 0.0
    st[_FLOOR_RUN_N] = n


@njit(cache=True)
def water_depth(st) -> float:
    """The water's depth the core knows, m: the shallower of the floor the DVL last showed
    (:func:`note_floor`) and the one the configuration states; ``inf`` when neither is
    known. What z_d is bounded by (:func:`core.control.check_floor`) and the depth law held
    above (``core.control.depth_limit``)."""
    return min(st[_FLOOR_SEEN], st[_FLOOR_STATED])


# (the DVL's intake is called compiled from Python too: its physics gate, dvl_plausible, is a
# compiled call inside it)
_intake_gyro, _gyro_plausible = intake_gyro.py_func, gyro_plausible.py_func
_note_floor = note_floor.py_func   # (on the state's memoryview: a few stores)
_intake_attitude, _depth_gate = intake_attitude.py_func, depth_gate.py_func


class _Latest:
    """A latest sample of :class:`WallEstimator` (a data descriptor): kept as it came in its
    ``slot`` (None: none yet), its floats in :attr:`WallEstimator._st` by ``put`` (its flag
    at ``flag`` cleared for None)."""

    __slots__ = ("slot", "flag", "put")

    def __init__(self, slot: str, flag: int, put) -> None:
        self.slot, self.flag, self.put = slot, flag, put

    def __get__(self, obj, cls=None):
        return self if obj is None else getattr(obj, self.slot)

    def __set__(self, obj, s) -> None:
        setattr(obj, self.slot, s)
        if s is None:
            obj._st[self.flag] = 0.0
        else:
            self.put(obj._stv, s)


class _Figure:
    """A figure of :class:`WallEstimator` kept only in its array :attr:`WallEstimator._st`
    at ``index`` (a data descriptor): the compiled calls and the Python side read the one
    copy, so a figure set after construction changes both alike."""

    __slots__ = ("index",)

    def __init__(self, index: int) -> None:
        self.index = index

    def __get__(self, obj, cls=None):
        return self if obj is None else float(obj._st[self.index])

    def __set__(self, obj, value) -> None:
        obj._st[self.index] = float(value)


#: the state's names of the DVL re-test's figures (:meth:`WallEstimator._retest_dvl`; a
#: recording made before them restores 0.0, none under way: core.engine.state.ADDED_SINCE)
DVL_RETEST_STATE = ("_dvl_sh_t", "_dvl_sh_rate", "_dvl_sh_s", "_dvl_sh_ref_t",
                    "_dvl_sh_ref_x", "_dvl_sh_ref_s", "_dvl_sh_ref_var", "_dvl_sh_agree",
                    "_dvl_sh_err")
#: ... and of the sonar's word on the gyro and its re-test (:meth:`WallEstimator._judge_gyro_by_fix`,
#: ``_GY_*``, ``_GSH_*``; a recording made before them restores 0.0: none)
GYRO_VERDICT_STATE = ("_gyro_against_run", "_gyro_against_t", "_gyro_against_rate",
                      "_gyro_ref_t", "_gyro_ref_d", "_gyro_sh_t", "_gyro_sh_rate", "_gyro_sh_s",
                      "_gyro_sh_ref_t", "_gyro_sh_ref_psi", "_gyro_sh_ref_s", "_gyro_sh_ref_var",
                      "_gyro_sh_agree", "_gyro_sh_err", "_gyro_bias_run", "_gyro_bias_t",
                      "_gyro_bias_s")
#: ... and of the floor the DVL last showed (:func:`note_floor`; a recording made before it
#: restores none: ``inf``, never seen)
FLOOR_STATE = ("_floor_seen_m", "_floor_seen_t")
#: ... and of the autopilot's yaw's word on the gyro (:meth:`WallEstimator.judge_gyro_by_attitude`,
#: ``_AW_*`` ... ``_ATT_PSI``, and the attitude's yaw kept, ``_att_hist``; a recording made
#: before them restores 0.0 and none kept: no window begun, the sonar's word)
ATT_VERDICT_STATE = ("_att_window_on", "_att_window_t", "_att_window_att", "_att_window_psi",
                     "_att_window_turn", "_att_window_last_t", "_att_window_run",
                     "_att_window_att0", "_att_window_psi0", "_gyro_verdict_by_att", "_att_psi")
#: ... and the run of altitudes agreeing (:func:`note_floor`; a recording made before it
#: restores none: 0 samples)
FLOOR_RUN_STATE = ("_floor_run_m", "_floor_run_n", "_floor_run_t")


class WallEstimator:
    """Fuses sonar fixes with DVL, gyro, attitude and depth (paper II-B-2).

    Parameters
    ----------
    lever_arm : (3,) float
        Sonar position from CO in the body frame, m.
    dvl_hold_s : float
        After bottom lock is lost, the last valid DVL velocity is held this long; after that
        the velocity is taken as zero and the estimate is invalid.
    gyro_timeout_s : float
        The estimate is invalid when the last valid gyro sample is older than this.
    max_fix_age_s : float
        The estimate is invalid when the last fix was captured longer ago than this.
    history_s : float
        How far back ticks are kept for capture-time correction; older fixes are refused.
    dr_sigma_v_mps : float
        Velocity error held over dead reckoning, m/s (the growth of ``var_x``).
    dr_sigma_r_deg_s : float
        Yaw-rate error held over dead reckoning, deg/s (the growth of ``var_psi``).
    depth_gate_m : float
        A depth sample within this of the last accepted one (plus the rate allowance) is
        accepted, m.
    depth_rate_max_mps : float
        The fastest the vehicle's depth can change, m/s (the gate widens by it per second
        since the last accepted sample).
    depth_reacquire_s : float
        After this long with every depth sample refused and the refused ones agreeing with
        each other, the newest is accepted, s.

    The DVL's physics gate is off until :meth:`set_vehicle_bounds` (the engine sets it from
    its nominal model).
    """

    def __init__(self, lever_arm: tuple[float, float, float] = SONAR_LEVER_ARM, *,
                 dvl_hold_s: float = 1.0, gyro_timeout_s: float = 0.5,
                 max_fix_age_s: float = 5.0, history_s: float = 3.0,
                 dr_sigma_v_mps: float = 0.01, dr_sigma_r_deg_s: float = 0.05,
                 depth_gate_m: float = 0.15, depth_rate_max_mps: float = 1.0,
                 depth_reacquire_s: float = 1.0) -> None:
        la = np.asarray(lever_arm, dtype=float)
        if la.shape != (3,) or not np.all(np.isfinite(la)):
            raise ValueError(f"lever_arm: expected 3 finite numbers (m), got {lever_arm!r}")
        for name, v in (("dvl_hold_s", dvl_hold_s), ("gyro_timeout_s", gyro_timeout_s),
                        ("max_fix_age_s", max_fix_age_s), ("history_s", history_s)):
            if not (isinstance(v, (int, float)) and v > 0 and math.isfinite(v)):
                raise ValueError(f"{name}: {v!r} must be a positive number of seconds")
        #: the estimator's state, one array (the layout above :func:`dead_reckoning_inputs`):
        #: the last tick's estimate, the latest samples' floats, these figures (their one
        #: copy: :class:`_Figure`), the last fix, the history's place in :attr:`_ring`;
        #: updated in place by the compiled propagate
        self._st = np.zeros(_N_STATE)
        self._st[_POWER] = VARIANCE_POWER
        self._st[_DVL_VMAX_U:_DVL_DV_NOISE + 1] = math.inf   # (no physics gate: set_vehicle_bounds)
        self._st[_FLOOR_SEEN], self._st[_FLOOR_STATED] = math.inf, math.inf   # (no floor known)
        self._st[_FLOOR_ALT_MAX] = FLOOR_ALTITUDE_MAX_M   # (the DVL's rated range unknown)
        self.dvl_refused = 0
        self.last_dvl_refusal = ""
        #: why the re-test took the DVL again (:meth:`_retest_dvl`), "" none: the engine's
        #: alert, which empties it
        self.dvl_retaken = ""
        self.gyro_refused = 0
        self.last_gyro_refusal = ""
        self.last_gyro_refusal_t = -math.inf   # (its sample's time, s)
        #: why the re-test took the gyro again (:meth:`_retest_gyro`), "" none: the engine's alert
        self.gyro_retaken = ""
        self.dr_sigma_v_mps = positive("dr_sigma_v_mps", dr_sigma_v_mps)
        self.dr_sigma_r = math.radians(positive("dr_sigma_r_deg_s", dr_sigma_r_deg_s))
        self.depth_gate_m = positive("depth_gate_m", depth_gate_m)
        self.depth_rate_max_mps = positive("depth_rate_max_mps", depth_rate_max_mps)
        self.depth_reacquire_s = positive("depth_reacquire_s", depth_reacquire_s)
        #: the current run of refused depth samples (:meth:`_depth_in_run`), None: none
        self._depth_refused_since: tuple | None = None
        self.depth_refused = 0
        self.depth_jumps = 0  # depth steps taken after depth_reacquire_s of refusals
        self.last_depth_refusal = ""
        #: the same array as a memoryview, for the intake's stores (~50 ns a float against
        #: numpy's ~110)
        self._stv = memoryview(self._st)
        self._est_v = self._st[:_N_EST]   # (the estimate's part, a view: Estimate's floats)
        #: the tick history, a row a tick (``_RT`` ...), ``_N`` rows from ``_HEAD``
        self._ring = np.zeros((_RING_ROWS, _RING_COLUMNS))
        self._fix_var = (math.inf, math.inf)
        self.lever_arm = (float(la[0]), float(la[1]), float(la[2]))
        self.dvl_hold_s = float(dvl_hold_s)
        self.gyro_timeout_s = float(gyro_timeout_s)
        self.max_fix_age_s = float(max_fix_age_s)
        self.history_s = float(history_s)
        self._dvl = None         # last valid DVL sample (DvlSample)
        self._dvl_lost_t = None  # time of the first invalid sample after it
        self._gyro = None        # (GyroSample)
        self._att = None         # (AttitudeSample)
        #: (judge_gyro_by_attitude's window, whose word refused the gyro and the attitude's
        #: yaw psi last turned with: _AW_ON ... _ATT_PSI in _st, 0 none begun, the sonar's)
        self._att_q = deque()  # ((t, the attitude's yaw) of the last GYRO_ATT_HISTORY_S)
        self._depth = None       # (DepthSample)
        self._fix_t = -math.inf
        self.fixes_applied = 0
        self.fixes_refused = 0
        self.last_refusal = ""

    #: what :meth:`state` holds (the link's noise figures too: a replay's link has none)
    _STATE = (("dr_sigma_v_mps", "dr_sigma_r", "depth_gate_m", "depth_rate_max_mps",
              "depth_reacquire_s", "dvl_hold_s", "gyro_timeout_s", "max_fix_age_s", "history_s",
              "_depth_refused_since", "depth_refused", "depth_jumps", "last_depth_refusal",
              "_fix_var", "_dvl", "_dvl_lost_t", "_gyro", "_att", "_depth", "_ticks", "_fix_t",
              "fixes_applied", "fixes_refused", "last_refusal", "_dvl_against_run",
              "_dvl_against_t", "_dvl_against_rate", "_dvl_ref_t",
              "_dvl_ref_d") + DVL_RETEST_STATE + GYRO_VERDICT_STATE + FLOOR_STATE
              + ATT_VERDICT_STATE + ("_att_hist",) + FLOOR_RUN_STATE)

    def state(self) -> dict:
        """The estimator's state: the latest samples, the tick history since the last fix's
        capture, the fix's time and variance, the depth gate and the counters; with its noise
        figures (a recording's start, :mod:`core.engine.state`)."""
        return {k: getattr(self, k) for k in self._STATE}

    def restore(self, state: dict) -> None:
        """Take back what :meth:`state` gave."""
        for k, v in state.items():
            setattr(self, k, v)   # (the figures into _st by their descriptors)

    # the figures: kept in _st only (the compiled calls read them there, variance_at too)
    dvl_hold_s = _Figure(_DVL_HOLD)
    gyro_timeout_s = _Figure(_GYRO_TIMEOUT)
    max_fix_age_s = _Figure(_MAX_FIX_AGE)
    history_s = _Figure(_HISTORY)
    dr_sigma_v_mps = _Figure(_SIGMA_V)
    dr_sigma_r = _Figure(_SIGMA_R)   # rad/s
    # the sonar's word on the DVL (_judge_dvl_by_fix): the run, its verdict's time and rate
    _dvl_against_run = _Figure(_DVL_AGAINST_RUN)
    _dvl_against_t = _Figure(_DVL_AGAINST_T)
    _dvl_against_rate = _Figure(_DVL_AGAINST_RATE)
    _dvl_ref_t = _Figure(_DVL_REF_T)
    _dvl_ref_d = _Figure(_DVL_REF_D)
    # its re-test (_retest_dvl, _shadow_dvl)
    _dvl_sh_t = _Figure(_SH_T)
    _dvl_sh_rate = _Figure(_SH_RATE)
    _dvl_sh_s = _Figure(_SH_S)
    _dvl_sh_ref_t = _Figure(_SH_REF_T)
    _dvl_sh_ref_x = _Figure(_SH_REF_X)
    _dvl_sh_ref_s = _Figure(_SH_REF_S)
    _dvl_sh_ref_var = _Figure(_SH_REF_VAR)
    _dvl_sh_agree = _Figure(_SH_AGREE)
    _dvl_sh_err = _Figure(_SH_ERR)
    # the sonar's word on the gyro and its re-test (_judge_gyro_by_fix, _retest_gyro)
    (_gyro_against_run, _gyro_against_t, _gyro_against_rate, _gyro_ref_t, _gyro_ref_d,
     _gyro_sh_t, _gyro_sh_rate, _gyro_sh_s, _gyro_sh_ref_t, _gyro_sh_ref_psi, _gyro_sh_ref_s,
     _gyro_sh_ref_var, _gyro_sh_agree, _gyro_sh_err, _gyro_bias_run, _gyro_bias_t,
     _gyro_bias_s) = (_Figure(i) for i in range(_GY_AGAINST_RUN, _GY_END))
    # the floor the DVL last showed (note_floor), and the one stated (floor_stated_m: the
    # configuration's, set by the engine; not a state's: a replay's engine sets it again)
    _floor_seen_m = _Figure(_FLOOR_SEEN)
    _floor_seen_t = _Figure(_FLOOR_SEEN_T)
    floor_stated_m = _Figure(_FLOOR_STATED)
    # the autopilot's yaw's word on the gyro (judge_gyro_by_attitude): its window, whose word
    # refused the gyro, the attitude's yaw psi last turned with
    (_att_window_on, _att_window_t, _att_window_att, _att_window_psi, _att_window_turn,
     _att_window_last_t, _att_window_run, _att_window_att0, _att_window_psi0,
     _gyro_verdict_by_att, _att_psi) = (_Figure(i) for i in range(_AW_ON, _ATT_END))
    # the run of altitudes agreeing (note_floor), and the DVL's rated altitude (the
    # configuration's, set by the engine: EngineConfig.dvl_max_altitude_m)
    _floor_run_m = _Figure(_FLOOR_RUN_M)
    _floor_run_n = _Figure(_FLOOR_RUN_N)
    _floor_run_t = _Figure(_FLOOR_RUN_T)
    dvl_max_altitude_m = _Figure(_FLOOR_ALT_MAX)

    @property
    def water_depth(self) -> float:
        """The water's depth the core knows, m (:func:`water_depth`; ``inf`` none)."""
        return float(min(self._st[_FLOOR_SEEN], self._st[_FLOOR_STATED]))

    @property
    def floor_seen(self) -> tuple[float, float] | None:
        """(the water's depth, m, the time, s) the DVL last showed (:func:`note_floor`), or
        None: no altitude taken yet."""
        st = self._st
        return None if st[_FLOOR_SEEN] == math.inf else (float(st[_FLOOR_SEEN]), float(st[_FLOOR_SEEN_T]))

    @property
    def depth_taken(self) -> float:
        """The depth of CO last taken (the depth gate's), m; NaN: none yet."""
        st = self._st
        return float(st[_DZ]) if st[_HAS_DEPTH] != 0.0 else math.nan

    def _get_lever_arm(self) -> tuple[float, float, float]:
        """Sonar position from CO in the body frame, m (x and y in :attr:`_st`)."""
        st = self._st
        return float(st[_LX]), float(st[_LY]), self._lz

    def _set_lever_arm(self, la) -> None:
        self._st[_LX], self._st[_LY], self._lz = float(la[0]), float(la[1]), float(la[2])

    # the latest samples: kept as they came (the state's), their floats in _st (the compiled
    # calls'), both by :class:`_Latest` and the intake below through the same _put_* stores

    def _get_dvl_lost_t(self) -> float | None:
        st = self._st
        return float(st[_DVL_LOST_T]) if st[_DVL_LOST] != 0.0 else None

    def _set_dvl_lost_t(self, t: float | None) -> None:
        st = self._st
        st[_DVL_LOST], st[_DVL_LOST_T] = (0.0, 0.0) if t is None else (1.0, t)

    def _get_fix_t(self) -> float:
        """The last applied fix's capture time, s (-inf: none)."""
        return float(self._st[_FIX_T])

    def _set_fix_t(self, t: float) -> None:
        self._st[_FIX_T] = t

    def _get_fix_var(self) -> tuple[float, float]:
        """The last applied fix's variance (x m^2, psi rad^2)."""
        st = self._st
        return float(st[_FIX_VX]), float(st[_FIX_VPSI])

    def _set_fix_var(self, var: tuple[float, float]) -> None:
        self._st[_FIX_VX], self._st[_FIX_VPSI] = var

    def _get_ticks(self) -> deque:
        """The tick history as a recording's start state holds it: ``(t, (v1, r, phi, theta),
        x, psi, xdot)`` a tick, oldest first (made from :attr:`_ring`)."""
        h, n = int(self._st[_HEAD]), int(self._st[_N])
        return deque((t, ((a, b, c), r, phi, theta), x, psi, xdot)
                     for t, a, b, c, r, phi, theta, x, psi, xdot in self._ring[h:h + n].tolist())

    def _set_ticks(self, ticks) -> None:
        """The history from ``(t, (v1, r, phi, theta), x, psi, xdot)`` tuples (or the named
        tuples :class:`_Tick`, :class:`_Inputs` of a recording made before)."""
        rows = [(t, v1[0], v1[1], v1[2], r, phi, theta, x, psi, xdot)
                for t, (v1, r, phi, theta), x, psi, xdot in ticks]
        self._ring = np.zeros((max(_RING_ROWS, 2 * len(rows)), _RING_COLUMNS))
        if rows:
            self._ring[:len(rows)] = rows
        self._st[_HEAD], self._st[_N] = 0.0, len(rows)

    # (data descriptors, as the surge monitor's slots: attributes of the state)
    _dvl = _Latest("_dvl_s", _HAS_DVL, _put_dvl)
    _dvl_lost_t = _Kept(_get_dvl_lost_t, _set_dvl_lost_t)
    _gyro = _Latest("_gyro_s", _HAS_GYRO, _put_gyro)
    _att = _Latest("_att_s", _HAS_ATT, _put_att)
    _depth = _Latest("_depth_s", _HAS_DEPTH, _put_depth)
    _fix_t = _Kept(_get_fix_t, _set_fix_t)
    _fix_var = _Kept(_get_fix_var, _set_fix_var)
    _ticks = _Kept(_get_ticks, _set_ticks)
    #: the attitude's yaw kept (judge_gyro_by_attitude): the deque itself; set, a copy of it
    _att_hist = _Kept(lambda self: self._att_q, lambda self, v: setattr(self, "_att_q", deque(v)))
    lever_arm = _Kept(_get_lever_arm, _set_lever_arm)

    def _grow(self) -> None:
        """The ring twice as long, the history at its start."""
        self._ticks = self._ticks

    def warm(self) -> None:
        """Load the intake's compiled rule that the Python intake calls compiled
        (:func:`intake_dvl`, its physics gate inside) from numba's cache, on a throwaway state:
        a real-time loop must not load it at its first DVL sample (core.clock.warm_engine,
        tests/test_realtime_warm); and the gate itself, which :meth:`_dvl_refusal` calls; the
        gyro's gate, which the Python intake (:func:`intake_gyro`'s ``py_func`` on the state's
        memoryview) calls compiled at every gyro sample."""
        intake_dvl(np.zeros(_N_STATE), 0.0, 0.0, 0.0, 0.0, True)
        dvl_plausible(np.zeros(_N_STATE), 0.0, 0.0, 0.0, 0.0)
        gyro_plausible(memoryview(np.zeros(_N_STATE)), 0.0)

    # ---------------------------------------------------------------------- intake
    def on_dvl(self, s: DvlSample) -> bool:
        """Latest-value intake of a DVL sample (an invalid one starts the hold timer; one the
        vehicle cannot have is refused: :func:`intake_dvl`, compiled: its physics gate's call).

        Returns
        -------
        bool
            Whether it was taken; a valid finite sample refused by the physics gate is
            counted (``dvl_refused``) and ``last_dvl_refusal`` says why (a non-finite one is
            dropped as a lost lock, as before the gate).
        """
        if intake_dvl(self._st, s.t, s.u, s.v, s.w, s.valid):
            self._dvl_s = s   # (the _dvl descriptor's; its floats stored by intake_dvl)
            _note_floor(self._stv, s.t, s.altitude)   # (the floor it shows)
            return True
        if s.valid and math.isfinite(s.u) and math.isfinite(s.v) and math.isfinite(s.w):
            self.dvl_refused += 1
            self.last_dvl_refusal = self._dvl_refusal(s)
        return False

    def _dvl_refusal(self, s: DvlSample) -> str:
        """Why :func:`dvl_plausible` refused the valid sample ``s``: its verdict (the rule's
        one home; ``_st`` is as it was before ``s``, which was not taken) in words, with the
        bound and the last taken sample it was tested against."""
        st, vel = self._st, (s.u, s.v, s.w)
        code = dvl_plausible(st, s.t, s.u, s.v, s.w)
        if code < DVL_FAST:   # (plausible or not finite: not a gate's refusal of a valid one)
            return "DVL sample refused"
        if code == DVL_AGAINST:
            return f"DVL sample refused: {self.dvl_verdict_words()}"
        if code == DVL_OUT_OF_ORDER:
            return (f"DVL sample at {s.t:.3f} s refused: out of order (older than the last "
                    f"taken, at {st[_DVL_T]:.3f} s)")
        i = code - DVL_JUMP if code >= DVL_JUMP else code - DVL_FAST
        axis, c = "uvw"[i], vel[i]
        if code < DVL_JUMP:
            return (f"DVL sample {axis} {c:+.2f} m/s refused: beyond the vehicle's "
                    f"{st[_DVL_VMAX_U + i]:.2f} m/s (its terminal speed with a margin, and the "
                    f"current)")
        dt = max(s.t - st[_DVL_T], 0.0)
        allowed = st[_DVL_AMAX_U + i] * dt + st[_DVL_DV_NOISE]
        return (f"DVL sample {axis} {c:+.2f} m/s refused: {c - st[_DU + i]:+.2f} m/s from the "
                f"last taken {dt:.2f} s before; the vehicle changes it by {allowed:.2f} m/s at "
                f"most")

    def set_vehicle_bounds(self, speed_mps, accel_mps2, noise_mps: float) -> None:
        """The DVL's physics gate (:func:`dvl_plausible`): the vehicle's speed bound over the
        ground along body x, y, z (m/s, 3), its acceleration bound (m/s^2, 3) and one
        sample's noise allowance (m/s): :func:`core.limits.vehicle_velocity_bounds`."""
        st = self._st
        st[_DVL_VMAX_U:_DVL_VMAX_W + 1] = [positive("speed bound", float(v)) for v in speed_mps]
        st[_DVL_AMAX_U:_DVL_AMAX_W + 1] = [positive("acceleration bound", float(a))
                                           for a in accel_mps2]
        st[_DVL_DV_NOISE] = positive("noise allowance", float(noise_mps))

    def on_gyro(self, s: GyroSample) -> bool:
        """Latest-value intake of the yaw rate (invalid samples are ignored; one not finite,
        beyond the gyros' rated range or from a gyro the sonar's fixes contradict is refused:
        :func:`intake_gyro`). Returns whether it was taken; a valid sample refused is counted
        (``gyro_refused``) and ``last_gyro_refusal`` says why."""
        if _intake_gyro(self._stv, s.t, s.r, s.valid):
            self._gyro_s = s   # (the _gyro descriptor's)
            return True
        if s.valid:
            self.gyro_refused += 1
            self.last_gyro_refusal = self._gyro_refusal(s.r)
            self.last_gyro_refusal_t = s.t
        return False

    def _gyro_refusal(self, r: float) -> str:
        """Why :func:`gyro_plausible` refused a valid yaw rate ``r`` (rad/s), in words."""
        code = _gyro_plausible(self._st, r)
        if code == GYRO_AGAINST:
            return f"gyro sample refused: {self.gyro_verdict_words()}"
        if code == GYRO_BEYOND_RANGE:
            return (f"gyro sample {r:+.3g} rad/s refused: beyond the gyros' rated "
                    f"{YAW_RATE_MAX_RAD_S:.1f} rad/s")
        return f"gyro sample {r!r} rad/s refused: not finite"

    def on_attitude(self, s: AttitudeSample) -> None:
        """Latest-value intake of roll and pitch (the absolute yaw is not used:
        :func:`intake_attitude`)."""
        if _intake_attitude(self._stv, s.t, s.phi, s.theta):
            self._att_s = s   # (the _att descriptor's)

    def on_depth(self, s: DepthSample) -> bool:
        """Intake of the depth of CO, gated against the last accepted sample
        (:func:`depth_gate`; the refusals' count, text and the reacquire rule here).

        Returns
        -------
        bool
            False when the sample is refused (non-finite, or a jump no vehicle makes: see
            the module docstring); ``last_depth_refusal`` then says why.
        """
        run = self._depth_refused_since
        if run is not None and math.isfinite(s.z):
            return self._depth_in_run(s, run)
        verdict = _depth_gate(self._stv, s.t, s.z, self.depth_gate_m, self.depth_rate_max_mps)
        if verdict == DEPTH_IN_GATE:
            self._depth_s = s   # (the _depth descriptor's: its floats stored by depth_gate)
            return True
        if verdict == DEPTH_FIRST:
            self._depth_s = s
            return True
        if verdict == DEPTH_NAN:
            self.depth_refused += 1
            self.last_depth_refusal = f"depth {s.z!r} is not a number"
            return False
        # the first refusal: a run begins (its first time; the agreeing run's start, its last
        # sample: _depth_in_run)
        t = float(s.t)
        self._depth_refused_since = (t, t, t, float(s.z), 1)
        return self._depth_refuse(s, self._depth_gate_at(t))

    def _depth_gate_at(self, t: float) -> float:
        """The depth gate at ``t`` (s) about the last accepted sample, m (:func:`depth_gate`'s
        ``allowed``)."""
        dt = t - self._depth_s.t
        return self.depth_gate_m + self.depth_rate_max_mps * (dt if dt > 0.0 else 0.0)

    def _depth_refuse(self, s: DepthSample, allowed: float) -> bool:
        self.depth_refused += 1
        self.last_depth_refusal = (f"depth sample {s.z - self._depth_s.z:+.2f} m from the last "
                                   f"accepted one (gate {allowed:.2f} m) refused")
        return False

    def _depth_in_run(self, s: DepthSample, run) -> bool:
        """A finite depth sample within a run of refusals (``_depth_refused_since``: the run's
        first refusal ``t0``, the start of its agreeing samples ``ta`` (NaN: they disagreed),
        the last refused sample's time and depth, the agreeing samples' count; a float alone
        in a recording of before: ``t0``). The gate no longer widens with the time since the
        last accepted sample (a sensor giving only outliers would else have one taken as soon
        as the vehicle could have moved so far): taken within the gate as it stood at ``t0``
        (a spike's or a short burst's end; once the run is ``depth_reacquire_s`` old, only with
        the sample before it agreeing: one lucky outlier is not the depth back), or, when the
        refused samples have agreed with each other (each within the gate of the one before)
        for ``depth_reacquire_s``, the newest as the depth that moved and stayed.
        One sample that disagrees ends the re-acquisition for this run: outliers both ways
        are not a move, and only the gate at ``t0`` takes a depth again (the depth's age grows
        meanwhile: the navigation watchdog's)."""
        t, z = float(s.t), float(s.z)
        if not isinstance(run, tuple):   # (a recording of before: the run's first refusal;
            run = (float(run), t, t, z, 0)   # its agreeing samples counted from this one)
        t0, ta, tp, zp, n = run
        allowed = self._depth_gate_at(t0)
        dt = t - tp
        agrees = abs(z - zp) <= (self.depth_gate_m
                                 + self.depth_rate_max_mps * (dt if dt > 0.0 else 0.0))
        if abs(z - self._depth_s.z) <= allowed and (t - t0 < self.depth_reacquire_s or agrees):
            self._depth = s
            self._depth_refused_since = None
            return True
        if math.isfinite(ta) and agrees:
            n += 1
            if t - ta >= self.depth_reacquire_s:
                self.last_depth_refusal = (
                    f"depth moved {z - self._depth_s.z:+.2f} m and stayed for {t - ta:.1f} s: "
                    f"taken ({n} refused samples agreeing with each other)")
                self.depth_jumps += 1
                self._depth = s
                self._depth_refused_since = None
                return True
        elif math.isfinite(ta):
            ta = math.nan   # (they disagree: no re-acquisition in this run)
        self._depth_refused_since = (t0, ta, t, z, n)
        if not math.isfinite(ta):
            self.depth_refused += 1
            self.last_depth_refusal = (
                f"depth sample {z - self._depth_s.z:+.2f} m from the last accepted one refused: "
                f"the refused samples disagree with each other (an outlier's noise, not a move); "
                f"taken again within {allowed:.2f} m of {self._depth_s.z:.2f} m")
            return False
        return self._depth_refuse(s, allowed)

    # ---------------------------------------------------------------------- propagation
    def propagate(self, t: float) -> Estimate:
        """Advance the estimate to control time ``t`` (trapezoidal rule, paper II-B-2:
        :func:`dead_reckoning_step`; the inputs' holds, the step, the along-wall rate, the
        wrap, the history and the variance in one compiled call, :func:`propagate_state`,
        in place).

        Parameters
        ----------
        t : float
            Current time, s; must not go backwards.

        Returns
        -------
        Estimate
        """
        t = float(t)
        code = propagate_state(t, self._st, self._ring)
        while code:   # (rarely: nothing was changed)
            if code == _FULL:
                self._grow()
            else:
                self._restamp_fix(t)
            code = propagate_state(t, self._st, self._ring)
        est = self._estimate()
        if self._att_q:   # (a scanning sonar's: the autopilot's yaw rate once the gyro is refused)
            r = self.yaw_rate_in_force(t, est.r)
            if r != est.r:
                _set(est, "r", r)
        return est

    def _estimate(self) -> Estimate:
        """The last tick's estimate, made from :attr:`_st`: valid only right after
        :meth:`propagate` wrote it there (a :meth:`restore` or a fix leaves the last tick's
        figures in place until the next propagate), hence its caller only."""
        (t, x, psi, z, ydot, u, v, w, r, phi, theta, age, var_x, var_psi, code, num,
         dr) = self._est_v.tolist()
        est = _new(Estimate)   # Estimate(t, x, psi, ...): its __dict__ at once (_new above)
        _set(est, "__dict__", {"t": t, "x": x, "psi": psi, "z": z, "ydot": ydot, "u": u,
                               "v": v, "w": w, "r": r, "phi": phi, "theta": theta,
                               "fix_age_s": age, "valid": code == 0.0,
                               "status": "ok" if code == 0.0 else status_text(int(code), num),
                               "var_x": var_x, "var_psi": var_psi, "dead_reckoning": dr != 0.0})
        return est

    def _restamp_fix(self, t: float) -> None:
        """``t`` before the last tick: a fix stamped ahead of the control clock (clock offset
        between the sonar and the core) is taken as captured now rather than stop the loop;
        anything else is a clock going backwards (ValueError)."""
        st, ring = self._st, self._ring
        h, n = int(st[_HEAD]), int(st[_N])
        last = ring[h + n - 1, _RT]
        if last == st[_FIX_T] and (n < 2 or ring[h + n - 2, _RT] <= t):
            ring[h + n - 1, _RT] = t
            st[_FIX_T] = t
        else:
            raise ValueError(f"propagate: t = {t:.6f} s is before the last tick "
                             f"{float(last):.6f} s")

    # ---------------------------------------------------------------------- fixes
    def reset(self, t: float) -> None:
        """Forget every fix and the tick history (arming does so), keep the latest sensor
        samples, and start the history again at ``t`` as a new estimator would."""
        self._st[_HEAD], self._st[_N] = 0.0, 0.0
        self._st[_DVL_AGAINST_RUN:_SH_ERR + 1] = 0.0   # (the DVL trusted again)
        self._st[_GY_AGAINST_RUN:_GY_END] = 0.0   # (and the gyro)
        self._st[_AW_ON:_ATT_END] = 0.0   # (no window of the attitude's begun, the sonar's word)
        self._att_q.clear()
        self._fix_t = -math.inf
        self._fix_var = (math.inf, math.inf)
        self.propagate(t)

    def on_fix(self, fix, variance: tuple[float, float] = DEFAULT_FIX_VARIANCE,
               gyro: bool = True) -> bool:
        """Restart the dead reckoning from an accepted sonar fix at its capture time.

        The state at ``fix.t`` becomes (fix.x, fix.psi); the ticks stored after ``fix.t``
        are re-integrated on top of it with their own inputs (paper II-B-2 sums restarted at
        ``t_s^i`` = capture time, not arrival time).

        Parameters
        ----------
        fix : core.detect.WallFix
            Only ``accepted`` fixes with finite x, psi are used.
        variance : (float, float)
            The fix's noise figure (x m^2, psi rad^2): the estimate's variance restarts there.
        gyro : bool
            Whether its psi judges the gyro (:meth:`_judge_gyro_by_fix`; False: a fix
            re-referenced to the wall a corner turns onto, whose psi jumps by the corner's
            angle). Its x judges the DVL (:meth:`_judge_dvl_by_fix`) unless its psi disputes
            the estimate's.

        Returns
        -------
        bool
            True when the fix was applied; False when it was not accepted, older than the
            last applied fix, or older than the kept history (``last_refusal`` says which).
        """
        if not getattr(fix, "accepted", False):
            return False
        x, psi, tc = float(fix.x), float(fix.psi), float(fix.t)
        if not (math.isfinite(x) and math.isfinite(psi) and math.isfinite(tc)):
            return self._refuse(f"fix with non-finite x/psi/t ({x}, {psi}, {tc})")
        if tc <= self._fix_t:
            return self._refuse(f"fix captured at {tc:.3f} s is not newer than the last "
                                f"applied one ({self._fix_t:.3f} s)")
        var = (float(variance[0]), float(variance[1]))   # (before the restart: a bad one
        agrees = self._judge_gyro_by_fix(tc, psi, var[1], True) if gyro else True   # raises,
        self._judge_dvl_by_fix(tc, x, var[0], True, agrees)                  # nothing changed)
        return self._restart_on(tc, x, psi, var)

    def _restart_on(self, tc: float, x: float, psi: float, var: tuple[float, float]) -> bool:
        """The estimate restarted on a fix (:meth:`on_fix`'s, after its judging): (x, psi) at
        its capture time ``tc``, the ticks since integrated again, its variance ``var``.
        False (refused, ``last_refusal``) when ``tc`` is older than the kept history."""
        code = restart_at_fix(tc, x, psi, self._st, self._ring)
        if code == _FULL:   # (nothing changed)
            self._grow()
            code = restart_at_fix(tc, x, psi, self._st, self._ring)
        if code == _BEFORE_HISTORY:
            st, ring = self._st, self._ring
            return self._refuse(f"fix captured at {tc:.3f} s is older than the kept "
                                f"history (from {float(ring[int(st[_HEAD]), _RT]):.3f} s)")
        self._fix_t = tc
        self._fix_var = var
        self.fixes_applied += 1
        return True

    def dvl_verdict_words(self) -> str:
        """The sonar's verdict on the DVL in force (:meth:`_judge_dvl_by_fix`) in words: when,
        on what, and what takes the DVL again ("" while it is trusted)."""
        st = self._st
        if st[_DVL_AGAINST_T] == 0.0:
            return ""
        return (f"the sonar contradicts the DVL since {st[_DVL_AGAINST_T]:.2f} s "
                f"({abs(st[_DVL_AGAINST_RUN]):.0f} fixes in a row put the wall "
                f"{'nearer' if st[_DVL_AGAINST_RUN] > 0 else 'farther'} than dead-reckoned, a "
                f"distance rate {st[_DVL_AGAINST_RATE]:+.2f} m/s off): every sample refused "
                f"until {DVL_RETAKE_FIXES} fixes in a row agree with it again or the next arm")

    @property
    def dvl_contradicted_t(self) -> float | None:
        """The capture time, s, of the fix on which the sonar's word refused the DVL
        (:meth:`_judge_dvl_by_fix`): every DVL sample refused since, until the fixes take it
        again (:meth:`_retest_dvl`) or :meth:`reset` (the operator's arm); None while the DVL
        is trusted."""
        t = float(self._st[_DVL_AGAINST_T])
        return t if t != 0.0 else None

    def judge_dvl(self, fix, variance: tuple[float, float] = DEFAULT_FIX_VARIANCE,
                  psi_agrees: bool = True) -> None:
        """The sonar's word on the DVL from a good fix the gate refused for its innovation
        (not applied: the estimate does not restart on it; ``Engine._take_fix``), as
        :meth:`on_fix` takes it from every fix it applies (:meth:`_judge_dvl_by_fix`; not
        judged when ``psi_agrees`` is False: :meth:`judge_gyro` found the fix's psi disputing
        the estimate's)."""
        x, tc = float(fix.x), float(fix.t)
        if math.isfinite(x) and math.isfinite(tc) and tc > self._fix_t:
            self._judge_dvl_by_fix(tc, x, float(variance[0]), False, psi_agrees)

    def judge_gyro(self, fix, variance: tuple[float, float] = DEFAULT_FIX_VARIANCE) -> bool:
        """The sonar's word on the gyro from a good fix the gate refused for its innovation
        (``Engine._take_fix``), as :meth:`on_fix` takes it from every fix it applies
        (:meth:`_judge_gyro_by_fix`). Returns whether the fix's psi agrees with the estimate's
        (the DVL is not judged on a fix whose psi disputes it). The fix on which the verdict
        refuses the gyro restarts the estimate (psi from the fixes alone from then: the
        estimate's was the gyro's, a turn of rad/s away from the fixes' in a second)."""
        x, psi, tc = float(fix.x), float(fix.psi), float(fix.t)
        if not (math.isfinite(x) and math.isfinite(psi) and math.isfinite(tc)
                and tc > self._fix_t):
            return True
        against = self._st[_GY_AGAINST_T]
        agrees = self._judge_gyro_by_fix(tc, psi, float(variance[1]), False)
        if self._st[_GY_AGAINST_T] != against:   # (the verdict, on this fix)
            if self._restart_on(tc, x, psi, (float(variance[0]), float(variance[1]))):
                self._st[_GY_REF_D] = 0.0   # (psi judged from it as from an applied fix)
        return agrees

    def judge_gyro_by_attitude(self, t: float) -> bool:
        """The autopilot's yaw's word on the gyro, for a scanning sonar (``Scanning._scan_tick``
        at every tick): a Ping360's sweeps cannot give :meth:`_judge_gyro_by_fix` its two fixes
        in a row, for its sector is planned about the estimate's psi and a gyro that turns psi
        away (a flipped sign, a bias of rad/s) turns the sector off the wall within a sweep or
        two (bluerov2-wall in 0.1 m/s, the gyro flipped or +3 rad/s from 40 s: LOST WALL at
        3-4 s, never judged, 35-54 contacts). The attitude's absolute yaw (the autopilot's
        ATTITUDE, 20 Hz, 0.5 deg of noise; the yaw rate is its ``yawspeed``, a separate field)
        is the evidence: over each :data:`GYRO_ATT_WINDOW_S` window, the yaw rate integrated
        tick by tick (as the dead reckoning takes it) against the attitude's change of yaw;
        beyond :data:`GYRO_AGAINST_RAD_S` (the fixes' verdict's bound) :data:`GYRO_AGAINST_FIXES`
        windows in a row the same way, the gyro contradicts it and is refused as the fixes'
        verdict refuses it (every sample, the re-test on the fixes, the next arm), the
        estimate's psi set to what it was when the run of windows began turned by the
        attitude's turn since (the estimate restarted at its last tick, its fix's age
        untouched), and from then turned with the attitude's yaw tick by tick
        (:meth:`_turn_with_attitude`). Nothing while the
        attitude or the gyro is missing or stale, or the gyro already refused. Returns True
        on the tick of the verdict."""
        st = self._st
        att = self._att
        if att is not None and math.isfinite(att.psi):
            hist = self._att_q   # (the attitude's yaw over the last GYRO_ATT_HISTORY_S, kept
            if not hist or hist[-1][0] != att.t:   # while the gyro is refused too: yaw_rate_in_force)
                hist.append((float(att.t), float(att.psi)))
                while hist[0][0] < att.t - GYRO_ATT_HISTORY_S:
                    hist.popleft()
        if st[_GY_AGAINST_T] != 0.0:
            if st[_GY_BY_ATT] != 0.0 and att is not None and math.isfinite(att.psi):
                self._turn_with_attitude(float(att.psi))
            return False
        if (att is None or not math.isfinite(att.psi) or st[_HAS_GYRO] == 0.0
                or t - st[_GYRO_T] > st[_GYRO_TIMEOUT]):
            st[_AW_ON] = 0.0
            return False
        r = float(st[_GR])
        psi_now = self._last_psi()
        psi_att = float(att.psi)
        if st[_AW_ON] == 0.0:   # (the window's start; the run none)
            st[_AW_ON:_AW_PSI0 + 1] = (1.0, t, psi_att, psi_now, 0.0, t, 0.0, 0.0, 0.0)
            return False
        turn = float(st[_AW_TURN]) + r * (t - float(st[_AW_LAST]))
        st[_AW_TURN], st[_AW_LAST] = turn, t
        t0 = float(st[_AW_T0])
        dt = t - t0
        if dt < GYRO_ATT_WINDOW_S:
            return False
        att_w, psi_w = float(st[_AW_ATT]), float(st[_AW_PSI])
        seen = math.remainder(psi_att - att_w, _TWO_PI)
        grew = math.remainder(turn - seen, _TWO_PI)
        run, att0, psi0 = float(st[_AW_RUN]), float(st[_AW_ATT0]), float(st[_AW_PSI0])
        if abs(grew) > GYRO_AGAINST_RAD_S * dt:
            sg = 1.0 if grew > 0.0 else -1.0
            run, att0, psi0 = (run + sg, att0, psi0) if run * sg > 0.0 else (sg, att_w, psi_w)
        else:
            run = 0.0
        st[_AW_ON:_AW_PSI0 + 1] = (1.0, t, psi_att, psi_now, 0.0, t, run, att0, psi0)
        if abs(run) < GYRO_AGAINST_FIXES:
            return False
        st[_GY_AGAINST_RUN], st[_GY_AGAINST_T], st[_GY_AGAINST_RATE] = run, t, grew / dt
        st[_GSH_T:_GY_END] = 0.0   # (the re-test begins on the next refused sample)
        st[_AW_ON], st[_GY_BY_ATT], st[_ATT_PSI] = 0.0, 1.0, psi_att
        # psi as the last fix (or beam update) put it, turned as the attitude turned since (the
        # gyro's turn since set aside); without the attitude then, as it was when the run of
        # windows began
        at_fix = self._psi_and_yaw_at_fix()
        if at_fix is not None:
            psi0, att0 = at_fix
        target = psi0 + math.remainder(psi_att - att0, _TWO_PI)
        if math.isfinite(target) and math.isfinite(psi_now):
            self._shift_psi(math.remainder(target - psi_now, _TWO_PI))
        return True

    def yaw_rate_in_force(self, t: float, r: float) -> float:
        """The yaw rate, rad/s, the estimate gives at tick ``t`` (:meth:`propagate`) for the
        dead-reckoned rate ``r``: ``r`` while the gyro is taken; while a verdict refuses it (r
        is 0 then: psi from the fixes or turned with the attitude) or the gyro it had fell
        silent, the autopilot's yaw rate over its last two ATTITUDE samples, which
        :meth:`judge_gyro_by_attitude` keeps for a scanning sonar (the last one within
        ``gyro_timeout_s``; without them ``r``, as before). Its readers: the laws' yaw damping
        and a scanning sonar's de-skew (``Scanning._scan_tick``'s odometry). bluerov2-wall in
        0.1 m/s, the gyro flipped or +3 rad/s at 30 s: with r 0 the navigation FAILSAFE swung
        the heading +-18-21 deg about the wall (rms 11-13 deg from 42 to 60 s) and the de-skew
        took the vehicle for still, half its sweeps refused for a 17-37 deg jump; now rms 1.1
        deg, every sweep from 8 s after the verdict taken."""
        st = self._st
        if st[_GY_AGAINST_T] == 0.0 and (st[_HAS_GYRO] == 0.0
                                         or t - st[_GYRO_T] <= st[_GYRO_TIMEOUT]):
            return r
        hist = self._att_q
        if len(hist) < 2 or not t - hist[-1][0] <= st[_GYRO_TIMEOUT]:
            return r
        (t0, a0), (t1, a1) = hist[-2], hist[-1]
        return math.remainder(a1 - a0, _TWO_PI) / (t1 - t0) if t1 > t0 else r

    def _psi_and_yaw_at_fix(self) -> tuple[float, float] | None:
        """The estimate's psi at the last applied fix's capture (its ring row: the fix's own
        psi) and the attitude's yaw then (its last sample at or before it), rad; None when
        either is not kept."""
        st, tf, hist = self._st, self._fix_t, self._att_q
        h, n = int(st[_HEAD]), int(st[_N])
        if not (math.isfinite(tf) and hist and hist[0][0] <= tf) or n == 0:
            return None
        ring = self._ring[h:h + n]
        k = int(np.searchsorted(ring[:, _RT], tf, side="right")) - 1
        if k < 0:
            return None
        att0 = hist[0][1]
        for ta, pa in hist:
            if ta > tf:
                break
            att0 = pa
        return float(ring[k, _RPSI]), att0

    def _last_psi(self) -> float:
        """The estimate's psi at its last tick, rad (unwrapped; NaN: no tick kept)."""
        st = self._st
        n = int(st[_N])
        return float(self._ring[int(st[_HEAD]) + n - 1, _RPSI]) if n > 0 else math.nan

    def _turn_with_attitude(self, psi_att: float) -> None:
        """While the autopilot's yaw's verdict refuses the gyro (:meth:`judge_gyro_by_attitude`):
        the estimate's psi turned with the attitude's yaw since the last tick (the dead
        reckoning's yaw rate is 0 then), so that the Ping360's sector stays about the wall
        between the sweeps' fixes (psi from the fixes alone left it where the last fix put it
        while the vehicle turned: no sweep saw the wall again)."""
        st = self._st
        d = math.remainder(psi_att - float(st[_ATT_PSI]), _TWO_PI)
        st[_ATT_PSI] = psi_att
        if d != 0.0:
            self._shift_psi(d)

    def _shift_psi(self, d: float) -> None:
        """The estimate's psi moved by ``d`` rad at its last tick (the estimate restarted
        there: nothing re-integrated, the fix's age untouched; the next propagate carries it)."""
        st = self._st
        h, n = int(st[_HEAD]), int(st[_N])
        if n > 0:
            last = self._ring[h + n - 1]
            restart_at_fix(float(last[_RT]), float(last[_RXX]), float(last[_RPSI]) + d,
                           st, self._ring)

    def gyro_verdict_words(self) -> str:
        """The sonar's verdict on the gyro in force (:meth:`_judge_gyro_by_fix`), or the
        autopilot's yaw's (:meth:`judge_gyro_by_attitude`), in words ("" while it is
        trusted)."""
        st = self._st
        if st[_GY_AGAINST_T] == 0.0:
            return ""
        if st[_GY_BY_ATT] != 0.0:
            return (f"the autopilot's yaw contradicts the gyro since {st[_GY_AGAINST_T]:.2f} s "
                    f"({abs(st[_GY_AGAINST_RUN]):.0f} windows of {GYRO_ATT_WINDOW_S:g} s in a "
                    f"row turned {'less' if st[_GY_AGAINST_RUN] > 0 else 'more'} than the "
                    f"integrated yaw rate, a yaw rate {st[_GY_AGAINST_RATE]:+.2f} rad/s off): "
                    f"every sample refused, psi from the sonar's fixes alone, until "
                    f"{GYRO_RETAKE_FIXES} fixes in a row over a turn agree with it again or the "
                    f"next arm")
        return (f"the sonar contradicts the gyro since {st[_GY_AGAINST_T]:.2f} s "
                f"({abs(st[_GY_AGAINST_RUN]):.0f} fixes in a row turned the wall "
                f"{'less' if st[_GY_AGAINST_RUN] > 0 else 'more'} than the integrated yaw "
                f"rate, a yaw rate {st[_GY_AGAINST_RATE]:+.2f} rad/s off): every sample refused, "
                f"psi from the sonar's fixes alone, until {GYRO_RETAKE_FIXES} fixes in a row "
                f"over a turn agree with it again or the next arm")

    def gyro_sample_age(self, t: float) -> float:
        """Time since the last gyro sample taken, at ``t`` s (``inf`` before any): a sample
        refused by the intake's bounds does not count; a verdict's refusal is
        :attr:`gyro_contradicted_t`'s (core.engine.evasion ``gyro_fresh`` reads both)."""
        st = self._st
        return t - float(st[_GYRO_T]) if st[_HAS_GYRO] != 0.0 else math.inf

    @property
    def gyro_contradicted_t(self) -> float | None:
        """The capture time, s, of the fix on which the sonar's word refused the gyro
        (:meth:`_judge_gyro_by_fix`), None while it is trusted."""
        t = float(self._st[_GY_AGAINST_T])
        return t if t != 0.0 else None

    def _judge_gyro_by_fix(self, tc: float, psi: float, var_psi: float, applied: bool) -> bool:
        """The sonar's word on the gyro, at a fix (``psi`` rad, its variance ``var_psi``
        rad^2) captured at ``tc`` s, before the estimate restarts on it (``applied``; else one
        the gate refused: :meth:`judge_gyro`): :meth:`_judge_dvl_by_fix`'s shape on psi.
        Between two fixes the dead reckoning turns psi by the gyro's yaw rate alone, so the
        fix's psi innovation (the prediction at ``tc`` less ``psi``, wrapped) grows from the
        last judged fix's (0 after one applied) by the yaw rate's error times the time between
        them (the integrated r against the fixes' change of psi over the same interval). A
        growth beyond 3 sigma (the prediction's psi variance and the fix's) disputes the
        estimate's psi: the DVL is not judged on this fix (its distance rate is eq. 2's on
        that psi). Beyond :data:`GYRO_AGAINST_RAD_S` too, at most :data:`DVL_JUDGED_SPAN_S`
        after the last judged fix, the gyro fresh, :data:`GYRO_AGAINST_FIXES` times in a row
        the same way (or beyond 3 sigma alone :data:`GYRO_BIAS_FIXES` times:
        :meth:`_judge_gyro_bias`): the gyro contradicts the sonar (a flipped sign, a bias): from
        then every gyro sample is refused (:func:`gyro_plausible`: the dead reckoning's yaw
        rate 0, psi from the fixes alone; its age grows, and the navigation watchdog's
        FAILSAFE keeps clear on the sonar) until the fixes re-test it and take it again
        (:meth:`_retest_gyro`) or :meth:`reset`. A healthy run's fixes agree: nothing
        changes. Returns whether the fix's psi agrees with the estimate's."""
        st = self._st
        _, psi_p, _, var_p = self.prediction_at(tc)
        d = math.remainder(psi_p - psi, _TWO_PI)
        t_ref, d_ref = st[_GY_REF_T], st[_GY_REF_D]
        st[_GY_REF_T], st[_GY_REF_D] = tc, (0.0 if applied else d)
        dt, grew = tc - t_ref, math.remainder(d - d_ref, _TWO_PI)
        disputed = (math.isfinite(self._fix_t) and t_ref >= self._fix_t
                    and 0.0 < dt <= DVL_JUDGED_SPAN_S and grew * grew > 9.0 * (var_p + var_psi))
        if st[_GY_AGAINST_T] != 0.0:
            self._retest_gyro(tc, psi, var_psi, applied)
            return not disputed
        if self._judge_gyro_bias(tc, dt, grew, disputed):   # (a bias the gate cannot hold)
            return False
        if not (disputed and abs(grew) > GYRO_AGAINST_RAD_S * dt and st[_HAS_GYRO] != 0.0
                and tc - st[_GYRO_T] <= st[_GYRO_TIMEOUT]):
            st[_GY_AGAINST_RUN] = 0.0
            return not disputed
        sg, run = (1.0 if grew > 0.0 else -1.0), st[_GY_AGAINST_RUN]
        run = run + sg if run * sg > 0.0 else sg   # (the same way: the run goes on)
        st[_GY_AGAINST_RUN] = run
        if abs(run) >= GYRO_AGAINST_FIXES:
            st[_GY_AGAINST_T], st[_GY_AGAINST_RATE] = tc, grew / dt
            st[_GSH_T:_GY_END] = 0.0   # (the re-test begins on the next refused sample)
            st[_GY_BY_ATT] = 0.0   # (the sonar's word)
        return False

    def _judge_gyro_bias(self, tc: float, dt: float, grew: float, disputed: bool) -> bool:
        """The sonar's word on a steady gyro bias, at a fix captured at ``tc`` s whose psi
        innovation grew by ``grew`` rad over the ``dt`` s since the last judged fix (``disputed``:
        beyond 3 sigma, :meth:`_judge_gyro_by_fix`'s statistic), whatever the rate. A bias
        turns the dead-reckoned psi away from the fixes' by the same amount every interval: once
        that is beyond 3 sigma of the two fixes' psi, the innovation gate (chi2 9.21) refuses the
        fixes on psi alone, so the fixes cannot correct it (the few the sonar's outranking takes
        restart psi, and the next ones grow the same way again). :data:`GYRO_BIAS_FIXES` such
        growths in a row the same way, the gyro fresh (a healthy gyro's fixes dispute psi one at
        a time: a detector's outlier, whose next fix grows back the other way): the gyro
        contradicts the sonar as :meth:`_judge_gyro_by_fix`'s verdict, its rate the run's growths
        over its span (``_GYB_*``). Any other fix ends the run. Returns whether this fix's
        verdict refused the gyro (nothing else changes unless it does)."""
        st = self._st
        if not (disputed and st[_HAS_GYRO] != 0.0 and tc - st[_GYRO_T] <= st[_GYRO_TIMEOUT]):
            st[_GYB_RUN] = 0.0
            return False
        sg, run = (1.0 if grew > 0.0 else -1.0), st[_GYB_RUN]
        if run * sg > 0.0:   # (the same way: the run goes on)
            st[_GYB_RUN], st[_GYB_S] = run + sg, st[_GYB_S] + grew
        else:
            st[_GYB_RUN], st[_GYB_T], st[_GYB_S] = sg, tc - dt, grew
        if abs(st[_GYB_RUN]) < GYRO_BIAS_FIXES:
            return False
        st[_GY_AGAINST_RUN], st[_GY_AGAINST_T] = st[_GYB_RUN], tc
        st[_GY_AGAINST_RATE] = st[_GYB_S] / (tc - st[_GYB_T])
        st[_GSH_T:_GY_END] = 0.0   # (the re-test begins on the next refused sample)
        st[_GY_BY_ATT] = 0.0   # (the sonar's word: after a verdict of the attitude's retaken)
        return True

    def _retest_gyro(self, tc: float, psi: float, var_psi: float, applied: bool) -> None:
        """The re-test of a gyro the sonar's verdict refuses (:meth:`_judge_gyro_by_fix`), at a
        fix (``psi`` rad, variance ``var_psi`` rad^2, captured at ``tc`` s; ``applied`` or
        one the gate refused), :meth:`_retest_dvl`'s shape: the turn the refused samples' yaw
        rate integrated since the last re-tested fix (``_GSH_*``, kept by
        :func:`intake_gyro`, held to ``tc``) less the fixes' change of psi. It agrees within
        the verdict's bounds (3 sigma of the two fixes' noise and :data:`GYRO_AGAINST_RAD_S`),
        the fixes at most :data:`DVL_JUDGED_SPAN_S` apart and the samples fresh
        (``gyro_timeout_s``), and the fixes turned by more than that 3 sigma (a gyro with its
        sign flipped agrees with fixes that do not turn: such a fix neither counts nor breaks
        the run): :data:`GYRO_RETAKE_FIXES` such fixes in a row, the last applied, and the
        gyro is taken again (:attr:`gyro_retaken` says why). Any fix that disagrees starts the
        count again."""
        st = self._st
        t_s = st[_GSH_T]
        live = t_s != 0.0 and tc - t_s <= st[_GYRO_TIMEOUT]
        turned = st[_GSH_S] + st[_GSH_RATE] * (tc - t_s) if live else 0.0
        t_ref = st[_GSH_REF_T]
        dt = tc - t_ref
        agree, count = False, 0.0
        if live and t_ref != 0.0 and 0.0 < dt <= DVL_JUDGED_SPAN_S:
            seen = math.remainder(psi - st[_GSH_REF_PSI], _TWO_PI)
            grew = math.remainder((turned - st[_GSH_REF_S]) - seen, _TWO_PI)
            st[_GSH_ERR] = grew / dt
            bound = 9.0 * (st[_GSH_REF_VAR] + var_psi)
            agree = grew * grew <= bound and abs(grew) <= GYRO_AGAINST_RAD_S * dt
            count = 1.0 if seen * seen > bound else 0.0   # (a turn: evidence of the sign)
        if self._retest_counted(_GSH_REF_T, (tc, psi, turned, var_psi) if live else None,
                                agree, count, GYRO_RETAKE_FIXES, applied):
            self.gyro_retaken = (
                f"gyro taken again: {st[_GSH_AGREE]:.0f} sonar fixes in a row over a turn to "
                f"{tc:.2f} s agree with its samples (the last a yaw rate {st[_GSH_ERR]:+.2f} "
                f"rad/s off, within {GYRO_AGAINST_RAD_S:.2f}), refused since the sonar's "
                f"verdict of {st[_GY_AGAINST_T]:.2f} s against it (a rate "
                f"{st[_GY_AGAINST_RATE]:+.2f} rad/s off)")
            st[_GY_AGAINST_RUN:_GY_END] = 0.0
            st[_GY_REF_T] = tc   # (the verdict judges again from this applied fix)

    def _judge_dvl_by_fix(self, tc: float, x: float, var_x: float, applied: bool,
                          psi_agrees: bool = True) -> None:
        """The sonar's word on the DVL, at a fix (``x`` m, its variance ``var_x`` m^2)
        captured at ``tc`` s, before the estimate restarts on it (``applied``; else one the
        gate refused: :meth:`judge_dvl`). Between two fixes the dead reckoning moves x on the
        DVL's velocity (eq. 2's distance rate) alone, so the fix's innovation (the
        prediction at ``tc`` less ``x``) grows from the last judged fix's (0 after one
        applied: the estimate restarted on it) by the distance rate's error times the time
        between them; an estimate that is merely offset (a ghost fix it rests on) keeps its
        innovation and says nothing of the DVL. A growth beyond 3 sigma (the prediction's
        variance and the fix's) and over :data:`DVL_AGAINST_MPS`, at most
        :data:`DVL_JUDGED_SPAN_S` after the last judged fix, :data:`DVL_AGAINST_FIXES` times
        in a row the same way while the DVL is taken: the DVL contradicts the sonar (a bias
        inside the physics bounds): from then every DVL sample is refused
        (:func:`dvl_plausible`, a dropout: the navigation watchdog's FAILSAFE keeps clear on
        the sonar once it is stale) until the fixes re-test it and take it again
        (:meth:`_retest_dvl`) or :meth:`reset` (the operator's arm). Any other fix ends the
        run. A fix whose psi disputes the estimate's (``psi_agrees`` False:
        :meth:`_judge_gyro_by_fix`) judges nothing: its distance rate's error may be psi's
        (a gyro's), and the run ends. A healthy run's fixes agree with the dead reckoning:
        nothing changes."""
        st = self._st
        if st[_DVL_AGAINST_T] != 0.0:
            self._retest_dvl(tc, x, var_x, applied)
            return
        xp, _, var_p, _ = self.prediction_at(tc)
        d = xp - x
        t_ref, d_ref = st[_DVL_REF_T], st[_DVL_REF_D]
        st[_DVL_REF_T], st[_DVL_REF_D] = tc, (0.0 if applied else d)
        dt, grew = tc - t_ref, d - d_ref
        if not (psi_agrees and st[_HAS_DVL] != 0.0 and st[_DVL_LOST] == 0.0 and math.isfinite(self._fix_t)
                and t_ref >= self._fix_t and 0.0 < dt <= DVL_JUDGED_SPAN_S
                and grew * grew > 9.0 * (var_p + var_x) and abs(grew) > DVL_AGAINST_MPS * dt):
            st[_DVL_AGAINST_RUN] = 0.0
            return
        sg, run = (1.0 if grew > 0.0 else -1.0), st[_DVL_AGAINST_RUN]
        run = run + sg if run * sg > 0.0 else sg   # (the same way: the run goes on)
        st[_DVL_AGAINST_RUN] = run
        if abs(run) >= DVL_AGAINST_FIXES:
            st[_DVL_AGAINST_T], st[_DVL_AGAINST_RATE] = tc, grew / dt
            st[_SH_T:_SH_ERR + 1] = 0.0   # (the re-test begins on the next refused sample)

    def _retest_dvl(self, tc: float, x: float, var_x: float, applied: bool) -> None:
        """The re-test of a DVL the sonar's verdict refuses (:meth:`_judge_dvl_by_fix`), at a
        fix (``x`` m, variance ``var_x`` m^2, captured at ``tc`` s; ``applied`` or one the gate
        refused). The verdict's own statistic with the refused samples in place of the dead
        reckoning: the distance the refused samples' rate moved since the last re-tested fix
        (:func:`_shadow_dvl`, held to ``tc``) from that fix's ``x``, less this fix's ``x``. It
        agrees within the verdict's bounds (3 sigma of the two fixes' noise and
        :data:`DVL_AGAINST_MPS`), the two fixes at most :data:`DVL_JUDGED_SPAN_S` apart and
        the samples fresh (``dvl_hold_s``): :data:`DVL_RETAKE_FIXES` such fixes in a row, the
        last applied (the estimate restarted on a fix), and the DVL is taken again
        (:attr:`dvl_retaken` says why, for the engine's alert; its next sample taken as
        always, by the physics gate). Any other fix starts the count again: a DVL that goes
        on contradicting the sonar stays refused."""
        st = self._st
        t_s = st[_SH_T]
        live = t_s != 0.0 and tc - t_s <= st[_DVL_HOLD]
        moved = st[_SH_S] + st[_SH_RATE] * (tc - t_s) if live else 0.0
        t_ref = st[_SH_REF_T]
        dt = tc - t_ref
        agree = False
        if live and t_ref != 0.0 and 0.0 < dt <= DVL_JUDGED_SPAN_S:
            grew = st[_SH_REF_X] + (moved - st[_SH_REF_S]) - x
            st[_SH_ERR] = grew / dt
            agree = (grew * grew <= 9.0 * (st[_SH_REF_VAR] + var_x)
                     and abs(grew) <= DVL_AGAINST_MPS * dt)
        if self._retest_counted(_SH_REF_T, (tc, x, moved, var_x) if live else None, agree, 1.0,
                                DVL_RETAKE_FIXES, applied):
            self.dvl_retaken = (
                f"DVL taken again: {st[_SH_AGREE]:.0f} sonar fixes in a row to {tc:.2f} s agree "
                f"with its samples (the last a distance rate {st[_SH_ERR]:+.2f} m/s off, within "
                f"{DVL_AGAINST_MPS:.2f}), refused since the sonar's verdict of "
                f"{st[_DVL_AGAINST_T]:.2f} s against it (a rate {st[_DVL_AGAINST_RATE]:+.2f} "
                f"m/s off)")
            st[_DVL_AGAINST_RUN:_SH_ERR + 1] = 0.0
            st[_DVL_REF_T] = tc   # (the verdict judges again from this applied fix)

    def _retest_counted(self, ref: int, fix, agree: bool, count: float, fixes: int,
                        applied: bool) -> bool:
        """A re-test's count at a fix (:meth:`_retest_dvl`, :meth:`_retest_gyro`: their
        figures from ``ref``, the last re-tested fix's capture time, then its value, the sum
        at it, its variance and the fixes in a row that agreed): ``count`` more when it
        ``agree``-s, else 0; the fix (its capture time, value, sum, variance) the next one's
        reference, or None (the samples not fresh: no reference). Returns whether ``fixes``
        agreed in a row, this one applied: the sensor taken again (the caller's words, then
        its figures cleared)."""
        st = self._st
        st[ref + 4] = st[ref + 4] + count if agree else 0.0
        if fix is not None:
            st[ref], st[ref + 1], st[ref + 2], st[ref + 3] = fix
        else:
            st[ref] = 0.0
        return st[ref + 4] >= fixes and applied

    def _refuse(self, why: str) -> bool:
        self.fixes_refused += 1
        self.last_refusal = why
        return False

    # ---------------------------------------------------------------------- queries
    def predicted_at(self, t: float) -> tuple[float, float]:
        """Fused (x, psi) at time ``t`` (m, rad), e.g. a sonar frame's capture time, for the
        detector's jump gate: interpolated in the tick history, extrapolated with the last
        rates beyond the last tick; (nan, nan) before the first fix.
        """
        return predicted_state(float(t), self._st, self._ring)

    def variance_at(self, t: float) -> tuple[float, float]:
        """Variance (x m^2, psi rad^2) of the estimate at time ``t``: the last fix's noise
        figure grown with the dead-reckoning time since its capture
        (:func:`dead_reckoning_variance`); (inf, inf) before the first fix."""
        # (the figures, the fix's time and variance read from the array at once: the copy
        # propagate_state reads)
        _, _, _, _, power, fix_t, var_x, var_psi = self._st[_SIGMA_V:_FIX_VPSI + 1].tolist()
        a = float(t) - fix_t
        return dead_reckoning_variance((var_x, var_psi), _dr_sigma_v(self._st),
                                       _dr_sigma_r(self._st),
                                       a if a > 0.0 else 0.0,   # max(0, a) (NaN: 0)
                                       power)

    def prediction_at(self, t: float) -> tuple[float, float, float, float]:
        """:meth:`predicted_at` and :meth:`variance_at` at ``t`` in one compiled call
        (:func:`prediction_state`): (x m, psi rad, P_x m^2, P_psi rad^2), the same floats as
        the two give (a fix's judging at its capture time, ``Engine._process_frame``)."""
        return prediction_state(float(t), self._st, self._ring)

    def fix_age(self, t: float) -> float:
        """Time since the capture of the last applied fix, s (inf if none)."""
        return float(t) - self._fix_t


#: the float64 machine epsilon (ConsistencyMonitor.alert's rounding bound)
_EPS = float(np.finfo(float).eps)


class ConsistencyMonitor:
    """Estimator consistency: the mean normalised innovation squared (NIS) of the last
    ``window`` fixes. For a consistent estimator the NIS of a 2-D innovation averages 2;
    a mean above ``limit`` says fixes and prediction keep disagreeing (a wrong model, a
    biased sensor, or a detector locked on something else).

    Parameters
    ----------
    window : int
        Fixes averaged (default 10, 5 s at 2 Hz).
    limit : float
        Mean NIS above which :attr:`alert` is raised (default 6.0, three times the
        consistent mean; the per-fix gate is at 9.21).
    """

    def __init__(self, window: int = 10, limit: float = 6.0) -> None:
        if not (isinstance(window, int) and window >= 1):
            raise ValueError(f"window: {window!r} must be an integer >= 1")
        self.limit = positive("limit", limit)
        self._nis: deque[float] = deque(maxlen=window)

    def reset(self) -> None:
        self._nis.clear()

    def state(self) -> dict:
        """The window of NIS values (a recording's start, :mod:`core.engine.state`)."""
        return {"_nis": self._nis}

    def restore(self, state: dict) -> None:
        """Take back what :meth:`state` gave."""
        self._nis = state["_nis"]

    def add(self, nis: float) -> None:
        """Record one fix's NIS (NaN, e.g. no prediction yet, is skipped)."""
        if math.isfinite(nis):
            self._nis.append(float(nis))

    @property
    def mean(self) -> float:
        """Mean NIS over the window, NaN while empty: ``np.mean``'s sum (numpy's pairwise
        ``add.reduce``) over the count, on an array made at once from the window (``np.mean``
        of the deque itself costs ~8x that, the deque converted item by item)."""
        nis = self._nis
        n = len(nis)
        return float(np.add.reduce(np.fromiter(nis, float, n))) / n if n else math.nan

    @property
    def alert(self) -> bool:
        """True when the window is full and its mean NIS (:attr:`mean`) exceeds ``limit``.

        Decided on Python's running sum of the window where that is farther from ``n limit``
        than the two sums can differ by rounding (each within ``(n - 1) eps sum|nis|`` of the
        exact sum, the product and the division within an ``eps`` more), else on
        :attr:`mean` itself: the same answer as ``mean > limit`` always, without numpy's
        array and reduction (~1 against ~5 us) on the fixes far from the limit."""
        nis = self._nis
        n = len(nis)
        if n != nis.maxlen:
            return False
        s, a = sum(nis), n * self.limit
        tol = 4.0 * (n + 2) * _EPS * (sum(map(abs, nis)) + a)
        if s - a > tol:
            return True
        if a - s > tol:
            return False
        return self.mean > self.limit   # (near the limit, or not finite: numpy's mean)

    def summary(self) -> dict:
        return {"nis_mean": self.mean, "window": self._nis.maxlen, "n": len(self._nis),
                "limit": self.limit, "alert": self.alert}


# ------------------------------------------------------------------------------------------
# per-beam update (a scanning sonar, core.detect.scan): each beam's return updates (x, psi)
# ------------------------------------------------------------------------------------------
def beam_range(x: float, psi: float, alpha: float) -> float:
    """Range from the sonar along the bearing ``alpha`` (body frame, rad, clockwise) to the
    wall at distance ``x`` (m) with the vehicle at wall-relative yaw ``psi`` (rad): the wall
    ``X cos psi - Y sin psi = x`` (core.detect) met at ``rho (cos alpha, sin alpha)``,
    ``rho = x / cos(psi + alpha)``; inf when the beam does not meet it (looking along or away)."""
    c = math.cos(psi + alpha)
    return x / c if c > 1e-9 else math.inf


def range_update(x: float, psi: float, P: np.ndarray, alpha: float, rho: float,
                 var_rho: float) -> tuple[float, float, np.ndarray, float] | None:
    """One extended-Kalman update of the wall state (x, psi) with one beam's range.

    The measurement ``h(x, psi) = x / cos b`` with ``b = psi + alpha`` (:func:`beam_range`),
    its Jacobian ``H = (1 / cos b, x sin b / cos^2 b)``; innovation ``y = rho - h``,
    ``S = H P H^T + var_rho``, gain ``K = P H^T / S``, the state ``+ K y`` and the covariance
    ``(I - K H) P (I - K H)^T + K var_rho K^T`` (Joseph form: stays symmetric and positive).

    Parameters
    ----------
    x, psi : float
        Predicted distance (m) and wall-relative yaw (rad) at the beam's capture time.
    P : ndarray, shape (2, 2)
        Their covariance, (m, rad).
    alpha : float
        Beam bearing in the body frame, rad.
    rho : float
        Measured range of the beam's first return, m.
    var_rho : float
        Its variance, m^2.

    Returns
    -------
    (x, psi, P, nis) or None
        The updated state and covariance and the normalised innovation squared ``y^2 / S``
        (1 degree of freedom); None when the beam meets the wall too obliquely (|b| > 80 deg)
        to say anything.
    """
    b = psi + alpha
    c = math.cos(b)
    if c < math.cos(math.radians(80.0)):
        return None
    H = np.array([1.0 / c, x * math.sin(b) / (c * c)])
    y = rho - x / c
    PH = P @ H
    S = float(H @ PH) + var_rho
    K = PH / S
    IKH = np.eye(2) - np.outer(K, H)
    P1 = IKH @ P @ IKH.T + var_rho * np.outer(K, K)
    return x + K[0] * y, psi + K[1] * y, P1, y * y / S


class _RangeFix(NamedTuple):
    """What :meth:`WallEstimator.on_fix` takes, from a per-beam update."""

    t: float
    x: float
    psi: float
    accepted: bool = True


class BeamUpdater:
    """Per-beam updates of a :class:`WallEstimator` (a scanning sonar's returns, one at a
    time, each at its capture time).

    The estimator dead-reckons between beams as between fixes; this keeps the full 2x2
    covariance of (x, psi), grown by ``q`` per second between beams, updates it with each
    range (:func:`range_update`) and restarts the estimator at the beam's capture time on the
    updated state, with the updated variances (:meth:`WallEstimator.on_fix`).

    Parameters
    ----------
    var_rho : float
        A range's variance, m^2.
    q_x : float
        Growth of the distance variance, m^2/s.
    q_psi : float
        Growth of the angle variance, rad^2/s.
    gate_chi2 : float
        A beam whose normalised innovation squared is above this is not used (0: no gate).
    """

    def __init__(self, var_rho: float, q_x: float, q_psi: float, gate_chi2: float = 6.63) -> None:
        self.var_rho = positive("var_rho", var_rho)
        self.q = np.diag([positive("q_x", q_x), positive("q_psi", q_psi)])
        self.gate_chi2 = float(gate_chi2)
        self.P: np.ndarray | None = None
        self.t = -math.inf
        self.applied = 0
        self.gated = 0
        self.last_nis = math.nan

    def start(self, t: float, variance: tuple[float, float]) -> None:
        """Start (again) from a fix applied at ``t`` with ``variance`` (x m^2, psi rad^2)."""
        self.P = np.diag([float(variance[0]), float(variance[1])])
        self.t = float(t)

    def reset(self) -> None:
        """No covariance: nothing is updated until :meth:`start`."""
        self.P, self.t = None, -math.inf

    def update(self, est: WallEstimator, t: float, alpha: float, rho: float) -> bool:
        """Update ``est`` with the range ``rho`` (m) on bearing ``alpha`` (rad) captured at ``t``.

        Returns
        -------
        bool
            True when applied; False before :meth:`start`, with no prediction, a beam too
            oblique, an innovation beyond the gate (counted in ``gated``) or a capture time the
            estimator refuses.
        """
        if self.P is None:
            return False
        x, psi = est.predicted_at(t)
        if not (math.isfinite(x) and math.isfinite(psi) and math.isfinite(rho)):
            return False
        P = self.P + self.q * max(0.0, float(t) - self.t)
        res = range_update(x, psi, P, alpha, rho, self.var_rho)
        if res is None:
            return False
        x1, psi1, P1, nis = res
        self.last_nis = nis
        if self.gate_chi2 > 0.0 and nis > self.gate_chi2:
            self.gated += 1
            return False
        # (a beam's update moves psi by its Kalman gain, not to a fix's own psi: no word on
        # the gyro, WallEstimator._judge_gyro_by_fix)
        if not est.on_fix(_RangeFix(float(t), x1, psi1), (float(P1[0, 0]), float(P1[1, 1])),
                          False):
            return False
        self.P, self.t = P1, float(t)
        self.applied += 1
        return True
