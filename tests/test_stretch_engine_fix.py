"""A sonar detection delivered inside a stretch: the engine's side (``BREAK_FIX``).

The per-tick path processes a delivered detection after the tick's law and send
(``Engine._process_frame``). In a stretch the engine's compiled tick marks it (a row of kind
``KIND_SONAR`` or ``fix_due_nb``), flies the law and stops at ``BREAK_FIX``;
``Engine.stretch_fix`` processes the detection in Python on the kit's own arrays and, when the
outcome is quiet (the fix applied, no alert, no mode change, the calm's key unchanged), the
tick ends compiled and the kit is kept; else the tick is finished in Python as
``Engine.tick`` finishes it.

Each flight here is flown from the same seed at fix fidelity twice: per tick (``Engine.tick``:
the reference) and through the engine's kit from a Python loop over the per-tick link (its
``advance`` and ``poll``: the samples and the detections the per-tick path gets; the kit's
quiet ticks, ``stretch_health`` at the health check, ``stretch_fix`` at a delivery). Every
tick's thrust, the mode changes (tick, mode, reason), the alerts, ``snapshot()`` at the end
and the estimator's arrays must be the same.
"""
from __future__ import annotations

import dataclasses
import time
from collections import Counter

import numpy as np

from core.engine import Engine
from core.engine.state import snapshot
from core.engine.stretch import fix_due_nb, quiet_tick_nb
from core.sample_rows import KIND_SONAR, rows_of_samples
from core.fusion import _HEAD, _N
from core.messages import SonarDetection
from sim.faults import parse_faults
from sim.scenario import build, load_scenario
from flights import go_on_or_finish, untimed as _untimed


def _python_tick(eng: Engine, t: float, samples, c0: float) -> None:
    """``Engine.tick`` on samples already polled (the stretch, if any, ended first)."""
    if eng._kit is not None:
        eng.end_stretch()
        eng._kit = None
    eng._tick_clock(t)
    eng._tick_from(t, samples, c0)


def _kit_tick(eng: Engine, link, rows: np.ndarray, counts: Counter, mark: str) -> np.ndarray:
    """One tick through the engine's kit from the link's poll; returns the thrust sent."""
    c0 = time.perf_counter()
    t = float(link.now())
    samples = link.poll()
    dets = [s for s in samples if type(s) is SonarDetection]
    made = rows_of_samples([s for s in samples if type(s) is not SonarDetection], rows)
    kit = eng.stretch_kit() if made is not None else None
    if kit is None:
        _python_tick(eng, t, samples, c0)
        counts["python"] += 1
        return eng.tau
    if kit is not counts.get("last kit"):
        counts["last kit"] = kit
        counts["kits"] += 1
    m = made[1]
    if dets and mark == "row":   # the delivery marked by a row of the tick's rows
        for j in range(len(dets)):
            rows[m + j, :2] = (KIND_SONAR, dets[j].t)
        m += len(dets)
    elif dets:
        fix_due_nb(kit, len(dets))
    tau, rec = np.zeros(4), np.zeros(9)
    code = quiet_tick_nb(kit, rows, m, t, tau, rec)
    if code and not go_on_or_finish(eng, kit, code, rows, m, t, tau, rec, dets or None, counts):
        return eng.tau
    link.send_tau(tau)
    counts["quiet"] += 1
    return tau.copy()


