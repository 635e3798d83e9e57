"""The recorder's child sends its file to the disk as it goes (``os.fdatasync`` in a thread,
every ``SYNC_BYTES``), so that the close's ``fsync`` has little left: the file stays whole, and
a disk error met on the way stops the recording unfinished, said at the close."""
from __future__ import annotations

import errno
import os
import time
from pathlib import Path

from core.recording import child as C
from core.recording import process as P
from core.recording.reader import read_recording
from test_recording_child_batch import _items


def _write_batches(rec, items: list, after=None) -> int:
    """``items`` written 20 at a time, each batch ended as the child ends one (``after(rec)``
    called after each); messages count."""
    rec._anchor = (1_800_000_000_000_000_000, 0.0)
    rec.feed(None, ("encoded", items[0][0][2], [(*m, None) for m in items[0]]))
    n = len(items[0])
    for k in range(1, len(items), 20):
        msgs, ends = [], []
        for item in items[k:k + 20]:
            msgs += item
            ends.append(len(msgs))
        rec.write_encoded(msgs, ends)
        rec._after_batch()
        if after is not None:
            after(rec)
        n += len(msgs)
    return n


def _sync_taken(rec) -> None:
    """Wait until the child's sync thread has taken the sync the batch asked for (its event
    cleared; one sync at a time, so a loaded machine would otherwise merge several into one)."""
    deadline = time.monotonic() + 30.0
    while rec._sync_due.is_set():
        assert time.monotonic() < deadline, "the sync thread never took its sync"
        time.sleep(0.001)


def test_the_childs_file_sent_to_the_disk_as_it_goes_is_finished_with_every_message(tmp_path, monkeypatch):
    synced = []
    real = os.fdatasync
    monkeypatch.setattr(C, "SYNC_BYTES", 64 << 10)
    monkeypatch.setattr(P.os, "fdatasync", lambda fd: (synced.append(fd), real(fd))[1])
    rec = C._ChildRecorder(tmp_path / "synced.mcap", lossless=True, flush_s=0.0)
    n = _write_batches(rec, _items(3, n=600), after=_sync_taken)
    rec.close()
    assert rec.failure is None
    assert len(synced) >= 3   # ~700 kB written: several 64 kB steps, each its own sync
    got = read_recording(tmp_path / "synced.mcap")
    assert got.finished
    ours = {m[0] for item in _items(3, n=600) for m in item}
    assert sum(m.topic in ours for m in got.messages) == n
    assert not Path(str(tmp_path / "synced.mcap") + ".recording").exists()


def test_a_disk_error_sending_the_childs_file_to_the_disk_stops_it_unfinished_and_says_so(tmp_path, monkeypatch):
    def failing(fd):   # a disk that fails (a stand-in: none here does)
        raise OSError(errno.EIO, "Input/output error")
    monkeypatch.setattr(C, "SYNC_BYTES", 64 << 10)
    monkeypatch.setattr(P.os, "fdatasync", failing)
    path = tmp_path / "eio.mcap"
    rec = C._ChildRecorder(path, lossless=True, flush_s=0.0)
    _write_batches(rec, _items(4, n=300))
    rec.close()
    assert rec.failure is not None
    assert "Input/output error (EIO)" in rec.failure and "sending it to the disk" in rec.failure
    assert Path(str(path) + ".recording").exists()   # left unfinished, its marker kept


def test_a_sync_asked_for_is_done_even_when_the_close_comes_before_the_thread_runs(tmp_path, monkeypatch):
    """The sync thread held until the close has told it to stop (a loaded machine's turn on the
    CPU): the sync the batches asked for is done all the same, so the disk error it meets is
    still said at the close (before: the thread saw the stop first and the error went unsaid)."""
    import threading

    def failing(fd):
        raise OSError(errno.EIO, "Input/output error")
    monkeypatch.setattr(C, "SYNC_BYTES", 64 << 10)
    monkeypatch.setattr(P.os, "fdatasync", failing)
    go = threading.Event()
    loop = C._ChildRecorder._sync_loop

    def held(self):
        go.wait()
        loop(self)
    monkeypatch.setattr(C._ChildRecorder, "_sync_loop", held)
    rec = C._ChildRecorder(tmp_path / "late.mcap", lossless=True, flush_s=0.0)
    due = rec._sync_due

    class Told(threading.Event):   # the thread let go once the close has said stop
        def set(self):
            due.set()
            if rec._sync_stop:
                go.set()

        def wait(self, timeout=None):
            return due.wait(timeout)

        def clear(self):
            due.clear()

        def is_set(self):
            return due.is_set()
    rec._sync_due = Told()
    _write_batches(rec, _items(4, n=300))
    assert rec._synced > 0 and not go.is_set()   # a sync asked for, the thread not yet run
    rec.close()
    assert rec.failure is not None and "sending it to the disk" in rec.failure
