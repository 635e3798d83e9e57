"""The core's MAVLink driver against the real ArduSub firmware, built for software in the loop.

Set ``ARDUSUB_SITL`` to a folder holding ArduPilot's ArduSub SITL and its ``run-sitl`` start
script (``.ci/run`` sets it where one is installed beside the checkout); without it every test
here skips and says so. The SITL's TCP ports 5760 and 5763 are fixed (one SITL per machine):
the tests skip if something already listens on 5760. Its UDP output goes to a free port.

What is checked, on the firmware's own messages: arm, mode (MANUAL accepted, a refusal with
its reason), each axis's sign and scale on the RC input ArduSub makes of MANUAL_CONTROL (the
driver undoing JS_GAIN_DEFAULT 0.5), the yaw actually turning the vehicle, the depth sensor
(SCALED_PRESSURE2) at the 10 Hz the driver asks for, disarm, and the vehicle disarming itself
(FS_GCS_ENABLE) after the process running the core's link is killed.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from core.drivers import LinkError
from core.drivers.mavlink import ManualScaling, MavlinkAutopilot, mavlink, mavlink2_connection

from helpers import free_udp_port, wait_for

SITL_DIR = os.environ.get("ARDUSUB_SITL", "")
ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(
    not (SITL_DIR and (Path(SITL_DIR) / "run-sitl").is_file()),
    reason="ArduSub SITL not available: set ARDUSUB_SITL to the folder with ArduSub's SITL "
           "build and its run-sitl script (.ci/run does where it is installed)")

#: What the link file would say for a BlueROV2-like vehicle: force at full stick, gain 1.
SCALING = ManualScaling(X_full=40.0, Y_full=40.0, Z_full=40.0, N_full=8.0)


def port_busy(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    """A freshly started SITL (parameters wiped): yields the UDP port its SERIAL1 sends to."""
    if port_busy(5760):
        pytest.skip("TCP 127.0.0.1:5760 is taken (another SITL running?): one SITL per machine")
    run_dir = tmp_path_factory.mktemp("sitl")
    udp = free_udp_port()
    env = dict(os.environ, SITL_RUN_DIR=str(run_dir), SITL_SERIAL1=f"udpclient:127.0.0.1:{udp}")
    script = str(Path(SITL_DIR) / "run-sitl")
    out = subprocess.run([script, "start"], env=env, capture_output=True, text=True, timeout=60)
    if out.returncode != 0:
        pytest.fail(f"run-sitl start failed: {out.stdout}{out.stderr}")
    try:
        yield udp
    finally:
        subprocess.run([script, "stop"], env=env, capture_output=True, timeout=30)


@pytest.fixture
def core(sitl):
    ap = MavlinkAutopilot("tcp:127.0.0.1:5760", scaling=SCALING, ack_timeout_s=3.0)
    assert wait_for(lambda: ap.vehicle_seen, 30.0), "no HEARTBEAT from the SITL within 30 s"
    yield ap
    try:
        if ap.armed:
            ap.disarm()
    finally:
        ap.close()


def monitor(udp: int):
    """A listener on the SITL's UDP output that sends nothing (sysid 250: not the GCS)."""
    return mavlink2_connection(f"udpin:127.0.0.1:{udp}", source_system=250, source_component=1)


def arm_when_ready(ap: MavlinkAutopilot, timeout: float = 40.0) -> None:
    """Arm once the firmware's arming checks pass (its sensors settle after boot); a refusal
    meanwhile must carry the firmware's reason."""
    t_end = time.monotonic() + timeout
    while True:
        try:
            ap.arm()
            return
        except LinkError as e:
            assert "MAV_RESULT_FAILED: " in str(e) or "no COMMAND_ACK" in str(e), e
            if time.monotonic() > t_end:
                raise
            time.sleep(0.5)


def rc_input(mon, timeout: float = 3.0):
    """The next RC_CHANNELS: (throttle, yaw, forward, lateral) RC input in us (ArduSub RCMAP)."""
    m = mon.recv_match(type="RC_CHANNELS", blocking=True, timeout=timeout)
    assert m is not None, "no RC_CHANNELS from the SITL"
    return m.chan3_raw, m.chan4_raw, m.chan5_raw, m.chan6_raw


