"""The fix-level fidelity (sim.sonar.fixlevel, --fidelity fix): detections drawn from the
error statistics measured on the image path match the image path's on the same poses, and
the engine judges them with the detector's own gates."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from core.detect import DetectorConfig, WallDetector
from core.messages import DetectedLine, SonarDetection
from core.mount import MountConfig
from sim.experiments.run import main as run_main
from sim.experiments.run import run_scenario
from sim.scenario import load_scenario
from sim.sonar import SonarConfig, SonarRenderer
from sim.sonar.fixlevel import FixLevelSonar, FixModel, beam_walls
from sim.world import Wall, World
from tools.fix_model import DEPTH_M, DETECTOR, SONAR, draw_pitch

WALL = World((Wall((0.0, 0.0), 0.0, 15.0),), 4.0)   # the scenarios' 30 m wall, 4 m of water
SEED = 11


def _frames_and_draws(x: float, psi_deg: float, band: int, n_image: int, n_fix: int, seed: int):
    """The detector's WallFix on ``n_image`` rendered frames and on ``n_fix`` fix-level
    detections, both judged by a WallDetector predicted at the true pose, at a head pose
    ``x`` m from the wall, ``psi_deg`` off its normal, pitch drawn in |pitch| band ``band``."""
    rng = np.random.default_rng((seed, 9))
    psi = math.radians(psi_deg)
    out = {}
    for kind, n in (("image", n_image), ("fix", n_fix)):
        sonar = (SonarRenderer(SonarConfig(**SONAR), np.random.default_rng(seed)) if kind == "image"
                 else FixLevelSonar(SonarConfig(**SONAR), np.random.default_rng(seed)))
        det = WallDetector(DetectorConfig(**DETECTOR), compare_fits=False)
        fixes = []
        for _ in range(n):
            eta = np.array([-x, 0.0, DEPTH_M, 0.0, draw_pitch(rng, band), psi])
            got = sonar.render(0.0, eta, WALL)
            det.reset()
            fixes.append(det.detect(got, (x, psi)) if kind == "image" else det.judge(got, (x, psi)))
        out[kind] = fixes
    return out


def _agree(a: np.ndarray, b: np.ndarray, what: str) -> None:
    """The bias: means within 4 standard errors of their difference (99.99 %); the spread
    and shape: the two-sample Kolmogorov-Smirnov distance within its 99.9 % critical value
    (the errors are heavy-tailed, so the sd alone is no fair test on 60 frames)."""
    se = math.sqrt(a.var(ddof=1) / a.size + b.var(ddof=1) / b.size)
    assert abs(a.mean() - b.mean()) <= 4.0 * se + 1e-9, \
        f"{what}: mean {a.mean():.5f} (image) vs {b.mean():.5f} (fix), 4 se = {4 * se:.5f}"
    grid = np.sort(np.concatenate([a, b]))
    ks = np.abs(np.searchsorted(np.sort(a), grid, "right") / a.size
                - np.searchsorted(np.sort(b), grid, "right") / b.size).max()
    crit = math.sqrt(-math.log(0.001 / 2) / 2) * math.sqrt((a.size + b.size) / (a.size * b.size))
    assert ks <= crit, (f"{what}: KS distance {ks:.3f} > {crit:.3f} (sd {a.std():.5f} image, "
                        f"{b.std():.5f} fix)")


@pytest.mark.parametrize("x, psi_deg, band", [(2.5, 0.0, 0), (4.0, 20.0, 1), (6.0, -30.0, 2)])
def test_fix_level_statistics_match_the_image_path_on_the_same_poses(x, psi_deg, band):
    got = _frames_and_draws(x, psi_deg, band, n_image=60, n_fix=400, seed=SEED)
    img, fix = got["image"], got["fix"]
    # the detector's failures: the acceptance rate within its binomial confidence interval
    pa = np.mean([f.accepted for f in img])
    pb = np.mean([f.accepted for f in fix])
    se = math.sqrt(max(pa * (1 - pa), 1.0 / len(img)) / len(img) + max(pb * (1 - pb), 1.0 / len(fix)) / len(fix))
    assert abs(pa - pb) <= 4.0 * se, f"accepted {pa:.3f} (image) vs {pb:.3f} (fix)"
    ok_i = [f for f in img if f.accepted]
    ok_f = [f for f in fix if f.accepted]
    _agree(np.array([f.x - x for f in ok_i]), np.array([f.x - x for f in ok_f]), "distance error, m")
    _agree(np.degrees([f.psi - math.radians(psi_deg) for f in ok_i]),
           np.degrees([f.psi - math.radians(psi_deg) for f in ok_f]), "yaw error, deg")
    # inliers: counts, so a one-return shift of their mode is no disagreement the gates could
    # see (KS would call it one); their mean and the share of frames that lose over a tenth
    # of them (a fish shadowing beams) within their confidence intervals
    ni, nf = (np.array([f.inliers for f in ok], float) for ok in (ok_i, ok_f))
    se = math.sqrt(ni.var(ddof=1) / ni.size + nf.var(ddof=1) / nf.size)
    assert abs(ni.mean() - nf.mean()) <= 4.0 * se, f"inliers {ni.mean():.1f} vs {nf.mean():.1f}"
    med = np.median(ni)
    qi, qf = np.mean(ni < 0.9 * med), np.mean(nf < 0.9 * med)
    se = math.sqrt(max(qi * (1 - qi), 1.0 / ni.size) / ni.size + max(qf * (1 - qf), 1.0 / nf.size) / nf.size)
    assert abs(qi - qf) <= 4.0 * se, f"frames losing a tenth of the inliers: {qi:.3f} vs {qf:.3f}"
    for end in (0, 1):
        _agree(np.array([f.extent[end] for f in ok_i]), np.array([f.extent[end] for f in ok_f]),
               f"extent {'low' if end == 0 else 'high'} end, m")


def test_the_image_paths_distance_bias_is_what_the_fix_level_sonar_reproduces():
    """Against an independent figure: the renderer's documented range bias (a wall at 2.5 m
    reads about 1.7 cm short at the first return, sim.sonar's docstring: the slant range and
    the half-bin centroid) is in the fix-level detections too."""
    sonar = FixLevelSonar(SonarConfig(**SONAR), np.random.default_rng(3))
    xs = [sonar.render(0.0, np.array([-2.5, 0.0, DEPTH_M, 0.0, 0.0, 0.0]), WALL).x for _ in range(200)]
    assert -0.025 < np.mean(xs) - 2.5 < -0.010


def test_a_detection_is_judged_by_the_detectors_own_gates():
    det = WallDetector(DetectorConfig(min_range_m=0.8))
    few = SonarDetection(t=1.0, x=2.5, psi=0.0, points=5, inliers=5)
    assert det.judge(few).reason == "too few points (5 < 20)"
    good = SonarDetection(t=1.0, x=2.5, psi=0.0, points=200, inliers=180, rms_m=0.01)
    fix = det.judge(good, (2.5, 0.0))
    assert fix.accepted and fix.x == 2.5 and abs(fix.inlier_ratio - 0.9) < 1e-12
    jumped = SonarDetection(t=1.5, x=3.6, psi=0.0, points=200, inliers=180)
    assert det.judge(jumped, (2.5, 0.0)).reason == "jump 1.10 m > 0.50 m"
    cluttered = SonarDetection(t=2.0, x=2.5, psi=0.0, points=200, inliers=40)
    assert det.judge(cluttered, (2.5, 0.0)).reason == "inlier ratio 0.20 < 0.30"
    with pytest.raises(ValueError, match="inliers"):
        det.judge(SonarDetection(t=2.0, x=2.5, psi=0.0, points=10, inliers=20))


def test_a_detection_and_a_frame_are_corrected_by_the_mount_alike():
    """A head yawed 3 deg on the body in 1530 m/s water read at 1500: both fidelities read the
    wall 2 % near and 3 deg off until the mount's correction (1530 m/s, yaw 3 deg) puts them
    back within the image path's own bias."""
    cfg = SonarConfig(**SONAR, water_sound_speed=1530.0, mount_yaw_deg=3.0)
    mount = MountConfig(sound_speed=1530.0, yaw=math.radians(3.0))
    eta = np.array([-3.0, 0.0, DEPTH_M, 0.0, 0.0, math.radians(10.0)])
    frame = SonarRenderer(cfg, np.random.default_rng(1)).render(0.0, eta, WALL)
    detection = FixLevelSonar(cfg, np.random.default_rng(1)).render(0.0, eta, WALL)
    raw_f = WallDetector(DetectorConfig(**DETECTOR)).detect(frame)
    raw_d = WallDetector(DetectorConfig(**DETECTOR)).judge(detection)
    for raw in (raw_f, raw_d):
        assert abs(raw.x - 3.0 * 1500 / 1530) < 0.03 and abs(math.degrees(raw.psi) - 13.0) < 0.3
    f = WallDetector(DetectorConfig(**DETECTOR)).detect(mount.correct(frame))
    d = WallDetector(DetectorConfig(**DETECTOR)).judge(mount.correct_detection(detection))
    for fix in (f, d):
        assert abs(fix.x - 3.0) < 0.03 and abs(math.degrees(fix.psi) - 10.0) < 0.3
    assert abs(f.x - d.x) < 0.005 and abs(f.psi - d.psi) < math.radians(0.1)


