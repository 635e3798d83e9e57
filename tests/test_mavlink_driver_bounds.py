"""The core's MAVLink driver against a hostile vehicle (real pymavlink over UDP loopback):
what the vehicle reports is bounded by physics before anything uses it. A NaN or impossible
ATTITUDE, a SCALED_PRESSURE2 no water gives, a PARAM_VALUE that is not a number or outside
what ArduSub constrains it to: refused (no sample, the earlier value kept), counted as a
decode error with the reason in the device's health; the good messages around them pass,
and the driver's health never raises. Then the two link-file errors of issue 19 item 7: a
host that does not resolve and a serial device that is not there, each one line naming the
file, ``[autopilot] url`` and the reason, from ``sonarservo core --link`` with status 2.
"""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from core.drivers.mavlink import (DEPTH_BOUNDS_M, MavlinkAutopilot, OpenError, mavlink,
                                  mavlink2_connection)
from core.messages import AttitudeSample, AutopilotState, AutopilotText, DepthSample

from helpers import free_udp_port, wait_for

REPO = Path(__file__).resolve().parents[1]
P_ATM_HPA = 1013.25


@pytest.fixture
def hostile():
    """The driver, and a 'vehicle' (sysid 1, compid 1) that sends whatever the test says."""
    port = free_udp_port()
    ap = MavlinkAutopilot(f"udpin:127.0.0.1:{port}")
    veh = mavlink2_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    veh.mav.heartbeat_send(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                           mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mavlink.SUB_MODE_MANUAL,
                           mavlink.MAV_STATE_STANDBY)
    assert wait_for(lambda: ap.vehicle_seen, 3.0)
    yield ap, veh
    ap.close()
    veh.close()


def drained(ap, typ, n, timeout=3.0):
    """Drain the driver until ``n`` samples of ``typ`` arrived (or the timeout); all of them."""
    got = []

    def more():
        got.extend(s for s in ap.drain() if isinstance(s, typ))
        return len(got) >= n
    wait_for(more, timeout)
    return got


