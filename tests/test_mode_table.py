"""The engine's mode table (core/modes.py) is the one source of the mode rules: the docs
are rendered from it and fail here when they drift; the MAVLink codes, console styles and
exporter levels are derived from it; every mode change the engine's code makes is a row."""
from __future__ import annotations

import ast
import json
from enum import StrEnum
from pathlib import Path

import numpy as np
import pytest

from core.modes import (DOC_BLOCKS, MODE_PROPS, STAGES, TRANSITIONS, Mode, render_block)
from helpers import SilencedAfter

REPO = Path(__file__).resolve().parents[1]


def test_docs_mode_tables_match_the_transition_table():
    for rel, blocks in DOC_BLOCKS.items():
        text = (REPO / rel).read_text()
        for name, render in blocks:
            want = render_block(text, name, render())
            assert want == text, (f"{rel}: block modes:{name} drifted from core/modes.py; "
                                  f"run: python -m core.modes --write")


def test_a_changed_row_shows_as_drift():
    text = (REPO / "docs/ARCHITECTURE.md").read_text()
    edited = text.replace("| wall | CORNER | SERVOING |", "| wall | CORNER | SEARCHING |")
    assert edited != text
    _, render = dict((k, (k, r)) for k, r in DOC_BLOCKS["docs/ARCHITECTURE.md"])["transitions"]
    assert render_block(edited, "transitions", render()) == text


def test_mode_values_are_the_strings_recordings_hold():
    assert [m.value for m in Mode] == ["DISARMED", "SEARCHING", "SERVOING", "WALL END", "CORNER",
                                       "TOO NEAR", "LOST WALL", "FAILSAFE", "IDENT"]
    assert json.dumps({"mode": Mode.LOST_WALL}) == '{"mode": "LOST WALL"}'
    assert f"{Mode.TOO_NEAR}: x" == "TOO NEAR: x" and Mode.WALL_END == "WALL END"


def test_mavlink_console_and_exporter_take_the_mode_table():
    from console.widgets.panels import ACT_MODES, MODE_STYLES
    from core.drivers.mavlink import MODE_CODES
    from core.recording.build import ALERT_LEVELS, MODE_LEVELS
    codes = {m.value: p.code for m, p in MODE_PROPS.items()}
    assert MODE_CODES == codes and len(set(codes.values())) == len(Mode)
    # the five codes ground stations knew before the other modes came
    assert [codes[m] for m in ("DISARMED", "SEARCHING", "SERVOING", "LOST WALL", "FAILSAFE")] == [0, 1, 2, 3, 4]
    assert {m: MODE_STYLES[m] for m in codes} == {m.value: p.style for m, p in MODE_PROPS.items()}
    assert ACT_MODES == {m.value: p.act for m, p in MODE_PROPS.items() if p.act}
    assert MODE_LEVELS == {m.value: ALERT_LEVELS[p.level] for m, p in MODE_PROPS.items()}


def _set_mode_targets() -> set[str]:
    """Every mode named as the first argument of ``set_mode`` in core/engine/*.py."""
    names = {m.name: m for m in Mode}
    out = set()
    for f in sorted((REPO / "core/engine").glob("*.py")):
        for node in ast.walk(ast.parse(f.read_text())):
            if (isinstance(node, ast.Call)
                    and getattr(node.func, "attr", None) in ("set_mode", "_set_mode")
                    and node.args and isinstance(node.args[0], ast.Name)):
                out.add(names[node.args[0].id])
    return out


def test_every_mode_the_engine_enters_has_a_row_and_every_row_a_stage():
    # outside the table's walk, set_mode is called by the events' handlers (commands, a link
    # error, the fix path, the IDENT start): each names a mode some event row enters
    targets = _set_mode_targets()
    event_rows = [t for t in TRANSITIONS if not STAGES[t.stage].walked]
    assert targets <= {t.to for t in event_rows}, targets
    assert all(t.stage in STAGES and t.when for t in TRANSITIONS)
    for m in Mode:   # every mode is entered by some row and left by some row
        assert any(t.to == m for t in TRANSITIONS), m
        assert any(t.leaves(m) and t.to != m for t in TRANSITIONS), m


