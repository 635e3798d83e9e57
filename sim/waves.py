"""Linear (Airy) waves with depth decay: regular waves and a JONSWAP sea (docs/VEHICLE.md §5).

Conventions: NED, z measured *down* from the mean free surface, water depth ``h`` (m). Each
component i has amplitude a_i (m), angular frequency omega_i (rad/s), wavenumber k_i (rad/m)
from the finite-depth dispersion relation, propagation direction beta_i (rad, clockwise from
north, the direction the wave travels *towards*) and phase phi_i (rad). With
x_h = x cos beta + y sin beta the phase is chi = k x_h - omega t + phi, and

    zeta   = a cos chi
    u_h    =  a omega  ch(z) cos chi          w_down = -a omega  sh(z) sin chi
    du_h/dt = a omega^2 ch(z) sin chi         dw/dt  =  a omega^2 sh(z) cos chi

with ch(z) = cosh(k(h - z)) / sinh(kh) and sh(z) = sinh(k(h - z)) / sinh(kh) (both -> e^(-kz)
in deep water). Above the mean surface (z < 0) the kinematics are taken at z = 0.

The kinematics of any field reduce to a component table (:class:`WaveComponents`), whose
``table()`` array is what the numba right-hand side of :mod:`sim.dynamics` consumes through
:func:`wave_kinematics_nb`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

G = 9.81
#: Default water depth, m (the default tank of :class:`sim.world.World`).
DEFAULT_DEPTH_M = 4.0
#: Above this k*h the deep-water form e^(-kz) is used (cosh/sinh would overflow).
_DEEP_KH = 20.0

# columns of the component table
A, OMEGA, K, COSB, SINB, PHASE = range(6)
N_COLS = 6


def wavenumber(omega: float | np.ndarray, depth_m: float, g: float = G) -> np.ndarray:
    """Solve the dispersion relation omega^2 = g k tanh(k h) for k by Newton's method.

    Parameters
    ----------
    omega : float or ndarray, shape (n,)
        Angular frequency, rad/s (> 0).
    depth_m : float
        Water depth h, m (> 0; ``inf`` for deep water).
    g : float
        Gravity, m/s^2.

    Returns
    -------
    ndarray, shape (n,)
        Wavenumber k, rad/m, to machine precision.
    """
    w = np.atleast_1d(np.asarray(omega, dtype=float))
    if np.any(w <= 0) or not np.all(np.isfinite(w)):
        raise ValueError(f"omega must be positive and finite, got {omega!r}")
    if not depth_m > 0:
        raise ValueError(f"depth_m must be > 0, got {depth_m!r}")
    k = w * w / g  # deep-water start k0 = omega^2 / g
    if math.isinf(depth_m):
        return k
    h = depth_m
    k = np.maximum(k, w / math.sqrt(g * h))  # above the root for shallow water too
    for _ in range(60):
        th = np.tanh(k * h)
        f = g * k * th - w * w
        df = g * th + g * k * h * (1.0 - th * th)
        dk = f / df
        k = k - dk
        if np.all(np.abs(dk) <= 1e-14 * k):
            break
    return k


@njit(cache=True)
def wave_depth_factors_nb(k, h, zz):
    """One component's depth factors at depth ``zz`` (m, >= 0) in water ``h`` deep (m), wave
    number ``k`` (rad/m): ch(z) = cosh(k(h - z)) / sinh(kh) and sh(z) = sinh(k(h - z)) /
    sinh(kh) (module docstring), both e^(-kz) in deep water (numba)."""
    kh = k * h
    if kh > _DEEP_KH:
        fc = math.exp(-k * zz)
        return fc, fc
    s = math.sinh(kh)
    return math.cosh(k * (h - zz)) / s, math.sinh(k * (h - zz)) / s


@njit(cache=True)
def wave_component_nb(t, x, y, vx, vy, vz, W, i, fc, fs, u, a, ac):
    """Component ``i`` of the table ``W`` at a moving point, its depth factors ``fc``, ``fs``
    (:func:`wave_depth_factors_nb`) given: its velocity, local acceleration and convective
    term added to ``u``, ``a``, ``ac`` (NED, (3,) each; module docstring's formulas, numba).
    The parameters are :func:`wave_kinematics_moving_nb`'s."""
    amp = W[i, 0]
    om = W[i, 1]
    k = W[i, 2]
    cb = W[i, 3]
    sb = W[i, 4]
    chi = k * (x * cb + y * sb) - om * t + W[i, 5]
    c = math.cos(chi)
    sn = math.sin(chi)
    aw = amp * om
    uh = aw * fc * c
    ah = aw * om * fc * sn
    u[0] += uh * cb
    u[1] += uh * sb
    u[2] += -aw * fs * sn
    a[0] += ah * cb
    a[1] += ah * sb
    a[2] += aw * om * fs * c
    # gradients: d/dx_h and d/dz of u_h and w (dfc/dz = -k fs, dfs/dz = -k fc)
    vh = vx * cb + vy * sb
    duh = vh * (-aw * k * fc * sn) + vz * (-aw * k * fs * c)
    dw = vh * (-aw * k * fs * c) + vz * (aw * k * fc * sn)
    ac[0] += duh * cb
    ac[1] += duh * sb
    ac[2] += dw


@njit(cache=True)
def wave_kinematics_moving_nb(t, x, y, z, vx, vy, vz, W, h, u, a, ac):
    """Airy velocity, acceleration and convective term at a moving point (numba).

    Parameters
    ----------
    t : float
        Time, s.
    x, y, z : float
        NED position of the evaluation point, m (z down; clamped to >= 0).
    vx, vy, vz : float
        Velocity of the evaluation point, NED, m/s.
    W : ndarray, shape (n, 6)
        Component table, columns amp, omega, k, cos(beta), sin(beta), phase.
    h : float
        Water depth, m.
    u, a, ac : ndarray, shape (3,)
        Output, overwritten: fluid velocity u_w (m/s), local acceleration du_w/dt (m/s^2) and
        convective term (v . grad) u_w (m/s^2), all NED. d/dt u_w(p(t), t) = a + ac.
    """
    for i in range(3):
        u[i] = 0.0
        a[i] = 0.0
        ac[i] = 0.0
    zz = z if z > 0.0 else 0.0
    for i in range(W.shape[0]):
        fc, fs = wave_depth_factors_nb(W[i, 2], h, zz)
        wave_component_nb(t, x, y, vx, vy, vz, W, i, fc, fs, u, a, ac)


@njit(cache=True)
def numpy_sum_nb(a):  # pragma: no cover - compiled
    """``np.sum(a)`` of a 1-D float64 array to the last bit: numpy's ``add.reduce`` starts
    from its identity 0.0 and adds the pairwise sum of the items (numpy's
    ``pairwise_sum``: a block of up to 128 items as :func:`_block_sum_nb`; a longer run
    split in two halves, the first a multiple of 8, each summed so and the two added),
    the halving walked here with a stack (numba's cache does not take a recursive
    function)."""
    n = a.shape[0]
    if n <= 128:
        return 0.0 + _block_sum_nb(a, 0, n)
    lo_s = np.empty(64, np.int64)         # the runs to sum: start, length, stage (0: neither
    n_s = np.empty(64, np.int64)          # half summed yet, 1: the first, 2: both)
    st_s = np.empty(64, np.int64)
    vals = np.empty(64)                   # the sums of the halves done, in order
    sp, vp = 1, 0
    lo_s[0], n_s[0], st_s[0] = 0, n, 0
    while sp:
        lo, m, stage = lo_s[sp - 1], n_s[sp - 1], st_s[sp - 1]
        if m <= 128:
            sp -= 1
            vals[vp] = _block_sum_nb(a, lo, m)
            vp += 1
            continue
        m2 = m // 2
        m2 -= m2 % 8
        if stage == 0:
            st_s[sp - 1] = 1
            lo_s[sp], n_s[sp], st_s[sp] = lo, m2, 0
            sp += 1
        elif stage == 1:
            st_s[sp - 1] = 2
            lo_s[sp], n_s[sp], st_s[sp] = lo + m2, m - m2, 0
            sp += 1
        else:
            sp -= 1
            vp -= 1
            vals[vp - 1] = vals[vp - 1] + vals[vp]
    return 0.0 + vals[0]


@njit(cache=True)
def _block_sum_nb(a, lo, n):  # pragma: no cover - compiled
    """numpy's pairwise sum of a block ``a[lo:lo + n]``, n <= 128: below 8 items one after
    the other from 0.0; else eight running sums a stride of 8 apart, added ((r0 + r1) +
    (r2 + r3)) + ((r4 + r5) + (r6 + r7)), then the rest one by one."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - n % 8:
        j = lo + i
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True)
def wave_pressure_head_nb(t, x, y, z, W, h):  # pragma: no cover - compiled
    """Linear-wave dynamic pressure / (rho g) at a point (NED x, y m, depth z m) at time t s,
    m (Airy, finite depth ``h`` m), of the components ``W`` (:meth:`WaveComponents.table`):
    ``sum a cosh(k (h - z)) / cosh(k h) cos(chi)``, chi = k (x cos beta + y sin beta) +
    phase - omega t, the depth taken as 0 above the surface, the cosh ratio written
    overflow-free, (exp(-k z) + exp(-k (2 h - z))) / (1 + exp(-2 k h)). The depth port's
    reading under waves (:class:`sim.sensors.SensorConfig` ``depth_wave_pressure``), each
    component's term as numpy's element-wise ufuncs give it and their sum as ``np.sum``
    (:func:`numpy_sum_nb`)."""
    n = W.shape[0]
    if n == 0:
        return 0.0
    zz = 0.0 if 0.0 > z else z             # (Python's max(z, 0.0), NaN kept)
    terms = np.empty(n)
    for i in range(n):
        k = W[i, K]
        xh = x * W[i, COSB] + y * W[i, SINB]
        chi = k * xh + W[i, PHASE] - W[i, OMEGA] * t
        f = (math.exp(-k * zz) + math.exp(-k * (2.0 * h - zz))) / (1.0 + math.exp(-2.0 * k * h))
        terms[i] = W[i, A] * f * math.cos(chi)
    return numpy_sum_nb(terms)


@njit(cache=True)
def wave_kinematics_nb(t, x, y, z, W, h, u, a):
    """Airy velocity ``u`` (m/s) and local acceleration ``a`` (m/s^2), NED, at a fixed point.

    See :func:`wave_kinematics_moving_nb` for the parameters.
    """
    ac = np.empty(3)
    wave_kinematics_moving_nb(t, x, y, z, 0.0, 0.0, 0.0, W, h, u, a, ac)


@dataclass(frozen=True, eq=False)
class WaveComponents:
    """A realised wave field: a sum of linear components.

    Attributes
    ----------
    amp, omega, k, beta, phase : ndarray, shape (n,)
        Amplitude m, angular frequency rad/s, wavenumber rad/m, direction rad (clockwise from
        north, travelling towards), phase rad.
    depth_m : float
        Water depth, m.
    """

    amp: np.ndarray
    omega: np.ndarray
    k: np.ndarray
    beta: np.ndarray
    phase: np.ndarray
    depth_m: float = DEFAULT_DEPTH_M
    _table: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        n = len(self.amp)
        for name in ("omega", "k", "beta", "phase"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"WaveComponents.{name}: length {len(getattr(self, name))} != {n}")
        tab = np.empty((n, N_COLS))
        tab[:, A] = self.amp
        tab[:, OMEGA] = self.omega
        tab[:, K] = self.k
        tab[:, COSB] = np.cos(self.beta)
        tab[:, SINB] = np.sin(self.beta)
        tab[:, PHASE] = self.phase
        object.__setattr__(self, "_table", np.ascontiguousarray(tab))

    @staticmethod
    def calm(depth_m: float = DEFAULT_DEPTH_M) -> "WaveComponents":
        e = np.zeros(0)
        return WaveComponents(e, e, e, e, e, depth_m)

    def table(self) -> np.ndarray:
        """Component table for :func:`wave_kinematics_nb`, shape (n, 6), C-contiguous."""
        return self._table

    def realise(self, rng: np.random.Generator | None = None) -> "WaveComponents":
        """Already realised: returns itself."""
        return self

    def kinematics(self, t: float, x: float, y: float, z: float) -> tuple[np.ndarray, np.ndarray]:
        """Fluid velocity and acceleration at (x, y, z) NED, time t.

        Returns
        -------
        u_w : ndarray, shape (3,)
            Velocity, NED, m/s.
        a_w : ndarray, shape (3,)
            Acceleration (local, d/dt at a fixed point), NED, m/s^2.
        """
        u = np.zeros(3)
        a = np.zeros(3)
        wave_kinematics_nb(float(t), float(x), float(y), float(z), self._table,
                           float(self.depth_m), u, a)
        return u, a

    def elevation(self, t: float | np.ndarray, x: float = 0.0, y: float = 0.0) -> np.ndarray | float:
        """Free-surface elevation zeta (m, positive *up*) at (x, y); t scalar or shape (m,)."""
        tt = np.asarray(t, dtype=float)
        xh = x * np.cos(self.beta) + y * np.sin(self.beta)
        chi = self.k * xh + self.phase - np.multiply.outer(tt, self.omega)
        z = np.sum(self.amp * np.cos(chi), axis=-1)
        return float(z) if np.ndim(z) == 0 else z

    def averaged_over(self, length_m: float) -> "WaveComponents":
        """Components scaled by sin(kL/2) / (kL/2): the kinematics averaged over a hull of
        length L (docs/VEHICLE.md §5 limits: matters when lambda / L < 5; 0.94 at lambda = 5 L).
        Applied to every component, whatever the heading (a conservative simplification)."""
        if not (isinstance(length_m, (int, float)) and math.isfinite(length_m) and length_m > 0):
            raise ValueError(f"length_m: {length_m!r} must be a positive number of metres")
        x = 0.5 * self.k * float(length_m)
        f = np.where(x > 0, np.sin(x) / np.where(x > 0, x, 1.0), 1.0)
        return WaveComponents(self.amp * f, self.omega, self.k, self.beta, self.phase, self.depth_m)

    @property
    def significant_height_m(self) -> float:
        """4 sqrt(m0) of the realised components, m0 = sum a_i^2 / 2."""
        return float(4.0 * math.sqrt(0.5 * float(np.sum(self.amp ** 2))))


def _check_pos(name: str, v: float) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        raise ValueError(f"{name}: {v!r} must be a positive number")
    return float(v)


@dataclass(frozen=True)
class RegularWave:
    """A regular (monochromatic) Airy wave.

    Parameters
    ----------
    height_m : float
        Wave height H = 2a, m.
    period_s : float
        Period T, s.
    direction_deg : float
        Direction the wave travels towards, degrees clockwise from north.
    depth_m : float
        Water depth h, m.
    phase_rad : float
        Phase phi, rad.
    """

    height_m: float
    period_s: float
    direction_deg: float = 0.0
    depth_m: float = DEFAULT_DEPTH_M
    phase_rad: float = 0.0

    def __post_init__(self):
        _check_pos("height_m", self.height_m)
        _check_pos("period_s", self.period_s)
        _check_pos("depth_m", self.depth_m)
        om = 2.0 * math.pi / self.period_s
        k = float(wavenumber(om, self.depth_m)[0])
        if self.height_m * k / (2.0 * math.pi) > 0.14:
            raise ValueError(f"RegularWave: steepness H/lambda = {self.height_m * k / (2 * math.pi):.3f}"
                             " exceeds the breaking limit 0.14")
        comps = WaveComponents(np.array([self.height_m / 2.0]), np.array([om]), np.array([k]),
                               np.array([math.radians(self.direction_deg)]),
                               np.array([float(self.phase_rad)]), float(self.depth_m))
        object.__setattr__(self, "_comps", comps)

    @property
    def wavelength_m(self) -> float:
        return float(2.0 * math.pi / self._comps.k[0])

    def realise(self, rng: np.random.Generator | None = None) -> WaveComponents:
        """The component table (a regular wave draws nothing from ``rng``)."""
        return self._comps

    def kinematics(self, t, x, y, z):
        """See :meth:`WaveComponents.kinematics`."""
        return self._comps.kinematics(t, x, y, z)

    def elevation(self, t, x=0.0, y=0.0):
        """See :meth:`WaveComponents.elevation`."""
        return self._comps.elevation(t, x, y)


def jonswap_spectrum(omega: np.ndarray, hs_m: float, tp_s: float, gamma: float = 3.3,
                     g: float = G) -> np.ndarray:
    """JONSWAP spectral density S(omega), m^2 s/rad (DNV-RP-C205 §3.5.5; MSS waveSpectrum).

    S = A_gamma alpha g^2 omega^-5 exp(-1.25 (omega_0/omega)^4) gamma^exp(-(omega-omega_0)^2 /
    (2 sigma^2 omega_0^2)), alpha = (5/16) Hs^2 omega_0^4 / g^2, sigma = 0.07 / 0.09.

    The usual normaliser A_gamma = 1 - 0.287 ln(gamma) is approximate (4 sqrt(m0) is 0.12 %
    high at gamma = 3.3 and 0.9 % low at gamma = 7); here A_gamma is computed by quadrature so
    that m0 = Hs^2 / 16 holds to < 1e-6.

    Parameters
    ----------
    omega : ndarray, shape (n,)
        Angular frequencies, rad/s (> 0).
    hs_m, tp_s, gamma : float
        Significant height m, peak period s, peak enhancement (>= 1).
    """
    w = np.asarray(omega, dtype=float)
    w0 = 2.0 * math.pi / tp_s

    def shape(x):
        s = np.where(x <= w0, 0.07, 0.09)
        return (x ** -5.0) * np.exp(-1.25 * (w0 / x) ** 4) * gamma ** np.exp(-(x - w0) ** 2 / (2 * s * s * w0 * w0))

    # normaliser: integral of shape over (0, inf); below 0.3 w0 the integrand is < e^-150,
    # above 40 w0 it is x^-5 to 1e-9, whose tail is 1 / (4 x^4).
    grid = np.linspace(0.3 * w0, 40.0 * w0, 400_001)
    f = shape(grid)
    m_shape = float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(grid))) + 1.0 / (4.0 * grid[-1] ** 4)
    return (hs_m ** 2 / 16.0) / m_shape * shape(w)


@dataclass(frozen=True)
class JonswapSea:
    """A long-crested irregular sea from a JONSWAP spectrum.

    Components: ``n_components`` equal bins over [f_lo, f_hi] * omega_0, one jittered frequency
    per bin (uniform within the bin), a_i = sqrt(2 S(omega_i) d_omega), uniform random phases.
    Draw order from the generator: jitter (n), then phases (n).

    Parameters
    ----------
    hs_m, tp_s, gamma : float
        Significant height m, peak period s, peak enhancement factor.
    direction_deg : float
        Direction of travel, degrees clockwise from north.
    n_components : int
        100-200 recommended.
    depth_m : float
        Water depth, m.
    seed : int or None
        If set, the sea has fixed phases (its own generator). If None the phases come from the
        generator the caller passes to :meth:`realise` (the simulator's wave-phase stream).
    band : tuple of float
        Frequency band as multiples of omega_0.
    """

    hs_m: float
    tp_s: float
    gamma: float = 3.3
    direction_deg: float = 0.0
    n_components: int = 150
    depth_m: float = DEFAULT_DEPTH_M
    seed: int | None = None
    band: tuple[float, float] = (0.5, 3.0)

    def __post_init__(self):
        _check_pos("hs_m", self.hs_m)
        _check_pos("tp_s", self.tp_s)
        _check_pos("depth_m", self.depth_m)
        if not (isinstance(self.gamma, (int, float)) and 1.0 <= self.gamma <= 10.0):
            raise ValueError(f"gamma: {self.gamma!r} must be in [1, 10]")
        if not (isinstance(self.n_components, int) and 1 <= self.n_components <= 2000):
            raise ValueError(f"n_components: {self.n_components!r} must be an int in [1, 2000]")
        lo, hi = self.band
        if not 0 < lo < hi:
            raise ValueError(f"band: {self.band!r} must be 0 < lo < hi")

    def realise(self, rng: np.random.Generator | None = None) -> WaveComponents:
        """Draw a realisation.

        Parameters
        ----------
        rng : numpy Generator or None
            Used when ``seed`` is None (required then); ignored when ``seed`` is set.
        """
        if self.seed is not None:
            rng = np.random.default_rng(self.seed)
        elif rng is None:
            raise ValueError("JonswapSea(seed=None) needs a Generator to draw its phases")
        n = self.n_components
        w0 = 2.0 * math.pi / self.tp_s
        lo, hi = self.band[0] * w0, self.band[1] * w0
        dw = (hi - lo) / n
        jitter = rng.random(n)
        phases = rng.random(n) * 2.0 * math.pi
        om = lo + (np.arange(n) + jitter) * dw
        amp = np.sqrt(2.0 * jonswap_spectrum(om, self.hs_m, self.tp_s, self.gamma) * dw)
        k = wavenumber(om, self.depth_m)
        beta = np.full(n, math.radians(self.direction_deg))
        return WaveComponents(amp, om, k, beta, phases, float(self.depth_m))

    def _fixed(self) -> WaveComponents:
        if self.seed is None:
            raise ValueError("JonswapSea(seed=None) has no fixed phases; use realise(rng)")
        return self.realise()

    def kinematics(self, t, x, y, z):
        """See :meth:`WaveComponents.kinematics` (needs ``seed``)."""
        return self._fixed().kinematics(t, x, y, z)

    def elevation(self, t, x=0.0, y=0.0):
        """See :meth:`WaveComponents.elevation` (needs ``seed``)."""
        return self._fixed().elevation(t, x, y)


def reflect(comps: WaveComponents, wall_point, wall_normal_deg: float,
            coefficient: float) -> WaveComponents:
    """Add the reflection of every component from a vertical wall (docs/VEHICLE.md §5 option).

    Each component of direction d gets a partner of amplitude R a, direction d - 2 (d.n) n and
    phase chosen so that the two are in phase on the wall plane n.x = n.p0: at R = 1 the
    elevation has an antinode and the wall-normal velocity a node at the wall (for normal
    incidence the horizontal velocity goes as |sin(k d)|, d the distance to the wall).

    Parameters
    ----------
    comps : WaveComponents
        Incident field.
    wall_point : array-like, shape (2,)
        A point on the wall face, NED (x, y), m.
    wall_normal_deg : float
        Wall normal into the wall, degrees clockwise from north (as :class:`sim.world.Wall`).
    coefficient : float
        Reflection coefficient R in [0, 1].

    Returns
    -------
    WaveComponents
        2n components (incident, then reflected); components already travelling away from
        the wall (d.n <= 0) are not reflected.
    """
    R = float(coefficient)
    if not 0.0 <= R <= 1.0:
        raise ValueError(f"reflection coefficient: {coefficient!r} must be in [0, 1]")
    a = math.radians(wall_normal_deg)
    n = np.array([math.cos(a), math.sin(a)])
    c = float(n @ np.asarray(wall_point, dtype=float)[:2])
    d = np.column_stack([np.cos(comps.beta), np.sin(comps.beta)])
    dn = d @ n
    towards = dn > 0
    dr = d - 2.0 * dn[:, None] * n[None, :]
    beta_r = np.arctan2(dr[:, 1], dr[:, 0])
    phase_r = comps.phase + 2.0 * comps.k * dn * c
    amp_r = np.where(towards, R * comps.amp, 0.0)
    keep = amp_r > 0
    return WaveComponents(np.concatenate([comps.amp, amp_r[keep]]),
                          np.concatenate([comps.omega, comps.omega[keep]]),
                          np.concatenate([comps.k, comps.k[keep]]),
                          np.concatenate([comps.beta, beta_r[keep]]),
                          np.concatenate([comps.phase, phase_r[keep]]), comps.depth_m)


@dataclass(frozen=True)
class ReflectedSea:
    """A wave field plus its reflection from one wall (use as ``World.waves``).

    Parameters
    ----------
    incident : RegularWave or JonswapSea
    wall : sim.world.Wall
        The reflecting wall (its point and normal).
    coefficient : float
        Reflection coefficient R in [0, 1].
    """

    incident: object
    wall: object
    coefficient: float = 1.0

    def __post_init__(self):
        if not 0.0 <= float(self.coefficient) <= 1.0:
            raise ValueError(f"coefficient: {self.coefficient!r} must be in [0, 1]")

    def realise(self, rng: np.random.Generator | None = None) -> WaveComponents:
        return reflect(self.incident.realise(rng), self.wall.point, self.wall.normal_deg,
                       self.coefficient)

    def kinematics(self, t, x, y, z):
        """See :meth:`WaveComponents.kinematics` (incident field must have fixed phases)."""
        return self.realise().kinematics(t, x, y, z)

    def elevation(self, t, x=0.0, y=0.0):
        """See :meth:`WaveComponents.elevation`."""
        return self.realise().elevation(t, x, y)


def medium(direction_deg: float = 0.0, depth_m: float = DEFAULT_DEPTH_M) -> RegularWave:
    """The "medium waves" preset: regular, H = 0.15 m, T = 1.5 s (docs/VEHICLE.md §5)."""
    return RegularWave(0.15, 1.5, direction_deg, depth_m)


def medium_jonswap(direction_deg: float = 0.0, depth_m: float = DEFAULT_DEPTH_M,
                   seed: int | None = None) -> JonswapSea:
    """Irregular counterpart of the preset: JONSWAP Hs 0.15 m, Tp 1.5 s, gamma 3.3."""
    return JonswapSea(0.15, 1.5, 3.3, direction_deg, 150, depth_m, seed)


PRESETS = {"medium": medium, "medium-jonswap": medium_jonswap}


def preset(name: str, **kw) -> RegularWave | JonswapSea:
    """A wave preset by name ("medium", "medium-jonswap")."""
    if name not in PRESETS:
        raise ValueError(f"unknown wave preset {name!r}; known: {', '.join(PRESETS)}")
    return PRESETS[name](**kw)
