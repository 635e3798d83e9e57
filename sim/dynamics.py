"""Fossen 6-DOF rigid-body dynamics of the reference vehicle (paper eqs. 1-5, docs/VEHICLE.md §3).

    eta_dot = J(eta) nu                                                   (eq. 1, J1 eq. 2, J2 eq. 3)
    M nu_dot + C_RB(nu) nu + C_A(nu_r) nu_r + D(nu_r) nu_r + g(eta) = tau + tau_wave   (eq. 5)

with M = M_RB + M_A, nu_r = nu - [R^T u_f; 0] (u_f: current plus wave orbital velocity, NED)
and tau_wave = [rho V R^T a_w + M_A,11 (R^T a_w - omega x R^T u_f); rho V r_b x R^T a_w]
(Froude-Krylov plus added mass, docs/VEHICLE.md §5). Here a_w is the derivative of the wave
velocity along the path of the point where it is evaluated (the filtered mean position by
default): du_w/dt + (p_m_dot . grad) u_w. The ``omega x R^T u_f`` term is the rotation of the
body frame: with it M_A multiplies d/dt nu_r exactly (Fossen 2021 §10.3, irrotational
current). docs/VEHICLE.md's form omits both; without the rotation term a pitching body in the
medium preset picks up a second-order heave force of ~0.1 N (q times u_w through Zwd) and
sinks ~0.3 m in 80 s, without the convective term the filter's leak drags it backwards at
~2 mm/s. Body origin CO = centre of buoyancy; CG at r_g below it.

Two implementations of the same model live here:

* readable numpy helpers named after the book's blocks - :func:`mass_matrix`,
  :func:`coriolis_matrix` (Fossen's ``m2c``), :func:`damping`, :func:`restoring_forces`
  (``gvect``), :func:`J1`, :func:`J2`, :func:`rhs_numpy` - used by tests and the baseline
  benchmark; the blocks are :mod:`core.fossen`'s (shared with the controller's nominal
  model), applied here to the parameter dict;
* the fast path: :func:`rhs_nb` and :func:`rk4_step_nb`, numba-compiled on plain float arrays
  (a packed parameter vector, see :class:`VehicleModel`), tested against the helpers.

State vector x, shape (N_STATE,) = (19,):
    x[0:6]   eta = [x, y, z, phi, theta, psi]        NED m, rad (ZYX Euler)
    x[6:12]  nu  = [u, v, w, p, q, r]                body m/s, rad/s
    x[12:16] thrust actually produced in X, Y, Z, N (first-order lag states), N, N m
    x[16:19] mean (low-pass filtered) position, NED m: where wave kinematics are evaluated

Integration: classic RK4, fixed step, zero-order hold of the command over each step. The
default step is 10 ms (:data:`sim.params.DEFAULT_DT`, imported here): a 100 Hz gyro is then
sampled once per step with no sub-stepping, every project rate (controller 10 Hz, sonar 2 Hz,
DVL 5-10 Hz) is an integer number of ticks, and the RK4 error on the 40 s reference run is ~1e-8 m, far below any sensor
noise; the numba step costs a few microseconds, so 10 ms still runs > 1000x real time.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np
from numba import njit

from core import fossen
from sim.params import DEFAULT_DT, make_params
from sim.waves import WaveComponents, wave_component_nb, wave_depth_factors_nb

#: Time constant of the mean-position low-pass filter for wave kinematics, s. Long against
#: the wave periods (at T = 1.5 s the orbit leaks through ~1/40, 90 deg lagged), short enough
#: to follow a depth change. The residual spurious vertical drift is ~k a^2 e^(-2kz) / tau
#: (5e-5 m/s for the medium preset at 0.75 m), against 8 mm/s when the kinematics are taken
#: at the instantaneous position (docs/VEHICLE.md §5). The filter's own velocity enters through
#: the convective term (p_m_dot . grad) u_w, so the body is not dragged by the leak. For a
#: vehicle transiting at speed V this term makes the Froude-Krylov part scale with the
#: encounter frequency (omega - k V cos beta) / omega: 4 % low at 0.1 m/s into the preset
#: (exact for the added-mass part); negligible at tank speeds.
MEAN_POSITION_TAU_S = 10.0

N_STATE = 19
#: |theta| limit, rad: J2 (eq. 3) is singular at 90 deg; the paper assumes small pitch (eq. 4)
THETA_LIMIT = math.radians(85.0)
ETA, NU, THR, PMEAN = 0, 6, 12, 16
#: indices into nu / tau of the actuated DOFs X, Y, Z, N
ACTUATED = (0, 1, 2, 5)

# packed parameter vector layout (module-level ints are compile-time constants in numba)
P_MINV = 0
P_MRB = 36
P_MA = 72
P_DL = 108
P_DQ = 114
P_RG = 120
P_RB = 123
P_W = 126
P_B = 127
P_RHOV = 128
P_TTHR = 129
P_LAG = 130
P_VC = 131
P_TMEAN = 134
P_DEPTH = 135
P_WMODE = 136
P_NST = 137              # number of hull stations (1 = the point body at CO)
P_XI = 138               # station positions along body x from CO, m (MAX_STATIONS slots)
P_WST = 138 + 8          # station weights (sum 1)
N_P = 138 + 16

#: most hull stations the packed vector holds
MAX_STATIONS = 8
#: Hull length over which the wave loads are integrated, m (the Nessie IV envelope, 0.70 m;
#: docs/VEHICLE.md §5 "Wave loads along the hull"). The hull is taken centred on CO, its nose
#: at the sonar lever arm (0.35 m).
HULL_LENGTH_M = 0.70
#: Gauss-Legendre stations along the hull (5 integrate the strip loads of a 0.9 m wave to 1e-9)
HULL_STATIONS = 5

#: where wave kinematics are evaluated (docs/VEHICLE.md §5)
WAVE_AT_MEAN = "mean"      # low-pass filtered position: linear orbit, no drift (default)
WAVE_AT_BODY = "body"      # instantaneous position, derivative along the body path: + Stokes drift


# --------------------------------------------------------------------------- readable blocks
# The blocks themselves are core.fossen's (one implementation for the controller's nominal
# model and the simulator); here they are applied to the simulator's parameter dict.
#: Skew-symmetric cross-product matrix, S(a) b = a x b (:func:`core.fossen.skew`).
S = fossen.skew
#: Coriolis-centripetal matrix from a mass matrix, Fossen 2021 Thm 3.2 ``m2c``; applied to
#: M_RB with nu and to M_A with nu_r (term C(nu) nu, eq. 5) (:func:`core.fossen.coriolis_matrix`).
coriolis_matrix = fossen.coriolis_matrix


def J1(eta2: np.ndarray) -> np.ndarray:
    """Rotation body -> NED, ZYX Euler (paper eq. 2). eta2 = (phi, theta, psi) rad; (3, 3)."""
    phi, th, psi = eta2
    return fossen.J1(phi, th, psi)


def J2(eta2: np.ndarray) -> np.ndarray:
    """Euler-angle rates from body rates (paper eq. 3); singular at theta = +-90 deg; (3, 3)."""
    phi, th, _ = eta2
    return fossen.J2(phi, th)


def rigid_body_mass(params: dict) -> np.ndarray:
    """M_RB = H(r_g)^T diag(m, m, m, Ix, Iy, Iz) H(r_g) at CO (docs/VEHICLE.md §3), shape (6, 6)."""
    return fossen.rigid_body_mass(params["m"], params["Ix"], params["Iy"], params["Iz"], params["r_bg"])


def added_mass(params: dict) -> np.ndarray:
    """M_A = diag(Xud, Yvd, Zwd, Kpd, Mqd, Nrd) (positive magnitudes), shape (6, 6)."""
    return np.diag([params[k] for k in ("Xud", "Yvd", "Zwd", "Kpd", "Mqd", "Nrd")]).astype(float)


def mass_matrix(params: dict) -> np.ndarray:
    """M = M_RB + M_A of paper eq. 5, shape (6, 6), kg and kg m^2."""
    return rigid_body_mass(params) + added_mass(params)


def damping(params: dict, nu_r: np.ndarray) -> np.ndarray:
    """D(nu_r) = diag(D_lin + D_quad |nu_r|) of eq. 5, shape (6, 6); force i = D_ii nu_r,i."""
    dl = np.array([params[k] for k in ("Xu", "Yv", "Zw", "Kp", "Mq", "Nr")], dtype=float)
    dq = np.array([params[k] for k in ("Xuu", "Yvv", "Zww", "Kpp", "Mqq", "Nrr")], dtype=float)
    return fossen.damping_matrix(dl, dq, nu_r)


def weight_buoyancy(params: dict) -> tuple[float, float]:
    """W = m g and B = W + buoy_excess_N, N."""
    W = params["m"] * params["g"]
    return W, W + params["buoy_excess_N"]


def restoring_forces(params: dict, eta: np.ndarray) -> np.ndarray:
    """Hydrostatic restoring vector g(eta), Fossen eq. 4.6 (``gvect``), shape (6,), N and N m.

    Parameters
    ----------
    params : dict
        Vehicle parameters (``m``, ``g``, ``buoy_excess_N``, ``r_bg``, ``r_bb``).
    eta : ndarray, shape (6,)
        Pose; only phi, theta are used.
    """
    W, B = weight_buoyancy(params)
    return fossen.restoring_forces(W, B, params["r_bg"], params["r_bb"], eta[3], eta[4])


def rhs_numpy(params: dict, eta: np.ndarray, nu: np.ndarray, tau: np.ndarray,
              u_f: np.ndarray | None = None, a_w: np.ndarray | None = None,
              stations: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Readable right-hand side of eqs. 1 and 5 (no thruster lag): (eta_dot, nu_dot).

    Parameters
    ----------
    eta, nu, tau : ndarray, shape (6,)
    u_f : ndarray, shape (3,) or (n, 3), optional
        Fluid velocity (current + waves), NED, m/s: at CO, or at each of n hull stations.
    a_w : ndarray, shape (3,) or (n, 3), optional
        Wave acceleration, NED, m/s^2, at the same points.
    stations : (xi, w), optional
        Hull stations and weights (:func:`hull_stations`) for the (n, 3) form; None: one
        point at CO.
    """
    R = J1(eta[3:])
    u_f = np.zeros(3) if u_f is None else np.asarray(u_f, float)
    a_w = np.zeros(3) if a_w is None else np.asarray(a_w, float)
    xi, w = (np.zeros(1), np.ones(1)) if stations is None else stations
    tau_wave, ufb = strip_wave_load(params, eta, nu, u_f, a_w, xi, w)
    nu_r = nu.copy()
    nu_r[:3] -= ufb
    MRB, MA = rigid_body_mass(params), added_mass(params)
    f = (tau + tau_wave - coriolis_matrix(MRB, nu) @ nu - coriolis_matrix(MA, nu_r) @ nu_r
         - damping(params, nu_r) @ nu_r - restoring_forces(params, eta))
    nu_dot = np.linalg.solve(MRB + MA, f)
    eta_dot = np.concatenate([R @ nu[:3], J2(eta[3:]) @ nu[3:]])
    return eta_dot, nu_dot


