"""The high-rate channels' messages as ROS 2's CDR: the tick, the poll and the DVL, gyro,
attitude and depth samples (docs/RECORDINGS.md, "Encodings").

A message is CDR as ROS 2 writes it (XCDR1, little endian: the 4-byte encapsulation header
``00 01 00 00``, then each field aligned to its size counted from after the header) of its
``ros2msg`` schema (:mod:`core.recording.schemas`: ``TICK_CDR``, ``POLL_CDR``,
``SAMPLE_CDR``), so Foxglove, ``ros2 bag`` and ``mcap-ros2-support`` read it. What the JSON
message holds as null (a float with no value) is NaN here; a tick's estimate that is None is
its ``has_estimate`` flag false, its errors' names an array beside their values.

Each layout is fixed once the variable parts are (a tick's errors' names and mode): a message is
one ``struct`` pack of its numbers (the lockstep recorder's child packs a ring row's messages
so: :mod:`core.recording.process`), and reads back with one unpack. :func:`decode` gives the
record the JSON message gives (the same dict, key for key, a non-finite number None), so what
reads a recording (replay, the player, export, the console) does not know which it was.
"""
from __future__ import annotations

import math
import struct
from typing import Any, Callable

from core.recording import schemas as S
from core.recording.base import ESTIMATE_FIELDS, SAMPLE_DEVICES

#: CDR's encapsulation header, little endian (ROS 2's ``CDR_LE``), and as a ``<I`` it packs from
HEADER = b"\x00\x01\x00\x00"
HEADER_U32 = struct.unpack("<I", HEADER)[0]
_NAN = math.nan
_isfinite = math.isfinite
#: the estimate's floats (all its fields but valid), in the schema's order
EST_FLOATS = ESTIMATE_FIELDS[:-1]
_SIZE = {"d": 8, "I": 4, "?": 1}


class CdrError(ValueError):
    """A CDR message that does not read as its schema (cut short, a count past its end, another
    encapsulation, a string not terminated): what and where."""


def layout(codes: str, at: int = 0) -> tuple[str, int]:
    """The ``struct`` format (after ``<I``, the header) of fields of these codes (``d``
    float64, ``I`` uint32, ``?`` bool) starting at byte ``at`` after the header, each aligned
    to its size as CDR has it, and the byte after the last."""
    out = []
    for c in codes:
        size = _SIZE[c]
        pad = -at % size
        if pad:
            out.append(f"{pad}x")
        out.append(c)
        at += pad + size
    return "".join(out), at


def _f(v: Any) -> float:
    """A JSON record's number as a float64: None (null) is NaN."""
    return _NAN if v is None else float(v)


def _n(v: float) -> float | None:
    """A float64 read back as the JSON record has it: NaN and infinities None."""
    return v if _isfinite(v) else None


# --------------------------------------------------------------------------------- the tick
#: the tick's numbers before its errors: header, t, the estimate's 13 floats and valid,
#: has_estimate, tau (4), the samples' counts (5), the errors' count
_TICK_CODES = "d" + "d" * len(EST_FLOATS) + "??" + "dddd" + "IIIII" + "I"
_TICK_FMT, _TICK_AT = layout(_TICK_CODES)
assert _TICK_AT % 8 == 0   # the errors' float64s follow without padding, whatever their count
_TICK_HEADS = [struct.Struct("<I" + _TICK_FMT + "d" * n) for n in range(9)]
_TICK_HEAD = _TICK_HEADS[0]
_NO_EST = (_NAN,) * len(EST_FLOATS) + (False,)


def _string(s: str, at: int) -> bytes:
    """A CDR string at byte ``at`` (after the header): aligned to 4, its length with the NUL,
    its UTF-8, the NUL."""
    b = s.encode()
    return b"\x00" * (-at % 4) + struct.pack("<I", len(b) + 1) + b + b"\x00"


_TAILS: dict[tuple, bytes] = {}


