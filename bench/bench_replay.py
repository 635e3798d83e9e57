"""Benchmark of ``sonarservo replay`` (the engine alone on a recording) and of the engine's tick.

    .venv/bin/python bench/bench_replay.py [--repeats N] [--duration S] [--recording X.mcap]
                                           [--phases] [--compare-rev REV] [--jobs 1|2] [--whole N]
                                           [--profile] [--compare-tree DIR]

Records paper-calm (seed 1, ``--duration`` simulated seconds, default 60) to a temporary
MCAP file (or takes ``--recording``), then, in one process:

* replays it ``--repeats`` times (``tools.replay.replay``: intake, fusion, the mode ladder,
  control, detection of every recorded frame, the tick records), and checks each replay
  exact against the recording;
* times a fixed pure-Python reference workload between the replays (the same work every
  run), so that the replay's cost can be read as a ratio to it when the machine is loaded.

Reports medians (and minima) of the replay's x real time on the wall clock and on this
process' CPU time, the engine's CPU cost per 50 Hz tick (detection included: replay runs it
on every frame), and replay CPU / reference CPU. ``--phases`` adds the split of a tick
between its parts (CPU time of each part, measured by wrapping the engine's methods; the
wrappers and their CPU clock add ~1 us a call), and of a whole replay outside the tick:
reading the file, decoding it into ticks, the replay loop's own work, the comparison. ``--compare-tree DIR``
runs it on the tree in DIR (a worktree whose numba cache is warm) as ``--compare-rev`` does on
an exported one. ``--compare-rev REV`` runs this same bench on the tree of git
revision ``REV`` (exported to a temporary directory) in a subprocess, alternating with this
tree's, on the same recording, and prints both and their ratio: the figure of a change
(the first run of an exported tree compiles its numba kernels; the warm-up replay pays it).

``--jobs`` loads the recording as ``sonarservo replay --jobs`` does (2: the first half of each
frame's detection in a second process, tools/replay_ahead.py; default as the CLI's), and the
inputs are frozen out of the garbage collector's sight as the CLI freezes them. ``--whole N``
(with ``--compare-rev``) also times N whole ``sonarservo replay`` processes of each tree,
alternated: their CPU (the child's included), wall time and own ``x_real_time``.

``--profile`` profiles one replay with ``cProfile.Profile(time.thread_time)`` (its reading
and the replay after a warm-up) and splits its CPU a tick: reading the file, decoding the
frames, the samples' objects, the rows for the engine's quiet tick, the engine's Python ticks
and their frames' detection, its quiet ticks, the loop's own, comparing (``profile_split``).
``SONARSERVO_STRETCH=0`` in the environment turns the quiet tick off (here as in the CLI).

Timings on a shared machine are noisy: compare medians and ratios, not single figures.
"""
from __future__ import annotations

import argparse
import collections
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the tree whose code is measured: this one, or ``--root DIR`` (the --compare-rev child)
CODE = Path(sys.argv[sys.argv.index("--root") + 1]) if "--root" in sys.argv[:-1] else ROOT
sys.path.insert(0, str(CODE))


def reference_workload() -> float:
    """A fixed pure-Python workload (float arithmetic, calls, a dict); returns CPU s."""
    c0 = time.process_time()
    acc, d = 0.0, {}
    for i in range(60_000):
        x = math.sin(i * 1e-3) * 0.5 + math.cos(i * 2e-3)
        d[i & 63] = x
        acc += abs(x) if x < 0.3 else x * x
    return time.process_time() - c0


def record(path: Path, duration: float) -> None:
    from sim.experiments.run import run_scenario
    from sim.scenario import load_scenario
    run_scenario(load_scenario("paper-calm"), 1, duration, record=str(path), keep_series=False)


