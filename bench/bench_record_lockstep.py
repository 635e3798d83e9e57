"""What ``--record`` costs a lockstep run (``sonarservo run paper-calm --record x.mcap``).

    .venv/bin/python bench/bench_record_lockstep.py [--repeats 5] [--duration 30] [--compare-tree DIR]

Pairs of :func:`sim.experiments.run.run_scenario` runs of paper-calm in one process, unrecorded
and recorded, alternated (off/on, on/off, ...) so that machine load hits both alike. Per run:
the whole run's wall time (the recorded one includes waiting for the recorder to finish the
file), the loop thread's CPU time (``time.thread_time``: the loop's own work, the recorder's
hand-over included), and for a recorded run the CPU time of the recorder's child process
(:class:`core.recording.process.ProcessRecorder`, from ``os.wait4``). Reported: medians, the
ratios recorded / unrecorded, and the median of the paired ratios. On this 2-core machine the
child runs beside the loop only when a core is free: under other load the wall ratio shows
the load, the loop-CPU ratio what recording costs the loop itself.

``--split`` adds a third run to each pair, recorded with the loop's hand-over left out (each
batch dropped instead of written into the ring and the pipe) and the child that writes
nothing (``--idle-child``'s: the ring handed back whole, so the stretches' own rows, which
the tap writes into the ring itself, never wait for room), so that what the loop pays for its
own hooks (the tap, the items kept, the stretches' rows) shows apart from what it pays for
the hand-over and for the child writing beside it. (Until session 16 this mode kept the real
child: told no head, it never read the ring, and the first full ring made the loop wait for
it for ever; a real recorder's wait hands the batch over first, and gives up on a child that
exits or stops reading: ``ProcessRecorder._wait_room``.)

``--idle-child`` adds a run to each pair recorded with the recorder's child replaced by one
that writes nothing: it hands the whole ring back at once (its tail set past any head the loop
can reach, so the loop never waits for room) and reads its pipe to the end. The loop does all
of its side (the tap, the engine's hook, the ring's rows and pixels, the pipe's batches) with
no child working beside it: the loop's own cost, apart from what the child's work costs it
(the cores and caches shared, the waits), and the wall's.

``--hook-cpu`` adds, per recorded run, the loop thread's CPU time spent inside the recorder's
entry points (:data:`HOOKS`: the engine's calls, the link tap's, the stretch tap's, the set-up
and the close; the outermost call timed, what it calls counted in it): what recording costs the
loop by its own code, apart from the rest of the loop's time, which the load and the caches
shared move by more than that (+-10 % of a run at a load of 5 on 2 cores).

``--compare-tree DIR`` runs the pairs in fresh processes, one pair at a time, this tree's and
DIR's (another checkout: its ``core`` and ``sim``, this script) alternated, so that both see
the same minutes; reported per tree as above, and the median of this tree's paired loop ratio
over DIR's taken in the same round.

``--process`` runs whole processes instead, as a user's ``sonarservo run --record`` is one:
fresh ``sonarservo run paper-calm --seed N --duration D --json F [--record G]`` processes
(:func:`process_runs`; the CLI's own ``main``, started by a two-line launcher, :data:`LAUNCH`,
which only notes the monotonic clock when the loop (``sim.stretch.run_lockstep``) returns,
and the loop thread's CPU time and minor page faults over it), alternated unrecorded /
recorded, a pair a round. Per process: its wall from its start to its exit (the recording
finished, the JSON written), the run's own ``realtime_factor`` (the loop's wall), the time
from the loop's end to the process's exit, and the loop thread's CPU and minor faults. Reported: medians and the paired
ratios recorded / unrecorded; with ``--compare-tree DIR`` a pair of each tree a round (the
order swapped every round), and this tree's paired process wall over DIR's in the same round.
"""
from __future__ import annotations

import argparse
import ast
import atexit
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_ROOT = str(Path(__file__).resolve().parents[1])

#: every file this bench writes lies under one directory, removed when it ends (a 120 s
#: recording is ~28 MB: repeated runs had left gigabytes in the temporary directory)
_SCRATCH = tempfile.mkdtemp(prefix="sonarservo-bench-")
atexit.register(shutil.rmtree, _SCRATCH, True)


