"""The fix-level sonar's ping captured and delivered inside a lockstep stretch (session 14).

At fix fidelity the simulator's kit renders a ping itself, compiled (``sim.sonar.fixlevel.
capture_nb`` from the kit's arrays: the walls, the fix model's tables, the pings' draws drawn
ahead in the order the render draws them), holds it for its latency and, in the period whose
tick delivers it, puts its numbers in the kit's detection slot (``Simulator.
stretch_detection`` makes the SonarDetection). Python's render calls the same compiled draws
(one rule, two callers); the geometry (the head's pose, the walls the beams meet, the wall
ahead and the one faced) is compiled beside numpy's and the world's own, and checked here
against them. A flight driven from a Python loop over the kit, the engine ticking per tick
on the rows and the delivered detections, is the per-tick path's flight to the bit.
"""
from __future__ import annotations

import dataclasses
import numpy as np
import pytest

from core.engine import Engine
from core.engine.state import snapshot
from core.messages import SonarDetection
from sim.faults import parse_faults
from sim.scenario import build, load_scenario
from sim.simulator import (_K_DET_I, SIM_SONAR, SK_CTL, kit_time_nb, send_tau_nb,
                           sim_tick_nb, sonar_pose_nb)
from sim.sonar.fixlevel import DET_SIZE, _beam_products_nb, capture_nb, detection_of
from sim.world import Wall, World
from flights import fly_through_kits, untimed as _untimed


def test_the_fans_products_with_the_walls_are_numpys_matmul_to_the_bit():
    """``D @ N.T`` of the fan's directions and the walls' normals: numpy's BLAS fuses the two
    products in one order for one wall (its gemv) and another for more (its gemm); the
    compiled products follow both, on 600 random fans and 1 to 6 walls."""
    rng = np.random.default_rng(21)
    for trial in range(600):
        n_w, n_b = 1 + trial % 6, (256, 128, 17, 2)[trial % 4]
        head = rng.uniform(-4.0, 4.0) + np.linspace(-1.0, 1.0, n_b)
        D = np.stack([np.cos(head), np.sin(head)], axis=1)
        a = rng.uniform(-4.0, 4.0, n_w)
        N = np.stack([np.cos(a), np.sin(a)], axis=1)
        assert np.array_equal(_beam_products_nb(D, N).view(np.int64), (D @ N.T).view(np.int64)), trial


def _corner_world() -> World:
    return World(walls=(Wall((3.0, 0.0), 0.0, 4.0), Wall((0.0, 3.5), 90.0, 6.0)), floor_depth=4.0)


@pytest.mark.parametrize("where", ["paper-calm", "paper-waves", "wall-end", "corner"])
def test_the_compiled_capture_is_the_python_render_field_for_field(where):
    """300 pings from poses about the scenario's (in distance, along the wall, yaw, roll and
    pitch: the waves' bands, the wall's end in view, clutter only in the fan) rendered by
    ``FixLevelSonar.render`` from the simulator's sonar pose and by the kit's compiled
    capture from its own pose of the same state, on the same draws: the pose is the same to
    the bit and the detections field for field (repr: every float's bits)."""
    sim, _, _ = build(load_scenario("paper-calm" if where == "corner" else where), 3, "fix")
    world = _corner_world() if where == "corner" else sim.world
    sonar = sim.sonar
    S = sonar.tables_for(world)
    assert S is not None
    rng = np.random.default_rng(22)
    kinds = set()
    out = np.empty(DET_SIZE)
    for i in range(300):
        eta = sim.eta
        eta[0:2] += rng.uniform(-3.0, 3.0), rng.uniform(-6.0, 6.0)
        eta[3:6] += rng.uniform(-0.1, 0.1), rng.uniform(-0.25, 0.25), rng.uniform(-1.2, 1.2)
        pose = sonar_pose_nb(eta, sim.lever_arm)
        assert np.array_equal(pose.view(np.int64), sim._sonar_pose_at(eta).view(np.int64))
        draws = np.concatenate([rng.random(10), rng.standard_normal(8)])
        sonar._ahead, sonar._ahead_at = draws[None, :].copy(), 0      # (render takes it)
        want = sonar.render(0.5 * i, sim._sonar_pose_at(eta), world)
        assert capture_nb(S, pose, 0.5 * i, draws[:10], draws[10:], out) == 0
        got = detection_of(out)
        assert repr(got) == repr(want), (where, i, eta.tolist())
        kinds.add("fail" if want.x != want.x else "second" if want.others
                  else "end" if any(want.end_seen) else "fix")
    assert {"fail", "fix"} <= kinds
    if where in ("wall-end", "corner"):
        assert "end" in kinds or "second" in kinds


