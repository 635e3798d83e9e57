"""``sonarservo sweep``: robustness of the closed loop to the true vehicle (docs/VEHICLE.md §2.2).

    sonarservo sweep SCENARIO [--single] [--lhs N] [--lhs-seed S] [--factors A,B,...]
                     [--seeds 1-3] [--duration S] [--bounds ex=0.05,epsi_deg=5,ez=0.03,eydot=0.005]
                     [--json PATH|-] [--csv PATH] [--jobs N] [--scheduler ADDRESS]

The controller keeps its nominal model (the reference set plus the scenario's ``[model]
error``); only the TRUE simulated vehicle changes: each case merges its ``[vehicle]``
overrides over the scenario's own and runs through :func:`sim.experiments.run.run_scenario`, scored on
the simulator's true state. :data:`FACTORS` is the §2.2 table: added mass, linear damping,
quadratic damping, BG, buoyancy, thruster gain, mass, inertia.

* ``--single``: one nominal case, then every factor at its two extremes with the others
  nominal (2 x 8 + 1 = 17 cases).
* ``--lhs N``: N Latin-hypercube samples over all the factors together (:func:`latin_hypercube`,
  seeded by ``--lhs-seed``).

A case passes when every seed meets every bound (:class:`Bounds`: the paper's steady-state
figures, ``paper-calm`` 5 cm / 5 deg / 3 cm / 5 mm/s, ``paper-waves`` 8 cm / 10 deg / 5 cm /
20 mm/s; a TOML scenario takes paper-calm's unless ``--bounds`` says otherwise). A run whose
vehicle state leaves the valid range (the simulator raises) fails the case as "diverged".

*First to fail* is the failing case nearest the nominal vehicle: the smallest
:meth:`Case.distance` (0 at nominal, 1 at the edge of every range it touches; every
``--single`` extreme is at 1), ties broken by the largest ratio of a metric to its bound. For a
Latin-hypercube sweep it answers "how much uncertainty, all factors together, breaks the
bounds"; for ``--single`` it is the factor whose extreme breaks them worst.

Runs are independent and seeded, so the results do not depend on ``--jobs``.
"""
from __future__ import annotations

from sim.experiments.sweep.factors import FACTORS, FACTOR_NAMES, Factor, factor
from sim.experiments.sweep.cases import Case, latin_hypercube, lhs_cases, single_cases
from sim.experiments.sweep.scoring import (
    Bounds, CaseResult, Failure, METRICS, PAPER_BOUNDS, SeedRun, first_to_fail, parse_bounds,
    score)
from sim.experiments.sweep.execute import case_params, case_scenario, run_sweep
from sim.experiments.sweep.report import CSV_METRICS, format_table, summary_line, to_json, write_csv
from sim.experiments.sweep.cli import PROG, main, parse_seeds

__all__ = [
    "Bounds", "CSV_METRICS", "Case", "CaseResult", "FACTORS", "FACTOR_NAMES", "Factor",
    "Failure", "METRICS", "PAPER_BOUNDS", "PROG", "SeedRun", "case_params", "case_scenario",
    "factor", "first_to_fail", "format_table", "latin_hypercube", "lhs_cases", "main",
    "parse_bounds", "parse_seeds", "run_sweep", "score", "single_cases", "summary_line",
    "to_json", "write_csv"]
