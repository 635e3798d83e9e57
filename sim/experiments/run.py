"""``sonarservo run`` (a simulated experiment): a scenario headless, in lockstep simulation, scored on the TRUE state.

    sonarservo run SCENARIO [--seed N] [--duration S] [--json PATH|-] [--csv PATH]
                            [--record PATH.mcap] [--record-frames N]

SCENARIO is a built-in name (``paper-calm``, ``paper-waves``, ... :data:`sim.scenario.BUILTINS`; -h lists them) or a TOML file
(:mod:`sim.scenario`). The engine is armed at t = 0 and runs at its control rate; the
simulator advances one control period per tick. Metrics use the simulator's true state (not
the estimate) from ``settle_s`` on: errors of the sonar-to-wall distance x, the wall-relative
yaw psi, the depth z of CO, and the along-wall velocity of the sonar point (1 s moving
averages for ``eydot``), each against the setpoint in force at that time; along the wall that
is what the engine steered to (its ``Engine.ydot_d_in_force``: 0 while WALL END holds at a wall's end,
in TOO NEAR and station keeping, WALL END's own approach speed; ``ydot_d`` when it holds
nothing), the CSV's last column ``ydot_d_in_force``. ``second_lines`` counts the further lines
the detector reported (:attr:`core.detect.WallFix.others`, every frame) and
``false_second_lines`` those that are no wall of the world (:func:`sim.truth.false_second_lines`;
the first ten in ``false_second_line_examples``).

A scenario with ``[ident]`` is an identification run, scored as one (``scored_as``
"identification", :func:`ident_figures` in ``ident``: the time flown, the excursions, the depth
held, the fit of :mod:`tools.identify` on the run's ticks against the true vehicle) with the wall
errors null; the text summary says so.

In a world of several walls (a tank) the state is scored against the wall the vehicle
faces most squarely (:meth:`sim.world.World.facing_wall`), and the run is cut into straight
segments at each CORNER: each segment is scored from ``settle_s`` (the first) or
``corner_settle_s`` after the turn (the others) to the next corner (``segments``); the
run's metrics are those over all scored stretches. ``closest_wall_m`` is the sonar point's
closest approach to any wall face; ``fix_error_max_m`` / ``fix_error_max_deg`` compare every
applied fix with the truth at its capture time (against the wall it matches best).

Walls and posts are solid (:mod:`sim.simulator`, docs/SIMULATOR.md "Contact"): ``collisions``
counts the hull's contact events, ``deepest_penetration_m`` is the deepest overlap before the
contact was resolved, ``contacts`` lists the first few (time, obstacle, depth); a run with any
contact is ``failed`` (``failure`` says why) and ``sonarservo run`` exits with status 1.
A scenario's ``[[faults]]`` (:mod:`sim.faults`) are applied on the simulation clock; the
injector's counters are in ``faults``.

``--record X.mcap`` writes the MCAP trial recording (:mod:`core.recording`: every input as
received, every output and command; it opens in Foxglove as it is and ``sonarservo replay``
re-runs it); a name not ending ``.mcap`` is refused with the command meant (its JSON-lines
view is ``sonarservo export X.mcap --jsonl OUT.jsonl``). ``--mcap X.mcap`` is the same
recording (the name older versions used for a Foxglove file).
"""
from __future__ import annotations

import csv
import json
import math
import sys
import time
from collections import Counter
from itertools import compress
from pathlib import Path
from typing import Any

import numpy as np

from core.clock import WARM_PARTS, warm_engine
from core.defaults import apply_defaults, defaults_path, load_defaults
from core.engine import Engine
from core.fossen import wrap
from core.jsonable import jsonable
from core.recording import check_record_path, open_recorder
from core.validate import OptionParser, frame_every, option, writable_file
from sim.scenario import SCENARIO_HELP, ScenarioError, build, load_scenario
from sim.fidelity import add_fidelity_option, check_fidelity
from sim.stretch import StretchStats, run_lockstep
from sim.truth import (LEVER_ARM, false_second_lines, followed_wall, sonar_xy, true_wall_state,
                       true_wall_state_and_sonar, wall_face, wall_states)

#: the per-segment metrics, the same fields as the run's
SEGMENT_FIELDS = ("ex_max_m", "epsi_max_deg", "ez_max_m", "eydot_max_mps", "ex_rms_m",
                  "epsi_rms_deg", "ez_rms_m", "eydot_rms_mps")

#: ticks whose rows are moved into the run's series, and scored on the truth, at once
#: (:func:`score_states`); a stretch (sim.stretch.STRETCH_MAX) ends at the block's end
ROW_BLOCK = 1500
#: the recent ticks whose true states the fix checks look a capture time up in (2 s at 50 Hz)
POSES = 100

#: Longest run ``--duration`` accepts: one simulated day (the series are kept in memory).
MAX_DURATION_S = 86_400.0

CSV_COLUMNS = ("t", "mode", "x_true", "x_est", "x_d", "psi_true_deg", "psi_est_deg", "psi_d_deg",
               "z_true", "z_est", "z_d", "ydot_true", "ydot_est", "ydot_d", "X", "Y", "Z", "N",
               "ydot_d_in_force")

#: the series' columns (:data:`CSV_COLUMNS` without ``mode``) scored on the simulator's state
#: (:func:`score_states`), and those the engine's values fill each tick, in the order a tick
#: gives them (t, x_est, x_d, psi_est, psi_d_deg, z_est, z_d, ydot_est, ydot_d,
#: ydot_d_in_force, then tau's X, Y, Z, N)
TRUTH_COLUMNS = [1, 4, 7, 10]
ENGINE_COLUMNS = [0, 2, 3, 5, 6, 8, 9, 11, 12, 17, 13, 14, 15, 16]