def test_every_name_in_the_table_is_a_registered_guard_action_or_handler():
    from core.engine import Engine
    g, a = Engine.guards, Engine.actions
    for t in TRANSITIONS:
        if STAGES[t.stage].walked:
            assert t.guard in g and (not t.needs or t.needs in g), t
        else:   # an event: the engine method where it happens
            assert callable(getattr(Engine, t.guard, None)) and not t.needs, t
        assert all(name in a for name in (t.enter, t.then) if name), t
    for st in STAGES.values():
        assert (not st.look or st.look in a) and (not st.holds or st.holds in g), st
        assert not st.needs or (st.needs in g and st.walked), st
    assert all(not p.on_exit or p.on_exit in a for p in MODE_PROPS.values())
    # and nothing registered that no row, stage or mode names
    named = ({t.guard for t in TRANSITIONS} | {t.needs for t in TRANSITIONS}
             | {t.enter for t in TRANSITIONS}
             | {t.then for t in TRANSITIONS} | {s.look for s in STAGES.values()}
             | {s.holds for s in STAGES.values()} | {s.needs for s in STAGES.values()}
             | {p.on_exit for p in MODE_PROPS.values()})
    assert set(g) | set(a) <= named, (set(g) | set(a)) - named


def test_a_row_out_of_the_ladders_order_or_naming_no_stage_is_refused():
    from core.modes import MODE_TABLE, ModeTable, Transition
    late = Transition((Mode.SEARCHING,), Mode.SERVOING, "acquire", when="x", guard="wall_acquired")
    with pytest.raises(ValueError, match="out of the ladder's order"):
        ModeTable(MODE_PROPS, STAGES, TRANSITIONS + (late,))
    with pytest.raises(ValueError, match="'nowhere' is not a stage"):
        MODE_TABLE.with_rows(rows=(Transition((Mode.SEARCHING,), Mode.SERVOING, "nowhere",
                                              when="x", guard="wall_acquired"),))
    with pytest.raises(ValueError, match="'PARKED' has no properties"):
        MODE_TABLE.with_rows(rows=(Transition((Mode.SERVOING,), "PARKED", "wall", when="x",
                                              guard="wall_acquired"),))
    # with_rows puts a row last in its stage: the order holds
    t = MODE_TABLE.with_rows(rows=(late,)).transitions
    k = t.index(late)
    assert t[k - 1].stage == "acquire" and t[k + 1].stage == "lost"


class Extra(StrEnum):
    """A mode that is not the engine's: the worked example of docs/ARCHITECTURE.md."""

    DOCKED = "DOCKED"


def test_a_mode_added_with_its_props_rows_and_law_is_flown_by_the_unchanged_engine():
    """docs/ARCHITECTURE.md "Adding a mode": DOCKED, one enumeration entry (with its
    properties), two rows (in, and out after 5 s) and a control law (zero thrust, armed), on
    an Engine subclass that changes nothing else. Flown in paper-calm's simulator, with a
    current that sets the vehicle off the wall while it sits there (the disturbance)."""
    from core.clock import run_lockstep
    from core.engine import Engine
    from core.engine.laws import CONTROL_LAWS
    from core.modes import MODE_TABLE, ModeProps, Transition
    from helpers import armed_in_a_current

    def settled_on_the_wall(e, s):   # the guard: a reason, or None
        if s.t >= 30.0 and abs(s.est.x - e.follower.setpoint.x_d) < 0.05:
            return f"settled at {s.est.x:.2f} m: docked"
        return None

    def docked_for_5_s(e, s):
        return "undocked after 5 s" if s.t - e.docked_t >= 5.0 else None

    def note_docked(e, s):           # the enter action
        e.docked_t = s.t

    table = MODE_TABLE.with_rows(
        props={Extra.DOCKED: ModeProps(False, False, 9, "black on blue", None, "info",
                                       alert=True)},
        rows=(Transition((Mode.SERVOING,), Extra.DOCKED, "wall", when="settled",
                         guard="settled_on_the_wall", enter="note_docked", settles=True),
              Transition((Extra.DOCKED,), Mode.SEARCHING, "wall", when="5 s docked",
                         guard="docked_for_5_s")))

    class DockingEngine(Engine):
        mode_table = table
        guards = {**Engine.guards, "settled_on_the_wall": settled_on_the_wall,
                  "docked_for_5_s": docked_for_5_s}
        actions = {**Engine.actions, "note_docked": note_docked}
        control_laws = {**CONTROL_LAWS, Extra.DOCKED: "_law_docked"}

        def _law_docked(self, est):
            return self._law_zero(est)

    link, eng, log = armed_in_a_current(DockingEngine, "docking")   # 0.1 m/s across the wall
    docked_tau = []
    run_lockstep(eng, link, 42.0, lambda e: docked_tau.append(e.tau.copy())
                 if e.mode == Extra.DOCKED else None)
    path = [m[2] for m in log.modes]
    assert path[:5] == ["SEARCHING", "SERVOING", "DOCKED", "SEARCHING", "SERVOING"], log.modes
    t_in, _, _, why = log.modes[2]
    t_out = log.modes[3][0]
    assert t_in >= 30.0 and why.startswith("settled at") and why.endswith("m: docked")
    assert abs(t_out - t_in - 5.0) < 0.03 and log.modes[3][3] == "undocked after 5 s"
    assert ("info", f"DOCKED: {why}") in log.alerts          # its props' alert
    assert len(docked_tau) >= 240 and not np.any(docked_tau)   # its law: zero thrust, armed
    assert eng.armed


