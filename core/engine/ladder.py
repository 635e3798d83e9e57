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
from operator import attrgetter

from core.control import nearest_wall_py as nearest_wall
from core.fossen import wrap
from core.fusion import Estimate
from core.modes import DISARMED, FAILSAFE, MODE_TABLE, TOO_NEAR, ModeTable, Transition
from core.engine.config import (COMPARISON_REJECTIONS, CORE_ARM_REASON, CORNER_DONE_DEG,
                                FOREIGN_ARM_ALERT_S, FOREIGN_ARM_REASON, HEALTH_CHECK_S,
                                LINK_FAULT_PREFIX, LINK_FAULT_RESUME_S, LINK_FAULT_RESUMES,
                                LINK_FAULT_WINDOW_S, STRONG_FIX_FACTOR,
                                TOO_NEAR_HYSTERESIS_M)
from core.engine.machine import (ACTIONS, CALM_MARGIN_S, GUARDS, QUIET, STILL, TICK_LOOKS, Calm,
                                 FailsafeState, Situation, action, calm_watches_hold, guard, quiet,
                                 still)
from core.engine.watchdog import ON_SONAR


#: the calm's key (:class:`core.engine.machine.Calm`): the inputs of the ladder's guards that
#: change only on events, read as one tuple of the engine and compared in a calm tick (``==``:
#: each the same object, or an equal value; a fix's wall line, whose inlier mask cannot be
#: compared so, is a new object at every fix that finds one, and such a comparison counts as
#: different): the mode state (the mode and reason, the operator's arm, a fix since arming, the
#: sub-states), the link's armed flag, the arming time, the fix path's findings ahead (and when
#: its run of clear fixes began, WALL END's) and the configuration. What changes only in the
#: ladder's walk (its actions), in :meth:`ModeLadder.set_mode`, a command
#: (:meth:`ModeLadder._command`) or a link call raising (``Engine._link_error``) drops the calm
#: there instead: the setpoint, the sub-states as a command sets them. (A table, guards or
#: actions changed on a live engine need ``_walk_of`` and ``_calm`` dropped.)
CALM_KEY = attrgetter("mode_state.mode", "mode_state.reason", "mode_state.operator_armed",
                      "mode_state.fix_since_arm", "mode_state.evasion", "mode_state.lost",
                      "mode_state.failsafe", "mode_state.ident", "link.armed", "_armed_t",
                      "_corner", "_candidate", "_end_ahead", "_clear_since", "config")


#: the calm tick's deadline and watches, as Python (core.engine.machine.calm_watches_hold's
#: own function; the engine's compiled quiet tick calls it compiled)
_calm_watches_hold = calm_watches_hold.py_func


