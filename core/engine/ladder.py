"""The mode ladder: the engine walks the rows of :data:`core.modes.TRANSITIONS` in their order
each tick (:meth:`ModeLadder._update_mode`), each row's guard a named predicate of
:data:`core.engine.machine.GUARDS`, each row's enter / then actions and each mode's exit
action named in the table (:data:`core.engine.machine.ACTIONS`), and :meth:`ModeLadder.set_mode`
the one place a mode changes (as ArduSub's ``set_mode``): the exit action, the record, the
alert (from the mode's properties or the row) and the lost-wall clock.

The guards and actions of the disarmed, acquire, wall-lost and wall stages are here; those of
the latched, lost and dead-reckoning stages in core.engine.lost, the watchdog's in
core.engine.watchdog, the evasion's in core.engine.evasion, IDENT's in core.engine.ident.
"""
from __future__ import annotations

import math
from dataclasses import replace as _replace

from core.control import nearest_wall
from core.fossen import wrap
from core.fusion import Estimate
from core.modes import DISARMED, MODE_TABLE, TOO_NEAR, ModeTable, Transition
from core.engine.config import (CORNER_DONE_DEG, FOREIGN_ARM_ALERT_S, FOREIGN_ARM_REASON, HEALTH_CHECK_S,
                                TOO_NEAR_HYSTERESIS_M)
from core.engine.machine import ACTIONS, GUARDS, Situation, action, guard


