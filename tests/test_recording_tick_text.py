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
