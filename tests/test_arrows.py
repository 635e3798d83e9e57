"""One-way arrows between the packages: the vehicle's side never depends on the simulator.

``core`` is what runs on the vehicle: it must import neither ``sim`` nor ``console``, at module
level or inside a function. ``console`` only renders and sends commands: it never imports
``sim``. ``sim`` may use ``core`` (it drives the engine in experiments), never ``console``.
Only the composition root ``sonarservo`` (the command) knows all three.

Checked on the source (every ``import`` and ``from ... import`` anywhere in a module, plus
``importlib.import_module("...")`` with a literal name), and on a live interpreter: importing
every ``core`` module loads no ``sim`` or ``console`` module.
"""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FORBIDDEN = {"core": {"sim", "console", "sonarservo"}, "console": {"sim", "sonarservo"},
             "sim": {"console", "sonarservo"}}


def imported_packages(path: Path) -> list[tuple[int, str]]:
    """(line, top-level package) for every import in a module, wherever it is written."""
    tree = ast.parse(path.read_text(), str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name.split(".")[0]) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module.split(".")[0]))
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "import_module"
              and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)):
            out.append((node.lineno, node.args[0].value.split(".")[0]))
    return out


def violations(package: str) -> list[str]:
    bad = []
    for path in sorted((REPO / package).rglob("*.py")):
        for line, top in imported_packages(path):
            if top in FORBIDDEN[package]:
                bad.append(f"{path.relative_to(REPO)}:{line} imports {top}")
    return bad


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_imports_only_along_the_arrows(package):
    assert violations(package) == []


def test_the_checker_sees_an_import_hidden_inside_a_function(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from sim.scenario import build\n    import importlib\n"
                 "    importlib.import_module('console.app')\n")
    assert [t for _, t in imported_packages(f)] == ["sim", "importlib", "console"]


def test_importing_all_of_core_loads_no_simulator_or_console_module():
    code = (
        "import importlib, pkgutil, sys, core\n"
        "for m in pkgutil.walk_packages(core.__path__, 'core.'):\n"
        "    importlib.import_module(m.name)\n"
        "bad = sorted(n for n in sys.modules if n.split('.')[0] in ('sim', 'console', 'textual'))\n"
        "print(' '.join(bad))\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == ""
