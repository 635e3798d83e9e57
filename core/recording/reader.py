"""Reading a trial recording: every message in file order, an unfinished or damaged file included.

A finished recording has a summary and footer; one whose core was killed has neither and may
end inside a chunk. :func:`read_recording` reads either with the ``mcap`` package's stream
reader (:class:`mcap.stream_reader.StreamReader`, no seeking, no summary needed): every
complete record is read, and a file that ends early is read up to its last complete chunk
and says so (``Recording.cut``).

Damage (a bit flipped on a disk or in a copy) is told from a cut: a file that still ends in
the MCAP magic was finished, so a record that cannot be read there is damaged, not cut. Each
chunk's CRC is checked: a chunk whose CRC does not match is read as it is and said so
(``Recording.damage``, naming the chunk and its byte offset), so that one damaged sonar image
costs one frame (the reader of the frame names it) and not the file; a chunk that cannot be
decompressed or parsed is skipped and said so, and reading goes on with the next one. In a
finished file the chunks read are checked against the summary's chunk index, so a chunk whose
opcode byte is damaged is read from the index and named, never skipped unsaid. A
message that is not JSON is skipped and said so; one on a channel whose Channel record was
lost with its chunk is attributed from the file's summary where it has one.
"""
from __future__ import annotations

import contextlib
import gc
import io
import json
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Container, Iterator


class RecordingReadError(ValueError):
    """A file that is not an MCAP recording at all, one cut short before its first complete
    record, or one damaged before it (named, with what is wrong where)."""


#: a message's JSON (UTF-8, as MCAP's JSON encoding is) to its value: one decoder for all
#: (``json.loads`` of bytes looks for a UTF-16 or -32 encoding first, every message)
_decode_whole = json.JSONDecoder().decode
_scan_once = json.JSONDecoder().scan_once


def _decode(text: str):
    """A message's JSON (``json.JSONDecoder().decode``): compact JSON, as every writer of a
    recording writes it, by the decoder's scanner alone (the two whitespace matches and two
    frames of ``decode`` skipped); anything else (whitespace, extra data, bad JSON) by
    ``decode`` itself, its value or its error."""
    try:
        value, end = _scan_once(text, 0)
    except (StopIteration, ValueError):
        return _decode_whole(text)
    if end != len(text):
        return _decode_whole(text)
    return value


def _cdr_decoder(schema: str) -> Any:
    """The decoder of a CDR channel's messages (:mod:`core.recording.cdr`) by its schema's name;
    for a schema with none, one that says so for each message (skipped, named)."""
    from core.recording import cdr
    dec = cdr.DECODERS.get(schema)
    if dec is not None:
        return dec

    def unknown(data: bytes) -> dict:
        raise cdr.CdrError(f"no decoder for the schema {schema!r}")
    return unknown


def json_default(value: Any) -> str:
    """``json.dumps``' ``default`` for a message's value as this reader gives it: the one
    value that is not JSON, a CDR image's pixels (bytes, since format 3), as the base64 text
    its JSON message (format 2) held (``sonarservo export --jsonl``)."""
    if isinstance(value, (bytes, bytearray, memoryview)):
        import base64
        return base64.b64encode(value).decode("ascii")
    raise TypeError(f"Object of type {type(value).__name__} is not JSON serializable")


def message_value(schema: str, message_encoding: str, data: bytes) -> dict:
    """One message's value as :func:`iter_recording` gives it: a CDR message's (the tick, the
    poll, the DVL, gyro, attitude and depth samples since format 2) the JSON message's dict
    (:mod:`core.recording.cdr`, by its schema's name), any other's its JSON.

    Raises
    ------
    ValueError
        A message that does not read as its encoding (``core.recording.cdr.CdrError``, or not JSON).
    """
    if message_encoding == "cdr":
        return _cdr_decoder(schema)(bytes(data))
    return _decode(bytes(data).decode())


