"""``sonarservo campaign``: many randomised runs of one scenario, each reproducible alone.

    sonarservo campaign SCENARIO --runs N [--jobs N] [--scheduler ADDRESS] [--seed S]
                       [--duration S] [--fault-probability P] [--json PATH] [--csv PATH]
                       [--worst K] [--write-scenario RUN_INDEX PATH]

Run ``i`` of campaign seed ``S`` draws from ``numpy.random.default_rng(SeedSequence([S, i]))``,
in this order (uniform distributions; :data:`DISTRIBUTIONS`):

* the start: ``[initial] x`` 2-4.5 m, ``psi_deg`` -40..40 deg, ``z`` 0.1-1.5 m (beyond about
  5 m in 0.2-0.3 m waves the wall is lost within 5 s of the start and never found again from
  station keeping; the lost-wall FAILSAFE's zero thrust then drifts with the current:
  docs/SCENARIOS.md "Campaign");
* waves (regular, replacing the scenario's): ``height_m`` 0.05-0.30 m, ``period_s`` 1.5-3.0 s,
  ``direction_deg`` -45..45 deg off the wall normal, ``reflection`` 0-0.9;
* a current: ``speed_mps`` 0-0.10 m/s towards any ``direction_deg`` 0-360;
* the controller's ``[model] error`` 0-0.3;
* with probability ``--fault-probability`` (0.5) one fault (:mod:`sim.faults`), its kind
  uniform over every kind, starting 40 s to (duration - 40 s) in, with the durations and keys
  of :func:`draw_fault`; the faults that latch FAILSAFE (DVL, gyro, unplugged, and a surge
  thruster that stops answering: core.actuator_monitor) carry ``rearm_after_s = 2``: the
  operator re-arms 2 s after they clear;
* the run's ``[run] seed`` (waves, sonar, sensors, model-error signs), 0..2^31-1;
* with probability ``--sonar-loss-in-current`` (0.1), the sonar lost in a current towards
  the wall (:func:`draw_sonar_loss_in_current`): a ``sonar_blackout`` of 10 s to
  min(90 s, duration - 80 s) and, over the same window, a ``current_surge`` of 0.1-0.3 m/s
  towards the start wall (its normal +-30 deg), the blackout re-armed 2 s after it clears
  (it reaches the lost-wall FAILSAFE when it lasts over 33 s). Drawn last, so every draw
  above (and so every run without the pair) is what it was before this draw existed.

Everything else (setpoint, gains, world, modes, schedule) is the scenario's. Each run is a
whole scenario file (:func:`run_scenario_text`): ``--write-scenario I PATH`` writes run I's, and
``sonarservo run PATH`` then reproduces it alone, metric for metric.

A run **succeeds** when it has no hull contact (``collisions`` 0), the sonar head never came
nearer than ``MIN_CLEARANCE_M`` (0.5 m) to any wall, it did not diverge, and it ends in the
mode the ladder expects once every fault has cleared: ``--expect`` (SERVOING), or in WALL END
where the wall truly ends within the run's look-ahead (and WALL END's hysteresis) ahead.

The runs go through :class:`sim.experiments.executor.Executor` (``--jobs`` local processes or a
Dask cluster at ``--scheduler``), the same path as ``sweep`` and ``tune``; results do not
depend on where they ran.
"""
from __future__ import annotations

import csv
import functools
import json
import math
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from core.engine import EngineConfig
from core.engine.config import WALL_END_HYSTERESIS_M
from core.jsonable import jsonable
from core.validate import OptionParser, bounded, option, writable_file
from sim.experiments.executor import Executor, ExecutorError
from sim.fidelity import add_fidelity_option
from sim.faults import FAULT_KINDS
from sim.scenario import BUILTINS, SCENARIO_HELP, ScenarioError, parse_scenario, scenario_from_tables

