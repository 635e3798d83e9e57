"""The high-rate channels (the tick, the poll, the DVL, gyro, attitude and depth samples) are
ROS 2 CDR with ros2msg schemas: an independent reader (mcap-ros2-support) decodes them into the
values the project's reader gives, a JSON recording of the same run reads into the same
records, a damaged CDR message is named and skipped, and a CDR recording replays exactly."""
from __future__ import annotations

import base64
import json
import math
import struct

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from core.clock import run_lockstep
from core.engine import Engine
from core.recording import cdr, open_recorder
from core.recording import schemas as S
from core.recording.process import ProcessRecorder
from core.recording.reader import read_recording
from core.recording.writer import McapRecorder
from sim.scenario import build, load_scenario

mcap_ros2 = pytest.importorskip("mcap_ros2.decoder")

#: what depends on the wall clock or names the file, not on the run
_WALL = ("timestamp", "wall_ns", "compute_ms", "line", "file")


def _record(rec, seconds: float = 3.0) -> None:
    """paper-waves seed 2 (waves and a current), armed, a set command at the end."""
    scen = load_scenario("paper-waves")
    sim, link, cfg = build(scen, 2)
    eng = Engine(rec.tap(link), cfg, recorder=rec)
    rec.attach(eng, {"scenario": "paper-waves", "seed": 2})
    eng.command({"op": "arm"})
    run_lockstep(eng, link, seconds)
    eng.command({"op": "set", "values": {"x_d": 1.4}})
    run_lockstep(eng, link, 0.5)
    rec.close()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """The same 3.5 s run recorded by the lockstep run's process recorder (CDR, from its ring)
    and by the writer thread writing every message as JSON (format 1, as recordings before)."""
    d = tmp_path_factory.mktemp("cdr")
    proc = open_recorder(d / "cdr.mcap", lossless=True)
    assert isinstance(proc, ProcessRecorder)
    _record(proc)
    js = McapRecorder(d / "json.mcap", lossless=True)
    js.png_images, js.cdr_messages = False, False
    _record(js)
    return d / "cdr.mcap", d / "json.mcap"


def _strip(x):
    if isinstance(x, bytes):   # a CDR image's pixels: its JSON's base64
        return base64.b64encode(x).decode()
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items() if k not in _WALL}
    if isinstance(x, list):
        return [_strip(v) for v in x]
    return x


def _channels(path) -> dict:
    with open(path, "rb") as fh:
        s = make_reader(fh).get_summary()
    return {c.topic: (c.message_encoding, s.schemas[c.schema_id].name, s.schemas[c.schema_id].encoding)
            for c in s.channels.values()}


CDR_TOPICS = {S.TICK_TOPIC: "sonarservo_msgs/msg/Tick", S.POLL_TOPIC: "sonarservo_msgs/msg/Poll",
              f"{S.INPUT}/dvl": "sonarservo_msgs/msg/DvlSample", f"{S.INPUT}/gyro": "sonarservo_msgs/msg/GyroSample",
              f"{S.INPUT}/attitude": "sonarservo_msgs/msg/AttitudeSample",
              f"{S.INPUT}/depth": "sonarservo_msgs/msg/DepthSample",
              S.FIX_TOPIC: "sonarservo_msgs/msg/Fix", S.IMAGE_TOPIC: "sensor_msgs/msg/Image"}


def test_the_high_rate_channels_are_cdr_with_ros2msg_schemas_and_the_rest_json(recorded):
    path, json_path = recorded
    ch = _channels(path)
    for topic, name in CDR_TOPICS.items():
        assert ch[topic] == ("cdr", name, "ros2msg"), topic
    rest = {t: c for t, c in ch.items() if t not in CDR_TOPICS}
    assert S.CONFIG_TOPIC in rest and S.SONAR_TOPIC in rest and S.SCENE_TOPIC in rest
    assert all(c[0] == "json" and c[2] == "jsonschema" for c in rest.values()), rest
    assert all(c[0] == "json" for c in _channels(json_path).values())
    meta = read_recording(path).metadata["recording"]
    assert meta["format"] == "3" and set(meta["cdr"].split()) == set(CDR_TOPICS)
    assert read_recording(json_path).metadata["recording"]["format"] == "1"


