"""Water Linked DVL A50/A125: the codec against Water Linked's documented examples, value for
value (tests/data/waterlinked/, NOTICE.md says where each is from), its bounds, its stream,
and the drivers over real TCP on loopback and a real pseudo-terminal."""
from __future__ import annotations

import dataclasses
import json
import math
import socket
import threading

import numpy as np
import pytest

from core.drivers.waterlinked import WaterlinkedDvlClient, WaterlinkedSerialDvl
from core.limits import OutOfBounds
from core.messages import DeviceRefusal
from core.protocols import DecodeError
from core.protocols import waterlinked as W
from sim.virtual import PtyDevice

from helpers import FakeClock, wait_for


@pytest.fixture
def wl(data_dir):
    return data_dir / "waterlinked"


def _lines(path):
    return [ln for ln in path.read_text().splitlines() if ln.strip()]


# ----------------------------------------------------------------------------- serial examples
def test_crc8_is_the_documented_crc_with_check_value_f4():
    assert W.crc8(b"123456789") == 0xF4


def test_serial_wrz_example_decodes_value_for_value(wl):
    v = W.decode_sentence(_lines(wl / "serial_examples.txt")[0])
    assert isinstance(v, W.WlVelocity)
    assert (v.vx, v.vy, v.vz) == (0.120, -0.400, 2.000)
    assert v.velocity_valid and v.altitude == 1.30 and v.fom == 1.855
    assert v.covariance == (1e-07, 0.0, 1.4, 0.0, 1.2, 0.0, 0.2, 0.0, 1e09)
    assert (v.time_of_validity_us, v.time_of_transmission_us, v.time_ms, v.status) == (7, 14, 123.0, 1)
    assert v.high_temperature  # status 1: bit 0


def test_serial_wru_examples_decode_four_transducers(wl):
    beams = [W.decode_sentence(s) for s in _lines(wl / "serial_examples.txt")[1:5]]
    got = [(b.id, b.velocity, b.distance, b.rssi, b.nsd) for b in beams]
    assert got == [(0, 0.070, 1.10, -40, -95), (1, -0.500, 1.25, -62, -104),
                   (2, 2.200, 1.40, -56, -98), (3, 1.800, 1.35, -58, -96)]
    assert all(b.beam_valid for b in beams)


def test_serial_wrp_examples_decode_dead_reckoning(wl):
    p0, p1 = (W.decode_sentence(s) for s in _lines(wl / "serial_examples.txt")[5:7])
    assert (p0.ts, p0.x, p0.y, p0.z, p0.std, p0.roll_deg, p0.pitch_deg, p0.yaw_deg, p0.status) == \
        (49056.809, 0.41, 0.15, 1.23, 0.4, 53.9, 13.0, 19.3, 0)
    assert (p1.ts, p1.x, p1.y) == (49057.269, 0.39, 0.18)
    assert p0.yaw == pytest.approx(math.radians(19.3))


def test_wrs_example_as_printed_is_refused_for_its_checksum_and_decodes_with_its_own(wl):
    """Water Linked's wrs example carries the wrz example's checksum (*50); its own CRC is 7b."""
    line = _lines(wl / "wrs_example_as_printed.txt")[0]
    with pytest.raises(DecodeError, match="checksum 50, computed 7b"):
        W.decode_sentence(line)
    v = W.decode_sentence(line[:-2] + "7b")
    assert v.type == "velocity_water" and math.isnan(v.altitude) and (v.vx, v.fom) == (0.120, 1.855)


def test_serial_sentence_with_one_digit_changed_is_refused(wl):
    line = _lines(wl / "serial_examples.txt")[1].replace("0.070", "0.071")
    with pytest.raises(DecodeError, match=r"wru offset \d+: checksum 9c"):
        W.decode_sentence(line)


