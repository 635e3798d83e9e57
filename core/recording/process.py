"""The MCAP recorder of a loop with no deadline, in a process of its own: the loop only copies.

A lockstep run (``sonarservo run --record``) has no idle time between its ticks, so the
writer thread of :class:`core.recording.writer.McapRecorder` takes every microsecond it works
(building the JSON messages, the mcap writer: Python holding the GIL) from the loop: a
recorded run took twice as long. :class:`ProcessRecorder` keeps the loop's side of the
recorder (the :class:`core.recording.EngineRecorder` interface, the link tap, every Nth frame,
the configuration records) and hands the items to a child process (:mod:`core.recording.child`,
forked from the loop's process on Linux, else started by ``python -S -c``:
:mod:`core.recording.fork`; by :func:`prestart` ahead of the run's set-up where
the caller asks, ``sonarservo run --record`` first thing, so that its imports are done by the
first tick) in which an ordinary lossless :class:`McapRecorder` writes them: the same items in
the same order, so the file is the one the thread would write
(tests/test_recording_process.py compares them).

Two ways to the child. **The ring**: memory both processes map (``RING_BYTES``, Linux's
``memfd_create``), in which the loop writes each tick's numbers as float64 (its time, mode
and the errors' keys as numbers of a small table of names, the samples' counts, the
estimate's fields, tau, the errors, which of them are None) together with the numbers of the
poll before it (each gyro, attitude, DVL and depth sample's fields, the classes as a name),
and each sonar frame's pixels. No Python object is pickled for them: the child writes the
tick's and the samples' CDR messages from the numbers, the bytes ``cdr.tick_cdr`` writes of
the tick's record (:func:`core.recording.base.tick_record` and ``estimate_record``, the
rules' one home, which the engine's own records use) and ``cdr.sample_cdr`` of the samples.
The loop keeps what it is handed as it is (the tap's poll one append of the link's list, its armed and time; a tick its parts; a fix the fix) until ``HAND_OVER_TICKS``
ticks (or ``HAND_OVER_S`` of wall time) have gathered, and sorts and writes them then, in one
warm loop: done in each tick, among the tick's own code and values (a poll's classes, its
fields, the tick's row packed at once), the same work cost the loop several times as much.
**The pipe**: everything else, rare (the journal's mode changes, alerts and commands,
the configuration and state records, the fixes, the health rows, a poll with a frame (its
fields; its pixels are in the ring) or with any other sample, the table's new names, a tick
whose values are not all floats), pickled a batch at a time (:class:`_LoopPickler`: frozen
dataclasses by their fields), each with the ring's head at which it came, so the child feeds
it to the writer between the ring's records where it belongs. Every hand-over tells the child
how far the ring is written (its head); the child writes back in the shared memory how far it
has read (its tail); a ring with no room for the next record makes the loop wait for the
child (it never drops), sized so that a 120 s run does not wait while the child writes at
about half the loop's speed. Its pages are made (the kernel copying zeros into them, in a
thread of the recorder's: :func:`_fill`) while the engine is built and warmed, before the
loop first writes them: each would otherwise cost the loop a page fault.

A run in stretches (:mod:`sim.stretch`: its quiet ticks compiled, no poll nor tick object
made) is recorded by the tap of the stretch (:meth:`ProcessRecorder.stretch_tap`,
:mod:`core.recording.stretch_tap`): the driver's compiled loop keeps each tick's numbers, the
stretch's end keeps where they are as one entry of the list, and the hand-over writes them
into the ring as the same rows (a tick and its poll) the per-tick path writes, in their place
among what the recorder holds: the same file.

The child writes each batch as it comes, in its one thread (:attr:`McapRecorder.threaded`
False), and tells the parent back, through a second pipe, which frames it wrote and its
counters (``status``, the ``recorder`` health row), at least every 0.25 s and at the close.

The child holds the recording's lock and file: a parent that dies (or stops its run on a
Ctrl-C, which the child ignores) leaves it reading the end of its pipe, and it then finishes
the file (summary and footer) as a close would, with what it was told (the ticks since the
last hand-over, at most ``HAND_OVER_S`` or ``HAND_OVER_TICKS``, are lost with the parent).
"""
from __future__ import annotations

import copyreg
import dataclasses
import inspect
import io
import mmap
import operator
import os
import pickle
import select
import struct
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from core import messages as M
from core.recording.base import (ESTIMATE_FIELDS, EngineRecorder, FrameSelection, TapLink,
                                 fix_numbers, fix_record, frame_count)
# the child's start (forked or started: core.recording.fork), here as before; the writer's
# modules are the child's alone (core.recording.child): this, the loop's side, imports none
from core.recording.fork import (_BOOT, FORK, _Child, _Forked, _STARTED, _child_path,  # noqa: F401
                                 _may_fork, _take_child, prestart)
from core.recording.sched import batch_policy
# the ring's layout and the pipe's framing, which the child reads too (its own module: neither
# side imports the other)
from core.recording.ring import (  # noqa: F401
    _BEARINGS_AT, _CODE, _IMAGE_AT, _LAYOUTS, _LEN, _PIXELS, _PIXELS_HEAD, _POLL, _POLL_HEAD, _Q,
    _R_ARMED, _R_PT, _R_SIG, _RING_AT, _TICK, _TICK_HEAD, _WRAP, RING_BYTES, _PixelsInRing,
    _frame_state, _recv, _send)

