"""Water Linked DVL A50 / A125: the TCP JSON API and the serial sentences (``docs/PROTOCOLS.md`` §7).

From Water Linked's protocol documentation (docs.waterlinked.com/dvl/dvl-json-protocol and
/dvl/dvl-serial-protocol; serial protocol 2.6/2.7, JSON json_v3.1/3.2):

**TCP JSON** (the DVL is a TCP server on port :data:`TCP_PORT`, 16171): one JSON object per
line. Reports the DVL sends on its own:

- ``"type": "velocity"`` (or ``"velocity_water"`` in water tracking), 2-15 Hz: ``vx vy vz``
  (m/s), ``fom`` (figure of merit, m/s), ``covariance`` (3x3, (m/s)^2), ``altitude`` (m),
  ``velocity_valid``, ``status`` (bit 0: high temperature, thermal shutdown soon),
  ``transducers`` (four of ``id`` 0-3, ``velocity`` m/s, ``distance`` m along the beam,
  ``rssi`` and ``nsd`` dBm, ``beam_valid``), ``time`` (ms since the last report),
  ``time_of_validity`` (centre of the ping) and ``time_of_transmission`` (Unix us),
  ``tracking_mode``, ``format``;
- ``"type": "position_local"``, 5 Hz: dead reckoning ``ts`` (s), ``x y z`` (m), ``std`` (m),
  ``roll pitch yaw`` (deg), ``status``.

Commands the host sends, ``{"command": ...}``: ``get_config``, ``set_config`` (with
``parameters``), ``reset_dead_reckoning``, ``calibrate_gyro``, ``trigger_ping``; each is
answered by ``"type": "response"`` with ``response_to``, ``success``, ``error_message`` and
``result`` (the configuration for get_config).

**Serial** (115200 8N1): sentences ``w`` + direction (``r`` from the DVL, ``c`` to it) +
command letter, comma-separated fields, ``*`` and a CRC-8 of every byte before the ``*`` as
two lower-case hex digits (polynomial 0x07, init 0, no reflection, no final xor: the
CRC-8 whose check value of ``123456789`` is 0xF4), then LF, CR LF or CR:

- ``wrz,vx,vy,vz,valid(y/n),altitude,fom,cov(9 entries ';'),time_of_validity,time_of_transmission,time,status``
- ``wrs,...`` the same without altitude (water tracking)
- ``wru,id,velocity,distance,rssi,nsd`` (one per transducer per report)
- ``wrp,time_stamp,x,y,z,pos_std,roll,pitch,yaw,status`` (dead reckoning)
- ``wra`` ack, ``wrn`` nak, ``wr?`` malformed, ``wr!`` bad checksum; ``wrc,...`` the configuration.

**Axes** (docs.waterlinked.com/dvl/axes): x forward (the LED), y right, z down; velocities are
given in the *vehicle frame*, the body frame turned by the configured
``mounting_rotation_offset`` theta (the clockwise angle, seen from above, from the vehicle's
forward axis to the DVL's): ``v_vehicle = Rz(theta) v_body``. That frame is already the
core's body frame (x forward, y starboard, z down), so :func:`to_dvl_sample` passes vx vy vz
through, turned only by the extra ``mounting_deg`` the host applies (0 when the DVL's own
offset is set).

**Bounds**: decoders decode values as sent (types and structure checked: numbers, a 3x3
covariance, the transducer list); :func:`to_dvl_sample` bounds what it hands on by the
model (:mod:`core.limits`, ``WATERLINKED_*``, from Water Linked's DVL comparison,
docs.waterlinked.com/dvl/overview: A50 altitude 0.05-50 m, velocity up to 3.75 m/s; A125
0.05-125 m, 9 m/s; water tracking 7.5 m/s) and the report's own latency (0-1 s), and refuses
a report outside with :class:`core.limits.OutOfBounds` (docs/PROTOCOLS.md §6).
"""
from __future__ import annotations

import dataclasses
import json
import math
import re
from dataclasses import dataclass, field

import numpy as np

from core import limits as L
from core.messages import DvlSample
from core.protocols import DecodeError
from core.protocols.stream import ByteStream

#: The DVL's TCP JSON server port.
TCP_PORT = 16171
#: Factory serial settings.
BAUD = 115200
#: Longest line accepted, bytes: a velocity report with four transducers is ~1.2 kB of JSON.
MAX_LINE = 4096
_EOL = re.compile(rb"[\r\n]")
#: Number of transducers (ids 0-3).
N_TRANSDUCERS = 4


