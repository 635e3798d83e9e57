"""A lost wall in a current (issue 19, point 1): the sonar goes dark while a steady current
sets the vehicle onto the wall. LOST WALL holds the last known wall on dead reckoning with
the wall modes' own law and integrators (no steady drift), the standoff rule judges the
dead-reckoned estimate with its grown uncertainty (TOO NEAR on dead reckoning), and every
lost-wall FAILSAFE action keeps clear of the wall, zero thrust only where navigation itself
is gone. Real simulated runs in lockstep, scored on the simulator's true state (contacts,
the sonar head's closest approach). The whole matrix (0.1-0.3 m/s, every action, seeds 1-5,
300 s): tests/lost_wall_matrix.py."""
from __future__ import annotations

import math

import numpy as np
import pytest

from core.control import LOST_HOLD_MARGIN_M, STANDOFF_SIGMAS, hold_off_distance, nearest_wall
from lost_wall_matrix import blackout_in_current
from core.clock import run_lockstep
from core.engine import Engine
from core.recording import EngineRecorder
from sim.experiments.executor import run_tasks
from sim.scenario import build, parse_scenario
from sim.truth import sonar_xy, true_wall_state

#: shortened: the blackout at 30 s (servoing has learnt the current by then), the alarm and
#: FAILSAFE 4 s and 8 s after LOST WALL, 80 s in all. On the code before this change every
#: action touched the wall (LOST WALL's proportional loop drifted at ~0.1 m/s; zero thrust at
#: the full 0.3 m/s)
SHORT = dict(duration_s=80.0, blackout_start_s=30.0, modes="lost_hold_s = 4.0\nlost_failsafe_s = 8.0")
SHORTER = {**SHORT, "duration_s": 60.0}


class Log(EngineRecorder):
    """A recorder (core.recording.EngineRecorder: the engine's one interface) keeping its mode
    and alert records."""

    def __init__(self) -> None:
        self.modes: list[tuple[float, str, str]] = []    # (t, to, reason): every change, also of reason
        self.alerts: list[tuple[float, str, str]] = []   # (t, level, text)

    def write(self, kind: str, t: float, payload: dict | None = None) -> None:
        if kind == "mode":
            self.modes.append((t, payload["to"], payload["reason"]))
        elif kind == "alert":
            self.alerts.append((t, payload["level"], payload["text"]))


def _run(task: tuple) -> dict:
    """One run in lockstep on the real simulated vehicle: per tick the true distance of the
    sonar, the depth, tau and the sonar head's clearance from the wall; the hull's contacts."""
    text, seed = task
    sc = parse_scenario(text, "blackout-current", "test")
    simulator, link, cfg = build(sc, seed)
    log = Log()
    eng = Engine(link, cfg, recorder=log)
    assert eng.command({"op": "arm"})["ok"]
    rows = []

    def on_tick(e):
        eta = simulator.eta
        x = true_wall_state(eta, simulator.nu, simulator.world.walls[0])[0]
        rows.append((e.t, x, float(eta[2]), *e.tau, simulator.world.clearance(sonar_xy(eta))))

    run_lockstep(eng, link, sc.duration_s, on_tick)
    a = np.array(rows)
    return {"t": a[:, 0], "x": a[:, 1], "z": a[:, 2], "tau": a[:, 3:7], "closest_m": float(a[:, 7].min()),
            "contacts": len(simulator.contacts), "modes": log.modes, "alerts": log.alerts}


@pytest.fixture(scope="module")
def current_0p3():
    texts = [(blackout_in_current(0.3, a, **SHORT), 1) for a in ("zero", "surface", "hold")]
    return dict(zip(("zero", "surface", "hold"), run_tasks(_run, texts, jobs=2)))


def _failsafe(r: dict) -> tuple[float, str]:
    """(time, reason) of the first FAILSAFE."""
    return next((t, why) for t, m, why in r["modes"] if m == "FAILSAFE")


def _sequence(r: dict) -> list[str]:
    """The modes in order, a change of reason within a mode not repeated."""
    out = []
    for _, m, _ in r["modes"]:
        if not out or out[-1] != m:
            out.append(m)
    return out


