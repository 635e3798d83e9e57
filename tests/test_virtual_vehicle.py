"""The virtual vehicle (``sonarservo vehicle``): every device on its real wire format."""
from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest

from core.drivers.mavlink import mavlink, mavlink2_connection
from core.hwlink import HardwareLink
from core.linkfile import load_linkfile
from core.protocols.dsp3000 import Dsp3000Stream
from sim.virtual import Dsp3000Device, PtyDevice, VirtualVehicle, main

from helpers import wait_for


@pytest.fixture
def veh(tmp_path):
    v = VirtualVehicle("paper-calm", tmp_path / "dev", gcs_port=None)
    v.start()
    yield v
    v.close()


def test_cli_writes_a_valid_link_file_on_loopback_and_exits_after_duration(tmp_path, capsys):
    from sonarservo.cli import main as cli_main
    link = tmp_path / "link.toml"
    t0 = time.monotonic()
    assert cli_main(["vehicle", "--link-out", str(link), "--run-dir", str(tmp_path / "dev"),
                     "--duration", "0.5", "--seed", "3", "--sonar-port", "0", "--sonar-status-port", "0"]) == 0
    out = capsys.readouterr().out
    assert "scenario paper-calm" in out and "Oculus at tcp 127.0.0.1:" in out and "status to" not in out
    lf = load_linkfile(link)
    assert lf.sonar.host == "127.0.0.1" and lf.autopilot.url.startswith("udpin:127.0.0.1:")
    assert {lf.dvl.port, lf.gyro.port, lf.depth.port} == {str(tmp_path / "dev" / d) for d in ("dvl", "gyro", "depth")}
    assert lf.sonar.latency_s == pytest.approx(0.2) and lf.sonar.rate == 2.0
    assert not (tmp_path / "dev" / "dvl").exists()  # ptys unplugged at exit
    assert time.monotonic() - t0 < 60


def test_cli_rejects_unknown_scenario_and_bad_key_file(tmp_path, capsys):
    assert main(["no-such-scenario", "--link-out", str(tmp_path / "l.toml")]) == 2
    err = capsys.readouterr().err
    assert "sonarservo vehicle:" in err and "no-such-scenario" in err
    key = tmp_path / "k.bin"
    key.write_bytes(b"short")
    assert main(["--link-out", str(tmp_path / "l.toml"), "--signing-key", str(key)]) == 2
    assert "expected 32 bytes, found 5" in capsys.readouterr().err
    assert not (tmp_path / "l.toml").exists()


def test_every_device_delivers_through_hardware_link_at_its_rate(veh):
    hw = HardwareLink(veh.write_linkfile(veh.run_dir / "link.toml"))
    try:
        assert wait_for(lambda: all(not h.stale for h in hw.health().values()), 10.0), hw.health()
        rates = {"dvl": 5.0, "gyro": 100.0, "depth": 10.0, "sonar": 2.0, "attitude": 10.0, "thrusters": 1.0}

        def at_rate(h):  # rates measured on the arrival stamps, over each tracker's window
            return all(h[name].rate_hz == pytest.approx(hz, rel=0.15) for name, hz in rates.items())
        assert wait_for(lambda: at_rate(hw.health()), 10.0), hw.health()
        # no corrupt frame on any wire. The Keller's decode errors count its replies later than
        # reply_timeout_s too (0.2 s: "no reply to 0x49 ...", a real-time pty under a CPU-heavy
        # neighbour), which its driver counts apart (``timeouts``, each before its decode
        # error): read after the snapshot, they bound what of its errors can be timeouts, and
        # anything beyond them is a corrupt frame.
        h = hw.health()
        timeouts = hw.devices["depth"].timeouts
        for name in rates:
            assert h[name].connected, (name, h[name])
            if name == "depth":
                assert h[name].decode_errors <= timeouts, (h[name], timeouts)
            else:
                assert h[name].decode_errors == 0, (name, h[name])
        s = hw.poll()
        assert len({type(x).__name__ for x in s}) == 6  # DVL, gyro, depth, sonar, attitude, heartbeat
        assert all(a.t <= b.t for a, b in zip(s, s[1:]))  # merged in time order
        depth = [x for x in s if type(x).__name__ == "DepthSample"]
        # Keller F73 P1 -> depth: the scenario starts at 0.2 m
        assert depth[-1].z == pytest.approx(veh.simulator.eta[2], abs=0.01)
        assert not hw.armed
    finally:
        hw.close()


