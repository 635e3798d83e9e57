"""The lockstep run's recorder in a child process writes the file the writer thread writes."""
from __future__ import annotations

import json

import pytest

from core.clock import run_lockstep
from core.engine import Engine
from core.recording import open_recorder
from core.recording.process import ProcessRecorder
from core.recording.reader import json_default, read_recording
from core.recording.writer import McapRecorder
from sim.scenario import build, load_scenario

#: what depends on the wall clock (log times, the detector's compute time, the recorder's own
#: status messages and the log lines' sequence numbers they shift) or names the file, not on
#: the run
WALL_CLOCK_KEYS = ("timestamp", "wall_ns", "compute_ms", "line", "file")


def _strip(x):
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items() if k not in WALL_CLOCK_KEYS}
    if isinstance(x, list):
        return [_strip(v) for v in x]
    return x


def _record(rec, seconds: float, engine=Engine) -> None:
    sim, link, cfg = build(load_scenario("paper-calm"), 2)
    eng = engine(rec.tap(link), cfg, recorder=rec)
    rec.attach(eng, {"scenario": "paper-calm", "seed": 2})
    rec.write("header", 0.0, {"scenario": "paper-calm", "seed": 2})
    eng.command({"op": "arm"})
    run_lockstep(eng, link, seconds)
    eng.command({"op": "set", "values": {"x_d": 1.4}})    # a configuration change, recorded
    run_lockstep(eng, link, 1.0)
    rec.write("summary", eng.t, {"ticks": 1})
    rec.close()


def _messages(path) -> tuple[list, dict]:
    r = read_recording(path)
    assert r.finished and r.cut is None and not r.damage
    msgs = [(m.topic, _strip(json.loads(json.dumps(m.data, default=json_default)))) for m in r.messages
            if not m.topic.endswith("/recorder")]
    return msgs, {k: {kk: vv for kk, vv in v.items() if kk != "t"} for k, v in r.metadata.items()}


def test_the_process_recorder_writes_what_the_writer_thread_writes(tmp_path):
    """4 s of paper-calm (8 sonar frames, a fix each, a set command) recorded by each: the same
    messages on the same topics in the same order, field for field, but for the wall clock."""
    thread_rec = McapRecorder(tmp_path / "thread.mcap", lossless=True)
    thread_rec.png_images = False   # the process recorder's raw images (before any item is queued)
    _record(thread_rec, 3.0)
    proc = open_recorder(tmp_path / "process.mcap", lossless=True)
    assert isinstance(proc, ProcessRecorder)
    _record(proc, 3.0)
    thread, meta_t = _messages(tmp_path / "thread.mcap")
    process, meta_p = _messages(tmp_path / "process.mcap")
    topics = [t for t, _ in thread]
    assert topics.count("/sonarservo/sonar/image") == 8 and "/sonarservo/config" in topics
    assert len(process) == len(thread)
    assert process == thread
    assert meta_p == meta_t and set(meta_p) == {"header", "summary", "recording"}
    st = proc.status()
    assert st["failure"] is None and st["frames"] == 8 and st["frames_dropped"] == 0
    assert st["records_dropped"] == 0 and proc.child_cpu_s > 0.0
    assert not (tmp_path / "process.mcap.recording").exists()     # finished: no marker left


def test_a_ring_smaller_than_the_run_makes_the_loop_wait_and_loses_nothing(tmp_path, monkeypatch):
    """The ticks', polls' and frames' numbers go through a ring of 512 kB (some 2.5 s of the
    run): the loop goes round it several times and waits for the child to read it (the child
    stopped until the loop first waits: one ready at once keeps pace); the file is the writer
    thread's all the same, message for message."""
    import os
    import signal
    import threading
    from core.recording import process as P
    from helpers import wait_for
    monkeypatch.setattr(P, "RING_BYTES", 512 << 10)
    thread_rec = McapRecorder(tmp_path / "thread.mcap", lossless=True)
    thread_rec.png_images = False
    _record(thread_rec, 3.0)
    proc = ProcessRecorder(tmp_path / "process.mcap")
    assert proc.ready.wait(30.0)
    os.kill(proc._proc.pid, signal.SIGSTOP)
    heads = []
    room = proc._room

    def noted(need):
        heads.append(proc._head)
        return room(need)
    monkeypatch.setattr(proc, "_room", noted)

    def go_on_once_waited() -> None:
        wait_for(lambda: proc.ring_waits > 0, 60.0)
        os.kill(proc._proc.pid, signal.SIGCONT)
    waker = threading.Thread(target=go_on_once_waited, daemon=True)
    waker.start()
    _record(proc, 3.0)
    waker.join(60.0)
    assert max(heads) > P.RING_BYTES and proc.ring_waits > 0   # round it, and waited
    thread, meta_t = _messages(tmp_path / "thread.mcap")
    process, meta_p = _messages(tmp_path / "process.mcap")
    assert [t for t, _ in process].count("/sonarservo/sonar/image") == 8
    assert process == thread and meta_p == meta_t
    assert proc.status()["records_dropped"] == 0 and proc.status()["frames_dropped"] == 0


