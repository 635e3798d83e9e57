"""Oculus SimplePingResult / SimpleFire against the liboculus captures in tests/data/sonar/."""
from __future__ import annotations

import math
import socket
import struct

import numpy as np
import pytest

from core.protocols import DecodeError
from core.protocols.oculus import (
    FLAG_SEND_GAIN, OculusFire, OculusStream, decode_simple_fire, decode_simple_ping,
    encode_simple_fire, encode_simple_ping, make_ping, to_sonar_frame,
)

from helpers import wait_for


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


# ------------------------------------------------------------------ the head's behaviour and the status datagram
def _fire(**kw):
    return decode_simple_fire(encode_simple_fire(**kw))


def test_status_datagram_is_142_bytes_and_round_trips():
    from core.protocols.oculus import OculusStatus, decode_status, encode_status
    st = OculusStatus(7892, ip="127.0.0.1", connected_ip="127.0.0.5", mac=bytes.fromhex("001b8e001ed4"),
                      temperatures=(15.0,) * 8, pressure=1.2, versions=(1, 2, 3, 4, 5, 6))
    wire = encode_status(st)
    assert len(wire) == 142 and wire[:2] == b"\x53\x4f" and struct.unpack_from("<H", wire, 2)[0] == 7892
    assert wire[16 + 36:16 + 40] == bytes((127, 0, 0, 1))  # the IP in network order
    assert decode_status(wire) == st
    with pytest.raises(DecodeError, match="141 bytes, expected 142"):
        decode_status(wire[:-1])


def test_range_in_percent_is_a_share_of_the_modes_greatest_range_and_clipped():
    from core.protocols.oculus import fired_range_m
    assert fired_range_m(_fire(master_mode=1, range_m=25.0, flags=0x08)) == pytest.approx(30.0)  # 25 % of 120 m
    assert fired_range_m(_fire(master_mode=2, range_m=25.0, flags=0x08)) == pytest.approx(10.0)  # 25 % of 40 m
    assert fired_range_m(_fire(master_mode=2, range_m=12.5, flags=0x09)) == 12.5                 # metres
    assert fired_range_m(_fire(master_mode=2, range_m=90.0, flags=0x09)) == 40.0                 # beyond HF reach
    assert fired_range_m(_fire(master_mode=1, range_m=0.01, flags=0x09)) == 0.1


@pytest.mark.parametrize("code, range_m, hz", [(0, 8.0, 10.0), (1, 8.0, 15.0), (2, 8.0, 40.0), (3, 8.0, 5.0),
                                               (4, 8.0, 2.0), (5, 8.0, 0.0), (2, 30.0, 25.0), (1, 60.0, 12.5)])
def test_ping_rate_is_the_code_but_never_faster_than_the_echo_round_trip(code, range_m, hz):
    from core.protocols.oculus import ping_rate_hz
    assert ping_rate_hz(_fire(master_mode=1, ping_rate=code, range_m=range_m)) == pytest.approx(hz)


def _udp_listener():
    u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    u.bind(("127.0.0.1", 0))
    u.settimeout(5.0)
    return u


def test_head_sends_status_datagrams_to_loopback_and_refuses_any_other_address():
    from core.protocols.oculus import PART_NUMBER_M750D, decode_status
    from sim.virtual.oculus import OculusServer
    u = _udp_listener()
    head = OculusServer(status_port=u.getsockname()[1], status_period_s=0.05, temperature_c=lambda: 14.5)
    c = socket.create_connection(("127.0.0.1", head.port))
    try:
        sts = []
        while len(sts) < 3:  # the first may predate the connection
            sts.append(decode_status(u.recv(4096)))
        st = sts[-1]
        assert st.part_number == PART_NUMBER_M750D and st.device_id == 7892
        assert st.ip == "127.0.0.1" and st.connected_ip == "127.0.0.1"
        assert st.temperatures == (14.5,) * 8
    finally:
        c.close()
        head.close()
        u.close()
    for bad in ("192.168.1.255", "255.255.255.255", "10.61.19.200", "sonar.local"):
        with pytest.raises(ValueError, match="is not a loopback address"):
            OculusServer(status_port=52102, status_host=bad)
    with pytest.raises(ValueError, match="TCP address '0.0.0.0' is not a loopback address"):
        OculusServer("0.0.0.0")


def _frame(t=0.0, n_bins=300, n_beams=64):
    from core.messages import SonarFrame
    img = np.zeros((n_bins, n_beams), np.uint8)
    img[100:103] = 200
    img[:, 5] = np.arange(n_bins) % 256
    return SonarFrame(t=t, image=img, bearings=np.radians(np.linspace(-65, 65, n_beams)), range_start=0.0, bin_m=0.02)


def _one_ping(head, client, frame):
    assert head.serve(frame)
    s = OculusStream()
    out = []
    while not out:
        out = s.feed(client.recv(1 << 16))
    return out[0], s


