"""The engine's modes: the :class:`Mode` enumeration, each mode's properties in one table
(:data:`MODE_PROPS`), and the ordered table of its transitions (:data:`TRANSITIONS`) from
which the docs' mode tables are rendered (``python -m core.modes``).

A mode's value is the string the engine has always recorded and sent ("LOST WALL", ...), so
recordings and telemetry read as before; ``Mode`` is a :class:`enum.StrEnum`, equal to that
string. It is the engine's (:mod:`core.engine`) but lives beside the package, importing
nothing: the MAVLink driver, the console and the exporter take their mode codes, styles and
levels from it without loading the engine (its detector loads OpenCV, which sets
``LD_LIBRARY_PATH``: importing the driver changes no environment, tests/test_mavlink.py).

Modes (``Engine.mode``, with ``mode_reason`` naming why it last changed)
----------------------------------------------------------------------
DISARMED   not armed by the operator, or the link disarmed. Zero thrust, always. The
           autopilot's armed flag is a precondition, never a trigger: only the ``arm``
           command arms the core (*operator armed*); ``disarm``, ``stop``, a link error and the
           autopilot reporting disarmed (its failsafe, a ground station) clear it, and a later
           heartbeat saying armed does not resume (the operator arms again). A link fault, the
           vehicle armed still (its heartbeat lost: no news is no disarm; its flight mode
           switched from the link file's), keeps the operator's arm here at zero thrust with
           the fault named (a warning as it begins, an alarm if a fix during it puts the wall
           inside the standoff + 0.2 m), and the flight resumes when the link reports armed
           again: no new start (the fix since arming and the integrators kept), through the
           ladder's guards (SERVOING, TOO NEAR inside the standoff; SEARCHING without a fresh
           fix, kept off a dead-reckoned wall). Once the link faults add up to over
           ``LINK_FAULT_RESUME_S`` (15 s) within ``LINK_FAULT_WINDOW_S`` (60 s) -- one long
           fault, or a heartbeat that flaps -- the arm ends. While the link gives evidence
           that the vehicle still takes the core's commands (its ``takes_commands``: the
           heartbeat lost, the autopilot's attitude arriving) and the sonar has a fresh fix,
           the fault is instead FAILSAFE keeping clear of the wall on the sonar (an armed
           mode: DISARMED stays zero thrust), latched beyond the 15 s. A vehicle armed
           from elsewhere (a pilot in QGroundControl, a spoofed heartbeat) leaves the core here
           with zero thrust and the reason :data:`FOREIGN_ARM_REASON` (and a warning); the
           core's own arm outliving the operator's, ``CORE_ARM_REASON``.
SEARCHING  armed, no credible wall yet (no accepted fix since arming): *station keeping* --
           depth held by the heave row of eq. 8, the point where it began held on the DVL
           (core.station: eq. 7 on the dead-reckoned drift beyond 0.1 m, with integral
           action, so a current does not carry it away), yaw rate held at zero (or
           ``search_yaw_rate_deg_s`` if set).
SERVOING   armed with a credible wall: eqs. 7 and 8 on the fused estimate. In every mode the
           sonar outranks an estimate it contradicts (``ModeLadder._sonar_outranks``): a
           strong fix (2 x ``min_inliers``) the gate rejects only for disagreeing with the
           estimate (its innovation or jump) is taken, the estimate restarted on it, with a
           warning, when it puts the wall nearer than the hold-off distance and nearer than
           the estimate by more than ``max_jump_x_m`` (a wrong near fix only moves the
           vehicle away), or by less when the fix before it agrees (strong, contradicting,
           within ``max_jump_x_m``: one ghost is not taken), or when the estimate
           rests on one unconfirmed fix (the first since arming, none agreeing with it yet).
WALL END   the visible wall ends within ``wall_end_lookahead_m`` (1.5 m) in the direction of
           travel (the fixes see past that end for ``wall_end_seen_s``, 0.9 s: 3 fixes in a
           row at 2 Hz, whatever a fix is: a frame, a Ping360 sweep), or a wall across the
           way is within it and is not turned: eqs. 7-8 holding x_d, psi_d, z_d and the end
           0.2 m inside the look-ahead, the along-wall speed ``k_x e`` plus the integral of e
           over the fixes (``k_x / (4 tau_v)``, tau_v the speed loop's lag; within 0.5 m/s:
           a current along the wall is held, the speed loop's integrator beyond its band; e
           carried on the DVL's travel when a fix sees no end) (``wall_end_action`` "hold");
           "reverse" changes the sign of the
           operator's ``ydot_d`` and goes on; "turn" turns a corner there if there is one.
           Left (SERVOING) when the fixes for ``wall_end_clear_s`` (0.9 s: 3 in a row at 2 Hz)
           see neither the end within the look-ahead + 0.5 m nor a wall across the way
           within ``max(x_d, look-ahead)`` + 0.5 m, or at once when no along-wall motion is
           wanted (``ydot_d`` 0).
CORNER     an inner corner ahead (a second line at 60-120 deg on the side of travel),
           confirmed over fixes (``corner_seen_s``, ``corner_min_inliers``), whose
           wall is within ``max(x_d, wall_end_lookahead_m)``: the estimate is re-referenced
           to the new wall and eqs. 7-8 turn the vehicle onto it (``corner_action`` "turn";
           "hold" holds as WALL END instead). Back to SERVOING when |psi - psi_d| < 5 deg.
TOO NEAR   the wall may be nearer than ``min_standoff_m`` (1.0 m): the standoff rule judges
           ``x - 2 sigma_x`` (:func:`core.control.nearest_wall`; ``sigma_x`` the estimate's,
           which grows with the time since the last fix, :mod:`core.fusion`; 2 cm at a fix):
           eqs. 7-8 with ``ydot_d`` = 0 back the vehicle off to x_d (an x_d below the standoff
           is refused); back to SERVOING once ``x - 2 sigma_x`` is beyond the standoff + 0.2 m.
           With no fresh fix (entered from LOST WALL: "TOO NEAR on dead reckoning", the
           reason says so) it backs off on dead reckoning to LOST WALL's hold-off distance
           and goes back to LOST WALL beyond the standoff + 0.2 m; the lost-wall clock runs
           on through it (alarm, FAILSAFE), and the next accepted fix gives SERVOING.
           Also, at any distance, when the surge does not respond (core.actuator_monitor:
           for 1 s the 2 s mean of X is astern, the vehicle is pushed ahead 20 N or more
           beyond what the nominal model allows and keeps closing on the wall; an "alarm"
           with the figures): eqs. 7-8 cannot back off, so the *evasion* uses what still
           works -- yaw to ``core.control.evasion_heading`` (45-80 deg, where full sway
           outruns the surge force found) and full sway off the wall, surge astern, depth
           held (``core.control.evasion_control``). It ends when the surge responds again
           (SERVOING, the ladder takes over), or once clear of the wall (estimated x >=
           max(x_d, standoff + 0.2 m) and opening): FAILSAFE, disarmed. Never disarmed
           nearer: a vehicle left to drift there keeps its momentum into the wall; nor
           without the evidence that nothing pushes it onto the wall (the distance
           integrator on, learnt for 3 of its time constants since it started over, and
           holding less than a 0.01 m/s current's force off it): then it holds off the wall
           with sway and yaw (the sway fading out over 0.5 m beyond the clear distance), an
           alarm if the wall nears all the same, until the surge responds again.
LOST WALL  armed, no accepted fix for ``lost_wall_timeout_s`` (the reason names a last fix the
           gate rejected for disagreeing with the estimate): the last known wall held on
           dead reckoning -- eqs. 7-8 (the wall modes' own law, its integrators running, so
           that a steady current is cancelled as in SERVOING: the distance integrator holds
           its force when the wall is lost) on the dead-reckoned x, psi and the depth, holding
           the hold-off distance ``max(x_d, min_standoff_m + 0.5 m + 2 sigma_x)``
           (:func:`core.control.hold_off_distance`: it backs off as the uncertainty grows),
           psi_d and z_d, no along-wall motion. The standoff rule applies on the dead
           reckoning (TOO NEAR above). Without dead reckoning (DVL or gyro lost, the
           navigation failsafe follows within ``nav_stale_timeout_s``) station keeping as in
           SEARCHING. Back to SERVOING on the next accepted fix. After ``lost_hold_s`` (10 s)
           an alarm; after ``lost_failsafe_s`` (30 s) FAILSAFE with ``failsafe_action``.
IDENT      the identification manoeuvre (:mod:`core.manoeuvre`, for ``sonarservo identify``):
           ``{"op": "ident"}`` (``EngineConfig.ident``, the command's ``"plan"`` overrides on
           top) starts it from SEARCHING, SERVOING, WALL END or LOST WALL, armed; the thrust
           is the plan's open-loop script at the time since the start (with its
           ``hold_depth``, the default, the heave row holds z_d outside the heave block;
           fixes are still fused but change no mode). Back to SEARCHING (station keeping)
           when the plan is complete, on ``ident_stop``, or when an accepted fix or the
           estimate (valid: x; dead-reckoned past its fix's age, as in LOST WALL: x - 2
           sigma_x) puts the wall nearer
           than ``min_standoff_m`` + ``IDENT_CLEARANCE_M`` (0.5 m). Refused in DISARMED,
           FAILSAFE, TOO NEAR and CORNER, and when a wall seen since arming is placed by
           neither a recent fix nor the estimate (no dead reckoning); a stale navigation, a
           link down, ``stop`` and ``disarm`` act as in every mode. Progress: telemetry
           ``ident``.
FAILSAFE   navigation stale (DVL, gyro or depth older than ``nav_stale_timeout_s``) or a link
           disconnected for ``link_down_timeout_s``: *kept clear of the wall on the sonar*
           while it has a fix accepted within ``lost_wall_timeout_s`` (and, at the start,
           its link is connected): eqs. 7-8 on the fused estimate (x and psi
           the fixes', the gyro between them, the DVL's velocity while live) holding the
           hold-off distance ``max(x_d, min_standoff_m + 0.5 m + 2 sigma_x)``, psi_d, no
           along-wall motion, the depth z_d while the depth sensor is live (else its error
           dropped: the heave integrator's force held) -- a current would set a vehicle with
           zero thrust onto the wall it still sees. Zero thrust only when the sonar is gone
           too (an alarm; without dead reckoning the wall's estimate forgotten, as arming
           does), on the sonar again at its next fix. The ``stop`` command: zero thrust.
           The wall lost for ``lost_failsafe_s``: ``failsafe_action``, each keeping clear of
           the last known wall on dead reckoning, in the spirit of ArduSub's FS_* actions:
           "hold" (LOST WALL's hold-off at depth z_d), "surface" (the same with z_d = 0:
           rises while holding off), "zero" (zero thrust while the wall may be farther than
           ``min_standoff_m`` + 0.5 m, i.e. ``x - 2 sigma_x`` beyond it; nearer, an alarm and
           LOST WALL's hold-off from then on: a current that set it there would again). Each
           says so in its reason. A navigation or link problem turns any of them to the
           navigation FAILSAFE's rule: on the sonar while it has a fresh fix, else zero thrust.
           A surge thruster that does not respond, once clear of the wall (TOO NEAR
           above), or at once when it pushes the vehicle astern, away from the wall, against
           a command ahead (beyond the standoff + 0.2 m), either only on the evidence that
           nothing pushes the vehicle onto the wall (as above): the link is disarmed (a
           thruster that ignores its command stops only unpowered; disarmed is zero thrust);
           an alarm each time the fixes put the wall 0.3 m nearer than at the cut.
           Latched: it is left only by ``arm`` (which re-checks the navigation) or ``disarm``.
           ``stop`` also disarms the link.

Arming (``arm``, taken only in DISARMED and FAILSAFE, :data:`ARM_FROM`: in any other mode the
core is already armed and it is refused, nothing changed) resets the fusion, the detector's
fix history, the integrators, the consistency monitor, the surge monitor, the corner logic
and the identification manoeuvre. Every transition is recorded (``mode``) with its reason.
"""
from __future__ import annotations

