"""Which modes the mode ladder's walked ticks are in over a campaign's runs.

    .venv/bin/python bench/bench_ladder_walks.py [--runs 20] [--duration 300] [--scenario paper-waves]
                                                 [--fidelity fix] [--seed 0] [--json OUT]

Runs ``sonarservo campaign SCENARIO --runs N --duration D --fidelity F --seed S``'s runs one
after the other in this process (as ``--jobs 1``) and counts, by the mode the tick starts
in, the ticks of the mode ladder (``ModeLadder._update_mode``) and those that walked
(``ModeLadder._walk_tick``: no calm held, :class:`core.engine.machine.Calm`), and the
ladder's CPU time a tick in each mode (``time.thread_time`` around ``_update_mode``: each
figure carries its timer's ~1-2 us). Prints a table: each mode's ticks, its walked ticks, the
share of its own ticks walked and its share of all the walked ticks, largest first, and its
ladder's CPU us a tick; then the runs' CPU (``cpu_time_s``, the loop's, timers included).
``--json`` keeps the counts and each run's row (compare two trees' outcomes with it). To
measure another tree, copy this script into it (it imports the tree it sits in).

    .venv/bin/python bench/bench_ladder_walks.py --cases [--repeats 3]

instead flies six runs that sit in the modes the campaign walks in, at fix fidelity in
lockstep (as tests/test_ladder_calm.py does): ``stop`` at 2 s (FAILSAFE latched, disarmed),
the DVL's lock lost at 4 s (FAILSAFE latched, armed), x_d 1.1 m at 6 s in waves and a
current (TOO NEAR backing off), a sonar blackout with the lost-wall FAILSAFE's action zero
(FAILSAFE guarding, then holding off), the surge thruster stuck (TOO NEAR's evasion) and an
8 m wall travelled to its end (WALL END), and prints the ladder's CPU us a tick by mode, the
best of ``--repeats``.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


#: --cases: name -> (scenario, current (m/s, towards deg), faults, seed, duration s,
#: commands by tick, EngineConfig keys[, the scenario's tables' keys replaced])
CASES = {
    "stop at 2 s": ("paper-calm", (0.1, 90.0), [], 1, 60.0, {100: {"op": "stop"}}, {}),
    "DVL lost at 4 s": ("paper-calm", (0.2, 90.0), [{"kind": "dvl_lock_loss", "start_s": 4.0,
                                                     "duration_s": 60.0}], 4, 60.0, {}, {}),
    "x_d 1.1 m at 6 s": ("paper-waves", (0.2, 90.0), [], 2, 60.0,
                         {300: {"op": "set", "key": "x_d", "value": 1.1}}, {}),
    "lost-wall FAILSAFE zero": ("paper-calm", (0.3, 0.0), [{"kind": "sonar_blackout",
                                                           "start_s": 6.0, "duration_s": 60.0}],
                                2, 60.0, {}, {"lost_hold_s": 2.0, "lost_failsafe_s": 4.0,
                                              "failsafe_action": "zero"}),
    "surge stuck": ("paper-calm", (0.1, 90.0), [{"kind": "thruster", "axis": "X", "mode": "stuck",
                                                 "start_s": 0.5, "duration_s": 20.0}], 1, 25.0,
                    {}, {}),
    "an 8 m wall's end": ("wall-end", (0.1, 90.0), [], 1, 60.0, {}, {},
                          {"world": {"length_m": 8.0}, "setpoint": {"ydot_d": 0.2, "x_d": 2.5},
                           "initial": {"x": 2.6, "psi_deg": 0.0}}),
}


def cases(repeats: int) -> None:
    """``--cases``: the ladder's CPU us a tick by mode in each of :data:`CASES`."""
    import tomllib
    from dataclasses import replace

    from core.clock import run_lockstep
    from core.engine import Engine
    from core.engine.ladder import ModeLadder
    from sim.experiments.campaign import to_toml
    from sim.scenario import BUILTINS, build, parse_scenario

    cpu: Counter = Counter()
    ticks: Counter = Counter()
    update, clock = ModeLadder._update_mode, time.thread_time

    def timed(self, t, est):
        mode = self.mode_state.mode
        c0 = clock()
        update(self, t, est)
        cpu[mode] += clock() - c0
        ticks[mode] += 1

    ModeLadder._update_mode = timed
    for name, (base, current, faults, seed, duration, commands, config, *tables) in CASES.items():
        data = tomllib.loads(BUILTINS[base])
        data["current"] = {"speed_mps": current[0], "direction_deg": current[1]}
        data["faults"] = faults
        for table, keys in (tables[0] if tables else {}).items():
            data.setdefault(table, {}).update(keys)
            data.pop("schedule", None)
        sc = parse_scenario(to_toml(data), "case", name)
        best: dict = {}
        for _ in range(repeats):
            _, link, cfg = build(sc, seed, fidelity="fix")
            eng = Engine(link, replace(cfg, **config))
            eng.command({"op": "arm"})
            n = [0]

            def on_tick(e) -> None:
                if link.faults is not None:
                    link.faults.on_tick(e, e.t)
                n[0] += 1
                if n[0] in commands:
                    e.command(commands[n[0]])

            cpu.clear()
            ticks.clear()
            run_lockstep(eng, link, duration, on_tick)
            for mode in ticks:
                best[mode] = min(best.get(mode, math.inf), 1e6 * cpu[mode] / ticks[mode])
        print(f"{name:<24} " + ", ".join(f"{m} {ticks[m]} ticks {best[m]:.1f} us"
                                         for m in ticks))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--scenario", default="paper-waves")
    ap.add_argument("--fidelity", default="fix")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="write the counts and the runs' rows here")
    ap.add_argument("--cases", action="store_true", help="the ladder's CPU by mode in CASES")
    ap.add_argument("--repeats", type=int, default=3, help="--cases: runs of each, best kept")
    args = ap.parse_args(argv)
    if args.cases:
        cases(args.repeats)
        return 0

    from core.engine.ladder import ModeLadder
    from sim.experiments import campaign
    from sim.scenario import BUILTINS

    ticks: Counter = Counter()
    walks: Counter = Counter()
    cpu: Counter = Counter()
    update, walk = ModeLadder._update_mode, ModeLadder._walk_tick
    clock = time.thread_time

    def counted_update(self, t, est):
        mode = str(self.mode_state.mode)
        ticks[mode] += 1
        c0 = clock()
        update(self, t, est)
        cpu[mode] += clock() - c0

    def counted_walk(self, t, est, link_problem, looked):
        walks[str(self.mode_state.mode)] += 1
        return walk(self, t, est, link_problem, looked)

    ModeLadder._update_mode, ModeLadder._walk_tick = counted_update, counted_walk
    base = BUILTINS[args.scenario]
    rows = []
    for i in range(args.runs):
        text = campaign.run_text(base, args.scenario, args.seed, i, args.duration)
        rows.append(campaign.run_task((i, text, "SERVOING", args.fidelity)))
    n_ticks, n_walks = sum(ticks.values()), sum(walks.values())
    print(f"{args.runs} runs of {args.scenario} ({args.duration:g} s, {args.fidelity}): "
          f"{n_ticks} ladder ticks, {n_walks} walked ({100 * n_walks / max(n_ticks, 1):.1f} %)")
    print(f"{'mode':<10} {'ticks':>8} {'walked':>8} {'walked of its ticks':>20} {'of all walks':>13}"
          f" {'ladder us a tick':>17}")
    for mode, w in sorted(walks.items(), key=lambda kv: -kv[1]) + [
            (m, 0) for m in ticks if m not in walks]:
        print(f"{mode:<10} {ticks[mode]:>8} {w:>8} {100 * w / max(ticks[mode], 1):>19.1f}% "
              f"{100 * w / max(n_walks, 1):>12.1f}% {1e6 * cpu[mode] / max(ticks[mode], 1):>17.1f}")
    run_cpu = [r["cpu_time_s"] for r in rows]
    print(f"runs' CPU {sum(run_cpu):.2f} s ({sum(run_cpu) / len(run_cpu):.3f} s a run)")
    if args.json:
        Path(args.json).write_text(json.dumps({"ticks": ticks, "walks": walks, "cpu_s": cpu,
                                               "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
