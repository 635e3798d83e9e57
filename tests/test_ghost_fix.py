"""The sonar outranks an estimate it contradicts (``ModeLadder._sonar_outranks``): a ghost
(a multipath return at the wall's range + 3 m) as the first fixes after arming, in paper-calm
with a 0.1 m/s current into the wall, at fix fidelity, hull contacts scored.

Before the rule the first fix after ``arm`` had nothing to be compared with, so one ghost
became the estimate (sigma 2 cm) and every true fix after it failed the innovation gate
("innovation 2111 > 9.21" for a fix 0.89 m from the wall with 190 inliers): the vehicle was
driven into the wall, LOST WALL said "no accepted fix for 3.0 s" while the sonar saw the wall
in every frame, and the standoff rule, which reads the estimate, never fired.

- One ghost: the next strong fix outranks the estimate resting on one unconfirmed fix; no
  fix is rejected, SERVOING throughout (without the rule: the run hit the wall).
- Two agreeing ghosts (a confirmed wrong estimate): the gate's own re-acquisition restarts
  the estimate on the sonar after reacquire_frames refused fixes agree; with it off, LOST WALL
  names the disagreeing sonar and the first strong fix nearer than the hold-off distance and
  the estimate outranks it (without the rule: the run hit the wall).

Each flown per tick and in compiled stretches (``sim.stretch``): the same summary.
"""
from __future__ import annotations

import dataclasses
import math

import pytest

from core.detect import DetectorConfig, WallFix
from core.detect.detector import WallDetector
from core.detect.gating import FixGate
from core.engine import Engine
from core.engine.config import COMPARISON_REJECTIONS, STRONG_FIX_FACTOR
from core.engine.ladder import contradicts
from core.recording import EngineRecorder
import sim.experiments.run as run_mod
from sim.experiments.run import run_scenario
from sim.scenario import PAPER_CALM, build, parse_scenario

#: paper-calm with a 0.1 m/s current towards the wall (north: the wall ahead of the start)
GHOST_CURRENT = PAPER_CALM + "\n[current]\nspeed_mps = 0.1\ndirection_deg = 0.0\n"
GHOST_OFFSET_M = 3.0   # the ghost: the wall's line 3 m farther (the start's wall is 4 m away)
#: a summary's fields that are timing (or say which ticks ran compiled)
TIMING = ("realtime_factor", "realtime_factor_cpu", "cpu_time_s", "wall_time_s", "stretch")


def _haunted(monkeypatch, ghosts: int) -> None:
    """The detector's judge (fix fidelity) takes the first ``ghosts`` detections as a ghost:
    the line ``GHOST_OFFSET_M`` farther, 40 of 80 points on it (a strong fix: 2 x
    min_inliers), nothing else seen."""
    judge, left = WallDetector.judge, [ghosts]

    def haunted(self, det, predicted=None, predicted_var=None):
        if left[0] > 0:
            left[0] -= 1
            det = dataclasses.replace(det, x=det.x + GHOST_OFFSET_M, points=80, inliers=40,
                                      others=(), extent=(-1.0, 1.0), end_seen=(False, False))
        return judge(self, det, predicted, predicted_var)

    monkeypatch.setattr(WallDetector, "judge", haunted)


def _gateless(cfg):
    """``cfg`` with the gate's own re-acquisition off (``reacquire_frames`` 0: no run of
    agreeing refused fixes is accepted, core.detect.gating): the engine's rule alone."""
    return dataclasses.replace(cfg, detector=cfg.detector.replace(reacquire_frames=0))


def _summary(monkeypatch, ghosts: int, stretch: bool, duration: float,
             gate_reacquires: bool = True) -> dict:
    _haunted(monkeypatch, ghosts)
    if not gate_reacquires:
        built = run_mod.build
        monkeypatch.setattr(run_mod, "build", lambda *a, **k: (
            lambda sim, link, cfg: (sim, link, _gateless(cfg)))(*built(*a, **k)))
    sc = parse_scenario(GHOST_CURRENT, "ghost-current", "test")
    s = run_scenario(sc, duration=duration, fidelity="fix", stretch=stretch,
                     keep_series=False)["summary"]
    return {k: v for k, v in s.items() if k not in TIMING}


