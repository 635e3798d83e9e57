"""The autopilot of the virtual vehicle: a MAVLink 2 vehicle that ground stations take for an
ArduSub (4.5 parameter names), with ArduSub's failsafes, parameter protocol, message rates and
routing (docs/PROTOCOLS.md §5, docs/HARDWARE.md "A ground station beside the core")."""
from __future__ import annotations

import math
import select
import struct
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from core.drivers.mavlink import (ARDUSUB_MODES, GCS_SYSID, NEUTRAL, ManualScaling, mavlink,
                                  mavlink2_connection, read_arrived)

#: The parameters the vehicle models: ArduSub 4.5 name -> (MAV_PARAM_TYPE, default). The FS_*
#: actions are the ones :meth:`MavlinkVehicle._failsafes` carries out; JS_GAIN_DEFAULT (clamped
#: to JS_GAIN_MIN..JS_GAIN_MAX) is the pilot gain at boot, as on ArduSub.
PARAMS: dict[str, tuple[int, float]] = {
    "FS_GCS_ENABLE": (mavlink.MAV_PARAM_TYPE_INT8, 2.0),     # 0 off, 1 warn, 2 disarm, 3 depth hold, 4 surface
    "FS_GCS_TIMEOUT": (mavlink.MAV_PARAM_TYPE_REAL32, 5.0),  # s
    "FS_PILOT_INPUT": (mavlink.MAV_PARAM_TYPE_INT8, 2.0),    # 0 off, 1 warn, 2 disarm
    "FS_PILOT_TIMEOUT": (mavlink.MAV_PARAM_TYPE_REAL32, 3.0),  # s
    "JS_GAIN_DEFAULT": (mavlink.MAV_PARAM_TYPE_REAL32, 0.5),
    "JS_GAIN_MAX": (mavlink.MAV_PARAM_TYPE_REAL32, 1.0),
    "JS_GAIN_MIN": (mavlink.MAV_PARAM_TYPE_REAL32, 0.25),
    "JS_GAIN_STEPS": (mavlink.MAV_PARAM_TYPE_INT8, 4.0),
    "JS_THR_GAIN": (mavlink.MAV_PARAM_TYPE_REAL32, 1.0),
    "RC_OVERRIDE_TIME": (mavlink.MAV_PARAM_TYPE_REAL32, 3.0),  # s an RC override holds
    "SYSID_MYGCS": (mavlink.MAV_PARAM_TYPE_INT16, float(GCS_SYSID)),
    "SYSID_THISMAV": (mavlink.MAV_PARAM_TYPE_INT16, 1.0),
}
#: Integer parameter types and their ranges: PARAM_SET constrains a value to its type's range
#: and rounds it, as ArduPilot's AP_Param::set_float does.
_INT_RANGES = {mavlink.MAV_PARAM_TYPE_INT8: (-128, 127), mavlink.MAV_PARAM_TYPE_INT16: (-32768, 32767),
               mavlink.MAV_PARAM_TYPE_INT32: (-2 ** 31, 2 ** 31 - 1), mavlink.MAV_PARAM_TYPE_UINT8: (0, 255),
               mavlink.MAV_PARAM_TYPE_UINT16: (0, 65535), mavlink.MAV_PARAM_TYPE_UINT32: (0, 2 ** 32 - 1)}
#: MAV_CMD_SET_MESSAGE_INTERVAL's interval as ArduPilot's GCS_MAVLINK::set_message_interval
#: takes it: below 1000 us it is 1 ms (not squashed to zero), above 60 s it is 60 s.
INTERVAL_MIN_S, INTERVAL_MAX_S = 1e-3, 60.0
#: A failure in the vehicle's MAVLink thread is alerted (STATUSTEXT) at most this often per
#: kind, s; every one is counted (``faults``) and kept in ``events``.
FAULT_ALERT_S = 1.0

#: Messages sent unasked, with ArduSub's default rates (Hz, as the SITL build of
#: docs/HARDWARE.md streams them on SERIAL0 and SERIAL1 alike: SYSTEM_TIME and BATTERY_STATUS,
#: the EXTRA3 group, at 3 Hz like GLOBAL_POSITION_INT; tests/test_ardusub_sitl.py compares).
DEFAULT_RATES_HZ = {"HEARTBEAT": 1.0, "ATTITUDE": 10.0, "VFR_HUD": 10.0, "GLOBAL_POSITION_INT": 3.0,
                    "SYS_STATUS": 2.0, "SCALED_PRESSURE": 2.0, "SCALED_PRESSURE2": 2.0,
                    "SERVO_OUTPUT_RAW": 2.0, "RC_CHANNELS": 2.0, "SYSTEM_TIME": 3.0,
                    "BATTERY_STATUS": 3.0}
#: REQUEST_DATA_STREAM groups, as ArduPilot maps them (MAV_DATA_STREAM_ALL = every group).
STREAMS = {mavlink.MAV_DATA_STREAM_RAW_SENSORS: ("SCALED_PRESSURE", "SCALED_PRESSURE2"),
           mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS",),
           mavlink.MAV_DATA_STREAM_RC_CHANNELS: ("SERVO_OUTPUT_RAW", "RC_CHANNELS"),
           mavlink.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT",),
           mavlink.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
           mavlink.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
           mavlink.MAV_DATA_STREAM_EXTRA3: ("SYSTEM_TIME", "BATTERY_STATUS")}
