"""A replay's detection, its first half run ahead on a second core (issue 25).

What runs where (``sonarservo replay --jobs 2``, the default on a machine with two cores):

- a child process is forked before the recording is read, so that it shares next to none
  of the replay's memory (a child forked once the recording was read made the replay's own
  process copy every page of it the loop touched again: some 20 000 page faults a replay).
  (The detector's compiled kernels are loaded just before, which the replay's engine loads
  anyway, so that the child does not load them again.) The replay's process reads the
  recording and hands it the frames the engine will meet, in their order (each frame's
  time, bearings, ranges and image bytes: ~100 kB a frame, a few ms for a 2-minute
  recording; at most :data:`HAND_OVER_BYTES` of images, the child keeping a copy).
  At each replay's start it takes the replayed detector's settings,
  ``compare_fits`` and generator states and works out, frame after frame, the half of
  detection the prediction does not enter (:meth:`core.detect.WallDetector.frame_stages`:
  the frame's check, its first returns, the fits with RANSAC's draws, the further lines,
  the extent and ends of the driving line as the wall) and sends each through a socket;
- the replay's own process runs the engine as before; at each frame its detector
  (:attr:`core.detect.WallDetector.ahead`) takes the child's stages when they were worked
  out from what it would work them out from itself: the frame it handed over (the same
  image array), its time, range start, bin size and bearings to the bit once the mounting
  corrected them, the same settings and ``compare_fits``, and its two generators in the
  states the child's were in before the frame. It then sets its generators to the child's
  states after the frame and does only the half the prediction enters (the wall chosen
  among the lines, the gates). A frame the child has not sent yet (it is behind, or had no
  core), a setting changed by a recorded command, a frame it could not work out, the child
  gone: the frame is detected in the engine's process as before, so the replay's fixes
  are the same bits either way, and the engine's process waits on the child at most
  :data:`WAIT_S` a frame, and for no frame once a wait has run out until the child is ahead
  again. The child runs at the lowest priority (``nice`` 19): on a free core as fast, on a
  machine with none it no longer takes half of the replay's own share.

With one core (``--jobs 1``, or a machine without ``os.fork``) nothing is forked and every
frame is detected in the engine's process.
"""
from __future__ import annotations

import gc
import os
import signal
import weakref
import zlib
import pickle
import select
import socket
from multiprocessing import Pipe
from typing import Any

import numpy as np

#: the longest the engine's side waits for the frame the child is working on (it works one
#: in about half a millisecond) before it detects the frame itself, and for a frame the child
#: has not come to yet (0: it is behind, the frame is detected here at once)
WAIT_S, WAIT_BEHIND_S = 0.002, 0.0
#: the most image bytes handed to the child (it keeps a copy of each): a recording's frames
#: past them (some 85 minutes of a 2 Hz, 385 x 256 sonar) are detected in the replay's process
HAND_OVER_BYTES = 1 << 29


def default_jobs() -> int:
    """2 where this process may run on two cores and can fork, else 1."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return 2 if cores >= 2 and hasattr(os, "fork") else 1


def _frame_key(fr: Any) -> tuple:
    """What detection reads of a frame besides its image, to the bit: time, range start,
    bin size (their IEEE bytes: -0.0 is not 0.0) and the bearings' dtype, shape and CRC-32."""
    b = np.asarray(fr.bearings)
    return (np.array([fr.t, fr.range_start, fr.bin_m], np.float64).tobytes(), b.dtype.str,
            b.shape, zlib.crc32(np.ascontiguousarray(b)))


def _sent(st: Any) -> tuple:
    """What the child sends of :class:`core.detect.detector.FrameStages` ``st``: all but what
    the engine's side has or works out again to the same bits (the returns as float64, the
    driving line's distances, the bearings): a third of the bytes to read."""
    return (st.t, st.pts, st.method, st.pose, st.alternatives, st.cands, st.r_max, st.wall)


def _stages(sent: tuple, frame: Any) -> Any:
    """The :class:`core.detect.detector.FrameStages` of what :func:`_sent` gave, for the
    engine's ``frame`` (its bearings)."""
    from core.detect.detector import FrameStages
    t, pts, method, pose, alternatives, cands, r_max, wall = sent
    return FrameStages(t, pts, pts.astype(np.float64), method, pose, alternatives, cands, None,
                       np.asarray(frame.bearings, dtype=np.float64), r_max, wall)


def _frames(inputs: Any) -> list:
    """The recording's sonar frames in the order the replayed engine meets them."""
    from core.messages import SonarFrame
    return [s for tk in inputs.ticks for s in tk.samples if type(s) is SonarFrame]


