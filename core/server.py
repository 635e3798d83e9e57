"""``sonarservo core``: a core with no console attached, serving consoles over the channel.

::

    sonarservo core [SCENARIO] [--link LINK.toml] [--listen ADDRESS] [--authkey-file F]
                    [--speed S] [--seed N] [--arm] [--defaults FILE] [--warmup S] [--hold]
                    [--record PATH] [--record-frames N] [--record-dir DIR]
                    [--foxglove [[HOST:]PORT]]

With a SCENARIO (default ``paper-calm``) the core drives the simulator paced to the wall clock
(``--speed`` times faster); with ``--link`` it drives the hardware described by the link file
and always starts disarmed. The engine loop runs in its own thread on
:func:`core.clock.run_realtime`; everything that touches the engine (commands, telemetry
snapshots, frames) happens between ticks in that thread, so the engine needs no lock. Encoding
and sending happen in a publisher thread and never block the loop.

Defaults file
-------------
The operator's saved setpoints, gains and detector settings (:mod:`core.defaults`) override
the scenario's values when the file exists.

:func:`start_core_process` is what the console uses to start an embedded core: a subprocess
(``python -m sonarservo core``), started before the Textual app.

The core knows no simulator (``core`` never imports ``sim``): what it drives comes in as
:class:`CoreParts`, from a link file (:func:`hardware_parts`) or from the ``sim_factory`` the
``sonarservo`` command passes (:func:`sim.serve.scenario_parts`).
"""
from __future__ import annotations

import argparse
import math
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from core.defaults import apply_defaults, defaults_path, load_defaults  # noqa: F401 (re-exported)
from core.channel import (DEFAULT_ADDRESS, ChannelError, CoreServer, check_listen, encode_frame,
                          is_loopback, parse_address, read_authkey)
from core.lifetime import (SHUTDOWN_SIGNALS, block_shutdown_signals, die_with_parent,
                           wait_for_shutdown)
from core.link import make_safe
from core import validate

TELEMETRY_HZ = 10.0
#: where the ``record`` command writes unless ``--record-dir`` says otherwise (the core's cwd)
DEFAULT_RECORD_DIR = "recordings"
#: the commands the core service handles itself, before the engine's registry
#: (core.engine.commands.COMMANDS): op -> the name of its :class:`CoreService` method
SERVICE_COMMANDS = {"record": "_record", "record_stop": "_record_stop",
                    "save_defaults": "_save_defaults"}


# --------------------------------------------------------------------------- building a core
@dataclass(frozen=True, slots=True)
class CoreParts:
    """What a core is built from: its link to the vehicle and where it came from.

    Attributes
    ----------
    link : Link
        The vehicle: hardware (:class:`core.hwlink.HardwareLink`) or a simulated one.
    config : EngineConfig
        The engine's configuration before the operator's defaults file is applied.
    label : str
        What the core drives, for its log line ("link vehicle.toml", "simulator paper-calm").
    simulated : bool
        True for a simulated link (may be armed at start, sped up, warmed up in lockstep).
    truth : callable or None
        Simulated links only: the true wall state for display, never used for control.
    """

    link: Any
    config: Any
    label: str
    simulated: bool = False
    truth: Callable[[], dict] | None = None


#: Builds the parts of a simulated core: ``(scenario or None, seed or None) -> CoreParts``.
#: The core knows no simulator; the ``sonarservo`` command passes one in
#: (:func:`sim.serve.scenario_parts`).
SimFactory = Callable[[str | None, int | None], CoreParts]


