"""On-line BEV calibration from motion: camera pitch and yaw from the vanishing point of straight driving.

While the vehicle drives straight, every static point's image moves along a line through the focus of
expansion (FOE), the image of the vehicle's forward axis. Knowing that point in the undistorted image,
``d = K^-1 v`` is the forward axis in the camera optical frame, which fixes the mounting pitch and yaw
exactly (the roll stays as given; it does not move the FOE).

Two estimators share one least-squares solver (``min ||L d||`` with ``||d|| = 1``, the smallest right
singular vector of the stacked unit line vectors ``x0 x x1``, in normalised camera coordinates):

1. **Horizon** (no homography needed): the motion lines are the image feature tracks themselves, one
   RANSAC vanishing point per frame pair. It gives a starting pitch/yaw even when the mounting is unknown.
2. **BEV** (the paper's method, iterated): the tracks of ground points are mapped into the bird's-eye view
   through the current camera, an affine motion (``cv2.estimateAffine2D``; or the paper's similarity,
   ``cv2.estimateAffinePartial2D``) is fitted to their BEV motion with RANSAC, the pair's yaw change is
   taken out (pairs turning more than ``max_rotation`` are dropped), a lattice of BEV points and its moved
   copy are projected back to the image, and their lines are intersected. Pairs are
   combined by z-score rejection and averaging, the camera is updated and the BEV rebuilt until the
   correction stops changing; a correct camera makes the BEV motion an exact translation, so the truth
   is the fixed point of this iteration.

Features are tracked once in the image (pyramidal LK with a forward-backward check) and mapped into the
BEV at each iteration: equivalent to tracking in the BEV, without re-warping every frame per iteration.
Units: radians inside, pixels of the undistorted image, BEV pixels of the :class:`~fgloc.bev.BevGrid`.

While localising, :class:`PitchMonitor` watches the mounting pitch frame by frame from the visual
odometry's own fit and reports a pitch that has jumped (a bump), for the localizer to rebuild its BEV.
"""
from __future__ import annotations

import logging
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from tqdm import tqdm

from .bev import BevGrid, BevWarper
from .camera import R0, image_from_ground, rot_x, vehicle_from_camera
from .formats.camera import CameraModel
from .formats.recording import Frame, Recording

log = logging.getLogger(__name__)


@dataclass
class PairTracks:
    """Feature tracks between frames ``k0`` and ``k1``, in undistorted pixels (N, 2)."""

    k0: int
    k1: int
    u0: np.ndarray
    u1: np.ndarray


@dataclass
class CalibrationStep:
    """One estimate of the mounting: stage ``horizon`` (image tracks) or ``bev`` (iteration i)."""

    stage: str
    pitch: float            # rad, after this step
    yaw: float              # rad
    n_pairs: int            # frame pairs that gave a vanishing point (straight, enough motion)
    n_inliers: int          # of those, kept by the z-score test
    pitch_std: float        # rad, spread of the kept per-pair estimates
    yaw_std: float          # rad


@dataclass
class CalibrationResult:
    camera: CameraModel          # the input camera with corrected pitch and yaw (no ground_homography)
    pitch_correction: float      # rad, new pitch - input pitch
    yaw_correction: float        # rad, new yaw - input yaw
    n_pairs: int                 # frame pairs used by the last step
    n_inliers: int               # of those, kept by the z-score test
    history: list[CalibrationStep] = field(default_factory=list)

    @property
    def standard_error(self) -> tuple[float, float]:
        """(pitch, yaw) standard error of the last step's mean, rad: spread / sqrt(kept pairs)."""
        h = self.history[-1]
        n = np.sqrt(max(h.n_inliers, 1))
        return h.pitch_std / n, h.yaw_std / n

    def summary(self) -> str:
        e = self.camera.extrinsics
        sp, sy = np.degrees(self.standard_error)
        return (f"pitch {np.degrees(e.pitch):.3f} +- {sp:.3f} deg (correction {np.degrees(self.pitch_correction):+.3f}), "
                f"yaw {np.degrees(e.yaw):.3f} +- {sy:.3f} deg (correction {np.degrees(self.yaw_correction):+.3f}), "
                f"{self.n_inliers}/{self.n_pairs} frame pairs")


# ----------------------------------------------------------------------------------------- geometry

