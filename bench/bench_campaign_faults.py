"""What a campaign's run costs beside another, by fault kind, and the command flood's parsing.

    .venv/bin/python bench/bench_campaign_faults.py neighbours [--duration 100] [--repeats 5]
    .venv/bin/python bench/bench_campaign_faults.py kinds [--runs 20] [--duration 300]
    .venv/bin/python bench/bench_campaign_faults.py parse [--repeats 5]

``neighbours``: run 0 of ``sonarservo campaign paper-waves --fidelity fix`` (campaign seed
0, ``--duration`` s) in this process, its loop's CPU time (``cpu_time_s``) alone, beside a
process spinning in a pure-Python loop, and beside a process doing campaign run 3 over and
over (what a second ``--jobs`` worker does), the three alternated ``--repeats`` times; the
median of each and the involuntary context switches. A neighbour that slows the run only
when it is another run (not when it only keeps the other core busy) points at what the two
share (cache, memory), not at threads or the core count.

``kinds``: each fault kind's first run among the campaign's first ``--runs`` (and the first
without a fault, the base) at fix fidelity, each profiled once warm on the thread's CPU
clock (``cProfile.Profile(time.thread_time)``): the profiled CPU, the injector's
(:mod:`sim.faults`) functions' cumulative time, and the functions whose own time grows the
most against the base. Profiled times are ~5-8x the real ones: compare within a column.

``parse``: :func:`core.channel.parse_command` of each of the command flood's kinds of
message (:meth:`sim.faults.FaultInjector._flood_message`), us a call (best of
``--repeats`` x 2000).

The load average is printed; on this shared machine compare figures taken in the same
minutes (alternate two trees by running the script from each).
"""
from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import resource
import statistics
import subprocess
import sys
import time
import timeit
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

SCENARIO = "paper-waves"


def _text(index: int, duration_s: float) -> str:
    from sim.experiments import campaign
    from sim.scenario import BUILTINS
    return campaign.run_text(BUILTINS[SCENARIO], SCENARIO, 0, index, duration_s)


def neighbours(duration_s: float, repeats: int) -> None:
    from sim.experiments import campaign
    text = _text(0, duration_s)

    def one() -> tuple[float, int]:
        c0 = resource.getrusage(resource.RUSAGE_SELF).ru_nivcsw
        cpu = campaign.run_task((0, text, "SERVOING", "fix"))["cpu_time_s"]
        return cpu, resource.getrusage(resource.RUSAGE_SELF).ru_nivcsw - c0

    one()   # warm: imports, numba's loads
    root = str(Path(__file__).resolve().parents[1])
    spin = {"spinner": "while True: pass",
            "another run": ("from sim.experiments import campaign\nfrom sim.scenario import BUILTINS\n"
                            f"t = campaign.run_text(BUILTINS[{SCENARIO!r}], {SCENARIO!r}, 0, 3, 300.0)\n"
                            "while True: campaign.run_task((3, t, 'SERVOING', 'fix'))")}
    res: dict[str, list] = {"alone": [], "spinner": [], "another run": []}
    env = dict(os.environ, PYTHONPATH=root)
    for _ in range(repeats):
        for cond in res:
            proc = None
            if cond != "alone":
                proc = subprocess.Popen([sys.executable, "-c", spin[cond]], env=env)
                time.sleep(3.0 if cond == "another run" else 0.3)   # its imports done
            try:
                res[cond].append(one())
            finally:
                if proc is not None:
                    proc.kill()
                    proc.wait()
    alone = statistics.median(c for c, _ in res["alone"])
    print(f"campaign run 0 ({duration_s:g} s, fix), the loop's CPU s, median of {repeats}:")
    for cond, v in res.items():
        med = statistics.median(c for c, _ in v)
        print(f"  {cond:12s} {med:6.3f} s ({med / alone:5.3f}x alone)  runs {[round(c, 3) for c, _ in v]}"
              f"  involuntary switches {[n for _, n in v]}")


def kinds(runs: int, duration_s: float) -> None:
    import tomllib

    from sim.experiments.campaign import _fault_label
    from sim.experiments.run import run_scenario
    from sim.scenario import parse_scenario
    first: dict[str, int] = {}
    for i in range(runs):
        label = _fault_label(tomllib.loads(_text(i, duration_s)).get("faults") or []) or "none"
        first.setdefault(label, i)

    def profiled(i: int) -> tuple[float, dict]:
        text = _text(i, duration_s)
        run_scenario(parse_scenario(text, f"run{i}", f"run {i}"), keep_series=False, fidelity="fix")
        pr = cProfile.Profile(time.thread_time)
        pr.enable()
        run_scenario(parse_scenario(text, f"run{i}", f"run {i}"), keep_series=False, fidelity="fix")
        pr.disable()
        st = pstats.Stats(pr)
        return st.total_tt, {f"{Path(k[0]).name}:{k[2]}": (v[2], v[3]) for k, v in st.stats.items()}

    base_t, base = profiled(first.get("none", 0))
    print(f"profiled CPU s (cProfile, thread clock); base: run {first.get('none', 0)} (no fault) {base_t:.2f} s")
    for label, i in sorted(first.items()):
        if label == "none":
            continue
        t, p = profiled(i)
        inj = {k: v[1] for k, v in p.items() if k.startswith("faults.py:") and v[1] >= 0.005}
        grown = sorted(((v[0] - base.get(k, (0.0, 0.0))[0], k) for k in p for v in (p[k],)), reverse=True)[:5]
        print(f"\n{label} (run {i}): {t:.2f} s, +{t - base_t:.2f} s on the base")
        print("  the injector, cumulative ms: " + ", ".join(f"{k[10:]} {1e3 * v:.0f}"
                                                         for k, v in sorted(inj.items(), key=lambda kv: -kv[1])))
        print("  own time grown most, ms: " + ", ".join(f"{k} +{1e3 * d:.0f}" for d, k in grown))


def parse(repeats: int) -> None:
    import numpy as np

    from core.channel import parse_command
    # the flood's messages as sim.faults writes them (here, so that an older tree runs it too)
    msgs = {"nested 1000 deep (2 kB)": b"[" * 1000 + b"]" * 1000,
            "64 random bytes": bytes(np.random.default_rng(0).integers(0, 256, 64, dtype=np.uint8)),
            "unknown op": json.dumps({"op": "launch"}).encode(),
            "x_d inside the standoff": json.dumps({"op": "set", "key": "x_d", "value": 0.3}).encode(),
            "harmless set of kx": json.dumps({"op": "set", "key": "kx", "value": 0.4}).encode()}
    print("parse_command, us a call (best of repeats):")
    for k, m in msgs.items():
        best = min(timeit.repeat(lambda: parse_command(m), number=2000, repeat=repeats)) / 2000
        print(f"  {k:26s} {1e6 * best:7.2f}  -> {parse_command(m)[1] or 'decoded'}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("what", choices=("neighbours", "kinds", "parse"))
    ap.add_argument("--duration", type=float, default=None, help="simulated s a run (100 neighbours, 300 kinds)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--runs", type=int, default=20, help="kinds: the campaign runs to pick from")
    a = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f}")
    if a.what == "neighbours":
        neighbours(a.duration or 100.0, a.repeats)
    elif a.what == "kinds":
        kinds(a.runs, a.duration or 300.0)
    else:
        parse(a.repeats)


if __name__ == "__main__":
    main()