#: The models whose bounds :func:`to_dvl_sample` applies (core.limits.WATERLINKED_VELOCITY, _ALTITUDE).
MODELS = tuple(L.WATERLINKED_VELOCITY)
#: Status bit 0: high temperature, thermal shutdown soon.
STATUS_HIGH_TEMPERATURE = 0x01
#: The status bits Water Linked's protocol names (JSON and serial: "bit 0 high temperature,
#: DVL will soon enter thermal shutdown"; the others are reserved).
STATUS_BITS = {STATUS_HIGH_TEMPERATURE: "high temperature, thermal shutdown soon"}


def status_text(status: int) -> str:
    """The status bits set, each named (``"status 0x01: bit 0 high temperature, thermal
    shutdown soon"``; a bit the protocol does not name is "reserved"); "" when none is."""
    if not status:
        return ""
    bits = [f"bit {b} {STATUS_BITS.get(1 << b, 'reserved')}" for b in range(max(int(status).bit_length(), 1))
            if status >> b & 1]
    return f"status {status:#04x}: " + ", ".join(bits)


# --------------------------------------------------------------------------- records
@dataclass(frozen=True, slots=True)
class WlTransducer:
    """One beam: ``id`` 0-3, velocity along the beam (m/s), distance along the beam (m, -1 when
    nothing was decoded), rssi and nsd (dBm), beam_valid (JSON only; serial: distance >= 0)."""

    id: int
    velocity: float
    distance: float
    rssi: float
    nsd: float
    beam_valid: bool = True


@dataclass(frozen=True, slots=True)
class WlVelocity:
    """A velocity report (JSON ``velocity`` / ``velocity_water``, serial ``wrz`` / ``wrs``).

    Times as sent: ``time_ms`` since the previous report; ``time_of_validity_us`` and
    ``time_of_transmission_us``, Unix microseconds. ``covariance`` is the 3x3 matrix row by
    row (9 values, (m/s)^2). ``altitude`` is NaN in water tracking (``wrs``).
    """

    vx: float
    vy: float
    vz: float
    velocity_valid: bool
    altitude: float
    fom: float
    covariance: tuple[float, ...]
    time_of_validity_us: int
    time_of_transmission_us: int
    time_ms: float
    status: int
    transducers: tuple[WlTransducer, ...] = ()
    type: str = "velocity"
    tracking_mode: str = ""
    format: str = ""

    @property
    def velocity(self) -> np.ndarray:
        """(vx, vy, vz), m/s, shape (3,)."""
        return np.array([self.vx, self.vy, self.vz])

    @property
    def covariance_matrix(self) -> np.ndarray:
        """(m/s)^2, shape (3, 3)."""
        return np.array(self.covariance, dtype=float).reshape(3, 3)

    @property
    def latency(self) -> float:
        """time_of_transmission - time_of_validity, s: how long after the ping's centre the
        report left the DVL."""
        return (self.time_of_transmission_us - self.time_of_validity_us) * 1e-6

    @property
    def high_temperature(self) -> bool:
        return bool(self.status & STATUS_HIGH_TEMPERATURE)


@dataclass(frozen=True, slots=True)
class WlPosition:
    """A dead-reckoning report (JSON ``position_local``, serial ``wrp``): ``ts`` (s), position
    (m) in the frame of the run's start, ``std`` (m), angles in degrees as sent (SI: the
    ``roll``, ``pitch``, ``yaw`` properties, rad)."""

    ts: float
    x: float
    y: float
    z: float
    std: float
    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    status: int
    format: str = ""

    @property
    def roll(self) -> float:
        return math.radians(self.roll_deg)

    @property
    def pitch(self) -> float:
        return math.radians(self.pitch_deg)

    @property
    def yaw(self) -> float:
        return math.radians(self.yaw_deg)


@dataclass(frozen=True, slots=True)
class WlConfig:
    """The DVL's configuration (get_config's result, serial ``wrc``)."""

    speed_of_sound: float
    mounting_rotation_offset_deg: float
    acoustic_enabled: bool
    dark_mode_enabled: bool
    range_mode: str = "auto"
    periodic_cycling_enabled: bool = True

    @property
    def mounting_rotation_offset(self) -> float:
        return math.radians(self.mounting_rotation_offset_deg)


