"""The MCAP recorder of a loop with no deadline, in a process of its own: the loop only pickles.

A lockstep run (``sonarservo run --record``) has no idle time between its ticks, so the
writer thread of :class:`core.recording.writer.McapRecorder` takes every microsecond it works
(building the JSON messages, the mcap writer: Python holding the GIL) from the loop: a
recorded run took twice as long. :class:`ProcessRecorder` keeps the loop's side of the
recorder (the :class:`core.recording.EngineRecorder` interface, the link tap, every Nth frame,
the frame places, the configuration records) and hands each tick's items, pickled in one
piece at the end of the tick, through a pipe to a child process (``python -m
core.recording.process``) in which an ordinary lossless :class:`McapRecorder` writes them:
the same items in the same order, each with the wall time the loop handed it over, so the
file is the one the thread would write (tests/test_recording_process.py compares them).

What the loop thread does: each item (the samples as polled, the tick's and the fix's records,
built here by the engine's own class methods: a child that built them would import the engine,
and with it numba and OpenCV, 0.45 s of its start-up) is kept with its wall time, and every
``HAND_OVER_ITEMS`` items (about 25 ticks) or ``HAND_OVER_S`` they go in one pickle
(:class:`_LoopPickler`: the samples' frozen dataclasses by their fields, without walking
``dataclasses.fields`` per object) and one write to the pipe, widened to ``PIPE_BYTES`` so
that a batch holding a sonar frame does not wait for the child to read it. The child writes
each batch as it comes, in its one thread (:attr:`McapRecorder.threaded` False), and tells the
parent back, through a second pipe, which frames it wrote (at most ``max_pending_frames``
wait: the loop waits for a place, it never drops one) and its counters (``status``, the
``recorder`` health row), at least every 0.25 s and at the close.

The child holds the recording's lock and file: a parent that dies (or stops its run on a
Ctrl-C, which the child ignores) leaves it reading the end of its pipe, and it then finishes
the file (summary and footer) as a close would.
"""
from __future__ import annotations

import copyreg
import dataclasses
import io
import operator
import os
import pickle
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from core import messages as M
from core.recording.base import EngineRecorder, FrameSelection
from core.recording.writer import frame_count, frames_in

_LEN = struct.Struct("<Q")
#: the child reports its counters at least this often, s
STATUS_S = 0.25
#: the loop hands its items over in one pickle per this many (one per tick cost the loop the
#: pickling of every class anew: 2x the loop's own cost of recording) ...
HAND_OVER_ITEMS = 100
#: ... or after this much wall time, s, whichever comes first (and before waiting for a frame's place)
HAND_OVER_S = 0.05
#: the room asked for in the pipe to the child, bytes (Linux's default limit for a process
#: without privileges, /proc/sys/fs/pipe-max-size): several batches with a frame each
PIPE_BYTES = 1 << 20


#: the state getter dataclasses gives a frozen class with slots (None: another Python's)
_DATACLASS_GETSTATE = getattr(dataclasses, "_dataclass_getstate", None)


def _fields_reducer(cls: type) -> Any:
    """For a frozen dataclass with slots (the samples, the link health) whose pickling is
    dataclasses' own: a reducer giving what ``object.__reduce_ex__`` gives, ``(copyreg.__newobj__,
    (cls,), its field values)``, the values read by one ``operator.attrgetter`` of the field
    names taken once, rather than by ``dataclasses.fields()`` walked for every object (its
    ``__getstate__``: 60 % of the loop's pickling). Unpickled by the class's own
    ``__setstate__``, as before. None for any other class: pickled as pickle would."""
    if (_DATACLASS_GETSTATE is None or not dataclasses.is_dataclass(cls)
            or getattr(cls, "__getstate__", None) is not _DATACLASS_GETSTATE
            or cls.__reduce_ex__ is not object.__reduce_ex__ or cls.__reduce__ is not object.__reduce__
            or cls in copyreg.dispatch_table):
        return None
    names = tuple(f.name for f in dataclasses.fields(cls))
    if len(names) == 1:
        one = operator.attrgetter(names[0])

        def values(obj: Any) -> tuple:
            return (one(obj),)
    elif names:
        values = operator.attrgetter(*names)
    else:
        def values(obj: Any) -> tuple:
            return ()
    new = copyreg.__newobj__

    def reduce(obj: Any) -> tuple:
        return new, (cls,), values(obj)
    return reduce


