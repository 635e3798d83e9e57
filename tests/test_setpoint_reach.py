"""x_d bounded by the sonar's reach (safety review of session 18, finding 1).

``SETPOINT_BOUNDS`` let x_d go to 30 m whatever the sonar saw. With x_d 25 and an 8 m sonar
the vehicle backed off at full astern until the wall left the fan, then LOST WALL and TOO
NEAR ("backing off to x_d 25 m") drove on dead reckoning: the tank circuit met its far wall
(43 contacts at fix fidelity, 6 at image). Now an x_d beyond 0.9 of the sonar's range
(``core.control.check_reach``) is refused, named, nothing applied, in every mode, in a
schedule and a scenario: the range as configured (the simulator's ``[sonar] range_m``, a
link's), the detector's ``max_range_m``, the latest frame's last bin, a Ping360's 50 m.
Fix fidelity, a 0.1 m/s current into the wall, per tick and through the compiled quiet tick.
"""
from __future__ import annotations

import dataclasses
import math

import pytest

from core.control import SONAR_REACH_FRACTION, hold_off_distance, sonar_reach
from core.engine.evasion import _clear_distance
from core.engine import Engine
from core.modes import DISARMED, FAILSAFE, SERVOING
from flights import Polled
from sim.scenario import BUILTINS, ScenarioError, build, parse_scenario
from test_nav_gates import CALM_CURRENT, fly

CALM_CURRENT_TEXT = BUILTINS["paper-calm"] + "\n[current]\nspeed_mps = 0.1\ndirection_deg = 0.0\n"


def _set(key, value):
    return {"op": "set", "key": key, "value": value}


def _engine(sc=CALM_CURRENT, fidelity="fix", **cfg):
    sim, link, config = build(sc, 1, fidelity)
    return sim, link, Engine(Polled(link), dataclasses.replace(config, **cfg) if cfg else config)


def test_the_reach_is_nine_tenths_of_the_sonars_8m():
    *_, eng = _engine()
    assert eng.sonar_range() == (8.0, "as configured (sonar_range_m)")
    assert SONAR_REACH_FRACTION * 8.0 == pytest.approx(7.2)


@pytest.mark.parametrize("quiet", [False, True])
def test_x_d_25m_refused_mid_flight_in_a_current_and_7m_taken(quiet):
    acks = []

    def change(eng, samples):
        if eng.t >= 30.0 and len(acks) == 0:
            acks.append((str(eng.mode), eng.command(_set("x_d", 25.0)), eng.follower.setpoint.x_d))
        elif eng.t >= 40.0 and len(acks) == 1:
            acks.append((str(eng.mode), eng.command(_set("x_d", 7.2)), eng.follower.setpoint.x_d))
        return samples

    eng, sim, closest, _, ticks = fly(90.0, change, quiet=quiet)
    (mode, ack, x_d), (_, ack2, _) = acks
    assert mode == SERVOING and not ack["ok"], ack
    assert ack["error"] == ("x_d: 25 m is beyond the sonar's usable reach 7.2 m (0.9 x its range "
                            "8 m, as configured (sonar_range_m)): the wall would leave the fan")
    assert x_d == 2.5   # nothing applied
    assert ack2["ok"] and eng.follower.setpoint.x_d == 7.2
    # the vehicle backs off to 7.2 m and keeps the wall in its fan: servoing to the end
    assert eng.mode == SERVOING and not sim.contacts and closest > 1.5, (eng.mode, closest)
    assert eng.fixes_accepted > 150
    assert abs(eng.estimate.x - 7.2) < 0.5, eng.estimate.x


@pytest.mark.parametrize("how", ["disarmed", "failsafe"])
def test_x_d_beyond_the_reach_refused_disarmed_and_in_failsafe(how):
    sim, link, eng = _engine()
    if how == "failsafe":
        assert eng.command({"op": "arm"})["ok"]
        assert eng.command({"op": "stop"})["ok"]
    assert eng.mode == (FAILSAFE if how == "failsafe" else DISARMED)
    ack = eng.command(_set("x_d", 7.3))
    assert not ack["ok"] and "beyond the sonar's usable reach 7.2 m" in ack["error"], ack
    assert eng.follower.setpoint.x_d == 2.5