import textwrap
from dataclasses import dataclass
from enum import StrEnum


class Mode(StrEnum):
    """The engine's mode (``Engine.mode``); the value is the recorded, displayed string."""

    DISARMED = "DISARMED"
    SEARCHING = "SEARCHING"
    SERVOING = "SERVOING"
    WALL_END = "WALL END"
    CORNER = "CORNER"
    TOO_NEAR = "TOO NEAR"
    LOST_WALL = "LOST WALL"
    FAILSAFE = "FAILSAFE"
    IDENT = "IDENT"


@dataclass(frozen=True, slots=True)
class ModeProps:
    """One mode's properties.

    Attributes
    ----------
    wall : bool
        Steering on the wall (eqs. 7-8 on a fresh fix): the wall modes.
    ident_from : bool
        The ``ident`` command may start IDENT from it (armed).
    code : int
        Its MAVLink ``SS_MODE`` NAMED_VALUE_FLOAT code (core.drivers.mavlink; the first five
        keep the codes ground-station widgets knew before the other modes came).
    style : str
        The console's badge style (Rich), console/widgets/panels.py ``MODE_STYLES``.
    act : str or None
        A mode the operator must act on: the style of the reason beside the badge
        (``ACT_MODES``); None for the others.
    level : {"info", "warning", "alarm"}
        The level of the alert its start raises, and of its line in an exported log
        (core.recording.build ``MODE_LEVELS``).
    alert : bool
        Entering it (from another mode) raises an alert at ``level``, ``alert_text``
        formatted with the mode and the reason (a row's own ``level`` takes precedence).
    alert_text : str
        That alert's text, ``str.format`` with ``mode`` and ``reason``.
    exit_alert : str
        Leaving it for a mode that raises none raises one at this level ("" none), with the
        new mode's name and reason.
    on_exit : str
        The action (:data:`core.engine.machine.ACTIONS`) run on leaving it ("" none), after
        the new mode and reason are set.
    lost_clock : {"stop", "run", "hold", "dead reckoning"}
        What entering it does to the lost-wall clock (``mode_state.lost``): "run" starts it
        if it is not running, "dead reckoning" the same when entered on dead reckoning (and
        "stop" otherwise), "hold" leaves it as it is, "stop" stops it.
    """

    wall: bool
    ident_from: bool
    code: int
    style: str
    act: str | None
    level: str
    alert: bool = False
    alert_text: str = "{mode}: {reason}"
    exit_alert: str = ""
    on_exit: str = ""
    lost_clock: str = "stop"


#: every mode's properties, in the order of :class:`Mode`
MODE_PROPS: dict[Mode, ModeProps] = {
    #                             wall   ident  code style                        act                  level
    Mode.DISARMED: ModeProps(False, False, 0, "black on grey70", None, "info"),
    Mode.SEARCHING: ModeProps(False, True, 1, "black on yellow", None, "info"),
    Mode.SERVOING: ModeProps(True, True, 2, "black on green", None, "info"),
    Mode.WALL_END: ModeProps(True, True, 5, "bold black on orange1", "bold orange1", "warning",
                             alert=True),
    Mode.CORNER: ModeProps(True, False, 6, "black on cyan", None, "info", alert=True),
    Mode.TOO_NEAR: ModeProps(True, False, 7, "bold white on dark_orange3", "bold dark_orange3",
                             "warning", alert=True, on_exit="leave_too_near",
                             lost_clock="dead reckoning"),
    Mode.LOST_WALL: ModeProps(False, True, 3, "bold black on dark_orange", "bold dark_orange",
                              "warning", alert=True, alert_text="wall lost: {reason}",
                              lost_clock="run"),
    Mode.FAILSAFE: ModeProps(False, False, 4, "bold white on red", "bold red", "alarm",
                             alert=True, lost_clock="hold"),
    Mode.IDENT: ModeProps(False, False, 8, "black on orchid", None, "info", alert=True,
                          exit_alert="info", on_exit="end_ident"),
}
LOST_CLOCKS = ("stop", "run", "hold", "dead reckoning")
assert all(p.lost_clock in LOST_CLOCKS for p in MODE_PROPS.values())