def _scratch(prefix: str) -> str:
    """A fresh directory under :data:`_SCRATCH`, removed with it at exit."""
    return tempfile.mkdtemp(prefix=prefix, dir=_SCRATCH)


if "--root" in sys.argv:   # another tree's core and sim (--compare-tree's runs)
    _ROOT = str(Path(sys.argv[sys.argv.index("--root") + 1]).resolve())
sys.path.insert(0, _ROOT)

import core.recording.process as P  # noqa: E402
try:   # where the child's start lives (FORK): its own module since session 18, else the recorder's
    import core.recording.fork as _F  # noqa: E402
except ImportError:
    _F = P
from sim.experiments.run import run_scenario  # noqa: E402
from sim.scenario import load_scenario  # noqa: E402


#: the recorder's child that writes nothing (``--idle-child``): the ring handed back whole once
#: (its tail, the first int64 of the shared memory, set past any head), the pipe read to its
#: end; only the first message unpickled (a tuple of plain values: nothing to import)
IDLE_CHILD = """
import mmap, os, pickle, socket, struct, sys
fin = sys.stdin.buffer.raw
def read(n):
    buf = b""
    while len(buf) < n:
        got = fin.read(n - len(buf))
        if not got:
            return None
        buf += got
    return buf
n = struct.unpack("<Q", read(8))[0]
*_, size = pickle.loads(read(n))   # (the path, frame_every, ... first)
with socket.socket(fileno=int(sys.argv[1])) as sock:   # the lock's and the ring's (process._Child.start)
    _, (lock_fd, ring_fd), _, _ = socket.recv_fds(sock, 1, 2)
mm = mmap.mmap(ring_fd, 64 + size)
struct.pack_into("<q", mm, 0, 1 << 62)
while fin.read(1 << 20):
    pass
"""


#: the recorder's entry points the loop thread calls (``--hook-cpu``): (class, method names)
HOOKS = (("ProcessRecorder", ("__init__", "attach", "write", "write_tick", "write_fix", "health",
                              "health_quiet", "inputs", "stretch_tap", "stretch_tap_done", "close")),
         ("_Tap", ("poll", "health_ok")),
         ("StretchTap", ("ticks", "poll", "health_quiet")))


def _hook_cpu() -> tuple:
    """The recorder's entry points (:data:`HOOKS`) timed on the calling thread's CPU clock, the
    outermost call only. Returns the accumulator ({name: [s, calls]}, cleared by the caller)
    and the undo."""
    from core.recording import stretch_tap as ST
    acc: dict = {}
    depth = [0]
    tt = time.thread_time
    undo = []
    for cls_name, names in HOOKS:
        cls = getattr(P, cls_name, None) or getattr(ST, cls_name)
        for name in names:
            f = cls.__dict__.get(name)
            if f is None:
                continue

            def timed(*a, _f=f, _k=f"{cls_name}.{name}", **kw):
                if depth[0]:
                    return _f(*a, **kw)
                depth[0] = 1
                t0 = tt()
                try:
                    return _f(*a, **kw)
                finally:
                    got = acc.setdefault(_k, [0.0, 0])
                    got[0] += tt() - t0
                    got[1] += 1
                    depth[0] = 0
            setattr(cls, name, timed)
            undo.append((cls, name, f))

    def restore():
        for cls, name, f in undo:
            setattr(cls, name, f)
    return acc, restore


def _idle_child():
    """The recorder's child replaced by :data:`IDLE_CHILD` (``--idle-child``). Returns the undo."""
    popen = subprocess.Popen
    fork = getattr(_F, "FORK", False)
    _F.FORK = False   # (the child started, not forked: its code replaced here)

    def spawn(argv, *a, **kw):
        if len(argv) == 5 and argv[3] == P._BOOT.format(core=os.path.join(_ROOT, "core")):
            argv = [argv[0], "-S", "-c", IDLE_CHILD, argv[4]]   # (its socket's fd)
        return popen(argv, *a, **kw)
    subprocess.Popen = spawn

    def undo():
        subprocess.Popen = popen
        _F.FORK = fork
    return undo


