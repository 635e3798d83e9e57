"""Hostile input on a running core's live links: the engine in its real-time loop on a
HardwareLink to a virtual vehicle, every device real (TCP, UDP, ptys on loopback). A bad
record on a link is refused, named and counted as one decode error of that link; the loop goes
on ticking, armed, holding depth or servoing, and every link goes on delivering. The one home
of these tests (file, scenario and command input: tests/test_hostile_inputs.py; each codec's
records at their extremes through its driver alone: tests/test_fuzz_device_bounds.py).

- the BlueROV2 (sim.virtual.bluerov2: the Water Linked A50 on TCP, the Ping360 on UDP, ArduSub
  on UDP): garbage, truncated, oversize and out-of-physics JSON lines on the DVL's connection,
  corrupt, truncated and out-of-bounds BR frames on the Ping360's socket, with the tank's
  0.1 m/s current on the vehicle throughout;
- the reference vehicle on paper-calm (its Oculus on TCP): issue 19's ping with rangeResolution
  1e300, which made the core exit on an OverflowError, while it servos.
"""
from __future__ import annotations

import contextlib
import struct
import threading

import pytest

from core.clock import run_realtime
from core.engine import SEARCHING, SERVOING, Engine
from core.hwlink import HardwareLink
from core.protocols import oculus as O
from core.protocols import ping360 as P
from sim.scenario import build
from sim.virtual import VirtualVehicle
from sim.virtual.bluerov2 import BlueRov2Vehicle

from helpers import wait_for

pytestmark = pytest.mark.timeout(150)

#: how long a wait for what must come lasts on the wall clock, s (it ends as soon as it comes)
WAIT_S = 30.0


@contextlib.contextmanager
def running_core(veh, tmp_path):
    """The engine armed in its real-time loop (a thread) on a HardwareLink to ``veh`` once
    every link is connected and fresh; yields ``(engine, hw, cfg, ticks)``, ``ticks[0]`` the
    ticks run so far. Stops the loop and closes the link and the vehicle on the way out."""
    hw = HardwareLink(veh.write_linkfile(tmp_path / "link.toml"))
    stop, ticks, loop = threading.Event(), [0], None
    try:
        assert wait_for(lambda: all(not h.stale and h.connected for h in hw.health().values()), WAIT_S), \
            {k: (h.stale, h.connected, h.detail) for k, h in hw.health().items()}
        _, _, cfg = build(veh.scenario)
        engine = Engine(hw, cfg)
        engine.tick()
        assert engine.command({"op": "arm"})["ok"]
        loop = threading.Thread(target=run_realtime, args=(engine, hw),
                                kwargs=dict(stop=stop, on_tick=lambda e: ticks.__setitem__(0, ticks[0] + 1)))
        loop.start()
        yield engine, hw, cfg, ticks
        assert loop.is_alive()
    finally:
        stop.set()
        if loop is not None:
            loop.join(2.0)
        hw.close()
        veh.close()


#: hostile JSON lines: not JSON, truncated, a wrong type, an oversize line, vx beyond the A50's
#: 3.75 m/s, an altitude of NaN written as the JSON token
DVL_LINES = [b"garbage \xff\xfe not json\n", b'{"type": "velocity", "vx": 0.1, "vy"\n',
             b'{"type": "velocity", "vx": "abc", "vy": 0, "vz": 0}\n', b"{" + b"x" * 20000 + b"}\n",
             b'{"time": 100.0, "vx": 1e300, "vy": 0.0, "vz": 0.0, "fom": 0.002, "covariance": '
             b'[[0,0,0],[0,0,0],[0,0,0]], "altitude": 2.0, "transducers": [], "velocity_valid": true, '
             b'"status": 0, "format": "json_v3.1", "type": "velocity", "time_of_validity": 1, '
             b'"time_of_transmission": 2}\n']


def _ping360_frames() -> list[bytes]:
    good = P.encode(P.DeviceData(mode=1, gain_setting=1, angle_grad=0, transmit_duration_us=32,
                                 sample_period_ticks=80, transmit_frequency_khz=750, number_of_samples=200,
                                 data=bytes(200)))
    bad_sum = good[:-1] + bytes([good[-1] ^ 0xFF])
    return [bad_sum, good[:40], b"BR" + b"\xff" * 30, bytes(range(256))]


