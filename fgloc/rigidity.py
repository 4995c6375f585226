"""Camera intrinsics and mounting pitch/roll from the rigidity of ground motion (no chessboard, no map).

Between two frames of a vehicle driving on a flat road, the ground moves rigidly in the vehicle frame
(a 2-D rotation and translation). Seen through a wrong camera model (focal length, principal point, lens
distortion, pitch or roll off) the bird's-eye view of that motion is not rigid: it stretches, shears
and bends. So the camera model that makes every frame pair's ground motion rigid is the true one, up to
what a rigid motion cannot tell: the mounting yaw (it rotates the whole BEV; the vanishing point of
motion, :mod:`fgloc.autocalib`, fixes it) and the height (it scales the whole BEV; a known length such as
a lane width fixes it).

:func:`refine_from_rigidity` minimises, over ``fx`` (``fy`` kept in the input's ratio), ``cx``, ``cy``,
``k1``, ``k2``, pitch and roll, the image distance between each tracked ground feature of the second
frame and its first-frame position carried by the pair's best rigid motion (a variable projection: the
motions are solved in closed form, Kabsch, inside the residual; robust ``soft_l1`` loss, scipy's
``least_squares``). Outlier tracks (features off the ground, bad matches) are removed first, per pair, by
a RANSAC similarity fit in the input camera's ground plane.

Input tracks are in raw (distorted) pixels: :func:`raw_pairs` tracks a recording for it.
"""
from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from scipy.optimize import least_squares

from .autocalib import PairTracks, _undistort, track_pairs
from .camera import horizon_row, vehicle_from_camera
from .formats.camera import CameraModel

log = logging.getLogger(__name__)

PARAMS = ("fx", "cx", "cy", "k1", "k2", "pitch", "roll")  # what the fit moves, in this order
# cv2.undistortPoints' default stops after 5 iterations: 1 px off in a Duckiebot's corners, a bias here
_EXACT = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
_SCALE = np.array([10.0, 10.0, 10.0, 0.02, 0.01, 0.01, 0.01])  # typical step of each, for the solver


@dataclass
class RigidityResult:
    camera: CameraModel        # the input camera with the fitted intrinsics, distortion, pitch and roll
    before: dict[str, float]   # PARAMS of the input camera (angles in rad)
    after: dict[str, float]    # PARAMS fitted
    n_pairs: int               # frame pairs used
    n_points: int              # ground tracks used
    median_px_before: float    # median |residual| per coordinate, px, with the input camera
    median_px_after: float
    std: dict[str, float] = field(default_factory=dict)  # PARAMS standard errors (rad for angles): Gauss-Newton
                                                         # at the fit, noise from the inliers' residual spread

    def summary(self) -> str:
        def fmt(d):
            return (f"fx {d['fx']:.1f} cx {d['cx']:.1f} cy {d['cy']:.1f} k1 {d['k1']:+.4f} k2 {d['k2']:+.4f} "
                    f"pitch {np.degrees(d['pitch']):.2f} roll {np.degrees(d['roll']):+.2f} deg")
        se = self.std
        err = (f"\n  std    fx {se['fx']:.1f} cx {se['cx']:.1f} cy {se['cy']:.1f} k1 {se['k1']:.4f} k2 {se['k2']:.4f} "
               f"pitch {np.degrees(se['pitch']):.2f} roll {np.degrees(se['roll']):.2f} deg") if se else ""
        return (f"rigidity fit on {self.n_pairs} frame pairs, {self.n_points} ground tracks: median residual "
                f"{self.median_px_before:.2f} -> {self.median_px_after:.2f} px\n  before {fmt(self.before)}\n"
                f"  after  {fmt(self.after)}{err}")


def raw_pairs(frames: Iterable, camera: CameraModel, **kwargs) -> list[PairTracks]:
    """:func:`fgloc.autocalib.track_pairs` with the tracks left in raw (distorted) pixels."""
    return track_pairs(frames, replace(camera, dist=np.zeros(0)), **kwargs)


