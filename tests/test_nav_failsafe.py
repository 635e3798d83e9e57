"""A navigation FAILSAFE in a current (safety review of session 15, findings 3 and 4).

Finding 3: a navigation FAILSAFE (the DVL, the gyro or the depth stale, a navigation device's
link down) was zero thrust while the sonar still saw the wall, and a current set the vehicle
onto it. It now keeps clear of the wall on the sonar while the sonar has a fresh fix (eqs. 7-8
on the fused estimate, x and psi the fixes', holding the hold-off distance), zero thrust only
when the sonar is gone too, and on the sonar again at its next fix. Finding 4: ``arm`` was
taken in every armed mode; mid-flight it reset the fusion, the integrators and a surge
evasion under way. It is now refused unless DISARMED or FAILSAFE, nothing changed.

Real simulated runs at fix fidelity, scored on the simulator's true state (hull contacts, the
sonar head's closest approach, the true distance and depth); the flights per tick (the
ladder's calm off: every tick walks) and in the compiled stretches of ``sonarservo run`` give
the same results. No operator re-arm anywhere.
"""
from __future__ import annotations

import numpy as np
import pytest

from core.clock import run_lockstep
from core.engine import Engine
from core.engine.state import snapshot
from sim.experiments.executor import run_tasks
from sim.experiments.run import CSV_COLUMNS, run_scenario
from sim.scenario import PAPER_CALM, build, parse_scenario
from sim.truth import sonar_xy, true_wall_state
from test_lost_wall import Log   # (a recorder keeping the mode and alert records)

#: the DVL's bottom lock lost and the depth sensor unplugged for 60 s from 30 s
DVL_AND_DEPTH = """
[[faults]]
kind = "dvl_lock_loss"
start_s = 30.0
duration_s = 60.0

[[faults]]
kind = "unplugged"
device = "depth"
start_s = 30.0
duration_s = 60.0
"""
#: the DVL's bottom lock lost for 60 s from 30 s, and the sonar dark for 8 s of it
DVL_AND_SONAR = """
[[faults]]
kind = "dvl_lock_loss"
start_s = 30.0
duration_s = 60.0

[[faults]]
kind = "sonar_blackout"
start_s = 50.0
duration_s = 8.0
"""
#: the surge thruster stuck from 1 s, during the approach (it pushes ahead)
STUCK_SURGE = """
[[faults]]
kind = "thruster"
axis = "X"
mode = "stuck"
start_s = 1.0
duration_s = 30.0
"""


def scenario_text(current_mps: float, faults: str, duration_s: float) -> str:
    """paper-calm (x_d 2.5 m, the 20 % model error) with a current of ``current_mps`` straight
    at the wall from t = 0 and ``faults``."""
    text = PAPER_CALM.replace("duration_s = 120.0", f"duration_s = {float(duration_s)!r}")
    text = text.replace("settle_s = 40.0", "settle_s = 10.0")
    return text + f"""
[current]
speed_mps = {float(current_mps)!r}
direction_deg = 0.0
""" + faults


def fly_per_tick(text: str, duration_s: float, commands: tuple = ()) -> dict:
    """One flight per tick in lockstep (the ladder's calm off), ``commands`` ``(t, cmd)``
    given after the tick at ``t``: per tick the time, the true distance and depth, the thrust
    sent, the sonar head's clearance; the hull's contacts, the modes, the alerts, the acks."""
    sc = parse_scenario(text, "nav-failsafe", "test")
    sim, link, cfg = build(sc, 1, "fix")
    log = Log()
    eng = Engine(link, cfg, recorder=log)
    eng.calm_ticks = False
    assert eng.command({"op": "arm"})["ok"]
    rows, acks, changes, t0 = [], [], [], 0.0
    wall = sim.world.walls[0]

    def on_tick(e):
        eta = sim.eta
        rows.append((e.t, true_wall_state(eta, sim.nu, wall)[0], float(eta[2]), *e.tau,
                     sim.world.clearance(sonar_xy(eta))))
        if not changes or changes[-1][1] != e.mode:   # (as run_scenario's mode_changes)
            changes.append((round(e.t, 6), e.mode, e.mode_reason))

    for t, cmd in commands:
        run_lockstep(eng, link, t - t0, on_tick)
        before = snapshot(eng).as_json()
        acks.append((eng.t, eng.mode, eng.command(cmd), before == snapshot(eng).as_json()))
        t0 = t
    run_lockstep(eng, link, duration_s - t0, on_tick)
    a = np.array(rows)
    return {"t": a[:, 0], "x": a[:, 1], "z": a[:, 2], "tau": a[:, 3:7],
            "closest_m": float(a[:, 7].min()), "contacts": len(sim.contacts),
            "first_contact_s": sim.contacts[0][0] if sim.contacts else None,
            "modes": log.modes, "alerts": log.alerts, "acks": acks, "mode_changes": changes}


