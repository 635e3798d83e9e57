"""Shared test fixtures: where the project's reference material lives."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("SONARSERVO_SHARED", REPO.parent / "shared"))


@pytest.fixture(scope="session")
def shared() -> Path:
    """The shared/ folder beside the checkout (paper, specs, reference, data)."""
    if not SHARED.is_dir():
        pytest.fail(f"shared/ reference folder not found at {SHARED} (set SONARSERVO_SHARED)")
    return SHARED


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
