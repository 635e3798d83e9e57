"""The engine's whole state, for a recording's start: :func:`snapshot` and :func:`restore`.

A recording begun in mid-session (the console's ``R``, the core's ``record`` command) starts
from an engine that has flown for a while: setpoints and gains changed, a step test running,
the estimator's history, the integrators, the mode and every timer and latch of the mode
logic. :func:`snapshot` takes all of it, as JSON (:meth:`EngineState.as_json`, the
recording's ``/sonarservo/state`` message beside the start configuration), and
:func:`restore` puts it into a fresh engine built from that configuration, so that the
replay (:mod:`tools.replay`) goes on from exactly where the recording began: every tick
identical, bit for bit.

Nothing can be forgotten silently. The engine's own attributes that are state are
:data:`ENGINE_STATE`; each part with state of its own (:data:`COMPONENTS`: the wall follower,
the estimator, the detector and its gate, the consistency and surge monitors, the tuning
journal) says what its state is with its ``state()`` method and takes it back with
``restore(state)``. Every other attribute of the engine and of those parts is in
:data:`NOT_STATE`, the one list of what is configuration (rebuilt from the recorded
configuration), derived (recomputed before it is used) or ephemeral (wall-clock timing,
display); tests/test_engine_state.py runs an engine through a busy session and fails on any
attribute that is in neither.

The values are encoded exactly (:func:`encode`): floats by their shortest repr (which reads
back to the same double), NaN and infinities, numpy arrays by their bytes, tuples, deques,
sets, enums, the core's dataclasses and named tuples by type (only types of ``core`` are
ever rebuilt from a file).
"""
from __future__ import annotations

import base64
import dataclasses
import enum
import importlib
import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from core.fusion import ATT_VERDICT_STATE, DVL_RETEST_STATE, FLOOR_RUN_STATE, GYRO_VERDICT_STATE

#: the schema version of :class:`EngineState` (a recording with another one is refused)
STATE_VERSION = 3   # 2: the mode machine's state one record, mode_state; 3: WALL END's runs in time

#: the engine's own attributes that are state (everything else is in NOT_STATE["engine"])
ENGINE_STATE = (
    # the mode machine: the mode, its reason, the operator's arm, the failsafe, lost-wall,
    # evasion and IDENT sub-states (core.engine.machine.ModeState), the ladder's timers
    "mode_state", "_armed_t", "_health_t",
    # the wall's situation (perception)
    "_end_ahead", "_corner", "_situation_t", "_end_near_since", "_clear_since", "_candidate",
    "_corner_run", "_pre_turn", "corners_turned", "_end_hold",
    # the watchdog
    "_nav_t", "_down_since", "_stale_alerted", "_autopilot", "_sat_since", "_sat_alerted",
    "_consistency_alerted", "_depth_alert_t",
    # the engine clock, the estimate and the last fix, the last tick's outputs
    "t", "estimate", "last_fix", "tau", "tau_raw", "saturated", "tau_i", "errors",
    "ydot_d_in_force",
    # the depth law held above the floor (core.engine.commands ``_hold_depth``)
    "_floor_hold",
    # SEARCHING's position hold (core.station: its dead-reckoned drift and integrals)
    "station_hold",
    # a scanning sonar's (core.engine.scanning): the sector in force, the sweep being gathered
    # and the head's direction, the dead reckoning of the de-skew, the per-beam update
    "scan_plan", "_sweep", "_sweep_dir", "_last_alpha", "_plan_sent_t", "odometry",
    "beam_updater", "beam_returns", "sweeps", "_gated_run",
    # the beams refused at intake, the last beam taken's time, the last refusal's alert
    "beams_refused", "_last_beam_t", "_beam_alert_t",
    # counters, the alerts list, the revert target (save_defaults changes it)
    "frame_id", "fixes_accepted", "fixes_rejected", "sonar_beams", "alerts", "_defaults",
    # the detector's last settings change (LOST WALL's reason names one made since the last fix)
    "_detector_change",
    # the link faults' spans of the last LINK_FAULT_WINDOW_S (core.engine.ladder)
    "_link_faults",
)

#: the engine's parts with state of their own (``state()`` / ``restore()``), by attribute path
COMPONENTS = ("follower", "fusion", "detector", "detector._gate", "consistency",
              "surge_monitor", "tuning")