def hardware_parts(link_file: str) -> CoreParts:
    """The parts of a core on real hardware, from a link file (:mod:`core.linkfile`)."""
    from core.engine import EngineConfig
    from core.hwlink import HardwareLink
    link = HardwareLink(link_file)
    ident = link.linkfile.ident   # the link file's [ident]: the manoeuvre sized for the tank
    mount = link.linkfile.mount   # [mount]: sound speed, the head's range scale, offset, yaw
    # an Oculus fired at [sonar] range_m: the core knows its range before the first frame (an
    # x_d beyond its reach refused, core.control.check_reach); other heads' from their frames
    sonar = link.linkfile.sonar
    reach = {"sonar_range_m": sonar.range_m} if sonar is not None and sonar.kind == "oculus" else {}
    # the floor the [dvl] table states, if any (a z_d within 1 m of it refused,
    # core.control.check_floor; the DVL's altitude too, once it comes)
    dvl = link.linkfile.dvl
    if dvl is not None and dvl.floor_depth_m is not None:
        reach["floor_depth_m"] = dvl.floor_depth_m
    if dvl is not None:   # (its rated range: an altitude beyond it is no floor, core.fusion.note_floor)
        from core.limits import dvl_rated_altitude_m
        reach["dvl_max_altitude_m"] = dvl_rated_altitude_m(dvl.kind, dvl.model)
    return CoreParts(link, EngineConfig(**({"ident": ident} if ident is not None else {}),
                                        **({"mount": mount} if mount is not None else {}), **reach),
                     f"link {link_file}")


def make_engine(parts: CoreParts, defaults_file: Path | None, recorder: Any = None,
                model_params: dict | None = None) -> Any:
    """The engine for ``parts``, with the defaults file applied if it exists; ``recorder``
    (the MCAP :class:`core.recording.writer.McapRecorder`, which also taps the link for every
    input) gets everything the engine sees and does.
    ``model_params`` (``--model``, :func:`core.model_file.load_params_file`): the controller's
    model, the reference set with these values, instead of the scenario's or link's."""
    from core.engine import Engine
    cfg = parts.config
    if model_params is not None:
        from dataclasses import replace
        from core.control import NominalModel
        cfg = replace(cfg, model=NominalModel.from_params(model_params))
    if defaults_file is not None and defaults_file.is_file():
        cfg = apply_defaults(cfg, load_defaults(defaults_file), f"defaults file {defaults_file}")
    link = recorder.tap(parts.link) if recorder is not None else parts.link
    return Engine(link, cfg, truth=parts.truth, recorder=recorder)


def _record_source(args: Any, is_sim: bool) -> dict:
    """What a recording names as its source: the scenario or link file, with its text."""
    src = {"scenario": (args.scenario or "paper-calm") if is_sim else None, "link": args.link,
           "seed": args.seed, "speed": args.speed}
    path = args.link or (args.scenario if is_sim and args.scenario and Path(args.scenario).is_file() else None)
    if path:
        try:
            src["text"] = Path(path).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            src["text_error"] = str(exc)
    return src


# --------------------------------------------------------------------------- serving
def frame_message(frame_id: int, frame: Any, fix: Any, fix_dict: dict | None) -> bytes:
    """Channel message for one processed frame (image downsampled, first returns, inliers)."""
    pts = getattr(fix, "points", None)
    mask = getattr(fix, "inlier_mask", None)
    return encode_frame(frame_id, frame.t, frame.image, frame.bearings, frame.range_start,
                        frame.bin_m, pts, mask, fix_dict)


class _Publisher(threading.Thread):
    """Encodes and sends what the loop hands over; a slot of one (latest wins) per topic."""

    def __init__(self, server: CoreServer):
        super().__init__(name="core-publisher", daemon=True)
        self.server = server
        self.q: queue.Queue = queue.Queue()
        self.stop = threading.Event()

    def put(self, kind: str, payload: Any) -> None:
        self.q.put((kind, payload))

    def run(self) -> None:
        while not self.stop.is_set():
            try:
                kind, payload = self.q.get(timeout=0.2)
            except queue.Empty:
                continue
            if self.q.qsize() > 4:  # fell behind: skip to the newest of each kind
                pending = {kind: payload}
                while True:
                    try:
                        k, p = self.q.get_nowait()
                    except queue.Empty:
                        break
                    pending[k] = p
                items = list(pending.items())
            else:
                items = [(kind, payload)]
            for k, p in items:
                if k == "T":
                    self.server.publish_telemetry(p)
                else:
                    self.server.publish_frame(frame_message(*p))


