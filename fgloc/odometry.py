"""Visual odometry on the bird's-eye view, with a covariance per step.

Per frame: Gaussian blur (common scale), keypoints inside the eroded valid region, matches or LK tracks
against the current keyframe (front ends in :mod:`fgloc.vo.frontends`), a robust rigid planar fit in
metric BEV coordinates (:mod:`fgloc.vo.rigid`; given the camera, with the frame's pitch / roll vibration
fitted too) converted exactly to the vehicle's pose in the keyframe, and the step from the previous
frame as the difference of two such poses. Measuring against a keyframe
that is kept for up to ``keyframe_distance`` metres stops the per-frame BEV distortion (camera
vibration) from accumulating as a random walk. A step with too few inliers, a degenerate fit or an
implausible jump is reported as failed (``ok=False``, no guess); the next frame is then measured from the
last good frame for up to ``max_bridge`` frames, after which the chain restarts at the current frame.
Optionally near-still frames are dropped (``status="still"``), the gap bridged by the next step.
:func:`fuse_wheel_odometry` combines a step with integrated wheel odometry, :func:`dead_reckon` chains
the steps of a whole recording from its start pose.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import cv2
import numpy as np

from .bev import BevGrid, BevWarper
from .geometry import between, compose, inverse, transform_points, wrap_angle
from .vo.frontends import Features, LKFrontend, make_frontend
from .vo.rigid import fit_rigid, vehicle_motion
from .vo.wheel import compose_with_cov, fuse_wheel_odometry, integrate_wheel

__all__ = [
    "OdometryStep",
    "VisualOdometry",
    "compose_with_cov",
    "dead_reckon",
    "drift",
    "fuse_wheel_odometry",
    "integrate_wheel",
]
log = logging.getLogger(__name__)


@dataclass
class OdometryStep:
    """Motion of the vehicle frame from the reference frame (at ``t - dt``: the previous frame, or the
    last good one when frames in between failed or were dropped) to the frame at ``t``, expressed in the
    reference vehicle frame (x forward, y left, yaw): ``pose_t = compose(pose_{t-dt}, delta)``."""

    t: float
    dt: float
    delta: np.ndarray        # (3,) m, m, rad; zeros when not ok
    cov: np.ndarray | None   # (3, 3) covariance of delta; None when not ok
    n_inliers: int
    ok: bool
    status: str = "ok"       # ok | few_matches | few_inliers | degenerate | too_fast | still
    n_matches: int = 0
    rms_px: float = float("nan")  # RMS inlier residual against the keyframe, BEV px
    keyframe: bool = False   # this frame became the new keyframe
    tilt: np.ndarray | None = None  # (2,) fitted camera pitch, roll of this frame relative to the keyframe, rad
    keyframe_pitch: float = float("nan")      # the keyframe camera's own pitch error, rad (:func:`keyframe_pitch`)
    keyframe_pitch_std: float = float("nan")  # its standard deviation, rad (nan: not measured)
    road_pitch: float = float("nan")      # pitch of the road ahead against the nominal camera, rad (odometry.road_pitch)
    road_pitch_std: float = float("nan")  # its standard deviation, rad (nan: not tracked)


@dataclass
class _Keyframe:
    img: np.ndarray
    mask: np.ndarray
    feats: Features
    t: float


@dataclass
class _Last:
    """The last good frame: its image and time, and its pose (and covariance) in the keyframe."""

    img: np.ndarray
    t: float
    pose: np.ndarray
    cov: np.ndarray


class VisualOdometry:
    """Keyframe-based VO on BEV images of one :class:`BevGrid` (``cfg``: :class:`OdometryConfig`)."""

    def __init__(self, cfg, grid: BevGrid, camera=None):
        """``camera`` (optional :class:`CameraModel` with extrinsics): with ``cfg.estimate_tilt`` each
        step also fits the current frame's camera pitch and roll relative to the keyframe (vibration)."""
        self.cfg = cfg
        self.grid = grid
        self.frontend = make_frontend(cfg)
        self.tilt = tilt_basis(camera) if cfg.estimate_tilt and camera is not None else None
        self.bend = pitch_bend(camera) if self.tilt is not None else None
        self.road = ground_to_nominal(camera) if cfg.road_pitch and self.tilt is not None else None
        self.lk = isinstance(self.frontend, LKFrontend)
        self.rng = np.random.default_rng(cfg.seed)
        self._mask_cache: tuple | None = None
        self.reset()

    def reset(self) -> None:
        """Forget the keyframe: the next frame starts a new chain (``step`` returns None)."""
        self._kf: _Keyframe | None = None
        self._last: _Last | None = None
        self._tracks: np.ndarray | None = None  # LK: positions in the last good frame of the keyframe points
        self._alive: np.ndarray | None = None   # LK: which keyframe points are still tracked
        self._fails = 0
        self._rate: np.ndarray | None = None    # last good motion per second (LK prediction)
        self._road_prior = (0.0, np.radians(self.cfg.road_pitch_prior_deg) ** 2)  # road pitch: mean, variance

    @property
    def keyframe_points(self) -> np.ndarray:
        """(N, 2) BEV pixels (col, row) of the current keyframe's keypoints (for plots and checks)."""
        return np.zeros((0, 2), np.float32) if self._kf is None else self._kf.feats.pts

    def step(self, bev_gray: np.ndarray, t: float, valid: np.ndarray | None = None,
             avoid: np.ndarray | None = None) -> OdometryStep | None:
        """One BEV frame (uint8 grayscale, or BGR) at time ``t`` s; None for the first frame.

        ``valid``: (H, W) bool of BEV pixels the camera sees (``BevWarper.valid``); ``avoid``: optional
        (H, W) mask of pixels to keep keypoints away from (e.g. dilated lane paint).
        """
        if bev_gray.shape[:2] != self.grid.shape:
            raise ValueError(f"BEV image is {bev_gray.shape[:2]}, the grid is {self.grid.shape}")
        gray = cv2.cvtColor(bev_gray, cv2.COLOR_BGR2GRAY) if bev_gray.ndim == 3 else bev_gray
        s = self.cfg.blur_sigma
        img = cv2.GaussianBlur(gray, (0, 0), s) if s > 0 else gray
        mask = self._mask(valid, avoid)
        t = float(t)
        if self._kf is None:
            self._new_keyframe(img, mask, t)
            return None
        last = self._last
        dt = t - last.t
        # correspondences keyframe point (px) <-> current position (px)
        cur = None
        if self.lk:
            idx = np.flatnonzero(self._alive)
            q, ok = self.frontend.track(last.img, img, self._tracks[idx], mask, self._predict(idx, img, mask, dt))
            idx, q_px = idx[ok], q[ok]
            p_px = self._kf.feats.pts[idx]
        else:
            cur = self.frontend.detect(img, mask)
            ia, ib = self.frontend.match(self._kf.feats, cur)
            p_px, q_px = self._kf.feats.pts[ia], cur.pts[ib]
        step, pose, cov, inl = self._measure(p_px, q_px, t, dt)
        if step.ok:
            self._last = _Last(img, t, pose, cov)
            self._fails = 0
            self._rate = step.delta / max(dt, 1e-6)
            if np.isfinite(step.road_pitch):  # the grade may change as far on as the car drove
                walk = np.radians(self.cfg.road_pitch_walk_deg) ** 2 * float(np.hypot(*step.delta[:2]))
                self._road_prior = (step.road_pitch, step.road_pitch_std ** 2 + walk)
            if self.lk:
                self._alive[:] = False
                self._alive[idx[inl]] = True
                self._tracks[idx] = q_px
            if self._keyframe_due(pose, int(inl.sum())):
                self._new_keyframe(img, mask, t, cur)
                step.keyframe = True
        elif step.status != "still":
            self._fails += 1
            if self._fails > self.cfg.max_bridge:  # the last good frame is out of reach: restart here
                log.debug("VO chain restarted at t=%.3f after %d failed steps", t, self._fails)
                self._new_keyframe(img, mask, t, cur)
                self._rate = None
        return step

    def keep_out(self, region: np.ndarray) -> np.ndarray:
        """The ``avoid`` mask for :meth:`step` around a BEV region that must give no features (an
        occluder): the region grown by the front end's reach (half the LK window or descriptor patch,
        plus the blur), so that no feature's window takes in the region's edges, which stand still."""
        c = self.cfg
        r = (c.lk_window if self.lk else c.patch_size) // 2 + int(np.ceil(2 * c.blur_sigma))
        kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * r + 1, 2 * r + 1))
        return cv2.dilate((np.asarray(region) > 0).astype(np.uint8), kernel) > 0

    def _new_keyframe(self, img, mask, t: float, feats: Features | None = None) -> None:
        feats = self.frontend.detect(img, mask) if feats is None else feats
        self._kf = _Keyframe(img, mask, feats, t)
        self._last = _Last(img, t, np.zeros(3), np.zeros((3, 3)))
        self._fails = 0
        if self.lk:
            self._tracks = feats.pts.copy()
            self._alive = np.ones(len(feats.pts), bool)

    def _keyframe_due(self, pose: np.ndarray, n_inliers: int) -> bool:
        c = self.cfg
        return (np.hypot(pose[0], pose[1]) >= c.keyframe_distance or abs(pose[2]) >= c.keyframe_angle
                or n_inliers < c.keyframe_min_fraction * len(self._kf.feats.pts) or n_inliers < 2 * c.min_inliers)

    def _mask(self, valid, avoid) -> np.ndarray:
        """uint8 detection/tracking mask: the valid region eroded (cached per ``valid`` array), minus ``avoid``."""
        if self._mask_cache is None or self._mask_cache[0] is not valid:
            m = np.full(self.grid.shape, 255, np.uint8) if valid is None else (np.asarray(valid) > 0).astype(np.uint8) * 255
            e = self.cfg.valid_erode_px
            if e > 0:  # the image border counts as an edge of the valid region too
                m[:e, :] = m[-e:, :] = 0
                m[:, :e] = m[:, -e:] = 0
                m = cv2.erode(m, cv2.getStructuringElement(cv2.MORPH_RECT, (2 * e + 1, 2 * e + 1)))
            self._mask_cache = (valid, m)
        m = self._mask_cache[1]
        if avoid is not None:
            m = m.copy()
            m[np.asarray(avoid) > 0] = 0
        return m

    def _predict(self, idx: np.ndarray, img: np.ndarray, mask: np.ndarray, dt: float) -> np.ndarray | None:
        """Where the tracked points of the last good frame should appear now (the LK start), BEV px:
        constant velocity after a good step, else the global shift found by phase correlation."""
        pts = self._tracks[idx]
        if len(pts) == 0:
            return None
        if self._rate is not None:
            p = self.grid.pixel_to_vehicle(pts)
            return self.grid.vehicle_to_pixel(transform_points(inverse(self._rate * dt), p))
        last = self._last
        both = (self._kf.mask > 0) & (mask > 0)
        if both.sum() < 100:
            return None
        a, b = last.img.astype(np.float32), img.astype(np.float32)
        a = np.where(both, a - a[both].mean(), 0.0).astype(np.float32)  # the static valid-region border
        b = np.where(both, b - b[both].mean(), 0.0).astype(np.float32)  # must not pull the shift to zero
        (dx, dy), response = cv2.phaseCorrelate(a, b)
        if response < 0.1:  # no clear peak (e.g. a sharp turn): let the LK pyramid search from zero
            return None
        return pts + np.array([dx, dy], np.float32)

    def _measure(self, p_px, q_px, t: float, dt: float):
        """Step, pose in the keyframe, its covariance and the inlier mask (or a failed step)."""
        c, res = self.cfg, self.grid.resolution
        n = len(p_px)

        def failed(status, n_inl=0, rms=float("nan")):
            return OdometryStep(t, dt, np.zeros(3), None, n_inl, False, status, n, rms), None, None, None

        if n < c.min_inliers:
            return failed("few_matches")
        P, Q = self.grid.pixel_to_vehicle(p_px), self.grid.pixel_to_vehicle(q_px)
        fit = fit_rigid(P, Q, c.ransac_threshold_px * res, c.ransac_iterations, self.rng,
                        sigma_floor=c.residual_floor_px * res, tilt=self.tilt,
                        tilt_prior=np.radians(c.tilt_prior_deg))
        if fit is None:
            return failed("degenerate")
        m, rms = int(fit.inliers.sum()), fit.rms / res
        if m < c.min_inliers or m < c.min_inlier_ratio * n:
            return failed("few_inliers", m, rms)
        if fit.spread < c.min_spread_px * res:
            return failed("degenerate", m, rms)
        road = (np.nan, np.nan)
        if self.road is not None:  # the motion on the road as it tilts ahead, its pitch tracked step by step
            fit, road = road_pitch_fit(P[fit.inliers], Q[fit.inliers], fit, self.road, *self._road_prior,
                                       np.radians(c.tilt_prior_deg), c.residual_floor_px * res)
        pose, cov = vehicle_motion(fit)  # the current frame in the keyframe
        pose[2] = wrap_angle(pose[2])
        cov = cov * c.cov_scale ** 2
        last = self._last
        delta = between(last.pose, pose)
        dist = float(np.hypot(delta[0], delta[1]))
        if dist > c.max_translation:
            return failed("too_fast", m, rms)
        if c.min_motion > 0 and dist < c.min_motion and abs(delta[2]) < c.min_rotation:
            return failed("still", m, rms)
        # delta = last^-1 * pose: first order in both, their errors taken as independent (per-frame BEV
        # distortion dominates), plus the per-metre floor
        ca, sa = np.cos(last.pose[2]), np.sin(last.pose[2])
        RT = np.array([[ca, sa], [-sa, ca]])
        d = pose[:2] - last.pose[:2]
        A = np.zeros((3, 3))
        A[:2, :2] = -RT
        A[:2, 2] = np.array([[-sa, ca], [-ca, -sa]]) @ d
        A[2, 2] = -1.0
        B = np.eye(3)
        B[:2, :2] = RT
        dcov = A @ last.cov @ A.T + B @ cov @ B.T + np.diag([(c.rel_sigma_long * dist) ** 2,
                                                           (c.rel_sigma_lat * dist) ** 2, 0.0])
        kp = (np.nan, np.nan)
        if c.pitch_monitor and self.tilt is not None and np.hypot(*pose[:2]) >= c.min_spread_px * res:  # needs motion
            kp = keyframe_pitch(P[fit.inliers], Q[fit.inliers], fit, self.tilt, self.bend,
                                np.radians(c.tilt_prior_deg), c.residual_floor_px * res)
        return (OdometryStep(t, dt, delta, dcov, m, True, "ok", n, rms, tilt=fit.tilt, keyframe_pitch=kp[0],
                             keyframe_pitch_std=kp[1], road_pitch=road[0], road_pitch_std=road[1]),
                pose, cov, fit.inliers)


