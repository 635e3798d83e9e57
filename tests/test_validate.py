"""core.validate: the one home of the parameter validators (numbers are real numbers, finite,
in range; every message names the key)."""
from __future__ import annotations

import numpy as np
import pytest

from core.validate import (ParameterError, bounded, choice, flag, integer, number, parse_number,
                           positive, text, vector)


@pytest.mark.parametrize("value, message", [
    ("3.1", "x_d: '3.1' is not a number"),
    (True, "x_d: True is not a number"),
    (np.bool_(False), "x_d: np.False_ is not a number"),
    (None, "x_d: None is not a number"),
    (float("nan"), "x_d: nan is not a finite number"),
    (float("-inf"), "x_d: -inf is not a finite number"),
])
def test_number_refuses_strings_bools_and_non_finite_values_naming_the_key(value, message):
    with pytest.raises(ParameterError, match="^" + message.replace("(", r"\(") + "$"):
        number("x_d", value)


def test_number_takes_ints_floats_and_numpy_scalars_as_float():
    assert [number("k", v) for v in (2, 2.5, np.int32(3), np.float32(0.5))] == [2.0, 2.5, 3.0, 0.5]
    assert all(type(number("k", v)) is float for v in (2, np.int64(1)))


def test_bounded_ends_open_or_closed_with_the_unit_in_the_message():
    assert bounded("x_d", 0.5, 0.5, 30.0, unit="m") == 0.5
    with pytest.raises(ParameterError, match=r"^kx: 0 is out of bounds \(0, 5\]$"):
        bounded("kx", 0, 0.0, 5.0, lo_open=True)
    with pytest.raises(ParameterError, match=r"^fov_deg: 180 is out of bounds \(0, 180\) deg$"):
        bounded("fov_deg", 180, 0.0, 180.0, lo_open=True, unit="deg", hi_open=True)
    with pytest.raises(ParameterError, match=r"^x_d: 'far' is not a number$"):
        bounded("x_d", "far", 0.5, 30.0)


def test_integer_positive_flag_text_and_choice():
    assert integer("n", 50.0, 1, 100) == 50 and type(integer("n", np.int64(7))) is int
    with pytest.raises(ParameterError, match=r"^n: 2.5 is not an integer$"):
        integer("n", 2.5)
    with pytest.raises(ParameterError, match=r"^n: '7' is not an integer$"):
        integer("n", "7")
    with pytest.raises(ParameterError, match=r"^port: 0 is out of bounds \[1, 65535\]$"):
        integer("port", 0, 1, 65535)
    with pytest.raises(ParameterError, match=r"^seed: -1 is out of bounds \[0, inf\]$"):
        integer("seed", -1, 0)
    with pytest.raises(ParameterError, match=r"^baud: -9600 is not > 0$"):
        positive("baud", -9600)
    with pytest.raises(ParameterError, match=r"^echo: 1 is not true or false$"):
        flag("echo", 1)
    with pytest.raises(ParameterError, match=r"^port: 5 is not a string$"):
        text("port", 5)
    assert choice("rate", 2.0, (2, 5)) == 2.0
    with pytest.raises(ParameterError, match=r"^fit: 'median' is not one of 'ransac', 'lsq'$"):
        choice("fit", "median", ("ransac", "lsq"))
    with pytest.raises(ParameterError, match=r"^sign: True is not one of 1, -1$"):
        choice("sign", True, (1, -1))


def test_parse_number_is_the_text_edge_and_still_refuses_what_is_not_a_number():
    assert parse_number("kx", " 0.9 ") == 0.9 and parse_number("kx", 2) == 2.0
    with pytest.raises(ParameterError, match=r"^kx: 'abc' is not a number$"):
        parse_number("kx", "abc")
    with pytest.raises(ParameterError, match=r"^kx: nan is not a finite number$"):
        parse_number("kx", "nan")
    with pytest.raises(ParameterError, match=r"^kx: True is not a number$"):
        parse_number("kx", True)


def test_one_error_type_and_it_is_a_value_error():
    assert issubclass(ParameterError, ValueError)


def test_text_can_require_a_value_and_vector_takes_n_finite_numbers():
    assert text("port", "/dev/ttyUSB0", nonempty=True) == "/dev/ttyUSB0"
    with pytest.raises(ParameterError, match=r"^port: '' is empty$"):
        text("port", "", nonempty=True)
    with pytest.raises(ParameterError, match=r"^host: '  ' is empty$"):
        text("host", "  ", nonempty=True)
    assert vector("r_bg", [0, 0, 0.04], 3) == (0.0, 0.0, 0.04)
    assert vector("r_bg", np.array([1.0, 2.0, 3.0]), 3) == (1.0, 2.0, 3.0)
    with pytest.raises(ParameterError, match=r"^tau_max: expected 4 numbers, got 2$"):
        vector("tau_max", (1.0, 2.0), 4)
    with pytest.raises(ParameterError, match=r"^r_bg: expected a sequence of 3 numbers, got 'abc'$"):
        vector("r_bg", "abc", 3)
    with pytest.raises(ParameterError, match=r"^r_bg\[2\]: nan is not a finite number$"):
        vector("r_bg", (0.0, 0.0, float("nan")), 3)


def test_an_integer_beyond_the_float_range_is_refused_in_a_short_message():
    huge = 10 ** 400   # TOML integers have no limit
    with pytest.raises(ParameterError, match=r"^x_d: 1{1}0{36}\.\.\. is not a finite number$"):
        number("x_d", huge)
    with pytest.raises(ParameterError, match=r"^seed: 10{36}\.\.\. is not a finite number$"):
        integer("seed", huge, 0)
    with pytest.raises(ParameterError, match=r"^x_d: 'x{36}\.\.\. is not a number$"):
        number("x_d", "x" * 1_000_000)
