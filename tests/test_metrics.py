"""Metrics: cross-checked against evo (GPL-3, test-only) and known answers on synthetic trajectories."""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from fgloc import metrics as M
from fgloc.formats.maps import LaneMap, Route
from fgloc.formats.trajectory import Trajectory
from fgloc.geometry import compose, inverse, rotate_cov, wrap_angle, yaw_to_quat

STRAIGHT, RADIUS = 20.0, 6.0
PERIMETER = 2 * STRAIGHT + 2 * math.pi * RADIUS


def stadium(s: np.ndarray) -> np.ndarray:
    """Poses along a stadium lap (two 20 m straights, two r = 6 m half circles), anticlockwise."""
    s = np.mod(s, PERIMETER)
    arc = math.pi * RADIUS
    out = np.zeros((len(s), 3))
    for k, v in enumerate(s):
        if v < STRAIGHT:
            out[k] = (v, 0.0, 0.0)
        elif v < STRAIGHT + arc:
            a = (v - STRAIGHT) / RADIUS
            out[k] = (STRAIGHT + RADIUS * math.sin(a), RADIUS - RADIUS * math.cos(a), a)
        elif v < 2 * STRAIGHT + arc:
            out[k] = (STRAIGHT - (v - STRAIGHT - arc), 2 * RADIUS, math.pi)
        else:
            a = (v - 2 * STRAIGHT - arc) / RADIUS
            out[k] = (-RADIUS * math.sin(a), RADIUS + RADIUS * math.cos(a), math.pi + a)
    out[:, 2] = wrap_angle(out[:, 2])
    return out


@pytest.fixture(scope="module")
def lap():
    """GT of one lap at 3 m/s, 20 Hz, and a noisy drifting estimate of it."""
    rng = np.random.default_rng(7)
    t = np.arange(0, PERIMETER / 3.0, 0.05)
    gt = stadium(3.0 * t)
    drift = np.cumsum(rng.normal(0, [0.01, 0.01, 0.002], (len(t), 3)), axis=0)
    est = gt + drift + rng.normal(0, [0.05, 0.05, 0.01], (len(t), 3)) + [0.3, -0.2, 0.05]
    est[:, 2] = wrap_angle(est[:, 2])
    return t, gt, est


def evo_traj(t, poses):
    from evo.core.trajectory import PoseTrajectory3D
    q = yaw_to_quat(poses[:, 2])
    return PoseTrajectory3D(positions_xyz=np.column_stack([poses[:, :2], np.zeros(len(poses))]),
                            orientations_quat_wxyz=q[:, [3, 0, 1, 2]], timestamps=t)


# ------------------------------------------------------------------------------ evo cross-checks
@pytest.mark.parametrize("align", [False, True])
def test_ate_matches_evo(lap, align):
    from evo.core import metrics as em
    t, gt, est = lap
    ref, e = evo_traj(t, gt), evo_traj(t, est)
    if align:
        e = copy.deepcopy(e)
        e.align(ref, correct_scale=False)
    ours = M.ate(est, gt, align=align)
    for relation, key in [(em.PoseRelation.translation_part, "translation"),
                          (em.PoseRelation.rotation_angle_rad, "rotation")]:
        ape = em.APE(relation)
        ape.process_data((ref, e))
        np.testing.assert_allclose(ours[key], ape.error, atol=1e-6)
    assert float(np.sqrt(np.mean(ours["translation"] ** 2))) > 0.05  # not trivially zero


@pytest.mark.parametrize("pairs_from,all_pairs,delta", [("reference", False, 5.0), ("estimate", False, 10.0),
                                                        ("reference", True, 5.0), ("estimate", True, 20.0)])
def test_rpe_matches_evo(lap, pairs_from, all_pairs, delta):
    from evo.core import metrics as em
    t, gt, est = lap
    ref, e = evo_traj(t, gt), evo_traj(t, est)
    ours = M.rpe(est, gt, [delta], pairs_from=pairs_from, all_pairs=all_pairs, rel_tol=0.1)[delta]
    for relation, key in [(em.PoseRelation.translation_part, "translation"),
                          (em.PoseRelation.rotation_angle_rad, "rotation")]:
        r = em.RPE(relation, delta=delta, delta_unit=em.Unit.meters, rel_delta_tol=0.1, all_pairs=all_pairs,
                   pairs_from_reference=pairs_from == "reference")
        r.process_data((ref, e))
        assert list(ours["pairs"][:, 1]) == r.delta_ids
        np.testing.assert_allclose(ours[key], r.error, atol=1e-6)
    assert len(ours["pairs"]) >= 3


