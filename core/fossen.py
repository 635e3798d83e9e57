"""Fossen 6-DOF model blocks in readable numpy (paper eqs. 2, 3 and 5; Fossen 2021).

One implementation shared by the controller's nominal model (:mod:`core.control`, the M, C,
D, G bars of eq. 8 and J1 of eqs. 7-8) and the simulator's readable reference helpers
(:mod:`sim.dynamics`, which wraps these around its parameter dict; the simulator may depend
on the core, never the reverse). The one compiled hot path, ``sim.dynamics.rhs_nb``, keeps
compiled copies of J1 and the blocks on scalars (no allocation inside the RK4 loop); they are
tested equal to these.

C(nu), D(nu) and g(eta) are compiled in place (numba, cached), since the compiled control
law (:mod:`core.control`, eq. 8) and the surge monitor call them every tick; eq. 2's
formula (:func:`J1_of`) is compiled as :func:`J1_rows_nb` for them, and runs as Python in
:func:`J1_rows` and :func:`J1`. A matrix-vector product in them is numpy's own dgemv
(:func:`core.blas.gemv`), so every result is the one numpy's ``A @ x`` gave, to the bit.

Conventions: NED world, body x fwd / y stbd / z down, ZYX Euler angles
``eta2 = (phi, theta, psi)`` in rad, origin CO (docs/ARCHITECTURE.md). Angles are wrapped with
:func:`wrap`; the sonar head sits at :data:`SONAR_LEVER_ARM` from CO. Both have their one home
here, beside J1, for the controller, the fusion and the simulator alike.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from core.blas import gemv

__all__ = ["SONAR_LEVER_ARM", "wrap", "wrap_nb", "skew", "J1", "J1_rows", "J1_of", "J1_rows_nb", "J1_nb", "J2",
           "rigid_body_mass", "coriolis_matrix", "damping_matrix", "restoring_forces"]


#: Sonar head position from CO in the body frame, m (half the hull length; an assumption, not
#: measured on Nessie VI). The controller and the fusion take it as their default, the
#: simulator mounts its sonar there.
SONAR_LEVER_ARM: tuple[float, float, float] = (0.35, 0.0, 0.0)


def wrap(a: float) -> float:
    """Wrap an angle to [-pi, pi), rad."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


#: :func:`wrap` compiled, for the compiled laws (numba's float ``%`` is Python's, to the bit:
#: tests/test_control.py)
wrap_nb = njit(cache=True)(wrap)


def skew(a: np.ndarray) -> np.ndarray:
    """Skew-symmetric cross-product matrix S(a), S(a) b = a x b; a shape (3,), returns (3, 3)."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def J1_rows(phi: float, theta: float, psi: float) -> tuple[tuple[float, float, float], ...]:
    """Rotation body -> NED (or {I}) J1(eta2), paper eq. 2 (ZYX Euler), as three rows of
    three Python floats: what the per-tick arithmetic of the controller and the fusion reads
    (an element of a tuple costs a tenth of an ndarray's). :func:`J1` is the same as an array.

    A control tick asks for the same attitude eight times or so (eq. 7, its rates, the
    fusion's rates, the integral force): the last result is kept and handed out again for
    the same angles (tuples: no caller can change it for the next).
    """
    last = _J1_LAST[0]
    if last[0] == phi and last[1] == theta and last[2] == psi:
        return last[3]
    rows = J1_of(phi, theta, psi)
    _J1_LAST[0] = (phi, theta, psi, rows, None)   # one assignment: safe between threads
    return rows


def J1_of(phi: float, theta: float, psi: float) -> tuple[tuple[float, float, float], ...]:
    """Eq. 2's formula: J1(eta2) as three rows of three floats (ZYX Euler, rad), nothing
    kept. Python's :func:`J1_rows` calls it; the compiled laws call it compiled,
    :func:`J1_rows_nb` (the same function: the same libm cos and sin, the same products,
    tests/test_control.py checks it to the bit)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return ((cp * ct, cp * st * sf - sp * cf, cp * cf * st + sp * sf),
            (sp * ct, sf * st * sp + cp * cf, st * sp * cf - cp * sf),
            (-st, ct * sf, ct * cf))


#: :func:`J1_of` compiled, for the compiled laws (numba)
J1_rows_nb = njit(cache=True)(J1_of)


@njit(cache=True)
def J1_nb(phi: float, theta: float, psi: float) -> np.ndarray:
    """J1(eta2) of eq. 2 as a new C-ordered (3, 3) array, for the compiled laws (numba):
    the rows of :func:`J1_rows_nb`."""
    return np.array(J1_rows_nb(phi, theta, psi))


def J1(phi: float, theta: float, psi: float) -> np.ndarray:
    """Rotation body -> NED (or {I}) J1(eta2), paper eq. 2 (ZYX Euler), shape (3, 3): the
    rows of :func:`J1_rows` as an array, kept for the same angles as they are. It is
    read-only, so no caller can change it for the next.
    """
    last = _J1_LAST[0]
    if last[0] == phi and last[1] == theta and last[2] == psi and last[4] is not None:
        return last[4]
    rows = J1_rows(phi, theta, psi)
    R = np.array(rows)
    R.flags.writeable = False
    _J1_LAST[0] = (phi, theta, psi, rows, R)
    return R


#: J1's last (phi, theta, psi, rows, matrix or None); NaN angles never match, so nothing
#: stale is served
_J1_LAST: list = [(math.nan, math.nan, math.nan, None, None)]


def J2(phi: float, theta: float) -> np.ndarray:
    """Euler-angle rates from body rates J2(eta2), paper eq. 3; singular at theta = +-90 deg;
    shape (3, 3)."""
    cf, sf, ct, tt = math.cos(phi), math.sin(phi), math.cos(theta), math.tan(theta)
    return np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])


