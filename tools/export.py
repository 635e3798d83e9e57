"""``sonarservo export``: a trial recording's JSON-lines view, and old JSON-lines dumps as MCAP.

    sonarservo export TRIAL.mcap --jsonl OUT.jsonl|-   (the view for those who grep: :func:`mcap_to_jsonl`)
    sonarservo export OLD.jsonl OUT.mcap                (a dump older versions wrote: :func:`export_recording`)

A recording is MCAP (``--record X.mcap``, :mod:`core.recording.writer`) and opens in Foxglove
as it is: given one without ``--jsonl``, export says so and gives the command for its
JSON-lines view. Nothing writes JSON-lines dumps now; one written by an older version
(:mod:`tools.jsonl` reads it) still exports to MCAP with the live writer's topics, schemas
(:mod:`core.recording.schemas`) and messages (:mod:`core.recording.build`):

``/sonarservo/tick``        every control tick: the record's fields (mode, samples, estimate,
                            tau, errors), SI, degrees only in ``_deg`` names
``/sonarservo/fix``         every wall fix: the record's fields plus ``psi_deg``, and the
                            first-return points when the recording has them
``/sonarservo/mode``, ``/sonarservo/alert``, ``/sonarservo/command``
                            ``foxglove.Log`` (Foxglove's Log panel)
``/sonarservo/wall_points`` ``foxglove.SceneUpdate`` (3D panel): each fix's first returns
                            and fitted line, in frame ``sonar``
``/sonarservo/tf``          ``foxglove.FrameTransform``, once: ``sonar`` in ``sonar_flu``

A record of another kind goes to ``/sonarservo/<kind>`` as it is. ``header`` and ``summary``
become MCAP metadata records (values as JSON text, strings as they are). A message's log (and
publish) time is its record's core time ``t`` in ns.

A dump damaged by a full disk or a power cut still exports: a line that holds no
record is skipped with a warning naming its line and byte offset, and a dump cut
mid-line is exported up to its last whole record, with a warning saying where it stopped
(:mod:`tools.jsonl`); only a dump with no record at all fails.

The MCAP container, chunking, compression and index are the ``mcap`` package's (Foxglove's
writer). The output is written to a temporary file beside OUT and renamed at the end, so a
failed export leaves no OUT behind.
"""
from __future__ import annotations

import heapq
import json
import os
import re
import secrets
import sys
from pathlib import Path
from typing import IO, Callable, Iterator

from core.recording import build as B
from core.recording.schemas import (FIX_SCHEMA, FRAME_TRANSFORM_SCHEMA, LOG_SCHEMA, PREFIX,
                                    SCENE_UPDATE_SCHEMA, TICK_SCHEMA, generic_schema)
from tools.jsonl import Damage, RecordingError, iter_records

# Records reach the recording nearly in time order (a fix is written at its capture time,
# a few hundred ms after the ticks that follow it); they are put back in order within this
# window, so the file's log times increase. A record later than that is still exported.
REORDER_NS = 10_000_000_000
#: Damaged-line warnings printed by ``sonarservo export`` before only a count is (a cut end
#: is always printed).
MAX_WARNINGS_SHOWN = 20


class ExportError(ValueError):
    """Bad input or output: the message names the file (and line)."""


# ----------------------------------------------------------------------------------------------
# reading
def read_records(path: str | Path, on_damage: Callable[[Damage], None] | None = None) -> Iterator[tuple[int, dict]]:
    """(line number, record) for every record (:func:`tools.jsonl.iter_records`: damaged
    lines are skipped and a recording cut mid-line is read up to its last whole record, each
    reported to ``on_damage``); :class:`ExportError` for a file that cannot be read."""
    try:
        yield from iter_records(path, on_damage)
    except RecordingError as exc:
        raise ExportError(str(exc)) from None


