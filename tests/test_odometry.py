"""Visual odometry: known motions of a synthetic textured ground seen through BevGrid geometry, failure
on noise / black frames, covariance behaviour, the rigid fit's direction convention, wheel fusion, and
the ``fgloc odometry`` command on a small synthetic recording."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import oval_map

from fgloc.bev import BevGrid
from fgloc.config import OdometryConfig
from fgloc.geometry import compose, inverse, transform_points, wrap_angle
from fgloc.odometry import VisualOdometry, compose_with_cov, fuse_wheel_odometry, integrate_wheel
from fgloc.vo.rigid import fit_rigid, vehicle_motion

FRONTENDS = ["orb", "gftt", "fast", "lk"]
TEX_RES = 0.01          # m per texture pixel
TEX_ORIGIN = (-4.0, -8.0)  # map position of texture pixel (0, 0)
GRID = BevGrid()        # the default 300x300 BEV, 0.02 m/px


@pytest.fixture(scope="module")
def texture() -> np.ndarray:
    """A 16 m x 16 m multi-scale random ground texture (asphalt-like), 1 cm/px, deterministic."""
    rng = np.random.default_rng(0)
    size = 1600
    img = np.zeros((size, size), np.float32)
    for s in (1, 2, 4, 8, 16):
        n = rng.standard_normal((size // s + 1, size // s + 1)).astype(np.float32)
        img += cv2.resize(n, (size, size), interpolation=cv2.INTER_CUBIC)[:size, :size]
    img = (img - img.mean()) / img.std()
    return np.clip(110 + 35 * img, 0, 255).astype(np.uint8)


def render(tex: np.ndarray, pose, grid: BevGrid = GRID) -> np.ndarray:
    """The BEV a vehicle at map ``pose`` sees of the flat textured ground (cv2.remap at grid points)."""
    w = transform_points(pose, grid.vehicle_points())
    mx = ((w[..., 0] - TEX_ORIGIN[0]) / TEX_RES).astype(np.float32)
    my = ((w[..., 1] - TEX_ORIGIN[1]) / TEX_RES).astype(np.float32)
    return cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def run_pair(tex, frontend: str, delta, start=(0.0, 0.0, 0.3), **cfg):
    vo = VisualOdometry(OdometryConfig(frontend=frontend, **cfg), GRID)
    p0 = np.array(start)
    assert vo.step(render(tex, p0), 0.0) is None
    return vo.step(render(tex, compose(p0, np.asarray(delta, float))), 0.1)


@pytest.mark.parametrize("frontend", FRONTENDS)
@pytest.mark.parametrize("delta", [(0.25, 0.0, 0.0), (0.20, 0.01, 0.05), (0.15, -0.005, -0.08), (0.0, 0.0, 0.0)],
                         ids=["straight", "left-turn", "right-turn", "stationary"])
def test_known_motion_recovered(texture, frontend, delta):
    """Straight, turning and stationary motions: within 1 cm and 0.3 deg (the texture is ideal)."""
    step = run_pair(texture, frontend, delta)
    assert step.ok, step.status
    assert step.dt == pytest.approx(0.1)
    assert np.abs(step.delta[:2] - delta[:2]).max() < 0.01
    assert abs(wrap_angle(step.delta[2] - delta[2])) < np.radians(0.3)
    assert step.n_inliers >= 50
    assert np.all(np.linalg.eigvalsh(step.cov) > 0)


def test_lk_is_subcentimetre_and_direction_is_exact(texture):
    """A 3 deg turn (90 deg/s at 30 fps) with a lateral component: LK recovers it to 3 mm / 0.05 deg."""
    delta = np.array([0.3, 0.04, np.radians(3.0)])
    step = run_pair(texture, "lk", delta)
    assert np.abs(step.delta[:2] - delta[:2]).max() < 0.003
    assert abs(step.delta[2] - delta[2]) < np.radians(0.05)


def test_rigid_fit_direction_convention():
    """Ground points p (previous frame) seen at q = R p + t: the vehicle moved by inverse((R, t))."""
    rng = np.random.default_rng(3)
    delta = np.array([0.4, -0.1, 0.2])            # true vehicle motion, previous frame
    p = rng.uniform([1.5, -3], [7.5, 3], size=(60, 2))
    q = transform_points(inverse(delta), p)       # the same ground points in the new vehicle frame
    fit = fit_rigid(p, q, threshold=0.01)
    est, _ = vehicle_motion(fit)
    np.testing.assert_allclose(est, delta, atol=1e-9)
    assert fit.inliers.all()


def test_rigid_fit_rejects_outliers_and_covariance_matches_monte_carlo():
    """40 % gross outliers are rejected; the fit's covariance predicts the spread of 300 noisy fits
    within 25 % per axis (std)."""
    rng = np.random.default_rng(4)
    delta = np.array([0.2, 0.03, 0.05])
    p = rng.uniform([1.5, -3], [7.5, 3], size=(100, 2))
    q_true = transform_points(inverse(delta), p)
    ests, covs = [], []
    for _ in range(300):
        q = q_true + rng.normal(0, 0.004, q_true.shape)
        q[:40] = rng.uniform([1.5, -3], [7.5, 3], size=(40, 2))
        fit = fit_rigid(p, q, threshold=0.016, iterations=64, rng=rng)
        assert fit.inliers[:40].sum() <= 2 and fit.inliers[40:].sum() >= 55
        e, c = vehicle_motion(fit)
        ests.append(e)
        covs.append(c)
    emp = np.std(np.array(ests), axis=0)
    pred = np.sqrt(np.mean([np.diag(c) for c in covs], axis=0))
    np.testing.assert_allclose(emp, pred, rtol=0.25)


@pytest.mark.parametrize("frontend", FRONTENDS)
def test_noise_and_black_frames_fail_then_bridge(texture, frontend):
    """A pure-noise frame and a black frame give failed steps (zero delta, no covariance); the next good
    frame is matched against the last good keyframe (dt spans the gap) and is right within 1 cm."""
    vo = VisualOdometry(OdometryConfig(frontend=frontend), GRID)
    d = np.array([0.15, 0.0, 0.02])
    p = [np.array([0.0, 0.0, -0.2])]
    for _ in range(2):
        p.append(compose(p[-1], d))
    rng = np.random.default_rng(1)
    vo.step(render(texture, p[0]), 0.0)
    assert vo.step(render(texture, p[1]), 0.1).ok
    for t, img in [(0.2, rng.integers(0, 256, GRID.shape, dtype=np.uint8)), (0.3, np.zeros(GRID.shape, np.uint8))]:
        s = vo.step(img, t)
        assert not s.ok and s.cov is None and np.all(s.delta == 0), (t, s.status)
    s = vo.step(render(texture, compose(p[1], np.array([0.3, 0.0, 0.04]))), 0.4)
    assert s.ok and s.dt == pytest.approx(0.3)
    assert np.abs(s.delta - [0.3, 0.0, 0.04]).max() < 0.01


def test_reference_resets_after_max_bridge_failures(texture):
    vo = VisualOdometry(OdometryConfig(frontend="lk", max_bridge=1), GRID)
    black = np.zeros(GRID.shape, np.uint8)
    vo.step(render(texture, np.zeros(3)), 0.0)
    assert [vo.step(black, t).ok for t in (0.1, 0.2)] == [False, False]
    s = vo.step(render(texture, np.array([1.0, 0.0, 0.0])), 0.3)  # reference is now the black frame
    assert not s.ok and s.dt == pytest.approx(0.1)


def test_covariance_grows_with_fewer_inliers_and_larger_residuals(texture):
    """Fewer features -> larger std; noisier images -> larger residuals and std (floors off)."""
    d = (0.2, 0.0, 0.02)
    floors = {"rel_sigma_long": 0.0, "rel_sigma_lat": 0.0, "residual_floor_px": 0.0}
    many = run_pair(texture, "lk", d, max_features=300, **floors)
    few = run_pair(texture, "lk", d, max_features=30, **floors)
    assert few.n_inliers < many.n_inliers / 3
    assert np.sqrt(few.cov[2, 2]) > 2.0 * np.sqrt(many.cov[2, 2])
    assert np.sqrt(few.cov[0, 0]) > 2.0 * np.sqrt(many.cov[0, 0])

    vo = VisualOdometry(OdometryConfig(frontend="lk", **floors), GRID)
    rng = np.random.default_rng(2)
    def noisy(pose):
        return np.clip(render(texture, pose) + rng.normal(0, 25, GRID.shape), 0, 255).astype(np.uint8)
    vo.step(noisy(np.zeros(3)), 0.0)
    s = vo.step(noisy(compose(np.zeros(3), d)), 0.1)
    assert s.ok and s.rms_px > 1.5 * many.rms_px
    assert np.sqrt(s.cov[0, 0]) > 1.5 * np.sqrt(many.cov[0, 0])


def test_still_frames_dropped_and_bridged(texture):
    """With min_motion, a 2 mm move is dropped (status still) and the next step spans both frames."""
    vo = VisualOdometry(OdometryConfig(frontend="lk", min_motion=0.01), GRID)
    vo.step(render(texture, np.zeros(3)), 0.0)
    s = vo.step(render(texture, np.array([0.002, 0.0, 0.0])), 0.1)
    assert not s.ok and s.status == "still"
    s = vo.step(render(texture, np.array([0.2, 0.0, 0.0])), 0.2)
    assert s.ok and s.dt == pytest.approx(0.2) and abs(s.delta[0] - 0.2) < 0.005


def test_valid_mask_keeps_keypoints_inside(texture):
    """Only the left half is valid: the step still works and no inlier could come from the right half
    (the fit is unchanged within 1 cm)."""
    valid = np.zeros(GRID.shape, bool)
    valid[:, : GRID.width // 2] = True
    vo = VisualOdometry(OdometryConfig(frontend="orb"), GRID)
    img0 = render(texture, np.zeros(3))
    img0[:, GRID.width // 2:] = 0
    vo.step(img0, 0.0, valid)
    img1 = render(texture, np.array([0.2, 0.0, 0.0]))
    img1[:, GRID.width // 2:] = 0
    s = vo.step(img1, 0.1, valid)
    assert s.ok and abs(s.delta[0] - 0.2) < 0.01


def test_bad_bev_shape_is_refused():
    vo = VisualOdometry(OdometryConfig(), GRID)
    with pytest.raises(ValueError, match=r"BEV image is \(10, 10\), the grid is \(300, 300\)"):
        vo.step(np.zeros((10, 10), np.uint8), 0.0)


def test_wheel_integration_arc_and_fusion():
    """A constant 2 m/s, 0.5 rad/s for 1 s is the exact arc; fusion weighs by inverse covariance."""
    odo = np.array([[t, 2.0, 0.5] for t in np.linspace(0, 2, 41)])
    d, c = integrate_wheel(odo, 0.5, 1.5, 0.1, 0.05)
    r = 2.0 / 0.5
    np.testing.assert_allclose(d, [r * np.sin(0.5), r * (1 - np.cos(0.5)), 0.5], atol=1e-9)
    assert c[0, 0] > 0 and c[2, 2] == pytest.approx(20 * (0.05 * 0.05) ** 2, rel=1e-6)
    assert integrate_wheel(odo, 1.9, 2.5, 0.1, 0.05) is None
    a, ca = np.array([1.0, 0.0, 0.0]), np.diag([0.01, 0.01, 0.01])
    b, cb = np.array([1.2, 0.0, 0.1]), np.diag([0.03, 0.01, 0.01])
    f, cf = fuse_wheel_odometry(a, ca, b, cb)
    np.testing.assert_allclose(f, [1.05, 0.0, 0.05], atol=1e-12)
    np.testing.assert_allclose(np.diag(cf), [0.0075, 0.005, 0.005], atol=1e-12)
    g, _ = fuse_wheel_odometry(None, None, b, cb)
    np.testing.assert_allclose(g, b)


def test_compose_with_cov_matches_sampling():
    """First-order covariance propagation vs 20000 samples: within 5 % per axis (std)."""
    rng = np.random.default_rng(5)
    pose, P = np.array([1.0, 2.0, 0.7]), np.diag([0.01, 0.02, 0.003]) ** 2
    d, D = np.array([0.3, 0.02, 0.05]), np.diag([0.004, 0.002, 0.001]) ** 2
    _, C = compose_with_cov(pose, P, d, D)
    s = compose(pose + rng.multivariate_normal(np.zeros(3), P, 20000), d + rng.multivariate_normal(np.zeros(3), D, 20000))
    np.testing.assert_allclose(np.std(s, axis=0), np.sqrt(np.diag(C)), rtol=0.05)


def kart_camera():
    from fgloc.formats.camera import CameraModel, Extrinsics
    K = np.array([[350.0, 0, 320], [0, 350.0, 240], [0, 0, 1]])
    return CameraModel(640, 480, K, extrinsics=Extrinsics(x=0.5, y=0.0, z=1.2, pitch=0.40))


def render_tilted(tex, pose, camera, d_pitch: float, d_roll: float) -> np.ndarray:
    """The BEV (built for the nominal mounting) of a camera that is truly tilted by d_pitch, d_roll:
    each BEV pixel shows the ground point the tilted camera sees through that pixel's nominal ray."""
    from fgloc.camera import image_from_ground
    ext = camera.extrinsics
    G = np.linalg.inv(image_from_ground(camera.with_extrinsics(pitch=ext.pitch + d_pitch, roll=ext.roll + d_roll))) \
        @ image_from_ground(camera)
    v = GRID.vehicle_points()
    h = np.concatenate([v, np.ones(v.shape[:2] + (1,))], axis=-1) @ G.T
    w = transform_points(pose, h[..., :2] / h[..., 2:3])
    mx = ((w[..., 0] - TEX_ORIGIN[0]) / TEX_RES).astype(np.float32)
    my = ((w[..., 1] - TEX_ORIGIN[1]) / TEX_RES).astype(np.float32)
    return cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def test_tilt_estimation_absorbs_vibration(texture):
    """The second frame is seen with the camera pitched 0.4 deg down and rolled 0.2 deg (vibration):
    with tilt estimation the motion is right within 5 mm and 0.05 deg; a rigid-only fit is off by more
    than 2 cm (BEV points 7.5 m ahead move ~30 cm per 0.4 deg)."""
    cam = kart_camera()
    delta = np.array([0.2, 0.0, 0.02])
    p0 = np.array([0.0, 0.0, 0.3])
    a = render_tilted(texture, p0, cam, 0.0, 0.0)
    b = render_tilted(texture, compose(p0, delta), cam, np.radians(0.4), np.radians(0.2))
    errs = {}
    for tilt in (True, False):
        vo = VisualOdometry(OdometryConfig(frontend="lk", estimate_tilt=tilt), GRID, cam)
        vo.step(a, 0.0)
        s = vo.step(b, 0.1)
        errs[tilt] = (np.abs(s.delta[:2] - delta[:2]).max() if s.ok else np.inf, abs(s.delta[2] - delta[2]))
    assert errs[True][0] < 0.005 and errs[True][1] < np.radians(0.05), errs
    assert errs[False][0] > 0.02, errs


