"""Flights and wrappers the tests and the benches share (one home each; import as ``from flights
import ...``: pytest puts ``tests/`` on ``sys.path``, a bench script puts it there itself).

- :class:`Polled`: the simulated link with the samples of a tick handed over by hand (a driver
  that polls the link itself, then lets a Python tick take the same samples);
- :func:`untimed`: an engine state's parts without their timing figures (to compare two flights);
- :func:`session_recording_begun_mid_step`: the core's session (test_engine_state's ``Session``)
  recording from the middle of a step test, after setpoints and a gain were set;
- :func:`selected_values`: the values of a parameter among the tests pytest is to run (a module
  fixture flies only the seeds of the tests selected: those marked slow left out);
- :func:`fly_through_kits`: a flight in stretches from a Python loop over both kits' compiled
  calls (the simulator's and the engine's), as the stretch's driver (sim/stretch.py) runs them,
  its events (the health check, a delivered fix) taken one of three ways; or per tick, the
  reference flight;
- :func:`go_on_or_finish`: the engine's side of a tick its kit broke: gone on through the health
  check and the delivered fix (``Engine.stretch_health``, ``Engine.stretch_fix``), or finished
  in Python (``Engine.finish_tick``);
- :func:`fly_scored`: a scenario flown tick by tick (the ladder's calm off) or as ``sonarservo
  run`` flies it (compiled stretches between events), operator commands at given times, the
  link wrapped by the test (a fault of its own), scored on the true state at every tick of both
  (the safety tests' flights with a command or a link fault in them); :class:`FlightPairs`,
  such flights by name and path, each pair flown when a test first asks for it.
"""
from __future__ import annotations

import contextlib
import math
from collections import Counter
from typing import Any, Callable

import numpy as np


class Polled:
    """The simulated link, its samples polled by the caller: ``pending`` (a tick's samples the
    caller polled itself) is what the engine's next ``poll`` returns, once; else the link's own
    ``poll``. Every other attribute is the link's."""

    def __init__(self, link) -> None:
        self.__dict__["_link"] = link
        self.__dict__["pending"] = None

    def __getattr__(self, name):
        return getattr(self._link, name)

    def poll(self):
        p = self.__dict__["pending"]
        if p is None:
            return self._link.poll()
        self.__dict__["pending"] = None
        return p


def quiet_step(eng, polled: Polled, rows: np.ndarray) -> tuple[np.ndarray, Any]:
    """One tick through the engine's compiled quiet tick where it may run: the samples polled
    here, a sonar detection among them the Python tick (handed over through ``polled``), else
    ``Engine.quiet_tick`` on their rows. Returns the rows (a new array when they outgrew it)
    and the mode of a tick the quiet tick flew (None: the Python tick flew it)."""
    from core.sample_rows import rows_of_samples
    samples = polled._link.poll()
    got = rows_of_samples(samples, rows)
    if got is None:   # a sonar detection: the Python tick
        polled.__dict__["pending"] = samples
        eng.tick()
        return rows, None
    mode = eng.mode
    return got[0], (mode if eng.quiet_tick(got[0], got[1]) else None)


def untimed(v: Any) -> Any:
    """An encoded state without its timing figures (a fix's ``compute_ms``), nested dicts and
    lists walked."""
    if isinstance(v, dict):
        return {k: untimed(x) for k, x in v.items() if k != "compute_ms"}
    if isinstance(v, list):
        return [untimed(x) for x in v]
    return v


def session_recording_begun_mid_step(tmp_dir):
    """The core's session (test_engine_state's ``Session``: paper-calm in a current) armed at
    0 s; at 4 s x_d 3.0 m, kv 12 and psi_d 10 deg set; at 5 s a step of x_d +0.3 m held 2 s; at
    5.5 s the record command (``Session.path``). Returns the session, recording, at 5.5 s."""
    from test_engine_state import Session
    s = Session(tmp_dir)
    s.cmd({"op": "arm"})
    s.run_to(4.0)
    s.cmd({"op": "set", "values": {"x_d": 3.0, "kv": 12.0, "psi_d_deg": 10.0}})
    s.run_to(5.0)
    s.cmd({"op": "step", "key": "x_d", "size": 0.3, "hold_s": 2.0})
    s.run_to(5.5)
    assert s.svc.handle({"op": "record", "path": s.path.name})["ok"]
    return s


