"""LOST WALL on dead reckoning: its hold-off distance, TOO NEAR on dead reckoning, the alarm and
the lost-wall FAILSAFE (its action keeping clear of the last known wall): the guards and
actions of the ladder's latched, lost and dead-reckoning stages (core.modes.TRANSITIONS).
"""
from __future__ import annotations

import math
from dataclasses import replace as _replace

from core.control import LOST_HOLD_MARGIN_M, STANDOFF_SIGMAS
from core.control import hold_off_distance_py as hold_off_distance
from core.control import nearest_wall_py as nearest_wall
from core.fusion import Estimate
from core.modes import LOST_WALL, TOO_NEAR
from core.station import STATION_DEADBAND_M, StationHold
from core.engine.config import TOO_NEAR_HYSTERESIS_M
from core.engine.machine import (CALM_MARGIN_S, Calm, FailsafeState, Situation, action, guard,
                                 quiet, still)
from core.engine.watchdog import (ON_SONAR, keep_clear_after, keep_clear_after_navigation_loss,
                                  navigation_or_link_down_calm)

#: how the lost-wall FAILSAFE keeps clear of the last known wall on dead reckoning
#: (``FailsafeState.keep_clear``: a guarded zero, a hold-off)
DEAD_RECKONED_KEEP_CLEAR = ("guard", "hold")
#: what each lost-wall failsafe action does, as its reason says
FAILSAFE_DOES = {"zero": "zero thrust, holding off the last known wall on dead reckoning "
                         "if it drifts within the hold-off distance",
                 "surface": "rising to the surface, holding off the last known wall on "
                            "dead reckoning",
                 "hold": "holding depth and off the last known wall on dead reckoning"}


class LostWall:
    """LOST WALL and its FAILSAFE (a part of :class:`core.engine.Engine`)."""

    @property
    def _on_dead_reckoning(self) -> bool:
        """LOST WALL, or TOO NEAR entered from it: no fresh fix, the last known wall held on
        dead reckoning."""
        ms = self.mode_state
        return ms.mode == LOST_WALL or (ms.mode == TOO_NEAR and ms.lost.too_near_on_dr)

    def _lost_for(self, t: float) -> float:
        """Time since the wall was lost, s (0 when it is not)."""
        since = self.mode_state.lost.since
        return t - (since if since is not None else t)

    def _hold_off_m(self, est: Estimate) -> float:
        """The distance held off the last known wall on dead reckoning, m
        (:func:`core.control.hold_off_distance`: x_d, or the standoff + 0.5 m + 2 sigma_x; at
        most the sonar's reach, :meth:`reach_m`)."""
        return hold_off_distance(self.follower.setpoint.x_d, self.config.min_standoff_m,
                                 est.var_x, self.reach_m())

    def _hold_off_said(self, est: Estimate) -> str:
        """:meth:`_hold_off_m` in a reason's words, naming the sonar's reach when it bounds
        the distance (the operator sees why the vehicle holds nearer than the standoff rule
        asks)."""
        hold = self._hold_off_m(est)
        asked = hold_off_distance(self.follower.setpoint.x_d, self.config.min_standoff_m,
                                  est.var_x, math.inf)
        if asked > hold:
            return f"{hold:.2f} m (the sonar's reach; {asked:.2f} m would leave its fan)"
        return f"{hold:.2f} m"

    def _station_keep_out(self) -> tuple[StationHold, str] | None:
        """A re-arm (``arm`` out of FAILSAFE) starts afresh, but not blind to a wall it still
        dead-reckons: when the estimate before the arm dead-reckons the last known wall
        nearer than the hold-off distance (:meth:`_hold_off_m`) by more than the hold's deadband
        (``STATION_DEADBAND_M``: within it the hold would not move), SEARCHING's station hold
        (:class:`core.station.StationHold`) starts displaced towards it by the difference,
        so that it backs off to the hold-off distance instead of holding where a current
        set it (a navigation FAILSAFE's zero thrust in a 0.3 m/s current towards the wall
        re-armed 0.38-0.69 m from it in five campaign runs). The wall normal in the body
        frame is ``(cos psi, -sin psi)``. Returns the hold and the words for the mode's
        reason, or None (no dead-reckoned wall, or one beyond the hold-off distance)."""
        est = self.estimate
        if est is None or not est.dead_reckoning or not (math.isfinite(est.x)
                                                         and math.isfinite(est.psi)):
            return None
        hold_off = self._hold_off_m(est)
        need = hold_off - est.x
        if not need > STATION_DEADBAND_M:   # within the hold's deadband it would not move
            return None
        hold = StationHold(self.t)
        hold.p_n, hold.p_e = need * math.cos(est.psi), -need * math.sin(est.psi)
        return hold, (f"; the last known wall dead-reckoned {est.x:.2f} m away: station "
                      f"keeping off it at {hold_off:.2f} m")


