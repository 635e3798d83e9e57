"""Engine on the real simulator through SimLink: modes, failsafes, commands, telemetry, clocks."""
from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import tomllib

import numpy as np
import pytest

from core.clock import run_lockstep, run_realtime
from core.engine import Engine, EngineConfig
from core.messages import DvlSample
from helpers import FakeClock
from sim.scenario import build, load_scenario

TELEMETRY_KEYS = {"t", "mode", "mode_reason", "armed", "estimate", "fix", "setpoint", "gains",
                  "detector", "errors", "tau", "tau_max", "saturated", "loop", "links", "alerts",
                  "frame_id", "fixes_accepted", "fixes_rejected", "truth"}


def make(seed: int = 1, scenario: str = "paper-calm"):
    sim, link, cfg = build(load_scenario(scenario), seed)
    truth = lambda: {"x": sim.wall_truth().x, "psi_deg": math.degrees(sim.wall_truth().psi), "z": float(sim.eta[2])}
    return sim, link, Engine(link, cfg, truth=truth)


def run_until(eng, link, pred, t_max: float) -> float:
    """Tick in lockstep until ``pred(eng)`` or ``t_max``; returns the time it became true."""
    while eng.t < t_max:
        link.advance(eng.config.period_s)
        eng.tick()
        if pred(eng):
            return eng.t
    raise AssertionError(f"condition not reached by {t_max} s (mode {eng.mode}: {eng.mode_reason})")


class LinkProxy:
    """The real SimLink under a wrapper that changes what its ``poll`` hands over; everything
    else is the link's own."""

    def __init__(self, link):
        self.link = link

    def __getattr__(self, name):   # (armed, now, advance, send_tau...: the link's own)
        return getattr(self.link, name)


class DvlDropout(LinkProxy):
    """The real SimLink with the DVL going silent between t_off and t_on (a cable pulled)."""

    def __init__(self, link, t_off: float, t_on: float = math.inf):
        super().__init__(link)
        self.t_off, self.t_on = t_off, t_on
        self.last_dvl_t = -math.inf

    def poll(self):
        out = [s for s in self.link.poll()
               if not (isinstance(s, DvlSample) and self.t_off <= s.t < self.t_on)]
        for s in out:
            if isinstance(s, DvlSample):
                self.last_dvl_t = s.t
        return out


def test_disarmed_engine_commands_zero_thrust_far_from_the_setpoint():
    sim, link, eng = make()
    run_lockstep(eng, link, 3.0)
    assert eng.mode == "DISARMED"
    assert eng.fixes_accepted >= 4  # detection and fusion run, the wall is 4 m away...
    assert abs(eng.estimate.x - 4.0) < 0.1
    np.testing.assert_array_equal(eng.tau, np.zeros(4))  # ...but no thrust
    np.testing.assert_array_equal(sim.thrust, np.zeros(4))
    assert np.linalg.norm(sim.nu) == 0.0


def test_arm_searches_then_servos_on_first_accepted_fix():
    sim, link, eng = make()
    ack = eng.command({"op": "arm"})
    assert ack == {"ok": True, "op": "arm", "applied": {"armed": True, "mode": "SEARCHING"}}
    link.advance(0.02)
    eng.tick()
    assert eng.mode == "SEARCHING"
    # before any fix: station keeping, depth 0.2 m < 0.75 m so push down, nothing in surge/sway
    assert eng.tau[2] > 5.0 and abs(eng.tau[0]) < 0.05 and abs(eng.tau[1]) < 0.05  # DVL noise only
    t_servo = run_until(eng, link, lambda e: e.mode == "SERVOING", 3.0)
    # first frame captured at t = 0, delivered after the 0.2 s sonar latency
    assert 0.2 <= t_servo <= 0.22 + 1e-9
    assert eng.mode_reason == "wall acquired"
    assert eng.tau[0] > 5.0  # 1.5 m too far: drive towards the wall


