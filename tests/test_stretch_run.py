"""THE STRETCH (sim.stretch): a run's steady ticks run as compiled stretches give the per-tick
path's results to the bit: every JSON field but the timing ones (and ``stretch``, which says
how many ticks ran in stretches) and the series, element for element, and the modes.

Each run is flown twice, ``stretch=False`` (core.clock.run_lockstep's per-tick path) and
``stretch=True``: paper-calm and paper-waves (a current and waves) at fix and image fidelity, a
run of the campaign's draw with a fault, a run to a wall's end with a schedule item, and the
calibrate scenario's schedule of setpoint and gain changes.
"""
from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

import sim.stretch as stretch_mod
from core.engine import Engine
from sim.experiments import campaign
from sim.experiments.run import run_scenario
from sim.scenario import BUILTINS, build, load_scenario, parse_scenario

#: the summary's fields that differ between the two paths: the timing ones and ``stretch``
TIMING = {"wall_time_s", "realtime_factor", "cpu_time_s", "realtime_factor_cpu", "stretch"}


def _same(a, b) -> bool:
    """JSON-like values equal, NaN equal to NaN."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b


def fly_both(sc, seed=None, duration=None, fidelity="fix", min_share=0.7):
    """The run both ways; asserts they agree, and that at least ``min_share`` of the
    stretched run's ticks ran in stretches; returns the stretched run's summary."""
    a = run_scenario(sc, seed, duration, keep_series=True, fidelity=fidelity, stretch=False)
    b = run_scenario(sc, seed, duration, keep_series=True, fidelity=fidelity, stretch=True)
    sa, sb = a["summary"], b["summary"]
    differ = [k for k in sa.keys() | sb.keys() if k not in TIMING and not _same(sa.get(k), sb.get(k))]
    assert not differ, f"fields differ with stretches: {differ}"
    assert a["series"].shape == b["series"].shape
    np.testing.assert_array_equal(a["series"], b["series"])    # NaN == NaN, else bit for bit
    assert a["modes"] == b["modes"]
    assert sa["stretch"]["share"] == 0.0 and sa["stretch"]["python_ticks"] == {"no stretch": sa["ticks"]}
    st = sb["stretch"]
    assert st["ticks"] + sum(st["python_ticks"].values()) == sb["ticks"]
    assert st["share"] >= min_share, st
    return sb


#: each fidelity's flight, s, and the least share of its ticks in stretches: past the first
#: fix, then ~25 deliveries and ~50 health checks at fix fidelity; the image path's ticks cost
#: more, its flight is shorter (its approach, per tick, a larger share of it)
SHORT = {"fix": (15.0, 0.7), "image": (8.0, 0.5)}


@pytest.mark.parametrize("fidelity", ["fix", "image"])
def test_paper_calm_same_with_stretches(fidelity):
    s = fly_both(load_scenario("paper-calm"), 3, SHORT[fidelity][0], fidelity, SHORT[fidelity][1])
    assert s["final_mode"] == "SERVOING"


@pytest.mark.parametrize("fidelity", ["fix", "image"])
def test_paper_waves_same_with_stretches(fidelity):
    s = fly_both(load_scenario("paper-waves"), 1, SHORT[fidelity][0], fidelity, SHORT[fidelity][1])
    assert s["final_mode"] == "SERVOING"


#: where a campaign draw's fault is moved to, s (the campaign starts it at 40 s): past the
#: approach, so the flight is short
FAULT_AT_S = 8.0


def _campaign_run_with(kind: str) -> tuple[str, float]:
    """The first run of the paper-waves campaign (seed 1) whose draw injects ``kind`` (its
    waves, current, start and fault as drawn), the fault moved to :data:`FAULT_AT_S`; and
    the flight's duration: to 1 s past the fault's end and its re-arm."""
    base = BUILTINS["paper-waves"]
    for i in range(400):
        text = campaign.run_text(base, "paper-waves", 1, i, 80.0, fault_probability=1.0,
                                 sonar_loss_in_current=0.0)
        faults = tomllib.loads(text).get("faults", [])
        if faults and faults[-1]["kind"] == kind:
            f = faults[-1]
            start = f"start_s = {f['start_s']!r}"
            assert text.count(start) == 1
            text = text.replace(start, f"start_s = {FAULT_AT_S!r}")
            return text, FAULT_AT_S + f["duration_s"] + f.get("rearm_after_s", 0.0) + 1.0
    raise AssertionError(f"no {kind} fault in 400 draws")


@pytest.mark.parametrize("kind", ["thruster", "dvl_lock_loss", "sonar_blackout", "clutter_storm"])
def test_campaign_fault_run_same_with_stretches(kind):
    text, duration = _campaign_run_with(kind)
    s = fly_both(parse_scenario(text, "run", "campaign run"), duration=duration, min_share=0.3)
    f = s["faults"]
    if kind in ("sonar_blackout", "clutter_storm"):   # (the sonar's frames: quiet for the kits)
        assert f["samples_dropped"] + f["frames_cluttered"] > 0, f
    else:                                             # (the fault's window: per tick)
        assert s["stretch"]["python_ticks"]["fault"] >= 0.5 * 50


def test_wall_end_and_schedule_same_with_stretches():
    """A faster, shorter wall-end (0.3 m/s along a 10 m wall): it reaches the end (at ~24 s)
    and holds there, its schedule item (x_d 3.0 -> 2.5 m) applied on the way."""
    text = (BUILTINS["wall-end"].replace("duration_s = 560.0", "duration_s = 28.0")
            .replace("settle_s = 40.0", "settle_s = 8.0").replace("ydot_d = 0.05", "ydot_d = 0.3")
            .replace("t_s = 200.0", "t_s = 8.0")) + "\n[world]\nlength_m = 10.0\n"
    s = fly_both(parse_scenario(text, "wall-end-fast", "test"), 1, min_share=0.5)
    assert "WALL END" in [m[1] for m in s["mode_changes"]]
    assert s["stretch"]["python_ticks"]["run"] >= 2    # (its first tick, its schedule item's)


def test_calibrate_schedule_same_with_stretches():
    """The calibrate scenario's timed setpoint changes, its first 41 s."""
    sc = load_scenario("calibrate")
    s = fly_both(sc, 1, 41.0)      # (its yaw steps at 20 and 40 s)
    assert s["ticks"] == 2050


