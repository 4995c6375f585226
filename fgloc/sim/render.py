"""Camera rendering of the flat world (SPEC camera model: intrinsics, plumb-bob distortion, mounting).

Every output pixel has a fixed undistorted viewing ray (the lens distortion is inverted once, at
start-up). Per frame one ground homography maps those rays to world texels, through the vehicle pose
and the body vibration, so a frame costs one ``cv2.remap`` per image band:

- rows are grouped into bands by their nominal ground footprint; each band samples the mip level
  whose texels match its footprint across the image, with ``s`` sub-rows per pixel row (averaged)
  where the footprint along the road is longer than across it, so far rows do not shimmer; a few
  rows either side of a change of level sample both levels and cross-fade (no visible seam);
- bands near the horizon also get haze by distance and the sky where a ray misses the ground.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass

import cv2
import numpy as np

from ..camera import distort_pixels, rot_x, rot_y, rot_z, vehicle_from_camera
from ..formats.camera import CameraModel
from .world import World

SKY_TOP = np.array([228.0, 188.0, 150.0])      # BGR, zenith-ward
SKY_HORIZON = np.array([232.0, 226.0, 218.0])  # BGR, at the horizon; also the haze colour
SEAM = 4  # rows either side of a change of mip level that cross-fade the two levels


def undistorted_rays(cam: CameraModel, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Distorted pixels (u, v) -> undistorted normalised coordinates (..., 2) (z = 1 in the optical frame).

    Fixed-point inversion of the plumb-bob model (cv2.undistortPoints stops at a loose tolerance;
    the geometry test needs sub-pixel agreement with the forward model), checked against it.
    """
    K = cam.K
    uv = np.stack(np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float)), axis=-1)
    if not cam.has_distortion:
        return np.stack([(uv[..., 0] - K[0, 2]) / K[0, 0], (uv[..., 1] - K[1, 2]) / K[1, 1]], axis=-1)
    und = uv.copy()
    for _ in range(100):
        err = distort_pixels(cam, und) - uv
        und -= err
        if np.abs(err).max() < 1e-7:
            break
    return np.stack([(und[..., 0] - K[0, 2]) / K[0, 0], (und[..., 1] - K[1, 2]) / K[1, 1]], axis=-1)


@dataclass
class Band:
    r0: int                 # first output row
    r1: int                 # one past the last row
    level: int              # mip level sampled
    sub: int                # sub-rows per output row (vertical supersampling)
    far: bool               # may hold sky or haze (the slower path with per-pixel depth)
    rays: np.ndarray        # (rows*sub, W, 2) float32 normalised undistorted coordinates
    ray_norm: np.ndarray | None = None  # (rows*sub, W) |(x, y, 1)| for the ray length (far bands)
    level2: int | None = None           # at a seam between levels: the finer level, cross-faded in
    fade: tuple[np.ndarray, np.ndarray] | None = None  # (rows*sub, W) float32 weights of level, level2