# -- 2. latched: the lost-wall FAILSAFE keeping clear ---------------------------------------

@guard
def failsafe_latched(e, s: Situation) -> str | None:
    return "FAILSAFE latched" if e.mode_state.failsafe.latched else None


@still("failsafe_latched")
def failsafe_latched_still(e, s: Situation, calm: Calm) -> float | None:
    """Latched (the key: the failsafe's sub-state): its reason, ending the ladder."""
    return math.inf if e.mode_state.failsafe.latched else None


@guard
def keeping_clear_without_navigation(e, s: Situation) -> str | None:
    """Keeping clear of the last known wall on dead reckoning (hold, surface, a guarded zero)
    needs navigation and links: without them, on the sonar while it has a fresh fix, else
    zero thrust (:func:`core.engine.watchdog.keep_clear_after_navigation_loss`)."""
    if e.mode_state.failsafe.keep_clear not in DEAD_RECKONED_KEEP_CLEAR:
        return None
    problem = s.problem
    if not problem:
        return None
    keep, words = keep_clear_after_navigation_loss(e, s)
    if keep == ON_SONAR:
        return f"{problem} (failsafe action now {words})"
    return (f"{problem} (failsafe action now zero thrust: no navigation to keep clear of the "
            f"wall on)")


@quiet("keeping_clear_without_navigation")
def keeping_clear_without_navigation_calm(e, s: Situation, calm: Calm) -> float | None:
    """Not keeping clear (the key: the failsafe's sub-state): none. Keeping clear: the
    watchdog's problem is what it reads, bounded by the watchdog's own rule (the navigation
    devices' ages watched, the link's health checked on its schedule)."""
    if e.mode_state.failsafe.keep_clear not in DEAD_RECKONED_KEEP_CLEAR:
        return math.inf
    return navigation_or_link_down_calm(e, s, calm)


@action
def failsafe_after_navigation_loss(e, s: Situation) -> None:
    keep_clear_after(e, s, keep_clear_after_navigation_loss(e, s)[0], action="zero")


@guard
def lost_wall_within_hold_off(e, s: Situation) -> str | None:
    """The lost-wall FAILSAFE with action "zero": zero thrust until the dead-reckoned wall may
    be nearer than the standoff + ``LOST_HOLD_MARGIN_M`` (judged on x - 2 sigma_x), then held
    off it (latched: a vehicle a current set that near would be set so again)."""
    est = s.est
    if e.mode_state.failsafe.keep_clear != "guard" or est is None or not est.dead_reckoning:
        return None
    cfg = e.config
    near = nearest_wall(est.x, est.var_x)
    if math.isfinite(near) and near < cfg.min_standoff_m + LOST_HOLD_MARGIN_M:
        return (f"action zero: the last known wall may be {near:.2f} m away (dead-reckoned "
                f"{est.x:.2f} m - 2 sigma {est.x - near:.2f} m), nearer than "
                f"{cfg.min_standoff_m + LOST_HOLD_MARGIN_M:g} m: holding off it on dead "
                f"reckoning at {e._hold_off_said(est)}")
    return None


