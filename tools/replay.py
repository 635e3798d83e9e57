"""``sonarservo replay``: detection, fusion and control re-run open loop on a recording.

    sonarservo replay REC.mcap [--closed-loop] [--set KEY=VALUE ...] [--json PATH|-] [--csv PATH]
                      [--plot PATH.png] [--jobs 1|2]

A fresh :class:`core.engine.Engine`, built from the recorded configuration, is driven by a
:class:`ReplayLink` that hands it, tick by tick, the link time, armed state, samples and
frames the recorded engine polled (``/sonarservo/in/*``), the link health as it changed,
and the operator's commands between the same ticks (``/sonarservo/journal/command``; the
commands the engine gave itself during a tick, a step test's return, are its own again).
Open loop: the thrust goes nowhere, the vehicle does what it did.

The engine starts from the recorded engine's whole state at the recording's start
(``/sonarservo/state``, :mod:`core.engine.state`: setpoints, gains, mode and reason, every
timer and latch, the estimator, the integrators, the monitors, a step test or IDENT under
way), so a recording begun in mid-session (the console's ``R``, the core's ``record``
command) replays from where it began. A recording without it (made before it was recorded)
starts from its configuration, as before: the parameters in force at the start, armed at
its first tick if the recorded core was (approximate for a recording begun in mid-session);
so does one whose state this software cannot restore (another version's), and the report
says why (``state_error``).

``--set`` changes setpoints, gains or detector settings from the start, on top of the
restored state (validated as the console's commands are); a recorded command that sets the
same key leaves it as set here.
The report compares recorded with replayed: per quantity (estimate x, psi, z, ydot; tau X,
Y, Z, N; fix x, psi) the max and RMS difference, the ticks whose mode differs, and the fixes
accepted and rejected before and after; where only one side has a value (the replay has no
estimate: no fix was accepted) it says "no estimate in the replay" rather than a difference.

With no ``--set`` the replay reproduces the recorded fixes, estimates and tau bit for bit:
the engine is deterministic given its inputs (the detector's RANSAC is seeded, fusion and
control are plain arithmetic). What is not reproduced exactly: ``compute_ms`` (wall time),
the alert texts that quote a link's age (the health is recorded when a flag changes, not
at every look), and anything on a frame the recorder dropped (the report says how many).

A damaged file (:mod:`core.recording.reader`) replays past its damage: a frame whose image
does not decode (or a sample that does not), or a frame that decodes outside the bounds a
sonar driver and the engine's detector hold every frame to (:func:`core.limits.
check_sonar_frame`: a bin size, a range, bearings no sonar gives), or a scanning sonar's beam
outside a head's (:func:`core.limits.check_sonar_beam`: a time or angle not finite, ranges of
the wrong length), is skipped, as a frame the sonar did not deliver would be, and named with the file, its time and what was wrong (for a
bound: the channel, the field, its value and the bound); the report counts them
(``frames_damaged``, ``samples_damaged``) and lists every damaged part read past (``damage``).
Ticks lost with a damaged chunk are left out of the comparison, which then pairs the rest by
time (``ticks_unpaired``).
"""
from __future__ import annotations

import csv
import gc
import json
import math
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
from numba import njit

from core.clock import warm_engine
from core.engine.stretch import BREAK_HEALTH, quiet_tick_nb, stretch_enabled
from core.jsonable import jsonable
from core.limits import check_sonar_beam, check_sonar_frame
from core.recording import codec
from core.recording.base import EngineRecorder
from core.recording import schemas as S
from core.recording.reader import RecordingReadError, gc_paused, read_recording
from core.sample_rows import ROW_COLUMNS, sample_row

#: damage lines the text report shows (the JSON report has them all)
DAMAGE_SHOWN = 10
#: replay reports its progress every this many ticks, for a recording of at least
#: PROGRESS_MIN_TICKS (5 min at 50 Hz; a shorter one replays in seconds)
PROGRESS_EVERY, PROGRESS_MIN_TICKS = 500, 15_000
QUANTITIES = ("x", "psi", "z", "ydot", "tau_X", "tau_Y", "tau_Z", "tau_N", "fix_x", "fix_psi")


class ReplayError(ValueError):
    """A recording that cannot be replayed (named: no configuration, frames missing...)."""


@dataclass
class _Tick:
    t: float
    armed: bool
    samples: list = field(default_factory=list)
    before: list = field(default_factory=list)   # health applied before the tick
    after: list = field(default_factory=list)    # health and commands after it
    frames_dropped: int = 0
    frames_skipped: int = 0
    frames_damaged: int = 0     # recorded frames that do not decode: skipped
    samples_damaged: int = 0    # other recorded samples that do not decode: skipped
    #: the samples as rows (:func:`sample_row`; a view of ``Inputs.rows``), or None when one
    #: of them is of a kind a row cannot carry (a frame, the autopilot's...): a Python tick
    rows: np.ndarray | None = None


@dataclass
class Inputs:
    """A recording's inputs, cut into ticks, and its recorded outputs."""

    config: dict
    t0: float
    ticks: list[_Tick]
    first: list          # commands and health before the first tick
    ticks_rec: list[dict]
    fixes_rec: list[dict]
    cut: str | None
    damage: list[str] = field(default_factory=list)   # one line each: file, where or when, what
    #: the engine's whole state at the start (``/sonarservo/state``, core.engine.state) or
    #: None: a recording made before it was recorded
    state: dict | None = None
    #: the second process that runs the first half of each frame's detection ahead
    #: (tools.replay_ahead; load_inputs with jobs=2), or None
    ahead: Any = None
    #: every row-able tick's samples as rows, one block, and each tick's part of it
    #: (:func:`tick_rows`; each such tick's ``rows`` a view of its part); made by the first
    #: replay that uses the engine's quiet tick (None until then)
    rows: np.ndarray | None = None
    row_spans: np.ndarray | None = None


#: what a replay reads of a recording: its inputs, configuration, start state, commands and
#: recorded outputs (not the fixes' scenes, the Log panel's copies of the journal, the
#: recorder's counters: decoding those was half of reading a recording)
REPLAY_TOPICS = frozenset({S.CONFIG_TOPIC, S.STATE_TOPIC, S.POLL_TOPIC, S.IMAGE_TOPIC, S.HEALTH_TOPIC,
                           S.TICK_TOPIC, S.FIX_TOPIC, f"{S.JOURNAL}/command",
                           *(f"{S.INPUT}/{dev}" for dev in S.SAMPLE_TOPICS.values())})


