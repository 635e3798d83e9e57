"""No import circle anywhere in the tree.

The module import graph of ``core``, ``sim``, ``console`` and ``sonarservo`` is built from the
source (``ast``): every ``import`` and ``from ... import`` wherever it is written -- at module
level, inside a function, under ``if TYPE_CHECKING`` -- and ``importlib.import_module`` with a
literal name. An edge goes from a module to the module the statement names: ``from pkg import
name`` to ``pkg.name`` when that is a module, else to ``pkg`` (whose ``__init__`` defines the
name); relative imports are resolved against the importing module's package. A circle is a
strongly connected part of that graph with more than one module; the test names each one as
a path, with the file and line of every import on it.

:data:`KNOWN` lists circles being removed elsewhere, each with its issue (none today),
and an entry that no longer matches a circle fails too, so it goes when its circle does.
"""
from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("core", "sim", "tools", "console", "sonarservo")
#: circles known and being removed elsewhere: frozenset of their modules -> "issue N: ..."
KNOWN: dict[frozenset[str], str] = {}


def module_files(root: Path, packages=PACKAGES) -> dict[str, tuple[Path, bool]]:
    """Dotted module name -> (file, is a package's ``__init__``) for every module under ``root``."""
    out = {}
    for pkg in packages:
        for f in sorted((root / pkg).rglob("*.py")):
            parts = list(f.relative_to(root).with_suffix("").parts)
            is_pkg = parts[-1] == "__init__"
            out[".".join(parts[:-1] if is_pkg else parts)] = (f, is_pkg)
    return out


def _named(node: ast.AST, package: str) -> list[str]:
    """The dotted names an import node names (submodule candidates first for ``from``)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if isinstance(node, ast.ImportFrom):
        if node.level:
            base = package.split(".")[:len(package.split(".")) - (node.level - 1)]
            mod = ".".join(base + ([node.module] if node.module else []))
        else:
            mod = node.module or ""
        return [f"{mod}.{a.name}" for a in node.names] + [mod]
    if (isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "import_module"
            and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
        return [node.args[0].value]
    return []


def _resolve(name: str, modules) -> str | None:
    """The longest module of the tree that ``name`` is or lies in (None: not ours)."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def import_graph(root: Path = REPO, packages=PACKAGES) -> dict[str, dict[str, str]]:
    """Module -> {imported module: "file:line" of the first import of it}."""
    modules = module_files(root, packages)
    graph: dict[str, dict[str, str]] = {}
    for name, (path, is_pkg) in modules.items():
        edges = graph.setdefault(name, {})
        package = name if is_pkg else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            named = _named(node, package)
            if isinstance(node, ast.ImportFrom):  # each name: the submodule if it is one, else the module
                mod = named[-1]
                targets = [n if n in modules else mod for n in named[:-1]]
            else:
                targets = named
            for t in targets:
                r = _resolve(t, modules)
                if r is not None and r != name:
                    edges.setdefault(r, f"{path.relative_to(root)}:{node.lineno}")
    return graph


def circles(graph: dict[str, dict[str, str]]) -> list[list[str]]:
    """One circle per strongly connected part of more than one module, as a path that starts
    and ends at its first module by name (Tarjan's algorithm, then a path within the part)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    parts: list[set[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            part = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                part.add(w)
                if w == v:
                    break
            if len(part) > 1:
                parts.append(part)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    out = []
    for part in parts:
        start = min(part)
        # breadth first within the part: the shortest way back to the start
        prev: dict[str, str] = {}
        frontier, seen, end = [start], {start}, None
        while frontier and end is None:
            nxt = []
            for v in frontier:
                for w in sorted(graph[v]):
                    if w == start:
                        end = v
                        break
                    if w in part and w not in seen:
                        seen.add(w)
                        prev[w] = v
                        nxt.append(w)
                if end is not None:
                    break
            frontier = nxt
        path = [end]
        while path[-1] != start:
            path.append(prev[path[-1]])
        out.append(path[::-1] + [start])
    return sorted(out)


def describe(path: list[str], graph) -> str:
    """'a -> b (a.py:3) -> a (b.py:9)'."""
    return path[0] + "".join(f" -> {b} ({graph[a][b]})" for a, b in zip(path, path[1:]))


def new_circles(graph, known=KNOWN) -> tuple[list[str], list[str]]:
    """(circles not in ``known``, named; entries of ``known`` that match no circle)."""
    found = circles(graph)
    sets = {frozenset(c) for c in found}
    new = [describe(c, graph) for c in found if frozenset(c) not in known]
    stale = [f"{sorted(k)}: {why}" for k, why in known.items() if k not in sets]
    return new, stale


def test_no_import_circle_in_core_sim_console_or_sonarservo():
    graph = import_graph()
    assert {"core.engine", "sim.dynamics", "console.app", "sonarservo.cli"} <= set(graph)
    assert "console.main_screen" in graph["console.app"]  # the graph has the edges it should
    new, stale = new_circles(graph)
    assert not new, "import circles:\n  " + "\n  ".join(new)
    assert not stale, "known circles that are gone (remove them from KNOWN):\n  " + "\n  ".join(stale)


def _tree(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        f = root / rel
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(text)
    return root


def test_a_circle_through_an_import_inside_a_function_is_found_and_named(tmp_path):
    root = _tree(tmp_path, {
        "core/__init__.py": "",
        "core/a.py": "import core.b\n",
        "core/b.py": "def f():\n    from core.c import g\n",
        "core/c.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from core import a\n",
        "core/d.py": "import core.a\n",  # on no circle: imports it, is not imported back
    })
    graph = import_graph(root, ("core",))
    assert circles(graph) == [["core.a", "core.b", "core.c", "core.a"]]
    new, _ = new_circles(graph, {})
    assert new == ["core.a -> core.b (core/a.py:1) -> core.c (core/b.py:2) -> core.a (core/c.py:3)"]


def test_relative_and_package_imports_resolve_to_the_module_named(tmp_path):
    root = _tree(tmp_path, {
        "sim/__init__.py": "from .x import f\n",            # the package imports its submodule,
        "sim/x.py": "from . import y\nfrom .y import h\n",   # which imports a sibling: no circle
        "sim/y.py": "from sim import z\nimport importlib\nimportlib.import_module('sim.w')\n",
        "sim/z.py": "",
        "sim/w.py": "from sim import f\n",                   # a name of the package's __init__
    })
    graph = import_graph(root, ("sim",))
    assert graph["sim"] == {"sim.x": "sim/__init__.py:1"}
    assert set(graph["sim.x"]) == {"sim.y"} and set(graph["sim.y"]) == {"sim.z", "sim.w"}
    assert graph["sim.w"] == {"sim": "sim/w.py:1"}
    assert circles(graph) == [["sim", "sim.x", "sim.y", "sim.w", "sim"]]


def test_a_known_circle_passes_and_a_stale_known_entry_fails(tmp_path):
    root = _tree(tmp_path, {"core/__init__.py": "", "core/a.py": "from core import b\n",
                            "core/b.py": "import core.a\n"})
    graph = import_graph(root, ("core",))
    known = {frozenset({"core.a", "core.b"}): "issue 0: being split"}
    assert new_circles(graph, known) == ([], [])
    gone = {frozenset({"core.a", "core.c"}): "issue 0: fixed"}
    new, stale = new_circles(graph, gone)
    assert new == ["core.a -> core.b (core/a.py:1) -> core.a (core/b.py:1)"]
    assert stale == ["['core.a', 'core.c']: issue 0: fixed"]
