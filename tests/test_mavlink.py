"""MAVLink 2 round trips between the controller driver and the virtual ArduSub vehicle.

Real pymavlink on both ends over UDP loopback (docs/PROTOCOLS.md §5).
"""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from core.drivers import LinkError
from core.drivers.mavlink import (ManualScaling, MavlinkAutopilot, load_signing_key, mavlink,
                                  mavlink2_connection)
from sim.virtual import MavlinkVehicle

from helpers import FakeClock, free_udp_port, wait_for


@pytest.fixture
def pair(request):
    key = getattr(request, "param", None)
    port = free_udp_port()
    ap = MavlinkAutopilot(f"udpin:127.0.0.1:{port}", signing_key=key, ack_timeout_s=1.0)
    veh = MavlinkVehicle(f"udpout:127.0.0.1:{port}", signing_key=key)
    assert wait_for(lambda: ap.vehicle_seen), "no vehicle heartbeat within 3 s"
    yield ap, veh
    ap.close()
    veh.close()


@pytest.fixture
def clocked_pair():
    """Controller and vehicle on one hand-moved clock: nothing is sent on a cadence, stamped
    or timed out until the test moves it."""
    clock = FakeClock()
    port = free_udp_port()
    ap = MavlinkAutopilot(f"udpin:127.0.0.1:{port}", ack_timeout_s=1.0, clock=clock)
    veh = MavlinkVehicle(f"udpout:127.0.0.1:{port}", clock=clock)
    assert wait_for(lambda: ap.vehicle_seen), "no vehicle heartbeat within 3 s"
    clock.advance(1.0)  # the controller's next heartbeat, now that it knows where to send it
    assert wait_for(lambda: veh.gcs_seen), "no GCS heartbeat at the vehicle within 3 s"
    yield ap, veh, clock
    ap.close()
    veh.close()


def judged_at(veh: MavlinkVehicle, clock: FakeClock, t: float) -> None:
    """Move the clock to ``t`` and wait until the vehicle has judged its failsafes there and
    sent what was due by then (a heartbeat due before ``t`` is on its way, not sent after a
    test drained the socket: an armed one once arrived as 'the next' after the disarm)."""
    clock.set(t)
    assert wait_for(lambda: veh.checked_t >= t and veh.sent_t >= t, 2.0), f"vehicle loop did not run at {t}"


FRESH_PROCESS = """
import os, socket, sys
from pymavlink import mavutil
before = dict(os.environ)
import core.drivers.mavlink as M, core.hwlink, sim.virtual
assert dict(os.environ) == before, sorted(set(os.environ) ^ set(before))
rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
rx.bind(("127.0.0.1", 0))
rx.settimeout(3.0)
conn = M.mavlink2_connection(f"udpout:127.0.0.1:{rx.getsockname()[1]}", source_system=255)
conn.mav.heartbeat_send(M.mavlink.MAV_TYPE_GCS, M.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
print(rx.recv(300)[0], conn.WIRE_PROTOCOL_VERSION)
"""


