"""The topics of a trial recording and their schemas.

The high-rate messages -- the tick, the poll and the DVL, gyro, attitude and depth samples --
are ROS 2 CDR (``message_encoding`` "cdr") with ``ros2msg`` schemas (:class:`Ros2Schema`:
``TICK_CDR``, ``POLL_CDR``, ``SAMPLE_CDR``; encoded and decoded by :mod:`core.recording.cdr`);
every other message is JSON (``message_encoding`` "json") on a channel with a JSON Schema
(``encoding`` "jsonschema"); recordings before format 2 (``RECORDING_FORMAT``) are JSON
throughout, their tick, poll and samples under the JSON schemas here. Foxglove's own schemas where one fits -- ``foxglove.RawImage``
(mono8; a ``foxglove.CompressedImage``, PNG, from a real-time core and before) for the sonar image, ``foxglove.Log`` for modes, alerts and commands,
``foxglove.SceneUpdate`` for the fitted line and its returns, ``foxglove.FrameTransform``
for the view -- so the file opens in Foxglove as it is (the Log, SceneUpdate and
FrameTransform schemas too); ``sonarservo.*`` schemas for the rest. This module is their one
home: the live writer (:mod:`core.recording.writer`), the exporter (:mod:`tools.export`) and the
player (:mod:`tools.player`) take topics and schemas from here, and
:mod:`core.recording.build` builds the Foxglove messages from the engine's records. A message's log and publish time is the wall clock, ns since the epoch
(:mod:`core.recording.writer`); its core time is its ``t`` (s), in every ``sonarservo.*`` message. Recordings made before log times were
on the wall clock have log time = core time in ns and no ``t`` in later configurations, the
health and the recorder's counters: readers take ``t`` where there is one, else the log time.

=============================  ====================  =======================================
topic                          schema                what
=============================  ====================  =======================================
/sonarservo/config             sonarservo.Config     engine configuration, scenario or link
                                                     file text, software version: at the
                                                     start and after every applied change
/sonarservo/state              sonarservo.Engine-    the engine's whole state at the start
                               State                 (core.engine.state): setpoints, gains,
                                                     mode, timers, estimator, integrators
/sonarservo/in/poll            sonarservo_msgs/msg/  one per tick: link time, armed, how many
                               Poll (CDR)            samples follow (in the order polled)
/sonarservo/in/<device>        sonarservo_msgs/msg/  each sample as received: dvl, gyro,
                               <Sample> (CDR);       attitude, depth (CDR); autopilot,
                               sonarservo.<Sample>   autopilot_text, refused (JSON)
/sonarservo/in/sonar           sonarservo.SonarFrame a frame's axes (bearings, range_start,
                                                     bin_m); its image is the message before
/sonarservo/sonar/image        foxglove.RawImage     the frame's 8-bit image (mono8, rows =
                                                     range bins, columns = beams): a lockstep
                                                     run's; a real-time core's (and any before)
                                                     PNG in a foxglove.CompressedImage
/sonarservo/in/sonar_beam      sonarservo.SonarBeam  a scanning sonar's ping (Ping360): angle,
                                                     capture time, gain, sound speed, every
                                                     sample (base64), the bins' spacing
/sonarservo/in/health          sonarservo.Health     the links' health when a flag changes
/sonarservo/tick               sonarservo_msgs/msg/  estimate, tau, errors, mode per tick
                               Tick (CDR)
/sonarservo/fix                sonarservo.Fix        every fix, its points and reason
/sonarservo/wall_points        foxglove.SceneUpdate  the fix drawn (line, label; the returns too
                                                     before format 3)
/sonarservo/returns            foxglove.PointCloud   a fix's first returns (format 3): x, y, z,
                                                     inlier, float32
/sonarservo/mode|alert|command foxglove.Log          the journal, for Foxglove's Log panel
/sonarservo/journal/<kind>     sonarservo.<kind>     mode, alert, command (with its ack),
                                                     segment, step: the records as they are
/sonarservo/recorder           sonarservo.Recorder   the writer's counters, once a second
/sonarservo/tf                 foxglove.FrameTransform  sonar in sonar_flu, once
=============================  ====================  =======================================
"""
from __future__ import annotations

import json
from dataclasses import dataclass

