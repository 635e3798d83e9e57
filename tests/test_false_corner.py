"""A false corner never steers the vehicle into a wall (image campaign run 105, session 15).

Run 105 (paper-waves, one wall, a 0.077 m/s current): one sonar frame's false second line (20
inliers, the detector's floor) passed every corner test; the engine turned onto that phantom
wall at once, re-referenced its estimate to it, refused every later fix of the real wall at the
innovation gate and, in FAILSAFE, guarded only the phantom while the current set it onto the
real wall. These flights are at fix fidelity (:mod:`sim.sonar.fixlevel`) on one straight wall
in a current, with false corners injected into the detections the link delivers (:class:`Spiked`),
scored on the simulator's true state (hull contacts, the sonar head's closest approach):

- a corner is confirmed over fixes (``EngineConfig.corner_seen_s``) and sighted only by a line
  above the detector's floor (``corner_min_inliers``): one frame never turns;
- a turn spends the corner's findings (the wall across the way that was the corner);
- the run's second-line count reads the frame's fix as judged, before a turn rewrites it.
"""
from __future__ import annotations

import dataclasses
import math

import pytest

from core.clock import run_lockstep
from core.engine import Engine
from core.fossen import wrap
from core.messages import DetectedLine, SonarDetection
from sim.scenario import PAPER_CALM, build, parse_scenario
from sim.truth import sonar_xy

#: paper-calm (x_d 2.5 m, 0.025 m/s along the wall) in a current setting it onto the wall
IN_CURRENT = PAPER_CALM.replace("duration_s = 120.0", "duration_s = 90.0") + """
[current]
speed_mps = 0.08
direction_deg = 0.0
"""
#: run 105's false line: 113 deg to the wall, its corner at the visible end, 0.47 m gap
FALSE_ANGLE_DEG, FALSE_GAP_M = 113.0, 0.47


def false_corner(det: SonarDetection, x: float = 1.05, inliers: int = 40) -> DetectedLine:
    """A second line closing an inner corner ahead (+s, the direction of travel) at the
    detection's visible end: it passes every geometric test of the engine's perception."""
    a = math.radians(FALSE_ANGLE_DEG)
    hi = float(det.extent[1])
    return DetectedLine(x=x, psi=wrap(det.psi - a), inliers=inliers, angle=a,
                        corner=(float(det.x), hi), corner_s=hi, corner_gap_m=FALSE_GAP_M)


class Spiked:
    """The simulated link with a false corner added to the detections captured at the times
    ``at`` (s, each matched within 0.05 s); every other attribute is the link's."""

    def __init__(self, link, at: tuple[float, ...], **line) -> None:
        self.__dict__.update(_link=link, _at=at, _line=line, spiked=[])

    def __getattr__(self, name):
        return getattr(self._link, name)

    def poll(self):
        out = self._link.poll()
        for i, s in enumerate(out):
            if type(s) is SonarDetection and any(abs(s.t - a) < 0.05 for a in self._at) \
                    and math.isfinite(s.x):
                out[i] = dataclasses.replace(s, others=(false_corner(s, **self._line),))
                self.spiked.append(s.t)
        return out


def fly(at: tuple[float, ...], modes: str = "", duration_s: float = 90.0, **line) -> dict:
    """The flight with false corners at ``at``: its modes, contacts and closest approach."""
    text = IN_CURRENT + (f"\n[modes]\n{modes}\n" if modes else "")
    sc = parse_scenario(text, "false-corner", "test")
    simulator, link, cfg = build(sc, 1, "fix")
    spiked = Spiked(link, at, **line)
    eng = Engine(spiked, cfg)
    assert eng.command({"op": "arm"})["ok"]
    closest, modes_seen, frames = [math.inf], [], []

    def on_tick(e):
        closest[0] = min(closest[0], simulator.world.clearance(sonar_xy(simulator.eta)))
        if not modes_seen or modes_seen[-1][1] != e.mode:
            modes_seen.append((round(e.t, 2), e.mode, e.mode_reason))
        if e.frame_fix is not None and (not frames or frames[-1][0] is not e.frame_fix):
            frames.append((e.frame_fix, e.last_fix, e._candidate))

    run_lockstep(eng, spiked, duration_s, on_tick)
    return {"modes": modes_seen, "contacts": len(simulator.contacts), "closest_m": closest[0],
            "spiked": spiked.spiked, "frames": frames, "engine": eng}