def _child(conn: Any, out: socket.socket) -> None:
    """The child (module docstring), the image path's kernels loaded before the fork: the frames
    (``("frames", n)``, then for each its fields and, as bytes, its image), answered with
    ``("ready", n)``; then each ``("go", gen, config, compare_fits, generator states,
    mount)`` served with ``("frame", gen, k, result)`` for each frame ``k`` (``result``
    None for a frame that cannot be worked out: the engine's side meets it again and says
    why) until a ``("stop", gen)``. It works every frame in order, also those the engine's
    side did not wait for: RANSAC's draws for a frame depend on the frame, so its generators
    follow the engine's only through every frame."""
    from core.detect import WallDetector
    from core.messages import SonarFrame
    frames: list = []
    pending = None
    while True:
        msg = pending if pending is not None else conn.recv()   # EOF: the replay is over
        pending = None
        if msg[0] == "frames":
            frames = []
            for _ in range(msg[1]):
                t, shape, bearings, range_start, bin_m, source, sound_speed = conn.recv()
                image = np.frombuffer(conn.recv_bytes(), np.uint8).reshape(shape)
                frames.append(SonarFrame(t, image, bearings, range_start, bin_m, None, source,
                                         sound_speed))
            gc.collect()
            gc.disable()   # the stages hold no cycles
            _put(out, ("ready", len(frames)))
            continue
        if msg[0] != "go":
            continue
        _, gen, cfg, compare, states, mount = msg
        det = WallDetector(cfg, compare_fits=compare)
        det._rng.bit_generator.state, det._rng2.bit_generator.state = states
        k = 0
        while k < len(frames):
            stop = False
            while conn.poll(0):
                m = conn.recv()
                if m[0] == "stop" and m[1] == gen:
                    stop = True
                elif m[0] == "go":
                    pending, stop = m, True
            if stop:
                break
            before_k = det.rng_states()
            try:
                fr = mount.correct(frames[k])
                st = det.frame_stages(fr, wall=True)
                res = (_frame_key(fr), before_k, _sent(st), det.rng_states())
            except Exception:   # noqa: BLE001 - the engine's side meets it again and says it
                res = None      # (the generators as the engine's detector leaves them then)
            _put(out, ("frame", gen, k, res))
            k += 1


def _put(out: socket.socket, msg: tuple) -> None:
    """One message to the replay's process: its pickle's length (4 bytes) and the pickle."""
    b = pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)
    out.sendall(len(b).to_bytes(4, "little") + b)


def _end(pid: int, conn: Any, results: socket.socket) -> None:
    """Close the pipe and the socket (the child's reads end) and end the child, by its id."""
    for c in (conn, results):
        try:
            c.close()
        except OSError:
            pass
    try:
        os.kill(pid, signal.SIGTERM)
        os.waitpid(pid, 0)
    except (ProcessLookupError, ChildProcessError):
        pass