def test_x_d_beyond_the_detectors_max_range_is_refused_with_the_rest_of_its_set():
    sim, link, config = build(CALM_CURRENT, 1, "fix")
    det = dataclasses.replace(config.detector, max_range_m=5.0)
    eng = Engine(Polled(link), dataclasses.replace(config, detector=det))
    kx = eng.follower.gains.kx
    ack = eng.command({"op": "set", "values": {"kx": 0.5, "x_d": 4.6}})
    assert not ack["ok"] and ack["error"].startswith(
        "x_d: 4.6 m is beyond the sonar's usable reach 4.5 m (0.9 x its range 5 m, the "
        "detector's max_range_m)"), ack
    assert eng.follower.gains.kx == kx and eng.follower.setpoint.x_d == 2.5   # none applied
    assert eng.command({"op": "set", "values": {"kx": 0.5, "x_d": 4.5}})["ok"]


def test_the_reach_is_learnt_from_the_frames_when_no_range_is_configured():
    """A core on hardware knows the head's range from its frames (image fidelity here, the
    configured range taken away)."""
    sim, link, eng = _engine(CALM_CURRENT, "image", sonar_range_m=None)
    assert eng.sonar_range() == (float("inf"), "")
    assert eng.command(_set("x_d", 25.0))["ok"]   # nothing known yet: only the 30 m bound
    assert eng.command(_set("x_d", 2.5))["ok"]
    while eng.latest_frame() is None:
        link.advance(eng.config.period_s)
        eng.tick()
    reach, whence = eng.sonar_range()
    assert whence == "its latest frame's last bin" and reach == pytest.approx(8.0, abs=0.03)
    ack = eng.command(_set("x_d", 25.0))
    assert not ack["ok"] and "its latest frame's last bin" in ack["error"], ack


def test_a_scenario_or_schedule_beyond_the_reach_is_refused_at_load():
    with pytest.raises(ScenarioError, match=r"\[setpoint\].*x_d: 7.5 m is beyond the sonar's "
                                            r"usable reach 7.2 m"):
        parse_scenario(BUILTINS["paper-calm"].replace("x_d = 2.5", "x_d = 7.5"), "reach", "test")
    text = BUILTINS["tank-circuit"] + "\n[[schedule]]\nt_s = 30.0\nx_d = 25.0\n"
    with pytest.raises(ScenarioError, match=r"schedule #\d+.*x_d: 25 m is beyond the sonar's "
                                            r"usable reach"):
        parse_scenario(text, "tank-xd25", "test")
    parse_scenario(BUILTINS["tank-circuit"] + "\n[[schedule]]\nt_s = 30.0\nx_d = 7.0\n", "tank-xd7", "test")


# -- every distance the engine asks of the wall: the same reach (one rule: core.control.sonar_reach)

def test_the_hold_off_distance_is_bounded_by_the_reach_not_x_ds_30m():
    assert sonar_reach(8.0) == pytest.approx(7.2) and sonar_reach(math.inf) == 30.0
    assert hold_off_distance(2.5, 1.0, 1e6, sonar_reach(8.0)) == pytest.approx(7.2)
    assert hold_off_distance(7.2, 6.7, 0.0, sonar_reach(8.0)) == pytest.approx(7.2)   # 7.2, not 7.2 + 2 sigma
    *_, eng = _engine()
    assert eng.reach_m() == pytest.approx(7.2)


#: paper-calm, 0.1 m/s into the wall, the 8 m sonar, x_d at the reach and a standoff whose
#: hold-off (standoff + 0.5 m + 2 sigma_x) lies beyond it; the sonar silent from 30 s to 90 s
FAR_HOLD = parse_scenario(CALM_CURRENT_TEXT.replace("x_d = 2.5", "x_d = 7.2"), "far-hold", "test")
BLACKOUT = ({"kind": "sonar_blackout", "start_s": 30.0, "duration_s": 60.0},)


