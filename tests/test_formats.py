"""Round trips and bad-input messages for every SPEC format."""
from __future__ import annotations

import csv
import json

import cv2
import numpy as np
import pytest
import yaml

from fgloc.formats import FormatError
from fgloc.formats.camera import CameraModel, Extrinsics, read_camera, write_camera
from fgloc.formats.maps import LaneMap, Route, read_map, write_map
from fgloc.formats.recording import RecordingWriter, read_recording
from fgloc.formats.trajectory import Trajectory, TrajectoryWriter, read_cov_csv, read_tum, write_tum

K = np.array([[350.0, 0, 320], [0, 350, 240], [0, 0, 1]])


def make_camera(**kw) -> CameraModel:
    return CameraModel(640, 480, K, np.array([-0.05, 0.01, 0.001, -0.001, 0.0]),
                       Extrinsics(0.5, 0.0, 1.2, 0.01, 0.4, -0.02), **kw)


def test_camera_round_trip(tmp_path):
    cam = make_camera(ground_homography=np.arange(9, dtype=float).reshape(3, 3) + np.eye(3))
    back = read_camera(write_camera(cam, tmp_path / "camera.yaml"))
    assert back.width == 640 and back.height == 480
    np.testing.assert_allclose(back.K, K)
    np.testing.assert_allclose(back.dist, cam.dist)
    assert back.extrinsics == cam.extrinsics
    np.testing.assert_allclose(back.ground_homography, cam.ground_homography)


def _camera_yaml(tmp_path, **changes):
    d = {"model": "pinhole", "width": 640, "height": 480, "K": K.ravel().tolist(), "dist": [],
         "extrinsics": {"x": 0, "y": 0, "z": 1, "roll": 0, "pitch": 0.3, "yaw": 0}}
    d.update(changes)
    d = {k: v for k, v in d.items() if v is not None}
    p = tmp_path / "camera.yaml"
    p.write_text(yaml.safe_dump(d))
    return p


@pytest.mark.parametrize("changes, message", [
    ({"K": [1, 0, 0, 0, 1, 0, 0, 0]}, "field 'K' must hold 9 numbers"),
    ({"K": None}, "missing required field 'K'"),
    ({"width": "wide"}, "field 'width' should be an integer"),
    ({"extrinsics": {"x": 0, "y": 0, "z": 1, "roll": 0, "pitch": 0.3}}, "missing field(s) in 'extrinsics': ['yaw']"),
    ({"extrinsics": None}, "needs 'extrinsics' or 'ground_homography'"),
    ({"dist": [0.1, 0.2, 0.3]}, "field 'dist' should have"),
])
def test_camera_bad_input(tmp_path, changes, message):
    p = _camera_yaml(tmp_path, **changes)
    with pytest.raises(FormatError) as e:
        read_camera(p)
    assert message in str(e.value) and "camera.yaml" in str(e.value)


def test_trajectory_round_trip_with_covariance(tmp_path):
    rng = np.random.default_rng(1)
    n = 20
    poses = np.c_[rng.normal(size=(n, 2)) * 10, rng.uniform(-np.pi, np.pi, n)]
    A = rng.normal(size=(n, 3, 3))
    cov = A @ np.swapaxes(A, 1, 2) + np.eye(3) * 0.1
    tr = Trajectory(np.arange(n) * 0.1 + 1e9, poses, cov)
    write_tum(tr, tmp_path / "est.tum")
    back = read_tum(tmp_path / "est.tum")
    np.testing.assert_allclose(back.t, tr.t, atol=1e-6)
    np.testing.assert_allclose(back.xy, tr.xy, atol=1e-6)
    np.testing.assert_allclose(np.cos(back.yaw - tr.yaw), 1.0, atol=1e-12)
    np.testing.assert_allclose(back.cov, cov, rtol=1e-8)
    with open(tmp_path / "est.csv") as f:
        assert next(csv.reader(f)) == ["t", "x", "y", "yaw", "cov_xx", "cov_xy", "cov_xyaw", "cov_yy",
                                       "cov_yyaw", "cov_yawyaw"]
    assert len(read_cov_csv(tmp_path / "est.csv")) == n


def test_tum_quaternion_is_pure_yaw(tmp_path):
    write_tum(Trajectory([0.0], [[1.0, 2.0, 3.0]]), tmp_path / "a.tum")
    vals = [float(v) for v in (tmp_path / "a.tum").read_text().splitlines()[1].split()]
    assert vals[3] == 0.0 and vals[4] == 0.0 and vals[5] == 0.0
    assert vals[6] == pytest.approx(np.sin(1.5), abs=1e-9) and vals[7] == pytest.approx(np.cos(1.5), abs=1e-9)