class ModeLadder:
    """The engine's mode changes (a part of :class:`core.engine.Engine`)."""

    #: the mode machine the engine flies (a subclass may fly an extended one:
    #: :meth:`core.modes.ModeTable.with_rows`, with its guards, actions and laws)
    mode_table: ModeTable = MODE_TABLE
    guards = GUARDS
    actions = ACTIONS

    @property
    def mode(self) -> str:
        """The mode (a :class:`core.modes.Mode`); changed only by :meth:`set_mode`."""
        return self.mode_state.mode

    @property
    def mode_reason(self) -> str:
        """Why the mode last changed (or its reason last changed)."""
        return self.mode_state.reason

    def set_mode(self, mode: str, reason: str, row: Transition | None = None) -> None:
        """Enter ``mode`` with ``reason``, the one place a mode changes: nothing when both are
        as they are; else the old mode's exit action (after the new mode and reason are set),
        the ``mode`` record, the alert (the row's own level, else the mode's start alert,
        else the old mode's exit alert: :class:`core.modes.ModeProps`) and the lost-wall
        clock (``ModeProps.lost_clock``)."""
        ms = self.mode_state
        old = ms.mode
        if mode == old and reason == ms.reason:
            return
        props = self.mode_table.props
        ms.mode, ms.reason = mode, reason
        if old != mode and props[old].on_exit:
            self.actions[props[old].on_exit](self, None)
        if self.recorder is not None:
            self.recorder.write("mode", self.t, {"from": old, "to": mode, "reason": reason})
        p = props[mode]
        if row is not None and row.level:
            self._alert(row.level, row.alert_text.format(mode=mode, reason=reason))
        elif old != mode and p.alert:
            self._alert(p.level, p.alert_text.format(mode=mode, reason=reason))
        elif old != mode and props[old].exit_alert:
            self._alert(props[old].exit_alert, f"{mode}: {reason}")
        lost = ms.lost
        if p.lost_clock == "run" or (p.lost_clock == "dead reckoning" and lost.too_near_on_dr):
            if lost.since is None:   # the lost-wall clock runs on through a TOO NEAR
                ms.lost = _replace(lost, since=self.t, level="warning")
        elif p.lost_clock != "hold" and (lost.since is not None or lost.level):
            ms.lost = _replace(lost, since=None, level="")

    _set_mode = set_mode   # (the name the fix path and older callers use)

    def _take(self, row: Transition, reason: str, s: Situation | None) -> None:
        """Take ``row``: its enter action, the mode change (or, for a row with no mode, its
        alert; the situation's mode-dependent part judged again), its then action."""
        if row.enter:
            self.actions[row.enter](self, s)
        if row.to is None:
            self._alert(row.level, row.alert_text.format(mode=self.mode, reason=reason))
        else:
            self.set_mode(row.to, reason, row)
        if s is not None:
            s.mode_changed()
        if row.then:
            self.actions[row.then](self, s)

    def _judge_stage(self, stage, rows, s: Situation) -> bool:
        """Judge one stage's rows in order (a row is judged in the modes it leaves, its guard
        giving the reason); True when the tick's ladder ends here (a row that settles was
        taken, or the stage's ``holds`` guard gives a reason after its rows)."""
        if stage.look:
            self.actions[stage.look](self, s)
        return self._judge_rows(stage, rows, s)

    def _judge_rows(self, stage, rows, s: Situation) -> bool:
        """:meth:`_judge_stage` after the stage's look: ``rows`` (the stage's, or the rest of
        them), then its ``holds``."""
        guards, ms = self.guards, self.mode_state
        for row in rows:
            if row.frm is not None and ms.mode not in row.frm:
                continue
            reason = guards[row.guard](self, s)
            if reason is None:
                continue
            self._take(row, reason, s)
            if row.settles:
                return True
        return bool(stage.holds) and guards[stage.holds](self, s) is not None

    def _judge_named_stage(self, name: str, s: Situation) -> bool:
        for stage_name, stage, rows, _ in self.mode_table.ladder:
            if stage_name == name:
                return self._judge_stage(stage, rows, s)
        raise KeyError(name)

    def _walk(self, mode: str) -> tuple:
        """The tick's ladder in ``mode`` while no row is taken (a guard or a look never
        changes the mode: only a row taken does), built at its first tick in ``mode`` from
        the table, guards and actions flown (kept in ``_walk_of``: a change of them after
        needs it dropped): the stages judged in it (:attr:`core.modes.ModeTable.ladder`'s
        modes), each as ``(ladder index, look or None, the stage's needs or None, blocks,
        holds or None)``, its rows judged in ``mode`` in blocks of consecutive rows that
        share a ``needs`` guard, ``(needs or None, ((row index, row, guard), ...))``."""
        walks = self.__dict__.setdefault("_walk_of", {})
        guards, actions = self.guards, self.actions

        def named(registry, name):   # (an unregistered name raises where it is reached)
            return registry.get(name) or (lambda e, s: registry[name](e, s))

        walk = []
        for k, (_, stage, rows, modes) in enumerate(self.mode_table.ladder):
            if modes is not None and mode not in modes:
                continue
            blocks: list = []
            for i, row in enumerate(rows):
                if not row.leaves(mode):
                    continue
                if not blocks or blocks[-1][0] != row.needs:
                    blocks.append((row.needs, []))
                blocks[-1][1].append((i, row, named(guards, row.guard)))
            walk.append((k, named(actions, stage.look) if stage.look else None,
                         named(guards, stage.needs) if stage.needs else None,
                         tuple((named(guards, need) if need else None, tuple(rs))
                               for need, rs in blocks),
                         named(guards, stage.holds) if stage.holds else None))
        walks[mode] = walk = tuple(walk)
        return walk

    def _update_mode(self, t: float, est: Estimate) -> None:
        """The tick's ladder: the link health check (also while disarmed: stale alerts), then
        the walked stages' rows of :attr:`mode_table` in order, until one ends it: the
        mode's walk (:meth:`_walk`) until a row is taken, the rest after it in the mode it
        leaves the ladder in (:meth:`_walk_on`)."""
        link_problem = None
        if t - self._health_t >= HEALTH_CHECK_S:
            self._health_t = t
            link_problem = self._link_problem(t)
        s = Situation(self, t, est, link_problem)
        mode = self.mode_state.mode
        try:
            walk = self._walk_of[mode]
        except (AttributeError, KeyError):
            walk = self._walk(mode)
        for k, look, needs, blocks, holds in walk:
            if look is not None:
                look(self, s)
            if needs is not None and needs(self, s) is None:
                continue   # (none of its rows' guards nor its holds can give a reason)
            for row_needs, rows in blocks:
                if row_needs is not None and row_needs(self, s) is None:
                    continue   # (none of these rows' guards can give a reason)
                for i, row, g in rows:
                    reason = g(self, s)
                    if reason is not None:
                        self._walk_on(k, i, row, reason, s)
                        return
            if holds is not None and holds(self, s) is not None:
                return

    def _walk_on(self, k: int, i: int, row: Transition, reason: str, s: Situation) -> None:
        """Row ``i`` of the ladder's stage ``k`` taken with ``reason``: unless it settles,
        the rest of that stage and the stages after it, each row judged in the mode it is
        reached in (a row taken may change the mode)."""
        self._take(row, reason, s)
        if row.settles:
            return
        ladder, ms = self.mode_table.ladder, self.mode_state
        _, stage, rows, _ = ladder[k]
        if self._judge_rows(stage, rows[i + 1:], s):
            return
        for _, stage, rows, modes in ladder[k + 1:]:
            if modes is not None and ms.mode not in modes:
                continue   # (nothing in it leaves this mode)
            if self._judge_stage(stage, rows, s):
                return

    def _near_wall(self, est: Estimate) -> tuple[float, float]:
        """(x, x - 2 sigma_x): the estimate's distance and the standoff rule's (the distance
        itself when the rule's is not finite)."""
        x = est.x
        near = nearest_wall(x, est.var_x)
        return x, (near if math.isfinite(near) else x)


