"""A surge FAILSAFE in a current (safety review of session 16, finding 2).

Run 203's stuck surge thruster (``tests/test_actuator_fault.py``: the campaign's paper-waves
draws of seed 1 run 203, the thruster stuck for 60 s instead of 13.6 s) in a current straight
at the wall. The evasion carried the vehicle clear of the wall, and the surge FAILSAFE
disarmed it there ("clear of the wall at 2.53 m ... disarmed"): with the thrust cut the current
set it onto the wall the sonar still saw (34 contacts from 127 s at 0.1 m/s). A surge FAILSAFE
now cuts only on the evidence that nothing pushes the vehicle onto the wall
(``core.engine.evasion.sea_calm``: the force the distance integrator held off the wall before
the fault, once it has learnt; tests/test_surge_cut_evidence.py); otherwise the evasion
holds off the wall with sway and yaw, the reason says why, and it ends when the surge responds
again. Flown per tick (the ladder's calm off) and as ``sonarservo run --fidelity fix`` flies
it (compiled stretches), scored on the simulator's true state.
"""
from __future__ import annotations

import numpy as np
import pytest

from sim.experiments.executor import run_tasks
from test_nav_failsafe import _flight

#: run 203's draws, its stuck surge thruster held 60 s, a current of {current} m/s at the wall
STUCK_IN_CURRENT = """
[run]
duration_s = {duration}
seed = 1426395903
settle_s = 40.0

[setpoint]
x_d = 2.5
psi_d_deg = 0.0
z_d = 0.75
ydot_d = 0.025

[gains]
kx = 0.7
kz = 0.5
kpsi = 0.35
ku = 20.0
kv = 10.0
kw = 20.0
kr = 4.0
ki_x = 2.0
ki_y = 2.0
ki_z = 3.0

[initial]
x = 3.8354
psi_deg = -29.2291
z = 1.143

[model]
error = 0.0319

[sonar]
rate_hz = 2.0

[waves]
height_m = 0.286
period_s = 2.1553
direction_deg = 1.9511
reflection = 0.3986

[current]
speed_mps = {current}
direction_deg = 0.0

[[faults]]
kind = "thruster"
axis = "X"
mode = "stuck"
start_s = 73.7997
duration_s = 60.0
"""

DURATION_S = 150.0
CURRENTS = (0.1, 0.2)


@pytest.fixture(scope="module")
def flights():
    keys = [(c, how) for c in CURRENTS for how in ("tick", "stretch")]
    tasks = [(how, STUCK_IN_CURRENT.format(current=c, duration=DURATION_S), DURATION_S)
             for c, how in keys]
    return dict(zip(keys, run_tasks(_flight, tasks, jobs=2)))


@pytest.mark.parametrize("current", CURRENTS)
def test_a_stuck_surge_in_a_current_is_not_disarmed_clear_of_the_wall_but_held_off_it(
        flights, current):
    r = flights[(current, "tick")]
    assert r["contacts"] == 0, r["first_contact_s"]
    assert r["closest_m"] > 0.5
    reasons = [(t, m, why) for t, m, why in r["modes"]]
    evasion = [i for i, (t, m, why) in enumerate(reasons)
               if m == "TOO NEAR" and "surge not responding" in why]
    assert evasion, reasons
    held = [(t, why) for t, m, why in reasons if "not disarmed, holding off the wall" in why]
    assert held, reasons
    t_held, why = held[0]
    assert "the sea pushes it onto the wall" in why and "a current" in why, why
    # never disarmed by the surge FAILSAFE: held off the wall, within the sonar's reach
    assert not [why for t, m, why in reasons if m == "FAILSAFE" and "surge" in why], reasons
    t, x = r["t"], r["x"]
    holding = (t > t_held) & (t < 73.8 + 60.0)
    assert holding.any()
    assert x[holding].min() > 1.5 and x[holding].max() < 4.0, (x[holding].min(), x[holding].max())
    # after the fault: the ladder's own rules (held 60 s at 66 deg, the evasion has carried
    # it past the wall's end: LOST WALL's hold-off on dead reckoning), never nearer
    assert x[t > t_held].min() > 1.2


@pytest.mark.parametrize("current", CURRENTS)
def test_the_held_evasion_in_compiled_stretches_is_the_per_tick_flight(flights, current):
    tick, stretched = flights[(current, "tick")], flights[(current, "stretch")]
    assert stretched["mode_changes"] == tick["mode_changes"]
    assert stretched["contacts"] == tick["contacts"] == 0
    np.testing.assert_array_equal(stretched["x"], tick["x"])
    np.testing.assert_array_equal(stretched["tau"], tick["tau"])
