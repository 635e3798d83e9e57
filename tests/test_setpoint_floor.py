"""z_d bounded by the floor (safety review 19, finding 3).

``SETPOINT_BOUNDS`` let z_d go to 100 m whatever the water's depth, and nothing read the DVL's
altitude: z_d 6 in the 4 m tank drove the vehicle at full heave through the floor in 8 s, the
DVL's bottom lock went, and the navigation FAILSAFE's keep-clear held z_d 2 m under the floor;
the simulator counted walls only, so the run "succeeded". Now the core knows the water's depth
(the depth of CO plus the DVL's valid altitude, ``core.fusion.note_floor``; a link file's or a
scenario's stated floor, ``EngineConfig.floor_depth_m``; the shallower), a z_d deeper than it
less ``FLOOR_MARGIN_M`` is refused, named, nothing applied, in every mode and in a scenario
file at load, and the depth law is held above it while armed (a floor risen under the vehicle
holds it off, the setpoint unchanged); the simulator counts floor contact among the
collisions, and its floor is solid. Fix fidelity, a 0.1 m/s current into the wall; the rising
floor per tick and through the compiled quiet tick.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from core.control import FLOOR_MARGIN_M
from core.engine import Engine
from core.modes import DISARMED, FAILSAFE, SERVOING
from flights import Polled, quiet_step
from sim.scenario import BUILTINS, ScenarioError, build, parse_scenario
from sim.simulator import Simulator
from sim.world import World
from test_nav_gates import CALM_CURRENT


def _set(key, value):
    return {"op": "set", "key": key, "value": value}


def _fly(seconds, change=None, quiet=False, sc=CALM_CURRENT, **cfg):
    """``sc`` at fix fidelity, seed 1, armed at 0 s, for ``seconds`` (``cfg``: the engine's
    configuration replaced); ``change(eng, sim)`` before each tick. ``quiet``: the ticks
    through the compiled quiet tick (``Engine.quiet_tick``) where the samples make rows.
    Returns the engine, the simulator, every tick's (mode, thrust) and the deepest true
    depth of CO, m."""
    sim, link, config = build(sc, 1, "fix")
    polled = Polled(link)
    eng = Engine(polled, dataclasses.replace(config, **cfg) if cfg else config)
    assert eng.command({"op": "arm"})["ok"]
    ticks, rows, deepest = [], np.zeros((16, 8)), 0.0
    for _ in range(int(round(seconds / config.period_s))):
        if change is not None:
            change(eng, sim)
        link.advance(config.period_s)
        if quiet:
            rows, _ = quiet_step(eng, polled, rows)
        else:
            eng.tick()
        deepest = max(deepest, float(sim.eta[2]))
        ticks.append((eng.mode, tuple(float(v) for v in eng.tau)))
    return eng, sim, ticks, deepest


def test_z_d_below_the_floor_the_dvl_shows_is_refused_mid_flight_and_2_9m_taken():
    """No floor stated: the DVL's altitude alone (4 m of water) bounds z_d at 3 m."""
    acks = []

    def change(eng, sim):
        if eng.t >= 20.0 and not acks:
            acks.append((eng.mode, eng.command(_set("z_d", 6.0)), eng.follower.setpoint.z_d))
        elif eng.t >= 25.0 and len(acks) == 1:
            acks.append((eng.mode, eng.command(_set("z_d", 2.9)), eng.follower.setpoint.z_d))

    eng, sim, _, deepest = _fly(45.0, change, floor_depth_m=None)
    (mode, ack, z_d), (_, ack2, _) = acks
    assert mode == SERVOING and not ack["ok"], ack
    assert ack["error"].startswith("z_d: 6 m is below the deepest the floor allows, 2.9"), ack
    assert "as the DVL's altitude showed it at" in ack["error"], ack
    assert z_d == 0.75   # nothing applied
    assert ack2["ok"] and "note" not in ack2 and eng.follower.setpoint.z_d == 2.9, ack2
    assert eng.mode == SERVOING and not sim.contacts and deepest < 3.0, (eng.mode, deepest)


