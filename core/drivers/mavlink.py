"""The autopilot (ArduSub-compatible) over MAVLink 2, controller side (docs/PROTOCOLS.md §5).

The controller is a ground station: sysid 255 (ArduSub's ``SYSID_MYGCS``), compid 190. It
sends HEARTBEAT at 1 Hz (``MAV_TYPE_GCS``, ``MAV_AUTOPILOT_INVALID``), MANUAL_CONTROL at
``manual_hz`` (>= 10 Hz) and COMMAND_LONG ``MAV_CMD_COMPONENT_ARM_DISARM`` to arm and disarm,
checking the COMMAND_ACK. It reads the vehicle's HEARTBEAT (armed =
``base_mode & MAV_MODE_FLAG_SAFETY_ARMED``; only from sysid
``target_system``, compid ``target_component``), ATTITUDE and SCALED_PRESSURE2.

Thrust scaling (documented, configurable per axis): with full-scale forces
``X_full, Y_full, Z_full`` (N) and ``N_full`` (N m), the generalised force
``tau = (X, Y, Z, N)`` in the body frame (x fwd, y stbd, z down; N clockwise positive) maps to

    x = 1000 * X / X_full          (surge, forward positive)
    y = 1000 * Y / Y_full          (sway, starboard positive)
    z =  500 - 500 * Z / Z_full    (heave: 500 neutral, 1000 full up, 0 full down;
                                    body Z is positive *down*, so a downward force lowers z)
    r = 1000 * N / N_full          (yaw, clockwise positive)

each rounded and clamped to [-1000, 1000] (z to [0, 1000]). ``X_full`` is the force the
vehicle actually produces at x = 1000: on ArduSub it depends on the pilot gain (JS_GAIN
default 0.5) and must be calibrated on the vehicle. Disarmed, before the vehicle's first
heartbeat, after its heartbeat is lost, or when no command has come for ``command_timeout_s``,
the driver sends neutral (0, 0, 500, 0).
"""
from __future__ import annotations

import math
import os
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from core.drivers import HealthTracker, LinkError
from core.messages import AttitudeSample, AutopilotState, DepthSample, LinkHealth
from core.validate import bounded, positive

#: The dialect both ends speak: ArduPilot's, MAVLink 2 framing (docs/PROTOCOLS.md §5.1).
DIALECT = "ardupilotmega"
GCS_SYSID = 255
GCS_COMPID = 190
G = 9.81
#: Failsafe and pilot-gain parameters read at connect and shown in the thrusters' health
#: (docs/PROTOCOLS.md §5.3: check them before trusting the vehicle's reaction to a lost link).
CONNECT_PARAMS = ("FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "FS_PILOT_INPUT", "FS_PILOT_TIMEOUT",
                  "JS_GAIN_DEFAULT", "SYSID_MYGCS")
#: ArduSub flight modes, custom_mode -> name, from the dialect's SUB_MODE enum
#: (``SUB_MODE_MANUAL`` = 19 -> "MANUAL").
ARDUSUB_MODES = {code: e.name.removeprefix("SUB_MODE_") for code, e in mavlink.enums["SUB_MODE"].items()
                 if not e.name.endswith("_ENUM_END")}


def mavlink2_connection(url: str, **kw) -> mavutil.mavfile:
    """Open a pymavlink connection that speaks MAVLink 2 in the :data:`DIALECT`.

    pymavlink chooses the wire version when it loads a dialect, from the ``MAVLINK20``
    environment variable (its documented switch; ``mavutil.set_dialect`` reads it): it is set
    here, when a connection is opened, never at import. ``kw`` goes to
    ``mavutil.mavlink_connection`` (``baud``, ``source_system``, ...).

    Raises
    ------
    LinkError
        If pymavlink still built a MAVLink 1 connection (no signing, no extensions).
    """
    os.environ.setdefault("MAVLINK20", "1")
    conn = mavutil.mavlink_connection(url, dialect=DIALECT, **kw)
    if conn.WIRE_PROTOCOL_VERSION != mavlink.WIRE_PROTOCOL_VERSION:
        conn.close()
        raise LinkError(f"autopilot: pymavlink opened {url} as MAVLink {conn.WIRE_PROTOCOL_VERSION}, "
                        f"MAVLink {mavlink.WIRE_PROTOCOL_VERSION} needed")
    return conn


