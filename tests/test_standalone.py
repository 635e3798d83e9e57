"""The repository stands alone: no file in it points at a path outside the checkout.

A clone with nothing beside it must pass ``./dev test``. The tests once read their recordings
from a reference folder beside the checkout; these tests fail if code, tests, docs or the
README name such a folder again, or if a relative Markdown link leaves the repository or
points at nothing. ``.ci/run`` adds the runtime proof: it runs the suite in a fresh clone in an
empty folder.
"""
from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

#: folders that are not the project's text (tools, caches, the environment)
SKIP_DIRS = {".git", ".venv", "__pycache__", ".pytest_cache", "build", "runs", "node_modules"}

#: a path that leaves the checkout for the reference shelf beside it, however it is spelt
OUTSIDE = re.compile(
    r"\.\./+shared\b"                                        # ../shared, ../../shared/...
    r"|/work/shared\b"                                       # the shelf's absolute path
    r"|(?<![\w./-])shared/(?:data|specs|paper|reference|ardusub-sitl|hooks)\b"   # shared/data/...
    r"|\.parent\s*/\s*[\"']shared[\"']"                       # REPO.parent / "shared"
    r"|\bSONARSERVO_SHARED\b"                                # the old environment override
    r"|(?<![\w/])DESIGN\.md\b"                               # a design note that is not in the repository
)

#: relative Markdown links: ``[text](target)``
LINK = re.compile(r"\]\(([^)\s]+)\)")


def project_text_files(root: Path = REPO):
    """Every text file of the project under ``root`` (binary and tool folders skipped)."""
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root)
        if any(part in SKIP_DIRS or part.endswith(".egg-info") for part in rel.parts[:-1]):
            continue
        if not path.is_file() or path.stat().st_size > 4_000_000:
            continue
        try:
            yield rel, path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue  # a binary recording (tests/data) or compiled cache


def outside_references(root: Path = REPO, skip: tuple[Path, ...] = ()) -> list[str]:
    """``FILE:LINE: text`` for every mention of a path outside the checkout."""
    hits = []
    for rel, text in project_text_files(root):
        if rel in skip:
            continue
        for n, line in enumerate(text.splitlines(), 1):
            if OUTSIDE.search(line):
                hits.append(f"{rel}:{n}: {line.strip()[:120]}")
    return hits


def bad_markdown_links(root: Path = REPO) -> list[str]:
    """``FILE: target (why)`` for every relative Markdown link that leaves ``root`` or is missing."""
    bad = []
    for rel, text in project_text_files(root):
        if rel.suffix != ".md":
            continue
        for target in LINK.findall(text):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue  # a URL or an anchor in the same file
            dest = ((root / rel).parent / target.split("#", 1)[0]).resolve()
            if not dest.is_relative_to(root.resolve()):
                bad.append(f"{rel}: {target} (outside the repository)")
            elif not dest.exists():
                bad.append(f"{rel}: {target} (no such file)")
    return bad


def test_no_file_names_a_path_outside_the_repository():
    hits = outside_references(skip=(Path(__file__).resolve().relative_to(REPO),))
    assert not hits, "paths outside the repository:\n" + "\n".join(hits)


def test_markdown_links_stay_inside_the_repository_and_resolve():
    bad = bad_markdown_links()
    assert not bad, "bad links:\n" + "\n".join(bad)


def test_every_data_file_the_tests_read_is_in_the_repository_with_its_origin():
    data = REPO / "tests" / "data"
    readme = (data / "README.md").read_text()
    files = [p for p in data.rglob("*") if p.is_file() and p.name != "README.md"]
    assert len(files) >= 13
    for p in files:
        rel = p.relative_to(data).as_posix()
        assert p.name in readme, f"tests/data/{rel} has no origin or licence entry in tests/data/README.md"


def test_checker_flags_the_shelf_beside_the_checkout_and_links_out_of_it(tmp_path):
    """The scanner itself: each spelling of the outside folder is caught, repository paths are not."""
    shelf = "sha" + "red"  # spelt apart so this file does not match its own pattern
    (tmp_path / "mod.py").write_text(
        f'DATA = REPO.parent / "{shelf}"\n'
        f'CSV = "../{shelf}/reference/run.csv"\n'
        f'SPEC = "see {shelf}/specs/VEHICLE.md"\n'
        f'ABS = "/work/{shelf}/data"\n'
        f'OK = "tests/data/dvl/adcp_auv_51.pd0, docs/VEHICLE.md, a {shelf} 2-core machine, {shelf}/x"\n')
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "A.md").write_text("[in](B.md) [up](../mod.py) [out](../../x.md) [gone](C.md) "
                                             "[web](https://example.org) [here](#top)\n")
    (tmp_path / "docs" / "B.md").write_text("b\n")
    hits = outside_references(tmp_path)
    assert [h.split(":")[1] for h in hits] == ["1", "2", "3", "4"], hits
    assert bad_markdown_links(tmp_path) == ["docs/A.md: ../../x.md (outside the repository)",
                                            "docs/A.md: C.md (no such file)"]