# --------------------------------------------------------------------------- fast path
def hull_stations(length_m: float = HULL_LENGTH_M, n: int = HULL_STATIONS) -> tuple[np.ndarray, np.ndarray]:
    """Stations and weights of the strip integral over the hull (docs/VEHICLE.md §5).

    Gauss-Legendre nodes on [-L/2, L/2] along body x from CO, weights summing to 1, so that
    ``sum_j w_j f(xi_j)`` is the hull average of f (exact for polynomials of degree 2n - 1).
    ``n = 1`` is the point body at CO (the model before the strip loads).

    Returns
    -------
    xi : ndarray, shape (n,)
        Station positions, m (body x, from CO).
    w : ndarray, shape (n,)
        Weights (sum 1).
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= MAX_STATIONS:
        raise ValueError(f"hull_stations: {n!r} must be an int in [1, {MAX_STATIONS}]")
    if isinstance(length_m, bool) or not isinstance(length_m, (int, float)) \
            or not math.isfinite(length_m) or not 0.0 <= length_m <= 10.0:
        raise ValueError(f"hull_length_m: {length_m!r} must be a length in [0, 10] m")
    x, w = np.polynomial.legendre.leggauss(int(n))
    return 0.5 * float(length_m) * x, 0.5 * w


def strip_wave_load(params: dict, eta: np.ndarray, nu: np.ndarray, u_f: np.ndarray,
                    a_w: np.ndarray, xi: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Wave load summed over hull stations (strip theory, inertia terms; docs/VEHICLE.md §5).

    Every station j carries the share w_j of the Froude-Krylov and added-mass inertia,
    ``F_j = rho V R^T a_j + M_A,11 (R^T a_j - omega x R^T u_j)``, applied at r_j = (xi_j, 0, 0):

        tau_wave = sum_j w_j [F_j; r_j x F_j] + [0; rho V r_b x sum_j w_j R^T a_j]

    so the sway component of F_j times its arm xi_j is the yaw moment N = sum w_j xi_j F_y,j
    (and -xi_j F_z,j the pitch moment). One station at CO is the point model.

    Parameters
    ----------
    eta, nu : ndarray, shape (6,)
    u_f : ndarray, shape (n, 3)
        Fluid velocity (current + waves) at each station, NED, m/s.
    a_w : ndarray, shape (n, 3)
        Wave acceleration along each station's path, NED, m/s^2.
    xi, w : ndarray, shape (n,)
        Stations (m, body x from CO) and weights (:func:`hull_stations`).

    Returns
    -------
    tau_wave : ndarray, shape (6,)
        N and N m at CO, body frame.
    u_fb : ndarray, shape (3,)
        Hull-averaged fluid velocity in {b}, m/s (enters nu_r).
    """
    R = J1(eta[3:])
    MA = added_mass(params)[:3, :3]
    rhoV = (params["m"] * params["g"] + params["buoy_excess_N"]) / params["g"]
    tau = np.zeros(6)
    ufb_mean = np.zeros(3)
    ab_mean = np.zeros(3)
    for uj, aj, x_j, w_j in zip(np.atleast_2d(u_f), np.atleast_2d(a_w), xi, w):
        ufb, ab = R.T @ uj, R.T @ aj
        F = rhoV * ab + MA @ (ab - np.cross(nu[3:], ufb))
        tau[:3] += w_j * F
        tau[3:] += w_j * np.cross([x_j, 0.0, 0.0], F)
        ufb_mean += w_j * ufb
        ab_mean += w_j * ab
    tau[3:] += rhoV * np.cross(np.asarray(params["r_bb"], float), ab_mean)
    return tau, ufb_mean


