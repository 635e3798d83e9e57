"""The autopilot link's faults are not disarms (review 16, findings 1, 5 and 6).

* A gap in the vehicle's HEARTBEAT is no news, not a disarm: neutral thrust while it lasts, the
  operator's arm kept, the reason naming it, the flight resumed when the heartbeat comes back
  armed within ``LINK_FAULT_RESUME_S``; the core's own arm is never "another station's".
  Flown tick by tick (the engine's calm and quiet ticks on, as on a vehicle) in a 0.1 m/s
  current into the wall, gaps of 2 s and 10 s (the simulator has no heartbeat: the gap is
  modelled on the link, its fault computed by the HardwareLink's own ``autopilot_fault``), and
  over the real MAVLink with the virtual vehicle's heartbeat withheld (its fault injection).
* A COMMAND_ACK is taken only from the component commanded, addressed to this GCS or to all
  (real pymavlink over UDP on loopback): a foreign one during arm and disarm is not an answer.
* The heartbeat withheld over MAVLink, the ATTITUDE still sent (the vehicle hears the core):
  the engine keeps clear of the wall on the sonar through it (session 18), MANUAL_CONTROL
  passed, and the flight resumes.
* The autopilot's flight mode switched mid-flight (the virtual vehicle's fault injection: a
  heartbeat in STABILIZE) is a link fault: neutral MANUAL_CONTROL, a reason naming the mode;
  switched back, the flight resumes.
"""
from __future__ import annotations

import dataclasses
import math
import threading

import numpy as np
import pytest

from core.drivers import LinkError
from core.drivers.mavlink import MavlinkAutopilot, mavlink, mavlink2_connection
from core.engine import DISARMED, FOREIGN_ARM_REASON, SEARCHING, SERVOING, Engine
from core.engine.config import (CORE_ARM_REASON, LINK_FAULT_PREFIX, LINK_FAULT_RESUME_S,
                                LINK_FAULT_RESUMES)
from core.hwlink import autopilot_fault
from sim.scenario import build, load_scenario

from helpers import LoopCommands, free_udp_port, wait_for

#: 0.1 m/s towards the wall (the default wall faces north; the vehicle starts south of it)
CURRENT = {"speed_mps": 0.1, "direction_deg": 0.0}
STALE_S = 3.0   # the driver's heartbeat_timeout_s


class HeartbeatGap:
    """The simulator's link with the autopilot's heartbeat withheld from ``t0`` for ``gap`` s
    (the autopilot itself armed throughout): the link reads as the HardwareLink does --
    ``armed`` only on a fresh heartbeat, ``fault`` from :func:`core.hwlink.autopilot_fault`,
    ``armed_by_core`` after the core's arm -- and thrust is neutral while not armed."""

    def __init__(self, link, t0: float, gap: float) -> None:
        self._l, self.t0, self.gap = link, t0, gap
        self.armed_by_core = False

    def __getattr__(self, name):
        return getattr(self._l, name)

    def _hb_age(self) -> float:
        t = self._l.now()
        if self.t0 - STALE_S <= t < self.t0 + self.gap:   # stale from t0 until the gap ends
            return t - (self.t0 - STALE_S)
        return 0.0

    @property
    def armed(self) -> bool:
        return self._l.armed and self._hb_age() <= STALE_S

    @property
    def fault(self):
        return autopilot_fault(self._l.armed, self._hb_age(), STALE_S, 1, "MANUAL", "MANUAL", math.inf)

    def arm(self) -> None:
        self._l.arm()
        self.armed_by_core = True

    def disarm(self) -> None:
        self._l.disarm()
        self.armed_by_core = False

    def send_tau(self, tau) -> None:
        self._l.send_tau(tau if self.armed else np.zeros(4))


def fly_gap(t0: float, gap: float, duration: float):
    sc = dataclasses.replace(load_scenario("paper-calm"), current=CURRENT)
    sim, link, cfg = build(sc, 1, "fix")
    hl = HeartbeatGap(link, t0, gap)
    eng = Engine(hl, cfg)
    assert eng.command({"op": "arm"})["ok"]
    rows, closest = [], math.inf
    for _ in range(int(round(duration / cfg.period_s))):
        link.advance(cfg.period_s)
        eng.tick()
        x = sim.wall_truth().x
        closest = min(closest, x)
        rows.append((eng.t, eng.mode, eng.mode_reason, eng.tau.copy(), sim.tau_command.copy(), x))
    return eng, rows, closest


