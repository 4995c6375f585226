"""Factor-graph back ends on synthetic chains with known answers (no data needed, a few seconds)."""
from __future__ import annotations

import numpy as np
import pytest

from fgloc.backend.batch import BatchGraph
from fgloc.backend.graph import Factors, equivalent_measurement, shift_sigmas
from fgloc.backend.isam import OnlineGraph
from fgloc.backend.odometry_only import OdometryOnly, compose_with_cov, floor_cov, kalman_fuse, wheel_delta
from fgloc.config import BackendConfig
from fgloc.geometry import between, compose, wrap_angle

DT = 0.1


def square_loop(side=10.0, step=0.5):
    """Ground truth around a square (counter-clockwise), one pose every ``step`` metres, turning in place."""
    poses = [np.zeros(3)]
    for _ in range(4):
        for _ in range(int(side / step)):
            poses.append(compose(poses[-1], [step, 0.0, 0.0]))
        poses[-1] = compose(poses[-1], [0.0, 0.0, np.pi / 2])
    return np.array(poses)


def feed(backend, gt, deltas, odo_cov, meas: dict, meas_cov, estimate_every=True, prior_sigma=(0.05, 0.05, 0.02)):
    """Drive a back end through a chain; ``meas`` maps frame index -> measured pose. Returns per-frame estimates."""
    out = []
    backend.add_prior(0.0, gt[0], np.diag(np.square(prior_sigma)))
    for i in range(len(gt)):
        if i:
            backend.add_odometry(i * DT, deltas[i - 1], odo_cov)
        if i in meas:
            backend.add_measurement(i * DT, meas[i], meas_cov)
        if estimate_every or i == len(gt) - 1:
            out.append(backend.estimate())
    return out


def noisy_chain(gt, odo_sigma, meas_every, meas_sigma, seed=0):
    rng = np.random.default_rng(seed)
    deltas = [between(gt[i - 1], gt[i]) + rng.normal(0, odo_sigma) for i in range(1, len(gt))]
    meas = {i: gt[i] + rng.normal(0, meas_sigma) for i in range(0, len(gt), meas_every)}
    return deltas, np.diag(np.square(odo_sigma)), meas, np.diag(np.square(meas_sigma))


def holonomic(**kw) -> BackendConfig:
    """The square loop turns in place, which no car can: no non-holonomic constraint on its steps."""
    return BackendConfig(nonholonomic_sigma=None, **kw)


def no_gate(**kw) -> BackendConfig:
    return holonomic(gate_chi2=None, measurement_cov_scale=1.0, measurement_floor_xy=1e-4,
                     measurement_floor_yaw=1e-4, odometry_floor_xy=1e-5, odometry_floor_yaw=1e-5, **kw)


def test_linear_chain_matches_closed_form_least_squares():
    # Along +x with yaw 0: Pose2 residuals are exactly linear in x, so the optimum and its marginals are
    # the weighted linear least-squares solution (x) and the inverse information matrix.
    n, odo_s, meas_s, prior_s = 30, 0.02, 0.1, 0.05
    rng = np.random.default_rng(3)
    d = 0.5 + rng.normal(0, odo_s, n - 1)
    meas = {i: np.array([0.5 * i + rng.normal(0, meas_s), 0.0, 0.0]) for i in (5, 12, 20, 29)}
    gt = np.stack([0.5 * np.arange(n), np.zeros(n), np.zeros(n)], axis=1)
    deltas = [np.array([di, 0.0, 0.0]) for di in d]
    cfg = no_gate(robust_kernel="none")
    batch = BatchGraph(cfg)
    feed(batch, gt, deltas, np.diag([odo_s ** 2, 1e-6, 1e-6]), meas, np.diag([meas_s ** 2, 1e-6, 1e-6]),
         estimate_every=False, prior_sigma=(prior_s, 1e-3, 1e-3))
    rows, rhs, w = [], [], []
    for i in range(1, n):
        r = np.zeros(n)
        r[i], r[i - 1] = 1, -1
        rows.append(r)
        rhs.append(d[i - 1])
        w.append(odo_s ** -2)
    for i, z in meas.items():
        r = np.zeros(n)
        r[i] = 1
        rows.append(r)
        rhs.append(z[0])
        w.append(meas_s ** -2)
    r = np.zeros(n)
    r[0] = 1
    rows.append(r)
    rhs.append(0.0)
    w.append(prior_s ** -2)
    A, b, W = np.array(rows), np.array(rhs), np.diag(w)
    info = A.T @ W @ A
    x = np.linalg.solve(info, A.T @ W @ b)
    traj = batch.smooth()
    assert np.max(np.abs(traj.poses[:, 0] - x)) < 1e-6
    assert np.max(np.abs(traj.cov[:, 0, 0] - np.diag(np.linalg.inv(info)))) < 1e-9
    assert np.max(np.abs(traj.poses[:, 1:])) < 1e-9


