"""The core arms only on its operator's command (issue 19, item 5): the autopilot's armed
flag is a precondition, never a trigger. A vehicle armed from elsewhere (a pilot in
QGroundControl, a spoofed heartbeat) leaves the core DISARMED with zero thrust and a reason;
the autopilot reporting disarmed ends the operator's arm, and a later heartbeat saying
armed does not resume it. Each run has a 0.2 m/s current setting the vehicle onto the wall
(the disturbance of every safety test): a core that thrusted would be seen doing so.

On the simulator (lockstep, the autopilot's flag flipped by hand as a ground station or a
spoofer would) and with real MAVLink: spoofed HEARTBEATs (sysid 1, compid 1) sent into the
virtual vehicle's ground-station port (dropped there, as ArduPilot drops its own ids) and
straight at the core's port, and a ground station (255, 230) arming the vehicle.
"""
from __future__ import annotations

import dataclasses
import math
import threading
import time

import numpy as np
import pytest

from core.clock import run_realtime
from core.engine import DISARMED, FOREIGN_ARM_REASON, SEARCHING, SERVOING, Engine
from sim.scenario import build, load_scenario

from helpers import LoopCommands, free_udp_port, wait_for

#: the current towards the wall (the default wall faces north; the vehicle starts south of it)
CURRENT = {"speed_mps": 0.2, "direction_deg": 0.0}


def make(seed: int = 1):
    sc = dataclasses.replace(load_scenario("paper-calm"), current=CURRENT)
    sim, link, cfg = build(sc, seed)
    return sim, link, Engine(link, cfg)


def tick_for(eng, link, seconds: float, each=None) -> list[tuple[str, str, np.ndarray]]:
    """Lockstep ticks for ``seconds`` of simulated time; (mode, reason, tau) of each."""
    out = []
    for _ in range(int(round(seconds / eng.config.period_s))):
        if each is not None:
            each(eng.t)
        link.advance(eng.config.period_s)
        eng.tick()
        out.append((eng.mode, eng.mode_reason, eng.tau.copy()))
    return out


def test_vehicle_armed_by_another_station_leaves_the_core_disarmed_with_zero_thrust():
    sim, link, eng = make()
    eng.tick()
    sim.arm()  # the autopilot armed, not by the core's operator (a pilot in QGroundControl)
    x0 = sim.wall_truth().x
    ticks = tick_for(eng, link, 5.0)
    assert all(m == DISARMED for m, _, _ in ticks)
    assert all(not tau.any() for _, _, tau in ticks)          # zero thrust at every tick
    assert not sim.tau_command.any()
    assert eng.mode_reason == FOREIGN_ARM_REASON and not eng.armed
    tel = eng.telemetry()
    assert tel["armed"] is False and tel["vehicle_armed"] is True   # the console shows it apart
    assert [a["text"] for a in eng.alerts if a["level"] == "warning"].count(FOREIGN_ARM_REASON) == 1
    assert sim.wall_truth().x < x0 - 0.3   # the current sets it onto the wall: nothing held it
    # the operator's arm still works, from there: station keeping thrusts against the current
    ack = eng.command({"op": "arm"})
    assert ack["ok"] and ack["applied"] == {"armed": True, "mode": SEARCHING}
    ticks = tick_for(eng, link, 3.0)
    assert eng.armed and any(tau.any() for _, _, tau in ticks)
    assert "vehicle_armed" not in eng.telemetry()   # the recorded telemetry layout otherwise


