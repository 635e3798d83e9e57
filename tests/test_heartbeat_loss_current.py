"""A heartbeat-only loss in a current onto the wall (session 17's closing note: "a
heartbeat-only loss could keep sending the keep-clear"), measured and held as a strict xfail
until it is mended.

The simulator's ``heartbeat_loss`` (sim.link.HeartbeatLossLink: the link reads as the hardware
link does with the autopilot's heartbeat lost and the vehicle armed still; the DVL, the sonar
and the autopilot's attitude arrive all along) from 60 s, paper-calm in 0.2 m/s onto the wall,
tick by tick. A link fault holds neutral thrust; 14 s of it (tests/test_link_fault_window.py)
leave the vehicle 0.29 m from the wall. Past ``LINK_FAULT_RESUME_S`` the operator's arm ends and
the thrust stays zero: with a 40 s loss the current sets the vehicle onto the wall at 75.7 s
(180 contact ticks, closest 0.002 m on session 18's main). A keep-clear on the sonar, as the
navigation FAILSAFE's, would hold it off while the vehicle still takes the core's commands.
"""
from __future__ import annotations

import pytest

from flights import fly_scored
from test_link_fault_window import _gap
from test_nav_failsafe import scenario_text


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="a heartbeat-only loss holds neutral thrust, then zero: "
                                       "a 0.2 m/s current sets the vehicle onto the wall (not mended)")
def test_a_40_s_heartbeat_only_loss_in_0_2_m_s_keeps_clear_of_the_wall():
    r = fly_scored(scenario_text(0.2, _gap(60.0, 40.0), 110.0), 110.0, "tick")
    assert r["contacts"] == 0 and r["closest_m"] > 0.2, (r["contacts"], r["closest_m"])
