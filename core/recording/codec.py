"""Samples and the engine's configuration to JSON and back, exactly.

Floats go out as Python's shortest repr (``json``), which reads back to the same bits; NaN
and inf go out as null and a null in a float field reads back as NaN (inf is never a
valid sample value). The sonar image goes out as a ``foxglove.RawImage`` (``mono8``, its
pixels base64, rows = range bins, columns = beams) from a lockstep run's recorder, as a
``foxglove.CompressedImage`` (PNG, lossless, base64) from a real-time one's, the CRC-32 of its
pixels in the frame's axes (``image_crc32``) so that a damaged image is told; recordings made
before that hold the PNG without the CRC and read as ever (:func:`image_data`).
"""
from __future__ import annotations

import base64
import binascii
import math
import operator
import zlib
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from core import messages as M
from core.recording.base import config_to_json  # noqa: F401 (its home: base, which the loop's side imports)
from core.recording.build import ENCODE as _encode, template, value_text as _value_text

_isfinite, _float_repr = math.isfinite, float.__repr__

SAMPLE_TYPES = {c.__name__: c for c in (M.DvlSample, M.GyroSample, M.AttitudeSample, M.DepthSample,
                                        M.SonarFrame, M.AutopilotState, M.AutopilotText,
                                        M.DeviceRefusal)}
_FLOATS = {name: {f.name for f in fields(c) if f.type in ("float", float)}
           for name, c in SAMPLE_TYPES.items()}


def _num(v: Any) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


#: per sample class: its fields in order, each with whether it is a float field
_FIELDS: dict[type, tuple[tuple[str, bool], ...]] = {}


def sample_to_json(s: Any) -> dict:
    """A sample (not a frame) as a JSON object of its fields (a beam: :func:`beam_to_json`)."""
    cls = type(s)
    spec = _FIELDS.get(cls)
    if spec is None:
        if cls.__name__ == "SonarBeam":
            return beam_to_json(s)
        floats = _FLOATS[cls.__name__]
        spec = _FIELDS[cls] = tuple((f.name, f.name in floats) for f in fields(s))
    return {name: (_num(getattr(s, name)) if is_float else getattr(s, name)) for name, is_float in spec}


#: per sample class: its message's text around its values, its fields' values (one getter)
#: and whether each is a float field (:func:`sample_bytes`)
_TEXT: dict[type, tuple[str, Any, tuple[bool, ...]]] = {}


def _float_text(v: Any) -> str:
    """A float field's value as :func:`sample_to_json` and the encoder write it (``_num``:
    made a float, null where not finite)."""
    v = v if v.__class__ is float else float(v)
    return _float_repr(v) if _isfinite(v) else "null"


def sample_bytes(s: Any) -> bytes:
    """:func:`sample_to_json` of a sample as its message's JSON, the same bytes as the
    recorder's encoder gives of it (``core.recording.build.ENCODE``), from its class's
    template (the encoder's text of its keys) with each value as the encoder writes it
    (:func:`core.recording.build.value_text`), without the dict and the encoder's set-up
    per sample; a beam as ``ENCODE`` of :func:`beam_to_json`."""
    cls = type(s)
    spec = _TEXT.get(cls)
    if spec is None:
        if cls.__name__ == "SonarBeam":
            return _encode(beam_to_json(s)).encode()
        floats = _FLOATS[cls.__name__]
        names = tuple(f.name for f in fields(s))
        get = operator.attrgetter(*names) if len(names) > 1 else (lambda o, n=names[0]: (getattr(o, n),))
        spec = _TEXT[cls] = (template(names), get, tuple(n in floats for n in names))
    text, get, floats = spec
    return (text % tuple([_float_text(v) if is_float else _value_text(v)
                          for v, is_float in zip(get(s), floats)])).encode()


#: a frame's bearings as their JSON text, by their bytes (a sonar's are the same frame after frame)
_BEARINGS: dict[bytes, str] = {}
_BEARINGS_MARK = "\x00 the bearings"


def frame_bytes(fr: M.SonarFrame) -> bytes:
    """:func:`frame_to_json` of a frame as its message's JSON, the same bytes as the recorder's
    encoder gives of it, its bearings (256 floats, the same for every frame of a sonar) encoded
    once and kept by their bytes."""
    b = np.asarray(fr.bearings, float)
    key = b.tobytes()
    text = _BEARINGS.get(key)
    if text is None:
        if len(_BEARINGS) >= 8:
            _BEARINGS.clear()
        text = _BEARINGS[key] = _encode([_num(x) for x in b.tolist()])
    head = _encode(_frame_axes(fr, _BEARINGS_MARK))
    # the first occurrence is the bearings' (the keys before them hold no string)
    return head.replace(_encode(_BEARINGS_MARK), text, 1).encode()


