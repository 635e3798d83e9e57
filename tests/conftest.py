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
