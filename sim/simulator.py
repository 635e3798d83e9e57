"""The simulated vehicle in its world: dynamics, waves, current, sensors and sonar on one clock.

Time is an integer tick counter k (t = k dt, dt a whole number of ms, default 10 ms). Each
:meth:`Simulator.step` integrates one RK4 tick with the zero-order-held thrust command, then
samples the sensors at the new time. Sonar frames are rendered at capture time (pose and
truth of that instant), held for the sonar's latency and delivered stamped with the capture
time.

Randomness: one ``np.random.SeedSequence(seed)``; ``spawn(5)`` children, in this fixed order,
feed :data:`RNG_STREAMS`:

0. ``waves``       - JONSWAP phases and frequency jitter (a regular wave draws nothing)
1. ``sonar``       - speckle and everything else the sonar renderer draws
2. ``navigation``  - DVL / gyro / attitude / depth noise (the sensor suite)
3. ``scatter``     - initial-state scatter (for scenario builders: :meth:`Simulator.rng`)
4. ``outliers``    - outlier draws (for sensor / fix models that want a separate stream)

so adding or removing one source never shifts another's stream: a run is bitwise repeatable
for a seed on one machine.

Solid walls (docs/SIMULATOR.md "Contact"): after every physics tick the hull capsule
(:data:`sim.world.HULL_RADIUS_M`, :data:`sim.world.HULL_HALF_AXIS_M`) is checked against every
wall and post (:func:`sim.world.hull_contact`). A contact is resolved by projection: CO is moved
out along the contact normal by the penetration and the velocity component into the obstacle
is removed (a perfectly inelastic, frictionless contact). The vehicle therefore never passes
through a wall; each contact is logged (:attr:`Simulator.contacts`, the deepest penetration
before projection in :attr:`Simulator.deepest_penetration_m`).
"""
from __future__ import annotations

import dataclasses
import importlib
import math
import warnings
from collections import deque
from typing import Any

import numpy as np

from core.fossen import SONAR_LEVER_ARM
from core.messages import SonarDetection, SonarFrame, WallTruth
from numba import njit

from sim.dynamics import (ACTUATED, B_DTMS, B_TAU, HULL_STATIONS, P_VC, VehicleModel, J1,
                          near_obstacle_nb, rk4_ticks_nb, B_FLOOR)
from sim.sensors import _DEPTH_SD, _HEAD, depth_reading_nb, sensor_ticks_nb
from sim.params import make_params
from sim.waves import WaveComponents, wave_pressure_head_nb
from sim.world import HULL_HALF_AXIS_M, HULL_RADIUS_M, World, _face, floor_contact, hull_contact
from sim.sonar.fixlevel import (D_T, DET_SIZE, DRAW_U, DRAW_WIDTH, FixLevelSonar, capture_nb,
                                detection_numbers, detection_of)
from core.blas import gemv
from core.fossen import J1_nb

RNG_STREAMS = ("waves", "sonar", "navigation", "scatter", "outliers")
# clip_command_nb writes X, Y, Z, N at these places of tau6, written out (Simulator._settle
# writes its shaped thrust at ACTUATED's)
if ACTUATED != (0, 1, 2, 5):
    raise ImportError(f"sim.simulator: clip_command_nb assumes the actuated axes X, Y, Z, N, not {ACTUATED}")


@dataclasses.dataclass(frozen=True)
class ThrusterShape:
    """Static thruster imperfections between the saturated command and the produced thrust.

    Per actuated axis X, Y, Z, N (docs/VEHICLE.md §2, "optional"; §2.2 sweeps thruster gain +-20 %):
    a command below ``deadband`` x tau_max in magnitude produces nothing; a reverse command
    produces 1 / ``reverse_ratio`` of its magnitude (propellers are weaker astern); the result
    is multiplied by ``gain``. The default is the ideal actuator.

    Attributes
    ----------
    gain : tuple of 4 float
        Thrust per unit command, > 0.
    deadband : tuple of 4 float
        Fraction of tau_max, in [0, 0.5).
    reverse_ratio : tuple of 4 float
        Forward / reverse thrust ratio, >= 1 (1.3 typical).
    """

    gain: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    deadband: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    reverse_ratio: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)

    def __post_init__(self):
        for name, lo, hi in (("gain", 0.0, math.inf), ("deadband", 0.0, 0.5),
                             ("reverse_ratio", 1.0, math.inf)):
            v = _vec(f"ThrusterShape.{name}", getattr(self, name), 4)
            ok = (v > lo) if name == "gain" else (v >= lo)
            if not np.all(ok & (v < hi if hi != math.inf else True)):
                raise ValueError(f"ThrusterShape.{name}: {tuple(v)} out of range")
            object.__setattr__(self, name, tuple(float(x) for x in v))

    @property
    def ideal(self) -> bool:
        return self == ThrusterShape()

    def apply(self, tau_sat: np.ndarray, tau_max: np.ndarray) -> np.ndarray:
        """Produced thrust target (before the lag) for a saturated command, shape (4,)."""
        out = np.where(np.abs(tau_sat) < np.asarray(self.deadband) * tau_max, 0.0, tau_sat)
        out = np.where(out < 0.0, out / np.asarray(self.reverse_ratio), out)
        return out * np.asarray(self.gain)


#: the command's array (``Simulator._cmd``, float64): the last command given X, Y, Z, N
#: [_C_IN:+4] (N, N m), tau_max [_C_MAX:+4], 1.0 while it waits to be clipped and held
#: [_C_NEW], the held command after the clip [_C_HELD:+4] and its axes saturated [_C_SAT:+4]
#: (1.0 or 0.0)
_C_IN, _C_MAX, _C_NEW, _C_HELD, _C_SAT = 0, 4, 8, 9, 13
_C_SIZE = 17


@njit(cache=True)
def clip_command_nb(cmd, tau6):  # pragma: no cover - compiled
    """The command waiting in ``cmd`` (:data:`_C_IN` ...) clipped per axis to +-tau_max and
    held: ``cmd[_C_HELD:+4]`` the command clipped (np.clip's max-then-min: within its bound
    an axis is its command itself), ``cmd[_C_SAT:+4]`` 1.0 where the command exceeded the
    bound (|command| > tau_max), and ``tau6`` (6,) the ideal thrusters' target: X, Y, Z, N
    at :data:`sim.dynamics.ACTUATED` (0, 1, 2, 5), K and M unactuated (0). The command no
    longer waits. :func:`step_ticks_nb` calls it before its ticks; :meth:`Simulator.
    _settle` from Python (the thruster shape or a fault, a reader of the command)."""
    for a in range(4):
        v = cmd[_C_IN + a]
        m = cmd[_C_MAX + a]
        cmd[_C_HELD + a] = -m if v < -m else (m if v > m else v)
        cmd[_C_SAT + a] = 1.0 if abs(v) > m else 0.0
    tau6[0] = cmd[_C_HELD]
    tau6[1] = cmd[_C_HELD + 1]
    tau6[2] = cmd[_C_HELD + 2]
    tau6[3] = 0.0
    tau6[4] = 0.0
    tau6[5] = cmd[_C_HELD + 3]
    cmd[_C_NEW] = 0.0


def _floats4(v: Any) -> list[float]:
    """A thrust command as 4 finite floats (X, Y, Z, N), or the ValueError of :func:`_vec`."""
    if type(v) is np.ndarray and v.dtype.char == "d" and v.shape == (4,):   # float64
        out = v.tolist()
        if math.isfinite(sum(out)):       # a NaN or an infinity makes the sum one
            return out
    return _vec("tau", v, 4).tolist()


#: added to the hull's reach in :func:`sim.dynamics.near_obstacle_nb`, m: the compiled test
#: looks a hair further than :func:`sim.world.hull_contact`'s own first test (on Python
#: floats), so that a last-bit difference in its arithmetic can never skip a contact
#: hull_contact would find
_REACH_MARGIN_M = 1e-9


def _obstacles(world: World, radius_m: float, half_axis_m: float) -> tuple:
    """What :func:`sim.dynamics.near_obstacle_nb` tests, as :func:`sim.world.hull_contact`
    does: (world, (radius, half axis), each wall's face and the hull's reach (F, 5): nx, ny,
    px, py, reach m, each post's (P, 3): x, y, reach + its radius m, the depth of CO beyond
    which the hull may touch the floor m: :data:`sim.dynamics.B_FLOOR`'s), the reaches
    :data:`_REACH_MARGIN_M` further. A reach of ``inf`` tests for contact every tick
    (``tests/test_sim_loop.py``)."""
    reach = half_axis_m + radius_m + _REACH_MARGIN_M
    faces = np.array([(*_face(w), reach) for w in world.walls], float).reshape(-1, 5)
    posts = np.array([(p.point[0], p.point[1], reach + p.radius) for p in world.posts],
                     float).reshape(-1, 3)
    return world, (radius_m, half_axis_m), faces, posts, float(world.floor_depth) - reach


@njit(cache=True)
def step_ticks_nb(cmd, buf, Wv, k0, n, faces, posts, rows, dt_ms, st, sched, noise, out):  # pragma: no cover - compiled
    """A step's command, its ``n`` physics ticks and its sensors' samples in one compiled
    call (:meth:`Simulator.step`): a command waiting in ``cmd`` clipped and held
    (:func:`clip_command_nb`, the thrust target in ``buf``'s tau6), then
    :func:`sim.dynamics.rk4_ticks_nb` from tick ``k0``, and when
    it did every tick without coming near an obstacle or failing (nothing to resolve
    between the ticks), :func:`sim.sensors.sensor_ticks_nb` on their states ``rows`` ((n, 12))
    at ticks ``k0 + 1``, ... (``st``, ``sched``, ``noise``, ``out``: the sensor suite's
    arrays). The same two functions the simulator calls one after the other otherwise, on
    the same arrays: the same bits. It compiles both in, and numba's cache notices a change
    of this file only: ``tests/test_sim_loop.py`` checks it against the two called apart.

    Returns
    -------
    (int, bool, bool, int, int, int)
        rk4_ticks_nb's ticks done, near, failed; then sensor_ticks_nb's ticks done, rows
        written and why it stopped (-1: all done), or (-1, 0, -1) when the sensors were
        not sampled.
    """
    if cmd[_C_NEW] != 0.0:
        clip_command_nb(cmd, buf[B_TAU:B_TAU + 6])
    done, near, failed = rk4_ticks_nb(buf, Wv, k0, n, faces, posts, rows)
    if done != n or near or failed:
        return done, near, failed, -1, 0, -1
    i, m, short = sensor_ticks_nb(rows, k0 + 1, dt_ms, st, sched, noise, out, 0, 0)
    return done, near, failed, i, m, short


