"""Benchmark of the headless closed-loop run (``sonarservo run paper-calm``).

    .venv/bin/python bench/bench_run.py [--repeats N] [--seeds N] [--duration S]

Measures, in one process and interleaved so machine load hits both alike:

* baseline: the simulator alone (dynamics + sensors + sonar rendering, no core) stepped for
  the scenario's duration with the thrusters disarmed, and the bare RK4 dynamics alone;
* run: the full lockstep run (simulator + engine: detection, fusion, control) of paper-calm.

Reports the median wall time of ``--repeats`` runs of each, the real-time factor
(simulated seconds / wall seconds) and the ratio of the run to the baselines. A warm-up run
first pays numba's JIT compilation (not counted). With ``--seeds N`` it also runs paper-calm
and paper-waves over seeds 1..N and prints the metrics table used in the README.

Timings on a shared machine are noisy: compare medians and ratios, not single figures.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from core.clock import run_lockstep  # noqa: E402
from core.engine import Engine  # noqa: E402
from core.runner import run_scenario  # noqa: E402
from sim.scenario import build, load_scenario  # noqa: E402


def time_run(sc, seed: int, duration: float) -> float:
    sim, link, cfg = build(sc, seed)
    eng = Engine(link, cfg)
    eng.command({"op": "arm"})
    t0 = time.perf_counter()
    run_lockstep(eng, link, duration)
    return time.perf_counter() - t0


def time_sim_only(sc, seed: int, duration: float) -> float:
    # the vehicle parked at the setpoint pose (2.5 m, square on, 0.75 m deep): the sonar sees
    # the same scene as during servoing (rendering cost depends on the scene: at 0.2 m depth
    # the free surface fills the vertical aperture and costs several times more)
    sp = sc.setpoint
    sc = dataclasses.replace(sc, x0=sp.x_d, psi0_deg=sp.psi_d_deg, z0=sp.z_d)
    sim, link, cfg = build(sc, seed)
    period = cfg.period_s
    n = int(round(duration / period))
    t0 = time.perf_counter()
    for _ in range(n):
        link.advance(period)
        link.poll()
    return time.perf_counter() - t0


def time_dynamics_only(sc, seed: int, duration: float) -> float:
    sim, link, cfg = build(sc, seed)
    model = sim._model  # the bare RK4 integrator of the same vehicle
    n = int(round(duration / sim.dt))
    t0 = time.perf_counter()
    for _ in range(n):
        model.step()
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--duration", type=float, default=None, help="simulated s (default: scenario's 120 s)")
    ap.add_argument("--seeds", type=int, default=0, help="also score both scenarios over seeds 1..N")
    args = ap.parse_args(argv)
    sc = load_scenario("paper-calm")
    dur = args.duration or sc.duration_s
    time_run(sc, 1, 2.0)  # warm-up: numba JIT of dynamics, sonar, detector
    runs, sims, dyns = [], [], []
    for i in range(args.repeats):
        dyns.append(time_dynamics_only(sc, 1, dur))
        sims.append(time_sim_only(sc, 1, dur))
        runs.append(time_run(sc, 1, dur))
    md, ms, mr = statistics.median(dyns), statistics.median(sims), statistics.median(runs)
    try:
        load = os.getloadavg()
    except OSError:
        load = (float("nan"),) * 3
    print(f"paper-calm, {dur:g} s simulated, {args.repeats} interleaved repeats, "
          f"{os.cpu_count()} CPUs, load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}")
    print(f"  dynamics only (RK4, 10 ms)   median {md:7.3f} s  = {dur / md:8.0f}x real time")
    print(f"  simulator only (no core)     median {ms:7.3f} s  = {dur / ms:8.1f}x real time")
    print(f"  full run (sim + engine)      median {mr:7.3f} s  = {dur / mr:8.1f}x real time "
          f"(min {min(runs):.3f}, max {max(runs):.3f})")
    print(f"  ratio full run / simulator only = {mr / ms:.2f}; core share of the run "
          f"= {(mr - ms) / mr * 100:.0f} %; full run / dynamics only = {mr / md:.0f}")
    if args.seeds:
        keys = ("ex_max_m", "epsi_max_deg", "ez_max_m", "eydot_max_mps", "ex_rms_m",
                "min_wall_distance_m", "fixes_rejected", "saturation_fraction", "realtime_factor")
        for name in ("paper-calm", "paper-waves"):
            scn = load_scenario(name)
            rows = []
            print(f"\n{name}: seed | " + " | ".join(keys))
            for seed in range(1, args.seeds + 1):
                s = run_scenario(scn, seed, keep_series=False)["summary"]
                rows.append([s[k] for k in keys])
                print(f"  {seed:2d} | " + " | ".join(f"{s[k]:.4g}" for k in keys), flush=True)
            a = np.array(rows, dtype=float)
            print("  max | " + " | ".join(f"{v:.4g}" for v in a.max(axis=0)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
