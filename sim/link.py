"""SimLink: the simulator behind the :class:`core.link.Link` interface, plus lockstep ``advance``.

The link clock is simulation time. Samples are collected from the simulator when the core
polls or asks for health (so health reflects arrival even before the core polls; with a fault
injector, after every ``advance``) and handed out by :meth:`SimLink.poll`, oldest first,
stamped with their measurement time.

With a :class:`sim.faults.FaultInjector` (``faults``), every sample passes through its
``filter`` on the way (blackouts, invalid flags, spikes, a garbled serial line, clutter),
an unplugged device reads ``connected = False``, and the thruster and current faults are
set on the simulator before each ``advance`` (so they change on control-period boundaries).
"""
from __future__ import annotations

import math
from bisect import bisect_right

import numpy as np

from core.messages import (AttitudeSample, DepthSample, DvlSample, GyroSample, LinkHealth,
                           SonarBeam, SonarDetection, SonarFrame, slot_maker)
from sim.simulator import Simulator

#: device name of each sample type
DEVICE_OF = {DvlSample: "dvl", GyroSample: "gyro", AttitudeSample: "attitude",
             DepthSample: "depth", SonarFrame: "sonar", SonarDetection: "sonar",
             SonarBeam: "sonar"}
#: a device is stale when its newest sample is older than this, s
STALE_S = {"dvl": 1.0, "gyro": 0.2, "attitude": 0.5, "depth": 1.0, "sonar": 2.0, "thrusters": 1.0}
#: ``LinkHealth(name, rate_hz, age_s, decode_errors, stale, connected, detail)``, all seven
#: positional, in half the time (:meth:`SimLink.health` makes six a call)
_link_health = slot_maker(LinkHealth)
#: batches of samples (or commands) left for :meth:`SimLink.health` to count before they are
#: counted anyway (a link whose health nobody asks keeps no more than this)
_UNCOUNTED_MAX = 1000