def test_keyframe_chain_recovers_a_curve(texture):
    """12 frames on a 0.15 m, 1.5 deg per-frame curve measured against keyframes kept for 1 m: some
    frames reuse the keyframe, the per-frame deltas compose to the true end pose within 1 cm / 0.1 deg."""
    d = np.array([0.15, 0.0, np.radians(1.5)])
    vo = VisualOdometry(OdometryConfig(frontend="lk", keyframe_distance=1.0), GRID)
    pose_true, pose_est = np.array([0.0, -1.0, 0.2]), np.zeros(3)
    vo.step(render(texture, pose_true), 0.0)
    kf = []
    for k in range(1, 13):
        pose_true = compose(pose_true, d)
        s = vo.step(render(texture, pose_true), k * 0.1)
        assert s.ok and s.dt == pytest.approx(0.1)
        pose_est = compose(pose_est, s.delta)
        kf.append(s.keyframe)
    truth = between_(np.array([0.0, -1.0, 0.2]), pose_true)
    assert 1 <= sum(kf) <= 4
    assert np.abs(pose_est[:2] - truth[:2]).max() < 0.01
    assert abs(wrap_angle(pose_est[2] - truth[2])) < np.radians(0.1)


def between_(a, b):
    from fgloc.geometry import between
    return between(a, b)


