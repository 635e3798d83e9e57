"""Fault injection (sim.faults): every kind, on the real simulated vehicle in lockstep, keeps it
more than 0.5 m off the wall with no contact, takes the mode where the mode ladder says
(docs/ARCHITECTURE.md) and comes back to SERVOING once the fault has cleared (after the
operator's re-arm where the ladder latches FAILSAFE). The runs share one process pool."""
from __future__ import annotations

import pytest

from sim.experiments.executor import run_tasks
from sim.experiments.run import run_scenario
from sim.faults import FAULT_KINDS, QUEUE_LIMIT, parse_faults
from sim.scenario import PAPER_CALM, ScenarioError, parse_scenario

BASE = PAPER_CALM.replace("duration_s = 120.0", "duration_s = 75.0").replace("settle_s = 40.0", "settle_s = 25.0")
T0 = 30.0   # every fault starts here


def fault(kind: str, duration: float, **keys) -> str:
    body = "".join(f"{k} = {v!r}\n".replace("'", '"') for k, v in keys.items())
    return f'\n[[faults]]\nkind = "{kind}"\nstart_s = {T0}\nduration_s = {duration}\n{body}'


CASES = {
    "sonar_blackout": fault("sonar_blackout", 8.0),
    "clutter_storm": fault("clutter_storm", 15.0, blobs=40, level=240.0, size_m=0.3),
    "dvl_lock_loss": fault("dvl_lock_loss", 5.0, rearm_after_s=2.0),
    "gyro_invalid": fault("gyro_invalid", 5.0, rearm_after_s=2.0),
    "depth_spikes": fault("depth_spikes", 20.0, probability=0.2, magnitude_m=1.0),
    "serial_garbage": fault("serial_garbage", 20.0, bytes_per_s=100.0, flip_probability=2e-3),
    "unplugged": fault("unplugged", 5.0, device="dvl", rearm_after_s=2.0),
    "thruster": fault("thruster", 15.0, axis="X", mode="weak", gain=0.3)
                + fault("thruster", 10.0, axis="N", mode="stuck").replace(f"start_s = {T0}", "start_s = 50.0"),
    "current_surge": fault("current_surge", 20.0, speed_mps=0.2, direction_deg=0.0),
    "console_disconnect": fault("console_disconnect", 10.0) + "\n[[schedule]]\nt_s = 35.0\nx_d = 3.0\n",
    "command_flood": fault("command_flood", 20.0, rate_hz=35000.0, clients=4),
    # the autopilot's heartbeat lost 4 s (neutral thrust, the arm kept): the flight resumes
    "heartbeat_loss": fault("heartbeat_loss", 4.0),
}


def _run(kind: str) -> dict:
    sc = parse_scenario(BASE + CASES[kind], kind, f"test {kind}")
    out = run_scenario(sc, keep_series=kind == "console_disconnect")
    s = out["summary"]
    if kind == "console_disconnect":   # when the scheduled x_d arrived
        series = out["series"]
        s["x_d_changed_s"] = float(series[series[:, 3] > 2.9, 0][0])
    return s


@pytest.fixture(scope="module")
def runs():
    kinds = list(CASES)
    return dict(zip(kinds, run_tasks(_run, kinds, jobs=2)))


def modes_in(s: dict, t0: float, t1: float) -> list[str]:
    """The modes in force at some time in [t0, t1), in order."""
    ch = s["mode_changes"]
    out = []
    for i, (t, mode, _) in enumerate(ch):
        t_next = ch[i + 1][0] if i + 1 < len(ch) else float("inf")
        if t < t1 and t_next > t0 and (not out or out[-1] != mode):
            out.append(mode)
    return out


def reason_of(s: dict, mode: str, after: float) -> str:
    return next(r for t, m, r in s["mode_changes"] if m == mode and t >= after)


def test_every_kind_has_a_case():
    assert set(CASES) == set(FAULT_KINDS)