#: Modes whose behaviour is modelled (MANUAL_CONTROL straight to thrust); others are refused.
MODELLED_MODES = (mavlink.SUB_MODE_MANUAL,)
#: ArduSub's RC input map (RCMAP_*), 1-based channel numbers.
RC_THROTTLE, RC_YAW, RC_FORWARD, RC_LATERAL = 3, 4, 5, 6
#: Reported firmware: ArduSub 4.5.0, official (AUTOPILOT_VERSION.flight_sw_version).
FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (0 << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
#: Vectored frame mix (ArduSub's 6DOF "vectored" frame, roll and pitch columns left out):
#: thruster i = sum of (forward, lateral, yaw, throttle) * row i, shape (6, 4).
VECTORED_MIX = np.array([[1, -1, 1, 0], [1, 1, -1, 0], [-1, -1, -1, 0], [-1, 1, 1, 0],
                         [0, 0, 0, -1], [0, 0, 0, -1]], dtype=float)


def _cast(v: float, lo: int, hi: int) -> int | None:
    """A COMMAND_LONG float parameter as ArduSub's C cast to an integer field reads it
    (truncated towards zero), or None where no cast can honour it: NaN, +-inf, or outside
    the field's range [lo, hi] (a C cast of those is undefined; the vehicle refuses them)."""
    if not (math.isfinite(v) and lo - 1 < v < hi + 1):
        return None
    return int(v)


def _is(v: float, x: float) -> bool:
    """ArduPilot's is_equal for a float parameter: within FLT_EPSILON (False for NaN)."""
    return abs(v - x) < 1.1920929e-07


@dataclass
class _Endpoint:
    """One MAVLink channel of the vehicle, with its own message rates (ArduPilot's SRn_*)."""

    url: str
    conn: object
    intervals: dict = field(default_factory=lambda: {k: 1.0 / v for k, v in DEFAULT_RATES_HZ.items()})
    due: dict = field(default_factory=dict)
    sent: dict = field(default_factory=dict)


class MavlinkVehicle:
    """ArduSub-like MAVLink 2 vehicle side (docs/PROTOCOLS.md §5) on one or more UDP endpoints.

    What a ground station sees (QGroundControl, MAVProxy): HEARTBEAT at 1 Hz as
    ``MAV_TYPE_SUBMARINE``, ``MAV_AUTOPILOT_ARDUPILOTMEGA``, base_mode as ArduSub's (custom
    mode, stabilise and manual-input flags, armed), custom_mode the mode; the messages of
    :data:`DEFAULT_RATES_HZ` at those rates, changed per endpoint by REQUEST_DATA_STREAM
    (:data:`STREAMS`) and MAV_CMD_SET_MESSAGE_INTERVAL (and read by GET_MESSAGE_INTERVAL);
    AUTOPILOT_VERSION and any of those messages on MAV_CMD_REQUEST_MESSAGE; the parameter
    protocol for :data:`PARAMS` (PARAM_REQUEST_LIST streams them all, PARAM_REQUEST_READ by name
    or index, PARAM_SET stores and echoes PARAM_VALUE on every endpoint; unknown names get no
    reply, as on ArduPilot); COMMAND_LONG addressed to it or broadcast (target 0) answered with
    COMMAND_ACK: arm/disarm, DO_SET_MODE and legacy SET_MODE (MANUAL only; other modes FAILED
    with a STATUSTEXT, no custom-mode flag DENIED), the message-rate commands; anything else
    UNSUPPORTED.

    Command values it cannot honour are refused with the result ArduSub's GCS_MAVLink code
    gives (GCS_Common.cpp), never raised: ARM_DISARM param1 other than exactly 1 or 0
    UNSUPPORTED; DO_SET_MODE a base mode that is not a whole number 0-255 DENIED, a custom
    mode that is not one of its modes (NaN, inf, negative, beyond 32 bits) FAILED;
    SET_MESSAGE_INTERVAL an id it does not stream or an interval below -1 us (NaN, inf too)
    DENIED, an interval under 1000 us taken as 1 ms and over 60 s as 60 s (as ArduPilot's
    set_message_interval); GET_MESSAGE_INTERVAL an id it does not stream
    MESSAGE_INTERVAL 0 ("not available") and FAILED, ids beyond 16 bits likewise, NaN or inf
    FAILED; REQUEST_MESSAGE an id it cannot send FAILED; REQUEST_AUTOPILOT_CAPABILITIES
    param1 other than 1 FAILED. Integer parameters set by PARAM_SET are constrained to their
    type's range and rounded (AP_Param::set_float); NaN and inf are ignored.

    A failure in its MAVLink thread (a handler or a periodic message that raised) never
    stops the thread: it is counted (``faults``), kept in ``events``, written to the log
    (``log``, stderr by default) and alerted as STATUSTEXT "Vehicle fault: ..." (severity
    ERROR) on every endpoint, the core's and the ground station's (at most once per
    :data:`FAULT_ALERT_S` per kind), and the thread goes on with the next message.

    Pilot input, as on ArduSub: MANUAL_CONTROL (x, y, z, r) becomes RC input (forward,
    lateral, throttle, yaw at 1500 +- 400 us times the pilot gain; throttle times JS_THR_GAIN
    too) and RC_CHANNELS_OVERRIDE sets the channels directly (0 or 65535: released); both only
    from sysid SYSID_MYGCS and both hold for RC_OVERRIDE_TIME. Thrust: ``tau`` = full scale *
    (pwm - 1500) / 400 per axis (throttle: up is -Z), zero when disarmed.

    Failsafes (ArduSub's, each acting once when it triggers, cleared when its input returns):
    pilot input (no MANUAL_CONTROL or RC override for FS_PILOT_TIMEOUT, timed from boot whether
    armed or not): neutral, then FS_PILOT_INPUT 1 warns ("Lost manual control"), 2 disarms;
    GCS (no HEARTBEAT, MANUAL_CONTROL or RC override from SYSID_MYGCS for FS_GCS_TIMEOUT once
    one has been seen, armed): FS_GCS_ENABLE 1 warns ("MYGCS: 255, heartbeat lost"), 2 disarms,
    3 and 4 (depth hold, surface: modes not modelled here) disarm, as ArduSub does when the
    mode change fails.

    Routing (a ground station beside the core): every message one endpoint receives that is
    not addressed to this vehicle alone (no target, target 0 or another system) is forwarded
    to the other endpoints, as ArduPilot's MAVLink routing does, so both see each other's
    HEARTBEAT, STATUSTEXT, DISTANCE_SENSOR and NAMED_VALUE_FLOAT. A message carrying the
    vehicle's own sysid and compid is neither forwarded nor handled (``own_dropped``), as
    ArduPilot's check_and_forward takes it for a loop: a HEARTBEAT spoofing the vehicle on
    one port does not reach the other.

    Parameters
    ----------
    url : str or sequence of str
        pymavlink connection strings, e.g. ``udpout:127.0.0.1:14550``; one endpoint each.
    scaling : ManualScaling
        Thrust at full stick and pilot gain 1, N and N m (the vehicle's thrust authority).
    signing_key : bytes or None
        32-byte key: sign outgoing, reject unsigned incoming.
    pilot_timeout_s, gcs_timeout_s, js_gain : float
        FS_PILOT_TIMEOUT, FS_GCS_TIMEOUT and JS_GAIN_DEFAULT at boot.
    home : (lat_deg, lon_deg)
        Where GLOBAL_POSITION_INT puts the vehicle at north = east = 0.
    clock : callable
        Monotonic time, s, on which the messages are paced and stamped and the failsafes are
        judged (tests pass a hand-moved clock). ``checked_t`` is the last time the failsafes
        were judged at; ``manual_t`` the arrival stamps of the last 100 MANUAL_CONTROL messages.
    log : callable or None
        Where the vehicle's own log lines go (one str each); None: stderr.
    """

    def __init__(self, url: str | Sequence[str], *, sysid: int = 1, compid: int = 1,
                 gcs_sysid: int = GCS_SYSID, scaling: ManualScaling | None = None,
                 signing_key: bytes | None = None, pilot_timeout_s: float = 3.0,
                 gcs_timeout_s: float = 5.0, js_gain: float = 0.5,
                 p_atm_bar: float = 1.01325, rho: float = 1000.0,
                 initial_mode: int = mavlink.SUB_MODE_MANUAL,
                 home: tuple[float, float] = (33.8103, -118.3939),
                 clock: Callable[[], float] = time.monotonic,
                 log: Callable[[str], None] | None = None) -> None:
        self.clock = clock
        self._log = log or (lambda line: print(f"sonarservo vehicle: autopilot: {line}",
                                               file=sys.stderr, flush=True))
        self.sysid = sysid
        self.compid = compid
        self.scaling = scaling or ManualScaling()
        self.p_atm_bar = p_atm_bar
        self.rho = rho
        self.home = home
        urls = [url] if isinstance(url, str) else list(url)
        if not urls:
            raise ValueError("MavlinkVehicle: at least one endpoint url is needed")
        self.endpoints: list[_Endpoint] = []
        try:
            for u in urls:
                conn = mavlink2_connection(u, source_system=sysid, source_component=compid)
                if signing_key is not None:
                    conn.setup_signing(bytes(signing_key), sign_outgoing=True)
                self.endpoints.append(_Endpoint(u, conn))
        except Exception:
            for ep in self.endpoints:
                ep.conn.close()
            raise
        self.conn = self.endpoints[0].conn
        self.params = {k: v for k, (_, v) in PARAMS.items()}
        self.params.update(SYSID_MYGCS=float(gcs_sysid), SYSID_THISMAV=float(sysid),
                           FS_PILOT_TIMEOUT=float(pilot_timeout_s), FS_GCS_TIMEOUT=float(gcs_timeout_s),
                           JS_GAIN_DEFAULT=float(js_gain))
        p = self.params
        self.gain = min(p["JS_GAIN_MAX"], max(p["JS_GAIN_MIN"], p["JS_GAIN_DEFAULT"]))  # at boot
        self._lock = threading.Lock()
        self._t0 = clock()
        self.armed = False
        self.manual = NEUTRAL
        self.manual_count = 0
        self.manual_rejected = 0
        self.rc_override_count = 0
        self.rc: dict[int, tuple[float, float]] = {}  # channel -> (pwm us, arrival t)
        self.last_manual_t = -math.inf
        self.last_pilot_t = self._t0  # ArduSub times pilot input from boot
        self.manual_t: deque[float] = deque(maxlen=100)
        self.checked_t = -math.inf
        #: the last time its periodic messages (heartbeat, streams) were sent up to
        self.sent_t = -math.inf
        self.last_gcs_hb_t = -math.inf
        self.gcs_seen = False
        self.failsafe = ""
        self._fs_pilot = False
        self._fs_gcs = False
        self.custom_mode = initial_mode
        #: no message of this name (upper case) is sent before its time (:meth:`inject_gap`)
        self.quiet_until: dict[str, float] = {}
        self.events: deque[tuple[float, str]] = deque(maxlen=1000)
        self.forwarded = 0
        #: failures in the MAVLink thread (each logged, alerted, and gone past), and frames
        #: pymavlink could not decode or whose signature it rejected
        self.faults = 0
        self.rejected = 0
        #: messages that came in with this vehicle's own sysid and compid (dropped, as ArduPilot)
        self.own_dropped = 0
        self._fault_alert_t: dict[str, float] = {}
        self.state = dict(phi=0.0, theta=0.0, psi=0.0, p=0.0, q=0.0, r=0.0, depth=0.0, temp=15.0,
                          u=0.0, v=0.0, w=0.0, north=0.0, east=0.0)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="mav-vehicle", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ parameters as attributes
    @property
    def gcs_sysid(self) -> int:
        return int(self.params["SYSID_MYGCS"])

    @property
    def pilot_timeout_s(self) -> float:
        return self.params["FS_PILOT_TIMEOUT"]

    @pilot_timeout_s.setter
    def pilot_timeout_s(self, v: float) -> None:
        self.params["FS_PILOT_TIMEOUT"] = float(v)

    @property
    def gcs_timeout_s(self) -> float:
        return self.params["FS_GCS_TIMEOUT"]

    @gcs_timeout_s.setter
    def gcs_timeout_s(self, v: float) -> None:
        self.params["FS_GCS_TIMEOUT"] = float(v)

    # ------------------------------------------------------------------ vehicle state
    def _pwm(self, now: float) -> dict[int, float]:
        """RC input per channel, us: the live overrides, 1500 elsewhere."""
        hold = self.params["RC_OVERRIDE_TIME"]
        return {ch: (pwm if now - t <= hold else 1500.0) for ch, (pwm, t) in self.rc.items()}

    def tau(self) -> np.ndarray:
        """Commanded tau (X, Y, Z, N), N and N m, shape (4,); zero when disarmed."""
        with self._lock:
            if not self.armed:
                return np.zeros(4)
            pwm = self._pwm(self.clock())
        s = self.scaling

        def axis(ch: int) -> float:
            return (min(1900.0, max(1100.0, pwm.get(ch, 1500.0))) - 1500.0) / 400.0

        return np.array([s.X_full * axis(RC_FORWARD), s.Y_full * axis(RC_LATERAL),
                         -s.Z_full * axis(RC_THROTTLE), s.N_full * axis(RC_YAW)])

    def publish(self, phi: float, theta: float, psi: float, p: float, q: float, r: float,
                depth_m: float, temperature_c: float = 15.0, *, u: float = 0.0, v: float = 0.0,
                w: float = 0.0, north: float = 0.0, east: float = 0.0) -> None:
        """The vehicle's state for the periodic messages: attitude (rad) and rates (rad/s),
        depth (m, down), water temperature (degC), body velocity (m/s), position from home (m)."""
        with self._lock:
            self.state.update(phi=phi, theta=theta, psi=psi, p=p, q=q, r=r, depth=depth_m,
                              temp=temperature_c, u=u, v=v, w=w, north=north, east=east)

    def _event(self, t: float, text: str) -> None:
        self.events.append((t, text))

    # ------------------------------------------------------------------ fault injection
    def inject_mode(self, mode: int | str) -> None:
        """Fault injection: the flight mode switched by no command of the core's (another
        station, ArduSub's own failsafe: STABILIZE, DEPTH_HOLD, SURFACE), any ArduSub mode
        (:data:`ARDUSUB_MODES`, by name or custom_mode), modelled or not; the new mode goes
        out in a heartbeat on every endpoint at once, as ArduSub's does."""
        codes = {v: k for k, v in ARDUSUB_MODES.items()}
        code = codes[mode] if isinstance(mode, str) else int(mode)
        if code not in ARDUSUB_MODES:
            raise ValueError(f"inject_mode: {mode!r} is no ArduSub mode")
        with self._lock:
            self.custom_mode = code
            self._event(self.clock(), f"fault injected: mode {ARDUSUB_MODES[code]}")
            for ep in self.endpoints:
                self._send(ep, "HEARTBEAT")

    def inject_heartbeat_gap(self, seconds: float) -> None:
        """Fault injection: no HEARTBEAT on any endpoint for ``seconds`` from now (on its
        clock); the vehicle's state (armed, its mode) and its other messages go on, as when a
        router or a radio drops them."""
        self.inject_gap(seconds, ("HEARTBEAT",))

    def inject_late_attitude(self, seconds_back: float, copies: int = 1) -> None:
        """Fault injection: ``copies`` ATTITUDEs from ``seconds_back`` s ago, 0.1 s apart, on
        every endpoint now (a second route's copies, a buffering radio, a replayed packet);
        the stream goes on as before."""
        if not (0.0 < seconds_back < 3600.0) or copies < 1:
            raise ValueError(f"inject_late_attitude: {seconds_back!r} s back, {copies!r} copies")
        with self._lock:
            st, ms = self.state, self._ms()
            for k in range(copies):
                late = max(0, ms - int(seconds_back * 1000) + 100 * k)
                for ep in self.endpoints:
                    ep.conn.mav.attitude_send(late, st["phi"], st["theta"], st["psi"],
                                              st["p"], st["q"], st["r"])
            self._event(self.clock(), f"fault injected: {copies} ATTITUDE from {seconds_back:g} s ago")

    def inject_gap(self, seconds: float, messages: tuple[str, ...]) -> None:
        """Fault injection: none of ``messages`` (names, upper case: ``("HEARTBEAT",
        "ATTITUDE")``) on any endpoint for ``seconds`` from now (on its clock); the vehicle's
        state and its other messages go on. Raises ValueError for a name it never sends."""
        unknown = sorted(set(messages) - set(DEFAULT_RATES_HZ))
        if unknown or not messages:
            raise ValueError(f"inject_gap: no such periodic message {', '.join(unknown) or '(none named)'}")
        now = self.clock()
        for name in messages:
            self.quiet_until[name] = now + float(seconds)
        self._event(now, f"fault injected: no {', '.join(messages)} for {seconds:g} s")

    # ------------------------------------------------------------------ messages out
    def _ms(self) -> int:
        return int((self.clock() - self._t0) * 1000) & 0xFFFFFFFF

    def _base_mode(self) -> int:
        base = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
                | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
        return base | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)

    def _send(self, ep: _Endpoint, name: str) -> bool:
        """Send message ``name`` (upper case) on ``ep`` from the current state; False if unknown."""
        m, st, now = ep.conn.mav, self.state, self.clock()
        ms = self._ms()
        # each message computes only what it carries, so a state one of them cannot carry
        # (a NaN depth in an integer field) fails that message alone, never the heartbeat
        if name in ("VFR_HUD", "GLOBAL_POSITION_INT"):
            heading = math.degrees(st["psi"]) % 360.0
        if now < self.quiet_until.get(name, -math.inf):   # inject_gap: none sent
            return True
        if name == "HEARTBEAT":
            status = (mavlink.MAV_STATE_CRITICAL if (self._fs_gcs or self._fs_pilot) and self.armed
                      else mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY)
            m.heartbeat_send(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                             self._base_mode(), self.custom_mode, status)
        elif name == "ATTITUDE":
            m.attitude_send(ms, st["phi"], st["theta"], st["psi"], st["p"], st["q"], st["r"])
        elif name == "SCALED_PRESSURE":  # the enclosure's barometer
            m.scaled_pressure_send(ms, self.p_atm_bar * 1000.0, 0.0, 2500)
        elif name == "SCALED_PRESSURE2":  # the depth sensor (BARO_EXT_BUS)
            press2 = (self.p_atm_bar * 1e5 + self.rho * 9.81 * st["depth"]) / 100.0
            m.scaled_pressure2_send(ms, press2, 0.0, int(round(st["temp"] * 100)))
        elif name == "VFR_HUD":
            thr_pwm = min(1900.0, max(1100.0, self._pwm(now).get(RC_THROTTLE, 1500.0)))
            thr = int(round((thr_pwm - 1100.0) / 8.0)) if self.armed else 0  # %, 50 = neutral
            m.vfr_hud_send(0.0, math.hypot(st["u"], st["v"]), int(heading), thr, -st["depth"], -st["w"])
        elif name == "GLOBAL_POSITION_INT":
            c, s_ = math.cos(st["psi"]), math.sin(st["psi"])
            vn, ve = c * st["u"] - s_ * st["v"], s_ * st["u"] + c * st["v"]
            lat = self.home[0] + math.degrees(st["north"] / 6378137.0)
            lon = self.home[1] + math.degrees(st["east"] / (6378137.0 * math.cos(math.radians(self.home[0]))))
            m.global_position_int_send(ms, int(lat * 1e7), int(lon * 1e7), int(-st["depth"] * 1000),
                                       int(-st["depth"] * 1000), int(vn * 100), int(ve * 100),
                                       int(st["w"] * 100), int(round(heading * 100)) % 36000)
        elif name == "SYS_STATUS":
            sensors = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                       | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                       | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)
            m.sys_status_send(sensors, sensors, sensors, 100, 16000, 150, -1, 0, 0, 0, 0, 0, 0)
        elif name == "BATTERY_STATUS":
            m.battery_status_send(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LION,
                                  32767, [4000, 4000, 4000, 4000] + [65535] * 6, 150, -1, -1, -1)
        elif name == "SYSTEM_TIME":
            m.system_time_send(int(time.time() * 1e6), ms)
        elif name in ("RC_CHANNELS", "SERVO_OUTPUT_RAW"):
            pwm = self._pwm(now)
            chans = [int(round(pwm.get(ch, 1500.0))) for ch in range(1, 9)]
            if name == "RC_CHANNELS":
                m.rc_channels_send(ms, 8, *chans, *([0] * 10), 255)
            else:
                stick = np.array([(pwm.get(ch, 1500.0) - 1500.0) / 400.0
                                  for ch in (RC_FORWARD, RC_LATERAL, RC_YAW, RC_THROTTLE)])
                out = 1500.0 + 400.0 * np.clip(VECTORED_MIX @ stick, -1.0, 1.0) if self.armed \
                    else np.full(6, 1500.0)
                m.servo_output_raw_send(ms * 1000 & 0xFFFFFFFF, 0, *[int(round(x)) for x in out], 0, 0)
        elif name == "AUTOPILOT_VERSION":
            caps = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT)
            m.autopilot_version_send(caps, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0)
        else:
            return False
        ep.sent[name] = ep.sent.get(name, 0) + 1
        return True

    def _statustext(self, severity: int, text: str) -> None:
        for ep in self.endpoints:
            ep.conn.mav.statustext_send(severity, text.encode("ascii", "replace")[:50])

    def _param_value(self, ep: _Endpoint | None, name: str) -> None:
        names = list(self.params)
        for e in ([ep] if ep is not None else self.endpoints):
            e.conn.mav.param_value_send(name.encode("ascii"), self.params[name], PARAMS[name][0],
                                        len(names), names.index(name))

    def _fault(self, now: float, what: str, exc: BaseException) -> None:
        """A failure in the MAVLink thread: counted, in ``events``, logged and alerted (at
        most once per FAULT_ALERT_S per ``what``); the caller goes on with the next message."""
        self.faults += 1
        text = f"{what} failed: {type(exc).__name__}: {exc}"
        self._event(now, f"fault: {text}")
        last = self._fault_alert_t.get(what, -math.inf)
        if now - last < FAULT_ALERT_S:
            return
        self._fault_alert_t[what] = now
        try:
            self._log(f"{text} (fault {self.faults}); going on with the next message")
        except Exception:  # noqa: BLE001 - a broken log must not stop the thread either
            pass
        try:
            self._statustext(mavlink.MAV_SEVERITY_ERROR, f"Vehicle fault: {what}")
        except Exception:  # noqa: BLE001 - the transport itself failed: the event is kept
            pass

    def _periodic(self, now: float) -> None:
        for ep in self.endpoints:
            for name, interval in ep.intervals.items():
                if interval <= 0:
                    continue
                due = ep.due.get(name, -math.inf)
                if now >= due:
                    try:
                        self._send(ep, name)
                    except (OSError, struct.error) as e:  # the socket: noted, not alerted
                        self._event(now, f"send {name} failed: {e}")
                    except Exception as e:  # noqa: BLE001 - never stop the vehicle's loop
                        self._fault(now, f"send {name}", e)
                    nxt = due + interval
                    ep.due[name] = nxt if nxt > now else now + interval

    # ------------------------------------------------------------------ messages in
    def _for_me(self, msg) -> bool | None:
        """True: addressed to this vehicle alone; None: broadcast; False: to someone else or no target."""
        ts = getattr(msg, "target_system", None)
        if ts is None and msg.get_type() == "MANUAL_CONTROL":
            ts = msg.target
        if ts is None:
            return False
        if ts == 0:
            return None
        return ts == self.sysid

    @staticmethod
    def _streamed(mid: int | None) -> str:
        """The name of message id ``mid`` if the vehicle streams it, else ""."""
        if mid is None or mid not in mavlink.mavlink_map:
            return ""
        name = mavlink.mavlink_map[mid].msgname
        return name if name in DEFAULT_RATES_HZ else ""

    def _command(self, ep: _Endpoint, msg, now: float) -> int:
        """COMMAND_LONG -> MAV_RESULT, refusing what it cannot honour as ArduSub does (class
        docstring); never raises for any parameter value."""
        cmd, p1, p2 = msg.command, float(msg.param1), float(msg.param2)
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            base = _cast(p1, 0, 255)
            if base is None:
                return mavlink.MAV_RESULT_DENIED
            return self._set_mode(base, _cast(p2, 0, 2 ** 32 - 1), now, shown=p2)
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if _is(p1, 1.0):
                arm = True
            elif _is(p1, 0.0):
                arm = False
            else:  # GCS_MAVLINK::handle_command_component_arm_disarm: neither 1 nor 0
                return mavlink.MAV_RESULT_UNSUPPORTED
            if arm and not self.armed:
                self.rc.clear()  # arming starts from neutral sticks
                self.manual = NEUTRAL
            self.armed = arm
            self.failsafe = ""
            self._event(now, "armed" if arm else "disarmed")
            return mavlink.MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            # as the ArduSub firmware answers (its SITL, measured: docs/HARDWARE.md): an id
            # it does not stream, or an interval below -1 us (NaN and inf too), DENIED
            name = self._streamed(_cast(p1, 0, 2 ** 24 - 1))
            us = _cast(p2, -2 ** 31, 2 ** 31 - 1)
            if not name or us is None or us < -1:
                return mavlink.MAV_RESULT_DENIED
            if us == 0:
                iv = 1.0 / DEFAULT_RATES_HZ[name]   # the default rate
            elif us == -1:
                iv = 0.0                            # stop
            else:                                   # ms, as ArduPilot keeps it
                iv = min(INTERVAL_MAX_S, max(INTERVAL_MIN_S, (us // 1000) / 1e3 if us >= 1000 else 0.0))
            ep.intervals[name] = iv
            ep.due.pop(name, None)
            return mavlink.MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = _cast(p1, 0, 2 ** 32 - 1)
            if mid is None:
                return mavlink.MAV_RESULT_FAILED
            name = self._streamed(mid) if mid < 1 << 16 else ""
            if not name:  # "not available"; the reply's id is 16 bits
                ep.conn.mav.message_interval_send(mid & 0xFFFF, 0)
                return mavlink.MAV_RESULT_FAILED
            iv = ep.intervals.get(name, 0.0)
            ep.conn.mav.message_interval_send(mid, int(round(iv * 1e6)) if iv > 0 else -1)
            return mavlink.MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            if not _is(p1, 1.0):
                return mavlink.MAV_RESULT_FAILED
            self._send(ep, "AUTOPILOT_VERSION")
            return mavlink.MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            mid = _cast(p1, 0, 2 ** 32 - 1)
            name = mavlink.mavlink_map[mid].msgname if mid in mavlink.mavlink_map else ""
            return mavlink.MAV_RESULT_ACCEPTED if name and self._send(ep, name) else mavlink.MAV_RESULT_FAILED
        return mavlink.MAV_RESULT_UNSUPPORTED

    def _set_mode(self, base_mode: int, code: int | None, now: float, shown: float | None = None) -> int:
        """``code`` None: a custom mode no cast can read (``shown`` is the value sent)."""
        if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mavlink.MAV_RESULT_DENIED
        if code is None or code not in ARDUSUB_MODES or code not in MODELLED_MODES:
            name = ARDUSUB_MODES.get(code, f"{shown:g}" if code is None else str(code))
            self._statustext(mavlink.MAV_SEVERITY_WARNING,
                             f"Flight mode change failed: {name} not modelled")
            return mavlink.MAV_RESULT_FAILED
        self.custom_mode = code
        self._event(now, f"mode {ARDUSUB_MODES[code]}")
        return mavlink.MAV_RESULT_ACCEPTED

    def _pilot_input(self, now: float) -> None:
        self.last_pilot_t = now
        self.last_gcs_hb_t = now  # ArduSub counts the GCS's pilot input as GCS traffic
        self.gcs_seen = True

    def _handle(self, ep: _Endpoint, msg, now: float) -> None:
        mtype = msg.get_type()
        src = msg.get_srcSystem()
        if mtype == "HEARTBEAT":
            if src == self.gcs_sysid and msg.type == mavlink.MAV_TYPE_GCS:
                self.last_gcs_hb_t = now
                self.gcs_seen = True
            return
        if mtype != "MANUAL_CONTROL" and self._for_me(msg) is False:
            return
        if mtype == "MANUAL_CONTROL":
            if src != self.gcs_sysid or msg.target != self.sysid:
                self.manual_rejected += 1  # ArduSub drops these silently
                return
            x, y, z, r = (int(msg.x), int(msg.y), int(msg.z), int(msg.r))
            self.manual = (x, y, z, r)
            g, tg = self.gain, self.params["JS_THR_GAIN"]
            # Sub::transform_manual_control_to_rc_override: sticks * 400 us * gain
            self.rc.update({RC_FORWARD: (1500.0 + 0.4 * g * x, now), RC_LATERAL: (1500.0 + 0.4 * g * y, now),
                            RC_THROTTLE: (1500.0 + 0.8 * g * tg * (z - 500), now),
                            RC_YAW: (1500.0 + 0.4 * g * r, now)})
            self.manual_count += 1
            self.last_manual_t = now
            self.manual_t.append(now)
            self._pilot_input(now)
        elif mtype == "RC_CHANNELS_OVERRIDE":
            if src != self.gcs_sysid:
                return  # ArduPilot takes overrides from its GCS only
            for ch in range(1, 9):
                v = getattr(msg, f"chan{ch}_raw")
                if v == 0:
                    self.rc.pop(ch, None)  # released
                elif v != 65535:
                    self.rc[ch] = (float(v), now)
            self.rc_override_count += 1
            self._pilot_input(now)
        elif mtype == "PARAM_REQUEST_LIST":
            for name in self.params:
                self._param_value(ep, name)
        elif mtype == "PARAM_REQUEST_READ":
            pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "replace")
            names = list(self.params)
            name = pid.rstrip("\x00") if msg.param_index < 0 else (
                names[msg.param_index] if 0 <= msg.param_index < len(names) else "")
            if name in self.params:  # unknown names get no reply, as on ArduPilot
                self._param_value(ep, name)
        elif mtype == "PARAM_SET":
            pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "replace")
            name = pid.rstrip("\x00")
            if name in self.params and math.isfinite(msg.param_value):
                v = float(msg.param_value)
                rng = _INT_RANGES.get(PARAMS[name][0])
                self.params[name] = float(min(rng[1], max(rng[0], round(v)))) if rng else v
                self._event(now, f"param {name} = {self.params[name]:g}")
                self._param_value(None, name)  # the echo, on every channel
        elif mtype == "REQUEST_DATA_STREAM":
            groups = (STREAMS.values() if msg.req_stream_id == mavlink.MAV_DATA_STREAM_ALL
                      else [STREAMS.get(msg.req_stream_id, ())])
            hz = float(msg.req_message_rate) if msg.start_stop else 0.0
            for names in groups:
                for name in names:
                    ep.intervals[name] = 1.0 / hz if hz > 0 else 0.0
                    ep.due.pop(name, None)
        elif mtype == "SET_MODE":
            result = self._set_mode(int(msg.base_mode), int(msg.custom_mode), now)
            ep.conn.mav.command_ack_send(mavlink.MAVLINK_MSG_ID_SET_MODE, result, 0, 0,
                                         msg.get_srcSystem(), msg.get_srcComponent())
            self._send(ep, "HEARTBEAT")
        elif mtype == "COMMAND_LONG":
            if msg.target_component not in (0, self.compid):
                return
            result = self._command(ep, msg, now)
            # addressed to the sender, as ArduPilot's GCS_MAVLINK answers a COMMAND_LONG
            ep.conn.mav.command_ack_send(msg.command, result, 0, 0, msg.get_srcSystem(),
                                         msg.get_srcComponent())
            if msg.command in (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE):
                for e in self.endpoints:
                    self._send(e, "HEARTBEAT")  # the new state at once, as ArduSub does

    def _forward(self, src: _Endpoint, msg) -> None:
        """ArduPilot's routing: what is not for this vehicle alone goes to the other endpoints."""
        if len(self.endpoints) < 2 or self._for_me(msg) is True:
            return
        buf = msg.get_msgbuf()
        for ep in self.endpoints:
            if ep is not src:
                ep.conn.write(buf)
                self.forwarded += 1

    # ------------------------------------------------------------------ failsafes
    def _disarm_failsafe(self, now: float, which: str, text: str) -> None:
        self.rc.clear()
        self.manual = NEUTRAL
        if self.armed:
            self.armed = False
            self.failsafe = which
            self._event(now, f"failsafe: {text}, disarmed")

    def _failsafes(self, now: float) -> None:
        p = self.params
        action = int(p["FS_PILOT_INPUT"])
        if action and now - self.last_pilot_t > p["FS_PILOT_TIMEOUT"]:
            if not self._fs_pilot:  # acts once per trigger, armed or not (as ArduSub)
                self._fs_pilot = True
                self._statustext(mavlink.MAV_SEVERITY_CRITICAL, "Lost manual control")
                self.rc.clear()  # neutral controls
                self.manual = NEUTRAL
                if action == 2:
                    self._disarm_failsafe(now, "pilot input", "pilot input timeout")
                else:
                    self._event(now, "failsafe: pilot input timeout, warning")
        elif now - self.last_pilot_t <= p["FS_PILOT_TIMEOUT"]:
            self._fs_pilot = False
        action = int(p["FS_GCS_ENABLE"])
        if not (action and self.gcs_seen):
            return
        if now - self.last_gcs_hb_t > p["FS_GCS_TIMEOUT"]:
            if not self._fs_gcs and self.armed:
                self._fs_gcs = True
                self._statustext(mavlink.MAV_SEVERITY_WARNING, f"MYGCS: {self.gcs_sysid}, heartbeat lost")
                if action >= 2:  # 3, 4: depth hold / surface are not modelled: disarm
                    self._disarm_failsafe(now, "gcs heartbeat", "GCS heartbeat lost")
                else:
                    self._event(now, "failsafe: GCS heartbeat lost, warning")
        elif self._fs_gcs:
            self._fs_gcs = False
            self._statustext(mavlink.MAV_SEVERITY_INFO, "GCS Failsafe Cleared")

    # ------------------------------------------------------------------ thread
    def _loop(self) -> None:
        fds = {ep.conn.fd: ep for ep in self.endpoints}
        while not self._stop.is_set():
            with self._lock:
                now = self.clock()
                self._periodic(now)
                self.sent_t = now   # its periodic messages due by now are sent
            try:
                ready, _, _ = select.select(list(fds), [], [], 0.02)
            except (OSError, ValueError):
                ready = []
            for fd in ready:
                ep = fds[fd]
                msgs, refusals = read_arrived(ep.conn)  # each UDP datagram framed on its own
                self.rejected += len(refusals)
                for msg in msgs:
                    if msg.get_type() == "BAD_DATA":
                        self.rejected += 1
                        continue
                    if (msg.get_srcSystem(), msg.get_srcComponent()) == (self.sysid, self.compid):
                        # its own ids coming in: ArduPilot's MAVLink_routing::check_and_forward
                        # takes them for a loop and neither forwards nor handles them
                        self.own_dropped += 1
                        continue
                    with self._lock:
                        now = self.clock()
                        try:
                            self._forward(ep, msg)
                            self._handle(ep, msg, now)
                        except Exception as e:  # noqa: BLE001 - logged, alerted, gone past
                            self._fault(now, _what(msg), e)
            now = self.clock()
            with self._lock:
                try:
                    self._failsafes(now)
                except Exception as e:  # noqa: BLE001
                    self._fault(now, "failsafe check", e)
                self.checked_t = now

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        for ep in self.endpoints:
            ep.conn.close()


def _what(msg) -> str:
    """A received message as a fault names it: its type, and a command's number."""
    mtype = msg.get_type()
    return f"{mtype} {msg.command}" if mtype == "COMMAND_LONG" else mtype