class DetectionAhead:
    """The child process and the engine's side of it (module docstring): an
    :attr:`core.detect.WallDetector.ahead` source.

    Made by :func:`tools.replay.load_inputs` (``jobs=2``) before it reads the recording,
    :meth:`hand_over` of the frames once read; :meth:`start` at each replay's start,
    :meth:`finish` at its end; :meth:`close` (or the handle's collection, or the process's
    exit) ends the child.

    Attributes
    ----------
    taken : int
        Frames of the last replay whose first half of detection came from the child.
    """

    def __init__(self) -> None:
        self.taken = 0
        self._ready = False
        self._late = False   # a wait for the child ran out, and it has not caught up since
        self._gen = 0
        self._next = 0      # the next frame the child sends in this generation
        self._got: dict[int, Any] = {}
        self._frames: list = []
        self._index: dict[int, int] = {}
        self._cfg = self._compare = None
        # the image path's kernels loaded before the fork, the child's as well: the replayed
        # engine loads them anyway (core.clock.warm_engine), and the child then does not pay
        # numba's set-up and the kernels' loading a second time (~0.3 s CPU)
        from core.detect import WallDetector
        WallDetector().warm()
        # to the child: a pipe (the frames, go and stop); from it: a socket whose messages this
        # process reads many at a time, unblocked (one read where a Connection took three calls)
        theirs, ours = Pipe(duplex=False)
        results, out = socket.socketpair()
        pid = os.fork()
        if pid == 0:   # the child: work, and leave without the parent's exit handlers
            code = 0
            try:
                ours.close()
                results.close()
                # the lowest priority: with a core free it runs as fast; on a machine with
                # none (the scheduler shares one among the replay's processes) it takes
                # what the replay leaves, not half the replay's share
                os.nice(19)
                _child(theirs, out)
            except BaseException:   # noqa: BLE001 - EOF or a broken pipe: the replay is over
                code = 1
            finally:
                os._exit(code)
        theirs.close()
        out.close()
        results.setblocking(False)
        self._conn: Any = ours
        self._results = results
        self._buf = bytearray()
        self._pid = pid
        self._finalizer = weakref.finalize(self, _end, pid, ours, results)

    @property
    def alive(self) -> bool:
        return self._conn is not None

    def hand_over(self, inputs: Any) -> None:
        """Hand the child the frames of ``inputs`` (:func:`tools.replay.load_inputs`'), in
        the order the replayed engine meets them."""
        self._frames = _frames(inputs)
        total, n = 0, 0
        for f in self._frames:
            total += f.image.nbytes
            if total > HAND_OVER_BYTES:
                break
            n += 1
        del self._frames[n:]   # (those past the budget: detected here)
        self._index = {id(f.image): k for k, f in enumerate(self._frames)}
        self._send(("frames", len(self._frames)))
        try:
            for f in self._frames:
                if self._conn is None:
                    return
                img = np.ascontiguousarray(f.image, np.uint8)
                self._conn.send((float(f.t), img.shape, np.asarray(f.bearings), f.range_start,
                                 f.bin_m, f.source, f.sound_speed))
                self._conn.send_bytes(img.reshape(-1))   # (a 1-D view: its length in bytes)
        except OSError:
            self.close()

    def wait_ready(self, timeout_s: float) -> bool:
        """Wait until the child has the frames (True), or is gone or ``timeout_s`` passed
        (False): for a test that wants every frame from the child."""
        while self._conn is not None and not self._ready:
            if not self._pull(timeout_s):
                break
        return self._ready and self.alive

    def start(self, detector: Any, mount: Any) -> None:
        """A replay begins, ``detector`` (the replayed engine's) in the state it starts in,
        its frames corrected by ``mount``: the child told to work them out."""
        self.taken = 0
        self._late = False
        self._cfg, self._compare = detector.config, detector.compare_fits
        self._gen += 1
        self._next, self._got = 0, {}
        self._send(("go", self._gen, detector.config, detector.compare_fits,
                    detector.rng_states(), mount))

    def finish(self) -> None:
        """The replay is over: the child told to stop working its frames."""
        self._send(("stop", self._gen))
        self._got = {}

    def close(self) -> None:
        """End the child now."""
        self._conn = None
        self._finalizer()

    def _take(self, msg: tuple) -> None:
        """One message from the child."""
        if msg[0] == "frame":
            if msg[1] == self._gen:
                self._got[msg[2]] = msg[3]
                self._next = msg[2] + 1
        elif msg[0] == "ready":
            self._ready = msg[1] == len(self._frames)

    def _send(self, msg: tuple) -> None:
        if self._conn is None:
            return
        try:
            self._conn.send(msg)
        except OSError:
            self.close()

    def _receive(self, k: int) -> None:
        """Take in what the child has sent, up to frame ``k`` (waiting up to :data:`WAIT_S`
        when the child is on ``k`` itself, :data:`WAIT_BEHIND_S` when it is behind). Once a
        wait has run out (the child had no core, or is slower than the replay), no frame is
        waited for until the child has one ready unwaited: a child that cannot keep up costs
        the replay one wait, not one a frame."""
        if self._next > k:
            self._late = False   # ahead again
        while self._next <= k and self._conn is not None:
            wait = (0.0 if not self._ready or self._late else WAIT_S if self._next == k
                    else WAIT_BEHIND_S)
            if not self._pull(wait):
                if wait > 0.0:
                    self._late = True
                return

    def _pull(self, wait: float) -> bool:
        """Read what the child has sent (waiting up to ``wait`` s when nothing has come) and
        take in its whole messages; False when nothing came, or the child is gone."""
        try:
            try:
                data = self._results.recv(1 << 20)
            except BlockingIOError:
                if wait <= 0.0 or not select.select([self._results], [], [], wait)[0]:
                    return False
                data = self._results.recv(1 << 20)
        except BlockingIOError:
            return False
        except OSError:
            self.close()
            return False
        if not data:   # the child is gone
            self.close()
            return False
        buf = self._buf
        buf += data
        i, n = 0, len(buf)
        with memoryview(buf) as view:
            while n - i >= 4:
                size = int.from_bytes(view[i:i + 4], "little")
                if n - i - 4 < size:
                    break
                self._take(pickle.loads(view[i + 4:i + 4 + size]))
                i += 4 + size
        del buf[:i]
        return True

    def __call__(self, frame: Any, detector: Any) -> tuple | None:
        """The child's stages of ``frame`` and its generators' states after them, when they
        are what ``detector`` would work out itself now (module docstring); else None."""
        k = self._index.get(id(frame.image))
        if k is None or self._conn is None:
            return None
        self._receive(k)
        res = self._got.pop(k, None)
        for old in [j for j in self._got if j < k]:   # frames the engine did not ask for
            del self._got[old]
        if res is None:   # (the child, behind, works this frame too: its generators stay
            return None   # the engine's, which detects it here with the same draws)
        key, before, sent, after = res
        cfg = detector.config
        if ((cfg is not self._cfg and cfg != self._cfg) or detector.compare_fits != self._compare
                or key != _frame_key(frame) or detector.rng_states() != before):
            return None
        self.taken += 1
        return _stages(sent, frame), after


__all__ = ["DetectionAhead", "HAND_OVER_BYTES", "WAIT_BEHIND_S", "WAIT_S", "default_jobs"]
