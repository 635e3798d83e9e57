"""The ladder's calm ticks (core.engine.ladder, core.engine.machine.Calm): a tick on which the
last walk's calm holds checks it instead of walking, and must change nothing: the same
modes, reasons, alerts and thrust at the same ticks as an engine that walks every tick
(``calm_ticks = False``), through faults, a current and the operator's commands."""
from __future__ import annotations

import tomllib
from dataclasses import replace

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.clock import run_lockstep
from core.engine import Engine
from core.recording.base import EngineRecorder
from sim.experiments.campaign import to_toml
from sim.scenario import BUILTINS, build, parse_scenario


class Walking(Engine):
    """The reference: every tick walks the ladder."""

    calm_ticks = False


class _Log(EngineRecorder):
    def __init__(self) -> None:
        self.events: list[tuple] = []

    def write(self, kind: str, t: float, payload: dict) -> None:
        if kind == "mode":
            self.events.append(("mode", round(t, 2), payload["from"], payload["to"],
                                payload["reason"]))
        elif kind == "alert":
            self.events.append(("alert", round(t, 2), payload["level"], payload["text"]))


def _scenario(base: str, current: tuple[float, float], faults: list[dict], seed: int,
              **tables):
    """The built-in ``base`` with a current (speed m/s, towards deg) and ``faults``, as
    ``sonarservo run`` parses a written scenario (the fault validated as a campaign's);
    ``tables``: its tables' keys replaced (a table given drops the scenario's schedule)."""
    data = tomllib.loads(BUILTINS[base])
    data["current"] = {"speed_mps": current[0], "direction_deg": current[1]}
    data["faults"] = faults
    for name, keys in tables.items():
        data.setdefault(name, {}).update(keys)
        data.pop("schedule", None)
    return parse_scenario(to_toml(data), "calm", "test"), seed


#: wall-end's wall 8 m long, the vehicle 2.6 m off it travelling 0.2 m/s: WALL END at ~22 s
SHORT_WALL = {"world": {"length_m": 8.0}, "setpoint": {"ydot_d": 0.2, "x_d": 2.5},
              "initial": {"x": 2.6, "psi_deg": 0.0}}


def _fly(engine_cls, sc, seed: int, duration: float, commands: dict, **config) -> dict:
    """Fly ``sc`` at fix fidelity in lockstep with an ``engine_cls`` engine (``config``:
    EngineConfig keys over the scenario's), the faults' re-arms and ``commands`` (tick index
    -> command) applied between ticks; the mode changes and alerts in order, and each tick's
    mode, reason and thrust."""
    _, link, cfg = build(sc, seed, fidelity="fix")
    cfg = replace(cfg, **config)
    log = _Log()
    eng = engine_cls(link, cfg, recorder=log)
    assert eng.command({"op": "arm"})["ok"]
    ticks: list[tuple] = []
    calm: list[str] = []   # the mode of each tick that ended calm

    def on_tick(e) -> None:
        if link.faults is not None:
            link.faults.on_tick(e, e.t)
        ticks.append((round(e.t, 2), str(e.mode), e.mode_reason, tuple(e.tau.tolist())))
        if e._calm is not None:
            calm.append(str(e.mode))
        cmd = commands.get(len(ticks))
        if cmd is not None:
            log.events.append(("command", round(e.t, 2), repr(cmd), repr(e.command(cmd))))

    run_lockstep(eng, link, duration, on_tick)
    return {"events": log.events, "ticks": ticks, "calm": calm}


def _fly_both(sc, seed: int, duration: float, commands: dict, **config) -> dict:
    """:func:`_fly` with the calm engine and with one walking every tick (which is never
    calm): the same events in order and the same mode, reason and thrust every tick; the
    calm engine's flight."""
    calm = _fly(Engine, sc, seed, duration, commands, **config)
    walk = _fly(Walking, sc, seed, duration, commands, **config)
    assert walk["calm"] == []
    assert calm["events"] == walk["events"]
    for ta, tb in zip(calm["ticks"], walk["ticks"]):
        assert ta == tb
    assert len(calm["ticks"]) == len(walk["ticks"])
    return calm


