"""Keller bus (Series 30 / 33X pressure transmitters), ``docs/PROTOCOLS.md`` §3.

Frames on the RS-485 bus::

    request / response:  addr | func | data... | CRC_hi | CRC_lo
    exception:           addr | func|0x80 | code | CRC_hi | CRC_lo

CRC-16/MODBUS over every preceding byte, sent **high byte first** (Modbus RTU sends the same
value low byte first). Implemented here: F48 (initialise), F73 (read f32, big-endian), F74
(read int32, big-endian), F30 (read a coefficient, f32 big-endian) and F69 (read the serial
number, u32 big-endian) requests and responses, and exception replies, on both sides: the
master (``encode_*_request``, :class:`KellerStream`) and the slave (``decode_request``,
``encode_*_response``, :class:`KellerRequestStream`) used by the simulated transmitter.

USB converters such as the K-114 echo every transmitted byte: give the request to the
decoder (``echo=True``) or to :meth:`KellerStream.expect` and that many bytes are stripped.
"""
from __future__ import annotations

import math
import struct
from collections import deque
from dataclasses import dataclass

import numpy as np

from core.messages import DepthSample
from core import limits as L
from core.protocols import DecodeError
from core.protocols.stream import ByteStream

F48_INIT = 0x30
F73_READ_FLOAT = 0x49
F74_READ_INT = 0x4A
F30_READ_COEFFICIENT = 0x1E
F69_READ_SERIAL = 0x45
EXCEPTION_FLAG = 0x80
TRANSPARENT_ADDRESS = 250

#: F73 channels.
CH_CALCULATED, CH_P1, CH_P2, CH_T, CH_TOB1, CH_TOB2 = 0, 1, 2, 3, 4, 5
#: Exception codes.
EXCEPTIONS = {1: "unknown function", 2: "bad parameter", 3: "bad data or length",
              4: "channel invalid", 32: "not initialised (no F48 since power-up)"}
EXC_UNKNOWN_FUNCTION, EXC_BAD_PARAMETER, EXC_BAD_LENGTH, EXC_CHANNEL_INVALID, EXC_NOT_INITIALISED = 1, 2, 3, 4, 32

#: F30 coefficient numbers a Series 30 transmitter holds for its pressure channels.
COEFF_P1_OFFSET, COEFF_P1_GAIN, COEFF_P2_OFFSET, COEFF_P2_GAIN = 64, 65, 66, 67

_REQUEST_LEN = {F48_INIT: 4, F73_READ_FLOAT: 5, F74_READ_INT: 5, F30_READ_COEFFICIENT: 5, F69_READ_SERIAL: 4}
_RESPONSE_LEN = {F48_INIT: 10, F73_READ_FLOAT: 9, F74_READ_INT: 9, F30_READ_COEFFICIENT: 8, F69_READ_SERIAL: 8}
EXCEPTION_LEN = 5

STANDARD_GRAVITY = 9.80665


def _crc_table() -> tuple[int, ...]:
    """CRC-16/MODBUS of each single byte value from a zero register: the byte-at-a-time table."""
    out = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
        out.append(crc)
    return tuple(out)


_CRC_TABLE = _crc_table()
_CRC_TABLE_NP = np.array(_CRC_TABLE, dtype=np.uint16)


def crc16_modbus(data: bytes | bytearray) -> int:
    """CRC-16/MODBUS: init 0xFFFF, reflected polynomial 0xA001, no final XOR (table-driven,
    one lookup per byte).

    ``crc16_modbus(b"123456789") == 0x4B37``; ``crc16_modbus(b"\\x02\\x30") == 0xC400``.
    """
    crc = 0xFFFF
    table = _CRC_TABLE
    for byte in data:
        crc = table[(crc ^ byte) & 0xFF] ^ (crc >> 8)
    return crc


