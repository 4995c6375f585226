"""Fusion back ends behind one interface: ``add_prior(t, pose, cov)``, ``add_odometry(t, delta, cov)``,
``add_measurement(t, pose, cov)``, ``estimate() -> (pose (3,), cov (3, 3))`` at the latest time.

- :class:`~fgloc.backend.kalman.KalmanBackend`: the paper's EKF (x, y, v, yaw, yaw rate), the baseline.
- ``fgloc.backend.isam`` / ``fgloc.backend.batch``: GTSAM factor graphs (iSAM2 online, batch offline).
"""
from .kalman import KalmanBackend

__all__ = ["KalmanBackend"]
