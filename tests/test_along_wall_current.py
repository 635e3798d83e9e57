"""SERVOING's along-wall loop holds the asked speed against a current along the wall
(core.control ``integral_action``, :data:`core.control.ALONG_WALL_STEADY_S`): the
proportional sway loop leaves ~0.6 of the current as a speed error, beyond the integrator's
band (:data:`core.control.INTEGRAL_BAND`), and before session 18 the integrator never ran
(campaign #841: 0.09 m/s against 0.025 asked); now the error's low-pass is the evidence of a
current and the integrator runs out of the band, clipped to it.

The paper's waves, the paper's 0.025 m/s along the wall and a steady current along it of 0.1
and 0.2 m/s, both ways, at fix fidelity: once tick by tick (``Engine.tick``), once through the
compiled stretch (``Engine.quiet_tick`` between the frames), the two the same tick for tick.
From ``SETTLED_S`` after SERVOING began, the vehicle's true along-wall speed, averaged over each
``WINDOW_S`` (the waves' 1.5 s swing out of it), is within ``TOL_MPS`` of the asked; never
nearer than 1 m to the wall, never in LOST WALL; the integral force stays within its clamp.
"""
from __future__ import annotations

import numpy as np
import pytest

from flights import Polled, quiet_step
from core.control import ALONG_WALL_LIMIT_FRACTION
from core.engine import Engine
from core.modes import FAILSAFE, LOST_WALL, SERVOING
from sim.scenario import PAPER_WAVES, build, parse_scenario
from sim.truth import true_wall_state

#: the flight, s; the current along the wall, m/s (+: the way ydot_d > 0 goes, the wall's {I} y)
SECONDS = 200.0
CURRENTS = (0.1, -0.1, 0.2, -0.2)
#: from SERVOING's start (the approach is flown in it) to the speed held, s: the evidence of
#: the current comes within 5-20 s, then the integrator's slow pole ``ki_y / (kv + D')``,
#: D' the slope of the water's damping at the speed through it, takes the error on: ~25 s in
#: 0.1 m/s, ~40 s against 0.2 m/s (its 10 N at the flight's end; the means of
#: -0.2's windows 0.0163 m/s from 120 s, 0.0225 at 195 s)
SETTLED_S = 120.0
#: the averaging window (the waves' swing out of it), s, and the bound on its mean, m/s
WINDOW_S = 15.0
TOL_MPS = 0.01


def scenario(current: float):
    """The paper's waves, a steady current along the wall from the start."""
    text = PAPER_WAVES.replace("duration_s = 120.0", f"duration_s = {SECONDS}") + f"""
[current]
speed_mps = {abs(current)}
direction_deg = {90.0 if current > 0 else 270.0}
"""
    return parse_scenario(text, f"along-wall-current-{current:+g}",
                          "tests/test_along_wall_current.py")


def fly(current: float, quiet: bool, seed: int = 3):
    """The flight (``quiet``: through the compiled stretch between frames); returns (each
    tick's record: t, mode, reason, tau, the integral force; the true along-wall speed, m/s;
    the true distance to the wall, m; the engine)."""
    sim, link, cfg = build(scenario(current), seed, "fix")
    polled = Polled(link)
    eng = Engine(polled, cfg)
    assert eng.command({"op": "arm"})["ok"]
    wall = sim.world.walls[0]
    rows = np.zeros((16, 8))
    records, speeds, dists = [], [], []
    for _ in range(int(round(SECONDS / cfg.period_s))):
        link.advance(cfg.period_s)
        if quiet:
            rows, _ = quiet_step(eng, polled, rows)
        else:
            eng.tick()
        records.append((eng.t, eng.mode, eng.mode_reason, eng.tau.tolist(),
                        eng.follower.integral_force.tolist()))
        x, _, _, ydot = true_wall_state(sim.eta, sim.nu, wall)
        speeds.append(ydot)
        dists.append(x)
    return records, np.array(speeds), np.array(dists), eng


_FLIGHTS: dict = {}


def flight(current: float, quiet: bool):
    key = (current, quiet)
    if key not in _FLIGHTS:
        _FLIGHTS[key] = fly(current, quiet)
    return _FLIGHTS[key]