def selected_values(request, test: str, param: str) -> tuple:
    """The values of the parameter ``param`` of the test function ``test`` (of the requesting
    module) among the tests this session is to run, in their order: what a module fixture that
    flies one run per value must fly (``-m "not slow"`` deselects the others before fixtures
    run)."""
    seen: list = []
    for item in request.session.items:
        if item.module is request.module and item.originalname == test:
            v = item.callspec.params[param]
            if v not in seen:
                seen.append(v)
    return tuple(seen)


def go_on_or_finish(eng, ek, code: int, rows: np.ndarray, m: int, t: float, tau: np.ndarray,
                    rec: np.ndarray, det, counts: Counter) -> bool:
    """The engine's side of a tick its kit ``ek`` broke with ``code``, as the stretch's driver
    takes it (sim/stretch.py's ``_event_tick``): at the health check (``BREAK_HEALTH``)
    ``Engine.stretch_health``, at a delivered detection (``BREAK_FIX``) ``Engine.stretch_fix``,
    each that is quiet followed by the quiet tick again on the same rows and time (a health
    check's tick that delivered goes on to its fix); a tick that breaks at another stage (at
    once or after them) finished by ``Engine.finish_tick``.

    Parameters
    ----------
    eng : Engine
        The engine whose kit ``ek`` is (``Engine.stretch_kit``).
    ek : tuple
        The engine's kit; ``rows[:m]`` the tick's sample rows and ``t`` its time (s), as the
        quiet tick that broke was given them.
    code : int
        The quiet tick's code (``quiet_tick_nb``), not ``QUIET``.
    tau, rec : ndarray, shapes (4,), (9,)
        The quiet tick's outputs: the command and the record of a tick that goes on.
    det : SonarDetection or sequence of them or None
        The detection(s) the tick delivered, for ``stretch_fix`` and ``finish_tick``.
    counts : Counter
        Counted in: "health resumed" and "health problem" (the check quiet or not), "fix
        quiet" and "fix in python", ``f"break {code}"`` (a tick finished at a later stage).

    Returns
    -------
    bool
        True: the tick ended compiled, its command in ``tau`` (to send), the kit kept. False:
        the tick finished in Python, its command ``eng.tau`` sent through the engine's link,
        the kit dropped.
    """
    from core.engine.stretch import BREAK_FIX, BREAK_HEALTH, QUIET, quiet_tick_nb
    if code == BREAK_HEALTH:
        if not eng.stretch_health(rows, m, det):
            counts["health problem"] += 1
            return False
        counts["health resumed"] += 1
        code = quiet_tick_nb(ek, rows, m, t, tau, rec)
    if code == BREAK_FIX:
        if not eng.stretch_fix(det, rows, m):
            counts["fix in python"] += 1
            return False
        counts["fix quiet"] += 1
        code = quiet_tick_nb(ek, rows, m, t, tau, rec)
        assert code == QUIET   # (stretch_fix's promise: the tick's end, compiled)
    if code:
        counts[f"break {code}"] += 1
        eng.finish_tick(code, rows, m, det)
        return False
    return True


#: :func:`fly_through_kits`' ways of taking a tick the engine's kit broke at an event
EVENTS = ("finish", "resume", "through")


