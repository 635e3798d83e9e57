"""Telemetry and the recorder's records: the snapshot, the tick and fix records, the wall
status a link reports, and the loop-timing statistics.
"""
from __future__ import annotations

import math
import operator
from collections import deque
from typing import Any

import numpy as np

from core.detect import WallFix
from core.fusion import Estimate
from core.messages import WallStatus
from core.jsonable import jsonable
from core.recording.base import (ESTIMATE_FIELDS, LINE_FIELDS, estimate_record, fix_dict,
                                 fix_record as _fix_record, json_float as _f,
                                 tick_record as _tick_record)

_estimate_fields = operator.attrgetter(*ESTIMATE_FIELDS)
#: a fix's fields of telemetry's ``fix`` (core.recording.base.fix_dict's, but the further lines)
_fix_head = operator.attrgetter("t", "x", "psi", "inliers", "inlier_ratio", "rms_m", "accepted",
                                "reason", "method", "alternatives", "compute_ms", "extent",
                                "end_seen", "nis")
_line_fields = operator.attrgetter(*LINE_FIELDS)


class Telemetry:
    """Telemetry and records (a part of :class:`core.engine.Engine`)."""

    def _report(self, report, t: float) -> None:
        """Hand the link this tick's :class:`WallStatus` (a failure is noted, never raised)."""
        fix = self.last_fix if self.last_fix is not None and self.last_fix.accepted else None

        def num(v: Any) -> float:
            return math.nan if v is None else float(v)

        e = self.errors
        try:
            report(WallStatus(
                t=t, mode=self.mode, reason=self.mode_reason,
                x=num(fix.x) if fix is not None else math.nan,
                x_var=(fix.rms_m ** 2 / fix.inliers) if fix is not None and fix.inliers else math.nan,
                quality=num(fix.inlier_ratio) if fix is not None else math.nan,
                e_x=num(e.get("e_x")), e_psi=math.radians(num(e.get("e_psi_deg"))),
                e_z=num(e.get("e_z")),
                alerts=tuple((a["t"], a["level"], a["text"]) for a in list(self.alerts)[-5:])))
        except Exception as exc:  # noqa: BLE001 - a display channel never stops the loop
            self._report_error = str(exc)

    @staticmethod
    def _estimate_dict(est: Estimate | None) -> dict | None:
        """The estimate JSON-safe (the tick record's and telemetry's ``estimate``): NaN and
        infinities None, by :func:`core.recording.base.estimate_record` (the rule's one home,
        which the lockstep recorder's child rebuilds a tick's estimate with)."""
        if est is None:
            return None
        return estimate_record(*_estimate_fields(est))

    @staticmethod
    def _fix_dict(fix: WallFix | None) -> dict | None:
        """The fix JSON-safe (telemetry's ``fix``): :func:`core.recording.base.fix_dict`."""
        if fix is None:
            return None
        return fix_dict(*_fix_head(fix), tuple(map(_line_fields, fix.others)))

    @classmethod
    def tick_record(cls, mode: str, samples: tuple, est: Estimate | None, tau: list, errors: dict) -> dict:
        """The recorder's ``tick`` record (:func:`core.recording.base.tick_record`): mode, the
        samples' counts by device (``samples``: in the order of ``SAMPLE_DEVICES``), estimate,
        tau (4,), errors."""
        return _tick_record(mode, samples, cls._estimate_dict(est), tau, errors)

    #: the recorder's ``fix`` record: the telemetry fields and the first returns (m, 4
    #: decimals) with their inlier flags (:func:`core.recording.base.fix_record`, its one
    #: home; the lockstep recorder's child makes it from the fix's numbers)
    fix_record = staticmethod(_fix_record)

    def telemetry(self) -> dict:
        """JSON-able snapshot of the engine (schema in docs/ARCHITECTURE.md and the module
        docstring); a quiet stretch under way made into its objects first (as ``snapshot``:
        ``Engine.end_stretch``), so a reader mid-stretch sees its last tick, not the last
        Python tick's."""
        end = getattr(self, "end_stretch", None)
        if end is not None:
            end()
        links = {}
        try:
            for name, h in self.link.health().items():
                links[name] = {"rate_hz": _f(h.rate_hz), "age_s": _f(h.age_s),
                               "decode_errors": int(h.decode_errors), "stale": bool(h.stale),
                               "connected": bool(h.connected), "detail": h.detail}
        except Exception as exc:
            links["link"] = {"rate_hz": None, "age_s": None, "decode_errors": 0, "stale": True,
                             "connected": False, "detail": f"health unavailable: {exc}"}
        truth = None
        if self._truth is not None:
            try:
                truth = self._truth()
            except Exception:
                truth = None
        tel = {
            "t": self.t, "mode": self.mode, "mode_reason": self.mode_reason, "armed": self.armed,
            "estimate": self._estimate_dict(self.estimate), "fix": self._fix_dict(self.last_fix),
            "setpoint": self.follower.setpoint.as_dict(), "gains": self.follower.gains.as_dict(),
            "detector": jsonable(self.detector.config.as_dict()),
            "errors": {k: _f(v) for k, v in self.errors.items()},
            "tau": [float(a) for a in self.tau], "tau_max": [float(a) for a in self.model.tau_max],
            "tau_i": [float(a) for a in self.tau_i],
            "saturated": [bool(s) for s in self.saturated],
            "loop": self.stats.summary(self.config.control_rate_hz),
            "links": links, "alerts": list(self.alerts), "frame_id": self.frame_id,
            "fixes_accepted": self.fixes_accepted, "fixes_rejected": self.fixes_rejected,
            "depth_refused": self.fusion.depth_refused,
            "truth": truth, "consistency": {k: (_f(v) if isinstance(v, float) else v)
                                            for k, v in self.consistency.summary().items()},
            "situation": self.situation(), "tuning": self.tuning.telemetry(),
        }
        ident = self.ident_status()
        if ident is not None:   # only once a manoeuvre was started since arming
            tel["ident"] = ident
        held = self.ydot_d_in_force   # the along-wall speed a mode holds in place of ydot_d
        if tel["armed"] and held is not None and abs(held - self.follower.setpoint.ydot_d) > 1e-9:
            # only then (WALL END's speed, 0 in station keeping), m/s: the recorded layout stays
            tel["ydot_d_in_force"] = _f(held)
        if not tel["armed"] and self.link.armed:   # only then: the recorded layout stays the schema
            tel["vehicle_armed"] = True            # armed by another station (DISARMED)
        if self.sonar_beams:
            # a Ping360's beams, sweeps and sector (core.engine.scanning); only once beams came:
            # an imaging-sonar core's telemetry is as it was
            tel["sonar_beams"] = self.scan_status()
            tel["sweep"] = self.sweep_trace.telemetry()   # the last beams, for the console's fan
        return tel