class _LoopPickler(pickle.Pickler):
    """The loop's pickler: frozen dataclasses with slots by :func:`_fields_reducer`, all else
    as ``pickle.dumps`` pickles it (the child unpickles either alike)."""

    _reducers: dict = {}   # class -> its reducer, or None (pickle's own way); shared, filled once a class

    def reducer_override(self, obj: Any) -> Any:
        cls = type(obj)
        try:
            reduce = self._reducers[cls]
        except KeyError:
            reduce = self._reducers[cls] = _fields_reducer(cls)
        return NotImplemented if reduce is None else reduce(obj)


def _dumps(obj: Any) -> bytes:
    """``obj`` pickled by :class:`_LoopPickler` (protocol 5)."""
    buf = io.BytesIO()
    _LoopPickler(buf, protocol=pickle.HIGHEST_PROTOCOL).dump(obj)
    return buf.getvalue()


def _send(fd: int, obj: Any) -> None:
    data = _dumps(obj)
    view = memoryview(_LEN.pack(len(data)) + data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def _widen(fd: int) -> None:
    """The pipe ``fd`` given room for ``PIPE_BYTES`` (Linux's ``F_SETPIPE_SZ``; elsewhere, or
    refused by the system's limit, it keeps its size): the loop's write of a batch with a sonar
    frame in it (some 150 kB) returns at once instead of waiting for the child to read 64 kB at
    a time."""
    import fcntl
    op = getattr(fcntl, "F_SETPIPE_SZ", None)
    if op is None:
        return
    try:
        fcntl.fcntl(fd, op, PIPE_BYTES)
    except OSError:
        pass


def _read_exactly(fh, n: int) -> bytearray | None:
    """``n`` bytes from ``fh`` (a raw pipe returns what is there: read on), None at its end."""
    buf = bytearray(n)
    view, got = memoryview(buf), 0
    while got < n:
        k = fh.readinto(view[got:])
        if not k:
            return None
        got += k
    return buf


def _recv(fh) -> Any:
    """The next object from a pipe (a buffered or a raw file), or None at its end."""
    head = _read_exactly(fh, _LEN.size)
    if head is None:
        return None
    data = _read_exactly(fh, _LEN.unpack(head)[0])
    return None if data is None else pickle.loads(data)


def _built(record: dict) -> dict:
    """A tick's record built in the loop's process, as the child's writer takes it (a
    ``to_record`` the child calls without importing the engine)."""
    return record


def _probe(path: str) -> None:
    """ValueError with the writer's own reason if the file ``path`` cannot be written (the
    child opens it for good; a file that did not exist is not left behind)."""
    existed = os.path.exists(path)
    try:
        with open(path, "ab"):
            pass
    except OSError as exc:
        raise ValueError(f"--record: cannot open {path!r} for writing: {exc}") from None
    if not existed:
        os.unlink(path)


class ProcessRecorder(FrameSelection, EngineRecorder):
    """A lossless MCAP trial recording written by a child process (module docstring).

    Parameters
    ----------
    path : str or Path
        The ``.mcap`` file (created or truncated).
    frame_every : int
        Record every Nth sonar frame (1 = all, 0 = none).
    max_pending_frames : int
        Frames handed over and not yet written, at most; the loop waits for a place.
    flush_s : float
        Longest wall time between the child's chunk flushes, s.

    Raises
    ------
    ValueError
        The file cannot be opened or is being written or was left unfinished (the writer's
        own one-line reasons, checked here before the child starts).
    """

    lossless = True
    _tick_prev = _tick_start = _tick_end = 0.0   # noted by the tap; no idle window to keep here

    def __init__(self, path: str | Path, frame_every: int = 1, max_pending_frames: int | None = None,
                 flush_s: float | None = None) -> None:
        from core.recording.writer import FLUSH_S, MAX_PENDING_FRAMES
        self.path = str(path)
        if int(frame_every) < 0:
            raise ValueError(f"frame_every: {frame_every} must be >= 0 (0 = no frames)")
        self.frame_every = int(frame_every)
        self.max_pending_frames = MAX_PENDING_FRAMES if max_pending_frames is None else int(max_pending_frames)
        from core.recording.recover import RecordingLock
        # the lock taken here (a file another process writes, or one left unfinished, is
        # refused now, before the run) and handed to the child, which holds it from then on
        lock = RecordingLock(self.path)
        try:
            _probe(self.path)
            root = str(Path(__file__).resolve().parents[2])
            env = dict(os.environ)
            env["PYTHONPATH"] = os.pathsep.join([root, *([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])])
            # not waited for: the child's start-up (its imports) runs beside the loop's first ticks
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "core.recording.process"], stdin=subprocess.PIPE,
                stdout=subprocess.PIPE, env=env, cwd=root, pass_fds=(lock._fd,))
        except BaseException:
            lock.release(finished=True)
            raise
        self._out = self._proc.stdin.fileno()
        _widen(self._out)
        _send(self._out, (self.path, self.frame_every, self.max_pending_frames,
                          FLUSH_S if flush_s is None else float(flush_s), lock._fd))
        os.close(lock._fd)          # the child's copy holds the lock
        lock._fd = None
        self._batch: list = []
        self._handed = time.perf_counter()
        self._cond = threading.Condition()
        self._pending_frames = 0      # frames handed over, not yet written (the child tells)
        self._frame_n = 0
        self._frames_dropped = 0      # frames the loop did not hand over (the recording stopped)
        self._dropped_loop = 0        # items the loop did not hand over (the recording stopped)
        self._status: dict = {"path": self.path, "bytes": 0, "messages": 0, "frames": 0,
                              "frames_dropped": 0, "records_dropped": 0, "pending": 0, "rate_hz": 0.0,
                              "last_good_t": None, "messages_lost": 0, "failure": None, "error": None}
        self._detail = os.path.basename(self.path)
        self._flushed = time.monotonic()
        self._engine: Any = None
        self._anchor: tuple[int, float] | None = None
        self._health_key: Any = None
        self._closed = False
        self.child_cpu_s: float | None = None
        self._reader = threading.Thread(target=self._read, name="core-recorder-status", daemon=True)
        self._reader.start()

    # ------------------------------------------------------------------ the child's reports
    def _read(self) -> None:
        while True:
            msg = _recv(self._proc.stdout)
            if msg is None:
                break
            if msg[0] == "ready":
                continue
            if msg[0] == "error":   # the file could not be opened after all: the recording stops
                with self._cond:
                    self._status = {**self._status, "failure": f"recording stopped: {msg[1]}",
                                    "error": msg[1]}
                continue
            kind, freed, status, detail, flushed_ago = msg
            with self._cond:
                self._pending_frames -= freed
                self._status, self._detail = status, detail
                self._flushed = time.monotonic() - flushed_ago
                self._cond.notify_all()
        with self._cond:   # the child is gone: nothing waits on it any more
            self._pending_frames = 0
            if self._status.get("failure") is None and not self._closed:
                self._status = {**self._status, "failure": f"recording stopped: the recorder process "
                                                            f"exited writing {self.path}"}
            self._cond.notify_all()

    @property
    def failure(self) -> str | None:
        return self._status.get("failure")

    # ------------------------------------------------------------------ loop thread
    def _put(self, item: tuple) -> None:
        if self._closed or self.failure is not None:
            self._dropped_loop += 1
            return
        self._batch.append((time.time_ns(), item))

    def _hand_over(self) -> None:
        """The items since the last hand-over, in one pickle, to the child."""
        self._handed = time.perf_counter()
        if not self._batch:
            return
        batch, self._batch = self._batch, []
        try:
            _send(self._out, ("items", batch))
        except (BrokenPipeError, OSError):
            self._dropped_loop += len(batch)
        except (pickle.PicklingError, TypeError, AttributeError):
            # a record built by a function pickle cannot name (a test's engine): built here
            for ns, item in batch:
                if item[0] == "tick":
                    item = ("rec", "tick", item[1], item[3](*item[2]))
                elif item[0] == "fix":
                    item = ("rec", "fix", item[1].t, item[2](item[1]))
                try:
                    _send(self._out, ("items", [(ns, item)]))
                except Exception:  # noqa: BLE001 - what cannot be sent is counted, never raised
                    self._dropped_loop += 1

    def write(self, kind: str, t: float, payload: dict | None = None) -> None:
        """An engine record; an applied command that changes the configuration also records
        the configuration in force (:func:`core.recording.writer.config_change`)."""
        from core.recording.writer import config_change
        self._put(("rec", kind, t, payload))
        change = config_change(kind, t, payload, self._engine)
        if change is not None:
            self._put(("config", t, change))
        if kind in ("header", "summary"):
            self._hand_over()

    def write_tick(self, t: float, parts: tuple, to_record: Any) -> None:
        """The tick's record, built here (the child then needs no engine: module docstring);
        the items handed over every ``HAND_OVER_ITEMS`` items or ``HAND_OVER_S`` of wall time,
        whichever comes first."""
        now = time.perf_counter()
        self._tick_end = now
        self._put(("tick", t, (to_record(*parts),), _built))
        if len(self._batch) >= HAND_OVER_ITEMS or now - self._handed >= HAND_OVER_S:
            self._hand_over()

    def write_fix(self, fix: Any, to_record: Any) -> None:
        """A wall fix (frozen): its record, built here, as the writer would build it."""
        self._put(("rec", "fix", fix.t, to_record(fix)))

    def inputs(self, t: float, samples: list, armed: bool) -> None:
        """One poll's samples, as received (the tap calls it): every Nth frame, each once it
        has a place (the loop waits for the child: a run with no deadline drops nothing)."""
        if self.failure is not None:
            self._frames_dropped += frame_count(samples)
            self._dropped_loop += 1
            return
        keep, _, skipped = self.kept_frames(samples)
        self._put(("poll", t, bool(armed), keep, 0, skipped))

    def _frame_place(self) -> bool:
        """Waits for the child to free a place (what waits in the batch handed over first, so
        that it can)."""
        self._hand_over()
        with self._cond:
            while self._pending_frames >= self.max_pending_frames and self._reader.is_alive():
                self._cond.wait(0.5)
            self._pending_frames += 1
        return True

    def health(self, t: float, health: dict) -> None:
        """The link health, recorded when a flag (stale, connected, detail) changes."""
        key = tuple((n, h.stale, h.connected, h.detail) for n, h in health.items())
        if key != self._health_key:
            self._health_key = key
            self._put(("health", t, dict(health)))

    def tap(self, link: Any) -> Any:
        """``link`` with everything the engine polls from it recorded (give the engine this)."""
        from core.recording.writer import TapLink
        return TapLink(link, self)

    def attach(self, engine: Any, source: dict | None = None) -> None:
        """Record the engine's whole configuration now (and after every applied change) and
        its whole state (core.engine.state), as the writer thread's recorder does."""
        from core.recording.writer import start_config, start_state
        self._engine = engine
        if self._anchor is None:
            self._anchor = (time.time_ns(), float(engine.t))
            _send(self._out, ("anchor", self._anchor))
        self._put(("config", engine.t, start_config(engine, source, self._anchor, True)))
        state = start_state(engine)
        if state is not None:
            self._put(("state", engine.t, state))

    def link_health(self) -> M.LinkHealth:
        """The recorder as a link health row (``recorder``), from the child's last report."""
        st = self.status()
        return M.LinkHealth("recorder", st["rate_hz"], time.monotonic() - self._flushed,
                            st["frames_dropped"] + st["records_dropped"],
                            stale=st["failure"] is not None, connected=True,
                            detail=st["failure"] or self._detail)

    def status(self) -> dict:
        """The child's counters (:meth:`core.recording.writer.McapRecorder.status`) with the
        loop's own drops added."""
        with self._cond:
            st = dict(self._status)
        st["frames_dropped"] += self._frames_dropped
        st["records_dropped"] += self._dropped_loop
        return st

    @property
    def frames_dropped(self) -> int:
        return self.status()["frames_dropped"]

    @property
    def frames(self) -> int:
        return self.status()["frames"]

    @property
    def messages(self) -> int:
        return self.status()["messages"]

    @property
    def bytes(self) -> int:
        return self.status()["bytes"]

    @property
    def records_dropped(self) -> int:
        return self.status()["records_dropped"]

    def close(self) -> None:
        """Hand over what is left, let the child write it, the summary and the footer; wait
        for it. Idempotent; never raises."""
        if self._closed:
            return
        self._hand_over()
        self._closed = True
        try:
            _send(self._out, ("close",))
            self._proc.stdin.close()
        except OSError:
            pass
        try:
            _, code, ru = os.wait4(self._proc.pid, 0)
            self._proc.returncode = os.waitstatus_to_exitcode(code)
            #: CPU time the child used, s (user + system): what writing the recording cost
            self.child_cpu_s = ru.ru_utime + ru.ru_stime
        except ChildProcessError:
            self._proc.wait()
        self._reader.join()

    def __enter__(self) -> "ProcessRecorder":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# ---------------------------------------------------------------------- the child process