def test_lost_wall_after_timeout_then_reacquired():
    sim, link, eng = make()
    eng.command({"op": "arm"})
    run_lockstep(eng, link, 10.0)
    assert eng.mode == "SERVOING"
    # the operator cannot blind the sonar while it follows the wall (tried on the latest frame) ...
    assert "refused while SERVOING" in eng.command({"op": "set", "key": "threshold", "value": 255})["error"]
    eng.detector.update(threshold=255)   # ... so the sonar is blinded behind the commands' back
    last_fix_t = eng.last_fix.t if eng.last_fix.accepted else None
    t_lost = run_until(eng, link, lambda e: e.mode == "LOST WALL", 20.0)
    # lost when the last accepted fix (captured at <= 10 s) is 3 s old
    assert last_fix_t is not None and t_lost == pytest.approx(last_fix_t + 3.0, abs=0.03)
    assert "no accepted fix" in eng.mode_reason
    assert any("wall lost" in a["text"] for a in eng.alerts)
    run_lockstep(eng, link, 1.0)
    # station keeping: no surge/sway velocity demand, depth still held near 0.75 m
    assert abs(sim.eta[2] - 0.75) < 0.05
    assert eng.command({"op": "set", "key": "threshold", "value": 90})["ok"]
    run_until(eng, link, lambda e: e.mode == "SERVOING", t_lost + 5.0)
    assert eng.mode_reason == "wall reacquired"


def test_failsafe_when_dvl_goes_silent_is_latched_until_rearmed():
    sim, raw, _ = make()
    link = DvlDropout(raw, t_off=5.0, t_on=8.0)
    eng = Engine(link, EngineConfig(**{**_cfg_kwargs(raw)}))
    eng.command({"op": "arm"})
    t_fs = run_until(eng, link, lambda e: e.mode == "FAILSAFE", 8.0)
    # stale once the last DVL sample (just before 5 s) is nav_stale_timeout_s = 1 s old
    assert 4.7 < link.last_dvl_t < 5.0
    assert link.last_dvl_t + 1.0 < t_fs <= link.last_dvl_t + 1.0 + 0.02 + 1e-9  # first tick after
    assert eng.mode_reason.startswith("navigation stale: dvl")
    # the sonar still sees the wall: kept clear of it on the sonar, thrust on (zero thrust
    # only with the sonar gone too: tests/test_nav_failsafe.py)
    assert ": keeping clear of the wall on the sonar (a fix " in eng.mode_reason
    run_lockstep(eng, link, 0.1)
    assert eng.tau.any() and sim.tau_command.any()
    assert any(a["level"] == "alarm" and "FAILSAFE" in a["text"] for a in eng.alerts)
    assert any(a["text"].startswith("dvl stale") for a in eng.alerts)
    # refused while the DVL is still silent
    ack = eng.command({"op": "arm"})
    assert not ack["ok"] and "dvl" in ack["error"]
    run_lockstep(eng, link, 3.0)  # DVL back at 8 s: still latched
    assert eng.mode == "FAILSAFE"
    assert eng.command({"op": "arm"})["ok"]
    run_until(eng, link, lambda e: e.mode == "SERVOING", eng.t + 2.0)


def _cfg_kwargs(link):
    # the same configuration that build() produced for this scenario
    _, _, cfg = build(load_scenario("paper-calm"), 1)
    return {f: getattr(cfg, f) for f in cfg.__dataclass_fields__}


def test_link_closed_goes_failsafe_without_raising():
    sim, link, eng = make()
    eng.command({"op": "arm"})
    run_lockstep(eng, link, 2.0)
    link.close()
    for _ in range(40):
        eng.tick()  # must not raise although the link refuses commands now
    assert eng.mode in ("FAILSAFE", "DISARMED")
    assert not sim.armed
    np.testing.assert_array_equal(sim.tau_command, np.zeros(4))


def test_stop_zeroes_thrust_disarms_and_latches():
    sim, link, eng = make()
    eng.command({"op": "arm"})
    run_lockstep(eng, link, 3.0)
    assert np.abs(sim.thrust).max() > 1.0
    ack = eng.command({"op": "stop"})
    assert ack == {"ok": True, "op": "stop", "applied": {"armed": False, "mode": "FAILSAFE"}}
    run_lockstep(eng, link, 0.5)
    assert eng.mode == "FAILSAFE" and eng.mode_reason == "stop command"
    np.testing.assert_array_equal(sim.thrust, np.zeros(4))
    assert eng.command({"op": "arm"})["ok"]
    run_lockstep(eng, link, 0.1)
    assert eng.mode in ("SEARCHING", "SERVOING")