@pytest.mark.parametrize("kind", list(CASES))
def test_fault_keeps_the_vehicle_half_a_metre_off_the_wall_and_ends_servoing(runs, kind):
    s = runs[kind]
    assert s["collisions"] == 0 and not s["failed"], s["failure"]
    assert s["closest_wall_m"] > 0.5, s["closest_wall_m"]
    assert modes_in(s, 0.0, T0)[-1] == "SERVOING"        # servoing when the fault came
    assert s["final_mode"] == "SERVOING", s["mode_changes"]


def test_sonar_blackout_goes_lost_wall_and_reacquires(runs):
    s = runs["sonar_blackout"]
    assert modes_in(s, T0, 75.0) == ["SERVOING", "LOST WALL", "SERVOING"]
    assert reason_of(s, "LOST WALL", T0).startswith("no accepted fix for")


def test_clutter_storm_never_leaves_the_wall_modes_for_failsafe(runs):
    s = runs["clutter_storm"]
    assert set(modes_in(s, T0, 75.0)) <= {"SERVOING", "LOST WALL", "TOO NEAR"}
    assert s["faults"]["frames_cluttered"] >= 25         # 15 s of 2 Hz frames


@pytest.mark.parametrize("kind,reason", [("dvl_lock_loss", "navigation stale: dvl"),
                                         ("gyro_invalid", "navigation stale: gyro"),
                                         ("unplugged", "link down: dvl (unplugged)")])
def test_navigation_faults_latch_failsafe_and_the_operator_rearm_returns_to_servoing(runs, kind, reason):
    s = runs[kind]
    seq = modes_in(s, T0, 75.0)
    # a stale gyro first invalidates the estimate (0.5 s: LOST WALL), then is stale (1 s)
    assert seq in (["SERVOING", "FAILSAFE", "SEARCHING", "SERVOING"],
                   ["SERVOING", "LOST WALL", "FAILSAFE", "SEARCHING", "SERVOING"]), seq
    t_fs = next(t for t, m, _ in s["mode_changes"] if m == "FAILSAFE")
    assert T0 < t_fs <= T0 + 1.6                          # 1 s stale / 0.5 s down, + polling
    assert reason_of(s, "FAILSAFE", T0).startswith(reason)
    assert s["faults"]["rearms"] == 1
    t_arm = next(t for t, m, _ in s["mode_changes"] if m == "SEARCHING" and t > t_fs)
    assert t_arm == pytest.approx(T0 + 5.0 + 2.0, abs=0.05)   # cleared + rearm_after_s


@pytest.mark.parametrize("kind", ["depth_spikes", "serial_garbage", "thruster", "current_surge",
                                  "command_flood", "console_disconnect"])
def test_faults_the_loop_rides_out_never_leave_the_wall_modes(runs, kind):
    s = runs[kind]
    assert set(modes_in(s, T0, 75.0)) <= {"SERVOING", "TOO NEAR"}, s["mode_changes"]


def test_serial_garbage_reaches_the_engine_through_the_real_decoder(runs):
    st = runs["serial_garbage"]["faults"]
    assert st["decode_errors"] > 100 and st["samples_altered"] > 100


def test_command_flood_is_held_to_the_budget_and_refused_or_rate_limited(runs):
    st = runs["command_flood"]["faults"]
    # 35 000 Hz for 20 s, 700 a 50 Hz tick (the rate's fraction carried between ticks)
    assert abs(st["commands_sent"] - 35000 * 20) <= 1
    # 32 a tick at most (CommandBudget.max_commands), the backlog (4 clients x QUEUE_LIMIT)
    # drained after the flood at the same pace
    served = st["commands_handled"] + st["commands_refused"] + st["commands_rate_limited"]
    assert st["commands_waiting_max"] <= 4 * QUEUE_LIMIT
    assert served <= 32 * 50 * 20 + 4 * QUEUE_LIMIT
    assert st["commands_lost_queue_full"] > 0.9 * st["commands_sent"]
    # every message sent was served or lost to a full queue, none twice (the backlog drained
    # before the run's end; a tick's messages past full queues are counted lost at once)
    assert st["commands_sent"] == served + st["commands_lost_queue_full"]
    assert st["commands_rate_limited"] > 0 and st["commands_refused"] > 0
    # the flood's x_d inside the standoff was refused: the setpoint never moved
    assert runs["command_flood"]["ex_max_m"] < 0.2