def load_inputs(path: str | Path, jobs: int = 1) -> Inputs:
    """Read ``path`` (:data:`REPLAY_TOPICS`) and cut it into ticks (module docstring), the
    garbage collector paused while its samples are built (:func:`core.recording.reader.gc_paused`).
    ``jobs=2``: first fork the process that will run the first half of each frame's
    detection ahead (:mod:`tools.replay_ahead`), and hand it the frames once read:
    ``inputs.ahead``."""
    ahead = None
    if jobs > 1:   # forked before the recording is read: it shares next to none of it
        from tools.replay_ahead import DetectionAhead
        ahead = DetectionAhead()
    try:
        with gc_paused():
            inputs = _load_inputs(path)
    except BaseException:
        if ahead is not None:
            ahead.close()
        raise
    if ahead is not None:
        ahead.hand_over(inputs)
        inputs.ahead = ahead
    return inputs


def _load_inputs(path: str | Path) -> Inputs:
    try:
        rec = read_recording(path, REPLAY_TOPICS)
    except RecordingReadError as exc:
        raise ReplayError(str(exc)) from None
    config = None
    state = None
    ticks: list[_Tick] = []
    first: list = []
    ticks_rec, fixes_rec = [], []
    cur: _Tick | None = None
    want = 0            # samples still to come for the current poll
    in_tick = False     # between a poll and its tick record
    image: dict | None = None
    names = {v: k for k, v in S.SAMPLE_TOPICS.items()}
    #: a sample's topic -> its class's name (the messages most of a recording is)
    sample_of = {f"{S.INPUT}/{dev}": name for name, dev in S.SAMPLE_TOPICS.items()}
    damage: list[str] = [f"{path}: {d}" for d in rec.damage]
    for m in rec.messages:
        topic, d = m.topic, m.data
        name = sample_of.get(topic)
        if name is not None or (want and topic.startswith(S.INPUT + "/")
                                and topic not in (S.POLL_TOPIC, S.HEALTH_TOPIC)):
            if not want:   # a sample past its poll's count: not the engine's
                continue
            if name is None:
                name = names.get(topic.rsplit("/", 1)[1])
            want -= 1
            try:
                if name == "SonarFrame":
                    img, image = image, None
                    if img is None:
                        raise ValueError("its image is not in the recording (lost with a damaged record)")
                    cur.samples.append(_bounded_frame(codec.frame_from_json(d, img), topic))
                elif name == "SonarBeam":
                    cur.samples.append(_bounded_beam(codec.sample_from_json(name, d), topic))
                else:
                    cur.samples.append(codec.sample_from_json(name, d))
            except (ValueError, KeyError, TypeError, AttributeError) as exc:
                # skipped as a frame (sample) the device did not deliver would be
                what = "sonar frame" if name == "SonarFrame" else f"{topic} sample"
                damage.append(f"{path}: {what} at t={_t_text(d, m)}: {_why(exc)}: skipped")
                if name == "SonarFrame":
                    cur.frames_damaged += 1
                else:
                    cur.samples_damaged += 1
            continue
        if topic == S.CONFIG_TOPIC:
            if config is None and d.get("reason") == "start":
                config = d
            continue
        if topic == S.STATE_TOPIC:
            if state is None and config is not None and d.get("t") == config.get("t"):
                state = d   # the start configuration's
            continue
        if topic == S.POLL_TOPIC:
            cur = _Tick(float(d["t"]), bool(d["armed"]), frames_dropped=int(d.get("frames_dropped", 0)),
                        frames_skipped=int(d.get("frames_skipped", 0)))
            ticks.append(cur)
            want, in_tick = int(d["n"]), True
            continue
        if topic == S.IMAGE_TOPIC:
            image = d
            continue
        if topic == f"{S.PREFIX}/tick":
            ticks_rec.append(d)
            in_tick = False
            continue
        if topic == f"{S.PREFIX}/fix":
            fixes_rec.append(d)
            continue
        event = None
        if topic == S.HEALTH_TOPIC:
            event = ("health", codec.health_from_json(d))
        elif topic == f"{S.JOURNAL}/command":
            event = None if in_tick else ("command", d.get("command"))
        if event is None:
            continue
        if cur is None:
            first.append(event)
        else:
            (cur.before if in_tick else cur.after).append(event)
    if config is None:
        raise ReplayError(f"{path}: no configuration record (/sonarservo/config): not a "
                          f"recording of a core, or cut before its start")
    if len(ticks_rec) < len(ticks):   # the last poll of a cut file has no tick record
        ticks = ticks[:len(ticks_rec)] if not damage else \
            [tk for tk in ticks if ticks_rec and tk.t <= ticks_rec[-1].get("t", -math.inf)]
    return Inputs(config, float(config.get("t", 0.0)), ticks, first, ticks_rec, fixes_rec, rec.cut,
                  damage, state)


def _bounded_frame(frame: Any, topic: str) -> Any:
    """A recorded sonar frame within the bounds every sonar driver holds a frame to at the
    device boundary, and the engine's detector again before any work on it
    (:func:`core.limits.check_sonar_frame`: its image's size, bearings, bin size, ranges):
    the frame, else :class:`core.limits.OutOfBounds` naming the channel, the field, its
    value and the bound (its time is the damage line's). Such a frame is none a sonar
    delivered (another tool's writer, an edit): it is skipped and named as a frame that does
    not decode is, not handed to an engine that would refuse it unseen by the report."""
    check_sonar_frame(frame, topic)
    return frame


def _bounded_beam(beam: Any, topic: str) -> Any:
    """A recorded scanning-sonar beam within the bounds of one a head can send
    (:func:`core.limits.check_sonar_beam`: its time, angle, ranges, intensities, speed of
    sound and gain; the order of the beams is the engine's to judge, as it did recording):
    the beam, else :class:`core.limits.OutOfBounds`: skipped and named, as a frame outside
    its bounds is (:func:`_bounded_frame`)."""
    check_sonar_beam(beam, topic)
    return beam


def _why(exc: BaseException) -> str:
    text = str(exc).strip()
    return text if isinstance(exc, ValueError) and text else f"{type(exc).__name__}: {text}"


def _t_text(d: Any, m: Any) -> str:
    """A sample's time for a message: its core time ``t`` (s), else its log time."""
    t = d.get("t") if isinstance(d, dict) else None
    if isinstance(t, (int, float)) and math.isfinite(t):
        return f"{t:.3f} s"
    return f"log time {m.log_time} ns"


