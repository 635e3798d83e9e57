"""The mode machine's state and vocabulary: the sub-state records (:class:`ModeState`, one
per engine, ``Engine.mode_state``), the tick's :class:`Situation` the guards judge, and the
two registries the rows of :data:`core.modes.TRANSITIONS` name: :data:`GUARDS` (a row's
guard, a stage's ``holds``) and :data:`ACTIONS` (a row's ``enter`` / ``then``, a stage's
``look``, a mode's ``on_exit``).

Every piece of state the mode machine judges or keeps is in ``Engine.mode_state``; the
sub-states are frozen records replaced whole when they change (``dataclasses.replace``), so
that a snapshot of one is a value.

A guard is ``fn(engine, situation) -> str | None``: the reason the operator reads when the
row is taken, None when it is not. An action is ``fn(engine, situation) -> None`` (the
situation is None for an action run outside the tick's ladder: a mode's ``on_exit`` on a
command). Both are registered by name with :func:`guard` / :func:`action` in the module of
their concern (core.engine.ladder, lost, evasion, ident, watchdog).
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable

from numba import njit

from core.control import nearest_wall
from core.modes import DISARMED

if TYPE_CHECKING:  # pragma: no cover
    from core.fusion import Estimate
    from core.manoeuvre import IdentPlan


@dataclass(frozen=True, slots=True)
class FailsafeState:
    """FAILSAFE's sub-state.

    Attributes
    ----------
    latched : bool
        FAILSAFE is latched: left only by ``arm`` (which re-checks its cause) or ``disarm``.
    action : {"zero", "hold", "surface"}
        The failsafe action in force (telemetry ``situation.failsafe_action``): the
        configured ``failsafe_action`` once the lost-wall FAILSAFE took it, "zero" after a
        navigation or link problem turned it to zero thrust (and after arming).
    keep_clear : {None, "guard", "hold", "sonar", "sonar lost"}
        How the FAILSAFE keeps clear of the wall: None (zero thrust: ``stop``, a link call
        raising, the surge's), the lost-wall one's "guard" (action zero: zero thrust until
        the dead-reckoned wall comes within the hold-off distance) or "hold" (holding off it
        on dead reckoning; "surface" rising meanwhile), the navigation one's "sonar"
        (holding off the wall of the sonar's fixes) or "sonar lost" (zero thrust until the
        sonar has a fresh fix: core.engine.watchdog).
    link_fault : bool
        Keeping clear on the sonar ("sonar") through a link fault (core.engine.ladder
        ``link_fault_keeps_clear``): the autopilot's heartbeat lost, its other messages fresh
        (the link's ``takes_commands``, core.link), the thrust sent though the link does not
        report armed; latched once the link faults outlast ``LINK_FAULT_RESUME_S``.
    """

    latched: bool = False
    action: str = "zero"
    keep_clear: str | None = None
    link_fault: bool = False


@dataclass(frozen=True, slots=True)
class LostState:
    """The lost-wall clock (LOST WALL and TOO NEAR on dead reckoning).

    Attributes
    ----------
    since : float or None
        When the wall was lost (LOST WALL began), s; None while it is not. It runs on
        through a TOO NEAR on dead reckoning and is held in FAILSAFE
        (:attr:`core.modes.ModeProps.lost_clock`).
    level : {"", "warning", "alarm"}
        Its alert level (telemetry ``situation.lost_level``): "warning" from the start,
        "alarm" after ``lost_hold_s``.
    too_near_on_dr : bool
        TOO NEAR was entered from LOST WALL: judged on dead reckoning, no fresh fix
        (cleared on leaving TOO NEAR).
    """

    since: float | None = None
    level: str = ""
    too_near_on_dr: bool = False


@dataclass(frozen=True, slots=True)
class EvasionState:
    """The surge-fault evasion under way (TOO NEAR, core.engine.evasion).

    Attributes
    ----------
    since : float
        When it began, s.
    psi_e : float
        The heading it yaws to, rad (:func:`core.control.evasion_heading`).
    force_N : float
        The surge force found at detection (thrust and sea), N.
    holding : bool
        Clear of the wall, not disarmed because the sea pushes the vehicle onto it
        (core.engine.evasion ``evasion_holds_clear``): the evasion holds off the wall with
        sway in proportion to the distance instead of full sway.
    near_alarm : bool
        Holding, the operator alarmed that the wall nears (``evasion_hold_nearing``).
    along_m : float
        Holding, how far along the wall the vehicle has gone since the hold began, m
        (dead-reckoned on the estimate's ydot): the stuck surge's run is turned back beyond
        ``core.engine.evasion.EVADE_RUN_M`` (``Evasion._run_bounded``).
    turn_to : float or None
        Stuck ahead and turning back, the heading the turn ends on, rad; meanwhile ``psi_e``
        faces away from the wall (the stuck thrust never turns through the wall).
    att_yaw : tuple
        Without the gyro (``Evasion._heading_without_gyro``), the autopilot's ATTITUDE yaws
        of the last ``core.engine.evasion.ATT_HISTORY_S``, ``((t, yaw), ...)`` (s, rad);
        () otherwise.
    att_off : float
        ... and the wall's normal in the attitude's yaw, rad (the estimate's psi is the
        attitude's yaw less it), NaN until the gyro is lost.
    att_fix_t : float
        ... and the capture time of the last fix that corrected ``att_off``, s.
    run_mps : float
        Holding, the run's along-wall speed while the DVL was fresh, m/s (low-passed |ydot|):
        without the DVL the run is dead-reckoned at it (``Evasion._run_bounded``); NaN
        before.
    """

    since: float
    psi_e: float
    force_N: float
    holding: bool = False
    near_alarm: bool = False
    along_m: float = 0.0
    turn_to: float | None = None
    att_yaw: tuple = ()
    att_off: float = math.nan
    att_fix_t: float = -math.inf
    run_mps: float = math.nan


@dataclass(frozen=True, slots=True)
class IdentRun:
    """The identification manoeuvre under way (IDENT): its plan and start time, s."""

    plan: "IdentPlan"
    t0: float


@dataclass(frozen=True, slots=True)
class IdentEnd:
    """How the last identification manoeuvre ended (telemetry ``ident`` after it): the
    reason, the time flown and the plan's duration, s."""

    reason: str
    elapsed_s: float
    total_s: float


@dataclass(slots=True)
class ModeState:
    """Everything the mode machine keeps (``Engine.mode_state``); changed only by the
    engine's ``set_mode``, its row actions and its command handlers.

    Attributes
    ----------
    mode : Mode
        The mode (``Engine.mode``).
    reason : str
        Why it last changed (``Engine.mode_reason``).
    operator_armed : bool
        Armed by the operator's ``arm`` command: what arms the core; the link's armed flag is
        only its precondition (core.modes, DISARMED).
    fix_since_arm : bool
        An accepted fix was applied since arming (SEARCHING -> SERVOING needs one).
    foreign_alert_t : float
        When the "armed elsewhere" warning was last raised, s.
    failsafe : FailsafeState
    lost : LostState
    evasion : EvasionState or None
        The surge-fault evasion under way, or None.
    ident : IdentRun or None
        The identification manoeuvre under way (set on entering IDENT, cleared on leaving).
    ident_end : IdentEnd or None
        How the last one ended (None since arming, or while one is under way).
    """

    mode: str = DISARMED
    reason: str = "start"
    operator_armed: bool = False
    fix_since_arm: bool = False
    foreign_alert_t: float = -math.inf
    failsafe: FailsafeState = field(default_factory=FailsafeState)
    lost: LostState = field(default_factory=LostState)
    evasion: EvasionState | None = None
    ident: IdentRun | None = None
    ident_end: IdentEnd | None = None


class Situation:
    """What this tick's guards judge: the time, the estimate, the link's health check, what
    several guards read (read once, when the tick's ladder starts: the core armed, the fix's
    age, a credible wall; on dead reckoning, judged again after each row taken, which may
    change the mode) and, computed once when the ladder first needs them (the watchdog's
    alerts and the surge monitor's update have effects: they happen where the ladder reaches
    them), the navigation watchdog's verdict and the surge monitor's.

    Attributes
    ----------
    t : float
        The tick's time, s.
    est : Estimate
        The tick's propagated estimate.
    link_problem : str or None
        The link health check's problem (judged every ``HEALTH_CHECK_S``; None between).
    armed : bool
        The core armed (``Engine.armed``: by its operator, the link reporting armed).
    fix_age : float
        Time since the last applied fix's capture, s (the estimate's ``fix_age_s``: the
        estimate is the fusion's at ``t``).
    credible : bool
        A credible wall: the estimate valid and a fix within ``lost_wall_timeout_s``.
    on_dead_reckoning : bool
        ``Engine._on_dead_reckoning`` (LOST WALL, or TOO NEAR entered from it), for the mode
        the ladder is in (:meth:`mode_changed` after a row is taken).
    surge_event : str or None
        The surge monitor's verdict ("fault", "recovered", None), set by the evasion stage's
        look.
    found : dict
        What a guard found for its row's enter action (the evasion's heading, ...).
    looked : dict or None
        The news of the tick looks (:data:`TICK_LOOKS`) already run this tick, by name (a
        calm tick's, :class:`Calm`): their actions take it instead of running again.
    """

    __slots__ = ("engine", "t", "est", "link_problem", "surge_event", "found", "_nav", "armed",
                 "fix_age", "credible", "on_dead_reckoning", "looked")

    def __init__(self, engine: Any, t: float, est: "Estimate",
                 link_problem: str | None = None) -> None:
        self.engine, self.t, self.est, self.link_problem = engine, t, est, link_problem
        self.surge_event: str | None = None
        self.found: dict = {}
        self._nav: tuple[str | None] | None = None
        self.looked: dict | None = None
        self.armed: bool = engine.armed
        # (the fusion's fix_age(t): the tick's estimate is propagated to this t)
        self.fix_age: float = est.fix_age_s
        self.credible: bool = credible(est, engine.config.lost_wall_timeout_s)
        self.on_dead_reckoning: bool = engine._on_dead_reckoning

    def mode_changed(self) -> None:
        """A row was taken: what depends on the mode judged again."""
        self.on_dead_reckoning = self.engine._on_dead_reckoning

    @property
    def problem(self) -> str | None:
        """A navigation problem (stale DVL, gyro or depth: the navigation watchdog's, judged
        once), else the link's (the watchdog's FAILSAFE reason)."""
        if self._nav is None:
            self._nav = (self.engine._nav_problem(self.t),)
        return self._nav[0] or self.link_problem


@njit("boolean(boolean, float64, float64)", cache=True)
def credible_of(valid: bool, fix_age_s: float, lost_wall_timeout_s: float) -> bool:
    """A credible wall: an estimate ``valid`` whose fix is no older than
    ``lost_wall_timeout_s`` (``fix_age_s``, s). Compiled for the engine's quiet tick
    (core.engine.stretch); :func:`credible` calls its Python. Its signature given, so that it
    is loaded when this module is (the ladder's Python calm, ``calm_watches_hold.py_func``,
    calls it compiled: a real-time loop must not load it mid-trial, tests/test_realtime_warm)."""
    return valid and fix_age_s <= lost_wall_timeout_s


_credible_of = credible_of.py_func


@njit(cache=True)
def calm_watches_hold(t: float, until: float, credible_watch: float, valid: bool,
                      fix_age_s: float, lost_wall_timeout_s: float, near_min: float,
                      near_max: float, x: float, var_x: float, nav_on: bool, oldest: float,
                      nav_from: float, nav_limit: float) -> bool:
    """A calm tick's deadline and watches (:class:`Calm`) hold at ``t`` (s): ``t`` before
    ``until``; a credible wall (:func:`credible_of` of the estimate's ``valid`` and
    ``fix_age_s``) as watched (``credible_watch`` 1.0 / 0.0; -1.0: not watched); the standoff
    rules' ``x - 2 sigma_x`` (:func:`core.control.nearest_wall` of ``x``, ``var_x``, m)
    within ``[near_min, near_max]`` (``near_min`` -inf: not watched; NaN never within);
    the navigation devices (``nav_on``) all younger than ``nav_limit``, their ``oldest``
    sample time counted from ``nav_from`` at the earliest (s). The one rule of the ladder's
    calm tick (``ModeLadder._ladder``, as Python: ``.py_func``) and the engine's compiled
    quiet tick (core.engine.stretch); the key and the devices' count are the caller's."""
    if not t < until:
        return False
    if credible_watch >= 0.0 and credible_of(valid, fix_age_s, lost_wall_timeout_s) != (
            credible_watch != 0.0):
        return False
    if near_min != -math.inf:
        near = nearest_wall(x, var_x)
        if not (near_min <= near <= near_max):
            return False
    if nav_on and not t < max(oldest, nav_from) + nav_limit:
        return False
    return True


def credible(est: "Estimate", lost_wall_timeout_s: float) -> bool:
    """A credible wall (:func:`credible_of`) of the estimate ``est``: :attr:`Situation.credible`,
    and what a calm tick watches of it (:class:`Calm`)."""
    return _credible_of(bool(est.valid), est.fix_age_s, lost_wall_timeout_s)


#: how far before a deadline a calm tick walks again, s (a guard's ``t - since > limit`` and
#: the calm's ``t < since + limit - CALM_MARGIN_S`` differ by rounding, ~1e-11 s at a day)
CALM_MARGIN_S = 1e-6


class Calm:
    """What a quiet tick checks instead of the ladder's walk (``Engine._calm``), built after a
    walk in which no row was taken, or that ended with no effect (a stage's ``holds`` giving
    a reason: FAILSAFE latched, not armed; a settling row giving the mode's own reason: TOO
    NEAR's standoff rule), by ``ModeLadder._calm_after``, from the :data:`QUIET` rules of
    every guard and look that walk judged and the :data:`STILL` rule of the one it ended on:
    while the inputs that change only on events are the same (:attr:`key`: the mode, its
    reason, the operator's arm and the link's, the sub-states, the fix path's findings, the
    configuration), ``t`` is before :attr:`until` (the earliest deadline of a timed guard: a
    device's age, the lost-wall clock) and the continuous values watched are on the quiet
    side (the standoff rules' ``x - 2 sigma_x`` within [:attr:`near_min`,
    :attr:`near_max`], a credible wall as :attr:`credible`, the navigation devices' last
    samples no older than when it was built), every guard the walk judges gives None again
    (the one it ended on its reason), and every look does nothing but the tick looks
    (:attr:`looks`: the surge monitor's, which runs every tick). When in doubt (a guard or
    look without a rule, a rule that cannot say) there is no calm and the tick walks.

    Attributes
    ----------
    key : tuple
        The event inputs (``core.engine.ladder.CALM_KEY``), compared in a calm tick.
    until : float
        A calm tick's ``t`` is below it, s.
    near_min, near_max : float
        :func:`core.control.nearest_wall` of the tick's estimate (``x - 2 sigma_x``) is
        within ``[near_min, near_max]``, m (``near_min`` -inf: not watched; a watch from
        above, :meth:`watch_below`, also keeps it finite).
    credible : bool or None
        :func:`credible` of the tick's estimate is it (None: not watched).
    nav_n : int
        The navigation devices' sample times (``Engine._nav_t``) watched: as many of them as
        now (-1: not watched) ...
    nav_from, nav_limit : float
        ... and ``t`` below the oldest of them (no earlier than ``nav_from``: the arming
        time, -inf) + ``nav_limit`` (``nav_stale_timeout_s`` - :data:`CALM_MARGIN_S`), s:
        every device younger than the timeout (a device not heard yet counts from arming:
        :attr:`until`).
    looks : tuple of (str, callable)
        The tick looks run in a calm tick, in the walk's order (:data:`TICK_LOOKS`).
    broken : bool
        Two rules asked for opposite watches (no calm).
    """

    __slots__ = ("key", "until", "near_min", "near_max", "credible", "nav_n", "nav_from",
                 "nav_limit", "looks", "broken")

    def __init__(self, key: tuple) -> None:
        self.key, self.until, self.near_min, self.near_max = key, math.inf, -math.inf, math.inf
        self.credible: bool | None = None
        self.nav_n, self.nav_from, self.nav_limit = -1, -math.inf, -math.inf
        self.looks: tuple = ()
        self.broken = False

    def watch_near(self, near_min: float) -> float:
        """Watch ``x - 2 sigma_x`` not below ``near_min`` (m); returns inf (a rule's until)."""
        self.near_min = max(self.near_min, near_min)
        return math.inf

    def watch_below(self, limit: float) -> float:
        """Watch ``x - 2 sigma_x`` finite and below ``limit`` (m); returns inf (a rule's
        until)."""
        self.near_max = min(self.near_max, math.nextafter(limit, -math.inf))
        self.near_min = max(self.near_min, -sys.float_info.max)
        return math.inf

    def watch_credible(self, value: bool) -> float:
        """Watch a credible wall staying ``value``; returns inf (a rule's until)."""
        if self.credible is not None and self.credible is not value:
            self.broken = True
        self.credible = value
        return math.inf

    def watch_nav(self, nav_t: dict, armed_t: float | None, limit_s: float) -> None:
        """Watch the navigation devices (``Engine._nav_t``, as many as now) all younger than
        ``limit_s``, their ages counted from ``armed_t`` at the earliest."""
        self.nav_n = len(nav_t)
        self.nav_from = -math.inf if armed_t is None else armed_t
        self.nav_limit = limit_s - CALM_MARGIN_S


Guard = Callable[[Any, Situation], "str | None"]
Action = Callable[[Any, "Situation | None"], None]
#: every guard by name: a row's ``guard``, a stage's ``holds``
GUARDS: dict[str, Guard] = {}
#: every action by name: a row's ``enter`` and ``then``, a stage's ``look``, a mode's ``on_exit``
ACTIONS: dict[str, Action] = {}


def guard(fn: Guard) -> Guard:
    """Register ``fn`` as the guard of its name (:data:`GUARDS`)."""
    GUARDS[fn.__name__] = fn
    return fn


def action(fn: Action) -> Action:
    """Register ``fn`` as the action of its name (:data:`ACTIONS`)."""
    ACTIONS[fn.__name__] = fn
    return fn


Rule = Callable[[Any, Situation, Calm], "float | None"]
#: the calm's rules (:class:`Calm`), by the name of the guard or look each is for: judged
#: after a walk in which no row was taken, on that tick's Situation, ``rule(engine, s, calm)``
#: gives the time before which the guard gives None (the look does nothing) while the calm's
#: key and watches hold (it adds its watches to ``calm``), inf for no deadline; None when it
#: cannot say (the guard gave a reason: a needs, whose rows are then judged; or the inputs
#: are not ones a calm watches): then the tick walks. A rule only reads (no effects).
QUIET: dict[str, Rule] = {}
#: the calm's rules of the guards that end a walk giving a reason with no effect (a stage's
#: ``holds``, whose reason ends the ladder; a row that ``settles`` whose mode and reason are
#: the engine's own, as TOO NEAR's standoff rule keeps giving, so that taking it changes
#: nothing), by name: judged as :data:`QUIET`'s, on the Situation of the walk that ended
#: there, ``rule(engine, s, calm)`` gives the time before which the guard keeps giving that
#: reason, while the calm's key and watches hold (inf for no deadline), None when it cannot
#: say: the walk ends at the same place with no effect (``ModeLadder._calm_after``). The
#: needs of that stage (and of that row's block), which the walk found giving a reason,
#: need one too (one giving None would take the walk past that place)
STILL: dict[str, Rule] = {}
#: the looks a calm tick still runs (their own state moves every tick: the surge monitor's
#: window), by name: the engine's method ``method(t, est)`` that gives the look's news, None
#: when there is none (the calm holds); the look's action takes a calm tick's news from
#: ``Situation.looked``
TICK_LOOKS: dict[str, str] = {}


def quiet(name: str) -> Callable[[Rule], Rule]:
    """Register the decorated function as the calm's rule of the guard or look ``name``
    (:data:`QUIET`)."""
    def register(fn: Rule) -> Rule:
        QUIET[name] = fn
        return fn
    return register


def still(name: str) -> Callable[[Rule], Rule]:
    """Register the decorated function as the calm's rule of the guard ``name`` while it
    keeps giving the reason that ended the walk (:data:`STILL`)."""
    def register(fn: Rule) -> Rule:
        STILL[name] = fn
        return fn
    return register
