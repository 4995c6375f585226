"""Chessboard intrinsics: synthetic boards with a known camera; the Udacity dash camera; the CLI."""
from __future__ import annotations

import glob

import cv2
import numpy as np
import pytest
from conftest import data_path
from typer.testing import CliRunner

from fgloc.intrinsics import calibrate_intrinsics, parse_pattern
from fgloc.lanes import fit_line

K_TRUE = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])


def _board_views(tmp_path, n=8, pattern=(9, 6)):
    """Render a chessboard (square = 1 unit) seen by K_TRUE from ``n`` poses; PNG paths."""
    sq = 40  # texture px per square
    cols, rows = pattern[0] + 1, pattern[1] + 1
    tex = np.full(((rows + 2) * sq, (cols + 2) * sq), 255, np.uint8)
    for r in range(rows):
        for c in range(cols):
            if (r + c) % 2 == 0:
                tex[(r + 1) * sq:(r + 2) * sq, (c + 1) * sq:(c + 2) * sq] = 0
    # texture px -> board units: (u / sq - 2) so that inner corner (0, 0) is board point (0, 0)
    B = np.array([[1 / sq, 0, -2.0], [0, 1 / sq, -2.0], [0, 0, 1]])
    rng = np.random.default_rng(0)
    paths = []
    for i in range(n):
        rvec = rng.uniform(-0.4, 0.4, 3)
        R, _ = cv2.Rodrigues(rvec)
        t = np.array([-4.0 + rng.uniform(-1, 1), -2.5 + rng.uniform(-1, 1), 14 + rng.uniform(-2, 2)])
        H = K_TRUE @ np.column_stack([R[:, 0], R[:, 1], t]) @ B  # texture px -> image px
        img = cv2.warpPerspective(tex, H, (640, 480), flags=cv2.INTER_AREA, borderValue=255)
        p = tmp_path / f"board{i}.png"
        cv2.imwrite(str(p), cv2.GaussianBlur(img, (3, 3), 0))
        paths.append(p)
    return paths


def test_synthetic_boards_recover_the_camera(tmp_path):
    paths = _board_views(tmp_path)
    cam, rms, used, rejected = calibrate_intrinsics(paths, (9, 6), progress=False)
    assert len(used) == 8 and rejected == []
    assert rms < 0.3  # px
    np.testing.assert_allclose(cam.K[[0, 1, 0, 1], [0, 1, 2, 2]], [500, 500, 320, 240], atol=5.0)
    assert np.all(np.abs(cam.dist[:2]) < 0.05)
    assert cam.extrinsics is None and (cam.width, cam.height) == (640, 480)


def test_wrong_pattern_and_too_few_boards_are_explained(tmp_path):
    paths = _board_views(tmp_path, n=3)
    with pytest.raises(ValueError, match="found in only 0 of 3 images"):
        calibrate_intrinsics(paths, (7, 7), progress=False)
    with pytest.raises(ValueError, match="COLUMNSxROWS"):
        parse_pattern("9by6")
    assert parse_pattern("9x6") == (9, 6)


def test_cli_writes_a_spec_camera_file(tmp_path):
    from fgloc.cli import app
    from fgloc.formats.camera import read_camera

    paths = _board_views(tmp_path, n=5)
    out = tmp_path / "camera.yaml"
    res = CliRunner().invoke(app, ["calibrate", "intrinsics", *map(str, paths), "--out", str(out),
                                   "--height", "1.2", "--pitch", "20"])
    assert res.exit_code == 0, res.output
    assert "RMS reprojection error" in res.output
    cam = read_camera(out)
    assert abs(cam.K[0, 0] - 500) < 5 and cam.extrinsics.z == 1.2
    assert abs(cam.extrinsics.pitch - np.radians(20)) < 1e-9
    res = CliRunner().invoke(app, ["calibrate", "intrinsics", *map(str, paths), "--out", str(out)])
    assert res.exit_code == 1 and "--overwrite" in res.output


@pytest.fixture(scope="module")
def udacity():
    root = data_path("udacity-advanced-lane-lines")
    return root, calibrate_intrinsics(sorted(glob.glob(str(root / "camera_cal" / "*.jpg"))), progress=False)


@pytest.mark.realdata
def test_udacity_chessboards(udacity):
    _, (cam, rms, used, rejected) = udacity
    assert rms < 1.5  # measured 0.853 px over 15 boards (3 show too few corners, 2 are 1281x721)
    assert abs(cam.K[0, 0] - 1157) < 15  # measured 1158.8
    assert len(used) == 15


# Lane trapezoid on the undistorted straight_lines1.jpg (left line, right line; top y 455, bottom y 720),
# picked by eye on the undistorted image, mapped to a 400x600 BEV rectangle.
TRAPEZOID = np.float32([[585, 455], [698, 455], [1110, 720], [200, 720]])
BEV_RECT = np.float32([[100, 0], [300, 0], [300, 600], [100, 600]])


def _line_fit(bev: np.ndarray) -> list[tuple[float, float, float]]:
    """Per side: (slope px/px, offset, RMS px of per-row paint centres about a fitted straight line)."""
    hsv = cv2.cvtColor(bev, cv2.COLOR_BGR2HSV)
    paint = ((hsv[..., 2] > 190) & (hsv[..., 1] < 70)) | (
        (hsv[..., 0] >= 15) & (hsv[..., 0] <= 35) & (hsv[..., 1] > 90) & (hsv[..., 2] > 120))
    paint[560:] = False  # the bonnet
    return [fit_line(paint.astype(np.uint8), cols) for cols in [(0, 200), (200, 400)]]


@pytest.mark.realdata
@pytest.mark.parametrize("name", ["straight_lines1", "straight_lines2"])
def test_undistorted_straight_lines_are_straight_in_the_bev(udacity, name):
    root, (cam, *_) = udacity
    img = cv2.imread(str(root / "test_images" / f"{name}.jpg"))
    bev = cv2.warpPerspective(cv2.undistort(img, cam.K, cam.dist), cv2.getPerspectiveTransform(TRAPEZOID, BEV_RECT),
                              (400, 600))
    (a_left, _, r_left), (a_right, _, r_right) = _line_fit(bev)
    assert r_left < 1.0 and r_right < 1.5  # px (1 BEV px ~ 1.8 cm across)
    assert abs(a_left) < 0.02 and abs(a_right) < 0.02  # vertical, i.e. parallel, within 1.1 deg