class CoreService:
    """Glue between an engine, its loop and the channel (the loop thread does engine calls).

    Parameters
    ----------
    engine : Engine
    server : CoreServer
    defaults_file : Path
        Where ``save_defaults`` without a path writes.
    record_dir : Path
        Where the ``record`` command writes (``--record-dir``, default ``./recordings``).
    frame_every : int
        The ``record`` command's recordings keep every Nth sonar frame (``--record-frames``).
    source : dict or None
        What those recordings name as their source (:func:`_record_source`).
    recorder : object or None
        The recorder the core started with (``--record``), which ``record_stop`` also stops.
    """

    def __init__(self, engine: Any, server: CoreServer, defaults_file: Path,
                 record_dir: Path = Path(DEFAULT_RECORD_DIR), frame_every: int = 1,
                 source: dict | None = None, recorder: Any = None):
        self.engine = engine
        self.server = server
        self.defaults_file = defaults_file
        self.record_dir = Path(record_dir)
        self.frame_every = int(frame_every)
        self.source = source
        #: the MCAP recording under way (None: not recording)
        self.recording: Any = recorder
        self.publisher = _Publisher(server)
        self._last_pub = -math.inf  # hold mode
        self._next_pub = -math.inf  # loop mode: next 10 Hz slot, time.monotonic()
        self._last_frame_id = 0
        self._last_wall: float | None = None
        #: wall-clock interval between consecutive thrust commands (engine.sent_monotonic), ms
        self.wall_period_ms: deque[float] = deque(maxlen=500)
        #: wall-clock interval between tick starts (the scheduler's part alone), ms
        self.start_period_ms: deque[float] = deque(maxlen=500)
        self._last_start = 0.0

    def handle(self, cmd: dict) -> dict:
        """Engine command; ``save_defaults`` writes the core's own defaults file and nothing else.

        A console cannot choose where the core writes: a ``path`` other than the configured
        defaults file (``--defaults``, ``$SONARSERVO_DEFAULTS`` or the per-user default) is
        refused, so no local process can make the core overwrite an arbitrary file.
        """
        op = cmd.get("op")
        handler = SERVICE_COMMANDS.get(op) if isinstance(op, str) else None
        return getattr(self, handler)(cmd) if handler is not None else self.engine.command(cmd)

    def _save_defaults(self, cmd: dict) -> dict:
        """``save_defaults``: only to the core's own defaults file, then the engine's command
        (core.engine.commands)."""
        path = cmd.get("path")
        if path not in (None, "") and not _same_file(path, self.defaults_file):
            return {"ok": False, "op": "save_defaults",
                    "error": f"path: the core saves defaults only to {self.defaults_file}, "
                             f"not {path!r}"}
        try:
            self.defaults_file.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            return {"ok": False, "op": "save_defaults",
                    "error": f"path: cannot create {self.defaults_file.parent}: {exc}"}
        return self.engine.command({**cmd, "path": str(self.defaults_file)})

    def _record(self, cmd: dict) -> dict:
        """``record``: start an MCAP recording in the core's own folder (``--record-dir``).

        As with ``save_defaults``, a console cannot choose where the core writes: the file is
        named by the UTC time (``20250101T120000Z.mcap``); a ``path`` may only be a plain file
        name ending ``.mcap`` for a new file in that folder. The engine's link is tapped and
        its recorder replaced between two ticks (this runs in the loop thread)."""
        def refuse(error: str) -> dict:
            return {"ok": False, "op": "record", "error": error}
        if self.recording is not None:
            return refuse(f"already recording to {self.recording.path}: record_stop first")
        name = cmd.get("path")
        if name in (None, ""):
            stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
            name = f"{stamp}.mcap"
            for n in range(2, 100):
                if not (self.record_dir / name).exists():
                    break
                name = f"{stamp}-{n}.mcap"
        elif (not isinstance(name, str) or Path(name).name != name or name.startswith(".")
              or not name.endswith(".mcap")):
            return refuse(f"path: the core records only into {self.record_dir}, as NAME.mcap; "
                          f"not {str(name)[:60]!r}")
        path = self.record_dir / name
        if path.exists():
            return refuse(f"path: {path} exists; the core does not overwrite a recording")
        try:
            self.record_dir.mkdir(parents=True, exist_ok=True)
            from core.recording.writer import McapRecorder
            rec = McapRecorder(path, frame_every=self.frame_every)
        except (OSError, ValueError) as exc:
            return refuse(f"path: {exc}")
        eng = self.engine
        eng.link = rec.tap(eng.link)
        _set_recorder(eng, rec)
        rec.attach(eng, self.source)
        ack = {"ok": True, "op": "record",
               "applied": {"path": str(path.resolve()), "frame_every": self.frame_every}}
        rec.write("header", eng.t, {"source": "sonarservo core (record command)",
                                    "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
        rec.write("command", eng.t, {"command": dict(cmd), "ack": ack})
        self.recording = rec
        return ack

    def _record_stop(self, cmd: dict) -> dict:
        """``record_stop``: the engine back on its own link, the recording closed (summary and
        footer written by a thread of its own, off the loop)."""
        rec = self.recording
        if rec is None:
            return {"ok": False, "op": "record_stop", "error": "not recording"}
        eng = self.engine
        st = rec.status()
        ack = {"ok": True, "op": "record_stop",
               "applied": {"path": str(Path(rec.path).resolve()), "bytes": st["bytes"],
                           "frames": st["frames"], "dropped": st["frames_dropped"] + st["records_dropped"]}}
        rec.write("command", eng.t, {"command": dict(cmd), "ack": ack})
        from core.recording.writer import TapLink
        if isinstance(eng.link, TapLink) and eng.link._rec is rec:
            eng.link = eng.link._link
        _set_recorder(eng, None)
        self.recording = None
        threading.Thread(target=rec.close, name="core-recorder-close", daemon=False).start()
        return ack

    def recorder_status(self) -> dict | None:
        """The telemetry's ``recorder`` block: the MCAP recording under way (None: none)."""
        rec = self.recording
        if rec is None:
            return None
        st = rec.status()
        try:
            size = os.path.getsize(rec.path)  # on disk (compressed chunks); st["bytes"]: message data
        except OSError:
            size = None
        return {"path": str(Path(rec.path).resolve()), "bytes": size, "frames": st["frames"],
                "messages": st["messages"], "rate_hz": st["rate_hz"],
                "dropped": st["frames_dropped"] + st["records_dropped"], "error": st["error"],
                "failure": st["failure"], "last_good_t": st["last_good_t"],
                "frame_every": rec.frame_every}

    def close_recording(self) -> Any:
        """Close the recording under way (the core is stopping); the recorder closed, or None."""
        rec, self.recording = self.recording, None
        if rec is not None:
            rec.close()
        return rec

    def on_tick(self, engine: Any) -> None:
        """Between ticks: answer commands, hand telemetry (10 Hz) and new frames over."""
        now = time.monotonic()
        comp = engine.stats.compute
        start = now - (comp[-1] if comp else 0.0)  # when this tick began
        sent = getattr(engine, "sent_monotonic", None)
        now = sent if sent is not None else now  # when the thrust command went out
        if self._last_wall is not None:
            self.wall_period_ms.append((now - self._last_wall) * 1e3)
            self.start_period_ms.append((start - self._last_start) * 1e3)
        self._last_wall, self._last_start = now, start
        self.server.serve_commands(self.handle)
        if now >= self._next_pub:  # on a fixed 10 Hz grid (re-based if the loop stalled)
            self._next_pub = max(self._next_pub + 1.0 / TELEMETRY_HZ, now - 0.5 / TELEMETRY_HZ)
            self.publisher.put("T", self.snapshot())
        lf = engine.latest_frame()
        if lf is not None and lf[0] != self._last_frame_id:
            self._last_frame_id = lf[0]
            fid, frame, fix = lf
            self.publisher.put("F", (fid, frame, fix, engine._fix_dict(fix)))

    def snapshot(self) -> dict:
        """Engine telemetry plus the core's wall-clock periods (``server`` block): between
        thrust commands (``wall_period_*``, includes the tick's compute jitter) and between
        tick starts (``start_period_ms_p99``, the scheduler alone), over the last 500 ticks."""
        tel = self.engine.telemetry()
        tel["commands"] = self.server.stats()
        tel["recorder"] = self.recorder_status()
        if self.wall_period_ms:
            p = np.asarray(self.wall_period_ms)
            q = np.asarray(self.start_period_ms)
            tel["server"] = {"wall_period_ms_mean": float(p.mean()),
                             "wall_period_ms_p99": float(np.percentile(p, 99)),
                             "wall_period_ms_max": float(p.max()),
                             "start_period_ms_p99": float(np.percentile(q, 99)), "n": int(len(p))}
        return tel

    def run(self, speed: float, stop: threading.Event, hold: bool = False) -> None:
        """Run the loop (or, with ``hold``, only serve the frozen engine) until ``stop``."""
        from core.clock import run_realtime
        self.publisher.start()
        try:
            if hold:
                while not stop.is_set():
                    self.server.serve_commands(self.handle, timeout_s=0.05)
                    now = time.monotonic()
                    if now - self._last_pub >= 1.0 / TELEMETRY_HZ:
                        self._last_pub = now
                        self.publisher.put("T", self.snapshot())
                        lf = self.engine.latest_frame()
                        if lf is not None:
                            self.publisher.put("F", (*lf, self.engine._fix_dict(lf[2])))
            else:
                run_realtime(self.engine, self.engine.link, None, speed, stop, on_tick=self.on_tick)
        finally:
            self.publisher.stop.set()
            self.publisher.join(timeout=1.0)


def _set_recorder(engine: Any, rec: Any) -> None:
    """The engine's recorder is ``rec``: behind the live Foxglove view when one serves (the
    view hands everything on to it, :class:`core.foxglove_live.FoxgloveLive`)."""
    if hasattr(engine.recorder, "inner"):
        engine.recorder.inner = rec
    else:
        engine.recorder = rec


def _same_file(path: Any, target: Path) -> bool:
    """True when ``path`` (from a command) names ``target``."""
    if not isinstance(path, str):
        return False
    try:
        return Path(path).expanduser().resolve() == Path(target).expanduser().resolve()
    except (OSError, RuntimeError, ValueError):
        return False


def raise_priority(rt_priority: int) -> str:
    """Give the control loop real-time scheduling where the system allows it.

    Called from the loop's thread before the publisher thread starts, so both inherit it
    (the publisher holds the GIL while encoding; leaving it at normal priority would invert
    priorities). On a busy 2-core machine a normal-priority loop thread wakes up to several
    ms late (bench/bench_console.py); SCHED_FIFO wakes it on time. Linux keeps 5 % of each
    period for other tasks (sched_rt_runtime_us), and the loop sleeps ~75 % of every period.

    Returns
    -------
    str
        What was obtained: "SCHED_FIFO N", "nice -10" or "normal (...)".
    """
    if rt_priority <= 0:
        return "normal"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(rt_priority)))
        return f"SCHED_FIFO {int(rt_priority)}"
    except (AttributeError, OSError):
        pass
    try:
        os.setpriority(os.PRIO_PROCESS, 0, -10)
        return "nice -10"
    except (AttributeError, OSError):
        return "normal (no permission for a higher priority)"