def render_camera(tex, pose, camera) -> np.ndarray:
    """The camera frame (BGR) of the flat textured ground from vehicle ``pose``; sky above the horizon."""
    from fgloc.camera import image_from_ground
    H = image_from_ground(camera)
    u, v = np.meshgrid(np.arange(camera.width, dtype=float), np.arange(camera.height, dtype=float))
    g = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(H).T
    xy = g[..., :2] / g[..., 2:3]
    sky = (np.concatenate([xy, np.ones_like(u)[..., None]], axis=-1) @ H[2]) <= 0  # "ground" behind the camera
    w = transform_points(pose, xy)
    mx = np.where(sky, -1, (w[..., 0] - TEX_ORIGIN[0]) / TEX_RES).astype(np.float32)
    my = np.where(sky, -1, (w[..., 1] - TEX_ORIGIN[1]) / TEX_RES).astype(np.float32)
    img = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=200)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)


@pytest.fixture(scope="module")
def synthetic_recording(texture, tmp_path_factory):
    """A 40-frame SPEC recording at 30 fps driving a 5 m radius left curve at 4 m/s over the texture."""
    from fgloc.formats.recording import RecordingWriter
    from fgloc.formats.trajectory import Trajectory
    cam = kart_camera()
    folder = tmp_path_factory.mktemp("rec") / "curve"
    w = RecordingWriter(folder, cam)
    t = np.arange(40) / 30.0
    step = np.array([4.0 / 30, 0.0, 4.0 / 30 / 5.0])
    poses = [np.array([-1.0, -6.0, 0.3])]
    for _ in range(39):
        poses.append(compose(poses[-1], step))
    for tk, pk in zip(t, poses):
        w.add(render_camera(tex=texture, pose=pk, camera=cam), tk)
    return w.close(groundtruth=Trajectory(t, np.array(poses)), start_pose=poses[0], start_sigma=[0.1, 0.1, 0.01])


