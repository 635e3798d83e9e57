"""The floor taken only on evidence that agrees, bounded and aged (safety review 20, finding 3).

One valid DVL altitude set the floor for good: paper-calm (4 m of water) with no floor stated
(a link file without ``floor_depth_m``), at 40 s one sample said 40 m (a false bottom: a second
echo, a fish school) and the bottom lock was lost; the core kept "40.75 m deep" however old,
took ``set z_d 10`` and the navigation FAILSAFE's keep-clear flew it into the floor (29 floor
contacts from 49.9 s). Now ``core.fusion.note_floor`` takes the floor only from
``FLOOR_AGREE_N`` altitudes in a row that agree (their shallowest), each within the DVL's rated
range (``EngineConfig.dvl_max_altitude_m``, ``core.limits.dvl_rated_altitude_m``), and
``core.control.check_floor_age`` refuses a z_d deeper than the present depth once the floor
the DVL showed is older than ``FLOOR_FRESH_S`` with none stated. Fix fidelity, a 0.1 m/s
current into the wall, per tick and through the compiled quiet tick.
"""
from __future__ import annotations

import dataclasses
import math

import pytest

from core.control import FLOOR_FRESH_S
from core.fusion import FLOOR_AGREE_N, WallEstimator
from core.limits import dvl_rated_altitude_m
from core.messages import DepthSample, DvlSample
from core.modes import FAILSAFE
from test_nav_gates import fly


def _dvl(t, altitude, valid=True):
    nan = math.nan
    return DvlSample(t=t, u=0.1 if valid else nan, v=0.0 if valid else nan,
                     w=0.0 if valid else nan, valid=valid, altitude=altitude)


def _estimator(max_alt=None):
    est = WallEstimator()
    if max_alt is not None:
        est.dvl_max_altitude_m = max_alt
    est.on_depth(DepthSample(t=0.0, z=1.0))
    return est


def test_the_floor_is_the_shallowest_of_agreeing_altitudes_and_a_lone_one_sets_none():
    est = _estimator()
    for i, alt in enumerate((3.1, 3.0)):
        est.on_dvl(_dvl(0.2 * (i + 1), alt))
    assert est.floor_seen is None   # (two agree: not yet)
    est.on_dvl(_dvl(0.6, 3.2))
    assert est.floor_seen == (pytest.approx(4.0), 0.6) and FLOOR_AGREE_N == 3
    est.on_dvl(_dvl(0.8, 40.0))    # a false bottom, alone: neither deeper ...
    est.on_dvl(_dvl(1.0, 3.0))
    est.on_dvl(_dvl(1.2, 1.0))     # ... nor shallower
    assert est.floor_seen == (pytest.approx(4.0), 0.6)
    for i in range(3):             # a floor risen to 3 m, seen three times
        est.on_dvl(_dvl(1.4 + 0.2 * i, 2.0))
    assert est.floor_seen == (pytest.approx(3.0), pytest.approx(1.8))


def test_altitudes_agreeing_too_slowly_or_beyond_the_dvls_rated_range_show_no_floor():
    est = _estimator()
    for i in range(3):   # 2 s apart: not within FLOOR_AGREE_S of the first
        est.on_dvl(_dvl(2.0 * i, 3.0))
    assert est.floor_seen is None
    a50 = dvl_rated_altitude_m("waterlinked", "a50")
    assert (a50, dvl_rated_altitude_m("waterlinked", "a125"), dvl_rated_altitude_m("rdi")) == (
        50.0, 125.0, 1000.0)
    est = _estimator(a50)
    for i in range(3):
        est.on_dvl(_dvl(0.2 * i, 60.0))   # an A50 tracks to 50 m: no floor
    assert est.floor_seen is None and est.water_depth == math.inf
    for i in range(3):
        est.on_dvl(_dvl(1.0 + 0.2 * i, 49.0))
    assert est.floor_seen == (pytest.approx(50.0), pytest.approx(1.4))


def test_the_simulators_dvl_range_is_the_engines():
    from sim.scenario import BUILTINS, build, parse_scenario
    sim, _, cfg = build(parse_scenario(BUILTINS["paper-calm"], "pc", "test"), 1, "fix")
    assert cfg.dvl_max_altitude_m == sim.sensors.config.dvl_max_altitude == 80.0


def _false_bottom(acks, alt=40.0):
    """At 40 s one valid DVL sample says ``alt`` m, then the lock is lost to 100 s; at 42 s
    z_d 10 is set, at 50 s z_d 2.5 (within the floor the DVL last showed, 10 s old), then
    0.5 (shallower than the present depth)."""
    state = {"false": False}

    def change(eng, samples):
        out = []
        for s in samples:
            if isinstance(s, DvlSample) and 40.0 <= s.t < 100.0:
                if not state["false"] and s.valid:
                    s, state["false"] = dataclasses.replace(s, altitude=alt), True
                else:
                    s = _dvl(s.t, math.nan, valid=False)
            out.append(s)
        for at, z_d in ((42.0, 10.0), (50.0, 2.5), (50.0, 0.5)):
            if eng.t >= at and (at, z_d) not in acks:
                acks[(at, z_d)] = (eng.mode, eng.command({"op": "set", "key": "z_d", "value": z_d}))
        return out
    return change


_PATHS: dict = {}


@pytest.mark.parametrize("quiet", [False, True])
def test_one_false_altitude_then_the_lock_lost_sets_no_floor_and_z_d_below_it_is_refused(quiet):
    """Before the mend: the core kept 40.75 m of water, z_d 10 accepted, 29 floor contacts.
    Now the floor stays the 4 m the agreeing altitudes showed (z_d 10 refused on it), and
    once it is FLOOR_FRESH_S old a z_d deeper than the present depth is refused too."""
    acks = {}
    eng, sim, closest, _, ticks = fly(60.0, _false_bottom(acks), quiet, config={"floor_depth_m": None})
    (m10, a10), (m25, a25), (_, a05) = acks[(42.0, 10.0)], acks[(50.0, 2.5)], acks[(50.0, 0.5)]
    assert m10 == FAILSAFE and not a10["ok"], a10   # (navigation stale: the DVL)
    assert a10["error"].startswith("z_d: 10 m is below the deepest the floor allows, 2.9"), a10
    assert "as the DVL's altitude showed it at 39." in a10["error"], a10
    assert m25 == FAILSAFE and not a25["ok"], a25
    assert a25["error"].startswith("z_d: 2.5 m is deeper than the present depth 0.7"), a25
    assert "the floor is not known now: the DVL last showed it 10." in a25["error"], a25
    assert f"over {FLOOR_FRESH_S:g} s" in a25["error"], a25
    assert a05["ok"] and eng.follower.setpoint.z_d == 0.5, a05
    assert eng.water_depth()[0] == pytest.approx(4.0, abs=0.1)
    assert [c for c in sim.contacts if c[1] == "floor"] == [] and closest > 1.0, sim.contacts
    other = _PATHS.setdefault(not quiet, None)
    _PATHS[quiet] = ticks
    assert other is None or other == ticks   # both paths alike, bit for bit
