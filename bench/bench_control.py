"""Benchmark of one control step (paper eqs. 7-8): the readable law that runs against the
compiled kernels it replaced.

    .venv/bin/python bench/bench_control.py [--repeats 20000] [--baseline-rev 147f951]

1. ``WallFollower.step`` of :mod:`core.control` (eq. 7, its derivative, eq. 8, integral action
   and saturation in readable numpy) on a servoing state, integral action on.
2. The same step of the compiled (numba, hand-unrolled over packed arrays) ``core/control.py``
   of ``--baseline-rev``, read from git into this process, on the same inputs; skipped with a
   note when git or that revision is not at hand. Both are checked to give the same command.
3. The parts of the readable step: :func:`kinematic_control` (eq. 7),
   :func:`kinematic_control_rates`, :func:`dynamic_control` (eq. 8), :func:`saturate`.

Reported: medians (us) of interleaved runs, the ratio readable / compiled in this process, and
the readable step's share of the 20 ms control period (50 Hz). The budget the lead set: a
step under ~200 us keeps the readable form; the machine is shared, figures are noisy.
"""
from __future__ import annotations

import argparse
import importlib.util
import math
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from core import control  # noqa: E402

#: a servoing state: (x, psi, z, phi, theta, u, v, w, r), m, rad, m/s, rad/s
STATE = (2.62, math.radians(3.0), 0.78, 0.01, -0.02, 0.05, 0.024, -0.01, 0.004)
PERIOD_S = 0.02


def load_baseline(rev: str):
    """The ``core/control.py`` of git revision ``rev`` as a module, or None (and why)."""
    try:
        src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:core/control.py"],
                             capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        return None, f"git show {rev}:core/control.py failed ({e})"
    path = Path(tempfile.mkdtemp(prefix="bench_control_")) / "control_baseline.py"
    path.write_text(src, encoding="utf-8")
    spec = importlib.util.spec_from_file_location("control_baseline", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod, ""


def follower(mod):
    model = mod.NominalModel.from_params()
    return mod.WallFollower(model, mod.Gains(), mod.Setpoint())


def interleaved(fns: dict, repeats: int) -> dict[str, float]:
    """Median time (us) of each function, run interleaved ``repeats`` times."""
    times = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t0)
    return {k: statistics.median(v) * 1e6 for k, v in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=20000)
    ap.add_argument("--baseline-rev", default="147f951",
                    help="git revision whose compiled core/control.py is the reference")
    a = ap.parse_args()
    print(f"python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}")

    readable = follower(control)
    fns = {"readable step": lambda: readable.step(*STATE, dt=PERIOD_S)}
    base, why = load_baseline(a.baseline_rev)
    if base is not None:
        compiled = follower(base)
        compiled.step(*STATE)  # compile (or load the numba cache) outside the timing
        ref, out = compiled.step(*STATE), follower(control).step(*STATE)
        diff = float(np.max(np.abs(ref.tau_raw - out.tau_raw)))
        print(f"same inputs, |tau_raw readable - compiled| max = {diff:.1e} N")
        fns["compiled step"] = lambda: compiled.step(*STATE, dt=PERIOD_S)
    else:
        print(f"compiled reference skipped: {why}")

    g, model = control.Gains(), control.NominalModel.from_params()
    x, psi, z, phi, theta, u, v, w, r = STATE
    sp = control.Setpoint()
    e_x, e_z, e_psi = -(x - sp.x_d), z - sp.z_d, psi - sp.psi_d
    v1_d, r_d = control.kinematic_control(e_x, e_z, e_psi, phi, theta, psi, sp.ydot_d, g)
    v1_s = np.array([u, v + 0.35 * r, w])
    nu_d = control.sonar_to_co(v1_d, r_d, 0.35)
    tau = control.dynamic_control(nu_d, nu_d, (u, v, w, 0.0, 0.0, r), phi, theta, psi,
                                  e_x, e_z, e_psi, model, g)
    fns["  eq. 7 kinematic_control"] = lambda: control.kinematic_control(
        e_x, e_z, e_psi, phi, theta, psi, sp.ydot_d, g)
    fns["  kinematic_control_rates"] = lambda: control.kinematic_control_rates(
        v1_d, phi, theta, psi, v1_s, r, g)
    fns["  eq. 8 dynamic_control"] = lambda: control.dynamic_control(
        nu_d, nu_d, (u, v, w, 0.0, 0.0, r), phi, theta, psi, e_x, e_z, e_psi, model, g)
    fns["  saturate"] = lambda: control.saturate(tau, model.tau_max)

    interleaved(fns, max(1, a.repeats // 20))  # warm-up
    med = interleaved(fns, a.repeats)
    for k, us in med.items():
        print(f"{k:28s} {us:8.2f} us")
    step = med["readable step"]
    print(f"readable step = {step / (PERIOD_S * 1e6) * 100:.2f} % of the {PERIOD_S * 1e3:.0f} ms "
          f"control period")
    if "compiled step" in med:
        print(f"ratio readable / compiled = {step / med['compiled step']:.1f}x "
              f"({step - med['compiled step']:.1f} us more per step, "
              f"{(step - med['compiled step']) / (PERIOD_S * 1e6) * 100:.2f} % of the period)")


if __name__ == "__main__":
    main()