@pytest.mark.parametrize("flags, bits, gain", [(0x09, 8, False), (0x0B, 16, False), (0x0D, 8, True), (0x0F, 16, True)])
def test_head_serves_8_or_16_bit_with_or_without_row_gain_as_fired(flags, bits, gain):
    from sim.virtual.oculus import OculusServer
    head = OculusServer()
    c = socket.create_connection(("127.0.0.1", head.port))
    c.settimeout(5.0)
    try:
        c.sendall(encode_simple_fire(master_mode=2, ping_rate=0, range_m=4.0, flags=flags, gain_percent=60.0))
        assert wait_for(lambda: head.fires >= 1, 5.0)
        p, s = _one_ping(head, c, _frame(t=1.0))
        fr = _frame()
        assert p.image.shape == (200, 64) and p.n_ranges * p.range_resolution == pytest.approx(4.0)
        want = fr.image[:200].astype(np.uint16) * 257 if bits == 16 else fr.image[:200]
        assert p.image.dtype == (np.uint16 if bits == 16 else np.uint8) and p.data_size == (bits // 8 - 1)
        np.testing.assert_array_equal(p.image, want)
        assert (p.row_gain is not None) == gain and p.fire.flags == flags
        if gain:
            assert p.row_gain.shape == (200,) and np.all(p.row_gain == 1)
        assert p.frequency == 1.2e6 and p.fire.gain_percent == 60.0 and p.header.msg_version == 1
        np.testing.assert_array_equal(to_sonar_frame(p, 0.0).image, fr.image[:200])  # back to the 8-bit render
        assert s.errors == 0
    finally:
        c.close()
        head.close()


def test_range_fired_as_percent_cuts_the_served_image():
    from sim.virtual.oculus import OculusServer
    head = OculusServer()
    c = socket.create_connection(("127.0.0.1", head.port))
    c.settimeout(5.0)
    try:
        c.sendall(encode_simple_fire(master_mode=2, ping_rate=3, range_m=10.0, flags=0x08))  # 10 % of 40 m
        assert wait_for(lambda: head.fires >= 1, 5.0)
        assert head.range_m == pytest.approx(4.0) and head.rate_hz == 5.0
        p, _ = _one_ping(head, c, _frame(t=1.0))
        assert p.n_ranges == 200 and p.fire.range == pytest.approx(4.0)
    finally:
        c.close()
        head.close()


def test_oculus_python_reads_the_served_v2_ping():
    """oculus-python (bps_oculus), an independent Oculus client, parses a ping the simulated head
    serves. ``./dev setup`` installs it with ``pip install --no-deps oculus-python==0.0.2a1``: it
    declares opencv-python, which would overwrite the cv2 folder of the project's
    opencv-python-headless, and netCDF4/xarray/dask/rosbags for its file tools, while the ping
    parser used here (bps_oculus.core) needs only numpy and cv2. So it is no test extra.
    Its 0.0.2a1 cannot build a v1 result (OculusSimpleFireMessage lacks ``pack``): the head is
    fired with a v2 SimpleFire and answers in v2, as a real head does."""
    core = pytest.importorskip("bps_oculus.core", reason="oculus-python is not installed: ./dev setup installs it "
                               "with pip install --no-deps oculus-python==0.0.2a1 (its declared opencv-python "
                               "clashes with opencv-python-headless)")
    from sim.virtual.oculus import OculusServer
    head = OculusServer()
    c = socket.create_connection(("127.0.0.1", head.port))
    c.settimeout(5.0)
    try:
        c.sendall(encode_simple_fire(master_mode=1, ping_rate=0, range_m=5.0, flags=0x0D, version=2))  # 8-bit, gain
        assert wait_for(lambda: head.fires >= 1, 5.0)
        buf = b""
        assert head.serve(_frame(t=2.0))
        while len(buf) < 16 or len(buf) < 16 + struct.unpack_from("<I", buf, 10)[0]:
            buf += c.recv(1 << 16)
        msg = core.process_raw(buf)
        polar = core.parse_polar_image(buf, msg)
        assert (msg.nRanges, msg.nBeams, msg.pingId, msg.fireMessage.masterMode) == (250, 64, 1, 1)
        assert msg.frequency == 750e3 and msg.rangeResolution == pytest.approx(0.02) and msg.pingStartTime == 2.0
        assert msg.temperature == 15.0 and msg.fireMessage.head.msgVersion == 2
        np.testing.assert_array_equal(polar.polar_image, _frame().image[:250])
        np.testing.assert_allclose(polar.bearing_table, np.radians(np.linspace(-65, 65, 64)), atol=1e-4)
        assert np.all(polar.gain_table == 1) and polar.ranging_table[-1] == pytest.approx(5.0)
    finally:
        c.close()
        head.close()
