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


@pytest.fixture(scope="session")
def sim_clip(tmp_path_factory) -> Path:
    """A short simulated recording of the shipped map (realistic preset, 150 frames = 5 s), rendered
    once per test session and shared (read-only) by the tests that need one."""
    from fgloc.sim import simulate
    out = tmp_path_factory.mktemp("sim") / "clip"
    return simulate(REPO / "maps" / "rdw-practice", out, route="lap-left", conditions="realistic", seed=7,
                    max_frames=150)
