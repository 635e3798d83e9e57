"""The lockstep recorder's ring and pipe, as both its sides see them: the layout of the records
the loop (:class:`core.recording.process.ProcessRecorder`) writes into the shared memory and
the child (:mod:`core.recording.child`) reads (a tick with its poll, a poll alone, a frame's
pixels, the wrap mark: their codes, their numbers' places), a frame handed over without its
pixels (:class:`_PixelsInRing`), and the pipe's framing (an 8-byte length, then the pickle:
:func:`_send`, :func:`_recv`).

Its own module (session 19) so that neither side imports the other: the child's module used
to read these from the loop's, which starts the child (an import circle).
"""
from __future__ import annotations

import dataclasses
import math
import operator
import os
import pickle
import struct
from typing import Any

from core import messages as M
from core.recording.base import ESTIMATE_FIELDS

_LEN = struct.Struct("<Q")   # a pipe message's length, then its pickle

#: the ring's room for the ticks, the polls and the frames' pixels, bytes (a power of two): a
#: tick and its poll take some 450 bytes, a 385 x 256 sonar frame 98.6 kB, 1 s of an image run
#: 220 kB, so 8 MB hold 37 s of a run the child has not written yet. Not more: its pages are
#: made before the loop (:func:`_fill`, so the loop pays no page fault, ~4 us each, writing
#: them first), which costs the start-up some ms and holds the memory for the whole run
RING_BYTES = 8 << 20
#: bytes at the shared memory's start before the ring: the child's tail (int64, bytes read)
_RING_AT = 64
_Q = struct.Struct("<q")
_CODE = struct.Struct("<d")
#: a ring record's kind, its first float64
_TICK, _POLL, _WRAP, _PIXELS = 1.0, 2.0, 3.0, 4.0
#: a frame's pixels: code, their bytes' count; then the bytes (the frame itself, its other
#: fields, goes in the pipe, naming where its pixels are: :class:`_PixelsInRing`)
_PIXELS_HEAD = struct.Struct("<2d")
#: a tick: code, t, mode, the errors' keys (names' numbers), the samples' counts (5), the
#: estimate's presence and fields (1 + 14), tau (4), errors (4) and which of them are None (a
#: bit each); then the poll before it, if no other item came between the two: its samples'
#: classes (a name's number; -1: no poll here), t, armed, and each sample's fields
_TICK_HEAD = struct.Struct("<36d")
#: where each part of a tick row is among ``_TICK_HEAD``'s numbers (the code at 0), for all
#: that write or read one: t, the mode's and the errors' keys' names, the 5 samples' counts,
#: the estimate's presence and its fields (the 13 floats, then valid), tau, the errors and
#: which are None, then the poll's classes' name (-1: none), t and armed
_R_T, _R_MODE, _R_EKEYS = 1, 2, 3
_R_COUNTS = slice(4, 9)
_R_HAS_EST = 9
_R_EST = slice(10, 10 + len(ESTIMATE_FIELDS))
_R_EST_F = slice(10, 9 + len(ESTIMATE_FIELDS))   # (the floats: all but valid)
_R_VALID = 9 + len(ESTIMATE_FIELDS)
_R_TAU = slice(_R_VALID + 1, _R_VALID + 5)
_R_ERR_AT = _R_VALID + 5
_R_ERR = slice(_R_ERR_AT, _R_ERR_AT + 4)
_R_NONE = _R_ERR_AT + 4
_R_SIG, _R_PT, _R_ARMED = _R_NONE + 1, _R_NONE + 2, _R_NONE + 3
assert _R_ARMED + 1 == _TICK_HEAD.size // 8
#: a poll alone (another item came between it and its tick): code, its samples' classes, t,
#: armed, each sample's fields
_POLL_HEAD = struct.Struct("<4d")
_isfinite = math.isfinite
#: a tick row's estimate fields that its record (``estimate_record``) makes None where they are
#: not finite, and its CDR (``cdr.tick_cdr``) then NaN: x, psi, z, ydot, fix_age_s, var_x, var_psi
_R_EST_NONE = tuple(_R_EST.start + ESTIMATE_FIELDS.index(k)
                    for k in ("x", "psi", "z", "ydot", "fix_age_s", "var_x", "var_psi"))
