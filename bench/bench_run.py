"""Benchmark of the headless closed-loop run (``sonarservo run paper-calm``).

    .venv/bin/python bench/bench_run.py [--repeats N] [--seeds N] [--duration S]

Measures, in one process, interleaved so that machine load hits both alike:

* run: the full lockstep run of paper-calm (simulator + engine: intake, detection, fusion,
  control), its time split between the simulator's ``advance`` (dynamics, sensors, sonar
  rendering) and the engine's ``tick``;
* baseline: the bare RK4 dynamics of the same vehicle stepped for the same duration.

Reports medians of ``--repeats`` runs, wall time and CPU time of this process, the real-time
factor (simulated seconds / elapsed seconds) and the ratio of the run to the baseline. A
warm-up run first pays numba's JIT compilation (not counted). With ``--seeds N`` it also
runs paper-calm and paper-waves over seeds 1..N and prints the metrics table in docs/PERFORMANCE.md.

Timings on a shared machine are noisy: compare medians and ratios, not single figures; the
CPU-time figures are less sensitive to other processes than the wall-time ones.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from core.engine import Engine  # noqa: E402
from sim.experiments.run import run_scenario  # noqa: E402
from sim.scenario import build, load_scenario  # noqa: E402


def time_run(sc, seed: int, duration: float) -> tuple[float, float, float, float]:
    """Full lockstep run. Returns (wall s, CPU s, wall s in advance, wall s in tick)."""
    sim, link, cfg = build(sc, seed)
    eng = Engine(link, cfg)
    eng.command({"op": "arm"})
    period = cfg.period_s
    n = int(round(duration / period))
    t_adv = t_tick = 0.0
    pc = time.perf_counter
    w0, c0 = pc(), time.process_time()
    for _ in range(n):
        a = pc()
        link.advance(period)
        b = pc()
        eng.tick()
        t_adv += b - a
        t_tick += pc() - b
    return pc() - w0, time.process_time() - c0, t_adv, t_tick


def time_dynamics_only(sc, seed: int, duration: float) -> tuple[float, float]:
    """The bare RK4 integrator of the same vehicle. Returns (wall s, CPU s)."""
    sim, link, cfg = build(sc, seed)
    model = sim._model
    n = int(round(duration / sim.dt))
    w0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n):
        model.step()
    return time.perf_counter() - w0, time.process_time() - c0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--duration", type=float, default=None, help="simulated s (default: the scenario's 120 s)")
    ap.add_argument("--seeds", type=int, default=0, help="also score both scenarios over seeds 1..N")
    args = ap.parse_args(argv)
    sc = load_scenario("paper-calm")
    dur = args.duration or sc.duration_s
    time_run(sc, 1, 2.0)  # warm-up: numba JIT of dynamics, sonar, detector
    runs, dyns = [], []
    for _ in range(args.repeats):
        dyns.append(time_dynamics_only(sc, 1, dur))
        runs.append(time_run(sc, 1, dur))
    try:
        load = os.getloadavg()
    except OSError:
        load = (float("nan"),) * 3

    def med(vals, i):
        return statistics.median(v[i] for v in vals)

    w, c, adv, tick = (med(runs, i) for i in range(4))
    dw, dc = med(dyns, 0), med(dyns, 1)
    print(f"paper-calm, {dur:g} s simulated, {args.repeats} interleaved repeats, "
          f"{os.cpu_count()} CPUs, load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}")
    print(f"  full run (sim + engine)   wall median {w:7.3f} s = {dur / w:6.1f}x real time "
          f"(min {min(r[0] for r in runs):.3f}, max {max(r[0] for r in runs):.3f}) | "
          f"CPU median {c:7.3f} s = {dur / c:6.1f}x")
    print(f"    simulator advance {adv:7.3f} s ({adv / (adv + tick) * 100:.0f} %), engine tick "
          f"{tick:7.3f} s ({tick / (adv + tick) * 100:.0f} %) = {tick / (dur * 50) * 1e6:.0f} us "
          f"per 50 Hz tick")
    print(f"  baseline: dynamics only (RK4 10 ms) wall median {dw:7.3f} s = {dur / dw:6.0f}x | "
          f"CPU {dc:7.3f} s")
    print(f"  ratio full run / dynamics only: wall {w / dw:.0f}, CPU {c / dc:.0f}")
    if args.seeds:
        keys = ("ex_max_m", "epsi_max_deg", "ez_max_m", "eydot_max_mps", "ex_rms_m",
                "min_wall_distance_m", "fixes_rejected", "saturation_fraction",
                "realtime_factor", "realtime_factor_cpu")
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
