"""Particle-filter front end: map views, batched HOG, similarities and the filter on a synthetic track.

The track is a stadium (two 20 m straights, two curves) with a solid line each side, a dashed centre
line and two stop lines across the right lane of the bottom straight only; observations are the
filter's own full-resolution views at the true pose with 10 % pixel dropout, cut to what the simulated
kart camera (configs/cameras/kart-sim.yaml) sees.
"""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from fgloc.bev import BevGrid, BevWarper
from fgloc.config import ParticleConfig
from fgloc.formats.camera import read_camera
from fgloc.formats.maps import LaneMap, Route
from fgloc.geometry import between, compose
from fgloc.pf.filter import ParticleFilter, systematic_resample, two_modes, vehicle_sigmas
from fgloc.pf.hog import HogParams, hog
from fgloc.pf.similarity import ChamferSimilarity, HogSimilarity
from fgloc.pf.views import MapViews

GRID = BevGrid()
CX, CY, HALF, R = 22.0, 13.0, 10.0, 8.0


def stadium(radius: float, n: int) -> np.ndarray:
    """Closed counter-clockwise stadium curve around (CX, CY), straights along x: (n, 2) metres."""
    L = 2 * HALF
    s = np.linspace(0, 2 * L + 2 * np.pi * radius, n, endpoint=False)
    a1 = -np.pi / 2 + (s - L) / radius
    a2 = np.pi / 2 + (s - 2 * L - np.pi * radius) / radius
    x = np.select([s < L, s < L + np.pi * radius, s < 2 * L + np.pi * radius],
                  [CX - HALF + s, CX + HALF + radius * np.cos(a1), CX + HALF - (s - L - np.pi * radius)],
                  CX - HALF + radius * np.cos(a2))
    y = np.select([s < L, s < L + np.pi * radius, s < 2 * L + np.pi * radius],
                  [CY - radius + 0 * s, CY + radius * np.sin(a1), CY + radius + 0 * s], CY + radius * np.sin(a2))
    return np.column_stack([x, y])


def make_track() -> LaneMap:
    res = 0.02
    img = np.zeros((int(26 / res), int(44 / res)), np.uint8)
    m = LaneMap(img, res, (0.0, 0.0))

    def draw(pts, closed=True, dashed=False, width=0.08):
        px = np.round(m.world_to_pixel(pts) * 16).astype(np.int32)
        th = int(round(width / res))
        if dashed:
            for i in range(0, len(px) - 1, 16):  # 0.9 m dashes, 1.8 m period
                cv2.polylines(img, [px[i:i + 9]], False, 255, th, cv2.LINE_AA, shift=4)
        else:
            cv2.polylines(img, [px], closed, 255, th, cv2.LINE_AA, shift=4)

    draw(stadium(R + 3.0, 800))
    draw(stadium(R - 3.0, 800))
    draw(stadium(R, 800), dashed=True)
    for x in (16.0, 27.0):
        draw(np.array([[x, CY - R - 3.0], [x, CY - R]]), closed=False, width=0.3)
    m.routes = {"lap": Route("lap", stadium(R + 1.5, 400), True)}
    return m


@pytest.fixture(scope="module")
def track() -> LaneMap:
    return make_track()


def camera_valid() -> np.ndarray:
    from conftest import REPO
    return BevWarper(read_camera(REPO / "configs" / "cameras" / "kart-sim.yaml"), GRID).valid


@pytest.fixture(scope="module")
def valid() -> np.ndarray:
    return camera_valid()


def drive(route: np.ndarray, n: int, s0: float, v: float = 3.0, dt: float = 1 / 30) -> np.ndarray:
    """Poses (n, 3) driving along the closed polyline ``route`` at ``v`` from arc length ``s0``."""
    seg = np.diff(np.vstack([route, route[:1]]), axis=0)
    L = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0], np.cumsum(L)])
    s = (s0 + np.arange(n) * v * dt) % cum[-1]
    k = np.searchsorted(cum, s, side="right") - 1
    xy = route[k] + seg[k] * ((s - cum[k]) / L[k])[:, None]
    return np.column_stack([xy, np.arctan2(seg[k, 1], seg[k, 0])])


