"""On-line BEV calibration from motion (fgloc.autocalib): exact geometry, synthetic straight and weaving
drives over a textured ground plane with a camera mounted 2 degrees off, and the real Duckietown run."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import data_path

from fgloc.autocalib import (
    PitchMonitor,
    angles_from_direction,
    calibrate_from_motion,
    forward_direction,
    vanishing_point,
)
from fgloc.camera import image_from_ground
from fgloc.formats.camera import CameraModel, Extrinsics
from fgloc.geometry import transform_points

PITCH = 0.40  # rad, the simulated kart camera's true pitch


def kart_camera(pitch: float = PITCH, yaw: float = 0.0) -> CameraModel:
    K = np.array([[350.0, 0, 320], [0, 350, 240], [0, 0, 1]])
    return CameraModel(640, 480, K, np.array([-0.05, 0.01, 0, 0, 0]), Extrinsics(0.5, 0, 1.2, 0, pitch, yaw))


def ground_texture(seed: int = 0, res: float = 0.02, x0: float = -5.0, y0: float = -15.0):
    """Random multi-scale grey texture over 45 x 30 m of ground; (image, res, x0, y0)."""
    rng = np.random.default_rng(seed)
    tex = np.zeros((int(30 / res), int(45 / res)), np.float32)
    for sigma in (1, 3, 8):
        n = cv2.GaussianBlur(rng.standard_normal(tex.shape).astype(np.float32), (0, 0), sigma)
        tex += n / n.std()
    return np.clip(128 + 35 * tex, 0, 255).astype(np.uint8), res, x0, y0


def render(cam: CameraModel, poses: np.ndarray, seed: int = 0, far: float = 25.0) -> list[np.ndarray]:
    """Grey frames of a flat textured world seen through ``cam`` (with its distortion) at vehicle poses."""
    tex, res, x0, y0 = ground_texture(seed)
    v, u = np.mgrid[0:cam.height, 0:cam.width].astype(np.float64)
    exact = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)  # the default stops 1 px off in corners
    und = cv2.undistortPoints(np.stack([u, v], -1).reshape(-1, 1, 2), cam.K, cam.dist, P=cam.K,
                              criteria=exact).reshape(-1, 2)
    g = np.column_stack([und, np.ones(len(und))]) @ np.linalg.inv(image_from_ground(cam)).T
    ok = g[:, 2] > 0
    xy = g[:, :2] / np.where(ok, g[:, 2], 1.0)[:, None]
    ok &= (xy[:, 0] > 0) & (xy[:, 0] < far)
    frames = []
    for pose in poses:
        m = transform_points(pose, xy)
        mx = np.where(ok, (m[:, 0] - x0) / res, -1).astype(np.float32).reshape(cam.height, cam.width)
        my = np.where(ok, (m[:, 1] - y0) / res, -1).astype(np.float32).reshape(cam.height, cam.width)
        frames.append(cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=90))
    return frames


def drive(n: int, step: float = 0.15, weave: float = 0.0) -> np.ndarray:
    """Vehicle poses: straight along +x at ``step`` m/frame, heading weaving by +-``weave`` rad."""
    yaw = weave * np.sin(np.arange(n) / 6.0)
    return np.column_stack([np.cumsum(step * np.cos(yaw)), np.cumsum(step * np.sin(yaw)), yaw])


@pytest.fixture(scope="module")
def straight_frames():
    return render(kart_camera(), drive(30))


def test_angles_from_direction_inverts_the_mounting():
    for pitch, yaw, roll in [(0.4, 0.0, 0.0), (0.1, -0.3, 0.05), (0.7, 0.2, -0.1)]:
        cam = kart_camera().with_extrinsics(pitch=pitch, yaw=yaw, roll=roll)
        p, y = angles_from_direction(forward_direction(cam), roll)
        assert abs(p - pitch) < 1e-12 and abs(y - yaw) < 1e-12


def test_vanishing_point_of_exact_lines():
    d = np.array([0.1, -0.3, 1.0]) / np.linalg.norm([0.1, -0.3, 1.0])
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(-1, 1, (20, 2)), np.ones(20)])
    lines = np.cross(pts, d)  # each line through a point and the vanishing point
    assert np.allclose(vanishing_point(lines), d, atol=1e-9)


@pytest.mark.parametrize("dpitch,dyaw", [(2.0, 0.0), (0.0, 2.0)])
def test_recovers_mounting_on_straight_drive(straight_frames, dpitch, dyaw):
    wrong = kart_camera(PITCH + np.radians(dpitch), np.radians(dyaw))
    r = calibrate_from_motion(straight_frames, wrong)
    e = r.camera.extrinsics
    assert abs(np.degrees(e.pitch - PITCH)) < 0.3
    assert abs(np.degrees(e.yaw)) < 0.3
    assert abs(np.degrees(r.pitch_correction) + dpitch) < 0.3 and abs(np.degrees(r.yaw_correction) + dyaw) < 0.3
    assert r.n_inliers >= 10 and r.history[0].stage == "horizon"
    assert max(np.degrees(r.standard_error)) < 0.2


def test_similarity_model_without_horizon_converges(straight_frames):
    """The paper's variant: similarity BEV motion, started from the wrong camera (no horizon step)."""
    r = calibrate_from_motion(straight_frames, kart_camera(PITCH + np.radians(2)), motion="similarity",
                              use_horizon=False)
    assert abs(np.degrees(r.camera.extrinsics.pitch - PITCH)) < 0.3
    assert abs(np.degrees(r.camera.extrinsics.yaw)) < 0.3
    assert abs(np.degrees(r.history[0].pitch - PITCH)) > 0.3  # the first BEV step alone is not there yet