class ModeLadder:
    """The engine's mode changes (a part of :class:`core.engine.Engine`)."""

    #: the mode machine the engine flies (a subclass may fly an extended one:
    #: :meth:`core.modes.ModeTable.with_rows`, with its guards, actions and laws)
    mode_table: ModeTable = MODE_TABLE
    guards = GUARDS
    actions = ACTIONS
    #: a tick on which the calm holds checks it instead of walking (:meth:`_update_mode`);
    #: False: every tick walks (the tests' reference)
    calm_ticks = True
    #: what a quiet tick checks (:class:`core.engine.machine.Calm`), None: the next tick walks
    _calm: Calm | None = None
    #: a quiet tick of SERVOING or CORNER leaves its surge look to the law's compiled call
    #: (:meth:`_update_mode`); False: the look runs in the ladder (the tests' reference; a
    #: subclass whose law of those modes is not ``ControlLaws._follow`` sets it False)
    steady_ticks = True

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
        if self._is_as_now(mode, reason):
            return
        ms = self.mode_state
        old = ms.mode
        self._calm = None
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

    def _is_as_now(self, mode: str | None, reason: str) -> bool:
        """``mode`` and ``reason`` the ones the engine is in: :meth:`set_mode` does nothing."""
        ms = self.mode_state
        return mode == ms.mode and reason == ms.reason

    def _takes_no_effect(self, row: Transition, reason: str) -> bool:
        """Taking ``row`` with ``reason`` (:meth:`_take`) changes nothing and ends the walk:
        a settling row with no enter or then action into the mode with its own reason (the
        mode change :meth:`set_mode` leaves undone; a row with no mode alerts)."""
        return (row.settles and not row.enter and not row.then and row.to is not None
                and self._is_as_now(row.to, reason))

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
        plans = self.__dict__.setdefault("_calm_plan_of", {})
        self._calm = None
        guards, actions = self.guards, self.actions

        def named(registry, name):   # (an unregistered name raises where it is reached)
            return registry.get(name) or (lambda e, s: registry[name](e, s))

        walk, plan = [], []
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
            plan.append((stage.look, stage.needs,
                         tuple((need, tuple(row.guard for _, row, _ in rs)) for need, rs in blocks),
                         stage.holds))
        walks[mode] = walk = tuple(walk)
        plans[mode] = tuple(plan)
        return walk

    def _update_mode(self, t: float, est: Estimate) -> None:
        """The tick's ladder: the link health check (also while disarmed: stale alerts), then
        the walked stages' rows of :attr:`mode_table` in order, until one ends it: the
        mode's walk (:meth:`_walk`) until a row is taken, the rest after it in the mode it
        leaves the ladder in (:meth:`_walk_on`). A quiet tick (the last walk took no row
        and its calm holds: :class:`core.engine.machine.Calm`) checks the calm and runs the
        tick looks instead (the surge monitor's); news from one of them, and the tick
        walks (the look not run again).

        A quiet tick that leaves its one look, the surge monitor's on a fresh DVL velocity,
        to its law, eqs. 7-8 on the estimate, sets :attr:`_look` to the look's arguments
        (``Evasion._surge_look``): ``ControlLaws._follow`` runs the look and the law in one
        compiled call and walks on the look's news before any law (:attr:`steady_ticks`); a
        look its law leaves, the engine's tick runs after it (``Engine._run_left_look``).
        Else :attr:`_look` is None (the look run here, or a walk). It is set here, not
        returned, so that no caller that drops a result can leave a tick unmonitored."""
        self._look = None
        link_problem = None
        if t - self._health_t >= HEALTH_CHECK_S:
            self._health_t = t
            link_problem = self._link_problem(t)
        self._ladder(t, est, link_problem)

    def _ladder(self, t: float, est: Estimate, link_problem: str | None) -> None:
        """:meth:`_update_mode` after its health check (``link_problem``: its finding, None
        when none or when it was not due): the calm's checks and looks, or the walk. (Also
        the engine's quiet tick broken at its health check: ``Engine.finish_tick``.)"""
        calm = self._calm
        if calm is not None:
            # the calm's checks (Calm): the key equal, before the deadline, the watches on
            # their quiet side. A comparison or figure that raises (a wall line's inlier
            # mask, a value that is not a number) or a NaN x - 2 sigma_x (the guard takes x
            # then) does not hold: the tick walks
            try:
                nav_t = self._nav_t
                nav_on = calm.nav_n >= 0
                cw = calm.credible
                holds = (link_problem is None and CALM_KEY(self) == calm.key
                         and (not nav_on or len(nav_t) == calm.nav_n)
                         and _calm_watches_hold(
                             t, calm.until, -1.0 if cw is None else (1.0 if cw else 0.0),
                             bool(est.valid), est.fix_age_s, self.config.lost_wall_timeout_s,
                             calm.near_min, calm.near_max, est.x, est.var_x, nav_on,
                             min(nav_t.values()) if nav_on else math.inf, calm.nav_from,
                             calm.nav_limit))
            except (TypeError, ValueError):
                holds = False
            if holds:
                looks = calm.looks
                if (self.steady_ticks and len(looks) == 1 and looks[0][0] == "watch_surge"
                        and self.control_laws[self.mode_state.mode] == "_follow"):
                    look = self._surge_look(t, est)
                    if look is not None:   # (else the monitor's own update: run here)
                        self._look = look
                        return
                for name, look in looks:
                    news = look(t, est)
                    if news is not None:
                        self._walk_on_news(t, est, link_problem, name, news)
                        return
                return
            self._calm = None
        self._walk_tick(t, est, link_problem, None)

    def _walk_on_news(self, t: float, est: Estimate, link_problem: str | None, name: str,
                      news: str) -> None:
        """A quiet tick's look ``name`` had ``news``: the calm dropped and the tick walks, the
        news handed over (``Situation.looked``: the look not judged twice)."""
        self._calm = None
        self._walk_tick(t, est, link_problem, {name: news})

    def _walk_tick(self, t: float, est: Estimate, link_problem: str | None,
                   looked: dict | None) -> None:
        """:meth:`_update_mode`'s walk (``looked``: the news of the tick looks a calm tick ran:
        ``Situation.looked``); when it takes no row, or ends with no effect (at a stage's
        holds giving its reason, or at a settling row into the mode with its own reason),
        the calm after it (:meth:`_calm_after`)."""
        s = Situation(self, t, est, link_problem)
        s.looked = looked
        mode = self.mode_state.mode
        try:
            walk = self._walk_of[mode]
        except (AttributeError, KeyError):
            walk = self._walk(mode)
        for stage in walk:
            k, look, needs, blocks, holds = stage
            if look is not None:
                look(self, s)
            if needs is not None and needs(self, s) is None:
                continue   # (none of its rows' guards nor its holds can give a reason)
            for block in blocks:
                row_needs, rows = block
                if row_needs is not None and row_needs(self, s) is None:
                    continue   # (none of these rows' guards can give a reason)
                for entry in rows:
                    i, row, g = entry
                    reason = g(self, s)
                    if reason is not None:
                        # (a settling row into the mode with its own reason changes nothing:
                        # set_mode does nothing; the walk ends there, as at a holds)
                        still = self._takes_no_effect(row, reason)
                        self._walk_on(k, i, row, reason, s)
                        if still and self.calm_ticks:
                            self._calm = self._calm_after(mode, s, (
                                walk.index(stage), blocks.index(block), rows.index(entry)))
                        return
            if holds is not None and holds(self, s) is not None:
                if self.calm_ticks:   # (a holds with no STILL rule: none, _calm_after's check)
                    self._calm = self._calm_after(mode, s, (walk.index(stage), None, None))
                return
        if self.calm_ticks:
            self._calm = self._calm_after(mode, s)

    def _calm_after(self, mode: str, s: Situation,
                    end: tuple[int, int | None, int | None] | None = None) -> Calm | None:
        """The calm after a walk in ``mode`` on its Situation ``s`` that took no row (``end``
        None), or that ended with no effect at ``end``: ``(j, None, None)`` the holds of its
        ``j``-th stage, ``(j, b, p)`` the ``p``-th row of that stage's block ``b``, a settling
        row giving the mode's own reason. The rules of what the walk judges, in its order: the
        :data:`core.engine.machine.QUIET` rule of each guard or look before the end (a needs
        that its rule says gives None covers its rows and holds, as in the walk), the
        :data:`core.engine.machine.STILL` rule of the guard it ended on and of the needs that
        let the walk reach it (the stage's, the block's). None when one has no rule or its
        rule cannot say."""
        plan = self.__dict__.get("_calm_plan_of", {}).get(mode)
        if plan is None:   # (the walks' cache dropped without it: none until rebuilt)
            return None
        stop, at_block, at_row = end if end is not None else (len(plan), None, None)
        if end is not None:   # (a guard it ended on without a rule: none, before any rule runs)
            _, needs, blocks, holds = plan[stop]
            ended = [needs] if needs else []
            if at_block is None:
                ended.append(holds)
            else:
                row_needs, row_guards = blocks[at_block]
                ended += [row_needs, row_guards[at_row]] if row_needs else [row_guards[at_row]]
            if not all(name in STILL for name in ended):
                return None
        calm = Calm(CALM_KEY(self))
        untils, looks = [math.inf], []

        def until(rules: dict, name: str) -> bool:
            """The rule of ``name`` in ``rules`` says until when its guard stays as it is
            (kept in ``untils``): True; it has no rule or its rule cannot say: False."""
            fn = rules.get(name)
            u = None if fn is None else fn(self, s, calm)
            if u is None:
                return False
            untils.append(u)
            return True

        for j, (look, needs, blocks, holds) in enumerate(plan[:stop + 1]):
            last = j == stop
            if look:
                if look in TICK_LOOKS:
                    looks.append((look, getattr(self, TICK_LOOKS[look])))
                elif not until(QUIET, look):
                    return None
            if needs:
                if last:   # (it gave a reason: the walk judged the stage)
                    if not until(STILL, needs):
                        return None
                elif until(QUIET, needs):   # the stage's rows and holds ruled out with it
                    continue
            for b, (row_needs, row_guards) in enumerate(blocks):
                if last and b == at_block:   # the block of the row the walk ended on
                    if row_needs and not until(STILL, row_needs):
                        return None
                    if not (all(until(QUIET, name) for name in row_guards[:at_row])
                            and until(STILL, row_guards[at_row])):
                        return None
                    break
                if row_needs and until(QUIET, row_needs):   # the block's rows ruled out with it
                    continue
                if not all(until(QUIET, name) for name in row_guards):
                    return None
            else:
                if holds and not until(STILL if last else QUIET, holds):
                    return None
        until_t = min(untils)
        if calm.broken or not until_t > s.t:
            return None
        calm.until, calm.looks = until_t, tuple(looks)
        return calm

    def _command(self, cmd) -> dict:
        """A command is an event: the next tick walks (then its calm is built anew)."""
        self._calm = None
        return super()._command(cmd)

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

    def _sonar_outranks(self, fix):
        """A fix the gate rejected (``fix``, not accepted), taken against the estimate when
        the sonar, not the estimate, is to be believed (``Engine._take_fix`` then restarts
        the estimate on it, as on any accepted fix, so that every rule that reads the
        estimate sees it: the standoff rules, LOST WALL's, IDENT's, the failsafe's, per tick
        and in a stretch): a strong fix rejected only for disagreeing with the estimate
        (:func:`contradicts`) that

        - puts the wall nearer than the distance the engine holds (the hold-off distance,
          ``max(x_d, min_standoff_m + 0.5 m + 2 sigma_x)``: ``LostWall._hold_off_m``) and
          nearer than the estimate by more than the detector's ``max_jump_x_m`` (a
          disagreement no noise explains): an estimate that puts the wall too far drives the
          vehicle into it, a wrong near fix only away from it; or
        - puts the wall nearer than the distance held and nearer than the estimate by less
          than that (beyond the gate all the same: it was rejected for it), confirmed by the
          fix before it (:meth:`_near_fix_confirmed`: also strong, contradicting and within
          ``max_jump_x_m`` of it, captured within ``lost_wall_timeout_s``). Without this the
          gap between the gate and ``max_jump_x_m`` locks the sonar out while the estimate
          drifts towards the wall (a DVL reading zero); a single ghost is not taken, and two
          that agree move the estimate by less than ``max_jump_x_m``, away from the wall; or
        - contradicts an estimate resting on one unconfirmed fix: the last fix the gate
          accepted had nothing to be compared with (the first since arming: its ``nis``
          NaN) and none has agreed with it since. One frame (a multipath ghost) does not
          lock out the sonar; two fixes in a row that agree confirm the wall.

        Returns the fix accepted, its reason saying why (and the gate's), with a warning;
        else ``fix`` itself."""
        if not contradicts(self, fix):
            return fix
        est = self.estimate
        last = self.detector.last_accepted
        if est is not None and fix.x < self._hold_off_m(est) and (
                est.x - fix.x > self.detector.config.max_jump_x_m):
            why = (f"{fix.inliers} inliers put the wall {fix.x:.2f} m away, nearer than the "
                   f"estimate's {est.x:.2f} m and the {self._hold_off_m(est):.2f} m held: near "
                   f"the wall the sonar outranks the estimate")
        elif last is not None and last.nis != last.nis:
            why = (f"{fix.inliers} inliers at {fix.x:.2f} m against an estimate resting on one "
                   f"unconfirmed fix ({last.inliers} inliers at {last.x:.2f} m, {last.t:.2f} s)")
        elif est is not None and fix.x < min(est.x, self._hold_off_m(est)) and (
                self._near_fix_confirmed(fix)):
            prev = self.last_fix
            why = (f"{fix.inliers} inliers put the wall {fix.x:.2f} m away, nearer than the "
                   f"estimate's {est.x:.2f} m and the {self._hold_off_m(est):.2f} m held, "
                   f"confirmed by the fix before ({prev.inliers} inliers at {prev.x:.2f} m, "
                   f"{prev.t:.2f} s): near the wall the sonar outranks the estimate")
        else:
            return fix
        self._alert("warning", f"fix at {fix.t:.2f} s taken against the estimate: {why} "
                               f"(the gate: {fix.reason})")
        return _replace(fix, accepted=True,
                        reason=f"taken against the estimate: {why} (the gate: {fix.reason})")

    def _near_fix_confirmed(self, fix) -> bool:
        """The fix before ``fix`` (``last_fix``: the one the engine took last) also strong and
        contradicting the estimate (:func:`contradicts`), within the detector's
        ``max_jump_x_m`` of ``fix`` and captured before it by no more than
        ``lost_wall_timeout_s``: two fixes in a row that agree on a wall the estimate does
        not see."""
        prev = self.last_fix
        return (prev is not None and contradicts(self, prev)
                and abs(prev.x - fix.x) <= self.detector.config.max_jump_x_m
                and 0.0 < fix.t - prev.t <= self.config.lost_wall_timeout_s)

    def _near_wall(self, est: Estimate) -> tuple[float, float]:
        """(x, x - 2 sigma_x): the estimate's distance and the standoff rule's (the distance
        itself when the rule's is not finite)."""
        x = est.x
        near = nearest_wall(x, est.var_x)
        return x, (near if math.isfinite(near) else x)


