"""IDENT from LOST WALL: its start check and its wall guard on the dead-reckoned estimate
(safety review of session 17, finding 1).

IDENT may start from LOST WALL, where the sonar is blank and the estimate is not valid though
the DVL's dead reckoning tracks the wall within centimetres. The start check and the guard
read the estimate only while it was valid, and with no fix since the start nothing stopped
the script's surge doublets: from LOST WALL (the sonar's detections dropped, ``ident`` 4 s
later) the vehicle flew into the wall in a 0.1 m/s current (true x 1.03 m 11 s in, 0.00 m
16 s in, contact after contact) and in calm water (est 0.40 m, then contact). Now both read
the dead-reckoned ``x - 2 sigma_x`` (as the standoff rules do) once the estimate is past its
fix's age, and a wall seen since arming that neither a recent fix nor the estimate places
refuses IDENT, named. Flown on the real simulated vehicle, per tick and through the compiled
quiet tick (``Engine.quiet_tick``, the stretch's: LOST WALL before IDENT and station keeping
after it run there), calm and in a 0.1 m/s current into the wall, scored on its true state.
"""
from __future__ import annotations

import dataclasses

import pytest

from core.engine import IDENT_CLEARANCE_M
from core.messages import SonarDetection
from sim.experiments.executor import run_tasks
from sim.scenario import BUILTINS, parse_scenario
from test_nav_gates import CALM_CURRENT, fly

CALM = parse_scenario(BUILTINS["paper-calm"], "calm", "test")
T_BLANK, T_IDENT, DURATION = 30.0, 36.0, 75.0   # (the estimate invalid from ~35 s: max_fix_age_s)
#: IDENT's plan: the default's but its heave block (whose doublets the 4 m floor refuses,
#: tests/test_ident_floor.py; the wall stops these in the surge block)
IDENT = {"op": "ident", "plan": {"axes": ["surge", "sway", "yaw"]}}


def _fly(task: tuple) -> dict:
    current, quiet = task
    acks, modes = [], []

    def change(eng, samples):
        if eng.t >= T_BLANK:   # the sonar blank from T_BLANK to the end
            samples = [s for s in samples if type(s) is not SonarDetection]
        if not acks and eng.t >= T_IDENT:
            est = eng.estimate   # the start check reads the dead-reckoned estimate
            assert est.dead_reckoning and not est.valid, est
            acks.append((eng.mode, eng.command(IDENT)))
        if not modes or modes[-1][1] != eng.mode:
            modes.append((round(eng.t, 2), str(eng.mode), eng.mode_reason))
        return samples

    eng, sim, closest, _, ticks = fly(DURATION, change, quiet=quiet,
                                      sc=CALM_CURRENT if current else CALM)
    return {"acks": acks, "modes": modes, "closest_m": closest, "contacts": len(sim.contacts),
            "ticks": ticks, "min_standoff_m": eng.config.min_standoff_m}


CASES = [(c, q) for c in (0.0, 0.1) for q in (False, True)]


@pytest.fixture(scope="module")
def flights():
    return dict(zip(CASES, run_tasks(_fly, CASES, jobs=2)))


@pytest.mark.parametrize("current", [0.0, 0.1])
def test_ident_from_lost_wall_stops_on_the_dead_reckoned_wall_clear_of_it(flights, current):
    r = flights[(current, False)]
    (mode, ack), = r["acks"]
    assert mode == "LOST WALL" and ack["ok"], (mode, ack)
    after = [m for m in r["modes"] if m[0] >= T_IDENT]
    assert after[0][1] == "IDENT", after
    stop = after[1]
    assert stop[1] == "SEARCHING" and stop[2].endswith("identification stopped"), after
    near = float(stop[2].split("wall ")[1].split(" m")[0])
    assert near <= r["min_standoff_m"] + IDENT_CLEARANCE_M + 0.05   # (the reason rounds to 0.1 m)
    # before: contact after contact (0.1 m/s), est 0.40 m then contact (calm)
    assert r["contacts"] == 0 and r["closest_m"] > r["min_standoff_m"], r["closest_m"]


@pytest.mark.parametrize("current", [0.0, 0.1])
def test_ident_from_lost_wall_flies_the_same_per_tick_and_through_the_quiet_tick(flights, current):
    a, b = flights[(current, False)], flights[(current, True)]
    assert a["ticks"] == b["ticks"] and a["modes"] == b["modes"]


def test_ident_refused_when_no_fix_nor_dead_reckoning_places_the_wall():
    # LOST WALL, and the estimate no longer dead-reckoned (the DVL or gyro lost as well,
    # before the navigation FAILSAFE follows): the doublets would fly blind at a wall known
    # to be there. Refused, named; with the dead reckoning back, IDENT starts.
    said = []

    def change(eng, samples):
        if eng.t >= T_BLANK:
            samples = [s for s in samples if type(s) is not SonarDetection]
        if not said and eng.t >= T_IDENT:
            est = eng.estimate
            assert eng.mode == "LOST WALL" and est.dead_reckoning and not est.valid
            eng.estimate = dataclasses.replace(est, valid=False, dead_reckoning=False, status="dvl stale")
            said.append(eng.command(IDENT))
            eng.estimate = est
            said.append(eng.command(IDENT))
        return samples

    fly(T_IDENT + 0.1, change, sc=CALM_CURRENT)
    refused, started = said
    assert not refused["ok"] and refused["error"].startswith(
        "identification manoeuvre refused: the wall's distance unknown: no accepted fix for "), refused
    assert refused["error"].endswith("s and no dead reckoning (dvl stale)"), refused
    assert started["ok"], started