def test_set_commands_ack_what_was_applied_and_reject_bad_values_whole():
    sim, link, eng = make()
    assert eng.command({"op": "set", "key": "kx", "value": 0.8}) == {"ok": True, "op": "set", "key": "kx", "applied": 0.8}
    assert eng.follower.gains.kx == 0.8
    bad = eng.command({"op": "set", "key": "x_d", "value": "abc"})
    assert bad == {"ok": False, "op": "set", "key": "x_d", "error": "x_d: 'abc' is not a number"}
    bad = eng.command({"op": "set", "key": "x_d", "value": "3.1"})  # numbers are numbers
    assert bad == {"ok": False, "op": "set", "key": "x_d", "error": "x_d: '3.1' is not a number"}
    ack = eng.command({"op": "set", "key": "psi_d_deg", "value": 5})
    assert ack["ok"] and ack["applied"] == pytest.approx(5.0)
    assert eng.follower.setpoint.psi_d == pytest.approx(math.radians(5.0))
    # several at once: one bad value -> nothing applied
    ack = eng.command({"op": "set", "values": {"x_d": 3.0, "kz": 0.9, "ransac_iters": -4}})
    assert not ack["ok"] and "ransac_iters" in ack["error"]
    assert eng.follower.setpoint.x_d == 2.5 and eng.follower.gains.kz == 0.5
    ack = eng.command({"op": "set", "values": {"x_d": 3.0, "kz": 0.9, "ransac_iters": 100}})
    assert ack == {"ok": True, "op": "set", "applied": {"x_d": 3.0, "kz": 0.9, "ransac_iters": 100}}
    assert eng.detector.config.ransac_iters == 100
    unknown = eng.command({"op": "set", "key": "kq", "value": 1})
    assert not unknown["ok"] and unknown["error"].startswith("kq: unknown key")
    assert not eng.command({"op": "launch"})["ok"]
    out = eng.command({"op": "set", "key": "kr", "value": 1000})
    assert out["error"] == "kr: 1000 is out of bounds [0.01, 100]"


def test_revert_and_save_defaults(tmp_path):
    sim, link, eng = make()
    eng.command({"op": "set", "values": {"x_d": 3.0, "kx": 0.9}})
    assert eng.command({"op": "revert"})["applied"]["setpoint"]["x_d"] == 2.5
    assert eng.follower.gains.kx == 0.7
    eng.command({"op": "set", "values": {"x_d": 3.0, "threshold": 120}})
    p = tmp_path / "defaults.toml"
    ack = eng.command({"op": "save_defaults", "path": str(p)})
    assert ack["ok"]
    saved = tomllib.loads(p.read_text())
    assert saved["setpoint"]["x_d"] == 3.0 and saved["detector"]["threshold"] == 120.0
    eng.command({"op": "set", "values": {"x_d": 2.0, "threshold": 80}})
    eng.command({"op": "revert"})
    assert eng.follower.setpoint.x_d == 3.0 and eng.detector.config.threshold == 120.0
    bad = eng.command({"op": "save_defaults", "path": str(tmp_path / "no" / "such" / "dir.toml")})
    assert not bad["ok"] and "cannot write" in bad["error"]


def test_revert_to_an_x_d_beyond_the_sonars_reach_now_is_refused_and_nothing_changes(tmp_path):
    """Review 19: ``revert`` restored x_d and the detector without the checks ``set`` makes.
    Defaults saved at x_d 7 m with the 8 m sonar; the sonar's range then 5 m (the head set
    shorter at a reconnect): reverting to 7 m would back the vehicle out of the fan."""
    from dataclasses import replace
    sim, link, eng = make()
    assert eng.command({"op": "set", "values": {"x_d": 7.0, "kx": 0.9}})["ok"]
    assert eng.command({"op": "save_defaults", "path": str(tmp_path / "d.toml")})["ok"]
    assert eng.command({"op": "set", "values": {"x_d": 3.0, "kx": 0.5}})["ok"]
    eng.config = replace(eng.config, sonar_range_m=5.0)
    ack = eng.command({"op": "revert"})
    assert not ack["ok"] and ack["error"].startswith("revert refused, nothing changed: x_d: 7 m"), ack
    assert "5 m" in ack["error"], ack["error"]
    assert eng.follower.setpoint.x_d == 3.0 and eng.follower.gains.kx == 0.5
    eng.config = replace(eng.config, sonar_range_m=8.0)
    assert eng.command({"op": "revert"})["ok"]
    assert eng.follower.setpoint.x_d == 7.0 and eng.follower.gains.kx == 0.9


