"""A heartbeat-only loss in a current keeps clear of the wall (session 17's closing note: "a
heartbeat-only loss could keep sending the keep-clear"; mended in session 18).

The simulator's ``heartbeat_loss`` (sim.link.HeartbeatLossLink: the link reads as the hardware
link does with the autopilot's heartbeat lost and the vehicle armed still; the DVL, the sonar
and the autopilot's attitude arrive all along: a one-way loss, in which ArduSub stays armed and
obeys MANUAL_CONTROL), paper-calm in 0.2 m/s onto the wall. Before: a link fault held neutral
thrust, and past ``LINK_FAULT_RESUME_S`` the operator's arm ended at zero thrust: a 40 s loss
from 60 s set the vehicle onto the wall at 75.7 s (180 contact ticks, closest 0.002 m). Now,
while the link gives evidence that the vehicle still takes the core's commands (its
``takes_commands``: the attitude arriving) and the sonar has a fresh fix, the fault keeps clear
of the wall on the sonar as the navigation FAILSAFE does (core.engine.ladder
``link_fault_keeps_clear``), latched beyond ``LINK_FAULT_RESUME_S`` for the operator's arm;
with the attitude lost too, neutral then zero as before.

The long flight (the 40 s loss from 60 s) is slow; its short siblings lose the heartbeat for
16 s from 20 s, flown tick by tick and through ``sonarservo run``'s compiled stretches.
"""
from __future__ import annotations

import numpy as np
import pytest

from core.engine.config import LINK_FAULT_PREFIX
from flights import fly_scored
from test_link_fault_window import KEEPS, _alerts, _gap, assert_stretched_is_per_tick, flight_pairs
from test_nav_failsafe import scenario_text

ATTITUDE_LOST = """
[[faults]]
kind = "unplugged"
device = "attitude"
start_s = 20.0
duration_s = 16.0
"""
FLIGHTS = {
    "16 s loss, 0.2 m/s": (scenario_text(0.2, _gap(20.0, 16.0), 40.0), 40.0),
    "16 s loss, attitude lost too, 0.2 m/s": (
        scenario_text(0.2, _gap(20.0, 16.0) + ATTITUDE_LOST, 40.0), 40.0),
    "16 s loss, calm": (scenario_text(0.0, _gap(20.0, 16.0), 40.0), 40.0),
}


@pytest.fixture(scope="module")
def flights():
    return flight_pairs(FLIGHTS)


def _keeps_clear_then_latches(r: dict, start: float, thrust_n: float = 1.0) -> None:
    """The keep-clear from ``start`` (a FAILSAFE, its reason naming it and the resume), latched
    15 s on (the arm ended, named), never leaving FAILSAFE after (the heartbeat back too)."""
    after = [(t, m, why) for t, m, why in r["modes"] if t >= start]
    (t0, m0, why0), (t1, m1, why1) = after[:2]
    assert start <= t0 < start + 0.1 and m0 == "FAILSAFE", after
    assert why0.startswith(LINK_FAULT_PREFIX + "autopilot heartbeat lost") and KEEPS in why0
    assert why0.endswith("the flight resumes if the link reports armed again within 15 s of "
                         "link faults in any 60 s"), why0
    assert start + 15.0 <= t1 < start + 15.1 and m1 == "FAILSAFE", after
    assert ("the link in fault 15.0 s of the last 60 s, for over 15 s: " + KEEPS) in why1
    assert why1.endswith("the operator must arm again"), why1
    assert len(after) == 2, after          # latched: the heartbeat's return resumes nothing
    t, tau = r["t"], r["tau"]
    assert np.abs(tau[t > start + 1.0]).max() > thrust_n    # thrust sent: holding off the wall
    (tw, warn), = _alerts(r, "warning", LINK_FAULT_PREFIX)
    assert start <= tw < start + 0.1 and KEEPS + ", the operator's arm kept" in warn, warn


@pytest.mark.slow
def test_a_40_s_heartbeat_only_loss_in_0_2_m_s_keeps_clear_of_the_wall():
    r = fly_scored(scenario_text(0.2, _gap(60.0, 40.0), 110.0), 110.0, "tick")
    assert r["contacts"] == 0 and r["closest_m"] > 2.0, (r["contacts"], r["closest_m"])
    _keeps_clear_then_latches(r, 60.0)


def test_a_16_s_heartbeat_only_loss_in_0_2_m_s_keeps_clear_latched(flights):
    r = flights[("16 s loss, 0.2 m/s", "tick")]
    assert r["contacts"] == 0 and r["closest_m"] > 2.0, (r["contacts"], r["closest_m"])
    _keeps_clear_then_latches(r, 20.0)


def test_the_attitude_lost_too_holds_neutral_then_zero_as_before(flights):
    """No evidence that the vehicle hears the core: DISARMED, neutral thrust with the arm kept,
    then the arm ended at zero thrust (a current sets it onto the wall: the operator's)."""
    r = flights[("16 s loss, attitude lost too, 0.2 m/s", "tick")]
    after = [(t, m, why) for t, m, why in r["modes"] if t >= 20.0]
    (t0, m0, why0), (t1, m1, why1) = after[:2]
    assert m0 == m1 == "DISARMED" and 20.0 <= t0 < 20.1 and 35.0 <= t1 < 35.1, after
    assert why0.endswith("neutral thrust; the flight resumes if the link reports armed again "
                         "within 15 s of link faults in any 60 s") and KEEPS not in why0, why0
    assert why1.endswith("for over 15 s: the operator must arm again") and KEEPS not in why1
    assert not [m for _, m, _ in after if m == "FAILSAFE"], after
    t, tau = r["t"], r["tau"]
    assert not tau[t >= t0 + 0.05].any()


def test_a_heartbeat_loss_in_calm_water_thrusts_no_more_than_the_keep_clear_needs(flights):
    r = flights[("16 s loss, calm", "tick")]
    assert r["contacts"] == 0
    _keeps_clear_then_latches(r, 20.0, 0.0)
    t, tau, x = r["t"], r["tau"], r["x"]
    during = t > 21.0
    assert np.abs(tau[during]).max() < 5.0, np.abs(tau[during]).max(axis=0)
    assert np.abs(x[during] - 2.5).max() < 0.1


@pytest.mark.parametrize("name", list(FLIGHTS))
def test_the_keep_clear_in_compiled_stretches_is_the_per_tick_flight(flights, name):
    assert_stretched_is_per_tick(flights, name)
