"""Dead reckoning with first-order covariance propagation: the ``odometry`` back end and the SE(2)
helpers the factor-graph back ends share (composition with covariance, pose-factor gating).

Poses are map-frame ``(x, y, yaw)``; covariances of poses are map-frame 3x3 (x, y, yaw). An odometry
``delta`` is the motion from the previous vehicle frame to the current one, expressed in the previous
vehicle frame (x forward, y left, yaw), with its 3x3 covariance in that frame.
"""
from __future__ import annotations

import numpy as np

from ..config import BackendConfig
from ..geometry import compose_with_cov, wrap_angle


def floor_cov(cov, floor_sigmas) -> np.ndarray:
    """Raise the diagonal of ``cov`` to at least ``floor_sigmas**2`` (adds a PSD diagonal: stays PSD)."""
    cov = 0.5 * (np.asarray(cov, float) + np.asarray(cov, float).T)
    return cov + np.diag(np.maximum(np.square(floor_sigmas) - np.diag(cov), 0.0))


def wheel_delta(v: float, omega: float, dt: float, sigma_v: float, sigma_omega: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """Unicycle motion over ``dt`` s at forward speed ``v`` m/s and yaw rate ``omega`` rad/s, as a vehicle-
    frame delta (exact arc: chord of length v dt sinc(θ/2) at angle θ/2, θ = omega dt) with its first-order
    covariance from the speed and yaw-rate sigmas (m/s, rad/s)."""
    theta = omega * dt
    chord = v * dt * np.sinc(theta / (2 * np.pi))  # np.sinc(x) = sin(pi x) / (pi x)
    c, s = np.cos(theta / 2), np.sin(theta / 2)
    j = np.array([[dt * np.sinc(theta / (2 * np.pi)) * c, -chord * s * dt / 2],
                  [dt * np.sinc(theta / (2 * np.pi)) * s, chord * c * dt / 2],
                  [0.0, dt]])
    return np.array([chord * c, chord * s, theta]), j @ np.diag([sigma_v ** 2, sigma_omega ** 2]) @ j.T


def pose_residual(measured, predicted) -> np.ndarray:
    """``measured - predicted`` in map coordinates, yaw wrapped to (-pi, pi]."""
    r = np.asarray(measured, float) - np.asarray(predicted, float)
    r[2] = wrap_angle(r[2])
    return r


def mahalanobis2(measured, meas_cov, predicted, pred_cov) -> float:
    """Squared Mahalanobis distance of a pose measurement from a prediction (both map frame)."""
    r = pose_residual(measured, predicted)
    return float(r @ np.linalg.solve(np.asarray(meas_cov) + np.asarray(pred_cov), r))


def kalman_fuse(pred, pred_cov, measured, meas_cov) -> tuple[np.ndarray, np.ndarray]:
    """Information-weighted fusion of a pose prediction with a direct pose measurement (map frame)."""
    pred_cov = np.asarray(pred_cov, float)
    gain = pred_cov @ np.linalg.inv(pred_cov + np.asarray(meas_cov, float))
    pose = np.asarray(pred, float) + gain @ pose_residual(measured, pred)
    pose[2] = wrap_angle(pose[2])
    cov = (np.eye(3) - gain) @ pred_cov
    return pose, 0.5 * (cov + cov.T)


class OdometryOnly:
    """Dead reckoning from the start prior: the ``odometry`` back end (same interface as the graph).

    Pose measurements are counted and ignored, so this is the drift baseline the other back ends are
    compared against. Step covariances get the same sigma floors as in the graph; a failed step
    (``cov=None``) repeats the last good step (constant velocity) with the fallback sigmas.
    """

    def __init__(self, cfg: BackendConfig | None = None):
        cfg = cfg or BackendConfig()
        self.odometry_floor = np.array([cfg.odometry_floor_xy, cfg.odometry_floor_xy, cfg.odometry_floor_yaw])
        self.fallback_cov = np.diag(np.square(
            [cfg.odometry_fallback_xy, cfg.odometry_fallback_xy, cfg.odometry_fallback_yaw]))
        self.t: float | None = None
        self.pose: np.ndarray | None = None
        self.cov: np.ndarray | None = None
        self._last_delta = np.zeros(3)
        self.n_measurements_ignored = 0

    def add_prior(self, t: float, pose, cov) -> None:
        """Start (or restart) at ``pose`` with map-frame covariance ``cov``."""
        self.t, self.pose, self.cov = float(t), np.asarray(pose, float).copy(), np.asarray(cov, float).copy()

    def add_odometry(self, t: float, delta, cov) -> None:
        """Move by ``delta`` (previous vehicle frame); ``cov=None`` marks a failed step (see class doc)."""
        if self.pose is None:
            raise RuntimeError("add_prior must come before add_odometry")
        if cov is None:
            delta, cov = self._last_delta, self.fallback_cov
        else:
            self._last_delta = np.asarray(delta, float).copy()
            cov = floor_cov(cov, self.odometry_floor)
        self.pose, self.cov = compose_with_cov(self.pose, self.cov, delta, cov)
        self.t = float(t)

    def add_measurement(self, t: float, pose, cov, multimodal: bool = False, robust: bool = True,
                        prior: tuple | None = None) -> bool:
        """Ignored (dead reckoning); returns False, meaning 'no factor added'."""
        self.n_measurements_ignored += 1
        return False

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """Current pose and its map-frame covariance."""
        if self.pose is None:
            raise RuntimeError("no estimate before add_prior")
        return self.pose.copy(), self.cov.copy()
