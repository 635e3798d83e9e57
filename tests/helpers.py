"""Plain helpers shared by the test modules (import as ``from helpers import ...``: pytest puts
``tests/`` on ``sys.path``)."""
from __future__ import annotations

import threading
import time


def wait_for(pred, timeout: float = 3.0, step: float = 0.01) -> bool:
    """Poll ``pred()`` every ``step`` s until it is true or ``timeout`` s have passed; the
    last answer, as a bool."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(step)
    return bool(pred())


class FakeClock:
    """A monotonic clock the test moves by hand: pass it where the code under test takes
    ``clock=time.monotonic``, so timeouts are judged on this clock and not on how fast the
    machine happens to run the threads. Thread safe; never goes back."""

    def __init__(self, t: float = 1000.0) -> None:
        self._t = float(t)
        self._lock = threading.Lock()

    def __call__(self) -> float:
        with self._lock:
            return self._t

    def set(self, t: float) -> float:
        """Move the clock to ``t`` s (>= now); returns it."""
        with self._lock:
            if t < self._t:
                raise ValueError(f"FakeClock: {t} is before now ({self._t}): a monotonic clock does not go back")
            self._t = float(t)
            return self._t

    def advance(self, dt: float) -> float:
        """Move the clock on by ``dt`` s (>= 0); returns the new time."""
        if dt < 0:
            raise ValueError(f"FakeClock: cannot advance by {dt} s")
        with self._lock:
            self._t += float(dt)
            return self._t


class LoopCommands:
    """Operator commands applied on the loop's own thread, as the core service applies them
    (``CoreService`` serves its channel in ``on_tick``): the engine is no thread-safe object,
    and a command applied from the test's thread raced the ticks (an arm's armed heartbeat
    read by a tick before the arm returned: "vehicle armed by another station", under load).
    ``serve(engine)`` from ``on_tick``; ``__call__(cmd)`` waits for the ack (``timeout_s``
    real time, then TimeoutError naming the command)."""

    def __init__(self, timeout_s: float = 20.0) -> None:
        import queue
        self._q = queue.Queue()
        self.timeout_s = timeout_s

    def serve(self, engine) -> None:
        while not self._q.empty():
            cmd, box, done = self._q.get_nowait()
            try:
                box.append(engine.command(cmd))
            finally:
                done.set()

    def __call__(self, cmd: dict) -> dict:
        import threading
        box: list = []
        done = threading.Event()
        self._q.put((cmd, box, done))
        if not done.wait(self.timeout_s) or not box:
            raise TimeoutError(f"the loop did not apply {cmd} within {self.timeout_s:g} s")
        return box[0]


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago (for a MAVLink endpoint in a test)."""
    import socket
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class SilencedAfter:
    """A link whose samples of one type are gone from a link time on: a device falling silent
    (a sonar whose frames stop, a DVL unplugged) while everything else goes on."""

    def __init__(self, link, sample_type: type, t_off_s: float) -> None:
        self.link, self.sample_type, self.t_off_s = link, sample_type, t_off_s

    def __getattr__(self, name):
        return getattr(self.link, name)

    def poll(self):
        now = self.link.now()
        return [s for s in self.link.poll()
                if not (type(s) is self.sample_type and now >= self.t_off_s)]


def mode_log():
    """An engine recorder that keeps the mode changes, ``(t rounded to 0.01 s, from, to,
    reason)``, in ``modes`` and the alerts, ``(level, text)``, in ``alerts``."""
    from core.recording.base import EngineRecorder

    class ModeLog(EngineRecorder):
        def __init__(self):
            self.modes, self.alerts = [], []

        def write(self, kind, t, payload):
            if kind == "mode":
                self.modes.append((round(t, 2), payload["from"], payload["to"], payload["reason"]))
            elif kind == "alert":
                self.alerts.append((payload["level"], payload["text"]))

    return ModeLog()


def armed_in_a_current(engine_cls, name: str, speed_mps: float = 0.1, direction_deg: float = 90.0):
    """paper-calm's simulator with a uniform current (the disturbance; 90 deg: across the
    wall), an engine of ``engine_cls`` on its link recording to a :func:`mode_log`, armed.
    Returns ``(link, engine, log)``."""
    from sim.scenario import BUILTINS, build, parse_scenario
    sc = parse_scenario(BUILTINS["paper-calm"] + f"\n[current]\nspeed_mps = {speed_mps!r}\n"
                        f"direction_deg = {direction_deg!r}\n", name, "test")
    _, link, cfg = build(sc)
    log = mode_log()
    eng = engine_cls(link, cfg, recorder=log)
    assert eng.command({"op": "arm"})["ok"]
    return link, eng, log


def fly_armed(sim, link, cfg, duration_s: float, actions: tuple = ()) -> dict:
    """A flight per tick in lockstep (the ladder's calm off) of the engine on ``link``, armed at
    0 s; ``actions`` ``(t, fn)``: ``fn(engine)`` after the tick at ``t`` (a command), its results
    in ``"acted"``. Returns the engine, its mode log (:func:`mode_log`: ``modes``, ``alerts``),
    the sonar head's closest approach to the wall and the hull's contacts (the simulator's truth)."""
    import math

    from core.clock import run_lockstep
    from core.engine import Engine
    from sim.truth import sonar_xy

    log = mode_log()
    eng = Engine(link, cfg, recorder=log)
    eng.calm_ticks = False
    assert eng.command({"op": "arm"})["ok"]
    closest = [math.inf]

    def on_tick(e):
        closest[0] = min(closest[0], sim.world.clearance(sonar_xy(sim.eta)))

    acted, t0 = [], 0.0
    for t, fn in actions:
        run_lockstep(eng, link, t - t0, on_tick)
        acted.append(fn(eng))
        t0 = t
    run_lockstep(eng, link, duration_s - t0, on_tick)
    return {"engine": eng, "modes": log.modes, "alerts": log.alerts, "acted": acted,
            "closest_m": closest[0], "contacts": len(sim.contacts)}


def recorded_with_a_stopped_child(path):
    """paper-waves seed 2 (its waves on the vehicle) on an engine recorded by a
    :class:`core.recording.process.ProcessRecorder` to ``path``, armed, its child stopped
    (SIGSTOP) once it has opened the file: the loop's waits on a child that takes nothing.
    Returns ``(recorder, engine, link)``; the caller closes the recorder."""
    import os
    import signal

    from core.engine import Engine
    from core.recording.process import ProcessRecorder
    from sim.scenario import build, load_scenario

    rec = ProcessRecorder(path)
    _, link, cfg = build(load_scenario("paper-waves"), 2)
    eng = Engine(rec.tap(link), cfg, recorder=rec)
    rec.attach(eng, {"scenario": "paper-waves", "seed": 2})
    eng.command({"op": "arm"})
    assert rec.ready.wait(30.0)   # the child has opened the file: it is stopped writing
    os.kill(rec._proc.pid, signal.SIGSTOP)
    return rec, eng, link


def unrecorded_paper_waves(duration_s: float):
    """The same paper-waves seed 2 flight as :func:`recorded_with_a_stopped_child`'s,
    unrecorded, armed at 0 s and flown ``duration_s`` in lockstep: the engine, whose mode and
    thrust a recorded run must match."""
    from core.clock import run_lockstep
    from core.engine import Engine
    from sim.scenario import build, load_scenario

    _, link, cfg = build(load_scenario("paper-waves"), 2)
    alone = Engine(link, cfg)
    alone.command({"op": "arm"})
    run_lockstep(alone, link, duration_s)
    return alone
