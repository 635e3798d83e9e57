"""The recording's Foxglove messages built from the engine's records: the one builder.

The live writer (:mod:`core.recording.writer`) and the exporter of old JSON-lines dumps
(:mod:`tools.export`) both turn a record (``{"t", "kind", ...}``: the engine's ``mode``,
``alert``, ``command`` and ``fix``) into the same messages with these functions:
``foxglove.Log`` for the journal (:func:`mode_log`, :func:`alert_log`, :func:`command_log`),
the ``sonarservo.Fix`` message (:func:`fix_message`), the ``foxglove.SceneUpdate`` of a fix
(:func:`wall_scene`: its first returns, inliers green and others orange, the fitted line
green accepted or red rejected, and a label, in frame ``sonar``: X forward, Y starboard, Z
down, as :mod:`core.detect`), the ``foxglove.FrameTransform`` of the view
(:func:`view_transform`: ``sonar`` in ``sonar_flu``, same origin, Y to port, Z up, so the 3D
panel's top-down view shows starboard on the right) and a ``header`` or ``summary`` record as
MCAP metadata (:func:`metadata`). The schemas are :mod:`core.recording.schemas`'.
"""
from __future__ import annotations

import json
import math
from typing import Any

from numpy import ndarray as _ndarray

from core.modes import MODE_ALERT_LEVELS

FRAME = "sonar"
VIEW_FRAME = "sonar_flu"

# foxglove.Log levels
UNKNOWN, DEBUG, INFO, WARNING, ERROR, FATAL = range(6)
ALERT_LEVELS = {"debug": DEBUG, "info": INFO, "warn": WARNING, "warning": WARNING,
                "error": ERROR, "alarm": ERROR, "fatal": FATAL}
#: a mode change's log level, the level of the engine's alert as the mode starts
#: (``ModeProps.level`` of :data:`core.modes.MODE_PROPS`): WALL END (the vehicle stops
#: short of the end, the operator decides what next), TOO NEAR and LOST WALL warn, FAILSAFE is
#: an error, CORNER (turned on its own) and the happy-path modes are info
MODE_LEVELS = {mode: ALERT_LEVELS[level] for mode, level in MODE_ALERT_LEVELS.items()}


def _stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _finite(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v) if math.isfinite(v) else None


def _compact(obj: Any) -> str:
    return json.dumps(obj, separators=(", ", ": "), sort_keys=False)


def _log(ns: int, level: int, message: str, name: str, source: str, line: int) -> dict:
    return {"timestamp": _stamp(ns), "level": level, "message": message, "name": name,
            "file": source, "line": line}


def mode_log(rec: dict, ns: int, source: str, line: int) -> dict:
    to = str(rec.get("to"))
    msg = f"{rec.get('from')} -> {to}"
    if rec.get("reason"):
        msg += f": {rec['reason']}"
    return _log(ns, MODE_LEVELS.get(to, INFO), msg, "mode", source, line)


def alert_log(rec: dict, ns: int, source: str, line: int) -> dict:
    level = ALERT_LEVELS.get(str(rec.get("level", "")).lower(), UNKNOWN)
    return _log(ns, level, str(rec.get("text", "")), "alert", source, line)


def command_log(rec: dict, ns: int, source: str, line: int) -> dict:
    cmd, ack = rec.get("command"), rec.get("ack")
    if isinstance(cmd, dict):
        rest = {k: v for k, v in cmd.items() if k != "op"}
        msg = str(cmd.get("op")) + (f" {_compact(rest)}" if rest else "")
    else:
        msg = _compact(cmd)
    ok = isinstance(ack, dict) and ack.get("ok") is True
    if ok:
        rest = {k: v for k, v in ack.items() if k not in ("ok", "op")}
        msg += " -> ok" + (f" {_compact(rest)}" if rest else "")
    else:
        err = ack.get("error") if isinstance(ack, dict) else ack
        msg += f" -> refused: {err}"
    return _log(ns, INFO if ok else WARNING, msg, "command", source, line)


def fix_message(rec: dict) -> dict:
    out: dict = {}
    for k, v in rec.items():
        if k == "kind":
            continue
        out[k] = v
        if k == "psi":
            p = _finite(v)
            out["psi_deg"] = math.degrees(p) if p is not None else None
    return out


def _color(r: float, g: float, b: float, a: float = 1.0) -> dict:
    return {"r": r, "g": g, "b": b, "a": a}


_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
_ORIGIN = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": _IDENTITY}
_INLIER, _OUTLIER = _color(0.2, 0.85, 0.3), _color(1.0, 0.55, 0.1)
_ACCEPTED, _REJECTED = _color(0.1, 0.9, 0.2), _color(0.95, 0.15, 0.15)


