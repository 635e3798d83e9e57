"""Benchmark: what recording costs the control loop's tick, and how fast a recording replays.

    .venv/bin/python bench/bench_record.py [--repeats 5] [--duration 20]

The case: paper-calm in lockstep paced to real time (50 Hz ticks) with every sonar frame
padded to 3000 range bins x 256 beams, i.e. full-rate recording (2 Hz frames of 3000 x 256
plus every sample) with MCAP (:mod:`core.recording.writer`), the GIL switch interval of
``sonarservo core`` (0.5 ms).

What is measured, per tick, on the loop thread: the **tick work time**, the wall time of one
``Engine.tick()`` call (poll, fusion, control, thrust, detection of a frame, and every
recording hook: the link tap, the fix and tick hand-offs), timed around the call by this
script; it includes the time the loop waits for the GIL while the writer thread holds it,
which is the indirect cost of recording. The pacing sleep between ticks is not in it, so
the scheduler's wake-up latency (the noise of a period p99 on a shared machine) is not
either. Beside it the loop thread's CPU time for the tick (``time.thread_time``): the direct
cost of the hooks, free of GIL waits and of other processes.

Recording off and on run as alternating pairs in one process (off/on, on/off, ...; each
run ``--duration`` s of simulated time paced to real time). Per run: p99 and median of the
tick work time over all its ticks. Reported: the median over the runs of each, on - off and
on / off of those medians, and the median of the paired on - off differences; then
``sonarservo replay`` of the last recording: x real time.

``--child``: the lockstep recorder's child alone (:mod:`core.recording.process`, what
``sonarservo run --record`` writes with). A ``--duration`` s run of paper-calm seed
``--seed`` is recorded once, what its loop hands the child kept (the pipe's messages, and
with each the ring's bytes it tells the child of: the ticks', polls' and pixels' records);
then that same stream is fed, ``--repeats`` times, to the child's recorder (``_ChildRecorder``
and the ring's reader ``_RingReader`` over a ring of the feeding process, the ring's bytes put
where the loop wrote them before each message (not timed), the items, ``feed`` and
``_after_batch`` as ``_child`` calls them, to a real file) in a fresh
process of this tree and of ``--compare-tree DIR``'s (another checkout's ``core``),
alternated; CPU time of that thread (``time.thread_time``), ms per simulated second, and the
child's start-up measured apart (:data:`_STARTUP`: a recorder's child as ``sonarservo run
--record`` starts it, its CPU to open and finish an empty file). The files are then compared message for
message (topic, log and publish time, sequence, data; the recorder's own status rows, whose
counters and wall time differ from run to run, by count) and read back by the ``mcap``
package's reader. ``--profile`` feeds the stream once under cProfile (thread time) in this
process and prints where the child's time goes.
"""
from __future__ import annotations

import argparse
import atexit
import json
import os
import pickle
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

_ROOT = str(Path(__file__).resolve().parents[1])

#: every file this bench writes lies under one directory, removed when it ends (a 120 s
#: recording is ~28 MB: repeated runs had left gigabytes in the temporary directory)
_SCRATCH = tempfile.mkdtemp(prefix="sonarservo-bench-")
atexit.register(shutil.rmtree, _SCRATCH, True)


def _scratch(prefix: str) -> str:
    """A fresh directory under :data:`_SCRATCH`, removed with it at exit."""
    return tempfile.mkdtemp(prefix=prefix, dir=_SCRATCH)


if "--root" in sys.argv:   # another tree's core (--child's feeds of --compare-tree)
    _ROOT = str(Path(sys.argv[sys.argv.index("--root") + 1]).resolve())
sys.path.insert(0, _ROOT)

from core.messages import SonarFrame  # noqa: E402
from core.recording.writer import McapRecorder  # noqa: E402

#: replays of the last recording timed for the replay speed
REPLAYS = 9

BINS = 3000


class PadLink:
    """The simulated link with every frame padded to BINS range bins (zeros beyond)."""

    def __init__(self, link):
        self._link = link

    def __getattr__(self, name):
        return getattr(self._link, name)

    def poll(self):
        out = []
        for s in self._link.poll():
            if type(s) is SonarFrame and s.n_bins < BINS:
                img = np.zeros((BINS, s.n_beams), np.uint8)
                img[:s.n_bins] = s.image
                s = replace(s, image=img)
            out.append(s)
        return out