def test_square_loop_noise_free_recovers_truth():
    gt = square_loop()
    deltas, odo_cov, meas, _ = noisy_chain(gt, [1e-9] * 3, 10, [1e-9] * 3)
    batch = BatchGraph(no_gate())
    feed(batch, gt, deltas, odo_cov, meas, np.diag([0.1, 0.1, 0.02]) ** 2, estimate_every=False)
    traj = batch.smooth()
    assert np.max(np.linalg.norm(traj.xy - gt[:, :2], axis=1)) < 1e-6
    assert np.max(np.abs(wrap_angle(traj.yaw - gt[:, 2]))) < 1e-7


@pytest.mark.parametrize("solver", ["fixed_lag", "isam2_window", "isam2_full"])
def test_online_last_pose_equals_batch_when_window_covers_everything(solver):
    gt = square_loop()
    deltas, odo_cov, meas, meas_cov = noisy_chain(gt, [0.01, 0.005, 0.004], 7, [0.1, 0.1, 0.02])
    cfg = no_gate(online_solver=solver, window=1e4, relinearize_threshold=1e-4)
    online = feed(OnlineGraph(cfg), gt, deltas, odo_cov, meas, meas_cov)
    batch = BatchGraph(cfg)
    feed(batch, gt, deltas, odo_cov, meas, meas_cov, estimate_every=False)
    last = batch.smooth().poses[-1]
    pose, cov = online[-1]
    assert np.linalg.norm(pose[:2] - last[:2]) < 1e-3           # metres
    assert abs(wrap_angle(pose[2] - last[2])) < 1e-4            # rad
    assert np.allclose(cov, batch.smooth().cov[-1], rtol=0.02, atol=1e-7)
    # measurements pull the drifted dead-reckoning back: online error far below odometry-only error
    dr = feed(OdometryOnly(), gt, deltas, odo_cov, {}, meas_cov)
    err_graph = np.mean([np.linalg.norm(p[:2] - g[:2]) for (p, _), g in zip(online, gt)])
    err_dr = np.mean([np.linalg.norm(p[:2] - g[:2]) for (p, _), g in zip(dr, gt)])
    assert err_graph < 0.1 and err_graph < 0.5 * err_dr, (err_graph, err_dr)


def test_map_frame_covariance_of_a_heading_north_step():
    # Heading north (yaw pi/2), a step forward with a large forward sigma: the map-frame covariance must
    # be large along map y (the along-track direction) and small along map x.
    start, step_cov = np.array([0.0, 0.0, np.pi / 2]), np.diag([0.1, 0.01, 1e-4]) ** 2
    tight = np.diag([1e-4, 1e-4, 1e-5]) ** 2
    g = OnlineGraph(no_gate())
    g.add_prior(0.0, start, tight)
    g.add_odometry(DT, [1.0, 0.0, 0.0], step_cov)
    pose, cov = g.estimate()
    assert np.allclose(pose, [0.0, 1.0, np.pi / 2], atol=1e-9)
    assert np.sqrt(cov[1, 1]) == pytest.approx(0.1, rel=1e-3)
    assert np.sqrt(cov[0, 0]) == pytest.approx(0.01, rel=2e-2)
    _, ref_cov = compose_with_cov(start, tight, [1.0, 0.0, 0.0], floor_cov(step_cov, [1e-5, 1e-5, 1e-5]))
    assert np.allclose(cov, ref_cov, rtol=1e-3, atol=1e-12)


