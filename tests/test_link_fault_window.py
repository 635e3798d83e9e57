"""A link fault's time is counted over a window, and its resume is no new start (safety review
17, finding 4).

(Session 18: with the autopilot's attitude arriving through the loss, the fault keeps clear
of the wall on the sonar instead of neutral thrust: tests/test_heartbeat_loss_current.py.)

Session 16 held neutral thrust through a link fault (the autopilot's heartbeat lost, the vehicle
armed still) for up to 15 s *per fault*, on a clock that restarted with each fault, and resumed
in SEARCHING with the fix since arming and the integrators cleared. A heartbeat that flapped
(14 s lost, 0.5 s back, six times) never ended the arm; after a 14 s gap in 0.2 m/s into the
wall the flight resumed in SEARCHING "no wall fix yet" for 8.7 s with the estimate 0.14-0.04 m
from the wall (clearance 0.020 m). Now the faults add up over ``LINK_FAULT_WINDOW_S`` 60 s
(over 15 s in it ends the arm, named), a warning as a fault begins, an alarm when a fix during
it puts the wall inside the standoff, and the resume keeps the fix since arming and the
integrators: the ladder's guards take it (TOO NEAR inside the standoff).

The fault is the simulator's ``heartbeat_loss`` (sim.faults, sim.link.HeartbeatLossLink: the
link reads as the hardware link does), so the flights go through ``sonarservo run``'s compiled
stretches as well as tick by tick, scored on the true state.
"""
from __future__ import annotations

from functools import partial

import numpy as np
import pytest

from core.engine.config import LINK_FAULT_PREFIX
from flights import FlightPairs, fly_scored
from test_nav_failsafe import scenario_text
from test_surge_failsafe_current import STUCK_IN_CURRENT

KEEPS = "keeping clear of the wall on the sonar while the autopilot's attitude arrives"


def _gap(start_s: float, duration_s: float) -> str:
    return f"""
[[faults]]
kind = "heartbeat_loss"
start_s = {start_s!r}
duration_s = {duration_s!r}
"""


#: six heartbeat losses of 14 s, 0.5 s of heartbeat between them, from 60 s
FLAPPING = "".join(_gap(60.0 + k * 14.5, 14.0) for k in range(6))
#: run 203's stuck surge thruster from 68 s in 0.1 m/s, a 4 s heartbeat loss at 60 s before it
GAP_THEN_STUCK = (STUCK_IN_CURRENT.format(current=0.1, duration=170.0)
                  .replace("start_s = 73.7997", "start_s = 68.0") + _gap(60.0, 4.0))
FLIGHTS = {
    "14 s gap, 0.2 m/s": (scenario_text(0.2, _gap(60.0, 14.0), 100.0), 100.0),
    "flapping, 0.1 m/s": (scenario_text(0.1, FLAPPING, 150.0), 150.0),
    "4 s gap then stuck, 0.1 m/s": (GAP_THEN_STUCK, 170.0),
}


def fly_named(flights: dict, task: tuple) -> dict:
    """The flight ``task`` = (name, path) of ``flights`` (name -> (scenario text, duration s)),
    the engine dropped."""
    name, how = task
    text, duration = flights[name]
    r = fly_scored(text, duration, how)
    r.pop("engine")
    return r


def flight_pairs(flights: dict) -> FlightPairs:
    """The flights of ``flights`` by (name, path), each flown when a test first asks for it
    (in worker processes: the flight a module-level function's partial, picklable)."""
    return FlightPairs(partial(fly_named, flights))


@pytest.fixture(scope="module")
def flights():
    return flight_pairs(FLIGHTS)


def _alerts(r: dict, level: str, start: str) -> list:
    return [(t, txt) for t, lv, txt in r["alerts"] if lv == level and txt.startswith(start)]


