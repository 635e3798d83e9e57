"""How a recording encodes its heavy messages: the sonar image as a raw ``foxglove.RawImage``
(an older recording's PNG still read), the fix's scene and the tick from their encoders, the
same bytes as the JSON encoder gives for their dicts."""
from __future__ import annotations

import base64
import json
import math
import random
from pathlib import Path

import cv2
import numpy as np
import pytest

from core import messages as M
from core.jsonable import jsonable
from core.recording import build as X
from core.recording import cdr, codec

DATA = Path(__file__).parent / "data"


def _frame(rows: int = 37, cols: int = 11, seed: int = 0) -> M.SonarFrame:
    img = np.random.default_rng(seed).integers(0, 256, (rows, cols), dtype=np.uint8)
    return M.SonarFrame(t=1.25, image=img, bearings=np.linspace(-1.0, 1.0, cols), range_start=0.3,
                        bin_m=0.02, truth=M.WallTruth(2.5, 0.1), source="sim", sound_speed=1500.0)


def test_a_frame_recorded_as_a_raw_image_reads_back_to_the_same_pixels_rows_as_range_bins():
    fr = _frame()
    img, axes = codec.image_message(fr, 5), codec.frame_to_json(fr)
    assert (img["encoding"], img["height"], img["width"], img["step"]) == ("mono8", 37, 11, 11)
    assert base64.b64decode(img["data"])[11:22] == fr.image[1].tobytes()   # row 1 = range bin 1
    back = codec.frame_from_json(json.loads(json.dumps(axes)), json.loads(json.dumps(img)))
    assert back.image.dtype == np.uint8 and np.array_equal(back.image, fr.image)
    back.image[0, 0] ^= 1   # the frame's own array, as the simulator's is
    assert np.array_equal(back.bearings, fr.bearings) and back.truth == fr.truth


def test_the_image_encoder_gives_the_json_encoders_bytes():
    for rows, cols, seed in ((37, 11, 0), (1, 1, 1), (385, 256, 2)):
        fr = _frame(rows, cols, seed)
        ns = 1_700_000_000_987_654_321
        assert codec.image_message_bytes(fr, ns) == X.ENCODE(codec.image_message(fr, ns)).encode()


def test_a_raw_image_with_one_pixel_changed_fails_its_crc_and_a_wrong_size_is_named():
    fr = _frame()
    img, axes = codec.image_message(fr, 5), codec.frame_to_json(fr)
    raw = bytearray(base64.b64decode(img["data"]))
    raw[200] ^= 0x10
    bad = {**img, "data": base64.b64encode(bytes(raw)).decode()}
    with pytest.raises(ValueError, match=r"^sonar image: its pixels fail their CRC \(damaged data\)$"):
        codec.frame_from_json(axes, bad)
    with pytest.raises(ValueError, match=r"^sonar image is 37 x 11, not the frame's 36 x 11$"):
        codec.frame_from_json({**axes, "n_bins": 36}, img)
    with pytest.raises(ValueError, match=r"^sonar image: 407 bytes for 37 rows of 12 pixels \(step 12\)$"):
        codec.image_data({**img, "width": 12, "step": 12})
    with pytest.raises(ValueError, match=r"^sonar image encoding 'rgb8': expected mono8$"):
        codec.image_data({**img, "encoding": "rgb8"})


@pytest.mark.parametrize("bad", [0, -37, 1e300, math.inf, -math.inf, math.nan])
def test_a_raw_image_whose_size_is_0_negative_1e300_inf_or_nan_is_named_and_not_read(bad):
    """Sizes as a damaged or hostile file's JSON can hold them (Python's reader takes
    Infinity and NaN): each refused in one line naming the size. Negative rows and columns
    whose product is the data's length (-37 x -11 = 407 bytes) were taken as an image."""
    img = codec.image_message(_frame(), 5)
    both = {**img, "height": bad, "width": -11 if bad == -37 else bad, "step": -11 if bad == -37 else bad}
    for msg in ({**img, "height": bad}, both):
        with pytest.raises(ValueError, match=r"^sonar image: "):
            codec.image_data(json.loads(json.dumps(msg)))