def test_import_changes_no_environment_and_connections_speak_mavlink2():
    """In a fresh process: importing the driver and the virtual vehicle sets no variable
    (pymavlink's own import aside), and a connection opened afterwards frames MAVLink 2."""
    out = subprocess.run([sys.executable, "-c", FRESH_PROCESS], cwd=Path(__file__).parents[1],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == [str(mavlink.PROTOCOL_MARKER_V2), "2.0"]  # 0xFD, not 0xFE


def test_manual_scaling_maps_full_scale_to_1000_and_heave_down_below_500():
    s = ManualScaling(X_full=40, Y_full=20, Z_full=40, N_full=8)
    assert s.to_manual(np.array([20.0, -10.0, 10.0, 4.0])) == (500, -500, 375, 500)
    assert s.to_manual(np.zeros(4)) == (0, 0, 500, 0)
    # saturates at the stick limits; z = 0 is full descent (body Z positive down)
    assert s.to_manual(np.array([400.0, -400.0, 400.0, -80.0])) == (1000, -1000, 0, -1000)
    assert s.to_manual(np.array([0.0, 0.0, -40.0, 0.0]))[2] == 1000
    np.testing.assert_allclose(s.to_tau(*s.to_manual(np.array([12.0, 3.0, -6.0, 1.2]))),
                               [12.0, 3.0, -6.0, 1.2], atol=0.05)


def test_manual_scaling_rejects_bad_full_scale_and_bad_tau():
    with pytest.raises(ValueError, match="Z_full"):
        ManualScaling(Z_full=0.0)
    with pytest.raises(ValueError, match="4 finite numbers"):
        ManualScaling().to_manual(np.array([1.0, np.nan, 0.0, 0.0]))


def test_arm_with_ack_then_heartbeat_reports_armed(pair):
    ap, veh = pair
    assert not ap.armed
    ap.arm()
    assert veh.armed
    assert wait_for(lambda: any(getattr(s, "armed", False) for s in ap.drain()), 2.0)
    assert ap.armed
    ap.disarm()
    assert not veh.armed
    assert wait_for(lambda: not ap.armed, 2.0)


def test_manual_control_values_mapped_and_streamed_at_10hz(pair):
    ap, veh = pair
    ap.arm()
    # the vehicle's JS_GAIN_DEFAULT is 0.5 (ArduSub's): half of X_full 40 N at full stick, so
    # 10 N is half stick
    ap.send_tau(np.array([10.0, -5.0, 5.0, 2.0]))
    assert wait_for(lambda: veh.manual == (500, -500, 375, 500), 1.0)
    np.testing.assert_allclose(veh.tau(), [10.0, -5.0, 5.0, 2.0])
    # repeated at 10 Hz (neutral once the command is older than 1 s): 15 intervals, timed on
    # the vehicle's arrival stamps; the loop's silence limit (1 s: then MANUAL_CONTROL stops)
    # raised so that the repeat runs on its own
    ap.loop_timeout_s = 5.0
    n0 = veh.manual_count
    assert wait_for(lambda: veh.manual_count >= n0 + 16, 4.0)
    stamps = list(veh.manual_t)[-16:]
    rate = 15 / (stamps[-1] - stamps[0])
    assert 9.5 <= rate <= 11.5, rate


def test_disarmed_sends_neutral_whatever_tau(pair):
    ap, veh = pair
    ap.send_tau(np.array([40.0, 20.0, 40.0, 8.0]))
    assert wait_for(lambda: veh.manual_count >= 3, 1.0)
    assert veh.manual == (0, 0, 500, 0)
    assert ap.last_manual == (0, 0, 500, 0)
    np.testing.assert_array_equal(veh.tau(), np.zeros(4))


def test_arm_timeout_gives_clear_error_when_no_vehicle():
    ap = MavlinkAutopilot(f"udpin:127.0.0.1:{free_udp_port()}", ack_timeout_s=0.3)
    try:
        with pytest.raises(LinkError, match=r"no COMMAND_ACK for arm .*sysid 1 within 0.3 s"):
            ap.arm()
        assert not ap.armed
        h = ap.health()["thrusters"]
        assert not h.connected and h.stale and h.age_s == float("inf")
    finally:
        ap.close()


def test_manual_control_from_wrong_sysid_is_dropped():
    port = free_udp_port()
    gcs = mavlink2_connection(f"udpin:127.0.0.1:{port}", source_system=200, source_component=190)
    veh = MavlinkVehicle(f"udpout:127.0.0.1:{port}")
    try:
        assert gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=3) is not None
        gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=2)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED and veh.armed  # arming is not filtered
        for _ in range(5):
            gcs.mav.manual_control_send(1, 800, 0, 500, 0, 0)
            time.sleep(0.02)
        assert wait_for(lambda: veh.manual_rejected >= 5, 1.0)
        np.testing.assert_array_equal(veh.tau(), np.zeros(4))  # armed but never moves
    finally:
        gcs.close()
        veh.close()


KEY = bytes(range(1, 33))


