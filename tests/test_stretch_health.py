"""The link-health check in a stretch: judged cheaply, found the same as the per-tick path.

The engine checks the link's health at 4 Hz (``Watchdog._link_problem``). The simulated link
judges it from its own arrays (``SimLink.health_ok``: no ``LinkHealth`` objects while every
device is fresh and connected; ``health()`` asked only when one is not or an alert is out).
A compiled stretch breaks at the check (``BREAK_HEALTH``); the driver either finishes the
tick with ``Engine.finish_tick`` or, cheaper, runs the check alone (``Engine.stretch_health``)
and goes on compiled from the same rows with no object made.

Each flight here is flown three ways from the same seed at fix fidelity with a device going
stale or down in it: per tick (``Engine.tick``, its link behind a wrapper that hides
``health_ok``, so the check reads ``health()`` every time: the reference), in stretches with
``finish_tick`` at the check, and in stretches with ``stretch_health`` going on. Every tick's
thrust, the mode changes (tick, mode, reason), the alerts (time, level, text), the end state
(``snapshot``) and the link's health at the end must be the same.
"""
from __future__ import annotations

import dataclasses
from collections import Counter

import numpy as np
import pytest

from flights import fly_through_kits, untimed as _untimed
from core.engine import Engine
from core.engine.state import snapshot
from sim.faults import parse_faults
from sim.link import SimLink
from sim.scenario import build, load_scenario


class Hidden:
    """The simulated link behind a wrapper (``__getattr__``): the engine's health check then
    reads ``health()`` every time (a handed-on ``health_ok`` is not taken)."""

    def __init__(self, link) -> None:
        self.__dict__["_link"] = link

    def __getattr__(self, name):
        return getattr(self._link, name)


def fly(faults: list, seconds: float, how: str, scenario: str = "paper-calm",
        stale_s: dict | None = None):
    """Fly ``scenario`` with ``faults`` for ``seconds``, ``how`` = "tick" (the reference),
    "finish" or "resume" (stretches, the health check finished by ``finish_tick`` or by
    ``stretch_health`` going on: :func:`flights.fly_through_kits`' ``events``; ``stale_s``:
    the link's stale timeouts changed). Returns the flight's figures and counts."""
    sc = dataclasses.replace(load_scenario(scenario), faults=parse_faults(faults, seconds))
    _, link, cfg = build(sc, 3, "fix")
    link.stale_s.update(stale_s or {})
    eng = Engine(Hidden(link) if how == "tick" else link, cfg)
    assert eng.command({"op": "arm"})["ok"]
    modes: list = []

    def seen(k: int) -> None:
        now = (eng.mode, eng.mode_reason)
        if not modes or modes[-1][1:] != now:
            modes.append((k, *now))

    out = fly_through_kits(eng, link, int(round(seconds / cfg.period_s)),
                           "finish" if how == "tick" else how, most=0 if how == "tick" else None,
                           on_python=seen)
    state = {p: _untimed(v) for p, v in snapshot(eng).parts.items()}
    return {"taus": out["taus"], "modes": modes, "alerts": list(eng.alerts), "state": state,
            "health": link.health(), "counts": out["counts"], "checks": out["checks"]}


def assert_same_three_ways(faults: list, seconds: float, scenario: str = "paper-calm",
                           stale_s: dict | None = None):
    ref = fly(faults, seconds, "tick", scenario, stale_s)
    out = {}
    for how in ("finish", "resume"):
        got = out[how] = fly(faults, seconds, how, scenario, stale_s)
        for k, (a, b) in enumerate(zip(ref["taus"], got["taus"])):
            assert np.array_equal(a, b), f"{how}: tick {k} thrust {b} != {a}"
        assert got["modes"] == ref["modes"], how
        assert got["alerts"] == ref["alerts"], how
        for part in ref["state"]:
            assert got["state"][part] == ref["state"][part], f"{how}: state part {part} differs"
        assert got["health"] == ref["health"], how
        # (flown in stretches through their health checks, not per tick as the reference: a
        # stretch switched off, SONARSERVO_STRETCH=0, would make the comparisons above vacuous)
        assert got["counts"]["quiet"] > 0 and got["counts"]["health"] > 0, (how, got["counts"])
    return ref, out