def test_a_14_s_gap_in_0_2_m_s_keeps_clear_on_the_sonar_and_resumes(flights):
    """The autopilot's attitude arrives through the loss (a one-way loss: the vehicle hears
    the core): FAILSAFE keeps clear of the wall on the sonar (tests/test_heartbeat_loss_current.py;
    before session 18's mend: neutral thrust, a fix 1.19 m from the wall alarmed, the resume
    into TOO NEAR at 0.29 m), and the flight resumes when the heartbeat comes back within the
    15 s: no new start, the wall acquired on the fix since arming."""
    r = flights[("14 s gap, 0.2 m/s", "tick")]
    (t_warn, warn), = _alerts(r, "warning", LINK_FAULT_PREFIX + "autopilot heartbeat lost")
    assert 60.0 <= t_warn < 60.1 and "the operator's arm kept" in warn and KEEPS in warn, warn
    assert not _alerts(r, "alarm", LINK_FAULT_PREFIX + "a fix at ")
    after = [(tm, m, why) for tm, m, why in r["modes"] if tm >= 60.0]
    (t_keep, keep, why), (t_back, mode, back) = after[:2]
    assert 60.0 <= t_keep < 60.1 and keep == "FAILSAFE" and KEEPS in why, after
    assert 74.0 <= t_back < 74.1 and mode == "SERVOING" and back == "wall acquired", after
    (t_over, over), = _alerts(r, "info", "DISARMED: link fault over")
    assert t_over == t_back and over.endswith("the flight resumes"), over
    assert not [m for _, m, _ in after if m == "SEARCHING"]
    assert r["contacts"] == 0 and r["closest_m"] > 2.0, r["closest_m"]
    t, x = r["t"], r["x"]
    assert np.abs(x[t > 60.0] - 2.5).max() < 0.1   # held off the wall, then servoing on


def test_a_flapping_heartbeat_ends_the_arm_named_and_keeps_clear(flights):
    r = flights[("flapping, 0.1 m/s", "tick")]
    end = [(t, m, why) for t, m, why in r["modes"] if "must arm again" in why]
    assert end, r["modes"]
    t_end, mode, why = end[0]
    # 14 s of the first loss, 0.5 s back, then 1 s of the second: over 15 s in 60 s
    assert 75.4 < t_end < 75.7, t_end
    assert why.startswith(LINK_FAULT_PREFIX + "autopilot heartbeat lost")
    assert ("the link in fault 15.0 s of the last 60 s, for over 15 s: " + KEEPS) in why, why
    # the arm ended, latched: the attitude arriving, it keeps clear of the wall (before: zero
    # thrust) and never resumes by itself
    assert mode == "FAILSAFE" and [m for tm, m, _ in r["modes"] if tm >= t_end] == ["FAILSAFE"]
    t, tau = r["t"], r["tau"]
    assert np.abs(tau[t > t_end]).max() > 1.0
    assert r["contacts"] == 0 and r["closest_m"] > 2.0, r["closest_m"]
    # each loss warned: the two before the latch with the arm kept, the four after latched
    warns = _alerts(r, "warning", LINK_FAULT_PREFIX + "autopilot heartbeat lost")
    assert len(warns) == 6 and all(KEEPS in w for _, w in warns), warns
    assert ["the operator's arm kept" in w for _, w in warns] == [True] * 2 + [False] * 4
    assert all("latched: the operator must arm again" in w for _, w in warns[2:]), warns


def test_a_heartbeat_gap_keeps_the_integrators_a_later_stuck_surge_is_held_off(flights):
    """The 4 s gap (keeping clear on the sonar since session 18; neutral thrust before) no
    longer clears the distance integrator: the stuck
    surge at 68 s finds the current it learnt (before: cut "pushed astern ... disarmed" at
    3.05 m, then the current set it onto the wall, clearance 0.005 m)."""
    r = flights[("4 s gap then stuck, 0.1 m/s", "tick")]
    assert r["contacts"] == 0 and r["closest_m"] > 1.0, r["closest_m"]
    assert not [why for _, m, why in r["modes"] if m == "FAILSAFE" and "surge" in why], r["modes"]
    alarms = _alerts(r, "alarm", "surge not responding")
    assert alarms and 68.0 < alarms[0][0] < 72.0, alarms
    # (session 18's w2cut: a surge fault never disarms; the evasion names what the sea does)
    held = [why for _, why in alarms if "the sea pushes it onto the wall (the distance "
            "integrator held" in why]
    assert held and all("not disarmed" in why for why in held), alarms


@pytest.mark.parametrize("name", list(FLIGHTS))
def test_the_link_faults_in_compiled_stretches_are_the_per_tick_flights(flights, name):
    assert_stretched_is_per_tick(flights, name)


def assert_stretched_is_per_tick(flights: FlightPairs, name: str) -> None:
    """The flight ``name`` through the compiled stretches is the per-tick one, to the bit."""
    tick, stretched = flights[(name, "tick")], flights[(name, "stretch")]
    assert stretched["stretched"] > 0
    assert stretched["modes"] == tick["modes"]
    assert stretched["alerts"] == tick["alerts"]
    assert stretched["contacts"] == tick["contacts"]
    np.testing.assert_array_equal(stretched["x"], tick["x"])
    np.testing.assert_array_equal(stretched["tau"], tick["tau"])