def crc_valid_at(data: bytes | bytearray | memoryview, length: int | tuple[int, ...],
                 n_starts: int | None = None) -> np.ndarray | dict[int, np.ndarray]:
    """For every start offset ``o`` (``0 <= o < n_starts``, default all): does the
    ``length``-byte frame ``data[o:o + length]`` end in the CRC of its other bytes (high
    byte first)?

    All start offsets at once (numpy: one table lookup per byte position of the frame, the
    running CRC shared by all the lengths asked), so a bus capture is scanned for frames in
    linear time with no Python work per byte. Starts whose frame would run past the data
    end are False.

    Parameters
    ----------
    length : int or tuple of int
        Frame length(s), CRC included (>= 3).

    Returns
    -------
    ndarray (n_starts,) bool, or a dict of them by length when ``length`` is a tuple
    """
    lengths = (length,) if isinstance(length, int) else tuple(sorted(set(length)))
    a = np.frombuffer(data, dtype=np.uint8)
    n = len(a) if n_starts is None else n_starts
    out = {L: np.zeros(n, dtype=bool) for L in lengths}
    m0 = max(0, min(n, len(a) - min(lengths) + 1))  # starts where the shortest frame fits
    crc = np.full(m0, 0xFFFF, dtype=np.uint16)
    for k in range(max(lengths) - 2):
        for L in lengths:
            if L - 2 == k:
                _check_at(a, crc, L, out[L])
        m = max(0, min(m0, len(a) - k))
        crc = _CRC_TABLE_NP[(crc[:m] ^ a[k:k + m]) & 0xFF] ^ (crc[:m] >> 8)
    for L in lengths:
        if L - 2 == max(lengths) - 2:
            _check_at(a, crc, L, out[L])
    return out[length] if isinstance(length, int) else out


def _check_at(a: np.ndarray, crc: np.ndarray, length: int, out: np.ndarray) -> None:
    """``out[o] = crc[o] == the two bytes after the first length - 2`` where the frame fits."""
    m = max(0, min(len(crc), len(a) - length + 1))
    if m:
        want = (a[length - 2:length - 2 + m].astype(np.uint16) << 8) | a[length - 1:length - 1 + m]
        out[:m] = crc[:m] == want


def _frame(body: bytes) -> bytes:
    """Append the CRC, high byte first (Keller bus order)."""
    return body + struct.pack(">H", crc16_modbus(body))


def _check_crc(frame: bytes, what: str) -> None:
    want = crc16_modbus(frame[:-2])
    got = (frame[-2] << 8) | frame[-1]
    if want != got:
        raise DecodeError(
            f"Keller {what}: CRC at offset {len(frame) - 2}: expected {want >> 8:02X} {want & 0xFF:02X}, "
            f"got {frame[-2]:02X} {frame[-1]:02X}", len(frame) - 2)


def _check_byte(name: str, v: int, lo: int = 0, hi: int = 255) -> int:
    if not isinstance(v, int) or not lo <= v <= hi:
        raise ValueError(f"Keller {name} {v!r}: must be an integer {lo}..{hi}")
    return v


# --------------------------------------------------------------------------- records
@dataclass(frozen=True, slots=True)
class KellerRequest:
    """A master request as the slave sees it.

    Attributes
    ----------
    address : int
        Bus address (250 = transparent: any device answers).
    function : int
        Function code (0x30 F48, 0x49 F73, 0x4A F74, 0x1E F30, 0x45 F69).
    channel : int or None
        F73/F74 channel or F30 coefficient number; None for F48 and F69.
    """

    address: int
    function: int
    channel: int | None = None


