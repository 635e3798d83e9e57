"""What the engine records to: :class:`EngineRecorder`, the one interface of a recorder
(re-exported as ``core.recording.EngineRecorder``), and :class:`FrameSelection`, which of a
poll's sonar frames a recorder keeps."""
from __future__ import annotations

import math
from typing import Any, Callable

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