def pack_params(params: dict, *, current_ned=(0.0, 0.0, 0.0), thruster_lag: bool = True,
                mean_tau_s: float = MEAN_POSITION_TAU_S, depth_m: float = 4.0,
                wave_point: str = WAVE_AT_MEAN, hull_length_m: float = HULL_LENGTH_M,
                n_stations: int = HULL_STATIONS) -> np.ndarray:
    """Packed float parameter vector for :func:`rhs_nb`, shape (N_P,).

    Parameters
    ----------
    params : dict
        Vehicle parameters (validated through :func:`sim.params.make_params`).
    current_ned : array-like, shape (3,)
        Uniform current velocity, NED, m/s.
    thruster_lag : bool
        Integrate the first-order thruster lag (ignored when T_thr = 0).
    mean_tau_s : float
        Mean-position filter time constant, s.
    depth_m : float
        Water depth used by the wave kinematics, m.
    wave_point : str
        :data:`WAVE_AT_MEAN` (default) or :data:`WAVE_AT_BODY` (see :class:`VehicleModel`).
    hull_length_m, n_stations : float, int
        Hull over which the wave loads are integrated (:func:`hull_stations`; 1 station = a
        point body at CO).
    """
    xi, wst = hull_stations(hull_length_m, n_stations)
    if wave_point not in (WAVE_AT_MEAN, WAVE_AT_BODY):
        raise ValueError(f"wave_point: {wave_point!r} must be {WAVE_AT_MEAN!r} or {WAVE_AT_BODY!r}")
    p = make_params(params)
    P = np.zeros(N_P)
    MRB, MA = rigid_body_mass(p), added_mass(p)
    MRB = 0.5 * (MRB + MRB.T)
    MA = 0.5 * (MA + MA.T)
    P[P_MINV:P_MINV + 36] = np.linalg.inv(MRB + MA).ravel()
    P[P_MRB:P_MRB + 36] = MRB.ravel()
    P[P_MA:P_MA + 36] = MA.ravel()
    P[P_DL:P_DL + 6] = [p[k] for k in ("Xu", "Yv", "Zw", "Kp", "Mq", "Nr")]
    P[P_DQ:P_DQ + 6] = [p[k] for k in ("Xuu", "Yvv", "Zww", "Kpp", "Mqq", "Nrr")]
    P[P_RG:P_RG + 3] = p["r_bg"]
    P[P_RB:P_RB + 3] = p["r_bb"]
    W, B = weight_buoyancy(p)
    P[P_W], P[P_B], P[P_RHOV] = W, B, B / p["g"]
    P[P_TTHR] = p["T_thr"]
    P[P_LAG] = 1.0 if (thruster_lag and p["T_thr"] > 0.0) else 0.0
    P[P_VC:P_VC + 3] = np.asarray(current_ned, dtype=float)
    if not mean_tau_s > 0:
        raise ValueError(f"mean_tau_s must be > 0, got {mean_tau_s!r}")
    P[P_TMEAN] = mean_tau_s
    P[P_DEPTH] = depth_m
    P[P_WMODE] = 1.0 if wave_point == WAVE_AT_BODY else 0.0
    P[P_NST] = len(xi)
    P[P_XI:P_XI + len(xi)] = xi
    P[P_WST:P_WST + len(xi)] = wst
    return P


