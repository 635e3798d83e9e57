"""The engine's tick part by part, this tree against another, in the fix-fidelity loop.

    .venv/bin/python bench/bench_tick.py [--duration 60] [--repeats 3]
                                         [--compare-rev REV | --compare-tree DIR]

Runs the loop of ``sonarservo run paper-calm --seed 3 --fidelity fix`` (lockstep simulator,
engine, the run's bookkeeping; the fix-level sonar, so no image work hides the engine's) for
``--duration`` simulated seconds, with the tick's parts wrapped by a timer on this thread's
CPU clock (``time.thread_time``), and reports CPU microseconds per 50 Hz tick of each:

* the whole tick (``Engine.tick``);
* fusion propagate (``WallEstimator.propagate``);
* the mode ladder (``Engine._update_mode``), with the surge monitor it runs in its evasion
  stage, and the ladder without it; the surge monitor (``Engine._watch_surge``: its call
  from the engine and ``SurgeResponseMonitor.update``'s arithmetic);
* the control law (``Engine._control``);
* the frames (``Engine._process_frame``: judging each detection, the fix);
* the tuning journal (``TuningJournal.on_tick``);
* the rest of the tick (intake, thrust, timing, the scanning path's call, alerts).

What a timer costs is calibrated on a wrapped no-op and taken off: its own reading off each
part, and what a timed call costs its caller off the caller. Then the loop alone, unwrapped:
its ``realtime_factor_cpu``. The median of ``--repeats`` runs of each.

In the loop a timed call costs its caller more than on the no-op (each reading of the thread's
CPU clock is a system call, and the code after it runs on colder caches): about 20 us a tick
more with the timers of every part, all of it in what is left as "the rest". ``--alone`` also
times the whole tick and each of its top parts in a run of its own, one timer in the tick
(its own reading taken off as before), and gives the rest as the whole tick alone less the
parts alone: what the tick costs that no part holds, to within a timer's residue per part;
and the tick's own body with every part it calls stubbed, in a tight loop (:func:`body_us`).

``--compare-rev REV`` (the tree of a git revision, exported to a temporary directory) or
``--compare-tree DIR`` (a checkout, e.g. a worktree of main: its numba cache is kept) runs the
same measurement on that tree in a subprocess, alternated with this tree's (``--rounds``
pairs), so that the machine's load hits both alike, and prints both and their ratio per part;
and each ratio over that of a part whose code both trees share (``--reference``, default the
control law): on a shared machine the load drifts between processes and moves every part
alike, which that ratio shows.
The first run of a fresh tree compiles its numba kernels: a warm-up run pays it.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the tree whose code is measured: this one, or ``--root DIR`` (a compare child)
CODE = Path(sys.argv[sys.argv.index("--root") + 1]) if "--root" in sys.argv[:-1] else ROOT
sys.path.insert(0, str(CODE))

#: (label, class path, method); a part's children are the parts nested in it
PARTS = (("whole tick", "core.engine:Engine", "tick"),
         ("fusion propagate", "core.fusion:WallEstimator", "propagate"),
         ("mode ladder (with the surge monitor)", "core.engine:Engine", "_update_mode"),
         ("surge monitor", "core.engine:Engine", "_watch_surge"),
         ("surge monitor's update (its arithmetic)", "core.actuator_monitor:SurgeResponseMonitor",
          "update"),
         ("control law", "core.engine:Engine", "_control"),
         ("frames (judge, fix)", "core.engine:Engine", "_process_frame"),
         ("tuning journal", "core.tuning:TuningJournal", "on_tick"))
#: what the rest of the tick calls, each timed alone with ``--alone`` (label, class, method)
REST_PARTS = (("  of the rest: the link's send_tau", "sim.link:SimLink", "send_tau"),
              ("  of the rest: the link's now and poll", "sim.link:SimLink", "now poll"),
              ("  of the rest: the fusion's sample intake (on_gyro, on_attitude, on_dvl, "
               "on_depth)", "core.fusion:WallEstimator", "on_gyro on_attitude on_dvl on_depth"),
              ("  of the rest: the saturation alert", "core.engine:Engine", "_saturation_alert"),
              ("  of the rest: the scanning path", "core.engine:Engine", "_scan_tick"))
#: the parts of the tick not inside another part (the rest of the tick is the tick minus them)
TOP = ("fusion propagate", "mode ladder (with the surge monitor)", "control law",
       "frames (judge, fix)", "tuning journal")


def _cls(path: str):
    mod, name = path.split(":")
    return getattr(__import__(mod, fromlist=[name]), name)


_NAMES: dict[int, str] = {}


def _stage_name(stage) -> str:
    """A judged stage's label: this tree's walked stage has its name; an older tree's
    ``Stage`` is found in the table (once)."""
    label = _NAMES.get(id(stage))
    if label is None:
        from core.modes import STAGES
        name = getattr(stage, "name", None) or next(k for k, v in STAGES.items() if v is stage)
        label = _NAMES[id(stage)] = "  stage " + name
    return label


class Timers:
    """Inclusive CPU time and calls of each wrapped part; the timer's costs counted apart."""

    def __init__(self) -> None:
        from core.modes import STAGES
        self.acc = dict.fromkeys([p[0] for p in PARTS]
                                 + [_stage_name(v) for v in STAGES.values()], 0.0)
        self.calls = dict.fromkeys(self.acc, 0)
        self.nested = dict.fromkeys(self.acc, 0)   # timed calls made inside each part
        self.stack: list[str] = []

    def wrap(self, label: str, f):
        tc, acc, calls, nested, stack = (time.thread_time, self.acc, self.calls, self.nested,
                                         self.stack)

        def timed(*a, **k):
            if stack:
                nested[stack[-1]] += 1
            stack.append(label)
            return run(label, a, k)

        def judged(*a, **k):   # Engine._judge_stage(self, stage, ...): by the stage's name
            label = _stage_name(a[1])
            if stack:
                nested[stack[-1]] += 1
            stack.append(label)
            return run(label, a, k)

        def run(label, a, k):
            t0 = tc()
            try:
                return f(*a, **k)
            finally:
                acc[label] += tc() - t0
                stack.pop()
                calls[label] += 1
        return judged if label == "stages" else timed


