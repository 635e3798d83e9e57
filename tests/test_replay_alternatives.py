"""A replay runs the detector's alternative fits (display only) only where its fixes need them.

The alternative fits (least squares and the Hough transform beside RANSAC: ``WallFix.
alternatives``, the console's overlay) change nothing a replay compares. While RANSAC drives
the fix the replay does not run them; while another fit drives, RANSAC runs as an alternative
as it did in the recorded engine, so that its draws and a later switch back to it are the
recorded engine's. Also: a detection child that cannot keep up costs the replay one wait, and
a faulted recording made either way (the run in stretches or per tick) replays exactly.
"""
from __future__ import annotations

import pytest

import core.detect.detector as detector_module
from sim.experiments.run import run_scenario
from sim.scenario import load_scenario
from tools.replay import load_inputs, replay

from test_replay_quiet import TIMING


def _same(a: dict, b: dict) -> None:
    assert a["series"] == b["series"]
    assert {k: v for k, v in a.items() if k not in TIMING + ("series",)} == \
        {k: v for k, v in b.items() if k not in TIMING + ("series",)}


@pytest.fixture
def detected(monkeypatch):
    """Each recorded frame's detection (the detector's warm-up frame left out): its capture
    time, the fit that drove it and whether the alternative fits ran."""
    seen = []
    stages = detector_module.WallDetector.frame_stages

    def noted(self, frame, wall=False):
        if frame.source != "warm-up":
            seen.append((frame.t, self.config.fit, self.compare_fits))
        return stages(self, frame, wall)
    monkeypatch.setattr(detector_module.WallDetector, "frame_stages", noted)
    return seen


@pytest.fixture(scope="module")
def calm_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay_alt") / "run.mcap"
    run_scenario(load_scenario("paper-calm"), 2, 8.0, record=str(path), keep_series=False)
    return path


@pytest.fixture(scope="module")
def calm(calm_path):
    return load_inputs(calm_path)


@pytest.fixture(scope="module")
def fit_switched(tmp_path_factory):
    """A recording begun in mid-session (test_engine_state's Session: paper-calm in a current,
    the sonar silent 9.5-13.5 s) during which the operator drives the fix by least squares
    from 4.2 to 6 s and then by RANSAC again, and the sonar goes silent."""
    from test_engine_state import Session
    s = Session(tmp_path_factory.mktemp("fit_switched"))
    s.cmd({"op": "arm"})
    s.run_to(2.0)
    assert s.svc.handle({"op": "record", "path": s.path.name})["ok"]
    # (after the 4.0 s frame: a detector change is tried on the latest frame first, and least
    # squares loses the wall on the 3.5 s one (15 inliers < 20), so a switch at 4.0 s is refused)
    s.run_to(4.2)
    s.cmd({"op": "set", "key": "fit", "value": "lsq"})
    s.run_to(6.0)
    s.cmd({"op": "set", "key": "fit", "value": "ransac"})
    s.run_to(11.0)
    s.svc.close_recording()
    inp = load_inputs(s.path)
    fits = [v for tk in inp.ticks for kind, v in tk.after if kind == "command"]
    assert [c.get("value") for c in fits if c.get("key") == "fit"] == ["lsq", "ransac"]
    return inp


def test_a_replay_while_ransac_drives_runs_no_alternative_fit_and_gives_the_same_report(
        calm, detected):
    fast = replay(calm, jobs=1)
    assert fast["exact"] and fast["fixes"]["replayed"]["total"] == 16
    assert len(detected) == 16 and not any(alt for _, _, alt in detected)
    del detected[:]
    full = replay(calm, jobs=1, alternatives=True)
    assert len(detected) == 16 and all(alt for _, _, alt in detected)   # as recorded
    _same(fast, full)


def test_a_fit_switched_to_least_squares_and_back_midway_replays_exactly_through_a_blackout(
        fit_switched, detected):
    rep = replay(fit_switched, jobs=1)
    assert rep["exact"] and rep["ticks_mode_differs"] == 0
    # the alternatives (RANSAC among them) ran only on the frames detected while least
    # squares drove the fix (those captured 4.5-5.5 s), as the recorded engine ran them; the
    # 4.0 s frame was detected by least squares once more, alone: the switch tried on it
    assert [t for t, fit, alt in detected if alt] == [4.5, 5.0, 5.5]
    assert [t for t, fit, _ in detected if fit == "lsq"] == [4.0, 4.5, 5.0, 5.5]
    fixes = rep["series"]["fixes_replayed"]
    assert len(fixes) >= 12 and all(f["accepted"] for f in fixes)
    # the sonar silent from 9.5 s: no fix after it in the recording, nor in the replay
    assert max(f["t"] for f in fixes) < 9.5 < rep["series"]["replayed"][-1]["t"]
    _same(rep, replay(fit_switched, jobs=1, alternatives=True))


def test_a_second_process_that_cannot_keep_up_costs_the_replay_one_wait_not_one_a_frame(
        calm_path, monkeypatch):
    """The detection child always on the frame the replay asks for, and never done with it in
    time (stopped, as one without a core is): the replay waits for it once, then detects each
    frame itself at once, exactly."""
    import os
    import signal
    import tools.replay_ahead as ra
    inp = load_inputs(calm_path, jobs=2)
    waits = []
    select = ra.select.select

    def timed(r, w, x, timeout):
        waits.append(timeout)
        return select(r, w, x, timeout)
    monkeypatch.setattr(ra.select, "select", timed)
    receive = ra.DetectionAhead._receive

    def on_it(self, k):   # the child has sent every frame before k, and works on k
        self._next = k
        return receive(self, k)
    monkeypatch.setattr(ra.DetectionAhead, "_receive", on_it)
    try:
        assert inp.ahead.wait_ready(60.0)
        del waits[:]
        os.kill(inp.ahead._pid, signal.SIGSTOP)
        rep = replay(inp, jobs=2)
        assert rep["exact"] and rep["frames_detected_ahead"] == 0
        assert rep["fixes"]["replayed"]["total"] == 16 and waits == [ra.WAIT_S]
    finally:
        os.kill(inp.ahead._pid, signal.SIGCONT)
        inp.ahead.close()


#: paper-waves with the DVL's bottom lock lost 3-4.5 s and a clutter storm in the sonar 5-6 s
FAULTED = """
[[faults]]
kind = "dvl_lock_loss"
start_s = 3.0
duration_s = 1.5

[[faults]]
kind = "clutter_storm"
start_s = 5.0
duration_s = 1.0
"""


@pytest.mark.parametrize("stretch", [True, False], ids=["run-in-stretches", "run-per-tick"])
def test_a_faulted_recording_made_either_way_replays_exactly_through_the_quiet_tick_or_not(
        tmp_path, stretch):
    from sim.scenario import BUILTINS, parse_scenario
    sc = parse_scenario(BUILTINS["paper-waves"] + FAULTED, "paper-waves-faulted", "test")
    path = tmp_path / "faulted.mcap"
    run_scenario(sc, 1, 6.5, record=str(path), keep_series=False, stretch=stretch)
    inp = load_inputs(path)
    invalid_dvl = [s for tk in inp.ticks for s in tk.samples
                   if type(s).__name__ == "DvlSample" and s.valid is False]
    assert invalid_dvl and all(3.0 <= s.t < 4.6 for s in invalid_dvl)
    quiet, per_tick = replay(inp, jobs=1), replay(inp, jobs=1, quiet=False)
    assert quiet["exact"] and quiet["quiet_ticks"] > 0 and per_tick["quiet_ticks"] == 0
    _same(quiet, per_tick)
