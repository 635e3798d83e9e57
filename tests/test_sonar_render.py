"""Imaging-sonar renderer (sim/sonar.py): geometry, occlusion, look, determinism, config."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from core.messages import SonarFrame
from sim.sonar import BodyReturn, SonarConfig, SonarRenderer
from sim.world import Post, Wall, World

from sonar_reference import (pooled_image_compiled, pooled_image_numpy, renderer_deposits_numpy,
                             renderer_hits_numpy)

DEPTH = 0.75


def quiet(**kw) -> SonarConfig:
    """Default sonar without clutter (geometry tests)."""
    kw.setdefault("fish_probability", 0.0)
    return SonarConfig(**kw)


def pose(x=0.0, y=0.0, z=DEPTH, psi_deg=0.0, theta=0.0, phi=0.0) -> np.ndarray:
    return np.array([x, y, z, phi, theta, math.radians(psi_deg)])


def smoothed(frame: SonarFrame, min_range: float = 0.8) -> np.ndarray:
    """5-bin range smoothing of the 8-bit image; bins nearer than min_range zeroed."""
    img = frame.image.astype(float)
    c = np.cumsum(np.vstack([np.zeros((3, img.shape[1])), img, np.zeros((2, img.shape[1]))]), axis=0)
    sm = (c[5:] - c[:-5]) / 5.0
    sm[frame.bin_ranges() < min_range] = 0.0
    return sm


def beam_peaks(frame: SonarFrame, min_range: float = 0.8) -> np.ndarray:
    """Range of the smoothed peak of every beam, m, shape (n_beams,)."""
    return frame.bin_ranges()[np.argmax(smoothed(frame, min_range), axis=0)]


def wall_fix(frame: SonarFrame) -> tuple[float, float]:
    """The docs/VEHICLE.md §6 fix: beams within +-40 deg, peak, line X = s Y + d0 (median cut)."""
    sel = np.abs(frame.bearings) <= math.radians(40.0)
    a = frame.bearings[sel]
    r = beam_peaks(frame)[sel]
    X, Y = r * np.cos(a), r * np.sin(a)
    A = np.stack([Y, np.ones_like(Y)], axis=1)
    keep = np.ones(Y.size, bool)
    for _ in range(3):
        s, d0 = np.linalg.lstsq(A[keep], X[keep], rcond=None)[0]
        res = np.abs(X - (s * Y + d0))
        keep = res <= max(3.0 * np.median(res), 1e-3)
    return d0 / math.sqrt(1.0 + s * s), math.atan(s)


# ------------------------------------------------------------------ geometry
@pytest.mark.parametrize("psi_deg", [0.0, 10.0, -20.0])
def test_beam_peaks_follow_d_over_cos_bearing_plus_psi_for_wall_at_2p5m(psi_deg):
    d = 2.5
    world = World(walls=(Wall((d, 0.0), 0.0),))
    r = SonarRenderer(quiet(), np.random.default_rng(1))
    f = r.render(0.0, pose(psi_deg=psi_deg), world)
    b = f.bearings
    inc = b + math.radians(psi_deg)              # ray angle to the wall normal
    sel = np.abs(inc) <= math.radians(45.0)
    expected = d / np.cos(inc[sel]) + 0.017      # + the vertical-spread / pulse bias
    err = beam_peaks(f)[sel] - expected
    within = np.abs(err) <= 3 * f.bin_m
    assert within.mean() >= 0.97, f"only {within.mean():.1%} of beams within 3 bins; worst {err[~within][:5]}"
    assert abs(np.median(err)) <= 1.0 * f.bin_m


def test_fix_reads_about_1p7cm_long_for_wall_at_2p5m_500_bins():
    world = World(walls=(Wall((2.5, 0.0), 0.0),))
    r = SonarRenderer(quiet(), np.random.default_rng(2))
    assert r.n_bins == 500 and r.n_beams == 256
    fixes = np.array([wall_fix(r.render(0.5 * i, pose(psi_deg=5.0), world)) for i in range(20)])
    d_mean = fixes[:, 0].mean()
    assert 2.512 <= d_mean <= 2.527, d_mean           # docs/VEHICLE.md: 2.516-2.518
    assert fixes[:, 0].std() < 0.005
    assert abs(math.degrees(fixes[:, 1].mean()) - 5.0) < 0.2


def test_mean_echo_centroid_is_1p8cm_beyond_square_on_wall():
    """Vertical spread (slant r0 / cos e, ~1.0 cm) + one-bin pulse (bin / 2 = 0.77 cm)."""
    cfg = quiet(speckle_looks=0, beam_overlap=False, body_returns=())
    r = SonarRenderer(cfg, np.random.default_rng(0))
    rng_c = r.config.range_start + (np.arange(r.n_bins) + 0.5) * r.config.bin_m
    biases = []
    for d in np.linspace(2.5, 2.5 + cfg.bin_m, 5, endpoint=False):
        m = r.mean_image(pose(), World(walls=(Wall((d, 0.0), 0.0),)))[:, 128] - r._static[:, 128]
        biases.append((m * rng_c).sum() / m.sum() - d)
    assert 0.015 <= np.mean(biases) <= 0.021, biases
    assert np.ptp(biases) < 0.002


def test_finite_wall_segment_ends_where_its_endpoints_are():
    # 2 m long wall, 3 m ahead: ends at bearings +-atan(1/3) = +-18.4 deg
    world = World(walls=(Wall((3.0, 0.0), 0.0, half_length=1.0),), floor_depth=40.0)
    r = SonarRenderer(quiet(), np.random.default_rng(3))
    f = r.render(0.0, pose(), world)
    sm = smoothed(f)
    rr = f.bin_ranges()
    b = np.degrees(f.bearings)
    exp_r = 3.0 / np.cos(f.bearings)
    # strength of each beam in a window around where an infinite wall would be
    win = np.abs(rr[:, None] - exp_r[None, :]) <= 0.06
    level = np.where(win, sm, 0.0).max(axis=0)
    inside = np.abs(b) <= 17.5
    outside = (np.abs(b) >= 19.5) & (np.abs(b) <= 50)
    assert level[inside].min() > 120, level[inside].min()
    assert level[outside].max() < 90, level[outside].max()


def test_tank_corner_shows_both_walls():
    tank = World.tank(10.0, 6.0, 3.0)   # north wall at x = 5, east wall at y = 3
    p = pose(x=2.5, y=0.8, psi_deg=45.0)
    r = SonarRenderer(quiet(range_max=6.0), np.random.default_rng(4))
    f = r.render(0.0, p, tank)
    ray = f.bearings + math.radians(45.0)        # NED ray azimuth
    with np.errstate(divide="ignore"):
        t_north = np.where(np.cos(ray) > 0, (5.0 - 2.5) / np.cos(ray), np.inf)
        t_east = np.where(np.sin(ray) > 0, (3.0 - 0.8) / np.sin(ray), np.inf)
    expected = np.minimum(t_north, t_east) + 0.017
    ok = expected < 5.8
    err = beam_peaks(f)[ok] - expected[ok]
    good = np.abs(err) <= 4 * f.bin_m
    north = (t_north < t_east)[ok]
    assert good[north].mean() > 0.95 and good[~north].mean() > 0.95
    assert north.sum() > 60 and (~north).sum() > 60    # both walls take a real part of the fan
    assert f.truth is not None and f.truth.x == pytest.approx(2.2)   # the nearer wall faced


def test_post_shadows_the_wall_and_shows_at_its_own_range():
    world = World(walls=(Wall((3.0, 0.0), 0.0),), posts=(Post((1.5, 0.0), 0.1),))
    r = SonarRenderer(quiet(), np.random.default_rng(5))
    f = r.render(0.0, pose(), world)
    sm = smoothed(f)
    rr = f.bin_ranges()[:, None]
    b = f.bearings
    shadow = np.abs(np.sin(b)) * 1.5 < 0.08             # rays passing well within the post
    clear = (np.abs(b) > math.radians(8)) & (np.abs(b) < math.radians(30))
    at_wall = np.abs(rr - 3.0 / np.cos(b)[None, :] - 0.017) < 0.05
    level_wall = np.where(at_wall, sm, 0.0).max(axis=0)
    assert level_wall[shadow].max() < 100, level_wall[shadow]
    assert np.median(level_wall[clear]) > 150
    at_post = np.abs(rr - 1.4) < 0.05
    assert np.median(np.where(at_post, sm, 0.0).max(axis=0)[shadow]) > 120


def test_nearer_wall_occludes_the_far_one():
    world = World(walls=(Wall((4.0, 0.0), 0.0), Wall((2.0, 0.0), 0.0, half_length=0.5)))
    r = SonarRenderer(quiet(), np.random.default_rng(6))
    f = r.render(0.0, pose(), world)
    pk = beam_peaks(f)
    centre = np.abs(np.degrees(f.bearings)) < 12.0     # |2 tan b| < 0.43 m: the near segment
    assert np.all(np.abs(pk[centre] - 2.0 / np.cos(f.bearings[centre]) - 0.017) < 0.05)
    side = (np.abs(np.degrees(f.bearings)) > 16.0) & (np.abs(np.degrees(f.bearings)) < 40.0)
    assert np.all(np.abs(pk[side] - 4.0 / np.cos(f.bearings[side]) - 0.017) < 0.06)


def test_floor_returns_start_where_tilted_beams_reach_the_floor():
    # 20 deg down, 1 m deep over a 3 m floor: lowest ray (30 deg) meets the floor at 4.0 m
    cfg = quiet(tilt_deg=20.0, range_max=10.0, bin_m=0.02)
    far = World(walls=(Wall((40.0, 0.0), 0.0),), floor_depth=3.0)
    f = SonarRenderer(cfg, np.random.default_rng(7)).render(0.0, pose(z=1.0), far)
    rr = f.bin_ranges()
    centre = np.abs(f.bearings) < math.radians(30)
    before = f.image[(rr > 2.5) & (rr < 3.7)][:, centre].mean()
    after = f.image[(rr > 4.5) & (rr < 7.0)][:, centre].mean()
    assert after - before > 30, (before, after)
    deep = World(walls=(Wall((40.0, 0.0), 0.0),), floor_depth=100.0)
    g = SonarRenderer(cfg, np.random.default_rng(7)).render(0.0, pose(z=1.0), deep)
    assert abs(g.image[(rr > 4.5) & (rr < 7.0)][:, centre].mean() - before) < 6


def test_surface_returns_appear_beyond_where_upper_rays_reach_it():
    # 0.4 m deep, level: the top ray (+10 deg) reaches the surface at 0.4 / sin(10 deg) = 2.3 m
    # a calm surface backscatters little at 1-10 deg grazing; a rough one (waves, bubbles) a lot
    cfg = quiet(range_max=8.0, surface_reflectivity=30.0)
    world = World(walls=(Wall((40.0, 0.0), 0.0),), floor_depth=50.0)
    f = SonarRenderer(cfg, np.random.default_rng(8)).render(0.0, pose(z=0.4), world)
    rr = f.bin_ranges()
    before = f.image[(rr > 1.0) & (rr < 2.1)].mean()
    after = f.image[(rr > 2.6) & (rr < 5.0)].mean()
    assert after - before > 20, (before, after)
    calm = SonarRenderer(quiet(range_max=8.0), np.random.default_rng(8)).render(0.0, pose(z=0.4), world)
    assert abs(calm.image[(rr > 2.6) & (rr < 5.0)].mean() - before) < 5


def test_near_field_ringdown_and_body_bins_are_bright():
    r = SonarRenderer(quiet(), np.random.default_rng(9))
    f = r.render(0.0, pose(), World(walls=(Wall((6.0, 0.0), 0.0),)))
    rr = f.bin_ranges()
    deg = np.degrees(f.bearings)
    ring = f.image[rr < 0.33].mean()
    far_bg = f.image[(rr > 2.0) & (rr < 4.0)].mean()
    assert ring - far_bg > 60
    body = f.image[np.abs(rr - 0.45) < 0.01][:, np.abs(deg) >= 48].mean()
    beside = f.image[np.abs(rr - 0.45) < 0.01][:, np.abs(deg) <= 30].mean()
    assert body - beside > 60
    r2 = SonarRenderer(quiet(body_returns=()), np.random.default_rng(9))
    g = r2.render(0.0, pose(), World(walls=(Wall((6.0, 0.0), 0.0),)))
    assert g.image[np.abs(rr - 0.45) < 0.01][:, np.abs(deg) >= 48].mean() - beside < 15


def _blob_level(f: SonarFrame, wall_d: float) -> float:
    """Brightest 5-bin x 3-beam mean level nearer than the wall (beyond the near field)."""
    sm = smoothed(f, min_range=0.7)
    sm = (sm[:, :-2] + sm[:, 1:-1] + sm[:, 2:]) / 3.0
    before = f.bin_ranges()[:, None] < wall_d / np.cos(f.bearings)[None, 1:-1] - 0.1
    return float(np.where(before, sm, 0.0).max())


def test_fish_clutter_appears_nearer_than_the_wall_at_the_configured_probability():
    world = World(walls=(Wall((4.0, 0.0), 0.0),))
    none = SonarRenderer(SonarConfig(fish_probability=0.0), np.random.default_rng(10))
    quiet_levels = [_blob_level(none.render(0.5 * i, pose(), world), 4.0) for i in range(10)]
    assert max(quiet_levels) < 130, quiet_levels            # speckle alone: ~95-110
    rr = SonarRenderer(SonarConfig(fish_probability=0.3, max_fish=2), np.random.default_rng(10))
    n_frames = 60
    with_fish = sum(_blob_level(rr.render(0.5 * i, pose(), world), 4.0) > 150 for i in range(n_frames))
    # P(at least one fish in two slots) = 1 - 0.7^2 = 0.51
    assert 0.3 * n_frames <= with_fish <= 0.72 * n_frames, with_fish


# ------------------------------------------------------------------ frame, truth
def test_frame_layout_bearings_and_truth():
    world = World(walls=(Wall((3.0, 1.0), 30.0),))
    r = SonarRenderer(None, np.random.default_rng(11))
    eta = pose(x=0.5, y=-0.2, psi_deg=40.0)
    f = r.render(12.5, eta, world)
    assert f.t == 12.5 and f.source == "sim"
    assert f.image.dtype == np.uint8 and f.image.shape == (500, 256)
    assert f.bearings.shape == (256,)
    assert np.degrees(f.bearings[0]) == pytest.approx(-60.0)
    assert np.degrees(f.bearings[-1]) == pytest.approx(60.0)
    assert np.all(np.diff(f.bearings) > 0)
    assert f.range_start == 0.3 and f.bin_m == 0.0154
    assert f.range_max == pytest.approx(8.0)
    n = np.array([math.cos(math.radians(30)), math.sin(math.radians(30))])
    assert f.truth.x == pytest.approx(n @ (np.array([3.0, 1.0]) - np.array([0.5, -0.2])))
    assert f.truth.psi == pytest.approx(math.radians(10.0))


def test_truth_is_none_when_no_wall_is_ahead():
    r = SonarRenderer(None, np.random.default_rng(12))
    f = r.render(0.0, pose(psi_deg=180.0), World(walls=(Wall((3.0, 0.0), 0.0),)))
    assert f.truth is None


def test_starboard_target_appears_in_high_columns():
    world = World(walls=(Wall((20.0, 0.0), 0.0),), posts=(Post((2.0, 1.2), 0.1),))  # ~31 deg stbd
    f = SonarRenderer(quiet(), np.random.default_rng(13)).render(0.0, pose(), world)
    sm = smoothed(f)
    col = int(np.argmax(sm.max(axis=0)))
    assert np.degrees(f.bearings[col]) == pytest.approx(math.degrees(math.atan2(1.2, 2.0)), abs=3.0)


def test_gemini_raw_resolution_120_bins_per_metre_to_25m():
    cfg = quiet(range_start=0.0, range_max=25.0, bin_m=1.0 / 120.0)
    r = SonarRenderer(cfg, np.random.default_rng(14))
    f = r.render(0.0, pose(), World(walls=(Wall((10.0, 0.0), 0.0),), floor_depth=30.0))
    assert f.image.shape == (3000, 256)
    err = beam_peaks(f)[100:156] - 10.0 / np.cos(f.bearings[100:156])
    assert np.median(np.abs(err - np.median(err))) < 3 * f.bin_m
    assert 0.0 < np.median(err) < 0.07    # vertical spread grows with range: ~+4.5 cm at 10 m


def test_same_seed_gives_identical_frames_and_other_seed_differs():
    world = World(walls=(Wall((2.5, 0.0), 0.0),), posts=(Post((1.5, 0.4), 0.1),))
    cfg = SonarConfig(fish_probability=0.5)
    a = [SonarRenderer(cfg, np.random.default_rng(42)).render(0.0, pose(), world) for _ in range(2)]
    assert np.array_equal(a[0].image, a[1].image)
    ra, rb = SonarRenderer(cfg, np.random.default_rng(42)), SonarRenderer(cfg, np.random.default_rng(42))
    for i in range(3):
        assert np.array_equal(ra.render(i, pose(), world).image, rb.render(i, pose(), world).image)
    c = SonarRenderer(cfg, np.random.default_rng(43)).render(0.0, pose(), world)
    assert np.mean(a[0].image != c.image) > 0.5


def test_successive_frames_have_independent_speckle_at_the_wall():
    world = World(walls=(Wall((2.5, 0.0), 0.0),))
    r = SonarRenderer(quiet(), np.random.default_rng(15))
    peak = np.argmax(r.mean_image(pose(), world)[40:], axis=0) + 40   # mean peak bin per beam
    cols = np.arange(256)
    frames = np.array([r.render(i, pose(), world).image[peak, cols] for i in range(10)], float)
    shape = frames[2:].mean(axis=0)                  # the wall's mean level per beam
    res0, res1 = frames[0] - shape, frames[1] - shape
    assert abs(np.corrcoef(res0, res1)[0, 1]) < 0.25
    assert res0.std() > 10          # speckle is there


def test_fresh_speckle_mode_has_the_same_statistics_as_the_pool():
    world = World(walls=(Wall((3.0, 0.0), 0.0),))
    stats = []
    for pool in (True, False):
        f = SonarRenderer(quiet(speckle_pool=pool), np.random.default_rng(16)).render(0.0, pose(), world)
        bg = f.image[(f.bin_ranges() > 1.2) & (f.bin_ranges() < 2.6)].astype(float)
        stats.append((bg.mean(), bg.std(), wall_fix(f)[0]))
    assert stats[0][0] == pytest.approx(stats[1][0], abs=2.0)
    assert stats[0][1] == pytest.approx(stats[1][1], abs=2.0)
    assert stats[0][2] == pytest.approx(stats[1][2], abs=0.004)


def _real_oculus_ping(data_dir) -> tuple[np.ndarray, float]:
    """Decode the real Oculus SimplePingResult (docs/PROTOCOLS.md §4.2) for the look comparison."""
    b = (data_dir / "sonar" / "one_ping_8bit.raw").read_bytes()
    assert struct.unpack_from("<H", b, 0)[0] == 0x4F53 and struct.unpack_from("<H", b, 6)[0] == 0x23
    res = struct.unpack_from("<d", b, 98)[0]
    n_r, n_b, off, size = struct.unpack_from("<HHII", b, 106)
    assert size == n_r * n_b
    return np.frombuffer(b, np.uint8, size, off).reshape(n_r, n_b), res


def _texture(a: np.ndarray) -> tuple[float, float, float, float]:
    a = a.astype(float)
    z = a - a.mean()
    beam1 = (z[:, 1:] * z[:, :-1]).mean() / z.var()
    rng1 = (z[1:] * z[:-1]).mean() / z.var()
    return a.mean(), a.std() / a.mean(), beam1, rng1


def test_background_texture_resembles_the_real_oculus_ping(data_dir):
    """Level, contrast and speckle correlation of the far-field background, simulated against
    the real Oculus ping: neighbouring bins correlate 0.26 along range (speckle_range_mix) and
    0.66 across beams (the beam overlap), each matched within 0.05."""
    real, res = _real_oculus_ping(data_dir)
    rm, rcv, rb1, rr1 = _texture(real[int(1.5 / res): int(1.95 / res), 60:196])   # far field
    cfg = quiet(range_start=0.0, range_max=2.0, bin_m=res)
    f = SonarRenderer(cfg, np.random.default_rng(17)).render(0.0, pose(), World(walls=(Wall((30.0, 0.0), 0.0),)))
    sm, scv, sb1, sr1 = _texture(f.image[int(1.0 / res): int(1.95 / res), 60:196])
    print(f"\nreal ping: mean {rm:.1f} CV {rcv:.3f} beam-lag-1 {rb1:.3f} range-lag-1 {rr1:.3f}"
          f"\nsimulated: mean {sm:.1f} CV {scv:.3f} beam-lag-1 {sb1:.3f} range-lag-1 {sr1:.3f}")
    assert abs(sm - rm) < 20, (sm, rm)
    assert abs(scv - rcv) < 0.15, (scv, rcv)
    assert abs(sb1 - rb1) < 0.05, (sb1, rb1)
    assert abs(sr1 - rr1) < 0.05, (sr1, rr1)
    # independent range bins (the model before speckle_range_mix) miss the real correlation
    f0 = SonarRenderer(quiet(range_start=0.0, range_max=2.0, bin_m=res, speckle_range_mix=0.0),
                       np.random.default_rng(17)).render(0.0, pose(), World(walls=(Wall((30.0, 0.0), 0.0),)))
    assert abs(_texture(f0.image[int(1.0 / res): int(1.95 / res), 60:196])[3]) < 0.05


def test_speckle_keeps_unit_mean_with_the_range_correlation_of_its_two_tap_average():
    from sim.sonar.speckle import speckle
    m = 0.21
    s = speckle(np.random.default_rng(3), 1, (4000, 64), m).astype(float)
    z = s - s.mean()
    assert s.mean() == pytest.approx(1.0, abs=0.01)
    assert (z[1:] * z[:-1]).mean() / z.var() == pytest.approx(m * (1 - m) / ((1 - m) ** 2 + m ** 2), abs=0.01)
    assert abs((z[:, 1:] * z[:, :-1]).mean() / z.var()) < 0.01        # beams independent
    flat = speckle(np.random.default_rng(3), 1, 4000 * 64, m, stride=64).astype(float).reshape(4000, 64)
    zf = flat - flat.mean()
    assert (zf[1:] * zf[:-1]).mean() / zf.var() == pytest.approx(0.248, abs=0.01)   # a flat pool too


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize("field, value", [
    ("n_beams", 1), ("fov_deg", 0.0), ("fov_deg", 200.0), ("vertical_aperture_deg", -1.0),
    ("n_elevation_rays", 0), ("range_start", -0.1), ("range_max", 0.2), ("bin_m", 0.0),
    ("bin_m", 1e-5), ("rate_hz", 0.0), ("rate_hz", 31.0), ("latency_s", -0.1),
    ("speckle_looks", -1), ("background_level", 0.0), ("fish_probability", 1.5),
    ("db_max", -40.0), ("n_beams", 12.5), ("fov_deg", float("nan")), ("blur", 1),
    ("tilt_deg", 95.0), ("cos_exponent", -1.0), ("speckle_range_mix", 1.0), ("speckle_range_mix", -0.1),
])
def test_bad_sonar_config_raises_value_error_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        SonarConfig(**{field: value})


def test_bad_body_return_and_unknown_key_are_rejected():
    with pytest.raises(ValueError, match="body_returns"):
        SonarConfig(body_returns=(BodyReturn(-0.4, 0.0, 10.0),))
    with pytest.raises(ValueError, match="ranges_max"):
        SonarConfig.from_dict({"ranges_max": 5.0})
    c = SonarConfig.from_dict({"range_max": 5.0, "body_returns": [{"range_m": 0.5, "bearing_min_deg": -5,
                                                                    "bearing_max_deg": 5}]})
    assert c.range_max == 5.0 and c.body_returns[0].range_m == 0.5


def test_render_rejects_a_bad_pose():
    r = SonarRenderer(None, np.random.default_rng(0))
    with pytest.raises(ValueError, match="eta_sonar"):
        r.render(0.0, np.zeros(3), World())
    with pytest.raises(ValueError, match="eta_sonar"):
        r.render(0.0, np.array([0, 0, np.nan, 0, 0, 0.0]), World())
    with pytest.raises(ValueError, match="world"):
        r.render(0.0, np.zeros(6), None)
    with pytest.raises(ValueError, match="rng"):
        SonarRenderer(None, 42)


def test_rate_and_latency_are_exposed():
    r = SonarRenderer(SonarConfig(rate_hz=5.0, latency_s=0.3), np.random.default_rng(0))
    assert r.rate_hz == 5.0 and r.latency_s == 0.3


def test_head_tilt_equals_pitching_the_pose_nose_down():
    world = World(walls=(Wall((5.0, 0.0), 0.0),), floor_depth=3.0)
    tilted = SonarRenderer(quiet(tilt_deg=20.0), np.random.default_rng(0)).mean_image(pose(z=1.0), world)
    pitched = SonarRenderer(quiet(), np.random.default_rng(0)).mean_image(
        pose(z=1.0, theta=math.radians(-20.0)), world)
    assert np.allclose(tilted, pitched, rtol=1e-5, atol=1e-9)
    level = SonarRenderer(quiet(), np.random.default_rng(0)).mean_image(pose(z=1.0), world)
    assert not np.allclose(tilted, level)


@pytest.mark.parametrize("kw", [dict(blur=True), dict(speckle_looks=4)])
def test_blur_and_multilook_speckle_smooth_the_background(kw):
    world = World(walls=(Wall((30.0, 0.0), 0.0),))
    sd = []
    for cfg in (quiet(), quiet(**kw)):
        f = SonarRenderer(cfg, np.random.default_rng(18)).render(0.0, pose(), world)
        bg = f.image[(f.bin_ranges() > 1.0) & (f.bin_ranges() < 3.0)].astype(float)
        sd.append(bg.std())
    assert sd[1] < 0.7 * sd[0], sd


def test_sidelobes_draw_an_arc_at_the_wall_range_across_the_fan():
    world = World(walls=(Wall((3.0, 0.0), 0.0),))
    rows = lambda f: np.abs(f.bin_ranges() - 3.01) < 0.02            # noqa: E731
    side = lambda f: np.abs(np.degrees(f.bearings)) > 45.0           # wall there at > 4.2 m  # noqa: E731
    levels = []
    for eps in (0.0, 3e-4):
        f = SonarRenderer(quiet(sidelobe_level=eps), np.random.default_rng(19)).render(0.0, pose(), world)
        levels.append(f.image[rows(f)][:, side(f)].mean())
    assert levels[1] - levels[0] > 30, levels
    with pytest.raises(ValueError, match="sidelobe_level"):
        SonarConfig(sidelobe_level=-1e-3)


def test_log_quantisation_is_within_one_level_of_the_exact_formula():
    from sim.sonar import _log_lut, _overlap_quantise_nb
    db_min, db_max = -38.0, 4.0
    inten = np.random.default_rng(21).lognormal(-3.0, 2.5, (300, 256)).astype(np.float32)
    inten[0, :4] = [0.0, 1e-30, 1e6, 10 ** (db_max / 10)]
    out = np.empty(inten.shape, np.uint8)
    _overlap_quantise_nb(inten, _log_lut(db_min, db_max), False, out)
    with np.errstate(divide="ignore"):
        exact = np.clip(np.rint(255 * (10 * np.log10(inten.astype(float)) - db_min) / (db_max - db_min)), 0, 255)
    assert np.abs(out.astype(int) - exact).max() <= 1
    assert np.mean(out != exact) < 0.05
    assert list(out[0, :4]) == [0, 0, 255, 255]
    # with overlap: the [1, 2, 1] / 4 kernel across beams, edges reflected
    row = np.full((1, 5), 1e-3, np.float32)
    row[0, 2] = 1.0
    _overlap_quantise_nb(row, _log_lut(db_min, db_max), True, o := np.empty((1, 5), np.uint8))
    lv = lambda x: round(255 * (10 * math.log10(x) - db_min) / (db_max - db_min))   # noqa: E731
    assert abs(int(o[0, 2]) - lv(0.5 + 0.5e-3)) <= 1
    assert abs(int(o[0, 1]) - lv(0.25 + 0.75e-3)) <= 1
    assert abs(int(o[0, 0]) - lv(1e-3)) <= 1


@pytest.mark.parametrize("case", ["tank_corner", "posts_floor_tilt", "gemini"])
def test_compiled_geometry_matches_the_numpy_reference(case):
    if case == "tank_corner":
        cfg, world, eta = quiet(range_max=6.0), World.tank(10.0, 6.0, 3.0), pose(2.5, 0.8, psi_deg=45.0)
    elif case == "posts_floor_tilt":
        cfg = quiet(tilt_deg=15.0, range_max=10.0, bin_m=0.02, cos_exponent=2.0)
        world = World(walls=(Wall((4.0, 0.0), 0.0, half_length=1.5), Wall((7.0, 0.0), 0.0)), floor_depth=3.0,
                      posts=(Post((2.0, 0.3), 0.1), Post((2.5, -1.0), 0.2)))
        eta = pose(z=1.0, psi_deg=-7.0, theta=0.05, phi=-0.03)
    else:
        cfg = quiet(range_start=0.0, range_max=25.0, bin_m=1.0 / 120.0)
        world, eta = World(walls=(Wall((6.0, 1.0), 20.0),), floor_depth=4.0), pose(z=0.5, psi_deg=12.0)
    r = SonarRenderer(cfg, np.random.default_rng(0))
    from core.fossen import J1
    R = J1(*eta[3:])
    d, dd = R @ r._dirs, R @ r._ddirs
    ref = renderer_hits_numpy(r, eta[:3], d, dd, world)
    got = r._hits(eta[:3], d, dd, world)
    assert np.isfinite(ref[0]).sum() > 1000
    for a, b in zip(ref, got):
        assert np.allclose(a, b, rtol=1e-12, atol=1e-12, equal_nan=False)
    img_ref = np.zeros(r.n_bins * r.n_beams)
    img_got = np.zeros(r.n_bins * r.n_beams)
    np.add.at(img_ref, *renderer_deposits_numpy(r, *ref))
    np.add.at(img_got, *r._deposits(*got))
    assert np.allclose(img_ref, img_got, rtol=1e-5, atol=1e-7)
    assert img_got.sum() > 0


@pytest.mark.parametrize("case", ["fish_and_sidelobes", "wide_floor_past_the_fresh_budget"])
def test_compiled_pooled_frame_equals_its_numpy_reference_to_the_bit(case):
    """The frame render() composes in one compiled pass (body bins, fresh speckle on the hit
    bins, pool speckle past the fresh budget, fish, sidelobes, overlap, 8-bit levels) is the
    numpy composition's byte for byte, and leaves the scratch buffers zero for the next."""
    if case == "fish_and_sidelobes":
        cfg = SonarConfig(fish_probability=1.0, max_fish=4, sidelobe_level=0.02)
        world, eta = World.tank(10.0, 6.0, 3.0), pose(2.5, 0.8, psi_deg=45.0)
    else:   # tilted down at a near floor: ray spans of many bins, more deposits than fresh draws
        cfg = SonarConfig(tilt_deg=40.0, n_elevation_rays=4, fish_probability=0.0)
        world, eta = World(walls=(Wall((6.0, 0.0), 0.0),), floor_depth=2.0), pose(z=1.0)
    r = SonarRenderer(cfg, np.random.default_rng(3))
    rng = np.random.default_rng(4)
    for _ in range(3):
        idx, val = r._deposits(*r._hits_read(eta, world))
        fish = r._fish(r._hits_read(eta, world)[0])
        off = int(rng.integers(0, r._pool.size - r.n_bins * r.n_beams + 1))
        fresh = r._speckle(rng, 2 * r.n_rays)
        ref = pooled_image_numpy(r, off, fresh, idx, val, fish)
        got = np.empty_like(ref)
        pooled_image_compiled(r, off, fresh, idx, val, fish, got)
        np.testing.assert_array_equal(got, ref)
        assert not (r._extra.any() or r._flag.any() or r._sig.any() or r._seen.any())
        eta = eta + np.array([0.1, -0.05, 0.0, 0.0, 0.0, 0.05])
    if case == "fish_and_sidelobes":
        assert len(fish) >= 1
    else:
        assert idx.size > fresh.size


