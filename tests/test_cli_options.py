"""Every numeric option of every subcommand refuses a bad value in one line naming the option,
what was typed and what is expected, exit status 2, before any work is done."""
from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

#: (subcommand's module, the arguments it needs besides the option, the option and value, the line)
CASES = [
    ("core.server", [], ["--seed", "-1"], "sonarservo core: --seed: -1 is negative; expected an integer >= 0"),
    ("core.server", [], ["--seed", "1.5"], "sonarservo core: --seed: '1.5' is not an integer; expected an integer >= 0"),
    ("core.server", [], ["--speed", "0"], "sonarservo core: --speed: 0 is out of bounds (0, 1000]"),
    ("core.server", [], ["--speed", "fast"],
     "sonarservo core: --speed: 'fast' is not a number; expected a number in (0, 1000]"),
    ("core.server", [], ["--warmup", "-5"], "sonarservo core: --warmup: -5 is out of bounds [0, 86400] s"),
    ("core.server", [], ["--rt-priority", "100"],
     "sonarservo core: --rt-priority: 100 is more than 99; expected an integer in [0, 99]"),
    ("core.server", [], ["--parent-pid", "0"],
     "sonarservo core: --parent-pid: 0 is less than 1; expected an integer >= 1"),
    ("console.app", [], ["--seed", "abc"], "sonarservo console: --seed: 'abc' is not an integer; expected an integer >= 0"),
    ("console.app", [], ["--speed", "nan"],
     "sonarservo console: --speed: nan is not a finite number; expected a number in (0, 1000]"),
    ("sim.virtual", ["--link-out", "x.toml"], ["--core-port", "70000"],
     "sonarservo vehicle: --core-port: 70000 is more than 65535; expected an integer in [0, 65535]"),
    ("sim.virtual", ["--link-out", "x.toml"], ["--gcs-port", "-1"],
     "sonarservo vehicle: --gcs-port: -1 is negative; expected an integer in [0, 65535]"),
    ("sim.virtual", ["--link-out", "x.toml"], ["--sonar-port", "1e3"],
     "sonarservo vehicle: --sonar-port: '1e3' is not an integer; expected an integer in [0, 65535]"),
    ("sim.virtual", ["--link-out", "x.toml"], ["--sonar-status-port", "65536"],
     "sonarservo vehicle: --sonar-status-port: 65536 is more than 65535; expected an integer in [0, 65535]"),
    ("sim.virtual", ["--link-out", "x.toml"], ["--seed", "-3"],
     "sonarservo vehicle: --seed: -3 is negative; expected an integer >= 0"),
    ("sim.virtual", ["--link-out", "x.toml"], ["--duration", "0"],
     "sonarservo vehicle: --duration: 0 is too small; expected a number > 0 s"),
    ("sim.virtual", ["--link-out", "x.toml"], ["--speed", "inf"],
     "sonarservo vehicle: --speed: inf is not a finite number; expected a number in (0, 1000]"),
    ("sim.experiments.run", ["paper-calm"], ["--seed", "-1"],
     "sonarservo run: --seed: -1 is negative; expected an integer >= 0"),
    ("sim.experiments.run", ["paper-calm"], ["--duration", "-2"], "sonarservo run: --duration: -2 is out of bounds (0, 86400] s"),
    ("sim.experiments.campaign", ["paper-calm"], ["--runs", "0"],
     "sonarservo campaign: --runs: 0 is less than 1; expected an integer >= 1"),
    ("sim.experiments.campaign", ["paper-calm", "--runs", "2"], ["--seed", "-1"],
     "sonarservo campaign: --seed: -1 is negative; expected an integer >= 0"),
    ("sim.experiments.campaign", ["paper-calm", "--runs", "2"], ["--fault-probability", "2"],
     "sonarservo campaign: --fault-probability: 2 is out of bounds [0, 1]"),
    ("sim.experiments.campaign", ["paper-calm", "--runs", "2"], ["--sonar-loss-in-current", "-0.1"],
     "sonarservo campaign: --sonar-loss-in-current: -0.1 is out of bounds [0, 1]"),
    ("sim.experiments.campaign", ["paper-calm", "--runs", "2"], ["--duration", "1"],
     "sonarservo campaign: --duration: 1 is out of bounds [80, 36000] s"),
    ("sim.experiments.campaign", ["paper-calm", "--runs", "2"], ["--jobs", "0"],
     "sonarservo campaign: --jobs: 0 is less than 1; expected an integer >= 1"),
    ("sim.experiments.campaign", ["paper-calm", "--runs", "2"], ["--worst", "-1"],
     "sonarservo campaign: --worst: -1 is negative; expected an integer >= 0"),
    ("tools.replay", ["x.mcap"], ["--jobs", "3"],
     "sonarservo replay: --jobs: 3 is more than 2; expected an integer in [1, 2]"),
    ("tools.calibrate", ["x.mcap"], ["--standoff", "0"],
     "sonarservo calibrate: --standoff: 0 is out of bounds (0, 120] m"),
    ("sim.experiments.sweep", ["paper-calm"], ["--lhs", "0"],
     "sonarservo sweep: --lhs: 0 is less than 1; expected an integer >= 1"),
    ("sim.experiments.sweep", ["paper-calm"], ["--lhs-seed", "-1"],
     "sonarservo sweep: --lhs-seed: -1 is negative; expected an integer >= 0"),
    ("sim.experiments.sweep", ["paper-calm"], ["--duration", "nan"],
     "sonarservo sweep: --duration: nan is not a finite number; expected a number > 0 s"),
    ("sim.experiments.sweep", ["paper-calm"], ["--jobs", "x"],
     "sonarservo sweep: --jobs: 'x' is not an integer; expected an integer >= 1"),
    ("sim.experiments.tune", ["paper-calm"], ["--trials", "0"],
     "sonarservo tune: --trials: 0 is less than 1; expected an integer >= 1"),
    ("sim.experiments.tune", ["paper-calm"], ["--sampler-seed", "-1"],
     "sonarservo tune: --sampler-seed: -1 is negative; expected an integer >= 0"),
    ("sim.experiments.tune", ["paper-calm"], ["--batch", "1.5"],
     "sonarservo tune: --batch: '1.5' is not an integer; expected an integer >= 1"),
    ("sim.experiments.tune", ["paper-calm"], ["--jobs", "-2"],
     "sonarservo tune: --jobs: -2 is less than 1; expected an integer >= 1"),
    ("sim.experiments.tune", ["paper-calm"], ["--top", "0"],
     "sonarservo tune: --top: 0 is less than 1; expected an integer >= 1"),
    ("core.protocols.decode", ["pd0", "x.bin"], ["--limit", "-1"],
     "sonarservo decode: --limit: -1 is negative; expected an integer >= 0"),
    ("core.protocols.decode", ["pd0", "x.bin"], ["--max-bytes", "0"],
     "sonarservo decode: --max-bytes: 0 is less than 1; expected an integer >= 1"),
    ("core.protocols.decode", ["pd0", "x.bin"], ["--idle-timeout", "0"],
     "sonarservo decode: --idle-timeout: 0 is too small; expected a number > 0 s"),
    ("tools.oculus_import", ["oculus", "a.raw", "out.mcap"], ["--rate", "0"],
     "sonarservo import: --rate: 0 is out of bounds (0, 1000] Hz"),
    ("sim.virtual", ["bluerov2", "--link-out", "x.toml"], ["--ping360-port", "70000"],
     "sonarservo vehicle bluerov2: --ping360-port: 70000 is more than 65535; expected an integer in [0, 65535]"),
    ("sim.virtual", ["bluerov2", "--link-out", "x.toml"], ["--dvl-port", "-1"],
     "sonarservo vehicle bluerov2: --dvl-port: -1 is negative; expected an integer in [0, 65535]"),
    ("sim.virtual", ["bluerov2", "--link-out", "x.toml"], ["--speed", "0"],
     "sonarservo vehicle bluerov2: --speed: 0 is out of bounds (0, 1000]"),
]