def contradicts(e, fix) -> bool:
    """``fix`` a strong one (at least ``STRONG_FIX_FACTOR`` x the ``min_inliers`` it was
    judged with, :func:`judged_min_inliers`; a finite pose) that the gate rejected only for
    disagreeing with the estimate (its innovation or its jump: ``COMPARISON_REJECTIONS``): a
    good fix on its own, a sonar that sees a wall the estimate does not."""
    return (not fix.accepted and fix.reason.startswith(COMPARISON_REJECTIONS)
            and fix.inliers >= STRONG_FIX_FACTOR * judged_min_inliers(e)
            and math.isfinite(fix.x) and math.isfinite(fix.psi))


def judged_min_inliers(e) -> int:
    """The inlier floor the engine's fixes are judged with: a scanning sonar's sweep,
    ``scan.min_points`` (``Scanning._end_sweep``'s ``min_inliers``: a Ping360 sweep has ~14
    returns, never 2 x the imaging detector's 20); an imaging frame's (or a detection's), the
    detector's ``min_inliers``. The sonar is a scanning one once it has sent a beam."""
    return e.config.scan.min_points if e.sonar_beams else e.detector.config.min_inliers


# -- 1. disarmed ----------------------------------------------------------------------------

@action
def note_disarmed(e, s: Situation) -> None:
    """Not armed: why, kept for the row; no fix since arming (but through a link fault).

    The link's ``fault`` (core.link: the autopilot's heartbeat lost, its flight mode switched,
    the vehicle armed still) is no disarm: the operator's arm is kept, neutral thrust, the reason
    names the fault, a warning when it begins (:func:`_count_link_fault`), an alarm when a fix
    during it puts the wall inside the standoff (:func:`_fault_fix_alarm`), and the flight
    resumes when the link reports armed again: no new start (the fix since arming and the
    integrators kept, the ladder's guards judging the estimate: TOO NEAR inside the standoff),
    while the link faults add up to ``LINK_FAULT_RESUME_S`` or less within the last
    ``LINK_FAULT_WINDOW_S``; beyond it the operator's arm ends (a heartbeat that flaps too).
    While the link gives evidence that the vehicle still takes the core's commands (its
    ``takes_commands``: the autopilot's heartbeat lost, its attitude still arriving) and the
    sonar has a fresh fix, the fault keeps clear of the wall on the sonar instead of neutral
    thrust (:func:`link_fault_keeps_clear`, found here as ``s.found["link keep clear"]``);
    beyond ``LINK_FAULT_RESUME_S`` too, latched for the operator's arm (a current must not set
    the vehicle onto the wall when the arm ends); without that evidence, neutral or zero.
    The autopilot reporting disarmed clears the operator's arm: the operator arms again.
    Armed from elsewhere is a precondition, never a trigger, with a warning every
    ``FOREIGN_ARM_ALERT_S``; "elsewhere" is not the core's own arm (the link's
    ``armed_by_core``)."""
    if s.armed:
        return
    ms = e.mode_state
    why = "link disarmed"
    if ms.operator_armed:
        fault = link_fault(e.link)
        keep = _link_fault_keep_clear_words(e, s) if fault is not None else None
        total = _count_link_fault(e, s.t, fault, keep is not None)
        if keep is None and ms.failsafe.link_fault:   # the evidence gone: neutral or zero
            ms.failsafe = FailsafeState()
        if keep is not None:
            over = total > LINK_FAULT_RESUME_S
            s.found["link keep clear"] = (
                f"{LINK_FAULT_PREFIX}{fault[0]}; the link in fault {total:.1f} s of the last "
                f"{LINK_FAULT_WINDOW_S:g} s, for over {LINK_FAULT_RESUME_S:g} s: {keep}; the "
                f"operator must arm again" if over else
                f"{LINK_FAULT_PREFIX}{fault[0]}: {keep}; {LINK_FAULT_KEEP_RESUMES}", over)
            return
        if fault is not None and total <= LINK_FAULT_RESUME_S:
            why = f"{LINK_FAULT_PREFIX}{fault[0]}: {LINK_FAULT_RESUMES}"
            _fault_fix_alarm(e, s)
        else:
            ms.operator_armed = False
            why = (f"{LINK_FAULT_PREFIX}{fault[0]}; the link in fault {total:.1f} s of the last "
                   f"{LINK_FAULT_WINDOW_S:g} s, for over {LINK_FAULT_RESUME_S:g} s: the operator "
                   f"must arm again" if fault is not None else
                   "link disarmed (the autopilot reports disarmed): the operator must arm again")
    elif e.link.armed:
        why = _armed_elsewhere(e)
        if ms.reason != why and s.t - ms.foreign_alert_t >= FOREIGN_ARM_ALERT_S:
            ms.foreign_alert_t = s.t
            e._alert("warning", why)
    s.found["disarmed"] = why
    if not ms.operator_armed:   # (a link fault's neutral thrust keeps it: no new start)
        ms.fix_since_arm = False