def keyframe_pitch(p: np.ndarray, q: np.ndarray, fit, basis, bend, tilt_prior: float, sigma_floor: float = 0.0,
                   iterations: int = 3) -> tuple[float, float]:
    """The pitch error (rad) shared by the keyframe's camera and, with the fitted vibration on top, the
    current one, and its std, from one step's inlier pairs ``p`` (keyframe) -> ``q`` (current frame),
    vehicle metres, refitted jointly with the motion and the current frame's tilt.

    A camera pitched by ``d`` more than its model bends both BEVs alike: the ground is ``bend(d)`` of
    the nominal points (:func:`pitch_bend`), and the current frame's vibration ``tau`` (zero-mean prior
    ``tilt_prior``) moves it on by ``D tau`` (``basis``, :func:`tilt_basis`). A rigid motion then
    leaves the residual ``(R D(p) - D(q)) d``, which ``tau`` cannot absorb once the vehicle has moved
    (``D`` changes along the road); Gauss-Newton on the exact bend. One estimate holds the keyframe's
    own vibration too; averaged over keyframes (:class:`~fgloc.autocalib.PitchMonitor`) it is the
    mounting's error."""
    theta, t, d = float(fit.theta), np.asarray(fit.t, float).copy(), 0.0
    tau = np.zeros(basis(p[:1]).shape[2]) if fit.tilt is None else np.asarray(fit.tilt, float).copy()
    k = len(tau)
    for _ in range(iterations):
        G = bend(d)
        pc, qc = (_apply_homography(G, x) for x in (p, q))
        Dp, Dq = basis(pc), basis(qc)
        c, s = np.cos(theta), np.sin(theta)
        R = np.array([[c, -s], [s, c]])
        rp = pc @ R.T
        r = (rp + t - qc - np.einsum("nak,k->na", Dq, tau)).reshape(-1)
        J = np.zeros((2 * len(p), 4 + k))  # d residual / d (tx, ty, theta, tau..., pitch error)
        J[0::2, 0] = J[1::2, 1] = 1.0
        J[0::2, 2], J[1::2, 2] = -rp[:, 1], rp[:, 0]
        J[:, 3:3 + k] = -Dq.reshape(-1, k)
        J[:, -1] = (np.einsum("ab,nb->na", R, Dp[:, :, 0]) - Dq[:, :, 0]).reshape(-1)
        sigma2 = max(float(r @ r) / max(len(r) - J.shape[1], 1), sigma_floor ** 2, 1e-12)
        A, g = J.T @ J, J.T @ r
        A[3:3 + k, 3:3 + k] += np.eye(k) * sigma2 / tilt_prior ** 2
        g[3:3 + k] += tau * sigma2 / tilt_prior ** 2
        try:
            step = np.linalg.solve(A, -g)
        except np.linalg.LinAlgError:
            return float("nan"), float("nan")
        t, theta, tau, d = t + step[:2], theta + step[2], tau + step[3:3 + k], d + step[-1]
    var = sigma2 * np.linalg.inv(A)[-1, -1]
    return float(d), float(np.sqrt(max(var, 0.0)))