def _far_hold(quiet):
    changes = []

    def note(eng, samples):   # the mode changes, as the tick before this one left them
        if not changes or changes[-1][1] != eng.mode:
            changes.append((eng.t, eng.mode, eng.mode_reason))
        return samples
    return (*fly(100.0, note, quiet=quiet, sc=FAR_HOLD, faults=BLACKOUT,
                 config={"min_standoff_m": 6.7}), changes)


@pytest.fixture(scope="module")
def far_hold_flights():
    return {quiet: _far_hold(quiet) for quiet in (False, True)}


@pytest.mark.parametrize("quiet", [False, True])
def test_a_hold_off_beyond_the_reach_keeps_the_wall_in_the_fan_in_a_current(far_hold_flights, quiet):
    """Before: the hold-off grew 2 cm/s on dead reckoning past the 8 m range (8.2 m when the
    sonar came back at 90 s, 10.2 m at 180 s): the wall never seen again, FAILSAFE on dead
    reckoning for good. Now it holds 7.2 m, the reason names the reach, and the fixes after
    the blackout keep it clear on the sonar (the latched navigation FAILSAFE)."""
    eng, sim, closest, _, ticks, changes = far_hold_flights[quiet]
    assert not sim.contacts and closest > 3.9
    reasons = [r for _, m, r in changes if m == FAILSAFE]
    assert reasons and "at 7.20 m (the sonar's reach; " in reasons[0], reasons
    assert eng.mode == FAILSAFE and eng.fusion.fix_age(eng.t) < 1.0     # the wall seen again
    assert abs(eng.estimate.x - 7.2) < 0.1 and eng.estimate.var_x < 0.05 ** 2, eng.estimate


def test_the_far_hold_is_the_same_through_the_compiled_stretch(far_hold_flights):
    assert far_hold_flights[False][4] == far_hold_flights[True][4]


def test_wall_ends_hold_off_a_wall_across_and_the_evasions_clear_distance_within_the_reach():
    *_, eng = _engine(wall_end_lookahead_m=15.0)
    assert eng._cross_held_m() == pytest.approx(7.2)       # the look-ahead beyond the reach
    *_, eng = _engine()
    assert eng._cross_held_m() == 2.5                       # x_d beyond the look-ahead: x_d
    *_, eng = _engine(FAR_HOLD, min_standoff_m=6.9)         # x_d 7.2
    assert _clear_distance(eng) == pytest.approx(7.1)       # standoff + 0.2 (its band to 7.6): the floor
    *_, eng = _engine(FAR_HOLD, min_standoff_m=6.0)
    assert _clear_distance(eng) == pytest.approx(6.7)       # was 7.2: the band 6.7-7.2 within the reach
    *_, eng = _engine()
    assert _clear_distance(eng) == 2.5                      # x_d 2.5: as before


# -- the reach falling at run time: an x_d in force judged again (Engine._judge_reach)
#: paper-calm in 0.1 m/s into the wall at image fidelity (the frames' last bin is the
#: subject), x_d 7 within the 8 m head's 7.2 m reach; the head set to 5 m at 20 s (its frames
#: from then end at 5 m, as a head set shorter by the sonar's own application sends them)
SHRINK = parse_scenario(CALM_CURRENT_TEXT.replace("x_d = 2.5", "x_d = 7.0"), "shrink", "test")
SHRINK_S, SHRINK_TO_M, SHRINK_END_S = 20.0, 5.0, 45.0


