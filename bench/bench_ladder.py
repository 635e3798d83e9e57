"""What the mode ladder's parts cost in the loop: the ladder with parts of it taken out.

    .venv/bin/python bench/bench_ladder.py [--duration 60] [--repeats 3]

Runs the loop of ``sonarservo run paper-calm --seed 3 --fidelity fix`` with one CPU timer
(``time.thread_time``) on ``Engine._update_mode`` from 10 s on (the engine SERVOING, the mode
no longer changing), and reports its CPU microseconds a tick, the median of ``--repeats``
runs of each variant, alternated so that the load hits all alike:

* the ladder as it is (a quiet tick checks the last walk's calm instead of walking:
  ``core.engine.machine.Calm``), and walked every tick (``Engine.calm_ticks`` False);
* the surge monitor's update cut (its compiled step, ``surge_step_sonar``, and
  ``SurgeResponseMonitor.update`` returning at once: what is left is the engine's call,
  ``Engine._watch_surge``), and the monitor's look a no-op;
* every guard and action a no-op (what each returns in SERVOING here is None: the walk alone,
  walked every tick, with the ``Situation`` and the 4 Hz link health check), then without the
  health check, then without the ``Situation`` too (a bare object in its place).

A variant's run is timing only: from 10 s on nothing it takes out changes the mode of this
calm run. The figures are the floor of the table walk and the share of each part (the
difference to the ladder as it is), with the machine's load printed: on a shared machine the
CPU figures still move with cache and frequency contention, so compare within one run.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import core.engine.evasion as evasion_mod  # noqa: E402
import core.engine.ladder as ladder_mod  # noqa: E402
from core.actuator_monitor import SurgeResponseMonitor  # noqa: E402
from core.engine import Engine  # noqa: E402
from core.engine.machine import ACTIONS, GUARDS  # noqa: E402
from sim.experiments.run import run_scenario  # noqa: E402
from sim.scenario import load_scenario  # noqa: E402

FROM_S = 10.0   # the ladder timed from here on (SERVOING)


class _Bare:
    """A Situation's stand-in for the no-op guards (they read nothing)."""

    __slots__ = ("looked",)

    def __init__(self, *args) -> None:
        pass


def _noop(e, s) -> None:
    return None


VARIANTS = ("the ladder", "walked every tick (no calm)", "monitor's update cut",
            "monitor's look a no-op", "guards and actions no-ops", "  and no health check",
            "  and no Situation")


def measure(duration: float, repeats: int) -> dict[str, list[float]]:
    step, watch = evasion_mod.surge_step_sonar, Engine._watch_surge
    update_mode, update, situation = (Engine._update_mode, SurgeResponseMonitor.update,
                                      ladder_mod.Situation)
    acc = [0.0, 0]
    now = {"noop": (), "health": True, "bare": False, "walk": False}

    def timed(self, t, est):
        if t < FROM_S:
            ladder_mod.Situation = situation
            return update_mode(self, t, est)
        ladder_mod.Situation = _Bare if now["bare"] else situation
        if now["walk"] and "calm_ticks" not in self.__dict__:
            self.calm_ticks, self._calm = False, None   # (every tick walks)
        if now["noop"] and "guards" not in self.__dict__:
            self.guards = {k: (_noop if k in now["noop"] else f) for k, f in GUARDS.items()}
            self.actions = {k: (_noop if k in now["noop"] else f) for k, f in ACTIONS.items()}
            self.__dict__.pop("_walk_of", None)   # (the walks built from the real ones)
            self._calm = None
        if not now["health"]:
            self._health_t = t
        t0 = time.thread_time()
        update_mode(self, t, est)
        acc[0] += time.thread_time() - t0
        acc[1] += 1

    everything = tuple(GUARDS) + tuple(ACTIONS)
    sc = load_scenario("paper-calm")
    res: dict[str, list[float]] = {v: [] for v in VARIANTS}
    Engine._update_mode = timed
    try:
        run_scenario(sc, 3, 5.0, keep_series=False, fidelity="fix")   # warm-up: numba, caches
        for _ in range(repeats):
            for v in VARIANTS:
                now["noop"] = (("watch_surge",) if v == "monitor's look a no-op" else
                               everything if v.startswith(("guards", "  ")) else ())
                now["health"] = v not in ("  and no health check", "  and no Situation")
                SurgeResponseMonitor.update = ((lambda self, t, X, nu, c: None)
                                               if v == "monitor's update cut" else update)
                evasion_mod.surge_step_sonar = ((lambda *a: 0) if v == "monitor's update cut"
                                                else step)
                # (a calm tick runs the engine's look itself, TICK_LOOKS)
                Engine._watch_surge = ((lambda self, t, est: None)
                                       if v == "monitor's look a no-op" else watch)
                now["bare"] = v == "  and no Situation"
                # (the walk's own floor: every tick walks, as the calm would skip it)
                now["walk"] = v not in ("the ladder", "monitor's update cut",
                                        "monitor's look a no-op")
                acc[:] = [0.0, 0]
                run_scenario(sc, 3, duration + FROM_S, keep_series=False, fidelity="fix")
                res[v].append(acc[0] / acc[1] * 1e6)
    finally:
        Engine._update_mode, SurgeResponseMonitor.update = update_mode, update
        evasion_mod.surge_step_sonar, Engine._watch_surge = step, watch
        ladder_mod.Situation = situation
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0,
                    help="simulated s timed a run, after the first 10 (default 60)")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each variant")
    args = ap.parse_args(argv)
    load = os.getloadavg()
    print(f"{os.cpu_count()} CPUs, load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}; "
          f"paper-calm seed 3 --fidelity fix, the ladder from {FROM_S:g} s for "
          f"{args.duration:g} s, {args.repeats} runs of each")
    res = measure(args.duration, args.repeats)
    base = statistics.median(res[VARIANTS[0]])
    for v, runs in res.items():
        m = statistics.median(runs)
        print(f"    {m:6.1f} us/tick  {v:28s} (taken out: {base - m:5.1f})  runs "
              + " ".join(f"{x:.1f}" for x in runs))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
