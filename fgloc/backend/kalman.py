"""The paper's Kalman fusion back end: an EKF on (x, y, v, yaw, yaw rate) with a constant-turn-rate
motion model, odometry as measurements of (v, yaw rate) and particle-filter means as measurements of
(x, y, yaw). The baseline every factor-graph result is compared with.

Same interface as the graph back ends: ``add_prior(t, pose, cov)``, ``add_odometry(t, delta, cov)``,
``add_measurement(t, pose, cov)``, ``estimate() -> (pose (3,), cov (3, 3))`` at the latest time. Poses and
covariances are in the map frame; ``delta`` is the vehicle-frame step since the previous odometry time.
"""
from __future__ import annotations

import numpy as np

from ..config import KalmanConfig
from ..geometry import wrap_angle

_POSE = [0, 1, 3]  # indices of x, y, yaw in the state (x, y, v, yaw, yaw rate)


class KalmanBackend:
    def __init__(self, cfg: KalmanConfig | None = None):
        self.cfg = cfg or KalmanConfig()
        self.x: np.ndarray | None = None   # (5,) x m, y m, v m/s, yaw rad, yaw rate rad/s
        self.P: np.ndarray | None = None   # (5, 5)
        self.t: float | None = None
        self._t_odom: float | None = None  # start time of the next odometry interval
        self._gated = 0                    # PF measurements rejected in a row by the innovation gate
        self.n_gated = 0

    def add_prior(self, t: float, pose, cov) -> None:
        """(Re)start at ``pose`` (3,) with covariance ``cov`` (3, 3); speed and yaw rate unknown."""
        c = self.cfg
        self.x = np.array([pose[0], pose[1], 0.0, wrap_angle(pose[2]), 0.0], float)
        self.P = np.diag([1.0, 1.0, c.init_speed_sigma ** 2, 1.0, c.init_yaw_rate_sigma ** 2])
        self.P[np.ix_(_POSE, _POSE)] = np.asarray(cov, float).reshape(3, 3)
        self.t = self._t_odom = float(t)

    def _need_prior(self) -> None:
        if self.x is None:
            raise RuntimeError("KalmanBackend: call add_prior first")

    def _predict(self, t: float) -> None:
        """Propagate the state to time ``t`` (constant speed and yaw rate, mid-point heading)."""
        dt = float(t) - self.t
        if dt <= 0:
            return
        x, y, v, th, om = self.x
        a = th + 0.5 * om * dt
        ca, sa = np.cos(a), np.sin(a)
        self.x = np.array([x + v * dt * ca, y + v * dt * sa, v, wrap_angle(th + om * dt), om])
        F = np.eye(5)
        F[0, 2], F[0, 3], F[0, 4] = dt * ca, -v * dt * sa, -0.5 * v * dt * dt * sa
        F[1, 2], F[1, 3], F[1, 4] = dt * sa, v * dt * ca, 0.5 * v * dt * dt * ca
        F[3, 4] = dt
        c = self.cfg
        G = np.array([[0.5 * dt * dt * ca, 0.0], [0.5 * dt * dt * sa, 0.0], [dt, 0.0],
                      [0.0, 0.5 * dt * dt], [0.0, dt]])
        Q = G @ np.diag([c.accel_sigma ** 2, c.yaw_accel_sigma ** 2]) @ G.T
        Q[np.ix_(_POSE, _POSE)] += np.diag(np.square(c.pose_sigma)) * dt
        self.P = F @ self.P @ F.T + Q
        self.t = float(t)

    def _correct(self, H: np.ndarray, r: np.ndarray, R: np.ndarray) -> None:
        """Kalman update with residual ``r`` = z - H x (angles already wrapped)."""
        S = H @ self.P @ H.T + R
        K = np.linalg.solve(S, H @ self.P).T
        self.x = self.x + K @ r
        self.x[3] = wrap_angle(self.x[3])
        I_KH = np.eye(5) - K @ H
        self.P = I_KH @ self.P @ I_KH.T + K @ R @ K.T  # Joseph form: stays symmetric positive definite

    def add_odometry(self, t: float, delta, cov) -> None:
        """A vehicle-frame step over (last good odometry time, ``t``]: its forward distance and yaw change
        over the interval measure the speed and yaw rate, which then carry the state to ``t`` (applied
        at the interval's start, so position does not lag). ``cov`` None (a failed step) only propagates."""
        self._need_prior()
        t0 = self._t_odom
        dt = float(t) - t0
        if dt <= 0:
            return
        if cov is not None:  # a failed step leaves t0: the next good step spans from the last good frame
            self._t_odom = float(t)
            self._predict(t0)  # no-op when a measurement already moved the state past t0
            delta = np.asarray(delta, float).reshape(3)
            cov = np.asarray(cov, float).reshape(3, 3)
            H = np.zeros((2, 5))
            H[0, 2] = H[1, 4] = 1.0
            z = np.array([delta[0], delta[2]]) / dt
            R = cov[np.ix_([0, 2], [0, 2])] / dt ** 2
            self._correct(H, z - H @ self.x, R)
        self._predict(t)

    def add_measurement(self, t: float, pose, cov) -> None:
        """A map-frame pose measurement (the particle filter's mean) with covariance ``cov`` (3, 3)."""
        self._need_prior()
        self._predict(t)
        H = np.zeros((3, 5))
        H[0, 0] = H[1, 1] = H[2, 3] = 1.0
        pose = np.asarray(pose, float).reshape(3)
        r = pose - self.x[_POSE]
        r[2] = wrap_angle(r[2])
        R = np.asarray(cov, float).reshape(3, 3)
        gate = self.cfg.gate_chi2
        if gate is not None and self._gated < self.cfg.gate_reset_after:
            S = H @ self.P @ H.T + R
            if float(r @ np.linalg.solve(S, r)) > gate:  # a PF jump to a look-alike place: not fused
                self._gated += 1
                self.n_gated += 1
                return
        self._gated = 0
        self._correct(H, r, R)

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """(pose (3,), cov (3, 3)) at the latest time, map frame."""
        self._need_prior()
        return self.x[_POSE].copy(), self.P[np.ix_(_POSE, _POSE)].copy()

    @property
    def speed(self) -> float:
        self._need_prior()
        return float(self.x[2])