PREFIX = "/sonarservo"
#: the sample counts a tick record holds, by device
DEVICES = ("dvl", "gyro", "attitude", "depth", "sonar")
INPUT = f"{PREFIX}/in"
IMAGE_TOPIC = f"{PREFIX}/sonar/image"
POLL_TOPIC = f"{INPUT}/poll"
SONAR_TOPIC = f"{INPUT}/sonar"
HEALTH_TOPIC = f"{INPUT}/health"
CONFIG_TOPIC = f"{PREFIX}/config"
STATE_TOPIC = f"{PREFIX}/state"
JOURNAL = f"{PREFIX}/journal"
TICK_TOPIC = f"{PREFIX}/tick"
FIX_TOPIC = f"{PREFIX}/fix"
SCENE_TOPIC = f"{PREFIX}/wall_points"
RETURNS_TOPIC = f"{PREFIX}/returns"
TF_TOPIC = f"{PREFIX}/tf"
RECORDER_TOPIC = f"{PREFIX}/recorder"


def _num(desc: str) -> dict:
    return {"type": ["number", "null"], "description": desc}


def obj(title: str, props: dict, required: bool = True, desc: str | None = None) -> dict:
    d: dict = {"title": title, "type": "object", "properties": props}
    if desc:
        d["description"] = desc
    if required:
        d["required"] = list(props)
    return d


