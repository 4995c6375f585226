"""Shared fixtures. Real data is read from $FGLOC_DATA (default ../shared/data beside the repo) and
tests that need it skip, saying why, where it is absent."""
from __future__ import annotations

import importlib.util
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


def load_script(path: Path):
    """The module of a script that is not in a package (eval/, tools/, the shared checker), loaded from its path."""
    spec = importlib.util.spec_from_file_location(Path(path).stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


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


def oval_track(stop_s: float = 5.0):
    """A small closed two-lane oval as a LaneMap (10 m straights, 8 m radius, 3 m lanes, 2 cm/px) with
    one route `lap` along the right lane and a stop line at arc length ``stop_s``."""
    from fgloc.formats.maps import LaneMap, Route
    from fgloc.mapdraw import (
        Arc,
        RasterGrid,
        Straight,
        chain,
        line_feature,
        offset_curve,
        rasterize_features,
        rasterize_road,
    )
    c = chain((0.0, 0.0, 0.0), [Straight(10.0), Arc(8.0, 180), Straight(10.0), Arc(8.0, 180)])
    feats = [line_feature(offset_curve(c, 3.0).points, "solid", 0.1),
             line_feature(offset_curve(c, -3.0).points, "solid", 0.1),
             line_feature(c.points, "dashed", 0.1, dash=3.0, gap=3.0)]
    lo, hi = c.points.min(0) - 6.0, c.points.max(0) + 6.0
    grid = RasterGrid.covering(lo[0], lo[1], hi[0], hi[1], 0.02)
    route = Route("lap", offset_curve(c, -1.5).points, True, {"stops": [stop_s]})
    return LaneMap(rasterize_features(feats, grid), 0.02, grid.origin, feats, None, {"lap": route},
                   rasterize_road(grid, centrelines=[(c.points, 6.6)]))


def oval_map(folder: Path, stop_s: float = 5.0) -> Path:
    """:func:`oval_track` written as a map folder."""
    from fgloc.formats.maps import write_map
    return write_map(oval_track(stop_s), folder)
