"""Simulator (sim/simulator.py) and SimLink (sim/link.py): commands, clock, truth, determinism."""
from __future__ import annotations

import math

import numpy as np
import pytest

from core.link import Link
from core.messages import SonarFrame
from sim.link import SimLink
from sim.params import DEFAULT_PARAMS
from sim.simulator import RNG_STREAMS, Simulator
from sim.waves import JonswapSea, medium
from sim.world import Current, Wall, World

WALL_WORLD = World((Wall((3.0, 0.0), 0.0),), 4.0)
ETA0 = np.array([0.0, 0.0, 0.75, 0.0, 0.0, 0.0])


def _bare(world=WALL_WORLD, **kw) -> Simulator:
    """A simulator without sensors or sonar: dynamics, command path and clock only."""
    return Simulator(DEFAULT_PARAMS, world, ETA0, np.zeros(6), 1, sensors_config=False,
                     sonar_config=False, **kw)


def test_disarmed_simulator_applies_zero_thrust_whatever_it_is_sent():
    s = _bare()
    assert not s.armed
    s.set_tau([40.0, 20.0, 40.0, 8.0])
    s.step(200)
    assert np.all(s.tau_command == 0.0) and np.all(s.thrust == 0.0)
    assert np.abs(s.eta - ETA0).max() < 1e-12


def test_disarm_cuts_thrust_at_once_even_with_lag():
    s = _bare()
    s.arm()
    s.set_tau([30.0, 0, 0, 4.0])
    s.step(100)
    assert s.thrust[0] == pytest.approx(30.0 * (1 - math.exp(-1.0 / 0.15)), rel=1e-6)
    s.disarm()
    assert np.all(s.thrust == 0.0) and np.all(s.tau_command == 0.0)
    u = s.nu[0]
    s.step(50)
    assert s.nu[0] < u  # coasting down under drag only
    s.arm()
    s.step(10)
    assert np.all(s.thrust == 0.0)  # re-arming does not resurrect the old command


def test_command_saturated_per_axis_to_tau_max_before_integration():
    s = _bare(thruster_lag=False)
    s.arm()
    s.set_tau([100.0, -25.0, 10.0, -9.0])
    assert np.allclose(s.tau_command, [40.0, -20.0, 10.0, -8.0])
    assert list(s.saturated) == [True, True, False, True]
    s.step(1)
    # the integrated force is the saturated one: first-step surge acceleration 40 N / 52 kg
    assert s.nu[0] / s.dt == pytest.approx(40.0 / 52.0, rel=0.02)


def test_terminal_surge_at_tau_max_is_0p72_m_s():
    s = _bare(world=World((), 4.0))
    s.arm()
    s.set_tau([400.0, 0, 0, 0])
    s.step(6000)
    assert s.nu[0] == pytest.approx(0.72, abs=0.005)