def test_a_poll_too_long_for_the_ring_goes_through_the_pipe_whole(tmp_path, monkeypatch):
    """A poll of 20 000 gyro samples (640 kB of numbers, more than the whole 512 kB ring, for
    which the loop would wait for ever) is handed over through the pipe instead: every sample
    recorded, in order."""
    from core import messages as M
    from core.recording import process as P
    monkeypatch.setattr(P, "RING_BYTES", 512 << 10)
    rec = ProcessRecorder(tmp_path / "long.mcap")
    rec.inputs(0.5, [M.GyroSample(0.5 + 1e-4 * i, 0.01 * i) for i in range(20_000)], True)
    rec.inputs(0.52, [M.GyroSample(0.52, -0.25)], True)   # and one the ring holds, after it
    rec.close()
    r = read_recording(tmp_path / "long.mcap")
    gyro = r.topic("/sonarservo/in/gyro")
    assert [m.data["r"] for m in gyro] == [0.01 * i for i in range(20_000)] + [-0.25]
    assert [m.data["n"] for m in r.topic("/sonarservo/in/poll")] == [20_000, 1]
    assert rec.status()["records_dropped"] == 0


class _IntErrors(Engine):
    """An engine whose tick errors hold an int now and then (``e_z`` 0 every 7th tick): a tick
    the ring cannot hold as floats."""

    def _control(self, est):
        tau = super()._control(est)
        self._n = getattr(self, "_n", 0) + 1
        if self._n % 7 == 0:
            self.errors = {**self.errors, "e_z": 0}
        return tau


def test_a_tick_the_ring_cannot_hold_as_numbers_goes_through_the_pipe_in_its_place(tmp_path):
    """Ticks whose errors hold an int (``0``, not ``0.0``) are built in the loop and handed
    over through the pipe, in their places among the ring's: the file is the writer thread's
    (the tick's CDR holds the int as the float64 it equals)."""
    thread_rec = McapRecorder(tmp_path / "thread.mcap", lossless=True)
    thread_rec.png_images = False
    _record(thread_rec, 2.0, _IntErrors)
    _record(ProcessRecorder(tmp_path / "process.mcap"), 2.0, _IntErrors)
    thread, _ = _messages(tmp_path / "thread.mcap")
    process, _ = _messages(tmp_path / "process.mcap")
    ticks = [m for t, m in process if t == "/sonarservo/tick"]
    assert sum(1 for m in ticks if m["errors"]["e_z"] == 0) >= 10
    assert process == thread


class _BadFixRecords(Engine):
    """An engine whose fix record cannot be built for every other fix (its builder raises)."""

    _fixes = 0

    @classmethod
    def fix_record(cls, fix):
        cls._fixes += 1
        if cls._fixes % 2 == 0:
            raise ValueError("a fix record that cannot be built")
        return super().fix_record(fix)


def test_a_fix_record_that_cannot_be_built_is_counted_dropped_as_the_writer_thread_counts_it(tmp_path):
    """The lockstep recorder builds a fix's record at its hand-over, not in the tick: one whose
    builder raises is left out and counted (``records_dropped``), the loop and the rest of the
    file untouched, as the writer thread (which builds it in its thread) does."""
    thread_rec = McapRecorder(tmp_path / "thread.mcap", lossless=True)
    thread_rec.png_images = False
    _BadFixRecords._fixes = 0
    _record(thread_rec, 2.0, _BadFixRecords)
    bad_thread = _BadFixRecords._fixes // 2
    proc = ProcessRecorder(tmp_path / "process.mcap")
    _BadFixRecords._fixes = 0
    _record(proc, 2.0, _BadFixRecords)
    bad = _BadFixRecords._fixes // 2
    thread, _ = _messages(tmp_path / "thread.mcap")
    process, _ = _messages(tmp_path / "process.mcap")
    assert bad == bad_thread >= 3
    assert process == thread
    assert [t for t, _ in process].count("/sonarservo/fix") == _BadFixRecords._fixes - bad
    assert proc.status()["records_dropped"] == thread_rec.status()["records_dropped"] == bad