def _count_link_fault(e, t: float, fault: tuple[str, float] | None,
                      keeps_clear: bool = False) -> float:
    """The link faults' time within the last ``LINK_FAULT_WINDOW_S`` before ``t``, s, this
    tick's ``fault`` (its reason and how long it has lasted) counted in
    (``Engine._link_faults``, the spans of the window: a fault that goes on extends its span,
    one that begins after a gap starts a new one, with a warning saying whether it begins
    keeping clear of the wall, ``keeps_clear``, or at neutral thrust)."""
    window = LINK_FAULT_WINDOW_S
    spans = [sp for sp in e._link_faults if sp[1] > t - window]
    if fault is not None:
        lasted = fault[1]
        start = t - lasted if math.isfinite(lasted) and lasted >= 0.0 else t
        if spans and start <= spans[-1][1] + 1.5 * e.config.period_s:
            spans[-1] = (min(spans[-1][0], start), t, spans[-1][2])
        else:
            spans.append((start, t, False))
            before = sum(b - max(a, t - window) for a, b, _ in spans[:-1])
            how = ("keeping clear of the wall on the sonar while the autopilot's attitude "
                   "arrives" if keeps_clear else "neutral thrust")
            fs = e.mode_state.failsafe
            arm = ("latched: the operator must arm again" if fs.latched and fs.link_fault
                   else "the operator's arm kept")
            e._alert("warning", f"{LINK_FAULT_PREFIX}{fault[0]}: {how}, {arm} "
                                f"(the link in fault {before:.1f} s of the last {window:g} s "
                                f"before; the arm ends beyond {LINK_FAULT_RESUME_S:g} s)")
    e._link_faults = tuple(spans)
    return sum(b - max(a, t - window) for a, b, _ in spans)


