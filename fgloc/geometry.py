"""Planar SE(2) helpers on plain arrays ``[..., 3] = (x, y, yaw)``, vectorised over leading axes.

Conventions follow SPEC.md: yaw counter-clockwise from +x, wrapped to (-pi, pi].
"""
from __future__ import annotations

import numpy as np


def wrap_angle(a):
    """Wrap angles to (-pi, pi]; a scalar in gives a float out."""
    w = np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)
    return float(w) if w.ndim == 0 else w


def compose(a, b):
    """a ∘ b: the pose b (expressed in frame a) in a's parent frame."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return np.stack([x, y, wrap_angle(a[..., 2] + b[..., 2])], axis=-1)


def inverse(a):
    a = np.asarray(a, float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = -c * a[..., 0] - s * a[..., 1]
    y = s * a[..., 0] - c * a[..., 1]
    return np.stack([x, y, wrap_angle(-a[..., 2])], axis=-1)


def between(a, b):
    """The relative pose a⁻¹ ∘ b (b seen from a)."""
    return compose(inverse(a), b)


def transform_points(pose, pts):
    """Points ``pts[..., 2]`` given in the frame ``pose`` -> parent frame."""
    pose = np.asarray(pose, float)
    pts = np.asarray(pts, float)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    px, py = pts[..., 0], pts[..., 1]
    return np.stack([pose[..., 0] + c * px - s * py, pose[..., 1] + s * px + c * py], axis=-1)


def to_matrix(pose):
    """Pose(s) -> homogeneous 3x3 matrices."""
    pose = np.asarray(pose, float)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    m = np.zeros(pose.shape[:-1] + (3, 3))
    m[..., 0, 0], m[..., 0, 1], m[..., 0, 2] = c, -s, pose[..., 0]
    m[..., 1, 0], m[..., 1, 1], m[..., 1, 2] = s, c, pose[..., 1]
    m[..., 2, 2] = 1.0
    return m


def from_matrix(m):
    m = np.asarray(m, float)
    return np.stack([m[..., 0, 2], m[..., 1, 2], np.arctan2(m[..., 1, 0], m[..., 0, 0])], axis=-1)


def yaw_to_quat(yaw):
    """Pure yaw rotation -> quaternion (qx, qy, qz, qw), qw >= 0."""
    yaw = np.asarray(yaw, float)
    q = np.stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)], axis=-1)
    return np.where(q[..., 3:4] < 0, -q, q)


def quat_to_yaw(q):
    """Quaternion (qx, qy, qz, qw) -> yaw of its rotation (the heading of the rotated x axis)."""
    q = np.asarray(q, float)
    qx, qy, qz, qw = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))


def rotate_cov(cov, yaw):
    """Rotate the xy block of 3x3 covariances by yaw (frame change), keeping the yaw terms."""
    cov = np.asarray(cov, float)
    yaw = np.asarray(yaw, float)
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.zeros(yaw.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, -s, s, c, 1.0
    return R @ cov @ np.swapaxes(R, -1, -2)


def compose_with_cov(pose, cov, delta, delta_cov) -> tuple[np.ndarray, np.ndarray]:
    """``pose ∘ delta`` and its covariance, first order: J_p P J_pᵀ + J_d Q J_dᵀ (pose and delta independent).

    ``cov`` is the covariance of ``pose`` in its parent frame, ``delta_cov`` that of ``delta`` in the
    frame ``pose``; the result is in the parent frame. Works for map poses and for relative offsets.
    """
    pose, delta = np.asarray(pose, float), np.asarray(delta, float)
    c, s = np.cos(pose[2]), np.sin(pose[2])
    j_pose = np.array([[1.0, 0.0, -s * delta[0] - c * delta[1]],
                       [0.0, 1.0, c * delta[0] - s * delta[1]],
                       [0.0, 0.0, 1.0]])
    j_delta = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out = j_pose @ np.asarray(cov, float) @ j_pose.T + j_delta @ np.asarray(delta_cov, float) @ j_delta.T
    return compose(pose, delta), 0.5 * (out + out.T)