@dataclass(frozen=True, slots=True)
class WlResponse:
    """The answer to a JSON command; ``result`` is a :class:`WlConfig` for get_config, else None."""

    response_to: str
    success: bool
    error_message: str = ""
    result: WlConfig | None = None
    format: str = ""


@dataclass(frozen=True, slots=True)
class WlCommand:
    """A JSON command as sent by a host (what the simulated DVL reads)."""

    command: str
    parameters: tuple[tuple[str, object], ...] = ()


@dataclass(frozen=True, slots=True)
class WlReply:
    """A bare serial reply: ``kind`` "a" ack, "n" nak, "?" malformed request, "!" bad checksum."""

    kind: str


@dataclass(frozen=True, slots=True)
class WlOther:
    """A well-formed JSON object or serial sentence of a type this codec does not decode."""

    type: str
    text: str = field(default="", repr=False)


Record = WlVelocity | WlPosition | WlResponse | WlCommand | WlTransducer | WlConfig | WlReply | WlOther


# --------------------------------------------------------------------------- checks
def _num(what: str, v) -> float:
    """A JSON number as sent (a bool or text refused; NaN and inf kept: the conversion bounds)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise DecodeError(f"{what}: {v!r} is not a number")
    return float(v)


def _int(what: str, v) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (isinstance(v, float) and not v.is_integer()):
        raise DecodeError(f"{what}: {v!r} is not an integer")
    return int(v)


def _bool(what: str, v) -> bool:
    if not isinstance(v, bool):
        raise DecodeError(f"{what}: {v!r} is not true or false")
    return v


def _str(what: str, v) -> str:
    if not isinstance(v, str):
        raise DecodeError(f"{what}: {v!r} is not text")
    return v


def _get(obj: dict, key: str, kind: str):
    if key not in obj:
        raise DecodeError(f"Water Linked {kind}: '{key}' missing")
    return obj[key]


def _velocity_checked(kind: str, vx, vy, vz, valid, altitude, fom, cov, tov, tot, time_ms, status,
                      transducers=(), type_="velocity", tracking_mode="", fmt="") -> WlVelocity:
    n = lambda k, x: _num(f"Water Linked {kind} {k}", x)  # noqa: E731
    if len(cov) != 9:
        raise DecodeError(f"Water Linked {kind} covariance: {len(cov)} entries, expected 9 (3x3)")
    return WlVelocity(n("vx", vx), n("vy", vy), n("vz", vz), valid,
                      math.nan if altitude is None else n("altitude", altitude), n("fom", fom),
                      tuple(n(f"covariance[{i}]", c) for i, c in enumerate(cov)),
                      _int(f"Water Linked {kind} time_of_validity", tov),
                      _int(f"Water Linked {kind} time_of_transmission", tot), n("time", time_ms),
                      _int(f"Water Linked {kind} status", status), tuple(transducers), type_, tracking_mode, fmt)


def _transducer_checked(kind: str, tid, velocity, distance, rssi, nsd, beam_valid=None) -> WlTransducer:
    n = lambda k, x: _num(f"Water Linked {kind} {k}", x)  # noqa: E731
    dist = n("distance", distance)
    return WlTransducer(_int(f"Water Linked {kind} id", tid), n("velocity", velocity), dist, n("rssi", rssi),
                        n("nsd", nsd), dist >= 0 if beam_valid is None else beam_valid)


def _position_checked(kind: str, ts, x, y, z, std, roll, pitch, yaw, status, fmt="") -> WlPosition:
    n = lambda k, v: _num(f"Water Linked {kind} {k}", v)  # noqa: E731
    return WlPosition(n("ts", ts), n("x", x), n("y", y), n("z", z), n("std", std), n("roll", roll),
                      n("pitch", pitch), n("yaw", yaw), _int(f"Water Linked {kind} status", status), fmt)


def _config_checked(kind: str, sos, mro, acoustic, dark, range_mode="auto", cycling=True) -> WlConfig:
    return WlConfig(_num(f"Water Linked {kind} speed_of_sound", sos),
                    _num(f"Water Linked {kind} mounting_rotation_offset", mro),
                    _bool(f"Water Linked {kind} acoustic_enabled", acoustic),
                    _bool(f"Water Linked {kind} dark_mode_enabled", dark),
                    _str(f"Water Linked {kind} range_mode", range_mode),
                    _bool(f"Water Linked {kind} periodic_cycling_enabled", cycling))


# --------------------------------------------------------------------------- JSON
def decode_json(line: str | bytes) -> Record:
    """Decode one JSON line (a report, a response, or a host's command).

    Raises
    ------
    DecodeError
        Not JSON, not an object, a field missing or of the wrong type, or a value outside
        the bounds of the module docstring.
    """
    if isinstance(line, (bytes, bytearray)):
        try:
            line = bytes(line).decode("utf-8")
        except UnicodeDecodeError as e:
            raise DecodeError(f"Water Linked JSON: byte {e.start} is not UTF-8", e.start) from None
    try:
        obj = json.loads(line)
    except (ValueError, RecursionError) as e:
        raise DecodeError(f"Water Linked JSON: not JSON ({str(e)[:80]})") from None
    if not isinstance(obj, dict):
        raise DecodeError(f"Water Linked JSON: a {type(obj).__name__}, expected an object")
    if "command" in obj:
        params = obj.get("parameters") or {}
        if not isinstance(params, dict):
            raise DecodeError("Water Linked command: 'parameters' is not an object")
        return WlCommand(_str("Water Linked command", obj["command"]),
                         tuple((str(k), v) for k, v in params.items()))
    typ = obj.get("type")
    fmt = obj.get("format", "")
    fmt = fmt if isinstance(fmt, str) else ""
    if typ in ("velocity", "velocity_water"):
        k = typ
        cov = _get(obj, "covariance", k)
        if not (isinstance(cov, list) and len(cov) == 3 and all(isinstance(r, list) and len(r) == 3 for r in cov)):
            raise DecodeError(f"Water Linked {k} covariance: expected a 3x3 list of lists")
        trs = obj.get("transducers", [])
        if not isinstance(trs, list) or len(trs) > N_TRANSDUCERS:
            raise DecodeError(f"Water Linked {k} transducers: expected a list of at most {N_TRANSDUCERS}")
        beams = []
        for i, t in enumerate(trs):
            if not isinstance(t, dict):
                raise DecodeError(f"Water Linked {k} transducers[{i}]: not an object")
            kk = f"{k} transducers[{i}]"
            beams.append(_transducer_checked(kk, _get(t, "id", kk), _get(t, "velocity", kk), _get(t, "distance", kk),
                                             _get(t, "rssi", kk), _get(t, "nsd", kk),
                                             _bool(f"Water Linked {kk} beam_valid", _get(t, "beam_valid", kk))))
        alt = None if typ == "velocity_water" and "altitude" not in obj else _get(obj, "altitude", k)
        tm = obj.get("tracking_mode", "")
        return _velocity_checked(k, _get(obj, "vx", k), _get(obj, "vy", k), _get(obj, "vz", k),
                                 _bool(f"Water Linked {k} velocity_valid", _get(obj, "velocity_valid", k)),
                                 alt, _get(obj, "fom", k), [c for r in cov for c in r],
                                 _get(obj, "time_of_validity", k), _get(obj, "time_of_transmission", k),
                                 _get(obj, "time", k), _get(obj, "status", k), beams, typ,
                                 tm if isinstance(tm, str) else "", fmt)
    if typ == "position_local":
        k = typ
        return _position_checked(k, *(_get(obj, f, k) for f in ("ts", "x", "y", "z", "std", "roll", "pitch", "yaw",
                                                                 "status")), fmt)
    if typ == "response":
        k = "response"
        to = _str("Water Linked response response_to", _get(obj, "response_to", k))
        ok = _bool("Water Linked response success", _get(obj, "success", k))
        err = obj.get("error_message", "") or ""
        res = obj.get("result")
        cfg = None
        if to == "get_config" and ok:
            if not isinstance(res, dict):
                raise DecodeError("Water Linked get_config response: 'result' is not an object")
            cfg = _config_checked("get_config", _get(res, "speed_of_sound", k), _get(res, "mounting_rotation_offset", k),
                                  _get(res, "acoustic_enabled", k), _get(res, "dark_mode_enabled", k),
                                  res.get("range_mode", "auto"), res.get("periodic_cycling_enabled", True))
        return WlResponse(to, ok, _str("Water Linked response error_message", err), cfg, fmt)
    if isinstance(typ, str):
        return WlOther(typ, line if isinstance(line, str) else "")
    raise DecodeError("Water Linked JSON: no 'type' or 'command'")


def _json_line(obj: dict) -> bytes:
    return (json.dumps(obj, allow_nan=False, separators=(",", ":")) + "\n").encode()


def encode_command(command: str, parameters: dict | None = None) -> bytes:
    """A JSON command line: get_config, set_config (with ``parameters``), reset_dead_reckoning,
    calibrate_gyro, trigger_ping."""
    obj: dict = {"command": str(command)}
    if parameters is not None:
        obj["parameters"] = dict(parameters)
    return _json_line(obj)


def encode_velocity_json(v: WlVelocity) -> bytes:
    """The JSON line a DVL sends for ``v``."""
    cov = [list(v.covariance[i:i + 3]) for i in (0, 3, 6)]
    obj = {"time": v.time_ms, "vx": v.vx, "vy": v.vy, "vz": v.vz, "fom": v.fom, "covariance": cov,
           "altitude": v.altitude if math.isfinite(v.altitude) else -1.0,
           "transducers": [{"id": t.id, "velocity": t.velocity, "distance": t.distance, "rssi": t.rssi,
                            "nsd": t.nsd, "beam_valid": t.beam_valid} for t in v.transducers],
           "velocity_valid": v.velocity_valid, "status": v.status, "tracking_mode": v.tracking_mode or "bottom",
           "format": v.format or "json_v3.2", "type": v.type, "time_of_validity": v.time_of_validity_us,
           "time_of_transmission": v.time_of_transmission_us}
    return _json_line(obj)


def encode_position_json(p: WlPosition) -> bytes:
    return _json_line({"ts": p.ts, "x": p.x, "y": p.y, "z": p.z, "std": p.std, "roll": p.roll_deg,
                       "pitch": p.pitch_deg, "yaw": p.yaw_deg, "type": "position_local", "status": p.status,
                       "format": p.format or "json_v3.1"})


def encode_response(response_to: str, success: bool = True, error_message: str = "",
                    result: WlConfig | None = None) -> bytes:
    res = None
    if result is not None:
        res = {"speed_of_sound": result.speed_of_sound, "acoustic_enabled": result.acoustic_enabled,
               "dark_mode_enabled": result.dark_mode_enabled,
               "mounting_rotation_offset": result.mounting_rotation_offset_deg, "range_mode": result.range_mode,
               "periodic_cycling_enabled": result.periodic_cycling_enabled}
    return _json_line({"response_to": response_to, "success": bool(success), "error_message": error_message,
                       "result": res, "format": "json_v3.1", "type": "response"})


# --------------------------------------------------------------------------- serial
def _crc8_bitwise(c: int) -> int:
    """One byte through the CRC-8 register, bit by bit (polynomial 0x07)."""
    for _ in range(8):
        c = ((c << 1) ^ 0x07) & 0xFF if c & 0x80 else (c << 1) & 0xFF
    return c


#: The register after one byte, for each value of (register xor byte): built from the
#: polynomial at import, so the sentence checksum is one lookup a byte.
_CRC8_TABLE = bytes(_crc8_bitwise(i) for i in range(256))


def crc8(data: bytes) -> int:
    """Water Linked's sentence checksum: CRC-8, polynomial 0x07, init 0x00, no reflection, no
    final xor (``crc8(b"123456789") == 0xF4``)."""
    c = 0
    table = _CRC8_TABLE
    for b in bytes(data):
        c = table[c ^ b]
    return c


def _sentence(body: str) -> bytes:
    b = body.encode("ascii")
    return b + b"*%02x\r\n" % crc8(b)


def _fnum(text: str, what: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise DecodeError(f"{what}: {text!r} is not a number") from None
    return x


def _yn(text: str, what: str) -> bool:
    if text not in ("y", "n"):
        raise DecodeError(f"{what}: {text!r}, expected y or n")
    return text == "y"


def _fint(text: str, what: str) -> int:
    try:
        return int(text)
    except ValueError:
        try:
            x = float(text)
        except ValueError:
            raise DecodeError(f"{what}: {text!r} is not an integer") from None
        if not (math.isfinite(x) and x.is_integer()):
            raise DecodeError(f"{what}: {text!r} is not an integer") from None
        return int(x)


_N_FIELDS = {"z": 11, "s": 10, "u": 5, "p": 9, "c": 6}


def decode_sentence(line: str | bytes, require_checksum: bool = True) -> Record:
    """Decode one serial sentence (with or without its line end).

    Raises
    ------
    DecodeError
        No ``w`` start, a missing (when ``require_checksum``) or wrong checksum, a wrong
        number of fields, a field that is not a number, or a value out of bounds.
    """
    if isinstance(line, (bytes, bytearray)):
        try:
            line = bytes(line).decode("ascii")
        except UnicodeDecodeError as e:
            raise DecodeError(f"Water Linked sentence: non-ASCII byte at offset {e.start}", e.start) from None
    s = line.rstrip("\r\n")
    if not s.startswith("w") or len(s) < 3:
        raise DecodeError(f"Water Linked sentence {s[:16]!r}: expected 'w' and a direction and command", 0)
    star = s.rfind("*")
    if star >= 0:
        body, ck = s[:star], s[star + 1:]
        if len(ck) != 2 or any(c not in "0123456789abcdefABCDEF" for c in ck):
            raise DecodeError(f"Water Linked sentence {s[:4]!r}: checksum {ck!r} is not two hex digits", star + 1)
        want = crc8(body.encode("ascii"))
        if int(ck, 16) != want:
            raise DecodeError(f"Water Linked {body[:3]} offset {star + 1}: checksum {ck}, computed {want:02x}", star + 1)
    elif require_checksum:
        raise DecodeError(f"Water Linked sentence {s[:4]!r}: no '*' checksum (the DVL always sends one)", len(s))
    else:
        body = s
    direction, cmd = body[1], body[2]
    if direction == "c":
        return WlCommand("w" + body[1:3], tuple((str(i), f) for i, f in enumerate(body.split(",")[1:])))
    if direction != "r":
        raise DecodeError(f"Water Linked sentence {body[:3]!r}: direction {direction!r}, expected 'r' or 'c'", 1)
    f = body.split(",")[1:]
    kind = "w" + body[1:3]
    if cmd in "an?!" and not f and len(body) == 3:
        return WlReply(cmd)
    n = _N_FIELDS.get(cmd)
    if n is None:
        return WlOther(kind, body)
    if len(f) != n:
        raise DecodeError(f"Water Linked {kind}: {len(f)} fields, expected {n}")
    if cmd in "zs":
        water = cmd == "s"
        vals = [_fnum(x, f"Water Linked {kind} field {i + 1}") for i, x in enumerate(f[:3])]
        valid = _yn(f[3], f"Water Linked {kind} valid")
        i = 4
        alt = None
        if not water:
            alt = _fnum(f[4], f"Water Linked {kind} altitude")
            i = 5
        fom = _fnum(f[i], f"Water Linked {kind} fom")
        cov = [_fnum(x, f"Water Linked {kind} covariance") for x in f[i + 1].split(";")]
        tov = _fint(f[i + 2], f"Water Linked {kind} time_of_validity")
        tot = _fint(f[i + 3], f"Water Linked {kind} time_of_transmission")
        tms = _fnum(f[i + 4], f"Water Linked {kind} time")
        st = _fint(f[i + 5], f"Water Linked {kind} status")
        return _velocity_checked(kind, *vals, valid, alt, fom, cov, tov, tot, tms, st,
                                 type_="velocity_water" if water else "velocity",
                                 tracking_mode="water" if water else "bottom")
    if cmd == "u":
        return _transducer_checked(kind, _fint(f[0], f"Water Linked {kind} id"),
                                   *(_fnum(x, f"Water Linked {kind} field {i + 2}") for i, x in enumerate(f[1:])))
    if cmd == "p":
        vals = [_fnum(x, f"Water Linked {kind} field {i + 1}") for i, x in enumerate(f[:8])]
        return _position_checked(kind, *vals, _fint(f[8], f"Water Linked {kind} status"))
    # wrc: speed_of_sound, mounting_rotation_offset, acoustic, dark, range_mode, periodic cycling
    return _config_checked(kind, _fnum(f[0], f"Water Linked {kind} speed_of_sound"),
                           _fnum(f[1], f"Water Linked {kind} mounting_rotation_offset"),
                           _yn(f[2], f"Water Linked {kind} acoustic_enabled"),
                           _yn(f[3], f"Water Linked {kind} dark_mode_enabled"), f[4],
                           _yn(f[5], f"Water Linked {kind} periodic_cycling_enabled"))


def _g(x: float) -> str:
    return f"{x:.3f}"


def encode_wrz(v: WlVelocity) -> bytes:
    """The ``wrz`` (or, for a water-tracking report, ``wrs``) sentence of ``v``, CR LF ended."""
    cov = ";".join(f"{c:.6g}" for c in v.covariance)
    alt = "" if v.type == "velocity_water" else f",{(v.altitude if math.isfinite(v.altitude) else -1.0):.2f}"
    head = "wrs" if v.type == "velocity_water" else "wrz"
    return _sentence(f"{head},{_g(v.vx)},{_g(v.vy)},{_g(v.vz)},{'y' if v.velocity_valid else 'n'}{alt},"
                     f"{_g(v.fom)},{cov},{v.time_of_validity_us},{v.time_of_transmission_us},{v.time_ms:.2f},{v.status}")


def encode_wru(t: WlTransducer) -> bytes:
    return _sentence(f"wru,{t.id},{_g(t.velocity)},{t.distance:.2f},{t.rssi:.0f},{t.nsd:.0f}")


def encode_wrp(p: WlPosition) -> bytes:
    return _sentence(f"wrp,{p.ts:.3f},{p.x:.2f},{p.y:.2f},{p.z:.2f},{p.std:.1f},{p.roll_deg:.1f},"
                     f"{p.pitch_deg:.1f},{p.yaw_deg:.1f},{p.status}")


def encode_serial_command(command: str, *fields: str) -> bytes:
    """A host's sentence (``wcr``, ``wcg``, ``wcc``, ``wcs,...``) with its checksum."""
    return _sentence(",".join((command, *fields)))


# --------------------------------------------------------------------------- stream
class WaterlinkedStream(ByteStream):
    """Incremental parser of what a Water Linked DVL sends: JSON lines (TCP) or serial
    sentences, told apart by their first byte (``{`` or ``w``), ended by LF, CR LF or CR.

    A line that does not decode (bad JSON, bad checksum, a value out of bounds) counts in
    ``errors`` and is dropped; a line longer than :data:`MAX_LINE` is refused as soon as it is
    seen (its bytes are dropped up to the next line end); bytes of a line that starts with
    neither ``{`` nor ``w`` count in ``skipped_bytes`` and as an error. Well-formed records
    of types this codec does not decode count in ``ignored``.
    """

    def __init__(self, max_line: int = MAX_LINE):
        super().__init__()
        self._max = int(max_line)
        self._discarding = False
        self.ignored = 0
        self.records = 0
        self._offset = 0

    def feed_events(self, data: bytes) -> list[tuple[int, object]]:
        """Append ``data``; ``(stream offset, record or DecodeError)`` for each line it ends."""
        self._buf += data
        buf = self._buf
        events: list[tuple[int, object]] = []
        start = 0
        n = len(buf)
        while start < n:
            m = _EOL.search(buf, start)
            if m is None:
                break
            j = m.start()
            raw = bytes(buf[start:j])
            off = self._offset + start
            start = j + 1
            if self._discarding:
                self._discarding = False
                self.skipped_bytes += len(raw) + 1
                continue
            if not raw.strip():
                continue
            head = raw.lstrip()[:1]
            try:
                if head == b"{":
                    rec = decode_json(raw)
                elif head == b"w":
                    rec = decode_sentence(raw)
                else:
                    raise DecodeError(f"Water Linked: line starts {raw[:8]!r}, neither '{{' (JSON) nor 'w' (serial)")
            except DecodeError as e:
                self._error(str(e), len(raw) + 1)
                events.append((off, e))
                continue
            if isinstance(rec, WlOther):
                self.ignored += 1
            self.records += 1
            events.append((off, rec))
        self._offset += start
        del buf[:start]
        if self._discarding:  # the rest of a line already refused: dropped, not counted again
            self._offset += len(buf)
            self._skip(len(buf))
        elif len(buf) > self._max:
            e = DecodeError(f"Water Linked: {len(buf)} bytes without a line end (longest line {self._max})")
            events.append((self._offset, e))
            self._offset += len(buf)
            self._reject(str(e), len(buf))
            self._discarding = True
        return events

    def feed(self, data: bytes) -> list[Record]:
        return [r for _o, r in self.feed_events(data) if not isinstance(r, DecodeError)]


def iter_waterlinked(data: bytes) -> list[Record]:
    """Every record in a capture (JSON lines, serial sentences, or both)."""
    return WaterlinkedStream().feed(data + b"\n")


# --------------------------------------------------------------------------- conversion
def mount_rotate(vx: float, vy: float, mounting_deg: float) -> tuple[float, float]:
    """``Rz(theta) (vx, vy)``: a velocity in a frame turned ``theta`` clockwise (seen from
    above) from the vehicle's forward axis, in the vehicle's frame (Water Linked's
    mounting_rotation_offset convention, docs.waterlinked.com/dvl/axes)."""
    m = math.radians(mounting_deg)
    c, s = math.cos(m), math.sin(m)
    return c * vx - s * vy, s * vx + c * vy


def check_quality(rec: WlVelocity, what: str) -> None:
    """Refuse a valid report whose own quality figures say its velocity is not one
    (:mod:`core.limits`): a figure of merit beyond ``WATERLINKED_FOM`` (or negative, or not
    finite), a covariance with an entry not finite or a variance (its diagonal) < 0, or,
    where the report lists its beams (JSON ``transducers``; a serial ``wrz`` does not, its
    ``wru`` come apart), fewer than ``WATERLINKED_MIN_BEAMS`` with ``beam_valid``.

    Raises
    ------
    core.limits.OutOfBounds
        Naming the record (``what``), the field, its value and the bound.
    """
    L.check(L.WATERLINKED_FOM, rec.fom, what)
    cov = rec.covariance
    for i, c in enumerate(cov):
        key = f"covariance[{i // 3}][{i % 3}]"
        if i % 4 == 0:
            L.check(dataclasses.replace(L.WATERLINKED_VARIANCE, key=key), c, what)
        elif not math.isfinite(c):
            raise L.OutOfBounds(f"{what}: {key}: {c!r} is not a finite number (a covariance is finite)")
    if rec.transducers:
        valid = sum(1 for b in rec.transducers if b.beam_valid)
        if valid < L.WATERLINKED_MIN_BEAMS:
            raise L.OutOfBounds(f"{what}: {valid} of {len(rec.transducers)} beams valid (beam_valid), a velocity "
                                f"needs {L.WATERLINKED_MIN_BEAMS} (three beams give its three components)")


def to_dvl_sample(rec: WlVelocity, t: float, model: str = "a50", mounting_deg: float = 0.0) -> DvlSample:
    """The body-frame :class:`DvlSample` of a velocity report that arrived at ``t``, bounded by
    the model.

    The sample is stamped at the ping: ``t`` less the DVL's own ``time_of_transmission -
    time_of_validity``. A valid report (``velocity_valid``) gives u, v, w = vx, vy, vz turned
    by ``mounting_deg`` (:func:`mount_rotate`); an invalid one NaN velocities and ``valid``
    False. The altitude of an invalid report is kept only inside the model's range (the DVL
    sends -1 when it has none).

    Raises
    ------
    core.limits.OutOfBounds
        A latency outside 0-1 s or a ``time`` not finite and >= 0; a valid report with a
        velocity component beyond the model's (water tracking: 7.5 m/s), of a quality the
        DVL itself calls poor (:func:`check_quality`) or, bottom tracking, an altitude
        outside its range. The message names the status bits set (:func:`status_text`).
    """
    if model not in L.WATERLINKED_VELOCITY:
        raise ValueError(f"dvl.model: {model!r} is not one of {MODELS}")
    st = status_text(rec.status)
    what = f"Water Linked {rec.type} report" + (f" ({st})" if st else "")
    t_ping = t - L.check(L.WATERLINKED_LATENCY, rec.latency, what)
    L.check(L.WATERLINKED_REPORT_TIME, rec.time_ms, what)
    alt_limit = L.WATERLINKED_ALTITUDE[model]
    nan = math.nan
    if not rec.velocity_valid:
        alt = rec.altitude if alt_limit.lo <= rec.altitude <= alt_limit.hi else nan
        return DvlSample(t_ping, nan, nan, nan, valid=False, altitude=alt)
    water = rec.type == "velocity_water"
    v_limit = L.WATERLINKED_WATER_VELOCITY if water else L.WATERLINKED_VELOCITY[model]
    what = f"Water Linked {rec.type} report ({model.upper()}{', ' + st if st else ''})"
    vx, vy, vz = (L.check(dataclasses.replace(v_limit, key=k), getattr(rec, k), what) for k in ("vx", "vy", "vz"))
    check_quality(rec, what)
    alt = nan if water else L.check(alt_limit, rec.altitude, what)
    u, v = mount_rotate(vx, vy, mounting_deg)
    return DvlSample(t_ping, u, v, vz, valid=True, altitude=alt)