# ----------------------------------------------------------------------------------------------
# writing
class _Out:
    """The MCAP writer with its schemas and channels registered on first use."""

    TOPICS = {  # kind -> (topic, schema)
        "tick": ("tick", TICK_SCHEMA), "fix": ("fix", FIX_SCHEMA), "wall_points": ("wall_points", SCENE_UPDATE_SCHEMA),
        "mode": ("mode", LOG_SCHEMA), "alert": ("alert", LOG_SCHEMA), "command": ("command", LOG_SCHEMA),
        "tf": ("tf", FRAME_TRANSFORM_SCHEMA),
    }

    def __init__(self, fh: IO[bytes]) -> None:
        from mcap.writer import CompressionType, Writer
        self.w = Writer(fh, compression=CompressionType.ZSTD)
        self.w.start(profile="", library="sonarservo export")
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        self.seq: dict[str, int] = {}
        self.counts: dict[str, int] = {}

    def _channel(self, topic: str, schema: dict) -> int:
        if topic not in self.channels:
            name = schema["title"]
            if name not in self.schemas:
                self.schemas[name] = self.w.register_schema(
                    name=name, encoding="jsonschema", data=json.dumps(schema).encode())
            self.channels[topic] = self.w.register_channel(
                topic=topic, message_encoding="json", schema_id=self.schemas[name])
        return self.channels[topic]

    def message(self, kind: str, ns: int, msg: dict) -> None:
        if kind in self.TOPICS:
            sub, schema = self.TOPICS[kind]
        else:
            sub, schema = re.sub(r"[^A-Za-z0-9_]", "_", kind), generic_schema(kind)
        topic = f"{PREFIX}/{sub}"
        cid = self._channel(topic, schema)
        seq = self.seq.get(topic, 0)
        self.seq[topic] = seq + 1
        self.counts[topic] = seq + 1
        self.w.add_message(channel_id=cid, log_time=ns, publish_time=ns, sequence=seq,
                           data=json.dumps(msg, separators=(",", ":"), allow_nan=False).encode())

    def record(self, n: int, rec: dict, ns: int, source: str) -> None:
        kind = rec["kind"]
        if kind in ("header", "summary"):
            self.w.add_metadata(name=kind, data=B.metadata(rec))
        elif kind == "tick":
            self.message("tick", ns, {k: v for k, v in rec.items() if k != "kind"})
        elif kind == "fix":
            self.message("fix", ns, B.fix_message(rec))
            self.message("wall_points", ns, B.wall_scene(rec, ns))
        elif kind == "mode":
            self.message("mode", ns, B.mode_log(rec, ns, source, n))
        elif kind == "alert":
            self.message("alert", ns, B.alert_log(rec, ns, source, n))
        elif kind == "command":
            self.message("command", ns, B.command_log(rec, ns, source, n))
        else:
            self.message(kind, ns, {k: v for k, v in rec.items() if k != "kind"})


def _ns(t: float) -> int:
    return int(round(t * 1e9))