@dataclass(frozen=True, slots=True)
class KellerReply:
    """A slave reply as the master sees it.

    Attributes
    ----------
    address, function : int
        ``function`` is the request's code (without 0x80 for exceptions).
    exception : int or None
        Exception code when the slave refused (1 unknown function, 2 bad parameter, 3 bad
        data/length, 4 channel invalid, 32 not initialised), else None.
    value : float or int or None
        F73: the f32 as sent (bar for pressure channels, deg C for temperatures).
        F74: the int32 as sent (Pa, 0.01 deg C). F30: the coefficient (f32). F69: the
        serial number (u32). None for F48 and exceptions.
    stat : int or None
        STAT byte, None for F30/F69 replies, which have none (F73/F74: bit 7 power-up mode,
        bit 6 analogue output saturated, bits 5-0
        error in TOB2 TOB1 T P2 P1 CH0; F48: 0 first call since power-up, 1 already).
    device_class, group, year, week, buffer : int or None
        F48 identity (class 5 = Series 30).
    """

    address: int
    function: int
    exception: int | None = None
    value: float | int | None = None
    stat: int | None = None
    device_class: int | None = None
    group: int | None = None
    year: int | None = None
    week: int | None = None
    buffer: int | None = None

    @property
    def ok(self) -> bool:
        return self.exception is None

    @property
    def exception_text(self) -> str:
        return "" if self.exception is None else EXCEPTIONS.get(self.exception, f"code {self.exception}")

    def channel_error(self, channel: int) -> bool:
        """True when STAT flags an error for ``channel`` (0 CH0, 1 P1, 2 P2, 3 T, 4 TOB1, 5 TOB2)."""
        if self.stat is None or not 0 <= channel <= 5:
            return False
        return bool(self.stat & (1 << channel))

    @property
    def pressure_pa(self) -> float:
        """F73 pressure-channel value in Pa (the wire value is bar)."""
        if self.function != F73_READ_FLOAT or self.value is None:
            return float("nan")
        return float(self.value) * 1e5


# --------------------------------------------------------------------------- master side
def encode_request(address: int, function: int, data: bytes = b"") -> bytes:
    """Any request frame: ``addr func data CRC_hi CRC_lo``."""
    _check_byte("address", address)
    _check_byte("function", function)
    return _frame(bytes((address, function)) + bytes(data))


def encode_f48_request(address: int = 1) -> bytes:
    """F48 initialise: ``addr 30h CRC`` (``encode_f48_request(1) == 01 30 34 00``)."""
    return encode_request(address, F48_INIT)


def encode_f73_request(address: int = 1, channel: int = CH_P1) -> bytes:
    """F73 read float: ``addr 49h CH CRC`` (``encode_f73_request(250, 1) == FA 49 01 A1 A7``)."""
    return encode_request(address, F73_READ_FLOAT, bytes((_check_byte("channel", channel),)))


def encode_f74_request(address: int = 1, channel: int = CH_P1) -> bytes:
    """F74 read int32: ``addr 4Ah CH CRC``."""
    return encode_request(address, F74_READ_INT, bytes((_check_byte("channel", channel),)))


def encode_f30_request(address: int = 1, coefficient: int = COEFF_P1_OFFSET) -> bytes:
    """F30 read a coefficient: ``addr 1Eh No CRC``."""
    return encode_request(address, F30_READ_COEFFICIENT, bytes((_check_byte("coefficient", coefficient),)))


def encode_f69_request(address: int = 1) -> bytes:
    """F69 read the serial number: ``addr 45h CRC``."""
    return encode_request(address, F69_READ_SERIAL)


def response_length(function_byte: int) -> int | None:
    """Wire length of a reply whose second byte is ``function_byte`` (None if unknown)."""
    if function_byte & EXCEPTION_FLAG:
        return EXCEPTION_LEN
    return _RESPONSE_LEN.get(function_byte)


def reply_mismatch(address: int, function: int, request: bytes) -> tuple[int, str] | None:
    """Why a reply from ``address`` to ``function`` (without the exception flag) does not
    answer ``request`` (the frame sent), as (the reply's offset at fault, the words), or None:
    its function must be the request's, and its address the request's unless that was the
    transparent 250 (:func:`decode_response`; the driver's check of each reply it takes,
    core.drivers.depth). The channel an F73 asked for is not in its reply: a late reply to
    another channel's request is told only by its time (the driver's quiet after a timeout)."""
    if function != request[1]:
        return 1, f"answers function 0x{function:02X}, request was 0x{request[1]:02X}"
    if request[0] != TRANSPARENT_ADDRESS and address != request[0]:
        return 0, f"from address {address}, request was to {request[0]}"
    return None