HOOKS = ("write", "write_tick", "write_fix", "inputs", "health", "link_health")


def _time_hooks(rec: McapRecorder, acc: list) -> None:
    """Time the recorder's loop-thread entry points: their wall time is added to ``acc[0]``."""
    clock = time.perf_counter

    def timed(f):
        def call(*args):
            t0 = clock()
            try:
                return f(*args)
            finally:
                acc[0] += clock() - t0
        return call
    for name in HOOKS:
        if hasattr(rec, name):
            setattr(rec, name, timed(getattr(rec, name)))


def one(duration: float, path: str | None) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict | None]:
    """One paced run, per tick in ms: (work time, loop-thread CPU time, time in the recorder's
    hooks), and the recorder's status."""
    from core.engine import Engine
    from sim.scenario import build, load_scenario
    sim, link, cfg = build(load_scenario("paper-calm"), 1)
    plink = PadLink(link)
    rec = McapRecorder(path) if path else None
    acc = [0.0]
    if rec:
        _time_hooks(rec, acc)
    eng = Engine(rec.tap(plink) if rec else plink, cfg, recorder=rec)
    if rec:
        rec.attach(eng, {"scenario": "paper-calm", "bench": True})
    eng.command({"op": "arm"})
    period = cfg.period_s
    n = int(round(duration / period))
    work = np.empty(n)
    cpu = np.empty(n)
    hooks = np.zeros(n)
    clock, tclock = time.perf_counter, time.thread_time
    next_t = clock()
    for i in range(n):  # as core.clock.run_lockstep, paced to real time
        link.advance(period)
        c0, w0 = tclock(), clock()
        eng.tick()
        w1, c1 = clock(), tclock()
        work[i], cpu[i], hooks[i] = w1 - w0, c1 - c0, acc[0]
        acc[0] = 0.0
        next_t += period  # the writer has the wall time a trial gives it, no more
        delay = next_t - clock()
        if delay > 0:
            time.sleep(delay)
    status = None
    if rec:
        rec.close()
        status = rec.status()
    return work * 1e3, cpu * 1e3, hooks * 1e3, status


def capture(duration: float, seed: int, stream: str) -> float:
    """Record a ``duration`` s lockstep run of paper-calm (``sonarservo run paper-calm --seed
    SEED --record``) and keep in ``stream`` what its loop handed the recorder's child: each
    message of the pipe (an 8-byte length, its pickle) and after it the bytes of the ring the
    message told the child of (the ticks', polls' and pixels' records since the head told
    before: an 8-byte start, an 8-byte length, the bytes); returns the simulated seconds."""
    import core.recording.process as P
    from sim.experiments.run import run_scenario
    from sim.scenario import load_scenario
    dumps, init = P._dumps, P.ProcessRecorder.__init__
    kept: list = []
    made: list = []
    told = [0]

    def keep(self, *a, **kw):
        made.append(self)
        init(self, *a, **kw)

    def ring_bytes(rec, head: int) -> bytes:
        """The ring's bytes from the head told before to ``head`` (round its end if need be)."""
        size, out, at = P.RING_BYTES, [], told[0]
        while at < head:
            off = at & (size - 1)
            n = min(head - at, size - off)
            out.append(bytes(rec._ring[P._RING_AT + off:P._RING_AT + off + n]))
            at += n
        return b"".join(out)

    def tee(obj):
        data = dumps(obj)
        chunk, start = b"", told[0]
        if type(obj) is tuple and obj and obj[0] == "items" and made:
            chunk = ring_bytes(made[-1], obj[1])
            told[0] = obj[1]
        kept.append(P._LEN.pack(len(data)) + data + P._LEN.pack(start) + P._LEN.pack(len(chunk)) + chunk)
        return data
    try:   # the child's arguments: its own pickle since session 18 (core.recording.fork)
        from core.recording.fork import _Child
    except ImportError:
        _Child = None
    start = getattr(_Child, "start", None)

    def told_args(self, args, fds):   # (kept first: what feed reads the child's options from)
        data = pickle.dumps(args, protocol=pickle.HIGHEST_PROTOCOL)
        kept.insert(0, P._LEN.pack(len(data)) + data + P._LEN.pack(0) + P._LEN.pack(0))
        return start(self, args, fds)
    P._dumps, P.ProcessRecorder.__init__ = tee, keep
    if start is not None:
        _Child.start = told_args
    tmp = _scratch("bench-record-child-")
    _TMP.append(tmp)
    try:
        run_scenario(load_scenario("paper-calm"), seed, duration, keep_series=False,
                     record=os.path.join(tmp, "run.mcap"))
    finally:
        P._dumps, P.ProcessRecorder.__init__ = dumps, init
        if start is not None:
            _Child.start = start
    with open(stream, "wb") as fh:
        fh.write(b"".join(kept))
    return duration