def score_states(S: np.ndarray, world: Any, faces: np.ndarray, normals: np.ndarray,
                 wall_index: dict[int, int], closest: float = math.inf) -> tuple[np.ndarray, float]:
    """The truth of a block of ticks from the simulator's states, and their closest approach.

    Parameters
    ----------
    S : ndarray (m, 12)
        Each tick's (eta, nu) (:attr:`sim.simulator.Simulator.eta`, ``nu``).
    world : sim.world.World
    faces, normals : ndarray (W, 4), (W,)
        The world's walls' :func:`sim.truth.wall_face` rows and normals (rad).
    wall_index : dict
        ``id(wall)`` -> its index in ``world.walls``.
    closest : float
        The closest approach before the block, m.

    Returns
    -------
    truth : ndarray (m, 4)
        Each tick's x_true (m), psi_true_deg, z_true (m), ydot_true (m/s) against the wall
        scored (:func:`sim.truth.followed_wall`): :func:`sim.truth.true_wall_state_and_sonar`'s
        figures to the bit (its compiled :func:`sim.truth.wall_states`, one call a block).
    closest : float
        The least of ``closest`` and the sonar's ``world.clearance`` over the block, m. Each
        wall's clearance is at least its perpendicular distance (``dist``), so only the ticks
        whose nearest wall plane is nearer than the least clearance found so far are evaluated.
    """
    m = S.shape[0]
    dist, along, sonar = wall_states(S, faces, LEVER_ARM)
    if faces.shape[0] == 1:
        w = np.zeros(m, dtype=np.intp)
    else:
        w = np.array([wall_index[id(followed_wall(world, S[i], sonar[i]))] for i in range(m)],
                     dtype=np.intp)
    r = np.arange(m)
    truth = np.empty((m, 4))
    truth[:, 0] = dist[r, w]
    truth[:, 1] = np.degrees(wrap(S[:, 5] - normals[w]))     # math.degrees(wrap(psi - a))
    truth[:, 2] = S[:, 2]
    truth[:, 3] = along[r, w]
    bound = np.abs(dist).min(axis=1) if faces.shape[0] else np.full(m, math.inf)
    near = np.flatnonzero(bound < closest)      # (NaN: never nearer)
    for i in near[np.argsort(bound[near], kind="stable")].tolist():
        if not bound[i] < closest:      # no tick left can come nearer
            break
        c = world.clearance(tuple(sonar[i].tolist()))
        if c < closest:
            closest = c
    return truth, closest


def mode_times(modes: list[str], dt: float) -> dict[str, float]:
    """Each mode's time, s: ``dt`` added once a tick of it, the same float additions as
    ``v = v + dt`` from 0.0 (``np.add.accumulate`` runs them in order), the modes in the order
    first seen."""
    counts = Counter(modes)
    if not counts:
        return {}
    run = np.add.accumulate(np.full(max(counts.values()), float(dt)))
    return {md: float(run[c - 1]) for md, c in counts.items()}


def fraction_in_mode(modes: list[str], keep: np.ndarray, mode: str) -> float:
    """The fraction of the ticks kept (``keep``, bool (len(modes),), at least one) spent in
    ``mode``: ``np.mean`` of their booleans (the count over the number, one division)."""
    kept = list(compress(modes, keep.tolist()))
    return kept.count(mode) / len(kept)


def _moving_average(a: np.ndarray, n: int) -> np.ndarray:
    if len(a) < n:
        return np.array([a.mean()]) if len(a) else a
    c = np.cumsum(np.insert(a, 0, 0.0))
    return (c[n:] - c[:-n]) / n


def _scenario_source(sc: Any, seed: int) -> dict:
    """A recording's source: the scenario's name, file and TOML text, and the seed."""
    from sim.scenario import BUILTINS
    text = BUILTINS.get(sc.name) if str(sc.source).startswith("built-in") else None
    if text is None:
        try:
            text = Path(sc.source).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError):
            text = None
    return {"scenario": sc.name, "file": sc.source, "text": text, "seed": seed}


def run_scenario(scenario: Any, seed: int | None = None, duration: float | None = None,
                 record: str | None = None, keep_series: bool = True,
                 defaults_file: str | None = None, record_frames: int | None = None,
                 fidelity: str = "image", stretch: bool | None = None) -> dict:
    """Run one scenario in lockstep and score it.

    ``fidelity``: the simulated sonar's (``--fidelity``; :mod:`sim.sonar.fixlevel`): "image"
    (default) renders every frame and the engine detects the wall in it; "fix" draws what
    the detector would have found from the error statistics measured on the image path
    (faster; no images, so no recording). The summary says which (``fidelity``).

    ``defaults_file``: an operator defaults file (:mod:`core.defaults`) whose setpoint, gains
    and detector values override the scenario's; the summary names it (``defaults_file``).
    ``record``: the MCAP trial recording (``PATH.mcap``, :func:`core.recording.open_recorder`).
    ``record_frames``: it keeps every Nth sonar frame (``--record-frames``; None = every
    frame, 0 = none).

    ``stretch``: run the steady ticks between events as compiled stretches
    (:mod:`sim.stretch`; the same results to the bit); None = unless the environment's
    ``SONARSERVO_STRETCH`` is "0". The summary's ``stretch`` says the share of ticks that ran
    in stretches and why the others did not (a timing-like field: it differs between the
    paths, nothing else does).

    Returns
    -------
    dict
        ``summary`` (the JSON metrics) and, if ``keep_series``, ``series`` (an array with
        the :data:`CSV_COLUMNS` except ``mode``, one row per tick) and ``modes``.
    """
    return _run(scenario, seed, duration, record, keep_series, defaults_file, record_frames,
                fidelity, stretch)