@njit(cache=True)
def hold_command_nb(cmd, armed, X, Y, Z, N):  # pragma: no cover - compiled
    """:meth:`Simulator.set_tau`'s rule on a command already checked (4 finite numbers, N
    and N m): armed, it waits in ``cmd`` (:data:`_C_IN`, :data:`_C_NEW`) to be clipped and
    held by the next step (:func:`clip_command_nb`); disarmed, the held command is zero and
    nothing saturated or waits. Called by set_tau (as Python, ``py_func``) and by the
    stretch's :func:`send_tau_nb`: the one rule."""
    if not armed:
        cmd[_C_NEW:_C_SIZE] = 0.0             # held zero, nothing saturated
        return
    cmd[_C_IN] = X
    cmd[_C_IN + 1] = Y
    cmd[_C_IN + 2] = Z
    cmd[_C_IN + 3] = N
    cmd[_C_NEW] = 1.0


_hold_command = hold_command_nb.py_func


# ------------------------------------------------------------------------------------ the stretch
# The simulator's side of a lockstep stretch (docs/PERFORMANCE.md, session 13): a control
# period's physics ticks with the held command, its sensors' rows and the next command, as
# compiled calls on the simulator's own arrays (:class:`SimKit`), between the events that
# need Python (a sonar capture or delivery, a contact, a fault's change).

#: the kit's own array (its first item, float64): the tick counter k, the physics ticks a
#: control period, armed (1.0/0.0), the next sonar capture ms (inf: none), the first pending
#: delivery ms (inf: none), the stop time s (a period ending at or after it is not run: a
#: fault's next change; -inf once the kit is ended), the periods done, the rows of the last,
#: the log's rows used; where the copies of the wave table (its rows), the faces and posts
#: (their rows), the period's states ((n, 12) scratch) and the log ((cap, 2): each row's
#: device and time s, the sensors' rows' and the commands', for the link's health,
#: :meth:`sim.link.SimLink.note_stretch`; its rows) are in it, and the depth port's wave
#: components (their table, its rows, their water depth m; none without the port's wave
#: head: ``SensorConfig.depth_wave_pressure``), the sonar's capture period and latency ms
#: (0: no sonar), a capture owed (1.0/0.0: a
#: period of the kit's reached a capture, which
#: :meth:`Simulator.end_stretch` renders; image fidelity), its time ms and its state (12);
#: the fix-level sonar's capture and delivery in the kit (:data:`_K_FIX` ...: below); then
#: the snapshot a period
#: restores when it breaks (the state (19), tau6 (6), the command, the sensors' st and
#: schedule), then those copies, the states and the log: one array, not six (a compiled
#: call's dispatch types each array it is given, ~0.3 us each)
(_K_K, _K_N, _K_ARMED, _K_CAP_MS, _K_DUE_MS, _K_STOP_T, _K_PERIODS, _K_M, _K_LOG,
 _K_WV, _K_NWV, _K_FACES, _K_NFACES, _K_POSTS, _K_NPOSTS, _K_STATES, _K_LOGAT, _K_LOGCAP,
 _K_HEAD, _K_NHEAD, _K_HEAD_H, _K_SONAR_PER, _K_LAT_MS, _K_OWED, _K_OWE_T,
 _K_OWE_X) = range(26)
#: the fix-level sonar in the kit (fix fidelity; :func:`sim_tick_nb`): 1.0 when the kit
#: captures and delivers its pings itself (:data:`_K_FIX`; else a capture is owed and a
#: delivery refused, as at image fidelity), the sonar's lever arm (3), the pings' draws
#: drawn ahead (their rows of ``sim.sonar.fixlevel.DRAW_WIDTH``: where, how many, how many
#: taken), the pings held for their delivery (a ring of rows of ``DET_SIZE`` + 1, the
#: delivery time ms last: where, its room, its first, how many), the last period's
#: delivered detection (its numbers, ``DET_SIZE``: where; delivered 1.0/0.0, the delivery's
#: time ms and its tick's index in the period) and the windows ((n, 2), s) of the fault
#: injector's sonar faults: a detection captured in one is delivered by Python (the
#: faults' filter, :data:`SIM_SONAR`)
_K_FIX = _K_OWE_X + 12
_K_LEVER = _K_FIX + 1
_K_LEVER_END = _K_LEVER + 3
(_K_DRAWS, _K_NDRAWS_CAP, _K_NDRAWS, _K_DRAWN, _K_RING, _K_RINGCAP, _K_RING0, _K_NRING,
 _K_DET, _K_NDET, _K_DET_MS, _K_DET_I, _K_WIN, _K_NWIN, _K_WINCAP) = range(_K_LEVER_END,
                                                                          _K_LEVER_END + 15)
#: 1.0 when the kit delivers a ping itself (the driver hands the detection on: ``deliver``
#: of :meth:`Simulator.stretch_kit`), else a period that delivers one is refused
#: (:data:`SIM_SONAR`: Python's, the ping a sample of the poll)
_K_DELIVER = _K_WINCAP + 1
#: the pings the kit delivered since it was made (its ring's head moved on)
_K_POPPED = _K_DELIVER + 1
_K_SNAP = _K_POPPED + 1
#: the fault windows a kit holds at most (more: the kit owes its captures, as at image fidelity)
_WIN_MAX = 16
#: the ring's row: a detection's numbers and its delivery time ms
_RING_W = DET_SIZE + 1


#: the codes of :func:`sim_tick_nb` and :func:`send_tau_nb` (< 0: nothing changed, the
#: driver steps that period in Python: ``SimLink.advance`` / ``SimLink.send_tau``)
SIM_SONAR = -1      # a frame delivered in the period, or a capture the kit cannot owe (Python)
SIM_STOP = -2       # the period ends at or after the kit's stop time (a fault's change; ended kit)
SIM_NEAR = -3       # a tick comes within reach of an obstacle (its contact resolved in Python)
SIM_FAILED = -4     # a step would leave the valid range (Python raises its error)
SIM_SHORT = -5      # a sensor's noise rows, the caller's rows or the kit's log too short
SIM_TAU = -6        # send_tau_nb: not 4 finite numbers (set_tau raises its ValueError)
#: the control periods a kit is made for by default (its sensors' noise drawn ahead and its
#: log's room: :meth:`Simulator.stretch_kit`)
STRETCH_PERIODS = 64
#: the link's device index of the commands' times in the kit's log (sim.link.DEVICES'
#: "thrusters"; the sensors' rows carry their own, sim.sensors.SENSORS' order)
_LOG_THRUSTERS = 5
#: the link's device index of a delivered detection's time (sim.link.DEVICES' "sonar")
_LOG_SONAR = 4


#: the stretch's kit (:meth:`Simulator.stretch_kit`): a plain tuple of arrays (numba types
#: a tuple of arrays from its fingerprint, ~3x faster a call than a NamedTuple's), at these
#: places: the kit's own array (:data:`_K_K` ...), the simulator's command (:data:`_C_IN`
#: ...), the vehicle's buffer (:mod:`sim.dynamics`' ``B_X`` ...), the sensors' st, schedule
#: and noise (:mod:`sim.sensors`), the fix-level sonar's capture tables
#: (:func:`sim.sonar.fixlevel.capture_tables`; empty without: image fidelity, no sonar)
SK_CTL, SK_CMD, SK_BUF, SK_ST, SK_SCHED, SK_NOISE, SK_CAP = range(7)
SimKit = tuple
#: the kit's capture tables without the fix-level sonar's compiled capture (none used)
_NO_TABLES = np.zeros(0)


@njit(cache=True)
def _kit_parts(ctl):  # pragma: no cover - compiled
    """The kit's wave table (nw, 6), faces (F, 5), posts (P, 3), states (n, 12) and log
    (cap, 2): views of its own array (:data:`_K_WV` ...)."""
    a = np.int64(ctl[_K_WV])
    nw = np.int64(ctl[_K_NWV])
    Wv = ctl[a:a + 6 * nw].reshape((nw, 6))
    a = np.int64(ctl[_K_FACES])
    nf = np.int64(ctl[_K_NFACES])
    faces = ctl[a:a + 5 * nf].reshape((nf, 5))
    a = np.int64(ctl[_K_POSTS])
    npo = np.int64(ctl[_K_NPOSTS])
    posts = ctl[a:a + 3 * npo].reshape((npo, 3))
    a = np.int64(ctl[_K_STATES])
    n = np.int64(ctl[_K_N])
    states = ctl[a:a + 12 * n].reshape((n, 12))
    a = np.int64(ctl[_K_LOGAT])
    cap = np.int64(ctl[_K_LOGCAP])
    log = ctl[a:a + 2 * cap].reshape((cap, 2))
    return Wv, faces, posts, states, log


@njit(cache=True)
def _kit_head(ctl):  # pragma: no cover - compiled
    """The depth port's wave components (nh, 6) in the kit's own array (:data:`_K_HEAD`)."""
    a = np.int64(ctl[_K_HEAD])
    nh = np.int64(ctl[_K_NHEAD])
    return ctl[a:a + 6 * nh].reshape((nh, 6))


@njit(cache=True)
def _kit_snapshot(sk, save):  # pragma: no cover - compiled
    """What a period changes saved (``save``) into the kit's snapshot, or restored from it:
    the vehicle's state and tau6, the command, the sensors' st and schedule."""
    ctl, buf, cmd, st, sched = sk[SK_CTL], sk[SK_BUF], sk[SK_CMD], sk[SK_ST], sk[SK_SCHED]
    j = _K_SNAP
    for i in range(B_TAU + 6):                # the state (19) and tau6 (6): buf's first items
        if save:
            ctl[j] = buf[i]
        else:
            buf[i] = ctl[j]
        j += 1
    for i in range(cmd.shape[0]):
        if save:
            ctl[j] = cmd[i]
        else:
            cmd[i] = ctl[j]
        j += 1
    for i in range(st.shape[0]):
        if save:
            ctl[j] = st[i]
        else:
            st[i] = ctl[j]
        j += 1
    for a in range(sched.shape[0]):
        for b in range(sched.shape[1]):
            if save:
                ctl[j] = sched[a, b]
            else:
                sched[a, b] = np.int64(ctl[j])
            j += 1


