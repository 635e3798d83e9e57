"""Wall following with a scanning sonar (a Ping360's :class:`core.messages.SonarBeam`).

Every tick the engine plans the sector the head is to sweep (:class:`core.detect.scan.ScanPlanner`
from the mode and the estimate) and hands it to the link (its optional ``set_sonar_scan``:
the Ping360 driver turns it into transducer requests, the simulated head sweeps it), and
dead-reckons its planar pose (:class:`core.detect.scan.Odometry`) for the de-skew.

Each beam that comes: its first return (:func:`core.detect.scan.first_return`), and with
``scan.fix = "beam"`` the per-beam update of the estimate (:class:`core.fusion.BeamUpdater`).
A sweep ends where the head turns back at the sector's edge (or after three sweep periods):
its returns, de-skewed to the last beam's time (``"naive"``: left where each was taken and
stamped at the sweep's middle), are fitted as one frame's first returns are
(:meth:`core.detect.WallDetector.detect_points`, RANSAC, with ``scan.min_points`` inliers; the
wall's ends judged on each beam's own ray from where the head was, past
:func:`core.detect.scan.end_beams` beams),
and the fix goes the way an imaging frame's goes (:meth:`Engine._take_fix`): the wall's end,
a corner, the innovation gate, the estimate restarted on it. With ``"beam"`` the sweep's fix
reads the situation only, and restarts the estimate only when the beams have not kept it
(no per-beam update for a sweep period: searching, or after a lost wall), or when it disputes
the estimate they keep (re-acquired against it, or refused for disagreeing with it alone:
:meth:`Scanning._sweep_disputes`; the per-beam gate alone would lock the sonar out of a wrong
estimate). Sweeps refused by the
innovation gate alone, ``reacquire_frames`` in a row and agreeing with each other, are taken
without the prediction (:meth:`Scanning._reacquire`).

The mode machine's thresholds are times, so they mean with sweeps what they mean with frames:
WALL END's ``wall_end_seen_s`` and ``wall_end_clear_s`` (0.9 s: 3 frames in a row of the 2 Hz
imaging sonar) on the sweeps' fix times (each the sweep's last beam, de-skewed to it; its middle
for ``"naive"``), whatever a sweep's length (its sector and step); LOST WALL's
``lost_wall_timeout_s`` and the failsafe ladder's as before (a per-beam update counts as a fix
for the fix's age). Only the detector's re-acquisition (``reacquire_frames``) counts sweeps.
"""
from __future__ import annotations

import math

import numpy as np

from core.detect.gating import innovation_run
from core.detect.scan import (GRAD, Odometry, Return, ScanPlan, ScanPlanner, beam_origins, deskew,
                              end_beams, first_return, nearest_edge, sweep_time_s)
from core.fossen import wrap
from core.fusion import BeamUpdater
from core.limits import BEAM_LEAD_S, OutOfBounds, check_sonar_beam
from core.modes import CORNER, FAILSAFE, SERVOING, TOO_NEAR, WALL_END
from core.engine.config import COMPARISON_REJECTIONS, WALL_END_HYSTERESIS_M
from core.engine.sweep import SweepTrace

#: modes whose sweep is the narrow one about the wall normal
_SERVO_MODES = (SERVOING, WALL_END, CORNER)