def _outlier_run(robust: bool, kernel="cauchy"):
    gt = square_loop()
    deltas, odo_cov, meas, meas_cov = noisy_chain(gt, [0.01, 0.005, 0.004], 4, [0.05, 0.05, 0.01], seed=1)
    cfg = holonomic(gate_chi2=None, robust_kernel=kernel)
    clean = BatchGraph(cfg)
    feed(clean, gt, deltas, odo_cov, meas, meas_cov, estimate_every=False)
    bad = dict(meas)
    bad[20] = meas[20] + np.array([0.0, 5.0, 0.0])   # a PF fix 5 m off (sideways at the first corner)
    dirty = BatchGraph(cfg)
    dirty.add_prior(0.0, gt[0], np.diag([0.05, 0.05, 0.02]) ** 2)
    for i in range(len(gt)):
        if i:
            dirty.add_odometry(i * DT, deltas[i - 1], odo_cov)
        if i in bad:
            dirty.add_measurement(i * DT, bad[i], meas_cov, robust=robust or i != 20)
    return np.max(np.linalg.norm(dirty.smooth().xy - clean.smooth().xy, axis=1))


def test_wrong_pf_factor_is_downweighted_by_the_robust_kernel():
    assert _outlier_run(robust=True) < 0.05                   # m: the default Cauchy barely moves
    assert _outlier_run(robust=False) > 0.5                   # m: a Gaussian factor drags the trajectory


def _persistent_offset(offset: float, **cfg):
    """A graph whose filter sits ``offset`` m to the left for 24 steps: (accepted per step, graph, last pose)."""
    g = OnlineGraph(BackendConfig(gate_reset_after=3, **cfg))
    g.add_prior(0.0, [0.0, 0.0, 0.0], np.diag([0.05, 0.05, 0.02]) ** 2)
    odo_cov = np.diag([0.01, 0.005, 0.004]) ** 2
    accepted = []
    for i in range(1, 25):
        g.add_odometry(i * DT, [0.3, 0.0, 0.0], odo_cov)
        accepted.append(g.add_measurement(i * DT, [0.3 * i, offset, 0.0], np.diag([0.05, 0.05, 0.01]) ** 2))
        pose, _ = g.estimate()
    return accepted, g, pose


def test_gate_rejects_a_2m_fix_and_resets_after_persistent_disagreement():
    accepted, g, pose = _persistent_offset(2.0)  # 18 sigmas of gate covariance off
    assert accepted == [False] * 3 + [True] * 21
    assert g.stats.gated == 3 and g.stats.gate_forced >= 1 and not g.filter_lost
    assert 1.75 < pose[1] < 2.05  # m: the graph followed the persistent filter ~90 % of the way


def test_gate_reset_refuses_a_filter_further_off_than_the_graph_can_be():
    """5 m is 45 sigmas of the gate's covariance: beyond ``gate_reset_max_sigmas`` (30) the graph cannot be the
    one lost (a PF relocalised onto a look-alike); the filter is flagged lost and the graph dead-reckons."""
    accepted, g, pose = _persistent_offset(5.0)
    assert not any(accepted) and g.filter_lost
    assert g.stats.gated == 24 and g.stats.implausible == 21 and g.stats.gate_forced == 0
    assert np.linalg.norm(pose[:2] - [0.3 * 24, 0.0]) < 1e-6    # pure dead reckoning
    accepted, g, pose = _persistent_offset(5.0, gate_reset_max_sigmas=None)  # the limit is what refuses it
    assert accepted == [False] * 3 + [True] * 21 and 4.5 < pose[1] < 5.1


def test_multimodal_and_non_key_measurements_add_no_factor():
    g = OnlineGraph(BackendConfig(keyframes="motion", keyframe_distance=1.0, keyframe_max_dt=10.0))
    g.add_prior(0.0, [0.0, 0.0, 0.0], np.diag([0.05, 0.05, 0.02]) ** 2)
    cov = np.diag([0.05, 0.05, 0.01]) ** 2
    assert not g.add_measurement(0.0, [0.0, 0.0, 0.0], cov, multimodal=True)
    results = []
    for i in range(1, 9):
        g.add_odometry(i * DT, [0.25, 0.0, 0.0], np.diag([0.01, 0.005, 0.004]) ** 2)
        results.append(g.add_measurement(i * DT, [0.25 * i, 0.0, 0.0], cov))
        g.estimate()
    assert results == [False, False, False, True, False, False, False, True]  # keys every 1.0 m
    assert g.n_keys == 3 and g.stats.not_key == 6 and g.stats.multimodal == 1
    with pytest.raises(ValueError, match="latest frame is t=0.8"):
        g.add_measurement(0.5, [0.0, 0.0, 0.0], cov)