# -- 1. disarmed ----------------------------------------------------------------------------

@action
def note_disarmed(e, s: Situation) -> None:
    """Not armed: why (the autopilot reporting disarmed clears the operator's arm: the
    operator arms again; armed from elsewhere is a precondition, never a trigger, with a
    warning every ``FOREIGN_ARM_ALERT_S``), kept for the row; no fix since arming."""
    if s.armed:
        return
    ms = e.mode_state
    why = "link disarmed"
    if ms.operator_armed:
        ms.operator_armed = False
        why = ("link disarmed (the autopilot reports disarmed or its heartbeat is lost): the "
               "operator must arm again")
    elif e.link.armed:
        why = FOREIGN_ARM_REASON
        if ms.reason != why and s.t - ms.foreign_alert_t >= FOREIGN_ARM_ALERT_S:
            ms.foreign_alert_t = s.t
            e._alert("warning", why)
    s.found["disarmed"] = why
    ms.fix_since_arm = False


@guard
def link_disarmed(e, s: Situation) -> str | None:
    """Not armed, and not a latched FAILSAFE (which stays visible while the link is
    disarmed): DISARMED with why (again when the foreign-arm reason comes or goes)."""
    why = s.found.get("disarmed")
    ms = e.mode_state
    if why is None or ms.failsafe.latched:
        return None
    if ms.mode != DISARMED or why == FOREIGN_ARM_REASON or ms.reason == FOREIGN_ARM_REASON:
        return why
    return None


@guard
def not_armed(e, s: Situation) -> str | None:
    return "not armed" if not s.armed else None


# -- 6. acquire -----------------------------------------------------------------------------

@guard
def wall_acquired(e, s: Situation) -> str | None:
    return "wall acquired" if s.credible and e.mode_state.fix_since_arm else None


@guard
def armed_no_fix_yet(e, s: Situation) -> str | None:
    return "armed, no wall fix yet"


# -- 8. wall lost ---------------------------------------------------------------------------

@guard
def wall_lost(e, s: Situation) -> str | None:
    """A wall mode (not on dead reckoning) without a credible wall."""
    if s.on_dead_reckoning or s.credible:
        return None
    age, cfg = s.fix_age, e.config
    return (f"no accepted fix for {age:.1f} s" if age > cfg.lost_wall_timeout_s
            else f"estimate invalid: {getattr(s.est, 'status', 'invalid')}")


# -- 10. the wall modes ---------------------------------------------------------------------

@guard
def within_standoff(e, s: Situation) -> str | None:
    """The standoff rule on the estimate: ``x - 2 sigma_x`` below ``min_standoff_m`` (in
    TOO NEAR: below it + ``TOO_NEAR_HYSTERESIS_M``, and the reason stays)."""
    if s.on_dead_reckoning:
        return None
    cfg, ms = e.config, e.mode_state
    x, near = e._near_wall(s.est)
    too_near = ms.mode == TOO_NEAR
    if math.isfinite(near) and (near < cfg.min_standoff_m or (
            too_near and near < cfg.min_standoff_m + TOO_NEAR_HYSTERESIS_M)):
        if too_near:
            return ms.reason
        return (f"{x:.2f} m from the wall (2 sigma {x - near:.2f} m), below the standoff "
                f"{cfg.min_standoff_m:g} m: backing off to x_d {e.follower.setpoint.x_d:g} m")
    return None