@pytest.mark.parametrize("pair", [KEY], indirect=True)
def test_signed_link_arms_and_commands(pair):
    ap, veh = pair
    ap.arm()
    ap.send_tau(np.array([5.0, 0.0, 0.0, 0.0]))
    assert wait_for(lambda: veh.manual[0] == 250, 1.0)
    # both ends checked signatures: the vehicle's pymavlink, and the driver's own count
    assert veh.conn.mav.signing.goodsig_count > 0 and ap.good_signatures > 0


def test_unsigned_controller_rejected_by_signed_vehicle():
    port = free_udp_port()
    ap = MavlinkAutopilot(f"udpin:127.0.0.1:{port}", ack_timeout_s=0.5)  # no key
    veh = MavlinkVehicle(f"udpout:127.0.0.1:{port}", signing_key=KEY)
    try:
        assert wait_for(lambda: ap.vehicle_seen), "unsigned end still reads signed frames"
        with pytest.raises(LinkError, match="no COMMAND_ACK for arm"):
            ap.arm()
        assert not veh.armed and veh.manual_count == 0
    finally:
        ap.close()
        veh.close()


def test_signed_controller_ignores_unsigned_vehicle():
    port = free_udp_port()
    ap = MavlinkAutopilot(f"udpin:127.0.0.1:{port}", signing_key=KEY)
    veh = MavlinkVehicle(f"udpout:127.0.0.1:{port}")
    try:  # the vehicle's unsigned frames arrive and are rejected, every one
        assert wait_for(lambda: ap.health()["thrusters"].decode_errors >= 2, 3.0)
        assert not ap.vehicle_seen
    finally:
        ap.close()
        veh.close()


def test_signing_key_file_must_be_32_bytes(tmp_path):
    p = tmp_path / "key.bin"
    p.write_bytes(b"x" * 31)
    with pytest.raises(ValueError, match=r"key.bin: expected 32 bytes, found 31"):
        load_signing_key(p)
    p.write_bytes(KEY)
    assert load_signing_key(p) == KEY


def test_vehicle_failsafe_defaults_are_ardusubs():
    port = free_udp_port()
    veh = MavlinkVehicle(f"udpout:127.0.0.1:{port}")
    try:
        assert veh.pilot_timeout_s == 3.0 and veh.gcs_timeout_s == 5.0  # FS_PILOT_TIMEOUT, FS_GCS_TIMEOUT
        assert veh.params["FS_PILOT_INPUT"] == 2.0 and veh.params["FS_GCS_ENABLE"] == 2.0  # 2 = disarm
    finally:
        veh.close()


def test_pilot_input_timeout_disarms():
    """GCS keeps its heartbeat but stops MANUAL_CONTROL: neutral then disarm at the timeout
    (1.2 s here to keep the test short; the 3 s default runs in test_virtual_vehicle), judged
    on the vehicle's clock, moved by hand."""
    clock = FakeClock()
    port = free_udp_port()
    gcs = mavlink2_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    veh = MavlinkVehicle(f"udpout:127.0.0.1:{port}", pilot_timeout_s=1.2, clock=clock)
    armed_flag = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    try:
        assert gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=3) is not None
        gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=2) is not None
        gcs.mav.manual_control_send(1, 600, 0, 500, 0, 0)
        assert wait_for(lambda: veh.manual[0] == 600, 1.0)
        t_last = veh.last_manual_t  # the last MANUAL_CONTROL, on the vehicle's clock
        judged_at(veh, clock, t_last + 1.15)  # heartbeat due at +1 s goes out, still armed
        assert veh.armed and veh.failsafe == ""
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=1.5)
        assert hb is not None and hb.base_mode & armed_flag
        while gcs.recv_match(type="HEARTBEAT", blocking=False) is not None:
            pass  # the armed ones sent so far
        judged_at(veh, clock, t_last + 1.25)
        assert not veh.armed
        t_disarm = next(t for t, e in veh.events if "pilot input" in e)
        assert 1.15 <= t_disarm - t_last <= 1.45 and t_disarm == t_last + 1.25
        assert veh.failsafe == "pilot input" and veh.manual == (0, 0, 500, 0)
        np.testing.assert_array_equal(veh.tau(), np.zeros(4))
        judged_at(veh, clock, t_last + 2.15)  # the next heartbeat (1 s on) says disarmed
        hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=1.5)
        assert hb is not None and not hb.base_mode & armed_flag
    finally:
        gcs.close()
        veh.close()


