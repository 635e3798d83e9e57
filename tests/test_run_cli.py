"""``sonarservo run`` refuses bad flags with one line naming the flag, before any simulation."""
from __future__ import annotations

import pytest

from sim.experiments.run import main


@pytest.mark.parametrize("args, message", [
    (["--duration", "1e12"], "--duration: 1e+12 is out of bounds (0, 86400] s"),
    (["--duration", "nan"], "--duration: nan is not a finite number"),
    (["--duration", "0"], "--duration: 0 is out of bounds (0, 86400] s"),
    (["--csv", "/nonexistent-dir/series.csv"], "--csv: cannot write '/nonexistent-dir/series.csv'"),
    (["--json", "/nonexistent-dir/m.json"], "--json: cannot write '/nonexistent-dir/m.json'"),
])
def test_bad_flag_fails_in_one_line_naming_it(args, message, capsys):
    assert main(["paper-calm", *args]) == 2
    err = capsys.readouterr().err
    assert err.strip().splitlines() == [f"sonarservo run: {message}" + err.split(message, 1)[1].strip()]
    assert "Traceback" not in err


def test_unwritable_csv_is_refused_before_the_run_starts(tmp_path, capsys):
    rec = tmp_path / "run.mcap"  # the run would create this at its first tick
    assert main(["paper-calm", "--record", str(rec), "--csv", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == f"sonarservo run: --csv: {str(tmp_path)!r} is a directory"
    assert not rec.exists()


def test_vehicle_that_diverges_within_its_bounds_fails_the_run_in_one_line(tmp_path, capsys):
    """Each [vehicle] value inside its bounds, together a 4 kg hull with no damping and 3x
    thrust: it tumbles within seconds. That is a failed run, not a traceback."""
    f = tmp_path / "tumble.toml"
    undamped = "\n".join(f"{k} = 0.0" for k in ("Xu", "Yv", "Zw", "Kp", "Mq", "Nr",
                                                 "Xuu", "Yvv", "Zww", "Kpp", "Mqq", "Nrr"))
    # started 6 m off the wall (at 4 m it reaches the wall first: a collision, also one line)
    f.write_text(f"[run]\nduration_s = 20\n[initial]\nx = 6.0\n[vehicle]\nm = 4.0\nthrust_gain = 3.0\n{undamped}\n")
    assert main([str(f)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("sonarservo run: the simulated vehicle diverged (")


def _run_in_a_fresh_process(tmp_path, args, imported, kernels=False):
    """``sonarservo run paper-calm --no-defaults ARGS --json M`` in a fresh process: its exit
    code, its summary and the sorted modules ``m`` it imported for which the expression
    ``imported`` (of ``m``) holds; with ``kernels``, also the number of specializations
    loaded (from numba's cache) by then of each compiled kernel of ``core`` and ``sim``, by
    ``module.name``."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    summary = tmp_path / "m.json"
    code = ("import sys, json, sonarservo.cli as c\n"
            f"rc = c.main(['run', 'paper-calm', '--no-defaults', *{list(args)!r}, '--json', {str(summary)!r}])\n"
            f"print(json.dumps([rc, sorted(m for m in sys.modules if {imported})]))\n")
    if kernels:
        code += ("print(json.dumps({m + '.' + k: len(d.overloads) for m in list(sys.modules)\n"
                 "                  if m.split('.')[0] in ('core', 'sim')\n"
                 "                  for k, d in vars(sys.modules[m]).items()\n"
                 "                  if type(d).__name__ == 'CPUDispatcher' and d.overloads}))\n")
    env = dict(os.environ, PYTHONPATH=str(root))
    out = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True,
                         text=True, timeout=120)
    lines = out.stdout.strip().splitlines()
    if kernels:
        rc, seen = json.loads(lines[-2])
        return rc, json.loads(summary.read_text()), seen, json.loads(lines[-1])
    rc, seen = json.loads(lines[-1])
    return rc, json.loads(summary.read_text()), seen


def test_a_wall_following_run_does_not_import_what_it_does_not_use(tmp_path):
    """``sonarservo run paper-calm`` in a fresh process: it ran, and it never imported the
    identification fit (an IDENT run's), the command channel's zmq or the DSP-3000 decoder (a
    run with faults'), nor the recording's mcap, the console's textual, optuna or matplotlib."""
    unused_here = ("m.split('.')[0] in ('tools', 'zmq', 'mcap', 'textual', 'optuna', 'matplotlib', "
                   "'dask') or m == 'core.protocols.dsp3000'")
    rc, m, unused = _run_in_a_fresh_process(tmp_path, ['--duration', '0.1'], unused_here)
    assert rc == 0 and m["ticks"] == 5
    assert unused == []


def test_a_fix_fidelity_run_imports_neither_opencv_nor_the_ping360_protocol(tmp_path):
    """``sonarservo run paper-calm --fidelity fix`` in a fresh process sees no image frame and no
    scanning sonar: it ran, and it never imported OpenCV (the detector's smoothing), the Ping360
    protocol (the scan planner's ping timing) nor the first-return search (whose compiled
    kernels WallDetector's construction loaded)."""
    image_or_scan = "m.split('.')[0] == 'cv2' or m in ('core.protocols.ping360', 'core.detect.search')"
    rc, m, unused = _run_in_a_fresh_process(tmp_path, ['--duration', '0.6', '--fidelity', 'fix'],
                                            image_or_scan)
    assert rc == 0 and m["fidelity"] == "fix" and m["ticks"] == 30
    assert unused == []


def test_a_fix_fidelity_run_does_not_import_the_image_sonar_renderer(tmp_path):
    """``sonarservo run paper-calm --fidelity fix`` in a fresh process draws its fixes from the
    fix-level sonar: it ran, and it never imported the image renderer, its ray geometry or its
    quantisation (nor compiled or loaded their kernels); an image run does import them."""
    sonar = "m.startswith('sim.sonar')"
    seen = {}
    for fidelity in ("fix", "image"):
        rc, m, seen[fidelity] = _run_in_a_fresh_process(
            tmp_path, ['--duration', '0.1', '--fidelity', fidelity], sonar)
        assert rc == 0 and m["fidelity"] == fidelity
    image_path = {"sim.sonar.renderer", "sim.sonar.geometry", "sim.sonar.quantise"}
    assert "sim.sonar.fixlevel" in seen["fix"] and not image_path & set(seen["fix"])
    assert image_path <= set(seen["image"])


def test_a_run_loads_each_compiled_kernel_it_calls_in_one_specialization(tmp_path):
    """``sonarservo run paper-calm`` in a fresh process, at fix and at image fidelity (its
    frames rendered and detected, the detector warmed before the first tick): every compiled
    kernel of core and sim it loaded, it loaded in one specialization only (each load from
    numba's cache ~3-20 ms CPU; the detector's warm-up once loaded the first-return search a
    second time, in a one-beam layout no frame calls). A fix run loads none of the image
    path's (renderer, search, fits, extent)."""
    loaded = {}
    for fidelity in ("fix", "image"):
        rc, m, _, loaded[fidelity] = _run_in_a_fresh_process(
            tmp_path, ['--duration', '0.6', '--fidelity', fidelity], "False", kernels=True)
        assert rc == 0 and m["fidelity"] == fidelity
        assert loaded[fidelity] and set(loaded[fidelity].values()) == {1}, loaded[fidelity]
    image_path = ("sim.sonar.renderer.", "core.detect.search.", "core.detect.fits.",
                  "core.detect.extent.")
    assert not [k for k in loaded["fix"] if k.startswith(image_path)]
    assert {"sim.sonar.renderer._ping_nb", "core.detect.search._returns",
            "core.detect.fits._ransac"} <= set(loaded["image"])
    assert {"core.control.control_tick", "core.fusion.dead_reckoning_tick"} <= set(loaded["fix"])
