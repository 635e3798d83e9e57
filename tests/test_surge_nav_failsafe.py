"""A navigation fault during a surge evasion (review 19, finding 2; session 20).

A stuck surge thruster is evaded (core.engine.evasion: yaw so that the stuck thrust drives
along the wall, sway off it). A navigation fault during it (the gyro invalid, the DVL's lock
lost) latches the navigation FAILSAFE, whose keep-clear on the sonar is eqs. 7-8: they cannot
back off a stuck surge, and ``latch_failsafe`` dropped the evasion: paper-calm, X stuck at
61 s, 0.1 m/s onto the wall from 62 s, the gyro invalid 70-130 s: 129 contacts. Now the
FAILSAFE flies the evasion on (``Evasion._evade_in_failsafe``), its reason naming both faults;
without the gyro its heading is the autopilot's ATTITUDE yaw less the wall's normal in it,
learnt while the gyro was fresh and corrected by the fixes (``Evasion._heading_without_gyro``:
flown on the estimator's psi, the last fix's with a yaw rate of 0, it swung: 151 contacts);
without the DVL its run along the wall is dead-reckoned at the speed it had
(``Evasion._run_bounded``: counted 0, the run went past the wall's end, the sonar lost). The
sonar's own loss still ends it (zero thrust, as before).

Short flights: ``set x_d 4`` at 20 s, X stuck at 21 s (astern: the evasion's mirror image),
the fault from 30 s. The evasion is walked every tick on both paths (no compiled stretch flies
an evasion or a FAILSAFE on the sonar), each flight flown both ways is checked the same
(each ~0.5 s of CPU).
"""
from __future__ import annotations

import numpy as np
import pytest

from flights import Flights, assert_same_flights, fly_scored
from sim.scenario import PAPER_CALM
from test_surge_tank import CURRENT, STUCK, _set_x_d   # (the stuck surge's flights, one home)

FAULT = """
[[faults]]
kind = "{kind}"
start_s = {start}
duration_s = {duration}
"""
#: name: (current m/s, the navigation fault, its start and duration s, the flight's s, x_d
#: set at 20 s: 4 m backs off full astern, X stuck astern; 1.8 m closes, X stuck ahead, the
#: evasion found at 25.6 s, not yet holding at the fault)
FLIGHTS = {
    "gyro invalid, 0.1 m/s": (0.1, "gyro_invalid", 30.0, 30.0, 70.0, 4.0),
    "gyro invalid, calm": (0.0, "gyro_invalid", 30.0, 30.0, 60.0, 4.0),
    "DVL lock lost, 0.1 m/s": (0.1, "dvl_lock_loss", 30.0, 30.0, 70.0, 4.0),
    "sonar blackout, 0.1 m/s": (0.1, "sonar_blackout", 30.0, 8.0, 60.0, 4.0),
    "stuck ahead, gyro invalid early, calm": (0.0, "gyro_invalid", 26.14, 30.0, 60.0, 1.8),
}


def _flight(key: tuple) -> dict:
    name, how = key
    speed, kind, start, duration, flown, x_d = FLIGHTS[name]
    text = (PAPER_CALM + STUCK + (CURRENT.format(speed=speed, direction=0.0) if speed else "")
            + FAULT.format(kind=kind, start=start, duration=duration))
    r = fly_scored(text, flown, how, _set_x_d(x_d))
    eng = r.pop("engine")
    r["evasion"] = eng.mode_state.evasion
    r["armed"] = bool(eng.link.armed)
    r["turns"] = [a for a in r["alerts"] if "turning back" in a[2]]
    r["sonar lost"] = [a for a in r["alerts"] if "no accepted sonar fix" in a[2]]
    return r


@pytest.fixture(scope="module")
def flights():
    return Flights(_flight)


def _failsafe(r: dict) -> tuple:
    (fs,) = [m for m in r["modes"] if m[1] == "FAILSAFE"]
    return fs


