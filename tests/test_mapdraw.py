"""fgloc.mapdraw: track geometry from segments, and rasterisation with metric line widths."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from fgloc.formats import FormatError
from fgloc.formats.maps import LaneMap, read_map, write_map
from fgloc.mapdraw import (
    Arc,
    RasterGrid,
    Shift,
    Straight,
    chain,
    cut,
    dashes,
    line_feature,
    offset_curve,
    offset_segments,
    polygon_feature,
    project,
    rasterize_features,
    rasterize_road,
    sub_polyline,
)

RES = 0.02
GRID = RasterGrid.covering(0.0, 0.0, 12.0, 8.0, RES)     # 600 x 400 px


def painted_width(img: np.ndarray, length: float) -> float:
    """Metres of paint per metre of line: total painted area / line length."""
    return float(img.sum()) / 255 * RES * RES / length


@pytest.mark.parametrize("width", [0.10, 0.30, 0.137])
@pytest.mark.parametrize("heading_deg", [0.0, 90.0, 30.0, 45.0])
def test_line_of_known_width_paints_that_width(width, heading_deg):
    rng = np.random.default_rng(int(width * 1000) + int(heading_deg))
    errors = []
    for _ in range(20):
        start = np.array([3.0, 2.0]) + rng.uniform(0, RES, 2)   # random sub-pixel placement
        h = math.radians(heading_deg)
        img = rasterize_features([line_feature(chain((*start, h), [Straight(4.0)]).points, "solid", width)], GRID)
        errors.append(painted_width(img, 4.0) - width)            # butt ends: area = width * length
    # 4x supersampling quantises each edge to 1/4 px (5 mm): at most 4 mm off, unbiased on average
    assert np.abs(errors).max() < 0.004
    assert abs(np.mean(errors)) < 0.002


def test_line_cross_section_axis_aligned():
    """A 0.10 m line along x at y = 4.0 covers 5 px of a column, symmetric about y = 4.0."""
    img = rasterize_features([line_feature([(1.0, 4.0), (9.0, 4.0)], "solid", 0.10)], GRID)
    col = img[:, 300].astype(float) / 255
    rows = np.flatnonzero(col)
    assert col.sum() == pytest.approx(5.0, abs=0.02)
    centre_y = GRID.pixel_to_world(np.array([0.0, (rows * col[rows]).sum() / col.sum()]))[1]
    assert centre_y == pytest.approx(4.0, abs=1e-3)
    binary = rasterize_features([line_feature([(1.0, 4.003), (9.0, 4.003)], "solid", 0.10)], GRID, antialias=False)
    assert int((binary[:, 300] > 0).sum()) == 5


def test_dashes_have_the_stated_lengths():
    line = chain((1.0, 4.0, 0.0), [Straight(10.0)]).points
    pieces = dashes(line, dash=3.0, gap=2.0)
    lengths = [float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) for p in pieces]
    assert lengths == pytest.approx([3.0, 3.0], abs=1e-9)   # dashes at 0-3, 5-8; the next starts at 10
    img = rasterize_features([line_feature(line, "dashed", 0.10, dash=3.0, gap=2.0)], GRID)
    on = img[GRID.shape[0] - 200].astype(int) > 127          # the row through y = 4.0 - 0.01
    edges = np.flatnonzero(np.diff(on.astype(int)))
    runs = np.diff(edges)                                    # dash, gap, dash in px
    assert runs.tolist() == pytest.approx([150, 100, 150], abs=1)
    assert GRID.pixel_to_world(np.array([edges[0] + 0.5, 0.0]))[0] == pytest.approx(1.0, abs=RES)


def test_dashes_follow_arc_length_on_a_curve():
    arc = chain((6.0, 1.0, 0.0), [Arc(3.0, 180)]).points    # 3 pi = 9.42 m
    pieces = dashes(arc, dash=1.0, gap=1.0, offset=0.5)
    lengths = [float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) for p in pieces]
    assert lengths[0] == pytest.approx(0.5, abs=1e-9)        # the first dash began 0.5 m before the start
    assert lengths[1:-1] == pytest.approx([1.0] * (len(lengths) - 2), abs=1e-9)
    img = rasterize_features([line_feature(arc, "dashed", 0.1, dash=1.0, gap=1.0, dash_offset=0.5)], GRID)
    assert painted_width(img, sum(lengths)) == pytest.approx(0.1, abs=0.002)


def test_pixel_world_round_trip_and_spec_convention():
    m = LaneMap(np.zeros(GRID.shape, np.uint8), RES, GRID.origin)
    xy = np.random.default_rng(0).uniform([0, 0], [12, 8], (100, 2))
    assert np.allclose(GRID.pixel_to_world(GRID.world_to_pixel(xy)), xy, atol=1e-12)
    assert np.allclose(GRID.world_to_pixel(xy), m.world_to_pixel(xy), atol=1e-12)
    # SPEC: pixel (col, row) covers x in [x0 + col res, ...) and y in [y0 + (H-1-row) res, ...)
    img = rasterize_features([polygon_feature([(1, 1), (2, 1), (2, 2), (1, 2)], "other")], GRID)
    h = GRID.shape[0]
    rows, cols = np.nonzero(img)
    assert (cols.min(), cols.max()) == (50, 99)
    assert (rows.min(), rows.max()) == (h - 100, h - 51)
    assert int(img.sum()) == 255 * 50 * 50                   # exactly the square, no blurred rim


def test_chain_closes_and_curves_are_exact():
    rect = chain((0.0, 0.0, 0.0), [Straight(20), Arc(5, 90), Straight(10), Arc(5, 90), Straight(20), Arc(5, 90),
                                   Straight(10), Arc(5, 90)], step=0.25)
    assert rect.closed
    n = math.ceil(5 * math.pi / 2 / 0.25)                    # chords per quarter circle
    assert rect.length == pytest.approx(60 + 4 * n * 2 * 5 * math.sin(math.pi / 4 / n), abs=1e-9)
    assert rect.heading[-1] - rect.heading[0] == pytest.approx(2 * math.pi, abs=1e-12)
    assert np.linalg.norm(np.diff(rect.points, axis=0), axis=1).max() <= 0.25 + 1e-12
    arc = chain((0.0, 0.0, 0.0), [Arc(12, -90)])
    assert np.allclose(np.linalg.norm(arc.points - [0, -12], axis=1), 12.0)
    assert arc.end_pose == pytest.approx([12.0, -12.0, -math.pi / 2], abs=1e-9)
    inner = offset_curve(arc, -1.5)                         # right of a right turn: towards the centre
    assert np.allclose(np.linalg.norm(inner.points - [0, -12], axis=1), 10.5)
    assert inner.curvature == pytest.approx(-1 / 10.5)


def test_offset_segments_give_the_parallel_chain():
    segs = [Straight(4), Arc(10, 40), Arc(8, -70), Straight(2)]
    centre = chain((1.0, 2.0, 0.3), segs, step=0.05)
    for d in (1.5, -3.0):
        direct = chain(offset_curve(centre, d).end_pose, [])      # end of the sampled parallel curve
        start = offset_curve(centre, d).points[0]
        by_segments = chain((*start, 0.3), offset_segments(segs, d), step=0.05)
        assert by_segments.end_pose == pytest.approx(direct.end_pose, abs=1e-9)
    assert offset_segments(segs, 1.5)[1:3] == [Arc(8.5, 40), Arc(9.5, -70)]


def test_shift_is_a_smooth_lane_change():
    c = chain((0.0, 0.0, 0.0), [Straight(5), Shift(25, 3.0), Straight(5)], step=0.1)
    assert c.end_pose == pytest.approx([35.0, 3.0, 0.0], abs=1e-12)
    assert np.abs(np.diff(c.heading)).max() < 0.01           # heading continuous
    assert np.abs(c.curvature).max() == pytest.approx(3.0 * math.pi**2 / (2 * 25**2), rel=1e-3)


def test_cut_sub_polyline_project():
    line = chain((0.0, 0.0, 0.0), [Straight(10)]).points
    pieces = cut(line, [(2.0, 3.0), (7.5, 8.0)])
    assert [(p[0, 0], p[-1, 0]) for p in pieces] == pytest.approx([(0, 2), (3, 7.5), (8, 10)])
    assert sub_polyline(line, 1.3, 4.2)[[0, -1], 0] == pytest.approx([1.3, 4.2])
    assert project(line, (4.3, 2.0)) == pytest.approx((4.3, 2.0))


def test_road_surface_buffers_centre_lines_and_fills_polygons_with_holes():
    centre = chain((2.0, 4.0, 0.0), [Straight(8)]).points
    road = rasterize_road(GRID, centrelines=[(centre, 2.0)])
    assert painted_width(road, 8.0) == pytest.approx(2.0, abs=0.002)
    ring = np.array([(1, 1), (11, 1), (11, 7), (1, 7)], float)
    hole = np.array([(3, 3), (9, 3), (9, 5), (3, 5)], float)
    road = rasterize_road(GRID, polygons=[[ring, hole]])
    assert float(road.sum()) / 255 * RES * RES == pytest.approx(60 - 12, abs=1e-6)


def test_bad_feature_is_refused_with_its_index():
    with pytest.raises(ValueError, match="feature 1: a line needs a positive properties.width"):
        rasterize_features([line_feature([(0, 0), (1, 0)], "solid", 0.1),
                            {"type": "Feature", "properties": {"kind": "solid"},
                             "geometry": {"type": "LineString", "coordinates": [[0, 0], [1, 1]]}}], GRID)


def test_road_raster_round_trips_through_the_map_folder(tmp_path):
    paint = rasterize_features([line_feature([(1, 4), (11, 4)], "solid", 0.1)], GRID)
    road = rasterize_road(GRID, centrelines=[(np.array([(1.0, 4.0), (11.0, 4.0)]), 3.0)])
    write_map(LaneMap(paint, RES, GRID.origin, road=road), tmp_path / "m")
    back = read_map(tmp_path / "m")
    assert np.array_equal(back.road, road) and np.array_equal(back.image, paint)
    assert read_map(write_map(LaneMap(paint, RES, GRID.origin), tmp_path / "plain")).road is None
    cv2.imwrite(str(tmp_path / "m" / "road.png"), road[:100])
    with pytest.raises(FormatError, match="field 'road': road.png is 600x100 px but the lane image is 600x400"):
        read_map(tmp_path / "m")
    (tmp_path / "m" / "road.png").write_bytes((tmp_path / "plain" / "lanes.png").read_bytes()[:40])
    with pytest.raises(FormatError, match="road.png: cannot be read as an image"):
        read_map(tmp_path / "m")
    small = LaneMap(paint, RES, GRID.origin, road=road[:10, :10])
    with pytest.raises(ValueError, match="road surface must be a uint8 array"):
        write_map(small, tmp_path / "bad")
