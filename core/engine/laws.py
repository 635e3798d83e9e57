"""The control laws and the map from mode to law (:data:`CONTROL_LAWS`, `_control`): eqs. 7-8 on the estimate
(`_follow`), on dead reckoning (`_hold_off`), station keeping (`_station_keep`).
"""
from __future__ import annotations

import math
from dataclasses import replace as _replace

import numpy as np

from core.control import dynamic_control, integral_force_at_co, kinematic_control, saturate
from core.fusion import Estimate
from core.modes import DISARMED, FAILSAFE, Mode
from core.station import StationHold
from core.engine.telemetry import _finite
from core.engine.watchdog import ON_SONAR, SONAR_LOST

_NAN = math.nan


#: the map from mode to control law: mode -> the name of the engine's method that flies it
CONTROL_LAWS = {
    Mode.DISARMED: "_law_zero",
    Mode.SEARCHING: "_law_search",       # station keeping: depth held, no wall terms
    Mode.SERVOING: "_follow",            # eqs. 7-8
    Mode.WALL_END: "_law_wall_end",      # eqs. 7-8, ydot_d WALL END's speed
    Mode.CORNER: "_follow",              # eqs. 7-8 on the re-referenced wall
    Mode.TOO_NEAR: "_law_too_near",      # eqs. 7-8, ydot_d 0 (evasion / dead reckoning)
    Mode.LOST_WALL: "_law_hold_off",     # eqs. 7-8 on dead reckoning
    Mode.FAILSAFE: "_law_failsafe",      # zero, or the lost-wall hold-off
    Mode.IDENT: "_law_ident",            # the open-loop script
}