class _Shortened:
    """The link, its imaging frames from ``SHRINK_S`` on ending at ``SHRINK_TO_M``."""

    def __init__(self, link) -> None:
        self.__dict__["_l"] = link

    def __getattr__(self, name):
        return getattr(self._l, name)

    def poll(self):
        from core.messages import SonarFrame
        return [dataclasses.replace(s, image=s.image[:int((SHRINK_TO_M - s.range_start) / s.bin_m)])
                if type(s) is SonarFrame and s.t >= SHRINK_S else s for s in self._l.poll()]


def _shrink_flight(quiet: bool):
    import numpy as np
    from flights import quiet_step
    from sim.truth import followed_wall, true_wall_state_and_sonar
    sim, link, cfg = build(SHRINK, 1, "image")
    polled = Polled(_Shortened(link))
    eng = Engine(polled, cfg)
    assert eng.command({"op": "arm"})["ok"]
    ticks, changes, closest, rows, bounded = [], [], math.inf, np.zeros((16, 8)), None
    for _ in range(int(round(SHRINK_END_S / cfg.period_s))):
        link.advance(cfg.period_s)
        if quiet:
            rows, _ = quiet_step(eng, polled, rows)
        else:
            eng.tick()
        if bounded is None and eng.follower.setpoint.x_d != 7.0:
            bounded = eng.t
        if not changes or changes[-1][1] != eng.mode:
            changes.append((eng.t, eng.mode, eng.mode_reason))
        *_, p = true_wall_state_and_sonar(sim.eta, sim.nu, followed_wall(sim.world, sim.eta))
        closest = min(closest, sim.world.clearance(np.asarray(p)))
        ticks.append((eng.mode, tuple(float(v) for v in eng.tau), eng.fixes_accepted))
    return eng, sim, closest, ticks, changes, bounded


@pytest.fixture(scope="module")
def shrink_flights():
    return {quiet: _shrink_flight(quiet) for quiet in (False, True)}


@pytest.mark.parametrize("quiet", [False, True])
def test_x_d_in_force_is_bounded_when_the_heads_range_falls_in_a_current(shrink_flights, quiet):
    """Before, x_d 7 stayed in force with the head at 5 m: the law backed off beyond the fan,
    LOST WALL's hold-off (bounded to the reach) brought the vehicle in, SERVOING backed it off
    again: LOST WALL every ~8 s to the end, 17 fixes in the 40 s after, nothing said why. Now
    the first frame ending at 5 m bounds x_d to the 4.5 m reach and says so; the one LOST WALL
    is the approach from 7 m into the fan; SERVOING from then on, on the fixes."""
    eng, sim, closest, ticks, changes, bounded = shrink_flights[quiet]
    assert SHRINK_S <= bounded < SHRINK_S + 0.6 and eng.follower.setpoint.x_d == 4.5
    said = [a for a in eng.alerts if a["text"].startswith("x_d 7 m bounded")]
    assert len(said) == 1 and said[0]["text"] == (
        "x_d 7 m bounded to 4.5 m: the sonar's usable reach fell to 4.5 m (0.9 x its range 5 m, "
        "its latest frame's last bin); set x_d again to change it"), said
    after = [(t, m) for t, m, _ in changes if t > SHRINK_S]
    assert [m for _, m in after] == ["LOST WALL", SERVOING] and after[1][0] < SHRINK_S + 6.0, changes
    assert not sim.contacts and closest > 3.5
    n = round(SHRINK_S / eng.config.period_s) + round(10.0 / eng.config.period_s)
    assert ticks[-1][2] - ticks[n][2] >= 25          # the fixes of the last 15 s (2 Hz)
    assert abs(eng.estimate.x - 4.5) < 0.2, eng.estimate.x
    # x_d set beyond the reach again is refused, named; within it taken
    ack = eng.command(_set("x_d", 5.0))
    assert not ack["ok"] and "usable reach 4.5 m (0.9 x its range 5 m, its latest frame's" in ack["error"]
    assert eng.command(_set("x_d", 4.0))["ok"]


def test_the_bounded_x_d_is_the_same_through_the_compiled_stretch(shrink_flights):
    assert shrink_flights[False][3] == shrink_flights[True][3]