def fly_through_kits(eng, link, n: int, events: str = "finish", *, deliver: bool = True,
                     most: int | None = None, on_python: Callable[[int], Any] | None = None,
                     span: Callable[[], Any] | None = None) -> dict:
    """Fly ``n`` ticks in stretches from a Python loop over both kits' compiled calls, as the
    stretch's driver (sim/stretch.py) runs them, or per tick.

    A stretch starts where the simulator allows one (``SimLink.stretch_bound``) and both kits
    are given (``Engine.stretch_kit``, ``SimLink.stretch_kit``); a tick of it is the
    simulator's period (``sim_tick_nb``: the rows; a detection the kit delivered told to the
    engine's kit, ``fix_due_nb``, and made, ``Simulator.stretch_detection``), the engine's
    quiet tick on its rows (``quiet_tick_nb``) and its command into the simulator's kit
    (``send_tau_nb``, asserted taken). Without a stretch a tick is ``SimLink.advance`` and
    ``Engine.tick``; at a period the simulator refuses, ``SimLink.note_stretch`` and
    ``Engine.end_stretch`` first; at the stretch's end, those two; at a tick the engine's kit
    breaks, ``note_stretch`` and ``Engine.finish_tick``, but for the events ``events``
    takes otherwise. The engine's stretch is ended at the flight's end.

    Parameters
    ----------
    eng : Engine
        Armed, on ``link`` or a wrapper of it (the engine's reads go through it).
    link : SimLink
        The simulated link, stepped by the flight.
    n : int
        Ticks to fly, of ``eng.config.period_s``.
    events : {"finish", "resume", "through"}
        How a tick broken at an event is taken. "finish": as any break (``finish_tick``).
        "resume": the health check (``BREAK_HEALTH``) with the simulator's kit ended there
        (``note_stretch``), then ``Engine.stretch_health`` and the quiet tick again, its
        command into a new simulator kit for the rest of the stretch (a delivered fix
        finished by ``finish_tick``). "through": every break, the simulator's kit kept, its
        log counted first (``SimLink.count_now``), by :func:`go_on_or_finish` (the health
        check and the fix gone on through, as the driver's ``_event_tick``).
    deliver : bool
        The simulator's kits deliver the fix-level sonar's detections (else a period that
        delivers one is refused, flown per tick).
    most : int, optional
        The ticks a stretch may run at most (default: no cap but the simulator's); 0: no
        stretch, every tick ``Engine.tick`` (the per-tick reference flight).
    on_python : callable, optional
        Called with a tick's index after each tick whose command is the engine's own
        (``Engine.tick``, or the tick finished or its stretch ended in Python): where its mode
        can change.
    span : callable, optional
        A context manager's factory, entered from a health check's break to its tick's
        command sent (a bench times the check with it).

    Returns
    -------
    dict
        ``taus``, ndarray (n, 4): every tick's command. ``counts``, Counter: "stretches"
        (simulator kits made), "quiet" (ticks ended compiled and sent from the loop's own
        send), "health" (health-check breaks), "break" (ticks finished by ``finish_tick``
        after their stretch ended: "finish" and "resume"), "resumed" ("resume": a check gone
        on in a new kit) and :func:`go_on_or_finish`'s. ``checks``, list: the times (s) of
        the health checks ``stretch_health`` ran ("resume", "through").
    """
    from core.engine.stretch import BREAK_HEALTH, fix_due_nb, quiet_tick_nb
    from sim.simulator import kit_detection_nb, kit_time_nb, send_tau_nb, sim_tick_nb
    if events not in EVENTS:
        raise ValueError(f"events: {events!r} is not one of {EVENTS}")
    span = span or contextlib.nullcontext
    period = eng.config.period_s
    cap = n if most is None else int(most)
    sim = link.sim
    taus = np.full((n, 4), np.nan)
    counts: Counter = Counter()
    checks: list[float] = []
    rows, tau, rec = np.zeros((64, 8)), np.zeros(4), np.zeros(9)

    def python(k: int) -> None:      # the tick's command the engine's own
        taus[k] = eng.tau
        if on_python is not None:
            on_python(k)

    def python_tick(k: int) -> None:
        link.advance(period)
        eng.tick()
        python(k)

    k = 0
    while k < n:
        bound = min(n - k, cap, int(link.stretch_bound(period, deliver))) if cap else 0
        ek = eng.stretch_kit() if bound >= 1 else None
        sk = link.stretch_kit(period, bound, deliver) if ek is not None else None
        if sk is None:
            python_tick(k)
            k += 1
            continue
        counts["stretches"] += 1
        code = m = j = quiet = 0
        det = None
        done = False      # the stretch's last tick (k + j - 1) done inside the loop
        while j < bound:
            m = sim_tick_nb(sk, rows)
            if m < 0:
                code = m
                break
            det = None    # (a detection the kit delivered: the engine's kit told, its object)
            if deliver and kit_detection_nb(sk).shape[0]:
                det = sim.stretch_detection(sk)
                fix_due_nb(ek)
            t = kit_time_nb(sk)
            c = quiet_tick_nb(ek, rows, m, t, tau, rec)
            if c == BREAK_HEALTH and events == "resume":
                with span():
                    counts["health"] += 1
                    link.note_stretch(sk)
                    sk = None
                    checks.append(t)
                    if eng.stretch_health(rows, m, det):
                        c = quiet_tick_nb(ek, rows, m, t, tau, rec)   # on compiled
                        left = bound - j - 1
                        if not c and left >= 1:
                            sk = link.stretch_kit(period, left, deliver)
                        if sk is not None:
                            counts["resumed"] += 1
                            assert send_tau_nb(sk, tau) == 0
                            taus[k + j] = tau
                            j += 1
                            continue
                        if c:   # (a later stage, or the tick's fix: finished in Python)
                            eng.finish_tick(c, rows, m, det)
                        else:   # (no kit for the rest: the command through the link)
                            eng.end_stretch()
                            link.send_tau(eng.tau)
                    else:       # (a link problem: the tick finished in Python)
                        counts["health problem"] += 1
                    python(k + j)
                    j, done = j + 1, True
                    break
            elif c and events == "through":
                with span() if c == BREAK_HEALTH else contextlib.nullcontext():
                    if c == BREAK_HEALTH:
                        counts["health"] += 1
                        checks.append(t)
                    link.count_now(sk)
                    if not go_on_or_finish(eng, ek, c, rows, m, t, tau, rec, det, counts):
                        link.note_stretch(sk)
                        python(k + j)
                        j, done = j + 1, True
                        break
            elif c:
                code = c
                break
            assert send_tau_nb(sk, tau) == 0
            taus[k + j] = tau
            quiet += 1
            j += 1
        counts["quiet"] += quiet
        k += j
        if done:
            continue
        if code == BREAK_HEALTH:   # ("finish": the check's tick in Python)
            counts["health"] += 1
            with span():
                link.note_stretch(sk)
                eng.finish_tick(code, rows, m, det)
            python(k)
            k += 1
            continue
        link.note_stretch(sk)
        if code > 0:
            counts["break"] += 1
            eng.finish_tick(code, rows, m, det)
            python(k)
            k += 1
            continue
        eng.end_stretch()
        if code < 0:
            python_tick(k)
            k += 1
    eng.end_stretch()
    return {"taus": taus, "counts": counts, "checks": checks}