def test_marginal_shrinks_with_a_measurement_and_grows_with_odometry_only():
    g = OnlineGraph(BackendConfig())
    g.add_prior(0.0, [0.0, 0.0, 0.0], np.diag([0.05, 0.05, 0.02]) ** 2)
    odo_cov = np.diag([0.01, 0.005, 0.004]) ** 2
    dets = [np.linalg.det(g.estimate()[1])]
    for i in range(1, 11):
        g.add_odometry(i * DT, [0.3, 0.0, 0.0], odo_cov)
        dets.append(np.linalg.det(g.estimate()[1]))
    assert np.all(np.diff(dets) > 0)                         # odometry only: strictly growing
    _, before = g.estimate()
    g.add_measurement(1.0, [3.0, 0.0, 0.0], np.diag([0.03, 0.03, 0.01]) ** 2)
    _, after = g.estimate()
    assert np.all(np.diag(after) < np.diag(before))          # every sigma shrinks
    assert np.sqrt(after[0, 0]) < 0.045                      # m: fused 0.042, below both inputs (0.059, 0.06)


@pytest.mark.parametrize("solver,unit,window,lo,hi", [("fixed_lag", "s", 1.0, 10, 11), ("fixed_lag", "keys", 8, 9, 9),
                                                       ("isam2_window", "s", 1.0, 10, 21)])
def test_window_bounds_the_number_of_states(solver, unit, window, lo, hi):
    # 10 keys/s: a 1 s lag keeps 10-11 keys, an 8-key lag 9; the own window re-bases at 2 s back to 1 s (10-21 keys)
    cfg = BackendConfig(online_solver=solver, window_unit=unit, window=window)
    g = OnlineGraph(cfg)
    g.add_prior(0.0, [0.0, 0.0, 0.0], np.diag([0.05, 0.05, 0.02]) ** 2)
    counts = []
    for i in range(1, 400):
        g.add_odometry(i * DT, [0.3, 0.0, 0.02], np.diag([0.01, 0.005, 0.004]) ** 2)
        g.add_measurement(i * DT, g._pred, np.diag([0.05, 0.05, 0.01]) ** 2)
        g.estimate()
        counts.append(g.n_states)
    assert (min(counts[50:]), max(counts[50:])) == (lo, hi)
    assert g.n_keys == 400


def test_motion_keyframes_smooth_every_frame_and_failed_odometry_keeps_the_chain():
    gt = square_loop()
    deltas, odo_cov, meas, meas_cov = noisy_chain(gt, [0.01, 0.005, 0.004], 1, [0.05, 0.05, 0.01], seed=2)
    cfg = holonomic(keyframes="motion", keyframe_distance=1.0, keyframe_max_dt=10.0)
    batch = BatchGraph(cfg)
    batch.add_prior(0.0, gt[0], np.diag([0.05, 0.05, 0.02]) ** 2)
    for i in range(1, len(gt)):
        batch.add_odometry(i * DT, deltas[i - 1], None if i == 33 else odo_cov)  # one failed VO step
        batch.add_measurement(i * DT, meas[i], meas_cov)
    traj = batch.smooth()
    assert len(traj) == len(gt) and batch.n_keys < len(gt) / 1.5
    assert batch.stats.failed_odometry == 1
    assert np.mean(np.linalg.norm(traj.xy - gt[:, :2], axis=1)) < 0.05   # m
    assert np.all(np.linalg.eigvalsh(traj.cov) > 0)


def test_odometry_only_propagates_covariance_like_the_graph():
    gt = square_loop()
    deltas, odo_cov, _, meas_cov = noisy_chain(gt, [0.01, 0.005, 0.004], 1000, [0.05, 0.05, 0.01])
    dr = feed(OdometryOnly(no_gate()), gt, deltas, odo_cov, {}, meas_cov)
    graph = feed(OnlineGraph(no_gate()), gt, deltas, odo_cov, {}, meas_cov)
    assert np.allclose(dr[-1][0], graph[-1][0], atol=1e-6)
    assert np.allclose(dr[-1][1], graph[-1][1], rtol=1e-2, atol=1e-8)