def road_pitch_fit(p: np.ndarray, q: np.ndarray, fit, to_nominal, mean: float, var: float, tilt_prior: float,
                   sigma_floor: float = 0.0, iterations: int = 3, eps: float = 1e-6):
    """``fit`` (a :class:`~fgloc.vo.rigid.RigidFit` with pitch and roll tilt) refitted on its inlier pairs
    ``p`` (keyframe) -> ``q`` (current frame), nominal BEV metres, with a pitch ``d`` of the ground
    against the nominal camera that both frames share (prior ``N(mean, var)``, rad): ``(the refit with
    the motion between the true ground points and its covariance, d and tilt marginalised, (d, std))``;
    ``(fit, (nan, nan))`` where the system is singular. ``to_nominal``: :func:`ground_to_nominal`.

    A road whose grade changes tilts the ground ahead against the car's own plane, for both frames of
    a short step alike, and the flat-road BEV stretches or shrinks the step (configs/kitti.yaml). The
    model: the true keyframe points ``X = to_nominal(d)^-1 p`` move rigidly to ``R X + t``, which the
    current camera (pitched ``d`` plus its tilt ``tau``) sees at ``to_nominal(d + tau) (R X + t) = q``.
    The residual is taken in the nominal BEV, where the feature noise is: measured on the corrected
    ground (as :func:`keyframe_pitch` does), the fit would favour the pitch that shrinks the ground,
    and with it the residuals (+1.1 deg at no pitch with 3 cm of noise through the KITTI camera,
    tests/test_realdata_kitti_convert.py)."""
    from dataclasses import replace

    k = len(fit.tilt)  # pitch, roll
    x0 = np.concatenate([fit.t, [fit.theta], fit.tilt, [mean]])
    prior_mean = np.zeros(len(x0))
    prior_mean[-1] = mean
    info = np.zeros(len(x0))  # prior information per parameter (tilt: zero mean)
    info[3:3 + k], info[-1] = 1.0 / tilt_prior ** 2, 1.0 / max(var, 1e-12)

    def project(x):  # the true keyframe points, moved, and where the current camera shows them
        X = _apply_homography(np.linalg.inv(to_nominal(x[-1], 0.0)), p)
        c, s = np.cos(x[2]), np.sin(x[2])
        y = X @ np.array([[c, s], [-s, c]]) + x[:2]
        H = to_nominal(x[-1] + x[3], x[4] if k > 1 else 0.0)
        return X, y, H, _apply_homography(H, y)

    x = x0.copy()
    for _ in range(iterations):
        X, y, H, qh = project(x)
        r = (qh - q).reshape(-1)
        w = np.column_stack([y, np.ones(len(y))]) @ H[2]
        Jy = (H[None, :2, :2] - qh[:, :, None] * H[None, 2:3, :2]) / w[:, None, None]  # d q / d y per point
        J = np.empty((len(r), len(x)))
        J[:, :2] = Jy.reshape(-1, 2)  # d y / d t is the identity
        c, s = np.cos(x[2]), np.sin(x[2])
        J[:, 2] = np.einsum("nab,nb->na", Jy, X @ np.array([[-s, c], [-c, -s]])).reshape(-1)
        for i in range(3, len(x)):  # the angles: central differences
            e = np.zeros(len(x))
            e[i] = eps
            J[:, i] = ((project(x + e)[3] - project(x - e)[3]) / (2 * eps)).reshape(-1)
        sigma2 = max(float(r @ r) / max(len(r) - len(x), 1), sigma_floor ** 2, 1e-12)
        A = J.T @ J + np.diag(info) * sigma2
        g = J.T @ r + info * sigma2 * (x - prior_mean)
        try:
            x = x - np.linalg.solve(A, g)
        except np.linalg.LinAlgError:
            return fit, (float("nan"), float("nan"))
    cov = sigma2 * np.linalg.inv(A)
    refit = replace(fit, theta=float(x[2]), t=x[:2].copy(), tilt=x[3:3 + k].copy(), cov=cov[:3, :3])
    return refit, (float(x[-1]), float(np.sqrt(max(cov[-1, -1], 0.0))))


