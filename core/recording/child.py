"""The lockstep recorder's child: what writes the file (:func:`_child`, :class:`_ChildRecorder`,
the ring's reader :class:`_RingReader`), in the process :mod:`core.recording.fork` forks or
starts; the loop's side is :class:`core.recording.process.ProcessRecorder` (its module
docstring says how the two talk: the ring, the pipe, the reports).

The writer's modules (:mod:`core.recording.writer` and its build, cdr, codec, schemas and
mcapfile) are imported here, by the child alone: the run's process, whose loop only copies,
never imports them (docs/PERFORMANCE.md, recproc, session 18). A child forked first thing
(``sonarservo run --record``) imports this module at once, on the other core, while the
parent imports numpy, the engine and the simulator and builds the run.
"""
from __future__ import annotations

import copyreg
import math
import mmap
import operator
import os
import struct
import sys
import threading
import time
from typing import Any

import numpy as np

from core import messages as M
from core.recording import cdr
from core.recording import schemas as S
from core.recording.base import fix_record_of
from core.recording.ring import (
    _BEARINGS_AT, _CODE, _IMAGE_AT, _LAYOUTS, _PIXELS, _PIXELS_HEAD, _POLL, _POLL_HEAD, _Q, _R_ARMED,
    _R_COUNTS, _R_EKEYS, _R_ERR_AT, _R_EST_F, _R_HAS_EST, _R_MODE, _R_NONE, _R_PT, _R_SIG, _R_T,
    _R_TAU, _R_VALID, _RING_AT, _TICK, _TICK_HEAD, _WRAP, _PixelsInRing, _canonical, _isfinite,
    _recv, _send)
from core.recording.writer import McapRecorder as _McapRecorder, frames_in, software_version

#: the child reports its counters at least this often, s
STATUS_S = 0.25
#: the child has the disk take its file's pages (``os.fdatasync``, in a thread) each time this
#: many more bytes are written, so that little is left for the close's ``fsync`` (1 MB since
#: session 19, about one hand-over's of an image run: with 4 MB the close's fsync had up to
#: 4 MB to send, 3-15 ms of the recorded run's wall after its loop at load 7)
SYNC_BYTES = 1 << 20


def _take_batch(ring: Any, rec: Any, msg: tuple) -> None:
    """One hand-over ``("items", head, batch)`` taken in the child: each of the pipe's items
    fed to ``rec`` (a :class:`_ChildRecorder`) in its place among the ring's records (those
    before its head read first, by ``ring``, a :class:`_RingReader`, or None: no ring), a
    name told kept, a poll's frames put together again; then the ring read up to ``head``
    and the batch's end (``_after_batch``: a chunk closed every flush_s, the rate). The
    child's main and ``bench/bench_record.py --child`` alike."""
    _, head, batch = msg
    for pos, ns, item in batch:   # each in its place among the ring's records
        if ring is not None:
            ring.read(pos)
        if item[0] == "name":
            ring.names[int(item[1])] = item[2]
        else:
            if item[0] == "poll" and ring is not None:
                item = ring.frames(item)
            elif item[0] == "config_start":   # (ProcessRecorder.attach) the version its last field
                item = ("config", item[1], {**item[2], "version": software_version()})
            elif item[0] == "fix":   # a fix's numbers (the loop's _write_ring): its record here
                try:
                    item = ("rec", "fix", item[1], fix_record_of(item[2]))
                except Exception:  # noqa: BLE001 - as the writer thread: counted, never raised
                    rec._dropped_loop += 1
                    continue
            rec.feed(ns, item)
    if ring is not None:
        ring.read(head)
        ring.settle()
    rec._after_batch()