def test_serial_encoders_round_trip_and_replies(wl):
    for line in _lines(wl / "serial_examples.txt"):
        rec = W.decode_sentence(line)
        enc = {W.WlVelocity: W.encode_wrz, W.WlTransducer: W.encode_wru, W.WlPosition: W.encode_wrp}[type(rec)](rec)
        assert W.decode_sentence(enc) == rec
    assert W.decode_sentence(W.encode_serial_command("wra")) == W.WlReply("a")
    assert W.encode_serial_command("wcr") == b"wcr*%02x\r\n" % W.crc8(b"wcr")


# ----------------------------------------------------------------------------- JSON examples
def test_json_velocity_example_decodes_value_for_value(wl):
    v = W.decode_json(_lines(wl / "json_examples.jsonl")[0])
    assert v.type == "velocity" and v.format == "json_v3.2" and v.tracking_mode == "bottom"
    assert (v.vx, v.vy, v.vz) == (-3.713480691658333e-05, 5.703703573090024e-05, 2.4990416932269e-05)
    assert v.fom == 0.00016016385052353144 and v.altitude == 0.4949815273284912
    assert v.covariance_matrix[0, 1] == -3.3937477272871774e-09 and v.covariance_matrix[2, 2] == 1.5971971523143225e-09
    np.testing.assert_array_equal(v.covariance_matrix, v.covariance_matrix.T)
    assert [t.id for t in v.transducers] == [0, 1, 2, 3]
    assert v.transducers[2].distance == 0.537600040435791 and v.transducers[3].nsd == -88.32147216796875
    assert (v.time_of_validity_us, v.time_of_transmission_us, v.time_ms) == \
        (1638191471563017, 1638191471752336, 106.3935775756836)
    assert v.latency == pytest.approx(0.189319)


def test_json_position_and_responses_decode(wl):
    lines = _lines(wl / "json_examples.jsonl")
    p = W.decode_json(lines[1])
    assert (p.ts, p.x, p.y, p.z, p.std) == (49056.809, 12.43563613697886467, 64.617631152402609587,
                                            1.767641898933798075, 0.001959984190762043)
    cfg = W.decode_json(lines[2])
    assert cfg == W.WlResponse("get_config", True, "", W.WlConfig(1475.0, 20.0, True, False, "auto", True), "json_v3.1")
    assert [W.decode_json(s).response_to for s in lines[3:]] == ["reset_dead_reckoning", "calibrate_gyro", "set_config"]
    assert all(W.decode_json(s).success and W.decode_json(s).result is None for s in lines[3:])


def test_json_commands_as_documented_and_as_we_encode_them(wl):
    docs = [W.decode_json(s) for s in _lines(wl / "json_commands.jsonl")]
    assert [c.command for c in docs] == ["reset_dead_reckoning", "calibrate_gyro", "get_config", "set_config"]
    assert docs[3].parameters == (("speed_of_sound", 1480),)
    ours = [W.encode_command("reset_dead_reckoning"), W.encode_command("calibrate_gyro"),
            W.encode_command("get_config"), W.encode_command("set_config", {"speed_of_sound": 1480})]
    assert [json.loads(o) for o in ours] == [json.loads(s) for s in _lines(wl / "json_commands.jsonl")]


def test_json_velocity_round_trips_through_our_encoder(wl):
    v = W.decode_json(_lines(wl / "json_examples.jsonl")[0])
    assert W.decode_json(W.encode_velocity_json(v)) == v


# ----------------------------------------------------------------------------- bounds and axes
def _report(**kw) -> W.WlVelocity:
    base = dict(vx=0.1, vy=0.0, vz=0.0, velocity_valid=True, altitude=2.0, fom=0.002, covariance=(0.0,) * 9,
                time_of_validity_us=1_000_000, time_of_transmission_us=1_100_000, time_ms=100.0, status=0)
    base.update(kw)
    return W.WlVelocity(**base)


