"""Keller bus codec: CRC, F48/F73/F74, exceptions, echo, streams; the docs/PROTOCOLS.md §3 frames."""
from __future__ import annotations

import struct

import numpy as np
import pytest

from core.protocols import DecodeError
from core.protocols.keller import (
    CH_P1, CH_TOB1, F48_INIT, F73_READ_FLOAT, KellerRequest, KellerRequestStream, KellerStream,
    crc16_modbus, decode_request, decode_response, depth_from_pressure, encode_exception,
    encode_f48_request, encode_f48_response, encode_f73_request, encode_f73_response,
    encode_f74_request, encode_f74_response, to_depth_sample,
)

H = bytes.fromhex


def test_crc16_modbus_check_values():
    assert crc16_modbus(b"123456789") == 0x4B37
    assert encode_f48_request(2) == H("02 30 C4 00")


# docs/PROTOCOLS.md §3 worked frames: (request, response, channel, value)
WORKED = [
    ("FA 49 01 A1 A7", "FA 49 3F 6D BA AC 00 1A 1B", 250, CH_P1, 0.9286296),
    ("01 49 01 50 D6", "01 49 3F 6D B1 53 00 E7 61", 1, CH_P1, 0.9284870),
    ("01 49 02 51 96", "01 49 3F 6D B2 F2 00 77 E8", 1, 2, 0.9285117),
    ("FA 49 04 A2 67", "FA 49 41 C9 B8 00 00 E0 CC", 250, CH_TOB1, 25.21484),
    ("01 49 04 53 16", "01 49 41 CA 51 80 00 5F 36", 1, CH_TOB1, 25.28979),
]


@pytest.mark.parametrize("req, resp, addr, ch, value", WORKED)
def test_worked_frames_encode_and_decode_to_stated_values(req, resp, addr, ch, value):
    assert encode_f73_request(addr, ch) == H(req)
    assert decode_request(H(req)) == KellerRequest(addr, F73_READ_FLOAT, ch)
    r = decode_response(H(resp), request=H(req))
    assert r.ok and r.address == addr and r.function == 0x49 and r.stat == 0
    assert r.value == pytest.approx(value, rel=2e-7)
    assert encode_f73_response(addr, r.value, r.stat) == H(resp)


def test_f48_request_to_address_1_and_reply_class_5_group_20():
    assert encode_f48_request(1) == H("01 30 34 00")
    wire = encode_f48_response(1, device_class=5, group=20, year=16, week=10, buffer=0, stat=0)
    assert wire[:4] == H("01 30 05 14") and len(wire) == 10
    r = decode_response(wire, request=encode_f48_request(1))
    assert (r.device_class, r.group, r.year, r.week, r.stat) == (5, 20, 16, 10, 0)
    assert decode_request(encode_f48_request(1)) == KellerRequest(1, F48_INIT, None)


def test_f74_round_trip_int32_big_endian():
    wire = encode_f74_response(1, -123456, stat=0)
    assert wire[2:6] == struct.pack(">i", -123456)
    r = decode_response(wire, request=encode_f74_request(1, CH_P1))
    assert r.value == -123456 and isinstance(r.value, int)


def test_exception_32_not_initialised():
    wire = encode_exception(1, F73_READ_FLOAT, 32)
    assert wire[:3] == H("01 C9 20") and len(wire) == 5
    r = decode_response(wire, request=encode_f73_request(1, CH_P1))
    assert not r.ok and r.exception == 32 and r.function == 0x49
    assert "not initialised" in r.exception_text
    with pytest.raises(DecodeError, match="exception 32"):
        to_depth_sample(r, 0.0)


def test_echo_is_stripped_and_checked():
    req = encode_f73_request(1, CH_P1)
    resp = H("01 49 3F 6D B1 53 00 E7 61")
    r = decode_response(req + resp, request=req, echo=True)
    assert r.value == pytest.approx(0.9284870, rel=2e-7)
    with pytest.raises(DecodeError, match="echo at offset 0: expected 01 49 01 50 d6, got 01 49 01 50 d7"):
        decode_response(req[:-1] + b"\xd7" + resp, request=req, echo=True)


def test_bad_crc_names_offset_expected_and_got():
    with pytest.raises(DecodeError, match="CRC at offset 7: expected 1A 1B, got 1A 1C"):
        decode_response(H("FA 49 3F 6D BA AC 00 1A 1C"))