def test_autopilot_disarm_ends_the_operators_arm_and_armed_heartbeats_never_resume_it():
    """As issue 19 measured: heartbeats flipping armed/disarmed about 3 times a second for
    10 s. The first disarmed one ends the operator's arm; none of the ~15 armed ones after it
    resumes thrust or leaves DISARMED."""
    sim, link, eng = make()
    assert eng.command({"op": "arm"})["ok"]
    tick_for(eng, link, 20.0)
    assert eng.mode in (SEARCHING, SERVOING) and eng.tau.any()
    sim.disarm()  # the autopilot reports disarmed (its own failsafe, a ground station, a spoof)

    def flip(t: float) -> None:     # armed for 0.17 s of every 0.33 s
        (sim.arm if (t % 0.33) < 0.17 else sim.disarm)()

    ticks = tick_for(eng, link, 10.0, each=flip)
    assert all(m == DISARMED for m, _, _ in ticks), {m for m, _, _ in ticks}
    assert all(not tau.any() for _, _, tau in ticks)
    assert ticks[0][1] == "link disarmed (the autopilot reports disarmed): the operator must arm again"
    assert any(r == FOREIGN_ARM_REASON for _, r, _ in ticks)   # the armed ones were seen
    assert not eng.armed
    # it takes the operator: arm again
    sim.disarm()
    assert eng.command({"op": "arm"})["ok"] and eng.mode == SEARCHING


@pytest.mark.parametrize("op", ["disarm", "stop"])
def test_disarm_and_stop_end_the_operators_arm_whatever_the_autopilot_says(op):
    sim, link, eng = make()
    assert eng.command({"op": "arm"})["ok"]
    tick_for(eng, link, 2.0)
    assert eng.command({"op": op})["ok"]
    sim.arm()  # a heartbeat still (or again) says armed
    ticks = tick_for(eng, link, 2.0)
    assert not eng.armed and all(not tau.any() for _, _, tau in ticks)
    assert eng.mode == (DISARMED if op == "disarm" else "FAILSAFE")


# ------------------------------------------------------------------------------ real MAVLink
@pytest.fixture
def vehicle_in_a_current(tmp_path, request):
    """The virtual vehicle (paper-calm with the current) with a ground-station port, the
    core's HardwareLink and engine ticking in real time, each tick's (mode, tau) kept; its
    JS_GAIN_DEFAULT the test's (indirect) parameter, else 1.0."""
    from core.hwlink import HardwareLink
    from sim.virtual import VirtualVehicle
    sc = tmp_path / "current.toml"
    sc.write_text(f"[current]\nspeed_mps = {CURRENT['speed_mps']}\n"
                  f"direction_deg = {CURRENT['direction_deg']}\n")
    port = free_udp_port()
    veh = VirtualVehicle(str(sc), tmp_path / "dev", gcs_port=port,
                         js_gain=getattr(request, "param", 1.0)).start()
    hw = HardwareLink(veh.write_linkfile(tmp_path / "link.toml"))
    eng = Engine(hw, veh.engine_config)
    ticks: list[tuple[str, str, np.ndarray]] = []
    lock = threading.Lock()

    cmd = LoopCommands()

    def on_tick(e):
        cmd.serve(e)
        with lock:
            ticks.append((e.mode, e.mode_reason, e.tau.copy()))

    stop = threading.Event()
    th = threading.Thread(target=run_realtime, args=(eng, hw), kwargs={"stop": stop, "on_tick": on_tick},
                          daemon=True)
    try:
        assert wait_for(lambda: all(not h.stale for h in hw.health().values()), 10.0), hw.health()
        th.start()
        # the engine's kernels loaded (run_realtime's warm_engine) and ticking: under load that
        # took seconds, eating into the spoof's window
        assert wait_for(lambda: len(ticks) >= 10, 60.0), "the core did not start ticking"
        yield veh, hw, eng, ticks, lock, port, cmd
    finally:
        stop.set()
        th.join(2.0)
        hw.close()
        veh.close()