def test_a_recording_made_before_the_raw_image_replays_its_png_frames_bit_for_bit():
    """tests/data's recording of 20d7dc1 holds foxglove.CompressedImage PNGs: the replay's
    frames are the PNGs as OpenCV decodes them, and the replay is exact."""
    from core.recording.reader import read_recording
    from tools.replay import load_inputs, replay
    path = DATA / "recording_core_time_log_times.mcap"
    pngs = [m.data for m in read_recording(path).messages if m.topic == "/sonarservo/sonar/image"]
    assert len(pngs) == 2 and all(p["format"] == "png" for p in pngs)
    frames = [s for tk in load_inputs(path).ticks for s in tk.samples if type(s) is M.SonarFrame]
    for p, fr in zip(pngs, frames, strict=True):
        ref = cv2.imdecode(np.frombuffer(base64.b64decode(p["data"]), np.uint8), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(fr.image, ref)
    assert replay(load_inputs(path))["exact"]


def _fix_record(n: int, seed: int, reason: str = "ok") -> dict:
    rnd = random.Random(seed)
    pts = [[rnd.uniform(-8, 8), rnd.choice([rnd.uniform(-8, 8), -0.0, 1e-300, 123456.789])] for _ in range(n)]
    return {"t": 3.5, "kind": "fix", "x": 2.4, "psi": -0.07, "accepted": n % 2 == 0, "reason": reason,
            "method": "ransac", "points": pts, "points_inlier": [rnd.random() < 0.7 for _ in range(n)]}


@pytest.mark.parametrize("n", [0, 1, 2, 200])
def test_the_fix_scene_encoder_gives_the_json_encoders_bytes(n):
    masks = [None, [True] * n, [False] * n, "no mask", [True] * (n + 1)]   # None: the record's own, mixed
    for seed, mask in [(s, m) for s in range(3) for m in masks]:
        rec = _fix_record(n, seed, reason='odd "spheres":[] reason')
        if mask is not None:
            rec["points_inlier"] = mask
        want = X.ENCODE(X.wall_scene(rec, 1_700_000_000_123_456_789)).encode()
        assert X.wall_scene_bytes(rec, 1_700_000_000_123_456_789) == want
        # from the points' text taken once (the recorder's way), the same bytes, the fix's too
        points = X.fix_points(rec)
        assert (points is None) == (n == 0)
        assert X.wall_scene_bytes(rec, 1_700_000_000_123_456_789, points) == want
        assert X.fix_bytes(rec, points) == X.ENCODE(X.fix_message(rec)).encode()


@pytest.mark.parametrize("points", [
    [[1.0, float("nan")], [2.0, 3.0]], [[1.0, 2.0], [3, 4.0]], [[1.0, 2.0, 5.0]], [[1.0, 2.0], [3.0]],
    [(1.0, 2.0)], [[1.0, True]], "no points", None])
def test_a_fix_whose_points_are_not_pairs_of_finite_floats_is_encoded_the_encoders_way(points):
    """Points with a NaN, an int, three or one coordinates, a tuple, a bool, none: no
    points' text (fix_points None) and the fix and its scene encoded as before, the same bytes
    (the scene leaves out what it cannot draw)."""
    rec = _fix_record(2, 0, reason="\x00 the points") | {"points": points}
    assert X.fix_points(rec) is None
    assert _templated(X.fix_bytes, rec, None) == _encoded(X.fix_message(rec))
    assert _templated(X.wall_scene_bytes, rec, 5) == _encoded(X.wall_scene(rec, 5))


def test_a_fix_whose_reason_holds_the_points_mark_is_encoded_the_encoders_way():
    rec = _fix_record(3, 1, reason="\x00 the points")
    points = X.fix_points(rec)
    assert points is not None
    assert X.fix_bytes(rec, points) == X.ENCODE(X.fix_message(rec)).encode()


def test_the_tick_encoder_gives_the_bytes_of_the_record_made_strict_json():
    est = {"x": 2.5, "psi": -0.01, "z": 1.0, "ydot": 0.2, "fix_age_s": None, "valid": True}
    cases = [
        {"mode": "SERVOING", "samples": {"dvl": 1, "gyro": 2}, "estimate": est, "tau": [1.0, -2.5, 0.0, 0.125],
         "errors": {"e_x": 0.1, "e_psi_deg": -1.5}},
        {"mode": "SEARCHING", "samples": {}, "estimate": None, "tau": [0.0] * 4,
         "errors": {"e_x": math.nan, "e_psi_deg": math.inf}},                        # NaN, inf -> null
        {"mode": "SERVOING", "samples": {"dvl": np.int64(3)}, "estimate": est,
         "tau": list(np.array([1.0, 2.0, np.float32(0.1), 4.0])), "errors": {"e_x": np.float64(0.3)}},
    ]
    for rec in cases:
        want = X.ENCODE({"t": 12.34, **jsonable(rec)}).encode()
        assert X.tick_bytes(12.34, rec) == want
    assert json.loads(X.tick_bytes(1.0, cases[1]))["errors"] == {"e_x": None, "e_psi_deg": None}


def test_the_reader_given_topics_decodes_those_alone_in_file_order_and_the_replay_skips_the_scenes():
    from core.recording.reader import read_recording
    from tools.replay import REPLAY_TOPICS
    path = DATA / "recording_core_time_log_times.mcap"
    whole = read_recording(path)
    ticks = read_recording(path, {"/sonarservo/tick", "/sonarservo/fix"})
    assert [m for m in whole.messages if m.topic in ("/sonarservo/tick", "/sonarservo/fix")] == ticks.messages
    assert len(ticks.messages) == 37 and ticks.finished and ticks.metadata == whole.metadata
    assert "/sonarservo/wall_points" in {m.topic for m in whole.messages}
    assert "/sonarservo/wall_points" not in REPLAY_TOPICS and "/sonarservo/in/gyro" in REPLAY_TOPICS


def test_jsonable_of_an_array_is_its_values_as_python_ones_nan_as_null():
    assert jsonable(np.array([[0.5, -1.25], [3.0, 1e-300]])) == [[0.5, -1.25], [3.0, 1e-300]]
    assert jsonable(np.array([1.0, np.nan, np.inf])) == [1.0, None, None]
    out = jsonable(np.array([True, False]))
    assert out == [True, False] and all(type(v) is bool for v in out)
    assert [type(v) for v in jsonable(np.arange(3, dtype=np.int64))] == [int, int, int]
    assert [type(v) for v in jsonable(np.float32([0.1]))] == [float]


def test_a_real_time_recorder_writes_the_image_as_png_checked_by_the_same_crc():
    """The real-time writer's and the live view's image (item_messages(png=True)): a PNG that
    reads back to the frame's pixels; a PNG of other pixels under the same axes fails the CRC."""
    from core.recording import schemas as S
    from core.recording.writer import item_messages, message_bytes
    fr = _frame(40, 16, 3)
    out = list(item_messages(("poll", 1.0, True, [fr], 0, 0), lambda t: int(t * 1e9), png=True))
    (img,) = [m for topic, _, _, m, _ in out if topic == S.IMAGE_TOPIC]
    (axes,) = [json.loads(message_bytes(m)) for topic, _, _, m, _ in out if topic == S.SONAR_TOPIC]
    assert img["format"] == "png" and [s["title"] for topic, s, *_ in out if topic == S.IMAGE_TOPIC] == ["foxglove.CompressedImage"]
    assert np.array_equal(codec.frame_from_json(axes, img).image, fr.image)
    other = M.SonarFrame(t=fr.t, image=fr.image ^ np.uint8(1), bearings=fr.bearings, range_start=0.3, bin_m=0.02)
    with pytest.raises(ValueError, match=r"^sonar image: its pixels fail their CRC \(damaged data\)$"):
        codec.frame_from_json(axes, codec.png_image_message(other, 5))
    raw = list(item_messages(("poll", 1.0, True, [fr], 0, 0), lambda t: int(t * 1e9)))
    assert [s["title"] for topic, s, *_ in raw if topic == S.IMAGE_TOPIC] == ["sensor_msgs/msg/Image"]
    (cdr_img,) = [cdr.image_from_cdr(m) for topic, _, _, m, _ in raw if topic == S.IMAGE_TOPIC]
    assert np.array_equal(codec.frame_from_json(axes, cdr_img).image, fr.image)
    with pytest.raises(ValueError, match=r"^sonar image: its pixels fail their CRC \(damaged data\)$"):
        codec.frame_from_json(axes, cdr.image_from_cdr(cdr.image_cdr(other.image, 5)))
    old = list(item_messages(("poll", 1.0, True, [fr], 0, 0), lambda t: int(t * 1e9), binary=False))
    assert [s["title"] for topic, s, *_ in old if topic == S.IMAGE_TOPIC] == ["foxglove.RawImage"]


def test_a_sample_written_as_an_older_recorder_wrote_it_reads_back_by_name_with_its_defaults():
    """Samples as this recorder writes them (their fields in order) are built positionally;
    one with a field missing, one more, or its fields in another order reads as before."""
    dvl = M.DvlSample(1.0, 0.3, -0.1, 0.02, True, 3.5)
    d = codec.sample_to_json(dvl)
    assert codec.sample_from_json("DvlSample", d) == dvl
    older = {k: v for k, v in d.items() if k != "altitude"}
    got = codec.sample_from_json("DvlSample", older)
    assert got.u == 0.3 and math.isnan(got.altitude)
    assert codec.sample_from_json("DvlSample", dict(reversed(list(d.items()))) | {"extra": 1}) == dvl
    gyro = codec.sample_from_json("GyroSample", {"t": 2, "r": None, "valid": False})
    assert type(gyro.t) is float and gyro.t == 2.0 and math.isnan(gyro.r) and gyro.valid is False
    with pytest.raises(ValueError):
        codec.sample_from_json("DepthSample", {"t": 1.0, "z": "deep"})


def test_a_frames_bearings_with_an_int_or_a_null_read_as_floats_and_nan():
    fr = _frame(cols=3)
    axes = codec.frame_to_json(fr)
    image = codec.image_message(fr, 1_250_000_000)
    back = codec.frame_from_json(axes, image)
    assert back.bearings.dtype == np.float64 and back.bearings.tobytes() == fr.bearings.tobytes()
    odd = codec.frame_from_json({**axes, "bearings": [-1, None, 1.0]}, image)
    assert odd.bearings.dtype == np.float64 and odd.bearings[0] == -1.0 and math.isnan(odd.bearings[1])
    with pytest.raises(TypeError):
        codec.frame_from_json({**axes, "bearings": [[-1.0], 0.0, 1.0]}, image)


def _encoded(d: dict) -> bytes | str:
    """The recorder's encoder's bytes of a message, or the error it raises (its class)."""
    try:
        return X.ENCODE(d).encode()
    except (ValueError, TypeError) as exc:
        return type(exc).__name__


def _templated(f, *a) -> bytes | str:
    try:
        return f(*a)
    except (ValueError, TypeError) as exc:
        return type(exc).__name__


def test_each_samples_template_gives_the_encoders_bytes_of_its_dict():
    """codec.sample_bytes (a class's template, each value written as the encoder writes it)
    against the encoder of sample_to_json's dict, for every recorded sample class: NaN and
    infinity (null), ints and numpy scalars in float fields, escapes and % in strings, a bool."""
    nan, inf = math.nan, math.inf
    samples = [M.GyroSample(1.5, 0.25, True), M.GyroSample(nan, -inf, False), M.GyroSample(1, 2, True),
               M.GyroSample(np.float64(0.1), np.float32(0.3), True),
               M.DvlSample(0.02, 0.1, -0.2, 1e-20, True, 3.0), M.DvlSample(0.02, 1e300, nan, -0.0, False, inf),
               M.AttitudeSample(1.0, 0.1, 0.2, 1 / 3), M.DepthSample(2.0, 1.25),
               M.AutopilotState(1.0, True, 'GUIDED \u00e9"\\%s'), M.AutopilotText(1.0, "info", "x\n\ty%d\u2028"),
               M.DeviceRefusal(1.0, "dvl", "u 9 m/s > 3 (100 %)")]
    for s in samples:
        want = X.ENCODE(codec.sample_to_json(s)).encode()
        assert codec.sample_bytes(s) == want, s
    assert codec.sample_bytes(M.GyroSample(1.0, 0.5, True)) == b'{"t":1.0,"r":0.5,"valid":true}'


def test_the_polls_and_the_frames_axes_bytes_are_the_encoders_of_their_dicts():
    """build.poll_bytes and codec.frame_bytes (its bearings' text kept from frame to frame)
    against the encoder of the dicts they stand for; a NaN the encoder refuses is refused."""
    for t, armed, n, dropped, skipped in [(1.0, True, 3, 0, 1), (0.1 + 0.2, False, 0, 2, 0), (math.nan, True, 1, 0, 0)]:
        want = _encoded({"t": t, "armed": armed, "n": n, "frames_dropped": dropped, "frames_skipped": skipped})
        assert _templated(X.poll_bytes, t, armed, n, dropped, skipped) == want
    fr = _frame(20, 9, 1)
    odd = M.SonarFrame(t=math.nan, image=fr.image, bearings=np.array([0.1, math.nan, -0.3, 1e-7, 2, 3, 4, 5, 6.5]),
                       range_start=0.0, bin_m=0.05, truth=None, source='a "sim"', sound_speed=math.inf)
    for f in (fr, odd, fr, _frame(20, 9, 2)):   # the same bearings again: from the kept text
        assert codec.frame_bytes(f) == X.ENCODE(codec.frame_to_json(f)).encode()
