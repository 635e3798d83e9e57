"""The lockstep recorder's loop side (core.recording.process.ProcessRecorder): a recorder's
child that is alive but takes nothing (stopped, its disk hung) never holds the run for ever.
The loop waits on the child only for the ring's room and for the pipe's; either wait gives up
after ``STALL_S`` of the child taking nothing, the recording stops with that reason, the run
flies on as an unrecorded one, and the close kills the child (tests/test_recording_process.py
has the child that dies)."""
from __future__ import annotations

import signal

import pytest

from core.clock import run_lockstep
from core.recording import process as P
from helpers import recorded_with_a_stopped_child, unrecorded_paper_waves


@pytest.mark.parametrize("full", ["ring", "pipe"])
def test_a_recorder_child_that_stops_taking_anything_stops_the_recording_not_the_loop(
        tmp_path, monkeypatch, full):
    """paper-waves (its waves on the vehicle) recorded with its child stopped (SIGSTOP) once it
    has opened the file: through a 512 kB ring ("ring": the loop waits for its room) or a
    4 kB pipe ("pipe": the loop's hand-over waits to write), the child taking nothing for
    ``STALL_S`` (0.5 s here). The loop gives up on it and flies its 6 s to the end, its mode and
    thrust those of the same run unrecorded; the recording stops with the reason (its health
    row stale, saying so), what the loop could not hand over counted as dropped, and the close
    returns, the child killed."""
    monkeypatch.setattr(P, "STALL_S", 0.5)
    if full == "ring":
        monkeypatch.setattr(P, "RING_BYTES", 512 << 10)
    else:
        monkeypatch.setattr(P, "PIPE_BYTES", 4096)
    rec, eng, link = recorded_with_a_stopped_child(tmp_path / "stuck.mcap")
    try:
        run_lockstep(eng, link, 6.0)
        assert eng.t == pytest.approx(6.0, abs=0.05)
        assert (rec.ring_waits > 0) == (full == "ring")
        alone = unrecorded_paper_waves(6.0)
        assert eng.mode == alone.mode and eng.tau.tolist() == alone.tau.tolist() and any(eng.tau)
        assert rec.failure is not None
        assert rec.failure.startswith("recording stopped: the recorder process took nothing for 0.5 s")
        row = rec.link_health()
        assert row.stale and row.detail == rec.failure
        assert rec.status()["records_dropped"] > 0
    finally:
        rec.close()
    assert rec._proc.returncode == -signal.SIGKILL