def test_impossible_attitudes_are_refused_with_the_reason_and_good_ones_pass(hostile):
    ap, veh = hostile
    bad = [(math.nan, 0.0, 0.0), (0.0, math.inf, 0.0), (0.0, 0.0, -math.inf),
           (4.0, 0.0, 0.0), (0.0, 1.7, 0.0), (0.0, 0.0, 7.0), (1e30, 0.0, 0.0)]
    for roll, pitch, yaw in bad:
        veh.mav.attitude_send(0, roll, pitch, yaw, 0.0, 0.0, 0.0)
    # the extremes ArduPilot does send: +-pi roll and yaw (a float32 pi), +-pi/2 pitch
    veh.mav.attitude_send(100, math.pi, -math.pi / 2, -math.pi, 0.0, 0.0, 0.0)
    veh.mav.attitude_send(200, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
    got = drained(ap, AttitudeSample, 2)
    assert len(got) == 2 and all(math.isfinite(v) for s in got for v in (s.phi, s.theta, s.psi))
    assert got[1].phi == pytest.approx(0.1) and got[1].psi == pytest.approx(0.3)
    h = ap.health()["attitude"]
    assert h.decode_errors == len(bad) and h.connected
    assert h.detail == "ATTITUDE refused: roll 1e+30 rad is beyond +-3.1416 rad"
    assert ap.att.count == 2


def test_a_frame_cut_at_its_datagrams_end_is_refused_and_the_next_attitude_taken(hostile):
    """A noisy link delivers an ATTITUDE cut after 15 of its bytes, its length byte saying 250:
    the core refuses it at its datagram's end (one receive error, named) and takes the very
    next ATTITUDE; read as one byte stream the cut frame swallowed the next 250 bytes, the
    vehicle's next eight ATTITUDEs (32 bytes each) with them."""
    ap, veh = hostile
    cut = bytearray(veh.mav.attitude_encode(0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0).pack(veh.mav))
    cut[1] = 250
    errors = ap.health()["thrusters"].decode_errors
    veh.write(bytes(cut[:15]))
    veh.mav.attitude_send(100, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
    got = drained(ap, AttitudeSample, 1)
    assert len(got) == 1 and got[0].phi == pytest.approx(0.1) and got[0].psi == pytest.approx(0.3)
    h = ap.health()["thrusters"]
    assert h.decode_errors == errors + 1
    assert "cut at its datagram's end (15 of 15 bytes)" in ap.hb.detail   # the reason counted


@pytest.fixture
def armed_vehicle():
    """The driver on a clock the test sets, its vehicle (sysid 1, compid 1) armed in MANUAL, and
    another component of the same system (compid 2: a camera, a companion computer)."""
    now = [100.0]
    port = free_udp_port()
    ap = MavlinkAutopilot(f"udpin:127.0.0.1:{port}", clock=lambda: now[0])
    veh = mavlink2_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    other = mavlink2_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=2)
    veh.mav.heartbeat_send(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                           mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                           | mavlink.MAV_MODE_FLAG_SAFETY_ARMED, mavlink.SUB_MODE_MANUAL,
                           mavlink.MAV_STATE_ACTIVE)
    assert wait_for(lambda: ap.vehicle_armed, 3.0)
    yield ap, veh, other, now
    ap.close()
    veh.close()
    other.close()


def test_the_autopilots_state_from_another_component_is_ignored_and_no_evidence_it_hears_the_core(
        armed_vehicle):
    """Review 19, finding 4: an ATTITUDE from compid 2 kept the evidence that the vehicle takes
    the core's commands (core.hwlink ``takes_commands``: the heartbeat lost, the ATTITUDE fresh)
    after the autopilot itself fell silent. The autopilot's own state is taken only from its
    component; the pilot input through a heartbeat loss is neutral on another's attitude and
    passed on the autopilot's own."""
    from core.drivers.mavlink import NEUTRAL
    ap, veh, other, now = armed_vehicle
    veh.mav.attitude_send(1000, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0)
    assert wait_for(lambda: ap.att.count == 1, 3.0)
    now[0] += 4.0                       # the heartbeat 4 s old: lost (3 s)
    other.mav.attitude_send(5000, 0.3, 0.0, 0.2, 0.0, 0.0, 0.0)
    other.mav.scaled_pressure2_send(5000, P_ATM_HPA + 98.1, 0.0, 1500)
    other.mav.heartbeat_send(mavlink.MAV_TYPE_CAMERA, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                             mavlink.MAV_STATE_ACTIVE)
    other.mav.param_value_send(b"JS_GAIN_DEFAULT", 0.5, mavlink.MAV_PARAM_TYPE_REAL32, 12, 0)
    assert wait_for(lambda: ap.ignored.get("component", 0) == 4, 3.0), ap.ignored
    assert ap.att.count == 1 and ap.att.age(now[0]) > ap.att.stale_s
    assert ap.press.count == 0 and "JS_GAIN_DEFAULT" not in ap.params
    assert not [s for s in ap.drain() if isinstance(s, (AttitudeSample, DepthSample))][1:]
    assert ("ignored: 4 of the autopilot's state from other components (last: compid 2 "
            "PARAM_VALUE)") in ap.link_text()
    ap.send_tau([10.0, 0.0, 0.0, 0.0])
    assert ap.last_manual == NEUTRAL    # no evidence the vehicle hears the core
    veh.mav.attitude_send(5000, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0)   # the autopilot's own
    assert wait_for(lambda: ap.att.count == 2, 3.0)
    ap.send_tau([10.0, 0.0, 0.0, 0.0])
    assert ap.last_manual != NEUTRAL and ap.vehicle_armed


def _att(veh, ms: int) -> None:
    veh.mav.attitude_send(ms, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0)


def _texts(ap) -> list:
    return [s for s in ap.drain() if isinstance(s, (AutopilotText, AutopilotState))]


def test_a_repeated_attitude_is_no_news_and_a_confirmed_boot_time_going_back_is_a_reboot_disarmed(
        armed_vehicle):
    """An ATTITUDE with the last one's ``time_boot_ms`` (two routes, a router repeating) is
    ignored and counted, not a fresh attitude; one a little back (reordered) is taken. The
    stream silent, then three in a row from a new base that began since (the autopilot
    rebooted, its heartbeat still saying armed): disarmed, the core's arm over, an alarm naming
    it; the first two alone change nothing (a late copy would be one of them)."""
    ap, veh, other, now = armed_vehicle
    ap.drain()
    _att(veh, 5000)
    _att(veh, 5000)
    _att(veh, 4900)
    assert wait_for(lambda: ap.att.count == 2 and ap.ignored.get("repeated") == 1, 3.0), ap.ignored
    assert ap.vehicle_armed and "1 ATTITUDEs repeating the last one's boot time" in ap.link_text()
    now[0] += 2.0                       # the autopilot reboots: its stream silent 2 s
    for i, ms in enumerate((200, 300)):
        now[0] += 0.1
        _att(veh, ms)
        assert wait_for(lambda: ap.ignored.get("late") == i + 1, 3.0), ap.ignored
    assert ap.vehicle_armed and ap.att.count == 2 and not _texts(ap)
    now[0] += 0.1
    _att(veh, 400)
    assert wait_for(lambda: ap.att.count == 3, 3.0)
    assert not ap.vehicle_armed and not ap.armed_by_core
    got = _texts(ap)
    assert [s.armed for s in got if isinstance(s, AutopilotState)] == [False]
    assert [s.text for s in got if isinstance(s, AutopilotText)] == [
        "autopilot rebooted (its ATTITUDE's boot time went back from 5.0 s to 0.4 s): disarmed"]


def test_the_boot_time_wrapping_at_the_uint32s_top_is_no_reboot(armed_vehicle):
    """``time_boot_ms`` wraps after 49.7 days up: the counter's top then its wrap is the next
    ATTITUDE of the stream, taken, the arm kept, no alarm."""
    ap, veh, other, now = armed_vehicle
    ap.drain()
    _att(veh, 2**32 - 100)
    assert wait_for(lambda: ap.att.count == 1, 3.0)
    now[0] += 0.15
    _att(veh, 50)
    assert wait_for(lambda: ap.att.count == 2, 3.0)
    assert ap.vehicle_armed and not _texts(ap) and not ap.ignored


def test_one_late_attitude_is_ignored_and_keeps_the_arm(armed_vehicle):
    """Review 20, finding 1: one ATTITUDE 1.5 s behind the stream (a copy by a second route, a
    buffering radio, a replay) was read as a reboot: the core disarmed while the vehicle stayed
    armed, and a 0.1 m/s current set it onto the wall (378 contact ticks in 60 s). Late copies,
    one or three in a row, while the stream goes on: ignored and counted, the arm kept, no
    alarm; the stream's next taken."""
    ap, veh, other, now = armed_vehicle
    ap.drain()
    for ms in (5000, 5100, 5200):
        now[0] += 0.1
        _att(veh, ms)
    assert wait_for(lambda: ap.att.count == 3, 3.0)
    _att(veh, 3700)                     # one late copy
    now[0] += 0.1
    _att(veh, 5300)
    assert wait_for(lambda: ap.att.count == 4 and ap.ignored.get("late") == 1, 3.0), ap.ignored
    for ms in (3800, 3900, 4000):       # a late route's three in a row, the stream alive
        now[0] += 0.05
        _att(veh, ms)
    assert wait_for(lambda: ap.ignored.get("late") == 4, 3.0), ap.ignored
    now[0] += 0.05
    _att(veh, 5400)
    assert wait_for(lambda: ap.att.count == 5, 3.0)
    assert ap.vehicle_armed and not _texts(ap)
    assert "4 ATTITUDEs from before the stream's last (a late copy) (last: time_boot_ms 4000 " \
           "(the stream's 5300))" in ap.link_text()


def test_an_attitude_far_ahead_is_ignored_and_the_repeat_rule_still_holds(armed_vehicle):
    """One ATTITUDE whose boot time runs ahead of the clock (the uint32's top, 0.1 s after the
    last, 10 min up) is no message of the stream: ignored and counted; before this rule it became the
    stream's base and blinded the repeat and reboot rules for the rest of the session."""
    ap, veh, other, now = armed_vehicle
    ap.drain()
    _att(veh, 600_000)
    assert wait_for(lambda: ap.att.count == 1, 3.0)
    now[0] += 0.1
    _att(veh, 2**32 - 10)
    _att(veh, 600_100)
    _att(veh, 600_100)
    assert wait_for(lambda: ap.att.count == 2 and ap.ignored.get("repeated") == 1
                    and ap.ignored.get("ahead") == 1, 3.0), ap.ignored
    assert ap.vehicle_armed and not _texts(ap)


def test_a_delayed_route_outliving_the_direct_one_is_taken_named_and_no_reboot(armed_vehicle):
    """The direct route falls silent and a route 5 s behind it goes on: after the old stream's
    silence (1 s) and three in a row the delayed stream is the stream, a warning naming it; its
    boot time is older than the silence, so no reboot: the arm kept. (A route less than 1 s
    behind is reordered: taken as it comes.)"""
    ap, veh, other, now = armed_vehicle
    ap.drain()
    t0 = now[0]
    _att(veh, 10_000)
    assert wait_for(lambda: ap.att.count == 1, 3.0)
    for i in range(1, 13):              # the delayed route: 5.1 s, 5.2 s, ...
        now[0] = t0 + 0.1 * i
        _att(veh, 5_000 + 100 * i)
        assert wait_for(lambda: ap.att.count + ap.ignored.get("late", 0) == 1 + i, 3.0), ap.ignored
    assert ap.ignored.get("late") == 9 and ap.att.count == 4, (ap.ignored, ap.att.count)
    got = _texts(ap)
    assert ap.vehicle_armed and [s.level for s in got] == ["warning"], got
    assert got[0].text == ("the autopilot's ATTITUDE stream moved from a boot time of 10.0 s to "
                           "6.0 s (the old stream silent 1.0 s; no reboot: the new one is older "
                           "than that)"), got[0].text


def test_absurd_scaled_pressure2_is_refused_and_scaled_pressure_is_not_read(hostile):
    ap, veh = hostile
    # 1e30 hPa, NaN, 0 hPa (a sensor unplugged: -10.3 m), 2 000 000 hPa (20 km of water)
    for p in (1e30, math.nan, 0.0, 2e6, -5.0):
        veh.mav.scaled_pressure2_send(0, p, 0.0, 1500)
    veh.mav.scaled_pressure_send(0, math.nan, 0.0, 2500)       # the enclosure's: ignored
    veh.mav.scaled_pressure_send(0, 1e30, 0.0, 2500)
    veh.mav.scaled_pressure2_send(0, P_ATM_HPA + 98.1, 0.0, 1500)  # 1 m of fresh water
    got = drained(ap, DepthSample, 1)
    assert len(got) == 1 and got[0].z == pytest.approx(1.0, abs=1e-3)
    h = ap.health()["autopilot_depth"]
    assert h.decode_errors == 5
    assert h.detail.startswith("SCALED_PRESSURE2 refused: press_abs -5 hPa is a depth of -10.")
    assert f"outside [{DEPTH_BOUNDS_M[0]:g}, {DEPTH_BOUNDS_M[1]:g}] m" in h.detail
    assert not [s for s in ap.drain() if isinstance(s, DepthSample)]


def test_param_values_out_of_ardusubs_ranges_are_refused_and_thrust_scaling_stays_safe(hostile):
    """A joystick gain of 1e-30 would have made every command full stick (the driver divides
    by it); a NaN SYSID_MYGCS made health() raise, which the engine takes as a link failure."""
    ap, veh = hostile
    for name, v in (("JS_GAIN_DEFAULT", 1e-30), ("JS_GAIN_DEFAULT", math.nan), ("JS_THR_GAIN", 40.0),
                    ("SYSID_MYGCS", math.nan), ("SYSID_MYGCS", 1e6)):
        veh.mav.param_value_send(name.encode(), v, mavlink.MAV_PARAM_TYPE_REAL32, 12, 0)
    veh.mav.param_value_send(b"FS_GCS_TIMEOUT", 5.0, mavlink.MAV_PARAM_TYPE_REAL32, 12, 1)
    assert wait_for(lambda: "FS_GCS_TIMEOUT" in ap.params, 3.0)
    assert "JS_GAIN_DEFAULT" not in ap.params and "SYSID_MYGCS" not in ap.params
    assert "JS_THR_GAIN" not in ap.params
    assert ap.gain == 1.0 and ap.effective_scaling == ap.scaling   # too weak, never too strong
    # half the full-scale surge force asks for half stick, as with no gain read
    assert ap.effective_scaling.to_manual([0.5 * ap.scaling.X_full, 0, 0, 0])[0] == 500
    h = ap.health()["thrusters"]     # does not raise
    assert h.decode_errors == 5 and "PARAM_VALUE SYSID_MYGCS refused: 1e+06 is outside [1, 255]" in h.detail
    veh.mav.param_value_send(b"JS_GAIN_DEFAULT", 0.5, mavlink.MAV_PARAM_TYPE_REAL32, 12, 2)
    assert wait_for(lambda: ap.params.get("JS_GAIN_DEFAULT") == 0.5, 3.0) and ap.gain == 0.5


def _core(link: Path):
    return subprocess.run([sys.executable, "-m", "sonarservo.cli", "core", "--link", str(link)],
                          cwd=REPO, capture_output=True, text=True, timeout=120,
                          env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})


