"""IDENT's wall guard and the sonar's outrank with the DVL misreading the script's surge (safety
review of session 16, finding 3).

IDENT's surge doublet (+20 N, half of tau_max) drives towards the wall while the DVL reads
u = 0 (valid, inside the physics gate): the estimate stays put, the sonar's fixes come nearer,
and the gate rejected them. Two holes let the script push on: IDENT's guard read accepted fixes
only, and the sonar outranked a contradicting fix only when it was nearer than the estimate by
more than ``max_jump_x_m`` (0.5 m), so a strong fix beyond the gate but within 0.5 m of the
estimate was neither taken nor outranked (fixes at 2.32, 2.13 and 1.36 m rejected; stopped at
true 0.96 m, closest 0.70 m; in 0.3 m/s stopped at 0.77 m, then a false surge fault disarmed it
and the current held it on the wall at 0.15 m). Now the guard stops on any strong contradicting
fix nearer than ``min_standoff_m + IDENT_CLEARANCE_M`` and the outrank takes a strong near fix
beyond the gate once the fix before it agrees (one ghost is never taken; two that agree move
the estimate by less than ``max_jump_x_m``, away from the wall). Flown per tick on the real
simulated vehicle (IDENT's ticks are walked: no stretch runs through it), scored on its true
state.
"""
from __future__ import annotations

import dataclasses
import numpy as np
import pytest

from core.clock import run_lockstep
from core.engine import IDENT_CLEARANCE_M, Engine
from core.messages import DvlSample, SonarDetection
from sim.experiments.executor import run_tasks
from sim.scenario import build, parse_scenario
from sim.truth import followed_wall, sonar_xy, true_wall_state_and_sonar
from test_lost_wall import Log
from test_nav_failsafe import scenario_text

T_IDENT = 45.0
PLAN = {"axes": ["surge"], "amplitudes": [0.5], "lead_s": 1.0}


class _DvlZeroInIdent:
    """The simulated link, its DVL reading u = 0 (valid) while the engine is in IDENT."""

    def __init__(self, link) -> None:
        self._link, self.engine = link, None

    def __getattr__(self, name):
        return getattr(self._link, name)

    def poll(self):
        out = self._link.poll()
        if self.engine is not None and self.engine.mode == "IDENT":
            out = [dataclasses.replace(s, u=0.0) if type(s) is DvlSample and s.valid else s
                   for s in out]
        return out


def _fly(task: tuple) -> dict:
    current, dvl_zero, duration = task
    sc = parse_scenario(scenario_text(current, "", duration), "ident-guard", "test")
    sim, link, cfg = build(sc, 1, "fix")
    wrapped = _DvlZeroInIdent(link) if dvl_zero else link
    log = Log()
    eng = Engine(wrapped, cfg, recorder=log)
    if dvl_zero:
        wrapped.engine = eng
    assert eng.command({"op": "arm"})["ok"]
    rows = []

    def on_tick(e):
        eta = sim.eta
        x = true_wall_state_and_sonar(eta, sim.nu, followed_wall(sim.world, eta))[0]
        rows.append((e.t, x, sim.world.clearance(sonar_xy(eta))))

    run_lockstep(eng, wrapped, T_IDENT, on_tick)
    ack = eng.command({"op": "ident", "plan": PLAN})
    run_lockstep(eng, wrapped, duration - T_IDENT, on_tick)
    a = np.array(rows)
    return {"ack": ack["ok"], "t": a[:, 0], "x": a[:, 1], "closest_m": float(a[:, 2].min()),
            "contacts": len(sim.contacts), "modes": log.modes, "alerts": log.alerts,
            "min_standoff_m": cfg.min_standoff_m}


CASES = [(0.1, True), (0.3, True), (0.1, False), (0.3, False)]


@pytest.fixture(scope="module")
def flights():
    return dict(zip(CASES, run_tasks(_fly, [(c, z, 80.0) for c, z in CASES], jobs=2)))


def _stop(r: dict) -> tuple[float, str, float]:
    (t, why), = [(t, why) for t, m, why in r["modes"]
                 if m == "SEARCHING" and "identification stopped" in why]
    return t, why, float(r["x"][np.searchsorted(r["t"], t)])


