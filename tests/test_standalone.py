"""The repository stands alone: no file in it points at a path outside the checkout.

A clone with nothing beside it must pass ``./dev test``. The tests once read their recordings
from a reference folder beside the checkout; these tests fail if code, tests, docs or the
README name such a folder again, or if a relative Markdown link leaves the repository or
points at nothing. ``.ci/run`` adds the runtime proof: it runs the suite in a fresh clone in an
empty folder.
"""
from __future__ import annotations

import re
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

#: folders that are not the project's text (tools, caches, the environment)
SKIP_DIRS = {".git", ".venv", "__pycache__", ".pytest_cache", "build", "runs", "node_modules"}

#: a folder path that climbs out with ``..`` and then into a folder: resolved from the repository root in
#: code (paths there are relative to the working directory) and from the file's own folder in
#: Markdown; it is an outside reference when it leaves the checkout
CLIMB = re.compile(r"(?<![\w.])((?:\.\./+)+[\w.-]+/[\w./-]*)")
#: other spellings of a place outside the checkout
OUTSIDE = re.compile(
    r"(?<![\w.~])/work/\w"                                  # this workplace's absolute paths
    r"|\b(?:REPO|ROOT)\.parent\b"                           # a folder beside the checkout
    # a reference shelf's recordings, specifications, paper or reference runs cited under a
    # folder that is not one of ours
    r"|(?<![\w./-])(?!(?:core|sim|console|sonarservo|tests|docs|bench)/)[\w-]+/"
    r"(?:data/(?:dvl|sonar)|specs|paper|reference)/"
    r"|(?<![\w/])DESIGN\.md\b"                              # a design note that is not in the repository
)


def _climbs_out(root: Path, rel: Path, target: str) -> bool:
    base = (root / rel).parent if rel.suffix == ".md" else root
    return not (base / target).resolve().is_relative_to(root.resolve())


#: relative Markdown links: ``[text](target)``
LINK = re.compile(r"\]\(([^)\s]+)\)")


def _candidates(root: Path):
    """The project's files: in a git checkout, those git tracks plus untracked ones it does not
    ignore (so caches the test run writes, such as ``.hypothesis/``, are left out); elsewhere
    every file below ``root``, tool folders skipped."""
    try:
        out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                             cwd=root, capture_output=True, check=True, timeout=60).stdout
        if (root / ".git").exists():
            return sorted(root / name for name in out.decode().split("\0") if name)
    except (OSError, subprocess.SubprocessError):
        pass
    return [p for p in sorted(root.rglob("*"))
            if not any(part in SKIP_DIRS or part.endswith(".egg-info")
                       for part in p.relative_to(root).parts[:-1])]


def project_text_files(root: Path = REPO):
    """Every text file of the project under ``root`` (binary files skipped)."""
    for path in _candidates(root):
        rel = path.relative_to(root)
        if not path.is_file() or path.stat().st_size > 4_000_000:
            continue
        try:
            yield rel, path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            continue  # a binary recording (tests/data) or compiled cache


def outside_references(root: Path = REPO) -> list[str]:
    """``FILE:LINE: text`` for every mention of a path outside the checkout."""
    hits = []
    for rel, text in project_text_files(root):
        for n, line in enumerate(text.splitlines(), 1):
            if OUTSIDE.search(line) or any(_climbs_out(root, rel, t) for t in CLIMB.findall(line)):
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
    hits = outside_references()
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


def test_checker_flags_a_folder_beside_the_checkout_and_links_out_of_it(tmp_path):
    """The scanner itself: each spelling of a folder outside is caught, repository paths are
    not (this file is scanned too, so none of its own lines may spell one)."""
    up = ".." + "/"  # kept apart: a literal climb in this file would be flagged, as it should be
    (tmp_path / "mod.py").write_text(
        'DATA = REPO.' 'parent / "reference"\n'
        f'CSV = "{up}reference/run.csv"\n'
        f'DEEP = "{up}{up}x/data/y.pd0"\n'
        'ABS = "/w' 'ork/elsewhere/data"\n'
        'SPEC = "see shelf/' 'specs/VEHICLE.md, and shelf/' 'data/' 'sonar/ping.raw"\n'
        f'OK = "tests/data/dvl/adcp_auv_51.pd0, docs/VEHICLE.md, {up}x.mcap, a 2-core machine"\n')
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "A.md").write_text(f"[in](B.md) [up]({up}mod.py) [out]({up}{up}x.md) [gone](C.md) "
                                             f"[web](https://example.org) [here](#top) see {up}docs/B.md\n")
    (tmp_path / "docs" / "B.md").write_text("b\n")
    hits = outside_references(tmp_path)
    assert [h.split(":")[:2] for h in hits] == [["docs/A.md", "1"], ["mod.py", "1"], ["mod.py", "2"],
                                                ["mod.py", "3"], ["mod.py", "4"], ["mod.py", "5"]], hits
    assert bad_markdown_links(tmp_path) == [f"docs/A.md: {up}{up}x.md (outside the repository)",
                                            "docs/A.md: C.md (no such file)"]
