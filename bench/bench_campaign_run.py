"""What a campaign run costs outside its lockstep loop, part by part, and the pool's own cost.

    .venv/bin/python bench/bench_campaign_run.py outside [--runs 20] [--duration 300] [--fidelity fix] [--profile]
    .venv/bin/python bench/bench_campaign_run.py pool [--tasks 1000] [--jobs 2]

``outside``: the first ``--runs`` runs of ``sonarservo campaign paper-waves`` (campaign seed
0) in this process, each :func:`sim.experiments.campaign.run_task` timed on the thread's CPU
clock, unprofiled, with each part's own time (every part wrapped where its caller looks it up):
the parent's scenario text (``run_text``), ``run_task`` around the run (reading the text:
``tomllib.loads``, every call; the scenario validated: ``parse_scenario`` or
``scenario_from_tables``; its row and the judging), ``build`` (the simulator,
link and injector, the engine's config), ``Engine()``, ``warm_engine``, the loop
(``run_lockstep``), the rest of the run around the loop (its setup, the scoring after it, the
summary), and a row's and a task's pickling (what
the pool sends). One warm run first (imports, numba's loads), then two passes; ms a run.
``--profile`` adds a ``cProfile.Profile(time.thread_time)`` of the runs with the loop left
out (disabled inside ``run_lockstep``): the functions outside the loop by cumulative time
(profiled times are ~4-5x the real ones; the frames on the stack around the loop are
undercounted).

``pool``: :class:`sim.experiments.executor.Executor` (``--jobs`` spawned processes) mapping a
function that returns a campaign row at once over ``--tasks`` campaign-sized tasks, after the
workers are up: the parent's CPU (its queue thread, the pickling, ``as_completed``, the
progress call) and wall per task.

It prints the load average: on this shared machine compare trees in the same minutes (run
this script from one tree with ``PYTHONPATH`` set to the other's, alternated).
"""
from __future__ import annotations

import argparse
import collections
import cProfile
import io
import os
import pickle
import pstats
import sys
import time
from pathlib import Path

if __name__ == "__main__" and not os.environ.get("PYTHONPATH"):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SCENARIO = "paper-waves"

#: a campaign row as run_task returns it (the pool bench's result)
ROW = {"index": 0, "seed": 123, "fault": "thruster", "initial_x": 3.1, "initial_psi_deg": -12.5,
       "initial_z": 0.8, "wave_height_m": 0.21, "current_mps": 0.05, "model_error": 0.12,
       "success": True, "why": "", "collisions": 0, "deepest_penetration_m": 0.0,
       "closest_wall_m": 1.52, "final_mode": "SERVOING", "ex_max_m": 0.31, "epsi_max_deg": 5.2,
       "ez_max_m": 0.22, "wall_time_s": 1.4, "cpu_time_s": 1.4,
       "mode_changes": [[0.0, "SEARCH", "armed"], [1.2, "SERVOING", "wall acquired"],
                        [80.0, "FAILSAFE", "thruster X not answering"], [92.0, "SERVOING", "re-armed"]]}


def _wrap(ns, name: str, label: str, acc: dict) -> None:
    """``ns.name`` timed into ``acc[label]`` (thread CPU, s); nothing when ``ns`` lacks it."""
    f = getattr(ns, name, None)
    if f is None:
        return

    def timed(*a, **k):
        c = time.thread_time()
        try:
            return f(*a, **k)
        finally:
            acc[label] += time.thread_time() - c
    setattr(ns, name, timed)


