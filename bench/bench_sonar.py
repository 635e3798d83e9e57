"""Benchmark the imaging-sonar renderer (sim/sonar.py).

Usage::

    .venv/bin/python bench/bench_sonar.py [--repeats 40] [--json out.json]

For each resolution it times, interleaved round-robin so that load from other processes
hits every variant alike, the median wall time per frame of:

* ``render``         the default renderer (speckle pool + fresh speckle on hit bins, one
                     compiled pass for speckle, beam overlap and quantisation)
* ``fresh-speckle``  ``speckle_pool=False``: a fresh Exp(1) draw for every pixel
* ``no-speckle``     ``speckle_looks=0``: geometry and the dense mean-image path (a full
                     copy of the static image, then overlap and quantisation)
* ``geometry``       :meth:`SonarRenderer.mean_image` (ray hits + accumulation only)
* ``naive``          a straightforward reference in this file: float64 Exp(1) per pixel,
                     ``np.log10`` and ``np.clip`` on the mean image (what one writes first)

and reports the ratios of the baselines to ``render`` measured in the same process. The
figures are medians on a shared machine: expect them to move with its load (print it).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import time

import numpy as np

from sim.sonar import SonarConfig, SonarRenderer
from sim.world import Post, Wall, World

WORLD = World(walls=(Wall((2.5, 0.0), 0.0), Wall((0.0, 3.0), 90.0, 6.0)), floor_depth=4.0,
              posts=(Post((1.5, -0.6), 0.08),))
ETA = np.array([0.0, 0.0, 0.75, 0.01, 0.02, math.radians(8.0)])

RESOLUTIONS = {
    "paper 256x500 (0.3-8 m)": dict(),
    "gemini 256x3000 (0-25 m, 120 bins/m)": dict(range_start=0.0, range_max=25.0, bin_m=1.0 / 120.0),
}


def naive_frame(renderer: SonarRenderer, rng: np.random.Generator) -> np.ndarray:
    """Reference pipeline: mean image, float64 Exp(1) per pixel, log10, clip, cast."""
    cfg = renderer.config
    mean = renderer.mean_image(ETA, WORLD).astype(np.float64)
    inten = mean * rng.standard_exponential(mean.shape)
    db = 10.0 * np.log10(inten)
    return np.clip(np.rint(255.0 * (db - cfg.db_min) / (cfg.db_max - cfg.db_min)), 0, 255).astype(np.uint8)


def bench_resolution(overrides: dict, repeats: int) -> dict[str, float]:
    base = SonarConfig(**overrides)
    r_main = SonarRenderer(base, np.random.default_rng(1))
    r_fresh = SonarRenderer(SonarConfig(**overrides, speckle_pool=False), np.random.default_rng(1))
    r_none = SonarRenderer(SonarConfig(**overrides, speckle_looks=0), np.random.default_rng(1))
    rng_naive = np.random.default_rng(1)
    variants = {
        "render": lambda: r_main.render(0.0, ETA, WORLD),
        "fresh-speckle": lambda: r_fresh.render(0.0, ETA, WORLD),
        "no-speckle": lambda: r_none.render(0.0, ETA, WORLD),
        "geometry": lambda: r_main.mean_image(ETA, WORLD),
        "naive": lambda: naive_frame(r_main, rng_naive),
    }
    times: dict[str, list[float]] = {k: [] for k in variants}
    for fn in variants.values():      # warm-up (allocations, cv2 first calls)
        fn()
        fn()
    for _ in range(repeats):
        for name, fn in variants.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    return {k: 1000.0 * statistics.median(v) for k, v in times.items()} | {
        "n_bins": r_main.n_bins, "n_beams": r_main.n_beams}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=40, help="timed runs per variant (default 40)")
    ap.add_argument("--json", help="also write the results to this JSON file")
    args = ap.parse_args()
    if args.repeats < 3:
        ap.error("--repeats must be >= 3")
    results: dict = {}
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"sonar render benchmark, {args.repeats} interleaved runs, median ms per frame "
          f"({platform.processor() or platform.machine()}, {os.cpu_count()} cores, load {load:.1f}, "
          f"numpy {np.__version__})")
    for label, overrides in RESOLUTIONS.items():
        res = bench_resolution(overrides, args.repeats)
        results[label] = res
        m = res["render"]
        print(f"\n{label}: {res['n_bins']} bins x {res['n_beams']} beams")
        for k in ("render", "fresh-speckle", "no-speckle", "geometry", "naive"):
            print(f"  {k:14s} {res[k]:8.2f} ms   x{res[k] / m:5.2f} of render")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)


if __name__ == "__main__":
    main()