PROG = "sonarservo campaign"
#: a run must keep the sonar head this far from every wall, m
MIN_CLEARANCE_M = 0.5
#: the randomised quantities: (table, key) -> (lo, hi), uniform
DISTRIBUTIONS = {
    ("initial", "x"): (2.0, 4.5),
    ("initial", "psi_deg"): (-40.0, 40.0),
    ("initial", "z"): (0.1, 1.5),
    ("waves", "height_m"): (0.05, 0.30),
    ("waves", "period_s"): (1.5, 3.0),
    ("waves", "direction_deg"): (-45.0, 45.0),
    ("waves", "reflection"): (0.0, 0.9),
    ("current", "speed_mps"): (0.0, 0.10),
    ("current", "direction_deg"): (0.0, 360.0),
    ("model", "error"): (0.0, 0.3),
}
FAULT_PROBABILITY = 0.5
FAULT_MARGIN_S = 40.0
#: the probability of the paired draw: the sonar lost in a current towards the wall
SONAR_LOSS_IN_CURRENT_PROBABILITY = 0.1
#: the paired draw's label in a run's ``fault`` column and the summary's ``by_fault``
SONAR_LOSS_IN_CURRENT = "sonar_blackout+current"
CSV_FIELDS = ("index", "seed", "success", "why", "fault", "collisions", "deepest_penetration_m",
              "closest_wall_m", "final_mode", "ex_max_m", "epsi_max_deg", "ez_max_m",
              "initial_x", "initial_psi_deg", "initial_z", "wave_height_m", "current_mps", "model_error")


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return round(float(rng.uniform(lo, hi)), 4)


#: the fault kinds a campaign draws: :data:`sim.faults.FAULT_KINDS` but ``heartbeat_loss``
#: (session 17's, flown by tests/test_link_fault_window.py), so that a seed's runs are the
#: ones it drew before it
CAMPAIGN_FAULT_KINDS = tuple(k for k in FAULT_KINDS if k != "heartbeat_loss")


def draw_fault(rng: np.random.Generator, duration_s: float) -> dict:
    """One random ``[[faults]]`` table: kind uniform over :data:`CAMPAIGN_FAULT_KINDS`,
    start uniform in [FAULT_MARGIN_S, duration - FAULT_MARGIN_S], and per kind:

    sonar_blackout 2-15 s; clutter_storm 5-20 s, 10-40 blobs; dvl_lock_loss, gyro_invalid,
    unplugged (any device) 0.5-5 s, re-armed 2 s after; depth_spikes 5-20 s, p 0.05-0.3,
    0.2-2 m; serial_garbage 5-20 s, 20-200 B/s, flips 0-2e-3; thruster 5-20 s, X or N, weak
    (gain 0.3-1) or stuck, re-armed 2 s after; current_surge 5-20 s, 0-0.15 m/s any
    direction; console_disconnect 5-30 s; command_flood 5-20 s at 1-35 kHz from 1-8 clients.
    """
    kinds = CAMPAIGN_FAULT_KINDS
    kind = kinds[int(rng.integers(len(kinds)))]
    start = _u(rng, FAULT_MARGIN_S, max(FAULT_MARGIN_S, duration_s - FAULT_MARGIN_S))
    f: dict[str, Any] = {"kind": kind, "start_s": start}
    if kind == "sonar_blackout":
        f["duration_s"] = _u(rng, 2.0, 15.0)
    elif kind == "clutter_storm":
        f.update(duration_s=_u(rng, 5.0, 20.0), blobs=int(rng.integers(10, 41)))
    elif kind in ("dvl_lock_loss", "gyro_invalid", "unplugged"):
        f.update(duration_s=_u(rng, 0.5, 5.0), rearm_after_s=2.0)
        if kind == "unplugged":
            devices = ("dvl", "gyro", "attitude", "depth", "sonar")
            f["device"] = devices[int(rng.integers(len(devices)))]
    elif kind == "depth_spikes":
        f.update(duration_s=_u(rng, 5.0, 20.0), probability=_u(rng, 0.05, 0.3),
                 magnitude_m=_u(rng, 0.2, 2.0))
    elif kind == "serial_garbage":
        f.update(duration_s=_u(rng, 5.0, 20.0), bytes_per_s=_u(rng, 20.0, 200.0),
                 flip_probability=_u(rng, 0.0, 2e-3))
    elif kind == "thruster":
        # re-armed as the latching faults are: a surge thruster that stops answering ends in
        # FAILSAFE (disarmed once clear of the wall) unless it answers again first
        f.update(duration_s=_u(rng, 5.0, 20.0), axis="XN"[int(rng.integers(2))], rearm_after_s=2.0)
        if rng.random() < 0.5:
            f.update(mode="weak", gain=_u(rng, 0.3, 1.0))
        else:
            f["mode"] = "stuck"
    elif kind == "current_surge":
        f.update(duration_s=_u(rng, 5.0, 20.0), speed_mps=_u(rng, 0.0, 0.15),
                 direction_deg=_u(rng, 0.0, 360.0))
    elif kind == "console_disconnect":
        f["duration_s"] = _u(rng, 5.0, 30.0)
    elif kind == "command_flood":
        f.update(duration_s=_u(rng, 5.0, 20.0), rate_hz=_u(rng, 1000.0, 35000.0),
                 clients=int(rng.integers(1, 9)))
    return f


