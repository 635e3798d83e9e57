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
from itertools import chain as _chain, repeat as _repeat
from operator import attrgetter, gt as _gt, le as _le

import numpy as np
from numba import njit

from core.messages import (AttitudeSample, DepthSample, DvlSample, GyroSample, LinkHealth,
                           SonarBeam, SonarDetection, SonarFrame, slot_maker)
from sim.simulator import (_K_K, _K_LOG, _K_LOGAT, _K_PERIODS, _LOG_SONAR, SK_CTL,
                           STRETCH_PERIODS, SimKit, Simulator, _periods_before, kit_time_nb)

#: device name of each sample type
DEVICE_OF = {DvlSample: "dvl", GyroSample: "gyro", AttitudeSample: "attitude",
             DepthSample: "depth", SonarFrame: "sonar", SonarDetection: "sonar",
             SonarBeam: "sonar"}
#: a device is stale when its newest sample is older than this, s
STALE_S = {"dvl": 1.0, "gyro": 0.2, "attitude": 0.5, "depth": 1.0, "sonar": 2.0, "thrusters": 1.0}
#: ``LinkHealth(name, rate_hz, age_s, decode_errors, stale, connected, detail)``, all seven
#: positional, in half the time (:meth:`SimLink.health` makes six a call)
_link_health = slot_maker(LinkHealth)
#: the devices :meth:`SimLink.health` reports, in its order: a row each of the link's times
DEVICES = tuple(STALE_S)
#: the commands' row: the last (count_times_nb judges that row's times as commands)
_THRUSTERS = len(DEVICES) - 1
assert DEVICES[_THRUSTERS] == "thrusters"
assert DEVICES[_LOG_SONAR] == "sonar"       # (a kit's delivered detection's log rows)


class _DeviceIndex(dict):
    """A sample's type -> its device's row in :data:`DEVICES`; -1 for a type of no device."""

    def __missing__(self, key):
        return -1


_DEVICE_INDEX = _DeviceIndex({T: DEVICES.index(name) for T, name in DEVICE_OF.items()})
_get_t = attrgetter("t")
_ZEROS = (0,) * len(DEVICES)            # (no decode errors on a simulated link)
#: each device's room for times at first (grown as needed: :meth:`SimLink._grow`)
_TIMES_CAP = 512
#: batches of samples (or commands' times) left for :meth:`SimLink.health` to count before
#: they are counted anyway: it bounds the batches waiting, not the times held (only health
#: cuts the window's old times: until it is asked the rows are widened to hold every time,
#: :meth:`SimLink._grow`)
_UNCOUNTED_MAX = 1000
#: nothing to count (:meth:`SimLink._count` with no batch waiting: the rates and ages only)
_NO_TIMES, _NO_DEVICES = np.zeros(0), np.zeros(0, np.intp)


