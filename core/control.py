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

LEVER_ARM_DEFAULT = (0.35, 0.0, 0.0)
ACTUATED = (0, 1, 2, 5)  # rows/DOFs u, v, w, r of the 6-DOF model

# --------------------------------------------------------------------------------------------
# validation helpers


def _number(key: str, value: Any) -> float:
    """Coerce an operator value to a finite float or raise ValueError naming the key."""
    if isinstance(value, bool):
        raise ValueError(f"{key}: {value!r} is not a number")
    if isinstance(value, str):
        try:
            value = float(value.strip())
        except ValueError:
            raise ValueError(f"{key}: {value!r} is not a number") from None
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{key}: {value!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{key}: {value!r} is not a finite number")
    return v


def _bounded(key: str, value: Any, lo: float, hi: float, lo_open: bool = False, unit: str = "") -> float:
    v = _number(key, value)
    ok = (v > lo if lo_open else v >= lo) and v <= hi
    if not ok:
        br = "(" if lo_open else "["
        u = f" {unit}" if unit else ""
        raise ValueError(f"{key}: {v:g} is out of bounds {br}{lo:g}, {hi:g}]{u}")
    return v


# --------------------------------------------------------------------------------------------
# gains and setpoint

#: bounds of each gain: (lo, hi), lower bound open (gains must be positive, paper Thm 1)
GAIN_BOUNDS: dict[str, tuple[float, float]] = {
    "kx": (0.0, 5.0),     # 1/s
    "kz": (0.0, 5.0),     # 1/s
    "kpsi": (0.0, 5.0),   # 1/s
    "ku": (0.0, 500.0),   # N s/m
    "kv": (0.0, 500.0),   # N s/m
    "kw": (0.0, 500.0),   # N s/m
    "kr": (0.0, 100.0),   # N m s/rad
}


#: the paper's §III gains as printed (no units given)
PAPER_GAINS_PRINTED = {"kx": 0.7, "kz": 0.5, "kpsi": 0.35, "ku": 0.5, "kv": 0.2, "kw": 0.5, "kr": 0.5}


@dataclass(frozen=True, slots=True)
class Gains:
    """Control gains of eqs. 7 and 8, SI.

    Defaults (README "Headless runs and scenarios"): the kinematic gains are the paper's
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
    """

    kx: float = 0.7
    kz: float = 0.5
    kpsi: float = 0.35
    ku: float = 20.0
    kv: float = 10.0
    kw: float = 20.0
    kr: float = 4.0

    def __post_init__(self) -> None:
        for f in fields(self):
            lo, hi = GAIN_BOUNDS[f.name]
            object.__setattr__(self, f.name, _bounded(f.name, getattr(self, f.name), lo, hi, lo_open=True))

    def replace(self, **changes: Any) -> "Gains":
        """A copy with ``changes`` applied (validated as a whole; unknown keys rejected)."""
        unknown = set(changes) - set(GAIN_BOUNDS)
        if unknown:
            raise ValueError(f"unknown gain key(s) {sorted(unknown)}; known: {sorted(GAIN_BOUNDS)}")
        return replace(self, **changes)

    def as_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}


#: setpoint bounds in operator units (psi_d in degrees)
SETPOINT_BOUNDS: dict[str, tuple[float, float, str]] = {
    "x_d": (0.5, 30.0, "m"),          # inside the sonar's usable range
    "psi_d_deg": (-45.0, 45.0, "deg"),  # wall must stay inside the 120 deg fan
    "z_d": (0.0, 100.0, "m"),
    "ydot_d": (-0.5, 0.5, "m/s"),      # within the vehicle's sway capability
}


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
# kinematics


def skew(a: np.ndarray) -> np.ndarray:
    """Cross-product matrix S(a), S(a) b = a x b, shape (3, 3)."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def J1(phi: float, theta: float, psi: float) -> np.ndarray:
    """Body-to-{I} rotation J1(eta2), paper eq. 2 (ZYX Euler), shape (3, 3)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array([
        [cp * ct, cp * st * sf - sp * cf, cp * cf * st + sp * sf],
        [sp * ct, sf * st * sp + cp * cf, st * sp * cf - cp * sf],
        [-st, ct * sf, ct * cf],
    ])