def test_the_virtual_autopilots_default_rates_are_the_firmwares(sitl):
    """What the firmware streams unasked on a serial port (SERIAL1: nothing here asks it for
    rates) against the virtual autopilot's table, on the firmware's own clock: each message
    counted between a first and a last ATTITUDE, whose time_boot_ms give the span."""
    from sim.virtual.autopilot import DEFAULT_RATES_HZ
    mon = monitor(sitl)
    try:
        assert mon.wait_heartbeat(timeout=30) is not None
        seen: list[tuple[str, int | None]] = []
        t_end = time.monotonic() + 6.0   # the span below is what counts, on the firmware's clock
        while time.monotonic() < t_end:
            m = mon.recv_match(blocking=True, timeout=0.5)
            if m is not None and m.get_type() in DEFAULT_RATES_HZ:
                seen.append((m.get_type(), m.time_boot_ms if m.get_type() == "ATTITUDE" else None))
    finally:
        mon.close()
    att = [i for i, (name, _) in enumerate(seen) if name == "ATTITUDE"]
    first, last = att[1], att[-1]          # the first ATTITUDE after a whole cycle's start
    span_s = (seen[last][1] - seen[first][1]) / 1000.0
    assert span_s > 4.0, span_s
    counts = {name: 0 for name in DEFAULT_RATES_HZ}
    for name, _ in seen[first + 1:last + 1]:
        counts[name] += 1
    for name, hz in DEFAULT_RATES_HZ.items():
        assert abs(counts[name] - hz * span_s) <= 1.5, (name, counts[name], hz, span_s)


def test_arm_mode_refusal_with_reason_and_disarm(core):
    assert wait_for(lambda: "JS_GAIN_DEFAULT" in core.params and core.gcs_sysid_param() is not None, 10.0)
    assert core.gcs_sysid_param() == ("MAV_GCS_SYSID", 255.0)  # this firmware's name
    assert core.gain == 0.5
    core.set_mode("MANUAL")
    # refused, and the firmware's STATUSTEXT reason is in the error
    with pytest.raises(LinkError, match=r"set mode AUTO refused by sysid 1 \(COMMAND_ACK result "
                                        r"MAV_RESULT_FAILED: Mode change failed: AUTO requires position\)"):
        core.set_mode("AUTO")
    arm_when_ready(core)
    assert wait_for(lambda: core.armed and core.mode == "MANUAL", 3.0)
    core.disarm()
    assert wait_for(lambda: not core.armed, 3.0)


def test_each_axis_sign_and_scale_with_the_gain_undone(core, sitl):
    mon = monitor(sitl)
    try:
        core.set_mode("MANUAL")
        arm_when_ready(core)
        assert wait_for(lambda: core.armed, 3.0)
        # a quarter of full scale: x = 1000 * 10 / (0.5 * 40) = 500 -> 1500 + 500 * 0.4 * 0.5 us
        cases = {"X": ([10.0, 0, 0, 0], (1500, 1500, 1600, 1500)),
                 "Y": ([0, 10.0, 0, 0], (1500, 1500, 1500, 1600)),
                 "Z down": ([0, 0, 10.0, 0], (1400, 1500, 1500, 1500)),
                 "N clockwise": ([0, 0, 0, 2.0], (1500, 1600, 1500, 1500))}
        for axis, (tau, want) in cases.items():
            def matches():
                core.send_tau(np.array(tau))
                return all(abs(a - b) <= 2 for a, b in zip(rc_input(mon), want))
            assert wait_for(matches, 5.0, step=0.05), (axis, rc_input(mon), want)
        # the yaw really turns the vehicle clockwise seen from above (yaw rate > 0)
        t_end = time.monotonic() + 5.0
        rate = 0.0
        while time.monotonic() < t_end and rate < 0.1:
            core.send_tau(np.array([0, 0, 0, 4.0]))
            m = mon.recv_match(type="ATTITUDE", blocking=True, timeout=1.0)
            rate = m.yawspeed if m is not None else rate
        assert rate >= 0.1, rate
        core.send_tau(np.zeros(4))
        assert wait_for(lambda: (core.send_tau(np.zeros(4)), rc_input(mon))[1] == (1500, 1500, 1500, 1500), 3.0)
    finally:
        mon.close()