def outside(path: Path, repeats: int) -> dict[str, float]:
    """CPU us per tick of what a whole ``sonarservo replay`` does outside the engine's tick:
    reading the MCAP (the reader, its JSON decoding), cutting it into ticks and decoding the
    samples and frames (``load_inputs`` less the reading), the replay loop's own work (the
    link, the commands, the tick's record kept: ``replay`` less ``Engine.tick``) and the
    comparison; medians of ``repeats``."""
    import core.engine as ce
    import tools.replay as tr
    pc = time.process_time
    rows = []
    for _ in range(repeats):
        acc: collections.Counter = collections.Counter()
        saved = []
        for mod, name, label in ((tr, "read_recording", "read"), (tr, "compare", "compare"),
                                 (ce.Engine, "tick", "tick")):
            f = getattr(mod, name)
            saved.append((mod, name, f))

            def w(*a, _f=f, _label=label, **k):
                t0 = pc()
                try:
                    return _f(*a, **k)
                finally:
                    acc[_label] += pc() - t0
            setattr(mod, name, w)
        try:
            c0 = pc()
            inputs = tr.load_inputs(path)
            c1 = pc()
            rep = tr.replay(inputs)
            c2 = pc()
        finally:
            for mod, name, f in saved:
                setattr(mod, name, f)
        n = rep["ticks"]
        rows.append({"reading the MCAP (reader, JSON)": acc["read"],
                     "cutting into ticks, decoding samples and frames": c1 - c0 - acc["read"],
                     "the replay loop outside Engine.tick": c2 - c1 - acc["tick"] - acc["compare"],
                     "comparing recorded with replayed": acc["compare"],
                     "Engine.tick": acc["tick"], "whole (load_inputs + replay)": c2 - c0, "_n": n})
    n = rows[0]["_n"]
    return {k: statistics.median(r[k] for r in rows) / n * 1e6 for k in rows[0] if k != "_n"}


def phases(inputs, repeats: int) -> dict[str, float]:
    """CPU us per tick of the tick's parts (the engine's methods wrapped, timed on the process CPU clock)."""
    import core.engine as ce
    from core.fusion import WallEstimator
    from core.tuning import TuningJournal
    import tools.replay as tr
    acc: collections.Counter = collections.Counter()
    pc = time.process_time   # CPU: a loaded machine's waits stay out
    saved = []

    def wrap(cls, name, label):
        f = getattr(cls, name)
        saved.append((cls, name, f))

        def w(*a, **k):
            t0 = pc()
            try:
                return f(*a, **k)
            finally:
                acc[label] += pc() - t0
        setattr(cls, name, w)

    E = ce.Engine
    for cls, name, label in ((E, "tick", "whole tick"), (WallEstimator, "propagate", "fusion propagate"),
                             (E, "_update_mode", "mode ladder (with the surge monitor)"),
                             (E, "_watch_surge", "  surge monitor"),
                             (E, "_control", "control law (eqs. 7-8, saturation, integrators)"),
                             (E, "_process_frame", "frames: detection, fix, situation"),
                             (TuningJournal, "on_tick", "tuning journal"),
                             (tr._Collect, "write_tick", "tick record")):
        wrap(cls, name, label)
    try:
        n = 0
        for _ in range(repeats):
            rep = tr.replay(inputs)
            n += rep["ticks"]
    finally:
        for cls, name, f in saved:
            setattr(cls, name, f)
    return {k: v / n * 1e6 for k, v in acc.items()}


def _key(stats, fn) -> tuple | None:
    """The key of the function ``fn`` (a numba dispatcher: its Python function's) in a
    cProfile's stats, or None."""
    code = getattr(getattr(fn, "py_func", fn), "__code__", None)
    if code is None:
        return None
    for line in (code.co_firstlineno, code.co_firstlineno + 1):   # (a decorated def's line)
        key = (code.co_filename, line, code.co_name)
        if key in stats:
            return key
    return None


def _cum(stats, fn, caller=None) -> tuple[float, int]:
    """The cumulative time (s) and calls of the function ``fn`` in a cProfile's stats (those
    from ``caller`` only, if given)."""
    key = _key(stats, fn)
    if key is None:
        return 0.0, 0
    row = stats[key]
    if caller is None:
        return row[3], row[1]
    by = row[4].get(_key(stats, caller))
    return (by[3], by[1]) if by else (0.0, 0)