class KitLink:
    """The simulated link as an engine sees it while a Python loop steps the simulator's kit:
    ``poll`` hands the period's samples made from the kit's rows and its delivered detection,
    ``send_tau`` holds the command in the kit (``send_tau_nb``), ``now`` is the kit's time,
    and a health check first counts the kit's log so far (``SimLink.count_now``: the kit
    goes on). Outside a kit, the link itself. Everything else is the link's."""

    def __init__(self, link) -> None:
        self.__dict__.update(link=link, kit=None, handed=[], detections=[], changed=False)

    def __getattr__(self, name):
        return getattr(self.link, name)

    def poll(self) -> list:
        if self.kit is None:
            out = self.link.poll()
        else:
            out, self.__dict__["handed"] = self.handed, []
        self.detections.extend(repr(s) for s in out if type(s) is SonarDetection)
        return out

    def now(self) -> float:
        return kit_time_nb(self.kit) if self.kit is not None else self.link.now()

    def send_tau(self, tau) -> None:
        if self.kit is None:
            return self.link.send_tau(tau)
        assert send_tau_nb(self.kit, np.asarray(tau, float)) == 0

    def health(self):
        if self.kit is not None:
            self.link.count_now(self.kit)
        return self.link.health()

    def health_ok(self):
        if self.kit is not None:
            self.link.count_now(self.kit)
        return self.link.health_ok()

    def arm(self) -> None:                    # (the kit holds the arm state: made again)
        self.__dict__["changed"] = True
        self.link.arm()

    def disarm(self) -> None:
        self.__dict__["changed"] = True
        self.link.disarm()


#: a sonar blackout and a clutter storm (their pings delivered the Python way: the faults'
#: filter drops or alters them) and a DVL lock loss (no kit while it is on), in paper-waves'
#: current
FAULTS = [{"kind": "sonar_blackout", "start_s": 4.3, "duration_s": 2.1},
          {"kind": "clutter_storm", "start_s": 9.1, "duration_s": 2.6},
          {"kind": "dvl_lock_loss", "start_s": 13.0, "duration_s": 1.5}]


def _fly(how: str, scenario: str, faults: list, seconds: float) -> dict:
    """``scenario`` flown for ``seconds`` with ``faults``: per tick (``how`` "tick": advance
    and the engine's tick) or with the simulator in kits stepped from Python and the engine's
    per-tick tick on what each kit period gave ("kit")."""
    sc = dataclasses.replace(load_scenario(scenario), faults=parse_faults(faults, seconds))
    sim, link, cfg = build(sc, 3, "fix")
    via = KitLink(link)
    eng = Engine(via, cfg)
    assert eng.command({"op": "arm"})["ok"]
    period = cfg.period_s
    n = int(round(seconds / period))
    taus = np.full((n, 4), np.nan)
    rows = np.zeros((64, 8))
    counts = {"kit": 0, "python": 0, "delivered": 0, "sonar refused": 0}

    def python_tick(k: int) -> None:
        link.advance(period)
        eng.tick()
        taus[k] = eng.tau
        counts["python"] += 1

    k = 0
    while k < n:
        bound = min(n - k, int(link.stretch_bound(period, True))) if how == "kit" else 0
        sk = link.stretch_kit(period, bound, deliver=True) if bound >= 1 else None
        if sk is None:
            python_tick(k)
            k += 1
            continue
        via.__dict__.update(kit=sk, changed=False)
        j = code = 0
        while j < bound and not via.changed:
            m = sim_tick_nb(sk, rows)
            if m < 0:
                code = m
                break
            samples = sim.sensors.rows_samples(rows, m, False)
            det = sim.stretch_detection(sk)
            if det is not None:
                counts["delivered"] += 1
                samples.insert(int(np.count_nonzero(rows[:m, 7] <= sk[SK_CTL][_K_DET_I])), det)
            via.__dict__["handed"] = link.faults.filter(samples) if link.faults else samples
            eng.tick()
            taus[k + j] = eng.tau
            j += 1
        via.__dict__["kit"] = None
        link.note_stretch(sk)
        counts["kit"] += j
        k += j
        if code < 0 and k < n:
            counts["sonar refused"] += code == SIM_SONAR
            python_tick(k)
            k += 1
    return {"taus": taus, "detections": via.detections, "alerts": list(eng.alerts),
            "mode": (eng.mode, eng.mode_reason), "health": link.health(),
            "state": {p: _untimed(v) for p, v in snapshot(eng).parts.items()}, "counts": counts}