def test_bad_command_is_rejected_and_previous_command_kept():
    s = _bare()
    s.arm()
    s.set_tau([10.0, 0, 0, 0])
    with pytest.raises(ValueError, match="tau"):
        s.set_tau([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="non-finite"):
        s.set_tau([1.0, float("nan"), 0, 0])
    assert np.allclose(s.tau_command, [10.0, 0, 0, 0])


def test_a_float64_command_with_a_nan_or_infinity_is_rejected_and_the_thrust_kept_bounded():
    """The engine's own command type (float64, shape (4,)) takes the fast path: a NaN or an
    infinity on any axis is still refused (the held command and the produced thrust target
    unchanged), a finite command beyond tau_max still clipped per axis, through a current."""
    s = _bare(world=World((), 4.0, current=Current(0.3, 45.0)))
    s.arm()
    s.set_tau(np.array([10.0, -5.0, 2.0, 1.0]))
    held, target = s.tau_command, s.thrust_target
    for bad in (math.nan, math.inf, -math.inf):
        for axis in range(4):
            tau = np.array([10.0, -5.0, 2.0, 1.0])
            tau[axis] = bad
            with pytest.raises(ValueError, match="non-finite"):
                s.set_tau(tau)
            assert s.tau_command.tolist() == held.tolist()
            assert s.thrust_target.tolist() == target.tolist()
    tau_max = np.asarray(s.params["tau_max"], float)
    s.set_tau(np.array([1e6, -1e6, 0.5, -1e6]))
    assert s.tau_command.tolist() == [tau_max[0], -tau_max[1], 0.5, -tau_max[3]]
    assert s.saturated.tolist() == [True, True, False, True]
    s.step(10)
    assert np.all(np.isfinite(s.state))
    s.disarm()
    s.set_tau(np.array([50.0, 0.0, 0.0, 0.0]))
    assert s.tau_command.tolist() == [0.0] * 4 and s.thrust_target.tolist() == [0.0] * 4


def test_a_command_held_in_the_compiled_step_is_numpys_clip_and_the_run_of_one_shaped_at_once():
    """The lockstep's command waits in the simulator's array and is clipped and held in the
    compiled step (sim.simulator.clip_command_nb in step_ticks_nb): the held command and the
    saturation flags are numpy's np.clip of it and |tau| > tau_max (within, at and beyond each
    axis's bound, -0.0), read before or after the step; 400 steps in a current give
    the states and samples, bit for bit, of a simulator that clips and shapes every command at
    once in set_tau (the clip called from Python, Simulator._settle: a thruster fault of gain 1
    on every axis); a command refused keeps the one waiting;
    disarmed between a command and the step, zero thrust."""
    world = World((), 40.0, current=Current(0.3, 45.0))

    def sim() -> Simulator:
        return Simulator(DEFAULT_PARAMS, world, [0, 0, 10.0, 0, 0, 0], np.zeros(6), 4,
                         sonar_config=False)
    fast, shaped = sim(), sim()
    fast.arm(), shaped.arm()
    shaped.set_thruster_fault(gain=np.ones(4))          # every command shaped in set_tau
    tau_max = np.asarray(DEFAULT_PARAMS["tau_max"], float)
    rng = np.random.default_rng(7)
    for i in range(400):
        tau = rng.uniform(-0.3, 0.3, 4) * tau_max
        if i % 5 == 0:
            tau[i % 4] = (1.3 if i % 2 else -1.3) * tau_max[i % 4]   # beyond the bound
        if i % 7 == 0:
            tau[i % 4] = (1.0 if i % 2 else -1.0) * tau_max[i % 4]   # at the bound
        if i % 11 == 0:
            tau[(i + 1) % 4] = -0.0
        fast.set_tau(tau)
        shaped.set_tau(tau)
        if i % 3 == 0:                    # read before the step (the clip called from Python: _settle)
            assert fast.tau_command.tolist() == np.clip(tau, -tau_max, tau_max).tolist()
        fast.step(2)
        shaped.step(2)
        assert fast.tau_command.tolist() == np.clip(tau, -tau_max, tau_max).tolist()
        assert fast.saturated.tolist() == (np.abs(tau) > tau_max).tolist()
        assert fast.thrust_target.tolist() == shaped.thrust_target.tolist()
        assert np.array_equal(fast._model.x, shaped._model.x)
        assert [repr(x) for x in fast.drain()] == [repr(x) for x in shaped.drain()]
    held = fast.tau_command
    fast.set_tau(np.array([1.0, 2.0, 3.0, 4.0]))
    with pytest.raises(ValueError, match="non-finite"):
        fast.set_tau(np.array([1.0, math.nan, 3.0, 4.0]))
    fast.step(2)
    assert fast.tau_command.tolist() == [1.0, 2.0, 3.0, 4.0] != held.tolist()
    fast.set_tau(np.array([50.0, 10.0, 5.0, 2.0]))
    fast.disarm()                                        # between the command and the step
    fast.step(2)
    assert fast.tau_command.tolist() == [0.0] * 4 and fast.thrust_target.tolist() == [0.0] * 4
    assert fast.thrust.tolist() == [0.0] * 4
    fast.set_tau(np.array([50.0, 10.0, 5.0, 2.0]))      # sent while disarmed, then armed
    fast.arm()
    fast.step(2)
    assert fast.thrust_target.tolist() == [0.0] * 4 and fast.thrust.tolist() == [0.0] * 4


def test_clock_is_integer_ms_ticks():
    s = _bare(dt=0.02)
    s.step(50_000)
    assert s.k == 50_000 and s.t == 1000.0
    with pytest.raises(ValueError, match="whole number"):
        _bare(dt=0.0125)


def test_wall_truth_is_measured_at_the_sonar_lever_arm():
    s = _bare(world=World((Wall((3.0, 0.0), 0.0),), 4.0))
    tr = s.wall_truth()
    assert tr.x == pytest.approx(3.0 - 0.35) and tr.psi == pytest.approx(0.0)
    eta0 = np.array([0.0, 0.0, 0.75, 0.0, 0.0, math.radians(20.0)])
    s2 = Simulator(DEFAULT_PARAMS, World((Wall((3.0, 0.0), 0.0),), 4.0), eta0, np.zeros(6), 1,
                   sensors_config=False, sonar_config=False)
    tr2 = s2.wall_truth()
    assert tr2.x == pytest.approx(3.0 - 0.35 * math.cos(math.radians(20.0)))
    assert math.degrees(tr2.psi) == pytest.approx(20.0)
    assert _bare(world=World((Wall((-3.0, 0.0), 180.0),), 4.0)).wall_truth() is None


def test_nu_dot_matches_finite_difference_of_nu():
    s = _bare(thruster_lag=False)
    s.arm()
    s.set_tau([20.0, 5.0, -3.0, 1.0])
    s.step(30)
    a = s.nu_dot
    nu0 = s.nu
    s.step(1)
    assert np.allclose((s.nu - nu0) / s.dt, a, rtol=0.02, atol=1e-4)


def test_current_in_the_world_carries_the_vehicle():
    s = _bare(world=World((), 4.0, Current(0.2, 90.0)))
    s.step(6000)
    assert s.eta[1] > 9.0 and abs(s.eta[0]) < 0.05


def test_random_streams_spawned_in_documented_order():
    s = _bare()
    assert RNG_STREAMS == ("waves", "sonar", "navigation", "scatter", "outliers")
    ref = np.random.SeedSequence(1).spawn(5)
    for name, ss in zip(RNG_STREAMS, ref):
        assert s.rng(name).random() == np.random.default_rng(ss).random()
    with pytest.raises(ValueError, match="bogus"):
        s.rng("bogus")


def test_jonswap_world_is_deterministic_per_seed_and_differs_between_seeds():
    world = World((Wall((3.0, 0.0), 0.0),), 4.0, waves=JonswapSea(0.15, 1.5))
    runs = []
    for seed in (5, 5, 6):
        s = Simulator(DEFAULT_PARAMS, world, ETA0, np.zeros(6), seed, sensors_config=False,
                      sonar_config=False)
        s.step(1000)
        runs.append(np.concatenate([s.eta, s.nu]))
    assert np.array_equal(runs[0], runs[1])
    assert np.abs(runs[0] - runs[2]).max() > 1e-4


def test_medium_waves_move_a_station_keeping_vehicle_by_the_orbit():
    s = _bare(world=World((Wall((3.0, 0.0), 0.0),), 4.0, waves=medium()), thruster_lag=False)
    xs = []
    for _ in range(3000):
        s.step()
        xs.append(s.eta[0])
    xs = np.array(xs[1000:])
    assert 0.015 < (xs.max() - xs.min()) / 2 < 0.03  # orbit radius 0.0196 m


# ---------------------------------------------------------------- SimLink
def test_simlink_is_a_link_and_advances_whole_ticks():
    s = _bare()
    link = SimLink(s)
    assert isinstance(link, Link)
    link.advance(0.1)
    assert s.k == 10 and link.now() == pytest.approx(0.1)
    with pytest.raises(ValueError, match="whole number"):
        link.advance(0.015)
    with pytest.raises(ValueError, match="dt"):
        link.advance(-1.0)


def test_simlink_disarmed_means_zero_thrust_and_close_disarms():
    s = _bare()
    link = SimLink(s)
    link.send_tau(np.array([20.0, 0, 0, 0]))
    link.advance(1.0)
    assert not link.armed and np.abs(s.nu).max() == 0.0
    link.arm()
    link.send_tau(np.array([20.0, 0, 0, 0]))
    link.advance(1.0)
    assert link.armed and s.nu[0] > 0.1
    link.close()
    assert not s.armed and np.all(s.thrust == 0)
    assert all(not h.connected for h in link.health().values())


def test_simlink_thruster_health_tracks_command_rate_and_staleness():
    link = SimLink(_bare())
    link.arm()
    for _ in range(30):
        link.send_tau(np.zeros(4))
        link.advance(0.1)
    h = link.health()["thrusters"]
    assert h.rate_hz == pytest.approx(10.0, rel=1e-6) and not h.stale
    link.advance(1.5)
    h = link.health()["thrusters"]
    assert h.stale and h.age_s == pytest.approx(1.6)
    assert link.health()["dvl"].age_s == math.inf


# ---------------------------------------------------------------- with the sonar renderer
def test_sonar_frames_arrive_after_latency_stamped_with_capture_time():
    sonar = pytest.importorskip("sim.sonar")
    s = Simulator(DEFAULT_PARAMS, WALL_WORLD, ETA0, np.zeros(6), 3, sensors_config=False,
                  sonar_config=sonar.SonarConfig(rate_hz=2.0, latency_s=0.2))
    link = SimLink(s)
    arrivals = []
    for _ in range(30):  # 3 s in 0.1 s control periods
        link.advance(0.1)
        for f in link.poll():
            if isinstance(f, SonarFrame):
                arrivals.append((link.now(), f))
    caps = [f.t for _, f in arrivals]
    assert caps == pytest.approx([0.0, 0.5, 1.0, 1.5, 2.0, 2.5])
    for t_arr, f in arrivals:
        assert t_arr == pytest.approx(f.t + 0.2)
        assert f.truth.x == pytest.approx(3.0 - 0.35, abs=1e-6)  # at rest, facing the wall
    assert link.health()["sonar"].rate_hz == pytest.approx(2.0)


def test_sonar_images_deterministic_for_a_seed():
    pytest.importorskip("sim.sonar")
    imgs = []
    for seed in (9, 9, 10):
        s = Simulator(DEFAULT_PARAMS, WALL_WORLD, ETA0, np.zeros(6), seed, sensors_config=False)
        s.step(60)
        frames = [f for f in s.drain() if isinstance(f, SonarFrame)]
        imgs.append(np.stack([f.image for f in frames]))
    assert np.array_equal(imgs[0], imgs[1])
    assert not np.array_equal(imgs[0], imgs[2])


# ---------------------------------------------------------------- with the sensor suite
def test_sensor_samples_flow_through_simlink_at_their_rates():
    sensors = pytest.importorskip("sim.sensors")
    from core.messages import AttitudeSample, DepthSample, DvlSample, GyroSample
    s = Simulator(DEFAULT_PARAMS, WALL_WORLD, ETA0, np.zeros(6), 4,
                  sensors_config=sensors.SensorConfig(), sonar_config=False)
    link = SimLink(s)
    got = []
    for _ in range(30):
        link.advance(0.1)
        got.extend(link.poll())
    by = {c: [x for x in got if isinstance(x, c)] for c in (DvlSample, GyroSample, AttitudeSample, DepthSample)}
    cfg = s.sensors.config
    for cls, rate in ((DvlSample, cfg.dvl_rate_hz), (GyroSample, cfg.gyro_rate_hz),
                      (AttitudeSample, cfg.attitude_rate_hz), (DepthSample, cfg.depth_rate_hz)):
        ts = np.array([x.t for x in by[cls]])
        assert np.all(np.diff(ts) > 0) and ts[-1] <= 3.0 + 1e-9
        assert np.allclose(np.diff(ts), 1.0 / rate)  # stamped on the measurement grid
    h = link.health()
    assert h["gyro"].rate_hz == pytest.approx(cfg.gyro_rate_hz, rel=1e-6)
    assert h["dvl"].rate_hz == pytest.approx(cfg.dvl_rate_hz, rel=1e-6)
    assert not any(h[d].stale for d in ("dvl", "gyro", "attitude", "depth"))
    # depth at rest reads the true 0.75 m within its noise
    z = np.array([x.z for x in by[DepthSample]])
    assert abs(z.mean() - 0.75) < 0.005


def test_full_simulator_is_deterministic_for_a_seed():
    pytest.importorskip("sim.sensors")
    pytest.importorskip("sim.sonar")
    world = World((Wall((3.0, 0.0), 0.0),), 4.0, waves=JonswapSea(0.15, 1.5))

    def run(seed):
        s = Simulator(DEFAULT_PARAMS, world, ETA0, np.zeros(6), seed)
        s.arm()
        s.set_tau([5.0, 1.0, 0.0, 0.5])
        s.step(120)
        out = []
        for x in s.drain():
            if isinstance(x, SonarFrame):
                out.append(("sonar", x.t, x.image.tobytes()))
            else:
                out.append(repr(x))
        return out, s.eta.tobytes()

    a, b, c = run(21), run(21), run(22)
    assert a == b
    assert a != c


def test_sonar_truth_is_the_pose_at_capture_not_at_delivery():
    sonar = pytest.importorskip("sim.sonar")
    s = Simulator(DEFAULT_PARAMS, WALL_WORLD, ETA0, np.array([0.3, 0, 0, 0, 0, 0]), 2,
                  sensors_config=False, sonar_config=sonar.SonarConfig(rate_hz=2.0, latency_s=0.3),
                  thruster_lag=False)
    truth_at = {}
    frames = []
    for _ in range(150):
        s.step()
        truth_at[round(s.t, 3)] = s.wall_truth().x
        frames += [f for f in s.drain() if isinstance(f, SonarFrame)]
    assert [round(f.t, 3) for f in frames] == [0.0, 0.5, 1.0]
    for f in frames[1:]:
        assert f.truth.x == pytest.approx(truth_at[round(f.t, 3)], abs=1e-9)
        assert f.truth.x - truth_at[round(f.t + 0.3, 3)] > 0.02  # it moved on since capture


def test_wave_depth_differing_from_floor_depth_is_warned():
    world = World((Wall((3.0, 0.0), 0.0),), 10.0, waves=medium())  # medium(): 4 m water
    with pytest.warns(UserWarning, match="depth 4 m but world.floor_depth is 10 m"):
        Simulator(DEFAULT_PARAMS, world, ETA0, np.zeros(6), 1, sensors_config=False, sonar_config=False)


def test_thruster_shape_deadband_reverse_ratio_and_gain():
    from sim.simulator import ThrusterShape
    shape = ThrusterShape(gain=(0.8, 1.0, 1.0, 1.2), deadband=(0.05, 0.05, 0.0, 0.0),
                          reverse_ratio=(1.3, 1.0, 1.0, 1.0))
    s = Simulator(DEFAULT_PARAMS, WALL_WORLD, ETA0, np.zeros(6), 1, sensors_config=False,
                  sonar_config=False, thrusters=shape)
    s.arm()
    s.set_tau([-13.0, 0.9, 5.0, 100.0])  # Y inside the 5 % deadband (1 N), N saturates at 8
    assert np.allclose(s.tau_command, [-13.0, 0.9, 5.0, 8.0])
    assert np.allclose(s.thrust_target, [-13.0 / 1.3 * 0.8, 0.0, 5.0, 9.6])
    s.step(300)  # 3 s = 20 lag time constants
    assert np.allclose(s.thrust, s.thrust_target, rtol=1e-6)
    with pytest.raises(ValueError, match="deadband"):
        ThrusterShape(deadband=(0.6, 0, 0, 0))
    with pytest.raises(ValueError, match="reverse_ratio"):
        ThrusterShape(reverse_ratio=(0.5, 1, 1, 1))


@pytest.mark.parametrize("kw, word", [
    (dict(eta0=np.zeros(5)), "eta0: expected 6"),
    (dict(nu0=[0, 0, float("inf"), 0, 0, 0]), "nu0: contains non-finite"),
    (dict(seed=-1), "seed"),
    (dict(params={"Zww": -3.0}), "Zww"),
    (dict(world="tank"), "world"),
    (dict(dt=0.0), "dt"),
])
def test_simulator_construction_rejects_bad_input_by_name(kw, word):
    args = dict(params=DEFAULT_PARAMS, world=WALL_WORLD, eta0=ETA0, nu0=np.zeros(6), seed=1,
                sensors_config=False, sonar_config=False)
    args.update(kw)
    with pytest.raises(ValueError, match=word):
        Simulator(**args)
    with pytest.raises(ValueError, match="Simulator"):
        SimLink("not a simulator")


def test_simulator_whose_sonar_cannot_be_imported_raises_instead_of_building_without_one(monkeypatch):
    import sys
    monkeypatch.setitem(sys.modules, "sim.sonar", None)  # import sim.sonar -> ImportError
    with pytest.raises(ImportError, match=r"cannot build its sonar: sim.sonar failed to import .*"
                                          r"pass sonar_config=False"):
        Simulator(DEFAULT_PARAMS, WALL_WORLD, ETA0, np.zeros(6), 1, sensors_config=False)
    s = Simulator(DEFAULT_PARAMS, WALL_WORLD, ETA0, np.zeros(6), 1, sensors_config=False,
                  sonar_config=False)  # asked for no sonar: still fine
    assert s.sonar is None