def test_reply_from_wrong_function_or_address_rejected():
    resp = H("01 49 3F 6D B1 53 00 E7 61")
    with pytest.raises(DecodeError, match="answers function 0x49, request was 0x30"):
        decode_response(resp, request=encode_f48_request(1))
    with pytest.raises(DecodeError, match="from address 1, request was to 2"):
        decode_response(resp, request=encode_f73_request(2, 1))


def test_depth_from_p1_with_rho_and_atmospheric_offset():
    # 1.5 bar absolute, 1.0 bar at the surface, fresh water 1000 kg/m3: 0.5e5 / (1000 g)
    assert depth_from_pressure(1.5, 1.0, rho=1000.0) == pytest.approx(5.0985, abs=1e-4)
    r = decode_response(encode_f73_response(1, 1.5))
    s = to_depth_sample(r, 2.0, p_atm_bar=1.0, rho=1000.0)
    assert s.t == 2.0 and s.z == pytest.approx(0.5e5 / (1000.0 * 9.80665), rel=1e-6)
    bad = decode_response(encode_f73_response(1, 1.5, stat=0b10))
    with pytest.raises(DecodeError, match="P1 error bit set"):
        to_depth_sample(bad, 0.0)


def test_master_stream_with_echo_one_byte_at_a_time_and_garbage():
    s = KellerStream(echo=True)
    frames = []
    for _, resp, addr, ch, value in WORKED:
        req = encode_f73_request(addr, ch)
        s.expect(req)
        frames.append(req + H(resp))
    data = b"".join(frames)
    out = []
    for i in range(len(data)):
        out += s.feed(data[i:i + 1])
    assert [r.value for r in out] == pytest.approx([w[4] for w in WORKED], rel=2e-7)
    assert s.errors == 0 and s.skipped_bytes == 0
    s2 = KellerStream()
    bad = bytearray(H(WORKED[0][1]))
    bad[4] ^= 1
    out = s2.feed(b"\x00\x00" + bytes(bad) + H(WORKED[1][1]))
    assert [r.address for r in out] == [1]
    assert s2.errors >= 1 and s2.skipped_bytes == 2 + len(bad)


def test_slave_stream_parses_requests_and_flags_unknown_function():
    unknown = b"\x01\x42\x05" + struct.pack(">H", crc16_modbus(b"\x01\x42\x05"))  # F66 set address (not served)
    data = encode_f48_request(1) + encode_f73_request(1, CH_P1) + unknown + encode_f73_request(250, CH_TOB1)
    s = KellerRequestStream()
    out = []
    for i in range(len(data)):
        out += s.feed(data[i:i + 1])
    assert out == [KellerRequest(1, 0x30), KellerRequest(1, 0x49, 1), KellerRequest(1, 0x42),
                   KellerRequest(250, 0x49, 4)]
    assert s.errors == 0
    s.feed(b"\x01\x49\x01\x00\x00")  # bad CRC
    assert s.errors == 1 and "CRC at offset 3" in s.last_error


def test_encoders_reject_out_of_range_values():
    with pytest.raises(ValueError, match="address 300"):
        encode_f73_request(300)
    with pytest.raises(ValueError, match="not finite"):
        encode_f73_response(1, float("inf"))
    with pytest.raises(ValueError, match="does not fit int32"):
        encode_f74_response(1, 2**31)