def wrap(a: float) -> float:
    """Wrap an angle to [-pi, pi), rad."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# --------------------------------------------------------------------------------------------
# nominal model

NOMINAL_KEYS = ("rho", "g", "m", "Ix", "Iy", "Iz", "r_bg", "r_bb", "buoy_excess_N",
                "Xud", "Yvd", "Zwd", "Kpd", "Mqd", "Nrd", "Xu", "Yv", "Zw", "Kp", "Mq", "Nr",
                "Xuu", "Yvv", "Zww", "Kpp", "Mqq", "Nrr", "tau_max")

#: the reference vehicle figures (shared/specs/VEHICLE.md §2), used when nothing else is given.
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

    Built from a parameter dict with the keys of ``shared/reference/pvs_nessie_openloop_40s.json``
    (VEHICLE.md §2) independently of the simulator's true vehicle.

    Attributes
    ----------
    M : ndarray, shape (6, 6)
        Rigid-body plus added inertia at CO (VEHICLE.md §3), kg, kg m, kg m^2.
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
    _M4: tuple = field(init=False, repr=False)
    _Ms: tuple = field(init=False, repr=False)
    _Dl4: tuple = field(init=False, repr=False)
    _Dq4: tuple = field(init=False, repr=False)
    _tmax: tuple = field(init=False, repr=False)

    def __post_init__(self) -> None:
        # plain-float copies of the actuated rows for the per-tick scalar path
        r = list(ACTUATED)
        s = object.__setattr__
        s(self, "_M4", tuple(tuple(float(v) for v in row) for row in self.M[np.ix_(r, r)]))
        Ms = 0.5 * (self.M + self.M.T)
        s(self, "_Ms", tuple(tuple(float(v) for v in row) for row in Ms))
        s(self, "_Dl4", tuple(float(self.Dl[i]) for i in r))
        s(self, "_Dq4", tuple(float(self.Dq[i]) for i in r))
        s(self, "_tmax", tuple(float(v) for v in self.tau_max))

    def _G4(self, phi: float, theta: float) -> tuple[float, float, float, float]:
        """Actuated rows (u, v, w, r) of :meth:`G`, as floats."""
        W, B = self.W, self.B
        xg, yg, zg = (float(a) for a in self.r_g)
        xb, yb, zb = (float(a) for a in self.r_b)
        sf, cf = math.sin(phi), math.cos(phi)
        st, ct = math.sin(theta), math.cos(theta)
        return ((W - B) * st, -(W - B) * ct * sf, -(W - B) * ct * cf,
                -(xg * W - xb * B) * ct * sf - (yg * W - yb * B) * st)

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
        Ig = np.diag([p["Ix"], p["Iy"], p["Iz"]]).astype(float)
        Sg = skew(rg)
        M_rb = np.zeros((6, 6))
        M_rb[:3, :3] = m * np.eye(3)
        M_rb[:3, 3:] = -m * Sg
        M_rb[3:, :3] = m * Sg
        M_rb[3:, 3:] = Ig - m * Sg @ Sg
        M_a = np.diag([p["Xud"], p["Yvd"], p["Zwd"], p["Kpd"], p["Mqd"], p["Nrd"]]).astype(float)
        W = m * float(p["g"])
        return NominalModel(
            M=M_rb + M_a,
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
        M = 0.5 * (self.M + self.M.T)
        v1, v2 = nu[:3], nu[3:]
        a = M[:3, :3] @ v1 + M[:3, 3:] @ v2
        b = M[3:, :3] @ v1 + M[3:, 3:] @ v2
        C = np.zeros((6, 6))
        C[:3, 3:] = -skew(a)
        C[3:, :3] = -skew(a)
        C[3:, 3:] = -skew(b)
        return C

    def D(self, nu: np.ndarray) -> np.ndarray:
        """Damping matrix diag(Dl + Dq |nu|), shape (6, 6)."""
        return np.diag(self.Dl + self.Dq * np.abs(nu))

    def G(self, phi: float, theta: float) -> np.ndarray:
        """Restoring forces g(eta) (Fossen eq. 4.6), shape (6,)."""
        W, B = self.W, self.B
        xg, yg, zg = self.r_g
        xb, yb, zb = self.r_b
        sf, cf = math.sin(phi), math.cos(phi)
        st, ct = math.sin(theta), math.cos(theta)
        return np.array([
            (W - B) * st,
            -(W - B) * ct * sf,
            -(W - B) * ct * cf,
            -(yg * W - yb * B) * ct * cf + (zg * W - zb * B) * ct * sf,
            (zg * W - zb * B) * st + (xg * W - xb * B) * ct * cf,
            -(xg * W - xb * B) * ct * sf - (yg * W - yb * B) * st,
        ])


# --------------------------------------------------------------------------------------------
# the laws


def _rot(phi: float, theta: float, psi: float) -> tuple:
    """J1 (eq. 2) as nested tuples of floats (fast path for the per-tick laws)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return ((cp * ct, cp * st * sf - sp * cf, cp * cf * st + sp * sf),
            (sp * ct, sf * st * sp + cp * cf, st * sp * cf - cp * sf),
            (-st, ct * sf, ct * cf))