DISARMED, SEARCHING, SERVOING = Mode.DISARMED, Mode.SEARCHING, Mode.SERVOING
WALL_END, CORNER, TOO_NEAR = Mode.WALL_END, Mode.CORNER, Mode.TOO_NEAR
LOST_WALL, FAILSAFE, IDENT = Mode.LOST_WALL, Mode.FAILSAFE, Mode.IDENT
MODES = tuple(Mode)
#: the modes the ``arm`` command starts afresh from (its row in :data:`TRANSITIONS`); in every
#: other one the core is already armed and ``arm`` is refused, nothing changed
ARM_FROM = (DISARMED, FAILSAFE)
WALL_MODES = tuple(m for m in Mode if MODE_PROPS[m].wall)        # steering on the wall (eqs. 7-8)
IDENT_FROM = tuple(m for m in Mode if MODE_PROPS[m].ident_from)  # the modes IDENT may start from
#: SS_MODE codes by mode string (core.drivers.mavlink)
MODE_CODES = {m.value: MODE_PROPS[m].code for m in Mode}
#: the console's badge style and the reason's style of the modes to act on
MODE_STYLES = {m.value: MODE_PROPS[m].style for m in Mode}
ACT_MODES = {m.value: MODE_PROPS[m].act for m in Mode if MODE_PROPS[m].act is not None}
#: the alert level of each mode's start ("info", "warning", "alarm")
MODE_ALERT_LEVELS = {m.value: MODE_PROPS[m].level for m in Mode}


@dataclass(frozen=True, slots=True)
class Stage:
    """One stage of the ladder.

    Attributes
    ----------
    text : str
        What it judges (the docs' list).
    walked : bool
        Judged by the tick's ladder (``Engine._update_mode``), its rows in order; False: its
        rows are events (a command, a link call raising, the fix path), taken where they
        happen.
    look : str
        An action run when the ladder reaches the stage, before its rows (what it reads of
        the vehicle that has effects: the surge monitor's update, the disarm's bookkeeping).
    holds : str
        A guard judged after its rows: when it gives a reason, the tick's ladder ends there
        (the stages below are not judged).
    holds_in : tuple of Mode, or None
        The modes in which ``holds`` can give a reason (None: any). In the other modes a
        stage with no ``look`` is judged only for its rows, and skipped where none of them
        leaves the mode (:attr:`ModeTable.ladder`); tests/test_mode_table.py checks the
        claim tick by tick through the latching and unlatching events.
    needs : str
        A guard judged after the look that gives None only when every row's guard and the
        ``holds`` would ("" none): the tick's walk then judges none of them (as a row's
        :attr:`Transition.needs`; tests/test_mode_table.py checks the claim tick by tick).
    """

    text: str
    walked: bool = True
    look: str = ""
    holds: str = ""
    holds_in: tuple[str, ...] | None = None
    needs: str = ""


#: the ladder's stages, in the order the engine judges them (``Engine.tick``: commands come
#: between ticks; then ``_update_mode`` walks the rows of the walked stages 1-10; the fix
#: path after the thrust is out). A row taken that ``settles`` ends the tick's ladder, and so
#: does a stage whose ``holds`` guard gives a reason after its rows.
STAGES: dict[str, Stage] = {
    "command": Stage("an operator command, between ticks (core.engine.commands)", walked=False),
    "link": Stage("a link call raising, anywhere in the tick (core.engine.watchdog)",
                  walked=False),
    "disarmed": Stage("1. not armed by the operator, or the link disarmed (a latched FAILSAFE "
                      "stays): ends the ladder", look="note_disarmed", holds="not_armed",
                      needs="not_armed"),
    "latched": Stage("2. a latched FAILSAFE: only its keep-clear action changes "
                     "(core.engine.lost); ends the ladder", holds="failsafe_latched",
                     holds_in=(Mode.FAILSAFE,)),   # (latched is FAILSAFE's own sub-state)
    "watchdog": Stage("3. navigation stale or a link down (core.engine.watchdog)"),
    "evasion": Stage("4. the surge thruster not responding (core.engine.evasion); an evasion "
                     "under way ends the ladder", look="watch_surge", holds="evading",
                     needs="surge_news"),
    "ident": Stage("5. IDENT going on or ending (core.engine.ident); ends the ladder",
                   holds="in_ident", holds_in=(Mode.IDENT,)),
    "acquire": Stage("6. DISARMED or SEARCHING: a credible wall (core.engine.ladder)"),
    "lost": Stage("7. LOST WALL, TOO NEAR on dead reckoning: the wall back, or lost too long "
                  "(core.engine.lost)"),
    "wall lost": Stage("8. the wall modes (not on dead reckoning): no credible wall "
                       "(core.engine.ladder)"),
    "dead reckoning": Stage("9. LOST WALL <-> TOO NEAR on dead reckoning: the standoff rule "
                            "on the dead-reckoned estimate (core.engine.lost)"),
    "wall": Stage("10. the wall modes: SERVOING, WALL END, CORNER, TOO NEAR "
                  "(core.engine.ladder)"),
    "fix": Stage("11. on an accepted fix, after the thrust is out (core.engine.perception)",
                 walked=False),
}


@dataclass(frozen=True, slots=True)
class Transition:
    """One row of the mode rules.

    Attributes
    ----------
    frm : tuple of Mode, or None
        The modes it leaves (None: any mode; its guard says which).
    to : Mode or None
        The mode it enters (None: no mode change: an alert, and its enter action).
    stage : str
        The ladder's stage that judges it (a key of :data:`STAGES`): the order of the table.
    when : str
        The guard, with its default figures and the reason the operator reads.
    does : str
        The enter action (latching, alerts, timers, the law flown).
    sketch : str
        The README diagram's arrow label ("" = not drawn).
    frm_text, to_text : str
        How the docs name ``frm`` / ``to`` when a sub-state matters ("" = the modes' names).
    guard : str
        A walked stage's row: the guard (:data:`core.engine.machine.GUARDS`) that takes it,
        giving the reason; an event's row: the engine method where it happens.
    enter : str
        The action (:data:`core.engine.machine.ACTIONS`) run when it is taken, before the
        mode changes (the sub-state the new mode starts with; its own alerts come first).
    then : str
        The action run just after the mode changed ("" none).
    settles : bool
        Taken, it ends the tick's ladder.
    level : str
        Its own alert's level ("" = the mode's, :attr:`ModeProps.alert`); raised even when
        the mode stays (the reason changes), or with no mode (``to`` None).
    alert_text : str
        That alert's text, ``str.format`` with ``mode`` (the new one) and ``reason``.
    needs : str
        A guard that gives None only when ``guard`` would ("" none): what the row's guard
        needs to give a reason at all (the surge monitor's fault, something seen ahead). The
        tick's walk judges it first, once for rows in a row that share it, and skips their
        guards when it gives None (``Engine._walk``); tests/test_mode_table.py checks the
        claim tick by tick.
    """

    frm: tuple[Mode, ...] | None
    to: Mode | None
    stage: str
    when: str
    does: str = ""
    sketch: str = ""
    frm_text: str = ""
    to_text: str = ""
    guard: str = ""
    enter: str = ""
    then: str = ""
    settles: bool = False
    level: str = ""
    alert_text: str = "{mode}: {reason}"
    needs: str = ""

    def leaves(self, mode: str) -> bool:
        """The row is judged in ``mode``."""
        return self.frm is None or mode in self.frm

    @property
    def source(self) -> str:
        return self.frm_text or (", ".join(self.frm) if self.frm is not None else "any mode")

    @property
    def target(self) -> str:
        return self.to_text or (self.to or "")