def test_one_frames_false_corner_in_a_current_turns_nothing():
    """Run 105's case: one frame with a false corner (strong enough to sight one) while a
    current sets the vehicle onto the wall: no CORNER (the unconfirmed line is a wall across
    the way: WALL END holds on the wall until the fixes are clear again), the wall followed,
    no contact."""
    r = fly((30.0,))
    assert r["spiked"] == [pytest.approx(30.0, abs=0.05)]
    assert [m for _, m, _ in r["modes"]] == ["SEARCHING", "SERVOING", "WALL END", "SERVOING"], \
        r["modes"]
    assert r["modes"][2][2] == "wall across the way 1.05 m ahead: holding"
    assert r["engine"].corners_turned == 0
    assert r["contacts"] == 0 and r["closest_m"] > 2.0, r["closest_m"]


def test_the_same_frame_turns_without_the_confirmation():
    """The flight above with ``corner_seen_s`` 0 (the code before run 105's mend): the one
    frame turns onto the phantom at once: what the confirmation stops."""
    r = fly((30.0,), modes="corner_seen_s = 0.0", duration_s=32.0)
    assert "CORNER" in [m for _, m, _ in r["modes"]], r["modes"]


def test_a_false_line_at_the_detectors_floor_sights_no_corner():
    """Run 105's false line had 20 inliers, the detector's ``min_inliers``: below
    ``corner_min_inliers`` (25) it sights no corner even unconfirmed (``corner_seen_s`` 0)
    and in three frames in a row: no CORNER, no contact."""
    r = fly((30.0, 30.5, 31.0), modes="corner_seen_s = 0.0", duration_s=45.0, inliers=20)
    assert len(r["spiked"]) == 3
    assert "CORNER" not in [m for _, m, _ in r["modes"]], r["modes"]
    assert r["contacts"] == 0 and r["closest_m"] > 2.0


def test_a_turn_spends_the_corners_findings_and_the_frame_keeps_its_lines():
    """A false corner forced (three agreeing frames, confirmed): at the turn the wall across
    the way that was the corner is forgotten (``_turn_onto`` clears ``_candidate``), the
    fix the estimate takes is re-referenced (no further lines) and the frame's fix as judged
    (``frame_fix``, what a run counts second lines on) keeps its line."""
    r = fly((30.0, 30.5, 31.0), duration_s=31.5)
    assert [m for _, m, _ in r["modes"]][2:4] == ["WALL END", "CORNER"], r["modes"]
    turned = [(f, last, cand) for f, last, cand in r["frames"] if last is not f]
    assert len(turned) == 1, r["modes"]
    f, last, cand = turned[0]
    assert f.t == pytest.approx(31.0, abs=0.05) and len(f.others) == 1
    assert last.others == () and last.x == pytest.approx(1.05) and cand is None
    assert r["engine"]._corner_run is None and r["engine"]._corner is None


def test_a_runs_second_line_count_reads_the_turning_frame():
    """A run's ``second_lines`` counts every frame's further lines, the frame that turned a
    corner too (its ``last_fix`` has none: before the mend the count missed them): the first
    tank-circuit corner at fix fidelity, the count against every frame's own."""
    from sim.experiments.run import run_scenario
    from sim.scenario import load_scenario
    seen, orig = [], Engine._take_fix

    def take(self, fix, fr, apply=True):
        seen.append(len(fix.others))
        return orig(self, fix, fr, apply)

    Engine._take_fix = take
    try:
        s = run_scenario(load_scenario("tank-circuit"), 1, duration=150.0, keep_series=False,
                         fidelity="fix")["summary"]
    finally:
        Engine._take_fix = orig
    assert s["corners_turned"] == 1
    assert s["second_lines"] == sum(seen) and s["false_second_lines"] == 0