# --------------------------------------------------------------------------- embedded core
def free_port_pair(host: str = "127.0.0.1") -> int:
    """A port P such that P and P+1 are both free on ``host`` now."""
    for _ in range(50):
        with socket.socket() as s:
            s.bind((host, 0))
            p = s.getsockname()[1]
        if p >= 65534:
            continue
        try:
            with socket.socket() as s2:
                s2.bind((host, p + 1))
            return p
        except OSError:
            continue
    raise ChannelError(f"no free pair of ports on {host}")


def start_core_process(scenario: str = "paper-calm", link_file: str | None = None,
                       address: str | None = None, speed: float = 1.0, arm: bool = True,
                       seed: int | None = None, log_path: str | os.PathLike | None = None,
                       extra: list[str] | None = None) -> tuple[subprocess.Popen, str]:
    """Start ``sonarservo core`` in a process of its own, before any UI exists.

    Returns
    -------
    (Popen, address)
        The process (stdout/stderr to ``log_path`` or discarded) and the address it listens on.
        A hardware link always starts disarmed, whatever ``arm`` says.
    """
    address = address or f"tcp://127.0.0.1:{free_port_pair()}"
    argv = [sys.executable, "-m", "sonarservo", "core"]
    argv += ["--link", str(link_file)] if link_file else [str(scenario)]
    argv += ["--listen", address, "--speed", repr(float(speed)), "--parent-pid", str(os.getpid())]
    if arm and not link_file:
        argv.append("--arm")
    if seed is not None:
        argv += ["--seed", str(int(seed))]
    argv += list(extra or [])
    out = open(log_path, "ab") if log_path else subprocess.DEVNULL
    try:
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)
    finally:
        if log_path:
            out.close()
    return proc, address


