"""Map folder (``map.yaml`` + lane raster + optional GeoJSON vector layer), ROS map_server style.

Pixel convention used by :meth:`LaneMap.world_to_pixel`: continuous (col, row) with integer values at
pixel centres (the OpenCV ``remap`` convention); row 0 is the top edge (largest y), as SPEC.md says.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
import yaml

from . import FormatError, load_json, load_yaml, number_list, require

LINE_KINDS = ("solid", "dashed", "stop", "crossing", "other")


@dataclass
class LaneMap:
    image: np.ndarray            # (H, W) uint8, 255 = road paint
    resolution: float            # metres per pixel
    origin: tuple[float, float]  # map-frame (x0, y0) of the lower-left corner of the lower-left pixel
    features: list[dict] = field(default_factory=list)  # GeoJSON features (LineString/Polygon), metres
    path: Path | None = None     # folder it was read from
    routes: dict[str, "Route"] = field(default_factory=dict)  # fgloc extension: driveable routes
    road: np.ndarray | None = None  # fgloc extension: (H, W) uint8 road surface, 255 = asphalt, same grid
    labels: np.ndarray | None = None  # fgloc extension: (H, W) uint8 paint class per pixel (0 none), same grid

    def paint_of(self, labels: list[int]) -> "LaneMap":
        """This map with only the paint whose class is in ``labels`` (needs :attr:`labels`)."""
        if self.labels is None:
            raise ValueError(f"the map {self.path} has no paint classes (map.yaml 'labels' or labels.png)")
        keep = np.isin(self.labels, labels)
        return replace(self, image=np.where(keep, self.image, 0).astype(np.uint8))

    @property
    def height(self) -> int:
        return int(self.image.shape[0])

    @property
    def width(self) -> int:
        return int(self.image.shape[1])

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) in metres."""
        x0, y0 = self.origin
        return x0, x0 + self.width * self.resolution, y0, y0 + self.height * self.resolution

    def world_to_pixel(self, xy) -> np.ndarray:
        """Map-frame metres (..., 2) -> continuous (col, row), integers at pixel centres."""
        xy = np.asarray(xy, float)
        col = (xy[..., 0] - self.origin[0]) / self.resolution - 0.5
        row = self.height - (xy[..., 1] - self.origin[1]) / self.resolution - 0.5
        return np.stack([col, row], axis=-1)

    def sample(self, xy, layer: np.ndarray | None = None, outside=0) -> np.ndarray:
        """Values of ``layer`` (any (H, W) array on this map's grid; default the paint :attr:`image`) at the
        nearest pixel of each map-frame point (..., 2); ``outside`` for points off the map."""
        layer = self.image if layer is None else layer
        xy = np.asarray(xy, float)
        cr = np.rint(self.world_to_pixel(xy.reshape(-1, 2))).astype(int)
        inside = (cr[:, 0] >= 0) & (cr[:, 0] < self.width) & (cr[:, 1] >= 0) & (cr[:, 1] < self.height)
        out = np.full(len(cr), outside, dtype=np.result_type(layer.dtype, np.min_scalar_type(outside)))
        out[inside] = layer[cr[inside, 1], cr[inside, 0]]
        return out.reshape(xy.shape[:-1])

    def pixel_to_world(self, cr) -> np.ndarray:
        cr = np.asarray(cr, float)
        x = self.origin[0] + (cr[..., 0] + 0.5) * self.resolution
        y = self.origin[1] + (self.height - cr[..., 1] - 0.5) * self.resolution
        return np.stack([x, y], axis=-1)

    def world_to_pixel_matrix(self) -> np.ndarray:
        """3x3 affine matrix taking homogeneous map metres to (col, row, 1)."""
        r = self.resolution
        return np.array([[1 / r, 0, -self.origin[0] / r - 0.5],
                         [0, -1 / r, self.height + self.origin[1] / r - 0.5],
                         [0, 0, 1]])

    def features_of_kind(self, kind: str) -> list[dict]:
        return [f for f in self.features if f.get("properties", {}).get("kind") == kind]


@dataclass
class Route:
    """A driveable route (fgloc extension to the SPEC map): the lane centre line in driving order."""

    name: str
    points: np.ndarray           # (N, 2) map metres, driving order
    closed: bool = True          # a lap: the last point connects back to the first
    properties: dict = field(default_factory=dict)


def _map_yaml(path: Path) -> Path:
    return path / "map.yaml" if path.is_dir() else path


def read_map(path: str | Path) -> LaneMap:
    """Read a map folder (or its ``map.yaml``)."""
    yml = _map_yaml(Path(path))
    d = load_yaml(yml)
    image_name = require(d, "image", yml, str)
    res = require(d, "resolution", yml, (int, float))
    if res <= 0:
        raise FormatError(yml, f"field 'resolution' must be positive, got {res}")
    origin = number_list(d, "origin", yml, length=(2, 3))
    if len(origin) == 3 and abs(origin[2]) > 1e-12:
        raise FormatError(yml, f"field 'origin' yaw must be 0 (SPEC), got {origin[2]}")
    negate = d.get("negate", 0)
    if negate not in (0, 1):
        raise FormatError(yml, f"field 'negate' must be 0 or 1, got {negate!r}")
    img = _read_gray(yml, "image", image_name, "map image")
    if negate:
        img = 255 - img
    features: list[dict] = []
    if d.get("vector"):
        vpath = yml.parent / require(d, "vector", yml, str)
        features = _read_geojson(vpath)
    routes = _read_routes(yml.parent / require(d, "routes", yml, str)) if d.get("routes") else {}
    road = _read_layer(yml, require(d, "road", yml, str), img.shape) if d.get("road") else None
    labels_name = d.get("labels") or ("labels.png" if (yml.parent / "labels.png").is_file() else None)
    labels = _read_layer(yml, labels_name, img.shape, "labels") if labels_name else None
    return LaneMap(img, float(res), (origin[0], origin[1]), features, yml.parent, routes, road, labels)