def test_tum_bad_rows(tmp_path):
    p = tmp_path / "bad.tum"
    p.write_text("# c\n1.0 0 0 0 0 0 0 1\n0.5 0 0 0 0 0 0 1\n")
    with pytest.raises(FormatError, match=r"bad.tum: line 3: timestamp 0.5 does not increase"):
        read_tum(p)
    p.write_text("1.0 0 0 0 0 0 1\n")
    with pytest.raises(FormatError, match="line 1: expected 8 values"):
        read_tum(p)


def test_trajectory_writer_flushes_each_line(tmp_path):
    w = TrajectoryWriter(tmp_path / "live.tum")
    for k in range(3):
        w.write(float(k), [k, 0.0, 0.1], np.eye(3) * 0.01)
    # not closed: what is on disk must already parse and hold all three poses
    assert len(read_tum(tmp_path / "live.tum")) == 3
    assert len(read_cov_csv(tmp_path / "live.csv")) == 3
    w.close()


def _map(tmp_path, **kw):
    img = np.zeros((40, 60), np.uint8)
    img[10:12, :] = 255
    feats = [{"type": "Feature", "properties": {"kind": "solid", "width": 0.1},
              "geometry": {"type": "LineString", "coordinates": [[0, 3.4], [6, 3.4]]}}]
    routes = {"loop": Route("loop", np.array([[0.0, 1.0], [5.0, 1.0], [5.0, 2.0]]), True, {"stops": [2.0]})}
    m = LaneMap(img, 0.1, (-1.0, 0.5), feats, routes=routes, **kw)
    return write_map(m, tmp_path / "map"), m


def test_map_round_trip_and_pixel_convention(tmp_path):
    folder, m = _map(tmp_path)
    back = read_map(folder)
    np.testing.assert_array_equal(back.image, m.image)
    assert back.resolution == 0.1 and back.origin == (-1.0, 0.5)
    assert back.features[0]["properties"]["kind"] == "solid"
    np.testing.assert_allclose(back.routes["loop"].points, m.routes["loop"].points)
    assert back.routes["loop"].properties == {"stops": [2.0]}
    # SPEC: pixel (col, row) covers x in [x0 + col*res, ...) and y in [y0 + (H-1-row)*res, ...)
    np.testing.assert_allclose(back.pixel_to_world([0, 39]), [-1.0 + 0.05, 0.5 + 0.05])
    np.testing.assert_allclose(back.pixel_to_world([59, 0]), [-1.0 + 5.95, 0.5 + 3.95])
    np.testing.assert_allclose(back.world_to_pixel(back.pixel_to_world([[3.0, 7.0]])), [[3.0, 7.0]])
    M = back.world_to_pixel_matrix()
    np.testing.assert_allclose((M @ [2.0, 3.0, 1.0])[:2], back.world_to_pixel([2.0, 3.0]))



def test_map_sample_reads_the_nearest_pixel_of_any_layer(tmp_path):
    _, m = _map(tmp_path)          # paint rows 10-11 = y 3.3-3.5 m; 0.1 m pixels from (-1.0, 0.5)
    xy = np.array([[[0.05, 3.37], [0.0, 1.0]], [[-5.0, 3.4], [4.94, 3.43]]])
    np.testing.assert_array_equal(m.sample(xy), [[255, 0], [0, 255]])   # shape kept; off the map: 0
    field = np.arange(m.image.size, dtype=np.float32).reshape(m.image.shape)
    assert m.sample([0.07, 3.33], field, np.inf) == field[11, 10]        # the pixel centred at (0.05, 3.35)
    assert m.sample([[-1.5, 0.0]], field, np.inf)[0] == np.inf


def test_map_negate(tmp_path):
    folder, m = _map(tmp_path)
    y = yaml.safe_load((folder / "map.yaml").read_text())
    y["negate"] = 1
    (folder / "map.yaml").write_text(yaml.safe_dump(y))
    np.testing.assert_array_equal(read_map(folder).image, 255 - m.image)


@pytest.mark.parametrize("edit, message", [
    (lambda y: y.update(image="missing.png"), "map image"),
    (lambda y: y.pop("resolution"), "missing required field 'resolution'"),
    (lambda y: y.update(origin=[0, 0, 0.5]), "origin' yaw must be 0"),
    (lambda y: y.update(vector="nothere.geojson"), "does not exist"),
])
def test_map_bad_input(tmp_path, edit, message):
    folder, _ = _map(tmp_path)
    y = yaml.safe_load((folder / "map.yaml").read_text())
    edit(y)
    (folder / "map.yaml").write_text(yaml.safe_dump(y))
    with pytest.raises(FormatError) as e:
        read_map(folder)
    assert message in str(e.value)


