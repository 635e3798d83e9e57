"""The autopilot (ArduSub-compatible) over MAVLink 2, controller side (docs/PROTOCOLS.md §5).

The controller is a ground station: sysid 255 (the vehicle's GCS id parameter, ``SYSID_MYGCS``
on ArduSub 4.5, ``MAV_GCS_SYSID`` on later firmware; both are read), compid 190. It sends
HEARTBEAT at 1 Hz (``MAV_TYPE_GCS``, ``MAV_AUTOPILOT_INVALID``), MANUAL_CONTROL at
``manual_hz`` (>= 10 Hz) and COMMAND_LONG ``MAV_CMD_COMPONENT_ARM_DISARM`` to arm and disarm,
checking the COMMAND_ACK (a refusal's STATUSTEXT reason goes into the error; an ACK is taken
only from ``target_component``, addressed to this GCS or to all: :meth:`MavlinkAutopilot._ack_for_us`). It asks for
ATTITUDE and SCALED_PRESSURE2 at :data:`MESSAGE_RATES_HZ` with ``MAV_CMD_SET_MESSAGE_INTERVAL``
(ArduSub streams the depth at 2 Hz otherwise). It reads the vehicle's HEARTBEAT (armed =
``base_mode & MAV_MODE_FLAG_SAFETY_ARMED``; only from sysid ``target_system``, compid
``target_component``), ATTITUDE, SCALED_PRESSURE2 and STATUSTEXT (passed on as
:class:`core.messages.AutopilotText`, for the operator's alerts).

What the vehicle reports is bounded by physics before anything uses it (:data:`ANGLE_TOL_RAD`,
:data:`DEPTH_BOUNDS_M`, :data:`PARAM_BOUNDS`): an ATTITUDE with an angle that is not a
number or beyond what ArduPilot's Euler angles span, a SCALED_PRESSURE2 whose depth no water
holds, a PARAM_VALUE not a number or outside the range ArduSub constrains it to is refused
-- no sample, the value read before kept -- and counted as a decode error of that device
with the reason as its health detail (``attitude``, ``autopilot_depth``, ``thrusters``). A
message that fails to be handled is counted the same way; the reader goes on.
SCALED_PRESSURE (the enclosure's barometer) is not read.

One bad message never raises out of the link (:meth:`MavlinkAutopilot._read_loop`): a frame
that is no message of this vehicle -- garbage, a frame cut at its datagram's end, a bad CRC
or signature, a field pymavlink cannot decode, a message its handler fails on -- is a *link
error*: counted as the thrusters' decode error, named in their health's detail ("3 link
errors (last: ...)") and alerted as "autopilot link: ..." (the first at once, then at most
one every ``REFUSAL_ALERT_S`` with the count). Another system's traffic (a ground station
beside the core, whose heartbeat the vehicle routes here) and message ids the dialect lacks
are no errors: ignored, counted and named in the detail (:data:`IGNORED_KINDS`). The socket
failing is the transport's fault, counted the same way while the reader reads on: the
heartbeat it stops is the engine's link fault. pymavlink's connection is not thread safe (a
``udpin`` socket's receive adds each new sender to the set its send iterates): every
datagram is received and parsed under the lock the senders hold (:func:`read_arrived`).

Thrust scaling (documented, configurable per axis): with full-scale forces
``X_full, Y_full, Z_full`` (N) and ``N_full`` (N m), the force the vehicle produces at full
stick *at pilot gain 1*, and the vehicle's joystick gain ``g`` (``JS_GAIN_DEFAULT``, read at
connect; ArduSub's default 0.5) and throttle gain ``g_z`` (``JS_THR_GAIN``, default 1), the
generalised force ``tau = (X, Y, Z, N)`` in the body frame (x fwd, y stbd, z down; N clockwise
positive) maps to

    x = 1000 * X / (g X_full)            (surge, forward positive)
    y = 1000 * Y / (g Y_full)            (sway, starboard positive)
    z =  500 - 500 * Z / (g g_z Z_full)  (heave: 500 neutral, 1000 full up, 0 full down;
                                          body Z is positive *down*, so a downward force lowers z)
    r = 1000 * N / (g N_full)            (yaw, clockwise positive)

each rounded and clamped to [-1000, 1000] (z to [0, 1000]): ArduSub multiplies the sticks by
the gain (``Sub::transform_manual_control_to_rc_override``), so at gain 0.5 the most the core
can command is half the full-scale force. Until the gain is read it is taken as 1 (commands
too weak, never too strong). The gain a pilot changes with joystick buttons is not reported
over MAVLink: leave the buttons alone while the core drives.

Disarmed, before the vehicle's first heartbeat, after its heartbeat is lost, or when no command
has come for ``command_timeout_s``, the driver sends neutral (0, 0, 500, 0). A lost heartbeat
is no news, not a disarm: ``armed`` (what thrust goes on) is False, ``vehicle_armed`` keeps
what the last heartbeat said and ``heartbeat_fresh`` says which; ``armed_by_core`` that the
vehicle's arm is this driver's own (core.hwlink's ``fault`` reads them).

Liveness: the GCS heartbeat goes out only while the control loop is alive, i.e. ``send_tau``
was called within ``loop_timeout_s`` (before the first call: only while disarmed). When the
loop stops, the driver sends neutral ``NEUTRAL_ON_LOOP_LOSS`` times and then goes silent -- no
HEARTBEAT and no MANUAL_CONTROL, since ArduSub counts MANUAL_CONTROL as GCS traffic -- so the
vehicle's own GCS failsafe (FS_GCS_ENABLE, FS_GCS_TIMEOUT) fires.

Wall state for a ground station (:meth:`MavlinkAutopilot.report`): DISTANCE_SENSOR (forward,
the fix's distance, covariance and signal quality) and NAMED_VALUE_FLOAT (:data:`NAMED_VALUES`)
at ``report_hz``, STATUSTEXT on every mode change and alarm.
"""
from __future__ import annotations

import math
import os
import select
import threading
import time
from collections import deque
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from core.drivers import HealthTracker, LinkError, SampleBuffer
from core.modes import MODE_CODES as _ENGINE_MODE_CODES
from core.limits import ARDUSUB_YAW_RATE, BAR30_PRESSURE, OutOfBounds, check
from core.messages import (AttitudeSample, AutopilotState, AutopilotText, DepthSample, GyroSample,
                           LinkHealth, WallStatus)
from core.validate import bounded, positive

#: The dialect both ends speak: ArduPilot's, MAVLink 2 framing (docs/PROTOCOLS.md §5.1).
DIALECT = "ardupilotmega"
GCS_SYSID = 255
GCS_COMPID = 190
G = 9.81
#: Failsafe and pilot-gain parameters read at connect and shown in the thrusters' health
#: (docs/PROTOCOLS.md §5.3: check them before trusting the vehicle's reaction to a lost link).
#: Each entry is one parameter under the names firmware versions give it (the first that
#: answers is kept): the GCS id is ``SYSID_MYGCS`` up to ArduSub 4.5, ``MAV_GCS_SYSID`` after.
CONNECT_PARAMS = (("FS_GCS_ENABLE",), ("FS_GCS_TIMEOUT",), ("FS_PILOT_INPUT",), ("FS_PILOT_TIMEOUT",),
                  ("JS_GAIN_DEFAULT",), ("JS_THR_GAIN",), ("SYSID_MYGCS", "MAV_GCS_SYSID"))
