"""core.validate: the one home of the parameter validators (numbers are real numbers, finite,
in range; every message names the key)."""
from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from core.validate import (ParameterError, bounded, choice, flag, integer, json_nesting_exceeds, number,
                           parse_number, positive, text, vector)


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


# ---------------------------------------------------------------------------- json_nesting_exceeds
def _decoded_depth(v) -> int:
    """The independent reference: the nesting of the value json decoded (a scalar 0)."""
    if isinstance(v, dict):
        return 1 + max((_decoded_depth(x) for x in v.values()), default=0)
    if isinstance(v, list):
        return 1 + max((_decoded_depth(x) for x in v), default=0)
    return 0


_TRICKY_TEXT = st.text(alphabet='[]{}"\\ab\u00e9\u4e16', max_size=6)
_JSON_VALUES = st.recursive(st.none() | st.integers() | _TRICKY_TEXT,
                            lambda inner: st.lists(inner, max_size=3)
                            | st.dictionaries(_TRICKY_TEXT, inner, max_size=3), max_leaves=40)


@settings(max_examples=300, deadline=None)
@given(value=_JSON_VALUES, limit=st.integers(0, 6))
def test_json_nesting_exceeds_agrees_with_the_decoded_depth_brackets_in_strings_not_counted(value, limit):
    body = json.dumps(value, ensure_ascii=False).encode()
    assert json_nesting_exceeds(body, limit) == (_decoded_depth(json.loads(body)) > limit)


def test_json_nesting_exceeds_finds_what_the_decoder_cannot_nest_and_reads_no_string_as_depth():
    # the command flood's 2 kB: 1000 lists deep, more than json.loads itself can decode
    with pytest.raises(RecursionError):
        json.loads(b"[" * 1000 + b"]" * 1000)
    assert json_nesting_exceeds(b"[" * 1000 + b"]" * 1000, 32)
    assert json_nesting_exceeds(b"[" * 33, 32)                         # never closed: still 33 deep
    assert json_nesting_exceeds(b"[" * 20 + b'{"a":' * 13 + b"1", 32)   # mixed, past the limit later
    assert not json_nesting_exceeds(b"[" * 32 + b"]" * 32, 32)
    assert not json_nesting_exceeds(b"[]" * 8000, 32)                  # many, never deep
    assert not json_nesting_exceeds(b'{"op": "set", "key": "' + b"[" * 100 + b'"}', 32)
    assert not json_nesting_exceeds(b'{"op": "' + b"[" * 100, 32)        # an unterminated string
    assert not json_nesting_exceeds(b'{"a\\"' + b"[" * 40 + b'": 1}', 32)  # an escaped quote