def test_one_call_ping_equals_the_separate_steps_to_the_bit():
    """render()'s pooled frame, made in one compiled call (two with a fish in view), is the
    frame of the separate steps (the hits read at the water's sound speed, the deposits, the
    fish, the pool offset and fresh draws, the composition) byte for byte, frame after frame,
    with fish in about half of them."""
    cfg = SonarConfig(fish_probability=0.3, max_fish=3, sidelobe_level=0.01,
                      water_sound_speed=1480.0)
    world = World(walls=(Wall((6.0, 0.0), 0.0, half_length=2.0), Wall((0.0, 5.0), 90.0)),
                  floor_depth=3.0, posts=(Post((3.0, 0.5), 0.15),))
    one, steps = (SonarRenderer(cfg, np.random.default_rng(7)) for _ in range(2))
    n_fish = 0
    for k in range(20):
        eta = pose(0.1 * k, -0.05 * k, z=1.0, psi_deg=3.0 * k - 20.0, theta=0.02)
        got = one.render(0.5 * k, eta, world).image
        r = steps
        t_hit, strength, span = r._hits_read(eta, world)
        idx, val = r._deposits(t_hit, strength, span)
        fish = r._fish(t_hit)
        n_fish += bool(fish)
        off = int(r._rng_speckle.integers(0, r._pool.size - r.n_bins * r.n_beams + 1))
        fresh = r._speckle(r._rng_speckle, 2 * r.n_rays)
        want = np.empty_like(got)
        pooled_image_compiled(r, off, fresh, idx, val, fish, want)
        np.testing.assert_array_equal(got, want)
    assert 5 <= n_fish <= 15
