"""A stuck surge thruster in the 16 m tank, and a link fault during the evasion (session 19).

Session 18 made a surge fault never disarm: the evasion yaws so that the stuck thrust drives
along the wall (80 deg) and holds off it with sway. In the tank (tank-circuit: 16 m x 8 m) the
along-wall run reached the side wall: X stuck astern at 61 s (after ``set x_d 4``), 0.1 m/s
along the wall towards the near corner: 73 contacts (calm: 1, pressed on the north wall for
40 s). Two things carried it there (core.engine.evasion): the detector's re-acquisition rule
took the side wall ahead, then the far wall, for the wall evaded (the estimate on the north
wall at 67 s, on the east wall at 85 s: the hold held off the wrong wall), and nothing bounded
the run. Now a fix of another wall is refused during an evasion (``Evasion._evasion_fix``),
and a holding evasion turns back once the run has carried it ``EVADE_RUN_M`` along the wall
from where the hold began (``Evasion._run_bounded``): it goes to and fro within the sonar's
sight of the wall it evades.

An evasion under way when the autopilot's heartbeat is lost (the sonar, DVL and attitude still
arriving): the link fault's keep-clear held off the wall with eqs. 7-8, which cannot back off
a stuck surge: paper-calm in 0.1 m/s, X stuck astern, the heartbeat lost at 80 s: it ran astern
from 4.3 to 10 m, out of the sonar's reach, neutral, the arm ended, and the current set it back
towards the wall. Now the evasion goes on through the keep-clear (``ControlLaws._law_failsafe``).

Short flights: the fault 1 s after ``set x_d 4`` at 20 s, the current from 22 s. The evasion
is walked every tick on both paths; each flight flown both ways is checked the same (the
tick-by-tick twins are slow).
"""
from __future__ import annotations

import numpy as np
import pytest

from core.engine.evasion import EVADE_RUN_M
from flights import Flights, assert_same_flights, fly_scored
from sim.scenario import PAPER_CALM, TANK_CIRCUIT
from test_surge_failsafe_current import STUCK_IN_CURRENT

def _set_x_d(x_d: float) -> tuple:
    return ((20.0, {"op": "set", "key": "x_d", "value": x_d}),)


STUCK = """
[[faults]]
kind = "thruster"
axis = "X"
mode = "stuck"
start_s = 21.0
duration_s = 120.0
"""
CURRENT = """
[[faults]]
kind = "current_surge"
speed_mps = {speed}
direction_deg = {direction}
start_s = 22.0
duration_s = 120.0
"""
HEARTBEAT_LOST = """
[[faults]]
kind = "heartbeat_loss"
start_s = 35.0
duration_s = 30.0
"""
#: name: (world, x_d set at 20 s (4 m: backing off full astern, X stuck astern; 1.2 m: closing
#: full ahead, X stuck ahead), current m/s, its direction deg (NED, towards), the heartbeat
#: lost, duration s)
FLIGHTS = {
    "tank, 0.1 m/s towards the near corner": (TANK_CIRCUIT, 4.0, 0.1, 0.0, False, 80.0),
    "tank, calm": (TANK_CIRCUIT, 4.0, 0.0, 0.0, False, 80.0),
    "tank, stuck ahead, calm": (TANK_CIRCUIT, 1.2, 0.0, 0.0, False, 60.0),
    "paper, 0.1 m/s onto the wall, heartbeat lost": (PAPER_CALM, 4.0, 0.1, 0.0, True, 75.0),
}
#: CI flies one path of each; the tick-by-tick twins (the same flights) are slow
SLOW_TWINS = tuple(FLIGHTS)
#: run 203's surge stuck ahead at 73.8 s in a calm sea (tests/test_surge_failsafe_current.py),
#: 0.2 m/s onto the wall from 78 s, after the fault: the heading (+65 deg) found on the
#: distance integrator's calm word closed on the wall, 9 contacts from ~115 s
RISING_SEA = STUCK_IN_CURRENT.format(current=0.0, duration=110.0) + """
[[faults]]
kind = "current_surge"
speed_mps = 0.2
direction_deg = 0.0
start_s = 78.0
duration_s = 170.0
"""


def _flight(task: tuple) -> dict:
    name, how = task
    world, x_d, speed, direction, hb, duration = FLIGHTS[name]
    text = world + STUCK + (CURRENT.format(speed=speed, direction=direction) if speed else "") \
        + (HEARTBEAT_LOST if hb else "")
    r = fly_scored(text, duration, how, _set_x_d(x_d))
    eng = r.pop("engine")
    r["armed"] = bool(eng.link.armed)
    r["turns"] = [a for a in r["alerts"] if "turning back" in a[2]]
    r["outranked"] = [a for a in r["alerts"] if "taken against the estimate" in a[2]]
    return r