_NAN = math.nan


def _canonical(row: tuple) -> tuple:
    """A ring's tick row (with its poll) holding a NaN or an infinity, as its messages are
    written from its record: the estimate's fields that ``estimate_record`` makes None where
    they are not finite (:data:`_R_EST_NONE`) the one NaN ``cdr.tick_cdr`` writes for None (a
    NaN's sign and payload, an infinity, not kept); every other value as it is (the record
    keeps them: tau, the errors, the DVL's, gyro's and attitude's fields, the samples')."""
    row = list(row)
    if row[_R_HAS_EST]:
        for i in _R_EST_NONE:
            if not _isfinite(row[i]):
                row[i] = _NAN
    return tuple(row)


#: the samples written into the ring by their fields (a poll with any other, a frame or a text,
#: goes in the pipe as before): each field a float or a bool
_RING_SAMPLES = (M.DvlSample, M.GyroSample, M.AttitudeSample, M.DepthSample)


def _sample_layouts() -> dict:
    """Per ring sample class: (its fields' getter, how many, which are bools)."""
    out = {}
    for cls in _RING_SAMPLES:
        fs = dataclasses.fields(cls)
        kinds = [f.type for f in fs]
        if any(k not in ("float", "bool", float, bool) for k in kinds):
            raise TypeError(f"{cls.__name__}: a ring sample's fields are floats and bools")
        out[cls] = (operator.attrgetter(*(f.name for f in fs)), len(fs),
                    tuple(k in ("bool", bool) for k in kinds))
    return out


_LAYOUTS = _sample_layouts()


class _PixelsInRing:
    """A sonar frame handed over through the pipe without its pixels, which are in the ring at
    byte ``at``: the frame's class and its fields' values (the image, at ``_IMAGE_AT``, None),
    the image's shape and dtype; the child puts them together again (:meth:`_RingReader.frames`).
    ``same``: its bearings (at ``_BEARINGS_AT``, then None) are those of the frame handed over
    before it, left out (a sonar's fan is the same frame after frame: 2 kB a frame)."""

    __slots__ = ("at", "cls", "state", "shape", "dtype", "same")

    def __init__(self, at: int, cls: type, state: tuple, shape: tuple, dtype: str,
                 same: bool = False) -> None:
        self.at, self.cls, self.state, self.shape, self.dtype = at, cls, state, shape, dtype
        self.same = same

    def __reduce__(self) -> tuple:
        return _PixelsInRing, (self.at, self.cls, self.state, self.shape, self.dtype, self.same)


_FRAME_FIELDS = tuple(f.name for f in dataclasses.fields(M.SonarFrame))
_frame_state = operator.attrgetter(*_FRAME_FIELDS)
_IMAGE_AT = _FRAME_FIELDS.index("image")
_BEARINGS_AT = _FRAME_FIELDS.index("bearings")


def _read_exactly(fh, n: int) -> bytearray | None:
    """``n`` bytes from ``fh`` (a raw pipe returns what is there: read on), None at its end."""
    buf = bytearray(n)
    view, got = memoryview(buf), 0
    while got < n:
        k = fh.readinto(view[got:])
        if not k:
            return None
        got += k
    return buf


def _recv(fh) -> Any:
    """The next object from a pipe (a buffered or a raw file), or None at its end."""
    head = _read_exactly(fh, _LEN.size)
    if head is None:
        return None
    data = _read_exactly(fh, _LEN.unpack(head)[0])
    return None if data is None else pickle.loads(data)


def _send(fd: int, obj: Any) -> None:
    """``obj`` pickled (protocol 5) to the pipe ``fd``, framed as :func:`_recv` reads it (the
    child's reports; the loop's own batches go by its pickler: ``ProcessRecorder._send_out``)."""
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    view = memoryview(_LEN.pack(len(data)) + data)
    while view:
        n = os.write(fd, view)
        view = view[n:]