def undistort_pairs(camera: CameraModel, pairs: list[PairTracks]) -> list[PairTracks]:
    """Raw-pixel tracks -> undistorted pixels of ``camera`` (the input of :mod:`fgloc.autocalib`)."""
    return [PairTracks(p.k0, p.k1, _undistort(camera, p.u0, _EXACT), _undistort(camera, p.u1, _EXACT)) for p in pairs]


class _Model:
    """One camera hypothesis (a PARAMS vector) and its ground-plane maps."""

    def __init__(self, base: CameraModel, theta: np.ndarray):
        fx, cx, cy, k1, k2, pitch, roll = theta
        ratio = base.K[1, 1] / base.K[0, 0]
        self.K = np.array([[fx, 0.0, cx], [0.0, fx * ratio, cy], [0.0, 0.0, 1.0]])
        d = np.zeros(5)
        d[:min(5, base.dist.size)] = base.dist[:5]
        d[0], d[1] = k1, k2
        self.dist = d
        self.R, self.t = vehicle_from_camera(replace(base.extrinsics, pitch=float(pitch), roll=float(roll)))

    def ground(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Raw pixels (N, 2) -> vehicle ground points (N, 2), and which lie in front of the camera."""
        n = cv2.undistortPoints(uv.reshape(-1, 1, 2).astype(np.float64), self.K, self.dist,
                                criteria=_EXACT).reshape(-1, 2)
        ray = np.column_stack([n, np.ones(len(n))]) @ self.R.T
        s = -self.t[2] / np.where(np.abs(ray[:, 2]) > 1e-12, ray[:, 2], -1e-12)
        return self.t[:2] + s[:, None] * ray[:, :2], s > 0

    def project(self, g: np.ndarray) -> np.ndarray:
        """Vehicle ground points (N, 2) -> raw pixels (N, 2)."""
        pc = (np.column_stack([g, np.zeros(len(g))]) - self.t) @ self.R
        uv, _ = cv2.projectPoints(pc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.K, self.dist)
        return uv.reshape(-1, 2)


def _kabsch(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation R and translation t with b ~ R a + t (least squares, 2-D)."""
    ma, mb = a.mean(0), b.mean(0)
    U, _, Vt = np.linalg.svd((a - ma).T @ (b - mb))
    D = np.diag([1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, mb - R @ ma


def _theta(camera: CameraModel) -> np.ndarray:
    K, e = camera.K, camera.extrinsics
    d = np.zeros(2)
    d[:min(2, camera.dist.size)] = camera.dist[:2]
    return np.array([K[0, 0], K[0, 2], K[1, 2], d[0], d[1], e.pitch, e.roll], float)


def _select(pairs: list[PairTracks], camera: CameraModel, below_horizon_px: float, max_range_z: float,
            ransac_z: float, min_points: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per pair, the raw tracks on the ground near enough and consistent with one rigid-ish motion."""
    model = _Model(camera, _theta(camera))
    z = camera.extrinsics.z
    row = horizon_row(camera) + below_horizon_px
    out = []
    for p in pairs:
        m = (p.u0[:, 1] > row) & (p.u1[:, 1] > row)
        if m.sum() < min_points:
            continue
        idx = np.flatnonzero(m)
        g0, ok0 = model.ground(p.u0[idx])
        g1, ok1 = model.ground(p.u1[idx])
        ok = ok0 & ok1 & (g0[:, 0] < max_range_z * z) & (g1[:, 0] < max_range_z * z)
        if ok.sum() < min_points:
            continue
        # a similarity, not a rigid motion: the input camera's scale error must not reject good tracks
        A, inl = cv2.estimateAffinePartial2D(g0[ok] / z, g1[ok] / z, method=cv2.RANSAC,
                                             ransacReprojThreshold=ransac_z, maxIters=2000, confidence=0.999)
        if A is None or inl.sum() < min_points:
            continue
        keep = idx[np.flatnonzero(ok)[inl[:, 0].astype(bool)]]
        out.append((p.u0[keep], p.u1[keep]))
    return out


def refine_from_rigidity(pairs: list[PairTracks], camera: CameraModel, *, below_horizon_px: float = 60.0,
                         max_range_z: float = 8.0, ransac_z: float = 0.05, min_points: int = 12,
                         loss_px: float = 1.0, max_nfev: int = 100, max_fx_rel_std: float = 0.02,
                         max_angle_std_deg: float = 1.0, strict: bool = True) -> RigidityResult:
    """Fit PARAMS of ``camera`` to raw-pixel ``pairs`` (see the module docstring).

    Tracks are used where both ends lie ``below_horizon_px`` under the horizon and on ground nearer than
    ``max_range_z`` camera heights; ``ransac_z`` (camera heights) is the outlier threshold of the per-pair
    RANSAC, ``loss_px`` the scale of the robust loss. Raises ValueError when fewer than 10 pairs are usable
    (standing still, no texture, or no mounting to build a ground plane from), and, with ``strict``, when the
    motion did not determine the camera: fx's standard error over ``max_fx_rel_std`` of fx, or pitch's or
    roll's over ``max_angle_std_deg`` (straight driving: fx, cy and pitch trade off; turns fix them).
    """
    if camera.extrinsics is None:
        raise ValueError("the rigidity fit needs the camera's mounting (height, pitch) as a starting point")
    if camera.ground_homography is not None:
        log.warning("dropping the camera's ground_homography: the fitted model replaces it")
        camera = replace(camera, ground_homography=None)
    sel = _select(pairs, camera, below_horizon_px, max_range_z, ransac_z, min_points)
    if len(sel) < 10:
        raise ValueError(f"only {len(sel)} frame pairs with enough ground tracks (need 10): drive further, "
                         "on textured ground")

    def residuals(theta: np.ndarray) -> np.ndarray:
        model = _Model(camera, theta)
        out = []
        for u0, u1 in sel:
            g0, _ = model.ground(u0)
            g1, _ = model.ground(u1)
            R, t = _kabsch(g0, g1)
            out.append((model.project(g0 @ R.T + t) - u1).ravel())
        return np.concatenate(out)

    th0 = _theta(camera)
    r0 = residuals(th0)
    fit = least_squares(residuals, th0, x_scale=_SCALE, loss="soft_l1", f_scale=loss_px, diff_step=1e-4,
                        max_nfev=max_nfev)
    th = fit.x
    std = dict(zip(PARAMS, map(float, _std(fit, loss_px))))
    if strict and (std["fx"] > max_fx_rel_std * th[0]
                   or np.degrees(max(std["pitch"], std["roll"])) > max_angle_std_deg):
        raise ValueError(f"the motion does not determine the camera (fx {th[0]:.1f} +- {std['fx']:.1f} px, pitch "
                         f"+- {np.degrees(std['pitch']):.2f} deg, roll +- {np.degrees(std['roll']):.2f} deg over "
                         f"{len(sel)} frame pairs): drive through turns, on textured ground")
    ratio = camera.K[1, 1] / camera.K[0, 0]
    K = np.array([[th[0], 0.0, th[1]], [0.0, th[0] * ratio, th[2]], [0.0, 0.0, 1.0]])
    dist = np.concatenate([_Model(camera, th).dist, camera.dist[5:]])  # a rational model's terms kept as given
    out = replace(camera, K=K, dist=dist).with_extrinsics(pitch=float(th[5]), roll=float(th[6]))
    return RigidityResult(out, dict(zip(PARAMS, map(float, th0))), dict(zip(PARAMS, map(float, th))), len(sel),
                          sum(len(a) for a, _ in sel), float(np.median(np.abs(r0))),
                          float(np.median(np.abs(fit.fun))), std)


def _std(fit, loss_px: float) -> np.ndarray:
    """Standard errors of the fitted parameters: ``s^2 (J^T J)^-1`` over the residuals within 3 ``loss_px``
    (the robust loss gives the rest little weight), ``s`` their robust spread. Tracks are taken as
    independent, which they are not quite (one pair's tracks share its motion): read these as a lower bound."""
    r, J = fit.fun, fit.jac
    inl = np.abs(r) < 3 * loss_px
    s = 1.4826 * np.median(np.abs(r[inl]))
    try:
        return np.sqrt(np.diag(np.linalg.inv(J[inl].T @ J[inl]))) * s
    except np.linalg.LinAlgError:
        return np.full(J.shape[1], np.inf)
