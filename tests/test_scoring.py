"""Runs scored for what they are (issue 21 part 4): the along-wall speed against the setpoint
the engine steered to (0 while WALL END holds at a wall's end, not the ydot_d it stops), and
an identification run scored as one (time flown, excursions, depth held, the fit), not as a
wall-following trial."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from core.clock import run_lockstep
from core.engine import Engine
from core.jsonable import jsonable
from sim.experiments.run import CSV_COLUMNS, _moving_average, format_summary, run_scenario
from sim.params import DEFAULT_PARAMS
from sim.scenario import PAPER_CALM, build, load_scenario, parse_scenario

COL = {c: i for i, c in enumerate(c for c in CSV_COLUMNS if c != "mode")}

# an 8 m wall, 0.15 m/s along it from 3 m before its centre: WALL END ~1.4 m before the east
# end at about 40 s, then held there
SHORT_END = PAPER_CALM.replace("ydot_d = 0.025", "ydot_d = 0.15") \
    .replace("duration_s = 120.0", "duration_s = 75.0").replace("settle_s = 40.0", "settle_s = 20.0") \
    + '\n[world]\nkind = "wall"\nlength_m = 8.0\n\n[modes]\nwall_end = "hold"\n'


@pytest.fixture(scope="module")
def short_end():
    return run_scenario(parse_scenario(SHORT_END, "short-end", "test"), 1)


def test_wall_end_hold_is_scored_against_the_speed_in_force_not_the_ydot_d_it_stops(short_end):
    s, S, modes = short_end["summary"], short_end["series"], np.array(short_end["modes"])
    assert [c[1] for c in s["mode_changes"]] == ["SEARCHING", "SERVOING", "WALL END"], s["mode_changes"]
    t = S[:, 0]
    held = (modes == "WALL END") & (t >= s["mode_changes"][2][0] + 10.0)
    assert held.sum() > 500
    # held: the vehicle has stopped; against ydot_d the error would be ydot_d itself
    assert abs(S[held, COL["ydot_true"]].mean()) < 0.02
    assert np.all(S[held, COL["ydot_d"]] == 0.15)
    assert abs(S[held, COL["ydot_d_in_force"]].mean()) < 0.02
    nav = 50
    ta = t[nav - 1:]

    def rms_against(col: str) -> float:
        a = _moving_average(S[:, COL["ydot_true"]] - S[:, COL[col]], nav)[ta >= s["settle_s"]]
        return float(np.sqrt(np.mean(a ** 2)))
    # the run's figure is the error against the speed in force, below that against ydot_d
    # (since session 17's hold against a current, the speed in force moves at each fix,
    # k_x e plus the integral of e: 0.073 against 0.130 m/s here, the hold ringing; session
    # 18's station gain k_x / (4 tau_v) damps it: 0.053 against 0.126; before both, 0.4 x)
    assert s["eydot_rms_mps"] == pytest.approx(rms_against("ydot_d_in_force"), rel=1e-9)
    assert rms_against("ydot_d") > 0.07 and s["eydot_rms_mps"] < 0.5 * rms_against("ydot_d")
    # servoing before the end: the speed in force is ydot_d
    servo = (modes == "SERVOING") & (t >= s["settle_s"])
    assert servo.sum() > 500 and np.all(S[servo, COL["ydot_d_in_force"]] == 0.15)


def test_the_engine_reports_the_along_wall_speed_in_force_in_each_mode():
    """Engine.ydot_d_in_force: None disarmed, 0 searching (station keeping), ydot_d servoing."""
    sim, link, cfg = build(parse_scenario(SHORT_END, "short-end", "test"), 1)
    eng = Engine(link, cfg)
    run_lockstep(eng, link, 0.1)
    assert eng.mode == "DISARMED" and eng.ydot_d_in_force is None
    eng.command({"op": "arm"})
    run_lockstep(eng, link, 0.1)
    assert eng.mode == "SEARCHING" and eng.ydot_d_in_force == 0.0
    run_lockstep(eng, link, 2.0)
    assert eng.mode == "SERVOING" and eng.ydot_d_in_force == 0.15


def test_an_identification_run_is_scored_as_one_not_as_a_wall_trial(monkeypatch):
    """run ident (45 s of it: the lead and the surge steps): the figures are IDENT's, the wall
    errors null, and the text says it is an identification run. The fit is tools.identify's,
    handed in as ``sonarservo run`` does (imported at its first use)."""
    import sim.experiments.run as run_mod
    from sonarservo.cli import LazyModule
    monkeypatch.setattr(run_mod, "IDENT_FIT", LazyModule("tools.identify"))
    out = run_scenario(load_scenario("ident"), 1, duration=45.0, keep_series=False)
    s = json.loads(json.dumps(jsonable(out["summary"])))
    assert s["scored_as"] == "identification"
    assert s["ex_max_m"] is None and s["eydot_max_mps"] is None and s["segments"] == []
    idn = s["ident"]
    assert idn["flown_s"] == pytest.approx(45.0, abs=0.05) and idn["axes"] == ["surge"]
    assert idn["excursion_m"]["x"] > 0.5            # the surge steps moved it
    assert idn["excursion_m"]["y"] < 0.05 and idn["excursion_psi_deg"] < 1.0
    assert math.isfinite(idn["depth_held_max_m"])
    fit = idn["fit"]["surge"]["terms"]
    assert fit["Xu"]["true"] == DEFAULT_PARAMS["Xu"] and fit["Xu"]["rel_error"] < 0.02
    assert fit["Xud"]["true"] == DEFAULT_PARAMS["Xud"] and fit["Xud"]["rel_error"] < 0.05
    text = format_summary(out["summary"])
    assert "identification run" in text and "IDENT flown 45.0 s" in text and "fit surge" in text
    assert "distance x" not in text and "along-wall" not in text


def test_paper_calm_is_scored_as_wall_following():
    s = run_scenario(load_scenario("paper-calm"), 1, duration=10.0, keep_series=False)["summary"]
    assert s["scored_as"] == "wall following" and "ident" not in s
    assert "distance x" in format_summary(s)