def _inlier_mask(rec: dict, n: int) -> list:
    """A recorded fix's ``points_inlier`` for its ``n`` points: the record's list if it is one
    of that length, else every point an inlier."""
    mask = rec.get("points_inlier")
    if mask.__class__ is _ndarray and mask.ndim == 1:   # the engine's own (format 3's record)
        mask = mask.tolist()
    return mask if isinstance(mask, list) and len(mask) == n else [True] * n


def _points(rec: dict) -> list[tuple[float, float, bool]]:
    pts = rec.get("points")
    if pts.__class__ is _ndarray:   # the engine's own array (format 3's record)
        pts = pts.tolist()
    if not isinstance(pts, list):
        return []
    mask = _inlier_mask(rec, len(pts))
    out = []
    finite = math.isfinite
    for p, m in zip(pts, mask):
        if isinstance(p, list) and len(p) >= 2:
            X, Y = p[0], p[1]
            if type(X) is float and type(Y) is float:   # a recorded fix's (the quick way, the same)
                if not (finite(X) and finite(Y)):
                    continue
            else:
                X, Y = _finite(X), _finite(Y)
                if X is None or Y is None:
                    continue
            out.append((X, Y, bool(m)))
    return out


def _sphere(X: Any, Y: Any, inlier: bool) -> dict:
    """One first return of a fix's scene: a 4 cm sphere at (X, Y, 0) in frame ``sonar``."""
    return {"pose": {"position": {"x": X, "y": Y, "z": 0.0}, "orientation": _IDENTITY},
            "size": {"x": 0.04, "y": 0.04, "z": 0.04}, "color": _INLIER if inlier else _OUTLIER}


def _xy(rec: dict) -> Any:
    """A fix record's ``points`` as an ``(n, 2)`` float64 array (the engine's array, or a list
    of ``[X, Y]``); none (``(0, 2)``) where there are none or they are not pairs of numbers."""
    import numpy as np
    pts = rec.get("points")
    try:
        xy = np.asarray(pts if pts is not None and len(pts) else np.zeros((0, 2)), dtype=np.float64)
    except (TypeError, ValueError):
        return np.zeros((0, 2))
    return xy if xy.ndim == 2 and xy.shape[1] == 2 else np.zeros((0, 2))


#: a return's fields in ``/sonarservo/returns`` (``foxglove.PointCloud``): float32 each (7)
_CLOUD_FIELDS = [{"name": n, "offset": 4 * i, "type": 7} for i, n in enumerate(("x", "y", "z", "inlier"))]


def returns_cloud(rec: dict, ns: int) -> dict:
    """``foxglove.PointCloud`` of a fix's first returns (format 3; before it they were the
    scene's spheres): in frame ``sonar``, each point ``x``, ``y``, ``z`` = 0 (m) and ``inlier``
    (1 or 0; the 3D panel colours by it) as float32, a return that is not a finite pair left
    out (as the scene left it out)."""
    import base64

    import numpy as np
    xy = _xy(rec)
    out = np.zeros((len(xy), 4), dtype="<f4")
    out[:, :2] = xy
    out[:, 3] = _inlier_mask(rec, len(xy))
    out = out[np.isfinite(xy).all(axis=1)]
    return {"timestamp": _stamp(ns), "frame_id": FRAME, "pose": _ORIGIN, "point_stride": 16,
            "fields": _CLOUD_FIELDS, "data": base64.b64encode(out.tobytes()).decode("ascii")}


def wall_line_scene(rec: dict, ns: int) -> dict:
    """``foxglove.SceneUpdate`` of one fix without its returns (format 3: those are
    :func:`returns_cloud`): the fitted line over the returns' extent along it, the label, the
    arrow, as :func:`wall_scene` draws them."""
    import numpy as np
    xy = _xy(rec)
    return _scene(rec, ns, xy[np.isfinite(xy).all(axis=1)], [])


def wall_scene(rec: dict, ns: int) -> dict:
    """``foxglove.SceneUpdate`` for one fix: entity ``fix`` (replaced by the next fix) with the
    first returns as 4 cm spheres, the fitted line ``X cos psi - Y sin psi = x`` over the
    points' extent along it (+-2 m without points), a label, and a 0.5 m arrow along the
    sonar's X axis (:func:`wall_scene_bytes`: the same, encoded)."""
    pts = _points(rec)
    return _scene(rec, ns, pts, [_sphere(X, Y, m) for X, Y, m in pts])