def test_geojson_kind_checked(tmp_path):
    folder, _ = _map(tmp_path)
    data = json.loads((folder / "lanes.geojson").read_text())
    data["features"][0]["properties"]["kind"] = "zigzag"
    (folder / "lanes.geojson").write_text(json.dumps(data))
    with pytest.raises(FormatError, match="feature 0: properties.kind must be one of"):
        read_map(folder)


def _write_recording(tmp_path, n=5, image_format="png"):
    cam = make_camera()
    w = RecordingWriter(tmp_path / "rec", cam, name="unit", image_format=image_format)
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (480, 640, 3), dtype=np.uint8) for _ in range(n)]
    for k, img in enumerate(images):
        w.add(img, 100.0 + k / 30)
    gt = Trajectory(100.0 + np.arange(n) / 30, np.c_[np.arange(n) * 0.2, np.zeros(n), np.zeros(n)])
    folder, _ = _map(tmp_path)
    w.close(groundtruth=gt, map_path=folder, start_pose=[0, 0, 0], start_sigma=[0.5, 0.5, 0.1],
            odometry=np.c_[gt.t, np.full(n, 6.0), np.zeros(n)])
    return tmp_path / "rec", images, gt


def test_recording_round_trip(tmp_path):
    folder, images, gt = _write_recording(tmp_path)
    rec = read_recording(folder)
    assert rec.name == "unit" and len(rec) == 5
    np.testing.assert_allclose(rec.timestamps, gt.t, atol=1e-6)
    np.testing.assert_array_equal(rec[3].image, images[3])
    np.testing.assert_allclose(rec.groundtruth.xy, gt.xy, atol=1e-6)
    np.testing.assert_allclose(rec.start_sigma, [0.5, 0.5, 0.1])
    assert rec.odometry.shape == (5, 3)
    assert rec.load_map().routes["loop"].closed


def test_recording_video_source(tmp_path):
    folder, images, _ = _write_recording(tmp_path, n=6)
    video = folder / "video.avi"
    vw = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30, (640, 480))
    for img in images:
        vw.write(np.full_like(img, 100))
    vw.release()
    y = yaml.safe_load((folder / "recording.yaml").read_text())
    y["frames"] = "video.avi"
    (folder / "recording.yaml").write_text(yaml.safe_dump(y))
    rec = read_recording(folder)
    frames = list(rec.frames())
    assert len(frames) == 6 and frames[5].index == 5
    assert abs(float(frames[2].image.mean()) - 100) < 5


def test_non_increasing_timestamp_names_the_row(tmp_path):
    folder, _, _ = _write_recording(tmp_path)
    rows = (folder / "timestamps.csv").read_text().splitlines()
    rows[3] = "2,99.0"
    (folder / "timestamps.csv").write_text("\n".join(rows) + "\n")
    with pytest.raises(FormatError, match=r"timestamps.csv: row 4: timestamp 99.0 is not after the previous one"):
        read_recording(folder)


def test_frame_count_mismatch(tmp_path):
    folder, _, _ = _write_recording(tmp_path)
    (folder / "frames" / "000004.png").unlink()
    with pytest.raises(FormatError, match="4 frames but 5 timestamps"):
        read_recording(folder)


def test_unreadable_frame_is_reported_and_skipped(tmp_path, caplog):
    folder, images, _ = _write_recording(tmp_path)
    (folder / "frames" / "000002.png").write_bytes(b"not a png")
    rec = read_recording(folder)
    with caplog.at_level("WARNING"):
        frames = list(rec.frames())
    assert [f.index for f in frames] == [0, 1, 3, 4]
    np.testing.assert_array_equal(frames[2].image, images[3])  # never the previous frame reused
    assert rec.skipped == [2]
    assert "skipping unreadable frame 2" in caplog.text and "000002.png" in caplog.text
    with pytest.raises(FormatError, match="frame 2 cannot be read"):
        rec[2]


def test_recording_missing_key_and_bad_map(tmp_path):
    folder, _, _ = _write_recording(tmp_path)
    y = yaml.safe_load((folder / "recording.yaml").read_text())
    y.pop("timestamps")
    (folder / "recording.yaml").write_text(yaml.safe_dump(y))
    with pytest.raises(FormatError, match="recording.yaml: missing required field 'timestamps'"):
        read_recording(folder)
    y["timestamps"] = "timestamps.csv"
    y["map"] = "../nowhere/map.yaml"
    (folder / "recording.yaml").write_text(yaml.safe_dump(y))
    with pytest.raises(FormatError, match="field 'map'"):
        read_recording(folder)
