"""Benchmark: what recording costs the control loop, and how fast a recording replays.

    .venv/bin/python bench/bench_record.py [--repeats 3] [--duration 10]

paper-calm in lockstep paced to real time (50 Hz ticks) with the sonar frames padded to 3000 range bins x 256 beams (the
full-rate case: 2 Hz frames of 3000 x 256 plus every sample), recording off and on
(MCAP, :mod:`core.recording.writer`) interleaved in the same process. Per tick the engine's
own compute time (``Engine.stats.compute``: poll to the end of the tick, the recorder's
hand-off included; the writer thread runs alongside), with the GIL switch interval of
``sonarservo core`` (0.5 ms). Reported: p99 and median per run,
the median over repeats, on - off and on / off; then ``sonarservo replay`` of the last
recording: x real time.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from core.clock import run_lockstep  # noqa: E402
from core.engine import Engine  # noqa: E402
from core.messages import SonarFrame  # noqa: E402
from core.recording.replay import load_inputs, replay  # noqa: E402
from core.recording.writer import McapRecorder  # noqa: E402
from sim.scenario import build, load_scenario  # noqa: E402

BINS = 3000


class PadLink:
    """The simulated link with every frame padded to BINS range bins (zeros beyond)."""

    def __init__(self, link):
        self._link = link

    def __getattr__(self, name):
        return getattr(self._link, name)

    def poll(self):
        out = []
        for s in self._link.poll():
            if type(s) is SonarFrame and s.n_bins < BINS:
                img = np.zeros((BINS, s.n_beams), np.uint8)
                img[:s.n_bins] = s.image
                s = replace(s, image=img)
            out.append(s)
        return out


def one(duration: float, path: str | None) -> tuple[np.ndarray, dict | None]:
    sim, link, cfg = build(load_scenario("paper-calm"), 1)
    plink = PadLink(link)
    rec = McapRecorder(path) if path else None
    eng = Engine(rec.tap(plink) if rec else plink, cfg, recorder=rec)
    if rec:
        rec.attach(eng, {"scenario": "paper-calm", "bench": True})
    eng.command({"op": "arm"})
    eng.stats.compute = type(eng.stats.compute)(maxlen=10**6)
    period = cfg.period_s
    next_t = [time.perf_counter()]

    def pace(_eng):  # real time: the writer has the wall time a trial gives it, no more
        next_t[0] += period
        delay = next_t[0] - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    run_lockstep(eng, link, duration, pace)
    status = None
    if rec:
        rec.close()
        status = rec.status()
    return np.asarray(eng.stats.compute) * 1e3, status


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=10.0)
    a = ap.parse_args()
    # as `sonarservo core` runs its loop (core/server.py): the GIL handed back within 0.5 ms
    sys.setswitchinterval(0.0005)
    tmp = tempfile.mkdtemp(prefix="bench-record-")
    path = os.path.join(tmp, "bench.mcap")
    one(2.0, None)  # warm the compiled code
    p99 = {"off": [], "on": []}
    med = {"off": [], "on": []}
    status = None
    for r in range(a.repeats):
        for mode in ("off", "on"):
            c, st = one(a.duration, path if mode == "on" else None)
            p99[mode].append(float(np.percentile(c, 99)))
            med[mode].append(float(np.median(c)))
            status = st or status
            print(f"repeat {r} {mode:>3}: tick p99 {p99[mode][-1]:.3f} ms, median {med[mode][-1]:.3f} ms"
                  + (f", {st['messages']} messages, {st['bytes'] / 1e6:.1f} MB, {st['frames']} frames, "
                     f"{st['frames_dropped']} dropped" if st else ""), flush=True)
    off, on = statistics.median(p99["off"]), statistics.median(p99["on"])
    print(f"tick p99 median of {a.repeats}: off {off:.3f} ms, on {on:.3f} ms: on - off {on - off:+.3f} ms, "
          f"ratio {on / off:.3f}; median tick off {statistics.median(med['off']):.3f} ms, on "
          f"{statistics.median(med['on']):.3f} ms; file {os.path.getsize(path) / 1e6:.1f} MB")
    t0 = time.perf_counter()
    inp = load_inputs(path)
    t_load = time.perf_counter() - t0
    speeds = []
    for _ in range(a.repeats):
        rep = replay(inp)
        speeds.append(rep["x_real_time"])
    print(f"replay: read {t_load:.2f} s, engine {statistics.median(speeds):.0f}x real time (median of "
          f"{a.repeats}; with the read {rep['recorded_s'] / (t_load + rep['replay_wall_s']):.0f}x), exact {rep['exact']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