def test_every_mode_has_a_control_law_the_engine_has():
    from core.engine import Engine
    from core.engine.laws import CONTROL_LAWS
    assert set(CONTROL_LAWS) == set(Mode)
    assert all(callable(getattr(Engine, name, None)) for name in CONTROL_LAWS.values())


def test_a_stage_skipped_outside_its_holds_in_modes_never_holds_in_them():
    """``Stage.holds_in``: the latched and ident stages are skipped outside FAILSAFE and IDENT
    (``ModeTable.ladder``), so their holds guard must never give a reason elsewhere. Judged
    before every tick of a session that latches and unlatches FAILSAFE (``stop``, ``arm``,
    ``disarm``, the sonar lost until the lost-wall FAILSAFE) and flies IDENT, in
    paper-calm's simulator with a 0.2 m/s current across the wall (the disturbance): each
    gives its reason in its own modes only, and does give it there."""
    from core.clock import run_lockstep
    from core.engine import Engine
    from core.engine.machine import Situation
    from core.messages import SonarFrame
    from core.modes import MODE_TABLE
    from sim.scenario import BUILTINS, build, parse_scenario

    held = [(st.holds, st.holds_in) for _, st, _, _ in MODE_TABLE.ladder if st.holds_in]
    assert {h for h, _ in held} == {"failsafe_latched", "in_ident"}
    skipped = {name: modes for name, _, _, modes in MODE_TABLE.ladder}
    assert skipped["latched"] == {Mode.FAILSAFE} and skipped["ident"] == {Mode.IDENT}
    seen: list[tuple[float, str, str, str | None]] = []

    class CheckedEngine(Engine):
        def _update_mode(self, t, est):
            s = Situation(self, t, est)
            for guard, _ in held:
                seen.append((round(t, 2), str(self.mode), guard, self.guards[guard](self, s)))
            super()._update_mode(t, est)

    sc = parse_scenario(BUILTINS["paper-calm"] + '\n[modes]\nlost_failsafe_s = 3.0\n'
                        'lost_hold_s = 2.0\n[current]\nspeed_mps = 0.2\ndirection_deg = 90.0\n',
                        "latching", "test")
    _, link, cfg = build(sc, 1)
    dark = SilencedAfter(link, SonarFrame, 24.0)   # its sonar frames gone from 24 s on
    eng = CheckedEngine(dark, cfg)
    # (IDENT's plan without its heave block: the 4 m floor refuses it, tests/test_ident_floor.py)
    commands = {1.0: {"op": "ident", "plan": {"axes": ["surge", "sway", "yaw"]}},
                4.0: {"op": "ident_stop"}, 12.0: {"op": "stop"},
                13.0: {"op": "arm"}, 14.0: {"op": "disarm"}, 15.0: {"op": "arm"}}
    assert eng.command({"op": "arm"})["ok"]

    def on_tick(e):
        for at, cmd in list(commands.items()):
            if e.t >= at:
                assert e.command(cmd)["ok"], cmd
                del commands[at]

    run_lockstep(eng, dark, 33.0, on_tick)
    assert not commands
    modes = {m for _, m, _, _ in seen}
    assert {"IDENT", "FAILSAFE", "DISARMED", "SERVOING", "LOST WALL", "SEARCHING"} <= modes
    for guard, holds_in in held:
        given = {m for _, m, g, why in seen if g == guard and why is not None}
        assert given == set(holds_in), (guard, given)
    assert eng.mode == "FAILSAFE" and eng.mode_reason.startswith("wall lost for 3.0 s")


