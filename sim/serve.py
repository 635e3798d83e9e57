"""The scenario mode of ``sonarservo core``: a served core driving the simulator.

:func:`scenario_parts` is the ``sim_factory`` the ``sonarservo`` command hands to
:func:`core.server.main`: it builds the scenario's simulated vehicle and link, the engine
configuration the scenario asks for, and the simulator's ground truth for the console's
truth column (:func:`sim.truth.truth_of`, against the wall being followed; never used for control).
"""
from __future__ import annotations

from functools import partial

from core.server import CoreParts
from sim.scenario import build, load_scenario
from sim.truth import truth_of

DEFAULT_SCENARIO = "paper-calm"


def scenario_parts(scenario: str | None, seed: int | None) -> CoreParts:
    """Simulated core parts for ``scenario`` (a built-in name or a TOML file; default
    ``paper-calm``) and ``seed`` (default: the scenario's)."""
    name = scenario or DEFAULT_SCENARIO
    simulator, link, cfg = build(load_scenario(name), seed)
    truth = partial(truth_of, simulator)
    return CoreParts(link, cfg, f"simulator {name}", simulated=True, truth=truth)