def _fault_fix_alarm(e, s: Situation) -> None:
    """During a link fault (neutral thrust, the operator's arm kept), a fix captured since it
    began that puts the wall inside the standoff + ``TOO_NEAR_HYSTERESIS_M`` (the sea sets
    the vehicle onto the wall it cannot thrust away from): an alarm, once a fault."""
    a, b, alarmed = e._link_faults[-1]
    fix = e.last_fix
    limit = e.config.min_standoff_m + TOO_NEAR_HYSTERESIS_M
    if alarmed or fix is None or not fix.accepted or not fix.t >= a or not fix.x < limit:
        return
    e._link_faults = e._link_faults[:-1] + ((a, b, True),)
    e._alert("alarm", f"{LINK_FAULT_PREFIX}a fix at {fix.t:.2f} s puts the wall {fix.x:.2f} m "
                      f"away, inside the standoff + {TOO_NEAR_HYSTERESIS_M:g} m ({limit:g} m), "
                      f"while the link's fault holds neutral thrust ({s.t - a:.1f} s)")


#: how a link fault's keep-clear resumes (its reason's end, as ``LINK_FAULT_RESUMES``)
LINK_FAULT_KEEP_RESUMES = (f"the flight resumes if the link reports armed again within "
                           f"{LINK_FAULT_RESUME_S:g} s of link faults in any "
                           f"{LINK_FAULT_WINDOW_S:g} s")


