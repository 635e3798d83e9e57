"""Navigation-sensor models of the simulated vehicle: DVL, fibre-optic gyro, AHRS, depth.

All rates and noise figures live in :class:`SensorConfig`. Defaults (SI; degrees only in
this table's comments):

=============  ========  =====================================================================
sensor         rate      model (defaults)
=============  ========  =====================================================================
DVL            5 Hz      Teledyne RDI Explorer-like bottom track: body velocity of the *DVL
                         mounting point* (default at CO) over the ground, white noise
                         sigma 3 mm/s per axis; altitude = floor depth - DVL depth, sigma 1 cm.
                         Bottom lock lost (``valid=False``, u, v, w and altitude NaN) when
                         the altitude is outside 0.5-80 m (approximate Explorer figures, check
                         the unit) or with probability ``dvl_dropout`` per ping (default 0).
gyro           100 Hz    KVH DSP-3000-like yaw rate (body z, clockwise positive): white noise
                         1.94e-4 rad/s per sample (angle random walk 0.0667 deg/sqrt(h) at
                         100 Hz) on the rate averaged since the previous output (R mode),
                         constant turn-on bias (mean ``gyro_bias`` 0, spread 1 deg/h
                         = 4.85e-6 rad/s) plus a slow random walk 1e-7 rad/s/sqrt(s) (~1 deg/h
                         after an hour); optional Earth rate about body z (latitude 0: none;
                         -Omega sin(lat) when level, -6.0e-5 rad/s at 55.9 N).
attitude       20 Hz     AHRS roll/pitch/yaw: white noise 0.1 deg roll and pitch, 0.5 deg yaw.
depth          10 Hz     Keller Series 33X-like: depth of the sensor (default at CO), white
                         noise 2 mm; optionally the wave dynamic pressure (off by default).
=============  ========  =====================================================================

Timing: the suite is given the true state of every physics tick (the simulator's call, once
a step, :meth:`SensorSuite.sample_ticks`, compiled: :func:`sensor_ticks_nb`; each sensor's
reading is its one compiled function, ``dvl_reading_nb`` etc.). Each sensor fires at
the integer-millisecond multiples of its period (``1000 / rate`` must be a whole number of
ms), so there is no drift. When the physics step is longer than a sensor's period (a 100 Hz
gyro on a 20 ms step), the samples in between are sub-stepped: the state is interpolated
linearly between the previous tick and this one. Every sample is stamped with its
measurement time. A rate of 0 switches a sensor off.

Randomness: four child generators are spawned from the one given, in the fixed order DVL,
gyro, attitude, depth, and every sample draws the same fixed-size arrays (DVL: 4 normals and
1 uniform; gyro: 2 normals, plus 1 at start for the turn-on bias; attitude: 3; depth: 1,
drawn in blocks of 256 samples), whether or not it is valid, so the streams stay aligned.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from numba import njit

from core.fossen import J1_rows_nb, wrap
from core.messages import DepthSample, Sample, slot_maker
from core.sample_rows import ROW_COLUMNS, samples_of_rows
from core.validate import ParameterError, bounded, flag, number, vector
from sim.dynamics import wrap_nb
from sim.waves import wave_pressure_head_nb
from sim.world import World

#: the depth sample's maker, every field positional, in about half the dataclass's ``__init__``
#: (:func:`core.messages.slot_maker`; the rows' samples: core.sample_rows.samples_of_rows)
_depth_sample = slot_maker(DepthSample)

__all__ = ["EARTH_RATE", "SensorConfig", "SensorSuite"]

EARTH_RATE = 7.2921159e-5  # rad/s, sidereal

#: Largest offset of a sensor from CO along each body axis, m.
MOUNT_MAX_M = 5.0
#: Bounds of the number fields of :class:`SensorConfig`: (lo, hi, unit), closed; a rate of 0
#: turns its sensor off, and dvl_max_altitude must exceed dvl_min_altitude as well.
_BOUNDS: dict[str, tuple[float, float, str]] = {
    "dvl_rate_hz": (0.0, 1000.0, "Hz"),
    "dvl_sigma": (0.0, 1.0, "m/s"),
    "dvl_altitude_sigma": (0.0, 10.0, "m"),
    "dvl_min_altitude": (0.0, 1000.0, "m"),
    "dvl_max_altitude": (0.0, 1000.0, "m"),
    "dvl_dropout": (0.0, 1.0, ""),
    "gyro_rate_hz": (0.0, 1000.0, "Hz"),
    "gyro_sigma": (0.0, 1.0, "rad/s"),
    "gyro_bias": (-1.0, 1.0, "rad/s"),
    "gyro_bias_sd": (0.0, 1.0, "rad/s"),
    "gyro_bias_walk": (0.0, 1.0, "rad/s/sqrt(s)"),
    "latitude_deg": (-90.0, 90.0, "deg"),
    "attitude_rate_hz": (0.0, 1000.0, "Hz"),
    "attitude_sigma_rp": (0.0, 1.0, "rad"),
    "attitude_sigma_yaw": (0.0, math.pi, "rad"),
    "depth_rate_hz": (0.0, 1000.0, "Hz"),
    "depth_sigma": (0.0, 10.0, "m"),
}


@dataclass(frozen=True, slots=True)
class SensorConfig:
    """Rates and noise of every navigation sensor (see the module table for the sources).

    Attributes
    ----------
    dvl_rate_hz : float
        DVL ping rate, Hz (5; 0 = off).
    dvl_sigma : float
        White noise on each velocity component, m/s (0.003).
    dvl_altitude_sigma : float
        White noise on the altitude, m (0.01).
    dvl_min_altitude, dvl_max_altitude : float
        Bottom-track altitude window, m (0.5, 80); outside it bottom lock is lost.
    dvl_dropout : float
        Probability per ping of losing bottom lock anyway, [0, 1] (0).
    dvl_mount : tuple[float, float, float]
        DVL position in the body frame from CO, m ((0, 0, 0)). The DVL measures the
        velocity of this point: v + omega x r_mount.
    gyro_rate_hz : float
        Gyro output rate, Hz (100; 0 = off).
    gyro_sigma : float
        White noise per sample, rad/s (1.94e-4).
    gyro_bias : float
        Mean turn-on bias, rad/s (0).
    gyro_bias_sd : float
        Spread of the turn-on bias between runs, rad/s (4.85e-6 = 1 deg/h).
    gyro_bias_walk : float
        Bias random walk, rad/s per sqrt(s) (1e-7).
    latitude_deg : float
        Site latitude for the Earth-rate term, degrees (0: none).
    attitude_rate_hz : float
        AHRS output rate, Hz (20; 0 = off).
    attitude_sigma_rp : float
        Roll and pitch white noise, rad (1.745e-3 = 0.1 deg).
    attitude_sigma_yaw : float
        Yaw white noise, rad (8.73e-3 = 0.5 deg).
    depth_rate_hz : float
        Depth output rate, Hz (10; 0 = off).
    depth_sigma : float
        Depth white noise, m (0.002).
    depth_mount : tuple[float, float, float]
        Pressure port position in the body frame from CO, m ((0, 0, 0)).
    depth_wave_pressure : bool
        Add the linear-wave dynamic pressure under the world's waves to the reading,
        ``sum a cosh(k (h - z)) / cosh(k h) cos(chi)`` in metres of water (False). Needs a
        deterministic field (RegularWave, seeded JonswapSea or realised WaveComponents).
    """

    dvl_rate_hz: float = 5.0
    dvl_sigma: float = 0.003
    dvl_altitude_sigma: float = 0.01
    dvl_min_altitude: float = 0.5
    dvl_max_altitude: float = 80.0
    dvl_dropout: float = 0.0
    dvl_mount: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_rate_hz: float = 100.0
    gyro_sigma: float = 1.94e-4
    gyro_bias: float = 0.0
    gyro_bias_sd: float = 4.85e-6
    gyro_bias_walk: float = 1e-7
    latitude_deg: float = 0.0
    attitude_rate_hz: float = 20.0
    attitude_sigma_rp: float = 1.745e-3
    attitude_sigma_yaw: float = 8.73e-3
    depth_rate_hz: float = 10.0
    depth_sigma: float = 0.002
    depth_mount: tuple[float, float, float] = (0.0, 0.0, 0.0)
    depth_wave_pressure: bool = False

    def __post_init__(self) -> None:
        def key(name: str) -> str:
            return f"SensorConfig.{name}"

        for f in fields(self):
            v = getattr(self, f.name)
            if f.name.endswith("_mount"):
                vec = vector(key(f.name), v, 3)
                object.__setattr__(self, f.name, tuple(
                    bounded(f"{key(f.name)}[{i}]", x, -MOUNT_MAX_M, MOUNT_MAX_M, unit="m")
                    for i, x in enumerate(vec)))
            elif f.name == "depth_wave_pressure":
                flag(key(f.name), v)
            else:
                lo, hi, unit = _BOUNDS[f.name]
                v = bounded(key(f.name), v, lo, hi, unit=unit)
                object.__setattr__(self, f.name, v)
                if f.name.endswith("_rate_hz") and v > 0.0:
                    period = 1000.0 / v
                    if abs(period - round(period)) > 1e-9:
                        raise ParameterError(
                            f"{key(f.name)}: {v:g} Hz gives a period of {period:.4g} ms; it must "
                            f"be a whole number of ms (e.g. 5, 10, 20, 50, 100 Hz)")
        bounded(key("dvl_max_altitude"), self.dvl_max_altitude, self.dvl_min_altitude,
                _BOUNDS["dvl_max_altitude"][1], lo_open=True, unit="m")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "SensorConfig":
        """Build from a plain mapping (scenario TOML table); unknown keys are an error."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ParameterError(f"SensorConfig.{unknown[0]}: unknown key (known: {', '.join(sorted(known))})")
        return cls(**d)