def _spoof(conn, seconds: float = math.inf, stop: threading.Event | None = None,
           sent: list | None = None) -> int:
    """HEARTBEATs as the vehicle's (its sysid 1, compid 1 set on ``conn``), armed, disarmed,
    armed ... at 6 Hz for ``seconds`` or until ``stop`` is set; how many were sent (also
    kept in ``sent[0]`` as they go)."""
    from core.drivers.mavlink import mavlink
    base = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
    stop = stop or threading.Event()
    sent = sent if sent is not None else [0]
    t_end, k = time.monotonic() + seconds, 0
    while time.monotonic() < t_end and not stop.is_set():
        flag = mavlink.MAV_MODE_FLAG_SAFETY_ARMED if k % 2 == 0 else 0
        conn.mav.heartbeat_send(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                base | flag, mavlink.SUB_MODE_MANUAL, mavlink.MAV_STATE_ACTIVE)
        k += 1
        sent[0] = k
        stop.wait(1 / 6)
    return k


def _spoof_while_ticking(conn, ticks, lock, *, min_ticks: int = 150, min_sent: int = 24,
                         timeout_s: float = 60.0) -> list:
    """Spoof (:func:`_spoof`) from a thread until the core has ticked ``min_ticks`` times and
    ``min_sent`` spoofed heartbeats (half of them "armed") have gone out, and it has read one
    as armed (FOREIGN_ARM_REASON; waited on, not a window of time); the ticks seen meanwhile."""
    with lock:
        k0 = len(ticks)
    stop, sent = threading.Event(), [0]
    th = threading.Thread(target=_spoof, args=(conn,), kwargs={"stop": stop, "sent": sent}, daemon=True)
    th.start()

    def enough() -> bool:
        with lock:
            seen = ticks[k0:]
        return (len(seen) >= min_ticks and sent[0] >= min_sent
                and any(r == FOREIGN_ARM_REASON for _, r, _ in seen))

    try:
        done = wait_for(enough, timeout_s)
    finally:
        stop.set()
        th.join(2.0)
    with lock:
        seen = ticks[k0:]
    assert done, (len(seen), sent[0], {(m, r) for m, r, _ in seen})
    return seen


def test_spoofed_armed_heartbeats_through_the_gcs_port_never_arm_the_core(vehicle_in_a_current):
    """Issue 19's attack, twice: into the vehicle's ground-station port (the vehicle drops its
    own ids, as ArduPilot's routing does, so they never reach the core), then straight at the
    core's port (a router that forwards everything, or a sender on the tether's network):
    the core sees "armed" heartbeats flipping, and stays DISARMED at zero thrust, saying why."""
    from core.drivers.mavlink import NEUTRAL, mavlink2_connection
    veh, hw, eng, ticks, lock, port, cmd = vehicle_in_a_current
    spoof = mavlink2_connection(f"udpin:127.0.0.1:{port}", source_system=1, source_component=1)
    direct = mavlink2_connection(f"udpout:127.0.0.1:{veh.mav_port}", source_system=1, source_component=1)
    try:
        assert spoof.wait_heartbeat(timeout=5) is not None  # the vehicle's: now it knows where to send
        n = _spoof(spoof, 2.0)
        assert wait_for(lambda: veh.mav.own_dropped >= n - 1, 10.0), (veh.mav.own_dropped, n)
        with lock:
            seen = list(ticks)
        assert all(not tau.any() for _, _, tau in seen)   # thrust first: a failure says both
        assert all(m == DISARMED for m, _, _ in seen), {(m, r) for m, r, _ in seen}
        assert all(r != FOREIGN_ARM_REASON for _, r, _ in seen)   # none reached the core
        # straight at the core's port until it has read the spoofed "armed" and ticked on
        seen = _spoof_while_ticking(direct, ticks, lock)
        assert all(not tau.any() for _, _, tau in seen), [tau for _, _, tau in seen if tau.any()][:3]
        assert all(m == DISARMED for m, _, _ in seen), {(m, r) for m, r, _ in seen}
        # the spoofed "armed" reached the core and was refused, said so
        assert any(a["text"] == FOREIGN_ARM_REASON for a in eng.alerts)
        assert not veh.mav.armed and veh.mav.manual == NEUTRAL
        assert not veh.simulator.tau_command.any()
    finally:
        spoof.close()
        direct.close()