def profile_split(path: Path, jobs: int) -> dict:
    """CPU us a tick (``cProfile.Profile(time.thread_time)``: this thread's CPU, a second
    process's detection outside it) of a whole replay, reading to comparing: reading the file
    (the MCAP reader, the messages' JSON), decoding the frames (base64, PNG), building the
    samples' objects, cutting into ticks, the samples as rows (the first replay through the
    engine's quiet tick), the engine's Python ticks less their frames, the frames' detection,
    the engine's quiet ticks, the replay loop's own, comparing; and the profile's Python calls
    a tick. The profiler's own cost is in every figure (~1 us a call): read the shares."""
    import cProfile
    import gc
    import pstats
    import core.engine as ce
    import tools.replay as tr
    from core.recording import codec, reader
    prof = cProfile.Profile(time.thread_time)
    prof.enable()
    inputs = _load(path, jobs)
    prof.disable()
    gc.freeze()
    load = pstats.Stats(prof).stats
    tr.replay(inputs, jobs=jobs)   # warm-up: kernels, caches (and the rows made)
    inputs.rows = None             # the rows made again, in the profile
    prof = cProfile.Profile(time.thread_time)
    prof.enable()
    rep = tr.replay(inputs, jobs=jobs)
    prof.disable()
    if getattr(inputs, "ahead", None) is not None:
        inputs.ahead.close()
    run = pstats.Stats(prof).stats
    n = rep["ticks"]
    whole_load = _cum(load, tr._load_inputs)[0]
    read = _cum(load, reader.read_recording)[0]
    frames_dec = _cum(load, codec.frame_from_json)[0]
    samples = _cum(load, codec.sample_from_json)[0]
    E = ce.Engine
    tick, n_tick = _cum(run, E.tick)
    detect = _cum(run, E._process_frame)[0]
    finish, n_finish = _cum(run, getattr(E, "finish_tick", None))
    kit, n_kit = _cum(run, getattr(E, "stretch_kit", None), tr._run)
    ends, n_ends = _cum(run, getattr(E, "end_stretch", None), tr._run)
    runs_nb = getattr(tr, "quiet_ticks_nb", None)
    quiet, n_runs = _cum(run, runs_nb) if runs_nb is not None else (0.0, 0)
    loop = _cum(run, tr._run)[0]
    rows = _cum(run, getattr(tr, "quiet_runs", None))[0]
    compare = _cum(run, tr.compare)[0]
    parts = {"reading the file (MCAP reader, the messages' JSON)": read,
             "decoding the frames (base64, PNG)": frames_dec,
             "building the samples' objects": samples,
             "cutting into ticks (load_inputs' own)": whole_load - read - frames_dec - samples,
             "the samples as rows and the quiet runs (quiet_runs)": rows,
             f"the engine's Python ticks less their frames ({n_tick} ticks)": tick - detect,
             "the frames' detection (Engine._process_frame)": detect,
             f"the quiet ticks broken, finished in Python ({n_finish}, Engine.finish_tick)": finish,
             f"the engine's kits ({n_kit}, Engine.stretch_kit)": kit,
             f"the runs' ends ({n_ends}, Engine.end_stretch)": ends,
             f"the compiled runs ({n_runs} calls, {rep.get('quiet_ticks', 0)} ticks done quiet)": quiet,
             "the replay loop's own (_run less the above)": loop - tick - finish - kit - ends - quiet,
             "comparing recorded with replayed": compare}
    calls = sum(r[1] for r in run.values())
    return {"us": {k: v / n * 1e6 for k, v in parts.items()}, "calls_a_tick": calls / n,
            "loop_us": loop / n * 1e6, "exact": rep["exact"], "ticks": n}


def _load(path: Path, jobs: int):
    """``load_inputs`` as ``sonarservo replay --jobs JOBS`` calls it (a tree whose replay has
    no ``jobs``: as it calls it)."""
    import inspect
    from tools.replay import load_inputs
    if "jobs" in inspect.signature(load_inputs).parameters:
        return load_inputs(path, jobs=jobs)
    return load_inputs(path)


