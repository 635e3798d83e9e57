"""What the engine records to: :class:`EngineRecorder`, the one interface of a recorder
(re-exported as ``core.recording.EngineRecorder``), :class:`FrameSelection`, which of a
poll's sonar frames a recorder keeps, and :class:`TapLink`, the link tap (every recorder's:
here, not in the writer, so that the lockstep recorder's loop side imports none of the
writer's modules)."""
from __future__ import annotations

import math
import operator
from dataclasses import fields, is_dataclass
from typing import Any, Callable

import numpy as np

from core.jsonable import jsonable
from core.messages import SonarFrame

#: the devices of the tick record's ``samples`` (its counts of each tick's samples), in order
SAMPLE_DEVICES = ("dvl", "gyro", "attitude", "depth", "sonar")
#: the estimate's fields a tick record keeps, in its order (:class:`core.fusion.Estimate`'s names)
ESTIMATE_FIELDS = ("x", "psi", "z", "ydot", "u", "v", "w", "r", "phi", "theta", "fix_age_s",
                   "var_x", "var_psi", "valid")


def estimate_record(x: float, psi: float, z: float, ydot: float, u: float, v: float, w: float,
                    r: float, phi: float, theta: float, fix_age_s: float, var_x: float,
                    var_psi: float, valid: bool) -> dict:
    """An estimate's fields (``ESTIMATE_FIELDS``) JSON-safe: the tick record's and telemetry's
    ``estimate`` (:meth:`core.engine.telemetry.Telemetry._estimate_dict`), the one home of the
    rule: NaN and infinities None. ``u, v, w, r, phi, theta`` are the DVL's, the gyro's and the
    attitude's samples, which the estimator's intake takes only finite
    (``WallEstimator.on_dvl``, ``on_gyro``, ``on_attitude``; 0 without one), so they are not
    checked again here; the others are NaN without a fix or a depth, and the fix's age and the
    variances infinite without a fix. Also what the lockstep recorder's child rebuilds a tick's
    estimate with from the numbers the loop wrote (:mod:`core.recording.process`)."""
    x, psi, z, ydot = float(x), float(psi), float(z), float(ydot)
    age, var_x, var_psi = float(fix_age_s), float(var_x), float(var_psi)
    isfinite = math.isfinite
    return {"x": x if isfinite(x) else None, "psi": psi if isfinite(psi) else None,
            "z": z if isfinite(z) else None, "ydot": ydot if isfinite(ydot) else None,
            "u": float(u), "v": float(v), "w": float(w), "r": float(r),
            "phi": float(phi), "theta": float(theta),
            "fix_age_s": age if isfinite(age) else None,
            "var_x": var_x if isfinite(var_x) else None,
            "var_psi": var_psi if isfinite(var_psi) else None, "valid": bool(valid)}


def tick_record(mode: str, samples: tuple, estimate: dict | None, tau: list, errors: dict) -> dict:
    """The recorder's ``tick`` record (:meth:`core.engine.telemetry.Telemetry.tick_record`, and
    the lockstep recorder's child rebuilding it): mode, the tick's samples by device (``samples``:
    their counts in the order of ``SAMPLE_DEVICES``), the estimate (:func:`estimate_record`, or
    None), tau (4,), errors."""
    return {"mode": mode, "samples": dict(zip(SAMPLE_DEVICES, samples)), "estimate": estimate,
            "tau": tau, "errors": errors}