def test_armed_thrust_reaches_the_simulator_and_pilot_timeout_zeroes_it(veh):
    gcs = mavlink2_connection(f"udpin:127.0.0.1:{veh.mav_port}", source_system=255, source_component=190)
    try:
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
        assert hb is not None and hb.get_srcSystem() == 1
        assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
        gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=2)
        assert ack is not None and ack.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        for _ in range(5):
            gcs.mav.manual_control_send(1, 500, 0, 500, -250, 0)  # half surge, quarter yaw to port
            time.sleep(0.1)
        assert wait_for(lambda: veh.simulator.armed, 1.0)
        # JS_GAIN_DEFAULT 1.0 (the virtual vehicle's, set for the core): half stick is half of
        # X_full 40 N, a quarter of N_full 8 N m
        np.testing.assert_allclose(veh.simulator.tau_command, [20.0, 0.0, 0.0, -2.0], atol=1e-9)
        assert wait_for(lambda: not veh.mav.armed, 4.0)  # FS_PILOT_TIMEOUT 3 s
        t_disarm = next(t for t, e in veh.mav.events if "pilot input" in e)
        assert 2.9 <= t_disarm - veh.mav.last_manual_t <= 3.4  # on the vehicle's own stamps
        assert wait_for(lambda: not veh.simulator.armed, 0.5)
        assert wait_for(lambda: not np.any(veh.simulator.tau_command), 0.5)
        np.testing.assert_array_equal(veh.simulator.tau_command, np.zeros(4))
    finally:
        gcs.close()


def test_dvl_unplugged_mid_run_reconnects_and_resumes(veh):
    hw = HardwareLink(veh.write_linkfile(veh.run_dir / "link.toml"))
    try:
        assert wait_for(lambda: not hw.health()["dvl"].stale, 5.0)
        veh.dvl_dev.unplug()
        assert wait_for(lambda: not hw.health()["dvl"].connected, 1.0)
        assert wait_for(lambda: hw.health()["dvl"].stale, 3.0)  # stale_s 1 s
        h = hw.health()["dvl"]
        assert h.stale and not h.connected and h.age_s >= 1.0
        assert not hw.health()["gyro"].stale  # the other devices carry on
        veh.dvl_dev.replug()
        assert wait_for(lambda: hw.health()["dvl"].connected and not hw.health()["dvl"].stale, 5.0)
        hw.poll()
        got = []
        assert wait_for(lambda: got.extend(s for s in hw.poll() if type(s).__name__ == "DvlSample")
                        or len(got) >= 5, 3.0)
        assert (len(got) - 1) / (got[-1].t - got[0].t) >= 4.0  # resumed at its 5 Hz, on arrival stamps
    finally:
        hw.close()


def test_dsp3000_device_honours_rate_angle_and_zero_commands(tmp_path):
    dev = PtyDevice(tmp_path / "g")
    gyro = Dsp3000Device(dev, rate_hz=100.0)
    import serial
    host = serial.Serial(str(tmp_path / "g"), 38400, timeout=0.2)
    stream = Dsp3000Stream()
    try:
        r = math.radians(10.0)  # 10 deg/s
        def run(seconds):
            n0 = gyro.records
            n = int(round(seconds / 0.01))
            for _ in range(n):
                gyro.feed(r, 0.01, gyro_t[0])
                gyro_t[0] += 0.01
            vals, raw = [], bytearray()
            # every record the device wrote has reached the host (the first one syncs the stream)
            assert wait_for(lambda: raw.extend(host.read(host.in_waiting)) or len(raw) >= 21 * (gyro.records - n0))
            vals.extend(x.value for x in stream.feed(bytes(raw)))
            return vals

        def command(cmd: bytes, mode: str):
            host.write(cmd)
            assert wait_for(lambda: gyro.feed(r, 0.0, gyro_t[0] - 1.0) or gyro.mode == mode, 2.0)
        gyro_t = [0.0]
        vals = run(0.5)
        assert gyro.mode == "R" and vals[-1] == pytest.approx(10.0, abs=1e-6)
        command(b"AAA", "A")
        vals = run(0.5)
        assert gyro.mode == "A" and vals[-1] == pytest.approx(0.1, abs=1e-6)  # deg per 10 ms
        command(b"ZZZPPP", "P")
        vals = run(1.0)
        assert gyro.mode == "P" and vals[-1] == pytest.approx(10.0, abs=0.2)  # 1 s at 10 deg/s since Z
    finally:
        host.close()
        dev.close()


