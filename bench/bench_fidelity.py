"""Benchmark of the sonar's two fidelities (``--fidelity image|fix``, sim.sonar.fixlevel).

    .venv/bin/python bench/bench_fidelity.py [--repeats N] [--duration S] [--pings N]

Measures, in one process, interleaved so that machine load hits both alike:

* the loop of ``sonarservo run paper-calm --seed 3`` (its own ``realtime_factor`` and
  ``realtime_factor_cpu``: the lockstep loop, not the process start) at image and at fix
  fidelity, medians of ``--repeats`` runs, and their ratio;
* one ping: the renderer and the detector (image) against the fix-level sonar and the
  detector's judging of its detection (fix), CPU microseconds per ping;
* the share of the loop's ticks run in stretches (:mod:`sim.stretch`; ``SONARSERVO_STRETCH=0``
  in the environment runs the per-tick path: the figures of the tree before it) and the
  reasons the others ran per tick;
* where the fix-fidelity loop's time goes: a cProfile of one run on this thread's CPU clock
  (``time.thread_time``), the cumulative time of the engine's tick and its parts, the
  simulator's step and its parts, the run's per-tick bookkeeping (``on_tick``, with the
  scoring of each block of ticks it hands on), as shares of the profiled loop (the
  profiler's overhead inflates the many small calls; the shares, not the seconds, are the
  figure).

A warm-up run first pays numba's JIT compilation (run ``tests/warm_numba.py`` once in a fresh
clone). Timings on a shared machine are noisy: compare the ratios; the CPU figures are less
sensitive to other processes than the wall-time ones.
"""
from __future__ import annotations

import argparse
import cProfile
import math
import os
import pstats
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from core.detect import DetectorConfig, WallDetector  # noqa: E402
from sim.experiments.run import run_scenario  # noqa: E402
from sim.scenario import load_scenario  # noqa: E402
from sim.sonar import SonarConfig, SonarRenderer  # noqa: E402
from sim.sonar.fixlevel import FixLevelSonar  # noqa: E402
from sim.world import Wall, World  # noqa: E402

#: (label, function key in the profile) for the breakdown, key = (file suffix, function name
#: or names: the simulator calls the sensors' ``sample_ticks`` once a step, older trees
#: ``sample_ms`` or ``sample`` once a physics tick)
PARTS = (("engine tick", ("core/engine/__init__.py", "tick")),
         ("  control law", ("core/engine/laws.py", "_control")),
         ("  mode ladder", ("core/engine/ladder.py", "_update_mode")),
         ("  fusion propagate", ("core/fusion.py", "propagate")),
         ("  surge monitor", ("core/engine/evasion.py", "_watch_surge")),
         ("  tuning journal", ("core/tuning.py", "on_tick")),
         ("  judge / detect", ("core/engine/__init__.py", "_process_frame")),
         ("simulator advance", ("sim/link.py", "advance")),
         ("  dynamics (RK4)", ("sim/dynamics.py", "step")),
         ("  sensors", ("sim/sensors.py", ("sample", "sample_ms", "sample_ticks"))),
         ("  sonar (fix-level)", ("sim/sonar/fixlevel.py", "render")),
         ("  sonar (renderer)", ("sim/sonar/renderer.py", "render")),
         ("run bookkeeping (on_tick)", ("sim/experiments/run.py", "on_tick")),
         ("run bookkeeping (on_stretch)", ("sim/experiments/run.py", "on_stretch")),
         ("stretch events (health, fix)", ("sim/stretch.py", ("_event_work", "_event_tick"))),
         ("  engine's event work", ("core/engine/stretch.py", ("stretch_health", "stretch_fix"))),
         ("stretch ends: note_stretch", ("sim/link.py", "note_stretch")),
         ("  engine end_stretch", ("core/engine/stretch.py", "end_stretch")),
         ("  sim stretch_kit", ("sim/link.py", "stretch_kit")))


#: each fidelity's last loop's ``stretch`` (sim.stretch: the share of ticks in stretches)
STRETCH: dict[str, dict] = {}


def loop(sc, fidelity: str, duration: float) -> tuple[float, float]:
    s = run_scenario(sc, 3, duration, keep_series=False, fidelity=fidelity)["summary"]
    STRETCH[fidelity] = s.get("stretch", {})
    return s["realtime_factor"], s["realtime_factor_cpu"]