CONFIG, DERIVED, EPHEMERAL = "configuration", "derived", "ephemeral"

#: every attribute of the engine and its parts that is not state: what it is, and why. The one
#: list (with ENGINE_STATE and the parts' ``state()``) of where each attribute goes.
NOT_STATE: dict[str, dict[str, tuple[str, str]]] = {
    "engine": {
        "link": (CONFIG, "the vehicle link: wiring (a replay's is the recording)"),
        "config": (CONFIG, "EngineConfig: the recording's start configuration"),
        "model": (CONFIG, "the nominal model, EngineConfig.model"),
        "recorder": (CONFIG, "wiring"),
        "_walk_of": (DERIVED, "the tick's ladder of each mode flown, built from the mode table "
                              "at its first tick in it (core.engine.ladder)"),
        "_calm_plan_of": (DERIVED, "the names of what each mode's walk judges, for its calm "
                                   "(core.engine.ladder, built with _walk_of)"),
        "_calm": (DERIVED, "what a quiet tick checks instead of the walk, built after a walk "
                           "that took no row (core.engine.machine.Calm); None: the next walks"),
        "scan_planner": (CONFIG, "ScanPlanner: EngineConfig.scan and the look-ahead, no state"),
        "sweep_trace": (EPHEMERAL, "display: the last beams for the console's sweep (telemetry)"),
        "_wall_clock": (CONFIG, "wiring: the wall clock for loop timing"),
        "_truth": (CONFIG, "simulator only: the truth for display and scoring"),
        "stats": (EPHEMERAL, "loop timing on the wall clock"),
        "_last_tick_t": (EPHEMERAL, "only the loop-period statistic"),
        "sent_monotonic": (EPHEMERAL, "wall clock of the last thrust command"),
        "_frame": (EPHEMERAL, "the latest frame, for display (its fix is last_fix)"),
        "frame_fix": (EPHEMERAL, "the latest frame's fix as the detector judged it, before a "
                                 "turn re-references it (last_fix): a run's second-line count"),
        "_tick_samples": (DERIVED, "the samples of the last tick, counted again every tick"),
        "_report_link": (CONFIG, "wiring: the link whose optional report was looked up"),
        "_report_to": (CONFIG, "wiring: that link's report method, or None"),
        "_dvl_alert_t": (EPHEMERAL, "when the DVL's physics gate last alerted (its alerts' "
                                    "rate only; a key added after STATE_VERSION 3's recordings)"),
        "_gyro_alert_t": (EPHEMERAL, "when the gyro's refusals last alerted (their rate only)"),
        "_report_error": (EPHEMERAL, "the last failure of the link's report (display)"),
        "_journal_t": (EPHEMERAL, "within a tick only: its time for the law to take it into "
                                  "the tuning journal (NaN between ticks, and once the law "
                                  "took it)"),
        "_look": (EPHEMERAL, "within a tick only: a quiet tick's surge look left to its law"),
        "_thrust_on": (EPHEMERAL, "within a tick only: whether its thrust is sent, judged "
                                  "before its law"),
        "_kit": (EPHEMERAL, "the quiet stretch under way: its kit of the engine's arrays "
                            "(core.engine.stretch; its objects made at its end)"),
        "_kit_c0": (EPHEMERAL, "wall clock of the stretch's last made ticks (timing only)"),
        "_kit_calm": (DERIVED, "the calm the stretch's kit was made for"),
        "_kit_law": (DERIVED, "the stretch's law: its along-wall speed (core.engine.stretch)"),
        "_kit_seen": (EPHEMERAL, "the stretch's calls made into objects (end_stretch)"),
        "_kit_synced": (EPHEMERAL, "the stretch's ticks made into objects (end_stretch)"),
        "_kit_arrays": (EPHEMERAL, "the stretch kit's own arrays, made once (core.engine.stretch)"),
        "stretch_on": (CONFIG, "the stretch's switch (SONARSERVO_STRETCH), read once"),
    },
    "follower": {
        "lever_arm": (CONFIG, "EngineConfig.lever_arm"),
        "_model": (CONFIG, "EngineConfig.model"),
        "approach_speed_mps": (CONFIG, "EngineConfig.approach_speed_mps"),
        "depth_limit": (DERIVED, "the depth law's floor, made again every tick from the "
                                 "fusion's water depth (Engine._hold_depth)"),
        "_k": (DERIVED, "the gains in force as the compiled laws take them, kept by identity"),
        "_work": (DERIVED, "_I, _fi, _sat and _steady in one array (those four are its "
                           "views), and the last tick's raw thrust and integral force (the "
                           "engine's state holds them)"),
        "_tau_raw": (DERIVED, "a view of _work: the last tick's raw thrust"),
        "_f_I": (DERIVED, "a view of _work: the last tick's integral force"),
    },
    "fusion": {
        "lever_arm": (CONFIG, "EngineConfig.lever_arm"),
        "_lz": (CONFIG, "lever_arm's z (its x and y in _st)"),
        "_st": (DERIVED, "the estimator's array: the last tick's estimate (built by propagate "
                         "again), the latest samples' floats and the last fix (the state's "
                         "_dvl ... _fix_var, read from it) and the history's place in _ring"),
        "_stv": (DERIVED, "_st as a memoryview (the intake's stores)"),
        "floor_stated_m": (CONFIG, "EngineConfig.floor_depth_m (in _st)"),
        "dvl_max_altitude_m": (CONFIG, "EngineConfig.dvl_max_altitude_m (in _st)"),
        "_est_v": (DERIVED, "a view of _st: the last tick's estimate"),
        "_ring": (DERIVED, "the tick history's ring (the state's _ticks, made from it)"),
        "_dvl_s": (DERIVED, "the state's _dvl (its property's)"),
        "_gyro_s": (DERIVED, "the state's _gyro (its property's)"),
        "_att_q": (DERIVED, "the state's _att_hist (its property's)"),
        "_att_s": (DERIVED, "the state's _att (its property's)"),
        "_depth_s": (DERIVED, "the state's _depth (its property's)"),
        "dvl_refused": (EPHEMERAL, "the DVL's physics gate's refusals counted (display and "
                                   "alerts; a key added after STATE_VERSION 3's recordings)"),
        "last_dvl_refusal": (EPHEMERAL, "the DVL's physics gate's last refusal (display)"),
        "dvl_retaken": (EPHEMERAL, "why the re-test took the DVL again: the engine's alert "
                                   "empties it the tick it is set"),
        "gyro_refused": (EPHEMERAL, "the gyro's refusals counted (display and alerts)"),
        "last_gyro_refusal": (EPHEMERAL, "the gyro's last refusal (display)"),
        "last_gyro_refusal_t": (EPHEMERAL, "its sample's time (a stale gyro's reason)"),
        "gyro_retaken": (EPHEMERAL, "why the re-test took the gyro again: the engine's alert "
                                    "empties it the tick it is set"),
    },
    "detector": {
        "_compare_fits": (CONFIG, "whether the alternative fits run: display only"),
        "ahead": (CONFIG, "wiring: where a replay's frames' first half of detection comes "
                          "from (tools.replay_ahead), None otherwise"),
    },
    "detector._gate": {},
    "consistency": {
        "limit": (CONFIG, "the constructor's"),
    },
    "surge_monitor": {
        "model": (CONFIG, "EngineConfig.model"),
        "config": (CONFIG, "the constructor's"),
        "_m11": (CONFIG, "the model's M_11, read once"),
        "_k": (CONFIG, "the model's M, Dl, Dq and the config's thresholds as the compiled "
                       "step takes them"),
        "_head": (DERIVED, "where the window starts in its ring _buf (state() gives the "
                           "window's entries in order; restore() starts them at 0)"),
        "_n": (DERIVED, "the window's entries in its ring _buf (likewise)"),
        "_st": (DERIVED, "_head, _n and the state() items _sum_f ... faulty_since as one "
                         "vector for the compiled step (each read and set by its name)"),
    },
    "tuning": {
        "tau_max": (CONFIG, "the model's"),
        "settle_s": (CONFIG, "the constructor's"),
        "bounds": (CONFIG, "the constructor's"),
        "_band": (CONFIG, "from bounds"),
        "_record": (CONFIG, "wiring: the engine's recorder"),
        "_objs": (DERIVED, "the setpoint and gains last seen, by identity: compared by value "
                           "when they differ"),
    },
}