def feed(stream: str, out: str) -> dict:
    """The child's work on ``stream`` (:func:`capture`'s), in this thread, into ``out``: each
    message unpickled, the ring's bytes it told of put into a ring of this process (their
    copying not timed), its items fed to the child's recorder in their places among the
    ring's records and a batch's end as ``_child`` has them (``_take_batch``), the close; thread
    CPU s of it, and the file's counters."""
    import core.recording.process as P
    try:   # the child's side: its own module since session 18 (an older tree's in process)
        import core.recording.child as C
    except ImportError:
        C = P
    try:   # the ring's layout (the frames' _PixelsInRing): its own module since session 19
        import core.recording.ring  # noqa: F401
    except ImportError:   # (a stream captured here, fed to an older tree: its process' names)
        sys.modules["core.recording.ring"] = P
    with open(stream, "rb") as fh:
        data = fh.read()
    frames, at, L = [], 0, P._LEN
    while at < len(data):
        n = L.unpack_from(data, at)[0]
        raw = data[at + 8:at + 8 + n]
        start, k = L.unpack_from(data, at + 8 + n)[0], L.unpack_from(data, at + 16 + n)[0]
        frames.append((raw, start, data[at + 24 + n:at + 24 + n + k]))
        at += 24 + n + k
    first = pickle.loads(frames[0][0])
    frame_every, max_frames, flush_s, size = first[1], first[2], first[3], first[-1]
    from core.recording import writer
    writer._SONARSERVO_VERSION = first[4]   # handed over, as the child has it (_child)
    fd, mm = P._shared_ring(size)
    c0 = time.thread_time()
    copying = 0.0
    # (None: the writer's own default, as the child takes it: _child)
    opts = {k: v for k, v in (("max_pending_frames", max_frames), ("flush_s", flush_s)) if v is not None}
    rec = C._ChildRecorder(out, frame_every=frame_every, lossless=True, **opts)
    ring = C._RingReader(rec, fd, size)
    take = getattr(C, "_take_batch", None) or _take_batch_before
    for raw, start, chunk in frames[1:]:
        msg = pickle.loads(raw)
        if msg[0] == "close":
            break
        if msg[0] == "anchor":
            if rec._anchor is None:
                rec._anchor = msg[1]
            continue
        c1 = time.thread_time()
        pos, view = start, memoryview(chunk)
        while view:   # the bytes where the loop wrote them (round the ring's end)
            off = pos & (size - 1)
            n = min(len(view), size - off)
            mm[P._RING_AT + off:P._RING_AT + off + n] = view[:n]
            view, pos = view[n:], pos + n
        copying += time.thread_time() - c1
        take(ring, rec, msg)   # as _child takes a batch
    rec.close()
    cpu = time.thread_time() - c0 - copying
    mm.close()
    st = rec.status()
    return {"cpu": cpu, "messages": st["messages"], "bytes": os.path.getsize(out),
            "failure": st["failure"], "error": st["error"]}


def _take_batch_before(ring, rec, msg) -> None:
    """A tree from before ``core.recording.process._take_batch`` (``--compare-tree`` of an
    older checkout): its ``_child``'s loop as it was there."""
    _, head, batch = msg
    for pos, ns, item in batch:
        ring.read(pos)
        if item[0] == "name":
            ring.names[int(item[1])] = item[2]
        else:
            rec.feed(ns, ring.frames(item) if item[0] == "poll" else item)
    ring.read(head)
    rec._after_batch()