def tick_tail(mode: str, names: tuple) -> bytes:
    """A tick's texts after its numbers (its mode, its errors' names), the same bytes for every
    tick of that mode and errors' keys (they start 4-aligned whatever the errors' count)."""
    key = (mode, names)
    got = _TAILS.get(key)
    if got is None:
        at = _TICK_AT   # (mod 4: the errors' float64s keep it)
        parts = [_string(mode, at)]
        at += len(parts[0])
        parts.append(b"\x00" * (-at % 4) + struct.pack("<I", len(names)))
        at += len(parts[-1])
        for name in names:
            parts.append(_string(name, at))
            at += len(parts[-1])
        got = b"".join(parts)
        if len(_TAILS) < 256:
            _TAILS[key] = got
    return got


def tick_head(n_errors: int) -> struct.Struct:
    """The ``struct`` of a tick's numbers with ``n_errors`` errors (:data:`_TICK_CODES`)."""
    return _TICK_HEADS[n_errors] if n_errors < len(_TICK_HEADS) else struct.Struct(
        "<I" + _TICK_FMT + "d" * n_errors)


def tick_cdr(t: float, rec: dict) -> bytes:
    """The ``sonarservo_msgs/msg/Tick`` message of the engine's tick record ``rec`` at core
    time ``t`` (:func:`core.recording.base.tick_record`'s keys: mode, samples, estimate, tau,
    errors).

    Raises
    ------
    ValueError
        A record with other keys, samples of other devices, an estimate of other fields or a
        tau that is not 4 long (nothing of it would be left out silently).
    """
    if rec.keys() != _TICK_KEYS:
        raise ValueError(f"a tick record's keys are {sorted(_TICK_KEYS)}, not {sorted(rec)}")
    samples, est, errors, tau = rec["samples"], rec["estimate"], rec["errors"], rec["tau"]
    if tuple(samples) != SAMPLE_DEVICES:
        raise ValueError(f"a tick record's samples are by {SAMPLE_DEVICES}, not {tuple(samples)}")
    if est is None:
        ev, has = _NO_EST, False
    else:
        if tuple(est) != ESTIMATE_FIELDS:
            raise ValueError(f"a tick record's estimate has {ESTIMATE_FIELDS}, not {tuple(est)}")
        ev, has = (*map(_f, list(est.values())[:-1]), bool(est["valid"])), True
    if len(tau) != 4:
        raise ValueError(f"a tick record's tau has 4 values, not {len(tau)}")
    names = tuple(errors)
    vals = tuple(map(_f, errors.values()))
    return tick_head(len(vals)).pack(HEADER_U32, _f(t), *ev, has, *map(_f, tau), *samples.values(),
                                     len(vals), *vals) + tick_tail(str(rec["mode"]), names)


_TICK_KEYS = {"mode": 0, "samples": 0, "estimate": 0, "tau": 0, "errors": 0}.keys()


def _read_string(data: bytes, at: int, what: str) -> tuple[str, int]:
    """A CDR string at byte ``at`` of the message (the header counted): its text and the byte
    after it."""
    at += -(at - 4) % 4
    if at + 4 > len(data):
        raise CdrError(f"cut short before {what} (byte {at} of {len(data)})")
    n = struct.unpack_from("<I", data, at)[0]
    at += 4
    if n == 0 or at + n > len(data):
        raise CdrError(f"{what}: a string of {n} bytes at byte {at} runs past the message's {len(data)}")
    if data[at + n - 1] != 0:
        raise CdrError(f"{what}: its string at byte {at} is not NUL-terminated")
    try:
        return data[at:at + n - 1].decode(), at + n
    except UnicodeDecodeError as exc:
        raise CdrError(f"{what}: its string at byte {at} is not UTF-8 ({exc.reason})") from None


def _check_header(data: bytes, need: int) -> None:
    if len(data) < need:
        raise CdrError(f"cut short: {len(data)} bytes, at least {need} expected")
    if data[:4] != HEADER:
        raise CdrError(f"its encapsulation header is {bytes(data[:4]).hex()}, not CDR little endian (00010000)")