def test_cli_odometry_on_synthetic_recording(synthetic_recording, tmp_path):
    """``fgloc odometry`` writes TUM + covariance CSV + config + summary; over the 5.2 m, 60 deg curve
    the dead-reckoned end pose is within 3 cm and 0.3 deg of ground truth (camera frames -> BEV -> VO
    from the recording's start pose), and the reported position variance grows along the way."""
    import json

    from typer.testing import CliRunner

    from fgloc.cli import app
    from fgloc.formats.trajectory import read_tum
    out = tmp_path / "run"
    res = CliRunner().invoke(app, ["odometry", str(synthetic_recording), "--out", str(out)])
    assert res.exit_code == 0, res.output
    for name in ("odometry.tum", "odometry.csv", "config.yaml", "summary.json"):
        assert (out / name).is_file(), name
    traj = read_tum(out / "odometry.tum")
    gt = read_tum(synthetic_recording / "groundtruth.tum")
    assert len(traj) == 40 and traj.cov is not None
    err = between_(gt.poses[39], traj.poses[-1])
    assert np.hypot(err[0], err[1]) < 0.03 and abs(err[2]) < np.radians(0.3), err
    assert traj.cov[-1, 0, 0] + traj.cov[-1, 1, 1] > traj.cov[1, 0, 0] + traj.cov[1, 1, 1]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed_steps"] == 0 and "drift" in summary
    res = CliRunner().invoke(app, ["odometry", str(synthetic_recording), "--out", str(out)])
    assert res.exit_code == 1 and "already exists and is not empty" in res.output


