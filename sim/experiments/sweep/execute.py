"""Running a sweep: each case and seed through sim.experiments.run, in parallel over --jobs."""
from __future__ import annotations

import concurrent.futures
import dataclasses
import multiprocessing
from typing import Any, Callable, Sequence

from sim.experiments.run import run_scenario
from sim.experiments.sweep.cases import Case
from sim.experiments.sweep.scoring import Bounds, CaseResult, SeedRun, score
from sim.params import make_params


def case_scenario(scenario: Any, case: Case) -> Any:
    """A copy of ``scenario`` with the case's ``[vehicle]`` overrides merged over its own."""
    return dataclasses.replace(scenario, vehicle={**scenario.vehicle, **case.vehicle})


def case_params(scenario: Any, case: Case) -> dict:
    """The true vehicle parameters a case runs with (validated, every key)."""
    return make_params(case_scenario(scenario, case).vehicle)


def _run_one(task: tuple[Any, Case, int, float | None]) -> SeedRun:
    """Worker: one case, one seed (top level so that a process pool can pickle it)."""
    scenario, case, seed, duration = task
    try:
        s = run_scenario(case_scenario(scenario, case), seed, duration, keep_series=False)["summary"]
    except ArithmeticError as exc:  # FloatingPointError: the state left the valid range
        return SeedRun(seed, None, f"{type(exc).__name__}: {exc}")
    return SeedRun(seed, s)


def run_sweep(scenario: Any, cases: Sequence[Case], seeds: Sequence[int], bounds: Bounds,
              duration: float | None = None, jobs: int = 1,
              progress: Callable[[int, int, Case, SeedRun], None] | None = None) -> list[CaseResult]:
    """Run every case for every seed and score it.

    Parameters
    ----------
    scenario : sim.scenario.Scenario
    cases : sequence of Case
    seeds : sequence of int
    bounds : Bounds
    duration : float, optional
        Simulated seconds per run (default the scenario's).
    jobs : int
        Worker processes (1: in this process). The workers are spawned (not forked), so a
        script that calls this with ``jobs > 1`` needs the ``if __name__ == "__main__":``
        guard, as for any :mod:`multiprocessing` program; ``sonarservo sweep`` has it.
    progress : callable, optional
        ``progress(done, total, case, run)`` after each run.

    Returns
    -------
    list of CaseResult, in the order of ``cases``.
    """
    tasks = [(scenario, c, int(s), duration) for c in cases for s in seeds]
    out: list[SeedRun | None] = [None] * len(tasks)
    if jobs <= 1 or len(tasks) <= 1:
        for i, t in enumerate(tasks):
            out[i] = _run_one(t)
            if progress:
                progress(i + 1, len(tasks), t[1], out[i])
    else:
        ctx = multiprocessing.get_context("spawn")  # no fork of a process with threads
        with concurrent.futures.ProcessPoolExecutor(min(jobs, len(tasks)), mp_context=ctx) as ex:
            futs = {ex.submit(_run_one, t): i for i, t in enumerate(tasks)}
            try:
                for n, fut in enumerate(concurrent.futures.as_completed(futs), 1):
                    i = futs[fut]
                    out[i] = fut.result()
                    if progress:
                        progress(n, len(tasks), tasks[i][1], out[i])
            except BaseException:
                ex.shutdown(wait=False, cancel_futures=True)
                raise
    ns = len(seeds)
    return [score(c, out[i * ns:(i + 1) * ns], bounds) for i, c in enumerate(cases)]