def messages(sc, seed: int, duration: float = 10.0) -> None:
    """What writing costs per topic: the items a ``duration`` s run hands over, built
    (:func:`core.recording.writer.item_messages`), encoded (``message_bytes``) and added to an
    in-memory mcap writer here, on the CPU clock; ms per simulated second."""
    import collections
    import io
    from mcap.writer import CompressionType, Writer
    from core.recording import schemas as S
    from core.recording.writer import item_messages, message_bytes
    from core.recording.writer import McapRecorder
    items: list = []

    class Kept(McapRecorder):   # the writer thread's items: what the child rebuilds from the ring
        png_images = False

        def __init__(self, path, frame_every=1):
            super().__init__(path, frame_every=frame_every, lossless=True)

        def _put(self, item):
            items.append(item)
            return super()._put(item)
    process_recorder, P.ProcessRecorder = P.ProcessRecorder, Kept
    try:
        run_scenario(sc, seed, duration, keep_series=False,
                     record=os.path.join(_scratch("bench-record-"), "m.mcap"))
    finally:
        P.ProcessRecorder = process_recorder
    w = Writer(io.BytesIO(), chunk_size=8 << 20, compression=CompressionType.LZ4)
    w.start()
    chan: dict = {}
    acc: collections.Counter = collections.Counter()
    tc = time.process_time
    for it in items:
        if it[0] == "rec" and it[1] in ("header", "summary"):
            continue
        gen = item_messages(it, lambda t: 0)
        while True:
            t0 = tc()
            try:
                topic, schema, t, msg, ns = next(gen)
            except StopIteration:
                break
            t1 = tc()
            data = message_bytes(msg)
            t2 = tc()
            if topic not in chan:
                sid = w.register_schema(name=schema["title"] + topic, encoding="jsonschema",
                                        data=S.schema_data(schema))
                chan[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            w.add_message(channel_id=chan[topic], log_time=0, publish_time=0, sequence=0, data=data)
            acc[(topic, "build")] += t1 - t0
            acc[(topic, "json")] += t2 - t1
            acc[(topic, "mcap")] += tc() - t2
    t0 = tc()
    w.finish()
    acc[("(chunks: LZ4, index)", "mcap")] += tc() - t0
    per: collections.Counter = collections.Counter()
    for (tp, _), v in acc.items():
        per[tp] += v
    print(f"writing the items of {duration:g} s: {sum(per.values()) / duration * 1e3:.1f} ms CPU "
          f"per simulated s (build / JSON / mcap)")
    for tp, v in per.most_common(10):
        parts = " / ".join(f"{acc[(tp, k)] / duration * 1e3:.2f}" for k in ("build", "json", "mcap"))
        print(f"  {tp:32s} {v / duration * 1e3:6.2f} ms  ({parts})")


#: ``--process``'s launcher (``python -c``, argv[1:] the CLI's): ``sonarservo``'s own ``main``, the
#: loop's end (``sim.stretch.run_lockstep`` returning, its ``time.monotonic``, the clock every
#: process of the machine shares) written to the file ``$BENCH_LOOP_END``. The CLI's order is
#: kept: a recorded run's child started (``prestart``) before ``sim`` is imported, so the hook
#: is put in as ``sim.experiments.run`` is imported, whenever the CLI does it
LAUNCH = """
import os, sys, time, importlib.abc
class Hook(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name != "sim.experiments.run":
            return None
        sys.meta_path.remove(self)
        import importlib.util
        spec = importlib.util.find_spec(name)
        exec_module = spec.loader.exec_module
        def run(module):
            exec_module(module)
            loop = module.run_lockstep
            def timed(*a, **kw):
                import resource
                ru, cpu = resource.getrusage(resource.RUSAGE_THREAD), time.thread_time()
                try:
                    return loop(*a, **kw)
                finally:
                    end, ru2 = time.monotonic(), resource.getrusage(resource.RUSAGE_THREAD)
                    with open(os.environ["BENCH_LOOP_END"], "w") as fh:
                        fh.write(repr((end, time.thread_time() - cpu, ru2.ru_minflt - ru.ru_minflt)))
            module.run_lockstep = timed
        spec.loader.exec_module = run
        return spec
sys.meta_path.insert(0, Hook())
if os.environ.get("BENCH_SPAWN"):   # --spawn's runs: the recorder's child started, not forked
    try:
        import core.recording.fork as home
    except ImportError:   # (a tree from before session 18: the recorder's own module)
        import core.recording.process as home
    home.FORK = False
from sonarservo.cli import main
sys.argv[0] = "sonarservo"
raise SystemExit(main())
"""


def process_run(root: str, seed: int, duration: float, record: bool, tmp: str, spawn: bool = False) -> tuple:
    """One fresh ``sonarservo run paper-calm`` process of the tree ``root`` (:data:`LAUNCH`;
    ``spawn``: its recorder's child started, not forked). Returns its wall from start to exit,
    the run's ``realtime_factor``, the time from the loop's end to the exit (s) and the
    recording's bytes (0 unrecorded)."""
    js, mark, mc = (os.path.join(tmp, n) for n in ("run.json", "loop-end", "run.mcap"))
    for f in (js, mark, mc):
        if os.path.exists(f):
            os.unlink(f)
    argv = [sys.executable, "-c", LAUNCH, "run", "paper-calm", "--seed", str(seed), "--duration",
            str(duration), "--json", js, *(["--record", mc] if record else [])]
    env = dict(os.environ, PYTHONPATH=root, BENCH_LOOP_END=mark, **({"BENCH_SPAWN": "1"} if spawn else {}))
    t0 = time.monotonic()
    subprocess.run(argv, cwd=root, env=env, check=True, stdout=subprocess.DEVNULL)
    t1 = time.monotonic()
    with open(js, encoding="utf-8") as fh:
        rtf = json.load(fh)["realtime_factor"]
    with open(mark, encoding="utf-8") as fh:
        end, cpu, faults = ast.literal_eval(fh.read())
    return t1 - t0, rtf, t1 - end, os.path.getsize(mc) if record else 0, cpu, faults


def process_runs(args: argparse.Namespace) -> int:
    """``--process``: whole processes, unrecorded and recorded alternated (module docstring);
    with ``--compare-tree DIR`` each round runs this tree's pair and DIR's, in turn (the order
    swapped every round), and each tree is reported, with this tree's paired ratio over DIR's
    of the same round."""
    med = statistics.median
    tmp = _scratch("bench-record-process-")
    modes = ("off", "on", *(("spawn",) if args.spawn else ()))
    trees = {"this tree": _ROOT}
    if args.compare_tree:
        trees["other"] = str(Path(args.compare_tree).resolve())
    res: dict = {t: {m: [] for m in modes} for t in trees}
    loads = [os.getloadavg()[0]]
    size = 0
    for r in range(args.repeats):
        for tree in (list(trees) if r % 2 == 0 else list(trees)[::-1]):
            for mode in (modes if r % 2 == 0 else modes[::-1]):
                wall, rtf, tail, b, cpu, faults = process_run(trees[tree], args.seed, args.duration,
                                                              mode != "off", tmp, spawn=mode == "spawn")
                size = b or size
                res[tree][mode].append((wall, rtf, tail, cpu, faults))
                print(f"repeat {r} {tree if len(trees) > 1 else ''} {mode:>3}: process wall {wall:.3f} s, "
                      f"the loop {rtf:.0f}x real time ({args.duration / rtf:.3f} s; its thread's CPU "
                      f"{cpu:.3f} s, {faults} minor faults), loop's end to exit {tail * 1e3:.0f} ms; "
                      f"load {os.getloadavg()[0]:.2f}", flush=True)
        loads.append(os.getloadavg()[0])
    print(f"sonarservo run paper-calm --seed {args.seed} --duration {args.duration:g} [--record], "
          f"{args.repeats} pairs of fresh processes{' a tree' if len(trees) > 1 else ''}; load average "
          f"{min(loads):.2f}-{max(loads):.2f} on {os.cpu_count()} CPUs; file {size / 1e6:.1f} MB")
    paired_wall = {}
    for tree, path in trees.items():
        if len(trees) > 1:
            print(f"{tree} ({path}):")
        rows = {m: [(w, rtf, args.duration / rtf, tail, cpu, flt) for w, rtf, tail, cpu, flt in runs]
                for m, runs in res[tree].items()}
        for mode in modes[1:]:
            if len(modes) > 2:
                print(f" recorded, the child {'started' if mode == 'spawn' else 'as the tree has it'}:")
            for k, what, fmt in ((0, "process wall", "{:.3f} s"), (1, "loop realtime_factor", "{:.0f}x"),
                                 (2, "loop's wall", "{:.3f} s"), (3, "loop's end to exit", "{:.3f} s"),
                                 (4, "loop thread's CPU", "{:.3f} s"), (5, "loop's minor faults", "{:.0f}")):
                off, on = med(x[k] for x in rows["off"]), med(x[k] for x in rows[mode])
                paired = [b[k] / (a[k] or 1) for a, b in zip(rows["off"], rows[mode])]
                if k == 0 and mode == "on":
                    paired_wall[tree] = paired
                print(f"  {what:22s} off {fmt.format(off)}  on {fmt.format(on)}  paired on / off: median "
                      f"{med(paired):.3f} ({' '.join(f'{x:.3f}' for x in paired)})")
    if len(trees) > 1:
        over = [a / b for a, b in zip(paired_wall["this tree"], paired_wall["other"])]
        print(f"this tree's paired process wall over the other's, same round: median {med(over):.3f} "
              f"({' '.join(f'{x:.3f}' for x in over)})")
    if args.json:
        print(json.dumps({"res": res, "loads": loads, "bytes": size}))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5, help="pairs of runs")
    ap.add_argument("--duration", type=float, default=30.0, help="simulated s per run")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--messages", action="store_true", help="also what writing costs per topic")
    ap.add_argument("--split", action="store_true", help="also runs recorded without the hand-over")
    ap.add_argument("--idle-child", action="store_true",
                    help="also runs recorded with a child that writes nothing (the loop's side alone)")
    ap.add_argument("--hook-cpu", action="store_true",
                    help="also the loop's CPU inside the recorder's entry points, per recorded run")
    ap.add_argument("--compare-tree", metavar="DIR", help="also DIR's tree, pairs alternated in fresh processes "
                    "(with --process: a pair of each tree a round)")
    ap.add_argument("--process", action="store_true",
                    help="whole `sonarservo run` processes instead, unrecorded and recorded alternated")
    ap.add_argument("--spawn", action="store_true",
                    help="--process: also runs whose recorder's child is started, not forked")
    ap.add_argument("--root", metavar="DIR", help=argparse.SUPPRESS)
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.process:
        return process_runs(args)
    if args.compare_tree:
        return compare(args)
    if args.messages:
        messages(load_scenario("paper-calm"), args.seed)
    if args.repeats < 1:
        return 0
    made: list = []
    init = P.ProcessRecorder.__init__

    def keep(self, *a, **kw):
        init(self, *a, **kw)
        made.append(self)
    P.ProcessRecorder.__init__ = keep
    assert os.path.realpath(P.__file__).startswith(os.path.realpath(_ROOT)), P.__file__
    sc = load_scenario("paper-calm")
    path = os.path.join(_scratch("bench-record-"), "run.mcap")
    run_scenario(sc, args.seed, 2.0, keep_series=False, record=path)   # warm-up
    modes = ("off", *(("hooks",) if args.split else ()), *(("idle",) if args.idle_child else ()), "on")
    size = 0
    res: dict[str, list] = {m: [] for m in modes}
    hooks: dict[str, list] = {m: [] for m in modes}
    acc, unhook = _hook_cpu() if args.hook_cpu else ({}, lambda: None)
    for r in range(args.repeats):
        for mode in (modes if r % 2 == 0 else modes[::-1]):
            undo = (_without_hand_over() if mode == "hooks" else _idle_child() if mode == "idle"
                    else (lambda: None))
            try:
                if mode in ("idle", "hooks"):   # (a file its own: the idle child leaves it unfinished)
                    idle_path = os.path.join(_scratch("bench-record-"), "idle.mcap")
                acc.clear()
                w0, c0 = time.perf_counter(), time.thread_time()
                run_scenario(sc, args.seed, args.duration, keep_series=False,
                             record=None if mode == "off" else path if mode == "on" else idle_path)
                wall, cpu = time.perf_counter() - w0, time.thread_time() - c0
            finally:
                undo()
            child = made[-1].child_cpu_s if mode != "off" else 0.0
            waits = getattr(made[-1], "ring_waits", 0) if mode != "off" else 0
            if mode == "on":
                size = os.path.getsize(path)
            res[mode].append((wall, cpu, child, waits))
            hooks[mode].append({k: tuple(v) for k, v in acc.items()})
            print(f"repeat {r} {mode:>5}: wall {wall:.3f} s, loop CPU {cpu:.3f} s"
                  + (f", recorder process CPU {child:.3f} s, the loop waited for the ring's room "
                     f"{getattr(made[-1], 'ring_waits', '-')} times" if mode != "off" else ""), flush=True)
    unhook()
    if args.json:
        print(json.dumps({"res": res, "load": os.getloadavg()[0], "bytes": size}))
        return 0
    report(res, args.duration, args.seed, args.repeats, size)
    if args.hook_cpu:
        report_hooks(res, hooks, args.duration)
    return 0