def fly(scenario: str, seconds: float, how: str, faults: list = (), mark: str = "row",
        disarm_at: float | None = None) -> dict:
    """Fly ``scenario`` (seed 3, fix fidelity, armed) with ``faults`` for ``seconds``, ``how``
    "tick" (the reference) or "kit"; the link disarmed (its autopilot) at ``disarm_at`` s."""
    sc = dataclasses.replace(load_scenario(scenario), faults=parse_faults(list(faults), seconds))
    _, link, cfg = build(sc, 3, "fix")
    eng = Engine(link, cfg)
    assert eng.command({"op": "arm"})["ok"]
    period = cfg.period_s
    n = int(round(seconds / period))
    taus = np.full((n, 4), np.nan)
    modes: list = []
    counts: Counter = Counter()
    rows = np.zeros((64, 8))
    for k in range(n):
        if disarm_at is not None and abs(k * period - disarm_at) < period / 2:
            link.disarm()
        link.advance(period)
        if how == "tick":
            eng.tick()
            taus[k] = eng.tau
        else:
            taus[k] = _kit_tick(eng, link, rows, counts, mark)
        now = (eng.mode, eng.mode_reason)
        if not modes or modes[-1][1:] != now:
            modes.append((k, *now))
    eng.end_stretch()
    fu = eng.fusion
    h, m = int(fu._st[_HEAD]), int(fu._st[_N])
    return {"taus": taus, "modes": modes, "alerts": list(eng.alerts),
            "state": {p: _untimed(v) for p, v in snapshot(eng).parts.items()},
            "st": fu._st.copy(), "ring": fu._ring[h:h + m].copy(), "counts": counts,
            "kits": counts["kits"],
            "fixes": (eng.fixes_accepted, eng.fixes_rejected)}


def assert_same(ref: dict, got: dict) -> None:
    for k, (a, b) in enumerate(zip(ref["taus"], got["taus"])):
        assert np.array_equal(a, b), f"tick {k}: thrust {b} != {a}"
    assert got["modes"] == ref["modes"]
    assert got["alerts"] == ref["alerts"]
    for part in ref["state"]:
        assert got["state"][part] == ref["state"][part], f"state part {part} differs"
    assert np.array_equal(got["st"], ref["st"], equal_nan=True)
    assert np.array_equal(got["ring"], ref["ring"], equal_nan=True)
    assert got["fixes"] == ref["fixes"]
    # (flown through the kit: a stretch switched off, SONARSERVO_STRETCH=0, would give no kit
    # and make the comparisons above vacuous)
    assert got["kits"] >= 1 and got["counts"]["quiet"] > 0, got["counts"]


def test_calm_fixes_go_on_compiled_with_the_kit_kept_and_the_per_tick_results():
    ref = fly("paper-calm", 12.0, "tick")
    got = fly("paper-calm", 12.0, "kit")
    assert_same(ref, got)
    c = got["counts"]
    # 2 Hz fixes: nearly all of them taken quiet, the stretch going on through them
    assert c["fix quiet"] >= 15, c
    assert got["kits"] < c["fix quiet"] / 3, (got["kits"], c)


def test_waves_with_clutter_rejected_fixes_finish_in_python_as_the_per_tick_tick():
    faults = [{"kind": "clutter_storm", "start_s": 4.0, "duration_s": 3.0, "blobs": 120}]
    ref = fly("paper-waves", 12.0, "tick", faults)
    got = fly("paper-waves", 12.0, "kit", faults, mark="flag")
    assert_same(ref, got)
    assert ref["fixes"][1] > 0, ref["fixes"]   # the storm's fixes rejected ...
    c = got["counts"]
    assert c["fix in python"] >= ref["fixes"][1], c   # ... each finished in Python
    assert c["fix quiet"] >= 10, c


def test_sonar_blackout_and_its_recovery_give_the_per_tick_modes_and_alerts():
    faults = [{"kind": "sonar_blackout", "start_s": 3.0, "duration_s": 5.0}]
    ref = fly("paper-waves", 12.0, "tick", faults)
    got = fly("paper-waves", 12.0, "kit", faults)
    assert_same(ref, got)
    assert len(ref["modes"]) > 2, ref["modes"]   # the wall lost and found again


def test_link_disarmed_between_deliveries_gives_zero_thrust_at_once():
    ref = fly("paper-calm", 8.0, "tick", disarm_at=5.2)
    got = fly("paper-calm", 8.0, "kit", disarm_at=5.2)
    assert_same(ref, got)
    k = int(round(5.2 / 0.02))   # (50 Hz: the first tick after the disarm)
    assert np.all(got["taus"][k:] == 0.0), got["taus"][k:k + 3]
    assert got["modes"][-1][1] == "DISARMED", got["modes"]
