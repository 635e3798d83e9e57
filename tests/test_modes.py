"""The modes off the happy path on the real simulated vehicle (lockstep): a sonar blackout
escalates LOST WALL -> alarm -> FAILSAFE at the configured times with the configured action,
a start too near the wall backs off, an x_d inside the standoff is refused, a corner can be
held instead of turned, arming starts everything over."""
from __future__ import annotations

import math

import numpy as np
import pytest

from core.clock import run_lockstep
from core.engine import Engine, EngineConfig
from core.messages import SonarFrame
from core.validate import ParameterError
from sim.experiments.run import run_scenario
from sim.scenario import PAPER_CALM, TANK_CIRCUIT, build, parse_scenario


class SonarBlackout:
    """The simulated link, whose sonar frames stop arriving from ``t_off`` on."""

    def __init__(self, link, t_off: float) -> None:
        self.link, self.t_off = link, t_off

    def __getattr__(self, name):
        return getattr(self.link, name)

    def poll(self):
        now = self.link.now()
        return [s for s in self.link.poll() if not (type(s) is SonarFrame and now >= self.t_off)]


def _blackout_run(failsafe: str, t_off=20.0, hold_s=4.0, fs_s=8.0, duration=38.0):
    sc = parse_scenario(PAPER_CALM + f'\n[modes]\nfailsafe = "{failsafe}"\nlost_hold_s = {hold_s}\n'
                        f'lost_failsafe_s = {fs_s}\n', "blackout", "test")
    simulator, link, cfg = build(sc, 1)
    dark = SonarBlackout(link, t_off)
    eng = Engine(dark, cfg)
    assert eng.command({"op": "arm"})["ok"]
    changes, taus, depth = [], [], []

    def on_tick(e):
        if not changes or changes[-1][1] != e.mode:
            changes.append((e.t, e.mode, e.mode_reason))
        taus.append((e.t, e.tau.copy()))
        depth.append((e.t, float(simulator.eta[2])))

    run_lockstep(eng, dark, duration, on_tick)
    return eng, changes, taus, depth


@pytest.mark.parametrize("failsafe", ["zero", "surface", "hold"])
def test_sonar_blackout_goes_lost_wall_then_alarm_then_failsafe_at_the_configured_times(failsafe):
    eng, changes, taus, depth = _blackout_run(failsafe)
    modes = [m for _, m, _ in changes]
    assert modes == ["SEARCHING", "SERVOING", "LOST WALL", "FAILSAFE"], changes
    t_lost = changes[2][0]
    # the last frame was captured before 20 s; 3 s (lost_wall_timeout_s) without a fix
    assert 22.5 <= t_lost <= 23.1, t_lost
    alarm = [a for a in eng.alerts if a["level"] == "alarm" and "lost_hold_s" in a["text"]]
    assert len(alarm) == 1 and alarm[0]["t"] == pytest.approx(t_lost + 4.0, abs=0.021)
    t_fs, _, reason = changes[3]
    assert t_fs == pytest.approx(t_lost + 8.0, abs=0.021)
    assert reason.startswith("wall lost for 8.0 s") and reason.endswith(f"action {failsafe}")
    after = [tau for t, tau in taus if t > t_fs]
    z_fs = next(z for t, z in depth if t >= t_fs)
    if failsafe == "zero":
        assert all(not tau.any() for tau in after)
    elif failsafe == "surface":  # thrust upwards, the vehicle rises
        assert any(tau[2] < 0.0 for tau in after)
        assert depth[-1][1] < z_fs - 0.1
    else:  # hold: depth held at z_d (0.75 m) on dead reckoning, no along-wall motion
        assert any(tau[2] != 0.0 for tau in after)
        held = [z for t, z in depth if t > t_fs]
        assert max(abs(z - 0.75) for z in held) < 0.03, (min(held), max(held))
    assert eng.telemetry()["situation"]["failsafe_action"] == failsafe