def report_hooks(res: dict, hooks: dict, d: float) -> None:
    """``--hook-cpu``: per recorded mode, the loop's CPU inside the recorder's entry points, the
    median over the runs, in all and as a share of the unrecorded run's loop CPU (paired), and
    the entry points by their medians."""
    med = statistics.median
    for mode, runs in hooks.items():
        if mode == "off" or not runs:
            continue
        tot = [sum(v[0] for v in h.values()) for h in runs]
        share = [t / a[1] for t, a in zip(tot, res["off"])]
        print(f"  {mode}: the loop's CPU in the recorder's entry points {med(tot) * 1e3:.1f} ms a run "
              f"({' '.join(f'{t * 1e3:.1f}' for t in tot)}), {med(share):.3f} of the unrecorded loop's")
        names = sorted({k for h in runs for k in h}, key=lambda k: -med(h.get(k, (0, 0))[0] for h in runs))
        for k in names[:8]:
            s = med(h.get(k, (0, 0))[0] for h in runs)
            n = med(h.get(k, (0, 0))[1] for h in runs)
            print(f"      {k:32s} {s * 1e3:6.2f} ms, {n:.0f} calls")


def report_extra(res: dict, label: str = "") -> None:
    """The ``--split`` and ``--idle-child`` runs' paired ratios to the unrecorded ones."""
    for mode, what in (("hooks", "recorded without the hand-over"),
                       ("idle", "recorded with a child that writes nothing")):
        if res.get(mode):
            r = [b[1] / a[1] for a, b in zip(res["off"], res[mode])]
            w = [b[0] / a[0] for a, b in zip(res["off"], res[mode])]
            print(f"  {label}loop CPU {what} / unrecorded, paired: median "
                  f"{statistics.median(r):.3f} ({' '.join(f'{x:.3f}' for x in r)}); wall, paired "
                  f"{statistics.median(w):.3f}")