@pytest.mark.parametrize("action", ["zero", "surface", "hold"])
def test_blackout_in_a_0p3_mps_current_towards_the_wall_never_touches_it_whatever_the_failsafe(
        current_0p3, action):
    r = current_0p3[action]
    assert _sequence(r) == ["SEARCHING", "SERVOING", "LOST WALL", "FAILSAFE"], r["modes"]
    t_lost = next(t for t, m, _ in r["modes"] if m == "LOST WALL")
    assert 32.5 <= t_lost <= 33.1
    assert r["contacts"] == 0
    # the sonar head's closest approach, and the true distance never near the standoff
    assert r["closest_m"] > 1.5, r["closest_m"]
    assert r["x"][r["t"] >= 30.0].min() > 1.5
    # LOST WALL held x_d = 2.5 m against the current (it drifted ~1 m in 10 s before)
    lost = (r["t"] >= t_lost) & (r["t"] < t_lost + 8.0)
    assert np.abs(r["x"][lost] - 2.5).max() < 0.05, np.abs(r["x"][lost] - 2.5).max()
    t_fs, why = _failsafe(r)
    assert t_fs == pytest.approx(t_lost + 8.0, abs=0.021)
    assert why.startswith(f"wall lost for 8.0 s (lost_failsafe_s 8 s): action {action}: ")
    assert "the last known wall on dead reckoning" in why
    assert ("alarm", f"FAILSAFE: {why}") in [(lv, txt) for _, lv, txt in r["alerts"]]
    fs = r["t"] > t_fs
    if action == "hold":          # depth held, thrust on
        assert np.abs(r["z"][fs] - 0.75).max() < 0.03
        assert np.abs(r["tau"][fs, 0]).max() > 5.0
    elif action == "surface":     # rising while holding off
        assert r["z"][-1] < 0.1 and r["x"][fs].min() > 1.9


def test_the_zero_action_cuts_thrust_until_the_current_brings_the_wall_within_the_hold_off(current_0p3):
    """"zero" in a current: zero thrust while the dead-reckoned wall may be farther than the
    standoff + 0.5 m (x - 2 sigma_x), then an alarm and the hold-off from then on."""
    r = current_0p3["zero"]
    t_fs, _ = _failsafe(r)
    t, thrust = r["t"], np.abs(r["tau"]).sum(axis=1) > 0
    first = t[(t > t_fs) & thrust]
    assert first.size, "the hold-off never started"
    t_hold = first[0]
    assert not thrust[(t > t_fs) & (t < t_hold)].any()       # zero thrust until then
    assert t_hold > t_fs + 1.0                                # it drifted first
    held = [(tt, why) for tt, m, why in r["modes"] if m == "FAILSAFE" and tt > t_fs]
    assert len(held) == 1 and held[0][0] == pytest.approx(t_hold, abs=0.021)
    assert held[0][1].startswith("action zero: the last known wall may be ")
    assert "holding off it on dead reckoning" in held[0][1]
    assert ("alarm", f"FAILSAFE: {held[0][1]}") in [(lv, txt) for _, lv, txt in r["alerts"]]
    assert thrust[t > t_hold].all()                           # held off from then on
    assert r["x"][-1] == pytest.approx(2.5, abs=0.1)          # back at x_d


