"""The core's control engine: one fixed-rate tick = intake, detection, fusion, control, thrust.

:class:`Engine` is put together from the modules of this package, each one part of it:

- ``core.modes``: :class:`Mode`, each mode's properties, the transition table (the mode rules,
  in prose, are that module's docstring); beside the package so that the driver and console
  need not load it
- ``core.engine.config``: :class:`EngineConfig` (validated) and the engine's constants
- ``core.engine.ladder``: ``set_mode`` (every mode change) and the tick's walk of the table's
  rows in order, each row's guard and actions named (``Engine.mode_table``)
- ``core.engine.machine``: the mode machine's state (``Engine.mode_state``), the tick's
  situation and the registries of guards and actions
- ``core.engine.laws``: the map from mode to control law, and the laws
- ``core.engine.perception``: the wall's situation from each fix: its end, a corner (CORNER)
- ``core.engine.lost``: LOST WALL on dead reckoning and the lost-wall FAILSAFE
- ``core.engine.evasion``: the surge-fault evasion
- ``core.engine.ident``: IDENT, the identification manoeuvre
- ``core.engine.watchdog``: navigation and link watchdog, consistency and saturation alerts
- ``core.engine.commands``: the operator's commands (a registry of handlers)
- ``core.engine.defaults_file``: the defaults file ``save_defaults`` writes
- ``core.engine.telemetry``: the telemetry snapshot and the recorder's records
- ``core.engine.state``: the engine's whole state (``snapshot`` / ``restore``), a recording's start
- ``core.engine.stretch``: the quiet tick compiled from the sensors' rows (a stretch of steady
  ticks between events: ``stretch_kit``, ``quiet_tick_nb``, ``finish_tick``, ``end_stretch``)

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
from typing import Any, Callable

import numpy as np

from core.actuator_monitor import SurgeResponseMonitor, surge_step_sonar
from core.control import SATURATION_FLAGS, NominalModel, WallFollower, thrust_sent
from core.detect import WallDetector, WallFix, WallLine
from core.fossen import wrap
from core.fusion import ConsistencyMonitor, Estimate, WallEstimator
from core.limits import vehicle_velocity_bounds
from core.link import Link
from core.messages import (AttitudeSample, AutopilotState, AutopilotText, DepthSample, DeviceRefusal,
                           DvlSample, GyroSample, SonarBeam, SonarDetection, SonarFrame)
from core.tuning import TuningJournal
from core.modes import (CORNER, DISARMED, FAILSAFE, IDENT, IDENT_FROM, LOST_WALL, MODES,
                        SEARCHING, SERVOING, TOO_NEAR, WALL_END, WALL_MODES, Mode)
from core.engine.config import (CORNER_ACTIONS, CORNER_ANGLE_DEG, CORNER_DONE_DEG,
                                CORNER_END_TOL_M, CORNER_GAP_M, DETECTOR_KEYS, DVL_FRESH_S,
                                END_AGREE_M, ENGINE_RULES,
                                EVADE_SIDE_DEG, FAILSAFE_ACTIONS, FOREIGN_ARM_ALERT_S,
                                FOREIGN_ARM_REASON, GAIN_KEYS, HEALTH_CHECK_S, IDENT_CLEARANCE_M,
                                NAV_DEVICES, SETPOINT_KEYS, TOO_NEAR_HYSTERESIS_M, WALL_END_ACTIONS,
                                WALL_END_HOLD_INSIDE_M, WALL_END_HYSTERESIS_M, EngineConfig)
from core.engine.commands import Commands
from core.engine.evasion import Evasion
from core.engine.ident import Ident
from core.engine.ladder import ModeLadder, contradicts, link_takes_commands
from core.engine.laws import ControlLaws
from core.engine.lost import LostWall
from core.engine.machine import FailsafeState, LostState, ModeState
from core.engine.perception import Perception
from core.engine.telemetry import Telemetry, _Stats
from core.engine.scanning import Scanning
from core.engine.stretch import Stretch
from core.engine.watchdog import FLYING_KEEP_CLEAR, Watchdog

#: today's public names of ``core.engine`` (every ``from core.engine import ...`` keeps working)
__all__ = ["Engine", "CORNER", "DISARMED", "FAILSAFE", "IDENT", "IDENT_FROM", "LOST_WALL", "MODES",
           "SEARCHING", "SERVOING", "TOO_NEAR", "WALL_END", "WALL_MODES", "Mode", "CORNER_ACTIONS",
           "CORNER_ANGLE_DEG", "CORNER_DONE_DEG", "CORNER_END_TOL_M", "CORNER_GAP_M",
           "DETECTOR_KEYS", "DVL_FRESH_S", "END_AGREE_M", "ENGINE_RULES", "EVADE_SIDE_DEG",
           "FAILSAFE_ACTIONS", "FOREIGN_ARM_ALERT_S", "FOREIGN_ARM_REASON", "GAIN_KEYS",
           "HEALTH_CHECK_S", "IDENT_CLEARANCE_M", "NAV_DEVICES",
           "SETPOINT_KEYS", "TOO_NEAR_HYSTERESIS_M", "WALL_END_ACTIONS", "WALL_END_HOLD_INSIDE_M",
           "WALL_END_HYSTERESIS_M", "EngineConfig"]


_perf_counter = time.perf_counter
#: the saturation flags of a tick of eqs. 7-8 that clipped no axis (the shared array)
_UNSATURATED = SATURATION_FLAGS[0]
#: the rule of what a tick sends, its Python (core.control.thrust_sent's own function)
_thrust_sent = thrust_sent.py_func
#: the zero thrust command's floats (the tick record's ``tau`` when zero thrust is sent)
_ZERO4 = (0.0, 0.0, 0.0, 0.0)
_NAN = math.nan


class Engine(ModeLadder, ControlLaws, Perception, LostWall, Evasion, Ident, Watchdog,
             Commands, Telemetry, Scanning, Stretch):
    """The fixed-rate control engine.

    Parameters
    ----------
    link : Link
        Simulated or hardware vehicle link.
    config : EngineConfig
    truth : callable or None
        Simulator only: returns ``{"x", "psi_deg", "z"}`` (true wall distance of the sonar,
        wall-relative yaw in degrees, depth) for display and scoring; never used for control.
    recorder : core.recording.EngineRecorder or None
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
        self.follower.approach_speed_mps = cfg.approach_speed_mps   # eq. 7's bound (0: none)
        self.detector = WallDetector(cfg.detector)
        # the link's navigation sources' noise (core.hwlink.HardwareLink.fusion_noise: the
        # autopilot's MEMS yaw rate is noisier than a fibre-optic gyro); a simulated link has none
        noise = getattr(link, "fusion_noise", None)
        self.fusion = WallEstimator(cfg.lever_arm, **(noise if isinstance(noise, dict) else {}))
        # the DVL's samples bounded by the vehicle's physics, not only the data sheet's
        self.fusion.set_vehicle_bounds(*vehicle_velocity_bounds(self.model))
        # the floor the configuration states (a link file's, a scenario's): z_d held above it
        self.fusion.floor_stated_m = math.inf if cfg.floor_depth_m is None else cfg.floor_depth_m
        self.fusion.dvl_max_altitude_m = cfg.dvl_max_altitude_m   # (an altitude beyond: no floor)
        #: the depth the law is held at by the floor (the water's depth less FLOOR_MARGIN_M,
        #: m), None while the operator's z_d is not deeper (:meth:`_hold_depth`'s alert)
        self._floor_hold: float | None = None
        #: a scanning sonar's sector, beams and sweeps (core.engine.scanning)
        self._scan_init()
        self._defaults = (cfg.setpoint, cfg.gains, cfg.detector)
        #: everything the mode machine keeps: the mode and its reason, the operator's arm, the
        #: failsafe, lost-wall, evasion and IDENT sub-states (core.engine.machine.ModeState)
        self.mode_state = ModeState()
        #: the link faults of the last LINK_FAULT_WINDOW_S, ((start, end), ...) s, the last
        #: one's end the latest tick it lasted (core.engine.ladder ``note_disarmed``)
        self._link_faults: tuple = ()
        self.alerts: deque[dict] = deque(maxlen=50)
        self.stats = _Stats(period_s=cfg.period_s)
        self._last_tick_t: float | None = None
        self.t = float(link.now())
        self.estimate: Estimate | None = None
        self.last_fix: WallFix | None = None
        self.frame_fix: WallFix | None = None   # the last frame's fix as judged (before a turn)
        self._frame: tuple[int, SonarFrame, WallFix] | None = None
        self._detector_change: tuple[float, str] | None = None   # (core.engine.commands)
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
        #: within a tick, between its thrust decision and its law: the tick's time for the
        #: law to take the tick into the tuning journal (NaN otherwise, or once the law took
        #: it: core.engine.laws._follow) and whether the tick's thrust is sent
        self._journal_t, self._thrust_on = math.nan, False
        #: within a tick only: a quiet tick's surge look left to its law (the arguments of
        #: the monitor's compiled step: ModeLadder._update_mode, ControlLaws._follow), None
        self._look: tuple | None = None
        #: the along-wall speed the last tick steered to, m/s (None: nothing held; _control)
        self.ydot_d_in_force: float | None = None
        #: SEARCHING's dead-reckoned position hold (core.station), None until station keeping
        self.station_hold = None
        self._nav_t: dict[str, float] = {}
        self._down_since: dict[str, float] = {}
        self._stale_alerted: set[str] = set()
        self._autopilot: AutopilotState | None = None
        self._armed_t: float | None = None
        self._health_t = -math.inf
        self.consistency = ConsistencyMonitor()
        #: segments of the tuning session and step tests (core.tuning; telemetry ``tuning``)
        self.tuning = TuningJournal(self.model.tau_max, record=lambda kind, t, payload: (
            self.recorder.write(kind, t, payload) if self.recorder is not None else None))
        self._consistency_alerted = False
        self.corners_turned = 0
        #: surge thrust-response monitor (core.actuator_monitor; the evasion it starts is
        #: ``mode_state.evasion``)
        self.surge_monitor = SurgeResponseMonitor(self.model)
        self._reset_situation()
        # start the estimator's history at the link's current time, so that a frame captured
        # before the first tick (e.g. at t = 0, delivered after the sonar latency) can be used
        self.estimate = self.fusion.propagate(self.t)
        #: the last tick's samples by device (core.recording.base.SAMPLE_DEVICES' order)
        self._tick_samples = (0, 0, 0, 0, 0)
        #: the link whose optional ``report`` (the wall state for a ground station) was
        #: looked up, and that method or None (looked up again when the link is another)
        self._report_link: Any = None
        self._report_to: Callable | None = None
        self._depth_alert_t = -math.inf  # refused depth samples are reported every 10 s at most
        self._dvl_alert_t = -math.inf    # and the DVL's physics gate's refusals likewise
        self._gyro_alert_t = -math.inf   # and the gyro's refusals (its range, the sonar's word)

    def _reset_situation(self) -> None:
        """The corner, wall-end and lost-wall logic start over, the failsafe unlatched (arming
        does so)."""
        self._end_ahead: float | None = None        # m, visible end ahead (last accepted fix)
        self._corner: WallLine | None = None         # inner corner ahead (last accepted fix)
        # (core.engine.perception: WALL END's thresholds in time, on the fixes' capture times)
        self._situation_t: float | None = None       # s, the last accepted fix read
        self._end_near_since: float | None = None    # s, first of the agreeing fixes with the end near
        self._clear_since: float | None = None       # s, first of the fixes since with nothing near
        self._candidate: WallLine | None = None      # a wall across the way ahead (any)
        #: the run of agreeing corner sightings: (first t, last t, last x, last angle) or None
        self._corner_run: tuple[float, float, float, float] | None = None
        #: the last turn: (its fix's t, the corner's angle) until a re-acquisition reverts it
        self._pre_turn: tuple[float, float] | None = None
        #: WALL END's station along the wall (core.engine.perception ``_hold_station``)
        self._end_hold: tuple | None = None
        self.mode_state.lost = LostState()
        self.mode_state.failsafe = FailsafeState()

    def _alert(self, level: str, text: str) -> None:
        self.alerts.append({"t": self.t, "level": level, "text": text})
        if self.recorder is not None:
            self.recorder.write("alert", self.t, {"level": level, "text": text})

    def _depth_refused(self, t: float, jumped: bool) -> None:
        """Report the depth gate's refusals (every 10 s at most) and any depth step taken."""
        if jumped:
            self._alert("warning", self.fusion.last_depth_refusal)
        elif t - self._depth_alert_t >= 10.0:
            self._depth_alert_t = t
            self._alert("info", f"{self.fusion.last_depth_refusal} "
                                f"({self.fusion.depth_refused} so far)")

    def _dvl_refused(self, t: float) -> None:
        """Report the DVL's physics gate's refusals, every 10 s at most
        (``fusion.last_dvl_refusal`` names the figures)."""
        if t - self._dvl_alert_t >= 10.0:
            self._dvl_alert_t = t
            fu = self.fusion
            self._alert("warning", f"{fu.last_dvl_refusal} ({fu.dvl_refused} so far): held "
                                   f"as a lost ping")

    def _gyro_refused(self, t: float) -> None:
        """Report the gyro's refusals (beyond its rated range, or the sonar's verdict on it),
        every 10 s at most (``fusion.last_gyro_refusal`` names them)."""
        if t - self._gyro_alert_t >= 10.0:
            self._gyro_alert_t = t
            fu = self.fusion
            self._alert("warning", f"{fu.last_gyro_refusal} ({fu.gyro_refused} so far)")

    def _sensor_retaken(self, attr: str) -> None:
        """The sonar's fixes took again the DVL or the gyro its verdict refused (core.fusion,
        ``WallEstimator._retest_dvl``, ``_retest_gyro``; ``attr`` its reason's attribute,
        ``dvl_retaken`` or ``gyro_retaken``): a warning with the fusion's reason (its words
        then emptied); a latched FAILSAFE stays until the operator's arm, now with it live."""
        fu = self.fusion
        ms = self.mode_state
        latched = ms.mode == FAILSAFE and ms.failsafe.latched
        self._alert("warning", getattr(fu, attr) + ("; the FAILSAFE stays latched until the "
                                                    "operator's arm" if latched else ""))
        setattr(fu, attr, "")

    @property
    def armed(self) -> bool:
        """The core is armed: by its operator (``arm``), and the link still reports armed."""
        return self.mode_state.operator_armed and bool(self.link.armed)

    def latest_frame(self) -> tuple[int, SonarFrame, WallFix] | None:
        """(frame_id, SonarFrame, WallFix) of the latest frame processed, or None."""
        return self._frame

    def tick(self) -> np.ndarray:
        """One control period: poll, fuse, detect, control, send thrust. Returns tau (4,).

        Its stages, each a method that the compiled quiet tick's Python continuation
        (:meth:`finish_tick`, core.engine.stretch) goes on from too: the clock
        (:meth:`_tick_clock`), the intake and the estimate (:meth:`_tick_from`), the ladder
        and the law (:meth:`_tick_after_intake`, :meth:`_tick_law`), the rest
        (:meth:`_tick_after_law`)."""
        c0 = _perf_counter()
        if self._kit is not None:   # a stretch under way (core.engine.stretch) ends here
            self.end_stretch()
            self._kit = None
        link = self.link
        try:
            t = float(link.now())
        except Exception:
            t = self.t
        self._tick_clock(t)
        try:
            samples = link.poll()
        except Exception as exc:
            samples = ()
            self._link_error(f"poll failed: {exc}")
        return self._tick_from(t, samples, c0)

    def _tick_clock(self, t: float) -> None:
        """The tick's time ``t`` (s): the loop period's statistic, the engine's clock."""
        if self._last_tick_t is not None:
            self.stats.period.append(t - self._last_tick_t)
        self._last_tick_t = t
        self.t = t

    def _tick_from(self, t: float, samples, c0: float) -> np.ndarray:
        """The tick at ``t`` from its ``samples`` (the link's poll): the intake, the estimate,
        then the rest (:meth:`_tick_after_intake`). ``c0``: the tick's start
        (``time.perf_counter``). Returns tau (4,)."""
        # the samples by device, counted in locals (the order of core.recording.base.SAMPLE_DEVICES)
        n_dvl = n_gyro = n_att = n_depth = n_sonar = 0
        # (a frame's or a beam's list made when one comes: most ticks have neither)
        frames: list[SonarFrame | SonarDetection] | tuple = ()
        beams: list[SonarBeam] | tuple = ()
        fu, nav_t = self.fusion, self._nav_t
        on_gyro = fu.on_gyro   # (bound once a tick: two gyro samples a tick at 100 Hz)
        for s in samples:
            typ = type(s)
            if typ is GyroSample:
                n_gyro += 1
                if on_gyro(s):   # (only a sample taken refreshes the gyro's age)
                    nav_t["gyro"] = s.t
                elif s.valid:   # (refused: beyond the range, or the sonar's verdict)
                    self._gyro_refused(t)
            elif typ is AttitudeSample:
                fu.on_attitude(s)
                n_att += 1
            elif typ is DvlSample:
                n_dvl += 1
                refused = fu.dvl_refused
                if fu.on_dvl(s):   # (only a sample taken refreshes the DVL's age)
                    nav_t["dvl"] = s.t
                elif fu.dvl_refused != refused:
                    self._dvl_refused(t)
            elif typ is DepthSample:
                jumps = fu.depth_jumps
                n_depth += 1
                if not fu.on_depth(s) or fu.depth_jumps != jumps:
                    self._depth_refused(t, fu.depth_jumps != jumps)
                    if fu.depth_jumps == jumps:
                        continue   # (refused: the depth's age grows)
                nav_t["depth"] = s.t
            elif typ is SonarFrame or typ is SonarDetection:  # a detection: fix fidelity (sim)
                if frames:
                    frames.append(s)
                else:
                    frames = [s]
                n_sonar += 1
            elif typ is SonarBeam:  # a scanning sonar's beam (core.engine.scanning)
                n_sonar += 1
                if not self._beam_bounded(t, s):
                    continue   # (refused, named: nothing of it used)
                self.sonar_beams += 1
                if beams:
                    beams.append(s)
                else:
                    beams = [s]
            elif typ is AutopilotState:
                self._autopilot = s
            elif typ is AutopilotText:  # the autopilot's STATUSTEXT: a refusal, a failsafe
                self._alert(s.level, f"autopilot: {s.text}")
            elif typ is DeviceRefusal:  # a record outside its device's physics, dropped
                self._alert("warning", f"{s.device}: {s.text}")
        self._tick_samples = (n_dvl, n_gyro, n_att, n_depth, n_sonar)
        est = fu.propagate(t)
        self.estimate = est
        self._hold_depth()
        return self._tick_after_intake(t, est, frames, beams, c0)

    def _tick_after_intake(self, t: float, est: Estimate, frames, beams, c0: float) -> np.ndarray:
        """The tick after its intake and estimate ``est``: the mode ladder, the thrust's
        judgement, the law (:meth:`_tick_law`) and the rest. Returns tau (4,)."""
        # a quiet tick of eqs. 7-8 on the estimate leaves its surge look to its law's
        # compiled call (ModeLadder._update_mode sets _look; ControlLaws._follow runs it)
        self._update_mode(t, est)
        return self._tick_after_ladder(t, est, frames, beams, c0)

    def _tick_after_ladder(self, t: float, est: Estimate, frames, beams, c0: float
                           ) -> np.ndarray:
        """The tick after its mode ladder: the thrust's judgement, the law
        (:meth:`_tick_law`) and the rest. Returns tau (4,)."""
        # whether this tick's thrust is sent: judged once, before the law (which changes
        # neither the mode nor the arm), so that the law's compiled call can take the tick
        # into the tuning journal as it is sent (_follow; it then sets _journal_t NaN); judged
        # again by the law when a look it ran had news the ladder walked on (_thrust_on)
        self._journal_t, self._thrust_on = t, self._thrust_is_on()
        return self._tick_law(t, est, self._control, (est,), frames, beams, c0)

    def _tick_law(self, t: float, est: Estimate, law: Callable, args: tuple, frames, beams,
                  c0: float) -> np.ndarray:
        """The tick's law (``law(*args)``: :meth:`_control`; a quiet tick broken within
        ``_follow``, its part after the break) within the tick's journal time, a look it
        left run after it, then the rest (:meth:`_tick_after_law`). Returns tau (4,)."""
        try:
            tau = law(*args)
            if self._look is not None:   # a look the law left (a law not _follow's)
                tau = self._run_left_look(t, est, tau)
            taken = self._journal_t != self._journal_t   # (NaN: the law took the tick)
        finally:   # (only within the tick's law, also when it raises)
            self._journal_t, self._look = _NAN, None
        return self._tick_after_law(t, est, tau, taken, frames, beams, c0)

    def _tick_after_law(self, t: float, est: Estimate, tau: np.ndarray, taken: bool, frames,
                        beams, c0: float) -> np.ndarray:
        """The tick after its law's thrust ``tau`` (``taken``: the law took the tick into the
        journal): what is sent, the frames, the saturation alert, the journal, the loop
        statistics, the recorder and the link's report. Returns tau (4,)."""
        link, stats = self.link, self.stats
        thrust_on = self._thrust_on
        # (the floats the tick record takes too)
        tau_f = tau.tolist() if thrust_on else _ZERO4
        if not _thrust_sent(tau_f, thrust_on):   # (core.control.thrust_sent, as Python)
            if thrust_on:
                self._alert("alarm", f"non-finite thrust {tau_f} replaced by zero")
            # disarmed, a zero-thrust failsafe or a non-finite thrust: zero thrust
            tau, tau_f = np.zeros(4), _ZERO4
        self.tau = tau
        try:
            link.send_tau(tau)
        except Exception as exc:
            self._link_error(f"send_tau failed: {exc}")
        sent = self._wall_clock()
        if self.sent_monotonic is not None:
            stats.wall_period.append(sent - self.sent_monotonic)
        self.sent_monotonic = sent
        # Detection runs after the thrust command is out, so the slow, variable part of a
        # frame tick never delays actuation. The fix is folded in at its capture time
        # (fusion replays the ticks since), so the next tick's estimate is the same as if it
        # had been applied before this tick's control, one period later.
        for fr in frames:
            self._process_frame(fr)
        if self.sonar_beams or not self.frame_id:
            # a scanning sonar: its beams, sweeps and next sector; not once the sonar is known
            # to be an imaging one (frames fixed, no beam ever: Scanning._scan_tick)
            self._scan_tick(t, beams)
        if self.saturated is not _UNSATURATED or self._sat_since is not None:
            self._saturation_alert(t)   # (else nothing for it to do: no axis clipped, none was)
        fo = self.follower
        back = self.tuning.on_tick(t, self.mode_state.mode, fo.setpoint, fo.gains, self.errors,
                                   tau, self.saturated, self.fixes_rejected, taken)
        if back is not None:  # a step test's return: a set command, recorded as any other
            self.command(back)
        comp = _perf_counter() - c0
        stats.compute.append(comp)
        if comp > stats.period_s:
            stats.overruns += 1
        if self.recorder is not None:
            # (tau_f a new list a tick but for the zero command's tuple; the errors dict is
            # new a tick too, never changed in place: every law sets its own, nothing copied)
            parts = (self.mode, self._tick_samples, est,
                     list(tau_f) if tau_f is _ZERO4 else tau_f, self.errors)
            self.recorder.write_tick(t, parts, self.tick_record)  # the recorder builds the record
        link = self.link   # (a command may have changed it)
        if link is not self._report_link:   # optional Link method: looked up once a link
            self._report_link, self._report_to = link, getattr(link, "report", None)
        if self._report_to is not None:   # the wall state for a ground station
            self._report(self._report_to, t)
        return tau

    def _thrust_is_on(self) -> bool:
        """Whether this tick's thrust is sent: the core armed (its operator and the link),
        a mode that flies (not DISARMED, nor a FAILSAFE but one keeping clear of the wall:
        the lost-wall "hold", the navigation one on the sonar, ``FLYING_KEEP_CLEAR``). The
        link not armed, a FAILSAFE keeping clear through a link fault flies while the link's
        evidence holds (:meth:`_link_fault_flies`)."""
        ms = self.mode_state
        mode = ms.mode
        return False if (not (ms.operator_armed and (self.link.armed or self._link_fault_flies()))
                         or mode == DISARMED or (mode == FAILSAFE and ms.failsafe.keep_clear
                                                 not in FLYING_KEEP_CLEAR)) else True

    def _link_fault_flies(self) -> bool:
        """A FAILSAFE keeping clear through a link fault (``FailsafeState.link_fault``) while the
        link says the vehicle takes the core's commands (core.engine.ladder
        ``link_takes_commands``)."""
        ms = self.mode_state
        return ms.mode == FAILSAFE and ms.failsafe.link_fault and link_takes_commands(self.link)

    def _run_left_look(self, t: float, est: Estimate, tau: np.ndarray) -> np.ndarray:
        """The surge look a quiet tick left to its law (``_look``) when the law did not run
        it: the monitor's step now, as the ladder runs it; on its news the tick walks, its
        thrust is judged again and the law of the mode the ladder left flies. Returns the
        tick's tau (4,)."""
        look, self._look = self._look, None
        news = self._surge_news(surge_step_sonar(*look), look)
        if news is None:
            return tau
        self._walk_on_news(t, est, None, "watch_surge", news)
        self._thrust_on = self._thrust_is_on()
        return self._control(est)

    def note_overrun(self) -> None:
        """Called by a real-time driver that missed a deadline."""
        self.stats.overruns += 1

    def _process_frame(self, fr: SonarFrame | SonarDetection) -> None:
        """One frame detected (or one detection made without an image: the simulator's fix
        fidelity, :class:`core.messages.SonarDetection`, judged by the detector's same gates),
        then the same fusion, perception and bookkeeping for both."""
        image = type(fr) is SonarFrame
        mount = self.config.mount   # the vehicle's ranges and bearings (core.mount)
        fr = mount.correct(fr) if image else mount.correct_detection(fr)
        # the prediction at the capture time and its variance (fusion's predicted_at and
        # variance_at in one call); neither when the prediction is not finite
        px, ppsi, var_x, var_psi = self.fusion.prediction_at(fr.t)
        if math.isfinite(px) and math.isfinite(ppsi):
            pred, var = (px, ppsi), (var_x, var_psi)
        else:
            pred = var = None
        try:
            fix = (self.detector.detect(fr, pred, var) if image
                   else self.detector.judge(fr, pred, var))
        except Exception as exc:  # noqa: BLE001 - a malformed frame or a failed fit: reject, go on
            self.fixes_rejected += 1
            why = exc if isinstance(exc, ValueError) else f"{type(exc).__name__}: {exc}"
            self._alert("warning", f"sonar frame at {fr.t:.2f} s rejected: {why}")
            return
        self._take_fix(fix, fr)

    def _judges_gyro(self, fix: WallFix) -> bool:
        """Whether a fix the gate refused may give the sonar's word on the gyro
        (``WallEstimator.judge_gyro``): a strong one refused only for disagreeing with the
        estimate (``ladder.contradicts``), not in CORNER (the detector still fits the wall
        turned from); whatever its angle (a gyro that turns psi the wrong way puts the fixes'
        angle beyond ``max_jump_psi_deg``: another wall's angle stays apart from the estimate's
        by the same amount, its growth none, and the verdict's run of growths ends)."""
        return contradicts(self, fix) and self.mode_state.mode != CORNER

    def _judges_dvl(self, fix: WallFix) -> bool:
        """Whether a fix the gate refused may give the sonar's word on the DVL
        (``WallEstimator.judge_dvl``): a strong one refused only for disagreeing with the
        estimate (``ladder.contradicts``) that is a fix of the wall being followed: not in
        CORNER (the turn re-references the estimate to the new wall while the detector still
        fits the old one: the innovation is the corner's, not the DVL's), and its angle within
        ``max_jump_psi_deg`` of the estimate's at its capture (a fix of another wall, the one
        turned from within a turn's revert window or a ghost across the way, says nothing of
        the distance rate the DVL gives along this wall's normal)."""
        if not contradicts(self, fix) or self.mode_state.mode == CORNER:
            return False
        psi_est = self.fusion.predicted_at(fix.t)[1]
        return (math.isfinite(psi_est) and abs(wrap(fix.psi - psi_est))
                <= math.radians(self.detector.config.max_jump_psi_deg))

    def _take_fix(self, fix: WallFix, fr: SonarFrame | SonarDetection | None,
                  apply: bool = True) -> None:
        """A fix of an imaging frame ``fr`` (of a detection made without an image, or of a
        scanning sonar's sweep, ``fr`` None): the
        wall's situation read from it, CORNER entered, the estimate restarted on it (``apply``;
        a sweep read for its situation only: False), counted and recorded."""
        judged = fix
        if self.mode_state.evasion is not None:   # (another wall's fix: core.engine.evasion)
            judged = self._evasion_fix(fix)
        if judged is fix:   # (refused as another wall's, its NIS says nothing of this one's)
            self._watch_consistency(fix)
        fix = judged
        if apply and not fix.accepted:   # (the sonar may outrank the estimate: ModeLadder)
            fix = self._sonar_outranks(fix)
        dcfg = self.detector.config
        fix_var = (dcfg.fix_sigma_x_m ** 2, math.radians(dcfg.fix_sigma_psi_deg) ** 2)
        turned = False
        self.frame_fix = fix   # as judged: last_fix is it re-referenced after a turn
        if fix.accepted and self._pre_turn is not None:
            self._revert_turn(fix)
        if fix.accepted:
            self._read_situation(fix, fr is None)
            turn = self._corner_to_turn()
            if turn is not None:
                fix = self._turn_onto(fix, turn)
                turned = True
        gyro_against = self.fusion.gyro_contradicted_t
        applied = (self.fusion.on_fix(fix, fix_var, not turned)   # (a turn's psi jumps)
                   if fix.accepted and (apply or turned) else False)
        if apply and not fix.accepted and self._judges_gyro(fix):   # (a good fix refused for its
            # innovation: the sonar's word on the gyro, then on the DVL unless psi disputes)
            psi_agrees = self.fusion.judge_gyro(fix, fix_var)
            if self._judges_dvl(fix):
                self.fusion.judge_dvl(fix, fix_var, psi_agrees)
        if gyro_against is None and self.fusion.gyro_contradicted_t is not None:
            self._alert("warning", f"gyro refused: {self.fusion.gyro_verdict_words()}; the "
                                   f"estimate restarted on the fix at {fix.t:.2f} s")
        if self.fusion.dvl_retaken:   # (the fixes re-tested a refused DVL and took it again)
            self._sensor_retaken("dvl_retaken")
        if self.fusion.gyro_retaken:   # (... or a refused gyro)
            self._sensor_retaken("gyro_retaken")
        if applied and fr is None:
            self._scan_fix_applied(fix, fix_var)
        self.last_fix = fix
        self.frame_id += 1
        if type(fr) is SonarFrame:   # latest_frame: the images (a detection or a sweep has none)
            self._frame = (self.frame_id, fr, fix)
            self._judge_reach()   # (its last bin: the head's range now; core.engine.commands)
        if fix.accepted and not apply and not turned:   # read for the situation; the beams fuse
            if self.recorder is not None:
                self.recorder.write_fix(fix, self.fix_record)
            return
        if fix.accepted and not applied:
            # the detector believed it but the estimator could not use it (e.g. captured
            # before its history): it counts as rejected, with the estimator's reason
            self._alert("info", f"fix at {fix.t:.2f} s not applied: {self.fusion.last_refusal}")
        if applied:
            self.fixes_accepted += 1
            ms = self.mode_state
            if not ms.fix_since_arm and self.armed:   # (once set, until the next arming)
                ms.fix_since_arm = True
        else:
            self.fixes_rejected += 1
        if self.recorder is not None:
            # the record keeps the first returns the fit saw (telemetry does not: frames do)
            self.recorder.write_fix(fix, self.fix_record)  # the recorder builds the record