def test_mounting_90_deg_led_to_starboard_reads_forward_motion_as_surge():
    """Axes page: the A50 with its LED 90 deg clockwise from the vehicle's forward axis has
    mounting 90 deg; the vehicle going ahead at 1 m/s is -1 m/s on the DVL's y (right of the LED)."""
    s = W.to_dvl_sample(_report(vx=0.0, vy=-1.0), 5.0, mounting_deg=90.0)
    assert (s.u, s.v, s.w) == pytest.approx((1.0, 0.0, 0.0), abs=1e-12)
    s = W.to_dvl_sample(_report(vx=1.0, vy=0.0), 5.0, mounting_deg=180.0)
    assert (s.u, s.v) == pytest.approx((-1.0, 0.0), abs=1e-12)


def test_velocity_over_the_a50_maximum_refused_but_within_the_a125s():
    fast = _report(vx=4.0)
    with pytest.raises(OutOfBounds, match=r"\(A50\): vx: 4 is out of bounds \[-3.75, 3.75\] m/s"):
        W.to_dvl_sample(fast, 0.0, "a50")
    assert W.to_dvl_sample(fast, 0.0, "a125").u == 4.0
    beyond = W.decode_json(W.encode_velocity_json(_report(vz=-12.0)).decode())  # decoded as sent ...
    assert beyond.vz == -12.0
    with pytest.raises(OutOfBounds, match=r"\(A125\): vz: -12 is out of bounds \[-9, 9\] m/s"):  # ... refused
        W.to_dvl_sample(beyond, 0.0, "a125")


def test_altitude_outside_the_a50_range_with_a_valid_velocity_is_refused():
    with pytest.raises(OutOfBounds, match=r"altitude: 0.02 is out of bounds \[0.05, 50\] m"):
        W.to_dvl_sample(_report(altitude=0.02), 0.0)
    with pytest.raises(OutOfBounds, match="altitude: 80 is out of bounds"):
        W.to_dvl_sample(_report(altitude=80.0), 0.0, "a50")
    assert W.to_dvl_sample(_report(altitude=80.0), 0.0, "a125").altitude == 80.0


def test_lost_bottom_lock_is_an_invalid_sample_with_nan_velocity_stamped_at_its_ping():
    s = W.to_dvl_sample(_report(velocity_valid=False, altitude=-1.0, vx=0.0), 3.0)
    assert not s.valid and math.isnan(s.u) and math.isnan(s.altitude)
    assert s.t == pytest.approx(3.0 - 0.1)  # time_of_transmission - time_of_validity = 0.1 s


def test_a_latency_outside_0_to_1_s_is_refused():
    with pytest.raises(OutOfBounds, match=r"time_of_transmission - time_of_validity: -0.5 is out of bounds \[0, 1\] s"):
        W.to_dvl_sample(_report(time_of_transmission_us=500_000), 0.0)


@pytest.mark.parametrize("bad, what", [
    ('{"type": "velocity"}', "'covariance' missing"),
    ('[1, 2]', "a list, expected an object"),
    ('{"type": "velocity", "vx": "fast"', "not JSON"),
    ('{"type":"position_local","ts":1,"x":"far","y":0,"z":0,"std":1,"roll":0,"pitch":0,"yaw":0,"status":0}',
     "position_local x: 'far' is not a number"),
])
def test_malformed_json_lines_raise_decode_error_naming_the_problem(bad, what):
    with pytest.raises(DecodeError, match=what):
        W.decode_json(bad)


def test_json_values_decode_as_sent_and_the_conversion_refuses_what_no_dvl_sends(wl):
    obj = json.loads(_lines(wl / "json_examples.jsonl")[0])
    obj["transducers"][1]["id"] = 4  # nothing downstream uses the beams: kept as sent
    assert W.decode_json(json.dumps(obj)).transducers[1].id == 4
    nan_alt = W.decode_json(_lines(wl / "json_examples.jsonl")[0].replace("0.4949815273284912", "NaN"))
    assert math.isnan(nan_alt.altitude)
    with pytest.raises(OutOfBounds, match="altitude: nan is not a finite number"):
        W.to_dvl_sample(nan_alt, 0.0)


