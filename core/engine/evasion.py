"""The surge-fault evasion: the surge monitor's verdict, the evasion (TOO NEAR), its hold off
the wall once clear, its end (SERVOING when the surge responds again) and its thrust; the
guards and actions of the ladder's evasion stage (core.modes.TRANSITIONS).

A surge fault never disarms (safety review 18, finding 2). Sessions 16-17 cut the thrust once
clear of the wall (a thruster that ignores its command stops only unpowered) when the distance
integrator said the sea was calm (:func:`sea_calm`). That word dates from before the fault: the
evasion's law freezes the integrator, and while the stuck thruster is powered neither the surge
monitor's residual nor a station observer can tell the sea from its force; the fixes and the DVL
both measure over ground, so their agreement says nothing of a current either. A current
beginning at or after the fault (paper-calm, X stuck astern at 61 s, 0.1 m/s onto the wall from
62 s, 70 s or 90 s) was not seen: cut at 4.5 m, it set the drifting vehicle onto the wall (351
contacts), and the cut's alarm could not help, for a disarmed vehicle may be powered again only
by the operator's arm ("disarmed means zero thrust"). Only an unpowered drift would show the
sea, and then nothing may act on it. So the operator's arm is kept: pushed ahead, the evasion
holds off the wall with sway and yaw until the surge responds again (:func:`evasion_holds_clear`,
whatever the integrator said); pushed astern (running away from the wall), its mirror image
(:func:`surge_pushed_astern_evades`: left to the ladder, the vehicle ran out of the sonar's reach
and 0.2 m/s set it back onto the wall). :func:`sea_calm` and :func:`sea_may_push` now word what
the integrator said in those reasons. A powered stuck thruster carries the vehicle along the
wall (~0.5 m/s with 20 N stuck): in the 16 m tank it reached the side wall (session 19: 73
contacts in 0.1 m/s), the detector having taken the side wall ahead for the wall evaded. So
during an evasion a fix of another wall is refused (:meth:`Evasion._evasion_fix`) and the hold
turns the run back within :data:`EVADE_RUN_M` of where it began (:meth:`Evasion._run_bounded`);
the heading found on the frozen integrator's word is raised to its bound on the live evidence of
closing (:meth:`Evasion._heading_live`); a link fault's keep-clear flies the evasion on
(core.engine.ladder ``keep_clear_through_link_fault``), and so does a navigation FAILSAFE's
(core.engine.watchdog ``latch_failsafe``, session 20: dropped, 129 contacts with the gyro
invalid in 0.1 m/s), without the gyro on the autopilot's attitude yaw
(:meth:`Evasion._heading_without_gyro`), without the DVL its run dead-reckoned at the speed it
had (:meth:`Evasion._run_bounded`).
"""
from __future__ import annotations

import math
from dataclasses import replace as _replace

import numpy as np

from core.actuator_monitor import EVENTS, surge_step_sonar
from core.control import EVADE_HEADING_DEG, evasion_control, evasion_heading, saturate
from core.fossen import terminal_speed, wrap
from core.fusion import Estimate, distance_rate
from core.engine.config import DVL_FRESH_S, EVADE_SIDE_DEG, TOO_NEAR_HYSTERESIS_M
from core.engine.ladder import contradicts
from core.engine.machine import (TICK_LOOKS, Calm, EvasionState, Situation,
                                 action, guard, quiet)
from core.engine.telemetry import _finite


#: the body velocity the surge monitor takes without a fresh DVL (no balance without it)
_NO_NU = (math.nan,) * 6
#: a fix captured within this of the tick, s, is the sonar's word on a surge fault's verdict
#: (:func:`sonar_disagrees`)
SONAR_AGREES_S = 1.0
#: the force onto the wall, N, from which the evasion's heading counts a current the distance
#: integrator learnt (:func:`sea_current_mps`)
SEA_PUSH_N = 1.0
#: a current under this, m/s, is what the distance integrator's word calls calm
#: (:func:`sea_calm`; session 17 cut a surge fault's thrust on it)
CALM_SEA_MPS = 0.01
#: the distance integrator has learnt the sea this many of its time constants after it
#: started over (:func:`sea_calm`: 1 - e^-3, 95 % of a steady push)
LEARNT_TIME_CONSTANTS = 3.0
#: a holding evasion's sway fades from full at the clear distance to none this far beyond
#: it, m (:meth:`Evasion._evade_control`)
EVADE_HOLD_BAND_M = 0.5
#: a holding evasion turns the stuck surge's run back once it has carried the vehicle this
#: far along the wall from where the hold began, m, dead-reckoned (:meth:`Evasion._run_bounded`:
#: in the 16 m tank the run went on into the side wall)
EVADE_RUN_M = 1.5
#: ... each tick with a fresh DVL the run's speed (``EvasionState.run_mps``, dead-reckoning
#: the run without it) moves by this share of |ydot| (50 Hz: ~2 s)
EVADE_RUN_LEARN = 0.01
#: stuck ahead, a turn back passes facing away from the wall: the heading it ends on is set
#: once the heading is within this of facing away, deg
EVADE_TURN_VIA_DEG = 30.0
#: stuck ahead, this long after the evasion began (its turn made, its speeds settled) a
#: vehicle still closing on the wall says the heading is too small for the sea there is, s
#: (:meth:`Evasion._heading_live`)
EVADE_SETTLE_S = 4.0
#: the reason a fix of another wall is refused during an evasion (:meth:`Evasion._evasion_fix`)
OTHER_WALL_REASON = "another wall during the surge evasion"
#: an evasion flown on through a navigation FAILSAFE without the gyro steers on the
#: autopilot's ATTITUDE while its latest sample is this fresh, s (:meth:`Evasion._heading_without_gyro`)
ATT_FRESH_S = 0.5
#: ... and its yaw rate is the attitude's yaw's slope over this span, s (20 Hz, 0.5 deg of
#: noise: ~0.03 rad/s)
ATT_RATE_SPAN_S = 0.3
#: ... the attitude's yaws kept this long, s (a fix's capture looked up in them)
ATT_HISTORY_S = 1.5
#: ... the gyro is fresh while its last sample taken is this young, s (100 Hz: 10 samples
#: missed; :func:`gyro_fresh`)
EVADE_GYRO_FRESH_S = 0.1
#: ... while it is, each new attitude sample moves the wall's normal in the attitude's yaw
#: by this share of its difference with the estimate (20 Hz: ~1 s to follow)
ATT_OFF_LEARN = 0.05
#: ... and each accepted fix corrects the wall's normal in the attitude's yaw by this share of
#: its disagreement (2 Hz: ~2.5 s to follow; the fixes' 1 deg of noise averaged)
ATT_OFF_GAIN = 0.2
_TWO_PI = 2.0 * math.pi
#: ... stuck ahead, the sonar's silence allowed this long beyond ``lost_wall_timeout_s``
#: before it ends the evasion flown on in a FAILSAFE, s (a turn back faces away from the wall
#: for 3-5 s: :meth:`Evasion._evasion_turning_blind`)
EVADE_TURN_BLIND_S = 5.0
#: stuck ahead (the run nose first), another wall's fix this near turns the run back, m
#: (:meth:`Evasion._wall_ahead`: ~0.45 m/s with 16 N stuck stops within ~1 m of the turn)
EVADE_AHEAD_M = 3.0