def decode_response(buf: bytes | bytearray, request: bytes | None = None, echo: bool = False) -> KellerReply:
    """Decode one slave reply (F48, F73, F74 or an exception).

    Parameters
    ----------
    buf : bytes
        The reply, optionally preceded by the echo of the request.
    request : bytes, optional
        The request this answers; checked against the reply's address and function (unless
        sent to the transparent address 250) and, with ``echo``, against the echoed bytes.
    echo : bool
        Strip ``len(request)`` echoed bytes first.

    Raises
    ------
    DecodeError
        Wrong length, CRC, unknown function, a reply to a different function or address, or
        an echo that differs from the request.
    """
    b = bytes(buf)
    if echo:
        if request is None:
            raise DecodeError("Keller reply: echo=True needs the request to know how many bytes to strip")
        if b[:len(request)] != bytes(request):
            raise DecodeError(f"Keller echo at offset 0: expected {bytes(request).hex(' ')}, "
                              f"got {b[:len(request)].hex(' ')}", 0)
        b = b[len(request):]
    if len(b) < 2:
        raise DecodeError(f"Keller reply: {len(b)} bytes, need at least 2", 0)
    addr, func = b[0], b[1]
    n = response_length(func)
    if n is None:
        raise DecodeError(f"Keller reply offset 1: unknown function 0x{func:02X} "
                          f"(expected 30h, 49h, 4Ah, 1Eh, 45h or an exception)", 1)
    if len(b) != n:
        raise DecodeError(f"Keller reply to function 0x{func & 0x7F:02X}: expected {n} bytes, got {len(b)}", 0)
    _check_crc(b, f"reply 0x{func:02X}")
    if request is not None and len(request) >= 2:
        why = reply_mismatch(addr, func & 0x7F, request)
        if why is not None:
            raise DecodeError(f"Keller reply offset {why[0]}: {why[1]}", why[0])
    if func & EXCEPTION_FLAG:
        return KellerReply(addr, func & 0x7F, exception=b[2])
    if func == F48_INIT:
        cls, grp, yr, wk, bf, st = b[2:8]
        return KellerReply(addr, func, stat=st, device_class=cls, group=grp, year=yr, week=wk, buffer=bf)
    if func == F30_READ_COEFFICIENT:
        return KellerReply(addr, func, value=struct.unpack(">f", b[2:6])[0])
    if func == F69_READ_SERIAL:
        return KellerReply(addr, func, value=struct.unpack(">I", b[2:6])[0])
    if func == F73_READ_FLOAT:
        value = struct.unpack(">f", b[2:6])[0]
    else:
        value = struct.unpack(">i", b[2:6])[0]
    return KellerReply(addr, func, value=value, stat=b[6])


class KellerStream(ByteStream):
    """Master-side incremental reply parser.

    Replies are self-delimiting by their function byte. With ``echo`` on, call
    :meth:`expect` with each request as it is sent: that many echoed bytes are then stripped
    (and checked) before the reply. A frame that fails its CRC or names an unknown function
    counts in ``errors`` and the parser advances one byte.
    """

    def __init__(self, echo: bool = False):
        super().__init__()
        self.echo = echo
        self._echoes: deque[bytes] = deque()
        self._echo_pos = 0  # bytes of the head request's echo already stripped
        self.replies = 0

    def expect(self, request: bytes) -> None:
        """Note a request as it is sent (only matters with echo on): its echo precedes the
        next reply."""
        if self.echo:
            self._echoes.append(bytes(request))

    def _strip_echo(self) -> bool:
        """Consume echo bytes of the head request; True when it is complete (or abandoned)."""
        head = self._echoes[0]
        buf = self._buf
        while self._echo_pos < len(head) and buf:
            if buf[0] != head[self._echo_pos]:
                self._error(f"Keller echo offset {self._echo_pos}: expected {head[self._echo_pos]:02X}, "
                            f"got {buf[0]:02X}")
                self._echo_pos = len(head)  # broken echo: parse what follows as the reply
                break
            del buf[0]
            self._echo_pos += 1
        return self._echo_pos >= len(head)

    def feed(self, data: bytes) -> list[KellerReply]:
        """Append ``data``; return the replies completed by it."""
        self._buf += data
        buf = self._buf
        out: list[KellerReply] = []
        while buf:
            if self._echoes and not self._strip_echo():
                break
            if len(buf) < 2:
                break
            n = response_length(buf[1])
            if n is None:
                self._reject(f"Keller reply offset 1: unknown function 0x{buf[1]:02X}")
                continue
            if len(buf) < n:
                break
            try:
                out.append(decode_response(bytes(buf[:n])))
            except DecodeError as e:
                self._reject(str(e))
                continue
            del buf[:n]
            self.replies += 1
            if self._echoes:
                self._echoes.popleft()
                self._echo_pos = 0
        return out