def _flight(task: tuple) -> dict:
    """A task of the module's flights: ``("tick", text, duration)`` per tick, ``("stretch",
    text, duration)`` as ``sonarservo run --fidelity fix`` flies it (compiled stretches)."""
    how, text, duration = task
    if how == "tick":
        return fly_per_tick(text, duration)
    out = run_scenario(parse_scenario(text, "nav-failsafe", "test"), 1, fidelity="fix",
                       stretch=True)
    s, ser = out["summary"], out["series"]
    cols = [c for c in CSV_COLUMNS if c != "mode"]
    return {"mode_changes": [tuple(m) for m in s["mode_changes"]], "contacts": s["collisions"],
            "stretched": s["stretch"], "x": ser[:, cols.index("x_true")],
            "tau": ser[:, [cols.index(c) for c in "XYZN"]]}


FLIGHTS = {"dvl+depth": (0.3, DVL_AND_DEPTH, 100.0), "dvl+sonar": (0.1, DVL_AND_SONAR, 70.0)}


@pytest.fixture(scope="module")
def flights():
    keys = [(name, how) for name in FLIGHTS for how in ("tick", "stretch")]
    tasks = [(how, scenario_text(*FLIGHTS[name][:2], FLIGHTS[name][2]), FLIGHTS[name][2])
             for name, how in keys]
    return dict(zip(keys, run_tasks(_flight, tasks, jobs=2)))


def _failsafes(r: dict) -> list[tuple[float, str]]:
    return [(t, why) for t, m, why in r["modes"] if m == "FAILSAFE"]


def test_a_long_dvl_loss_and_an_unplugged_depth_in_a_current_keep_clear_of_the_wall_on_the_sonar(
        flights):
    """0.3 m/s straight at the wall, the DVL and the depth gone for 60 s, no re-arm. Before this
    change: FAILSAFE zero thrust at 30.70 s, 157 hull contacts from 41.75 s (67 fixes accepted,
    133 rejected as the estimate stood still). Now: held off at x_d on the sonar, every fix
    accepted, no contact."""
    r = flights[("dvl+depth", "tick")]
    assert [m for _, m, _ in r["modes"]] == ["SEARCHING", "SERVOING", "FAILSAFE"], r["modes"]
    (t_fs, why), = _failsafes(r)
    assert 30.5 <= t_fs <= 30.8        # the depth's link down for link_down_timeout_s 0.5 s
    assert why.startswith("link down: depth (unplugged): keeping clear of the wall on the sonar "
                          "(a fix "), why
    assert "holding off it at 2.50 m, zero thrust if the sonar goes too" in why
    assert ("alarm", f"FAILSAFE: {why}") in [(lv, txt) for _, lv, txt in r["alerts"]]
    assert r["contacts"] == 0 and r["closest_m"] > 2.0, r["closest_m"]
    held = r["t"] >= t_fs + 5.0
    assert np.abs(r["x"][held] - 2.5).max() < 0.1, np.abs(r["x"][held] - 2.5).max()
    assert np.abs(r["tau"][held, 0]).min() > 5.0       # the current's force held against
    # no depth for 60 s: its error dropped, the heave integrator's force held (it drifted
    # 8 cm, against the depth rows winding up on a stale reading)
    assert np.abs(r["z"][r["t"] >= t_fs] - 0.75).max() < 0.15


def test_the_sonar_gone_too_is_zero_thrust_and_its_return_keeps_clear_again(flights):
    """0.1 m/s, the DVL gone, then 8 s of sonar blackout within it: on the sonar; 3 s after its
    last fix zero thrust (an alarm), the wall's estimate forgotten (no dead reckoning); at
    the sonar's first fix on it again. Before this change: zero thrust from 30.82 s, 230 hull
    contacts from 59.53 s."""
    r = flights[("dvl+sonar", "tick")]
    (t_fs, why), (t_zero, why_zero), (t_back, why_back) = _failsafes(r)
    assert why.startswith("navigation stale: dvl 1.02 s old: keeping clear of the wall on the "
                          "sonar"), why
    assert 52.4 <= t_zero <= 53.1, t_zero     # 3 s (lost_wall_timeout_s) after the last fix
    assert why_zero.startswith("no accepted sonar fix for 3.0 s and navigation stale: dvl ")
    assert why_zero.endswith(": zero thrust (nothing left to keep clear of the wall on; on the "
                             "sonar again at its next fix)")
    assert ("alarm", f"FAILSAFE: {why_zero}") in [(lv, txt) for _, lv, txt in r["alerts"]]
    assert 58.0 <= t_back <= 58.6, t_back      # the blackout over at 58 s: its first fix
    assert why_back.startswith("sonar fix again: keeping clear of the wall on the sonar (a fix ")
    t, tau = r["t"], r["tau"]
    assert not tau[(t > t_zero) & (t < t_back)].any()         # zero thrust in between
    assert np.abs(tau[(t > t_fs) & (t < t_zero)]).sum(axis=1).min() > 0.0
    assert np.abs(tau[t > t_back]).sum(axis=1).min() > 0.0
    assert r["x"][(t > t_back) & (t < t_back + 0.5)].min() < 2.35   # it drifted in the dark
    assert r["contacts"] == 0 and r["x"][t > t_fs].min() > 2.0
    assert r["x"][-1] == pytest.approx(2.5, abs=0.2)