def test_a_false_corner_forced_is_reverted_by_the_real_walls_fixes():
    """Three agreeing frames confirm a false corner (1.05 m, 113 deg) and the engine turns
    onto it, in the current setting it onto the real wall. The real wall's fixes, refused by
    the innovation gate against the phantom (NIS in the thousands), agree with each other:
    after ``reacquire_frames`` + 1 of them the detector takes the wall again, at the angle
    of the wall turned from, and the engine reverts with a reason the operator can read;
    it follows the real wall to the end, no contact, the closest approach well off it.
    (Until session 17 the estimate dead-reckoned onto the phantom put it in TOO NEAR 0.24 s
    after the turn, 1.04 m with 2 sigma 0.04 m, and the revert was that mode's warning; since
    WALL END's hold works against the along-wall error before the turn, the estimate stays
    beyond the standoff and the revert is CORNER's own mode change. The real wall's refused
    fixes never make the sonar refuse the DVL: review 17's finding 5.)"""
    r = fly((30.0, 30.5, 31.0), duration_s=90.0)
    modes = [m for _, m, _ in r["modes"]]
    assert "CORNER" in modes, r["modes"]
    back = [(t, m, why) for t, m, why in r["modes"] if why.startswith("corner not confirmed")]
    assert len(back) == 1 and back[0][1] == "SERVOING", r["modes"]
    assert 31.0 < back[0][0] < 34.0                # 4 fixes at 2 Hz after the turn
    assert "4 fixes agree with the previous wall" in back[0][2]
    assert not [a for a in r["engine"].alerts if "contradicts the DVL" in a["text"]]
    assert modes[-1] == "SERVOING" and "LOST WALL" not in modes and "FAILSAFE" not in modes
    assert r["engine"].corners_turned == 0
    assert r["contacts"] == 0 and r["closest_m"] > 1.5, r["closest_m"]


def test_a_false_corner_reverted_in_corner_is_a_mode_change_with_its_reason():
    """The forced false corner 1.6 m away (beyond the standoff: the turn goes on in CORNER
    while the real wall's fixes are refused): the revert is CORNER -> SERVOING with the
    reason, no corner counted, no contact in the current."""
    r = fly((30.0, 30.5, 31.0), duration_s=60.0, x=1.6)
    assert [m for _, m, _ in r["modes"]] == ["SEARCHING", "SERVOING", "CORNER", "SERVOING"], \
        r["modes"]
    t, _, why = r["modes"][-1]
    assert 31.0 < t < 34.0 and why.startswith("corner not confirmed: 4 fixes agree with the "
                                              "previous wall"), r["modes"]
    assert r["engine"].corners_turned == 0 and r["engine"]._pre_turn is None
    assert r["contacts"] == 0 and r["closest_m"] > 2.0, r["closest_m"]


@pytest.mark.slow
def test_image_campaign_run_105_touches_no_wall(data_dir):
    """Run 105 itself at image fidelity (300 s, about 3 s of CPU; 4.4 s for the whole pytest
    process with its imports): its one frame's false second line (149.5 s, 20 inliers) turns
    nothing, no contact, the closest approach that of the straight wall's servoing. On
    e716f5a: CORNER at 149.7 s onto the phantom, FAILSAFE at 182.5 s, 3 contacts from 264 s
    (closest 0.63 m)."""
    from sim.experiments.run import run_scenario
    from sim.scenario import load_scenario
    s = run_scenario(load_scenario(data_dir / "run105.toml"), None, keep_series=False)["summary"]
    modes = [m[1] for m in s["mode_changes"]]
    assert "CORNER" not in modes and "FAILSAFE" not in modes, s["mode_changes"]
    assert s["collisions"] == 0 and s["closest_wall_m"] > 2.0, s["closest_wall_m"]
    assert s["corners_turned"] == 0 and s["false_second_lines"] >= 1
