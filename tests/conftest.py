"""Shared fixtures. Real data is read from $FGLOC_DATA (default ../shared/data beside the repo) and
tests that need it skip, saying why, where it is absent."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("FGLOC_DATA", REPO.parent / "shared" / "data"))


def data_path(sub: str) -> Path:
    """``DATA/sub``, or skip the calling test with the reason."""
    p = DATA / sub
    if not p.exists():
        pytest.skip(f"real data {p} is absent (set FGLOC_DATA to the shared data folder)")
    return p


@pytest.fixture
def repo() -> Path:
    return REPO