def frame_to_json(fr: M.SonarFrame) -> dict:
    """A frame's axes (the image goes separately: :func:`image_message`)."""
    return _frame_axes(fr, [_num(b) for b in np.asarray(fr.bearings, float).tolist()])


def _frame_axes(fr: M.SonarFrame, bearings: Any) -> dict:
    """A frame's axes as JSON, their one list of fields, with ``bearings`` as given (their
    list, or :func:`frame_bytes`' mark for their text)."""
    truth = None if fr.truth is None else {"x": _num(fr.truth.x), "psi": _num(fr.truth.psi)}
    return {"t": _num(fr.t), "bearings": bearings, "range_start": _num(fr.range_start),
            "bin_m": _num(fr.bin_m), "source": fr.source, "truth": truth, "n_bins": fr.n_bins,
            "n_beams": fr.n_beams, "sound_speed": _num(fr.sound_speed), "image_crc32": image_crc32(fr)}


def beam_to_json(b: M.SonarBeam) -> dict:
    """A scanning sonar's beam (:class:`core.messages.SonarBeam`) as JSON, exactly: its samples
    (uint8) as base64, the ranges as ``bin_m`` when they are the head's even bins
    ``(k + 0.5) bin_m`` (a Ping360's and the simulated head's: bit for bit, checked), else each
    range."""
    v = np.ascontiguousarray(b.intensities, dtype=np.uint8)
    r = np.asarray(b.ranges, dtype=np.float64)
    out = {"t": _num(b.t), "angle": _num(b.angle), "n_samples": int(v.shape[0]),
           "samples": base64.b64encode(v.tobytes()).decode("ascii"), "gain": int(b.gain),
           "speed_of_sound": _num(b.speed_of_sound), "source": b.source, "bin_m": None}
    if r.shape != v.shape:
        raise ValueError(f"sonar beam at {b.t}: {r.shape[0]} ranges for {v.shape[0]} samples")
    bin_m = 2.0 * float(r[0]) if r.size else 0.0
    if r.size and np.array_equal(_even_bins(r.size, bin_m), r):
        out["bin_m"] = bin_m
    else:
        out["ranges"] = [_num(x) for x in r.tolist()]
    return out


def _even_bins(n: int, bin_m: float) -> np.ndarray:
    return (np.arange(n) + 0.5) * bin_m


def beam_from_json(d: dict) -> M.SonarBeam:
    """The beam of :func:`beam_to_json` output.

    Raises
    ------
    ValueError
        Samples that are not base64 or not ``n_samples`` long, ranges of another length, or
        a field missing (named).
    """
    try:
        n = int(d["n_samples"])
        raw = base64.b64decode(d["samples"], validate=True)
    except (binascii.Error, TypeError, KeyError) as exc:
        raise ValueError(f"sonar beam: its samples are not base64 ({exc})") from None
    if len(raw) != n:
        raise ValueError(f"sonar beam: {len(raw)} samples, its n_samples says {n}")
    if d.get("bin_m") is not None:
        r = _even_bins(n, float(d["bin_m"]))
    else:
        r = np.array([_f(x) for x in d.get("ranges") or []], dtype=np.float64)
        if r.shape[0] != n:
            raise ValueError(f"sonar beam: {r.shape[0]} ranges for {n} samples")
    return M.SonarBeam(t=_f(d["t"]), angle=_f(d["angle"]), ranges=r,
                       intensities=np.frombuffer(raw, dtype=np.uint8).copy(), gain=int(d["gain"]),
                       speed_of_sound=_f(d["speed_of_sound"]), source=d.get("source", "ping360"))


def stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def image_png(fr: M.SonarFrame) -> bytes:
    """A frame's 8-bit image as PNG, the image format of recordings made before the raw image
    (:func:`image_message`); lossless (rows = range bins, columns = beams). No longer written:
    the reference for reading those recordings (:func:`png_damage`'s tests make theirs with it)."""
    import cv2
    ok, png = cv2.imencode(".png", np.ascontiguousarray(fr.image, dtype=np.uint8),
                           [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise ValueError("PNG encoding of the sonar image failed")
    return png.tobytes()


def pixels(fr: M.SonarFrame) -> np.ndarray:
    """A frame's 8-bit image as a C-contiguous uint8 array (rows = range bins)."""
    return np.ascontiguousarray(fr.image, dtype=np.uint8)


def image_crc32(fr: M.SonarFrame) -> int:
    """CRC-32 (zlib's) of a frame's pixels, row by row: what its axes record as ``image_crc32``."""
    return zlib.crc32(pixels(fr))


def image_message(fr: M.SonarFrame, ns: int) -> dict:
    """``foxglove.RawImage`` of a frame's image: ``mono8``, one byte a pixel, ``height`` rows
    (range bins) of ``width`` = ``step`` pixels (beams), base64 (a JSON message's bytes).
    Written as it is: the chunk's LZ4 is the compression (a sonar image's speckle leaves a PNG
    at ~75 % of its pixels, for 3 ms of encoding a frame; docs/RECORDINGS.md)."""
    img = pixels(fr)
    rows, cols = img.shape
    return {"timestamp": stamp(ns), "frame_id": "sonar_image", "width": int(cols), "height": int(rows),
            "encoding": "mono8", "step": int(cols), "data": base64.b64encode(img).decode("ascii")}


def png_image_message(fr: M.SonarFrame, ns: int, png: bytes | None = None) -> dict:
    """``foxglove.CompressedImage`` of a frame's image as PNG (``png``: :func:`image_png` of it,
    if already encoded): what a real-time recorder writes (its writer thread encodes it without
    the GIL, and a real sonar's long frames, mostly dark, shrink several times)."""
    return {"timestamp": stamp(ns), "frame_id": "sonar_image", "format": "png",
            "data": base64.b64encode(image_png(fr) if png is None else png).decode("ascii")}


def image_message_bytes(fr: M.SonarFrame, ns: int) -> bytes:
    """:func:`image_message` as its message's JSON, the same bytes as the recorder's encoder
    gives (``core.recording.build.ENCODE``), without that encoder scanning the base64 text
    (a frame's 130 kB) for characters to escape, which base64 has none of: ``data``, the
    message's last field, written in after the rest."""
    img = pixels(fr)
    rows, cols = img.shape
    head = _encode({"timestamp": stamp(ns), "frame_id": "sonar_image", "width": int(cols), "height": int(rows),
                   "encoding": "mono8", "step": int(cols), "data": ""})
    return b"".join((head[:-2].encode(), base64.b64encode(img), b'"}'))   # the base64 copied once


def _f(v: Any) -> float:
    return math.nan if v is None else float(v)


#: per sample class name: the class, its fields' names in order and whether each is a float
_FROM: dict[str, tuple[type, tuple[str, ...], tuple[bool, ...]]] = {
    name: (cls, tuple(f.name for f in fields(cls)), tuple(f.name in _FLOATS[name] for f in fields(cls)))
    for name, cls in SAMPLE_TYPES.items()}


def sample_from_json(name: str, d: dict) -> Any:
    """The sample of class ``name`` from :func:`sample_to_json` output: built positionally
    when ``d`` holds its class's fields in order (as :func:`sample_to_json` writes them; a
    float field's JSON float taken as it is), else by name (an older recording's sample,
    a field missing or one more: the missing ones their defaults, the others left out)."""
    if name == "SonarBeam":
        return beam_from_json(d)
    cls, names, floats = _FROM[name]
    if d.__class__ is dict and tuple(d) == names:
        return cls(*[v if not is_float or v.__class__ is float else _f(v)
                     for v, is_float in zip(d.values(), floats)])
    fl = _FLOATS[name]
    return cls(**{k: (_f(v) if k in fl else v) for k, v in d.items() if k in cls.__dataclass_fields__})


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_damage(png: bytes) -> str | None:
    """What is wrong with a PNG's framing, or None: the signature, each chunk's length and
    CRC (a bit flipped anywhere in a chunk fails its CRC), and the closing IEND. Checked
    before the decoder, which would say only that it failed (and libpng prints on stderr)."""
    if png[:8] != PNG_SIGNATURE:
        return "not a PNG (its signature is wrong)"
    at, n = 8, len(png)
    while at + 12 <= n:
        length = int.from_bytes(png[at:at + 4], "big")
        kind = png[at + 4:at + 8]
        if at + 12 + length > n:
            return f"PNG chunk {kind.decode('latin-1')!r} at byte {at} runs past the image's end"
        if zlib.crc32(png[at + 4:at + 8 + length]) != int.from_bytes(png[at + 8 + length:at + 12 + length], "big"):
            return f"PNG chunk {kind.decode('latin-1')!r} at byte {at} fails its CRC (damaged data)"
        if kind == b"IEND":
            return None
        at += 12 + length
    return "PNG cut short (no IEND chunk)"


def image_bytes(image: dict) -> bytes:
    """The PNG of a ``foxglove.CompressedImage`` message (a recording's before the raw
    image), checked (:func:`png_damage`).

    Raises
    ------
    ValueError
        Not PNG, not base64, or a damaged PNG (the message says which and where).
    """
    if image.get("format") != "png":
        raise ValueError(f"sonar image format {image.get('format')!r}: expected png")
    try:
        png = base64.b64decode(image["data"], validate=True)
    except (binascii.Error, TypeError, KeyError) as exc:
        raise ValueError(f"sonar image: its data is not base64 ({exc})") from None
    why = png_damage(png)
    if why is not None:
        raise ValueError(f"sonar image: {why}")
    return png


@dataclass(frozen=True, slots=True)
class ImageData:
    """A recorded sonar image's bytes, its framing checked: ``png`` (a PNG, recordings made
    before the raw image) or ``mono8`` (``height`` rows of ``width`` pixels)."""

    format: str
    data: bytes
    width: int = 0
    height: int = 0


def image_data(image: dict) -> ImageData:
    """The bytes of a recorded image message, either format: a ``foxglove.RawImage`` (mono8,
    the recorder's) or a ``foxglove.CompressedImage`` (PNG, older recordings:
    :func:`image_bytes`).

    Raises
    ------
    ValueError
        Another encoding or format, data that is not base64 or not ``height`` x ``step`` bytes,
        a damaged PNG (each named).
    """
    if "format" in image:   # foxglove.CompressedImage: an older recording's PNG
        return ImageData("png", image_bytes(image))
    enc = image.get("encoding")
    if enc != "mono8":
        raise ValueError(f"sonar image encoding {enc!r}: expected mono8")
    try:
        w, h, step = int(image["width"]), int(image["height"]), int(image["step"])
        raw = image["data"]   # a sensor_msgs/msg/Image's pixels as they are (format 3), else base64
        raw = raw if raw.__class__ is bytes else _b64decode(raw)
    except (binascii.Error, TypeError, KeyError, ValueError, OverflowError) as exc:
        raise ValueError(f"sonar image: its size or data does not read ({_short(exc)})") from None
    if not (w > 0 and h > 0):
        raise ValueError(f"sonar image: {h} rows of {w} pixels (both must be at least 1)")
    if step != w or len(raw) != h * w:
        raise ValueError(f"sonar image: {len(raw)} bytes for {h} rows of {w} pixels (step {step})")
    return ImageData("mono8", raw, w, h)


def _b64decode(data: Any) -> bytes:
    """``base64.b64decode(data, validate=True)``: by ``binascii``'s strict mode (no regular
    expression run over a frame's 170 kB first), and where that refuses it by ``b64decode``
    itself, its bytes or its error as ever."""
    try:
        return binascii.a2b_base64(data, strict_mode=True)
    except (binascii.Error, TypeError, ValueError):
        return base64.b64decode(data, validate=True)


def _short(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__


def image_damage(img: ImageData, axes: dict) -> str | None:
    """What is wrong with a raw image against its frame's axes (``n_bins`` x ``n_beams``, the
    pixels' ``image_crc32``, absent in older recordings), or None; a PNG's framing is checked
    as it is read (:func:`image_data`), its size as it decodes (:func:`image_array`)."""
    if img.format != "mono8":
        return None
    if (img.height, img.width) != (axes["n_bins"], axes["n_beams"]):
        return f"sonar image is {img.height} x {img.width}, not the frame's {axes['n_bins']} x {axes['n_beams']}"
    crc = axes.get("image_crc32")
    if crc is not None and zlib.crc32(img.data) != int(crc):
        return "sonar image: its pixels fail their CRC (damaged data)"
    return None


def image_array(img: ImageData, axes: dict) -> np.ndarray:
    """The ``(n_bins, n_beams)`` uint8 image of :func:`image_data` output, checked against its
    frame's axes (:func:`image_damage`).

    Raises
    ------
    ValueError
        An image that is not the frame's size, pixels that fail their CRC (damaged), a PNG
        that does not decode.
    """
    why = image_damage(img, axes)
    if why is not None:
        raise ValueError(why)
    n_bins, n_beams = axes["n_bins"], axes["n_beams"]
    if img.format == "mono8":
        return np.frombuffer(img.data, np.uint8).reshape(n_bins, n_beams).copy()
    import cv2
    out = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_UNCHANGED)
    if out is None or out.dtype != np.uint8 or out.shape != (n_bins, n_beams):
        raise ValueError(f"sonar image does not decode to the frame's {n_bins} x {n_beams} 8-bit image")
    crc = axes.get("image_crc32")   # a real-time recorder's PNG of now (older ones have none)
    if crc is not None and zlib.crc32(np.ascontiguousarray(out)) != int(crc):
        raise ValueError("sonar image: its pixels fail their CRC (damaged data)")
    return out


def frame_from_json(d: dict, image: dict) -> M.SonarFrame:
    """The frame from its axes and its image message (``foxglove.RawImage``, or an older
    recording's ``foxglove.CompressedImage``).

    Raises
    ------
    ValueError
        A damaged image (:func:`image_data`, :func:`image_array`), or one that is not the
        frame's size.
    """
    img = image_array(image_data(image), d)
    truth = None if d.get("truth") is None else M.WallTruth(_f(d["truth"]["x"]), _f(d["truth"]["psi"]))
    return M.SonarFrame(_f(d["t"]), img, _bearings(d["bearings"]), _f(d["range_start"]), _f(d["bin_m"]),
                        truth, d.get("source", "sim"), _f(d.get("sound_speed", 0.0)))


_FLOAT_OR_NONE = frozenset({float, type(None)})


def _bearings(values: Any) -> np.ndarray:
    """A frame's recorded bearings (a list of floats, None for NaN) as its float64 array: in
    one conversion where they are all floats, else each by :func:`_f` (an int read as its
    float; anything else refused as :func:`_f` refuses it)."""
    if values.__class__ is list and _FLOAT_OR_NONE.issuperset(map(type, values)):
        return np.array(values, dtype=np.float64)   # None reads as NaN, as _f has it
    return np.array([_f(b) for b in values])


# ---------------------------------------------------------------------------- configuration
def config_from_json(d: dict) -> Any:
    """The :class:`core.engine.EngineConfig` of :func:`config_to_json` output (validated)."""
    from core.control import Gains, NominalModel, Setpoint
    from core.detect import DetectorConfig
    from core.engine import EngineConfig
    kw = dict(d)
    kw["setpoint"] = Setpoint(**kw["setpoint"])
    kw["gains"] = Gains(**kw["gains"])
    det = {k: (tuple(v) if isinstance(v, list) else v) for k, v in kw["detector"].items()}
    kw["detector"] = DetectorConfig(**det)
    kw["model"] = None if kw.get("model") is None else NominalModel.from_params(kw["model"])
    kw["lever_arm"] = tuple(float(a) for a in kw["lever_arm"])
    if isinstance(kw.get("ident"), dict):   # recordings from before it have none: the default
        from core.manoeuvre import parse_ident
        kw["ident"] = parse_ident(kw["ident"])
    if isinstance(kw.get("mount"), dict):   # recordings from before it have none: the default
        from core.mount import MountConfig
        kw["mount"] = MountConfig(**kw["mount"])
    if isinstance(kw.get("scan"), dict):    # recordings from before it have none: the default
        from core.detect.scan import ScanConfig
        kw["scan"] = ScanConfig(**kw["scan"])
    known = set(EngineConfig.__dataclass_fields__)
    return EngineConfig(**{k: v for k, v in kw.items() if k in known})


def health_to_json(health: dict) -> dict:
    return {name: {"rate_hz": _num(h.rate_hz), "age_s": _num(h.age_s),
                   "decode_errors": int(h.decode_errors), "stale": bool(h.stale),
                   "connected": bool(h.connected), "detail": str(h.detail)}
            for name, h in health.items()}


def health_from_json(d: dict) -> dict:
    """The links' health from :func:`health_to_json` output (its core time ``t``, which the
    recorder adds, is not a link)."""
    return {name: M.LinkHealth(name, _f(h["rate_hz"]), math.inf if h["age_s"] is None else float(h["age_s"]),
                               h["decode_errors"], h["stale"], h["connected"], h["detail"])
            for name, h in d.items() if name != "t"}
