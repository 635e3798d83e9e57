"""The live MCAP recorder: the loop thread only queues, a writer thread encodes and writes.

:class:`McapRecorder` takes the engine's records (the :class:`core.recording.EngineRecorder`
interface: ``write``, ``write_tick``, ``write_fix``) and, through :meth:`McapRecorder.tap`,
everything the engine polls from its link (each sample and frame as received, in order, and the link
health when a flag changes). The loop thread puts references on a queue and returns; the
writer thread turns them into JSON messages (:mod:`core.recording.schemas`) and writes them
with the ``mcap`` package's writer.

Never stalls the loop: the queue is bounded. At most ``max_pending_frames`` sonar frames wait
to be written; a frame beyond that is dropped and counted (``frames_dropped``), and beyond
``max_pending`` queued items any record is dropped and counted (``records_dropped``). The
counts show in the link health as device ``recorder`` (``decode_errors`` = items dropped,
``detail`` = file, size, drops): the console's link panel shows them.

Out of the loop's way twice: the loop thread only hands references over (the tick record and
the fix record are built in the writer thread from the engine's own values), and the writer
thread does its work, which mostly holds the GIL (JSON, the mcap writer), while the loop is
idle: the tap notes when each tick starts and ends (two clock reads a tick), and the writer
starts an item only from ``WINDOW_OPEN_S`` after a tick ended to ``WINDOW_SHARE`` of the
loop's period after it began, so the GIL is not taken from a tick in progress; it wakes (for
a batch, or to look again at a tick still running) no earlier than ``TICK_SHARE`` of the
period after a tick began, when nearly any tick, a frame's too, is over. A loop that
shows no such idle time (lockstep at full speed) is not waited for; nor is any loop for longer
than ``MAX_DEFER_S`` at a time.

Crash-safe: the chunk in progress is closed and handed to the operating system at least every
``flush_s`` (0.5 s, checked every ``BATCH_S`` 0.1 s) of wall time, so a core killed with SIGKILL
leaves a file whose complete chunks the official reader reads (a stream read: the file has no
summary or footer; :mod:`core.recording.reader`) with at most ``flush_s`` plus the queue's
backlog lost. A clean :meth:`close` writes the summary and footer (an indexed, seekable file).
While the file is written its marker ``X.mcap.recording`` is locked
(:class:`core.recording.recover.RecordingLock`); a clean close removes it, so a marker left
unlocked names a recording to finish (``sonarservo recover``, or the core's next start).

Times: each message carries its core time (``t``, s) where its schema has room for it (every
``sonarservo.*`` message; a Foxglove message's core time is its neighbour's: the image's in the
``/sonarservo/in/sonar`` after it, the scene's in the ``/sonarservo/fix`` before it, a log's in
its journal record). Log and publish times, and the Foxglove messages' ``timestamp``, are the
wall clock in ns since the epoch: when the loop thread handed the message's item over (one
clock read per item, ``_put``), all of a poll's samples at the poll's. A recorder with no
deadline (``lossless``: a lockstep run, an import) has no wall clock of its own to keep: its
log times are the core time put on the calendar at the recording's start (``clock`` in the
start configuration: ``wall_ns`` at core time ``t``), keeping the simulated time scale.

A file that cannot be written (a full disk: ``OSError`` ENOSPC) stops the recording, never the
loop: :attr:`McapRecorder.failure` says so ("recording stopped: disk full (ENOSPC) writing F;
last good sample at t = ... s", the core time of the last message in a chunk the operating
system took), the recorder's health row turns stale with that detail (the engine alerts it),
everything the loop hands over from then on is dropped and counted, and :meth:`close` closes
the file without raising; the marker stays, so the file is finished once there is room.
"""
from __future__ import annotations

import bisect
import errno
import math
import os
import platform
import queue
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from core import messages as M
from core.jsonable import jsonable
from core.recording import build as X
from core.recording import cdr, codec
from core.recording.base import (EngineRecorder, FrameSelection, TapLink, frame_count, frames_in,  # noqa: F401
                                 config_change, start_config as base_start_config, start_state)
from core.recording import schemas as S

_isfinite = math.isfinite

FLUSH_S = 0.5
BATCH_S = 0.1   # the writer thread wakes this often and writes what is queued
MAX_PENDING_FRAMES = 8
MAX_PENDING = 200_000
WINDOW_OPEN_S = 0.001   # the writer works from this long after a tick ended (the loop's own after-tick work) ...
WINDOW_SHARE = 0.5      # ... to this share of the loop's period after the tick began
TICK_SHARE = 0.25       # a tick is taken to last this share of the period before the writer looks again
MAX_DEFER_S = 0.05      # and waits no longer than this for such a window
RATE_WINDOW_S = 2.0     # the health row's rate: messages written per second over this long
CHUNK_BYTES = 1 << 20   # a chunk is closed once its records pass this size (or every flush_s)
_clock, _sleep = time.perf_counter, time.sleep  # the writer's pacing (tests inject a clock)
_open_output = open  # how the file is opened (a test gives a simulated full disk)
_STOP = object()   # what a recorder's close queues: the worker drains up to it and ends


#: the sonarservo package's version, looked up once (``importlib.metadata``, ~20 ms) or handed
#: over: the lockstep recorder's child is given its parent's (core.recording.process)
_SONARSERVO_VERSION: str | None = None


def software_version() -> dict:
    """The software that wrote a recording."""
    global _SONARSERVO_VERSION
    if _SONARSERVO_VERSION is None:
        try:
            from importlib.metadata import version
            _SONARSERVO_VERSION = version("sonarservo")
        except Exception:  # noqa: BLE001 - not installed: a source tree
            _SONARSERVO_VERSION = "unknown"
    return {"sonarservo": _SONARSERVO_VERSION, "python": platform.python_version(), "numpy": np.__version__}