class Scanning:
    """The scanning sonar's part of :class:`core.engine.Engine` (module docstring)."""

    def _scan_init(self) -> None:
        cfg = self.config
        self.scan_planner = ScanPlanner(cfg.scan, cfg.wall_end_lookahead_m, WALL_END_HYSTERESIS_M)
        self.odometry = Odometry()
        s = cfg.scan
        self.beam_updater = BeamUpdater(s.beam_sigma_m ** 2, s.q_x_m2_s, math.radians(1.0) ** 2 * s.q_psi_deg2_s,
                                        s.beam_gate_chi2)
        #: Ping360 beams received, their first returns, per-beam updates applied, sweeps fitted
        self.sonar_beams = 0
        #: beams refused at intake (core.limits.check_sonar_beam), the last beam taken's time
        #: (s; a beam before it is refused), the last refusal's alert (every 10 s at most)
        self.beams_refused = 0
        self._last_beam_t = -math.inf
        self._beam_alert_t = -math.inf
        self.beam_returns = 0
        self.sweeps = 0
        self.scan_plan: ScanPlan | None = None
        self._sweep: list[Return] = []
        self._sweep_dir = 0
        self._last_alpha: float | None = None
        self._plan_sent_t = -math.inf
        self._gated_run: list[tuple[float, float]] = []   # sweeps refused by the innovation gate alone
        #: the last beams for the console's sweep (core.engine.sweep; telemetry "sweep")
        self.sweep_trace = SweepTrace()

    # ---------------------------------------------------------------------------- the head
    def _scan_purpose(self) -> str:
        if self.mode in _SERVO_MODES or (self.mode == TOO_NEAR
                                              and not self.mode_state.lost.too_near_on_dr):
            return "servo"
        if self.mode == FAILSAFE or self._on_dead_reckoning:
            return "lost"
        return "search"

    def _steer_head(self, t: float) -> None:
        """Plan the sector and hand it to the link when it changed (a link without
        ``set_sonar_scan`` sweeps what it was told at start)."""
        send = getattr(self.link, "set_sonar_scan", None)
        if send is None or not self.sonar_beams:   # no scanning sonar (yet): nothing to steer
            return
        est = self.estimate
        psi = est.psi if est is not None else math.nan
        x = est.x if est is not None else math.nan
        plan = self.scan_planner.plan(self._scan_purpose(), psi, x, self._travel())
        old = self.scan_plan
        if old is not None and old.purpose == plan.purpose and old.step_grad == plan.step_grad \
                and abs(old.lo - plan.lo) < 1.5 * GRAD and abs(old.hi - plan.hi) < 1.5 * GRAD \
                and abs(old.range_m - plan.range_m) < 0.5:
            return   # within a gradian and a half of the plan in force: left to finish its sweep
        try:
            send(plan)
        except Exception as exc:  # noqa: BLE001 - a link that cannot: said once a second at most
            if t - self._plan_sent_t >= 1.0:
                self._plan_sent_t = t
                self._alert("warning", f"sonar scan not set: {exc}")
            return
        self.scan_plan = plan

    # ---------------------------------------------------------------------------- beams
    def _scan_tick(self, t: float, beams: list) -> None:
        """After the thrust is out: dead reckoning to ``t``, each beam of this tick, the next sector.

        The tick calls it only until the sonar is known to be an imaging one (``sonar_beams
        or not frame_id``): once its frames (or the simulator's detections) have been fixed
        (``frame_id``) and no beam ever came (a scanning sonar's first fix is a sweep's, after
        its beams), no de-skew will ask the dead reckoning and there is no head to steer.
        Should beams come after all, the dead reckoning starts over at their first tick (its
        poses before are those of its first update)."""
        if self.frame_id and self.sonar_beams == len(beams) and beams:
            self.odometry = Odometry()   # the first beams after an imaging sonar's frames
        if self.sonar_beams and self.fusion.judge_gyro_by_attitude(t):
            # the autopilot's yaw's word on the gyro (the sweeps cannot give the fixes' one)
            self._alert("warning", f"gyro refused: {self.fusion.gyro_verdict_words()}; psi "
                                   f"turned with the autopilot's yaw until the next fix")
        est = self.estimate
        if est is not None:   # (its r the autopilot's once the gyro is refused: yaw_rate_in_force)
            self.odometry.update(t, est.u, est.v, est.r)
        for b in beams:
            self._on_beam(b)
        self._steer_head(t)

    def _beam_bounded(self, t: float, b) -> bool:
        """Whether beam ``b``, polled at tick ``t``, is one a scanning sonar can have sent
        (:func:`core.limits.check_sonar_beam`: its time finite, in order and not after the tick
        by more than ``BEAM_LEAD_S``, its angle within a turn, its ranges and intensities of
        one length, finite, increasing, within reach):
        else it is refused whole before any use, counted (``beams_refused``, telemetry
        ``sonar_beams.refused``) and named in a warning, the first at once and then every 10 s
        at most with the count, and the loop goes on (a driver bounds the wire's fields; this
        holds whatever made the beam: the simulator, a replayed file, another driver)."""
        try:
            check_sonar_beam(b, "sonar beam", self._last_beam_t, t + BEAM_LEAD_S)
        except OutOfBounds as exc:
            self.beams_refused += 1
            if t - self._beam_alert_t >= 10.0:
                self._beam_alert_t = t
                self._alert("warning", f"{exc}: refused ({self.beams_refused} so far)")
            return False
        self._last_beam_t = float(b.t)
        return True

    def _on_beam(self, b) -> None:
        cfg = self.config.scan
        alpha = wrap(float(b.angle))
        rng = first_return(b, cfg.threshold, self.detector.config.min_range_m,
                           self.detector.config.max_range_m)
        rho = math.nan if rng is None else rng
        if rng is not None:
            self.beam_returns += 1
        ret = Return(float(b.t), alpha, rho)
        self.sweep_trace.add(b, rho)
        # the head turned back at an edge: the sweep ended at the beam before
        if self._last_alpha is not None:
            d = alpha - self._last_alpha
            step = 1 if d > 1e-9 else (-1 if d < -1e-9 else 0)
            if step != 0 and self._sweep_dir != 0 and step != self._sweep_dir:
                edge = self._sweep[-1] if self._sweep else None
                self._end_sweep()
                self._sweep = [edge] if edge is not None else []
            if step != 0:
                self._sweep_dir = step
        self._last_alpha = alpha
        self._sweep.append(ret)
        plan = self.scan_plan
        too_long = 3.0 * (sweep_time_s(plan) if plan is not None else 1.0 / cfg.rate_hz)
        if self._sweep and ret.t - self._sweep[0].t > max(too_long, 3.0 / cfg.rate_hz):
            self._end_sweep()
            self._sweep = []
        if cfg.fix == "beam" and rng is not None and self.mode in _SERVO_MODES + (TOO_NEAR,):
            a = alpha
            if cfg.beam_edge:
                psi = self.fusion.predicted_at(ret.t)[1]
                a = nearest_edge(alpha, -psi) if math.isfinite(psi) else alpha
            if self.beam_updater.update(self.fusion, ret.t, a, rho):
                if self.armed:
                    self.mode_state.fix_since_arm = True

    def _end_sweep(self) -> None:
        rets = self._sweep
        if len(rets) < 2:
            return
        cfg = self.config.scan
        naive = cfg.fix == "naive"
        t_ref = rets[len(rets) // 2].t if naive else rets[-1].t
        la = self.config.lever_arm
        pred = self.fusion.predicted_at(t_ref)
        if cfg.beam_edge and math.isfinite(pred[1]):   # each echo from its beam's edge nearest the normal
            odo = self.odometry
            ref = odo.pose_at(t_ref)
            yaw_ref = ref[2] if ref is not None else 0.0
            edged = []
            for r in rets:
                pose = odo.pose_at(r.t)
                normal = -pred[1] - ((pose[2] - yaw_ref) if pose is not None and not naive else 0.0)
                edged.append(Return(r.t, nearest_edge(r.alpha, normal), r.rho) if math.isfinite(r.rho) else r)
            rets = edged
        pose_at = None if naive else self.odometry.pose_at
        pts, brg = deskew(rets, pose_at, t_ref, (la[0], la[1]))
        # the rays the ends are judged on: each from where the head was, its own return on it
        order = np.argsort(brg, kind="stable")
        rank = np.empty(order.size, dtype=np.int64)
        rank[order] = np.arange(order.size)
        rays = (beam_origins(rets, pose_at, t_ref, (la[0], la[1]))[order],
                rank[[i for i, r in enumerate(rets) if math.isfinite(r.rho)]])
        brg = brg[order]
        plan = self.scan_plan
        r_max = plan.range_m if plan is not None else cfg.search_range_m
        var = None
        if math.isfinite(pred[0]) and math.isfinite(pred[1]):
            var = self.fusion.variance_at(t_ref)
        else:
            pred = None
        dcfg = self.detector.config
        n_end = end_beams(plan.step_grad, cfg) if plan is not None else None
        try:
            fix = self.detector.detect_points(pts, t_ref, brg, r_max, pred, var,
                                              config=dcfg.replace(min_inliers=cfg.min_points),
                                              extent_trim=0, rays=rays, **({} if n_end is None else
                                                                           {"end_beams": n_end}))
        except Exception as exc:  # noqa: BLE001 - a failed fit: rejected, go on
            self.fixes_rejected += 1
            self._alert("warning", f"sonar sweep at {t_ref:.2f} s rejected: {exc}")
            return
        judged = fix
        fix = self._reacquire(fix, pts, t_ref, brg, r_max, n_end, rays,
                              pred[1] if pred is not None else math.nan)
        self.sweeps += 1
        # "beam": the beams keep the estimate; the sweep restarts it only when they have not,
        # or when it disputes the estimate they keep (_sweep_disputes)
        apply = cfg.fix != "beam" or self.fusion.fix_age(t_ref) > max(1.0 / cfg.rate_hz, 1.0) \
            or self.beam_updater.P is None or self._sweep_disputes(fix, fix is not judged, pred)
        self._take_fix(fix, None, apply=apply)

    def _sweep_disputes(self, fix, retaken: bool, pred: tuple[float, float] | None) -> bool:
        """With ``scan.fix = "beam"``: the sweep's ``fix`` disputes the estimate the beams keep,
        so it is applied (restarting the estimate and the per-beam covariance) although beams
        were fused within the last second.

        The per-beam gate (``beam_gate_chi2``) judges each beam against that estimate alone.
        Once the estimate is wrong with a small variance it refuses the beams that see the
        true wall, while the few whose range the wrong estimate happens to explain still pass
        and keep the fix's age young, so the sweeps' verdict (read for the situation only)
        never reached the estimate: bluerov2-wall with its estimate knocked 20 deg off, in a
        current into the wall, re-acquired the wall on 5 sweep runs in 12 s, each read and
        dropped, the vehicle 17 deg off the wall all along. The sweep disputes when it was

        - taken after a re-acquisition (``retaken``: :meth:`_reacquire`'s run of sweeps; or
          the gate's own rule for refused fixes that agree, core.detect.gating, seen as an
          accepted fix whose innovation is beyond ``innovation_chi2`` or whose pose is beyond
          the jump limits from the prediction ``pred``);
        - refused only for disagreeing with the estimate (``COMPARISON_REJECTIONS``): then
          :meth:`Engine._take_fix` asks whether the sonar outranks the estimate
          (``ladder.contradicts``, the one rule for frames and sweeps), else counts it
          rejected as before."""
        if not fix.accepted:
            return fix.reason.startswith(COMPARISON_REJECTIONS)
        if retaken:
            return True
        dcfg = self.detector.config
        if dcfg.innovation_chi2 > 0.0 and math.isfinite(fix.nis) and fix.nis > dcfg.innovation_chi2:
            return True
        return pred is not None and (abs(fix.x - pred[0]) > dcfg.max_jump_x_m or abs(wrap(
            fix.psi - pred[1])) > math.radians(dcfg.max_jump_psi_deg))

    def _reacquire(self, fix, pts, t_ref: float, brg, r_max: float, n_end: int | None = None,
                   rays=None, pred_psi: float = math.nan):
        """The detector's re-acquisition rule for the innovation gate
        (:func:`core.detect.gating.innovation_run`, the imaging frames' one rule): when
        ``reacquire_frames`` sweeps in a row are refused by the innovation gate alone and agree
        with each other (within the jump limits, the angle's innovation against the prediction's
        ``pred_psi``), the dead-reckoned estimate is what is wrong (its angle drifts when the
        vehicle rolls and pitches, which the yaw-rate integration does not see), so the wall is
        taken as this sweep sees it, without the prediction."""
        dcfg = self.detector.config
        if fix.accepted or not fix.reason.startswith("innovation"):
            self._gated_run = []
            return fix
        d = wrap(fix.psi - pred_psi) if math.isfinite(pred_psi) else fix.psi
        run = innovation_run(dcfg, getattr(self, "_gated_run", []), fix.x, d, (fix.x, d))
        self._gated_run = run
        if not dcfg.reacquire_frames or len(run) < dcfg.reacquire_frames:
            return fix
        self.detector.reset()
        again = self.detector.detect_points(pts, t_ref, brg, r_max, None, None,
                                            config=dcfg.replace(min_inliers=self.config.scan.min_points),
                                            extent_trim=0, rays=rays, **({} if n_end is None else
                                                                         {"end_beams": n_end}))
        self._gated_run = []
        if again.accepted:
            self._alert("info", f"{len(run)} sonar sweeps agree against the estimate ({fix.reason}): "
                                f"wall re-acquired at {again.x:.2f} m, {math.degrees(again.psi):.1f} deg")
        return again

    def _scan_fix_applied(self, fix, fix_var) -> None:
        """A sweep's fix restarted the estimate: the per-beam covariance starts from it."""
        self.beam_updater.start(fix.t, fix_var)

    def scan_status(self) -> dict:
        """Telemetry ``sonar_beams``: beams, returns, per-beam updates, sweeps, the sector."""
        p = self.scan_plan
        bu = self.beam_updater
        return {"received": self.sonar_beams, "refused": self.beams_refused,
                "returns": self.beam_returns, "sweeps": self.sweeps,
                "beam_updates": bu.applied, "beam_gated": bu.gated, "fix": self.config.scan.fix,
                "used_for_detection": True,
                "sector": None if p is None else {
                    "lo_deg": math.degrees(p.lo), "hi_deg": math.degrees(p.hi),
                    "step_grad": p.step_grad, "range_m": p.range_m, "purpose": p.purpose}}

    def scan_reconfigure(self) -> None:
        """``config.scan`` changed (a replay's ``--set scan.KEY`` after the start state was
        restored): the planner and the per-beam update's figures taken from it again, the
        update's covariance and counters kept."""
        cfg = self.config
        s = cfg.scan
        self.scan_planner = ScanPlanner(s, cfg.wall_end_lookahead_m, WALL_END_HYSTERESIS_M)
        fresh = BeamUpdater(s.beam_sigma_m ** 2, s.q_x_m2_s, math.radians(1.0) ** 2 * s.q_psi_deg2_s,
                            s.beam_gate_chi2)
        bu = self.beam_updater
        bu.var_rho, bu.q, bu.gate_chi2 = fresh.var_rho, fresh.q, fresh.gate_chi2
