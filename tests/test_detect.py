"""Wall detection (core.detect, paper II-B-1) on frames rendered by sim.sonar and on a real
Oculus ping from tests/data/sonar/."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from core.detect import DetectorConfig, WallDetector, WallFix, first_returns, fit_ransac
from core.detect.search import _first_crossings, _kernels
from core.messages import SonarFrame
from sim.sonar import SonarConfig, SonarRenderer
from sim.world import Wall, World

from detect_reference import (beam_ranges_numpy, ends_seen_numpy, first_crossings_numpy,
                              points_numpy, smooth_numpy)

# a deep, open basin: one infinite wall facing north; the floor and the surface are far
# enough that they are not the first return for the ranges used here
WORLD = World(walls=(Wall((0.0, 0.0), 0.0),), floor_depth=30.0)
SONAR = SonarConfig(range_max=16.0)          # 1020 bins of 1.54 cm over 0.3-16 m, 256 beams
POSES = [(x, p) for x in (1.0, 2.5, 5.0, 7.5, 10.0) for p in (-40.0, -20.0, 0.0, 20.0, 40.0)]


def render(x: float, psi_deg: float, seed: int, t: float = 0.0,
           config: SonarConfig = SONAR) -> SonarFrame:
    """A frame of the wall seen from distance x (m) at wall-relative yaw psi_deg."""
    r = SonarRenderer(config, np.random.default_rng(seed))
    eta = np.array([-x, 0.0, 3.0, 0.0, 0.0, math.radians(psi_deg)])
    return r.render(t, eta, WORLD)


def with_clutter(frame: SonarFrame, points: np.ndarray, fraction: float, seed: int) -> SonarFrame:
    """Paint a bright blob (5 bins x 3 beams, like a small fish) in front of the wall on a
    ``fraction`` of the beams that had a return, so that about that fraction of the returns
    becomes clutter."""
    rng = np.random.default_rng(seed)
    b = np.arctan2(points[:, 1], points[:, 0])
    r = np.hypot(points[:, 0], points[:, 1])
    beams = np.clip(np.searchsorted(frame.bearings, b - 1e-6), 0, frame.n_beams - 1)
    img = frame.image.copy()
    for i in rng.choice(len(points), int(round(fraction * len(points) / 3)), replace=False):
        rr = rng.uniform(0.7, max(0.75, r[i] - 0.15))
        k = int((rr - frame.range_start) / frame.bin_m)
        img[k:k + 5, max(0, beams[i] - 1):beams[i] + 2] = 255
    return SonarFrame(t=frame.t, image=img, bearings=frame.bearings,
                      range_start=frame.range_start, bin_m=frame.bin_m, truth=frame.truth)


def wall_error(frame: SonarFrame, x: float, psi: float) -> float:
    """RMS distance (m) from the true wall, where the fan sees it, to the fitted line."""
    tx, tp = frame.truth.x, frame.truth.psi
    c = np.cos(frame.bearings + tp)
    ok = c > 0.2
    r = tx / c[ok]
    b = frame.bearings[ok][r < frame.range_max]
    r = r[r < frame.range_max]
    d = r * np.cos(b) * math.cos(psi) - r * np.sin(b) * math.sin(psi) - x
    return float(np.sqrt(np.mean(d ** 2)))


@pytest.fixture(scope="module")
def frames() -> list[SonarFrame]:
    return [render(x, p, seed=50 + i) for i, (x, p) in enumerate(POSES)]


# ------------------------------------------------------------------------------ accuracy
def test_ransac_fix_within_3cm_and_1deg_rms_over_25_rendered_poses(frames):
    det = WallDetector()
    ex, ep = [], []
    for f in frames:
        det.reset()
        fix = det.detect(f)
        assert fix.accepted, (f.truth, fix.reason)
        assert fix.method == "ransac"
        ex.append(fix.x - f.truth.x)
        ep.append(math.degrees(fix.psi - f.truth.psi))
    rms_x, rms_psi = float(np.sqrt(np.mean(np.square(ex)))), float(np.sqrt(np.mean(np.square(ep))))
    # measured: 1.7 cm and 0.05 deg RMS. The leading edge reads 1-2.3 cm short, growing with
    # range and obliquity: the renderer's beam overlap and the 7x7 smoothing across beams
    # mix in the neighbouring beams' nearer wall echo (a real sonar's beams overlap too)
    assert rms_x < 0.03, f"RMS distance error {rms_x * 100:.2f} cm"
    assert rms_psi < 1.0, f"RMS angle error {rms_psi:.3f} deg"
    assert max(ex) < 0.0 and min(ex) > -0.04       # short, never long: an early edge


def test_psi_sign_is_clockwise_positive_like_wall_relative_yaw():
    f = render(4.0, 25.0, seed=3)
    assert f.truth.psi == pytest.approx(math.radians(25.0))  # sim.world.Wall.relative_yaw
    fix = WallDetector().detect(f)
    assert fix.psi_deg == pytest.approx(25.0, abs=0.5)
    # the wall's near side is to port: points at negative Y (port) are nearer
    p = fix.points[fix.inlier_mask]
    assert np.corrcoef(p[:, 1], np.hypot(p[:, 0], p[:, 1]))[0, 1] > 0.5


def test_ransac_beats_lsq_and_hough_when_a_fifth_of_returns_are_clutter(frames):
    det = WallDetector()
    err = {"ransac": [], "lsq": [], "hough": []}
    ex, ep, injected, hough_dpsi = [], [], [], []
    for i, f in enumerate(frames):
        det.reset()
        clean = det.detect(f)
        fc = with_clutter(f, clean.points.astype(float), 0.2, seed=i)
        det.reset()
        fix = det.detect(fc)
        assert fix.accepted, fix.reason
        tp, tx = f.truth.psi, f.truth.x

        def off(pts):  # returns more than 10 cm in front of / behind the true wall
            p = pts.astype(float)
            return np.abs(p[:, 0] * math.cos(tp) - p[:, 1] * math.sin(tp) - tx) > 0.1
        injected.append(off(fix.points).mean() - off(clean.points).mean())
        err["ransac"].append(wall_error(f, fix.x, fix.psi))
        for m, (x, psi) in fix.alternatives.items():
            err[m].append(wall_error(f, x, psi))
        ex.append(fix.x - tx)
        ep.append(math.degrees(fix.psi - tp))
        hough_dpsi.append(fix.alternatives["hough"][1] - tp)
    assert 0.12 < float(np.mean(injected)) < 0.35, f"clutter fraction {np.mean(injected):.2f}"
    rms = {m: float(np.sqrt(np.mean(np.square(v)))) for m, v in err.items()}
    # measured: RMS distance from the true wall (where the fan sees it) to the fitted line:
    # ransac 1.6 cm, hough 2.3 cm, lsq 93 cm. Hough's distance alone is better (1.2 cm vs
    # 1.7 cm: its 5 mm peak cell picks the mode of the early-biased edge points) but its angle
    # is worse (0.20 vs 0.05 deg RMS), which over a wall seen 10-20 m wide dominates.
    assert rms["ransac"] < rms["hough"], rms
    assert rms["ransac"] < 0.1 * rms["lsq"], rms
    psi_rms = {m: float(np.sqrt(np.mean(np.square(v)))) for m, v in
               (("ransac", ep), ("hough", [math.degrees(a) for a in hough_dpsi]))}
    assert psi_rms["ransac"] < psi_rms["hough"], psi_rms
    assert float(np.sqrt(np.mean(np.square(ex)))) < 0.03
    assert psi_rms["ransac"] < 1.0


def test_each_fit_can_drive_and_the_other_two_are_alternatives():
    f = render(3.0, 10.0, seed=5)
    for method in ("ransac", "lsq", "hough"):
        fix = WallDetector(DetectorConfig(fit=method)).detect(f)
        assert fix.method == method
        assert set(fix.alternatives) == {"ransac", "lsq", "hough"} - {method}
        assert fix.x == pytest.approx(3.0, abs=0.05)


def test_compare_fits_off_runs_only_the_driving_fit_with_the_same_fix():
    f = render(3.0, 10.0, seed=5)
    for method in ("ransac", "lsq", "hough"):
        full = WallDetector(DetectorConfig(fit=method)).detect(f)
        only = WallDetector(DetectorConfig(fit=method), compare_fits=False).detect(f)
        assert only.alternatives == {}
        assert (only.x, only.psi, only.inliers, only.reason) == (full.x, full.psi,
                                                                 full.inliers, full.reason)
    det = WallDetector()
    assert det.compare_fits is True
    det.compare_fits = False
    assert det.detect(f).alternatives == {}
    with pytest.raises(ValueError, match=r"compare_fits: 'off' is not a bool"):
        det.compare_fits = "off"
    assert det.compare_fits is False


# ------------------------------------------------------------------------------ real data
def test_real_oculus_ping_wall_at_leading_edge_of_bright_band(data_dir):
    from core.protocols.oculus import decode_simple_ping, to_sonar_frame

    raw = (data_dir / "sonar" / "one_ping_8bit.raw").read_bytes()
    frame = to_sonar_frame(decode_simple_ping(raw), t=12.5)
    assert frame.image.shape == (703, 256)
    fix = WallDetector().detect(frame)
    assert fix.accepted, fix.reason
    assert fix.t == 12.5
    assert 0.6 <= fix.x <= 1.0, fix.x                 # measured 0.736 m
    assert abs(fix.psi_deg) < 15.0                    # the band spans the beams (~ -9 deg)
    assert fix.inlier_ratio > 0.6                     # measured ~0.8 (about 205 of 256)
    r = np.hypot(fix.points[:, 0], fix.points[:, 1])
    assert 0.6 <= float(np.median(r)) <= 1.0
    # the leading edge, not the peak: the mean intensity of the bins just before the edge
    # is well below that of the band itself
    k = int(round(fix.x / frame.bin_m))
    assert frame.image[k - 30:k - 10].mean() < 0.5 * frame.image[k + 20:k + 60].mean()


# ------------------------------------------------------------------------------ rejections
def test_fix_rejected_when_wall_jumps_1m():
    det = WallDetector()
    first = det.detect(render(2.5, 0.0, seed=1, t=0.0))
    assert first.accepted and first.reason == "ok"
    jumped = det.detect(render(3.5, 0.0, seed=2, t=0.5), predicted=(first.x, first.psi))
    assert not jumped.accepted
    assert jumped.reason.startswith("jump 1.0"), jumped.reason
    assert jumped.reason.endswith("m > 0.50 m"), jumped.reason
    assert jumped.x == pytest.approx(3.5, abs=0.05)   # the fit itself is fine, only implausible
    # without a prediction the last accepted fix is the reference
    again = det.detect(render(3.5, 0.0, seed=3, t=1.0))
    assert not again.accepted and again.reason.startswith("jump")
    assert det.last_accepted is first


def test_fix_rejected_when_angle_jumps_20deg():
    det = WallDetector()
    fix = det.detect(render(3.0, 20.0, seed=4), predicted=(3.0, 0.0))
    assert not fix.accepted
    assert fix.reason.startswith("jump 2") and fix.reason.endswith("deg > 15.0 deg"), fix.reason


def test_wall_reacquired_after_three_consistent_jumps():
    det = WallDetector()                      # reacquire_frames = 3
    assert det.detect(render(2.5, 0.0, seed=1)).accepted
    reasons = [det.detect(render(3.5, 0.0, seed=10 + k), predicted=(2.5, 0.0)).reason
               for k in range(4)]
    assert [r.startswith("jump") for r in reasons] == [True, True, True, False]
    assert reasons[3] == "ok"


def test_too_few_points_when_no_wall_in_range():
    far = World(walls=(Wall((0.0, 0.0), 0.0),), floor_depth=30.0)
    r = SonarRenderer(SONAR, np.random.default_rng(0))
    frame = r.render(0.0, np.array([-40.0, 0.0, 3.0, 0.0, 0.0, 0.0]), far)  # wall at 40 m
    fix = WallDetector().detect(frame)
    assert not fix.accepted
    n = len(fix.points)
    assert n < 20 and fix.reason == f"too few points ({n} < 20)"


def test_too_few_inliers_when_returns_are_scattered():
    rng = np.random.default_rng(7)
    img = np.full((800, 256), 40, np.uint8)
    for j in range(0, 256, 4):                 # 64 beams, each a return at a random range
        k = int(rng.integers(100, 780))
        img[k:k + 8, j] = 250
    frame = SonarFrame(t=0.0, image=img, bearings=np.radians(np.linspace(-60, 60, 256)),
                       range_start=0.3, bin_m=0.01)
    fix = WallDetector(DetectorConfig(smooth_px=0)).detect(frame)
    assert len(fix.points) == 64
    assert not fix.accepted
    assert fix.reason.startswith("too few inliers (") and fix.reason.endswith(" < 20)"), fix.reason


def test_ring_down_past_the_gate_is_not_taken_for_the_wall():
    # a beam that is bright from the gate outwards (ring-down running past min_range_m) must
    # report the wall behind it, not the gate
    img = np.full((600, 64), 40, np.uint8)
    img[:40, :] = 200                          # ring-down to 0.3 + 0.4 m, past the 0.6 m gate
    img[300:310, :] = 220                      # wall at 3.3 m
    frame = SonarFrame(t=0.0, image=img, bearings=np.radians(np.linspace(-5, 5, 64)),
                       range_start=0.3, bin_m=0.01)
    pts = first_returns(frame, DetectorConfig())
    r = np.hypot(pts[:, 0], pts[:, 1])
    assert len(r) == 64
    assert np.all(np.abs(r - 3.3) < 0.04), r.min()


# ------------------------------------------------------------------------------ internals
def _first_returns_smoothing_whole_frame(f, cfg):
    """Reference for the streaming search: smooth the whole gated, beam-limited crop at once
    (cv2, float32, replicated border), then walk each beam."""
    k0 = int(math.ceil((cfg.min_range_m - f.range_start) / f.bin_m - 0.5))
    cols = np.arange(f.n_beams)
    if cfg.beam_limit_deg is not None:
        cols = np.flatnonzero(np.abs(f.bearings) <= math.radians(cfg.beam_limit_deg) + 1e-12)
    one = np.ones((1, 1), np.float32)
    g = cv2.getGaussianKernel(cfg.smooth_px, 0).astype(np.float32) if cfg.smooth_px else one
    gb = g if cfg.smooth_mode == "2d" else one
    crop = f.image[k0:, cols[0]:cols[-1] + 1].astype(np.float32)
    sm = cv2.sepFilter2D(crop, cv2.CV_32F, gb, g, borderType=cv2.BORDER_REPLICATE)
    mask = sm > cfg.threshold
    ref = []
    for jj, j in enumerate(cols):
        col = mask[:, jj]
        start = 0
        if col[0]:                            # leading run from the gate is skipped
            below = np.flatnonzero(~col)
            if below.size == 0:
                continue
            start = below[0]
        hit = np.flatnonzero(col[start:])
        if hit.size:
            k = start + hit[0]
            i0, i1 = float(sm[k - 1, jj]), float(sm[k, jj])
            frac = min(1.0, max(0.0, (cfg.threshold - i0) / (i1 - i0)))
            rr = f.range_start + (k0 + k - 0.5 + frac) * f.bin_m
            ref.append((rr * math.cos(f.bearings[j]), rr * math.sin(f.bearings[j])))
    return np.array(ref, np.float32).reshape(-1, 2)


@pytest.mark.parametrize("x, psi_deg, changes", [
    (6.0, -35.0, {}),                          # many beams with no return: a full-range search
    (2.5, 0.0, {}),
    (4.0, 25.0, {"smooth_mode": "range"}),
    (4.0, 25.0, {"smooth_px": 0, "threshold": 130.0}),
    (4.0, -10.0, {"smooth_px": 3}),
    (4.0, -10.0, {"smooth_px": 11, "threshold": 100.5}),
    (3.0, 15.0, {"beam_limit_deg": 30.0}),     # the crop's edges are its own, not the frame's
])
def test_streaming_first_return_search_equals_smoothing_the_whole_frame(x, psi_deg, changes):
    f = render(x, psi_deg, seed=9)
    cfg = DetectorConfig(**changes)
    ref = _first_returns_smoothing_whole_frame(f, cfg)
    assert 30 < len(ref) <= f.n_beams
    np.testing.assert_allclose(first_returns(f, cfg), ref, atol=2e-5)


def test_crossing_after_rows_skipped_by_the_bound_reads_the_bin_before_it():
    """Rows whose bound is under the threshold are not smoothed along range. A sharp step
    from 0-40 to 220 at bin k leaves the bound of bin k - 1 near 0.64 x 40 + 0.36 x 220 = 106,
    under 115, while bin k reads about 150: the crossing's bin before is rebuilt from the
    ring, and must read as whole-frame smoothing does."""
    rng = np.random.default_rng(4)
    cfg = DetectorConfig()
    n_bins, n_beams, bin_m = 1200, 64, 0.01
    img = rng.integers(0, 40, (n_bins, n_beams)).astype(np.uint8)
    for j in range(n_beams):                  # a sharp wall edge, per-beam jitter
        k = 500 + (j % 5)
        img[k:k + 20, j] = 220
    f = SonarFrame(0.0, img, np.radians(np.linspace(-30, 30, n_beams)), 0.0, bin_m)
    ref = _first_returns_smoothing_whole_frame(f, cfg)
    assert len(ref) == n_beams
    np.testing.assert_allclose(first_returns(f, cfg), ref, atol=1e-5)


@pytest.mark.parametrize("changes", [{}, {"smooth_mode": "range"}, {"smooth_px": 0},
                                     {"smooth_px": 11, "threshold": 100.5}])
@pytest.mark.parametrize("x, psi_deg", [(2.5, 0.0), (6.0, -35.0), (4.0, 25.0)])
def test_compiled_search_equals_its_numpy_reference_on_rendered_frames(x, psi_deg, changes):
    f = render(x, psi_deg, seed=21)
    cfg = DetectorConfig(**changes)
    img = f.image[30:]                         # past the ring-down gate, as first_returns crops
    for c0, c1 in ((0, f.n_beams), (40, 200)):
        idx, i0, i1 = _first_crossings(img, cfg, c0, c1)
        ridx, ri0, ri1 = first_crossings_numpy(img, cfg, c0, c1)
        assert (idx >= 0).sum() > 20
        np.testing.assert_array_equal(idx, ridx)
        np.testing.assert_allclose(i0, ri0, rtol=1e-6)
        np.testing.assert_allclose(i1, ri1, rtol=1e-6)


def test_compiled_search_equals_its_numpy_reference_on_ring_down_and_noise():
    """Beams bright from the first row (counted only after they drop below the threshold),
    beams that never cross, and a noisy field where rows are skipped by the bound."""
    rng = np.random.default_rng(7)
    img = rng.integers(0, 120, (800, 96)).astype(np.uint8)
    img[:25, :48] = 230                        # ring-down on half the beams
    img[400:420, ::3] = 240                    # a wall on every third beam
    img[:, 90:] = 250                          # bright all along: no crossing
    cfg = DetectorConfig()
    idx, i0, i1 = _first_crossings(img, cfg)
    ridx, ri0, ri1 = first_crossings_numpy(img, cfg)
    np.testing.assert_array_equal(idx, ridx)
    assert np.all(idx[90:] == -1) and np.all(ri0[90:] == 0.0)
    assert np.all(idx[:48] >= 25)              # the ring-down itself is never the return
    np.testing.assert_allclose(i0, ri0, rtol=1e-6)
    np.testing.assert_allclose(i1, ri1, rtol=1e-6)


@pytest.mark.parametrize("changes", [{}, {"smooth_mode": "range"}, {"smooth_px": 11}])
def test_numpy_reference_smoothing_is_cv2_separable_gaussian_with_replicated_border(changes):
    img = render(3.0, 10.0, seed=5).image
    kr, kb = _kernels(DetectorConfig(**changes))
    want = cv2.sepFilter2D(img.astype(np.float32), cv2.CV_32F, kb, kr,
                           borderType=cv2.BORDER_REPLICATE)
    np.testing.assert_allclose(smooth_numpy(img, kr, kb), want, rtol=1e-5, atol=1e-4)


def test_ransac_finds_line_among_half_outliers_and_refits_by_tls():
    rng = np.random.default_rng(0)
    y = np.linspace(-3, 3, 100)
    psi, x = math.radians(12.0), 4.0
    X = y * math.tan(psi) + x / math.cos(psi) + rng.normal(0, 0.005, y.size)
    pts = np.column_stack([X, y])
    out = rng.uniform([0.5, -3], [8, 3], (100, 2))
    res = fit_ransac(np.vstack([pts, out]), 0.05, 200, np.random.default_rng(1))
    n, c, mask = res
    assert mask[:100].sum() >= 98 and mask[100:].sum() < 10
    if c < 0:
        n, c = -n, -c
    assert c == pytest.approx(x, abs=0.003)
    assert math.degrees(math.atan2(-n[1], n[0])) == pytest.approx(12.0, abs=0.1)


def test_beam_limit_and_max_range_restrict_points():
    f = render(3.0, 0.0, seed=11)
    fix = WallDetector(DetectorConfig(beam_limit_deg=30.0)).detect(f)
    b = np.degrees(np.arctan2(fix.points[:, 1], fix.points[:, 0]))
    assert b.min() >= -30.01 and b.max() <= 30.01 and len(b) > 100
    fix = WallDetector(DetectorConfig(max_range_m=2.5)).detect(f)   # wall is at 3 m
    assert not fix.accepted and fix.reason.startswith("too few points")


def test_fix_fields_shapes_and_timing():
    f = render(2.0, 5.0, seed=12, t=7.25)
    fix = WallDetector().detect(f)
    assert isinstance(fix, WallFix) and fix.t == 7.25
    assert fix.points.dtype == np.float32 and fix.points.shape[1] == 2
    assert fix.inlier_mask.dtype == bool and fix.inlier_mask.shape == (len(fix.points),)
    assert fix.inliers == int(fix.inlier_mask.sum())
    assert fix.inlier_ratio == pytest.approx(fix.inliers / len(fix.points))
    assert 0.0 < fix.rms_m < 0.05 and fix.compute_ms > 0.0


# ------------------------------------------------------------------------------ config
def test_config_abc_threshold_rejected_and_config_unchanged():
    det = WallDetector()
    before = det.config
    with pytest.raises(ValueError, match=r"threshold: 'abc' is not a number"):
        det.update(threshold="abc")
    assert det.config is before and det.config.threshold == 115.0


def test_config_update_is_atomic_when_one_of_several_changes_is_bad():
    det = WallDetector()
    with pytest.raises(ValueError, match=r"smooth_px: 4 is not allowed"):
        det.update(threshold=120, smooth_px=4)
    assert det.config.threshold == 115.0 and det.config.smooth_px == 7
    new = det.update(threshold=120, ransac_iters=50.0)
    assert new is det.config and det.config.threshold == 120.0 and det.config.ransac_iters == 50


@pytest.mark.parametrize("key, value, message", [
    ("threshold", 300, r"threshold: 300 is out of bounds \[0, 255\]"),
    ("min_range_m", -1, r"min_range_m: -1 is out of bounds \[0, 100\] m"),
    ("max_range_m", 0.2, r"max_range_m: 0.2 is out of bounds \(0.6, 1000\] m"),
    ("beam_limit_deg", 0, r"beam_limit_deg: 0 is out of bounds \(0, 90\] deg"),
    ("ransac_tol_m", 0, r"ransac_tol_m: 0 is out of bounds \(0, 5\] m"),
    ("ransac_iters", 2.5, r"ransac_iters: 2.5 is not an integer"),
    ("min_inliers", 1, r"min_inliers: 1 is out of bounds \[2, 100000\]"),
    ("min_inlier_ratio", 1.5, r"min_inlier_ratio: 1.5 is out of bounds \[0, 1\]"),
    ("fit", "median", r"fit: 'median' is not one of 'ransac', 'lsq', 'hough'"),
    ("smooth_mode", "3d", r"smooth_mode: '3d' is not one of"),
    ("max_jump_psi_deg", 200, r"max_jump_psi_deg: 200 is out of bounds \(0, 180\] deg"),
    ("threshold", True, r"threshold: True is not a number"),
    ("threshold", "120", r"threshold: '120' is not a number"),
    ("min_range_m", float("nan"), r"min_range_m: nan is not a finite number"),
    ("max_jump_x_m", float("inf"), r"max_jump_x_m: inf is not a finite number"),
    ("seed", -1, r"seed: -1 is out of bounds \[0, 9223372036854775807\]"),
    ("nonsense", 1, r"unknown detector key\(s\) \['nonsense'\]"),
])
def test_config_bad_value_names_field_and_range(key, value, message):
    cfg = DetectorConfig()
    with pytest.raises(ValueError, match=message):
        cfg.replace(**{key: value})


def test_bad_frame_rejected_with_named_field():
    det = WallDetector()
    good = np.zeros((100, 16), np.uint8)
    b = np.linspace(-0.5, 0.5, 16)
    with pytest.raises(ValueError, match="frame: image: expected dtype uint8"):
        det.detect(SonarFrame(0.0, good.astype(np.float32), b, 0.3, 0.01))
    with pytest.raises(ValueError, match=r"frame: bearings: expected shape \(16,\)"):
        det.detect(SonarFrame(0.0, good, b[:10], 0.3, 0.01))
    with pytest.raises(ValueError, match="frame: bearings: must increase with the column"):
        det.detect(SonarFrame(0.0, good, b[::-1].copy(), 0.3, 0.01))
    with pytest.raises(ValueError, match=r"frame: bearing\[3\]: nan is not a finite number"):
        det.detect(SonarFrame(0.0, good, np.where(np.arange(16) == 3, np.nan, b), 0.3, 0.01))
    with pytest.raises(ValueError, match=r"frame: bin_m: 0 is out of bounds \[0.0001, 1\] m"):
        det.detect(SonarFrame(0.0, good, b, 0.3, 0.0))


def test_bearings_past_90_deg_or_infinite_are_named_and_the_fan_edge_itself_accepted():
    """The frame check's one-pass shortcut (increasing, first and last within +-90 deg)
    refuses what the per-bearing check refuses, naming the same bearing."""
    det = WallDetector()
    img = np.zeros((100, 16), np.uint8)
    edge = np.linspace(-math.pi / 2, math.pi / 2, 16)
    assert not det.detect(SonarFrame(0.0, img, edge, 0.3, 0.01)).accepted   # accepted as a frame
    for i, v, message in ((0, -1.6, r"bearing\[0\]: -1.6 is out of bounds"),
                          (15, 1.6, r"bearing\[15\]: 1.6 is out of bounds"),
                          (15, math.inf, r"bearing\[15\]: inf is not a finite number"),
                          (7, np.nan, r"bearing\[7\]: nan is not a finite number")):
        b = np.linspace(-1.0, 1.0, 16)
        b[i] = v
        with pytest.raises(ValueError, match="frame: " + message):
            det.detect(SonarFrame(0.0, img, b, 0.3, 0.01))
    b = np.linspace(-1.0, 1.0, 16)
    b[[5, 6]] = b[[6, 5]]
    with pytest.raises(ValueError, match="frame: bearings: must increase with the column"):
        det.detect(SonarFrame(0.0, img, b, 0.3, 0.01))


@pytest.mark.parametrize("bin_m, message", [
    (1e3, r"bin_m: 1000 is out of bounds \[0.0001, 1\] m"),
    (1e4, r"bin_m: 10000 is out of bounds"), (1e6, r"bin_m: 1e\+06 is out of bounds"),
    (1e10, r"bin_m: 1e\+10 is out of bounds"), (1e300, r"bin_m: 1e\+300 is out of bounds"),
    (math.inf, "bin_m: inf is not a finite number"), (5e-324, r"bin_m: 4.94066e-324 is out of bounds"),
    (0.5, r"range_max: 510.3 is out of bounds \(0, 200\] m")])
def test_frame_with_an_absurd_bin_is_refused_before_any_work(bin_m, message):
    """Issue 19: 1e3 took 0.53 s, 1e4 10.6 s, 1e6 and 1e10 MemoryError, 1e200 and above
    OverflowError. Now each is refused naming the bound, and the detector goes on: the next
    frame of the same wall gives its fix."""
    det = WallDetector()
    frame = render(3.0, 0.0, seed=19)
    bad = SonarFrame(frame.t, frame.image, frame.bearings, frame.range_start, bin_m)
    with pytest.raises(ValueError, match=message):
        det.detect(bad)
    fix = det.detect(frame)
    assert fix.accepted and fix.x == pytest.approx(3.0, abs=0.05)


def test_frame_of_more_samples_or_beams_than_any_sonar_is_refused():
    det = WallDetector()
    with pytest.raises(ValueError, match=r"frame: image of 4097 x 1024 samples is more than 4194304"):
        det.detect(SonarFrame(0.0, np.zeros((4097, 1024), np.uint8), np.linspace(-1, 1, 1024), 0.0, 0.01))
    with pytest.raises(ValueError, match=r"frame: image: 2049 beams is more than 2048"):
        det.detect(SonarFrame(0.0, np.zeros((2, 2049), np.uint8), np.linspace(-1, 1, 2049), 0.0, 0.01))


def test_hough_accumulator_stops_at_the_greatest_range_whatever_the_points(monkeypatch):
    """Defence in depth below the frame check: points 1e6 m out do not size the accumulator."""
    from core.detect import fits
    cells = []
    votes = fits._hough_votes

    def counting(p, cs, rho_lo, inv_drho, n_rho):
        cells.append(cs.shape[1] * n_rho)
        return votes(p, cs, rho_lo, inv_drho, n_rho)
    monkeypatch.setattr(fits, "_hough_votes", counting)
    y = np.linspace(-1.0, 1.0, 50)
    pts = np.column_stack([np.full(50, 3.03), y])
    n, c = fits.fit_hough(np.vstack([pts, [[1e6, 0.0], [np.inf, 0.0]]]))
    assert c == pytest.approx(3.03, abs=0.005)
    assert cells[0] == 86 * 2001 and max(cells) <= 86 * 2001


# ------------------------------------------------------------------ extent, ends, corners, NIS
def render_in(world: World, eta: np.ndarray, seed: int, t: float = 0.0) -> SonarFrame:
    return SonarRenderer(SONAR, np.random.default_rng(seed)).render(t, eta, world)


def test_fix_rejected_by_the_innovation_gate_though_within_the_jump_limits():
    """The issue's case: 0.36 m and 9 deg off is inside the fixed 0.5 m / 15 deg gate, but
    not inside what a 0.5 s old prediction can be off by."""
    det = WallDetector()
    f = det.detect(render(2.86, 9.0, seed=5), predicted=(2.5, 0.0), predicted_var=(4e-4, 3e-4))
    assert not f.accepted and f.reason.startswith("innovation "), f.reason
    assert f.nis > 9.21
    # the same fix against an old prediction (large variance) passes
    g = det.detect(render(2.86, 9.0, seed=5), predicted=(2.5, 0.0), predicted_var=(0.25, 0.05))
    assert g.accepted and g.nis < 9.21
    # without a variance only the jump limits judge it
    h = WallDetector().detect(render(2.86, 9.0, seed=5), predicted=(2.5, 0.0))
    assert h.accepted and math.isnan(h.nis)


def test_visible_extent_and_the_end_seen_past_a_finite_wall():
    wall = Wall((0.0, 0.0), 0.0, 5.0)                 # ends at y = +-5 m (s = +-5 m)
    world = World(walls=(wall,), floor_depth=30.0)
    sonar_y = 4.0                                      # 1 m before the +s end
    eta = np.array([-2.5 - 0.0, sonar_y, 3.0, 0.0, 0.0, 0.0])
    f = WallDetector().detect(render_in(world, eta, seed=6))
    assert f.accepted
    lo, hi = f.extent
    assert hi == pytest.approx(1.0, abs=0.12)          # the wall's end, seen from the sonar
    assert lo < -3.0                                   # the fan's edge on the other side
    assert f.end_seen == (False, True)
    inf = WallDetector().detect(render(2.5, 0.0, seed=6))
    assert inf.end_seen == (False, False)              # an endless wall runs out of the fan


def test_second_line_reports_the_corner_ahead():
    world = World.tank(16.0, 8.0, 30.0)               # north wall at x = 8, east wall at y = 4
    eta = np.array([8.0 - 2.5, 4.0 - 2.6, 3.0, 0.0, 0.0, 0.0])   # facing north, east wall ahead
    f = WallDetector().detect(render_in(world, eta, seed=7))
    assert f.accepted and f.x == pytest.approx(2.5, abs=0.05)
    ln = f.second
    assert ln is not None and ln.x == pytest.approx(2.6, abs=0.05)
    assert math.degrees(ln.angle) == pytest.approx(90.0, abs=2.0)
    assert ln.inner_corner_side == 1 and ln.corner_s == pytest.approx(2.6, abs=0.05)
    assert ln.corner_gap_m < 0.5
    assert f.extent[1] == pytest.approx(2.6, abs=0.3)


def test_the_line_nearest_the_prediction_is_the_wall():
    world = World.tank(16.0, 8.0, 30.0)
    eta = np.array([8.0 - 2.5, 4.0 - 2.6, 3.0, 0.0, 0.0, math.radians(45.0)])
    det = WallDetector()
    # two walls at 45 deg each side: the prediction picks which one is the wall
    a = det.detect(render_in(world, eta, seed=8), predicted=None)
    b = WallDetector().detect(render_in(world, eta, seed=8),
                              predicted=(a.second.x, a.second.psi))
    assert b.x == pytest.approx(a.second.x, abs=0.02)
    assert b.second.x == pytest.approx(a.x, abs=0.02)


def test_compiled_points_of_the_crossings_equal_their_numpy_reference_to_the_bit():
    """The points first_returns makes of the search's crossings (sub-bin fraction, range,
    X = r cos b, Y = r sin b, float32), compiled, are numpy's to the bit: beams without a
    crossing, one at the gate's first bin (fraction 1) and fractions clipped at 0 and 1."""
    from core.detect.search import _points
    rng = np.random.default_rng(3)
    b = np.linspace(-1.1, 1.1, 256)
    for _ in range(20):
        idx = rng.integers(-1, 400, 256)
        idx[:5] = (-1, 0, 0, 7, -1)
        i0 = rng.uniform(0.0, 120.0, 256)
        i1 = rng.uniform(110.0, 255.0, 256)
        i0[5], i1[5] = 130.0, 140.0                  # fraction < 0: clipped to 0
        got = _points(idx, i0, i1, np.cos(b), np.sin(b), 115.0, 39, 0.3, 0.0154)
        want = points_numpy(idx, i0, i1, np.cos(b), np.sin(b), 115.0, 39, 0.3, 0.0154)
        assert got.shape == ((idx >= 0).sum(), 2) and got.dtype == np.float32
        np.testing.assert_array_equal(got, want)


