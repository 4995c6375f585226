"""Multi-camera BEV stitching on a synthetic textured ground; the RDW calibration reader."""
from __future__ import annotations

import numpy as np
import pytest

from fgloc.bev import BevGrid, BevStitcher, StitchSource, rdw_stitcher, read_rdw_calibration
from fgloc.camera import ground_from_image
from fgloc.formats import FormatError
from fgloc.formats.camera import CameraModel, Extrinsics

K = np.array([[350.0, 0, 320], [0, 350.0, 240], [0, 0, 1]])
GRID = BevGrid(0.5, 6.5, 4.0, 0.04)  # 150 x 200 px


def ground(xy: np.ndarray) -> np.ndarray:
    """Smooth ground brightness (0-255) at vehicle metres (..., 2)."""
    return 128 + 90 * np.sin(1.7 * xy[..., 0]) * np.cos(1.3 * xy[..., 1])


def render(cam: CameraModel) -> np.ndarray:
    """What ``cam`` sees of the ground (undistorted pinhole); sky = 0."""
    v, u = np.mgrid[0:cam.height, 0:cam.width].astype(float)
    p = np.stack([u, v, np.ones_like(u)], -1) @ ground_from_image(cam).T
    sky = v < 240 + 350 * np.tan(-cam.extrinsics.pitch) + 5  # above the horizon (+5 px margin)
    img = ground(p[..., :2] / p[..., 2:3])
    img[sky] = 0
    return np.clip(img, 0, 255).astype(np.uint8)


def cams():
    left = CameraModel(640, 480, K, extrinsics=Extrinsics(0.3, 0.2, 1.2, 0.0, 0.5, 0.6))
    right = CameraModel(640, 480, K, extrinsics=Extrinsics(0.3, -0.2, 1.2, 0.0, 0.5, -0.6))
    return left, right


@pytest.mark.parametrize("blend", ["priority", "feather"])
def test_two_cameras_stitch_onto_the_ground(blend):
    left, right = cams()
    st = BevStitcher([StitchSource.from_camera("left", left, GRID, priority=0),
                      StitchSource.from_camera("right", right, GRID, priority=1)], GRID.shape, blend=blend)
    bev = st.warp([render(left), render(right)])
    truth = ground(GRID.vehicle_points())
    both = st.seen.all(axis=0)
    assert st.valid.mean() > 0.5 and both.sum() > 500  # the views overlap in the middle
    err = np.abs(bev.astype(float) - truth)[st.valid]
    assert np.median(err) < 1.5 and np.percentile(err, 99) < 12  # grey levels (interpolation only)
    assert (bev[~st.valid] == 0).all()
    if blend == "priority":
        assert (st.owner[both] == 1).all()  # the right camera wins where both see
        assert set(np.unique(st.owner)) == {-1, 0, 1}


def test_the_image_mask_removes_pixels():
    left, right = cams()
    body = np.ones((480, 640), bool)
    body[400:] = False  # e.g. the vehicle's bonnet in the bottom rows
    full = BevStitcher([StitchSource.from_camera("left", left, GRID)], GRID.shape)
    masked = BevStitcher([StitchSource.from_camera("left", left, GRID, image_mask=body)], GRID.shape)
    lost = full.valid & ~masked.valid
    assert lost.sum() > 100 and not (masked.valid & ~full.valid).any()
    img = render(left)
    img[400:] = 255
    assert (masked.warp([img])[masked.valid] < 255).all()


def test_bad_inputs_are_refused():
    left, right = cams()
    st = BevStitcher([StitchSource.from_camera("left", left, GRID)], GRID.shape)
    with pytest.raises(ValueError, match="expected 1 frames"):
        st.warp([render(left), render(right)])
    with pytest.raises(ValueError, match="frame is 320x240, expected 640x480"):
        st.warp([np.zeros((240, 320), np.uint8)])
    with pytest.raises(ValueError, match="blend must be"):
        BevStitcher([StitchSource.from_camera("left", left, GRID)], GRID.shape, blend="mean")
    with pytest.raises(ValueError, match="image_mask shape"):
        BevStitcher([StitchSource.from_camera("l", left, GRID, image_mask=np.ones((10, 10), bool))], GRID.shape)


def _npz(path, **drop):
    arrays = dict(matrices=np.stack([np.eye(3)] * 3), offsets=np.array([[0, 0], [100, 0], [200, 0]]),
                  shapes=np.array([[100, 50]] * 3), topdown_matrix=np.eye(3), pixels_per_meter=np.float64(20.0),
                  input_shape=np.array([100, 50]), output_shape=np.array([300, 50]),
                  stitched_shape=np.array([300, 50]), ref_idx=np.int64(1))
    for k in drop:
        arrays.pop(k)
    np.savez(path, **arrays)
    return path


def test_rdw_calibration_chain_on_a_toy_rig(tmp_path):
    calib = read_rdw_calibration(_npz(tmp_path / "rig.npz"))
    # three 100x50 frames side by side: the top-down raster is their concatenation
    frames = [np.full((50, 100), v, np.uint8) for v in (50, 100, 150)]
    out = rdw_stitcher(calib).warp(frames)
    assert out.shape == (50, 300)
    assert (out[:, 5:95] == 50).all() and (out[:, 105:195] == 100).all() and (out[:, 205:295] == 150).all()
    # reference ground point: bottom centre of the centre frame, at pixel (150, 50) of the top-down
    np.testing.assert_allclose(calib.reference_pixel(), [150, 50])
    # frames at twice the size go through the same chain
    big = [np.full((100, 200), v, np.uint8) for v in (50, 100, 150)]
    assert (rdw_stitcher(calib, image_size=(200, 100)).warp(big)[:, 105:195] == 100).all()
    # metric BEV: 1 m ahead and 1 m left of the reference lands 20 px up and 20 px left in the raster
    T = calib.topdown_from_vehicle()
    p = T @ np.array([1.0, 1.0, 1.0])
    np.testing.assert_allclose(p[:2] / p[2], [130, 30])


def test_rdw_reader_names_the_missing_array(tmp_path):
    with pytest.raises(FormatError, match=r"missing array\(s\) \['topdown_matrix'\]"):
        read_rdw_calibration(_npz(tmp_path / "bad.npz", topdown_matrix=None))
    with pytest.raises(FormatError, match="does not exist"):
        read_rdw_calibration(tmp_path / "nope.npz")
