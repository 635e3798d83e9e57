"""The closed loop's budget per simulated second, part by part (``sonarservo run`` as it runs).

    .venv/bin/python bench/bench_budget.py [--scenario paper-calm] [--duration 60] [--repeats 3]
                                           [--fidelity image|fix] [--calls]

One process runs the scenario with :func:`sim.experiments.run.run_scenario` (the loop of
``sonarservo run``: lockstep simulator, engine, the run's per-tick bookkeeping and scoring),
with each part's entry point wrapped by a timer on the CPU clock of this thread
(``time.thread_time``, free of other processes' load; what a timed call costs its caller
beyond the call is calibrated on a no-op and taken off the caller):

* dynamics: the RK4 ticks (``sim.dynamics.rk4_ticks_nb``, numba: the physics ticks of one
  ``Simulator.step`` and the hull's reach test; an older tree: ``VehicleModel.step``) and
  the hull contact check; where the step is one compiled call with the sensors' kernel
  (``sim.simulator.step_ticks_nb``) that call, the sensors' kernel in it;
* sensors: ``SensorSuite.sample_ticks`` (DVL, gyro, attitude, depth: a step's ticks in one
  call; an older tree: ``sample_ms`` or ``sample`` a physics tick), and after the compiled
  step ``SensorSuite.samples_after`` (the sample objects);
* images: ``SonarRenderer.render`` (speckle, geometry, quantisation) and the frame's truth;
  at ``--fidelity fix`` the fix-level sonar's ``FixLevelSonar.render`` in its place (its beam
  geometry and draws, printed as "fix sonar");
* simulator other: the rest of ``SimLink.advance`` / ``poll`` / ``send_tau`` (``set_tau``,
  the link's bookkeeping);
* detection: ``Engine._process_frame`` (mount correction, the detector, the fix's fusion);
* engine: the rest of ``Engine.tick`` (intake, fusion, mode ladder, control, tuning);
* bookkeeping: the run's ``on_tick`` (scoring on the true state, the series, the checks).

Everything is CPU ms per simulated second (= us per 50 Hz tick x 50 / 1000), the median of
``--repeats`` runs; the loop's own ``realtime_factor_cpu`` is printed with it. The load
average is printed: on this shared 2-core machine the CPU figures move less than the wall
ones, but they still move with cache and frequency contention.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import core.clock  # noqa: E402
import sim.experiments.run as run_mod  # noqa: E402
from core.engine import Engine  # noqa: E402
from sim import dynamics, simulator as sim_mod  # noqa: E402
from sim.link import SimLink  # noqa: E402
from sim.scenario import load_scenario  # noqa: E402
from sim.sensors import SensorSuite  # noqa: E402
from sim.sonar.renderer import SonarRenderer  # noqa: E402

try:    # an older tree has no fix fidelity
    from sim.sonar.fixlevel import FixLevelSonar  # noqa: E402
except ImportError:
    FixLevelSonar = None

PARTS = ("dynamics", "sensors", "images", "simulator other", "detection", "engine", "bookkeeping")


class Clock:
    """Nested CPU-time accounting: a part's time excludes the parts timed inside it."""

    def __init__(self, overhead: float = 0.0):
        self.acc = dict.fromkeys(PARTS + ("simulator", "tick"), 0.0)
        self.calls = dict.fromkeys(PARTS + ("simulator", "tick"), 0)
        self.stack: list[list] = []
        #: CPU s a timed call costs its caller beyond the call itself (calibrated)
        self.overhead = overhead

    def wrap(self, part: str, f):
        tc = time.thread_time
        acc, stack = self.acc, self.stack

        calls, over = self.calls, self

        def timed(*a, **kw):
            frame = [part, 0.0]
            stack.append(frame)
            t0 = tc()
            try:
                return f(*a, **kw)
            finally:
                dt = tc() - t0
                stack.pop()
                acc[part] += dt - frame[1]
                calls[part] += 1
                if stack:   # the caller is charged the call and the timer's own cost
                    stack[-1][1] += dt + over.overhead
        return timed


def calibrate(n: int = 200_000) -> float:
    """CPU s that timing one call adds to its caller: a timed no-op inside a timed loop."""
    def noop():
        return None
    tc = time.thread_time
    best = []
    for _ in range(3):
        clk = Clock()
        f = clk.wrap("engine", noop)
        t0 = tc()
        for _ in range(n):
            f()
        t1 = tc()
        for _ in range(n):
            noop()
        t2 = tc()
        best.append(((t1 - t0) - (t2 - t1)) / n)
    return statistics.median(best)