@pytest.mark.parametrize("gap", [2.0, 10.0])
def test_a_heartbeat_gap_in_a_current_holds_neutral_names_it_and_the_flight_resumes(gap):
    t0 = 30.0
    eng, rows, closest = fly_gap(t0, gap, t0 + gap + 25.0)
    during = [r for r in rows if t0 + 0.05 < r[0] < t0 + gap - 0.05]
    assert during and all(m == DISARMED for _, m, _, _, _, _ in during), {r[1] for r in during}
    assert all(not tau.any() and not cmd.any() for _, _, _, tau, cmd, _ in during)   # neutral
    reasons = {r for _, _, r, _, _, _ in during}
    assert reasons == {f"{LINK_FAULT_PREFIX}autopilot heartbeat lost (none from sysid 1 for over 3 s; "
                       f"the last said armed): {LINK_FAULT_RESUMES}"}, reasons
    assert LINK_FAULT_RESUMES == ("neutral thrust; the flight resumes if the link reports armed "
                                  "again within 15 s of link faults in any 60 s")
    assert all(r not in (FOREIGN_ARM_REASON, CORE_ARM_REASON) for _, _, r, _, _, _ in rows)
    assert not any("must arm again" in r for _, _, r, _, _, _ in rows)
    after = [r for r in rows if r[0] >= t0 + gap]
    # resumed, the operator's arm kept: no new start (the fix since arming kept, review 17's
    # finding 4), the wall taken up at once
    assert after[0][1] == SERVOING and eng.mode_state.fix_since_arm
    assert eng.mode == SERVOING and eng.armed and eng.mode_state.operator_armed
    assert closest > 1.2, closest                          # pushed back off the wall: no contact
    assert rows[-1][5] > 2.0


def test_a_heartbeat_gap_beyond_the_bound_ends_the_arm_and_its_return_is_the_cores_own():
    t0, gap = 20.0, LINK_FAULT_RESUME_S + 3.0
    eng, rows, _ = fly_gap(t0, gap, t0 + gap + 1.0)
    end = [r for r in rows if "must arm again" in r[2]]
    assert end and end[0][0] == pytest.approx(t0 + LINK_FAULT_RESUME_S, abs=0.1)
    assert end[0][2].startswith(f"{LINK_FAULT_PREFIX}autopilot heartbeat lost") and \
        end[0][2].endswith(f"for over {LINK_FAULT_RESUME_S:g} s: the operator must arm again")
    # the heartbeat returns armed: this core's own arm, never another station's
    assert eng.mode == DISARMED and eng.mode_reason == CORE_ARM_REASON and not eng.armed
    assert all(r != FOREIGN_ARM_REASON for _, _, r, _, _, _ in rows)
    assert all(not tau.any() for t, _, _, tau, _, _ in rows if t > t0)


def test_a_heartbeat_that_says_disarmed_still_disarms():
    sc = dataclasses.replace(load_scenario("paper-calm"), current=CURRENT)
    sim, link, cfg = build(sc, 1, "fix")
    hl = HeartbeatGap(link, 1e9, 0.0)
    eng = Engine(hl, cfg)
    assert eng.command({"op": "arm"})["ok"]
    for _ in range(int(5.0 / cfg.period_s)):
        link.advance(cfg.period_s)
        eng.tick()
    sim.disarm()
    for _ in range(int(2.0 / cfg.period_s)):
        link.advance(cfg.period_s)
        eng.tick()
    assert eng.mode == DISARMED and not eng.mode_state.operator_armed
    assert eng.mode_reason == "link disarmed (the autopilot reports disarmed): the operator must arm again"


def test_autopilot_fault_names_the_cause():
    assert autopilot_fault(False, 99.0, 3.0, 1, "STABILIZE", "MANUAL", 5.0) is None   # disarmed
    assert autopilot_fault(True, 1.0, 3.0, 1, "MANUAL", "MANUAL", 5.0) is None
    why, lasted = autopilot_fault(True, 4.5, 3.0, 1, "MANUAL", "MANUAL", 5.0)
    assert why.startswith("autopilot heartbeat lost") and lasted == pytest.approx(1.5)
    assert autopilot_fault(True, 1.0, 3.0, 1, "DEPTH_HOLD", "MANUAL", 2.0) == \
        ("the autopilot is in DEPTH_HOLD mode, not MANUAL", 2.0)
    assert autopilot_fault(True, 1.0, 3.0, 1, "DEPTH_HOLD", "", 2.0) is None   # no mode asked