M = Mode
ALL = None
WALL = WALL_MODES
DR = (M.LOST_WALL, M.TOO_NEAR)
#: every mode change the engine makes, in the ladder's order (:data:`STAGES`): the engine
#: walks the walked stages' rows in this order (``Engine._update_mode``); its docs (README,
#: docs/ARCHITECTURE.md) are rendered from it (tests/test_mode_table.py)
TRANSITIONS: tuple[Transition, ...] = (
    Transition(ALL, M.DISARMED, 'command',
               when='the `disarm` command ("disarmed by operator")',
               does='zero thrust, the link disarmed; a latched FAILSAFE is left',
               sketch='disarm', frm_text='any mode', guard='_cmd_disarm'),
    Transition(ARM_FROM, M.SEARCHING, 'command',
               when='the `arm` command ("armed by operator"); out of a latched FAILSAFE refused while its cause (navigation stale, a link down) persists; in any other mode refused, nothing changed ("already armed in SERVOING: arm starts afresh only from DISARMED or FAILSAFE (disarm first); nothing changed": a new start mid-flight would drop the fusion\'s reference, the integrators and a surge evasion under way)',
               does='a new start: the fusion, the fix history, the integrators, the consistency and surge monitors, the corner / wall-end / lost-wall logic and the identification manoeuvre reset',
               sketch="arm (refused while a failsafe's cause persists)", frm_text='DISARMED, FAILSAFE (latched)', guard='_cmd_arm'),
    Transition(ALL, M.FAILSAFE, 'command',
               when='the `stop` command ("stop command")',
               does='zero thrust, the link disarmed, latched',
               sketch='stop', frm_text='any mode', guard='_cmd_stop'),
    Transition((M.SEARCHING, M.SERVOING, M.WALL_END, M.LOST_WALL), M.IDENT, 'command',
               when='the `ident` command (refused DISARMED, in FAILSAFE, TOO NEAR, CORNER, with the wall within the clearance, or with a wall seen since arming that neither a recent fix nor the estimate places: "the wall\'s distance unknown")',
               does='the identification manoeuvre (`core/manoeuvre.py`): open-loop scripted thrust at the time since the start; outside the heave block the heave row holds z_d (`hold_depth`, default true); fixes are fused but change no mode',
               sketch='ident (not with the wall within 1.5 m)', frm_text='SEARCHING, SERVOING, WALL END, LOST WALL (armed)', guard='_start_ident'),
    Transition((M.IDENT,), M.SEARCHING, 'command',
               when='the `ident_stop` command ("identification stopped by operator")',
               does='station keeping',
               sketch='ident_stop', guard='_cmd_ident_stop'),
    Transition(ALL, M.FAILSAFE, 'link',
               when='a link call (poll, send_tau) raising: "link error: ..."',
               does='zero thrust, the link disarmed, latched',
               sketch='a link call raising', frm_text='any mode', guard='_link_error'),
    Transition(ALL, M.FAILSAFE, 'disarmed',
               when='a link fault, the operator\'s arm in force, the autopilot\'s heartbeat lost but the link\'s evidence that the vehicle still takes the core\'s commands (its `takes_commands`: the autopilot\'s attitude still arriving; a one-way loss leaves ArduSub armed and obeying MANUAL_CONTROL, so neutral thrust lets a current carry it onto the wall) and a sonar fix accepted within `lost_wall_timeout_s`: "link fault: autopilot heartbeat lost (...): keeping clear of the wall on the sonar while the autopilot\'s attitude arrives (a fix 0.3 s old puts it 2.48 m away): holding off it at 2.50 m, neutral thrust if either goes; the flight resumes if the link reports armed again within 15 s of link faults in any 60 s"; again, latched, once the link faults add up to over `LINK_FAULT_RESUME_S` within `LINK_FAULT_WINDOW_S` ("...; the link in fault 15.0 s of the last 60 s, for over 15 s: keeping clear ...; the operator must arm again"). Not from another latched FAILSAFE',
               does='keeping clear of the wall on the sonar as the navigation FAILSAFE does (eqs. 7-8 holding `hold_off_distance`, no along-wall motion; the integrators kept), the thrust sent though the link does not report armed; the evidence or the sonar gone, DISARMED\'s neutral thrust (beyond the 15 s, zero: the arm ended). Latched beyond the 15 s: never resumes by itself. A surge evasion under way goes on through it (a warning "link fault during the surge evasion: the evasion goes on ..."; eqs. 7-8 cannot back off a stuck surge: they ran it astern out of the sonar\'s reach), and ends with the keep-clear\'s resume',
               sketch='link fault, attitude fresh: keep clear on the sonar', frm_text='any armed mode',
               to_text='FAILSAFE (link fault, on the sonar)',
               guard='link_fault_keeps_clear', enter='keep_clear_through_link_fault'),
    Transition(ALL, M.DISARMED, 'disarmed',
               when='the link reports disarmed (the autopilot\'s failsafe, a ground station): "link disarmed (the autopilot reports disarmed): the operator must arm again"; a link fault, the vehicle armed still (its heartbeat lost, its flight mode not the link file\'s): "link fault: autopilot heartbeat lost (...): neutral thrust; the flight resumes if the link reports armed again within 15 s of link faults in any 60 s", the operator\'s arm kept, a warning as it begins, an alarm when a fix during it puts the wall inside the standoff + 0.2 m (the arm ended once the link faults add up to over `LINK_FAULT_RESUME_S`, 15 s, within `LINK_FAULT_WINDOW_S`, 60 s: "...; the link in fault 15.0 s of the last 60 s, for over 15 s: the operator must arm again"); a vehicle armed elsewhere stays DISARMED with FOREIGN_ARM_REASON (the core\'s own arm outliving the operator\'s: CORE_ARM_REASON). A latched FAILSAFE stays',
               does='zero thrust; a later heartbeat saying armed does not resume, but for a link fault\'s end with the arm kept: no new start (the fix since arming and the integrators kept), the ladder\'s rows below judge the estimate',
               sketch='the link disarmed', frm_text='any armed mode', guard='link_disarmed'),
    Transition((M.FAILSAFE,), M.DISARMED, 'latched',
               when='keeping clear on the sonar through a link fault, not latched, and the link reports armed again: "link fault over (the link reports armed again): the flight resumes"',
               does='the flight resumes through the rows below as from a neutral link fault (the operator\'s arm, the fix since arming and the integrators kept)',
               frm_text='FAILSAFE (link fault, on the sonar)', level='info',
               guard='link_fault_over', enter='end_link_keep_clear'),
    Transition((M.FAILSAFE,), M.FAILSAFE, 'latched',
               when='a navigation or link problem while keeping clear of the last known wall on dead reckoning: with a fresh sonar fix "... (failsafe action now keeping clear of the wall on the sonar ...)", else "... (failsafe action now zero thrust: no navigation to keep clear of the wall on)"',
               does='keeping clear of the wall on the sonar as the navigation FAILSAFE does (below), or zero thrust until the sonar has a fix',
               frm_text='FAILSAFE (lost wall, keeping clear)', to_text='FAILSAFE (on the sonar, or zero thrust)',
               guard='keeping_clear_without_navigation', enter='failsafe_after_navigation_loss'),
    Transition((M.FAILSAFE,), M.FAILSAFE, 'latched',
               when='keeping clear on the sonar and no fix accepted for `lost_wall_timeout_s` (3 s): "no accepted sonar fix for 3.0 s and navigation stale: dvl 9.22 s old: zero thrust (nothing left to keep clear of the wall on; on the sonar again at its next fix)"',
               does='an "alarm"; zero thrust, the integrators frozen; a surge evasion flown on the sonar ends ("...; the surge evasion over; ...")',
               frm_text='FAILSAFE (navigation, on the sonar)', to_text='FAILSAFE (zero thrust, waiting for the sonar)',
               guard='sonar_gone_too', enter='failsafe_wait_for_sonar', level='alarm',
               alert_text='FAILSAFE: {reason}'),
    Transition((M.FAILSAFE,), M.FAILSAFE, 'latched',
               when='zero thrust waiting for the sonar and a fix accepted within `lost_wall_timeout_s`: "sonar fix again: keeping clear of the wall on the sonar ..."',
               does='a "warning"; keeping clear of the wall on the sonar (as the navigation FAILSAFE, below)',
               frm_text='FAILSAFE (zero thrust, waiting for the sonar)', to_text='FAILSAFE (navigation, on the sonar)',
               guard='sonar_back', enter='failsafe_keep_clear_on_sonar', level='warning',
               alert_text='FAILSAFE: {reason}'),
    Transition((M.FAILSAFE,), M.FAILSAFE, 'latched',
               when='`x - 2 sigma_x` of the dead-reckoned wall below the standoff + 0.5 m: "action zero: the last known wall may be 1.50 m away ...: holding off it on dead reckoning at 2.50 m"',
               does="an alarm; LOST WALL's hold-off from then on",
               frm_text='FAILSAFE (lost wall, action zero)', to_text='FAILSAFE (holding off)',
               guard='lost_wall_within_hold_off', enter='hold_off_lost_wall', level='alarm'),
    Transition(ALL, M.FAILSAFE, 'watchdog',
               when='navigation stale (the last sample taken from the DVL, gyro or depth older than `nav_stale_timeout_s`, 1 s; a refused sample does not refresh it) or a link down for `link_down_timeout_s` (0.5 s): "navigation stale: dvl 1.02 s old: keeping clear of the wall on the sonar (a fix 0.3 s old puts it 2.48 m away): holding off it at 2.50 m, zero thrust if the sonar goes too", or without a fresh fix "...: zero thrust (no accepted sonar fix for 4.1 s: nothing to keep clear of the wall on; on the sonar again at its next fix)"',
               does='latched until `arm` or `disarm`. While the sonar has a fix accepted within `lost_wall_timeout_s` (3 s) (and its link is not the one down), it **keeps clear of the wall on the sonar** (a current would set a vehicle with zero thrust onto the wall it still sees): eqs. 7-8 (the wall modes\' law and integrators) on the fused estimate, x and psi the fixes\' with the gyro between them, the DVL\'s velocity while it is live, holding `max(x_d, min_standoff_m + 0.5 m + 2 sigma_x)`, at most the sonar\'s reach (0.9 of its range) (`core.control.hold_off_distance`), psi_d, no along-wall motion; the depth z_d while the depth sensor is live, else no depth error (the heave integrator\'s force held). Else zero thrust (the integrators frozen) until it has one. A surge evasion under way goes on through it, on the sonar (eqs. 7-8 cannot back off a stuck surge: dropped here, X stuck and 0.1 m/s with the gyro invalid from 70 s made 129 contacts): its heading, hold and run bound, the reason naming both faults ("navigation stale: gyro 1.01 s old: the surge evasion goes on (surge not responding since 64.6 s, about -21 N astern: yawing to -80 deg, holding off the wall) on the sonar ..."); without the gyro its heading is the autopilot\'s ATTITUDE yaw less the wall\'s normal in it (learnt while the gyro was fresh, corrected by each fix), its yaw rate the attitude\'s; without the DVL its run along the wall is dead-reckoned at the speed it had; the surge responding again ends it (eqs. 7-8 from then), the sonar\'s loss too (zero thrust)',
               sketch='nav stale 1 s / link down 0.5 s: keep clear on the sonar while it has fixes, else zero thrust', frm_text='any armed mode',
               guard='navigation_or_link_down', enter='latch_failsafe', settles=True),
    Transition(WALL, None, 'evasion',
               when='the surge monitor\'s fault the other way (commanded ahead, pushed astern) with a fresh strong fix the gate rejected: "surge not responding at 3.10 m from the wall: ... N astern; the sonar disagrees: a fix at 2.16 m (256 inliers) rejected against the estimate\'s 3.15 m: the DVL\'s velocity or the estimate is wrong, not disarmed"',
               does='an "alarm"; the ladder goes on (moving away from the wall, if the fault is real)',
               frm_text='any of SERVOING, WALL END, CORNER, TOO NEAR', to_text='(alarm)',
               guard='surge_pushed_astern', level='alarm', alert_text='{reason}',
               needs='surge_fault'),
    Transition(WALL, M.TOO_NEAR, 'evasion',
               when='the mirror image, the sonar not disagreeing: commanded 10 N ahead, pushed 20 N astern, opening (running away from the wall): "surge not responding (-21 N astern against X +30 N): not disarmed (nothing pushed it onto the wall before the fault (the distance integrator ...), but a sea rising since goes unseen (the integrator frozen); the operator\'s arm kept): yawing to +80 deg, the stuck surge along the wall, sway holding off it"',
               does='an "alarm" with the figures; **never disarmed** (session 17 cut the thrust here when the distance integrator said calm, but its word dates from before the fault: a current beginning at or after it set the cut vehicle onto the wall, 351 contacts, and only the operator\'s arm may power a cut vehicle again; left to the ladder, it ran out of the sonar\'s reach and 0.2 m/s set it back onto the wall): the evasion\'s mirror image, yaw to 80 deg (the stuck surge along the wall), surge half ahead, full sway off the wall until clear, then held as the row below holds, its sway going on to full towards the wall 0.5 m beyond the band; SERVOING when the surge responds again',
               sketch='X >= 10 N ahead, pushed >= 20 N astern, opening: turn 80 deg, stuck surge along the wall, sway holding off it', frm_text='any of SERVOING, WALL END, CORNER, TOO NEAR', to_text='TOO NEAR (evasion)',
               guard='surge_pushed_astern_evades', enter='start_evasion', settles=True,
               needs='surge_fault'),
    Transition(WALL, M.TOO_NEAR, 'evasion',
               when="**surge not responding** (`core.actuator_monitor`): for 1 s the 2 s mean of X is 10 N or more astern, the vehicle is pushed ahead 20 N or more beyond what the nominal model's surge row allows (`M_11 du/dt = X - (C nu)_1 - (D nu)_1`, DVL u) and its sonar point closes on the wall at >= 0.05 m/s",
               does='an "alarm" with the figures; eqs. 7-8 cannot back off, so what still works: yaw to `evasion_heading` (atan of the stuck surge\'s terminal speed over full sway\'s, + 20 deg, within 45-80 deg; a current the distance integrator held 1 N or more against adds asin(c / hypot(u_F, v_max)), and when nothing tells the sea (ki_x 0, the integrator not learnt: `sea_calm`) the heading is the bound, 80 deg), full sway off the wall, surge half astern, depth held; the yaw row cancels the crabbing hull\'s Munk moment (`evasion_control`); still closing on the wall 4 s on (the surge monitor\'s mean closing speed: a sea the frozen integrator did not see), the heading raised to the 80 deg bound, a warning (and so on the hold\'s alarm that the wall nears)',
               sketch='surge not responding (1 s: X >= 10 N astern, pushed >= 20 N ahead of the model, closing >= 0.05 m/s): turn 45-80 deg, full sway off the wall, surge half astern', frm_text='any of SERVOING, WALL END, CORNER, TOO NEAR', to_text='TOO NEAR (evasion)',
               guard='surge_not_responding', enter='start_evasion', settles=True,
               needs='surge_fault'),
    Transition((M.TOO_NEAR,), M.SERVOING, 'evasion',
               when='the surge responds again: for 1 s |unexplained force| < 10 N with |X| >= 10 N',
               does='an "info" alert; the ladder takes over (TOO NEAR again if within the standoff)',
               sketch='surge answers for 1 s', frm_text='TOO NEAR (evasion)',
               guard='surge_responding_again', enter='end_evasion'),
    Transition((M.TOO_NEAR,), M.TOO_NEAR, 'evasion',
               when='still not responding, estimated x >= max(x_d, standoff + 0.2 m) and opening at >= 0.05 m/s, the sonar not disagreeing (the newest strong fix, captured within 1 s, not rejected by the innovation gate): "surge not responding for 25.9 s; clear of the wall at 2.53 m (>= 2.5 m), but the sea pushes it onto the wall (the distance integrator held 3.1 N off it before the fault: a current): not disarmed, holding off the wall with sway and yaw (2.5-3 m)", or "... but nothing tells the sea (the distance integrator is off, ki_x 0): it may push it onto the wall: ...", "... nothing tells the sea yet (the distance integrator has learnt only for 6.2 s since it started over, under 3 x its 11 s): ...", or "... nothing pushed it onto the wall before the fault (the distance integrator, learning for 65 s, holds -0.02 N off it, under a 0.01 m/s current\'s 0.10 N), but a sea rising since goes unseen (the integrator frozen): ..."',
               does='**never disarmed** (sessions 16-17 cut the thrust here when the distance integrator said calm: its word dates from before the fault, a current rising at or after it set the drifting vehicle onto the wall, and only the operator\'s arm may power a cut vehicle again); the evasion goes on, its sway fading from full at the clear distance to none 0.5 m beyond it (the stuck surge and the sea push it back: it holds off the wall within the band), then to full towards the wall another 0.5 m out, until the surge responds again; the stuck surge\'s run along the wall turned back 1.5 m from where the hold began (`EVADE_RUN_M`, dead-reckoned; stuck ahead through facing away from the wall, astern through facing it: an info alert "surge evasion: +1.5 m along the wall since the hold began: turning back to -80 deg ..."), so that it goes to and fro clear of a side wall (a tank\'s: before, 73 contacts in 0.1 m/s); stuck ahead, another wall\'s fix within 3 m across the run\'s way turns it back the same way (`EVADE_AHEAD_M`, before the hold too); during any evasion a fix whose wall lies beyond `max_jump_psi_deg` of the estimate\'s is refused ("another wall during the surge evasion": the detector took a tank\'s side wall for the wall evaded)',
               sketch='still stuck, clear: not disarmed, holding off with sway and yaw', frm_text='TOO NEAR (evasion)', to_text='TOO NEAR (evasion, holding off)',
               guard='evasion_holds_clear', enter='hold_clear', level='alarm', alert_text='{reason}',
               settles=True),
    Transition((M.TOO_NEAR,), None, 'evasion',
               when='holding off the wall (the row above), the estimate nearer than the clear distance by more than 0.5 m: "the wall nears while holding off it without surge: 1.95 m (held 2.5-3 m), full sway and yaw do not hold it off: the operator may need to take over"',
               does='an "alarm", once a hold; the evasion goes on with full sway',
               frm_text='TOO NEAR (evasion, holding off)', to_text='(alarm)',
               guard='evasion_hold_nearing', enter='note_hold_nearing', level='alarm',
               alert_text='{reason}'),
    Transition((M.IDENT,), M.SEARCHING, 'ident',
               when='an accepted fix, a strong fix the gate rejected for contradicting the estimate, or the estimate (valid: x; dead-reckoned: x - 2 sigma_x) with the wall nearer than `min_standoff_m` + `IDENT_CLEARANCE_M` (0.5 m): "wall 1.3 m away: identification stopped"',
               does='station keeping; STOP, disarm, a stale navigation or a link down act as in every mode',
               sketch='wall nearer than 1.5 m', guard='ident_wall_near', settles=True),
    Transition((M.IDENT,), M.SEARCHING, 'ident',
               when='the depth at or below the depth law\'s floor, the water\'s depth the core knows less `FLOOR_MARGIN_M` (1 m; the DVL\'s agreeing altitudes or `floor_depth_m`): "IDENT stopped: the floor: 2.01 m deep, at or below 2.00 m (1 m above the floor, the water 3.00 m deep, as configured (floor_depth_m))"; the open-loop heave is held by no depth law (a plan whose heave the model puts below it is refused at the start)',
               does='station keeping (its depth law held above the floor)',
               sketch='floor within 1 m', guard='ident_floor_near', settles=True),
    Transition((M.IDENT,), M.SEARCHING, 'ident',
               when='the plan complete ("identification manoeuvre complete (485 s)")',
               does='station keeping',
               sketch='complete', guard='ident_complete', settles=True),
    Transition((M.DISARMED, M.SEARCHING), M.SERVOING, 'acquire',
               when='the first accepted fix since arming, the estimate valid ("wall acquired"); until a fix agrees with it the estimate is unconfirmed, and a strong fix (2 x `min_inliers`) the gate rejects against it is taken instead, the estimate restarted on it (a warning "fix at 0.50 s taken against the estimate: 202 inliers at 3.96 m against an estimate resting on one unconfirmed fix ...": one ghost frame does not lock the sonar out)',
               does='eqs. 7-8 on the fused estimate',
               sketch='first accepted fix', frm_text='SEARCHING', guard='wall_acquired'),
    Transition((M.DISARMED,), M.SEARCHING, 'acquire',
               when='armed, no fix yet ("armed, no wall fix yet"); a link fault\'s resume without a credible wall ("link fault over, no fix for 4.2 s: station keeping", or "...; the last known wall dead-reckoned 0.80 m away: station keeping off it at 2.50 m")',
               does='station keeping: depth held, zero surge/sway, heading held; kept off a wall the estimate still dead-reckons within the hold-off distance (as an arm)',
               frm_text='DISARMED (armed by the operator)', guard='armed_no_fix_yet',
               enter='resume_keep_out'),
    Transition(DR, M.SERVOING, 'lost',
               when='an accepted fix ("wall reacquired"; the ladder then judges the fix)',
               sketch='next fix', frm_text='LOST WALL, TOO NEAR (on dead reckoning)',
               guard='wall_reacquired'),
    Transition(DR, M.FAILSAFE, 'lost',
               when='`lost_failsafe_s` (30 s) since LOST WALL began',
               does='`failsafe_action`, each keeping clear of the last known wall on dead reckoning and saying how in its reason: "hold" (LOST WALL\'s hold-off at z_d), "surface" (the same with z_d = 0: rises while holding off), "zero" (zero thrust, the integrators frozen, while `x - 2 sigma_x` >= standoff + 0.5 m; nearer, an alarm "action zero: the last known wall may be 1.50 m away (dead-reckoned 1.81 m - 2 sigma 0.31 m), nearer than 1.5 m: holding off it on dead reckoning at 2.50 m" and the hold-off from then on). A navigation or link problem turns any of them to zero thrust ("... (failsafe action now zero thrust: no navigation to keep clear of the wall on)")',
               sketch='30 s (lost_failsafe_s): failsafe = hold | surface | zero, each holding off the last known wall', frm_text='LOST WALL, TOO NEAR on dead reckoning',
               guard='lost_too_long', enter='latch_lost_wall_failsafe', then='judge_keep_clear',
               settles=True),
    Transition(DR, None, 'lost',
               when='`lost_hold_s` (10 s) in LOST WALL (or TOO NEAR on dead reckoning)',
               does='an "alarm" alert, `situation.lost_level` "alarm"',
               frm_text='LOST WALL, TOO NEAR on dead reckoning', to_text='(alarm)',
               guard='lost_alarm_due', enter='raise_lost_level', level='alarm',
               alert_text='{reason}'),
    Transition(WALL, M.LOST_WALL, 'wall lost',
               when='no accepted fix for `lost_wall_timeout_s` (3 s) or the estimate invalid; the last fix a strong one the gate rejected for disagreeing with the estimate: "no accepted fix for 3.0 s: the estimate disagrees with the sonar (the last fix, 161 inliers at 2.75 m, rejected: innovation 6526.4 > chi2 9.21)"',
               does="the last known wall held on dead reckoning: eqs. 7-8 (the wall modes' law, `Engine._follow`) on the dead-reckoned x, psi and z with the integrators running (the distance integrator holds a steady current's force from SERVOING on), holding `max(x_d, min_standoff_m + 0.5 m + 2 sigma_x)`, at most the sonar's reach (0.9 of its range) (`core.control.hold_off_distance`: it backs off 2 cm/s once 2 sigma_x outgrows x_d - 1.5 m), psi_d, z_d, no along-wall motion. Without dead reckoning (`core.fusion.Estimate.dead_reckoning` false: DVL or gyro lost; the navigation FAILSAFE follows) station keeping as SEARCHING",
               sketch='no accepted fix for 3 s, or the estimate invalid: eqs. 7-8 on dead reckoning', frm_text='any of SERVOING, WALL END, CORNER, TOO NEAR',
               guard='wall_lost'),
    Transition((M.LOST_WALL,), M.TOO_NEAR, 'dead reckoning',
               when='no fresh fix and `x - 2 sigma_x` of the dead-reckoned estimate below the standoff: "no fix for 3.0 s: the wall may be 0.91 m away (dead-reckoned 0.98 m - 2 sigma 0.07 m), inside the standoff 1 m: backing off on dead reckoning to 1.57 m" (x_d 1.0 m in a 0.3 m/s current, `tests/test_lost_wall.py`)',
               does="LOST WALL's hold-off (below): backs off on dead reckoning; the lost-wall clock (alarm, FAILSAFE) runs on through it",
               sketch='x - 2 sigma_x < 1.0 m: backs off on dead reckoning', to_text='TOO NEAR (on dead reckoning)',
               guard='dead_reckoned_within_standoff', enter='too_near_on_dead_reckoning'),
    Transition((M.TOO_NEAR,), M.LOST_WALL, 'dead reckoning',
               when='`x - 2 sigma_x` >= standoff + 0.2 m ("backed off on dead reckoning to 1.34 m (2 sigma 0.14 m); still no fix")',
               does='an "info" alert',
               sketch='x - 2 sigma_x >= 1.2 m (the lost-wall clock runs on)', frm_text='TOO NEAR (on dead reckoning)',
               guard='dead_reckoned_backed_off', level='info'),
    Transition((M.SERVOING, M.WALL_END, M.CORNER, M.TOO_NEAR), M.TOO_NEAR, 'wall',
               when="the wall may be nearer than `min_standoff_m` (1.0 m, >= the detector's `min_range_m`): estimated `x - 2 sigma_x` below it (`core.control.nearest_wall`; `sigma_x` from `estimate.var_x`, 2 cm at a fix, growing 1 cm/s of dead reckoning); in TOO NEAR, below the standoff + 0.2 m (it stays). The sonar outranks an estimate that puts the wall too far: a strong fix (2 x `min_inliers`) the gate rejects only for disagreeing with the estimate (its innovation or jump) that puts the wall nearer than the hold-off distance and nearer than the estimate by more than `max_jump_x_m` (0.5 m) is taken, the estimate restarted on it (a warning \"fix at 3.50 s taken against the estimate: 194 inliers put the wall 2.33 m away, nearer than the estimate's 5.20 m and the 2.50 m held: near the wall the sonar outranks the estimate ...\"), so that this rule and LOST WALL's judge the wall the sonar sees",
               does='eqs. 7-8 with `ydot_d` 0 back off to x_d (an x_d below the standoff is refused)',
               sketch='x - 2 sigma_x < 1.0 m (min_standoff_m): back off, no along-wall motion', frm_text='SERVOING, WALL END, CORNER',
               guard='within_standoff', settles=True),
    Transition((M.TOO_NEAR,), M.SERVOING, 'wall',
               when='`x - 2 sigma_x` >= standoff + 0.2 m',
               sketch='x - 2 sigma_x >= 1.2 m', guard='backed_off', settles=True),
    Transition((M.CORNER,), M.SERVOING, 'wall',
               when='|psi - psi_d| < 5 deg on the new wall',
               does='`corners_turned` + 1',
               sketch='|psi - psi_d| < 5 deg on the new wall', guard='corner_turned',
               enter='count_corner', settles=True),
    Transition((M.SERVOING,), M.WALL_END, 'wall',
               when='an inner corner within max(x_d, look-ahead) ahead with `corner_action` "hold" ("inner corner 2.44 m ahead: holding (corner_action hold)")',
               does='holds as WALL END (below)',
               guard='corner_to_hold', settles=True, needs='something_ahead'),
    Transition((M.SERVOING,), M.WALL_END, 'wall',
               when='a wall across the way within `wall_end_lookahead_m` (1.5 m) that is not turned',
               does='holds as WALL END (below)',
               sketch='a wall across the way within 1.5 m not turned', guard='wall_across_the_way',
               settles=True, needs='something_ahead'),
    Transition((M.SERVOING,), None, 'wall',
               when='the wall end seen as below, `wall_end_action` "reverse": "wall ends 1.25 m ahead: reversing (ydot_d now -0.2 m/s)"',
               does='an "info" alert; `ydot_d` changes sign and it goes on',
               to_text='(reversing)', guard='wall_end_to_reverse', enter='reverse_travel',
               settles=True, level='info', alert_text='{reason}', needs='something_ahead'),
    Transition((M.SERVOING,), M.WALL_END, 'wall',
               when='the fixes see the wall end within `wall_end_lookahead_m` (1.5 m) ahead, each within 0.3 m of the one before, for `wall_end_seen_s` (0.9 s from the first to the latest on their capture times: 3 fixes in a row at 2 Hz, the first and third 1.0 s apart; with a Ping360 a fix is a sweep of any length) (not where a corner ahead will be turned)',
               does='eqs. 7-8 holding x_d, psi_d, z_d and the end 0.2 m inside the look-ahead, against a current along the wall by the integral of its error over the fixes and the own integrator of the along-wall speed loop (run beyond its band while the 30 s low-pass of its error is beyond 0.025 m/s: `core.control.ALONG_WALL_STEADY_S`, `ALONG_WALL_GATE_MPS`) (`wall_end_action` "hold"); "turn": a corner there is turned',
               sketch='wall end <= 1.5 m ahead for 0.9 s of fixes: hold x_d, psi_d, z_d', guard='wall_end_ahead',
               settles=True, needs='something_ahead'),
    Transition((M.WALL_END,), M.SERVOING, 'wall',
               when='the fixes for `wall_end_clear_s` (0.9 s from the first such fix to the latest: 3 fixes in a row at 2 Hz) with neither the end within look-ahead + 0.5 m (2.0 m) nor a wall across the way within max(x_d, look-ahead) + 0.5 m (so also 0.9 s of fixes after `ydot_d` is reversed), or at once when `ydot_d` is 0',
               sketch='0.9 s of fixes with no end within 2.0 m nor a wall across within max(x_d, 1.5 m) + 0.5 m, or at once for ydot_d 0',
               guard='wall_end_clear'),
    Transition((M.SERVOING, M.WALL_END), M.CORNER, 'fix',
               when='an inner corner (a second line at 60-120 deg on the side of travel, at the wall\'s visible extent, its returns starting at the corner, with `corner_min_inliers` (25) inliers; a Ping360 sweep\'s: any) confirmed: sighted in fixes each within 0.3 m and 10 deg of the one before and at most 1.5 s after it for `corner_seen_s` (0.9 s: 3 fixes at 2 Hz; one frame\'s false line never turns, unconfirmed it is a wall across the way), whose wall is within max(x_d, look-ahead) and no nearer than the standoff; `corner_action` "turn"',
               does='the estimate is re-referenced to the new wall, the integrators start over, the corner\'s findings are spent, eqs. 7-8 yaw and translate onto it ("hold": WALL END instead)',
               sketch='inner corner (60-120 deg) ahead for 0.9 s of fixes, its wall <= max(x_d, 1.5 m)', guard='_turn_onto'),
    Transition((M.CORNER,), M.SERVOING, 'fix',
               when='"corner not confirmed: 4 fixes agree with the previous wall (1.62 m, 0.8 deg), not the new one turned onto 2.0 s ago: following it again": the detector re-acquired the wall against the estimate (more than `reacquire_frames` fixes refused by the innovation or jump gate that agree with each other) at the angle of the wall turned from (within `max_jump_psi_deg`)',
               does='the estimate restarts on the fix, the integrators start over, the turn is forgotten; in another mode than CORNER a "warning" alert with that reason and the ladder goes on from the estimate',
               sketch='re-acquired on the wall turned from: the corner was false', guard='_revert_turn'),
)


