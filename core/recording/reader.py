"""Reading a trial recording: every message in file order, an unfinished file included.

A finished recording has a summary and footer; one whose core was killed has neither and may
end inside a chunk. :func:`read_recording` reads either with the ``mcap`` package's stream
reader (:class:`mcap.stream_reader.StreamReader`, no seeking, no summary needed): every
complete record is read, and a file that ends early is read up to its last complete chunk
and says so (``Recording.cut``).
"""
from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator


class RecordingReadError(ValueError):
    """A file that is not an MCAP recording at all, or one cut short before its first
    complete record (named)."""


#: the first bytes of every MCAP file
MCAP_MAGIC = b"\x89MCAP0\r\n"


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
    for a complete file, else why the reading stopped early."""

    path: str
    messages: list[Message] = field(default_factory=list)
    metadata: dict[str, dict] = field(default_factory=dict)
    cut: str | None = None
    finished: bool = False

    def topic(self, topic: str) -> list[Message]:
        return [m for m in self.messages if m.topic == topic]


def iter_recording(path: str | Path, rec: Recording | None = None) -> Iterator[Message]:
    """The messages of ``path`` in file order (``rec`` collects metadata and the cut)."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Footer, Message as McapMessage, Metadata, Schema
    from mcap.stream_reader import StreamReader
    rec = rec if rec is not None else Recording(str(path))
    try:
        fh = open(path, "rb")
    except OSError as exc:
        raise RecordingReadError(f"{path}: cannot read: {exc.strerror or exc}") from None
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    n = 0
    with fh:
        try:
            for r in StreamReader(fh, record_size_limit=1 << 30).records:
                if isinstance(r, McapMessage):
                    topic, schema = channels[r.channel_id]
                    n += 1
                    yield Message(topic, schema, r.log_time, r.sequence, json.loads(r.data))
                elif isinstance(r, Schema):
                    schemas[r.id] = r.name
                elif isinstance(r, Channel):
                    channels[r.id] = (r.topic, schemas.get(r.schema_id, ""))
                elif isinstance(r, Metadata):
                    rec.metadata[r.name] = dict(r.metadata)
                elif isinstance(r, Footer):
                    rec.finished = True
        except (McapError, EOFError, struct.error, ValueError, RuntimeError) as exc:
            if n == 0 and not channels:
                why = f"{type(exc).__name__}: {exc}"
                fh.seek(0)
                if fh.read(len(MCAP_MAGIC)) == MCAP_MAGIC:  # begun, then cut (a killed core)
                    raise RecordingReadError(f"{path}: an MCAP file cut short before its first complete "
                                             f"chunk: nothing to replay ({why})") from None
                raise RecordingReadError(f"{path}: not an MCAP recording ({why})") from None
            rec.cut = f"the file ends early ({type(exc).__name__}): read up to its last complete chunk, {n} messages"


def read_recording(path: str | Path) -> Recording:
    """The whole recording (:func:`iter_recording`)."""
    rec = Recording(str(path))
    rec.messages = list(iter_recording(path, rec))
    return rec