class SimLink:
    """A :class:`core.link.Link` onto a :class:`~sim.simulator.Simulator`.

    Parameters
    ----------
    simulator : Simulator
    window_s : float
        Window over which :meth:`health` measures each device's rate, s.
    stale_s : dict or None
        Per-device stale timeouts overriding :data:`STALE_S`.
    faults : sim.faults.FaultInjector or None
        Faults applied to what the core receives (module docstring).
    """

    def __init__(self, simulator: Simulator, window_s: float = 2.0, stale_s: dict | None = None,
                 faults=None):
        if not isinstance(simulator, Simulator):
            raise ValueError(f"simulator: expected sim.simulator.Simulator, got {type(simulator).__name__}")
        if not (isinstance(window_s, (int, float)) and window_s > 0):
            raise ValueError(f"window_s: {window_s!r} must be > 0")
        self.sim = simulator
        self.window_s = float(window_s)
        self.stale_s = dict(STALE_S)
        for k, v in (stale_s or {}).items():
            if k not in STALE_S:
                raise ValueError(f"stale_s: unknown device {k!r}")
            self.stale_s[k] = float(v)
        self._queue: list = []
        #: each device's sample times in arrival order, the window's oldest first
        self._times: dict[str, list[float]] = {name: [] for name in STALE_S}
        #: each device's cell for :meth:`_count`: [its times' append, its name, its newest]
        self._cells = {name: [self._times[name].append, name, -math.inf]
                       for name in set(DEVICE_OF.values())}
        self._cell_of = {T: self._cells[name] for T, name in DEVICE_OF.items()}
        #: the devices whose times ever arrived out of order (or NaN): the others' lists are
        #: sorted, so :meth:`health` cuts the times that left the window at a bisection
        self._unsorted: set[str] = set()
        self._last: dict[str, float] = {}
        #: the batches of samples (and the commands' times) since :meth:`health` last counted
        #: them: only health reads the rates and ages, so a sample is counted there, not on
        #: its way in (at most :data:`_UNCOUNTED_MAX` batches are left waiting)
        self._uncounted: list[list] = []
        self._tau_times: list[float] = []
        #: the last ``advance`` step validated: (dt, its whole number of physics ticks)
        self._advance_n: tuple[float, int] = (math.nan, 0)
        self._closed = False
        self.faults = faults

    # ---------------------------------------------------------------- clock and stepping
    def now(self) -> float:
        """Simulation time, s."""
        return self.sim._model.t              # (Simulator.t: a property call less a tick)

    def advance(self, dt: float) -> None:
        """Step the simulator by ``dt`` seconds: whole physics ticks (lockstep).

        Raises
        ------
        ValueError
            If ``dt`` is negative, not finite or not a whole number of physics ticks.
        """
        last_dt, n = self._advance_n
        if not (type(dt) is float and dt == last_dt):   # the lockstep's one period: checked once
            if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt < 0:
                raise ValueError(f"advance: dt={dt!r} must be a non-negative number of seconds")
            n = round(dt * 1000.0 / self.sim.dt_ms)
            if abs(n * self.sim.dt_ms - dt * 1000.0) > 1e-6:
                raise ValueError(f"advance: dt={dt!r} s is not a whole number of {self.sim.dt_ms} ms ticks")
            if type(dt) is float:
                self._advance_n = (dt, n)
        if self._closed:
            raise RuntimeError("advance: link is closed")
        if self.faults is None:               # the samples wait in the simulator for the next
            self.sim.step(n)                  # poll or health (nothing filters them)
            return
        self.faults.before_step(self.sim, self.sim.t)
        self.sim.step(n)
        self._collect()

    def _collect(self) -> None:
        new = self.sim.drain()
        if self.faults is not None and new:
            new = self.faults.filter(new)
        if not new:
            return
        self._queue.extend(new)
        uncounted = self._uncounted
        uncounted.append(new)
        if len(uncounted) >= _UNCOUNTED_MAX:
            self._count()

    def _count(self) -> None:
        """Each device's sample times and newest time from the batches not yet counted (what
        :meth:`health` reads), and the commands' times.

        One pass over the samples: a sample's type names its device's cell (the times' append,
        the name, the newest time so far), the time is appended, and the newest taken where
        ``not t <= newest``; a NaN, or a time before the newest, marks the device unsorted."""
        last, unsorted = self._last, self._unsorted
        cells = self._cells
        for c in cells.values():
            c[2] = last.get(c[1], -math.inf)
        cell_of = self._cell_of.get
        for batch in self._uncounted:
            for s in batch:
                c = cell_of(type(s))
                if c is not None:
                    t = s.t
                    c[0](t)
                    if t > c[2]:                # (the common case: later than the newest)
                        c[2] = t
                    elif not t == c[2]:         # NaN, after a NaN, or older than the newest
                        if not t <= c[2]:
                            c[2] = t
                            if t != t:
                                unsorted.add(c[1])
                        else:                   # older than the newest: out of order
                            unsorted.add(c[1])
        for c in cells.values():
            if not c[2] == -math.inf or c[1] in last:   # (a newest ever taken, NaN too)
                last[c[1]] = c[2]
        self._uncounted = []
        times, tau_times = self._times, self._tau_times
        if tau_times:
            prev = last.get("thrusters", -math.inf)
            if not (prev <= tau_times[0] and tau_times == sorted(tau_times)):
                unsorted.add("thrusters")       # (the simulator's clock never goes back)
            times["thrusters"] += tau_times
            last["thrusters"] = tau_times[-1]
            self._tau_times = []

    # ---------------------------------------------------------------- Link protocol
    def poll(self) -> list:
        """Every sample since the previous call, oldest first (arrival order)."""
        if self._closed:
            return []
        if self._queue or self.faults is not None:
            self._collect()
            out, self._queue = self._queue, []
            return out
        sim = self.sim                        # (_collect, without the queue between; and
        new = sim._out                        # Simulator.drain, written in place)
        if new:
            sim._out = []
            uncounted = self._uncounted
            uncounted.append(new)
            if len(uncounted) >= _UNCOUNTED_MAX:
                self._count()
        return new.copy()                     # the caller's own list, as the queue was

    def send_tau(self, tau: np.ndarray) -> None:
        """Command X, Y, Z (N), N (N m); saturated to tau_max, zero while disarmed.

        Raises
        ------
        ValueError
            If ``tau`` is not 4 finite numbers (nothing is applied).
        """
        if self._closed:
            raise RuntimeError("send_tau: link is closed")
        sim = self.sim
        sim.set_tau(tau)
        tau_times = self._tau_times
        tau_times.append(sim._model.t)        # (Simulator.t)
        if len(tau_times) >= _UNCOUNTED_MAX:
            self._count()

    def set_sonar_scan(self, plan) -> None:
        """The sector a scanning sonar is to sweep (:class:`core.detect.scan.ScanPlan`), from its
        next ping; nothing when the simulated sonar is an imaging one (no head to turn)."""
        if self.sim.scanner is not None:
            lo, hi, step = plan.as_grad()
            self.sim.scanner.set_plan(lo, hi, step, plan.range_m)

    def arm(self) -> None:
        if self._closed:
            raise RuntimeError("arm: link is closed")
        self.sim.arm()

    def disarm(self) -> None:
        self.sim.disarm()

    @property
    def armed(self) -> bool:
        return self.sim._armed      # Simulator.armed (read three times a tick by the engine)

    def health(self) -> dict[str, LinkHealth]:
        """Per device: rate over the last ``window_s`` (by measurement time), age of the
        newest sample, stale flag; plus "thrusters" (rate and age of commands)."""
        self._collect()
        self._count()
        now = self.sim.t
        window_s = self.window_s
        span = min(window_s, now) if now > 0 else 0.0
        cutoff = now - window_s
        last_of, stale_s, faults, closed = self._last, self.stale_s, self.faults, self._closed
        unsorted = self._unsorted
        detail = "closed" if closed else ""
        out = {}
        for name, times in self._times.items():
            if times and times[0] <= cutoff:    # the times that left the window
                if name in unsorted:
                    k = 1
                    while k < len(times) and times[k] <= cutoff:
                        k += 1
                else:
                    k = bisect_right(times, cutoff)
                del times[:k]
            n = len(times)
            if n >= 2 and times[-1] > times[0]:
                rate = (n - 1) / (times[-1] - times[0])  # periodic devices: exact
            else:
                rate = n / span if span > 0 else 0.0
            last = last_of.get(name)
            age = math.inf if last is None else max(0.0, now - last)
            if faults is None:
                out[name] = _link_health(name, rate, age, 0, age > stale_s[name], not closed, detail)
            else:
                unplugged = faults.disconnected(name, now)
                out[name] = _link_health(
                    name, rate, age, faults.stats["decode_errors"] if name == "gyro" else 0,
                    age > stale_s[name], not (closed or unplugged),
                    detail or ("unplugged" if unplugged else ""))
        return out

    def close(self) -> None:
        """Disarm (zero thrust) and stop delivering samples."""
        self.sim.disarm()
        self._closed = True
