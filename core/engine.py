"""The core's control engine: one fixed-rate tick = intake, detection, fusion, control, thrust.

Modes (``Engine.mode``, with ``mode_reason`` naming why it last changed)
----------------------------------------------------------------------
DISARMED   link disarmed. Zero thrust, always.
SEARCHING  armed, no credible wall yet (no accepted fix since arming): *station keeping* --
           depth held by the heave row of eq. 8, surge/sway desired velocity zero, yaw rate
           held at zero (or ``search_yaw_rate_deg_s`` if set).
SERVOING   armed with a credible wall: eqs. 7 and 8 on the fused estimate.
LOST WALL  armed, no accepted fix for ``lost_wall_timeout_s``: same station keeping as
           SEARCHING (hold depth, zero surge/sway, hold yaw or slow yaw search), never
           steering on a stale wall estimate. Back to SERVOING on the next accepted fix.
FAILSAFE   navigation stale (DVL, gyro or depth older than ``nav_stale_timeout_s``), a link
           disconnected for ``link_down_timeout_s``, or the ``stop`` command. Zero thrust.
           Latched: it is left only by ``arm`` (which re-checks the navigation) or ``disarm``.
           ``stop`` also disarms the link.

Telemetry units: the ``estimate`` block is SI (psi, phi, theta in rad), as the estimator
produces it; operator-facing angles carry ``_deg`` (``setpoint.psi_d_deg``,
``errors.e_psi_deg``, ``truth.psi_deg``). ``errors.e_x`` is the distance error ``x - x_d``
(positive = too far from the wall), ``e_z = z - z_d``, ``e_ydot = ydot - ydot_d``.

The engine imports neither Textual nor the simulator.
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from core.control import (GAIN_BOUNDS, SETPOINT_BOUNDS, Gains, NominalModel, Setpoint,
                          WallFollower, _bounded, dynamic_control, integral_force_at_co,
                          kinematic_control, saturate)
from core.detect import DetectorConfig, WallDetector, WallFix
from core.fossen import SONAR_LEVER_ARM
from core.fusion import Estimate, WallEstimator
from core.link import Link
from core.messages import (AttitudeSample, AutopilotState, AutopilotText, DepthSample, DvlSample,
                           GyroSample, SonarFrame, WallStatus)
from core.recorder import jsonable

DISARMED, SEARCHING, SERVOING, LOST_WALL, FAILSAFE = ("DISARMED", "SEARCHING", "SERVOING",
                                                      "LOST WALL", "FAILSAFE")
MODES = (DISARMED, SEARCHING, SERVOING, LOST_WALL, FAILSAFE)
DETECTOR_KEYS = ("threshold", "min_range_m", "ransac_tol_m", "ransac_iters", "min_inliers",
                 "fit", "smooth_px")
SETPOINT_KEYS = tuple(SETPOINT_BOUNDS)
GAIN_KEYS = tuple(GAIN_BOUNDS)
NAV_DEVICES = ("dvl", "gyro", "depth")
HEALTH_CHECK_S = 0.25  # link health (connected flags) is polled at 4 Hz, not every tick


@dataclass(frozen=True, slots=True)
class EngineConfig:
    """Engine settings (SI; validated).

    Attributes
    ----------
    control_rate_hz : float
        Control tick rate, Hz, in [1, 500] (default 50).
    lost_wall_timeout_s : float
        No accepted fix for this long while servoing -> LOST WALL, s (default 3.0 = 6 sonar
        periods at 2 Hz).
    nav_stale_timeout_s : float
        DVL, gyro or depth older than this -> FAILSAFE, s (default 1.0).
    link_down_timeout_s : float
        A device link reporting ``connected = False`` for this long -> FAILSAFE, s (default 0.5).
    search_yaw_rate_deg_s : float
        Yaw rate commanded in SEARCHING / LOST WALL, deg/s; 0 = hold heading (default).
    saturation_alert_s : float
        Saturation lasting this long raises an alert, s (default 2.0).
    setpoint, gains, detector : initial values (also the ``revert`` target until
        ``save_defaults``).
    model : NominalModel or None
        The controller's nominal model; None = the reference figures (docs/VEHICLE.md §2).
    lever_arm : (3,) sonar position from CO, m.
    """

    control_rate_hz: float = 50.0
    lost_wall_timeout_s: float = 3.0
    nav_stale_timeout_s: float = 1.0
    link_down_timeout_s: float = 0.5
    search_yaw_rate_deg_s: float = 0.0
    saturation_alert_s: float = 2.0
    setpoint: Setpoint = field(default_factory=Setpoint)
    gains: Gains = field(default_factory=Gains)
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    model: NominalModel | None = None
    lever_arm: tuple[float, float, float] = SONAR_LEVER_ARM

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "control_rate_hz", _bounded("control_rate_hz", self.control_rate_hz, 1.0, 500.0, unit="Hz"))
        s(self, "lost_wall_timeout_s", _bounded("lost_wall_timeout_s", self.lost_wall_timeout_s, 0.0, 600.0, True, "s"))
        s(self, "nav_stale_timeout_s", _bounded("nav_stale_timeout_s", self.nav_stale_timeout_s, 0.0, 600.0, True, "s"))
        s(self, "link_down_timeout_s", _bounded("link_down_timeout_s", self.link_down_timeout_s, 0.0, 600.0, unit="s"))
        s(self, "search_yaw_rate_deg_s", _bounded("search_yaw_rate_deg_s", self.search_yaw_rate_deg_s, -30.0, 30.0, unit="deg/s"))
        s(self, "saturation_alert_s", _bounded("saturation_alert_s", self.saturation_alert_s, 0.0, 600.0, unit="s"))
        for name, typ in (("setpoint", Setpoint), ("gains", Gains), ("detector", DetectorConfig)):
            if not isinstance(getattr(self, name), typ):
                raise ValueError(f"{name}: expected a {typ.__name__}, got {type(getattr(self, name)).__name__}")

    @property
    def period_s(self) -> float:
        return 1.0 / self.control_rate_hz


class _Stats:
    """Rolling loop-timing statistics (last ``n`` ticks).

    ``wall_period`` is measured on the wall clock (monotonic) between consecutive thrust
    commands, so a stall anywhere in the loop (commands, recording, the scheduler) shows;
    ``period`` is the same interval in link time (on the simulator always the nominal period),
    ``compute`` the wall time of the tick itself.
    """

    def __init__(self, n: int = 500) -> None:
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


def _f(v: Any) -> Any:
    """JSON-safe float (NaN/inf -> None)."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