def test_a_corner_ahead_gives_the_second_line_the_engine_turns_on():
    """In a tank 2.5 m from the north wall, the east wall 2 m along: the beams meet both, the
    wall's extent ends at the corner and the second line closes an inner corner on the +s
    side at about 90 deg."""
    tank = World.tank(16.0, 8.0, 4.0)
    p = np.array([8.0 - 2.5, 4.0 - 2.0])
    met = beam_walls(p, 0.0, tank, np.linspace(-math.pi / 3, math.pi / 3, 256), 0.8, 8.0)
    assert [b.index for b in met] == [0, 1]
    assert abs(met[0].s_hi - 2.0) < 0.05 and met[0].end_hi == 2        # CORNER
    sonar = FixLevelSonar(SonarConfig(**SONAR), np.random.default_rng(5))
    dets = [sonar.render(0.0, np.array([*p, DEPTH_M, 0.0, 0.0, 0.0]), tank) for _ in range(200)]
    judged = [WallDetector(DetectorConfig(**DETECTOR)).judge(d, (2.5, 0.0)) for d in dets]
    with_second = [f for f in judged if f.others]
    assert 0.7 < len(with_second) / len(judged) < 0.98      # measured: 0.85 of the frames
    ln = with_second[0].others[0]
    assert ln.inner_corner_side == 1 and abs(abs(math.degrees(ln.angle)) - 90.0) < 3.0
    assert abs(ln.corner_s - 2.0) < 0.2 and abs(ln.x - 2.0) < 0.1


