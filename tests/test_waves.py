"""Linear waves (sim/waves.py): dispersion, the medium preset's figures, JONSWAP."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim import waves as W


def test_dispersion_newton_solves_finite_depth_relation_to_machine_precision():
    om = np.array([1.0, 2.0 * math.pi / 1.5, 10.0, 0.3])
    for h in (0.5, 4.0, 50.0):
        k = W.wavenumber(om, h)
        assert np.allclose(W.G * k * np.tanh(k * h), om ** 2, rtol=1e-12)
    # deep-water limit and the table's wavelength of the preset
    assert W.wavenumber(3.0, math.inf)[0] == pytest.approx(9.0 / W.G)
    assert 2 * math.pi / W.wavenumber(2 * math.pi / 1.5, 4.0)[0] == pytest.approx(3.51, abs=0.01)
    # shallow water: k h << 1 gives omega = k sqrt(g h)
    k = W.wavenumber(0.05, 1.0)[0]
    assert 0.05 / k == pytest.approx(math.sqrt(W.G * 1.0), rel=1e-3)


def test_medium_preset_matches_vehicle_md_table_at_0p75m():
    wave = W.medium()
    assert wave.height_m == 0.15 and wave.period_s == 1.5
    om = 2 * math.pi / 1.5
    ts = np.linspace(0, 1.5, 301)
    us = np.array([wave.kinematics(t, 0.0, 0.0, 0.75)[0] for t in ts])
    as_ = np.array([wave.kinematics(t, 0.0, 0.0, 0.75)[1] for t in ts])
    assert np.abs(us[:, 0]).max() == pytest.approx(0.083, abs=0.001)  # u amp m/s
    assert np.abs(as_[:, 0]).max() == pytest.approx(0.34, abs=0.01)  # accel m/s^2
    assert np.abs(us[:, 0]).max() / om == pytest.approx(0.020, abs=0.0005)  # orbit radius
    # F_surge = (rho V + Xud) a = 52 a ~ 18 N, F_heave = (40 + 45) a ~ 29 N
    assert 52 * np.abs(as_[:, 0]).max() == pytest.approx(18, abs=0.6)
    assert 85 * np.abs(as_[:, 2]).max() == pytest.approx(29, abs=1.0)
    assert np.allclose(us[:, 1], 0.0) and np.allclose(as_[:, 1], 0.0)  # travelling north


def test_acceleration_is_time_derivative_of_velocity_and_flow_is_divergence_free():
    wave = W.RegularWave(0.1, 1.2, 35.0, depth_m=1.5)
    t, x, y, z, e = 3.3, 0.4, -0.7, 0.6, 1e-5
    u, a = wave.kinematics(t, x, y, z)
    dudt = (wave.kinematics(t + e, x, y, z)[0] - wave.kinematics(t - e, x, y, z)[0]) / (2 * e)
    assert np.allclose(a, dudt, atol=1e-8)
    div = ((wave.kinematics(t, x + e, y, z)[0][0] - wave.kinematics(t, x - e, y, z)[0][0])
           + (wave.kinematics(t, x, y + e, z)[0][1] - wave.kinematics(t, x, y - e, z)[0][1])
           + (wave.kinematics(t, x, y, z + e)[0][2] - wave.kinematics(t, x, y, z - e)[0][2])) / (2 * e)
    assert abs(div) < 1e-8
    # vertical velocity vanishes at the floor (finite depth)
    assert abs(wave.kinematics(t, x, y, 1.5)[0][2]) < 1e-15


def test_convective_term_is_gradient_along_the_point_velocity():
    comps = W.RegularWave(0.15, 1.5, 20.0).realise()
    v = np.array([0.3, -0.2, 0.1])
    u, a, ac = np.zeros(3), np.zeros(3), np.zeros(3)
    W.wave_kinematics_moving_nb(2.0, 0.5, 0.2, 0.8, *v, comps.table(), comps.depth_m, u, a, ac)
    e = 1e-5
    p = np.array([0.5, 0.2, 0.8])
    num = (comps.kinematics(2.0, *(p + e * v))[0] - comps.kinematics(2.0, *(p - e * v))[0]) / (2 * e)
    assert np.allclose(ac, num, atol=1e-8)


def test_elevation_is_cosine_of_phase_and_surface_velocity_in_phase():
    wave = W.medium()
    t = np.array([0.0, 0.375, 0.75])
    assert np.allclose(wave.elevation(t), [0.075, 0.0, -0.075], atol=1e-12)
    # crest (zeta max) carries the forward velocity
    assert wave.kinematics(0.0, 0.0, 0.0, 0.0)[0][0] > 0


@pytest.mark.parametrize("kw, word", [
    (dict(height_m=-0.1, period_s=1.5), "height_m"),
    (dict(height_m=0.1, period_s=0.0), "period_s"),
    (dict(height_m=0.3, period_s=1.0), "steepness"),
])
def test_regular_wave_rejects_bad_input_with_named_error(kw, word):
    with pytest.raises(ValueError, match=word):
        W.RegularWave(**kw)


def test_jonswap_spectrum_integrates_to_hs_within_0p1pct():
    for gamma in (1.0, 3.3, 7.0):
        w = np.linspace(0.05, 150.0, 3_000_001)
        m0 = np.trapezoid(W.jonswap_spectrum(w, 0.15, 1.5, gamma), w)
        assert 4 * math.sqrt(m0) == pytest.approx(0.15, rel=1e-3)
    # peak at omega_0
    w = np.linspace(2.0, 8.0, 60001)
    S = W.jonswap_spectrum(w, 0.15, 1.5, 3.3)
    assert w[np.argmax(S)] == pytest.approx(2 * math.pi / 1.5, abs=1e-3)


def test_jonswap_200_component_realisation_has_hs_about_0p149_and_matches_its_record():
    sea = W.JonswapSea(0.15, 1.5, 3.3, n_components=200, seed=11)
    c = sea.realise()
    assert len(c.amp) == 200
    w0 = 2 * math.pi / 1.5
    assert c.omega.min() >= 0.5 * w0 and c.omega.max() <= 3.0 * w0
    assert c.significant_height_m == pytest.approx(0.149, abs=0.0015)
    # the time record's variance equals m0 (600 s of elevation at one point)
    zeta = c.elevation(np.arange(0.0, 600.0, 0.05))
    assert 4 * zeta.std() == pytest.approx(c.significant_height_m, rel=0.05)


def test_jonswap_phases_deterministic_per_generator_seed():
    sea = W.JonswapSea(0.15, 1.5)
    a = sea.realise(np.random.default_rng(5))
    b = sea.realise(np.random.default_rng(5))
    c = sea.realise(np.random.default_rng(6))
    assert np.array_equal(a.phase, b.phase) and np.array_equal(a.omega, b.omega)
    assert not np.array_equal(a.phase, c.phase)
    with pytest.raises(ValueError, match="Generator"):
        sea.realise()
    with pytest.raises(ValueError, match="n_components"):
        W.JonswapSea(0.15, 1.5, n_components=0)


def test_preset_lookup_names_unknown_preset():
    assert isinstance(W.preset("medium"), W.RegularWave)
    with pytest.raises(ValueError, match="rough"):
        W.preset("rough")


def test_full_reflection_puts_velocity_node_and_elevation_antinode_at_the_wall():
    from sim.world import Wall
    wall = Wall((3.0, 0.0), 0.0)
    sea = W.ReflectedSea(W.medium(), wall, 1.0)
    c = sea.realise()
    k = c.k[0]
    ts = np.linspace(0.0, 1.5, 151)

    def amps(x):
        u = np.array([c.kinematics(t, x, 0.0, 0.75)[0][0] for t in ts])
        return np.abs(u).max(), np.abs(c.elevation(ts, x, 0.0)).max()

    u_free = 0.075 * 2 * math.pi / 1.5 * math.cosh(k * (4 - 0.75)) / math.sinh(4 * k)
    for d in (0.0, 0.4, 0.8776, 1.5):
        u_amp, z_amp = amps(3.0 - d)
        assert u_amp == pytest.approx(2 * u_free * abs(math.sin(k * d)), abs=2e-4)
        assert z_amp == pytest.approx(0.15 * abs(math.cos(k * d)), abs=2e-4)
    # partial reflection: the node fills in, R = 0 is the incident wave alone
    half = W.ReflectedSea(W.medium(), wall, 0.5).realise()
    assert np.abs([half.kinematics(t, 3.0, 0, 0.75)[0][0] for t in ts]).max() == pytest.approx(0.5 * u_free, abs=2e-4)
    with pytest.raises(ValueError, match="coefficient"):
        W.ReflectedSea(W.medium(), wall, 1.5)


def test_hull_averaging_scales_short_waves_by_sinc_of_half_kL():
    c = W.RegularWave(0.1, 1.0).realise()  # lambda 1.56 m against a 0.7 m hull
    avg = c.averaged_over(0.7)
    x = 0.5 * c.k[0] * 0.7
    assert avg.amp[0] / c.amp[0] == pytest.approx(math.sin(x) / x)
    assert avg.amp[0] / c.amp[0] == pytest.approx(0.70, abs=0.01)
    u, _ = c.kinematics(0.2, 0, 0, 0.75)
    ua, _ = avg.kinematics(0.2, 0, 0, 0.75)
    assert np.allclose(ua, u * math.sin(x) / x)
    # at lambda = 5 L the factor is 0.935; long waves are untouched
    m = W.medium().realise()
    assert m.averaged_over(m.k[0] ** -1 * 2 * math.pi / 5).amp[0] / m.amp[0] == pytest.approx(
        math.sin(math.pi / 5) / (math.pi / 5))
    with pytest.raises(ValueError, match="length_m"):
        c.averaged_over(0.0)
