"""A campaign run's cost outside its loop, cut with every outcome kept: its scenario text read
once (the row's draws and the run's scenario from the same tables), the base scenario's
tables read once for all runs and left as read, a [modes] table judged once a process (and a
changed one judged again), and the run's scoring after the loop (each mode's time, the
fraction in SERVOING) the same floats as the per-tick loops they replaced."""
from __future__ import annotations

import copy
import math
import tomllib

import numpy as np
import pytest

from sim.experiments.campaign import randomise, run_task, run_text
from sim.experiments.run import fraction_in_mode, mode_times
from sim.scenario import (BUILTINS, PAPER_WAVES, ScenarioError, parse_scenario,
                          scenario_from_tables)


@pytest.mark.parametrize("name", sorted(BUILTINS))
def test_a_scenario_from_its_tables_is_the_one_parsed_from_its_text_and_the_tables_stay_as_read(name):
    text = BUILTINS[name]
    data = tomllib.loads(text)
    before = copy.deepcopy(data)
    assert scenario_from_tables(data, name, f"built-in {name}") == parse_scenario(text, name, f"built-in {name}")
    assert data == before


def test_every_run_text_is_drawn_from_the_base_as_read_whatever_ran_before():
    """The base's tables are read once (cached) for all runs: a run's text is the same
    before and after 30 others were drawn, and the same as drawn from a fresh reading."""
    first = run_text(PAPER_WAVES, "paper-waves", 5, 3, 300.0)
    for i in range(30):
        run_text(PAPER_WAVES, "paper-waves", 5, i, 300.0, fault_probability=1.0, sonar_loss_in_current=1.0)
    assert run_text(PAPER_WAVES, "paper-waves", 5, 3, 300.0) == first
    fresh = randomise(tomllib.loads(PAPER_WAVES), 5, 3, 300.0)
    assert tomllib.loads(first) == fresh


def _with_modes(modes: str) -> str:
    return PAPER_WAVES + "\n[modes]\n" + modes + "\n"


def test_a_modes_table_judged_once_is_refused_again_when_a_value_or_its_type_changes():
    """The [modes] check is not repeated for a table it passed (a campaign's every run has
    the base's), but a table that differs in a value or only in its type (1 -> true: equal in
    Python, refused by the engine's validators) is judged again, and a bad one every time."""
    ok = _with_modes("wall_end_lookahead_m = 1\nlost_hold_s = 12.0")
    for _ in range(2):
        sc = parse_scenario(ok, "ok", "ok.toml")
        assert sc.modes == {"wall_end_lookahead_m": 1, "lost_hold_s": 12.0}
    for _ in range(2):
        with pytest.raises(ScenarioError, match=r"bad\.toml: \[modes\] wall_end_lookahead_m: True is not a number"):
            parse_scenario(_with_modes("wall_end_lookahead_m = true\nlost_hold_s = 12.0"), "bad", "bad.toml")
        with pytest.raises(ScenarioError, match=r"far\.toml: \[modes\] wall_end_lookahead_m: .*out of bounds"):
            parse_scenario(_with_modes("wall_end_lookahead_m = 25.0\nlost_hold_s = 12.0"), "far", "far.toml")


def _mode_times_loop(modes, dt):
    out: dict[str, float] = {}
    for md in modes:
        out[md] = out.get(md, 0.0) + dt
    return out


def test_each_modes_time_is_the_running_sum_of_its_ticks_to_the_bit_in_first_seen_order():
    rng = np.random.default_rng(4)
    names = ["SEARCH", "SERVOING", "FAILSAFE", "WALL END", "TOO NEAR"]
    for n, dt in ((0, 0.02), (1, 0.02), (15_000, 0.02), (200_000, 0.02), (30_000, 1 / 60), (9_001, 0.1)):
        # runs of one mode of random lengths, as a run's ticks come
        modes: list[str] = []
        while len(modes) < n:
            modes += [names[int(rng.integers(len(names)))]] * int(rng.integers(1, 3000))
        modes = modes[:n]
        got, want = mode_times(modes, dt), _mode_times_loop(modes, dt)
        assert list(got) == list(want)
        assert all(got[k] == want[k] and type(got[k]) is float for k in want), (n, dt)
    # a long run: the running sum is not the product (so neither may stand in for the other)
    long = mode_times(["SERVOING"] * 1_800_000, 0.02)["SERVOING"]
    assert long == _mode_times_loop(["SERVOING"] * 1_800_000, 0.02)["SERVOING"] != 1_800_000 * 0.02


def test_the_fraction_in_a_mode_is_the_mean_of_the_kept_ticks_booleans():
    rng = np.random.default_rng(9)
    for n in (1, 7, 15_000):
        modes = [("SERVOING", "SEARCH", "FAILSAFE")[int(i)] for i in rng.integers(0, 3, n)]
        keep = rng.random(n) < 0.7
        keep[0] = True
        want = float(np.mean([md == "SERVOING" for md, k in zip(modes, keep) if k]))
        got = fraction_in_mode(modes, keep, "SERVOING")
        assert got == want and type(got) is float
    assert fraction_in_mode(["SEARCH"] * 3, np.array([True, False, True]), "SERVOING") == 0.0


def test_a_campaign_run_reads_its_text_once_and_scores_as_sonarservo_run_does():
    """run_task's row from one reading of the text: its draws as in the text, the run's
    outcome that of the scenario parsed from the text."""
    from sim.experiments.run import run_scenario
    text = run_text(PAPER_WAVES, "paper-waves", 2, 1, 90.0, fault_probability=1.0)
    row = run_task((1, text, "SERVOING", "fix"))
    data = tomllib.loads(text)
    assert row["seed"] == data["run"]["seed"] and row["initial_x"] == data["initial"]["x"]
    assert row["fault"] == data["faults"][-1]["kind"]
    s = run_scenario(parse_scenario(text, "r", "r"), keep_series=False, fidelity="fix")["summary"]
    for k in ("collisions", "closest_wall_m", "final_mode", "ex_max_m", "epsi_max_deg", "ez_max_m"):
        assert row[k] == s[k] or (isinstance(s[k], float) and math.isnan(s[k]) and math.isnan(row[k])), k
    assert row["mode_changes"] == s["mode_changes"][-6:]
