"""CPU time of the engine's 4 Hz link-health tick in a stretch (core.engine.stretch).

Flies a scenario at fix fidelity in stretches as the lockstep driver (sim/stretch.py) runs
them, from a Python loop over the kits' compiled calls: ``sim_tick_nb``, ``quiet_tick_nb``,
``send_tau_nb`` a tick; at a period the simulator refuses, ``SimLink.note_stretch``, the
engine's ``end_stretch``, then ``advance`` + ``Engine.tick`` in Python; at a tick the engine
breaks, ``note_stretch`` and ``Engine.finish_tick``. Each health tick (the engine's break
``BREAK_HEALTH``) is timed on the thread's CPU clock from the break to the end of its
``finish_tick`` (``note_stretch`` included), with its parts: ``Watchdog._link_problem``
(the link's health judged) and ``Engine.end_stretch``.

Run it against another tree's code by its path first on ``PYTHONPATH`` (this script reads
only the interfaces both have):

    PYTHONPATH=. .venv/bin/python bench/bench_health_tick.py --duration 60 --repeats 3
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from core.engine import Engine
from core.engine.stretch import BREAK_HEALTH
from sim.scenario import build, load_scenario
from sim.simulator import kit_time_nb, send_tau_nb, sim_tick_nb
from core.engine.stretch import quiet_tick_nb

_cpu = time.thread_time


def flight(name: str, seed: int, n: int) -> dict:
    """One flight of ``n`` ticks in stretches: the health ticks' CPU and their parts, s."""
    _, link, cfg = build(load_scenario(name), seed, "fix")
    eng = Engine(link, cfg)
    eng.command({"op": "arm"})
    period = cfg.period_s
    parts = {"link_problem": 0.0, "end_stretch": 0.0}
    inner = {"on": False}

    def wrap(obj, attr: str):
        fn = getattr(obj, attr)

        def timed(*a, **k):
            if not inner["on"]:
                return fn(*a, **k)
            c0 = _cpu()
            try:
                return fn(*a, **k)
            finally:
                parts[attr.strip("_")] += _cpu() - c0
        setattr(obj, attr, timed)

    wrap(eng, "_link_problem")
    wrap(eng, "end_stretch")
    rows = np.zeros((64, 8))
    tau, rec = np.zeros(4), np.zeros(9)
    health = 0.0
    n_health = n_quiet = 0
    k = 0
    while k < n:
        bound = min(n - k, int(link.stretch_bound(period)))
        ek = eng.stretch_kit() if bound >= 1 else None
        sk = link.stretch_kit(period, bound) if ek is not None else None
        if sk is None:
            if ek is not None:
                eng.end_stretch()
            link.advance(period)
            eng.tick()
            k += 1
            continue
        code = m = 0
        j = 0
        while j < bound:
            m = sim_tick_nb(sk, rows)
            if m < 0:
                code = m
                break
            c = quiet_tick_nb(ek, rows, m, kit_time_nb(sk), tau, rec)
            if c:
                code = c
                break
            send_tau_nb(sk, tau)
            j += 1
        n_quiet += j
        k += j
        if code == BREAK_HEALTH:
            inner["on"] = True
            c0 = _cpu()
            link.note_stretch(sk)
            eng.finish_tick(code, rows, m)
            health += _cpu() - c0
            inner["on"] = False
            n_health += 1
            k += 1
            continue
        link.note_stretch(sk)
        if code > 0:
            eng.finish_tick(code, rows, m)
            k += 1
            continue
        eng.end_stretch()
        if code < 0:
            link.advance(period)
            eng.tick()
            k += 1
    return {"health": health, "n_health": n_health, "n_quiet": n_quiet, **parts}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-calm")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    n = int(round(a.duration * 50))
    flight(a.scenario, a.seed, 100)   # (the kernels loaded)
    best = None
    for _ in range(a.repeats):
        f = flight(a.scenario, a.seed, n)
        if best is None or f["health"] < best["health"]:
            best = f
    h = max(1, best["n_health"])
    print(f"{a.scenario} seed {a.seed}, {n} ticks at fix fidelity; best of {a.repeats}")
    print(f"  quiet ticks {best['n_quiet']}, health ticks {best['n_health']}")
    print(f"  a health tick (note_stretch + finish_tick)  {best['health'] / h * 1e6:7.2f} us CPU")
    print(f"    of which _link_problem                   {best['link_problem'] / h * 1e6:7.2f} us")
    print(f"    of which end_stretch                     {best['end_stretch'] / h * 1e6:7.2f} us")
    print(f"  spread over every tick                      {best['health'] / n * 1e6:7.2f} us")


if __name__ == "__main__":
    main()
