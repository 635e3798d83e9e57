"""A recorded sonar frame outside the bounds the engine holds every frame to, skipped by the
replay and named (safety review of session 17, finding 6).

A recording rewritten by another tool's writer (the mcap package, valid chunks and CRCs) with
one frame's ``bin_m`` -0.02 m (no sonar has a negative bin; the engine's detector refuses the
frame, core.limits.check_sonar_frame) replayed as "fixes 239/0, changed 1" with no line saying
why. Now the frame is skipped as a damaged one is, counted (``frames_damaged``) and named with
its channel, time, field, value and bound.
"""
from __future__ import annotations

import json

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from sim.experiments.run import run_scenario
from sim.scenario import load_scenario
from tools.replay import format_report, load_inputs, replay

TOPIC = "/sonarservo/in/sonar"


def _rewrite(src, dst, nth: int, changes: dict, topic: str = TOPIC) -> float:
    """``src`` copied to ``dst`` by the mcap package's writer, the ``nth`` message of
    ``topic`` (a JSON frame or beam) with ``changes``; returns its time."""
    with open(src, "rb") as fh, open(dst, "wb") as out:
        reader = make_reader(fh)
        summary = reader.get_summary()
        w = Writer(out)
        w.start(profile="", library="another tool")
        schemas = {sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        channels = {cid: w.register_channel(c.topic, c.message_encoding, schemas.get(c.schema_id, 0),
                                            dict(c.metadata)) for cid, c in summary.channels.items()}
        n, t = 0, None
        for _schema, ch, m in reader.iter_messages(log_time_order=False):
            data = m.data
            if ch.topic == topic:
                if n == nth:
                    d = json.loads(data)
                    d.update(changes)
                    data, t = json.dumps(d).encode(), d["t"]
                n += 1
            w.add_message(channels[ch.id], m.log_time, data, m.publish_time, m.sequence)
        w.finish()
    assert t is not None
    return t


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp("bounds") / "run.mcap"
    run_scenario(load_scenario("paper-calm"), 1, 6.0, record=str(path), keep_series=False)
    return path


def test_a_recorded_frame_out_of_bounds_is_skipped_and_named(recorded, tmp_path):
    bad = tmp_path / "bin_m.mcap"
    t = _rewrite(recorded, bad, 5, {"bin_m": -0.02})
    inp = load_inputs(bad)
    assert sum(tk.frames_damaged for tk in inp.ticks) == 1
    (line,) = [d for d in inp.damage if "bin_m" in d]
    assert line.startswith(f"{bad}: sonar frame at t={t:.3f} s: {TOPIC}: bin_m: -0.02 is out of bounds "), line
    assert line.endswith(": skipped")
    rep = replay(inp)
    assert rep["frames_damaged"] == 1 and not rep["exact"]
    text = format_report(rep)
    assert "damaged in the recording: 1 sonar frame and 0 other samples skipped" in text
    assert f"  damaged: {line}" in text
    # the same frame taken out of the undamaged recording: the same replay
    ref = load_inputs(recorded)
    assert not ref.damage and replay(ref)["exact"]
    for tk in ref.ticks:
        tk.samples = [s for s in tk.samples if not (type(s).__name__ == "SonarFrame" and s.t == t)]
    assert replay(ref)["series"]["replayed"] == rep["series"]["replayed"]


def test_a_copy_by_another_tool_with_its_frames_in_bounds_replays_exact(recorded, tmp_path):
    copy = tmp_path / "copy.mcap"
    _rewrite(recorded, copy, 5, {})
    inp = load_inputs(copy)
    assert not inp.damage and replay(inp)["exact"]


BEAM_TOPIC = "/sonarservo/in/sonar_beam"


@pytest.fixture(scope="module")
def recorded_beams(tmp_path_factory):
    path = tmp_path_factory.mktemp("beams") / "b2.mcap"
    run_scenario(load_scenario("bluerov2-wall"), 1, 8.0, record=str(path), keep_series=False)
    return path


@pytest.mark.parametrize("changes, field", [({"angle": float("inf")}, "angle: inf"),
                                            ({"angle": 1e300}, "angle: 1e+300"),
                                            ({"t": float("nan")}, "t: nan")])
def test_a_recorded_beam_out_of_bounds_is_skipped_and_named(recorded_beams, tmp_path, changes, field):
    """(Session 18's review, finding 4: an infinite angle stopped the replay with "math
    domain error", a NaN time with a traceback, an angle of 1e300 changed a fix unnamed.)"""
    bad = tmp_path / "beam.mcap"
    _rewrite(recorded_beams, bad, 40, changes, BEAM_TOPIC)
    inp = load_inputs(bad)
    assert sum(tk.samples_damaged for tk in inp.ticks) == 1
    (line,) = [d for d in inp.damage if BEAM_TOPIC in d]
    assert f"{BEAM_TOPIC}: {field}" in line and line.endswith(": skipped"), line
    rep = replay(inp)   # (before: raised)
    assert rep["samples_damaged"] == 1 and not rep["exact"]
    assert f"  damaged: {line}" in format_report(rep)
    assert replay(load_inputs(recorded_beams))["exact"]