#: rows of noise drawn at once from a sensor's generator
_BLOCK = 256
#: the sensors in their fixed order: their child streams, their place among a tick's samples
SENSORS = ("dvl", "gyro", "attitude", "depth")
#: each sensor's noise row: standard normals, then U(0, 1) (DVL: u, v, w, altitude; dropout)
_NOISE = ((4, 1), (2, 0), (3, 0), (1, 0))

# The layout of the suite's float state and parameters ``st`` (:func:`sensor_ticks_nb`):
# the DVL's altitude window, dropout, noise, mount (and whether at CO); the gyro's noise, its
# bias walk per sample, Earth rate (whether any, north and down parts), its bias and the
# previous sample's true rate (whether any); the attitude's noise; the depth's noise and
# mount (whether at CO); the world's floor depth and whether the depth's rows are left for
# the waves' dynamic head; the previous tick (whether any, its time ms, its 12 state floats)
(_DVL_MIN, _DVL_MAX, _DVL_DROP, _DVL_SD, _DVL_ALT_SD, _DVL_MX, _DVL_MY, _DVL_MZ, _DVL_CO,
 _GYRO_SD, _GYRO_WALK, _GYRO_EARTH, _GYRO_EN, _GYRO_EZ, _GYRO_BIAS, _GYRO_LAST_R, _GYRO_HAS_LAST,
 _ATT_RP, _ATT_YAW, _DEPTH_SD, _DEPTH_MX, _DEPTH_MY, _DEPTH_MZ, _DEPTH_CO,
 _FLOOR, _HEAD, _HAS_PREV, _PREV_MS, _PREV_X) = range(29)