# ------------------------------------------------------------------------- COMMAND_ACK (5)
class Responder:
    """A vehicle (sysid 1, compid 1) on a raw pymavlink connection: heartbeats, and to each
    ARM_DISARM COMMAND_LONG the ACKs of ``acks`` (src compid, target_system,
    target_component), all ACCEPTED."""

    def __init__(self, port: int) -> None:
        self.conn = mavlink2_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
        self.acks: list[tuple[int, int, int]] = []
        self.commands = 0
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._loop, daemon=True)
        self._th.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            self.conn.mav.srcComponent = 1
            self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                         mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mavlink.SUB_MODE_MANUAL,
                                         mavlink.MAV_STATE_STANDBY)
            msg = self.conn.recv_match(type="COMMAND_LONG", blocking=True, timeout=0.1)
            if msg is None or msg.command != mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                continue
            self.commands += 1
            for comp, ts, tc in self.acks:
                self.conn.mav.srcComponent = comp
                self.conn.mav.command_ack_send(msg.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, ts, tc)

    def close(self) -> None:
        self._stop.set()
        self._th.join(1.0)
        self.conn.close()


FOREIGN_ACKS = [(191, 255, 190),   # a companion's (compid 191), to us
                (1, 254, 190),     # the autopilot's, to another ground station
                (1, 255, 191)]     # the autopilot's, to another component of sysid 255


@pytest.fixture
def responder():
    port = free_udp_port()
    ap = MavlinkAutopilot(f"udpin:127.0.0.1:{port}", ack_timeout_s=0.5)
    r = Responder(port)
    try:
        assert wait_for(lambda: ap.vehicle_seen, 3.0)
        yield ap, r
    finally:
        ap.close()
        r.close()


@pytest.mark.parametrize("what", ["arm", "disarm"])
def test_a_foreign_command_ack_is_no_answer(responder, what):
    ap, r = responder
    r.acks = list(FOREIGN_ACKS)
    with pytest.raises(LinkError, match=f"no COMMAND_ACK for {what}"):
        getattr(ap, what)()
    assert r.commands >= 1
    if what == "arm":
        assert not ap.armed_by_core and not ap.vehicle_armed
    # the autopilot's own ACK, to us or to all (MAVLink 1's, no target), is taken
    for target in ((255, 190), (0, 0)):
        r.acks = list(FOREIGN_ACKS) + [(1, *target)]
        getattr(ap, what)()
        assert ap.armed_by_core == (what == "arm")


# ------------------------------------------------------------------- over the virtual vehicle
@pytest.fixture
def vehicle_in_a_current(tmp_path):
    """The virtual vehicle (paper-calm, 0.1 m/s into the wall), the core's HardwareLink and
    engine ticking in real time (tests/test_arming.py's), each tick's (mode, reason, tau)."""
    from core.clock import run_realtime
    from core.hwlink import HardwareLink
    from sim.virtual import VirtualVehicle
    sc = tmp_path / "current.toml"
    sc.write_text(f"[current]\nspeed_mps = {CURRENT['speed_mps']}\n"
                  f"direction_deg = {CURRENT['direction_deg']}\n")
    veh = VirtualVehicle(str(sc), tmp_path / "dev", gcs_port=free_udp_port()).start()
    hw = HardwareLink(veh.write_linkfile(tmp_path / "link.toml"))
    eng = Engine(hw, veh.engine_config)
    ticks: list = []
    lock = threading.Lock()

    cmd = LoopCommands()

    def on_tick(e):
        cmd.serve(e)
        with lock:
            ticks.append((e.mode, e.mode_reason, e.tau.copy()))

    stop = threading.Event()
    died: list = []

    def run() -> None:
        try:
            run_realtime(eng, hw, stop=stop, on_tick=on_tick)
        except BaseException as exc:  # noqa: BLE001 - said by the test, not lost in the thread
            died.append(exc)

    th = threading.Thread(target=run, daemon=True)
    try:
        assert wait_for(lambda: all(not h.stale for h in hw.health().values()), 10.0), hw.health()
        th.start()
        assert wait_for(lambda: len(ticks) > 10 or died, 60.0) and not died, died  # warmed
        yield veh, hw, eng, ticks, lock, cmd
    finally:
        stop.set()
        th.join(2.0)
        hw.close()
        veh.close()


