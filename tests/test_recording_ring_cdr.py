"""The lockstep recorder's child writes a ring row's tick and poll as CDR in one ``struct`` pack
(``core.recording.child._RingReader._row_spec``): the bytes of the tick's record
(``core.recording.base.tick_record``) by ``core.recording.cdr.tick_cdr`` and of the poll's
samples by ``item_messages``, for every row; read back, the JSON record made JSON-safe."""
from __future__ import annotations

import json
import math
import random

from core.jsonable import jsonable
from core.recording import cdr
from core.recording.base import estimate_record, tick_record
from core.recording.child import _RingReader
from core.recording.process import _TICK_HEAD

_ERROR_KEYS = ("e_x", "e_psi", "e_z", "e_u")
_NAMES = {0: "wall_follow", 1: _ERROR_KEYS, 2: 'odd "100%" mode', 3: ("a%d", "b%%", "c\u00e9", "d"),
          4: "1.2345678901234567e-301", 5: ("x", "7777777777777777777", "y", "z")}


def _reader() -> _RingReader:
    r = object.__new__(_RingReader)   # no ring: only the rows' decoding (names, templates)
    r.names = dict(_NAMES)
    return r


def _row(rnd: random.Random, mode: int, keys: int, finite: bool) -> tuple:
    pool = [0.0, -0.0, 1.5, -2.25e-3, 1e-310, 3.0e300, 0.1, 12345.678, -7.0]
    if not finite:
        pool += [math.nan, math.inf, -math.inf]

    def f() -> float:
        return rnd.choice(pool) if rnd.random() < 0.3 else rnd.uniform(-50.0, 50.0)
    has_est = rnd.random() < 0.8
    est = [f() for _ in range(13)] + [float(rnd.random() < 0.5)] if has_est else [0.0] * 14
    none = rnd.randrange(16) if rnd.random() < 0.3 else 0
    errors = [0.0 if none >> i & 1 else f() for i in range(4)]
    counts = [float(rnd.randrange(4)) for _ in range(5)]
    row = [1.0, f() if rnd.random() < 0.9 else rnd.uniform(0, 300), float(mode), float(keys), *counts,
           1.0 if has_est else 0.0, *est, *(f() for _ in range(4)), *errors, float(none), -1.0, 0.0, 0.0]
    assert len(row) == len(_TICK_HEAD.unpack_from(bytes(_TICK_HEAD.size)))
    return tuple(row)


def _record(v: tuple) -> dict:
    """The tick's message as the loop's side builds its record, ``{"t", **record}``."""
    est = estimate_record(*v[10:24]) if v[9] else None
    none = int(v[32])
    ev = [None if none >> i & 1 else e for i, e in enumerate(v[28:32])]
    rec = tick_record(_NAMES[int(v[2])], tuple(int(c) for c in v[4:9]), est, list(v[24:28]),
                      dict(zip(_NAMES[int(v[3])], ev)))
    return {"t": v[1], **rec}


def _expected(v: tuple) -> bytes:
    """The tick's CDR as the writer thread writes it from its record."""
    rec = _record(v)
    return cdr.tick_cdr(rec.pop("t"), rec)