class StateError(ValueError):
    """A state record that cannot be restored (named: version, part, key, type)."""


# ---------------------------------------------------------------------------- encoding
_TAGS = ("$f", "$i", "$t", "$q", "$s", "$a", "$g", "$e", "$d", "$n", "$o", "$m")
_BIG = 2 ** 53


_TYPE_NAMES: dict[type, str] = {}


def _type_name(cls: type) -> str:
    name = _TYPE_NAMES.get(cls)
    if name is None:
        name = _TYPE_NAMES[cls] = f"{cls.__module__}:{cls.__qualname__}"
    return name


def _core_type(name: str) -> type:
    """The class ``module:qualname`` names; only the core's (never anything else a file names)."""
    mod, _, qual = name.partition(":")
    if not (mod == "core" or mod.startswith("core.")) or not qual:
        raise StateError(f"type {name!r}: not a type of the core")
    try:
        obj: Any = importlib.import_module(mod)
        for part in qual.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as exc:
        raise StateError(f"type {name!r}: {exc}") from None
    if not isinstance(obj, type):
        raise StateError(f"type {name!r}: not a class")
    return obj


def _fields(obj: Any) -> list[str]:
    names: list[str] = []
    for cls in type(obj).__mro__:
        for s in getattr(cls, "__slots__", ()):
            if s not in ("__dict__", "__weakref__") and s not in names and hasattr(obj, s):
                names.append(s)
    names += [k for k in getattr(obj, "__dict__", {}) if k not in names]
    return names