def test_with_no_floor_known_z_d_keeps_its_old_bound_and_the_ack_says_so():
    sim, link, config = build(CALM_CURRENT, 1, "fix")
    eng = Engine(Polled(link), dataclasses.replace(config, floor_depth_m=None))
    assert eng.water_depth() == (math.inf, "")
    ack = eng.command(_set("z_d", 6.0))
    assert ack["ok"] and ack["note"].startswith("no floor known yet"), ack
    assert not eng.command(_set("z_d", 100.5))["ok"]   # (the 100 m bound)


@pytest.mark.parametrize("how", ["disarmed", "failsafe"])
def test_z_d_below_the_floor_refused_disarmed_and_in_failsafe(how):
    sim, link, config = build(CALM_CURRENT, 1, "fix")
    eng = Engine(Polled(link), config)
    if how == "failsafe":
        assert eng.command({"op": "arm"})["ok"]
        assert eng.command({"op": "stop"})["ok"]
    assert eng.mode == (FAILSAFE if how == "failsafe" else DISARMED)
    assert eng.water_depth() == (4.0, "as configured (floor_depth_m)")
    ack = eng.command({"op": "set", "values": {"kz": 0.6, "z_d": 3.1}})
    assert not ack["ok"] and ack["error"] == (
        "z_d: 3.1 m is below the deepest the floor allows, 3 m (1 m above the floor, the water "
        "4 m deep, as configured (floor_depth_m)): the vehicle would hit the floor"), ack
    assert eng.follower.setpoint.z_d == 0.75 and eng.follower.gains.kz == 0.5   # none applied
    assert eng.command(_set("z_d", 3.0))["ok"]


def test_a_z_d_below_the_floor_in_a_config_or_scenario_is_refused_at_load():
    sim, link, config = build(CALM_CURRENT, 1, "fix")
    with pytest.raises(ValueError, match=r"z_d: 3.5 m is below the deepest the floor allows"):
        dataclasses.replace(config, floor_depth_m=4.0,
                            setpoint=dataclasses.replace(config.setpoint, z_d=3.5))
    with pytest.raises(ScenarioError, match=r"\[setpoint\].*z_d: 6 m is below the deepest the "
                                            r"floor allows, 3 m .*\[world\] depth_m"):
        parse_scenario(BUILTINS["paper-calm"].replace("z_d = 0.75", "z_d = 6.0"), "zd6", "test")
    text = BUILTINS["tank-circuit"] + "\n[[schedule]]\nt_s = 30.0\nz_d = 3.5\n"
    with pytest.raises(ScenarioError, match=r"schedule #\d+.*z_d: 3.5 m is below the deepest"):
        parse_scenario(text, "tank-zd35", "test")   # (the tank is 4 m deep)
    parse_scenario(BUILTINS["tank-circuit"] + "\n[[schedule]]\nt_s = 30.0\nz_d = 3.0\n", "t", "test")


#: paper-calm in the current at z_d 2.5 m (the 4 m floor leaves it 1.5 m)
DEEP_CURRENT = parse_scenario(BUILTINS["paper-calm"].replace("z_d = 0.75", "z_d = 2.5")
                              + "\n[current]\nspeed_mps = 0.1\ndirection_deg = 0.0\n",
                              "deep-current", "test")

def _rising_floor(eng, sim):
    """The floor rises under the vehicle from 4 m to 2.6 m between 25 and 53 s (0.05 m/s: the
    DVL sees it coming), then stays."""
    t = sim.t
    floor = 4.0 - 0.05 * min(max(t - 25.0, 0.0), 28.0)
    if sim.world.floor_depth != floor:
        sim.world = dataclasses.replace(sim.world, floor_depth=floor)


_RISING: dict = {}


