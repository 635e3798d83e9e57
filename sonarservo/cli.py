"""The ``sonarservo`` command: one entry point, subcommands dispatched lazily.

This package is the composition root: the only place that knows all of ``core`` (the
vehicle's side), ``sim`` (the simulator and its experiments), ``tools`` (what runs after a
trial) and ``console``. Each subcommand
lives in the module that owns it, as ``main(argv) -> int``; importing this module imports none
of them, so ``sonarservo decode`` never loads Textual or the simulator.
"""
from __future__ import annotations

import importlib
import sys

SUBCOMMANDS = {
    "console": ("console.app", "main", "start the operator console (default: on the built-in simulator)"),
    "run": ("sim.experiments.run", "main", "run a scenario headless in lockstep simulation and report metrics"),
    "sweep": ("sim.experiments.sweep", "main", "robustness sweep of the true vehicle (docs/VEHICLE.md §2.2) against the paper's bounds"),
    "tune": ("sim.experiments.tune", "main", "search the gains with Optuna over scenarios and seeds (docs/SCENARIOS.md 'Tuning')"),
    "campaign": ("sim.experiments.campaign", "main", "randomised runs (starts, waves, currents, model error, faults): success rate, collisions, worst runs"),
    "core": ("sonarservo.cli", "core_main", "run a core with no console, listening for consoles"),
    "vehicle": ("sim.virtual", "main", "run a virtual vehicle that speaks the real device protocols"),
    "decode": ("core.protocols.decode", "main", "decode a device recording to JSON lines"),
    "export": ("tools.export", "main", "an MCAP recording as JSON lines (--jsonl), or an old JSON-lines dump as MCAP"),
    "replay": ("sonarservo.cli", "replay_main", "re-run detection, fusion and control on an MCAP recording (open loop, or --closed-loop in the simulator)"),
    "recover": ("core.recording.recover", "main", "finish a recording a killed core left unfinished (summary and footer), so it opens everywhere"),
    "import": ("tools.oculus_import", "main", "wrap device data as a recording: import oculus FILE... OUT.mcap"),
    "identify": ("tools.identify", "main", "fit the controller's model (added mass, damping, buoyancy) to an MCAP recording"),
    "calibrate": ("tools.calibrate", "main", "fit the sonar's range scale and offset and its yaw from the DVL to a recording of the calibration manoeuvre"),
}


class LazyModule:
    """A module imported at its first attribute read: ``tools.identify`` for ``sonarservo run``,
    which only an identification run reads (a wall-following run does not pay its import)."""

    def __init__(self, name: str) -> None:
        self._name = name

    def __getattr__(self, attr: str):
        return getattr(importlib.import_module(self._name), attr)

    def __repr__(self) -> str:
        return f"<LazyModule {self._name}>"


def core_main(argv: list[str]) -> int:
    """``sonarservo core``: :func:`core.server.main` with the simulator available for a
    SCENARIO (imported only when one is served: a hardware core never loads it).

    The shutdown signals are blocked before anything is imported: numpy and others start
    threads at import, and a thread that does not block them would take a SIGTERM with the
    default action, killing the core without making the link safe (:mod:`core.lifetime`)."""
    from core.lifetime import block_shutdown_signals
    block_shutdown_signals()
    from core.server import main

    def sim_factory(scenario, seed):
        from sim.serve import scenario_parts
        return scenario_parts(scenario, seed)
    return main(argv, sim_factory)


def replay_main(argv: list[str]) -> int:
    """``sonarservo replay``: :func:`tools.replay.main` with the simulator's closed loop
    available (:func:`tools.closed_loop.closed_loop`, imported only for it)."""
    from tools.replay import main

    def closed_loop(path, overrides):
        from tools.closed_loop import closed_loop as run
        return run(path, overrides)
    return main(argv, closed_loop)


def _usage() -> str:
    lines = ["usage: sonarservo [SUBCOMMAND] [ARGS...]", "", "subcommands:"]
    for name, (_, _, text) in SUBCOMMANDS.items():
        lines.append(f"  {name:<9} {text}")
    lines.append("")
    lines.append("With no subcommand, starts the console. 'sonarservo SUBCOMMAND -h' for its options.")
    return "\n".join(lines)


def _exit_at_once(rc: int) -> None:
    """``sonarservo run``'s process gone once its run is over, as the program (not a ``main``
    called in another process): its outputs are written and closed (the JSON, the CSV, the
    recording: its child waited for), so the atexit handlers are run, the standard streams
    flushed, and ``os._exit`` ends it without the interpreter's teardown (every module's and
    object's clean-up, numba's and LLVM's among them: 0.3-0.6 s quiet, 1-2 s loaded, of a
    2 s process; docs/PERFORMANCE.md, recchild, session 17). A thread not a daemon still
    running: the ordinary exit, which waits for it."""
    import atexit
    import os
    import threading
    if any(t.is_alive() and not t.daemon for t in threading.enumerate() if t is not threading.main_thread()):
        return
    atexit._run_exitfuncs()
    for f in (sys.stdout, sys.stderr):
        try:
            f.flush()
        except (AttributeError, OSError, ValueError):
            pass
    os._exit(rc)


def main(argv: list[str] | None = None) -> int:
    as_program = argv is None
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    name = argv.pop(0) if argv and not argv[0].startswith("-") else "console"
    if name not in SUBCOMMANDS:
        print(f"sonarservo: unknown subcommand {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module, func, _ = SUBCOMMANDS[name]
    if name == "run":   # an IDENT run is scored with the identification fit, a tool (sim may not import tools)
        if any(a == "--record" or a.startswith("--record=") for a in argv):
            # the recorder's child started first, forked before this process imports numpy,
            # the engine or the simulator (core.recording.fork.prestart): the writer's modules
            # are its imports alone, beside this process' own and the run's set-up, and the
            # pages the two share are few (each the parent writes after the fork is copied)
            from core.recording.fork import prestart
            prestart()
        import sim.experiments.run
        sim.experiments.run.IDENT_FIT = LazyModule("tools.identify")
    rc = int(getattr(importlib.import_module(module), func)(argv) or 0)
    if as_program and name == "run":
        _exit_at_once(rc)
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
