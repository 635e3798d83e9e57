"""A surge FAILSAFE cuts the thrust only on evidence that nothing pushes the vehicle onto the wall
(safety review 17, finding 2).

Session 16's rule cut unless the distance integrator held 1 N or more off the wall. That
integrator is off with ``ki_x`` 0, cleared by ``set ki_x 0`` and by every disarmed tick, and a
current under ~0.065 m/s holds less than 1 N: in each case the cut left the vehicle to drift
onto the wall the sonar still saw (27 contacts with ki_x 0 in 0.1 m/s; 5 in 0.04 m/s; ``set x_d
1.2`` mid-evasion moved the cut to 1.72 m). Now the evasion holds off the wall with sway and
yaw by default, and a cut needed ``core.engine.evasion.sea_calm``'s evidence: ki_x > 0, the
integrator learnt for 3 of its time constants since it started over, holding less than a
0.01 m/s current's force. Review 18 (finding 2): that evidence dates from before the fault (the
evasion freezes the integrator), and a current rising after the cut set the drifting vehicle
onto the wall ("calm, then 0.1 m/s after the cut"; tests/test_surge_astern_current.py): a
surge fault now never disarms, and the hold's reason words what the integrator said.

Run 203's stuck surge thruster (tests/test_surge_failsafe_current.py's STUCK_IN_CURRENT: stuck
+10 N at 73.8 s for 60 s) flown tick by tick (the ladder's calm off) and as ``sonarservo run``
flies it (compiled stretches between events), scored on the true state.
"""
from __future__ import annotations

import pytest

from flights import FlightPairs, assert_same_flights, fly_scored
from test_surge_failsafe_current import STUCK_IN_CURRENT

DURATION_S = 160.0   # (the 0.04 m/s cut's drift touched the wall at 151 s)
SET_KI_X_0 = ((70.0, {"op": "set", "key": "ki_x", "value": 0.0}),)
SET_X_D = ((80.0, {"op": "set", "key": "x_d", "value": 1.2}),)
#: the flights: (current m/s, ki_x, the operator's commands, extra [[faults]])
FLIGHTS = {
    "ki_x 0, 0.1 m/s": (0.1, 0.0, (), ""),
    "ki_x 0, 0.2 m/s": (0.2, 0.0, (), ""),
    "set ki_x 0 at 70 s, 0.1 m/s": (0.1, 2.0, SET_KI_X_0, ""),
    "0.04 m/s": (0.04, 2.0, (), ""),
    "set x_d 1.2 mid-evasion, 0.04 m/s": (0.04, 2.0, SET_X_D, ""),
    # calm learnt (session 17 cut here); then a current that would set a cut vehicle onto the wall
    "calm, then 0.1 m/s after the cut": (0.0, 2.0, (), """
[[faults]]
kind = "current_surge"
start_s = 88.0
duration_s = 40.0
speed_mps = 0.1
direction_deg = 0.0
"""),
}


def _text(name: str) -> str:
    current, ki_x, _, extra = FLIGHTS[name]
    return (STUCK_IN_CURRENT.format(current=current, duration=DURATION_S)
            .replace("ki_x = 2.0", f"ki_x = {ki_x}") + extra)


def _flight(task: tuple) -> dict:
    name, how = task
    r = fly_scored(_text(name), DURATION_S, how, FLIGHTS[name][2])
    r.pop("engine")
    return r


@pytest.fixture(scope="module")
def flights():
    return FlightPairs(_flight)


@pytest.mark.parametrize("name", list(FLIGHTS))
def test_without_evidence_that_nothing_pushes_the_evasion_holds_off_the_wall(flights, name):
    r = flights[(name, "tick")]
    assert r["contacts"] == 0 and r["closest_m"] > 0.8, (r["contacts"], r["closest_m"])
    assert not [why for _, m, why in r["modes"] if m == "FAILSAFE" and "surge" in why], r["modes"]
    held = [why for _, m, why in r["modes"] if "not disarmed, holding off the wall" in why]
    assert held, r["modes"]
    if FLIGHTS[name][1] == 0.0 or FLIGHTS[name][2] is SET_KI_X_0:
        assert "nothing tells the sea (the distance integrator is off, ki_x 0)" in held[0]
    elif name.startswith("calm"):   # (session 17 cut here: review 18's finding 2)
        assert "nothing pushed it onto the wall before the fault (the distance integrator, " \
            "learning for " in held[0] and "a sea rising since goes unseen" in held[0], held[0]
    else:
        assert "the sea pushes it onto the wall" in held[0], held[0]
    assert [a for a in r["alerts"] if a[1] == "alarm" and "holding off the wall" in a[2]]
    for t, mode, ack in r["acks"]:
        assert ack["ok"], ack


@pytest.mark.parametrize("name", list(FLIGHTS))
def test_the_flights_in_compiled_stretches_are_the_per_tick_flights(flights, name):
    assert_same_flights(flights[(name, "tick")], flights[(name, "stretch")])