@njit(cache=True)
def capture_owed_nb(k, n, dt_ms, cap, per, lat):  # pragma: no cover - compiled
    """A sonar capture due in the period of ``n`` ticks after tick ``k`` (the next capture at
    ``cap`` ms, every ``per`` ms, delivered ``lat`` ms after it: :meth:`Simulator._capture`)
    as a kit may owe it: its tick's index in the period (the first whose time ``t`` has
    ``t >= cap - 1e-9``, as :meth:`Simulator._after_ticks` judges), the next capture's time
    after it (``cap`` advanced past ``t`` as ``_capture`` advances it) and its delivery's
    time; the index is -1 when it cannot be owed: no sonar period, its delivery within the
    period (a latency under the period's rest), or a second capture within the period."""
    if not per > 0.0:
        return -1, cap, 0.0
    t_last = (k + n) * dt_ms
    for i in range(n):
        t = (k + 1 + i) * dt_ms
        if t >= cap - 1e-9:
            nc = cap
            while nc <= t + 1e-9:
                nc += per
            d = t + lat
            if not (t_last < nc - 1e-9 and t_last < d):
                return -1, cap, 0.0
            return i, nc, d
    return -1, cap, 0.0


@njit(cache=True)
def sonar_bound_nb(k, n, dt_ms, cap, due, per, lat, limit):  # pragma: no cover - compiled
    """The periods of ``n`` ticks from tick ``k`` that a kit runs before its sonar stops it
    (:func:`sim_tick_nb`'s rule: a delivery due, a capture it cannot owe, a second capture
    while one is owed), at most ``limit``; ``cap``, ``due``, ``per``, ``lat`` as the kit's
    (ms)."""
    if cap == np.inf and due == np.inf:
        return limit
    owed = False
    for j in range(limit):
        kk = k + j * n
        t_last = (kk + n) * dt_ms
        if not t_last < cap - 1e-9:
            if owed:
                return j
            i, cap, d = capture_owed_nb(kk, n, dt_ms, cap, per, lat)
            if i < 0:
                return j
            owed = True
            due = min(due, d)
        if not t_last < due:
            return j
    return limit


@njit(cache=True)
def sonar_pose_nb(eta, lever):  # pragma: no cover - compiled
    """:meth:`Simulator._sonar_pose_at` compiled: the sonar head's pose (6,) with CO at
    ``eta`` (6,), ``lever`` (3,) the lever arm (body, m): ``eta[0:3] + J1(eta[3:6]) @ lever``
    (numpy's own gemv, :func:`core.blas.gemv`), the attitude CO's."""
    g = gemv(J1_nb(eta[3], eta[4], eta[5]), lever)
    pose = np.empty(6)
    for i in range(3):
        pose[i] = eta[i] + g[i]
        pose[3 + i] = eta[3 + i]
    return pose


@njit(cache=True)
def _fix_plan_nb(ctl, k, n, dt_ms, cap_ticks):  # pragma: no cover - compiled
    """The fix-level sonar's events in the period of ``n`` ticks after tick ``k``, by their
    times alone (:meth:`Simulator._after_ticks`' rule: after a tick's sensors, a capture
    where ``t >= next - 1e-9``, the next advanced past ``t``; then the pings whose delivery
    time has come, oldest first): the captures' ticks into ``cap_ticks``; returns (the
    captures, the next capture's time ms after them, the delivery's tick (-1: none)), the
    delivered ping then the first of the ring's and the period's. The captures are
    ``SIM_SONAR`` where the kit cannot: a second delivery in the period, no draws or ring
    room left, the delivered ping captured in a fault window (the faults' filter is
    Python's)."""
    cap, per, lat = ctl[_K_CAP_MS], ctl[_K_SONAR_PER], ctl[_K_LAT_MS]
    n_ring = np.int64(ctl[_K_NRING])
    ring0 = np.int64(ctl[_K_RING0])
    ring_cap = np.int64(ctl[_K_RINGCAP])
    at = np.int64(ctl[_K_RING])
    caps = 0
    h = 0                                     # the pings delivered (the queue's head)
    d_tick = -1
    d_t = 0.0
    for i in range(n):
        t = (k + 1 + i) * dt_ms
        if t >= cap - 1e-9:
            cap_ticks[caps] = i
            caps += 1
            while cap <= t + 1e-9:
                cap += per
        while h < n_ring + caps:              # the ring's pings, then the period's
            if h < n_ring:
                r = at + ((ring0 + h) % ring_cap) * _RING_W
                due, t_det = ctl[r + DET_SIZE], ctl[r + D_T]
            else:
                tc = (k + 1 + cap_ticks[h - n_ring]) * dt_ms
                due, t_det = tc + lat, tc / 1000.0
            if not due <= t:
                break
            if h or ctl[_K_DELIVER] == 0.0:   # a second delivery in the period, or one
                return SIM_SONAR, cap, -1     # the driver does not take from the kit
            d_tick, d_t = i, t_det
            h = 1
    if caps > ctl[_K_NDRAWS] - ctl[_K_DRAWN] or n_ring + caps > ring_cap:
        return SIM_SONAR, cap, -1
    if d_tick >= 0:
        w0 = np.int64(ctl[_K_WIN])
        for w in range(np.int64(ctl[_K_NWIN])):
            if ctl[w0 + 2 * w] <= d_t < ctl[w0 + 2 * w + 1]:
                return SIM_SONAR, cap, -1
    return caps, cap, d_tick


@njit(cache=True)
def sim_tick_nb(sk, rows):  # pragma: no cover - compiled
    """One control period of the simulator in a stretch, exactly as ``SimLink.advance``
    (:meth:`Simulator.step` of the period's physics ticks) and ``SimLink.poll`` leave it,
    on the kit's arrays (:class:`SimKit`): the held command (disarmed: zero; a command
    waiting clipped and held, :func:`clip_command_nb`), the ticks (:func:`sim.dynamics.
    rk4_ticks_nb`), the sensors' rows of the ticks (:func:`sim.sensors.sensor_ticks_nb`,
    the columns of ``sim.sensors._ROW``) written to ``rows[:m]``, and their devices and
    times into the kit's log (the link's health: :meth:`sim.link.SimLink.note_stretch`).

    Returns
    -------
    int
        m >= 0, the rows written; or a code < 0 (:data:`SIM_SONAR` ...) having changed
        nothing (the state, command, sensors and log as before the call): the driver then
        steps that period in Python (``SimLink.note_stretch``, then ``SimLink.advance``).
    """
    ctl, cmd, buf = sk[SK_CTL], sk[SK_CMD], sk[SK_BUF]
    k = np.int64(ctl[_K_K])
    n = np.int64(ctl[_K_N])
    dt_ms = np.int64(buf[B_DTMS])
    t_last = (k + n) * dt_ms                  # the period's last tick, ms
    # at fix fidelity the period's captures and delivery are the kit's (_fix_plan_nb: the
    # pings rendered compiled, capture_nb, from their ticks' states; the delivered one in
    # the kit's detection slot); else a capture in the period is owed (rendered at the
    # kit's end: end_stretch) where it can be, and a delivery in it is Python's
    # (Simulator.step's _after_ticks, the frame a sample)
    owe, cap, due = -1, ctl[_K_CAP_MS], ctl[_K_DUE_MS]
    fix = ctl[_K_FIX] != 0.0
    caps, d_tick = 0, -1
    cap_ticks = np.empty(n if fix else 0, np.int64)
    if fix:
        caps, cap, d_tick = _fix_plan_nb(ctl, k, n, dt_ms, cap_ticks)
        if caps < 0:
            return SIM_SONAR
        due = np.inf
    elif not t_last < cap - 1e-9:
        if ctl[_K_OWED] != 0.0:
            return SIM_SONAR
        owe, cap, d = capture_owed_nb(k, n, dt_ms, cap, ctl[_K_SONAR_PER], ctl[_K_LAT_MS])
        if owe < 0:
            return SIM_SONAR
        due = min(due, d)
    if not t_last < due:
        return SIM_SONAR
    if not t_last / 1000.0 < ctl[_K_STOP_T]:
        return SIM_STOP
    if rows.shape[1] != 8:                    # (sim.sensors._ROW)
        return SIM_SHORT
    _kit_snapshot(sk, True)
    tau6 = buf[B_TAU:B_TAU + 6]
    if ctl[_K_ARMED] == 0.0:                  # (Simulator.step disarmed: zero, nothing waits)
        tau6[:] = 0.0
        cmd[_C_NEW] = 0.0
    if cmd[_C_NEW] != 0.0:
        clip_command_nb(cmd, tau6)
    Wv, faces, posts, states, log = _kit_parts(ctl)
    done, near, failed = rk4_ticks_nb(buf, Wv, k, n, faces, posts, states)
    if done != n or near or failed:
        _kit_snapshot(sk, False)
        return SIM_FAILED if failed else SIM_NEAR
    i, m, short = sensor_ticks_nb(states, k + 1, dt_ms, sk[SK_ST], sk[SK_SCHED], sk[SK_NOISE], rows, 0, 0)
    L = np.int64(ctl[_K_LOG])
    # (room kept for the period's command and its delivery)
    if short >= 0 or L + m + 1 + (1 if d_tick >= 0 else 0) > log.shape[0]:
        _kit_snapshot(sk, False)
        return SIM_SHORT
    st = sk[SK_ST]
    if st[_HEAD] != 0.0:                      # the depth rows left without the wave head
        W, h, sd = _kit_head(ctl), ctl[_K_HEAD_H], st[_DEPTH_SD]
        for r in range(m):
            if rows[r, 0] == 3.0:             # (SensorSuite._depth_with_head's rule)
                z = rows[r, 2] + wave_pressure_head_nb(rows[r, 1], rows[r, 4], rows[r, 5],
                                                       rows[r, 2], W, h)
                rows[r, 2] = depth_reading_nb(z, sd, rows[r, 3])
    if fix and (caps or d_tick >= 0):
        if not _fix_events_nb(sk, k, dt_ms, states, cap_ticks, caps, d_tick):
            _kit_snapshot(sk, False)          # (a ping the compiled render cannot take)
            return SIM_SONAR
        if d_tick >= 0:                       # the delivered ping's time: the link's sonar
            log[L, 0] = _LOG_SONAR
            log[L, 1] = ctl[np.int64(ctl[_K_DET]) + D_T]
            L += 1
        ctl[_K_CAP_MS] = cap
    elif fix:
        ctl[_K_NDET] = 0.0
    for r in range(m):
        log[L + r, 0] = rows[r, 0]
        log[L + r, 1] = rows[r, 1]
    ctl[_K_LOG] = L + m
    if owe >= 0:                              # the capture owed: its time and state
        ctl[_K_OWED] = 1.0
        ctl[_K_OWE_T] = (k + 1 + owe) * dt_ms
        for c in range(12):
            ctl[_K_OWE_X + c] = states[owe, c]
        ctl[_K_CAP_MS] = cap
        ctl[_K_DUE_MS] = due
    ctl[_K_K] = k + n
    ctl[_K_PERIODS] += 1.0
    ctl[_K_M] = m
    return m


