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