#: Message rates asked of the vehicle with MAV_CMD_SET_MESSAGE_INTERVAL, Hz (ArduSub's
#: defaults: ATTITUDE ~10 Hz, SCALED_PRESSURE2 2 Hz).
MESSAGE_RATES_HZ = {mavlink.MAVLINK_MSG_ID_ATTITUDE: 10.0, mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE2: 10.0}
#: Neutral MANUAL_CONTROL frames sent after the control loop stops, before going silent.
NEUTRAL_ON_LOOP_LOSS = 3
#: NAMED_VALUE_FLOAT names (<= 10 characters) sent by :meth:`MavlinkAutopilot.report`, SI units:
#: the fix's distance (m), the errors e_x (m), e_psi (rad), e_z (m) and the mode's code.
NAMED_VALUES = ("SS_X", "SS_E_X", "SS_E_PSI", "SS_E_Z", "SS_MODE")
#: SS_MODE codes, one per engine mode (anything else is 99): ``ModeProps.code`` of
#: :data:`core.modes.MODE_PROPS`, the one table of the modes.
MODE_CODES = _ENGINE_MODE_CODES
#: STATUSTEXT severities that become operator alarms / warnings (the rest: info).
_ALARM_SEVERITY = 3      # MAV_SEVERITY_EMERGENCY .. MAV_SEVERITY_ERROR
_WARNING_SEVERITY = 4    # MAV_SEVERITY_WARNING
#: Physical bounds of what the vehicle reports (module docstring). Angles: ArduPilot's Euler
#: angles, roll and yaw in [-pi, pi], pitch in [-pi/2, pi/2], with this tolerance, rad (a
#: float32 pi is 8.7e-8 beyond math.pi).
ANGLE_TOL_RAD = 1e-4
#: Depth from SCALED_PRESSURE2, m: above the surface the sensor reads the air's pressure
#: (-10 m leaves room for any p_atm_bar set wrong, yet refuses a sensor reading 0 hPa, -10.3 m);
#: no water is deeper than ~10.9 km.
DEPTH_BOUNDS_M = (-10.0, 11000.0)
#: PARAM_VALUE ranges the driver uses a parameter in: the joystick gain as ArduSub constrains
#: it (joystick.cpp, 0.1-1), JS_THR_GAIN's @Range (0.5-4), a MAVLink system id (1-255).
PARAM_BOUNDS = {"JS_GAIN_DEFAULT": (0.1, 1.0), "JS_THR_GAIN": (0.5, 4.0), "SYSID_MYGCS": (1.0, 255.0),
                "MAV_GCS_SYSID": (1.0, 255.0)}
#: The device name of the autopilot link's refusals in the operator's alerts (a
#: :class:`core.messages.DeviceRefusal`: "autopilot link: ..."; not "autopilot:", the prefix of
#: the vehicle's own STATUSTEXT).
LINK_DEVICE = "autopilot link"
#: A ``udpin`` socket sends to every address that has sent to it (pymavlink's client set): a
#: sender silent this long is dropped from it, s (the last one always kept). Without it each
#: spoofed source port would be sent every MANUAL_CONTROL for ever, the send slowing with
#: their number; the vehicle streams at 10 Hz, and its heartbeat is lost after 3 s anyway.
UDP_PEER_TIMEOUT_S = 10.0
#: The kinds of traffic the driver ignores without counting it an error (module docstring),
#: as its health's detail names them.
IGNORED_KINDS = {"foreign": "from other systems", "unknown": "of message ids not in the dialect",
                 "component": "of the autopilot's state from other components",
                 "repeated": "ATTITUDEs repeating the last one's boot time",
                 "late": "ATTITUDEs from before the stream's last (a late copy)",
                 "ahead": "ATTITUDEs whose boot time runs ahead of the clock"}

#: the autopilot's own state: taken only from its component (``target_component``); the same
#: messages from another component of the vehicle's system (a camera, a companion computer, a
#: router's own) are no evidence of the autopilot's arm, attitude or depth, and never the
#: evidence that it takes the core's commands (core.hwlink ``takes_commands``)
AUTOPILOT_OWN = frozenset({"HEARTBEAT", "ATTITUDE", "SCALED_PRESSURE2", "PARAM_VALUE"})

#: an ATTITUDE whose ``time_boot_ms`` is this much, ms, before the last one's is no datagram
#: reordered on the way (UDP keeps no order, but not by a second): a late copy (a second route,
#: a buffering radio, a replay) or, confirmed (:data:`REBOOT_CONFIRM`), the autopilot rebooted
REBOOT_BACKSTEP_MS = 1000
#: ``time_boot_ms`` is a uint32: it wraps after 49.7 days up. A step back from within this of
#: its top to within this of 0 is the wrap, not a reboot (ms)
BOOT_MS_WRAP_MARGIN = 60_000
#: an ATTITUDE's boot time can run ahead of the last one's by the time between their arrivals
#: and this much more (ms: one message delivered late, the next on time); further ahead it is
#: no message of the stream (a far-future boot time would blind the repeat and reboot rules)
BOOT_MS_AHEAD_SLACK_MS = 1000
#: a boot time that leaves the stream (further back than :data:`REBOOT_BACKSTEP_MS`, or ahead)
#: starts a new stream only after this many ATTITUDEs in a row continue it, while the old stream
#: has been silent for :data:`BOOT_STREAM_GAP_S`: one late or stray ATTITUDE changes nothing
REBOOT_CONFIRM = 3
#: the old stream gone: no ATTITUDE in sequence with it for this long, s
BOOT_STREAM_GAP_S = 1.0

def boot_time_step(last_ms: int | None, elapsed_s: float, ms: int) -> str:
    """An ATTITUDE's ``time_boot_ms`` (ms) against the stream's last one taken (``last_ms``,
    received ``elapsed_s`` s ago; None before any): "next" (in sequence: later, by at most the
    time since plus :data:`BOOT_MS_AHEAD_SLACK_MS`; across the uint32's wrap too,
    :data:`BOOT_MS_WRAP_MARGIN`), "repeated" (the same: a copy), "reordered" (at most
    :data:`REBOOT_BACKSTEP_MS` back), "back" (further back: a late copy or a reboot) or
    "ahead" (further ahead than the clock allows)."""
    if last_ms is None:
        return "next"
    d = ms - last_ms
    if last_ms >= 2**32 - BOOT_MS_WRAP_MARGIN and ms < BOOT_MS_WRAP_MARGIN:
        d += 2**32      # (the counter wrapped)
    elif last_ms < BOOT_MS_WRAP_MARGIN and ms >= 2**32 - BOOT_MS_WRAP_MARGIN:
        d -= 2**32      # (one from before the wrap, reordered)
    if d == 0:
        return "repeated"
    if d > 0:
        return "next" if d <= max(elapsed_s, 0.0) * 1000.0 + BOOT_MS_AHEAD_SLACK_MS else "ahead"
    return "reordered" if -d <= REBOOT_BACKSTEP_MS else "back"


#: ArduSub flight modes, custom_mode -> name, from the dialect's SUB_MODE enum
#: (``SUB_MODE_MANUAL`` = 19 -> "MANUAL").
ARDUSUB_MODES = {code: e.name.removeprefix("SUB_MODE_") for code, e in mavlink.enums["SUB_MODE"].items()
                 if not e.name.endswith("_ENUM_END")}