@pytest.mark.parametrize("armed", [False, True], ids=["disarmed", "armed"])
def test_hostile_datagrams_straight_at_the_cores_port_change_no_mode(vehicle_in_a_current, armed):
    """Garbage, a frame cut short, a bad CRC, an unknown message id and another system's
    "armed" heartbeat, each from a new sender, between the vehicle's stream, the vehicle in
    the current: counted and alerted, never a "link error" FAILSAFE (one such datagram
    arriving during a send latched it: the RuntimeError of pymavlink's udpin client set).
    Disarmed: DISARMED at zero thrust throughout; armed: it keeps station against the
    current, thrusting, in the mode it was in."""
    from core.drivers.mavlink import LINK_DEVICE
    from test_mavlink_link_errors import send_hostile
    veh, hw, eng, ticks, lock, port, cmd = vehicle_in_a_current
    ap = hw.autopilot
    if armed:
        assert cmd({"op": "arm"})["ok"]
        assert wait_for(lambda: eng.armed and np.any(eng.tau) and np.any(veh.mav.tau()), 10.0)
    with lock:
        k0 = len(ticks)
    sent = send_hostile(veh.mav_port, rounds=5)
    assert wait_for(lambda: ap.link_errors >= sent["errors"] and ap.ignored.get("foreign", 0) >= 5
                    and ap.ignored.get("unknown", 0) >= 5, 10.0), (ap.link_errors, ap.ignored)
    with lock:
        k1 = len(ticks)
    assert wait_for(lambda: len(ticks) >= k1 + 100, 30.0)   # two seconds of ticks after them
    with lock:
        seen = ticks[k0:]
    modes = {(m, r) for m, r, _ in seen}
    if armed:   # thrust all along, in its armed mode, the vehicle still armed by the core
        assert sum(tau.any() for _, _, tau in seen) >= 0.9 * len(seen), modes
        assert all(m in (SEARCHING, SERVOING) for m, _, _ in seen), modes
        assert eng.armed and ap.armed and veh.mav.armed and np.any(veh.mav.tau())
    else:
        assert all(not tau.any() for _, _, tau in seen), modes
        assert all(m == DISARMED for m, _, _ in seen), modes
        assert not veh.mav.armed and not veh.simulator.tau_command.any()
    assert not any(r.startswith("link error") for _, r in modes)
    # counted where the console shows the link's health, alerted in words
    links = eng.telemetry()["links"]
    assert links["thrusters"]["decode_errors"] == ap.link_errors >= sent["errors"]
    texts = [a["text"] for a in eng.alerts if a["text"].startswith(f"{LINK_DEVICE}: refused ")]
    assert texts and ("bad frame: " in texts[0] or "receive: " in texts[0]), texts
    assert all(t.endswith(" refused since the last alert)") for t in texts[1:]), texts   # rate-limited


def test_vehicle_armed_from_a_ground_station_leaves_the_core_disarmed_then_the_operator_arms(
        vehicle_in_a_current):
    from core.drivers.mavlink import NEUTRAL, mavlink, mavlink2_connection
    veh, hw, eng, ticks, lock, port, cmd = vehicle_in_a_current
    gcs = mavlink2_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=230)
    try:
        assert gcs.wait_heartbeat(timeout=5) is not None
        gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert wait_for(lambda: veh.mav.armed and hw.armed, 3.0)
        assert wait_for(lambda: eng.mode_reason == FOREIGN_ARM_REASON, 2.0), eng.mode_reason
        with lock:
            n = len(ticks)
        assert wait_for(lambda: len(ticks) > n + 50, 3.0)  # a second more, armed from QGC
        with lock:
            after = ticks[n:]
        assert all(m == DISARMED and not tau.any() for m, _, tau in after)
        # the core's MANUAL_CONTROL is neutral: the vehicle, armed, produces no thrust from it
        assert veh.mav.manual == NEUTRAL and not np.any(veh.mav.tau())
        # the operator's arm works (the vehicle is armed already: ArduSub ACKs it)
        ack = cmd({"op": "arm"})
        assert ack["ok"], ack
        assert wait_for(lambda: eng.armed and np.any(eng.tau) and np.any(veh.mav.tau()), 5.0)
        # the ground station disarms it: the core is disarmed and stays so when it re-arms
        gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
        assert wait_for(lambda: eng.mode == DISARMED and not eng.armed, 3.0), eng.mode
        gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert wait_for(lambda: eng.mode_reason == FOREIGN_ARM_REASON, 3.0), eng.mode_reason
        with lock:
            n = len(ticks)
        assert wait_for(lambda: len(ticks) > n + 50, 3.0)
        with lock:
            assert all(m == DISARMED and not tau.any() for m, _, tau in ticks[n:])
        assert math.isfinite(eng.t)
    finally:
        gcs.close()