@njit(cache=True, error_model="numpy")
def count_times_nb(t, dev, times, rows, newest, measure, cutoff, now, span, rate_age):
    """Each device's new times appended to its row, its newest time and order judged, and
    (``measure``) the times that left the window cut and each device's rate and age
    (compiled; :meth:`SimLink.health`'s figures, plain float arithmetic).

    A sensor's newest time is taken where ``not t <= newest`` (a NaN too: after a NaN the next
    time is taken whatever it is); a NaN time, or one older than the newest, marks its device
    out of order. A command's newest is the last one sent, out of order if before the one
    before. The window's old times are cut from the front while ``<= cutoff`` (a sorted row:
    every such time, as a bisection would; an out-of-order one: up to the first later time).
    The rate is ``(n - 1) / (t_last - t_first)`` of the row's n times when ``n >= 2`` and they
    span a time (periodic devices: exact), else ``n / span`` (0 when ``span`` is 0); the age
    ``max(0, now - newest)``, infinite before any time.

    Parameters
    ----------
    t : ndarray (k,), float64
        The times to count, s, in arrival order.
    dev : ndarray (k,), intp
        Each time's device (its row in :data:`DEVICES`); -1: skipped.
    times : ndarray (D, cap), float64
        The devices' times: row d's are ``times[d, lo:hi]``. The caller leaves room for every
        time held and new (a full row is moved to its front; one with no room: -1).
    rows : ndarray (D, 4), int64
        Each device's lo, hi, a newest time taken (0/1), out of order (0/1); updated.
    newest : ndarray (D,), float64
        Each device's newest time, s; updated.
    measure : bool
        Cut the window and write ``rate_age``; else only count.
    cutoff, now, span : float
        ``now - window_s``, the link's time and ``min(window_s, now)`` (0 if now <= 0), s.
    rate_age : ndarray (2, D), float64
        Written: each device's rate (Hz) and age (s).

    Returns
    -------
    int
        The times the rows hold; -1 if a device's row is full (no room for a new time: the
        times before it in ``t`` are counted, the rest not).
    """
    cap = times.shape[1]
    thr = rows.shape[0] - 1             # (the commands': the last row, _THRUSTERS)
    for i in range(t.shape[0]):
        d = dev[i]
        if d < 0:
            continue
        x = t[i]
        hi = rows[d, 1]
        if hi == cap:                   # the row moved to its front
            lo = rows[d, 0]
            if lo == 0:                 # no room (the caller did not widen the rows)
                return -1
            for j in range(hi - lo):
                times[d, j] = times[d, lo + j]
            hi -= lo
            rows[d, 0] = 0
        times[d, hi] = x
        rows[d, 1] = hi + 1
        y = newest[d]
        if d == thr:
            if not y <= x:
                rows[d, 3] = 1
            newest[d] = x
            rows[d, 2] = 1
        elif x > y:                     # (the common case: later than the newest)
            newest[d] = x
        elif not x == y:                # NaN, after a NaN, or older than the newest
            if not x <= y:
                newest[d] = x
                if x != x:
                    rows[d, 3] = 1
            else:
                rows[d, 3] = 1
    held = 0
    for d in range(rows.shape[0]):
        if not newest[d] == -np.inf:    # (a newest ever taken, NaN too)
            rows[d, 2] = 1
        lo = rows[d, 0]
        hi = rows[d, 1]
        if measure:
            while lo < hi and times[d, lo] <= cutoff:
                lo += 1
            rows[d, 0] = lo
            n = hi - lo
            if n >= 2 and times[d, hi - 1] > times[d, lo]:
                rate_age[0, d] = (n - 1) / (times[d, hi - 1] - times[d, lo])
            elif span > 0:
                rate_age[0, d] = n / span
            else:
                rate_age[0, d] = 0.0
            if rows[d, 2] == 0:
                rate_age[1, d] = np.inf
            else:
                a = now - newest[d]
                rate_age[1, d] = a if a > 0.0 else 0.0
        held += hi - lo
    return held


@njit(cache=True)
def count_log_nb(log, times, rows, newest, rate_age):  # pragma: no cover - compiled
    """A stretch's log ((L, 2): each row's device and time s, :func:`sim.simulator.
    sim_tick_nb`'s and :func:`sim.simulator.send_tau_nb`'s) counted as :func:`count_times_nb`
    counts times (no window cut): returns its count."""
    return count_times_nb(log[:, 1].copy(), log[:, 0].astype(np.intp), times, rows, newest,
                          False, 0.0, 0.0, 0.0, rate_age)


#: the health kit's counters (int64, :meth:`SimLink.health_kit`): whether the kit is a link's
#: (0: :data:`NO_HEALTH`), the times the rows hold (the link's ``_held``), the checks
#: :func:`health_ok_nb` found quiet (the driver's statistics; it zeroes them)
HK_ON, HK_HELD, HK_CHECKS = range(3)
#: a health kit of no link (:func:`health_ok_nb` answers False: the check is Python's)
NO_HEALTH = (np.empty((0, 0)), np.zeros((0, 4), np.int64), np.empty(0), np.empty((2, 0)),
             np.empty(0), np.zeros(1), np.zeros(3, np.int64))