def one(sc, seed: int, duration: float, overhead: float, fidelity: str = "image"
        ) -> tuple[dict, dict]:
    clk = Clock(overhead)
    saved = []

    def patch(obj, name, part):
        saved.append((obj, name, getattr(obj, name)))
        setattr(obj, name, clk.wrap(part, getattr(obj, name)))

    if hasattr(sim_mod, "step_ticks_nb"):   # a step's ticks and its sensors' kernel in one call
        patch(sim_mod, "step_ticks_nb", "dynamics")
    if hasattr(sim_mod, "rk4_ticks_nb"):   # the ticks of one step in one compiled call
        patch(sim_mod, "rk4_ticks_nb", "dynamics")
    else:
        patch(dynamics.VehicleModel, "step", "dynamics")
    patch(sim_mod, "hull_contact", "dynamics")
    # the simulator's call (sample_ticks, once a step; an older tree: sample_ms or sample),
    # and after the compiled step's own sensors' kernel the sample objects (samples_after)
    patch(SensorSuite, next(f for f in ("sample_ticks", "sample_ms", "sample")
                            if hasattr(SensorSuite, f)), "sensors")
    if hasattr(SensorSuite, "samples_after"):
        patch(SensorSuite, "samples_after", "sensors")
    patch(SonarRenderer, "render", "images")
    if FixLevelSonar is not None:
        patch(FixLevelSonar, "render", "images")
    patch(SimLink, "advance", "simulator")
    patch(SimLink, "poll", "simulator")
    patch(SimLink, "send_tau", "simulator")
    patch(Engine, "_process_frame", "detection")
    patch(Engine, "tick", "tick")
    lockstep = core.clock.run_lockstep

    def run_lockstep(engine, link, dur, on_tick=None):
        return lockstep(engine, link, dur, clk.wrap("bookkeeping", on_tick) if on_tick else None)
    saved.append((run_mod, "run_lockstep", run_mod.run_lockstep))
    run_mod.run_lockstep = run_lockstep
    try:
        kw = {} if fidelity == "image" else {"fidelity": fidelity}
        s = run_mod.run_scenario(sc, seed, duration, keep_series=False, **kw)["summary"]
    finally:
        for obj, name, f in reversed(saved):
            setattr(obj, name, f)
    a = clk.acc
    a["simulator other"] += a.pop("simulator")
    a["engine"] += a.pop("tick")
    n = clk.calls
    n["simulator other"] += n.pop("simulator")
    n["engine"] += n.pop("tick")
    s["calls"] = {k: v / duration for k, v in n.items()}
    return {k: v * 1e3 / duration for k, v in a.items()}, s


