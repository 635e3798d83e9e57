"""The lockstep recorder's child writing a ring read's messages in one pass
(``McapRecorder.write_encoded``, core/recording/writer.py): the same file, byte for byte, and
the same counters as the same items written one at a time (``feed``, the writer's item path),
also when a new channel shows up inside a batch, a message has no finite time, a chunk passes
``CHUNK_BYTES`` inside a batch, and when the disk fills in the middle of one."""
from __future__ import annotations

import io
import json
import math
import random

import pytest

from core.recording import schemas as S
from core.recording import writer as W
from core.recording.child import _ChildRecorder
from test_recording_full_disk import SimulatedFullDisk

_TOPICS = [(S.TICK_TOPIC, S.TICK_SCHEMA), (S.POLL_TOPIC, S.POLL_SCHEMA),
           (f"{S.INPUT}/{S.SAMPLE_TOPICS['GyroSample']}", S.SAMPLE_SCHEMAS["GyroSample"])]
_LATE = (f"{S.INPUT}/{S.SAMPLE_TOPICS['DepthSample']}", S.SAMPLE_SCHEMAS["DepthSample"])


def _items(seed: int, n: int = 2500) -> list:
    """``n`` items of 1 to 4 messages ``(topic, schema, t, data)``, 100-1500 bytes of JSON
    each: a 50 Hz run's core times, now and then one with no finite time; the depth topic first
    seen after 1200 items."""
    rnd = random.Random(seed)
    out, t = [], 0.0
    for i in range(n):
        t += 0.02
        msgs = []
        for _ in range(rnd.choice((1, 1, 2, 4))):
            topic, schema = rnd.choice(_TOPICS + ([_LATE] if i > 1200 else []))
            mt = t if rnd.random() > 0.002 else rnd.choice((math.nan, math.inf, -math.inf))
            text = rnd.randbytes(rnd.randint(50, 750)).hex()
            msgs.append((topic, schema, mt, json.dumps({"t": t, "x": text}).encode()))
        out.append(msgs)
    return out


def _write(path, items: list, batched: bool, seed: int) -> dict:
    """``items`` written by a child's recorder: the first fed alone (its frame transform), then
    the rest either fed one at a time or given to ``write_encoded`` in batches of 1 to 150."""
    rec = _ChildRecorder(path, lossless=True)
    rec._anchor = (1_800_000_000_000_000_000, 0.0)
    rec.feed(None, ("encoded", items[0][0][2], [(*m, None) for m in items[0]]))
    rest, rnd = items[1:], random.Random(seed)
    while rest:
        k = rnd.randint(1, 150) if batched else 1
        part, rest = rest[:k], rest[k:]
        if batched:
            msgs, ends = [], []
            for item in part:
                msgs += item
                ends.append(len(msgs))
            rec.write_encoded(msgs, ends)
        else:
            rec.feed(None, ("encoded", part[0][0][2], [(*m, None) for m in part[0]]))
    rec.close()
    st = rec.status()
    st["failure"] = st["failure"] and st["failure"].replace(str(path), "FILE")
    st["error"] = st["error"] and st["error"].replace(str(path), "FILE")
    del st["path"], st["rate_hz"]
    return st


def test_a_batch_written_in_one_pass_gives_the_file_and_counters_of_its_items_one_by_one(tmp_path):
    items = _items(1)
    a, b = tmp_path / "batched.mcap", tmp_path / "items.mcap"
    got, want = _write(a, items, True, seed=2), _write(b, items, False, seed=2)
    assert got == want and got["failure"] is None
    assert got["messages"] == sum(map(len, items)) + 1   # and the frame transform
    data = a.read_bytes()
    assert data == b.read_bytes()
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader
    chunks = [r for r in StreamReader(io.BytesIO(data), emit_chunks=True).records
              if isinstance(r, Chunk)]
    assert len(chunks) >= 2 and {c.compression for c in chunks} == {"lz4"}   # of 1 MB each
    assert sum(c.uncompressed_size for c in chunks) > 3 * W.CHUNK_BYTES // 2


@pytest.mark.parametrize("room", [1_500_000, 3_000_000])
def test_a_disk_full_inside_a_batch_stops_the_recording_as_item_by_item_writing_does(tmp_path, monkeypatch, room):
    """The disk fills while a batch's chunk is written: the same failure, the same messages
    written and lost, the same items counted dropped (the one whose message was in the chunk
    and each after it), the same last good sample, the same bytes on the disk."""
    def small_disk(p, mode):
        return io.BufferedWriter(SimulatedFullDisk(p, mode, capacity=room))
    monkeypatch.setattr(W, "_open_output", small_disk)
    items = _items(3)
    a, b = tmp_path / "batched.mcap", tmp_path / "items.mcap"
    got, want = _write(a, items, True, seed=4), _write(b, items, False, seed=4)
    assert got == want
    assert got["failure"].startswith("recording stopped: disk full (ENOSPC) writing FILE; last good sample at t = ")
    assert got["messages_lost"] > 0 and got["records_dropped"] > 500 and got["last_good_t"] > 1.0
    assert a.read_bytes() == b.read_bytes()


def test_a_batch_the_writer_cannot_take_is_counted_and_the_recording_goes_on(tmp_path):
    """A batch holding a message whose data is no bytes (a bug upstream, never the ring's): its
    items counted dropped and the error kept, as the item path counts a bad record; the next
    batches are written and the file closes readable, those messages in it."""
    from core.recording.reader import read_recording
    items = _items(5, n=40)
    rec = _ChildRecorder(tmp_path / "bad.mcap", lossless=True)
    rec._anchor = (1_800_000_000_000_000_000, 0.0)
    rec.feed(None, ("encoded", items[0][0][2], [(*m, None) for m in items[0]]))
    bad = [(*items[1][0][:3], None)]
    rec.write_encoded(bad, [1])
    assert rec.records_dropped == 1 and rec.error.startswith("TypeError")
    msgs, ends = [], []
    for item in items[2:]:
        msgs += item
        ends.append(len(msgs))
    rec.write_encoded(msgs, ends)
    rec.close()
    assert rec.failure is None and rec.records_dropped == 1
    got = read_recording(tmp_path / "bad.mcap")
    assert got.finished and len(got.messages) == 1 + len(items[0]) + sum(map(len, items[2:]))   # and the transform
