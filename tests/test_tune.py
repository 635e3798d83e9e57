"""``sonarservo tune`` (sim/experiments/tune): the cost, the search space, the Optuna study on
the one execution path (local processes and a Dask LocalCluster), resuming, and what it writes."""
from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import optuna
import pytest

from core.defaults import load_defaults
from sim.experiments import tune
from sim.experiments.executor import Executor
from sim.experiments.run import run_scenario
from sim.experiments.sweep import PAPER_BOUNDS
from sim.experiments.tune import (ErrorSeries, Param, RunCost, TuneError, TuneSpec, error_series,
                                  parse_param, run_cost, settling_time, trial_cost)
from sim.scenario import load_scenario

REPO = str(Path(__file__).resolve().parents[1])


def _tune(*args: str, cwd: Path, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sonarservo", "tune", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "PYTHONPATH": REPO})


def _journal(path: Path, name: str = "sonarservo-tune") -> optuna.Study:
    from optuna.storages.journal import JournalFileBackend, JournalStorage
    return optuna.load_study(study_name=name, storage=JournalStorage(JournalFileBackend(str(path))))


def _complete(study: optuna.Study) -> list:
    return [t for t in study.get_trials() if t.state == optuna.trial.TrialState.COMPLETE]


def _independent_cost(scenario, gains: dict, seeds, duration: float) -> float:
    """A trial's cost recomputed here from fresh runs: mean J over the seeds."""
    costs = []
    for s in seeds:
        out = run_scenario(tune.with_gains(scenario, gains), s, duration, keep_series=True)
        costs.append(run_cost(scenario.name, s, out["summary"], out["series"], PAPER_BOUNDS[scenario.name]).cost)
    return float(np.mean(costs))


# ---------------------------------------------------------------- the cost
def test_the_costs_error_series_give_the_run_summarys_max_and_rms_errors():
    out = run_scenario(load_scenario("paper-waves"), 2, 16.0, keep_series=True)
    s, err = out["summary"], error_series(out["series"])
    for name, kmax, krms, _ in tune.AXES:
        t, e = err.axis(name)
        m = t >= s["settle_s"] - 1e-9
        assert np.abs(e[m]).max() == pytest.approx(s[kmax], rel=1e-12), name
        assert np.sqrt(np.mean(e[m] ** 2)) == pytest.approx(s[krms], rel=1e-12), name
    assert err.tau.shape == (len(err.t), 4)


def _errors(t: np.ndarray, e_x: np.ndarray) -> ErrorSeries:
    z = np.zeros_like(t)
    return ErrorSeries(t, e_x, z, z, t, z, np.zeros((len(t), 4)))


def test_settling_time_is_when_every_error_stays_inside_its_bound_to_the_end():
    b = PAPER_BOUNDS["paper-calm"]                          # ex 5 cm
    t = np.arange(0, 10, 0.02)
    e = np.where(t < 3.0, 0.2, 0.01)
    e[(t > 4.0) & (t < 4.5)] = 0.06                         # a 6 cm excursion at 4-4.5 s
    assert settling_time(_errors(t, e), b, 10.0) == pytest.approx(4.5, abs=0.021)
    assert settling_time(_errors(t, np.full_like(t, 0.01)), b, 10.0) == 0.0
    e_end = np.where(t > 9.0, 0.07, 0.01)                   # outside at the end: never settled
    assert settling_time(_errors(t, e_end), b, 10.0) == 10.0


def test_effort_is_the_mean_rms_of_the_normalised_thrust_after_settle():
    t = np.arange(0, 4, 0.5)
    tau = np.zeros((len(t), 4))
    tau[t >= 2, 0] = 40.0                                   # full surge from 2 s: 1 on one of 4 axes
    tau[t < 2, 1] = 20.0                                    # full sway before settle: not counted
    z = np.zeros_like(t)
    assert tune.effort(ErrorSeries(t, z, z, z, t, z, tau), 2.0) == pytest.approx(0.25)


def _run(seed: int, cost: float, closest: float, error: str | None = None) -> RunCost:
    terms = {k: cost / 5 for k in tune.TERMS} | {"settling_time_s": 10.0 * seed}
    metrics = {"ex_max_m": 0.01 * seed, "epsi_max_deg": 0.1, "ez_max_m": 0.01, "eydot_max_mps": 0.001,
               "min_wall_distance_m": closest}
    return RunCost("paper-calm", seed, cost, {} if error else terms, {} if error else metrics, error)


def test_a_trial_that_comes_closer_than_the_standoff_ranks_after_every_feasible_one():
    ok = trial_cost([_run(1, 0.5, 2.4), _run(2, 0.7, 2.3)], 1.0)
    assert ok.feasible and ok.value == pytest.approx(0.6) == ok.cost
    assert ok.worst["ex_max_m"] == pytest.approx(0.02) and ok.worst["min_wall_distance_m"] == 2.3
    assert ok.terms["settling_time_s"] == 20.0
    close = trial_cost([_run(1, 0.1, 2.4), _run(2, 0.1, 0.8)], 1.0)     # better cost, 0.2 m too close
    assert not close.feasible and close.violation_m == pytest.approx(0.2)
    assert close.value == pytest.approx(tune.INFEASIBLE_COST + 20.0) and close.cost == pytest.approx(0.1)
    assert close.value > ok.value
    gone = trial_cost([_run(1, 0.1, 2.4), _run(2, math.nan, math.nan, "FloatingPointError: x")], 1.0)
    assert gone.diverged and not gone.feasible and gone.value == tune.DIVERGED_COST


# ---------------------------------------------------------------- the search space
def test_param_takes_a_gain_a_range_and_an_optional_log_scale():
    assert parse_param("kx=0.3:1.5") == Param("kx", 0.3, 1.5, False)
    assert parse_param(" kv = 2 : 40 : log") == Param("kv", 2.0, 40.0, True)
    assert parse_param("kv=2:40:log").text() == "kv=2:40:log"


@pytest.mark.parametrize("text, message", [
    ("kq=1:2", "'kq' is not a gain"),
    ("kx", "is not GAIN=LO:HI"),
    ("kx=1.5:0.3", "is empty (LO must be below HI)"),
    ("kx=0.3:9", "leaves the gain's bounds [0.01, 5]"),
    ("ki_x=0:5:log", "a log range needs LO > 0"),
    ("kx=a:1", "--param kx: 'a' is not a number"),
    ("kx=0.3:1:lin", "LO:HI or LO:HI:log"),
])
def test_bad_param_is_refused_naming_what_is_wrong(text, message):
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("(", r"\(").replace(")", r"\)")):
        parse_param(text)