def test_heartbeat_alone_keeps_the_vehicle_armed_as_on_ardusub(clocked_pair):
    """ArduSub counts MANUAL_CONTROL from its GCS as GCS traffic: with the heartbeat stopped
    but MANUAL_CONTROL flowing, FS_GCS_TIMEOUT (1.5 s here) does not fire."""
    ap, veh, clock = clocked_pair
    veh.gcs_timeout_s = 1.5
    ap.arm()
    ap.send_tau(np.array([5.0, 0, 0, 0]))
    assert wait_for(lambda: veh.manual[0] > 0, 1.5)
    ap.heartbeat_period = 1e9  # stop only the heartbeat
    t_last = veh.last_gcs_hb_t
    for k in range(1, 61):  # 3 s of commands, 50 ms apart
        n = veh.manual_count
        ap.send_tau(np.array([5.0, 0, 0, 0]))
        assert wait_for(lambda: veh.manual_count > n, 1.0)
        judged_at(veh, clock, t_last + 0.05 * k)
        assert veh.armed, f"disarmed {0.05 * k:.2f} s after the last heartbeat"
    assert veh.failsafe == ""


def test_hung_control_loop_stops_heartbeat_and_vehicle_gcs_failsafe_disarms(clocked_pair):
    """The core's loop stops calling send_tau: after loop_timeout_s (1 s) the driver sends
    neutral (3 frames) and then no HEARTBEAT and no MANUAL_CONTROL, so the vehicle's GCS
    failsafe (FS_GCS_TIMEOUT 1.5 s here) disarms it; all judged on one hand-moved clock."""
    ap, veh, clock = clocked_pair
    veh.gcs_timeout_s = 1.5
    ap.arm()
    ap.send_tau(np.array([5.0, 0, 0, 0]))
    assert wait_for(lambda: veh.manual[0] > 0, 1.5)
    t_cmd = clock()  # the loop's last command
    t = t_cmd
    while t < t_cmd + 0.85:  # the loop is late but alive: the commands go on
        n = veh.manual_count
        t = clock.advance(0.1)
        assert wait_for(lambda: veh.manual_count > n, 1.0)  # the repeat for this period, at the vehicle
    assert ap.loop_alive() and veh.manual[0] > 0
    assert veh.armed
    n_alive = veh.manual_count  # every frame sent so far has arrived (one per period, each waited for)
    clock.set(t_cmd + 1.05)  # past loop_timeout_s: neutral, then silence
    assert wait_for(lambda: veh.manual == (0, 0, 500, 0), 1.0)
    assert not ap.loop_alive()
    for _ in range(10):
        n = veh.manual_count
        clock.advance(0.1)
        assert wait_for(lambda: veh.manual_count > n or veh.manual_count - n_alive >= 3, 1.0)
    n_manual, n_hb = veh.manual_count, ap.heartbeats_sent
    assert n_manual - n_alive == 3 and veh.manual == (0, 0, 500, 0)  # three neutral frames, then none
    t_quiet = max(veh.last_gcs_hb_t, veh.last_manual_t)
    t = clock()
    while veh.armed and t < t_quiet + 4.0:
        t = clock.advance(0.05)
        judged_at(veh, clock, t)
        assert veh.armed == (t - t_quiet <= 1.5), (t - t_quiet, veh.armed)
    assert not veh.armed and veh.failsafe == "gcs heartbeat"
    assert veh.manual_count == n_manual and ap.heartbeats_sent == n_hb  # silent since
    t_disarm = next(t for t, e in veh.events if "GCS heartbeat" in e)
    assert 1.5 < t_disarm - t_quiet <= 1.55
    assert "control loop silent" in ap.health()["thrusters"].detail
    ap.send_tau(np.zeros(4))  # the loop comes back: heartbeat again
    clock.advance(1.0)
    assert wait_for(lambda: ap.heartbeats_sent > n_hb, 1.0)


