"""The navigation samples' rows (core.sample_rows): one layout that the simulator's sensors write,
the engine's quiet tick reads and the replay makes of a recording; a sample's row gives back the
sample to the bit, a row of an unknown device is refused by its code, and the simulator's own
rows read back as the samples its link polls."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from core.messages import AttitudeSample, DepthSample, DvlSample, GyroSample, SonarFrame
from core.sample_rows import (COL_DEVICE, COL_T, COL_VALID, KIND_ATT, KIND_DEPTH, KIND_DVL,
                              KIND_GYRO, ROW_COLUMNS, rows_of_samples, sample_of_row, sample_row,
                              samples_of_rows)
from sim.sensors import SensorSuite
from sim.world import World

NAN = math.nan


def _bits(s) -> tuple:
    """A sample's fields, each float as its 8 bytes (NaN to the bit), the others as they are."""
    return (type(s),) + tuple(struct.pack("<d", v) if type(v) is float else v
                              for v in (getattr(s, f) for f in type(s).__slots__))


floats = st.floats(allow_nan=True, allow_infinity=True)
samples = st.one_of(
    st.builds(DvlSample, floats, floats, floats, floats, st.just(True), floats),
    st.builds(lambda t: DvlSample(t, NAN, NAN, NAN, False, NAN), floats),
    st.builds(GyroSample, floats, floats, st.just(True)),
    st.builds(AttitudeSample, floats, floats, floats, floats),
    st.builds(DepthSample, floats, floats))


@settings(max_examples=60, deadline=None)
@given(st.lists(samples, max_size=20))
def test_rows_give_back_their_samples_to_the_bit(got):
    out = rows_of_samples(got)
    assert out is not None
    rows, m = out
    assert m == len(got) and rows.shape[1] == ROW_COLUMNS and rows.dtype == np.float64
    assert [_bits(s) for s in samples_of_rows(rows, m)] == [_bits(s) for s in got]
    assert [_bits(sample_of_row(list(sample_row(s)))) for s in got] == [_bits(s) for s in got]


def test_the_columns_say_the_device_time_and_lock():
    rows, _ = rows_of_samples([DvlSample(1.5, 0.1, 0.2, 0.3, True, 4.0), GyroSample(1.6, 0.01),
                               AttitudeSample(1.7, 0.0, 0.0, 1.0), DepthSample(1.8, 0.9),
                               DvlSample(1.9, NAN, NAN, NAN, False, NAN)])
    assert rows[:5, COL_DEVICE].tolist() == [KIND_DVL, KIND_GYRO, KIND_ATT, KIND_DEPTH, KIND_DVL]
    assert rows[:5, COL_T].tolist() == [1.5, 1.6, 1.7, 1.8, 1.9]
    assert rows[0, COL_VALID] == 1.0 and rows[4, COL_VALID] == 0.0
    assert rows[1].tolist() == [KIND_GYRO, 1.6, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0]  # unused: 0


def test_a_sample_a_row_cannot_carry_exactly_has_none():
    frame = SonarFrame(1.0, np.zeros((2, 2), np.uint8), 0.0, 1.0, 1.0)
    for s in (GyroSample(1.0, 0.0, False),                    # a row's gyro is valid
              DvlSample(1.0, 0.1, 0.2, 0.3, False, 4.0),      # lost, yet with numbers
              DvlSample(1.0, 0.1, 0.2, 0.3, np.True_, 4.0),   # a lock that is not a bool
              frame):
        assert sample_row(s) is None
        assert rows_of_samples([DepthSample(0.5, 1.0), s]) is None


def test_rows_are_written_into_the_given_array_or_a_grown_one():
    buf = np.full((4, ROW_COLUMNS), 7.0)
    rows, m = rows_of_samples([DepthSample(0.5, 1.0)], buf)
    assert rows is buf and m == 1 and buf[0].tolist() == [KIND_DEPTH, 0.5, 1.0] + [0.0] * 5
    rows, m = rows_of_samples([DepthSample(0.5, 1.0)] * 20, buf)
    assert rows is not buf and rows.shape == (20, ROW_COLUMNS) and m == 20


def test_a_row_of_an_unknown_device_is_refused_by_its_code():
    row = np.array([[5.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="kind 5.0"):
        samples_of_rows(row, 1)
    with pytest.raises(ValueError, match="kind 5.0"):
        sample_of_row(row[0].tolist())


def test_the_simulators_sensors_write_the_layout():
    # the sensors' compiled rows (sim.sensors.sensor_ticks_nb) hold, column for column, what
    # the one converter writes for the samples the suite hands out of them
    suite = SensorSuite(None, np.random.default_rng(4))
    states = np.zeros((50, 12))
    states[:, 0] = np.linspace(2.0, 2.5, 50)
    states[:, 2], states[:, 5], states[:, 6] = 0.8, 0.3, 0.2
    got = suite.sample_ticks(0, 20, states, World())
    assert {type(s) for s in got} == {DvlSample, GyroSample, AttitudeSample, DepthSample}
    raw = suite._out[:len(got)]
    rows, m = rows_of_samples(got)
    used = {KIND_DVL: [0, 1, 2, 3, 4, 5, 6], KIND_GYRO: [0, 1, 2], KIND_ATT: [0, 1, 2, 3, 4],
            KIND_DEPTH: [0, 1, 2]}
    for j in range(m):
        lost = rows[j, COL_DEVICE] == KIND_DVL and rows[j, COL_VALID] == 0.0   # (its values NaN)
        cols = [0, 1, 6] if lost else used[rows[j, COL_DEVICE]]
        assert raw[j, cols].tobytes() == rows[j, cols].tobytes(), (j, raw[j], rows[j])