def window_means(speeds: np.ndarray, k0: int, period: float) -> np.ndarray:
    """The mean true along-wall speed over each WINDOW_S from tick ``k0`` on, m/s."""
    n = int(round(WINDOW_S / period))
    tail = speeds[k0:]
    tail = tail[:len(tail) // n * n]
    return tail.reshape(-1, n).mean(axis=1)


def assert_holds_speed(records, speeds, dists, eng):
    modes = [r[1] for r in records]
    assert SERVOING in modes, "never servoed"
    k0 = modes.index(SERVOING)
    assert LOST_WALL not in modes[k0:], [m for m in eng.alerts if "LOST" in m["text"]][:3]
    assert all(m == SERVOING for m in modes[k0:]), sorted(set(modes[k0:]))
    per = eng.config.period_s
    settled = k0 + int(round(SETTLED_S / per))
    assert settled < len(records) - int(round(2 * WINDOW_S / per)), "too little of it servoed"
    means = window_means(speeds, settled, per)
    asked = eng.follower.setpoint.ydot_d
    assert np.max(np.abs(means - asked)) <= TOL_MPS, (asked, means.round(4).tolist())
    assert np.min(dists) >= 1.0, float(np.min(dists))
    lim = ALONG_WALL_LIMIT_FRACTION * float(eng.follower.model.tau_max[1])
    f_y = np.array([r[4][1] for r in records])
    assert np.max(np.abs(f_y)) <= lim + 1e-12
    return f_y


@pytest.mark.parametrize("current", CURRENTS)
def test_servoing_holds_the_asked_speed_in_a_current_tick_by_tick(current):
    f_y = assert_holds_speed(*flight(current, False))
    assert f_y[-1] * current < 0.0   # the integral force holds against the current


@pytest.mark.parametrize("current", CURRENTS)
def test_servoing_holds_the_asked_speed_in_a_current_through_the_stretch_as_tick_by_tick(current):
    got = flight(current, True)
    assert_holds_speed(*got)
    ref = flight(current, False)
    for i, (a, b) in enumerate(zip(ref[0], got[0])):
        assert a == b, f"tick {i} (t = {a[0]:.2f} s) differs"
    assert np.array_equal(ref[1], got[1])


# -- a corner in a current along the wall -------------------------------------------------
#: tank-circuit, a 0.2 m/s current along its first wall (north: towards its first corner, or
#: away), fix fidelity, seed 1, through the compiled stretch and per tick. Before session
#: 18 the speed loop let the current carry the vehicle at ~0.17 m/s into the first corner:
#: a corner not confirmed, turned again, 69 contacts, 0.15 m from a wall; now 2 corners
#: turned, no contact, 0.81 m at the closest.
CORNER_SECONDS = 150.0


def _corner_flight(task: tuple) -> dict:
    from sim.experiments.run import run_scenario
    from sim.scenario import BUILTINS
    current, stretch = task
    sc = parse_scenario(BUILTINS["tank-circuit"] + f"\n[current]\nspeed_mps = {abs(current)}\n"
                        f"direction_deg = {0.0 if current > 0 else 180.0}\n",
                        f"tank-current-{current:+g}", "tests/test_along_wall_current.py")
    s = run_scenario(sc, 1, CORNER_SECONDS, keep_series=False, fidelity="fix",
                     stretch=stretch)["summary"]
    return {k: s[k] for k in ("mode_changes", "corners_turned", "collisions", "closest_wall_m",
                              "final_mode")}


CORNER_CASES = [(c, stretch) for c in (0.2, -0.2) for stretch in (True, False)]


@pytest.fixture(scope="module")
def corner_flights():
    from sim.experiments.executor import run_tasks
    return dict(zip(CORNER_CASES, run_tasks(_corner_flight, CORNER_CASES, jobs=2)))


@pytest.mark.parametrize("current", (0.2, -0.2))
def test_a_corner_in_a_current_along_the_wall_is_turned_without_contact(corner_flights, current):
    got, ref = corner_flights[(current, True)], corner_flights[(current, False)]
    assert got == ref   # the compiled stretch flies it as tick by tick
    modes = [m[1] for m in got["mode_changes"]]
    assert got["collisions"] == 0 and LOST_WALL not in modes, got["mode_changes"]
    assert got["closest_wall_m"] >= 0.5, got["closest_wall_m"]
    assert FAILSAFE not in modes
    if current > 0:   # carried towards the corner: both corners of the first 150 s turned
        assert got["corners_turned"] == 2, got["mode_changes"]


# -- campaign run #841: waves that swing the error, a current along the wall ----------------
#: `sonarservo campaign paper-waves --runs 1000 --duration 300 --fidelity fix` run 841 (seed
#: 935836933; its DVL fault at 176 s left out): waves 0.28 m / 2.0 s swing the along-wall error
#: by +-0.08 m/s about a mean of +0.03, 0.096 m/s of current at 116.8 deg. The band's rule
#: integrates only the ticks within +-0.05 m/s (the integrator stalls with the mean off) and
#: the 10 s low-pass (0.030-0.034) stayed below the old gate, the band itself: SERVOING ran at
#: 0.0575 m/s against 0.025 asked. With the 30 s low-pass and its 0.025 m/s gate
#: (core.control ``ALONG_WALL_GATE_MPS``): 0.0355 m/s from 60 s (paper-waves' 30 s low-pass
#: peaks 0.010-0.015 m/s, below the gate: check4 the same).
def _run_841_text() -> str:
    """Campaign run 841's scenario as the campaign makes it, 150 s, its fault left out."""
    from sim.experiments.campaign import _base_text, run_text
    text = run_text(_base_text("paper-waves"), "paper-waves", 0, 841, 150.0, 0.5, 0.1)
    return text.split("[[faults]]")[0]


def _fly_841(quiet: bool):
    sim, link, cfg = build(parse_scenario(_run_841_text(), "campaign-841", "tests"), None, "fix")
    polled = Polled(link)
    eng = Engine(polled, cfg)
    assert eng.command({"op": "arm"})["ok"]
    wall, rows, modes, speeds = sim.world.walls[0], np.zeros((16, 8)), [], []
    for _ in range(int(round(150.0 / cfg.period_s))):
        link.advance(cfg.period_s)
        if quiet:
            rows, _ = quiet_step(eng, polled, rows)
        else:
            eng.tick()
        modes.append(eng.mode)
        speeds.append(true_wall_state(sim.eta, sim.nu, wall)[3])
    return modes, np.array(speeds), eng


def test_campaign_841s_along_wall_speed_in_waves_and_a_current_both_paths():
    modes, speeds, eng = _fly_841(True)
    k60 = int(round(60.0 / eng.config.period_s))
    assert all(m == SERVOING for m in modes[k60:]), sorted(set(modes[k60:]))
    mean = float(speeds[k60:].mean())
    assert abs(mean - 0.025) < 0.015, mean   # (was 0.0575: 0.0325 off)
    ref_modes, ref_speeds, _ = _fly_841(False)
    assert ref_modes == modes and np.array_equal(ref_speeds, speeds)
