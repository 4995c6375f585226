"""Drawing lane maps: track geometry from segments, and rasterisation of GeoJSON-style paint features.

Geometry is in map metres (x east, y north, heading counter-clockwise from +x, radians). Rasters
follow SPEC.md: row 0 is the top edge (largest y); the continuous pixel coordinate (col, row) has its
integers at pixel centres, the OpenCV drawing convention and that of
:meth:`fgloc.formats.maps.LaneMap.world_to_pixel`.

Track description: a centre line is a chain of :class:`Straight`, :class:`Arc` and :class:`Shift`
segments from a start pose (:func:`chain`), with position and heading continuous at the joints; lane
lines are its offset curves (:func:`offset_curve` on samples, :func:`offset_segments` on segments).

Rasterising (:func:`rasterize_features`, :func:`rasterize_road`): every stroke is turned into its
outline polygon (the polyline offset by +-width/2 with mitred joints) and filled once with
``cv2.fillPoly`` in fixed point (``shift``, 1/256 px), so a line's painted width is its metric width,
not a whole number of pixels as ``cv2.polylines`` thickness would be; anti-aliasing is by supersampling
(:func:`render`), so the raster is the exact union of the shapes with box-filtered edges.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

SHIFT = 8          # fixed-point fraction bits of cv2 drawing coordinates (1/256 px)
MITER_LIMIT = 4.0  # longest mitre as a multiple of the half width (turns up to ~150 degrees)


# ----------------------------------------------------------------------------------------- raster grid
@dataclass(frozen=True)
class RasterGrid:
    """A map raster's geometry: ``resolution`` m/px, ``origin`` = map (x0, y0) of the lower-left corner
    of the lower-left pixel (SPEC), ``shape`` = (H, W) pixels."""

    resolution: float
    origin: tuple[float, float]
    shape: tuple[int, int]

    @classmethod
    def covering(cls, x_min: float, y_min: float, x_max: float, y_max: float, resolution: float) -> RasterGrid:
        """The grid with its lower-left corner at (x_min, y_min) reaching at least to (x_max, y_max)."""
        w = math.ceil((x_max - x_min) / resolution - 1e-9)
        h = math.ceil((y_max - y_min) / resolution - 1e-9)
        return cls(float(resolution), (float(x_min), float(y_min)), (h, w))

    @classmethod
    def of_map(cls, lane_map) -> RasterGrid:
        """The grid of a :class:`fgloc.formats.maps.LaneMap`."""
        return cls(lane_map.resolution, tuple(lane_map.origin), lane_map.image.shape[:2])

    def world_to_pixel(self, xy) -> np.ndarray:
        """Map metres (..., 2) -> continuous (col, row), integers at pixel centres."""
        xy = np.asarray(xy, float)
        col = (xy[..., 0] - self.origin[0]) / self.resolution - 0.5
        row = self.shape[0] - (xy[..., 1] - self.origin[1]) / self.resolution - 0.5
        return np.stack([col, row], axis=-1)

    def pixel_to_world(self, cr) -> np.ndarray:
        """Continuous (col, row) (..., 2) -> map metres."""
        cr = np.asarray(cr, float)
        x = self.origin[0] + (cr[..., 0] + 0.5) * self.resolution
        y = self.origin[1] + (self.shape[0] - cr[..., 1] - 0.5) * self.resolution
        return np.stack([x, y], axis=-1)


# ------------------------------------------------------------------------------------ track geometry
@dataclass(frozen=True)
class Straight:
    length: float  # m


@dataclass(frozen=True)
class Arc:
    radius: float  # m, > 0
    angle: float   # degrees turned; + = left (counter-clockwise), - = right


@dataclass(frozen=True)
class Shift:
    """A lane change: ``length`` m along the start heading while moving ``offset`` m sideways (+ = left)
    on a half-cosine profile, so heading and curvature are continuous with straights at both ends."""

    length: float
    offset: float


Segment = Straight | Arc | Shift


@dataclass
class Curve:
    """A sampled planar curve: ``points`` (N, 2) m, ``heading`` (N,) rad (unwrapped, continuous) and
    signed ``curvature`` (N,) 1/m (+ = turning left)."""

    points: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray

    @property
    def s(self) -> np.ndarray:
        """Arc length (N,) m at each point (cumulative chord length)."""
        return arc_length(self.points)

    @property
    def length(self) -> float:
        return float(self.s[-1])

    @property
    def end_pose(self) -> np.ndarray:
        return np.array([*self.points[-1], self.heading[-1]])

    @property
    def closed(self) -> bool:
        return bool(np.linalg.norm(self.points[-1] - self.points[0]) < 1e-6)


def chain(start, segments: Iterable[Segment], step: float = 0.25) -> Curve:
    """Sample a chain of segments from ``start`` = (x, y, heading), at most ``step`` m apart.

    A chain that ends within 1 um of its start is closed exactly (last point = first point).
    """
    x0, y0, h0 = (float(v) for v in start)
    pts, hs, ks = [np.array([[x0, y0]])], [np.array([h0])], [np.array([0.0])]
    for seg in segments:
        if isinstance(seg, Straight):
            n = max(1, math.ceil(seg.length / step))
            u = np.linspace(0.0, seg.length, n + 1)[1:]
            p = np.stack([x0 + u * math.cos(h0), y0 + u * math.sin(h0)], axis=-1)
            h, k = np.full(n, h0), np.zeros(n)
        elif isinstance(seg, Arc):
            if seg.radius <= 0:
                raise ValueError(f"Arc radius must be positive, got {seg.radius}")
            turn = math.radians(seg.angle)
            length = seg.radius * abs(turn)
            n = max(1, math.ceil(length / step))
            kappa = math.copysign(1.0 / seg.radius, turn)
            h = h0 + kappa * np.linspace(0.0, length, n + 1)[1:]
            p = np.stack([x0 + (np.sin(h) - math.sin(h0)) / kappa, y0 - (np.cos(h) - math.cos(h0)) / kappa], axis=-1)
            k = np.full(n, kappa)
        elif isinstance(seg, Shift):
            n = max(1, math.ceil(seg.length / step))
            L, d = seg.length, seg.offset
            u = np.linspace(0.0, L, n + 1)[1:]
            lat = d * (1 - np.cos(np.pi * u / L)) / 2
            d1 = d * np.pi / (2 * L) * np.sin(np.pi * u / L)
            d2 = d * np.pi**2 / (2 * L**2) * np.cos(np.pi * u / L)
            c, s_ = math.cos(h0), math.sin(h0)
            p = np.stack([x0 + c * u - s_ * lat, y0 + s_ * u + c * lat], axis=-1)
            h = h0 + np.arctan(d1)
            k = d2 / (1 + d1**2) ** 1.5
        else:
            raise TypeError(f"not a track segment: {seg!r}")
        pts.append(p)
        hs.append(h)
        ks.append(k)
        x0, y0, h0 = float(p[-1, 0]), float(p[-1, 1]), float(h[-1])
    curve = Curve(np.concatenate(pts), np.concatenate(hs), np.concatenate(ks))
    if len(curve.curvature) > 1:
        curve.curvature[0] = curve.curvature[1]  # the start point belongs to the first segment
    if len(curve.points) > 2 and np.linalg.norm(curve.points[-1] - curve.points[0]) < 1e-6:
        curve.points[-1] = curve.points[0]
    return curve


def offset_curve(curve: Curve, d: float) -> Curve:
    """The parallel curve ``d`` m to the left (negative: right) of ``curve``."""
    normal = np.stack([-np.sin(curve.heading), np.cos(curve.heading)], axis=-1)
    pts = curve.points + d * normal
    if curve.closed:
        pts[-1] = pts[0]
    return Curve(pts, curve.heading.copy(), curve.curvature / (1 - curve.curvature * d))


def offset_segments(segments: Iterable[Segment], d: float) -> list[Segment]:
    """The segments of the parallel curve ``d`` m to the left (negative: right) of a chain: an arc's
    radius shrinks by ``d`` on the inside of its turn and grows on the outside; straights keep their
    length. A :class:`Shift` is kept as it is (a translated copy, near its parallel for gentle shifts)."""
    out: list[Segment] = []
    for seg in segments:
        if isinstance(seg, Arc):
            out.append(Arc(seg.radius - d * math.copysign(1.0, seg.angle), seg.angle))
        elif isinstance(seg, (Straight, Shift)):
            out.append(seg)
        else:
            raise TypeError(f"not a track segment: {seg!r}")
    return out


def arc_length(points) -> np.ndarray:
    """Cumulative chord length (N,) m along a polyline (N, 2)."""
    p = np.asarray(points, float)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def sub_polyline(points, s0: float, s1: float) -> np.ndarray:
    """The part of a polyline between arc lengths ``s0 < s1`` (clamped), end points interpolated."""
    p = np.asarray(points, float)
    s = arc_length(p)
    s0, s1 = max(s0, 0.0), min(s1, s[-1])
    inner = (s > s0) & (s < s1)
    ends = np.stack([np.interp([s0, s1], s, p[:, 0]), np.interp([s0, s1], s, p[:, 1])], axis=-1)
    return np.concatenate([ends[:1], p[inner], ends[1:]])


def cut(points, intervals: Sequence[tuple[float, float]]) -> list[np.ndarray]:
    """The pieces of a polyline left after removing the arc-length ``intervals`` (gaps in the paint)."""
    s_end = float(arc_length(points)[-1])
    pieces, s = [], 0.0
    for a, b in sorted(intervals):
        if a > s:
            pieces.append(sub_polyline(points, s, a))
        s = max(s, b)
    if s < s_end:
        pieces.append(sub_polyline(points, s, s_end))
    return pieces


def project(points, xy) -> tuple[float, float]:
    """Arc length along the polyline of the point nearest to ``xy``, and its distance (m)."""
    p = np.asarray(points, float)
    a, d = p[:-1], np.diff(p, axis=0)
    t = np.clip(np.einsum("ij,ij->i", np.asarray(xy, float) - a, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-18), 0, 1)
    q = a + t[:, None] * d
    dist = np.linalg.norm(q - np.asarray(xy, float), axis=1)
    i = int(np.argmin(dist))
    return float(arc_length(p)[i] + t[i] * np.linalg.norm(d[i])), float(dist[i])


def dashes(points, dash: float, gap: float, offset: float = 0.0) -> list[np.ndarray]:
    """Split a polyline into dashes along its arc length: ``dash`` m painted, ``gap`` m empty,
    the first dash starting ``offset`` m before the polyline's start (so ``offset=0`` starts with paint)."""
    if dash <= 0 or gap < 0:
        raise ValueError(f"dash must be > 0 and gap >= 0, got dash={dash}, gap={gap}")
    s_end = float(arc_length(points)[-1])
    period = dash + gap
    starts = np.arange(-offset, s_end, period)
    return [sub_polyline(points, a, a + dash) for a in starts if a + dash > 0 and min(a + dash, s_end) - max(a, 0) > 1e-9]


