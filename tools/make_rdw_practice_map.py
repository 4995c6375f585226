"""Write the shipped map ``maps/rdw-practice/`` from the vector description of the track below.

    python tools/make_rdw_practice_map.py [--out maps/rdw-practice]

The track (map metres, origin at the raster's lower-left corner, x east, y north): a ring road of two
3 m lanes (road centre lines on a 140 m x 74 m rounded rectangle, corner radius 15 m), cut in two by a
north-south stem road at x = 80. Driving on the right. Both routes leave the start/finish stop line
going north up the stem, choose at the T-junction at its top (``lap-left`` turns left, ``lap-right``
right), drive their half of the ring (with a chicane, so each lap turns both ways) and come back into
the stem at the bottom junction. There the stem has two northbound lanes (left-turners from the west
keep the inner one, right-turners from the east take the outer one) which merge into one over a 25 m
taper. Also: a zebra crossing on each half, and a short dead-end side road on the west side whose
junction box is unmarked.

Everything is drawn from the GeoJSON features this script writes (``lanes.geojson``), so the raster
and the vector layer agree; running it again reproduces ``lanes.png`` bit for bit.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import cv2
import numpy as np

from fgloc.formats.maps import LaneMap, Route, write_map
from fgloc.mapdraw import (
    Arc,
    RasterGrid,
    Shift,
    Straight,
    chain,
    cut,
    line_feature,
    offset_curve,
    offset_segments,
    polygon_feature,
    project,
    rasterize_features,
    rasterize_road,
)

OUT = Path(__file__).resolve().parents[1] / "maps" / "rdw-practice"
RESOLUTION = 0.02          # m/px
EXTENT = (160.0, 94.0)     # m: raster width and height, origin (0, 0); road within x 7..153, y 7..87
STEP = 0.25                # m between vector samples

LANE = 3.0                 # lane width (centre line to edge line, line centres)
LINE_W = 0.10              # edge, centre and lane lines
DASH, GAP = 3.0, 3.0       # dashed lines
STOP_W = 0.30              # stop line
ZEBRA_STRIPE, ZEBRA_GAP, ZEBRA_LEN = 0.5, 0.5, 3.0
ASPHALT_MARGIN = 0.3       # asphalt beyond the outer side of the edge lines

EAST, NORTH, WEST = 0.0, math.pi / 2, math.pi
STEM_X = 80.0              # stem road centre line
STOP_Y = 64.0              # start/finish stop line across the stem's northbound lane
ROUTE_START_Y = STOP_Y - 5.0  # routes start 5 m before it, so the first frames see the line

# ---- chicanes: the bottom-left and top-right arms swing 3.75 m inwards and back (r = 20 m) ---------
CHICANE_R, CHICANE_DEG = 20.0, 25.0
CHICANE_LEN = 4 * CHICANE_R * math.sin(math.radians(CHICANE_DEG))   # 33.8 m along the arm
CHICANE_IN, CHICANE_OUT = 3.0, 41.5 - 3.0 - CHICANE_LEN              # straight before / after, on 41.5 m arms


def chicane(first: int, d: float = 0.0) -> list:
    """The chicane's segments (first turn left: ``first`` = +1, right: -1), offset ``d`` m to the left."""
    t = first * CHICANE_DEG
    return offset_segments([Arc(CHICANE_R, t), Arc(CHICANE_R, -t), Arc(CHICANE_R, -t), Arc(CHICANE_R, t)], d)


# ---- road centre lines (a chain of segments from a start pose) ----------------------------------
LEFT_HALF = ((66.5, 84.0, WEST), [Straight(41.5), Arc(15, 90), Straight(44), Arc(15, 90),
                                  Straight(CHICANE_IN), *chicane(+1), Straight(CHICANE_OUT)])
RIGHT_HALF = ((93.5, 84.0, EAST), [Straight(CHICANE_OUT), *chicane(-1), Straight(CHICANE_IN), Arc(15, -90),
                                   Straight(44), Arc(15, -90), Straight(38.5)])