@pytest.fixture(scope="module")
def flights():
    return Flights(_flight)


@pytest.mark.parametrize("name", [n for n in FLIGHTS if n.startswith("tank, ") and "ahead" not in n])
def test_a_stuck_surge_in_the_tank_goes_to_and_fro_clear_of_every_wall(flights, name):
    r = flights[(name, "stretch")]
    assert r["contacts"] == 0, r["contacts"]
    t, x = r["t"], r["x"]   # x: the north wall, the corner ahead
    after = t > 26.0
    assert x[after].min() > 1.0, x[after].min()
    (t_ev, _, why), = [m for m in r["modes"] if m[1] == "TOO NEAR" and "yawing to" in m[2]]
    assert 21.0 < t_ev < 26.0 and "the stuck surge along the wall" in why
    # the run turned back (each turn alerted), the estimate never moved onto another wall
    assert len(r["turns"]) >= 2, r["turns"]
    assert all(f"kept within {EVADE_RUN_M:g} m" in txt for _, _, txt in r["turns"])
    assert not r["outranked"], r["outranked"]
    assert r["armed"] and not [m for m in r["modes"] if m[1] == "FAILSAFE"], r["modes"]
    # another wall's fixes, refused, no longer feed the consistency monitor (session 19: 3
    # spurious "estimator inconsistent" warnings a flight)
    assert not [a for a in r["alerts"] if "estimator inconsistent" in a[2]], r["alerts"]


def test_stuck_ahead_in_the_tank_the_side_wall_ahead_turns_the_run_back(flights):
    r = flights[("tank, stuck ahead, calm", "stretch")]
    # (closing on the wall full ahead for x_d 1.2 m, the fault is found 0.6 m from it: one
    # contact before the evasion can turn, as on main)
    assert r["contacts"] <= 1, r["contacts"]
    (t_ev, _, why), = [m for m in r["modes"] if m[1] == "TOO NEAR" and "yawing to" in m[2]]
    ahead = [a for a in r["turns"] if "another wall" in a[2] and "ahead of the run" in a[2]]
    assert ahead and t_ev < ahead[0][0] < t_ev + 6.0, r["turns"]
    t, x = r["t"], r["x"]   # the north wall, ahead of the run: never nearer than at the turn
    assert x[t > t_ev].min() > 1.5, x[t > t_ev].min()


def test_an_evasion_under_way_goes_on_through_a_heartbeat_loss(flights):
    r = flights[("paper, 0.1 m/s onto the wall, heartbeat lost", "stretch")]
    assert r["contacts"] == 0, r["contacts"]
    t, x, tau = r["t"], r["x"], r["tau"]
    fs = [m for m in r["modes"] if m[1] == "FAILSAFE"]
    assert fs and 35.0 <= fs[0][0] < 35.1 and "keeping clear of the wall on the sonar" in fs[0][2]
    warn = [a for a in r["alerts"] if a[2].startswith("link fault during the surge evasion")]
    assert len(warn) == 1 and 35.0 <= warn[0][0] < 35.1, warn
    # latched at the arm's end (15 s), still keeping clear: within the sonar's reach, powered
    assert [m for m in r["modes"] if m[1] == "DISARMED" and m[0] > 35.0] == [], r["modes"]
    during = t > 36.0
    assert 3.0 < x[during].min() and x[during].max() < 6.5, (x[during].min(), x[during].max())
    assert np.abs(tau[t > 60.0]).max() > 1.0


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) for n in SLOW_TWINS])
def test_the_flights_tick_by_tick_are_the_compiled_stretches(flights, name):
    assert_same_flights(flights[(name, "tick")], flights[(name, "stretch")])


@pytest.mark.parametrize("how", ["stretch", pytest.param("tick", marks=pytest.mark.slow)])
def test_a_sea_rising_after_a_stuck_ahead_fault_raises_the_evasions_heading(how):
    r = fly_scored(RISING_SEA, 110.0, how)
    assert r["contacts"] == 0 and r["closest_m"] > 0.8, (r["contacts"], r["closest_m"])
    (t_ev, _, why), = [m for m in r["modes"] if m[1] == "TOO NEAR" and "yawing to" in m[2]]
    assert 76.0 < t_ev < 77.5 and "yawing to +65 deg" in why, why
    (t_w, _, warn), = [a for a in r["alerts"] if "still closing" in a[2]]
    assert t_ev + 4.0 <= t_w < t_ev + 6.0 and warn.endswith("heading raised to +80 deg"), warn
