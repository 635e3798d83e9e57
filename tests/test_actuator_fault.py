"""A surge thruster that stops answering (issue 13, the campaign's last collisions).

The two runs that failed the 500-run ``paper-waves`` campaign (seed 1) are flown again as the
campaign makes them, the built-in paper-waves with each run's draws over it (today that is, bit
for bit, the file ``sonarservo campaign paper-waves --runs 500 --seed 1 --write-scenario 203
r203.toml`` writes; a later change to the built-in's setpoint or gains flies them with the new
values, as the campaign would): the surge thruster sticks at about +10 N (towards the wall,
the command it had as it stuck) and eqs. 7-8's full astern does nothing. Before the surge
monitor (core.actuator_monitor) and the evasion (core.engine, core.control) run 203 touched
the wall 15 times (4.1 mm deep) and run 242 came to 0.24 m of it. A healthy run never raises
the alert.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import replace

import numpy as np
import pytest

from core.actuator_monitor import SurgeResponseMonitor, surge_model_force, surge_model_force_reference
from core.clock import run_lockstep
from core.control import NominalModel, evasion_heading
from core.fossen import terminal_speed
from core.engine import Engine
from core.recording import EngineRecorder
from sim.experiments.campaign import to_toml
from sim.scenario import BUILTINS, build, load_scenario, parse_scenario
from sim.truth import sonar_xy


def campaign_run(name: str, seed: int, fault: dict, **draws: dict):
    """A run of ``sonarservo campaign paper-waves`` as the campaign makes it
    (:func:`sim.experiments.campaign.randomise`): the built-in paper-waves' tables with the run's
    draws over them key by key, its ``[run] seed``, and a stuck surge thruster (re-armed 2 s
    after it clears), written out by the campaign's own TOML writer and parsed as ``sonarservo
    run`` parses the file. Setpoint, gains and everything not drawn are the built-in's."""
    data = tomllib.loads(BUILTINS["paper-waves"])
    for table, keys in draws.items():
        data.setdefault(table, {}).update(keys)
    data["run"]["seed"] = seed
    data["faults"] = [{"kind": "thruster", "axis": "X", "mode": "stuck", "rearm_after_s": 2.0, **fault}]
    return parse_scenario(to_toml(data), name, f"campaign {name}")


RUN_203 = dict(seed=1426395903, fault=dict(start_s=73.7997, duration_s=13.6352),
               initial=dict(x=3.8354, psi_deg=-29.2291, z=1.143), model=dict(error=0.0319),
               waves=dict(height_m=0.286, period_s=2.1553, direction_deg=1.9511, reflection=0.3986),
               current=dict(speed_mps=0.0521, direction_deg=314.2275))
RUN_242 = dict(seed=1587860352, fault=dict(start_s=46.9892, duration_s=6.8783),
               initial=dict(x=4.3113, psi_deg=-2.4502, z=0.7154), model=dict(error=0.1109),
               waves=dict(height_m=0.1739, period_s=2.5903, direction_deg=32.087, reflection=0.5807),
               current=dict(speed_mps=0.0741, direction_deg=352.0631))

#: a stuck surge thruster running astern, away from the wall (a stress run of this module's
#: design, campaign draws of seed 77 run 7 with the fault set): before, it backed off to 8.8 m,
#: out of the sonar's 8 m, and stayed in LOST WALL
RUN_ASTERN = dict(seed=633692121, fault=dict(start_s=42.849, duration_s=17.24),
                  initial=dict(x=2.1189, psi_deg=0.7388, z=0.3396), model=dict(error=0.1583),
                  waves=dict(height_m=0.2901, period_s=2.2854, direction_deg=-16.925, reflection=0.2675),
                  current=dict(speed_mps=0.0415, direction_deg=193.3268))