class _AlwaysBreaks:
    """Kits that give every tick back (the contract's first case): the simulator's call
    changes nothing and returns -1, so every tick runs the per-tick way."""

    def __init__(self, engine, link):
        self.ok, self.loop = True, None
        self.detection = self.kit_detection_nb = self.fix_due_nb = None   # (no sonar's kit)
        self.tap = None
        self.calls = 0
        engine.stretch_kit = lambda: "EK"
        link.stretch_kit = lambda period, periods, deliver=False: "SK"
        link.stretch_bound = lambda period, deliver=False: 10 ** 6
        link.note_stretch = lambda sk: None
        self.kit_time_nb = lambda sk: link.now()

        def sim_tick_nb(sk, rows):
            self.calls += 1
            return -1
        self.sim_tick_nb = sim_tick_nb
        self.quiet_tick_nb = self.send_tau_nb = None


def test_kits_that_always_break_give_todays_run(monkeypatch):
    made = []

    def kits(engine, link):
        made.append(_AlwaysBreaks(engine, link))
        return made[-1]
    a = run_scenario(load_scenario("paper-waves"), 2, 10.0, keep_series=True, fidelity="fix",
                     stretch=False)
    monkeypatch.setattr(stretch_mod, "_Kits", kits)
    b = run_scenario(load_scenario("paper-waves"), 2, 10.0, keep_series=True, fidelity="fix",
                     stretch=True)
    sa, sb = a["summary"], b["summary"]
    assert [k for k in sa if k not in TIMING and not _same(sa[k], sb[k])] == []
    np.testing.assert_array_equal(a["series"], b["series"])
    st = sb["stretch"]
    # every tick but those the run kept (its block flushes) was offered and given back
    assert st["share"] == 0.0 and st["breaks"]["sim -1"] == made[0].calls > 400
    assert st["python_ticks"]["break"] + st["python_ticks"].get("run", 0) == 500


def test_switch_off_by_environment_one_rule_for_every_driver(monkeypatch):
    """One switch (core.engine.stretch.stretch_enabled) for the run's driver, the replay and
    the engine: "0" (blanks around it too) turns it off, a keyword overrides it."""
    import tools.replay as tr
    from core.engine import stretch as es
    assert stretch_mod.stretch_enabled is es.stretch_enabled is tr.quiet_enabled
    for value, on in (("0", False), (" 0\n", False), ("1", True), ("", True)):
        monkeypatch.setenv(es.STRETCH_ENV, value)
        assert es.stretch_enabled() is on
        assert es.stretch_enabled(True) and not es.stretch_enabled(False)