#: the one encoder of every message: compact JSON, no NaN or infinity (ValueError)
ENCODE = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode
_isfinite = math.isfinite
_float_repr, _int_repr = float.__repr__, int.__repr__
#: a string as ENCODE writes it (ASCII, escaped): the encoder's own function
_string_text = getattr(json.encoder, "c_encode_basestring_ascii", None) or json.encoder.encode_basestring_ascii


def value_text(v: Any) -> str:
    """One value as ``ENCODE`` writes it, the same text (a float as ``float.__repr__``, a bool
    or None as its literal, an int as ``int.__repr__``, a string escaped by the encoder's own
    function), without the encoder's set-up for a whole message: what the templates of
    :func:`core.recording.codec.sample_bytes` fill in. Anything else (a NaN, which it refuses
    with ValueError, a subclass, a container) is ``ENCODE`` of it."""
    c = v.__class__
    if c is float:
        if _isfinite(v):
            return _float_repr(v)
    elif c is bool:
        return "true" if v else "false"
    elif c is int:
        return _int_repr(v)
    elif c is str:
        return _string_text(v)
    elif v is None:
        return "null"
    return ENCODE(v)


def template(names: Any) -> str:
    """A JSON object of the keys ``names`` in order, each value a ``%s`` to fill in (with
    :func:`value_text`): ``ENCODE``'s text of that object (keys written by it, and any ``%``
    in them doubled)."""
    return "{" + ",".join(ENCODE(str(n)).replace("%", "%%") + ":%s" for n in names) + "}"


#: the ``sonarservo.Poll`` message's text around its values (:func:`poll_bytes`)
_POLL = template(("t", "armed", "n", "frames_dropped", "frames_skipped"))


def poll_bytes(t: Any, armed: Any, n: Any, dropped: Any, skipped: Any) -> bytes:
    """The ``sonarservo.Poll`` message ``{"t", "armed", "n", "frames_dropped",
    "frames_skipped"}`` encoded: the same bytes as ``ENCODE`` of it."""
    return (_POLL % (value_text(t), value_text(armed), value_text(n), value_text(dropped),
                     value_text(skipped))).encode()


_MARK = "\x00 a number"
#: a sphere's JSON around its X and Y, inlier and not: the encoder's own text of :func:`_sphere`
_SPHERE_TEXT = {m: tuple(ENCODE(_sphere(_MARK, _MARK, m)).split(ENCODE(_MARK))) for m in (True, False)}


def fix_points(rec: dict) -> tuple[tuple, tuple, list, list] | None:
    """A recorded fix's points as the engine gives them (``points``: a list of ``[X, Y]`` of
    finite floats), as their X, their Y and the text of each as ``ENCODE`` writes a float
    (``float.__repr__``, taken once for the fix's message and its scene: :func:`fix_bytes`,
    :func:`wall_scene_bytes`); None for any other (no points, one not a pair of finite
    floats: the slow way then, the same bytes)."""
    pts = rec.get("points")
    if pts.__class__ is not list or not pts or set(map(type, pts)) != {list} or set(map(len, pts)) != {2}:
        return None
    xs, ys = zip(*pts)
    if set(map(type, xs)) != {float} or set(map(type, ys)) != {float} or not (
            all(map(_isfinite, xs)) and all(map(_isfinite, ys))):
        return None
    return xs, ys, list(map(_float_repr, xs)), list(map(_float_repr, ys))


_POINTS_MARK = "\x00 the points"


def fix_bytes(rec: dict, points: tuple | None = None) -> bytes:
    """:func:`fix_message` of ``rec`` as its message's JSON, the same bytes as ``ENCODE`` of it:
    its points (``points``: :func:`fix_points` of it, None: the encoder's way) written from
    their text."""
    msg = fix_message(rec)
    if points is None or "points" not in msg:
        return ENCODE(msg).encode()
    msg["points"] = _POINTS_MARK
    text, mark = ENCODE(msg), ENCODE(_POINTS_MARK)
    if text.count(mark) != 1:   # a string in the record holding the mark's text: the encoder's way
        return ENCODE(fix_message(rec)).encode()
    return text.replace(mark, f"[[{'],['.join(map(','.join, zip(points[2], points[3])))}]]").encode()


