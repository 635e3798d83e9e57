"""The recorder's MCAP writer (core/recording/mcapfile.py) against the ``mcap`` package's own.

The same calls through :class:`ChunkedWriter` and ``mcap.writer.Writer`` must give the same
bytes (the package's layout: chunks, message indexes, metadata, the summary and its CRC), and
the package's reader must read them back with its CRCs checked.
"""
from __future__ import annotations

import io
import random

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from core.recording.mcapfile import ChunkedWriter


def _script(seed: int) -> list:
    """A writer's calls: schemas and channels registered between messages (log times out of
    order, one of 3 kB), metadata in mid-chunk, flushes, a flush with nothing in the chunk."""
    rnd = random.Random(seed)
    calls: list = [("start", "", "sonarservo test")]
    calls.append(("schema", "s.A", "jsonschema", b'{"type":"object"}'))
    calls.append(("channel", "/a", "json", 1, {}))
    t = 1_700_000_000_000_000_000
    for i in range(400):
        if i == 50:
            calls.append(("schema", "s.B", "jsonschema", b"{}" * 40))
            calls.append(("channel", "/b", "json", 2, {"k": "v", "other": "\u00e9t\u00e9"}))
        if i in (120, 121, 300):
            calls.append(("flush",))
        if i in (77, 250):
            calls.append(("metadata", f"header{i}", {"t": "1.5", "kind": "header", "text": "x" * i}))
        t += rnd.randint(-2_000_000, 20_000_000)
        ch = 1 if i < 50 else rnd.choice((1, 2))
        n = 3000 if i % 97 == 0 else rnd.randint(0, 200)
        calls.append(("message", ch, t, bytes(rnd.getrandbits(8) for _ in range(n)), t + 5, i))
    return calls


def _run(w, calls: list, finish: bool = True) -> None:
    for c in calls:
        if c[0] == "start":
            w.start(profile=c[1], library=c[2])
        elif c[0] == "schema":
            w.register_schema(name=c[1], encoding=c[2], data=c[3])
        elif c[0] == "channel":
            w.register_channel(topic=c[1], message_encoding=c[2], schema_id=c[3], metadata=c[4])
        elif c[0] == "message":
            w.add_message(channel_id=c[1], log_time=c[2], data=c[3], publish_time=c[4], sequence=c[5])
        elif c[0] == "metadata":
            w.add_metadata(name=c[1], data=c[2])
        elif c[0] == "flush":
            w.flush()
    if finish:
        w.finish()


def _run_batched(w, calls: list, seed: int, limit: int | None = None) -> int:
    """:func:`_run`, but each run of consecutive messages (their sequence numbers consecutive)
    given to ``add_messages`` in batches of 1 to 60 (``limit``: a batch stopped where the
    chunk passes it, the writer's chunk then closed by a flush and the rest given again).
    Returns how many batches stopped short so."""
    rnd = random.Random(seed)
    pending: list = []
    short = [0]

    def put() -> None:
        while pending:
            k = rnd.randint(1, 60)
            batch, pending[:] = pending[:k], pending[k:]
            while batch:
                ids, lt, data, pt, seq = ([c[i] for c in batch] for i in (1, 2, 3, 4, 5))
                took = w.add_messages(ids, lt, pt, data, seq[0], limit=limit)
                assert took == len(batch) or w.size > limit
                if limit is not None and w.size > limit:
                    w.flush()
                short[0] += took < len(batch)
                batch = batch[took:]
    for c in calls:
        if c[0] == "message" and (not pending or c[5] == pending[-1][5] + 1):
            pending.append(c)
            continue
        put()
        if c[0] == "message":
            pending.append(c)
        else:
            _run(w, [c], finish=False)
    put()
    w.finish()
    return short[0]


def _flushing_at(limit: int, calls: list) -> list:
    """``calls`` with a flush after each message that takes the chunk past ``limit`` bytes, as
    the recorder's per-message path closes its chunks (:meth:`ChunkedWriter.size` looked at
    after each ``add_message``), for the package's writer."""
    w, out = ChunkedWriter(io.BytesIO(), chunk_size=None, compression=""), []
    for c in calls:
        _run(w, [c], finish=False)
        out.append(c)
        if c[0] == "message" and w.size > limit:
            w.flush()
            out.append(("flush",))
    return out


@pytest.mark.parametrize("compression", ["lz4", ""])
@pytest.mark.parametrize("chunk_size", [4096, 1 << 20])
def test_a_batch_of_messages_gives_the_mcap_packages_bytes(compression, chunk_size):
    """``add_messages`` of batches of messages (the lockstep child's way) gives the bytes of
    the package's writer given each of them in turn: chunks closed past ``chunk_size`` inside
    a batch, schemas, channels, metadata and flushes between batches."""
    calls = _script(7)
    ours, theirs = io.BytesIO(), io.BytesIO()
    _run_batched(ChunkedWriter(ours, chunk_size=chunk_size, compression=compression), calls, seed=3)
    _run(Writer(theirs, chunk_size=chunk_size,
                compression=CompressionType.LZ4 if compression else CompressionType.NONE), calls)
    assert ours.getvalue() == theirs.getvalue()


