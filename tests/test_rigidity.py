"""Intrinsics and pitch/roll from the rigidity of ground motion (fgloc.rigidity), on a synthetic weaving
drive over a textured plane seen through a distorting camera (test_autocalib's renderer)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from test_autocalib import drive, render

from fgloc.formats.camera import CameraModel, Extrinsics
from fgloc.rigidity import raw_pairs, refine_from_rigidity

TRUE = CameraModel(640, 480, np.array([[330.0, 0, 318], [0, 332, 236], [0, 0, 1]]),
                   np.array([-0.22, 0.035, 0, 0, 0]), Extrinsics(0.5, 0, 1.2, np.radians(1.0), 0.40, 0.0))


@pytest.fixture(scope="module")
def pairs():
    return raw_pairs(render(TRUE, drive(40, step=0.12, weave=0.5)), TRUE, gap=3, stride=2)


def wrong_camera() -> CameraModel:
    """The true camera with fx 10 % low (fy with it), the principal point 10 px off, k1 and pitch off, no roll."""
    K = TRUE.K.copy()
    K[0, 0], K[1, 1], K[0, 2], K[1, 2] = 0.9 * K[0, 0], 0.9 * K[1, 1], K[0, 2] - 10, K[1, 2] + 8
    dist = TRUE.dist.copy()
    dist[0] = -0.15
    return replace(TRUE, K=K, dist=dist).with_extrinsics(pitch=0.40 + np.radians(1.5), roll=0.0)


def test_recovers_intrinsics_pitch_and_roll(pairs):
    r = refine_from_rigidity(pairs, wrong_camera())
    K, e = r.camera.K, r.camera.extrinsics
    assert abs(K[0, 0] / TRUE.K[0, 0] - 1) < 0.01
    assert abs(K[1, 1] / K[0, 0] - 0.9 * 332 / (0.9 * 330)) < 1e-9  # fy keeps the input's ratio
    assert np.hypot(K[0, 2] - TRUE.K[0, 2], K[1, 2] - TRUE.K[1, 2]) < 3.0
    assert abs(r.camera.dist[0] - TRUE.dist[0]) < 0.02
    assert abs(np.degrees(e.pitch - TRUE.extrinsics.pitch)) < 0.2
    assert abs(np.degrees(e.roll - TRUE.extrinsics.roll)) < 0.2
    assert (e.z, e.yaw) == (TRUE.extrinsics.z, TRUE.extrinsics.yaw)  # invisible to rigidity: left as given
    assert r.median_px_after < 0.5 * r.median_px_before


def test_standard_errors_say_when_straight_driving_cannot_see_the_focal_length(pairs):
    """Weaving: fx within 1 px std and the error inside 3 std; straight: fx, cy and pitch trade off (the
    motion of a stretched plane is still a translation), and the std says so."""
    weave = refine_from_rigidity(pairs, wrong_camera())
    straight_pairs = raw_pairs(render(TRUE, drive(40, step=0.12)), TRUE, gap=3, stride=2)
    straight = refine_from_rigidity(straight_pairs, wrong_camera(), strict=False)
    assert weave.std["fx"] < 1.0 and abs(weave.camera.K[0, 0] - TRUE.K[0, 0]) < 3 * weave.std["fx"] + 1.0
    assert straight.std["fx"] > 10 * weave.std["fx"] and straight.std["pitch"] > 5 * weave.std["pitch"]
    with pytest.raises(ValueError, match="does not determine the camera"):  # strict (the default): refused
        refine_from_rigidity(straight_pairs, wrong_camera())


def test_true_camera_is_a_fixed_point(pairs):
    r = refine_from_rigidity(pairs, TRUE)
    assert abs(r.camera.K[0, 0] / TRUE.K[0, 0] - 1) < 0.005
    assert abs(np.degrees(r.camera.extrinsics.pitch - TRUE.extrinsics.pitch)) < 0.2


def test_cli_fits_intrinsics_and_mounting(tmp_path):
    """``fgloc calibrate bev --intrinsics`` on a recording made with the wrong camera's file: the written
    camera has the true focal length, principal point, pitch and yaw, and its comment keeps the fit."""
    from typer.testing import CliRunner

    from fgloc.cli import app
    from fgloc.formats.camera import read_camera
    from fgloc.formats.recording import RecordingWriter
    w = RecordingWriter(tmp_path / "rec", wrong_camera().with_extrinsics(yaw=np.radians(2.0)))
    for k, img in enumerate(render(TRUE, drive(40, step=0.12, weave=0.5))):
        w.add(img, k / 30.0)
    w.close()
    out = tmp_path / "camera.yaml"
    res = CliRunner().invoke(app, ["calibrate", "bev", str(tmp_path / "rec"), "--intrinsics", "--gap", "3",
                                   "--out", str(out)])
    assert res.exit_code == 0, res.output
    cam = read_camera(out)
    assert abs(cam.K[0, 0] / TRUE.K[0, 0] - 1) < 0.01
    assert np.hypot(*(cam.K[:2, 2] - TRUE.K[:2, 2])) < 3.0
    assert abs(np.degrees(cam.extrinsics.pitch - TRUE.extrinsics.pitch)) < 0.3
    assert abs(np.degrees(cam.extrinsics.yaw - TRUE.extrinsics.yaw)) < 0.3
    assert "rigidity fit on" in out.read_text()


def test_too_few_pairs_are_refused(pairs):
    with pytest.raises(ValueError, match="frame pairs"):
        refine_from_rigidity(pairs[:5], TRUE)


def test_duckietown_fleet_focal_length_is_short():
    """The real run's first 300 frames (two turns), from the vanishing-point camera with the fleet-default
    intrinsics: the fit lands near the whole-run fit (configs/cameras/duckietown-autobot04-rigid.yaml,
    fx 349.7 against the fleet's 294.5) and lowers the residual."""
    from conftest import REPO, data_path

    from fgloc.formats.camera import read_camera
    from fgloc.formats.recording import read_recording
    rec = read_recording(data_path("duckietown-autobot04"))
    start = read_camera(REPO / "configs" / "cameras" / "duckietown-autobot04.yaml")
    whole = read_camera(REPO / "configs" / "cameras" / "duckietown-autobot04-rigid.yaml")
    r = refine_from_rigidity(raw_pairs(rec.frames(stop=300), start, gap=4), start)
    assert r.median_px_after < r.median_px_before
    assert abs(r.camera.K[0, 0] / whole.K[0, 0] - 1) < 0.05
    assert r.camera.K[0, 0] > 1.08 * start.K[0, 0]
    assert np.hypot(*(r.camera.K[:2, 2] - whole.K[:2, 2])) < 10.0
