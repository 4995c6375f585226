"""Camera file (``camera.yaml``, SPEC.md): pinhole intrinsics, plumb-bob distortion, mounting."""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import yaml

from . import FormatError, load_yaml, number_list, require


@dataclass(frozen=True)
class Extrinsics:
    """Camera position in the vehicle frame (m) and mounting angles (rad), SPEC conventions."""

    x: float = 0.0
    y: float = 0.0
    z: float = 1.0
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0


@dataclass(frozen=True)
class CameraModel:
    width: int
    height: int
    K: np.ndarray                              # 3x3 intrinsics
    dist: np.ndarray = field(default_factory=lambda: np.zeros(0))  # OpenCV plumb-bob, may be empty
    extrinsics: Extrinsics | None = None
    ground_homography: np.ndarray | None = None  # undistorted pixel -> vehicle ground (x, y, 1)
    model: str = "pinhole"

    @property
    def has_distortion(self) -> bool:
        return self.dist.size > 0 and bool(np.any(self.dist != 0))

    def with_extrinsics(self, **changes) -> "CameraModel":
        """A copy with some mounting values changed (e.g. a recalibrated pitch)."""
        return replace(self, extrinsics=replace(self.extrinsics or Extrinsics(), **changes))


def read_camera(path: str | Path) -> CameraModel:
    path = Path(path)
    d = load_yaml(path)
    model = d.get("model", "pinhole")
    if model != "pinhole":
        raise FormatError(path, f"field 'model' must be 'pinhole', got {model!r}")
    width = require(d, "width", path, int)
    height = require(d, "height", path, int)
    if width <= 0 or height <= 0:
        raise FormatError(path, f"fields 'width' and 'height' must be positive, got {width}x{height}")
    K = np.array(number_list(d, "K", path), float)
    if K.size != 9:
        raise FormatError(path, f"field 'K' must hold 9 numbers (a row-major 3x3 matrix), got {K.size}")
    K = K.reshape(3, 3)
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
        raise FormatError(path, "field 'K' is not a pinhole matrix [fx, 0, cx, 0, fy, cy, 0, 0, 1]")
    dist = number_list(d, "dist", path, length=(0, 4, 5, 8, 12, 14), required=False) or []
    ext = None
    if d.get("extrinsics") is not None:
        e = require(d, "extrinsics", path, dict)
        unknown = set(e) - set(Extrinsics.__dataclass_fields__)
        if unknown:
            raise FormatError(path, f"unknown field(s) in 'extrinsics': {sorted(unknown)}")
        missing = set(Extrinsics.__dataclass_fields__) - set(e)
        if missing:
            raise FormatError(path, f"missing field(s) in 'extrinsics': {sorted(missing)}")
        try:
            ext = Extrinsics(**{k: float(v) for k, v in e.items()})
        except (TypeError, ValueError):
            raise FormatError(path, f"field 'extrinsics' must hold numbers, got {e!r}") from None
    H = number_list(d, "ground_homography", path, length=9, required=False)
    if H is not None:
        H = np.array(H).reshape(3, 3)
        if abs(np.linalg.det(H)) < 1e-15:
            raise FormatError(path, "field 'ground_homography' is singular")
    if ext is None and H is None:
        raise FormatError(path, "needs 'extrinsics' or 'ground_homography' to relate the image to the ground")
    return CameraModel(width, height, K, np.array(dist, float), ext, H, model)


def camera_to_dict(cam: CameraModel) -> dict:
    d: dict = {"model": cam.model, "width": int(cam.width), "height": int(cam.height),
               "K": [float(v) for v in np.asarray(cam.K).ravel()],
               "dist": [float(v) for v in np.asarray(cam.dist).ravel()]}
    if cam.extrinsics is not None:
        d["extrinsics"] = {k: float(getattr(cam.extrinsics, k)) for k in Extrinsics.__dataclass_fields__}
    if cam.ground_homography is not None:
        d["ground_homography"] = [float(v) for v in np.asarray(cam.ground_homography).ravel()]
    return d


def write_camera(cam: CameraModel, path: str | Path, comment: str | None = None) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = yaml.safe_dump(camera_to_dict(cam), sort_keys=False, default_flow_style=None, width=120)
    if comment:
        text = "".join(f"# {line}\n" for line in comment.splitlines()) + text
    path.write_text(text, encoding="utf-8")
    return path