class OpenError(LinkError):
    """The autopilot's connection string could not be opened. ``url`` and ``reason`` (one
    line, e.g. "cannot resolve host 'x.invalid' (Name or service not known)") let the caller
    name where the string came from (:class:`core.hwlink.HardwareLink`: file, table, key)."""

    def __init__(self, url: str, reason: str) -> None:
        super().__init__(f"autopilot: {url!r}: {reason}")
        self.url, self.reason = url, reason


def open_reason(url: str, e: OSError) -> str:
    """One line saying why pymavlink could not open ``url``: the host that did not resolve,
    or the socket or serial device and the system's reason."""
    import socket
    scheme, _, rest = url.partition(":")
    if isinstance(e, socket.gaierror):
        host = rest.rpartition(":")[0] if ":" in rest else rest
        return f"cannot resolve host {host!r} ({e.strerror or e})"
    why = os.strerror(e.errno) if isinstance(e.errno, int) and e.errno > 0 else (e.strerror or str(e))
    if scheme in ("udpin", "udpout", "udp", "tcp", "tcpin", "udpbcast"):
        return f"cannot open {scheme} socket on {rest} ({why})"
    return f"cannot open serial device {url.removeprefix('serial:')!r} ({why})"


def attitude_refusal(roll: float, pitch: float, yaw: float) -> str | None:
    """Why an ATTITUDE (rad) is no vehicle's attitude, or None: each angle finite, roll and
    yaw within +-pi, pitch within +-pi/2 (:data:`ANGLE_TOL_RAD`)."""
    for name, v, lim in (("roll", roll, math.pi), ("pitch", pitch, math.pi / 2), ("yaw", yaw, math.pi)):
        if not math.isfinite(v):
            return f"ATTITUDE refused: {name} {v!r} is not a number"
        if abs(v) > lim + ANGLE_TOL_RAD:
            return f"ATTITUDE refused: {name} {v:.4g} rad is beyond +-{lim:.4f} rad"
    return None


def depth_refusal(press_hpa: float, z: float) -> str | None:
    """Why a SCALED_PRESSURE2 (absolute pressure ``press_hpa``, hPa, giving depth ``z``, m)
    is no water's, or None (:data:`DEPTH_BOUNDS_M`)."""
    lo, hi = DEPTH_BOUNDS_M
    if not (math.isfinite(press_hpa) and math.isfinite(z)):
        return f"SCALED_PRESSURE2 refused: press_abs {press_hpa!r} hPa is not a number"
    if not lo <= z <= hi:
        return (f"SCALED_PRESSURE2 refused: press_abs {press_hpa:.6g} hPa is a depth of {z:.4g} m, "
                f"outside [{lo:g}, {hi:g}] m")
    return None


def param_refusal(name: str, value: float) -> str | None:
    """Why a PARAM_VALUE cannot be used, or None: not a number, or outside
    :data:`PARAM_BOUNDS` for the parameters the driver uses."""
    if not math.isfinite(value):
        return f"PARAM_VALUE {name} refused: {value!r} is not a number"
    lo, hi = PARAM_BOUNDS.get(name, (-math.inf, math.inf))
    if not lo <= value <= hi:
        return f"PARAM_VALUE {name} refused: {value:g} is outside [{lo:g}, {hi:g}]"
    return None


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


def read_arrived(conn: mavutil.mavfile, most: int = 200,
                 lock: threading.Lock | None = None) -> tuple[list, list[str]]:
    """What has arrived on ``conn``, without waiting: ``(messages, refusals)``.

    On UDP each datagram is framed on its own, since MAVLink over UDP carries whole frames: a
    frame cut short at a datagram's end is dropped there and named in ``refusals``, so it
    cannot swallow the frames of the datagrams after it (parsed as one byte stream, a cut
    frame whose length byte says 250 eats the next 250 bytes of good traffic). A stream
    (serial, TCP) is parsed as one, as it must be. At most ``most`` reads (datagrams on UDP).

    Everything done here to bytes that came off the wire -- pymavlink's framing, CRC,
    signature and field decoding, and its per-message bookkeeping (``post_message``: the
    sequence counts, the per-system state) -- is untrusted input: whatever it raises is that
    frame's refusal, never the caller's exception. The socket's own errors (``OSError``) are
    the transport's and do propagate on UDP (:meth:`MavlinkAutopilot._read_loop` counts
    them); a stream's are refusals, as before.

    Parameters
    ----------
    conn : mavutil.mavfile
        An open pymavlink connection (signing, if set up, is checked by its parser).
    most : int
        The most datagrams (or, on a stream, messages) read in one call.
    lock : threading.Lock or None
        Held around each datagram's receive, parse and bookkeeping (UDP): the lock the
        connection's senders hold. pymavlink's connection is not thread safe: a ``udpin``
        socket's ``recv`` adds a new sender's address to the set its ``write`` iterates (a
        spoofer's first datagram during a send raised "Set changed size during iteration"
        out of ``send_tau``: FAILSAFE from one foreign datagram), and the parser and the
        sender share the signing state.

    Returns
    -------
    messages : list of MAVLink_message
        In arrival order; pymavlink's BAD_DATA messages (a bad CRC, a bad prefix) among them.
    refusals : list of str
        A one-line reason for each frame refused outside BAD_DATA: a cut frame, a rejected
        signature or a decode failure.
    """
    msgs: list = []
    refusals: list[str] = []
    udp = isinstance(conn, mavutil.mavudp)
    for _ in range(most):
        if not udp:
            try:
                msg = conn.recv_msg()
            except Exception as e:  # noqa: BLE001 - rejected signature, bad frame
                refusals.append(f"{type(e).__name__}: {e}")
                continue
            if msg is None:
                break
            msgs.append(msg)
            continue
        with lock or nullcontext():
            if not _read_datagram(conn, msgs, refusals):
                break
    return msgs, refusals


def _read_datagram(conn: mavutil.mavudp, msgs: list, refusals: list[str]) -> bool:
    """One UDP datagram read, parsed and posted (:func:`read_arrived`); False when none was
    waiting. Its messages go to ``msgs``, its refusals' reasons to ``refusals``."""
    conn.pre_message()
    data = conn.recv()
    if not data:
        return False
    got: list = []
    try:
        got = conn.mav.parse_buffer(data) or []
    except Exception as e:  # noqa: BLE001 - untrusted bytes: rejected signature, bad frame
        refusals.append(f"{type(e).__name__}: {e}")
    left = conn.mav.buf_len()
    if left > 0:
        refusals.append(f"a frame cut at its datagram's end ({left} of {len(data)} bytes)")
        _reset_parser(conn.mav)
    for msg in got:
        try:
            conn.post_message(msg)
        except Exception as e:  # noqa: BLE001 - untrusted fields in pymavlink's bookkeeping
            refusals.append(f"{_msg_type(msg)} not taken by pymavlink: {type(e).__name__}: {e}")
            continue
        msgs.append(msg)
    return True


def _msg_type(msg) -> str:
    try:
        return str(msg.get_type())
    except Exception:  # noqa: BLE001 - a message that cannot even name itself
        return "a message"


