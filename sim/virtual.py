"""``sonarservo vehicle``: a virtual vehicle that serves every device's real wire format.

The simulator runs against the wall clock; each device is served on loopback exactly as the
hardware would present it, so the core's real codecs and drivers are exercised end to end:

| device | served as |
|---|---|
| DVL (Teledyne RDI) | pseudo-terminal streaming PD0 ensembles |
| gyro (KVH DSP-3000) | pseudo-terminal streaming 21-byte rate records at 100 Hz, honours ``R``/``A``/``P``/``Z`` |
| depth (Keller 33X) | pseudo-terminal slave answering F48/F73 polls (exception 32 before F48), optional echo |
| sonar (Oculus M-series) | TCP server on 127.0.0.1 serving SimplePingResult, honouring SimpleFire range/rate |
| autopilot (ArduSub) | MAVLink 2 vehicle (sysid 1, compid 1) on UDP loopback |

A link file pointing at all of them is written to ``--link-out``.
"""
from __future__ import annotations

import errno
import math
import os
import socket
import sys
import threading
import time
import tty
from pathlib import Path

import numpy as np

from core.drivers.mavlink import ARDUSUB_MODES, ARMED_BIT, GCS_SYSID, ManualScaling, mavlink, mavutil

# ---------------------------------------------------------------------------------------------
# Autopilot: an ArduSub-like MAVLink 2 vehicle