@njit(cache=True)
def health_ok_nb(hk, sk):  # pragma: no cover - compiled
    """:meth:`SimLink.health_ok` in a stretch, on the link's arrays (``hk``,
    :meth:`SimLink.health_kit`) and the simulator's kit ``sk``: the kit's log so far counted
    and emptied (:meth:`SimLink.count_now`), the window cut and each device's rate and age
    measured at the kit's time (:meth:`SimLink._measure`, nothing else waiting to be
    counted: the kit is given only then), and True when every device is fresh (``age <=
    stale_s``; a stretch runs only while no device is unplugged, ``FaultInjector.
    quiet_until``, and on an open link). False: a device is not fresh, or the rows have no
    room for the log (the link's Python widens them), or ``hk`` is :data:`NO_HEALTH`; the
    caller then asks the link in Python, which finds the same figures (counting an emptied
    log and measuring again at the same time change nothing)."""
    times, rows, newest, rate_age, stale, fl, it = hk
    if it[HK_ON] == 0:
        return False
    ctl = sk[SK_CTL]
    L = np.int64(ctl[_K_LOG])
    if it[HK_HELD] + L > times.shape[1]:
        return False
    if L:
        a = np.int64(ctl[_K_LOGAT])
        it[HK_HELD] = count_log_nb(ctl[a:a + 2 * L].reshape(L, 2), times, rows, newest, rate_age)
        ctl[_K_LOG] = 0.0
    now = kit_time_nb(sk)
    window = fl[0]
    span = min(window, now) if now > 0 else 0.0
    it[HK_HELD] = count_times_nb(np.zeros(0), np.zeros(0, np.intp), times, rows, newest, True,
                                 now - window, now, span, rate_age)
    for d in range(stale.shape[0]):
        if not rate_age[1, d] <= stale[d]:
            return False
    it[HK_CHECKS] += 1
    return True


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
        #: each device's sample times (a row of :data:`DEVICES`' order), the window's oldest
        #: first: row d's times are ``_times_buf[d, lo:hi]``, (lo, hi) = ``_rows[d, 0:2]``
        self._times_buf = np.empty((len(DEVICES), _TIMES_CAP))
        #: each device's (lo, hi, a newest time taken (0/1), its times ever out of order or
        #: NaN (0/1)): the times that left the window are cut from the front
        self._rows = np.zeros((len(DEVICES), 4), dtype=np.int64)
        #: each device's newest sample time (the commands': the last), -inf before any
        self._newest = np.full(len(DEVICES), -math.inf)
        #: the kernel's answer: each device's rate (row 0, Hz) and age (row 1, s)
        self._rate_age = np.empty((2, len(DEVICES)))
        #: the health kit's counters (:data:`HK_ON` ...: ``_held`` is its HK_HELD) and the
        #: kit itself (:meth:`health_kit`; made again when the rows are widened)
        self._hk_it = np.array([1, 0, 0], dtype=np.int64)
        self._hk: tuple | None = None
        self._hk_key: tuple = ()
        #: the times the rows hold (the kernel's count after each call); the kernel loaded
        #: from numba's cache here, with no time to count, not at the first health call
        #: (a run's loop, a real-time loop's first quarter second)
        self._held = count_times_nb(np.zeros(0), np.zeros(0, np.intp), self._times_buf,
                                    self._rows, self._newest, False, 0.0, 0.0, 0.0,
                                    self._rate_age)
        #: the batches of samples (and the commands' times) since :meth:`health` last counted
        #: them: only health reads the rates and ages, so a sample is counted there, not on
        #: its way in, in one compiled pass (at most :data:`_UNCOUNTED_MAX` batches left waiting)
        self._uncounted: list[list] = []
        self._tau_times: list[float] = []
        #: the last ``advance`` step validated: (dt, its whole number of physics ticks)
        self._advance_n: tuple[float, int] = (math.nan, 0)
        self._closed = False
        self.faults = faults

    @property
    def _held(self) -> int:
        """The times the rows hold (the kernel's count after each call)."""
        return int(self._hk_it[HK_HELD])

    @_held.setter
    def _held(self, n: int) -> None:
        self._hk_it[HK_HELD] = n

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
            n = self._ticks_of(dt)
        if self._closed:
            raise RuntimeError("advance: link is closed")
        if self.faults is None:               # the samples wait in the simulator for the next
            self.sim.step(n)                  # poll or health (nothing filters them)
            return
        self.faults.before_step(self.sim, self.sim.t)
        self.sim.step(n)
        self._collect()

    def _ticks_of(self, dt: float) -> int:
        """The whole physics ticks of a step of ``dt`` s (:meth:`advance`'s check; a float
        ``dt`` remembered, the lockstep's one period checked once)."""
        if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt < 0:
            raise ValueError(f"advance: dt={dt!r} must be a non-negative number of seconds")
        n = round(dt * 1000.0 / self.sim.dt_ms)
        if abs(n * self.sim.dt_ms - dt * 1000.0) > 1e-6:
            raise ValueError(f"advance: dt={dt!r} s is not a whole number of {self.sim.dt_ms} ms ticks")
        if type(dt) is float:
            self._advance_n = (dt, n)
        return n

    # ---------------------------------------------------------------- the stretch
    def stretch_kit(self, period: float, periods: int = STRETCH_PERIODS,
                    deliver: bool = False) -> SimKit | None:
        """The simulator's kit for a stretch of control periods of ``period`` s
        (:meth:`sim.simulator.Simulator.stretch_kit`: :func:`sim.simulator.sim_tick_nb`,
        :func:`sim.simulator.send_tau_nb`), or None: the link closed, samples waiting to be
        polled (the simulator's made before the kit: their poll comes first), a fault
        injector not
        quiet now (:meth:`sim.faults.FaultInjector.quiet_until`), or no stretch on the
        simulator. The kit stops before a period that reaches the injector's next change.
        The times not yet counted for health are counted first (the kit's are counted
        after them, in order: :meth:`note_stretch`). ``deliver``: the driver takes the
        fix-level sonar's detections the kit delivers (``Simulator.stretch_detection``; the
        link's sonar counted from the kit's log as its other devices are), else a period
        delivering one is refused (:meth:`sim.simulator.Simulator.stretch_kit`).

        Between this call and :meth:`note_stretch` the driver steps the simulator only
        through the kit; at a period the kit refuses (a code < 0) it calls note_stretch,
        then :meth:`advance` (and the engine's tick) in Python."""
        if self._closed or self._queue or self.sim._out:   # (samples waiting: polled first)
            return None
        n = self._advance_n[1] if period == self._advance_n[0] else self._ticks_of(period)
        stop, windows = math.inf, ()
        if self.faults is not None:
            now = self.sim.t
            stop = self.faults.quiet_until(now)
            if not stop > now:
                return None
            # (a detection captured in these is the faults' filter's: a Python delivery)
            windows = self.faults._windows_of.get(SonarDetection, ())
        kit = self.sim.stretch_kit(n, stop, periods, windows, deliver)
        if kit is not None and (self._uncounted or self._tau_times):
            self._count()
        return kit

    def stretch_bound(self, period: float, deliver: bool = False) -> int:
        """The control periods of ``period`` s a stretch may run from now: before the next
        sonar capture or delivery (:meth:`sim.simulator.Simulator.stretch_bound`; ``deliver``
        as :meth:`stretch_kit`'s) and before
        the fault injector's next change (:meth:`sim.faults.FaultInjector.quiet_until`; 0
        while it is not quiet), 0 on a closed link."""
        if self._closed:
            return 0
        sim = self.sim
        bound = sim.stretch_bound(period, deliver)
        if self.faults is not None and bound:
            now = sim.t
            stop = self.faults.quiet_until(now)
            if not stop > now:
                return 0
            n = round(period * 1000.0 / sim.dt_ms)
            # the periods whose last tick's time (k dt_ms / 1000 s) is before stop
            j = _periods_before(sim.k, n, sim.dt_ms, stop * 1000.0)
            while j and not (sim.k + j * n) * sim.dt_ms / 1000.0 < stop:
                j -= 1
            bound = min(bound, j)
        return bound

    def note_stretch(self, kit: SimKit) -> None:
        """A stretch's end or break: the simulator's Python state put as the per-period
        path leaves it (:meth:`sim.simulator.Simulator.end_stretch`; the kit ended), and
        the kit's log (its periods' rows' devices and times, its commands' times) counted
        for :meth:`health` as :meth:`poll` and :meth:`send_tau` would have left them
        (:func:`count_log_nb`, after every batch left from before the stretch, which
        :meth:`stretch_kit` counted; a batch since, of a Python period, after them)."""
        log = self.sim.end_stretch(kit)
        m = log.shape[0]
        if not m:
            return
        if self._held + m > self._times_buf.shape[1]:
            self._grow(self._held + m)
        held = count_log_nb(log, self._times_buf, self._rows, self._newest, self._rate_age)
        if held < 0:
            raise RuntimeError(f"link health: a device's row of times is full "
                               f"({self._times_buf.shape[1]} times; not widened for {m} new)")
        self._held = held

    def count_now(self, kit: SimKit) -> None:
        """The link's counts brought up to date in a stretch without ending the simulator's
        kit: the kit's log so far counted (as :meth:`note_stretch` counts it) and emptied,
        and the simulator's tick counter put at the kit's (what :meth:`health` and
        :meth:`health_ok` read for now), so that a health check in the stretch
        (``Engine.stretch_health``) finds the figures the per-tick path would, and the kit
        goes on (its later periods logged from the front again)."""
        ctl = kit[SK_CTL]
        sim = self.sim
        if ctl[_K_PERIODS]:
            sim._model.k = int(ctl[_K_K])
        L = int(ctl[_K_LOG])
        if not L:
            return
        a = int(ctl[_K_LOGAT])
        log = ctl[a:a + 2 * L].reshape(L, 2)
        if self._held + L > self._times_buf.shape[1]:
            self._grow(self._held + L)
        held = count_log_nb(log, self._times_buf, self._rows, self._newest, self._rate_age)
        if held < 0:
            raise RuntimeError(f"link health: a device's row of times is full "
                               f"({self._times_buf.shape[1]} times; not widened for {L} new)")
        self._held = held
        ctl[_K_LOG] = 0.0

    def health_kit(self) -> tuple:
        """The link's arrays for :func:`health_ok_nb` (a stretch's 4 Hz health check in the
        compiled loop: the times' rows, the newest times, the rates and ages, each device's
        ``stale_s`` in :data:`DEVICES`' order, ``window_s``, the counters :data:`HK_ON` ...),
        or :data:`NO_HEALTH` where :meth:`health_ok` would not answer from them alone: its
        :meth:`health` not this class's own, the link closed, samples or commands' times
        waiting to be counted (the kit's log would be counted before them). Valid until the
        link's Python counts again (ask again after it: the rows may have been widened)."""
        if (self._closed or self._uncounted or self._tau_times or self._queue
                or type(self).health is not SimLink.health or "health" in self.__dict__):
            return NO_HEALTH
        hk, key = self._hk, (self._times_buf, self.window_s, self.stale_s)
        if hk is None or key[0] is not hk[0] or key[1:] != self._hk_key[1:]:
            stale = np.array([self.stale_s[d] for d in DEVICES])
            hk = self._hk = (self._times_buf, self._rows, self._newest, self._rate_age, stale,
                             np.array([self.window_s]), self._hk_it)
            self._hk_key = (self._times_buf, self.window_s, dict(self.stale_s))
        return hk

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

    def _count(self, now: float = math.nan, window_s: float = math.nan) -> None:
        """Each device's sample times and newest time from the samples not yet counted, and
        the commands' times, in one compiled pass (:func:`count_times_nb`); given ``now``,
        also each device's rate and age over ``window_s`` into ``_rate_age`` (:meth:`health`).
        A sample's device is its type's (:data:`DEVICE_OF`; a type of no device is skipped,
        whatever its ``t``). The batches are taken before they are counted: one that raises
        is not counted again."""
        uncounted, tau_times = self._uncounted, self._tau_times
        if not uncounted and not tau_times:   # (a stretch's health check: its log counted)
            if now == now:
                span = min(window_s, now) if now > 0 else 0.0
                self._held = count_times_nb(_NO_TIMES, _NO_DEVICES, self._times_buf,
                                            self._rows, self._newest, True, now - window_s,
                                            now, span, self._rate_age)
            return
        items = list(_chain(*uncounted)) if len(uncounted) != 1 else uncounted[0]
        n, m = len(items), len(tau_times)
        dev = np.fromiter(_chain(map(_DEVICE_INDEX.__getitem__, map(type, items)),
                                 _repeat(_THRUSTERS, m)), np.intp, n + m)
        self._uncounted, self._tau_times = [], []
        try:
            t = np.fromiter(_chain(map(_get_t, items), tau_times), float, n + m)
        except (AttributeError, TypeError, ValueError):
            # an object of no device (skipped) without a time, or with one not a number (an
            # object: TypeError; a string: ValueError): NaN taken for every item of no device
            t = np.fromiter(_chain([s.t if d >= 0 else math.nan for s, d in zip(items, dev.tolist())],
                                   tau_times), float, n + m)
        if self._held + n + m > self._times_buf.shape[1]:   # room for every time held and new
            self._grow(self._held + n + m)
        if now == now:
            span = min(window_s, now) if now > 0 else 0.0
            held = count_times_nb(t, dev, self._times_buf, self._rows, self._newest,
                                  True, now - window_s, now, span, self._rate_age)
        else:
            held = count_times_nb(t, dev, self._times_buf, self._rows, self._newest,
                                  False, 0.0, 0.0, 0.0, self._rate_age)
        if held < 0:
            raise RuntimeError(f"link health: a device's row of times is full "
                               f"({self._times_buf.shape[1]} times; not widened for {n + m} new)")
        self._held = held

    def _grow(self, need: int) -> None:
        """The times' rows widened to hold at least ``need`` times each, every row's times
        moved to its front."""
        buf, rows = self._times_buf, self._rows
        new = np.empty((buf.shape[0], max(2 * buf.shape[1], need)))
        for d in range(buf.shape[0]):
            lo, hi = int(rows[d, 0]), int(rows[d, 1])
            new[d, 0:hi - lo] = buf[d, lo:hi]
            rows[d, 0], rows[d, 1] = 0, hi - lo
        self._times_buf = new

    @property
    def _unsorted(self) -> set[str]:
        """The devices whose times ever arrived out of order (or NaN)."""
        return {name for name, f in zip(DEVICES, self._rows[:, 3].tolist()) if f}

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
        now = self._measure()
        rates, ages = self._rate_age.tolist()
        stale_s, faults, closed = self.stale_s, self.faults, self._closed
        detail = "closed" if closed else ""
        if faults is None:              # (the entries made at C level: map, not a loop)
            return dict(zip(DEVICES, map(_link_health, DEVICES, rates, ages, _ZEROS,
                                         map(_gt, ages, map(stale_s.__getitem__, DEVICES)),
                                         _repeat(not closed), _repeat(detail))))
        out = {}
        for name, rate, age in zip(DEVICES, rates, ages):
            unplugged = faults.disconnected(name, now)
            out[name] = _link_health(
                name, rate, age, faults.stats["decode_errors"] if name == "gyro" else 0,
                age > stale_s[name], not (closed or unplugged),
                detail or ("unplugged" if unplugged else ""))
        return out

    def health_ok(self) -> bool | None:
        """The link's health judged without its :class:`~core.messages.LinkHealth` objects
        (the engine's 4 Hz check, ``core.engine.watchdog.Watchdog._link_problem``): True when
        :meth:`health` would report every device fresh (``not age_s > stale_s``, its age a
        number) and connected (the link open, no device unplugged by the fault injector), so
        that the caller need not ask for the objects; False when one is not (ask
        :meth:`health` for them); None when :meth:`health` is not this class's own (a
        subclass's or an instance's: ask it). The samples are collected and counted and the
        window cut exactly as :meth:`health` does it (a :meth:`health` after it, at the same
        time, finds the same figures).

        Raises
        ------
        Exception
            What :meth:`health` would raise counting the samples."""
        if type(self).health is not SimLink.health or "health" in self.__dict__:
            return None
        now = self._measure()
        if self._closed:
            return False
        faults = self.faults
        if faults is not None and any(faults.disconnected(name, now) for name in DEVICES):
            return False
        stale_s = self.stale_s
        return all(map(_le, self._rate_age[1].tolist(), map(stale_s.__getitem__, DEVICES)))

    def _measure(self) -> float:
        """The samples collected and every time counted, each device's rate and age over
        ``window_s`` measured now (:meth:`health`, :meth:`health_ok`). Returns now, s."""
        self._collect()
        now = self.sim.t
        self._count(now, self.window_s)
        return now

    def close(self) -> None:
        """Disarm (zero thrust) and stop delivering samples."""
        self.sim.disarm()
        self._closed = True