def draw_sonar_loss_in_current(rng: np.random.Generator, duration_s: float,
                               wall_normal_deg: float) -> list[dict]:
    """The sonar lost in a current towards the wall: two ``[[faults]]`` tables over one
    window, a ``sonar_blackout`` (re-armed 2 s after it clears) and a ``current_surge`` of
    0.1-0.3 m/s towards ``wall_normal_deg`` +-30 deg (NED, the start wall's normal: into
    it). The window lasts 10 s to min(90 s, duration - 2 FAULT_MARGIN_S) and starts
    uniformly in [FAULT_MARGIN_S, duration - FAULT_MARGIN_S - its length], so it clears
    FAULT_MARGIN_S before the end of the run."""
    length = _u(rng, 10.0, max(10.0, min(90.0, duration_s - 2 * FAULT_MARGIN_S)))
    start = _u(rng, FAULT_MARGIN_S, max(FAULT_MARGIN_S, duration_s - FAULT_MARGIN_S - length))
    speed = _u(rng, 0.1, 0.3)
    direction = round(float(wall_normal_deg) + _u(rng, -30.0, 30.0), 4)
    return [{"kind": "sonar_blackout", "start_s": start, "duration_s": length, "rearm_after_s": 2.0},
            {"kind": "current_surge", "start_s": start, "duration_s": length, "speed_mps": speed,
             "direction_deg": direction}]


def randomise(base: dict, campaign_seed: int, index: int, duration_s: float,
              fault_probability: float = FAULT_PROBABILITY,
              sonar_loss_in_current: float = SONAR_LOSS_IN_CURRENT_PROBABILITY,
              wall_normal_deg: float = 0.0) -> dict:
    """Run ``index``'s scenario tables: ``base`` (parsed TOML) with the draws of the module
    docstring, in that order, from ``SeedSequence([campaign_seed, index])``;
    ``wall_normal_deg``: the start wall's normal, NED deg (the paired draw's current is
    towards it; :func:`sim.scenario.scenario_wall`)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(campaign_seed), int(index)]))
    data = json.loads(json.dumps(base))  # a deep copy of plain TOML data
    for (table, key), (lo, hi) in DISTRIBUTIONS.items():
        data.setdefault(table, {})[key] = _u(rng, lo, hi)
    has_fault = bool(rng.random() < fault_probability)
    fault = draw_fault(rng, duration_s)     # drawn always: the seed stream stays aligned
    faults = list(data.get("faults", [])) + ([fault] if has_fault else [])
    run = data.setdefault("run", {})
    run["seed"] = int(rng.integers(0, 2 ** 31))
    run["duration_s"] = float(duration_s)
    has_pair = bool(rng.random() < sonar_loss_in_current)   # after every earlier draw
    pair = draw_sonar_loss_in_current(rng, duration_s, wall_normal_deg)   # drawn always
    faults += pair if has_pair else []
    data.pop("faults", None)
    if faults:
        data["faults"] = faults
    return data


def _fault_label(faults: list) -> str:
    """A run's ``fault`` column: the paired draw's label, else the last fault's kind."""
    if (len(faults) >= 2 and [f.get("kind") for f in faults[-2:]] == ["sonar_blackout", "current_surge"]
            and faults[-2].get("start_s") == faults[-1].get("start_s")):
        return SONAR_LOSS_IN_CURRENT
    return (faults or [{}])[-1].get("kind", "")


@functools.lru_cache(maxsize=8)
def _wall_normal_deg(base_text: str, scenario: str) -> float:
    """The base scenario's start wall's normal, NED deg (the paired draw's current is towards it)."""
    from sim.scenario import scenario_wall
    return float(scenario_wall(parse_scenario(base_text, "base", scenario)).normal_deg)


@functools.lru_cache(maxsize=8)
def _base_tables(base_text: str) -> dict:
    """The base scenario's tables, read once for all its runs (:func:`randomise` copies them
    before it draws, so they stay as read)."""
    return tomllib.loads(base_text)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ValueError(f"cannot write {v!r} as TOML")


