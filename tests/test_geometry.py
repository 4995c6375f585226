"""SE(2) helpers and the SPEC camera model."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import REPO, load_script

from fgloc import geometry as g
from fgloc.bev import BevGrid, BevWarper
from fgloc.camera import (
    distort_pixels,
    ground_from_image,
    horizon_row,
    image_from_ground,
    project_vehicle_points,
    vehicle_from_camera,
)
from fgloc.formats.camera import CameraModel, Extrinsics

K = np.array([[350.0, 0, 320], [0, 350, 240], [0, 0, 1]])


def test_wrap_angle_range():
    a = np.array([np.pi, -np.pi, 3 * np.pi, -3 * np.pi / 2, 0.1])
    np.testing.assert_allclose(g.wrap_angle(a), [np.pi, np.pi, np.pi, np.pi / 2, 0.1])
    assert g.wrap_angle(-np.pi) == np.pi


def test_compose_inverse_between():
    rng = np.random.default_rng(0)
    a = np.c_[rng.normal(size=(50, 2)), rng.uniform(-3, 3, 50)]
    b = np.c_[rng.normal(size=(50, 2)), rng.uniform(-3, 3, 50)]
    np.testing.assert_allclose(g.compose(a, g.between(a, b)), b, atol=1e-12)
    np.testing.assert_allclose(g.to_matrix(g.compose(a, b)), g.to_matrix(a) @ g.to_matrix(b), atol=1e-12)
    np.testing.assert_allclose(g.compose(a, g.inverse(a)), 0, atol=1e-12)
    np.testing.assert_allclose(g.from_matrix(g.to_matrix(a)), a, atol=1e-12)
    # a point 1 m ahead of a vehicle facing +y is at (x, y + 1)
    np.testing.assert_allclose(g.transform_points([2.0, 3.0, np.pi / 2], [1.0, 0.0]), [2.0, 4.0], atol=1e-12)


def test_quaternion_round_trip():
    yaw = np.linspace(-3.1, 3.1, 41)
    q = g.yaw_to_quat(yaw)
    assert np.all(q[:, 3] >= 0)
    np.testing.assert_allclose(g.quat_to_yaw(q), yaw, atol=1e-12)


def test_mounting_axes_follow_spec():
    R, t = vehicle_from_camera(Extrinsics(0, 0, 1, 0, 0, 0))
    np.testing.assert_allclose(R[:, 2], [1, 0, 0])   # optical axis along vehicle +x
    np.testing.assert_allclose(R[:, 0], [0, -1, 0])  # image right = vehicle -y
    np.testing.assert_allclose(R[:, 1], [0, 0, -1])  # image down = vehicle -z
    R, _ = vehicle_from_camera(Extrinsics(0, 0, 1, 0, 0.3, 0))
    assert R[2, 2] < 0  # positive pitch tilts the view down toward the road
    R, _ = vehicle_from_camera(Extrinsics(0, 0, 1, 0, 0, 0.2))
    assert R[1, 2] > 0  # positive yaw turns the view to the left (counter-clockwise)


def _camera(**ext):
    e = dict(x=0.5, y=0.1, z=1.2, roll=0.02, pitch=0.4, yaw=-0.05)
    e.update(ext)
    return CameraModel(640, 480, K, np.array([-0.08, 0.02, 0.001, 0.0005, 0.0]), Extrinsics(**e))


def test_ground_homography_matches_point_projection():
    cam = _camera()
    pts = np.array([[3.0, 0.5, 0.0], [6.0, -1.0, 0.0], [2.0, 1.2, 0.0]])
    uv, depth = project_vehicle_points(cam, pts, distort=False)
    assert np.all(depth > 0)
    p = np.c_[pts[:, :2], np.ones(3)] @ image_from_ground(cam).T
    assert np.all(p[:, 2] > 0)  # in front of the camera: positive third coordinate
    np.testing.assert_allclose(p[:, :2] / p[:, 2:], uv, atol=1e-9)
    back = np.c_[uv, np.ones(3)] @ ground_from_image(cam).T
    np.testing.assert_allclose(back[:, :2] / back[:, 2:], pts[:, :2], atol=1e-9)
    # distortion through our plumb-bob equals OpenCV's projectPoints
    uvd, _ = project_vehicle_points(cam, pts, distort=True)
    np.testing.assert_allclose(distort_pixels(cam, uv), uvd, atol=1e-6)


def test_given_homography_wins_and_keeps_orientation():
    cam = _camera()
    G = ground_from_image(cam) * -3.0  # any scale, even negative, is the same homography
    cam_h = CameraModel(640, 480, K, cam.dist, None, G)
    p = image_from_ground(cam_h) @ [3.0, 0.5, 1.0]
    ref = image_from_ground(cam) @ [3.0, 0.5, 1.0]
    assert p[2] > 0
    np.testing.assert_allclose(p[:2] / p[2], ref[:2] / ref[2], atol=1e-9)


def test_horizon_row():
    cam = _camera(roll=0.0, yaw=0.0)
    assert horizon_row(cam) == pytest.approx(240 - 350 * np.tan(0.4), abs=1e-6)


def test_agrees_with_independent_checker():
    """The shared conformance checker has its own camera model: ours must give the same pixels."""
    path = REPO.parent / "shared" / "tools" / "check_recording.py"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    mod = load_script(path)
    cam = _camera()
    c = {"K": K.ravel().tolist(), "extrinsics": vars(cam.extrinsics)}
    Hc = mod.cam_model(c)
    for pt in ([3.0, 0.5], [7.0, -2.0]):
        a = Hc @ [*pt, 1.0]
        b = image_from_ground(cam) @ [*pt, 1.0]
        np.testing.assert_allclose(a[:2] / a[2], b[:2] / b[2], atol=1e-9)


def test_bev_grid_geometry():
    grid = BevGrid(1.5, 7.5, 3.0, 0.02)
    assert grid.shape == (300, 300)
    np.testing.assert_allclose(grid.pixel_to_vehicle([0, 0]), [7.5 - 0.01, 3.0 - 0.01])
    np.testing.assert_allclose(grid.pixel_to_vehicle([299, 299]), [1.5 + 0.01, -3.0 + 0.01])
    xy = np.array([[4.0, -1.0], [2.0, 2.5]])
    np.testing.assert_allclose(grid.pixel_to_vehicle(grid.vehicle_to_pixel(xy)), xy, atol=1e-12)
    A = grid.vehicle_from_pixel()
    np.testing.assert_allclose((A @ [10.0, 20.0, 1.0])[:2], grid.pixel_to_vehicle([10.0, 20.0]))


def test_bev_warper_puts_a_ground_point_where_the_grid_says():
    cam = _camera()
    grid = BevGrid(1.5, 7.5, 3.0, 0.02)
    warper = BevWarper(cam, grid)
    img = np.zeros((480, 640), np.uint8)
    # paint the image pixel (with distortion) where ground point (4.0, 0.6) is seen
    uv, _ = project_vehicle_points(cam, np.array([[4.0, 0.6, 0.0]]))
    u, v = np.round(uv[0]).astype(int)
    img[v - 1:v + 2, u - 1:u + 2] = 255
    bev = warper.warp(img)
    rows, cols = np.nonzero(bev > 100)
    centre = grid.pixel_to_vehicle([cols.mean(), rows.mean()])
    np.testing.assert_allclose(centre, [4.0, 0.6], atol=0.04)
    assert warper.valid[grid.vehicle_to_pixel([4.0, 0.6])[1].astype(int), 150]