# --------------------------------------------------------------------------- CLI
def _parser() -> argparse.ArgumentParser:
    from core.validate import OptionParser, option
    p = OptionParser(prog="sonarservo core",
                                description="Run a core (simulator or hardware) serving consoles.")
    p.add_argument("scenario", nargs="?", default=None,
                   help="scenario name or TOML file (default paper-calm); not with --link")
    p.add_argument("--link", metavar="LINK.toml", help="hardware link file (starts disarmed)")
    p.add_argument("--listen", metavar="ADDRESS", default=DEFAULT_ADDRESS,
                   help=f"channel address, tcp://HOST:PORT (default {DEFAULT_ADDRESS}; PORT+1 "
                        "carries commands). A non-loopback HOST needs --authkey-file")
    p.add_argument("--authkey-file", metavar="F", help="shared secret (>= 16 bytes, mode 600): CURVE")
    p.add_argument("--speed", type=option(float, 0, 1000, lo_open=True), default=1.0,
                   help="simulated seconds per wall second, (0, 1000] (1 on hardware)")
    p.add_argument("--seed", type=option(int, 0), default=None, help="simulator seed (default: the scenario's)")
    p.add_argument("--arm", action="store_true", help="arm at start (simulator only)")
    p.add_argument("--defaults", metavar="FILE", help="defaults file (see sonarservo core docs)")
    p.add_argument("--model", metavar="PARAMS.toml",
                   help="the controller's model from this parameter file (sonarservo identify --out)")
    p.add_argument("--warmup", type=option(float, 0, 86400, unit="s"), default=0.0, metavar="S",
                   help="first run S simulated seconds in lockstep (simulator only)")
    p.add_argument("--hold", action="store_true",
                   help="do not tick: serve the engine as it is (after --warmup): fixed screens")
    p.add_argument("--rt-priority", type=option(int, 0, 99), default=20, metavar="N",
                   help="run the control loop SCHED_FIFO at priority N where permitted (falls back "
                        "to nice -10, then normal); 0 = normal scheduling (default 20)")
    p.add_argument("--record", metavar="PATH",
                   help="record the trial to PATH.mcap, the MCAP trial recording (every input, "
                        "output and command; docs/RECORDINGS.md; its JSON-lines view: sonarservo "
                        "export PATH.mcap --jsonl OUT.jsonl). At start the core first finishes "
                        "its recordings a killed core left unfinished (here and in --record-dir)")
    p.add_argument("--record-dir", metavar="DIR", default=DEFAULT_RECORD_DIR,
                   help="where the record command (the console's record key) writes its MCAP "
                        f"recordings, each named by the UTC time (default ./{DEFAULT_RECORD_DIR})")
    p.add_argument("--record-frames", metavar="N", default=None,
                   help="an MCAP recording keeps every Nth sonar frame (default 1 = every frame, "
                        "which replay needs; 0 = none): --record and the console's record toggle")
    p.add_argument("--foxglove", nargs="?", const="8765", default=None, metavar="[HOST:]PORT",
                   help="serve the trial live to Foxglove (its WebSocket protocol) on "
                        "ws://127.0.0.1:PORT (default 8765): the recording's topics, read-only; a "
                        "non-loopback HOST needs --authkey-file (docs/RECORDINGS.md)")
    p.add_argument("--parent-pid", type=option(int, 1), metavar="PID",
                   help="stop when process PID (the console that started this core) exits; "
                        "checked from the start (embedded cores)")
    return p


