"""``sonarservo campaign``: seeded draws inside their documented distributions, every run a
scenario file that ``sonarservo run`` reproduces alone, success judged as documented, runs
through the executor (two local processes here)."""
from __future__ import annotations

import json
import tomllib

import pytest

from sim.experiments.campaign import (CAMPAIGN_FAULT_KINDS, DISTRIBUTIONS, FAULT_MARGIN_S, MIN_CLEARANCE_M,
                                      SONAR_LOSS_IN_CURRENT, judge, main, randomise, run_text)
from sim.experiments.run import main as run_main
from sim.faults import FAULT_KINDS
from sim.scenario import PAPER_WAVES, parse_scenario


def test_draws_are_seeded_per_run_and_inside_their_distributions():
    base = tomllib.loads(PAPER_WAVES)
    assert randomise(base, 7, 3, 120.0) == randomise(base, 7, 3, 120.0)
    assert randomise(base, 7, 3, 120.0) != randomise(base, 7, 4, 120.0)
    assert randomise(base, 7, 3, 120.0) != randomise(base, 8, 3, 120.0)
    kinds = set()
    for i in range(300):
        d = randomise(base, 1, i, 120.0)
        for (table, key), (lo, hi) in DISTRIBUTIONS.items():
            assert lo <= d[table][key] <= hi, (table, key, d[table][key])
        assert d["setpoint"] == base["setpoint"] and d["gains"] == base["gains"]
        for f in d.get("faults", []):
            kinds.add(f["kind"])
            assert FAULT_MARGIN_S <= f["start_s"] <= 120.0 - FAULT_MARGIN_S
            assert f["start_s"] + f["duration_s"] <= 120.0 - 10.0
        parse_scenario(run_text(PAPER_WAVES, "paper-waves", 1, i, 120.0), "r", "r")  # valid
    assert kinds == set(CAMPAIGN_FAULT_KINDS)   # (heartbeat_loss not drawn: the same runs as before it)


def test_the_sonar_lost_in_a_current_towards_the_wall_is_drawn_last_and_leaves_the_other_draws_alone():
    """The paired draw (a blackout and a 0.1-0.3 m/s current towards the start wall over one
    window) comes after every other draw: with it off, or on a run that does not get it, the
    run is what it was; with it, the two faults are inside their documented ranges."""
    base = tomllib.loads(PAPER_WAVES)
    paired = 0
    for i in range(200):
        off = randomise(base, 3, i, 300.0, sonar_loss_in_current=0.0)
        on = randomise(base, 3, i, 300.0)
        faults = on.get("faults", [])
        pair = faults[-2:] if [f["kind"] for f in faults[-2:]] == ["sonar_blackout", "current_surge"] \
            and faults[-2]["start_s"] == faults[-1]["start_s"] else []
        rest = [f for f in faults if not any(f is p for p in pair)]
        assert {k: v for k, v in on.items() if k != "faults"} == {k: v for k, v in off.items() if k != "faults"}
        assert rest == off.get("faults", [])
        if pair:
            paired += 1
            bo, cur = pair
            assert 10.0 <= bo["duration_s"] <= 90.0 and bo["rearm_after_s"] == 2.0
            assert cur["duration_s"] == bo["duration_s"]
            assert FAULT_MARGIN_S <= bo["start_s"] and bo["start_s"] + bo["duration_s"] <= 300.0 - FAULT_MARGIN_S
            assert 0.1 <= cur["speed_mps"] <= 0.3 and -30.0 <= cur["direction_deg"] <= 30.0  # wall normal 0 deg
    assert 10 <= paired <= 30                                  # p = 0.1 of 200
    # a tank's start wall: the current is towards that wall's normal (west wall: 270 deg)
    from sim.scenario import TANK_CIRCUIT, parse_scenario as parse, scenario_wall
    normal = scenario_wall(parse(TANK_CIRCUIT, "t", "t")).normal_deg
    text = run_text(TANK_CIRCUIT, "tank-circuit", 3, 0, 300.0, sonar_loss_in_current=1.0)
    cur = tomllib.loads(text)["faults"][-1]
    assert cur["kind"] == "current_surge"
    assert abs((cur["direction_deg"] - normal + 180.0) % 360.0 - 180.0) <= 30.0


