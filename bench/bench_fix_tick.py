"""The engine's processing of one fix-fidelity detection, CPU us per fix, this tree against
another.

    .venv/bin/python bench/bench_fix_tick.py [--duration 120] [--repeats 3]
                                             [--compare-tree DIR] [--rounds 3]

Runs the loop of ``sonarservo run paper-calm --seed 3 --fidelity fix`` (lockstep simulator,
engine, the run's bookkeeping) for ``--duration`` simulated seconds with
``Engine._process_frame`` wrapped by a timer on this thread's CPU clock
(``time.thread_time_ns``): the sonar's 2 Hz delivery's own work in the engine (the mount's
correction, fusion's prediction and variance at the capture time, the detector's gates, the
consistency monitor, the wall's situation, fusion's restart on the fix, the counters). What a
timer costs is calibrated on a wrapped no-op and taken off. Reports the mean and the median
CPU us per fix, the median of ``--repeats`` runs in one process.

``--compare-tree DIR`` (a checkout, e.g. a worktree of main: its numba cache is kept) runs the
same measurement on that tree in a subprocess, alternated with this tree's (``--rounds``
pairs), so that the machine's load hits both alike, and prints both and their ratio.
The first run of a fresh tree compiles its numba kernels: run tests/warm_numba.py first.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the tree whose code is measured: this one, or ``--root DIR`` (a compare child)
CODE = Path(sys.argv[sys.argv.index("--root") + 1]) if "--root" in sys.argv[:-1] else ROOT
sys.path.insert(0, str(CODE))


def _timer_cost_ns(n: int = 20000) -> float:
    """What one wrapped call costs beyond its body, ns (the two clock readings, the wrapper)."""
    clock = time.thread_time_ns
    acc = [0]

    def body():
        return None

    def wrapped():
        t0 = clock()
        body()
        acc[0] += clock() - t0
    t0 = clock()
    for _ in range(n):
        wrapped()
    outer = (clock() - t0) / n
    t0 = clock()
    for _ in range(n):
        body()
    bare = (clock() - t0) / n
    return min(acc[0] / n, outer) - bare if outer > bare else acc[0] / n


def one_run(duration: float) -> list[float]:
    """CPU ns of each ``_process_frame`` call in one run."""
    from core.engine import Engine
    from sim.experiments.run import run_scenario
    from sim.scenario import load_scenario
    clock = time.thread_time_ns
    inner = Engine._process_frame
    took: list[float] = []

    def timed(self, fr):
        t0 = clock()
        inner(self, fr)
        took.append(clock() - t0)
    Engine._process_frame = timed
    try:
        run_scenario(load_scenario("paper-calm"), 3, duration, keep_series=False,
                     fidelity="fix")
    finally:
        Engine._process_frame = inner
    return took


def measure(duration: float, repeats: int) -> dict:
    one_run(min(duration, 10.0))   # warm: imports, caches
    cost = _timer_cost_ns()
    means, medians, n = [], [], 0
    for _ in range(repeats):
        took = one_run(duration)
        n = len(took)
        means.append(statistics.fmean(took) / 1e3 - cost / 1e3)
        medians.append(statistics.median(took) / 1e3 - cost / 1e3)
    return {"fixes": n, "mean_us": statistics.median(means),
            "median_us": statistics.median(medians), "timer_us": cost / 1e3}


def show(r: dict, label: str) -> None:
    print(f"  {label}: {r['mean_us']:6.1f} us mean, {r['median_us']:6.1f} us median per fix "
          f"({r['fixes']} fixes a run; timer {r['timer_us']:.2f} us taken off)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=120.0, help="simulated s a run")
    ap.add_argument("--repeats", type=int, default=3, help="runs in one process")
    ap.add_argument("--compare-tree", help="also measure the tree in DIR, alternated")
    ap.add_argument("--rounds", type=int, default=3, help="alternated pairs of processes")
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)  # (a compare child)
    ap.add_argument("--root", help=argparse.SUPPRESS)  # the tree measured (read at import)
    args = ap.parse_args(argv)
    if args.json:
        print(json.dumps(measure(args.duration, args.repeats)))
        return 0
    load = os.getloadavg()
    print(f"{os.cpu_count()} CPUs, load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}; "
          f"paper-calm seed 3 --fidelity fix, {args.duration:g} s, {args.repeats} runs a process")
    if not args.compare_tree:
        show(measure(args.duration, args.repeats), "this tree")
        return 0
    other, name = Path(args.compare_tree).resolve(), args.compare_tree
    me = [sys.executable, str(Path(__file__).resolve()), "--json", "--duration",
          str(args.duration), "--repeats", str(args.repeats)]
    from bench_tick import alternate_trees   # (bench/ is the script's own folder)
    got = alternate_trees(me, other, args.rounds)
    if got is None:
        return 1
    mine, theirs = got
    for runs, label in ((theirs, name), (mine, "this tree")):
        show({k: statistics.median(r[k] for r in runs) for k in runs[0]},
             f"{label} (median of {args.rounds} processes)")
    for k in ("mean_us", "median_us"):
        a = statistics.median(r[k] for r in theirs)
        b = statistics.median(r[k] for r in mine)
        print(f"    {k}: {a:6.1f} -> {b:6.1f} us per fix ({a / b:.2f}x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