def _ros_value(v):
    """A mcap-ros2-support message as plain values (its classes' slots), NaN as None."""
    if hasattr(v, "__slots__"):
        return {k: _ros_value(getattr(v, k)) for k in v.__slots__}
    if isinstance(v, list):
        return [_ros_value(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _as_record(topic: str, m: dict) -> dict:
    """The JSON record a CDR message stands for, from the independent reader's fields: a
    tick's estimate None where has_estimate is false, its errors from their names and values."""
    if topic == S.IMAGE_TOPIC:   # sensor_msgs/msg/Image: the RawImage's fields
        return {"timestamp": {"sec": m["header"]["stamp"]["sec"], "nsec": m["header"]["stamp"]["nanosec"]},
                "frame_id": m["header"]["frame_id"], "width": m["width"], "height": m["height"],
                "encoding": m["encoding"], "step": m["step"], "data": m["data"]}
    if topic == S.FIX_TOPIC:     # the points a flat array, the other fields JSON in ``more``
        more = json.loads(m.pop("more"))
        pts = m.pop("points")
        return {**m, **more, "points": [list(p) for p in zip(pts[::2], pts[1::2])]}
    if topic != S.TICK_TOPIC:
        return m
    est = m["estimate"] if m["has_estimate"] else None
    return {"t": m["t"], "mode": m["mode"], "samples": m["samples"], "estimate": est, "tau": m["tau"],
            "errors": dict(zip(m["error_names"], m["error_values"]))}


def test_mcap_ros2_support_decodes_every_cdr_message_into_the_readers_values(recorded):
    """Every message of the six CDR channels of a recorded run, decoded by mcap-ros2-support
    (its ros2msg parser and CDR reader, from the file's own schemas) equals the project's
    reader's record of it, field for field (NaN there is null here)."""
    path, _ = recorded
    ours = [m for m in read_recording(path).messages if m.topic in CDR_TOPICS]
    with open(path, "rb") as fh:
        theirs = [(ch.topic, msg.sequence, _as_record(ch.topic, _ros_value(dec)))
                  for _, ch, msg, dec in make_reader(fh, decoder_factories=[mcap_ros2.DecoderFactory()])
                  .iter_decoded_messages(topics=list(CDR_TOPICS))]
    assert len(theirs) == len(ours) > 700
    assert {t for t, _, _ in theirs} == set(CDR_TOPICS)
    assert sum(t == S.FIX_TOPIC for t, _, _ in theirs) >= 5 and sum(t == S.IMAGE_TOPIC for t, _, _ in theirs) >= 5
    by_seq = {m.sequence: m for m in ours}
    for topic, seq, rec in theirs:   # (theirs in log time order, ours in the file's)
        assert by_seq[seq].topic == topic
        assert rec == by_seq[seq].data, (topic, seq)
    ticks = [m.data for m in ours if m.topic == S.TICK_TOPIC]
    assert ticks[0]["estimate"] is None or ticks[-1]["estimate"]["valid"]
    assert any(d["errors"] for d in ticks) and {d["mode"] for d in ticks} >= {"SERVOING"}


def test_a_json_recording_and_a_cdr_recording_of_the_same_run_read_into_the_same_records(recorded):
    """The ring's CDR (the lockstep child's one pack a row) and the writer thread's JSON (the
    encoders of recordings before) of the same run: the reader gives the same messages on the
    same topics in the same order, every record key for key, but for the wall clock; so does
    export's JSON-lines dump of each."""
    path, json_path = recorded
    a, b = read_recording(path), read_recording(json_path)
    assert not a.damage and not b.damage and a.finished and b.finished
    msgs_a = [(m.topic, _strip(m.data)) for m in a.messages
              if not m.topic.endswith("/recorder") and m.topic != S.RETURNS_TOPIC]
    msgs_b = [(m.topic, _strip(m.data)) for m in b.messages if not m.topic.endswith("/recorder")]
    assert len(msgs_a) == len(msgs_b) > 800
    # format 3's scene is the line and label, its returns a point cloud: format 1's spheres
    # are those returns, float32
    clouds = [m.data for m in a.messages if m.topic == S.RETURNS_TOPIC]
    scenes = [d for t, d in msgs_b if t == S.SCENE_TOPIC]
    assert len(clouds) == len(scenes) >= 5
    for cloud, scene in zip(clouds, scenes):
        spheres = scene["entities"][0].pop("spheres")
        xyzi = np.frombuffer(base64.b64decode(cloud["data"]), "<f4").reshape(-1, 4)
        want = np.array([[p["pose"]["position"]["x"], p["pose"]["position"]["y"], 0.0, p["color"]["g"] > 0.6]
                         for p in spheres], dtype="<f4").reshape(-1, 4)
        assert np.array_equal(xyzi, want) and cloud["point_stride"] == 16
    for t, d in msgs_a:
        if t == S.SCENE_TOPIC:
            assert d["entities"][0].pop("spheres") == []
    assert msgs_a == msgs_b
    # key order too (what export's JSON lines and the samples' positional build rely on)
    assert [list(d) for _, d in msgs_a] == [list(d) for _, d in msgs_b]


def _file(tmp_path, messages) -> str:
    """An MCAP file written by the mcap package: ``messages`` (topic, schema, encoding, data)."""
    path = tmp_path / "x.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        ids: dict = {}
        for i, (topic, schema, data) in enumerate(messages):
            if topic not in ids:
                name, enc, sdata, menc = S.schema_record(schema) if not isinstance(schema, tuple) else schema
                sid = w.register_schema(name=name, encoding=enc, data=sdata)
                ids[topic] = w.register_channel(topic=topic, message_encoding=menc, schema_id=sid)
            w.add_message(ids[topic], log_time=i, data=data, publish_time=i, sequence=i)
        w.finish()
    return str(path)


def _tick(t: float, n_err: int = 2) -> bytes:
    from core.recording.base import estimate_record, tick_record
    est = estimate_record(1.5, 0.1, 2.0, 0.0, 0.2, 0.0, 0.0, 0.01, 0.0, 0.0, 0.5, 1e-3, 1e-4, True)
    errors = dict(list({"e_x": 0.1, "e_psi_deg": -2.0, "e_z": 0.0}.items())[:n_err])
    return cdr.tick_cdr(t, tick_record("SERVOING", (1, 2, 1, 1, 0), est, [1.0, 0.0, -2.0, 0.5], errors))


def test_a_damaged_cdr_message_is_named_with_its_channel_and_skipped_and_the_rest_is_read(tmp_path):
    """A tick cut short, one whose errors' count holds a NaN's bytes, a poll on a channel whose
    schema this software does not know: each named (channel, log time, schema, what is wrong)
    and skipped; the good messages around them read as they are."""
    good = _tick(1.0)
    cut = good[:100]
    nan_count = bytearray(good)
    at = 4 + cdr._TICK_AT - 4   # the errors' count (uint32) before their float64s
    assert struct.unpack_from("<I", good, at)[0] == 2
    nan_count[at:at + 4] = struct.pack("<d", math.nan)[4:]   # the high half of a NaN
    wrong = ("sonarservo_msgs/msg/Pol", "ros2msg", S.POLL_CDR.text.encode(), "cdr")
    path = _file(tmp_path, [(S.TICK_TOPIC, S.TICK_CDR, good), (S.TICK_TOPIC, S.TICK_CDR, cut),
                            (S.TICK_TOPIC, S.TICK_CDR, bytes(nan_count)),
                            (S.POLL_TOPIC, wrong, cdr.poll_cdr(1.0, True, 0, 0, 0)),
                            (S.TICK_TOPIC, S.TICK_CDR, _tick(1.02))])
    rec = read_recording(path)
    assert [m.data["t"] for m in rec.messages] == [1.0, 1.02]
    assert rec.messages[0].data["errors"] == {"e_x": 0.1, "e_psi_deg": -2.0}
    assert len(rec.damage) == 3, rec.damage
    d_cut, d_nan, d_schema = rec.damage
    assert "a /sonarservo/tick message (log time 1 ns)" in d_cut and "sonarservo_msgs/msg/Tick" in d_cut
    assert "run past the message's 100 bytes" in d_cut or "cut short" in d_cut
    n_nan = struct.unpack("<I", struct.pack("<d", math.nan)[4:])[0]   # 2146959360
    assert "log time 2 ns" in d_nan and f"error_values: {n_nan} of them run past" in d_nan
    assert "/sonarservo/in/poll" in d_schema and "no decoder for the schema 'sonarservo_msgs/msg/Pol'" in d_schema


@pytest.mark.parametrize("n", [0, 1, 4])
def test_a_tick_record_reads_back_from_its_cdr_key_for_key_none_as_nan(n):
    """The tick's CDR and back: the same record, keys in the JSON's order, None (null) kept
    as NaN and read back None, with 0 to 4 errors and without an estimate."""
    from core.recording.base import estimate_record, tick_record
    errors = dict(list({"e_x": 0.1, "e_psi_deg": None, "e_z": -0.25, "e_ydot": 1e-300}.items())[:n])
    for est in (None, estimate_record(1.5, math.nan, 2.0, 0.0, 0.2, 0.0, 0.0, 0.01, 0.0, 0.0, math.inf,
                                      1e-3, 1e-4, False)):
        rec = tick_record("LOST WALL", (0, 1, 0, 0, 1), est, [1.0, -0.0, 2.5e-3, 40.0], errors)
        back = cdr.tick_from_cdr(cdr.tick_cdr(7.25, rec))
        assert back == {"t": 7.25, **rec}
        assert json.dumps(back) == json.dumps({"t": 7.25, **rec})   # the same keys in the same order


def test_a_cdr_recording_replays_exactly(recorded):
    """The replay of the process recorder's CDR recording: every fix, estimate and tau the
    recorded ones."""
    from tools.replay import load_inputs, replay
    path, _ = recorded
    report = replay(load_inputs(path))
    assert report["exact"] is True, {k: report[k] for k in report if "ident" in k or k == "exact"}
    assert report["ticks"] > 150


def _fix_message() -> dict:
    from core.recording import build as X
    rec = {"t": 2.5, "x": 1.75, "psi": -0.05, "inliers": 3, "inlier_ratio": 0.75, "rms_m": 0.01,
           "accepted": True, "reason": "ok", "method": "ransac", "alternatives": {"lsq": [1.7, None]},
           "compute_ms": 1.5, "extent": [-1.0, 2.0], "end_seen": [False, True], "nis": None, "others": [],
           "points": np.array([[1.5, -0.25], [1.75, 0.0], [2.0, 0.5], [1.25, 1e-4]]),
           "points_inlier": np.array([True, True, False, True])}
    return X.fix_message(rec)


def test_a_fix_and_an_image_read_back_from_their_cdr_as_their_json_records():
    """The fix's CDR: the JSON message's record, key for key in its order (a null NaN and back
    None, the points a list of [X, Y]); the image's: the RawImage's fields, its pixels as bytes."""
    from core.jsonable import jsonable
    from core.recording import build as X
    msg = _fix_message()
    back = cdr.fix_from_cdr(cdr.fix_cdr(msg, X.ENCODE))
    want = json.loads(X.ENCODE(jsonable(msg)))
    assert back == want and list(back) == list(want)
    empty = cdr.fix_from_cdr(cdr.fix_cdr({**msg, "points": np.zeros((0, 2)), "points_inlier": np.zeros(0, bool)},
                                         X.ENCODE))
    assert empty["points"] == [] and empty["points_inlier"] == [] and empty["x"] == 1.75
    img = np.arange(12 * 5, dtype=np.uint8).reshape(12, 5)
    d = cdr.image_from_cdr(cdr.image_cdr(img, 1_700_000_000_250_000_000))
    assert d == {"timestamp": {"sec": 1_700_000_000, "nsec": 250_000_000}, "frame_id": "sonar_image",
                 "width": 5, "height": 12, "encoding": "mono8", "step": 5, "data": img.tobytes()}


def test_a_damaged_image_or_fix_message_is_named_with_its_field_and_byte_and_skipped(tmp_path):
    """An image cut short in its pixels, a fix whose points' count runs past its end, one with a
    flag that is not 0 or 1, one whose ``more`` is not JSON: each named (channel, log time,
    schema, the field and byte) and skipped; the good messages read as they are."""
    from core.recording import build as X
    img = cdr.image_cdr(np.full((40, 8), 7, np.uint8), 10**18)
    fix = cdr.fix_cdr(_fix_message(), X.ENCODE)
    n_at = 4 + cdr._FIX_HEAD.size - 4 + 3   # the points' count (after the head, aligned to 4)
    assert struct.unpack_from("<I", fix, n_at)[0] == 8
    past = bytearray(fix)
    past[n_at:n_at + 4] = struct.pack("<I", 4000)
    flag = bytearray(fix)
    k_at = n_at + 4 + 4 + 64       # (the float64s aligned to 8, 8 of them), then the flags' count
    assert struct.unpack_from("<I", fix, k_at)[0] == 4
    flag[k_at + 4 + 2] = 7
    not_json = fix.replace(b'"alternatives"', b'!alternatives"')
    path = _file(tmp_path, [(S.IMAGE_TOPIC, S.IMAGE_CDR, img), (S.IMAGE_TOPIC, S.IMAGE_CDR, img[:200]),
                            (S.FIX_TOPIC, S.FIX_CDR, fix), (S.FIX_TOPIC, S.FIX_CDR, bytes(past)),
                            (S.FIX_TOPIC, S.FIX_CDR, bytes(flag)), (S.FIX_TOPIC, S.FIX_CDR, not_json),
                            (S.FIX_TOPIC, S.FIX_CDR, fix[:-3])])
    rec = read_recording(path)
    assert [(m.topic, m.log_time) for m in rec.messages] == [(S.IMAGE_TOPIC, 0), (S.FIX_TOPIC, 2)]
    assert rec.messages[0].data["data"] == bytes([7]) * 320 and rec.messages[1].data["points_inlier"][2] is False
    assert len(rec.damage) == 5, rec.damage
    cut, past_d, flag_d, json_d, short = rec.damage
    assert "a /sonarservo/sonar/image message (log time 1 ns)" in cut and "sensor_msgs/msg/Image" in cut
    assert "data: 320 bytes at byte 56 run past the message's 200" in cut
    assert "log time 3 ns" in past_d and "points: 4000 float64s at byte" in past_d and "run past" in past_d
    assert "log time 4 ns" in flag_d and f"points_inlier[2] at byte {k_at + 4 + 2} is 7, not a bool" in flag_d
    assert "log time 5 ns" in json_d and "more: its text at byte" in json_d and "is not JSON" in json_d
    assert "log time 6 ns" in short and "sonarservo_msgs/msg/Fix" in short