def test_link_file_host_that_does_not_resolve_is_one_line_naming_file_table_and_key(tmp_path):
    link = tmp_path / "link.toml"
    link.write_text('[autopilot]\nurl = "udpin:no.such.host.invalid:14555"\n')
    r = _core(link)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.count("\n") == 1, r.stderr
    assert r.stderr.startswith(f"sonarservo core: {link}: [autopilot] url: "
                               "'udpin:no.such.host.invalid:14555': cannot resolve host "
                               "'no.such.host.invalid' ("), r.stderr


def test_link_file_serial_device_that_is_not_there_is_one_line_naming_file_table_and_key(tmp_path):
    link = tmp_path / "link.toml"
    link.write_text('[autopilot]\nurl = "/dev/ttyNOPE0"\n')
    r = _core(link)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr == (f"sonarservo core: {link}: [autopilot] url: '/dev/ttyNOPE0': cannot open "
                        "serial device '/dev/ttyNOPE0' (No such file or directory)\n"), r.stderr


def test_the_driver_names_url_and_reason_when_a_socket_cannot_be_opened():
    url = "udpin:192.0.2.1:14550"   # TEST-NET-1: an address no interface here has
    with pytest.raises(OpenError) as e:
        MavlinkAutopilot(url)
    assert e.value.url == url
    assert e.value.reason == "cannot open udpin socket on 192.0.2.1:14550 (Cannot assign requested address)"