def angles_from_direction(d: np.ndarray, roll: float = 0.0) -> tuple[float, float]:
    """Mounting (pitch, yaw) in rad that make the vehicle's +x axis the camera-frame direction ``d``.

    Inverts SPEC's ``R_vc = Rz(yaw) Ry(pitch) Rx(roll) R0``: ``Rx(roll) R0 d = Ry(pitch)^T Rz(yaw)^T e_x
    = (cos p cos y, -sin y, sin p cos y)``.
    """
    u = rot_x(roll) @ R0 @ (np.asarray(d, float) / np.linalg.norm(d))
    return float(np.arctan2(u[2], u[0])), float(np.arctan2(-u[1], np.hypot(u[0], u[2])))


def forward_direction(camera: CameraModel) -> np.ndarray:
    """The vehicle's +x axis in the camera optical frame (unit 3-vector) under ``camera``'s mounting."""
    R_vc, _ = vehicle_from_camera(camera.extrinsics)
    return R_vc.T @ np.array([1.0, 0.0, 0.0])


def vanishing_point(lines: np.ndarray) -> np.ndarray:
    """Least-squares common point of lines (N, 3): ``argmin ||L d||`` with ``||d|| = 1`` (SVD), z >= 0."""
    _, _, vt = np.linalg.svd(lines, full_matrices=False)
    d = vt[-1]
    return d if d[2] >= 0 else -d