def _run(scenario: Any, seed: int | None, duration: float | None, record: str | None,
         keep_series: bool, defaults_file: str | None, record_frames: int | None = None,
         fidelity: str = "image", stretch: bool | None = None) -> dict:

    sc = scenario
    seed = sc.seed if seed is None else int(seed)
    dur = sc.duration_s if duration is None else float(duration)
    if not (math.isfinite(dur) and dur > 0):
        raise ValueError(f"--duration: {duration!r} must be a positive number of seconds")
    # a --duration shorter than the scenario's settle time scores the second half of the run
    settle = sc.settle_s if sc.settle_s < dur else 0.5 * dur
    fidelity = check_fidelity(fidelity)
    if fidelity == "fix" and record:
        raise ValueError("--record: a run at --fidelity fix has no sonar images to record "
                         "(replay needs them); record at --fidelity image")
    if record:   # the recorder's child started before the build: its imports beside it
        from core.recording.process import prestart
        prestart()
    simulator, link, cfg = build(sc, seed, fidelity)
    if defaults_file is not None:
        cfg = apply_defaults(cfg, load_defaults(defaults_file), f"defaults file {defaults_file}")
    world = simulator.world
    walls = world.walls

    def wall_of(eta):
        """The wall scored (:func:`sim.truth.followed_wall`)."""
        return followed_wall(world, eta)

    def truth() -> dict:
        x, psi, z, _ = true_wall_state(simulator.eta, simulator.nu, wall_of(simulator.eta))
        return {"x": x, "psi_deg": math.degrees(psi), "z": z}

    rec = open_recorder(record, lossless=True, frame_every=record_frames) if record else None
    engine = Engine(rec.tap(link) if rec is not None else link, cfg, truth=truth, recorder=rec)
    if rec is not None:
        rec.attach(engine, _scenario_source(sc, seed))
        rec.write("header", 0.0, {"scenario": sc.name, "source": sc.source, "seed": seed,
                                  "duration_s": dur, "settle_s": settle})
    ack = engine.command({"op": "arm"})
    if not ack.get("ok"):
        raise RuntimeError(f"could not arm the simulated vehicle: {ack}")
    if sc.ident is not None:  # an identification trial: IDENT flies the plan (cfg.ident)
        ack = engine.command({"op": "ident"})
        if not ack.get("ok"):
            raise RuntimeError(f"the identification manoeuvre was refused: {ack.get('error')}")
    n = int(round(dur * cfg.control_rate_hz))
    rows = np.empty((n, len(CSV_COLUMNS) - 1))
    # each tick's record, one after another in ``block`` (plain floats, list extends): its
    # engine values (ENGINE_COLUMNS, est.psi in rad) and its simulator state (eta, nu).
    # settle_records() moves the records into numpy at once (the engine values into ``rows``,
    # the states and times into the ring below); they are scored on the truth a block of
    # ticks at a time (flush_rows: one compiled call a block, not one a tick)
    block: list[float] = []
    n_engine = len(ENGINE_COLUMNS)
    width = n_engine + 12       # a tick's record: the engine values, then the state
    # the ticks' states (eta, nu) and times in a ring of the block's ticks and the POSES before
    # them: ring[b:j] the block's states (scored by flush_rows), ring[j - POSES:j] the recent
    # poses (pose_row); once the block is scored (or, past the series' rows, the ring is
    # full) the last POSES rows are moved to the front (keep_poses). cur: [b, j, the next
    # series row settle_records() fills, the series row the block starts at]
    ring = np.empty((ROW_BLOCK + POSES, 12))
    ring_t = np.empty(ROW_BLOCK + POSES)
    cur = [0, 0, 0, 0]
    x_live = simulator.state_view   # the simulator's state in place: its values taken each tick (tolist)
    faces = np.array([wall_face(w) for w in walls]).reshape(-1, 4)
    normals = np.array([math.radians(w.normal_deg) for w in walls])
    normals_f = normals.tolist()
    wall_index = {id(w): i for i, w in enumerate(walls)}
    modes: list[str] = []
    sat_ticks = 0
    sched = list(sc.schedule)
    k = 0
    closest = [math.inf]
    fix_err = [0.0, 0.0]        # m, deg: worst applied fix against the truth at its capture
    fixes_seen = engine.fixes_accepted
    frames_seen = engine.frame_id
    seconds = {"lines": 0, "false": 0, "examples": []}  # second lines reported, judged on the truth

    # the fix checks, each judged when its tick's block is settled (a block's at once, from
    # the ring: check_fixes): (the check, the fix, the ring's row count at its tick)
    fix_checks: list[tuple] = []

    def pose_row(t_capture: float, j: int) -> int:
        """The ring's row of the tick nearest ``t_capture`` s among the :data:`POSES` before
        row ``j`` (the ticks before a check's own, its own included; the first of equally
        near)."""
        lo = max(0, j - POSES)
        return lo + int(np.argmin(np.abs(ring_t[lo:j] - t_capture)))

    def check_fixes() -> None:
        """The fix checks of the ticks settled, in their order (:func:`check_fix`,
        :func:`check_second_lines`)."""
        for check, fix, j in fix_checks:
            check(fix, j)
        fix_checks.clear()

    def check_second_lines(fix: Any, j: int) -> None:
        """Count the frame's further lines and those that are no wall of the world."""
        if fix is None or not fix.others:
            return
        seconds["lines"] += len(fix.others)
        bad = false_second_lines(fix, ring[pose_row(fix.t, j), 0:6].copy(), world)
        seconds["false"] += len(bad)
        for ln in bad[:max(0, 10 - len(seconds["examples"]))]:
            seconds["examples"].append({"t": fix.t, "x_m": ln.x, "angle_deg": math.degrees(ln.angle),
                                        "corner": list(ln.corner), "inliers": ln.inliers,
                                        "range_median_m": float(np.median(np.hypot(
                                            *fix.points[ln.inlier_mask].T.astype(float))))
                                        if ln.inlier_mask.any() else None})  # fix fidelity: no points

    def check_fix(fix: Any, j: int) -> None:
        """The applied fix against the truth at its capture: the worst errors so far."""
        if fix is None:
            return
        r = pose_row(fix.t, j)
        best = None
        # each wall's true distance from the pose (true_wall_state's, every wall in one call,
        # on the ring's own row: the distances are the pose's alone)
        dist = wall_states(ring[r:r + 1], faces, LEVER_ARM)[0][0].tolist()
        psi = float(ring[r, 5])
        for i in range(len(walls)):
            tx, tpsi = dist[i], wrap(psi - normals_f[i])
            if tx <= 0.0:
                continue
            e = (abs(fix.x - tx), abs(math.degrees(wrap(fix.psi - tpsi))))
            if best is None or e[0] / 0.1 + e[1] / 3.0 < best[0] / 0.1 + best[1] / 3.0:
                best = e
        if best is not None:
            fix_err[0], fix_err[1] = max(fix_err[0], best[0]), max(fix_err[1], best[1])

    injector = link.faults
    mode_changes: list[list] = []   # [t, mode, reason] at each change of mode
    # an identification run: what each tick flew (scored by ident_figures, not on a wall)
    ident_ticks: list[tuple] | None = [] if sc.ident is not None else None

    def settle_records() -> None:
        """The ticks' records since the last settle moved into numpy: their engine values into
        ``rows`` (psi_est in degrees, math.degrees's bits), their states and times into the
        ring's next rows."""
        m = len(block) // width
        if m:
            j, r = cur[1], cur[2]
            A = np.fromiter(block, float, m * width).reshape(m, width)
            rows[r:r + m, ENGINE_COLUMNS] = A[:, 0:n_engine]
            rows[r:r + m, 5] = np.degrees(rows[r:r + m, 5])
            ring[j:j + m] = A[:, n_engine:]
            ring_t[j:j + m] = A[:, 0]
            block.clear()
            cur[1], cur[2] = j + m, r + m

    def flush_rows() -> None:
        """The ticks since the last flush settled, their fixes checked and their truth scored
        from their states (:func:`score_states`, the ring's rows ``b:j``) into their ``rows``."""
        settle_records()
        if fix_checks:
            check_fixes()
        b, j, r, a = cur
        if j > b:
            rows[a:r, TRUTH_COLUMNS], closest[0] = score_states(
                ring[b:j], world, faces, normals, wall_index, closest[0])
        cur[0], cur[3] = j, r

    def keep_poses() -> None:
        """The ring's last :data:`POSES` rows (the recent poses) moved to its front, after its
        block was scored: the next block is written after them."""
        j = cur[1]
        if j > POSES:
            ring[0:POSES] = ring[j - POSES:j]
            ring_t[0:POSES] = ring_t[j - POSES:j]
            cur[0] = cur[1] = POSES

    # the setpoint read last and its values (a frozen Setpoint: read once)
    sp_seen: Any = None
    x_d = psi_d_deg = z_d = ydot_d = math.nan
    mode_seen: str | None = None                      # the mode of mode_changes[-1]
    block_ticks, put = ROW_BLOCK, block.extend

    def on_tick(eng: Any) -> None:
        nonlocal k, sat_ticks, fixes_seen, frames_seen, mode_seen, sp_seen, x_d, psi_d_deg, z_d, ydot_d
        t = eng.t
        if injector is not None:
            injector.on_tick(eng, t)
        while sched and sched[0].t_s <= t + 1e-9 and not (injector is not None
                                                          and injector.commands_blocked(t)):
            item = sched.pop(0)
            a = eng.command({"op": "set", "values": dict(item.values)})
            if not a.get("ok"):
                raise RuntimeError(f"schedule at {item.t_s} s rejected: {a.get('error')}")
        mode = eng.mode
        if k < n:                        # the tick's record (scored with its block, flush_rows)
            est = eng.estimate
            sp = eng.follower.setpoint
            if sp is not sp_seen:
                sp_seen, x_d, psi_d_deg, z_d, ydot_d = sp, sp.x_d, sp.psi_d_deg, sp.z_d, sp.ydot_d
            # along the wall the setpoint in force is what the engine steered to (0 holding
            # at a wall's end or in TOO NEAR, WALL END's approach speed); ydot_d where it
            # holds nothing
            yd_force = eng.ydot_d_in_force
            put((t, est.x, x_d, est.psi, psi_d_deg, est.z, z_d, est.ydot, ydot_d,
                 ydot_d if yd_force is None else yd_force))
            tau = eng.tau.tolist()
            put(tau)
            x_now = x_live.tolist()      # the state (eta, nu)
            put(x_now)
            modes.append(mode)
            if ident_ticks is not None:
                st = eng.ident_status()
                ident_ticks.append((t, mode == "IDENT", st.get("axis") if st else None,
                                    eng.errors.get("e_z") is not None, *tau,
                                    *[x_now[i] for i in (6, 7, 8, 11, 2, 3, 4, 0, 1, 2, 5)],
                                    sp.z_d))
        else:   # a tick past the series' rows (none of the block's): its clearance still counts
            flush_rows()                 # (the block's rows scored first)
            if cur[1] == ROW_BLOCK + POSES:
                keep_poses()
            j = cur[1]
            ring[j] = x_live
            ring_t[j] = t
            cur[0] = cur[1] = j + 1
            eta_now = ring[j, 0:6]
            _, _, _, _, p = true_wall_state_and_sonar(eta_now, ring[j, 6:12], wall_of(eta_now))
            closest[0] = min(closest[0], world.clearance(p))
        if eng.fixes_accepted != fixes_seen:   # (judged with the block: check_fixes)
            fixes_seen = eng.fixes_accepted
            fix_checks.append((check_fix, eng.last_fix, cur[1] + len(block) // width))
        if eng.frame_id != frames_seen:
            frames_seen = eng.frame_id
            # (the frame's fix as judged: after a turn last_fix is re-referenced, its lines gone)
            fix_checks.append((check_second_lines, eng.frame_fix, cur[1] + len(block) // width))
        if mode != mode_seen:
            mode_seen = mode
            mode_changes.append([round(t, 6), mode, eng.mode_reason])
        if True in eng.saturated.tolist() and mode not in ("DISARMED", "FAILSAFE"):
            sat_ticks += 1
        k += 1
        if k - cur[3] == block_ticks and k <= n:
            flush_rows()
            keep_poses()

    period = cfg.period_s

    def stretch_room(eng: Any, sp_out: np.ndarray) -> int:
        """The ticks from now a stretch may run before one of the run's own events (the
        schedule's next item, the block's flush, the series' end, a fault's next change or the
        injector's next command) or 0: each of them the per-tick way (:mod:`sim.stretch`);
        -1 while a fault is on (or its injector's next action is this tick). The setpoint's
        x_d, psi_d_deg, z_d, ydot_d of the stretch's records are written into ``sp_out``."""
        nonlocal sp_seen, x_d, psi_d_deg, z_d, ydot_d
        if ident_ticks is not None or k >= n or eng.mode != mode_seen:
            return 0    # (the mode not yet the run's: its first tick)
        room = min(n - k, block_ticks - (k - cur[3]))   # its last tick flushes the block
        t = eng.t
        if sched:   # the item's tick (the first at t_s or after) and those after it: per-tick
            room = min(room, max(0, int((sched[0].t_s - t) / period) - 1))
        if injector is not None:
            quiet_until = getattr(injector, "quiet_until", None)
            if quiet_until is None:
                return -1
            ahead = int(min(max((quiet_until(t) - t) / period, 0.0), 1e9)) - 1
            if ahead < 1:
                return -1       # (a fault on, or its re-arm window: sim.stretch counts "fault")
            room = min(room, ahead)
        sp = eng.follower.setpoint
        if sp is not sp_seen:
            sp_seen, x_d, psi_d_deg, z_d, ydot_d = sp, sp.x_d, sp.psi_d_deg, sp.z_d, sp.ydot_d
        sp_out[0], sp_out[1], sp_out[2], sp_out[3] = x_d, psi_d_deg, z_d, ydot_d
        return room

    def on_stretch(recs: np.ndarray, fixes: Any = ()) -> None:
        """A stretch's ticks (:data:`sim.stretch.RECORD_COLUMNS`, a row each) taken as
        ``on_tick`` takes each of its ticks: its records moved into numpy as a block (after
        the per-tick ticks' before it, :func:`settle_records`: the same rows and ring rows,
        the same floats, no list made), its fixes' checks, its modes, its count, the block
        flushed where it ends one. ``fixes``: the fixes the stretch took (sim.stretch's
        ``Engine.stretch_fix``), ``(i, fix, fixes_accepted, frame_id)`` with ``i`` the row of
        its tick in ``recs`` and the engine's counts after it, each checked as ``on_tick``
        checks a tick's new fix and frame. A stretch changes no
        mode, saturates no axis, rejects no frame and meets no schedule item or fault (the
        kits and :func:`stretch_room` bound it so), so nothing else of ``on_tick`` happens
        in it."""
        nonlocal k, fixes_seen, frames_seen
        m = recs.shape[0]
        if block:
            settle_records()
        j, r = cur[1], cur[2]
        rows[r:r + m, ENGINE_COLUMNS] = recs[:, 0:n_engine]
        rows[r:r + m, 5] = np.degrees(rows[r:r + m, 5])
        ring[j:j + m] = recs[:, n_engine:]
        ring_t[j:j + m] = recs[:, 0]
        cur[1], cur[2] = j + m, r + m
        for i, fix, fixes_seen, frames_seen in fixes:   # (on_tick's: the fix's check, then
            fix_checks.append((check_fix, fix, j + i + 1))   # its frame's second lines)
            fix_checks.append((check_second_lines, fix, j + i + 1))
        modes.extend([mode_seen] * m)   # (the mode of the tick before, as each of its ticks')
        k += m
        if k - cur[3] == block_ticks and k <= n:
            flush_rows()
            keep_poses()

    on_tick.stretch_room, on_tick.on_stretch = stretch_room, on_stretch
    stretch_stats = StretchStats()

    # the engine's compiled kernels loaded before the loop is timed (start-up, not the loop:
    # bench/bench_startup.py measures it), as a real-time loop loads them before its first
    # tick; at fix fidelity no image is detected, so the detector's are left unloaded
    warm_engine(engine, WARM_PARTS if fidelity == "image" else ("follower", "surge_monitor", "fusion"))
    if rec is not None and hasattr(rec, "warm"):   # (the recorder's own: its stretch tap's)
        rec.warm()
    w0, c0 = time.perf_counter(), time.process_time()
    try:
        # (an identification run: every tick per tick, from the start; a recorded one's
        # stretches recorded by the recorder's tap: core.recording.stretch_tap)
        ticks = run_lockstep(engine, link, dur, on_tick,
                             stretch if ident_ticks is None else False, stretch_stats)
    finally:
        # (the process's first stretch loads the compiled loop: start-up, left out)
        wall_time = time.perf_counter() - w0 - stretch_stats.warm_s
        cpu_time = time.process_time() - c0 - stretch_stats.warm_cpu_s
    if rec is not None and hasattr(rec, "hand_over"):
        # what the loop kept handed to the recorder's child now: it writes it while the run
        # is scored below, not after the summary (the close waits for what is left)
        rec.hand_over()
    flush_rows()
    rows = rows[:min(k, n)]
    t = rows[:, 0]
    ex = rows[:, 1] - rows[:, 3]
    epsi = np.degrees(wrap(np.radians(rows[:, 4] - rows[:, 6])))
    ez = rows[:, 7] - rows[:, 9]
    eyd = rows[:, 10] - rows[:, 17]     # against the along-wall setpoint in force
    nav = max(1, int(round(cfg.control_rate_hz)))  # 1 s
    dt = cfg.period_s

    def mx(a: np.ndarray, mask: np.ndarray) -> float:
        return float(np.abs(a[mask]).max()) if mask.any() else math.nan

    def rms(a: np.ndarray, mask: np.ndarray) -> float:
        return float(np.sqrt(np.mean(a[mask] ** 2))) if mask.any() else math.nan

    def metrics(m: np.ndarray) -> dict:
        """The run's error figures over the ticks ``m`` (1 s averages of e_ydot over each
        stretch of consecutive scored ticks)."""
        idx = np.flatnonzero(m)
        avgs = []
        if idx.size:
            cuts = np.flatnonzero(np.diff(idx) > 1) + 1
            for part in np.split(idx, cuts):
                avgs.append(_moving_average(eyd[part], nav))
        eyd_avg = np.concatenate(avgs) if avgs else np.zeros(0)
        m_avg = np.ones(eyd_avg.shape[0], bool)
        return {"ex_max_m": mx(ex, m), "epsi_max_deg": mx(epsi, m), "ez_max_m": mx(ez, m),
                "eydot_max_mps": mx(eyd_avg, m_avg), "ex_rms_m": rms(ex, m),
                "epsi_rms_deg": rms(epsi, m), "ez_rms_m": rms(ez, m),
                "eydot_rms_mps": rms(eyd_avg, m_avg)}

    # straight segments: cut at each CORNER, scored from a settle time after the turn
    segments, scored = [], np.zeros(len(t), bool)
    start, score_from, in_corner = 0.0, settle, False
    bounds = []
    for i, md in (enumerate(modes[:len(t)]) if "CORNER" in modes else ()):   # (none: one straight)
        if md == "CORNER" and not in_corner:
            bounds.append((start, t[i], score_from))
            in_corner = True
        elif md != "CORNER" and in_corner:
            in_corner = False
            start, score_from = t[i], t[i] + sc.corner_settle_s
    if not in_corner:
        bounds.append((start, t[-1] + dt if len(t) else 0.0, score_from))
    one = len(bounds) == 1      # one straight: its figures are the run's, computed once below
    for t0, t1, ts in bounds:
        m = (t >= ts - 1e-9) & (t < t1 - 1e-9)
        scored |= m
        segments.append({"start_s": float(t0), "end_s": float(t1), "scored_from_s": float(ts),
                         "scored": bool(m.any()), **({} if one else metrics(m))})
    overall = {} if one else metrics(scored)
    if one:  # one straight: the run's figures exactly as they always were
        m = t >= settle - 1e-9
        eyd_avg = _moving_average(eyd, nav)
        t_avg = t[nav - 1:] if len(t) >= nav else t[-1:]
        m_avg = t_avg >= settle - 1e-9
        overall = {"ex_max_m": mx(ex, m), "epsi_max_deg": mx(epsi, m), "ez_max_m": mx(ez, m),
                   "eydot_max_mps": mx(eyd_avg, m_avg), "ex_rms_m": rms(ex, m),
                   "epsi_rms_deg": rms(epsi, m), "ez_rms_m": rms(ez, m),
                   "eydot_rms_mps": rms(eyd_avg, m_avg)}
        segments[0].update(overall)
    else:
        m = scored
    time_in_mode = mode_times(modes, dt)
    end_wall = wall_of(simulator.eta)
    travel = 1.0 if engine.follower.setpoint.ydot_d >= 0.0 else -1.0
    end_dist = (end_wall.half_length - travel * end_wall.along_coordinate(sonar_xy(simulator.eta))
                if not math.isinf(end_wall.half_length) else math.inf)

    contacts = simulator.contacts
    failure = None
    if contacts:
        c0 = contacts[0]
        failure = (f"collision: the hull touched {c0[1]} at {c0[0]:.2f} s "
                   f"({len(contacts)} contact{'s' if len(contacts) != 1 else ''}, deepest "
                   f"{simulator.deepest_penetration_m * 1000:.1f} mm)")
    summary = {
        "scenario": sc.name, "seed": seed, "duration_s": dur, "settle_s": settle,
        "fidelity": fidelity,
        "defaults_file": defaults_file,
        "failed": failure is not None, "failure": failure,
        "collisions": len(contacts),
        "deepest_penetration_m": simulator.deepest_penetration_m,
        "contact_time_s": simulator.contact_ticks * simulator.dt,
        "contacts": [{"t": c[0], "obstacle": c[1], "penetration_m": c[2]} for c in contacts[:10]],
        "faults": dict(injector.stats) if injector is not None else None,
        "mode_changes": mode_changes[:200],
        **overall,
        "min_wall_distance_m": float(rows[:, 1].min()) if len(rows) else math.nan,
        "closest_wall_m": closest[0],
        "corners_turned": engine.corners_turned,
        "laps": engine.corners_turned // len(walls) if len(walls) > 1 else 0,
        "time_in_mode_s": {md: round(v, 6) for md, v in time_in_mode.items()},
        "segments": segments,
        "fix_error_max_m": fix_err[0], "fix_error_max_deg": fix_err[1],
        "final_x_error_m": float(ex[-1]) if len(ex) else math.nan,
        "final_end_distance_m": end_dist,
        "fixes_accepted": engine.fixes_accepted, "fixes_rejected": engine.fixes_rejected,
        "second_lines": seconds["lines"], "false_second_lines": seconds["false"],
        "false_second_line_examples": seconds["examples"],
        "saturation_fraction": sat_ticks / max(1, ticks),
        "final_mode": engine.mode,
        "servoing_fraction_after_settle": (fraction_in_mode(modes, m, "SERVOING") if m.any() else math.nan),
        "ticks": ticks, "wall_time_s": wall_time,
        "realtime_factor": dur / wall_time if wall_time > 0 else math.inf,
        # CPU time of this process: less sensitive than wall time to other load on the machine
        "cpu_time_s": cpu_time, "realtime_factor_cpu": dur / cpu_time if cpu_time > 0 else math.inf,
        # the share of ticks run in stretches (sim.stretch) and why the others were not: like
        # the timing fields, the one field that differs between the two paths
        "stretch": stretch_stats.as_json(),
    }
    if engine.sonar_beams:   # a scanning sonar (core.engine.scanning): its rates and the estimate's error
        summary["scan"] = scan_figures(engine, rows, m, dur)
    if ident_ticks is not None:     # scored as an identification run, not on a wall
        summary["scored_as"] = "identification"
        summary["ident"] = ident_figures(ident_ticks, simulator.params)
        for key in (*SEGMENT_FIELDS, "final_x_error_m", "servoing_fraction_after_settle"):
            summary[key] = math.nan
        summary["segments"] = []
    else:
        summary["scored_as"] = "wall following"
    if rec is not None:
        rec.write("summary", engine.t, summary)
        rec.close()
    out = {"summary": summary}
    if keep_series:
        out["series"] = rows
        out["modes"] = modes
    return out


def scan_figures(engine: Any, rows: np.ndarray, scored: np.ndarray, dur: float) -> dict:
    """A scanning-sonar run's figures (JSON ``scan``): beams a second, their returns, the sweeps
    fitted and the per-beam updates applied, the fix rate (estimate restarts a second: sweep
    fixes and per-beam updates), and the estimate's error against the truth over the scored
    ticks (x m, psi deg: max and rms; :data:`CSV_COLUMNS` x_true/x_est, psi_true/psi_est)."""
    st = engine.scan_status()
    ex = rows[:, 2] - rows[:, 1]
    ep = np.degrees(wrap(np.radians(rows[:, 5] - rows[:, 4])))
    ok = scored & np.isfinite(ex) & np.isfinite(ep)
    updates = engine.fixes_accepted + st["beam_updates"]
    return {"fix": st["fix"], "beams": st["received"], "beam_rate_hz": st["received"] / dur,
            "returns": st["returns"], "sweeps": st["sweeps"], "sweep_rate_hz": st["sweeps"] / dur,
            "beam_updates": st["beam_updates"], "beam_gated": st["beam_gated"],
            "fix_rate_hz": updates / dur,
            "est_error_x_max_m": float(np.abs(ex[ok]).max()) if ok.any() else math.nan,
            "est_error_x_rms_m": float(np.sqrt(np.mean(ex[ok] ** 2))) if ok.any() else math.nan,
            "est_error_psi_max_deg": float(np.abs(ep[ok]).max()) if ok.any() else math.nan,
            "est_error_psi_rms_deg": float(np.sqrt(np.mean(ep[ok] ** 2))) if ok.any() else math.nan,
            "sector": st["sector"]}


#: the identified terms whose fit is compared with the simulated vehicle's true values
IDENT_TERMS = ("Xud", "Yvd", "Zwd", "Nrd", "Xu", "Yv", "Zw", "Nr")


#: The identification fit an IDENT run is scored with: the module :mod:`tools.identify`
#: (``IdentData``, ``identify``, ``IdentifyError``), handed in by the composition root
#: (``sonarservo run``, sonarservo/cli.py) because sim may not import tools (tests/test_arrows.py);
#: None: the run's IDENT figures without the fit (``fit_error`` says so).
IDENT_FIT: Any = None


def ident_figures(ticks: list[tuple], true_params: dict) -> dict:
    """An identification run's figures, from its ticks (t, in IDENT, axis, depth held, tau
    X Y Z N, the true u v w r, z phi theta, NED x y z and psi, z_d): the time flown
    in IDENT, the true pose's excursions from where IDENT began (NED x, y, z in m, psi in
    deg), the depth held outside the heave block (max and RMS of the true depth against the
    setpoint's z_d, where the engine held it, m), and the fit of
    :func:`tools.identify.identify` on the IDENT ticks (their tau and the true velocities, as
    every figure of a run is taken on the true state: how well the manoeuvre identifies the
    vehicle; ``sonarservo identify`` on the recording fits the sensors' samples) with each
    identified term's relative error against the simulated vehicle's ``true_params``; an
    axis that cannot be fitted gives its reason."""
    a = np.array([row[4:] for row in ticks], dtype=float).reshape(-1, 16)
    t = np.array([row[0] for row in ticks], dtype=float)
    inside = np.array([row[1] for row in ticks], bool)
    out: dict[str, Any] = {"flown_s": 0.0, "excursion_m": None, "excursion_psi_deg": None,
                           "depth_held_max_m": math.nan, "depth_held_rms_m": math.nan,
                           "fit": {}, "axes": []}
    if not inside.any():
        out["fit_error"] = "the run never flew IDENT"
        return out
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    out["flown_s"] = float(inside.sum()) * dt
    out["axes"] = list(dict.fromkeys(row[2] for row, i in zip(ticks, inside) if i and row[2]))
    pose = a[inside, 11:15]
    d = pose - pose[0]
    d[:, 3] = np.degrees(wrap(d[:, 3]))
    ext = np.abs(d).max(axis=0)
    out["excursion_m"] = {"x": float(ext[0]), "y": float(ext[1]), "z": float(ext[2])}
    out["excursion_psi_deg"] = float(ext[3])
    held = inside & np.array([row[3] and row[2] != "heave" for row in ticks], bool)
    if held.any():
        ez = a[held, 13] - a[held, 15]
        out["depth_held_max_m"] = float(np.abs(ez).max())
        out["depth_held_rms_m"] = float(np.sqrt(np.mean(ez ** 2)))
    if IDENT_FIT is None:
        out["fit_error"] = "no fit: the identification fit is tools.identify's (sonarservo run hands it in)"
        out["fit_rel_error_max"] = math.nan
        return out
    IdentData, IdentifyError, identify = IDENT_FIT.IdentData, IDENT_FIT.IdentifyError, IDENT_FIT.identify
    # what is weighed and on the datasheet (mass, inertia, CG, thrusters) is the simulated
    # vehicle's: a BlueROV2 run is not fitted with the reference vehicle's 40 kg
    given = {k: true_params[k] for k in getattr(IDENT_FIT, "GIVEN_DEFAULTS", {}) if k in true_params}
    edges = np.flatnonzero(np.diff(np.r_[0, inside.astype(int), 0]))
    spans = tuple((float(t[i]), float(t[j - 1])) for i, j in zip(edges[::2], edges[1::2]))
    data = IdentData(t_tau=t, tau=a[:, 0:4], t_dvl=t, u=a[:, 4], v=a[:, 5], w=a[:, 6],
                     t_gyro=t, r=a[:, 7], t_depth=t, z=a[:, 8], t_att=t, phi=a[:, 9],
                     theta=a[:, 10], spans=spans)
    for axis in out["axes"]:
        try:
            fit = identify(data, axes=(axis,), given=given)[axis]
        except (IdentifyError, ValueError, np.linalg.LinAlgError) as exc:
            out["fit"][axis] = {"error": str(exc)}
            continue
        terms = {k: {"value": float(v), "true": float(true_params[k]),
                     "rel_error": abs(float(v) - float(true_params[k])) / abs(float(true_params[k]))}
                 for k, v in fit.values.items() if k in IDENT_TERMS and float(true_params[k]) != 0.0}
        out["fit"][axis] = {"terms": terms, "rms_residual": float(fit.rms_residual),
                            "windows": int(fit.windows)}
    errs = [v["rel_error"] for f in out["fit"].values() for v in f.get("terms", {}).values()]
    out["fit_rel_error_max"] = max(errs) if errs else math.nan
    return out


def open_csv(path: str):
    """``path`` opened for a CSV writer; ValueError naming ``--csv`` and the path if it cannot."""
    try:
        return open(path, "w", newline="", encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"--csv: cannot write {path!r}: {exc}") from None


def write_csv(path: str, series: np.ndarray, modes: list[str]) -> None:
    with open_csv(path) as fh:
        wr = csv.writer(fh)
        wr.writerow(CSV_COLUMNS)
        for row, mode in zip(series, modes):
            vals = [f"{v:.6f}" if math.isfinite(v) else "" for v in row]
            wr.writerow([vals[0], mode, *vals[1:]])


def format_ident_summary(s: dict) -> str:
    """The text summary of an identification run: what IDENT flew and the fit, no wall errors."""
    idn = s["ident"]
    lines = [f"scenario {s['scenario']}  seed {s['seed']}  {s['duration_s']:g} s simulated "
             f"(an identification run: scored as one, not on a wall; true state)",
             f"  IDENT flown {idn['flown_s']:.1f} s, axes {', '.join(idn['axes']) or 'none'}"]
    if idn.get("excursion_m"):
        e = idn["excursion_m"]
        lines.append(f"  excursions  x {e['x']:.2f} m  y {e['y']:.2f} m  z {e['z']:.2f} m  "
                     f"psi {idn['excursion_psi_deg']:.1f} deg (from where IDENT began)")
    if math.isfinite(idn.get("depth_held_max_m", math.nan) or math.nan):
        lines.append(f"  depth held  max |e| {idn['depth_held_max_m'] * 100:.2f} cm  rms "
                     f"{idn['depth_held_rms_m'] * 100:.2f} cm (outside the heave block)")
    for axis, f in idn.get("fit", {}).items():
        if "error" in f:
            lines.append(f"  fit {axis:<6} not fitted: {f['error']}")
            continue
        terms = "  ".join(f"{k} {v['value']:.4g} ({v['rel_error'] * 100:.1f} % off)"
                          for k, v in f["terms"].items())
        lines.append(f"  fit {axis:<6} {terms}  residual {f['rms_residual']:.3g}")
    if idn.get("fit_error"):
        lines.append(f"  {idn['fit_error']}")
    lines += [f"  closest to wall {s['min_wall_distance_m']:.2f} m; saturated "
              f"{s['saturation_fraction'] * 100:.1f} % of ticks; final mode {s['final_mode']}",
              f"  collisions {s['collisions']}" + (f" (FAILED: {s['failure']})" if s['failed'] else ""),
              f"  wall time {s['wall_time_s']:.2f} s = {s['realtime_factor']:.0f}x real time "
              f"(CPU {s['cpu_time_s']:.2f} s = {s['realtime_factor_cpu']:.0f}x)"]
    return "\n".join(lines)


def format_summary(s: dict) -> str:
    if s.get("scored_as") == "identification":
        return format_ident_summary(s)
    lines = [
        f"scenario {s['scenario']}  seed {s['seed']}  {s['duration_s']:g} s simulated "
        f"(metrics from {s['settle_s']:g} s, true state; sonar at {s.get('fidelity', 'image')} "
        f"fidelity)",
        f"  distance x   max |e| {s['ex_max_m'] * 100:6.2f} cm   rms {s['ex_rms_m'] * 100:6.2f} cm",
        f"  yaw psi      max |e| {s['epsi_max_deg']:6.2f} deg  rms {s['epsi_rms_deg']:6.2f} deg",
        f"  depth z      max |e| {s['ez_max_m'] * 100:6.2f} cm   rms {s['ez_rms_m'] * 100:6.2f} cm",
        f"  along-wall   max |e| {s['eydot_max_mps'] * 1000:6.2f} mm/s (1 s averages)",
        f"  closest to wall {s['min_wall_distance_m']:.2f} m; fixes {s['fixes_accepted']} accepted, "
        f"{s['fixes_rejected']} rejected; saturated {s['saturation_fraction'] * 100:.1f} % of ticks; "
        f"final mode {s['final_mode']}",
        f"  collisions {s['collisions']}" + (f" (FAILED: {s['failure']})" if s['failed'] else ""),
        f"  wall time {s['wall_time_s']:.2f} s = {s['realtime_factor']:.0f}x real time "
        f"(CPU {s['cpu_time_s']:.2f} s = {s['realtime_factor_cpu']:.0f}x)"
        + (f"; {s['stretch']['share'] * 100:.0f} % of ticks in compiled stretches"
           if s.get("stretch") else ""),
    ]
    if s.get("defaults_file"):
        lines.insert(1, f"  operator defaults applied from {s['defaults_file']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = OptionParser(
        prog="sonarservo run",
        description="Run a scenario headless in lockstep simulation and score it on the true state "
                    "(metrics from the scenario's settle_s on).")
    ap.add_argument("scenario", help=SCENARIO_HELP)
    ap.add_argument("--seed", type=option(int, 0), default=None, help="seed (default: the scenario's [run] seed)")
    ap.add_argument("--duration", type=option(float, 0.0, MAX_DURATION_S, lo_open=True, unit="s"), default=None,
                    help="simulated seconds (default: the scenario's)")
    ap.add_argument("--json", metavar="PATH|-", default=None, help="write the metrics as JSON ('-' = stdout)")
    ap.add_argument("--csv", metavar="PATH", default=None, help="write the time series as CSV")
    ap.add_argument("--record", metavar="PATH.mcap", default=None,
                    help="record the run: the MCAP trial recording (opens in Foxglove, replayable; "
                         "docs/RECORDINGS.md); its JSON lines: sonarservo export PATH.mcap --jsonl OUT.jsonl")
    ap.add_argument("--record-frames", metavar="N", default=None,
                    help="the MCAP --record keeps every Nth sonar frame (default 1 = every frame, "
                         "which replay needs; 0 = none)")
    ap.add_argument("--mcap", metavar="PATH.mcap", default=None,
                    help="the same as --record PATH.mcap (the trial recording, which opens in Foxglove)")
    ap.add_argument("--defaults", metavar="FILE", default=None,
                    help="operator defaults file saved by the console (default: $SONARSERVO_DEFAULTS, "
                         "else ~/.config/sonarservo/defaults.toml, when it exists)")
    ap.add_argument("--no-defaults", action="store_true", help="ignore any saved operator defaults")
    add_fidelity_option(ap)
    try:
        args = ap.parse_args(argv)
    except SystemExit as e:   # the one-line error is printed
        return int(e.code or 0)
    dfile = None
    if not args.no_defaults:
        p = defaults_path(args.defaults)
        if args.defaults and not p.is_file():
            print(f"sonarservo run: --defaults: no file {str(p)!r}", file=sys.stderr)
            return 2
        dfile = str(p) if p.is_file() else None
    try:
        sc = load_scenario(args.scenario)
        if args.mcap is not None:  # one recording, one name for it
            if args.record is not None:
                raise ValueError(f"--mcap {args.mcap}: the same recording as --record; give one: "
                                 f"--record {args.mcap}")
            check_record_path(args.mcap, "--mcap")
        record = args.record if args.record is not None else args.mcap
        if record is not None:
            check_record_path(record, "--record" if args.record is not None else "--mcap")
        for flag_, path in (("--csv", args.csv), ("--json", args.json), ("--record", record)):
            if path is not None and path != "-":  # every output checked before the run
                writable_file(flag_, path)
        frames = None
        if args.record_frames is not None:
            frames = frame_every("--record-frames", args.record_frames)
            if record is None:
                raise ValueError("--record-frames: needs a recording (--record PATH.mcap)")
        if args.fidelity == "fix" and record is not None:
            raise ValueError(f"--record {record}: a run at --fidelity fix has no sonar images to "
                             f"record (replay needs them); record at --fidelity image")
        res = run_scenario(sc, args.seed, args.duration, record, keep_series=args.csv is not None,
                           defaults_file=dfile, record_frames=frames, fidelity=args.fidelity)
        if args.csv:
            write_csv(args.csv, res["series"], res["modes"])
        failed = bool(res["summary"].get("failed"))
    except (ScenarioError, ValueError) as exc:
        print(f"sonarservo run: {exc}", file=sys.stderr)
        return 2
    except ArithmeticError as exc:  # FloatingPointError: in-bounds values that still diverge
        print(f"sonarservo run: the simulated vehicle diverged ({exc}): the run failed; check "
              f"the scenario's [vehicle] values together", file=sys.stderr)
        return 1
    s = res["summary"]
    if args.json == "-":
        print(json.dumps(jsonable(s), indent=1))
    else:
        print(format_summary(s))
        if args.json:
            try:
                with open(args.json, "w", encoding="utf-8") as fh:
                    json.dump(jsonable(s), fh, indent=1)
            except OSError as exc:
                print(f"sonarservo run: --json: cannot write {args.json!r}: {exc}", file=sys.stderr)
                return 2
    if failed:
        print(f"sonarservo run: the run failed: {s['failure']}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