_FULL: dict[int, MapViews] = {}


def observe(track, pose, valid, rng, dropout=0.1) -> np.ndarray:
    """The map at full BEV resolution seen from ``pose``, thresholded, with pixel dropout."""
    full = _FULL.setdefault(id(track), MapViews(track, GRID))
    view = full.render(np.asarray(pose)[None])[0]
    mask = (view > 0.5) & (rng.random(view.shape) > dropout) & valid
    return mask.astype(np.uint8) * 255


# the paper's HOG similarity on small views (fast tests), without the observed-paint term (measured with the
# chamfer only); the chamfer default runs in the PF + Kalman test
FAST = {"similarity": "hog-l2", "view_shape": (32, 64), "hog_cell": 4, "n_init": 1000, "n_particles": 150,
        "observed_weight": 0.0}


# -- views ----------------------------------------------------------------------------------------------
def test_views_match_a_per_pose_reference_render(track, valid):
    rng = np.random.default_rng(0)
    poses = np.column_stack([rng.uniform(12, 32, 5), rng.uniform(2, 8, 5), rng.uniform(-np.pi, np.pi, 5)])
    views = MapViews(track, GRID, (40, 80), valid)
    got = views.render(poses)
    assert got.shape == (5, 40, 80)
    # reference: each view pixel centre -> vehicle -> map -> bilinear lookup, one pose and pixel at a time
    step_x, step_y = (GRID.x_max - GRID.x_min) / 40, 2 * GRID.y_max / 80
    img = views.raster.astype(float) / 255.0
    for n, (px, py, yaw) in enumerate(poses):
        for i, j in [(0, 0), (5, 17), (20, 40), (39, 79), (33, 2)]:
            x, y = GRID.x_max - (i + 0.5) * step_x, GRID.y_max - (j + 0.5) * step_y
            wx, wy = px + np.cos(yaw) * x - np.sin(yaw) * y, py + np.sin(yaw) * x + np.cos(yaw) * y
            c, r = (views.raster_from_world @ [wx, wy, 1.0])[:2]
            c0, r0 = int(np.floor(c)), int(np.floor(r))
            fc, fr = c - c0, r - r0
            ref = ((1 - fr) * ((1 - fc) * img[r0, c0] + fc * img[r0, c0 + 1])
                   + fr * ((1 - fc) * img[r0 + 1, c0] + fc * img[r0 + 1, c0 + 1]))
            ref *= views.valid[i, j]
            assert got[n, i, j] == pytest.approx(ref, abs=0.01)  # remap's 5-bit sub-pixel weights


def test_view_at_the_true_pose_matches_the_observation(track, valid):
    pose = drive(track.routes["lap"].points, 1, s0=4.0)[0]
    views = MapViews(track, GRID, (64, 128), valid, blur_m=0.05)
    obs = views.observe(observe(track, pose, valid, np.random.default_rng(0), dropout=0.0))
    v = views.render(pose[None])[0]
    # same low-pass on both sides: they agree to a few per cent of full scale, painted pixels exist
    assert obs.max() > 0.3
    assert np.abs(obs - v).mean() < 0.01
    assert np.corrcoef(obs.ravel(), v.ravel())[0, 1] > 0.97


def test_observe_matches_a_full_size_blur_of_the_mask(track, valid):
    # observe() area-shrinks before it blurs (cheaper): same result as blurring at full size, within
    # 1 % of full scale away from the BEV's border (where the blur's border rule differs)
    pose = drive(track.routes["lap"].points, 1, s0=4.0)[0]
    views = MapViews(track, GRID, (32, 64), valid, blur_m=0.05)  # sigma 4.5 BEV px: shrunk by 2 first
    mask = observe(track, pose, valid, np.random.default_rng(0), dropout=0.1)
    m = cv2.GaussianBlur(mask.astype(np.float32) / 255.0, (0, 0), views.sigma_m / GRID.resolution)
    ref = cv2.resize(m, (64, 32), interpolation=cv2.INTER_LINEAR) * views.valid
    got = views.observe(mask)
    assert ref.max() > 0.3
    assert np.abs(got - ref)[2:-2, 2:-2].max() < 0.01 * ref.max() + 1e-3