def test_a_batch_stopped_past_its_limit_gives_the_bytes_of_a_flush_after_that_message():
    """A batch given a ``limit`` (the recorder's own chunk bound, ``CHUNK_BYTES``) stops after
    the message that takes the chunk past it: closing the chunk there gives the bytes of the
    package's writer flushed after that same message."""
    calls = [c for c in _script(5) if c[0] != "flush"]
    ours, theirs = io.BytesIO(), io.BytesIO()
    short = _run_batched(ChunkedWriter(ours, chunk_size=None, compression="lz4"), calls, seed=4, limit=6000)
    _run(Writer(theirs, chunk_size=1 << 30, compression=CompressionType.LZ4), _flushing_at(6000, calls))
    assert ours.getvalue() == theirs.getvalue()
    assert short > 5   # batches stopped inside, not only at their ends


@pytest.mark.parametrize("compression", ["lz4", ""])
@pytest.mark.parametrize("chunk_size", [4096, 1 << 20])
def test_the_recorders_writer_gives_the_mcap_packages_bytes(compression, chunk_size):
    calls = _script(7)
    ours, theirs = io.BytesIO(), io.BytesIO()
    _run(ChunkedWriter(ours, chunk_size=chunk_size, compression=compression), calls)
    _run(Writer(theirs, chunk_size=chunk_size,
                compression=CompressionType.LZ4 if compression else CompressionType.NONE), calls)
    assert len(ours.getvalue()) > 40_000
    assert ours.getvalue() == theirs.getvalue()


def test_the_mcap_reader_reads_every_message_back_crcs_checked():
    calls = _script(11)
    buf = io.BytesIO()
    _run(ChunkedWriter(buf, chunk_size=4096, compression="lz4"), calls)
    buf.seek(0)
    reader = make_reader(buf, validate_crcs=True)
    got = [(ch.topic, m.log_time, m.publish_time, m.sequence, m.data)
           for _, ch, m in reader.iter_messages(log_time_order=False)]
    want = [({1: "/a", 2: "/b"}[c[1]], c[2], c[4], c[5], c[3]) for c in calls if c[0] == "message"]
    assert got == want
    summary = reader.get_summary()
    assert summary.statistics.message_count == 400
    assert summary.statistics.chunk_count > 10
    assert [m.name for m in reader.iter_metadata()] == ["header77", "header250"]


def test_a_chunk_compression_other_than_lz4_or_none_is_refused():
    with pytest.raises(ValueError, match="zstd"):
        ChunkedWriter(io.BytesIO(), compression="zstd")


def test_an_uncompressed_channels_messages_go_in_chunks_of_their_own_and_read_back_in_order(tmp_path):
    """A channel marked uncompressed (the recorder's sonar image), each of its messages put in a
    chunk of its own: those stored as they are, the others in LZ4 chunks; the mcap package's reader
    (CRCs checked) and the recorder's own reader read every message back in the file's order."""
    import json
    from core.recording.reader import read_recording
    path = tmp_path / "split.mcap"
    with open(path, "wb") as fh:
        w = ChunkedWriter(fh, chunk_size=None, compression="lz4")
        w.start(library="test")
        w.register_schema("s", "jsonschema", b"{}")
        a = w.register_channel("/a", "json", 1)
        img = w.register_channel("/img", "json", 1)
        w.uncompressed(img)
        want = []
        for i in range(30):
            topic, cid = ("/img", img) if i % 7 == 3 else ("/a", a)
            data = json.dumps({"i": i, "pad": "x" * (5000 if cid == img else 10)}).encode()
            if cid == img:
                w.flush()   # in a chunk of its own, as the recorder writes an image
            w.add_message(cid, 1000 + i, data, 1000 + i, i)
            if cid == img:
                w.flush()
            want.append((topic, i, data))
            if i == 20:
                w.flush()
        w.finish()
    with open(path, "rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        got = [(ch.topic, m.sequence, m.data) for _, ch, m in reader.iter_messages(log_time_order=False)]
        chunks = reader.get_summary().chunk_indexes
    assert got == want
    assert [c.compression for c in chunks].count("") == 4 and {c.compression for c in chunks} == {"", "lz4"}
    assert all(c.uncompressed_size > 5000 for c in chunks if c.compression == "")
    rec = read_recording(path)
    assert [(m.topic, m.data["i"]) for m in rec.messages] == [(t, i) for t, i, _ in want]
