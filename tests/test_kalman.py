"""The paper's Kalman fusion back end on a synthetic chain of poses."""
from __future__ import annotations

import numpy as np
import pytest

from fgloc.backend.kalman import KalmanBackend
from fgloc.config import KalmanConfig
from fgloc.geometry import between, compose, wrap_angle


def _chain(n=300, dt=1 / 30, seed=0):
    """A drive at 3 m/s with a slowly varying yaw rate: times (n,), true poses (n, 3), an rng."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    omega = 0.4 * np.sin(2 * np.pi * t / 6.0)
    poses = [np.array([1.0, 2.0, 0.3])]
    for k in range(1, n):  # exact circular arcs of 3 m/s * dt
        a, d = omega[k] * dt, 3.0 * dt
        step = [d * np.sinc(a / np.pi), d * (1 - np.cos(a)) / a if a else 0.0, a]
        poses.append(compose(poses[-1], step))
    return t, np.array(poses), rng


def _run(t, truth, rng, meas_sigma, odo_sigma, with_odometry=True):
    kf = KalmanBackend(KalmanConfig())
    kf.add_prior(t[0], truth[0], np.diag(np.square(meas_sigma)))
    meas_cov = np.diag(np.square(meas_sigma))
    odo_cov = np.diag(np.square(odo_sigma))
    est, raw = [], []
    for k in range(1, len(t)):
        if with_odometry:
            d = between(truth[k - 1], truth[k]) + rng.standard_normal(3) * odo_sigma
            kf.add_odometry(t[k], d, odo_cov)
        z = truth[k] + rng.standard_normal(3) * meas_sigma
        kf.add_measurement(t[k], z, meas_cov)
        est.append(kf.estimate()[0])
        raw.append(z)
    return np.array(est), np.array(raw)


def test_fusion_reduces_error_vs_raw_measurements():
    t, truth, rng = _chain()
    meas_sigma = np.array([0.15, 0.15, 0.05])
    odo_sigma = np.array([0.005, 0.002, 0.002])
    est, raw = _run(t, truth, rng, meas_sigma, odo_sigma)
    skip = 30  # let speed and yaw rate converge from the unknown prior
    err_est = np.linalg.norm(est[skip:, :2] - truth[1 + skip:, :2], axis=1)
    err_raw = np.linalg.norm(raw[skip:, :2] - truth[1 + skip:, :2], axis=1)
    yaw_est = np.abs(wrap_angle(est[skip:, 2] - truth[1 + skip:, 2]))
    yaw_raw = np.abs(wrap_angle(raw[skip:, 2] - truth[1 + skip:, 2]))
    # position RMS at most 40 % of the raw measurements', heading mean error at most 50 %
    assert np.sqrt(np.mean(err_est ** 2)) < 0.4 * np.sqrt(np.mean(err_raw ** 2))
    assert yaw_est.mean() < 0.5 * yaw_raw.mean()


def test_speed_and_yaw_rate_are_estimated_from_odometry():
    t, truth, _ = _chain(n=120)
    kf = KalmanBackend()
    kf.add_prior(t[0], truth[0], np.diag([0.01, 0.01, 0.001]))
    for k in range(1, len(t)):
        kf.add_odometry(t[k], between(truth[k - 1], truth[k]), np.diag([1e-6, 1e-6, 1e-6]))
    pose, cov = kf.estimate()
    assert kf.speed == pytest.approx(3.0, abs=0.01)  # m/s
    # dead reckoning alone over 4 s (12 m) of exact odometry stays within 5 cm, and the
    # covariance grows from the prior
    assert np.linalg.norm(pose[:2] - truth[-1, :2]) < 0.05
    assert cov[0, 0] + cov[1, 1] > 0.02


def test_failed_odometry_only_propagates_and_measurement_before_prior_is_refused():
    kf = KalmanBackend()
    with pytest.raises(RuntimeError, match="add_prior"):
        kf.add_measurement(0.0, [0, 0, 0], np.eye(3))
    kf.add_prior(0.0, [0.0, 0.0, 0.0], np.diag([0.01, 0.01, 0.01]))
    kf.add_odometry(0.1, np.zeros(3), None)
    pose, cov = kf.estimate()
    assert np.allclose(pose, 0.0, atol=1e-12)
    assert cov[0, 0] > 0.01  # grew (speed unknown)