def start_config(engine: Any, source: dict | None, anchor: tuple[int, float], lossless: bool) -> dict:
    """The ``/sonarservo/config`` message at the start (:func:`core.recording.base.start_config`),
    the software's version (:func:`software_version`) its last field."""
    return {**base_start_config(engine, source, anchor, lossless), "version": software_version()}


class LoopPaced:
    """Work done off the loop thread in the loop's idle window (module docstring): the tick
    timing the tap and ``write_tick`` note (``_tick_prev``, ``_tick_start``, ``_tick_end``,
    perf_counter s) and the waits on it. The MCAP recorder's and the live Foxglove view's
    (:mod:`core.foxglove_live`) one home."""

    lossless = False
    _tick_prev = _tick_start = _tick_end = 0.0

    def tick_began(self) -> None:
        """A tick begins (the link tap's ``now``, :class:`core.recording.base.TapLink`): noted."""
        self._tick_prev, self._tick_start = self._tick_start, _clock()
    _stopping = False   # the close's mark was drained: the worker's last batch
    _q: queue.SimpleQueue
    _pending = 0

    def _drained(self) -> Any:
        """The items queued so far, each as ``(wall ns the loop handed it over, item)``, until
        the queue is empty or the close's mark (:attr:`_stopping` then): the worker's drain,
        the one home of the MCAP writer's and the live view's. A worker that stops taking
        items (``break``) leaves the rest queued for its next batch."""
        while True:
            try:
                entry = self._q.get_nowait()
            except queue.Empty:
                return
            if entry is _STOP:
                self._stopping = True
                return
            self._pending -= 1
            yield entry

    def _await_window(self) -> None:
        """Wait (at most ``MAX_DEFER_S``) until the loop is idle: its last tick ended at least
        ``WINDOW_OPEN_S`` ago and the next is not due for a while (module docstring)."""
        if self.lossless:
            return  # a loop with no deadline: nothing to keep clear of
        give_up = _clock() + MAX_DEFER_S
        while True:
            now = _clock()
            t0, t1, prev = self._tick_start, self._tick_end, self._tick_prev
            period = t0 - prev
            if self.lossless or prev <= 0.0 or t1 <= 0.0 or now >= give_up:
                return  # a loop with no deadline, or no tick timing yet (no tap): nothing to keep clear of
            if t1 >= t0:  # tick over: the window is [t1 + open, t0 + share * period]
                if t0 + WINDOW_SHARE * period <= t1 + WINDOW_OPEN_S:
                    return  # a loop with no idle time (unpaced lockstep): no deadline to protect
                if now >= t1 + WINDOW_OPEN_S:
                    if now <= t0 + WINDOW_SHARE * period:
                        return
                    wake = t0 + period + (t1 - t0) + WINDOW_OPEN_S  # the next tick's window
                    if wake <= now:
                        return  # the next tick is overdue: the loop stopped or stalled
                else:
                    wake = t1 + WINDOW_OPEN_S
            else:  # a tick in progress (t1 ended the one begun at prev)
                if prev + WINDOW_SHARE * period <= t1 + WINDOW_OPEN_S or now - t0 > period:
                    return  # no idle time before it, or it overran its period: not a paced loop now
                # looking again takes the GIL from the tick: once, when nearly any tick is over
                wake = t0 + max(t1 - prev + WINDOW_OPEN_S, TICK_SHARE * period)
                if wake <= now:
                    wake = now + TICK_SHARE * period
            _sleep(min(max(wake - now, 0.0005), give_up - now))

    def _batch_wake(self, after: float) -> float:
        """When to wake for the next batch: the loop's first idle window (as predicted from its
        last tick) from ``after`` on, so that waking takes the GIL from no tick; ``after``
        itself when the loop shows no regular idle time."""
        t0, t1, prev = self._tick_start, self._tick_end, self._tick_prev
        period = t0 - prev
        if self.lossless or prev <= 0.0 or t1 < t0 or t0 + WINDOW_SHARE * period <= t1 + WINDOW_OPEN_S:
            return after
        # the window of this period, and of the k-th next one k periods on (opening late enough
        # for a longer tick, a frame's, to be over)
        first = t0 + max(t1 - t0 + WINDOW_OPEN_S, TICK_SHARE * period)
        return first + max(0, math.ceil((after - first) / period)) * period


