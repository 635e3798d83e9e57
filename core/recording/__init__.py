"""Trial recordings: MCAP written live by the core, read back, replayed open loop.

* :class:`EngineRecorder` (:mod:`core.recording.base`) -- what the engine records to, the one
  interface; :func:`open_recorder`
* :mod:`core.recording.schemas` -- the topics and their JSON schemas (Foxglove's where one fits)
* :mod:`core.recording.build` -- the Foxglove messages built from the engine's records
* :mod:`core.recording.codec` -- samples and configuration to and from JSON, exactly
* :mod:`core.recording.writer` -- :class:`~core.recording.writer.McapRecorder`: a bounded queue
  to a writer thread, chunks flushed every 0.5 s (crash-safe), the link tap
* :mod:`core.recording.process` -- :class:`~core.recording.process.ProcessRecorder`: the
  lossless recorder of a lockstep run, the same writer in a child process (the loop pickles)
* :mod:`core.recording.reader` -- every message in file order, an unfinished file included
* :mod:`core.recording.recover` -- ``sonarservo recover``: an unfinished file (a killed core's)
  finished, summary and footer; the marker that tells a recording being written. In the core
  because the core finishes its own unfinished recording at start (:mod:`core.server`) and the
  writer locks its marker while it writes.

What runs after a trial (replay, the player, identify, export, imports) is :mod:`tools`.

docs/RECORDINGS.md describes what a recording holds and how to open and replay it.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["EngineRecorder", "check_record_path", "open_recorder"]


def __getattr__(name: str) -> Any:
    """``EngineRecorder``, imported at its first use (:mod:`core.recording.base` imports numpy
    and the messages: ``sonarservo run --record`` forks its recorder's child from
    :mod:`core.recording.fork` before this process has imported either)."""
    if name == "EngineRecorder":
        from core.recording.base import EngineRecorder
        return EngineRecorder
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def open_recorder(path: str | Path, lossless: bool = False, frame_every: Any = None,
                  option: str = "--record") -> Any:
    """The MCAP trial recorder (:class:`core.recording.writer.McapRecorder`) for ``path``.
    ``lossless``: it waits for room rather than drop a frame (lockstep runs: no deadline), and
    is written by a child process (:class:`core.recording.process.ProcessRecorder`: the same
    file; the loop writes each tick's numbers into memory the child reads).
    ``frame_every``: keep every Nth sonar frame (``--record-frames``; 1 = all, the default,
    0 = none; :func:`core.validate.frame_every`).

    A recording is MCAP only: a path not ending in ``.mcap`` is refused with the command that
    does what was meant (:func:`check_record_path`), rather than an MCAP file under a name that
    says JSON lines.

    Raises
    ------
    ValueError
        A non-MCAP name, a bad ``frame_every``; a file that cannot be opened.
    """
    check_record_path(path, option)
    if frame_every is not None:
        from core.validate import frame_every as check
        frame_every = check("--record-frames", frame_every)
    every = 1 if frame_every is None else frame_every
    if lossless:   # no deadline, no idle time: written by a process of its own, off the loop's GIL
        from core.recording.process import ProcessRecorder
        return ProcessRecorder(path, frame_every=every)
    from core.recording.writer import McapRecorder
    return McapRecorder(path, frame_every=every)


def check_record_path(path: str | Path, option: str = "--record") -> Path:
    """``path`` if it names an MCAP file (``.mcap``, any case); else ValueError with the command
    that does what was meant: ``--record trial.jsonl: recordings are MCAP: --record trial.mcap;
    for JSON lines: sonarservo export trial.mcap --jsonl trial.jsonl``."""
    text = str(path)
    if text.lower().endswith(".mcap") and Path(text).name.lower() != ".mcap":
        return Path(text)
    if text == "-":
        raise ValueError(f"{option} -: recordings are MCAP files, not a stream: {option} trial.mcap; "
                         "for JSON lines on stdout: sonarservo export trial.mcap --jsonl -")
    p = Path(text)
    stem = p.with_suffix("") if p.suffix else p
    mcap = stem.with_name(stem.name + ".mcap") if stem.name else Path("trial.mcap")
    view = f" --jsonl {text}" if p.suffix.lower() in (".jsonl", ".json", ".ndjson", ".log") else " --jsonl OUT.jsonl"
    raise ValueError(f"{option} {text}: recordings are MCAP: {option} {mcap}; for JSON lines: "
                     f"sonarservo export {mcap}{view}")