def test_compiled_beam_ranges_and_ends_seen_equal_their_numpy_reference():
    """The ends judged (and the beams' first-return ranges they are judged on), compiled,
    are the numpy reference's on random walls with ends in the fan, returns missing, on
    other lines (-inf) and off the line, from the sonar and from a moving head's rays."""
    from core.detect.extent import along_axis, beam_ranges, ends_seen
    rng = np.random.default_rng(11)
    bearings = np.linspace(-1.0, 1.0, 128)
    d = np.stack([np.cos(bearings), np.sin(bearings)], axis=1)
    seen = {True: 0, False: 0}
    for case in range(400):
        psi = rng.uniform(-0.6, 0.6)
        n, c = np.array([math.cos(psi), -math.sin(psi)]), rng.uniform(1.0, 6.0)
        rho = c / (d @ n)
        pts = d * rho[:, None]
        s = pts @ along_axis(n)
        lo, hi = np.sort(rng.uniform(-4.0, 4.0, 2))
        keep = (s >= lo) & (s <= hi) | (rng.random(128) < 0.1)      # the wall's ends, strays
        pts = pts[keep] * rng.uniform(0.97, 1.03, (keep.sum(), 1))  # some off the line
        elsewhere = rng.random(pts.shape[0]) < 0.05
        ranges = beam_ranges(pts, bearings, elsewhere)
        np.testing.assert_array_equal(ranges, beam_ranges_numpy(pts, bearings, elsewhere))
        np.testing.assert_array_equal(beam_ranges(pts, bearings), beam_ranges_numpy(pts, bearings))
        origins = rng.normal(0.0, 0.1, (128, 2)) if case % 2 else None
        args = (n, c, (lo, hi), ranges, bearings, 0.5, 8.0, 0.05, 1 + case % 4, origins)
        got = ends_seen(*args)
        assert got == ends_seen_numpy(*args)
        seen[got[0]] += 1
        seen[got[1]] += 1
    assert seen[True] > 100 and seen[False] > 100