def check_table(stages: dict, transitions: tuple) -> None:
    """Refuse (ValueError) a table whose rows name no stage or stand out of the ladder's order."""
    order = list(stages)
    bad = [t for t in transitions if t.stage not in stages]
    if bad:
        raise ValueError(f"stage: {bad[0].stage!r} is not a stage; stages: {', '.join(order)}")
    idx = [order.index(t.stage) for t in transitions]
    if idx != sorted(idx):
        raise ValueError("TRANSITIONS out of the ladder's order")


check_table(STAGES, TRANSITIONS)


@dataclass(frozen=True)
class ModeTable:
    """The mode machine as data: the modes' properties, the stages and the ordered rows the
    engine walks (``Engine.mode_table``; :data:`MODE_TABLE` is the one the engine flies).

    Attributes
    ----------
    props : dict
        Mode -> :class:`ModeProps` (a mode added here, its rows and its control law are all
        the engine needs: docs/ARCHITECTURE.md "Adding a mode").
    stages : dict
        Stage name -> :class:`Stage`, in the ladder's order.
    transitions : tuple of Transition
        In the ladder's order.
    """

    props: dict
    stages: dict
    transitions: tuple

    def __post_init__(self) -> None:
        check_table(self.stages, self.transitions)
        unknown = {m for t in self.transitions for m in (t.frm or ()) + ((t.to,) if t.to else ())
                   if m not in self.props}
        if unknown:
            raise ValueError(f"mode: {sorted(unknown)[0]!r} has no properties (props)")
        ladder = []
        for name, st in self.stages.items():
            if st.walked:
                rows = tuple(t for t in self.transitions if t.stage == name)
                # the modes in which the stage has anything to judge (None: any): its rows'
                # and those in which its holds guard can give a reason
                modes = (None if st.look or (st.holds and st.holds_in is None)
                         or any(t.frm is None for t in rows)
                         else frozenset(m for t in rows for m in t.frm)
                         | frozenset(st.holds_in or ()))
                ladder.append((name, st, rows, modes))
        #: the walked stages in order: (name, Stage, its rows, the modes it judges or None)
        object.__setattr__(self, "ladder", tuple(ladder))

    def with_rows(self, props: dict | None = None, rows: tuple = ()) -> "ModeTable":
        """This table with more modes' properties and more rows, each row placed last in its
        stage (a stage's rows keep their order)."""
        out = list(self.transitions)
        order = list(self.stages)
        for row in rows:
            if row.stage not in self.stages:
                raise ValueError(f"stage: {row.stage!r} is not a stage; stages: {', '.join(order)}")
            k = max((i + 1 for i, t in enumerate(out)
                     if order.index(t.stage) <= order.index(row.stage)), default=0)
            out.insert(k, row)
        return ModeTable({**self.props, **(props or {})}, self.stages, tuple(out))