def gyro_fresh(fu, t: float) -> bool:
    """The estimator's yaw rate at ``t`` is a fresh gyro sample's: one taken within
    :data:`EVADE_GYRO_FRESH_S`, the sonar's or the attitude's verdict not refusing the gyro
    (beyond it ``core.fusion.dead_reckoning_inputs`` holds the last sample's rate for
    ``gyro_timeout_s``, then 0)."""
    return fu.gyro_contradicted_t is None and fu.gyro_sample_age(t) <= EVADE_GYRO_FRESH_S


def sonar_disagrees(e, s: Situation) -> str | None:
    """Before the evasion holds clear on the estimate's word (clear of the wall, opening:
    the DVL's velocity), the sonar must not disagree: the newest fix, captured
    within :data:`SONAR_AGREES_S`, one that contradicts the estimate (``ladder.contradicts``:
    strong, rejected by the innovation gate or the jump rule alone), says the estimate is not
    where the wall is. A DVL sample gone
    wrong moves the estimate and feeds the monitor alike ("pushed astern, opening"), while
    the sonar still sees the wall where it is. Returns why the sonar disagrees; None when it
    does not (its fixes accepted: the estimate's distance and its rate agree with them) or
    has no fresh strong fix (the monitor's word stands, as before)."""
    fix = e.last_fix
    if (fix is None or not math.isfinite(fix.t) or s.t - fix.t > SONAR_AGREES_S
            or not contradicts(e, fix)):
        return None
    return (f"the sonar disagrees: a fix at {fix.x:.2f} m ({fix.inliers} inliers) rejected "
            f"against the estimate's {s.est.x:.2f} m ({fix.reason}): the DVL's velocity or "
            f"the estimate is wrong, not disarmed")


def _held_N(e) -> float:
    """The force the wall modes' distance integrator holds off the wall, N
    (``WallFollower.integral_force``, into the wall, negated)."""
    return -float(e.follower.integral_force[0])


def integrator_time_constant_s(e) -> float:
    """The time in which the distance integrator learns a steady push, s: the distance loop's
    stiffness (eq. 7's k_x through eq. 8's k_u and the surge row's linear damping,
    ``k_x (k_u + X_u)``, ~22 N/m with the default gains) over ``ki_x`` (11 s); inf when
    ``ki_x`` is 0 (it learns nothing)."""
    g = e.follower.gains
    if not g.ki_x > 0.0:
        return math.inf
    return g.kx * (g.ku + float(e.model.Dl[0])) / g.ki_x


def sea_calm_limit_N(e) -> float:
    """The force, N, of the current :data:`CALM_SEA_MPS` on the hull (the surge row's
    damping, ``X_u c + X_u|u| c^2``): below it the integrator's word is that nothing pushes."""
    m, c = e.model, CALM_SEA_MPS
    return float(m.Dl[0]) * c + float(m.Dq[0]) * c * c


def sea_calm(e, s: Situation) -> str | None:
    """What the distance integrator said of a calm sea before a surge fault, for the
    reasons of :func:`evasion_holds_clear` and :func:`surge_pushed_astern`, or None when it
    did not say so (:func:`sea_may_push` then words why). It is no evidence that nothing will
    set the vehicle onto the wall (the module's note: session 17 cut the thrust on it, and a
    current rising at or after the fault set the cut vehicle onto the wall). The one witness
    of the sea before the fault is the wall modes' distance integrator
    (``WallFollower.integral_force``: the surge monitor's residual and a station observer's
    estimate cannot tell the sea from the stuck thruster's own force while it is powered;
    the evasion's law leaves the integrators frozen), and it speaks only when

    - it is on (``ki_x`` > 0: else it holds 0 whatever the sea), and
    - it has learnt: it started over from zero (an arm, a disarmed tick, a corner turn, its
      gain changed: ``WallFollower.integral_from``) at least :data:`LEARNT_TIME_CONSTANTS`
      of its time constants ago (:func:`integrator_time_constant_s`: 95 % of a steady push),
      and
    - what it holds off the wall is below the force of a current of :data:`CALM_SEA_MPS`
      (:func:`sea_calm_limit_N`; a push away from the wall counts as calm).

    A calm sea says so (the waves' mean push is within +-0.3 N of 0; a 0.02 m/s current
    holds 0.1-0.3 N, 0.04 m/s 0.5-0.7 N). Returns the evidence, worded for the reason."""
    held = _held_N(e)
    if not (_integrator_tells(e, s.t) and held < sea_calm_limit_N(e)):
        return None
    return (f"nothing pushed it onto the wall before the fault (the distance integrator, "
            f"learning for {s.t - e.follower.integral_from:.0f} s, holds {held:+.2f} N off it, "
            f"under a {CALM_SEA_MPS:g} m/s current's {sea_calm_limit_N(e):.2f} N), but a sea "
            f"rising since goes unseen (the integrator frozen)")