def test_nearer_than_the_standoff_on_dead_reckoning_is_too_near_and_backs_off():
    """x_d at the standoff (1.0 m) in the same current: with the fixes gone x - 2 sigma_x is
    inside the standoff, so TOO NEAR on dead reckoning, backing off to the standoff + 0.5 m +
    2 sigma_x, then LOST WALL again once beyond the standoff + 0.2 m; no contact."""
    text = blackout_in_current(0.3, "hold", setpoint="x_d = 1.0", **SHORTER).replace(
        "x_d = 2.5\n", "")
    r = _run((text, 1))
    changes = r["modes"]
    dr = [c for c in changes if c[1] == "TOO NEAR" and "on dead reckoning" in c[2]]
    assert dr, changes
    t_dr, _, why = dr[0]
    assert why.startswith("no fix for ") and "inside the standoff 1 m: backing off on dead reckoning" in why
    after = [c for c in changes if c[0] > t_dr]
    assert after[0][1] == "LOST WALL" and after[0][2].startswith("backed off on dead reckoning")
    # the lost-wall clock ran on through the TOO NEAR: FAILSAFE 8 s after the first LOST WALL
    t_lost = next(c[0] for c in changes if c[1] == "LOST WALL" and c[0] > 30.0)
    assert _failsafe(r)[0] == pytest.approx(t_lost + 8.0, abs=0.021)
    assert r["contacts"] == 0 and r["closest_m"] > 0.6, r["closest_m"]
    assert r["x"][-1] > 1.0 + LOST_HOLD_MARGIN_M          # held off beyond the standoff


def test_the_hold_failsafe_goes_to_zero_thrust_when_the_dvl_goes_too():
    """Navigation itself gone (DVL bottom lock lost) in the hold FAILSAFE: zero thrust, the
    reason says why."""
    text = blackout_in_current(0.1, "hold", **SHORTER) + (
        '\n[[faults]]\nkind = "dvl_lock_loss"\nstart_s = 50.0\nduration_s = 10.0\n')
    r = _run((text, 1))
    t_zero, m, why = r["modes"][-1]
    assert m == "FAILSAFE" and why.startswith("navigation stale: dvl")
    assert why.endswith("(failsafe action now zero thrust: no navigation to keep clear of the wall on)")
    assert 50.7 <= t_zero <= 51.1   # 1 s (nav_stale_timeout_s) after the last valid sample
    assert not np.abs(r["tau"][r["t"] >= t_zero]).any()
    assert np.abs(r["tau"][(r["t"] > 45.0) & (r["t"] < 50.0)]).max() > 0.5   # it held off before


def test_the_standoff_rule_judges_x_minus_two_sigma_and_the_hold_off_grows_with_sigma():
    assert STANDOFF_SIGMAS == 2.0
    assert nearest_wall(2.5, 0.25) == pytest.approx(1.5)          # 2.5 m - 2 x 0.5 m
    assert math.isnan(nearest_wall(2.5, math.inf)) and math.isnan(nearest_wall(math.nan, 0.1))
    assert hold_off_distance(2.5, 1.0, 0.02 ** 2, 30.0) == 2.5         # x_d while sigma is small
    assert hold_off_distance(2.5, 1.0, 1.0, 30.0) == pytest.approx(3.5)  # 1 + 0.5 + 2 x 1
    assert hold_off_distance(2.5, 1.0, 1e6, 30.0) == 30.0               # x_d's upper bound


def test_a_faults_operator_rearm_is_not_spent_on_a_failsafe_that_begins_after_its_10_s():
    """The injector's operator re-arms a FAILSAFE within 10 s of the fault clearing (plus
    ``rearm_after_s``), never a later one that is not the fault's: a thruster fault's re-arm
    once took a lost-wall FAILSAFE 12 s later back to SEARCHING in the dark, in a current."""
    from sim.faults import FaultInjector, parse_faults

    class Eng:   # what on_tick reads of an engine: its mode, and the arm command
        def __init__(self):
            self.mode, self.arms = "SERVOING", []

        def command(self, cmd):
            self.arms.append(cmd)
            self.mode = "SEARCHING"
            return {"ok": True}

    faults = parse_faults([{"kind": "thruster", "axis": "N", "start_s": 5.0, "duration_s": 5.0,
                            "rearm_after_s": 2.0}], 100.0)
    for t_fs, rearmed in ((15.0, True), (21.0, True), (22.5, False), (40.0, False)):
        inj, eng = FaultInjector(faults, np.random.default_rng(0)), Eng()
        for k in range(int(60.0 / 0.02)):
            t = k * 0.02
            if abs(t - t_fs) < 1e-9:
                eng.mode = "FAILSAFE"
            inj.on_tick(eng, t)
        assert bool(eng.arms) is rearmed, (t_fs, eng.arms)
        assert inj.stats["rearms"] == int(rearmed)