def json_float(v: Any) -> float | None:
    """A float JSON-safe: NaN and infinities None (None stays None)."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


#: a wall fix's fields its record is made of (``core.detect.detector.WallFix``'s names), in
#: the order :func:`fix_numbers` gives them; then its further lines' (``WallLine``'s) each
FIX_FIELDS = ("t", "x", "psi", "inliers", "inlier_ratio", "rms_m", "accepted", "reason", "method",
              "alternatives", "compute_ms", "extent", "end_seen", "nis", "points", "inlier_mask")
LINE_FIELDS = ("x", "psi", "inliers", "angle", "corner", "corner_s")
_fix_fields = operator.attrgetter(*FIX_FIELDS)
_line_fields = operator.attrgetter(*LINE_FIELDS)


def fix_numbers(fix: Any) -> tuple:
    """A wall fix's values its record is made of (:data:`FIX_FIELDS`, then a tuple of its
    further lines' :data:`LINE_FIELDS`): numbers, texts, tuples and arrays, no class of the
    detector's. What the lockstep recorder hands its child for a fix, which makes the record
    (:func:`fix_record_of`) where the loop would have (core.recording.process)."""
    return (*_fix_fields(fix), tuple(map(_line_fields, fix.others)))


def fix_dict(t: float, x: float, psi: float, inliers: int, inlier_ratio: float, rms_m: float,
             accepted: bool, reason: str, method: str, alternatives: dict, compute_ms: float,
             extent: tuple, end_seen: tuple, nis: float, others: tuple) -> dict:
    """A wall fix's fields JSON-safe (telemetry's ``fix``, the fix record's head): floats by
    :func:`json_float`, each further line (``others``: :data:`LINE_FIELDS` each) with its
    angle in degrees. The one home of the rule (``Telemetry._fix_dict``, :func:`fix_record_of`)."""
    f = json_float
    return {"t": f(t), "x": f(x), "psi": f(psi), "inliers": int(inliers),
            "inlier_ratio": f(inlier_ratio), "rms_m": f(rms_m),
            "accepted": bool(accepted), "reason": reason, "method": method,
            "alternatives": {m: [f(a[0]), f(a[1])] for m, a in alternatives.items()},
            "compute_ms": f(compute_ms), "extent": [f(extent[0]), f(extent[1])],
            "end_seen": [bool(end_seen[0]), bool(end_seen[1])], "nis": f(nis),
            "others": [{"x": f(lx), "psi": f(lpsi), "inliers": int(n),
                        "angle_deg": f(math.degrees(angle)), "corner": [f(corner[0]), f(corner[1])],
                        "corner_s": f(corner_s)} for lx, lpsi, n, angle, corner, corner_s in others]}


def fix_record_of(numbers: tuple) -> dict:
    """The recorder's ``fix`` record from a fix's :func:`fix_numbers`: :func:`fix_dict`'s fields
    and the first returns (m, 4 decimals) with their inlier flags."""
    *head, points, mask, others = numbers
    return {**fix_dict(*head, others), "points": np.round(points.astype(np.float64), 4),
            "points_inlier": mask}


def fix_record(fix: Any) -> dict:
    """The recorder's ``fix`` record of a wall fix (the engine's ``fix_record``): :func:`fix_record_of`
    its :func:`fix_numbers`."""
    return fix_record_of(fix_numbers(fix))


class EngineRecorder:
    """What the engine records to: the one interface of a recorder.

    The engine calls :meth:`write` for its journal (``mode``, ``alert``, ``command``; a runner
    adds ``header`` and ``summary``), :meth:`write_tick` at the end of every tick and
    :meth:`write_fix` for every wall fix. The tick and fix records are handed over as the
    engine's own values and a function that builds the record, so a recorder may build it
    where it likes: the MCAP recorder (:class:`core.recording.writer.McapRecorder`) in its
    writer thread, off the loop. This base builds them at once and gives them to
    :meth:`write`, all an in-memory recorder (a test's, a replay's) needs to define.
    """

    def write(self, kind: str, t: float, payload: dict | None = None) -> None:
        """One record of ``kind`` at core time ``t`` (s)."""
        raise NotImplementedError

    def write_tick(self, t: float, parts: tuple, to_record: Callable[..., dict]) -> None:
        """The tick's record, ``to_record(*parts)`` (``parts``: values the engine no longer changes)."""
        self.write("tick", t, to_record(*parts))

    def write_fix(self, fix: Any, to_record: Callable[[Any], dict]) -> None:
        """A wall fix (frozen) and ``to_record(fix)``, its record."""
        self.write("fix", fix.t, to_record(fix))


class FrameSelection:
    """Which of a poll's sonar frames a recorder keeps: every ``frame_every``-th (1 all, 0
    none; ``--record-frames``), each once it has a place (:meth:`_frame_place`). The one home
    of that rule: the MCAP writer's (:class:`core.recording.writer.McapRecorder`), the
    process recorder's (:class:`core.recording.process.ProcessRecorder`) and the live view's
    (:class:`core.foxglove_live.FoxgloveLive`) ``inputs``."""

    frame_every = 1
    _frame_n = 0     # frames seen, kept or not

    def _frame_place(self) -> bool:
        """A place for one more frame (taken: True), or none (the frame dropped, counted by
        the recorder: False). A recorder with no deadline waits for one here."""
        return True

    def kept_frames(self, samples: list) -> tuple[tuple, int, int]:
        """``samples`` as recorded, with the frames not kept left out: ``(kept, dropped,
        skipped)``, dropped for want of a place, skipped by ``frame_every``."""
        for s in samples:
            if type(s) is SonarFrame:
                break
        else:   # no frame (nearly every poll): as they are
            return tuple(samples), 0, 0
        keep, dropped, skipped = [], 0, 0
        for s in samples:
            if type(s) is SonarFrame:
                self._frame_n += 1
                if self.frame_every == 0 or (self._frame_n - 1) % self.frame_every:
                    skipped += 1
                    continue
                if not self._frame_place():
                    dropped += 1
                    continue
            keep.append(s)
        return tuple(keep), dropped, skipped


