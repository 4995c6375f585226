"""Camera geometry (SPEC.md conventions): mounting rotation, ground-plane homographies, projection.

The ground homography ``H_gi`` maps vehicle-frame ground points (x, y, 1) to undistorted pixels;
``ground_from_image`` is its inverse (the SPEC's ``ground_homography``), which wins when a camera file
gives one.
"""
from __future__ import annotations

import cv2
import numpy as np

from .formats.camera import CameraModel, Extrinsics

# Camera axes (as columns) in the vehicle frame at zero angles: x right = -y_v, y down = -z_v, z fwd = x_v.
R0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def vehicle_from_camera(ext: Extrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(R_vc, t_vc): camera optical frame -> vehicle frame (intrinsic yaw, pitch, roll, then R0)."""
    R = rot_z(ext.yaw) @ rot_y(ext.pitch) @ rot_x(ext.roll) @ R0
    return R, np.array([ext.x, ext.y, ext.z], float)


def image_from_ground(cam: CameraModel) -> np.ndarray:
    """3x3 homography: vehicle ground (x, y, 1) -> undistorted pixel (u, v, 1).

    Scaled so that the third coordinate of ``H @ (x, y, 1)`` is positive exactly for ground points in
    front of the camera (it is their depth, up to a positive factor).
    """
    if cam.ground_homography is not None:
        G = np.asarray(cam.ground_homography, float)
        probe = G @ np.array([cam.width / 2, cam.height - 1.0, 1.0])  # a pixel surely on the ground
        H = np.linalg.inv(G if probe[2] > 0 else -G)
    else:
        if cam.extrinsics is None:
            raise ValueError("camera has neither extrinsics nor a ground homography")
        R_vc, t_vc = vehicle_from_camera(cam.extrinsics)
        R_cv = R_vc.T
        H = cam.K @ np.column_stack([R_cv[:, 0], R_cv[:, 1], -R_cv @ t_vc])
    return H / np.abs(H).max()


def ground_from_image(cam: CameraModel) -> np.ndarray:
    """3x3 homography: undistorted pixel (u, v, 1) -> vehicle ground (x, y, 1) (the SPEC's
    ``ground_homography``), normalised so that its [2, 2] entry is 1."""
    H = np.linalg.inv(image_from_ground(cam))
    return H / H[2, 2]


def project_vehicle_points(cam: CameraModel, pts: np.ndarray, distort: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Project vehicle-frame 3-D points (N, 3) to pixels (N, 2); also returns depth along the optical axis.

    With ``distort`` the camera's lens distortion is applied (the pixel a real frame would show).
    """
    if cam.extrinsics is None:
        raise ValueError("projection of 3-D points needs extrinsics")
    R_vc, t_vc = vehicle_from_camera(cam.extrinsics)
    pc = (np.asarray(pts, float) - t_vc) @ R_vc  # rows: R_cv @ (p - t)
    z = pc[:, 2]
    if distort and cam.has_distortion:
        uv, _ = cv2.projectPoints(pc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.dist)
        return uv.reshape(-1, 2), z
    uvw = pc @ cam.K.T
    return uvw[:, :2] / uvw[:, 2:3], z


def horizon_row(cam: CameraModel) -> float:
    """Image row (undistorted) of the horizon at the image centre column (v of the vanishing line)."""
    H = image_from_ground(cam)
    # Points at infinity on the ground map to the line l = H^-T (0, 0, 1).
    line = np.linalg.inv(H).T @ np.array([0.0, 0.0, 1.0])
    u = cam.width / 2
    return float(-(line[0] * u + line[2]) / line[1])


def distort_pixels(cam: CameraModel, uv: np.ndarray) -> np.ndarray:
    """Undistorted pixels (..., 2) -> the pixels a real (distorted) frame shows them at (plumb-bob)."""
    uv = np.asarray(uv, float)
    if not cam.has_distortion:
        return uv.copy()
    d = np.zeros(5)
    d[: min(5, cam.dist.size)] = cam.dist[:5]
    k1, k2, p1, p2, k3 = d
    fx, fy, cx, cy = cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2]
    x = (uv[..., 0] - cx) / fx
    y = (uv[..., 1] - cy) / fy
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd * fx + cx, yd * fy + cy], axis=-1)


def undistort_image(cam: CameraModel, image: np.ndarray) -> np.ndarray:
    """The frame as an ideal pinhole camera with the same K would see it."""
    if not cam.has_distortion:
        return image
    return cv2.undistort(image, cam.K, cam.dist)
