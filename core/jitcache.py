"""One guard against stale numba caches for the whole tree: run once a process, at import.

numba keys a cached function on its OWN source file: a cached ``f`` in ``a.py`` that calls
``inner`` (also ``a.py``) that calls ``h`` in ``c.py`` is loaded from ``a.py``'s cache with
``h`` as it was compiled, however ``c.py`` has changed since, and ``f.recompile()`` does not
help (it reloads ``inner`` from its cache, keyed on the unchanged ``a.py``). No stamp inside
a kernel can mend that. This module mends it from outside: it fingerprints the tree's
sources (:func:`sources_fingerprint`: every ``.py`` of the packages numba caches from, their
paths, sizes and mtimes; no file is read) and compares the fingerprint with the one stamped
in the cache directory at the last change; on a mismatch it deletes the tree's cache files
(``*.nbi``/``*.nbc``) and writes the new stamp, so every cached function is compiled afresh
from today's sources at its first call.

It runs when ``core`` (and ``sim`` and ``tools``, which import this module) is first
imported: before any cached dispatcher can load (numba loads a cache at a function's first
call, not at its decoration). Safe with concurrent processes (pytest-xdist, a campaign's
workers): the stamp is written to a temporary file and moved into place (``os.replace``),
never seen half-written; a process that finds a cache file gone compiles it (numba's cache
treats a missing data file as a miss).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

#: the tree's root (the folder holding ``core/``)
ROOT = Path(__file__).resolve().parents[1]
#: the packages whose sources numba caches from (every ``.py`` of them is fingerprinted)
PACKAGES = ("core", "sim", "tools")
#: the stamp file's name, in the cache directory (:func:`cache_dir`)
STAMP_NAME = "sonarservo-jit-sources.stamp"


def cache_dir(root: Path = ROOT) -> Path:
    """The folder numba writes the tree's caches under: ``numba.config.CACHE_DIR``'s copy of
    the tree's path when ``NUMBA_CACHE_DIR`` is set, else ``root`` itself (the caches in the
    ``__pycache__`` folders beside the sources).

    Parameters
    ----------
    root : Path
        The tree's root.

    Returns
    -------
    Path
    """
    base = os.environ.get("NUMBA_CACHE_DIR", "")
    if not base:
        return root
    # (numba's _UserProvidedCacheLocator: CACHE_DIR joined with the source folder's absolute
    # path, its drive and leading separator dropped)
    return Path(base) / os.path.splitdrive(str(root))[1].lstrip(os.sep)


def _walk(folder: str, out: list) -> None:
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return
    for e in entries:
        name = e.name
        if e.is_dir(follow_symlinks=False):
            if name != "__pycache__" and not name.startswith("."):
                _walk(e.path, out)
        elif name.endswith(".py"):
            st = e.stat()
            out.append(f"{e.path}\0{st.st_size}\0{st.st_mtime_ns}")


def sources_fingerprint(root: Path = ROOT, packages: tuple = PACKAGES) -> str:
    """The fingerprint of the tree's sources: a hash of every ``.py`` file's path, size and
    modification time (ns) under ``root``'s ``packages``. Cheap: one ``stat`` a file.

    Parameters
    ----------
    root : Path
        The tree's root.
    packages : tuple of str
        The package folders under ``root``.

    Returns
    -------
    str
        A hex digest (32 characters).
    """
    items: list = []
    for p in packages:
        _walk(os.path.join(str(root), p), items)
    items.sort()
    return hashlib.blake2b("\n".join(items).encode(), digest_size=16).hexdigest()


def clear_caches(folder: Path, packages: tuple = PACKAGES) -> int:
    """Delete the numba cache files (``*.nbi``, ``*.nbc``) under ``folder``'s ``packages``.
    Returns how many were deleted (a file another process deleted first is skipped)."""
    n = 0
    for p in packages:
        for dirpath, dirnames, filenames in os.walk(folder / p):
            dirnames[:] = [d for d in dirnames if not d.startswith(".")]
            for name in filenames:
                if name.endswith((".nbi", ".nbc")):
                    try:
                        os.unlink(os.path.join(dirpath, name))
                        n += 1
                    except OSError:
                        pass
    return n


def ensure_fresh(root: Path = ROOT, packages: tuple = PACKAGES) -> bool:
    """Clear the tree's numba caches when its sources changed since the stamp was written
    (:func:`sources_fingerprint` against the stamp in :func:`cache_dir`), then stamp.

    Parameters
    ----------
    root : Path
        The tree's root.
    packages : tuple of str
        The package folders under ``root`` holding cached njit functions.

    Returns
    -------
    bool
        True when the caches were cleared (the sources had changed, or no stamp yet).
    """
    folder = cache_dir(root)
    stamp = folder / packages[0] / "__pycache__" / STAMP_NAME
    fp = sources_fingerprint(root, packages)
    try:
        if stamp.read_text() == fp:
            return False
    except OSError:
        pass
    clear_caches(folder, packages)
    try:
        stamp.parent.mkdir(parents=True, exist_ok=True)
        tmp = stamp.with_name(f"{STAMP_NAME}.{os.getpid()}.tmp")
        tmp.write_text(fp)
        os.replace(tmp, stamp)
    except OSError:   # (a read-only tree: numba then caches elsewhere or not at all)
        pass
    return True


_DONE: list = []


def ensure_fresh_once() -> None:
    """:func:`ensure_fresh` for this tree, once a process (every later call returns)."""
    if not _DONE:
        _DONE.append(True)
        ensure_fresh()


ensure_fresh_once()