class McapRecorder(LoopPaced, FrameSelection, EngineRecorder):
    """A trial recording written live as MCAP (the sonar images as PNG, :attr:`png_images`).

    Parameters
    ----------
    path : str or Path
        The ``.mcap`` file (created or truncated).
    frame_every : int
        Record every Nth sonar frame (1 = all, 0 = none); replay needs all of them.
    max_pending_frames, max_pending : int
        Queue bounds (module docstring).
    flush_s : float
        Longest wall time between chunk flushes, s.
    lossless : bool
        Wait for room instead of dropping a frame: for lockstep runs and imports only, whose
        loop has no deadline (``sonarservo run``); a real-time core drops and counts.
    lock : core.recording.recover.RecordingLock or None
        The file's lock if already taken (None: taken here).
    """

    #: the sonar image as PNG (``foxglove.CompressedImage``, encoded without the GIL), else raw
    #: (``foxglove.RawImage``: the lockstep run's process recorder, core.recording.process)
    png_images = True
    #: the tick, the poll and the DVL, gyro, attitude and depth samples as CDR (``ros2msg``
    #: schemas, ``S.RECORDING_FORMAT`` 2); False: every message JSON, as recordings before them
    #: (format 1: the JSON encoders kept for it, and a test's reference for the CDR path)
    cdr_messages = True
    #: written by a writer thread of its own (the loop only queues); False: by whoever feeds it,
    #: in that thread, item by item (:meth:`_write_item`, :meth:`_after_batch`): the lockstep
    #: run's child process (core.recording.process), which has nothing else to do
    threaded = True

    def __init__(self, path: str | Path, frame_every: int = 1, max_pending_frames: int = MAX_PENDING_FRAMES,
                 max_pending: int = MAX_PENDING, flush_s: float = FLUSH_S, lossless: bool = False,
                 lock: Any = None) -> None:
        from core.recording.mcapfile import ChunkedWriter
        from core.recording.recover import RecordingLock
        self.path = str(path)
        if int(frame_every) < 0:
            raise ValueError(f"frame_every: {frame_every} must be >= 0 (0 = no frames)")
        # refuses a file another core writes, or one unfinished (``lock``: one already taken,
        # handed over by the process that took it: core.recording.process)
        self._lock = lock if lock is not None else RecordingLock(self.path)
        try:
            self._fh = _open_output(self.path, "wb")
        except OSError as exc:
            self._lock.release(finished=True)
            raise ValueError(f"--record: cannot open {self.path!r} for writing: {exc}") from None
        self.frame_every = int(frame_every)
        self.lossless = bool(lossless)
        self.max_pending_frames, self.max_pending, self.flush_s = max_pending_frames, max_pending, flush_s
        # lz4: fast enough for a 768 kB frame every 0.5 s in the writer thread; the mcap
        # package's layout, its records packed at once (core.recording.mcapfile). Chunks of
        # CHUNK_BYTES: a lockstep run fills 8 MB ones (its 0.5 s of wall time is a minute of
        # data), whose joining and LZ4 ran out of the processor's cache (1.5 against 0.9 ms per
        # simulated s for a paper-calm run's 51 MB; docs/PERFORMANCE.md)
        self._w = ChunkedWriter(self._fh, chunk_size=None, compression="lz4")   # closed by _msgs and _flush
        self._w.start(profile="", library=f"sonarservo {software_version()['sonarservo']}")
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._pending = 0            # items queued (approximate: += in the loop, -= in the writer)
        self._pending_frames = 0
        self._frame_n = 0
        self.frames_dropped = 0
        self._dropped_loop = 0       # items the loop thread did not queue (queue full, closed, failed)
        self._dropped_writer = 0     # items the writer could not write (a bad record; after a failure)
        self.frames = 0
        #: messages and bytes of message data in chunks handed to the operating system
        self.messages = 0
        self.bytes = 0
        self._built = self._built_bytes = 0   # ... and in the chunk in progress
        self._built_t: float | None = None    # the latest core time in the chunk in progress
        self._status_rows = 0                 # the recorder's own status rows built
        self._made = 0                        # messages built, ever (the rate)
        self._rate_win: deque = deque()       # (monotonic s, _made), a point per batch
        self.rate_hz = 0.0
        #: core time of the last message in a chunk handed to the operating system, s
        self.last_good_t: float | None = None
        #: messages built but lost with the chunk that could not be written
        self.messages_lost = 0
        #: why the recording stopped (the file cannot be written), else None
        self.failure: str | None = None
        self.error: str | None = None
        #: (wall ns, core s) at the recording's start: log time = wall + (t - core) (module docstring)
        self._anchor: tuple[int, float] | None = None
        self._last_ns = 0
        self._item_ns: int | None = None      # when the item being written was handed over
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq = 0
        self._engine: Any = None
        self._health_key: Any = None
        self._last_flush = time.monotonic()
        # the loop's tick timing (perf_counter, set by the tap and write_tick): when the writer may work
        self._tick_prev = self._tick_start = self._tick_end = 0.0
        self._detail_cache: tuple | None = None
        self._closed = False
        self._tf_done = False                 # the view's frame transform written (the first message)
        self._last_status = time.monotonic()  # the recorder's last status row
        self._thread: threading.Thread | None = None
        if self.threaded:
            self._thread = threading.Thread(target=self._run, name="core-recorder", daemon=True)
            self._thread.start()

    # ------------------------------------------------------------------ loop thread (cheap)
    @property
    def records_dropped(self) -> int:
        """Records not written: not queued (queue full, closed, the recording stopped) or not
        writable (a bad record, or queued when the recording stopped)."""
        return self._dropped_loop + self._dropped_writer

    def _put(self, item: tuple) -> bool:
        if self._pending >= self.max_pending or self._closed or self.failure is not None:
            self._dropped_loop += 1
            return False
        self._pending += 1
        self._q.put((time.time_ns(), item))  # when the loop handed it over: its log time (module docstring)
        return True

    def write(self, kind: str, t: float, payload: dict | None = None) -> None:
        """An engine record (:class:`core.recording.EngineRecorder`); an applied command
        that changes the configuration also records the configuration in force."""
        self._put(("rec", kind, t, payload))
        change = config_change(kind, t, payload, self._engine)
        if change is not None:
            self._put(("config", t, change))

    def write_tick(self, t: float, parts: tuple, to_record: Any) -> None:
        """The tick's record, at the end of the tick: ``to_record(*parts)`` builds it in the
        writer thread (``parts``: values the engine no longer changes)."""
        self._tick_end = _clock()
        self._put(("tick", t, parts, to_record))

    def write_fix(self, fix: Any, to_record: Any) -> None:
        """A wall fix (frozen): ``to_record(fix)`` builds its record in the writer thread."""
        self._put(("fix", fix, to_record))

    def inputs(self, t: float, samples: list, armed: bool) -> None:
        """One poll's samples, as received (the tap calls it): every Nth frame, each while the
        queue has room for it (:meth:`_frame_place`)."""
        if self.failure is not None:  # the recording stopped: nothing more is written, all counted
            self.frames_dropped += frame_count(samples)
            self._dropped_loop += 1
            return
        keep, dropped, skipped = self.kept_frames(samples)
        self._put(("poll", t, bool(armed), keep, dropped, skipped))

    def _frame_place(self) -> bool:
        """A place in the queue for a frame; a lossless recorder (no deadline: lockstep) waits
        for the writer, a real-time one drops the frame and counts it."""
        while self.lossless and self._pending_frames >= self.max_pending_frames:
            time.sleep(0.002)
        if self._pending_frames >= self.max_pending_frames:
            self.frames_dropped += 1
            return False
        self._pending_frames += 1
        return True

    def health(self, t: float, health: dict) -> None:
        """The link health, recorded when a flag (stale, connected, detail) changes."""
        key = tuple((n, h.stale, h.connected, h.detail) for n, h in health.items())
        if key != self._health_key:
            self._health_key = key
            self._put(("health", t, dict(health)))

    def tap(self, link: Any) -> "TapLink":
        """``link`` with everything the engine polls from it recorded (give the engine this)."""
        return TapLink(link, self)

    def attach(self, engine: Any, source: dict | None = None) -> None:
        """Record the engine's whole configuration now (and after every applied change);
        ``source``: the scenario or link file (name, text), seed and the like."""
        self._engine = engine
        if self._anchor is None:
            self._anchor = (time.time_ns(), float(engine.t))
        self._put(("config", engine.t, start_config(engine, source, self._anchor, self.lossless)))
        state = start_state(engine)
        if state is not None:
            self._put(("state", engine.t, state))

    def link_health(self) -> M.LinkHealth:
        """The recorder as a link health row (``recorder``): ``rate_hz`` messages recorded
        (put into the file's chunks) per second over the last ``RATE_WINDOW_S``, ``age_s`` since the last chunk the operating
        system took, drops as ``decode_errors``; stale once the recording stopped
        (:attr:`failure`, the detail)."""
        drops = self.frames_dropped + self.records_dropped
        return M.LinkHealth("recorder", self.rate_hz, time.monotonic() - self._last_flush,
                            drops, stale=self.failure is not None, connected=True, detail=self._detail())

    def _detail(self) -> str:
        """The health row's text; the writer thread refreshes it after each batch, so the loop
        formats it only when a drop or an error came since."""
        key = (self.bytes, self.frames_dropped, self.records_dropped, self.failure)
        cached = self._detail_cache
        if cached is not None and cached[0] == key:
            return cached[1]
        name = os.path.basename(self.path)
        detail = (f"{name} {key[0] / 1e6:.1f} MB, {key[1]} frames dropped"
                  + (f", {key[2]} records dropped" if key[2] else ""))
        if key[3]:
            detail = key[3]
        self._detail_cache = (key, detail)  # one assignment: the two threads never see half of it
        return detail

    def status(self) -> dict:
        """The counters: ``messages`` and ``bytes`` written (in chunks the operating system
        took), drops, ``rate_hz``, ``last_good_t`` (core s), ``failure`` and ``error``."""
        return {"path": self.path, "bytes": self.bytes, "messages": self.messages, "frames": self.frames,
                "frames_dropped": self.frames_dropped, "records_dropped": self.records_dropped,
                "pending": self._pending, "rate_hz": self.rate_hz, "last_good_t": self.last_good_t,
                "messages_lost": self.messages_lost, "failure": self.failure, "error": self.error}

    def close(self) -> None:
        """Write what is queued, the summary and the footer; idempotent. Never raises: a file
        that cannot be finished (:attr:`failure`) is closed as it is and its marker kept."""
        if self._closed:
            return
        self._closed = True
        if self._thread is not None:
            self._q.put(_STOP)
            self._thread.join()
        else:   # fed in the caller's thread: what was written goes to the operating system
            self._flush()
        if self.failure is None:
            try:
                self._w.finish()
                self._fh.flush()
                os.fsync(self._fh.fileno())
            except OSError as exc:
                self._fail(exc, "its summary at close")
            except Exception as exc:  # noqa: BLE001 - a writer error: the file stays unfinished
                self.failure = self.error = f"recording not finished: {type(exc).__name__}: {exc} ({self.path})"
        try:
            self._fh.close()
        except OSError:
            pass  # the buffer the disk did not take: the chunks before it are in the file
        self._lock.release(finished=self.failure is None)

    def __enter__(self) -> "McapRecorder":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ------------------------------------------------------------------ writer thread
    def _channel(self, topic: str, schema: dict) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            name, encoding, data, message_encoding = S.schema_record(schema)
            if name not in self._schemas:
                self._schemas[name] = self._w.register_schema(name=name, encoding=encoding, data=data)
            cid = self._channels[topic] = self._w.register_channel(
                topic=topic, message_encoding=message_encoding, schema_id=self._schemas[name])
            if topic == S.IMAGE_TOPIC:
                # a sonar image's base64 (or PNG) does not compress: LZ4 bought 0.3 % of it for
                # most of its time (docs/PERFORMANCE.md), so each goes in a chunk of its own (_msgs)
                self._w.uncompressed(cid)
        return cid

    def _log_ns(self, t: float | None) -> int:
        """The log time of a message at core time ``t``: the wall clock, ns since the epoch,
        at which the loop handed its item over; for a loop with no deadline (``lossless``:
        lockstep, an import) the start's wall clock plus core time (module docstring). A
        message with no finite time takes the one before's."""
        if not self.lossless and self._item_ns is not None:
            return self._item_ns
        if t is None or not math.isfinite(t):
            return self._last_ns
        if self._anchor is None:  # no engine attached (yet): the calendar from the first message
            self._anchor = (time.time_ns(), float(t))
        self._last_ns = log_time_ns(self._anchor, t, self._last_ns)
        return self._last_ns

    def _count_built(self, k: int, nbytes: int, latest: float | None) -> None:
        """``k`` messages of ``nbytes`` bytes written into the chunk in progress, the latest
        finite core time among them ``latest`` (None: none), counted (their sequence numbers
        are the caller's)."""
        self._made += k
        self._built += k
        self._built_bytes += nbytes
        if latest is not None and (self._built_t is None or latest > self._built_t):
            self._built_t = latest

    def _msg(self, topic: str, schema: dict, t: float, msg: dict, ns: int | None = None) -> None:
        """One message written (:meth:`_msgs`)."""
        self._msgs(((topic, schema, t, msg, ns),))

    def _msgs(self, messages: Any) -> None:
        """Messages ``(topic, schema, t, msg, ns)`` (:func:`item_messages`'), each written into
        the chunk in progress as it comes, with the next sequence number (``ns`` None: the log
        time of core time ``t``; ``msg`` a dict or its JSON, :func:`message_bytes`): an item's
        messages in one loop, the writer's and the counters' names looked up once. The chunk
        is closed here past ``CHUNK_BYTES`` and around a sonar image (in one of its own,
        uncompressed), so that what is counted written is what the file holds."""
        w = self._w
        add, channels, log_ns, finite = w.add_message, self._channels, self._log_ns, math.isfinite
        count = self._count_built
        image = S.IMAGE_TOPIC
        for topic, schema, t, msg, ns in messages:
            if ns is None:
                ns = log_ns(t)
            data = msg if msg.__class__ is bytes else message_bytes(msg)
            cid = channels.get(topic)
            if cid is None:
                cid = self._channel(topic, schema)
            if topic == image:
                self._chunk_out()   # the image in a chunk of its own (``_channel``)
            seq = self._seq
            add(cid, ns, data, ns, seq)
            self._seq = seq + 1
            count(1, len(data), float(t) if t is not None and finite(t) else None)
            if topic == S.SONAR_TOPIC:
                self.frames += 1
            if topic == image or w.size > CHUNK_BYTES:
                self._chunk_out()

    def write_encoded(self, msgs: list, ends: list) -> None:
        """Messages already encoded, ``(topic, schema, t, data)`` (``data`` bytes) of
        ``len(ends)`` items (the item ``i``'s messages end before ``msgs[ends[i]]``), written as
        :meth:`_write_item` of each item would write them (a lossless recorder's: their log
        times the start's wall clock plus core time) in one pass: the log times and channels
        here, the records packed by :meth:`ChunkedWriter.add_messages`, the counters once, a
        chunk closed past ``CHUNK_BYTES``. For ticks' and polls' messages only (the lockstep
        child's way with a ring read's: core.recording.process): a sonar image, which
        :meth:`_msgs` puts in a chunk of its own, is not looked for here. A file that cannot be
        written stops the recording, the item whose message could not be written and those
        after it counted dropped, as :meth:`_write_item` counts them."""
        if self.failure is not None:
            self._dropped_writer += len(ends)
            return
        n = len(msgs)
        if not n:
            return
        if not self.lossless or self._anchor is None or not self._tf_done:
            raise RuntimeError("write_encoded: a lossless recorder's, after its first item")
        seq_at = self._seq   # the sequence number of the batch's first message
        channels = self._channels
        try:
            # nearly every batch: its channels known: each column in one go
            topics, schemas, ts, datas = zip(*msgs)
            cids = list(map(channels.get, topics))
            if None not in cids:
                nss = log_times_ns(self._anchor, ts, self._last_ns)
                self._add_encoded(cids, nss, list(ts), list(datas), 0)
                self._last_ns = nss[-1]
            else:
                self._encoded_each(msgs)
        except OSError as exc:   # the file cannot be written (a full disk): the recording stops
            self._fail(exc)
            at = self._seq - seq_at   # the messages of this batch in the chunk lost with it
            self._dropped_writer += len(ends) - bisect.bisect_right(ends, at - 1)
        except Exception as exc:  # noqa: BLE001 - a message the writer cannot take: counted, go on
            self.error = f"{type(exc).__name__}: {exc}"
            self._dropped_writer += len(ends) - bisect.bisect_right(ends, self._seq - seq_at)

    def _encoded_each(self, msgs: list) -> None:
        """:meth:`write_encoded` message by message: a batch with a channel not yet registered
        (its record goes in after the messages before it)."""
        anchor, channels, last = self._anchor, self._channels, self._last_ns
        cids, nss, ts, datas, done = [], [], [], [], 0
        for topic, schema, t, data in msgs:
            cid = channels.get(topic)
            if cid is None:   # a new channel: its record after the messages before it
                done = self._add_encoded(cids, nss, ts, datas, done)
                cids, nss, ts, datas = [], [], [], []
                cid = self._channel(topic, schema)
            last = log_time_ns(anchor, t, last)
            cids.append(cid)
            nss.append(last)
            ts.append(t)
            datas.append(data)
        self._add_encoded(cids, nss, ts, datas, done)
        self._last_ns = last

    def _add_encoded(self, cids: list, nss: list, ts: list, datas: list, done: int) -> int:
        """:meth:`write_encoded`'s messages (channels, log times, core times, data) into the
        chunk, the chunk closed (:meth:`_chunk_out`) after any that takes it past
        ``CHUNK_BYTES``; the counters as :meth:`_msgs` keeps them. Returns ``done`` plus the
        messages written."""
        w, n = self._w, len(datas)
        while datas:
            k = w.add_messages(cids, nss, nss, datas, self._seq, limit=CHUNK_BYTES)
            whole = k == len(datas)
            ts_k, datas_k = (ts, datas) if whole else (ts[:k], datas[:k])
            self._seq += k
            self._count_built(k, sum(map(len, datas_k)), _latest(ts_k))
            cids, nss, ts, datas = ([], [], [], []) if whole else (cids[k:], nss[k:], ts[k:], datas[k:])
            if w.size > CHUNK_BYTES:
                self._chunk_out()
        return done + n

    def _fail(self, exc: OSError, doing: str = "") -> None:
        """The file cannot be written: the recording stops (module docstring)."""
        if self.failure is not None:
            return
        what = {errno.ENOSPC: "disk full", errno.EDQUOT: "disk quota exceeded"}.get(exc.errno or 0)
        what = what or (exc.strerror or str(exc) or type(exc).__name__)
        code = errno.errorcode.get(exc.errno or 0)
        last = ("no sample written" if self.last_good_t is None
                else f"last good sample at t = {self.last_good_t:.2f} s")
        self.messages_lost += self._built
        self._built = self._built_bytes = 0
        self._built_t = None
        self.failure = self.error = (f"recording stopped: {what}{f' ({code})' if code else ''} writing "
                                     f"{self.path}{f' ({doing})' if doing else ''}; {last}")

    def _drop(self, item: tuple) -> None:
        """An item the writer cannot write (the recording stopped): counted, its frames freed."""
        self._dropped_writer += 1
        if item[0] == "poll":
            n = frames_in(item)
            self.frames_dropped += n
            self._pending_frames -= n

    def _rate(self, now: float) -> None:
        """``rate_hz``: messages built per second over the last ``RATE_WINDOW_S``."""
        win = self._rate_win
        win.append((now, self._made))
        while len(win) > 2 and now - win[0][0] > RATE_WINDOW_S:
            win.popleft()
        span = win[-1][0] - win[0][0]
        self.rate_hz = (win[-1][1] - win[0][1]) / span if span > 0 else 0.0

    def _run(self) -> None:
        """The writer thread: wakes every ``BATCH_S`` and writes what is queued."""
        behind = False
        while not self._stopping:
            # wake every BATCH_S and drain: a thread woken per item would take the GIL from
            # the loop thread some 150 times a second (a writer behind the loop drains on)
            if not behind:
                time.sleep(max(0.0, self._batch_wake(_clock() + BATCH_S) - _clock()))
            behind = False
            for self._item_ns, item in self._drained():
                self._write_item(item)
                if time.monotonic() - self._last_flush >= max(self.flush_s, BATCH_S):
                    behind = True  # a queue that never empties (lockstep) still gets its chunks closed
                    break
            self._after_batch()
        self._flush()

    def _write_item(self, item: tuple) -> None:
        """One item's messages written (``_item_ns``: when the loop handed it over); a file
        that cannot be written stops the recording, a bad record is counted."""
        if self.failure is not None:
            self._drop(item)
            return
        self._await_window()
        try:
            if not self._tf_done:
                # the file's format (each channel declares its encoding; this says which are CDR)
                self._w.add_metadata(name="recording", data=recording_format(self.cdr_messages, self.png_images))
                t0 = self._anchor[1] if self._anchor is not None else getattr(self._engine, "t", 0.0)
                self._msg(S.TF_TOPIC, S.FRAME_TRANSFORM_SCHEMA, t0, X.view_transform(self._log_ns(t0)))
                self._tf_done = True
            self._handle(item, X)
        except OSError as exc:  # the file cannot be written (a full disk): the recording stops
            self._fail(exc)
            self._dropped_writer += 1
        except Exception as exc:  # noqa: BLE001 - a bad record: count, go on
            self.error = f"{type(exc).__name__}: {exc}"
            self._dropped_writer += 1

    def _after_batch(self) -> None:
        """After a batch of items: the chunk closed every ``flush_s`` (with the recorder's
        status row at most once a second), the rate and the health row's text."""
        now = time.monotonic()
        if now - self._last_flush >= self.flush_s and self.failure is None:
            self._await_window()
            if now - self._last_status >= 1.0:
                self._last_status = now
                # stamped with the core time the writer has reached (the latest sample
                # written or in the chunk in progress), not the engine's now: a lockstep loop runs ahead of its writer,
                # and a row stamped ahead would be taken as the last good sample (and
                # put out of log-time order) while the samples before it are still queued
                reached = [x for x in (self.last_good_t, self._built_t) if x is not None]
                t = max(reached) if reached else getattr(self._engine, "t", None)
                self._item_ns = time.time_ns()
                try:
                    self._msg(S.RECORDER_TOPIC, S.RECORDER_SCHEMA, t, {"t": t, **{
                        k: v for k, v in self.status().items() if k not in ("path", "error", "failure")}})
                    self._status_rows += 1
                except OSError as exc:
                    self._fail(exc)
            self._flush()
        self._rate(now)
        self._detail()

    def _flush(self) -> None:
        """The chunk in progress closed and handed to the operating system; its messages
        count as written from then on."""
        if self.failure is not None:
            return
        try:
            self._w.flush()  # closes the chunk in progress and flushes the stream to the OS
        except OSError as exc:
            self._fail(exc)
            return
        except Exception as exc:  # noqa: BLE001
            self.error = f"{type(exc).__name__}: {exc}"
        self._written()

    def _chunk_out(self) -> None:
        """The chunk in progress closed and handed to the operating system within an item's
        messages (past ``CHUNK_BYTES``, or around a sonar image, which goes in an uncompressed
        chunk of its own): as :meth:`_flush`, a file that cannot be written raising OSError
        for the item's own handling (:meth:`_write_item`)."""
        self._w.flush()
        self._written(policy=False)

    def _written(self, policy: bool = True) -> None:
        """The messages built so far count as written (their chunks handed to the operating
        system); ``policy``: a flush of the ``flush_s`` policy, whose time is kept (the next
        is due ``flush_s`` after it, with the status row; a chunk closed within an item's
        messages leaves it as it is)."""
        self.messages += self._built
        self.bytes += self._built_bytes
        if self._built_t is not None:
            self.last_good_t = self._built_t if self.last_good_t is None else max(self.last_good_t, self._built_t)
        self._built = self._built_bytes = 0
        self._built_t = None
        if policy:
            self._last_flush = time.monotonic()

    def _handle(self, item: tuple, X: Any) -> None:
        what = item[0]
        if what == "rec" and item[1] in ("header", "summary"):
            _, kind, t, payload = item
            self._w.add_metadata(name=kind, data=X.metadata({"t": jsonable(t), "kind": kind,
                                                               **jsonable(payload or {})}))
            return
        try:
            self._msgs(item_messages(item, self._log_ns, self._await_window, src=self.path,
                                     line=lambda: self._seq, png=self.png_images, binary=self.cdr_messages))
        finally:  # its frames free their places, written or not (a lossless loop waits on them)
            self._pending_frames -= frames_in(item)