def _read_gray(yml: Path, field: str, name: str, what: str) -> np.ndarray:
    """The 8-bit grayscale raster named by ``field`` of map.yaml, or a FormatError naming file and field."""
    path = yml.parent / name
    if not path.is_file():
        raise FormatError(yml, f"field '{field}': {what} {path} does not exist")
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise FormatError(path, f"cannot be read as an image (field '{field}' of map.yaml)")
    return img


def _read_layer(yml: Path, name: str, shape: tuple[int, ...], field: str = "road") -> np.ndarray:
    """Optional raster on the lane raster's grid (fgloc extensions: ``road`` surface, paint ``labels``)."""
    layer = _read_gray(yml, field, name, f"{field} image")
    if layer.shape != shape:
        raise FormatError(yml, f"field '{field}': {name} is {layer.shape[1]}x{layer.shape[0]} px but the "
                               f"lane image is {shape[1]}x{shape[0]}; they must share one grid")
    return layer


def _read_routes(path: Path) -> dict[str, Route]:
    """``routes.geojson``: a FeatureCollection of LineStrings with properties {name, closed, ...}."""
    data = load_json(path, "routes file named by field 'routes' of map.yaml")
    routes: dict[str, Route] = {}
    feats = data.get("features", []) if isinstance(data, dict) else []
    for i, f in enumerate(feats if isinstance(feats, list) else []):
        props = f.get("properties") if isinstance(f, dict) else None
        props = dict(props) if isinstance(props, dict) else {}
        geom = f.get("geometry") if isinstance(f, dict) else None
        geom = geom if isinstance(geom, dict) else {}
        name = props.pop("name", None)
        if not isinstance(name, str) or geom.get("type") != "LineString":
            raise FormatError(path, f"feature {i}: a route needs properties.name and a LineString geometry")
        try:
            pts = np.asarray(geom.get("coordinates"), float)
        except (TypeError, ValueError):
            raise FormatError(path, f"feature {i} ({name}): coordinates must be a list of [x, y] numbers") from None
        if pts.ndim != 2 or pts.shape[0] < 2 or pts.shape[1] < 2 or not np.all(np.isfinite(pts)):
            raise FormatError(path, f"feature {i} ({name}): needs at least 2 points")
        routes[name] = Route(name, pts[:, :2], bool(props.pop("closed", True)), props)
    if not routes:
        raise FormatError(path, "holds no routes")
    return routes


def _read_geojson(path: Path) -> list[dict]:
    data = load_json(path, "vector layer named by field 'vector' of map.yaml")
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection":
        raise FormatError(path, "must be a GeoJSON FeatureCollection")
    feats = data.get("features")
    if not isinstance(feats, list):
        raise FormatError(path, "field 'features' must be a list")
    for i, f in enumerate(feats):
        geom = f.get("geometry") if isinstance(f, dict) else None
        if not isinstance(geom, dict) or geom.get("type") not in ("LineString", "Polygon", "MultiLineString"):
            raise FormatError(path, f"feature {i}: geometry must be a LineString or Polygon")
        props = f.get("properties")
        kind = props.get("kind") if isinstance(props, dict) else None
        if kind not in LINE_KINDS:
            raise FormatError(path, f"feature {i}: properties.kind must be one of {LINE_KINDS}, got {kind!r}")
    return feats


def write_map(m: LaneMap, folder: str | Path, image_name: str = "lanes.png", comment: str | None = None) -> Path:
    """Write ``map.yaml``, the raster and (when there are features) ``lanes.geojson`` into ``folder``;
    also ``routes.geojson`` and ``road.png`` when the map has routes or a road surface."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    img = np.asarray(m.image)
    if img.dtype != np.uint8 or img.ndim != 2:
        raise ValueError("map image must be a 2-D uint8 array")
    if not cv2.imwrite(str(folder / image_name), img):
        raise OSError(f"could not write {folder / image_name}")
    d = {"image": image_name, "resolution": float(m.resolution),
         "origin": [float(m.origin[0]), float(m.origin[1]), 0.0], "negate": 0}
    if m.features:
        d["vector"] = "lanes.geojson"
        (folder / "lanes.geojson").write_text(
            json.dumps({"type": "FeatureCollection", "features": m.features}, indent=1), encoding="utf-8")
    if m.road is not None:
        road = np.asarray(m.road)
        if road.dtype != np.uint8 or road.shape != img.shape:
            raise ValueError(f"road surface must be a uint8 array of the map image's shape {img.shape}")
        if not cv2.imwrite(str(folder / "road.png"), road):
            raise OSError(f"could not write {folder / 'road.png'}")
        d["road"] = "road.png"
    if m.routes:
        d["routes"] = "routes.geojson"
        feats = [{"type": "Feature", "properties": {"name": r.name, "closed": r.closed, **r.properties},
                  "geometry": {"type": "LineString", "coordinates": np.round(r.points, 4).tolist()}}
                 for r in m.routes.values()]
        (folder / "routes.geojson").write_text(
            json.dumps({"type": "FeatureCollection", "features": feats}), encoding="utf-8")
    text = yaml.safe_dump(d, sort_keys=False, default_flow_style=None)
    if comment:
        text = "".join(f"# {line}\n" for line in comment.splitlines()) + text
    (folder / "map.yaml").write_text(text, encoding="utf-8")
    return folder