def test_garbage_json_lines_and_br_frames_on_the_live_links_are_counted_and_refused_loop_unaffected(tmp_path):
    veh = BlueRov2Vehicle("bluerov2", tmp_path / "dev", gcs_port=None, core_port=0, ping360_port=0,
                          dvl_port=0).start()
    with running_core(veh, tmp_path) as (engine, hw, cfg, ticks):
        assert wait_for(lambda: engine.mode == SEARCHING and engine.armed, WAIT_S), engine.mode
        h0 = hw.health()
        dvl0, son0 = h0["dvl"].decode_errors, h0["sonar"].decode_errors
        for line in DVL_LINES:
            veh.dvl.send_raw(line)
        sock = hw.devices["sonar"].port.sock.getsockname()
        for f in _ping360_frames():
            veh.ping360.sock.sendto(f, sock)
        assert wait_for(lambda: hw.health()["dvl"].decode_errors >= dvl0 + len(DVL_LINES), WAIT_S), \
            (hw.health()["dvl"].decode_errors - dvl0, hw.health()["dvl"].detail)
        assert wait_for(lambda: hw.health()["sonar"].decode_errors >= son0 + 2, WAIT_S), \
            (hw.health()["sonar"].decode_errors - son0, hw.health()["sonar"].detail)
        ticks0, beams0 = ticks[0], engine.sonar_beams
        dvl_reports0 = veh.dvl_ensembles
        # the loop goes on: ticks, beams and DVL reports keep coming, every link fresh, armed
        assert wait_for(lambda: ticks[0] >= ticks0 + 50 and engine.sonar_beams >= beams0 + 20
                        and veh.dvl_ensembles >= dvl_reports0 + 5, WAIT_S)
        assert wait_for(lambda: all(not h.stale and h.connected for h in hw.health().values()), WAIT_S)
        # SEARCHING, or SERVOING once the Ping360's sweeps found the tank's wall: no FAILSAFE
        assert engine.mode in (SEARCHING, SERVOING) and engine.armed and veh.mav.armed
        # the depth held within 0.1 m of z_d (waited on: under CI's load the descent to z_d
        # may still be settling when the conditions above first hold; once read at that instant,
        # 0.114 m failed one CI run)
        assert wait_for(lambda: abs(engine.estimate.z - cfg.setpoint.z_d) < 0.1, WAIT_S), engine.estimate
        # the out-of-physics report reached the operator as a refusal naming the bound
        alerts = " | ".join(a["text"] for a in engine.alerts)
        assert "dvl:" in alerts and "3.75" in alerts, alerts


def test_a_1e300_oculus_ping_is_refused_and_the_running_core_keeps_controlling(tmp_path):
    """Issue 19 point 2, against a running core: while it servos, the virtual Oculus serves one
    ping with rangeResolution 1e300 (on main then: OverflowError, the core exits 1). The ping is
    refused naming it and the bound, counted as one decode error, and the loop goes on ticking
    and servoing on the next pings; the autopilot stays armed (its own failsafe never fired)."""
    veh = VirtualVehicle("paper-calm", tmp_path / "dev", gcs_port=None).start()
    poison = threading.Event()
    poisoned: list[int] = []
    encode = veh.sonar.encode

    def encode_one_poisoned(frame):  # in the vehicle's thread: the byte stream stays whole
        msg = encode(frame)
        if poison.is_set() and not poisoned:
            b = bytearray(msg)
            assert O.decode_simple_ping(b).range_resolution > 0  # v1: rangeResolution at 98
            struct.pack_into("<d", b, 98, 1e300)
            poisoned.append(O.decode_simple_ping(b).ping_id)
            msg = bytes(b)
        return msg
    veh.sonar.encode = encode_one_poisoned
    with running_core(veh, tmp_path) as (engine, hw, cfg, ticks):
        assert wait_for(lambda: engine.mode == SERVOING and engine.fixes_accepted >= 2, WAIT_S), engine.mode
        errors0 = hw.health()["sonar"].decode_errors
        poison.set()
        want = "sonar: refused Oculus ping {}: rangeResolution: 1e+300 is out of bounds [0.0001, 1] m"
        assert wait_for(lambda: poisoned and any(a["text"].startswith(want.format(poisoned[0]))
                                                 for a in list(engine.alerts)), WAIT_S), list(engine.alerts)[-3:]
        ticks0, fixes0 = ticks[0], engine.fixes_accepted
        # the loop goes on: more ticks, fixes from the next pings, still servoing and armed
        assert wait_for(lambda: engine.fixes_accepted >= fixes0 + 2 and ticks[0] >= ticks0 + 20, WAIT_S)
        assert engine.mode == SERVOING and hw.armed and veh.mav.armed
        assert any(abs(x) > 0 for x in engine.tau)
        h = hw.health()["sonar"]
        assert h.decode_errors == errors0 + 1 and "rangeResolution: 1e+300" in h.detail
        assert hw.devices["sonar"].refused == 1
