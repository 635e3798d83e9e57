"""The paper's closed-loop figures (§III) on the simulator, scored on the TRUE state, and the
headless ``sonarservo run`` command (JSON, CSV, recording)."""
from __future__ import annotations

import csv
import json

import pytest

from core.recording.reader import read_recording
from flights import selected_values
from sim.experiments.executor import run_tasks
from sim.experiments.run import main, run_scenario
from sim.scenario import load_scenario

# paper §III steady-state bounds: x (m), psi (deg), z (m), along-wall speed (m/s, 1 s averages)
CALM = {"ex_max_m": 0.05, "epsi_max_deg": 5.0, "ez_max_m": 0.03, "eydot_max_mps": 0.005}
WAVES = {"ex_max_m": 0.08, "epsi_max_deg": 10.0, "ez_max_m": 0.05, "eydot_max_mps": 0.02}
# the acceptance: seeds 1 to 10 of each scenario (a 120 s run costs about 2 s of CPU);
# seeds 1-3 in every suite run, 4-10 marked slow (the same bounds on seven more seeds)
CALM_SEEDS = tuple(range(1, 11))
WAVES_SEEDS = tuple(range(1, 11))


def _params(seeds: tuple) -> list:
    return [s if s <= 3 else pytest.param(s, marks=pytest.mark.slow) for s in seeds]


def _check(summary: dict, bounds: dict) -> None:
    for key, bound in bounds.items():
        assert summary[key] <= bound, f"{key} = {summary[key]:.4f} > {bound} ({summary})"
    assert summary["min_wall_distance_m"] > 2.0          # never closer than 0.5 m inside x_d
    assert summary["fixes_rejected"] <= 0.05 * summary["fixes_accepted"]
    assert summary["servoing_fraction_after_settle"] == 1.0
    assert summary["final_mode"] == "SERVOING"


def _summary(task: tuple[str, int]) -> dict:
    name, seed = task
    return run_scenario(load_scenario(name), seed, keep_series=False)["summary"]


def _runs(name: str, seeds: tuple[int, ...]) -> dict[int, dict]:
    """The seeds' run summaries, two at a time (the suite runs on 2 cores)."""
    return dict(zip(seeds, run_tasks(_summary, [(name, s) for s in seeds], jobs=2)))


@pytest.fixture(scope="module")
def calm_runs(request) -> dict[int, dict]:
    """The selected seeds' runs of paper-calm."""
    return _runs("paper-calm", selected_values(
        request, "test_paper_calm_meets_the_papers_steady_state_bounds", "seed"))


@pytest.fixture(scope="module")
def waves_runs(request) -> dict[int, dict]:
    """The selected seeds' runs of paper-waves (at least seeds 1-3: the turn's test's)."""
    seeds = selected_values(request, "test_paper_waves_meets_the_papers_bounds_under_medium_waves",
                            "seed")
    return _runs("paper-waves", tuple(sorted(set(seeds) | {1, 2, 3})))


@pytest.mark.parametrize("seed", _params(CALM_SEEDS))
def test_paper_calm_meets_the_papers_steady_state_bounds(calm_runs, seed):
    _check(calm_runs[seed], CALM)


@pytest.mark.parametrize("seed", _params(WAVES_SEEDS))
def test_paper_waves_meets_the_papers_bounds_under_medium_waves(waves_runs, seed):
    _check(waves_runs[seed], WAVES)


def test_paper_waves_turn_the_vehicle_by_2_to_10_deg_as_the_papers_waves_did(waves_runs):
    """The paper's medium waves kept the yaw within +-10 deg; waves that hardly turn the
    vehicle would leave the yaw loop untested (issue: worst over seeds 1-10 in 2-10 deg; over the
    seeds flown: 1-3 in the suite's run, 2.24 deg, every seed with the slow ones)."""
    worst = max(s["epsi_max_deg"] for s in waves_runs.values())
    assert 2.0 <= worst <= 10.0, worst


def test_paper_calm_converges_from_4m_and_25deg_within_the_settle_time():
    """The start is really away from the setpoint, and the errors shrink by the settle time."""
    res = run_scenario(load_scenario("paper-calm"), 1, duration=45.0)
    series = res["series"]
    t, x_true, psi_true = series[:, 0], series[:, 1], series[:, 4]
    assert x_true[0] == pytest.approx(4.0, abs=0.01) and psi_true[0] == pytest.approx(25.0, abs=0.2)
    late = t >= 40.0
    assert abs(x_true[late] - 2.5).max() < 0.05 and abs(psi_true[late]).max() < 5.0
    assert res["modes"][0] == "SEARCHING" and res["modes"][-1] == "SERVOING"