#: scratch floats needed by :func:`hull_wave_load_nb`: its own 24 and, per hull station, the
#: station's point and velocity (5) and its wave velocity, acceleration and convective term (9)
N_HULL_WORK = 24 + 14 * MAX_STATIONS
#: scratch floats needed by :func:`rhs_nb` (the hull's from its 54th)
N_WORK = 54 + N_HULL_WORK

#: :func:`core.fossen.wrap`, compiled from the same source for the RK4 step
wrap_nb = njit(cache=True)(fossen.wrap)


@njit(cache=True)
def J1_into(phi, theta, psi, R):
    """:func:`core.fossen.J1` (paper eq. 2) written row-major into ``R`` (9,), compiled.

    A copy of the rotation because the RK4 inner loop must not allocate (``fossen.J1``
    returns a new array); tested equal to ``fossen.J1``.
    """
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    R[0] = cp * ct
    R[1] = cp * st * sf - sp * cf
    R[2] = cp * cf * st + sp * sf
    R[3] = sp * ct
    R[4] = sf * st * sp + cp * cf
    R[5] = st * sp * cf - cp * sf
    R[6] = -st
    R[7] = ct * sf
    R[8] = ct * cf


@njit(cache=True)
def hull_wave_load_nb(t, x, R, P, Wv, tw, ufb, wk):
    """Wave and current load of :func:`strip_wave_load`, compiled: the kinematics at every hull
    station (docs/VEHICLE.md §5), written to ``tw`` (6,) N, N m and ``ufb`` (3,) m/s.

    Station j sits xi_j from the kinematics point (the filtered mean position, or the body
    with ``wave_point="body"``) along the heading, level, and moves with it plus
    xi_j psi_dot (-sin psi, cos psi, 0) (the hull's turn), which enters the convective term. Calm water: one station at CO
    (a uniform current loads no moment). ``R`` row-major J1 (9,), ``wk`` scratch
    (>= :data:`N_HULL_WORK`). The stations are level (at the kinematics point's depth), so
    each wave component's depth factors are evaluated once for all of them
    (:func:`sim.waves.wave_depth_factors_nb`), then its terms at each station
    (:func:`sim.waves.wave_component_nb`), in component order at each station as
    :func:`sim.waves.wave_kinematics_moving_nb` adds them.
    """
    for i in range(6):
        tw[i] = 0.0
    for i in range(3):
        ufb[i] = 0.0
    uw = wk[0:3]
    aw = wk[3:6]
    ac = wk[6:9]
    uf = wk[9:12]
    ab = wk[12:15]
    abm = wk[15:18]
    ub = wk[18:21]
    F = wk[21:24]
    for i in range(3):
        uw[i] = 0.0
        aw[i] = 0.0
        ac[i] = 0.0
        abm[i] = 0.0
    waves = Wv.shape[0] > 0
    nst = int(P[P_NST]) if waves else 1
    p_ = x[NU + 3]
    q_ = x[NU + 4]
    r_ = x[NU + 5]
    if P[P_WMODE] < 0.5:
        # the evaluation point moves with the filter: d/dt u_w(p_m(t), t) = a_w + (p_m_dot . grad) u_w
        Tm = P[P_TMEAN]
        b0, b1, b2 = x[PMEAN], x[PMEAN + 1], x[PMEAN + 2]
        v0, v1, v2 = (x[0] - b0) / Tm, (x[1] - b1) / Tm, (x[2] - b2) / Tm
    else:
        # at the body, derivative along its path p_dot = R nu_1 (for a body riding the
        # flow this is the material derivative du/dt + (u . grad) u)
        b0, b1, b2 = x[0], x[1], x[2]
        v0 = R[0] * x[NU] + R[1] * x[NU + 1] + R[2] * x[NU + 2]
        v1 = R[3] * x[NU] + R[4] * x[NU + 1] + R[5] * x[NU + 2]
        v2 = R[6] * x[NU] + R[7] * x[NU + 1] + R[8] * x[NU + 2]
    # stations lie along the heading in the horizontal plane (linear theory: not moved up and
    # down by pitch, whose second-order sampling would drive a spurious mean force); a
    # station's offset per metre of xi and its velocity per metre, psi_dot (-sin psi, cos psi)
    cpsi = math.cos(x[5])
    spsi = math.sin(x[5])
    psid = (math.sin(x[3]) * q_ + math.cos(x[3]) * r_) / math.cos(x[4])
    e0, e1 = cpsi, spsi             # (e2 = 0: the stations are level)
    d0, d1, d2 = -spsi * psid, cpsi * psid, 0.0
    rhoV = P[P_RHOV]
    if waves:
        # each station's point and velocity (wk[o:o + 5]) and its kinematics (wk[o + 5:o + 14],
        # u_w, a_w, the convective term), o = 24 + 14 j
        for j in range(nst):
            xi = P[P_XI + j]
            o = 24 + 14 * j
            wk[o] = b0 + xi * e0
            wk[o + 1] = b1 + xi * e1
            wk[o + 2] = v0 + xi * d0
            wk[o + 3] = v1 + xi * d1
            wk[o + 4] = v2 + xi * d2
            for i in range(9):
                wk[o + 5 + i] = 0.0
        # every station's depth b2 + xi e2 is b2 (e2 = 0), clamped to >= 0 as
        # wave_kinematics_moving_nb clamps it
        zz = b2 if b2 > 0.0 else 0.0
        h = P[P_DEPTH]
        for i in range(Wv.shape[0]):
            fc, fs = wave_depth_factors_nb(Wv[i, 2], h, zz)
            for j in range(nst):
                o = 24 + 14 * j
                wave_component_nb(t, wk[o], wk[o + 1], wk[o + 2], wk[o + 3], wk[o + 4], Wv, i,
                                  fc, fs, wk[o + 5:o + 8], wk[o + 8:o + 11], wk[o + 11:o + 14])
    for j in range(nst):
        if waves:
            xi = P[P_XI + j]
            wj = P[P_WST + j]
            o = 24 + 14 * j
            uw = wk[o + 5:o + 8]
            aw = wk[o + 8:o + 11]
            ac = wk[o + 11:o + 14]
        else:
            xi = 0.0
            wj = 1.0
        for i in range(3):
            uf[i] = P[P_VC + i] + uw[i]
            aw[i] += ac[i]
        for i in range(3):   # R^T u_f, R^T a_w
            s1 = 0.0
            s2 = 0.0
            for k in range(3):
                s1 += R[3 * k + i] * uf[k]
                s2 += R[3 * k + i] * aw[k]
            ub[i] = s1
            ab[i] = s2
        # Froude-Krylov rho V R^T a_w and added mass M_A,11 d/dt(R^T u_f), with
        # d/dt (R^T u_f) = R^T a_w - omega x R^T u_f (the omega x term makes M_A act on
        # nu_r_dot exactly, Fossen 10.3)
        a0 = ab[0] - (q_ * ub[2] - r_ * ub[1])
        a1 = ab[1] - (r_ * ub[0] - p_ * ub[2])
        a2 = ab[2] - (p_ * ub[1] - q_ * ub[0])
        for i in range(3):
            F[i] = rhoV * ab[i] + (P[P_MA + 6 * i] * a0 + P[P_MA + 6 * i + 1] * a1
                                   + P[P_MA + 6 * i + 2] * a2)
        for i in range(3):
            tw[i] += wj * F[i]
            ufb[i] += wj * ub[i]
            abm[i] += wj * ab[i]
        # r_j x F_j with r_j = (xi, 0, 0): pitch -xi F_z, yaw xi F_y
        tw[4] += -wj * xi * F[2]
        tw[5] += wj * xi * F[1]
    rb0 = P[P_RB]
    rb1 = P[P_RB + 1]
    rb2 = P[P_RB + 2]
    tw[3] += rhoV * (rb1 * abm[2] - rb2 * abm[1])
    tw[4] += rhoV * (rb2 * abm[0] - rb0 * abm[2])
    tw[5] += rhoV * (rb0 * abm[1] - rb1 * abm[0])


