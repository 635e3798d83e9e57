"""WALL END holds its station along the wall against a current (core.engine.perception
``_hold_station``): the campaign's failures #841 #941 #890 #394 #96 saw a true wall end, went
to WALL END and drifted 4-8 m past it in the current, to a true LOST WALL off the wall's end.

A 6 m wall (the start at its far end: the end 6 m ahead), the paper's waves, 0.05 m/s along the wall and a
current along it of 0.1 and 0.2 m/s, towards the end and away from it (:func:`scenario`), at
fix fidelity: once tick by tick (``Engine.tick``), once through the compiled stretch
(``Engine.quiet_tick`` between the frames), the two the same tick for tick. After WALL END's
first 30 s the sonar holds within 0.5 m of the hold point (the end 1.3 m ahead), never nearer
than 1 m to the wall, never in LOST WALL (session 17: worst 0.21-0.48 m; session 18, the speed
loop's integrator beyond its band in a current and the station's gain k_x / (4 tau_v):
0.14-0.21 m tick by tick, seed 3).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from flights import Polled, quiet_step
from core.engine import Engine
from core.engine.perception import WALL_END_HOLD_I_MAX_MPS
from core.engine.config import WALL_END_HOLD_INSIDE_M
from core.modes import LOST_WALL, WALL_END
from sim.scenario import PAPER_WAVES, build, parse_scenario
from sim.truth import sonar_xy, true_wall_state

#: the flight, s, and the current along the wall, m/s (+: towards the end; 90 deg, the
#: wall's {I} y, the way ydot_d > 0 goes)
SECONDS = 200.0
CURRENTS = (0.1, -0.1, 0.2, -0.2)


def scenario(current: float):
    """The 6 m wall in the paper's waves at 0.05 m/s, the current along it: towards the end
    (> 0) steady from the start, as the campaign's were; away from it (< 0) from 100 s on,
    once the end is held (steady from the start, SERVOING's own loop makes no headway
    against it at 0.05 m/s: the end is never reached)."""
    text = PAPER_WAVES.replace("ydot_d = 0.025", "ydot_d = 0.05") + """
[world]
kind = "wall"
length_m = 6.0

[modes]
wall_end = "hold"
"""
    if current > 0:
        text += f"""
[current]
speed_mps = {current}
direction_deg = 90.0
"""
    else:
        text += f"""
[[faults]]
kind = "current_surge"
start_s = 100.0
duration_s = {SECONDS}
speed_mps = {-current}
direction_deg = 270.0
"""
    return parse_scenario(text, f"wall-end-current-{current:+g}", "tests/test_wall_end_current.py")


def fly(current: float, quiet: bool, seed: int = 3):
    """The flight (``quiet``: through the compiled stretch between frames); returns (each
    tick's record: t, mode, reason, tau, ydot_d in force; the true distance from the sonar
    to the end ahead, m; the true distance to the wall, m; the engine, its
    ``quiet_in_wall_end`` the ticks of WALL END flown compiled)."""
    sim, link, cfg = build(scenario(current), seed, "fix")
    polled = Polled(link)
    eng = Engine(polled, cfg)
    assert eng.command({"op": "arm"})["ok"]
    wall = sim.world.walls[0]
    rows = np.zeros((16, 8))
    records, ends, dists = [], [], []
    eng.quiet_in_wall_end = 0
    for _ in range(int(round(SECONDS / cfg.period_s))):
        link.advance(cfg.period_s)
        if quiet:
            rows, mode = quiet_step(eng, polled, rows)
            eng.quiet_in_wall_end += mode == WALL_END
        else:
            eng.tick()
        records.append((eng.t, eng.mode, eng.mode_reason, eng.tau.tolist(), eng.ydot_d_in_force))
        ends.append(wall.half_length - wall.along_coordinate(sonar_xy(sim.eta)))
        dists.append(true_wall_state(sim.eta, sim.nu, wall)[0])
    return records, np.array(ends), np.array(dists), eng


_FLIGHTS: dict = {}


def flight(current: float, quiet: bool):
    key = (current, quiet)
    if key not in _FLIGHTS:
        _FLIGHTS[key] = fly(current, quiet)
    return _FLIGHTS[key]


def assert_holds_station(records, ends, dists, eng):
    modes = [r[1] for r in records]
    assert WALL_END in modes, "never saw the wall's end"
    k0 = modes.index(WALL_END)
    assert LOST_WALL not in modes[k0:], [m for m in eng.alerts if "LOST" in m["text"]][:3]
    assert all(m == WALL_END for m in modes[k0:]), sorted(set(modes[k0:]))
    settled = k0 + int(round(30.0 / eng.config.period_s))
    assert settled < len(records) - 400, "too little of the flight held"
    hold = eng.config.wall_end_lookahead_m - WALL_END_HOLD_INSIDE_M
    off = ends[settled:] - hold
    assert np.max(np.abs(off)) <= 0.5, (float(off.min()), float(off.max()))
    assert np.min(dists) >= 1.0, float(np.min(dists))
    yd = np.array([r[4] for r in records[k0:]])
    assert np.all(np.abs(yd) <= abs(eng.follower.setpoint.ydot_d) + WALL_END_HOLD_I_MAX_MPS)


@pytest.mark.parametrize("current", CURRENTS)
def test_wall_end_holds_its_station_in_a_current_tick_by_tick(current):
    assert_holds_station(*flight(current, False))


@pytest.mark.parametrize("current", CURRENTS)
def test_wall_end_holds_its_station_in_a_current_through_the_stretch_as_tick_by_tick(current):
    got = flight(current, True)
    assert_holds_station(*got)
    ref = flight(current, False)
    for i, (a, b) in enumerate(zip(ref[0], got[0])):
        assert a == b, f"tick {i} (t = {a[0]:.2f} s) differs"
    assert np.array_equal(ref[1], got[1])
    assert got[3].quiet_in_wall_end > 1000   # most of WALL END's ticks flown compiled
