"""The engine's whole state at a recording's start (core.engine.state), and the replay of a
recording begun in mid-session: a real Engine flown on the simulator in a current, the
operator's commands through Engine.command, the recording started with the core's own
``record`` service command (core.server.CoreService), the replay through tools.replay."""
from __future__ import annotations

import math
import time
from dataclasses import replace

import pytest

from core.engine import Engine
from core.engine.state import (COMPONENTS, ENGINE_STATE, NOT_STATE, EngineState, StateError,
                               component, decode, encode, restore, snapshot)
from core.recording.base import SAMPLE_DEVICES
from core.server import CoreService
from sim.scenario import BUILTINS, build, parse_scenario
from tools.replay import ReplayLink, format_report, load_inputs, replay

#: where the tick's sonar samples are in ``Engine._tick_samples`` (``SAMPLE_DEVICES``)
_SONAR = SAMPLE_DEVICES.index("sonar")

#: paper-calm in a 0.1 m/s current across the wall, the sonar silent for 4 s from t = 9.5 s
SCENARIO = BUILTINS["paper-calm"] + """
[current]
speed_mps = 0.1
direction_deg = 60.0

[[faults]]
kind = "sonar_blackout"
start_s = 9.5
duration_s = 4.0
"""
#: a short IDENT (3.5 s: one yaw block)
SHORT_IDENT = {"axes": ["yaw"], "amplitudes": [0.1], "step_s": 0.5, "rest_s": 0.5,
               "sweep_s": 0.5, "lead_s": 0.5}
RECORD_FROM_S, RECORD_TO_S = 7.0, 22.0


class Session:
    """The busy session: its engine, the snapshots taken on the way, the recording."""

    def __init__(self, tmp):
        sc = parse_scenario(SCENARIO, "paper-calm-current", "test")
        self.sim, self.link, self.cfg = build(sc, 1)
        self.eng = Engine(self.link, self.cfg)
        self.svc = CoreService(self.eng, None, tmp / "defaults.toml", record_dir=tmp,
                               source={"scenario": sc.name, "seed": 1})
        self.path = tmp / "mid.mcap"
        self.snaps: dict[str, EngineState] = {}
        self.modes: list[str] = []
        self.frames_seen = 0

    def run_to(self, t_s: float) -> None:
        eng, period = self.eng, self.cfg.period_s
        while eng.t < t_s - 1e-9:
            self.link.advance(period)
            eng.tick()
            self.modes.append(str(eng.mode))
            rec = self.svc.recording
            if rec is not None:
                # the real-time recorder drops a frame when 8 wait: this lockstep loop runs far
                # faster than real time, so it waits while 7 are unwritten (the recorder's counter)
                self.frames_seen += eng._tick_samples[_SONAR]   # (the tick's sonar samples)
                t0 = time.monotonic()
                while self.frames_seen - rec.status()["frames"] >= 7:
                    assert time.monotonic() - t0 < 30.0, "the recorder does not write"
                    time.sleep(0.002)

    def cmd(self, cmd: dict) -> dict:
        ack = self.eng.command(cmd)
        assert ack["ok"], ack
        return ack


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    s = Session(tmp_path_factory.mktemp("state"))
    s.cmd({"op": "arm"})
    s.run_to(4.0)
    assert s.eng.mode == "SERVOING"
    s.cmd({"op": "set", "values": {"x_d": 3.0, "kv": 12.0, "psi_d_deg": 10.0}})
    s.run_to(6.0)
    s.cmd({"op": "step", "key": "x_d", "size": 0.3, "hold_s": 3.0})
    s.run_to(RECORD_FROM_S)
    assert s.eng.tuning.step["state"] == "holding"
    s.snaps["step test holding"] = snapshot(s.eng)
    ack = s.svc.handle({"op": "record", "path": s.path.name})   # the core's record command
    assert ack["ok"], ack
    s.run_to(13.0)
    assert s.eng.mode == "LOST WALL", s.eng.mode_reason   # the sonar silent since 9.5 s
    s.snaps["lost wall"] = snapshot(s.eng)
    s.run_to(15.0)
    s.cmd({"op": "set", "key": "ki_x", "value": 2.5})
    s.cmd({"op": "ident", "plan": SHORT_IDENT})
    s.run_to(17.0)
    assert s.eng.mode == "IDENT"
    s.snaps["ident"] = snapshot(s.eng)
    s.run_to(RECORD_TO_S)
    st = s.svc.recording.status()
    assert st["frames_dropped"] == 0 and st["records_dropped"] == 0, st
    s.svc.close_recording()
    return s