def test_telemetry_is_strict_json_with_the_console_schema():
    sim, link, eng = make()
    eng.command({"op": "arm"})
    run_lockstep(eng, link, 2.0)
    tel = eng.telemetry()
    text = json.dumps(tel, allow_nan=False)  # strict JSON: no NaN/inf
    tel = json.loads(text)
    assert TELEMETRY_KEYS <= set(tel)
    assert tel["mode"] == "SERVOING" and tel["armed"] is True
    assert set(tel["estimate"]) >= {"x", "psi", "z", "ydot", "u", "v", "w", "r", "phi", "theta", "fix_age_s", "valid"}
    assert set(tel["setpoint"]) == {"x_d", "psi_d_deg", "z_d", "ydot_d"}
    assert set(tel["errors"]) == {"e_x", "e_psi_deg", "e_z", "e_ydot"}
    assert set(tel["fix"]["alternatives"]) == {"lsq", "hough"}
    assert tel["tau_max"] == [40.0, 20.0, 40.0, 8.0]
    assert set(tel["loop"]) >= {"rate_hz", "period_ms_mean", "period_ms_p99", "compute_ms_p99", "overruns"}
    assert tel["loop"]["rate_hz"] == pytest.approx(50.0)
    assert {"dvl", "gyro", "depth", "sonar"} <= set(tel["links"])
    assert tel["links"]["sonar"]["rate_hz"] == pytest.approx(2.0, rel=0.05)
    # frames captured at 0, 0.5, 1.0, 1.5 s arrive 0.2 s later, all used
    assert tel["frame_id"] == 4 and tel["fixes_accepted"] == 4 and tel["fixes_rejected"] == 0
    # truth and estimate agree to a few cm 2 s into the run
    assert abs(tel["truth"]["x"] - tel["estimate"]["x"]) < 0.06
    # e_x is the distance error x - x_d (too far = positive)
    assert tel["errors"]["e_x"] == pytest.approx(tel["estimate"]["x"] - 2.5, abs=1e-9)
    fid, frame, fix = eng.latest_frame()
    assert fid == 4 and frame.image.ndim == 2 and fix.t == frame.t == 1.5