# --------------------------------------------------------------------------- slave side
def decode_request(buf: bytes | bytearray) -> KellerRequest:
    """Decode one master request (F48, F73, F74, F30 or F69).

    Raises
    ------
    DecodeError
        Unknown function (the slave should answer exception 1), wrong length or CRC.
    """
    b = bytes(buf)
    if len(b) < 2:
        raise DecodeError(f"Keller request: {len(b)} bytes, need at least 2", 0)
    func = b[1]
    n = _REQUEST_LEN.get(func)
    if n is None:
        raise DecodeError(f"Keller request offset 1: unknown function 0x{func:02X}", 1)
    if len(b) != n:
        raise DecodeError(f"Keller request 0x{func:02X}: expected {n} bytes, got {len(b)}", 0)
    _check_crc(b, f"request 0x{func:02X}")
    return KellerRequest(b[0], func, None if func in (F48_INIT, F69_READ_SERIAL) else b[2])


def encode_f48_response(address: int, *, device_class: int = 5, group: int = 20, year: int = 16,
                        week: int = 10, buffer: int = 0, stat: int = 0) -> bytes:
    """F48 reply, 10 B: ``addr 30h class group year week BUF STAT CRC``; STAT 0 on the first
    call since power-up, 1 afterwards."""
    fields = (device_class, group, year, week, buffer, stat)
    for name, v in zip(("device_class", "group", "year", "week", "buffer", "stat"), fields):
        _check_byte(name, v)
    return encode_request(address, F48_INIT, bytes(fields))


def encode_f73_response(address: int, value: float, stat: int = 0) -> bytes:
    """F73 reply, 9 B: ``addr 49h B3 B2 B1 B0 STAT CRC``, the f32 big-endian."""
    _check_byte("stat", stat)
    if not math.isfinite(value):
        raise ValueError(f"Keller F73 value {value!r} is not finite")
    return encode_request(address, F73_READ_FLOAT, struct.pack(">f", value) + bytes((stat,)))


def encode_f74_response(address: int, value: int, stat: int = 0) -> bytes:
    """F74 reply, 9 B: ``addr 4Ah B3 B2 B1 B0 STAT CRC``, the int32 big-endian."""
    _check_byte("stat", stat)
    if not -2**31 <= value < 2**31:
        raise ValueError(f"Keller F74 value {value!r} does not fit int32")
    return encode_request(address, F74_READ_INT, struct.pack(">i", int(value)) + bytes((stat,)))


def encode_f30_response(address: int, value: float) -> bytes:
    """F30 reply, 8 B: ``addr 1Eh B3 B2 B1 B0 CRC``, the coefficient as f32 big-endian (no STAT)."""
    if not math.isfinite(value):
        raise ValueError(f"Keller F30 coefficient {value!r} is not finite")
    return encode_request(address, F30_READ_COEFFICIENT, struct.pack(">f", value))


def encode_f69_response(address: int, serial_number: int) -> bytes:
    """F69 reply, 8 B: ``addr 45h SN3 SN2 SN1 SN0 CRC``, the serial number as u32 big-endian."""
    if not 0 <= serial_number < 2**32:
        raise ValueError(f"Keller F69 serial number {serial_number!r} does not fit u32")
    return encode_request(address, F69_READ_SERIAL, struct.pack(">I", int(serial_number)))


