"""Two rules of the sonar's word that had no test of their own (session 16's "still open"):
the surge cut's sonar guard alone (core.engine.evasion's ``sonar_disagrees``), and the
navigation FAILSAFE's ``sonar_back`` after the wall's estimate was forgotten (its reset
waiting for the sonar) when the first fix back is a ghost and the next strong fix contradicts
it (``ModeLadder._sonar_outranks``).
"""
from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

from core.detect.config import DetectorConfig
from core.detect.detector import WallFix
from core.engine.config import STRONG_FIX_FACTOR
from core.engine.evasion import SONAR_AGREES_S, sonar_disagrees
from core.messages import DvlSample, SonarDetection
from core.modes import FAILSAFE
from test_nav_gates import fly


def _fix(t=10.0, x=2.0, inliers=60, accepted=False, reason="innovation 50.0 > chi2 9.21"):
    return WallFix(t, x, 0.0, inliers, 1.0, 0.01, np.zeros((0, 2), np.float32),
                   np.zeros(0, bool), "ransac", accepted, reason)


def _engine(fix, sonar_beams=0, min_points=5):
    cfg = SimpleNamespace(scan=SimpleNamespace(min_points=min_points))
    return SimpleNamespace(last_fix=fix, sonar_beams=sonar_beams, config=cfg,
                           detector=SimpleNamespace(config=DetectorConfig()))


def _at(t, x=3.0):
    return SimpleNamespace(t=t, est=SimpleNamespace(x=x))


def test_the_surge_cuts_sonar_guard_alone():
    # before the surge fault cuts the thrust on the estimate's word, the newest fix (captured
    # within SONAR_AGREES_S, 1 s) must not contradict the estimate: strong (2 x the min_inliers
    # it was judged with) and rejected by the innovation gate or the jump rule alone
    strong = STRONG_FIX_FACTOR * DetectorConfig().min_inliers
    why = sonar_disagrees(_engine(_fix(inliers=strong)), _at(10.5))
    assert why == ("the sonar disagrees: a fix at 2.00 m (40 inliers) rejected against the "
                   "estimate's 3.00 m (innovation 50.0 > chi2 9.21): the DVL's velocity or the "
                   "estimate is wrong, not disarmed")
    assert sonar_disagrees(_engine(_fix(reason="jump 1.00 m > 0.50 m")), _at(10.5))
    assert sonar_disagrees(_engine(_fix()), _at(10.0 + SONAR_AGREES_S))      # (1 s: fresh)
    assert sonar_disagrees(_engine(None), _at(10.5)) is None                  # no fix
    assert sonar_disagrees(_engine(_fix()), _at(10.0 + SONAR_AGREES_S + 0.01)) is None  # old
    assert sonar_disagrees(_engine(_fix(t=math.nan)), _at(10.5)) is None
    assert sonar_disagrees(_engine(_fix(inliers=strong - 1)), _at(10.5)) is None   # weak
    assert sonar_disagrees(_engine(_fix(accepted=True, reason="ok")), _at(10.5)) is None
    assert sonar_disagrees(_engine(_fix(reason="too few points (4 < 20)")), _at(10.5)) is None
    assert sonar_disagrees(_engine(_fix(x=math.nan)), _at(10.5)) is None
    # a Ping360 sweep's fix is strong at 2 x scan.min_points (ladder.judged_min_inliers)
    assert sonar_disagrees(_engine(_fix(inliers=10), sonar_beams=1000), _at(10.5))
    assert sonar_disagrees(_engine(_fix(inliers=9), sonar_beams=1000), _at(10.5)) is None


def blackout_then_ghost(ghost_dx_m: float):
    """The DVL and the sonar both silent from 10 to 15 s (the navigation FAILSAFE waits for
    the sonar with zero thrust and forgets the wall's estimate: ``keep_clear_after``), then the
    first detection back a ghost ``ghost_dx_m`` off the true wall (m, a strong one: 255
    inliers), the next ones true."""
    ghost = [False]

    def change(eng, samples):
        out = []
        for s in samples:
            if type(s) in (DvlSample, SonarDetection) and 10.0 <= s.t < 15.0:
                continue
            if type(s) is SonarDetection and s.t >= 15.0 and not ghost[0]:
                ghost[0] = True
                s = dataclasses.replace(s, x=s.x + ghost_dx_m)
            out.append(s)
        return out
    return change


@pytest.mark.parametrize("quiet", [False, True])
@pytest.mark.parametrize("ghost_dx_m, taken_because", [
    (1.5, "nearer than the estimate's"),                      # the ghost too far: into the wall
    (-0.9, "against an estimate resting on one unconfirmed fix")])   # too near: off it
def test_sonar_back_on_a_ghost_after_the_reset_gives_way_to_the_next_strong_fix(
        ghost_dx_m, taken_because, quiet):
    # in 0.1 m/s into the wall: FAILSAFE at 10.82 s (the DVL stale), zero thrust waiting for
    # the sonar at 12.52 s (the estimate forgotten: no dead reckoning), "sonar fix again" on
    # the ghost (15.0 s: the first fix after the reset has nothing to be compared with, so it
    # is accepted), and the true fix of 15.5 s, rejected by the gate against the ghost's
    # estimate, is taken against it: the estimate on the true wall from then on, no contact
    eng, sim, closest, _, ticks = fly(24.0, blackout_then_ghost(ghost_dx_m), quiet=quiet)
    assert not sim.contacts and closest > 1.5, closest
    texts = [(a["t"], a["text"]) for a in eng.alerts]
    back = [t for t, x in texts if x.startswith("FAILSAFE: sonar fix again")]
    assert back and 15.0 < back[0] < 15.5
    assert any(x.startswith("FAILSAFE: no accepted sonar fix for 3.0 s") for _, x in texts)
    taken = [(t, x) for t, x in texts if "taken against the estimate" in x]
    assert taken and taken[0][1].startswith("fix at 15.50 s taken against the estimate")
    assert taken_because in taken[0][1]
    assert eng.mode == FAILSAFE and "keeping clear of the wall on the sonar" in eng.mode_reason
    assert abs(eng.estimate.x - sim.wall_truth().x) < 0.2
