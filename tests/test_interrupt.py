"""A running ``fgloc localize`` killed with SIGTERM mid-way leaves valid output: the TUM and covariance
CSV parse and hold every frame up to the last one written, and summary.json says interrupted."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fgloc.formats.camera import CameraModel, Extrinsics
from fgloc.formats.maps import LaneMap, Route, write_map
from fgloc.formats.recording import read_recording
from fgloc.formats.trajectory import read_cov_csv, read_tum

REPO = Path(__file__).resolve().parents[1]
SMALL_CAMERA = CameraModel(320, 240, np.array([[175.0, 0, 160], [0, 175, 120], [0, 0, 1]]), np.array([-0.05, 0.01, 0, 0, 0]),
                           Extrinsics(0.5, 0.0, 1.2, 0.0, 0.40, 0.0))  # the kart camera at half resolution


def straight_road(folder: Path) -> Path:
    """A 40 x 8 m map: a straight road along x with solid edge lines and a dashed centre line, and
    the route along its right-hand lane."""
    res, w, h = 0.02, 2000, 400
    lanes, road = np.zeros((h, w), np.uint8), np.zeros((h, w), np.uint8)
    def row(y):
        return round(h - (y + 4.0) / res - 0.5)
    road[row(3.0):row(-3.0)] = 255
    for y in (-2.8, 2.8):
        lanes[row(y) - 3:row(y) + 3] = 255
    for x0 in np.arange(0.0, 40.0, 3.0):
        lanes[row(0.0) - 3:row(0.0) + 3, int(x0 / res):int((x0 + 1.5) / res)] = 255
    route = Route("lane", np.array([[1.0, -1.4], [39.0, -1.4]]), closed=False)
    return write_map(LaneMap(lanes, res, (0.0, -4.0), routes={"lane": route}, road=road), folder)


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    from fgloc.sim import simulate
    root = tmp_path_factory.mktemp("interrupt")
    map_folder = straight_road(root / "map")
    return simulate(map_folder, root / "rec", conditions="ideal", camera=SMALL_CAMERA, max_frames=90, progress=False)


def localize_is_built() -> bool:
    r = subprocess.run([sys.executable, "-m", "fgloc", "localize", "--help"], check=False, capture_output=True, text=True, cwd=REPO)
    return r.returncode == 0 and "not built yet" not in r.stdout + r.stderr


def count_poses(path: Path) -> int:
    if not path.is_file():
        return 0
    return sum(1 for line in path.read_text().splitlines() if line and not line.startswith("#"))


def test_sigterm_leaves_valid_files(recording, tmp_path):
    if not localize_is_built():
        pytest.skip("`fgloc localize` is not built yet")
    out = tmp_path / "run"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-m", "fgloc", "localize", str(recording), "--out", str(out),
                             "--set", "pf.n_init=300"], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while count_poses(out / "trajectory.tum") < 5 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        assert proc.poll() is None, f"localize ended before it was killed:\n{proc.stderr.read()[-2000:]}"
        assert count_poses(out / "trajectory.tum") >= 5, "no poses written within 120 s"
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode in (0, 130), f"exit code {proc.returncode}:\n{stderr[-2000:]}"
    assert "Traceback" not in stderr, stderr[-2000:]

    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True
    tum, cov = read_tum(out / "trajectory.tum"), read_cov_csv(out / "trajectory.csv")
    n = len(tum)
    assert summary["frames"] == n == len(cov)
    assert 5 <= n < 90
    rec = read_recording(recording)
    np.testing.assert_allclose(tum.t, rec.timestamps[:n], atol=1e-6)  # every frame up to the last one
    np.testing.assert_allclose(cov.t, tum.t, atol=1e-6)
    assert np.all(np.isfinite(tum.poses)) and np.all(np.isfinite(cov.cov))
    # the estimate is still on the road: within 1 m of the ground truth
    gt_xy = np.stack([np.interp(tum.t, rec.groundtruth.t, rec.groundtruth.poses[:, i]) for i in (0, 1)], axis=1)
    assert np.max(np.linalg.norm(tum.xy - gt_xy, axis=1)) < 1.0