_HEAD = struct.Struct("<BQ")        # a record's opcode and length
_MESSAGE = struct.Struct("<HIQQ")   # a Message record's channel id, sequence, log and publish times
_INDEX_HEAD = struct.Struct("<HI")  # a MessageIndex record's channel id and records' length
#: the first (and, in a finished file, last) bytes of every MCAP file
MCAP_MAGIC = b"\x89MCAP0\r\n"
#: errors the ``mcap`` package raises on bytes it cannot read
#: the opcodes of MCAP's records
_OPCODES = frozenset(range(0x01, 0x10))
_READ_ERRORS: tuple = (EOFError, struct.error, ValueError, RuntimeError, KeyError, IndexError, OverflowError,
                MemoryError)


@dataclass(frozen=True, slots=True)
class Message:
    """One message: its topic, schema name, log time (ns), sequence and decoded JSON."""

    topic: str
    schema: str
    log_time: int
    sequence: int
    data: dict


@dataclass
class Recording:
    """A recording read whole: ``messages`` in file order, ``metadata`` by name, ``cut`` None
    for a file read to its end, else why the reading stopped early; ``damage`` one line per
    damaged part read past (a chunk whose CRC does not match, a chunk or message skipped)."""

    path: str
    messages: list[Message] = field(default_factory=list)
    metadata: dict[str, dict] = field(default_factory=dict)
    cut: str | None = None
    finished: bool = False
    damage: list[str] = field(default_factory=list)

    def topic(self, topic: str) -> list[Message]:
        return [m for m in self.messages if m.topic == topic]


def _crc_text(exc: Exception) -> str:
    return f"CRC mismatch (stored {exc.expected:#010x}, computed {exc.actual:#010x})"