def outside(runs: int, duration_s: float, fidelity: str, profile: bool) -> None:
    import tomllib

    import sim.experiments.run as R
    from sim.experiments import campaign as C
    from sim.scenario import BUILTINS

    base = BUILTINS[SCENARIO]
    c0 = time.thread_time()
    texts = [C.run_text(base, SCENARIO, 0, i, duration_s) for i in range(runs + 1)]
    text_ms = (time.thread_time() - c0) / (runs + 1) * 1e3
    tasks = [(i, t, "SERVOING", fidelity) for i, t in enumerate(texts)]
    C.run_task(tasks[0])            # warm: the first run's imports and numba loads
    tasks = tasks[1:]
    acc: dict = collections.defaultdict(float)
    _wrap(tomllib, "loads", "tomllib.loads", acc)
    _wrap(C, "parse_scenario", "scenario", acc)
    _wrap(C, "scenario_from_tables", "scenario", acc)
    _wrap(R, "build", "build", acc)
    _wrap(R, "Engine", "Engine()", acc)
    _wrap(R, "warm_engine", "warm_engine", acc)
    _wrap(R, "run_lockstep", "loop", acc)
    _wrap(R, "_run", "_run", acc)
    print(f"load {os.getloadavg()[0]:.1f}; {runs} runs of {duration_s:g} s at {fidelity} fidelity; "
          f"ms a run (thread CPU); the parent's text {text_ms:.2f}")
    for _ in range(2):
        acc.clear()
        c0 = time.thread_time()
        rows = [C.run_task(t) for t in tasks]
        total = time.thread_time() - c0
        c0 = time.thread_time()
        blobs = [pickle.dumps(r) for r in rows]
        [pickle.loads(b) for b in blobs]
        pickled = [pickle.dumps(t) for t in tasks]
        [pickle.loads(b) for b in pickled]
        pickling = time.thread_time() - c0
        part = {k: v / runs * 1e3 for k, v in acc.items()}
        around = part["_run"] - part.get("build", 0) - part.get("Engine()", 0) - part.get("warm_engine", 0) - part["loop"]
        out = {"OUTSIDE THE LOOP": total / runs * 1e3 - part["loop"],
               "run_task around _run": (total - acc["_run"]) / runs * 1e3,
               "(of it tomllib.loads, every call)": part.get("tomllib.loads", 0.0),
               "(the scenario validated)": part.get("scenario", 0.0),
               "build": part.get("build", 0.0), "Engine()": part.get("Engine()", 0.0),
               "warm_engine": part.get("warm_engine", 0.0), "_run around the loop": around,
               "pickling a row and a task": pickling / runs * 1e3, "(the loop)": part["loop"]}
        print("  " + " | ".join(f"{k} {v:.2f}" for k, v in out.items())
              + f" | a row {sum(map(len, blobs)) / runs:.0f} B, a task {sum(map(len, pickled)) / runs:.0f} B")
    if profile:
        pr = cProfile.Profile(time.thread_time)
        inner = R.run_lockstep

        def unprofiled(*a, **k):
            pr.disable()
            try:
                return inner(*a, **k)
            finally:
                pr.enable()
        R.run_lockstep = unprofiled
        pr.enable()
        for t in tasks:
            C.run_task(t)
        pr.disable()
        st = pstats.Stats(pr)
        st.stream = io.StringIO()
        st.sort_stats("cumulative").print_stats(30)
        print(st.stream.getvalue())


def echo_row(task: tuple) -> dict:
    """A campaign row at once (the pool bench's task)."""
    return {**ROW, "index": task[0]}


def pool(n: int, jobs: int) -> None:
    from sim.experiments import campaign as C
    from sim.experiments.executor import Executor
    from sim.scenario import BUILTINS
    tasks = [(i, C.run_text(BUILTINS[SCENARIO], SCENARIO, 0, i, 300.0), "SERVOING", "fix") for i in range(n)]
    with Executor(jobs) as ex:
        ex.map(echo_row, tasks[:2 * jobs])          # the workers up
        c0, w0 = time.process_time(), time.perf_counter()
        out = ex.map(echo_row, tasks, lambda *a: None)
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    assert [r["index"] for r in out] == list(range(n))
    print(f"load {os.getloadavg()[0]:.1f}; {n} tasks on {jobs} processes: the parent's CPU "
          f"{cpu / n * 1e3:.3f} ms a task, wall {wall / n * 1e3:.3f} ms a task")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    o = sub.add_parser("outside")
    o.add_argument("--runs", type=int, default=20)
    o.add_argument("--duration", type=float, default=300.0)
    o.add_argument("--fidelity", default="fix")
    o.add_argument("--profile", action="store_true")
    p = sub.add_parser("pool")
    p.add_argument("--tasks", type=int, default=1000)
    p.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    if a.what == "outside":
        outside(a.runs, a.duration, a.fidelity, a.profile)
    else:
        pool(a.tasks, a.jobs)


if __name__ == "__main__":
    main()