def encode(v: Any) -> Any:
    """``v`` as JSON values that :func:`decode` turns back into an equal value, bit for bit."""
    t = type(v)   # the common plain types first, by exact type (the snapshot's hot path)
    if t is float:
        return v if math.isfinite(v) else {"$f": repr(v)}
    if v is None or t is bool or t is str:
        return v
    if t is int:
        return v if abs(v) < _BIG else {"$i": str(v)}
    if t is list:
        return [encode(x) for x in v]
    if t is tuple:
        return {"$t": [encode(x) for x in v]}
    if t is dict and all(type(k) is str and not k.startswith("$") for k in v):
        return {k: encode(x) for k, x in v.items()}
    return _encode_other(v)


def _encode_other(v: Any) -> Any:
    if type(v) is np.float64:   # kept a numpy scalar: its arithmetic is numpy's
        return {"$g": "<f8", "v": encode(float(v))}
    if isinstance(v, np.generic):
        return {"$g": v.dtype.str, "b": base64.b64encode(v.tobytes()).decode("ascii")}
    if isinstance(v, enum.Enum):
        return {"$e": _type_name(type(v)), "v": v.value}
    if isinstance(v, np.ndarray):
        a = np.ascontiguousarray(v)
        return {"$a": base64.b64encode(a.tobytes()).decode("ascii"), "dtype": a.dtype.str,
                "shape": list(a.shape)}
    if isinstance(v, list):
        return [encode(x) for x in v]
    if isinstance(v, tuple) and hasattr(v, "_fields"):
        return {"$n": _type_name(type(v)), "v": [encode(x) for x in v]}
    if isinstance(v, tuple):
        return {"$t": [encode(x) for x in v]}
    if isinstance(v, deque):
        return {"$q": [encode(x) for x in v], "maxlen": v.maxlen}
    if isinstance(v, (set, frozenset)):
        return {"$s": sorted((encode(x) for x in v), key=repr), "frozen": isinstance(v, frozenset)}
    if isinstance(v, dict):
        if all(isinstance(k, str) and not k.startswith("$") for k in v):
            return {k: encode(x) for k, x in v.items()}
        return {"$m": [[encode(k), encode(x)] for k, x in v.items()]}
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {"$d": _type_name(type(v)),
                "v": {f.name: encode(getattr(v, f.name)) for f in dataclasses.fields(v)}}
    if type(v).__module__.startswith("core.") and _fields(v):
        return {"$o": _type_name(type(v)), "v": {k: encode(getattr(v, k)) for k in _fields(v)}}
    raise StateError(f"cannot record a {type(v).__module__}.{type(v).__qualname__} ({v!r:.60})")