# -- HOG --------------------------------------------------------------------------------------------------
def reference_hog(img: np.ndarray, p: HogParams) -> np.ndarray:
    """Straightforward HOG: loops over cells and blocks (the textbook description)."""
    img = img.astype(np.float64)
    gx = np.zeros_like(img)
    gy = np.zeros_like(img)
    gx[:, 1:-1] = img[:, 2:] - img[:, :-2]
    gy[1:-1, :] = img[2:, :] - img[:-2, :]
    mag = np.hypot(gx, gy)
    ang = np.rad2deg(np.arctan2(gy, gx)) % 180.0
    cy, cx = img.shape[0] // p.cell, img.shape[1] // p.cell
    nb = p.orientations
    cells = np.zeros((cy, cx, nb))
    for r in range(cy * p.cell):
        for c in range(cx * p.cell):
            t = ang[r, c] / (180.0 / nb) - 0.5
            lo = int(np.floor(t))
            f = t - lo
            cells[r // p.cell, c // p.cell, lo % nb] += mag[r, c] * (1 - f)
            cells[r // p.cell, c // p.cell, (lo + 1) % nb] += mag[r, c] * f
    out = []
    for i in range(cy - p.block + 1):
        for j in range(cx - p.block + 1):
            v = cells[i:i + p.block, j:j + p.block].ravel()
            v = v / np.sqrt(np.sum(v ** 2) + p.eps ** 2)
            v = np.minimum(v, p.clip)
            out.append(v / np.sqrt(np.sum(v ** 2) + p.eps ** 2))
    return np.concatenate(out)


def test_hog_matches_reference_on_one_image_and_within_a_stack():
    rng = np.random.default_rng(3)
    img = cv2.GaussianBlur(rng.random((64, 40)).astype(np.float32), (0, 0), 2.0)
    cv2.line(img, (3, 60), (35, 5), 1.0, 2, cv2.LINE_AA)
    p = HogParams(cell=8, block=2, orientations=9)
    ref = reference_hog(img, p)
    got = hog(img, p)[0]
    assert got.shape == ref.shape == (p.length(img.shape),) == (7 * 4 * 36,)
    # cv2.cartToPolar's angle is good to about 0.3 degrees: descriptors agree to 1e-2
    assert np.abs(got - ref).max() < 1e-2
    assert np.abs(got - ref).mean() < 1e-3
    # batching: the same image inside a stack (neighbours differ) gives the same descriptor
    stack = np.stack([rng.random((64, 40)).astype(np.float32), img, np.ones((64, 40), np.float32)])
    assert np.abs(hog(stack, p)[1] - got).max() < 1e-6


def test_hog_is_orientation_selective():
    img = np.zeros((32, 32), np.float32)
    img[:, 16:] = 1.0  # a vertical edge: horizontal gradient, 0 degrees -> bins 0 and 8 share it
    cells = hog(img, HogParams(cell=8, block=1, orientations=9)).reshape(4, 4, 9)
    assert cells[:, 1:3, 0].sum() + cells[:, 1:3, 8].sum() == pytest.approx(cells[:, 1:3].sum(), rel=1e-5)


# -- similarity ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("sim", [HogSimilarity(HogParams(cell=8), "l2"), HogSimilarity(HogParams(cell=8), "chi2"),
                                 ChamferSimilarity(pixel_m=6 / 128)])