def _why(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"{type(exc).__name__}: {text[:120]}" if text else type(exc).__name__


def _record_head(fh, at: int) -> tuple[int | None, int | None]:
    """The opcode and length the record at byte ``at`` claims (None where the file ends)."""
    fh.seek(at)
    head = fh.read(9)
    return (head[0] if head else None), (struct.unpack("<Q", head[1:9])[0] if len(head) == 9 else None)


def _record_name(opcode: int) -> str:
    from mcap.records import Opcode
    names = {int(o): o.name.lower().replace("_", " ") for o in Opcode}
    if opcode not in names:
        return f"an unknown record (opcode {opcode:#04x})"
    return f"{'an' if names[opcode][0] in 'aeiou' else 'a'} {names[opcode]} record"


def _stopped(fh, at: int, size: int, ends_in_magic: bool, exc: BaseException) -> tuple[bool, str]:
    """Why reading stopped at the record at byte ``at``: (damaged, the words). A record that
    runs past the end of a file that does not end in the magic is a cut (a killed core); any
    other record that cannot be read is damage (there, or in the length of a record before)."""
    opcode, length = _record_head(fh, at)
    if opcode is None:
        return (ends_in_magic, f"the file ends at byte {at} without its footer" +
                (" though it ends in the MCAP magic" if ends_in_magic else ""))
    name = _record_name(opcode)
    past_end = length is None or at + 9 + length > size
    if past_end and not ends_in_magic:
        return False, f"the file ends early, inside {name} at byte {at} ({_why(exc)})"
    if past_end:
        return True, (f"damaged at byte {at}: {name} there claims {length} bytes, past the end of the "
                      f"{size}-byte file, which was finished (it ends in the MCAP magic)")
    return True, f"damaged at byte {at}: {name} there does not read ({_why(exc)})"


def _summary(path: str | Path):
    """The file's summary (``mcap.reader``), or None: none, or itself damaged."""
    try:
        from mcap.reader import make_reader
        with open(path, "rb") as fs:
            return make_reader(fs).get_summary()
    except Exception:  # noqa: BLE001 - a damaged summary is no help
        return None


def message_count(path: str | Path) -> int | None:
    """How many messages ``path`` holds, from its summary's statistics (None: no summary, as
    in an unfinished or damaged file: count them by reading)."""
    summary = _summary(path)
    stats = getattr(summary, "statistics", None)
    return int(stats.message_count) if stats is not None else None


def _chunk_records(chunk, skip: Container[int] | None) -> list:
    """``mcap.stream_reader.breakup_chunk(chunk, validate_crc=True)``: the chunk decompressed
    and its CRC checked by the ``mcap`` package, its records parsed here, a Message record in
    one ``struct`` call (the package reads each field through a stream: half of a replay's
    reading) and given as the tuple ``(channel id, sequence, log time, data)`` (the package's
    ``Message`` built for nothing: its publish time is not read), one whose channel is in
    ``skip`` left unread. Anything but well-formed
    records (a length past the chunk's end, a Channel or Schema record that does not fill its
    length, a Message shorter than its header) is left to ``breakup_chunk`` itself, its records
    or its error, as before."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel, Schema
    from mcap.stream_reader import breakup_chunk, get_chunk_data_stream
    stream, end = get_chunk_data_stream(chunk, validate_crc=True)
    data = stream.read(end) if end else b""
    out: list = []
    pos = 0
    head, message = _HEAD.unpack_from, _MESSAGE.unpack_from
    while pos < end:
        if end - pos < 9:
            return breakup_chunk(chunk, validate_crc=True)
        op, length = head(data, pos)
        body = pos + 9
        pos = body + length
        if pos > end:
            return breakup_chunk(chunk, validate_crc=True)
        if op == 0x05:   # Message
            if length < 22:
                return breakup_chunk(chunk, validate_crc=True)
            cid, seq, log_time, _ = message(data, body)
            if skip is None or cid not in skip:
                out.append((cid, seq, log_time, data[body + 22:pos]))
        elif op == 0x04 or op == 0x03:   # Channel, Schema
            ds = ReadDataStream(io.BytesIO(data[body:pos]))
            try:
                r = (Channel if op == 0x04 else Schema).read(ds)
            except Exception:  # noqa: BLE001 - not well formed: the package's own reading says what
                return breakup_chunk(chunk, validate_crc=True)
            if ds.count != length:
                return breakup_chunk(chunk, validate_crc=True)
            out.append(r)
        # any other record in a chunk: skipped, as the package skips it
    return out


def _stream_records(fh, size: int, skip_magic: bool):
    """The records of the file ``fh`` (``StreamReader(..., emit_chunks=True).records``), a
    MessageIndex record whose entries fill its length read in one piece (the package reads
    each 16-byte entry through two stream reads: 35 000 of them in a 2-minute recording)."""
    from mcap.records import MessageIndex, Opcode
    from mcap.stream_reader import StreamReader

    class Reader(StreamReader):
        def _read_record(self, opcode: int, length: int):
            if opcode == Opcode.MESSAGE_INDEX and length >= 6:
                at = fh.tell()
                peek = os.pread(fh.fileno(), 6, at)
                if len(peek) == 6:
                    cid, n = _INDEX_HEAD.unpack(peek)
                    if n % 16 == 0 and n <= length - 6 and at + 6 + n <= size:
                        body = self._stream.read(6 + n)
                        return MessageIndex(cid, list(struct.iter_unpack("<QQ", body[6:])))
            return super()._read_record(opcode, length)
    # no record is longer than the file: a damaged length is refused before anything is allocated
    return Reader(fh, skip_magic=skip_magic, emit_chunks=True, record_size_limit=max(size, 1)).records


def iter_recording(path: str | Path, rec: Recording | None = None,
                   topics: Container[str] | None = None) -> Iterator[Message]:
    """The messages of ``path`` in file order (``rec`` collects metadata, the cut and the
    damage read past); ``topics``: only the messages on these are decoded and yielded (None:
    all), the others skipped unread (the replay has no use for the fixes' scenes, half the
    JSON of a recording), so damage inside one of them is not looked for.

    A finished file damaged between chunks (a record's length, say) is read on from the next
    chunk its summary indexes, so one damaged record costs that record's chunk only; damaged
    after the last chunk it indexes (a message index, the data end), it is damage with the file
    read whole (``finished``), not a cut. The chunks read are checked against the summary's chunk
    index: a chunk whose opcode is damaged (read by the stream reader as another record, or
    skipped as an unknown one) is read from its indexed bytes in its place and named, and one
    missed anyway is read from the index after the rest and named.

    Raises
    ------
    RecordingReadError
        The file cannot be opened, is not MCAP, or holds nothing readable before it ends or
        is damaged (the message names the file, and the byte and what is wrong there).
    """
    from mcap.data_stream import ReadDataStream
    from mcap.exceptions import McapError
    from mcap.records import Channel, Chunk, DataEnd, Footer, Message as McapMessage, Metadata, Opcode, Schema
    from mcap.stream_reader import CRCValidationError, breakup_chunk
    errors = _READ_ERRORS + (McapError,)
    rec = rec if rec is not None else Recording(str(path))
    try:
        fh = open(path, "rb")
    except OSError as exc:
        raise RecordingReadError(f"{path}: cannot read: {exc.strerror or exc}") from None
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    cdr_of: dict[int, Any] = {}       # a CDR channel's decoder (the others' messages are JSON)
    summary: list = []                # [the summary, or None], once looked for
    lost_channel = [0]                # messages on a channel never seen
    data_end = [False]                # the data section read to its end (DataEnd)
    n = 0
    chunks_read: set[int] = set()     # byte offsets of the chunks read
    with fh:
        size = os.fstat(fh.fileno()).st_size
        if size >= 2 * len(MCAP_MAGIC):
            fh.seek(size - len(MCAP_MAGIC))
            ends_in_magic = fh.read(len(MCAP_MAGIC)) == MCAP_MAGIC
        else:
            ends_in_magic = False
        fh.seek(0)

        def the_summary():
            if not summary:
                summary.append(_summary(path) if ends_in_magic else None)
            return summary[0]

        indexed: dict = {}   # {chunk start offset: (1-based number, ChunkIndex)}, once looked for

        def chunk_index() -> dict:
            """The chunks the summary indexes, by their byte offset (empty: no usable summary)."""
            if not indexed:
                s = the_summary()
                ordered = sorted(s.chunk_indexes if s is not None else (), key=lambda c: c.chunk_start_offset)
                indexed.update({c.chunk_start_offset: (i, c) for i, c in enumerate(ordered, 1)})
                indexed.setdefault(None, None)   # looked for (None is never an offset)
            return indexed

        unwanted: set[int] = set()   # channels known, on a topic not asked for

        def known(cid: int, ch: tuple[str, str], encoding: str = "json") -> tuple[str, str]:
            channels[cid] = ch
            if encoding == "cdr":
                cdr_of[cid] = _cdr_decoder(ch[1])
            else:
                cdr_of.pop(cid, None)
            if topics is not None and ch[0] not in topics:
                unwanted.add(cid)
            else:   # (a damaged Channel record may name an id again)
                unwanted.discard(cid)
            return ch

        def channel(cid: int) -> tuple[str, str] | None:
            if cid in channels:
                return channels[cid]
            s = the_summary()
            if s is not None and cid in s.channels:
                c = s.channels[cid]
                return known(cid, (c.topic, s.schemas[c.schema_id].name if c.schema_id in s.schemas else ""),
                             c.message_encoding)
            return None

        def handle(r, where: str) -> Message | None:
            if r.__class__ is tuple or isinstance(r, McapMessage):   # a Message record
                cid, seq, log_time, raw = r if r.__class__ is tuple else \
                    (r.channel_id, r.sequence, r.log_time, r.data)
                ch = channels.get(cid) or channel(cid)
                if ch is None:
                    lost_channel[0] += 1
                    return None
                if topics is not None and ch[0] not in topics:
                    return None
                dec = cdr_of.get(cid) if cdr_of else None
                if dec is not None:   # a high-rate channel's CDR: the JSON message's dict
                    try:
                        data = dec(raw)
                    except (ValueError, struct.error) as exc:
                        rec.damage.append(f"{where}: a {ch[0]} message (log time {log_time} ns) does not "
                                          f"read as CDR of {ch[1]} ({exc}): skipped")
                        return None
                    return Message(ch[0], ch[1], log_time, seq, data)
                try:
                    data = _decode(raw.decode())
                except ValueError as exc:
                    rec.damage.append(f"{where}: a {ch[0]} message (log time {log_time} ns) is not "
                                      f"JSON ({_why(exc)}): skipped")
                    return None
                return Message(ch[0], ch[1], log_time, seq, data)
            if isinstance(r, Schema):
                schemas[r.id] = r.name
            elif isinstance(r, Channel):
                known(r.id, (r.topic, schemas.get(r.schema_id, "")), r.message_encoding)
            elif isinstance(r, Metadata):
                rec.metadata[r.name] = dict(r.metadata)
            elif isinstance(r, Footer):
                rec.finished = True
            elif isinstance(r, DataEnd):
                data_end[0] = True
            return None

        def chunk_records(r, where: str) -> list:
            try:
                return _chunk_records(r, None if topics is None else unwanted)
            except CRCValidationError as exc:
                try:
                    inner = breakup_chunk(r)
                except errors as exc2:
                    rec.damage.append(f"{where}: {_crc_text(exc)}, and it does not parse "
                                      f"({_why(exc2)}): its records skipped")
                    return []
                rec.damage.append(f"{where}: {_crc_text(exc)}: its {len(inner)} records read as they are")
                return inner
            except errors as exc:
                rec.damage.append(f"{where}: cannot be decompressed or parsed ({_why(exc)}): its "
                                  "records skipped")
                return []

        def indexed_chunk(c, where: str) -> list:
            """The records of the chunk the summary indexes as ``c``, read from its indexed bytes
            (only those: a damaged length inside reads short and allocates nothing), whatever its
            opcode byte says (a damaged opcode is named)."""
            try:
                ds = ReadDataStream(io.BytesIO(os.pread(fh.fileno(), min(c.chunk_length, size),
                                                        c.chunk_start_offset)))
                op, _ = ds.read1(), ds.read8()
                chunk = Chunk.read(ds)
            except errors as exc:
                rec.damage.append(f"{where} (from the summary): does not read ({_why(exc)}): skipped")
                return []
            if op != Opcode.CHUNK:
                rec.damage.append(f"{where}: its opcode is damaged (it reads {op:#04x}, {_record_name(op)}, "
                                  f"not a chunk record's {int(Opcode.CHUNK):#04x}): read as the chunk the summary "
                                  "indexes there")
            return chunk_records(chunk, where)

        def read_indexed(c, where: str) -> Iterator[Message]:
            chunks_read.add(c.chunk_start_offset)
            for ir in indexed_chunk(c, where):
                m = handle(ir, where)
                if m is not None:
                    yield m

        head = fh.read(len(MCAP_MAGIC))
        fh.seek(0)
        skip = ends_in_magic and len(head) == len(MCAP_MAGIC) and \
            0 < sum(a != b for a, b in zip(head, MCAP_MAGIC)) <= 2
        if head != MCAP_MAGIC and not skip:
            raise RecordingReadError(f"{path}: not an MCAP recording (its first bytes, {head[:8]!r}, are "
                                     "not the MCAP magic)")
        if skip:   # a finished file whose first bytes are damaged: read on past them
            rec.damage.append(f"byte 0: the opening MCAP magic is damaged ({head!r})")
            fh.seek(len(MCAP_MAGIC))
        records = _stream_records(fh, size, skip)
        at = len(MCAP_MAGIC)
        resume: list = []     # the chunks to read from the summary's index after a damaged record
        while True:
            while True:   # records of an unknown opcode, which the stream reader skips unsaid
                head = os.pread(fh.fileno(), 9, at)
                if len(head) < 9 or head[0] in _OPCODES:
                    break
                length = struct.unpack("<Q", head[1:9])[0]
                if at + 9 + length > size:
                    break
                if ends_in_magic and at in chunk_index() and at not in chunks_read:   # a chunk's opcode
                    i, c = indexed[at]
                    for m in read_indexed(c, f"chunk {i} at byte {at}"):
                        n += 1
                        yield m
                else:
                    rec.damage.append(f"byte {at}: {_record_name(head[0])} of {length} bytes: skipped "
                                      "(a damaged opcode, or a newer writer's record)")
                at += 9 + length
            try:
                r = next(records)
            except StopIteration:
                break
            except errors as exc:
                if rec.finished:   # the footer read: only the closing magic is wrong
                    rec.damage.append(f"byte {at}: the closing MCAP magic is damaged")
                    break
                damaged, why = _stopped(fh, at, size, ends_in_magic, exc)
                if data_end[0]:    # every message read: only the summary (an index) is damaged
                    rec.damage.append(f"the summary, {why}: every message was read before it")
                    break
                index = chunk_index() if damaged else {}
                rest = [ic for o, ic in sorted((o, ic) for o, ic in index.items() if o is not None)
                        if o > max(chunks_read, default=0) and o not in chunks_read]
                if damaged and rest:   # read on after the loop (not inside this handler)
                    rec.damage.append(f"{why}: read on from the chunks the summary indexes, from byte "
                                      f"{rest[0][1].chunk_start_offset}")
                    resume = rest
                    break
                if damaged and len(index) > 1:   # no indexed chunk after it: the file was read whole
                    missed = sum(o is not None and o not in chunks_read for o in index)
                    rec.damage.append(f"{why}: " + ("every chunk the summary indexes was read before it"
                                                    if not missed else "no chunk the summary indexes follows it"))
                    rec.finished = True
                    break
                if n == 0 and not channels:
                    if damaged:
                        raise RecordingReadError(f"{path}: a damaged MCAP file, {why}; nothing readable "
                                                 f"before it" + "".join(f"; {d}" for d in rec.damage[:3])
                                                 ) from None
                    raise RecordingReadError(f"{path}: an MCAP file cut short before its first complete "
                                             f"chunk: nothing to replay ({why})") from None
                rec.cut = (f"{why}: read up to there, {n} messages" if damaged else
                           f"{why}: read up to its last complete chunk, {n} messages")
                break
            end = fh.tell()
            if not isinstance(r, Chunk) and ends_in_magic and not data_end[0] and at not in chunks_read \
                    and at in chunk_index():   # a chunk whose opcode reads as another record's
                i, c = indexed[at]
                for m in read_indexed(c, f"chunk {i} at byte {at}"):
                    n += 1
                    yield m
            elif isinstance(r, Chunk):
                where = f"chunk {len(chunks_read) + 1} at byte {at}"
                chunks_read.add(at)
                for ir in chunk_records(r, where):
                    m = handle(ir, where)
                    if m is not None:
                        n += 1
                        yield m
            else:
                m = handle(r, f"byte {at}")
                if m is not None:
                    n += 1
                    yield m
            at = end
        for i, c in resume:
            for m in read_indexed(c, f"chunk {i} at byte {c.chunk_start_offset}"):
                n += 1
                yield m
        if resume:
            rec.finished = True
        # a finished file: every chunk its summary indexes read (one missed, its opcode damaged into
        # a record the stream reader reads or skips as another, is read from its index, after the rest;
        # one past a chunk whose opcode reads as a footer, when the opening magic is damaged too)
        missed = [ic for o, ic in sorted((o, ic) for o, ic in (chunk_index().items() if ends_in_magic else ())
                                         if o is not None) if o not in chunks_read]
        for i, c in missed:
            where = f"chunk {i} at byte {c.chunk_start_offset}"
            rec.damage.append(f"{where}: not read in the file's order (a damaged record before it, or its "
                              "own damaged opcode, hid it): read from the summary's chunk index, after the rest")
            for m in read_indexed(c, where):
                n += 1
                yield m
        if lost_channel[0]:
            rec.damage.append(f"{lost_channel[0]} messages on channels whose Channel record was lost "
                              "with a damaged chunk: skipped")


@contextlib.contextmanager
def gc_paused() -> Iterator[None]:
    """Python's cyclic garbage collector paused (as it was after): while a recording's tens of
    thousands of messages are built, each of its full collections walks every one built so far
    (a third of the CPU of reading a 2-minute recording). A message's JSON holds no cycles,
    so nothing is left uncollected: reference counting frees it."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def read_recording(path: str | Path, topics: Container[str] | None = None) -> Recording:
    """The whole recording (:func:`iter_recording`; ``topics``: only these), read with the
    garbage collector paused (:func:`gc_paused`)."""
    rec = Recording(str(path))
    with gc_paused():
        rec.messages = list(iter_recording(path, rec, topics))
    return rec
