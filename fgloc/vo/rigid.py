"""Robust planar rigid fit ``q = R p + t`` (rotation + translation, no scale) between two point sets.

RANSAC on vectorised 2-point hypotheses scored by MSAC, then least squares (Kabsch without scale) on the
inliers, and the Gauss-Newton covariance ``sigma^2 (J^T J)^-1`` of (tx, ty, theta). Hand-written because
OpenCV's ``estimateAffinePartial2D`` fits a similarity (with scale) and gives no covariance.

Optionally the current frame's camera tilt is fitted too (``tilt``): body pitch / roll vibration bends
the whole BEV (a far point moves by ~0.25 m per 0.3 deg of pitch at 7.5 m), which a rigid fit cannot
absorb. The model is then ``R p + t = q + D(q) tau`` with ``D`` the first-order motion of a BEV point per
unit of each tilt angle (from the camera model) and a zero-mean prior on ``tau``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class RigidFit:
    """``q ≈ R(theta) p + t`` for the inliers; units are those of the points (metres in fgloc)."""

    theta: float
    t: np.ndarray          # (2,)
    inliers: np.ndarray    # (N,) bool over the input pairs
    rms: float             # RMS inlier residual (per point, 2-D)
    cov: np.ndarray        # (3, 3) covariance of (tx, ty, theta)
    spread: float          # RMS distance of inliers from their centroid
    tilt: np.ndarray | None = None  # (K,) fitted tilt of the current frame (rad), where asked for


def _rot(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def kabsch_2d(p: np.ndarray, q: np.ndarray) -> tuple[float, np.ndarray]:
    """Least-squares rotation angle and translation with ``q ≈ R p + t`` (no scale)."""
    pc, qc = p.mean(0), q.mean(0)
    a, b = p - pc, q - qc
    theta = float(np.arctan2(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])))
    return theta, qc - _rot(theta) @ pc


def fit_rigid(p: np.ndarray, q: np.ndarray, threshold: float, iterations: int = 128,
              rng: np.random.Generator | None = None, sigma_floor: float = 0.0, tilt=None,
              tilt_prior: float = 0.02, tilt_ransac_factor: float = 3.0) -> RigidFit | None:
    """Robust fit of ``q = R p + t`` to pairs ``p[i] <-> q[i]`` (N, 2); None where fewer than 3 pairs.

    ``threshold`` is the inlier distance; ``sigma_floor`` bounds the residual std from below in the
    covariance (a perfect synthetic fit must not claim zero uncertainty). ``tilt``: a callable
    ``q -> D (N, 2, K)``; then K tilt angles (prior std ``tilt_prior`` rad) are fitted with the motion,
    the rigid RANSAC using ``tilt_ransac_factor`` times the threshold.
    """
    p = np.asarray(p, float).reshape(-1, 2)
    q = np.asarray(q, float).reshape(-1, 2)
    n = len(p)
    if n < 3:
        return None
    rng = np.random.default_rng(0) if rng is None else rng
    thr_r = threshold * (tilt_ransac_factor if tilt is not None else 1.0)
    i = rng.integers(n, size=iterations)
    j = (i + rng.integers(1, n, size=iterations)) % n  # j != i
    dp, dq = p[j] - p[i], q[j] - q[i]
    lp, lq = np.linalg.norm(dp, axis=1), np.linalg.norm(dq, axis=1)
    good = (lp > 5 * threshold) & (np.abs(lp - lq) < 2 * thr_r)  # a rigid motion keeps distances
    if not np.any(good):
        return None
    theta = np.arctan2(dq[good, 1], dq[good, 0]) - np.arctan2(dp[good, 1], dp[good, 0])
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]           # (H, 1)
    mid_p, mid_q = 0.5 * (p[i[good]] + p[j[good]]), 0.5 * (q[i[good]] + q[j[good]])
    tx = mid_q[:, :1] - (c * mid_p[:, :1] - s * mid_p[:, 1:])
    ty = mid_q[:, 1:] - (s * mid_p[:, :1] + c * mid_p[:, 1:])
    px, py, qx, qy = p[:, 0], p[:, 1], q[:, 0], q[:, 1]
    err2 = (c * px - s * py + tx - qx) ** 2 + (s * px + c * py + ty - qy) ** 2  # (H, N)
    best = int(np.argmin(np.minimum(err2, thr_r ** 2).sum(axis=1)))  # MSAC score
    inl = err2[best] < thr_r ** 2
    th, tt = float(theta[best]), np.array([tx[best, 0], ty[best, 0]])
    if tilt is None:
        for _ in range(2):  # least squares on the inliers, then re-select them
            if inl.sum() < 3:
                return None
            th, tt = kabsch_2d(p[inl], q[inl])
            e2 = np.sum((p @ _rot(th).T + tt - q) ** 2, axis=1)
            inl = e2 < threshold ** 2
        D, tau = np.zeros((n, 2, 0)), np.zeros(0)
    else:
        D = np.asarray(tilt(q), float)
        tau = np.zeros(D.shape[2])
        for thr in (thr_r, 0.5 * (thr_r + threshold), threshold, threshold):  # Gauss-Newton, tightening
            if inl.sum() < 3 + len(tau):
                return None
            th, tt, tau = _gauss_newton_tilt(p[inl], q[inl], D[inl], th, tt, tau, threshold, tilt_prior)
            e2 = np.sum((p @ _rot(th).T + tt - q - np.einsum("nak,k->na", D, tau)) ** 2, axis=1)
            inl = e2 < thr ** 2
    m = int(inl.sum())
    if m < 3 + len(tau):
        return None
    pi, res2 = p[inl], e2[inl]
    k = len(tau)
    sigma2 = max(float(res2.sum()) / max(2 * m - 3 - k, 1), sigma_floor ** 2)
    J = _jacobian(pi, D[inl], th)
    JtJ = J.T @ J
    if k:
        JtJ[3:, 3:] += np.eye(k) * sigma2 / tilt_prior ** 2
    spread = float(np.sqrt(np.mean(np.sum((pi - pi.mean(0)) ** 2, axis=1))))
    try:
        cov = sigma2 * np.linalg.inv(JtJ)[:3, :3]
    except np.linalg.LinAlgError:
        return None
    return RigidFit(th, np.asarray(tt, float), inl, float(np.sqrt(res2.mean())), cov, spread,
                    tau if k else None)


def _jacobian(p: np.ndarray, D: np.ndarray, theta: float) -> np.ndarray:
    """d residual / d (tx, ty, theta, tau...) for residual ``R p + t - q - D tau``, rows x0, y0, x1, ..."""
    m, k = len(p), D.shape[2]
    rp = p @ _rot(theta).T
    J = np.zeros((2 * m, 3 + k))
    J[0::2, 0] = 1.0
    J[1::2, 1] = 1.0
    J[0::2, 2] = -rp[:, 1]
    J[1::2, 2] = rp[:, 0]
    J[0::2, 3:] = -D[:, 0, :]
    J[1::2, 3:] = -D[:, 1, :]
    return J


def _gauss_newton_tilt(p, q, D, theta, t, tau, threshold, tilt_prior, iterations: int = 2):
    """Least squares of (theta, t, tau) with a zero-mean prior on tau (weighted at the inlier scale)."""
    k = len(tau)
    for _ in range(iterations):
        r = (p @ _rot(theta).T + t - q - np.einsum("nak,k->na", D, tau)).reshape(-1)
        J = _jacobian(p, D, theta)
        A = J.T @ J
        g = J.T @ r
        w = (threshold / tilt_prior) ** 2  # prior information relative to a unit-threshold residual
        A[3:, 3:] += w * np.eye(k)
        g[3:] += w * tau
        step = np.linalg.solve(A, -g)
        t = t + step[:2]
        theta = theta + step[2]
        tau = tau + step[3:]
    return float(theta), t, tau


def vehicle_motion(fit: RigidFit) -> tuple[np.ndarray, np.ndarray]:
    """The vehicle's own motion ``delta = inverse((R, t))`` and its covariance.

    Ground points seen at ``p`` in the previous vehicle frame appear at ``q = R p + t`` in the current
    one, so the current frame's pose in the previous frame is the inverse of (R, t): exactly, with no
    small-angle or lateral-shift/radius approximation.
    """
    R = _rot(fit.theta)
    dxy = -R.T @ fit.t
    delta = np.array([dxy[0], dxy[1], -fit.theta])
    dR = np.array([[-np.sin(fit.theta), -np.cos(fit.theta)], [np.cos(fit.theta), -np.sin(fit.theta)]])
    Jinv = np.zeros((3, 3))  # d delta / d (tx, ty, theta)
    Jinv[:2, :2] = -R.T
    Jinv[:2, 2] = -dR.T @ fit.t
    Jinv[2, 2] = -1.0
    return delta, Jinv @ fit.cov @ Jinv.T