def _tick_texts(data: bytes, end: int, n: int) -> tuple[str, tuple]:
    """A tick's mode and errors' names, read from its texts after byte ``end`` (``n`` errors)."""
    mode, at = _read_string(data, end, "mode")
    at += -(at - 4) % 4
    if at + 4 > len(data):
        raise CdrError(f"cut short before error_names (byte {at} of {len(data)})")
    k = struct.unpack_from("<I", data, at)[0]
    if k != n:
        raise CdrError(f"error_names: {k} names for {n} error_values")
    at += 4
    names = []
    for i in range(k):
        name, at = _read_string(data, at, f"error_names[{i}]")
        names.append(name)
    if at != len(data):
        raise CdrError(f"{len(data) - at} bytes after its last field")
    return mode, tuple(names)


#: a tick's texts (its mode and errors' names) read, by their bytes (the same tick after tick)
_TEXTS: dict[bytes, tuple[str, tuple]] = {}
_NE = len(EST_FLOATS)
_EST = slice(2, 2 + _NE)             # (in the head's values: the header, t, the estimate, ...)
_VALID, _HAS = 2 + _NE, 3 + _NE
_TAU = slice(4 + _NE, 8 + _NE)
_COUNTS = slice(8 + _NE, 13 + _NE)


def tick_from_cdr(data: bytes) -> dict:
    """The tick's JSON message (``{"t", "mode", "samples", "estimate", "tau", "errors"}``, a
    non-finite number None) of a ``sonarservo_msgs/msg/Tick`` message.

    Raises
    ------
    CdrError
        Cut short, another encapsulation, an errors' count past its end or not its names'
        count, a string not terminated or not UTF-8, bytes after its last field.
    """
    if len(data) < _TICK_HEAD.size or data[:4] != HEADER:
        _check_header(data, _TICK_HEAD.size)
    v = _TICK_HEAD.unpack_from(data, 0)
    n = v[-1]
    end = _TICK_HEAD.size + 8 * n
    if end > len(data):
        raise CdrError(f"error_values: {n} of them run past the message's {len(data)} bytes")
    errs = struct.unpack_from(f"<{n}d", data, _TICK_HEAD.size) if n else ()
    tail = data[end:]
    texts = _TEXTS.get(tail)
    if texts is None:
        texts = _tick_texts(data, end, n)
        if len(_TEXTS) < 256:
            _TEXTS[bytes(tail)] = texts
    mode, names = texts
    if len(names) != n:   # (the texts of another count's tick, the same bytes)
        raise CdrError(f"error_names: {len(names)} names for {n} error_values")
    if v[_HAS]:
        ev = v[_EST]
        est = dict(zip(EST_FLOATS, ev if _isfinite(sum(ev)) else map(_n, ev)))
        est["valid"] = v[_VALID]
    else:
        est = None
    tau = v[_TAU]
    t = v[1]
    return {"t": t if _isfinite(t) else None, "mode": mode,
            "samples": dict(zip(SAMPLE_DEVICES, v[_COUNTS])), "estimate": est,
            "tau": list(tau) if _isfinite(sum(tau)) else list(map(_n, tau)),
            "errors": dict(zip(names, errs if _isfinite(sum(errs)) else map(_n, errs)))}


# -------------------------------------------------------------- the poll and the samples
def _fixed(fields: tuple[tuple[str, str], ...]) -> tuple[struct.Struct, tuple[str, ...], tuple[bool, ...]]:
    """A message of fixed fields ``(name, code)``: its struct (the header first), names and
    which are floats."""
    fmt, _ = layout("".join(c for _, c in fields))
    return (struct.Struct("<I" + fmt), tuple(n for n, _ in fields), tuple(c == "d" for _, c in fields))


POLL = _fixed((("t", "d"), ("armed", "?"), ("n", "I"), ("frames_dropped", "I"), ("frames_skipped", "I")))