def test_start_0p6m_from_the_wall_backs_off_to_x_d_never_nearer_than_0p5m():
    text = PAPER_CALM.replace("x = 4.0", "x = 0.6").replace("psi_deg = 25.0", "psi_deg = 0.0")
    res = run_scenario(parse_scenario(text, "too-near", "test"), 1, duration=45.0)
    x_true, modes = res["series"][:, 1], res["modes"]
    assert x_true.min() >= 0.5, x_true.min()
    first_wall_mode = next(m for m in modes if m not in ("DISARMED", "SEARCHING"))
    assert first_wall_mode == "TOO NEAR"
    assert modes[-1] == "SERVOING"
    assert abs(x_true[-1] - 2.5) < 0.05, x_true[-1]


def test_x_d_inside_the_standoff_is_refused_and_nothing_changes():
    sc = parse_scenario(PAPER_CALM, "calm", "test")
    _, link, cfg = build(sc, 1)
    eng = Engine(link, cfg)
    ack = eng.command({"op": "set", "values": {"x_d": 0.8, "kx": 0.9}})
    assert not ack["ok"] and ack["error"] == "x_d: 0.8 m is below the minimum standoff 1 m"
    assert eng.follower.setpoint.x_d == 2.5 and eng.follower.gains.kx == 0.7
    with pytest.raises(ParameterError, match="below the sonar's minimum range"):
        EngineConfig(min_standoff_m=0.5)             # the detector's min_range_m is 0.6 m
    with pytest.raises(ParameterError, match="x_d: 2.5 m is below the minimum standoff 3 m"):
        EngineConfig(min_standoff_m=3.0)


def test_corner_hold_stops_before_the_wall_across_the_way():
    text = TANK_CIRCUIT.replace("start_along_m = 2.0", "start_along_m = 4.5") \
        .replace('corner = "turn"', 'corner = "hold"').replace("x = 4.0", "x = 2.5") \
        .replace("psi_deg = 25.0", "psi_deg = 0.0")
    res = run_scenario(parse_scenario(text, "corner-hold", "test"), 1, duration=90.0)
    s = res["summary"]
    assert s["corners_turned"] == 0 and s["final_mode"] == "WALL END"
    assert s["closest_wall_m"] >= 2.3, s["closest_wall_m"]


def test_arming_again_resets_fusion_integrators_and_the_corner_logic():
    sc = parse_scenario(PAPER_CALM, "calm", "test")
    _, link, cfg = build(sc, 1)
    eng = Engine(link, cfg)
    eng.command({"op": "arm"})
    run_lockstep(eng, link, 20.0)
    assert eng.mode == "SERVOING" and np.any(eng.follower.integral != 0.0)
    assert eng.consistency.summary()["n"] > 0
    eng.command({"op": "disarm"})
    assert eng.command({"op": "arm"})["ok"]
    assert eng.mode == "SEARCHING" and math.isnan(eng.estimate.x)
    assert not np.any(eng.follower.integral) and eng.consistency.summary()["n"] == 0
    assert eng.telemetry()["situation"]["end_ahead_m"] is None
    run_lockstep(eng, link, 2.0)
    assert eng.mode == "SERVOING"


def test_wall_end_reverse_turns_back_at_each_end_of_a_10m_wall_and_never_loses_it():
    """wall_end = "reverse": at each end seen within the look-ahead, ydot_d changes sign and the
    vehicle goes on SERVOING the other way; the wall stays in view (never LOST WALL)."""
    text = PAPER_CALM.replace("ydot_d = 0.025", "ydot_d = 0.15") + (
        '\n[world]\nkind = "wall"\nlength_m = 10.0\n\n[modes]\nwall_end = "reverse"\n')
    res = run_scenario(parse_scenario(text, "reverse", "test"), 1, duration=150.0)
    t, ydot_d, modes = res["series"][:, 0], res["series"][:, 12], res["modes"]
    flips = t[1:][np.diff(np.sign(ydot_d)) != 0]
    # start 3 m before the wall's centre, the ends at +-5 m: the east end first (8 m away at
    # 0.15 m/s after the approach), then the west end 10 m - 2 x look-ahead further on
    assert len(flips) == 2, flips
    assert 35.0 < flips[0] < 60.0 and 40.0 < flips[1] - flips[0] < 70.0, flips
    assert set(modes) <= {"SEARCHING", "SERVOING"}, sorted(set(modes))
    assert res["summary"]["fixes_rejected"] == 0