def _fresh(t: float) -> Engine:
    sc = parse_scenario(SCENARIO, "paper-calm-current", "test")
    return Engine(ReplayLink(t, armed=True), build(sc, 1)[2])


def test_every_attribute_of_the_engine_and_its_parts_is_state_or_declared_not(session):
    """Nothing forgotten silently: after setpoint and gain changes, a step test, a lost wall
    and IDENT, each attribute is in the snapshot or in NOT_STATE, and never in both."""
    eng = session.eng
    unclassified = []
    for path in ("engine",) + COMPONENTS:
        obj = eng if path == "engine" else component(eng, path)
        names = set(vars(obj)) if hasattr(obj, "__dict__") else set()
        names |= {s for c in type(obj).__mro__ for s in getattr(c, "__slots__", ()) if hasattr(obj, s)}
        # attributes a class keeps in a vector of the instance through data descriptors (the
        # surge monitor's sums, timers and verdict in its _st: core.actuator_monitor._Slot)
        names |= {k for c in type(obj).__mro__ for k, v in vars(c).items()
                  if hasattr(type(v), "__set__") and not isinstance(v, property)
                  and not k.startswith("__")
                  and hasattr(obj, k)}
        state = set(ENGINE_STATE) if path == "engine" else set(obj.state())
        declared = set(NOT_STATE[path])
        children = {c.split(".")[-1] for c in COMPONENTS
                    if c.rsplit(".", 1)[0] == path or (path == "engine" and "." not in c)}
        assert not state & declared, f"{path}: both state and not: {state & declared}"
        assert state <= names, f"{path}: state() names what it does not have: {state - names}"
        unclassified += [f"{path}.{n}" for n in sorted(names - state - declared - children)]
    assert unclassified == []


def test_a_snapshot_restored_into_a_fresh_engine_is_the_same_state(session):
    for when, snap in session.snaps.items():
        fresh = _fresh(snap.t)
        restore(fresh, EngineState.from_json(snap.as_json()))
        assert snapshot(fresh).as_json() == snap.as_json(), when
    ident = session.snaps["ident"]
    eng = _fresh(ident.t)
    restore(eng, ident)
    assert eng.mode == "IDENT" and eng.follower.setpoint.x_d == 3.0
    assert math.degrees(eng.follower.setpoint.psi_d) == pytest.approx(10.0)
    assert eng.follower.gains.kv == 12.0 and eng.follower.gains.ki_x == 2.5
    lost = _fresh(session.snaps["lost wall"].t)
    restore(lost, session.snaps["lost wall"])
    assert lost.mode_state.lost.since is not None and lost.fusion.fix_age(lost.t) > 3.0


def test_encoding_keeps_nan_infinities_arrays_and_types_exactly():
    import numpy as np
    from collections import deque
    from core.modes import Mode
    v = {"a": [math.nan, math.inf, -math.inf, 0.1 + 0.2, 2 ** 70], "m": Mode.LOST_WALL,
         "arr": np.array([[1.5, math.nan], [3.0, -0.0]], np.float32), "s": {"x", "y"},
         "q": deque([(1, 2.5)], maxlen=3), 3: np.float64(1e-300), "f4": np.float32(0.1),
         "b": np.bool_(True)}
    back = decode(encode(v))
    assert math.isnan(back["a"][0]) and back["a"][1:] == [math.inf, -math.inf, 0.1 + 0.2, 2 ** 70]
    assert back["m"] is Mode.LOST_WALL and back["s"] == {"x", "y"} and back[3] == 1e-300
    assert type(back[3]) is np.float64 and type(back["f4"]) is np.float32 and back["f4"] == v["f4"]
    assert type(back["b"]) is np.bool_ and back["b"]
    assert back["q"] == deque([(1, 2.5)]) and back["q"].maxlen == 3
    assert back["arr"].dtype == np.float32 and back["arr"].tobytes() == v["arr"].tobytes()