@pytest.mark.parametrize("current", [0.1, 0.3])
def test_ident_with_the_dvl_reading_zero_ends_clear_of_the_wall_on_the_sonar(flights, current):
    # Two rules end it, whichever the fixes meet first: IDENT's guard on a strong fix nearer
    # than min_standoff_m + IDENT_CLEARANCE_M (taken against the estimate), or the sonar's
    # verdict on the DVL (two fixes whose innovation grows the same way: the DVL refused, the
    # navigation FAILSAFE keeping clear on the sonar; navsafe, session 16). Since both merged,
    # the verdict comes first in these flights (48.6 s and 49.2 s, the fix then 1.63 m and
    # 1.36 m away). Before either: IDENT stopped at true 0.96 m and 0.77 m, and in 0.3 m/s a
    # false "surge not responding" disarmed the vehicle onto the wall at 0.15 m.
    r = flights[(current, True)]
    assert r["ack"]
    ends = [(t, m, why) for t, m, why in r["modes"] if t > T_IDENT and m != "IDENT"]
    assert ends, r["modes"]
    t, mode, why = ends[0]
    stopped = mode == "SEARCHING" and "identification stopped" in why
    kept_clear = mode == "FAILSAFE" and "keeping clear of the wall on the sonar" in why
    assert stopped or kept_clear, ends[0]
    if stopped:
        assert float(why.split("wall ")[1].split(" m")[0]) < r["min_standoff_m"] + IDENT_CLEARANCE_M
    x_true = float(r["x"][np.searchsorted(r["t"], t)])
    assert x_true > r["min_standoff_m"] + 0.1, (t, why, x_true)
    assert r["contacts"] == 0 and r["closest_m"] > 0.7, r["closest_m"]
    # never disarmed, no false surge FAILSAFE (the one that held the vehicle on the wall)
    assert not [m for m in r["modes"] if m[1] == "DISARMED" or (m[1] == "FAILSAFE" and "surge" in m[2])], r["modes"]


@pytest.mark.parametrize("current", [0.1, 0.3])
def test_ident_with_true_sensors_stops_as_before(flights, current):
    r = flights[(current, False)]
    t, why, x_true = _stop(r)
    assert x_true > 1.4 and r["contacts"] == 0 and r["closest_m"] > 1.0, (why, x_true)
    assert not [a for a in r["alerts"] if "taken against the estimate" in a[2]]


class _Ghosts:
    """The simulated link, the sonar's detections captured at the times ``at`` put the wall
    ``shift_m`` nearer (a strong ghost: its inliers as drawn)."""

    def __init__(self, link, at: tuple, shift_m: float) -> None:
        self._link, self.at, self.shift_m = link, at, shift_m

    def __getattr__(self, name):
        return getattr(self._link, name)

    def poll(self):
        return [dataclasses.replace(s, x=s.x - self.shift_m)
                if type(s) is SonarDetection and any(abs(s.t - a) < 0.249 for a in self.at)
                else s for s in self._link.poll()]


def _fly_ghosts(task: tuple) -> dict:
    at, duration = task
    sc = parse_scenario(scenario_text(0.1, "", duration), "ident-guard-ghost", "test")
    sim, link, cfg = build(sc, 1, "fix")
    wrapped = _Ghosts(link, at, 0.4)
    log = Log()
    eng = Engine(wrapped, cfg, recorder=log)
    assert eng.command({"op": "arm"})["ok"]
    xs = []
    run_lockstep(eng, wrapped, duration, lambda e: xs.append(
        (e.t, true_wall_state_and_sonar(sim.eta, sim.nu, followed_wall(sim.world, sim.eta))[0])))
    return {"alerts": log.alerts, "modes": log.modes, "x": np.array(xs),
            "rejected": eng.fixes_rejected}


def test_one_near_ghost_inside_max_jump_is_not_taken_and_two_move_it_away_briefly():
    """SERVOING in 0.1 m/s: one strong ghost 0.4 m nearer than the wall (inside
    ``max_jump_x_m``) is rejected and never taken against the estimate; two in a row that
    agree are taken (the second, with its reason), and the vehicle is back at x_d."""
    one, two = run_tasks(_fly_ghosts, [((60.0,), 90.0), ((60.0, 60.5), 90.0)], jobs=2)
    assert not [a for a in one["alerts"] if "taken against the estimate" in a[2]]
    taken = [a for a in two["alerts"] if "taken against the estimate" in a[2]]
    assert len(taken) == 1 and "confirmed by the fix before" in taken[0][2], taken
    assert 60.4 < taken[0][0] < 61.5
    for r in (one, two):
        x = r["x"]
        late = x[x[:, 0] > 80.0, 1]
        assert abs(late.mean() - 2.5) < 0.1, late.mean()
        assert x[:, 1][x[:, 0] > 55.0].min() > 2.0   # never nearer: a near ghost moves it away