def tick_rows(ticks: list[_Tick]) -> tuple[np.ndarray, np.ndarray]:
    """The rows of every tick whose samples all have one (:func:`sample_row`), in one block
    (float64, shape (n, :data:`ROW_COLUMNS`)), and each tick's part of it (int64, shape
    (len(ticks), 2): its first row and the one past its last; -1, -1 for a tick rows do not
    carry); each such tick's ``rows`` set to its part (a view, in the samples' order), the
    others' left None."""
    flat: list[tuple] = []
    spans = np.full((len(ticks), 2), -1, dtype=np.int64)
    for i, tk in enumerate(ticks):
        at = len(flat)
        for s in tk.samples:
            r = sample_row(s)
            if r is None:
                del flat[at:]
                break
            flat.append(r)
        else:
            spans[i] = at, len(flat)
    block = np.array(flat, dtype=np.float64).reshape(len(flat), ROW_COLUMNS)
    for tk, (a, b) in zip(ticks, spans.tolist()):
        if a >= 0:
            tk.rows = block[a:b]
    return block, spans


class ReplayLink:
    """The recorded link, tick by tick (:mod:`core.link` interface); thrust goes nowhere."""

    def __init__(self, t0: float, armed: bool = False) -> None:
        self.t, self.armed = t0, armed
        self.samples: list = []
        self._health: dict = {}
        self.plans = 0   # scanning-sonar sectors the engine set

    def now(self) -> float:
        return self.t

    def poll(self) -> list:
        out, self.samples = self.samples, []
        return out

    def health(self) -> dict:
        return self._health

    def arm(self) -> None:
        self.armed = True

    def disarm(self) -> None:
        self.armed = False

    def send_tau(self, tau: Any) -> None:
        pass

    def set_sonar_scan(self, plan: Any) -> None:
        """A scanning sonar's sector (core.engine.scanning): taken, as the recorded head took
        it; open loop, the head swept what the recording holds."""
        self.plans += 1

    def close(self) -> None:
        pass


#: the estimate's fields a replay compares, and keeps of its tick records' ``estimate``
ESTIMATE_COMPARED = ("x", "psi", "z", "ydot")


def quiet_record(t: float, rec: list, mode: str) -> dict:
    """The compared fields of a quiet tick's record at ``t`` (s) in ``mode`` from what it
    handed out (``rec``: :meth:`_Collect.write_quiet`): the estimate's NaN and infinities
    None, as the record's rule has them (:func:`core.recording.base.estimate_record`)."""
    isfinite = math.isfinite
    x, psi, z, ydot = rec[0], rec[1], rec[2], rec[3]
    return {"t": t, "mode": mode, "tau": rec[5:9],
            "estimate": {"x": x if isfinite(x) else None, "psi": psi if isfinite(psi) else None,
                         "z": z if isfinite(z) else None, "ydot": ydot if isfinite(ydot) else None}}


class _Collect(EngineRecorder):
    """What the replayed engine records, the compared fields only.

    The tick and fix records are kept as the engine hands them over (its values, which it no
    longer changes, and the function that builds the record: :class:`EngineRecorder`) and
    built once the replay is over (:attr:`ticks`, :attr:`fixes`): the same records, built
    outside the engine's loop."""

    def __init__(self) -> None:
        #: (t, parts, to_record) of each Python tick, (ts, recs, mode) of each run of quiet ones
        self._ticks: list[tuple] = []
        self._n = 0                       # the ticks recorded
        self._fixes: list[tuple] = []     # (fix, to_record) of each fix
        self._built: tuple[list[dict], list[dict]] | None = None
        self.modes: list[dict] = []

    def write(self, kind: str, t: float, payload: dict | None = None) -> None:
        # (the ticks and fixes come through write_tick and write_fix, built after the run)
        if kind == "mode":
            self.modes.append({"t": t, **payload})

    def write_tick(self, t: float, parts: tuple, to_record: Callable[..., dict]) -> None:
        self._ticks.append((t, parts, to_record))
        self._n += 1

    def write_quiet(self, ts: np.ndarray, recs: np.ndarray, mode: str) -> None:
        """A run of ticks the engine did quiet (:func:`quiet_ticks_nb`; it records nothing
        then): their times ``ts`` (k,), what each handed out ``recs`` (k, 9: the estimate's x,
        psi, z, ydot, the along-wall speed in force, the thrust sent (4)), their mode."""
        self._ticks.append((ts, recs, mode))
        self._n += len(ts)

    def write_fix(self, fix: Any, to_record: Callable[[Any], dict]) -> None:
        self._fixes.append((fix, to_record))

    @property
    def n_ticks(self) -> int:
        """The ticks recorded so far."""
        return self._n

    def _build(self) -> tuple[list[dict], list[dict]]:
        if self._built is None or len(self._built[0]) != self._n \
                or len(self._built[1]) != len(self._fixes):
            ticks = []
            for t, parts, to_record in self._ticks:
                if type(t) is np.ndarray:   # a run of quiet ticks: (ts, recs, mode)
                    ticks.extend(quiet_record(tq, rec, to_record)
                                 for tq, rec in zip(t.tolist(), parts.tolist()))
                    continue
                rec = to_record(*parts)   # Python floats (NaN None): what the JSON reads back as
                est = rec["estimate"]
                ticks.append({"t": t, "mode": rec["mode"], "tau": rec["tau"], "estimate": None
                              if est is None else {k: est[k] for k in ESTIMATE_COMPARED}})
            fixes = []
            for fix, to_record in self._fixes:
                t, rec = fix.t, to_record(fix)
                fixes.append({k: rec.get(k) for k in ("x", "psi", "accepted", "reason", "inliers")}
                             | {"t": t})
            self._built = (ticks, fixes)
        return self._built

    @property
    def ticks(self) -> list[dict]:
        """The tick records' compared fields: t, mode, estimate (its compared fields,
        :data:`ESTIMATE_COMPARED`), tau."""
        return self._build()[0]

    @property
    def fixes(self) -> list[dict]:
        """The fix records' compared fields: x, psi, accepted, reason, inliers, t."""
        return self._build()[1]