#: the largest stuck surge there is: full ahead (the approach's +40 N) from 4.5 m in calm
#: water, towards the wall at its terminal 0.72 m/s. Before: 48 contacts from 7.3 s (3.0 mm)
FULL_AHEAD = """
[run]
duration_s = 40.0
seed = 1
[setpoint]
x_d = 2.5
[initial]
x = 4.5
psi_deg = 0.0
z = 0.75
[sonar]
rate_hz = 2.0
[[faults]]
kind = "thruster"
start_s = 0.5
duration_s = 20.0
axis = "X"
mode = "stuck"
"""


class _Log(EngineRecorder):
    """The engine's recorder interface, keeping its alerts and mode changes."""

    def __init__(self) -> None:
        self.alerts: list[tuple[float, str, str]] = []
        self.modes: list[tuple[float, str, str]] = []

    def write(self, kind: str, t: float, payload: dict) -> None:
        if kind == "alert":
            self.alerts.append((t, payload["level"], payload["text"]))
        elif kind == "mode":
            self.modes.append((t, payload["to"], payload["reason"]))


def _fly(sc, duration: float) -> dict:
    """Fly a scenario in lockstep as ``sonarservo run`` does (fault re-arms included) and
    keep the truth: the sonar head's clearance to the wall, contacts, thrust while not armed."""
    simulator, link, cfg = build(sc)
    log = _Log()
    engine = Engine(link, cfg, recorder=log)
    assert engine.command({"op": "arm"})["ok"]
    out = {"clearance": math.inf, "thrust_unarmed": 0.0, "x_at": {}}

    def on_tick(eng) -> None:
        if link.faults is not None:
            link.faults.on_tick(eng, eng.t)
        clear = simulator.world.clearance(sonar_xy(simulator.eta))
        out["clearance"] = min(out["clearance"], clear)
        if not simulator.armed:
            out["thrust_unarmed"] = max(out["thrust_unarmed"], float(np.abs(simulator.thrust).max()))
        out["x_at"][round(eng.t, 2)] = clear, eng.estimate.x   # true, estimated

    run_lockstep(engine, link, duration, on_tick)
    out.update(engine=engine, log=log, contacts=list(simulator.contacts))
    return out


def _surge_alerts(log: _Log) -> list[tuple[float, str, str]]:
    """The monitor's own alerts (the mode changes it causes raise theirs too)."""
    return [a for a in log.alerts if a[2].startswith("surge not responding")]


def test_stuck_surge_driving_into_the_wall_is_evaded_and_held_off_in_the_runs_current():
    """Run 203: stuck +10 N at 73.8 s for 13.6 s. Before: 15 contacts from 82.9 s. Its
    current sets the vehicle onto the wall at 0.036 m/s (0.052 m/s at 314 deg): once clear
    the evasion is not disarmed (session 16 cut it here, the integrator holding under 1 N:
    review 17's finding 2) but holds off the wall until the surge answers again."""
    r = _fly(campaign_run("seed 1 run 203", **RUN_203), 92.0)
    log, eng = r["log"], r["engine"]
    assert r["contacts"] == [] and r["clearance"] > 1.0, (r["contacts"], r["clearance"])
    (t_alert, level, text), (t_hold, level_hold, hold) = _surge_alerts(log)
    assert level == "alarm" and 73.8 < t_alert < 73.8 + 4.0, (t_alert, text)
    assert "unexplained" in text and "closing" in text and "N ahead" in text
    # the evasion: TOO NEAR with the reason, turned well off the wall, full sway
    evading = [m for m in log.modes if m[1] == "TOO NEAR" and "surge not responding" in m[2]]
    assert evading and evading[0][0] == t_alert and "yawing to" in evading[0][2]
    # clear of the wall (x >= x_d 2.5 m), held off it: the sea pushes it onto the wall
    assert level_hold == "alarm" and "the sea pushes it onto the wall" in hold, hold
    assert "not disarmed, holding off the wall" in hold and r["x_at"][round(t_hold, 2)][1] >= 2.5
    assert "FAILSAFE" not in [m[1] for m in log.modes]
    # the surge answers again (the fault over at 87.4 s): the wall taken up again
    assert [m[1] for m in log.modes if m[0] > t_hold] == ["SERVOING"]
    assert eng.mode == "SERVOING"