def test_a_model_file_that_is_wrong_is_refused_naming_the_file(tmp_path):
    p = tmp_path / "model.json"
    p.write_text(json.dumps({"version": 1, "x_m": [1.0], "psi_deg": [0.0], "pitch_deg": [2.0],
                             "quantiles": [0.0, 1.0], "cells": {"p_fail": [[[0.0, 0.0]]]}}),
                 encoding="utf-8")
    with pytest.raises(ValueError, match=r"model\.json: cells: no fail_points_mean"):
        FixModel.load(p)
    p.write_text("{not json", encoding="utf-8")
    with pytest.raises(ValueError, match=r"model\.json: cannot read"):
        FixModel.load(p)


def test_a_run_at_fix_fidelity_follows_the_wall_as_at_image_and_says_so():
    sc = load_scenario("paper-calm")
    fix = run_scenario(sc, 3, 60.0, keep_series=False, fidelity="fix")["summary"]
    img = run_scenario(sc, 3, 60.0, keep_series=False)["summary"]
    assert fix["fidelity"] == "fix" and img["fidelity"] == "image"
    assert fix["fixes_accepted"] == img["fixes_accepted"] == 120
    # the same loop on the same seed: the same figures to within the detections' own spread
    assert abs(fix["ex_rms_m"] - img["ex_rms_m"]) < 0.003
    assert abs(fix["epsi_rms_deg"] - img["epsi_rms_deg"]) < 0.05
    assert fix["collisions"] == 0 and fix["final_mode"] == "SERVOING"


