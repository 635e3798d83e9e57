"""The lockstep recorder's child writes a tick's message from the ring's row of numbers into a
template (``core.recording.process._RingReader._tick_bytes``): the same bytes as ``json.dumps``
of the tick's record (``core.recording.base.tick_record``) made JSON-safe, for every row."""
from __future__ import annotations

import json
import math
import random

from core.jsonable import jsonable
from core.recording.base import estimate_record, tick_record
from core.recording.process import _TICK_HEAD, _RingReader

_ERROR_KEYS = ("e_x", "e_psi", "e_z", "e_u")
_NAMES = {0: "wall_follow", 1: _ERROR_KEYS, 2: 'odd "100%" mode', 3: ("a%d", "b%%", "c\u00e9", "d"),
          4: "1.2345678901234567e-301", 5: ("x", "7777777777777777777", "y", "z")}


def _reader() -> _RingReader:
    r = object.__new__(_RingReader)   # no ring: only the rows' decoding (names, templates)
    r.names, r._ticks = dict(_NAMES), {}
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


def _expected(v: tuple) -> bytes:
    """json.dumps of the tick's record as the loop's side builds it (NaN and infinities null)."""
    est = estimate_record(*v[10:24]) if v[9] else None
    none = int(v[32])
    ev = [None if none >> i & 1 else e for i, e in enumerate(v[28:32])]
    rec = tick_record(_NAMES[int(v[2])], tuple(int(c) for c in v[4:9]), est, list(v[24:28]),
                      dict(zip(_NAMES[int(v[3])], ev)))
    return json.dumps({"t": jsonable(v[1]), **jsonable(rec)}, separators=(",", ":"),
                      allow_nan=False).encode()


def test_a_ticks_message_from_its_row_is_json_dumps_of_its_record():
    """2000 rows of finite numbers (signed zeros, subnormals, 3e300), without an estimate or
    with errors None: every message byte for byte json.dumps's, written by the template."""
    rnd, r = random.Random(25), _reader()
    for i in range(2000):
        v = _row(rnd, mode=(0, 2)[i % 2], keys=(1, 3)[i // 2 % 2], finite=True)
        assert r._tick_bytes(v) == _expected(v), v
    assert r._ticks and all(t is not None for t in r._ticks.values())   # the templates wrote them


def test_a_tick_with_a_nan_or_an_infinity_takes_the_record_and_writes_null():
    """Rows with NaN and infinities (an estimate without a fix, tau or errors not finite):
    the same bytes as json.dumps of the record made JSON-safe (null for each)."""
    rnd, r = random.Random(7), _reader()
    seen_null = 0
    for i in range(2000):
        v = _row(rnd, mode=0, keys=(1, 3)[i % 2], finite=False)
        got = r._tick_bytes(v)
        assert got == _expected(v), v
        seen_null += b"null" in got
    assert seen_null > 500


def test_a_name_holding_a_marks_text_is_written_from_its_record():
    """A mode or an error key whose text is a template's mark: no template (the marks could
    not be told apart), the message from the record, the same bytes."""
    rnd, r = random.Random(3), _reader()
    for mode, keys in ((4, 1), (0, 5)):
        for _ in range(50):
            v = _row(rnd, mode=mode, keys=keys, finite=True)
            assert r._tick_bytes(v) == _expected(v)
    assert set(r._ticks.values()) == {None}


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
    r._sigs, r._polls, r._bool_at = {}, {}, {}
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
        if msgs is None:   # not all finite: the poll goes with its samples, rebuilt from the row
            msgs = list(item_messages(("poll", t, armed, r._samples(sig, 0), 0, 0), lambda t: 0))
            assert [(*m[:2], repr(m[2]), message_bytes(m[3])) for m in msgs] == [
                (*m[:2], repr(m[2]), message_bytes(m[3])) for m in want]
            continue
        encoded += 1
        assert [(*m[:2], repr(m[2]), m[3]) for m in msgs] == [(*m[:2], repr(m[2]), m[3]) for m in want]
    assert 1000 <= encoded < 1500   # the finite ones written from templates, the rest as before


class _Taken:
    """A child's recorder that keeps what the ring reader hands it, as the messages' topic,
    schema, time and bytes (a batch's and an item's alike), and each item's count of them."""

    _tf_done, _closed = True, False

    def __init__(self) -> None:
        from core.recording.process import _EngineTime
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
    """Ticks with their polls in a ring (finite and not, four sample layouts, modes and errors'
    keys whose names hold marks): what ``read`` writes, a row's poll and tick in one format,
    is topic for topic, time for time and byte for byte the poll's messages from its samples
    (``item_messages``) and json.dumps of the tick's record."""
    import struct
    from core import messages as M
    from core.recording import schemas as S
    from core.recording.process import _RING_AT, _RingReader as R
    from core.recording.writer import item_messages, message_bytes
    r = _reader()
    r._sigs, r._polls, r._bool_at, r._rows, r._keys, r.pixels = {}, {}, {}, {}, {}, {}
    sigs = {10: (M.DvlSample, M.GyroSample, M.AttitudeSample, M.DepthSample),
            11: (M.GyroSample, M.GyroSample), 12: (M.DepthSample,), 13: (M.AttitudeSample, M.GyroSample)}
    r.names.update(sigs)
    rnd, records, want, counts = random.Random(17), [], [], []
    for i in range(800):
        sig = 10 + i % 4
        finite = i % 7 != 0
        mode, keys = ((0, 1), (2, 3), (4, 1), (0, 5))[i // 4 % 4]
        v = list(_row(rnd, mode=mode, keys=keys, finite=finite or rnd.random() < 0.5))
        samples, prow = _poll_row(rnd, sigs[sig], finite=finite)
        pt, armed = rnd.uniform(0.0, 300.0), rnd.random() < 0.5
        v[33:36] = [float(sig), pt, 1.0 if armed else 0.0]
        records.append(_TICK_HEAD.pack(*v) + struct.pack(f"<{len(prow)}d", *prow))
        want += [(m[0], m[1]["title"], repr(m[2]), message_bytes(m[3]))
                 for m in item_messages(("poll", pt, armed, tuple(samples), 0, 0), lambda t: 0)]
        want.append((S.TICK_TOPIC, S.TICK_SCHEMA["title"], repr(v[1]), _expected(tuple(v))))
        counts += [1 + len(samples), 1]   # the poll's item (it and its samples), the tick's
    ring = b"".join(records)
    r.mm, r.size, r.tail, r.rec = bytearray(_RING_AT) + bytearray(ring) + bytearray(8), 1 << 30, 0, _Taken()
    R.read(r, len(ring))
    assert r.rec.got == want
    assert r.rec.counts == counts
    made = [x for x in r._rows.values() if x is not None]
    assert made and None in r._rows.values()   # rows written in one format, and names that could not be