def test_every_nth_frame_only_and_a_locked_file_refused(tmp_path):
    """--record-frames 2 keeps frames 1, 3, 5, 7 of 8; a second recorder of the same file while
    the first writes it is refused with the writer's one-line reason, before any run."""
    rec = ProcessRecorder(tmp_path / "every2.mcap", frame_every=2)
    with pytest.raises(ValueError, match="is being written by another running process"):
        ProcessRecorder(tmp_path / "every2.mcap")
    _record(rec, 3.0)
    msgs, _ = _messages(tmp_path / "every2.mcap")
    assert [t for t, _ in msgs].count("/sonarservo/sonar/image") == 4
    assert rec.status()["frames"] == 4


def test_a_parent_gone_before_the_child_is_ready_still_gets_a_finished_file(tmp_path):
    """A run so short (or killed so early) that its process is gone before the recorder's child
    has started: the child's "ready" meets a closed pipe, and it still writes what it was
    handed and finishes the file, marker removed (it used to die of the broken pipe there,
    leaving the file unfinished and locked)."""
    import os
    from pathlib import Path
    from core.recording import process
    from core.recording.recover import RecordingLock
    from core.recording.writer import FLUSH_S, MAX_PENDING_FRAMES, software_version
    path = tmp_path / "short.mcap"
    lock = RecordingLock(str(path))
    started = process._Child()   # as prestart starts it
    child = started.proc
    child.stdout.close()   # the parent's end of the child's reports: nobody reads them any more
    ring_fd, ring = process._shared_ring(1 << 16)
    started.start((str(path), 1, MAX_PENDING_FRAMES, FLUSH_S, software_version()["sonarservo"], 1 << 16),
                  (lock._fd, ring_fd))
    os.close(lock._fd)
    os.close(ring_fd)
    lock._fd = None
    child.stdin.close()    # and its run is over: the end of the pipe
    assert child.wait(timeout=60) == 0
    ring.close()
    assert not Path(str(path) + ".recording").exists()
    assert read_recording(path).finished


def test_a_child_started_ahead_is_taken_by_the_recorder_and_one_never_taken_ends_writing_nothing(tmp_path):
    """``prestart`` (``sonarservo run --record`` calls it first thing): the recorder opened next
    takes that child (its imports done beside the run's set-up) and the recording is whole; a
    child started ahead that no recorder takes reads the end of its pipe and exits, no file."""
    from core.recording import process
    process.prestart()
    ahead = process._STARTED[0].proc
    rec = ProcessRecorder(tmp_path / "ahead.mcap")
    assert rec._proc is ahead and not process._STARTED
    _record(rec, 1.0)
    assert read_recording(tmp_path / "ahead.mcap").finished
    process.prestart()
    left = process._STARTED.pop()
    left.proc.stdin.close()   # this process' end, as its exit closes it
    assert left.proc.wait(timeout=60) == 0
    left.sock.close()
    left.proc.stdout.close()
    assert list(tmp_path.iterdir()) == [tmp_path / "ahead.mcap"]