def test_distance_grows_with_pose_error(track, valid, sim):
    rng = np.random.default_rng(1)
    pose = drive(track.routes["lap"].points, 1, s0=2.0)[0]
    views = MapViews(track, GRID, (64, 128), valid, blur_m=0.05)
    state = sim.prepare(views.observe(observe(track, pose, valid, rng)))
    offsets = np.array([[0, 0, 0], [0, 0.15, 0], [0, 0.5, 0], [0, 0, 0.1]])
    d = sim.distance(state, views.render(pose + offsets))
    assert d[0] < 0.6 * min(d[1:])  # the true pose is clearly best...
    assert d[1] < d[2]              # ...and 15 cm off is better than 50 cm off


# -- filter -------------------------------------------------------------------------------------------------
def run_drive(pf, track, truth, valid, rng, odo_sigma=(0.02, 0.01, 0.005), skip=None, dt=None):
    """Predict with noisy exact odometry, update with the observation; per-frame (error in the true
    vehicle frame (3,), estimate). ``skip``: frames whose mask is blank (no paint); ``dt``: passed to
    predict (the frame interval, s)."""
    odo_sigma = np.asarray(odo_sigma)
    out = []
    for k in range(len(truth)):
        if k:
            d = between(truth[k - 1], truth[k]) + rng.standard_normal(3) * odo_sigma
            pf.predict(d, np.diag(odo_sigma ** 2), dt=dt)
        mask = np.zeros(GRID.shape, np.uint8) if skip is not None and skip[k] else observe(track, truth[k], valid, rng)
        est = pf.update(mask, valid)
        out.append((between(truth[k], est.pose), est))
    return out


def test_filter_converges_from_start_sigma_and_tracks_a_drive(track, valid):
    rng = np.random.default_rng(0)
    truth = drive(track.routes["lap"].points, 150, s0=30.0)  # 15 m: straight into the curve
    pf = ParticleFilter(ParticleConfig(**FAST), track, GRID, seed=0, valid=valid)
    start = truth[0] + np.array([0.3, -0.3, 0.05])
    pf.init(start, [0.5, 0.5, 0.1])
    res = run_drive(pf, track, truth, valid, rng)
    err = np.array([e for e, _ in res])
    assert len(pf.poses) == 150  # the dense start cloud was cut down to n_particles
    assert np.abs(err[10:, 1]).max() < 0.10      # lateral within 10 cm from frame 10 on
    assert np.abs(err[10:, 1]).mean() < 0.03     # lateral MAE under 3 cm
    assert np.abs(err[10:, 2]).mean() < 0.01     # heading MAE under 0.01 rad
    assert np.abs(err[10:, 0]).mean() < 0.15     # longitudinal MAE under 15 cm
    assert not any(est.multimodal for _, est in res[10:])
    assert res[-1][1].sigma_vehicle[1] < 0.1
    assert all(est.settled for _, est in res[10:])  # tracking: every estimate is worth fusing


def test_a_wide_cloud_is_not_settled(track, valid):
    # the Localizer fuses only settled clouds: not dense (start, gap, recovery not yet converged) and
    # narrower than fuse_max_spread_m; a wider cloud's mean can sit between look-alike places
    rng = np.random.default_rng(3)
    pose = drive(track.routes["lap"].points, 1, s0=30.0)[0]
    mask = observe(track, pose, valid, rng)
    cfg = {**FAST, "n_init": 150, "temperature": 10.0}  # flat weights: the update leaves the spread as it is
    for sigma, settled in ((0.05, True), (1.0, False)):
        pf = ParticleFilter(ParticleConfig(**cfg), track, GRID, seed=0, valid=valid)
        pf.init(pose, [sigma, sigma, 0.01])
        est = pf.update(mask, valid)
        spread = np.sqrt(np.trace(est.cov[:2, :2]))
        assert est.updated and est.settled is settled and bool(spread < pf.cfg.fuse_max_spread_m) is settled