@njit(cache=True)
def _fix_events_nb(sk, k, dt_ms, states, cap_ticks, caps, d_tick):  # pragma: no cover - compiled
    """The period's pings (:func:`_fix_plan_nb`'s) in the kit: each capture rendered from
    its tick's state (:func:`sonar_pose_nb`, :func:`sim.sonar.fixlevel.capture_nb` on the
    next draws drawn ahead) into the ring's tail with its delivery time, then the delivered
    ping (at tick ``d_tick``, -1: none) moved from the ring's head into the detection slot.
    False, having changed nothing the kit counts, where a ping is not the compiled
    render's (the caller restores the period and refuses it)."""
    ctl, S = sk[SK_CTL], sk[SK_CAP]
    n_ring = np.int64(ctl[_K_NRING])
    ring0 = np.int64(ctl[_K_RING0])
    ring_cap = np.int64(ctl[_K_RINGCAP])
    at = np.int64(ctl[_K_RING])
    drawn = np.int64(ctl[_K_DRAWN])
    draws = np.int64(ctl[_K_DRAWS])
    lever = ctl[_K_LEVER:_K_LEVER_END]
    for j in range(caps):
        i = cap_ticks[j]
        t_ms = (k + 1 + i) * dt_ms
        pose = sonar_pose_nb(states[i, 0:6], lever)
        d = draws + (drawn + j) * DRAW_WIDTH
        r = at + ((ring0 + n_ring + j) % ring_cap) * _RING_W
        if capture_nb(S, pose, t_ms / 1000.0, ctl[d:d + DRAW_U], ctl[d + DRAW_U:d + DRAW_WIDTH],
                      ctl[r:r + DET_SIZE]) < 0:
            return False
        ctl[r + DET_SIZE] = t_ms + ctl[_K_LAT_MS]
    ctl[_K_DRAWN] = drawn + caps
    n_ring += caps
    if d_tick >= 0:
        r = at + ring0 * _RING_W
        o = np.int64(ctl[_K_DET])
        for c in range(DET_SIZE):
            ctl[o + c] = ctl[r + c]
        ctl[_K_NDET] = 1.0
        ctl[_K_DET_MS] = ctl[r + DET_SIZE]
        ctl[_K_DET_I] = d_tick
        ctl[_K_POPPED] += 1.0
        ring0 = (ring0 + 1) % ring_cap
        n_ring -= 1
    else:
        ctl[_K_NDET] = 0.0
    ctl[_K_RING0] = ring0
    ctl[_K_NRING] = n_ring
    return True


@njit(cache=True)
def kit_detection_nb(sk):  # pragma: no cover - compiled
    """The detection the kit's last period delivered: its numbers
    (``sim.sonar.fixlevel.DET_SIZE``, the layout of ``D_T`` ...), or an empty array when it
    delivered none (:meth:`Simulator.stretch_detection` makes the object)."""
    ctl = sk[SK_CTL]
    if ctl[_K_NDET] == 0.0:
        return ctl[0:0]
    o = np.int64(ctl[_K_DET])
    return ctl[o:o + DET_SIZE]


@njit(cache=True)
def send_tau_nb(sk, tau):  # pragma: no cover - compiled
    """``SimLink.send_tau(tau)`` in a stretch: the command X, Y, Z (N), N (N m), ``tau``
    (4,) float64, checked (4 finite numbers) and held as :meth:`Simulator.set_tau` holds it
    (:func:`hold_command_nb`, the one rule), its time (the simulator's now) into the kit's
    log (the link's commands' times). Returns 0, or :data:`SIM_TAU` (not finite) /
    :data:`SIM_SHORT` (the log full) having changed nothing."""
    X, Y, Z, N = tau[0], tau[1], tau[2], tau[3]
    if not math.isfinite(X + Y + Z + N):      # (set_tau's test; a finite overflow passes)
        if not (math.isfinite(X) and math.isfinite(Y) and math.isfinite(Z) and math.isfinite(N)):
            return SIM_TAU
    ctl = sk[SK_CTL]
    L = np.int64(ctl[_K_LOG])
    if L >= np.int64(ctl[_K_LOGCAP]):
        return SIM_SHORT
    log = _kit_parts(ctl)[4]
    hold_command_nb(sk[SK_CMD], ctl[_K_ARMED] != 0.0, X, Y, Z, N)
    log[L, 0] = _LOG_THRUSTERS
    log[L, 1] = np.int64(ctl[_K_K]) * np.int64(sk[SK_BUF][B_DTMS]) / 1000.0   # (VehicleModel.t)
    ctl[_K_LOG] = L + 1
    return 0


@njit(cache=True)
def kit_time_nb(sk):  # pragma: no cover - compiled
    """The simulator's time in a stretch, s (``SimLink.now``: k dt_ms / 1000)."""
    return np.int64(sk[SK_CTL][_K_K]) * np.int64(sk[SK_BUF][B_DTMS]) / 1000.0


def _vec(name: str, v: Any, n: int) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"{name}: expected {n} numbers, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains non-finite values {a.tolist()}")
    return a


