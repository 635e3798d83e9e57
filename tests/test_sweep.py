"""``sonarservo sweep`` (sim/experiments/sweep): docs/VEHICLE.md §2.2 robustness sweeps of the TRUE vehicle,
and the thruster gain the sweep needs (sim.params ``thrust_gain``, applied by the Simulator)."""
from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sim.experiments import sweep
from sim.experiments.sweep import (FACTORS, PAPER_BOUNDS, Bounds, SeedRun, case_params, case_scenario, first_to_fail,
                        latin_hypercube, lhs_cases, parse_bounds, parse_seeds, score, single_cases)
from sim import dynamics as dyn
from sim.params import make_params
from sim.scenario import build, load_scenario, parse_scenario
from test_paper_runs import CALM, WAVES

REPO = str(Path(__file__).resolve().parents[1])


def _case(label: str):
    return next(c for c in single_cases() if c.label == label)


# ---------------------------------------------------------------- cases
def test_latin_hypercube_puts_one_sample_in_each_stratum_of_every_factor():
    n = 12
    u = latin_hypercube(n, len(FACTORS), np.random.default_rng(7))
    assert u.shape == (n, 8) and (u >= 0).all() and (u < 1).all()
    for j in range(u.shape[1]):
        assert sorted(np.floor(u[:, j] * n).astype(int)) == list(range(n))
    # mapped onto the ranges, each factor's samples still fall one per stratum of its range
    # (log strata for linear damping x0.3..x3)
    cases = lhs_cases(n, 7)
    for f in FACTORS:
        v = np.array([c.values[f.name] for c in cases])
        assert (v >= f.lo).all() and (v <= f.hi).all(), f.name
        w = np.log(v / f.lo) / np.log(f.hi / f.lo) if f.log else (v - f.lo) / (f.hi - f.lo)
        assert sorted(np.floor(w * n).astype(int)) == list(range(n)), f.name


def test_latin_hypercube_cases_are_reproducible_by_seed():
    a, b, c = lhs_cases(6, 3), lhs_cases(6, 3), lhs_cases(6, 4)
    assert [x.values for x in a] == [x.values for x in b]
    assert [x.vehicle for x in a] == [x.vehicle for x in b]
    assert [x.values for x in a] != [x.values for x in c]
    assert [x.label for x in a] == [f"lhs {i}" for i in range(1, 7)]


def test_single_builds_two_extremes_per_factor_plus_nominal():
    cases = single_cases()
    assert len(cases) == 2 * 8 + 1
    assert cases[0].label == "nominal" and cases[0].vehicle == {} and cases[0].distance() == 0.0
    for c in cases[1:]:
        (name, value), = c.changed().items()       # exactly one factor away from nominal
        f = sweep.factor(name)
        assert value in (f.lo, f.hi) and c.distance() == pytest.approx(1.0)
    assert [c.label for c in cases[1:5]] == ["added mass x0.5", "added mass x1.5",
                                             "linear damping x0.3", "linear damping x3"]


def test_linear_damping_x3_case_sets_Xu_36_on_the_true_vehicle_only():
    sc = load_scenario("paper-calm")
    case = _case("linear damping x3")
    p = case_params(sc, case)
    assert (p["Xu"], p["Yv"], p["Zw"], p["Kp"], p["Mq"], p["Nr"]) == pytest.approx((36, 45, 75, 6, 6, 6))
    assert p["Xuu"] == 60.0 and p["m"] == 40.0                    # nothing else moves
    simulator, _, cfg = build(case_scenario(sc, case), 1)
    assert simulator.params["Xu"] == pytest.approx(36.0)
    assert cfg.model.Dl[0] == pytest.approx(12.0, rel=0.21)       # the controller keeps its model


def test_mass_60_case_keeps_buoyancy_minus_weight_at_buoy_excess():
    p = case_params(load_scenario("paper-calm"), _case("mass 60 kg"))
    assert p["m"] == 60.0
    W, B = dyn.weight_buoyancy(p)
    assert W == pytest.approx(60 * 9.81) and B - W == pytest.approx(p["buoy_excess_N"]) == 0.0
    P = dyn.pack_params(p)                                         # what the compiled dynamics use
    assert P[dyn.P_B] - P[dyn.P_W] == pytest.approx(0.0, abs=1e-9)
    # with the buoyancy factor as well, B - W is exactly that factor's value
    for c in lhs_cases(4, 2):
        W, B = dyn.weight_buoyancy(case_params(load_scenario("paper-calm"), c))
        assert B - W == pytest.approx(c.values["buoyancy"])