def _reset_parser(mav) -> None:
    """Empty a pymavlink parser's buffer, as a new parser starts (the attributes
    ``MAVLink.__init__`` sets; pymavlink has no reset call)."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False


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

    def with_gain(self, gain: float, thr_gain: float = 1.0) -> "ManualScaling":
        """The full scale at joystick gain ``gain`` (JS_GAIN) and throttle gain ``thr_gain``
        (JS_THR_GAIN): what the vehicle gives at full stick once ArduSub applies them."""
        return ManualScaling(self.X_full * gain, self.Y_full * gain, self.Z_full * gain * thr_gain,
                             self.N_full * gain)

    def to_tau(self, x: int, y: int, z: int, r: int) -> np.ndarray:
        """Inverse map, MANUAL_CONTROL -> tau (X, Y, Z, N), shape (4,); used by the vehicle."""
        return np.array([self.X_full * x / 1000.0, self.Y_full * y / 1000.0,
                         self.Z_full * (500.0 - z) / 500.0, self.N_full * r / 1000.0])


NEUTRAL = (0, 0, 500, 0)


class _LinkRefusals(SampleBuffer):
    """The autopilot link's refusals (:meth:`MavlinkAutopilot._link_refused`), alerted as
    every driver's are (:meth:`core.drivers.SampleBuffer._refuse`) and counted as the
    decode errors of ``health``, the thrusters' tracker."""

    name = LINK_DEVICE

    def __init__(self, health: HealthTracker) -> None:
        self._init_samples(health.stale_s)
        self.health = health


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
        Force <-> MANUAL_CONTROL full scale per axis at joystick gain 1 (the vehicle's
        JS_GAIN_DEFAULT and JS_THR_GAIN are applied on top, module docstring).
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
    loop_timeout_s : float
        The control loop counts as dead when ``send_tau`` has not been called for this long, s:
        the GCS heartbeat and MANUAL_CONTROL stop (after :data:`NEUTRAL_ON_LOOP_LOSS` neutral
        frames) so the vehicle's GCS failsafe fires.
    report_hz : float
        Rate of DISTANCE_SENSOR and NAMED_VALUE_FLOAT from :meth:`report`, Hz.
    rho, p_atm_bar : float
        Water density, kg/m^3, and surface pressure, bar, for SCALED_PRESSURE2 -> depth.
    latency_s : float
        The autopilot's navigation latency, s: ATTITUDE (its attitude and yawspeed, the latter
        handed on as a :class:`GyroSample`) and SCALED_PRESSURE2 are stamped at arrival minus
        this (the link file's ``[autopilot] nav_latency_s``).
    clock : callable
        Monotonic time, s: arrival stamps, heartbeat, command and loop ages, and the send
        cadence are on this clock (tests pass a hand-moved one). The wait for a COMMAND_ACK is
        real time.
    """

    def __init__(self, url: str, *, baud: int = 115200, sysid: int = GCS_SYSID, compid: int = GCS_COMPID,
                 target_system: int = 1, target_component: int = 1,
                 scaling: ManualScaling | None = None, signing_key: bytes | None = None,
                 manual_hz: float = 10.0, heartbeat_hz: float = 1.0, ack_timeout_s: float = 1.5,
                 heartbeat_timeout_s: float = 3.0, command_timeout_s: float = 1.0,
                 loop_timeout_s: float = 1.0, report_hz: float = 5.0,
                 rho: float = 1000.0, p_atm_bar: float = 1.01325, latency_s: float = 0.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        bounded("manual_hz", manual_hz, 10.0, math.inf, unit="Hz")  # ArduSub pilot input >= 10 Hz
        positive("loop_timeout_s", loop_timeout_s, "s")
        positive("report_hz", report_hz, "Hz")
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError(f"signing key must be 32 bytes, got {len(signing_key)}")
        self.url = url
        self.clock = clock
        self.sysid = int(sysid)
        self.compid = int(compid)
        self.target_system = int(target_system)
        self.target_component = int(target_component)
        self.scaling = scaling or ManualScaling()
        self.manual_period = 1.0 / manual_hz
        self.heartbeat_period = 1.0 / heartbeat_hz
        self.ack_timeout_s = float(ack_timeout_s)
        self.command_timeout_s = float(command_timeout_s)
        self.loop_timeout_s = float(loop_timeout_s)
        self.report_period = 1.0 / report_hz
        self.rho = float(rho)
        self.p_atm_pa = float(p_atm_bar) * 1e5
        try:
            self._conn = mavlink2_connection(url, baud=baud, source_system=sysid,
                                             source_component=compid, autoreconnect=True,
                                             udp_timeout=UDP_PEER_TIMEOUT_S)
        except OSError as e:  # a host that does not resolve, a device that is not there
            raise OpenError(url, open_reason(url, e)) from None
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
        self._neutral_after_loss = 0
        self.last_manual: tuple[int, int, int, int] = NEUTRAL
        self.manual_sent = 0
        self.heartbeats_sent = 0
        self._armed = False
        self._armed_by_core = False
        self._arm_pending = False   # (:meth:`arm` under way)
        #: the stream's last ATTITUDE time_boot_ms, ms, and its arrival, s
        #: (:meth:`_attitude_boot_time`; None before one)
        self._att_boot_ms: int | None = None
        self._att_boot_t = -math.inf
        #: a new stream's candidate: its last boot time, ms, arrival, s, and how many in a row
        self._boot_candidate: tuple[int, float, int] | None = None
        self.mode = ""
        self._mode_t = clock()
        self.params: dict[str, float] = {}
        #: the last PARAM_VALUE refused (:func:`param_refusal`), shown in the thrusters' health
        self.param_refused = ""
        self._param_tries = 0
        self._param_sent = -math.inf
        self.rates_acked: set[int] = set()
        self._rate_tries = 0
        self._rate_sent = -math.inf
        #: STATUSTEXT from the vehicle, (arrival t, severity, text), newest last.
        self.statustexts: deque = deque(maxlen=32)
        self._last_report = -math.inf
        self._reported_mode: tuple[str, str] | None = None
        self._reported_alerts: deque = deque(maxlen=64)
        self.reports_sent = 0
        self.hb = HealthTracker("thrusters", stale_s=heartbeat_timeout_s)
        #: frames and messages refused on the link (:meth:`_link_refused`), its transport's
        #: errors, and the last one's reason; the thrusters' health counts them as its
        #: decode errors and its detail names the last
        self._refusals = _LinkRefusals(self.hb)
        self.link_error_text = ""
        #: traffic ignored as no error (:data:`IGNORED_KINDS`): kind -> count, and the last
        #: one of each ("sysid 7 compid 1 HEARTBEAT", "message id 4242")
        self.ignored: dict[str, int] = {}
        self.ignored_last: dict[str, str] = {}
        self.att = HealthTracker("attitude", stale_s=1.0)
        self.press = HealthTracker("autopilot_depth", stale_s=1.0)
        #: ATTITUDE's yawspeed as a gyro (the core's yaw rate when the link file has no [gyro])
        self.yaw_rate = HealthTracker("autopilot_gyro", stale_s=1.0)
        #: arrival minus this is the time of ATTITUDE and SCALED_PRESSURE2 samples, s
        self.latency_s = float(latency_s)
        self._t0 = clock()
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read_loop, name="mavlink-rx", daemon=True)
        self._writer = threading.Thread(target=self._write_loop, name="mavlink-tx", daemon=True)
        self._reader.start()
        self._writer.start()

    # ------------------------------------------------------------------ state
    @property
    def armed(self) -> bool:
        """Armed as reported by the vehicle's last heartbeat, and that heartbeat fresh (no
        older than ``heartbeat_timeout_s``): what thrust is sent on. False once it is lost,
        though the vehicle may be armed still (:attr:`vehicle_armed`)."""
        now = self.clock()
        with self._state_lock:
            return self._armed and self.hb.age(now) <= self.hb.stale_s

    @property
    def vehicle_armed(self) -> bool:
        """What the vehicle's last heartbeat said (or the core's accepted arm or disarm since),
        however old: a lost heartbeat is no news of a disarm."""
        with self._state_lock:
            return self._armed

    def heartbeat_age(self, now: float | None = None) -> float:
        """Time since the vehicle's last heartbeat, s (inf before the first)."""
        return self.hb.age(self.clock() if now is None else now)

    @property
    def heartbeat_fresh(self) -> bool:
        """The vehicle's heartbeat is no older than ``heartbeat_timeout_s``."""
        return self.heartbeat_age() <= self.hb.stale_s

    @property
    def armed_by_core(self) -> bool:
        """This driver's :meth:`arm` was accepted, and since then neither its :meth:`disarm`
        was accepted nor a heartbeat said disarmed: the vehicle's arm is the core's own
        (a heartbeat that returns armed after a gap is not another station's)."""
        with self._state_lock:
            return self._armed_by_core

    def mode_age(self, now: float | None = None) -> float:
        """Time since the vehicle's heartbeats first gave :attr:`mode` (or it was set), s."""
        return (self.clock() if now is None else now) - self._mode_t

    @property
    def vehicle_seen(self) -> bool:
        return self.hb.count > 0

    @property
    def good_signatures(self) -> int:
        """Frames received whose MAVLink 2 signature verified against the key (0 without one):
        that a signed link is signed both ways, not only outgoing."""
        return int(self._conn.mav.signing.goodsig_count)

    @property
    def gain(self) -> float:
        """The vehicle's joystick gain (JS_GAIN_DEFAULT; 1 until read)."""
        g = self.params.get("JS_GAIN_DEFAULT", 1.0)
        return g if math.isfinite(g) and g > 0 else 1.0

    @property
    def effective_scaling(self) -> ManualScaling:
        """Full scale with the vehicle's JS_GAIN_DEFAULT and JS_THR_GAIN applied."""
        tg = self.params.get("JS_THR_GAIN", 1.0)
        return self.scaling.with_gain(self.gain, tg if math.isfinite(tg) and tg > 0 else 1.0)

    def loop_alive(self, now: float | None = None) -> bool:
        """``send_tau`` was called within ``loop_timeout_s`` (before the first call: disarmed)."""
        now = self.clock() if now is None else now
        with self._state_lock:
            if self._tau_t == -math.inf:
                return not self._armed
            return now - self._tau_t <= self.loop_timeout_s

    def drain(self) -> list:
        """Samples (AutopilotState, AttitudeSample, DepthSample, AutopilotText) since the last
        call, oldest first."""
        with self._state_lock:
            out = list(self._samples)
            self._samples.clear()
        return out + self._refusals.drain()

    def health(self, now: float | None = None) -> dict[str, LinkHealth]:
        now = self.clock() if now is None else now
        hb = self.hb.snapshot(now)
        state = "armed" if self.armed else "disarmed"
        if self.mode:
            state += f" {self.mode}"
        ptxt = self.params_text()
        detail = state + (f"; {ptxt}" if ptxt else "")
        gcs = self.gcs_sysid_param()
        if gcs is not None and int(gcs[1]) != self.sysid:
            detail += f"; {gcs[0]} is {gcs[1]:g}, not this GCS ({self.sysid}): its GCS failsafe ignores us"
        if not self.loop_alive(now):
            detail += "; control loop silent: heartbeat stopped"
        if self.param_refused:
            detail += f"; {self.param_refused}"
        ltxt = self.link_text()
        if ltxt:
            detail += f"; {ltxt}"
        if hb.detail and not self.vehicle_seen:
            detail = hb.detail
        hb = LinkHealth(hb.name, hb.rate_hz, hb.age_s, hb.decode_errors, hb.stale,
                        self.vehicle_seen and not hb.stale, detail)
        return {"thrusters": hb, "attitude": self.att.snapshot(now),
                "autopilot_depth": self.press.snapshot(now), "autopilot_gyro": self.yaw_rate.snapshot(now)}

    # ------------------------------------------------------------------ commands
    def send_tau(self, tau: np.ndarray) -> None:
        """Command tau = (X, Y, Z, N), N and N m, shape (4,); sent now and repeated at manual_hz.

        Each call also proves the control loop alive (``loop_timeout_s``)."""
        self.scaling.to_manual(tau)  # validate before storing: nothing half-applied
        with self._state_lock:
            self._tau = np.array(tau, dtype=float).reshape(4)
            self._tau_t = self.clock()
            self._neutral_after_loss = 0
        try:
            self._send_manual()
        except OSError as e:  # transport down: never raise into the control loop
            self.hb.note(f"send failed: {e}")

    def _current_manual(self, now: float) -> tuple[int, int, int, int]:
        scaling = self.effective_scaling
        with self._state_lock:
            # (the heartbeat lost but the ATTITUDE fresh: the vehicle hears the core, which
            # keeps clear of the wall through it: core.hwlink ``takes_commands``)
            live = (self._armed and (self.hb.age(now) <= self.hb.stale_s
                                     or self.att.age(now) <= self.att.stale_s)
                    and now - self._tau_t <= self.command_timeout_s)
            tau = self._tau.copy()
        return scaling.to_manual(tau) if live else NEUTRAL

    def _send_manual(self) -> None:
        now = self.clock()
        x, y, z, r = self._current_manual(now)
        with self._send_lock:
            self._conn.mav.manual_control_send(self.target_system, x, y, z, r, 0)
            self._last_manual_sent = now
            self.last_manual = (x, y, z, r)
            self.manual_sent += 1

    def _missing_params(self) -> list[tuple[str, ...]]:
        return [names for names in CONNECT_PARAMS if not any(n in self.params for n in names)]

    def _request_params(self, now: float) -> None:
        """PARAM_REQUEST_READ for every missing :data:`CONNECT_PARAMS` entry (all its names)."""
        with self._send_lock:
            for names in self._missing_params():
                for name in names:
                    self._conn.mav.param_request_read_send(self.target_system, self.target_component,
                                                           name.encode("ascii"), -1)
        self._param_sent = now
        self._param_tries += 1

    def _request_rates(self, now: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for each :data:`MESSAGE_RATES_HZ` entry not yet ACKed."""
        with self._send_lock:
            for msg_id, hz in MESSAGE_RATES_HZ.items():
                if msg_id not in self.rates_acked:
                    self._conn.mav.command_long_send(self.target_system, self.target_component,
                                                     mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                     float(msg_id), 1e6 / hz, 0, 0, 0, 0, 0)
        self._rate_sent = now
        self._rate_tries += 1

    def gcs_sysid_param(self) -> tuple[str, float] | None:
        """(name, value) of the vehicle's GCS id parameter under whichever name it has."""
        for name in CONNECT_PARAMS[-1]:
            if name in self.params:
                return name, self.params[name]
        return None

    def params_text(self) -> str:
        """The failsafe/gain parameters read at connect, for display ("" before any)."""
        units = {"FS_GCS_TIMEOUT": " s", "FS_PILOT_TIMEOUT": " s"}
        return ", ".join(f"{k} {self.params[k]:g}{units.get(k, '')}" for names in CONNECT_PARAMS
                         for k in names if k in self.params)

    def _send_heartbeat(self) -> None:
        with self._send_lock:
            self._conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            self._last_hb_sent = self.clock()
            self.heartbeats_sent += 1

    def wait_params(self, timeout_s: float) -> bool:
        """Ask for the missing :data:`CONNECT_PARAMS` and wait up to ``timeout_s`` (real time)
        for the joystick gain; True when it is known."""
        deadline = time.monotonic() + timeout_s
        if "JS_GAIN_DEFAULT" not in self.params:
            self._request_params(self.clock())
        while "JS_GAIN_DEFAULT" not in self.params and time.monotonic() < deadline:
            self._stop.wait(0.01)
        return "JS_GAIN_DEFAULT" in self.params

    def arm(self) -> None:
        """Arm by COMMAND_LONG ``MAV_CMD_COMPONENT_ARM_DISARM`` (param1 = 1); raises LinkError
        without an accepting ACK (with the vehicle's STATUSTEXT reason when it sent one).

        The joystick gain is read first (up to ``ack_timeout_s``) so that thrust is scaled
        right from the first command."""
        self.wait_params(self.ack_timeout_s)
        with self._state_lock:
            # an armed heartbeat while the arm is under way (ArduSub sends one with its ACK)
            # is the core's arm: read before this returns, it was "another station's"
            self._arm_pending = True
        try:
            self._command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, "arm", 1.0)
        except BaseException:
            with self._state_lock:
                self._arm_pending = self._armed_by_core = False
            raise
        with self._state_lock:
            self._arm_pending = False
            self._armed = True  # the next heartbeat confirms or corrects it
            self._armed_by_core = True

    def disarm(self) -> None:
        """Disarm by COMMAND_LONG ``MAV_CMD_COMPONENT_ARM_DISARM`` (param1 = 0); raises LinkError
        without an accepting ACK."""
        with self._state_lock:
            self._tau = np.zeros(4)
        self._command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, "disarm", 0.0)
        with self._state_lock:
            self._armed = False
            self._armed_by_core = False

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
            if self.mode != mode:
                self.mode, self._mode_t = mode, self.clock()

    def _command_long(self, command: int, what: str, *params: float) -> None:
        """Send COMMAND_LONG and wait for its COMMAND_ACK; LinkError if refused or unanswered.

        A refusal's error carries the STATUSTEXT the vehicle sent since the command (ArduPilot
        gives its reasons that way, e.g. "Arm: ..."), waiting up to 0.3 s for one."""
        p = list(params) + [0.0] * (7 - len(params))
        with self._state_lock:
            self._acks.clear()
            texts_before = list(self.statustexts)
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
                            reason = self._reason_since(texts_before)
                            raise LinkError(f"autopilot: {what} refused by sysid {self.target_system}"
                                            f" (COMMAND_ACK result {name}"
                                            + (f": {reason})" if reason else ")"))
                        return
                left = deadline - time.monotonic()
                if left <= 0:
                    raise LinkError(f"autopilot: no COMMAND_ACK for {what} (COMMAND_LONG {command}) from "
                                    f"sysid {self.target_system} within {self.ack_timeout_s:.1f} s "
                                    f"on {self.url}")
                self._ack_cv.wait(left)

    def _reason_since(self, before: list) -> str:
        """STATUSTEXTs that arrived after ``before`` (called with the state lock held)."""
        deadline = time.monotonic() + 0.3
        while True:
            new = [entry[2] for entry in list(self.statustexts) if entry not in before]
            if new or time.monotonic() >= deadline:
                return "; ".join(new)
            self._ack_cv.wait(deadline - time.monotonic())

    # ------------------------------------------------------------------ wall state out
    def report(self, status: WallStatus, *, min_distance_m: float = 0.1,
               max_distance_m: float = 50.0) -> None:
        """Show the wall state in a ground station: STATUSTEXT on a mode change and on each new
        alarm at once; DISTANCE_SENSOR (when there is a fix) and NAMED_VALUE_FLOAT
        (:data:`NAMED_VALUES`) at most at ``report_hz``. Never raises into the control loop.

        Parameters
        ----------
        status : WallStatus
            The engine's state this tick.
        min_distance_m, max_distance_m : float
            The sonar's detection range, m (DISTANCE_SENSOR min/max_distance).
        """
        try:
            self._report(status, min_distance_m, max_distance_m)
        except OSError as e:
            self.hb.note(f"send failed: {e}")

    def _report(self, st: WallStatus, min_m: float, max_m: float) -> None:
        now = self.clock()
        ms = int((now - self._t0) * 1000) & 0xFFFFFFFF
        texts = []
        if self._reported_mode != (st.mode, st.reason):
            if self._reported_mode is None or self._reported_mode[0] != st.mode:
                sev = mavlink.MAV_SEVERITY_CRITICAL if st.mode == "FAILSAFE" else mavlink.MAV_SEVERITY_NOTICE
                texts.append((sev, f"SS {st.mode}: {st.reason}"))
            self._reported_mode = (st.mode, st.reason)
        for key in st.alerts:
            if key in self._reported_alerts:
                continue
            self._reported_alerts.append(key)
            _, level, text = key
            if text.startswith("autopilot:"):
                continue  # the vehicle's own STATUSTEXT: a ground station has it already
            if level == "alarm":
                texts.append((mavlink.MAV_SEVERITY_ALERT, f"SS ALARM {text}"))
            elif level == "warning":
                texts.append((mavlink.MAV_SEVERITY_WARNING, f"SS {text}"))
        with self._send_lock:
            for sev, text in texts:
                self._conn.mav.statustext_send(sev, text.encode("utf-8", "replace")[:50])
            if now - self._last_report < self.report_period * 0.95:
                return
            self._last_report = now
            if math.isfinite(st.x):
                cov = 255 if not math.isfinite(st.x_var) else min(254, max(0, round(st.x_var * 1e4)))
                quality = 0 if not math.isfinite(st.quality) else min(100, max(1, round(st.quality * 100)))
                self._conn.mav.distance_sensor_send(
                    ms, int(round(min_m * 100)), int(round(max_m * 100)),
                    int(min(65535, max(0, round(st.x * 100)))), mavlink.MAV_DISTANCE_SENSOR_ULTRASOUND,
                    0, mavlink.MAV_SENSOR_ROTATION_NONE, cov, 0.0, 0.0, [0.0, 0.0, 0.0, 0.0], quality)
            values = (st.x, st.e_x, st.e_psi, st.e_z, float(MODE_CODES.get(st.mode, 99)))
            for name, v in zip(NAMED_VALUES, values):
                self._conn.mav.named_value_float_send(ms, name.encode("ascii"),
                                                      float(v) if math.isfinite(v) else float("nan"))
            self.reports_sent += 1

    # ------------------------------------------------------------------ threads
    def _write_loop(self) -> None:
        """Heartbeat at heartbeat_hz and MANUAL_CONTROL repeated so no gap exceeds 1/manual_hz,
        both only while the control loop is alive (module docstring); parameter and message
        rate requests once the vehicle is seen."""
        while not self._stop.is_set():
            now = self.clock()
            try:
                alive = self.loop_alive(now)
                if alive and now - self._last_hb_sent >= self.heartbeat_period:
                    self._send_heartbeat()
                if now - self._last_manual_sent >= self.manual_period * 0.95:
                    if alive:
                        self._send_manual()
                    elif self._neutral_after_loss < NEUTRAL_ON_LOOP_LOSS:
                        self._neutral_after_loss += 1
                        self._send_manual()  # command_timeout_s <= loop_timeout_s: neutral
                if (self.vehicle_seen and self._param_tries < 3 and now - self._param_sent > 2.0
                        and self._missing_params()):
                    self._request_params(now)
                if (self.vehicle_seen and self._rate_tries < 3 and now - self._rate_sent > 2.0
                        and len(self.rates_acked) < len(MESSAGE_RATES_HZ)):
                    self._request_rates(now)
            except OSError as e:  # no peer yet on udpin, port gone: keep trying
                self.hb.note(f"send failed: {e}")
            except Exception as e:  # noqa: BLE001 - this writer's defect: loud, never fatal
                # (as the reader's, :meth:`_read_loop`: a writer that died would silence the
                # GCS heartbeat and MANUAL_CONTROL with nothing saying why)
                self._link_refused(f"writer failed: {type(e).__name__}: {e}")
            due = min(self._last_hb_sent + self.heartbeat_period,
                      self._last_manual_sent + self.manual_period * 0.95)
            self._stop.wait(min(0.05, max(0.001, due - self.clock())))

    def _read_loop(self) -> None:
        """The reader thread: every message that arrives to :meth:`_read_one`, every frame
        refused counted (:meth:`_link_refused`). It never ends before :meth:`close`:

        - bytes that do not make a message of this vehicle (garbage, a cut frame, a bad CRC
          or signature, a field pymavlink cannot decode, a handler failing on one message)
          are refused one by one (:func:`read_arrived`, :meth:`_read_one`);
        - the socket failing (``OSError``) is the transport's fault: counted, and the loop
          waits a little and reads on; while it lasts no heartbeat arrives, so the engine
          sees the link's fault (heartbeat lost: neutral thrust, counted over
          ``LINK_FAULT_WINDOW_S``), never a "link error" at once;
        - anything else raised here is a defect of this reader, not of the input: it is
          counted and alerted the same way, with its type, so it is loud in the thrusters'
          health and the operator's alerts -- a reader thread that died instead would be
          silent, and the vehicle's heartbeat would look lost for good.
        """
        udp = isinstance(self._conn, mavutil.mavudp)
        while not self._stop.is_set():
            try:
                if udp:  # each datagram framed on its own (read_arrived)
                    self._read_udp()
                    continue
                try:
                    msg = self._conn.recv_match(blocking=True, timeout=0.1)
                except OSError:
                    raise
                except Exception as e:  # noqa: BLE001 - bad frames, signature failures
                    self._link_refused(f"receive: {type(e).__name__}: {e}")
                    continue
                if msg is not None:
                    self._read_one(msg)
            except OSError as e:   # the transport: counted, read on (module docstring)
                self._link_refused(f"receive failed: {os.strerror(e.errno) if e.errno else e}")
                self._stop.wait(0.05)
            except Exception as e:  # noqa: BLE001 - this reader's defect: loud, never fatal
                self._link_refused(f"reader failed: {type(e).__name__}: {e}")
                self._stop.wait(0.05)

    def _read_udp(self) -> None:
        """What arrived on the UDP socket within 0.1 s, read under the connection's lock
        (:func:`read_arrived`: pymavlink's connection is not thread safe)."""
        try:
            ready, _, _ = select.select([self._conn.fd], [], [], 0.1)
        except (OSError, ValueError):
            ready = []
        if not ready:
            return
        msgs, refusals = read_arrived(self._conn, lock=self._send_lock)
        for why in refusals:
            self._link_refused(f"receive: {why}")
        for msg in msgs:
            self._read_one(msg)

    def _read_one(self, msg) -> None:
        """One received message: a bad frame refused (:meth:`_link_refused`), another system's
        or an unknown message id ignored and counted (:meth:`_ignore`), the vehicle's taken
        (:meth:`_take`), a failure refused and gone past."""
        t = self.clock()
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self._link_refused(f"bad frame: {getattr(msg, 'reason', '')}", t)
            return
        if mtype.startswith("UNKNOWN_"):
            # pymavlink's MAVLink_unknown: no CRC extra to check it with, no signature checked,
            # not even its header read (its sysid is none)
            self._ignore("unknown", f"message id {mtype.removeprefix('UNKNOWN_')}")
            return
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if src != self.target_system:
            self._ignore("foreign", f"sysid {src} compid {comp} {mtype}")
            return
        if mtype in AUTOPILOT_OWN and comp != self.target_component:
            self._ignore("component", f"compid {comp} {mtype}")
            return
        try:
            self._take(msg, mtype, t)
        except Exception as e:  # noqa: BLE001 - one message, never the reader thread
            self._link_refused(f"{mtype} not handled: {type(e).__name__}: {e}", t)

    def _link_refused(self, why: str, t: float | None = None) -> None:
        """A frame or message refused on the link, or its transport failing (``why``, one
        line): counted as the thrusters' decode error with ``why`` as the last link error
        (their health's detail), and handed on as a :class:`core.messages.DeviceRefusal` for
        the operator's alerts -- the first at once, then at most one every
        :data:`core.drivers.REFUSAL_ALERT_S` with the count since the last, as every
        driver's refusals (:meth:`core.drivers.SampleBuffer._refuse`; thread safe). Never
        raises: one bad message must not latch a FAILSAFE."""
        with self._state_lock:
            self.link_error_text = why
        self._refusals._refuse(self.clock() if t is None else t, why)

    @property
    def link_errors(self) -> int:
        """Frames and messages refused on the link, and its transport's errors (:meth:`_link_refused`)."""
        return self._refusals.refused

    def _ignore(self, kind: str, what: str) -> None:
        """Traffic that is no error and not this driver's (:data:`IGNORED_KINDS`): another
        system's (a ground station beside the core: the vehicle routes its heartbeat here),
        a message id the dialect does not have (newer firmware's): counted and the last
        named in the health's detail, not alerted."""
        with self._state_lock:
            self.ignored[kind] = self.ignored.get(kind, 0) + 1
            self.ignored_last[kind] = what

    def link_text(self) -> str:
        """The link's refusals and ignored traffic, for the thrusters' health ("" when none):
        "2 link errors (last: bad frame: invalid MAVLink CRC ...); ignored: 5 from other
        systems (last: sysid 7 compid 1 HEARTBEAT)"."""
        with self._state_lock:
            parts = []
            if self.link_errors:
                parts.append(f"{self.link_errors} link error{'s' if self.link_errors > 1 else ''} "
                             f"(last: {self.link_error_text})")
            ign = [f"{self.ignored[k]} {words} (last: {self.ignored_last[k]})"
                   for k, words in IGNORED_KINDS.items() if k in self.ignored]
            if ign:
                parts.append("ignored: " + ", ".join(ign))
        return "; ".join(parts)

    def _take(self, msg, mtype: str, t: float) -> None:
        """One message from the vehicle, bounded by physics before it is used (module docstring)."""
        if mtype == "HEARTBEAT":
            if msg.type == mavlink.MAV_TYPE_GCS:
                return
            armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            mode = ARDUSUB_MODES.get(msg.custom_mode, str(msg.custom_mode))
            with self._state_lock:
                self._armed = armed
                if not armed:
                    self._armed_by_core = False
                elif self._arm_pending:
                    self._armed_by_core = True
                if mode != self.mode:
                    self.mode, self._mode_t = mode, t
                self._samples.append(AutopilotState(t=t, armed=armed, mode=mode))
            self.hb.set_connected(True)
            self.hb.mark(t)
        elif mtype == "ATTITUDE":
            why = attitude_refusal(msg.roll, msg.pitch, msg.yaw)
            if why:
                self.att.add_errors(1, why)
                return
            if not self._attitude_boot_time(int(msg.time_boot_ms), t):
                return
            with self._state_lock:
                self._samples.append(AttitudeSample(t=t - self.latency_s, phi=msg.roll, theta=msg.pitch,
                                                    psi=msg.yaw))
            self.att.set_connected(True)
            self.att.mark(t)
            self._take_yaw_rate(msg.yawspeed, t)
        elif mtype == "SCALED_PRESSURE2":
            z = (msg.press_abs * 100.0 - self.p_atm_pa) / (self.rho * G)
            why = depth_refusal(msg.press_abs, z)
            if not why:  # and within the Bar30's own range (core.limits.BAR30_PRESSURE)
                try:
                    check(BAR30_PRESSURE, msg.press_abs, "SCALED_PRESSURE2")
                except OutOfBounds as e:
                    why = f"SCALED_PRESSURE2 refused: {e}"
            if why:
                self.press.add_errors(1, why)
                return
            with self._state_lock:
                self._samples.append(DepthSample(t=t - self.latency_s, z=z))
            self.press.set_connected(True)
            self.press.mark(t)
        elif mtype == "PARAM_VALUE":
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else \
                msg.param_id.decode("ascii", "replace").rstrip("\x00")
            why = param_refusal(name, float(msg.param_value))
            if why:
                self.param_refused = why
                self.hb.add_errors(1, why)
                return
            self.params[name] = float(msg.param_value)
        elif mtype == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode("utf-8", "replace")
            text = text.rstrip("\x00")
            level = ("alarm" if msg.severity <= _ALARM_SEVERITY else
                     "warning" if msg.severity == _WARNING_SEVERITY else "info")
            with self._ack_cv:
                self.statustexts.append((t, int(msg.severity), text))
                self._samples.append(AutopilotText(t=t, level=level, text=text))
                self._ack_cv.notify_all()
        elif mtype == "COMMAND_ACK":
            if not self._ack_for_us(msg):
                return
            with self._ack_cv:
                if (msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
                        and msg.result == mavlink.MAV_RESULT_ACCEPTED):
                    # ArduSub's ACK does not say which message: count one per accepted ACK
                    pending = [m for m in MESSAGE_RATES_HZ if m not in self.rates_acked]
                    if pending:
                        self.rates_acked.add(pending[0])
                self._acks.append(msg)
                self._ack_cv.notify_all()

    def _ack_for_us(self, msg) -> bool:
        """A COMMAND_ACK is an answer to this driver's command only when it comes from the
        component commanded (``target_component``; the sysid is checked by :meth:`_read_one`)
        and is addressed to this GCS or to everyone: MAVLink 2's ``target_system`` and
        ``target_component`` each this driver's id or 0 (the common.xml rule; a MAVLink 1 ACK
        has neither, read as 0). Another component's ACK, or one to another ground station
        (its own disarm), would otherwise confirm a command the autopilot never got."""
        return (msg.get_srcComponent() == self.target_component
                and int(getattr(msg, "target_system", 0) or 0) in (self.sysid, 0)
                and int(getattr(msg, "target_component", 0) or 0) in (self.compid, 0))

    def _attitude_boot_time(self, ms: int, t: float) -> bool:
        """An ATTITUDE's ``time_boot_ms`` against the stream's (:func:`boot_time_step`),
        received at ``t`` s. In sequence or a little back (reordered): taken. The same again: a
        copy (two routes, a router repeating), ignored and counted: no news of the vehicle.
        Further back or ahead: ignored and counted ("late", "ahead"), a candidate of a new stream,
        which starts only when :data:`REBOOT_CONFIRM` in a row continue it while the old stream
        has been silent :data:`BOOT_STREAM_GAP_S` (one late copy, a second route's, a replay,
        changes nothing: review 20 finding 1, one such ATTITUDE disarmed a vehicle in a
        current). A new stream that began after the old one fell silent (its boot time within
        the time since, plus :data:`BOOT_MS_AHEAD_SLACK_MS`) is the autopilot rebooted: it is
        disarmed whatever its last heartbeat said (the core's arm over; an alarm says why).
        Any other (a delayed route outliving the direct one) is taken as the stream, named.
        Returns whether to take it."""
        with self._state_lock:
            last, last_t = self._att_boot_ms, self._att_boot_t
            step = boot_time_step(last, t - last_t, ms)
            if step in ("back", "ahead"):
                step = self._new_boot_stream(step, ms, t)
            if step in ("next", "rebooted", "rebased"):
                self._att_boot_ms, self._att_boot_t = ms, t
                self._boot_candidate = None
            if step == "rebooted" and self._armed:
                self._armed = self._armed_by_core = False
                self._samples.append(AutopilotState(t=t, armed=False, mode=self.mode))
                self._samples.append(AutopilotText(
                    t=t, level="alarm",
                    text=f"autopilot rebooted (its ATTITUDE's boot time went back from "
                         f"{last / 1000:.1f} s to {ms / 1000:.1f} s): disarmed"))
            elif step == "rebased":
                self._samples.append(AutopilotText(
                    t=t, level="warning",
                    text=f"the autopilot's ATTITUDE stream moved from a boot time of "
                         f"{last / 1000:.1f} s to {ms / 1000:.1f} s (the old stream silent "
                         f"{t - last_t:.1f} s; no reboot: the new one is older than that)"))
        if step in ("repeated", "late", "ahead"):
            self._ignore(step, f"time_boot_ms {ms}" + (f" (the stream's {last})" if step != "repeated" else ""))
        return step not in ("repeated", "late", "ahead")

    def _new_boot_stream(self, step: str, ms: int, t: float) -> str:
        """A boot time off the stream ("back" or "ahead" of :func:`boot_time_step`), under the
        state lock: "late" / "ahead" (ignored: the candidate of a new stream counted on), or,
        the :data:`REBOOT_CONFIRM`-th in a row in sequence with each other, the old stream
        silent :data:`BOOT_STREAM_GAP_S`: "rebooted" (the new stream began since the old one
        fell silent) or "rebased" (it did not: a delayed route's)."""
        cand = self._boot_candidate
        n = 1
        if cand is not None and boot_time_step(cand[0], t - cand[1], ms) == "next":
            n = cand[2] + 1
        self._boot_candidate = (ms, t, n)
        silent = t - self._att_boot_t
        if n < REBOOT_CONFIRM or silent < BOOT_STREAM_GAP_S:
            return "late" if step == "back" else "ahead"
        began_since = step == "back" and ms <= silent * 1000.0 + BOOT_MS_AHEAD_SLACK_MS
        return "rebooted" if began_since else "rebased"

    def _take_yaw_rate(self, yawspeed: float, t: float) -> None:
        """ATTITUDE's yawspeed (rad/s) as a :class:`GyroSample`, bounded by the autopilot's gyro
        range (:data:`core.limits.ARDUSUB_YAW_RATE`); a value outside is refused and counted."""
        try:
            r_deg = check(ARDUSUB_YAW_RATE, math.degrees(yawspeed) if math.isfinite(yawspeed) else yawspeed,
                          "ATTITUDE")
        except OutOfBounds as e:
            self.yaw_rate.add_errors(1, f"refused: {e}")
            return
        with self._state_lock:
            self._samples.append(GyroSample(t=t - self.latency_s, r=math.radians(r_deg)))
        self.yaw_rate.set_connected(True)
        self.yaw_rate.mark(t)

    def close(self) -> None:
        """Send neutral, stop the threads and close the connection (idempotent). The heartbeat
        stops with the threads, so the vehicle's GCS failsafe takes over."""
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
