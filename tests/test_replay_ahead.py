"""sonarservo replay with the first half of each frame's detection run ahead in a second
process (tools/replay_ahead.py): the same report, to the bit, as one process."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from core.detect import WallDetector
from core.recording import codec
from tools.replay import load_inputs, replay
from tools.replay_ahead import _frames
from sim.experiments.run import run_scenario
from sim.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]
#: the report's fields that differ between two replays of one recording whatever they do
TIMING = ("replay_wall_s", "x_real_time", "jobs", "frames_detected_ahead")


@pytest.fixture
def patient(monkeypatch):
    """The engine's side waits for every frame from the child (a generous minute each)
    rather than detecting those the child has not sent yet itself: what the child sent is
    then what the test sees, however loaded the machine."""
    monkeypatch.setattr("tools.replay_ahead.WAIT_S", 60.0)
    monkeypatch.setattr("tools.replay_ahead.WAIT_BEHIND_S", 60.0)


def _loaded(path: Path):
    inputs = load_inputs(path, jobs=2)
    assert inputs.ahead.wait_ready(60.0)
    return inputs


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay_ahead") / "run.mcap"
    run_scenario(load_scenario("paper-calm"), 1, 12.0, record=str(path), keep_series=False)
    return path


def _same_reports(a: dict, b: dict) -> None:
    assert a["series"] == b["series"]
    assert {k: v for k, v in a.items() if k not in TIMING + ("series",)} == \
        {k: v for k, v in b.items() if k not in TIMING + ("series",)}


def test_a_replay_with_detection_ahead_reports_what_one_process_does_and_took_every_frame(
        recording, patient):
    one = replay(load_inputs(recording), jobs=1)
    inputs = _loaded(recording)
    try:
        two = replay(inputs)
        again = replay(inputs)            # the child serves a second replay of the same inputs
    finally:
        inputs.ahead.close()
    assert one["exact"] and two["exact"] and again["exact"]
    assert one["jobs"] == 1 and one["frames_detected_ahead"] == 0
    assert len(_frames(inputs)) == 24
    assert two["jobs"] == 2 and two["frames_detected_ahead"] == 24
    assert again["frames_detected_ahead"] == 24
    _same_reports(one, two)
    _same_reports(one, again)


def test_a_replay_not_waiting_for_the_child_is_exact_whichever_frames_it_took(recording):
    """As ``sonarservo replay`` runs it: the frames the child had not sent when the engine
    came to them (it was still reading, or behind) detected here; the report the same."""
    inputs = load_inputs(recording, jobs=2)
    try:
        two = replay(inputs)
    finally:
        inputs.ahead.close()
    assert two["jobs"] == 2 and 0 <= two["frames_detected_ahead"] <= 24
    _same_reports(replay(load_inputs(recording), jobs=1), two)


def test_a_detector_setting_set_before_the_replay_is_the_childs_too(recording, patient):
    one = replay(load_inputs(recording), {"threshold": 200.0}, jobs=1)
    inputs = _loaded(recording)
    try:
        two = replay(inputs, {"threshold": 200.0})
    finally:
        inputs.ahead.close()
    assert not one["exact"] and one["fixes"]["changed"] > 0     # the setting did change the fixes
    assert two["frames_detected_ahead"] == 24
    _same_reports(one, two)


def test_frames_after_a_setting_changed_midway_are_detected_here_with_the_same_fixes(
        recording, patient):
    inputs = _loaded(recording)
    try:
        cfg = codec.config_from_json(inputs.config["engine"])
        here, there = WallDetector(cfg.detector), WallDetector(cfg.detector)
        there.ahead = inputs.ahead
        inputs.ahead.start(there, cfg.mount)
        frames = _frames(inputs)
        taken = []
        for k, fr in enumerate(frames):
            if k == 12:   # as a recorded command would: from here on the child's stages do not fit
                here.update(threshold=150.0)
                there.update(threshold=150.0)
            a, b = here.detect(cfg.mount.correct(fr)), there.detect(cfg.mount.correct(fr))
            taken.append(inputs.ahead.taken)
            assert (a.x, a.psi, a.inliers, a.accepted, a.reason, a.extent, a.end_seen, a.nis) == \
                (b.x, b.psi, b.inliers, b.accepted, b.reason, b.extent, b.end_seen, b.nis)
            assert (a.points.tobytes(), a.inlier_mask.tobytes()) == (b.points.tobytes(), b.inlier_mask.tobytes())
            assert a.alternatives == b.alternatives
            assert here.rng_states() == there.rng_states()
        inputs.ahead.finish()
    finally:
        inputs.ahead.close()
    assert taken[11] == 12           # before the change, every frame the child's
    assert taken[-1] == 12           # after it, none


def test_frames_past_the_hand_over_budget_are_detected_here_with_the_same_report(
        recording, patient, monkeypatch):
    frame_bytes = _frames(load_inputs(recording))[0].image.nbytes
    monkeypatch.setattr("tools.replay_ahead.HAND_OVER_BYTES", 10 * frame_bytes)
    inputs = _loaded(recording)
    try:
        two = replay(inputs)
    finally:
        inputs.ahead.close()
    assert two["frames_detected_ahead"] == 10     # the first ten: the child holds no more
    _same_reports(replay(load_inputs(recording), jobs=1), two)


def test_a_replay_whose_child_is_gone_detects_every_frame_here_exactly(recording):
    inputs = load_inputs(recording, jobs=2)
    os.kill(inputs.ahead._pid, signal.SIGKILL)
    try:
        rep = replay(inputs)
    finally:
        inputs.ahead.close()
    assert rep["exact"] and rep["frames_detected_ahead"] == 0
    _same_reports(replay(load_inputs(recording), jobs=1), rep)


def test_cli_replay_with_one_job_and_with_two_gives_the_same_json(recording):
    out = {}
    for jobs in ("1", "2"):
        p = subprocess.run([sys.executable, "-m", "sonarservo", "replay", str(recording), "--jobs", jobs,
                            "--json", "-"], cwd=REPO, capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stderr
        out[jobs] = json.loads(p.stdout)
    assert out["1"]["jobs"] == 1 and out["2"]["jobs"] == 2 and out["1"]["exact"]
    assert {k: v for k, v in out["1"].items() if k not in TIMING} == \
        {k: v for k, v in out["2"].items() if k not in TIMING}