def test_a_mode_switched_mid_flight_is_a_link_fault_and_switched_back_the_flight_resumes(
        vehicle_in_a_current):
    from core.drivers.mavlink import NEUTRAL
    veh, hw, eng, ticks, lock, cmd = vehicle_in_a_current
    assert cmd({"op": "arm"})["ok"]
    assert wait_for(lambda: eng.armed and np.any(veh.mav.tau()), 5.0)
    veh.mav.inject_mode("STABILIZE")     # another station, or ArduSub's own failsafe
    want = f"{LINK_FAULT_PREFIX}the autopilot is in STABILIZE mode, not MANUAL: neutral thrust"
    assert wait_for(lambda: eng.mode_reason.startswith(want), 3.0), eng.mode_reason
    assert eng.mode == DISARMED and eng.mode_state.operator_armed and not hw.armed
    assert wait_for(lambda: veh.mav.manual == NEUTRAL, 2.0), veh.mav.manual
    with lock:
        n = len(ticks)
    assert wait_for(lambda: len(ticks) > n + 25, 3.0)
    with lock:
        assert all(m == DISARMED and not tau.any() for m, _, tau in ticks[n:])
    veh.mav.inject_mode("MANUAL")
    assert wait_for(lambda: eng.armed and eng.mode in (SEARCHING, SERVOING) and np.any(veh.mav.tau()),
                    5.0), (eng.mode, eng.mode_reason)
    with lock:
        assert all(r not in (FOREIGN_ARM_REASON, CORE_ARM_REASON) for _, r, _ in ticks)


def test_late_attitude_copies_in_a_current_keep_the_arm_and_the_flight(vehicle_in_a_current):
    """Review 20, finding 1: one ATTITUDE 1.5 s behind the stream (a second route's copy, a
    replay) was read as an autopilot reboot: the core disarmed while the vehicle stayed armed
    and a 0.1 m/s current set it onto the wall (sonar clearance 0.038 m, 378 contact ticks in
    60 s). Over real MAVLink, one copy then three in a row: ignored and counted, the flight
    goes on, no arm-ending reason."""
    veh, hw, eng, ticks, lock, cmd = vehicle_in_a_current
    assert cmd({"op": "arm"})["ok"]
    assert wait_for(lambda: eng.armed and eng.mode == SERVOING and np.any(veh.mav.tau()), 10.0)
    ap = hw.autopilot
    veh.mav.inject_late_attitude(1.5)
    veh.mav.inject_late_attitude(2.5, copies=3)
    assert wait_for(lambda: ap.ignored.get("late", 0) == 4, 3.0), ap.ignored
    with lock:
        n = len(ticks)
    assert wait_for(lambda: len(ticks) > n + 25, 3.0)
    with lock:
        after = ticks[n:]
    assert all(m == SERVOING and tau.any() for m, _, tau in after), after[:3]
    assert eng.armed and veh.mav.armed and hw.armed
    with lock:
        reasons = {r for _, r, _ in ticks}
    ended = [r for r in reasons if r in (FOREIGN_ARM_REASON, CORE_ARM_REASON) or "must arm again" in r]
    assert not ended, (ended, veh.mav.events)