def test_no_paint_frames_skip_the_update_and_the_cloud_spreads(track, valid):
    rng = np.random.default_rng(2)
    truth = drive(track.routes["lap"].points, 90, s0=30.0)
    skip = np.zeros(90, bool)
    skip[40:80] = True
    pf = ParticleFilter(ParticleConfig(**FAST), track, GRID, seed=1, valid=valid)
    pf.init(truth[0], [0.2, 0.2, 0.05])
    res = run_drive(pf, track, truth, valid, rng, skip=skip)
    assert all(not est.updated and np.isnan(est.best_score) for _, est in res[40:80])
    assert all(est.updated for _, est in res[:40])
    def spread(k):
        return np.linalg.norm(res[k][1].sigma_vehicle[:2])
    assert spread(79) > 2.0 * spread(39)        # spread grows without updates (measured about x3)
    assert np.linalg.norm(res[-1][0][:2]) < 0.2  # and the filter recovers when paint returns


def test_kidnapped_vehicle_recovers_within_20_m(track, valid):
    """3 s of frames dropped (9 m of driving, from the left curve to the bottom straight) and the filter
    not told (predict without dt): the cloud is left behind, the match collapses, a challenger cloud
    spread along the route wins and is adopted; back within 0.5 m once the track tells positions apart
    (the stop line; a constant-radius curve cannot)."""
    rng = np.random.default_rng(4)
    truth = drive(track.routes["lap"].points, 350, s0=80.0)
    pf = ParticleFilter(ParticleConfig(**FAST), track, GRID, seed=3, valid=valid)
    pf.init(truth[0], [0.2, 0.2, 0.05])
    run_drive(pf, track, truth[:40], valid, rng)
    res = run_drive(pf, track, truth[130:], valid, rng)  # frames 40..129 never arrive
    err = np.array([np.linalg.norm(e[:2]) for e, _ in res])
    assert err[0] > 5.0                       # really kidnapped
    assert pf.n_recoveries == 1 and pf.n_challenges == 1
    back = int(np.argmax(err < 0.5))
    assert err[back] < 0.5 and back <= 120    # back within 0.5 m within 120 updates = 12 m (measured 67)
    assert np.all(err[back + 10:] < 0.5)      # and stays there


def test_a_short_stretch_of_wrong_masks_does_not_throw_the_track_away(track, valid):
    """20 updates (0.7 s) on the top straight whose masks show the right curve start a challenger cloud
    (which finds the curve); it is not adopted (the masks are right again before it has matched better for
    recovery_confirm updates) and the tracked cloud carries on."""
    rng = np.random.default_rng(6)
    truth = drive(track.routes["lap"].points, 100, s0=60.0)  # the top straight
    elsewhere = drive(track.routes["lap"].points, 20, s0=30.0)  # the right curve
    pf = ParticleFilter(ParticleConfig(**FAST), track, GRID, seed=2, valid=valid)
    pf.init(truth[0], [0.2, 0.2, 0.05])
    out = []
    for k in range(100):
        if k:
            pf.predict(between(truth[k - 1], truth[k]) + rng.standard_normal(3) * [0.02, 0.01, 0.005],
                       np.diag([0.02, 0.01, 0.005]) ** 2, dt=1 / 30)
        wrong = 30 <= k < 50
        est = pf.update(observe(track, elsewhere[k - 30] if wrong else truth[k], valid, rng), valid)
        out.append(np.linalg.norm(between(truth[k], est.pose)[:2]))
    assert pf.n_challenges == 1 and pf.n_recoveries == 0
    assert max(out[75:]) < 0.3  # measured 0.13
    assert pf._challenger is None  # dropped once the tracked cloud matched again


def test_advance_moves_poses_along_the_route_keeping_offsets(track):
    route = track.routes["lap"].points
    rng = np.random.default_rng(7)
    a = drive(route, 1, s0=10.0)[0]        # on the bottom straight
    b = drive(route, 1, s0=30.0)[0]        # 20 m on: through the curve, 20 cm left and 0.05 rad off the route
    off = np.array([0.0, 0.2, 0.05])
    got = ParticleFilter(ParticleConfig(n_init=10), track, GRID)._track.advance(
        compose(a, off)[None], np.array([20.0]), rng)[0]
    want = compose(b, off)
    assert np.linalg.norm(got[:2] - want[:2]) < 0.02 and abs(got[2] - want[2]) < 1e-6
    # a pose heading against the route (no segment within 1 rad) moves straight ahead
    back = a + [0.0, 0.0, np.pi]
    got = ParticleFilter(ParticleConfig(n_init=10), track, GRID)._track.advance(back[None], np.array([2.0]), rng)[0]
    assert got == pytest.approx(compose(back, [2.0, 0.0, 0.0]), abs=1e-9)