def ping_cost(n: int) -> dict[str, float]:
    """CPU us per ping, image (render + detect) and fix (draw + judge), 2.5 m off, 10 deg."""
    world = World((Wall((0.0, 0.0), 0.0, 15.0),), 4.0)
    cfg = SonarConfig(rate_hz=2.0, range_max=8.0, bin_m=0.02)
    eta = np.array([-2.5, 0.0, 0.75, 0.0, 0.0, math.radians(10.0)])
    out = {}
    for kind in ("image", "fix"):
        son = (SonarRenderer(cfg, np.random.default_rng(1)) if kind == "image"
               else FixLevelSonar(cfg, np.random.default_rng(1)))
        det = WallDetector(DetectorConfig(min_range_m=0.8), compare_fits=False)
        for _ in range(10):
            son.render(0.0, eta, world)
        c0 = time.process_time()
        for _ in range(n):
            got = son.render(0.0, eta, world)
            det.reset()
            det.detect(got, (2.5, 0.17)) if kind == "image" else det.judge(got, (2.5, 0.17))
        out[kind] = (time.process_time() - c0) / n * 1e6
    return out


def breakdown(sc, duration: float) -> tuple[list[tuple[str, float]], float]:
    """The fix loop's parts' shares (:data:`PARTS`) and the Python calls it made per
    simulated second (the profiled loop's, every function call counted)."""
    pr = cProfile.Profile(time.thread_time)   # this thread's CPU: other processes' load not charged
    pr.enable()
    run_scenario(sc, 3, duration, keep_series=False, fidelity="fix")
    pr.disable()
    st = pstats.Stats(pr).stats
    loop_key = max((k for k in st if k[0].endswith(("core/clock.py", "sim/stretch.py"))
                    and k[2] == "run_lockstep"), key=lambda k: st[k][3])
    total = max(v[3] for k, v in st.items()   # (sim.stretch's loop, or core.clock's per tick)
                if k[0].endswith(("core/clock.py", "sim/stretch.py")) and k[2] == "run_lockstep")
    rows = []
    for label, (suffix, name) in PARTS:
        names = (name,) if isinstance(name, str) else name
        cum = sum(v[3] for k, v in st.items() if k[0].endswith(suffix) and k[2] in names)
        rows.append((label, cum / total))
    return rows, _calls_under(st, loop_key) / duration


def _calls_under(st: dict, key: tuple) -> int:
    """The calls made inside ``key``'s function (pstats' callers graph walked down from it:
    each function's calls from callers inside it; a function called from both inside and out
    counts only its inside calls)."""
    inside, todo = {key}, [key]
    callees: dict = {}
    for k, v in st.items():
        for caller in v[4]:
            callees.setdefault(caller, []).append(k)
    while todo:
        for k in callees.get(todo.pop(), ()):
            if k not in inside:
                inside.add(k)
                todo.append(k)
    return sum(sum(c[1] for caller, c in st[k][4].items() if caller in inside)
               for k in inside if k != key)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--pings", type=int, default=300)
    a = ap.parse_args()
    sc = load_scenario("paper-calm")
    loop(sc, "image", 10.0)
    loop(sc, "fix", 10.0)
    res: dict[str, list[tuple[float, float]]] = {"image": [], "fix": []}
    for _ in range(a.repeats):
        for fid in ("image", "fix"):
            res[fid].append(loop(sc, fid, a.duration))
    print(f"loop of run paper-calm --seed 3 --duration {a.duration:g}, median of {a.repeats} "
          f"(x real time: wall, CPU)")
    med = {}
    for fid, xs in res.items():
        med[fid] = (statistics.median(x[0] for x in xs), statistics.median(x[1] for x in xs))
        print(f"  {fid:<5}  {med[fid][0]:7.1f}x  {med[fid][1]:7.1f}x CPU")
    print(f"  fix / image: {med['fix'][0] / med['image'][0]:.2f} (wall), "
          f"{med['fix'][1] / med['image'][1]:.2f} (CPU)")
    for fid, st in STRETCH.items():
        if st:
            print(f"  {fid:<5}  {st['share'] * 100:5.1f} % of ticks in {st['stretches']} stretches "
                  f"({st['stretches'] / a.duration:.2f} a simulated second); "
                  f"per tick: {st['python_ticks']}; breaks: {st['breaks']}")
    pc = ping_cost(a.pings)
    print(f"one ping, CPU: image (render + detect) {pc['image']:.0f} us, fix (draw + judge) "
          f"{pc['fix']:.0f} us: {pc['image'] / pc['fix']:.1f}x; at 2 Hz "
          f"{2 * pc['image'] / 1000:.2f} vs {2 * pc['fix'] / 1000:.2f} ms per simulated second")
    print("where the fix-fidelity loop's time goes (cProfile, share of the loop):")
    rows, calls = breakdown(sc, a.duration)
    for label, share in rows:
        print(f"  {label:<28} {share * 100:5.1f} %")
    print(f"  Python calls in the loop: {calls:.0f} a simulated second")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
