"""The issue's acceptance runs, off the happy path: once round a tank (4 corners, seeds 1-5,
the paper's no-wave bounds on every straight after its settle time, never nearer than 1.0 m
to any wall) and the wall's end (WALL END, holding x_d at most 1.5 m before the end, no fix
accepted more than 10 cm or 3 deg from the truth). The runs share one process pool: those of the
tests selected (seeds 2-5 of the tank are marked slow: ``./dev test`` flies seed 1 and the wall's
end, ``-m slow`` the other four)."""
from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor

import pytest

from flights import selected_values
from sim.experiments.run import run_scenario
from sim.scenario import load_scenario

#: the runs (all six: 141 s of CPU, 236 s of wall at load 7 on their 2 processes) are the first
#: test's set-up, which passed the suite's 300 s a test at load 17-20
pytestmark = pytest.mark.timeout(900)

CALM = {"ex_max_m": 0.05, "epsi_max_deg": 5.0, "ez_max_m": 0.03, "eydot_max_mps": 0.005}
TANK_SEEDS = (1, 2, 3, 4, 5)
#: seed 1 in every suite run, the others marked slow (the same behaviour on four more seeds)
TANK_PARAMS = [s if s == 1 else pytest.param(s, marks=pytest.mark.slow) for s in TANK_SEEDS]
# the 4th corner is turned at about 755 s; its straight is scored from 40 s after it
TANK_DURATION_S = 830.0


def _run(args):
    name, seed, duration = args
    return run_scenario(load_scenario(name), seed, duration=duration, keep_series=False)["summary"]


@pytest.fixture(scope="module")
def runs(request):
    seeds = selected_values(request, "test_tank_circuit_goes_once_round_within_the_no_wave_bounds_on_every_straight", "seed")
    jobs = [("tank-circuit", s, TANK_DURATION_S) for s in seeds] + [("wall-end", 1, None)]
    with ProcessPoolExecutor(max_workers=min(2, os.cpu_count() or 1)) as pool:
        out = list(pool.map(_run, jobs))
    return {(j[0], j[1]): s for j, s in zip(jobs, out)}


@pytest.mark.parametrize("seed", TANK_PARAMS)
def test_tank_circuit_goes_once_round_within_the_no_wave_bounds_on_every_straight(runs, seed):
    s = runs[("tank-circuit", seed)]
    assert s["corners_turned"] >= 4 and s["laps"] >= 1, s["time_in_mode_s"]
    segs = s["segments"]
    assert len(segs) == s["corners_turned"] + 1
    for i, seg in enumerate(segs):
        assert seg["scored"], f"straight {i} has no time after its settle time: {seg}"
        for key, bound in CALM.items():
            assert seg[key] <= bound, f"straight {i}: {key} = {seg[key]:.4f} > {bound} ({seg})"
    assert s["closest_wall_m"] >= 1.0, s["closest_wall_m"]
    assert "LOST WALL" not in s["time_in_mode_s"] and s["final_mode"] == "SERVOING"


def test_wall_end_holds_x_d_at_most_1p5m_before_the_end_with_every_fix_true(runs):
    s = runs[("wall-end", 1)]
    assert s["final_mode"] == "WALL END"
    assert abs(s["final_x_error_m"]) <= 0.10, s["final_x_error_m"]
    assert 0.0 < s["final_end_distance_m"] <= 1.5, s["final_end_distance_m"]
    assert s["fix_error_max_m"] <= 0.10 and s["fix_error_max_deg"] <= 3.0, \
        (s["fix_error_max_m"], s["fix_error_max_deg"])