def rigid_body_mass(m: float, Ix: float, Iy: float, Iz: float, r_g: np.ndarray) -> np.ndarray:
    """M_RB = H(r_g)^T diag(m, m, m, Ix, Iy, Iz) H(r_g) at CO (docs/VEHICLE.md §3), shape (6, 6).

    Equivalently [[m I3, -m S(r_g)], [m S(r_g), I_g - m S(r_g)^2]], inertia I_g about the CG.

    Parameters
    ----------
    m : float
        Mass, kg.
    Ix, Iy, Iz : float
        Principal inertia about the CG, kg m^2.
    r_g : ndarray, shape (3,)
        CG from CO, m.
    """
    Sg = skew(np.asarray(r_g, dtype=float))
    M = np.zeros((6, 6))
    M[:3, :3] = m * np.eye(3)
    M[:3, 3:] = -m * Sg
    M[3:, :3] = m * Sg
    M[3:, 3:] = np.diag([Ix, Iy, Iz]) - m * Sg @ Sg
    return M


@njit(cache=True)
def coriolis_matrix(M: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """Coriolis-centripetal matrix from a mass matrix, skew-symmetric (Fossen 2021 Thm 3.2, ``m2c``).

    C = [[0, -S(M11 nu1 + M12 nu2)], [-S(M11 nu1 + M12 nu2), -S(M21 nu1 + M22 nu2)]] with M
    symmetrised first (term C(nu) nu of eq. 5). Compiled (numba).

    Parameters
    ----------
    M : ndarray, shape (6, 6)
    nu : ndarray, shape (6,)
        Body velocity, m/s and rad/s.

    Returns
    -------
    ndarray, shape (6, 6)

    Notes
    -----
    One product per column block, ``[M11; M21] nu1 + [M12; M22] nu2`` = (a1, a2), each
    numpy's dgemv (:func:`core.blas.gemv`: its fused multiply-adds set the last bit, and
    each row sums as the 3 x 3 block's own product sums it); C is written with the blocks'
    entries, signed zeros included, as ``-skew`` gives them (the same matrix to the bit as
    the blocks assigned one by one: tests/test_control.py).
    """
    Ms = 0.5 * (M + M.T)
    # (a1, a2) = (M11 nu1 + M12 nu2, M21 nu1 + M22 nu2)
    a = gemv(Ms[:, :3], nu[:3]) + gemv(Ms[:, 3:], nu[3:])
    x1, y1, z1, x2, y2, z2 = a[0], a[1], a[2], a[3], a[4], a[5]
    # -S(a) = [[-0, a_z, -a_y], [-a_z, -0, a_x], [a_y, -a_x, -0]]
    return np.array((
        (0.0, 0.0, 0.0, -0.0, z1, -y1),
        (0.0, 0.0, 0.0, -z1, -0.0, x1),
        (0.0, 0.0, 0.0, y1, -x1, -0.0),
        (-0.0, z1, -y1, -0.0, z2, -y2),
        (-z1, -0.0, x1, -z2, -0.0, x2),
        (y1, -x1, -0.0, y2, -x2, -0.0),
    ))


@njit(cache=True)
def damping_matrix(Dl: np.ndarray, Dq: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """D(nu) = diag(Dl + Dq |nu|) of eq. 5, shape (6, 6); force i = D_ii nu_i. Compiled (numba).

    Parameters
    ----------
    Dl, Dq : ndarray, shape (6,)
        Linear (N s/m, N m s/rad) and quadratic (N s^2/m^2, N m s^2/rad^2) magnitudes.
    nu : ndarray, shape (6,)
        (Relative) body velocity, m/s and rad/s.
    """
    n = len(nu)
    D = np.zeros((n, n))
    for i in range(n):
        D[i, i] = Dl[i] + Dq[i] * abs(nu[i])
    return D


@njit(cache=True)
def restoring_forces(W: float, B: float, r_g, r_b, phi: float, theta: float) -> np.ndarray:
    """Hydrostatic restoring vector g(eta), Fossen eq. 4.6 (``gvect``), shape (6,), N and N m.
    Compiled (numba).

    Parameters
    ----------
    W, B : float
        Weight and buoyancy, N.
    r_g, r_b : ndarray or tuple, shape (3,)
        CG and CB from CO, m.
    phi, theta : float
        Roll and pitch, rad.
    """
    xg, yg, zg = float(r_g[0]), float(r_g[1]), float(r_g[2])
    xb, yb, zb = float(r_b[0]), float(r_b[1]), float(r_b[2])
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    return np.array((
        (W - B) * st,
        -(W - B) * ct * sf,
        -(W - B) * ct * cf,
        -(yg * W - yb * B) * ct * cf + (zg * W - zb * B) * ct * sf,
        (zg * W - zb * B) * st + (xg * W - xb * B) * ct * cf,
        -(xg * W - xb * B) * ct * sf - (yg * W - yb * B) * st,
    ))


def terminal_speed(force: float, d_lin: float, d_quad: float) -> float:
    """The steady speed at which the damping ``d_lin v + d_quad v |v|`` balances ``force``
    (one DOF of the nominal model's D), m/s, signed as ``force``."""
    f = abs(float(force))
    if d_quad > 0.0:
        v = (-d_lin + math.sqrt(d_lin * d_lin + 4.0 * d_quad * f)) / (2.0 * d_quad)
    else:
        v = f / d_lin if d_lin > 0.0 else math.inf
    return math.copysign(v, force)