def calibrate(n: int = 100_000) -> tuple[float, float]:
    """(what a timed call's own reading holds beyond the call, what it costs its caller), CPU s."""
    def noop():
        return None
    inner, outer = [], []
    for _ in range(3):
        tm = Timers()
        f = tm.wrap("whole tick", noop)
        t0 = time.thread_time()
        for _ in range(n):
            f()
        t1 = time.thread_time()
        for _ in range(n):
            noop()
        t2 = time.thread_time()
        inner.append(tm.acc["whole tick"] / n)
        outer.append(((t1 - t0) - (t2 - t1)) / n)
    return statistics.median(inner), statistics.median(outer)


def parts_once(sc, duration: float, inner: float, outer: float,
               stages: bool = False, only: str | None = None) -> dict[str, float]:
    """CPU us a tick of each part (``only``: of that part alone, the only timer in the loop)."""
    from sim.experiments.run import run_scenario
    tm, saved = Timers(), []
    for label, path, names in PARTS + (REST_PARTS if only is not None else ()):
        if only is not None and label != only:
            continue
        cls = _cls(path)
        tm.acc.setdefault(label, 0.0)
        tm.calls.setdefault(label, 0)
        tm.nested.setdefault(label, 0)
        for name in names.split():   # (a label of several methods: their sum)
            saved.append((cls, name, cls.__dict__.get(name)))   # (a mixin's method: None)
            setattr(cls, name, tm.wrap(label, getattr(cls, name)))
    if only is not None and only != "whole tick":   # the ticks counted, not timed
        cls = _cls("core.engine:Engine")
        saved.append((cls, "tick", cls.__dict__.get("tick")))
        tick = cls.tick

        def counted(self):
            tm.calls["whole tick"] += 1
            return tick(self)
        cls.tick = counted
    if stages:   # each stage of the ladder apart (one more timer inside the ladder)
        cls = _cls("core.engine:Engine")
        saved.append((cls, "_judge_stage", cls.__dict__.get("_judge_stage")))
        cls._judge_stage = tm.wrap("stages", cls._judge_stage)
    try:
        run_scenario(sc, 3, duration, keep_series=False, fidelity="fix")
    finally:
        for cls, name, f in reversed(saved):
            if f is None:
                delattr(cls, name)
            else:
                setattr(cls, name, f)
    ticks = tm.calls["whole tick"]
    if only is not None:
        return {only: (tm.acc[only] - tm.calls[only] * inner) / ticks * 1e6}
    us = {k: (tm.acc[k] - tm.calls[k] * inner - tm.nested[k] * outer) / ticks * 1e6
          for k in tm.acc if k.startswith("  stage ") <= stages}
    us["mode ladder without the surge monitor"] = (us["mode ladder (with the surge monitor)"]
                                                   - us["surge monitor"])
    us["rest of the tick"] = us["whole tick"] - sum(us[k] for k in TOP)
    return us