def _without_hand_over():
    """The process recorder's hand-over left out (``--split``): each batch dropped, with the
    child that writes nothing (:func:`_idle_child`). Returns the undo."""
    hand_over = P.ProcessRecorder._hand_over
    undo_child = _idle_child()

    def drop(self):
        self._handed = time.perf_counter()
        self._batch = []
        self._pend.clear()   # (the one list the tap appends to: kept, emptied)
    P.ProcessRecorder._hand_over = drop

    def undo():
        P.ProcessRecorder._hand_over = hand_over
        undo_child()
    return undo


def report(res: dict, d: float, seed: int, repeats: int, size: int, label: str = "") -> list:
    """Medians and paired ratios of ``res`` (``{"off"|"on": [(wall, loop CPU, child CPU, the
    loop's waits for the ring's room)]}``);
    the paired loop-CPU ratios returned."""
    med = statistics.median
    load = os.getloadavg()
    off_w, off_c = med(x[0] for x in res["off"]), med(x[1] for x in res["off"])
    on_w, on_c = med(x[0] for x in res["on"]), med(x[1] for x in res["on"])
    child = med(x[2] for x in res["on"])
    pw = med(b[0] / a[0] for a, b in zip(res["off"], res["on"]))
    pc = med(b[1] / a[1] for a, b in zip(res["off"], res["on"]))
    print(f"{label}paper-calm seed {seed}, {d:g} s simulated, {repeats} pairs; load average "
          f"{load[0]:.1f} {load[1]:.1f} {load[2]:.1f} on {os.cpu_count()} CPUs; file "
          f"{size / 1e6:.1f} MB")
    print(f"  wall      off {off_w:.3f} s ({d / off_w:.0f}x)  on {on_w:.3f} s ({d / on_w:.0f}x)  "
          f"ratio {on_w / off_w:.3f}, paired {pw:.3f}")
    print(f"  loop CPU  off {off_c / d * 1e3:.2f} ms per simulated s  on {on_c / d * 1e3:.2f}  "
          f"ratio {on_c / off_c:.3f}, paired {pc:.3f}")
    print(f"  recorder process CPU {child / d * 1e3:.2f} ms per simulated s (its start-up included)")
    report_extra(res)
    return [b[1] / a[1] for a, b in zip(res["off"], res["on"])]