def _mul_t(J: tuple, a: float, b: float, c: float) -> tuple[float, float, float]:
    """J^T [a, b, c]."""
    return (J[0][0] * a + J[1][0] * b + J[2][0] * c,
            J[0][1] * a + J[1][1] * b + J[2][1] * c,
            J[0][2] * a + J[1][2] * b + J[2][2] * c)


def kinematic_control(e_x: float, e_z: float, e_psi: float, phi: float, theta: float, psi: float,
                      ydot_d: float, gains: Gains, J: tuple | None = None
                      ) -> tuple[tuple[float, float, float], float]:
    """Desired velocities of the sonar point, paper eq. 7.

    ``[u_d, v_d, w_d]^T = J1^-1(eta2) [-k_x e_x, ydot_d, -k_z e_z]^T``,
    ``r_d = -2 k_psi (c theta / c phi) e_psi``.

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
    gains : Gains
    J : nested tuples or None
        J1(eta2) if already computed (see :func:`_rot`).

    Returns
    -------
    v1_d : tuple of 3 floats
        u_d, v_d, w_d of the sonar point in {B}, m/s.
    r_d : float
        Desired yaw rate, rad/s.
    """
    if J is None:
        J = _rot(phi, theta, psi)  # J1 is a rotation: J1^-1 = J1^T
    v1_d = _mul_t(J, -gains.kx * e_x, ydot_d, -gains.kz * e_z)
    r_d = -2.0 * gains.kpsi * (math.cos(theta) / math.cos(phi)) * e_psi
    return v1_d, r_d


def kinematic_control_rates(e_x: float, e_z: float, phi: float, theta: float, psi: float,
                            ydot_d: float, v1_sonar, r: float,
                            gains: Gains, J: tuple | None = None
                            ) -> tuple[tuple[float, float, float], float]:
    """Time derivative of eq. 7 along the estimated motion (analytic, no differencing).

    ``d/dt v1_d = -S(omega) v1_d + J1^T [-k_x X_I_dot, 0, -k_z z_dot]`` with
    ``[X_I_dot, ., z_dot] = J1 v1_sonar``, ``omega = (0, 0, r)``;
    ``r_d_dot = -2 k_psi r`` (``psi_dot = (c phi / c theta) r`` with q neglected).

    Parameters
    ----------
    e_x, e_z : float
        {I} position and depth errors, m (as in :func:`kinematic_control`).
    phi, theta, psi : float
        rad.
    ydot_d : float
        m/s.
    v1_sonar : array-like, shape (3,)
        Estimated body velocity of the sonar point, m/s.
    r : float
        Estimated yaw rate, rad/s.
    gains : Gains

    Returns
    -------
    v1_d_dot : tuple of 3 floats
        m/s^2.
    r_d_dot : float
        rad/s^2.
    """
    if J is None:
        J = _rot(phi, theta, psi)
    ud, vd, wd = _mul_t(J, -gains.kx * e_x, ydot_d, -gains.kz * e_z)
    us, vs, ws = (float(a) for a in v1_sonar)
    Xdot = J[0][0] * us + J[0][1] * vs + J[0][2] * ws
    zdot = J[2][0] * us + J[2][1] * vs + J[2][2] * ws
    a, b, c = _mul_t(J, -gains.kx * Xdot, 0.0, -gains.kz * zdot)
    # -omega x v1_d with omega = (0, 0, r): -(-r vd, r ud, 0) = (r vd, -r ud, 0)
    return (a + r * vd, b - r * ud, c), -2.0 * gains.kpsi * r