def test_success_is_no_contact_half_a_metre_off_and_the_expected_end_mode():
    ok = {"collisions": 0, "failure": None, "closest_wall_m": 2.0, "final_mode": "SERVOING",
          "mode_changes": [[0.2, "SERVOING", "wall acquired"]]}
    assert judge(ok, "SERVOING", 120.0) == (True, "")
    assert judge({**ok, "collisions": 1, "failure": "collision: x"}, "SERVOING", 120.0) == (False, "collision: x")
    assert not judge({**ok, "closest_wall_m": MIN_CLEARANCE_M - 0.01}, "SERVOING", 120.0)[0]
    bad = judge({**ok, "final_mode": "FAILSAFE", "mode_changes": [[9.0, "FAILSAFE", "stop command"]]},
                "SERVOING", 120.0)
    assert bad == (False, "ended FAILSAFE (expected SERVOING): stop command")
    assert judge({"error": "FloatingPointError: x"}, "SERVOING", 120.0)[0] is False


def test_campaign_reports_and_any_run_is_reproduced_alone_by_sonarservo_run(tmp_path, capsys):
    out = tmp_path / "c.json"
    rc = main(["paper-waves", "--runs", "3", "--seed", "5", "--duration", "80", "--jobs", "2",
               "--fault-probability", "1", "--json", str(out), "--csv", str(tmp_path / "c.csv")])
    rep = json.loads(out.read_text())
    assert rc == (0 if rep["summary"]["successes"] == 3 else 1)
    assert rep["summary"]["runs"] == 3 and len(rep["runs"]) == 3
    assert all(r["fault"] in (*FAULT_KINDS, SONAR_LOSS_IN_CURRENT) for r in rep["runs"])
    assert len((tmp_path / "c.csv").read_text().splitlines()) == 4
    text = capsys.readouterr().out
    assert "success" in text and "--write-scenario INDEX run.toml" in text
    row = rep["runs"][1]
    path = tmp_path / "run1.toml"
    assert main(["paper-waves", "--runs", "3", "--seed", "5", "--duration", "80",
                 "--fault-probability", "1", "--write-scenario", "1", str(path)]) == 0
    alone = tmp_path / "alone.json"
    run_main([str(path), "--json", str(alone)])
    s = json.loads(alone.read_text())
    assert s["seed"] == row["seed"]
    for k in ("closest_wall_m", "collisions", "final_mode", "ex_max_m", "ez_max_m"):
        assert s[k] == row[k], k


@pytest.mark.parametrize("argv,msg", [(["--runs", "0"], "--runs: 0 is less than 1; expected an integer >= 1"),
                                      (["--runs", "3", "--write-scenario", "3", "x.toml"],
                                       "--write-scenario: RUN_INDEX 3 is not in 0..2"),
                                      (["--runs", "3", "--fault-probability", "2"], "--fault-probability: 2"),
                                      (["--runs", "3", "--sonar-loss-in-current", "-1"],
                                       "--sonar-loss-in-current: -1"),
                                      (["--runs", "3", "--duration", "30"], "--duration: 30")])
def test_bad_options_are_one_line_errors(argv, msg, capsys):
    assert main(["paper-waves", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sonarservo campaign: ") and msg in err


def test_a_run_carried_to_its_walls_true_end_by_a_current_is_judged_by_the_truth():
    """Campaign bluerov2-wall --seed 0 run 146: a 0.08 m/s current along the 30 m wall carries
    the vehicle to the wall's end before 80 s are out, and it ends in WALL END with the true
    end 0.88 m ahead (look-ahead 1.5 m): the right mode, not a failure to end SERVOING. A WALL
    END with the true end 5 m ahead (a false end) still fails, and so does any contact."""
    run = {"collisions": 0, "failure": None, "closest_wall_m": 1.45, "final_mode": "WALL END",
           "final_end_distance_m": 0.876, "mode_changes": [[78.5, "WALL END", "wall ends 0.98 m ahead"]]}
    assert judge(run, "SERVOING", 80.0, 1.5) == (True, "")
    assert judge(run, "SERVOING", 80.0, 0.3)[0] is False        # beyond look-ahead + hysteresis
    false_end = dict(run, final_end_distance_m=5.0)
    ok, why = judge(false_end, "SERVOING", 80.0, 1.5)
    assert not ok and why.startswith("ended WALL END (expected SERVOING)")
    touched = dict(run, collisions=3, failure="hull contact at 60.2 s")
    assert judge(touched, "SERVOING", 80.0, 1.5) == (False, "hull contact at 60.2 s")