def load_signing_key(path: str | os.PathLike) -> bytes:
    """Read a MAVLink 2 signing key file: exactly 32 raw bytes.

    Raises
    ------
    ValueError
        If the file does not hold exactly 32 bytes (names the file and its length).
    """
    data = Path(path).read_bytes()
    if len(data) != 32:
        raise ValueError(f"signing key file {path}: expected 32 bytes, found {len(data)}")
    return data


@dataclass(frozen=True, slots=True)
class ManualScaling:
    """Full-scale force per axis for MANUAL_CONTROL (module docstring for the mapping).

    Attributes
    ----------
    X_full, Y_full, Z_full : float
        Force at full stick (|x|, |y| = 1000; z = 0 or 1000), N. Must be > 0.
    N_full : float
        Yaw moment at |r| = 1000, N m. Must be > 0.
    """

    X_full: float = 40.0
    Y_full: float = 20.0
    Z_full: float = 40.0
    N_full: float = 8.0

    def __post_init__(self) -> None:
        for k in ("X_full", "Y_full", "Z_full", "N_full"):
            positive(f"ManualScaling.{k}", getattr(self, k))

    def to_manual(self, tau: np.ndarray) -> tuple[int, int, int, int]:
        """Map tau = (X, Y, Z, N) (N, N m), shape (4,), to MANUAL_CONTROL (x, y, z, r)."""
        tau = np.asarray(tau, dtype=float).reshape(-1)
        if tau.shape != (4,) or not np.all(np.isfinite(tau)):
            raise ValueError(f"tau must be 4 finite numbers (X, Y, Z, N), got {tau!r}")
        X, Y, Z, N = tau

        def c(v: float, lo: int, hi: int) -> int:
            return int(min(hi, max(lo, round(v))))

        return (c(1000.0 * X / self.X_full, -1000, 1000), c(1000.0 * Y / self.Y_full, -1000, 1000),
                c(500.0 - 500.0 * Z / self.Z_full, 0, 1000), c(1000.0 * N / self.N_full, -1000, 1000))

    def to_tau(self, x: int, y: int, z: int, r: int) -> np.ndarray:
        """Inverse map, MANUAL_CONTROL -> tau (X, Y, Z, N), shape (4,); used by the vehicle."""
        return np.array([self.X_full * x / 1000.0, self.Y_full * y / 1000.0,
                         self.Z_full * (500.0 - z) / 500.0, self.N_full * r / 1000.0])


NEUTRAL = (0, 0, 500, 0)