def _messages(path: str) -> tuple[list, int]:
    """A recording's messages as (topic, schema, log time, publish time, data), read by the
    ``mcap`` package's own reader (its summary and CRCs checked), the recorder's status rows
    left out and counted; the file's own name (the journal's Log messages say it) as
    ``<file>``. ``data`` the message's value as the project's reader gives it (JSON text of
    it; a CDR message's the JSON record it reads into), ``schema`` the JSON schema's name (a
    CDR channel's the one it stands for; a scene's spheres and format 3's point cloud of the
    same returns left out): a recording of JSON messages only (format 1, a tree before the CDR
    channels) and one with them compare message for message."""
    from mcap.reader import make_reader
    from core.recording import schemas as S
    from core.recording.reader import message_value
    try:   # (a tree of format 3 or later: a CDR image's pixels, bytes, as its JSON's base64)
        from core.recording.reader import json_default
    except ImportError:
        json_default = None
    json_title = {S.TICK_CDR.title: S.TICK_CDR.json_title, S.POLL_CDR.title: S.POLL_CDR.json_title,
                  **{c.title: c.json_title for c in S.SAMPLE_CDR.values()},
                  "sensor_msgs/msg/Image": "foxglove.RawImage", "sonarservo_msgs/msg/Fix": "sonarservo.Fix"}
    out, status, seq = [], 0, []
    name = path.encode()
    with open(path, "rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        for schema, channel, m in reader.iter_messages(log_time_order=False):
            if channel.topic == "/sonarservo/recorder":
                status += 1
                seq.append(m.sequence)
                continue
            seq.append(m.sequence)
            if channel.topic == "/sonarservo/returns":   # format 3's: the spheres of a scene before
                continue
            value = message_value(schema.name, channel.message_encoding, m.data)
            if channel.topic == "/sonarservo/wall_points":   # (format 3's without them)
                value["entities"] = [{k: v for k, v in e.items() if k != "spheres"} for e in value["entities"]]
            if schema.name == "foxglove.Log":   # its line: its sequence number (format 3's clouds count)
                value.pop("line", None)
            data = json.dumps(value, default=json_default).encode()
            out.append((channel.topic, json_title.get(schema.name, schema.name), m.log_time, m.publish_time,
                        data.replace(name, b"<file>")))
    # a message's sequence number counts the status rows before it (written once a second of
    # wall time): the same numbers, 0, 1, 2, ..., over the whole file
    assert sorted(seq) == list(range(len(seq))), path
    return out, status


def child(a: argparse.Namespace) -> int:
    """``--child`` (module docstring)."""
    tmp = _scratch("bench-record-child-")
    _TMP.append(tmp)
    stream, d = a.stream or os.path.join(tmp, "stream.bin"), a.duration
    if not (a.stream and os.path.exists(a.stream)):
        capture(a.duration, a.seed, stream)
    print(f"{'captured' if stream != a.stream else 'the stream of'} {d:g} s of paper-calm seed {a.seed}: "
          f"{os.path.getsize(stream) / 1e6:.1f} MB handed to the child; load {os.getloadavg()[0]:.2f}", flush=True)
    if a.profile:
        import cProfile
        import pstats
        pr = cProfile.Profile(time.thread_time)
        pr.enable()
        got = feed(stream, os.path.join(tmp, "profiled.mcap"))
        pr.disable()
        print(f"under the profiler: {got['cpu'] / d * 1e3:.2f} ms CPU per simulated s")
        pstats.Stats(pr).sort_stats("tottime").print_stats(a.top)
        pstats.Stats(pr).sort_stats("cumulative").print_stats(a.top)
        return 0
    trees = {"this tree": _ROOT}
    if a.compare_tree:
        trees["other"] = str(Path(a.compare_tree).resolve())
    got: dict = {k: [] for k in trees}
    starts: dict = {k: [] for k in trees}
    files = {}
    for r in range(a.repeats):
        for name in (list(trees) if r % 2 == 0 else list(trees)[::-1]):
            out = os.path.join(tmp, f"{name.replace(' ', '-')}-{r}.mcap")
            env = dict(os.environ, PYTHONPATH=trees[name])
            res = subprocess.run([sys.executable, __file__, "--child-feed", stream, out, "--root", trees[name]],
                                 capture_output=True, text=True, env=env, check=True)
            one = json.loads(res.stdout.strip().splitlines()[-1])
            got[name].append(one)
            if name in files:
                os.unlink(out)   # the first file of each tree is kept, for the comparison
            files.setdefault(name, out)
            res = subprocess.run([sys.executable, "-c", _STARTUP], capture_output=True, text=True,
                                 check=True, cwd=trees[name], env=env)
            starts[name].append(float(res.stdout.strip().splitlines()[-1]))
            print(f"round {r} {name}: child {one['cpu'] / d * 1e3:.2f} ms CPU per simulated s, "
                  f"start-up {starts[name][-1] * 1e3:.0f} ms, {one['messages']} messages, "
                  f"{one['bytes'] / 1e6:.2f} MB; load {os.getloadavg()[0]:.2f}", flush=True)
            if one["failure"] or one["error"]:
                print(f"  failure {one['failure']}, error {one['error']}")
    med = statistics.median
    for name, tree in trees.items():
        c = [x["cpu"] / d * 1e3 for x in got[name]]
        print(f"{name} ({tree}): child {med(c):.2f} ms CPU per simulated s (median of {len(c)}: "
              f"{' '.join(f'{x:.2f}' for x in c)}); its start-up {med(starts[name]) * 1e3:.0f} ms once "
              f"({med(starts[name]) / d * 1e3:.2f} ms per simulated s of this run); "
              f"file {got[name][0]['bytes'] / 1e6:.2f} MB")
    if "other" in trees:
        pairs = [b["cpu"] / o["cpu"] for b, o in zip(got["this tree"], got["other"])]
        print(f"this tree / other, paired: median {med(pairs):.3f} ({' '.join(f'{x:.3f}' for x in pairs)})")
        mine, mine_st = _messages(files["this tree"])
        theirs, theirs_st = _messages(files["other"])
        same = mine == theirs
        print(f"files: {len(mine)} and {len(theirs)} messages (+ {mine_st} and {theirs_st} status rows); "
              f"the same message for message: {same}")
        if not same:
            for i, (x, y) in enumerate(zip(mine, theirs)):
                if x != y:
                    print(f"  first difference at message {i}: {x[:4]} {x[4][:120]!r} / {y[:4]} {y[4][:120]!r}")
                    break
            return 1
    return 0


#: the child's start-up as ``sonarservo run --record`` has it, in a fresh process of a tree: the
#: child started ahead (``prestart``, where the tree has it) once ``core.recording.process`` is
#: imported, a recorder opened that takes it, its "ready" waited for, closed; the child's CPU
#: (its start-up, the file opened, an empty recording finished: ``child_cpu_s``, from
#: ``os.wait4``), s
_STARTUP = """
import os, tempfile
import core.recording.process as P
getattr(P, "prestart", lambda: None)()
rec = P.ProcessRecorder(os.path.join(tempfile.mkdtemp(prefix="bench-record-start-"), "s.mcap"))
rec.ready.wait(60)
rec.close()
print(rec.child_cpu_s)
"""


def _child(a: argparse.Namespace) -> int:
    """``--child``, its files removed after (the stream kept where ``--stream`` names it)."""
    import shutil
    try:
        return child(a)
    finally:
        for d in _TMP:
            shutil.rmtree(d, ignore_errors=True)


_TMP: list = []   # the scratch folders --child made


def main() -> int:
    if "--child-feed" in sys.argv:   # one feed of --child's, in a fresh process of a tree
        i = sys.argv.index("--child-feed")
        print(json.dumps(feed(sys.argv[i + 1], sys.argv[i + 2])))
        return 0
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5, help="pairs of runs, off and on (--child: feeds a tree)")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated (= wall) s per run")
    ap.add_argument("--child", action="store_true", help="the lockstep recorder's child alone (module docstring)")
    ap.add_argument("--seed", type=int, default=3, help="--child: the run's seed")
    ap.add_argument("--compare-tree", metavar="DIR", help="--child: also DIR's tree, alternated")
    ap.add_argument("--profile", action="store_true", help="--child: one feed under cProfile")
    ap.add_argument("--top", type=int, default=40, help="--profile: functions shown")
    ap.add_argument("--stream", metavar="FILE", help="--child: the captured stream kept in FILE "
                    "(made once if missing, then reused; --duration must be the run's)")
    ap.add_argument("--root", metavar="DIR", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        return _child(a)
    from tools.replay import load_inputs, replay
    # as `sonarservo core` runs its loop (core/server.py): the GIL handed back within 0.5 ms
    sys.setswitchinterval(0.0005)
    tmp = _scratch("bench-record-")
    path = os.path.join(tmp, "bench.mcap")
    print(f"load average at start {os.getloadavg()[0]:.2f}", flush=True)
    one(2.0, None)  # warm the compiled code
    one(2.0, path)
    stats = {"work p99": lambda w, c: np.percentile(w, 99), "work median": lambda w, c: np.median(w),
             "waiting p99": lambda w, c: np.percentile(w - c, 99),
             "CPU p99": lambda w, c: np.percentile(c, 99), "CPU median": lambda w, c: np.median(c)}
    res = {m: {k: [] for k in stats} for m in ("off", "on")}
    hooks: dict[str, list] = {"p99": [], "max": [], "mean": []}
    for r in range(a.repeats):
        for mode in (("off", "on") if r % 2 == 0 else ("on", "off")):
            w, c, h, st = one(a.duration, path if mode == "on" else None)
            for k, f in stats.items():
                res[mode][k].append(float(f(w, c)))
            line = ", ".join(f"{k} {res[mode][k][-1]:.3f}" for k in stats)
            if st:
                hooks["p99"].append(float(np.percentile(h, 99)))
                hooks["max"].append(float(h.max()))
                hooks["mean"].append(float(h.mean()))
                line += (f"; hooks p99 {hooks['p99'][-1] * 1e3:.1f} us, max {hooks['max'][-1] * 1e3:.1f} us; "
                         f"{st['messages']} messages, {st['bytes'] / 1e6:.1f} MB, {st['frames']} frames, "
                         f"{st['frames_dropped']} dropped")
            print(f"repeat {r} {mode:>3} (ms, {len(w)} ticks): {line}", flush=True)
    med = statistics.median
    print(f"median of {a.repeats} runs each, off / on, on - off, ratio; paired on - off (median, each pair):")
    for k in stats:
        off, on = med(res["off"][k]), med(res["on"][k])
        pairs = [b - a_ for a_, b in zip(res["off"][k], res["on"][k])]
        print(f"  tick {k:12s} {off:7.3f} / {on:7.3f} ms  {on - off:+.3f} ms  {on / off:.3f};  paired "
              f"{med(pairs):+.3f} ms ({', '.join(f'{p:+.3f}' for p in pairs)})")
    print(f"  recorder hooks on the loop thread per tick: p99 {med(hooks['p99']) * 1e3:.1f} us, "
          f"max {med(hooks['max']) * 1e3:.1f} us, mean {med(hooks['mean']) * 1e3:.1f} us")
    print(f"file {os.path.getsize(path) / 1e6:.1f} MB per run; load average at end {os.getloadavg()[0]:.2f}")
    t0 = time.perf_counter()
    inp = load_inputs(path)
    t_load = time.perf_counter() - t0
    speeds = []
    for _ in range(REPLAYS):  # one replay of a 20 s run takes ~0.2 s: median of several
        rep = replay(inp)
        speeds.append(rep["x_real_time"])
    print(f"replay: read {t_load:.2f} s, engine {statistics.median(speeds):.0f}x real time (median of "
          f"{REPLAYS}, {min(speeds):.0f}-{max(speeds):.0f}x; "
          f"with the read {rep['recorded_s'] / (t_load + rep['replay_wall_s']):.0f}x), exact {rep['exact']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
