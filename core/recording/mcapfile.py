"""The MCAP file a recorder writes: the ``mcap`` package's layout, each record packed at once.

:class:`ChunkedWriter` writes what ``mcap.writer.Writer`` (mcap 1.6, chunked, every index, the
summary with its offsets and CRC) writes for the same calls, byte for byte
(tests/test_recording_mcapfile.py compares the two), for a fraction of its work a message:
the package builds a ``Message`` dataclass, updates its statistics and its chunk's index, and
writes the record through five stream calls (each a ``struct.pack``) and two seeks: 2 of the
lockstep recorder's child's 10 ms per simulated second (29 000 messages in a 120 s run; 37 %
of it under cProfile).
Here a message is one ``struct.pack`` of its record's header and its data kept as it is: a
chunk is a list of byte strings, joined once when it is closed (for LZ4 and its CRC) or, with
no compression, written as they are (a frame's 130 kB of base64 never copied again). The
statistics and the message indexes are taken per chunk, when it is closed, from the chunk's
messages' channels, log times and offsets kept in three flat lists. :meth:`ChunkedWriter.add_messages`
takes a batch of messages in one pass (their headers packed by one ``map``, their offsets one
``accumulate``): the lockstep recorder's child writes a ring read's ticks and polls so.

The records (the MCAP specification, https://mcap.dev/spec): a record is its opcode (1 byte),
its length (uint64 LE) and its fields; a string is a uint32 length and UTF-8; a map a uint32
byte length and its entries. The file is the magic, a Header, then Schema and Channel records
(inside the chunk in progress), Chunks each followed by their channels' MessageIndex records,
Metadata records as they come (before the chunk in progress), a DataEnd, the summary
(Schemas, Channels, Statistics, ChunkIndexes, MetadataIndexes, each group's SummaryOffset),
the Footer and the magic again.
"""
from __future__ import annotations

import struct
import sys
import zlib
from array import array
from bisect import bisect_right
from collections import Counter
from itertools import accumulate, repeat
from typing import Any, BinaryIO

MAGIC = b"\x89MCAP0\r\n"

# opcodes
HEADER, FOOTER, SCHEMA, CHANNEL, MESSAGE, CHUNK, MESSAGE_INDEX, CHUNK_INDEX = 1, 2, 3, 4, 5, 6, 7, 8
ATTACHMENT_INDEX, STATISTICS, METADATA, METADATA_INDEX, SUMMARY_OFFSET, DATA_END = 10, 11, 12, 13, 14, 15

_OP_LEN = struct.Struct("<BQ")
#: a Message record's head: opcode, record length, channel id, sequence, log time, publish time
_MESSAGE = struct.Struct("<BQHIQQ")
_MESSAGE_HEAD = _MESSAGE.size - 9    # the fields before the data: 22 bytes
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
#: Chunk: start and end time, uncompressed size, uncompressed CRC (then compression, records)
_CHUNK = struct.Struct("<QQQI")
#: Statistics: messages, schemas, channels, attachments, metadata, chunks, start, end
_STATISTICS = struct.Struct("<QHIIIIQQ")
_SUMMARY_OFFSET = struct.Struct("<BQQ")
_CHANNEL_COUNT = struct.Struct("<HQ")
#: a MessageIndex record's head (opcode, length, channel id, its entries' byte length) and a
#: ChunkIndex's offset of one (channel id, offset)
_INDEX_HEAD = struct.Struct("<BQHI")
_CHANNEL_AT = struct.Struct("<HQ")
_BIG_ENDIAN = sys.byteorder != "little"


def _string(s: str) -> bytes:
    b = s.encode()
    return _U32.pack(len(b)) + b


def _map(d: dict) -> bytes:
    body = b"".join(_string(k) + _string(v) for k, v in d.items())
    return _U32.pack(len(body)) + body


def _record(op: int, body: bytes) -> bytes:
    return _OP_LEN.pack(op, len(body)) + body