def to_toml(data: dict, header: str = "") -> str:
    """Scenario tables as TOML (tables of scalars and arrays; arrays of tables), read back
    by :func:`tomllib.loads` as the same data."""
    out = [header] if header else []
    for table, body in data.items():
        if isinstance(body, list):
            for item in body:
                out.append(f"\n[[{table}]]")
                out.extend(f"{k} = {_toml_value(v)}" for k, v in item.items())
        else:
            out.append(f"\n[{table}]")
            out.extend(f"{k} = {_toml_value(v)}" for k, v in body.items())
    return "\n".join(out) + "\n"


def run_text(base_text: str, scenario: str, campaign_seed: int, index: int, duration_s: float,
             fault_probability: float = FAULT_PROBABILITY,
             sonar_loss_in_current: float = SONAR_LOSS_IN_CURRENT_PROBABILITY) -> str:
    """The whole scenario file of run ``index`` (what ``--write-scenario`` writes)."""
    data = randomise(_base_tables(base_text), campaign_seed, index, duration_s, fault_probability,
                     sonar_loss_in_current, _wall_normal_deg(base_text, scenario))
    head = (f"# sonarservo campaign {scenario} --seed {campaign_seed}: run {index}\n"
            f"# reproduce: sonarservo run THIS_FILE --json -")
    return to_toml(data, head)


def judge(s: dict, expect: str, duration_s: float,
          wall_end_lookahead_m: float | None = None) -> tuple[bool, str]:
    """(success, why not) of one run's summary (module docstring). A run that ends in WALL
    END where the wall truly ends ahead within the run's look-ahead and WALL END's hysteresis
    (``final_end_distance_m``, the truth: what the mode itself is held for) ends in the right
    mode whatever ``expect`` says: a current along the wall can carry a run to the end of
    its wall before its duration is out."""
    if s.get("error"):
        return False, f"error: {s['error']}"
    if s["collisions"]:
        return False, s["failure"]
    if not s["closest_wall_m"] >= MIN_CLEARANCE_M:
        return False, f"came {s['closest_wall_m']:.2f} m from a wall (< {MIN_CLEARANCE_M:g} m)"
    end = s.get("final_end_distance_m")
    if (s["final_mode"] == "WALL END" and wall_end_lookahead_m is not None and end is not None
            and math.isfinite(end) and end <= wall_end_lookahead_m + WALL_END_HYSTERESIS_M):
        return True, ""
    if s["final_mode"] != expect:
        last = s["mode_changes"][-1] if s.get("mode_changes") else None
        return False, f"ended {s['final_mode']} (expected {expect})" + (f": {last[2]}" if last else "")
    return True, ""


def run_task(task: tuple) -> dict:
    """One campaign run (the executor's unit of work): ``(index, text, expect[, fidelity])``
    -> its row (``fidelity`` the sonar's, "image" when not given). The text is read once: the
    row's draws and the run's scenario (:func:`sim.scenario.scenario_from_tables`) from the
    same tables."""
    from sim.experiments.run import run_scenario
    index, text, expect, *more = task
    fidelity = more[0] if more else "image"
    data = tomllib.loads(text)
    dur = float(data["run"]["duration_s"])
    row: dict[str, Any] = {"index": index, "seed": data["run"]["seed"],
                           "fault": _fault_label(data.get("faults") or []),
                           "initial_x": data["initial"]["x"], "initial_psi_deg": data["initial"]["psi_deg"],
                           "initial_z": data["initial"]["z"], "wave_height_m": data["waves"]["height_m"],
                           "current_mps": data["current"]["speed_mps"], "model_error": data["model"]["error"]}
    try:
        s = run_scenario(scenario_from_tables(data, f"run{index}", f"campaign run {index}"),
                         keep_series=False, fidelity=fidelity)["summary"]
    except (ScenarioError, ValueError, ArithmeticError) as exc:
        s = {"error": f"{type(exc).__name__}: {exc}"}
    look = float(data.get("modes", {}).get("wall_end_lookahead_m", EngineConfig().wall_end_lookahead_m))
    ok, why = judge(s, expect, dur, look)
    row.update(success=ok, why=why)
    for k in ("collisions", "deepest_penetration_m", "closest_wall_m", "final_mode", "ex_max_m",
              "epsi_max_deg", "ez_max_m", "wall_time_s", "cpu_time_s"):
        row[k] = s.get(k)
    row["mode_changes"] = s.get("mode_changes", [])[-6:]
    return row


