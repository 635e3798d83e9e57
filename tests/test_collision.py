"""Solid walls: the simulated hull cannot pass through a wall or a post, a contact is reported
in the run JSON and fails the run; the engine's standoff keeps the vehicle off the wall (issue
13 item 8: a 0.3 m/s current towards the wall at x_d 0.5 m used to carry it 20 m through)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from core.control import DEFAULT_STANDOFF_M
from core.detect import DetectorConfig
from core.engine import EngineConfig
from core.validate import ParameterError
from sim.experiments.executor import run_tasks
from sim.experiments.run import main as run_main
from sim.experiments.run import run_scenario
from sim.params import make_params
from sim.scenario import PAPER_CALM, ScenarioError, build, parse_scenario
from sim.simulator import Simulator
from sim.world import HULL_HALF_AXIS_M, HULL_RADIUS_M, Current, Post, Wall, World, hull_contact


def _drifting(world: World, eta0, solid: bool, seconds: float = 30.0) -> Simulator:
    """A disarmed vehicle (zero thrust) carried by the world's current for ``seconds``."""
    sim = Simulator(make_params(), world, eta0, np.zeros(6), 1, sensors_config=False,
                    sonar_config=False, solid=solid)
    sim.step(int(seconds / sim.dt))
    return sim


def test_current_carries_an_unpowered_vehicle_onto_the_wall_and_it_stops_there():
    world = World((Wall((0.0, 0.0), 0.0),), 4.0, Current(0.3, 0.0))
    sim = _drifting(world, [-1.5, 0.0, 1.0, 0.0, 0.0, 0.0], solid=True)
    nose = sim.eta[0] + HULL_HALF_AXIS_M * math.cos(sim.eta[4]) + HULL_RADIUS_M
    assert -0.005 < nose <= 1e-9, nose         # resting against the face, within 5 mm
    assert len(sim.contacts) == 1 and sim.contacts[0][1] == "wall #1"
    assert 0.0 < sim.deepest_penetration_m < 0.005
    assert abs(sim.nu[0]) < 0.01                 # no speed left into the wall


def test_the_same_drift_with_walls_not_solid_passes_through():
    world = World((Wall((0.0, 0.0), 0.0),), 4.0, Current(0.3, 0.0))
    sim = _drifting(world, [-1.5, 0.0, 1.0, 0.0, 0.0, 0.0], solid=False)
    assert sim.eta[0] > 5.0                      # the old model: 5 m beyond the face
    assert sim.contacts                          # still detected


def test_a_post_is_solid_too():
    world = World((Wall((20.0, 0.0), 0.0),), 4.0, Current(0.3, 0.0), posts=(Post((0.0, 0.0), 0.2),))
    sim = _drifting(world, [-2.0, 0.0, 1.0, 0.0, 0.0, 0.0], solid=True, seconds=20.0)
    gap = math.hypot(*sim.eta[0:2]) - 0.2 - HULL_HALF_AXIS_M - HULL_RADIUS_M
    assert -0.005 < gap < 0.01, gap
    assert sim.contacts[0][1] == "post #1"


def test_hull_contact_round_a_finite_walls_end_and_beside_it():
    wall = Wall((0.0, 0.0), 0.0, 1.0)            # 2 m long, normal north
    world = World((wall,), 4.0)
    # past the east end, 0.1 m beyond the face's plane: only the edge can touch
    assert hull_contact(world, np.array([0.1, 1.5, 1.0, 0, 0, 0])) is None
    c = hull_contact(world, np.array([0.1, 1.1, 1.0, 0, 0, 0]))
    assert c is not None and c.normal[1] > 0.9   # pushed east, off the block's side
    assert c.penetration_m == pytest.approx(HULL_RADIUS_M - 0.1)


