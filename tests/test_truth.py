"""The runs' ground truth (sim.truth) compiled, and the run's block scoring (sim.experiments.run).

The truth a run is scored on is computed a block of ticks at a time by one compiled call
(:func:`sim.truth.wall_states`); these tests hold it to the numpy form it replaced (J1 as an
array, numpy's BLAS products) to the last bit, and the block's closest approach to the least
clearance of every tick, on states drawn at random around walls, a finite wall's ends and a
tank's corners.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from core.fossen import SONAR_LEVER_ARM, J1, wrap
from sim.experiments.run import score_states
from sim.truth import (followed_wall, sonar_xy, true_wall_state, true_wall_state_and_sonar,
                       wall_face, wall_states, LEVER_ARM)
from sim.world import Wall, World


def numpy_truth(eta, nu, wall, r_s=SONAR_LEVER_ARM):
    """The truth as it was computed before it was compiled: J1 an array, numpy's products."""
    R = J1(float(eta[3]), float(eta[4]), float(eta[5]))
    p = R @ np.asarray(r_s, dtype=float)
    psn, pse = float(eta[0]) + float(p[0]), float(eta[1]) + float(p[1])
    v = R @ np.asarray(nu[:3], dtype=float)
    a = math.radians(wall.normal_deg)
    nn, ne = math.cos(a), math.sin(a)
    dist = nn * (wall.point[0] - psn) + ne * (wall.point[1] - pse)
    along = -ne * float(v[0]) + nn * float(v[1])
    return dist, wrap(float(eta[5]) - a), float(eta[2]), along, (psn, pse)


def random_states(rng, n, spread=6.0):
    eta = np.column_stack([rng.uniform(-spread, spread, n), rng.uniform(-spread, spread, n),
                           rng.uniform(0.0, 3.0, n), rng.uniform(-0.4, 0.4, n),
                           rng.uniform(-0.4, 0.4, n), rng.uniform(-math.pi, math.pi, n)])
    nu = rng.normal(0.0, 0.4, (n, 6))
    return eta, nu


TANK = World((Wall((5.0, 0.0), 0.0, 4.0), Wall((0.0, 4.0), 90.0, 5.0),
              Wall((-5.0, 0.0), 180.0, 4.0), Wall((0.0, -4.0), -90.0, 5.0)), 3.0)


def test_compiled_truth_equals_its_numpy_form_to_the_bit():
    rng = np.random.default_rng(25)
    eta, nu = random_states(rng, 2000)
    walls = [Wall((rng.uniform(-3, 3), rng.uniform(-3, 3)), rng.uniform(-180, 180),
                  rng.choice([math.inf, 2.0])) for _ in range(5)]
    X = np.concatenate((eta, nu), axis=1)
    dist, along, sonar = wall_states(X, np.array([wall_face(w) for w in walls]), LEVER_ARM)
    for k in range(2000):
        for i, w in enumerate(walls):
            ref = numpy_truth(eta[k], nu[k], w)
            assert dist[k, i] == ref[0] and along[k, i] == ref[3]
            assert tuple(sonar[k].tolist()) == ref[4]
            if k % 7:
                continue
            assert true_wall_state_and_sonar(eta[k], nu[k], w) == ref
            # the same state as lists of floats, and a lever arm given as a tuple
            assert true_wall_state_and_sonar(eta[k].tolist(), nu[k].tolist(), w,
                                             (0.35, 0.0, 0.1)) == numpy_truth(eta[k], nu[k], w,
                                                                              (0.35, 0.0, 0.1))
        if k % 7 == 0:
            assert sonar_xy(eta[k]).tolist() == list(sonar[k].tolist())


@pytest.mark.parametrize("world", [World((Wall((0.0, 0.0), 0.0, math.inf),), 3.0),
                                   World((Wall((0.0, 0.0), 20.0, 1.5),), 3.0), TANK],
                         ids=["infinite wall", "finite wall 3 m", "tank"])
def test_a_blocks_truth_and_closest_approach_are_every_ticks(world):
    """score_states against the per-tick truth of each state (the wall followed, its x, psi,
    z and ydot) and the least clearance of all of them, found by evaluating every tick."""
    rng = np.random.default_rng(7)
    eta, nu = random_states(rng, 500, spread=4.5)
    walls = world.walls
    faces = np.array([wall_face(w) for w in walls])
    normals = np.array([math.radians(w.normal_deg) for w in walls])
    index = {id(w): i for i, w in enumerate(walls)}
    truth, closest = score_states(np.concatenate((eta, nu), axis=1), world, faces, normals, index)
    least = math.inf
    for k in range(500):
        x, psi, z, yd = true_wall_state(eta[k], nu[k], followed_wall(world, eta[k]))
        assert truth[k].tolist() == [x, math.degrees(psi), z, yd]
        least = min(least, world.clearance(sonar_xy(eta[k])))
    assert closest == least
    # a closest approach already nearer than the block's: kept as it is
    assert score_states(np.concatenate((eta, nu), axis=1), world, faces, normals, index,
                        least / 2)[1] == least / 2


