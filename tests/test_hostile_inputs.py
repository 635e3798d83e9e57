"""Hostile and careless input (issue 13 item 5): every value of a link file, a scenario, a
defaults file and an operator command is checked for type, finiteness and range; a bad one
ends in one line naming file, table and key (exit status 2 at the command line), never a
traceback, and nothing is half-applied. (A bad record on a running core's live links:
tests/test_hostile_links.py.)"""
from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from core.defaults import apply_defaults, load_defaults
from core.drivers import HealthTracker
from core.linkfile import LinkFileError, load_linkfile
from sim.scenario import ScenarioError, load_scenario

REPO = Path(__file__).resolve().parents[1]
AUTOPILOT = '[autopilot]\nurl = "udpin:0.0.0.0:14550"\n'


def cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    """``python -m sonarservo ARGS`` as an operator would type it (operator defaults off)."""
    env = dict(os.environ, PYTHONPATH=str(REPO), SONARSERVO_DEFAULTS=str(cwd / "no-defaults.toml"))
    return subprocess.run([sys.executable, "-m", "sonarservo", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=120, env=env)


def command(via_process: bool, *args: str, cwd: Path, capsys) -> subprocess.CompletedProcess:
    """The ``sonarservo`` command run with ARGS: as :func:`cli` (a process of its own, the
    installed command: exit status, no traceback), or (``via_process`` False) its ``main`` in
    this process, stderr captured: the same code from the argument list on, without the
    process's start-up (one case of each command goes through a process)."""
    if via_process:
        return cli(*args, cwd=cwd)
    from sonarservo.cli import main
    capsys.readouterr()
    try:
        rc = main(list(args))
    except SystemExit as exc:     # (an option parser's exit)
        rc = exc.code if isinstance(exc.code, int) else 1
    out, err = capsys.readouterr()
    return subprocess.CompletedProcess(["sonarservo", *args], rc, out, err)


def assert_one_line_error(r: subprocess.CompletedProcess, command: str, *needles: str) -> None:
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith(f"sonarservo {command}: ")
    for n in needles:
        assert n in lines[0], lines[0]


# ------------------------------------------------------------------ link file
LINK_CASES = [
    (AUTOPILOT + "manual_hz = nan\n", "[autopilot] manual_hz: nan is not a finite number"),
    (AUTOPILOT + "rho = nan\n", "[autopilot] rho: nan is not a finite number"),
    (AUTOPILOT + "p_atm_bar = -5\n", "[autopilot] p_atm_bar: -5 is out of bounds [0.5, 1.2] bar"),
    (AUTOPILOT + "ack_timeout_s = 1e300\n",
     "[autopilot] ack_timeout_s: 1e+300 is out of bounds (0, 30] s"),
    (AUTOPILOT + f"baud = {2**63 - 1}\n",
     "[autopilot] baud: 9223372036854775807 is out of bounds [50, 4000000]"),
    (AUTOPILOT + '[dvl]\nport = ""\n', "[dvl] port: '' is empty"),
    (AUTOPILOT + '[gyro]\nport = "/dev/fog"\nstale_s = 1e300\n',
     "[gyro] stale_s: 1e+300 is out of bounds (0, 60] s"),
    ('[autopilot]\nurl = "udpin:0.0.0.0:99999"\n',
     "[autopilot] url: port: 99999 is out of bounds [1, 65535] in 'udpin:0.0.0.0:99999'"),
    ('[autopilot]\nurl = "tcp:localhost"\n', "[autopilot] url: 'tcp:localhost' needs HOST:PORT"),
]


@pytest.mark.parametrize("text, message", LINK_CASES, ids=[
    "manual_hz", "rho", "p_atm_bar", "ack_timeout_s", "baud", "port", "stale_s", "url_port", "url_host"])
def test_link_file_values_that_used_to_pass_are_refused_naming_file_table_and_key(tmp_path, text, message):
    p = tmp_path / "link.toml"
    p.write_text(text)
    with pytest.raises(LinkFileError) as ei:
        load_linkfile(p)
    assert str(ei.value).startswith(f"{p}: {message}")


def test_binary_link_file_is_refused_naming_the_file(tmp_path):
    p = tmp_path / "link.toml"
    p.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\xff\xfe")
    with pytest.raises(LinkFileError, match=r"^" + str(p).replace(".", r"\.")
                       + r": not a text \(UTF-8\) file: byte 0x89 at offset 0$"):
        load_linkfile(p)


@pytest.mark.parametrize("text, needle", [
    (AUTOPILOT + "p_atm_bar = -5\n", "[autopilot] p_atm_bar: -5 is out of bounds"),
    ('[autopilot]\nurl = "udpin:0.0.0.0:99999"\n', "[autopilot] url: port: 99999"),
    (None, "not a text (UTF-8) file"),
], ids=["p_atm_bar", "url_port", "binary"])
def test_hardware_core_with_a_bad_link_file_exits_2_with_one_line(tmp_path, capsys, text, needle):
    p = tmp_path / "link.toml"
    if text is None:
        p.write_bytes(b"\xff\xfe[autopilot]\x00")
    else:
        p.write_text(text)
    r = command(text is None, "core", "--link", str(p), cwd=tmp_path, capsys=capsys)
    assert_one_line_error(r, "core", str(p), needle)


def test_a_device_cannot_be_given_a_stale_time_of_1e300_s():
    with pytest.raises(ValueError, match=r"^dvl.stale_s: 1e\+300 is out of bounds \(0, 60\] s$"):
        HealthTracker("dvl", stale_s=1e300)


# ------------------------------------------------------------------ scenario
SCENARIO_CASES = [
    ("[vehicle]\nthrust_gain = 1e6\n", "[vehicle] thrust_gain: 1e+06 is out of bounds [0.1, 3]"),
    ("[vehicle]\nm = 1e12\n", "[vehicle] m: 1e+12 is out of bounds [4, 400] kg"),
    ("[vehicle]\nr_bg = [0.0, 0.0, 0.0]\n", "[vehicle] r_bg: CG 0 m below CB"),
    ("[vehicle]\nT_thr = 0.001\n", "[vehicle] T_thr: 0.001 s is below 0.02 s"),
    ("[vehicle]\nIz = 0.18\nNrd = 0\nNrr = 90\nthrust_gain = 3\ntau_max = [400, 200, 400, 80]\n",
     "[vehicle] vehicle: its yaw mode is too fast for the 10 ms step"),
    ("[setpoint]\nx_d = 1" + "0" * 400 + "\n", "[setpoint] x_d: 1000000000000000000000000000000000000..."
     " is not a finite number"),
]


@pytest.mark.parametrize("text, message", SCENARIO_CASES,
                         ids=["thrust_gain", "m", "r_bg", "T_thr", "stiff_yaw", "x_d_huge"])
def test_scenario_values_that_broke_the_run_are_refused_naming_file_table_and_key(tmp_path, text, message):
    p = tmp_path / "hostile.toml"
    p.write_text(text)
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    assert str(ei.value).startswith(f"{p}: {message}")
    assert "\n" not in str(ei.value)


@pytest.mark.parametrize("text, message", SCENARIO_CASES[:3] + SCENARIO_CASES[5:] + [
    ('[setpoint]\nx_d = "3.1"\n', "[setpoint] x_d: '3.1' is not a number"),
], ids=["thrust_gain", "m", "r_bg", "x_d_huge", "x_d_text"])
def test_run_with_a_bad_scenario_exits_2_with_one_line(tmp_path, capsys, text, message):
    p = tmp_path / "hostile.toml"
    p.write_text(text)
    r = command(message.startswith("[setpoint] x_d: '3.1'"), "run", str(p), "--duration", "5",
                cwd=tmp_path, capsys=capsys)
    assert_one_line_error(r, "run", f"{p}: {message}")


def _bound_ends():
    from sim.params import DEFAULT_PARAMS, PARAM_BOUNDS, T_THR_MIN
    for key, (lo, hi, _) in PARAM_BOUNDS.items():
        ref = DEFAULT_PARAMS[key]
        if key == "tau_max":
            ends = [[lo * r for r in ref], [hi * r for r in ref]]
        elif key == "r_bg":   # CG as high and as low as the CB allows, and the largest trim
            ends = [[0.0, 0.0, 0.01], [0.0, 0.0, hi], [0.01, 0.0, 0.01], [0.0, -0.2, 0.2]]
        elif key == "r_bb":
            ends = [[0.0, 0.0, 0.03], [0.0, 0.0, lo], [0.04, 0.0, 0.0]]
        elif key == "T_thr":
            ends = [0.0, T_THR_MIN, hi]
        else:
            ends = [lo, hi]
        for v in ends:
            yield pytest.param(key, v, id=f"{key}={v}")


@pytest.mark.parametrize("key, value", list(_bound_ends()))
def test_every_documented_vehicle_bound_flies_a_closed_loop_run(key, value):
    """At each end of each bound the paper-waves run (10 s, from 4 m and 25 deg) integrates
    without leaving the valid state range: the bounds are where the simulator still works."""
    import dataclasses

    from sim.experiments.run import run_scenario
    sc = dataclasses.replace(load_scenario("paper-waves"), vehicle={key: value})
    summary = run_scenario(sc, seed=1, duration=10.0, keep_series=False)["summary"]
    assert summary["duration_s"] == 10.0
    assert math.isfinite(summary["ex_max_m"])


# ------------------------------------------------------------------ operator values
def test_x_d_as_the_string_3_1_is_refused_by_the_engine_and_nothing_is_applied():
    from core.engine import Engine
    from sim.scenario import build
    _, link, cfg = build(load_scenario("paper-calm"), 1)
    eng = Engine(link, cfg)
    ack = eng.command({"op": "set", "values": {"kx": 0.9, "x_d": "3.1"}})
    assert ack == {"ok": False, "op": "set", "error": "x_d: '3.1' is not a number"}
    assert eng.follower.gains.kx == 0.7 and eng.follower.setpoint.x_d == 2.5


def test_x_d_as_the_string_3_1_in_a_defaults_file_is_refused_naming_file_table_and_key(tmp_path):
    from core.engine import EngineConfig
    p = tmp_path / "defaults.toml"
    p.write_text('[gains]\nkx = 0.9\n[setpoint]\nx_d = "3.1"\n')
    cfg = EngineConfig()
    with pytest.raises(ValueError, match=r"^" + str(p).replace(".", r"\.")
                       + r": \[setpoint\] x_d: '3\.1' is not a number$"):
        apply_defaults(cfg, load_defaults(p), str(p))
    assert cfg.gains.kx == EngineConfig().gains.kx


def test_run_with_x_d_3_1_in_the_defaults_file_exits_2_with_one_line(tmp_path):
    p = tmp_path / "defaults.toml"
    p.write_text('[setpoint]\nx_d = "3.1"\n')
    r = cli("run", "paper-calm", "--duration", "5", "--defaults", str(p), cwd=tmp_path)
    assert_one_line_error(r, "run", str(p), "[setpoint] x_d: '3.1' is not a number")