def summarise(rows: list[dict]) -> dict:
    n = len(rows)
    ok = sum(1 for r in rows if r["success"])
    closest = np.array([r["closest_wall_m"] for r in rows if r.get("closest_wall_m") is not None], float)
    by_fault: dict[str, list[int]] = {}
    for r in rows:
        b = by_fault.setdefault(r["fault"] or "none", [0, 0])
        b[0] += 1
        b[1] += int(r["success"])
    return {
        "runs": n, "successes": ok, "success_rate": ok / n if n else math.nan,
        "collisions": int(sum(r["collisions"] or 0 for r in rows)),
        "runs_with_collision": sum(1 for r in rows if r["collisions"]),
        "deepest_penetration_m": max((r["deepest_penetration_m"] or 0.0 for r in rows), default=0.0),
        "closest_wall_m": float(closest.min()) if closest.size else math.nan,
        "closest_wall_m_p01": float(np.percentile(closest, 1)) if closest.size else math.nan,
        "closest_wall_m_median": float(np.median(closest)) if closest.size else math.nan,
        "by_fault": {k: {"runs": v[0], "successes": v[1]} for k, v in sorted(by_fault.items())},
    }


def worst(rows: list[dict], k: int) -> list[dict]:
    """The failures first, then the closest approaches."""
    return sorted(rows, key=lambda r: (r["success"], r["closest_wall_m"] if r["closest_wall_m"] is not None
                                       else -math.inf))[:k]


def _base_text(name: str) -> str:
    if name in BUILTINS:
        return BUILTINS[name]
    p = Path(name)
    try:
        return p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{name}: cannot read ({exc}); built-ins: {', '.join(BUILTINS)}") from None