def test_construction_loads_no_kernel_and_warm_loads_every_one_leaving_the_state_alone():
    """In a fresh process (kernels are per process): a WallDetector built loads none of the
    image path's compiled kernels nor OpenCV (a fix-level run never needs them); ``warm()``, which
    a real-time loop calls before its first tick, loads every one, each in the one specialization
    a frame calls (a frame of another fan loads none after it), and the detector's RANSAC
    generators and last fix are as before, so its first frame's fix is the same as without."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    code = """if True:
        import json, sys
        from numba.core.dispatcher import Dispatcher
        import core.detect.extent as e, core.detect.fits as f, core.detect.search as s
        from core.detect import WallDetector
        def kernels(loaded):
            return sorted(k for m in (e, f, s) for k, d in vars(m).items()
                          if isinstance(d, Dispatcher) and (d.overloads or not loaded))
        det = WallDetector()
        before = (kernels(True), 'cv2' in sys.modules, det.state()['_rng'])
        det.warm()
        def loaded():
            return {k: len(d.overloads) for m in (e, f, s) for k, d in vars(m).items()
                    if isinstance(d, Dispatcher) and d.overloads}
        warm_loads = loaded()
        import numpy as np
        from core.messages import SonarFrame
        bearings = np.radians(np.linspace(-65.0, 65.0, 256))    # a paper-like fan, not warm's
        image = np.zeros((500, bearings.size), np.uint8)
        rows = (6.0 / np.cos(bearings) / 0.04).astype(int)
        for k in range(4):
            image[np.minimum(rows + k, 499), np.arange(bearings.size)] = 255
        WallDetector().detect(SonarFrame(0.0, image, bearings, 0.0, 0.04, source="test"))
        print(json.dumps([before[0], before[1], kernels(True), kernels(False), 'cv2' in sys.modules,
                          det.state()['_rng'] == before[2], det.last_accepted is None,
                          warm_loads, loaded()]))
    """
    env = dict(os.environ, PYTHONPATH=str(root))
    out = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True,
                         text=True, timeout=120)
    (built, cv2_built, warmed, every, cv2_warm, same_rng, no_fix, warm_loads,
     after_frame) = json.loads(out.stdout.strip().splitlines()[-1])
    assert built == [] and not cv2_built
    # compiled into their only callers, never dispatched on their own: _tls (into _ransac),
    # _search and _points (into _returns), core.blas's gemv (into _extent_and_ends_nb)
    inner = ("_tls", "_search", "_points", "gemv")
    assert warmed == [k for k in every if k not in inner] and len(warmed) == 6 and cv2_warm
    assert same_rng and no_fix
    # one specialization each (~10 ms CPU a load), the one a frame calls: a frame of another
    # fan and size loads none
    assert set(warm_loads.values()) == {1} and after_frame == warm_loads
    warm_det, cold = WallDetector(), WallDetector()
    warm_det.warm()
    for seed in (1, 2):   # the first frame and the next: RANSAC's generators draw the same
        frame = render(5.0, 20.0, seed)
        a, b = warm_det.detect(frame), cold.detect(frame)
        assert a.accepted and (a.x, a.psi, a.inliers, a.reason) == (b.x, b.psi, b.inliers, b.reason)


def test_one_call_extent_and_ends_equal_the_three_calls_to_the_bit():
    """An imaging frame's visible extent, its beams' ranges and the ends seen, in the one
    compiled call detect_points makes, are what visible_extent, beam_ranges and ends_seen
    give, to the bit: random fans and walls with ends in the fan, strays off the line,
    returns on further lines, trims of 0-2 and 1-4 end beams."""
    from core.detect.extent import (along_axis, beam_ranges, ends_seen, extent_and_ends,
                                    visible_extent)
    rng = np.random.default_rng(5)
    seen = 0
    for case in range(400):
        bearings = np.unique(rng.uniform(-1.2, 1.2, int(rng.integers(8, 300))))
        d = np.stack([np.cos(bearings), np.sin(bearings)], axis=1)
        psi = rng.uniform(-0.8, 0.8)
        n, c = np.array([math.cos(psi), -math.sin(psi)]), rng.uniform(0.5, 8.0)
        pts = d * (c / (d @ n))[:, None]
        s = pts @ along_axis(n)
        lo, hi = np.sort(rng.uniform(-5.0, 5.0, 2))
        keep = ((s >= lo) & (s <= hi)) | (rng.random(bearings.size) < 0.1)
        pts = pts[keep] * rng.uniform(0.97, 1.03, (keep.sum(), 1))
        mask = np.abs(pts @ n - c) < 0.05
        if mask.sum() < 2:
            continue
        elsewhere = (rng.random(pts.shape[0]) < 0.05) & ~mask if case % 2 else None
        trim, n_beams = int(rng.integers(0, 3)), int(rng.integers(1, 5))
        extent, ends = extent_and_ends(pts, mask, n, c, bearings, elsewhere, 0.5, 8.0, 0.05,
                                       trim, n_beams)
        want = visible_extent(pts, mask, n, trim)
        assert extent == want
        assert ends == ends_seen(n, c, want, beam_ranges(pts, bearings, elsewhere), bearings,
                                 0.5, 8.0, 0.05, n_beams)
        seen += any(ends)
    assert seen > 50


def _fix_bits(f: WallFix) -> tuple:
    """A fix's every field but its compute time, arrays as bytes (the further lines too)."""
    others = tuple((ln.x, ln.psi, ln.inliers, ln.angle, ln.corner, ln.corner_s, ln.corner_gap_m,
                    ln.inlier_mask.tobytes()) for ln in f.others)
    return (f.t, f.x, f.psi, f.inliers, f.inlier_ratio, f.rms_m, f.points.tobytes(),
            f.inlier_mask.tobytes(), f.method, f.accepted, f.reason, f.alternatives, f.extent,
            f.end_seen, others, f.nis)


