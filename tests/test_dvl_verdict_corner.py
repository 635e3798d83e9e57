"""The sonar's verdict on the DVL judged only on fixes of the wall being followed (safety review
of session 17, finding 5, the engine's side: which refused fixes ``Engine._take_fix`` hands to
``WallEstimator.judge_dvl``).

tank-circuit in a 0.1 m/s current towards the first corner, healthy sensors, fix fidelity:
during CORNER's turn the detector still fits the old wall (psi 2, 20, 39 deg against the new
wall's estimate -82, -61, -45 deg, innovation 4000+), and each such strong refused fix was
taken as the sonar's word on the DVL: twice the same way, and the DVL was refused for the rest
of the flight (37.5 s), "FAILSAFE navigation stale: dvl 1.02 s old" with a healthy DVL, seeds
1-3 alike. Now no fix is judged in CORNER nor one whose angle is more than
``max_jump_psi_deg`` off the estimate's (another wall: the one turned from, or across the
way). Flown through the compiled stretch and per tick (the same run to the bit). A true DVL
bias is still judged: tests/test_nav_gates.py's slow bias in a current.
"""
from __future__ import annotations

import pytest

from sim.experiments.executor import run_tasks
from sim.experiments.run import run_scenario
from sim.scenario import BUILTINS, parse_scenario

TANK_CURRENT = parse_scenario(BUILTINS["tank-circuit"] + "\n[current]\nspeed_mps = 0.1\n"
                              "direction_deg = 0.0\n", "tank-current", "test")
#: the first corner at 64-74 s (seeds 1-3; session 18: the along-wall loop holds the asked
#: speed in the current, before it was carried there by ~36 s); the verdict came at 37.5 s
DURATION = 100.0


def _fly(task: tuple) -> dict:
    seed, stretch = task
    s = run_scenario(TANK_CURRENT, seed, DURATION, keep_series=False, fidelity="fix",
                     stretch=stretch)["summary"]
    return {k: s[k] for k in ("mode_changes", "corners_turned", "collisions", "closest_wall_m",
                              "fixes_accepted", "fixes_rejected", "final_mode")}


CASES = [(seed, stretch) for seed in (1, 2, 3) for stretch in (True, False)]


@pytest.fixture(scope="module")
def flights():
    return dict(zip(CASES, run_tasks(_fly, CASES, jobs=2)))


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_corner_in_a_current_gives_no_verdict_on_a_healthy_dvl(flights, seed):
    r = flights[(seed, True)]
    assert r["corners_turned"] >= 1, r["mode_changes"]
    fs = [m for m in r["mode_changes"] if "FAILSAFE" in str(m)]
    assert not fs, fs   # before: "navigation stale: dvl 1.02 s old" from 38.6 s to the end
    assert r["final_mode"] != "FAILSAFE" and r["collisions"] == 0


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_corner_flies_the_same_through_the_stretch_and_per_tick(flights, seed):
    assert flights[(seed, True)] == flights[(seed, False)]