def test_the_closest_approach_past_a_finite_walls_end_is_found():
    """Beyond a finite wall's end the clearance is to the end, further than the wall plane:
    a tick nearer the plane but past the end must not hide the one nearest the wall."""
    world = World((Wall((0.0, 0.0), 0.0, 1.0),), 3.0)   # 2 m of wall, normal north
    r = SONAR_LEVER_ARM[0]
    eta = np.array([[-0.2 - r, 3.0, 1.0, 0.0, 0.0, 0.0],     # 0.2 m off the plane, 2 m past the end
                    [-0.9 - r, 0.0, 1.0, 0.0, 0.0, 0.0]])    # 0.9 m in front of the wall
    faces = np.array([wall_face(world.walls[0])])
    _, closest = score_states(np.concatenate((eta, np.zeros((2, 6))), axis=1), world, faces,
                              np.array([0.0]), {id(world.walls[0]): 0})
    assert closest == pytest.approx(0.9, abs=1e-12)
    assert closest == world.clearance(sonar_xy(eta[1]))


def test_a_runs_truth_closest_approach_and_fix_errors_are_each_ticks_own(monkeypatch):
    """150 s of the tank circuit at fix fidelity (7500 ticks: fifteen blocks of ROW_BLOCK
    scored, the recent poses moved round the run's ring of states after each; a corner at
    139 s, so the wall scored changes): every tick's x, psi, z and ydot in the series are true_wall_state's of the state
    the simulator had after that tick, the closest approach the least clearance of them all,
    and the worst fix errors those of every accepted fix against the pose of the tick nearest
    its capture among the last 100 (the reference keeps its own copies, one tick at a time)."""
    import collections

    import sim.experiments.run as run_mod
    from sim.scenario import load_scenario
    built, ticks, fixes = [], [], []
    build, lockstep = run_mod.build, run_mod.run_lockstep

    def recording_build(*a, **k):
        built.append(build(*a, **k))
        return built[-1]

    def recording_lockstep(engine, link, dur, on_tick, *_):
        # (every tick per tick: the ticks' poses taken after each; the stretch's switch and
        # figures, the run's further arguments, are not this per-tick lockstep's)
        seen = [engine.fixes_accepted]

        def tick(eng):
            on_tick(eng)
            sim = built[0][0]
            ticks.append((eng.t, sim.eta, sim.nu))
            if eng.fixes_accepted != seen[0]:
                seen[0] = eng.fixes_accepted
                fixes.append((eng.last_fix, len(ticks)))
        return lockstep(engine, link, dur, tick)
    looked_up = []       # the poses the run's fix checks scored a fix at (one-row calls)

    def recording_wall_states(X, faces, r_s):
        if X.shape[0] == 1:
            looked_up.append(X[0, :6].tolist())
        return wall_states(X, faces, r_s)
    monkeypatch.setattr(run_mod, "build", recording_build)
    monkeypatch.setattr(run_mod, "run_lockstep", recording_lockstep)
    monkeypatch.setattr(run_mod, "wall_states", recording_wall_states)
    out = run_mod.run_scenario(load_scenario("tank-circuit"), 1, 150.0, fidelity="fix")
    s, series = out["summary"], out["series"]
    world = built[0][0].world
    assert len(ticks) == series.shape[0] == 7500 and s["corners_turned"] == 1
    least = math.inf
    for i, (t, eta, nu) in enumerate(ticks):
        x, psi, z, yd = true_wall_state(eta, nu, followed_wall(world, eta))
        assert series[i, [1, 4, 7, 10]].tolist() == [x, math.degrees(psi), z, yd], i
        least = min(least, world.clearance(sonar_xy(eta)))
    assert s["closest_wall_m"] == least
    worst, poses = [0.0, 0.0], []
    for fix, upto in fixes:
        recent = collections.deque(ticks[:upto], maxlen=100)
        ts = np.array([p[0] for p in recent])
        eta = recent[int(np.argmin(np.abs(ts - fix.t)))][1]
        poses.append(eta.tolist())
        best = None
        for w in world.walls:
            tx, tpsi, _, _ = true_wall_state(eta, np.zeros(6), w)
            if tx > 0.0:
                e = (abs(fix.x - tx), abs(math.degrees(wrap(fix.psi - tpsi))))
                if best is None or e[0] / 0.1 + e[1] / 3.0 < best[0] / 0.1 + best[1] / 3.0:
                    best = e
        if best is not None:
            worst = [max(worst[0], best[0]), max(worst[1], best[1])]
    assert len(fixes) > 250 and worst[0] > 0.0
    assert looked_up == poses        # each fix at the pose of the tick nearest its capture
    assert [s["fix_error_max_m"], s["fix_error_max_deg"]] == worst