def test_sonarservo_run_writes_json_csv_and_a_record(tmp_path, capsys):
    js, cs, rec = tmp_path / "m.json", tmp_path / "s.csv", tmp_path / "r.mcap"
    rc = main(["paper-calm", "--seed", "3", "--duration", "6", "--json", str(js), "--csv", str(cs),
               "--record", str(rec)])
    assert rc == 0
    out = capsys.readouterr().out
    assert "scenario paper-calm  seed 3" in out and "x real time" in out
    summary = json.loads(js.read_text())
    for key in ("scenario", "seed", "duration_s", "settle_s", "ex_max_m", "epsi_max_deg", "ez_max_m",
                "eydot_max_mps", "ex_rms_m", "epsi_rms_deg", "ez_rms_m", "min_wall_distance_m",
                "fixes_accepted", "fixes_rejected", "saturation_fraction", "wall_time_s", "realtime_factor"):
        assert key in summary
    assert summary["seed"] == 3 and summary["duration_s"] == 6.0 and summary["settle_s"] <= 6.0
    rows = list(csv.DictReader(cs.open()))
    assert len(rows) == 300                                  # 6 s at 50 Hz
    assert float(rows[0]["x_true"]) == pytest.approx(4.0, abs=0.01)
    assert rows[-1]["mode"] == "SERVOING"
    assert float(rows[-1]["x_true"]) < 3.8                   # it moved towards the wall
    log = read_recording(rec)
    assert log.finished and set(log.metadata) == {"header", "recording", "summary"}
    assert log.metadata["recording"]["format"] == "3"       # the high-rate channels, the image and the fix as CDR
    assert "/sonarservo/tick" in log.metadata["recording"]["cdr"].split()
    assert log.topic("/sonarservo/journal/mode") and len(log.topic("/sonarservo/tick")) == 300
    assert len(log.topic("/sonarservo/fix")) == summary["fixes_accepted"] + summary["fixes_rejected"]
    first_cmd = log.topic("/sonarservo/journal/command")[0].data
    assert first_cmd["command"] == {"op": "arm"} and first_cmd["ack"]["ok"] is True


def test_sonarservo_run_json_to_stdout_and_bad_input(tmp_path, capsys):
    assert main(["paper-waves", "--duration", "2", "--json", "-"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["scenario"] == "paper-waves" and summary["seed"] == 1
    bad = tmp_path / "bad.toml"
    bad.write_text("[gains]\nkx = 'fast'\n")
    assert main([str(bad)]) == 2
    err = capsys.readouterr().err
    assert f"{bad}: [gains] kx: 'fast' is not a number" in err
    assert main(["paper-calm", "--duration", "-1"]) == 2
    assert "--duration" in capsys.readouterr().err


def test_schedule_changes_the_setpoint_through_the_engine_at_its_time(tmp_path):
    p = tmp_path / "step.toml"
    p.write_text("[run]\nduration_s = 4.0\nsettle_s = 1.0\n[[schedule]]\nt_s = 2.0\nx_d = 3.0\nkx = 0.9\n")
    rec = tmp_path / "r.mcap"
    res = run_scenario(load_scenario(p), 1, record=str(rec))
    s = res["series"]
    t, x_d = s[:, 0], s[:, 3]
    assert (x_d[t < 2.0 - 1e-9] == 2.5).all() and (x_d[t >= 2.0 - 1e-9] == 3.0).all()
    cmds = [m.data for m in read_recording(rec).topic("/sonarservo/journal/command")]
    assert cmds[1]["t"] == pytest.approx(2.0)
    assert cmds[1]["ack"] == {"ok": True, "op": "set", "applied": {"x_d": 3.0, "kx": 0.9}}


def test_run_applies_the_defaults_the_console_saved(tmp_path, capsys):
    """'save as defaults' in the console writes a file that `sonarservo run` then loads."""
    from core.engine import Engine
    from sim.scenario import build
    _, link, cfg = build(load_scenario("paper-calm"), 1)
    eng = Engine(link, cfg)
    saved = tmp_path / "defaults.toml"
    assert eng.command({"op": "set", "key": "x_d", "value": 3.0})["ok"]
    assert eng.command({"op": "set", "key": "kx", "value": 0.9})["ok"]
    assert eng.command({"op": "save_defaults", "path": str(saved)})["ok"]
    js = tmp_path / "m.json"
    assert main(["paper-calm", "--duration", "30", "--defaults", str(saved), "--json", str(js)]) == 0
    assert f"operator defaults applied from {saved}" in capsys.readouterr().out
    rows_summary = json.loads(js.read_text())
    assert rows_summary["defaults_file"] == str(saved)
    # the vehicle settles at the saved 3.0 m, not the scenario's 2.5 m (truth within 6 cm)
    res = run_scenario(load_scenario("paper-calm"), 1, duration=30.0, defaults_file=str(saved))
    assert abs(res["series"][-1, 1] - 3.0) < 0.06
    assert main(["paper-calm", "--defaults", str(tmp_path / "missing.toml")]) == 2
    assert "no file" in capsys.readouterr().err
