"""The scenario mode of ``sonarservo core``: a served core driving the simulator.

:func:`scenario_parts` is the ``sim_factory`` the ``sonarservo`` command hands to
:func:`core.server.main`: it builds the scenario's simulated vehicle and link, the engine
configuration the scenario asks for, and the simulator's ground truth for the console's
truth column (:func:`sim.truth.true_wall_state`; never used for control).
"""
from __future__ import annotations

import math

from core.server import CoreParts
from sim.scenario import build, load_scenario, scenario_wall
from sim.truth import true_wall_state

DEFAULT_SCENARIO = "paper-calm"


def scenario_parts(scenario: str | None, seed: int | None) -> CoreParts:
    """Simulated core parts for ``scenario`` (a built-in name or a TOML file; default
    ``paper-calm``) and ``seed`` (default: the scenario's)."""
    name = scenario or DEFAULT_SCENARIO
    simulator, link, cfg = build(load_scenario(name), seed)
    wall = scenario_wall()

    def truth() -> dict:
        x, psi, z, ydot = true_wall_state(simulator.eta, simulator.nu, wall)
        return {"x": x, "psi_deg": math.degrees(psi), "z": z, "ydot": ydot}
    return CoreParts(link, cfg, f"simulator {name}", simulated=True, truth=truth)