def wall_scene_bytes(rec: dict, ns: int, points: tuple | None = None) -> bytes:
    """:func:`wall_scene` as its message's JSON, the same bytes as ``ENCODE`` of it, for a
    tenth of the time: the spheres (a fix's 200 returns) written from their encoded template,
    each return's X and Y as the encoder writes a float (``float.__repr__``; ``points``: the
    fix's :func:`fix_points`, their text already taken)."""
    if points is None:
        pts = _points(rec)
    else:
        xs, ys = points[0], points[1]
        inlier = list(map(bool, _inlier_mask(rec, len(xs))))
        pts = list(zip(xs, ys, inlier))
    text = ENCODE(_scene(rec, ns, pts, []))
    if not pts:
        return text.encode()
    if points is None:
        spheres = []
        for X, Y, inlier in pts:
            a, b, c = _SPHERE_TEXT[inlier]
            spheres.append(f"{a}{X!r}{b}{Y!r}{c}")
        body = ",".join(spheres)
    elif all(inlier) or not any(inlier):   # one colour (nearly every fix): joined without a loop
        a, b, c = _SPHERE_TEXT[inlier[0]]
        body = a + (c + "," + a).join(map(b.join, zip(points[2], points[3]))) + c
    else:
        body = ",".join([f"{_SPHERE_TEXT[m][0]}{X}{_SPHERE_TEXT[m][1]}{Y}{_SPHERE_TEXT[m][2]}"
                         for X, Y, m in zip(points[2], points[3], inlier)])
    # the entity's first "spheres" key: a string value holding it would be escaped (\")
    return text.replace('"spheres":[]', f'"spheres":[{body}]', 1).encode()


def tick_bytes(t: float, rec: dict) -> bytes:
    """The ``sonarservo.Tick`` message of the engine's tick record ``rec`` at core time ``t``,
    encoded: ``{"t": t, **rec}`` as strict JSON, the same bytes as ``ENCODE`` of it made
    :func:`core.jsonable.jsonable` (for a record whose keys are strings, as a tick's are),
    without walking it first where the encoder takes it as it is (Python floats, ints, strings);
    a NaN or a numpy scalar in it (the encoder refuses them) takes the walk."""
    try:
        return ENCODE({"t": t, **rec}).encode()
    except (ValueError, TypeError):
        from core.jsonable import jsonable
        return ENCODE({"t": jsonable(t), **jsonable(rec)}).encode()


def _scene(rec: dict, ns: int, pts: list, spheres: list) -> dict:
    lines, texts = [], []
    x, psi = _finite(rec.get("x")), _finite(rec.get("psi"))
    accepted = rec.get("accepted") is True
    if x is not None and psi is not None:
        c, s = math.cos(psi), math.sin(psi)
        fx, fy = x * c, -x * s                 # foot of the normal; along the line: (s, c)
        if pts.__class__ is _ndarray:          # (n, 2) finite X, Y (wall_line_scene's)
            along = ((pts[:, 0] - fx) * s + (pts[:, 1] - fy) * c).tolist()
        else:
            along = [(X - fx) * s + (Y - fy) * c for X, Y, _ in pts]
        lo, hi = (min(along), max(along)) if len(along) >= 2 else (-2.0, 2.0)
        lines.append({"type": 0, "pose": _ORIGIN, "thickness": 0.03, "scale_invariant": False,
                      "points": [{"x": fx + a * s, "y": fy + a * c, "z": 0.0} for a in (lo, hi)],
                      "color": _ACCEPTED if accepted else _REJECTED, "colors": [], "indices": []})
        label = f"x {x:.2f} m  psi {math.degrees(psi):.1f} deg  {rec.get('reason', '')}"
        texts.append({"pose": {"position": {"x": fx, "y": fy, "z": -0.3}, "orientation": _IDENTITY},
                      "billboard": True, "font_size": 14.0, "scale_invariant": True,
                      "color": _color(1.0, 1.0, 1.0), "text": label})
    arrow = {"pose": _ORIGIN, "shaft_length": 0.35, "shaft_diameter": 0.04, "head_length": 0.15,
             "head_diameter": 0.1, "color": _color(0.3, 0.6, 1.0)}
    entity = {"timestamp": _stamp(ns), "frame_id": FRAME, "id": "fix",
              "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": True,
              "metadata": [{"key": "reason", "value": str(rec.get("reason", ""))},
                           {"key": "method", "value": str(rec.get("method", ""))}],
              "arrows": [arrow], "cubes": [], "spheres": spheres, "cylinders": [], "lines": lines,
              "triangles": [], "texts": texts, "models": []}
    return {"deletions": [], "entities": [entity]}


def view_transform(ns: int) -> dict:
    """``sonar`` (X forward, Y starboard, Z down) in ``sonar_flu``: 180 deg about X."""
    return {"timestamp": _stamp(ns), "parent_frame_id": VIEW_FRAME, "child_frame_id": FRAME,
            "translation": {"x": 0.0, "y": 0.0, "z": 0.0},
            "rotation": {"x": 1.0, "y": 0.0, "z": 0.0, "w": 0.0}}


def metadata(rec: dict) -> dict[str, str]:
    return {k: (v if isinstance(v, str) else json.dumps(v)) for k, v in rec.items() if k != "kind"}
