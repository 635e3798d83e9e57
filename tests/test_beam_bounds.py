"""A scanning sonar's beam outside a head's bounds, refused at the engine's intake and named
(safety review of session 18, finding 4).

``Scanning._on_beam`` took any beam: a NaN time, an infinite angle or ranges of the wrong
length raised out of ``Engine.tick`` (a math domain error, a broadcast error, an IndexError:
the loop made safe, the replay stopped with a traceback), and beams at an angle of 1e12 rad
made a false wall (TOO NEAR at an estimate of 0.28 m, the truth 2.75 m). Now each beam is held
to :func:`core.limits.check_sonar_beam` before any use (its time finite, in order and not in
the future, its angle within a turn, its ranges and samples of one length, finite, increasing,
within reach): refused whole, counted, named; the beams after it are taken. bluerov2-wall
(a Ping360, image fidelity: the scanning head has no fix fidelity), a 0.1 m/s current into
the wall, tick by tick (a scanning sonar's ticks never run as a compiled stretch).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from core.engine import Engine
from core.limits import OutOfBounds, check_sonar_beam
from core.messages import SonarBeam
from core.modes import SERVOING, TOO_NEAR
from flights import Polled
from sim.experiments.executor import run_tasks
from sim.scenario import BUILTINS, build, parse_scenario
from sim.truth import followed_wall, true_wall_state_and_sonar

IN_CURRENT = parse_scenario(BUILTINS["bluerov2-wall"] + "\n[current]\nspeed_mps = 0.1\n"
                            "direction_deg = 0.0\n", "bluerov2-current", "test")

#: each kind of bad beam, made from a good one
BAD = {
    "nan_t": lambda b, t: dataclasses.replace(b, t=math.nan),
    "future_t": lambda b, t: dataclasses.replace(b, t=t + 100.0),
    "back_t": lambda b, t: dataclasses.replace(b, t=b.t - 1000.0),
    "inf_angle": lambda b, t: dataclasses.replace(b, angle=math.inf),
    "huge_angle": lambda b, t: dataclasses.replace(b, angle=1e12),
    "short_ranges": lambda b, t: dataclasses.replace(b, ranges=b.ranges[:10]),
    "nan_ranges": lambda b, t: dataclasses.replace(b, ranges=b.ranges * math.nan),
    "neg_ranges": lambda b, t: dataclasses.replace(b, ranges=-b.ranges),
    "empty": lambda b, t: dataclasses.replace(b, ranges=b.ranges[:0], intensities=b.intensities[:0]),
}


def _fly(task: tuple) -> dict:
    """``(kind, t0, n)``: bluerov2-wall in 0.1 m/s, armed at 0 s, beams ``n`` from ``t0`` made
    ``BAD[kind]`` (None: none), 80 s."""
    kind, t0, n = task
    sim, link, cfg = build(IN_CURRENT, 1, "image")
    polled = Polled(link)
    eng = Engine(polled, cfg)
    assert eng.command({"op": "arm"})["ok"]
    done, closest, modes, est_min = 0, math.inf, set(), math.inf
    for _ in range(int(round(80.0 / cfg.period_s))):
        link.advance(cfg.period_s)
        samples = list(link.poll())
        if kind is not None and eng.t >= t0:
            for i, s in enumerate(samples):
                if type(s) is SonarBeam and done < n:
                    samples[i] = BAD[kind](s, eng.t)
                    done += 1
        polled.__dict__["pending"] = samples
        eng.tick()   # (before the mend: raised on the first bad beam)
        modes.add(str(eng.mode))
        if eng.t > t0 and math.isfinite(eng.estimate.x):
            est_min = min(est_min, eng.estimate.x)
        *_, p = true_wall_state_and_sonar(sim.eta, sim.nu, followed_wall(sim.world, sim.eta))
        closest = min(closest, sim.world.clearance(np.asarray(p)))
    return {"mode": str(eng.mode), "modes": modes, "closest_m": closest, "contacts": len(sim.contacts),
            "refused": eng.beams_refused, "received": eng.sonar_beams, "done": done,
            "alerts": [a["text"] for a in eng.alerts if "sonar beam" in a["text"]],
            "est_min": est_min, "status": eng.scan_status()}


CASES = [(None, 0.0, 0)] + [(k, 40.0, 1) for k in BAD] + [("huge_angle", 40.0, 10 ** 9)]


@pytest.fixture(scope="module")
def flights():
    return dict(zip(CASES, run_tasks(_fly, CASES, jobs=2)))


@pytest.mark.parametrize("kind", list(BAD))
def test_one_bad_beam_is_refused_named_and_the_flight_goes_on(flights, kind):
    ref, r = flights[(None, 0.0, 0)], flights[(kind, 40.0, 1)]
    assert r["done"] == 1 and r["refused"] == 1 and r["status"]["refused"] == 1, r
    (alert,) = r["alerts"]
    assert alert.startswith("sonar beam: ") and alert.endswith(": refused (1 so far)"), alert
    # the beams after it are taken (a beam stamped 100 s ahead refuses none after it)
    assert r["received"] >= ref["received"] - 2, (r["received"], ref["received"])
    assert r["mode"] == SERVOING and r["contacts"] == 0 and r["closest_m"] > 1.0, r
    assert ref["refused"] == 0 and not ref["alerts"]


def test_every_beam_at_an_absurd_angle_is_refused_and_makes_no_false_wall(flights):
    r = flights[("huge_angle", 40.0, 10 ** 9)]
    assert r["refused"] == r["done"] > 500, r   # (about 17 a second)
    assert 4 <= len(r["alerts"]) <= 5   # 40 s of them, said every 10 s with the count
    assert r["alerts"][-1].endswith(" so far)")
    # before: a false wall at 0.28 m (truth 2.75 m), TOO NEAR, turned by more than 100 deg
    assert TOO_NEAR not in r["modes"] and r["est_min"] > 1.2, r
    assert r["contacts"] == 0 and r["closest_m"] > 1.0, r


def test_check_sonar_beam_names_the_field_and_the_bound():
    b = SonarBeam(t=1.0, angle=0.5, ranges=(np.arange(600) + 0.5) * 0.01,
                  intensities=np.zeros(600, np.uint8), gain=1, speed_of_sound=1500.0, source="test")
    check_sonar_beam(b)
    cases = {
        "angle": (dataclasses.replace(b, angle=7.0), "sonar beam: angle: 7 is out of bounds"),
        "t": (dataclasses.replace(b, t=0.5), "sonar beam: t: 0.500000 s is before the last beam's 0.900000 s"),
        "sound": (dataclasses.replace(b, speed_of_sound=340.0), "sonar beam: speed of sound: 340 is out of bounds"),
        "gain": (dataclasses.replace(b, gain=7), "sonar beam: gain_setting: 7 is out of bounds"),
        "dtype": (dataclasses.replace(b, intensities=np.zeros(600, np.int16)),
                  "sonar beam: intensities: expected uint8 of shape (600,)"),
        "order": (dataclasses.replace(b, ranges=b.ranges[::-1].copy()),
                  "sonar beam: ranges: must increase with the sample (m)"),
        "far": (dataclasses.replace(b, ranges=b.ranges * 1000.0), "sonar beam: ranges[" ),
    }
    for name, (bad, text) in cases.items():
        with pytest.raises(OutOfBounds) as e:
            check_sonar_beam(bad, "sonar beam", after_t=0.9)
        assert str(e.value).startswith(text), (name, str(e.value))
    with pytest.raises(OutOfBounds, match="after the tick's 1.000000 s by more than 1 s"):
        check_sonar_beam(dataclasses.replace(b, t=2.5), "sonar beam", until_t=2.0)