def test_depth_sensor_streams_at_the_rate_the_driver_asks(core):
    assert wait_for(lambda: len(core.rates_acked) == 2, 10.0), "SET_MESSAGE_INTERVAL not ACKed"
    n0 = core.press.count
    stamps = []
    while len(stamps) < 21:  # arrival stamps of 20 SCALED_PRESSURE2
        n = core.press.count
        assert wait_for(lambda: core.press.count > n, 2.0)
        stamps.append(core.press.last_t)
    assert core.press.count > n0
    rate = 20 / (stamps[-1] - stamps[0])
    assert rate >= 9.0, f"SCALED_PRESSURE2 at {rate:.1f} Hz"
    depth = [s.z for s in core.drain() if type(s).__name__ == "DepthSample"]
    assert depth and all(-1.0 < z < 5.0 for z in depth)  # near the surface, m


CORE_SCRIPT = textwrap.dedent("""
    import sys, time
    import numpy as np
    from core.drivers.mavlink import MavlinkAutopilot
    ap = MavlinkAutopilot("tcp:127.0.0.1:5763", ack_timeout_s=3.0)
    t_end = time.monotonic() + 30
    while not ap.vehicle_seen and time.monotonic() < t_end:
        time.sleep(0.05)
    ap.set_mode("MANUAL")
    ap.arm()  # the earlier tests waited for the arming checks
    print("armed", flush=True)
    while True:  # the control loop
        ap.send_tau(np.zeros(4))
        time.sleep(0.02)
""")


