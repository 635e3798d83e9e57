"""The autopilot of the virtual vehicle: an ArduSub-like MAVLink 2 vehicle with its failsafes."""
from __future__ import annotations

import math
import threading
import time
from collections import deque
from typing import Callable

import numpy as np

from core.drivers.mavlink import (ARDUSUB_MODES, GCS_SYSID, NEUTRAL, ManualScaling, mavlink,
                                  mavlink2_connection)


class MavlinkVehicle:
    """ArduSub-like MAVLink 2 vehicle side (docs/PROTOCOLS.md §5) on a UDP connection.

    Sends HEARTBEAT at 1 Hz as ``MAV_TYPE_SUBMARINE``, ``MAV_AUTOPILOT_ARDUPILOTMEGA``,
    custom_mode the current mode (``initial_mode``, ``SUB_MODE_MANUAL`` by default;
    ``MAV_CMD_DO_SET_MODE`` changes it; the thrust mapping is the same in every mode);
    ATTITUDE and SCALED_PRESSURE2 when :meth:`publish` is called. Accepts MANUAL_CONTROL only
    from sysid ``gcs_sysid`` with target = its own sysid, and COMMAND_LONG
    ``MAV_CMD_COMPONENT_ARM_DISARM`` from anyone (answered by COMMAND_ACK), as ArduSub does.

    Failsafes (ArduSub defaults): no MANUAL_CONTROL for ``pilot_timeout_s`` while armed ->
    neutral, then disarm (FS_PILOT_INPUT = 2); no GCS heartbeat for ``gcs_timeout_s`` once
    one has been seen -> disarm (FS_GCS_ENABLE = 2). Disarmed, :meth:`tau` is zero.

    Parameters
    ----------
    url : str
        pymavlink connection string, e.g. ``udpout:127.0.0.1:14550``.
    scaling : ManualScaling
        MANUAL_CONTROL full scale -> force, N and N m (the vehicle's thrust authority).
    signing_key : bytes or None
        32-byte key: sign outgoing, reject unsigned incoming.
    clock : callable
        Monotonic time, s, on which the heartbeat is paced, messages are stamped and the
        failsafes are judged (tests pass a hand-moved clock). ``checked_t`` is the last time
        the failsafes were judged at; ``manual_t`` the arrival stamps of the last 100
        MANUAL_CONTROL messages.
    """

    def __init__(self, url: str, *, sysid: int = 1, compid: int = 1, gcs_sysid: int = GCS_SYSID,
                 scaling: ManualScaling | None = None, signing_key: bytes | None = None,
                 pilot_timeout_s: float = 3.0, gcs_timeout_s: float = 5.0,
                 p_atm_bar: float = 1.01325, rho: float = 1000.0,
                 initial_mode: int = mavlink.SUB_MODE_MANUAL,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self.sysid = sysid
        self.gcs_sysid = gcs_sysid
        self.scaling = scaling or ManualScaling()
        self.pilot_timeout_s = pilot_timeout_s
        self.gcs_timeout_s = gcs_timeout_s
        self.p_atm_bar = p_atm_bar
        self.rho = rho
        self.conn = mavlink2_connection(url, source_system=sysid, source_component=compid)
        if signing_key is not None:
            self.conn.setup_signing(bytes(signing_key), sign_outgoing=True)
        self._lock = threading.Lock()
        self.armed = False
        self.manual = NEUTRAL
        self.manual_count = 0
        self.manual_rejected = 0
        self.last_manual_t = -math.inf
        self.manual_t: deque[float] = deque(maxlen=100)
        self.checked_t = -math.inf
        self.last_gcs_hb_t = -math.inf
        self.gcs_seen = False
        self.failsafe = ""
        self.custom_mode = initial_mode
        self.events: list[tuple[float, str]] = []
        # ArduSub parameters this vehicle implements (JS_GAIN_DEFAULT 1: x = 1000 is tau_max)
        self.params = {"SYSID_MYGCS": float(gcs_sysid), "FS_GCS_ENABLE": 2.0,
                       "FS_GCS_TIMEOUT": float(gcs_timeout_s), "FS_PILOT_INPUT": 2.0,
                       "FS_PILOT_TIMEOUT": float(pilot_timeout_s), "JS_GAIN_DEFAULT": 1.0}
        self._t0 = clock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="mav-vehicle", daemon=True)
        self._thread.start()

    def tau(self) -> np.ndarray:
        """Commanded tau (X, Y, Z, N), N and N m, shape (4,); zero when disarmed."""
        with self._lock:
            if not self.armed:
                return np.zeros(4)
            return self.scaling.to_tau(*self.manual)

    def publish(self, phi: float, theta: float, psi: float, p: float, q: float, r: float,
                depth_m: float, temperature_c: float = 20.0) -> None:
        """Send ATTITUDE (rad, rad/s) and SCALED_PRESSURE2 (hPa, cdegC) for the current state."""
        ms = int((self.clock() - self._t0) * 1000) & 0xFFFFFFFF
        press_hpa = (self.p_atm_bar * 1e5 + self.rho * 9.81 * depth_m) / 100.0
        with self._lock:
            self.conn.mav.attitude_send(ms, phi, theta, psi, p, q, r)
            self.conn.mav.scaled_pressure2_send(ms, press_hpa, 0.0, int(round(temperature_c * 100)))

    def _event(self, t: float, text: str) -> None:
        self.events.append((t, text))

    def _heartbeat(self) -> None:
        armed = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | armed
        status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                     base, self.custom_mode, status)

    def _handle(self, msg, now: float) -> None:
        mtype = msg.get_type()
        src = msg.get_srcSystem()
        if mtype == "HEARTBEAT" and src == self.gcs_sysid:
            self.last_gcs_hb_t = now
            self.gcs_seen = True
        elif mtype == "MANUAL_CONTROL":
            if src != self.gcs_sysid or msg.target != self.sysid:
                self.manual_rejected += 1  # ArduSub drops these silently
                return
            self.manual = (int(msg.x), int(msg.y), int(msg.z), int(msg.r))
            self.manual_count += 1
            self.last_manual_t = now
            self.manual_t.append(now)
        elif mtype == "PARAM_REQUEST_READ" and msg.target_system == self.sysid:
            pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "replace")
            names = list(self.params)
            name = pid.rstrip("\x00") if msg.param_index < 0 else (
                names[msg.param_index] if 0 <= msg.param_index < len(names) else "")
            if name in self.params:  # unknown names get no reply, as on ArduPilot
                self.conn.mav.param_value_send(name.encode("ascii"), self.params[name],
                                               mavlink.MAV_PARAM_TYPE_REAL32, len(names),
                                               names.index(name))
        elif mtype == "COMMAND_LONG" and msg.target_system == self.sysid:
            if msg.command == mavlink.MAV_CMD_DO_SET_MODE:  # custom mode in param2
                code = int(round(msg.param2))
                if int(msg.param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and code in ARDUSUB_MODES:
                    self.custom_mode = code
                    self._event(now, f"mode {ARDUSUB_MODES[code]}")
                    result = mavlink.MAV_RESULT_ACCEPTED
                else:
                    result = mavlink.MAV_RESULT_DENIED
            elif msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                arm = msg.param1 > 0.5
                if arm and not self.armed:
                    self.last_manual_t = now  # the pilot-input timer starts at arming
                    self.manual = NEUTRAL
                self.armed = arm
                self.failsafe = ""
                self._event(now, "armed" if arm else "disarmed")
                result = mavlink.MAV_RESULT_ACCEPTED
            else:
                result = mavlink.MAV_RESULT_UNSUPPORTED
            self.conn.mav.command_ack_send(msg.command, result)
            self._heartbeat()  # report the new state at once, as ArduSub does on arming

    def _failsafes(self, now: float) -> None:
        if not self.armed:
            return
        if now - self.last_manual_t > self.pilot_timeout_s:
            self.manual = NEUTRAL  # neutral first, then disarm (FS_PILOT_INPUT = 2)
            self.armed = False
            self.failsafe = "pilot input"
            self._event(now, "failsafe: pilot input timeout, disarmed")
        elif self.gcs_seen and now - self.last_gcs_hb_t > self.gcs_timeout_s:
            self.manual = NEUTRAL
            self.armed = False
            self.failsafe = "gcs heartbeat"
            self._event(now, "failsafe: GCS heartbeat lost, disarmed")

    def _loop(self) -> None:
        next_hb = -math.inf
        while not self._stop.is_set():
            now = self.clock()
            if now >= next_hb:
                with self._lock:
                    self._heartbeat()
                next_hb = now + 1.0
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.02)
            except Exception:  # noqa: BLE001 - rejected signature, bad frame
                msg = None
            now = self.clock()
            with self._lock:
                if msg is not None and msg.get_type() != "BAD_DATA":
                    self._handle(msg, now)
                self._failsafes(now)
                self.checked_t = now

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.conn.close()