def run(args) -> dict:
    import tools.replay as tr
    replay = tr.replay
    # the replay's loop (``_run``: what its own x_real_time times, the wall clock) on this
    # thread's CPU clock, either tree
    loop_cpu: list[float] = []
    run_loop = tr._run

    def timed_loop(*a, **k):
        c0 = time.thread_time()
        try:
            return run_loop(*a, **k)
        finally:
            loop_cpu.append(time.thread_time() - c0)
    tr._run = timed_loop
    path = Path(args.recording)
    inputs = _load(path, args.jobs)
    # as `sonarservo replay` does (both trees): the inputs out of the collector's sight, so that
    # a full collection (~150 ms CPU walking the recording's objects, in some replays and not
    # others) does not decide the figure
    import gc
    gc.freeze()
    replay(inputs)   # warm-up: numba kernels, caches
    rows = []
    for _ in range(args.repeats):
        ref = reference_workload()
        w0, c0 = time.perf_counter(), time.process_time()
        rep = replay(inputs)
        rows.append((time.perf_counter() - w0, time.process_time() - c0, ref, rep["exact"],
                     rep.get("x_real_time") or 0.0, rep.get("frames_detected_ahead", 0),
                     loop_cpu[-1], rep.get("quiet_ticks", 0)))
    if getattr(inputs, "ahead", None) is not None:
        inputs.ahead.close()
    span, ticks = rep["recorded_s"], rep["ticks"]
    wall = statistics.median(r[0] for r in rows)
    cpu = statistics.median(r[1] for r in rows)
    ref = statistics.median(r[2] for r in rows)
    out = {"recording": str(path), "recorded_s": span, "ticks": ticks, "repeats": args.repeats,
           "exact": all(r[3] for r in rows), "wall_x": span / wall, "cpu_x": span / cpu,
           "wall_x_max": span / min(r[0] for r in rows), "cpu_x_max": span / min(r[1] for r in rows),
           "tick_cpu_us": cpu / ticks * 1e6, "tick_cpu_us_min": min(r[1] for r in rows) / ticks * 1e6,
           "reference_cpu_s": ref, "replay_over_reference": cpu / ref,
           "own_x": statistics.median(r[4] for r in rows), "own_x_max": max(r[4] for r in rows),
           "frames_ahead": min(r[5] for r in rows), "jobs": args.jobs,
           "loop_cpu_x": span / statistics.median(r[6] for r in rows),
           "loop_cpu_x_max": span / min(r[6] for r in rows),
           "loop_us": statistics.median(r[6] for r in rows) / ticks * 1e6,
           "quiet_ticks": rows[-1][7]}
    if args.phases:
        out["phases_us"] = phases(inputs, max(1, args.repeats // 2))
        out["outside_us"] = outside(path, max(1, args.repeats // 2))
    return out


def show(r: dict, label: str = "") -> None:
    print(f"{label}replay of {r['recorded_s']:.0f} s ({r['ticks']} ticks), {r['repeats']} repeats, "
          f"exact {r['exact']}, jobs {r.get('jobs', 1)} ({r.get('frames_ahead', 0)} frames or more "
          f"detected ahead): its own x_real_time {r.get('own_x', 0):.0f}x (best "
          f"{r.get('own_x_max', 0):.0f}x) | replay() wall {r['wall_x']:.0f}x (best {r['wall_x_max']:.0f}x) | "
          f"CPU {r['cpu_x']:.0f}x (best {r['cpu_x_max']:.0f}x) = {r['tick_cpu_us']:.1f} us CPU a tick "
          f"(min {r['tick_cpu_us_min']:.1f}) | replay / reference workload {r['replay_over_reference']:.2f}")
    if "loop_us" in r:
        print(f"    the loop (what x_real_time times) on the thread's CPU clock: {r['loop_cpu_x']:.0f}x "
              f"(best {r['loop_cpu_x_max']:.0f}x) = {r['loop_us']:.1f} us a tick; "
              f"{r.get('quiet_ticks', 0)} ticks done quiet")
    for k, v in (r.get("phases_us") or {}).items():
        print(f"    {v:7.1f} us/tick  {k}")
    if r.get("outside_us"):
        print("  a whole replay (CPU us a tick), outside the engine's tick and in it:")
        for k, v in r["outside_us"].items():
            print(f"    {v:7.1f} us/tick  {k}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--duration", type=float, default=60.0, help="simulated s recorded (default 60)")
    ap.add_argument("--recording", help="replay this MCAP recording instead of recording one")
    ap.add_argument("--phases", action="store_true", help="also split a tick between its parts")
    ap.add_argument("--compare-rev", help="also run this bench on git revision REV, alternating")
    ap.add_argument("--compare-tree", metavar="DIR",
                    help="as --compare-rev, on the tree in DIR (a warm worktree) as it is")
    ap.add_argument("--jobs", type=int, default=None, choices=(1, 2),
                    help="load_inputs' jobs (2: detection ahead in a second process, "
                         "tools/replay_ahead.py); default as sonarservo replay's")
    ap.add_argument("--whole", type=int, default=0, metavar="N",
                    help="also time N whole `sonarservo replay` processes of each tree (with "
                         "--compare-rev), alternated: CPU of the process and its child")
    ap.add_argument("--profile", action="store_true",
                    help="profile one replay (cProfile on the thread's CPU clock) and split it: "
                         "reading, decoding, the samples' objects and rows, the engine's ticks, "
                         "detection, the loop, comparing")
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)  # (the compare child)
    ap.add_argument("--root", help=argparse.SUPPRESS)  # the tree measured (read at import)
    args = ap.parse_args(argv)
    if args.jobs is None:
        try:
            from tools.replay_ahead import default_jobs
            args.jobs = default_jobs()
        except ImportError:   # a tree without it
            args.jobs = 1
    tmp = tempfile.TemporaryDirectory(prefix="bench_replay_")
    if not args.recording:
        args.recording = str(Path(tmp.name) / "paper_calm_seed1.mcap")
        record(Path(args.recording), args.duration)
    try:
        load = os.getloadavg()
    except OSError:
        load = (math.nan,) * 3
    if args.json:
        print(json.dumps(run(args)))
        return 0
    if args.profile:
        pr = profile_split(Path(args.recording), args.jobs)
        print(f"profile of a replay of {args.recording} ({pr['ticks']} ticks, jobs {args.jobs}, "
              f"exact {pr['exact']}): CPU us a tick under cProfile (thread time), "
              f"{pr['calls_a_tick']:.0f} Python calls a tick in the replay; the loop "
              f"{pr['loop_us']:.1f} us a tick")
        for k, v in pr["us"].items():
            print(f"    {v:7.1f} us/tick  {k}")
        return 0
    print(f"{os.cpu_count()} CPUs, load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}")
    if not args.compare_rev and not args.compare_tree:
        show(run(args))
        return 0
    if args.compare_tree:   # a worktree whose kernels are already in their cache
        other = Path(args.compare_tree).resolve()
        args.compare_rev = f"the other tree ({other.name})"
    else:
        other = Path(tmp.name) / "rev"
        other.mkdir()
        arch = subprocess.run(["git", "-C", str(ROOT), "archive", args.compare_rev],
                              capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(other)], input=arch, check=True)
    me = [sys.executable, str(Path(__file__).resolve()), "--json", "--recording", args.recording,
          "--repeats", str(args.repeats), "--jobs", str(args.jobs)]
    mine, theirs = [], []
    for _ in range(3):   # alternate, so that the load hits both alike
        for tree, acc in ((other, theirs), (ROOT, mine)):
            env = {**os.environ, "PYTHONPATH": str(tree)}
            p = subprocess.run(me + ["--root", str(tree)], capture_output=True, text=True, env=env,
                               cwd=str(tree))
            if p.returncode != 0:
                print(p.stderr[-2000:])
                return 1
            acc.append(json.loads(p.stdout.strip().splitlines()[-1]))
    keys = ("tick_cpu_us", "cpu_x", "wall_x", "own_x", "loop_us", "loop_cpu_x")
    med = {k: statistics.median(r.get(k, 0.0) for r in mine) for k in keys}
    med_o = {k: statistics.median(r.get(k, 0.0) for r in theirs) for k in keys}
    show(mine[-1], "this tree (last run):\n  ")
    show(theirs[-1], f"{args.compare_rev} (last run):\n  ")
    print(f"medians of 3 alternated runs: this tree {med['tick_cpu_us']:.1f} us CPU a tick "
          f"({med['cpu_x']:.0f}x CPU, {med['wall_x']:.0f}x wall), {args.compare_rev} "
          f"{med_o['tick_cpu_us']:.1f} us ({med_o['cpu_x']:.0f}x, {med_o['wall_x']:.0f}x): "
          f"{med_o['tick_cpu_us'] / med['tick_cpu_us']:.2f}x faster; exact "
          f"{all(r['exact'] for r in mine)} / {all(r['exact'] for r in theirs)}; replay's own "
          f"x_real_time {med['own_x']:.0f}x / {med_o['own_x']:.0f}x; the loop on the CPU clock "
          f"{med['loop_us']:.1f} / {med_o['loop_us']:.1f} us a tick ({med['loop_cpu_x']:.0f}x / "
          f"{med_o['loop_cpu_x']:.0f}x, {med_o['loop_us'] / med['loop_us']:.2f}x faster)")
    print("  each run's loop, us a tick: this tree "
          f"{[round(r.get('loop_us', 0.0), 1) for r in mine]}, the other "
          f"{[round(r.get('loop_us', 0.0), 1) for r in theirs]}; own x_real_time this tree "
          f"{[round(r.get('own_x', 0.0)) for r in mine]}, the other {[round(r.get('own_x', 0.0)) for r in theirs]}")
    if args.whole:
        whole(args, other)
    return 0


def whole(args, other: Path) -> None:
    """``--whole N``: N ``sonarservo replay`` processes of each tree, alternated: the CPU of
    the process and of its child (the detection ahead), its wall time and its own
    x_real_time; medians."""
    import resource
    rows: dict[str, list] = {"this tree": [], args.compare_rev: []}
    for _ in range(args.whole):
        for label, tree in ((args.compare_rev, other), ("this tree", ROOT)):
            env = {**os.environ, "PYTHONPATH": str(tree)}
            cmd = [sys.executable, "-m", "sonarservo", "replay", args.recording, "--json", "-"]
            if label == "this tree":
                cmd += ["--jobs", str(args.jobs)]
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            w0 = time.perf_counter()
            p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=str(tree))
            wall = time.perf_counter() - w0
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            rep = json.loads(p.stdout)
            rows[label].append((r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime, wall,
                                rep["x_real_time"], rep["exact"]))
    for label, rs in rows.items():
        cpu = statistics.median(r[0] for r in rs)
        wall = statistics.median(r[1] for r in rs)
        print(f"whole `sonarservo replay` ({label}, {len(rs)} processes): CPU {cpu:.2f} s "
              f"({[round(r[0], 2) for r in rs]}), wall {wall:.2f} s, its own x_real_time "
              f"{statistics.median(r[2] for r in rs):.0f}x ({[round(r[2]) for r in rs]}), "
              f"exact {all(r[3] for r in rs)}; the recording over the process: "
              f"{_span(args.recording) / wall:.0f}x wall, "
              f"{_span(args.recording) / cpu:.0f}x CPU")


def _span(path: str) -> float:
    """The recording's span, s (its ticks' first to last)."""
    from tools.replay import load_inputs
    if not hasattr(_span, "cache"):
        inp = load_inputs(path)
        _span.cache = inp.ticks[-1].t - inp.ticks[0].t
    return _span.cache


if __name__ == "__main__":
    raise SystemExit(main())