class MavlinkVehicle:
    """ArduSub-like MAVLink 2 vehicle side (PROTOCOLS.md §5) on a UDP connection.

    Sends HEARTBEAT at 1 Hz as type 12 (submarine), autopilot 3 (ArduPilot), custom_mode the
    current mode (``initial_mode``, 19 MANUAL by default; DO_SET_MODE 176 changes it; the
    thrust mapping is the same in every mode); ATTITUDE and SCALED_PRESSURE2 when
    :meth:`publish` is called. Accepts
    MANUAL_CONTROL only from sysid ``gcs_sysid`` with target = its own sysid, and
    COMMAND_LONG 400 arm/disarm from anyone (answered by COMMAND_ACK), as ArduSub does.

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
    """

    def __init__(self, url: str, *, sysid: int = 1, compid: int = 1, gcs_sysid: int = GCS_SYSID,
                 scaling: ManualScaling | None = None, signing_key: bytes | None = None,
                 pilot_timeout_s: float = 3.0, gcs_timeout_s: float = 5.0,
                 p_atm_bar: float = 1.01325, rho: float = 1000.0, initial_mode: int = 19) -> None:
        self.sysid = sysid
        self.gcs_sysid = gcs_sysid
        self.scaling = scaling or ManualScaling()
        self.pilot_timeout_s = pilot_timeout_s
        self.gcs_timeout_s = gcs_timeout_s
        self.p_atm_bar = p_atm_bar
        self.rho = rho
        self.conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid)
        if signing_key is not None:
            self.conn.setup_signing(bytes(signing_key), sign_outgoing=True)
        self._lock = threading.Lock()
        self.armed = False
        self.manual = (0, 0, 500, 0)
        self.manual_count = 0
        self.manual_rejected = 0
        self.last_manual_t = -math.inf
        self.last_gcs_hb_t = -math.inf
        self.gcs_seen = False
        self.failsafe = ""
        self.custom_mode = initial_mode
        self.events: list[tuple[float, str]] = []
        # ArduSub parameters this vehicle implements (JS_GAIN_DEFAULT 1: x = 1000 is tau_max)
        self.params = {"SYSID_MYGCS": float(gcs_sysid), "FS_GCS_ENABLE": 2.0,
                       "FS_GCS_TIMEOUT": float(gcs_timeout_s), "FS_PILOT_INPUT": 2.0,
                       "FS_PILOT_TIMEOUT": float(pilot_timeout_s), "JS_GAIN_DEFAULT": 1.0}
        self._t0 = time.monotonic()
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
        ms = int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF
        press_hpa = (self.p_atm_bar * 1e5 + self.rho * 9.81 * depth_m) / 100.0
        with self._lock:
            self.conn.mav.attitude_send(ms, phi, theta, psi, p, q, r)
            self.conn.mav.scaled_pressure2_send(ms, press_hpa, 0.0, int(round(temperature_c * 100)))

    def _event(self, text: str) -> None:
        self.events.append((time.monotonic(), text))

    def _heartbeat(self) -> None:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (ARMED_BIT if self.armed else 0)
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
            if msg.command == 176:  # DO_SET_MODE, custom mode in param2
                code = int(round(msg.param2))
                if int(msg.param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and code in ARDUSUB_MODES:
                    self.custom_mode = code
                    self._event(f"mode {ARDUSUB_MODES[code]}")
                    result = mavlink.MAV_RESULT_ACCEPTED
                else:
                    result = mavlink.MAV_RESULT_DENIED
            elif msg.command == 400:
                arm = msg.param1 > 0.5
                if arm and not self.armed:
                    self.last_manual_t = now  # the pilot-input timer starts at arming
                    self.manual = (0, 0, 500, 0)
                self.armed = arm
                self.failsafe = ""
                self._event("armed" if arm else "disarmed")
                result = mavlink.MAV_RESULT_ACCEPTED
            else:
                result = mavlink.MAV_RESULT_UNSUPPORTED
            self.conn.mav.command_ack_send(msg.command, result)
            self._heartbeat()  # report the new state at once, as ArduSub does on arming

    def _failsafes(self, now: float) -> None:
        if not self.armed:
            return
        if now - self.last_manual_t > self.pilot_timeout_s:
            self.manual = (0, 0, 500, 0)  # neutral first, then disarm (FS_PILOT_INPUT = 2)
            self.armed = False
            self.failsafe = "pilot input"
            self._event("failsafe: pilot input timeout, disarmed")
        elif self.gcs_seen and now - self.last_gcs_hb_t > self.gcs_timeout_s:
            self.manual = (0, 0, 500, 0)
            self.armed = False
            self.failsafe = "gcs heartbeat"
            self._event("failsafe: GCS heartbeat lost, disarmed")

    def _loop(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                with self._lock:
                    self._heartbeat()
                next_hb = now + 1.0
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.02)
            except Exception:  # noqa: BLE001 - rejected signature, bad frame
                msg = None
            now = time.monotonic()
            with self._lock:
                if msg is not None and msg.get_type() != "BAD_DATA":
                    self._handle(msg, now)
                self._failsafes(now)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.conn.close()


# ---------------------------------------------------------------------------------------------
# Serial devices on pseudo-terminals


class PtyDevice:
    """The device end of a serial line: a pseudo-terminal published under a stable symlink.

    ``link`` points at the pty's slave (like ``/dev/serial/by-id``); the driver opens the
    link. :meth:`unplug` closes the pty (the driver's reads fail, as when a USB adapter is
    pulled) and removes the link; :meth:`replug` makes a new pty and points the link at it.
    Writes never block: with nobody reading, bytes are dropped like on a real line.
    """

    def __init__(self, link: str | os.PathLike) -> None:
        self.link = Path(link)
        self._lock = threading.Lock()
        self.master: int | None = None
        self._slave: int | None = None
        self.dropped = 0
        self.replug()

    @property
    def plugged(self) -> bool:
        return self.master is not None

    def replug(self) -> None:
        with self._lock:
            if self.master is not None:
                return
            master, slave = os.openpty()
            tty.setraw(slave)
            os.set_blocking(master, False)
            tmp = self.link.with_name(self.link.name + ".new")
            if tmp.is_symlink() or tmp.exists():
                tmp.unlink()
            os.symlink(os.ttyname(slave), tmp)
            os.replace(tmp, self.link)
            self.master, self._slave = master, slave

    def unplug(self) -> None:
        with self._lock:
            if self.master is None:
                return
            try:
                self.link.unlink()
            except FileNotFoundError:
                pass
            os.close(self.master)
            os.close(self._slave)
            self.master = self._slave = None

    def write(self, data: bytes) -> int:
        """Send bytes to the host; returns how many were accepted (0 when unplugged or full)."""
        with self._lock:
            if self.master is None:
                return 0
            try:
                n = os.write(self.master, data)
            except BlockingIOError:
                n = 0
            except OSError as e:
                if e.errno in (errno.EIO, errno.EBADF):
                    n = 0
                else:
                    raise
        self.dropped += len(data) - n
        return n

    def read(self) -> bytes:
        """Bytes the host sent since the last call (b"" if none)."""
        with self._lock:
            if self.master is None:
                return b""
            try:
                return os.read(self.master, 4096)
            except (BlockingIOError, OSError):
                return b""

    def close(self) -> None:
        self.unplug()


class KellerSlave:
    """A Keller Series 33X transmitter on a pty, answering the bus master (PROTOCOLS.md §3).

    Before the first F48 since power-up every F73/F74 is answered with exception 32; F48
    replies STAT 0 on its first call, 1 afterwards. F73 channels: 1 P1 (bar, absolute), 2 P2
    (same), 3/4/5 temperatures; others exception 4. Unknown functions: exception 1. Requests
    to another address are ignored (250 is transparent). With ``echo`` the request bytes are
    sent back before the reply, as a K-114 converter does.

    Parameters
    ----------
    dev : PtyDevice
        The line.
    p1_bar : callable() -> float
        Absolute pressure now, bar.
    temperature_c : callable() -> float
        Water temperature now, deg C.
    """

    def __init__(self, dev: PtyDevice, p1_bar, temperature_c=lambda: 20.0, *, address: int = 1,
                 echo: bool = False, stat: int = 0) -> None:
        from core.protocols import keller as K
        self.K = K
        self.dev = dev
        self.p1_bar = p1_bar
        self.temperature_c = temperature_c
        self.address = address
        self.echo = echo
        self.stat = stat
        self.initialised = False
        self.requests = 0
        self.f73 = 0
        self.ignored = 0
        self._rx = K.KellerRequestStream()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="keller-slave", daemon=True)
        self._thread.start()

    def power_cycle(self) -> None:
        """Forget the F48 initialisation (the next F73 gets exception 32)."""
        self.initialised = False

    def _reply(self, req) -> bytes | None:
        K = self.K
        if req.address not in (self.address, K.TRANSPARENT_ADDRESS):
            self.ignored += 1
            return None
        a = self.address
        if req.function == K.F48_INIT:
            stat = 1 if self.initialised else 0
            self.initialised = True
            return K.encode_f48_response(a, stat=stat)
        if req.function not in (K.F73_READ_FLOAT, K.F74_READ_INT):
            return K.encode_exception(a, req.function, K.EXC_UNKNOWN_FUNCTION)
        if not self.initialised:
            return K.encode_exception(a, req.function, K.EXC_NOT_INITIALISED)
        ch = req.channel
        if ch in (K.CH_P1, K.CH_P2, K.CH_CALCULATED):
            v = float(self.p1_bar())
        elif ch in (K.CH_T, K.CH_TOB1, K.CH_TOB2):
            v = float(self.temperature_c())
        else:
            return K.encode_exception(a, req.function, K.EXC_CHANNEL_INVALID)
        if req.function == K.F73_READ_FLOAT:
            self.f73 += 1
            return K.encode_f73_response(a, v, stat=self.stat)
        scale = 1e5 if ch in (K.CH_P1, K.CH_P2, K.CH_CALCULATED) else 100.0
        return K.encode_f74_response(a, int(round(v * scale)), stat=self.stat)

    def _loop(self) -> None:
        while not self._stop.is_set():
            data = self.dev.read() if self.dev.plugged else b""
            if not data:
                self._stop.wait(0.001)
                continue
            for req in self._rx.feed(data):
                self.requests += 1
                out = self._reply(req)
                if out is None:
                    continue
                if self.echo:
                    out = self.K.encode_request(req.address, req.function,
                                                b"" if req.channel is None else bytes((req.channel,))) + out
                self.dev.write(out)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)