_perf_counter = time.perf_counter
_ndarray, _contiguous = np.ndarray, np.ascontiguousarray
#: the loop writes its ticks' and polls' numbers into the ring this many ticks at a time (one
#: tick's at its end cost the loop 4-5x what it costs in a loop of them: the code and the
#: values cold, among the tick's own) and then tells the child how far it wrote; counted as
#: the entries kept, a tick and its poll each one (:meth:`ProcessRecorder.write_tick`: twice
#: this many entries; 200 since session 15: 50 made ~150 hand-overs of a 120 s run, each a
#: pickle in the loop and a wake-up of the child, and the child's wake-ups on a loaded machine
#: are what the loop's wall waits for; docs/PERFORMANCE.md, recrun) ...
HAND_OVER_TICKS = 200
#: ... or after this much wall time, s, whichever comes first (an item for the pipe, a frame
#: or a text, goes in its place among them: :meth:`ProcessRecorder._put` writes the entries
#: kept before it first)
HAND_OVER_S = 0.05
#: the loop gives up on a child that takes nothing for this long, s, while the loop waits on
#: it (for the ring's room, or to write into the full pipe): a child alive but stuck (stopped,
#: its disk hung) would otherwise hold the run for ever. The recording stops with the reason
#: (the recorder's health row stale, saying so), the run goes on unrecorded and the close
#: kills the child (the file left unfinished, as a killed core's: ``sonarservo recover``). A
#: child that writes at all reads far more often than this (every hand-over)
STALL_S = 30.0
#: the room asked for in the pipe to the child, bytes (Linux's default limit for a process
#: without privileges, /proc/sys/fs/pipe-max-size): several batches with a frame each
PIPE_BYTES = 1 << 20


_estimate_fields = operator.attrgetter(*ESTIMATE_FIELDS)
_NO_ESTIMATE = (0.0,) * (1 + len(ESTIMATE_FIELDS))
_NO_POLL = (-1.0, 0.0, 0.0)   # (_R_SIG, _R_PT, _R_ARMED: no poll in the row)
_fields_of = operator.call if hasattr(operator, "call") else (lambda f, x: f(x))
_chain = __import__("itertools").chain.from_iterable


def _shared_ring(size: int) -> tuple[int, mmap.mmap]:
    """A file of ``_RING_AT + size`` bytes in memory (Linux's ``memfd_create``; elsewhere an
    unnamed temporary file), its descriptor (for the child) and the loop's mapping of it."""
    memfd = getattr(os, "memfd_create", None)
    if memfd is not None:
        fd = memfd("sonarservo-recorder-ring", getattr(os, "MFD_CLOEXEC", 0))
    else:   # pragma: no cover - not Linux
        import tempfile
        fd = os.dup(tempfile.TemporaryFile().fileno())
    os.ftruncate(fd, _RING_AT + size)
    return fd, mmap.mmap(fd, _RING_AT + size)


def _fill(ring: mmap.mmap) -> None:
    """The ring's pages made and mapped into this process before the loop writes them (each
    page the loop writes first would otherwise cost it a page fault): the kernel copies zeros
    into the ring, past the header (``os.readv`` from ``/dev/zero``, the GIL released), in a thread of
    its own beside the loop's start-up. Where that cannot be done, the pages are made as the
    loop writes them, as before."""
    try:
        fd = os.open("/dev/zero", os.O_RDONLY)
    except OSError:   # pragma: no cover - not Linux
        return
    view = memoryview(ring)
    try:
        at = _RING_AT   # (not the header before the ring: the child's tail, which it writes)
        while at < len(view):
            part = view[at:]
            try:
                n = os.readv(fd, [part])
            finally:
                part.release()
            if n <= 0:
                break
            at += n
    except OSError:
        pass
    finally:
        view.release()
        os.close(fd)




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


#: pickle's own reduction of an object its dispatch table does not name: ``__reduce_ex__`` of
#: the loop's protocol, what the pickler calls then
_reduce_ex = operator.methodcaller("__reduce_ex__", pickle.HIGHEST_PROTOCOL)


def _array_of(data: bytes, dtype: str, shape: tuple) -> np.ndarray:
    """An array unpickled from :func:`_reduce_array`'s numbers: a writable C-ordered copy of
    ``data`` (what pickle gives back of an array)."""
    out = np.empty(shape, dtype)
    out.reshape(-1).view(np.uint8)[:] = np.frombuffer(data, np.uint8)
    return out


def _reduce_array(a: np.ndarray) -> tuple:
    """An array of plain numbers (no object, no record fields) pickled as its bytes, its
    dtype's string and its shape (:func:`_array_of` makes it again): numpy's own reduction
    (``_frombuffer`` of a pickle buffer, the dtype pickled as an object) took some 30 us an
    array, three a sonar frame's poll and fix (the bearings, the points and their flags);
    any other array numpy's way."""
    dt = a.dtype
    if dt.hasobject or dt.fields is not None or dt.subdtype is not None:
        return _reduce_ex(a)
    return _array_of, (a.tobytes(), dt.str, a.shape)