def poll_cdr(t: float, armed: bool, n: int, dropped: int, skipped: int) -> bytes:
    """The ``sonarservo_msgs/msg/Poll`` message."""
    return POLL[0].pack(HEADER_U32, _f(t), bool(armed), int(n), int(dropped), int(skipped))


def _sample_layouts() -> dict:
    from dataclasses import fields
    from core import messages as M
    out = {}
    for name in S.SAMPLE_CDR:
        cls = getattr(M, name)
        fs = tuple((f.name, "?" if f.type in ("bool", bool) else "d") for f in fields(cls))
        out[name] = _fixed(fs)
    return out


#: per CDR sample class name: its struct, its fields' names, which are floats
SAMPLES = _sample_layouts()
_getters: dict[type, Callable] = {}


def sample_cdr(s: Any) -> bytes:
    """The CDR message of a DVL, gyro, attitude or depth sample (``S.SAMPLE_CDR``): its fields
    in order, a float NaN where its JSON is null."""
    cls = type(s)
    get = _getters.get(cls)
    if get is None:
        import operator
        names = SAMPLES[cls.__name__][1]
        get = _getters[cls] = operator.attrgetter(*names) if len(names) > 1 else (lambda o: (getattr(o, names[0]),))
    st, _, floats = SAMPLES[cls.__name__]
    return st.pack(HEADER_U32, *[float(v) if f else bool(v) for v, f in zip(get(s), floats)])


def _fixed_decoder(spec: tuple) -> Callable[[bytes], dict]:
    import operator
    st, names, floats = spec
    size, unpack = st.size, st.unpack
    keys = ("", *names)   # (the header's value first)
    at = [i + 1 for i, f in enumerate(floats) if f]
    of_floats = operator.itemgetter(*at, 0)   # (the header's value: finite, and at least two)
    # the dict of the values, keys in the schema's (and the JSON's) order, in one display
    as_dict = eval("lambda v: {" + ", ".join(f"{k!r}: v[{i}]" for i, k in enumerate(keys) if i) + "}")

    def decode(data: bytes) -> dict:
        if len(data) != size or data[:4] != HEADER:
            _check_header(data, size)
            raise CdrError(f"{len(data)} bytes, not its {size}")
        v = unpack(data)
        d = as_dict(v)
        if not _isfinite(sum(of_floats(v))):   # (a NaN or an infinity makes the sum one)
            for i in at:
                if not _isfinite(v[i]):
                    d[keys[i]] = None
        return d
    return decode


# ---------------------------------------------------------------------- the sonar image
#: a ``sensor_msgs/msg/Image`` of the recorder's (frame ``sonar_image``, ``mono8``) up to its
#: pixels: the stamp, the frame's id, height, width, the encoding, is_bigendian, step, the count
_IMAGE_HEAD = struct.Struct("<IiII12sIII6sBxII")
_IMAGE_ID, _MONO8 = b"sonar_image\x00", b"mono8\x00"


def image_cdr(pixels: Any, ns: int) -> bytes:
    """The ``sensor_msgs/msg/Image`` message of a frame's 8-bit image (``pixels``: its
    ``(rows, columns)`` uint8 array, C-contiguous: rows = range bins, columns = beams),
    stamped ``ns`` (ns since the epoch): ``mono8``, step = width, the pixels as they are."""
    rows, cols = pixels.shape
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return b"".join((_IMAGE_HEAD.pack(HEADER_U32, sec, nsec, len(_IMAGE_ID), _IMAGE_ID, rows, cols,
                                      len(_MONO8), _MONO8, 0, cols, rows * cols), pixels.data))


def _u32(data: bytes, at: int, what: str) -> tuple[int, int]:
    """A uint32 at byte ``at`` of the message aligned to 4 (the header counted): its value and
    the byte after it."""
    at += -(at - 4) % 4
    if at + 4 > len(data):
        raise CdrError(f"cut short before {what} (byte {at} of {len(data)})")
    return struct.unpack_from("<I", data, at)[0], at + 4