STEM = ((STEM_X, 23.5, NORTH), [Straight(47)])
STEM_LANE_LINE = ((STEM_X + LANE, 23.5, NORTH), [Straight(9)])     # between the two northbound lanes
STUB_CENTRE = ((16.0, 47.0, EAST), [Straight(9)])                   # dead-end side road off the west side

# ---- edge lines: three continuous solid lines ---------------------------------------------------
OUTER_EDGE = ((80.0, 87.0, WEST), [Straight(55), Arc(18, 90), Straight(44), Arc(18, 90),
                                   Straight(CHICANE_IN), *chicane(+1, -LANE), Straight(CHICANE_OUT + 30 + 38.5),
                                   Arc(18, 90), Straight(44), Arc(18, 90),
                                   Straight(CHICANE_IN), *chicane(+1, -LANE), Straight(CHICANE_OUT + 13.5)])
# West of the stem: the side road's south edge, round the inner edge of the left half (junction
# corners r = 10.5 m, ring corners r = 12 m), back out along the side road's north edge.
LEFT_INNER_EDGE = ((25.0, 44.0, WEST), [Straight(9), Arc(3, 90), Straight(16), Arc(12, 90),
                                        Straight(CHICANE_IN), *chicane(+1, LANE), Straight(CHICANE_OUT),
                                        Arc(10.5, 90), Straight(47), Arc(10.5, 90), Straight(41.5), Arc(12, 90),
                                        Straight(16), Arc(3, 90), Straight(9)])
# East of the stem: the stem's east edge tapers 3 m inwards where its two northbound lanes merge.
RIGHT_INNER_EDGE = ((86.0, 23.5, NORTH), [Straight(9), Shift(25, LANE), Straight(13), Arc(10.5, -90),
                                          Straight(CHICANE_OUT), *chicane(-1, -LANE), Straight(CHICANE_IN),
                                          Arc(12, -90), Straight(44), Arc(12, -90), Straight(38.5), Arc(10.5, -90)])

# ---- unmarked junction boxes (arc-length intervals of the centre lines left without paint) -------
STUB_BOX_Y = (41.0, 53.0)
CROSSINGS = {"crossing-top-left": (45.0, 84.0, EAST), "crossing-east": (150.0, 47.0, NORTH)}

# ---- routes: right-lane centre lines, 1.5 m right of the road centre line ----------------------
ROUTES = {
    "lap-left": ((STEM_X + 1.5, ROUTE_START_Y, NORTH),
                 [Straight(11.5), Arc(15, 90), Straight(41.5), Arc(16.5, 90), Straight(44), Arc(16.5, 90),
                  Straight(CHICANE_IN), *chicane(+1, -1.5), Straight(CHICANE_OUT), Arc(15, 90), Straight(35.5)]),
    "lap-right": ((STEM_X + 1.5, ROUTE_START_Y, NORTH),
                  [Straight(11.5), Arc(12, -90), Straight(CHICANE_OUT), *chicane(-1, -1.5), Straight(CHICANE_IN),
                   Arc(13.5, -90), Straight(44), Arc(13.5, -90), Straight(38.5), Arc(12, -90), Straight(9),
                   Shift(25, LANE), Straight(1.5)]),
}
ROUTE_NOTES = {"lap-left": "stem north, left at the T-junction, anticlockwise round the west half (chicane on "
                           "its bottom arm), left into the stem's inner lane",
               "lap-right": "stem north, right at the T-junction, clockwise round the east half (chicane on its "
                            "top arm), right into the stem's outer lane, which merges left into the inner one"}


# where each chain must end (x, y, heading): a typo in a segment list fails loudly instead of drawing a gap
ENDS = {"LEFT_HALF": (66.5, 10.0, EAST), "RIGHT_HALF": (96.5, 10.0, WEST), "OUTER_EDGE": (80.0, 87.0, WEST),
        "LEFT_INNER_EDGE": (25.0, 50.0, EAST), "RIGHT_INNER_EDGE": (86.0, 23.5, NORTH),
        "lap-left": (STEM_X + 1.5, ROUTE_START_Y, NORTH), "lap-right": (STEM_X + 1.5, ROUTE_START_Y, NORTH)}