def frame_count(samples: Any) -> int:
    """How many sonar frames a poll's samples hold."""
    return list(map(type, samples)).count(SonarFrame)


def frames_in(item: tuple) -> int:
    """How many sonar frames a queued item holds (a poll's; any other none)."""
    return frame_count(item[3]) if item[0] == "poll" else 0


class TapLink:
    """A link whose polls and health the recorder keeps; everything else is the link's own."""

    def __init__(self, link: Any, recorder: Any) -> None:
        self._link = link
        self._rec = recorder
        self._t = 0.0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._link, name)

    @property
    def armed(self) -> bool:
        return self._link.armed

    def now(self) -> float:
        """The link's time; called as a tick begins, so it also notes when (for the writer:
        ``tick_began``)."""
        self._rec.tick_began()
        self._t = self._link.now()
        return self._t

    def _time(self) -> float:
        """The time a poll's and a health row's records take: the tick's, noted by :meth:`now`."""
        return self._t

    def poll(self) -> list:
        samples = self._link.poll()
        self._rec.inputs(self._t, samples, self._link.armed)
        return samples

    def health(self) -> dict:
        h = self._link.health()
        self._rec.health(self._time(), h)
        out = dict(h)
        row = self._rec.link_health()
        out[row.name] = row  # "recorder" (or "foxglove": the live view taps the link too)
        return out


# ------------------------------------------------- the configuration and state records

def _plain(obj: Any) -> Any:
    if is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _plain(getattr(obj, f.name)) for f in fields(obj)}
    return jsonable(obj)


def config_to_json(cfg: Any) -> dict:
    """An :class:`core.engine.EngineConfig` as JSON: every field as it is (psi_d in rad), the
    nominal model as its parameters (None = the reference figures)."""
    out = {}
    for f in fields(cfg):
        v = getattr(cfg, f.name)
        if f.name == "model":
            out["model"] = None if v is None else jsonable(v.params)
        else:
            out[f.name] = _plain(v)
    return out


def start_config(engine: Any, source: dict | None, anchor: tuple[int, float], lossless: bool) -> dict:
    """The ``/sonarservo/config`` message at the start but its last field, the software's
    version (``core.recording.writer.start_config`` adds it; the lockstep recorder's child
    does, :mod:`core.recording.child`: the loop's process does not import the writer): the
    engine's whole configuration, ``source`` (scenario or link file, seed), the clock
    (``anchor``: wall ns at core time t)."""
    wall_ns, t0 = anchor
    return {"reason": "start", "t": float(engine.t),
            "clock": {"log_time": ("ns since the epoch = wall_ns + (core time - t) * 1e9" if lossless
                                   else "ns since the epoch when the loop handed the message over"),
                      "wall_ns": wall_ns, "t": t0},
            "engine": config_to_json(engine.config),
            "params": engine._params_dict(), "source": jsonable(source or {})}


def start_state(engine: Any) -> dict | None:
    """The ``/sonarservo/state`` message at the start: the engine's whole state
    (:func:`core.engine.state.snapshot`), taken now, in the loop thread. None for an engine
    without one (a test's stand-in); a state that cannot be taken is said in an alert and the
    recording goes on without it (its replay then starts from the configuration)."""
    from core.engine.state import COMPONENTS, snapshot
    if not all(hasattr(engine, p.split(".")[0]) for p in COMPONENTS):
        return None
    try:
        return snapshot(engine).as_json()
    except Exception as exc:  # noqa: BLE001 - the recording itself must not fail on it
        alert = getattr(engine, "_alert", None)
        if alert is not None:
            alert("warning", f"recording: the engine's state at the start not recorded "
                             f"({type(exc).__name__}: {exc}): its replay starts from the configuration")
        return None


def config_change(kind: str, t: float, payload: dict | None, engine: Any) -> dict | None:
    """The configuration in force after an applied command that changes it (set, revert,
    save_defaults), as ``/sonarservo/config`` records it; None for any other record."""
    if kind != "command" or engine is None or not payload:
        return None
    ack = payload.get("ack") or {}
    if ack.get("ok") and ack.get("op") in ("set", "revert", "save_defaults"):
        return {"reason": f"command {ack.get('op')}", "t": float(t), "params": engine._params_dict()}
    return None