def test_a_range_without_the_scenarios_own_gain_is_refused_because_trial_0_is_the_defaults():
    with pytest.raises(TuneError, match=r"--param kx=1:2: does not contain the scenario's kx = 0.7"):
        TuneSpec((load_scenario("paper-calm"),), (Param("kx", 1.0, 2.0),), (1,))


@pytest.mark.parametrize("args, message", [
    (["paper-waves"], "--param: give at least one gain"),
    (["paper-waves", "--param", "kx=0.3:1.5", "--param", "kx=0.5:1"], "--param: kx given more than once"),
    (["paper-waves", "--param", "kx=0.3:1.5", "--model-error", "1.5"], "--model-error: 1.5 is out of bounds [0, 0.9]"),
    (["paper-waves", "--param", "kx=0.3:1.5", "--standoff", "-1"], "--standoff: -1"),
    (["paper-waves", "--param", "kx=0.3:1.5", "--seeds", "0"], "--seeds: '0': give at least one seed"),
    (["nowhere.toml", "--param", "kx=0.3:1.5"], "nowhere.toml: no such scenario file"),
])
def test_bad_input_exits_2_with_one_line_naming_it(args, message, tmp_path, capsys):
    assert tune.main([*args, "--dir", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("sonarservo tune: ") and message in err, err


def test_seeds_is_a_count_or_a_range_or_a_list():
    assert tune.parse_tune_seeds("3") == [1, 2, 3]
    assert tune.parse_tune_seeds("4-6") == [4, 5, 6] and tune.parse_tune_seeds("2,9") == [2, 9]


def test_model_error_is_the_controllers_and_changes_its_nominal_model():
    from sim.scenario import build
    sc = load_scenario("paper-waves")
    exact = tune.with_model_error(sc, 0.0)
    assert exact.model_error == 0.0 and sc.model_error == 0.2
    _, _, cfg_exact = build(exact, 1)
    _, _, cfg = build(sc, 1)
    assert cfg_exact.model.Dl[1] == pytest.approx(15.0)              # the reference Yv, untouched
    assert cfg.model.Dl[1] != pytest.approx(15.0)                    # +-20 % of it


# ---------------------------------------------------------------- the study
def _spec(**kw) -> TuneSpec:
    args = dict(scenarios=(load_scenario("paper-calm"),), params=(Param("kx", 0.3, 1.5), Param("kv", 2, 40, True)),
                seeds=(1,), duration=6.0)
    args.update(kw)
    return TuneSpec(**args)


def _trials(study: optuna.Study) -> list[tuple[int, dict, float]]:
    return [(t.number, t.params, t.value) for t in _complete(study)]


def test_trial_0_is_the_defaults_and_the_trials_do_not_depend_on_jobs():
    spec = _spec()
    runs = []
    for jobs in (1, 2):
        study, stored = tune.open_study(spec, None, f"jobs{jobs}")
        assert stored == 0
        with Executor(jobs) as ex:
            assert tune.run_study(study, spec, 5, ex, batch=2) == 5
        runs.append(_trials(study))
    assert runs[0] == runs[1]
    assert runs[0][0][1] == {"kx": 0.7, "kv": 10.0}
    assert len({json.dumps(p, sort_keys=True) for _, p, _ in runs[0]}) == 5   # the sampler moved on


def test_cmaes_option_completes_the_study_from_the_defaults():
    spec = _spec(duration=4.0)
    study, _ = tune.open_study(spec, None, "cma", sampler="cmaes")
    assert isinstance(study.sampler, optuna.samplers.CmaEsSampler)
    with Executor(1) as ex:
        tune.run_study(study, spec, 4, ex, batch=2)
    trials = _complete(study)
    assert len(trials) == 4 and trials[0].params == {"kx": 0.7, "kv": 10.0}
    assert all(0.3 <= t.params["kx"] <= 1.5 and 2 <= t.params["kv"] <= 40 for t in trials)


@pytest.fixture(scope="module")
def dask_cluster():
    """A real Dask scheduler on loopback TCP with two single-threaded worker processes."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None, protocol="tcp") as cluster:
        yield cluster


def test_tune_on_a_dask_local_cluster_runs_the_same_trials_as_here(dask_cluster):
    spec = _spec(seeds=(1, 2))
    here, _ = tune.open_study(spec, None, "here")
    with Executor(1) as ex:
        tune.run_study(here, spec, 4, ex, batch=2)
    there, _ = tune.open_study(spec, None, "there")
    done = []
    with Executor(scheduler=dask_cluster.scheduler_address) as ex:
        assert ex.describe() == f"Dask at {dask_cluster.scheduler_address} (2 workers)"
        tune.run_study(there, spec, 4, ex, batch=2, on_task=lambda: done.append(1))
    assert _trials(there) == _trials(here)
    assert len(done) == 4 * 2


def test_tune_command_with_scheduler_uses_the_cluster(dask_cluster, tmp_path, monkeypatch, capsys):
    """The command's ``main`` in the test's process (the cluster's workers are processes of
    their own; the installed command's process: the tests below)."""
    addr = dask_cluster.scheduler_address
    monkeypatch.chdir(tmp_path)
    code = tune.main(["paper-calm", "--param", "kx=0.3:1.5", "--seeds", "2", "--duration", "5", "--trials", "3",
                      "--scheduler", addr, "--dir", "out"])
    said = capsys.readouterr()
    assert code == 0, said.err
    assert f"on Dask at {addr} (2 workers)" in said.out
    assert len(_complete(_journal(tmp_path / "out" / "study.journal"))) == 3


@pytest.mark.slow
def test_tune_2_gains_3_seeds_20_trials_on_paper_waves_is_no_worse_than_the_defaults(tmp_path):
    """60 runs of 20 s on 2 processes (~35-65 s wall on a shared 2-core machine)."""
    out = tmp_path / "best.toml"
    proc = _tune("paper-waves", "--param", "kx=0.3:1.5", "--param", "kv=2:40:log", "--seeds", "3",
                 "--duration", "20", "--trials", "20", "--jobs", "2", "--dir", "out", "--out", str(out),
                 cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    d = tmp_path / "out"
    study = _journal(d / "study.journal")
    trials = _complete(study)
    assert len(trials) == 20 and len(study.trials) == 20
    assert trials[0].params == {"kx": 0.7, "kv": 10.0} and trials[0].user_attrs["role"] == "defaults"
    best = min(trials, key=lambda t: t.value)
    assert best.value <= trials[0].value and best.user_attrs["feasible"]
    # the costs, recomputed here from fresh runs, agree and keep that order
    sc = load_scenario("paper-waves")
    c_best = _independent_cost(sc, best.params, (1, 2, 3), 20.0)
    c_dflt = _independent_cost(sc, trials[0].params, (1, 2, 3), 20.0)
    assert c_best == pytest.approx(best.value, rel=1e-9) and c_dflt == pytest.approx(trials[0].value, rel=1e-9)
    assert c_best <= c_dflt
    # the defaults file loads and holds the best gains over the scenario's others
    loaded = load_defaults(out)
    assert loaded["gains"] == {**sc.gains.as_dict(), **best.params}
    assert loaded["setpoint"] == {} and loaded["detector"] == {}
    # `sonarservo run --defaults` runs exactly the best trial's gains
    run = subprocess.run([sys.executable, "-m", "sonarservo", "run", "paper-waves", "--defaults", str(out),
                          "--seed", "2", "--duration", "20", "--json", "-"],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    s = json.loads(run.stdout)
    stored = next(r for r in best.user_attrs["runs"] if r["seed"] == 2)
    assert s["defaults_file"] == str(out)
    assert (s["ex_max_m"], s["eydot_max_mps"], s["min_wall_distance_m"]) == (
        stored["ex_max_m"], stored["eydot_max_mps"], stored["min_wall_distance_m"])
    # the CSV has every trial, the table ranks the best first, the plots are PNGs
    rows = list(csv.DictReader((d / "trials.csv").open()))
    assert [int(r["trial"]) for r in rows] == list(range(20)) and rows[0]["role"] == "defaults"
    assert float(rows[best.number]["value"]) == pytest.approx(best.value, rel=1e-5)
    table = (d / "ranked.txt").read_text().splitlines()
    assert table[0].split()[:4] == ["rank", "trial", "kx", "kv"] and table[1].split()[:2] == ["1", str(best.number)]
    assert "defaults" in (d / "ranked.txt").read_text() and "\n".join(table) in proc.stdout
    for png in ("history.png", "importances.png", "best_errors.png"):
        assert (d / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
    assert f"best: trial {best.number}, cost {best.value:.4f}" in proc.stdout


def test_an_interrupted_study_resumes_from_its_stored_trials(tmp_path, monkeypatch, capsys):
    """A session SIGKILLed (a process of its own) after 3 stored trials; the resume and the
    refusal of other settings are the command's ``main`` in the test's process."""
    args = ["paper-calm", "--param", "kx=0.3:1.5", "--seeds", "1", "--duration", "4", "--batch", "1",
            "--dir", "out"]
    journal = tmp_path / "out" / "study.journal"
    proc = subprocess.Popen([sys.executable, "-m", "sonarservo", "tune", *args, "--trials", "200"],
                            cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "PYTHONPATH": REPO})
    def stored() -> int:
        """Complete trials in the journal so far (0 until the study's own record is written:
        the file exists a moment before it)."""
        try:
            return len(_complete(_journal(journal))) if journal.exists() else 0
        except KeyError:
            return 0

    try:
        deadline = time.monotonic() + 120
        while stored() < 3:                                 # wait on the stored trials
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
    finally:
        proc.kill()              # SIGKILL, no chance to tidy up (a no-op once it has ended)
        proc.wait(timeout=30)
    before = _journal(journal)
    kept = _trials(before)
    running = [t for t in before.trials if t.state == optuna.trial.TrialState.RUNNING]
    n = len(kept) + 3
    monkeypatch.chdir(tmp_path)
    capsys.readouterr()
    code = tune.main([*args, "--trials", str(n)])
    err = capsys.readouterr().err
    assert code == 0, err
    assert f"(resumed: {len(kept)} complete trials stored)" in err
    after = _journal(journal)
    assert _trials(after)[:len(kept)] == kept               # the stored trials stay as they were
    assert len(_complete(after)) == n
    for t in running:                                       # a trial cut short runs again with its gains
        assert after.trials[t.number].state == optuna.trial.TrialState.FAIL
        again = [u for u in _complete(after) if u.user_attrs.get("requeued_from") == t.number]
        if t.params:
            assert len(again) == 1 and again[0].params == t.params
        else:  # killed before its gains were drawn (CI hit this once): nothing to run again
            assert again == []
    # resuming with other settings is refused, naming what differs
    code = tune.main([*[a if a != "kx=0.3:1.5" else "kx=0.3:1.2" for a in args], "--trials", str(n + 1)])
    assert code == 2 and "made with other settings (params differ)" in capsys.readouterr().err


def test_sqlite_storage_resumes_too(tmp_path, capsys):
    args = ["paper-calm", "--param", "kv=2:40:log", "--seeds", "1", "--duration", "3", "--dir", str(tmp_path),
            "--storage", f"sqlite:///{tmp_path / 'study.db'}"]
    assert tune.main([*args, "--trials", "2"]) == 0
    assert tune.main([*args, "--trials", "3"]) == 0
    err = capsys.readouterr().err
    assert "(new)" in err and "(resumed: 2 complete trials stored); 1 trial(s) x 1 runs to go" in err
    study = optuna.load_study(study_name="sonarservo-tune", storage=f"sqlite:///{tmp_path / 'study.db'}")
    assert len(_complete(study)) == 3 and _complete(study)[0].params == {"kv": 10.0}


def test_a_trial_killed_before_its_gains_were_drawn_is_failed_and_not_queued_again():
    from sim.experiments.tune.search import recover_interrupted
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study()
    bare = study.ask()                                         # killed before suggest: no gains
    drawn = study.ask()
    drawn.suggest_float("kx", 0.3, 1.5)
    recover_interrupted(study)
    states = {t.number: t.state for t in study.get_trials(deepcopy=False)}
    assert states[bare.number] == states[drawn.number] == optuna.trial.TrialState.FAIL
    waiting = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.WAITING,))
    # (a queued trial holds its gains as the fixed params it will be asked with)
    assert [(t.system_attrs["fixed_params"], t.user_attrs["requeued_from"]) for t in waiting] == [
        (drawn.params, drawn.number)]


def test_a_session_killed_holding_the_journals_lock_is_resumed_once_the_lock_is_broken(tmp_path, monkeypatch):
    """A session killed in the middle of a journal write leaves Optuna's lock behind. With the
    relative path of ``--dir out`` the lock's link pointed beside itself, at nothing, so the
    grace period never began and the resume waited for ever (the SIGKILL test above hit it
    under load); now the lock is broken after JOURNAL_LOCK_GRACE_S (2 s here). The first
    session is the command's ``main`` in the test's process; the killed one and the resume are
    processes of their own."""
    args = ["paper-calm", "--param", "kx=0.3:1.5", "--seeds", "1", "--duration", "3", "--batch", "1",
            "--dir", "out"]

    def tune_with(prelude: str, trials: int, timeout: float) -> subprocess.CompletedProcess:
        code = ("import os, sys\nfrom sim.experiments import tune\nfrom sim.experiments.tune import search\n"
                f"{prelude}\nsys.exit(tune.main(sys.argv[1:]))")
        return subprocess.run([sys.executable, "-c", code, *args, "--trials", str(trials)], cwd=tmp_path,
                              capture_output=True, text=True, timeout=timeout,
                              env={**os.environ, "PYTHONPATH": REPO})

    monkeypatch.chdir(tmp_path)
    assert tune.main([*args, "--trials", "2"]) == 0
    lock = tmp_path / "out" / "study.journal.lock"
    # dies inside its first journal write, after the write, before the lock is released
    killed = tune_with("os.fsync = lambda fd: os._exit(9)", 3, 240)
    assert killed.returncode == 9 and os.path.islink(lock), killed.stderr
    res = tune_with("search.JOURNAL_LOCK_GRACE_S = 2", 3, 120)
    assert res.returncode == 0, res.stderr
    assert "Forcibly releasing the lock file" in res.stderr and not os.path.lexists(lock)
    assert "(resumed: 2 complete trials stored)" in res.stderr
    assert len(_complete(_journal(tmp_path / "out" / "study.journal"))) == 3
