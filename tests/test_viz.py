"""RerunLogger: a few synthetic frames into an .rrd, read back with rerun's own RRD reader."""
from __future__ import annotations

import math

import numpy as np
import pytest
import rerun as rr

from fgloc.formats.maps import LaneMap
from fgloc.viz import RerunLogger, ellipse_outline


def read_rrd(path):
    """{entity path: [chunks]} of the file's recording store."""
    out: dict[str, list] = {}
    for c in rr.chunk.RrdReader(path).store().stream():
        out.setdefault(c.entity_path, []).append(c)
    return out


def rows(chunks) -> int:
    return sum(c.num_rows for c in chunks if not c.is_static)


def scalar_values(chunks) -> np.ndarray:
    vals = []
    for c in chunks:
        if c.is_static:
            continue
        col = c.to_record_batch().column("Scalars:scalars").to_pylist()
        vals += [v[0] for v in col]
    return np.array(vals)


@pytest.fixture(scope="module")
def rrd(tmp_path_factory):
    path = tmp_path_factory.mktemp("viz") / "run.rrd"
    lane_map = LaneMap(np.zeros((200, 300), np.uint8), 0.05, (-5.0, -5.0))
    rng = np.random.default_rng(0)
    with RerunLogger(path, lane_map=lane_map, image_every=4, recording_name="synthetic") as log:
        for i in range(12):
            est = np.array([0.1 * i, 0.0, 0.0])
            gt = compose_left(est, 0.05)  # GT 0.05 m to the left of the estimate: lateral error -0.05
            log.log_data(i, i / 30.0, image=np.full((48, 64, 3), i, np.uint8), bev=np.zeros((30, 30), np.uint8),
                          mask=np.zeros((30, 30), np.uint8), particles=rng.normal(est, 0.1, (50, 3)),
                          weights=rng.uniform(0, 1, 50), est=est, cov=np.diag([0.2, 0.1, 0.02]) ** 2, gt=gt,
                          scalars={"n_eff": 25.0})
    return path


def compose_left(pose, d):
    return pose + [-d * math.sin(pose[2]), d * math.cos(pose[2]), 0.0]


def test_rrd_written_and_entities_present(rrd):
    assert rrd.stat().st_size > 5_000
    ents = read_rrd(rrd)
    for e in ["/camera", "/bev/image", "/bev/mask", "/map/raster", "/map/particles", "/map/estimate",
              "/map/estimate/pose", "/map/estimate/ellipse", "/map/groundtruth", "/errors/lateral",
              "/sigma/lateral", "/scalars/n_eff"]:
        assert e in ents, f"{e} missing from {sorted(ents)}"


def test_image_logging_is_throttled(rrd):
    ents = read_rrd(rrd)
    assert rows(ents["/camera"]) == 3          # frames 0, 4, 8 of 12
    assert rows(ents["/bev/image"]) == 3
    assert rows(ents["/map/particles"]) == 12  # every frame
    assert rows(ents["/map/estimate/pose"]) == 12


def test_scalars_read_back(rrd):
    ents = read_rrd(rrd)
    np.testing.assert_allclose(scalar_values(ents["/errors/lateral"]), -0.05, atol=1e-9)
    np.testing.assert_allclose(scalar_values(ents["/sigma/lateral"]), 0.1, atol=1e-9)
    np.testing.assert_allclose(scalar_values(ents["/sigma/heading"]), math.degrees(0.02), atol=1e-9)


def test_ellipse_outline_radii():
    cov = np.array([[4.0, 0.0], [0.0, 1.0]])
    rot = np.array([[math.cos(0.5), -math.sin(0.5)], [math.sin(0.5), math.cos(0.5)]])
    pts = ellipse_outline([1.0, 2.0], rot @ cov @ rot.T, n_sigma=2.0, n=360)
    r = np.linalg.norm(pts - [1.0, 2.0], axis=1)
    assert r.max() == pytest.approx(4.0, abs=1e-3) and r.min() == pytest.approx(2.0, abs=1e-3)
    far = pts[np.argmax(r)] - [1.0, 2.0]
    assert abs(math.sin(math.atan2(far[1], far[0]) - 0.5)) < 1e-2  # major axis along 0.5 rad


def test_logger_needs_a_sink():
    with pytest.raises(ValueError, match="needs an .rrd path or spawn=True"):
        RerunLogger()


def test_large_map_is_shrunk_and_view_coordinates_follow(tmp_path):
    lane_map = LaneMap(np.zeros((300, 300), np.uint8), 0.1, (0.0, 0.0))
    with RerunLogger(tmp_path / "m.rrd", lane_map=lane_map, map_max_pixels=10_000) as log:
        assert log.map_shrink == 3
        centre = lane_map.pixel_to_world(np.array([4.0, 4.0]))  # centre of original pixel (4, 4)
        np.testing.assert_allclose(log.to_view(centre), [1.0, 1.0], atol=1e-9)  # = centre of shrunk pixel (1, 1)
    fmt = read_rrd(tmp_path / "m.rrd")["/map/raster"][0].to_record_batch().column("Image:format").to_pylist()[0][0]
    assert (fmt["width"], fmt["height"]) == (100, 100)


def test_log_frame_from_a_localizer_step(tmp_path):
    """The call localize_recording makes: (index, t, image, localizer, PoseEstimate, GT trajectory)."""
    from types import SimpleNamespace

    from fgloc.formats.trajectory import Trajectory
    loc = SimpleNamespace(warper=SimpleNamespace(warp=lambda img: img[:30, :30], valid=np.ones((30, 30), bool)),
                          lanes=SimpleNamespace(mask=lambda bev, valid: np.full(bev.shape[:2], 255, np.uint8)),
                          pf=SimpleNamespace(poses=np.zeros((40, 3)), weights=np.full(40, 1 / 40)))
    pf_est = SimpleNamespace(n_eff=31.5, best_score=0.8, multimodal=False, updated=True,
                             sigma_vehicle=np.array([0.3, 0.1, 0.02]))
    t_gt = np.linspace(0.0, 1.0, 11)
    gt = Trajectory(t_gt, np.column_stack([t_gt, np.zeros(11), np.zeros(11)]))  # 1 m/s along x
    with RerunLogger(tmp_path / "loc.rrd", image_every=2) as log:
        for i in range(4):
            est = SimpleNamespace(pose=np.array([0.1 * i, 0.02, 0.0]), cov=np.eye(3) * 0.01, pf=pf_est,
                                  odometry=SimpleNamespace(n_inliers=120, ok=True))
            log.log_frame(i, 0.25 * i, np.zeros((48, 64, 3), np.uint8), loc, est, gt)
    ents = read_rrd(tmp_path / "loc.rrd")
    assert rows(ents["/bev/mask"]) == 2 and rows(ents["/map/particles"]) == 4
    np.testing.assert_allclose(scalar_values(ents["/scalars/pf/n_eff"]), 31.5, atol=1e-12)
    np.testing.assert_allclose(scalar_values(ents["/errors/lateral"]), 0.02, atol=1e-12)  # GT interpolated at t
    np.testing.assert_allclose(scalar_values(ents["/errors/longitudinal"]), [0.0, -0.15, -0.3, -0.45], atol=1e-12)