def sea_may_push(e, s: Situation) -> str:
    """Why :func:`sea_calm` does not say calm: what the reason of a hold (or of the astern
    fault's alarm) says of the sea."""
    tc = integrator_time_constant_s(e)
    if tc == math.inf:
        return ("nothing tells the sea (the distance integrator is off, ki_x 0): it may push "
                "it onto the wall")
    learnt = s.t - e.follower.integral_from
    if not _integrator_tells(e, s.t):
        since = ("since an integral gain changed" if learnt != learnt
                 else f"for {learnt:.1f} s since it started over")
        return (f"nothing tells the sea yet (the distance integrator has learnt only {since}, "
                f"under {LEARNT_TIME_CONSTANTS:g} x its {tc:.0f} s): it may push it onto the "
                f"wall")
    return (f"the sea pushes it onto the wall (the distance integrator held {_held_N(e):.1f} N "
            f"off it before the fault: a current)")


def sea_word(e, s: Situation) -> str:
    """What the reasons of a surge fault kept armed say of the sea: :func:`sea_calm`'s words,
    else :func:`sea_may_push`'s."""
    calm = sea_calm(e, s)
    return sea_may_push(e, s) if calm is None else calm


def _integrator_tells(e, t: float) -> bool:
    """The distance integrator is on and has learnt the sea by ``t`` (s): :func:`sea_calm`'s
    first two conditions."""
    tc = integrator_time_constant_s(e)
    return tc < math.inf and t - e.follower.integral_from >= LEARNT_TIME_CONSTANTS * tc


def sea_current_mps(e, t: float) -> float:
    """The speed at which the sea sets the vehicle onto the wall at ``t``, m/s, for the
    evasion's heading: when the distance integrator has learnt the sea (:func:`sea_calm`'s
    conditions) and holds at least :data:`SEA_PUSH_N` off the wall, the current whose drag
    on the hull is that force (:func:`core.fossen.terminal_speed` of the surge row's
    damping), 0 when it holds less; when it cannot tell (ki_x 0, not learnt), inf: the worst
    current, the heading at its upper bound (``core.control.EVADE_HEADING_DEG``; with
    ki_x 0 in 0.2 m/s the current-blind 67 deg closed on the wall)."""
    if not _integrator_tells(e, t):
        return math.inf
    held = _held_N(e)
    if not held >= SEA_PUSH_N:
        return 0.0
    m = e.model
    return terminal_speed(held, float(m.Dl[0]), float(m.Dq[0]))


def _clear_distance(e) -> float:
    """The distance beyond which an evasion is clear of the wall, m: max(x_d, standoff +
    0.2 m), its hold band (:data:`EVADE_HOLD_BAND_M` beyond it) ending within the sonar's
    reach (``Engine.reach_m``: held beyond it, the wall leaves the fan) while that leaves it
    beyond standoff + 0.2 m."""
    floor = e.config.min_standoff_m + TOO_NEAR_HYSTERESIS_M
    clear = max(e.follower.setpoint.x_d, floor)
    return min(clear, max(floor, e.reach_m() - EVADE_HOLD_BAND_M))


def _evasion_clear(e, s: Situation) -> float | None:
    """An evasion under way clear of the wall (the estimate's x >= :func:`_clear_distance`),
    opening and the sonar not disagreeing: the clear distance, m; else None."""
    if e.mode_state.evasion is None:
        return None
    m, x = e.surge_monitor, s.est.x
    clear = _clear_distance(e)
    if (math.isfinite(x) and x >= clear and m.closing_mps <= -m.config.closing_min_mps
            and sonar_disagrees(e, s) is None):
        return clear
    return None