class _Reducers(dict):
    """The loop's pickler's dispatch table (class -> reducer), filled once a class as the
    pickler meets it (:meth:`__missing__`): copyreg's own entry, else a frozen dataclass's
    :func:`_fields_reducer`, else pickle's own way (:data:`_reduce_ex`). The pickler asks it
    only for what it does not pickle itself (not for a tuple, a list, a dict, a str, a
    number, a class), so the containers cost no Python call (a ``reducer_override``, called
    from C for every object pickled, did: 2 250 calls of a 120 s run's hand-overs)."""

    def __missing__(self, cls: type) -> Any:
        got = copyreg.dispatch_table.get(cls)
        if got is None:
            got = _reduce_array if cls is _ndarray else _fields_reducer(cls)
        if got is None:
            if issubclass(cls, type):   # (a metaclass's class: pickled by name, after the table)
                raise KeyError(cls)
            got = _reduce_ex
        self[cls] = got
        return got


class _LoopPickler(pickle.Pickler):
    """The loop's pickler: frozen dataclasses with slots by :func:`_fields_reducer`, all else
    as ``pickle.dumps`` pickles it (the child unpickles either alike); its dispatch table
    :class:`_Reducers`, shared."""

    dispatch_table = _reducers = _Reducers()


def _dumps(obj: Any) -> bytes:
    """``obj`` pickled by :class:`_LoopPickler` (protocol 5)."""
    buf = io.BytesIO()
    _LoopPickler(buf, protocol=pickle.HIGHEST_PROTOCOL).dump(obj)
    return buf.getvalue()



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




def _built(record: dict | bytes) -> dict | bytes:
    """A tick's record built in the loop's process, as the child's writer takes it (a
    ``to_record`` the child calls without importing the engine); or the tick's message
    already encoded, from the ring (``_RingReader.read``)."""
    return record


