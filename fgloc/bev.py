"""Bird's-eye view: a metric top-down raster of a vehicle-frame ground region.

:class:`BevGrid` is the BEV's own metric geometry (pixel <-> vehicle metres) that every later stage
uses. Image layout: forward is up (row 0 is the far edge ``x_max``), vehicle left is image left (column
0 is ``y = +y_max``). :class:`BevWarper` turns a camera frame into that raster with one ``cv2.remap``
through a look-up table that folds lens distortion and the ground homography together.

Several cameras stitch into one BEV with :class:`BevStitcher`: each :class:`StitchSource` says how
its frame maps onto the output raster (a homography, optional lens distortion, optional mask of usable
image pixels, a priority); overlaps go to the highest priority or are feather-blended. ``rdw_*``
read the RDW SDC 2024 kart calibration (``latest.npz`` of team HeadTriXz/SDC-2024: three cameras
warped by per-camera homographies into the centre camera's image plane, pasted at integer offsets,
and the stitched image warped by ``topdown_matrix`` to a 20.8 px/m top-down) and fold that chain into
one look-up table per camera.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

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
    def from_config(cls, cfg) -> BevGrid:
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


def _lookup(image_from_out: np.ndarray, out_shape: tuple[int, int], camera: CameraModel | None,
            image_size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Remap table of an output raster: (H, W, 2) float32 source pixel (u, v) of every output pixel
    centre, and the (H, W) bool of output pixels the image sees (in front of the camera and inside the
    frame). ``image_from_out`` maps output pixels to undistorted image pixels; with a ``camera`` that
    has distortion, the table points at the distorted pixel a real frame shows."""
    h, w = out_shape
    cols, rows = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    p = np.stack([cols, rows, np.ones_like(cols)], axis=-1) @ image_from_out.T
    behind = p[..., 2] <= 1e-9  # ground points behind the camera (above the horizon) stay empty
    uv = p[..., :2] / np.where(behind, 1.0, p[..., 2])[..., None]
    if camera is not None:
        uv = distort_pixels(camera, uv)
    uv[behind] = -1e4
    iw, ih = image_size
    inside = (uv[..., 0] >= 0) & (uv[..., 0] <= iw - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= ih - 1)
    return uv.astype(np.float32), inside & ~behind


class BevWarper:
    """Camera frame -> BEV raster, by a precomputed remap table (distortion + ground homography)."""

    def __init__(self, camera: CameraModel, grid: BevGrid, interpolation: int = cv2.INTER_LINEAR):
        self.camera = camera
        self.grid = grid
        self.interpolation = interpolation
        H = image_from_ground(camera) @ grid.vehicle_from_pixel()  # BEV pixel -> undistorted image pixel
        uv, self.valid = _lookup(H, grid.shape, camera, (camera.width, camera.height))
        self.map1, self.map2 = cv2.convertMaps(uv[..., 0], uv[..., 1], cv2.CV_16SC2)

    def warp(self, image: np.ndarray) -> np.ndarray:
        """The frame's BEV (same channels as the frame); pixels the camera does not see are 0."""
        return cv2.remap(image, self.map1, self.map2, self.interpolation, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=0)


@dataclass(frozen=True)
class StitchSource:
    """One camera of a multi-camera rig, as seen from the common output raster.

    ``image_from_out``: 3x3 homography, output pixel (col, row, 1) -> undistorted pixel of this camera's
    frames (frames of ``image_size`` = (width, height)). ``camera``: where given, its lens distortion is
    applied (frames are raw); None = frames already rectified. ``image_mask``: (height, width) bool of
    usable frame pixels (e.g. not the vehicle's body, or a calibration's crop); ``priority``: higher
    wins where cameras overlap (``blend="priority"``).
    """

    name: str
    image_from_out: np.ndarray
    image_size: tuple[int, int]
    camera: CameraModel | None = None
    image_mask: np.ndarray | None = None
    priority: int = 0

    @classmethod
    def from_camera(cls, name: str, camera: CameraModel, grid: BevGrid, priority: int = 0,
                    image_mask: np.ndarray | None = None) -> StitchSource:
        """A calibrated camera (extrinsics or ground homography) onto a metric BEV grid."""
        return cls(name, image_from_ground(camera) @ grid.vehicle_from_pixel(), (camera.width, camera.height),
                   camera, image_mask, priority)


