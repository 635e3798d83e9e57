"""A recording begun in mid-session, replayed: ticks identical out of the ticks recorded.

    .venv/bin/python bench/bench_replay_mid_session.py [--seed N] [--duration S]

A real :class:`core.engine.Engine` flies paper-waves in a 0.15 m/s current on the simulator
(lockstep, as ``sonarservo run``), the operator's commands through ``Engine.command``: x_d,
psi_d and kv changed at 20 s, a step of x_d at 30 s; the recording is begun at 34 s with the
core's own ``record`` command (:class:`core.server.CoreService`, as the console's ``R``),
with the step still holding; then ki_x and kx changed, the sonar silent 50-56 s (LOST WALL),
a short IDENT from 65 s, a step of psi_d at 100 s, ``revert`` at 110 s, and the recording
closed at ``--duration``. The recording is replayed (:func:`tools.replay.replay`) three
ways: as it is (every tick identical), with its start state left out (the engine from the
configuration, as before the state was recorded) and with ``kv=14`` on top of the restored
state. Also the time :func:`core.engine.state.snapshot` takes (the ``record`` command's cost
in the loop) and the size of the state record. Figures in docs/PERFORMANCE.md.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from core.engine import Engine  # noqa: E402
from core.engine.state import snapshot  # noqa: E402
from core.recording.base import SAMPLE_DEVICES  # noqa: E402
from core.server import CoreService  # noqa: E402
from sim.scenario import BUILTINS, build, parse_scenario  # noqa: E402
from tools.replay import load_inputs, replay  # noqa: E402

#: where the tick's sonar samples are in ``Engine._tick_samples`` (``SAMPLE_DEVICES``)
_SONAR = SAMPLE_DEVICES.index("sonar")

SCENARIO = BUILTINS["paper-waves"] + """
[current]
speed_mps = 0.15
direction_deg = 60.0

[[faults]]
kind = "sonar_blackout"
start_s = 50.0
duration_s = 6.0
"""
IDENT_PLAN = {"axes": ["yaw"], "amplitudes": [0.1, 0.2], "step_s": 2.0, "rest_s": 2.0,
              "sweep_s": 6.0, "lead_s": 1.0}


def session(tmp: Path, seed: int, duration: float) -> tuple[Path, Engine, list[str]]:
    sc = parse_scenario(SCENARIO, "paper-waves-current", "bench")
    _, link, cfg = build(sc, seed)
    eng = Engine(link, cfg)
    svc = CoreService(eng, None, tmp / "defaults.toml", record_dir=tmp,
                      source={"scenario": sc.name, "seed": seed})
    seen = [0]
    modes: list[str] = []

    def run_to(t_s: float) -> None:
        while eng.t < t_s - 1e-9:
            link.advance(cfg.period_s)
            eng.tick()
            rec = svc.recording
            if rec is not None:
                modes.append(str(eng.mode))
                seen[0] += eng._tick_samples[_SONAR]   # (the tick's sonar samples)
                while seen[0] - rec.status()["frames"] >= 7:   # a real-time recorder drops at 8
                    time.sleep(0.002)

    def cmd(c: dict) -> None:
        ack = eng.command(c)
        print(f"  t {eng.t:6.2f} s  {eng.mode:<10} {c} -> {'ok' if ack.get('ok') else ack.get('error')}")

    cmd({"op": "arm"})
    run_to(20.0)
    cmd({"op": "set", "values": {"x_d": 3.0, "psi_d_deg": 10.0, "kv": 12.0}})
    run_to(30.0)
    cmd({"op": "step", "key": "x_d", "size": 0.3, "hold_s": 8.0})
    run_to(34.0)
    ack = svc.handle({"op": "record", "path": "mid.mcap"})
    print(f"  t {eng.t:6.2f} s  {eng.mode:<10} record -> {ack}")
    run_to(45.0)
    cmd({"op": "set", "values": {"ki_x": 2.5, "kx": 0.8}})
    run_to(65.0)
    cmd({"op": "ident", "plan": IDENT_PLAN})
    run_to(100.0)
    cmd({"op": "step", "key": "psi_d_deg", "size": 5.0, "hold_s": 6.0})
    run_to(110.0)
    cmd({"op": "revert"})
    run_to(duration)
    st = svc.recording.status()
    print(f"  recorder: {st['frames']} frames, {st['frames_dropped']} dropped, "
          f"{st['records_dropped']} records dropped")
    svc.close_recording()
    return tmp / "mid.mcap", eng, modes


def line(name: str, rep: dict) -> str:
    d = rep["differences"]
    same = min(s["identical"] for k, s in d.items() if not k.startswith("fix_"))
    return (f"{name:<34} exact {str(rep['exact']):<5} ticks identical {same}/{rep['ticks']}  "
            f"modes differ {rep['ticks_mode_differs']:>4}  fixes changed {rep['fixes']['changed']:>3}  "
            f"tau_X rms {d['tau_X']['rms'] or 0:.3g} N  tau_Y rms {d['tau_Y']['rms'] or 0:.3g} N")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--duration", type=float, default=120.0)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        path, eng, modes = session(Path(tmp), args.seed, args.duration)
        print("  modes recorded:", ", ".join(f"{m} {modes.count(m)}" for m in dict.fromkeys(modes)))
        inp = load_inputs(path)
        size = len(json.dumps(inp.state))
        print(line("replayed", replay(inp)))
        print(line("without the start state (before)", replay(replace(inp, state=None))))
        print(line("--set kv=14", replay(inp, {"kv": 14.0})))
    times = []
    for _ in range(50):
        t0 = time.perf_counter()
        snapshot(eng)
        times.append(time.perf_counter() - t0)
    print(f"snapshot: median {statistics.median(times) * 1e3:.2f} ms, max {max(times) * 1e3:.2f} ms; "
          f"state record {size / 1e3:.0f} kB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