def test_console_disconnect_holds_the_scheduled_change_until_it_reconnects(runs):
    s = runs["console_disconnect"]
    assert s["x_d_changed_s"] == pytest.approx(T0 + 10.0, abs=0.03)


def test_bad_fault_tables_are_refused_naming_the_fault_and_key():
    cases = [('kind = "meteor"\nstart_s = 1\nduration_s = 1', "kind: 'meteor' is not one of"),
             ('kind = "unplugged"\nstart_s = 1\nduration_s = 1\ndevice = "radio"', "device: 'radio' is not one of"),
             ('kind = "thruster"\nstart_s = 1\nduration_s = 1\naxis = "X"\ngain = 2.0', "gain: 2"),
             ('kind = "sonar_blackout"\nstart_s = 1\nduration_s = "5"', "duration_s: '5' is not a number"),
             ('kind = "sonar_blackout"\nstart_s = 500\nduration_s = 1', "start_s: 500"),
             ('kind = "sonar_blackout"\nstart_s = 1\nduration_s = 1\nlevel = 3', "level: unknown key")]
    for body, msg in cases:
        with pytest.raises(ScenarioError, match=r"f\.toml: \[faults #1\] " + msg):
            parse_scenario(BASE + "\n[[faults]]\n" + body + "\n", "f", "f.toml")


def test_a_fault_written_as_toml_reads_back_the_same():
    (f,) = parse_faults([{"kind": "thruster", "start_s": 3.0, "duration_s": 2.0, "axis": "N",
                          "mode": "stuck", "rearm_after_s": 1.0}], 75.0)
    sc = parse_scenario(BASE + "\n" + f.as_toml() + "\n", "t", "t")
    assert sc.faults == (f,)


def test_depth_spikes_of_1m_are_refused_and_depth_error_stays_under_1cm(runs):
    # the fusion's depth gate (core.fusion): without it the same run held 10.4 cm of error
    s = runs["depth_spikes"]
    assert s["ez_max_m"] < 0.01, s["ez_max_m"]


def test_which_faults_are_on_is_each_faults_window_at_any_time_in_any_order_edges_included():
    """The injector remembers which faults are on between two faults' edges: asked at every
    edge, just before it and between, forwards, backwards and shuffled, it answers as each
    fault's own [start, start + duration) does."""
    import numpy as np

    from sim.faults import FaultInjector
    tables = [{"kind": "unplugged", "start_s": 10.0, "duration_s": 5.0, "device": "dvl"},
              {"kind": "unplugged", "start_s": 12.5, "duration_s": 0.25, "device": "gyro"},
              {"kind": "console_disconnect", "start_s": 15.0, "duration_s": 3.0},
              {"kind": "unplugged", "start_s": 14.0, "duration_s": 6.0, "device": "dvl"}]
    faults = parse_faults(tables, 60.0)
    edges = sorted({e for f in faults for e in (f.start_s, f.end_s)})
    times = [0.0, 60.0] + [float(x) for e in edges for x in (e, np.nextafter(e, -np.inf), e + 0.1)]
    rng = np.random.default_rng(3)
    for order in (sorted(times), sorted(times, reverse=True), [times[i] for i in rng.permutation(len(times))]):
        inj = FaultInjector(faults, np.random.default_rng(0))
        for t in order:
            for dev in ("dvl", "gyro", "depth"):
                want = any(f.kind == "unplugged" and f.params["device"] == dev and f.start_s <= t < f.end_s
                           for f in faults)
                assert inj.disconnected(dev, t) is want, (dev, t)
            assert inj.commands_blocked(t) is (15.0 <= t < 18.0), t