class Evasion:
    """Surge-fault evasion (a part of :class:`core.engine.Engine`)."""

    def _watch_surge(self, t: float, est: Estimate) -> str | None:
        """Feed the surge monitor the surge thrust sent last tick, the DVL's body velocity
        (NaN when older than ``DVL_FRESH_S``: no balance without it) and the closing speed of
        the sonar point (eq. 2's distance rate, NaN without a heading)."""
        look = self._surge_look(t, est)
        if look is None:
            return self.surge_monitor.update(t, float(self.tau[0]), _NO_NU, math.nan)
        # the closing speed and the monitor's step in one compiled call (surge_step_sonar)
        return self._surge_news(surge_step_sonar(*look), look)

    def _surge_look(self, t: float, est: Estimate) -> tuple | None:
        """The arguments of the monitor's compiled step on a fresh DVL velocity
        (:func:`core.actuator_monitor.surge_step_sonar`: the monitor's window, state and
        constants, ``t``, the surge thrust sent last tick, the estimate's ``u, v, w, r,
        phi, theta`` (each :func:`_finite`'d), ``psi`` and the sonar's lever arm along x);
        None when the DVL's velocity is older than ``DVL_FRESH_S`` (or none yet)."""
        dvl_t = self._nav_t.get("dvl")
        if dvl_t is None or not t - dvl_t <= DVL_FRESH_S:
            return None
        u, v, w, r, phi, theta = est.u, est.v, est.w, est.r, est.phi, est.theta
        try:   # each _finite'd: the same six when all are finite numbers (the fusion's are)
            finite = math.isfinite(u + v + w + r + phi + theta)
        except TypeError:
            finite = False
        if not finite:
            u, v, w, r = _finite(u), _finite(v), _finite(w), _finite(r)
            phi, theta = _finite(phi), _finite(theta)
        mon = self.surge_monitor
        return (mon._buf, mon._st, mon._k, t, float(self.tau[0]), u, v, w, r, phi, theta,
                est.psi, float(self.follower.lever_arm[0]))

    def _surge_news(self, code: int, look: tuple) -> str | None:
        """The monitor's verdict from its compiled step's ``code`` on ``look``
        (:meth:`_surge_look`): the event, or None; when the step left the tick to the
        monitor (the ring full, a window to restart), its own update."""
        if code >= 0:
            return EVENTS[code]
        # (nothing done: the ring full; the monitor's own update grows it and steps)
        _, _, _, t, X, u, v, w, r, phi, theta, psi, lever_x = look
        closing = math.nan
        if math.isfinite(psi):
            closing = -distance_rate(psi, phi, theta, (u, v + lever_x * r, w))
        return self.surge_monitor.update(t, X, (u, v, w, 0.0, 0.0, r), closing)

    def _evade_in_failsafe(self, est: Estimate) -> np.ndarray:
        """A FAILSAFE's keep-clear on the sonar with a surge evasion under way: a link fault's
        (core.engine.ladder ``keep_clear_through_link_fault``) or a navigation one's
        (core.engine.watchdog ``latch_failsafe``; ``ControlLaws._law_failsafe`` calls it): the
        evasion flown on (:meth:`_evade_control`), the surge monitor fed each tick as the evasion stage
        feeds it (the ladder ends before that stage in this FAILSAFE); the surge responding
        again ends the evasion (an info alert) and the keep-clear holds off the wall with
        eqs. 7-8 from this tick."""
        if self._watch_surge(self.t, est) == "recovered":
            self.mode_state.evasion = None
            why = ("the link fault's" if self.mode_state.failsafe.link_fault
                   else "the navigation FAILSAFE's")
            self._alert("info", f"surge responding again: {self.surge_monitor.summary()}: {why} "
                                f"keep-clear holds off the wall with eqs. 7-8")
            return self._keep_clear_on_sonar(est)
        self._hold_rows_in_failsafe(est)
        return self._evade_control(est)

    def _evasion_turning_blind(self, s: Situation) -> bool:
        """A surge evasion stuck ahead flown on in a FAILSAFE (:meth:`_evade_in_failsafe`)
        whose sonar has been silent longer than ``lost_wall_timeout_s`` but not by
        :data:`EVADE_TURN_BLIND_S` more, the estimate's x and psi finite: its turns back pass
        facing away from the wall (:meth:`_run_bounded`, :meth:`_wall_ahead`), the fan off it
        for 3-5 s by design, and the sonar's timeout alone ended the evasion there, the stuck
        thrust then driving the zero-thrust vehicle onto the wall (paper-calm, x_d 1.8, X
        stuck ahead, the gyro invalid 0.5 s into the evasion: 26 contacts). Only while the
        heading is known, the gyro fresh or the attitude (:meth:`_heading_without_gyro`): the
        evasion's own heading and sway need no fix (an evasion outside a FAILSAFE flies on
        through the sonar's silence)."""
        ev, est, age = self.mode_state.evasion, s.est, s.fix_age
        if not (ev is not None and ev.force_N >= 0.0 and math.isfinite(est.x)
                and math.isfinite(est.psi)
                and age <= self.config.lost_wall_timeout_s + EVADE_TURN_BLIND_S):
            return False
        att = self.fusion._att   # (a heading meanwhile: the gyro's, or the attitude's)
        return gyro_fresh(self.fusion, s.t) or (
            att is not None and math.isfinite(att.psi) and s.t - att.t <= ATT_FRESH_S)

    def _hold_rows_in_failsafe(self, est: Estimate) -> None:
        """The evasion stage's hold rows, which the FAILSAFE's ladder does not reach (it ends at
        the latched stage), judged for an evasion flown on in it (:meth:`_evade_in_failsafe`):
        clear of the wall, the hold begins (:func:`evasion_holds_clear`, :func:`hold_clear`:
        its sway by the distance, its run along the wall bounded); holding and nearing the
        wall, the alarm (:func:`evasion_hold_nearing`, :func:`note_hold_nearing`). Each an
        alarm "FAILSAFE: <the row's reason>" (the mode stays FAILSAFE). Without them an
        evasion not yet holding when the fault came never held, its run along the wall
        unbounded (paper-calm, x_d 1.8, X stuck ahead, the gyro invalid 0.5 s into the
        evasion: the hold now begins at 30.9 s, as without the fault)."""
        s = Situation(self, self.t, est)
        for row, act in ((evasion_holds_clear, hold_clear),
                         (evasion_hold_nearing, note_hold_nearing)):
            why = row(self, s)
            if why is not None:
                self._alert("alarm", f"FAILSAFE: {why}")
                act(self, s)

    def _evading_on_sonar_words(self, s: Situation) -> str:
        """The words of a navigation FAILSAFE's reason when a surge evasion under way goes on
        (core.engine.watchdog ``keep_clear_after_navigation_loss``): the surge fault, the
        evasion's heading and hold, on what it steers without the gyro (the attitude's yaw,
        :meth:`_heading_without_gyro`) or the DVL (the fixes' distance; the run along the
        wall dead-reckoned at the speed it had: :meth:`_run_bounded`)."""
        ev, est = self.mode_state.evasion, s.est
        way = "ahead" if ev.force_N >= 0.0 else "astern"
        hold = "holding off the wall" if ev.holding else "full sway off the wall"
        without = []
        if self._nav_stale("gyro", s.t):
            att = self.fusion._att
            without.append("its heading the autopilot's attitude yaw, corrected by the "
                           "fixes (no gyro)" if att is not None and math.isfinite(att.psi)
                           and s.t - att.t <= ATT_FRESH_S
                           else "its heading from the sonar's fixes alone (no gyro, no fresh "
                                "attitude)")
        if self._nav_stale("dvl", s.t):
            without.append("its distance from the sonar's fixes, its run along the wall "
                           "dead-reckoned at the speed it had (no DVL)")
        return (f"the surge evasion goes on (surge not responding since {ev.since:.1f} s, about "
                f"{ev.force_N:+.0f} N {way}: yawing to {math.degrees(ev.psi_e):+.0f} deg, "
                f"{hold}) on the sonar (a fix {s.fix_age:.1f} s old puts the wall {est.x:.2f} m "
                f"away)" + "".join(f", {w}" for w in without)
                + ", zero thrust if the sonar goes too")

    def _heading_without_gyro(self, est: Estimate) -> Estimate:
        """The estimate an evasion steers on (:meth:`_evade_control`): the estimate's own
        while the gyro is fresh (:func:`gyro_fresh`); without it (its samples missing,
        invalid or refused: the navigation FAILSAFE follows a second later, and the evasion
        goes on through it) the estimator holds the last rate ``gyro_timeout_s``, then psi is
        the last fix's and the yaw rate 0 (``core.fusion.dead_reckoning_inputs``), and the
        evasion's yaw loop (``core.control.evasion_control``, 4 rad/s) swung on them:
        ev2_gyro_invalid_70 (X stuck at 61 s, 0.1 m/s from 62 s, the gyro invalid 70-130 s),
        flying the evasion so, 151 contacts.

        The autopilot's ATTITUDE (20 Hz, 0.5 deg of yaw noise; an AHRS of its own) gives the
        heading then: its yaw is absolute, the estimate's psi the wall's, and the difference,
        the wall's normal in the attitude's yaw (``EvasionState.att_off``), is learnt while the
        gyro is fresh (:data:`ATT_OFF_LEARN` of each new attitude sample's difference with the
        estimate's psi at its time) and corrected by each accepted fix once it is gone
        (:data:`ATT_OFF_GAIN` of the fix's psi against the attitude's yaw at its capture).
        Without the gyro, while the attitude is fresh (its latest sample within
        :data:`ATT_FRESH_S`), psi is the attitude's yaw less that, carried to the tick on the
        attitude's yaw rate (its slope over :data:`ATT_RATE_SPAN_S`, ~0.03 rad/s of noise),
        which is the law's yaw rate; the estimator's psi is set to it each tick (as the
        scanning sonar's verdict turns it, ``WallEstimator.judge_gyro_by_attitude``), so that
        its gate and the other-wall rule judge the fixes on it. Turned by the attitude's turn
        alone, each fix's restart (psi at its capture, the ticks since on a yaw rate of 0) lost
        the turn since the capture (11 deg in a 0.9 rad/s turn: the fan, held at 80 deg, lost
        the wall). Without a fresh attitude, the estimate's (psi from the fixes alone).
        Returns the estimate for this tick's law."""
        ev, fu, t = self.mode_state.evasion, self.fusion, self.t
        att = fu._att
        if (att is None or not math.isfinite(att.psi) or not t - att.t <= ATT_FRESH_S
                or not math.isfinite(est.psi)):
            return est
        hist, off, fix_t = ev.att_yaw, ev.att_off, ev.att_fix_t
        new = not hist or hist[-1][0] != att.t
        if new:
            hist = tuple(h for h in hist if h[0] >= att.t - ATT_HISTORY_S) \
                + ((float(att.t), float(att.psi)),)
        if gyro_fresh(fu, t):
            if new:
                d = math.remainder(att.psi - fu.predicted_at(att.t)[1], _TWO_PI)
                off = d if not math.isfinite(off) else \
                    off + ATT_OFF_LEARN * math.remainder(d - off, _TWO_PI)
                self.mode_state.evasion = _replace(ev, att_yaw=hist, att_off=off)
            return est
        if not math.isfinite(off):   # (no attitude while the gyro was fresh)
            off = math.remainder(att.psi - est.psi, _TWO_PI)
        fix = self.last_fix
        if (fix is not None and fix.accepted and fix.t > fix_t and math.isfinite(fix.psi)
                and hist[0][0] <= fix.t):
            yaw = [y for ty, y in hist if ty <= fix.t][-1]
            off += ATT_OFF_GAIN * math.remainder(yaw - fix.psi - off, _TWO_PI)
            fix_t = fix.t
        self.mode_state.evasion = _replace(ev, att_yaw=hist, att_off=off, att_fix_t=fix_t)
        recent = [h for h in hist if h[0] >= att.t - ATT_RATE_SPAN_S]
        (t0, y0), (t1, y1) = recent[0], recent[-1]
        rate = math.remainder(y1 - y0, _TWO_PI) / (t1 - t0) if t1 > t0 else 0.0
        turn = math.remainder(att.psi - off + rate * (t - att.t) - est.psi, _TWO_PI)
        if turn != 0.0:
            fu._shift_psi(turn)
        return _replace(est, psi=est.psi + turn, r=rate)

    def _evasion_fix(self, fix):
        """A fix during an evasion, refused when its wall's normal lies beyond the detector's
        ``max_jump_psi_deg`` of the estimate's at its capture: another wall's (the side wall
        ahead of the stuck surge's run, the far wall of a tank). The evasion yaws the fan along
        the wall it evades, and the detector's re-acquisition rule (fixes that agree with one
        another, refused for ``reacquire_frames``) took the side wall for it: tank-circuit, X
        stuck astern at 61 s, the estimate on the north wall at 67 s and on the east wall at
        85 s, the hold then holding off the wrong wall. Such a fix (accepted, or refused by the
        gate for its innovation or jump) is refused with :data:`OTHER_WALL_REASON`: it neither
        moves the estimate nor counts as the sonar disagreeing (``sonar_disagrees``,
        ``Engine._sonar_outranks``); x and psi are dead-reckoned on the DVL and the gyro until a
        fix of the wall evaded comes. Other fixes unchanged."""
        psi_est = self.fusion.predicted_at(fix.t)[1]
        if not (math.isfinite(psi_est) and math.isfinite(fix.psi)):
            return fix
        off = wrap(fix.psi - psi_est)
        if abs(off) <= math.radians(self.detector.config.max_jump_psi_deg):
            return fix
        self._wall_ahead(fix, off)
        return _replace(fix, accepted=False,
                        reason=f"{OTHER_WALL_REASON}: its normal {math.degrees(off):+.0f} deg "
                               f"off the wall evaded's (the detector: {fix.reason})")

    def _wall_ahead(self, fix, off: float) -> None:
        """Stuck ahead the evasion runs nose first along the wall it evades: another wall's
        fix (:meth:`_evasion_fix`; ``off`` its normal's angle from the wall evaded's, rad)
        within :data:`EVADE_AHEAD_M`, with ``min_inliers``, across the run's way (``off``
        within 60-120 deg, on the side the run goes: a wall at +y has ``off`` -90 deg), is the
        wall ahead of the run (a tank's side wall: tank-circuit, X
        stuck ahead at 61 s with x_d 1.2 m, the run from 64.8 s reached the north wall 4.4 m
        ahead at 75 s and pressed on it for 48 s). The run turns back as the hold's bound turns
        it (:meth:`_run_bounded`: through facing away from the wall evaded, then to the mirror
        heading), once: not while a turn is under way. An info alert says so."""
        ev = self.mode_state.evasion
        run = math.copysign(1.0, ev.force_N * ev.psi_e)   # the way the stuck surge drives (+-y)
        if (ev.force_N < 0.0 or ev.turn_to is not None or not math.isfinite(fix.x)
                or fix.x > EVADE_AHEAD_M or fix.inliers < self.detector.config.min_inliers
                or not math.radians(60.0) <= abs(off) <= math.radians(120.0)
                or run * off > 0.0):
            return
        self.mode_state.evasion = _replace(ev, psi_e=math.copysign(math.pi, ev.psi_e),
                                           turn_to=-ev.psi_e)
        self._alert("info", f"surge evasion: another wall {fix.x:.2f} m ahead of the run: "
                            f"turning back to {math.degrees(-ev.psi_e):+.0f} deg through facing "
                            f"away from the wall")

    def _run_bounded(self, est: Estimate, ev: EvasionState) -> EvasionState:
        """A holding evasion's along-wall run bounded: the distance run since the hold began
        (``EvasionState.along_m``, the estimate's ydot each tick) beyond :data:`EVADE_RUN_M`
        the way the stuck surge drives (the sign of ``force_N sin psi_e``) turns the heading
        back to its mirror image, ``-psi_e``, so that the vehicle goes to and fro within
        +-:data:`EVADE_RUN_M` of where the hold began (plus the turns' overshoot, ~1.3 m)
        whatever lies along the wall. Stuck astern the turn passes facing the wall (the stuck
        thrust then pushes off it, the fan on the wall); stuck ahead it passes facing away from
        the wall (``turn_to``: the heading first to +-pi, then to the mirror image once within
        :data:`EVADE_TURN_VIA_DEG` of it), never the stuck thrust into the wall. Returns the
        evasion state in force (``mode_state.evasion``), an info alert at each turn.

        Without a fresh DVL (a navigation FAILSAFE flying the evasion on: its velocity is
        then 0, and the run went on along the wall past its end, the sonar lost:
        ev2_dvl_lock_loss_66) the run is dead-reckoned at the speed it had
        (``EvasionState.run_mps``, the low-passed |ydot| of the hold while the DVL was
        fresh, :data:`EVADE_RUN_LEARN`) the way the stuck surge drives; the turn's alert names
        it. Not known (the DVL lost before the hold), the run is not counted."""
        dvl_t = self._nav_t.get("dvl")
        run = ev.run_mps
        if dvl_t is not None and self.t - dvl_t <= DVL_FRESH_S:
            ydot = est.ydot if math.isfinite(est.ydot) else 0.0
            run = abs(ydot) if not math.isfinite(run) else run + EVADE_RUN_LEARN * (abs(ydot) - run)
            how = ""
        else:
            ydot = math.copysign(run, ev.force_N * ev.psi_e) if math.isfinite(run) else 0.0
            how = (f", dead-reckoned at the run's {abs(ydot):.2f} m/s without the DVL" if
                   math.isfinite(run) else "")
        along = ev.along_m + ydot * self.config.period_s
        psi_e, turn_to = ev.psi_e, ev.turn_to
        if turn_to is not None:
            ev = self._turn_through(est, ev)
            psi_e, turn_to = ev.psi_e, ev.turn_to
        elif math.copysign(1.0, ev.force_N * ev.psi_e) * along > EVADE_RUN_M:
            if ev.force_N >= 0.0:   # ahead: through facing away from the wall
                psi_e, turn_to = math.copysign(math.pi, ev.psi_e), -ev.psi_e
            else:                   # astern: through facing the wall
                psi_e = -ev.psi_e
            self._alert("info", f"surge evasion: {along:+.1f} m along the wall since the hold "
                                f"began{how}: turning back to {math.degrees(-ev.psi_e):+.0f} deg "
                                f"(the stuck surge's run kept within {EVADE_RUN_M:g} m)")
        ev = _replace(ev, along_m=along, psi_e=psi_e, turn_to=turn_to, run_mps=run)
        self.mode_state.evasion = ev
        return ev

    def _turn_through(self, est: Estimate, ev: EvasionState) -> EvasionState:
        """A turn back stuck ahead under way (``turn_to``): within :data:`EVADE_TURN_VIA_DEG`
        of facing away from the wall, the heading goes on to ``turn_to``. Returns the evasion
        state in force."""
        if not (math.isfinite(est.psi)
                and abs(wrap(est.psi - math.pi)) <= math.radians(EVADE_TURN_VIA_DEG)):
            return ev
        ev = _replace(ev, psi_e=ev.turn_to, turn_to=None)
        self.mode_state.evasion = ev
        return ev

    def _heading_live(self, est: Estimate, ev: EvasionState) -> EvasionState:
        """Stuck ahead, not yet holding: the heading raised to the bound of
        ``core.control.EVADE_HEADING_DEG`` when the vehicle still closes on the wall
        :data:`EVADE_SETTLE_S` after the evasion began (the surge monitor's mean closing speed,
        the DVL over ground and the heading: live, where the heading's word on the sea,
        :func:`sea_current_mps`, is the distance integrator's, frozen since the fault). A
        current rising after the fault is what it sees: the heading found for the calm sea
        closed on the wall. A warning says so. Returns the evasion state in force."""
        m, bound = self.surge_monitor, math.radians(EVADE_HEADING_DEG[1])
        if (ev.holding or ev.force_N < 0.0 or abs(ev.psi_e) >= bound
                or self.t - ev.since < EVADE_SETTLE_S
                or not m.closing_mps >= m.config.closing_min_mps):
            return ev
        ev = _replace(ev, psi_e=math.copysign(bound, ev.psi_e))
        self.mode_state.evasion = ev
        self._alert("warning", f"surge evasion still closing on the wall at "
                               f"{m.closing_mps:.2f} m/s {self.t - ev.since:.0f} s on (a sea the "
                               f"frozen distance integrator did not see): heading raised to "
                               f"{math.degrees(ev.psi_e):+.0f} deg")
        return ev

    def _evade_control(self, est: Estimate) -> np.ndarray:
        """The evasion's thrust: depth held as in station keeping (eq. 7-8's heave row),
        surge, sway and yaw from :func:`core.control.evasion_control`, to a heading raised on
        live evidence (:meth:`_heading_live`) and, holding, turned back to bound the run along
        the wall (:meth:`_run_bounded`)."""
        self._station_keep(est)
        est = self._heading_without_gyro(est)
        ev = self.mode_state.evasion
        if ev.holding:
            ev = self._run_bounded(est, ev)
        elif ev.turn_to is not None:   # (a wall ahead turned the run back: _wall_ahead)
            ev = self._turn_through(est, ev)
        else:
            ev = self._heading_live(est, ev)
        psi = est.psi if math.isfinite(est.psi) else ev.psi_e
        nu = np.array([_finite(est.u), _finite(est.v), _finite(est.w), 0.0, 0.0, _finite(est.r)])
        xyn = evasion_control(psi, nu, ev.psi_e, self.model)
        astern = ev.force_N < 0.0   # (stuck astern: surge_pushed_astern_evades)
        if astern:   # the mirror image: half ahead, against the stuck astern
            xyn[0] = -xyn[0]
        if ev.holding:   # holding off the wall: the sway fades out beyond the clear distance
            xyn[1] *= self._hold_sway_fraction(est.x)
        tau_raw = self.tau_raw.copy()
        tau_raw[[0, 1, 3]] = xyn[[0, 1, 3]]
        tau, sat = saturate(tau_raw, self.model.tau_max)
        self.follower.note_saturation(sat)
        self.tau_raw, self.saturated = tau_raw, sat
        sp = self.follower.setpoint
        self.errors = {"e_x": est.x - sp.x_d if math.isfinite(est.x) else None,
                       "e_psi_deg": math.degrees(wrap(psi - sp.psi_d)), "e_z": self.errors["e_z"],
                       "e_ydot": None}
        return tau

    def _hold_sway_fraction(self, x: float) -> float:
        """A holding evasion's share of full sway off the wall at the wall's distance ``x``:
        1 up to the clear distance, falling linearly to 0 at :data:`EVADE_HOLD_BAND_M` beyond
        it (the stuck surge and the sea push it back: it settles within the band); 1 without
        a distance. Beyond the band the fraction goes on falling, to -1 (full sway towards the
        wall) another band out, so that it settles within the sonar's reach: stuck astern the
        stuck surge's share pushes it off the wall, and a turn back stuck ahead
        (:meth:`_run_bounded`) passes facing away from it (session 19: before, only astern;
        stuck ahead each turn carried the vehicle ~0.8 m further off, into a tank's far
        wall)."""
        if not math.isfinite(x):
            return 1.0
        return min(1.0, max(-1.0, (_clear_distance(self) + EVADE_HOLD_BAND_M - x)
                            / EVADE_HOLD_BAND_M))