FAULTS = st.sampled_from([
    None,
    {"kind": "thruster", "axis": "X", "mode": "stuck", "rearm_after_s": 2.0},
    {"kind": "thruster", "axis": "X", "mode": "weak", "gain": 0.2},
    {"kind": "dvl_lock_loss", "rearm_after_s": 1.0},
    {"kind": "sonar_blackout"},
    {"kind": "gyro_invalid", "rearm_after_s": 1.0},
    {"kind": "unplugged", "device": "depth", "rearm_after_s": 1.0},
    {"kind": "current_surge", "speed_mps": 0.4, "direction_deg": 0.0},
])
COMMANDS = st.sampled_from([
    {"op": "disarm"}, {"op": "arm"}, {"op": "stop"}, {"op": "ident"}, {"op": "ident_stop"},
    {"op": "set", "key": "x_d", "value": 1.1}, {"op": "set", "key": "x_d", "value": 1.6},
    {"op": "set", "key": "x_d", "value": 2.5},
    {"op": "set", "key": "ydot_d", "value": -0.2}, {"op": "set", "key": "ydot_d", "value": 0.0},
])


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(base=st.sampled_from([("paper-calm", {}), ("paper-waves", {}), ("wall-end", {}),
                             ("wall-end", SHORT_WALL)]),
       current=st.tuples(st.floats(0.0, 0.3), st.floats(0.0, 360.0)),
       fault=FAULTS, start=st.floats(2.0, 14.0), length=st.floats(0.5, 12.0),
       seed=st.integers(1, 10_000),
       commands=st.dictionaries(st.integers(1, 1500), COMMANDS, max_size=4),
       nav_stale_s=st.sampled_from([1.0, 0.4]), lost_s=st.sampled_from([(10.0, 30.0), (2.0, 5.0)]),
       failsafe_action=st.sampled_from(["zero", "hold", "surface"]))
def test_calm_ticks_give_the_modes_reasons_alerts_and_thrust_of_a_walk_every_tick(
        base, current, fault, start, length, seed, commands, nav_stale_s, lost_s,
        failsafe_action):
    """Random scenarios (a current, one fault, up to four operator commands at random ticks:
    DISARMED, FAILSAFE, IDENT, TOO NEAR by a setpoint near the standoff, WALL END on a short
    wall; the navigation timeout the default or shorter than the fusion's holds, the
    lost-wall alarm and FAILSAFE the defaults or within the run, each failsafe action)
    flown 30 s by both engines: the same mode changes with their reasons, the same alerts
    and commands' acks in the same order, the same mode, reason and thrust every tick."""
    faults = [] if fault is None else [{**fault, "start_s": start, "duration_s": length}]
    sc, seed = _scenario(base[0], current, faults, seed, **base[1])
    config = dict(nav_stale_timeout_s=nav_stale_s, lost_hold_s=lost_s[0],
                  lost_failsafe_s=lost_s[1], failsafe_action=failsafe_action)
    _fly_both(sc, seed, 30.0, commands, **config)


def test_a_quiet_run_is_calm_on_most_ticks_and_walks_on_its_events():
    """paper-waves in a 0.2 m/s current across the wall, 30 s: after the approach, most
    ticks are calm (the walk only on the calm's deadlines and events), and nothing differs
    from walking every tick."""
    sc, seed = _scenario("paper-waves", (0.2, 90.0), [], 3)
    calm = _fly_both(sc, seed, 30.0, {})
    assert len(calm["calm"]) > 0.8 * len(calm["ticks"]), (len(calm["calm"]), len(calm["ticks"]))


def test_a_stuck_surge_thruster_is_evaded_at_the_same_tick_as_by_the_walk():
    """The surge thruster stuck full ahead on the approach (tests/test_actuator_fault.py's):
    the monitor's fault comes in a calm tick (its tick look), the walk that follows takes
    the evasion at that tick, as the engine walking every tick; the evasion holds clear (the
    distance integrator had not learnt the sea 0.5 s after the arm: nothing says the sea is
    calm, so no cut: session 17's ``sea_calm``) and SERVOING again once the fault is over."""
    faults = [{"kind": "thruster", "axis": "X", "mode": "stuck", "start_s": 0.5,
               "duration_s": 20.0}]
    sc, seed = _scenario("paper-calm", (0.1, 90.0), faults, 1)
    calm = _fly_both(sc, seed, 25.0, {})
    modes = [e[3] for e in calm["events"] if e[0] == "mode"]
    assert "TOO NEAR" in modes and "FAILSAFE" not in modes and modes[-1] == "SERVOING", modes


def test_the_lost_wall_clock_alarm_and_failsafe_come_at_the_walks_ticks():
    """A sonar blackout of 35 s in a 0.2 m/s current: LOST WALL (calm between the lost-wall
    clock's deadlines), its alarm at lost_hold_s and its FAILSAFE at lost_failsafe_s at the
    same ticks and with the same reasons as walking every tick."""
    faults = [{"kind": "sonar_blackout", "start_s": 8.0, "duration_s": 35.0}]
    sc, seed = _scenario("paper-calm", (0.2, 90.0), faults, 2)
    calm = _fly_both(sc, seed, 45.0, {})
    modes = [e[3] for e in calm["events"] if e[0] == "mode"]
    assert "LOST WALL" in modes and "FAILSAFE" in modes, modes
    assert any(a[0] == "alert" and a[2] == "alarm" and "lost_hold_s" in a[3]
               for a in calm["events"])
    lost = sum(1 for t in calm["ticks"] if t[1] == "LOST WALL")
    assert calm["calm"].count("LOST WALL") > 0.8 * lost, (calm["calm"].count("LOST WALL"), lost)


