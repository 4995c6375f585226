"""Simulator (issue 3): rendering geometry against the camera model, motion, texture, recordings."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import oval_map, oval_track

from fgloc.camera import ground_from_image, horizon_row, project_vehicle_points
from fgloc.formats.camera import CameraModel, Extrinsics
from fgloc.formats.maps import Route, read_map
from fgloc.formats.recording import read_recording
from fgloc.geometry import transform_points, wrap_angle
from fgloc.results import ResultsExistError
from fgloc.sim import clear_world_cache, simulate
from fgloc.sim.conditions import get_conditions
from fgloc.sim.imprecise import MapPerturbation
from fgloc.sim.motion import MotionConfig, drive
from fgloc.sim.render import Renderer
from fgloc.sim.simulate import load_camera, wheel_odometry
from fgloc.sim.world import World, build_pyramid

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "maps" / "rdw-practice"
CHECKER = REPO.parent / "shared" / "tools" / "check_recording.py"
K = np.array([[350.0, 0, 320], [0, 350, 240], [0, 0, 1]])

cv2.setNumThreads(1)



@pytest.fixture(scope="module")
def oval(tmp_path_factory) -> Path:
    return oval_map(tmp_path_factory.mktemp("oval") / "map")


def dot_world(dots_xy, res: float = 0.01, half: float = 10.0, sigma_m: float = 0.02) -> World:
    """A uniform grey (60) world around the origin with Gaussian paint dots (peak +160) at ``dots_xy``."""
    n = round(2 * half / res)
    img = np.full((n, n), 60.0)
    r = int(5 * sigma_m / res)
    for x, y in np.atleast_2d(dots_xy):
        cx, cy = (x + half) / res - 0.5, n - (y + half) / res - 0.5
        c0, r0 = int(cx) - r, int(cy) - r
        rows, cols = np.mgrid[r0:r0 + 2 * r + 1, c0:c0 + 2 * r + 1]
        img[r0:r0 + 2 * r + 1, c0:c0 + 2 * r + 1] += 160.0 * np.exp(
            -((cols - cx) ** 2 + (rows - cy) ** 2) / (2 * (sigma_m / res) ** 2))
    bgr = np.repeat(np.clip(np.round(img), 0, 255).astype(np.uint8)[..., None], 3, axis=2)
    return World(build_pyramid(bgr), res, (-half, -half), np.ones((n, n), bool))


def dot_centroid(frame: np.ndarray, uv, radius: int = 12) -> np.ndarray:
    """Brightness-weighted centroid (u, v) of the dot above the grey 60 near pixel ``uv``."""
    u0, v0 = round(uv[0]), round(uv[1])
    win = (frame[v0 - radius:v0 + radius + 1, u0 - radius:u0 + radius + 1, 1].astype(float) - 60.0).clip(0)
    assert win.sum() > 100, f"no dot near ({uv[0]:.1f}, {uv[1]:.1f})"
    vv, uu = np.mgrid[v0 - radius:v0 + radius + 1, u0 - radius:u0 + radius + 1]
    return np.array([(uu * win).sum(), (vv * win).sum()]) / win.sum()


MOUNTS = [
    CameraModel(640, 480, K, np.array([-0.05, 0.01, 0.0, 0.0, 0.0]), Extrinsics(0.5, 0.0, 1.2, 0.0, 0.40, 0.0)),
    CameraModel(640, 480, K, np.array([-0.12, 0.03, 0.002, -0.001, 0.0]), Extrinsics(0.3, 0.15, 1.0, 0.06, 0.30, 0.10)),
    CameraModel(800, 600, np.array([[500.0, 0, 410], [0, 505, 290], [0, 0, 1]]), np.zeros(0),
                Extrinsics(0.8, -0.1, 1.5, -0.05, 0.50, -0.12)),
]
POSES = [np.array([0.0, 0.0, 0.0]), np.array([7.2, -6.7, 2.1]), np.array([-6.0, 7.0, -0.7])]
DOTS_VEHICLE = np.array([[2.6, 0.3], [3.5, -0.9], [4.5, 0.6], [6.0, -0.2]])


@pytest.mark.parametrize("m", range(len(MOUNTS)))
def test_painted_point_appears_where_the_camera_model_projects_it(m):
    cam = MOUNTS[m]
    renderer = Renderer(cam, dot_world(np.zeros((0, 2))))
    uv = project_vehicle_points(cam, np.c_[DOTS_VEHICLE, np.zeros(len(DOTS_VEHICLE))])[0]
    assert np.all((uv > 20) & (uv < [cam.width - 20, cam.height - 20]))
    errors = []
    for pose in POSES:
        frame = renderer.with_world(dot_world(transform_points(pose, DOTS_VEHICLE))).render(pose)
        errors += [np.linalg.norm(dot_centroid(frame, p) - p) for p in uv]
    assert max(errors) < 0.15, f"centroid vs projection: max {max(errors):.3f} px"


def test_body_pitch_equals_a_pitched_mounting():
    """Vibration is a rigid body rotation about the rear axle: a body pitch of 0.02 rad renders as the
    camera mounted 0.02 rad further down at its rotated position."""
    cam = MOUNTS[0]
    e, d = cam.extrinsics, 0.02
    x, z = np.cos(d) * e.x + np.sin(d) * e.z, -np.sin(d) * e.x + np.cos(d) * e.z
    pitched = cam.with_extrinsics(x=x, z=z, pitch=e.pitch + d)
    dv = np.array([[3.0, 0.4, 0.0]])
    frame = Renderer(cam, dot_world(dv[:, :2])).render(np.zeros(3), pitch=d)
    uv = project_vehicle_points(pitched, dv)[0][0]
    uv_nominal = project_vehicle_points(cam, dv)[0][0]
    assert abs(uv[1] - uv_nominal[1]) > 5.0  # the pitch moves the dot by several pixels ...
    assert np.linalg.norm(dot_centroid(frame, uv) - uv) < 0.15  # ... to where the pitched camera puts it


def _distance_to_polyline(p: np.ndarray, line: np.ndarray) -> np.ndarray:
    line = line[np.r_[True, np.linalg.norm(np.diff(line, axis=0), axis=1) > 1e-9]]
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(((p[:, None] - a[None]) * ab[None]).sum(-1) / (ab ** 2).sum(-1)[None], 0, 1)
    return np.linalg.norm(p[:, None] - (a[None] + t[..., None] * ab[None]), axis=-1).min(1)


def _routes():
    routes = [("oval", oval_map_route())]
    if (SHIPPED / "map.yaml").is_file():
        routes += [(n, r) for n, r in read_map(SHIPPED).routes.items()]
    return routes


def oval_map_route() -> Route:
    return oval_track().routes["lap"]


@pytest.mark.parametrize("name, route", _routes(), ids=lambda x: x if isinstance(x, str) else "")
def test_drive_follows_the_lane_with_consistent_heading(name, route):
    cfg = MotionConfig()
    d = drive(route, 30.0, 1.0, np.random.default_rng(1), cfg=cfg)
    pts = np.vstack([route.points, route.points[:1]])
    dist = _distance_to_polyline(d.poses[:, :2], pts)
    assert dist.max() <= cfg.weave_m + 0.06, f"{name}: {dist.max():.3f} m from the lane centre"
    assert dist.max() > 0.1, f"{name}: no weaving ({dist.max():.3f} m)"
    # rear-axle reference point: the chord between frames points along the mean heading
    step = np.diff(d.poses[:, :2], axis=0)
    moving = np.linalg.norm(step, axis=1) > 0.02
    chord = np.arctan2(step[:, 1], step[:, 0])
    mean_yaw = d.poses[:-1, 2] + 0.5 * wrap_angle(np.diff(d.poses[:, 2]))
    assert np.abs(wrap_angle(chord - mean_yaw))[moving].max() < 2e-3
    # speed: 4-6 m/s cruise, slower in curves (lateral acceleration <= limit + tolerance)
    assert d.v.max() <= cfg.v_straight[1] + 1e-9 and np.percentile(d.v, 90) > 4.0
    assert np.abs(d.v * d.omega).max() < cfg.lat_accel + 0.5
    np.testing.assert_allclose(np.diff(d.t), 1 / 30.0, atol=1e-9)
    assert d.s[-1] == pytest.approx(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum(), abs=6.0)


def test_stops_at_stop_lines():
    d = drive(oval_map_route(), 30.0, 1.0, np.random.default_rng(0), stops=True)
    still = d.v == 0
    assert still.sum() / 30.0 == pytest.approx(MotionConfig().stop_dwell_s, abs=0.1)
    # standing with the rear axle stop_before_m before the line at s = 5 m
    assert d.s[still].mean() == pytest.approx(5.0 - MotionConfig().stop_before_m, abs=0.1)


def test_far_rows_do_not_shimmer():
    """Fine texture seen far away: with the mip levels and sub-rows, moving 1 cm changes far rows far
    less than with plain single-sample rendering (aliasing makes far texture flicker)."""
    rng = np.random.default_rng(3)
    noise = rng.integers(0, 256, (1500, 1500), dtype=np.uint8)
    world = World(build_pyramid(np.repeat(noise[..., None], 3, axis=2)), 0.02, (-15.0, -15.0),
                  np.ones((1500, 1500), bool))
    cam = load_camera(None)
    flicker = {}
    for aa in (True, False):
        r = Renderer(cam, world, antialias=aa)
        a = r.render(np.array([-12.0, 0.0, 0.0])).astype(float)
        b = r.render(np.array([-11.99, 0.0, 0.0])).astype(float)
        rows = slice(105, 170)  # ground 8-25 m ahead
        flicker[aa] = np.abs(a[rows] - b[rows]).mean()
    assert flicker[True] < 0.3 * flicker[False], flicker


def test_recording_has_texture_and_exact_ground_truth(oval, tmp_path):
    out = simulate(oval, tmp_path / "rec", conditions="ideal", max_frames=12, seed=4, progress=False)
    rec = read_recording(out)
    assert len(rec) == 12 and rec.groundtruth is not None and len(rec.groundtruth) == 12
    np.testing.assert_allclose(rec.start_pose, rec.groundtruth.poses[0], atol=1e-6)
    assert rec.odometry.shape == (12, 3) and rec.map_path == oval.resolve()
    frame = rec[6].image
    cam = rec.camera
    # road pixels of the frame: ground points (by the camera model) that are asphalt in the map
    G = ground_from_image(cam)
    vv, uu = np.mgrid[0:cam.height, 0:cam.width]
    p = np.stack([uu, vv, np.ones_like(uu)], -1).reshape(-1, 3) @ G.T
    xy = p[:, :2] / p[:, 2:3]
    ahead = (vv.ravel() > horizon_row(cam) + 10) & (xy[:, 0] > 1.5) & (xy[:, 0] < 8.0)
    m = read_map(oval)
    cr = np.round(m.world_to_pixel(transform_points(rec.groundtruth.poses[6], xy))).astype(int)
    inside = (cr[:, 0] >= 0) & (cr[:, 0] < m.width) & (cr[:, 1] >= 0) & (cr[:, 1] < m.height)
    road = np.zeros(len(xy), bool)
    road[inside] = m.road[cr[inside, 1], cr[inside, 0]] > 200
    mask = ((road & ahead).reshape(cam.height, cam.width) * 255).astype(np.uint8)
    mask = cv2.erode(mask, np.ones((7, 7), np.uint8)) & ~cv2.dilate(
        (cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) > 150).astype(np.uint8) * 255, np.ones((9, 9), np.uint8))
    kps = cv2.FastFeatureDetector_create(threshold=15).detect(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY), mask)
    density = len(kps) / (mask > 0).sum() * 1e4
    assert density > 100.0, f"{len(kps)} FAST corners on {(mask > 0).sum()} road pixels"


def test_deterministic_per_seed(oval, tmp_path):
    a = simulate(oval, tmp_path / "a", conditions="realistic", max_frames=4, seed=7, progress=False)
    clear_world_cache()  # the world texture itself must come out the same, not only be reused
    b = simulate(oval, tmp_path / "b", conditions="realistic", max_frames=4, seed=7, progress=False)
    c = simulate(oval, tmp_path / "c", conditions="realistic", max_frames=4, seed=8, progress=False)
    fa, fb, fc = (sorted((p / "frames").iterdir()) for p in (a, b, c))
    assert [f.read_bytes() for f in fa] == [f.read_bytes() for f in fb]
    assert (a / "groundtruth.tum").read_text() == (b / "groundtruth.tum").read_text()
    assert fa[-1].read_bytes() != fc[-1].read_bytes()
    assert fa[0].suffix == ".jpg"  # realistic frames are JPEG-compressed


def test_refuses_non_empty_output_and_bad_names(oval, tmp_path):
    out = tmp_path / "rec"
    simulate(oval, out, conditions="ideal", max_frames=3, progress=False)
    with pytest.raises(ResultsExistError, match="--overwrite"):
        simulate(oval, out, conditions="ideal", max_frames=3, progress=False)
    simulate(oval, out, conditions="ideal", max_frames=2, overwrite=True, progress=False)
    assert len(read_recording(out)) == 2  # no stale frames of the first run
    with pytest.raises(ValueError, match=r"no route 'nope'; routes are \['lap'\]"):
        simulate(oval, tmp_path / "x", route="nope", progress=False)
    with pytest.raises(ValueError, match="unknown conditions preset 'foggy'"):
        simulate(oval, tmp_path / "y", conditions="foggy", progress=False)


def test_imprecise_map_is_displaced_as_recorded(oval, tmp_path):
    out = simulate(oval, tmp_path / "rec", conditions="ideal", imprecise_map=True, max_frames=3, progress=False)
    rec = read_recording(out)
    assert rec.map_path == (out / "map").resolve()
    import yaml
    info = yaml.safe_load((out / "recording.yaml").read_text())["map_perturbation"]
    assert 0.005 < info["displacement_rms_m"] < 0.1
    true, moved = read_map(oval), rec.load_map()
    # routes moved point by point by D(p)
    pert = MapPerturbation(tuple(info["offset_m"]), info["warp_m"], info["warp_wavelength_m"],
                           tuple(info["warp_directions_rad"]), tuple(info["warp_phases_rad"]))
    np.testing.assert_allclose(moved.routes["lap"].points, pert.apply(true.routes["lap"].points), atol=2e-4)
    # the raster moved with them: paint at p went to p + D(p), its density scaled by the area change
    a, b = true.image.astype(float), moved.image.astype(float)
    cr = np.stack(np.meshgrid(np.arange(true.width), np.arange(true.height)), -1).astype(float)
    d = pert.displacement(true.pixel_to_world(cr)) / true.resolution * np.array([1.0, -1.0])  # texels
    area = (1 + np.gradient(d[..., 0], axis=1) + np.gradient(d[..., 1], axis=0)) * a
    expect = ((cr + d) * area[..., None]).sum((0, 1)) / area.sum()
    got = (cr * b[..., None]).sum((0, 1)) / b.sum()
    assert np.linalg.norm(expect - (cr * a[..., None]).sum((0, 1)) / a.sum()) > 0.5  # it did move
    np.testing.assert_allclose(got, expect, atol=0.05)


@pytest.mark.skipif(not (SHIPPED / "map.yaml").is_file(), reason="shipped map maps/rdw-practice absent")
@pytest.mark.skipif(not CHECKER.is_file(), reason=f"independent checker {CHECKER} absent")
def test_shipped_map_clip_passes_the_independent_checker(tmp_path):
    out = simulate(SHIPPED, tmp_path / "clip", conditions="realistic", route="lap-right", start_s=130.0,
                   max_frames=90, progress=False)
    r = subprocess.run([sys.executable, str(CHECKER), str(out)], capture_output=True, text=True, check=False)
    assert r.returncode == 0 and "FAIL" not in r.stdout, r.stdout + r.stderr


def test_wheel_odometry_noise_matches_the_preset():
    d = drive(oval_map_route(), 30.0, 3.0, np.random.default_rng(2))
    cond = get_conditions("hard")
    odo = wheel_odometry(d, cond, np.random.default_rng(5))
    np.testing.assert_array_equal(odo[:, 0], d.t)
    scale = np.median(odo[:, 1] / d.v)
    assert abs(scale - 1) < 4 * cond.odo_speed_scale
    assert np.std(odo[:, 1] - scale * d.v) == pytest.approx(cond.odo_speed_sigma, rel=0.1)
    assert np.std(odo[:, 2] - d.omega) == pytest.approx(cond.odo_yaw_rate_sigma, rel=0.1)
    exact = wheel_odometry(d, get_conditions("ideal"), np.random.default_rng(5))
    np.testing.assert_allclose(exact[:, 1:], np.c_[d.v, d.omega], atol=1e-12)