class MavlinkAutopilot:
    """GCS-side MAVLink 2 driver for an ArduSub-like autopilot.

    Parameters
    ----------
    url : str
        pymavlink connection string, e.g. ``udpin:127.0.0.1:14550`` (waits for the vehicle,
        replies to its address), or a serial device path (then ``baud`` applies).
    baud : int
        Serial baud rate (ignored for UDP/TCP).
    target_system, target_component : int
        The vehicle (1, 1 for ArduSub). Heartbeats from anything else are ignored.
    scaling : ManualScaling
        Force <-> MANUAL_CONTROL full scale per axis.
    signing_key : bytes or None
        32-byte MAVLink 2 signing key: outgoing frames are signed, unsigned or badly signed
        incoming frames are rejected.
    manual_hz, heartbeat_hz : float
        MANUAL_CONTROL and GCS HEARTBEAT rates, Hz.
    ack_timeout_s : float
        How long ``arm``/``disarm`` wait for COMMAND_ACK, s.
    heartbeat_timeout_s : float
        The vehicle is lost (neutral sent, ``connected`` False) after this long without its
        heartbeat, s.
    command_timeout_s : float
        Neutral is sent when ``send_tau`` has not been called for this long, s.
    rho, p_atm_bar : float
        Water density, kg/m^3, and surface pressure, bar, for SCALED_PRESSURE2 -> depth.
    clock : callable
        Monotonic time, s: arrival stamps, heartbeat and command ages, and the send cadence
        are on this clock (tests pass a hand-moved one). The wait for a COMMAND_ACK is real
        time.
    """

    def __init__(self, url: str, *, baud: int = 115200, sysid: int = GCS_SYSID, compid: int = GCS_COMPID,
                 target_system: int = 1, target_component: int = 1,
                 scaling: ManualScaling | None = None, signing_key: bytes | None = None,
                 manual_hz: float = 10.0, heartbeat_hz: float = 1.0, ack_timeout_s: float = 1.5,
                 heartbeat_timeout_s: float = 3.0, command_timeout_s: float = 1.0,
                 rho: float = 1000.0, p_atm_bar: float = 1.01325,
                 clock: Callable[[], float] = time.monotonic) -> None:
        bounded("manual_hz", manual_hz, 10.0, math.inf, unit="Hz")  # ArduSub pilot input >= 10 Hz
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError(f"signing key must be 32 bytes, got {len(signing_key)}")
        self.url = url
        self.clock = clock
        self.target_system = int(target_system)
        self.target_component = int(target_component)
        self.scaling = scaling or ManualScaling()
        self.manual_period = 1.0 / manual_hz
        self.heartbeat_period = 1.0 / heartbeat_hz
        self.ack_timeout_s = float(ack_timeout_s)
        self.command_timeout_s = float(command_timeout_s)
        self.rho = float(rho)
        self.p_atm_pa = float(p_atm_bar) * 1e5
        self._conn = mavlink2_connection(url, baud=baud, source_system=sysid,
                                         source_component=compid, autoreconnect=True)
        if signing_key is not None:
            self._conn.setup_signing(bytes(signing_key), sign_outgoing=True)
        self._send_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._ack_cv = threading.Condition(self._state_lock)
        self._acks: deque = deque(maxlen=16)
        self._samples: deque = deque()
        self._tau = np.zeros(4)
        self._tau_t = -math.inf
        self._last_manual_sent = -math.inf
        self._last_hb_sent = -math.inf
        self.last_manual: tuple[int, int, int, int] = NEUTRAL
        self.manual_sent = 0
        self._armed = False
        self.mode = ""
        self.params: dict[str, float] = {}
        self._param_tries = 0
        self._param_sent = -math.inf
        self.hb = HealthTracker("thrusters", stale_s=heartbeat_timeout_s)
        self.att = HealthTracker("attitude", stale_s=1.0)
        self.press = HealthTracker("autopilot_depth", stale_s=1.0)
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read_loop, name="mavlink-rx", daemon=True)
        self._writer = threading.Thread(target=self._write_loop, name="mavlink-tx", daemon=True)
        self._reader.start()
        self._writer.start()

    # ------------------------------------------------------------------ state
    @property
    def armed(self) -> bool:
        """Armed as reported by the vehicle's last heartbeat; False once it is lost."""
        now = self.clock()
        with self._state_lock:
            return self._armed and self.hb.age(now) <= self.hb.stale_s

    @property
    def vehicle_seen(self) -> bool:
        return self.hb.count > 0

    def drain(self) -> list:
        """Samples (AutopilotState, AttitudeSample, DepthSample) since the last call, oldest first."""
        with self._state_lock:
            out = list(self._samples)
            self._samples.clear()
        return out

    def health(self, now: float | None = None) -> dict[str, LinkHealth]:
        now = self.clock() if now is None else now
        hb = self.hb.snapshot(now)
        state = "armed" if self.armed else "disarmed"
        if self.mode:
            state += f" {self.mode}"
        ptxt = self.params_text()
        detail = state + (f"; {ptxt}" if ptxt else "")
        if hb.detail and not self.vehicle_seen:
            detail = hb.detail
        hb = LinkHealth(hb.name, hb.rate_hz, hb.age_s, hb.decode_errors, hb.stale,
                        self.vehicle_seen and not hb.stale, detail)
        return {"thrusters": hb, "attitude": self.att.snapshot(now),
                "autopilot_depth": self.press.snapshot(now)}

    # ------------------------------------------------------------------ commands
    def send_tau(self, tau: np.ndarray) -> None:
        """Command tau = (X, Y, Z, N), N and N m, shape (4,); sent now and repeated at manual_hz."""
        self.scaling.to_manual(tau)  # validate before storing: nothing half-applied
        with self._state_lock:
            self._tau = np.array(tau, dtype=float).reshape(4)
            self._tau_t = self.clock()
        try:
            self._send_manual()
        except OSError as e:  # transport down: never raise into the control loop
            self.hb.note(f"send failed: {e}")

    def _current_manual(self, now: float) -> tuple[int, int, int, int]:
        with self._state_lock:
            live = (self._armed and self.hb.age(now) <= self.hb.stale_s
                    and now - self._tau_t <= self.command_timeout_s)
            tau = self._tau.copy()
        return self.scaling.to_manual(tau) if live else NEUTRAL

    def _send_manual(self) -> None:
        now = self.clock()
        x, y, z, r = self._current_manual(now)
        with self._send_lock:
            self._conn.mav.manual_control_send(self.target_system, x, y, z, r, 0)
            self._last_manual_sent = now
            self.last_manual = (x, y, z, r)
            self.manual_sent += 1

    def _request_params(self, now: float) -> None:
        """PARAM_REQUEST_READ for every missing :data:`CONNECT_PARAMS` entry."""
        with self._send_lock:
            for name in CONNECT_PARAMS:
                if name not in self.params:
                    self._conn.mav.param_request_read_send(self.target_system, self.target_component,
                                                           name.encode("ascii"), -1)
        self._param_sent = now
        self._param_tries += 1

    def params_text(self) -> str:
        """The failsafe/gain parameters read at connect, for display ("" before any)."""
        units = {"FS_GCS_TIMEOUT": " s", "FS_PILOT_TIMEOUT": " s"}
        return ", ".join(f"{k} {self.params[k]:g}{units.get(k, '')}" for k in CONNECT_PARAMS
                         if k in self.params)

    def _send_heartbeat(self) -> None:
        with self._send_lock:
            self._conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            self._last_hb_sent = self.clock()

    def arm(self) -> None:
        """Arm by COMMAND_LONG ``MAV_CMD_COMPONENT_ARM_DISARM`` (param1 = 1); raises LinkError
        without an accepting ACK."""
        self._command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, "arm", 1.0)
        with self._state_lock:
            self._armed = True  # the next heartbeat confirms or corrects it

    def disarm(self) -> None:
        """Disarm by COMMAND_LONG ``MAV_CMD_COMPONENT_ARM_DISARM`` (param1 = 0); raises LinkError
        without an accepting ACK."""
        with self._state_lock:
            self._tau = np.zeros(4)
        self._command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, "disarm", 0.0)
        with self._state_lock:
            self._armed = False

    def set_mode(self, mode: str) -> None:
        """Switch the flight mode by COMMAND_LONG MAV_CMD_DO_SET_MODE (custom mode), ACK checked.

        Parameters
        ----------
        mode : str
            ArduSub mode name (:data:`ARDUSUB_MODES`), e.g. "MANUAL" (``SUB_MODE_MANUAL``): the
            wrench controller needs a mode in which MANUAL_CONTROL maps straight to thrust.
        """
        codes = {v: k for k, v in ARDUSUB_MODES.items()}
        if mode not in codes:
            raise ValueError(f"autopilot: unknown ArduSub mode {mode!r} (expected one of {', '.join(codes)})")
        self._command_long(mavlink.MAV_CMD_DO_SET_MODE, f"set mode {mode}",
                           float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(codes[mode]))
        with self._state_lock:
            self.mode = mode

    def _command_long(self, command: int, what: str, *params: float) -> None:
        """Send COMMAND_LONG and wait for its COMMAND_ACK; LinkError if refused or unanswered."""
        p = list(params) + [0.0] * (7 - len(params))
        with self._state_lock:
            self._acks.clear()
        with self._send_lock:
            self._conn.mav.command_long_send(self.target_system, self.target_component, command, 0, *p)
        deadline = time.monotonic() + self.ack_timeout_s
        with self._ack_cv:
            while True:
                for ack in self._acks:
                    if ack.command == command:
                        if ack.result != mavlink.MAV_RESULT_ACCEPTED:
                            name = mavlink.enums["MAV_RESULT"].get(ack.result)
                            name = name.name if name is not None else str(ack.result)
                            raise LinkError(f"autopilot: {what} refused by sysid {self.target_system}"
                                            f" (COMMAND_ACK result {name})")
                        return
                left = deadline - time.monotonic()
                if left <= 0:
                    raise LinkError(f"autopilot: no COMMAND_ACK for {what} (COMMAND_LONG {command}) from "
                                    f"sysid {self.target_system} within {self.ack_timeout_s:.1f} s "
                                    f"on {self.url}")
                self._ack_cv.wait(left)

    # ------------------------------------------------------------------ threads
    def _write_loop(self) -> None:
        """Heartbeat at heartbeat_hz; MANUAL_CONTROL repeated so no gap exceeds 1/manual_hz."""
        while not self._stop.is_set():
            now = self.clock()
            try:
                if now - self._last_hb_sent >= self.heartbeat_period:
                    self._send_heartbeat()
                if now - self._last_manual_sent >= self.manual_period * 0.95:
                    self._send_manual()
                if (self.vehicle_seen and self._param_tries < 3 and now - self._param_sent > 2.0
                        and any(p not in self.params for p in CONNECT_PARAMS)):
                    self._request_params(now)
            except OSError as e:  # no peer yet on udpin, port gone: keep trying
                self.hb.note(f"send failed: {e}")
            due = min(self._last_hb_sent + self.heartbeat_period,
                      self._last_manual_sent + self.manual_period * 0.95)
            self._stop.wait(max(0.001, due - self.clock()))

    def _read_loop(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self._conn.recv_match(blocking=True, timeout=0.1)
            except Exception as e:  # noqa: BLE001 - bad frames, signature failures
                self.hb.add_errors(1, f"receive: {e}")
                continue
            if msg is None:
                continue
            t = self.clock()
            mtype = msg.get_type()
            if mtype == "BAD_DATA":
                self.hb.add_errors(1, f"bad frame: {getattr(msg, 'reason', '')}")
                continue
            if msg.get_srcSystem() != self.target_system:
                continue
            if mtype == "HEARTBEAT":
                if msg.get_srcComponent() != self.target_component or msg.type == mavlink.MAV_TYPE_GCS:
                    continue
                armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                mode = ARDUSUB_MODES.get(msg.custom_mode, str(msg.custom_mode))
                with self._state_lock:
                    self._armed = armed
                    self.mode = mode
                    self._samples.append(AutopilotState(t=t, armed=armed, mode=mode))
                self.hb.set_connected(True)
                self.hb.mark(t)
            elif mtype == "ATTITUDE":
                with self._state_lock:
                    self._samples.append(AttitudeSample(t=t, phi=msg.roll, theta=msg.pitch, psi=msg.yaw))
                self.att.set_connected(True)
                self.att.mark(t)
            elif mtype == "SCALED_PRESSURE2":
                z = (msg.press_abs * 100.0 - self.p_atm_pa) / (self.rho * G)
                with self._state_lock:
                    self._samples.append(DepthSample(t=t, z=z))
                self.press.set_connected(True)
                self.press.mark(t)
            elif mtype == "PARAM_VALUE":
                name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else \
                    msg.param_id.decode("ascii", "replace").rstrip("\x00")
                self.params[name] = float(msg.param_value)
            elif mtype == "COMMAND_ACK":
                with self._ack_cv:
                    self._acks.append(msg)
                    self._ack_cv.notify_all()

    def close(self) -> None:
        """Send neutral, stop the threads and close the connection (idempotent)."""
        if self._stop.is_set():
            return
        with self._state_lock:
            self._tau = np.zeros(4)
            self._tau_t = -math.inf
        try:
            self._send_manual()
        except OSError:
            pass
        self._stop.set()
        self._reader.join(1.0)
        self._writer.join(1.0)
        self._conn.close()