def test_rpe_kitti_units_known_answer():
    """Estimate with a 2 % scale error on a straight line: 2 % translation, 0 deg/100 m."""
    t = np.arange(200) * 0.1
    gt = np.column_stack([t * 2.0, np.zeros(200), np.zeros(200)])
    est = gt * [1.02, 1.0, 1.0]
    r = M.rpe(est, gt, [5.0])[5.0]
    np.testing.assert_allclose(r["translation_pct"], 2.0, atol=1e-9)
    np.testing.assert_allclose(r["rotation_deg_per_100m"], 0.0, atol=1e-9)


# ------------------------------------------------------------------------------ known answers
def test_lateral_offset_left_is_positive_lateral(lap):
    _, gt, _ = lap
    est = compose(gt, np.array([0.0, 0.1, 0.0]))
    e = M.vehicle_frame_errors(est, gt)
    np.testing.assert_allclose(e[:, 1], 0.1, atol=1e-12)
    np.testing.assert_allclose(e[:, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(e[:, 2], 0.0, atol=1e-12)


def test_ahead_and_turned_split(lap):
    _, gt, _ = lap
    est = compose(gt, np.array([0.2, 0.0, -0.05]))
    e = M.vehicle_frame_errors(est, gt)
    np.testing.assert_allclose(e, np.tile([0.2, 0.0, -0.05], (len(gt), 1)), atol=1e-12)


def test_error_stats_known_answer():
    s = M.error_stats([-1.0, 1.0, 3.0, np.nan])
    assert s["n"] == 3
    assert s["mean"] == pytest.approx(1.0, abs=1e-12)
    assert s["mae"] == pytest.approx(5 / 3, abs=1e-12)
    assert s["rmse"] == pytest.approx(math.sqrt(11 / 3), abs=1e-12)
    assert s["std"] == pytest.approx(math.sqrt(8 / 3), abs=1e-12)
    assert s["median"] == pytest.approx(1.0, abs=1e-12)
    assert s["max"] == pytest.approx(3.0, abs=1e-12)


def test_interpolation_yaw_on_circle_and_gaps():
    t = np.array([0.0, 1.0, 5.0])
    poses = np.array([[0.0, 0.0, 3.0], [1.0, 2.0, -3.0], [2.0, 2.0, -3.0]])
    p, ok = M.interpolate_poses(t, poses, np.array([0.5, 3.0, 5.0, 6.0]), max_gap=1.5)
    np.testing.assert_allclose(p[0, :2], [0.5, 1.0], atol=1e-12)
    assert abs(wrap_angle(p[0, 2] - math.pi)) < 1e-12  # midway 3.0 -> -3.0 passes through pi, not 0
    assert list(ok) == [True, False, True, False]    # 3.0 sits in a 4 s hole; 5.0 hits a sample; 6.0 is past the end


def test_associate_drops_estimates_outside_groundtruth():
    gt = Trajectory(np.arange(0, 10, 0.1), np.column_stack([np.arange(0, 10, 0.1), np.zeros(100), np.zeros(100)]))
    est = Trajectory(np.arange(-1.0, 11.0, 0.25), np.zeros((48, 3)))
    a = M.associate(est, gt)
    assert a.t[0] == pytest.approx(0.0) and a.t[-1] == pytest.approx(9.75)
    np.testing.assert_allclose(a.gt[:, 0], a.t, atol=1e-9)
    with pytest.raises(ValueError, match="no estimate time lies within the ground truth"):
        M.associate(Trajectory([20.0, 21.0], np.zeros((2, 3))), gt)


def test_align_recovers_rigid_transform(lap):
    _, gt, _ = lap
    T = np.array([3.0, -2.0, 0.7])
    moved = compose(np.broadcast_to(inverse(T), gt.shape), gt)  # est = T^-1 * gt, so align(est, gt) = T
    np.testing.assert_allclose(M.align_se2(moved[:, :2], gt[:, :2]), T, atol=1e-9)
    a = M.ate(moved, gt, align=True)
    assert a["translation"].max() < 1e-9 and a["rotation"].max() < 1e-9
    assert M.ate(moved, gt)["translation"].mean() > 1.0


def straight_length(mask, poses):
    d = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1)
    return float(np.sum(d[mask[:-1] & mask[1:]]))


def straight_margin(max_curvature=0.03, window=2.0):
    """How far before an arc a straight point d is flagged curved: the chord to the point window/2
    ahead (on the r = 6 m arc for window/2 - d metres) turns by max_curvature * window/2."""
    from scipy.optimize import brentq

    def turn(d):
        a = window / 2 - d
        return math.atan2(RADIUS * (1 - math.cos(a / RADIUS)), d + RADIUS * math.sin(a / RADIUS))
    return brentq(lambda d: turn(d) - max_curvature * window / 2, 0.0, window / 2)


MARGIN = straight_margin()


def test_curvature_of_a_circle_is_one_over_radius():
    s = np.arange(STRAIGHT + 1.0, STRAIGHT + math.pi * RADIUS - 1.0, 0.05)  # on the first arc
    inner = slice(20, -20)  # the first and last metre see a clipped window
    np.testing.assert_allclose(M.curvature(stadium(s), window=2.0)[inner], 1 / RADIUS, atol=1e-3)
    clockwise = stadium(s)[::-1]
    np.testing.assert_allclose(M.curvature(clockwise, window=2.0)[inner], -1 / RADIUS, atol=1e-3)


def test_straights_from_groundtruth_curvature():
    s = np.arange(10.0, 10.0 + PERIMETER, 0.05)  # start mid-straight: both ends of the lap are straight
    gt = stadium(s)
    m = M.straight_mask(gt, max_curvature=0.03, window=2.0, min_length=3.0)
    margin = MARGIN
    assert straight_length(m, gt) == pytest.approx(2 * (STRAIGHT - 2 * margin), abs=0.2)
    assert m[np.argmin(np.abs(s - 10.0))] and not m[np.argmin(np.abs(s - (STRAIGHT + 9.4)))]


def test_straights_from_map_route():
    arc = np.linspace(0, math.pi, 60)
    pts = np.vstack([[[0, 0], [STRAIGHT, 0]],
                     np.column_stack([STRAIGHT + RADIUS * np.sin(arc), RADIUS - RADIUS * np.cos(arc)])[1:],
                     [[0, 2 * RADIUS]],
                     np.column_stack([-RADIUS * np.sin(arc), RADIUS + RADIUS * np.cos(arc)])[1:-1]])
    lane_map = LaneMap(np.zeros((10, 10), np.uint8), 0.1, (0.0, 0.0), routes={"lap": Route("lap", pts, True)})
    s = np.arange(0, PERIMETER, 0.05)
    gt = stadium(s)
    offset = compose(gt, np.array([0.0, 0.3, 0.0]))  # driving 0.3 m off the route still counts
    m = M.straight_mask_from_map(lane_map, offset[:, :2], max_curvature=0.03, window=2.0, min_length=3.0)
    assert straight_length(m, gt) == pytest.approx(2 * (STRAIGHT - 2 * MARGIN), abs=0.3)
    far = M.straight_mask_from_map(lane_map, np.array([[10.0, -5.0]]), max_distance=1.5)
    assert not far[0]


def test_chi2_ppf_matches_scipy():
    from scipy.stats import chi2
    for p in (0.025, 0.5, M.TWO_SIGMA_P, 0.975):
        assert M.chi2_ppf(p, 3) == pytest.approx(chi2.ppf(p, 3), abs=1e-6)
        assert M.chi2_ppf(p, 3000) == pytest.approx(chi2.ppf(p, 3000), rel=1e-3)


def test_consistency_and_nees():
    rng = np.random.default_rng(4)
    n = 4000
    gt = np.column_stack([rng.uniform(-5, 5, (n, 2)), rng.uniform(-math.pi, math.pi, n)])
    P_vehicle = np.diag([0.3, 0.1, 0.05]) ** 2  # longitudinal, lateral, heading
    P = rotate_cov(np.broadcast_to(P_vehicle, (n, 3, 3)), gt[:, 2])  # into the map frame
    e = np.einsum("nij,nj->ni", np.linalg.cholesky(P), rng.standard_normal((n, 3)))
    est = gt + e
    c = M.consistency(est, gt, P)
    for ax in M.AXES:
        assert c["inside_2sigma"][ax] == pytest.approx(M.TWO_SIGMA_P, abs=0.012)
    assert c["inside_2sigma"]["nees_3dof"] == pytest.approx(M.TWO_SIGMA_P, abs=0.012)
    lo, hi = c["nees_mean_bounds_95"]
    from scipy.stats import chi2
    assert lo == pytest.approx(chi2.ppf(0.025, 3 * n) / n, rel=1e-3)
    assert hi == pytest.approx(chi2.ppf(0.975, 3 * n) / n, rel=1e-3)
    assert c["nees_mean"] == pytest.approx(3.0, abs=0.15)  # sampling std of the mean is 0.04
    over = M.consistency(est, gt, P / 4)  # overconfident by 2x in sigma: 2 reported sigma = 1 true sigma
    for ax in M.AXES:
        assert over["inside_2sigma"][ax] == pytest.approx(0.6827, abs=0.02)
    assert over["nees_mean"] > hi
    sig = M.vehicle_sigmas(P, gt[:, 2])
    np.testing.assert_allclose(sig, np.tile([0.3, 0.1, 0.05], (n, 1)), atol=1e-12)


def test_summarize_offset_and_exclusion(lap):
    t, gt, _ = lap
    est = compose(gt, np.array([0.0, 0.1, 0.0]))
    cov = rotate_cov(np.broadcast_to(np.diag([0.2, 0.04, 0.02]) ** 2, (len(t), 3, 3)), gt[:, 2])
    a = M.associate(Trajectory(t, est, cov), Trajectory(t, gt))
    keep = a.gt[:, 1] >= 1.0  # exclude the bottom straight, like Duckietown's y < 0
    s = M.summarize_association(a, keep=keep)
    assert s["frames"]["used"] == int(keep.sum()) and s["frames"]["excluded"] == int((~keep).sum())
    assert s["vehicle_frame"]["lateral_m"]["rmse"] == pytest.approx(0.1, abs=1e-9)
    assert s["vehicle_frame"]["longitudinal_m"]["max"] == pytest.approx(0.0, abs=1e-9)
    assert s["straights"]["lateral_m"]["mae"] == pytest.approx(0.1, abs=1e-9)
    assert s["sigma"]["mean_lateral_m"] == pytest.approx(0.04, abs=1e-9)
    assert s["consistency"]["inside_2sigma"]["lateral"] == pytest.approx(0.0, abs=1e-12)  # 0.1 m > 2 sigma
    assert s["ate"]["translation_m"]["rmse"] == pytest.approx(0.1, abs=1e-9)
    md = M.format_markdown(s, title="stadium")
    assert f"| lateral (m) | {keep.sum()} | 0.1 | 0.1 | 0.1 |" in md
    flat = M.flatten(s)
    assert flat["vehicle_frame.lateral_m.mean"] == pytest.approx(0.1, abs=1e-9)


@pytest.mark.realdata
def test_duckietown_groundtruth_association_and_exclusion():
    """Real epoch timestamps (1.57e9 s), 15 Hz GT with holes, camera at 28 fps, and the y < 0 exclusion."""
    from conftest import data_path

    from fgloc.formats.recording import read_timestamps
    from fgloc.formats.trajectory import read_tum
    root = data_path("duckietown-autobot04")
    gt = read_tum(root / "groundtruth.tum")
    t_cam = read_timestamps(root / "timestamps.csv")
    at_cam, ok = M.interpolate_poses(gt.t, gt.poses, t_cam, max_gap=0.2)
    est = Trajectory(t_cam[ok], compose(at_cam[ok], np.array([0.0, 0.05, 0.0])))
    ev = M.evaluate(est, gt, exclude_y_below=0.0, straight_window=0.4, max_curvature=1.0, straight_min_length=0.4)
    s = ev.summary
    assert s["frames"]["associated"] == int(ok.sum())
    assert s["frames"]["excluded"] == int(np.sum(at_cam[ok, 1] < 0.0))
    assert 0.03 < s["frames"]["excluded"] / s["frames"]["associated"] < 0.09  # about 6 % (data README)
    assert s["vehicle_frame"]["lateral_m"]["rmse"] == pytest.approx(0.05, abs=1e-9)
    assert s["vehicle_frame"]["longitudinal_m"]["max"] == pytest.approx(0.0, abs=1e-9)


def test_summarize_standing_still_and_missing_covariances():
    t = np.arange(50) * 0.1
    gt = np.tile([1.0, 2.0, 0.3], (50, 1))
    cov = np.broadcast_to(np.eye(3) * 0.01, (50, 3, 3)).copy()
    cov[::2] = np.nan  # frames the back end wrote without a covariance
    s = M.summarize(Trajectory(t, gt + [0.05, 0.0, 0.0], cov), Trajectory(t, gt))
    assert s["ate_aligned"] is None  # nothing moves: no alignment, but no failure either
    assert s["ate"]["translation_m"]["max"] == pytest.approx(0.05, abs=1e-12)
    assert s["sigma"]["frames"] == 25 and s["consistency"]["frames"] == 25
    assert s["rpe"]["lengths_m"] == {}
    assert "ATE aligned" not in M.format_markdown(s)
    with pytest.raises(ValueError, match="does not move"):
        M.summarize(Trajectory(t, gt), Trajectory(t, gt), align=True)