@pytest.mark.parametrize("quiet", [False, True])
def test_a_floor_rising_under_the_vehicle_holds_the_depth_law_off_it(quiet):
    """Before the mend the vehicle held 2.5 m: the DVL's lock went at a floor of 3 m (the
    navigation FAILSAFE at 46.02 s) and the floor met the hull at 2.65 m (54 contacts from
    51.95 s). Now the depth law follows the floor 1 m above it, the lock kept, SERVOING; the
    compiled quiet tick runs until the floor holds z_d (its prescan breaks there) and is
    Python's while it does."""
    eng, sim, ticks, deepest = _fly(75.0, _rising_floor, quiet, DEEP_CURRENT)
    assert sim.world.floor_depth == pytest.approx(2.6)
    assert not sim.contacts, sim.contacts
    assert eng.mode == SERVOING, eng.mode_reason
    assert eng.follower.setpoint.z_d == 2.5   # the operator's z_d unchanged, held off
    assert eng.follower.depth_limit == pytest.approx(2.6 - FLOOR_MARGIN_M, abs=0.05)
    assert abs(sim.eta[2] - (2.6 - FLOOR_MARGIN_M)) < 0.1, sim.eta[2]
    held = [a["text"] for a in eng.alerts if a["text"].startswith("z_d 2.5 m held at")]
    assert len(held) == 1 and "as the DVL's altitude showed it" in held[0], held
    assert not any("FAILSAFE" in a["text"] for a in eng.alerts)
    other = _RISING.setdefault(not quiet, None)
    _RISING[quiet] = ticks
    assert other is None or other == ticks   # both paths alike, bit for bit


def test_the_simulators_floor_is_solid_and_its_contact_a_collision():
    world = World(walls=(), floor_depth=4.0)
    for solid in (True, False):
        sim = Simulator({}, world, [0.0, 5.0, 3.5, 0.0, 0.0, 0.0], np.zeros(6), 1, solid=solid,
                        fidelity="fix")
        sim.arm()
        for _ in range(100):   # 10 s at full heave down
            sim.set_tau([0.0, 0.0, 40.0, 0.0])
            sim.step(5)
        assert [c[1] for c in sim.contacts] == ["floor"], sim.contacts
        if solid:   # resting on it: CO the hull's radius above the floor
            assert float(sim.eta[2]) == pytest.approx(4.0 - sim.hull_radius_m, abs=0.01)
        else:
            assert float(sim.eta[2]) > 4.5


@pytest.mark.parametrize("altitude", [0.0, -1.0, 1e300, math.inf, -math.inf, math.nan])
def test_an_altitude_no_dvl_gives_shows_no_floor_and_a_valid_one_after_it_does(altitude):
    """The DVL's altitude bounded before the floor is taken from it (``core.fusion.note_floor``:
    (0, FLOOR_ALTITUDE_MAX_M] m): 0, negative, 1e300, infinite or NaN leave no floor known (so
    z_d is not refused on it); a valid 3 m at 1 m deep then shows 4 m of water (three of them:
    the floor is taken from altitudes that agree, tests/test_floor_evidence.py)."""
    from core.fusion import FLOOR_ALTITUDE_MAX_M, WallEstimator
    from core.messages import DepthSample, DvlSample
    est = WallEstimator()
    est.on_depth(DepthSample(t=0.0, z=1.0))
    est.on_dvl(DvlSample(t=0.1, u=0.1, v=0.0, w=0.0, valid=True, altitude=altitude))
    assert est.water_depth == math.inf and est.floor_seen is None
    for t in (0.2, 0.3, 0.4):
        est.on_dvl(DvlSample(t=t, u=0.1, v=0.0, w=0.0, valid=True, altitude=3.0))
    assert est.water_depth == pytest.approx(4.0) and est.floor_seen == (pytest.approx(4.0), 0.4)
    assert 3.0 <= FLOOR_ALTITUDE_MAX_M