def test_stuck_surge_that_frees_itself_is_evaded_then_servoing_resumes_without_failsafe():
    """Run 242: stuck +10 N at 47.0 s for 6.9 s. Before: 0.24 m from the wall."""
    r = _fly(campaign_run("seed 1 run 242", **RUN_242), 62.0)
    log, eng = r["log"], r["engine"]
    assert r["contacts"] == [] and r["clearance"] > 1.0, (r["contacts"], r["clearance"])
    (t_alert, _, _), = _surge_alerts(log)
    assert 47.0 < t_alert < 47.0 + 4.0
    back = [a for a in log.alerts if a[2].startswith("surge responding again")]
    assert back and 47.0 + 6.88 < back[0][0] < 47.0 + 6.88 + 4.0, back
    assert "FAILSAFE" not in [m[1] for m in log.modes] and eng.mode == "SERVOING"


def test_surge_stuck_full_ahead_on_the_approach_is_turned_80_deg_off_and_never_touches():
    r = _fly(parse_scenario(FULL_AHEAD, "full", "stuck full ahead"), 20.0)
    log = r["log"]
    (t_alert, _, _), (_, _, hold) = _surge_alerts(log)   # (the fault; the hold)
    assert "holding off the wall" in hold
    assert t_alert < 0.5 + 5.0
    evading = [m for m in log.modes if m[1] == "TOO NEAR"]
    assert "yawing to +80 deg" in evading[0][2]
    assert r["contacts"] == [] and r["clearance"] > 0.6, r["clearance"]
    # clear of the wall 13 s after the fault, 18 s after the arm: the distance integrator has
    # not learnt the sea (3 of its time constants, 30 s): held off the wall, never disarmed
    (t_hold, _, why), = [m for m in log.modes if "holding off the wall" in m[2]]
    assert r["x_at"][round(t_hold, 2)][1] >= 2.5 and "clear of the wall" in why
    assert "nothing tells the sea yet (the distance integrator has learnt only for " in why
    assert "FAILSAFE" not in [m[1] for m in log.modes]


def test_stuck_surge_running_away_from_the_wall_is_held_off_it_armed_then_servoing():
    """Stuck at +33 N astern (against X ahead) at 42.8 s for 17.2 s. Session 17 cut it at
    once, disarmed, the operator re-arming; a surge fault now never disarms (review 18's
    finding 2): the evasion's mirror image yaws to 80 deg and holds off the wall within the
    sonar's reach, and SERVOING takes over when the surge answers again."""
    r = _fly(campaign_run("seed 77 run 7, stuck astern", **RUN_ASTERN), 64.0)
    log, eng = r["log"], r["engine"]
    (t_alert, _, text), (t_hold, _, hold) = _surge_alerts(log)
    assert 42.8 < t_alert < 42.8 + 4.0 and text.endswith("N astern"), text
    (t_ev, _, why), (t_held, _, _) = [m for m in log.modes if m[1] == "TOO NEAR"]
    assert t_ev == t_alert and "N astern against X" in why and "yawing to +80 deg" in why
    assert t_held == t_hold and "not disarmed, holding off the wall" in hold
    assert "FAILSAFE" not in [m[1] for m in log.modes] and r["thrust_unarmed"] == 0.0
    assert max(x for x, _ in r["x_at"].values()) < 5.0   # (8 m: the sonar's reach)
    assert [m[1] for m in log.modes if m[0] > t_held] == ["SERVOING"]
    assert eng.mode == "SERVOING" and r["contacts"] == []


@pytest.mark.parametrize("name,seed", [
    (n, s) if s == 1 else pytest.param(n, s, marks=pytest.mark.slow)   # (seeds 2, 3: the same
    for n in ("paper-calm", "paper-waves") for s in (1, 2, 3)])         # 120 s watch again)