# ---------------------------------------------------------------------------------------------
# Sonar: Oculus M-series TCP server

#: SimpleFire pingRate code -> Hz (5 = standby, no pings).
PING_RATE_HZ = {0: 10.0, 1: 15.0, 2: 40.0, 3: 5.0, 4: 2.0, 5: 0.0}


class OculusServer:
    """An Oculus M-series sonar head on TCP loopback (PROTOCOLS.md §4.2).

    It pings only once a client has sent SimpleFire, and honours the latest one: frames are
    sent no faster than its ping rate (the simulator's frames are decimated to it; standby
    stops them) and cut or zero-padded to its range (rows beyond the simulated range hold no
    return). Frames are served as SimplePingResult v1, 8-bit, range-major, bearings in
    0.01 deg, image rows from range 0 (the simulated near-range offset is zero-filled).
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        from core.protocols import oculus as O
        self.O = O
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((host, port))
        self.sock.listen(4)
        self.host, self.port = self.sock.getsockname()[:2]
        self._lock = threading.Lock()
        self._clients: list[socket.socket] = []
        self.fire = None  # latest OculusFire
        self.fires = 0
        self.pings = 0
        self.ping_id = 0
        self._last_ping_t = -math.inf
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._accept, name="oculus-accept", daemon=True)]
        self._threads[0].start()

    @property
    def rate_hz(self) -> float:
        return 0.0 if self.fire is None else PING_RATE_HZ.get(self.fire.ping_rate, 0.0)

    @property
    def range_m(self) -> float:
        return float("nan") if self.fire is None else float(self.fire.range)

    def _accept(self) -> None:
        self.sock.settimeout(0.1)
        while not self._stop.is_set():
            try:
                c, _ = self.sock.accept()
            except (socket.timeout, OSError):
                continue
            c.settimeout(0.5)
            with self._lock:
                self._clients.append(c)
            th = threading.Thread(target=self._read, args=(c,), name="oculus-rx", daemon=True)
            th.start()

    def _read(self, c: socket.socket) -> None:
        stream = self.O.OculusStream()
        while not self._stop.is_set():
            try:
                data = c.recv(4096)
            except socket.timeout:
                continue
            except OSError:
                break
            if not data:
                break
            for m in stream.feed(data):
                if isinstance(m, self.O.OculusFire):
                    self.fire = m
                    self.fires += 1
        self._drop(c)

    def _drop(self, c: socket.socket) -> None:
        with self._lock:
            if c in self._clients:
                self._clients.remove(c)
        try:
            c.close()
        except OSError:
            pass

    def disconnect_all(self) -> None:
        """Close every client connection (the head rebooting or the tether dropping)."""
        with self._lock:
            clients, self._clients = self._clients, []
        for c in clients:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            c.close()

    def encode(self, frame) -> bytes:
        """SimplePingResult bytes for a simulated frame, cut/padded to the fired range."""
        O = self.O
        bin_m = float(frame.bin_m)
        pad = int(round(frame.range_start / bin_m))
        img = frame.image
        if pad > 0:
            img = np.vstack([np.zeros((pad, img.shape[1]), np.uint8), img])
        n_want = max(1, int(round(self.range_m / bin_m)))
        if n_want <= img.shape[0]:
            img = img[:n_want]
        else:
            img = np.vstack([img, np.zeros((n_want - img.shape[0], img.shape[1]), np.uint8)])
        self.ping_id += 1
        ping = O.make_ping(np.ascontiguousarray(img, np.uint8), frame.bearings, bin_m, ping_id=self.ping_id,
                           master_mode=self.fire.master_mode, ping_rate=self.fire.ping_rate,
                           range_m=self.range_m, gain_percent=self.fire.gain_percent,
                           speed_of_sound=1500.0)
        return O.encode_simple_ping(ping)

    def serve(self, frame, now: float | None = None) -> bool:
        """Send one simulated frame to every client if the fired ping rate allows it.

        Decimation runs on the frames' capture times (the sonar's own clock), so pacing jitter
        of the simulation loop never drops a frame that is due. ``now`` is unused (kept for
        callers that pass the wall time)."""
        rate = self.rate_hz
        if rate <= 0 or not self._clients:
            return False
        if frame.t - self._last_ping_t < 0.9 / rate:
            return False
        msg = self.encode(frame)
        self._last_ping_t = frame.t
        with self._lock:
            clients = list(self._clients)
        for c in clients:
            try:
                c.sendall(msg)
            except OSError:
                self._drop(c)
        self.pings += 1
        return True

    def close(self) -> None:
        self._stop.set()
        self.disconnect_all()
        self.sock.close()
        for th in self._threads:
            th.join(1.0)


# ---------------------------------------------------------------------------------------------
# DSP-3000 and DVL streams


class Dsp3000Device:
    """A KVH DSP-3000 (100 Hz ASCII) on a pty: one 21-byte record every 1/rate_hz.

    Honours the host commands (PROTOCOLS.md §2): ``R`` rate (deg/s, averaged over the
    record interval, the power-up default), ``A`` incremental angle since the last record
    (deg), ``P`` integrated angle mod 360 (deg), ``Z`` zero the integrated angle.
    """

    def __init__(self, dev: PtyDevice, rate_hz: float = 100.0) -> None:
        from core.protocols import dsp3000 as D
        self.D = D
        self.dev = dev
        self.period = 1.0 / rate_hz
        self.mode = "R"
        self.commands: list[str] = []
        self.records = 0
        self._angle_deg = 0.0  # integrated since the last Z
        self._acc = 0.0  # sum of r * dt since the last record, deg
        self._acc_t = 0.0
        self._last_r = 0.0
        self._next_t: float | None = None

    def _read_commands(self) -> None:
        data = self.dev.read()
        if not data:
            return
        try:
            cmds = self.D.decode_commands(data)
        except Exception:  # noqa: BLE001 - line noise: a real gyro ignores it
            return
        for c in cmds:
            self.commands.append(c)
            if c == "Z":
                self._angle_deg = 0.0
            else:
                self.mode = c

    def feed(self, r: float, dt: float, sim_t: float) -> None:
        """Integrate the true/noisy yaw rate r (rad/s) over dt (s) of simulated time, and emit
        the records that fall due by ``sim_t``."""
        if self._next_t is None:
            self._next_t = sim_t
        self._read_commands()
        deg = math.degrees(r) * dt
        self._acc += deg
        self._acc_t += dt
        self._angle_deg += deg
        self._last_r = math.degrees(r)
        while sim_t + 1e-9 >= self._next_t:
            if self.mode == "R":
                v = self._acc / self._acc_t if self._acc_t > 0 else self._last_r
            elif self.mode == "A":
                v = self._acc
            else:
                v = self._angle_deg % 360.0  # P: integrated angle mod 360 since the last Z
            self._acc = 0.0
            self._acc_t = 0.0
            self.dev.write(self.D.encode_dsp3000(v, True))
            self.records += 1
            self._next_t += self.period


# ---------------------------------------------------------------------------------------------
# The whole vehicle


class VirtualVehicle:
    """The simulator, paced to the wall clock, behind every device's real wire format.

    Parameters
    ----------
    scenario : str
        Scenario name or TOML path (``sim.scenario.load_scenario``).
    run_dir : path
        Where the pty symlinks and the link file go.
    speed : float
        Simulated seconds per wall second (1 = real time; device rates scale with it, so the
        core's arrival-time stamps are only faithful at 1).
    seed : int or None
        Overrides the scenario's seed.
    keller_echo : bool
        The virtual RS-485 converter echoes requests (and the link file says so).
    signing_key : bytes or None
        MAVLink 2 signing on the autopilot link.
    dvl_hz, gyro_hz : float
        DSP-3000 output rate; DVL rate when the simulator has no sensor suite (else the
        suite's DVL rate).
    dvl_format : {"pd0", "pd6"}
        What the DVL streams.
    step_s : float
        Simulation step per pacing tick, s (the simulator's own physics dt must divide it).
    truth_out : path or None
        CSV of the true wall distance/yaw/depth at 10 Hz (``t_monotonic,sim_t,x,psi,z,armed``)
        for scoring a run from outside; never sent to the core.
    """

    def __init__(self, scenario: str = "paper-calm", run_dir: str | os.PathLike | None = None, *,
                 speed: float = 1.0, seed: int | None = None, keller_echo: bool = False,
                 signing_key: bytes | None = None, signing_key_file: str = "",
                 dvl_hz: float = 5.0, gyro_hz: float = 100.0, step_s: float = 0.01,
                 rho: float = 1000.0, p_atm_bar: float = 1.01325,
                 truth_out: str | os.PathLike | None = None, dvl_format: str = "pd0") -> None:
        import tempfile

        from core.drivers.mavlink import ManualScaling
        from sim.scenario import build, load_scenario

        if not 0 < speed <= 20:
            raise ValueError(f"vehicle: speed must be in (0, 20], got {speed!r}")
        if dvl_format not in ("pd0", "pd6"):
            raise ValueError(f"vehicle: dvl_format must be pd0 or pd6, got {dvl_format!r}")
        self.dvl_format = dvl_format
        self.scenario = load_scenario(scenario)
        self.simulator, self.simlink, self.engine_config = build(self.scenario, seed)
        self.params = getattr(self.simulator, "params", None)
        self.run_dir = Path(run_dir or tempfile.mkdtemp(prefix="sonarservo-vehicle-"))
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.speed = float(speed)
        self.step_s = float(step_s)
        self.rho, self.p_atm_bar = rho, p_atm_bar
        self.dvl_period = 1.0 / dvl_hz
        self.keller_echo = keller_echo
        self.signing_key_file = signing_key_file
        tau_max = (40.0, 20.0, 40.0, 8.0)
        if isinstance(self.params, dict) and "tau_max" in self.params:
            tau_max = tuple(float(v) for v in self.params["tau_max"])
        self.scaling = ManualScaling(*tau_max)
        # devices
        self.dvl_dev = PtyDevice(self.run_dir / "dvl")
        self.gyro_dev = PtyDevice(self.run_dir / "gyro")
        self.depth_dev = PtyDevice(self.run_dir / "depth")
        self.gyro = Dsp3000Device(self.gyro_dev, gyro_hz)
        self.keller = KellerSlave(self.depth_dev, self._p1_bar, lambda: 15.0, echo=keller_echo)
        self.sonar = OculusServer("127.0.0.1", 0)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        self.mav_port = s.getsockname()[1]
        s.close()
        self.mav = MavlinkVehicle(f"udpout:127.0.0.1:{self.mav_port}", scaling=self.scaling,
                                  signing_key=signing_key, p_atm_bar=p_atm_bar, rho=rho)
        # state shared with the devices
        self.depth = float(self.scenario.z0)
        self.attitude = (0.0, 0.0, 0.0)
        self.rates = (0.0, 0.0, 0.0)
        self.dvl_last = None
        self.truth = None  # latest WallTruth from a rendered frame, with its sim time
        self.truth_log: list[tuple[float, float, float, float]] = []  # (wall t, x, psi, z) at 10 Hz
        self.dvl_ensembles = 0
        self.frames_rendered = 0
        self.sim_t = 0.0
        self._next_dvl = 0.0
        self._next_att = 0.0
        self._ens = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.sonar_latency_s = float(getattr(getattr(self.simulator, "sonar", None), "latency_s", 0.0) or 0.0)
        self.truth_out = None
        if truth_out is not None:  # scoring only: the core never sees this
            self.truth_out = open(truth_out, "w")
            self.truth_out.write("t_monotonic,sim_t,x,psi,z,armed\n")

    # ------------------------------------------------------------------ device feeds
    def _p1_bar(self) -> float:
        return self.p_atm_bar + self.rho * 9.80665 * self.depth / 1e5

    def _emit_dvl(self, sample) -> None:
        from datetime import datetime, timezone

        self._ens += 1
        alt = sample.altitude
        if not math.isfinite(alt):  # the sensor model gave none: the true height over the floor
            alt = float(self.simulator.world.floor_depth - self.simulator.eta[2])
        kw = dict(time=datetime.now(timezone.utc), u=sample.u if sample.valid else 0.0,
                  v=sample.v if sample.valid else 0.0, w=sample.w if sample.valid else 0.0,
                  valid=sample.valid, heading=self.attitude[2], pitch=self.attitude[1],
                  roll=self.attitude[0], depth=self.depth)
        if self.dvl_format == "pd0":
            from core.protocols.pd0 import build_ensemble, encode_pd0
            data = encode_pd0(build_ensemble(ensemble_number=self._ens, ranges_m=alt, **kw))
        else:
            from core.protocols.pd6 import build_ensemble, encode_pd6
            data = encode_pd6(build_ensemble(altitude=alt, **kw))
        self.dvl_dev.write(data)
        self.dvl_ensembles += 1

    def _handle_samples(self, samples, dt: float) -> None:
        """Feed the devices: sensor-suite samples when the simulator has a suite (noise, rates
        and dropouts as modelled there), else the true state (noise-free)."""
        from core.messages import (AttitudeSample, DepthSample, DvlSample, GyroSample,
                                   SonarFrame)
        gyro_r = None
        for s in samples:
            if isinstance(s, GyroSample):
                if s.valid:
                    gyro_r = s.r
            elif isinstance(s, DvlSample):
                self.dvl_last = s
                self._emit_dvl(s)
            elif isinstance(s, DepthSample):
                self.depth = s.z
            elif isinstance(s, AttitudeSample):
                self.attitude = (s.phi, s.theta, s.psi)
            elif isinstance(s, SonarFrame):
                self.frames_rendered += 1
                self.sonar.serve(s)
        sim = self.simulator
        if sim.sensors is None:  # no sensor models: the devices report the true state
            eta, nu = sim.eta, sim.nu
            self.attitude = (float(eta[3]), float(eta[4]), float(eta[5]))
            self.depth = float(eta[2])
            gyro_r = float(nu[5])
            self.rates = (float(nu[3]), float(nu[4]), float(nu[5]))
            if self.sim_t + 1e-9 >= self._next_dvl:
                self._emit_dvl(DvlSample(self.sim_t, float(nu[0]), float(nu[1]), float(nu[2]),
                                         altitude=float(sim.world.floor_depth - eta[2])))
                self._next_dvl += self.dvl_period
        elif gyro_r is not None:
            self.rates = (0.0, 0.0, gyro_r)
        self.gyro.feed(self.rates[2], dt, self.sim_t)
        if self.sim_t + 1e-9 >= self._next_att:
            self.mav.publish(*self.attitude, *self.rates, self.depth)
            self._next_att += 0.1  # ATTITUDE and SCALED_PRESSURE2 at 10 Hz
            tr = sim.wall_truth()
            if tr is not None:
                self.truth = tr
                row = (time.monotonic(), tr.x, tr.psi, float(sim.eta[2]))
                self.truth_log.append(row)
                if self.truth_out is not None:
                    self.truth_out.write(f"{row[0]:.4f},{self.sim_t:.3f},{row[1]:.5f},{row[2]:.6f},"
                                         f"{row[3]:.5f},{int(self.mav.armed)}\n")
                    self.truth_out.flush()

    def step(self) -> None:
        """One pacing tick: thrust from the autopilot, advance, serve the devices."""
        if self.mav.armed and not self.simlink.armed:
            self.simlink.arm()
        elif not self.mav.armed and self.simlink.armed:
            self.simlink.disarm()
        self.simlink.send_tau(self.mav.tau())
        self.simlink.advance(self.step_s)
        self.sim_t += self.step_s
        self._handle_samples(self.simlink.poll(), self.step_s)

    def run(self, duration_s: float | None = None) -> None:
        """Run paced to the wall clock until :meth:`stop` (or ``duration_s`` wall seconds)."""
        t0 = time.monotonic()
        k = 0
        while not self._stop.is_set():
            now = time.monotonic()
            if duration_s is not None and now - t0 >= duration_s:
                break
            due = int((now - t0) * self.speed / self.step_s)
            n = 0
            while k < due and n < 50:  # catch up, but never spiral
                self.step()
                k += 1
                n += 1
            if k < due:
                k = due  # fell more than 0.5 s behind: drop the backlog rather than burst
            self._stop.wait(max(0.0, t0 + (k + 1) * self.step_s / self.speed - time.monotonic()))

    def start(self) -> "VirtualVehicle":
        self._thread = threading.Thread(target=self.run, name="virtual-vehicle", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)

    def close(self) -> None:
        self.stop()
        self.mav.close()
        self.sonar.close()
        self.keller.close()
        for d in (self.dvl_dev, self.gyro_dev, self.depth_dev):
            d.close()
        if self.truth_out is not None:
            self.truth_out.close()
            self.truth_out = None

    # ------------------------------------------------------------------ link file
    def linkfile(self):
        from core.linkfile import (AutopilotConfig, DepthConfig, DvlConfig, GyroConfig, LinkFile,
                                   SonarConfig)
        sc = self.scenario.sonar
        rate = float(sc.get("rate_hz", 2.0))
        return LinkFile(
            dvl=DvlConfig(port=str(self.run_dir / "dvl"), format=self.dvl_format, baud=115200, stale_s=1.0),
            gyro=GyroConfig(port=str(self.run_dir / "gyro"), baud=38400, sign=1.0, stale_s=0.1),
            depth=DepthConfig(port=str(self.run_dir / "depth"), baud=9600, address=1,
                              echo=self.keller_echo, rho=self.rho, p_atm_bar=self.p_atm_bar,
                              poll_hz=10.0, stale_s=0.5),
            sonar=SonarConfig(kind="oculus", host="127.0.0.1", port=self.sonar.port,
                              range_m=float(sc.get("range_m", 8.0)), rate=rate if rate in (2.0, 5.0, 10.0) else 2.0,
                              latency_s=self.sonar_latency_s, stale_s=2.0),
            autopilot=AutopilotConfig(url=f"udpin:127.0.0.1:{self.mav_port}", X_full=self.scaling.X_full,
                                      Y_full=self.scaling.Y_full, Z_full=self.scaling.Z_full,
                                      N_full=self.scaling.N_full, rho=self.rho, p_atm_bar=self.p_atm_bar,
                                      signing_key_file=self.signing_key_file))

    def write_linkfile(self, path: str | os.PathLike) -> Path:
        from core.linkfile import dump_linkfile
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(dump_linkfile(self.linkfile()))
        os.replace(tmp, path)
        return path


def main(argv: list[str] | None = None) -> int:
    """``sonarservo vehicle [SCENARIO] --link-out LINK.toml [--speed S] [--seed N]``."""
    import argparse
    import signal

    ap = argparse.ArgumentParser(prog="sonarservo vehicle",
                                 description="Run a virtual vehicle that serves the real device "
                                             "protocols on loopback (ptys, TCP, UDP).")
    ap.add_argument("scenario", nargs="?", default="paper-calm", help="scenario name or TOML (default paper-calm)")
    ap.add_argument("--link-out", required=True, help="write the link file for the core here")
    ap.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second (default 1)")
    ap.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    ap.add_argument("--run-dir", default=None, help="folder for the pty links (default: a temp folder)")
    ap.add_argument("--keller-echo", action="store_true", help="echo Keller requests like a K-114 converter")
    ap.add_argument("--dvl-format", choices=("pd0", "pd6"), default="pd0", help="DVL output format (default pd0)")
    ap.add_argument("--signing-key", default=None, help="32-byte MAVLink 2 signing key file (both ends)")
    ap.add_argument("--duration", type=float, default=None, help="stop after this many wall seconds")
    ap.add_argument("--truth-out", default=None, help="CSV of the true wall distance, yaw, depth at 10 Hz (scoring)")
    a = ap.parse_args(argv)
    key = None
    key_file = ""
    if a.signing_key:
        from core.drivers.mavlink import load_signing_key
        try:
            key = load_signing_key(a.signing_key)
        except (OSError, ValueError) as e:
            print(f"sonarservo vehicle: {e}", file=sys.stderr)
            return 2
        key_file = str(Path(a.signing_key).resolve())
    try:
        veh = VirtualVehicle(a.scenario, a.run_dir, speed=a.speed, seed=a.seed, keller_echo=a.keller_echo,
                             signing_key=key, signing_key_file=key_file, truth_out=a.truth_out,
                             dvl_format=a.dvl_format)
    except (ValueError, OSError) as e:
        print(f"sonarservo vehicle: {e}", file=sys.stderr)
        return 2
    out = veh.write_linkfile(a.link_out)
    print(f"sonarservo vehicle: scenario {veh.scenario.name}, link file {out}", flush=True)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: (stop.set(), veh._stop.set()))
    try:
        veh.run(a.duration)
    finally:
        veh.close()
    return 0
