"""Map views: the lane raster as the BEV region each of many poses would see, in one ``cv2.remap``.

A view is rendered directly at the (usually reduced) size the similarity needs: the BEV region
``BevGrid`` covers is sampled at ``shape`` pixel centres (row 0 = far edge ``x_max``, column 0 =
``y = +y_max``, as in :mod:`fgloc.bev`), so view pixels line up with an observed BEV mask resized to
``shape`` by :meth:`MapViews.observe`. The map raster is low-pass filtered once to the view's pixel
size so that sub-sampling does not alias thin lines away.
"""
from __future__ import annotations

import cv2
import numpy as np

from ..bev import BevGrid
from ..formats.maps import LaneMap

_MAX_ROWS = 32000  # cv2.remap refuses maps with SHRT_MAX or more rows: render big clouds in chunks


class MapViews:
    """Renders ``(N, h, w)`` float32 views in [0, 1] of ``lane_map`` for N vehicle poses (map frame).

    ``shape`` = (h, w) view pixels (None = the grid's own size); ``valid`` = the (H, W) bool mask of BEV
    pixels the camera sees, at the grid's size (None = all): unseen pixels are 0 in every view.
    ``blur_m`` = extra Gaussian blur (sigma, metres) applied to the map and, by :meth:`observe`, to the
    observed mask, so that similarity varies smoothly with pose.
    """

    def __init__(self, lane_map: LaneMap, grid: BevGrid, shape: tuple[int, int] | None = None,
                 valid: np.ndarray | None = None, blur_m: float = 0.0):
        self.lane_map = lane_map
        self.grid = grid
        self.shape = (int(shape[0]), int(shape[1])) if shape is not None else grid.shape
        h, w = self.shape
        # View pixel centres in the vehicle frame: the grid's region split into h x w cells.
        step_x = (grid.x_max - grid.x_min) / h
        step_y = 2 * grid.y_max / w
        xs = grid.x_max - (np.arange(h) + 0.5) * step_x
        ys = grid.y_max - (np.arange(w) + 0.5) * step_y
        self.xs, self.ys = xs, ys  # vehicle x of each view row, y of each view column, m
        self.pixel_size = (step_x, step_y)
        # The same isotropic low-pass (anti-aliasing for the coarser view axis + the requested blur) on
        # the map here and on the observation in `observe`, both then point-sampled at view pixel centres.
        self.sigma_m = float(np.hypot(0.4 * max(step_x, step_y), blur_m))
        sig_px = self.sigma_m / lane_map.resolution
        # kept uint8 (a large map is 4x smaller and remaps faster); views are scaled to [0, 1] after
        raster = cv2.GaussianBlur(lane_map.image, (0, 0), sig_px) if sig_px > 0.3 else lane_map.image
        # Once low-passed, the raster needs no more pixels than the view's finer axis: shrink it by an
        # integer factor f (cache-friendlier remaps on a big map); raster_from_world maps metres to it.
        f = max(1, int(min(step_x, step_y) / lane_map.resolution))
        A = lane_map.world_to_pixel_matrix()
        if f > 1:
            H, W = raster.shape
            raster = cv2.resize(raster[:H // f * f, :W // f * f], (W // f, H // f), interpolation=cv2.INTER_AREA)
            A = np.array([[1 / f, 0, 0.5 / f - 0.5], [0, 1 / f, 0.5 / f - 0.5], [0, 0, 1]]) @ A
        self.raster = raster
        self.raster_from_world = A  # 3x3: homogeneous map metres -> raster (col, row, 1)
        if valid is None:
            self.valid = np.ones(self.shape, bool)
        else:
            valid = np.asarray(valid, bool)
            if valid.shape != grid.shape:
                raise ValueError(f"valid mask shape {valid.shape} != BEV grid shape {grid.shape}")
            # A view pixel counts as seen when most of the BEV pixels it covers are seen.
            self.valid = cv2.resize(valid.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA) > 0.5
        X, Y = np.meshgrid(xs, ys, indexing="ij")  # (1, x, y) of every view pixel, row-major
        self._pixels_1xy = np.stack([np.ones(X.size), X.ravel(), Y.ravel()]).astype(np.float32)
        self._valid_f = self.valid.astype(np.float32)
        self._valid_scaled = self._valid_f / np.float32(255.0)

    def sample_maps(self, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Stacked sampling grids ``(N*h, w)`` float32 map (col, row) for ``cv2.remap``.

        A view pixel at vehicle (x, y) has map col = a + b x + c y (and row alike) with (a, b, c) set by
        the pose: both grids are one (2N, 3) @ (3, h*w) float32 product with the pixels' (1, x, y).
        """
        poses = np.asarray(poses, np.float64).reshape(-1, 3)
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        A = self.raster_from_world
        # world x = px + c*x - s*y ; world y = py + s*x + c*y ; col = A00*wx + A02 ; row = A11*wy + A12
        coef = np.empty((2, len(poses), 3), np.float32)
        coef[0] = np.stack([A[0, 0] * poses[:, 0] + A[0, 2], A[0, 0] * c, -A[0, 0] * s], 1)
        coef[1] = np.stack([A[1, 1] * poses[:, 1] + A[1, 2], A[1, 1] * s, A[1, 1] * c], 1)
        grids = coef.reshape(-1, 3) @ self._pixels_1xy
        w = self.shape[1]
        return grids[:len(poses)].reshape(-1, w), grids[len(poses):].reshape(-1, w)

    def render(self, poses: np.ndarray, grids: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """(N, h, w) float32 views in [0, 1] for poses (N, 3); off-map and unseen pixels are 0. ``grids``:
        :meth:`sample_maps` of these poses, when already computed by views of a map with the same geometry
        (paint classes of one map)."""
        poses = np.asarray(poses, np.float64).reshape(-1, 3)
        h, w = self.shape
        mx, my = self.sample_maps(poses) if grids is None else grids
        if mx.shape != (len(poses) * h, w):
            raise ValueError(f"sampling grids of shape {mx.shape} for {len(poses)} views of {h} x {w}")
        per = max(1, _MAX_ROWS // h)
        out = np.empty((len(poses) * h, w), np.uint8)
        for r0 in range(0, len(poses) * h, per * h):  # one remap for up to `per` poses (all of a 200 cloud)
            r1 = r0 + per * h
            out[r0:r1] = cv2.remap(self.raster, mx[r0:r1], my[r0:r1], cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return out.reshape(len(poses), h, w) * self._valid_scaled

    def observe(self, mask: np.ndarray) -> np.ndarray:
        """An observed BEV mask (grid size, uint8 0/255 or float) -> (h, w) float32 in [0, 1] like a view."""
        mask = np.asarray(mask)
        if mask.shape[:2] != self.grid.shape:
            raise ValueError(f"mask shape {mask.shape} != BEV grid shape {self.grid.shape}")
        m = mask.astype(np.float32)
        if mask.dtype == np.uint8:
            m *= 1.0 / 255.0
        sig_px = self.sigma_m / self.grid.resolution
        # Cheaper than blurring at full size: area-shrink by g <= sigma / 2 first (a g-box, variance
        # (g^2 - 1) / 12 px^2, taken off the blur's), then blur at the shrunk size.
        H, W = m.shape
        g = max([k for k in range(1, max(1, int(sig_px / 2)) + 1) if H % k == 0 and W % k == 0])
        if g > 1:
            m = cv2.resize(m, (W // g, H // g), interpolation=cv2.INTER_AREA)
            sig_px = np.sqrt(max(sig_px ** 2 - (g * g - 1) / 12.0, 0.0)) / g
        if sig_px > 0.3:
            m = cv2.GaussianBlur(m, (0, 0), sig_px)
        h, w = self.shape
        m = cv2.resize(m, (w, h), interpolation=cv2.INTER_LINEAR) if (h, w) != m.shape else m
        return m * self._valid_f