def _child(sock_fd: int) -> int:
    """The recorder's writing half (module docstring): its pipe from the parent on fd 0, its
    reports to it on fd 1, ``sock_fd`` the socket that brings the lock's and the ring's fds."""
    import signal
    from core.recording.sched import batch_policy, own_session
    # its CPU out of a session's share of its own, not the loop's (Linux's autogroup), and its
    # wake-ups never preempting the parent's loop on the loop's core (its threads, the disk's
    # one too, started below, SCHED_BATCH: the same share of the CPU); a forked child's since
    # the fork (fork._forked_child)
    own_session()
    batch_policy()
    # a Ctrl-C at the terminal reaches the whole process group: the parent stops its run, the
    # child goes on to the end of its pipe and finishes the file
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from core.recording.recover import RecordingLock
    import select
    import socket
    from core.recording import writer
    # the software's version looked up now (importlib.metadata, ~20 ms), while the parent
    # builds its run, not after it has handed over the file (it no longer looks it up itself)
    writer.software_version()
    # the pipe unbuffered: what select says is there is all there is (no read-ahead hidden in
    # a buffer), so the wait below for the next batch can time out to close a chunk
    fin, out = open(0, "rb", buffering=0, closefd=False), 1
    told = _recv(fin)
    if told is None:   # a child started ahead (prestart) that no recorder took: nothing to write
        return 0
    path, frame_every, max_frames, flush_s, version, ring_bytes = told
    with socket.socket(fileno=sock_fd) as sock:   # the lock's and the ring's (_Child.start)
        _, (lock_fd, ring_fd), _, _ = socket.recv_fds(sock, 1, 2)
    shared = (ring_fd, ring_bytes)
    if version is not None:   # a parent's that looked it up: the same installation
        writer._SONARSERVO_VERSION = version
    # the writer's own defaults where the parent gave none (it does not import the writer)
    opts = {k: v for k, v in (("max_pending_frames", max_frames), ("flush_s", flush_s)) if v is not None}
    try:
        rec = _ChildRecorder(path, frame_every=frame_every, lossless=True,
                             lock=RecordingLock.adopt(path, lock_fd), **opts)
    except Exception as exc:  # noqa: BLE001 - the parent raises it as ValueError
        _send(out, ("error", str(exc)))
        return 1
    ring = _RingReader(rec, *shared) if shared else None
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
        _take_batch(ring, rec, msg)   # the items in their places, a chunk closed every flush_s
        rec.report()
    rec.close()
    rec.report(force=True)
    _done(rec)
    return 0


def _done(rec: "_ChildRecorder") -> None:
    """The file finished (its summary and footer written, sent to the disk, its lock
    released): the parent told so, with this process' CPU so far (user + system, s), and the
    pipe to it closed (``/dev/null`` in its place), so that the parent's close returns now
    rather than at this process' exit, which tears down its memory first (~20 ms of the
    recorded run's wall after its loop; docs/PERFORMANCE.md, rec, session 19)."""
    out = rec._report_fd
    if out is None:   # (the parent is gone)
        return
    import resource
    ru = resource.getrusage(resource.RUSAGE_SELF)
    try:
        _send(out, ("done", ru.ru_utime + ru.ru_stime))
    except OSError:
        pass
    rec._report_fd = None
    try:
        nul = os.open(os.devnull, os.O_WRONLY)
        os.dup2(nul, out)
        os.close(nul)
    except OSError:   # the parent sees the pipe's end at the exit, as before
        pass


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
        # the file's pages sent to the disk as the recording goes (``os.fdatasync`` in a thread
        # of its own, the GIL released), so that the close's ``fsync`` has only the last ones
        # left: with all of a 120 s image run's 37 MB still in the page cache it took ~150 ms
        # of the recorded run's wall after the loop's end
        self._synced = 0             # bytes written when the last fdatasync began
        self._sync_error: OSError | None = None
        self._sync_due = threading.Event()
        self._sync_stop = False
        self._syncer = threading.Thread(target=self._sync_loop, name="core-recorder-sync", daemon=True)
        self._syncer.start()

    def _sync_loop(self) -> None:
        fd = self._fh.fileno()
        done = 0   # the bytes written when the last fdatasync asked for began
        while True:
            self._sync_due.wait()
            self._sync_due.clear()
            # one asked for (_after_batch) is done even when the close has come first: a disk
            # error it meets is the close's to say, whatever this thread's turn on the CPU
            if self._synced != done:
                done = self._synced
                try:
                    os.fdatasync(fd)
                except OSError as exc:   # kept for the close: the file cannot be finished
                    self._sync_error = exc
                    return
            if self._sync_stop:
                return

    def _after_batch(self) -> None:
        super()._after_batch()
        if self.bytes - self._synced >= SYNC_BYTES and not self._sync_due.is_set():
            self._synced = self.bytes
            self._sync_due.set()

    def close(self) -> None:
        if not self._closed:
            self._sync_stop = True
            self._sync_due.set()
            self._syncer.join()
            if self._sync_error is not None:   # (a later fsync would not report it again)
                self._fail(self._sync_error, "sending it to the disk")
        super().close()

    def feed(self, ns: int, item: tuple) -> None:
        """One item the parent's loop handed over at wall time ``ns``."""
        if item[0] == "rec" or item[0] == "tick" or item[0] == "poll" or item[0] == "encoded":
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
        """``n`` frames written (or dropped): told with the next report (at least every
        ``STATUS_S``; the loop waits on the ring's room, not on these)."""
        if n:
            with self._report_lock:
                self._freed += n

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


