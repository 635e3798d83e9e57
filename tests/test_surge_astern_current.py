"""A surge thruster stuck astern, then a current onto the wall (safety review 18, finding 2).

paper-calm, ``set x_d 4`` at 60 s (backing off full astern), X stuck there at 61 s: the surge
monitor's fault pushed astern at 64.6 s, 4.5 m from the wall. Session 17 cut the thrust there
(disarmed) on ``sea_calm``'s word, the distance integrator holding nothing off the wall; but
that word dates from before the fault (the evasion's law freezes the integrator), and a current
of 0.1 m/s onto the wall from 62 s (at the fault), 70 s or 90 s (after the cut) set the drifting
vehicle onto the wall (351 contacts) while the cut's alarm could only ask the operator to arm.
Left to the ladder instead (armed, running astern), the vehicle ran 15-19 m out of the sonar's
reach and 0.2 m/s set it back onto the wall (184 contacts). Now a surge fault never disarms:
the astern evasion yaws to 80 deg, the stuck surge along the wall, and holds the distance with
sway both ways, the operator's arm kept (``core.engine.evasion``'s note), calm or not.

Flown tick by tick (the ladder's calm off) and as ``sonarservo run`` flies it (compiled
stretches between events), scored on the simulator's true state.
"""
from __future__ import annotations

import numpy as np
import pytest

from flights import FlightPairs, assert_same_flights, fly_scored
from sim.scenario import PAPER_CALM

DURATION_S = 150.0   # (the review's 0.1 m/s contact at 121.7 s; 0.2 m/s sooner)
SET_X_D = ((60.0, {"op": "set", "key": "x_d", "value": 4.0}),)
STUCK_ASTERN = """
[[faults]]
kind = "thruster"
axis = "X"
mode = "stuck"
start_s = 61.0
duration_s = 170.0
"""
CURRENT = """
[[faults]]
kind = "current_surge"
speed_mps = {speed}
direction_deg = 0.0
start_s = {start}
duration_s = 170.0
"""
#: the flights: (the current's start s, its speed m/s; 0: calm)
FLIGHTS = {"0.1 m/s from 62 s": (62.0, 0.1), "0.2 m/s from 62 s": (62.0, 0.2),
           "0.1 m/s from 70 s": (70.0, 0.1), "0.2 m/s from 70 s": (70.0, 0.2),
           "calm": (0.0, 0.0)}
#: CI flies the review's 0.1 m/s at the fault, 0.2 m/s after it and the calm (slow: the rest)
SLOW = ("0.2 m/s from 62 s", "0.1 m/s from 70 s")
NAMES = [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n for n in FLIGHTS]


def _text(name: str) -> str:
    start, speed = FLIGHTS[name]
    return PAPER_CALM + STUCK_ASTERN + (CURRENT.format(speed=speed, start=start) if speed else "")


def _flight(task: tuple) -> dict:
    name, how = task
    r = fly_scored(_text(name), DURATION_S, how, SET_X_D)
    eng = r.pop("engine")
    r["armed"] = bool(eng.link.armed)
    return r


@pytest.fixture(scope="module")
def flights():
    return FlightPairs(_flight)


@pytest.mark.parametrize("name", NAMES)
def test_stuck_astern_is_never_disarmed_and_holds_off_the_wall_within_the_sonars_reach(
        flights, name):
    r = flights[(name, "tick")]
    assert r["contacts"] == 0, r["contacts"]
    t, x, tau = r["t"], r["x"], r["tau"]
    after = t > 66.0
    # held off the wall within the sonar's 8 m (x_d 4 m, its 0.5 m band and the band beyond
    # it: 4-5.5 m; since session 19 the run along the wall turns back 1.5 m from where the
    # hold began, through facing the wall, the stuck thrust pushing it off meanwhile: 3.5-6.2 m)
    assert 3.4 < x[after].min() and x[after].max() < 6.5, (x[after].min(), x[after].max())
    assert r["armed"] and np.abs(tau[after]).max() > 0.0
    assert not [m for _, m, _ in r["modes"] if m == "FAILSAFE"], r["modes"]
    (t_ev, _, why), (t_hold, _, hold) = [m for m in r["modes"] if m[1] == "TOO NEAR"]
    assert 64.0 < t_ev < 66.0 and why.startswith("surge not responding (") and \
        "N astern against X" in why and "yawing to +80 deg, the stuck surge along the wall" in why
    # the integrator's word named, calm as it was before the fault, and not taken for a cut
    assert ("not disarmed (nothing pushed it onto the wall before the fault (the distance "
            "integrator, learning for ") in why and "a sea rising since goes unseen" in why
    assert t_hold >= t_ev and "not disarmed, holding off the wall with sway and yaw (4-4.5 m)" \
        in hold
    alarms = [txt for _, lv, txt in r["alerts"] if lv == "alarm"]
    assert alarms[0].startswith("surge not responding at ") and alarms[0].endswith("N astern")


@pytest.mark.parametrize("name", NAMES)
def test_the_flights_in_compiled_stretches_are_the_per_tick_flights(flights, name):
    assert_same_flights(flights[(name, "tick")], flights[(name, "stretch")])