def test_wheel_delta_is_the_exact_arc():
    d, _ = wheel_delta(1.0, 1.0, np.pi / 2, 0.1, 0.01)          # quarter circle of radius 1 m
    assert np.allclose(d, [1.0, 1.0, np.pi / 2], atol=1e-12)
    pose = np.zeros(3)
    for _ in range(1000):
        pose = compose(pose, wheel_delta(1.0, 1.0, np.pi / 2000, 0.1, 0.01)[0])
    assert np.allclose(pose, d, atol=1e-9)
    straight, scov = wheel_delta(2.0, 0.0, 0.5, 0.1, 0.01)
    assert np.allclose(straight, [1.0, 0.0, 0.0]) and np.sqrt(scov[0, 0]) == pytest.approx(0.05)


def test_wheel_and_visual_odometry_are_fused_by_their_covariances():
    # Along +x: VO says 0.50 m per frame (sigma 0.02), wheels 0.53 m (sigma 0.01): the weighted mean per
    # step is (0.50/0.02^2 + 0.53/0.01^2) / (1/0.02^2 + 1/0.01^2) = 0.524 m.
    g = BatchGraph(no_gate(keyframes="motion", keyframe_distance=1.4, keyframe_max_dt=10.0))
    g.add_prior(0.0, [0.0, 0.0, 0.0], np.diag([1e-4, 1e-4, 1e-5]) ** 2)
    added = []
    for i in range(1, 7):
        g.add_odometry(i * DT, [0.50, 0.0, 0.0], np.diag([0.02, 1e-3, 1e-4]) ** 2)
        added.append(g.add_wheel_odometry(i * DT, [0.53, 0.0, 0.0], np.diag([0.01, 1e-3, 1e-4]) ** 2))
    assert added == [False, False, True, False, False, True]     # keys at 1.5 m and 3.0 m of VO travel
    assert g.estimate()[0][0] == pytest.approx(6 * 0.524, abs=1e-6)


def test_equivalent_measurement_divides_out_the_prior():
    # A Kalman update of prior N(mu, P) with measurement N(z, R) gives the posterior; the equivalent
    # measurement recovered from (prior, posterior) must be (z, R) again.
    mu, P = np.array([10.0, 5.0, 3.1]), np.array([[0.09, 0.02, 0.0], [0.02, 0.04, 0.001], [0.0, 0.001, 0.0009]])
    z, R = np.array([10.3, 4.9, -3.13]), np.diag([0.25, 0.0009, 0.0004])       # yaw across the +-pi seam
    post, post_cov = kalman_fuse(mu, P, z, R)
    z2, R2 = equivalent_measurement(mu, P, post, post_cov)
    assert np.allclose(z2[:2], z[:2], atol=1e-9) and abs(wrap_angle(z2[2] - z[2])) < 1e-9
    assert np.allclose(R2, R, rtol=1e-6, atol=1e-12)
    assert equivalent_measurement(mu, P, mu, P) is None                        # no update, no information
    # an update that informs only the lateral direction: the along-track sigma is capped at 10 x post's
    post, post_cov = kalman_fuse(mu, P, z, np.diag([1e6, 0.0009, 1e6]))
    _, R3 = equivalent_measurement(mu, P, post, post_cov)
    assert np.sqrt(R3[0, 0]) == pytest.approx(10 * np.sqrt(post_cov[0, 0]), rel=0.2)