# ------------------------------------------------------------------------------------------ raster
def _clean(points) -> np.ndarray:
    """Drop repeated consecutive points (zero-length segments have no direction)."""
    p = np.asarray(points, float)[:, :2]
    keep = np.concatenate([[True], np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-9])
    return p[keep]


def _mitre_normals(p: np.ndarray, closed: bool) -> np.ndarray:
    """Left normals (N, 2) at the vertices of a polyline, mitred (scaled by 1/cos of half the turn, at
    most MITER_LIMIT) so that offsetting along them keeps every segment at the same distance."""
    d = np.diff(np.vstack([p, p[:1]]) if closed else p, axis=0)
    t = d / np.linalg.norm(d, axis=1, keepdims=True)
    n_seg = np.stack([-t[:, 1], t[:, 0]], axis=-1)
    if closed:
        n_prev, n_next = np.roll(n_seg, 1, axis=0), n_seg
    else:
        n_prev, n_next = np.vstack([n_seg[:1], n_seg]), np.vstack([n_seg, n_seg[-1:]])
    m = n_prev + n_next
    m /= np.maximum(np.linalg.norm(m, axis=1, keepdims=True), 1e-12)
    return m / np.maximum(np.einsum("ij,ij->i", m, n_next), 1.0 / MITER_LIMIT)[:, None]