def _unit_lines(x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """Lines through homogeneous point pairs (N, 3), scaled to unit norm."""
    L = np.cross(x0, x1)
    return L / np.maximum(np.linalg.norm(L, axis=1, keepdims=True), 1e-12)


def default_grid(camera: CameraModel) -> BevGrid:
    """A BEV region scaled to the camera height z: x 1.25 z .. 6.25 z, y within 2.5 z, z/60 per pixel
    (the pipeline's default 1.5..7.5 m, +-3 m, 2 cm for a camera 1.2 m up)."""
    z = camera.extrinsics.z
    return BevGrid(1.25 * z, 6.25 * z, 2.5 * z, z / 60.0)


# ----------------------------------------------------------------------------------------- tracking

def track_pairs(frames: Iterable, camera: CameraModel, gap: int = 4, stride: int = 2,
                max_frames: int | None = None, max_corners: int = 400, progress: bool = False,
                total: int | None = None) -> list[PairTracks]:
    """Feature tracks from frame ``k`` to ``k + gap`` for every ``stride``-th k, chained frame to frame
    (pyramidal LK, forward-backward check under 0.5 px), in undistorted pixels. ``frames`` yields Frames
    or images (BGR or gray)."""
    lk = {"winSize": (21, 21), "maxLevel": 3,
          "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)}
    active: list[tuple[int, np.ndarray, np.ndarray]] = []  # (start frame, start points, current points)
    pairs: list[PairTracks] = []
    prev = None
    for k, f in tqdm(enumerate(frames), desc="tracking", unit="frame", disable=not progress,
                        total=total or max_frames):
        if max_frames is not None and k >= max_frames:
            break
        img = f.image if isinstance(f, Frame) else f
        if img.shape[:2] != (camera.height, camera.width):
            raise ValueError(f"frame {k} is {img.shape[1]}x{img.shape[0]}, camera is {camera.width}x{camera.height}")
        gray = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        if prev is not None and active:
            cur = np.concatenate([a[2] for a in active]).astype(np.float32).reshape(-1, 1, 2)
            p1, st1, _ = cv2.calcOpticalFlowPyrLK(prev, gray, cur, None, **lk)
            pb, st2, _ = cv2.calcOpticalFlowPyrLK(gray, prev, p1, None, **lk)
            ok = (st1[:, 0] == 1) & (st2[:, 0] == 1) & (np.linalg.norm((pb - cur)[:, 0], axis=1) < 0.5)
            nxt, i = [], 0
            for k0, q0, q in active:
                m = ok[i:i + len(q)]
                i += len(q)
                if m.sum() < 8:
                    continue
                if k - k0 == gap:
                    pairs.append(PairTracks(k0, k, _undistort(camera, q0[m]), _undistort(camera, p1[i - len(q):i, 0][m])))
                else:
                    nxt.append((k0, q0[m], p1[i - len(q):i, 0][m]))
            active = nxt
        if k % stride == 0:
            p0 = cv2.goodFeaturesToTrack(gray, max_corners, 0.01, 7, blockSize=7)
            if p0 is not None and len(p0) >= 8:
                active.append((k, p0[:, 0], p0[:, 0]))
        prev = gray
    return pairs


def _undistort(camera: CameraModel, uv: np.ndarray, criteria: tuple | None = None) -> np.ndarray:
    """Raw pixels -> undistorted pixels of ``camera`` (``criteria``: cv2.undistortPoints' iteration, None =
    its default, 5 iterations)."""
    if not camera.has_distortion:
        return uv.astype(float)
    extra = {} if criteria is None else {"criteria": criteria}
    return cv2.undistortPoints(uv.reshape(-1, 1, 2).astype(np.float64), camera.K, camera.dist,
                               P=camera.K, **extra).reshape(-1, 2)


def _normalised(camera: CameraModel, uv: np.ndarray) -> np.ndarray:
    """Undistorted pixels (N, 2) -> homogeneous normalised camera coordinates (N, 3)."""
    return np.column_stack([uv, np.ones(len(uv))]) @ np.linalg.inv(camera.K).T


# ----------------------------------------------------------------------------- per-pair estimators

def horizon_direction(camera: CameraModel, pair: PairTracks, rng: np.random.Generator, min_flow_px: float = 1.0,
                      inlier_px: float = 1.0, min_inlier_ratio: float = 0.6, iters: int = 200) -> np.ndarray | None:
    """Camera-frame direction of motion from the image tracks alone (RANSAC FOE of the track lines), or
    None when the flow is too small, does not expand (not driving forward) or is not concurrent (turning)."""
    flow = np.linalg.norm(pair.u1 - pair.u0, axis=1)
    keep = flow > min_flow_px
    if keep.sum() < 20:
        return None
    x0, x1 = _normalised(camera, pair.u0[keep]), _normalised(camera, pair.u1[keep])
    L = np.cross(x0, x1)  # |L . (v, 1)| / |x0 - v| = distance of x1 from the line through v and x0
    tol = inlier_px / camera.K[0, 0]
    best = None
    for _ in range(iters):
        i, j = rng.choice(len(L), 2, replace=False)
        d = np.cross(L[i], L[j])
        if abs(d[2]) < 1e-9:
            continue
        v = d[:2] / d[2]
        inl = np.abs(L @ np.append(v, 1.0)) < tol * np.linalg.norm(x0[:, :2] - v, axis=1)
        if best is None or inl.sum() > best[0].sum():
            best = inl, v
    if best is None or best[0].mean() < min_inlier_ratio:
        return None
    inl, v = best
    d = vanishing_point(L[inl] / np.linalg.norm(x0[inl, :2] - v, axis=1)[:, None])  # endpoint residuals
    if d[2] < 1e-9:
        return None
    v = d[:2] / d[2]
    # forward driving: points move away from the FOE
    if np.median(np.sum((x1[inl, :2] - x0[inl, :2]) * (x0[inl, :2] - v), axis=1)) <= 0:
        return None
    return d


class BevPairEstimator:
    """The paper's per-pair vanishing point through the BEV of one camera hypothesis, with the pair's
    rotation taken out so that gently turning pairs count too.

    The BEV motion fitted to a pair, in vehicle metres, is ``g' = L g + t`` (``L`` = rotation by -theta
    times the scale/shear that a wrong camera adds). A vehicle whose reference point moves along its
    heading on a constant-curvature arc moves along the chord at theta/2, so
    ``L' = R(theta) L`` and ``t' = R(theta/2) t`` describe the same pair driven straight along the initial
    heading (exact for a correct camera; theta = 0 leaves the fit unchanged), and the lines from the
    lattice ``g`` to ``L' g + t'`` meet at the image of the vehicle's forward axis.
    """

    def __init__(self, camera: CameraModel, grid: BevGrid, lattice: int = 12, ransac_px: float = 2.0,
                 max_rotation: float = np.radians(3.0), min_motion: float | None = None, motion: str = "similarity"):
        self.camera, self.grid = camera, grid
        self.fit = {"similarity": cv2.estimateAffinePartial2D, "affine": cv2.estimateAffine2D}[motion]
        self.ransac_px, self.max_rotation = ransac_px, max_rotation
        self.min_motion = 0.1 * camera.extrinsics.z if min_motion is None else min_motion  # m
        self.V = grid.vehicle_from_pixel()
        self.H_ig = image_from_ground(camera)  # vehicle ground -> undistorted pixel
        self.H_gi = np.linalg.inv(self.H_ig @ self.V)  # undistorted pixel -> BEV pixel
        self.N = np.linalg.inv(camera.K) @ self.H_ig  # vehicle ground -> normalised camera coordinates
        valid = BevWarper(camera, grid).valid
        step = max(1, max(grid.shape) // lattice)
        rows, cols = np.mgrid[step // 2:grid.height:step, step // 2:grid.width:step]
        sel = valid[rows, cols]
        self.lattice = grid.pixel_to_vehicle(np.column_stack([cols[sel], rows[sel]]))  # (M, 2) vehicle metres

    def to_bev(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Undistorted pixels -> BEV pixels, and which of them lie on the ground inside the grid."""
        p = np.column_stack([uv, np.ones(len(uv))]) @ self.H_gi.T
        front = p[:, 2] > 1e-12
        b = p[:, :2] / np.where(front, p[:, 2], 1.0)[:, None]
        inside = front & (b[:, 0] >= 0) & (b[:, 0] < self.grid.width) & (b[:, 1] >= 0) & (b[:, 1] < self.grid.height)
        return b, inside

    def direction(self, pair: PairTracks) -> np.ndarray | None:
        """Camera-frame direction of the vehicle's forward axis from one pair, or None (too few ground
        tracks, rotation above ``max_rotation``, or less than ``min_motion`` forward)."""
        b0, in0 = self.to_bev(pair.u0)
        b1, in1 = self.to_bev(pair.u1)
        ok = in0 & in1
        if ok.sum() < 12 or len(self.lattice) < 4:
            return None
        A, inl = self.fit(b0[ok], b1[ok], method=cv2.RANSAC, ransacReprojThreshold=self.ransac_px,
                          maxIters=2000, confidence=0.999)
        if A is None or inl.sum() < 10:
            return None
        M = self.V @ np.vstack([A, [0.0, 0.0, 1.0]]) @ np.linalg.inv(self.V)  # vehicle k -> vehicle k+gap
        L, t = M[:2, :2], M[:2, 2]
        theta = -np.arctan2(L[1, 0] - L[0, 1], L[0, 0] + L[1, 1])  # vehicle yaw change over the pair
        if abs(theta) > self.max_rotation:
            return None
        moved = self.lattice @ (_rot2(theta) @ L).T + _rot2(theta / 2) @ t
        if np.median(self.lattice[:, 0] - moved[:, 0]) < self.min_motion:  # ground slides back as we drive
            return None
        def h(g):
            return np.column_stack([g, np.ones(len(g))]) @ self.N.T
        return vanishing_point(_unit_lines(h(self.lattice), h(moved)))


def _rot2(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s], [s, c]])


# --------------------------------------------------------------------------------------- combining

def robust_mean_angles(angles: np.ndarray, z_thresh: float = 2.5, floor: float = np.radians(0.02)
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Z-score outlier rejection on per-pair (pitch, yaw) rows (N, 2), repeated until stable.
    Returns (mean (2,), std (2,), kept mask (N,)); ``floor`` (rad) bounds the std from below."""
    keep = np.ones(len(angles), bool)
    for _ in range(20):
        m, s = angles[keep].mean(0), np.maximum(angles[keep].std(0), floor)
        new = np.all(np.abs(angles - m) <= z_thresh * s, axis=1)
        if new.sum() < 2 or np.array_equal(new, keep):
            break
        keep = new
    return angles[keep].mean(0), angles[keep].std(0), keep


def _combine(camera: CameraModel, dirs: list[np.ndarray], stage: str, z_thresh: float) -> CalibrationStep | None:
    if len(dirs) < 2:
        return None
    roll = camera.extrinsics.roll
    ang = np.array([angles_from_direction(d, roll) for d in dirs])
    mean, std, keep = robust_mean_angles(ang, z_thresh)
    return CalibrationStep(stage, float(mean[0]), float(mean[1]), len(dirs), int(keep.sum()), float(std[0]),
                           float(std[1]))


# ----------------------------------------------------------------------------------------- driver

def calibrate_from_motion(frames: Recording | Iterable, camera: CameraModel | None = None,
                          grid: BevGrid | None = None, *, gap: int = 4, stride: int = 2,
                          max_frames: int | None = None, use_horizon: bool = True, iterations: int = 8,
                          tol: float = np.radians(0.005), max_rotation: float = np.radians(3.0),
                          motion: str = "affine", z_thresh: float = 2.5, seed: int = 0,
                          progress: bool = False, pairs: list[PairTracks] | None = None) -> CalibrationResult:
    """Correct ``camera``'s mounting pitch and yaw from the motion seen in ``frames``.

    ``frames``: a Recording (its camera is the default) or an iterable of Frames / images. ``grid``: the
    BEV region used for the ground tracks (default :func:`default_grid`). Pairs are frames ``gap`` apart,
    one starting every ``stride`` frames. ``use_horizon``: start from the homography-free estimate instead
    of the camera's own pitch/yaw. The BEV stage then iterates (secant steps on the fixed point) up to
    ``iterations`` times, until pitch and yaw change by less than ``tol`` (rad); without convergence (real
    data: the pair selection changes with the camera) the result is the mean of the last half of the
    steps. ``max_rotation`` (rad): largest yaw change of a pair that is still used. ``motion``: the BEV
    motion model, ``affine`` (6 dof, default: it also absorbs the first-order perspective error of a wrong
    pitch, so one step lands near the fixed point) or ``similarity`` (the paper's 4 dof; its pitch map has
    slope about -0.4, hence the secant steps). ``pairs``: tracks already made (undistorted pixels of
    ``camera``, as :func:`track_pairs` gives them); ``frames`` is then not read. Raises ValueError when no
    pair is usable.
    """
    total = max_frames
    if isinstance(frames, Recording):
        camera = camera or frames.camera
        total = len(frames) if max_frames is None else min(max_frames, len(frames))
        frames = frames.frames(stop=max_frames) if pairs is None else frames
    if camera is None:
        raise ValueError("calibrate_from_motion needs a camera (or a Recording)")
    if camera.extrinsics is None:
        raise ValueError("the camera needs extrinsics (the height z at least) to build the BEV")
    if camera.ground_homography is not None:
        log.warning("dropping the camera's ground_homography: the corrected extrinsics replace it")
    cam = replace(camera, ground_homography=None)
    grid = grid or default_grid(cam)
    cv2.setRNGSeed(seed)  # RANSAC inside OpenCV
    rng = np.random.default_rng(seed)
    if pairs is None:
        pairs = track_pairs(frames, cam, gap=gap, stride=stride, max_frames=max_frames, progress=progress,
                            total=total)
    if not pairs:
        raise ValueError("no trackable frame pairs (too few frames or no texture)")
    history: list[CalibrationStep] = []
    if use_horizon:
        step = _combine(cam, [d for p in pairs if (d := horizon_direction(cam, p, rng)) is not None], "horizon",
                        z_thresh)
        if step is None:
            log.warning("horizon estimate: too few usable pairs; starting from the camera's own mounting")
        else:
            history.append(step)
            cam = cam.with_extrinsics(pitch=step.pitch, yaw=step.yaw)
    x = np.array([cam.extrinsics.pitch, cam.extrinsics.yaw])
    last: tuple[np.ndarray, np.ndarray] | None = None  # previous (input, output) of the BEV map
    converged = False
    for i in range(iterations):
        est = BevPairEstimator(cam, grid, max_rotation=max_rotation, motion=motion)
        step = _combine(cam, [d for p in pairs if (d := est.direction(p)) is not None], f"bev {i + 1}", z_thresh)
        if step is None:
            break
        history.append(step)
        fx = np.array([step.pitch, step.yaw])
        if np.max(np.abs(fx - x)) < tol:
            converged = True
            break
        x, last = _secant(x, fx, last), (x, fx)
        cam = cam.with_extrinsics(pitch=float(x[0]), yaw=float(x[1]))
    if not history:
        raise ValueError(f"no usable frame pairs among {len(pairs)} tracked pairs (not driving forward?)")
    bev = [h for h in history if h.stage.startswith("bev")]
    if bev and not converged:  # still wandering by pair-selection noise: average the last half of the steps
        tail = bev[len(bev) // 2:]
        cam = cam.with_extrinsics(pitch=float(np.mean([h.pitch for h in tail])),
                                  yaw=float(np.mean([h.yaw for h in tail])))
    else:
        cam = cam.with_extrinsics(pitch=history[-1].pitch, yaw=history[-1].yaw)
    e0, e1 = camera.extrinsics, cam.extrinsics
    return CalibrationResult(cam, e1.pitch - e0.pitch, e1.yaw - e0.yaw, history[-1].n_pairs, history[-1].n_inliers,
                             history)


def _secant(x: np.ndarray, fx: np.ndarray, last: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
    """Next input for the fixed point x = f(x), per angle: a secant step on r = f(x) - x once two
    evaluations exist (the BEV map's slope for pitch is about -0.4 with a similarity fit, so plain
    iteration oscillates), else plain iteration. The slope of r is kept in [-2, -0.5] (f contracting), so
    noise in f is amplified at most twofold."""
    if last is None:
        return fx
    x0, f0 = last
    r, r0 = fx - x, f0 - x0
    dx = x - x0
    slope = np.where(np.abs(dx) > 1e-6, (r - r0) / np.where(np.abs(dx) > 1e-6, dx, 1.0), -1.0)
    return x - r / np.clip(slope, -2.0, -0.5)


class PitchMonitor:
    """On-line check of the camera's mounting pitch (a bump on a kart can leave the camera pitched
    differently for the rest of the run), from the visual odometry's per-step estimate of the
    keyframe camera's pitch error (:func:`fgloc.odometry.keyframe_pitch`): vibration is zero-mean and
    averages out, a new mounting shows as a persistent offset. ``update(step)`` returns the correction
    (rad, to add to the camera's pitch: the median of the newest half-window) once the median of the
    last ``window`` estimates is beyond ``threshold_deg``, else None; after a correction it starts
    afresh (the BEV has changed).

    On a rough road the body's vibration swings the window median past the threshold for a fraction
    of a second, and each false correction rebuilds the BEV, restarts VO and, the BEV now being wrong,
    provokes the next. Guards: with ``noise_z`` > 0 the median must also lie beyond ``noise_z`` robust
    standard deviations of earlier window medians (the last ``history`` that did not trigger, each taken
    in only ``window`` steps later, so that a jump is reported before its own rise counts as noise; until
    ``window`` of them are in, nothing is reported: the first ``3 window`` steps only learn), it must stay
    beyond that limit for ``persist_s`` seconds, and the newest half-window's median (the correction)
    must be beyond it too. ``noise_z`` 0 and ``persist_s`` 0: the threshold alone."""

    def __init__(self, window: int = 20, threshold_deg: float = 1.0, noise_z: float = 0.0, persist_s: float = 0.0,
                 history: int = 200):
        self.window, self.threshold, self.noise_z = window, np.radians(threshold_deg), float(noise_z)
        self.persist_s = float(persist_s)
        self.samples: deque[float] = deque(maxlen=window)
        self.medians: deque[float] = deque(maxlen=history)  # the noise: window medians that did not trigger
        self._recent: deque[float] = deque()                # ... not yet old enough to count
        self._beyond_since: float | None = None  # time of the first step of the current run beyond the limit

    def limit(self) -> float:
        """The median (rad) beyond which the pitch counts as off: the threshold, or the noise's ``noise_z``
        robust standard deviations where that is larger."""
        if self.noise_z <= 0:
            return self.threshold
        if len(self.medians) < self.window:
            return np.inf  # still learning the noise
        h = np.asarray(self.medians)
        return max(self.threshold, self.noise_z * 1.4826 * float(np.median(np.abs(h - np.median(h)))))

    def update(self, step) -> float | None:
        if step is None or not step.ok or not np.isfinite(step.keyframe_pitch):
            return None
        self.samples.append(float(step.keyframe_pitch))
        if len(self.samples) < self.window:
            return None
        median, limit = float(np.median(self.samples)), self.limit()
        if abs(median) < limit:
            self._recent.append(median)
            if len(self._recent) > self.window:
                self.medians.append(self._recent.popleft())
            self._beyond_since = None
            return None
        if self._beyond_since is None:
            self._beyond_since = float(step.t)
        # the window's median crosses once at least half of it is after a jump: the newest half is all after it
        correction = float(np.median(list(self.samples)[self.window // 2:]))
        if step.t - self._beyond_since < self.persist_s or abs(correction) < limit:
            return None  # not for long enough, or the newest half does not bear it out
        self.samples.clear()
        self._recent.clear()      # the jump's own rise is not noise
        self._beyond_since = None
        return correction