def _bare(cls: type, values: dict) -> Any:
    """An instance of ``cls`` with ``values`` set, its constructor not run (a frozen
    dataclass' checks ran when the value was made)."""
    obj = object.__new__(cls)
    for k, x in values.items():
        object.__setattr__(obj, k, x)
    return obj


def decode(v: Any) -> Any:
    """The value :func:`encode` encoded."""
    if isinstance(v, list):
        return [decode(x) for x in v]
    if not isinstance(v, dict):
        return v
    tag = next((k for k in v if k in _TAGS), None)
    if tag is None:
        return {k: decode(x) for k, x in v.items()}
    x = v[tag]
    try:
        if tag == "$f":
            if x not in ("nan", "inf", "-inf"):
                raise StateError(f"$f {x!r}: not nan, inf or -inf")
            return float(x)
        if tag == "$i":
            return int(x)
        if tag == "$t":
            return tuple(decode(e) for e in x)
        if tag == "$q":
            return deque((decode(e) for e in x), maxlen=v.get("maxlen"))
        if tag == "$s":
            items = (decode(e) for e in x)
            return frozenset(items) if v.get("frozen") else set(items)
        if tag == "$m":
            return {decode(k): decode(e) for k, e in x}
        if tag == "$a":
            a = np.frombuffer(base64.b64decode(x), dtype=np.dtype(v["dtype"]))
            return a.reshape(v["shape"]).copy()
        if tag == "$g":
            if "b" in v:
                return np.frombuffer(base64.b64decode(v["b"]), dtype=np.dtype(x))[0]
            return np.dtype(x).type(decode(v["v"]))
        cls = _core_type(x)
        if tag == "$e":
            if not issubclass(cls, enum.Enum):
                raise StateError(f"type {x!r}: not an enumeration")
            return cls(v["v"])
        if tag == "$n":
            if not (issubclass(cls, tuple) and hasattr(cls, "_fields")):
                raise StateError(f"type {x!r}: not a named tuple")
            return cls(*(decode(e) for e in v["v"]))
        if tag == "$d":
            if not dataclasses.is_dataclass(cls):
                raise StateError(f"type {x!r}: not a dataclass")
            names = {f.name for f in dataclasses.fields(cls)}
            added = FIELDS_ADDED_SINCE.get(x, {})
            if not set(v["v"]) <= names or not names - set(v["v"]) <= set(added):
                raise StateError(f"type {x!r}: fields {sorted(v['v'])} are not {sorted(names)}")
            return _bare(cls, {**added, **{k: decode(e) for k, e in v["v"].items()}})
        # "$o": a plain object of the core (the tuning journal's segment)
        return _bare(cls, {k: decode(e) for k, e in v["v"].items()})
    except StateError:
        raise
    except (TypeError, ValueError, KeyError, AttributeError) as exc:
        raise StateError(f"{tag} value {str(x)[:60]!r}: {type(exc).__name__}: {exc}") from None


# ---------------------------------------------------------------------------- the state
@dataclass(frozen=True)
class EngineState:
    """The engine's state at core time ``t``: ``parts`` maps "engine" and each of
    :data:`COMPONENTS` to its attributes, encoded (:func:`encode`)."""

    t: float
    parts: dict
    version: int = STATE_VERSION

    def as_json(self) -> dict:
        """The recording's ``/sonarservo/state`` message (strict JSON)."""
        return {"t": self.t, "version": self.version, "parts": self.parts}

    @classmethod
    def from_json(cls, d: Any, where: str = "state") -> "EngineState":
        """The state a ``/sonarservo/state`` message holds; StateError naming what is wrong."""
        if not isinstance(d, dict):
            raise StateError(f"{where}: expected an object, got {type(d).__name__}")
        if d.get("version") != STATE_VERSION:
            raise StateError(f"{where}: version {d.get('version')!r}; this software reads "
                             f"version {STATE_VERSION}")
        parts, t = d.get("parts"), d.get("t")
        if not isinstance(parts, dict) or not isinstance(t, (int, float)) or isinstance(t, bool):
            raise StateError(f"{where}: needs 't' (s) and 'parts'")
        missing = [p for p in ("engine",) + COMPONENTS if p not in parts]
        if missing:
            raise StateError(f"{where}: parts {', '.join(missing)} missing")
        return cls(float(t), parts)


