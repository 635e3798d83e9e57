"""Simulator speed: simulated seconds per wall-clock second.

(a) dynamics alone at the default 10 ms step, one Python call per tick (as the Simulator
    drives it) and batched in numba, calm and under the medium wave preset;
(b) the full Simulator: dynamics + every sensor of sim.sensors (if present) + the 2 Hz sonar
    at its default resolution, driven through SimLink.advance(0.1) like the lockstep runner.

Baseline, same process: a plain-numpy RK4 step on the readable blocks (sim.dynamics.rhs_numpy).
Each figure is the median of repeated runs; the machine is shared, so expect noise.

    .venv/bin/python bench/bench_sim.py [--repeats N]
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from sim import dynamics as dyn
from sim.params import DEFAULT_PARAMS, make_params
from sim.waves import medium
from sim.world import Wall, World


def _median_rate(fn, sim_seconds: float, repeats: int) -> float:
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        rates.append(sim_seconds / (time.perf_counter() - t0))
    return statistics.median(rates)


def bench_numpy_baseline(repeats: int, n: int = 400) -> float:
    p = make_params()
    dt = dyn.DEFAULT_DT
    tau = np.array([20.0, 5.0, 0.0, 0.0, 0.0, 1.0])

    def run():
        eta = np.array([0, 0, 0.75, 0, 0, 0.0])
        nu = np.zeros(6)
        for _ in range(n):
            k1e, k1n = dyn.rhs_numpy(p, eta, nu, tau)
            k2e, k2n = dyn.rhs_numpy(p, eta + 0.5 * dt * k1e, nu + 0.5 * dt * k1n, tau)
            k3e, k3n = dyn.rhs_numpy(p, eta + 0.5 * dt * k2e, nu + 0.5 * dt * k2n, tau)
            k4e, k4n = dyn.rhs_numpy(p, eta + dt * k3e, nu + dt * k3n, tau)
            eta = eta + dt / 6 * (k1e + 2 * k2e + 2 * k3e + k4e)
            nu = nu + dt / 6 * (k1n + 2 * k2n + 2 * k3n + k4n)

    run()
    return _median_rate(run, n * dt, repeats)


def bench_dynamics(repeats: int, waves: bool, batched: bool, n: int = 20_000) -> float:
    comps = medium().realise() if waves else None
    m = dyn.VehicleModel(DEFAULT_PARAMS, eta0=[0, 0, 0.75, 0, 0, 0], waves=comps)
    m.set_command([20.0, 5.0, 0.0, 0.0, 0.0, 1.0])
    m.step()
    m.step(2)  # compile / load both paths

    def per_tick():
        for _ in range(n):
            m.step()

    def batch():
        m.step(n)

    return _median_rate(batch if batched else per_tick, n * m.dt, repeats)


def bench_full(repeats: int, sim_seconds: float = 10.0) -> list[tuple[str, float]]:
    """(b): the full Simulator through SimLink, plus the same without sonar / without
    anything but dynamics, interleaved run by run so that load changes hit all alike."""
    from sim.link import SimLink
    from sim.simulator import Simulator

    world = World((Wall((3.0, 0.0), 0.0),), 4.0, waves=medium())
    variants = {
        "full": {},
        "without sonar": {"sonar_config": False},
        "without sensors and sonar": {"sonar_config": False, "sensors_config": False},
    }
    links, names = {}, {}
    for key, kw in variants.items():
        s = Simulator(DEFAULT_PARAMS, world, np.array([0, 0, 0.75, 0, 0, 0.0]), np.zeros(6), 1, **kw)
        parts = ["dynamics + waves"]
        if s.sensors is not None:
            parts.append("sensors")
        if s.sonar is not None:
            parts.append(f"sonar {s.sonar.rate_hz:g} Hz {s.sonar.n_beams}x{s.sonar.n_bins}")
        if key == "full" and (s.sensors is None or s.sonar is None):
            parts.append("(sim.sensors / sim.sonar missing!)")
        link = SimLink(s)
        link.arm()
        link.advance(1.0)  # warm-up (first render, compile)
        link.poll()
        links[key], names[key] = link, " + ".join(parts)
    n = int(round(sim_seconds / 0.1))
    rates: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(repeats):
        for key, link in links.items():
            t0 = time.perf_counter()
            for _ in range(n):
                link.send_tau(np.array([2.0, 1.0, 0.0, 0.1]))
                link.advance(0.1)
                link.poll()
            rates[key].append(sim_seconds / (time.perf_counter() - t0))
    return [(names[k], statistics.median(v)) for k, v in rates.items()]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    r = args.repeats
    base = bench_numpy_baseline(r)
    load = os.getloadavg()
    print(f"dt = {dyn.DEFAULT_DT * 1000:.0f} ms, median of {r} runs, simulated s per wall s "
          f"(x real time); ratio against the numpy RK4 baseline in this process")
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} CPUs "
          "(figures scale down with load; the ratios are steadier)")
    print(f"  baseline  numpy RK4 on the readable blocks        {base:10.1f} x   1.0")
    rows = [
        ("(a) dynamics, calm,  one call per tick       ", bench_dynamics(r, False, False)),
        ("(a) dynamics, medium waves, one call per tick", bench_dynamics(r, True, False)),
        ("(a) dynamics, medium waves, batched in numba ", bench_dynamics(r, True, True)),
    ]
    for name, v in rows:
        print(f"  {name}  {v:10.1f} x {v / base:7.1f}   target >= 1000 x")
    print("  (b) Simulator through SimLink.advance(0.1), 10 s runs, interleaved:")
    for i, (name, v) in enumerate(bench_full(max(5, r))):
        tgt = "   target >= 100 x" if i == 0 else ""
        print(f"      {name:44s}{v:10.1f} x {v / base:7.1f}  ({1000.0 / v:.2f} ms per simulated s){tgt}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