class _RingReader:
    """The child's side of the ring: the ticks' and polls' records read up to the head the loop
    told, each written as the messages of the item the loop would have handed over through the
    pipe (the tick's CDR as ``cdr.tick_cdr`` writes its record, the samples' as
    ``cdr.sample_cdr``) and fed to the recorder in order; how far it has read (the tail)
    written back for the loop."""

    def __init__(self, rec: "_ChildRecorder", fd: int, size: int) -> None:
        self.rec, self.size = rec, int(size)
        self.mm = mmap.mmap(fd, _RING_AT + self.size)
        os.close(fd)
        self.tail = 0
        self.names: dict[int, Any] = {}
        self._sigs: dict[int, tuple] = {}
        self._rows: dict[tuple, tuple] = {}           # a tick's and its poll's layout, by their key
        self._keys: dict[int, Any] = {}               # ... and the key's getter, by the samples' classes
        self.pixels: dict[int, np.ndarray] = {}   # a frame's pixels read, by where they were
        self._bearings: Any = None   # the last frame's bearings (a frame's _PixelsInRing.same)

    def frames(self, item: tuple) -> tuple:
        """A poll handed over through the pipe with its frames whole again (their pixels, read
        from the ring before it: :class:`_PixelsInRing`)."""
        samples = item[3]
        if not any(type(s) is _PixelsInRing for s in samples):
            return item
        out = []
        for s in samples:
            if type(s) is _PixelsInRing:
                state = list(s.state)
                state[_IMAGE_AT] = self.pixels.pop(s.at).view(np.dtype(s.dtype)).reshape(s.shape)
                if s.same:   # (the bearings of the frame before it)
                    state[_BEARINGS_AT] = self._bearings
                else:
                    self._bearings = state[_BEARINGS_AT]
                frame = copyreg.__newobj__(s.cls)
                frame.__setstate__(tuple(state))
                s = frame
            out.append(s)
        return (*item[:3], tuple(out), *item[4:])

    def _layout(self, sig: int) -> tuple:
        """How a poll whose samples' classes are the name ``sig`` lies in the ring: the
        ``struct`` of its samples' fields, and per sample its class's maker, its fields' count
        and which are bools; taken once a name."""
        got = self._sigs.get(sig)
        if got is None:
            lay = [(M.slot_maker(c), _LAYOUTS[c][1], _LAYOUTS[c][2]) for c in self.names[sig]]
            got = self._sigs[sig] = (struct.Struct(f"<{sum(k for _, k, _ in lay)}d"), lay)
        return got

    def _samples(self, sig: int, at: int) -> tuple:
        """The samples of a poll whose classes are the name ``sig``, their fields at ``at``."""
        row, lay = self._layout(sig)
        vals = row.unpack_from(self.mm, at)
        out, i = [], 0
        for make, k, bools in lay:
            v = vals[i:i + k]
            i += k
            if True in bools:
                v = [bool(x) if b else x for x, b in zip(v, bools)]
            out.append(make(*v))
        return tuple(out)

    def _row_spec(self, key: tuple) -> tuple:
        """How a ring's tick row and its poll (``key``: the row's mode, errors' keys, estimate
        present, errors None, samples' classes and the 5 samples' counts, :meth:`_row_keys`)
        are written: the poll's, its samples' and the tick's CDR messages as ONE ``struct``
        pack of the row's numbers (and the constants its key fixes, appended to the row: the
        CDR header, NaN for a value that is None, the counts, the tick's texts), cut at each
        message's end. Returns the struct, the getter of its values from the row with the
        constants, the constants, each message's slice of the pack, the getter of their core
        times, their topics and their schemas."""
        m, ek, has_est, none, sig, *counts = key
        none, sig, has_est = int(none), int(sig), has_est != 0.0
        classes = self.names[sig] if sig >= 0 else ()   # (-1: a tick without its poll)
        names = tuple(self.names[int(ek)])
        n_err = min(len(names), 4)
        tail = cdr.tick_tail(str(self.names[int(m)]), names[:n_err])
        at = _TICK_HEAD.size // 8   # the poll's fields follow the tick's numbers
        fields_n = sum(_LAYOUTS[c][1] for c in classes)
        base = at + fields_n        # the constants' place, after the row
        consts = (cdr.HEADER_U32, math.nan, False, 0, len(classes), *map(int, counts), n_err, tail)
        HDR, NAN, FALSE, ZERO, N, COUNTS, N_ERR, TAIL = (base, base + 1, base + 2, base + 3, base + 4,
                                                         range(base + 5, base + 10), base + 10, base + 11)
        fmts, order, ends, times, size, topics, schemas = [], [], [], [], 0, [], []
        if sig >= 0:
            fmts.append(cdr.POLL[0].format[1:])
            order += [HDR, _R_PT, _R_ARMED, N, ZERO, ZERO]
            ends.append(size := size + cdr.POLL[0].size)
            times.append(_R_PT)
            topics.append(S.POLL_TOPIC)
            schemas.append(S.POLL_CDR)
        i = at
        for cls in classes:
            name = cls.__name__
            st, fnames, _ = cdr.SAMPLES[name]
            fmts.append(st.format[1:])
            order += [HDR, *range(i, i + len(fnames))]
            times.append(i + fnames.index("t"))
            i += len(fnames)
            ends.append(size := size + st.size)
            topics.append(f"{S.INPUT}/{S.SAMPLE_TOPICS[name]}")
            schemas.append(S.SAMPLE_CDR[name])
        head = cdr.tick_head(n_err)
        fmts.append(head.format[1:] + f"{len(tail)}s")
        est = (range(_R_EST_F.start, _R_EST_F.stop), _R_VALID) if has_est else ([NAN] * (_R_EST_F.stop - _R_EST_F.start), FALSE)
        order += [HDR, _R_T, *est[0], est[1], _R_HAS_EST, *range(_R_TAU.start, _R_TAU.stop), *COUNTS, N_ERR,
                  *(NAN if none >> j & 1 else _R_ERR_AT + j for j in range(n_err)), TAIL]
        ends.append(size + head.size + len(tail))
        times.append(_R_T)
        topics.append(S.TICK_TOPIC)
        schemas.append(S.TICK_CDR)
        cuts = tuple(slice(a, b) for a, b in zip((0, *ends[:-1]), ends))
        if len(times) == 1:   # (a tick alone: the getters of one value give it, not a tuple)
            only = times[0]
            return (struct.Struct("<" + "".join(fmts)), operator.itemgetter(*order), consts, cuts,
                    lambda row: (row[only],), tuple(topics), tuple(schemas))
        return (struct.Struct("<" + "".join(fmts)), operator.itemgetter(*order), consts, cuts,
                operator.itemgetter(*times), tuple(topics), tuple(schemas))

    def _row_keys(self, sig: int) -> Any:
        """The getter of :meth:`_row_spec`'s key from a tick row with its poll of the samples'
        classes ``sig``: what the layout and its constants depend on (the values packed as
        they are, armed, valid and the samples' bools among them, are not in it)."""
        got = self._keys.get(sig)
        if got is None:
            got = self._keys[sig] = operator.itemgetter(
                _R_MODE, _R_EKEYS, _R_HAS_EST, _R_NONE, _R_SIG, *range(_R_COUNTS.start, _R_COUNTS.stop))
        return got

    def _poll_msgs(self, sig: int, at: int, t: float, armed: bool) -> list:
        """The messages ``(topic, schema, t, data)`` of a poll alone in the ring (samples'
        classes the name ``sig``, their fields at ``at``), CDR: as ``item_messages`` of it."""
        samples = self._samples(sig, at)
        msgs = [(S.POLL_TOPIC, S.POLL_CDR, t, cdr.poll_cdr(t, armed, len(samples), 0, 0))]
        for smp in samples:
            name = type(smp).__name__
            msgs.append((f"{S.INPUT}/{S.SAMPLE_TOPICS[name]}", S.SAMPLE_CDR[name], smp.t, cdr.sample_cdr(smp)))
        return msgs

    def read(self, upto: int) -> None:
        """Every record before byte ``upto`` (a head the loop told) fed to the recorder: the
        ticks' and polls' messages encoded here (a tick's, with its poll's where the row has
        it, by its layout's one pack, :meth:`_row_spec`; a poll alone by :meth:`_poll_msgs`)
        and written together (:meth:`_write`)."""
        mm, mask, tail = self.mm, self.size - 1, self.tail
        msgs: list = []    # the messages (topic, schema, t, data) read so far, in order
        ends: list = []    # where each item's messages end among them
        last_t = None      # the latest item's core time
        while tail < upto:
            off = _RING_AT + (tail & mask)
            code = _CODE.unpack_from(mm, off)[0]
            if code == _TICK:
                v = _TICK_HEAD.unpack_from(mm, off)
                sig = int(v[_R_SIG])
                tail += _TICK_HEAD.size
                # a tick with its poll (nearly every row): one pack of the two; without one
                # (its poll went through the pipe, or had no sample), the tick's alone
                if sig >= 0:
                    fields = self._layout(sig)[0]
                    row = v + fields.unpack_from(mm, off + _TICK_HEAD.size)
                    tail += fields.size
                else:
                    row = v
                if not _isfinite(sum(row)):   # a NaN or an infinity (the sum is one)
                    row = _canonical(row)
                key = self._row_keys(sig)(row)
                spec = self._rows.get(key)
                if spec is None:
                    spec = self._rows[key] = self._row_spec(key)
                st, get, consts, cuts, times, topics, schemas = spec
                # the row's messages: one pack, cut at their ends (slices made once a layout)
                msgs += zip(topics, schemas, times(row), map(st.pack(*get(row + consts)).__getitem__, cuts))
                if sig >= 0:
                    ends.append(len(msgs) - 1)   # the poll's item, then the tick's
                ends.append(len(msgs))
                last_t = v[_R_T]
            elif code == _POLL:   # a poll alone (another item came between it and its tick)
                _, sig, pt, armed = _POLL_HEAD.unpack_from(mm, off)
                sig, armed, at = int(sig), armed != 0.0, off + _POLL_HEAD.size
                tail += _POLL_HEAD.size
                if sig >= 0:
                    tail += self._layout(sig)[0].size
                    msgs += self._poll_msgs(sig, at, pt, armed)
                    ends.append(len(msgs))
                    last_t = pt
            elif code == _PIXELS:   # a frame's, kept for the frame that comes through the pipe
                n = int(_PIXELS_HEAD.unpack_from(mm, off)[1])
                at = off + _PIXELS_HEAD.size
                # (where they are, not a copy: the tail told the loop stays before them until
                # their frame is written, :meth:`_told`, or copied at the batch's end, :meth:`settle`)
                self.pixels[tail] = np.frombuffer(mm, np.uint8, n, at)
                tail += _PIXELS_HEAD.size + ((n + 7) & ~7)
            elif code == _WRAP:
                tail += self.size - (tail & mask)
            else:
                raise ValueError(f"the recorder's ring: a record of kind {code!r} at byte {tail}")
        self._write(msgs, ends, last_t)
        self.tail = tail
        self._told()

    def _told(self) -> None:
        """How far the loop may write again told it: the tail, or the first frame's pixels read
        in the ring and not yet written (their frame's item not yet come: they are the ring's
        own bytes), which the loop must not overwrite."""
        held = [at for at, px in self.pixels.items() if px.base is not None] if self.pixels else ()
        _Q.pack_into(self.mm, 0, min(held) if held else self.tail)

    def settle(self) -> None:
        """A batch's end (``_take_batch``): pixels whose frame has not come (it comes with the
        next batch: a hand-over between a poll's frames) copied out of the ring, and the whole
        tail told, so that the loop, which may wait for that room to hand their frame over,
        never waits on them."""
        if self.pixels:
            for at, px in self.pixels.items():
                if px.base is not None:
                    self.pixels[at] = px.copy()
            self._told()

    def _write(self, msgs: list, ends: list, last_t: float | None) -> None:
        """Items' messages read from the ring (:meth:`read`) to the recorder: in one pass
        (:meth:`core.recording.writer.McapRecorder.write_encoded`) once its first item is
        written (its frame transform) and while it is open; else item by item, as ``feed``
        takes them. ``last_t``: the latest item's core time (the recorder's engine time)."""
        if not ends:
            return
        rec = self.rec
        if rec._tf_done and not rec._closed:
            rec.engine_t.t = last_t
            rec.write_encoded(msgs, ends)
            return
        at = 0
        for end in ends:
            rec.feed(None, ("encoded", msgs[at][2], [(*m, None) for m in msgs[at:end]]))
            at = end

class _EngineTime:
    """The core time of the latest item, as the child knows the engine (its status messages)."""

    t: float | None = None


def _child_main() -> None:
    """The started child's process (``python -S -c _BOOT FD``): :func:`_child`, then gone at once."""
    code = _child(int(sys.argv[1]))
    # the file finished and closed, the lock released, the last report written (os.write: no
    # buffer of ours holds it): gone at once, without the interpreter's teardown (its modules'
    # and objects' clean-up, ~70 ms of a recorded run's wall that the parent's close waited for)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    # the module's own code, not this ``__main__`` copy of it (the classes the parent pickles
    # are core.recording.process's: a frame's pixels in the ring, :class:`_PixelsInRing`)
    from core.recording.child import _child_main as _main
    _main()