def test_vehicle_lost_while_armed_reads_disarmed_and_sends_neutral(clocked_pair):
    ap, veh, clock = clocked_pair
    ap.hb.stale_s = 1.0  # heartbeat_timeout_s (3 s default) shortened for the test
    ap.arm()
    assert wait_for(lambda: any(getattr(s, "armed", False) for s in ap.drain()), 2.0)  # its last heartbeat
    ap.send_tau(np.array([10.0, 0.0, 0.0, 0.0]))
    assert ap.last_manual == (500, 0, 500, 0)
    veh.close()  # the autopilot goes silent (tether cut, reboot)
    t_hb = ap.hb.last_t
    clock.set(t_hb + 0.9)
    assert ap.armed
    ap.send_tau(np.array([10.0, 0.0, 0.0, 0.0]))
    assert ap.last_manual == (500, 0, 500, 0)
    clock.set(t_hb + 1.4)
    assert not ap.armed and ap.hb.last_t == t_hb
    ap.send_tau(np.array([10.0, 0.0, 0.0, 0.0]))
    assert ap.last_manual == (0, 0, 500, 0)
    h = ap.health()["thrusters"]
    assert h.stale and not h.connected and h.age_s == pytest.approx(1.4)


def test_signed_link_through_link_file_and_virtual_vehicle(tmp_path):
    from core.hwlink import HardwareLink
    from sim.virtual import VirtualVehicle
    key = tmp_path / "mav.key"
    key.write_bytes(KEY)
    veh = VirtualVehicle("paper-calm", tmp_path / "dev", signing_key=KEY, signing_key_file=str(key),
                         gcs_port=None)
    veh.start()
    hw = HardwareLink(veh.write_linkfile(tmp_path / "link.toml"))
    try:
        assert hw.linkfile.autopilot.signing_key_file == str(key.resolve())
        assert wait_for(lambda: hw.autopilot.vehicle_seen, 3.0)
        hw.arm()
        assert hw.armed and veh.mav.armed
        hw.send_tau(np.array([0.0, 5.0, 0.0, 0.0]))  # Y_full 20 N at JS_GAIN_DEFAULT 1.0: a quarter
        assert wait_for(lambda: veh.mav.manual[1] == 250, 1.0)
        assert veh.mav.conn.mav.signing.goodsig_count > 0
        hw.disarm()
        assert not veh.mav.armed
    finally:
        hw.close()
        veh.close()


def test_failsafe_and_gain_parameters_read_at_connect_and_shown(pair):
    ap, veh = pair
    # seven parameters, the GCS id under the 4.5 name (the vehicle has no MAV_GCS_SYSID)
    assert wait_for(lambda: len(ap.params) == 7, 3.0), ap.params
    assert ap.params["FS_PILOT_TIMEOUT"] == 3.0 and ap.params["FS_GCS_TIMEOUT"] == 5.0
    assert ap.params["FS_GCS_ENABLE"] == 2.0 and ap.params["SYSID_MYGCS"] == 255.0
    assert "MAV_GCS_SYSID" not in ap.params and ap.gcs_sysid_param() == ("SYSID_MYGCS", 255.0)
    assert ap.gain == 0.5 and ap.effective_scaling == ManualScaling(20.0, 10.0, 20.0, 4.0)
    d = ap.health()["thrusters"].detail
    assert d.startswith("disarmed MANUAL; ") and "FS_PILOT_TIMEOUT 3 s" in d and "JS_GAIN_DEFAULT 0.5" in d