#: a fix record's keys that CDR takes as arrays (``core.recording.cdr.fix_cdr``)
_POINT_KEYS = ("points", "points_inlier")


def recording_format(binary: bool = True, png: bool = False) -> dict:
    """The ``recording`` metadata record: the file's format (``S.RECORDING_FORMAT``; 1, and a
    file without the record: JSON messages only) and which topics' messages are CDR
    (``ros2msg`` schemas), all others JSON (``jsonschema``)."""
    if not binary:
        return {"format": "1", "cdr": ""}
    cdr_topics = [S.TICK_TOPIC, S.POLL_TOPIC, *(f"{S.INPUT}/{S.SAMPLE_TOPICS[n]}" for n in S.SAMPLE_CDR),
                  S.FIX_TOPIC, *(() if png else (S.IMAGE_TOPIC,))]
    return {"format": str(S.RECORDING_FORMAT), "cdr": " ".join(cdr_topics)}


def log_time_ns(anchor: tuple, t: Any, last: int) -> int:
    """A message's log time, ns: the start's wall clock plus core time (``anchor``: the wall
    clock, ns, at core time ``t0``, s; module docstring), never before the epoch (0); a core
    time that has none (None, NaN, an infinity) takes ``last``, the message before's."""
    wall_ns, t0 = anchor
    try:
        ns = wall_ns + round((float(t) - t0) * 1e9)
    except (ValueError, OverflowError, TypeError):
        return last
    return ns if ns > 0 else 0


