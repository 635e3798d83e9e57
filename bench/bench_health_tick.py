"""CPU time of the engine's 4 Hz link-health tick in a stretch (core.engine.stretch).

Flies a scenario at fix fidelity in stretches as the lockstep driver (sim/stretch.py) runs
them, from a Python loop over the kits' compiled calls (tests/flights.py's ``fly_through_kits``:
the flight test_stretch_health checks against the per-tick one): ``sim_tick_nb``,
``quiet_tick_nb``, ``send_tau_nb`` a tick; at a period the simulator refuses, ``SimLink.note_stretch``, the
engine's ``end_stretch``, then ``advance`` + ``Engine.tick`` in Python; at a tick the engine
breaks, ``note_stretch`` and ``Engine.finish_tick``. Each health tick (the engine's break
``BREAK_HEALTH``) is timed on the thread's CPU clock from the break to the end of its
``finish_tick`` (``note_stretch`` included, but a sonar capture owed in the stretch that
it renders: the stretch's, not the check's), with its parts: ``Watchdog._link_problem``
(the link's health judged) and ``Engine.end_stretch``. With ``--resume`` the health tick
goes on in its stretch instead (``note_stretch``, ``Engine.stretch_health``, the same rows'
``quiet_tick_nb`` again, a new simulator kit and ``send_tau_nb``: no object made), timed
from the break to its command sent.

Also the health check alone (``check_cpu``: ``_link_problem`` and ``health()`` called
steadily) and the whole loop's CPU a tick (the flight of the best repeat). Run it against another
tree's code by its path first on ``PYTHONPATH`` (this script reads
only the interfaces both have):

    PYTHONPATH=. .venv/bin/python bench/bench_health_tick.py --duration 60 --repeats 3 [--resume]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(1, str(Path(__file__).resolve().parents[1] / "tests"))   # (tests/flights.py)
from flights import fly_through_kits  # noqa: E402  (the tests' flight through the kits: one home)
from core.engine import Engine
from sim.scenario import build, load_scenario

_cpu = time.thread_time


class _Span:
    """The health ticks' CPU (the thread's clock, s) summed over the spans entered, the parts'
    wrappers timing only inside one (``on``)."""

    def __init__(self) -> None:
        self.cpu, self.on, self._c0 = 0.0, False, 0.0

    def __call__(self) -> "_Span":
        return self

    def __enter__(self) -> None:
        self.on = True
        self._c0 = _cpu()

    def __exit__(self, *exc) -> None:
        self.cpu += _cpu() - self._c0
        self.on = False


def flight(name: str, seed: int, n: int, resume: bool = False) -> dict:
    """One flight of ``n`` ticks in stretches (tests/flights.py's ``fly_through_kits``, the
    simulator's kits not delivering): the health ticks' CPU and their parts, s (``resume``: a
    health check with nothing found goes on in its stretch)."""
    _, link, cfg = build(load_scenario(name), seed, "fix")
    eng = Engine(link, cfg)
    eng.command({"op": "arm"})
    parts = {"link_problem": 0.0, "end_stretch": 0.0}
    span = _Span()

    def wrap(obj, attr: str):
        fn = getattr(obj, attr)

        def timed(*a, **k):
            if not span.on:
                return fn(*a, **k)
            c0 = _cpu()
            try:
                return fn(*a, **k)
            finally:
                parts[attr.strip("_")] += _cpu() - c0
        setattr(obj, attr, timed)

    wrap(eng, "_link_problem")
    wrap(eng, "end_stretch")
    wrap(link.sim, "_capture")   # (a capture owed in the stretch, rendered at its end: not
    parts["capture"] = 0.0       # the health check's; taken out of its figure)
    c_flight = _cpu()
    out = fly_through_kits(eng, link, n, "resume" if resume else "finish", deliver=False,
                           span=span)
    c_flight = _cpu() - c_flight
    counts = out["counts"]
    return {"flight": c_flight, "health": span.cpu, "n_health": counts["health"],
            "n_quiet": counts["quiet"], **parts}


def check_cpu(name: str, seed: int, calls: int = 2000, repeats: int = 5) -> dict:
    """The health check alone, steady: after 4 s of flight, ``Watchdog._link_problem`` and
    the link's ``health()`` (and ``health_ok()`` where the link has it) called ``calls``
    times, each the best of ``repeats``, CPU us a call (nothing new to count between calls:
    as in a stretch, whose log ``note_stretch`` counted)."""
    _, link, cfg = build(load_scenario(name), seed, "fix")
    eng = Engine(link, cfg)
    eng.command({"op": "arm"})
    for _ in range(200):
        link.advance(cfg.period_s)
        eng.tick()
    t = eng.t
    fns = {"_link_problem": lambda: eng._link_problem(t), "health()": link.health}
    if hasattr(link, "health_ok"):
        fns["health_ok()"] = link.health_ok
    out = {}
    for key, fn in fns.items():
        best = float("inf")
        for _ in range(repeats):
            c0 = _cpu()
            for _ in range(calls):
                fn()
            best = min(best, (_cpu() - c0) / calls)
        out[key] = best * 1e6
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-calm")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--resume", action="store_true",
                    help="a health check that finds nothing goes on in its stretch "
                         "(Engine.stretch_health)")
    a = ap.parse_args()
    n = int(round(a.duration * 50))
    flight(a.scenario, a.seed, 100)   # (the kernels loaded)
    best = None
    for _ in range(a.repeats):
        f = flight(a.scenario, a.seed, n, a.resume)
        if best is None or f["health"] - f["capture"] < best["health"] - best["capture"]:
            best = f
    steady = check_cpu(a.scenario, a.seed)
    h = max(1, best["n_health"])
    best["health"] -= best["capture"]
    print(f"{a.scenario} seed {a.seed}, {n} ticks at fix fidelity; best of {a.repeats}"
          + (" (--resume)" if a.resume else ""))
    print(f"  quiet ticks {best['n_quiet']}, health ticks {best['n_health']}")
    print(f"  a health tick (from the break to its command) {best['health'] / h * 1e6:7.2f} us CPU")
    print(f"    of which _link_problem                   {best['link_problem'] / h * 1e6:7.2f} us")
    print(f"    of which end_stretch                     {best['end_stretch'] / h * 1e6:7.2f} us")
    print(f"  spread over every tick                      {best['health'] / n * 1e6:7.2f} us")
    print("  the check alone, steady, a call: " + ", ".join(f"{k} {v:.2f} us"
                                                        for k, v in steady.items()))
    print(f"  the whole loop a tick (engine, simulator, the stretches' Python; the sonar's "
          f"captures in it) {best['flight'] / n * 1e6:7.2f} us")


if __name__ == "__main__":
    main()