def _child() -> int:
    """``python -m core.recording.process``: the recorder's writing half (module docstring)."""
    import signal
    # a Ctrl-C at the terminal reaches the whole process group: the parent stops its run, the
    # child goes on to the end of its pipe and finishes the file
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from core.recording.recover import RecordingLock
    import select
    # the pipe unbuffered: what select says is there is all there is (no read-ahead hidden in
    # a buffer), so the wait below for the next batch can time out to close a chunk
    fin, out = sys.stdin.buffer.raw, sys.stdout.buffer.fileno()
    path, frame_every, max_frames, flush_s, lock_fd = _recv(fin)
    try:
        rec = _ChildRecorder(path, frame_every=frame_every, max_pending_frames=max_frames,
                             flush_s=flush_s, lossless=True, lock=RecordingLock.adopt(path, lock_fd))
    except Exception as exc:  # noqa: BLE001 - the parent raises it as ValueError
        _send(out, ("error", str(exc)))
        return 1
    rec._report_fd = out
    try:
        _send(out, ("ready",))
    except OSError:   # the parent is gone already (a short run that ended or was killed
        rec._report_fd = None   # before this process started): write what it handed over
    while True:
        if not select.select([fin], [], [], rec.flush_s)[0]:
            # no batch for a flush interval (the loop paused): the chunk in progress closed
            # all the same, so that a recording killed now loses at most flush_s of it
            rec._after_batch()
            rec.report()
            continue
        msg = _recv(fin)
        if msg is None or msg[0] == "close":
            break
        if msg[0] == "anchor":
            if rec._anchor is None:
                rec._anchor = msg[1]
            continue
        for ns, item in msg[1]:
            rec.feed(ns, item)
        rec._after_batch()   # a chunk closed every flush_s, the status row, the rate
        rec.report()
    rec.close()
    rec.report(force=True)
    return 0