def ground_to_nominal(camera):
    """For a camera with extrinsics: ``(d_pitch, d_roll) -> M`` (3x3), true ground point (vehicle metres,
    homogeneous) -> the nominal BEV point where ``camera`` pitched and rolled that much more shows it
    (:func:`~fgloc.camera.image_from_ground` of the tilted camera, built from the rotations directly:
    the fit calls it some forty times a step). None where :func:`tilt_basis` is None."""
    from .camera import R0, image_from_ground, rot_x, rot_y, rot_z

    if camera is None or camera.extrinsics is None or camera.ground_homography is not None:
        return None
    ext, to_bev = camera.extrinsics, np.linalg.inv(image_from_ground(camera))
    K, t_vc, yaw = np.asarray(camera.K, float), np.array([ext.x, ext.y, ext.z], float), rot_z(ext.yaw)

    def to_nominal(a: float, b: float) -> np.ndarray:
        R_cv = (yaw @ rot_y(ext.pitch + a) @ rot_x(ext.roll + b) @ R0).T
        return to_bev @ K @ np.column_stack([R_cv[:, 0], R_cv[:, 1], -R_cv @ t_vc])

    return to_nominal


def _apply_homography(G: np.ndarray, x: np.ndarray) -> np.ndarray:
    h = np.column_stack([x, np.ones(len(x))]) @ G.T
    return h[:, :2] / h[:, 2:3]