def _link_fault_keep_clear_words(e, s: Situation) -> str | None:
    """Through a link fault, the words of its keep-clear on the sonar when it can keep clear:
    the link's evidence that the vehicle takes the core's commands (:func:`link_takes_commands`)
    and a fix accepted within ``lost_wall_timeout_s`` with a wall to hold off (as the
    navigation FAILSAFE's: ``_sonar_cannot_keep_clear``); else None (neutral thrust)."""
    if not link_takes_commands(e.link) or e._sonar_cannot_keep_clear(s, link=True) is not None:
        return None
    est = s.est
    return (f"keeping clear of the wall on the sonar while the autopilot's attitude arrives (a "
            f"fix {s.fix_age:.1f} s old puts it {est.x:.2f} m away): holding off it at "
            f"{e._hold_off_said(est)}, neutral thrust if either goes")


def link_takes_commands(link) -> bool:
    """The link's evidence that the vehicle takes the core's commands through its fault
    (``takes_commands``, core.link: the autopilot's other messages arriving fresh); a link
    without it has none."""
    return getattr(link, "takes_commands", False) is True


@guard
def link_fault_keeps_clear(e, s: Situation) -> str | None:
    """A link fault the vehicle still takes the core's commands through (:func:`note_disarmed`'s
    finding), with the operator's arm in force: FAILSAFE keeping clear of the wall on the sonar
    (a current would set a vehicle at neutral thrust onto it), again when it latches beyond
    ``LINK_FAULT_RESUME_S``; not from another latched FAILSAFE (which stays)."""
    found = s.found.get("link keep clear")
    if found is None:
        return None
    why, over = found
    ms = e.mode_state
    fs = ms.failsafe
    if fs.latched and not fs.link_fault or ms.mode == FAILSAFE and fs.link_fault and fs.latched == over:
        return None
    return why


@quiet("link_fault_keeps_clear")
def link_fault_keeps_clear_calm(e, s: Situation, calm: Calm) -> float | None:
    """Armed, the operator's arm not in force (no finding: :func:`note_disarmed`) or another
    FAILSAFE latched (which stays), each in the calm's key: none."""
    ms = e.mode_state
    fs = ms.failsafe
    held = s.armed or not ms.operator_armed or (fs.latched and not fs.link_fault)
    return math.inf if held else None


@action
def keep_clear_through_link_fault(e, s: Situation) -> None:
    """FAILSAFE's keep-clear on the sonar (``core.engine.laws``: eqs. 7-8 holding the hold-off
    distance, no along-wall motion), sent through the link fault (``link_fault``), latched
    beyond ``LINK_FAULT_RESUME_S``; the integrators kept (no new start). A surge evasion under
    way goes on (``ControlLaws._law_failsafe`` flies it: eqs. 7-8 cannot back off a stuck
    surge, and holding off the wall with them ran it astern out of the sonar's reach, paper-calm
    in 0.1 m/s: x 4.3 -> 10 m, the keep-clear lost with the fixes, neutral, the arm ended)."""
    ms = e.mode_state
    ms.failsafe = FailsafeState(latched=s.found["link keep clear"][1], action="zero",
                                keep_clear=ON_SONAR, link_fault=True)
    if ms.evasion is not None and not s.found["link keep clear"][1]:
        e._alert("warning", "link fault during the surge evasion: the evasion goes on, sent "
                            "through the link fault (eqs. 7-8 cannot back off a stuck surge)")


@guard
def link_fault_over(e, s: Situation) -> str | None:
    """Keeping clear through a link fault not latched, and the link reports armed again: the
    flight resumes through the ladder's rows below (DISARMED's, the operator's arm and the fix
    since arming kept: as a neutral fault's resume)."""
    fs = e.mode_state.failsafe
    if not s.armed or not fs.link_fault or fs.latched:
        return None
    return "link fault over (the link reports armed again): the flight resumes"


@quiet("link_fault_over")
def link_fault_over_calm(e, s: Situation, calm: Calm) -> float | None:
    """Not keeping clear through a link fault, or latched (the key: the failsafe's sub-state):
    none."""
    fs = e.mode_state.failsafe
    return math.inf if not fs.link_fault or fs.latched else None


@action
def end_link_keep_clear(e, s: Situation) -> None:
    """The keep-clear over; a surge evasion flown through it ends too (the ladder's rows
    below judge the flight afresh, the surge monitor finds a stuck surge again)."""
    e.mode_state.failsafe = FailsafeState()
    e.mode_state.evasion = None


def link_fault(link) -> tuple[str, float] | None:
    """The link's fault (its reason, how long it has lasted, s) or None; a link without the
    attribute (the simulator's) has none."""
    return getattr(link, "fault", None)