class BevStitcher:
    """Several cameras -> one output raster (a metric BEV when the sources were built for a BevGrid).

    One remap table per camera is built once. ``blend="priority"``: every output pixel comes from the
    highest-priority camera that sees it (``owner``, -1 = none); ``"feather"``: overlaps are blended
    with weights growing over ``feather_px`` from each camera's region edge (hides seams of exposure).
    ``valid`` is the (H, W) bool of output pixels any camera sees.
    """

    def __init__(self, sources: Sequence[StitchSource], out_shape: tuple[int, int],
                 blend: Literal["priority", "feather"] = "priority", feather_px: float = 15.0,
                 interpolation: int = cv2.INTER_LINEAR):
        if not sources:
            raise ValueError("BevStitcher needs at least one source")
        if blend not in ("priority", "feather"):
            raise ValueError(f"blend must be 'priority' or 'feather', got {blend!r}")
        self.sources = list(sources)
        self.out_shape = tuple(out_shape)
        self.blend = blend
        self.interpolation = interpolation
        self.maps, seen = [], []
        for src in self.sources:
            uv, valid = _lookup(src.image_from_out, self.out_shape, src.camera, src.image_size)
            if src.image_mask is not None:
                if src.image_mask.shape != (src.image_size[1], src.image_size[0]):
                    raise ValueError(f"source {src.name!r}: image_mask shape {src.image_mask.shape} does not "
                                     f"match image_size {src.image_size}")
                iu = np.clip(np.rint(uv[..., 0]), 0, src.image_size[0] - 1).astype(np.intp)
                iv = np.clip(np.rint(uv[..., 1]), 0, src.image_size[1] - 1).astype(np.intp)
                valid &= src.image_mask[iv, iu]
            self.maps.append(cv2.convertMaps(uv[..., 0], uv[..., 1], cv2.CV_16SC2))
            seen.append(valid)
        self.seen = np.stack(seen)  # (n_cameras, H, W) bool
        self.valid = self.seen.any(axis=0)
        # Owner: highest priority among the cameras that see a pixel; ties go to the later source.
        prio = np.array([s.priority for s in self.sources], float)
        score = np.where(self.seen, prio[:, None, None] + 1e-3 * np.arange(len(prio))[:, None, None], -np.inf)
        self.owner = np.where(self.valid, np.argmax(score, axis=0), -1).astype(np.int16)
        self._take = [self.owner == i for i in range(len(self.sources))]
        if blend == "feather":
            dist = [cv2.distanceTransform(v.astype(np.uint8), cv2.DIST_L2, 3) for v in seen]
            wts = np.stack([np.minimum(d, feather_px) for d in dist]).astype(np.float32)
            total = wts.sum(axis=0)
            self.weights = wts / np.where(total > 0, total, 1.0)

    def _remap(self, i: int, image: np.ndarray) -> np.ndarray:
        w, h = self.sources[i].image_size
        if image.shape[1] != w or image.shape[0] != h:
            raise ValueError(f"source {self.sources[i].name!r}: frame is {image.shape[1]}x{image.shape[0]}, "
                             f"expected {w}x{h}")
        m1, m2 = self.maps[i]
        return cv2.remap(image, m1, m2, self.interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def warp(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """The stitched raster from one frame per source (same order, same channels); unseen pixels 0."""
        if len(images) != len(self.sources):
            names = [s.name for s in self.sources]
            raise ValueError(f"expected {len(self.sources)} frames ({names}), got {len(images)}")
        first = images[0]
        out = np.zeros(self.out_shape + first.shape[2:], first.dtype)
        if self.blend == "priority":
            for i, img in enumerate(images):
                take = self._take[i]
                np.copyto(out, self._remap(i, img), where=take if out.ndim == 2 else take[..., None])
            return out
        acc = np.zeros(out.shape, np.float32)
        for i, img in enumerate(images):
            wt = self.weights[i] if out.ndim == 2 else self.weights[i][..., None]
            acc += wt * self._remap(i, img)
        return np.clip(acc + 0.5, 0, 255).astype(first.dtype) if first.dtype == np.uint8 else acc.astype(first.dtype)


def lines_intersection(line_a: tuple[float, float], line_b: tuple[float, float]) -> np.ndarray:
    """(col, row) where two BEV lines ``col = a * row + b`` meet (their vanishing point in the raster)."""
    (a1, b1), (a2, b2) = line_a, line_b
    if abs(a1 - a2) < 1e-12:
        raise ValueError("the lines are already parallel: no finite intersection")
    r = (b2 - b1) / (a1 - a2)
    return np.array([a1 * r + b1, r])


def horizon_correction(vanishing_point: np.ndarray, ref_pixel: np.ndarray) -> np.ndarray:
    """3x3, BEV pixel -> corrected BEV pixel: sends the row through ``vanishing_point`` (where lines that
    are parallel on the ground meet in a BEV made with a wrong camera pitch) to infinity, so those lines
    come out parallel, each keeping its direction; the row of ``ref_pixel`` stays put pixel for pixel
    (metric there), the columns keep their direction. An affine rectification: with the raster's rows
    assumed level (no roll) it is the first-order effect of a pitch error of the ground homography."""
    c0, r0 = float(ref_pixel[0]), float(ref_pixel[1])
    y_star = float(vanishing_point[1]) - r0
    if abs(y_star) < 1.0:
        raise ValueError(f"vanishing point row {vanishing_point[1]:.1f} is on the reference row {r0:.1f}")
    T = np.array([[1.0, 0, c0], [0, 1, r0], [0, 0, 1]])
    E = np.array([[1.0, 0, 0], [0, 1, 0], [0, -1.0 / y_star, 1]])
    return T @ E @ np.linalg.inv(T)


# --- RDW SDC 2024 kart (team HeadTriXz/SDC-2024) -----------------------------------------------------

RDW_CAMERAS = ("left", "center", "right")


@dataclass(frozen=True)
class RdwCalibration:
    """That team's ``latest.npz``. Their chain, at ``input_shape`` (640x360) frames: camera i's frame is
    warped by ``matrices[i]`` into a ``shapes[i]`` image (the reference camera ``ref_idx`` is not warped),
    pasted at ``offsets[i]`` into a ``stitched_shape`` canvas (non-zero pixels overwrite; order left,
    right, then the reference camera on top), and the canvas is warped by ``topdown_matrix`` into the
    ``output_shape`` top-down at ``pixels_per_meter`` (forward = up). Shapes are (width, height)."""

    matrices: np.ndarray
    offsets: np.ndarray
    shapes: np.ndarray
    topdown_matrix: np.ndarray
    pixels_per_meter: float
    input_shape: tuple[int, int]
    output_shape: tuple[int, int]
    stitched_shape: tuple[int, int]
    ref_idx: int = 1

    def topdown_from_image(self, i: int, image_size: tuple[int, int] | None = None) -> np.ndarray:
        """3x3: pixel of camera i's frame at ``image_size`` (default ``input_shape``) -> team top-down pixel."""
        stitched = self._stitched_from_input(i)
        return self.topdown_matrix @ stitched @ self._input_from_image(image_size)

    def _stitched_from_input(self, i: int) -> np.ndarray:
        T = np.array([[1.0, 0, self.offsets[i][0]], [0, 1, self.offsets[i][1]], [0, 0, 1]])
        return T if i == self.ref_idx else T @ self.matrices[i]

    def _input_from_image(self, image_size: tuple[int, int] | None) -> np.ndarray:
        """cv2.resize pixel-centre mapping from ``image_size`` frames to ``input_shape`` frames."""
        if image_size is None:
            return np.eye(3)
        sx, sy = self.input_shape[0] / image_size[0], self.input_shape[1] / image_size[1]
        return np.array([[sx, 0, 0.5 * (sx - 1)], [0, sy, 0.5 * (sy - 1)], [0, 0, 1.0]])

    def crop_mask(self, i: int, image_size: tuple[int, int] | None = None) -> np.ndarray:
        """(h, w) bool of camera i's frame pixels that survive the team's crops (warped shape, canvas)."""
        w, h = image_size or self.input_shape
        cols, rows = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
        p = np.stack([cols, rows, np.ones_like(cols)], axis=-1) @ self._input_from_image(image_size).T
        keep = np.ones((h, w), bool)
        boxes = [(self._stitched_from_input(i), self.stitched_shape)]
        if i != self.ref_idx:
            boxes.append((self.matrices[i], tuple(self.shapes[i])))
        for G, (bw, bh) in boxes:
            q = p @ G.T
            ok = q[..., 2] > 1e-9
            x = q[..., 0] / np.where(ok, q[..., 2], 1.0)
            y = q[..., 1] / np.where(ok, q[..., 2], 1.0)
            keep &= ok & (x >= -0.5) & (x < bw - 0.5) & (y >= -0.5) & (y < bh - 0.5)
        return keep

    def reference_pixel(self) -> np.ndarray:
        """Team top-down pixel (col, row) of the ground point at the bottom centre of the reference
        camera's frame (their kart reference: distances are measured from it)."""
        w, h = self.input_shape
        p = self.topdown_from_image(self.ref_idx) @ np.array([w // 2, h, 1.0])
        return p[:2] / p[2]

    def topdown_from_vehicle(self, x_ref: float = 0.0) -> np.ndarray:
        """3x3: vehicle ground (x fwd, y left, 1) m -> team top-down pixel, with the reference ground point
        (:meth:`reference_pixel`) at ``x = x_ref`` ahead of the vehicle origin, on its axis."""
        c = self.reference_pixel()
        k = self.pixels_per_meter
        return np.array([[0.0, -k, c[0]], [-k, 0.0, c[1] + k * x_ref], [0, 0, 1.0]])

    def default_grid(self, x_ref: float = 0.0, resolution: float = 0.02) -> BevGrid:
        """The region of the team's top-down (``output_shape``), as a metric BevGrid centred on the axis."""
        k = self.pixels_per_meter
        w, h = self.output_shape
        c = self.reference_pixel()
        half = min(c[0], w - c[0]) / k
        return BevGrid(x_min=x_ref + (c[1] - h) / k, x_max=x_ref + c[1] / k, y_max=half, resolution=resolution)


def read_rdw_calibration(path: str | Path) -> RdwCalibration:
    """Load the team's ``latest.npz``; a FormatError names the file and the missing array."""
    from .formats import FormatError

    path = Path(path)
    if not path.is_file():
        raise FormatError(path, "file does not exist")
    try:
        d = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise FormatError(path, f"not a numpy .npz archive ({e})") from None
    need = ["matrices", "offsets", "shapes", "topdown_matrix", "pixels_per_meter", "input_shape",
            "output_shape", "stitched_shape"]
    missing = [k for k in need if k not in d.files]
    if missing:
        raise FormatError(path, f"missing array(s) {missing}")
    n = len(d["matrices"])
    if d["matrices"].shape[1:] != (3, 3) or len(d["offsets"]) != n or len(d["shapes"]) != n:
        raise FormatError(path, "'matrices', 'offsets' and 'shapes' must hold one 3x3 / pair per camera")
    return RdwCalibration(
        matrices=d["matrices"].astype(float), offsets=d["offsets"].astype(int), shapes=d["shapes"].astype(int),
        topdown_matrix=d["topdown_matrix"].astype(float), pixels_per_meter=float(d["pixels_per_meter"]),
        input_shape=tuple(int(v) for v in d["input_shape"]), output_shape=tuple(int(v) for v in d["output_shape"]),
        stitched_shape=tuple(int(v) for v in d["stitched_shape"]),
        ref_idx=int(d["ref_idx"]) if "ref_idx" in d.files else 1)


def rdw_stitcher(calib: RdwCalibration, grid: BevGrid | None = None, image_size: tuple[int, int] | None = None,
                 x_ref: float = 0.0, blend: Literal["priority", "feather"] = "priority",
                 interpolation: int = cv2.INTER_LINEAR, correction: np.ndarray | None = None) -> BevStitcher:
    """A BevStitcher for the kart's (left, center, right) frames of ``image_size`` (default the calibration's
    640x360; 1920x1080 raw frames give a sharper BEV through the same chain).

    With ``grid`` the output is that metric BEV (vehicle origin ``x_ref`` behind the reference ground
    point, see :meth:`RdwCalibration.topdown_from_vehicle`); without it, the team's own top-down raster.
    Overlaps follow the team's paste order (the reference camera on top, then right over left).
    ``correction``: optional 3x3 output pixel -> corrected output pixel (e.g. :func:`horizon_correction`).
    """
    size = image_size or calib.input_shape
    if grid is None:
        topdown_from_out, out_shape = np.eye(3), (calib.output_shape[1], calib.output_shape[0])
    else:
        topdown_from_out, out_shape = calib.topdown_from_vehicle(x_ref) @ grid.vehicle_from_pixel(), grid.shape
    if correction is not None:
        topdown_from_out = topdown_from_out @ np.linalg.inv(correction)
    order = {0: 0, 2: 1, calib.ref_idx: 2}  # paste order: left, right, reference last
    sources = []
    for i in range(len(calib.matrices)):
        name = RDW_CAMERAS[i] if len(calib.matrices) == 3 else f"cam{i}"
        H = np.linalg.inv(calib.topdown_from_image(i, image_size)) @ topdown_from_out
        sources.append(StitchSource(name, H, size, None, calib.crop_mask(i, image_size), order.get(i, 0)))
    return BevStitcher(sources, out_shape, blend=blend, interpolation=interpolation)