def test_healthy_paper_runs_never_raise_the_surge_alert(name, seed):
    r = _fly(replace(load_scenario(name), seed=seed), 120.0)
    mon = r["engine"].surge_monitor
    assert math.isfinite(mon.residual_N)       # the monitor was watching all along
    assert not [a for a in r["log"].alerts if "surge" in a[2]] and not mon.faulty
    assert r["engine"].mode == "SERVOING"


def test_monitor_flags_a_surge_that_does_not_follow_astern_and_clears_when_it_does():
    """The monitor on the nominal model's own surge row: a vehicle that obeys it never looks
    faulty; one pushed by a thruster stuck at +10 N while -40 N is sent does within
    window + detect time; once the thrust obeys again it clears."""
    model = NominalModel.from_params()
    m11, dt = float(model.M[0, 0]), 0.02

    def fly(seconds, X_sent, X_real, u, t, mon):
        events = []
        for _ in range(int(round(seconds / dt))):
            nu = np.array([u, 0, 0, 0, 0, 0.0])
            drag = float((model.D(nu) @ nu)[0])
            u += dt * (X_real - drag) / m11
            t += dt
            ev = mon.update(t, X_sent, np.array([u, 0, 0, 0, 0, 0.0]), u)  # facing the wall
            if ev:
                events.append((round(t, 2), ev))
        return u, t, events

    mon = SurgeResponseMonitor(model)
    u, t, ev = fly(10.0, -40.0, -40.0, 0.3, 0.0, mon)       # healthy, backing off hard
    assert ev == [] and abs(mon.residual_N) < 1.0
    u, t, ev = fly(5.0, -40.0, 10.0, 0.0, t, mon)           # stuck ahead
    assert ev and ev[0][1] == "fault" and ev[0][0] <= t - 5.0 + 2.0 + 1.0 + 0.05
    assert mon.residual_N == pytest.approx(50.0, abs=1.0)
    u, t, ev = fly(5.0, -20.0, -20.0, u, t, mon)            # free again
    assert [e[1] for e in ev] == ["recovered"] and not mon.faulty


def test_evasion_heading_turns_far_enough_that_full_sway_outruns_the_stuck_surge():
    """Into the wall at heading a: u_F cos a - v_max sin a < 0 (terminal speeds)."""
    model = NominalModel.from_params()
    v_max = terminal_speed(20.0, 15.0, 150.0)
    for force, deg in ((0.0, 45.0), (10.0, 65.0), (40.0, 80.0)):
        a = evasion_heading(force, model, +1)
        assert math.degrees(a) == pytest.approx(deg, abs=0.6), force
        assert evasion_heading(force, model, -1) == -a
        u_f = terminal_speed(force, 12.0, 60.0)
        assert u_f * math.cos(a) - v_max * math.sin(a) < -0.1


def test_surge_row_of_the_model_agrees_with_the_whole_coriolis_and_damping_matrices():
    rng = np.random.default_rng(3)
    model = NominalModel.from_params(None).perturbed(0.2, rng)
    for _ in range(200):
        nu = rng.normal(0.0, [0.5, 0.3, 0.2, 0.3, 0.3, 0.5])
        X = float(rng.normal(0.0, 20.0))
        assert surge_model_force(X, nu, model.terms) == pytest.approx(
            surge_model_force_reference(X, nu, model), rel=1e-12, abs=1e-12)


