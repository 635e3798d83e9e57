"""A real-time core loads its compiled kernels before its first tick, never mid-trial: a kernel
loaded from numba's cache costs ~10-20 ms of CPU, up to a whole 50 Hz period, and compiling one
(no cache) seconds. ``core.clock.warm_engine`` (what ``run_realtime`` calls before its first
tick) must leave nothing in ``core`` to load once armed.

Each case runs in a fresh process (a kernel another test loaded would hide a missing warm-up):
build the engine, warm it, step the simulator once, note every ``core`` kernel's loaded
signatures, arm, run 40 s (SEARCHING's station keeping, the first fixes, SERVOING), compare.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

PROBE = r"""
import json, sys
from numba.core.registry import CPUDispatcher
from core.clock import run_lockstep, warm_engine
from core.engine import Engine
from sim.scenario import build, load_scenario

def loaded():
    out = {}
    for name, mod in list(sys.modules.items()):
        if name == "core" or name.startswith("core."):
            for v in list(vars(mod).values()):
                if isinstance(v, CPUDispatcher):
                    out[f"{v.__module__}.{v.__name__}"] = len(v.signatures)
    return out

scenario, warm, seconds = sys.argv[1], sys.argv[2] == "warm", float(sys.argv[3])
sim, link, cfg = build(load_scenario(scenario), 1)
eng = Engine(link, cfg)
if warm:
    warm_engine(eng)
link.advance(cfg.period_s)          # the simulator's own kernels (not the core's) load here
before = loaded()
eng.command({"op": "arm"})
run_lockstep(eng, link, seconds)
after = loaded()
print(json.dumps({"mode": eng.mode, "fixes": eng.fixes_accepted,
                  "loaded_mid_trial": sorted(k for k, n in after.items() if n != before.get(k, 0))}))
"""


def _probe(scenario: str, warm: bool, seconds: float = 40.0) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-c", PROBE, scenario, "warm" if warm else "cold", str(seconds)],
                       capture_output=True, text=True, cwd=ROOT, env=env, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("scenario", ["wall-end", "bluerov2-wall"])
def test_a_warmed_core_loads_no_kernel_once_armed_in_a_current(scenario):
    """wall-end: an imaging sonar, waves and a 0.03 m/s current; bluerov2-wall: the Ping360
    (a scanning sonar) and the BlueROV2's model. Both hold station in SEARCHING first."""
    got = _probe(scenario, warm=True)
    assert got["mode"] == "SERVOING" and got["fixes"] > 10, got
    assert got["loaded_mid_trial"] == [], got


def test_without_the_warm_up_the_laws_and_the_detector_load_mid_trial():
    """The probe sees what it is for: unwarmed, the first armed ticks and frames load the
    compiled laws, the surge monitor's step and the detector's fits."""
    got = _probe("wall-end", warm=False, seconds=10.0)
    # (the follower's tick, core.control.control_tick, the fusion's and the journal's kernels
    # have one given signature each: they load when their module is imported)
    for kernel in ("core.control.dynamic_control",
                   "core.actuator_monitor.surge_step_sonar", "core.detect.fits._ransac"):
        assert kernel in got["loaded_mid_trial"], got