@njit(cache=True)
def rhs_nb(t, x, tau6, P, Wv, dx, wk):
    """State derivative of eqs. 1 and 5 with lag, current and waves (numba), written to ``dx``.

    Parameters
    ----------
    t : float
        Time, s (wave kinematics are evaluated analytically at this time).
    x : ndarray, shape (19,)
        State (see module docstring).
    tau6 : ndarray, shape (6,)
        Command X, Y, Z, K, M, N (N, N m), already saturated; X, Y, Z, N pass through the lag
        when it is on, K and M are applied directly.
    P : ndarray, shape (N_P,)
        Packed parameters (:func:`pack_params`).
    Wv : ndarray, shape (n, 6)
        Wave component table (n = 0 for calm water).
    dx : ndarray, shape (19,)
        Output.
    wk : ndarray, shape (N_WORK,)
        Scratch space (avoids heap allocation in the inner loop).
    """
    phi = x[3]
    th = x[4]
    cf = math.cos(phi)
    sf = math.sin(phi)
    ct = math.cos(th)
    st = math.sin(th)
    R = wk[0:9]  # row-major J1(eta2), eq. 2
    J1_into(phi, th, x[5], R)

    # wave and current load summed over the hull stations, and the hull-averaged fluid
    # velocity in {b} (docs/VEHICLE.md §5)
    tw = wk[48:54]
    ufb = wk[39:42]
    hull_wave_load_nb(t, x, R, P, Wv, tw, ufb, wk[54:54 + N_HULL_WORK])

    nu = x[NU:NU + 6]
    nur = wk[18:24]
    for i in range(6):
        nur[i] = nu[i]
    for i in range(3):
        nur[i] -= ufb[i]

    f = wk[27:33]
    # generalised force: command (through the lag) ...
    for i in range(6):
        f[i] = tau6[i]
    if P[P_LAG] > 0.5:
        T = P[P_TTHR]
        for j in range(4):
            ia = j if j < 3 else 5
            f[ia] = x[THR + j]
            dx[THR + j] = (tau6[ia] - x[THR + j]) / T
    else:
        for j in range(4):
            dx[THR + j] = 0.0
    # ... plus the fluid
    for i in range(6):
        f[i] += tw[i]

    # minus C_RB(nu) nu and C_A(nu_r) nu_r (m2c rule: C v = [v2 x a1; v1 x a1 + v2 x a2])
    a1 = wk[33:36]
    a2 = wk[36:39]
    for pass_ in range(2):
        base = P_MRB if pass_ == 0 else P_MA
        v = nu if pass_ == 0 else nur
        for i in range(3):
            s1 = 0.0
            s2 = 0.0
            for j in range(6):
                s1 += P[base + 6 * i + j] * v[j]
                s2 += P[base + 6 * (i + 3) + j] * v[j]
            a1[i] = s1
            a2[i] = s2
        f[0] -= v[4] * a1[2] - v[5] * a1[1]
        f[1] -= v[5] * a1[0] - v[3] * a1[2]
        f[2] -= v[3] * a1[1] - v[4] * a1[0]
        f[3] -= (v[1] * a1[2] - v[2] * a1[1]) + (v[4] * a2[2] - v[5] * a2[1])
        f[4] -= (v[2] * a1[0] - v[0] * a1[2]) + (v[5] * a2[0] - v[3] * a2[2])
        f[5] -= (v[0] * a1[1] - v[1] * a1[0]) + (v[3] * a2[1] - v[4] * a2[0])

    # minus D(nu_r) nu_r
    for i in range(6):
        f[i] -= (P[P_DL + i] + P[P_DQ + i] * abs(nur[i])) * nur[i]

    # minus g(eta), Fossen eq. 4.6
    rb0 = P[P_RB]
    rb1 = P[P_RB + 1]
    rb2 = P[P_RB + 2]
    W = P[P_W]
    B = P[P_B]
    xg = P[P_RG]
    yg = P[P_RG + 1]
    zg = P[P_RG + 2]
    f[0] -= (W - B) * st
    f[1] -= -(W - B) * ct * sf
    f[2] -= -(W - B) * ct * cf
    f[3] -= -(yg * W - rb1 * B) * ct * cf + (zg * W - rb2 * B) * ct * sf
    f[4] -= (zg * W - rb2 * B) * st + (xg * W - rb0 * B) * ct * cf
    f[5] -= -(xg * W - rb0 * B) * ct * sf - (yg * W - rb1 * B) * st

    # nu_dot = M^-1 f
    for i in range(6):
        s = 0.0
        for j in range(6):
            s += P[P_MINV + 6 * i + j] * f[j]
        dx[NU + i] = s

    # eta_dot = J(eta) nu (eqs. 1-3)
    for i in range(3):
        dx[i] = R[3 * i] * nu[0] + R[3 * i + 1] * nu[1] + R[3 * i + 2] * nu[2]
    tt = st / ct
    dx[3] = nu[3] + sf * tt * nu[4] + cf * tt * nu[5]
    dx[4] = cf * nu[4] - sf * nu[5]
    dx[5] = (sf * nu[4] + cf * nu[5]) / ct

    # mean position low-pass
    Tm = P[P_TMEAN]
    for i in range(3):
        dx[PMEAN + i] = (x[i] - x[PMEAN + i]) / Tm