class ChunkedWriter:
    """An MCAP writer (module docstring): the calls of ``mcap.writer.Writer`` the recorder
    makes, the same bytes.

    Parameters
    ----------
    stream : binary file
        Where the file goes (written from its start: offsets count from the first byte
        written here).
    chunk_size : int or None
        A chunk is closed once its records pass this many bytes (and at :meth:`flush`; None:
        at :meth:`flush` only, the caller watching :attr:`size`).
    compression : str
        The chunks' compression: ``"lz4"`` (LZ4 frame) or ``""`` (none).
    """

    def __init__(self, stream: BinaryIO, chunk_size: int | None = 1 << 20, compression: str = "lz4") -> None:
        if compression not in ("lz4", ""):
            raise ValueError(f"MCAP chunk compression {compression!r}: lz4 or none ('')")
        if compression == "lz4":
            import lz4.frame
            self._compress: Any = lz4.frame.compress
        self._out = stream
        self.chunk_size = float("inf") if chunk_size is None else int(chunk_size)
        self.compression = compression
        self._pos = 0                      # bytes written to the stream so far
        self._data: list = []              # the records not in a chunk, waiting to be written
        self._parts: list = []             # the chunk in progress: its records' bytes
        self._size = 0                     # ... their length
        # the chunk's messages, in order: channel id, log time, offset in the chunk
        self._cids: list[int] = []
        self._times: list[int] = []
        self._offs: list[int] = []
        self._schemas: list[bytes] = []    # the Schema and Channel records (the summary repeats them)
        self._channels: list[bytes] = []
        self._counts: dict[int, int] = {}  # messages a channel
        self._messages = self._chunks = self._metadata = 0
        self._start = self._end = 0
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._alone: set[int] = set()      # channels whose messages go in uncompressed chunks of their own

    # ------------------------------------------------------------------ the records
    def start(self, profile: str = "", library: str = "") -> None:
        """The magic and the Header."""
        self._data.append(MAGIC)
        self._data.append(_record(HEADER, _string(profile) + _string(library)))
        self._write_data()

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """A Schema (in the chunk in progress); its id."""
        sid = len(self._schemas) + 1
        rec = _record(SCHEMA, _U16.pack(sid) + _string(name) + _string(encoding) + _U32.pack(len(data)) + data)
        self._schemas.append(rec)
        self._chunk_record(rec)
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict | None = None) -> int:
        """A Channel (in the chunk in progress); its id."""
        cid = len(self._channels) + 1
        rec = _record(CHANNEL, _U16.pack(cid) + _U16.pack(schema_id) + _string(topic)
                      + _string(message_encoding) + _map(metadata or {}))
        self._channels.append(rec)
        self._chunk_record(rec)
        return cid

    def uncompressed(self, channel_id: int) -> None:
        """A chunk holding messages of channel ``channel_id`` only (and of other channels
        marked so) stored uncompressed: for data that compression does not shrink (a sonar
        image's base64 or PNG), which it would only cost the time of and copy. The caller puts
        such a message in a chunk of its own by a :meth:`flush` before and after it."""
        self._alone.add(channel_id)

    @property
    def size(self) -> int:
        """Bytes of records in the chunk in progress."""
        return self._size

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        """A Message in the chunk in progress (the chunk closed once past ``chunk_size``)."""
        n = len(data)
        size = self._size
        self._cids.append(channel_id)
        self._times.append(log_time)
        self._offs.append(size)
        parts = self._parts
        parts.append(_MESSAGE.pack(MESSAGE, _MESSAGE_HEAD + n, channel_id, sequence, log_time, publish_time))
        parts.append(data)
        self._size = size = size + _MESSAGE.size + n
        if size > self.chunk_size:
            self._close_chunk()

    def add_messages(self, channel_ids: list, log_times: list, publish_times: list, datas: list,
                     sequence: int, limit: float | None = None) -> int:
        """Messages in the chunk in progress, as :meth:`add_message` of each in turn (the
        ``k``-th with sequence number ``sequence + k``; the chunk closed after any that takes
        it past ``chunk_size``), in one pass: the records' headers by one ``map`` of their
        ``struct``, the offsets by one ``accumulate`` of their lengths.

        Parameters
        ----------
        channel_ids, log_times, publish_times, datas : list, (n,)
            Each message's channel, times (ns) and data.
        sequence : int
            The first message's sequence number.
        limit : float or None
            Stop after the message that takes the chunk in progress past ``limit`` bytes,
            leaving the chunk open (the caller closes it).

        Returns
        -------
        int
            How many of the messages were added (all, or up to the one past ``limit``).
        """
        n, at = len(datas), 0
        while at < n:
            size = self._size
            ids, lt, pt, ds = ((channel_ids, log_times, publish_times, datas) if at == 0 else
                               (channel_ids[at:], log_times[at:], publish_times[at:], datas[at:]))
            lens = list(map(len, ds))
            # the chunk's size after each message: its record 31 bytes of header and the data
            ends = list(accumulate([k + _MESSAGE.size for k in lens], initial=size))
            stop = self.chunk_size if limit is None else min(self.chunk_size, limit)
            k = len(ds)
            if ends[-1] > stop:   # the first message past the bound is the last taken
                k = bisect_right(ends, stop, 1)
                if k < len(ds):
                    ids, lt, pt, ds, lens = ids[:k], lt[:k], pt[:k], ds[:k], lens[:k]
            heads = list(map(_MESSAGE.pack, repeat(MESSAGE, k), [_MESSAGE_HEAD + x for x in lens], ids,
                             range(sequence + at, sequence + at + k), lt, pt))
            records = [None] * (2 * k)
            records[0::2] = heads
            records[1::2] = ds
            self._parts += records
            self._cids += ids
            self._times += lt
            self._offs += ends[:k]
            self._size = size = ends[k]
            at += k
            if size > self.chunk_size:
                self._close_chunk()
            if limit is not None and size > limit:
                return at
        return at

    def add_metadata(self, name: str, data: dict) -> None:
        """A Metadata record, written now (before the chunk in progress), and its index."""
        self._write_data()
        rec = _record(METADATA, _string(name) + _map(data))
        self._metadata_indexes.append(_record(METADATA_INDEX, _U64.pack(self._pos) + _U64.pack(len(rec))
                                              + _string(name)))
        self._metadata += 1
        self._data.append(rec)
        self._write_data()

    def flush(self) -> None:
        """The chunk in progress closed (if it has a message), everything written, the stream
        flushed (not fsynced)."""
        self._close_chunk()
        self._write_data()
        self._out.flush()

    def finish(self) -> None:
        """The last chunk, the DataEnd, the summary and the Footer (the stream left open)."""
        self._close_chunk()
        self._data.append(_record(DATA_END, _U32.pack(0)))
        self._write_data()
        summary_start = self._pos
        groups: list = []
        at = summary_start

        def group(op: int, records: list) -> None:
            nonlocal at
            n = sum(map(len, records))
            groups.append((op, at, n, records))
            at += n
        group(SCHEMA, self._schemas)
        group(CHANNEL, self._channels)
        counts = b"".join(_CHANNEL_COUNT.pack(c, k) for c, k in self._counts.items())
        group(STATISTICS, [_record(STATISTICS, _STATISTICS.pack(
            self._messages, len(self._schemas), len(self._channels), 0, self._metadata, self._chunks,
            self._start, self._end) + _U32.pack(len(counts)) + counts)])
        group(CHUNK_INDEX, self._chunk_indexes)
        group(ATTACHMENT_INDEX, [])
        group(METADATA_INDEX, self._metadata_indexes)
        offsets_start = at
        summary = [r for g in groups for r in g[3]]
        summary += [_record(SUMMARY_OFFSET, _SUMMARY_OFFSET.pack(op, start, n)) for op, start, n, _ in groups]
        crc = 0
        for r in summary:
            crc = zlib.crc32(r, crc)
        head = _OP_LEN.pack(FOOTER, 20) + _U64.pack(summary_start) + _U64.pack(offsets_start)
        crc = zlib.crc32(head, crc)
        self._data.extend(summary)
        self._data.append(head + _U32.pack(crc))
        self._data.append(MAGIC)
        self._write_data()

    # ------------------------------------------------------------------ inside
    def _chunk_record(self, rec: bytes) -> None:
        self._parts.append(rec)
        self._size += len(rec)
        if self._size > self.chunk_size:
            self._close_chunk()

    def _write_data(self) -> None:
        """The records waiting (outside any chunk) written to the stream."""
        data = self._data
        if data:
            self._data = []
            self._out.writelines(data)
            self._pos += sum(map(len, data))

    def _close_chunk(self) -> None:
        """The chunk in progress, if it holds a message: its Chunk record, its MessageIndex
        records (a channel's in the order of its first message in the chunk, its entries in
        the messages' order, as the package writes them), its ChunkIndex kept for the summary;
        the statistics taken."""
        cids, times, offs = self._cids, self._times, self._offs
        if not cids:
            return
        parts, size = self._parts, self._size
        t0, t1 = min(times), max(times)
        order = dict.fromkeys(cids)   # the channels in the order of their first message
        compression = "" if self._alone and self._alone.issuperset(order) else self.compression
        if compression:
            raw = b"".join(parts)
            crc = zlib.crc32(raw)
            records = [self._compress(raw)]
        else:
            crc = 0
            for p in parts:
                crc = zlib.crc32(p, crc)
            records = parts
        stored = sum(map(len, records))
        comp = _string(compression)
        body = _CHUNK.pack(t0, t1, size, crc) + comp + _U64.pack(stored)
        self._write_data()
        chunk_at = self._pos
        chunk_len = 9 + len(body) + stored
        self._data.append(_OP_LEN.pack(CHUNK, len(body) + stored) + body)
        self._data.extend(records)
        index_at = chunk_at + chunk_len
        offsets = []
        counts = self._counts
        at = index_at
        if len(order) > 1:   # the messages grouped by channel, in that order (a stable sort)
            rank = {c: i for i, c in enumerate(order)}
            by = sorted(range(len(cids)), key=list(map(rank.__getitem__, cids)).__getitem__)
            times, offs = list(map(times.__getitem__, by)), list(map(offs.__getitem__, by))
        # every entry (log time, offset) of the chunk as uint64 LE, grouped so: each channel's
        # MessageIndex a slice of them
        entries = [0] * (2 * len(cids))
        entries[0::2] = times
        entries[1::2] = offs
        packed = array("Q", entries)
        if _BIG_ENDIAN:   # pragma: no cover - the records are little-endian
            packed.byteswap()
        packed = packed.tobytes()
        per = Counter(cids)
        first = 0
        for cid in order:
            n = 16 * per[cid]
            rec = _INDEX_HEAD.pack(MESSAGE_INDEX, 6 + n, cid, n) + packed[first:first + n]
            first += n
            offsets.append(_CHANNEL_AT.pack(cid, at))
            at += len(rec)
            self._data.append(rec)
            counts[cid] = counts.get(cid, 0) + n // 16
        index_len = at - index_at
        self._write_data()
        offs_rec = b"".join(offsets)
        self._chunk_indexes.append(_record(CHUNK_INDEX, _U64.pack(t0) + _U64.pack(t1) + _U64.pack(chunk_at)
                                           + _U64.pack(chunk_len) + _U32.pack(len(offs_rec)) + offs_rec
                                           + _U64.pack(index_len) + comp + _U64.pack(stored)
                                           + _U64.pack(size)))
        if self._chunks == 0:
            self._start, self._end = t0, t1
        else:
            self._start, self._end = min(self._start, t0), max(self._end, t1)
        self._chunks += 1
        self._messages += len(cids)
        self._parts, self._size, self._cids, self._times, self._offs = [], 0, [], [], []