#: the engine's table (``Engine.mode_table``)
MODE_TABLE = ModeTable(MODE_PROPS, STAGES, TRANSITIONS)


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def transitions_markdown() -> str:
    """docs/ARCHITECTURE.md's mode table: one row per transition, in the ladder's order."""
    out = ["| stage | from | to | when (default) | what it does | guard / enter |",
           "|---|---|---|---|---|---|"]
    for t in TRANSITIONS:
        names = f"`{t.guard}`" + "".join(f" / `{a}`" for a in (t.enter, t.then) if a)
        out.append(f"| {t.stage} | {_cell(t.source)} | {_cell(t.target)} | {_cell(t.when)} | "
                   f"{_cell(t.does)} | {names} |")
    return "\n".join(out) + "\n"


def stages_markdown() -> str:
    """docs/ARCHITECTURE.md's list of the ladder's stages, in order."""
    return "".join(f"- `{k}`: {v.text}\n" for k, v in STAGES.items())


def modes_markdown() -> str:
    """The mode-property table (docs/ARCHITECTURE.md): one row per mode."""
    out = ["| mode | on the wall | IDENT from | SS_MODE | console badge | reason style | level | "
           "alert on entering | on leaving | lost-wall clock |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for m, p in MODE_PROPS.items():
        leaving = ", ".join(x for x in (f"`{p.on_exit}`" if p.on_exit else "",
                                        f"{p.exit_alert} alert" if p.exit_alert else "") if x)
        out.append(f"| {m} | {'yes' if p.wall else ''} | {'yes' if p.ident_from else ''} | "
                   f"{p.code} | {p.style} | {p.act or ''} | {p.level} | "
                   f"{_cell(p.alert_text) if p.alert else ''} | {leaving} | {p.lost_clock} |")
    return "\n".join(out) + "\n"


def diagram() -> str:
    """The README's mode diagram: ``FROM --guard--> TO``, one arrow per drawn transition."""
    lines = []
    for t in TRANSITIONS:
        if t.sketch:
            lines += textwrap.wrap(f"{t.source} --{t.sketch}--> {t.target}", 95,
                                   subsequent_indent="         ", break_on_hyphens=False)
    return "\n".join(lines) + "\n"


def styles_markdown() -> str:
    """docs/CONSOLE.md's mode-bar table: each mode's badge and reason style."""
    out = ["| mode | badge | reason |", "|---|---|---|"]
    for m, p in MODE_PROPS.items():
        out.append(f"| {m} | {p.style} | {p.act or 'bold'} |")
    return "\n".join(out) + "\n"


#: the docs blocks rendered here: file -> [(marker, renderer)]; each block sits between
#: ``<!-- modes:NAME -->`` and ``<!-- /modes:NAME -->``
DOC_BLOCKS = {"README.md": [("diagram", lambda: "```\n" + diagram() + "```\n")],
              "docs/ARCHITECTURE.md": [("props", modes_markdown), ("stages", stages_markdown),
                                       ("transitions", transitions_markdown)],
              "docs/CONSOLE.md": [("styles", styles_markdown)]}


def render_block(text: str, name: str, body: str) -> str:
    """``text`` with the block ``name`` replaced by ``body`` (ValueError: no such block)."""
    start, end = f"<!-- modes:{name} -->\n", f"<!-- /modes:{name} -->"
    a = text.find(start)
    b = text.find(end, a)
    if a < 0 or b < 0:
        raise ValueError(f"no <!-- modes:{name} --> ... <!-- /modes:{name} --> block")
    return text[:a + len(start)] + body + text[b:]


def main(argv: list[str] | None = None) -> int:
    """``python -m core.modes [--write] [ROOT]``: print, or write into the docs, the
    blocks rendered from the tables."""
    import sys
    from pathlib import Path
    args = list(sys.argv[1:] if argv is None else argv)
    write = "--write" in args
    args = [a for a in args if a != "--write"]
    root = Path(args[0] if args else ".")
    for rel, blocks in DOC_BLOCKS.items():
        path = root / rel
        text = path.read_text()
        for name, render in blocks:
            text = render_block(text, name, render())
        if write:
            path.write_text(text)
        else:
            for name, render in blocks:
                print(f"--- {rel} {name}\n{render()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
