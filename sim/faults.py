"""Fault injection for simulated runs: a scenario's ``[[faults]]``, applied on the simulation clock.

Each fault has a ``kind``, a ``start_s`` and a ``duration_s`` (active over
``[start_s, start_s + duration_s)``), the keys of its kind (:data:`FAULT_KINDS`, validated by
:func:`parse_faults` with :mod:`core.validate`), and optionally ``rearm_after_s``: the
operator re-arms this long after the fault has cleared if the engine is then in FAILSAFE
(retried once a second for 10 s; a FAILSAFE that begins after those 10 s is not this fault's
and is left alone), as an operator acknowledging a failsafe would.

=====================  ===========================================================================
kind                   what reaches the engine (docs/SCENARIOS.md "Faults")
=====================  ===========================================================================
sonar_blackout         no sonar frames (the head goes silent; its link stays up)
clutter_storm          every frame gets ``blobs`` bright patches (``level`` 0-255, ``size_m``
                       across) at random ranges and bearings: fish, bubbles, a passing hull
dvl_lock_loss          DVL samples ``valid = False``, velocities NaN (bottom lock lost)
gyro_invalid           gyro samples with the BIT flag ``valid = False``
depth_spikes           each depth sample, with ``probability``, off by +-``magnitude_m``
serial_garbage         the gyro's serial line: every record is encoded with the real DSP-3000
                       codec, ``bytes_per_s`` random bytes are spliced into the stream and each
                       byte flipped with ``flip_probability``; what the real streaming decoder
                       (:class:`core.protocols.dsp3000.Dsp3000Stream`) makes of it is delivered
                       (lost records, and corrupted digits that still decode); decode errors
                       show in the gyro's link health
unplugged              ``device`` (dvl, gyro, attitude, depth, sonar): its samples stop and its
                       link health reads ``connected = False`` ("unplugged")
thruster               ``axis`` (X, Y, Z, N): ``mode`` "weak" (thrust x ``gain``) or "stuck"
                       (held at the command it had when the fault began)
current_surge          ``speed_mps`` towards ``direction_deg`` added to the current
heartbeat_loss         the autopilot's heartbeat lost, the vehicle armed still: the link reads as
                       the hardware link does (``sim.link.HeartbeatLossLink``: ``armed`` False,
                       its ``fault`` named, for as long as the fault is on); the engine holds
                       neutral thrust as for a real link fault
console_disconnect     lockstep runs have no console: the command channel goes silent (the
                       scenario's ``[[schedule]]`` changes due in the window arrive when it
                       reconnects). A ``sonarservo core`` losing its console is a process-lifetime
                       matter (core.lifetime, tests/test_core_faults.py)
command_flood          ``rate_hz`` messages/s from ``clients`` local clients, a mix of nested JSON,
                       non-JSON, unknown ops, an x_d inside the standoff and harmless sets, through
                       the channel's own path: :func:`core.channel.parse_command`, at most
                       :class:`core.channel.CommandBudget` ``max_commands`` per tick (fair
                       round-robin over the clients, each holding at most ``QUEUE_LIMIT`` waiting,
                       the rest dropped as a full socket would), each client's token bucket on
                       the simulation clock, then ``Engine.command``
=====================  ===========================================================================

Randomness: the simulator's ``outliers`` stream (:data:`sim.simulator.RNG_STREAMS`), drawn
only while a fault is active, so a scenario without faults draws nothing from it.
"""
from __future__ import annotations

import bisect
import dataclasses
import json
import math
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from core.messages import (AttitudeSample, DepthSample, DvlSample, GyroSample, SonarBeam,
                           SonarDetection, SonarFrame)

if TYPE_CHECKING:
    from core.channel import CommandBudget
from core.validate import ParameterError, bounded, choice, integer

