"""KVH DSP-3000 100 Hz ASCII records, commands and stream."""
from __future__ import annotations

import math

import pytest

from core.protocols import DecodeError
from core.protocols.dsp3000 import (
    Dsp3000Stream, decode_commands, decode_dsp3000, encode_command, encode_dsp3000, to_gyro_sample,
)

EXAMPLE = b"       0.015733   1\r\n"  # ros-drivers/kvh_drivers dsp3000_parser_utest.cpp


def test_kvh_example_line_decodes_to_0_015733_valid():
    rec = decode_dsp3000(EXAMPLE)
    assert rec.value == 0.015733 and rec.valid
    s = to_gyro_sample(rec, t=4.0)
    assert s.t == 4.0 and s.valid and s.r == pytest.approx(math.radians(0.015733))


def test_flag_0_gives_invalid_record_and_nan_rate():
    rec = decode_dsp3000(b"      -1.250000   0\r\n")
    assert rec.value == -1.25 and not rec.valid
    s = to_gyro_sample(rec, 0.0)
    assert not s.valid and math.isnan(s.r)


def test_sign_minus_one_negates_rate():
    rec = decode_dsp3000(encode_dsp3000(10.0))
    assert to_gyro_sample(rec, 0.0, sign=-1.0).r == pytest.approx(-math.radians(10.0))
    with pytest.raises(ValueError, match="sign must be"):
        to_gyro_sample(rec, 0.0, sign=2.0)


@pytest.mark.parametrize("value, valid", [(0.015733, True), (-0.000001, True), (123.456789, False),
                                          (-9999999.999999, True), (0.0, True)])
def test_encoder_round_trips(value, valid):
    wire = encode_dsp3000(value, valid)
    assert len(wire) == 21 and wire.endswith(b"\r\n")
    rec = decode_dsp3000(wire)
    assert rec.value == pytest.approx(value, abs=5e-7) and rec.valid == valid


def test_encoder_rejects_values_that_do_not_fit():
    with pytest.raises(ValueError, match="does not fit"):
        encode_dsp3000(-123456789.0)
    with pytest.raises(ValueError, match="not finite"):
        encode_dsp3000(float("nan"))


@pytest.mark.parametrize("line, msg", [
    (b"       0.015733   1\n", "expected 21 bytes, got 20"),
    (b"       0.015733   1\n\r", "offset 19: expected CR LF"),
    (b"       0.015733 x 1\r\n", "offset 15: expected three spaces"),
    (b"       0.015733   7\r\n", "offset 18: expected valid flag '0' or '1', got b'7'"),
    (b"       0.0x5733   1\r\n", "offset 0: value field"),
])
def test_malformed_records_name_the_offset(line, msg):
    with pytest.raises(DecodeError, match=msg):
        decode_dsp3000(line)


def test_commands_are_sent_three_times_and_decode():
    assert encode_command("R") == b"RRR" and encode_command("Z", repeat=1) == b"Z"
    assert decode_commands(b"RRR\r\nPPP") == ["R"] * 3 + ["P"] * 3
    with pytest.raises(DecodeError, match="offset 2: 0x51 is not R, A, P or Z"):
        decode_commands(b"AAQ")
    with pytest.raises(ValueError, match="expected one of R, A, P, Z"):
        encode_command("X")


def test_stream_one_byte_at_a_time_with_partial_first_line_and_garbage():
    values = [0.01 * i - 0.3 for i in range(50)]
    wire = b"".join(encode_dsp3000(v, i != 7) for i, v in enumerate(values))
    data = b"733   1\r\n" + wire[:210] + b"junk\xff\r\n" + wire[210:]
    s = Dsp3000Stream()
    out = []
    for i in range(len(data)):
        out += s.feed(data[i:i + 1])
    assert [r.value for r in out] == pytest.approx(values)
    assert [r.valid for r in out].count(False) == 1 and not out[7].valid
    assert s.errors == 1 and s.skipped_bytes == 9 + 7 and "expected 21 bytes, got 7" in s.last_error


def test_stream_without_line_ends_gives_up_and_counts_error():
    s = Dsp3000Stream(max_line=64)
    assert s.feed(b"\r\n" + b"x" * 100) == []
    assert s.errors == 1 and s.skipped_bytes == 2 + 100  # the empty first line, then the run
    assert [r.value for r in s.feed(encode_dsp3000(1.5))] == [1.5]