def _chain(desc, name: str | None = None):
    c = chain(desc[0], desc[1], STEP)
    if name in ENDS:
        err = c.end_pose - ENDS[name]
        err[2] = (err[2] + math.pi) % (2 * math.pi) - math.pi
        if np.abs(err).max() > 1e-6:
            raise AssertionError(f"{name} ends at {c.end_pose}, expected {ENDS[name]}")
    return c


def _crossing_cuts(points) -> list[tuple[float, float]]:
    """Arc-length intervals of a centre line inside a zebra crossing (plus 1 m either side)."""
    out = []
    for x, y, _ in CROSSINGS.values():
        s, dist = project(points, (x, y))
        if dist < 0.5:
            out.append((s - ZEBRA_LEN / 2 - 1.0, s + ZEBRA_LEN / 2 + 1.0))
    return out


def paint_features() -> list[dict]:
    """Every painted marking of the track, as GeoJSON features in map metres."""
    feats = []
    for name, desc, key in [("outer edge", OUTER_EDGE, "OUTER_EDGE"),
                            ("inner edge west", LEFT_INNER_EDGE, "LEFT_INNER_EDGE"),
                            ("inner edge east", RIGHT_INNER_EDGE, "RIGHT_INNER_EDGE")]:
        feats.append(line_feature(_chain(desc, key).points, "solid", LINE_W, name=name))
    for name, desc, key in [("centre west half", LEFT_HALF, "LEFT_HALF"), ("centre east half", RIGHT_HALF, "RIGHT_HALF"),
                            ("centre stem", STEM, None), ("lane line stem", STEM_LANE_LINE, None),
                            ("centre side road", STUB_CENTRE, None)]:
        pts = _chain(desc, key).points
        gaps = _crossing_cuts(pts)
        if desc is LEFT_HALF:
            gaps += [(project(pts, (10.0, STUB_BOX_Y[1]))[0], project(pts, (10.0, STUB_BOX_Y[0]))[0])]
        for piece in cut(pts, gaps):
            feats.append(line_feature(piece, "dashed", LINE_W, dash=DASH, gap=GAP, name=name))
    feats.append(line_feature([(STEM_X, STOP_Y), (STEM_X + LANE, STOP_Y)], "stop", STOP_W, name="start/finish"))
    for name, (x, y, h) in CROSSINGS.items():
        along, across = np.array([math.cos(h), math.sin(h)]), np.array([-math.sin(h), math.cos(h)])
        n = round(2 * LANE / (ZEBRA_STRIPE + ZEBRA_GAP))
        for i in range(n):
            c = np.array([x, y]) + across * (i - (n - 1) / 2) * (ZEBRA_STRIPE + ZEBRA_GAP)
            a, b = along * ZEBRA_LEN / 2, across * ZEBRA_STRIPE / 2
            feats.append(polygon_feature([c - a - b, c + a - b, c + a + b, c - a + b], "crossing",
                                         width=ZEBRA_STRIPE, name=name))
    return feats


def road_surface(grid: RasterGrid) -> np.ndarray:
    """Asphalt: inside the outer edge and outside both inner edges, ASPHALT_MARGIN beyond the lines."""
    outer = offset_curve(_chain(OUTER_EDGE), -ASPHALT_MARGIN).points          # anticlockwise: right = out
    west = offset_curve(_chain(LEFT_INNER_EDGE), ASPHALT_MARGIN).points       # anticlockwise: left = grass
    east = offset_curve(_chain(RIGHT_INNER_EDGE), -ASPHALT_MARGIN).points     # clockwise: right = grass
    return rasterize_road(grid, polygons=[[outer, west, east]])


def routes() -> dict[str, Route]:
    out = {}
    stop_xy = (STEM_X + 1.5, STOP_Y)
    for name, desc in ROUTES.items():
        c = _chain(desc, name)
        pts = c.points
        crossings = sorted(s for s, d in (project(pts, xy[:2]) for xy in CROSSINGS.values()) if d < LANE)
        out[name] = Route(name, pts, True, {
            "length": round(c.length, 3), "stops": [round(project(pts, stop_xy)[0], 3)],
            "crossings": [round(s, 3) for s in crossings], "junction_choice": name.split("-")[1],
            "description": ROUTE_NOTES[name]})
    return out