def stroke_outline(points, width: float) -> list[np.ndarray]:
    """Outline rings (map metres) of a polyline of the given width: one ring for an open line (butt
    ends), two (outer and inner, filled even-odd) for a closed one. Joints are mitred up to
    MITER_LIMIT; segments shorter than the width on the inside of a sharp turn are not supported."""
    p = _clean(points)
    if len(p) < 2:
        return []
    closed = len(p) > 2 and np.linalg.norm(p[-1] - p[0]) < 1e-9
    if closed:
        p = p[:-1]
    off = 0.5 * width * _mitre_normals(p, closed)
    left, right = p + off, p - off
    return [left, right] if closed else [np.vstack([left, right[::-1]])]


def _signed_area(ring: np.ndarray) -> float:
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _scanline_inset(ring: np.ndarray, inward: float) -> np.ndarray:
    """Move a closed ring (N, 2) in pixel units to undo the growth of cv2's scanline fill, which takes
    the pixels whose centres are within about half a pixel, along the edge's nearer axis, of the shape
    (measured: 0.50 px for axis-aligned edges, 0.36 px at 45 degrees): each edge moves 0.5 max(|n_x|,
    |n_y|) px to the side ``inward`` (+1 or -1 = its left normal's side); vertices join the moved edges."""
    d = np.roll(ring, -1, axis=0) - ring                      # edge i: vertex i -> i+1
    n = np.stack([-d[:, 1], d[:, 0]], axis=-1) / np.linalg.norm(d, axis=1, keepdims=True)
    dist = inward * 0.5 * np.abs(n).max(axis=1)
    n0, d0 = np.roll(n, 1, axis=0), np.roll(dist, 1)          # the edge ending at each vertex
    det = n0[:, 0] * n[:, 1] - n0[:, 1] * n[:, 0]
    safe = np.abs(det) > 1e-6                                 # not (nearly) collinear: intersect the lines
    det_s = np.where(safe, det, 1.0)
    x = (d0 * n[:, 1] - dist * n0[:, 1]) / det_s
    y = (n0[:, 0] * dist - n[:, 0] * d0) / det_s
    avg = 0.5 * (n0 * d0[:, None] + n * dist[:, None])
    shift = np.where(safe[:, None], np.stack([x, y], axis=-1), avg)
    lim = MITER_LIMIT * 0.5
    shift *= np.minimum(1.0, lim / np.maximum(np.linalg.norm(shift, axis=1), 1e-12))[:, None]
    return ring + shift