def _crc_bitwise(data: bytes) -> int:
    """CRC-16/MODBUS bit by bit, as the Keller manual states it (the reference for the table)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc


def test_table_crc_equals_the_bitwise_definition():
    rng = np.random.default_rng(11)
    for n in (0, 1, 2, 7, 8, 100):
        for _ in range(50):
            b = rng.bytes(n)
            assert crc16_modbus(b) == _crc_bitwise(b)


@pytest.mark.parametrize("length", [4, 5, 9, 10])
def test_crc_valid_at_every_offset_equals_checking_each_frame(length):
    from core.protocols.keller import crc_valid_at
    rng = np.random.default_rng(length)
    frames = [encode_f48_request(3), encode_f73_request(1, 1), encode_f73_response(1, 0.5),
              encode_f48_response(1), encode_exception(1, 0x49, 32)]
    data = b"".join(rng.bytes(int(rng.integers(0, 20))) + frames[int(rng.integers(0, 5))] for _ in range(200))
    want = [o + length <= len(data) and _crc_bitwise(data[o:o + length - 2]) == (data[o + length - 2] << 8 | data[o + length - 1])
            for o in range(len(data))]
    got = crc_valid_at(data, length)
    assert got.tolist() == want and sum(want) >= 20


def test_f69_serial_number_and_f30_coefficient_frames_round_trip():
    from core.protocols.keller import (
        COEFF_P1_GAIN, F30_READ_COEFFICIENT, F69_READ_SERIAL, encode_f30_request, encode_f30_response,
        encode_f69_request, encode_f69_response,
    )
    q69 = encode_f69_request(1)
    assert q69[:2] == H("01 45") and len(q69) == 4
    assert decode_request(q69) == KellerRequest(1, F69_READ_SERIAL, None)
    r = decode_response(encode_f69_response(1, 3310042), request=q69)
    assert r.ok and r.value == 3310042 and r.stat is None
    assert encode_f69_response(1, 3310042)[2:6] == struct.pack(">I", 3310042)
    q30 = encode_f30_request(1, COEFF_P1_GAIN)
    assert q30[:3] == H("01 1E 41") and decode_request(q30) == KellerRequest(1, F30_READ_COEFFICIENT, 65)
    w30 = encode_f30_response(1, 1.0025)
    assert len(w30) == 8 and w30[2:6] == struct.pack(">f", 1.0025)
    assert decode_response(w30, request=q30).value == pytest.approx(1.0025, rel=1e-7)
    with pytest.raises(ValueError, match="does not fit u32"):
        encode_f69_response(1, -1)
    # both in a byte stream between other replies
    s = KellerStream()
    out = s.feed(encode_f69_response(1, 42) + encode_f73_response(1, 0.5) + w30)
    assert [(r.function, r.value) for r in out] == [(0x45, 42), (0x49, 0.5), (0x1E, pytest.approx(1.0025))]


# ------------------------------------------------------------------ the simulated slave, as keller-protocol sees it
def _keller_protocol():
    return pytest.importorskip("keller_protocol.keller_protocol",
                               reason="keller-protocol (the manufacturer's Python package, test extra) is not installed")


def test_slave_answers_keller_protocol_f48_f73_f69_f30_at_its_address_and_250(tmp_path):
    kp = _keller_protocol()
    from sim.virtual.keller import KellerSlave
    from sim.virtual.pty import PtyDevice
    dev = PtyDevice(tmp_path / "depth")
    slave = KellerSlave(dev, lambda: 1.0850, lambda: 15.0, address=7, serial_number=4242001,
                        coefficients={64: 0.0012, 65: 0.99875})
    try:
        bus = kp.KellerProtocol(str(tmp_path / "depth"), timeout=0.3, echo=False)
        assert bus.f48(7).startswith("5.20-")  # class 5 (Series 30), group 20
        assert bus.f73(7, 1) == pytest.approx(1.0850, rel=1e-7)
        assert bus.f73(7, 4) == pytest.approx(15.0)
        assert bus.f69(7) == 4242001
        assert bus.f30(7, 64) == pytest.approx(0.0012, rel=1e-6)
        assert bus.f30(7, 65) == pytest.approx(0.99875, rel=1e-7)
        assert bus.f69(250) == 4242001  # the transparent address: the one device answers
        with pytest.raises(Exception, match="Device Error number: 158"):  # 0x1E | 0x80: F30 exception
            bus.f30(7, 99)  # a coefficient it does not hold: exception 2
        n = slave.ignored
        with pytest.raises(ConnectionRefusedError, match="address 1 did not respond"):
            bus.f73(1, 1)  # another device's address: silence, not an answer as 7
        assert slave.ignored == n + 1
    finally:
        slave.close()
        dev.close()


def test_slave_reply_to_the_transparent_address_names_250_on_the_wire(tmp_path):
    import serial
    from sim.virtual.keller import KellerSlave
    from sim.virtual.pty import PtyDevice
    p1 = struct.unpack(">f", H("3F 6D BA AC"))[0]  # the manual's 0.9286296 bar, exactly as f32
    dev = PtyDevice(tmp_path / "depth")
    slave = KellerSlave(dev, lambda: p1, lambda: 25.0)
    line = serial.Serial(str(tmp_path / "depth"), 9600, timeout=0.3)
    try:
        line.write(encode_f48_request(250))
        assert line.read(10)[:2] == H("FA 30")
        line.write(H("FA 49 01 A1 A7"))
        assert line.read(9) == H("FA 49 3F 6D BA AC 00 1A 1B")  # the manual's worked reply, address 250
        line.write(encode_f73_request(2, CH_P1))
        assert line.read(9) == b""  # address 2 is another device's
        with pytest.raises(ValueError, match="address 250"):
            KellerSlave(dev, lambda: 1.0, address=250)
    finally:
        line.close()
        slave.close()
        dev.close()