@pytest.mark.parametrize("vehicle_in_a_current", [0.5], indirect=True)
def test_arm_refused_when_the_pilot_gain_leaves_half_the_laws_thrust(vehicle_in_a_current):
    """Review 20, finding 5: the link file's full scale equal to the law's box (40, 20, 40, 8)
    at ArduSub's default JS_GAIN_DEFAULT 0.5 delivers half of it: the law, its integrators, the
    surge monitor and the evasions would count on thrust that never arrives. The arm is refused
    before anything is sent, each short axis named with the fix; nothing changed (DISARMED,
    the vehicle disarmed, zero thrust) while a 0.2 m/s current sets it in."""
    veh, hw, eng, ticks, lock, port, cmd = vehicle_in_a_current
    got = cmd({"op": "arm"})
    assert not got["ok"], got
    assert got["error"] == (
        "cannot arm: the vehicle cannot deliver the law's thrust (tau_max): X at most 20.0 of "
        "40.0 N (X_full 40); Y at most 10.0 of 20.0 N (Y_full 20); Z at most 20.0 of 40.0 N "
        "(Z_full 40); N at most 4.0 of 8.0 N m (N_full 8), at JS_GAIN_DEFAULT 0.5: set "
        "JS_GAIN_DEFAULT (and JS_GAIN_MAX) to 1.0 on the vehicle, or the link file's full scale "
        "to the force it gives at full stick at gain 1, or lower the model's tau_max to what it "
        "delivers; nothing changed"), got["error"]
    with lock:
        n = len(ticks)
    assert wait_for(lambda: len(ticks) > n + 20, 3.0)
    with lock:
        assert all(m == DISARMED and not tau.any() for m, _, tau in ticks[n:])
    assert not eng.mode_state.operator_armed and not veh.mav.armed and not hw.armed
    assert not veh.mav.tau().any()


def test_a_recording_begun_while_armed_replays_armed(tmp_path):
    """The console's record key mid-run: the recording holds no arm command (the operator
    armed before it began). The replay arms its engine as the recorded core was; without
    that, an engine that arms only on its operator's command would replay DISARMED."""
    from tools.replay import load_inputs, replay
    from core.recording.writer import McapRecorder
    sim, link, eng = make()
    assert eng.command({"op": "arm"})["ok"]
    tick_for(eng, link, 5.0)
    path = tmp_path / "mid.mcap"
    rec = McapRecorder(path)
    eng.link, eng.recorder = rec.tap(eng.link), rec   # as the core's record command does
    rec.attach(eng, {"scenario": "paper-calm", "seed": 1})
    recorded = [m for m, _, _ in tick_for(eng, eng.link, 10.0)]
    rec.close()
    assert DISARMED not in recorded and SERVOING in recorded
    rep = replay(load_inputs(path))
    replayed = [t["mode"] for t in rep["series"]["replayed"]]
    assert len(replayed) == len(recorded) and DISARMED not in replayed and SERVOING in replayed