def test_a_dvl_lock_lost_while_calm_is_a_navigation_failsafe_at_the_walks_tick():
    """The DVL's bottom lock lost at 8 s while SERVOING in a 0.2 m/s current, with a
    navigation timeout (0.4 s) shorter than the fusion's hold of the DVL (the estimate stays
    valid past it): the calm's deadline (the DVL's last sample + nav_stale_timeout_s) ends it
    in time for the navigation FAILSAFE at the walk's tick, with its reason, and the re-arm
    after it."""
    faults = [{"kind": "dvl_lock_loss", "start_s": 8.0, "duration_s": 3.0,
               "rearm_after_s": 1.0}]
    sc, seed = _scenario("paper-calm", (0.2, 90.0), faults, 4)
    calm = _fly_both(sc, seed, 16.0, {}, nav_stale_timeout_s=0.4)
    stale = [e for e in calm["events"] if e[0] == "mode" and e[3] == "FAILSAFE"]
    assert stale and stale[0][4].startswith("navigation stale: dvl"), calm["events"]
    assert calm["calm"].count("SERVOING") > 200
    # the latched FAILSAFE (armed: the navigation's) is calm until the re-arm
    failsafe = sum(1 for t in calm["ticks"] if t[1] == "FAILSAFE")
    assert calm["calm"].count("FAILSAFE") > 0.9 * failsafe > 100, (calm["calm"].count("FAILSAFE"),
                                                                   failsafe)


def test_corners_turned_in_the_tank_circuit_at_the_walks_ticks():
    """tank-circuit (corners: the fixes' wall lines ahead, CORNER, WALL END) in a 0.1 m/s
    current, 130 s (two corners turned, at ~82 and ~121 s: since session 18 the along-wall loop
    holds the asked speed against the current's part along the wall, which had carried the
    vehicle to both within 100 s): the same as walking every tick, with calm ticks between
    the corners."""
    sc, seed = _scenario("tank-circuit", (0.1, 45.0), [], 1)
    calm = _fly_both(sc, seed, 130.0, {})
    modes = [e[3] for e in calm["events"] if e[0] == "mode"]
    assert modes.count("CORNER") == 2, modes
    assert calm["calm"].count("SERVOING") > 0.5 * sum(1 for t in calm["ticks"] if t[1] == "SERVOING")


def test_a_setpoint_near_the_standoff_is_too_near_at_the_walks_tick():
    """x_d set to 1.1 m (just beyond the 1.0 m standoff) at 6 s in waves and a 0.2 m/s
    current: calm on the way in, the standoff rule's x - 2 sigma_x watched every tick, TOO
    NEAR at the walk's tick with its reason (fails when the calm does not watch it)."""
    sc, seed = _scenario("paper-waves", (0.2, 90.0), [], 2)
    cmds = {300: {"op": "set", "key": "x_d", "value": 1.1}}
    calm = _fly_both(sc, seed, 16.0, cmds)
    near = [e for e in calm["events"] if e[0] == "mode" and e[3] == "TOO NEAR"]
    assert near and "below the standoff" in near[0][4], calm["events"]
    assert calm["calm"].count("SERVOING") > 300


def _modes(flight: dict) -> list[tuple]:
    """The flight's mode changes: (t, to, reason)."""
    return [(e[1], e[3], e[4]) for e in flight["events"] if e[0] == "mode"]


def _calm_share(flight: dict, mode: str) -> float:
    """The share of ``mode``'s ticks that ended calm."""
    n = sum(1 for t in flight["ticks"] if t[1] == mode)
    assert n > 0, (mode, _modes(flight))
    return flight["calm"].count(mode) / n


