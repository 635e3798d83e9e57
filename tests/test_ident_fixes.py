"""IDENT and the fixes the gate or the judge rejected (core.engine.ident).

The identified model is fitted on the thrust sent and the velocity sensors' samples only
(tools.identify.IdentData: tau, DVL, gyro, depth, attitude and IDENT's spans), so no fix, and
no ghost, reaches it. IDENT reads fixes only for its clearance from the wall
(``Ident._ident_wall``: the ``ident`` command's refusal and the ``ident_wall_near`` guard), and
only fixes as judged (accepted by the gate, or taken against the estimate by the ladder's
``_sonar_outranks``: the one rule), besides the estimate itself.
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


def test_idents_clearance_reads_a_rejected_fix_never_an_accepted_one_always():
    eng = Engine(ReplayLink(0.0, armed=False), EngineConfig())
    near = eng.config.min_standoff_m + IDENT_CLEARANCE_M - 0.2
    eng.last_fix = _fix(near, False, "innovation 812.0 > chi2 9.21")   # a ghost the gate refused
    assert eng._ident_wall(None, 0.0) is None
    eng.last_fix = _fix(near, True)
    assert eng._ident_wall(None, 0.0) == near
    assert eng._ident_wall(None, 1.5) is None          # captured before IDENT's start: not read
    eng.last_fix = _fix(math.nan, True)
    assert eng._ident_wall(None, 0.0) is None
