"""Compile the numba kernels into their on-disk cache before the suite runs (``./dev test``).

A fresh clone has no numba cache: the first test to step the simulator, render a sonar frame
or fit a line compiles its kernels, which takes tens of seconds on a loaded 2-core machine.
Tests that run against a wall clock (a virtual vehicle whose pilot-input timeout is 3 s, a
console waiting for telemetry) then fail for a reason that is not theirs, and with pytest-xdist
two workers would compile the same kernels at once. One short lockstep run of paper-waves
(waves, the 6-DOF RK4, the sonar renderer, detection, fusion, control) compiles them all once,
here (and a second at fix fidelity, for the fix-level sonar's kernels), the two halves in two
processes at once on the 2-core machine (:data:`PARTS`; ``--serial``: one after the other in
this one); afterwards every process loads them from the cache. The compiled laws
(core.control, core.fossen, core.actuator_monitor) are called here too with the argument
types the tests and the simulator's readable helpers give them (a writable M, tuples).
"""
from __future__ import annotations

import time

import numpy as np

from core.clock import run_lockstep, warm_engine
from core.engine import Engine
from sim.scenario import build, load_scenario


def warm_replay() -> None:
    """The replay's run of quiet ticks (tools.replay.quiet_ticks_nb) with a kit's types, on a
    calm SERVOING engine's kit (``load_quiet_runs``: nothing ticked)."""
    from tools.replay import load_quiet_runs
    sim, link, cfg = build(load_scenario("paper-calm"), 1, fidelity="fix")
    eng = Engine(link, cfg)
    eng.command({"op": "arm"})
    run_lockstep(eng, link, 1.0)
    kit = eng.stretch_kit()
    if kit is not None:
        load_quiet_runs(kit)
        eng.end_stretch()


def warm_laws() -> None:
    """The compiled laws with the other argument types they are called with."""
    from core import control, fossen
    from core.actuator_monitor import SurgeResponseMonitor, surge_model_force
    from core.blas import gemv
    model, g = control.NominalModel.from_params(), control.Gains()
    nu, M = np.full(6, 0.1), np.array(model.M)            # M: a writable copy (the simulator's)
    fossen.coriolis_matrix(M, nu), fossen.damping_matrix(model.Dl, model.Dq, nu)
    fossen.restoring_forces(model.W, model.B, (0.0, 0.0, 0.04), (0.0, 0.0, 0.0), 0.1, 0.1)
    model.C(nu), model.D(nu), model.G(0.1, 0.1)
    control.dynamic_control(np.zeros(4), np.zeros(4), nu, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                            model.terms, g.dynamic, 0.35)
    control.dynamic_control((0.1,) * 4, (0.1,) * 4, nu, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                            model.terms, g.dynamic, 0.35)
    v1_d, _ = control.kinematic_control(0.1, 0.1, 0.1, 0.0, 0.0, 0.0, 0.0, g.kinematic)
    control.kinematic_control(0.1, 0.1, 0.1, 0.0, 0.0, 0.0, 0.0, g.kinematic, 0.0)
    control.kinematic_control_rates(v1_d, 0.0, 0.0, 0.0, np.zeros(3), 0.0, g.kinematic)
    control.saturate(np.zeros(4), model.tau_max)
    control.integral_force_at_co(np.zeros(3), 0.0, 0.0, 0.0)
    control.WallFollower(model).step(2.6, 0.0, 0.8, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, dt=0.02)
    control.WallFollower(model).integrate((0.0, 0.0, 0.1), 0.02, (False, False, True))
    surge_model_force(1.0, nu, model.terms)
    SurgeResponseMonitor(model).update(0.0, 1.0, nu, 0.0)   # (its step, surge_step)
    SurgeResponseMonitor(model).warm()                      # (the engine's, surge_step_sonar)
    gemv(M, nu), gemv(M.T, nu)
    from sim.truth import true_wall_state         # the runs' truth (sim.truth.wall_states)
    from sim.world import Wall
    true_wall_state(np.zeros(6), np.zeros(6), Wall())


def warm_stretch() -> None:
    """The engine's compiled quiet tick (core.engine.stretch.quiet_tick_nb) with the kit's
    types: a calm SERVOING run at fix fidelity fed through ``Engine.quiet_tick``."""
    from core.sample_rows import rows_of_samples
    sim, link, cfg = build(load_scenario("paper-calm"), 1, fidelity="fix")
    eng = Engine(link, cfg)
    eng.command({"op": "arm"})
    run_lockstep(eng, link, 1.0)
    rows = np.zeros((16, 8))
    for _ in range(25):
        link.advance(cfg.period_s)
        got = rows_of_samples(link.poll(), rows)
        if got is not None:   # (a tick with a detection: dropped, this is only the warm-up)
            eng.quiet_tick(*got)
    from sim.stretch import run_lockstep as run_stretched   # the driver's compiled loop too
    run_stretched(eng, link, 2.0, stretch=True)
    # a recorded run's stretch tap: its ring writers (core.recording.stretch_tap) on no tick
    from core.recording.stretch_tap import warm
    warm()


