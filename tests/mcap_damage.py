"""Damaging a real MCAP recording the way a disk or a copy does: one bit flipped in the file.

The project's writer compresses its chunks with LZ4, whose literals are the uncompressed bytes
as they are; a sonar image is base64 text of its pixels (of a PNG in older recordings), nearly
all literals. So a bit flipped in the file inside such a literal is one character changed in
one image's base64 text: the chunk's CRC no longer matches, and neither does the image's own
(the pixels' CRC in the frame's axes, or the PNG's). (Import as ``from mcap_damage
import ...``: pytest puts ``tests/`` on ``sys.path``.)
"""
from __future__ import annotations

import base64
import json
from dataclasses import dataclass
from pathlib import Path

B64 = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/"


@dataclass(frozen=True)
class ChunkAt:
    index: int        # 1-based, in file order
    offset: int       # byte offset of the chunk record (its opcode) in the file
    data_offset: int  # byte offset of the chunk's compressed data in the file
    chunk: object     # mcap.records.Chunk


def chunks(path: str | Path) -> list[ChunkAt]:
    """Every chunk of ``path`` with where it is in the file."""
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader
    out = []
    with open(path, "rb") as fh:
        start = 8
        for r in StreamReader(fh, emit_chunks=True).records:
            end = fh.tell()
            if isinstance(r, Chunk):
                out.append(ChunkAt(len(out) + 1, start, end - len(r.data), r))
            start = end
    return out


def _messages(chunk) -> list:
    from mcap.records import Message
    from mcap.stream_reader import breakup_chunk
    return [r for r in breakup_chunk(chunk) if isinstance(r, Message)]


def _channels(path: str | Path) -> dict[int, str]:
    from mcap.records import Channel
    from mcap.stream_reader import StreamReader
    with open(path, "rb") as fh:
        return {r.id: r.topic for r in StreamReader(fh).records if isinstance(r, Channel)}


def flip_image_bit(src: str | Path, dst: str | Path, nth: int = 0) -> dict:
    """Copy ``src`` to ``dst`` with one bit flipped in the file inside the ``nth`` sonar image's
    pixels (half way; a PNG's in its IDAT data), where the compressed chunk holds it as a
    literal; the character stays a base64 character, so the text still decodes and the image is
    what is damaged. Returns the flip: ``offset`` (file byte), ``chunk`` (1-based), ``image_ns``
    (the image message's log time) and ``frame_t`` (the core time of the frame it belongs to, s)."""
    from core.recording import schemas as S
    raw = bytearray(Path(src).read_bytes())
    topics = _channels(src)
    seen = 0
    in_chunks = [(c, _messages(c.chunk)) for c in chunks(src)]
    for ci, (c, msgs) in enumerate(in_chunks):
        for i, m in enumerate(msgs):
            if topics.get(m.channel_id) != S.IMAGE_TOPIC:
                continue
            if seen < nth:
                seen += 1
                continue
            text = bytes(m.data)
            if text[:4] == b"\x00\x01\x00\x00":   # a sensor_msgs/msg/Image (CDR, format 3): its pixels as they are
                axes = _axes_after(in_chunks, ci, msgs, i, topics)
                pix_at = 56 + (len(text) - 56) // 2   # (the pixels after its 56 bytes of head)
                window = text[pix_at - 8:pix_at + 8]
                at = bytes(c.chunk.data).find(window)
                if at < 0 or bytes(c.chunk.data).find(window, at + 1) >= 0:
                    raise AssertionError("that image's pixels are not found once in its chunk")
                offset = c.data_offset + at + 8
                raw[offset] ^= 0x01
                Path(dst).write_bytes(bytes(raw))
                return {"offset": offset, "chunk": c.index, "image_ns": m.log_time, "frame_t": axes["t"]}
            b64_at = text.index(b'"data"')
            b64_at = text.index(b'"', b64_at + 6) + 1
            b64 = text[b64_at:text.index(b'"', b64_at)]
            data = base64.b64decode(b64)
            if json.loads(text).get("format") == "png":
                idat = data.index(b"IDAT")
                n_idat = int.from_bytes(data[idat - 4:idat], "big")
                first, end = idat + 4 + n_idat // 2, idat + 4 + n_idat - 12
            else:   # raw pixels
                first, end = len(data) // 2, len(data) - 12
            # the frame's axes: the sonar message after it (in the next chunk where the image
            # has a chunk of its own, as the recorder writes it)
            axes = _axes_after(in_chunks, ci, msgs, i, topics)
            for k in range(first, end):
                pos = 4 * (k // 3) + 1             # a base64 character inside this byte's quantum
                ch = b64[pos]
                flipped = ch ^ 0x01
                if flipped not in B64:
                    continue
                window = b64[pos - 8:pos + 8]
                at = bytes(c.chunk.data).find(window)
                if at < 0 or bytes(c.chunk.data).find(window, at + 1) >= 0:
                    continue                       # not a literal there, or not a unique one
                offset = c.data_offset + at + 8
                assert raw[offset] == ch
                raw[offset] = flipped
                Path(dst).write_bytes(bytes(raw))
                return {"offset": offset, "chunk": c.index, "image_ns": m.log_time, "frame_t": axes["t"]}
            raise AssertionError("no literal of that image found in its chunk")
    raise AssertionError(f"{src}: fewer than {nth + 1} sonar images")


def _axes_after(in_chunks: list, ci: int, msgs: list, i: int, topics: dict) -> dict:
    """The axes of the image ``msgs[i]`` of chunk ``ci``: the sonar message after it (in the next
    chunk where the image has a chunk of its own, as the recorder writes it)."""
    from core.recording import schemas as S
    after = msgs[i + 1:] + [n for _, later in in_chunks[ci + 1:] for n in later]
    return next(json.loads(bytes(n.data)) for n in after if topics.get(n.channel_id) == S.SONAR_TOPIC)


def flip_bit(src: str | Path, dst: str | Path, offset: int, bit: int = 0) -> None:
    """Copy ``src`` to ``dst`` with bit ``bit`` of byte ``offset`` flipped."""
    raw = bytearray(Path(src).read_bytes())
    raw[offset] ^= 1 << bit
    Path(dst).write_bytes(bytes(raw))


def rechunked(src: str | Path, dst: str | Path, chunk_size: int = 256 << 10) -> Path:
    """``src``'s schemas, channels and messages written again with mcap's own writer in
    chunks of ``chunk_size`` bytes (LZ4, as the project's writer): the writer closes its
    chunks by the wall clock as well as by size, so how many a short lockstep run gets depends
    on the machine's speed; a test that needs several chunks takes them from here."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer
    dst = Path(dst)
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        w = Writer(fout, chunk_size=chunk_size, compression=CompressionType.LZ4)
        w.start(profile="", library="tests/mcap_damage.py")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in make_reader(fin).iter_messages(log_time_order=False):
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                          schemas.get(channel.schema_id, 0), channel.metadata)
            w.add_message(channels[channel.id], message.log_time, message.data, message.publish_time,
                          message.sequence)
        w.finish()
    return dst