# ----------------------------------------------------------------------------- stream
def test_stream_mixed_json_and_serial_split_at_every_byte_with_garbage(wl):
    data = (wl / "json_examples.jsonl").read_bytes() + b"\x00\xffnoise\r\n" + (wl / "serial_examples.txt").read_bytes()
    whole = W.WaterlinkedStream().feed(data)
    assert [type(r).__name__ for r in whole][:2] == ["WlVelocity", "WlPosition"] and len(whole) == 13
    s = W.WaterlinkedStream()
    got = [r for i in range(len(data)) for r in s.feed(data[i:i + 1])]
    assert got == whole and s.errors == 1 and "neither" in s.last_error


def test_stream_refuses_an_oversize_line_then_resumes(wl):
    s = W.WaterlinkedStream()
    good = _lines(wl / "serial_examples.txt")[1].encode() + b"\n"
    out = s.feed(b"{" + b"9" * (W.MAX_LINE + 10))
    for _ in range(5):  # the same line goes on for 5 x 4 kB more: refused once
        out += s.feed(b"9" * (W.MAX_LINE + 1))
    out += s.feed(b"still the same line\n" + good)
    assert len(out) == 1 and out[0].id == 0
    assert s.errors == 1 and "without a line end" in s.last_error


# ----------------------------------------------------------------------------- drivers
class ScriptedDvl:
    """A TCP peer on loopback playing a DVL: it answers get_config with the documented
    response and sends the lines the test gives (the real DVL cannot run here)."""

    def __init__(self, config_line: bytes):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(1)
        self.port = self.sock.getsockname()[1]
        self.config_line = config_line
        self.conn: socket.socket | None = None
        self.commands: list[dict] = []
        self._t = threading.Thread(target=self._serve, daemon=True)
        self._t.start()

    def _serve(self):
        try:
            self.conn, _ = self.sock.accept()
        except OSError:
            return
        buf = b""
        while True:
            try:
                d = self.conn.recv(4096)
            except OSError:
                return
            if not d:
                return
            buf += d
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                cmd = json.loads(line)
                self.commands.append(cmd)
                if cmd["command"] == "get_config":
                    self.conn.sendall(self.config_line)
                else:
                    self.conn.sendall(W.encode_response(cmd["command"], False, "not allowed in this test"))

    def send(self, data: bytes):
        self.conn.sendall(data)

    def close(self):
        for s in (self.conn, self.sock):
            if s is not None:
                s.close()


def test_tcp_client_reads_config_and_reports_with_ping_time_and_counts_bad_lines(wl):
    lines = _lines(wl / "json_examples.jsonl")
    dvl = ScriptedDvl(lines[2].encode() + b"\n")
    clock = FakeClock(500.0)
    c = WaterlinkedDvlClient("127.0.0.1", dvl.port, clock=clock)
    try:
        assert wait_for(lambda: c.config is not None)
        assert dvl.commands[0] == {"command": "get_config"}
        assert c.config.mounting_rotation_offset_deg == 20.0 and c.config.speed_of_sound == 1475.0
        dvl.send(lines[0].encode() + b"\n" + b"{broken json\n" + lines[1].encode() + b"\n")
        assert wait_for(lambda: c.position is not None)
        (s,) = c.drain()
        assert s.valid and (s.u, s.v, s.w) == (-3.713480691658333e-05, 5.703703573090024e-05, 2.4990416932269e-05)
        assert s.t == pytest.approx(500.0 - 0.189319)  # stamped at the ping, not at arrival
        h = c.health_at(clock())
        assert h.connected and h.decode_errors == 1 and h.age_s == 0.0
        r = c.command("calibrate_gyro")
        assert not r.success and c.health_at(clock()).decode_errors == 2
        assert "not allowed in this test" in c.health_at(clock()).detail
    finally:
        c.close()
        dvl.close()


