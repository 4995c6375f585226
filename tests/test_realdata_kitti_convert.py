"""tools/convert_kitti.py on the KITTI 01 clip: a SPEC recording with ground truth on the road plane."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, data_path, load_script

from fgloc.formats.recording import read_recording

pytestmark = pytest.mark.realdata


def _tool():
    return load_script(REPO / "tools" / "convert_kitti.py")


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    src = data_path("kitti-odometry-01-clip")
    out = tmp_path_factory.mktemp("kitti") / "kitti01"
    _tool().convert(src, out)
    return src, out


def test_recording_opens_with_frames_camera_and_timestamps(converted):
    _, out = converted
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



def test_vo_drift_over_the_clip_stays_under_three_percent(converted):
    """Issue 11: KITTI-style drift of VO dead reckoning with configs/kitti.yaml, scored as eval/realdata.py
    does (10, 20, 40 m segments), under 3 %; the road-pitch tracking (odometry.road_pitch) is what brings
    it there (measured 1.32 % with it, 3.12 % without; walk 0.01 / 0.02 / 0.05 / 0.1 / 0.3 / 1 deg:
    1.80 / 1.34 / 1.71 / 2.26 / 2.74 / 2.82 %)."""
    from fgloc.config import load_config
    from fgloc.odometry import dead_reckon, drift

    _, out = converted
    rec = read_recording(out)
    scores = {}
    for on in (False, True):
        cfg = load_config(REPO / "configs" / "kitti.yaml", [] if on else ["odometry.road_pitch=false"])
        assert cfg.odometry.road_pitch is on
        traj, summary = dead_reckon(rec, cfg, progress=False)
        assert summary["failed_steps"] == 0
        scores[on] = drift(traj, rec.groundtruth, lengths=(10.0, 20.0, 40.0))["translation_pct"]
    assert scores[True] < 2.0  # the target (3 %) with a margin
    assert scores[False] - scores[True] > 1.0  # the tracking, not luck elsewhere, gains it


@pytest.mark.parametrize("pitch_deg", [0.0, 0.5, -0.5])
def test_road_pitch_fit_finds_the_shared_pitch_through_the_kitti_camera(converted, pitch_deg):
    """Point pairs of a 1.2 m step (the clip's) on ground that both frames see pitched ``pitch_deg`` more
    than the converted camera says, in the nominal BEV with 3 cm of noise: over ten draws the fit finds
    the pitch within 0.1 deg and the step within 1 % (measured within 0.02 deg and 0.4-0.7 %, the
    flat-road fit's 0.4 % at zero pitch; that fit is off by +8.8 / -6.5 % at +-0.5 deg). The residual is
    in the nominal BEV: on the corrected ground, as keyframe_pitch measures it, the same pairs read
    +1.1 deg at zero pitch."""
    from fgloc.geometry import inverse, transform_points
    from fgloc.odometry import _apply_homography, ground_to_nominal, road_pitch_fit, tilt_basis
    from fgloc.vo.rigid import fit_rigid, vehicle_motion

    _, out = converted
    cam = read_recording(out).camera
    to_nominal, basis = ground_to_nominal(cam), tilt_basis(cam)
    M = to_nominal(np.radians(pitch_deg), 0.0)
    rng = np.random.default_rng(1)
    delta, found, steps = np.array([1.2, 0.0, -0.03]), [], []
    for _ in range(10):
        p_true = np.column_stack([rng.uniform(7.0, 24.0, 150), rng.uniform(-8.0, 8.0, 150)])
        p = _apply_homography(M, p_true) + 0.03 * rng.standard_normal((150, 2))
        q = _apply_homography(M, transform_points(inverse(delta), p_true)) + 0.03 * rng.standard_normal((150, 2))
        fit = fit_rigid(p, q, 0.15, 64, rng, sigma_floor=0.018, tilt=basis, tilt_prior=np.radians(0.5))
        i = fit.inliers
        refit, (d, std) = road_pitch_fit(p[i], q[i], fit, to_nominal, 0.0, np.radians(2.0) ** 2, np.radians(0.5), 0.018)
        assert 0 < std < np.radians(0.5)
        found.append(np.degrees(d))
        steps.append(vehicle_motion(refit)[0][0])
    assert abs(np.mean(found) - pitch_deg) < 0.1, np.mean(found)
    assert abs(np.mean(steps) / 1.2 - 1.0) < 0.01, np.mean(steps)
