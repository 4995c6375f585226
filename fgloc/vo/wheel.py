"""Wheel odometry and uncertainty helpers: integrate (v, omega) into an SE(2) motion with covariance,
fuse it with a VO step by inverse covariance, and first-order covariance propagation of a composition."""
from __future__ import annotations

import numpy as np

from ..geometry import compose_with_cov, wrap_angle


def _arc(ds: float, dth: float) -> tuple[np.ndarray, np.ndarray]:
    """Constant-curvature motion of arc length ``ds`` turning ``dth``, and d(x, y, yaw)/d(ds, dth)."""
    a = dth
    if abs(a) < 1e-4:  # series: sin(a)/a, (1-cos a)/a and their derivatives
        sx, sy, dsx, dsy = 1 - a * a / 6, a / 2 - a ** 3 / 24, -a / 3, 0.5 - a * a / 8
    else:
        sx, sy = np.sin(a) / a, (1 - np.cos(a)) / a
        dsx, dsy = (a * np.cos(a) - np.sin(a)) / a ** 2, (a * np.sin(a) - 1 + np.cos(a)) / a ** 2
    return np.array([ds * sx, ds * sy, dth]), np.array([[sx, ds * dsx], [sy, ds * dsy], [0.0, 1.0]])


def integrate_wheel(odometry: np.ndarray, t0: float, t1: float, sigma_v: float, sigma_omega: float
                    ) -> tuple[np.ndarray, np.ndarray] | None:
    """Vehicle motion from ``t0`` to ``t1`` (s) integrated from wheel odometry rows ``(t, v, omega)``
    (m/s, rad/s; linearly interpolated, exact arcs per interval) and its covariance from white speed and
    yaw-rate noise of std ``sigma_v``, ``sigma_omega`` per sample interval. None outside its time span."""
    odo = np.asarray(odometry, float)
    if len(odo) < 2 or t0 < odo[0, 0] or t1 > odo[-1, 0] or t1 <= t0:
        return None
    inner = odo[(odo[:, 0] > t0) & (odo[:, 0] < t1), 0]
    ts = np.concatenate([[t0], inner, [t1]])
    v, w = np.interp(ts, odo[:, 0], odo[:, 1]), np.interp(ts, odo[:, 0], odo[:, 2])
    pose, cov = np.zeros(3), np.zeros((3, 3))
    for k in range(len(ts) - 1):
        h = ts[k + 1] - ts[k]
        b, J = _arc(0.5 * (v[k] + v[k + 1]) * h, 0.5 * (w[k] + w[k + 1]) * h)
        pose, cov = compose_with_cov(pose, cov, b, J @ np.diag([(sigma_v * h) ** 2, (sigma_omega * h) ** 2]) @ J.T)
    return pose, cov + np.eye(3) * 1e-12  # exactly straight motion has no lateral noise: keep it invertible


def fuse_wheel_odometry(vo_delta, vo_cov, wheel_delta, wheel_cov) -> tuple[np.ndarray, np.ndarray]:
    """Inverse-covariance combination of a VO step and the wheel motion over the same interval.

    Either may be None (a failed VO step, no wheel data); the other is returned unchanged.
    """
    if vo_cov is None or vo_delta is None:
        return np.asarray(wheel_delta, float), np.asarray(wheel_cov, float)
    if wheel_cov is None or wheel_delta is None:
        return np.asarray(vo_delta, float), np.asarray(vo_cov, float)
    Ia, Ib = np.linalg.inv(vo_cov), np.linalg.inv(wheel_cov)
    cov = np.linalg.inv(Ia + Ib)
    diff = np.asarray(wheel_delta, float) - vo_delta
    diff[2] = wrap_angle(diff[2])
    delta = np.asarray(vo_delta, float) + cov @ Ib @ diff
    delta[2] = wrap_angle(delta[2])
    return delta, 0.5 * (cov + cov.T)