def body_us(n: int = 100_000, repeats: int = 5) -> float:
    """The tick's own body, CPU us a call (best of ``repeats`` x ``n`` ticks): an engine of
    the loop taken at 10 s (SERVOING) and ticked with every part it calls stubbed (a link
    whose clock steps 20 ms and whose poll is empty, the fusion's propagate, the ladder, the
    control law and the tuning journal; the watchdog's saturation alert and the scanning
    path as they are)."""
    import numpy as np
    from core.engine import Engine
    from sim.experiments.run import run_scenario
    from sim.scenario import load_scenario
    got, tick = [], Engine.tick

    def grab(self):
        got.append(self)
        return tick(self)
    Engine.tick = grab
    try:
        run_scenario(load_scenario("paper-calm"), 3, 10.0, keep_series=False, fidelity="fix")
    finally:
        Engine.tick = tick
    eng = got[-1]

    class Link:   # (a stub: the simulator's link is what the tick is measured without)
        armed, t = True, eng.t

        def now(self):
            self.t += 0.02
            return self.t

        def poll(self):
            return []

        def send_tau(self, tau):
            pass
    est, tau = eng.estimate, np.array([1.0, 2.0, 3.0, 4.0])
    eng.link = Link()
    eng.fusion.propagate = lambda t: est
    eng._update_mode = lambda t, e: None
    eng._control = lambda e: tau
    eng.tuning.on_tick = lambda *a: None
    best = []
    for _ in range(repeats):
        t0 = time.thread_time()
        for _ in range(n):
            eng.tick()
        best.append((time.thread_time() - t0) / n * 1e6)
    return min(best)


#: the parts timed alone with ``--alone`` (the whole tick, then its top parts)
ALONE = ("whole tick",) + TOP


def measure(duration: float, repeats: int, stages: bool = False, alone: bool = False) -> dict:
    from sim.experiments.run import run_scenario
    from sim.scenario import load_scenario
    sc = load_scenario("paper-calm")
    run_scenario(sc, 3, 5.0, keep_series=False, fidelity="fix")   # warm-up: numba, caches
    inner, outer = calibrate()
    runs, loops, lone = [], [], []
    for _ in range(repeats):
        runs.append(parts_once(sc, duration, inner, outer, stages))
        s = run_scenario(sc, 3, duration, keep_series=False, fidelity="fix")["summary"]
        loops.append(s["realtime_factor_cpu"])
        if alone:
            us = {}
            for label in ALONE:
                us.update(parts_once(sc, duration, inner, outer, only=label))
            us["rest of the tick"] = us["whole tick"] - sum(us[k] for k in TOP)
            for label, _, _ in REST_PARTS:
                us.update(parts_once(sc, duration, inner, outer, only=label))
            lone.append(us)
    med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    out = {"parts_us": med, "loop_cpu_x": statistics.median(loops), "loops": loops,
           "timer_us": (inner * 1e6, outer * 1e6), "repeats": repeats, "duration": duration}
    if alone:
        out["alone_us"] = {k: statistics.median(r[k] for r in lone) for k in lone[0]}
        out["alone_us"]["the tick's own body, every part stubbed (best)"] = body_us()
    return out


ORDER = ("whole tick", "fusion propagate", "mode ladder (with the surge monitor)",
         "mode ladder without the surge monitor", "surge monitor",
         "surge monitor's update (its arithmetic)", "control law",
         "frames (judge, fix)", "tuning journal", "rest of the tick")


def show(r: dict, label: str) -> None:
    print(f"{label}: loop {r['loop_cpu_x']:.1f}x real time (CPU; runs "
          f"{', '.join(f'{x:.1f}' for x in r['loops'])}); timer {r['timer_us'][0]:.2f} / "
          f"{r['timer_us'][1]:.2f} us a call, taken off")
    for k in ORDER + tuple(k for k in r["parts_us"] if k.startswith("  stage ")):
        print(f"    {r['parts_us'][k]:7.1f} us/tick  {k}")
    if "alone_us" in r:
        print("  each timed alone (one timer in the loop a run; the rest: the whole less the parts)")
        for k, v in r["alone_us"].items():
            print(f"    {v:7.1f} us/tick  {k}")