def _wait_gone(pid: int) -> None:
    """The child ``pid`` reaped once it has exited (no zombie left behind)."""
    try:
        os.waitpid(pid, 0)
    except ChildProcessError:
        pass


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
        The child's writer's bound (its own queue; None: the writer's default); the frames the
        loop hands over and the child has not written are bounded by the ring's room, for which
        the loop waits.
    flush_s : float
        Longest wall time between the child's chunk flushes, s (None: the writer's default).

    Raises
    ------
    ValueError
        The file cannot be opened or is being written or was left unfinished (the writer's
        own one-line reasons, checked here before the child starts).
    """

    lossless = True

    def __init__(self, path: str | Path, frame_every: int = 1, max_pending_frames: int | None = None,
                 flush_s: float | None = None) -> None:
        self.path = str(path)
        if int(frame_every) < 0:
            raise ValueError(f"frame_every: {frame_every} must be >= 0 (0 = no frames)")
        self.frame_every = int(frame_every)
        # (None: the writer's own default, which the child fills in: this process does not
        # import the writer)
        self.max_pending_frames = None if max_pending_frames is None else int(max_pending_frames)
        from core.recording.recover import RecordingLock
        # the lock taken here (a file another process writes, or one left unfinished, is
        # refused now, before the run) and handed to the child, which holds it from then on
        lock = RecordingLock(self.path)
        ring_fd = -1
        try:
            _probe(self.path)
            # the ticks' and polls' numbers go through memory the child maps (module docstring)
            ring_fd, self._ring = _shared_ring(RING_BYTES)
            # the child :func:`prestart` started (its imports done or under way), else one now:
            # not waited for, its start-up runs beside what is left of the run's set-up
            child = _take_child()
        except BaseException:
            lock.release(finished=True)
            if ring_fd >= 0:
                os.close(ring_fd)
            raise
        self._proc = child.proc
        self._out = self._proc.stdin.fileno()
        self._stuck = False         # the child took nothing for STALL_S: the close kills it
        try:
            # (the software's version, None: the child looks it up itself, beside this
            # process' set-up; the flush interval None: the writer's)
            _widen(self._out)
            child.start((self.path, self.frame_every, self.max_pending_frames,
                         None if flush_s is None else float(flush_s), None, RING_BYTES),
                        (lock._fd, ring_fd))
        except BaseException:
            child.discard()
            lock.release(finished=True)
            os.close(ring_fd)
            raise
        os.close(lock._fd)          # the child's copy holds the lock
        lock._fd = None
        os.close(ring_fd)           # (the mapping stays)
        # the loop's writes never wait for ever on a child that has stopped reading (_send_out)
        os.set_blocking(self._out, False)
        # the ring's pages made beside the loop's start-up, done before the loop first writes
        # it (_write_ring joins it)
        self._filling: threading.Thread | None = threading.Thread(
            target=_fill, args=(self._ring,), name="core-recorder-ring", daemon=True)
        self._filling.start()
        self._head = 0              # bytes written into the ring (its offset: modulo RING_BYTES)
        self._told = 0              # ... and told to the child
        self._limit = RING_BYTES    # the head may reach this without reading the child's tail
        self._names: dict = {}      # a mode, the samples' or the errors' keys -> its number
        self.ring_waits = 0         # times the loop waited for the child to read the ring
        self._sigs: dict = {}       # a poll's sample classes -> how the ring holds them (None: it does not)
        # the bearings of the last frame handed over with them (dtype, shape, bytes): a frame
        # with the same leaves them out (_PixelsInRing.same); None after a batch not sent
        self._sent_bearings: tuple | None = None
        # the polls (samples, armed, t), ticks (t, parts) and fixes (fix, its record's
        # builder, None, None) to write into the ring or the pipe, in order,
        # as the loop handed them (nothing done with them in the tick: it runs cold there);
        # the one list (the tap appends to it)
        self._pend: list = []
        self._to_record: Any = None   # the engine's tick_record (for a tick the ring cannot hold)
        self._stopped = False       # no more items to hand over: closed, or the recording stopped
        self._batch: list = []
        self._handed = time.perf_counter()
        self._lock = threading.Lock()   # the child's last report (the status thread sets it)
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
        #: 1.0 while the recording has no failure (cleared with it, by the status thread or a
        #: stall): what a stretch's compiled health check reads of the recorder's own row
        #: (core.recording.stretch_tap.tap_quiet_nb)
        self._live = np.ones(1)
        self._closed = False
        self.child_cpu_s: float | None = None
        self.ready = threading.Event()   # set once the child has opened the file and said so
        self._reader = threading.Thread(target=self._read, name="core-recorder-status", daemon=True)
        self._reader.start()

    # ------------------------------------------------------------------ the child's reports
    def _read(self) -> None:
        batch_policy()   # (its wake-ups, a report every STATUS_S, never preempt the loop)
        while True:
            msg = _recv(self._proc.stdout)
            if msg is None:
                break
            if msg[0] == "ready":
                self.ready.set()
                continue
            if msg[0] == "done":   # the file finished; its CPU (child._done): the last report
                self._child_done = msg[1]
                continue
            if msg[0] == "error":   # the file could not be opened after all: the recording stops
                with self._lock:
                    self._status = {**self._status, "failure": f"recording stopped: {msg[1]}",
                                    "error": msg[1]}
                    self._stopped = True
                    self._live[0] = 0.0
                continue
            # (the frames it wrote, msg[1], are not counted here: the ring's room is what
            # bounds the frames handed over and not yet written)
            _, _, status, detail, flushed_ago = msg
            with self._lock:
                self._status, self._detail = status, detail
                self._flushed = time.monotonic() - flushed_ago
                if status.get("failure") is not None:
                    self._stopped = True
                    self._live[0] = 0.0
        with self._lock:   # the child is gone: nothing waits on it any more
            if self._status.get("failure") is None and not self._closed:
                self._status = {**self._status, "failure": f"recording stopped: the recorder process "
                                                            f"exited writing {self.path}"}
            self._stopped = True
            self._live[0] = 0.0

    @property
    def failure(self) -> str | None:
        return self._status.get("failure")

    # ------------------------------------------------------------------ loop thread
    def _put(self, item: tuple) -> None:
        """``item`` for the pipe, in its place among the ring's records (the ring's head now,
        the polls and ticks kept written first)."""
        if self._pend:
            self._write_ring()
        if self._stopped:   # (set with every failure: the status thread, a stall)
            self._dropped_loop += 1
            return
        self._batch.append((self._head, time.time_ns(), item))

    def _hand_over(self) -> None:
        """The ring's head and the pipe's items since the last hand-over, in one pickle, to the
        child."""
        if self._pend:
            self._write_ring()
        self._handed = _perf_counter()
        if not self._batch and self._head == self._told:
            return
        batch, self._batch = self._batch, []
        head, self._told = self._head, self._head
        if self._stuck:
            self._dropped_loop += len(batch)
            self._sent_bearings = None
            return
        try:
            self._send_out(("items", head, batch))
        except (BrokenPipeError, OSError):
            self._dropped_loop += len(batch)
            self._sent_bearings = None   # (the child may not have the last ones)
        except (pickle.PicklingError, TypeError, AttributeError):
            # a record built by a function pickle cannot name (a test's engine): built here
            for pos, ns, item in batch:
                if item[0] == "tick":
                    item = ("rec", "tick", item[1], item[3](*item[2]))
                try:
                    self._send_out(("items", pos, [(pos, ns, item)]))
                except Exception:  # noqa: BLE001 - what cannot be sent is counted, never raised
                    self._dropped_loop += 1
                    self._sent_bearings = None
            try:
                self._send_out(("items", head, []))
            except OSError:
                pass

    def hand_over(self) -> None:
        """What the loop keeps handed to the child now (a run's loop over: the child writes it
        while the caller scores the run, rather than after its summary, at the close)."""
        if not self._closed:
            self._hand_over()

    def _send_out(self, obj: Any) -> None:
        """``obj`` to the child through the pipe (non-blocking: :func:`_send`'s framing), waiting
        while the pipe is full for at most :data:`STALL_S` of the child taking nothing; then
        the recording stops (:meth:`_stall`) and OSError (what was not sent is dropped)."""
        data = _dumps(obj)
        view = memoryview(_LEN.pack(len(data)) + data)
        since = None
        while view:
            try:
                view = view[os.write(self._out, view):]
                since = None
                continue
            except BlockingIOError:
                pass
            now = _perf_counter()
            if since is None:
                since = now
            elif now - since >= STALL_S:
                self._stall()
                raise OSError("the recorder process takes nothing")
            select.select([], [self._out], [], 0.05)

    def _stall(self) -> None:
        """The child took nothing for :data:`STALL_S` while the loop waited on it: the
        recording stops with that reason (the close kills the child)."""
        with self._lock:
            self._stuck = self._stopped = True
            self._live[0] = 0.0
            if self._status.get("failure") is None:
                self._status = {**self._status, "failure": (
                    f"recording stopped: the recorder process took nothing for {STALL_S:g} s "
                    f"writing {self.path} (stuck); killed at the close, the file left unfinished")}

    def _name(self, obj: Any) -> float:
        """The number of a mode or a tuple of keys in the ring, told to the child (through the
        pipe, in its place) the first time."""
        n = self._names[obj] = float(len(self._names))
        self._batch.append((self._head, 0, ("name", n, obj)))
        return n

    def _room(self, need: int) -> int:
        """Where in the shared memory a record of ``need`` bytes goes (it is written there, then
        :attr:`_head` moved past it), or -1: the recording stopped. A record is never split:
        one that would run past the ring's end starts at its start (a wrap mark before). Waits
        while the child has not read far enough (the ring full: it never drops). ValueError for
        a record larger than a quarter of the ring (it goes through the pipe)."""
        if need > RING_BYTES // 4:
            raise ValueError(f"a record of {need} bytes for a ring of {RING_BYTES}")
        head = self._head
        off = head & (RING_BYTES - 1)
        skip = RING_BYTES - off if off + need > RING_BYTES else 0
        if head + skip + need > self._limit:
            self._limit = _Q.unpack_from(self._ring, 0)[0] + RING_BYTES
            if head + skip + need > self._limit and not self._wait_room(head + skip + need):
                return -1
        if skip:
            _CODE.pack_into(self._ring, _RING_AT + off, _WRAP)
            self._head = head + skip
            return _RING_AT
        return _RING_AT + off

    def _wait_room(self, end: int) -> bool:
        """Waits until the child has read the ring up to ``end - RING_BYTES`` (False: the
        recording stopped or the child is gone first)."""
        self.ring_waits += 1
        self._hand_over()    # what it has to read
        tail, since = self._limit - RING_BYTES, _perf_counter()
        while True:
            if self._stopped or not self._reader.is_alive():
                return False
            time.sleep(0.0005)
            got = _Q.unpack_from(self._ring, 0)[0]
            self._limit = got + RING_BYTES
            if end <= self._limit:
                return True
            if got != tail:   # (the child reads on: no stall)
                tail, since = got, _perf_counter()
            elif _perf_counter() - since >= STALL_S:
                self._stall()
                return False

    def write(self, kind: str, t: float, payload: dict | None = None) -> None:
        """An engine record; an applied command that changes the configuration also records
        the configuration in force (:func:`core.recording.base.config_change`)."""
        from core.recording.base import config_change
        self._put(("rec", kind, t, payload))
        change = config_change(kind, t, payload, self._engine)
        if change is not None:
            self._put(("config", t, change))
        if kind in ("header", "summary"):
            self._hand_over()

    def _signature(self, classes: tuple) -> tuple | None:
        """A poll's sample classes (in order) as the ring holds them: (the name's number, the
        fields' getters, the Struct of the fields, their count); None if one is not a ring
        sample (the poll goes through the pipe)."""
        try:
            lay = [_LAYOUTS[c] for c in classes]
        except KeyError:
            sig = self._sigs[classes] = None
            return None
        n = sum(k for _, k, _ in lay)
        sig = self._sigs[classes] = (self._name(classes), tuple(g for g, _, _ in lay),
                                     struct.Struct(f"<{4 + n}d"), struct.Struct(f"<{36 + n}d"), 8 * n)
        return sig

    def inputs(self, t: float, samples: list, armed: bool) -> None:
        """One poll's samples, as received (the tap's poll keeps them so, in line), kept as
        they are until the next hand-over, when :meth:`_write_ring` writes them (module
        docstring)."""
        self._pend.append((samples, armed, t))

    def _poll_entry(self, samples: list, armed: bool, t: float) -> tuple | None:
        """A poll kept (:meth:`inputs`), at the hand-over: a poll of gyro, attitude, DVL and
        depth samples only (nearly every poll) returned as the ring writes it (its classes'
        :meth:`_signature`, t, armed, the samples), to go with its tick's record; any other
        through the pipe, with every Nth frame (its pixels into the ring), each once it has a
        place (the loop waits for the child: a run with no deadline drops nothing): None."""
        if self._stopped:
            self._frames_dropped += frame_count(samples)
            self._dropped_loop += 1
            return None
        classes = tuple(map(type, samples))
        sig = self._sigs.get(classes, 0)
        if sig == 0:
            sig = self._signature(classes)
        if sig is not None:
            return sig, t, 1.0 if armed else 0.0, samples
        keep, _, skipped = self.kept_frames(samples)
        keep = tuple([self._pixels_in_ring(s) if type(s) is M.SonarFrame else s for s in keep])
        self._put(("poll", t, bool(armed), keep, 0, skipped))   # (_pend empty: in its place)
        return None

    def write_tick(self, t: float, parts: tuple, to_record: Any) -> None:
        """The tick kept, as the engine hands it (after its poll: :meth:`inputs`); every
        ``2 * HAND_OVER_TICKS`` entries kept (a tick and its poll each one: some
        ``HAND_OVER_TICKS`` ticks) or ``HAND_OVER_S`` of wall time their numbers written into
        the ring (:meth:`_write_ring`) and the child told."""
        pend = self._pend
        pend.append((t, parts))
        self._to_record = to_record
        if len(pend) >= 2 * HAND_OVER_TICKS or _perf_counter() - self._handed >= HAND_OVER_S:
            self._hand_over()

    def _write_ring(self) -> None:
        """The polls and ticks kept, in order, into the ring: a tick's numbers with its poll's
        in one record (the child rebuilds the tick's record with
        :func:`core.recording.base.tick_record`, the samples by their classes); a poll with
        no tick after it alone; a tick the ring cannot hold as numbers (a value neither float
        nor None among the errors, a layout other than the engine's), or a poll with a field
        that is no number, built here and handed over through the pipe in its place. Written
        a batch at a time, so that this runs warm (module docstring). An entry that raises on
        its way (a record that cannot be built, a frame that cannot be handed over) is counted
        dropped (``records_dropped``, with its tick's poll if that was not written yet) and the
        rest go on: the tick that hands over never raises for the recording."""
        if self._filling is not None:   # (done long before: its ~8 MB take some ms)
            self._filling.join()
            self._filling = None
        pend = self._pend.copy()
        self._pend.clear()
        names, ring, to_record = self._names, self._ring, self._to_record
        poll = None
        for entry in pend:
            try:
                kind = len(entry)
                if kind == 3:   # a poll
                    if poll is not None:   # the one before it had no tick: alone
                        self._ring_poll(poll)
                        poll = None
                    poll = self._poll_entry(*entry)
                    continue
                if kind == 7:   # a stretch's loop call's ticks (StretchTap.ticks): after
                    if poll is not None:   # the poll before them (alone)
                        self._ring_poll(poll)
                        poll = None
                    entry[0].write(*entry[1:])
                    continue
                if kind == 4:   # a fix, through the pipe after the poll before it (alone)
                    if poll is not None:
                        self._ring_poll(poll)
                        poll = None
                    fix, its_record = entry[0], entry[1]
                    try:   # the engine's own record: made by the child from the fix's numbers
                        item = (("fix", fix.t, fix_numbers(fix)) if its_record is fix_record
                                else ("rec", "fix", fix.t, its_record(fix)))
                    except Exception:  # noqa: BLE001 - as the writer thread: counted, never raised
                        self._dropped_loop += 1
                        continue
                    self._put(item)
                    continue
                if self._stopped:
                    self._dropped_loop += 1 if poll is None else 2
                    poll = None
                    continue
                t, parts = entry
                try:
                    mode, counts, est, tau, errors = parts
                    e0, e1, e2, e3 = ev = errors.values()
                    if type(e0) is float and type(e1) is float and type(e2) is float and type(e3) is float:
                        none = 0.0
                    else:
                        none = 0
                        for i, v in enumerate(ev):
                            if v is None:
                                none |= 1 << i
                            elif type(v) is not float:
                                raise TypeError(v)
                        e0, e1, e2, e3 = (0.0 if v is None else v for v in ev)
                        none = float(none)
                    m = names.get(mode)
                    if m is None:
                        m = self._name(mode)
                    ekeys = tuple(errors)
                    ek = names.get(ekeys)
                    if ek is None:
                        ek = self._name(ekeys)
                    e = (1.0, *_estimate_fields(est)) if est is not None else _NO_ESTIMATE
                    if poll is None:
                        off = self._room(288)
                        if off < 0:
                            self._dropped_loop += 1
                            continue
                        _TICK_HEAD.pack_into(ring, off, _TICK, t, m, ek, *counts, *e, *tau,
                                             e0, e1, e2, e3, none, *_NO_POLL)
                        self._head += 288
                    else:
                        (num, getters, _, row, nbytes), pt, armed, samples = poll
                        off = self._room(288 + nbytes)
                        if off < 0:
                            self._dropped_loop += 2
                            poll = None
                            continue
                        row.pack_into(ring, off, _TICK, t, m, ek, *counts, *e, *tau, e0, e1, e2, e3,
                                      none, num, pt, armed, *_chain(map(_fields_of, getters, samples)))
                        self._head += 288 + nbytes
                        poll = None
                except (TypeError, ValueError, AttributeError, struct.error):
                    if poll is not None:   # its poll first, alone (or through the pipe)
                        self._ring_poll(poll)
                        poll = None
                    # (self._batch: a wait for the ring's room hands the batch over, and a new one begins)
                    self._batch.append((self._head, 0, ("tick", t, (to_record(*parts),), _built)))
            except Exception:  # noqa: BLE001 - as the writer thread: counted, never raised
                self._dropped_loop += 1 if poll is None else 2   # (a poll not yet written too)
                poll = None
        if poll is not None:   # (a hand-over between a poll and its tick: an item of the pipe)
            self._ring_poll(poll)

    def _ring_poll(self, poll: tuple) -> None:
        """A ring poll (:meth:`_poll_entry`) written into the ring alone, with no tick's record
        (a poll with a field that is no number through the pipe, in its place)."""
        (num, getters, row, _, nbytes), pt, armed, samples = poll
        try:
            off = self._room(32 + nbytes)
            if off < 0:
                self._dropped_loop += 1
                return
            row.pack_into(self._ring, off, _POLL, num, pt, armed,
                          *_chain(map(_fields_of, getters, samples)))
        except (TypeError, ValueError, struct.error):   # no number, or too long: the pipe
            self._batch.append((self._head, 0, ("poll", pt, armed != 0.0, tuple(samples), 0, 0)))
            return
        self._head += 32 + nbytes

    #: a stretch driver taps this recorder (:meth:`stretch_tap`): the engine hands out its
    #: kits with the recorder on (``Engine._kit_inputs_hold``)
    stretch_tap_open = False

    def hand_over_due(self, ticks: int) -> bool:
        """Whether what is kept goes to the child now: ``ticks`` (a stretch's, kept in the
        ring) at least ``HAND_OVER_TICKS``, or ``HAND_OVER_S`` of wall time since the last."""
        return ticks >= HAND_OVER_TICKS or _perf_counter() - self._handed >= HAND_OVER_S

    def stretch_tap(self, ticks: int, rows_per_tick: int) -> Any:
        """The tap of a recorded run's stretches (:class:`core.recording.stretch_tap.StretchTap`:
        their ticks recorded from the kits' arrays, exactly as the per-tick path records them),
        for a stretch of at most ``ticks`` ticks of at most ``rows_per_tick`` sample rows each;
        :attr:`stretch_tap_open` set until :meth:`stretch_tap_done`."""
        from core.recording import stretch_tap as ST
        # (the ring's layout as the tap writes it is this module's: checked where both are seen)
        assert (_TICK, _POLL, _WRAP, _RING_AT, _TICK_HEAD.size, _POLL_HEAD.size) == (
            ST._TICK, ST._POLL, ST._WRAP, 8 * ST._RING_AT8, 8 * ST._HEAD_N, 32)
        tap = ST.StretchTap(self, ticks, rows_per_tick, RING_BYTES)
        self.stretch_tap_open = True
        return tap

    def warm(self) -> None:
        """The stretch tap's compiled writers loaded now, before the loop is timed (a run's
        caller, as ``core.clock.warm_engine``; ``core.recording.stretch_tap.warm``): not at
        the loop's first hand-over and first broken tick (~10 ms and ~1 000 minor faults)."""
        from core.recording import stretch_tap as ST
        ST.warm()

    def stretch_tap_done(self, tap: Any) -> None:
        """The stretch driver's run over: the engine's kits refused again while recording."""
        self.stretch_tap_open = False
        tap.close()

    def write_fix(self, fix: Any, to_record: Any) -> None:
        """A wall fix (frozen) kept, in its place among the polls and ticks, handed over through
        the pipe at the hand-over (:meth:`_write_ring`): the engine's own record
        (``core.recording.base.fix_record``) as the fix's numbers (``fix_numbers``), from
        which the child makes it (``fix_record_of``: ``_take_batch``); any other
        ``to_record`` built here, as the writer thread builds it."""
        self._pend.append((fix, to_record, None, None))

    def _pixels_in_ring(self, frame: M.SonarFrame) -> Any:
        """``frame`` with its pixels written into the ring (the frame as it is, pixels and all,
        if they are no array or larger than a quarter of the ring: the pipe takes it)."""
        image = frame.image
        if type(image) is not _ndarray or image.nbytes > RING_BYTES // 4 - 64 or self._stopped:
            return frame
        image = _contiguous(image)
        n = image.nbytes
        need = _PIXELS_HEAD.size + ((n + 7) & ~7)
        off = self._room(need)
        if off < 0:
            return frame
        _PIXELS_HEAD.pack_into(self._ring, off, _PIXELS, n)
        self._ring[off + _PIXELS_HEAD.size:off + _PIXELS_HEAD.size + n] = image.data.cast("B")
        at = self._head
        self._head += need
        state = list(_frame_state(frame))
        state[_IMAGE_AT] = None
        b, same = frame.bearings, False
        if type(b) is _ndarray:   # the bearings left out when the child has them already
            key = (b.dtype.str, b.shape, b.tobytes())
            if key == self._sent_bearings:
                state[_BEARINGS_AT], same = None, True
            else:
                self._sent_bearings = key
        return _PixelsInRing(at, type(frame), tuple(state), image.shape, image.dtype.str, same)

    def health(self, t: float, health: dict) -> None:
        """The link health, recorded when a flag (stale, connected, detail) changes."""
        key = tuple((n, h.stale, h.connected, h.detail) for n, h in health.items())
        if key != self._health_key:
            self._health_key = key
            self._put(("health", t, dict(health)))

    _good_key: Any = None   # the last health key found every device's good one

    def health_quiet(self) -> bool:
        """Whether a health check the link finds good records nothing here: the health last
        recorded every device's good key (``(name, False, True, "")`` of each: :meth:`health`
        records none now) and the recorder's own row fresh (no failure). The tap's quick check
        (``_Tap.health_ok``) and a stretch's compiled one (``StretchTap.health_quiet``)."""
        key = self._health_key
        if key is not self._good_key:
            if not key or not all(s is False and c is True and d == "" for _, s, c, d in key):
                return False
            self._good_key = key
        return self.failure is None

    def tap(self, link: Any) -> Any:
        """``link`` with everything the engine polls from it recorded (give the engine this)."""
        return _Tap(link, self)

    def attach(self, engine: Any, source: dict | None = None) -> None:
        """Record the engine's whole configuration now (and after every applied change) and
        its whole state (core.engine.state), as the writer thread's recorder does; the
        configuration's record without its last field, the software's version, which the
        child adds (``"config_start"``: :func:`core.recording.child._take_batch`; this process
        imports none of the writer's modules, nor ``importlib.metadata``)."""
        from core.recording.base import start_config, start_state
        self._engine = engine
        if self._anchor is None:
            self._anchor = (time.time_ns(), float(engine.t))
            self._send_out(("anchor", self._anchor))
        self._put(("config_start", engine.t, start_config(engine, source, self._anchor, True)))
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
        with self._lock:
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
        self._closed = self._stopped = True
        if not self._stuck:
            try:
                self._send_out(("close",))
            except OSError:
                pass
        if self._stuck:   # (a child that took nothing for STALL_S, or the close's own wait)
            self._proc.kill()
        try:
            self._proc.stdin.close()
        except OSError:
            pass
        # the child's reports to their end: its "done" (the file finished) and its pipe closed,
        # or its exit (killed, failed, or a child from before "done")
        self._reader.join()
        self._reap()
        if self._filling is not None:
            self._filling.join()
        self._ring.close()

    _child_done: float | None = None   # the child's CPU, s, as it said the file finished

    def _reap(self) -> None:
        """The child's exit waited for (its exit code, :attr:`child_cpu_s` from ``os.wait4``);
        a child that said the file is finished (:attr:`_child_done`) is not: its exit (its
        memory torn down, some ms) is reaped by a thread of its own, its exit code the 0 a
        finished child exits with, its CPU what it said."""
        done = self._child_done
        try:
            pid, code, ru = os.wait4(self._proc.pid, 0 if done is None else os.WNOHANG)
        except ChildProcessError:
            self._proc.wait()
            return
        if pid:
            self._proc.returncode = os.waitstatus_to_exitcode(code)
            #: CPU time the child used, s (user + system): what writing the recording cost
            self.child_cpu_s = ru.ru_utime + ru.ru_stime
            return
        self._proc.returncode, self.child_cpu_s = 0, done
        threading.Thread(target=_wait_gone, args=(self._proc.pid,), name="core-recorder-reap",
                         daemon=True).start()

    def __enter__(self) -> "ProcessRecorder":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class _Tap(TapLink):
    """The lockstep recorder's link tap: everything but the polls and the health is the link's
    own, looked up once (its methods, ``now`` among them: no clock note as a tick begins, the
    writer thread's pacing, which a child has no use for; ``armed`` through a C getter); a
    poll's time is the engine's (``Engine.t``, the link's ``now()`` of that tick)."""

    armed = property(operator.attrgetter("_link.armed"))

    def __init__(self, link: Any, recorder: "ProcessRecorder") -> None:
        super().__init__(link, recorder)
        self.now = link.now
        self._pend = recorder._pend   # (the one list, never replaced: _write_ring empties it)

    def __getattr__(self, name: str) -> Any:
        value = getattr(self._link, name)
        if inspect.ismethod(value) and value.__self__ is self._link:
            self.__dict__[name] = value   # a method of the link: the next look-up finds it here
        return value

    def _time(self) -> float:
        eng = self._rec._engine
        return eng.t if eng is not None else self._link.now()

    def health_ok(self) -> bool | None:
        """The engine's quick health check (``Watchdog._link_problem``) through the tap: True
        only when :meth:`health` would find nothing and record nothing: the link's own
        ``health_ok()`` True (every device fresh, connected, no detail: the key
        ``(name, False, True, "")`` of each), the health the recorder last recorded that same
        key (so it records none now) and the recorder's row fresh (no failure). Else False
        (or None: a link without it), and the watchdog reads :meth:`health` as before."""
        quick = getattr(self._link, "health_ok", None)
        if quick is None:
            return None
        ok = quick()
        if ok is not True:
            return ok
        return self._rec.health_quiet()

    def poll(self) -> list:
        """The link's samples, kept as they are for the next hand-over
        (:meth:`ProcessRecorder.inputs`, in line: the recorder's work is done a batch at a time)."""
        link = self._link
        samples = link.poll()
        eng = self._rec._engine
        self._pend.append((samples, link.armed, eng.t if eng is not None else link.now()))
        return samples