def test_a_forked_child_holds_none_of_its_parents_files_and_writes_what_a_started_one_writes(
        tmp_path, monkeypatch):
    """The recorder's child forked from this process (Linux: ``fork.FORK``) keeps none of
    the fds it inherited but its pipes and socket (a pipe of this process' whose write end is
    closed here reads its end though the child lives) and writes the file a started child
    (``python -S -c _BOOT``, ``FORK`` False) writes, message for message but for the wall clock."""
    import os
    import select
    import sys
    from core.recording import process
    if not sys.platform.startswith("linux"):
        pytest.skip("the child is forked on Linux only")
    # (the fork itself: whether a thread left by another test would make it start the child
    # instead is test_the_child_is_started_not_forked_while_another_thread_runs's)
    from core.recording import fork
    monkeypatch.setattr(fork, "_may_fork", lambda: fork.FORK)
    r, w = os.pipe()
    try:
        forked = ProcessRecorder(tmp_path / "forked.mcap")
        assert isinstance(forked._proc, process._Forked) and forked._proc.poll() is None
        os.close(w)
        w = -1
        assert select.select([r], [], [], 60.0)[0] and os.read(r, 1) == b""   # no copy left open
    finally:
        os.close(r)
        if w >= 0:
            os.close(w)
    _record(forked, 1.0)
    assert forked._proc.returncode == 0 and forked.child_cpu_s > 0.0
    monkeypatch.setattr(fork, "FORK", False)
    started = ProcessRecorder(tmp_path / "started.mcap")
    assert not isinstance(started._proc, process._Forked)
    _record(started, 1.0)
    assert started._proc.returncode == 0
    assert _messages(tmp_path / "forked.mcap") == _messages(tmp_path / "started.mcap")


def test_the_child_is_started_not_forked_while_another_thread_runs():
    """A fork copies the locks other threads hold (an output buffer's, a handler's) into a
    child that would wait on them for ever: in a fresh process (no thread of pytest's) the
    recorder's child is forked while the process has no other Python thread, and started
    (``python -S -c _BOOT``) while a thread runs, as the console's and the live core's do."""
    import subprocess
    import sys
    from pathlib import Path
    if not sys.platform.startswith("linux"):
        pytest.skip("the child is forked on Linux only")
    code = ("import threading\n"
            "from core.recording import process\n"
            "def kind():\n"
            "    child = process._Child()\n"
            "    forked = isinstance(child.proc, process._Forked)\n"
            "    child.discard()\n"
            "    return 'forked' if forked else 'started'\n"
            "alone = kind()\n"
            "stop = threading.Event()\n"
            "worker = threading.Thread(target=stop.wait)\n"
            "worker.start()\n"
            "beside = kind()\n"
            "stop.set()\n"
            "worker.join()\n"
            "print(alone, beside, kind())\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["forked", "started", "forked"]


def test_a_parent_that_dies_mid_run_leaves_a_finished_file(tmp_path):
    """The run's process killed (os._exit) 2 s into a recorded lockstep run, never closing its
    recorder: the child reads the end of its pipe, writes what it was handed, the summary and
    the footer, and removes the marker: the file opens whole, its ticks up to the last hand-over."""
    import os
    import subprocess
    import sys
    import time
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    path = tmp_path / "killed.mcap"
    code = ("import os\n"
            "from core.clock import run_lockstep\nfrom core.engine import Engine\n"
            "from core.recording import open_recorder\nfrom sim.scenario import build, load_scenario\n"
            f"rec = open_recorder({str(path)!r}, lossless=True)\n"
            "sim, link, cfg = build(load_scenario('paper-calm'), 1)\n"
            "eng = Engine(rec.tap(link), cfg, recorder=rec)\nrec.attach(eng, {})\n"
            "eng.command({'op': 'arm'})\nrun_lockstep(eng, link, 2.0)\n"
            "rec._hand_over()\nos._exit(3)\n")
    env = dict(os.environ, PYTHONPATH=str(root))
    out = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, timeout=120)
    assert out.returncode == 3
    marker = Path(str(path) + ".recording")
    give_up = time.monotonic() + 60.0
    while marker.exists() and time.monotonic() < give_up:   # the child finishing on its own
        time.sleep(0.05)
    assert not marker.exists()
    r = read_recording(path)
    assert r.finished and r.cut is None and not r.damage
    ticks = r.topic("/sonarservo/tick")
    assert len(ticks) == 100 and ticks[-1].data["t"] == pytest.approx(2.0)