def test_a_ticks_cdr_reads_back_as_its_record_made_json_safe():
    """4000 rows (signed zeros, subnormals, 3e300, NaN and infinities, no estimate, errors None,
    names holding a format's marks): the tick's CDR read back is its record as strict JSON
    gives it (json.dumps of it made JSON-safe, loaded), NaN and infinities None."""
    rnd = random.Random(25)
    nulls = 0
    for i in range(4000):
        v = _row(rnd, mode=(0, 2, 4)[i % 3], keys=(1, 3, 5)[i // 3 % 3], finite=i % 2 == 0)
        want = json.loads(json.dumps(jsonable(_record(v)), allow_nan=False))
        got = cdr.tick_from_cdr(_expected(v))
        assert got == want, v
        assert list(got) == list(want) and list(got["errors"]) == list(want["errors"])
        nulls += None in got["tau"]
    assert nulls > 200


def _poll_row(rnd: random.Random, classes: tuple, finite: bool) -> tuple[list, list]:
    """A poll's samples of ``classes`` with random fields, and their row of numbers."""
    import dataclasses
    pool = [0.0, -0.0, 2.5e-3, 1e-310, 3.0e300, -7.0] + ([math.nan, math.inf] if not finite else [])
    samples, row = [], []
    for cls in classes:
        vals = []
        for f in dataclasses.fields(cls):
            if f.type in ("bool", bool):
                vals.append(rnd.random() < 0.7)
            else:
                vals.append(rnd.choice(pool) if rnd.random() < 0.3 else rnd.uniform(-40.0, 40.0))
        samples.append(cls(*vals))
        row += [float(v) for v in vals]
    return samples, row


def test_a_polls_messages_from_its_row_are_those_of_its_samples():
    """Polls of the ring's sample classes (DVL, gyro, attitude, depth; finite fields and not,
    bools both ways, armed and not): the messages the child writes from the row, topic, schema,
    time and bytes, are ``item_messages``' of the poll with its samples."""
    import struct
    from core import messages as M
    from core.recording.writer import item_messages, message_bytes
    r = _reader()
    r._sigs = {}
    sigs = {10: (M.DvlSample, M.GyroSample, M.AttitudeSample, M.DepthSample),
            11: (M.GyroSample, M.GyroSample), 12: (M.DepthSample,)}
    r.names.update(sigs)
    rnd, encoded = random.Random(11), 0
    for i in range(1500):
        sig = (10, 11, 12)[i % 3]
        samples, row = _poll_row(rnd, sigs[sig], finite=i % 5 != 0)
        r.mm = struct.pack(f"<{len(row)}d", *row)
        t, armed = rnd.uniform(0.0, 300.0), rnd.random() < 0.5
        msgs = r._poll_msgs(sig, 0, t, armed)
        want = list(item_messages(("poll", t, armed, tuple(samples), 0, 0), lambda t: 0))
        assert [(*m[:2], repr(m[2]), m[3]) for m in msgs] == [(*m[:2], repr(m[2]), message_bytes(m[3]))
                                                              for m in want]
        encoded += 1
    assert encoded == 1500


class _Taken:
    """A child's recorder that keeps what the ring reader hands it, as the messages' topic,
    schema, time and bytes (a batch's and an item's alike), and each item's count of them."""

    _tf_done, _closed = True, False

    def __init__(self) -> None:
        from core.recording.child import _EngineTime
        self.engine_t, self.got, self.counts = _EngineTime(), [], []

    def write_encoded(self, msgs: list, ends: list) -> None:
        assert ends[-1] == len(msgs)
        self.counts += [b - a for a, b in zip([0, *ends], ends)]
        self.got += [(m[0], m[1]["title"], repr(m[2]), m[3]) for m in msgs]

    def feed(self, ns, item) -> None:
        from core.recording.writer import item_messages, message_bytes
        got = [(m[0], m[1]["title"], repr(m[2]), message_bytes(m[3]))
               for m in item_messages(item, lambda t: 0)]
        self.counts.append(len(got))
        self.got += got


def test_a_tick_row_with_its_poll_read_from_the_ring_gives_its_parts_messages():
    """Ticks with their polls in a ring, and ticks without one (finite and not, NaNs of either
    sign among them, four sample layouts, modes and errors' keys whose names hold marks): what
    ``read`` writes, a row's poll and tick in one pack, is topic for topic, time for time and
    byte for byte the poll's messages from its samples (``item_messages``) and the tick's CDR
    of its record (``cdr.tick_cdr``)."""
    import struct
    from core import messages as M
    from core.recording import schemas as S
    from core.recording.child import _RingReader as R
    from core.recording.process import _RING_AT
    from core.recording.writer import item_messages, message_bytes
    r = _reader()
    r._sigs, r._rows, r._keys, r.pixels = {}, {}, {}, {}
    sigs = {10: (M.DvlSample, M.GyroSample, M.AttitudeSample, M.DepthSample),
            11: (M.GyroSample, M.GyroSample), 12: (M.DepthSample,), 13: (M.AttitudeSample, M.GyroSample)}
    r.names.update(sigs)
    rnd, records, want, counts = random.Random(17), [], [], []
    for i in range(1000):
        sig = 10 + i % 5 if i % 5 != 4 else -1   # (-1: a tick without its poll)
        finite = i % 7 != 0
        mode, keys = ((0, 1), (2, 3), (4, 1), (0, 5))[i // 5 % 4]
        v = list(_row(rnd, mode=mode, keys=keys, finite=finite or rnd.random() < 0.5))
        if not finite:   # a NaN of the other sign among the estimate's, tau's and errors' values
            for j in rnd.sample(range(10, 32), 3):
                v[j] = -math.nan
        if sig < 0:
            records.append(_TICK_HEAD.pack(*v))
            want.append((S.TICK_TOPIC, S.TICK_CDR.title, repr(v[1]), _expected(tuple(v))))
            counts.append(1)
            continue
        samples, prow = _poll_row(rnd, sigs[sig], finite=finite)
        pt, armed = rnd.uniform(0.0, 300.0), rnd.random() < 0.5
        v[33:36] = [float(sig), pt, 1.0 if armed else 0.0]
        records.append(_TICK_HEAD.pack(*v) + struct.pack(f"<{len(prow)}d", *prow))
        want += [(m[0], m[1]["title"], repr(m[2]), message_bytes(m[3]))
                 for m in item_messages(("poll", pt, armed, tuple(samples), 0, 0), lambda t: 0)]
        want.append((S.TICK_TOPIC, S.TICK_CDR.title, repr(v[1]), _expected(tuple(v))))
        counts += [1 + len(samples), 1]   # the poll's item (it and its samples), the tick's
    ring = b"".join(records)
    r.mm, r.size, r.tail, r.rec = bytearray(_RING_AT) + bytearray(ring) + bytearray(8), 1 << 30, 0, _Taken()
    R.read(r, len(ring))
    assert r.rec.got == want
    assert r.rec.counts == counts
    assert len(r._rows) >= 10   # a layout a key (mode, errors' keys, estimate, Nones, classes, counts)
