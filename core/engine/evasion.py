"""The surge-fault evasion: the surge monitor's verdict, the evasion (TOO NEAR), its end
(SERVOING, or FAILSAFE disarmed once clear) and its thrust; the guards and actions of the
ladder's evasion stage (core.modes.TRANSITIONS).
"""
from __future__ import annotations

import math
from dataclasses import replace as _replace

import numpy as np

from core.actuator_monitor import EVENTS, surge_step_sonar
from core.control import evasion_control, evasion_heading, saturate, terminal_speed
from core.control import nearest_wall_py as nearest_wall
from core.fossen import wrap
from core.fusion import Estimate, distance_rate
from core.engine.config import DVL_FRESH_S, EVADE_SIDE_DEG, TOO_NEAR_HYSTERESIS_M
from core.engine.ladder import contradicts
from core.engine.machine import (TICK_LOOKS, Calm, EvasionState, FailsafeState, Situation,
                                 action, guard, quiet)
from core.engine.telemetry import _finite


#: the body velocity the surge monitor takes without a fresh DVL (no balance without it)
_NO_NU = (math.nan,) * 6
#: a fix captured within this of the tick, s, is the sonar's word on a surge fault's cut
#: (:func:`sonar_disagrees`)
SONAR_AGREES_S = 1.0
#: the force onto the wall, N, from which the evasion's heading counts a current the distance
#: integrator learnt (:func:`sea_current_mps`)
SEA_PUSH_N = 1.0
#: a current under this, m/s, is calm for a surge FAILSAFE's cut (:func:`sea_calm`): left to
#: drift from the clear distance (>= 1.2 m), it takes over 2 min to reach the wall, and the
#: fixes show it closing (:func:`surge_cut_closing`) within half a minute
CALM_SEA_MPS = 0.01
#: the distance integrator has learnt the sea this many of its time constants after it
#: started over (:func:`sea_calm`: 1 - e^-3, 95 % of a steady push)
LEARNT_TIME_CONSTANTS = 3.0
#: after a cut, each time the fixes put the wall this much nearer than at the cut (or the
#: last alarm), m, the operator is alarmed (:func:`surge_cut_closing`): beyond the waves'
#: heave of an unpowered hull, a few seconds of a current that sets it onto the wall
CUT_CLOSING_M = 0.3
#: a holding evasion's sway fades from full at the clear distance to none this far beyond
#: it, m (:meth:`Evasion._evade_control`)
EVADE_HOLD_BAND_M = 0.5