class Log(EngineRecorder):
    """The engine's alerts (t, level, text)."""

    def __init__(self) -> None:
        self.alerts: list[tuple[float, str, str]] = []

    def write(self, kind: str, t: float, payload: dict | None = None) -> None:
        if kind == "alert":
            self.alerts.append((t, payload["level"], payload["text"]))


def _alerts(monkeypatch, ghosts: int, duration: float,
            gate_reacquires: bool = True) -> tuple[list, Engine]:
    """The same flight per tick on the engine (a recorder: no stretch), its alerts."""
    _haunted(monkeypatch, ghosts)
    simulator, link, cfg = build(parse_scenario(GHOST_CURRENT, "ghost-current", "test"), None,
                                 "fix")
    cfg = cfg if gate_reacquires else _gateless(cfg)
    log = Log()
    eng = Engine(link, cfg, recorder=log)
    assert eng.command({"op": "arm"})["ok"]
    for _ in range(int(round(duration / cfg.period_s))):
        link.advance(cfg.period_s)
        eng.tick()
    return log.alerts, eng


def _flown(monkeypatch, ghosts: int, stretch: bool, gate_reacquires: bool = True) -> dict:
    """The summary of 20 s with ``ghosts``; stretched, the same as per tick."""
    s = _summary(monkeypatch, ghosts, stretch, 20.0, gate_reacquires)
    if stretch:
        monkeypatch.undo()
        assert s == _summary(monkeypatch, ghosts, False, 20.0, gate_reacquires)
    assert s["collisions"] == 0 and s["failure"] is None
    return s


def _taken(monkeypatch, ghosts: int, duration: float,
           gate_reacquires: bool = True) -> tuple[list, Engine]:
    """The warnings of fixes taken against the estimate in :func:`_alerts`' flight, the engine."""
    alerts, eng = _alerts(monkeypatch, ghosts, duration, gate_reacquires)
    return [a for a in alerts if "taken against the estimate" in a[2]], eng


@pytest.mark.parametrize("stretch", [False, True])
def test_one_ghost_as_the_first_fix_is_outranked_by_the_next(monkeypatch, stretch):
    s = _flown(monkeypatch, 1, stretch)
    assert [m[1] for m in s["mode_changes"]] == ["SEARCHING", "SERVOING"]
    # the next fix (captured 0.50 s) outranked the ghost's estimate: no fix rejected, the wall
    # kept at x_d 2.5 m (closest 2.48 m; without the rule 354 contacts from 6.47 s)
    assert s["fixes_rejected"] == 0
    assert s["min_wall_distance_m"] > 2.3


def test_one_ghost_alert_names_the_unconfirmed_estimate(monkeypatch):
    taken, eng = _taken(monkeypatch, 1, 1.0)
    assert len(taken) == 1
    t, level, text = taken[0]
    assert level == "warning" and 0.5 < t < 1.0
    assert "against an estimate resting on one unconfirmed fix (40 inliers at 6.98 m, 0.00 s)" in text
    assert "(the gate: innovation " in text
    # the estimate on the wall (4 m at the start, closing on x_d 2.5 m), not on the ghost's 7 m
    assert eng.fixes_rejected == 0 and 3.5 < eng.estimate.x < 4.0


@pytest.mark.parametrize("stretch", [False, True])
def test_two_agreeing_ghosts_the_gate_reacquires_on_the_sonar(monkeypatch, stretch):
    """A confirmed wrong estimate: the gate's own re-acquisition (more than reacquire_frames
    refused fixes agreeing) restarts it before the wall is near (closest 2.38 m)."""
    s = _flown(monkeypatch, 2, stretch)
    assert [m[1] for m in s["mode_changes"]] == ["SEARCHING", "SERVOING"]
    assert s["min_wall_distance_m"] > 2.3