def encode_exception(address: int, function: int, code: int) -> bytes:
    """Exception reply, 5 B: ``addr func|80h code CRC``."""
    _check_byte("function", function, 0, 0x7F)
    _check_byte("exception code", code)
    return encode_request(address, function | EXCEPTION_FLAG, bytes((code,)))


class KellerRequestStream(ByteStream):
    """Slave-side incremental request parser (the simulated transmitter).

    Known functions have fixed lengths. For an unknown function byte the parser looks for
    the shortest frame (4-9 bytes) whose CRC checks and returns it as a request with that
    function so the slave can answer exception 1; bytes that form no frame count as errors.
    """

    _MAX = 9

    def feed(self, data: bytes) -> list[KellerRequest]:
        self._buf += data
        buf = self._buf
        out: list[KellerRequest] = []
        while len(buf) >= 2:
            n = _REQUEST_LEN.get(buf[1])
            if n is None:
                found = None
                crc, table = 0xFFFF, _CRC_TABLE
                for m in range(4, min(len(buf), self._MAX) + 1):  # one CRC pass, checked at each length
                    if m == 4:
                        for byte in buf[:2]:
                            crc = table[(crc ^ byte) & 0xFF] ^ (crc >> 8)
                    else:
                        crc = table[(crc ^ buf[m - 3]) & 0xFF] ^ (crc >> 8)
                    if crc == (buf[m - 2] << 8 | buf[m - 1]):
                        found = m
                        break
                if found is None:
                    if len(buf) < self._MAX:
                        break
                    self._reject(f"Keller request offset 1: unknown function 0x{buf[1]:02X}, no valid frame")
                    continue
                out.append(KellerRequest(buf[0], buf[1], None))
                del buf[:found]
                continue
            if len(buf) < n:
                break
            try:
                out.append(decode_request(bytes(buf[:n])))
            except DecodeError as e:
                self._reject(str(e))
                continue
            del buf[:n]
        return out


# --------------------------------------------------------------------------- conversion
def depth_from_pressure(p1_abs_bar: float, p_atm_bar: float = 1.01325, rho: float = 998.0,
                        g: float = STANDARD_GRAVITY) -> float:
    """Depth below the surface, m: ``z = (P1_abs - P_atm) * 1e5 / (rho g)`` (docs/PROTOCOLS.md §3).

    Parameters
    ----------
    p1_abs_bar, p_atm_bar : float
        Absolute pressure and the atmospheric pressure taken at the surface, bar.
    rho : float
        Water density, kg/m^3 (998-1000 in a fresh tank, ~1025 at sea).
    g : float
        Gravity, m/s^2.
    """
    return (p1_abs_bar - p_atm_bar) * 1e5 / (rho * g)


def to_depth_sample(reply: KellerReply, t: float, p_atm_bar: float = 1.01325, rho: float = 998.0,
                    g: float = STANDARD_GRAVITY) -> DepthSample:
    """Depth sample from an F73 reply for channel P1 (bar).

    Raises
    ------
    DecodeError
        The reply is an exception, not an F73 float, or its STAT flags a P1 error.
    core.limits.OutOfBounds
        P1 outside a 33X's 0-1000 bar, or a depth above -5 m or below 11 km.
    """
    if not reply.ok:
        raise DecodeError(f"Keller exception {reply.exception} ({reply.exception_text}) "
                          f"to function 0x{reply.function:02X}: no pressure")
    if reply.function != F73_READ_FLOAT or reply.value is None:
        raise DecodeError(f"Keller reply to function 0x{reply.function:02X} is not an F73 pressure")
    if reply.channel_error(CH_P1):
        raise DecodeError(f"Keller STAT 0x{reply.stat:02X}: P1 error bit set, sample rejected")
    rec = f"Keller reply from address {reply.address}"
    p1 = L.check(L.KELLER_PRESSURE, reply.value, rec)
    return DepthSample(t, L.check(L.DEPTH, depth_from_pressure(p1, p_atm_bar, rho, g), rec))


#: Package-wide naming (``decode_<fmt>``): the master-side reply decoder.
decode_keller = decode_response
