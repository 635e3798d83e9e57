"""Sensor rows at the extremes through the engine's quiet tick and its Python tick: the same.

A stretch's quiet tick (``Engine.quiet_tick``, the compiled ``quiet_tick_nb`` with its breaks to
Python) must do with any row a device can send what the per-tick path (``Engine.tick`` on the
same samples) does: break to Python where the Python path alerts or refuses, else the same
thrust and state. Here one column of one device's row (gyro, attitude, DVL, depth: its time, each
value, the DVL's lock) is set to an extreme (0, negative, +-1e300, +-inf, NaN) on a tick of a
SERVOING flight in the waves' current (paper-waves) that the quiet tick takes compiled when
nothing is changed, the engine armed or disarmed; on twin flights to that tick (one seed), the
two ticks must leave the same thrust (to the bit), mode and reason, alerts and engine state, the thrust
finite, and zero when disarmed.
"""
from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from flights import Polled, untimed
from core.engine import Engine
from core.engine.state import snapshot
from core.sample_rows import (COL_ALTITUDE, COL_PHI, COL_PSI, COL_R, COL_T, COL_THETA, COL_U,
                              COL_V, COL_VALID, COL_W, COL_Z, KIND_ATT, KIND_DEPTH, KIND_DVL,
                              KIND_GYRO, rows_of_samples, samples_of_rows)
from sim.scenario import build, load_scenario
from sim.stretch import run_lockstep as run_stretched

#: each device's columns a value of it can be in (its time first)
COLUMNS = {KIND_GYRO: (COL_T, COL_R), KIND_ATT: (COL_T, COL_PHI, COL_THETA, COL_PSI),
           KIND_DVL: (COL_T, COL_U, COL_V, COL_W, COL_ALTITUDE, COL_VALID),
           KIND_DEPTH: (COL_T, COL_Z)}
EXTREMES = (0.0, -0.0, -1.0, -3.5, 1e300, -1e300, float("inf"), float("-inf"), float("nan"))


def _flown(k: int):
    """paper-waves (fix fidelity, seed 3) armed and flown ``k`` ticks (in stretches: exact to
    the per-tick path), then its link advanced to the next tick and polled: (the link wrapper,
    the engine, that tick's samples)."""
    _, link, cfg = build(load_scenario("paper-waves"), 3, "fix")
    polled = Polled(link)
    eng = Engine(polled, cfg)
    assert eng.command({"op": "arm"})["ok"]
    run_stretched(eng, link, k * cfg.period_s, stretch=True)
    link.advance(cfg.period_s)
    return polled, eng, link.poll()


@pytest.fixture(scope="module")
def servoing_tick() -> int:
    """The first tick after 3 s of paper-waves flown SERVOING whose samples hold a row of each
    of the four devices (the DVL's 5 Hz: one tick in ten)."""
    polled, eng, samples = _flown(150)
    for k in range(151, 400):
        got = rows_of_samples(samples)
        if (eng.mode == "SERVOING" and got is not None
                and set(got[0][:got[1], 0].tolist()) == set(COLUMNS)):
            return k - 1
        polled.__dict__["pending"] = samples
        eng.tick()
        polled.advance(eng.config.period_s)
        samples = polled.poll()
    raise AssertionError("no tick with all four devices' rows in 8 s of paper-waves SERVOING")


def _outcome(eng, how: str):
    """What a tick left: its thrust (bits), mode and reason, alerts, the engine's state."""
    tau = np.asarray(eng.tau, dtype=np.float64)
    assert np.all(np.isfinite(tau)), f"{how}: a non-finite thrust {tau}"
    state = {k: untimed(v) for k, v in snapshot(eng).parts.items()}
    return (struct.pack("<4d", *tau), eng.mode, eng.mode_reason, list(eng.alerts), state)


def _tick_both(k: int, change=None, disarm: bool = False):
    """The tick after ``k`` of two twin flights (:func:`_flown`), its rows changed by
    ``change`` (rows -> None), one engine disarmed first if ``disarm``: the Python tick on the
    samples of the rows, the quiet tick on the rows. Returns both outcomes, whether the quiet
    tick was compiled all through, the Python tick's engine."""
    (p_py, py, samples), (_, quiet, twin) = _flown(k), _flown(k)
    assert repr(samples) == repr(twin)          # (the twins' samples, the same to the bit)
    rows, m = rows_of_samples(samples)
    rows = rows[:m].copy()
    if change is not None:
        change(rows)
    if disarm:
        for e in (py, quiet):
            assert e.command({"op": "disarm"})["ok"]
    p_py.__dict__["pending"] = samples_of_rows(rows, m)
    py.tick()
    assert p_py.__dict__["pending"] is None     # (the tick took the samples)
    took = quiet.quiet_tick(rows, m)
    return _outcome(py, "Engine.tick"), _outcome(quiet, "Engine.quiet_tick"), took, py


def _set(kind: float, col: int, value: float):
    """A change of a tick's rows: the ``col`` of its (first) row of device ``kind`` to ``value``."""
    def change(rows):
        rows[rows[:, 0].tolist().index(kind), col] = value
    return change


def test_the_unchanged_rows_are_taken_quiet_and_tick_the_same(servoing_tick):
    a, b, took, _ = _tick_both(servoing_tick)
    assert took and a == b


def test_a_depth_that_is_not_a_number_breaks_to_python_and_ticks_the_same(servoing_tick):
    a, b, took, _ = _tick_both(servoing_tick, _set(KIND_DEPTH, COL_Z, float("nan")))
    assert not took and a == b


@settings(max_examples=40, deadline=None, derandomize=True)
@given(kind=st.sampled_from(sorted(COLUMNS)), data=st.data(),
       value=st.sampled_from(EXTREMES), armed=st.booleans())
def test_a_row_at_an_extreme_ticks_the_same_quiet_as_in_python(servoing_tick, kind, data,
                                                              value, armed):
    col = data.draw(st.sampled_from(COLUMNS[kind]), label="column")
    a, b, _, py = _tick_both(servoing_tick, _set(kind, col, value), disarm=not armed)
    assert a == b
    if not armed:
        assert not py.armed and np.all(np.asarray(py.tau) == 0.0)   # disarmed: zero thrust