@pytest.mark.parametrize("name", list(FLIGHTS))
def test_the_flight_in_compiled_stretches_is_the_per_tick_flight(flights, name):
    """``sonarservo run --fidelity fix`` (compiled stretches between events) flies the rules
    as the per-tick ladder does: the same mode changes and reasons, the same true distance and
    thrust at every tick."""
    tick, stretched = flights[(name, "tick")], flights[(name, "stretch")]
    assert stretched["mode_changes"] == tick["mode_changes"]
    assert 0.1 < stretched["stretched"]["share"] < 1.0, stretched["stretched"]
    assert stretched["contacts"] == tick["contacts"] == 0
    np.testing.assert_array_equal(stretched["x"], tick["x"])
    np.testing.assert_array_equal(stretched["tau"], tick["tau"])


@pytest.fixture(scope="module")
def stuck_surge():
    text = scenario_text(0.1, STUCK_SURGE, 40.0)
    return dict(zip(("arm", "none"), run_tasks(_arm_flight, [(text, ((6.0, {"op": "arm"}),)),
                                                              (text, ())], jobs=2)))


def _arm_flight(task: tuple) -> dict:
    text, commands = task
    return fly_per_tick(text, 40.0, commands)


def test_arm_during_a_surge_evasion_is_refused_and_the_evasion_goes_on(stuck_surge):
    """The surge stuck ahead from 1 s in a 0.1 m/s current at the wall: TOO NEAR's evasion at
    4.48 s. An ``arm`` at 6 s cancelled it (a new start: SEARCHING, the wall acquired, TOO NEAR
    again with the surge still stuck): 11 hull contacts, closest 0.009 m. Now it is refused
    with nothing changed, and the flight is the one without it (closest 0.88 m)."""
    r, ref = stuck_surge["arm"], stuck_surge["none"]
    (t, mode, ack, unchanged), = r["acks"]
    assert mode == "TOO NEAR" and not ack["ok"], ack
    assert ack["error"] == ("already armed in TOO NEAR: arm starts afresh only from DISARMED "
                            "or FAILSAFE (disarm first); nothing changed")
    assert unchanged                       # the engine's whole state as before the command
    assert r["modes"] == ref["modes"]
    evasion = next(why for _, m, why in r["modes"] if m == "TOO NEAR")
    assert evasion.startswith("surge not responding")
    np.testing.assert_array_equal(r["tau"], ref["tau"])
    assert r["contacts"] == 0 and r["closest_m"] > 0.8, r["closest_m"]


@pytest.mark.parametrize("mode", ["SERVOING", "TOO NEAR", "SEARCHING"])
def test_arm_when_already_armed_is_refused_with_nothing_changed(mode):
    """In a 0.2 m/s current at the wall: SEARCHING just after arming, SERVOING, TOO NEAR (the
    vehicle started 0.9 m off the wall); ``arm`` refused, the engine's state as before."""
    initial = "x = 0.9\n" if mode == "TOO NEAR" else "x = 4.0\n"
    text = scenario_text(0.2, "", 20.0).replace("x = 4.0\n", initial)
    sc = parse_scenario(text, "arm", "test")
    _, link, cfg = build(sc, 1, "fix")
    eng = Engine(link, cfg)
    assert eng.command({"op": "arm"})["ok"]
    run_lockstep(eng, link, {"SEARCHING": 0.02, "SERVOING": 10.0, "TOO NEAR": 1.0}[mode])
    assert eng.mode == mode, eng.mode_reason
    before = snapshot(eng).as_json()
    ack = eng.command({"op": "arm"})
    assert ack == {"ok": False, "op": "arm",
                   "error": f"already armed in {mode}: arm starts afresh only from DISARMED or "
                            f"FAILSAFE (disarm first); nothing changed"}
    assert snapshot(eng).as_json() == before