_ST_SIZE = _PREV_X + 12
#: the columns of a sample's row in :func:`sensor_ticks_nb`'s output (core.sample_rows' layout):
#: the sensor (its place in :data:`SENSORS`), its time s, then its fields (DVL: u, v, w, altitude,
#: valid; gyro: r; attitude: phi, theta, psi; depth: z, and without its noise (the wave head to
#: add): the noise, x, y); the last column the tick's index in the call
_ROW = ROW_COLUMNS
#: the columns of the sensors' schedule ``sched`` (int): period ms (0: off), next firing time
#: ms (-1: not yet called), and where its noise rows left are in the flat ``noise``: the next
#: row's start, the end, the row's width
_PERIOD, _NEXT, _POS, _END, _WIDTH = range(5)


@njit(cache=True)
def mount_depth_nb(eta: np.ndarray, mx: float, my: float, mz: float) -> float:
    """Depth of a point mounted at (mx, my, mz) m in the body frame from CO: z + (J1 r_m)_z
    (eq. 2's third row), m; ``eta`` the pose (6,). The row's dot product in index order, as
    numpy's ``J1[2] @ r_m`` sums it."""
    R = J1_rows_nb(eta[3], eta[4], eta[5])
    return eta[2] + (R[2][0] * mx + R[2][1] * my + R[2][2] * mz)


@njit(cache=True)
def dvl_reading_nb(x: np.ndarray, floor_depth: float, st: np.ndarray, noise: np.ndarray,
                   out: np.ndarray) -> None:
    """Bottom-track velocity of the DVL's mounting point r_m, v_m = v + omega x r_m (body
    frame), and the altitude floor - z_m, each with its white noise; bottom lock lost outside
    the altitude window or on a dropout draw (then u, v, w and the altitude are NaN).

    ``x`` the true state (12,): eta then nu; ``noise`` the sample's row (5,): four standard
    normals (u, v, w, altitude), one U(0, 1) (the dropout); writes ``out[2:7]`` = u, v, w m/s,
    altitude m, valid (1.0 or 0.0)."""
    mx, my, mz = st[_DVL_MX], st[_DVL_MY], st[_DVL_MZ]
    z_m = x[2] if st[_DVL_CO] != 0.0 else mount_depth_nb(x, mx, my, mz)
    altitude = floor_depth - z_m
    if not (st[_DVL_MIN] <= altitude <= st[_DVL_MAX] and noise[4] >= st[_DVL_DROP]):
        out[2] = out[3] = out[4] = out[5] = np.nan
        out[6] = 0.0
        return
    p, q, r = x[9], x[10], x[11]
    sd = st[_DVL_SD]
    out[2] = x[6] + (q * mz - r * my) + sd * noise[0]   # omega x r_m
    out[3] = x[7] + (r * mx - p * mz) + sd * noise[1]
    out[4] = x[8] + (p * my - q * mx) + sd * noise[2]
    out[5] = altitude + st[_DVL_ALT_SD] * noise[3]
    out[6] = 1.0