@njit(cache=True)
def _rk4_into(t, dt, x, tau6, P, Wv, out, wk):
    """RK4 step from ``x`` into ``out`` (may not alias ``x``), scratch ``wk`` (5 * 19 + N_WORK)."""
    n = N_STATE
    k1 = wk[0:n]
    k2 = wk[n:2 * n]
    k3 = wk[2 * n:3 * n]
    k4 = wk[3 * n:4 * n]
    xs = wk[4 * n:5 * n]
    w = wk[5 * n:5 * n + N_WORK]
    rhs_nb(t, x, tau6, P, Wv, k1, w)
    for i in range(n):
        xs[i] = x[i] + 0.5 * dt * k1[i]
    rhs_nb(t + 0.5 * dt, xs, tau6, P, Wv, k2, w)
    for i in range(n):
        xs[i] = x[i] + 0.5 * dt * k2[i]
    rhs_nb(t + 0.5 * dt, xs, tau6, P, Wv, k3, w)
    for i in range(n):
        xs[i] = x[i] + dt * k3[i]
    rhs_nb(t + dt, xs, tau6, P, Wv, k4, w)
    for i in range(n):
        out[i] = x[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    out[5] = wrap_nb(out[5])
    if P[P_LAG] < 0.5:
        out[THR] = tau6[0]
        out[THR + 1] = tau6[1]
        out[THR + 2] = tau6[2]
        out[THR + 3] = tau6[5]


N_RK4_WORK = 5 * N_STATE + N_WORK


@njit(cache=True)
def rk4_step_nb(t, dt, x, tau6, P, Wv):
    """One classic RK4 step of :func:`rhs_nb` with ``tau6`` held; returns the new state (19,).

    psi is wrapped to [-pi, pi) after the step. With the lag off, the lag states are set to
    the command so that switching the lag on later is bumpless.
    """
    out = np.empty(N_STATE)
    wk = np.empty(N_RK4_WORK)
    _rk4_into(t, dt, x, tau6, P, Wv, out, wk)
    return out


# one flat buffer per vehicle: fewer arguments make the Python -> numba call ~3x cheaper
B_X = 0
B_TAU = N_STATE
B_DTMS = B_TAU + 6
B_P = B_DTMS + 1
B_OUT = B_P + N_P
B_WK = B_OUT + N_STATE
#: the depth of CO beyond which the hull may touch the floor, m (the floor's depth less the
#: hull's reach; ``inf``: no floor): :func:`rk4_ticks_nb` stops there as near a wall
#: (``sim.simulator.Simulator`` sets it from its world)
B_FLOOR = B_WK + N_RK4_WORK
N_BUF = B_FLOOR + 1


@njit(cache=True)
def rk4_advance_nb(buf, Wv, k0, n):
    """Advance the state held in ``buf`` by ``n`` RK4 ticks from tick ``k0``, in place.

    ``buf`` layout: state [B_X:B_X+19], held command tau6 [B_TAU:+6], dt in ms [B_DTMS],
    packed parameters [B_P:+N_P], then scratch. t = k dt_ms / 1000 at the start of each step.
    Returns the number of steps done: fewer than ``n`` when a step would leave the state
    non-finite or put |theta| at the J2 singularity (>= 85 deg); that step is not applied.
    """
    x = buf[B_X:B_X + N_STATE]
    tau6 = buf[B_TAU:B_TAU + 6]
    P = buf[B_P:B_P + N_P]
    out = buf[B_OUT:B_OUT + N_STATE]
    wk = buf[B_WK:B_WK + N_RK4_WORK]
    dt_ms = buf[B_DTMS]
    dt = dt_ms / 1000.0
    for i in range(n):
        _rk4_into((k0 + i) * dt_ms / 1000.0, dt, x, tau6, P, Wv, out, wk)
        s = 0.0
        for j in range(N_STATE):
            s += out[j]
        if not math.isfinite(s) or abs(out[4]) >= THETA_LIMIT:
            return i  # the failing step is not committed
        for j in range(N_STATE):
            x[j] = out[j]
    return n


@njit(cache=True)
def near_obstacle_nb(x, y, faces, posts):  # pragma: no cover - compiled
    """CO (NED x, y, m) within the hull's reach of a wall's face plane or of a post: where
    :func:`sim.world.hull_contact` looks for a contact (its own first test); elsewhere it
    finds none. ``faces`` (F, 5): each wall's nx, ny, px, py and the reach m; ``posts``
    (P, 3): each post's x, y and the reach plus its radius m (``sim.simulator._obstacles``)."""
    for i in range(faces.shape[0]):
        if not faces[i, 0] * (faces[i, 2] - x) + faces[i, 1] * (faces[i, 3] - y) > faces[i, 4]:
            return True
    for i in range(posts.shape[0]):
        if not math.hypot(x - posts[i, 0], y - posts[i, 1]) > posts[i, 2]:
            return True
    return False


@njit(cache=True)
def rk4_ticks_nb(buf, Wv, k0, n, faces, posts, rows):  # pragma: no cover - compiled
    """Up to ``n`` physics ticks from tick ``k0`` in one call (:meth:`sim.simulator.Simulator.
    step`): each the RK4 step of :func:`rk4_advance_nb` on the vehicle's buffer, its state's
    first 12 items written to ``rows[i]`` ((>= n, 12)). Stops after a tick that leaves CO
    near an obstacle (:func:`near_obstacle_nb`, or deeper than ``buf[B_FLOOR]``: the
    contact is resolved before the next tick) or before a step that would leave the valid range (not applied). In this file
    with :func:`rk4_advance_nb`, which it compiles in: numba's cache notices a change of its
    own file only.

    Returns
    -------
    (int, bool, bool)
        Ticks done, whether the last of them is near an obstacle, whether a step failed.
    """
    for i in range(n):
        if rk4_advance_nb(buf, Wv, k0 + i, 1) != 1:
            return i, False, True
        for j in range(12):
            rows[i, j] = buf[B_X + j]
        if near_obstacle_nb(buf[B_X], buf[B_X + 1], faces, posts) or buf[B_X + 2] > buf[B_FLOOR]:
            return i + 1, True, False
    return n, False, False


def dt_to_ms(dt: float | None) -> int:
    """Validate a physics step and return it in integer milliseconds (default :data:`DEFAULT_DT`)."""
    dt = DEFAULT_DT if dt is None else dt
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt: {dt!r} must be a positive number of seconds")
    ms = round(dt * 1000.0)
    if ms < 1 or abs(dt * 1000.0 - ms) > 1e-9:
        raise ValueError(f"dt: {dt!r} s is not a whole number of milliseconds")
    return int(ms)


class VehicleModel:
    """The vehicle's state and its fixed-step RK4 integration on an integer-ms tick clock.

    Parameters
    ----------
    params : dict
        Vehicle parameters (keys of :data:`sim.params.DEFAULT_PARAMS`; validated).
        ``thrust_gain`` is not used here: the command is the force the thrusters produce
        (:class:`sim.simulator.Simulator` applies the gain before it).
    eta0, nu0 : array-like, shape (6,)
        Initial pose (NED m, rad) and body velocity (m/s, rad/s).
    dt : float or None
        Physics step, s, a whole number of ms (default :data:`DEFAULT_DT`).
    thruster_lag : bool
        First-order thruster lag T_thr on the actuated DOFs.
    current_ned : array-like, shape (3,)
        Uniform current, NED, m/s.
    waves : WaveComponents or None
        Realised wave field (``realise()`` of a :mod:`sim.waves` field).
    mean_tau_s : float
        Time constant of the mean-position filter, s.
    wave_point : str
        Where the wave kinematics are taken: ``"mean"`` (default; the low-pass filtered
        position, linear orbit without drift) or ``"body"`` (the instantaneous position with
        the derivative along the body's path; adds the second-order Stokes drift).
    hull_length_m, n_stations : float, int
        The wave loads are summed over ``n_stations`` Gauss-Legendre stations along a hull of
        this length centred on CO (:func:`hull_stations`, docs/VEHICLE.md §5): waves from an
        angle then load a sway force and a yaw moment. ``n_stations=1``: a point body at CO.
    """

    def __init__(self, params: dict, eta0=None, nu0=None, dt: float | None = None, *,
                 thruster_lag: bool = True, current_ned=(0.0, 0.0, 0.0),
                 waves: WaveComponents | None = None, mean_tau_s: float = MEAN_POSITION_TAU_S,
                 wave_point: str = WAVE_AT_MEAN, hull_length_m: float = HULL_LENGTH_M,
                 n_stations: int = HULL_STATIONS):
        self.params = make_params(params)
        self.dt_ms = dt_to_ms(dt)
        self.dt = self.dt_ms / 1000.0
        waves = waves if waves is not None else WaveComponents.calm()
        self.waves = waves
        self._buf = np.zeros(N_BUF)
        self._buf[B_FLOOR] = math.inf   # (no floor: the simulator sets its world's)
        self._buf[B_P:B_P + N_P] = pack_params(self.params, current_ned=current_ned,
                                               thruster_lag=thruster_lag, mean_tau_s=mean_tau_s,
                                               depth_m=waves.depth_m, wave_point=wave_point,
                                               hull_length_m=hull_length_m, n_stations=n_stations)
        self._buf[B_DTMS] = self.dt_ms
        #: views into the flat buffer: state (19,), held command (6,), packed parameters
        self.x = self._buf[B_X:B_X + N_STATE]
        self.tau6 = self._buf[B_TAU:B_TAU + 6]
        self.P = self._buf[B_P:B_P + N_P]
        self.Wv = waves.table()
        self.x[ETA:ETA + 6] = _vec6("eta0", eta0)
        if abs(self.x[4]) >= THETA_LIMIT:
            raise ValueError(f"eta0: pitch {math.degrees(self.x[4]):.1f} deg is at the Euler "
                             "singularity of J2 (|theta| must be < 85 deg)")
        self.x[NU:NU + 6] = _vec6("nu0", nu0)
        self.x[PMEAN:PMEAN + 3] = self.x[0:3]
        self.k = 0

    @property
    def t(self) -> float:
        """Time, s (= k dt_ms / 1000)."""
        return self.k * self.dt_ms / 1000.0

    @property
    def thruster_lag(self) -> bool:
        return bool(self.P[P_LAG] > 0.5)

    def set_command(self, tau6: np.ndarray) -> None:
        """Set the held generalised command (6,), N and N m, applied from the next step."""
        self.tau6[:] = np.asarray(tau6, dtype=float).reshape(6)

    def step(self, n: int = 1) -> None:
        """Advance ``n`` ticks with the held command.

        Raises
        ------
        FloatingPointError
            If the state stops being finite (e.g. pitch driven to +-90 deg, where J2 is
            singular); the state is then left as it was before the call.
        """
        done = rk4_advance_nb(self._buf, self.Wv, self.k, n)
        if done != n:
            self.k += done
            raise self.left_range()
        self.k += n

    def left_range(self) -> FloatingPointError:
        """The error of a step from now that would leave the valid range (not applied)."""
        return FloatingPointError(
            f"vehicle state left the valid range in the step from t = {self.t:g} s "
            "(non-finite, or |theta| >= 85 deg where J2 is singular); state kept at that time")

    def derivative(self) -> np.ndarray:
        """State derivative at the current time and state, shape (19,)."""
        dx = np.empty(N_STATE)
        rhs_nb(self.t, self.x, self.tau6, self.P, self.Wv, dx, np.empty(N_WORK))
        return dx

    def wave_load(self) -> tuple[np.ndarray, np.ndarray]:
        """Wave and current load at the current time and state (:func:`hull_wave_load_nb`).

        Returns
        -------
        tau_wave : ndarray, shape (6,)
            X, Y, Z, K, M, N at CO, body frame, N and N m.
        u_fb : ndarray, shape (3,)
            Hull-averaged fluid velocity in {b}, m/s.
        """
        R = np.empty(9)
        J1_into(self.x[3], self.x[4], self.x[5], R)
        tw, ufb = np.empty(6), np.empty(3)
        hull_wave_load_nb(self.t, self.x, R, self.P, self.Wv, tw, ufb, np.empty(N_HULL_WORK))
        return tw, ufb

    def reset_thrust(self) -> None:
        """Zero the command and the produced thrust (the lag states) at once."""
        self.tau6[:] = 0.0
        self.x[THR:THR + 4] = 0.0


def _vec6(name: str, v) -> np.ndarray:
    if v is None:
        return np.zeros(6)
    a = np.asarray(v, dtype=float)
    if a.shape != (6,):
        raise ValueError(f"{name}: expected shape (6,), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains non-finite values {a.tolist()}")
    return a.copy()


def simulate_open_loop(params: dict, tau: Callable[[float], np.ndarray], duration: float,
                       dt: float | None = None) -> np.ndarray:
    """Open-loop RK4 run of eqs. 1-5 from rest at the origin, no thruster lag, saturation or
    thrust gain (``tau`` is the produced force).

    Parameters
    ----------
    params : dict
        Vehicle parameters, the keys of the reference JSON's "params" (validated).
    tau : callable
        ``tau(t) -> (6,)`` generalised force X, Y, Z, K, M, N (N, N m), body frame at CO;
        evaluated at the start of each step (t = k dt on integer ms ticks) and held over it.
    duration : float
        Simulated time, s (a multiple of 0.1 s).
    dt : float or None
        Physics step, s; must divide 100 ms (default :data:`DEFAULT_DT`).

    Returns
    -------
    ndarray, shape (round(duration / 0.1) + 1, 13)
        Columns t, x, y, z, phi, theta, psi, u, v, w, p, q, r every 0.1 s (SI, rad).
    """
    dt_ms = dt_to_ms(dt)
    if 100 % dt_ms:
        raise ValueError(f"dt: {dt_ms} ms does not divide the 100 ms output interval")
    if not (isinstance(duration, (int, float)) and duration >= 0 and math.isfinite(duration)):
        raise ValueError(f"duration: {duration!r} must be a non-negative number of seconds")
    n_out = round(duration / 0.1)
    if abs(n_out * 0.1 - duration) > 1e-9:
        raise ValueError(f"duration: {duration!r} s is not a multiple of 0.1 s")
    model = VehicleModel(params, dt=dt_ms / 1000.0, thruster_lag=False)
    per_out = 100 // dt_ms
    out = np.empty((n_out + 1, 13))
    out[0, 0] = 0.0
    out[0, 1:] = model.x[:12]
    for j in range(1, n_out + 1):
        for _ in range(per_out):
            tv = np.asarray(tau(model.t), dtype=float)
            if tv.shape != (6,) or not np.all(np.isfinite(tv)):
                raise ValueError(f"tau({model.t:g}) must return 6 finite numbers, got {tv!r}")
            model.set_command(tv)
            model.step()
        out[j, 0] = model.k * dt_ms / 1000.0
        out[j, 1:] = model.x[:12]
    return out