def test_a_recorder_child_that_dies_while_the_loop_waits_on_it_stops_the_recording_not_the_loop(
        tmp_path, monkeypatch):
    """paper-waves (its waves on the vehicle) recorded through a 512 kB ring whose child is
    stopped (SIGSTOP): the loop fills the ring and waits for room; the child is then killed.
    The loop stops waiting and runs its 6 s to the end, its mode and thrust those of the same
    run unrecorded; the recording stops with the recorder's reason (its health row stale, saying so), what the
    loop could no longer hand over counted as dropped, and the close returns."""
    import os
    import signal
    import threading
    from core.recording import process as P
    from helpers import recorded_with_a_stopped_child, unrecorded_paper_waves, wait_for
    monkeypatch.setattr(P, "RING_BYTES", 512 << 10)
    rec, eng, link = recorded_with_a_stopped_child(tmp_path / "dead.mcap")

    def kill_once_waited() -> None:   # the loop is waiting for the stopped child's room
        if wait_for(lambda: rec.ring_waits > 0, 60.0):
            os.kill(rec._proc.pid, signal.SIGKILL)
    killer = threading.Thread(target=kill_once_waited, daemon=True)
    killer.start()
    run_lockstep(eng, link, 6.0)
    killer.join(60.0)
    assert rec.ring_waits > 0
    assert eng.t == pytest.approx(6.0, abs=0.05)
    # the loop flies on as an unrecorded one does: the same mode and thrust, to the bit
    alone = unrecorded_paper_waves(6.0)
    assert eng.mode == alone.mode and eng.tau.tolist() == alone.tau.tolist() and any(eng.tau)
    assert wait_for(lambda: rec.failure is not None, 30.0)
    assert rec.failure.startswith("recording stopped: the recorder process exited")
    row = rec.link_health()
    assert row.stale and row.detail == rec.failure
    assert rec.status()["records_dropped"] > 0
    rec.close()
    assert rec._proc.returncode == -signal.SIGKILL


def _plain(x):
    """``x`` as comparable plain values: a dataclass as its class and fields, an array as its
    dtype, shape and bytes (a sonar frame's dataclass compares by identity)."""
    import dataclasses
    import numpy as np
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return (type(x), {f.name: _plain(getattr(x, f.name)) for f in dataclasses.fields(x)})
    if isinstance(x, np.ndarray):
        return ("array", x.dtype.str, x.shape, x.tobytes())
    if type(x).__name__ == "_PixelsInRing":   # a frame whose pixels went into the ring
        return (type(x), _plain(x.__reduce__()[1]))
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return type(x)(_plain(v) for v in x)
    if isinstance(x, float) and x != x:   # (NaN, a fix's nis without a variance: equal here)
        return ("nan",)
    return x


def test_the_loops_pickler_gives_the_child_what_pickle_gives_it(tmp_path):
    """Every item a recorded 2 s run of paper-calm hands over through the pipe (the polls with
    a sonar frame, the frame's fields but its pixels (in the ring) and the samples beside it,
    fixes' numbers, the configuration and state, health rows; the ticks and the other polls go through
    the ring) unpickles from the loop's pickler exactly as from ``pickle.dumps``: same types,
    every field; and the samples took the fields' reducer, not dataclasses' own."""
    import pickle
    from core import messages as M
    from core.recording import process as P
    items = []

    class Keep(ProcessRecorder):
        def _put(self, item):
            items.append(item)
            super()._put(item)
    _record(Keep(tmp_path / "kept.mcap"), 1.0)
    kinds = {it[0] for it in items}
    assert {"poll", "rec", "config_start", "health"} <= kinds   # (the start's config: its version the child's)
    samples = {type(s) for it in items if it[0] == "poll" for s in it[3]}
    assert {M.GyroSample, P._PixelsInRing} <= samples
    for it in items:
        assert _plain(pickle.loads(P._dumps(it))) == _plain(pickle.loads(pickle.dumps(it)))
    assert P._LoopPickler._reducers[M.GyroSample] is not None


def test_a_paused_loops_ticks_reach_the_disk_though_no_more_come(tmp_path):
    """1 s of paper-calm recorded, handed over, and then the loop pauses (the recorder left
    open): the child closes its chunk within its flush interval all the same, so the file on
    disk, read as a killed core's would be, holds every one of the 50 ticks before the close."""
    from helpers import wait_for
    path = tmp_path / "paused.mcap"
    rec = ProcessRecorder(path, flush_s=0.2)
    sim, link, cfg = build(load_scenario("paper-calm"), 2)
    eng = Engine(rec.tap(link), cfg, recorder=rec)
    rec.attach(eng, {"scenario": "paper-calm", "seed": 2})
    eng.command({"op": "arm"})
    run_lockstep(eng, link, 1.0)
    rec._hand_over()

    def ticks_on_disk() -> int:
        try:
            return len(read_recording(path, {"/sonarservo/tick"}).messages)
        except ValueError:   # nothing complete on disk yet
            return 0
    assert wait_for(lambda: ticks_on_disk() == 50, timeout=60.0, step=0.1)
    rec.close()
    assert read_recording(path).finished


