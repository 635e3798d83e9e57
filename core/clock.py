"""Loop drivers: the one clock abstraction that drives an :class:`~core.engine.Engine`.

* :func:`run_lockstep` -- headless simulation: advance the simulator by exactly one control
  period, then tick; as fast as the machine allows, bitwise repeatable.
* :func:`run_realtime` -- hardware or paced simulation: ticks on ``time.monotonic()``
  deadlines; with a link that has ``advance(dt)`` (the simulator) it also advances simulated
  time by ``speed`` control periods of simulated time per wall period (speed-up for paced runs).
"""
from __future__ import annotations

import threading
import time
from typing import Any, Callable

from core.link import make_safe


def _safe_tick(engine: Any, link: Any) -> None:
    """One tick; if the engine itself raises, command zero thrust and disarm before the
    error propagates (a dead loop must not leave the last thrust command in force)."""
    try:
        engine.tick()
    except BaseException:
        make_safe(link)
        raise


def run_lockstep(engine: Any, simlink: Any, duration: float,
                 on_tick: Callable[[Any], None] | None = None) -> int:
    """Run ``duration`` seconds of simulated time in lockstep.

    Parameters
    ----------
    engine : Engine
    simlink : SimLink (has ``advance(dt)``)
    duration : float
        Simulated seconds, >= 0 (rounded to whole control periods).
    on_tick : callable or None
        Called with the engine after every tick (metrics, recording).

    Returns
    -------
    int
        Number of ticks run.
    """
    if not (isinstance(duration, (int, float)) and duration >= 0):
        raise ValueError(f"duration: {duration!r} must be a non-negative number of seconds")
    period = engine.config.period_s
    n = int(round(duration / period))
    # (the loop's methods looked up once; _safe_tick written in place: a call less a tick)
    advance, tick = simlink.advance, engine.tick
    for _ in range(n):
        advance(period)
        try:
            tick()
        except BaseException:
            make_safe(simlink)   # as _safe_tick: no thrust command left in force
            raise
        if on_tick is not None:
            on_tick(engine)
    return n


#: the engine's parts whose compiled kernels a real-time loop loads before its first tick
WARM_PARTS = ("detector", "follower", "surge_monitor", "fusion")


def warm_engine(engine: Any, parts: tuple[str, ...] = WARM_PARTS) -> None:
    """Load the engine's compiled kernels from numba's cache before a real-time loop's first
    tick, so that none loads (~10-20 ms CPU each, up to a whole 50 Hz period) mid-trial: each
    of :data:`WARM_PARTS`' ``warm()`` (:meth:`core.detect.detector.WallDetector.warm`,
    :meth:`core.control.WallFollower.warm`, :meth:`core.actuator_monitor.SurgeResponseMonitor.warm`, :meth:`core.fusion.WallEstimator.warm`),
    each on throwaway copies, the engine's own state untouched. ``parts``: a subset (a
    lockstep run at fix fidelity has no image frames to detect: its detector's kernels unused)."""
    for part in parts:
        warm = getattr(getattr(engine, part, None), "warm", None)
        if warm is not None:
            warm()


def run_realtime(engine: Any, link: Any, rate_hz: float | None = None, speed: float = 1.0,
                 stop: threading.Event | None = None, duration: float | None = None,
                 on_tick: Callable[[Any], None] | None = None) -> int:
    """Tick on monotonic-clock deadlines until ``stop`` is set (or ``duration`` wall seconds).

    Parameters
    ----------
    engine : Engine
    link : Link
        If it has ``advance(dt)`` (a simulated link), simulated time advances by one control
        period per tick, and ticks come every ``period / speed`` wall seconds.
    rate_hz : float or None
        Tick rate in link time, Hz (default: the engine's control rate).
    speed : float
        Simulated seconds per wall second for a simulated link, in (0, 1000]; must be 1 for
        a hardware link.
    stop : threading.Event or None
    duration : float or None
        Wall-clock seconds to run (None = until ``stop``).
    on_tick : callable or None

    Before the first tick the engine's compiled kernels are loaded (:func:`warm_engine`),
    which a lockstep run leaves to their first use.

    Returns
    -------
    int
        Ticks run. A tick starting more than one wall period late counts as an overrun
        (``engine.note_overrun()``) and the schedule is re-based instead of bursting.
    """
    rate = float(rate_hz if rate_hz is not None else engine.config.control_rate_hz)
    if not rate > 0:
        raise ValueError(f"rate_hz: {rate_hz!r} must be > 0")
    if not (0 < speed <= 1000):
        raise ValueError(f"speed: {speed!r} must be in (0, 1000]")
    advance = getattr(link, "advance", None)
    if advance is None and speed != 1.0:
        raise ValueError("speed: a hardware link runs at speed 1 only")
    stop = stop or threading.Event()
    period = 1.0 / rate
    wall_period = period / speed
    warm_engine(engine)
    t0 = time.monotonic()
    deadline = t0
    n = 0
    if advance is not None and float(link.now()) <= float(engine.t):
        advance(period)  # the engine has already ticked at this simulated time
    while not stop.is_set():
        if duration is not None and time.monotonic() - t0 >= duration:
            break
        _safe_tick(engine, link)
        n += 1
        if on_tick is not None:
            on_tick(engine)
        if advance is not None:
            # the simulated vehicle moves on by one period under the command just sent; done
            # in the slack before the next deadline so its cost never delays actuation
            advance(period)
        deadline += wall_period
        now = time.monotonic()
        if now > deadline + wall_period:
            engine.note_overrun()
            deadline = now
        elif deadline > now:
            stop.wait(deadline - now)
    return n
