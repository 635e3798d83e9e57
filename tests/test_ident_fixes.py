"""IDENT and the fixes the gate or the judge rejected (core.engine.ident).

The identified model is fitted on the thrust sent and the velocity sensors' samples only
(tools.identify.IdentData: tau, DVL, gyro, depth, attitude and IDENT's spans), so no fix, and
no ghost, reaches it. IDENT reads fixes only for its clearance from the wall
(``Ident._ident_wall``: the ``ident`` command's refusal and the ``ident_wall_near`` guard):
fixes the gate accepted, and strong ones it rejected only for contradicting the estimate
(``ladder.contradicts``, the one rule), besides the estimate itself. Such a fix can only stop
IDENT sooner, never steer it.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from core.detect.detector import WallFix
from core.engine import Engine, EngineConfig
from core.engine.config import IDENT_CLEARANCE_M
from tools.identify import IdentData
from tools.replay import ReplayLink


def _fix(x: float, accepted: bool, reason: str = "ok") -> WallFix:
    return WallFix(1.0, x, 0.0, 60, 1.0, 0.0, np.zeros((0, 2), np.float32), np.zeros(0, bool),
                   "ransac", accepted, reason)


def test_the_identified_model_is_fitted_on_no_fix():
    names = {f.name for f in dataclasses.fields(IdentData)}
    assert names == {"t_tau", "tau", "t_dvl", "u", "v", "w", "t_gyro", "r", "t_depth", "z",
                     "t_att", "phi", "theta", "spans"}, names


def _fix_n(x: float, inliers: int, reason: str) -> WallFix:
    return dataclasses.replace(_fix(x, False, reason), inliers=inliers)


def test_idents_clearance_reads_an_accepted_fix_and_a_strong_contradicting_one_never_a_weak_ghost():
    # A rejected fix stops IDENT only when it is strong and was refused only for disagreeing
    # with the estimate (ladder.contradicts, session 16's surgecut: the sonar sees a wall the
    # estimate does not, as when the DVL misreads the script's surge). Reading it can only stop
    # IDENT sooner, never steer: a ghost costs an early stop, not a contact.
    eng = Engine(ReplayLink(0.0, armed=False), EngineConfig())
    near = eng.config.min_standoff_m + IDENT_CLEARANCE_M - 0.2
    strong = 2 * eng.detector.config.min_inliers
    eng.last_fix = _fix_n(near, strong - 1, "innovation 812.0 > chi2 9.21")   # a weak ghost
    assert eng._ident_wall(None, 0.0) is None
    eng.last_fix = _fix_n(near, strong, "too few points (3 < 20)")            # not a comparison
    assert eng._ident_wall(None, 0.0) is None
    eng.last_fix = _fix_n(near, strong, "innovation 812.0 > chi2 9.21")       # the sonar outranks
    assert eng._ident_wall(None, 0.0) == near
    eng.last_fix = _fix(near, True)
    assert eng._ident_wall(None, 0.0) == near
    assert eng._ident_wall(None, 1.5) is None          # captured before IDENT's start: not read
    eng.last_fix = _fix(math.nan, True)
    assert eng._ident_wall(None, 0.0) is None