@quiet("lost_wall_within_hold_off")
def lost_wall_within_hold_off_calm(e, s: Situation, calm: Calm) -> float | None:
    """Not guarding (the key: the failsafe's sub-state): none; guarding, while ``x - 2
    sigma_x`` is not below the standoff + ``LOST_HOLD_MARGIN_M`` (whether or not the
    estimate dead-reckons: without it the guard gives None too)."""
    if e.mode_state.failsafe.keep_clear != "guard":
        return math.inf
    return calm.watch_near(e.config.min_standoff_m + LOST_HOLD_MARGIN_M)


@action
def hold_off_lost_wall(e, s: Situation | None) -> None:
    ms = e.mode_state
    ms.failsafe = _replace(ms.failsafe, keep_clear="hold")


@action
def judge_keep_clear(e, s: Situation) -> None:
    """Just latched the lost-wall FAILSAFE: its keep-clear judged at once (the latched
    stage's rows)."""
    e._judge_named_stage("latched", s)


# -- 7. lost: the wall back, or lost too long -----------------------------------------------

@guard
def wall_reacquired(e, s: Situation) -> str | None:
    if s.on_dead_reckoning and s.credible and s.fix_age < e.config.lost_wall_timeout_s:
        return "wall reacquired"
    return None


@quiet("wall_reacquired")
def wall_reacquired_calm(e, s: Situation, calm: Calm) -> float | None:
    """Not on dead reckoning (the key): none; else while there is no credible wall."""
    if not s.on_dead_reckoning:
        return math.inf
    return calm.watch_credible(False) if not s.credible else None


def _lost_clock_until(e, limit_s: float) -> float | None:
    """Before the lost-wall clock (the key's ``mode_state.lost``) reaches ``limit_s``, s."""
    since = e.mode_state.lost.since
    if since is None:   # (stopped: it reads 0)
        return math.inf if 0.0 < limit_s else None
    return since + limit_s - CALM_MARGIN_S


@guard
def lost_too_long(e, s: Situation) -> str | None:
    """``lost_failsafe_s`` on dead reckoning: FAILSAFE with the configured action."""
    if not s.on_dead_reckoning:
        return None
    cfg = e.config
    lost_for = e._lost_for(s.t)
    if lost_for < cfg.lost_failsafe_s:
        return None
    act = cfg.failsafe_action
    return (f"wall lost for {lost_for:.1f} s (lost_failsafe_s {cfg.lost_failsafe_s:g} s): "
            f"action {act}: {FAILSAFE_DOES[act]}")


@quiet("lost_too_long")
def lost_too_long_calm(e, s: Situation, calm: Calm) -> float | None:
    if not s.on_dead_reckoning:
        return math.inf
    return _lost_clock_until(e, e.config.lost_failsafe_s)


@action
def latch_lost_wall_failsafe(e, s: Situation | None) -> None:
    """Latched with the configured action, keeping clear of the last known wall ("guard" for
    action zero, else "hold"); the lost-wall level "alarm"."""
    ms, act = e.mode_state, e.config.failsafe_action
    ms.failsafe = FailsafeState(latched=True, action=act,
                                keep_clear="guard" if act == "zero" else "hold")
    ms.lost = _replace(ms.lost, level="alarm")


@guard
def lost_alarm_due(e, s: Situation) -> str | None:
    """``lost_hold_s`` on dead reckoning, not yet said: the alarm."""
    cfg = e.config
    lost_for = e._lost_for(s.t)
    if not s.on_dead_reckoning or lost_for < cfg.lost_hold_s \
            or e.mode_state.lost.level == "alarm":
        return None
    return (f"wall lost for {lost_for:.1f} s (lost_hold_s {cfg.lost_hold_s:g} s): FAILSAFE "
            f"({cfg.failsafe_action}) at {cfg.lost_failsafe_s:g} s; holding off the last known "
            f"wall on dead reckoning meanwhile")