def alternate_trees(me: list, other: Path, rounds: int) -> tuple[list, list] | None:
    """The bench's own command ``me`` (ending in ``--json``'s options) run in ``other`` and in
    this tree alternately, ``rounds`` times each (so that the load hits both alike), each with
    its tree first on the path and ``--root``; returns (this tree's, the other's) JSON results,
    or None (the failing process's stderr printed)."""
    mine, theirs = [], []
    for _ in range(rounds):
        for tree, acc in ((other, theirs), (ROOT, mine)):
            env = {**os.environ, "PYTHONPATH": str(tree)}
            p = subprocess.run(me + ["--root", str(tree)], capture_output=True, text=True,
                               env=env, cwd=str(tree))
            if p.returncode != 0:
                print(p.stderr[-3000:])
                return None
            acc.append(json.loads(p.stdout.strip().splitlines()[-1]))
    return mine, theirs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="simulated s a run (default 60)")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each in one process")
    ap.add_argument("--compare-rev", help="also measure git revision REV, alternated")
    ap.add_argument("--compare-tree", help="also measure the tree in DIR, alternated")
    ap.add_argument("--rounds", type=int, default=2, help="alternated pairs of processes")
    ap.add_argument("--reference", default="control law",
                    help="a part whose code is the same in both trees: its ratio is the load's "
                         "drift between the processes (default: control law)")
    ap.add_argument("--stages", action="store_true",
                    help="also each stage of the ladder apart (its timers inflate the ladder)")
    ap.add_argument("--alone", action="store_true",
                    help="also the whole tick and each top part timed in a run of its own, "
                         "the rest as the whole less the parts (no timer's cost in it), and "
                         "the tick's own body with its parts stubbed")
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)  # (a compare child)
    ap.add_argument("--root", help=argparse.SUPPRESS)  # the tree measured (read at import)
    args = ap.parse_args(argv)
    if args.json:
        print(json.dumps(measure(args.duration, args.repeats, args.stages, args.alone)))
        return 0
    load = os.getloadavg()
    print(f"{os.cpu_count()} CPUs, load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}; "
          f"paper-calm seed 3 --fidelity fix, {args.duration:g} s, {args.repeats} runs a process")
    if not (args.compare_rev or args.compare_tree):
        show(measure(args.duration, args.repeats, args.stages, args.alone), "this tree")
        return 0
    tmp = tempfile.TemporaryDirectory(prefix="bench_tick_")
    if args.compare_tree:
        other, name = Path(args.compare_tree).resolve(), args.compare_tree
    else:
        other, name = Path(tmp.name) / "rev", args.compare_rev
        other.mkdir()
        arch = subprocess.run(["git", "-C", str(ROOT), "archive", args.compare_rev],
                              capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(other)], input=arch, check=True)
    me = [sys.executable, str(Path(__file__).resolve()), "--json", "--duration",
          str(args.duration), "--repeats", str(args.repeats)] + (["--stages"] * args.stages) \
        + (["--alone"] * args.alone)
    got = alternate_trees(me, other, args.rounds)
    if got is None:
        return 1
    mine, theirs = got
    for runs, label in ((theirs, name), (mine, "this tree")):
        show(runs[-1], f"{label} (last process)")
    ref = args.reference

    def med(runs, k):
        return statistics.median(r["parts_us"][k] for r in runs)
    drift = med(theirs, ref) / med(mine, ref)
    print(f"medians of {args.rounds} alternated processes, CPU us a tick: {name} -> this tree "
          f"(x faster; then over the {ref}'s {drift:.2f}x, the load's drift if its code is the "
          f"same in both)")
    for k in ORDER + tuple(k for k in mine[-1]["parts_us"] if k.startswith("  stage ")):
        if k not in theirs[-1]["parts_us"]:
            continue
        a, b = med(theirs, k), med(mine, k)
        x = a / b if b > 0 else float("nan")
        print(f"    {a:7.1f} -> {b:7.1f}  ({x:5.2f}x, {x / drift:5.2f})  {k}")
    if args.alone:
        print("  each timed alone (one timer in the loop a run; the rest: the whole less the parts)")
        for k in mine[-1]["alone_us"]:
            a, b = (statistics.median(r["alone_us"][k] for r in runs) for runs in (theirs, mine))
            x = a / b if b > 0 else float("nan")
            print(f"    {a:7.1f} -> {b:7.1f}  ({x:5.2f}x, {x / drift:5.2f})  {k}")
    a = statistics.median(r["loop_cpu_x"] for r in theirs)
    b = statistics.median(r["loop_cpu_x"] for r in mine)
    print(f"    loop {a:.1f}x -> {b:.1f}x real time (CPU), {b / a:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