def test_each_factor_sets_the_parameters_vehicle_md_names():
    sc = load_scenario("paper-calm")
    expect = {
        "added mass x0.5": {"Xud": 6.0, "Yvd": 20.0, "Nrd": 0.55},
        "quadratic damping x1.5": {"Xuu": 90.0, "Yvv": 225.0, "Nrr": 13.5},
        "BG 0.080 m": {"r_bg": (0.0, 0.0, 0.08)},
        "buoyancy -2 N": {"buoy_excess_N": -2.0},
        "thruster gain x0.8": {"thrust_gain": 0.8},
        "mass 30 kg": {"m": 30.0},
        "inertia x1.3": {"Ix": 1.95, "Iy": 2.08, "Iz": 2.34},
    }
    for label, want in expect.items():
        p = case_params(sc, _case(label))
        for k, v in want.items():
            assert p[k] == pytest.approx(v), (label, k)


def test_a_case_merges_over_the_scenarios_own_vehicle_table(tmp_path):
    sc = parse_scenario("[vehicle]\nT_thr = 0.3\nXu = 20.0\n", "mine", "mine.toml")
    case = single_cases(base=make_params(sc.vehicle))[4]          # linear damping x3 of *this* vehicle
    assert case.label == "linear damping x3"
    p = case_params(sc, case)
    assert p["T_thr"] == 0.3 and p["Xu"] == pytest.approx(60.0)
    assert sc.vehicle == {"T_thr": 0.3, "Xu": 20.0}                # the scenario itself is untouched


# ---------------------------------------------------------------- thrust gain
def test_thrust_gain_0_8_lowers_steady_surge_speed_as_the_damping_law_predicts():
    """X = 20 N: 0.486 m/s at gain 1, 0.426 m/s at 0.8 = (-Xu + sqrt(Xu^2 + 4 Xuu 0.8 X)) / (2 Xuu):
    x0.877, between the linear-drag x0.8 and the quadratic-drag sqrt(0.8) = x0.894."""
    from sim.simulator import Simulator
    from sim.world import World

    def terminal(gain: float) -> tuple[float, float]:
        s = Simulator(make_params({"thrust_gain": gain}), World((), 4.0), [0, 0, 1, 0, 0, 0],
                      np.zeros(6), 1, sensors_config=False, sonar_config=False)
        s.arm()
        s.set_tau([20.0, 0.0, 0.0, 0.0])
        s.step(3000)                                               # 30 s, time constant ~4 s
        return float(s.nu[0]), float(s.thrust[0])

    law = lambda X: (-12.0 + math.sqrt(144.0 + 4 * 60.0 * X)) / 120.0   # noqa: E731
    u1, thr1 = terminal(1.0)
    u08, thr08 = terminal(0.8)
    assert u1 == pytest.approx(0.486, abs=1e-3) and u08 == pytest.approx(0.426, abs=1e-3)
    assert u08 == pytest.approx(law(16.0), rel=1e-4)
    assert 0.8 < u08 / u1 < math.sqrt(0.8)
    assert thr1 == pytest.approx(20.0) and thr08 == pytest.approx(16.0)   # produced thrust


# ---------------------------------------------------------------- bounds and scoring
def test_bounds_are_the_paper_figures_test_paper_runs_asserts():
    assert PAPER_BOUNDS["paper-calm"].as_dict() == CALM
    assert PAPER_BOUNDS["paper-waves"].as_dict() == WAVES
    b = parse_bounds("eydot=0.01, epsi_deg=3", PAPER_BOUNDS["paper-calm"])
    assert b == Bounds(0.05, 3.0, 0.03, 0.01)
    for bad, word in (("foo=1", "unknown key 'foo'"), ("ex", "not KEY=VALUE"), ("ex=abc", "not a number"),
                      ("ez=-1", "positive")):
        with pytest.raises(ValueError, match=word):
            parse_bounds(bad, b)