def test_hardware_link_sets_manual_mode_before_arming(tmp_path):
    from core.hwlink import HardwareLink
    from core.linkfile import parse_linkfile
    port = free_udp_port()
    veh = MavlinkVehicle(f"udpout:127.0.0.1:{port}", initial_mode=mavlink.SUB_MODE_STABILIZE)
    hw = HardwareLink(parse_linkfile(f'[autopilot]\nurl = "udpin:127.0.0.1:{port}"\n'))
    try:
        assert wait_for(lambda: hw.autopilot.mode == "STABILIZE", 3.0)
        hw.arm()
        assert veh.custom_mode == mavlink.SUB_MODE_MANUAL and veh.armed
        assert [e for _, e in veh.events] == ["mode MANUAL", "armed"]
        assert wait_for(lambda: "armed MANUAL" in hw.health()["thrusters"].detail, 2.0)
        with pytest.raises(ValueError, match="unknown ArduSub mode 'FLY'"):
            hw.autopilot.set_mode("FLY")
    finally:
        hw.close()
        veh.close()


def test_attitude_and_scaled_pressure2_become_samples(pair):
    from core.messages import AttitudeSample, DepthSample
    ap, veh = pair
    ap.drain()
    t0 = time.monotonic()
    veh.publish(0.05, -0.1, 1.2, 0.0, 0.0, 0.3, depth_m=0.75)
    got = []

    def published(s) -> bool:  # the vehicle also streams its own periodic ATTITUDE: skip those
        if isinstance(s, AttitudeSample):  # f32 on the wire
            return (s.phi, s.theta, s.psi) == pytest.approx((0.05, -0.1, 1.2), abs=1e-6)
        # press_abs hPa (f32) -> depth with the same rho and p_atm: ~1 mm
        return isinstance(s, DepthSample) and s.z == pytest.approx(0.75, abs=2e-3)
    assert wait_for(lambda: got.extend(ap.drain()) or (
        any(published(s) for s in got if isinstance(s, AttitudeSample))
        and any(published(s) for s in got if isinstance(s, DepthSample))), 2.0), got[-4:]
    att = next(s for s in got if isinstance(s, AttitudeSample) and published(s))
    dep = next(s for s in got if isinstance(s, DepthSample) and published(s))
    assert t0 <= att.t <= time.monotonic() and t0 <= dep.t  # stamped on arrival


def test_heartbeat_from_another_component_or_system_does_not_set_armed():
    port = free_udp_port()
    ap = MavlinkAutopilot(f"udpin:127.0.0.1:{port}")
    cams = [mavlink2_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=100),
            mavlink2_connection(f"udpout:127.0.0.1:{port}", source_system=2, source_component=1)]
    vehicle = mavlink2_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    armed_sub = (mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                 mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                 mavlink.SUB_MODE_MANUAL, mavlink.MAV_STATE_ACTIVE)
    try:
        for _ in range(5):
            for c in cams:  # armed submarines, but not sysid 1 / compid 1
                c.mav.heartbeat_send(*armed_sub)
        # then the real vehicle, disarmed: read after the others (one socket, in order)
        vehicle.mav.heartbeat_send(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                   mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mavlink.SUB_MODE_MANUAL,
                                   mavlink.MAV_STATE_STANDBY)
        assert wait_for(lambda: ap.vehicle_seen, 3.0)
        states = [s for s in ap.drain() if hasattr(s, "armed")]
        assert len(states) == 1 and not states[0].armed and ap.hb.count == 1
        assert not ap.armed
    finally:
        ap.close()
        vehicle.close()
        for c in cams:
            c.close()


def test_refused_mode_error_carries_the_vehicles_statustext_and_it_becomes_a_sample(pair):
    from core.messages import AutopilotText
    ap, veh = pair
    with pytest.raises(LinkError, match=r"set mode STABILIZE refused by sysid 1 \(COMMAND_ACK result "
                                        r"MAV_RESULT_FAILED: Flight mode change failed: STABILIZE not modelled\)"):
        ap.set_mode("STABILIZE")
    got = []
    assert wait_for(lambda: got.extend(ap.drain()) or any(isinstance(s, AutopilotText) for s in got), 1.0)
    text = next(s for s in got if isinstance(s, AutopilotText))
    assert text.level == "warning" and "STABILIZE" in text.text


