"""A campaign run's cost outside its loop, cut with every outcome kept: the run's scoring
after the loop (each mode's time, the fraction in SERVOING) the same floats as the per-tick
loops they replaced."""
from __future__ import annotations

import numpy as np

from sim.experiments.run import fraction_in_mode, mode_times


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