class ControlLaws:
    """The engine's control laws (a part of :class:`core.engine.Engine`)."""

    #: mode -> the name of the method that flies it (a subclass flying an extended mode table
    #: adds its modes' laws)
    control_laws = CONTROL_LAWS

    def _control(self, est: Estimate) -> np.ndarray:
        """This tick's thrust: the law :data:`CONTROL_LAWS` names for the mode. Returns tau (4,)."""
        # the along-wall speed this tick steers to, m/s (what a run is scored against): ydot_d,
        # 0 in TOO NEAR and station keeping, WALL END's; None when nothing is held
        self.ydot_d_in_force = None
        return getattr(self, self.control_laws[self.mode_state.mode])(est)

    def _law_search(self, est: Estimate) -> np.ndarray:
        """SEARCHING: station keeping (:meth:`_station_keep`) holding the point where it
        began (core.station), no along-wall motion."""
        self.ydot_d_in_force = 0.0
        return self._station_keep(est, hold_position=True)

    def _law_ident(self, est: Estimate) -> np.ndarray:
        """IDENT: the plan's open-loop script (core.engine.ident)."""
        return self._ident_control(est)

    def _law_too_near(self, est: Estimate) -> np.ndarray:
        """TOO NEAR: the surge-fault evasion while one is under way; on dead reckoning (entered
        from LOST WALL) LOST WALL's hold-off; else eqs. 7-8 with no along-wall motion."""
        if self.mode_state.evasion is not None:
            return self._evade_control(est)
        if self._on_dead_reckoning:
            return self._hold_off(est)
        return self._follow(est, ydot_d=0.0)

    def _law_hold_off(self, est: Estimate) -> np.ndarray:
        """LOST WALL: the last known wall held on dead reckoning (:meth:`_hold_off`)."""
        return self._hold_off(est)

    def _law_wall_end(self, est: Estimate) -> np.ndarray:
        """WALL END: eqs. 7-8 with WALL END's along-wall speed (core.engine.perception)."""
        return self._follow(est, ydot_d=self._wall_end_speed())

    def _law_failsafe(self, est: Estimate) -> np.ndarray:
        """FAILSAFE: the lost-wall one holding off the last known wall (rising for "surface");
        the navigation one keeping clear of the wall on the sonar (:meth:`_keep_clear_on_sonar`);
        every other one zero thrust."""
        fs = self.mode_state.failsafe
        if fs.keep_clear == "hold":
            return self._hold_off(est, z_d=0.0 if fs.action == "surface" else None)
        if fs.keep_clear == ON_SONAR:
            if self.mode_state.evasion is not None:   # (a stuck surge: core.engine.evasion)
                return self._evade_in_failsafe(est)
            return self._keep_clear_on_sonar(est)
        return self._law_zero(est)

    def _keep_clear_on_sonar(self, est: Estimate) -> np.ndarray:
        """The navigation FAILSAFE keeping clear of the wall on the sonar: eqs. 7-8 (the wall
        modes' law and integrators: a steady current's force held on) on the fused estimate,
        whose x and psi are the fixes' (the gyro's yaw rate between them; the DVL's velocity
        while it is live, else none), holding the hold-off distance (:meth:`_hold_off_m`),
        psi_d, no along-wall motion; the depth z_d while the depth sensor is live, else the
        heave row given no depth error (a stale depth is no depth: its integrator holds the
        force it learnt, the DVL's heave rate damped while it is live)."""
        if self._nav_stale("depth", self.t):
            est = _replace(est, z=self.follower.z_d_held())
        self.ydot_d_in_force = 0.0
        return self._follow(est, self._hold_off_m(est), None, 0.0)

    def _law_zero(self, est: Estimate) -> np.ndarray:
        """DISARMED (and a zero-thrust FAILSAFE): zero thrust, no errors; the integrators start
        over, except in the lost-wall FAILSAFE's guarded zero."""
        self.tau_raw, self.saturated = np.zeros(4), np.zeros(4, bool)
        self.errors = {"e_x": None, "e_psi_deg": None, "e_z": None, "e_ydot": None}
        self.tau_i = np.zeros(3)
        ms = self.mode_state
        if not (self.mode == FAILSAFE and ms.failsafe.keep_clear in ("guard", SONAR_LOST)
                or self.mode == DISARMED and ms.operator_armed):
            # disarmed or failsafe: integral action starts over
            self.follower.reset_integral(self.t)
        # (the guarded zero and the zero waiting for the sonar keep them, frozen: a hold-off
        # they start begins with the force of the current that the wall modes had learnt;
        # and so does a link fault's neutral thrust, the operator's arm kept: its resume is
        # no new start, core.engine.ladder ``note_disarmed``)
        return np.zeros(4)

    def _follow(self, est: Estimate, x_d: float | None = None, z_d: float | None = None,
                ydot_d: float | None = None) -> np.ndarray:
        """SERVOING and CORNER's law (called with the estimate alone), and the other wall
        modes': eqs. 7-8 with their integral action (:class:`core.control.WallFollower`) on
        the estimate, the setpoint's x_d, z_d, ydot_d replaced by those given for this tick
        only; sets the tick's raw thrust, saturation, integral force and errors (``e_x``
        against the operator's x_d); the raw thrust and the integral force are the
        follower's own two arrays (``WallFollower.tick``'s ``keep``: the same two arrays
        every tick this law flies, read within the tick, copied by telemetry and the state).
        Returns tau (4,).

        Within the engine's tick (``_journal_t`` its time) and with the operator's x_d, the
        tick is also taken into the tuning journal's open segment in the law's own compiled
        call (:func:`core.control.control_tick`), with the thrust as the tick sends it
        (``_thrust_on``; zero when it is not finite), while the setpoint and gains in force
        are the ones the journal holds (:attr:`core.tuning.TuningJournal.law_segment`);
        ``_journal_t`` is then NaN (once a tick: the engine's tick reads so that the law
        took it), and the journal's ``on_tick`` takes the rest of the tick.

        A quiet tick's surge look left to the law (``_look``: ``ModeLadder._update_mode``
        leaves it so in SERVOING and CORNER; the arguments of the monitor's compiled step,
        ``Evasion._surge_look``) runs first, in the law's own compiled call
        (:func:`core.control.looked_control_tick`). When the monitor has something to say,
        no law runs there: its news (``Evasion._surge_news``) is walked on as the ladder
        walks on a look's news, the tick's thrust judged again (``_thrust_on``), and the
        thrust is the law of the mode the ladder left (:meth:`_control`)."""
        f = self.follower
        sp, seg, t, look = f.setpoint, None, self._journal_t, self._look
        if look is not None:
            self._look = None   # (once: this call runs it)
        if x_d is None and t == t:   # (t NaN: not within a tick, or taken)
            ls = self.tuning.law_segment
            if ls[0] is sp and ls[1] is f.gains:
                seg = ls[2]
        out = f.tick(est.x, est.psi, est.z, est.phi, est.theta, est.u, est.v, est.w, est.r,
                     self.config.period_s, x_d, z_d, ydot_d, seg, t, self._thrust_on, True,
                     look)
        if type(out) is int:   # the look's news, judged before any law
            return self._follow_news(out, look, est)
        return self._follow_took(out, est, x_d, ydot_d, seg)

    def _follow_news(self, code: int, look: tuple, est: Estimate) -> np.ndarray:
        """:meth:`_follow` when the surge look it ran (``look``) had something to say
        (``code``, the monitor's step's): its news walked on as ``ModeLadder._update_mode``
        walks on a tick look's news, the thrust judged again, the law of the mode the ladder
        left flown. Returns tau (4,). (Also the engine's quiet tick broken there:
        ``Engine.finish_tick``.)"""
        news = self._surge_news(code, look)
        if news is not None:   # (as ModeLadder._update_mode on a tick look's news)
            self._walk_on_news(self.t, est, None, "watch_surge", news)
            self._thrust_on = self._thrust_is_on()
        return self._control(est)

    def _follow_took(self, out: tuple, est: Estimate, x_d: float | None, ydot_d: float | None,
                     seg) -> np.ndarray:
        """:meth:`_follow` after its law ran (``out``: ``WallFollower.tick``'s tuple; ``seg``
        the journal's segment it took the tick into, or None): the tick's raw thrust,
        saturation, integral force, errors and along-wall speed set. Returns tau (4,).
        (Also the engine's quiet tick broken after its law: ``Engine.finish_tick``.)"""
        if seg is not None:
            self._journal_t = _NAN   # (the law took the tick into the journal)
        sp = self.follower.setpoint
        tau, self.tau_raw, self.saturated, _, _, e_x, e_psi, e_z, e_ydot, self.tau_i = out
        self.ydot_d_in_force = sp.ydot_d if ydot_d is None else float(ydot_d)
        self.errors = {"e_x": e_x if x_d is None else float(est.x - sp.x_d),   # (x - x_d)
                       "e_psi_deg": math.degrees(e_psi), "e_z": e_z, "e_ydot": e_ydot}
        return tau

    def _hold_off(self, est: Estimate, z_d: float | None = None) -> np.ndarray:
        """LOST WALL, TOO NEAR on dead reckoning and the lost-wall FAILSAFE's "hold" and
        "surface": eqs. 7-8 on the dead-reckoned estimate, the same law the wall modes fly,
        its integrators running (the distance integrator already holds the force of a
        steady current when the wall is lost, and goes on learning it), holding the last
        known wall at :meth:`_hold_off_m` (x_d, or farther as sigma_x grows), psi_d, z_d (or
        ``z_d``: 0 for "surface"), no along-wall motion. Without dead reckoning (the DVL or
        gyro gone) station keeping (:meth:`_station_keep`) until the navigation failsafe."""
        if not (est.dead_reckoning and math.isfinite(est.x) and math.isfinite(est.psi)
                and math.isfinite(est.z)):
            self.ydot_d_in_force = 0.0
            return self._station_keep(est, z_d)
        return self._follow(est, self._hold_off_m(est), z_d, 0.0)

    def _station_keep(self, est: Estimate, z_d: float | None = None,
                      hold_position: bool = False) -> np.ndarray:
        """SEARCHING (and LOST WALL or FAILSAFE hold / surface without dead reckoning; the
        depth row of IDENT and of the evasion): hold depth (heave rows of eqs. 7-8, with the
        depth integrator, which keeps running: depth does not need the wall), zero surge and
        sway velocity, yaw rate zero or the search rate; no wall terms (their integrators
        hold). ``z_d``: the depth to hold instead of the setpoint's, m. ``hold_position``
        (SEARCHING): also hold the dead-reckoned point where station keeping began, beyond
        a deadband (:class:`core.station.StationHold`), so that a current does not carry the
        vehicle away (or into a wall it can no longer see)."""
        g = self.follower.gains
        z_d = self.follower.z_d_held(z_d)   # (no deeper than the floor allows)
        z = est.z if est.z is not None and math.isfinite(est.z) else z_d
        phi = est.phi if math.isfinite(est.phi) else 0.0
        theta = est.theta if math.isfinite(est.theta) else 0.0
        e_z = z - z_d
        # eq. 7's heave
        (_, _, w_d), _ = kinematic_control(0.0, e_z, 0.0, phi, theta, 0.0, 0.0, g.kinematic,
                                           0.0)
        r_d = math.radians(self.config.search_yaw_rate_deg_s)
        nu = np.array([_finite(est.u), _finite(est.v), _finite(est.w), 0.0, 0.0, _finite(est.r)])
        u_d = v_d = f_x = f_y = 0.0
        if hold_position:
            dt = self.config.period_s
            hold = self.station_hold
            if hold is None or hold.t_last < self.t - 1.5 * dt:  # station keeping (re)starts here
                hold = self.station_hold = StationHold(self.t)
            t_obs = self.config.current_observer_s
            if t_obs > 0.0:   # a current's force learnt from the DVL and the thrust (core.station)
                M, Dl, Dq, tau_max = self.model.M, self.model.Dl, self.model.Dq, self.model.tau_max
                hold.observe(float(nu[0]), float(nu[1]), float(self.tau[0]), float(self.tau[1]),
                             (float(M[0, 0]), float(M[1, 1])),
                             ((float(Dl[0]), float(Dl[1])), (float(Dq[0]), float(Dq[1]))),
                             t_obs, dt, (float(tau_max[0]), float(tau_max[1])))
            u_d, v_d, f_x, f_y = hold.step(float(nu[0]), float(nu[1]), float(nu[5]), dt, self.t,
                                           g.kx, g.ki_x, (float(self.model.tau_max[0]),
                                                          float(self.model.tau_max[1])))
        tau_raw = dynamic_control(np.array([u_d, v_d, w_d, r_d]), np.zeros(4), nu, phi, theta, 0.0,
                                  0.0, e_z, 0.0, self.model.terms, g.dynamic,
                                  self.follower.lever_arm[0])
        if f_x or f_y:
            tau_raw = tau_raw + np.array([f_x, f_y, 0.0, 0.0])
        fz = float(self.follower.integral_force[2])  # a world-frame (down) force: J1^T [0, 0, fz]
        tau_raw = tau_raw + integral_force_at_co(np.array([0.0, 0.0, fz]), phi, theta, 0.0)
        tau, sat = saturate(tau_raw, self.model.tau_max)
        self.follower.note_saturation(sat)
        self.follower.integrate((0.0, 0.0, e_z), self.config.period_s, axes=(False, False, True))
        self.tau_i = np.array([0.0, 0.0, fz])
        self.tau_raw, self.saturated = tau_raw, sat
        self.errors = {"e_x": None, "e_psi_deg": None, "e_z": e_z, "e_ydot": None}
        return tau
