"""Oculus SimplePingResult / SimpleFire against the liboculus captures in tests/data/sonar/."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from core.protocols import DecodeError
from core.protocols.oculus import (
    FLAG_SEND_GAIN, OculusFire, OculusPing, OculusStream, decode_simple_fire, decode_simple_ping,
    encode_simple_fire, encode_simple_ping, iter_oculus, make_ping, to_sonar_frame,
)


def test_one_ping_decodes_to_256_by_703_with_stated_fields(data_dir):
    data = (data_dir / "sonar/one_ping_8bit.raw").read_bytes()
    p = decode_simple_ping(data)
    assert p.header.source_id == 7892 and p.header.msg_version == 0 and p.version == 1
    assert p.header.payload_size == 182000 and p.message_size == 182016 == len(data)
    assert p.image.shape == (703, 256) and p.image.dtype == np.uint8
    assert (p.image_offset, p.image_size) == (2048, 179968)
    assert p.fire.master_mode == 2 and p.fire.range == 2.0 and p.fire.gain_percent == 50.0
    assert p.fire.flags == 0x19 and p.row_gain is None
    assert p.frequency == pytest.approx(2.0989e6, rel=1e-4)
    assert p.speed_of_sound_used == pytest.approx(1490.66, abs=0.01)
    assert p.range_resolution == pytest.approx(2.842e-3, abs=1e-6)
    assert p.bearings_cdeg[0] == -3000 and p.bearings_cdeg[-1] == 3000
    assert math.degrees(p.bearings[0]) == pytest.approx(-30.0)
    assert np.all(np.diff(p.bearings) > 0)
    assert p.n_ranges * p.range_resolution == pytest.approx(2.0, abs=0.01)
    # the image is the last 179968 bytes of the file, row-major
    np.testing.assert_array_equal(p.image.ravel(), np.frombuffer(data, np.uint8, offset=2048))


def test_bright_band_between_0_6_and_1_0_m(data_dir):
    p = decode_simple_ping((data_dir / "sonar/one_ping_8bit.raw").read_bytes())
    f = to_sonar_frame(p, t=10.0)
    assert f.source == "oculus" and f.t == 10.0 and f.range_start == 0.0
    assert f.image.shape == (703, 256) and f.bearings.shape == (256,)
    prof = f.image.astype(float).mean(axis=1)
    peak_range = f.bin_ranges()[int(np.argmax(prof))]
    assert 0.6 <= peak_range <= 1.0


def test_three_pings_have_ids_415323_to_415325(data_dir):
    data = (data_dir / "sonar/three_pings_8bit.raw").read_bytes()
    s = OculusStream()
    out = s.feed(data)
    assert [p.ping_id for p in out] == [415323, 415324, 415325]
    assert all(p.image.shape == (703, 256) for p in out)
    assert s.errors == 0 and s.skipped_bytes == 0


def test_stream_survives_split_at_every_point_garbage_and_corruption(data_dir):
    one = (data_dir / "sonar/one_ping_8bit.raw").read_bytes()
    bad = bytearray(one)
    struct.pack_into("<I", bad, 114, 12345)  # imageSize wrong -> decode error
    data = b"\x53\x4f\x00" + b"junk" + one + bytes(bad) + b"\x00" * 5 + one
    ref = decode_simple_ping(one)
    s = OculusStream()
    out = []
    step = 997  # odd chunking, plus a one-byte-at-a-time pass over the header and the tail below
    for i in range(0, len(data), step):
        out += s.feed(data[i:i + step])
    assert len(out) == 2 and all(np.array_equal(p.image, ref.image) for p in out)
    assert s.errors >= 1  # the corrupted message (and any false 53 4F inside it)
    assert s.skipped_bytes >= 7 + len(bad) + 5
    # byte at a time across the whole first message
    s2 = OculusStream()
    got = []
    for i in range(len(one)):
        got += s2.feed(one[i:i + 1])
    assert len(got) == 1 and got[0].ping_id == ref.ping_id and s2.errors == 0


def test_corrupted_image_size_is_named(data_dir):
    bad = bytearray((data_dir / "sonar/one_ping_8bit.raw").read_bytes())
    struct.pack_into("<I", bad, 114, 12345)
    with pytest.raises(DecodeError, match=r"offset 114: imageSize 12345, expected 179968 \(703 ranges x 256 B"):
        decode_simple_ping(bad)
    with pytest.raises(DecodeError, match="truncated: header says 182016 bytes, have 1000"):
        decode_simple_ping(bytes(bad[:1000]))
    with pytest.raises(DecodeError, match="expected oculusId 0x4F53"):
        decode_simple_ping(b"\x00" * 200)


def test_real_ping_round_trips_through_encoder(data_dir):
    p = decode_simple_ping((data_dir / "sonar/one_ping_8bit.raw").read_bytes())
    wire = encode_simple_ping(p)
    assert len(wire) == 182016
    q = decode_simple_ping(wire)
    np.testing.assert_array_equal(q.image, p.image)
    np.testing.assert_array_equal(q.bearings_cdeg, p.bearings_cdeg)
    assert (q.ping_id, q.range_resolution, q.frequency, q.fire.flags, q.image_offset) == \
        (p.ping_id, p.range_resolution, p.frequency, p.fire.flags, 2048)


@pytest.mark.parametrize("version", [1, 2])
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_made_ping_round_trips_v1_v2_8_16_bit_with_row_gain(version, dtype):
    rng = np.random.default_rng(3)
    img = rng.integers(0, np.iinfo(dtype).max, size=(50, 16), dtype=dtype)
    bearings = np.radians(np.linspace(-65, 65, 16))
    gain = np.arange(50, dtype=np.uint32) * 1000
    p = make_ping(img, bearings, 0.01, ping_id=77, version=version, row_gain=gain)
    q = decode_simple_ping(encode_simple_ping(p))
    assert q.header.msg_version == version and q.fire.flags & FLAG_SEND_GAIN
    np.testing.assert_array_equal(q.image, img)
    np.testing.assert_array_equal(q.row_gain, gain)
    np.testing.assert_allclose(q.bearings, bearings, atol=math.radians(0.005))
    assert q.ping_id == 77 and q.range_resolution == 0.01 and q.fire.range == pytest.approx(0.5)
    f = to_sonar_frame(q, 1.0)
    assert f.image.dtype == np.uint8
    if dtype == np.uint16:
        np.testing.assert_array_equal(f.image, (img >> 8).astype(np.uint8))


def test_simple_fire_53_and_89_bytes_round_trip():
    w = encode_simple_fire(master_mode=1, ping_rate=3, range_m=12.5, gain_percent=80.0, flags=0x09)
    assert len(w) == 53 and w[:2] == b"\x53\x4f" and struct.unpack_from("<H", w, 6)[0] == 0x15
    f = decode_simple_fire(w)
    assert (f.master_mode, f.ping_rate, f.range, f.gain_percent, f.flags) == (1, 3, 12.5, 80.0, 0x09)
    w2 = encode_simple_fire(version=2, ext_flags=5)
    assert len(w2) == 89 and decode_simple_fire(w2).ext_flags == 5
    out = OculusStream().feed(w + w2)
    assert [type(x) for x in out] == [OculusFire, OculusFire]
    with pytest.raises(ValueError, match="masterMode 3"):
        encode_simple_fire(master_mode=3)
    with pytest.raises(ValueError, match="pingRate 9"):
        encode_simple_fire(ping_rate=9)
    with pytest.raises(DecodeError, match="expected payloadSize 37, got 36"):
        decode_simple_fire(w[:10] + struct.pack("<I", 36) + w[14:])


def test_false_sync_claiming_megabytes_does_not_hold_back_a_ping(data_dir):
    one = (data_dir / "sonar/one_ping_8bit.raw").read_bytes()
    fake = struct.pack("<HHHHHIH", 0x4F53, 0, 0, 0x23, 1, 10_000_000, 0)
    s = OculusStream()
    out = s.feed(fake + one)
    assert len(out) == 1 and out[0].ping_id == 415323
    assert s.errors == 1 and "false sync" in s.last_error and s.skipped_bytes == len(fake)
