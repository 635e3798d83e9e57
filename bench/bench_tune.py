"""Benchmark of ``sonarservo tune``: trials per minute on 1 and 2 workers.

    .venv/bin/python bench/bench_tune.py [--repeats N] [--trials N] [--seeds N] [--duration S]
                                         [--batch N] [--dask]

Each repeat is a fresh in-memory study of ``paper-waves`` over kx and kv (TPE, trial 0 the
defaults), ``--trials`` trials of ``--seeds`` runs of ``--duration`` simulated seconds, asked
``--batch`` at a time, on :class:`sim.experiments.executor.Executor` with 1 worker (in this
process) and with 2 local worker processes; with ``--dask``, also on a Dask ``LocalCluster``
of 2 single-threaded worker processes. The workers are started and warmed up (numba's JIT,
imports) before the clock starts. Repeats are interleaved so that machine load hits every
configuration alike; reported: the median trials per minute of each and the ratio to 1
worker (2 workers on 2 free cores would approach 2; the trials themselves are the same in
every configuration, see tests/test_tune.py).
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from sim.experiments.executor import Executor  # noqa: E402
from sim.experiments.tune import Param, TuneSpec, evaluate, open_study, run_study  # noqa: E402
from sim.scenario import load_scenario  # noqa: E402


def one_study(spec: TuneSpec, trials: int, batch: int, ex: Executor) -> float:
    """Trials per minute of one fresh study on an entered executor."""
    study, _ = open_study(spec, None, f"bench-{time.monotonic_ns()}")
    t0 = time.perf_counter()
    n = run_study(study, spec, trials, ex, batch)
    return n / (time.perf_counter() - t0) * 60.0


def warm(ex: Executor, spec: TuneSpec) -> None:
    """Start every worker and pay imports and JIT (a few short runs)."""
    ex.map(evaluate, [(spec.scenarios[0], spec.defaults(), s, 2.0, spec.weights) for s in range(1, 2 * ex.workers() + 1)])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--dask", action="store_true", help="also a Dask LocalCluster of 2 workers")
    args = ap.parse_args()
    spec = TuneSpec((load_scenario("paper-waves"),), (Param("kx", 0.3, 1.5), Param("kv", 2.0, 40.0, True)),
                    tuple(range(1, args.seeds + 1)), args.duration)
    configs: list[tuple[str, dict]] = [("1 worker", {"jobs": 1}), ("2 processes", {"jobs": 2})]
    cluster = None
    if args.dask:
        from distributed import LocalCluster
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                               protocol="tcp")
        configs.append(("Dask, 2 workers", {"scheduler": cluster.scheduler_address}))
    executors = {name: Executor(**kw).__enter__() for name, kw in configs}
    rates: dict[str, list[float]] = {name: [] for name, _ in configs}
    try:
        for ex in executors.values():
            warm(ex, spec)
        for r in range(args.repeats):
            for name, ex in executors.items():
                rates[name].append(one_study(spec, args.trials, args.batch, ex))
                print(f"  repeat {r + 1}: {name}: {rates[name][-1]:.1f} trials/min", file=sys.stderr, flush=True)
    finally:
        for ex in executors.values():
            ex.close()
        if cluster is not None:
            cluster.close()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"bench_tune: paper-waves, kx and kv, {args.trials} trials x {args.seeds} seeds x "
          f"{args.duration:g} s, batch {args.batch}; median of {args.repeats} repeats; "
          f"{os.cpu_count()} CPUs, load {load:.1f}")
    base = statistics.median(rates["1 worker"])
    for name, _ in configs:
        med = statistics.median(rates[name])
        print(f"  {name:<16} {med:6.1f} trials/min  (x{med / base:.2f} of 1 worker; "
              f"runs {med * args.seeds / 60:.2f}/s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
