"""The 4 Hz link-health check judged in the compiled stretch loop, the same as in Python.

A stretch's tick breaks at its health check (``BREAK_HEALTH``). Where the engine takes the
link's word (``Watchdog._quick_health``: no link device alerted stale nor down, the link's own
``health_ok``) the driver hands the loop the link's arrays (``SimLink.health_kit``) and the
loop judges the check itself (``sim.link.health_ok_nb``: the kit's log counted, the window cut,
the ages against ``stale_s``); every device fresh, the tick goes on compiled from the calm
(``core.engine.stretch.health_quiet_nb``), else the loop stops for the Python check, which finds
the same figures. Each flight here is flown three ways from one seed at fix fidelity, with a
device going stale or down and a current surge in it: per tick (the reference), in stretches
with the check in Python (the health kit withheld) and in stretches with the check compiled.
Every alert, the mode, the thrust, the end state, the link's ``health()`` at the end and its
rows of times must be the same, and the compiled flight must ask the Python check far less.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from flights import untimed as _untimed
from core.engine import Engine
from core.engine.state import snapshot
from sim import stretch as stretch_mod
from sim.faults import parse_faults
from sim.link import HK_CHECKS, NO_HEALTH, SimLink, health_ok_nb
from sim.scenario import build, load_scenario

SURGE = {"kind": "current_surge", "start_s": 1.0, "duration_s": 8.0, "speed_mps": 0.2,
         "direction_deg": 90.0}


def fly(how: str, faults: list, seconds: float, stale_s: dict, monkeypatch) -> dict:
    """paper-calm at fix fidelity through :func:`sim.stretch.run_lockstep`: ``how`` "tick"
    (the per-tick path), "python" (stretches, the health kit withheld: every check in
    Python) or "compiled"; the figures compared and the Python checks counted."""
    sc = dataclasses.replace(load_scenario("paper-calm"), faults=parse_faults(faults, seconds))
    _, link, cfg = build(sc, 3, "fix")
    link.stale_s.update(stale_s)
    eng = Engine(link, cfg)
    assert eng.command({"op": "arm"})["ok"]
    calls = {"health": 0}
    real = Engine.stretch_health

    def counted(self, *a, **k):
        calls["health"] += 1
        return real(self, *a, **k)

    with monkeypatch.context() as mp:
        mp.setattr(Engine, "stretch_health", counted)
        if how == "python":
            mp.setattr(SimLink, "health_kit", lambda self: NO_HEALTH)
        st = stretch_mod.StretchStats()
        stretch_mod.run_lockstep(eng, link, seconds, stretch=how != "tick", stats=st)
    held = link._held
    rows = link._rows.copy()
    times = [link._times_buf[d, rows[d, 0]:rows[d, 1]].tolist() for d in range(rows.shape[0])]
    return {"alerts": list(eng.alerts), "mode": (eng.mode, eng.mode_reason),
            "tau": eng.tau.tolist(), "health_t": eng._health_t,
            "state": {k: _untimed(v) for k, v in snapshot(eng).parts.items()},
            "health": link.health(), "held": held, "times": times, "newest": link._newest.tolist(),
            "calls": calls["health"], "stats": st}


CASES = {
    "surge alone": ([], 10.0, {}),
    "sonar blackout": ([{"kind": "sonar_blackout", "start_s": 3.0, "duration_s": 4.0}],
                       10.0, {"sonar": 1.9}),
    "dvl unplugged": ([{"kind": "unplugged", "device": "dvl", "start_s": 4.0,
                        "duration_s": 3.0}], 10.0, {}),
    "gyro unplugged": ([{"kind": "unplugged", "device": "gyro", "start_s": 4.0,
                         "duration_s": 2.0}], 9.0, {}),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_compiled_health_check_flies_as_the_python_one_and_per_tick(case, monkeypatch):
    faults, seconds, stale_s = CASES[case]
    faults = faults + [SURGE]
    ref = fly("tick", faults, seconds, stale_s, monkeypatch)
    py = fly("python", faults, seconds, stale_s, monkeypatch)
    nb = fly("compiled", faults, seconds, stale_s, monkeypatch)
    assert bool(ref["alerts"]) == (case != "surge alone"), case   # (the fault is seen)
    for got in (py, nb):
        assert got["alerts"] == ref["alerts"]
        assert got["mode"] == ref["mode"] and got["tau"] == ref["tau"]
        assert got["health_t"] == ref["health_t"]
        assert got["state"].keys() == ref["state"].keys()
        for part in ref["state"]:
            assert repr(got["state"][part]) == repr(ref["state"][part]), part
        assert got["health"] == ref["health"]
    # the link's rows of times as the Python check leaves them (the per-tick path's hold
    # the same window's times but count them at other moments)
    assert (nb["held"], nb["times"], nb["newest"]) == (py["held"], py["times"], py["newest"])
    # the same checks inside stretches both ways, nearly all of them compiled
    assert nb["stats"].breaks.get("engine 6") == py["stats"].breaks.get("engine 6") > 10
    # (a stale or down device's checks are Python's while its alert is out)
    assert nb["calls"] <= (0 if case == "surge alone" else py["calls"] // 2), (nb["calls"],
                                                                               py["calls"])


def test_health_ok_nb_says_what_health_ok_says_and_leaves_the_same_figures():
    """Twin links of one seed stepped through the simulator's kit: at each 4 Hz check one
    asks the compiled check, the other ``count_now`` and ``health_ok`` (a sonar blackout:
    both answers); the answers and every figure the same after each."""
    faults = [{"kind": "sonar_blackout", "start_s": 1.0, "duration_s": 4.0}]
    sc = dataclasses.replace(load_scenario("paper-calm"), faults=parse_faults(faults, 6.0))
    links = []
    for _ in range(2):
        _, link, cfg = build(sc, 3, "fix")
        link.stale_s["sonar"] = 0.9
        link.sim.arm()
        links.append(link)
    a, b = links
    said = {True: 0, False: 0}
    period = cfg.period_s
    rows = np.empty((stretch_mod.ROWS_PER_TICK, 8))
    for _ in range(24):
        kits = [link.stretch_kit(period, 12, deliver=True) for link in links]
        if kits[0] is None:
            for link in links:
                link.advance(period)
                link.poll()
                link.send_tau(np.zeros(4))
            continue
        broke = False
        for _ in range(12):
            ms = [stretch_mod.sim_tick_nb(k, rows) for k in kits]
            if ms[0] < 0:   # (a period the kit refuses: Python's, after the check)
                broke = True
                break
            for k in kits:   # (a command a period: the thrusters' times fresh)
                stretch_mod.send_tau_nb(k, np.zeros(4))
        hk = a.health_kit()
        assert hk is not NO_HEALTH
        got = health_ok_nb(hk, kits[0])
        b.count_now(kits[1])
        want = b.health_ok()
        assert got == want
        said[got] += 1
        for x, y in ((a._rate_age, b._rate_age), (a._rows, b._rows), (a._newest, b._newest)):
            assert np.array_equal(x, y)
        assert a._held == b._held
        for link, kit in zip(links, kits):
            link.note_stretch(kit)
        assert a.health() == b.health()   # (the simulator's clock the kit's: note_stretch)
        if broke:
            for link in links:
                link.advance(period)
                link.poll()
                link.send_tau(np.zeros(4))
    assert said[True] and said[False], said
    assert int(a._hk_it[HK_CHECKS]) == said[True]


def test_no_health_kit_where_health_ok_would_not_answer_alone():
    _, link, _ = build(load_scenario("paper-calm"), 3, "fix")
    assert link.health_kit() is not NO_HEALTH
    link.send_tau(np.zeros(4))          # a command's time waiting to be counted
    assert link.health_kit() is NO_HEALTH
    link.health()                       # (counted; the samples it collected polled)
    link.poll()
    assert link.health_kit() is not NO_HEALTH
    link.health = lambda: {}            # an instance's own health()
    assert link.health_kit() is NO_HEALTH