def test_run_lockstep_hands_its_switch_to_the_engine(monkeypatch):
    """stretch=False: the engine's own switch is off too (it asks for no kit a tick)."""
    monkeypatch.delenv("SONARSERVO_STRETCH", raising=False)
    sim, link, cfg = build(load_scenario("paper-calm"), 3, fidelity="fix")
    eng = Engine(link, cfg)
    eng.command({"op": "arm"})
    stretch_mod.run_lockstep(eng, link, 0.2, stretch=False)
    assert eng.stretch_on is False and eng.stretch_kit() is None
    stretch_mod.run_lockstep(eng, link, 0.2, stretch=True)
    assert eng.stretch_on is True


class _PythonKits:
    """Kits whose calls are the per-tick path itself (``link.advance`` as the simulator's
    call, ``engine.tick`` as the engine's, giving back every tick that changed the mode, took
    a frame or saturated an axis): the driver's and the run's side of a stretch (its bounds,
    its records taken by ``on_stretch``, the block flushed where a stretch ends one) tested
    apart from the compiled kits."""

    def __init__(self, engine, link):
        self.ok, self.loop = True, None
        self.detection = self.kit_detection_nb = self.fix_due_nb = None   # (link.advance's)
        self.tap = None
        period = engine.config.period_s
        engine.stretch_kit = lambda: "EK"
        engine.end_stretch = lambda: None
        engine.finish_tick = lambda code, rows, m: None
        link.stretch_kit = lambda period, periods, deliver=False: "SK"
        link.stretch_bound = lambda p, deliver=False: 37   # (not a divisor of the block's 1500)
        link.note_stretch = lambda sk: None
        self.kit_time_nb = lambda sk: link.now()

        def sim_tick_nb(sk, rows):
            link.advance(period)
            return 0

        def quiet_tick_nb(ek, rows, m, t, tau, rec):
            was = (engine.mode, engine.fixes_accepted, engine.frame_id)
            engine.tick()
            if (engine.mode, engine.fixes_accepted, engine.frame_id) != was or engine.saturated.any():
                return 9
            est, yd = engine.estimate, engine.ydot_d_in_force
            rec[:] = (est.x, est.psi, est.z, est.ydot, math.nan if yd is None else yd, *engine.tau)
            return 0
        self.sim_tick_nb, self.quiet_tick_nb = sim_tick_nb, quiet_tick_nb
        self.send_tau_nb = lambda sk, tau: None


@pytest.mark.parametrize("name, seed, duration", [("paper-waves", 1, 15.0), ("calibrate", 1, 21.0)])
def test_stretch_records_taken_as_each_tick(monkeypatch, name, seed, duration):
    sc = load_scenario(name)
    a = run_scenario(sc, seed, duration, keep_series=True, fidelity="fix", stretch=False)
    monkeypatch.setattr(stretch_mod, "_Kits", _PythonKits)
    b = run_scenario(sc, seed, duration, keep_series=True, fidelity="fix", stretch=True)
    sa, sb = a["summary"], b["summary"]
    assert [k for k in sa if k not in TIMING and not _same(sa[k], sb[k])] == []
    np.testing.assert_array_equal(a["series"], b["series"])
    assert a["modes"] == b["modes"]
    st = sb["stretch"]
    assert st["share"] > 0.8 and st["stretches"] >= sb["ticks"] // 37
    assert st["ticks"] + sum(st["python_ticks"].values()) == sb["ticks"]


def test_stretch_record_is_the_runs_tick_record():
    """A stretch tick's record has the columns of the run's per-tick record, in its order
    (its engine values, psi in rad as the engine gives it, then the state)."""
    from sim.experiments.run import CSV_COLUMNS, ENGINE_COLUMNS
    series = CSV_COLUMNS[:1] + CSV_COLUMNS[2:]      # (the series: CSV_COLUMNS without mode)
    engine = [series[i].replace("psi_est_deg", "psi_est") for i in ENGINE_COLUMNS]
    assert list(stretch_mod.RECORD_COLUMNS[:14]) == engine
    assert stretch_mod.RECORD_WIDTH == len(ENGINE_COLUMNS) + 12


def test_scanning_sonar_run_same_and_asked_seldom():
    """A scanning sonar's run (the BlueROV2's Ping360: beam by beam, no kit of the
    simulator's) is the per-tick run, and after a second of refusals the driver asks for a
    stretch only once a second."""
    s = fly_both(load_scenario("bluerov2-wall"), 2, 3.0, "image", min_share=0.0)
    st = s["stretch"]
    assert st["share"] == 0.0 and st["python_ticks"]["sim bound"] == s["ticks"] - 1