class Renderer:
    """Renders BGR frames of a :class:`World` through a camera.

    ``max_tilt`` (rad) bounds the body pitch/roll the frames will be rendered with: it decides which
    rows may see the sky. ``far_m``: rows that may see ground beyond this distance are haze bands.
    ``antialias=False`` samples the full-resolution world once per pixel everywhere (for comparison).
    """

    def __init__(self, camera: CameraModel, world: World, max_tilt: float = np.deg2rad(4.0),
                 far_m: float = 20.0, haze_start_m: float = 25.0, haze_scale_m: float = 80.0,
                 max_sub: int = 8, antialias: bool = True):
        if camera.extrinsics is None:
            raise ValueError("the simulator needs a camera with extrinsics (a mounting), not only a homography")
        self.camera, self.world = camera, world
        self.haze_start, self.haze_scale = haze_start_m, haze_scale_m
        self.R_vc, self.t_vc = vehicle_from_camera(camera.extrinsics)
        W, H = camera.width, camera.height
        # rays of the pixel rows -1 .. H (sub-rows are interpolated between rows: the ray field is smooth)
        u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(-1, H + 1, dtype=float))
        row_rays = undistorted_rays(camera, u, v)
        rays = row_rays[1:-1]

        # Nominal geometry (no vibration): depression angle of each ray, ground point, footprint.
        d = np.concatenate([rays, np.ones_like(rays[..., :1])], axis=-1) @ self.R_vc.T  # vehicle frame
        depress = np.arcsin(-d[..., 2] / np.linalg.norm(d, axis=-1))
        lam = np.where(d[..., 2] < 0, self.t_vc[2] / np.maximum(-d[..., 2], 1e-12), np.inf)
        with np.errstate(invalid="ignore"):  # rays above the horizon have no ground point
            ground = self.t_vc[:2] + np.where(np.isfinite(lam), lam, np.nan)[..., None] * d[..., :2]
            dist = lam * np.linalg.norm(d, axis=-1)
            fu = np.linalg.norm(np.gradient(ground, axis=1), axis=-1) / world.resolution
            fv = np.linalg.norm(np.gradient(ground, axis=0), axis=-1) / world.resolution
        phi_far = np.arctan2(self.t_vc[2], far_m)
        self.sky_rows = np.all(depress < -max_tilt, axis=1)         # never any ground
        far_rows = np.any(depress < phi_far + max_tilt, axis=1) & ~self.sky_rows
        ok = np.isfinite(dist) & (dist < 200.0) & np.isfinite(fu) & np.isfinite(fv)

        # Per-row sampling: sub-rows where the along-road footprint exceeds the across one, then the
        # mip level whose texel matches the larger remaining footprint.
        n_levels = len(world.levels)
        sub = np.ones(H, int)
        level = np.zeros(H, int)
        for r in range(H):
            if ok[r].any():
                a, b = float(np.median(fu[r][ok[r]])), float(np.median(fv[r][ok[r]]))
                sub[r] = int(np.clip(np.ceil(b / max(a, 1.0) - 0.25), 1, max_sub))
                level[r] = int(np.clip(np.round(np.log2(max(a, b / sub[r], 1.0))), 0, n_levels - 1))
        # rows past the nominal horizon that vibration may tilt into view sample like the first ground row
        first = int(np.argmax(ok.any(axis=1))) if ok.any() else H - 1
        sub[:first], level[:first] = sub[first], n_levels - 1
        # nearer rows never sample coarser than farther ones (no sharpness flicker between bands)
        level = np.maximum.accumulate(level[::-1])[::-1]
        sub = np.maximum.accumulate(sub[::-1])[::-1]
        if not antialias:
            sub[:], level[:] = 1, 0
        # seams: SEAM rows either side of a level change where both levels hold for 2 * SEAM rows
        seam = np.full(H, -1)
        level2 = np.full(H, -1)
        plain = level.copy()  # (zones never overlap: both sides are checked on the levels before fading)
        for r in range(first + 2 * SEAM, H - 2 * SEAM + 1):
            if (plain[r] < plain[r - 1] and len(set(plain[r - 2 * SEAM:r])) == 1
                    and len(set(plain[r:r + 2 * SEAM])) == 1):
                zone = slice(r - SEAM, r + SEAM)
                seam[zone], level2[zone], level[zone] = r, plain[r], plain[r - 1]
                sub[zone] = sub[zone].max()
        keys = [None if self.sky_rows[r] else (int(level[r]), int(sub[r]), bool(far_rows[r]), int(level2[r]),
                                              int(seam[r])) for r in range(H)]
        self.bands: list[Band] = []
        r = 0
        while r < H:
            if keys[r] is None:
                r += 1
                continue
            r1 = r
            while r1 < H and keys[r1] == keys[r]:
                r1 += 1
            level, sub, far, lvl2, at = keys[r]
            y = (np.arange(r * sub, r1 * sub, dtype=float) + 0.5) / sub - 0.5  # image row of each sub-row
            i0 = np.floor(y + 1.0).astype(int)  # index into row_rays (which start at row -1)
            a = (y + 1.0 - i0)[:, None, None]
            br = (row_rays[i0] * (1 - a) + row_rays[i0 + 1] * a).astype(np.float32)
            norm = np.sqrt(1.0 + (br ** 2).sum(-1)).astype(np.float32) if far else None
            band = Band(r, r1, level, sub, far, np.ascontiguousarray(br), norm)
            if lvl2 >= 0:  # linear cross-fade over the zone, half and half at the seam row's top edge
                w2 = np.clip((y + 0.5 - (at - SEAM)) / (2 * SEAM), 0, 1).astype(np.float32)
                w2 = np.ascontiguousarray(np.repeat(w2[:, None], W, axis=1))
                band.level2, band.fade = lvl2, (1.0 - w2, w2)
            self.bands.append(band)
            r = r1

        # Sky colour by elevation; image motion per metre of forward travel (for motion blur).
        elev = np.clip(-depress, 0, 0.6) / 0.6
        self.sky = (SKY_HORIZON * (1 - elev[..., None]) + SKY_TOP * elev[..., None]).astype(np.uint8)
        self.border = [world.border_colour(i) for i in range(len(world.levels))]
        self.sky_sub = {b.r0: np.repeat(self.sky[b.r0:b.r1], b.sub, axis=0) for b in self.bands if b.far}
        c = W // 2
        with np.errstate(invalid="ignore", divide="ignore"):
            self.blur_px_per_m = np.nan_to_num(1.0 / np.abs(np.gradient(ground[:, c, 0])), nan=0.0, posinf=0.0)
        self.blur_px_per_m[~ok[:, c]] = 0.0

    def with_world(self, world: World) -> Renderer:
        """This camera's renderer for another world of the same resolution and pyramid depth (the
        per-pixel rays and bands are reused)."""
        if world.resolution != self.world.resolution or len(world.levels) != len(self.world.levels):
            raise ValueError("with_world needs a world of the same resolution and number of mip levels")
        other = copy.copy(self)
        other.world = world
        other.border = [world.border_colour(i) for i in range(len(world.levels))]
        return other

    def camera_pose(self, pose, pitch: float = 0.0, roll: float = 0.0, heave: float = 0.0):
        """(R_wc, C_w): camera optical frame -> map frame, for the vehicle pose (x, y, yaw) and a body
        pitch/roll (rad) and heave (m) about the vehicle origin (positive pitch = nose down)."""
        R_wv = rot_z(float(pose[2]))
        R_b = rot_y(pitch) @ rot_x(roll)
        C = np.array([pose[0], pose[1], 0.0]) + R_wv @ (R_b @ self.t_vc + np.array([0.0, 0.0, heave]))
        return R_wv @ R_b @ self.R_vc, C

    def ground_homography(self, pose, pitch: float = 0.0, roll: float = 0.0, heave: float = 0.0) -> np.ndarray:
        """3x3: normalised undistorted image coordinates (x, y, 1) -> homogeneous map metres on the
        ground; its third output is positive for rays that hit the ground (depth = C_z / w along the ray)."""
        R, C = self.camera_pose(pose, pitch, roll, heave)
        return np.stack([C[2] * R[0] - C[0] * R[2], C[2] * R[1] - C[1] * R[2], -R[2]])

    def render(self, pose, pitch: float = 0.0, roll: float = 0.0, heave: float = 0.0) -> np.ndarray:
        """The (H, W, 3) BGR uint8 frame the camera sees from vehicle pose (x, y, yaw), map frame."""
        cam = self.camera
        M = self.ground_homography(pose, pitch, roll, heave)
        cz = self.camera_pose(pose, pitch, roll, heave)[1][2]
        out = self.sky.copy()
        for b in self.bands:
            img = self._sample(b, M, b.level)
            if b.level2 is not None:
                img = cv2.blendLinear(img, self._sample(b, M, b.level2), *b.fade)
            if b.far:
                img = self._haze(b, M, cz, img)
            if b.sub > 1:
                img = cv2.resize(img, (cam.width, b.r1 - b.r0), interpolation=cv2.INTER_AREA)
            out[b.r0:b.r1] = img
        return out

    def _sample(self, b: Band, M: np.ndarray, level: int) -> np.ndarray:
        """The band's rays looked up in the world's mip ``level`` (bilinear). Beyond the world: its
        mirror image near the camera, its mean border colour in far bands (where rays may run off to
        infinity and the haze hides the difference)."""
        m = cv2.perspectiveTransform(b.rays, self.world.texel_from_map(level) @ M)
        if b.far:
            return cv2.remap(self.world.levels[level], m, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                             borderValue=self.border[level])
        return cv2.remap(self.world.levels[level], m, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)

    def _haze(self, b: Band, M: np.ndarray, cz: float, img: np.ndarray) -> np.ndarray:
        """Far rows: ground blended into haze by distance, sky where the ray misses the ground (there
        the haze weight is 1)."""
        # depth along the ray = cz * |ray| / w, w the homography's third output (<= 0: no ground)
        w = cv2.addWeighted(b.rays[..., 0], float(M[2, 0]), b.rays[..., 1], float(M[2, 1]), float(M[2, 2]))
        dist = cv2.divide(b.ray_norm, np.maximum(w, np.float32(1e-7)), scale=cz)
        clear = cv2.exp(np.minimum((self.haze_start - dist) / np.float32(self.haze_scale), 0))
        return cv2.blendLinear(img, self.sky_sub[b.r0], clear, 1.0 - clear)