def test_pd6_dvl_served_and_decoded_through_the_link_file(tmp_path):
    v = VirtualVehicle("paper-calm", tmp_path / "dev", dvl_format="pd6", gcs_port=None)
    v.start()
    hw = HardwareLink(v.write_linkfile(tmp_path / "link.toml"))
    try:
        assert hw.linkfile.dvl.format == "pd6"
        got = []
        assert wait_for(lambda: got.extend(x for x in hw.poll() if type(x).__name__ == "DvlSample")
                        or len(got) >= 5, 6.0)
        assert all(s.valid for s in got) and hw.health()["dvl"].decode_errors == 0
        # at rest at the start, altitude = floor 4 m - depth 0.2 m (PD6 :BD range, 0.01 m)
        assert got[-1].altitude == pytest.approx(3.8, abs=0.05)
    finally:
        hw.close()
        v.close()


def test_gyro_unplugged_while_servoing_failsafes_keeping_clear_on_the_sonar_then_disarm_zeroes_the_wire(veh):
    # the navigation FAILSAFE keeps clear of the wall on the sonar while its fixes arrive (a
    # vehicle with zero thrust in a current drifts onto the wall it still sees: session 15's
    # review, finding 3; zero thrust once the sonar is gone too: tests/test_nav_failsafe.py);
    # the operator's disarm then puts neutral on the wire
    import threading

    from core.clock import run_realtime
    from core.engine import FAILSAFE, Engine
    hw = HardwareLink(veh.write_linkfile(veh.run_dir / "link.toml"))
    stop = threading.Event()
    try:
        assert wait_for(lambda: all(not h.stale for h in hw.health().values()), 10.0)
        eng = Engine(hw, veh.engine_config)
        eng.tick()
        assert eng.command({"op": "arm"})["ok"]
        th = threading.Thread(target=run_realtime, args=(eng, hw), kwargs={"stop": stop}, daemon=True)
        th.start()
        assert wait_for(lambda: np.any(np.abs(veh.simulator.tau_command) > 0.5), 5.0)  # thrusting
        veh.gyro_dev.unplug()
        assert wait_for(lambda: eng.mode == FAILSAFE, 3.0), eng.mode_reason
        assert "gyro" in eng.mode_reason
        t_gyro = hw.devices["gyro"].health.last_t  # its last sample, on the engine's clock
        t_failsafe = next(a["t"] for a in eng.alerts if a["text"].startswith("FAILSAFE"))
        assert t_failsafe - t_gyro < 1.6  # nav_stale_timeout_s 1 s + a tick
        assert "keeping clear of the wall on the sonar" in eng.mode_reason, eng.mode_reason
        assert eng.armed
        assert eng.command({"op": "disarm"})["ok"]
        assert wait_for(lambda: veh.mav.manual == (0, 0, 500, 0), 1.0)  # neutral on the wire
        assert wait_for(lambda: not np.any(veh.simulator.tau_command), 1.0)
    finally:
        stop.set()
        hw.close()


# ------------------------------------------------------------------ the devices as the real tools see them
def _fire_and_collect(port, n, **fire):
    import socket as so

    from core.protocols.oculus import OculusStream, encode_simple_fire
    c = so.create_connection(("127.0.0.1", port))
    c.settimeout(5.0)
    s, got = OculusStream(), []
    try:
        c.sendall(encode_simple_fire(**fire))
        while len(got) < n:
            got += s.feed(c.recv(1 << 16))
    finally:
        c.close()
    return got


