"""IDENT kept off the floor the core knows (safety review 20, finding 2).

IDENT's heave block flies open-loop doublets (+-a tau_max[Z], 8 s each) that no depth law
holds, and nothing judged the floor at its start or in its guard: the built-in plan, heave
only, in 3.0 m of water reached the floor 16 times from 70.4 s (stopped only by the DVL's lost
bottom lock, named "navigation stale: dvl"). Now a plan whose heave the controller's model puts
below the depth law's floor is refused at the start, named, nothing started
(``Ident._ident_floor_unfit``, ``core.engine.ident.heave_excursion``), and IDENT stops,
named "IDENT stopped: the floor ...", when the depth reaches that floor (``ident_floor_near``).
Fix fidelity (the image path is not the subject), a 0.1 m/s current.
"""
from __future__ import annotations

import re

import pytest

from core.control import NominalModel
from core.engine import Engine
from core.engine.ident import heave_excursion
from core.manoeuvre import parse_ident
from core.modes import DISARMED, IDENT, SEARCHING
from flights import Polled
from sim.scenario import BUILTINS, build, parse_scenario
from test_nav_gates import fly

#: the built-in identification run, heave only, in ``depth`` m of water, in a current
def _heave_only(depth: float) -> object:
    text = (BUILTINS["ident"].replace('axes = ["surge", "sway", "heave", "yaw"]', 'axes = ["heave"]')
            .replace("depth_m = 6.0", f"depth_m = {depth}")
            + "\n[current]\nspeed_mps = 0.1\ndirection_deg = 0.0\n")
    return parse_scenario(text, f"ident-heave-{depth}", "test")


def test_the_models_heave_excursion_is_the_simulated_vehicles():
    """The default plan's heave on the reference model: about 2.4 m down (docs/SCENARIOS.md:
    "about 2.5 m down and back"); no heave block, none; amplitude 1.0, more."""
    model = NominalModel.from_params()
    exc = heave_excursion(parse_ident({}), model)
    assert 2.0 < exc < 2.8, exc
    assert heave_excursion(parse_ident({"axes": ["surge", "yaw"]}), model) == 0.0
    assert heave_excursion(parse_ident({"amplitudes": [1.0]}), model) > exc


@pytest.mark.parametrize("depth, over", [(3.0, {}), (3.5, {"amplitudes": [1.0]})])
def test_a_plan_whose_heave_reaches_the_floor_is_refused_at_the_start(depth, over):
    """The review's two runs (3.0 m, the default plan: 16 floor contacts; 3.5 m, amplitude
    1.0: 16) refused, named, nothing started; the built-in 6 m run starts."""
    sim, link, cfg = build(_heave_only(depth), 1, "fix")
    eng = Engine(Polled(link), cfg)
    assert eng.command({"op": "arm"})["ok"]
    ack = eng.command({"op": "ident", "plan": over})
    assert not ack["ok"] and eng.mode == SEARCHING and eng.mode_state.ident is None, ack
    assert ack["error"].startswith("identification manoeuvre refused: the plan's heave reaches "
                                   "about "), ack
    assert f"the water {depth:.2f} m deep, as configured (floor_depth_m)" in ack["error"], ack
    sim, link, cfg = build(_heave_only(6.0), 1, "fix")
    eng = Engine(Polled(link), cfg)
    assert eng.command({"op": "arm"})["ok"] and eng.command({"op": "ident"})["ok"]
    assert eng.mode == IDENT


_PATHS: dict = {}


@pytest.mark.parametrize("quiet", [False, True])
def test_ident_stops_at_the_floor_the_model_did_not_foresee(quiet):
    """The controller's model damps heave 4 times the vehicle's (its prediction fits the
    3.5 m basin; the vehicle's doublet does not): IDENT stopped at the floor's limit, named,
    station keeping after; no floor contact (before the mend: the 0.5 doublet flew on to the
    floor)."""
    sc = _heave_only(3.5)
    base = build(sc, 1, "fix")[2].model.params
    damped = NominalModel.from_params({**base, "Zw": 4 * base["Zw"], "Zww": 4 * base["Zww"]})
    acks = []

    def change(eng, samples):
        if not acks and eng.t >= 0.5:
            acks.append(eng.command({"op": "ident"}))
        return samples
    eng, sim, _, _, ticks = fly(75.0, change, quiet, sc, config={"model": damped})
    assert acks[0]["ok"], acks
    assert eng.mode == SEARCHING, eng.mode_reason
    assert re.match(r"IDENT stopped: the floor: 2\.[45]\d m deep, at or below 2\.[45]\d m \(1 m "
                    r"above the floor, the water 3\.[45]\d m deep, as ", eng.mode_reason), eng.mode_reason
    assert eng.ident_status()["reason"] == eng.mode_reason
    assert 40.0 < eng.ident_status()["elapsed_s"] < 48.0   # (the 0.25 doublet's dive)
    assert [c for c in sim.contacts if c[1] == "floor"] == [], sim.contacts
    assert abs(float(sim.eta[2]) - sc.setpoint.z_d) < 0.1, sim.eta   # (back at z_d)
    assert DISARMED not in {m for m, _ in ticks}
    other = _PATHS.setdefault(not quiet, None)
    _PATHS[quiet] = ticks
    assert other is None or other == ticks   # both paths alike, bit for bit