def _armed_elsewhere(e) -> str:
    """Why the core is disarmed though the link reports armed: another station's arm, or the
    core's own arm outliving the operator's (``CORE_ARM_REASON``)."""
    return CORE_ARM_REASON if getattr(e.link, "armed_by_core", False) else FOREIGN_ARM_REASON


#: the reasons :func:`link_disarmed` replaces when they no longer hold (the rest stay, so the
#: operator reads why the arm ended)
_PASSING_REASONS = (FOREIGN_ARM_REASON, CORE_ARM_REASON)


def _passing(reason: str) -> bool:
    return reason in _PASSING_REASONS or (reason.startswith(LINK_FAULT_PREFIX)
                                          and reason.endswith(LINK_FAULT_RESUMES))


@quiet("note_disarmed")
def note_disarmed_calm(e, s: Situation, calm: Calm) -> float | None:
    """Armed (the calm's key: the operator's arm and the link's): it does nothing. Not
    armed, once it has cleared the operator's arm and the fix since arming (the key): what
    it finds is the key's (the link's armed flag), and it does nothing until the armed
    elsewhere warning is due again (not while the mode's reason says so)."""
    if s.armed:
        return math.inf
    ms = e.mode_state
    if ms.operator_armed or ms.fix_since_arm:
        return None
    if e.link.armed and ms.reason != _armed_elsewhere(e):
        return ms.foreign_alert_t + FOREIGN_ARM_ALERT_S - CALM_MARGIN_S
    return math.inf


@guard
def link_disarmed(e, s: Situation) -> str | None:
    """Not armed, and not a latched FAILSAFE (which stays visible while the link is
    disarmed): DISARMED with why (again when a passing reason -- armed elsewhere, a link
    fault the flight resumes from -- comes or goes, or the fault's changes)."""
    why = s.found.get("disarmed")
    ms = e.mode_state
    if why is None or ms.failsafe.latched:
        return None
    if ms.mode != DISARMED or why != ms.reason and (_passing(why) or _passing(ms.reason)
                                                    or why.startswith(LINK_FAULT_PREFIX)):
        return why
    return None


@quiet("link_disarmed")
def link_disarmed_calm(e, s: Situation, calm: Calm) -> float | None:
    """It gives no reason (its inputs are the key's: the arm, the mode and its reason, the
    latch, and what :func:`note_disarmed` found of them)."""
    return math.inf if link_disarmed(e, s) is None else None


@guard
def not_armed(e, s: Situation) -> str | None:
    return "not armed" if not s.armed else None


@quiet("not_armed")
def not_armed_calm(e, s: Situation, calm: Calm) -> float | None:
    """Armed (the calm's key): no reason."""
    return math.inf if s.armed else None


@still("not_armed")
def not_armed_still(e, s: Situation, calm: Calm) -> float | None:
    """Not armed (the calm's key): its reason, the disarmed stage's rows judged and its
    holds ending the ladder."""
    return math.inf if not s.armed else None


# -- 6. acquire -----------------------------------------------------------------------------

@guard
def wall_acquired(e, s: Situation) -> str | None:
    return "wall acquired" if s.credible and e.mode_state.fix_since_arm else None


@quiet("wall_acquired")
def wall_acquired_calm(e, s: Situation, calm: Calm) -> float | None:
    """No fix since arming (the key): none; else no credible wall, while there is none."""
    if not e.mode_state.fix_since_arm:
        return math.inf
    return calm.watch_credible(False) if not s.credible else None


@guard
def armed_no_fix_yet(e, s: Situation) -> str | None:
    """Armed, no credible wall: no fix since arming, or a link fault's resume without a
    fresh fix (its fix since arming kept: ``note_disarmed``), which keeps off a wall the
    estimate still dead-reckons within the hold-off distance (``_station_keep_out``, as an
    arm does: :func:`resume_keep_out`)."""
    if not e.mode_state.fix_since_arm:
        return "armed, no wall fix yet"
    keep_out = e._station_keep_out()
    s.found["keep_out"] = keep_out
    return (f"link fault over, no fix for {s.fix_age:.1f} s" + (keep_out[1] if keep_out
                                                               else ": station keeping"))


@action
def resume_keep_out(e, s: Situation) -> None:
    """A link fault's resume into SEARCHING: the station hold kept off the dead-reckoned
    wall (:func:`armed_no_fix_yet`'s finding), else started afresh by the law."""
    keep_out = s.found.get("keep_out")
    e.station_hold = keep_out[0] if keep_out is not None else None


# -- 8. wall lost ---------------------------------------------------------------------------

@guard
def wall_lost(e, s: Situation) -> str | None:
    """A wall mode (not on dead reckoning) without a credible wall."""
    if s.on_dead_reckoning or s.credible:
        return None
    age, cfg = s.fix_age, e.config
    if not age > cfg.lost_wall_timeout_s:
        status = getattr(s.est, 'status', 'invalid')
        dev = "gyro" if status.startswith("gyro stale") else (
            "dvl" if status.startswith("DVL stale") else None)
        # (a device stale for its samples refused: the refusal named at once)
        return f"estimate invalid: {status}" + (e._stale_because(dev) if dev else "")
    fix = e.last_fix
    if fix is not None and contradicts(e, fix):   # the sonar sees a wall: the estimate is wrong
        return (f"no accepted fix for {age:.1f} s: the estimate disagrees with the sonar (the "
                f"last fix, {fix.inliers} inliers at {fix.x:.2f} m, rejected: {fix.reason})"
                + e.detector_change_note(age))
    return f"no accepted fix for {age:.1f} s" + e.detector_change_note(age)