def test_vehicle_disarms_itself_after_the_core_is_killed(sitl):
    """The core's process dies (SIGKILL: no clean-up at all). FS_GCS_ENABLE 2, FS_GCS_TIMEOUT 5 s:
    with neither HEARTBEAT nor MANUAL_CONTROL from sysid 255 the firmware disarms."""
    mon = monitor(sitl)
    proc = subprocess.Popen([sys.executable, "-c", CORE_SCRIPT], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "armed", proc.stderr.read()

        def armed():
            m = mon.recv_match(type="HEARTBEAT", blocking=True, timeout=2.0)
            while m is not None and m.get_srcSystem() != 1:
                m = mon.recv_match(type="HEARTBEAT", blocking=True, timeout=2.0)
            return m is not None and bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

        assert wait_for(armed, 5.0)
        proc.send_signal(signal.SIGKILL)
        proc.wait(5)
        # the firmware's own clock (SYSTEM_TIME.time_boot_ms, streamed at 3 Hz) times its
        # failsafe: a loaded machine slows the SITL, and the wall clock would race it

        def firmware_ms():
            m = mon.recv_match(type="SYSTEM_TIME", blocking=True, timeout=2.0)
            while m is not None and m.get_srcSystem() != 1:
                m = mon.recv_match(type="SYSTEM_TIME", blocking=True, timeout=2.0)
            return m.time_boot_ms if m is not None else None

        t_kill_ms = firmware_ms()
        assert t_kill_ms is not None
        texts = []

        def disarmed():
            m = mon.recv_match(type=["HEARTBEAT", "STATUSTEXT"], blocking=True, timeout=1.0)
            if m is not None and m.get_type() == "STATUSTEXT":
                texts.append(m.text)
            return (m is not None and m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1
                    and not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

        assert wait_for(disarmed, 30.0, step=0.0), texts
        t_disarm_ms = firmware_ms()
        assert t_disarm_ms is not None
        # FS_GCS_TIMEOUT 5 s after the last heartbeat (1 Hz) or MANUAL_CONTROL: not at once, and
        # not the pilot-input failsafe (which SITL's simulated RC receiver keeps from firing);
        # each end read to within one SYSTEM_TIME period (0.33 s)
        dt = (t_disarm_ms - t_kill_ms) / 1000.0
        assert 3.6 <= dt <= 8.4, (dt, texts)
        print(f"disarmed {dt:.2f} s of firmware time after the kill")
        assert "Disarming motors" in texts
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        mon.close()


#: Hostile COMMAND_LONGs (+-1e6 in each parameter the command reads) for the comparison below.
#: NaN and inf are left out: the firmware casts them to integers (undefined in C; the x86 SITL
#: reads 0, i.e. HEARTBEAT or STABILIZE) and its SITL build traps floating point exceptions,
#: so some abort it ("Floating point exception - aborting": ARM_DISARM with param1 NaN once the
#: vehicle has been armed, REQUEST_MESSAGE with every parameter NaN); the virtual vehicle
#: refuses them (tests/test_mavlink_fuzz.py).
WELL_DEFINED = [(cmd, i, v) for cmd, params in ((400, (1, 2)), (176, (1, 2)), (511, (1, 2)), (510, (1,)),
                                                (512, (1,)), (520, (1,)))
                for i in params for v in (1e6, -1e6)]
BASE = {400: (0,), 176: (1, mavlink.SUB_MODE_MANUAL), 511: (mavlink.MAVLINK_MSG_ID_ATTITUDE, 100000),
        510: (mavlink.MAVLINK_MSG_ID_ATTITUDE,), 512: (mavlink.MAVLINK_MSG_ID_ATTITUDE,), 520: (1,)}


def test_hostile_commands_get_the_same_result_from_the_firmware_and_the_virtual_vehicle(sitl):
    """The virtual vehicle's refusals (sim/virtual/autopilot.py) against ArduSub's own: each
    command of WELL_DEFINED, with that parameter hostile, to the SITL and to the virtual
    vehicle; the same MAV_RESULT from both. Last in this file: it changes ATTITUDE's rate."""
    from sim.virtual import MavlinkVehicle
    fw = mavlink2_connection("tcp:127.0.0.1:5760", source_system=255, source_component=230)
    port = free_udp_port()
    gcs = mavlink2_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=230)
    veh = MavlinkVehicle(f"udpout:127.0.0.1:{port}")

    def ack(conn, cmd, params):
        while conn.recv_match(blocking=False) is not None:
            pass
        conn.mav.command_long_send(1, 1, cmd, 0, *params)
        t_end = time.monotonic() + 3.0
        while time.monotonic() < t_end:
            m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
            if m is not None and m.command == cmd:
                return mavlink.enums["MAV_RESULT"][m.result].name
        return None

    try:
        assert fw.wait_heartbeat(timeout=10) is not None and gcs.wait_heartbeat(timeout=5) is not None
        differ = []
        for cmd, i, v in WELL_DEFINED:
            params = list(BASE[cmd]) + [0.0] * (7 - len(BASE[cmd]))
            params[i - 1] = v
            got = ack(fw, cmd, params), ack(gcs, cmd, params)
            assert got[0] is not None, (cmd, i, v, "no ACK from the firmware")
            if got[0] != got[1]:
                differ.append((cmd, i, v, *got))
        assert not differ, differ
        assert len(WELL_DEFINED) == 18
    finally:
        fw.close()
        gcs.close()
        veh.close()


def test_the_firmwares_ack_is_addressed_to_the_core_and_a_mode_switched_elsewhere_is_a_fault(core):
    """ArduSub addresses its COMMAND_ACK to the sender (the core takes an ACK only so,
    ``MavlinkAutopilot._ack_for_us``), and a mode switched mid-flight by another station
    (sysid 254 on SERIAL2) reaches the core as the link's fault, naming the mode."""
    import numpy as np
    from core.hwlink import autopilot_fault

    def fault():
        core.send_tau(np.zeros(4))   # the control loop alive: MANUAL_CONTROL flows
        return autopilot_fault(core.vehicle_armed, core.heartbeat_age(), core.hb.stale_s, 1, core.mode,
                               "MANUAL", core.mode_age())

    core.set_mode("MANUAL")
    arm_when_ready(core)
    acks = [a for a in list(core._acks) if a.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    assert acks and all((a.get_srcComponent(), a.target_system, a.target_component) == (1, 255, 190)
                        for a in acks), [(a.get_srcComponent(), a.target_system, a.target_component)
                                         for a in acks]
    assert wait_for(lambda: core.armed and fault() is None, 5.0)
    other = mavlink2_connection("tcp:127.0.0.1:5763", source_system=254, source_component=190)
    try:
        assert other.wait_heartbeat(timeout=10) is not None
        other.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mavlink.SUB_MODE_STABILIZE,
                                    0, 0, 0, 0, 0)
        assert wait_for(lambda: core.mode == "STABILIZE" and fault() is not None, 5.0), core.mode
        assert fault()[0] == "the autopilot is in STABILIZE mode, not MANUAL" and core.vehicle_armed
    finally:
        other.close()
