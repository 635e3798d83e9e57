"""core.jitcache: a change in a callee's file reaches a cached caller in another file."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

from core import jitcache

ROOT = Path(__file__).resolve().parents[1]

_A = textwrap.dedent("""
    from numba import njit
    from pkg.c import h

    @njit(cache=True)
    def inner(x):
        return h(x) + 1.0

    @njit(cache=True)
    def f(x):
        return inner(x) * 2.0
""")


def _c(value: str) -> str:
    return f"from numba import njit\n\n@njit(cache=True)\ndef h(x):\n    return x + {value}\n"


def _run(tree: Path, guard: bool) -> float:
    """pkg.a.f(1.0) in a fresh process (the tree's guard run first when ``guard``)."""
    code = ("import sys; from pathlib import Path; import core.jitcache as j\n"
            f"sys.path.insert(0, {str(tree)!r})\n"
            + (f"j.ensure_fresh(Path({str(tree)!r}), ('pkg',))\n" if guard else "")
            + "from pkg.a import f; print(f(1.0))\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("NUMBA_CACHE_DIR", None)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, timeout=120, check=True)
    return float(out.stdout.split()[-1])


def _tree(tmp_path: Path) -> Path:
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text(_A)
    (pkg / "c.py").write_text(_c("1.0"))
    return tmp_path


def _change_h(tree: Path) -> None:
    c = tree / "pkg" / "c.py"
    st = c.stat()
    c.write_text(_c("10.0"))
    os.utime(c, ns=(st.st_atime_ns, st.st_mtime_ns + 5_000_000_000))


def test_a_callee_changed_in_its_own_file_reaches_the_cached_caller(tmp_path):
    """f -> inner (a.py) -> h (c.py), all cached: h changed from x+1 to x+10 between two
    processes, the second gives (1+10+1)*2 = 24, not the old (1+1+1)*2 = 6. (That the fresh
    caches are kept and used by the next process: the stamp's test below, without a process.)"""
    tree = _tree(tmp_path)
    assert _run(tree, guard=True) == 6.0
    _change_h(tree)
    assert _run(tree, guard=True) == 24.0


def test_without_the_guard_numba_runs_the_stale_callee(tmp_path):
    """The reference: numba alone keys f's cache on a.py, so the changed h is not seen."""
    tree = _tree(tmp_path)
    assert _run(tree, guard=False) == 6.0
    _change_h(tree)
    assert _run(tree, guard=False) == 6.0


def test_the_fingerprint_follows_a_file_and_is_stable(tmp_path):
    tree = _tree(tmp_path)
    fp = jitcache.sources_fingerprint(tree, ("pkg",))
    assert jitcache.sources_fingerprint(tree, ("pkg",)) == fp
    _change_h(tree)
    assert jitcache.sources_fingerprint(tree, ("pkg",)) != fp


def test_a_stamp_matching_the_sources_keeps_the_caches(tmp_path):
    tree = _tree(tmp_path)
    assert jitcache.ensure_fresh(tree, ("pkg",)) is True       # (no stamp yet)
    cache = tree / "pkg" / "__pycache__" / "a.f-9.py311.nbi"
    cache.write_bytes(b"x")
    assert jitcache.ensure_fresh(tree, ("pkg",)) is False
    assert cache.exists()
    _change_h(tree)
    assert jitcache.ensure_fresh(tree, ("pkg",)) is True
    assert not cache.exists()
    assert not list((tree / "pkg" / "__pycache__").glob("*.tmp"))   # (the stamp moved in whole)