def test_horizon_estimate_alone_needs_no_homography(straight_frames):
    r = calibrate_from_motion(straight_frames, kart_camera(PITCH + np.radians(5), np.radians(-4)), iterations=0)
    assert [h.stage for h in r.history] == ["horizon"]
    assert abs(np.degrees(r.camera.extrinsics.pitch - PITCH)) < 0.3
    assert abs(np.degrees(r.camera.extrinsics.yaw)) < 0.3


def test_weaving_drive_uses_turning_pairs():
    frames = render(kart_camera(), drive(40, weave=0.08), seed=2)
    r = calibrate_from_motion(frames, kart_camera(PITCH - np.radians(2), np.radians(2)))
    assert abs(np.degrees(r.camera.extrinsics.pitch - PITCH)) < 0.3
    assert abs(np.degrees(r.camera.extrinsics.yaw)) < 0.3


def test_textureless_frames_are_refused():
    frames = [np.full((480, 640), 90, np.uint8)] * 8
    with pytest.raises(ValueError, match="no trackable frame pairs"):
        calibrate_from_motion(frames, kart_camera())


def test_camera_without_extrinsics_is_refused():
    cam = CameraModel(640, 480, np.eye(3), ground_homography=np.eye(3))
    with pytest.raises(ValueError, match="needs extrinsics"):
        calibrate_from_motion([], cam)


def test_duckietown_straight_agrees_with_shipped_camera():
    """The long straight of the real run (frames 300-460) lands within 1 degree of the camera calibrated
    from the whole run (configs/cameras/duckietown-autobot04.yaml: pitch 18.51, yaw 7.39 deg), far from the
    recording's approximate mounting (pitch 21, yaw 0)."""
    from conftest import REPO

    from fgloc.formats.camera import read_camera
    from fgloc.formats.recording import read_recording
    rec = read_recording(data_path("duckietown-autobot04"))
    shipped = read_camera(REPO / "configs" / "cameras" / "duckietown-autobot04.yaml").extrinsics
    r = calibrate_from_motion((rec[k] for k in range(300, 460)), rec.camera)
    e = r.camera.extrinsics
    assert abs(np.degrees(e.pitch - shipped.pitch)) < 1.0
    assert abs(np.degrees(e.yaw - shipped.yaw)) < 1.0
    assert np.degrees(r.yaw_correction) > 5.0 and r.n_inliers >= 20


@pytest.fixture(scope="module")
def sim_recording(tmp_path_factory):
    from conftest import REPO
    sim = pytest.importorskip("fgloc.sim")
    if not (REPO / "maps" / "rdw-practice" / "map.yaml").is_file():
        pytest.skip("shipped map maps/rdw-practice is absent")
    from fgloc.formats.recording import read_recording
    out = sim.simulate(REPO / "maps" / "rdw-practice", tmp_path_factory.mktemp("sim") / "rec", conditions="ideal",
                       seed=0, max_frames=30, progress=False)
    return read_recording(out)


@pytest.mark.parametrize("dpitch,dyaw", [(2.0, 0.0), (0.0, 2.0)])
def test_recovers_mounting_on_simulated_lap(sim_recording, dpitch, dyaw):
    """The project's simulator (ideal conditions: no body vibration), first 30 frames of rdw-practice."""
    e0 = sim_recording.camera.extrinsics
    wrong = sim_recording.camera.with_extrinsics(pitch=e0.pitch + np.radians(dpitch), yaw=e0.yaw + np.radians(dyaw))
    e = calibrate_from_motion(sim_recording, wrong).camera.extrinsics
    assert abs(np.degrees(e.pitch - e0.pitch)) < 0.3
    assert abs(np.degrees(e.yaw - e0.yaw)) < 0.3