# -- 4. the evasion stage's guards and actions (core.modes.TRANSITIONS, stage "evasion") -----

@action
def watch_surge(e, s: Situation) -> None:
    """The surge monitor judges every tick the ladder reaches the evasion stage (a calm tick
    that ran it, ``TICK_LOOKS``, hands its news over in ``s.looked``)."""
    looked = s.looked
    s.surge_event = (looked["watch_surge"] if looked is not None and "watch_surge" in looked
                     else e._watch_surge(s.t, s.est))


#: :func:`watch_surge` in a calm tick: ``Engine._watch_surge(t, est)``, the monitor's verdict
#: (None when it is unchanged)
TICK_LOOKS["watch_surge"] = "_watch_surge"


@guard
def surge_news(e, s: Situation) -> str | None:
    """The surge monitor's verdict changed this tick, or an evasion is under way: what the
    evasion stage's rows and its holds need (``Stage.needs``)."""
    if s.surge_event is not None or e.mode_state.evasion is not None:
        return "surge monitor's news or an evasion under way"
    return None


@quiet("surge_news")
def surge_news_calm(e, s: Situation, calm: Calm) -> float | None:
    """No evasion under way (the key): none while the monitor has no news (its tick look)."""
    return math.inf if e.mode_state.evasion is None else None