@pytest.mark.parametrize("scenario, faults", [("paper-calm", []), ("paper-waves", FAULTS)],
                         ids=["paper-calm", "paper-waves-faults"])
def test_a_fix_flight_through_the_kit_is_the_per_tick_flight(scenario, faults):
    """20 s at fix fidelity, the simulator stepped through its kit (the pings captured and
    delivered in it) and the engine ticking per tick on the kit's rows and delivered
    detections, against the per-tick flight: every tick's thrust, every detection the engine
    got (repr), the alerts, the mode, the engine's state and the link's health at the end
    (the health checks counted from the kit mid-stretch: count_now) are the same; the
    kit ran nearly every tick and delivered the pings itself (the blackout's and storm's
    the Python way)."""
    ref = _fly("tick", scenario, faults, 20.0)
    got = _fly("kit", scenario, faults, 20.0)
    for k, (a, b) in enumerate(zip(ref["taus"], got["taus"])):
        assert np.array_equal(a, b), f"tick {k}: thrust {b} != {a}"
    assert got["detections"] == ref["detections"] and len(ref["detections"]) >= 30
    assert got["alerts"] == ref["alerts"]
    assert got["mode"] == ref["mode"]
    assert got["health"] == ref["health"]
    for part in ref["state"]:
        assert got["state"][part] == ref["state"][part], part
    c = got["counts"]
    assert c["delivered"] >= 25 and c["kit"] > 0.9 * (c["kit"] + c["python"])
    if faults:
        assert c["sonar refused"] >= 4


def _fly_both(scenario: str, faults: list, seconds: float) -> dict:
    """``scenario`` flown with both kits from a Python loop, as the stretch's driver runs
    them (:func:`flights.fly_through_kits`, its events "through", stretches of 500 ticks at
    most): the simulator's kit delivering (``deliver=True``), the engine's quiet tick told
    of a delivery (``fix_due_nb``) and breaking at it (``BREAK_FIX``: ``Engine.stretch_fix``
    on the kit's detection, the link brought up to date first, ``count_now``: the fix may
    finish the tick in Python and send through the link) and at the health check
    (``stretch_health`` after ``count_now``), both kits kept when the outcome is quiet."""
    sc = dataclasses.replace(load_scenario(scenario), faults=parse_faults(faults, seconds))
    _, link, cfg = build(sc, 3, "fix")
    eng = Engine(link, cfg)
    assert eng.command({"op": "arm"})["ok"]
    out = fly_through_kits(eng, link, int(round(seconds / cfg.period_s)), "through", most=500)
    return {"taus": out["taus"], "alerts": list(eng.alerts), "mode": (eng.mode, eng.mode_reason),
            "health": link.health(), "counts": out["counts"],
            "state": {p: _untimed(v) for p, v in snapshot(eng).parts.items()}}


def test_a_fix_flight_through_both_kits_goes_through_its_deliveries_and_is_the_per_tick_flight():
    """20 s of paper-waves with a sonar blackout and a clutter storm, both kits stepped from
    a Python loop (the simulator's delivering its pings, the engine's taking each at
    BREAK_FIX and its health checks, the link counted mid-stretch: count_now), against the
    per-tick flight: every tick's thrust, the alerts, the mode, the engine's state and the
    link's health the same, with most fixes taken quiet inside stretches that went through
    their deliveries and health checks."""
    faults = FAULTS[:2]
    ref = _fly("tick", "paper-waves", faults, 20.0)
    got = _fly_both("paper-waves", faults, 20.0)
    for k, (a, b) in enumerate(zip(ref["taus"], got["taus"])):
        assert np.array_equal(a, b), f"tick {k}: thrust {b} != {a}"
    assert got["alerts"] == ref["alerts"] and got["mode"] == ref["mode"]
    assert got["health"] == ref["health"]
    for part in ref["state"]:
        assert got["state"][part] == ref["state"][part], part
    c = got["counts"]
    assert c["fix quiet"] >= 20 and c["health resumed"] >= 40 and c["stretches"] <= 20