class _ScoredWatch:
    """``on_tick`` of a flight: each tick's time, true distance and thrust, the modes and
    reasons as they change; a stretch's ticks from its records (``on_stretch``)."""

    def __init__(self, sim, link) -> None:
        self.sim, self.wall, self.faults = sim, sim.world.walls[0], link.faults
        self.t, self.x, self.tau, self.modes = [], [], [], []

    def _mode(self, e) -> None:
        if not self.modes or self.modes[-1][1:] != (e.mode, e.mode_reason):
            self.modes.append((round(e.t, 6), e.mode, e.mode_reason))

    def __call__(self, e) -> None:
        from sim.truth import true_wall_state
        if self.faults is not None:
            self.faults.on_tick(e, e.t)
        sim = self.sim
        self.t.append(e.t)
        self.x.append(true_wall_state(sim.eta, sim.nu, self.wall)[0])
        self.tau.append(e.tau.copy())
        self._mode(e)

    def stretch_room(self, e, sp_out: np.ndarray) -> int:
        quiet = getattr(self.faults, "quiet_until", None)
        if self.faults is not None and (quiet is None or quiet(e.t) - e.t < 2 * e.config.period_s):
            return -1
        sp = e.follower.setpoint
        sp_out[0], sp_out[1], sp_out[2], sp_out[3] = sp.x_d, sp.psi_d_deg, sp.z_d, sp.ydot_d
        if self.faults is None:
            return 10 ** 9
        return int(min((quiet(e.t) - e.t) / e.config.period_s, 1e9)) - 1

    def on_stretch(self, recs: np.ndarray, fixes=()) -> None:
        from sim.stretch import RECORD_COLUMNS
        from sim.truth import true_wall_state
        eta0 = RECORD_COLUMNS.index("state0")
        for r in recs:
            eta = r[eta0:eta0 + 6]
            self.t.append(float(r[0]))
            self.x.append(true_wall_state(eta, r[eta0 + 6:eta0 + 12], self.wall)[0])
            self.tau.append(np.array(r[10:14]))