@pytest.mark.parametrize("stretch", [False, True])
def test_two_agreeing_ghosts_the_near_sonar_outranks_a_confirmed_estimate(monkeypatch, stretch):
    """The same with the gate's re-acquisition off: the near rule alone keeps it off."""
    s = _flown(monkeypatch, 2, stretch, gate_reacquires=False)
    modes = s["mode_changes"]
    assert [m[1] for m in modes] == ["SEARCHING", "SERVOING", "LOST WALL", "SERVOING"]
    # LOST WALL names the true cause: the sonar sees a wall the estimate disagrees with
    lost = modes[2][2]
    assert lost.startswith("no accepted fix for 3.0 s: the estimate disagrees with the sonar "
                           "(the last fix, ") and "rejected: innovation " in lost
    assert modes[3][2] == "wall reacquired"
    # closest 1.65 m (without the rule 660 contacts from 6.52 s)
    assert s["min_wall_distance_m"] > 1.4


def test_two_ghosts_alert_names_the_near_sonar(monkeypatch):
    taken, eng = _taken(monkeypatch, 2, 4.0, gate_reacquires=False)
    assert taken
    text = taken[0][2]
    assert "nearer than the estimate's" in text and "near the wall the sonar outranks" in text
    assert eng.mode == "SERVOING"


# -- the rule's words: FixGate's reasons ------------------------------------------------------

def _fix(**kw) -> WallFix:
    base = dict(t=1.0, x=2.0, psi=0.0, inliers=100, inlier_ratio=0.9, rms_m=0.01,
                points=None, inlier_mask=None, method="ransac", accepted=False,
                reason="innovation 50.0 > chi2 9.21", nis=50.0)
    base.update(kw)
    return WallFix(**base)


def test_the_gates_comparison_reasons_are_the_ones_the_rule_reads():
    """FixGate's innovation and jump rejections begin with COMPARISON_REJECTIONS; its
    rejections of a weak fix do not."""
    cfg, gate = DetectorConfig(), FixGate()
    innovation = gate.judge(cfg, 200, 150, 0.75, 2.0, 0.0, (4.0, 0.0), nis=100.0)
    jump = gate.judge(cfg, 200, 150, 0.75, 2.0 + 5 * cfg.max_jump_x_m, 0.0, (2.0, 0.0))
    turned = FixGate().judge(cfg, 200, 150, 0.75, 2.0,
                             math.radians(3 * cfg.max_jump_psi_deg), (2.0, 0.0))
    assert all(r.startswith(COMPARISON_REJECTIONS) for r in (innovation, jump, turned)), \
        (innovation, jump, turned)
    weak = (gate.judge(cfg, 3, 3, 1.0, 2.0, 0.0, (2.0, 0.0)),
            gate.judge(cfg, 200, 3, 0.01, 2.0, 0.0, (2.0, 0.0)),
            gate.judge(cfg, 200, 150, 0.75, 2.0, math.radians(88.0), (2.0, 0.0)))
    assert not any(r.startswith(COMPARISON_REJECTIONS) for r in weak), weak


def test_contradicts_a_strong_fix_rejected_for_disagreeing_only():
    class E:   # (what contradicts reads of the engine: an imaging sonar, no beam)
        detector = WallDetector(DetectorConfig())
        sonar_beams = 0
    strong = STRONG_FIX_FACTOR * DetectorConfig().min_inliers
    assert contradicts(E, _fix(inliers=strong))
    assert contradicts(E, _fix(inliers=strong, reason="jump 1.20 m > 0.50 m"))
    assert not contradicts(E, _fix(inliers=strong - 1))
    assert not contradicts(E, _fix(inliers=strong, accepted=True, reason="ok"))
    assert not contradicts(E, _fix(inliers=strong, reason="too few points (4 < 20)"))
    assert not contradicts(E, _fix(inliers=strong, x=math.nan))