class _Stats:
    """Rolling loop-timing statistics (last ``n`` ticks).

    ``wall_period`` is measured on the wall clock (monotonic) between consecutive thrust
    commands, so a stall anywhere in the loop (commands, recording, the scheduler) shows;
    ``period`` is the same interval in link time (on the simulator always the nominal period),
    ``compute`` the wall time of the tick itself; a tick computing longer than ``period_s``
    (s, the control period) is an overrun.
    """

    def __init__(self, n: int = 500, period_s: float = 0.02) -> None:
        self.period_s = float(period_s)
        self.period = deque(maxlen=n)
        self.wall_period = deque(maxlen=n)
        self.compute = deque(maxlen=n)
        self.overruns = 0

    def summary(self, rate_hz: float) -> dict[str, float]:
        lp = np.asarray(self.period) * 1e3 if self.period else np.zeros(1)
        p = np.asarray(self.wall_period) * 1e3 if self.wall_period else lp
        c = np.asarray(self.compute) * 1e3 if self.compute else np.zeros(1)
        link_mean = float(lp.mean())
        return {"rate_hz": (1e3 / link_mean) if link_mean > 0 else float(rate_hz),  # link time
                "period_ms_mean": float(p.mean()), "period_ms_p99": float(np.percentile(p, 99)),
                "period_ms_max": float(p.max()), "link_period_ms_mean": link_mean,
                "link_period_ms_p99": float(np.percentile(lp, 99)),
                "link_period_ms_max": float(lp.max()), "compute_ms_mean": float(c.mean()),
                "compute_ms_p99": float(np.percentile(c, 99)), "compute_ms_max": float(c.max()),
                "overruns": int(self.overruns)}


_isfinite = math.isfinite


def _finite(v: Any) -> float:
    """``v`` as a float, 0 when it is not a finite number."""
    try:
        v = float(v)
    except (TypeError, ValueError):
        return 0.0
    return v if _isfinite(v) else 0.0

