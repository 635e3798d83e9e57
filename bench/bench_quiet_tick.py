"""CPU time of the engine's quiet tick compiled (core.engine.stretch) against ``Engine.tick``.

Flies a scenario at fix fidelity twice from the same seed:

1. the Python way, ``Engine.tick`` every tick (each call timed on the thread's CPU clock), the
   samples of every tick kept as the sensors' rows;
2. in stretches, as a compiled driver loop runs them: from a tick on which the engine gives a
   kit (``Engine.stretch_kit``), up to the calm's deadline, the ticks without a sonar sample
   run in ONE compiled loop over the kept rows (:func:`run_stretch`: ``quiet_tick_nb`` a tick),
   then ``Engine.end_stretch`` (the Python objects), and a tick that breaks finished by
   ``Engine.finish_tick``; the simulator is stepped with each tick's thrust outside the
   timings. Every tick's thrust must equal the first flight's (checked).

Prints the CPU us per quiet tick compiled (the loop over the stretch's ticks), the Python
per stretch (its kit and its end) spread over its quiet ticks, ``finish_tick`` per broken
tick, and ``Engine.tick`` on the same ticks; and the engine's side over all ticks (quiet,
broken and the Python ticks between stretches) against ``Engine.tick`` over all; the best
of ``--repeats``.

    PYTHONPATH=. .venv/bin/python bench/bench_quiet_tick.py --duration 60 --repeats 3
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from numba import njit

sys.path.insert(1, str(Path(__file__).resolve().parents[1] / "tests"))   # (tests/flights.py)
from flights import Polled  # noqa: E402  (the tests' link wrapper: one home)
from core.engine import Engine
from core.engine.stretch import QUIET, quiet_tick_nb
from core.sample_rows import rows_of_samples
from sim.scenario import build, load_scenario

_cpu = time.thread_time


#: not cached: numba's cache of a function is keyed on its own file only, so a cached loop
#: would keep running the quiet_tick_nb of the day it was compiled after core/engine/stretch.py
#: changed (a compiled driver loop calling another file's kernels has the same trap)
@njit(cache=False)
def run_stretch(ek, rows, ms, ts, taus, recs) -> tuple:
    """Quiet ticks ``i = 0 ...`` from ``rows[i, :ms[i]]`` at ``ts[i]`` until one breaks:
    returns (the ticks done quiet, the breaking tick's code or 0)."""
    for i in range(len(ts)):
        code = quiet_tick_nb(ek, rows[i], ms[i], ts[i], taus[i], recs[i])
        if code != QUIET:
            return i, code
    return len(ts), 0


def _engine(name: str, seed: int):
    _, link, cfg = build(load_scenario(name), seed, "fix")
    polled = Polled(link)
    eng = Engine(polled, cfg)
    eng.command({"op": "arm"})
    return link, polled, eng, cfg.period_s


def python_flight(name: str, seed: int, n: int):
    """The Python way: each tick's CPU s, thrust, rows (None: a tick with a sonar sample)."""
    link, polled, eng, period = _engine(name, seed)
    cpu, taus, rows, ms, ts = np.zeros(n), np.zeros((n, 4)), np.zeros((n, 16, 8)), [], []
    ok = np.zeros(n, bool)
    buf = np.zeros((16, 8))
    for k in range(n):
        link.advance(period)
        samples = link.poll()
        got = rows_of_samples(samples, buf)
        if got is not None and got[1] <= 16:
            rows[k, :got[1]] = got[0][:got[1]]
            ok[k] = True
        ms.append(len(samples))
        polled.__dict__["pending"] = samples
        c0 = _cpu()
        eng.tick()
        cpu[k] = _cpu() - c0
        taus[k] = eng.tau
        ts.append(eng.t)
    return cpu, taus, rows, np.array(ms, np.int64), np.array(ts), ok


def stretch_flight(name: str, seed: int, n: int, rows, ms, ts, ok):
    """In stretches: the compiled loop's, the Python per stretch and finish_tick's CPU s, the
    ticks quiet and broken, each tick's thrust."""
    link, polled, eng, period = _engine(name, seed)
    taus, recs = np.zeros((n, 4)), np.zeros((n, 9))
    c_loop = c_py = c_finish = c_tick = 0.0
    n_quiet = n_broken = 0
    k = 0
    while k < n:
        c0 = _cpu()
        kit = eng.stretch_kit() if ok[k] else None
        c_py += _cpu() - c0
        bound = n
        j = 0
        while j < bound and k + j < n and ok[k + j]:
            j += 1
        if kit is None or j == 0:
            link.advance(period)
            polled.__dict__["pending"] = link.poll()
            c0 = _cpu()
            eng.tick()
            c_tick += _cpu() - c0
            taus[k] = eng.tau
            k += 1
            continue
        c0 = _cpu()
        done, code = run_stretch(kit, rows[k:k + j], ms[k:k + j], ts[k:k + j], taus[k:k + j],
                                 recs[k:k + j])
        c_loop += _cpu() - c0
        for i in range(done):   # the simulator's side of the quiet ticks (not timed)
            link.advance(period)
            link.poll()
            link.send_tau(taus[k + i].copy())
        n_quiet += done
        if code:
            link.advance(period)
            link.poll()
            c0 = _cpu()
            eng.finish_tick(code, rows[k + done], ms[k + done])
            c_finish += _cpu() - c0
            taus[k + done] = eng.tau
            n_broken += 1
            k += done + 1
        else:
            c0 = _cpu()
            eng.end_stretch()
            c_py += _cpu() - c0
            k += done
    return c_loop, c_py, c_finish, c_tick, n_quiet, n_broken, taus, recs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-calm")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    n = int(round(a.duration * 50))
    python_flight(a.scenario, a.seed, 50)   # (the kernels loaded)
    best = None
    for _ in range(a.repeats):
        cpu, taus, rows, ms, ts, ok = python_flight(a.scenario, a.seed, n)
        c_loop, c_py, c_fin, c_tick, n_quiet, n_broken, taus2, _ = stretch_flight(
            a.scenario, a.seed, n, rows, ms, ts, ok)
        if not np.array_equal(taus, taus2):
            raise SystemExit("the stretch's thrust differs from Engine.tick's")
        figs = (c_loop / n_quiet * 1e6, c_py / n_quiet * 1e6,
                c_fin / max(1, n_broken) * 1e6, float(np.mean(cpu[ok])) * 1e6,
                float(np.mean(cpu)) * 1e6, n_quiet, n_broken,
                (c_loop + c_py + c_fin + c_tick) / n * 1e6)
        if best is None or figs[0] + figs[1] < best[0] + best[1]:
            best = figs
    q, py, fin, tick_ok, tick_all, n_quiet, n_broken, whole = best
    print(f"{a.scenario} seed {a.seed}, {n} ticks at fix fidelity; best of {a.repeats}")
    print(f"  quiet ticks {n_quiet} ({100.0 * n_quiet / n:.1f} %), broken {n_broken}")
    print(f"  quiet tick compiled (in the loop)    {q:7.2f} us CPU")
    print(f"  + Python per stretch (kit, end)      {py:7.2f} us a quiet tick")
    print(f"  finish_tick (a broken tick)          {fin:7.2f} us")
    print(f"  Engine.tick on the ticks with rows   {tick_ok:7.2f} us   (all ticks {tick_all:.2f})")
    print(f"  ratio Engine.tick / quiet (with its Python) {tick_ok / (q + py):.1f}x")
    print(f"  the engine's side a tick, all ticks (quiet, broken, Python): {whole:.2f} us "
          f"against {tick_all:.2f} us ({tick_all / whole:.1f}x)")


if __name__ == "__main__":
    main()
