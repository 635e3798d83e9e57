"""MCAP trial recordings: a real lockstep run and a real `sonarservo core --record` process,
read back with the official `mcap` reader, messages validated against their schemas and
against Foxglove's own message definitions (foxglove-sdk). A killed core's recording and its
recovery: tests/test_recording_recovery.py; a full disk: tests/test_recording_full_disk.py."""
from __future__ import annotations

import json
import re
import zlib
from collections import Counter
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader

from core.recording import schemas as S
from core.recording.reader import json_default, message_value
from sim.experiments.run import run_scenario
from sim.scenario import load_scenario


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    res = run_scenario(load_scenario("paper-calm"), 1, 10.0, record=str(path), keep_series=False)
    return path, res["summary"]


def _official(path: Path):
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        msgs = [(ch.topic, sch, msg, message_value(sch.name, ch.message_encoding, msg.data))
                for sch, ch, msg in reader.iter_messages(log_time_order=False)]
    return summary, msgs


def test_recording_keeps_every_input_output_and_the_configuration(recorded):
    path, summary = recorded
    summ, msgs = _official(path)
    topics = Counter(t for t, *_ in msgs)
    assert topics["/sonarservo/tick"] == topics["/sonarservo/in/poll"] == 500
    assert topics["/sonarservo/sonar/image"] == topics["/sonarservo/in/sonar"] == topics["/sonarservo/fix"] == 20
    ticks = [d for t, _, _, d in msgs if t == "/sonarservo/tick"]
    for dev in ("gyro", "dvl", "depth", "attitude"):   # every sample the engine counted is in the file
        assert topics[f"/sonarservo/in/{dev}"] == sum(d["samples"][dev] for d in ticks) > 0
    (cfg,) = [d for t, _, _, d in msgs if t == "/sonarservo/config"]
    assert cfg["reason"] == "start" and cfg["source"]["scenario"] == "paper-calm"
    assert "[setpoint]" in cfg["source"]["text"] and cfg["source"]["seed"] == 1
    assert cfg["engine"]["detector"]["threshold"] == cfg["params"]["detector"]["threshold"]
    assert set(cfg["version"]) == {"sonarservo", "python", "numpy"}
    (arm,) = [d for t, _, _, d in msgs if t == "/sonarservo/journal/command"]
    assert arm["command"] == {"op": "arm"} and arm["ack"]["ok"] is True
    k = next(i for i, (t, *_) in enumerate(msgs) if t == "/sonarservo/sonar/image")
    img, axes = msgs[k][3], msgs[k + 1][3]   # the raw image, then its frame's axes
    assert msgs[k + 1][0] == "/sonarservo/in/sonar" and img["encoding"] == "mono8"
    pixels = img["data"]   # (sensor_msgs/msg/Image: the pixels as they are)
    assert type(pixels) is bytes
    assert (img["height"], img["width"], img["step"]) == (axes["n_bins"], axes["n_beams"], axes["n_beams"])
    assert len(pixels) == axes["n_bins"] * axes["n_beams"] and zlib.crc32(pixels) == axes["image_crc32"]
    assert summ.statistics.message_count == len(msgs)


def test_every_message_validates_against_its_schema_and_foxglove_definitions(recorded):
    import foxglove.messages as fm
    path, _ = recorded
    summ, msgs = _official(path)
    # a CDR channel's records (ros2msg schema) against the JSON schema they stand for
    as_json = {S.TICK_CDR.title: S.TICK_SCHEMA, S.POLL_CDR.title: S.POLL_SCHEMA,
               S.IMAGE_CDR.title: S.IMAGE_SCHEMA, S.FIX_CDR.title: S.FIX_SCHEMA,
               **{c.title: S.SAMPLE_SCHEMAS[n] for n, c in S.SAMPLE_CDR.items()}}
    json_of = {sid: as_json[s.name] if s.encoding == "ros2msg" else json.loads(s.data)
               for sid, s in summ.schemas.items()}
    assert sum(s.encoding == "ros2msg" for s in summ.schemas.values()) == 8
    validators = {sid: jsonschema.Draft202012Validator(js) for sid, js in json_of.items()}
    for js in json_of.values():
        jsonschema.Draft202012Validator.check_schema(js)
    for topic, sch, _, d in msgs:   # (a CDR image's pixels as its JSON's base64)
        validators[sch.id].validate(json.loads(json.dumps(d, default=json_default)))
    names = {sch.name for _, sch, _, _ in msgs}
    assert {"sensor_msgs/msg/Image", "foxglove.Log", "foxglove.SceneUpdate", "foxglove.FrameTransform"} <= names
    # Foxglove's own definitions: the SDK's field list is our schema's, and the messages build its objects
    for name, schema in (("RawImage", S.IMAGE_SCHEMA), ("Log", S.LOG_SCHEMA)):
        sdk_fields = re.findall(r":param (\w+):", getattr(fm, name).__doc__)
        assert sorted(schema["properties"]) == sorted(sdk_fields)
    for topic, sch, _, d in msgs:
        if sch.name == "sensor_msgs/msg/Image":   # the record it reads into is a RawImage's
            fm.RawImage(**{**d, "timestamp": fm.Timestamp(**d["timestamp"])})
        elif sch.name == "foxglove.Log":
            levels = {lv.value: lv for lv in (fm.LogLevel.Unknown, fm.LogLevel.Debug, fm.LogLevel.Info,
                                              fm.LogLevel.Warning, fm.LogLevel.Error, fm.LogLevel.Fatal)}
            fm.Log(**{**d, "timestamp": fm.Timestamp(**d["timestamp"]), "level": levels[d["level"]]})