@guard
def surge_fault(e, s: Situation) -> str | None:
    """The surge monitor's fault this tick: what the fault rows' guards need (``needs``)."""
    return "surge monitor's fault" if s.surge_event == "fault" else None


@guard
def evading(e, s: Situation) -> str | None:
    return "evading" if e.mode_state.evasion is not None else None


def _pushed_astern(e, s: Situation) -> bool:
    """The surge monitor's fault, pushed astern against a command ahead (running away from
    the wall: no danger of contact), no evasion under way."""
    return (s.surge_event == "fault" and e.mode_state.evasion is None
            and e.surge_monitor.direction < 0)


@guard
def surge_pushed_astern(e, s: Situation) -> str | None:
    """The surge monitor's fault pushed astern (:func:`_pushed_astern`) while the sonar
    disagrees with the estimate (:func:`sonar_disagrees`: the DVL's velocity, which feeds the
    monitor, may be what is wrong): the operator's alarm, the ladder goes on (moving away
    from the wall, if the fault is real)."""
    if s.surge_event != "fault" or not _pushed_astern(e, s):   # (no fault: the tick's rule)
        return None
    why, m = sonar_disagrees(e, s), e.surge_monitor
    if why is None:
        return None
    return (f"surge not responding at {s.est.x:.2f} m from the wall: {m.summary()} "
            f"for {m.config.detect_s:g} s; about {m.command_N + m.residual_N:+.0f} N astern; "
            f"{why}")