def test_seeds_accept_ranges_and_lists_and_refuse_backwards_ranges():
    assert parse_seeds("1-3") == [1, 2, 3] and parse_seeds("2,5") == [2, 5] and parse_seeds("1-2,7") == [1, 2, 7]
    for bad, word in (("3-1", "ends"), ("a", "not N"), ("1,1", "repeats"), ("-2", "not N")):
        with pytest.raises(ValueError, match=word):
            parse_seeds(bad)


def _summary(**kw) -> dict:
    s = {"ex_max_m": 0.02, "epsi_max_deg": 0.1, "ez_max_m": 0.004, "eydot_max_mps": 0.002}
    s.update(kw)
    return s


def test_a_case_fails_on_its_worst_seed_and_first_to_fail_is_nearest_nominal():
    b = PAPER_BOUNDS["paper-calm"]
    c0, c1, c2 = lhs_cases(3, 1)
    ok = score(c0, [SeedRun(1, _summary()), SeedRun(2, _summary(ex_max_m=0.049))], b)
    assert ok.passed and ok.worst["ex_max_m"] == 0.049 and ok.ratio == pytest.approx(0.98)
    bad = score(c1, [SeedRun(1, _summary()), SeedRun(2, _summary(eydot_max_mps=0.0061))], b)
    assert not bad.passed and bad.failures[0].text() == "eydot 6.1 mm/s > 5"
    gone = score(c2, [SeedRun(1, None, "FloatingPointError: ...")], b)
    assert not gone.passed and gone.failures[0].text() == "diverged"
    near = min((bad, gone), key=lambda r: r.case.distance())
    assert first_to_fail([ok, bad, gone]) is near
    assert first_to_fail([ok]) is None
    line = sweep.summary_line([ok, bad])
    assert line.startswith("1/2 cases pass; first to fail: lhs 2: ") and "(eydot 6.1 mm/s > 5, " in line


