"""The Ping360's per-beam innovation gate cannot lock out the sonar (core.engine.scanning's
``_sweep_disputes``): with ``scan.fix = "beam"`` the beams keep the estimate and each beam is
gated against it (``scan.beam_gate_chi2``); an estimate knocked off with a small variance (a
gyro or DVL glitch, a ghost sweep taken) refuses the beams that see the true wall, and the
sweeps that re-acquire it must restart the estimate, not only be read for the situation.

bluerov2-wall with its Ping360, a 0.1 m/s current into the wall, flown tick by tick: a
scanning sonar's run never goes through the compiled stretch (its beams come every tick,
core.engine.stretch: "no sonar beams"), so there is no second path to compare.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from core.detect.detector import WallFix
from core.engine import Engine, EngineConfig
from sim.scenario import BUILTINS, build, parse_scenario
from test_ghost_fix import Log
from tools.replay import ReplayLink

#: the knock's time, s (SERVOING on the wall since about 30 s), and the flight's end
KNOCK_S, END_S = 34.0, 44.0
#: bluerov2-wall with the per-beam update, in a 0.1 m/s current towards the wall (north)
BEAM_CURRENT = (BUILTINS["bluerov2-wall"] + "\n[current]\nspeed_mps = 0.1\ndirection_deg = 0.0\n"
                + '\n[scan]\nfix = "beam"\n')


def _knocked_flight(dx_m: float, dpsi_deg: float) -> dict:
    """Fly to ``KNOCK_S``, restart the estimate ``dx_m`` and ``dpsi_deg`` off its own
    prediction with its small variance (and the per-beam covariance with it: what an applied
    wrong fix leaves), fly to ``END_S``; the per-tick errors of the estimate against the
    truth after the knock, the true distances, the modes and the alerts."""
    simulator, link, cfg = build(parse_scenario(BEAM_CURRENT, "bluerov2-wall-beam-current", "test"),
                                 None, "image")
    log = Log()
    eng = Engine(link, cfg, recorder=log)
    assert eng.command({"op": "arm"})["ok"]
    out = {"t": [], "e_psi_deg": [], "e_x_m": [], "x_true": [], "modes": set()}
    knocked = False
    for i in range(int(round(END_S / cfg.period_s))):
        link.advance(cfg.period_s)
        eng.tick()
        t = (i + 1) * cfg.period_s
        if not knocked and t >= KNOCK_S - 1e-9:
            knocked = True
            assert eng.mode == "SERVOING" and eng.config.scan.fix == "beam"
            x, psi = eng.fusion.predicted_at(t)
            var = eng.fusion.variance_at(t)
            wrong = WallFix(t, x + dx_m, psi + math.radians(dpsi_deg), 40, 1.0, 0.0,
                            np.zeros((0, 2), np.float32), np.zeros(0, bool), "ransac", True, "ok")
            assert eng.fusion.on_fix(wrong, var)
            eng.beam_updater.start(t, var)
            accepted0 = eng.fixes_accepted
            continue
        if knocked:
            truth, est = simulator.wall_truth(), eng.estimate
            out["t"].append(t)
            out["e_psi_deg"].append(math.degrees(est.psi - truth.psi))
            out["e_x_m"].append(est.x - truth.x)
            out["x_true"].append(truth.x)
            out["modes"].add(eng.mode)
    out["t"] = np.array(out["t"])
    for k in ("e_psi_deg", "e_x_m", "x_true"):
        out[k] = np.abs(np.array(out[k])) if k != "x_true" else np.array(out[k])
    out["alerts"] = [a for a in log.alerts if a[0] >= KNOCK_S]
    out["sweep_restarts"] = eng.fixes_accepted - accepted0
    out["gated"] = eng.beam_updater.gated
    return out


@pytest.mark.parametrize("dpsi_deg", [20.0, -20.0])
def test_an_estimate_knocked_20_deg_off_is_restarted_by_the_sweeps_within_3_s(dpsi_deg):
    # before the mend (+20 deg): 5 sweep re-acquisitions in 12 s each read and dropped, the
    # vehicle 13-18 deg off the wall from 42 to 52 s and 0.24 m nearer; (-20 deg): the fix's
    # age ran out, LOST WALL at 4.2 s after the knock
    f = _knocked_flight(0.0, dpsi_deg)
    assert f["gated"] > 0                                  # the beams were refused
    assert any("sonar sweeps agree against the estimate" in a[2] for a in f["alerts"]), f["alerts"]
    assert f["sweep_restarts"] >= 1                        # a sweep restarted the estimate
    late = f["t"] >= KNOCK_S + 3.0
    assert f["e_psi_deg"][late].max() < 5.0, f["e_psi_deg"][late].max()
    assert f["e_x_m"][late].max() < 0.1
    assert f["modes"] <= {"SERVOING"}, f["modes"]
    assert f["x_true"].min() > 1.3                          # x_d 1.5 m, the standoff 1.0 m


def test_an_estimate_knocked_1_m_farther_is_restarted_before_the_standoff():
    # the dangerous side (the estimate puts the wall farther: the vehicle closes on it): every
    # beam refused, the fix's age runs out and the sweeps re-acquire (3 in a row agreeing)
    f = _knocked_flight(1.0, 0.0)
    assert f["sweep_restarts"] >= 1
    late = f["t"] >= KNOCK_S + 3.0
    assert f["e_x_m"][late].max() < 0.1
    assert f["x_true"].min() > 0.9, f["x_true"].min()      # TOO NEAR backs it off the 1.0 m standoff


def _sweep(x: float = 1.5, psi_deg: float = 0.0, accepted: bool = True, reason: str = "ok",
           nis: float = math.nan) -> WallFix:
    fix = WallFix(10.0, x, math.radians(psi_deg), 12, 1.0, 0.0, np.zeros((0, 2), np.float32),
                  np.zeros(0, bool), "ransac", accepted, reason)
    return dataclasses.replace(fix, nis=nis)


def test_a_sweep_disputes_the_estimate_only_on_a_disagreement():
    eng = Engine(ReplayLink(0.0, armed=False), EngineConfig())
    pred = (1.5, 0.0)
    d = eng._sweep_disputes
    assert not d(_sweep(nis=1.0), False, pred)                        # agrees: the beams keep it
    assert not d(_sweep(x=1.9, psi_deg=10.0), False, pred)             # within the jump limits
    assert not d(_sweep(x=3.0), False, None)                           # nothing to dispute
    assert d(_sweep(nis=20.0), False, pred)                            # beyond innovation_chi2
    assert d(_sweep(x=2.1), False, pred)                               # beyond max_jump_x_m
    assert d(_sweep(psi_deg=-16.0), False, pred)                       # beyond max_jump_psi_deg
    assert d(_sweep(), True, pred)                                     # re-acquired against it
    assert d(_sweep(accepted=False, reason="innovation 50.0 > chi2 9.21"), False, pred)
    assert d(_sweep(accepted=False, reason="jump 1.00 m > 0.50 m"), False, pred)
    assert not d(_sweep(accepted=False, reason="too few points (3 < 5)"), False, pred)