def export_recording(recording: str | Path, out: str | Path, source: str | None = None,
                     on_damage: Callable[[Damage], None] | None = None) -> dict[str, int]:
    """Write the recording as MCAP to ``out`` (atomically: a temporary file beside it, renamed
    when complete). ``source`` is the name the Log messages give as their ``file`` (default:
    the recording's). Damaged lines are skipped and a recording cut mid-line is exported up
    to its last whole record, each reported to ``on_damage`` (:mod:`tools.jsonl`). Returns
    the message count per topic; :class:`ExportError` for an unreadable recording, one with no
    record at all, or an unwritable ``out``."""
    src, dst = Path(recording), Path(out)
    if dst.exists() and src.exists() and os.path.samefile(src, dst):
        raise ExportError(f"{dst}: is the recording itself")
    if dst.is_dir():
        raise ExportError(f"{dst}: is a directory")
    source = str(recording) if source is None else source
    damaged: list[Damage] = []

    def note(d: Damage) -> None:
        damaged.append(d)
        if on_damage is not None:
            on_damage(d)
    records = read_records(src, note)
    first = next(records, None)                # an unreadable input fails before any output
    if first is None:
        raise ExportError(f"{src}: no records" + (f" ({len(damaged)} damaged lines, the first: {damaged[0]})"
                                                  if damaged else ""))
    parent = dst.parent if str(dst.parent) else Path(".")
    tmp = str(parent / f".{dst.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    except OSError as exc:
        raise ExportError(f"{dst}: cannot write: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "wb") as fh:
            w = _Out(fh)
            heap: list[tuple[int, int, int, dict]] = []
            latest = -1
            i = 0

            def chain() -> Iterator[tuple[int, dict]]:
                yield first
                yield from records

            for n, rec in chain():
                ns = _ns(float(rec["t"]))
                if i == 0:
                    w.message("tf", ns, B.view_transform(ns))
                heapq.heappush(heap, (ns, i, n, rec))
                i += 1
                latest = max(latest, ns)
                while heap and heap[0][0] <= latest - REORDER_NS:
                    ns0, _, n0, r0 = heapq.heappop(heap)
                    w.record(n0, r0, ns0, source)
            while heap:
                ns0, _, n0, r0 = heapq.heappop(heap)
                w.record(n0, r0, ns0, source)
            w.w.finish()
        os.replace(tmp, dst)
    except OSError as exc:
        _remove(tmp)
        raise ExportError(f"{dst}: cannot write: {exc.strerror or exc}") from None
    except BaseException:
        _remove(tmp)
        raise
    return dict(w.counts)


def is_mcap(path: str | Path) -> bool:
    """Whether ``path`` begins, or ends, as an MCAP file does (a finished one whose first bytes
    are damaged still ends in the magic); False for one that cannot be read."""
    from core.recording.reader import MCAP_MAGIC
    try:
        with open(path, "rb") as fh:
            if fh.read(len(MCAP_MAGIC)) == MCAP_MAGIC:
                return True
            size = os.fstat(fh.fileno()).st_size
            if size < 2 * len(MCAP_MAGIC):
                return False
            fh.seek(size - len(MCAP_MAGIC))
            return fh.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    except OSError:
        return False


def mcap_to_jsonl(recording: str | Path, out: str | Path | IO[str],
                  on_damage: Callable[[str], None] | None = None) -> int:
    """Write an MCAP trial recording (``--record X.mcap``) as JSON lines, one message a line in
    file order, ``{"topic", "schema", "log_time", "sequence", "data"}`` (``data`` the message as
    recorded, log time in ns), then one ``{"metadata", "data"}`` line per metadata record: the
    view for those who grep. ``out`` a path (written atomically) or an open text stream. A
    damaged recording is read past (:func:`core.recording.reader.iter_recording`), each damage
    reported to ``on_damage`` (one line). Returns the messages written.

    Raises
    ------
    ExportError
        An unreadable recording (named, with what is wrong), an unwritable ``out``.
    """
    from core.recording.reader import Recording, RecordingReadError, iter_recording, json_default
    rec = Recording(str(recording))

    def write(fh: IO[str]) -> int:
        n = 0
        for m in iter_recording(recording, rec):
            # (a CDR image's pixels, bytes, as the base64 its JSON message held: json_default)
            fh.write(json.dumps({"topic": m.topic, "schema": m.schema, "log_time": m.log_time,
                                 "sequence": m.sequence, "data": m.data}, separators=(",", ":"),
                                default=json_default) + "\n")
            n += 1
        for name, data in rec.metadata.items():
            fh.write(json.dumps({"metadata": name, "data": data}, separators=(",", ":")) + "\n")
        return n
    try:
        if not isinstance(out, (str, Path)):
            n = write(out)
        else:
            dst = Path(out)
            if dst.is_dir():
                raise ExportError(f"{dst}: is a directory")
            if dst.exists() and os.path.samefile(recording, dst):
                raise ExportError(f"{dst}: is the recording itself")
            tmp = str((dst.parent if str(dst.parent) else Path(".")) /
                      f".{dst.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
            try:
                with open(tmp, "x", encoding="utf-8") as fh:
                    n = write(fh)
                os.replace(tmp, dst)
            except OSError as exc:
                _remove(tmp)
                raise ExportError(f"{dst}: cannot write: {exc.strerror or exc}") from None
            except BaseException:
                _remove(tmp)
                raise
    except RecordingReadError as exc:
        raise ExportError(str(exc)) from None
    for d in rec.damage + ([rec.cut] if rec.cut else []):
        if on_damage is not None:
            on_damage(d)
    return n


def _remove(path: str) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def main(argv: list[str] | None = None) -> int:
    from core.validate import OptionParser
    ap = OptionParser(
        prog="sonarservo export",
        description="With --jsonl: an MCAP trial recording (--record X.mcap, which opens in Foxglove as "
                    "it is) as JSON lines, one message a line, for those who grep. Without: a JSON-lines "
                    "dump an older version wrote (--record X.jsonl before recordings were MCAP only) as an "
                    "MCAP file that opens in Foxglove: ticks, fixes, mode changes, alerts and commands "
                    "(Log panel) and each fix's points and fitted line (3D panel).")
    ap.add_argument("recording", help="an MCAP recording (with --jsonl), or an old JSON-lines dump")
    ap.add_argument("out", nargs="?", help="MCAP file to write (replaced only when the export succeeds)")
    ap.add_argument("--jsonl", metavar="PATH|-",
                    help="write the MCAP recording as JSON lines, one message a line ('-' = stdout)")
    try:
        args = ap.parse_args(argv)
    except SystemExit as e:  # argparse already printed the usage error
        return int(e.code or 0)

    def fail(text: str) -> int:
        print(f"sonarservo export: {text}", file=sys.stderr)
        return 2
    mcap_in = is_mcap(args.recording)
    if mcap_in and args.jsonl is None:
        return fail(f"{args.recording}: an MCAP trial recording already (it opens in Foxglove as it is); "
                    f"export writes an old JSON-lines dump as MCAP. Its JSON-lines view: sonarservo export "
                    f"{args.recording} --jsonl OUT.jsonl")
    if args.jsonl is not None:
        if args.out is not None:
            return fail(f"--jsonl {args.jsonl}: writes the JSON lines; give no OUT ({args.out!r}) with it")
        if not mcap_in and os.path.isfile(args.recording):
            return fail(f"--jsonl: {args.recording}: not an MCAP recording (its first bytes are not the "
                        "MCAP magic); --jsonl reads a trial recording (--record X.mcap)")
        n_warn = 0

        def warn_line(d: str) -> None:
            nonlocal n_warn
            n_warn += 1
            if n_warn <= MAX_WARNINGS_SHOWN:
                print(f"sonarservo export: {args.recording}: warning: {d}", file=sys.stderr)
        try:
            n = mcap_to_jsonl(args.recording, sys.stdout if args.jsonl == "-" else args.jsonl, warn_line)
        except ExportError as exc:
            return fail(str(exc))
        except BrokenPipeError:   # `... --jsonl - | head`: the reader has what it wanted
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 0
        if n_warn > MAX_WARNINGS_SHOWN:
            print(f"sonarservo export: {args.recording}: {n_warn} damaged parts in all", file=sys.stderr)
        if args.jsonl != "-":
            print(f"{args.jsonl}: {n} messages")
        return 0
    if args.out is None:
        return fail(f"{args.recording}: give the MCAP file to write: sonarservo export {args.recording} OUT.mcap")
    shown = 0

    def warn(d: Damage) -> None:
        nonlocal shown
        shown += 1
        if shown <= MAX_WARNINGS_SHOWN or d.cut:
            print(f"sonarservo export: {args.recording}: warning: {d}", file=sys.stderr)
    try:
        counts = export_recording(args.recording, args.out, on_damage=warn)
    except ExportError as exc:
        return fail(str(exc))
    if shown > MAX_WARNINGS_SHOWN:
        print(f"sonarservo export: {args.recording}: {shown} damaged lines in all", file=sys.stderr)
    total = sum(counts.values())
    print(f"{args.out}: {total} messages ("
          + ", ".join(f"{t.removeprefix(PREFIX + '/')} {c}" for t, c in sorted(counts.items())) + ")")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
