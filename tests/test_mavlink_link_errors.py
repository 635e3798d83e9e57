"""One bad MAVLink message never raises out of the autopilot link (core.drivers.mavlink): the
real driver and the virtual vehicle over UDP on loopback, hostile datagrams sent straight at
the driver's socket between the vehicle's own stream -- bursts of garbage, a MAVLink 2 frame
cut short, one with a bad CRC, a message id the dialect lacks, a heartbeat of another
system -- each refused and counted (or ignored and counted), named in the thrusters' health,
alerted at most once a REFUSAL_ALERT_S; the vehicle's stream still taken, armed and
disarmed. And the race behind session 17's spoof flake: a new sender's first datagram
arriving while the driver sends ("Set changed size during iteration" out of ``send_tau``,
pymavlink's udpin client set) no longer reaches the caller.

Every wait is on a count or an event, never a window of time.
"""
from __future__ import annotations

import random
import socket
import threading

import numpy as np
import pytest

from core.drivers import REFUSAL_ALERT_S
from core.drivers.mavlink import LINK_DEVICE, NEUTRAL, MavlinkAutopilot, mavlink
from core.messages import AttitudeSample, AutopilotState, DeviceRefusal
from sim.virtual import MavlinkVehicle

from helpers import free_udp_port, wait_for

ARMED_SUB = (mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
             mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
             mavlink.SUB_MODE_MANUAL, mavlink.MAV_STATE_ACTIVE)


def frame(msg_encode: str, *args, sysid: int = 1, compid: int = 1) -> bytes:
    """A MAVLink 2 frame of the dialect, packed as ``sysid``/``compid`` would send it."""
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return bytes(getattr(mav, msg_encode)(*args).pack(mav))


def unknown_id_frame(msg_id: int = 0x0ABCDE) -> bytes:
    """A MAVLink 2 frame of a message id the dialect does not have (its CRC cannot be checked)."""
    payload = bytes(range(8))
    header = bytes([0xFD, len(payload), 0, 0, 7, 1, 1]) + msg_id.to_bytes(3, "little")
    return header + payload + b"\x12\x34"


def hostile_datagrams(seed: int = 0) -> dict[str, list[bytes]]:
    """One of each hostile kind, named; ``errors`` are refusals, the rest ignored traffic."""
    rng = random.Random(seed)
    good = frame("heartbeat_encode", *ARMED_SUB)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    garbage = bytes([0x55]) + bytes(rng.randrange(256) for _ in range(200)).replace(b"\xfd", b"\x00")
    return {"errors": [garbage, good[:-4], bytes(bad_crc)],
            "unknown": [unknown_id_frame()],
            "foreign": [frame("heartbeat_encode", *ARMED_SUB, sysid=7)]}


def send_hostile(port: int, rounds: int) -> dict[str, int]:
    """``rounds`` of :func:`hostile_datagrams`, each from a fresh socket (a new sender, as a
    spoofer's first datagram is); how many of each kind were sent."""
    sent = {"errors": 0, "unknown": 0, "foreign": 0}
    for k in range(rounds):
        for kind, grams in hostile_datagrams(k).items():
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for g in grams:
                    s.sendto(g, ("127.0.0.1", port))
                    sent[kind] += 1
    return sent


@pytest.fixture
def pair():
    port = free_udp_port()
    ap = MavlinkAutopilot(f"udpin:127.0.0.1:{port}", ack_timeout_s=2.0)
    veh = MavlinkVehicle(f"udpout:127.0.0.1:{port}")
    assert wait_for(lambda: ap.vehicle_seen and ap.att.count > 0, 5.0), "no vehicle stream"
    yield ap, veh, port
    ap.close()
    veh.close()


def _counted(ap: MavlinkAutopilot, sent: dict[str, int], errors0: int = 0) -> bool:
    return (ap.link_errors - errors0 >= sent["errors"] and ap.ignored.get("unknown", 0) >= sent["unknown"]
            and ap.ignored.get("foreign", 0) >= sent["foreign"])