def test_avoid_mask_keeps_keypoints_off_paint(texture):
    """Keypoints never start inside ``avoid`` (e.g. dilated lane paint), and a later call without it
    uses the whole valid region again."""
    avoid = np.zeros(GRID.shape, bool)
    avoid[:, 100:200] = True
    vo = VisualOdometry(OdometryConfig(frontend="lk"), GRID)
    vo.step(render(texture, np.zeros(3)), 0.0, avoid=avoid)
    cols = vo.keyframe_points[:, 0]
    assert len(cols) > 50 and not np.any((cols >= 100) & (cols < 200))
    vo.reset()
    vo.step(render(texture, np.zeros(3)), 0.0)
    cols = vo.keyframe_points[:, 0]
    assert np.sum((cols >= 100) & (cols < 200)) > 20


@pytest.fixture(scope="module")
def sim_oval(tmp_path_factory):
    """120 frames (30 fps) of the simulator's realistic preset on a small oval (10 m straights, 8 m
    radius arcs), starting 3 m before the arc, with a stop line 2 m into it: straight, turning, stopped."""
    from fgloc.sim import simulate
    root = tmp_path_factory.mktemp("oval")
    map_path = oval_map(root / "map", stop_s=12.0)
    return simulate(map_path, root / "rec", conditions="realistic", seed=2, max_frames=120, start_s=7.0,
                    stops=True, progress=False)