@pytest.mark.parametrize("speedup", [1.0, 1.2])
def test_gap_is_bridged_along_the_route_at_the_running_speed(track, valid, speedup):
    """3 s of frames dropped on the curve, the filter told the gap's length (dt): the cloud moves on
    along the route at the speed the odometry had (the vehicle kept it, or sped up by 20 % = 1.8 m more)
    and the dense cloud finds the vehicle at once - no whole-track recovery."""
    rng = np.random.default_rng(4)
    route = track.routes["lap"].points
    before = drive(route, 40, s0=80.0)
    after = drive(route, 60, s0=80.0 + 39 * 0.1 + 9.1 * speedup)  # 3 m/s, frames at 1/30 s
    pf = ParticleFilter(ParticleConfig(**FAST), track, GRID, seed=3, valid=valid)
    pf.init(before[0], [0.2, 0.2, 0.05])
    run_drive(pf, track, before, valid, rng, dt=1 / 30)
    pf.predict(np.zeros(3), None, dt=3.0 + 1 / 30)  # the first frame after the gap: VO failed
    res = [(between(after[0], pf.update(observe(track, after[0], valid, rng), valid).pose), None)]
    res += run_drive(pf, track, after, valid, rng, dt=1 / 30)[1:]
    err = np.array([np.linalg.norm(e[:2]) for e, _ in res])
    assert pf.n_gaps == 1 and pf.n_recoveries == 0
    assert np.all(err[10:] < 0.3)  # within 30 cm after 1 m of travel (measured: under 0.15 m)


def test_a_step_measured_across_a_bridged_gap_is_not_applied_twice(track):
    """After a 0.5 s gap bridged at the running speed (3 m/s: 1.5 m), a good VO step from before the gap
    (dt 0.6 s, 1.8 m) moves the cloud only by the 0.1 s after the gap (0.3 m)."""
    pf = ParticleFilter(ParticleConfig(n_init=400, n_particles=400, gap_sigma=(0.0, 0.0, 0.0), gap_speed_sigma=0.0,
                                       motion_noise_min=(1e-6, 1e-6, 1e-6), failed_step_sigma=(1e-6, 1e-6, 1e-6)),
                       track, GRID, seed=0)
    start = drive(track.routes["lap"].points, 1, s0=2.0)[0]  # bottom straight, heading +x
    pf.init(start, [1e-6, 1e-6, 1e-6])
    small = np.diag([1e-12, 1e-12, 1e-12])
    pf.predict([0.1, 0.0, 0.0], small, dt=1 / 30)      # 3 m/s
    pf.predict(np.zeros(3), None, dt=0.5)              # the gap
    assert pf.n_gaps == 1 and np.median(pf.poses[:, 0]) == pytest.approx(start[0] + 1.6, abs=1e-3)
    pf.predict([1.8, 0.0, 0.0], small, dt=0.6)         # VO matched back across the gap
    assert np.median(pf.poses[:, 0]) == pytest.approx(start[0] + 1.9, abs=1e-3)
    pf.predict([0.1, 0.0, 0.0], small, dt=1 / 30)      # and the next steps apply as usual
    assert np.median(pf.poses[:, 0]) == pytest.approx(start[0] + 2.0, abs=1e-3)