def dynamic_control(nu_d, nu_d_dot, nu, phi: float, theta: float, psi: float,
                    e_x: float, e_z: float, e_psi: float, model: "NominalModel", gains: Gains,
                    lever_arm: tuple[float, float, float] = LEVER_ARM_DEFAULT,
                    J: tuple | None = None) -> np.ndarray:
    """Model-based force/torque law, paper eq. 8 (before saturation), at CO.

    ``[X, Y, Z, N] = M_bar nu_d_dot + (C_bar(nu) + D_bar(nu)) nu_d + G_bar(eta)
    - [k_u e_u, k_v e_v, k_w e_w, k_r e_r] - [J1^T [e_x, 0, e_z]; (c phi / c theta) e_psi]``
    where the bars are the u, v, w, r rows of the nominal model and ``nu_d``, ``nu_d_dot``
    have zero roll/pitch entries. The position-error force acts at the sonar point; moved to
    CO it adds ``l F_y`` to N (module docstring). Written out in scalars for speed; equal to
    the matrix form with :meth:`NominalModel.C`, :meth:`NominalModel.D`, :meth:`NominalModel.G`
    (tested).

    Parameters
    ----------
    nu_d, nu_d_dot : sequence of 4 floats
        Desired u, v, w, r at CO and their derivatives (m/s, rad/s; m/s^2, rad/s^2).
    nu : sequence of 6 floats
        Estimated velocity at CO [u, v, w, p, q, r] (p, q = 0 when not measured).
    phi, theta, psi : float
        rad (psi wall-relative).
    e_x, e_z, e_psi : float
        {I} errors as in :func:`kinematic_control`.
    model : NominalModel
    gains : Gains
    lever_arm : (3,) sonar position from CO, m.
    J : nested tuples or None
        J1(eta2) if already computed.

    Returns
    -------
    tau : ndarray, shape (4,)
        X, Y, Z (N), N (N m), unsaturated.
    """
    ud, vd, wd, rd = nu_d
    M4 = model._M4
    dd = nu_d_dot
    n6 = nu
    Ms0, Ms1 = model._Ms[0], model._Ms[1]
    # a = M11 v1 + M12 v2 (top three rows of the symmetrised M times nu)
    a0 = (Ms0[0] * n6[0] + Ms0[1] * n6[1] + Ms0[2] * n6[2] + Ms0[3] * n6[3] + Ms0[4] * n6[4]
          + Ms0[5] * n6[5])
    a1 = (Ms1[0] * n6[0] + Ms1[1] * n6[1] + Ms1[2] * n6[2] + Ms1[3] * n6[3] + Ms1[4] * n6[4]
          + Ms1[5] * n6[5])
    # C(nu) nu_d, actuated rows, nu_d = (ud, vd, wd, 0, 0, rd):
    #   rows u, v, w: -S(a) (0, 0, rd) = (-a1 rd, a0 rd, 0);  row r: a1 ud - a0 vd
    Cn = (-a1 * rd, a0 * rd, 0.0, a1 * ud - a0 * vd)
    Dl, Dq = model._Dl4, model._Dq4
    n4 = (n6[0], n6[1], n6[2], n6[5])
    nd = (ud, vd, wd, rd)
    G = model._G4(phi, theta)
    k = (gains.ku, gains.kv, gains.kw, gains.kr)
    if J is None:
        J = _rot(phi, theta, psi)
    Fx, Fy, Fz = _mul_t(J, e_x, 0.0, e_z)
    pos = (Fx, Fy, Fz, (math.cos(phi) / math.cos(theta)) * e_psi + float(lever_arm[0]) * Fy)
    out = [0.0, 0.0, 0.0, 0.0]
    for i in range(4):
        Mi = M4[i]
        out[i] = (Mi[0] * dd[0] + Mi[1] * dd[1] + Mi[2] * dd[2] + Mi[3] * dd[3]
                  + Cn[i] + (Dl[i] + Dq[i] * abs(n4[i])) * nd[i] + G[i]
                  - k[i] * (n4[i] - nd[i]) - pos[i])
    return np.array(out)


def dynamic_control_matrix(nu_d, nu_d_dot, nu, phi: float, theta: float, psi: float,
                           e_x: float, e_z: float, e_psi: float, model: "NominalModel",
                           gains: Gains,
                           lever_arm: tuple[float, float, float] = LEVER_ARM_DEFAULT) -> np.ndarray:
    """Eq. 8 in plain matrix form (reference for :func:`dynamic_control`; same arguments)."""
    nu = np.asarray(nu, dtype=float)
    rows = list(ACTUATED)
    nd6 = np.zeros(6)
    nd6[rows] = nu_d
    ndd6 = np.zeros(6)
    ndd6[rows] = nu_d_dot
    ff = (model.M @ ndd6)[rows] + ((model.C(nu) + model.D(nu)) @ nd6)[rows] + model.G(phi, theta)[rows]
    e_nu = nu[rows] - np.asarray(nu_d, dtype=float)
    k = np.array([gains.ku, gains.kv, gains.kw, gains.kr])
    F = J1(phi, theta, psi).T @ np.array([e_x, 0.0, e_z])
    pos = np.array([F[0], F[1], F[2], (math.cos(phi) / math.cos(theta)) * e_psi + lever_arm[0] * F[1]])
    return ff - k * e_nu - pos