DEVICES = ("dvl", "gyro", "attitude", "depth", "sonar")
AXES = ("X", "Y", "Z", "N")
#: messages one flooding client may have waiting (a socket's high-water mark); more are lost
QUEUE_LIMIT = 1000
#: (lo, hi, default, unit) of a number key, or a tuple of choices with the default first
_Spec = tuple
FAULT_KINDS: dict[str, dict[str, _Spec]] = {
    "sonar_blackout": {},
    "clutter_storm": {"blobs": (1, 200, 20, "int"), "level": (1.0, 255.0, 230.0, ""),
                      "size_m": (0.02, 2.0, 0.3, "m")},
    "dvl_lock_loss": {},
    "gyro_invalid": {},
    "depth_spikes": {"probability": (0.0, 1.0, 0.2, ""), "magnitude_m": (0.0, 50.0, 1.0, "m")},
    "serial_garbage": {"line": ("gyro",), "bytes_per_s": (0.0, 1e5, 2000.0, "B/s"),
                       "flip_probability": (0.0, 1.0, 1e-3, "")},
    "unplugged": {"device": DEVICES},
    "thruster": {"axis": AXES, "mode": ("weak", "stuck"), "gain": (0.0, 1.0, 0.5, "")},
    "current_surge": {"speed_mps": (0.0, 2.0, 0.2, "m/s"), "direction_deg": (-360.0, 360.0, 0.0, "deg")},
    "console_disconnect": {},
    "heartbeat_loss": {},
    "command_flood": {"rate_hz": (1.0, 1e5, 20000.0, "Hz"), "clients": (1, 64, 4, "int")},
}
#: the flood's messages that never change (:meth:`FaultInjector._flood_message`): 2 kB
#: nested 1000 deep, an unknown op, an x_d inside the standoff
FLOOD_NESTED = b"[" * 1000 + b"]" * 1000
FLOOD_UNKNOWN_OP = json.dumps({"op": "launch"}).encode()
FLOOD_X_D = json.dumps({"op": "set", "key": "x_d", "value": 0.3}).encode()
COMMON_KEYS = ("kind", "start_s", "duration_s", "rearm_after_s")
REARM_TRIES = 10
#: a sample's type -> the device an ``unplugged`` fault names
_DEVICE_OF = {DvlSample: "dvl", GyroSample: "gyro", AttitudeSample: "attitude",
              DepthSample: "depth", SonarFrame: "sonar", SonarDetection: "sonar",
              SonarBeam: "sonar"}
#: a sample's type -> the kinds besides its device's ``unplugged`` that drop or alter it
#: (:meth:`FaultInjector._one`); a sample of another type passes every fault as it is
_KINDS_OF = {DvlSample: ("dvl_lock_loss",), GyroSample: ("gyro_invalid", "serial_garbage"),
             AttitudeSample: (), DepthSample: ("depth_spikes",),
             SonarFrame: ("sonar_blackout", "clutter_storm"),
             SonarDetection: ("sonar_blackout", "clutter_storm"), SonarBeam: ("sonar_blackout",)}
#: the kinds that drop or alter samples (:meth:`FaultInjector.filter`): a sample at a time none
#: of them is active at passes as it is, with no draw from the outliers stream
SAMPLE_KINDS = frozenset({"unplugged"}.union(*_KINDS_OF.values()))


#: the kinds a lockstep stretch's period never meets while they are on (:meth:`FaultInjector.
#: quiet_until`): they act on sonar frames at their delivery, which a stretch leaves to a
#: Python period (``sim.simulator.SIM_SONAR``), or set the simulator's current once at their
#: start and once at their end (:meth:`FaultInjector.before_step`, a change quiet_until waits
#: for)
KIT_QUIET_KINDS = frozenset({"sonar_blackout", "clutter_storm", "current_surge"})


@dataclass(frozen=True, slots=True)
class Fault:
    """One validated fault: ``kind``, active over [start_s, start_s + duration_s), its keys
    (``params``, every key of its kind filled in) and ``rearm_after_s`` (None: no re-arm)."""

    kind: str
    start_s: float
    duration_s: float
    params: dict
    rearm_after_s: float | None = None

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    def active(self, t: float) -> bool:
        return self.start_s <= t < self.end_s

    def as_toml(self) -> str:
        """This fault as a ``[[faults]]`` table (what :func:`parse_faults` reads back)."""
        lines = ["[[faults]]", f'kind = "{self.kind}"', f"start_s = {self.start_s!r}",
                 f"duration_s = {self.duration_s!r}"]
        if self.rearm_after_s is not None:
            lines.append(f"rearm_after_s = {self.rearm_after_s!r}")
        for k, v in self.params.items():
            lines.append(f'{k} = "{v}"' if isinstance(v, str) else f"{k} = {v!r}")
        return "\n".join(lines)


