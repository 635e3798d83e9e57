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

``--through-fixes``: the stretch goes on through the sonar's deliveries (session 14: a
delivery tick's rows carry a ``KIND_SONAR`` row, the compiled tick stops at ``BREAK_FIX``,
``Engine.stretch_fix`` takes the fix in Python on the kit's arrays and the tick ends
compiled, the kit kept) and through the health check (``Engine.stretch_health``, the tick
going on compiled, no ``end_stretch``); without it a delivery tick is an ``Engine.tick``
between two stretches and a health check a ``finish_tick`` (main's stretches before).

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
from core.engine.stretch import BREAK_FIX, BREAK_HEALTH, QUIET, quiet_tick_nb
from core.sample_rows import KIND_SONAR, rows_of_samples
from core.messages import SonarDetection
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


def python_flight(name: str, seed: int, n: int, through: bool = False):
    """The Python way: each tick's CPU s, thrust, rows (not ok: a tick with a sonar sample,
    unless ``through``: its detection marked by a KIND_SONAR row, kept in ``dets``)."""
    link, polled, eng, period = _engine(name, seed)
    cpu, taus, rows, ms, ts = np.zeros(n), np.zeros((n, 4)), np.zeros((n, 16, 8)), [], []
    ok = np.zeros(n, bool)
    buf = np.zeros((16, 8))
    dets: list = [None] * n
    for k in range(n):
        link.advance(period)
        samples = link.poll()
        det = [s for s in samples if type(s) is SonarDetection] if through else []
        got = rows_of_samples([s for s in samples if type(s) is not SonarDetection]
                              if det else samples, buf)
        m = len(samples)
        if got is not None and got[1] + len(det) <= 16:
            rows[k, :got[1]] = got[0][:got[1]]
            for i in range(len(det)):
                rows[k, got[1] + i, :2] = (KIND_SONAR, det[i].t)
            ok[k] = True
            dets[k] = det or None
        ms.append(m)
        polled.__dict__["pending"] = samples
        c0 = _cpu()
        eng.tick()
        cpu[k] = _cpu() - c0
        taus[k] = eng.tau
        ts.append(eng.t)
    return cpu, taus, rows, np.array(ms, np.int64), np.array(ts), ok, dets


#: stretch_flight's CPU s of each stretch_fix and stretch_health call (the last flight's
#: through the deliveries)
FIXES: list = []
CHECKS: list = []


def stretch_flight(name: str, seed: int, n: int, rows, ms, ts, ok, dets=None):
    """In stretches: the compiled loop's, the Python per stretch and finish_tick's CPU s, the
    ticks quiet and broken, each tick's thrust. ``dets`` (:func:`python_flight`'s with
    ``through``): the stretch goes on through the deliveries and health checks (at
    ``BREAK_FIX`` ``Engine.stretch_fix`` and, quiet, the tick ended compiled and the stretch
    gone on with its kit; at ``BREAK_HEALTH`` ``Engine.stretch_health`` and on compiled;
    their Python's CPU counted with the stretch's, ``c_py``); else (None) every tick that
    breaks is finished by ``finish_tick`` and the stretch ends there."""
    through = dets is not None
    link, polled, eng, period = _engine(name, seed)
    taus, recs = np.zeros((n, 4)), np.zeros((n, 9))
    c_loop = c_py = c_finish = c_tick = 0.0
    n_quiet = n_broken = 0
    FIXES.clear()
    CHECKS.clear()
    k = 0
    while k < n:
        c0 = _cpu()
        kit = eng.stretch_kit() if ok[k] else None
        c_py += _cpu() - c0
        if kit is None:
            link.advance(period)
            polled.__dict__["pending"] = link.poll()
            c0 = _cpu()
            eng.tick()
            c_tick += _cpu() - c0
            taus[k] = eng.tau
            k += 1
            continue
        while k < n and ok[k]:   # the stretch: on through its deliveries and checks
            j = k
            while j < n and ok[j]:
                j += 1
            c0 = _cpu()
            done, code = run_stretch(kit, rows[k:j], ms[k:j], ts[k:j], taus[k:j], recs[k:j])
            c_loop += _cpu() - c0
            for i in range(done):   # the simulator's side of the quiet ticks (not timed)
                link.advance(period)
                link.poll()
                link.send_tau(taus[k + i].copy())
            n_quiet += done
            k += done
            if not code:
                continue
            i = k
            link.advance(period)   # (the link's health and arm as the tick reads them)
            link.poll()
            c0 = _cpu()
            r, m, det = rows[i], ms[i], dets[i] if through else None
            went_on = False
            if through and code == BREAK_HEALTH:
                c1 = _cpu()
                healthy = eng.stretch_health(r, m, det)
                CHECKS.append(_cpu() - c1)
                if healthy:
                    code = quiet_tick_nb(kit, r, m, ts[i], taus[i], recs[i])
                    went_on = True
                else:
                    code = -1
            if through and code == BREAK_FIX:
                c1 = _cpu()
                went_on = eng.stretch_fix(det, r, m)
                FIXES.append(_cpu() - c1)
                code = quiet_tick_nb(kit, r, m, ts[i], taus[i], recs[i]) if went_on else -1
            if code > 0:
                eng.finish_tick(code, r, m, det)
                went_on = False
            dt = _cpu() - c0
            if went_on and code == QUIET:
                c_py += dt
                link.send_tau(taus[i].copy())
                n_quiet += 1
                k += 1
                continue
            c_finish += dt
            taus[i] = eng.tau
            n_broken += 1
            k += 1
            break
        else:
            c0 = _cpu()
            eng.end_stretch()
            c_py += _cpu() - c0
    return c_loop, c_py, c_finish, c_tick, n_quiet, n_broken, taus, recs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-calm")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--through-fixes", action="store_true",
                    help="the stretch goes on through the deliveries and health checks")
    a = ap.parse_args()
    n = int(round(a.duration * 50))
    python_flight(a.scenario, a.seed, 50)   # (the kernels loaded)
    best = None
    for _ in range(a.repeats):
        cpu, taus, rows, ms, ts, ok, dets = python_flight(a.scenario, a.seed, n,
                                                          a.through_fixes)
        c_loop, c_py, c_fin, c_tick, n_quiet, n_broken, taus2, _ = stretch_flight(
            a.scenario, a.seed, n, rows, ms, ts, ok, dets if a.through_fixes else None)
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
    if a.through_fixes:
        print(f"  stretch_fix {1e6 * float(np.median(FIXES)):.1f} us median "
              f"({len(FIXES)} calls, mean {1e6 * float(np.mean(FIXES)):.1f}), stretch_health "
              f"{1e6 * float(np.median(CHECKS)):.1f} us median ({len(CHECKS)} calls) "
              f"(the last flight's)")
    print(f"  the engine's side per simulated s: {whole * 50 / 1000:.3f} ms CPU "
          f"({'through the deliveries' if a.through_fixes else 'a delivery between stretches'})")


if __name__ == "__main__":
    main()