def log_times_ns(anchor: tuple, ts: Any, last: int) -> list:
    """:func:`log_time_ns` of each core time of ``ts`` in turn (a message with none takes the
    one before's, the first ``last``): where every one is finite and after the epoch (nearly
    every batch of a ring read), in one comprehension, the same values."""
    wall_ns, t0 = anchor
    try:
        if _isfinite(sum(ts)):
            nss = [wall_ns + round((t - t0) * 1e9) for t in ts]
            if nss and min(nss) > 0:
                return nss
    except (TypeError, ValueError, OverflowError):
        pass
    nss = []
    for t in ts:
        last = log_time_ns(anchor, t, last)
        nss.append(last)
    return nss


def _latest(ts: list) -> float | None:
    """The latest finite core time among ``ts`` (None if none is): their sum finite, all are."""
    try:
        if math.isfinite(sum(ts)):
            return float(max(ts))
    except TypeError:
        pass
    return max((float(t) for t in ts if isinstance(t, (int, float)) and math.isfinite(t)), default=None)


def message_bytes(msg: dict | bytes) -> bytes:
    """A message's data as written: compact JSON, no NaN or infinity (ValueError); a message
    :func:`item_messages` yields already encoded (bytes: the tick, the fix's scene) as it is."""
    if type(msg) is bytes:
        return msg
    return X.ENCODE(msg).encode()