def test_simulated_straight_turn_and_stop_recovered(sim_oval):
    """On the simulator's realistic frames (vibration, noise, blur, JPEG): every step succeeds and each
    per-step motion is within 1.2 cm and 0.2 deg of ground truth (measured: 6 mm, 0.1 deg), on
    straight, stopped and turning steps alike; the dead-reckoned end pose is within 3 cm and 0.2 deg."""
    from fgloc.config import PipelineConfig
    from fgloc.formats.recording import read_recording
    from fgloc.odometry import dead_reckon
    rec = read_recording(sim_oval)
    gt = rec.groundtruth.poses
    true_steps = between_(gt[:-1], gt[1:])
    moved = np.hypot(true_steps[:, 0], true_steps[:, 1])
    kinds = {"straight": (np.abs(true_steps[:, 2]) < 5e-4) & (moved > 0.01),
             "turning": np.abs(true_steps[:, 2]) > 1e-3, "stopped": moved < 1e-3}
    assert all(k.sum() >= 3 for k in kinds.values()), {k: int(v.sum()) for k, v in kinds.items()}
    traj, summary = dead_reckon(rec, PipelineConfig(), progress=False)
    assert summary["failed_steps"] == 0
    est_steps = between_(traj.poses[:-1], traj.poses[1:])
    err = est_steps - true_steps
    err[:, 2] = wrap_angle(err[:, 2])
    for kind, sel in kinds.items():
        assert np.abs(err[sel, :2]).max() < 0.012, kind
        assert np.abs(err[sel, 2]).max() < np.radians(0.2), kind
    end = between_(gt[-1], traj.poses[-1])
    assert np.hypot(end[0], end[1]) < 0.03 and abs(end[2]) < np.radians(0.2), end


def test_dead_reckoning_lists_the_frames_it_bridged(sim_oval, tmp_path):
    """Two black frames in the oval clip: VO cannot measure them, the chain carries the motion over them
    at constant velocity, and the summary names exactly those two frames (the mapping graph gives such
    guessed steps their own uncertainty, mapping.odometry_bridge_sigma)."""
    import shutil

    from fgloc.config import PipelineConfig
    from fgloc.formats.recording import read_recording
    from fgloc.odometry import dead_reckon
    root = tmp_path / "rec"
    shutil.copytree(sim_oval, root)
    shutil.copytree(sim_oval.parent / "map", tmp_path / "map")  # recording.yaml: map: ../map/map.yaml
    for i in (50, 51):
        f = root / "frames" / f"{i:06d}.jpg"
        cv2.imwrite(str(f), np.zeros_like(cv2.imread(str(f))))
    traj, summary = dead_reckon(read_recording(root), PipelineConfig(), progress=False)
    assert summary["bridged_frames"] == [50, 51]
    assert summary["failed_steps"] == 2
    _, clean = dead_reckon(read_recording(sim_oval), PipelineConfig(), max_frames=60, progress=False)
    assert clean["bridged_frames"] == []


@pytest.mark.parametrize("error_deg", [0.0, 1.5, -2.0])
def test_keyframe_pitch_measures_a_mounting_error(texture, error_deg):
    """Both frames seen by a camera pitched ``error_deg`` more than its model (a bump moved it), the
    second one with 0.3 deg of vibration on top: the keyframe pitch estimate finds the mounting error
    within 0.2 deg (the per-frame tilt fit alone cannot see it: both frames are bent alike)."""
    cam, d = kart_camera(), np.radians(error_deg)
    delta = np.array([0.6, 0.0, 0.02])
    p0 = np.array([0.0, 0.0, 0.3])
    vo = VisualOdometry(OdometryConfig(frontend="lk"), GRID, cam)
    vo.step(render_tilted(texture, p0, cam, d, 0.0), 0.0)
    s = vo.step(render_tilted(texture, compose(p0, delta), cam, d + np.radians(0.3), 0.0), 0.1)
    assert s.ok, s.status
    assert abs(np.degrees(s.keyframe_pitch) - error_deg) < 0.2, np.degrees(s.keyframe_pitch)
    assert 0 < np.degrees(s.keyframe_pitch_std) < 0.3