def image_from_cdr(data: bytes) -> dict:
    """The ``foxglove.RawImage`` JSON message's dict of a ``sensor_msgs/msg/Image`` message
    (``timestamp``, ``frame_id``, ``width``, ``height``, ``encoding``, ``step``, ``data``):
    ``data`` the pixels' bytes as they are (the JSON's base64 decoded;
    :func:`core.recording.codec.image_data` takes either).

    Raises
    ------
    CdrError
        Cut short, another encapsulation, a string not terminated, a count of pixels past the
        message's end or short of it (each field and byte named).
    """
    _check_header(data, 12)
    sec, nsec = struct.unpack_from("<iI", data, 4)
    frame_id, at = _read_string(data, 12, "header.frame_id")
    height, at = _u32(data, at, "height")
    width, at = _u32(data, at, "width")
    encoding, at = _read_string(data, at, "encoding")
    if at + 1 > len(data):
        raise CdrError(f"cut short before is_bigendian (byte {at} of {len(data)})")
    step, at = _u32(data, at + 1, "step")
    n, at = _u32(data, at, "data")
    if at + n != len(data):
        raise CdrError(f"data: {n} bytes at byte {at} {'run past' if at + n > len(data) else 'fall short of'} "
                       f"the message's {len(data)}")
    return {"timestamp": {"sec": sec, "nsec": nsec}, "frame_id": frame_id, "width": width, "height": height,
            "encoding": encoding, "step": step, "data": data[at:]}


# ------------------------------------------------------------------------------ the fix
#: the fix's numbers (float64, NaN for null) in the schema's order, then inliers and accepted
FIX_FLOATS = ("t", "x", "psi", "psi_deg", "inlier_ratio", "rms_m", "compute_ms", "nis")
_FIX_HEAD = struct.Struct("<I8dI?")
#: the keys of the engine's fix record (with the message's psi_deg), in its order: a decoded
#: fix's keys come in this order, any other key of ``more`` after them (before the points)
_FIX_ORDER = ("t", "x", "psi", "psi_deg", "inliers", "inlier_ratio", "rms_m", "accepted", "reason",
              "method", "alternatives", "compute_ms", "extent", "end_seen", "nis", "others")
_FIX_FIELDS = frozenset((*FIX_FLOATS, "inliers", "accepted", "reason", "method", "points", "points_inlier"))


def _f_or_nan(v: Any) -> float:
    try:
        return _f(v)
    except (TypeError, ValueError):
        return _NAN


def fix_cdr(rec: dict, more: Callable[[dict], str]) -> bytes:
    """The ``sonarservo_msgs/msg/Fix`` message of a fix's message ``rec`` (the engine's fix
    record with ``psi_deg``; ``points`` an ``(n, 2)`` array or list of ``[X, Y]``,
    ``points_inlier`` n flags): its numbers as fields (NaN for null), the points as one float64
    array, the flags as one bool array, ``more`` (a JSON encoder) of its other keys."""
    import numpy as np
    pts = np.ascontiguousarray(rec.get("points", ()), dtype="<f8").reshape(-1)
    mask = rec.get("points_inlier")
    flags = np.ascontiguousarray(() if mask is None else mask, dtype=bool).reshape(-1)
    accepted = rec.get("accepted")
    inliers = rec.get("inliers")
    head = _FIX_HEAD.pack(HEADER_U32, *[_f_or_nan(rec.get(k)) for k in FIX_FLOATS],
                          int(inliers) if isinstance(inliers, (int, float)) and inliers == inliers else 0,
                          bool(accepted))
    parts = [head]
    at = _FIX_HEAD.size - 4            # (counted from after the header)
    pad = -at % 4
    parts.append(b"\x00" * pad + struct.pack("<I", pts.size))
    at += pad + 4
    if pts.size:
        pad = -at % 8
        parts += [b"\x00" * pad, pts.data]
        at += pad + 8 * pts.size
    pad = -at % 4
    parts += [b"\x00" * pad + struct.pack("<I", flags.size), flags.data]
    at += pad + 4 + flags.size
    rest = {k: v for k, v in rec.items() if k not in _FIX_FIELDS}
    for text in (str(rec.get("reason", "")), str(rec.get("method", "")), more(rest)):
        parts.append(_string(text, at))
        at += len(parts[-1])
    return b"".join(parts)


