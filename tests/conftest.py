"""Test fixtures: the real recordings and reference files the tests read (tests/data/)."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
#: real DVL and sonar recordings and the reference trajectory, with their origin and licences
#: in tests/data/README.md; inside the repository, so a clone with nothing beside it passes
DATA = REPO / "tests" / "data"


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """``tests/data/``: ``dvl/``, ``sonar/``, ``reference/`` (see its README.md)."""
    return DATA


@pytest.fixture(autouse=True, scope="session")
def _no_operator_defaults(tmp_path_factory):
    """Tests never pick up an operator's saved defaults from ~/.config (core.defaults)."""
    path = tmp_path_factory.mktemp("defaults") / "none.toml"
    old = os.environ.get("SONARSERVO_DEFAULTS")
    os.environ["SONARSERVO_DEFAULTS"] = str(path)
    yield
    if old is None:
        os.environ.pop("SONARSERVO_DEFAULTS", None)
    else:
        os.environ["SONARSERVO_DEFAULTS"] = old


#: the test files that take longest, longest first (per-file sums of `--durations=80` on main
#: of session 14, with the slow tests left out, docs/PERFORMANCE.md "The test suite"): run
#: before every other file. With `-n 2 --dist loadfile` a file goes whole to one worker, and
#: xdist's own order (files with the most tests first) handed these few-test long files out
#: last: the other worker idled to the end (the tank run alone, its one 830 s circuit). Other
#: files follow in name order.
LONG_FILES = (
    "test_tank_runs.py", "test_identify.py", "test_console.py", "test_replay.py",
    "test_console_screen.py", "test_sweep.py", "test_paper_runs.py", "test_collision.py",
    "test_actuator_fault.py", "test_campaign.py", "test_lost_wall.py", "test_tuning.py",
    "test_hostile_inputs.py", "test_e2e_link.py", "test_e2e_bluerov2.py", "test_scan_recording.py",
    "test_tune.py", "test_recording_process.py", "test_identify_bluerov2.py",
    "test_foxglove_live.py", "test_console_replay.py", "test_mount.py",
)


def pytest_configure(config):
    if hasattr(config.option, "loadscopereorder"):   # pytest-xdist: keep the order below
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(session, config, items):
    """The files of :data:`LONG_FILES` first, in its order; each file's own tests in theirs."""
    rank = {name: i for i, name in enumerate(LONG_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))