def test_the_monitors_window_at_200_hz_outgrows_its_ring_and_keeps_the_figures_of_its_definition():
    """The window is a ring (``surge_window``, compiled) that doubles when full: at 200 Hz a
    2 s window holds ~400 entries (the ring starts at 128). Fed a surging, yawing vehicle in
    waves (the disturbance: the surge force swings +-30 N at 0.5 Hz), the monitor's means and
    f_bar equal those of the module docstring's formula over the window's entries (each
    entry's model force from the readable C(nu), D(nu)), and a monitor restored from its
    state() half way (the deque of entries a recording keeps) goes on to the same bits."""
    from collections import deque
    model = NominalModel.from_params()
    m11, dt, window_s = float(model.M[0, 0]), 0.005, 2.0
    mon = SurgeResponseMonitor(model)
    rng = np.random.default_rng(7)
    entries: deque = deque()
    twin = None
    for i in range(1600):
        t = i * dt
        X = -30.0 + 30.0 * math.sin(2 * math.pi * 0.5 * t)
        nu = (0.2 + 0.1 * math.sin(t), 0.05 * math.cos(t), 0.0, 0.0, 0.0, 0.1 * math.sin(3 * t))
        c = float(rng.normal(0.05, 0.01))
        ev = mon.update(t, X, nu, c)
        if twin is not None:
            assert twin.update(t, X, nu, c) == ev
            assert (twin.command_N, twin.residual_N, twin.closing_mps) == \
                (mon.command_N, mon.residual_N, mon.closing_mps)
        entries.append((t, nu[0], surge_model_force_reference(X, np.array(nu), model), X, c))
        while len(entries) > 2 and t - entries[1][0] >= window_s:
            entries.popleft()
        if i == 800:
            twin = SurgeResponseMonitor(model)
            twin.restore(mon.state())
            assert twin.window() == mon.window() and len(mon.window()) == len(entries)
    assert len(mon._buf) > 128 and len(mon.window()) == len(entries) == 401
    n, span = len(entries), entries[-1][0] - entries[0][0]
    assert mon.command_N == pytest.approx(sum(e[3] for e in entries) / n, rel=1e-12)
    assert mon.closing_mps == pytest.approx(sum(e[4] for e in entries) / n, rel=1e-12)
    f_bar = m11 * (entries[-1][1] - entries[0][1]) / span - sum(e[2] for e in entries) / n
    assert mon.residual_N == pytest.approx(f_bar, rel=1e-9, abs=1e-9)


def test_the_engines_compiled_step_equals_the_closing_speed_and_update_to_the_bit():
    """surge_step_sonar (the engine's one call a tick) against core.fusion.distance_rate and
    SurgeResponseMonitor.update, 3000 random ticks at 50 Hz with a stuck-thruster stretch and
    NaN headings: the same verdicts, and the same window and state vector bit for bit."""
    from core.actuator_monitor import EVENTS, surge_step_sonar
    from core.fusion import distance_rate
    model = NominalModel.from_params()
    ref, fast = SurgeResponseMonitor(model), SurgeResponseMonitor(model)
    rng = np.random.default_rng(7)
    lever, m11, u = 0.35, float(model.M[0, 0]), 0.0
    events = []
    for i in range(3000):
        t = 0.02 * i
        stuck = 1000 <= i < 1800   # astern sent, +10 N pushing ahead; else as the model says
        X = -40.0 if stuck else float(rng.normal(-20.0, 5.0))
        v, w, r = (float(x) for x in rng.normal(0.0, 0.01, 3))
        nu = np.array([u, v, w, 0.0, 0.0, r])
        u += 0.02 * surge_model_force(10.0 if stuck else X, nu, model.terms) / m11
        u += float(rng.normal(0.0, 1e-4))
        phi, theta = (float(x) for x in rng.normal(0.0, 0.02, 2))
        psi = math.nan if rng.random() < 0.02 else float(rng.normal(0.0, 0.3))
        closing = -distance_rate(psi, phi, theta, (u, v + lever * r, w)) if math.isfinite(psi) \
            else math.nan
        want = ref.update(t, X, (u, v, w, 0.0, 0.0, r), closing)
        code = surge_step_sonar(fast._buf, fast._st, fast._k, t, X, u, v, w, r, phi, theta, psi,
                                lever)
        if code < 0:   # (the ring full: the monitor's own update grows it, as the engine does)
            got = fast.update(t, X, (u, v, w, 0.0, 0.0, r), closing)
        else:
            got = EVENTS[code]
        assert got == want, (i, got, want)
        events.append(got)
        assert ref._st.tobytes() == fast._st.tobytes(), i
    assert ref.window() == fast.window()
    assert "fault" in events and "recovered" in events, set(events)