@guard
def surge_pushed_astern_evades(e, s: Situation) -> str | None:
    """The surge monitor's fault pushed astern (commanded ahead, running away from the
    wall), the sonar not disagreeing: never disarmed (the module's note: a cut would leave
    the vehicle to a sea rising at or after the fault, and only the operator's arm may power
    it again), nor left to run astern out of the sonar's reach (the ladder's law cannot
    stop it: 0.2 m/s onto the wall then set the lost vehicle back onto it, 184 contacts).
    The evasion's mirror image, for :func:`start_evasion`: yaw to the upper bound of
    ``core.control.EVADE_HEADING_DEG`` (80 deg: the stuck surge drives it along the wall,
    cos 80 deg = 17 % of it off the wall, and full sway's sin 80 deg = 98 % holds the
    distance both ways: :meth:`Evasion._hold_sway_fraction`), surge commanded half ahead (a
    thruster answering again shows it: :func:`surge_responding_again`)."""
    if s.surge_event != "fault" or not _pushed_astern(e, s) \
            or sonar_disagrees(e, s) is not None:
        return None
    m, est = e.surge_monitor, s.est
    force = m.command_N + m.residual_N   # the surge force there is (thrust and sea), astern
    side = _evasion_side(e, est)
    psi_e = (1.0 if side >= 0 else -1.0) * math.radians(EVADE_HEADING_DEG[1])
    s.found["evasion"] = EvasionState(since=s.t, psi_e=psi_e, force_N=force)
    return (f"surge not responding ({force:+.0f} N astern against X {m.command_N:+.0f} N): "
            f"not disarmed ({sea_word(e, s)}; the operator's arm kept): yawing to "
            f"{math.degrees(psi_e):+.0f} deg, the stuck surge along the wall, sway holding "
            f"off it")