def _always(topic: str) -> bool:
    return True


def _nothing() -> None:
    return None


def item_messages(item: tuple, log_ns: Any, pause: Any = _nothing, want: Any = _always,
                  src: str = "", line: Any = lambda: 0, png: bool = False, binary: bool = True) -> Any:
    """The messages of one item the loop handed over, as a recording holds them.

    The one home of a trial's message building: the MCAP writer writes what this yields, the
    live Foxglove view (:mod:`core.foxglove_live`) publishes it.

    Parameters
    ----------
    item : tuple
        What the loop queued: ``("poll", t, armed, samples, dropped, skipped)``,
        ``("health", t, health)``, ``("tick", t, parts, to_record)``, ``("fix", fix,
        to_record)``, ``("config", t, payload)``, ``("state", t, payload)`` or ``("rec", kind, t, payload)`` (header and
        summary records are metadata, not messages: none is yielded); ``("encoded", t,
        messages)``: messages built already, as this yields them (the lockstep recorder's
        child's, from its ring: :mod:`core.recording.process`). A tick's ``to_record`` may
        give its message's bytes rather than its record (the child's, too).
    log_ns : callable
        Core time ``t`` (s) -> the message's log time, ns since the epoch.
    pause : callable
        Called before the long messages (an image, a fix's scene): the writer's
        wait for the loop's idle window.
    want : callable
        Topic -> whether to build its message at all (a live view skips the topics nobody
        watches; an image is not encoded then).
    src, line : str, callable
        What a Log message names as its source and line (the file, the sequence number).
    png : bool
        The image as PNG (``foxglove.CompressedImage``): a real-time recorder's, whose writer
        thread encodes it without the GIL in the loop's idle time and keeps a real sonar's
        long, mostly dark frames several times smaller; else raw (``foxglove.RawImage``), a
        lockstep run's, whose writer has no idle time to give and 3 ms a frame to save.
    binary : bool
        The tick, the poll and the DVL, gyro, attitude and depth samples as CDR
        (:mod:`core.recording.cdr`, ``ros2msg`` schemas); False: as JSON, as a recording of
        format 1 holds them (the same records read back: :mod:`core.recording.reader`).

    Yields
    ------
    (topic, schema, t, msg, ns)
        ``ns`` None: the log time is ``log_ns(t)``. ``msg`` a dict, or its JSON already
        encoded (bytes: the poll, the samples, the frame's axes and image, the tick and the
        fix's scene, from the encoders of :mod:`core.recording.codec` and
        :mod:`core.recording.build`, the same bytes as :func:`message_bytes` of their dicts).
    """
    what = item[0]
    if what == "poll":
        _, t, armed, samples, dropped, skipped = item
        if want(S.POLL_TOPIC):
            if binary:
                yield S.POLL_TOPIC, S.POLL_CDR, t, cdr.poll_cdr(t, armed, len(samples), dropped, skipped), None
            else:
                yield S.POLL_TOPIC, S.POLL_SCHEMA, t, X.poll_bytes(t, armed, len(samples), dropped, skipped), None
        for s in samples:
            name = type(s).__name__
            if name == "SonarFrame":
                if want(S.IMAGE_TOPIC):
                    ns = log_ns(s.t)
                    if png:
                        data = codec.image_png(s)  # long, without the GIL; what follows holds it
                        pause()
                        yield S.IMAGE_TOPIC, S.COMPRESSED_IMAGE_SCHEMA, s.t, codec.png_image_message(s, ns, data), ns
                    elif binary:   # sensor_msgs/msg/Image: the pixels as they are (format 3)
                        pause()
                        yield S.IMAGE_TOPIC, S.IMAGE_CDR, s.t, cdr.image_cdr(codec.pixels(s), ns), ns
                    else:
                        pause()
                        yield S.IMAGE_TOPIC, S.IMAGE_SCHEMA, s.t, codec.image_message_bytes(s, ns), ns
                if want(S.SONAR_TOPIC):
                    yield S.SONAR_TOPIC, S.SAMPLE_SCHEMAS[name], s.t, codec.frame_bytes(s), None
            elif name not in S.SAMPLE_TOPICS:  # a sample type with no topic: not recorded
                continue
            else:
                topic = f"{S.INPUT}/{S.SAMPLE_TOPICS[name]}"
                if want(topic):
                    if binary and name in S.SAMPLE_CDR:   # the high-rate samples: CDR
                        yield topic, S.SAMPLE_CDR[name], s.t, cdr.sample_cdr(s), None
                    else:
                        yield topic, S.SAMPLE_SCHEMAS[name], s.t, codec.sample_bytes(s), None
    elif what == "encoded":   # messages built already (the lockstep child's, from the ring's rows)
        for m in item[2]:
            if want(m[0]):
                yield m
    elif what == "health":
        _, t, health = item
        if want(S.HEALTH_TOPIC):
            yield S.HEALTH_TOPIC, S.HEALTH_SCHEMA, t, {"t": t, **codec.health_to_json(health)}, None
    elif what == "tick":
        _, t, parts, to_record = item
        if want(S.TICK_TOPIC):
            rec = to_record(*parts)   # the record, or its message encoded (the lockstep child's)
            if rec.__class__ is bytes:
                yield S.TICK_TOPIC, S.TICK_CDR, t, rec, None
            elif binary:
                yield S.TICK_TOPIC, S.TICK_CDR, t, cdr.tick_cdr(t, rec), None
            else:
                yield S.TICK_TOPIC, S.TICK_SCHEMA, t, X.tick_bytes(t, rec), None
    elif what == "fix":
        _, fix, to_record = item
        if want(S.FIX_TOPIC) or want(S.SCENE_TOPIC) or want(S.RETURNS_TOPIC):
            yield from item_messages(("rec", "fix", fix.t, to_record(fix)), log_ns, pause, want, src, line,
                                     binary=binary)
    elif what == "config":
        _, t, payload = item
        if want(S.CONFIG_TOPIC):
            yield S.CONFIG_TOPIC, S.CONFIG_SCHEMA, t, jsonable(payload), None
    elif what == "state":   # already strict JSON (core.engine.state.encode): as it is
        _, t, payload = item
        if want(S.STATE_TOPIC):
            yield S.STATE_TOPIC, S.STATE_SCHEMA, t, payload, None
    else:
        _, kind, t, payload = item
        if kind in ("header", "summary"):
            return
        if kind == "fix" and binary and payload and "points" in payload:
            # the points as they are (an array: CDR takes its bytes), the rest made JSON values
            rec = {"t": jsonable(t), "kind": kind,
                   **jsonable({k: v for k, v in payload.items() if k not in _POINT_KEYS}),
                   **{k: payload[k] for k in _POINT_KEYS if k in payload}}
        else:
            rec = {"t": jsonable(t), "kind": kind, **jsonable(payload or {})}
        ns = log_ns(t)
        if kind == "tick":
            if binary:
                yield S.TICK_TOPIC, S.TICK_CDR, t, cdr.tick_cdr(rec["t"], {k: v for k, v in rec.items()
                                                                          if k not in ("kind", "t")}), None
            else:
                yield S.TICK_TOPIC, S.TICK_SCHEMA, t, {k: v for k, v in rec.items() if k != "kind"}, None
        elif kind == "fix":
            points = None if binary else X.fix_points(rec)   # the points' text, once for the two (JSON)
            if want(S.FIX_TOPIC):
                if binary:   # sonarservo_msgs/msg/Fix: the points as one float64 array (format 3)
                    yield S.FIX_TOPIC, S.FIX_CDR, t, cdr.fix_cdr(X.fix_message(rec), X.ENCODE), None
                else:
                    yield S.FIX_TOPIC, S.FIX_SCHEMA, t, X.fix_bytes(rec, points), None
            if binary:   # format 3: the line and label; the returns a point cloud
                if want(S.SCENE_TOPIC):
                    yield S.SCENE_TOPIC, S.SCENE_UPDATE_SCHEMA, t, X.wall_line_scene(rec, ns), None
                if want(S.RETURNS_TOPIC):
                    yield S.RETURNS_TOPIC, S.POINT_CLOUD_SCHEMA, t, X.returns_cloud(rec, ns), None
            elif want(S.SCENE_TOPIC):
                pause()  # the scene (every return) is the longest message to build
                yield S.SCENE_TOPIC, S.SCENE_UPDATE_SCHEMA, t, X.wall_scene_bytes(rec, ns, points), None
        else:
            log = {"mode": X.mode_log, "alert": X.alert_log, "command": X.command_log}.get(kind)
            if log is not None and want(f"{S.PREFIX}/{kind}"):
                yield f"{S.PREFIX}/{kind}", S.LOG_SCHEMA, t, log(rec, ns, src, line()), None
            if want(f"{S.JOURNAL}/{kind}"):
                yield f"{S.JOURNAL}/{kind}", S.journal_schema(kind), t, {k: v for k, v in rec.items() if k != "kind"}, None