def _undo_scanline_dilation(rings: list[np.ndarray]) -> list[np.ndarray]:
    """Apply :func:`_scanline_inset` to an even-odd shape (largest ring = exterior, others = holes)
    so that its exterior shrinks and its holes grow."""
    rings = [_clean(r) for r in rings]
    rings = [r[:-1] if np.linalg.norm(r[-1] - r[0]) < 1e-9 else r for r in rings]
    areas = [_signed_area(r) for r in rings]
    outer = int(np.argmax(np.abs(areas)))
    out = []
    for i, (r, a) in enumerate(zip(rings, areas)):
        toward_inside = 1.0 if a > 0 else -1.0           # the left normal points inside a CCW ring
        out.append(_scanline_inset(r, toward_inside if i == outer else -toward_inside))
    return out


def render(grid: RasterGrid, ring_sets: Iterable[Sequence[np.ndarray]], antialias: bool = True,
           supersample: int = 4) -> np.ndarray:
    """Raster (H, W) uint8 of the union of shapes, each a set of rings in map metres filled even-odd.

    Anti-aliasing is by exact box averaging: the shapes are filled binary at ``supersample`` times the
    resolution, a band of rows at a time to bound memory, and reduced with ``cv2.INTER_AREA``.
    (OpenCV's own ``LINE_AA`` fill widens shapes by about a pixel, so painted widths would be wrong.)
    """
    h, w = grid.shape
    k = supersample if antialias else 1
    shapes = []
    for rings in ring_sets:
        px = [(grid.world_to_pixel(np.asarray(r, float)[:, :2]) + 0.5) * k - 0.5 for r in rings if len(r) >= 3]
        if px:
            px = _undo_scanline_dilation(px)   # so that the pixels filled are those with centres inside
            rows = np.concatenate([p[:, 1] for p in px])
            shapes.append((px, rows.min() / k - 1, rows.max() / k + 1))
    out = np.zeros((h, w), np.uint8)
    band = max(1, (1 << 25) // (w * k * k))
    for r0 in range(0, h, band):
        r1 = min(r0 + band, h)
        tile = np.zeros(((r1 - r0) * k, w * k), np.uint8)
        for px, lo, hi in shapes:
            if hi >= r0 and lo <= r1:
                fp = [np.round((p - [0, r0 * k]) * (1 << SHIFT)).astype(np.int32).reshape(-1, 1, 2) for p in px]
                cv2.fillPoly(tile, fp, 255, lineType=cv2.LINE_8, shift=SHIFT)
        out[r0:r1] = tile if k == 1 else cv2.resize(tile, (w, r1 - r0), interpolation=cv2.INTER_AREA)
    return out


def _feature_strokes(feature: dict, index: int) -> list[list[np.ndarray]]:
    """Outline ring sets (map metres) that paint one GeoJSON feature."""
    geom = feature.get("geometry") or {}
    props = feature.get("properties") or {}
    kind = geom.get("type")
    if kind == "Polygon":
        return [[np.asarray(r, float)[:, :2] for r in geom["coordinates"]]]
    if kind not in ("LineString", "MultiLineString"):
        raise ValueError(f"feature {index}: geometry type {kind!r} cannot be drawn (LineString, MultiLineString, Polygon)")
    width = props.get("width")
    if not isinstance(width, (int, float)) or width <= 0:
        raise ValueError(f"feature {index}: a line needs a positive properties.width in metres, got {width!r}")
    lines = [geom["coordinates"]] if kind == "LineString" else geom["coordinates"]
    out = []
    for line in lines:
        pieces = [np.asarray(line, float)[:, :2]]
        if "dash" in props and "gap" in props:
            pieces = dashes(pieces[0], props["dash"], props["gap"], props.get("dash_offset", 0.0))
        out += [stroke_outline(piece, width) for piece in pieces]
    return [rings for rings in out if rings]


def rasterize_features(features: Iterable[dict], grid: RasterGrid, antialias: bool = True) -> np.ndarray:
    """Paint raster (H, W) uint8, 255 = paint, of GeoJSON-style features in map metres: LineStrings of
    ``properties.width`` m (dashed where ``dash`` and ``gap`` lengths in m are given, optional
    ``dash_offset``), Polygons filled."""
    return render(grid, [rings for i, f in enumerate(features) for rings in _feature_strokes(f, i)], antialias)


def rasterize_road(grid: RasterGrid, polygons: Iterable[Sequence[np.ndarray]] = (),
                   centrelines: Iterable[tuple[np.ndarray, float]] = (), antialias: bool = True) -> np.ndarray:
    """Road-surface raster (H, W) uint8, 255 = asphalt: the union of ``polygons`` (each a list of rings
    in map metres, exterior first then holes, filled even-odd) and ``centrelines`` buffered to
    (points, full width in m)."""
    strokes = [stroke_outline(pts, width) for pts, width in centrelines]
    return render(grid, [list(p) for p in polygons] + [s for s in strokes if s], antialias)


def line_feature(points, kind: str, width: float, decimals: int = 4, **props) -> dict:
    """A GeoJSON LineString feature, coordinates rounded to ``decimals`` (0.1 mm by default)."""
    coords = np.round(np.asarray(points, float)[:, :2], decimals).tolist()
    return {"type": "Feature", "properties": {"kind": kind, "width": float(width), **props},
            "geometry": {"type": "LineString", "coordinates": coords}}


def polygon_feature(ring, kind: str, decimals: int = 4, **props) -> dict:
    """A GeoJSON Polygon feature from one exterior ring (closed here if it is not already)."""
    r = np.round(np.asarray(ring, float)[:, :2], decimals)
    if np.any(r[0] != r[-1]):
        r = np.vstack([r, r[:1]])
    return {"type": "Feature", "properties": {"kind": kind, **props},
            "geometry": {"type": "Polygon", "coordinates": [r.tolist()]}}