def compare(args: argparse.Namespace) -> int:
    """This tree and ``args.compare_tree``, a pair each per round, alternated (module docstring)."""
    trees = {"this tree": _ROOT, "other": str(Path(args.compare_tree).resolve())}
    extra = [*(["--split"] if args.split else []), *(["--idle-child"] if args.idle_child else [])]
    got: dict = {k: {"off": [], "on": [], "hooks": [], "idle": []} for k in trees}
    size = 0
    for r in range(args.repeats):
        for name in (list(trees) if r % 2 == 0 else list(trees)[::-1]):
            out = subprocess.run([sys.executable, __file__, "--repeats", "1", "--duration",
                                  str(args.duration), "--seed", str(args.seed), "--json", *extra,
                                  "--root", trees[name]], capture_output=True, text=True,
                                 env=dict(os.environ, PYTHONPATH=trees[name]), check=True)
            one = json.loads(out.stdout.strip().splitlines()[-1])
            size = one["bytes"]
            for mode, runs in one["res"].items():
                got[name][mode].extend(runs)
            wall, cpu, child, waits = one["res"]["on"][0]
            idle = (f", idle child {one['res']['idle'][0][1]:.3f} s (wall {one['res']['idle'][0][0]:.2f})"
                    if one["res"].get("idle") else "")
            print(f"round {r} {name}: loop CPU off {one['res']['off'][0][1]:.3f} s, on {cpu:.3f} s, "
                  f"child {child:.3f} s{idle}; wall off {one['res']['off'][0][0]:.2f} on {wall:.2f} "
                  f"(the loop waited for the ring's room {waits} times); "
                  f"load {one['load']:.1f}", flush=True)
    ratios = {}
    for name, tree in trees.items():
        ratios[name] = report(got[name], args.duration, args.seed, args.repeats, size,
                              label=f"{name} ({tree}): ")
    cross = [a / b for a, b in zip(ratios["this tree"], ratios["other"])]
    print(f"this tree's paired loop ratio over the other's, same round: median "
          f"{statistics.median(cross):.3f} ({' '.join(f'{x:.3f}' for x in cross)})")
    if args.idle_child:
        idle = {name: [b[1] / a[1] for a, b in zip(got[name]["off"], got[name]["idle"])] for name in trees}
        cross = [a / b for a, b in zip(idle["this tree"], idle["other"])]
        print(f"the same with the idle child: median {statistics.median(cross):.3f} "
              f"({' '.join(f'{x:.3f}' for x in cross)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