def fly_scored(text: str, duration_s: float, how: str = "tick", commands: tuple = (),
        link_wrap=None) -> dict:
    """Fly the scenario ``text`` for ``duration_s``: ``how`` "tick" (every tick walks) or
    "stretch" (compiled stretches where they are exact); ``commands`` ``(t, cmd)`` given
    after the tick at ``t``; ``link_wrap(link)`` the link the engine is given (a fault of the
    test's). Returns the ticks' time, true distance and thrust, the contacts, the modes, the
    alerts, the commands' answers and the stretch statistics."""
    from core.clock import run_lockstep as run_per_tick
    from core.engine import Engine
    from sim.scenario import build, parse_scenario
    from sim.stretch import StretchStats, run_lockstep
    sim, link, cfg = build(parse_scenario(text, "flight", "test"), 1, "fix")
    eng = Engine(link if link_wrap is None else link_wrap(link), cfg)
    alerts: list = []
    raise_alert = eng._alert

    def alert(level: str, msg: str) -> None:
        alerts.append((round(eng.t, 6), level, msg))
        raise_alert(level, msg)

    eng._alert = alert
    if how == "tick":
        eng.calm_ticks = False
    assert eng.command({"op": "arm"})["ok"]
    watch, acks, t0, stats = _ScoredWatch(sim, link), [], 0.0, StretchStats()
    for t, cmd in tuple(commands) + ((duration_s, None),):
        if how == "tick":
            run_per_tick(eng, link, t - t0, watch)
        else:
            run_lockstep(eng, link, t - t0, watch, stats=stats)
        watch._mode(eng)
        if cmd is not None:
            acks.append((eng.t, eng.mode, eng.command(cmd)))
        t0 = t
    x = np.array(watch.x)
    return {"t": np.array(watch.t), "x": x, "tau": np.array(watch.tau),
            "closest_m": float(x.min()) if x.size else math.inf,
            "contacts": len(sim.contacts), "modes": watch.modes, "alerts": alerts,
            "acks": acks, "stretched": stats.stretched, "engine": eng}


def assert_same_flights(tick: dict, stretched: dict) -> None:
    """A :func:`fly_scored` flight in compiled stretches is its per-tick flight: the same
    modes, alarms, contacts, true distance and thrust on every tick (and some stretched)."""
    assert stretched["stretched"] > 0
    assert stretched["modes"] == tick["modes"]
    assert [a for a in stretched["alerts"] if a[1] == "alarm"] == \
        [a for a in tick["alerts"] if a[1] == "alarm"]
    assert stretched["contacts"] == tick["contacts"]
    np.testing.assert_array_equal(stretched["x"], tick["x"])
    np.testing.assert_array_equal(stretched["tau"], tick["tau"])


class Flights(dict):
    """Flights by key, ``fly(key)`` each, flown in this process when a test first asks for it
    (a module-scoped fixture's: the tests of one flight share it; CI asks for the stretches
    only)."""

    def __init__(self, fly: Callable) -> None:
        super().__init__()
        self._fly = fly

    def __missing__(self, key):
        self[key] = self._fly(key)
        return self[key]


class FlightPairs(dict):
    """Flights by ``(name, "tick" / "stretch")``, ``fly((name, how))`` each (a module-level
    function: it runs in a worker process), the pair of a name flown in two processes when a
    test first asks for one of them: a test flies at most its own pair (within its timeout)."""

    def __init__(self, fly: Callable) -> None:
        super().__init__()
        self._fly = fly

    def __missing__(self, key):
        from sim.experiments.executor import run_tasks
        pair = [(key[0], "tick"), (key[0], "stretch")]
        self.update(zip(pair, run_tasks(self._fly, pair, jobs=2)))
        return self[key]