def test_x_d_below_the_standoff_is_refused_and_the_standoff_is_never_inside_the_sonars_minimum_range():
    with pytest.raises(ScenarioError, match=r"t.toml: \[setpoint\] x_d: 0.5 m is below the minimum standoff 1 m"):
        parse_scenario(PAPER_CALM.replace("x_d = 2.5", "x_d = 0.5"), "t", "t.toml")
    with pytest.raises(ParameterError, match="below the sonar's minimum range"):
        EngineConfig(min_standoff_m=0.6, detector=DetectorConfig(min_range_m=0.8))
    _, _, cfg = build(parse_scenario(PAPER_CALM, "t", "t.toml"), 1)
    assert cfg.min_standoff_m == DEFAULT_STANDOFF_M >= cfg.detector.min_range_m == 0.8


def _run(text: str) -> dict:
    return run_scenario(parse_scenario(text, "t", "test"), keep_series=False)["summary"]


CURRENT_AT_STANDOFF = PAPER_CALM.replace("duration_s = 120.0", "duration_s = 90.0") \
    .replace("settle_s = 40.0", "settle_s = 30.0").replace("x_d = 2.5", "x_d = 1.0") + \
    "\n[current]\nspeed_mps = 0.3\ndirection_deg = 0.0\n"
WAVES_AT_STANDOFF = PAPER_CALM.replace("duration_s = 120.0", "duration_s = 90.0") \
    .replace("settle_s = 40.0", "settle_s = 30.0").replace("x_d = 2.5", "x_d = 1.0") + \
    "\n[waves]\nheight_m = 0.5\nperiod_s = 3.0\ndirection_deg = 15.0\nreflection = 0.9\n"
# the horizontal thrust gone (X, Y and yaw) with the same current: nothing can hold the vehicle
# off the wall (with surge alone gone, the evasion's sway and yaw keep it clear since session 16)
DEAD_SURGE = CURRENT_AT_STANDOFF + "".join(
    f'\n[[faults]]\nkind = "thruster"\nstart_s = 20.0\nduration_s = 70.0\naxis = "{ax}"\nmode = "weak"\ngain = 0.0\n'
    for ax in ("X", "Y", "N"))


@pytest.fixture(scope="module")
def runs():
    return dict(zip(("current", "waves", "dead"),
                    run_tasks(_run, [CURRENT_AT_STANDOFF, WAVES_AT_STANDOFF, DEAD_SURGE], jobs=2)))


def test_current_towards_the_wall_at_the_lowest_x_d_backs_off_in_too_near_and_never_touches(runs):
    s = runs["current"]
    assert s["collisions"] == 0 and s["deepest_penetration_m"] == 0.0 and not s["failed"]
    assert s["closest_wall_m"] > 0.5, s["closest_wall_m"]
    assert s["time_in_mode_s"].get("TOO NEAR", 0.0) > 10.0
    assert "LOST WALL" not in s["time_in_mode_s"]


def test_half_metre_waves_at_the_lowest_x_d_keep_half_a_metre_off_the_wall(runs):
    s = runs["waves"]
    assert s["collisions"] == 0
    assert s["closest_wall_m"] > 0.5, s["closest_wall_m"]


def test_a_run_that_touches_the_wall_is_failed_and_does_not_pass_through(runs):
    s = runs["dead"]
    assert s["failed"] and s["collisions"] >= 1
    assert s["failure"].startswith("collision: the hull touched wall #1 at ")
    assert 0.0 < s["deepest_penetration_m"] < 0.01
    assert s["contacts"][0]["t"] > 20.0
    assert s["min_wall_distance_m"] > -0.01      # the sonar head (the nose) never beyond the face


def test_sonarservo_run_exits_1_on_a_collision_and_writes_the_json(tmp_path, capsys):
    sc = tmp_path / "dead.toml"
    sc.write_text(DEAD_SURGE.replace("duration_s = 90.0", "duration_s = 40.0")
                  .replace("duration_s = 70.0", "duration_s = 20.0"))
    out = tmp_path / "m.json"
    assert run_main([str(sc), "--json", str(out)]) == 1
    s = json.loads(out.read_text())
    assert s["failed"] and s["collisions"] >= 1
    assert "the run failed: collision" in capsys.readouterr().err