def _run(eng: Any, link: ReplayLink, col: _Collect, inputs: Inputs, apply: Callable,
         progress: Callable[[int, int], None] | None, restored: bool,
         quiet: QuietRuns | None = None) -> tuple[int, int, float]:
    """The engine's loop over the recorded ticks (what ``x_real_time`` times): the commands
    and health before the first tick, the arming of a recording begun armed, then each tick's
    commands and health before it, its link time, armed state and samples, the tick, and
    what came after it. ``quiet``: the runs of ticks the engine's quiet tick may take
    (:class:`QuietRuns`), each run from the engine's kit (``Engine.stretch_kit``) in one
    compiled call (:func:`quiet_ticks_nb`) as far as it goes quiet; a tick it breaks on at
    the 4 Hz link-health check has the check alone in Python (``Engine.stretch_health``,
    against the kit's live arrays) and, when it finds nothing, goes on compiled in the same
    run with the same kit (recorded as the quiet ticks are; a link problem: the tick finished
    in Python, which records it); a tick it breaks on at another stage finished by
    ``Engine.finish_tick`` (which records it), the run's end made into
    the engine's objects (``Engine.end_stretch``) before anything else reads them. Returns
    the ticks done quiet, those done compiled after a health check in Python, and the wall
    time (s) of the first kit and the compiled run's first call, which load the engine's
    compiled quiet tick and the run from numba's cache and check them against today's sources
    (start-up, as the engine's kernels loaded before the loop: not timed)."""
    apply(inputs.first)
    # a recording begun while the core was armed (the console's record key mid-run) holds no
    # arm command: its operator armed it before the first record. Only the operator's arm
    # arms an engine (core.engine, DISARMED), so the replay arms it as the recorded core was.
    # (with the start state restored the engine is already armed as the recorded one was)
    if (not restored and inputs.ticks and inputs.ticks[0].armed and inputs.ticks_rec
            and inputs.ticks_rec[0].get("mode") not in (None, "DISARMED") and not eng.armed):
        eng.command({"op": "arm"})
    tick = eng.tick
    write_tick, tick_record = col.write_tick, eng.tick_record
    ticks = inputs.ticks
    n = len(ticks)
    if quiet is not None:
        ends, spans, ts, recs = quiet.ends, quiet.spans, quiet.ts, quiet.recs
        rows, tau, kit_of = inputs.rows, np.empty(4), eng.stretch_kit
        stretch_health = eng.stretch_health
    done = resumed = i = 0
    warm_s = -1.0
    if progress is not None:   # the frames the recording lacks, up to each tick
        missing = np.cumsum([tk.frames_dropped + tk.frames_skipped + tk.frames_damaged
                             for tk in ticks]).tolist()
    at = PROGRESS_EVERY if progress is not None else n + 1
    while i < n:
        tk = ticks[i]
        if tk.before:
            apply(tk.before)
        link.t, link.armed = tk.t, tk.armed
        if quiet is not None and ends[i] > i:   # a run rows carry: as far as it goes quiet
            w0 = time.perf_counter() if warm_s < 0.0 else 0.0
            eng.recorder = None   # (a stretch is made only without a recorder: its ticks
            try:                  # are recorded here, from what each hands out)
                kit = kit_of()
            finally:
                eng.recorder = col
            if kit is not None:
                if warm_s < 0.0:   # the first kit loads the engine's compiled quiet tick and
                    load_quiet_runs(kit)   # the compiled run (start-up: not the replay's)
                    warm_s = time.perf_counter() - w0
                checked = False   # the next tick had its health check in Python just now
                while True:
                    k, code = quiet_ticks_nb(kit, rows, spans, ts, i, ends[i], tau, recs)
                    if k:
                        col.write_quiet(ts[i:i + k], recs[i:i + k], eng.mode)
                        done += k - checked
                        resumed += checked
                        i += k
                        link.t = ticks[i - 1].t
                    checked = False
                    if code != BREAK_HEALTH:
                        break
                    # the link's health check in Python, against the kit's live arrays
                    # (Engine.stretch_health); nothing found: the tick goes on compiled, the
                    # run again from it with its kit (no end of it, no new kit)
                    link.t = ticks[i].t
                    a, b = spans[i, 0], spans[i, 1]
                    if not stretch_health(rows[a:b], b - a):
                        break   # a link problem: the tick finished in Python (it records it)
                    checked = True
                if code == BREAK_HEALTH:   # (finished by stretch_health)
                    tk = ticks[i]
                    i += 1
                elif code:   # the tick it broke on, finished by Python (which records it)
                    tk = ticks[i]
                    link.t = tk.t
                    n_rec = col.n_ticks
                    eng.finish_tick(code, rows[spans[i, 0]:spans[i, 1]], spans[i, 1] - spans[i, 0])
                    if col.n_ticks == n_rec:   # or it went on compiled after its health check
                        resumed += 1
                        write_tick(tk.t, (eng.mode, eng._tick_samples, eng.estimate,
                                          eng.tau.tolist(), eng.errors), tick_record)
                    i += 1
                else:      # the run's end: the engine's objects as its last tick left them
                    tk = ticks[i - 1]   # (a Python tick next, with nothing before it, ends it)
                    if tk.after or i == n or ticks[i].rows is not None or ticks[i].before:
                        eng.end_stretch()
                if tk.after:
                    apply(tk.after)
                if i >= at:
                    progress(i, missing[i - 1])
                    at = (i // PROGRESS_EVERY + 1) * PROGRESS_EVERY
                continue
        # (the recording's own list: the engine reads a poll's samples, never changes them)
        link.samples = tk.samples
        tick()
        if tk.after:
            apply(tk.after)
        i += 1
        if i >= at:
            progress(i, missing[i - 1])
            at = (i // PROGRESS_EVERY + 1) * PROGRESS_EVERY
    if progress is not None:
        progress(n, missing[-1] if n else 0)
    return done, resumed, max(warm_s, 0.0)


@dataclass
class QuietRuns:
    """Where a replay's ticks may go quiet (:func:`quiet_runs`): ``ends[i]`` the end
    (exclusive) of the run of ticks from tick i that rows carry (i: none), with no commands
    or health between them and one armed state; ``spans`` (n, 2) each tick's part of the
    inputs' rows; ``ts`` (n,) the ticks' times, s; ``recs`` (n, 9) what each quiet tick
    hands out (written by :func:`quiet_ticks_nb`)."""

    ends: np.ndarray
    spans: np.ndarray
    ts: np.ndarray
    recs: np.ndarray


def quiet_runs(inputs: Inputs) -> QuietRuns:
    """The runs of :class:`QuietRuns` of ``inputs`` (its rows made if not yet:
    :func:`tick_rows`). A run stops after a tick with commands or health after it, before one
    with any before it, one rows do not carry, or a change of the link's armed state."""
    if inputs.rows is None:
        inputs.rows, inputs.row_spans = tick_rows(inputs.ticks)
    ticks, n = inputs.ticks, len(inputs.ticks)
    ends = np.zeros(n, dtype=np.int64)
    for i in range(n - 1, -1, -1):
        tk = ticks[i]
        if tk.rows is None:
            ends[i] = i
        elif tk.after or i + 1 == n:
            ends[i] = i + 1
        else:
            nx = ticks[i + 1]
            ends[i] = ends[i + 1] if (nx.rows is not None and not nx.before
                                      and nx.armed == tk.armed) else i + 1
    ts = np.array([tk.t for tk in ticks], dtype=np.float64)
    return QuietRuns(ends, inputs.row_spans, ts, np.zeros((n, 9)))


def load_quiet_runs(kit: tuple) -> None:
    """Load :func:`quiet_ticks_nb` for the engine's ``kit`` (its compiled code, from numba's
    cache or compiled) by a call that runs no tick: the replay's start-up, not its timed run.
    (A stale cache of it, one of its callees' files changed since, is cleared once a process
    at import: core.jitcache.)"""
    quiet_ticks_nb(kit, np.zeros((1, ROW_COLUMNS)), np.zeros((1, 2), dtype=np.int64),
                   np.zeros(1), 0, 0, np.zeros(4), np.zeros((1, 9)))


@njit(cache=True)
def quiet_ticks_nb(kit, rows: np.ndarray, spans: np.ndarray, ts: np.ndarray, i: int, j: int,
                   tau: np.ndarray, recs: np.ndarray) -> tuple:
    """The engine's quiet ticks i .. j-1 (:func:`core.engine.stretch.quiet_tick_nb`, each from
    its rows ``rows[spans[k, 0]:spans[k, 1]]`` at ``ts[k]`` s, what it hands out into
    ``recs[k]``) in order, until one breaks. Returns (the ticks done quiet, the code of the
    one it broke on or 0)."""
    for k in range(i, j):
        a, b = spans[k, 0], spans[k, 1]
        code = quiet_tick_nb(kit, rows[a:b], b - a, ts[k], tau, recs[k])
        if code != 0:
            return k - i, code
    return j - i, 0


#: whether a replay uses the engine's quiet tick: ``quiet`` if given, else the environment's
#: (the stretch's one switch, core.engine.stretch.stretch_enabled)
quiet_enabled = stretch_enabled


def parse_sets(items: list[str]) -> dict:
    """``KEY=VALUE`` strings as a dict (numbers as float, true/false as bool)."""
    out = {}
    for it in items:
        key, sep, val = it.partition("=")
        if not sep or not key.strip():
            raise ReplayError(f"--set {it!r}: expected KEY=VALUE")
        v: Any = val.strip()
        if v.lower() in ("true", "false"):
            v = v.lower() == "true"
        else:
            try:
                v = float(v)
            except ValueError:
                pass
        out[key.strip()] = v
    return out


#: ``--set scan.KEY=VALUE``: a scanning sonar's setting (core.detect.scan.ScanConfig)
SCAN_PREFIX = "scan."


def scan_settings(values: dict, scan: Any = None) -> Any:
    """``scan`` (a :class:`core.detect.scan.ScanConfig`; None: the default) with the
    ``scan.KEY`` values over it, validated by ScanConfig (ReplayError naming the key)."""
    import dataclasses
    from core.detect.scan import ScanConfig
    fields_ = {f.name: str(f.type) for f in dataclasses.fields(ScanConfig)}
    kw = {}
    for key, v in values.items():
        name = key[len(SCAN_PREFIX):]
        if name not in fields_:
            raise ReplayError(f"--set {key}: no such scan setting (one of {', '.join(sorted(fields_))})")
        if "int" in fields_[name] and isinstance(v, float) and v.is_integer():
            v = int(v)
        kw[name] = v
    try:
        return dataclasses.replace(scan if scan is not None else ScanConfig(), **kw)
    except (ValueError, TypeError) as exc:
        raise ReplayError(f"--set: {exc}") from None


def _with_scan(cfg: Any, values: dict) -> Any:
    """``cfg`` with its scan settings changed (``scan.KEY`` keys)."""
    import dataclasses
    return dataclasses.replace(cfg, scan=scan_settings(values, cfg.scan))


def alternatives_as_compared(detector: Any, recorded: bool) -> None:
    """Run the ``detector``'s alternative fits (``compare_fits``: ``WallFix.alternatives``,
    the console's overlay) only where the replay's fixes need them to stay the recorded
    engine's: never while RANSAC drives the fix (its draws are then the driving fit's, and
    least squares and the Hough transform draw nothing and change nothing a replay
    compares: x, psi, accepted, reason, inliers, nor any later fix); as the recorded
    engine ran them (``recorded``) while another fit drives, so that RANSAC, run then as an
    alternative, draws from its generator as the recorded one did and a later switch back
    to it starts from the same state."""
    detector.compare_fits = recorded and detector.config.fit != "ransac"


def replay(inputs: Inputs, overrides: dict | None = None,
           progress: Callable[[int, int], None] | None = None, jobs: int | None = None,
           quiet: bool | None = None, alternatives: bool | None = None) -> dict:
    """Run the engine on ``inputs`` with ``overrides``; the report (module docstring).
    ``progress(ticks, frames_missing)`` every :data:`PROGRESS_EVERY` ticks and at the end:
    the ticks replayed so far, and the sonar frames among them the recording lacks (dropped,
    skipped or damaged: the replay cannot be exact on them). ``jobs``: 1 detects every
    frame in this process; None or 2: the first half of each frame's detection runs ahead
    in the second process ``inputs.ahead`` when :func:`load_inputs` forked one
    (:mod:`tools.replay_ahead`; the same report either way). ``quiet`` (default: unless
    ``SONARSERVO_STRETCH=0``, :func:`quiet_enabled`): the runs of ticks whose samples rows
    carry go through the engine's compiled quiet tick (:func:`_run`; the same report either
    way; ``quiet_ticks`` counts the ticks done compiled all through,
    ``quiet_after_health_check`` those done compiled after their health check in Python).
    ``alternatives`` (default False): True runs the alternative fits as the recorded engine
    did; False only where the fixes need them (:func:`alternatives_as_compared`; the same
    report either way: the replay's fix records keep no alternatives)."""
    from core.engine import Engine
    overrides = dict(overrides or {})
    scan_over = {k: overrides.pop(k) for k in [k for k in overrides if k.startswith(SCAN_PREFIX)]}
    cfg = codec.config_from_json(inputs.config["engine"])
    if scan_over:
        cfg = _with_scan(cfg, scan_over)
    link = ReplayLink(inputs.t0, bool(inputs.ticks[0].armed) if inputs.ticks else False)
    col = _Collect()
    eng = Engine(link, cfg, recorder=col)
    # the recorded engine's whole state at the start (core.engine.state): a recording begun in
    # mid-session goes on from where it began; without one (an older recording) the engine
    # starts from the configuration, with the parameters in force at the start
    restored, state_error = False, None
    if inputs.state is not None:
        from core.engine.state import EngineState, StateError, restore
        try:   # checked whole before anything is set: on a refusal the engine is as built
            restore(eng, EngineState.from_json(inputs.state, "/sonarservo/state"))
            restored = True
        except StateError as exc:   # another software's state: said, replayed as an older file
            state_error = str(exc)
    if scan_over and restored:   # the start state holds the per-beam update's own figures
        eng.scan_reconfigure()
    if overrides:
        ack = eng.command({"op": "set", "values": overrides})
        if not ack.get("ok"):
            raise ReplayError(f"--set: {ack.get('error')}")
    tmp = tempfile.TemporaryDirectory(prefix="sonarservo-replay-")
    # the alternative fits are display only and not compared: not run while RANSAC drives
    compare_fits = eng.detector.compare_fits   # (the recorded engine's)
    if not alternatives:
        alternatives_as_compared(eng.detector, compare_fits)
    else:
        compare_fits = None   # (run as recorded, never changed)

    def apply(events: list) -> None:
        for kind, v in events:
            if kind == "health":
                link._health = v
                continue
            cmd = v
            if isinstance(cmd, dict) and cmd.get("op") == "set" and overrides:
                cmd = dict(cmd)
                if "values" in cmd:
                    cmd["values"] = {k: x for k, x in cmd["values"].items() if k not in overrides}
                    if not cmd["values"]:
                        continue
                elif cmd.get("key") in overrides:
                    continue
            if isinstance(cmd, dict) and cmd.get("op") == "save_defaults":
                cmd = {**cmd, "path": str(Path(tmp.name) / "defaults.toml")}
            eng.command(cmd)
            if compare_fits is not None:   # (a command may have set the fit)
                alternatives_as_compared(eng.detector, compare_fits)

    # the engine's compiled kernels loaded before the replay is timed (start-up, not the
    # replay: as a real-time loop and `sonarservo run` load them before their first tick)
    warm_engine(eng)
    ahead = inputs.ahead if (jobs is None or jobs > 1) and inputs.ahead is not None \
        and inputs.ahead.alive else None
    if ahead is not None:   # the first half of each frame's detection in the second process
        ahead.start(eng.detector, eng.config.mount)
        eng.detector.ahead = ahead
    runs = None
    if hasattr(eng, "stretch_kit"):
        eng.stretch_on = quiet_enabled(quiet)   # (the engine's own switch, as the replay's)
        if eng.stretch_on:
            with gc_paused():   # (outside the timed loop)
                runs = quiet_runs(inputs)
    try:
        w0 = time.perf_counter()
        n_quiet, n_resumed, warm_s = _run(eng, link, col, inputs, apply, progress, restored, runs)
        wall = time.perf_counter() - w0 - warm_s
    finally:
        if ahead is not None:
            ahead.finish()
            eng.detector.ahead = None
    tmp.cleanup()
    dropped = sum(tk.frames_dropped for tk in inputs.ticks)
    skipped = sum(tk.frames_skipped for tk in inputs.ticks)
    damaged = sum(tk.frames_damaged for tk in inputs.ticks)
    samples_damaged = sum(tk.samples_damaged for tk in inputs.ticks)
    span = inputs.ticks[-1].t - inputs.ticks[0].t if len(inputs.ticks) > 1 else 0.0
    recorded, replayed = inputs.ticks_rec[:len(col.ticks)], col.ticks
    unpaired = 0
    if inputs.damage:   # a poll or a tick record lost with a damaged part: pair the ticks by time
        by_t = {r.get("t"): r for r in inputs.ticks_rec}
        pairs = [(by_t[c["t"]], c) for c in col.ticks if c["t"] in by_t]
        unpaired = len(col.ticks) + len(inputs.ticks_rec) - 2 * len(pairs)
        recorded, replayed = [a for a, _ in pairs], [b for _, b in pairs]
    with gc_paused():
        rep = compare(recorded, replayed, inputs.fixes_rec, col.fixes)
    if unpaired:
        rep["exact"] = False
    rep.update({"set": overrides, "state_restored": restored, "state_error": state_error,
                "ticks": len(col.ticks), "recorded_s": span, "replay_wall_s": wall,
                "x_real_time": span / wall if wall > 0 else None, "frames_dropped": dropped,
                "frames_skipped": skipped, "frames_damaged": damaged,
                "samples_damaged": samples_damaged, "damage": list(inputs.damage),
                "cut": inputs.cut, "jobs": 2 if ahead is not None else 1,
                "frames_detected_ahead": ahead.taken if ahead is not None else 0,
                "quiet": runs is not None, "quiet_ticks": n_quiet,
                "quiet_after_health_check": n_resumed})
    rep["ticks_unpaired"] = unpaired   # ticks recorded or replayed with no counterpart (damage)
    rep["series"] = {"recorded": recorded, "replayed": replayed,
                     "fixes_recorded": inputs.fixes_rec, "fixes_replayed": col.fixes}
    return rep


def _tick_values(t: dict) -> dict:
    est = t.get("estimate") or {}
    tau = t.get("tau") or [None] * 4
    return {"x": est.get("x"), "psi": est.get("psi"), "z": est.get("z"), "ydot": est.get("ydot"),
            "tau_X": tau[0], "tau_Y": tau[1], "tau_Z": tau[2], "tau_N": tau[3]}


def _stats(pairs: list[tuple[Any, Any]]) -> dict:
    """Max and RMS of replayed - recorded where both have a value (None where neither pair
    has both: ``max`` and ``rms`` are then None), the pairs compared and identical, and those
    with a value only in the recording (``recorded_only``) or only in the replay."""
    return _column_stats(_objects([a for a, _ in pairs]), _objects([b for _, b in pairs]))


def _objects(values: list) -> np.ndarray:
    """``values`` as an object array, shape (n,), each value as it is."""
    return np.fromiter(values, dtype=object, count=len(values))


def _column_stats(a: np.ndarray, b: np.ndarray) -> dict:
    """:func:`_stats` of the pairs ``zip(a, b)``, a quantity's column in each (object arrays,
    shape (n,): floats and None), in bulk: the same figures bit for bit (each difference the
    one float subtraction, the max and RMS of the same array)."""
    a_none, b_none = np.equal(a, None), np.equal(b, None)
    both = ~(a_none | b_none)
    rec_only = int(np.count_nonzero(~a_none & b_none))
    rep_only = int(np.count_nonzero(a_none & ~b_none))
    av, bv = a[both].astype(float), b[both].astype(float)
    equal = int(np.count_nonzero(a_none & b_none)) + int(np.count_nonzero(av == bv))
    with np.errstate(invalid="ignore", over="ignore"):   # inf - inf: NaN, as Python's float says
        arr = np.abs(bv - av)
    return {"max": float(arr.max()) if arr.size else None,
            "rms": float(np.sqrt(np.mean(arr ** 2))) if arr.size else None,
            "compared": int(a.shape[0]), "identical": equal, "both": int(arr.size),
            "recorded_only": rec_only, "replayed_only": rep_only,
            "one_missing": rec_only + rep_only}


_NO_ESTIMATE: dict = {}
_NO_TAU = (None,) * 4


def _tick_columns(ticks: list[dict]) -> list[np.ndarray]:
    """The compared quantities (:data:`QUANTITIES`, the first 8: :func:`_tick_values`) of
    the ticks, a column each: object arrays, shape (n,), a float or None each."""
    rows = []
    for t in ticks:
        est = t.get("estimate") or _NO_ESTIMATE
        tau = t.get("tau") or _NO_TAU
        rows.append((est.get("x"), est.get("psi"), est.get("z"), est.get("ydot"),
                     tau[0], tau[1], tau[2], tau[3]))
    return [_objects(list(col)) for col in zip(*rows)] if rows else [_objects([])] * 8


def _fix_counts(fixes: list[dict]) -> dict:
    acc = sum(1 for f in fixes if f.get("accepted"))
    return {"total": len(fixes), "accepted": acc, "rejected": len(fixes) - acc}


def compare(rec_ticks: list[dict], rep_ticks: list[dict], rec_fixes: list[dict], rep_fixes: list[dict]) -> dict:
    """Recorded against replayed: per-quantity max/RMS differences, mode and fix changes
    (the ticks paired in order, as far as the shorter goes; each quantity a column compared
    in bulk: :func:`_column_stats`)."""
    diffs = {}
    n = min(len(rec_ticks), len(rep_ticks))
    rv, pv = _tick_columns(rec_ticks[:n]), _tick_columns(rep_ticks[:n])
    for i, q in enumerate(QUANTITIES[:8]):
        diffs[q] = _column_stats(rv[i], pv[i])
    by_t = {f["t"]: f for f in rep_fixes}
    pairs = [(f, by_t.get(f["t"])) for f in rec_fixes]
    diffs["fix_x"] = _stats([(a.get("x"), b.get("x")) for a, b in pairs if b is not None])
    diffs["fix_psi"] = _stats([(a.get("psi"), b.get("psi")) for a, b in pairs if b is not None])
    changed = sum(1 for a, b in pairs if b is None or (a.get("accepted"), a.get("x"), a.get("psi"), a.get("reason"))
                  != (b.get("accepted"), b.get("x"), b.get("psi"), b.get("reason")))
    modes = sum(1 for a, b in zip(rec_ticks, rep_ticks) if a.get("mode") != b.get("mode"))
    exact = (changed == 0 and modes == 0 and len(rec_fixes) == len(rep_fixes)
             and all(s["identical"] == s["compared"] for s in diffs.values()))
    return {"exact": exact, "differences": diffs, "ticks_mode_differs": modes,
            "fixes": {"recorded": _fix_counts(rec_fixes), "replayed": _fix_counts(rep_fixes),
                      "changed": changed}}


# ---------------------------------------------------------------------------- outputs
def write_csv(path: str, rep: dict) -> None:
    rec, rp = rep["series"]["recorded"], rep["series"]["replayed"]
    cols = QUANTITIES[:8]
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "mode_recorded", "mode_replayed"] + [f"{q}_{s}" for q in cols for s in ("recorded", "replayed")])
        for a, b in zip(rec, rp):
            va, vb = _tick_values(a), _tick_values(b)
            w.writerow([a["t"], a.get("mode"), b.get("mode")] + [x for q in cols for x in (va[q], vb[q])])