def test_a_decorrelated_factor_far_from_its_cloud_is_skipped():
    # A mask that adds little (posterior barely tighter than the prior) turns a small difference of the two
    # cloud means - Monte Carlo noise - into a factor metres away: 10x the means' difference here.
    P = np.diag([0.1, 0.01, 0.001])
    post, post_cov = np.array([0.15, 0.0, 0.0]), np.diag([0.09, 0.01, 0.001])  # 15 cm along: noise
    z, _ = equivalent_measurement(np.zeros(3), P, post, post_cov)
    shift = shift_sigmas(z, post, post_cov)
    assert z[0] > 1.4 and shift == pytest.approx(np.linalg.norm((z - post) / np.sqrt(np.diag(post_cov))))
    for max_shift, kept in ((None, True), (shift * 1.01, True), (shift * 0.99, False)):
        g = OnlineGraph(holonomic(gate_chi2=None, decorrelate_max_shift=max_shift))
        g.add_prior(0.0, np.zeros(3), np.diag([0.01, 0.01, 0.001]))
        assert g.add_measurement(0.0, post, post_cov, prior=(np.zeros(3), P)) is kept
        assert g.stats.far == (not kept) and g.stats.factors == kept
        assert bool(g.estimate()[0][0] > 0.01) is kept               # the kept factor pulls along x


def test_decorrelated_measurements_do_not_count_the_odometry_twice():
    # A PF that is itself the exact Kalman filter of (odometry, fixes): feeding its posteriors as pose
    # factors counts the odometry again and shrinks the covariance below the truth; the decorrelated
    # factors reproduce the optimal (batch) covariance.
    gt = square_loop()
    deltas, odo_cov, meas, meas_cov = noisy_chain(gt, [0.02, 0.01, 0.005], 1, [0.1, 0.1, 0.03], seed=4)
    # exact Gaussian clouds (no Monte Carlo noise): skipping far factors would only blur the algebra under test
    cfg = no_gate(relinearize_threshold=1e-4, robust_kernel="none", decorrelate_max_shift=None)
    plain, decor, ref = OnlineGraph(cfg), OnlineGraph(cfg), BatchGraph(cfg)
    p0 = np.diag([0.05, 0.05, 0.02]) ** 2
    pf, pf_cov = gt[0].copy(), p0.copy()
    for g in (plain, decor, ref):
        g.add_prior(0.0, gt[0], p0)
    for i in range(len(gt)):
        t = i * DT
        if i:
            pf, pf_cov = compose_with_cov(pf, pf_cov, deltas[i - 1], floor_cov(odo_cov, [1e-5, 1e-5, 1e-5]))
            for g in (plain, decor, ref):
                g.add_odometry(t, deltas[i - 1], odo_cov)
        prior = (pf.copy(), pf_cov.copy())
        pf, pf_cov = kalman_fuse(pf, pf_cov, meas[i], meas_cov)
        ref.add_measurement(t, meas[i], meas_cov)
        plain.add_measurement(t, pf, pf_cov)
        decor.add_measurement(t, pf, pf_cov, prior=prior)
    truth = ref.estimate()[1]
    assert np.allclose(decor.estimate()[1], truth, rtol=0.02, atol=1e-5)  # EKF vs graph linearisation
    assert np.allclose(decor.estimate()[0][:2], ref.estimate()[0][:2], atol=1e-3)
    assert np.sqrt(plain.estimate()[1][0, 0]) < 0.8 * np.sqrt(truth[0, 0])      # over-confident


def test_windowed_solvers_track_the_unbounded_solution():
    # Marginalising the past (gtsam's fixed-lag smoother, or our re-base on the filtered marginal) must
    # leave the current pose and its covariance where the full, unbounded iSAM2 puts them.
    gt = square_loop()
    gt = np.concatenate([gt, gt[1:], gt[1:]])                       # three laps, 241 frames, 24 s
    deltas, odo_cov, meas, meas_cov = noisy_chain(gt, [0.01, 0.005, 0.004], 3, [0.1, 0.1, 0.02], seed=5)
    runs = {s: feed(OnlineGraph(holonomic(online_solver=s, window=1.0)), gt, deltas, odo_cov, meas, meas_cov)
            for s in ("fixed_lag", "isam2_window", "isam2_full")}
    full = np.array([p for p, _ in runs["isam2_full"]])
    full_sd = np.array([np.sqrt(np.diag(c)) for _, c in runs["isam2_full"]])
    for s in ("fixed_lag", "isam2_window"):
        poses = np.array([p for p, _ in runs[s]])
        sd = np.array([np.sqrt(np.diag(c)) for _, c in runs[s]])
        assert np.max(np.linalg.norm(poses[:, :2] - full[:, :2], axis=1)) < 0.01, s      # m
        assert np.max(np.abs(wrap_angle(poses[:, 2] - full[:, 2]))) < 0.003, s           # rad
        assert np.max(np.abs(sd / full_sd - 1)) < 0.05, s                                 # sigmas within 5 %