def parse_fault(item: Any, duration_s: float) -> Fault:
    """One ``[[faults]]`` table, validated; ValueError ``key: why`` (the caller adds where)."""
    if not isinstance(item, dict):
        raise ParameterError("must be a table")
    if "kind" not in item:
        raise ParameterError(f"kind: missing; one of {', '.join(FAULT_KINDS)}")
    kind = choice("kind", item["kind"], tuple(FAULT_KINDS))
    spec = FAULT_KINDS[kind]
    for k in item:
        if k not in COMMON_KEYS and k not in spec:
            known = ", ".join(list(COMMON_KEYS) + list(spec))
            raise ParameterError(f"{k}: unknown key for kind {kind!r}; known: {known}")
    for k in ("start_s", "duration_s"):
        if k not in item:
            raise ParameterError(f"{k}: missing (s)")
    start = bounded("start_s", item["start_s"], 0.0, duration_s, unit="s", hi_open=True)
    dur = bounded("duration_s", item["duration_s"], 0.0, 36000.0, lo_open=True, unit="s")
    rearm = item.get("rearm_after_s")
    if rearm is not None:
        rearm = bounded("rearm_after_s", rearm, 0.0, 3600.0, unit="s")
    params: dict = {}
    for k, sp in spec.items():
        if len(sp) == 4 and not isinstance(sp[0], str):
            lo, hi, default, unit = sp
            v = item.get(k, default)
            params[k] = (integer(k, v, lo, hi) if unit == "int" else
                         bounded(k, v, lo, hi, unit=unit))
        else:
            if k not in item and len(sp) > 1 and k in ("device", "axis"):
                raise ParameterError(f"{k}: missing; one of {', '.join(sp)}")
            params[k] = choice(k, item.get(k, sp[0]), sp)
    return Fault(kind, start, dur, params, rearm)


def parse_faults(items: Any, duration_s: float) -> tuple[Fault, ...]:
    """The ``[[faults]]`` array, validated; ValueError ``faults #i: key: why``."""
    if not isinstance(items, list):
        raise ParameterError("must be an array of tables ([[faults]])")
    out = []
    for i, item in enumerate(items):
        try:
            out.append(parse_fault(item, duration_s))
        except ValueError as exc:
            raise ParameterError(f"faults #{i + 1}: {exc}") from None
    return tuple(out)


