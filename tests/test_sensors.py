"""Navigation-sensor models (sim/sensors.py): rates, stamps, noise, bias, dropout, config."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from core.messages import AttitudeSample, DepthSample, DvlSample, GyroSample
from sim.sensors import EARTH_RATE, SensorConfig, SensorSuite
from sim.world import World

WORLD = World(floor_depth=4.0)
ETA0 = np.array([1.0, 2.0, 0.75, 0.0, 0.0, 0.3])


def run(suite: SensorSuite, seconds: float, dt_ms: int = 20, eta=ETA0, nu=np.zeros(6),
        world: World = WORLD, t0_ms: int = 0):
    """Call the suite every physics tick from t0 to t0 + seconds inclusive; all samples."""
    out = []
    for k in range(int(round(seconds * 1000 / dt_ms)) + 1):
        t = (t0_ms + k * dt_ms) / 1000.0
        e = eta(t) if callable(eta) else eta
        n = nu(t) if callable(nu) else nu
        out.extend(suite.sample(t, e, n, world))
    return out


def of(samples, kind):
    return [s for s in samples if isinstance(s, kind)]


# ------------------------------------------------------------------ rates and stamps
@pytest.mark.parametrize("dt_ms", [10, 20, 50])
def test_rates_over_10s_are_exact_whatever_the_physics_step(dt_ms):
    s = run(SensorSuite(None, np.random.default_rng(0)), 10.0, dt_ms)
    counts = {k.__name__: len(of(s, k)) for k in (DvlSample, GyroSample, AttitudeSample, DepthSample)}
    assert counts == {"DvlSample": 51, "GyroSample": 1001, "AttitudeSample": 201, "DepthSample": 101}


def test_stamps_are_on_the_integer_ms_grid_without_drift():
    s = run(SensorSuite(None, np.random.default_rng(1)), 100.0, 20)
    gyro_t = np.array([g.t for g in of(s, GyroSample)])
    assert gyro_t.size == 10001
    assert np.array_equal(np.round(gyro_t * 1000).astype(int), np.arange(10001) * 10)
    assert gyro_t[-1] == 100.0
    dvl_t = [d.t for d in of(s, DvlSample)]
    assert dvl_t[-1] == 100.0 and dvl_t[1] == 0.2
    ts = [x.t for x in s]
    assert ts == sorted(ts)     # oldest first


def test_first_call_off_grid_waits_for_the_next_multiple():
    suite = SensorSuite(None, np.random.default_rng(2))
    first = suite.sample(0.013, ETA0, np.zeros(6), WORLD)
    assert first == []
    nxt = suite.sample(0.020, ETA0, np.zeros(6), WORLD)
    # 10 ms lies before the first call (no state known then): the gyro starts at 20 ms
    assert [type(x).__name__ for x in nxt] == ["GyroSample"]
    assert [x.t for x in nxt] == [0.02]
    later = suite.sample(0.060, ETA0, np.zeros(6), WORLD)
    assert [x.t for x in of(later, GyroSample)] == [0.03, 0.04, 0.05, 0.06]


def test_rate_zero_switches_a_sensor_off():
    cfg = SensorConfig(dvl_rate_hz=0.0, attitude_rate_hz=0.0)
    s = run(SensorSuite(cfg, np.random.default_rng(3)), 2.0)
    assert of(s, DvlSample) == [] and of(s, AttitudeSample) == []
    assert len(of(s, GyroSample)) == 201


def test_substepped_samples_interpolate_the_state():
    # yaw turning at 0.2 rad/s, heave descending at 0.1 m/s; physics at 50 ms, gyro at 10 ms
    cfg = SensorConfig(attitude_sigma_yaw=0.0, depth_sigma=0.0, gyro_sigma=0.0, gyro_bias_sd=0.0,
                       gyro_bias_walk=0.0, attitude_rate_hz=100.0, depth_rate_hz=100.0)
    eta = lambda t: np.array([0.0, 0.0, 0.5 + 0.1 * t, 0.0, 0.0, 0.2 * t])      # noqa: E731
    nu = lambda t: np.array([0.0, 0.0, 0.1, 0.0, 0.0, 0.05 * t])                # noqa: E731
    s = run(SensorSuite(cfg, np.random.default_rng(4)), 1.0, 50, eta=eta, nu=nu)
    att = of(s, AttitudeSample)
    assert len(att) == 101
    assert np.allclose([a.psi for a in att], [0.2 * a.t for a in att], atol=1e-12)
    dep = of(s, DepthSample)
    assert np.allclose([d.z for d in dep], [0.5 + 0.1 * d.t for d in dep], atol=1e-12)
    gy = of(s, GyroSample)
    # R mode: the rate averaged over the previous 10 ms = r at t - 5 ms for a ramp
    assert gy[0].r == 0.0
    assert np.allclose([g.r for g in gy[1:]], [0.05 * (g.t - 0.005) for g in gy[1:]], atol=1e-12)


def test_yaw_interpolation_wraps_across_pi():
    cfg = SensorConfig(attitude_sigma_yaw=0.0, attitude_rate_hz=100.0)
    suite = SensorSuite(cfg, np.random.default_rng(5))
    suite.sample(0.0, np.array([0, 0, 1, 0, 0, math.pi - 0.01]), np.zeros(6), WORLD)
    out = of(suite.sample(0.02, np.array([0, 0, 1, 0, 0, -math.pi + 0.01]), np.zeros(6), WORLD),
             AttitudeSample)
    assert [a.t for a in out] == [0.01, 0.02]
    assert abs(abs(out[0].psi) - math.pi) < 1e-9        # half way: at +-pi, not through 0


# ------------------------------------------------------------------ noise
def test_noise_standard_deviations_match_the_config():
    cfg = SensorConfig(gyro_bias_walk=0.0)
    nu = np.array([0.2, -0.05, 0.01, 0.0, 0.0, 0.0])
    s = run(SensorSuite(cfg, np.random.default_rng(6)), 60.0, 20, nu=nu)
    dvl = np.array([[d.u, d.v, d.w] for d in of(s, DvlSample)]) - nu[:3]
    assert dvl.shape == (301, 3)
    assert np.std(dvl) == pytest.approx(cfg.dvl_sigma, rel=0.12)
    gy = np.array([g.r for g in of(s, GyroSample)])
    assert np.std(gy) == pytest.approx(cfg.gyro_sigma, rel=0.05)
    att = np.array([[a.phi, a.theta, a.psi] for a in of(s, AttitudeSample)]) - ETA0[3:]
    assert np.std(att[:, :2]) == pytest.approx(cfg.attitude_sigma_rp, rel=0.06)
    assert np.std(att[:, 2]) == pytest.approx(cfg.attitude_sigma_yaw, rel=0.08)
    dep = np.array([d.z for d in of(s, DepthSample)]) - ETA0[2]
    assert np.std(dep) == pytest.approx(cfg.depth_sigma, rel=0.08)
    assert abs(dep.mean()) < 4 * cfg.depth_sigma / math.sqrt(dep.size)


def test_gyro_constant_bias_shows_in_the_mean():
    cfg = SensorConfig(gyro_bias=0.002, gyro_bias_sd=0.0, gyro_bias_walk=0.0)
    nu = np.array([0, 0, 0, 0, 0, 0.1])
    s = run(SensorSuite(cfg, np.random.default_rng(7)), 10.0, nu=nu)
    err = np.array([g.r for g in of(s, GyroSample)]) - 0.1
    assert err.mean() == pytest.approx(0.002, abs=4 * cfg.gyro_sigma / math.sqrt(err.size))


def test_gyro_turn_on_bias_differs_between_seeds_with_the_configured_spread():
    cfg = SensorConfig(gyro_bias_sd=1e-3)
    biases = [SensorSuite(cfg, np.random.default_rng(seed)).gyro_bias for seed in range(200)]
    assert np.std(biases) == pytest.approx(1e-3, rel=0.15)


def test_gyro_bias_random_walk_grows_as_sqrt_time():
    cfg = SensorConfig(gyro_bias_sd=0.0, gyro_bias_walk=1e-3, gyro_sigma=0.0,
                       dvl_rate_hz=0, attitude_rate_hz=0, depth_rate_hz=0)
    finals = []
    for seed in range(40):
        suite = SensorSuite(cfg, np.random.default_rng(100 + seed))
        run(suite, 10.0, dt_ms=500)
        finals.append(suite.gyro_bias)
    assert np.std(finals) == pytest.approx(1e-3 * math.sqrt(10.0), rel=0.3)


def test_gyro_sees_earth_rate_at_the_site_latitude():
    cfg = SensorConfig(latitude_deg=55.9, gyro_bias_sd=0.0, gyro_bias_walk=0.0)
    s = run(SensorSuite(cfg, np.random.default_rng(8)), 10.0)
    mean = np.mean([g.r for g in of(s, GyroSample)])
    assert mean == pytest.approx(-EARTH_RATE * math.sin(math.radians(55.9)), abs=2e-5)


# ------------------------------------------------------------------ DVL
def test_dvl_measures_the_velocity_of_its_mounting_point():
    cfg = SensorConfig(dvl_sigma=0.0, dvl_mount=(0.3, 0.0, 0.1))
    nu = np.array([0.2, 0.0, 0.0, 0.0, 0.1, 0.5])     # q = 0.1, r = 0.5 rad/s
    d = of(run(SensorSuite(cfg, np.random.default_rng(9)), 0.0, nu=nu), DvlSample)[0]
    # omega x r = (q*0.1 - r*0, r*0.3 - p*0.1, p*0 - q*0.3)
    assert (d.u, d.v, d.w) == pytest.approx((0.21, 0.15, -0.03))
    assert d.valid and d.altitude == pytest.approx(4.0 - 0.75 - 0.1, abs=0.05)


def test_dvl_loses_bottom_lock_above_its_max_altitude():
    deep = World(floor_depth=120.0)
    s = of(run(SensorSuite(None, np.random.default_rng(10)), 2.0, world=deep), DvlSample)
    assert len(s) == 11 and not any(d.valid for d in s)
    assert all(math.isnan(d.u) and math.isnan(d.v) and math.isnan(d.w) for d in s)
    shallow = World(floor_depth=1.0)     # 0.25 m altitude: below the 0.5 m minimum
    assert not any(d.valid for d in of(run(SensorSuite(None, np.random.default_rng(10)), 1.0,
                                           world=shallow), DvlSample))


def test_dvl_dropout_probability_gives_invalid_samples_at_that_rate():
    cfg = SensorConfig(dvl_dropout=0.3)
    s = of(run(SensorSuite(cfg, np.random.default_rng(11)), 200.0, dt_ms=50), DvlSample)
    invalid = np.array([not d.valid for d in s])
    assert invalid.size == 1001
    assert invalid.mean() == pytest.approx(0.3, abs=0.045)
    assert all(math.isnan(d.u) for d, bad in zip(s, invalid) if bad)
    assert all(math.isfinite(d.u) for d, bad in zip(s, invalid) if not bad)


def test_depth_port_lever_arm_moves_with_pitch():
    cfg = SensorConfig(depth_sigma=0.0, depth_mount=(0.4, 0.0, 0.0))
    eta = np.array([0, 0, 1.0, 0, math.radians(10.0), 0])     # nose up 10 deg
    d = of(run(SensorSuite(cfg, np.random.default_rng(12)), 0.0, eta=eta), DepthSample)[0]
    assert d.z == pytest.approx(1.0 - 0.4 * math.sin(math.radians(10.0)))


# ------------------------------------------------------------------ determinism, streams
def test_same_seed_same_samples():
    a = run(SensorSuite(None, np.random.default_rng(13)), 3.0)
    b = run(SensorSuite(None, np.random.default_rng(13)), 3.0)
    assert a == b
    c = run(SensorSuite(None, np.random.default_rng(14)), 3.0)
    assert a != c


def test_each_sensor_has_its_own_stream_so_changing_one_leaves_the_others_alone():
    a = run(SensorSuite(SensorConfig(dvl_dropout=0.0), np.random.default_rng(15)), 5.0)
    b = run(SensorSuite(SensorConfig(dvl_dropout=0.5, dvl_sigma=0.01), np.random.default_rng(15)), 5.0)
    for kind in (GyroSample, AttitudeSample, DepthSample):
        assert of(a, kind) == of(b, kind)
    assert of(a, DvlSample) != of(b, DvlSample)
    # lost lock still consumes the DVL's draws: the valid pings of b match a's noise pattern
    c = run(SensorSuite(SensorConfig(), np.random.default_rng(15)), 5.0, world=World(floor_depth=200.0))
    d = run(SensorSuite(SensorConfig(), np.random.default_rng(15)), 5.0)
    assert of(c, GyroSample) == of(d, GyroSample)


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize("field, value", [
    ("dvl_rate_hz", -1.0), ("dvl_rate_hz", 3.0), ("gyro_rate_hz", 2000.0), ("gyro_sigma", -1e-4),
    ("dvl_dropout", 1.2), ("dvl_sigma", float("nan")), ("depth_sigma", "2 mm"),
    ("dvl_mount", (0.1, 0.2)), ("depth_mount", "abc"), ("latitude_deg", 91.0),
    ("dvl_max_altitude", 0.2), ("attitude_rate_hz", True), ("depth_wave_pressure", 1),
])
def test_bad_sensor_config_raises_value_error_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        SensorConfig(**{field: value})


def test_from_dict_rejects_unknown_keys_and_accepts_lists_for_mounts():
    with pytest.raises(ValueError, match="gyro_sigmaa"):
        SensorConfig.from_dict({"gyro_sigmaa": 1e-4})
    c = SensorConfig.from_dict({"dvl_mount": [0.1, 0.0, 0.2], "gyro_rate_hz": 50})
    assert c.dvl_mount == (0.1, 0.0, 0.2) and c.gyro_rate_hz == 50.0


def test_bad_state_or_time_is_rejected():
    suite = SensorSuite(None, np.random.default_rng(16))
    with pytest.raises(ValueError, match="eta"):
        suite.sample(0.0, np.zeros(5), np.zeros(6), WORLD)
    with pytest.raises(ValueError, match="nu"):
        suite.sample(0.0, ETA0, np.array([0, 0, 0, 0, 0, np.inf]), WORLD)
    suite.sample(1.0, ETA0, np.zeros(6), WORLD)
    with pytest.raises(ValueError, match="before the previous call"):
        suite.sample(0.5, ETA0, np.zeros(6), WORLD)
    with pytest.raises(ValueError, match="world"):
        suite.sample(2.0, ETA0, np.zeros(6), None)
    with pytest.raises(ValueError, match="rng"):
        SensorSuite(None, 3)


def test_depth_sees_wave_pressure_decaying_with_depth_when_enabled():
    from sim.waves import medium
    waves = medium()                                   # H 0.15 m, T 1.5 s
    comps = waves.realise(None)
    k, a = float(comps.k[0]), float(comps.amp[0])
    cfg = SensorConfig(depth_sigma=0.0, depth_wave_pressure=True)
    world = World(floor_depth=4.0, waves=waves)
    eta = np.array([0.0, 0.0, 0.75, 0.0, 0.0, 0.0])
    dep = np.array([d.z for d in of(run(SensorSuite(cfg, np.random.default_rng(20)), 3.0, eta=eta,
                                        world=world), DepthSample)]) - 0.75
    amp = (dep.max() - dep.min()) / 2.0
    expected = a * math.cosh(k * (4.0 - 0.75)) / math.cosh(k * 4.0)   # ~0.26 x 0.075 m
    assert amp == pytest.approx(expected, rel=0.05)
    off = of(run(SensorSuite(SensorConfig(depth_sigma=0.0), np.random.default_rng(20)), 3.0,
                 eta=eta, world=world), DepthSample)
    assert all(d.z == 0.75 for d in off)


def test_slot_made_samples_equal_the_dataclass_made_ones_and_stay_frozen():
    """What the sensors and the link's health make by their slots is the same as what the
    classes make: same type, fields, equality and hash, and still frozen."""
    import dataclasses

    from core.messages import LinkHealth, slot_maker
    nan = float("nan")
    cases = [(GyroSample, (1.25, -0.03, True)), (DepthSample, (0.5, 1.0)),
             (AttitudeSample, (2.0, 0.01, -0.02, 3.1)),
             (DvlSample, (3.0, 0.3, -0.1, 0.02, True, 7.5)),
             (LinkHealth, ("gyro", 100.0, 0.01, 2, False, True, ""))]
    for cls, values in cases:
        got, want = slot_maker(cls)(*values), cls(*values)
        assert type(got) is cls and got == want and hash(got) == hash(want)
        assert dataclasses.astuple(got) == values
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(got, dataclasses.fields(cls)[1].name, values[1])
    invalid = slot_maker(DvlSample)(3.0, nan, nan, nan, False, nan)
    assert not invalid.valid and math.isnan(invalid.altitude)


def test_slot_maker_refuses_a_class_that_checks_its_fields_or_is_not_frozen():
    """A class with __post_init__ (checks a maker would skip) or a mutable one gets no maker."""
    import dataclasses

    from core.messages import slot_maker

    @dataclasses.dataclass(frozen=True, slots=True)
    class Checked:
        x: float

        def __post_init__(self):
            if not self.x > 0:
                raise ValueError("x")

    @dataclasses.dataclass(slots=True)
    class Mutable:
        x: float

    for cls, word in ((Checked, "__post_init__"), (Mutable, "frozen")):
        with pytest.raises(TypeError, match=word):
            slot_maker(cls)


# ------------------------------------------------------------------ a step's ticks in one call
def _states(n: int, seed: int) -> np.ndarray:
    """n random true states (eta, nu) near ETA0, yaw anywhere, shape (n, 12)."""
    rng = np.random.default_rng(seed)
    x = np.empty((n, 12))
    x[:, 0:3] = ETA0[0:3] + rng.normal(0.0, 0.3, (n, 3))
    x[:, 3:5] = rng.normal(0.0, 0.2, (n, 2))
    x[:, 5] = rng.uniform(-math.pi, math.pi, n)
    x[:, 6:12] = rng.normal(0.0, 0.3, (n, 6))
    return x


@pytest.mark.parametrize("dt_ms, kw", [
    (10, {}),
    (20, {"latitude_deg": 55.9, "dvl_mount": (0.2, -0.1, 0.3), "depth_mount": (-0.3, 0.05, -0.1)}),
    (30, {"dvl_dropout": 0.3, "dvl_max_altitude": 3.4}),
    (10, {"gyro_rate_hz": 200.0, "attitude_rate_hz": 40.0, "depth_wave_pressure": True}),
])
def test_a_steps_ticks_sampled_in_one_call_give_one_call_a_ticks_samples(dt_ms, kw):
    """The simulator samples a step's ticks in one call (sample_ticks): the same samples, bit
    for bit and in the same order, as one call a tick, through sub-stepped sensors, mounts off
    CO, the Earth rate, lost bottom lock and the waves' dynamic head, across noise blocks."""
    from sim.waves import RegularWave
    world = World(floor_depth=4.0, waves=RegularWave(0.2, 3.0, 30.0, 4.0))
    cfg = SensorConfig(**kw)
    x = _states(700, 8)
    one, step = SensorSuite(cfg, np.random.default_rng(9)), SensorSuite(cfg, np.random.default_rng(9))
    expected, got, k = [], [], 1
    for i, s in enumerate(x):
        expected.append(one.sample((k + i) * dt_ms / 1000.0, s[0:6], s[6:12], world))
    for n in (1, 5, 2, 300, 3, 389):            # steps of several ticks, 700 in all
        got += step.sample_ticks(k, dt_ms, x[k - 1:k - 1 + n], world)
        # where each tick's samples end, as the simulator interleaves its sonar frames
        assert step.tick_ends(n) == np.cumsum([len(e) for e in expected[k - 1:k - 1 + n]]).tolist()
        k += n
    flat = [s for tick in expected for s in tick]
    assert len(got) == len(flat) > 700
    for a, b in zip(got, flat):
        assert type(a) is type(b)
        assert np.array_equal(np.array(dataclasses.astuple(a)), np.array(dataclasses.astuple(b)),
                              equal_nan=True)
    assert step.gyro_bias == one.gyro_bias


def test_noise_is_each_sensors_own_generators_draws_in_blocks_of_256():
    """The gyro's white noise is its child generator's standard normals after the turn-on
    bias's, 256 samples' (white, walk) pairs at a time: with the bias and its walk off and a
    still vehicle, sample i reads sigma times the i-th pair's first draw."""
    cfg = SensorConfig(gyro_bias_sd=0.0, gyro_bias_walk=0.0, dvl_rate_hz=0.0,
                       attitude_rate_hz=0.0, depth_rate_hz=0.0)
    suite = SensorSuite(cfg, np.random.default_rng(21))
    gyro_rng = np.random.default_rng(21).spawn(4)[1]
    gyro_rng.standard_normal()                  # the turn-on bias
    draws = np.concatenate([gyro_rng.standard_normal((256, 2)) for _ in range(3)])
    rows = np.tile(np.concatenate([ETA0, np.zeros(6)]), (600, 1))
    got = [g.r for g in suite.sample_ticks(0, 10, rows, WORLD)]
    assert got == (cfg.gyro_sigma * draws[:600, 0]).tolist()
