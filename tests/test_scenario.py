"""Scenario TOML: built-ins, defaults, errors naming file/table/key, schedules, build."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim.scenario import ScenarioError, initial_pose, load_scenario, parse_scenario, scenario_wall


def test_builtin_paper_calm_has_the_papers_figures():
    sc = load_scenario("paper-calm")
    assert (sc.setpoint.x_d, sc.setpoint.psi_d, sc.setpoint.z_d, sc.setpoint.ydot_d) == (2.5, 0.0, 0.75, 0.025)
    # kinematic gains as printed; dynamic gains = printed x tau_max, kv raised 4 -> 10 (docs/SCENARIOS.md)
    assert sc.gains.as_dict() == {"kx": 0.7, "kz": 0.5, "kpsi": 0.35, "ku": 20.0, "kv": 10.0, "kw": 20.0, "kr": 4.0,
                                  "ki_x": 2.0, "ki_y": 2.0, "ki_z": 3.0}  # integral action: ours
    assert (sc.x0, sc.psi0_deg, sc.z0, sc.model_error) == (4.0, 25.0, 0.2, 0.2)
    assert sc.sonar["rate_hz"] == 2.0
    assert sc.waves is None


def test_builtin_paper_waves_adds_the_medium_waves():
    sc = load_scenario("paper-waves")
    assert sc.waves == {"height_m": 0.15, "period_s": 1.5, "direction_deg": 30.0, "reflection": 0.9}
    assert sc.setpoint == load_scenario("paper-calm").setpoint


def test_waves_reflection_is_the_start_walls_and_bounded_0_to_1(tmp_path):
    from sim.scenario import ScenarioError, build
    from sim.waves import ReflectedSea
    sim, _, _ = build(load_scenario("paper-waves"), 1)
    assert isinstance(sim.world.waves, ReflectedSea) and sim.world.waves.coefficient == 0.9
    assert len(sim.wave_components.amp) == 2            # incident + reflected
    p = tmp_path / "r.toml"
    p.write_text("[waves]\nreflection = 1.5\n")
    with pytest.raises(ScenarioError, match=r"\[waves\] reflection"):
        load_scenario(p)


def test_empty_file_takes_documented_defaults(tmp_path):
    p = tmp_path / "empty.toml"
    p.write_text("")
    sc = load_scenario(p)
    assert sc.name == "empty"
    assert (sc.duration_s, sc.seed, sc.settle_s) == (120.0, 1, 40.0)
    assert sc.setpoint.x_d == 2.5 and sc.gains.kx == 0.7 and sc.gains.kv == 10.0 and sc.model_error == 0.2
    assert sc.sonar == {"rate_hz": 2.0, "range_m": 8.0, "bin_m": 0.02}
    assert sc.current is None and sc.schedule == ()


@pytest.mark.parametrize("text,needle", [
    ("[wavez]\nheight_m = 0.1\n", "[wavez]: unknown table"),
    ("[waves]\nheigth_m = 0.1\n", "[waves] heigth_m: unknown key"),
    ("[setpoint]\nx_d = \"abc\"\n", "[setpoint] x_d: 'abc' is not a number"),
    ("[setpoint]\npsi_d_deg = 70\n", "[setpoint] psi_d_deg: 70 is out of bounds [-45, 45] deg"),
    ("[gains]\nkx = -1\n", "[gains] kx: -1 is out of bounds [0.01, 5]"),
    ("[run]\nduration_s = 10\nsettle_s = 20\n", "[run] settle_s"),
    ("[run]\nseed = -3\n", "[run] seed: -3 is out of bounds [0, inf]"),
    ("[run]\nseed = 1.5\n", "[run] seed: 1.5 is not an integer"),
    ("[setpoint]\nx_d = \"3.1\"\n", "[setpoint] x_d: '3.1' is not a number"),
    ("[setpoint]\nz_d = nan\n", "[setpoint] z_d: nan is not a finite number"),
    ("[gains]\nkx = true\n", "[gains] kx: True is not a number"),
    ("[waves]\nheight_m = inf\n", "[waves] height_m: inf is not a finite number"),
    ("[[schedule]]\nt_s = 5\nkz = \"0.5\"\n", "[schedule #1] kz: '0.5' is not a number"),
    ("[vehicle]\nmass = 40\n", "[vehicle] mass: unknown vehicle parameter (known: rho, g, m,"),
    ("[[schedule]]\nx_d = 3.0\n", "[schedule #1] t_s: missing"),
    ("[[schedule]]\nt_s = 5\nfoo = 1\n", "[schedule #1] foo: unknown key"),
    ("[[schedule]]\nt_s = 5\nx_d = 0.1\n", "[schedule #1] x_d: 0.1 is out of bounds"),
    ("[run\n", "not valid TOML"),
])
def test_bad_scenarios_name_file_table_and_key(tmp_path, text, needle):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    msg = str(ei.value)
    assert str(p) in msg
    assert needle in msg


def test_missing_file_lists_the_builtins():
    with pytest.raises(ScenarioError, match="no such scenario file.*paper-calm, paper-waves"):
        load_scenario("/nonexistent/x.toml")


def test_schedule_sorted_and_validated():
    sc = parse_scenario("[run]\nduration_s = 100\n[[schedule]]\nt_s = 60\nx_d = 3.0\nkx = 0.9\n"
                        "[[schedule]]\nt_s = 20\npsi_d_deg = 10\n", "s", "inline")
    assert [it.t_s for it in sc.schedule] == [20.0, 60.0]
    assert sc.schedule[1].values == {"x_d": 3.0, "kx": 0.9}


def test_initial_pose_puts_the_sonar_at_the_requested_distance_and_yaw():
    sc = load_scenario("paper-calm")
    eta = initial_pose(sc)
    wall = scenario_wall()
    psi = eta[5]
    sonar = eta[:2] + 0.35 * np.array([math.cos(psi), math.sin(psi)])
    assert wall.distance(sonar) == pytest.approx(4.0, abs=1e-12)
    assert math.degrees(wall.relative_yaw(psi)) == pytest.approx(25.0, abs=1e-12)
    assert eta[2] == 0.2


def test_build_applies_vehicle_current_waves_and_keeps_the_nominal_model_on_the_reference(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text("[vehicle]\nm = 45.0\nYv = 30.0\n[current]\nspeed_mps = 0.1\ndirection_deg = 90\n"
                 "[waves]\nheight_m = 0.1\nperiod_s = 2.0\n[model]\nerror = 0.0\n[setpoint]\nx_d = 3.0\n")
    from sim.scenario import build
    sim, link, cfg = build(load_scenario(p), seed=4)
    assert sim.params["m"] == 45.0 and sim.params["Yv"] == 30.0      # the true vehicle
    assert cfg.model.params["m"] == 40.0 and cfg.model.Dl[1] == 15.0  # the controller's belief
    np.testing.assert_allclose(sim.world.current.velocity_ned(), [0.0, 0.1, 0.0], atol=1e-12)
    assert sim.world.waves.height_m == 0.1 and sim.world.waves.period_s == 2.0
    assert cfg.setpoint.x_d == 3.0
    assert sim.wall_truth().x == pytest.approx(4.0, abs=1e-9)


def test_build_seed_decides_the_model_error_signs():
    from sim.scenario import build
    sc = load_scenario("paper-calm")
    a = build(sc, 1)[2].model
    b = build(sc, 1)[2].model
    c = build(sc, 2)[2].model
    np.testing.assert_array_equal(a.Dl, b.Dl)
    assert not np.array_equal(a.Dl, c.Dl) or not np.array_equal(a.Dq, c.Dq)
    np.testing.assert_allclose(np.abs(a.Dl / np.array([12, 15, 25, 2, 2, 2]) - 1.0), 0.2, atol=1e-12)