def _evasion_side(e, est: Estimate) -> int:
    """The side an evasion turns to: the heading's side beyond ``EVADE_SIDE_DEG``, else the
    along-wall travel's (+1 without one)."""
    psi = est.psi if math.isfinite(est.psi) else 0.0
    if abs(psi) > math.radians(EVADE_SIDE_DEG):
        return 1 if psi > 0 else -1
    return e._travel() or 1


@guard
def surge_not_responding(e, s: Situation) -> str | None:
    """The surge monitor's fault (pushed ahead, towards the wall) steering on the wall: the
    evasion's heading, for :func:`start_evasion`."""
    if s.surge_event != "fault" or e.mode_state.evasion is not None \
            or e.surge_monitor.direction < 0:
        return None
    m, est = e.surge_monitor, s.est
    force = m.command_N + m.residual_N   # the surge force there is (thrust and sea)
    psi_e = evasion_heading(force, e.model, _evasion_side(e, est), sea_current_mps(e, s.t))
    s.found["evasion"] = EvasionState(since=s.t, psi_e=psi_e, force_N=force)
    return (f"surge not responding ({force:+.0f} N ahead against X {m.command_N:+.0f} N): "
            f"yawing to {math.degrees(psi_e):+.0f} deg, full sway off the wall")


@action
def start_evasion(e, s: Situation) -> None:
    ev, m = s.found["evasion"], e.surge_monitor
    e.mode_state.evasion = ev
    e._alert("alarm", f"surge not responding at {s.est.x:.2f} m from the wall: {m.summary()} "
                      f"for {m.config.detect_s:g} s; about {ev.force_N:+.0f} N "
                      f"{'ahead' if ev.force_N >= 0 else 'astern'}")


@guard
def surge_responding_again(e, s: Situation) -> str | None:
    if e.mode_state.evasion is None or s.surge_event != "recovered":
        return None
    m = e.surge_monitor
    return (f"surge responding again ({m.residual_N:+.1f} N unexplained over "
            f"{m.config.window_s:g} s)")


@action
def end_evasion(e, s: Situation | None) -> None:
    """The surge responds again: the evasion over; the ladder takes over this tick."""
    e.mode_state.evasion = None
    e._alert("info", f"surge responding again: {e.surge_monitor.summary()}")


@guard
def evasion_holds_clear(e, s: Situation) -> str | None:
    """An evasion clear of the wall (:func:`_evasion_clear`: x >= max(x_d, standoff +
    0.2 m), opening, the sonar not disagreeing): never disarmed (the module's note: a cut
    leaves it to drift onto the wall the sonar sees when a sea rises at or after the fault,
    which nothing sees while the stuck thruster is powered, and a cut is undone only by the
    operator's arm); the evasion holds off the wall with the thrusters that answer, sway and
    yaw (:func:`hold_clear`), until the surge responds again. The reason words what the
    distance integrator said of the sea (:func:`sea_calm`, :func:`sea_may_push`)."""
    ev = e.mode_state.evasion
    if ev is None or ev.holding:
        return None
    clear = _evasion_clear(e, s)
    if clear is None:
        return None
    calm = sea_calm(e, s)
    sea = f"but {sea_may_push(e, s)}" if calm is None else calm
    return (f"surge not responding for {s.t - ev.since:.1f} s; clear of the wall at "
            f"{s.est.x:.2f} m (>= {clear:g} m), {sea}: not disarmed, holding off the "
            f"wall with sway and yaw ({clear:g}-{clear + EVADE_HOLD_BAND_M:g} m)")


@action
def hold_clear(e, s: Situation | None) -> None:
    """The evasion holds off the wall: its sway in proportion to the distance
    (:meth:`Evasion._hold_sway_fraction`)."""
    e.mode_state.evasion = _replace(e.mode_state.evasion, holding=True)


@guard
def evasion_hold_nearing(e, s: Situation) -> str | None:
    """A holding evasion that the sea and the stuck surge push back nearer than the clear
    distance by more than :data:`EVADE_HOLD_BAND_M` (full sway does not hold it off): the
    operator's alarm, once a hold."""
    ev = e.mode_state.evasion
    if ev is None or not ev.holding or ev.near_alarm:
        return None
    x, clear = s.est.x, _clear_distance(e)
    if not x < clear - EVADE_HOLD_BAND_M:
        return None
    return (f"the wall nears while holding off it without surge: {x:.2f} m (held "
            f"{clear:g}-{clear + EVADE_HOLD_BAND_M:g} m), full sway and yaw do not hold it off: "
            f"the operator may need to take over")


@action
def note_hold_nearing(e, s: Situation | None) -> None:
    """The alarm noted; stuck ahead (not turning back) the heading goes to the bound of
    ``core.control.EVADE_HEADING_DEG``, full sway's most off the wall (the heading's word on
    the sea was the frozen distance integrator's: :meth:`Evasion._heading_live`)."""
    ev = e.mode_state.evasion
    psi_e = ev.psi_e
    if ev.force_N >= 0.0 and ev.turn_to is None:
        psi_e = math.copysign(math.radians(EVADE_HEADING_DEG[1]), psi_e)
    e.mode_state.evasion = _replace(ev, near_alarm=True, psi_e=psi_e)
