"""Repo-level fixtures for suites/ and tests/: where the shared test recordings are."""

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent


def data_root() -> Path:
    """``SLAMSQUEEZE_DATA``, else ``../shared/data`` beside the checkout (the recordings' usual place)."""
    return Path(os.environ.get("SLAMSQUEEZE_DATA") or REPO.parent / "shared" / "data")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    root = data_root()
    if not (root / "tum").is_dir() and not (root / "euroc").is_dir():
        pytest.skip(f"shared recordings not found at {root} (set SLAMSQUEEZE_DATA)")
    return root