def test_engine_module_imports_neither_textual_nor_sim():
    code = ("import sys, core.engine; bad = [m for m in sys.modules if m == 'textual' or m.startswith('textual.')"
            " or m == 'sim' or m.startswith('sim.')]; print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


def test_lockstep_runs_whole_periods_and_realtime_paces_sim_time():
    sim, link, eng = make()
    assert run_lockstep(eng, link, 1.0) == 50
    assert sim.t == pytest.approx(1.0)
    stop = threading.Event()
    timer = threading.Timer(0.4, stop.set)
    timer.start()
    n = run_realtime(eng, link, speed=5.0, stop=stop)
    timer.join()
    assert n > 0
    # one control period of sim time per tick; the simulator has already moved on by one
    # period under the last command (it advances in the slack after each tick)
    assert eng.t == pytest.approx(1.0 + n * 0.02)
    assert sim.t == pytest.approx(eng.t + 0.02)
    assert eng.telemetry()["loop"]["link_period_ms_mean"] == pytest.approx(20.0)  # link (sim) clock
    with pytest.raises(ValueError, match="speed"):
        run_realtime(eng, link, speed=0.0, stop=stop)


def test_yaw_search_turns_at_the_configured_rate_in_searching_and_lost_wall_holds_the_heading():
    """The search yaw rate is SEARCHING's (no wall known yet); LOST WALL knows the wall on
    dead reckoning and holds psi_d, so the sonar stays on where the wall was."""
    import dataclasses
    from sim.scenario import PAPER_CALM, parse_scenario
    far = parse_scenario(PAPER_CALM.replace("x = 4.0", "x = 20.0"), "far", "test")  # beyond 8 m
    sim, link, cfg = build(far, 1)
    eng = Engine(link, dataclasses.replace(cfg, search_yaw_rate_deg_s=5.0))
    eng.command({"op": "arm"})
    run_lockstep(eng, link, 10.0)
    assert eng.mode == "SEARCHING"
    assert math.degrees(sim.nu[5]) == pytest.approx(5.0, abs=0.5)  # yaw rate, deg/s
    assert abs(sim.nu[0]) < 0.05 and abs(sim.nu[1]) < 0.05          # no surge/sway drive
    sim, link, _ = make()
    _, _, cfg = build(load_scenario("paper-calm"), 1)
    eng = Engine(link, dataclasses.replace(cfg, search_yaw_rate_deg_s=5.0, lost_wall_timeout_s=1.0))
    eng.command({"op": "arm"})
    run_lockstep(eng, link, 30.0)
    eng.detector.update(threshold=255)  # the sonar goes blind (an operator's set is refused)
    run_until(eng, link, lambda e: e.mode == "LOST WALL", 34.0)
    run_lockstep(eng, link, 6.0)
    assert eng.mode == "LOST WALL"
    assert abs(math.degrees(sim.nu[5])) < 0.3                      # no search: heading held
    assert abs(math.degrees(sim.wall_truth().psi)) < 1.0           # at psi_d 0, facing the wall
    with pytest.raises(ValueError, match="search_yaw_rate_deg_s: 45 is out of bounds"):
        dataclasses.replace(cfg, search_yaw_rate_deg_s=45.0)


def test_a_crashing_engine_leaves_zero_thrust_and_a_disarmed_link():
    sim, link, eng = make()
    eng.command({"op": "arm"})
    run_lockstep(eng, link, 2.0)
    assert np.abs(sim.tau_command).max() > 1.0

    def boom(*a, **k):
        raise RuntimeError("bug in the control law")
    eng.follower.step = eng.follower.tick = boom   # tick: what the engine's law calls each tick
    with pytest.raises(RuntimeError, match="bug in the control law"):
        run_lockstep(eng, link, 1.0)
    assert not sim.armed
    np.testing.assert_array_equal(sim.tau_command, np.zeros(4))


def test_setpoint_step_gives_no_derivative_kick():
    """x_d 2.5 -> 2.7 m while servoing: u_d steps by -0.7 * 0.2 = -0.14 m/s. The analytic
    u_d_dot has no impulse, so X moves by ~(Xu + ku) * 0.14 + 0.2 ~ 5 N; a differenced
    u_d would add M * 0.14 / 0.02 s = 364 N and saturate at 40 N."""
    sim, link, eng = make()
    eng.command({"op": "arm"})
    run_lockstep(eng, link, 40.0)
    assert eng.mode == "SERVOING" and abs(eng.errors["e_x"]) < 0.05
    x_before = float(eng.tau[0])
    assert eng.command({"op": "set", "key": "x_d", "value": 2.7})["ok"]
    run_lockstep(eng, link, 0.02)
    jump = float(eng.tau[0]) - x_before
    assert -10.0 < jump < -2.0      # backs off, by a few newtons
    assert not eng.saturated[0]
    run_lockstep(eng, link, 30.0)
    assert abs(eng.estimate.x - 2.7) < 0.02


class CorruptFrames(LinkProxy):
    """The real SimLink, with every sonar frame's bearings reversed (a corrupt bearing table)."""

    def poll(self):
        from dataclasses import replace
        from core.messages import SonarFrame
        return [replace(s, bearings=s.bearings[::-1].copy()) if isinstance(s, SonarFrame) else s
                for s in self.link.poll()]


def test_corrupt_sonar_frame_rejected_with_alert_and_loop_keeps_running():
    sim, link, _ = make()
    bad = CorruptFrames(link)
    eng = Engine(bad, build(load_scenario("paper-calm"), 1)[2])
    eng.command({"op": "arm"})
    run_lockstep(eng, bad, 2.0)
    tel = eng.telemetry()
    assert tel["fixes_accepted"] == 0 and tel["fixes_rejected"] == 4  # frames at 0, 0.5, 1, 1.5 s
    assert any("sonar frame" in a["text"] and "rejected" in a["text"] for a in tel["alerts"])
    assert tel["mode"] == "SEARCHING"  # armed, no credible wall: still looking, loop alive
    assert eng.t == pytest.approx(2.0)


def test_integral_action_runs_while_servoing_holds_depth_searching_and_resets_on_disarm():
    from sim.scenario import PAPER_CALM, parse_scenario
    sc = parse_scenario(PAPER_CALM + '\n[vehicle]\nbuoy_excess_N = 2.0\n', "buoyant", "<test>")
    sim, link, cfg = build(sc, 1)
    eng = Engine(link, cfg)
    eng.command({"op": "arm"})
    run_until(eng, link, lambda e: e.mode == "SERVOING", 3.0)
    run_lockstep(eng, link, 60.0)
    assert eng.mode == "SERVOING"
    # the depth integrator carries the 2 N of buoyancy (force down, N, in {I} z)
    assert eng.tau_i[2] == pytest.approx(2.0, abs=0.3)
    assert abs(sim.eta[2] - 0.75) < 0.01
    held = eng.follower.integral
    eng.command({"op": "disarm"})
    link.advance(eng.config.period_s)
    eng.tick()
    assert eng.mode == "DISARMED" and not eng.follower.integral.any() and not eng.tau_i.any()
    assert held[2] != 0.0


def test_loop_period_is_measured_on_the_wall_clock_so_a_300ms_stall_shows():
    """A stall between ticks (a command flood, a slow disk) must show in telemetry even when
    link time advances by exactly one period per tick, as it does on the simulator."""
    wall = FakeClock(50.0)
    _, link, cfg = build(load_scenario("paper-calm"), 1)
    eng = Engine(link, cfg, wall_clock=wall)
    for k in range(100):
        link.advance(eng.config.period_s)
        wall.advance(0.300 if k == 60 else 0.020)
        eng.tick()
    loop = eng.telemetry()["loop"]
    assert loop["period_ms_max"] == pytest.approx(300.0)
    assert loop["period_ms_mean"] == pytest.approx((98 * 20.0 + 300.0) / 99)
    assert loop["link_period_ms_max"] == pytest.approx(20.0) and loop["rate_hz"] == pytest.approx(50.0)


class PairedFrames(LinkProxy):
    """The real SimLink with its sonar frames held back and handed over two in one poll (a
    link that delivered late, then both at once)."""

    def __init__(self, link):
        super().__init__(link)
        self.held, self.paired_at = [], []

    def poll(self):
        from core.messages import SonarFrame
        out = []
        for s in self.link.poll():
            (self.held if isinstance(s, SonarFrame) else out).append(s)
        if len(self.held) == 2:
            out += self.held
            self.held = []
            self.paired_at.append(self.link.now())
        return out


def test_two_frames_in_one_poll_are_each_detected_and_ticks_without_frames_fix_nothing():
    _, link, _ = make()
    paired = PairedFrames(link)
    eng = Engine(paired, build(load_scenario("paper-calm"), 1)[2])
    eng.command({"op": "arm"})
    ids = []
    while eng.t < 3.0:
        paired.advance(eng.config.period_s)
        eng.tick()
        ids.append((eng.t, eng.frame_id))
    # frames every 0.5 s (0.2 s latency), two a poll: at 0.7, 1.7, 2.7 s, each pair two fixes
    assert paired.paired_at == pytest.approx([0.7, 1.7, 2.7])
    steps = [(t, b - a) for (_, a), (t, b) in zip(ids, ids[1:]) if b != a]
    assert [n for _, n in steps] == [2, 2, 2]
    assert [t for t, _ in steps] == pytest.approx(paired.paired_at)
    assert (eng.fixes_accepted, eng.fixes_rejected) == (6, 0)
    assert eng.mode == "SERVOING"
