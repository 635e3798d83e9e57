"""Benchmark the fix-level sonar's ping (sim.sonar.fixlevel.FixLevelSonar.render).

Usage::

    PYTHONPATH=$PWD .venv/bin/python bench/bench_fix_sonar.py [--seconds 60] [--repeats 15]
        [--compare REV]

It records the captures of short fix-fidelity runs (paper-calm seed 3, paper-waves,
wall-end and tank-circuit seed 1: the head's pose, the world and the ``sonar`` stream's
state before each ping), then renders them all again, each from its recorded stream state,
and reports the median thread CPU time per ping over ``--repeats`` passes. ``--compare REV``
loads ``sim/sonar/fixlevel.py`` as it is at the git revision REV (``git show``) as a second
module in the same process and alternates the two pass by pass (the machine's load hits
both alike); every ping's detection of both must be equal (``repr``), else it stops.
"""
from __future__ import annotations

import argparse
import copy
import importlib.util
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from sim.sonar import fixlevel

RUNS = (("paper-calm", 3), ("paper-waves", 1), ("wall-end", 1), ("tank-circuit", 1))


def record(seconds: float) -> list[tuple]:
    """The captures of the runs :data:`RUNS`: (config, min_range_m, t, eta, world, state,
    repr of the detection) each."""
    from sim.experiments.run import run_scenario
    from sim.scenario import load_scenario
    calls = []
    render = fixlevel.FixLevelSonar.render

    def recording(self, t, eta, world):
        state = copy.deepcopy(self._rng.bit_generator.state)
        d = render(self, t, eta, world)
        calls.append((self.config, self.min_range_m, t, np.array(eta, float), world, state,
                      repr(d)))
        return d

    fixlevel.FixLevelSonar.render = recording
    try:
        for name, seed in RUNS:
            run_scenario(load_scenario(name), seed, seconds, keep_series=False, fidelity="fix")
    finally:
        fixlevel.FixLevelSonar.render = render
    return calls


def module_at(rev: str):
    """``sim/sonar/fixlevel.py`` of git revision ``rev`` as a module of its own."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    text = subprocess.run(["git", "-C", root, "show", f"{rev}:sim/sonar/fixlevel.py"],
                          check=True, capture_output=True, text=True).stdout
    d = tempfile.mkdtemp(prefix="bench_fix_sonar_")
    path = os.path.join(d, "fixlevel_ref.py")
    with open(path, "w", encoding="utf-8") as f:
        f.write(text)
    spec = importlib.util.spec_from_file_location("fixlevel_ref", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["fixlevel_ref"] = mod      # (its dataclasses look their module up)
    spec.loader.exec_module(mod)
    return mod


def sonars(mod, calls):
    """One sonar of module ``mod`` per capture (its model the shipped one, read once)."""
    model = mod.FixModel.load(fixlevel.FIX_MODEL_PATH)
    return [(mod.FixLevelSonar(cfg, np.random.default_rng(0), model, min_range_m=mr), t, eta,
             world, state, want) for cfg, mr, t, eta, world, state, want in calls]


def one_pass(jobs, check: bool = False) -> float:
    """Every capture rendered once from its stream state; thread CPU us per ping."""
    t0 = time.thread_time()
    for s, t, eta, world, state, want in jobs:
        s._rng.bit_generator.state = state
        d = s.render(t, eta, world)
        if check and repr(d) != want:
            sys.exit(f"detection differs at t={t}: {d!r} != {want}")
    return (time.thread_time() - t0) / len(jobs) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="each run's length, s")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--compare", metavar="REV", help="a git revision to alternate with")
    a = ap.parse_args()
    calls = record(a.seconds)
    variants = {"this tree": sonars(fixlevel, calls)}
    if a.compare:
        variants[a.compare] = sonars(module_at(a.compare), calls)
    for jobs in variants.values():       # warm (numba's first calls) and checked
        one_pass(jobs, check=True)
        one_pass(jobs)
    times = {k: [] for k in variants}
    for _ in range(a.repeats):
        for k, jobs in variants.items():
            times[k].append(one_pass(jobs))
    print(f"{len(calls)} pings ({', '.join(n for n, _ in RUNS)}; {a.seconds:g} s each), "
          f"every detection equal to the recorded one; load {os.getloadavg()[0]:.1f}")
    for k, v in times.items():
        print(f"  {k:>12}: {statistics.median(v):7.1f} us CPU a ping (median of {len(v)}, "
              f"min {min(v):.1f})")


if __name__ == "__main__":
    main()