def test_a_heartbeat_gap_over_mavlink_keeps_clear_on_the_sonar_and_the_flight_resumes(
        vehicle_in_a_current):
    """The virtual vehicle's heartbeat withheld, its ATTITUDE still sent (a one-way loss: it
    hears the core): the HardwareLink's ``takes_commands``, and the engine keeps clear of the
    wall on the sonar (FAILSAFE, session 18: before, neutral MANUAL_CONTROL while a 0.1 m/s
    current set it in), MANUAL_CONTROL passed; the heartbeat back, the flight resumes."""
    from core.drivers.mavlink import NEUTRAL
    from core.engine import FAILSAFE
    veh, hw, eng, ticks, lock, cmd = vehicle_in_a_current
    assert cmd({"op": "arm"})["ok"]
    assert wait_for(lambda: eng.armed and eng.mode == SERVOING and np.any(veh.mav.tau()), 10.0)
    veh.mav.inject_heartbeat_gap(6.0)
    want = f"{LINK_FAULT_PREFIX}autopilot heartbeat lost"
    assert wait_for(lambda: eng.mode_reason.startswith(want), 5.0), eng.mode_reason
    assert eng.mode == FAILSAFE and eng.mode_state.failsafe.link_fault, eng.mode_reason
    assert "keeping clear of the wall on the sonar while the autopilot's attitude arrives" \
        in eng.mode_reason and eng.mode_state.operator_armed and hw.fault is not None
    assert hw.takes_commands and not hw.armed
    assert wait_for(lambda: veh.mav.manual != NEUTRAL, 2.0), veh.mav.manual   # thrust passed
    assert veh.mav.armed     # the vehicle never disarmed
    assert wait_for(lambda: eng.armed and eng.mode in (SEARCHING, SERVOING), 8.0), (eng.mode, eng.mode_reason)
    with lock:
        reasons = {r for _, r, _ in ticks}
    ended = [r for r in reasons if r in (FOREIGN_ARM_REASON, CORE_ARM_REASON) or "must arm again" in r]
    assert not ended, (ended, veh.mav.events)


def test_the_attitude_lost_too_ends_the_keep_clear_with_neutral_thrust_and_its_return_restores_it(
        vehicle_in_a_current):
    """The heartbeat withheld (the engine keeping clear on the sonar, MANUAL_CONTROL passed),
    then the ATTITUDE too: the evidence that the vehicle hears the core is gone
    (``takes_commands`` False once the ATTITUDE is 1 s stale), so neutral MANUAL_CONTROL and no
    thrust from the engine, the reason naming the heartbeat; the ATTITUDE back, the keep-clear
    again; the heartbeat back, the flight resumes. In a 0.1 m/s current into the wall, over real
    MAVLink (the virtual vehicle's fault injection)."""
    from core.drivers.mavlink import NEUTRAL
    from core.engine import FAILSAFE
    veh, hw, eng, ticks, lock, cmd = vehicle_in_a_current
    with pytest.raises(ValueError, match="no such periodic message ATTITUDES"):
        veh.mav.inject_gap(1.0, ("ATTITUDES",))       # named, nothing withheld
    assert not veh.mav.quiet_until
    assert cmd({"op": "arm"})["ok"]
    assert wait_for(lambda: eng.armed and eng.mode == SERVOING and np.any(veh.mav.tau()), 10.0)
    veh.mav.inject_gap(12.0, ("HEARTBEAT",))
    keeping = "keeping clear of the wall on the sonar while the autopilot's attitude arrives"
    assert wait_for(lambda: keeping in eng.mode_reason, 6.0), eng.mode_reason
    assert wait_for(lambda: veh.mav.manual != NEUTRAL, 2.0), veh.mav.manual
    veh.mav.inject_gap(3.0, ("ATTITUDE",))
    assert wait_for(lambda: not hw.takes_commands, 3.0), hw.health()["attitude"]
    assert wait_for(lambda: veh.mav.manual == NEUTRAL and keeping not in eng.mode_reason, 2.0), \
        (veh.mav.manual, eng.mode, eng.mode_reason)
    assert eng.mode_reason.startswith(f"{LINK_FAULT_PREFIX}autopilot heartbeat lost"), eng.mode_reason
    with lock:
        n = len(ticks)
    assert wait_for(lambda: len(ticks) > n + 10, 3.0)
    with lock:
        quiet = ticks[n:n + 10]
    assert all(not tau.any() or m == FAILSAFE and keeping not in r for m, r, tau in quiet), quiet
    assert veh.mav.manual == NEUTRAL and eng.mode_state.operator_armed and veh.mav.armed
    # the ATTITUDE back (the heartbeat still lost): the keep-clear again, thrust passed
    assert wait_for(lambda: hw.takes_commands and keeping in eng.mode_reason, 4.0), eng.mode_reason
    assert wait_for(lambda: veh.mav.manual != NEUTRAL, 2.0), veh.mav.manual
    assert wait_for(lambda: eng.armed and eng.mode in (SEARCHING, SERVOING), 12.0), (eng.mode, eng.mode_reason)
    with lock:
        reasons = {r for _, r, _ in ticks}
    ended = [r for r in reasons if r in (FOREIGN_ARM_REASON, CORE_ARM_REASON) or "must arm again" in r]
    assert not ended, (ended, veh.mav.events)

