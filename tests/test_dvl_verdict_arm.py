"""The operator's arm out of the FAILSAFE of the sonar's verdict on the DVL (core.fusion's
``WallEstimator._judge_dvl_by_fix``: every DVL sample refused until the fixes take it again,
``_retest_dvl``, or the next arm).

Campaign run #58 (``sonarservo campaign paper-waves --runs 1000 --seed 0 --duration 300
--write-scenario 58``, waves and a 0.023 m/s current): the DVL unplugged 108.8-110.9 s. The
dead reckoning holds the DVL's last velocity meanwhile, two fixes disagree with it the same way
and the sonar's verdict refuses the DVL from 110.50 s; the navigation FAILSAFE keeps clear on
the sonar. Before this: every re-arm was refused "cannot arm: navigation stale: dvl ... s old"
(the samples the verdict refused, counted as the device's silence), while only an arm could end
the verdict: FAILSAFE to the end of the run, 2.02 m off the wall.
"""
from __future__ import annotations

import pytest

from sim.experiments.campaign import run_text
from sim.experiments.run import run_scenario
from sim.scenario import PAPER_WAVES, parse_scenario

#: the campaign's run #58 (its own draws, by the campaign's own writer), flown for 130 s
RUN_58 = run_text(PAPER_WAVES, "paper-waves", 0, 58, 300.0).replace(
    "duration_s = 300.0", "duration_s = 130.0", 1)


@pytest.fixture(scope="module")
def run58():
    return run_scenario(parse_scenario(RUN_58, "run58", "test"), keep_series=False,
                        fidelity="fix")["summary"]


def test_the_rearm_after_a_dvl_unplug_ends_the_sonars_verdict_and_the_flight_goes_on(run58):
    modes = run58["mode_changes"]
    (t_fs, _, why_fs), = [m for m in modes if m[1] == "FAILSAFE"]
    assert 108.8 < t_fs < 111.0 and why_fs.startswith("link down: dvl (unplugged): keeping clear")
    rearm = [m for m in modes if m[0] > t_fs and m[1] == "SEARCHING"]
    # session 17: the fixes of 111.5, 112.0 and 112.5 s agree with the DVL's samples again
    # (core.fusion's WallEstimator._retest_dvl): it is taken again at 112.5 s, before the
    # operator's arm at 112.96 s, which then needs no excuse and ends no verdict (the arm out of
    # a verdict still in force: tests/test_nav_gates.py)
    assert rearm and rearm[0][2].startswith("armed by operator")
    assert "the DVL taken again" not in rearm[0][2]
    assert rearm[0][0] < 115.0                     # the campaign's operator: 2 s after the fault
    assert run58["final_mode"] == "SERVOING" and not run58["failed"]
    assert run58["collisions"] == 0 and run58["closest_wall_m"] > 1.5