class Engine:
    """The fixed-rate control engine.

    Parameters
    ----------
    link : Link
        Simulated or hardware vehicle link.
    config : EngineConfig
    truth : callable or None
        Simulator only: returns ``{"x", "psi_deg", "z"}`` (true wall distance of the sonar,
        wall-relative yaw in degrees, depth) for display and scoring; never used for control.
    recorder : object with ``write(kind, t, payload)`` or None
    wall_clock : callable
        Monotonic wall clock, s, for the loop-timing statistics (``time.monotonic``).
    """

    def __init__(self, link: Link, config: EngineConfig | None = None,
                 truth: Callable[[], dict | None] | None = None, recorder: Any = None,
                 wall_clock: Callable[[], float] = time.monotonic) -> None:
        self.link = link
        self._wall_clock = wall_clock
        self.config = config or EngineConfig()
        self._truth = truth
        self.recorder = recorder
        cfg = self.config
        self.model = cfg.model or NominalModel.from_params()
        self.follower = WallFollower(self.model, cfg.gains, cfg.setpoint, cfg.lever_arm)
        self.detector = WallDetector(cfg.detector)
        self.fusion = WallEstimator(cfg.lever_arm)
        self._defaults = (cfg.setpoint, cfg.gains, cfg.detector)
        self.mode = DISARMED
        self.mode_reason = "start"
        self._failsafe_latched = False
        self._fix_since_arm = False
        self.alerts: deque[dict] = deque(maxlen=50)
        self.stats = _Stats()
        self._last_tick_t: float | None = None
        self.t = float(link.now())
        self.estimate: Estimate | None = None
        self.last_fix: WallFix | None = None
        self._frame: tuple[int, SonarFrame, WallFix] | None = None
        self.frame_id = 0
        self.fixes_accepted = 0
        self.fixes_rejected = 0
        self.tau = np.zeros(4)
        #: time.monotonic() when the last thrust command went to the link (wall-clock timing)
        self.sent_monotonic: float | None = None
        self.tau_raw = np.zeros(4)
        self.saturated = np.zeros(4, bool)
        #: integral force of the last tick, {I} (into the wall, along it, down), at CO, N
        self.tau_i = np.zeros(3)
        self._sat_since: float | None = None
        self._sat_alerted = False
        self.errors = {"e_x": None, "e_psi_deg": None, "e_z": None, "e_ydot": None}
        self._nav_t: dict[str, float] = {}
        self._down_since: dict[str, float] = {}
        self._stale_alerted: set[str] = set()
        self._autopilot: AutopilotState | None = None
        self._armed_t: float | None = None
        self._health_t = -math.inf
        # start the estimator's history at the link's current time, so that a frame captured
        # before the first tick (e.g. at t = 0, delivered after the sonar latency) can be used
        self.estimate = self.fusion.propagate(self.t)
        self._samples_tick = {"dvl": 0, "gyro": 0, "attitude": 0, "depth": 0, "sonar": 0}

    # ----------------------------------------------------------------------------------------
    # helpers
    def _alert(self, level: str, text: str) -> None:
        self.alerts.append({"t": self.t, "level": level, "text": text})
        if self.recorder is not None:
            self.recorder.write("alert", self.t, {"level": level, "text": text})

    def _set_mode(self, mode: str, reason: str) -> None:
        if mode == self.mode and reason == self.mode_reason:
            return
        old = self.mode
        self.mode, self.mode_reason = mode, reason
        if self.recorder is not None:
            self.recorder.write("mode", self.t, {"from": old, "to": mode, "reason": reason})
        if mode == FAILSAFE and old != FAILSAFE:
            self._alert("alarm", f"FAILSAFE: {reason}")
        elif mode == LOST_WALL and old != LOST_WALL:
            self._alert("warning", f"wall lost: {reason}")

    @property
    def armed(self) -> bool:
        return bool(self.link.armed)

    def latest_frame(self) -> tuple[int, SonarFrame, WallFix] | None:
        """(frame_id, SonarFrame, WallFix) of the latest frame processed, or None."""
        return self._frame

    # ----------------------------------------------------------------------------------------
    # the tick
    def tick(self) -> np.ndarray:
        """One control period: poll, fuse, detect, control, send thrust. Returns tau (4,)."""
        c0 = time.perf_counter()
        try:
            t = float(self.link.now())
        except Exception:
            t = self.t
        if self._last_tick_t is not None:
            self.stats.period.append(t - self._last_tick_t)
        self._last_tick_t = t
        self.t = t
        counts = {"dvl": 0, "gyro": 0, "attitude": 0, "depth": 0, "sonar": 0}
        frames: list[SonarFrame] = []
        try:
            samples = self.link.poll()
        except Exception as exc:
            samples = []
            self._link_error(f"poll failed: {exc}")
        fu, nav_t = self.fusion, self._nav_t
        for s in samples:
            typ = type(s)
            if typ is GyroSample:
                fu.on_gyro(s)
                counts["gyro"] += 1
                if s.valid:
                    nav_t["gyro"] = s.t
            elif typ is AttitudeSample:
                fu.on_attitude(s)
                counts["attitude"] += 1
            elif typ is DvlSample:
                fu.on_dvl(s)
                counts["dvl"] += 1
                if s.valid:
                    nav_t["dvl"] = s.t
            elif typ is DepthSample:
                fu.on_depth(s)
                counts["depth"] += 1
                nav_t["depth"] = s.t
            elif typ is SonarFrame:
                frames.append(s)
                counts["sonar"] += 1
            elif typ is AutopilotState:
                self._autopilot = s
            elif typ is AutopilotText:  # the autopilot's STATUSTEXT: a refusal, a failsafe
                self._alert(s.level, f"autopilot: {s.text}")
        self._samples_tick = counts
        est = self.fusion.propagate(t)
        self.estimate = est
        self._update_mode(t, est)
        tau = self._control(est)
        if not self.link.armed or self.mode in (DISARMED, FAILSAFE):
            tau = np.zeros(4)  # disarmed (or failsafe) always means zero thrust
        elif not np.isfinite(tau).all():
            self._alert("alarm", f"non-finite thrust {tau.tolist()} replaced by zero")
            tau = np.zeros(4)
        self.tau = tau
        try:
            self.link.send_tau(tau)
        except Exception as exc:
            self._link_error(f"send_tau failed: {exc}")
        sent = self._wall_clock()
        if self.sent_monotonic is not None:
            self.stats.wall_period.append(sent - self.sent_monotonic)
        self.sent_monotonic = sent
        # Detection runs after the thrust command is out, so the slow, variable part of a
        # frame tick never delays actuation. The fix is folded in at its capture time
        # (fusion replays the ticks since), so the next tick's estimate is the same as if it
        # had been applied before this tick's control, one period later.
        for fr in frames:
            self._process_frame(fr)
        self._saturation_alert(t)
        comp = time.perf_counter() - c0
        self.stats.compute.append(comp)
        if comp > self.config.period_s:
            self.stats.overruns += 1
        if self.recorder is not None:
            self.recorder.write("tick", t, {"mode": self.mode, "samples": counts,
                                            "estimate": self._estimate_dict(est),
                                            "tau": tau.tolist(), "errors": dict(self.errors)})
        report = getattr(self.link, "report", None)
        if report is not None:  # optional Link method: the wall state for a ground station
            self._report(report, t)
        return tau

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

    def _link_error(self, text: str) -> None:
        """A link call raised: failsafe (zero thrust, try to disarm), keep the loop running."""
        self.tau = np.zeros(4)
        if not self._failsafe_latched or self.mode != FAILSAFE:
            self._failsafe_latched = True
            self._set_mode(FAILSAFE, f"link error: {text}")
        try:
            self.link.disarm()
        except Exception:
            pass

    def note_overrun(self) -> None:
        """Called by a real-time driver that missed a deadline."""
        self.stats.overruns += 1

    def _process_frame(self, fr: SonarFrame) -> None:
        pred = self.fusion.predicted_at(fr.t)
        if pred is not None:
            px, ppsi = float(pred[0]), float(pred[1])
            pred = (px, ppsi) if math.isfinite(px) and math.isfinite(ppsi) else None
        try:
            fix = self.detector.detect(fr, pred)
        except ValueError as exc:  # malformed frame (shape, dtype, bearings): reject, go on
            self.fixes_rejected += 1
            self._alert("warning", f"sonar frame at {fr.t:.2f} s rejected: {exc}")
            return
        applied = self.fusion.on_fix(fix) if fix.accepted else False
        self.last_fix = fix
        self.frame_id += 1
        self._frame = (self.frame_id, fr, fix)
        if fix.accepted and not applied:
            # the detector believed it but the estimator could not use it (e.g. captured
            # before its history): it counts as rejected, with the estimator's reason
            self._alert("info", f"fix at {fix.t:.2f} s not applied: {self.fusion.last_refusal}")
        if applied:
            self.fixes_accepted += 1
            if self.link.armed:
                self._fix_since_arm = True
        else:
            self.fixes_rejected += 1
        if self.recorder is not None:
            # the record keeps the first returns the fit saw (telemetry does not: frames do)
            self.recorder.write("fix", fix.t, {**self._fix_dict(fix),
                                               "points": np.round(fix.points.astype(np.float64), 4),
                                               "points_inlier": fix.inlier_mask})

    def _nav_problem(self, t: float) -> str | None:
        for dev in NAV_DEVICES:
            last = self._nav_t.get(dev)
            # ages count from arming at the earliest: a link just armed has had no time to speak
            ref = last if last is not None else self._armed_t
            if last is not None and self._armed_t is not None:
                ref = max(last, self._armed_t)
            age = math.inf if ref is None else t - ref
            if age > self.config.nav_stale_timeout_s:
                if dev not in self._stale_alerted:
                    self._stale_alerted.add(dev)
                    self._alert("warning", f"{dev} stale ({age:.2f} s)" if last is not None else f"no {dev} data")
                return f"navigation stale: {dev} " + (f"{age:.2f} s old" if last is not None else "never received")
            self._stale_alerted.discard(dev)
        return None

    def _link_problem(self, t: float) -> str | None:
        try:
            health = self.link.health()
        except Exception as exc:  # a broken link must not stop the loop
            return f"link health unavailable: {exc}"
        for name, h in health.items():
            key = f"link:{name}"
            if h.stale and key not in self._stale_alerted and math.isfinite(h.age_s):
                self._stale_alerted.add(key)
                self._alert("warning", f"{name} stale ({h.age_s:.2f} s since last sample)")
            elif not h.stale:
                self._stale_alerted.discard(key)
            if not h.connected:
                since = self._down_since.setdefault(name, t)
                if t - since >= self.config.link_down_timeout_s:
                    return f"link down: {name}" + (f" ({h.detail})" if h.detail else "")
            else:
                self._down_since.pop(name, None)
        return None

    def _update_mode(self, t: float, est: Estimate) -> None:
        link_problem = None
        if t - self._health_t >= HEALTH_CHECK_S:  # also while disarmed: stale alerts
            self._health_t = t
            link_problem = self._link_problem(t)
        if not self.link.armed:
            # a latched failsafe (stop, link error) stays visible while the link is disarmed
            if self.mode != DISARMED and not self._failsafe_latched:
                self._set_mode(DISARMED, "link disarmed")
            self._fix_since_arm = False
            return
        if self._failsafe_latched:
            return
        problem = self._nav_problem(t) or link_problem
        if problem:
            self._failsafe_latched = True
            self._set_mode(FAILSAFE, problem)
            return
        age = self.fusion.fix_age(t)
        credible = bool(est.valid) and age <= self.config.lost_wall_timeout_s
        if self.mode in (DISARMED, SEARCHING):
            if credible and self._fix_since_arm:
                self._set_mode(SERVOING, "wall acquired")
            elif self.mode == DISARMED:
                self._set_mode(SEARCHING, "armed, no wall fix yet")
        elif self.mode == SERVOING:
            if not credible:
                why = (f"no accepted fix for {age:.1f} s" if age > self.config.lost_wall_timeout_s
                       else f"estimate invalid: {getattr(est, 'status', 'invalid')}")
                self._set_mode(LOST_WALL, why)
        elif self.mode == LOST_WALL:
            if credible and age < self.config.lost_wall_timeout_s:
                self._set_mode(SERVOING, "wall reacquired")

    def _control(self, est: Estimate) -> np.ndarray:
        if self.mode == SERVOING:
            out = self.follower.step(est.x, est.psi, est.z, est.phi, est.theta, est.u, est.v,
                                     est.w, est.r, dt=self.config.period_s)
            self.tau_raw, self.saturated, self.tau_i = out.tau_raw, out.saturated, out.tau_i
            self.errors = {"e_x": out.e_x, "e_psi_deg": math.degrees(out.e_psi), "e_z": out.e_z,
                           "e_ydot": out.e_ydot}
            return out.tau
        if self.mode in (SEARCHING, LOST_WALL):
            return self._station_keep(est)
        self.tau_raw, self.saturated = np.zeros(4), np.zeros(4, bool)
        self.errors = {"e_x": None, "e_psi_deg": None, "e_z": None, "e_ydot": None}
        self.follower.reset_integral()  # disarmed or failsafe: integral action starts over
        self.tau_i = np.zeros(3)
        return np.zeros(4)

    def _station_keep(self, est: Estimate) -> np.ndarray:
        """SEARCHING / LOST WALL: hold depth (heave rows of eqs. 7-8, with the depth
        integrator, which keeps running: depth does not need the wall), zero surge and sway
        velocity, yaw rate zero or the search rate; no wall terms (their integrators hold)."""
        sp, g = self.follower.setpoint, self.follower.gains
        z = est.z if est.z is not None and math.isfinite(est.z) else sp.z_d
        phi = est.phi if math.isfinite(est.phi) else 0.0
        theta = est.theta if math.isfinite(est.theta) else 0.0
        e_z = z - sp.z_d
        (_, _, w_d), _ = kinematic_control(0.0, e_z, 0.0, phi, theta, 0.0, 0.0, g)  # eq. 7's heave
        r_d = math.radians(self.config.search_yaw_rate_deg_s)
        nu = np.array([_finite(est.u), _finite(est.v), _finite(est.w), 0.0, 0.0, _finite(est.r)])
        tau_raw = dynamic_control(np.array([0.0, 0.0, w_d, r_d]), np.zeros(4), nu, phi, theta, 0.0,
                                  0.0, e_z, 0.0, self.model, g, self.follower.lever_arm)
        fz = float(self.follower.integral_force[2])  # a world-frame (down) force: J1^T [0, 0, fz]
        tau_raw = tau_raw + integral_force_at_co(np.array([0.0, 0.0, fz]), phi, theta, 0.0)
        tau, sat = saturate(tau_raw, self.model.tau_max)
        self.follower.note_saturation(sat)
        self.follower.integrate((0.0, 0.0, e_z), self.config.period_s, axes=(False, False, True))
        self.tau_i = np.array([0.0, 0.0, fz])
        self.tau_raw, self.saturated = tau_raw, sat
        self.errors = {"e_x": None, "e_psi_deg": None, "e_z": e_z, "e_ydot": None}
        return tau

    def _saturation_alert(self, t: float) -> None:
        if True in self.saturated.tolist() and self.link.armed:
            if self._sat_since is None:
                self._sat_since = t
            if not self._sat_alerted and t - self._sat_since >= self.config.saturation_alert_s:
                self._sat_alerted = True
                axes = ",".join(n for n, s in zip("XYZN", self.saturated) if s)
                self._alert("warning", f"thrust saturated ({axes}) for {t - self._sat_since:.1f} s")
        else:
            self._sat_since = None
            self._sat_alerted = False

    # ----------------------------------------------------------------------------------------
    # commands
    def command(self, cmd: dict) -> dict:
        """Apply one operator command; returns an ack stating what was applied.

        ``{"op": "set", "key": K, "value": V}`` (K a setpoint, gain or detector key), or
        ``{"op": "set", "values": {K: V, ...}}`` (all applied or none), ``arm``, ``disarm``,
        ``stop``, ``revert`` (setpoint, gains, detector back to the defaults), and
        ``save_defaults`` with ``path`` (writes them as TOML; they become the defaults).
        """
        ack = self._command(cmd)
        if self.recorder is not None:
            self.recorder.write("command", self.t, {"command": jsonable(cmd), "ack": ack})
        return ack

    def _command(self, cmd: Any) -> dict:
        if not isinstance(cmd, dict):
            return {"ok": False, "error": f"command must be a dict, got {type(cmd).__name__}"}
        op = cmd.get("op")
        if op == "set":
            if "values" in cmd:
                values = cmd["values"]
                if not isinstance(values, dict) or not values:
                    return {"ok": False, "op": "set", "error": "values: expected a non-empty dict"}
                try:
                    applied = self._apply_set(values)
                except ValueError as exc:
                    return {"ok": False, "op": "set", "error": str(exc)}
                return {"ok": True, "op": "set", "applied": applied}
            if "key" not in cmd or "value" not in cmd:
                return {"ok": False, "op": "set", "error": "set needs 'key' and 'value'"}
            key = cmd["key"]
            try:
                applied = self._apply_set({key: cmd["value"]})
            except ValueError as exc:
                return {"ok": False, "op": "set", "key": key, "error": str(exc)}
            return {"ok": True, "op": "set", "key": key, "applied": applied[key]}
        if op == "arm":
            if self._failsafe_latched:
                problem = self._nav_problem(self.t) or self._link_problem(self.t)
                if problem:
                    return {"ok": False, "op": "arm", "error": f"cannot arm: {problem}"}
            try:
                self.link.arm()
            except Exception as exc:
                return {"ok": False, "op": "arm", "error": f"link refused arm: {exc}"}
            self._failsafe_latched = False
            self._fix_since_arm = False
            self._armed_t = self.t
            self.detector.reset()
            self._set_mode(SEARCHING, "armed by operator")
            return {"ok": True, "op": "arm", "applied": {"armed": bool(self.link.armed), "mode": self.mode}}
        if op == "disarm":
            self.link.disarm()
            self.link.send_tau(np.zeros(4))
            self._failsafe_latched = False
            self._set_mode(DISARMED, "disarmed by operator")
            return {"ok": True, "op": "disarm", "applied": {"armed": bool(self.link.armed), "mode": self.mode}}
        if op == "stop":
            self.link.send_tau(np.zeros(4))
            self.link.disarm()
            self.tau = np.zeros(4)
            self._failsafe_latched = True
            self._set_mode(FAILSAFE, "stop command")
            return {"ok": True, "op": "stop", "applied": {"armed": bool(self.link.armed), "mode": self.mode}}
        if op == "revert":
            sp, g, det = self._defaults
            self.follower.setpoint, self.follower.gains = sp, g
            self.detector.update(**det.as_dict())
            return {"ok": True, "op": "revert", "applied": self._params_dict()}
        if op == "save_defaults":
            path = cmd.get("path")
            if not isinstance(path, str) or not path:
                return {"ok": False, "op": "save_defaults", "error": "path: expected a file path string"}
            try:
                Path(path).write_text(self._defaults_toml())
            except OSError as exc:
                return {"ok": False, "op": "save_defaults", "error": f"path: cannot write {path!r}: {exc}"}
            self._defaults = (self.follower.setpoint, self.follower.gains, self.detector.config)
            return {"ok": True, "op": "save_defaults", "applied": {"path": path, **self._params_dict()}}
        return {"ok": False, "op": op, "error": f"op: unknown operation {op!r}; known: set, arm, disarm, stop, revert, save_defaults"}

    def _apply_set(self, values: dict) -> dict:
        """Validate every key first, then apply all (nothing half-applied)."""
        sp, g = self.follower.setpoint, self.follower.gains
        gain_changes, det_changes = {}, {}
        for key, value in values.items():
            if key in SETPOINT_KEYS:
                sp = sp.with_key(key, value)
            elif key in GAIN_KEYS:
                gain_changes[key] = value
            elif key in DETECTOR_KEYS:
                det_changes[key] = value
            else:
                known = ", ".join(SETPOINT_KEYS + GAIN_KEYS + DETECTOR_KEYS)
                raise ValueError(f"{key}: unknown key; known: {known}")
        g = g.replace(**gain_changes) if gain_changes else g
        det = self.detector.config.replace(**det_changes) if det_changes else None
        # all validated: apply
        self.follower.setpoint, self.follower.gains = sp, g
        if det is not None:
            self.detector.update(**det_changes)
        applied = {}
        for key in values:
            if key in SETPOINT_KEYS:
                applied[key] = sp.as_dict()[key]
            elif key in GAIN_KEYS:
                applied[key] = getattr(g, key)
            else:
                applied[key] = getattr(self.detector.config, key)
        return applied

    def _params_dict(self) -> dict:
        return {"setpoint": self.follower.setpoint.as_dict(), "gains": self.follower.gains.as_dict(),
                "detector": jsonable(self.detector.config.as_dict())}

    def _defaults_toml(self) -> str:
        lines = ["# sonarservo defaults saved by the engine", "[setpoint]"]
        lines += [f"{k} = {v!r}" for k, v in self.follower.setpoint.as_dict().items()]
        lines += ["", "[gains]"] + [f"{k} = {v!r}" for k, v in self.follower.gains.as_dict().items()]
        lines += ["", "[detector]"]
        for k, v in self.detector.config.as_dict().items():
            if v is None:
                continue
            lines.append(f'{k} = "{v}"' if isinstance(v, str) else f"{k} = {v!r}")
        return "\n".join(lines) + "\n"

    # ----------------------------------------------------------------------------------------
    # telemetry
    @staticmethod
    def _estimate_dict(est: Estimate | None) -> dict | None:
        if est is None:
            return None
        keys = ("x", "psi", "z", "ydot", "u", "v", "w", "r", "phi", "theta", "fix_age_s")
        d = {k: _f(getattr(est, k, math.nan)) for k in keys}
        d["valid"] = bool(est.valid)
        return d

    @staticmethod
    def _fix_dict(fix: WallFix | None) -> dict | None:
        if fix is None:
            return None
        alt = {m: [_f(a[0]), _f(a[1])] for m, a in fix.alternatives.items()}
        return {"t": _f(fix.t), "x": _f(fix.x), "psi": _f(fix.psi), "inliers": int(fix.inliers),
                "inlier_ratio": _f(fix.inlier_ratio), "rms_m": _f(fix.rms_m),
                "accepted": bool(fix.accepted), "reason": fix.reason, "method": fix.method,
                "alternatives": alt, "compute_ms": _f(fix.compute_ms)}

    def telemetry(self) -> dict:
        """JSON-able snapshot of the engine (schema in docs/ARCHITECTURE.md and the module docstring)."""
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
        return {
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
            "truth": truth,
        }


def _finite(v: Any) -> float:
    try:
        v = float(v)
    except (TypeError, ValueError):
        return 0.0
    return v if math.isfinite(v) else 0.0