def pitch_bend(camera):
    """For a camera with extrinsics: ``d -> G`` (3x3), nominal BEV ground point (vehicle metres,
    homogeneous) -> the ground point that a camera pitched ``d`` rad more than ``camera`` sees
    through the same pixel. None where :func:`tilt_basis` is None."""
    from .camera import image_from_ground

    if camera is None or camera.extrinsics is None or camera.ground_homography is not None:
        return None
    H = image_from_ground(camera)
    pitch = camera.extrinsics.pitch
    return lambda d: np.linalg.inv(image_from_ground(camera.with_extrinsics(pitch=pitch + d))) @ H


def tilt_basis(camera, eps: float = 1e-4):
    """For a camera with extrinsics: ``q (N, 2) -> D (N, 2, 2)``, how far the true ground point behind a
    nominal BEV point ``q`` (vehicle metres) moves per radian of extra camera pitch and roll. None for a
    camera given only by a ground homography (no mounting angles to perturb)."""
    from .camera import image_from_ground

    if camera is None or camera.extrinsics is None or camera.ground_homography is not None:
        return None
    ext = camera.extrinsics
    H = image_from_ground(camera)
    G = [np.linalg.inv(image_from_ground(camera.with_extrinsics(**{k: getattr(ext, k) + eps}))) @ H
         for k in ("pitch", "roll")]  # nominal ground -> pixel -> ground seen by the tilted camera

    def basis(q: np.ndarray) -> np.ndarray:
        h = np.column_stack([q, np.ones(len(q))])
        out = np.empty((len(q), 2, len(G)))
        for k, g in enumerate(G):
            w = h @ g.T
            out[:, :, k] = (w[:, :2] / w[:, 2:3] - q) / eps
        return out

    return basis


