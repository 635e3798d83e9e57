"""THE STRETCH: a lockstep run's steady ticks between events run as compiled calls.

A lockstep run (:func:`core.clock.run_lockstep`) does per tick ``link.advance(period)``,
``engine.tick()`` and the run's ``on_tick(engine)``, ~110 Python calls a tick. Between events
almost every tick is quiet: no sonar frame captured or delivered, no health check, no mode
change, nothing saturated. :func:`run_lockstep` here runs such ticks as *stretches*, each tick
three compiled calls on arrays, with no Python object made:

    m = sim_tick_nb(SK, rows)                          # the simulator's control period
    code = quiet_tick_nb(EK, rows, m, t, tau, rec)     # the engine's quiet tick from its rows
    send_tau_nb(SK, tau)                               # the command for the next period
    the run's record of the tick (t, the estimate, tau, the state) into the stretch's block

and the Python objects (samples, the estimate, stats, the run's records) are made at the
stretch's end (``SimLink.note_stretch``, ``Engine.end_stretch``, the run's ``on_stretch``:
the stretch's records block as arrays and the fixes taken in it).

**The contract** (docs/PERFORMANCE.md "The stretch (session 13)"): every kit call either
completes its tick exactly as the Python path would, or returns a code and the Python path
finishes the tick: the simulator's (``m < 0``) having changed nothing, so the driver runs
``link.advance`` + ``engine.tick`` + ``on_tick`` for that tick; the engine's (``code > 0``) at
a stage boundary, so the driver hands the tick's rows to ``Engine.finish_tick``, which makes
the samples the tick's intake still needs from them and completes the tick. Every JSON field but
the timing ones and every series value are then those of the per-tick path
(tests/test_stretch_run.py runs both).

A stretch's length is bounded before it starts, in Python, by the events known ahead: the
simulator's (``SimLink.stretch_bound``: a fault's next change; at image fidelity the next sonar
capture or delivery, which its Python renders and detects), the run's
(``on_tick.stretch_room``: the schedule's next item, the block flush, the series' end),
:data:`STRETCH_MAX` and the run's end. The events inside it do not end it; the kits go on
through them (:func:`_event_work`): the engine's compiled tick breaks at its 4 Hz health check
(``BREAK_HEALTH``, "engine 6", after its intake and estimate) and at a sonar detection the
simulator's kit delivered in the period (``BREAK_FIX``, "engine 7", after its law: the
fix-level sonar's capture and delivery are the kit's own, ``sim.simulator``), the simulator's
kit's log is counted (``SimLink.count_now``: the link's counts up to date, the kit going on;
for a fix only when it is not quiet), the event's work is done in Python alone (``Engine.stretch_health``; ``Engine.stretch_fix`` on
the detection the kit delivered, ``Simulator.stretch_detection``), and when it is quiet (no
link problem; the fix taken with no alert, no mode change) the tick goes on compiled from there
in the loop's next call (:func:`stretch_loop_nb`'s ``m0``; a recorded run's too since session
16: the recorder's tap records that tick from the kits' arrays, its poll recorded at the
event), its command sent into the same simulator kit: both kits kept. The health check is
judged in the compiled loop itself where the link's arrays answer it (``hk``: a recorded
run's too since session 17, while its recorder would record nothing of it). Not quiet: that tick is finished
in Python and the stretch ends before it. The calm's end or a watch failing (``BREAK_CALM``, "engine 3") and the
other stages end it too (``Engine.finish_tick``, the ladder on in Python). A stretch is used
only where it is exact: the kits say None (an ident, an open tuning segment, ...) and a run
whose ``on_tick`` cannot take a stretch's records gets none. A recorded run stretches when its
recorder taps stretches (the lockstep recorder, ``ProcessRecorder.stretch_tap``: its ticks
recorded from the kits' arrays, :mod:`core.recording.stretch_tap`, the file the per-tick
run's); with any other recorder every tick runs per tick.

The switch: ``SONARSERVO_STRETCH=0`` in the environment (or ``stretch=False``) runs the
per-tick path, :func:`core.clock.run_lockstep`, unchanged.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from numba import njit

from core.clock import run_lockstep as run_per_tick
from core.engine.stretch import (BREAK_FIX, BREAK_HEALTH, K_N_SONAR, K_T, fix_due_nb,
                                 health_quiet_nb, quiet_tick_nb, stretch_enabled)
from core.link import make_safe
from core.recording.stretch_tap import NO_TAP, tap_quiet_nb, tap_tick_nb
from core.sample_rows import ROW_COLUMNS
from sim.link import HK_CHECKS, NO_HEALTH, health_ok_nb
from sim.simulator import SK_BUF, kit_detection_nb, kit_time_nb, send_tau_nb, sim_tick_nb

#: the longest stretch, ticks (its records' block; the run's block flush bounds it too:
#: sim.experiments.run.ROW_BLOCK, the same 30 s at 50 Hz)
STRETCH_MAX = 1500
#: a stretch tick's record: the floats the run's ``on_tick`` puts a tick (sim.experiments.run:
#: the engine's values in its ENGINE_COLUMNS' order, then the simulator's state eta, nu), the
#: setpoint's four the run's (``on_tick.stretch_room(engine, sp)`` writes them)
RECORD_COLUMNS = ("t", "x_est", "x_d", "psi_est", "psi_d_deg", "z_est", "z_d", "ydot_est",
                  "ydot_d", "ydot_d_in_force", "X", "Y", "Z", "N") + tuple(f"state{i}" for i in range(12))
RECORD_WIDTH = len(RECORD_COLUMNS)
#: after this many ticks in a row that the simulator's bound or kit refused (a scanning
#: sonar's run: never a kit), a stretch is asked for once every as many ticks until one runs (each ask costs ~10-20 us of Python; a tick not asked is always exact:
#: the per-tick path)
IDLE_TICKS = 50
#: the sensors' rows one control period may write at most (core.sample_rows' layout)
ROWS_PER_TICK = 64


@dataclass
class StretchStats:
    """What a run's ticks did: how many ran in stretches, and why the others did not.

    ``python`` counts the ticks run the per-tick way by the reason no stretch ran then
    ("engine kit": the engine gave none, e.g. a mode that is no quiet one or its first tick
    after a frame; "sim bound": the simulator's next event is this tick, a sonar capture or
    delivery; "sim kit": the simulator gave none; "run": the run's schedule item, block flush
    or first tick is this tick; "fault": a fault is on or its re-arm window open; "break": a
    stretch's tick a kit gave back, finished in Python). ``breaks`` counts those by the kit's
    code ("engine 3": core.engine.stretch.BREAK_CALM, the calm's end or a watch failing;
    "engine 6": BREAK_HEALTH, the 4 Hz health check, and "engine 7": BREAK_FIX, a sonar
    detection delivered, each gone on through where quiet (:func:`_event_work`); "engine 5":
    BREAK_LAW, a saturated axis; "sim -1": sim.simulator.SIM_SONAR ...; "send": the command
    the simulator's send_tau_nb refused)."""

    ticks: int = 0
    stretched: int = 0
    stretches: int = 0
    python: dict = field(default_factory=dict)
    breaks: dict = field(default_factory=dict)
    #: the wall and CPU seconds the process's first stretch spent loading the compiled loop
    #: (numba's cache: start-up, not the run's; a run's timing leaves them out, as the
    #: replay leaves out its warm_s); 0 once loaded
    warm_s: float = 0.0
    warm_cpu_s: float = 0.0

    def as_json(self) -> dict:
        """The run's JSON ``stretch`` field (timing-like: not compared between the paths)."""
        return {"share": self.stretched / self.ticks if self.ticks else 0.0,
                "ticks": self.stretched, "stretches": self.stretches,
                "python_ticks": dict(sorted(self.python.items())),
                "breaks": dict(sorted(self.breaks.items()))}


class _Kits:
    """The engine's and simulator's kit calls (:mod:`core.engine.stretch`,
    :mod:`sim.simulator`): ``ok`` False where the engine or the link has no kit (every tick
    per tick). ``loop`` is :func:`stretch_loop_nb`, the stretch's ticks in one compiled call;
    kits of Python functions (tests) leave it None and go through :func:`_python_loop`."""

    def __init__(self, engine: Any, link: Any) -> None:
        self.ok = hasattr(engine, "stretch_kit") and hasattr(link, "stretch_kit")
        self.quiet_tick_nb, self.sim_tick_nb, self.send_tau_nb = quiet_tick_nb, sim_tick_nb, send_tau_nb
        self.kit_time_nb = kit_time_nb
        #: the detection the simulator's kit delivered in its last period (its numbers; the
        #: object: ``detection``) and the engine's kit told of it (the tick then breaks at
        #: BREAK_FIX after its law); None: kits that deliver none (tests' kits of Python)
        self.kit_detection_nb, self.fix_due_nb = kit_detection_nb, fix_due_nb
        self.detection = getattr(getattr(link, "sim", None), "stretch_detection", None)
        self.loop = stretch_loop_nb
        #: a recorded run's recorder tap (core.recording.stretch_tap.StretchTap), or None
        self.tap = None


#: the outcome of a stretch's loop (``out``, int64): the ticks done, the code that broke it (0:
#: none, the bound reached; < 0 the simulator's; > 0 the engine's; :data:`SEND_BROKE`: the
#: command's), the broken tick's rows (a stale numba cache of this loop, one of its callees'
#: files changed since, is cleared once a process at import: core.jitcache)
OUT_TICKS, OUT_CODE, OUT_ROWS = range(3)

#: the code of a command the simulator's ``send_tau_nb`` did not take (its tick is done: its
#: command goes through ``SimLink.send_tau``)
SEND_BROKE = 1 << 20


@njit(cache=True)
def _record(r, t, rec, sp, state):  # pragma: no cover - compiled
    """A stretch tick's record ``r`` (:data:`RECORD_COLUMNS`) from its time ``t``, the engine's
    ``rec`` (core.engine.stretch.quiet_tick_nb's rec_out: x, psi, z, ydot, the along-wall
    speed in force (NaN: None), tau (4)), the setpoint's ``sp`` (x_d, psi_d_deg, z_d, ydot_d)
    and the simulator's ``state`` (its first 12: eta, nu)."""
    r[0] = t
    r[1] = rec[0]
    r[2] = sp[0]
    r[3] = rec[1]
    r[4] = sp[1]
    r[5] = rec[2]
    r[6] = sp[2]
    r[7] = rec[3]
    r[8] = sp[3]
    yd = rec[4]
    r[9] = sp[3] if yd != yd else yd
    for i in range(4):
        r[10 + i] = rec[5 + i]
    for i in range(12):
        r[14 + i] = state[i]


@njit(cache=True)
def stretch_loop_nb(sk, ek, rows, bound, tau, rec, sp, recs, out, tap, m0, hk):  # pragma: no cover - compiled
    """A stretch's ticks, at most ``bound``: per tick the simulator's period (``sim_tick_nb``),
    the engine's quiet tick from its rows (``quiet_tick_nb``) and its command (``send_tau_nb``),
    and the run's record of the tick into ``recs[j]`` (:func:`_record`: the simulator's state
    from its kit's buffer ``sk[SK_BUF][0:12]``) and, in a recorded run, the recorder's
    (``tap``: core.recording.stretch_tap.tap_tick_nb; ``NO_TAP`` keeps nothing). Stops at the first code (``out``: :data:`OUT_TICKS`,
    :data:`OUT_CODE`, :data:`OUT_ROWS`). One call a stretch: numba calls the kits' compiled
    functions directly, their tuples of arrays unboxed once.

    ``m0`` >= 0: the first tick is the one an event broke (:func:`_event_work` found it
    quiet), its period done and its rows ``rows[:m0]``: its quiet tick goes on from where it
    broke (the engine's kit says where: ``K_RESUME``), then its command and record as any
    tick's; -1: every tick from its period.

    ``hk``: the link's health kit (``SimLink.health_kit``; ``sim.link.NO_HEALTH``: none): a
    tick broken at its 4 Hz health check (``BREAK_HEALTH``) is judged here first
    (``sim.link.health_ok_nb``, ``SimLink.health_ok`` on the link's arrays) and, every device
    fresh, goes on compiled from the calm (``core.engine.stretch.health_quiet_nb``, what
    ``Engine.stretch_health`` does then) when the recorder's tap has nothing to record of it
    either (``core.recording.stretch_tap.tap_quiet_nb``: no failure of the recorder's since
    the loop began; an unrecorded run's ``NO_TAP`` always); else the loop stops there for the
    Python check."""
    buf = sk[SK_BUF]
    for j in range(bound):
        if j == 0 and m0 >= 0:
            m = m0
        else:
            m = sim_tick_nb(sk, rows)
            if m < 0:
                out[0], out[1], out[2] = j, m, 0
                return
            if kit_detection_nb(sk).shape[0]:   # (a detection delivered: BREAK_FIX after the law)
                fix_due_nb(ek)
        t = kit_time_nb(sk)
        c = quiet_tick_nb(ek, rows, m, t, tau, rec)
        if c == BREAK_HEALTH and health_ok_nb(hk, sk) and tap_quiet_nb(tap):   # (quiet: on)
            health_quiet_nb(ek, t)
            c = quiet_tick_nb(ek, rows, m, t, tau, rec)
        if c != 0:
            out[0], out[1], out[2] = j, c, m
            return
        s = send_tau_nb(sk, tau)
        _record(recs[j], t, rec, sp, buf)
        tap_tick_nb(tap, j, t, ek, rows, m, tau)
        if s != 0:
            out[0], out[1], out[2] = j + 1, SEND_BROKE, 0
            return
    out[0], out[1], out[2] = bound, 0, 0


def _python_loop(kits: _Kits, sk: Any, ek: Any, rows: np.ndarray, bound: int, tau: np.ndarray,
                 rec: np.ndarray, sp: np.ndarray, recs: np.ndarray, out: np.ndarray,
                 state: np.ndarray, tap: tuple = NO_TAP, m0: int = -1,
                 hk: tuple = NO_HEALTH) -> None:
    """:func:`stretch_loop_nb`'s loop in Python over the kits' calls (a kit of Python
    functions: tests/test_stretch_run.py)."""
    sim_tick_nb, quiet_tick_nb, send_tau_nb, now = (kits.sim_tick_nb, kits.quiet_tick_nb,
                                                    kits.send_tau_nb, kits.kit_time_nb)
    delivered, fix_due = kits.kit_detection_nb, kits.fix_due_nb
    record = _record.py_func
    for j in range(bound):
        if j == 0 and m0 >= 0:
            m = m0
        else:
            m = sim_tick_nb(sk, rows)
            if m < 0:
                out[:3] = (j, m, 0)
                return
            if delivered is not None and delivered(sk).shape[0]:
                fix_due(ek)
        t = now(sk)
        c = quiet_tick_nb(ek, rows, m, t, tau, rec)
        if c == BREAK_HEALTH and health_ok_nb.py_func(hk, sk) and tap_quiet_nb.py_func(tap):
            health_quiet_nb.py_func(ek, t)
            c = quiet_tick_nb(ek, rows, m, t, tau, rec)
        if c:
            out[:3] = (j, c, m)
            return
        s = send_tau_nb(sk, tau)
        record(recs[j], t, rec, sp, state)
        tap_tick_nb.py_func(tap, j, t, ek, rows, m, tau)
        if s:
            out[:3] = (j + 1, SEND_BROKE, 0)
            return
    out[:3] = (bound, 0, 0)


def _event_work(engine: Any, link: Any, kits: _Kits, sk: Any, ek: Any, code: int,
                rows: np.ndarray, m: int) -> tuple:
    """The work of a stretch's tick the engine's kit broke at an event the kits go on
    through: its 4 Hz link-health check (``BREAK_HEALTH``) or a sonar detection the
    simulator's kit delivered in its period (``BREAK_FIX``). The detection is taken from the
    simulator's kit (``Simulator.stretch_detection``: the object the per-tick poll hands over;
    asked only when the tick's intake counted one, ``K_N_SONAR``) and the link's counts
    brought up to date with the kit going on (``SimLink.count_now``: the kit's log counted,
    the simulator's tick counter the kit's, as the check reads them; for a fix only when it
    is not quiet, before its tick is finished in Python); then the event's work
    alone in Python (``Engine.stretch_health``, ``Engine.stretch_fix``). When it is quiet the
    caller goes on with the same tick compiled from where it broke (:func:`stretch_loop_nb`'s
    ``m0``: its command sent into the same simulator kit, its record written): both kits
    kept, no ``Engine.end_stretch``, no Python object made but the fix's.

    Not quiet, the engine finished the tick in Python, its command through ``link.send_tau``
    with the simulator's kit not yet ended: the same as after ``SimLink.note_stretch``, since
    the command waits in the simulator's command array either way (``Simulator.set_tau`` and
    :func:`send_tau_nb` hold it by one rule, ``hold_command_nb``), its time is the kit's
    (``count_now`` put the tick counter) and is counted after the kit's log (counted by
    ``count_now``), and the rest of what ``note_stretch`` puts back (the sensors' and the
    sonar's Python state, the contact flag) no part of the engine's tick reads; the kit is
    ended right after it (here).

    Returns ``(quiet, det)``: whether the tick goes on compiled, and the tick's detection
    (None: none delivered)."""
    detection = kits.detection
    det = (detection(sk) if detection is not None and ek[8][K_N_SONAR] != 0.0 else None)
    if code == BREAK_HEALTH:
        link.count_now(sk)
        ok = (engine.stretch_health(rows, m, det) if det is not None
              else engine.stretch_health(rows, m))
    else:   # (the counts only if the tick is finished in Python: the fix's work reads none)
        ok = engine.stretch_fix(det, rows, m, lambda: link.count_now(sk))
    if not ok:
        link.note_stretch(sk)
    return ok, det


def _finish(engine: Any, code: int, rows: np.ndarray, m: int, det: Any) -> None:
    """``Engine.finish_tick`` of a tick the engine's kit broke with ``code``, handed the
    detection its period delivered (None: none)."""
    if det is None:
        engine.finish_tick(code, rows, m)
    else:
        engine.finish_tick(code, rows, m, det)


def run_lockstep(engine: Any, simlink: Any, duration: float,
                 on_tick: Callable[[Any], None] | None = None, stretch: bool | None = None,
                 stats: StretchStats | None = None) -> int:
    """Run ``duration`` seconds of simulated time in lockstep, in stretches where they are exact.

    The same run as :func:`core.clock.run_lockstep` (its parameters and return), every result
    to the bit. ``on_tick`` is called after each tick run the per-tick way; a stretch's ticks
    are handed to ``on_tick.on_stretch(records)`` (:data:`RECORD_COLUMNS`, one row a tick) at
    its end, and ``on_tick.stretch_room(engine, sp)`` bounds a stretch (ticks it may run from
    now: the run's events; it writes the setpoint's four floats of the records into ``sp``);
    an ``on_tick`` without both gets no stretch. ``stretch``: None =
    :func:`stretch_enabled`'s answer. ``stats``: filled with the ticks' share in stretches
    and the reasons of the others (:class:`StretchStats`).
    """
    on = stretch_enabled(stretch)
    if hasattr(engine, "stretch_kit"):
        engine.stretch_on = on   # (the engine's own switch too: off, it asks for no kit)
    kits = _Kits(engine, simlink) if on else None
    hooks_ok = on_tick is None or (hasattr(on_tick, "on_stretch") and hasattr(on_tick, "stretch_room"))
    recorder = getattr(engine, "recorder", None)   # (one that taps stretches, or every tick per tick)
    if kits is None or not kits.ok or not hooks_ok or not (recorder is None or hasattr(recorder, "stretch_tap")):
        n = run_per_tick(engine, simlink, duration, on_tick)
        if stats is not None:
            stats.ticks += n
            stats.python["no stretch"] = stats.python.get("no stretch", 0) + n
        return n
    if not (isinstance(duration, (int, float)) and duration >= 0):
        raise ValueError(f"duration: {duration!r} must be a non-negative number of seconds")
    period = engine.config.period_s
    n = int(round(duration / period))
    st = stats if stats is not None else StretchStats()
    kits.tap = recorder.stretch_tap(STRETCH_MAX, ROWS_PER_TICK) if recorder is not None else None
    try:
        _run(engine, simlink, kits, n, period, on_tick, st)
    except BaseException:
        make_safe(simlink)   # as the per-tick loop: no thrust command left in force
        raise
    finally:
        if kits.tap is not None:
            recorder.stretch_tap_done(kits.tap)
    return n


#: StretchStats.breaks' keys of the events a stretch goes on through (the 4 Hz health check,
#: a sonar detection delivered: core.engine.stretch.BREAK_HEALTH, BREAK_FIX)
_EVENT_KEYS = {BREAK_HEALTH: f"engine {BREAK_HEALTH}", BREAK_FIX: f"engine {BREAK_FIX}"}

#: whether this process's compiled loop was loaded (:attr:`StretchStats.warm_s`)
_LOOP_LOADED: list = []


def _run(engine: Any, link: Any, kits: _Kits, n: int, period: float,
         on_tick: Any, st: StretchStats) -> None:
    """The loop: stretches where the kits and the run allow, the per-tick path between."""
    advance, tick = link.advance, engine.tick
    loop, detection = kits.loop, kits.detection
    room_of = on_tick.stretch_room if on_tick is not None else None
    on_stretch = on_tick.on_stretch if on_tick is not None else None
    state = link.sim.state_view
    rows = np.empty((ROWS_PER_TICK, ROW_COLUMNS))
    recs = np.empty((STRETCH_MAX, RECORD_WIDTH))
    out = np.zeros(3, dtype=np.int64)
    tau = np.zeros(4)
    rec = np.zeros(9)
    sp = np.full(4, np.nan)
    tap = kits.tap
    taps = tap.arrays if tap is not None else NO_TAP
    python, breaks = st.python, st.breaks
    # the link's health kit (sim.link.SimLink.health_kit), its counters (the checks found
    # quiet compiled: "engine 6" breaks gone on with, as the Python check's)
    health_kit = getattr(link, "health_kit", None) if hasattr(engine, "health_in_kit") else None
    hk_it = link._hk_it if health_kit is not None else None
    k = 0
    idle = wait = 0     # the ticks refused in a row; those left to run without asking
    why_idle = ""

    def per_tick(why: str) -> None:
        advance(period)
        tick()
        if on_tick is not None:
            on_tick(engine)
        python[why] = python.get(why, 0) + 1

    def refused(why: str) -> None:
        nonlocal idle, wait, why_idle
        per_tick(why)
        idle += 1
        if idle >= IDLE_TICKS:   # (until a stretch runs: one ask every IDLE_TICKS ticks)
            wait, why_idle = IDLE_TICKS - 1, why

    while k < n:
        if wait:
            per_tick(why_idle)
            wait -= 1
            k += 1
            continue
        room = n - k
        if room_of is not None:
            room = min(room, int(room_of(engine, sp)))
        if room < 1:
            per_tick("run" if room == 0 else "fault")
            k += 1
            continue
        bound = min(room, STRETCH_MAX, int(link.stretch_bound(period, deliver=True)))
        if bound < 1:
            refused("sim bound")
            k += 1
            continue
        ek = engine.stretch_kit()
        if ek is None:
            per_tick("engine kit")     # (cheap to ask, and its refusals end at any tick)
            idle = 0                   # (the simulator's bound allowed one)
            k += 1
            continue
        sk = link.stretch_kit(period, bound, deliver=True)
        if sk is None:
            refused("sim kit")
            k += 1
            continue
        if loop is not None and not _LOOP_LOADED:   # (a call with no tick loads the loop)
            w0, c0 = time.perf_counter(), time.process_time()
            loop(sk, ek, rows, 0, tau, rec, sp, recs, out, taps, -1, NO_HEALTH)
            _LOOP_LOADED.append(True)
            st.warm_s += time.perf_counter() - w0
            st.warm_cpu_s += time.process_time() - c0
        done = 0          # the stretch's ticks done, their records recs[:done]
        fixes = []        # the fixes taken in it (on_stretch's)
        m0 = -1           # the rows of the tick an event broke, gone on with (-1: none)
        code = BREAK_HEALTH
        while True:       # (again after each event the kits go on through: _event_work)
            # the link's health kit: the health check compiled where the engine takes the
            # link's word (in a recorded run too while the recorder's part of the check adds
            # nothing: StretchTap.health_quiet; the tick then recorded with its poll as any
            # stretch tick's); asked again after a check in Python (its alerts, the link's
            # counts), not after a quiet fix (no alert, the link's counts untouched)
            if code == BREAK_HEALTH:
                hk = (health_kit() if health_kit is not None
                      and (tap is None or tap.health_quiet())
                      and engine.health_in_kit() else NO_HEALTH)
            if tap is not None:   # (the tap's block from where its kept ticks end: StretchTap.ticks)
                taps = tap.arrays
            if loop is not None:
                loop(sk, ek, rows, bound - done, tau, rec, sp, recs[done:], out, taps, m0, hk)
            else:
                _python_loop(kits, sk, ek, rows, bound - done, tau, rec, sp, recs[done:], out,
                             state, taps, m0, hk)
            j, code, m = out.tolist()
            done += j
            if tap is not None:   # a recorded run: the ticks' polls and records (a tick gone
                if j:             # on with after its event, the first, had its poll recorded
                    tap.ticks(j, engine.mode, engine.link.armed, m0 >= 0)   # at the event), the
                if 0 < code < SEND_BROKE and (j or m0 < 0):   # broken one's poll (before the
                    tap.poll(rows, m, ek, engine.link.armed)  # Python part records anything)
            if code != BREAK_HEALTH and (code != BREAK_FIX or tap is not None):
                break
            key = _EVENT_KEYS[code]
            breaks[key] = breaks.get(key, 0) + 1
            # the event's work; quiet, its tick goes on in the next call (a recorded run's too:
            # the tap records it from the kits' arrays, its poll recorded already)
            if not _event_work(engine, link, kits, sk, ek, code, rows, m)[0]:
                sk = None     # (its kit ended)
                break
            if code == BREAK_FIX:   # (the run checks the fix as on_tick would: its tick's
                fixes.append((done, engine.last_fix, engine.fixes_accepted,   # row, the
                              engine.frame_id))                               # counts)
            m0 = m
        idle = 0
        det = None
        if sk is not None:
            if 0 < code < SEND_BROKE and detection is not None:   # (the tick's, for finish_tick)
                det = detection(sk)
            link.note_stretch(sk)     # the simulator's Python state and the link's health
        if done:                      # the quiet ticks' objects: the engine's and the run's
            if code <= 0 or code == SEND_BROKE:   # (Engine.finish_tick ends it itself first)
                engine.end_stretch()
            if on_stretch is not None:
                on_stretch(recs[:done], fixes)
            st.stretches += 1
            st.stretched += done
            k += done
        if code == 0:
            continue
        if sk is None and 0 < code < SEND_BROKE:   # (its work, or a later stage, done in
            if on_tick is not None:                # Python: _event_work)
                on_tick(engine)
            python["break"] = python.get("break", 0) + 1
            k += 1
            continue
        key = f"sim {code}" if code < 0 else ("send" if code == SEND_BROKE else f"engine {code}")
        breaks[key] = breaks.get(key, 0) + 1
        if code < 0:                  # the simulator's period not done: the tick per tick
            per_tick("break")
            k += 1
        elif code == SEND_BROKE:      # the tick done but its command: the link's Python
            try:
                link.send_tau(engine.tau)
            except Exception as exc:  # (as Engine.tick's send)
                engine._link_error(f"send_tau failed: {exc}")
        else:                         # the engine stopped at a stage: Python finishes the tick
            _finish(engine, code, rows, m, det)
            if on_tick is not None:
                on_tick(engine)
            python["break"] = python.get("break", 0) + 1
            k += 1
    if hk_it is not None and hk_it[HK_CHECKS]:
        key = _EVENT_KEYS[BREAK_HEALTH]
        breaks[key] = breaks.get(key, 0) + int(hk_it[HK_CHECKS])
        hk_it[HK_CHECKS] = 0
    st.ticks += n