def test_recenter_pulls_particles_to_the_back_end_estimate(track):
    pf = ParticleFilter(ParticleConfig(n_init=200, n_particles=200, recenter_fraction=0.5), track, GRID)
    pf.init([10.0, 5.0, 0.0], [0.5, 0.5, 0.1])
    pf.recenter([11.0, 5.0, 0.0], np.diag([1e-4, 1e-4, 1e-6]))
    near = np.linalg.norm(pf.poses[:, :2] - [11.0, 5.0], axis=1) < 0.05
    assert near.sum() >= 95  # 100 redrawn from the (tight) marginal
    assert pf.weights.sum() == pytest.approx(1.0)


def test_estimate_statistics_and_multimodality():
    rng = np.random.default_rng(5)
    # vehicle-frame sigmas: a cloud long along a 45-degree heading
    pose = np.array([0.0, 0.0, np.pi / 4])
    c, s = np.cos(pose[2]), np.sin(pose[2])
    Rm = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    cov = Rm @ np.diag([0.5 ** 2, 0.05 ** 2, 0.01 ** 2]) @ Rm.T
    assert vehicle_sigmas(pose, cov) == pytest.approx([0.5, 0.05, 0.01], rel=1e-9)
    # two blobs 3 m apart, 60/40 weight -> two modes; a single Gaussian blob -> one
    a = rng.normal([0, 0], 0.1, (300, 2))
    b = rng.normal([3, 0], 0.1, (200, 2))
    lab, cw = two_modes(np.vstack([a, b]), np.ones(500))
    assert sorted(cw) == pytest.approx([0.4, 0.6], abs=0.01)
    assert len(set(lab[:300])) == 1 and len(set(lab[300:])) == 1 and lab[0] != lab[-1]
    # systematic resampling keeps the proportions to within one particle
    idx = systematic_resample(np.array([0.7, 0.2, 0.1]), 100, rng)
    assert abs(np.sum(idx == 0) - 70) <= 1 and abs(np.sum(idx == 2) - 10) <= 1


def test_multimodal_cloud_is_flagged_and_reports_the_heavier_mode(track):
    pf = ParticleFilter(ParticleConfig(n_init=500, n_particles=500), track, GRID)
    pf.init([10.0, 5.0, 0.0], [0.05, 0.05, 0.01])
    pf.poses[:200, 0] += 3.0
    est = pf.estimate()
    assert est.multimodal
    assert est.pose[0] == pytest.approx(10.0, abs=0.02)  # the 300-particle mode, not the 11.2 m average
    pf.init([10.0, 5.0, 0.0], [0.5, 0.5, 0.1])
    assert not pf.estimate().multimodal
    # at the edge of what counts as two modes (1.05 m apart, 16 % of the weight in one): still found,
    # so the variance gate that skips the 2-means on tight clouds does not hide it
    pf.init([10.0, 5.0, 0.0], [0.005, 0.005, 0.001])
    pf.poses[:80, 0] += 1.05
    est = pf.estimate()
    assert est.multimodal and est.pose[0] == pytest.approx(10.0, abs=0.01)


def test_bad_inputs_have_clear_errors(track):
    pf = ParticleFilter(ParticleConfig(**FAST), track, GRID)
    with pytest.raises(RuntimeError, match="init"):
        pf.predict(np.zeros(3), np.eye(3))
    pf.init([10.0, 5.0, 0.0], [0.1, 0.1, 0.01])
    with pytest.raises(ValueError, match="mask shape"):
        pf.update(np.zeros((10, 10), np.uint8))
    with pytest.raises(ValueError, match="valid mask shape"):
        MapViews(track, GRID, (32, 64), np.ones((5, 5), bool))