def fix_from_cdr(data: bytes) -> dict:
    """The ``sonarservo.Fix`` JSON message's dict of a ``sonarservo_msgs/msg/Fix`` message: the
    record's keys (:data:`_FIX_ORDER`, then ``more``'s others, then ``points`` as a list of
    ``[X, Y]`` and ``points_inlier``), a non-finite number None.

    Raises
    ------
    CdrError
        Cut short, another encapsulation, a count past its end, a flag that is not 0 or 1, a
        string not terminated, ``more`` not a JSON object, bytes after its last field.
    """
    import json

    import numpy as np
    _check_header(data, _FIX_HEAD.size)
    v = _FIX_HEAD.unpack_from(data, 0)
    n, at = _u32(data, _FIX_HEAD.size, "points")
    if n:
        at += -(at - 4) % 8
        if n % 2 or at + 8 * n > len(data):
            raise CdrError(f"points: {n} float64s at byte {at} {'run past the message' if n % 2 == 0 else 'are not X, Y pairs'}"
                           f" ({len(data)} bytes)")
        pts = np.frombuffer(data, "<f8", n, at)
        at += 8 * n
        points = pts.reshape(-1, 2).tolist() if np.isfinite(pts).all() else [
            [_n(a), _n(b)] for a, b in pts.reshape(-1, 2).tolist()]
    else:
        points = []
    k, at = _u32(data, at, "points_inlier")
    if at + k > len(data):
        raise CdrError(f"points_inlier: {k} flags at byte {at} run past the message's {len(data)} bytes")
    flags = np.frombuffer(data, np.uint8, k, at)
    if k and flags.max() > 1:
        bad = int(np.argmax(flags > 1))
        raise CdrError(f"points_inlier[{bad}] at byte {at + bad} is {int(flags[bad])}, not a bool (0 or 1)")
    at += k
    reason, at = _read_string(data, at, "reason")
    method, at = _read_string(data, at, "method")
    text, at = _read_string(data, at, "more")
    if at != len(data):
        raise CdrError(f"{len(data) - at} bytes after its last field")
    try:
        more = json.loads(text)
    except ValueError as exc:
        raise CdrError(f"more: its text at byte {at - len(text.encode()) - 1} is not JSON ({exc})") from None
    if more.__class__ is not dict:
        raise CdrError("more: not a JSON object")
    nums = dict(zip(FIX_FLOATS, v[1:9]))
    known = {**{k: _n(x) for k, x in nums.items()}, "inliers": v[9], "accepted": v[10], "reason": reason,
             "method": method}
    out = {}
    for key in _FIX_ORDER:
        if key in known:
            out[key] = known[key]
        elif key in more:
            out[key] = more.pop(key)
    out.update(more)
    out["points"] = points
    out["points_inlier"] = flags.astype(bool).tolist()
    return out


#: per CDR schema name: its message's decoder (bytes -> the JSON message's dict)
DECODERS: dict[str, Callable[[bytes], dict]] = {
    S.TICK_CDR.title: tick_from_cdr,
    S.IMAGE_CDR.title: image_from_cdr,
    S.FIX_CDR.title: fix_from_cdr,
    S.POLL_CDR.title: _fixed_decoder(POLL),
    **{S.SAMPLE_CDR[name].title: _fixed_decoder(spec) for name, spec in SAMPLES.items()}}


def decode(schema: str, data: bytes) -> dict:
    """The JSON message's dict of a CDR message of the schema named ``schema``.

    Raises
    ------
    CdrError
        A schema this software has no decoder for, or a message that does not read as it.
    """
    dec = DECODERS.get(schema)
    if dec is None:
        raise CdrError(f"no decoder for the schema {schema!r}")
    return dec(data)
