"""tools/convert_kitti.py on the KITTI 01 clip: a SPEC recording with ground truth on the road plane."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, data_path

from fgloc.formats.recording import read_recording

pytestmark = pytest.mark.realdata


def _tool():
    spec = importlib.util.spec_from_file_location("convert_kitti", REPO / "tools" / "convert_kitti.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    src = data_path("kitti-odometry-01-clip")
    out = tmp_path_factory.mktemp("kitti") / "kitti01"
    _tool().convert(src, out)
    return src, out


def test_recording_opens_with_frames_camera_and_timestamps(converted):
    src, out = converted
    rec = read_recording(out)
    assert len(rec) == 51
    np.testing.assert_allclose(np.diff(rec.timestamps), 0.1, atol=1e-9)
    assert (out / "frames" / "000000.png").is_symlink()  # never a copy
    assert rec.source.read(50).shape[:2] == (376, 1241)
    cam = rec.camera
    assert cam.K[0, 0] == pytest.approx(718.856) and cam.K[1, 2] == pytest.approx(185.2157)
    assert cam.extrinsics.z == 1.65
    assert 0.0 < np.degrees(cam.extrinsics.pitch) < 3.0  # measured 0.81 deg down
    assert abs(np.degrees(cam.extrinsics.yaw)) < 3.0  # measured 1.44 deg


def test_groundtruth_is_the_camera_path_on_the_ground(converted):
    src, out = converted
    gt = read_recording(out).groundtruth
    kitti = np.loadtxt(src / "poses.txt")[:51, [3, 7, 11]]
    np.testing.assert_allclose(gt.poses[0], 0.0, atol=1e-6)
    steps_gt = np.linalg.norm(np.diff(gt.poses[:, :2], axis=0), axis=1)
    steps_3d = np.linalg.norm(np.diff(kitti, axis=0), axis=1)
    assert steps_gt.sum() == pytest.approx(steps_3d.sum(), rel=2e-3)  # road nearly flat: length kept
    # the car drives forward along its heading: chord direction vs mean heading of its ends
    chord = np.arctan2(np.diff(gt.poses[:, 1]), np.diff(gt.poses[:, 0]))
    mid = np.angle(np.exp(1j * gt.poses[:-1, 2]) + np.exp(1j * gt.poses[1:, 2]))
    err = np.abs(np.angle(np.exp(1j * (chord - mid))))
    assert np.median(err) < 0.01 and err.max() < 0.05  # rad
    assert gt.poses[-1, 2] < -1.5  # the ramp turns right by about 1.7 rad over the clip


def test_refuses_to_write_into_the_repository():
    src = data_path("kitti-odometry-01-clip")
    with pytest.raises(ValueError, match="inside the repository"):
        _tool().convert(src, Path(REPO) / "kitti-out")


def test_bev_with_the_converted_camera_shows_parallel_lines(converted):
    """Frame 50 (straight road): the two solid edge lines in the metric BEV, through the camera.yaml the
    tool derived (pitch from the motion), are straight and nearly parallel; 0.5 deg more pitch doubles
    the angle (measured -1.75 deg with the derived 0.81 deg, -3.67 deg with 1.31 deg)."""
    from fgloc.bev import BevGrid, BevWarper
    from fgloc.config import LaneConfig
    from fgloc.lanes import LaneDetector, fit_line

    _, out = converted
    rec = read_recording(out)
    grid = BevGrid(6.0, 36.0, 8.0, 0.05)  # 600 x 320 px; the camera sees the road from about 6 m
    warper = BevWarper(rec.camera, grid)
    mask = LaneDetector(LaneConfig(preset="gray")).mask(warper.warp(rec.source.read(50)), warper.valid)
    # the left and right solid edge lines (a dashed line runs between them)
    (a_l, b_l, r_l), (a_r, b_r, r_r) = [fit_line(mask, cols, min_rows=250) for cols in [(30, 100), (150, 210)]]
    assert r_l < 1.0 and r_r < 2.5  # px of 5 cm; measured 0.28 and 1.57
    assert abs(np.degrees(np.arctan(a_l) - np.arctan(a_r))) < 2.5
    width = ((a_r - a_l) * 300 + b_r - b_l) * grid.resolution  # at 21 m ahead
    assert 5.5 < width < 7.0  # two lanes; measured 6.1 m