@njit(cache=True)
def gyro_reading_nb(x: np.ndarray, st: np.ndarray, noise: np.ndarray) -> float:
    """Yaw rate + bias (random walk) + Earth rate about body z + white noise, rad/s.

    The DSP-3000 in R mode outputs the rate averaged since its previous output: the true
    part is the trapezoid (r(t - T) + r(t)) / 2 (r(t) for the first sample). Earth's rate in
    NED is Omega (cos lat, 0, -sin lat); the gyro sees its body-z part. ``x`` the true state
    (12,); ``noise`` the sample's row (2,): the white noise, the bias walk's step. Updates the
    bias and the previous rate in ``st``."""
    bias = st[_GYRO_BIAS] + st[_GYRO_WALK] * noise[1]
    st[_GYRO_BIAS] = bias
    earth = 0.0
    if st[_GYRO_EARTH] != 0.0:
        R = J1_rows_nb(x[3], x[4], x[5])
        earth = st[_GYRO_EN] * R[0][2] - st[_GYRO_EZ] * R[2][2]
    r = x[11]
    r_true = r if st[_GYRO_HAS_LAST] == 0.0 else 0.5 * (st[_GYRO_LAST_R] + r)
    st[_GYRO_LAST_R] = r
    st[_GYRO_HAS_LAST] = 1.0
    return r_true + bias + earth + st[_GYRO_SD] * noise[0]


@njit(cache=True)
def attitude_reading_nb(x: np.ndarray, st: np.ndarray, noise: np.ndarray, out: np.ndarray) -> None:
    """The AHRS's roll, pitch and yaw (wrapped), each with its white noise, rad: writes
    ``out[2:5]``; ``noise`` the sample's row (3,)."""
    out[2] = x[3] + st[_ATT_RP] * noise[0]
    out[3] = x[4] + st[_ATT_RP] * noise[1]
    out[4] = wrap_nb(x[5] + st[_ATT_YAW] * noise[2])


@njit(cache=True)
def depth_reading_nb(z: float, sigma: float, w: float) -> float:
    """The pressure port's depth reading: its true depth ``z`` (with the waves' dynamic head
    where modelled) plus the white noise ``sigma w``, m."""
    return z + sigma * w