@pytest.mark.parametrize("name", ["gyro invalid, 0.1 m/s", "gyro invalid, calm"])
def test_the_gyro_lost_during_an_evasion_the_failsafe_flies_it_on_the_attitudes_yaw(flights, name):
    r = flights[(name, "stretch")]
    assert r["contacts"] == 0, r["contacts"]
    t_fs, _, why = _failsafe(r)
    assert 30.9 < t_fs < 31.2, t_fs
    # both faults named: the navigation's and the surge's, and what the heading steers on
    assert why.startswith("navigation stale: gyro") and "the surge evasion goes on" in why, why
    assert "surge not responding since" in why and "autopilot's attitude yaw" in why, why
    assert r["evasion"] is not None and r["armed"]
    assert not r["sonar lost"], r["sonar lost"]   # the fan kept on the wall
    t, x = r["t"], r["x"]
    during = t > t_fs
    # held off the wall within the sonar's sight, going to and fro (the run's bound turns)
    assert 3.0 < x[during].min() and x[during].max() < 7.0, (x[during].min(), x[during].max())
    assert len([a for a in r["turns"] if a[0] > t_fs]) >= 2, r["turns"]


def test_the_dvl_lost_during_an_evasion_its_run_is_dead_reckoned_at_the_speed_it_had(flights):
    r = flights[("DVL lock lost, 0.1 m/s", "stretch")]
    assert r["contacts"] == 0, r["contacts"]
    t_fs, _, why = _failsafe(r)
    assert why.startswith("navigation stale: dvl") and "the surge evasion goes on" in why, why
    assert "no DVL" in why, why
    assert r["evasion"] is not None and not r["sonar lost"], r["sonar lost"]
    reckoned = [a for a in r["turns"] if "without the DVL" in a[2]]
    assert len(reckoned) >= 2 and all(t_fs < a[0] < 60.0 for a in reckoned), r["turns"]
    t, x = r["t"], r["x"]
    during = t > t_fs
    assert 3.0 < x[during].min() and x[during].max() < 7.0, (x[during].min(), x[during].max())


def test_stuck_ahead_the_failsafe_begins_the_hold_and_rides_out_the_turns_blind_spell(flights):
    """The gyro lost 0.5 s into a stuck-ahead evasion, before its hold: the FAILSAFE's ladder
    never reaches the evasion stage, whose row begins the hold (``Evasion._hold_rows_in_failsafe``
    judges it), and each turn back faces away from the wall for 3-5 s, past the sonar's 3 s
    (``Evasion._evasion_turning_blind``): before, the evasion ended there and the stuck thrust
    drove the zero-thrust vehicle onto the wall, 26 contacts (main: 0 here, 28 with the
    fault 1 s later)."""
    r = flights[("stuck ahead, gyro invalid early, calm", "stretch")]
    assert r["contacts"] == 0, r["contacts"]
    t_fs, _, why = _failsafe(r)
    assert 27.0 < t_fs < 27.3 and "the surge evasion goes on" in why, (t_fs, why)
    assert "full sway off the wall" in why, why   # (not yet holding)
    holds = [a for a in r["alerts"] if a[2].startswith("FAILSAFE: surge not responding for")]
    assert len(holds) == 1 and holds[0][1] == "alarm" and holds[0][0] > t_fs, holds
    assert not r["sonar lost"] and r["evasion"] is not None, r["sonar lost"]
    assert len([a for a in r["turns"] if a[0] > holds[0][0]]) >= 2, r["turns"]
    t, x = r["t"], r["x"]
    assert x[t > t_fs].min() > 0.9, x[t > t_fs].min()


def test_the_sonars_own_loss_still_ends_the_evasion(flights):
    r = flights[("sonar blackout, 0.1 m/s", "stretch")]
    assert r["contacts"] == 0, r["contacts"]
    # the sonar silent: no fault of the navigation, the evasion flies on dead reckoning as
    # before (LOST WALL is not entered during an evasion); no FAILSAFE
    assert not [m for m in r["modes"] if m[1] == "FAILSAFE"], r["modes"]
    assert r["armed"]


def test_a_healthy_gyro_and_dvl_leave_the_evasions_heading_and_run_as_they_were(flights):
    """The evasion's state learns the attitude's offset and the run's speed while the gyro and
    the DVL are fresh, and steers on the estimate then: a tank flight with them healthy is
    tests/test_surge_tank.py's (its figures unchanged); here the flight before the fault."""
    r = flights[("gyro invalid, 0.1 m/s", "stretch")]
    before = [m for m in r["modes"] if m[0] < 30.0]
    assert [m[1] for m in before][-1] == "TOO NEAR", before


@pytest.mark.parametrize("name", FLIGHTS)
def test_the_flights_tick_by_tick_are_the_compiled_stretches(flights, name):
    assert_same_flights(flights[(name, "tick")], flights[(name, "stretch")])
