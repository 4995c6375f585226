"""Probabilistic lane grid: BEV lane masks averaged into a raster along a trajectory.

Every frame adds its mask (paint = 1) and its valid region (observed = 1) into two accumulators on the
map grid, each with one ``cv2.warpAffine`` of a 2-channel image into the window the frame covers;
``P(paint) = hits / observations``. Paint seen by only some frames (noise, a shadow, a pose error)
washes out; paint seen on every pass converges to 1. The same class builds keyframe submaps: a grid in
the keyframe's frame, fed with the frames' poses relative to the keyframe.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..bev import BevGrid
from ..formats.maps import LaneMap
from ..geometry import to_matrix, transform_points


@dataclass(frozen=True)
class MapGrid:
    """A raster in some planar frame (the map frame, or a keyframe's): SPEC map pixel convention
    (row 0 = largest y; pixel (col, row) covers x in [x0 + col*res, ...), y in [y0 + (H-1-row)*res, ...))."""

    origin: tuple[float, float]  # frame (x0, y0) of the lower-left corner of the lower-left pixel, m
    resolution: float            # m per pixel
    shape: tuple[int, int]       # (H, W)

    @classmethod
    def around(cls, xy: np.ndarray, resolution: float, margin: float) -> MapGrid:
        """The smallest grid (snapped to whole pixels) holding every point of ``xy (N, 2)`` m plus ``margin``."""
        lo = np.floor((xy.min(axis=0) - margin) / resolution) * resolution
        hi = np.ceil((xy.max(axis=0) + margin) / resolution) * resolution
        w, h = np.round((hi - lo) / resolution).astype(int)
        return cls((float(lo[0]), float(lo[1])), float(resolution), (int(h), int(w)))

    def pixel_from_frame(self) -> np.ndarray:
        """3x3 affine: frame metres (x, y, 1) -> (col, row, 1), integers at pixel centres."""
        r, (x0, y0) = self.resolution, self.origin
        return np.array([[1 / r, 0, -x0 / r - 0.5], [0, -1 / r, self.shape[0] + y0 / r - 0.5], [0, 0, 1]])

    def frame_points(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """(N, 2) frame metres of pixel centres."""
        r = self.resolution
        return np.stack([self.origin[0] + (cols + 0.5) * r, self.origin[1] + (self.shape[0] - rows - 0.5) * r], -1)


def bev_footprint(bev: BevGrid) -> np.ndarray:
    """(4, 2) vehicle-frame corners of the BEV region, m."""
    return np.array([[bev.x_min, -bev.y_max], [bev.x_min, bev.y_max], [bev.x_max, bev.y_max], [bev.x_max, -bev.y_max]])


class LaneAccumulator:
    """Hits and observations of paint on a :class:`MapGrid`, from BEV masks at vehicle poses in its frame."""

    def __init__(self, grid: MapGrid, bev: BevGrid):
        self.grid, self.bev = grid, bev
        self.hits = np.zeros(grid.shape, np.float32)
        self.obs = np.zeros(grid.shape, np.float32)
        self._pix_from_frame = grid.pixel_from_frame()
        self._veh_from_bev = bev.vehicle_from_pixel()
        self._corners = bev_footprint(bev)

    def add(self, pose: np.ndarray, mask: np.ndarray, seen: np.ndarray) -> None:
        """One frame: its BEV ``mask`` (uint8 0/255, or bool) and ``seen`` (float32 (H, W), 1 = BEV pixel
        observed, from :func:`observed_region`) from vehicle ``pose`` (x, y, yaw in the grid's frame)."""
        if mask.shape != self.bev.shape or seen.shape != self.bev.shape:
            raise ValueError(f"mask {mask.shape} / seen {seen.shape} differ from the BEV grid {self.bev.shape}")
        A = self._pix_from_frame @ to_matrix(pose) @ self._veh_from_bev  # BEV px -> grid px
        corners = transform_points(pose, self._corners) @ self._pix_from_frame[:2, :2].T + self._pix_from_frame[:2, 2]
        c0, r0 = np.maximum(np.floor(corners.min(axis=0)).astype(int) - 1, 0)
        c1, r1 = np.minimum(np.ceil(corners.max(axis=0)).astype(int) + 2, self.grid.shape[::-1])
        if c1 <= c0 or r1 <= r0:
            return  # the frame sees nothing of this grid
        A[0, 2] -= c0
        A[1, 2] -= r0
        paint = (np.asarray(mask) > 0).astype(np.float32) * seen
        both = cv2.warpAffine(cv2.merge([paint, seen]), A[:2], (int(c1 - c0), int(r1 - r0)),
                              flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        self.hits[r0:r1, c0:c1] += both[..., 0]
        self.obs[r0:r1, c0:c1] += both[..., 1]

    def probability(self, min_observations: float) -> np.ndarray:
        """(H, W) float32 P(paint); 0 where seen less than ``min_observations`` times (unknown)."""
        seen = self.obs >= min_observations
        return np.where(seen, self.hits / np.maximum(self.obs, 1e-6), 0.0).astype(np.float32)


def observed_region(valid: np.ndarray | None, shape: tuple[int, int], erode_px: int = 0) -> np.ndarray:
    """float32 (H, W) 1 where the BEV sees the ground (``BevWarper.valid``; None = everywhere), shrunk by
    ``erode_px`` (the blurred rim of the warp is not trusted)."""
    v = np.ones(shape, np.uint8) if valid is None else np.asarray(valid, np.uint8)
    if erode_px > 0:
        n = 2 * erode_px + 1
        v = cv2.erode(v, np.ones((n, n), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return v.astype(np.float32)


def within_range(seen: np.ndarray, bev: BevGrid, max_range_m: float | None) -> np.ndarray:
    """``seen`` (H, W) with the BEV rows farther ahead than ``max_range_m`` zeroed (None: unchanged): the
    near BEV is the sharpest and the least sensitive to a camera-pitch or calibration error."""
    if max_range_m is None:
        return seen
    x = bev.x_max - (np.arange(bev.shape[0]) + 0.5) * bev.resolution  # row 0 = far edge
    return (seen * (x <= max_range_m)[:, None]).astype(np.float32)


def accumulate(grid: MapGrid, bev: BevGrid, poses: np.ndarray, masks, seen) -> LaneAccumulator:
    """Accumulate ``masks[k]`` at ``poses[k]`` (N, 3) on ``grid``; ``seen[k]``: each frame's observed region."""
    acc = LaneAccumulator(grid, bev)
    for k, pose in enumerate(poses):
        acc.add(pose, masks[k], seen[k])
    return acc


def lane_map_from_probability(prob: np.ndarray, grid: MapGrid, threshold: float) -> LaneMap:
    """The SPEC map of a probability raster: 255 where P(paint) >= ``threshold``."""
    return LaneMap(np.where(prob >= threshold, 255, 0).astype(np.uint8), grid.resolution, grid.origin)


class PackedMasks:
    """BEV masks kept as bits (1/8 of the bytes) so that a whole run can be re-accumulated after optimisation."""

    def __init__(self, shape: tuple[int, int]):
        self.shape = tuple(shape)
        self._bits: list[np.ndarray] = []

    def append(self, mask: np.ndarray) -> None:
        self._bits.append(np.packbits(np.asarray(mask) > 0))

    def extend(self, other: PackedMasks) -> None:
        if other.shape != self.shape:
            raise ValueError(f"masks of shape {other.shape} cannot join masks of shape {self.shape}")
        self._bits.extend(other._bits)

    def __len__(self) -> int:
        return len(self._bits)

    def __getitem__(self, i: int) -> np.ndarray:
        n = self.shape[0] * self.shape[1]
        return (np.unpackbits(self._bits[i], count=n).reshape(self.shape) * 255).astype(np.uint8)

    def __iter__(self):
        return (self[i] for i in range(len(self)))