def test_a_sample_passes_a_fault_of_another_device_as_it_is_and_one_of_its_own_judged_as_before():
    """The injector judges a sample in full only while a fault that can drop or alter its type
    is on: under each kind of sample fault, a batch of every type of sample, inside the
    window and outside, comes out as judging every sample in full gives it (the same samples,
    the same draws from the outliers stream, the same counters)."""
    import numpy as np

    from core.messages import AttitudeSample, DepthSample, DvlSample, GyroSample, SonarDetection
    from sim.faults import SAMPLE_KINDS, FaultInjector
    keys = {"unplugged": {"device": "depth"}, "depth_spikes": {"probability": 0.6, "magnitude_m": 1.0},
            "serial_garbage": {"bytes_per_s": 2000.0, "flip_probability": 0.01},
            "clutter_storm": {"blobs": 40, "size_m": 1.0}}
    for kind in sorted(SAMPLE_KINDS):
        faults = parse_faults([{"kind": kind, "start_s": 1.0, "duration_s": 1.0, **keys.get(kind, {})}], 10.0)
        batch = [smp for t in np.arange(0.5, 2.5, 0.01).tolist()
                 for smp in (DvlSample(t, 0.1, 0.0, 0.0, altitude=3.0), GyroSample(t, 0.02),
                             AttitudeSample(t, 0.0, 0.0, 0.1), DepthSample(t, 1.0),
                             SonarDetection(t=t, x=2.0, psi=0.0, points=200, inliers=180))]
        inj, ref = (FaultInjector(faults, np.random.default_rng(5)) for _ in range(2))
        got = inj.filter(batch)
        want = [x for smp in batch for x in ref._one(smp)]   # every sample judged in full
        # (a SonarDetection compares by identity: compared by its fields' repr)
        assert list(map(repr, got)) == list(map(repr, want)) and inj.stats == ref.stats, kind
        assert inj.rng.random() == ref.rng.random(), kind
        assert list(map(repr, got)) != list(map(repr, batch)), f"{kind}: the fault changed nothing"


class _RecordingSimulatorStandIn:
    """A recording stand-in for the simulator (FaultInjector.before_step's side of it): the
    world's current, and every set_current / set_thruster_fault call with its time."""

    def __init__(self, current):
        from types import SimpleNamespace
        self.world = SimpleNamespace(current=current)
        self.t = 0.0
        self.calls: list = []

    def set_current(self, current_ned=None) -> None:
        self.calls.append(("set_current", self.t, None if current_ned is None else current_ned.tolist()))

    def set_thruster_fault(self, *args) -> None:
        self.calls.append(("set_thruster_fault", self.t, args))


def test_current_surges_set_the_current_at_each_start_again_for_an_adjacent_one_and_clear_it_at_the_end():
    """Stepped at 50 Hz through a surge, a distinct surge starting where it ends, a gap and a
    third surge, before_step sets the simulator's current (the world's plus each surge's speed
    towards its direction) at each surge's start, again where the adjacent one takes over,
    clears it (None: back to the world's) at each end, and calls nothing between."""
    import math

    import numpy as np

    from sim.faults import FaultInjector
    from sim.world import Current
    faults = parse_faults([
        {"kind": "current_surge", "start_s": 10.0, "duration_s": 5.0, "speed_mps": 0.2, "direction_deg": 0.0},
        {"kind": "current_surge", "start_s": 15.0, "duration_s": 5.0, "speed_mps": 0.5, "direction_deg": 90.0},
        {"kind": "current_surge", "start_s": 30.0, "duration_s": 5.0, "speed_mps": 0.3, "direction_deg": 180.0}],
        60.0)
    base = Current(0.1, 45.0)
    sim = _RecordingSimulatorStandIn(base)
    inj = FaultInjector(faults, np.random.default_rng(0))
    for k in range(40 * 50):
        sim.t = k / 50
        inj.before_step(sim, sim.t)
    b = 0.1 * math.sqrt(0.5)

    def with_surge(speed, deg):
        a = math.radians(deg)
        return pytest.approx([b + speed * math.cos(a), b + speed * math.sin(a), 0.0], abs=1e-12)
    # (no thruster fault: the thrusters' cleared once, at the first step)
    assert sim.calls[0] == ("set_thruster_fault", 0.0, ())
    got = sim.calls[1:]
    assert [(name, t) for name, t, _ in got] == [("set_current", t) for t in (10.0, 15.0, 20.0, 30.0, 35.0)]
    assert [v for _, _, v in got] == [with_surge(0.2, 0.0), with_surge(0.5, 90.0), None,
                                      with_surge(0.3, 180.0), None]