def sonar_disagrees(e, s: Situation) -> str | None:
    """Before the surge fault cuts the thrust on the estimate's word (clear of the wall,
    opening: the DVL's velocity), the sonar must not disagree: the newest fix, captured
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
    """The positive evidence that nothing would set the vehicle onto the wall once a surge
    FAILSAFE cut its thrust (a cut leaves it to drift), or None when there is none (the
    evasion then holds off the wall: :func:`evasion_holds_clear`; a cut pushed astern is not
    made). The one witness of the sea before the fault is the wall modes' distance
    integrator (``WallFollower.integral_force``: the surge monitor's residual and a station
    observer's estimate cannot tell the sea from the stuck thruster's own force while it is
    powered; the evasion's law leaves the integrators frozen), and it speaks only when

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
    return (f"nothing pushes it onto the wall (the distance integrator, learning for "
            f"{s.t - e.follower.integral_from:.0f} s, holds {held:+.2f} N off it, under a "
            f"{CALM_SEA_MPS:g} m/s current's {sea_calm_limit_N(e):.2f} N)")


def sea_may_push(e, s: Situation) -> str:
    """Why :func:`sea_calm` gives no evidence: what the reason of a hold (or of a cut not
    made) says of the sea."""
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


def _integrator_tells(e, t: float) -> bool:
    """The distance integrator is on and has learnt the sea by ``t`` (s): :func:`sea_calm`'s
    first two conditions."""
    tc = integrator_time_constant_s(e)
    return tc < math.inf and t - e.follower.integral_from >= LEARNT_TIME_CONSTANTS * tc


def sea_current_mps(e, t: float) -> float:
    """The speed at which the sea sets the vehicle onto the wall at ``t``, m/s, for the
    evasion's heading: when the distance integrator has learnt the sea (:func:`sea_calm`'s
    conditions) and holds at least :data:`SEA_PUSH_N` off the wall, the current whose drag
    on the hull is that force (:func:`core.control.terminal_speed` of the surge row's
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
    0.2 m)."""
    return max(e.follower.setpoint.x_d, e.config.min_standoff_m + TOO_NEAR_HYSTERESIS_M)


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

    def _evade_control(self, est: Estimate) -> np.ndarray:
        """The evasion's thrust: depth held as in station keeping (eq. 7-8's heave row),
        surge, sway and yaw from :func:`core.control.evasion_control`."""
        self._station_keep(est)
        ev = self.mode_state.evasion
        psi = est.psi if math.isfinite(est.psi) else ev.psi_e
        nu = np.array([_finite(est.u), _finite(est.v), _finite(est.w), 0.0, 0.0, _finite(est.r)])
        xyn = evasion_control(psi, nu, ev.psi_e, self.model)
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
        """A holding evasion's share of full sway at the wall's distance ``x``: 1 up to the
        clear distance, falling linearly to 0 at :data:`EVADE_HOLD_BAND_M` beyond it (the
        stuck surge and the sea push it back: it settles within the band); 1 without a
        distance."""
        if not math.isfinite(x):
            return 1.0
        return min(1.0, max(0.0, (_clear_distance(self) + EVADE_HOLD_BAND_M - x)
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
    if s.surge_event != "fault" or not _pushed_astern(e, s):   # (no fault: the tick's rule)
        return None
    m = e.surge_monitor
    why = sonar_disagrees(e, s)
    if (why is None and s.est.x >= e.config.min_standoff_m + TOO_NEAR_HYSTERESIS_M
            and sea_calm(e, s) is None):   # (the cut's row then leaves it armed: say why)
        why = f"{sea_may_push(e, s)}: not disarmed"
    return (f"surge not responding at {s.est.x:.2f} m from the wall: {m.summary()} "
            f"for {m.config.detect_s:g} s; about {m.command_N + m.residual_N:+.0f} N astern"
            + (f"; {why}" if why is not None else ""))


@guard
def surge_pushed_astern_clear_of_wall(e, s: Situation) -> str | None:
    """... beyond the standoff + 0.2 m and nothing pushing it back (:func:`sea_calm`'s
    evidence): the thrusters cut where it is, within the sonar's reach for the operator's
    re-arm (nearer, or without that evidence, the ladder goes on: it is moving away)."""
    if s.surge_event != "fault":
        return None
    x, cfg, m = s.est.x, e.config, e.surge_monitor
    clear = cfg.min_standoff_m + TOO_NEAR_HYSTERESIS_M
    if not (_pushed_astern(e, s) and math.isfinite(x) and x >= clear) \
            or sonar_disagrees(e, s) is not None:
        return None   # (then the alarm's row says so)
    calm = sea_calm(e, s)
    if calm is None:
        return None
    return (f"surge not responding (pushed astern against X {m.command_N:+.0f} N); opening at "
            f"{-m.closing_mps:.2f} m/s at {x:.2f} m from the wall, {calm}: disarmed")


@guard
def surge_not_responding(e, s: Situation) -> str | None:
    """The surge monitor's fault (pushed ahead, towards the wall) steering on the wall: the
    evasion's heading, for :func:`start_evasion`."""
    if s.surge_event != "fault" or e.mode_state.evasion is not None \
            or e.surge_monitor.direction < 0:
        return None
    m, est = e.surge_monitor, s.est
    force = m.command_N + m.residual_N   # the surge force there is (thrust and sea)
    psi = est.psi if math.isfinite(est.psi) else 0.0
    if abs(psi) > math.radians(EVADE_SIDE_DEG):
        side = 1 if psi > 0 else -1
    else:
        side = e._travel() or 1
    psi_e = evasion_heading(force, e.model, side, sea_current_mps(e, s.t))
    s.found["evasion"] = EvasionState(since=s.t, psi_e=psi_e, force_N=force)
    return (f"surge not responding ({force:+.0f} N ahead against X {m.command_N:+.0f} N): "
            f"yawing to {math.degrees(psi_e):+.0f} deg, full sway off the wall")


@action
def start_evasion(e, s: Situation) -> None:
    ev, m = s.found["evasion"], e.surge_monitor
    e.mode_state.evasion = ev
    e._alert("alarm", f"surge not responding at {s.est.x:.2f} m from the wall: {m.summary()} "
                      f"for {m.config.detect_s:g} s; about {ev.force_N:+.0f} N ahead")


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
def evasion_clear_of_wall(e, s: Situation) -> str | None:
    """Still not responding, clear of the wall (x >= max(x_d, standoff + 0.2 m)), moving
    away and the evidence that nothing pushes it back (:func:`sea_calm`): cut the thrusters
    (a stuck one stops only unpowered); never earlier, where a vehicle left to drift would
    reach the wall, nor without that evidence (:func:`evasion_holds_clear`)."""
    clear = _evasion_clear(e, s)
    calm = sea_calm(e, s) if clear is not None else None
    if calm is None:
        return None
    ev, m = e.mode_state.evasion, e.surge_monitor
    return (f"surge not responding for {s.t - ev.since:.1f} s; clear of the wall at "
            f"{s.est.x:.2f} m (>= {clear:g} m), opening at {-m.closing_mps:.2f} m/s, "
            f"{calm}: disarmed")


@guard
def evasion_holds_clear(e, s: Situation) -> str | None:
    """Clear of the wall as :func:`evasion_clear_of_wall` has it, but no evidence that
    nothing pushes the vehicle onto the wall (:func:`sea_calm`; the default: a current, or
    an integrator that cannot tell): not disarmed (it might drift back onto the wall the
    sonar sees); the evasion holds off the wall with the thrusters that answer, sway and
    yaw (:func:`hold_clear`), until the surge responds again."""
    ev = e.mode_state.evasion
    if ev is None or ev.holding:
        return None
    clear = _evasion_clear(e, s)
    if clear is None or sea_calm(e, s) is not None:
        return None
    push = sea_may_push(e, s)
    return (f"surge not responding for {s.t - ev.since:.1f} s; clear of the wall at "
            f"{s.est.x:.2f} m (>= {clear:g} m), but {push}: not disarmed, holding off the "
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
    e.mode_state.evasion = _replace(e.mode_state.evasion, near_alarm=True)


@action
def latch_surge_failsafe(e, s: Situation | None) -> None:
    """FAILSAFE for a surge thruster that does not respond: latched, zero thrust, the
    evasion over (the link is disarmed just after: :func:`disarm_link`); the wall's
    distance at the cut watched (:func:`surge_cut_closing`)."""
    ms = e.mode_state
    ms.evasion = None
    ms.failsafe = FailsafeState(latched=True, action="zero", keep_clear=None)
    est = e.estimate if s is None else s.est
    near = nearest_wall(est.x, est.var_x) if est is not None else math.nan
    e._cut_watch = near - CUT_CLOSING_M if math.isfinite(near) else None


def _cut_near(e, s: Situation) -> float:
    """The estimate's ``x - 2 sigma_x`` (:func:`core.control.nearest_wall`), m; its x when
    that is not finite (NaN without one)."""
    x = s.est.x
    near = nearest_wall(x, s.est.var_x)
    return near if math.isfinite(near) else x


@guard
def surge_cut_closing(e, s: Situation) -> str | None:
    """After a surge FAILSAFE's cut (latched, disarmed, drifting), the fixes put the wall
    :data:`CUT_CLOSING_M` nearer than at the cut (than at the last such alarm): the evidence
    the cut read was wrong, the sea sets the vehicle onto the wall. The operator's alarm
    (again at each further :data:`CUT_CLOSING_M`); the arm stays the operator's (an arm
    out of the FAILSAFE flies again, the evasion holding off the wall while the surge does
    not respond: its integrators start over, :func:`sea_calm` has no evidence)."""
    watch = e._cut_watch
    if watch is None or not e.mode_state.failsafe.latched:
        return None
    near = _cut_near(e, s)
    if not near < watch:
        return None
    return (f"the wall closes after the surge FAILSAFE's cut: {s.est.x:.2f} m ({near:.2f} m "
            f"within 2 sigma, {watch + CUT_CLOSING_M:.2f} m at the cut or the last alarm): "
            f"something sets the drifting vehicle onto the wall; arm to hold off it again")


@quiet("surge_cut_closing")
def surge_cut_closing_calm(e, s: Situation, calm: Calm) -> float | None:
    """No cut watched (or no latch): none ever; else none while ``x - 2 sigma_x`` stays at or
    above the watched distance (the calm's watch)."""
    if e._cut_watch is None or not e.mode_state.failsafe.latched:
        return math.inf
    return calm.watch_near(e._cut_watch)


@action
def note_cut_closing(e, s: Situation) -> None:
    """The next alarm :data:`CUT_CLOSING_M` nearer still."""
    e._cut_watch = _cut_near(e, s) - CUT_CLOSING_M


@action
def disarm_link(e, s: Situation | None) -> None:
    """The link disarmed (zero thrust from a thruster that ignores its command needs its
    power cut)."""
    try:
        e.link.disarm()
    except Exception as exc:  # noqa: BLE001 - the loop goes on; zero thrust is sent
        e._alert("alarm", f"disarm failed: {exc}")