@guard
def backed_off(e, s: Situation) -> str | None:
    """TOO NEAR (not on dead reckoning) beyond the standoff + ``TOO_NEAR_HYSTERESIS_M``."""
    if s.on_dead_reckoning:
        return None
    x, near = e._near_wall(s.est)
    if math.isfinite(near) and near < e.config.min_standoff_m + TOO_NEAR_HYSTERESIS_M:
        return None
    return f"backed off to {x:.2f} m"


@guard
def corner_turned(e, s: Situation) -> str | None:
    if abs(wrap(s.est.psi - e.follower.setpoint.psi_d)) < math.radians(CORNER_DONE_DEG):
        return f"corner turned ({e.corners_turned + 1})"
    return None


@action
def count_corner(e, s: Situation | None) -> None:
    e.corners_turned += 1


@guard
def something_ahead(e, s: Situation) -> str | None:
    """A corner, a wall across the way or the wall's end seen ahead (by the fixes): what the
    rows that hold, reverse or turn for one need (``needs``)."""
    if e._corner is not None or e._candidate is not None or e._end_ahead is not None:
        return "something ahead"
    return None


@guard
def corner_to_hold(e, s: Situation) -> str | None:
    """An inner corner within max(x_d, look-ahead) with ``corner_action`` "hold"."""
    cfg, ln = e.config, e._corner
    if ln is not None and cfg.corner_action == "hold" and \
            ln.x <= max(e.follower.setpoint.x_d, cfg.wall_end_lookahead_m):
        return f"inner corner {ln.x:.2f} m ahead: holding (corner_action hold)"
    return None


@guard
def wall_across_the_way(e, s: Situation) -> str | None:
    """A wall across the way within the look-ahead (not yet a corner to turn)."""
    cand = e._candidate
    if cand is not None and cand.x <= e.config.wall_end_lookahead_m:
        return f"wall across the way {cand.x:.2f} m ahead: holding"
    return None


def _end_seen(e) -> float | None:
    """The visible end within the look-ahead in agreeing fixes for ``wall_end_seen_s`` (on
    the fixes' capture times: at 2 Hz, 0.9 s is 3 fixes in a row), where no wall across the
    way will be turned: its distance, m; else None."""
    cfg, end, cand = e.config, e._end_ahead, e._candidate
    if end is None:
        return None
    look = cfg.wall_end_lookahead_m
    turning = cfg.corner_action == "turn" and cand is not None and cand.x > look
    if end is not None and end <= look and e._end_seen_for() >= cfg.wall_end_seen_s \
            and not turning:
        return end
    return None


@guard
def wall_end_to_reverse(e, s: Situation) -> str | None:
    end = _end_seen(e) if e.config.wall_end_action == "reverse" else None
    if end is None:
        return None
    return f"wall ends {end:.2f} m ahead: reversing (ydot_d now {-e.follower.setpoint.ydot_d:g} m/s)"


@action
def reverse_travel(e, s: Situation | None) -> None:
    """``wall_end_action`` "reverse": ydot_d changes sign; the end is forgotten."""
    sp = e.follower.setpoint
    e.follower.setpoint = _replace(sp, ydot_d=-sp.ydot_d)
    e._end_ahead = None


@guard
def wall_end_ahead(e, s: Situation) -> str | None:
    end = _end_seen(e) if e.config.wall_end_action != "reverse" else None
    if end is None:
        return None
    return (f"wall ends {end:.2f} m ahead (look-ahead {e.config.wall_end_lookahead_m:g} m): "
            f"holding x_d, psi_d, z_d")


@guard
def wall_end_clear(e, s: Situation) -> str | None:
    """Neither the end nor a wall across the way near in the fixes for ``wall_end_clear_s``
    (on their capture times: at 2 Hz, 0.9 s is 3 fixes in a row; at once when no along-wall
    motion is wanted), and no corner ahead."""
    cand, look = e._candidate, e.config.wall_end_lookahead_m
    if e._corner is None and (cand is None or cand.x > look) and (
            e._travel() == 0 or e._clear_for() >= e.config.wall_end_clear_s):
        return ("wall end no longer ahead" if e._travel() else
                "wall end: no along-wall motion wanted")
    return None