@pytest.mark.parametrize("armed", [False, True], ids=["disarmed", "armed"])
def test_hostile_datagrams_between_the_vehicles_stream_are_counted_never_raised(pair, armed):
    ap, veh, port = pair
    tau = np.array([8.0, -2.0, 1.0, 0.5])
    if armed:
        ap.arm()
        assert wait_for(lambda: ap.armed and veh.armed, 3.0)
    stop, raised = threading.Event(), []

    def control_loop():   # the engine's send_tau at 50 Hz all along (it must never raise)
        while not stop.wait(0.02):
            try:
                ap.send_tau(tau)
            except Exception as e:  # noqa: BLE001 - what the test looks for
                raised.append(e)

    th = threading.Thread(target=control_loop, daemon=True)
    th.start()
    try:
        ap.drain()
        att0, hb0 = ap.att.count, ap.hb.count
        sent = send_hostile(port, rounds=5)
        assert wait_for(lambda: _counted(ap, sent), 5.0), (ap.link_errors, ap.ignored, sent)
        # the vehicle's stream is taken on: heartbeats and attitudes after the burst
        assert wait_for(lambda: ap.hb.count > hb0 + 1 and ap.att.count > att0 + 3, 5.0)
    finally:
        stop.set()
        th.join(1.0)
    assert raised == []
    # each refusal counted as the thrusters' decode error, the ignored traffic apart from them
    h = ap.health()["thrusters"]
    assert h.decode_errors == ap.link_errors >= sent["errors"]
    assert ap.ignored["foreign"] == sent["foreign"] and ap.ignored["unknown"] == sent["unknown"]
    assert "link errors (last: " in h.detail
    assert ("ignored: 5 from other systems (last: sysid 7 compid 1 HEARTBEAT), "
            "5 of message ids not in the dialect (last: message id 703710)") in h.detail
    # the foreign "armed" heartbeats changed nothing: the vehicle's own say what it is
    samples = ap.drain()
    states = [s for s in samples if isinstance(s, AutopilotState)]
    assert states and all(s.armed is armed for s in states)
    assert ap.armed is armed and veh.armed is armed
    assert any(isinstance(s, AttitudeSample) for s in samples)
    # alerted: the first at once, any next one after REFUSAL_ALERT_S with the count since
    alerts = [s for s in samples if isinstance(s, DeviceRefusal)]
    assert alerts and all(a.device == LINK_DEVICE for a in alerts), alerts
    assert all(a.text.endswith(" refused since the last alert)") for a in alerts[1:]), alerts
    assert len(alerts) < ap.link_errors
    if armed:   # thrust still commanded and reaching the vehicle
        assert ap.last_manual != NEUTRAL and veh.manual == ap.last_manual
    else:
        assert ap.last_manual == NEUTRAL and veh.manual == NEUTRAL


def test_link_refusals_are_alerted_at_most_once_a_period_with_the_count_since(pair):
    ap, veh, port = pair
    ap.drain()
    sent = send_hostile(port, rounds=1)
    assert wait_for(lambda: _counted(ap, sent), 5.0)
    first = [s for s in ap.drain() if isinstance(s, DeviceRefusal)]
    assert len(first) == 1 and "refused since" not in first[0].text
    n0 = ap.link_errors
    ap._refusals._refused_alert_t -= REFUSAL_ALERT_S   # as if the period went by (the driver's clock)
    sent = send_hostile(port, rounds=2)
    assert wait_for(lambda: _counted(ap, sent, n0), 5.0)
    second = [s for s in ap.drain() if isinstance(s, DeviceRefusal)]
    assert len(second) == 1 and second[0].text.startswith(("refused receive: ", "refused bad frame: ")), second
    assert second[0].text.endswith(" refused since the last alert)") or ap.link_errors - n0 == 1


def test_a_new_senders_first_datagram_during_a_send_never_raises_out_of_send_tau(pair):
    """pymavlink's udpin socket adds each new sender's address to the set its write iterates;
    the reader did that while the control loop sent: RuntimeError out of send_tau, a "link
    error" FAILSAFE from one spoofed datagram (test_arming's flake). Hundreds of new senders
    (another system's heartbeats, ignored) while send_tau runs as fast as it can."""
    ap, veh, port = pair
    stop, raised, sends = threading.Event(), [], [0]

    def hammer():
        while not stop.is_set():
            try:
                ap.send_tau(np.zeros(4))
                sends[0] += 1
            except Exception as e:  # noqa: BLE001 - what the test looks for
                raised.append(e)

    th = threading.Thread(target=hammer, daemon=True)
    th.start()
    hb = frame("heartbeat_encode", *ARMED_SUB, sysid=9)
    n = 0
    try:
        for _ in range(40):   # in batches, each read before the next (none lost to the buffer)
            for _ in range(10):
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                    s.sendto(hb, ("127.0.0.1", port))
                n += 1
            assert wait_for(lambda: ap.ignored.get("foreign", 0) >= n, 5.0), (ap.ignored, n)
    finally:
        stop.set()
        th.join(2.0)
    assert raised == [], raised[:3]
    assert sends[0] > 40 and ap.link_errors == 0   # sending all along


def test_a_failing_socket_and_a_reader_defect_are_counted_and_the_reader_reads_on(pair):
    """The transport's OSError (counted, read on: the heartbeat it stops is the engine's link
    fault) and a defect of the reader itself (counted and alerted with its type: loud, never
    a dead thread that would make the vehicle look lost for good)."""
    import errno
    ap, veh, port = pair
    real_recv, real_read_one, fail = ap._conn.recv, ap._read_one, ["socket", "reader"]

    def recv(*a, **k):
        if fail and fail[0] == "socket":
            fail.pop(0)
            raise OSError(errno.ENETDOWN, "Network is down")
        return real_recv(*a, **k)

    def read_one(msg):
        if fail and fail[0] == "reader":
            fail.pop(0)
            raise RuntimeError("a defect of the reader")
        return real_read_one(msg)

    ap.drain()
    ap._conn.recv, ap._read_one = recv, read_one
    assert wait_for(lambda: not fail and ap.link_errors >= 2, 5.0), (fail, ap.link_errors)
    hb0 = ap.hb.count
    assert wait_for(lambda: ap.hb.count > hb0, 5.0)   # the vehicle's heartbeat read again
    assert ap.link_errors == 2 and ap.armed is False
    assert "last: reader failed: RuntimeError: a defect of the reader" in ap.health()["thrusters"].detail
    alerts = [s for s in ap.drain() if isinstance(s, DeviceRefusal)]
    assert [a.text for a in alerts][:1] == ["refused receive failed: Network is down"], alerts