class _BadTickRecords(_IntErrors):
    """:class:`_IntErrors` whose tick record cannot be built for a tick the ring cannot hold
    (its builder raises, in the loop's hand-over)."""

    bad = 0

    @classmethod
    def tick_record(cls, mode, samples, est, tau, errors):
        if type(errors.get("e_z")) is int:
            cls.bad += 1
            raise ValueError("a tick record that cannot be built")
        return super().tick_record(mode, samples, est, tau, errors)


def test_a_tick_record_that_cannot_be_built_mid_batch_is_counted_dropped_and_the_run_goes_on(
        tmp_path):
    """A tick whose record raises as the loop builds it, among the ring's ticks of a batch, is
    left out and counted (``records_dropped``): the tick that hands over does not raise, and
    every other tick of the run (those after it in its batch too) is in the file."""
    thread_rec = McapRecorder(tmp_path / "thread.mcap", lossless=True)
    thread_rec.png_images = False
    _record(thread_rec, 2.0, _IntErrors)     # the reference: every tick, the bad ones too
    _BadTickRecords.bad = 0
    proc = ProcessRecorder(tmp_path / "process.mcap")
    _record(proc, 2.0, _BadTickRecords)
    bad = _BadTickRecords.bad
    thread, _ = _messages(tmp_path / "thread.mcap")
    process, _ = _messages(tmp_path / "process.mcap")
    ticks = [m for t, m in thread if t == "/sonarservo/tick"]
    good = [m for m in ticks if m["errors"]["e_z"] != 0]   # (the ints: 0; a real e_z is never exactly)
    assert bad == len(ticks) - len(good) >= 10
    assert [m for t, m in process if t == "/sonarservo/tick"] == good
    assert process[-1][1] == thread[-1][1]                  # the run's last message (the summary)
    assert proc.status()["records_dropped"] == bad


def test_the_close_returns_once_the_child_says_the_file_is_finished(tmp_path):
    """The child tells the parent the file is finished, with its CPU, and closes its pipe
    (``child._done``): the close returns then, not at the child's exit (its memory torn down
    first), which a thread of the parent's reaps (no zombie is left); the file is complete."""
    import os
    import threading
    rec = ProcessRecorder(tmp_path / "done.mcap")
    pid = rec._proc.pid
    _record(rec, 1.0)
    assert rec._child_done is not None and rec._child_done > 0.0
    assert rec._proc.returncode == 0 and rec.child_cpu_s > 0.0
    for t in threading.enumerate():
        if t.name == "core-recorder-reap":
            t.join()
    with pytest.raises(ChildProcessError):   # reaped: by the close itself or by its thread
        os.waitpid(pid, os.WNOHANG)
    assert _messages(tmp_path / "done.mcap")


@pytest.mark.skipif(not hasattr(__import__("os"), "SCHED_BATCH"), reason="Linux's scheduling policies")
def test_the_child_takes_its_cpu_from_its_own_share_and_never_preempts_the_loop(tmp_path):
    """The recorder's child is a session of its own (``sched.own_session``: Linux's autogroup
    gives it its own share of a busy machine, not the loop's) and, every thread of it (the
    disk's too) and the loop's status thread, runs as ``SCHED_BATCH`` (``sched.batch_policy``:
    their wake-ups wait for the scheduler's tick or a free core, their share of the CPU a
    nice-0 thread's); the loop's own thread keeps its policy and its session."""
    import os
    rec = ProcessRecorder(tmp_path / "batch.mcap")
    try:
        assert rec.ready.wait(30.0)
        assert os.getsid(rec._proc.pid) == rec._proc.pid != os.getsid(0)
        tids = [int(t) for t in os.listdir(f"/proc/{rec._proc.pid}/task")]
        assert len(tids) >= 2   # (its main thread and the one that sends the file to the disk)
        assert {os.sched_getscheduler(t) for t in tids} == {os.SCHED_BATCH}
        assert os.sched_getscheduler(rec._reader.native_id) == os.SCHED_BATCH
        assert os.sched_getscheduler(0) == os.SCHED_OTHER
    finally:
        rec.close()