def set_text(overrides: dict) -> str:
    """``--set kx=0.8, x_d=3``, or ``as recorded`` with no --set (the plot's title)."""
    if not overrides:
        return "as recorded"
    return "--set " + ", ".join(f"{k}={v:g}" if isinstance(v, (int, float)) else f"{k}={v}"
                                for k, v in overrides.items())


def write_plot(path: str, rep: dict) -> None:
    """PNG: estimate x, psi (deg), z, ydot and tau, recorded against replayed, and the fixes."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rec, rp = rep["series"]["recorded"], rep["series"]["replayed"]
    t = np.array([r["t"] for r in rec])
    fig, axes = plt.subplots(5, 1, figsize=(10, 12), sharex=True)

    def col(ticks, q, scale=1.0):
        return np.array([np.nan if _tick_values(r)[q] is None else _tick_values(r)[q] * scale for r in ticks])
    for ax, (q, label, scale) in zip(axes[:4], (("x", "x, m", 1.0), ("psi", "psi, deg", 180 / math.pi),
                                                ("z", "z, m", 1.0), ("ydot", "ydot, m/s", 1.0))):
        ax.plot(t, col(rec, q, scale), label="recorded", lw=1.5)
        ax.plot(t[:len(rp)], col(rp, q, scale), "--", label="replayed", lw=1.0)
        ax.set_ylabel(label)
    for name, fixes, mk in (("recorded", rep["series"]["fixes_recorded"], "o"),
                            ("replayed", rep["series"]["fixes_replayed"], "x")):
        ok = [(f["t"], f["x"]) for f in fixes if f.get("accepted") and f.get("x") is not None]
        if ok:
            axes[0].plot(*zip(*ok), mk, ms=4, label=f"fixes {name}", alpha=0.7)
    axes[0].legend(loc="best", fontsize=8)
    for i, q in enumerate(("tau_X", "tau_Y", "tau_Z", "tau_N")):
        axes[4].plot(t, col(rec, q), color=f"C{i}", lw=1.5, label=f"{q} recorded")
        axes[4].plot(t[:len(rp)], col(rp, q), "--", color=f"C{i}", lw=1.0)
    axes[4].set_ylabel("tau, N / N m")
    axes[4].set_xlabel("t, s")
    axes[4].legend(loc="best", fontsize=7, ncol=4)
    fx = rep["fixes"]
    fig.suptitle(f"replay{' (exact)' if rep['exact'] else ''}, {set_text(rep['set'])}: fixes accepted "
                 f"{fx['recorded']['accepted']} -> {fx['replayed']['accepted']}")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _difference_text(q: str, s: dict) -> str:
    """One quantity's line: max and RMS where both have a value; "no estimate" (fix, value)
    where the replay or the recording had none (never a max 0 that reads as agreement)."""
    what = "fix position" if q.startswith("fix_") else ("value" if q.startswith("tau_") else "estimate")
    n, same = s["compared"], f"({s['identical']}/{s['compared']} identical)"
    rec_only, rep_only = s.get("recorded_only", 0), s.get("replayed_only", 0)
    if not s.get("both", n) and n:
        if rec_only and not rep_only:
            return f"no {what} in the replay (the recording had one on {rec_only} of {n}) {same}"
        if rep_only and not rec_only:
            return f"no {what} in the recording (the replay had one on {rep_only} of {n}) {same}"
        return f"no {what} in either on {n - rec_only - rep_only} of {n}, in one only on " \
               f"{rec_only + rep_only} {same}"
    text = f"max {s['max'] or 0.0:.3g}  rms {s['rms'] or 0.0:.3g}  {same}"
    if rec_only:
        text += f"; no {what} in the replay on {rec_only}"
    if rep_only:
        text += f"; no {what} in the recording on {rep_only}"
    return text


def format_report(rep: dict) -> str:
    fx = rep["fixes"]
    lines = [f"{'re-ran closed loop' if rep.get('closed_loop') else 'replayed'} {rep['ticks']} ticks ({rep['recorded_s']:.1f} s) in {rep['replay_wall_s']:.2f} s "
             f"({rep['x_real_time'] or 0:.0f}x real time){': exact' if rep['exact'] else ''}"
             + (" (from the recorded engine's state at the start)" if rep.get("state_restored") else ""),
             f"fixes accepted/rejected: recorded {fx['recorded']['accepted']}/{fx['recorded']['rejected']}, "
             f"replayed {fx['replayed']['accepted']}/{fx['replayed']['rejected']}, changed {fx['changed']}",
             f"ticks whose mode differs: {rep['ticks_mode_differs']}"]
    for q, s in rep["differences"].items():
        lines.append(f"  {q:<8} {_difference_text(q, s)}")
    if rep.get("state_error"):
        lines.append(f"the recording's start state not restored ({rep['state_error']}): replayed "
                     "from its configuration, approximate for a recording begun in mid-session")
    if rep["frames_dropped"] or rep["frames_skipped"]:
        lines.append(f"frames not in the recording: {rep['frames_dropped']} dropped, {rep['frames_skipped']} "
                     f"skipped: the replay cannot be exact on them")
    if rep.get("frames_damaged") or rep.get("samples_damaged"):
        nf, ns = rep["frames_damaged"], rep["samples_damaged"]
        lines.append(f"damaged in the recording: {nf} sonar frame{'s' * (nf != 1)} and {ns} other "
                     f"sample{'s' * (ns != 1)} skipped, as the device not delivering them would be: "
                     "the replay cannot be exact on them")
    if rep.get("ticks_unpaired"):
        lines.append(f"ticks with no counterpart (their poll or tick record lost with a damaged part): "
                     f"{rep['ticks_unpaired']}; the rest compared by time")
    damage = rep.get("damage") or []
    for d in damage[:DAMAGE_SHOWN]:
        lines.append(f"  damaged: {d}")
    if len(damage) > DAMAGE_SHOWN:
        lines.append(f"  ... and {len(damage) - DAMAGE_SHOWN} more damaged records (--json lists them all)")
    if rep["cut"]:
        lines.append(f"recording: {rep['cut']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None, closed_loop: Any = None) -> int:
    """``sonarservo replay``; ``closed_loop(path, overrides) -> report`` runs ``--closed-loop``
    (:func:`tools.closed_loop.closed_loop`, passed in by :mod:`sonarservo.cli`: it imports this
    module, so this one does not import it back)."""
    from core.validate import OptionParser, option
    ap = OptionParser(prog="sonarservo replay", description=__doc__.split("\n\n")[0])
    ap.add_argument("recording", help="an MCAP recording (--record X.mcap)")
    ap.add_argument("--closed-loop", action="store_true",
                    help="a simulator recording: re-run its scenario and seed closed loop with the "
                         "--set changes (the thrust moves the simulated vehicle) and compare")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a setpoint, gain or detector setting changed from the start, or a scanning "
                         "sonar's as scan.KEY (repeatable)")
    ap.add_argument("--json", metavar="PATH|-", help="the report as JSON ('-' = stdout)")
    ap.add_argument("--csv", metavar="PATH", help="recorded and replayed per tick as CSV")
    ap.add_argument("--plot", metavar="PATH.png", help="recorded against replayed as a PNG")
    ap.add_argument("--jobs", type=option(int, 1, 2), default=None, metavar="1|2",
                    help="2: the first half of each frame's detection run ahead in a second "
                         "process (tools/replay_ahead.py), 1: all in one; default 2 with two "
                         "cores (the same report either way)")
    try:
        args = ap.parse_args(argv)
    except SystemExit as e:   # -h, or a bad option: its one-line error printed
        return int(e.code or 0)
    try:
        from core.validate import writable_file
        for flag_, p in (("--json", args.json), ("--csv", args.csv), ("--plot", args.plot)):
            if p is not None and p != "-":
                writable_file(flag_, p)
        if args.closed_loop:
            if closed_loop is None:
                raise ReplayError("--closed-loop needs the simulator: run it as `sonarservo replay`")
            rep = closed_loop(args.recording, parse_sets(args.set))
        else:
            from tools.replay_ahead import default_jobs
            jobs = default_jobs() if args.jobs is None else args.jobs
            inputs = load_inputs(args.recording, jobs=jobs)
            # the recording's messages and samples live as long as this process: out of the
            # garbage collector's sight (gc.freeze), its collections during the replay no longer
            # walk them all (they hold no cycles; reference counting still frees them)
            gc.freeze()
            if len(inputs.ticks) < PROGRESS_MIN_TICKS:   # quick: no progress to say
                rep = replay(inputs, parse_sets(args.set), jobs=jobs)
            else:   # (the bar's rich imported only here: 0.1-0.2 s of a short replay's start-up)
                from sim.experiments.progress import CommandProgress
                with CommandProgress("sonarservo replay", len(inputs.ticks), "ticks",
                                     failures="frames missing") as bar:
                    rep = replay(inputs, parse_sets(args.set),
                                 lambda n, missing: bar.advance(n - bar.done, missing - bar.failed),
                                 jobs=jobs)
    except (ReplayError, ValueError) as exc:
        print(f"sonarservo replay: {exc}", file=sys.stderr)
        return 2
    wrote = []
    if args.csv:
        write_csv(args.csv, rep)
        wrote.append(f"{args.csv} (recorded and replayed per tick)")
    if args.plot:
        write_plot(args.plot, rep)
        wrote.append(f"{args.plot} (recorded against replayed)")
    out = {k: v for k, v in rep.items() if k != "series"}
    if args.json == "-":
        print(json.dumps(jsonable(out), indent=1))
        if rep.get("damage"):   # stdout is the JSON: the damage said where a reader sees it too
            nd, nf = len(rep["damage"]), rep.get("frames_damaged", 0)
            print(f"sonarservo replay: {args.recording}: {nd} damaged part{'s' * (nd != 1)} read past, "
                  f"{nf} frame{'s' * (nf != 1)} skipped (the report's 'damage' lists them)", file=sys.stderr)
    else:
        print(format_report(rep))
        if args.json:
            with open(args.json, "w", encoding="utf-8") as fh:
                json.dump(jsonable(out), fh, indent=1)
            wrote.append(f"{args.json} (the report as JSON)")
    if wrote:   # stdout may be the JSON: then the files are said on stderr
        print(f"wrote {', '.join(wrote)}", file=sys.stderr if args.json == "-" else sys.stdout)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