def test_a_state_record_naming_a_type_outside_the_core_is_refused():
    with pytest.raises(StateError, match="os:system.*not a type of the core"):
        decode({"$d": "os:system", "v": {}})


def test_a_state_with_a_part_missing_a_key_is_refused_and_nothing_is_restored(session):
    snap = session.snaps["ident"].as_json()
    parts = dict(snap["parts"])
    parts["follower"] = {k: v for k, v in parts["follower"].items() if k != "_fi"}
    eng = _fresh(session.snaps["ident"].t)
    before = snapshot(eng).as_json()
    with pytest.raises(StateError, match="state part follower: missing _fi"):
        restore(eng, EngineState.from_json({**snap, "parts": parts}))
    assert snapshot(eng).as_json() == before
    with pytest.raises(StateError, match="version 99"):
        EngineState.from_json({**snap, "version": 99})


def test_a_recording_started_in_mid_session_replays_with_every_tick_identical(session):
    """Done-when of issue 21 (1): begun after setpoint and gain changes with a step test
    holding, through a lost wall and IDENT, in a current, replayed with nothing changed."""
    inp = load_inputs(session.path)
    assert inp.state is not None and inp.t0 == pytest.approx(RECORD_FROM_S)
    rep = replay(inp)
    n = round((RECORD_TO_S - RECORD_FROM_S) / session.cfg.period_s)
    assert rep["state_restored"] and rep["ticks"] == n == 750
    assert rep["exact"], format_report(rep)
    assert all(s["identical"] == s["compared"] for s in rep["differences"].values())
    assert rep["differences"]["tau_X"]["compared"] == n and rep["fixes"]["changed"] == 0
    modes = {r["mode"] for r in rep["series"]["recorded"]}
    assert {"SERVOING", "LOST WALL", "IDENT"} <= modes      # the session was busy
    first = rep["series"]["recorded"][0]
    assert first["mode"] == "SERVOING" and first["tau"] != [0.0, 0.0, 0.0, 0.0]
    # what the start state does: without it (as before) the replay starts from the scenario
    rep_old = replay(replace(inp, state=None))
    assert not rep_old["exact"] and rep_old["differences"]["tau_X"]["rms"] > 0.5


def test_a_start_state_another_version_wrote_is_said_and_replayed_from_the_configuration(session):
    inp = load_inputs(session.path)
    parts = dict(inp.state["parts"])
    parts["engine"] = {**parts["engine"], "_renamed_latch": False}
    rep = replay(replace(inp, state={**inp.state, "parts": parts}))
    assert not rep["state_restored"] and rep["state_error"] == "state part engine: unknown _renamed_latch"
    assert not rep["exact"]
    assert ("the recording's start state not restored (state part engine: unknown _renamed_latch): "
            "replayed from its configuration") in format_report(rep)


def test_a_start_state_with_session_17s_cut_watch_restores_and_replays_exactly(session):
    """Session 17-18's recordings saved ``_cut_watch`` (the removed surge cut's watch): read
    and dropped (core.engine.state.REMOVED_SINCE), the replay still exact."""
    inp = load_inputs(session.path)
    parts = dict(inp.state["parts"])
    assert "_cut_watch" not in parts["engine"]
    parts["engine"] = {**parts["engine"], "_cut_watch": encode(None)}
    rep = replay(replace(inp, state={**inp.state, "parts": parts}))
    assert rep["state_restored"] and rep["exact"], format_report(rep)


def test_a_changed_gain_on_top_of_the_restored_state_changes_the_thrust(session):
    rep = replay(load_inputs(session.path), {"kv": 14.0})
    assert rep["state_restored"] and not rep["exact"]
    assert rep["differences"]["tau_Y"]["identical"] < rep["differences"]["tau_Y"]["compared"] // 2
    assert rep["differences"]["tau_Y"]["max"] > 0.1