def test_record_at_fix_fidelity_is_refused_before_the_run(tmp_path, capsys):
    rc = run_main(["paper-calm", "--fidelity", "fix", "--duration", "5", "--no-defaults",
                   "--record", str(tmp_path / "r.mcap")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "--fidelity fix has no sonar images to record" in err and not (tmp_path / "r.mcap").exists()


def test_a_clutter_storm_takes_inliers_from_a_detection_as_from_a_frame():
    from sim.faults import FaultInjector, parse_faults
    faults = parse_faults([{"kind": "clutter_storm", "start_s": 0.0, "duration_s": 10.0,
                            "blobs": 40}], 20.0)
    inj = FaultInjector(faults, np.random.default_rng(1))
    d = SonarDetection(t=1.0, x=4.0, psi=0.0, points=240, inliers=230,
                       others=(DetectedLine(3.0, 1.5, 30, 1.5, (3.0, 2.0), 2.0, 0.05),))
    out = inj.filter([d])
    assert len(out) == 1 and out[0].inliers < 230 and out[0].points == 240
    assert inj.stats["frames_cluttered"] == 1


def test_tune_at_fix_fidelity_rescores_its_best_trial_at_image_before_writing_out(tmp_path, capsys):
    from sim.experiments.tune import main as tune_main
    from sim.experiments.tune.cost import run_cost
    from sim.experiments.sweep import PAPER_BOUNDS
    out = tmp_path / "best.toml"
    rc = tune_main(["paper-calm", "--param", "kx=0.3:1.5", "--seeds", "1", "--duration", "8",
                    "--trials", "2", "--batch", "2", "--fidelity", "fix", "--dir", str(tmp_path),
                    "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "sonar at fix fidelity" in text
    line = next(ln for ln in text.splitlines() if "re-scored at image fidelity" in ln)
    image_cost = float(line.split("cost ")[1].split()[0])
    # the re-score is the trial's gains run again at image fidelity, as an independent run gives
    best_line = next(ln for ln in text.splitlines() if ln.startswith("best: trial"))
    best = {k.strip(): float(v) for k, v in (p.split("=") for p in best_line.split("): ", 1)[1].split(", "))}
    sc = load_scenario("paper-calm")
    from sim.experiments.tune import with_gains
    run = run_scenario(with_gains(sc, best), 1, 8.0, keep_series=True)
    ref = run_cost("paper-calm", 1, run["summary"], run["series"], PAPER_BOUNDS["paper-calm"]).cost
    assert abs(image_cost - ref) < 5e-5
    head = out.read_text(encoding="utf-8")
    assert "# searched with the sonar at fix fidelity; re-scored at image fidelity: cost" in head


@pytest.mark.parametrize("x, off, psi_deg", [(2.5, 1.5, 0.0), (3.0, 2.0, -10.0)])
def test_a_wall_end_in_view_is_seen_past_as_often_as_on_the_image_path(x, off, psi_deg):
    """The wall's end ``off`` m along from the head (the 30 m wall's +s end): how often the
    fan sees past it and where the extent ends, fix-level draws against fresh renders."""
    eta = np.array([-x, 15.0 - off, DEPTH_M, 0.0, 0.0, math.radians(psi_deg)])
    pred = (x, math.radians(psi_deg))
    got = {}
    for kind, n in (("image", 60), ("fix", 400)):
        sonar = (SonarRenderer(SonarConfig(**SONAR), np.random.default_rng(SEED)) if kind == "image"
                 else FixLevelSonar(SonarConfig(**SONAR), np.random.default_rng(SEED)))
        det = WallDetector(DetectorConfig(**DETECTOR), compare_fits=False)
        fixes = []
        for _ in range(n):
            g = sonar.render(0.0, eta, WALL)
            det.reset()
            fixes.append(det.detect(g, pred) if kind == "image" else det.judge(g, pred))
        got[kind] = fixes
    pi, pf = (np.mean([f.end_seen[1] for f in got[k]]) for k in ("image", "fix"))
    se = math.sqrt(max(pi * (1 - pi), 1.0 / 60) / 60 + max(pf * (1 - pf), 1.0 / 400) / 400)
    assert abs(pi - pf) <= 4.0 * se, f"end seen {pi:.3f} (image) vs {pf:.3f} (fix)"
    hi_i = np.array([f.extent[1] for f in got["image"]])
    hi_f = np.array([f.extent[1] for f in got["fix"]])
    assert abs(np.median(hi_i) - off) < 0.15 and abs(np.median(hi_f) - np.median(hi_i)) < 0.05


def test_a_cells_quantile_draws_and_nearest_cell_are_numpys_interp_and_argmin_to_the_bit():
    """The fix-level sonar draws each figure kept as quantiles on plain floats (the cell's
    quantiles bisected) and finds the nearest grid cell by bisection: on every cell of the
    shipped model, at random levels, at each quantile's own level, at the ends, beyond them
    and at NaN, the draws are np.interp's to the bit (NaN for NaN), and the nearest grid
    point of random and tied distances (midway between two points: the first), beyond the
    grid and infinite or NaN ones is np.argmin's; a model whose levels do not rise still
    draws through np.interp itself."""
    from sim.sonar.fixlevel import _interp, _nearest, default_model
    m = default_model()
    levels = m.quantiles.tolist()
    rng = np.random.default_rng(4)
    extra = [0.0, 1.0, -0.25, 1.5, float(np.nextafter(1.0, 0.0)), 5e-324, math.nan]
    for name in ("x_q", "psi_q", "lo_q", "hi_q"):
        cells = m.cells[name]
        for c in np.ndindex(cells.shape[:3]):
            q = cells[c]
            for u in rng.random(20).tolist() + levels + extra:
                want = float(np.interp(u, m.quantiles, q))
                got = _interp(u, levels, q.tolist())
                assert got == want or (math.isnan(got) and math.isnan(want)), (name, c, u)
                assert m.draw(name, c, u) == got or math.isnan(got)
                assert type(m.draw(name, c, np.float64(u))) is float    # (a numpy draw's u)
    for axis in (m.x_m, m.psi_deg):
        vs = np.concatenate([rng.uniform(axis[0] - 3.0, axis[-1] + 3.0, 4000), axis,
                             (axis[1:] + axis[:-1]) / 2.0, [math.inf, -math.inf, math.nan]])
        for v in vs.tolist():
            assert _nearest(axis.tolist(), v, True) == int(np.argmin(np.abs(axis - v))), v
    falling = FixModel(m.x_m, m.psi_deg, m.pitch_deg, m.cells, m.outliers, m.end, m.second,
                       m.meta, m.quantiles[::-1].copy())
    c = (3, 4, 1)
    assert falling.draw("x_q", c, 0.3) == float(np.interp(0.3, falling.quantiles, m.cells["x_q"][c]))
