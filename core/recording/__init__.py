"""Trial recordings: MCAP written live by the core, read back, replayed open loop.

* :mod:`core.recording.schemas` -- the topics and their JSON schemas (Foxglove's where one fits)
* :mod:`core.recording.codec` -- samples and configuration to and from JSON, exactly
* :mod:`core.recording.writer` -- :class:`~core.recording.writer.McapRecorder`: a bounded queue
  to a writer thread, chunks flushed every 0.5 s (crash-safe), the link tap
* :mod:`core.recording.reader` -- every message in file order, an unfinished file included
* :mod:`core.recording.replay` -- ``sonarservo replay``: detection, fusion and control open loop
* :mod:`core.recording.oculus_import` -- ``sonarservo import oculus``

docs/RECORDINGS.md describes what a recording holds and how to open and replay it.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any


def open_recorder(path: str | Path, lossless: bool = False) -> Any:
    """The recorder for ``path`` by its extension: ``.mcap`` an MCAP trial recording
    (:class:`core.recording.writer.McapRecorder`), anything else (``.jsonl``, ``-``) the
    JSON-lines debugging dump (:class:`core.recorder.Recorder`). ``lossless``: an MCAP
    recorder waits for room rather than drop a frame (lockstep runs: no deadline)."""
    if str(path).lower().endswith(".mcap"):
        from core.recording.writer import McapRecorder
        return McapRecorder(path, lossless=lossless)
    from core.recorder import Recorder
    return Recorder(path)