def test_oculus_pings_at_the_rate_it_is_fired_at_not_the_scenarios(veh):
    pings = _fire_and_collect(veh.sonar.port, 9, master_mode=2, ping_rate=0, range_m=6.0)  # 10 Hz
    t_ms = np.array([p.ping_start_time for p in pings])  # capture times on the simulation's clock
    # the capture already due at the scenario's 2 Hz comes first, then every 100 ms
    assert np.all(np.diff(t_ms[2:]) == 100.0), t_ms  # 10 Hz, where the scenario's sonar runs at 2 Hz
    assert all(p.n_ranges == 300 for p in pings)  # 6 m at the scenario's 2 cm bins


def test_every_sensor_reports_the_same_water_temperature(tmp_path):
    """Keller T/TOB1, the DVL's PD0 temperature, SCALED_PRESSURE2 and the Oculus ping and status
    all report sim.virtual.vehicle.WATER_TEMPERATURE_C (they disagreed: 15 / 15 / 20 C)."""
    import socket as so

    from core.drivers.depth import KellerDepthDriver
    from core.protocols.oculus import decode_status
    from core.protocols.pd0 import Pd0Stream
    from sim.virtual.vehicle import WATER_TEMPERATURE_C
    u = so.socket(so.AF_INET, so.SOCK_DGRAM)
    u.bind(("127.0.0.1", 0))
    u.settimeout(5.0)
    veh = VirtualVehicle("paper-calm", tmp_path / "dev", gcs_port=None, sonar_status_port=u.getsockname()[1]).start()
    gcs = mavlink2_connection(f"udpin:127.0.0.1:{veh.mav_port}", source_system=255, source_component=190)
    depth = KellerDepthDriver(str(tmp_path / "dev" / "depth"), poll_hz=20.0, tob1_every=2)
    fd = os.open(tmp_path / "dev" / "dvl", os.O_RDONLY | os.O_NOCTTY)
    try:
        sp2 = gcs.recv_match(type="SCALED_PRESSURE2", blocking=True, timeout=5)
        assert sp2 is not None and sp2.temperature == round(WATER_TEMPERATURE_C * 100)  # cdegC
        s, ens = Pd0Stream(), []
        while not ens:
            ens = s.feed(os.read(fd, 4096))
        assert ens[0].variable.temperature == WATER_TEMPERATURE_C
        assert wait_for(lambda: depth.temperature_c is not None and math.isfinite(depth.temperature_c), 5.0)
        assert depth.temperature_c == pytest.approx(WATER_TEMPERATURE_C)
        assert _fire_and_collect(veh.sonar.port, 1, ping_rate=4, range_m=4.0)[0].temperature == WATER_TEMPERATURE_C
        assert decode_status(u.recv(4096)).temperatures == (WATER_TEMPERATURE_C,) * 8
        assert WATER_TEMPERATURE_C == 15.0
    finally:
        os.close(fd)
        depth.close()
        gcs.close()
        veh.close()
        u.close()


def test_the_kellers_temperature_sets_the_oculus_sound_speed_through_mackenzie(veh):
    """``[mount] temperature_from = "depth"``: the Keller's TOB1 (the virtual water's 15 C)
    through Mackenzie's equation is told to the Oculus in its fire message, and its pings are
    converted at it (range resolution x c / 1500) and say so."""
    from core.messages import SonarFrame
    from core.mount import mackenzie_sound_speed
    from sim.virtual.vehicle import WATER_TEMPERATURE_C
    p = veh.write_linkfile(veh.run_dir / "link.toml")
    p.write_text(p.read_text() + '\n[mount]\ntemperature_from = "depth"\nsalinity_psu = 0.0\n')
    hw = HardwareLink(p)
    c = mackenzie_sound_speed(WATER_TEMPERATURE_C, 0.0, 1.0)
    frames: list = []

    def told() -> bool:
        frames.extend(s for s in hw.poll() if isinstance(s, SonarFrame))
        return bool(frames) and frames[-1].sound_speed == pytest.approx(c, abs=0.01)
    try:
        assert wait_for(told, 10.0), (hw.sound_speed_told, [f.sound_speed for f in frames[-3:]])
        assert hw.sound_speed_told == pytest.approx(c)
        rendered = veh.simulator.sonar.config.bin_m       # the simulated head's, at 1500 m/s
        assert frames[-1].bin_m == pytest.approx(rendered * c / 1500.0, rel=1e-6)
    finally:
        hw.close()