def dead_reckon(recording, cfg, max_frames: int | None = None, progress: bool = True):
    """Chain VO steps over a recording from its start pose (``cfg``: :class:`PipelineConfig`).

    Returns ``(Trajectory with covariances, summary dict)``. Frames without a usable step carry the
    last motion forward (constant velocity) with twice its standard deviation, a guess that
    ``summary["bridged_frames"]`` lists (frame indices); the next good step is composed onto its own
    reference frame's pose. With ``odometry.wheel_fusion`` and an odometry.csv,
    wheel motion is fused into each step, and used alone where VO failed. Times are capture times
    (:class:`~fgloc.stamps.CaptureClock`, ``monitor.stale_frames``): ``summary["stale_frames"]`` lists
    the frames re-timed; ``summary["frame_index"]`` is each trajectory sample's frame index.
    """
    from tqdm import tqdm

    from .formats.trajectory import Trajectory
    from .stamps import CaptureClock

    oc = cfg.odometry
    clock = CaptureClock.from_config(cfg.monitor)
    grid = BevGrid.from_config(cfg.bev)
    warper = BevWarper(recording.camera, grid)
    vo = VisualOdometry(oc, grid, recording.camera)
    wheel = recording.odometry if oc.wheel_fusion else None
    if oc.wheel_fusion and wheel is None:
        log.warning("odometry.wheel_fusion is set but %s has no odometry.csv: VO only", recording.root)
    pose = np.zeros(3) if recording.start_pose is None else np.asarray(recording.start_pose, float)
    cov = np.zeros((3, 3)) if recording.start_sigma is None else np.diag(np.asarray(recording.start_sigma) ** 2)
    ts, poses, covs, bridged, stale, index = [], [], [], [], [], []
    status: dict[str, int] = {}
    inliers, vo_wall, vo_cpu, last = [], 0.0, 0.0, None  # last = (rate, rate cov per s^2) of the last motion
    n = len(recording) if max_frames is None else min(max_frames, len(recording))
    for frame in tqdm(recording.frames(stop=n), total=n, desc="odometry", unit="frame", disable=not progress):
        img = frame.image if frame.image.ndim == 2 else cv2.cvtColor(frame.image, cv2.COLOR_BGR2GRAY)
        bev = warper.warp(img)
        t = frame.t
        if clock is not None:
            t = clock.update(img, frame.t).t
            if t != frame.t:
                stale.append(frame.index)
        t0, c0 = time.perf_counter(), time.process_time()
        step = vo.step(bev, t, warper.valid)
        vo_wall += time.perf_counter() - t0
        vo_cpu += time.process_time() - c0
        if step is not None:
            status[step.status] = status.get(step.status, 0) + 1
            k = int(np.argmin(np.abs(np.asarray(ts) - (step.t - step.dt))))  # the step's reference frame
            ref_pose, ref_cov = poses[k], covs[k]
            delta, dcov = (step.delta, step.cov) if step.ok else (None, None)
            if step.ok:
                inliers.append(step.n_inliers)
            if wheel is not None:
                w = integrate_wheel(wheel, step.t - step.dt, step.t, oc.wheel_sigma_v, oc.wheel_sigma_omega)
                if w is not None and step.status != "still":
                    delta, dcov = fuse_wheel_odometry(delta, dcov, *w)
            if delta is None and step.status == "still":
                delta, dcov = np.zeros(3), np.zeros((3, 3))
            elif delta is None and last is not None:  # bridge: constant velocity, doubled std
                delta, dcov = last[0] * step.dt, 4.0 * last[1] * step.dt ** 2
                bridged.append(frame.index)
            elif delta is None:
                delta, dcov = np.zeros(3), np.zeros((3, 3))
                bridged.append(frame.index)
            elif step.dt > 0:
                last = (delta / step.dt, dcov / step.dt ** 2)
            pose, cov = compose_with_cov(ref_pose, ref_cov, delta, dcov)
        ts.append(t)
        index.append(frame.index)
        poses.append(pose)
        covs.append(cov)
    traj = Trajectory(np.array(ts), np.array(poses).reshape(-1, 3), np.array(covs).reshape(-1, 3, 3))
    n_steps = max(len(ts) - 1, 1)
    summary = {"frames": len(ts), "skipped_frames": len(recording.skipped), "frontend": oc.frontend,
               "steps_by_status": status, "failed_steps": sum(v for k, v in status.items() if k not in ("ok", "still")),
               "bridged_frames": bridged, "stale_frames": stale, "frame_index": index,
               "mean_inliers": float(np.mean(inliers)) if inliers else 0.0,
               "vo_ms_per_frame": 1000.0 * vo_wall / n_steps, "vo_cpu_ms_per_frame": 1000.0 * vo_cpu / n_steps,
               "path_length_m": traj.path_length(), "wheel_fusion": wheel is not None}
    return traj, summary