def test_driver_asks_for_depth_and_attitude_at_10hz_and_the_vehicle_honours_it(pair):
    ap, veh = pair
    ep = veh.endpoints[0]
    assert wait_for(lambda: len(ap.rates_acked) == 2, 3.0)
    assert ep.intervals["SCALED_PRESSURE2"] == pytest.approx(0.1) and ep.intervals["ATTITUDE"] == pytest.approx(0.1)
    stamps = []
    while len(stamps) < 11:  # arrival stamps of 10 intervals at the controller
        n = ap.press.count
        assert wait_for(lambda: ap.press.count > n, 2.0)
        stamps.append(ap.press.last_t)
    rate = 10 / (stamps[-1] - stamps[0])
    assert 8.5 <= rate <= 11.5, rate


def ground_station_and_driver(clock):
    """A ground station's socket and a driver whose link goes straight to it (what the driver
    sends is what it reads), on a hand-moved clock."""
    port = free_udp_port()
    gcs = mavlink2_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=230)
    return gcs, MavlinkAutopilot(f"udpout:127.0.0.1:{port}", clock=clock)


def test_report_sends_distance_sensor_named_values_and_mode_statustext():
    from core.messages import WallStatus
    gcs, ap = ground_station_and_driver(FakeClock())  # the report period is judged on it
    try:
        st = WallStatus(t=1.0, mode="SERVOING", reason="wall fix accepted", x=2.34, x_var=0.0004,
                        quality=0.8, e_x=0.345, e_psi=-0.1, e_z=0.02,
                        alerts=((0.5, "alarm", "FAILSAFE: gyro stale"), (0.6, "info", "x")))
        ap.report(st, max_distance_m=8.0)
        got: dict[str, list] = {}

        def take(done):
            while not done():
                m = gcs.recv_match(blocking=True, timeout=2)
                assert m is not None, sorted(got)
                got.setdefault(m.get_type(), []).append(m)

        take(lambda: len(got.get("NAMED_VALUE_FLOAT", [])) == 5)  # sent last
        ds = got["DISTANCE_SENSOR"][0]
        assert (ds.current_distance, ds.max_distance, ds.covariance, ds.signal_quality) == (234, 800, 4, 80)
        assert ds.orientation == mavlink.MAV_SENSOR_ROTATION_NONE
        vals = {m.name: m.value for m in got["NAMED_VALUE_FLOAT"]}
        assert vals["SS_E_X"] == pytest.approx(0.345) and vals["SS_MODE"] == 2.0
        ap.report(st)  # same mode, same alerts, within 1/report_hz: nothing new
        ap.report(WallStatus(t=1.1, mode="LOST WALL", reason="no fix for 3 s"))
        take(lambda: len(got.get("STATUSTEXT", [])) == 3)
        assert [m.text for m in got["STATUSTEXT"]] == [
            "SS SERVOING: wall fix accepted", "SS ALARM FAILSAFE: gyro stale", "SS LOST WALL: no fix for 3 s"]
        assert len(got["DISTANCE_SENSOR"]) == 1  # the rate limit held
    finally:
        gcs.close()
        ap.close()


def test_every_engine_mode_reaches_the_ground_station_as_its_own_ss_mode_code():
    """WALL END, CORNER and TOO NEAR went out as 99 ('unknown') before they had codes."""
    from core.drivers.mavlink import MODE_CODES
    from core.engine import MODES
    from core.messages import WallStatus
    assert set(MODE_CODES) == set(MODES) and len(set(MODE_CODES.values())) == len(MODES)
    clock = FakeClock()
    gcs, ap = ground_station_and_driver(clock)
    try:
        for i, mode in enumerate(MODES):
            ap.report(WallStatus(t=float(i), mode=mode, reason="test", x=2.0))
            clock.advance(1.0)  # past the report period: the next mode is reported too
        sent = []
        while len(sent) < len(MODES):
            m = gcs.recv_match(type="NAMED_VALUE_FLOAT", blocking=True, timeout=2)
            assert m is not None, sent
            if m.name == "SS_MODE":
                sent.append(m.value)
        assert sent == [float(MODE_CODES[m]) for m in MODES] and 99.0 not in sent
    finally:
        gcs.close()
        ap.close()