def component(engine: Any, path: str) -> Any:
    """The part of ``engine`` at ``path`` (``"detector._gate"``)."""
    obj = engine
    for name in path.split("."):
        obj = getattr(obj, name)
    return obj


def snapshot(engine: Any) -> EngineState:
    """The engine's whole state now (between two ticks; a quiet stretch under way made into
    its objects first: ``Engine.end_stretch``, core.engine.stretch)."""
    end = getattr(engine, "end_stretch", None)
    if end is not None:
        end()
    parts = {"engine": encode({k: getattr(engine, k) for k in ENGINE_STATE})}
    for path in COMPONENTS:
        parts[path] = encode(component(engine, path).state())
    return EngineState(float(engine.t), parts)


#: state added since version 3's first recordings, by part: what a recording without it
#: restores (a state of its time: a false corner's confirmation and revert, session 15)
ADDED_SINCE = {"engine": {"_corner_run": None, "_pre_turn": None, "_detector_change": None,
                          "_end_hold": None, "_link_faults": (),
                          "beams_refused": 0, "_last_beam_t": -math.inf,
                          "_beam_alert_t": -math.inf, "_floor_hold": None},
               "follower": {"integral_from": math.nan, "_steady": 0.0},
               "detector._gate": {"_gated": []},
               "fusion": {"_dvl_against_run": 0.0, "_dvl_against_t": 0.0,
                          "_dvl_against_rate": 0.0, "_dvl_ref_t": 0.0, "_dvl_ref_d": 0.0,
                          **dict.fromkeys(DVL_RETEST_STATE, 0.0),
                          **dict.fromkeys(GYRO_VERDICT_STATE, 0.0),
                          "_floor_seen_m": math.inf, "_floor_seen_t": 0.0,
                          **dict.fromkeys(ATT_VERDICT_STATE, 0.0), "_att_hist": (),
                          **dict.fromkeys(FLOOR_RUN_STATE, 0.0)}}


#: state removed since version 3's first recordings, by part: read from such a recording and
#: dropped (``_cut_watch``: the distance a surge FAILSAFE's cut watched closing; session 18
#: removed the cut, a surge fault never disarms)
REMOVED_SINCE = {"engine": ("_cut_watch",)}


#: fields added to the core's dataclasses since version 3's first recordings, by type: what a
#: recording without one restores (a FAILSAFE of its time never kept clear through a link
#: fault, session 18)
FIELDS_ADDED_SINCE = {"core.engine.machine:FailsafeState": {"link_fault": False},
                      "core.engine.machine:EvasionState": {"along_m": 0.0, "turn_to": None}}


def restore(engine: Any, state: EngineState) -> None:
    """Put ``state`` into ``engine`` (built from the same configuration, not yet ticked).
    Every part is decoded and checked before anything is set: on a StateError nothing
    changed. A part without an attribute of :data:`ADDED_SINCE` takes its value there; one of
    :data:`REMOVED_SINCE` is dropped."""
    decoded = {}
    for path in ("engine",) + COMPONENTS:
        want = set(ENGINE_STATE) if path == "engine" else set(component(engine, path).state())
        values = decode(state.parts[path])
        if not isinstance(values, dict):
            raise StateError(f"state part {path}: expected an object")
        for k, v in ADDED_SINCE.get(path, {}).items():
            values.setdefault(k, v)
        for k in REMOVED_SINCE.get(path, ()):
            values.pop(k, None)
        if set(values) != want:
            missing, extra = sorted(want - set(values)), sorted(set(values) - want)
            raise StateError(f"state part {path}: " + "; ".join(
                s for s in (f"missing {', '.join(missing)}" if missing else "",
                            f"unknown {', '.join(extra)}" if extra else "") if s))
        decoded[path] = values
    if getattr(engine, "_kit", None) is not None:   # (a stretch's kit: of the state replaced)
        engine._kit = None
    for k, v in decoded.pop("engine").items():
        setattr(engine, k, v)
    for path, values in decoded.items():
        component(engine, path).restore(values)