def drift(traj, groundtruth, lengths=(5.0, 10.0, 20.0), keep_fn=None) -> dict:
    """KITTI-style VO drift of a trajectory against ground truth, pooled over every segment of each
    length in ``lengths`` (m; all start poses): translation error in % of distance and heading error in
    deg/100 m (means), plus the end-point error. ``keep_fn(gt_poses) -> bool mask`` excludes frames."""
    from .metrics import associate, rpe

    a = associate(traj, groundtruth)
    keep = None if keep_fn is None else np.asarray(keep_fn(a.gt), bool)
    r = rpe(a.est, a.gt, lengths, all_pairs=True, keep=keep)
    pct = np.concatenate([v["translation_pct"] for v in r.values()]) if r else np.array([np.nan])
    rot = np.concatenate([v["rotation_deg_per_100m"] for v in r.values()]) if r else np.array([np.nan])
    end = compose(inverse(a.gt[-1]), a.est[-1])
    per = {f"{k:g}": {"translation_pct": float(np.nanmean(v["translation_pct"])),
                      "heading_deg_per_100m": float(np.nanmean(v["rotation_deg_per_100m"])),
                      "segments": len(v["pairs"])} for k, v in r.items()}
    return {"translation_pct": float(np.nanmean(pct)), "heading_deg_per_100m": float(np.nanmean(rot)),
            "segments": len(pct), "lengths_m": [float(k) for k in r], "per_length": per,
            "gt_path_m": float(np.sum(np.linalg.norm(np.diff(a.gt[:, :2], axis=0), axis=1))),
            "end_error_m": float(np.hypot(end[0], end[1])), "end_heading_error_deg": float(np.degrees(abs(end[2])))}