def _run(module: str, argv: list[str]) -> int:
    main = importlib.import_module(module).main
    try:
        return int(main(argv) or 0)
    except SystemExit as e:
        return int(e.code or 0)


@pytest.mark.parametrize("module, base, opt, line", CASES, ids=[f"{c[0].rsplit('.', 1)[-1]}{c[2][0]}={c[2][1]}" for c in CASES])
def test_a_bad_numeric_option_is_refused_in_one_line_naming_it(module, base, opt, line, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)            # nothing a parser might write lands in the repository
    assert _run(module, base + opt) == 2
    out = capsys.readouterr()
    assert out.err.splitlines() == [line] and out.out == ""
    assert list(tmp_path.iterdir()) == []  # refused before any work


def test_every_numeric_option_of_every_subcommand_is_in_the_table():
    """A numeric option added later without a bounded type would miss the table: every option
    whose type is a number is one of :func:`core.validate.option`'s and has a case."""
    import argparse
    from sonarservo.cli import SUBCOMMANDS
    via_cli = {"core_main": "core.server", "replay_main": "tools.replay"}
    modules = {via_cli.get(func, module) for module, func, _ in SUBCOMMANDS.values()}
    assert {c[0] for c in CASES} <= modules
    parsers = {}
    for module in sorted(modules):
        mod = importlib.import_module(module)
        captured = {}

        def grab(self, args=None, namespace=None, _c=captured):
            _c["p"] = self
            raise SystemExit(0)
        orig = argparse.ArgumentParser.parse_args
        argparse.ArgumentParser.parse_args = grab
        try:
            try:
                mod.main([])
            except SystemExit:
                pass
        finally:
            argparse.ArgumentParser.parse_args = orig
        if "p" in captured:   # a subcommand that parses no options has none to check
            parsers[module] = captured["p"]
    assert {c[0] for c in CASES} <= set(parsers)
    tested = {(c[0], c[2][0]) for c in CASES}
    for module, p in parsers.items():
        for a in p._actions:
            if a.type in (int, float):
                raise AssertionError(f"{module} {a.option_strings}: an unbounded {a.type.__name__}")
            if getattr(a.type, "__name__", "") in ("integer", "number") and a.option_strings:
                assert (module, a.option_strings[-1]) in tested, (module, a.option_strings)


def test_cli_core_seed_minus_1_names_the_option_in_one_line():
    p = subprocess.run([sys.executable, "-m", "sonarservo", "core", "--seed", "-1"], cwd=REPO,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and p.stderr == "sonarservo core: --seed: -1 is negative; expected an integer >= 0\n"