@njit(cache=True)
def _short_of(sched: np.ndarray, now: int, room: int) -> int:
    """Before the samples due at ``now`` ms: the first sensor with fewer noise rows left than
    its samples due, else 4 if all of them are more than the ``room`` rows left for them,
    else -1."""
    due = 0
    for j in range(4):
        p = sched[j, _PERIOD]
        if p == 0:
            continue
        nxt = sched[j, _NEXT] if sched[j, _NEXT] >= 0 else -(-now // p) * p
        if nxt <= now:
            k = (now - nxt) // p + 1
            if sched[j, _POS] + k * sched[j, _WIDTH] > sched[j, _END]:
                return j
            due += k
    return 4 if due > room else -1


@njit(cache=True)
def sensor_ticks_nb(rows, k0, dt_ms, st, sched, noise, out, i0, m0):
    """Every sensor's samples after each physics tick ``k0 + i`` (time ``(k0 + i) dt_ms`` ms)
    whose true state (12 floats: eta, nu) is ``rows[i]``, from tick ``i0`` on, in one call
    (:meth:`SensorSuite.sample_ticks`).

    Each sensor fires at the integer-ms multiples of its period (``sched``'s columns); a
    firing time between the previous tick and this one takes the state interpolated
    linearly between them (angles wrapped), the tick's samples then sorted by time (the
    fixed order :data:`SENSORS` at equal times). A sample takes its sensor's next noise row
    from the flat ``noise``. Sample m's row is ``out[m]`` (the columns of :data:`_ROW`), from
    row ``m0`` on.

    Returns
    -------
    (int, int, int)
        The ticks done, the rows written, and why it stopped before the last tick: the
        sensor with too few noise rows left for the next tick's samples (0-3), ``out`` too
        few rows (4), the next tick before the previous call's last (5), or -1 (all done).
    """
    m = m0
    xs = np.empty(12)
    for i in range(i0, rows.shape[0]):
        now = (k0 + i) * dt_ms
        if st[_HAS_PREV] != 0.0 and now < st[_PREV_MS]:
            return i, m, 5
        short = _short_of(sched, now, out.shape[0] - m)
        if short >= 0:
            return i, m, short
        x_now = rows[i]
        start = m
        sub = False
        for j in range(4):
            p = sched[j, _PERIOD]
            if p == 0:
                continue
            if sched[j, _NEXT] < 0:             # the first call: from now, on the grid
                sched[j, _NEXT] = -(-now // p) * p
            while sched[j, _NEXT] <= now:
                k_ms = sched[j, _NEXT]
                sched[j, _NEXT] = k_ms + p
                x = x_now
                if k_ms < now:
                    sub = True
                    if st[_HAS_PREV] != 0.0 and now != st[_PREV_MS]:   # between the ticks
                        a = (k_ms - st[_PREV_MS]) / (now - st[_PREV_MS])
                        for c in range(12):
                            pv = st[_PREV_X + c]
                            if 3 <= c < 6:
                                xs[c] = wrap_nb(pv + a * wrap_nb(x_now[c] - pv))
                            else:
                                xs[c] = pv + a * (x_now[c] - pv)
                        x = xs
                pos = sched[j, _POS]
                w = noise[pos:pos + sched[j, _WIDTH]]
                sched[j, _POS] = pos + sched[j, _WIDTH]
                o = out[m]
                o[0] = j
                o[1] = k_ms / 1000.0
                o[7] = i
                if j == 0:
                    dvl_reading_nb(x, st[_FLOOR], st, w, o)
                elif j == 1:
                    o[2] = gyro_reading_nb(x, st, w)
                elif j == 2:
                    attitude_reading_nb(x, st, w, o)
                else:
                    z = x[2] if st[_DEPTH_CO] != 0.0 else mount_depth_nb(
                        x, st[_DEPTH_MX], st[_DEPTH_MY], st[_DEPTH_MZ])
                    if st[_HEAD] != 0.0:
                        o[2], o[3], o[4], o[5] = z, w[0], x[0], x[1]
                    else:
                        o[2] = depth_reading_nb(z, st[_DEPTH_SD], w[0])
                m += 1
        if sub:                                 # by time, then the fixed order
            for a_ in range(start + 1, m):
                b = a_
                while b > start and (out[b, 1] < out[b - 1, 1] or (
                        out[b, 1] == out[b - 1, 1] and out[b, 0] < out[b - 1, 0])):
                    for c in range(_ROW):
                        out[b, c], out[b - 1, c] = out[b - 1, c], out[b, c]
                    b -= 1
        st[_HAS_PREV] = 1.0
        st[_PREV_MS] = now
        for c in range(12):
            st[_PREV_X + c] = x_now[c]
    return rows.shape[0], m, -1


class SensorSuite:
    """The navigation sensors of the simulated vehicle.

    Parameters
    ----------
    config : SensorConfig or None
        Rates and noise (defaults if None).
    rng : numpy.random.Generator
        Parent generator; child streams DVL, gyro, attitude, depth are spawned in that order.
    """

    def __init__(self, config: SensorConfig | None, rng: np.random.Generator) -> None:
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"SensorSuite.rng: expected numpy.random.Generator, got {type(rng).__name__}")
        self.config = cfg = config if config is not None else SensorConfig()
        if not isinstance(cfg, SensorConfig):
            raise ValueError(f"SensorSuite.config: expected SensorConfig, got {type(cfg).__name__}")
        rngs = rng.spawn(4)
        bias = cfg.gyro_bias + cfg.gyro_bias_sd * float(rngs[1].standard_normal())
        self._rngs = rngs
        periods = [int(round(1000.0 / r)) if r > 0 else 0 for r in
                   (cfg.dvl_rate_hz, cfg.gyro_rate_hz, cfg.attitude_rate_hz, cfg.depth_rate_hz)]
        #: per sensor (the columns of :data:`_PERIOD` ...): none of its noise drawn yet
        self._sched = np.array([[p, -1, 0, 0, a + b] for p, (a, b) in zip(periods, _NOISE)],
                               dtype=np.int64)
        #: the sensors' noise rows drawn and not yet used, one after the other (:meth:`_draw`)
        self._noise = np.empty(0)
        earth_z = EARTH_RATE * math.sin(math.radians(cfg.latitude_deg))
        earth_n = EARTH_RATE * math.cos(math.radians(cfg.latitude_deg)) if cfg.latitude_deg else 0.0
        st = np.zeros(_ST_SIZE)
        st[_DVL_MIN], st[_DVL_MAX], st[_DVL_DROP] = (cfg.dvl_min_altitude, cfg.dvl_max_altitude,
                                                     cfg.dvl_dropout)
        st[_DVL_SD], st[_DVL_ALT_SD] = cfg.dvl_sigma, cfg.dvl_altitude_sigma
        st[_DVL_MX:_DVL_MZ + 1] = cfg.dvl_mount
        # a mount at CO (the default) is at CO's depth whatever the attitude, and at latitude 0
        # the gyro sees no Earth rate: J1 is only evaluated where it changes the reading
        st[_DVL_CO] = not any(cfg.dvl_mount)
        st[_GYRO_SD] = cfg.gyro_sigma
        st[_GYRO_WALK] = cfg.gyro_bias_walk * math.sqrt(periods[1] / 1000.0)
        st[_GYRO_EARTH] = bool(earth_z or earth_n)
        st[_GYRO_EN], st[_GYRO_EZ], st[_GYRO_BIAS] = earth_n, earth_z, bias
        st[_ATT_RP], st[_ATT_YAW] = cfg.attitude_sigma_rp, cfg.attitude_sigma_yaw
        st[_DEPTH_SD] = cfg.depth_sigma
        st[_DEPTH_MX:_DEPTH_MZ + 1] = cfg.depth_mount
        st[_DEPTH_CO] = not any(cfg.depth_mount)
        self._st = st
        #: the rows :func:`sensor_ticks_nb` writes (grown as needed; the last column each row's tick)
        self._out = np.empty((16, _ROW))
        self._m = 0                                 # the rows of the last call
        self._world: World | None = None           # the world whose floor and waves st holds
        self._head = False                          # st[_HEAD] as a bool (set_world)
        self._waves_key: Any = None
        self._waves: Any = None

    @property
    def gyro_bias(self) -> float:
        """The gyro's bias now, rad/s: the turn-on bias plus its random walk so far."""
        return float(self._st[_GYRO_BIAS])

    # ------------------------------------------------------------------ public
    def sample(self, t: float, eta: np.ndarray, nu: np.ndarray, world: World) -> list[Sample]:
        """Samples of every sensor due in (previous call, t], oldest first.

        Parameters
        ----------
        t : float
            Current simulation time, s (the caller keeps it on an integer-ms grid).
        eta : ndarray, shape (6,)
            True NED pose of CO: x, y, z (m), phi, theta, psi (rad).
        nu : ndarray, shape (6,)
            True body velocity over the ground: u, v, w (m/s), p, q, r (rad/s).
        world : sim.world.World
            For the floor depth (DVL altitude).

        Returns
        -------
        list of DvlSample, GyroSample, AttitudeSample, DepthSample
            Stamped with their measurement times (multiples of each sensor's period),
            sorted by time (DVL, gyro, attitude, depth at equal times).
        """
        number("SensorSuite.sample t", t)
        if not isinstance(world, World):
            raise ValueError(f"SensorSuite.sample: world must be a sim.world.World, got {type(world).__name__}")
        return self.sample_ms(int(round(t * 1000.0)), self._vector("eta", eta),
                              self._vector("nu", nu), world)

    def sample_ms(self, now_ms: int, eta: list[float], nu: list[float], world: World
                  ) -> list[Sample]:
        """:meth:`sample` at ``now_ms`` (int, ms) on a state already checked (finite).

        Parameters
        ----------
        now_ms : int
            Current simulation time, ms.
        eta, nu : list of 6 float
            True pose of CO and body velocity (as :meth:`sample`), finite.
        world : sim.world.World

        Returns
        -------
        list of samples, as :meth:`sample`.
        """
        return self.sample_ticks(now_ms, 1, np.array([eta + nu], dtype=float), world)

    def sample_ticks(self, k0: int, dt_ms: int, rows: np.ndarray, world: World) -> list[Sample]:
        """The samples after each of the physics ticks ``k0``, ``k0 + 1``, ... at ``k dt_ms``
        ms, whose true states are ``rows`` ((n, 12) float64, C-ordered: eta, nu; finite, as the
        simulator's RK4 leaves them), made in one compiled call (:func:`sensor_ticks_nb`): the
        simulator's own call, once a :meth:`sim.simulator.Simulator.step`. In tick order, each
        tick's as :meth:`sample` orders them; :meth:`tick_ends` says where each tick's end.
        The same draws in the same order as one call a tick.

        Raises
        ------
        ValueError
            If the first tick is before the previous call's last.
        """
        if world is not self._world:            # (a World is frozen)
            self.set_world(world)
        i, m, short = sensor_ticks_nb(rows, k0, dt_ms, self._st, self._sched, self._noise,
                                      self._out, 0, 0)
        return self.samples_after(k0, dt_ms, rows, i, m, short)

    def set_world(self, world: World) -> None:
        """The world whose floor (the DVL's altitude) and waves (the depth port's head) the
        samples read from now on (:meth:`sample_ticks` calls it when its world changes)."""
        self._world = world
        self._st[_FLOOR] = float(world.floor_depth)
        self._st[_HEAD] = self._head = self.config.depth_wave_pressure and world.waves is not None

    def samples_after(self, k0: int, dt_ms: int, rows: np.ndarray, i: int, m: int,
                      short: int) -> list[Sample]:
        """:meth:`sample_ticks` after :func:`sensor_ticks_nb`'s first call on its arrays
        (``self._st``, ``_sched``, ``_noise``, ``_out``) returned ``(i, m, short)``: the
        rest of the ticks (a sensor's next noise rows drawn, or more room) and the sample
        objects of the rows. The simulator's compiled step
        (:func:`sim.simulator.step_ticks_nb`) makes that first call in its own.

        Raises
        ------
        ValueError
            If the first tick is before the previous call's last.
        """
        out = self._out
        while short >= 0:                       # a sensor's next noise rows, or more room
            if short == 5:
                raise ValueError(f"SensorSuite.sample: t={(k0 + i) * dt_ms / 1000.0} s is before "
                                 f"the previous call ({self._st[_PREV_MS] / 1000} s)")
            if short == 4:
                out = self._out = np.concatenate([out, np.empty((max(16, 2 * len(out)), _ROW))])
            else:
                self._draw(short)
            i, m, short = sensor_ticks_nb(rows, k0, dt_ms, self._st, self._sched, self._noise,
                                          out, i, m)
        self._m = m
        return self.rows_samples(out, m)

    def rows_samples(self, out: np.ndarray, m: int, head: bool | None = None) -> list[Sample]:
        """The sample objects of the rows ``out[:m]`` (:func:`sensor_ticks_nb`'s, the columns
        of :data:`_ROW`), in their order: :meth:`samples_after`'s. ``head``: whether the depth rows are
        left without the waves' dynamic head (:meth:`_depth_with_head`); None: as this
        suite's rows are (a stretch's kit gives them finished: False)."""
        if head is None:
            head = self._head
        return samples_of_rows(out, m, self._depth_with_head if head else None)

    def tick_ends(self, n: int) -> list[int]:
        """After :meth:`sample_ticks` of ``n`` ticks: the index after each tick's last sample."""
        ticks = self._out[:self._m, 7].tolist()
        ends, j = [], 0
        for i in range(n):
            while j < len(ticks) and ticks[j] == i:
                j += 1
            ends.append(j)
        return ends

    # ------------------------------------------------------------------ internals
    def _draw(self, j: int) -> None:
        """Sensor ``j``'s next block of noise rows after those it has left: ``standard_normal
        ((_BLOCK, normals))`` then ``random((_BLOCK, uniforms))`` from its own generator, so
        every sample takes a fixed share of its stream; the four sensors' rows left laid out
        again one after the other."""
        normals, uniforms = _NOISE[j]
        rng = self._rngs[j]
        block = rng.standard_normal((_BLOCK, normals))
        if uniforms:
            block = np.hstack([block, rng.random((_BLOCK, uniforms))])
        sched, noise = self._sched, self._noise
        parts, pos = [], 0
        for i, (start, end) in enumerate(sched[:, _POS:_END + 1].tolist()):
            part = [noise[start:end]] + ([block.ravel()] if i == j else [])
            size = sum(len(x) for x in part)
            sched[i, _POS], sched[i, _END] = pos, pos + size
            parts += part
            pos += size
        self._noise = np.concatenate(parts)

    def draw_ahead(self, span_ms: int) -> None:
        """Each sensor's next noise blocks drawn now (:meth:`_draw`) until it has rows for
        every sample it takes in the next ``span_ms`` ms (and one more), so that a stretch
        of that long (:func:`sim.simulator.sim_tick_nb`) never runs out. The same rows in the
        same order as drawn when short (each sensor's own generator, a fixed share of its
        stream a sample): only when they are drawn differs."""
        for j, (p, _, pos, end, width) in enumerate(self._sched.tolist()):
            if p and end - pos < (span_ms // p + 2) * width:
                need = (span_ms // p + 2) * width
                while self._sched[j, _END] - self._sched[j, _POS] < need:
                    self._draw(j)

    def _depth_with_head(self, r: list[float]) -> DepthSample:
        """A depth row left without its noise: the waves' dynamic head added, then the noise."""
        z = r[2] + self._wave_pressure_head(r[1], r[4], r[5], r[2], self._world)
        return _depth_sample(r[1], depth_reading_nb(z, self.config.depth_sigma, r[3]))

    @staticmethod
    def _vector(name: str, a: np.ndarray) -> list[float]:
        arr = np.asarray(a, dtype=float)
        if arr.shape != (6,):
            raise ValueError(f"SensorSuite.sample: {name} must have shape (6,), got {arr.shape}")
        v = arr.tolist()
        if not math.isfinite(sum(v)):     # a NaN or an infinity makes the sum one
            raise ValueError(f"SensorSuite.sample: {name} has non-finite values {v}")
        return v

    def _wave_pressure_head(self, t: float, x: float, y: float, z: float, world: World) -> float:
        """Linear-wave dynamic pressure / (rho g) at the port (NED x, y m, depth z m) at time t
        s, m (Airy, finite depth): :func:`sim.waves.wave_pressure_head_nb` of the world's
        waves (:meth:`head_components`), the compiled rule a stretch's period calls too."""
        c = self.head_components(world)
        return wave_pressure_head_nb(t, x, y, z, c.table(), float(c.depth_m))

    def head_components(self, world: World):
        """The realised wave components of ``world.waves`` whose dynamic head the depth port
        reads (kept while the world's waves are the same object).

        Raises
        ------
        ValueError
            When the field cannot be realised without a generator (a JonswapSea with no seed).
        """
        if self._waves_key is not world.waves:
            waves = world.waves
            try:
                comps = waves.realise(None) if hasattr(waves, "realise") else waves
            except ValueError as e:
                raise ValueError(f"SensorConfig.depth_wave_pressure: {e}") from None
            self._waves_key, self._waves = waves, comps
        return self._waves


# ---------------------------------------------------------------------------------------------
# The BlueROV2's navigation (docs/VEHICLE.md "BlueROV2 Heavy"; served by sim.virtual.bluerov2)

#: Bar30 (MS5837-30BA) pressure resolution, Pa: 0.2 mbar at its finest oversampling
#: (Blue Robotics' Bar30 specifications), 2 mm of water.
BAR30_RESOLUTION_PA = 20.0


def bar30_pressure_hpa(z: float, rho: float, p_atm_bar: float, g: float = 9.81) -> float:
    """The Bar30's absolute pressure at depth ``z`` (m), hPa, on its 0.2 mbar grid
    (:data:`BAR30_RESOLUTION_PA`): ``p = p_atm + rho g z``, rounded to the resolution."""
    p = p_atm_bar * 1e5 + rho * g * z
    return round(p / BAR30_RESOLUTION_PA) * BAR30_RESOLUTION_PA / 100.0


@dataclass(frozen=True, slots=True)
class AhrsConfig:
    """ArduSub's AHRS as the core sees it in ATTITUDE.

    Attributes
    ----------
    rate_hz : float
        ATTITUDE rate, Hz (10: what the core asks with SET_MESSAGE_INTERVAL).
    compass_bias_deg : float
        Constant heading error, deg: a compass calibrated in open water and flown beside a
        steel tank wall (5; a steel structure bends the field by several degrees).
    drift_deg_per_min : float
        Heading drift, deg/min: the EKF's yaw between compass corrections (0.5).
    sigma_yaw_deg, sigma_rp_deg : float
        White noise on yaw, and on roll and pitch, deg (0.3, 0.1).
    sigma_rate_deg_s, rate_bias_deg_s : float
        White noise and constant bias on yawspeed, deg/s (0.05, 0.02: a MEMS gyro after the
        EKF's bias estimate).
    """

    rate_hz: float = 10.0
    compass_bias_deg: float = 5.0
    drift_deg_per_min: float = 0.5
    sigma_yaw_deg: float = 0.3
    sigma_rp_deg: float = 0.1
    sigma_rate_deg_s: float = 0.05
    rate_bias_deg_s: float = 0.02


class ArduSubAhrs:
    """Attitude and yaw rate as ArduSub reports them: true attitude + compass bias + drift +
    noise (:class:`AhrsConfig`)."""

    def __init__(self, config: AhrsConfig | None, rng: np.random.Generator) -> None:
        self.config = config or AhrsConfig()
        self.rng = rng

    def attitude(self, t: float, eta: np.ndarray, nu: np.ndarray) -> tuple[float, float, float, float]:
        """(phi, theta, psi, r) at time ``t`` (s), rad and rad/s, from the true pose ``eta``
        (6,) and velocity ``nu`` (6,)."""
        c = self.config
        w = self.rng.standard_normal(4)
        psi_err = math.radians(c.compass_bias_deg + c.drift_deg_per_min * t / 60.0 + c.sigma_yaw_deg * w[0])
        rp = math.radians(c.sigma_rp_deg)
        r = float(nu[5]) + math.radians(c.rate_bias_deg_s + c.sigma_rate_deg_s * w[3])
        return (float(eta[3]) + rp * w[1], float(eta[4]) + rp * w[2], wrap(float(eta[5]) + psi_err), r)


@dataclass(frozen=True, slots=True)
class A50Config:
    """The Water Linked DVL A50 (Water Linked's A50 specifications).

    Attributes
    ----------
    rate_max_hz, rate_min_hz : float
        Its 2-15 Hz velocity update rate: 15 Hz up to ``full_rate_altitude_m``, then falling as
        1/altitude to 2 Hz (the rate follows the two-way travel time, so it falls with height;
        the 1/altitude law is this model's, not Water Linked's).
    full_rate_altitude_m : float
        1.0 m.
    sigma_mps : float
        White noise per velocity component, m/s (0.001: the A50's +-0.1 cm/s long-term accuracy
        taken as its 1-sigma).
    altitude_sigma_m : float
        0.01 m.
    min_altitude_m, max_altitude_m : float
        Bottom lock from 0.05 to 50 m (core.limits.WATERLINKED_ALTITUDE).
    """

    rate_max_hz: float = 15.0
    rate_min_hz: float = 2.0
    full_rate_altitude_m: float = 1.0
    sigma_mps: float = 0.001
    altitude_sigma_m: float = 0.01
    min_altitude_m: float = 0.05
    max_altitude_m: float = 50.0


class A50Model:
    """Bottom-track reports of a DVL A50: rate from the altitude, velocity noise and its fom."""

    def __init__(self, config: A50Config | None, rng: np.random.Generator) -> None:
        self.config = config or A50Config()
        self.rng = rng
        self.next_t = 0.0

    def rate_hz(self, altitude: float) -> float:
        c = self.config
        if altitude <= c.full_rate_altitude_m:
            return c.rate_max_hz
        return max(c.rate_min_hz, c.rate_max_hz * c.full_rate_altitude_m / altitude)

    def report(self, t: float, nu: np.ndarray, altitude: float) -> tuple[float, float, float, float, float, bool] | None:
        """The report due at ``t`` (s) or None: (vx, vy, vz, altitude, fom, valid), m/s and m,
        for body velocity ``nu`` (6,) at ``altitude`` (m) over the floor."""
        if t + 1e-9 < self.next_t:
            return None
        c = self.config
        period = 1.0 / self.rate_hz(altitude)
        # on the ping schedule, not the caller's step (a 66.7 ms period on a 10 ms step stays
        # 15 Hz); after a gap the schedule starts again from now
        self.next_t = self.next_t + period if self.next_t + period > t else t + period
        if not c.min_altitude_m <= altitude <= c.max_altitude_m:
            return (0.0, 0.0, 0.0, -1.0, 2.0, False)
        w = self.rng.standard_normal(4)
        fom = c.sigma_mps * math.sqrt(3.0)  # its figure of merit: the velocity's uncertainty, m/s
        return (float(nu[0]) + c.sigma_mps * w[0], float(nu[1]) + c.sigma_mps * w[1],
                float(nu[2]) + c.sigma_mps * w[2], altitude + c.altitude_sigma_m * w[3], fom, True)