class Simulator:
    """A vehicle, its world, its sensors and its sonar, stepped on integer-ms ticks.

    Parameters
    ----------
    params : dict
        Vehicle parameters (keys of :data:`sim.params.DEFAULT_PARAMS`; overrides allowed).
    world : sim.world.World
        Walls, floor, current (uniform, NED) and waves (a :mod:`sim.waves` field or None).
    eta0 : array-like, shape (6,)
        Initial pose of CO, NED m and rad.
    nu0 : array-like, shape (6,)
        Initial body velocity, m/s and rad/s.
    seed : int
        Root of every random stream (see module docstring).
    sensors_config : SensorConfig, dict or None
        For :class:`sim.sensors.SensorSuite` (None: its defaults). ``False``: no sensors.
    sonar_config : SonarConfig, dict or None
        For :class:`sim.sonar.SonarRenderer` (None: its defaults). ``False``: no sonar.
    dt : float or None
        Physics step, s (default 0.01 s, see :mod:`sim.dynamics`).
    thruster_lag : bool
        First-order thruster lag with time constant ``T_thr``.
    lever_arm : array-like, shape (3,)
        Sonar head position from CO, body frame, m.
    wave_point : str
        Where wave kinematics are evaluated: "mean" (default, low-pass filtered position:
        the linear orbit) or "body" (instantaneous position: adds the Stokes drift).
    thrusters : ThrusterShape or None
        Gain, deadband and forward/reverse asymmetry of the thrusters (None: ideal). The
        parameter ``thrust_gain`` multiplies its gain on every axis (:attr:`thrusters` holds
        the product).
    hull_length_m : float or None
        If set, wave kinematics are averaged over this hull length (sin(kL/2)/(kL/2) per
        component, :meth:`sim.waves.WaveComponents.averaged_over`), on top of the hull
        stations; normally None (the stations already integrate the loads over the hull).
    hull_stations : int
        Stations along the 0.7 m hull over which the wave loads are summed (strip theory,
        :func:`sim.dynamics.hull_stations`, docs/VEHICLE.md §5): waves from an angle load a sway
        force and a yaw moment. 1: a point body at CO (no wave moment).
    fidelity : str
        The sonar's fidelity (:data:`sim.fidelity.FIDELITIES`): "image" (default) renders
        frames for the engine's detector; "fix" draws the detector's results from the error
        statistics measured on the image path (:class:`sim.sonar.fixlevel.FixLevelSonar`,
        :class:`core.messages.SonarDetection`), without images.
    """

    def __init__(self, params: dict, world: World, eta0, nu0, seed: int,
                 sensors_config: Any = None, sonar_config: Any = None, dt: float | None = None,
                 thruster_lag: bool = True, lever_arm=SONAR_LEVER_ARM, wave_point: str = "mean",
                 thrusters: ThrusterShape | None = None, hull_length_m: float | None = None,
                 hull_stations: int = HULL_STATIONS, hull_radius_m: float = HULL_RADIUS_M,
                 hull_half_axis_m: float = HULL_HALF_AXIS_M, solid: bool = True,
                 fidelity: str = "image"):
        if not isinstance(world, World):
            raise ValueError(f"world: expected sim.world.World, got {type(world).__name__}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed: {seed!r} must be a non-negative int")
        self.params = make_params(params)
        self.world = world
        self.seed = int(seed)
        self.lever_arm = _vec("lever_arm", lever_arm, 3)
        children = np.random.SeedSequence(self.seed).spawn(len(RNG_STREAMS))
        self._rngs = {name: np.random.default_rng(ss) for name, ss in zip(RNG_STREAMS, children)}

        waves = world.waves
        if waves is None:
            comps = WaveComponents.calm()
        elif hasattr(waves, "realise"):
            comps = waves.realise(self._rngs["waves"])
        else:
            raise ValueError(f"world.waves: {type(waves).__name__} is not a sim.waves field")
        if waves is not None and abs(comps.depth_m - float(world.floor_depth)) > 0.01:
            warnings.warn(f"world.waves has water depth {comps.depth_m:g} m but world.floor_depth "
                          f"is {world.floor_depth:g} m; the wave kinematics use {comps.depth_m:g} m",
                          stacklevel=2)
        if hull_length_m is not None and len(comps.amp):
            comps = comps.averaged_over(hull_length_m)
        self.wave_components = comps
        self._model = VehicleModel(self.params, _vec("eta0", eta0, 6), _vec("nu0", nu0, 6), dt,
                                   thruster_lag=thruster_lag,
                                   current_ned=world.current.velocity_ned(), waves=comps,
                                   wave_point=wave_point, n_stations=hull_stations)
        self.dt = self._model.dt
        self.dt_ms = self._model.dt_ms
        self._tau_max = np.asarray(self.params["tau_max"], dtype=float)
        if thrusters is not None and not isinstance(thrusters, ThrusterShape):
            raise ValueError(f"thrusters: expected ThrusterShape, got {type(thrusters).__name__}")
        thrusters = thrusters or ThrusterShape()
        gain = float(self.params["thrust_gain"])
        if gain != 1.0:  # the true vehicle's thrust gain (sim.params) on every actuated axis
            thrusters = dataclasses.replace(thrusters, gain=tuple(g * gain for g in thrusters.gain))
        self.thrusters = thrusters
        self._thr_ideal = self.thrusters.ideal
        #: the command given, waiting and held, and its saturation flags (:data:`_C_IN` ...)
        self._cmd = np.zeros(_C_SIZE)
        self._cmd[_C_MAX:_C_MAX + 4] = self._tau_max
        self._armed = False

        from sim.fidelity import check_fidelity
        self.fidelity = check_fidelity(fidelity, "fidelity")
        self.sensors = self._make_sensors(sensors_config)
        self.sonar = self._make_sonar(sonar_config)
        if self.sonar is not None:
            period_ms = 1000.0 / float(self.sonar.rate_hz)
            self._sonar_period_ms = period_ms
            self._sonar_latency_ms = int(round(float(self.sonar.latency_s) * 1000.0))
            self._next_capture_ms = 0.0
        self._pending: deque[tuple[int, SonarFrame | SonarDetection]] = deque()
        self._out: list = []
        #: a scanning sonar (sim.scanning.ScanningSonar: a Ping360) in place of the imaging one, or None
        self.scanner = None
        from core.validate import bounded, flag
        self.hull_radius_m = bounded("hull_radius_m", hull_radius_m, 0.0, 2.0, lo_open=True, unit="m")
        self.hull_half_axis_m = bounded("hull_half_axis_m", hull_half_axis_m, 0.0, 5.0, unit="m")
        self.solid = flag("solid", solid)
        #: contact events: (t, obstacle, deepest penetration of the event m), in order
        self.contacts: list[list] = []
        self.deepest_penetration_m = 0.0
        self.contact_ticks = 0
        self._in_contact = False
        #: thruster fault (sim.faults): per-axis gain, stuck mask and stuck values (None: none)
        self._thr_fault: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._current0 = world.current.velocity_ned()
        self._obstacles = _obstacles(world, self.hull_radius_m, self.hull_half_axis_m)
        self._model._buf[B_FLOOR] = self._obstacles[4]
        self._rows = np.empty((2, 12))      # the states of one step call's ticks
        #: the stretch's kit made last, its own array and what it was made for (n, periods,
        #: faces, posts, the wave table, the depth port's wave components: :meth:`stretch_kit`)
        self._kit: tuple | None = None
        self._kit_ctl = np.zeros(0)
        self._kit_key: tuple = (0, 0, None, None, None, None, None)
        #: what the last kit left of the fix-level sonar in its array (:meth:`_fix_kit_in`)
        self._fix_left: list | None = None
        #: the capture tables asked last: (sonar, world, scanner, tables)
        self._cap_last: tuple = (None, None, None, None)
        self._state_view = self._model.x[0:12]
        self._state_view.flags.writeable = False
        self._after_ticks(self._model.k, self._model.x[0:12].reshape(1, 12))

    # ------------------------------------------------------------------ construction helpers
    def _make_part(self, cfg: Any, module: str, config: str, part: str, stream: str):
        """``sim.<module>.<part>(cfg, rng)`` seeded from random stream ``stream``; None when
        ``cfg`` is False; a dict ``cfg`` is read by ``<config>.from_dict``.

        Raises
        ------
        ImportError
            When ``sim.<module>`` cannot be imported (never a simulator silently built
            without its sonar or sensors): names the part and how to build without it.
        """
        if cfg is False:
            return None
        try:
            mod = importlib.import_module(f"sim.{module}")
        except ImportError as e:
            raise ImportError(f"simulator: cannot build its {module}: sim.{module} failed to import "
                              f"({e}); pass {module}_config=False for a simulator without one") from e
        if isinstance(cfg, dict):
            cfg = getattr(mod, config).from_dict(cfg)
        return getattr(mod, part)(cfg, self._rngs[stream])

    def _make_sensors(self, cfg: Any):
        return self._make_part(cfg, "sensors", "SensorConfig", "SensorSuite", "navigation")

    def _make_sonar(self, cfg: Any):
        if self.fidelity == "fix" and cfg is not False:
            from sim.sonar.config import SonarConfig
            from sim.sonar.fixlevel import FixLevelSonar
            if isinstance(cfg, dict):
                cfg = SonarConfig.from_dict(cfg)
            return FixLevelSonar(cfg, self._rngs["sonar"])
        return self._make_part(cfg, "sonar", "SonarConfig", "SonarRenderer", "sonar")

    def rng(self, name: str) -> np.random.Generator:
        """The generator of one named stream (:data:`RNG_STREAMS`)."""
        if name not in self._rngs:
            raise ValueError(f"unknown random stream {name!r}; known: {', '.join(RNG_STREAMS)}")
        return self._rngs[name]

    # ------------------------------------------------------------------ state
    @property
    def k(self) -> int:
        """Tick counter."""
        return self._model.k

    @property
    def t(self) -> float:
        """Simulation time, s (k dt)."""
        return self._model.t

    @property
    def eta(self) -> np.ndarray:
        """Pose of CO, NED (6,): x, y, z m; phi, theta, psi rad (psi wrapped to [-pi, pi))."""
        return self._model.x[0:6].copy()

    @property
    def nu(self) -> np.ndarray:
        """Body velocity over ground (6,): u, v, w m/s; p, q, r rad/s."""
        return self._model.x[6:12].copy()

    @property
    def state(self) -> np.ndarray:
        """Pose and body velocity in one copy (12,): :attr:`eta` then :attr:`nu`."""
        return self._model.x[0:12].copy()

    @property
    def state_view(self) -> np.ndarray:
        """:attr:`state` read in place: a read-only view (12,) of the simulator's own state,
        which changes as it steps (copy it to keep it; ``sonarservo run`` takes its values
        each tick as a list, ``tolist()``, without an array copy of its own)."""
        return self._state_view

    @property
    def nu_dot(self) -> np.ndarray:
        """Body acceleration d nu / dt at the current state and command (6,)."""
        self._settle()
        return self._model.derivative()[6:12]

    @property
    def thrust(self) -> np.ndarray:
        """Thrust actually produced in X, Y, Z (N), N (N m) (after the lag), shape (4,)."""
        if self._model.thruster_lag:
            return self._model.x[12:16].copy()
        self._settle()
        return self._model.tau6[list(ACTUATED)].copy()

    @property
    def tau_command(self) -> np.ndarray:
        """Held command after saturation and the arm state, X, Y, Z, N, shape (4,)."""
        self._settle()
        return self._cmd[_C_HELD:_C_HELD + 4].copy()

    @property
    def saturated(self) -> np.ndarray:
        """The axes X, Y, Z, N whose last command exceeded ``tau_max`` (bool, shape (4,))."""
        self._settle()
        return self._cmd[_C_SAT:_C_SAT + 4] != 0.0

    @property
    def thrust_target(self) -> np.ndarray:
        """What the thrusters are driven towards (command through :class:`ThrusterShape`),
        before the lag, shape (4,)."""
        self._settle()
        return self._model.tau6[list(ACTUATED)].copy()

    def sonar_pose(self) -> np.ndarray:
        """Pose of the sonar head (6,): CO position moved by the lever arm, same attitude."""
        return self._sonar_pose_at(self._model.x[0:6])

    def _sonar_pose_at(self, eta: np.ndarray) -> np.ndarray:
        """:meth:`sonar_pose` with CO at ``eta`` (6,)."""
        p = eta[0:3] + J1(eta[3:6]) @ self.lever_arm
        return np.concatenate([p, eta[3:6]])

    def wall_truth(self) -> WallTruth | None:
        """True distance and wall-relative yaw of the sonar point to ``world.nearest_wall_ahead``.

        Returns None when no wall is ahead.
        """
        return self._wall_truth_at(self.sonar_pose())

    def _wall_truth_at(self, ps: np.ndarray) -> WallTruth | None:
        """:meth:`wall_truth` with the sonar head at ``ps`` (6,)."""
        wall = self.world.nearest_wall_ahead(ps[:2], float(ps[5]))
        if wall is None:
            return None
        return WallTruth(wall.distance(ps[:2]), wall.relative_yaw(float(ps[5])))

    # ------------------------------------------------------------------ commands
    @property
    def armed(self) -> bool:
        """Thrusters armed. Disarmed always means zero thrust."""
        return self._armed

    @armed.setter
    def armed(self, value: bool) -> None:
        self.arm() if value else self.disarm()

    def arm(self) -> None:
        """Arm: the next :meth:`set_tau` takes effect (the held command stays zero until then)."""
        self._armed = True

    def disarm(self) -> None:
        """Disarm: command and produced thrust are zeroed at once (thrusters unpowered)."""
        self._armed = False
        self._cmd[_C_NEW:] = 0.0              # nothing waits, nothing held or saturated
        self._model.reset_thrust()

    def set_tau(self, tau4) -> None:
        """Set the X, Y, Z (N), N (N m) command, held from the next tick.

        Saturated per axis to ``tau_max`` before integration, then shaped by
        :attr:`thrusters`; ignored (zero) while disarmed. Checked here; with the ideal
        thrusters and no fault it waits in the simulator's command array and is clipped and
        held in the next step's compiled call (:func:`clip_command_nb`), or at once
        (:meth:`_settle`) when something reads it or what it drives (:attr:`tau_command`,
        :attr:`saturated`, :attr:`thrust_target`, :attr:`nu_dot`, :attr:`thrust` without a
        thruster lag), when :meth:`set_thruster_fault` is called, or by a step that is not the
        compiled call.

        Raises
        ------
        ValueError
            If ``tau4`` is not 4 finite numbers (the previous command then stays in force).
        """
        if type(tau4) is np.ndarray and tau4.dtype.char == "d" and tau4.shape == (4,):
            X, Y, Z, N = v = tau4.tolist()    # (_floats4's own test, written in place)
            if not math.isfinite(X + Y + Z + N):
                X, Y, Z, N = _floats4(v)      # its ValueError
        else:
            X, Y, Z, N = _floats4(tau4)
        # the command waits in cmd (hold_command_nb, the stretch's rule too): clip_command_nb
        # clips and holds it, in the compiled step before its ticks (step_ticks_nb) or here
        # with the thrusters' shape or a fault
        _hold_command(self._cmd, self._armed, X, Y, Z, N)
        if not self._armed:
            return
        if not self._thr_ideal or self._thr_fault is not None:
            self._settle()

    def _settle(self) -> None:
        """The waiting command (:meth:`set_tau`) clipped and held now (:func:`clip_command_nb`),
        then shaped by :attr:`thrusters` and a thruster fault into the thrust target (tau6),
        for what reads them between a command and the next step, and a step without the
        compiled call."""
        cmd = self._cmd
        if cmd[_C_NEW] == 0.0:
            return
        tau6 = self._model.tau6
        clip_command_nb(cmd, tau6)
        if self._thr_ideal and self._thr_fault is None:
            return
        sat = cmd[_C_HELD:_C_HELD + 4].copy()
        act = sat if self._thr_ideal else self.thrusters.apply(sat, self._tau_max)
        if self._thr_fault is not None:
            gain, stuck, value = self._thr_fault
            act = np.where(stuck, value, act * gain)
        tau6[list(ACTUATED)] = act

    # ------------------------------------------------------------------ faults (sim.faults)
    def set_thruster_fault(self, gain=None, stuck=None, value=None) -> None:
        """A thruster fault from the next :meth:`set_tau` on: per axis X, Y, Z, N the produced
        thrust target is ``gain`` x the shaped command, or ``value`` (N, N m) where ``stuck``.
        ``set_thruster_fault()`` clears it."""
        self._settle()                        # a command given before stays shaped as it was
        if gain is None and stuck is None:
            self._thr_fault = None
            return
        g = _vec("thruster fault gain", np.ones(4) if gain is None else gain, 4)
        st = np.asarray(np.zeros(4, bool) if stuck is None else stuck, dtype=bool).reshape(4)
        v = _vec("thruster fault value", np.zeros(4) if value is None else value, 4)
        self._thr_fault = (g, st, v)

    def set_current(self, current_ned=None) -> None:
        """The uniform current from now on, NED m/s (3,); None: back to the world's."""
        c = self._current0 if current_ned is None else _vec("current_ned", current_ned, 3)
        self._model.P[P_VC:P_VC + 3] = c

    # ------------------------------------------------------------------ stepping
    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics ticks, sampling sensors after each.

        The ticks' RK4 steps run in one compiled call (:func:`sim.dynamics.rk4_ticks_nb`) up
        to a tick that brings the hull within reach of an obstacle, whose contact is resolved
        before the next; each tick's sensors and sonar are then sampled on its own state (after
        its contact's projection) and time, in tick order, the sensors' of all the ticks in
        one call (they do not act on the physics). When no tick comes near an obstacle (the
        lockstep's every step but a contact's) the command waiting since :meth:`set_tau`
        (clipped and held), the ticks and the sensors' call are one compiled call,
        :func:`step_ticks_nb`, and the samples go out here when no sonar frame is captured or
        due in the step (else through :meth:`_after_ticks`).

        Raises
        ------
        FloatingPointError
            A step would leave the valid range (:meth:`sim.dynamics.VehicleModel.step`):
            the ticks before it are done and sampled, the state kept at that time.
        """
        if type(n) is not int and (isinstance(n, bool) or not isinstance(n, (int, np.integer))) \
                or n < 0:
            raise ValueError(f"step: n={n!r} must be a non-negative int")
        n = int(n)
        model = self._model
        if not self._armed:
            model.tau6[:] = 0.0
            self._cmd[_C_NEW] = 0.0           # (disarmed: no command waits)
        ob = self._obstacles                  # (_obstacle_rows, written in place)
        if ob[0] is not self.world or ob[1] != (self.hull_radius_m, self.hull_half_axis_m):
            self._obstacle_rows()             # (made again, the floor's into the buffer)
            ob = self._obstacles
        faces, posts = ob[2], ob[3]
        rows = self._rows
        if rows.shape[0] < n:
            rows = self._rows = np.empty((n, 12))
        buf, Wv = model._buf, model.Wv
        k_first, done_all = model.k + 1, 0    # the ticks done, their states in rows[:done_all]
        sensors = self.sensors
        if sensors is not None and n:
            # the physics ticks and, when nothing stopped them, the sensors' samples in one
            # compiled call (step_ticks_nb; the lockstep's every step)
            if sensors._world is not self.world:
                sensors.set_world(self.world)
            if rows.shape[0] != n:            # (step(1) in tests: the first n rows)
                rows = rows[:n]
            k = model.k
            done, near, failed, i, m, short = step_ticks_nb(
                self._cmd, buf, Wv, k, n, faces, posts, rows, self.dt_ms, sensors._st,
                sensors._sched, sensors._noise, sensors._out)
            if i >= 0:                        # every tick done, none near: as below, in short
                self._in_contact = False
                model.k = k + n
                samples = sensors.samples_after(k_first, self.dt_ms, rows, i, m, short)
                t_last = (k + n) * self.dt_ms   # the last tick's time, ms
                pending = self._pending
                if self.scanner is None and (self.sonar is None or (
                        t_last < self._next_capture_ms - 1e-9
                        and not (pending and pending[0][0] <= t_last))):
                    # no sonar frame captured or due in these ticks: the samples alone
                    if self._out:
                        self._out.extend(samples)
                    else:
                        self._out = samples
                    return
                self._after_ticks(k_first, rows, samples)
                return
            n, done_all = self._ticks_done(k, n, done, near, failed, rows, 0, k_first)
        else:
            self._settle()                    # the command the ticks hold
        while n:
            k = model.k
            done, near, failed = rk4_ticks_nb(buf, Wv, k, n, faces, posts,
                                              rows[done_all:] if done_all else rows)
            n, done_all = self._ticks_done(k, n, done, near, failed, rows, done_all, k_first)
        if done_all:                          # the sensors and sonar after the ticks, in order
            self._after_ticks(k_first, rows if done_all == rows.shape[0] else rows[:done_all])

    def _ticks_done(self, k: int, n: int, done: int, near: bool, failed: bool, rows: np.ndarray,
                    done_all: int, k_first: int) -> tuple[int, int]:
        """After :func:`sim.dynamics.rk4_ticks_nb` from tick ``k`` did ``done`` of ``n``
        ticks into ``rows[done_all:]``: the tick counter moved on, a tick near an obstacle's
        contact resolved (its state after the projection written into its row), a failed
        step raised (the ticks before it sampled). Returns the ticks left and done."""
        model = self._model
        n -= done
        m = done - 1 if near else done    # the states the RK4 steps left finite, where
        if m:                             # hull_contact would find nothing
            self._in_contact = False
            model.k = k + m
        if near:
            model.k += 1
            self._resolve_contact()
            rows[done_all + done - 1] = model.x[0:12]    # its state after the contact
        done_all += done
        if failed:
            if done_all:
                self._after_ticks(k_first, rows[:done_all])
            raise model.left_range()
        return n, done_all

    def _obstacle_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """The faces and posts :func:`sim.dynamics.near_obstacle_nb` tests, for the world and
        hull now."""
        ob = self._obstacles
        if ob[0] is not self.world or ob[1] != (self.hull_radius_m, self.hull_half_axis_m):
            ob = self._obstacles = _obstacles(self.world, self.hull_radius_m, self.hull_half_axis_m)
            self._model._buf[B_FLOOR] = ob[4]   # (the floor's, in the vehicle's buffer)
        return ob[2], ob[3]

    def _near_obstacle(self, x: float, y: float) -> bool:
        """CO (NED x, y, m) within the hull's reach of a wall's face plane or of a post
        (:func:`sim.dynamics.near_obstacle_nb`, the test each tick makes)."""
        return bool(near_obstacle_nb(float(x), float(y), *self._obstacle_rows()))

    def _resolve_contact(self) -> None:
        """Detect hull contact and, for solid walls, project it out (module docstring)."""
        x = self._model.x
        c = hull_contact(self.world, x, self.hull_radius_m, self.hull_half_axis_m)
        f = floor_contact(self.world, x, self.hull_radius_m, self.hull_half_axis_m)
        if c is None and f == 0.0:
            self._in_contact = False
            return
        self.contact_ticks += 1
        pen, obstacle = (f, "floor") if c is None or f > c.penetration_m else (c.penetration_m, c.obstacle)
        if not self._in_contact:
            self.contacts.append([self.t, obstacle, pen])
            self._in_contact = True
        elif pen > self.contacts[-1][2]:
            self.contacts[-1][2] = pen
        self.deepest_penetration_m = max(self.deepest_penetration_m, pen)
        if not self.solid:
            return
        if f > 0.0:   # the floor: CO lifted out, the velocity down into it lost
            x[2] -= f
            R = J1(x[3:6])
            v = R @ x[6:9]
            if v[2] > 0.0:
                v[2] = 0.0
                x[6:9] = R.T @ v
            if c is None:
                return
            c = hull_contact(self.world, x[0:6], self.hull_radius_m, self.hull_half_axis_m)
            if c is None:
                return
        for _ in range(3):  # a corner: a second obstacle may still overlap after the first push
            x[0:2] += c.normal * c.penetration_m
            R = J1(x[3:6])
            v = R @ x[6:9]
            vn = float(v[0:2] @ c.normal)
            if vn < 0.0:                  # moving into the obstacle: that component is lost
                v[0:2] -= vn * c.normal
                x[6:9] = R.T @ v
            c = hull_contact(self.world, x[0:6], self.hull_radius_m, self.hull_half_axis_m)
            if c is None:
                break

    def _after_ticks(self, k: int, rows: np.ndarray, samples: list | None = None) -> None:
        """Sample the sensors and the sonar after each of the physics ticks ``k``, ``k + 1``,
        ..., whose states' first 12 items are ``rows`` ((n, 12) float64, C-ordered), in tick
        order: the sensors' samples of all of them in one call
        (:meth:`sim.sensors.SensorSuite.sample_ticks`; ``samples``: already made, by the
        compiled step), a tick's sonar frames after its sensors' samples. (A compiled step
        without a sonar frame captured or due hands its samples on in :meth:`step`.)"""
        dt_ms, sensors, sonar, out = self.dt_ms, self.sensors, self.sonar, self._out
        if samples is None:
            samples = sensors.sample_ticks(k, dt_ms, rows, self.world) if sensors is not None else []
        n = rows.shape[0]
        pending = self._pending
        ends = sensors.tick_ends(n) if sensors is not None else [0] * n
        j, world = 0, self.world
        for i in range(n):
            t_ms = (k + i) * dt_ms            # the tick's time, whole ms (int(round(t * 1000)))
            e = ends[i]
            out.extend(samples[j:e])
            j = e
            if sonar is not None:
                if t_ms >= self._next_capture_ms - 1e-9:
                    self._capture(t_ms, rows[i])
                while pending and pending[0][0] <= t_ms:
                    out.append(pending.popleft()[1])
            if self.scanner is not None:
                out.extend(self.scanner.on_tick(t_ms / 1000.0, self._sonar_pose_at(np.array(rows[i, 0:6])),
                                                world))

    def _capture(self, t_ms: int, s: np.ndarray) -> None:
        """A sonar frame (or fix) captured at ``t_ms`` (ms) from the state ``s`` (12 floats),
        held for the sonar's latency."""
        pose = self._sonar_pose_at(np.array(s[0:6]))
        frame = self.sonar.render(t_ms / 1000.0, pose, self.world)   # t = k dt_ms / 1000, s
        if frame.truth is None:
            truth = self._wall_truth_at(pose)
            if truth is not None:
                frame = dataclasses.replace(frame, truth=truth)
        self._pending.append((t_ms + self._sonar_latency_ms, frame))
        while self._next_capture_ms <= t_ms + 1e-9:
            self._next_capture_ms += self._sonar_period_ms

    def set_sonar_rate(self, rate_hz: float) -> None:
        """Capture sonar frames at ``rate_hz`` from the next capture on (a head told to ping at
        another rate, sim.virtual.oculus); Hz > 0."""
        if self.sonar is None or not rate_hz > 0:
            raise ValueError(f"set_sonar_rate: {rate_hz!r} Hz needs a sonar and a rate > 0")
        self._sonar_period_ms = 1000.0 / float(rate_hz)

    def drain(self) -> list:
        """Samples produced since the last drain, in arrival order, each stamped with its
        measurement time (sonar frames: capture time; they arrive ``latency_s`` later)."""
        out, self._out = self._out, []
        return out

    # ------------------------------------------------------------------ the stretch
    def stretch_kit(self, n: int, stop_t: float = math.inf,
                    periods: int = STRETCH_PERIODS, sonar_windows=(),
                    deliver: bool = False) -> SimKit | None:
        """The arrays for a stretch of control periods of ``n`` physics ticks each
        (:func:`sim_tick_nb`, :func:`send_tau_nb`), or None where a stretch is not exact:
        no sensors, a scanning sonar, thrusters not ideal or a thruster fault (the shaped
        command is Python's, :meth:`_settle`), a depth port's wave head of waves that cannot
        be realised (the per-period path raises its error). The depth port's wave head
        (``SensorConfig.depth_wave_pressure``) is added in the kit's period as
        :meth:`sim.sensors.SensorSuite._depth_with_head` adds it (the one compiled rule,
        :func:`sim.waves.wave_pressure_head_nb`): a kit's depth rows are finished readings.

        The kit works on the simulator's own arrays from now until :meth:`end_stretch`
        (``SimLink.note_stretch``), which puts the tick counter and the rest of the
        simulator's Python state as the per-period path leaves them; in between nothing
        else may step or command the simulator. Its sensors' noise is drawn ahead here for
        ``periods`` periods (:meth:`sim.sensors.SensorSuite.draw_ahead`) and its log holds
        at least that many periods' rows and commands (a period past it returns
        :data:`SIM_SHORT`). The kit's own array is made again only when it needs more room or
        the world, the waves or the period changed; the kit (a tuple, :data:`SK_CTL` ...)
        is the one made last, refreshed. A period ending at or after ``stop_t`` (s) returns
        :data:`SIM_STOP` (a fault's next change: ``SimLink.stretch_kit``).

        At fix fidelity the kit captures and delivers the sonar's pings itself
        (:func:`sim_tick_nb`: rendered compiled, :func:`sim.sonar.fixlevel.capture_nb`, on
        draw_ahead`; the pings waiting for their delivery carried in and out); with
        ``deliver`` a period that delivers one holds it in the kit's detection slot
        (:func:`kit_detection_nb`, :meth:`stretch_detection`: the driver hands it to the
        engine) and logs its time for the link's sonar, without it such a period is refused
        (:data:`SIM_SONAR`, the ping Python's: the poll's sample). A ping captured
        in one of ``sonar_windows`` ((t0, t1) s: the fault injector's windows of the faults
        that drop or alter a detection) is delivered by Python (:data:`SIM_SONAR`), as is a
        ping the compiled render cannot take; a world or model it cannot take at all
        (:func:`sim.sonar.fixlevel.capture_tables` None) leaves the captures owed, as at
        image fidelity.

        Parameters
        ----------
        n : int
            Physics ticks a control period, >= 1.
        stop_t : float
            The kit's stop time, s.
        periods : int
            The periods the kit is made for, >= 1.
        sonar_windows : sequence of (float, float)
            Where a delivered detection is Python's (captured at t0 <= t < t1, s).
        deliver : bool
            The driver takes the kit's delivered detections (fix fidelity).
        """
        sensors = self.sensors
        if (sensors is None or self.scanner is not None or not self._thr_ideal
                or self._thr_fault is not None):
            return None
        last = self._kit_ctl
        if last.shape[0] and (last[_K_PERIODS] or last[_K_LOG] or last[_K_OWED]):
            raise RuntimeError("stretch_kit: the last kit was not ended (SimLink.note_stretch): "
                               "its periods, their samples' times or a capture would be lost")
        if sensors._world is not self.world:
            sensors.set_world(self.world)
        head = None
        if sensors._head:
            try:
                head = sensors.head_components(self.world)
            except ValueError:                # (the per-period path raises it at its sample)
                return None
        faces, posts = self._obstacle_rows()
        S = self._capture_tables()
        per_ms = self._sonar_period_ms if self.sonar is not None else 0.0
        key = self._kit_key
        if (key[0] != n or key[1] < periods or key[2] is not faces or key[3] is not posts
                or key[4] is not self._model.Wv or key[5] is not head
                or key[6] != (S is not None, per_ms)):
            n, periods = int(n), int(periods)
            if n < 1 or periods < 1:
                raise ValueError(f"stretch_kit: n={n} and periods={periods} must be >= 1")
            # (room for at least STRETCH_PERIODS: a shorter stretch's kit is the same array)
            self._kit_arena(n, max(periods, key[1], STRETCH_PERIODS), faces, posts, head,
                            S is not None, per_ms)
        sensors.draw_ahead(int(periods) * n * self.dt_ms)
        kit = self._kit
        cap_arr = S if S is not None else _NO_TABLES
        if (kit is None or kit[SK_NOISE] is not sensors._noise    # (noise drawn: a new array)
                or kit[SK_CAP] is not cap_arr):
            kit = self._kit = (self._kit_ctl, self._cmd, self._model._buf, sensors._st,
                               sensors._sched, sensors._noise, cap_arr)
        ctl = self._kit_ctl
        ctl[_K_K] = self._model.k
        ctl[_K_ARMED] = 1.0 if self._armed else 0.0
        cap, due, per, lat = self._sonar_times()
        ctl[_K_CAP_MS], ctl[_K_DUE_MS], ctl[_K_SONAR_PER], ctl[_K_LAT_MS] = cap, due, per, lat
        ctl[_K_OWED] = 0.0
        ctl[_K_STOP_T] = stop_t
        ctl[_K_PERIODS] = ctl[_K_M] = ctl[_K_LOG] = 0.0
        ctl[_K_FIX] = 0.0
        ctl[_K_NDET] = 0.0
        if S is not None:
            self._fix_kit_in(ctl, periods * n * self.dt_ms, sonar_windows)
            ctl[_K_DELIVER] = 1.0 if deliver else 0.0
        return kit

    def _capture_tables(self) -> np.ndarray | None:
        """The fix-level sonar's capture tables for the world now
        (:meth:`sim.sonar.fixlevel.FixLevelSonar.tables_for`), or None: another sonar or
        none, a scanning one, a world or model the compiled render cannot take."""
        last = self._cap_last
        if last[0] is self.sonar and last[1] is self.world and last[2] is self.scanner:
            return last[3]
        sonar = self.sonar
        S = (sonar.tables_for(self.world) if type(sonar) is FixLevelSonar and self.scanner is None
             else None)
        self._cap_last = (sonar, self.world, self.scanner, S)
        return S

    def _fix_kit_in(self, ctl: np.ndarray, span_ms: float, windows) -> None:
        """The fix-level sonar's state put into a new kit's own array (:data:`_K_FIX` ...):
        the lever arm, the pings' draws for ``span_ms`` of periods drawn ahead, the pings
        waiting for their delivery (their numbers and times), the fault windows; the kit
        captures only when all of it fits (else its captures are owed: image fidelity's
        way). What the last kit left there and nothing changed since (the same pings
        waiting, the same draws not taken, the same windows and lever arm: ``_fix_left``)
        is kept, not written again."""
        pending = self._pending
        left = self._fix_left
        sonar = self.sonar
        if left is None or left[0] is not ctl:
            left = self._fix_left = [ctl, None, None, -1, None, None]
        # (left: the array, the pings' objects in the ring, the draws' array and the index
        # of the kit's first row in it, the windows, the lever arm)
        objs = left[1]
        if objs is None or len(objs) != len(pending) or any(
                o is not p[1] for o, p in zip(objs, pending)):
            ring, ring_cap = int(ctl[_K_RING]), int(ctl[_K_RINGCAP])
            if len(pending) > ring_cap:
                return
            for j, (due, det) in enumerate(pending):
                r = ring + j * _RING_W
                if not detection_numbers(det, ctl[r:r + DET_SIZE]):
                    left[1] = None
                    return
                ctl[r + DET_SIZE] = due
            ctl[_K_RING0], ctl[_K_NRING] = 0.0, len(pending)
            left[1] = [p[1] for p in pending]
        need = int(span_ms // self._sonar_period_ms) + 2
        drawn = int(ctl[_K_DRAWN])
        if (left[2] is not sonar._ahead or left[3] + drawn != sonar._ahead_at
                or int(ctl[_K_NDRAWS]) - drawn < min(need, int(ctl[_K_NDRAWS_CAP]))):
            rows = sonar.draw_ahead(need)
            nd = min(rows.shape[0], int(ctl[_K_NDRAWS_CAP]))
            d = int(ctl[_K_DRAWS])
            ctl[d:d + nd * DRAW_WIDTH] = rows[:nd].ravel()
            ctl[_K_NDRAWS], ctl[_K_DRAWN] = nd, 0.0
            left[2], left[3] = sonar._ahead, sonar._ahead_at
        if windows is not left[4]:
            wins = list(windows)
            if len(wins) > int(ctl[_K_WINCAP]):
                return
            w = int(ctl[_K_WIN])
            for i, (t0, t1) in enumerate(wins):
                ctl[w + 2 * i], ctl[w + 2 * i + 1] = float(t0), float(t1)
            ctl[_K_NWIN] = len(wins)
            left[4] = windows
        if self.lever_arm is not left[5]:
            ctl[_K_LEVER:_K_LEVER_END] = self.lever_arm
            left[5] = self.lever_arm
        ctl[_K_POPPED] = 0.0
        ctl[_K_FIX] = 1.0

    def _fix_kit_out(self, ctl: np.ndarray) -> None:
        """A kit's fix-level sonar state back in the simulator's Python state as the
        per-period path leaves it: the draws its pings took taken, the next capture's time,
        the pings waiting for their delivery (those the kit rendered made the objects the
        render makes; those it was given kept). The ring and the draws stay in the kit's
        array for the next kit (:meth:`_fix_kit_in`)."""
        ctl[_K_FIX] = 0.0
        left = self._fix_left
        sonar = self.sonar
        drawn = int(ctl[_K_DRAWN])
        sonar.take_ahead(drawn - (sonar._ahead_at - left[3]))   # (those not taken yet)
        self._next_capture_ms = float(ctl[_K_CAP_MS])
        popped, n_ring = int(ctl[_K_POPPED]), int(ctl[_K_NRING])
        objs = left[1]
        kept = objs[popped:] if popped < len(objs) else []
        if popped == 0 and n_ring == len(objs):
            return                            # (no ping delivered or captured)
        ring, ring_cap, r0 = int(ctl[_K_RING]), int(ctl[_K_RINGCAP]), int(ctl[_K_RING0])
        for j in range(len(kept), n_ring):    # the kit's own pings: their objects
            r = ring + ((r0 + j) % ring_cap) * _RING_W
            kept.append(detection_of(ctl[r:r + DET_SIZE]))
        pending = self._pending
        for _ in range(min(popped, len(pending))):
            pending.popleft()
        for j in range(len(pending), n_ring):
            r = ring + ((r0 + j) % ring_cap) * _RING_W
            pending.append((int(ctl[r + DET_SIZE]), kept[j]))
        left[1] = kept

    def stretch_detection(self, sk: SimKit) -> SonarDetection | None:
        """The detection the kit's last period delivered (:func:`kit_detection_nb`) as the
        :class:`core.messages.SonarDetection` the per-period path's poll hands the engine
        (field for field; the link's fault filter passes it as it is: the kit delivers no
        ping captured in a fault window), or None when it delivered none. The driver hands
        it to the engine (the kit's period is done: no poll will)."""
        d = kit_detection_nb(sk)
        return detection_of(d) if d.shape[0] else None

    def _kit_arena(self, n: int, periods: int, faces: np.ndarray, posts: np.ndarray,
                   head: WaveComponents | None, fix: bool = False, per_ms: float = 0.0) -> None:
        """The kit's own array for periods of ``n`` ticks, ``periods`` of them (:data:`_K_K`
        ...): the wave table, faces, posts and the depth port's wave components (``head``)
        copied in, room for the states and the log; with the fix-level sonar's capture
        (``fix``; ``per_ms`` its capture period), room for the pings' draws, the pings held,
        the detection delivered and the fault windows."""
        sensors = self.sensors
        sched, st, Wv = sensors._sched, sensors._st, self._model.Wv
        per = sum(n * self.dt_ms // int(p) + 1 for p in sched[:, 0].tolist() if p)
        cap = periods * (per + 2)                # (a period's rows, its command, a delivery)
        at = _K_SNAP + B_TAU + 6 + _C_SIZE + st.shape[0] + sched.size
        n_draws = ring_cap = 0
        if fix:
            n_draws = int(periods * n * self.dt_ms // per_ms) + 2
            ring_cap = int(self._sonar_latency_ms // per_ms) + int(n * self.dt_ms // per_ms) + 3
        parts = [(_K_WV, _K_NWV, Wv), (_K_FACES, _K_NFACES, faces), (_K_POSTS, _K_NPOSTS, posts),
                 (_K_STATES, _K_N, np.zeros((n, 12))), (_K_LOGAT, _K_LOGCAP, np.zeros((cap, 2))),
                 (_K_HEAD, _K_NHEAD, np.zeros((0, 6)) if head is None else head.table()),
                 (_K_DRAWS, _K_NDRAWS_CAP, np.zeros((n_draws, DRAW_WIDTH))),
                 (_K_RING, _K_RINGCAP, np.zeros((ring_cap, _RING_W))),
                 (_K_DET, _K_NDET, np.zeros((1, DET_SIZE))),
                 (_K_WIN, _K_WINCAP, np.zeros((_WIN_MAX if fix else 0, 2)))]
        ctl = np.zeros(at + sum(p[2].size for p in parts))
        for where, count, a in parts:
            ctl[where], ctl[count] = at, a.shape[0]
            ctl[at:at + a.size] = a.ravel()
            at += a.size
        ctl[_K_HEAD_H] = math.nan if head is None else float(head.depth_m)
        ctl[_K_NDET] = 0.0
        self._kit_ctl, self._kit = ctl, None
        self._kit_key = (n, periods, faces, posts, Wv, head, (fix, per_ms))

    def stretch_bound(self, period: float, deliver: bool = False) -> int:
        """The control periods of ``period`` s from now that a stretch may run before the
        sonar stops it (:func:`sonar_bound_nb`, :func:`sim_tick_nb`'s rule: a frame's
        delivery is a Python period, :meth:`_after_ticks`; a capture is owed by the kit and
        rendered at its end); 0 with a scanning sonar or no sensors, a large number (2**31)
        with no sonar. With the fix-level sonar's compiled capture the kit captures its pings
        (:meth:`stretch_kit`): only the next delivery bounds it (the periods ending before
        it), and nothing with ``deliver`` (the kit delivers too)."""
        n = round(period * 1000.0 / self.dt_ms)
        if self.scanner is not None or self.sensors is None or n < 1:
            return 0
        cap, due, per, lat = self._sonar_times()
        if self._capture_tables() is not None:   # (fix fidelity: the kit's own pings)
            if deliver:
                return 2 ** 31
            k, dt_ms = self._model.k, self.dt_ms
            if cap != math.inf:               # the next capture's tick, and its delivery
                i = max(k + 1, int(math.ceil((cap - 1e-9) / dt_ms)))
                while i > k + 1 and (i - 1) * dt_ms >= cap - 1e-9:
                    i -= 1
                while not i * dt_ms >= cap - 1e-9:
                    i += 1
                due = min(due, i * dt_ms + lat)
            return _periods_before(k, n, dt_ms, due)
        return sonar_bound_nb(self._model.k, n, self.dt_ms, cap, due, per, lat, 2 ** 31)

    def _sonar_times(self) -> tuple[float, float, float, float]:
        """The next capture's time, the first pending delivery's, the capture period and the
        latency, ms (inf, inf, 0, 0 without a sonar; the delivery inf with none pending)."""
        pending = self._pending
        due = float(pending[0][0]) if pending else math.inf
        if self.sonar is None:
            return math.inf, due, 0.0, 0.0
        return (float(self._next_capture_ms), due, float(self._sonar_period_ms),
                float(self._sonar_latency_ms))

    def end_stretch(self, sk: SimKit) -> np.ndarray:
        """A stretch's end (or break) on the kit ``sk``: the simulator's Python state as the
        per-period path leaves it (the tick counter, no contact after a period done, the
        sensors' rows of the last period, the sonar's capture a period owed rendered from its
        tick's state: :meth:`_capture`, the frame held for its delivery; the sonar's stream
        drawn by nothing else, its draws are the per-period path's; at fix fidelity the
        draws the kit's pings took, the next capture's time and the pings still held); the kit is ended (every later period returns
        :data:`SIM_STOP`). Returns the kit's log rows ((L, 2): device, time s) for the
        link's health, and empties it."""
        ctl = sk[SK_CTL]
        if ctl[_K_PERIODS]:
            self._model.k = int(ctl[_K_K])
            self._in_contact = False
            self.sensors._m = int(ctl[_K_M])
            ctl[_K_PERIODS] = 0.0
        if ctl[_K_OWED]:                      # the capture a period owed, rendered now
            ctl[_K_OWED] = 0.0
            self._capture(int(ctl[_K_OWE_T]), ctl[_K_OWE_X:_K_OWE_X + 12].copy())
        if ctl[_K_FIX]:                       # the pings' draws, next capture and queue
            self._fix_kit_out(ctl)
        ctl[_K_STOP_T] = -math.inf
        L = int(ctl[_K_LOG])
        ctl[_K_LOG] = 0.0
        a = int(ctl[_K_LOGAT])
        return ctl[a:a + 2 * L].reshape(L, 2)


def _periods_before(k: int, n: int, dt_ms: int, limit: float) -> int:
    """The periods j = 1, 2, ... of ``n`` ticks from tick ``k`` whose last tick's time
    ``(k + j n) dt_ms`` (ms) is before ``limit`` (ms), counted while they are (2**31 for
    an infinite limit)."""
    if limit == math.inf:
        return 2 ** 31
    step = n * dt_ms
    j = max(0, int((limit - k * dt_ms) // step))
    while j > 0 and not (k + j * n) * dt_ms < limit:
        j -= 1
    while (k + (j + 1) * n) * dt_ms < limit:
        j += 1
    return j