try:
    from core.recording.writer import McapRecorder as _McapRecorder
except ImportError:  # pragma: no cover - the package's own import order
    _McapRecorder = object  # type: ignore[assignment,misc]


class _ChildRecorder(_McapRecorder):
    """The child's :class:`McapRecorder`: items come in as the parent's loop handed them over
    (with their wall times); the frames it wrote and its counters go back to the parent."""

    _report_fd: int | None = None
    #: written as the items come in, in this process' main thread: a writer thread here
    #: woke every 0.1 s (the loop waited for its frames' places) and, holding the GIL while it
    #: built messages, kept the thread reading the pipe from it (the loop waited on the pipe)
    threaded = False
    #: the images raw: 3 ms of PNG encoding a frame was the largest part of this process's
    #: work, and a lockstep loop waits on it (docs/RECORDINGS.md, "Why raw pixels")
    png_images = False

    def __init__(self, *a: Any, **kw: Any) -> None:
        self._freed = 0
        self._report_lock = threading.Lock()
        self._reported = 0.0
        self.engine_t = _EngineTime()
        super().__init__(*a, **kw)
        self._engine = self.engine_t

    def feed(self, ns: int, item: tuple) -> None:
        """One item the parent's loop handed over at wall time ``ns``."""
        if item[0] == "rec" or item[0] == "tick" or item[0] == "poll":
            t = item[2] if item[0] == "rec" else item[1]
            if isinstance(t, float):
                self.engine_t.t = t
        n = frames_in(item)
        if self._closed:
            self._dropped_loop += 1
            self.frames_dropped += n
            self._free(n)
            return
        self._pending_frames += n
        self._item_ns = ns
        self._write_item(item)   # here, in this process' one thread (no writer thread to wake)

    def _free(self, n: int) -> None:
        if n:
            with self._report_lock:
                self._freed += n
            self.report(force=True)

    def _handle(self, item: tuple, X: Any) -> None:
        try:
            super()._handle(item, X)
        finally:
            self._free(frames_in(item))

    def _drop(self, item: tuple) -> None:
        super()._drop(item)
        self._free(frames_in(item))

    def report(self, force: bool = False) -> None:
        """Frames written since the last report, and the counters, to the parent."""
        now = time.monotonic()
        if self._report_fd is None or (not force and now - self._reported < STATUS_S):
            return
        with self._report_lock:
            freed, self._freed = self._freed, 0
            self._reported = now
            try:
                _send(self._report_fd, ("status", freed, self.status(), self._detail(),
                                        now - self._last_flush))
            except OSError:
                self._report_fd = None   # the parent is gone: write on, report nothing


class _EngineTime:
    """The core time of the latest item, as the child knows the engine (its status messages)."""

    t: float | None = None


if __name__ == "__main__":
    raise SystemExit(_child())