def test_refused_stretches_asked_seldom(monkeypatch):
    """After IDLE_TICKS refusals in a row a stretch is asked for once every IDLE_TICKS ticks."""
    from sim.link import SimLink
    asked = []
    monkeypatch.setattr(SimLink, "stretch_bound",
                        lambda self, period, deliver=False: asked.append(1) or 0)
    s = run_scenario(load_scenario("paper-calm"), 3, 10.0, keep_series=False, fidelity="fix",
                     stretch=True)["summary"]
    n = s["ticks"] - 1                  # (the run's first tick: no bound asked)
    assert s["stretch"]["python_ticks"]["sim bound"] == n
    idle = stretch_mod.IDLE_TICKS      # every tick of the first IDLE, then one in IDLE
    assert len(asked) == idle + (n - idle) // idle < 0.2 * n


def _fly_with_health(stretch: bool, faults: list, seconds: float, stale_s: dict):
    """paper-calm at fix fidelity through :func:`sim.stretch.run_lockstep` (``stretch`` False:
    the per-tick path), the link's stale limits changed; the alerts, the mode, the end state
    and the loop's figures."""
    import dataclasses

    from core.engine import Engine
    from core.engine.state import snapshot
    from sim.faults import parse_faults
    from sim.scenario import build
    from flights import untimed as _untimed
    sc = dataclasses.replace(load_scenario("paper-calm"), faults=parse_faults(faults, seconds))
    _, link, cfg = build(sc, 3, "fix")
    link.stale_s.update(stale_s)
    eng = Engine(link, cfg)
    assert eng.command({"op": "arm"})["ok"]
    st = stretch_mod.StretchStats()
    stretch_mod.run_lockstep(eng, link, seconds, stretch=stretch, stats=st)
    state = {k: _untimed(v) for k, v in snapshot(eng).parts.items()}
    return list(eng.alerts), (eng.mode, eng.mode_reason), eng.tau.tolist(), state, st


def test_health_checks_inside_stretches_alert_a_stale_sonar_as_the_per_tick_path():
    # a sonar blackout (quiet for a stretch) in a calm run: the sonar goes stale at a 4 Hz
    # health check that a stretch breaks at and goes on compiled after (the driver's
    # Engine.stretch_health): the same alert at the same time, the same end as per tick
    faults = [{"kind": "sonar_blackout", "start_s": 3.0, "duration_s": 4.0}]
    ref = _fly_with_health(False, faults, 10.0, {"sonar": 1.9})
    got = _fly_with_health(True, faults, 10.0, {"sonar": 1.9})
    stale = [a for a in ref[0] if a["text"].startswith("sonar stale")]
    assert len(stale) == 1 and 4.4 < stale[0]["t"] <= 4.7, ref[0]
    assert got[0] == ref[0] and got[1] == ref[1] and got[2] == ref[2]
    assert got[3].keys() == ref[3].keys()
    for part in ref[3]:
        assert repr(got[3][part]) == repr(ref[3][part]), part
    st = got[4]
    assert st.breaks.get("engine 6", 0) > 20          # the health checks inside stretches ...
    # ... gone on compiled, not per tick (those per tick: the pings captured in the
    # blackout, which the simulator's kit gives back, "sim -1", and a few ladder stages)
    assert st.python.get("break", 0) - st.breaks.get("sim -1", 0) < 5
    assert st.breaks.get("engine 7", 0) >= 5         # fixes taken inside stretches


def test_the_compiled_loop_is_loaded_once_a_process_outside_the_runs_timing():
    """The process's first stretch loads the compiled loop by a call with no tick, its time
    kept apart (StretchStats.warm_s, left out of the run's timing); later runs load nothing."""
    first, again = stretch_mod.StretchStats(), stretch_mod.StretchStats()
    for st in (first, again):
        sim, link, cfg = build(load_scenario("paper-calm"), 3, fidelity="fix")
        eng = Engine(link, cfg)
        eng.command({"op": "arm"})
        stretch_mod.run_lockstep(eng, link, 4.0, stretch=True, stats=st)
        assert st.stretched > 0
    assert stretch_mod._LOOP_LOADED and again.warm_s == again.warm_cpu_s == 0.0
    assert first.warm_s >= 0.0