def test_run_pf_kalman_fuses_the_front_end_with_odometry(track, valid):
    from fgloc.odometry import OdometryStep
    from fgloc.pf.run import run_pf_kalman

    rng = np.random.default_rng(6)
    truth = drive(track.routes["lap"].points, 60, s0=2.0)
    times = np.arange(60) / 30.0
    sig = np.array([0.01, 0.005, 0.003])
    steps = [None] + [OdometryStep(times[k], 1 / 30, between(truth[k - 1], truth[k]) + rng.standard_normal(3) * sig,
                                   np.diag(sig ** 2), 100, k != 30) for k in range(1, 60)]  # frame 30: failed VO
    masks = [observe(track, p, valid, rng) for p in truth]
    res = run_pf_kalman(times, masks, steps, track, GRID, truth[0], [0.1, 0.1, 0.02], valid,
                        pf_cfg=ParticleConfig(**dict(FAST, similarity="chamfer")), progress=False)
    e = between(truth, res.poses)
    assert res.poses.shape == (60, 3) and res.covs.shape == (60, 3, 3)
    assert np.abs(e[10:, 1]).mean() < 0.03   # lateral MAE of the fused track under 3 cm
    assert np.abs(e[10:, 2]).mean() < 0.01   # heading MAE under 0.01 rad


def test_observed_paint_term_keeps_to_the_filter_valid_mask_when_a_call_gives_none(track, valid):
    # paint outside the camera-seen area (a mask from elsewhere) must not count, as for the map views
    pf = ParticleFilter(ParticleConfig(**{**FAST, "observed_weight": 0.3}), track, GRID, seed=0, valid=valid)
    pose = drive(track.routes["lap"].points, 1, s0=30.0)[0]
    pf.init(pose, [0.2, 0.2, 0.05])
    mask = observe(track, pose, valid, np.random.default_rng(0), dropout=0.0)
    assert (~valid).any()
    mask[~valid] = 1                                              # paint where the camera sees nothing
    np.testing.assert_allclose(pf.distances(mask), pf.distances(mask, valid=valid))


def test_a_planned_route_keeps_a_bridged_gap_on_its_branch():
    """The shipped map's lap-left and lap-right share a lane into the first junction and part there (1.2 m apart
    4.3 m on). A 1.07 s gap bridged from before the split: without a planned route the cloud splits over both
    branches and its mean sits between them; with ``pf.route`` lap-left it stays on lap-left. A route the map
    does not have is refused by name."""
    from conftest import REPO

    from fgloc.formats.maps import read_map
    world = read_map(REPO / "maps" / "rdw-practice")
    left = np.asarray(world.routes["lap-left"].points, float)
    s0 = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(left, axis=0), axis=1))])
    s_start = s0[np.argmin(np.hypot(*(left - [81.5, 68.77]).T))]
    v = 5.4 / 1.07                                                    # m/s: 5.4 m in the gap
    start = drive(left, 1, s0=s_start)[0]
    end = drive(left, 1, s0=s_start + 3 * v / 30 + 5.4)[0]             # after 3 frames and the gap

    def bridged(route):
        pf = ParticleFilter(ParticleConfig(n_init=2000, n_particles=200, route=route), world, GRID, seed=1)
        pf.init(start, [0.02, 0.02, 0.005])
        for _ in range(3):
            pf.predict([v / 30, 0.0, 0.0], np.diag([1e-8, 1e-8, 1e-9]), dt=1 / 30)
        pf.predict(np.zeros(3), None, dt=1.07)
        assert pf.n_gaps == 1
        return pf.estimate().pose, pf.poses

    mean, poses = bridged(None)  # measured over PF seeds 1-3: 0.63-0.66 m and -0.30 rad off, 64 % beyond 0.8 m
    assert np.hypot(*(mean[:2] - end[:2])) > 0.4 and abs(mean[2] - end[2]) > 0.2
    assert np.mean(np.hypot(*(poses[:, :2] - end[:2]).T) > 0.8) > 0.5
    mean, poses = bridged("lap-left")  # 1-2 cm, 0.003-0.005 rad (the rest is the bridge's 0.7 m along the route)
    assert np.hypot(*(mean[:2] - end[:2])) < 0.1 and abs(mean[2] - end[2]) < 0.02
    assert np.mean(np.hypot(*(poses[:, :2] - end[:2]).T) > 0.8) < 0.4
    with pytest.raises(ValueError, match="'lap-north' is not one of the map's routes"):
        ParticleFilter(ParticleConfig(route="lap-north"), world, GRID)
