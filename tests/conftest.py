"""Fixtures shared by every test module."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
#: The real drone sequences and models live beside the checkout (never copied into the repo).
SHARED = REPO.parent / "shared"
SAMPLE_DATA = REPO / "sample_data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    d = SHARED / "data"
    if not d.is_dir():
        pytest.skip(f"real sequences not found at {d}")
    return d


@pytest.fixture(scope="session")
def nanotrack_dir() -> Path:
    d = SHARED / "models" / "nanotrackv2"
    if not d.is_dir():
        pytest.skip(f"NanoTrack models not found at {d}")
    return d