def test_a_filter_jumping_around_never_forces_its_way_past_the_gate():
    rng = np.random.default_rng(6)
    g = OnlineGraph(BackendConfig(gate_reset_after=3))
    g.add_prior(0.0, [0.0, 0.0, 0.0], np.diag([0.05, 0.05, 0.02]) ** 2)
    for i in range(1, 40):
        g.add_odometry(i * DT, [0.3, 0.0, 0.0], np.diag([0.01, 0.005, 0.004]) ** 2)
        wrong = [0.3 * i + rng.uniform(-5, 5), rng.choice([-1, 1]) * rng.uniform(2, 5), 0.0]
        assert not g.add_measurement(i * DT, wrong, np.diag([0.05, 0.05, 0.01]) ** 2)
        pose, _ = g.estimate()
    assert g.stats.gated == 39 and g.stats.gate_forced == 0
    assert np.linalg.norm(pose[:2] - [0.3 * 39, 0.0]) < 1e-6    # pure dead reckoning


def test_nonholonomic_steps_drop_the_sideways_motion():
    f = Factors(BackendConfig(nonholonomic_sigma=0.02))
    delta, cov = f.odometry_step([0.5, 0.03, 0.1], np.full((3, 3), 1e-6) + np.diag([1e-4, 1e-4, 1e-5]))
    assert delta[1] == pytest.approx(0.5 * np.tan(0.05))                 # the arc's chord, not the 3 cm slip
    assert np.sqrt(cov[1, 1]) == pytest.approx(0.01) and cov[0, 1] == 0 and cov[1, 2] == 0
    assert cov[0, 2] == pytest.approx(1e-6)                               # the rest of the VO covariance kept


def _feed_a_chain_cut_by_a_blind_step(b, gt, estimate_every=True):
    """A step of 1e16 m sigma at frame 15 (no information: the chain is cut there, the graph indeterminate)."""
    b.add_prior(0.0, gt[0], np.diag([0.01, 0.01, 0.001]))
    for i in range(1, len(gt)):
        cov = np.diag([1e32] * 3) if i == 15 else np.diag([1e-4, 1e-4, 1e-5])
        b.add_odometry(i * DT, between(gt[i - 1], gt[i]), cov)
        if estimate_every:
            pose, cov = b.estimate()
    return (pose, cov) if estimate_every else None


@pytest.mark.parametrize("solver", ["fixed_lag", "isam2_window", "isam2_full"])
def test_a_failed_solver_update_restarts_from_the_prediction(solver):
    """gtsam raises on the cut chain, and an iSAM2 that raised fails every later update. The back end starts
    a new solver at its prediction and goes on (the lost Duckietown run with the lane-width height,
    eval/realdata.py row duckietown-h089, lost its last 71 frames so in one table run)."""
    gt = square_loop()[:30]
    b = OnlineGraph(no_gate(online_solver=solver, window=2.0))
    pose, cov = _feed_a_chain_cut_by_a_blind_step(b, gt)
    assert b.n_restarts == 1
    assert np.allclose(pose, gt[-1], atol=1e-6)        # the odometry kept the prediction on the path
    assert np.all(np.sqrt(np.diag(cov)) < [20.0, 20.0, 3.2])  # from the restart's widest prior (10 m, pi), not 1e16


def test_the_smoother_solves_an_indeterminate_graph_with_loose_priors():
    gt = square_loop()[:30]
    b = BatchGraph(no_gate())
    _feed_a_chain_cut_by_a_blind_step(b, gt, estimate_every=False)
    tr = b.smooth()
    assert b.regularised
    assert np.abs(tr.poses - gt).max() < 1e-6                # exact odometry: the chain's shape, at its initial place
    sig = np.sqrt(tr.cov[:, [0, 1, 2], [0, 1, 2]])
    assert np.all(sig[:15] < 0.3) and np.all(sig[-1] > [1.0, 1.0, 0.3])  # after the cut only the loose prior holds
    good = BatchGraph(no_gate())
    _feed_a_chain_cut_by_a_blind_step(good, gt[:15], estimate_every=False)  # the chain before the cut
    good.smooth()
    assert not good.regularised
