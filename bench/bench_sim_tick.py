"""The simulator's side of a lockstep stretch: CPU us per 50 Hz control period, the kit's
compiled calls against ``SimLink.advance`` + ``poll`` + ``send_tau``, paired in one process.

Run: ``PYTHONPATH=$PWD .venv/bin/python bench/bench_sim_tick.py [--scenario paper-calm]
[--fidelity fix] [--periods 2000] [--repeats 5] [--no-sonar] [--deliver] [--stretch 12]``.

Two simulators of the same run (``sim.scenario.build``, seed 3, armed) are stepped with the
same command (backing off the wall and swaying along it, a few newtons: no contact), in alternating blocks of
``--periods`` periods, each block's CPU time (``time.process_time``) divided by its periods:

* ``python``:  ``link.advance(0.02)``, ``link.poll()``, ``link.send_tau(tau)`` a period;
* ``kit``:     ``sim_tick_nb(kit, rows)`` + ``send_tau_nb(kit, tau)`` a period from a Python
  loop, the kit made (``link.stretch_kit``) and ended (``link.note_stretch``) a stretch, a
  stretch as long as ``link.stretch_bound`` allows (at most 12 periods: the engine's 4 Hz
  health check bounds a stretch there); a period the kit refuses (a sonar capture or
  delivery) the Python way, as a driver does, and counted in the kit's figure;
* ``compiled``: the kit's calls from one compiled loop a stretch (what a driver's njit loop
  pays), the rest as ``kit``.

``--no-sonar`` takes the sonar's captures out (every period then a quiet one: the kit's own
cost against the per-period path's). ``--deliver`` (fix fidelity, session 14): the kit
delivers the pings it captured (compiled) itself, the driver making each delivered one's
SonarDetection (``Simulator.stretch_detection``, in the kit's figure) as it hands it to the
engine; without it a delivery's period is the Python way (session 13's kit: its captures
are then compiled too, no longer rendered at the stretch's end). ``--stretch``: the longest
stretch, periods (12: the engine's health check at 4 Hz ends one; with the link counted
from the kit at the check, ``SimLink.count_now``, a stretch runs on). The medians (and spread) of the blocks are printed; the machine is shared, so the figures are
the pairs' ratios more than their values.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from numba import njit

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim.scenario import build, load_scenario  # noqa: E402
from sim.simulator import send_tau_nb, sim_tick_nb  # noqa: E402
try:                                 # (session 14's kit: its delivered detection)
    from sim.simulator import kit_detection_nb  # noqa: E402
except ImportError:                  # (a tree before it: --deliver not there)
    kit_detection_nb = None

PERIOD = 0.02
#: the longest stretch: the engine's health check every 0.25 s (12.5 periods)
STRETCH = 12
TAU = np.array([-2.0, 1.0, 1.0, 0.0])


@njit(cache=False)
def _stretch_nb(kit, rows, tau, n):  # pragma: no cover - compiled
    """Up to ``n`` periods of the kit from one compiled call; the periods done."""
    for j in range(n):
        m = sim_tick_nb(kit, rows)
        if m < 0:
            return j
        send_tau_nb(kit, tau)
    return n


@njit(cache=False)
def _stretch_deliver_nb(kit, rows, tau, n):  # pragma: no cover - compiled
    """As :func:`_stretch_nb`, returning after a period that delivered a ping (its command
    sent: the driver makes its detection): the periods done and whether the last delivered."""
    for j in range(n):
        m = sim_tick_nb(kit, rows)
        if m < 0:
            return j, False
        send_tau_nb(kit, tau)
        if kit_detection_nb(kit).shape[0]:
            return j + 1, True
    return n, False


def _python(link, periods: int) -> None:
    advance, poll, send = link.advance, link.poll, link.send_tau
    for _ in range(periods):
        advance(PERIOD)
        poll()
        send(TAU)


def _kit(link, periods: int, rows: np.ndarray, compiled: bool, deliver: bool = False,
         stretch: int = STRETCH) -> int:
    """``periods`` periods in stretches; returns those the kit ran."""
    done = ran = 0
    stretch_detection = link.sim.stretch_detection
    while done < periods:
        bound = min(stretch, periods - done, link.stretch_bound(PERIOD, deliver) if deliver
                    else link.stretch_bound(PERIOD))
        kit = (link.stretch_kit(PERIOD, bound, deliver=True) if deliver
               else link.stretch_kit(PERIOD)) if bound else None
        if kit is None:
            _python(link, 1)
            done += 1
            continue
        if compiled and not deliver:
            j = _stretch_nb(kit, rows, TAU, bound)
        elif compiled:                       # (the loop breaks at a delivery, as a driver's)
            j = 0
            while j < bound:
                i, delivered = _stretch_deliver_nb(kit, rows, TAU, bound - j)
                j += i
                if not delivered:
                    break
                stretch_detection(kit)
        else:
            j = 0
            while j < bound:
                if sim_tick_nb(kit, rows) < 0:
                    break
                if deliver:
                    stretch_detection(kit)
                send_tau_nb(kit, TAU)
                j += 1
        link.note_stretch(kit)
        done += j
        ran += j
        if j < bound:
            _python(link, 1)
            done += 1
    return ran


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-calm")
    ap.add_argument("--fidelity", default="fix", choices=("fix", "image"))
    ap.add_argument("--periods", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-sonar", action="store_true",
                    help="no sonar capture or delivery (the quiet periods alone: every period a kit's)")
    ap.add_argument("--deliver", action="store_true",
                    help="the kit delivers the fix-level pings (session 14)")
    ap.add_argument("--stretch", type=int, default=STRETCH, help="the longest stretch, periods")
    a = ap.parse_args()
    if a.deliver and kit_detection_nb is None:
        ap.error("--deliver: this tree's kit delivers no ping (before session 14)")
    links = {}
    for name in ("python", "kit", "compiled"):
        sim, link, _ = build(load_scenario(a.scenario), 3, fidelity=a.fidelity)
        sim.arm()
        if a.no_sonar:
            sim._next_capture_ms = float("inf")
            sim._pending.clear()
        links[name] = link
    rows = np.empty((64, 8))
    for name, link in links.items():          # warm: the kernels loaded, the first frames
        _python(link, 50) if name == "python" else _kit(link, 50, rows, name == "compiled",
                                                         a.deliver, a.stretch)
    us: dict[str, list[float]] = {k: [] for k in links}
    share = []
    for _ in range(a.repeats):
        for name, link in links.items():
            c0 = time.process_time()
            if name == "python":
                _python(link, a.periods)
            else:
                ran = _kit(link, a.periods, rows, name == "compiled", a.deliver, a.stretch)
                if name == "kit":
                    share.append(ran / a.periods)
            us[name].append((time.process_time() - c0) / a.periods * 1e6)
    sims = [link.sim for link in links.values()]
    same = all(s.state.tolist() == sims[0].state.tolist() for s in sims)
    print(f"{a.scenario} at {a.fidelity} fidelity{' without sonar' if a.no_sonar else ''}"
          f"{', the kit delivering' if a.deliver else ''}, stretches <= {a.stretch}, "
          f"{a.repeats} x {a.periods} periods each way, "
          f"the kit's share of periods {statistics.median(share):.3f}; the three runs' states "
          f"{'equal' if same else 'DIFFER'} at the end")
    base = statistics.median(us["python"])
    for name, v in us.items():
        med = statistics.median(v)
        print(f"  {name:9s} {med:6.2f} us CPU a period (blocks {min(v):.2f}-{max(v):.2f})"
              f"  {base / med:5.2f}x the python path")


if __name__ == "__main__":
    main()
