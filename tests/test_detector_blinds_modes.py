"""A detector change that loses the wall, refused in every mode that steers on the sonar's
fixes (safety review of session 17, finding 3).

The change was tried on what the sonar last showed only in the wall modes (SERVOING, WALL
END, CORNER, TOO NEAR). In the navigation FAILSAFE that keeps clear of the wall on the sonar
(the DVL lost, 0.1 m/s into the wall) ``set min_inliers 5000`` was taken: 3 s later "no
accepted sonar fix ... zero thrust", and the current set the vehicle on the wall (true x 0.00
from ~105 s); in LOST WALL the same change would have kept the wall from ever being
re-acquired. Now every mode whose law is not the zero law, and a FAILSAFE while it keeps clear
of a wall, tries it (on the last accepted fix whatever its age: in LOST WALL it is the wall the
mode holds and waits to see again); a change taken without evidence against it is named in
the navigation FAILSAFE's sonar-lost reason as in LOST WALL's. Fix fidelity, a 0.1 m/s current
into the wall, per tick and through the compiled quiet tick (``Engine.quiet_tick``).
"""
from __future__ import annotations

import pytest

from core.messages import DvlSample, SonarDetection
from sim.experiments.executor import run_tasks
from test_nav_gates import fly


def _set(key, value):
    return {"op": "set", "key": key, "value": value}


def _fly(task: tuple) -> dict:
    """``(name, quiet)``: "failsafe" (the DVL dropped from 30 s, min_inliers 5000 at 40 s),
    "named" (the DVL dropped from 30 s, ransac_iters 300 just after the fix at 40 s and the
    sonar blank from then), "lost" (the sonar blank over 30-40 s, min_inliers 5000 at 36 s)."""
    name, quiet = task
    no_dvl = 30.0 if name in ("failsafe", "named") else None
    blank = {"failsafe": None, "named": (40.02, 1e9), "lost": (30.0, 40.0)}[name]
    cmd_t, cmd = {"failsafe": (40.0, _set("min_inliers", 5000)),
                  "named": (40.02, _set("ransac_iters", 300)),
                  "lost": (36.0, _set("min_inliers", 5000))}[name]
    duration = {"failsafe": 60.0, "named": 46.0, "lost": 50.0}[name]
    acks, modes = [], []

    def change(eng, samples):
        t = eng.t
        if no_dvl is not None and t >= no_dvl:
            samples = [s for s in samples if type(s) is not DvlSample]
        if blank is not None and blank[0] <= t < blank[1]:
            samples = [s for s in samples if type(s) is not SonarDetection]
        if not acks and t >= cmd_t:
            acks.append((str(eng.mode), eng.command(cmd)))
        if not modes or modes[-1][1:] != (str(eng.mode), eng.mode_reason):
            modes.append((round(t, 2), str(eng.mode), eng.mode_reason))
        return samples

    eng, sim, closest, _, ticks = fly(duration, change, quiet=quiet)
    return {"acks": acks, "modes": modes, "closest_m": closest, "contacts": len(sim.contacts),
            "ticks": ticks, "min_inliers": eng.detector.config.min_inliers}


CASES = [(n, q) for n in ("failsafe", "named", "lost") for q in (False, True)]


@pytest.fixture(scope="module")
def flights():
    return dict(zip(CASES, run_tasks(_fly, CASES, jobs=2)))


def test_a_blinding_change_is_refused_in_the_navigation_failsafe_on_the_sonar(flights):
    r = flights[("failsafe", False)]
    (mode, ack), = r["acks"]
    assert mode == "FAILSAFE" and not ack["ok"], (mode, ack)
    assert ack["error"].startswith("min_inliers 5000: refused while FAILSAFE: with it the wall of the "
                                   "last accepted fix at ") and ack["error"].endswith("nothing changed")
    assert r["min_inliers"] == 20
    # it goes on keeping clear of the wall on the sonar (before: zero thrust 3 s later, the
    # current setting the vehicle on the wall)
    last = r["modes"][-1]
    assert last[1] == "FAILSAFE" and "keeping clear of the wall on the sonar" in last[2], r["modes"]
    assert r["contacts"] == 0 and r["closest_m"] > 2.0, r["closest_m"]


def test_a_change_taken_in_the_failsafe_is_named_when_the_sonar_goes(flights):
    r = flights[("named", False)]
    (mode, ack), = r["acks"]
    assert mode == "FAILSAFE" and ack["ok"], (mode, ack)
    gone = [why for _t, m, why in r["modes"] if m == "FAILSAFE" and "zero thrust (nothing left" in why]
    assert gone and gone[0].startswith("no accepted sonar fix for 3."), r["modes"]
    assert ("; the detector's settings were changed at 40.0 s (ransac_iters 300) since the last "
            "accepted fix and navigation stale: dvl ") in gone[0], gone[0]


def test_a_blinding_change_is_refused_in_lost_wall_and_the_wall_is_found_again(flights):
    r = flights[("lost", False)]
    (mode, ack), = r["acks"]
    assert mode == "LOST WALL" and not ack["ok"], (mode, ack)
    assert ack["error"].startswith("min_inliers 5000: refused while LOST WALL: with it the wall of the "
                                   "last accepted fix at 29.")
    back = [m for m in r["modes"] if m[0] > 40.0]
    assert back and back[0][1] == "SERVOING", r["modes"]
    assert r["contacts"] == 0 and r["closest_m"] > 2.0


@pytest.mark.parametrize("name", ["failsafe", "named", "lost"])
def test_the_flights_are_the_same_per_tick_and_through_the_quiet_tick(flights, name):
    a, b = flights[(name, False)], flights[(name, True)]
    assert a["ticks"] == b["ticks"] and a["modes"] == b["modes"] and a["acks"] == b["acks"]