def test_too_near_is_calm_while_it_backs_off_and_back_to_servoing_at_the_walks_tick():
    """x_d 1.1 m at 6 s (TOO NEAR, whose standoff rule gives its own reason every tick while
    ``x - 2 sigma_x`` is below the standoff + 0.2 m), then 2.0 m at 20 s, in waves and a
    0.2 m/s current: calm through TOO NEAR, watching ``x - 2 sigma_x`` from above, and
    back to SERVOING ("backed off to ...") at the walk's tick (fails when the calm does
    not watch it)."""
    sc, seed = _scenario("paper-waves", (0.2, 90.0), [], 2)
    cmds = {300: {"op": "set", "key": "x_d", "value": 1.1},
            1000: {"op": "set", "key": "x_d", "value": 2.0}}
    calm = _fly_both(sc, seed, 30.0, cmds)
    modes = _modes(calm)
    assert [m[1] for m in modes[-2:]] == ["TOO NEAR", "SERVOING"], modes
    assert modes[-1][2].startswith("backed off to"), modes
    assert _calm_share(calm, "TOO NEAR") > 0.9


def test_too_near_on_dead_reckoning_backs_off_calm_and_returns_to_lost_wall_at_the_walks_tick():
    """A sonar blackout of 20 s at 6 s with x_d 1.1 m in a 0.3 m/s current towards the wall
    (tests/test_lost_wall.py's case): LOST WALL, TOO NEAR on dead reckoning, backed off on
    dead reckoning to LOST WALL, the wall reacquired: calm in each, the changes at the
    walk's ticks with their reasons."""
    faults = [{"kind": "sonar_blackout", "start_s": 6.0, "duration_s": 20.0}]
    sc, seed = _scenario("paper-calm", (0.3, 90.0), faults, 2)
    calm = _fly_both(sc, seed, 30.0, {200: {"op": "set", "key": "x_d", "value": 1.1}})
    modes = _modes(calm)
    assert [m[1] for m in modes[2:]] == ["LOST WALL", "TOO NEAR", "LOST WALL", "SERVOING"], modes
    assert modes[4][2].startswith("backed off on dead reckoning"), modes
    assert _calm_share(calm, "TOO NEAR") > 0.9 and _calm_share(calm, "LOST WALL") > 0.9


def test_a_stop_and_a_disarm_are_calm_until_the_operator_arms_again():
    """``stop`` (FAILSAFE, latched, the link disarmed) and ``disarm`` (DISARMED) at 6 s, in a
    0.1 m/s current, ``arm`` at 14 s: calm until the arm, then SEARCHING and SERVOING at the
    walk's ticks."""
    for op, mode in (("stop", "FAILSAFE"), ("disarm", "DISARMED")):
        sc, seed = _scenario("paper-calm", (0.1, 90.0), [], 1)
        calm = _fly_both(sc, seed, 20.0, {300: {"op": op}, 700: {"op": "arm"}})
        modes = _modes(calm)
        assert [m[1] for m in modes[2:]] == [mode, "SEARCHING", "SERVOING"], modes
        assert _calm_share(calm, mode) > 0.95


def test_the_lost_wall_failsafe_zero_holds_off_the_wall_at_the_walks_tick():
    """A sonar blackout from 6 s in a 0.3 m/s current towards the wall, the lost-wall
    FAILSAFE at 4 s with action zero: zero thrust, calm, while the dead-reckoned wall's
    ``x - 2 sigma_x`` is beyond the standoff + 0.5 m, then the alarm and the hold-off at the
    walk's tick (fails when the calm does not watch it)."""
    faults = [{"kind": "sonar_blackout", "start_s": 6.0, "duration_s": 30.0}]
    sc, seed = _scenario("paper-calm", (0.3, 0.0), faults, 2)
    calm = _fly_both(sc, seed, 25.0, {}, lost_hold_s=2.0, lost_failsafe_s=4.0,
                     failsafe_action="zero")
    modes = _modes(calm)
    assert [m[1] for m in modes[2:]] == ["LOST WALL", "FAILSAFE", "FAILSAFE"], modes
    assert modes[-1][2].startswith("action zero: the last known wall may be"), modes
    assert _calm_share(calm, "FAILSAFE") > 0.9


def test_wall_end_is_held_calm_and_left_at_the_walks_tick():
    """An 8 m wall travelled at 0.2 m/s in a 0.1 m/s current: WALL END at its end, calm
    between the fixes while holding (none of them starting a run of clear fixes), and,
    ydot_d reversed at 30 s, SERVOING again after 0.9 s of clear fixes ("wall end no longer
    ahead") at the walk's tick."""
    sc, seed = _scenario("wall-end", (0.1, 90.0), [], 1, **SHORT_WALL)
    calm = _fly_both(sc, seed, 40.0, {1500: {"op": "set", "key": "ydot_d", "value": -0.2}})
    modes = _modes(calm)
    assert [m[1] for m in modes[2:]] == ["WALL END", "SERVOING"], modes
    assert modes[-1][2] == "wall end no longer ahead", modes
    assert _calm_share(calm, "WALL END") > 0.8
