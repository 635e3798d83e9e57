"""``sonarservo tune``: search the controller's gains offline (issue 12, docs/SCENARIOS.md "Tuning").

    sonarservo tune SCENARIO... --param kx=0.3:1.5 --param kv=2:40:log [--seeds N] [--duration S]
                    [--model-error E] [--standoff M] [--trials N] [--sampler tpe|cmaes]
                    [--batch N] [--jobs N] [--scheduler ADDRESS] [--storage URL|FILE]
                    [--study NAME] [--dir DIR] [--out PATH]

Each trial is a gain set run on every scenario and seed (:mod:`~sim.experiments.tune.search`,
on the one execution path :mod:`sim.experiments.executor`) and scored by the documented cost
(:mod:`~sim.experiments.tune.cost`); Optuna (TPE, or CMA-ES) proposes the next. Trial 0 is the
scenario's own gains, so the result is never worse than the defaults. The study is stored (a
journal file in ``--dir`` unless ``--storage`` says otherwise) and the same command resumes it.
Left in ``--dir``: ``trials.csv``, ``ranked.txt``, ``history.png``, ``importances.png``,
``best_errors.png``, and the best gains as an operator defaults file (``--out``) that
``sonarservo run --defaults`` and the console load (:mod:`~sim.experiments.tune.report`).
"""
from __future__ import annotations

from sim.experiments.tune.cost import (AXES, DIVERGED_COST, INFEASIBLE_COST, TERMS, WEIGHTS, ErrorSeries,
                                       RunCost, TrialCost, Weights, bounds_for, cost_terms, effort,
                                       error_series, run_cost, settling_time, trial_cost, weighted)
from sim.experiments.tune.space import Param, parse_param, parse_params
from sim.experiments.tune.search import (SAMPLERS, TuneError, TuneSpec, count_complete, defaults_trial,
                                         evaluate, open_study, ranked, recover_interrupted, run_study,
                                         with_gains, with_model_error)
from sim.experiments.tune.cli import PROG, main, parse_tune_seeds

__all__ = [
    "AXES", "DIVERGED_COST", "ErrorSeries", "INFEASIBLE_COST", "PROG", "Param", "RunCost", "SAMPLERS",
    "TERMS", "TrialCost", "TuneError", "TuneSpec", "WEIGHTS", "Weights", "bounds_for", "cost_terms",
    "count_complete", "defaults_trial", "effort", "error_series", "evaluate", "main", "open_study",
    "parse_param", "parse_params", "parse_tune_seeds", "ranked", "recover_interrupted", "run_cost",
    "run_study", "settling_time", "trial_cost", "weighted", "with_gains", "with_model_error"]