def saturate(tau: np.ndarray, tau_max: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Clip X, Y, Z, N to +-tau_max, per DOF.

    Returns
    -------
    tau_sat : ndarray, shape (4,)
    saturated : ndarray of bool, shape (4,)
        True where the command was clipped.
    """
    tau = np.asarray(tau, dtype=float)
    tau_max = np.asarray(tau_max, dtype=float)
    sat = np.abs(tau) > tau_max
    return np.clip(tau, -tau_max, tau_max), sat


# --------------------------------------------------------------------------------------------
# one control tick


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """What one control tick produced.

    tau : (4,) saturated X, Y, Z (N), N (N m); tau_raw : (4,) before saturation
    saturated : (4,) bool; nu_d, nu_d_dot : tuples of 4, desired u, v, w, r at CO and derivatives
    e_x : distance error x - x_d (m, operator sign); e_psi : rad; e_z : m
    e_ydot : along-wall velocity error of the sonar point, m/s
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


class WallFollower:
    """Eq. 7 then eq. 8 then saturation, once per control tick.

    Parameters
    ----------
    model : NominalModel
    gains : Gains
    setpoint : Setpoint
    lever_arm : (3,) sonar position from CO, m (only the x component is used).
    """

    def __init__(self, model: NominalModel, gains: Gains | None = None,
                 setpoint: Setpoint | None = None,
                 lever_arm: tuple[float, float, float] = LEVER_ARM_DEFAULT) -> None:
        self.model = model
        self.gains = gains or Gains()
        self.setpoint = setpoint or Setpoint()
        self.lever_arm = tuple(float(a) for a in lever_arm)

    def step(self, x: float, psi: float, z: float, phi: float, theta: float,
             u: float, v: float, w: float, r: float) -> ControlOutput:
        """One tick from the estimated state.

        Parameters
        ----------
        x : float  distance sonar-wall, m
        psi : float  wall-relative yaw, rad
        z : float  depth of CO, m
        phi, theta : float  rad
        u, v, w, r : float  body velocity at CO (m/s) and yaw rate (rad/s)
        """
        sp, g = self.setpoint, self.gains
        lx = self.lever_arm[0]
        e_x = -(x - sp.x_d)           # {I} coordinate error (X_I = -x)
        e_z = z - sp.z_d
        e_psi = wrap(psi - sp.psi_d)
        J = _rot(phi, theta, psi)
        v1_d_s, r_d = kinematic_control(e_x, e_z, e_psi, phi, theta, psi, sp.ydot_d, g, J)
        v1_s = (u, v + lx * r, w)        # sonar-point velocity (q dropped)
        v1_dd_s, r_dd = kinematic_control_rates(e_x, e_z, phi, theta, psi, sp.ydot_d, v1_s, r, g, J)
        nu_d = (v1_d_s[0], v1_d_s[1] - lx * r_d, v1_d_s[2], r_d)
        nu_d_dot = (v1_dd_s[0], v1_dd_s[1] - lx * r_dd, v1_dd_s[2], r_dd)
        tau_raw = dynamic_control(nu_d, nu_d_dot, (u, v, w, 0.0, 0.0, r), phi, theta, psi,
                                  e_x, e_z, e_psi, self.model, g, self.lever_arm, J)
        tm = self.model._tmax
        tau = [0.0, 0.0, 0.0, 0.0]
        sat = [False, False, False, False]
        for i in range(4):
            t_i = float(tau_raw[i])
            if t_i > tm[i]:
                t_i, sat[i] = tm[i], True
            elif t_i < -tm[i]:
                t_i, sat[i] = -tm[i], True
            tau[i] = t_i
        ydot = J[1][0] * v1_s[0] + J[1][1] * v1_s[1] + J[1][2] * v1_s[2]
        return ControlOutput(np.array(tau), tau_raw, np.array(sat), nu_d, nu_d_dot,
                             float(x - sp.x_d), e_psi, e_z, ydot - sp.ydot_d)