LABELS = {"start/finish": (84.0, 63.0), "T-junction": (72.0, 90.0), "merge": (88.0, 45.0),
          "side road": (17.0, 55.0), "zebra": (39.0, 77.0), "zebra ": (137.0, 46.0), "junction": (73.0, 3.0),
          "chicane": (38.0, 24.0), "chicane ": (108.0, 73.0)}


def preview(lane_map: LaneMap, width: int = 1500) -> np.ndarray:
    """BGR picture: grass, asphalt, paint, the routes in colour (lap-left red, lap-right blue, arrows at
    their start in driving direction), labels and a 10 m scale bar."""
    scale = width / lane_map.width
    size = (width, round(lane_map.height * scale))
    road = cv2.resize(lane_map.road, size, interpolation=cv2.INTER_AREA).astype(np.float32)[..., None] / 255
    paint = cv2.resize(lane_map.image, size, interpolation=cv2.INTER_AREA).astype(np.float32)[..., None] / 255
    img = (1 - road) * np.array([60, 140, 70]) + road * np.array([45, 45, 45])
    img = ((1 - paint) * img + paint * 255).astype(np.uint8)
    grid = RasterGrid.of_map(lane_map)

    def px(xy):  # map metres -> preview pixels, fixed point (shift 4)
        return np.round(((grid.world_to_pixel(np.asarray(xy, float)) + 0.5) * scale - 0.5) * 16).astype(np.int32)

    font = cv2.FONT_HERSHEY_SIMPLEX
    for i, ((name, r), colour) in enumerate(zip(lane_map.routes.items(), [(40, 40, 230), (230, 120, 30)])):
        cv2.polylines(img, [px(r.points).reshape(-1, 1, 2)], r.closed, colour, 2, cv2.LINE_AA, shift=4)
        a, b = px(r.points[0]), px(r.points[16])
        cv2.arrowedLine(img, tuple(a), tuple(b), colour, 2, cv2.LINE_AA, shift=4, tipLength=0.5)
        cv2.putText(img, name, (20, 40 + 30 * i), font, 0.8, colour, 2, cv2.LINE_AA)
    for text, xy in LABELS.items():
        c, r = (px(xy) // 16).tolist()
        cv2.putText(img, text.strip(), (c, r), font, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    (c0, r0), (c1, _) = (px([(140.0, 2.5), (150.0, 2.5)]) // 16).tolist()
    cv2.line(img, (c0, r0), (c1, r0), (255, 255, 255), 2)
    cv2.putText(img, "10 m", (c0, r0 - 6), font, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def build(out: Path = OUT) -> Path:
    grid = RasterGrid(RESOLUTION, (0.0, 0.0), (round(EXTENT[1] / RESOLUTION), round(EXTENT[0] / RESOLUTION)))
    feats = paint_features()
    lane_map = LaneMap(rasterize_features(feats, grid), RESOLUTION, grid.origin, feats, routes=routes(),
                       road=road_surface(grid))
    write_map(lane_map, out, comment="Generated by tools/make_rdw_practice_map.py from its track description;\n"
                                     "do not edit by hand: change the tool and run it again.")
    for name in ("lanes.png", "road.png"):       # re-encode at the strongest PNG compression (committed files)
        cv2.imwrite(str(out / name), cv2.imread(str(out / name), cv2.IMREAD_GRAYSCALE),
                    [cv2.IMWRITE_PNG_COMPRESSION, 9])
    cv2.imwrite(str(out / "preview.png"), preview(lane_map), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=OUT, help=f"output map folder (default {OUT})")
    out = build(ap.parse_args().out)
    total = sum(p.stat().st_size for p in out.iterdir())
    print(f"wrote {out} ({total / 1e6:.2f} MB)")


if __name__ == "__main__":
    main()