def main(argv: list[str] | None = None, sim_factory: SimFactory | None = None) -> int:
    """``sonarservo core`` (started through :func:`sonarservo.cli.core_main`, which blocks the
    shutdown signals before any import starts a thread). ``sim_factory`` builds simulated
    parts for a SCENARIO; without one only ``--link`` hardware cores run."""
    try:
        args = _parser().parse_args(argv)
    except SystemExit as e:   # -h, or a bad option: its one-line error printed
        return int(e.code or 0)
    # before anything else (and before any thread exists): die with the console, and make
    # the shutdown signals pending flags that only the main thread collects
    if args.parent_pid is not None and not die_with_parent(args.parent_pid):
        print(f"sonarservo core: parent process {args.parent_pid} is gone; not starting",
              file=sys.stderr)
        return 2
    block_shutdown_signals()

    def fail(msg: str) -> int:
        print(f"sonarservo core: {msg}", file=sys.stderr)
        return 2

    if args.link and args.scenario:
        return fail("give a SCENARIO or --link, not both")
    if not args.link and sim_factory is None:
        return fail("this entry point runs hardware cores only: give --link LINK.toml "
                    "(simulated cores: `sonarservo core SCENARIO`)")
    if args.link and (args.arm or args.warmup):
        return fail("--arm and --warmup are for the simulator; a hardware core starts disarmed")
    if args.link and args.speed != 1.0:
        return fail(f"--speed: {args.speed:g}: a hardware core runs at 1 (real time)")
    try:
        addr = parse_address(args.listen)
        key = read_authkey(args.authkey_file) if args.authkey_file else None
    except ChannelError as e:
        return fail(str(e))
    try:  # before building anything: the one rule for a non-loopback address (core.channel)
        check_listen(addr.host, key)
        if args.foxglove is not None:
            from core.foxglove_live import from_option
            fox_host, fox_port = from_option(args.foxglove, key)
    except ChannelError as e:
        return fail(str(e))
    dfile = defaults_path(args.defaults)
    model_params = None
    if args.model:
        from core.model_file import load_params_file
        try:
            model_params = load_params_file(args.model)
        except ValueError as e:
            return fail(f"--model: {e}")
    rec = None
    try:
        frame_every = 1 if args.record_frames is None else validate.frame_every("--record-frames", args.record_frames)
    except ValueError as e:
        return fail(str(e))
    # the core's own recordings a killed (or disk-full) core left unfinished: finished first,
    # so that none is overwritten and every one opens everywhere (core.recording.recover)
    from core.recording.recover import RecoveryError, recover_unfinished
    mcap = args.record
    try:
        if mcap:  # a recording is MCAP: a .jsonl name is refused with the command meant
            from core.recording import check_record_path
            check_record_path(mcap)
        recover_unfinished([Path(args.record_dir)] + ([Path(mcap).resolve().parent] if mcap else []), mcap,
                           log=lambda line: print(f"sonarservo core: {line}", file=sys.stderr, flush=True))
    except (RecoveryError, ValueError) as e:
        return fail(str(e))
    if args.record:
        from core.recording import open_recorder
        try:
            rec = open_recorder(args.record, frame_every=args.record_frames)
        except ValueError as e:
            return fail(str(e))
    live = None
    try:
        parts = hardware_parts(args.link) if args.link else sim_factory(args.scenario, args.seed)
        link, is_sim = parts.link, parts.simulated
        if args.foxglove is not None:  # its tap the innermost: a recording's stops and starts leave it
            from dataclasses import replace as _replace
            from core.foxglove_live import FoxgloveLive
            # its worker SCHED_FIFO below the loop: never preempted by other processes while it
            # holds the GIL the loop waits for (docs/PERFORMANCE.md, bench_foxglove)
            live = FoxgloveLive(fox_host, fox_port, key, rt_priority=1 if args.rt_priority > 1 else 0)
            parts = _replace(parts, link=live.tap(link))
        engine = make_engine(parts, dfile, rec, model_params)
        if live is not None:
            live.inner, engine.recorder = engine.recorder, live
            live.attach(engine, _record_source(args, is_sim))
    except Exception as e:  # scenario / link file / defaults errors name their source
        for x in (rec, live):
            if x is not None:
                x.close()
        return fail(str(e))
    if rec is not None:
        rec.attach(engine, _record_source(args, is_sim))
    if rec is not None:
        rec.write("header", engine.t, {
            "source": "sonarservo core", "scenario": (args.scenario or "paper-calm") if is_sim else None,
            "link": args.link, "seed": args.seed, "speed": args.speed,
            "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
    try:
        server = CoreServer(args.listen, key)
    except ChannelError as e:
        link.close()
        for x in (rec, live):
            if x is not None:
                x.close()
        return fail(str(e))
    # nothing is armed or started if the console died or a stop was asked while we built
    pending = signal.sigpending() & set(SHUTDOWN_SIGNALS)
    if pending or (args.parent_pid is not None and os.getppid() != args.parent_pid):
        why = (", ".join(sorted(signal.Signals(x).name for x in pending)) if pending
               else f"parent process {args.parent_pid} gone")
        link.close()
        server.close()
        for x in (rec, live):
            if x is not None:
                x.close()
        print(f"sonarservo core: stopping before start ({why})", file=sys.stderr)
        return 0 if pending else 2
    if args.arm:
        ack = engine.command({"op": "arm"})
        if not ack.get("ok"):
            print(f"sonarservo core: arm refused: {ack.get('error')}", file=sys.stderr)
    if args.warmup > 0:
        from core.clock import run_lockstep
        run_lockstep(engine, link, args.warmup)
    service = CoreService(engine, server, dfile, Path(args.record_dir), frame_every,
                          _record_source(args, is_sim), rec)
    # The publisher thread encodes telemetry and frames under the GIL; a short switch
    # interval hands the GIL back to the loop thread within 0.5 ms of its deadline instead of
    # the default 5 ms, which otherwise shows as control-period jitter.
    sys.setswitchinterval(0.0005)
    stop = threading.Event()
    failure: list[BaseException] = []
    sched: list[str] = []
    started = threading.Event()

    def loop() -> None:
        sched.append(raise_priority(args.rt_priority))  # this thread (and the publisher it starts)
        started.set()
        try:
            service.run(args.speed, stop, hold=args.hold)
        except BaseException as e:  # reported by the main thread, which then makes the link safe
            failure.append(e)
        finally:
            stop.set()

    loop_thread = threading.Thread(target=loop, name="core-loop", daemon=True)
    try:
        loop_thread.start()
        started.wait(5.0)
        print(f"sonarservo core: {parts.label}"
              f" listening on {server.address}{' (CURVE)' if key else ''}; loop scheduling "
              f"{sched[0] if sched else 'unknown'}"
              + (f"; foxglove {live.url}" + ("" if is_loopback(live.host) else
                                             " (read-only, not encrypted: anyone who reaches the port can watch)")
                 if live is not None else ""), flush=True)
        why = wait_for_shutdown(loop_thread, args.parent_pid)
        print(f"sonarservo core: stopping ({why})", file=sys.stderr, flush=True)
        stop.set()
        loop_thread.join(timeout=2.0)
    finally:
        stop.set()
        make_safe(link)
        link.close()  # a hardware link stops its MAVLink heartbeat here
        server.close()
        if live is not None:
            live.close()
            st = live.status()
            print(f"sonarservo core: foxglove view: {st['messages']} messages published, {st['dropped']} "
                  f"items and {st['frames_dropped']} frames dropped, {st['errors']} not built"
                  + (f" ({st['error']})" if st["error"] else ""), file=sys.stderr, flush=True)
        closed = service.close_recording()  # the one under way: --record or the record command's
        if rec is not None:
            rec.close()
        for r in {id(x): x for x in (closed, rec) if x is not None}.values():
            if getattr(r, "failure", None):  # stopped by a full disk, say: the file is left to finish
                print(f"sonarservo core: {r.failure}; {r.path} is unfinished: `sonarservo recover "
                      f"{r.path}` once there is room (the next start does it too)", file=sys.stderr, flush=True)
    if failure:
        e = failure[0]
        print(f"sonarservo core: control loop failed: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    return 0