class FaultInjector:
    """Applies faults to one simulated run.

    :class:`sim.link.SimLink` passes every sample through :meth:`filter` and asks
    :meth:`disconnected` for link health; :meth:`before_step` sets the simulator's thruster and
    current faults; the run loop calls :meth:`on_tick` after each engine tick (command path
    faults, operator re-arm) and :meth:`commands_blocked` before delivering its schedule.

    Parameters
    ----------
    faults : sequence of Fault
    rng : numpy.random.Generator
        The simulator's ``outliers`` stream.
    budget : CommandBudget or None
        The channel's per-tick budget for the command flood (None: its defaults).
    """

    def __init__(self, faults, rng: np.random.Generator, budget: CommandBudget | None = None) -> None:
        # the command channel (and the zmq it brings) and the gyro's serial decoder are loaded
        # only for a run with faults: a scenario without them never builds an injector
        from core.channel import CommandBudget, _TokenBuckets
        from core.protocols.dsp3000 import Dsp3000Stream
        self.faults = tuple(faults)
        self.rng = rng
        self.budget = budget or CommandBudget()
        self._gyro_stream = Dsp3000Stream()
        self._thr_state: dict[int, Any] = {}
        #: the current surges on at the last step (the current is set again only when they change)
        self._surge_on: tuple = ()
        self._rearm: dict[int, int] = {}
        self._buckets = _TokenBuckets(self.budget.rate_hz, self.budget.burst)
        self._queues: dict[int, deque[bytes]] = {}
        #: (kx, its harmless set message): made again only when the gains' kx is another float
        self._kx_message: tuple[Any, bytes] = (None, b"")
        self._has_flood = any(f.kind == "command_flood" for f in self.faults)
        self._vehicle_faults = any(f.kind in ("thruster", "current_surge") for f in self.faults)
        #: a sample's type -> [start, end) of each fault that may drop or alter a sample of
        #: that type (Fault.active's window)
        self._windows_of = {typ: tuple((f.start_s, f.end_s) for f in self.faults
                                       if f.kind in kinds or (f.kind == "unplugged"
                                                              and f.params["device"] == _DEVICE_OF[typ]))
                            for typ, kinds in _KINDS_OF.items()}
        #: every fault's start and end: which faults are on changes only where t crosses one
        self._edges = sorted({e for f in self.faults for e in (f.start_s, f.end_s)})
        #: kind -> (lo, hi, the faults of that kind on): the same for every t in [lo, hi)
        self._on_at: dict[str, tuple[float, float, tuple[Fault, ...]]] = {}
        self._thr_seen: tuple | None = None      # before_step's last thruster faults on
        #: (index, fault, first re-arm time, end of the operator's tries) of the re-arming faults
        self._rearms = tuple((i, f, f.end_s + f.rearm_after_s, f.end_s + f.rearm_after_s + REARM_TRIES * 1.0)
                             for i, f in enumerate(self.faults) if f.rearm_after_s is not None)
        self._flood_acc = 0.0
        self._rr = 0
        #: counters: samples dropped / altered, commands by fate, decode errors, re-arms
        self.stats = {"samples_dropped": 0, "samples_altered": 0, "decode_errors": 0,
                      "commands_sent": 0, "commands_handled": 0, "commands_refused": 0,
                      "commands_rate_limited": 0, "commands_lost_queue_full": 0,
                      "commands_waiting_max": 0, "rearms": 0, "frames_cluttered": 0}

    # ------------------------------------------------------------------ which are on
    def _on(self, kind: str, t: float) -> tuple[Fault, ...]:
        """The faults of ``kind`` active at ``t`` (:meth:`Fault.active`), found again only when
        ``t`` is outside the last answer's span between two faults' edges (which faults are
        on changes only at a start or an end): the same tuple for every t of a span."""
        got = self._on_at.get(kind)
        if got is not None and got[0] <= t < got[1]:
            return got[2]
        edges = self._edges
        i = bisect.bisect_right(edges, t)
        lo = edges[i - 1] if i else -math.inf
        hi = edges[i] if i < len(edges) else math.inf
        on = tuple(f for f in self.faults if f.kind == kind and f.active(t))
        if lo <= t < hi:   # (a NaN time is judged alone)
            self._on_at[kind] = (lo, hi, on)
        return on

    def disconnected(self, device: str, t: float) -> bool:
        """True while an ``unplugged`` fault has ``device`` off."""
        on = self._on("unplugged", t)
        return bool(on) and any(f.params["device"] == device for f in on)

    def heartbeat_lost(self, t: float) -> float | None:
        """How long the autopilot's heartbeat has been lost at ``t`` (a ``heartbeat_loss``
        fault on), s; None while it is not."""
        on = self._on("heartbeat_loss", t)
        return t - min(f.start_s for f in on) if on else None

    def commands_blocked(self, t: float) -> bool:
        """True while a ``console_disconnect`` fault is on (nothing arrives on the channel)."""
        return bool(self._on("console_disconnect", t))

    def quiet_until(self, t: float) -> float:
        """The time (s) until which this injector is quiet from ``t`` on, ``t`` itself when
        it is not quiet now: a lockstep stretch (``sim.link.SimLink.stretch_kit``) may run
        the control periods that end before it, whose every sample passes :meth:`filter`
        as it is, on which :meth:`before_step` changes nothing on the simulator and
        :meth:`on_tick`, :meth:`commands_blocked` and :meth:`disconnected` do and answer
        nothing.

        Not quiet at ``t``: a fault active but of :data:`KIT_QUIET_KINDS`, a thruster or
        current fault whose change :meth:`before_step` has yet to set on the simulator (one
        that began or ended since the last step; before the first step), a flood's messages
        still waiting, an operator's re-arm window (:data:`REARM_TRIES` s from ``end_s +
        rearm_after_s``). Else quiet until the next fault's start, an active one's end or a
        re-arm window's start."""
        if not t == t:
            return t
        until = math.inf
        for f in self.faults:
            if f.active(t):
                if f.kind not in KIT_QUIET_KINDS:
                    return t
                until = min(until, f.end_s)   # (its end a change: a current set back)
            elif f.start_s > t:
                until = min(until, f.start_s)
        if self._vehicle_faults and (self._on("thruster", t) is not self._thr_seen
                                     or self._on("current_surge", t) != self._surge_on):
            return t
        if self._has_flood and any(self._queues.values()):
            return t
        for _, _, t_first, t_over in self._rearms:
            if t_first <= t < t_over:
                return t
            if t_first > t:
                until = min(until, t_first)
        return until

    # ------------------------------------------------------------------ samples
    def filter(self, samples: list) -> list:
        """The samples as the engine receives them under the faults active at each one's time."""
        if not self.faults:
            return samples
        windows_of = self._windows_of
        out = []
        for s in samples:
            t = s.t
            for t0, t1 in windows_of.get(type(s), ()):
                if t0 <= t < t1:   # a fault that may drop or alter it is on: judged in full
                    out.extend(self._one(s))
                    break
            else:   # none on for its type (or no time to be on at): as _one would give it
                out.append(s)
        return out

    def _one(self, s: Any) -> list:
        t = s.t
        typ = type(s)
        dev = _DEVICE_OF.get(typ)
        if dev is not None and self.disconnected(dev, t):
            self.stats["samples_dropped"] += 1
            return []
        if typ is SonarBeam:   # a scanning sonar's beam: silent in a blackout (no clutter painted)
            if self._on("sonar_blackout", t):
                self.stats["samples_dropped"] += 1
                return []
            return [s]
        if typ is SonarFrame or typ is SonarDetection:   # a detection: fix fidelity
            if self._on("sonar_blackout", t):
                self.stats["samples_dropped"] += 1
                return []
            for f in self._on("clutter_storm", t):
                s = self._clutter(s, f) if typ is SonarFrame else self._clutter_detection(s, f)
            return [s]
        if typ is DvlSample and self._on("dvl_lock_loss", t):
            self.stats["samples_altered"] += 1
            nan = math.nan
            return [DvlSample(t, nan, nan, nan, valid=False, altitude=nan)]
        if typ is GyroSample:
            if self._on("gyro_invalid", t):
                self.stats["samples_altered"] += 1
                s = GyroSample(t, s.r, valid=False)
            on = self._on("serial_garbage", t)
            if on:
                return self._garbled_gyro(s, on[0])
            return [s]
        if typ is DepthSample:
            for f in self._on("depth_spikes", t):
                u, sign = self.rng.random(2)
                if u < f.params["probability"]:
                    self.stats["samples_altered"] += 1
                    s = DepthSample(t, s.z + (1.0 if sign < 0.5 else -1.0) * f.params["magnitude_m"])
            return [s]
        return [s]

    def _clutter(self, fr: SonarFrame, f: Fault) -> SonarFrame:
        """``blobs`` bright patches painted over the frame (the brighter of blob and image)."""
        img = fr.image.copy()
        n_bins, n_beams = img.shape
        p = f.params
        span = float(fr.bearings[-1] - fr.bearings[0]) if n_beams > 1 else 1.0
        u = self.rng.random((p["blobs"], 2))
        rr = np.arange(n_bins)
        for ur, ub in u:
            k0 = int(ur * n_bins)
            rng_m = fr.range_start + (k0 + 0.5) * fr.bin_m
            half_bins = max(1, int(round(0.5 * p["size_m"] / fr.bin_m)))
            half_beams = max(1, int(round(0.5 * p["size_m"] / max(rng_m, 0.1)
                                          / max(span / max(n_beams - 1, 1), 1e-6))))
            b0 = int(ub * n_beams)
            r_sl = slice(max(0, k0 - half_bins), min(n_bins, k0 + half_bins + 1))
            b_sl = slice(max(0, b0 - half_beams), min(n_beams, b0 + half_beams + 1))
            img[r_sl, b_sl] = np.maximum(img[r_sl, b_sl], np.uint8(p["level"]))
        del rr
        self.stats["frames_cluttered"] += 1
        return dataclasses.replace(fr, image=img)

    def _clutter_detection(self, det: SonarDetection, f: Fault) -> SonarDetection:
        """A clutter storm at fix fidelity: the same ``blobs`` drawn as on a frame (range and
        bearing uniform over a 0.3-8 m, 256-beam fan), each nearer than the wall taking the
        wall's first return from the beams it covers (``size_m`` across at its range): the
        wall's inliers drop by their share of the fan, the points stay (the blobs are
        returns). A geometric model, not measured on the image path."""
        p = f.params
        u = self.rng.random((p["blobs"], 2))
        if not math.isfinite(det.x) or det.inliers == 0:
            self.stats["frames_cluttered"] += 1
            return det
        beam = math.radians(120.0) / 255
        r = 0.3 + u[:, 0] * 7.7
        covered = np.minimum(256, 2 * np.maximum(1, np.round(0.5 * p["size_m"] / np.maximum(r, 0.1)
                                                             / beam)) + 1)
        lost = float(covered[r < det.x].sum()) / 256.0
        inl = int(round(det.inliers * max(0.0, 1.0 - lost)))
        self.stats["frames_cluttered"] += 1
        return dataclasses.replace(det, inliers=inl)

    def _garbled_gyro(self, s: GyroSample, f: Fault) -> list:
        """One gyro record through a garbled serial line and the real DSP-3000 decoder."""
        from core.protocols.dsp3000 import encode_dsp3000, to_gyro_sample
        rec = bytearray(encode_dsp3000(math.degrees(s.r), s.valid))
        p = f.params
        flips = self.rng.random(len(rec)) < p["flip_probability"]
        for i in np.flatnonzero(flips):
            rec[i] ^= 1 << int(self.rng.integers(0, 8))
        n_garbage = int(self.rng.poisson(p["bytes_per_s"] * 0.01))   # per 10 ms record
        if n_garbage:
            junk = self.rng.integers(0, 256, n_garbage, dtype=np.uint8).tobytes()
            at = int(self.rng.integers(0, len(rec) + 1))
            rec[at:at] = junk
        before = self._gyro_stream.errors
        recs = self._gyro_stream.feed(bytes(rec))
        self.stats["decode_errors"] += self._gyro_stream.errors - before
        out = [to_gyro_sample(r, s.t) for r in recs]
        if len(out) != 1 or out[0].r != s.r:
            self.stats["samples_altered"] += 1
        return out

    # ------------------------------------------------------------------ vehicle
    def before_step(self, sim: Any, t: float) -> None:
        """Set the thruster and current faults active at ``t`` on the simulator."""
        if not self._vehicle_faults:
            return
        # set on the simulator when the thruster faults on change: while the same are on, the
        # gains are the same and a stuck thruster holds what it had when its fault began
        thr = self._on("thruster", t)
        if thr is not self._thr_seen:
            self._thr_seen = thr
            gain, stuck, value = np.ones(4), np.zeros(4, bool), np.zeros(4)
            for i, f in enumerate(self.faults):
                if f.kind != "thruster":
                    continue
                if f not in thr:
                    self._thr_state.pop(i, None)
                    continue
                ax = AXES.index(f.params["axis"])
                if f.params["mode"] == "weak":
                    gain[ax] *= f.params["gain"]
                else:
                    held = self._thr_state.setdefault(i, float(sim.thrust_target[ax]))
                    stuck[ax], value[ax] = True, held
            sim.set_thruster_fault(gain, stuck, value) if thr else sim.set_thruster_fault()
        # the current set again only when the surges on change: _on's tuple is the same object
        # through a span, and an equal one (the same faults, in the faults' order) in the next
        surge = self._on("current_surge", t)
        if surge == self._surge_on:
            return
        self._surge_on = surge
        c = sim.world.current.velocity_ned().copy()
        for f in surge:
            a = math.radians(f.params["direction_deg"])
            c += f.params["speed_mps"] * np.array([math.cos(a), math.sin(a), 0.0])
        sim.set_current(c if surge else None)

    # ------------------------------------------------------------------ command path
    def on_tick(self, engine: Any, t: float) -> None:
        """After an engine tick: the command flood's share of this tick, and re-arms due."""
        if self._has_flood:
            floods = self._on("command_flood", t)
            if floods or any(self._queues.values()):
                self._flood(engine, t, floods)
        for i, f, t_first, t_over in self._rearms:
            if t < t_first:
                continue
            if t >= t_over:
                continue   # the operator's 10 s are over: a later FAILSAFE is not this fault's
            tries = self._rearm.get(i, 0)
            if tries >= REARM_TRIES or engine.mode != "FAILSAFE":
                continue
            due = f.end_s + f.rearm_after_s + tries * 1.0
            if t + 1e-9 >= due:
                self._rearm[i] = tries + 1
                if engine.command({"op": "arm"}).get("ok"):
                    self.stats["rearms"] += 1
                    self._rearm[i] = REARM_TRIES

    def _flood_message(self, n: int, engine: Any) -> bytes:
        """The n-th message of a flood: hostile and harmless in turn."""
        kind = n % 5
        if kind == 0:
            return FLOOD_NESTED
        if kind == 1:
            return bytes(self.rng.integers(0, 256, 64, dtype=np.uint8))
        if kind == 2:
            return FLOOD_UNKNOWN_OP
        if kind == 3:
            return FLOOD_X_D
        kx = engine.follower.gains.kx
        if kx is not self._kx_message[0]:   # the same float object: the same text
            self._kx_message = (kx, json.dumps({"op": "set", "key": "kx", "value": kx}).encode())
        return self._kx_message[1]

    def _flood(self, engine: Any, t: float, floods: list) -> None:
        from core.channel import parse_command
        st = self.stats
        for f in floods:
            self._flood_acc += f.params["rate_hz"] * engine.config.period_s
            n_new = int(self._flood_acc)
            self._flood_acc -= n_new
            nc = f.params["clients"]
            queues = self._queues
            for j in range(n_new):
                q = queues.get(j % nc)
                if q is None:
                    q = queues[j % nc] = deque()
                st["commands_sent"] += 1
                if len(q) >= QUEUE_LIMIT:
                    st["commands_lost_queue_full"] += 1
                    if j % nc == nc - 1 and all(len(queues[c]) >= QUEUE_LIMIT for c in range(nc)):
                        # every client's queue full after a whole round: the rest of this
                        # tick's messages are all lost (queues only grow here), counted at once
                        rest = n_new - 1 - j
                        st["commands_sent"] += rest
                        st["commands_lost_queue_full"] += rest
                        break
                    continue
                q.append(self._flood_message(st["commands_sent"], engine))
        st["commands_waiting_max"] = max(st["commands_waiting_max"],
                                         sum(len(q) for q in self._queues.values()))
        clients = sorted(c for c, q in self._queues.items() if q)
        served = 0
        while clients and served < self.budget.max_commands:
            c = clients[self._rr % len(clients)]
            self._rr += 1
            q = self._queues[c]
            body = q.popleft()
            served += 1
            if not q:
                clients.remove(c)
            cmd, error = parse_command(body)
            if error is not None:
                st["commands_refused"] += 1
                continue
            cmd.pop("id", None)
            if not self._buckets.take(str(c).encode(), t):
                st["commands_rate_limited"] += 1
                continue
            ack = engine.command(cmd)
            st["commands_handled" if ack.get("ok") else "commands_refused"] += 1
