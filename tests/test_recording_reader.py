"""The recording reader's own parsing of a chunk's records and of the message indexes gives
what the ``mcap`` package's reader gives, and leaves anything malformed to the package."""
from __future__ import annotations

import io
import struct
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from core.recording.reader import message_value, read_recording

DATA = Path(__file__).parent / "data"
BASE = DATA / "recording_flip_base.mcap"


def _rewritten(src: Path, compression: CompressionType, crcs: bool) -> bytes:
    """``src`` written again by mcap's own writer, 16 kB chunks (many chunks and indexes)."""
    buf = io.BytesIO()
    with open(src, "rb") as fh:
        w = Writer(buf, chunk_size=16 << 10, compression=compression, enable_crcs=crcs)
        w.start()
        schemas, channels = {}, {}
        for schema, channel, msg in make_reader(fh).iter_messages(log_time_order=False):
            if schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                          schemas[schema.id])
            w.add_message(channels[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        w.finish()
    return buf.getvalue()


def _mcaps_messages(path: Path, topics=None) -> list:
    with open(path, "rb") as fh:
        return [(c.topic, m.log_time, m.sequence, message_value(sch.name, c.message_encoding, m.data))
                for sch, c, m in make_reader(fh).iter_messages(log_time_order=False)
                if topics is None or c.topic in topics]


def test_every_message_reads_as_mcaps_own_reader_reads_it_lz4_or_uncompressed(tmp_path):
    """The project writer's LZ4 file, and the same messages in 16 kB chunks uncompressed and
    without CRCs: the reader's messages (all topics, and the replay's) are mcap's reader's, in
    file order, topic, log time, sequence and value."""
    from tools.replay import REPLAY_TOPICS
    plain = tmp_path / "plain.mcap"
    plain.write_bytes(_rewritten(BASE, CompressionType.NONE, crcs=False))
    for path in (BASE, plain):
        for topics in (None, REPLAY_TOPICS):
            rec = read_recording(path, topics)
            assert rec.finished and rec.cut is None and rec.damage == []
            got = [(m.topic, m.log_time, m.sequence, m.data) for m in rec.messages]
            assert got == _mcaps_messages(path, topics)
            assert len(got) == (978 if topics is None else 961)


def _records(raw: bytes, start: int, end: int):
    at = start
    while at + 9 <= end:
        op, n = struct.unpack_from("<BQ", raw, at)
        yield at, op, n
        at += 9 + n


def test_a_message_record_running_past_its_chunk_swallows_the_rest_of_it_as_before(tmp_path):
    """In an uncompressed chunk with no CRC, the second Message record's length made to run
    past the chunk's end: read by the ``mcap`` package's own parsing, as before, that message
    holds the rest of the chunk, is not JSON and is named and skipped (the chunk's first
    message read); every other chunk's messages read as mcap's reader reads them."""
    raw = bytearray(_rewritten(BASE, CompressionType.NONE, crcs=False))
    chunks = [(at, n) for at, op, n in _records(raw, 8, len(raw) - 8) if op == 0x06]
    at, n = chunks[1]
    # the chunk record: 3 x u64 times and size, u32 crc, a u32-prefixed compression string, u64 length
    comp_len = struct.unpack_from("<I", raw, at + 9 + 28)[0]
    body = at + 9 + 32 + comp_len + 8
    body_len = struct.unpack_from("<Q", raw, body - 8)[0]
    inner = [(a, op, m) for a, op, m in _records(raw, body, body + body_len) if op == 0x05]
    assert len(inner) >= 2
    lost = {struct.unpack_from("<I", raw, a + 9 + 2)[0] for a, _, _ in inner[1:]}   # their sequences
    struct.pack_into("<Q", raw, inner[1][0] + 1, body_len)     # past the chunk's end
    path = tmp_path / "bad.mcap"
    path.write_bytes(bytes(raw))
    rec = read_recording(path)
    assert len(rec.damage) == 1 and "chunk 2 at byte" in rec.damage[0]
    assert "message (log time" in rec.damage[0] and "is not JSON" in rec.damage[0]
    got = [(m.topic, m.log_time, m.sequence, m.data) for m in rec.messages]
    assert got == [m for m in _mcaps_messages(BASE) if m[2] not in lost]
    assert len(got) == 978 - len(lost)