class HeartbeatLossLink(SimLink):
    """The simulator's link under ``heartbeat_loss`` faults (sim.faults): while one is on, the
    link reads as :class:`core.hwlink.HardwareLink` does with the autopilot's heartbeat lost
    and the vehicle armed still -- ``armed`` False, ``fault`` the reason and how long it has
    lasted (:func:`core.hwlink.autopilot_fault`'s), ``takes_commands`` while the attitude still
    arrives -- and the engine keeps clear of the wall on the sonar (neutral thrust without the
    attitude);
    ``armed_by_core``: the simulator is only ever armed by the core. (A scenario without the
    fault flies :class:`SimLink`, whose ``armed`` is read three times a tick: nothing added.)"""

    @property
    def armed(self) -> bool:
        return self.sim._armed and self.faults.heartbeat_lost(self.now()) is None

    @property
    def armed_by_core(self) -> bool:
        return self.sim._armed

    @property
    def fault(self) -> tuple[str, float] | None:
        lost = self.faults.heartbeat_lost(self.now())
        if lost is None or not self.sim._armed:
            return None
        return ("autopilot heartbeat lost (simulated; the last said armed)", lost)

    @property
    def takes_commands(self) -> bool:
        """While the heartbeat is lost and the vehicle armed, its attitude still arriving (no
        ``unplugged`` fault on the "attitude" device): the evidence, as
        :attr:`core.hwlink.HardwareLink.takes_commands` gives it, that the vehicle still obeys
        the core's thrust (the simulator does: a one-way loss)."""
        t = self.now()
        return (self.sim._armed and self.faults.heartbeat_lost(t) is not None
                and not self.faults.disconnected("attitude", t))
