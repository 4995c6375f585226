"""Camera intrinsics from chessboard photos (OpenCV plumb-bob model).

``calibrate_intrinsics`` finds the inner corners of a chessboard in every photo
(``cv2.findChessboardCorners`` + ``cv2.cornerSubPix``) and solves ``cv2.calibrateCamera``. The result
is a :class:`~fgloc.formats.camera.CameraModel` with intrinsics and distortion; the mounting is not
observable from a chessboard, so the caller adds extrinsics (``CameraModel.with_extrinsics``) before
writing a SPEC ``camera.yaml``.
"""
from __future__ import annotations

import logging
from collections.abc import Iterable
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np
from tqdm import tqdm

from .formats.camera import CameraModel, Extrinsics

log = logging.getLogger(__name__)

# Mounting written when none is given: a camera 1 m above the ground under the reference point,
# looking 0.3 rad (17 deg) down. Only a placeholder so that the file satisfies SPEC; calibrate the
# mounting (``fgloc calibrate bev``) or pass --height/--pitch.
DEFAULT_EXTRINSICS = Extrinsics(x=0.0, y=0.0, z=1.0, roll=0.0, pitch=0.3, yaw=0.0)


class IntrinsicsResult(NamedTuple):
    """``camera, rms, used, rejected = calibrate_intrinsics(...)``."""

    camera: CameraModel          # intrinsics + distortion, extrinsics None
    rms: float                   # RMS reprojection error over all corners, px
    used: list[Path]             # photos in which the board was found
    rejected: list[Path]         # photos in which it was not


def _read_gray(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise FileNotFoundError(f"{path}: cannot be read as an image")
    return img


def find_corners(gray: np.ndarray, pattern: tuple[int, int]) -> np.ndarray | None:
    """Sub-pixel inner corners (N, 1, 2) float32 of a ``pattern`` = (columns, rows) board, or None."""
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(gray, pattern, flags=flags)
    if not found:
        return None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
    return cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1), crit)


def calibrate_intrinsics(images: Iterable[str | Path], pattern: tuple[int, int] = (9, 6),
                         square: float = 1.0, progress: bool = True) -> IntrinsicsResult:
    """Calibrate K and plumb-bob distortion (k1, k2, p1, p2, k3) from chessboard photos.

    ``pattern`` counts inner corners (columns, rows); ``square`` is the square size in metres (it
    only scales the board poses, not K). Photos where the board is not found are skipped and listed
    in ``rejected``, and so are photos whose size differs from the first one's.
    Raises ValueError with fewer than 3 boards.
    """
    paths = [Path(p) for p in images]
    if not paths:
        raise ValueError("no calibration images given")
    board = np.zeros((pattern[0] * pattern[1], 3), np.float32)
    board[:, :2] = np.mgrid[0:pattern[0], 0:pattern[1]].T.reshape(-1, 2) * square
    obj, img, used, rejected = [], [], [], []
    size = None
    for p in tqdm(paths, desc="chessboard corners", disable=not progress, leave=False):
        gray = _read_gray(p)
        if size is None:
            size = gray.shape[::-1]
        if gray.shape[::-1] != size:
            log.warning("%s: size %dx%d differs from the first image's %dx%d, skipped", p, *gray.shape[::-1], *size)
            rejected.append(p)
            continue
        corners = find_corners(gray, pattern)
        if corners is None:
            log.info("%s: no %dx%d board found, skipped", p, *pattern)
            rejected.append(p)
            continue
        obj.append(board)
        img.append(corners)
        used.append(p)
    if len(used) < 3:
        raise ValueError(f"a {pattern[0]}x{pattern[1]} board was found in only {len(used)} of {len(paths)} "
                         "images; need at least 3 (check --pattern: inner corners, columns x rows)")
    rms, K, dist, _, _ = cv2.calibrateCamera(obj, img, size, None, None)
    cam = CameraModel(width=int(size[0]), height=int(size[1]), K=np.asarray(K, float),
                      dist=np.asarray(dist, float).ravel()[:5])
    return IntrinsicsResult(cam, float(rms), used, rejected)


def parse_pattern(text: str) -> tuple[int, int]:
    """'9x6' -> (9, 6); ValueError naming the option otherwise."""
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--pattern must be COLUMNSxROWS of inner corners, e.g. 9x6, got {text!r}") from None
    if cols < 2 or rows < 2:
        raise ValueError(f"--pattern needs at least 2x2 inner corners, got {text!r}")
    return cols, rows