def test_stages_worked_out_elsewhere_give_the_same_fix_also_when_the_prediction_picks_another_line():
    """A frame's first half of detection (frame_stages) worked out by a twin detector and
    handed over through ``ahead``: the same fix to the bit as detecting it whole, whether
    the driving line stays the wall or the prediction picks the further line (the wall's
    extent then worked out again), and the generators left as detecting it whole leaves them."""
    world = World.tank(16.0, 8.0, 30.0)
    eta = np.array([8.0 - 2.5, 4.0 - 2.6, 3.0, 0.0, 0.0, math.radians(45.0)])
    frame = render_in(world, eta, seed=8)
    a = WallDetector().detect(frame)
    assert a.second is not None
    for pred, var in ((None, None), ((a.x, a.psi), (0.01, 0.01)),
                      ((a.second.x, a.second.psi), None), ((a.second.x, a.second.psi), (0.01, 0.01))):
        here, twin, there = WallDetector(), WallDetector(), WallDetector()
        st = twin.frame_stages(frame, wall=True)
        there.ahead = lambda fr, det, st=st, after=twin.rng_states(): (st, after)
        f, g = here.detect(frame, pred, var), there.detect(frame, pred, var)
        assert _fix_bits(f) == _fix_bits(g)
        assert here.rng_states() == there.rng_states()
        if pred is not None and pred[0] == a.second.x:
            assert g.x == pytest.approx(a.second.x, abs=0.02)   # the further line is the wall