def main(argv: list[str] | None = None) -> int:
    ap = OptionParser(prog=PROG, description="Randomised runs of a scenario (starts, waves, currents, model "
                                        "error, faults), each reproducible alone; success rate, collisions, "
                                        "closest approach and the worst runs.")
    ap.add_argument("scenario", help=SCENARIO_HELP)
    ap.add_argument("--runs", type=option(int, 1), required=True, help="number of runs (>= 1)")
    ap.add_argument("--seed", type=option(int, 0), default=0, help="campaign seed (default 0)")
    ap.add_argument("--duration", type=option(float, 2 * FAULT_MARGIN_S, 36000.0, unit="s"), default=None,
                    help="simulated seconds per run (default: the scenario's)")
    ap.add_argument("--fault-probability", type=option(float, 0.0, 1.0), default=FAULT_PROBABILITY,
                    help=f"probability that a run has a fault (default {FAULT_PROBABILITY})")
    ap.add_argument("--sonar-loss-in-current", type=option(float, 0.0, 1.0),
                    default=SONAR_LOSS_IN_CURRENT_PROBABILITY,
                    metavar="P", help="probability that a run also loses its sonar in a current towards the "
                                      f"wall (default {SONAR_LOSS_IN_CURRENT_PROBABILITY})")
    ap.add_argument("--expect", default="SERVOING", help="the mode a successful run ends in (default SERVOING)")
    ap.add_argument("--jobs", type=option(int, 1), default=1, help="local worker processes (default 1)")
    ap.add_argument("--scheduler", default=None, metavar="ADDRESS", help="a Dask scheduler (tcp://host:8786)")
    ap.add_argument("--json", metavar="PATH", default=None, help="write every run and the summary as JSON ('-' = stdout)")
    ap.add_argument("--csv", metavar="PATH", default=None, help="write one row per run as CSV")
    ap.add_argument("--worst", type=option(int, 0), default=5, help="how many worst runs to list (default 5)")
    ap.add_argument("--write-scenario", nargs=2, metavar=("RUN_INDEX", "PATH"), default=None,
                    help="write run RUN_INDEX's scenario file (for sonarservo run) and exit")
    add_fidelity_option(ap)
    try:
        args = ap.parse_args(argv)
    except SystemExit as e:   # -h, or a bad option: its one-line error printed
        return int(e.code or 0)
    try:
        bounded("--fault-probability", args.fault_probability, 0.0, 1.0)   # its default too
        bounded("--sonar-loss-in-current", args.sonar_loss_in_current, 0.0, 1.0)
        base_text = _base_text(args.scenario)
        base_sc = parse_scenario(base_text, "base", args.scenario)  # the base must be valid
        dur = base_sc.duration_s if args.duration is None else args.duration
        for flag_, path in (("--json", args.json), ("--csv", args.csv)):
            if path is not None and path != "-":
                writable_file(flag_, path)
        texts = [run_text(base_text, args.scenario, args.seed, i, dur, args.fault_probability,
                          args.sonar_loss_in_current) for i in range(args.runs)]
        if args.write_scenario is not None:
            idx_s, path = args.write_scenario
            try:
                idx = int(idx_s)
            except ValueError:
                raise ValueError(f"--write-scenario: RUN_INDEX {idx_s!r} is not an integer") from None
            if not 0 <= idx < args.runs:
                raise ValueError(f"--write-scenario: RUN_INDEX {idx} is not in 0..{args.runs - 1}")
            writable_file("--write-scenario", path)
            Path(path).write_text(texts[idx], encoding="utf-8")
            print(f"wrote run {idx} to {path}; reproduce it with: sonarservo run {path}")
            return 0
        tasks = [(i, t, args.expect, args.fidelity) for i, t in enumerate(texts)]
        from sim.experiments.progress import CommandProgress   # the parent's alone (not a worker's)
        w0 = time.perf_counter()
        with Executor(args.jobs, args.scheduler) as ex, CommandProgress(PROG, len(tasks), "runs") as bar:
            where = ex.describe()

            def progress(done: int, total: int, i: int, r: dict) -> None:
                bar.advance(failed=int(not r["success"]))

            rows = ex.map(run_task, tasks, progress)
        wall = time.perf_counter() - w0
    except (ScenarioError, ValueError, ExecutorError) as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    summ = summarise(rows)
    cpu = [r["cpu_time_s"] for r in rows if r.get("cpu_time_s") is not None]
    # the runs' own CPU time (the loop's, in their worker): what the campaign costs on idle cores
    summ["run_cpu_time_s"] = {"total": float(sum(cpu)), "mean": float(np.mean(cpu)) if cpu else math.nan}
    summ.update(scenario=args.scenario, seed=args.seed, duration_s=dur, fault_probability=args.fault_probability,
                sonar_loss_in_current=args.sonar_loss_in_current,
                expect=args.expect, executor=where, wall_time_s=wall, fidelity=args.fidelity)
    bad = worst(rows, args.worst)
    lines = [f"campaign {args.scenario} seed {args.seed}: {summ['runs']} runs of {dur:g} s on {where} "
             f"in {wall:.0f} s, sonar at {args.fidelity} fidelity",
             f"  success {summ['successes']}/{summ['runs']} = {summ['success_rate'] * 100:.1f} % "
             f"(no contact, >= {MIN_CLEARANCE_M:g} m from the wall, ends {args.expect})",
             f"  runs' own CPU time {summ['run_cpu_time_s']['total']:.0f} s, "
             f"{summ['run_cpu_time_s']['mean']:.1f} s a run",
             f"  collisions {summ['collisions']} in {summ['runs_with_collision']} runs; closest approach "
             f"{summ['closest_wall_m']:.2f} m (1st percentile {summ['closest_wall_m_p01']:.2f} m, "
             f"median {summ['closest_wall_m_median']:.2f} m)",
             "  by fault: " + ", ".join(f"{k} {v['successes']}/{v['runs']}" for k, v in summ["by_fault"].items()),
             f"  worst {len(bad)} runs (re-run one: {PROG.split()[0]} campaign {args.scenario} --runs {args.runs} "
             f"--seed {args.seed}" + (f" --duration {dur:g}" if args.duration is not None else "")
             + (f" --fault-probability {args.fault_probability:g}"
                if args.fault_probability != FAULT_PROBABILITY else "")
             + (f" --sonar-loss-in-current {args.sonar_loss_in_current:g}"
                if args.sonar_loss_in_current != SONAR_LOSS_IN_CURRENT_PROBABILITY else "")
             + " --write-scenario INDEX run.toml && sonarservo run run.toml"
             + (f" --fidelity {args.fidelity}" if args.fidelity != "image" else "") + "):"]
    for r in bad:
        lines.append(f"    #{r['index']:<4} seed {r['seed']:<10} {'ok  ' if r['success'] else 'FAIL'} closest "
                     f"{(r['closest_wall_m'] or math.nan):5.2f} m  fault {r['fault'] or '-':<18} {r['why']}")
    report = {"summary": summ, "worst": bad, "runs": rows}
    if args.json == "-":
        print(json.dumps(jsonable(report), indent=1))
    else:
        print("\n".join(lines))
        if args.json:
            with open(args.json, "w", encoding="utf-8") as fh:
                json.dump(jsonable(report), fh, indent=1)
    if args.csv:
        with open(args.csv, "w", newline="", encoding="utf-8") as fh:
            wr = csv.DictWriter(fh, CSV_FIELDS, extrasaction="ignore")
            wr.writeheader()
            wr.writerows(rows)
    return 0 if summ["successes"] == summ["runs"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