def per_call(sc, seed: int, repeats: int = 3, n: int = 20_000) -> list[tuple[str, float]]:
    """CPU us per call of the simulator side's per-tick functions, on a warm state (500 ticks
    of the run in), best of ``repeats`` timeit runs of ``n`` calls on the CPU clock."""
    import timeit
    import numpy as np
    from sim.scenario import build
    from sim.truth import sonar_xy, true_wall_state
    from sim.world import hull_contact
    sim, link, cfg = build(sc, seed)
    eng = Engine(link, cfg)
    eng.command({"op": "arm"})
    for _ in range(500):
        link.advance(cfg.period_s)
        eng.tick()
    w, eta, nu, tau = sim.world, sim.eta, sim.nu, np.array(eng.tau, dtype=float)
    suite = sim.sensors
    t_ms = [int(round(sim.t * 1000.0))]
    x = sim._model.x[0:12].tolist()

    def sensors():   # one physics tick's call (the clock moved on 10 ms: the gyro is due)
        t_ms[0] += 10
        suite.sample(t_ms[0] / 1000.0, x[0:6], x[6:12], w)

    def sensors_ms():   # the simulator's own call
        t_ms[0] += 10
        suite.sample_ms(t_ms[0], x[0:6], x[6:12], w)
    tests = {
        "SensorSuite.sample (10 ms on)": sensors,
        "SensorSuite.sample_ms (10 ms on)": sensors_ms,
        "Simulator.set_tau": lambda: sim.set_tau(tau),
        "hull_contact": lambda: hull_contact(w, sim._model.x),
        "true_wall_state": lambda: true_wall_state(eta, nu, w.walls[0]),
        "sonar_xy": lambda: sonar_xy(eta),
        "world.clearance(sonar_xy(eta))": lambda: w.clearance(sonar_xy(eta)),
    }
    if hasattr(suite, "sample_ticks"):   # the simulator's own call: a step's two ticks
        rows, dt_ms = np.array([x, x]), sim.dt_ms

        def sensors_step():
            t_ms[0] += 2 * dt_ms
            suite.sample_ticks(t_ms[0] // dt_ms - 1, dt_ms, rows, w)
        tests["SensorSuite.sample_ticks (a 20 ms step)"] = sensors_step
    model = sim._model
    buf, k0 = model._buf.copy(), model.k
    tests["RK4 step (the scenario's waves)"] = lambda: dynamics.rk4_advance_nb(buf, model.Wv, k0, 1)
    out = [(k, min(timeit.repeat(f, number=n, repeat=repeats, timer=time.process_time)) / n * 1e6)
           for k, f in tests.items()]
    if FixLevelSonar is not None:   # the fix-level sonar's ping, on the same state
        from sim.sonar.fixlevel import beam_walls, wall_arrays
        fsim, _, _ = build(sc, seed, "fix")
        son, pose = fsim.sonar, sim.sonar_pose()
        k, arrays = son._range_read, wall_arrays(w)
        geometry = {
            "FixLevelSonar.render (a ping)": lambda: son.render(sim.t, pose, w),
            "its beam geometry (beam_walls)": lambda: beam_walls(
                pose[:2], float(pose[5]) + son._mount_yaw, w, son.bearings,
                son.min_range_m / k, son._r_max / k, arrays),
        }
        for name, f in geometry.items():
            out.append((name, min(timeit.repeat(f, number=n // 10, repeat=repeats,
                                                timer=time.process_time)) / (n // 10) * 1e6))
    for fidelity in ("image", "fix") if FixLevelSonar is not None else ("image",):
        out.append((f"the simulator's tick, {fidelity}", loop_tick(sc, seed, fidelity, repeats)))
    out.append(("SimLink.health, as the engine asks it (fix)", loop_health(sc, seed, repeats)))
    return out


def loop_health(sc, seed: int, repeats: int = 3, ticks: int = 5000) -> float:
    """CPU us of one ``SimLink.health`` call as the engine asks it in the closed loop at fix
    fidelity (a few times a simulated second: its samples counted then, its caches cold), best
    of ``repeats`` runs of ``ticks`` ticks after 500."""
    from sim.scenario import build
    tc = time.thread_time
    best = []
    for _ in range(repeats):
        sim, link, cfg = build(sc, seed, "fix")
        eng = Engine(link, cfg)
        eng.command({"op": "arm"})
        for _ in range(500):
            link.advance(cfg.period_s)
            eng.tick()
        acc, health = [0.0, 0], link.health

        def timed_health():
            t0 = tc()
            h = health()
            acc[0] += tc() - t0
            acc[1] += 1
            return h
        link.health = timed_health
        for _ in range(ticks):
            link.advance(cfg.period_s)
            eng.tick()
        best.append(acc[0] / max(acc[1], 1) * 1e6)
    return min(best)


def loop_tick(sc, seed: int, fidelity: str, repeats: int = 3, ticks: int = 1500) -> float:
    """CPU us of the simulator's side of one 50 Hz tick in the closed loop (``SimLink.advance``
    of one period: physics, contact, sensors, the sonar; and ``send_tau``), the engine
    ticking in between untimed; best of ``repeats`` runs of ``ticks`` ticks after 500."""
    from sim.scenario import build
    tc = time.thread_time
    best = []
    for _ in range(repeats):
        sim, link, cfg = build(sc, seed, fidelity) if fidelity != "image" else build(sc, seed)
        eng = Engine(link, cfg)
        eng.command({"op": "arm"})
        for _ in range(500):
            link.advance(cfg.period_s)
            eng.tick()
        acc = [0.0]
        send = link.send_tau

        def timed_send(tau):
            t0 = tc()
            send(tau)
            acc[0] += tc() - t0
        link.send_tau = timed_send
        for _ in range(ticks):
            t0 = tc()
            link.advance(cfg.period_s)
            acc[0] += tc() - t0
            eng.tick()
        best.append(acc[0] / ticks * 1e6)
    return min(best)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="paper-calm")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--fidelity", choices=("image", "fix"), default="image",
                    help="the sonar's fidelity (fix: the fix-level sonar in the images' place)")
    ap.add_argument("--calls", action="store_true", help="also CPU us per call of the per-tick functions")
    args = ap.parse_args(argv)
    sc = load_scenario(args.scenario)
    if args.calls:
        for name, us in per_call(sc, args.seed):
            print(f"  {name:34s} {us:7.2f} us CPU per call")
    kw = {} if args.fidelity == "image" else {"fidelity": args.fidelity}
    run_mod.run_scenario(sc, args.seed, 2.0, keep_series=False, **kw)   # warm-up (numba cache, first frame)
    overhead = calibrate()
    runs, rts = [], []
    for _ in range(args.repeats):
        r, s = one(sc, args.seed, args.duration, overhead, args.fidelity)
        runs.append(r)
        rts.append(s["realtime_factor_cpu"])
    calls = s["calls"]
    load = os.getloadavg()
    med = {k: statistics.median(r[k] for r in runs) for k in PARTS}
    total = sum(med.values())
    print(f"{args.scenario} seed {args.seed}, {args.fidelity} fidelity, {args.duration:g} s simulated, median of {args.repeats} "
          f"(timers on); load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f} on {os.cpu_count()} CPUs")
    print(f"  each timed call costs its caller {overhead * 1e6:.2f} us (calibrated, taken off the caller)")
    print(f"  {'part':16s} {'CPU ms / sim s':>15s} {'us / 50 Hz tick':>16s} {'share':>6s} {'timed calls / sim s':>20s}")
    for k in PARTS:
        label = "fix sonar" if k == "images" and args.fidelity == "fix" else k
        print(f"  {label:16s} {med[k]:15.3f} {med[k] * 20:16.1f} {med[k] / total * 100:5.0f} % {calls[k]:20.0f}")
    print(f"  {'total':16s} {total:15.3f} {total * 20:16.1f}   = {1000.0 / total:.0f}x real time "
          f"on the CPU clock (timers on)")
    print(f"  the run's own realtime_factor_cpu (timers on): median {statistics.median(rts):.0f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