@quiet("wall_lost")
def wall_lost_calm(e, s: Situation, calm: Calm) -> float | None:
    """On dead reckoning (the key: the mode, its sub-state): none; else while the wall stays
    credible."""
    if s.on_dead_reckoning:
        return math.inf
    return calm.watch_credible(True) if s.credible else None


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


@quiet("within_standoff")
def within_standoff_calm(e, s: Situation, calm: Calm) -> float | None:
    """Not in TOO NEAR (where it keeps giving its reason): while ``x - 2 sigma_x`` (as the
    guard takes it, :meth:`ModeLadder._near_wall`) is not below the standoff (not a number:
    the guard gives None too); on dead reckoning, none."""
    if s.on_dead_reckoning:
        return math.inf
    if e.mode_state.mode == TOO_NEAR:
        return None
    return calm.watch_near(e.config.min_standoff_m)


@still("within_standoff")
def within_standoff_still(e, s: Situation, calm: Calm) -> float | None:
    """In TOO NEAR (not on dead reckoning: the key) it gives the mode's own reason, which
    changes nothing: while ``x - 2 sigma_x`` is a number below the standoff +
    ``TOO_NEAR_HYSTERESIS_M`` (then the guard takes it, not x)."""
    if s.on_dead_reckoning or e.mode_state.mode != TOO_NEAR:
        return None
    return calm.watch_below(e.config.min_standoff_m + TOO_NEAR_HYSTERESIS_M)


@guard
def backed_off(e, s: Situation) -> str | None:
    """TOO NEAR (not on dead reckoning) beyond the standoff + ``TOO_NEAR_HYSTERESIS_M``."""
    if s.on_dead_reckoning:
        return None
    x, near = e._near_wall(s.est)
    if math.isfinite(near) and near < e.config.min_standoff_m + TOO_NEAR_HYSTERESIS_M:
        return None
    return f"backed off to {x:.2f} m"


@quiet("backed_off")
def backed_off_calm(e, s: Situation, calm: Calm) -> float | None:
    """On dead reckoning (the key: TOO NEAR entered from LOST WALL): none. (Off it, the walk
    judges it only when the standoff rule gave None, and then it gives its reason.)"""
    return math.inf if s.on_dead_reckoning else None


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


@quiet("something_ahead")
def something_ahead_calm(e, s: Situation, calm: Calm) -> float | None:
    """Nothing ahead (the key: the fix path's findings): none."""
    if e._corner is None and e._candidate is None and e._end_ahead is None:
        return math.inf
    return None


@guard
def corner_to_hold(e, s: Situation) -> str | None:
    """An inner corner within max(x_d, look-ahead) (``Perception._cross_held_m``: within the
    sonar's reach) with ``corner_action`` "hold"."""
    cfg, ln = e.config, e._corner
    if ln is not None and cfg.corner_action == "hold" and ln.x <= e._cross_held_m():
        return f"inner corner {ln.x:.2f} m ahead: holding (corner_action hold)"
    return None


@quiet("corner_to_hold")
def corner_to_hold_calm(e, s: Situation, calm: Calm) -> float | None:
    """No corner to hold (the key: the corner found, the setpoint, the configuration)."""
    return math.inf if corner_to_hold(e, s) is None else None


@guard
def wall_across_the_way(e, s: Situation) -> str | None:
    """A wall across the way within the look-ahead (not yet a corner to turn)."""
    cand = e._candidate
    if cand is not None and cand.x <= e.config.wall_end_lookahead_m:
        return f"wall across the way {cand.x:.2f} m ahead: holding"
    return None


@quiet("wall_across_the_way")
def wall_across_the_way_calm(e, s: Situation, calm: Calm) -> float | None:
    """None across the way near (the key: the line found, the configuration)."""
    return math.inf if wall_across_the_way(e, s) is None else None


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


def _end_not_near_calm(e, s: Situation, calm: Calm) -> float | None:
    """No end within the look-ahead (the key: the end found, the configuration): neither
    wall-end guard can give a reason, however long the fixes see it (their times are not in
    the key: an end near walks)."""
    end = e._end_ahead
    return math.inf if end is None or not end <= e.config.wall_end_lookahead_m else None


quiet("wall_end_to_reverse")(_end_not_near_calm)
quiet("wall_end_ahead")(_end_not_near_calm)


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


@quiet("wall_end_clear")
def wall_end_clear_calm(e, s: Situation, calm: Calm) -> float | None:
    """No reason while the last fix began no run of clear fixes (``_clear_since`` None, in
    the key: ``_clear_for`` is NaN, whatever the fixes' times); its other inputs are the
    key's (the corner, the wall across the way, the configuration) or drop the calm (the
    setpoint's ydot_d). During a run of clear fixes: walked (its length grows with each
    fix's time, which the key does not hold)."""
    if e._clear_since is None and wall_end_clear(e, s) is None:
        return math.inf
    return None