# ---------------------------------------------------------------- the command
def test_sweep_command_runs_linear_damping_extremes_and_reports_pass_fail_per_case(tmp_path):
    from sim.scenario import PAPER_CALM
    js, cs = tmp_path / "sweep.json", tmp_path / "sweep.csv"
    # the paper's controller (integral action off), where a damping mismatch shows
    paper = tmp_path / "paper-calm-no-integral.toml"
    text = PAPER_CALM
    for k in ("ki_x", "ki_y", "ki_z"):
        text = text.replace(f"{k} = ", f"{k} = 0.0  # ")
    paper.write_text(text)
    proc = subprocess.run([sys.executable, "-m", "sonarservo", "sweep", str(paper), "--single",
                           "--factors", "linear_damping", "--duration", "60", "--jobs", "2",
                           "--json", str(js), "--csv", str(cs)],
                          cwd=REPO, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(js.read_text())
    assert [c["label"] for c in doc["cases"]] == ["nominal", "linear damping x0.3", "linear damping x3"]
    assert all(c["result"] in ("PASS", "FAIL") for c in doc["cases"])
    nominal, low, high = doc["cases"]
    assert nominal["result"] == "PASS" and nominal["vehicle"] == {}
    assert low["vehicle"]["Xu"] == pytest.approx(3.6) and high["vehicle"]["Xu"] == pytest.approx(36.0)
    assert low["values"] == {"linear_damping": 0.3}
    for c in doc["cases"]:
        (run,) = c["seeds"]
        assert run["seed"] == 1 and run["summary"]["duration_s"] == 60.0
        assert c["worst"]["eydot_max_mps"] == run["summary"]["eydot_max_mps"]
    # the controller's +-20 % damping model against x0.3 / x3 of it: the along-wall speed is off
    assert low["worst"]["eydot_max_mps"] > 2 * nominal["worst"]["eydot_max_mps"]
    assert doc["passed"] + sum(c["result"] == "FAIL" for c in doc["cases"]) == doc["total"] == 3
    out = proc.stdout
    assert "linear damping x0.3" in out and out.count("PASS") + out.count("FAIL") == 3
    assert doc["summary"] in out and f"{doc['passed']}/3 cases pass" in out
    rows = list(csv.DictReader(cs.open()))
    assert [r["label"] for r in rows] == [c["label"] for c in doc["cases"]]
    assert [r["case_result"] for r in rows] == [c["result"] for c in doc["cases"]]


@pytest.mark.parametrize("args, message", [
    (["no-such-scenario"], "no-such-scenario: no such scenario file"),
    (["paper-calm", "--lhs", "abc"], "--lhs: 'abc' is not an integer; expected an integer >= 1"),
    (["paper-calm", "--seeds", "3-1"], "--seeds: '3-1': the range ends (1) before it starts (3)"),
    (["paper-calm", "--bounds", "exx=0.05"], "--bounds: unknown key 'exx'"),
    (["paper-calm", "--factors", "mass,drag"], "--factors: unknown factor 'drag'"),
    (["paper-calm", "--duration", "-5"], "--duration: -5 is negative; expected a number > 0 s"),
])
def test_bad_input_exits_2_with_one_line_naming_what_was_wrong(args, message, capsys):
    assert sweep.main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("sonarservo sweep: ") and message in err
    assert "Traceback" not in err


def test_bad_input_through_the_installed_command_has_no_traceback():
    proc = subprocess.run([sys.executable, "-m", "sonarservo", "sweep", "paper-calm", "--lhs", "abc"],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr == "sonarservo sweep: --lhs: 'abc' is not an integer; expected an integer >= 1\n"


# ---------------------------------------------------------------- the Dask path (sim.experiments.executor)
_RUN_KEYS = ("ex_max_m", "epsi_max_deg", "ez_max_m", "eydot_max_mps", "ex_rms_m", "epsi_rms_deg", "ez_rms_m",
             "eydot_rms_mps", "min_wall_distance_m", "fixes_accepted", "fixes_rejected",
             "saturation_fraction", "final_mode", "ticks")


def _metrics(results) -> list[list[dict]]:
    return [[{k: run.summary[k] for k in _RUN_KEYS} for run in r.runs] for r in results]


@pytest.fixture(scope="module")
def dask_cluster():
    """A real Dask scheduler on loopback TCP with two single-threaded worker processes."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None, protocol="tcp") as cluster:
        yield cluster


def test_sweep_on_a_dask_cluster_gives_the_same_runs_as_in_this_process(dask_cluster):
    sc = load_scenario("paper-calm")
    cases = single_cases([sweep.factor("linear_damping")])
    seen = []
    on_dask = sweep.run_sweep(sc, cases, [1, 2], PAPER_BOUNDS["paper-calm"], 8.0,
                              scheduler=dask_cluster.scheduler_address,
                              progress=lambda done, total, case, run: seen.append((done, total, case.label, run.seed)))
    here = sweep.run_sweep(sc, cases, [1, 2], PAPER_BOUNDS["paper-calm"], 8.0, jobs=1)
    assert _metrics(on_dask) == _metrics(here)
    assert [r.case.label for r in on_dask] == ["nominal", "linear damping x0.3", "linear damping x3"]
    assert sorted(d for d, *_ in seen) == list(range(1, 7)) and {t for _, t, *_ in seen} == {6}
    assert sorted((label, seed) for *_, label, seed in seen) == sorted((c.label, s) for c in cases for s in (1, 2))


def test_sweep_command_with_scheduler_runs_on_the_cluster(dask_cluster, tmp_path, capsys):
    """The command's ``main`` in the test's process (the cluster's workers are processes of
    their own; the installed command's process: the linear damping sweep above)."""
    js = tmp_path / "sweep.json"
    addr = dask_cluster.scheduler_address
    code = sweep.main(["paper-calm", "--single", "--factors", "buoyancy", "--duration", "8",
                       "--scheduler", addr, "--json", str(js)])
    said = capsys.readouterr()
    assert code == 0, said.err
    assert f"Dask at {addr}" in said.out and "3 runs in" in said.out
    doc = json.loads(js.read_text())
    assert [c["label"] for c in doc["cases"]] == ["nominal", "buoyancy -2 N", "buoyancy +2 N"]
    assert all(c["seeds"][0]["summary"]["duration_s"] == 8.0 for c in doc["cases"])


def test_sweep_with_an_unreachable_scheduler_exits_2_naming_it(monkeypatch, capsys):
    from sim.experiments import executor
    monkeypatch.setattr(executor, "CONNECT_TIMEOUT_S", 0.5)
    assert sweep.main(["paper-calm", "--factors", "mass", "--duration", "5",
                       "--scheduler", "tcp://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[-1].startswith("sonarservo sweep: --scheduler: cannot connect to 'tcp://127.0.0.1:9'")