def test_record_frames_3_keeps_every_third_sonar_frame_and_all_else(recorded, tmp_path):
    """`sonarservo run --record-frames 3`: the 1st, 4th, 7th... of the 20 frames the full
    recording of the same run holds, each poll saying how many it skipped; the detector still
    saw all 20 (every fix is recorded)."""
    from sonarservo.cli import main
    full_path, _ = recorded
    _, full = _official(full_path)
    path = tmp_path / "thinned.mcap"
    assert main(["run", "paper-calm", "--seed", "1", "--duration", "10", "--record", str(path),
                 "--record-frames", "3"]) == 0
    _, msgs = _official(path)
    stamps = lambda ms, topic: [d["t"] for t, _, _, d in ms if t == topic]  # noqa: E731
    every = stamps(full, "/sonarservo/in/sonar")
    assert len(every) == 20
    assert stamps(msgs, "/sonarservo/in/sonar") == every[::3]          # 7 frames
    def images(ms):  # each image's log time from its recording's start (the wall clock there)
        (clock,) = [d["clock"] for t, _, _, d in ms if t == "/sonarservo/config"]
        return [m.log_time - clock["wall_ns"] for t, _, m, _ in ms if t == "/sonarservo/sonar/image"]
    assert images(msgs) == images(full)[::3]
    assert sum(d["frames_skipped"] for t, _, _, d in msgs if t == "/sonarservo/in/poll") == 13
    assert stamps(msgs, "/sonarservo/fix") == stamps(full, "/sonarservo/fix")
    assert stamps(msgs, "/sonarservo/tick") == stamps(full, "/sonarservo/tick")


def test_record_frames_0_keeps_no_frame(tmp_path):
    from sonarservo.cli import main
    path = tmp_path / "none.mcap"
    assert main(["run", "paper-calm", "--seed", "1", "--duration", "3", "--record", str(path),
                 "--record-frames", "0"]) == 0
    topics = Counter(t for t, *_ in _official(path)[1])
    assert topics["/sonarservo/in/sonar"] == topics["/sonarservo/sonar/image"] == 0
    assert topics["/sonarservo/fix"] == 6 and topics["/sonarservo/tick"] == 150


@pytest.mark.parametrize("argv, error", [
    (["run", "paper-calm", "--record", "X.mcap", "--record-frames", "-1"], "--record-frames: -1 is out of bounds [0, inf]"),
    (["run", "paper-calm", "--record", "X.mcap", "--record-frames", "two"], "--record-frames: 'two' is not a whole number"),
    (["run", "paper-calm", "--record-frames", "2"], "--record-frames: needs a recording (--record PATH.mcap)"),
    (["run", "paper-calm", "--record", "X.jsonl", "--record-frames", "2"],
     "--record X.jsonl: recordings are MCAP: --record X.mcap; for JSON lines: sonarservo export X.mcap --jsonl X.jsonl"),
    (["console", "--record-frames", "-3"], "--record-frames: -3 is out of bounds [0, inf]"),
])
def test_a_bad_record_frames_is_refused_naming_the_flag(argv, error, tmp_path, monkeypatch, capsys):
    from sonarservo.cli import main
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    assert error in capsys.readouterr().err
    assert not list(tmp_path.iterdir())       # refused before anything was written


def test_a_core_refuses_a_bad_record_frames_before_it_starts(tmp_path):
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-m", "sonarservo", "core", "--record", str(tmp_path / "x.mcap"),
                          "--record-frames", "1.5", "--listen", "tcp://127.0.0.1:1"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "--record-frames: '1.5' is not a whole number" in out.stderr
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.parametrize("name, meant", [
    ("trial.jsonl", "--record {d}/trial.jsonl: recordings are MCAP: --record {d}/trial.mcap; for JSON lines: "
                    "sonarservo export {d}/trial.mcap --jsonl {d}/trial.jsonl"),
    ("trial", "--record {d}/trial: recordings are MCAP: --record {d}/trial.mcap; for JSON lines: "
              "sonarservo export {d}/trial.mcap --jsonl OUT.jsonl"),
])
def test_a_recording_is_mcap_and_another_name_is_refused_with_the_commands_meant(tmp_path, name, meant):
    from core.recording import open_recorder
    with pytest.raises(ValueError) as exc:
        open_recorder(tmp_path / name, frame_every=1)
    assert str(exc.value) == meant.format(d=tmp_path)
    with pytest.raises(ValueError, match=r"^--record -: recordings are MCAP files, not a stream: "
                                         r"--record trial.mcap; for JSON lines on stdout: "
                                         r"sonarservo export trial.mcap --jsonl -$"):
        open_recorder("-")
    assert list(tmp_path.iterdir()) == []              # nothing written, no marker
    rec = open_recorder(tmp_path / "trial.MCAP", lossless=True)
    rec.close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["trial.MCAP"]