def test_cli_writes_refined_camera(tmp_path, straight_frames):
    from typer.testing import CliRunner

    from fgloc.cli import app
    from fgloc.formats.camera import read_camera
    from fgloc.formats.recording import RecordingWriter
    w = RecordingWriter(tmp_path / "rec", kart_camera(PITCH + np.radians(2)))
    for k, img in enumerate(straight_frames):
        w.add(img, k / 30.0)
    w.close()
    out = tmp_path / "camera.yaml"
    res = CliRunner().invoke(app, ["calibrate", "bev", str(tmp_path / "rec"), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "correction -2." in res.output
    e = read_camera(out).extrinsics
    assert abs(np.degrees(e.pitch - PITCH)) < 0.3 and abs(np.degrees(e.yaw)) < 0.3
    res = CliRunner().invoke(app, ["calibrate", "bev", str(tmp_path / "rec"), "--out", str(out)])
    assert res.exit_code == 1 and "already exists" in res.output


def test_pitch_monitor_reports_a_jump_not_vibration():
    """Keyframe pitch estimates with 0.6 deg of zero-mean vibration never trigger; after a 2 deg jump
    the monitor reports it within a window, about right, once; failed and unmeasured steps are ignored."""
    from types import SimpleNamespace

    rng = np.random.default_rng(3)
    mon = PitchMonitor(window=20, threshold_deg=1.0)
    def step(deg, ok=True):
        return SimpleNamespace(ok=ok, keyframe_pitch=np.radians(deg), t=0.0)
    assert all(mon.update(step(v)) is None for v in rng.normal(0.0, 0.6, 300))
    assert mon.update(None) is None and mon.update(step(5.0, ok=False)) is None and mon.update(step(np.nan)) is None
    fired = [(k, mon.update(step(v))) for k, v in enumerate(rng.normal(2.0, 0.6, 60))]
    hits = [(k, d) for k, d in fired if d is not None]
    assert hits and hits[0][0] < 20 and abs(np.degrees(hits[0][1]) - 2.0) < 0.5
    assert len(mon.samples) < 20 or hits[-1][0] > hits[0][0]  # started afresh after reporting


def _swinging_pitch(seed: int, n: int, mean: float = 0.0) -> np.ndarray:
    """Keyframe pitch estimates (deg) on a rough road: a slow body swing (AR(1), 0.9 per step, 1.2 deg std)
    plus 0.6 deg of white noise, around ``mean``."""
    rng = np.random.default_rng(seed)
    swing = np.zeros(n)
    for k in range(1, n):
        swing[k] = 0.9 * swing[k - 1] + rng.normal(0.0, 1.2 * np.sqrt(1 - 0.81))
    return mean + swing + rng.normal(0.0, 0.6, n)


def test_pitch_monitor_is_not_fooled_by_a_swinging_body_but_still_sees_a_jump():
    """30 s at 30 steps/s of a slow swing that carries the 20-step median past 1 deg for a few steps at a
    time: the threshold alone (noise_z 0, persist_s 0) reports a jump again and again, with the noise guard
    and 0.2 s of persistence (the defaults) never; a 3 deg jump after it is still reported within 1 s.
    (eval: on the simulator's hard preset the threshold alone rebuilt the BEV about 20 times in 30 s.)"""
    from types import SimpleNamespace

    values = np.r_[_swinging_pitch(0, 900), _swinging_pitch(100, 60, mean=3.0)]

    def hits(mon):
        out = []
        for k, v in enumerate(values):
            d = mon.update(SimpleNamespace(ok=True, keyframe_pitch=np.radians(v), t=k / 30.0))
            if d is not None:
                out.append((k, np.degrees(d)))
        return out

    plain = hits(PitchMonitor(window=20, threshold_deg=1.0))
    guarded = hits(PitchMonitor(window=20, threshold_deg=1.0, noise_z=4.0, persist_s=0.2))
    assert sum(k < 900 for k, _ in plain) >= 5
    assert [k for k, _ in guarded if k < 900] == []
    after = [(k - 900, d) for k, d in guarded if k >= 900]
    assert after and after[0][0] <= 30 and abs(after[0][1] - 3.0) < 2.0  # the newest half-window still swings
