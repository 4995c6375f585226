"""Bird's-eye view: a metric top-down raster of a vehicle-frame ground region.

:class:`BevGrid` is the BEV's own metric geometry (pixel <-> vehicle metres) that every later stage
uses. Image layout: forward is up (row 0 is the far edge ``x_max``), vehicle left is image left (column
0 is ``y = +y_max``). :class:`BevWarper` turns a camera frame into that raster with one ``cv2.remap``
through a look-up table that folds lens distortion and the ground homography together.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .camera import distort_pixels, image_from_ground
from .formats.camera import CameraModel


@dataclass(frozen=True)
class BevGrid:
    x_min: float = 1.5       # m ahead of the reference point, near edge
    x_max: float = 7.5       # m ahead, far edge
    y_max: float = 3.0       # m, half width
    resolution: float = 0.02  # m per pixel

    @classmethod
    def from_config(cls, cfg) -> "BevGrid":
        return cls(cfg.x_min, cfg.x_max, cfg.y_max, cfg.resolution)

    @property
    def width(self) -> int:
        return int(round(2 * self.y_max / self.resolution))

    @property
    def height(self) -> int:
        return int(round((self.x_max - self.x_min) / self.resolution))

    @property
    def shape(self) -> tuple[int, int]:
        return self.height, self.width

    def vehicle_from_pixel(self) -> np.ndarray:
        """3x3: BEV pixel (col, row, 1), integers at pixel centres -> vehicle ground (x, y, 1)."""
        r = self.resolution
        return np.array([[0.0, -r, self.x_max - 0.5 * r],
                         [-r, 0.0, self.y_max - 0.5 * r],
                         [0.0, 0.0, 1.0]])

    def pixel_from_vehicle(self) -> np.ndarray:
        return np.linalg.inv(self.vehicle_from_pixel())

    def pixel_to_vehicle(self, cr) -> np.ndarray:
        cr = np.asarray(cr, float)
        r = self.resolution
        return np.stack([self.x_max - (cr[..., 1] + 0.5) * r, self.y_max - (cr[..., 0] + 0.5) * r], axis=-1)

    def vehicle_to_pixel(self, xy) -> np.ndarray:
        xy = np.asarray(xy, float)
        r = self.resolution
        return np.stack([(self.y_max - xy[..., 1]) / r - 0.5, (self.x_max - xy[..., 0]) / r - 0.5], axis=-1)

    def vehicle_points(self) -> np.ndarray:
        """(H, W, 2) vehicle-frame (x, y) of every pixel centre."""
        cols, rows = np.meshgrid(np.arange(self.width), np.arange(self.height))
        return self.pixel_to_vehicle(np.stack([cols, rows], axis=-1))


class BevWarper:
    """Camera frame -> BEV raster, by a precomputed remap table (distortion + ground homography)."""

    def __init__(self, camera: CameraModel, grid: BevGrid, interpolation: int = cv2.INTER_LINEAR):
        self.camera = camera
        self.grid = grid
        self.interpolation = interpolation
        H = image_from_ground(camera) @ grid.vehicle_from_pixel()  # BEV pixel -> undistorted image pixel
        cols, rows = np.meshgrid(np.arange(grid.width, dtype=float), np.arange(grid.height, dtype=float))
        p = np.stack([cols, rows, np.ones_like(cols)], axis=-1) @ H.T
        behind = p[..., 2] <= 1e-9  # ground points behind the camera (above the horizon) stay empty
        uv = p[..., :2] / np.where(behind, 1.0, p[..., 2])[..., None]
        uv = distort_pixels(camera, uv)
        uv[behind] = -1e4
        inside = (uv[..., 0] >= 0) & (uv[..., 0] <= camera.width - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= camera.height - 1)
        self.valid = inside & ~behind  # (H, W) bool: BEV pixels the camera sees
        self.map1, self.map2 = cv2.convertMaps(uv[..., 0].astype(np.float32), uv[..., 1].astype(np.float32),
                                               cv2.CV_16SC2)

    def warp(self, image: np.ndarray) -> np.ndarray:
        """The frame's BEV (same channels as the frame); pixels the camera does not see are 0."""
        return cv2.remap(image, self.map1, self.map2, self.interpolation, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=0)
