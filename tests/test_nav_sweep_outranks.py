"""A strong Ping360 sweep outranks a wrong estimate (core.engine.ladder's ``contradicts``): a
fix is strong with ``STRONG_FIX_FACTOR`` x the ``min_inliers`` it was judged with
(``judged_min_inliers``: a sweep's ``scan.min_points``, 5). Before, the floor was 2 x the
imaging detector's ``min_inliers`` (40) for every fix, and a sweep has ~14 returns: the
ghost/outrank rule (``ModeLadder._sonar_outranks``) never took a sweep, and a wrong estimate
waited for the re-acquisition (``scan``'s ``_reacquire``: 3 sweeps in a row).

bluerov2-wall with its Ping360 (``scan.fix = "deskew"``), a 0.1 m/s current into the wall,
flown tick by tick: a scanning sonar's run never goes through the compiled stretch (its beams
come every tick, core.engine.stretch: "no sonar beams"), so there is no second path.
"""
from __future__ import annotations

import math

import numpy as np

from core.detect.detector import WallFix
from core.engine import Engine
from core.engine.ladder import judged_min_inliers
from sim.scenario import BUILTINS, build, parse_scenario
from test_ghost_fix import Log

#: the knock (SERVOING on the wall since about 30 s) and the flight's end, s
KNOCK_S, END_S = 34.0, 40.0
SWEEP_CURRENT = BUILTINS["bluerov2-wall"] + "\n[current]\nspeed_mps = 0.1\ndirection_deg = 0.0\n"


def test_a_strong_sweep_outranks_an_estimate_that_puts_the_wall_too_far():
    # the estimate restarted 1.2 m farther than its own prediction (a wrong fix applied) with
    # its small variance. Before (fd9ce2e): each sweep (13 inliers < 40) refused by the gate,
    # the vehicle closing on the wall it thought 2.7 m away until 3 sweeps re-acquired it at
    # 35.88 s, 1.03 m away: TOO NEAR at 0.99 m (inside the 1 m standoff). Now the first sweep
    # after the knock (34.02 s, 13 inliers >= 2 x 5) is taken against the estimate: the error
    # gone by 34.5 s, SERVOING throughout, no TOO NEAR
    simulator, link, cfg = build(parse_scenario(SWEEP_CURRENT, "bluerov2-wall-current", "test"),
                                 None, "image")
    log = Log()
    eng = Engine(link, cfg, recorder=log)
    assert eng.command({"op": "arm"})["ok"]
    closest, err, modes = math.inf, [], set()
    for i in range(int(round(END_S / cfg.period_s))):
        link.advance(cfg.period_s)
        eng.tick()
        t = (i + 1) * cfg.period_s
        if abs(t - KNOCK_S) < 1e-9:
            assert eng.mode == "SERVOING" and judged_min_inliers(eng) == cfg.scan.min_points == 5
            x, psi = eng.fusion.predicted_at(t)
            wrong = WallFix(t, x + 1.2, psi, 40, 1.0, 0.0, np.zeros((0, 2), np.float32),
                            np.zeros(0, bool), "ransac", True, "ok")
            assert eng.fusion.on_fix(wrong, eng.fusion.variance_at(t))
        elif t > KNOCK_S:
            truth = simulator.wall_truth()
            closest = min(closest, truth.x)
            err.append((t, abs(eng.estimate.x - truth.x)))
            modes.add(eng.mode)
    taken = [a for a in log.alerts if a[0] >= KNOCK_S and "taken against the estimate" in a[2]]
    assert taken and taken[0][0] < KNOCK_S + 0.2, taken
    assert "inliers put the wall" in taken[0][2] and "the sonar outranks the estimate" in taken[0][2]
    assert not any("sweeps agree against the estimate" in a[2] for a in log.alerts)
    assert max(e for t, e in err if t >= KNOCK_S + 0.5) < 0.1
    assert modes == {"SERVOING"}
    assert closest > 1.3, closest


def test_an_imaging_sonars_fixes_keep_the_imaging_floor():
    sim, link, cfg = build(parse_scenario(BUILTINS["paper-calm"], "paper-calm", "test"), 1, "fix")
    eng = Engine(link, cfg)
    assert judged_min_inliers(eng) == eng.detector.config.min_inliers == 20


def test_the_innovation_gates_run_is_one_rule_for_frames_and_sweeps():
    # core.detect.gating.innovation_run: FixGate._innovation_run (an imaging frame's) and
    # Scanning._reacquire (a sweep's) both extend their run by it: a fix agrees with the one
    # before on its distance (max_jump_x_m) and on its angle's innovation (max_jump_psi_deg),
    # so a vehicle yawing under a wrong estimate's constant angle error keeps the run going
    from core.detect.config import DetectorConfig
    from core.detect.gating import FixGate, innovation_run
    cfg = DetectorConfig()
    lim = math.radians(cfg.max_jump_psi_deg)
    run = []
    for k in range(3):   # the fixes' own angles 2 lim apart, the innovation the same
        run = innovation_run(cfg, run, 2.0, 0.3, (2.0, 0.3 + 2 * k * lim, 0.3))
    assert len(run) == 3
    assert len(innovation_run(cfg, run, 2.0 + 2 * cfg.max_jump_x_m, 0.3, (0.0, 0.3))) == 1
    assert len(innovation_run(cfg, run, 2.0, 0.3 + 2 * lim, (2.0, 0.3 + 2 * lim))) == 1
    gate = FixGate()   # the frames': accepted once more than reacquire_frames agree
    took = [gate._innovation_run(cfg, 2.0, 0.3 + 0.1 * k, 0.1 * k)
            for k in range(cfg.reacquire_frames + 1)]
    assert took == [False] * cfg.reacquire_frames + [True]
