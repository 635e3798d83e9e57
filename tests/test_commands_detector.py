"""A detector setting that blinds the sonar (safety review of session 16, finding 7).

``set threshold 0`` (in its 0-255 range) was accepted while SERVOING: every first return then
sat in the first bin, "too few points (0 < 20)" followed, and LOST WALL named "no accepted fix
for 3.0 s", not the change. While a wall is followed, a detector change is now tried first on
what the sonar last showed (``Commands._detector_blinds``: the latest imaging frame detected
again with the new settings, or, without an image, the last accepted fix's figures judged by
them) and refused, named, with nothing changed, if the wall's fix disappears; where nothing
recent is at hand it is taken, and LOST WALL's reason names the change made since the last fix.

paper-calm in a 0.1 m/s current into the wall, per tick (the command handler and the state it
reads, the latest frame and the detector's last accepted fix, are the same in the compiled
stretch), scored on the simulator's true state.
"""
from __future__ import annotations

import pytest

from core.messages import SonarDetection
from sim.scenario import PAPER_CALM, build, parse_scenario

from helpers import SilencedAfter, fly_armed


def _fly(fidelity: str, duration_s: float, commands: tuple, silence_sonar_s: float | None = None) -> dict:
    text = PAPER_CALM.replace("duration_s = 120.0", f"duration_s = {duration_s!r}")
    text = text.replace("settle_s = 40.0", "settle_s = 10.0") + "\n[current]\nspeed_mps = 0.1\ndirection_deg = 0.0\n"
    sim, link, cfg = build(parse_scenario(text, "detector-blind", "test"), 1, fidelity)
    if silence_sonar_s is not None:
        link = SilencedAfter(link, SonarDetection, silence_sonar_s)

    def command(cmd):
        def act(eng):
            before = eng.detector.config
            return eng.mode, eng.command(cmd), before == eng.detector.config
        return act

    r = fly_armed(sim, link, cfg, duration_s, tuple((t, command(cmd)) for t, cmd in commands))
    eng = r["engine"]
    return {"acks": r["acted"], "modes": r["modes"], "mode": eng.mode, "contacts": r["contacts"],
            "closest_m": r["closest_m"], "detector": eng.detector.config}


def _set(key, value) -> dict:
    return {"op": "set", "key": key, "value": value}


@pytest.fixture(scope="module")
def image_flight():
    return _fly("image", 45.0, ((30.0, _set("threshold", 0)), (30.5, _set("min_inliers", 100000)),
                                (31.0, {"op": "set", "values": {"threshold": 0, "ki_x": 1.0}}),
                                (31.5, _set("ransac_iters", 300))))


def test_a_threshold_that_blinds_the_image_is_refused_while_servoing_named(image_flight):
    (mode, ack, unchanged), *_ = image_flight["acks"]
    assert mode == "SERVOING" and not ack["ok"] and unchanged
    assert ack["error"].startswith("threshold 0: refused while SERVOING: with it the wall of the latest frame at ")
    assert ack["error"].endswith("is lost: too few points (0 < 20); nothing changed")


def test_min_inliers_beyond_the_frame_is_refused_and_a_multi_key_set_is_all_or_none(image_flight):
    _, (_, big, unchanged), (_, multi, unchanged2), (_, fine, changed) = image_flight["acks"]
    assert not big["ok"] and unchanged and "too few points" in big["error"] and "(min_inliers 100000" not in big["error"]
    assert big["error"].startswith("min_inliers 100000: refused while SERVOING")
    assert not multi["ok"] and unchanged2 and multi["error"].startswith("threshold 0: refused")
    assert fine["ok"] and not changed and image_flight["detector"].ransac_iters == 300


def test_the_flight_goes_on_on_the_wall_in_the_current(image_flight):
    r = image_flight
    assert r["mode"] == "SERVOING" and r["contacts"] == 0 and r["closest_m"] > 2.0, r["modes"]
    assert [m[2] for m in r["modes"]][-1] == "SERVOING"


def test_without_an_image_min_inliers_is_judged_on_the_last_fix_and_refused():
    r = _fly("fix", 35.0, ((30.0, _set("min_inliers", 100000)), (30.5, _set("threshold", 0))))
    (mode, big, unchanged), (_, thr, changed) = r["acks"]
    assert mode == "SERVOING" and not big["ok"] and unchanged
    assert big["error"].startswith("min_inliers 100000: refused while SERVOING: with it the wall of the last "
                                   "accepted fix at ")
    assert "too few points" in big["error"] and big["error"].endswith("nothing changed")
    # a detection made without an image has no threshold to lose it by: taken, and the flight goes on
    assert thr["ok"] and not changed and r["mode"] == "SERVOING" and r["contacts"] == 0


def test_lost_wall_names_a_detector_change_made_since_the_last_fix():
    """The sonar falls silent just after an accepted change: LOST WALL's reason names it."""
    r = _fly("fix", 40.0, ((30.0, _set("ransac_iters", 300)),), silence_sonar_s=30.0)
    assert r["acks"][0][1]["ok"]
    lost = [why for _t, _frm, to, why in r["modes"] if to == "LOST WALL"]
    assert lost and lost[0].startswith("no accepted fix for 3.")
    assert lost[0].endswith("; the detector's settings were changed at 30.0 s (ransac_iters 300) since the last "
                            "accepted fix"), lost
    assert r["contacts"] == 0


def test_a_change_before_the_last_fix_is_not_named():
    r = _fly("fix", 40.0, ((20.0, _set("ransac_iters", 300)),), silence_sonar_s=30.0)
    lost = [why for _t, _frm, to, why in r["modes"] if to == "LOST WALL"]
    assert lost and "detector" not in lost[0]


def test_the_change_named_is_engine_state_and_a_recording_without_it_restores_to_none():
    import json

    from core.engine import Engine
    from core.engine.state import EngineState, restore, snapshot
    text = PAPER_CALM.replace("settle_s = 40.0", "settle_s = 10.0").replace("duration_s = 120.0", "duration_s = 20.0")
    sc = parse_scenario(text, "detector-state", "test")
    sim, link, cfg = build(sc, 1, "fix")
    r = fly_armed(sim, link, cfg, 12.0, ((10.0, lambda e: e.command(_set("ransac_iters", 300))),))
    eng = r["engine"]
    assert r["acted"][0]["ok"] and eng._detector_change == (pytest.approx(10.0), "ransac_iters 300")
    state = json.loads(json.dumps(snapshot(eng).as_json()))
    fresh = Engine(build(sc, 1, "fix")[1], cfg)
    restore(fresh, EngineState.from_json(state))
    assert fresh._detector_change == eng._detector_change
    del state["parts"]["engine"]["_detector_change"]   # a recording made before it was state
    older = Engine(build(sc, 1, "fix")[1], cfg)
    restore(older, EngineState.from_json(state))
    assert older._detector_change is None