def test_tcp_client_drops_a_report_beyond_the_a50_and_reconnects_after_the_dvl_closes(wl):
    lines = _lines(wl / "json_examples.jsonl")
    dvl = ScriptedDvl(lines[2].encode() + b"\n")
    c = WaterlinkedDvlClient("127.0.0.1", dvl.port, backoff_s=0.05)
    try:
        assert wait_for(lambda: c.config is not None)
        obj = json.loads(lines[0])
        obj["vx"] = 5.0  # an A125 could, an A50 cannot
        dvl.send(json.dumps(obj).encode() + b"\n" + lines[0].encode() + b"\n")
        assert wait_for(lambda: c.reports >= 2)
        refusal, sample = c.drain()
        assert isinstance(refusal, DeviceRefusal) and refusal.device == "dvl" and sample.valid
        assert "vx: 5 is out of bounds [-3.75, 3.75] m/s" in refusal.text and c.refused == 1
        assert "refused: Water Linked velocity report (A50)" in c.health.detail
        dvl.conn.shutdown(socket.SHUT_RDWR)  # the DVL drops the connection: the client connects again
        assert wait_for(lambda: c.connects == 2)
    finally:
        c.close()
        dvl.close()


def test_tcp_client_refuses_an_oversize_line_and_garbage_then_reads_on(wl):
    lines = _lines(wl / "json_examples.jsonl")
    dvl = ScriptedDvl(lines[2].encode() + b"\n")
    c = WaterlinkedDvlClient("127.0.0.1", dvl.port)
    try:
        assert wait_for(lambda: c.config is not None)
        dvl.send(b"{" + b"7" * 20000)              # no line end for 20 kB
        dvl.send(b"\n\x00\xff\xfe binary noise\n")  # the rest of it, then a line of garbage
        dvl.send(lines[0].encode() + b"\n")
        assert wait_for(lambda: c.reports == 1)
        assert len(c.drain()) == 1 and c.health.decode_errors == 2
        assert c.health_at(0.0).connected
    finally:
        c.close()
        dvl.close()


def test_serial_dvl_over_a_pty_decodes_wrz_and_refuses_a_bad_checksum(tmp_path, wl):
    """The documented ``wrz`` example decodes, but its figures of merit are illustrative (fom
    1.855 m/s, a variance of 1e9, status bit 0): its velocity is refused, named; the same
    sentence with a good lock's fom and covariance gives its velocity."""
    dev = PtyDevice(tmp_path / "dvl")
    drv = WaterlinkedSerialDvl(str(tmp_path / "dvl"), model="a50")
    try:
        assert wait_for(lambda: drv.port.connected)
        good = (wl / "serial_examples.txt").read_bytes()
        bad = _lines(wl / "serial_examples.txt")[0].replace("0.120", "0.121").encode() + b"\r\n"
        example = W.decode_sentence(_lines(wl / "serial_examples.txt")[0])
        locked = W.encode_wrz(dataclasses.replace(example, fom=0.002, covariance=(1e-6, 0, 0, 0, 1e-6, 0, 0, 0, 1e-6),
                                                  status=0))
        data = bad + good + locked
        for k in range(0, len(data), 17):
            dev.write(data[k:k + 17])
        assert wait_for(lambda: drv.position is not None and drv.position.ts == 49057.269)
        assert wait_for(lambda: len(drv._samples) == 2)
        refusal, s = drv.drain()
        assert isinstance(refusal, DeviceRefusal) and refusal.device == "dvl"
        assert ("(A50, status 0x01: bit 0 high temperature, thermal shutdown soon): fom: 1.855 is out of bounds "
                "[0, 0.05] m/s") in refusal.text
        assert (s.u, s.v, s.w, s.altitude) == (0.120, -0.400, 2.000, 1.30)
        assert drv.health.decode_errors == 2      # the bad checksum, the refused example
    finally:
        drv.close()
        dev.close()