@pytest.mark.parametrize("scenario, seconds, need, fired", [
    ("full-ahead", 25.0, "surge_fault", {"surge_not_responding"}),
    ("full-ahead", 25.0, "surge_news", {"surge_not_responding", "evasion_holds_clear",
                                        "evading"}),
    ("full-ahead", 25.0, "not_armed", {"not_armed"}),
    ("wall-end", 330.0, "something_ahead", {"wall_end_ahead"})])
def test_a_guard_skipped_when_its_needs_gives_none_would_give_none(scenario, seconds, need,
                                                                  fired):
    """``Transition.needs`` and ``Stage.needs``: the tick's walk skips the guards of the rows
    (and the stage's holds) that need ``need`` when it gives None, so each must give None
    then. Judged wherever the walk judges the needs: every such row that leaves the mode and
    the holds, on the tick's own Situation. The surge thruster stuck full ahead from 4.5 m
    (tests/test_actuator_fault.py: evaded in TOO NEAR, then held off the wall once clear; the
    link disarmed 5 s before the end) and wall-end's end of the wall (waves and a 0.03 m/s current) at fix
    fidelity; the needs gives its reason on some ticks and the guards named fire only on
    those."""
    from core.clock import run_lockstep
    from core.engine import Engine
    from sim.scenario import build, load_scenario, parse_scenario
    from test_actuator_fault import FULL_AHEAD

    rows = [t for t in TRANSITIONS if t.needs == need]
    holds = [st.holds for st in STAGES.values() if st.needs == need]
    rows += [t for t in TRANSITIONS if STAGES[t.stage].needs == need]
    assert len(rows) + len(holds) >= 2
    seen: list[tuple[float, bool, str, bool]] = []
    real = Engine.guards[need]

    def checked(e, s):
        why = real(e, s)
        for name in [t.guard for t in rows if t.leaves(e.mode)] + holds:
            seen.append((s.t, why is not None, name, Engine.guards[name](e, s) is not None))
        return why

    class CheckedEngine(Engine):
        guards = {**Engine.guards, need: checked}
        calm_ticks = False   # (the walk's claim, judged on every tick: no calm ticks)

    # (full-ahead with ki_x 20: its distance integrator learns the calm within the flight,
    # 3 of its 1.1 s time constants: session 17's surge FAILSAFE cut there; the evasion now
    # holds off the wall, and the link is disarmed mid-flight for the not-armed guard)
    sc = (parse_scenario(FULL_AHEAD + "\n[gains]\nki_x = 20.0\n", "full-ahead", "test")
          if scenario == "full-ahead" else load_scenario(scenario))
    _, link, cfg = build(sc, 1, fidelity="fix")
    eng = CheckedEngine(link, cfg)
    assert eng.command({"op": "arm"})["ok"]
    if need == "not_armed":
        run_lockstep(eng, link, seconds - 5.0)
        link.disarm()
        run_lockstep(eng, link, 5.0)
    else:
        run_lockstep(eng, link, seconds)
    assert not [x for x in seen if x[3] and not x[1]]   # a guard firing where its needs did not
    assert any(x[1] for x in seen) and not all(x[1] for x in seen)
    assert {g for _, _, g, fire in seen if fire} >= fired, sorted({x[2:] for x in seen})