TIME = {"type": "object", "title": "time", "properties": {
    "sec": {"type": "integer", "minimum": 0},
    "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_DURATION = {"type": "object", "title": "duration", "properties": {
    "sec": {"type": "integer"}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_VEC3 = obj("foxglove.Vector3", {k: {"type": "number"} for k in "xyz"})
_POINT3 = obj("foxglove.Point3", {k: {"type": "number"} for k in "xyz"})
_QUAT = obj("foxglove.Quaternion", {k: {"type": "number"} for k in "xyzw"})
_POSE = obj("foxglove.Pose", {"position": _VEC3, "orientation": _QUAT})
_COLOR = obj("foxglove.Color", {k: {"type": "number"} for k in "rgba"})


def _array(items: dict) -> dict:
    return {"type": "array", "items": items}


LOG_SCHEMA = obj("foxglove.Log", {
    "timestamp": TIME,
    "level": {"title": "foxglove.LogLevel", "oneOf": [
        {"title": n, "const": i} for i, n in enumerate(("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"))]},
    "message": {"type": "string"},
    "name": {"type": "string", "description": "what logged it: mode, alert or command"},
    "file": {"type": "string", "description": "the recording"},
    "line": {"type": "integer", "minimum": 0, "description": "the record's line in the recording"},
}, desc="A log message")

_SCENE_ENTITY = obj("foxglove.SceneEntity", {
    "timestamp": TIME,
    "frame_id": {"type": "string"},
    "id": {"type": "string"},
    "lifetime": _DURATION,
    "frame_locked": {"type": "boolean"},
    "metadata": _array(obj("foxglove.KeyValuePair", {"key": {"type": "string"}, "value": {"type": "string"}})),
    "arrows": _array(obj("foxglove.ArrowPrimitive", {
        "pose": _POSE, "shaft_length": {"type": "number"}, "shaft_diameter": {"type": "number"},
        "head_length": {"type": "number"}, "head_diameter": {"type": "number"}, "color": _COLOR})),
    "cubes": _array(obj("foxglove.CubePrimitive", {"pose": _POSE, "size": _VEC3, "color": _COLOR})),
    "spheres": _array(obj("foxglove.SpherePrimitive", {"pose": _POSE, "size": _VEC3, "color": _COLOR})),
    "cylinders": _array(obj("foxglove.CylinderPrimitive", {
        "pose": _POSE, "size": _VEC3, "bottom_scale": {"type": "number"}, "top_scale": {"type": "number"},
        "color": _COLOR})),
    "lines": _array(obj("foxglove.LinePrimitive", {
        "type": {"title": "foxglove.LineType", "oneOf": [
            {"title": "LINE_STRIP", "const": 0}, {"title": "LINE_LOOP", "const": 1},
            {"title": "LINE_LIST", "const": 2}]},
        "pose": _POSE, "thickness": {"type": "number"}, "scale_invariant": {"type": "boolean"},
        "points": _array(_POINT3), "color": _COLOR, "colors": _array(_COLOR),
        "indices": _array({"type": "integer", "minimum": 0})})),
    "triangles": _array(obj("foxglove.TriangleListPrimitive", {
        "pose": _POSE, "points": _array(_POINT3), "color": _COLOR, "colors": _array(_COLOR),
        "indices": _array({"type": "integer", "minimum": 0})})),
    "texts": _array(obj("foxglove.TextPrimitive", {
        "pose": _POSE, "billboard": {"type": "boolean"}, "font_size": {"type": "number"},
        "scale_invariant": {"type": "boolean"}, "color": _COLOR, "text": {"type": "string"}})),
    "models": _array(obj("foxglove.ModelPrimitive", {
        "pose": _POSE, "scale": _VEC3, "color": _COLOR, "override_color": {"type": "boolean"},
        "url": {"type": "string"}, "media_type": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"}})),
})

SCENE_UPDATE_SCHEMA = obj("foxglove.SceneUpdate", {
    "deletions": _array(obj("foxglove.SceneEntityDeletion", {
        "timestamp": TIME,
        "type": {"title": "foxglove.SceneEntityDeletionType", "oneOf": [
            {"title": "MATCHING_ID", "const": 0}, {"title": "ALL", "const": 1}]},
        "id": {"type": "string"}})),
    "entities": _array(_SCENE_ENTITY),
}, desc="An update to the entities displayed in a 3D scene")

#: ``/sonarservo/returns`` (format 3): a fix's first returns for the 3D panel, each point
#: ``x``, ``y``, ``z`` (m, frame ``sonar``) and ``inlier`` (1 or 0) as float32, little endian
POINT_CLOUD_SCHEMA = obj("foxglove.PointCloud", {
    "timestamp": TIME, "frame_id": {"type": "string"}, "pose": _POSE,
    "point_stride": {"type": "integer", "minimum": 0},
    "fields": _array(obj("foxglove.PackedElementField", {
        "name": {"type": "string"}, "offset": {"type": "integer", "minimum": 0},
        "type": {"title": "foxglove.NumericType", "oneOf": [
            {"title": n, "const": i} for i, n in enumerate(("UNKNOWN", "UINT8", "INT8", "UINT16", "INT16", "UINT32",
                                                            "INT32", "FLOAT32", "FLOAT64"))]}})),
    "data": {"type": "string", "contentEncoding": "base64"},
}, desc="A collection of N-dimensional points, which may contain additional fields with information like "
        "normals, intensity, etc.")

FRAME_TRANSFORM_SCHEMA = obj("foxglove.FrameTransform", {
    "timestamp": TIME, "parent_frame_id": {"type": "string"}, "child_frame_id": {"type": "string"},
    "translation": _VEC3, "rotation": _QUAT,
}, desc="A transform between two reference frames in 3D space")

TICK_SCHEMA = obj("sonarservo.Tick", {
    "t": {"type": "number", "description": "core time, s"},
    "mode": {"type": "string", "description": "DISARMED, SEARCHING, SERVOING, LOST WALL or FAILSAFE"},
    "samples": obj("sonarservo.Samples", {d: {"type": "integer"} for d in DEVICES}, required=False,
                    desc="samples received this tick, by device"),
    "estimate": {"type": ["object", "null"], "description": "fused estimate, SI (rad)", "properties": {
        "x": _num("sonar-to-wall distance, m"), "psi": _num("wall-relative yaw, rad"),
        "z": _num("depth of CO, m"), "ydot": _num("along-wall velocity, m/s"),
        "u": _num("surge, m/s"), "v": _num("sway, m/s"), "w": _num("heave, m/s"),
        "r": _num("yaw rate, rad/s"), "phi": _num("roll, rad"), "theta": _num("pitch, rad"),
        "fix_age_s": _num("age of the last applied fix, s"), "valid": {"type": "boolean"}}},
    "tau": {"type": "array", "items": {"type": "number"},
            "description": "commanded [X N, Y N, Z N, N N m] at CO"},
    "errors": {"type": "object", "description": "against the setpoint in force", "properties": {
        "e_x": _num("x - x_d, m (positive: too far)"), "e_psi_deg": _num("psi - psi_d, deg"),
        "e_z": _num("z - z_d, m"), "e_ydot": _num("ydot - ydot_d, m/s")}},
}, required=False, desc="one control tick (the engine's 'tick' record)")

FIX_SCHEMA = obj("sonarservo.Fix", {
    "t": {"type": "number", "description": "capture time of the frame, s"},
    "x": _num("sonar-to-wall distance, m"), "psi": _num("wall-relative yaw, rad"),
    "psi_deg": _num("wall-relative yaw, deg (psi)"),
    "inliers": {"type": "integer"}, "inlier_ratio": _num("inliers / points"),
    "rms_m": _num("RMS distance of the inliers to the line, m"),
    "accepted": {"type": "boolean"}, "reason": {"type": "string", "description": "'ok' or why not"},
    "method": {"type": "string"},
    "alternatives": {"type": "object", "description": "the other fits' [x m, psi rad]",
                     "additionalProperties": {"type": "array", "items": {"type": ["number", "null"]}}},
    "compute_ms": _num("detection time, ms"),
    "points": {"type": "array", "description": "first returns [X forward, Y starboard], m",
               "items": {"type": "array", "items": {"type": "number"}}},
    "points_inlier": {"type": "array", "items": {"type": "boolean"}},
}, required=False, desc="one wall fix (the engine's 'fix' record)")


def generic_schema(kind: str) -> dict:
    """The schema of an engine record of another kind (``/sonarservo/<kind>`` in an export)."""
    return {"title": f"sonarservo.{kind}", "type": "object",
            "description": f"the engine's '{kind}' record as it is"}


#: sample class name -> device topic suffix (docs/RECORDINGS.md)
SAMPLE_TOPICS = {"DvlSample": "dvl", "GyroSample": "gyro", "AttitudeSample": "attitude",
                 "DepthSample": "depth", "SonarFrame": "sonar", "AutopilotState": "autopilot",
                 "AutopilotText": "autopilot_text", "DeviceRefusal": "refused",
                 "SonarBeam": "sonar_beam"}

IMAGE_SCHEMA = obj("foxglove.RawImage", {
    "timestamp": TIME,
    "frame_id": {"type": "string"},
    "width": {"type": "integer", "minimum": 0},
    "height": {"type": "integer", "minimum": 0},
    "encoding": {"type": "string"},
    "step": {"type": "integer", "minimum": 0},
    "data": {"type": "string", "contentEncoding": "base64"},
}, desc="A raw image")
#: a real-time recorder's image (PNG), and every image of a recording made before the raw one
COMPRESSED_IMAGE_SCHEMA = obj("foxglove.CompressedImage", {
    "timestamp": TIME,
    "frame_id": {"type": "string"},
    "data": {"type": "string", "contentEncoding": "base64"},
    "format": {"type": "string"},
}, desc="A compressed image")

_NUM = {"type": ["number", "null"]}
_BOOL = {"type": "boolean"}
_STR = {"type": "string"}


def _sample(name: str, fields: dict, desc: str) -> dict:
    return obj(f"sonarservo.{name}", fields, required=True, desc=desc)


SAMPLE_SCHEMAS = {
    "DvlSample": _sample("DvlSample", {"t": _NUM, "u": _NUM, "v": _NUM, "w": _NUM, "valid": _BOOL,
                                       "altitude": _NUM}, "DVL bottom track, body frame, m/s"),
    "GyroSample": _sample("GyroSample", {"t": _NUM, "r": _NUM, "valid": _BOOL}, "yaw rate, rad/s"),
    "AttitudeSample": _sample("AttitudeSample", {"t": _NUM, "phi": _NUM, "theta": _NUM, "psi": _NUM},
                              "roll, pitch, yaw (ZYX, NED), rad"),
    "DepthSample": _sample("DepthSample", {"t": _NUM, "z": _NUM}, "depth of CO, m"),
    "AutopilotState": _sample("AutopilotState", {"t": _NUM, "armed": _BOOL, "mode": _STR},
                              "the autopilot's HEARTBEAT"),
    "AutopilotText": _sample("AutopilotText", {"t": _NUM, "level": _STR, "text": _STR},
                             "the autopilot's STATUSTEXT"),
    "DeviceRefusal": _sample("DeviceRefusal", {"t": _NUM, "device": _STR, "text": _STR},
                             "a record a driver refused: outside its device's bounds (core.limits)"),
    "SonarFrame": obj("sonarservo.SonarFrame", {
        "t": _NUM, "bearings": {"type": "array", "items": _NUM, "description": "rad, per column"},
        "range_start": _NUM, "bin_m": _NUM, "source": _STR,
        "truth": {"type": ["object", "null"], "description": "simulator only: true x (m), psi (rad)"},
        "n_bins": {"type": "integer"}, "n_beams": {"type": "integer"},
        "sound_speed": {"type": ["number", "null"],
                        "description": "m/s the ranges were converted at (0: not known)"},
        "image_crc32": {"type": "integer", "minimum": 0,
                        "description": "CRC-32 (zlib) of the image's pixels, row by row (absent in "
                                       "recordings made before the raw image)"},
    }, desc="a sonar frame's axes; the image is the /sonarservo/sonar/image message before it"),
    "SonarBeam": obj("sonarservo.SonarBeam", {
        "t": {"type": ["number", "null"], "description": "capture time (the ping's middle), s"},
        "angle": {"type": ["number", "null"], "description": "head angle from its mark, rad, clockwise"},
        "n_samples": {"type": "integer", "minimum": 0},
        "samples": {"type": "string", "contentEncoding": "base64",
                    "description": "echo strength of each sample, nearest first, uint8"},
        "gain": {"type": "integer", "description": "receiver gain setting (0 low, 1 normal, 2 high)"},
        "speed_of_sound": {"type": ["number", "null"], "description": "m/s the ranges were computed at"},
        "source": _STR,
        "bin_m": {"type": ["number", "null"],
                  "description": "sample spacing, m: sample k's centre range is (k + 0.5) bin_m; "
                                 "null: the ranges are listed (ranges)"},
        "ranges": {"type": "array", "items": _NUM,
                   "description": "only where bin_m is null: each sample's centre range, m"},
    }, required=False, desc="one ping of a scanning sonar (a Ping360): one beam, every sample"),
}

POLL_SCHEMA = obj("sonarservo.Poll", {
    "t": {"type": "number", "description": "link time of the tick, s"},
    "armed": _BOOL, "n": {"type": "integer", "description": "samples that follow"},
    "frames_dropped": {"type": "integer", "description": "frames not recorded this tick (queue full)"},
    "frames_skipped": {"type": "integer", "description": "frames not recorded (every Nth kept)"},
}, desc="one link poll; its samples follow in the order polled")

HEALTH_SCHEMA = {"title": "sonarservo.Health", "type": "object",
                 "description": "t: core time, s; device name -> LinkHealth fields (rate_hz, age_s, "
                                "decode_errors, stale, connected, detail)",
                 "properties": {"t": {"type": "number", "description": "core time, s"}},
                 "additionalProperties": {"type": "object"}}

CONFIG_SCHEMA = obj("sonarservo.Config", {
    "reason": _STR, "t": {"type": "number", "description": "core time, s"},
    "clock": {"type": "object", "description": "at the start: the wall clock wall_ns (ns since the epoch) at core time t; how log times are taken (log_time)"},
    "engine": {"type": "object", "description": "EngineConfig fields (SI, psi_d in rad)"},
    "params": {"type": "object", "description": "setpoint, gains, detector in force"},
    "source": {"type": "object", "description": "scenario or link file (name and text), seed"},
    "version": {"type": "object", "description": "sonarservo, python, numpy"},
}, required=False, desc="the whole configuration")

STATE_SCHEMA = obj("sonarservo.EngineState", {
    "t": {"type": "number", "description": "core time, s (the start configuration's)"},
    "version": {"type": "integer", "description": "core.engine.state.STATE_VERSION"},
    "parts": {"type": "object", "description": "'engine' and each of its parts (follower, fusion, "
                                               "detector, ...): attribute -> value, encoded exactly "
                                               "(core.engine.state.encode)"},
}, desc="the engine's whole state at the recording's start (core.engine.state)")

RECORDER_SCHEMA = obj("sonarservo.Recorder", {
    "t": {"type": ["number", "null"], "description": "core time, s"},
    "bytes": {"type": "integer"}, "messages": {"type": "integer"}, "frames": {"type": "integer"},
    "frames_dropped": {"type": "integer"}, "records_dropped": {"type": "integer"},
    "pending": {"type": "integer"}, "rate_hz": {"type": "number", "description": "messages written per s"},
    "last_good_t": {"type": ["number", "null"], "description": "core time of the last message written, s"},
    "messages_lost": {"type": "integer", "description": "in a chunk that could not be written"},
}, required=False, desc="the recorder's own counters")


def schema_data(schema: dict) -> bytes:
    """A schema as a channel carries it (MCAP's schema record, the live view's advertisement)."""
    if isinstance(schema, Ros2Schema):
        return schema.text.encode()
    return json.dumps(schema).encode()


# ------------------------------------------------------------------ the high-rate channels: CDR
@dataclass(frozen=True, slots=True)
class Ros2Schema:
    """A channel's ``ros2msg`` schema (MCAP's standard ROS 2 profile: its messages CDR, read by
    Foxglove, ``ros2 bag`` and ``mcap-ros2-support``): ``title`` its name
    (``sonarservo_msgs/msg/Tick``), ``text`` its definition (the messages it uses after it,
    each under a ``MSG:`` line), ``json_title`` the JSON schema it replaces (the one older
    recordings' channel has; :mod:`core.recording.cdr` decodes both into the same record)."""

    title: str
    text: str
    json_title: str

    def __getitem__(self, key: str) -> str:   # ``schema["title"]``, as of a JSON schema
        if key != "title":
            raise KeyError(key)
        return self.title


#: the separator of a concatenated ros2msg definition (before each ``MSG:`` line)
_MSG_SEP = "=" * 80


def _ros2(name: str, json_title: str, fields: str, *deps: tuple[str, str]) -> Ros2Schema:
    text = fields.strip() + "".join(f"\n{_MSG_SEP}\nMSG: {d}\n{body.strip()}" for d, body in deps) + "\n"
    return Ros2Schema(f"sonarservo_msgs/msg/{name}", text, json_title)


_ESTIMATE_MSG = ("sonarservo_msgs/Estimate", """
# the fused estimate, SI (rad); NaN where the JSON record has null (no fix, no depth, an age or
# variance without a fix)
float64 x          # sonar-to-wall distance, m
float64 psi        # wall-relative yaw, rad
float64 z          # depth of CO, m
float64 ydot       # along-wall velocity, m/s
float64 u          # surge, m/s
float64 v          # sway, m/s
float64 w          # heave, m/s
float64 r          # yaw rate, rad/s
float64 phi        # roll, rad
float64 theta      # pitch, rad
float64 fix_age_s  # age of the last applied fix, s
float64 var_x      # variance of x, m^2
float64 var_psi    # variance of psi, rad^2
bool valid
""")
_SAMPLES_MSG = ("sonarservo_msgs/Samples", """
# samples received this tick, by device
uint32 dvl
uint32 gyro
uint32 attitude
uint32 depth
uint32 sonar
""")

#: ``/sonarservo/tick``: one control tick (the engine's 'tick' record). Its parts that vary (the
#: estimate, the errors' names, a value that is None) as a flag, arrays and NaN; the numbers
#: first, the texts last, so that a tick's bytes are one ``struct`` pack of its row
TICK_CDR = _ros2("Tick", "sonarservo.Tick", """
# one control tick (the engine's 'tick' record); SI units. A JSON record's null is NaN here.
float64 t                # core time, s
Estimate estimate        # the fused estimate (NaN, valid false: none, has_estimate false)
bool has_estimate        # false: the tick had no estimate (the JSON record's null)
float64[4] tau           # commanded [X N, Y N, Z N, N N m] at CO
Samples samples          # samples received this tick, by device
float64[] error_values   # against the setpoint in force, one per error_names (NaN: null)
string mode              # DISARMED, SEARCHING, SERVOING, LOST WALL or FAILSAFE
string[] error_names     # e_x (m, positive: too far), e_psi_deg (deg), e_z (m), e_ydot (m/s)
""", _ESTIMATE_MSG, _SAMPLES_MSG)

#: ``/sonarservo/in/poll``
POLL_CDR = _ros2("Poll", "sonarservo.Poll", """
# one link poll; its samples follow in the order polled
float64 t              # link time of the tick, s
bool armed
uint32 n               # samples that follow
uint32 frames_dropped  # frames not recorded this tick (queue full)
uint32 frames_skipped  # frames not recorded (every Nth kept)
""")

#: the samples written as CDR, by class name (the others, rare, stay JSON): each field a
#: float64 (NaN where the JSON has null) or a bool, in the class's order
SAMPLE_CDR = {
    "DvlSample": _ros2("DvlSample", "sonarservo.DvlSample", """
# DVL bottom track, body frame
float64 t         # s
float64 u         # m/s
float64 v         # m/s
float64 w         # m/s
bool valid
float64 altitude  # m
"""),
    "GyroSample": _ros2("GyroSample", "sonarservo.GyroSample", """
# yaw rate
float64 t  # s
float64 r  # rad/s
bool valid
"""),
    "AttitudeSample": _ros2("AttitudeSample", "sonarservo.AttitudeSample", """
# roll, pitch, yaw (ZYX, NED)
float64 t      # s
float64 phi    # rad
float64 theta  # rad
float64 psi    # rad
"""),
    "DepthSample": _ros2("DepthSample", "sonarservo.DepthSample", """
# depth of CO
float64 t  # s
float64 z  # m
"""),
}

_TIME_MSG = ("builtin_interfaces/Time", """
int32 sec
uint32 nanosec
""")

#: ``/sonarservo/sonar/image`` of a lockstep run's recorder since format 3: ROS 2's own image
#: message (Foxglove's Image panel, ``ros2 bag`` and ``rviz`` show it as it is), ``mono8``:
#: ``height`` rows = range bins of ``width`` = ``step`` pixels = beams, the pixels as they are
#: (no base64); it stands for the ``foxglove.RawImage`` JSON of format 2 (the same record read)
IMAGE_CDR = Ros2Schema("sensor_msgs/msg/Image", _ros2("Image", "", """
# the sonar frame's 8-bit image: rows = range bins (nearest first), columns = beams
std_msgs/Header header  # stamp: the wall clock (log time); frame_id sonar_image
uint32 height           # rows: range bins
uint32 width            # columns: beams
string encoding         # mono8
uint8 is_bigendian
uint32 step             # bytes a row: width
uint8[] data            # height x step pixels, row by row
""", ("std_msgs/Header", """
builtin_interfaces/Time stamp
string frame_id
"""), _TIME_MSG).text, "foxglove.RawImage")

#: ``/sonarservo/fix`` since format 3: a fix's numbers as fields (Foxglove plots them), its
#: first returns as one float64 array and their inlier flags as one bool array, the rest of the
#: record (the alternatives, the extent, the ends seen, the other lines, any other key) as JSON
FIX_CDR = _ros2("Fix", "sonarservo.Fix", """
# one wall fix (the engine's 'fix' record); SI units, NaN where the JSON record has null
float64 t               # capture time of the frame, s
float64 x               # sonar-to-wall distance, m
float64 psi             # wall-relative yaw, rad
float64 psi_deg         # psi, deg
float64 inlier_ratio    # inliers / points
float64 rms_m           # RMS distance of the inliers to the line, m
float64 compute_ms      # detection time, ms
float64 nis             # normalised innovation squared of the fix
uint32 inliers
bool accepted
float64[] points        # first returns: X forward, Y starboard (m) of each in turn
bool[] points_inlier    # one per return
string reason           # 'ok' or why not
string method
string more             # the record's other fields as a JSON object (alternatives, extent, ...)
""")

#: a recording's format, in its ``recording`` metadata record: 2 since the tick, the poll and
#: the DVL, gyro, attitude and depth samples are CDR (``ros2msg`` schemas), 3 since a lockstep
#: run's sonar image (``sensor_msgs/msg/Image``) and the fixes are too; a file without the
#: record (1) holds JSON only. Readers decode a channel by its own encoding either way
RECORDING_FORMAT = 3


def schema_record(schema: dict | Ros2Schema) -> tuple[str, str, bytes, str]:
    """A channel's schema as MCAP (and the live view) declare it: its name, the schema's
    encoding, its data and the messages' encoding (``jsonschema``/``json``, or
    ``ros2msg``/``cdr``)."""
    if isinstance(schema, Ros2Schema):
        return schema.title, "ros2msg", schema.text.encode(), "cdr"
    return schema["title"], "jsonschema", json.dumps(schema).encode(), "json"


def journal_schema(kind: str) -> dict:
    return {"title": f"sonarservo.{kind}", "type": "object",
            "description": f"the engine's '{kind}' record as it is (core.engine)"}


__all__ = ["DEVICES", "COMPRESSED_IMAGE_SCHEMA", "POINT_CLOUD_SCHEMA", "CONFIG_SCHEMA", "FIX_SCHEMA", "FRAME_TRANSFORM_SCHEMA", "HEALTH_SCHEMA", "LOG_SCHEMA",
           "POLL_SCHEMA", "IMAGE_SCHEMA", "RECORDER_SCHEMA", "SAMPLE_SCHEMAS",
           "SCENE_UPDATE_SCHEMA", "STATE_SCHEMA", "TICK_SCHEMA", "generic_schema", "journal_schema", "obj", "schema_data",
           "Ros2Schema", "TICK_CDR", "POLL_CDR", "SAMPLE_CDR", "IMAGE_CDR", "FIX_CDR", "RECORDING_FORMAT", "schema_record"]