def test_keep_out_ignores_a_static_occluder(texture):
    """An occluder standing still in the BEV (a vehicle ahead, moving with us) over most of the view:
    its features read as standing still; with ``keep_out`` of its region as ``avoid`` the motion is right."""
    delta = np.array([0.25, 0.0, 0.0])
    p0 = np.array([0.0, 0.0, 0.3])
    box = np.zeros(GRID.shape, bool)
    box[:220, 40:260] = True
    still = render(texture, np.array([3.0, 2.0, 1.0]))  # the vehicle's textured back, the same in every frame
    frames = []
    for pose in (p0, compose(p0, delta)):
        img = render(texture, pose)
        img[box] = still[box]
        frames.append(img)
    errs = {}
    for avoid in (None, box):
        vo = VisualOdometry(OdometryConfig(frontend="lk"), GRID)
        keep_out = None if avoid is None else vo.keep_out(avoid)
        vo.step(frames[0], 0.0, avoid=keep_out)
        s = vo.step(frames[1], 0.1, avoid=keep_out)
        errs[avoid is not None] = np.abs(s.delta[:2] - delta[:2]).max() if s.ok else np.inf
    assert errs[True] < 0.01 and errs[False] > 0.1, errs
    grown = vo.keep_out(box)
    assert grown[box].all() and grown.sum() > box.sum()


def test_dead_reckoning_retimes_stale_frames_after_a_stall(sim_oval, tmp_path):
    """A stream that stalls the way the Duckietown camera did: after frame 9 the stamps jump 0.9 s, the
    next three frames (source 10-12) were taken before the stall and arrive stale, then source frame 40
    brings the 0.9 s of motion under a 10 ms stamp step. With ``monitor.stale_frames`` the three are
    re-timed to within 5 ms of when they were taken and every other frame keeps its stamp; off, nothing
    is re-timed. (The thumbnail change of the jump here is 2.2x a frame's; at 18 frames of motion it is
    1.96x, under ``monitor.stale_change_factor``: noisy frames saturate the measure, see fgloc.stamps.)"""
    import shutil

    from fgloc.config import PipelineConfig
    from fgloc.formats.recording import read_recording
    from fgloc.odometry import dead_reckon
    src = read_recording(sim_oval)
    order = list(range(0, 13)) + list(range(40, 80))
    t = np.array([src.timestamps[i] for i in order])
    t[10:13] = src.timestamps[40] - np.array([0.03, 0.02, 0.01])  # stale: stamped on arrival, after the stall
    root = tmp_path / "rec"
    shutil.copytree(sim_oval, root, ignore=shutil.ignore_patterns("frames", "timestamps.csv"))
    shutil.copytree(sim_oval.parent / "map", tmp_path / "map")
    (root / "frames").mkdir()
    for k, i in enumerate(order):
        shutil.copy(sim_oval / "frames" / f"{i:06d}.jpg", root / "frames" / f"{k:06d}.jpg")
    (root / "timestamps.csv").write_text("frame,t\n" + "".join(f"{k},{x:.6f}\n" for k, x in enumerate(t)))
    rec = read_recording(root)
    on = PipelineConfig().model_copy(update={"monitor": PipelineConfig().monitor.model_copy(
        update={"stale_frames": True})})
    traj, summary = dead_reckon(rec, on, progress=False)
    assert summary["stale_frames"] == [10, 11, 12]
    assert summary["frame_index"] == list(range(len(order)))
    assert np.abs(traj.t[10:13] - src.timestamps[10:13]).max() < 0.005
    assert np.array_equal(traj.t[:10], t[:10]) and np.array_equal(traj.t[13:], t[13:])
    off, summary_off = dead_reckon(rec, PipelineConfig(), progress=False)
    assert summary_off["stale_frames"] == [] and np.array_equal(off.t, t)