def _texts(alerts) -> list[str]:
    return [a["text"] for a in alerts]


def test_sonar_going_stale_mid_stretch_alerts_at_the_same_tick():
    # a sonar blackout is quiet for the stretch: the sonar goes stale (its last frame at
    # 2.5 s, stale after 1.9 s) at the health check at 4.44 s inside a stretch, its alert
    # raised there (once); fresh again after it
    ref, out = assert_same_three_ways([{"kind": "sonar_blackout", "start_s": 3.0,
                                        "duration_s": 4.0}], 8.0, stale_s={"sonar": 1.9})
    stale = [a for a in ref["alerts"] if a["text"].startswith("sonar stale")]
    assert len(stale) == 1 and 4.4 < stale[0]["t"] <= 4.7, ref["alerts"]
    assert stale[0]["t"] in out["resume"]["checks"]   # raised by the check inside a stretch
    assert out["resume"]["counts"]["resumed"] > 10   # health checks gone on compiled
    assert out["finish"]["counts"]["health"] > 10


def test_dvl_unplugged_goes_stale_and_down_with_the_same_alerts_and_modes():
    ref, out = assert_same_three_ways([{"kind": "unplugged", "device": "dvl", "start_s": 3.0,
                                        "duration_s": 3.0}], 8.0)
    texts = _texts(ref["alerts"])
    assert any(s.startswith("dvl stale") for s in texts), texts
    assert any("link down: dvl (unplugged)" in r for _, _, r in ref["modes"]), ref["modes"]
    assert out["resume"]["counts"]["resumed"] > 5


def test_gyro_unplugged_goes_down_with_the_same_alerts_and_modes():
    ref, out = assert_same_three_ways([{"kind": "unplugged", "device": "gyro", "start_s": 3.0,
                                        "duration_s": 2.0}], 6.5)
    texts = _texts(ref["alerts"])
    assert any(s.startswith("gyro stale") for s in texts), texts
    assert any("link down: gyro (unplugged)" in r for _, _, r in ref["modes"]), ref["modes"]


def _twin_links(faults, seconds=6.0):
    sc = dataclasses.replace(load_scenario("paper-calm"), faults=parse_faults(faults, seconds))
    return build(sc, 3, "fix")[1], build(sc, 3, "fix")[1]


@pytest.mark.parametrize("faults", [[], [{"kind": "unplugged", "device": "gyro",
                                          "start_s": 2.0, "duration_s": 1.5}]])
def test_health_ok_says_what_health_says_and_leaves_the_same_figures(faults):
    a, b = _twin_links(faults)
    said = Counter()
    for k in range(300):
        for link in (a, b):
            link.advance(0.02)
            link.send_tau(np.zeros(4))
        if k % 12 == 11:
            ok = a.health_ok()
            ha, hb = a.health(), b.health()
            assert ha == hb, f"tick {k}"
            assert ok == all(not h.stale and h.connected for h in hb.values()), f"tick {k}"
            said[ok] += 1
    assert said[True] > 5
    assert bool(faults) == (said[False] > 0)


def test_health_ok_defers_to_an_overridden_health():
    link, _ = _twin_links([])

    class Mine(SimLink):
        def health(self):
            return {}

    mine = Mine(link.sim)
    assert mine.health_ok() is None
    link.health = lambda: {}
    assert link.health_ok() is None


def test_a_closed_link_is_not_ok():
    link, _ = _twin_links([])
    link.advance(0.02)
    link.close()
    assert link.health_ok() is False
    assert not all(h.connected for h in link.health().values())