def warm_stretch_sim(link) -> None:
    """The simulator's stretch kernels (sim.simulator.sim_tick_nb, send_tau_nb, kit_time_nb;
    sim.link.count_log_nb) on a kit of the link's, as a stretch calls them; the depth port's
    wave head (sim.waves.wave_pressure_head_nb) as the per-period path calls it."""
    from sim.simulator import kit_time_nb, send_tau_nb, sim_tick_nb
    from sim.waves import RegularWave, numpy_sum_nb, wave_pressure_head_nb
    comps = RegularWave(0.15, 1.5, 30.0).realise(None)   # the depth port's wave head, as
    wave_pressure_head_nb(0.0, 0.0, 0.0, 0.5, comps.table(), float(comps.depth_m))  # Python
    numpy_sum_nb(np.zeros(3))                            # calls it (sim.sensors)
    link.poll()
    kit = link.stretch_kit(0.02, deliver=True)
    if kit is not None:
        sim_tick_nb(kit, np.empty((64, 8)))
        kit_time_nb(kit)
        send_tau_nb(kit, np.zeros(4))
        link.sim.stretch_detection(kit)      # (sim.simulator.kit_detection_nb)
        link.count_now(kit)
        link.note_stretch(kit)
    warm_fix_capture(link.sim)


def warm_fix_capture(sim) -> None:
    """The fix-level sonar's compiled capture called on its own, as its tests call it
    (sim.sonar.fixlevel.capture_nb, _beam_products_nb; sim.simulator.sonar_pose_nb)."""
    from sim.simulator import sonar_pose_nb
    from sim.sonar.fixlevel import DET_SIZE, _beam_products_nb, capture_nb
    S = sim.sonar.tables_for(sim.world) if hasattr(sim.sonar, "tables_for") else None
    if S is not None:
        capture_nb(S, sonar_pose_nb(sim.eta, sim.lever_arm), 0.0, np.full(10, 0.5), np.zeros(8),
                   np.empty(DET_SIZE))
    _beam_products_nb(np.ones((2, 2)), np.ones((1, 2)))


def warm_image() -> None:
    """The image path: paper-waves rendered and detected, as a real-time loop warms it; the
    compiled laws with their other argument types; the engine's stretch and the replay's."""
    sim, link, cfg = build(load_scenario("paper-waves"), 1)
    eng = Engine(link, cfg)
    warm_engine(eng)   # the kernels with the types a real-time loop's warm-up calls them with
    eng.command({"op": "arm"})
    run_lockstep(eng, link, 1.5)   # 3 sonar frames at 2 Hz: rendered and detected
    warm_laws()
    warm_stretch()
    warm_replay()


def warm_fix() -> None:
    """The fix-level path and the simulator's stretch kernels."""
    sim, link, cfg = build(load_scenario("tank-circuit"), 1, fidelity="fix")
    eng = Engine(link, cfg)
    eng.command({"op": "arm"})
    run_lockstep(eng, link, 1.0)   # the fix-level sonar's beam geometry (sim/sonar/fixlevel.py)
    sim._near_obstacle(0.0, 0.0)   # the hull's reach test called on its own, as tests call it
    sim.arm()
    sim.set_tau(np.zeros(4))
    sim.tau_command                # the command's clip called on its own (Simulator._settle)
    warm_stretch_sim(link)


#: the two halves, each in a process of its own on the 2-core machine (forked once the tree's
#: jitcache guard has run in the parent), about even: compiled from cold under load 11, CPU
#: s: the image run 27, the laws, the engine's stretch and the replay's 23; the fix-level run
#: 23, the simulator's stretch 14 (one process: 88 s of wall in CI). What they share is
#: compiled by the first to reach it and loaded by the other if it comes later, else compiled
#: twice (numba's cache writes are atomic: a file is replaced whole)
PARTS = (warm_image, warm_fix)


def _timed(part) -> None:
    c0 = time.process_time()
    part()
    print(f"warm_numba: {part.__name__} {time.process_time() - c0:.1f} s of CPU")


def main(argv: list[str]) -> None:
    t0 = time.perf_counter()
    serial = "--serial" in argv
    if serial:
        for part in PARTS:
            part()
    else:
        import multiprocessing as mp
        procs = [mp.get_context("fork").Process(target=_timed, args=(part,), name=part.__name__)
                 for part in PARTS]
        for p in procs:
            p.start()
        for p in procs:
            p.join()
        failed = [p.name for p in procs if p.exitcode != 0]
        if failed:
            raise SystemExit(f"warm_numba: {', '.join(failed)} failed (its traceback above)")
    print(f"warm_numba: kernels compiled or loaded from the cache in {time.perf_counter() - t0:.1f} s"
          f"{' (one process)' if serial else ''}")


if __name__ == "__main__":
    import sys
    main(sys.argv[1:])