@quiet("lost_alarm_due")
def lost_alarm_due_calm(e, s: Situation, calm: Calm) -> float | None:
    if not s.on_dead_reckoning or e.mode_state.lost.level == "alarm":
        return math.inf
    return _lost_clock_until(e, e.config.lost_hold_s)


@action
def raise_lost_level(e, s: Situation | None) -> None:
    ms = e.mode_state
    ms.lost = _replace(ms.lost, level="alarm")


# -- 9. dead reckoning: LOST WALL <-> TOO NEAR ----------------------------------------------

def _dead_reckoned_near(e, est: Estimate) -> float | None:
    """x - 2 sigma_x of the dead-reckoned estimate (None without dead reckoning: the DVL or
    gyro gone, the navigation failsafe follows)."""
    if not est.dead_reckoning:
        return None
    near = nearest_wall(est.x, est.var_x)
    return near if math.isfinite(near) else None


@guard
def dead_reckoned_within_standoff(e, s: Situation) -> str | None:
    """LOST WALL with the dead-reckoned wall possibly nearer than ``min_standoff_m``."""
    est, cfg = s.est, e.config
    near = _dead_reckoned_near(e, est)
    if near is None or near >= cfg.min_standoff_m:
        return None
    two_sigma = STANDOFF_SIGMAS * math.sqrt(max(0.0, est.var_x))
    return (f"no fix for {e.fusion.fix_age(s.t):.1f} s: the wall may be {near:.2f} m away "
            f"(dead-reckoned {est.x:.2f} m - 2 sigma {two_sigma:.2f} m), inside the standoff "
            f"{cfg.min_standoff_m:g} m: backing off on dead reckoning to "
            f"{e._hold_off_said(est)}")


@quiet("dead_reckoned_within_standoff")
def dead_reckoned_within_standoff_calm(e, s: Situation, calm: Calm) -> float | None:
    """While ``x - 2 sigma_x`` is not below the standoff (the guard's is None without dead
    reckoning or a finite figure: the watch's, ``Engine._near_wall``, is then at most
    stricter)."""
    return calm.watch_near(e.config.min_standoff_m)


@action
def too_near_on_dead_reckoning(e, s: Situation | None) -> None:
    ms = e.mode_state
    ms.lost = _replace(ms.lost, too_near_on_dr=True)


@action
def leave_too_near(e, s: Situation | None) -> None:
    """TOO NEAR's exit: no longer on dead reckoning there."""
    ms = e.mode_state
    if ms.lost.too_near_on_dr:
        ms.lost = _replace(ms.lost, too_near_on_dr=False)


@guard
def dead_reckoned_backed_off(e, s: Situation) -> str | None:
    """TOO NEAR on dead reckoning backed off beyond the standoff + ``TOO_NEAR_HYSTERESIS_M``."""
    if not e.mode_state.lost.too_near_on_dr:
        return None
    est = s.est
    near = _dead_reckoned_near(e, est)
    if near is None or near < e.config.min_standoff_m + TOO_NEAR_HYSTERESIS_M:
        return None
    two_sigma = STANDOFF_SIGMAS * math.sqrt(max(0.0, est.var_x))
    return f"backed off on dead reckoning to {est.x:.2f} m (2 sigma {two_sigma:.2f} m); still no fix"


@quiet("dead_reckoned_backed_off")
def dead_reckoned_backed_off_calm(e, s: Situation, calm: Calm) -> float | None:
    """Not TOO NEAR on dead reckoning (the key: the lost-wall sub-state): none; else while
    ``x - 2 sigma_x`` is a number below the standoff + ``TOO_NEAR_HYSTERESIS_M`` (the guard's
    is None without dead reckoning too: the watch is at most stricter)."""
    if not e.mode_state.lost.too_near_on_dr:
        return math.inf
    return calm.watch_below(e.config.min_standoff_m + TOO_NEAR_HYSTERESIS_M)
