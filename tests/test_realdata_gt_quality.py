"""eval/gt_quality.py: the GT self-consistency mask and the camera-to-GT clock offset, on synthetic
trajectories with a known answer and on the Duckietown watchtower GT (skipped without the data)."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import REPO, data_path, load_script

from fgloc.formats.camera import read_camera
from fgloc.formats.recording import read_recording
from fgloc.formats.trajectory import Trajectory


def _gq():
    return load_script(REPO / "eval" / "gt_quality.py")


def _wiggle(t: np.ndarray, shift: float = 0.0) -> Trajectory:
    """A robot driving 0.3 m/s with its heading swinging +-0.4 rad at 0.7 Hz, the path integrated."""
    yaw = 0.4 * np.sin(2 * np.pi * 0.7 * (t + shift)) + 0.2 * (t + shift)
    dt = np.gradient(t)
    xy = np.cumsum(0.3 * dt[:, None] * np.column_stack([np.cos(yaw), np.sin(yaw)]), axis=0)
    return Trajectory(t, np.column_stack([xy, yaw]))


def test_clock_offset_recovers_a_known_latency():
    gt = _wiggle(np.arange(0.0, 20.0, 1 / 15))
    cam_t = np.arange(1.0, 19.0, 1 / 30)
    vo = _wiggle(cam_t, shift=-0.12)    # camera stamps 0.12 s late: what it saw at t happened at t - 0.12
    off, corr = _gq().clock_offset(vo, gt)
    assert off == pytest.approx(-0.12, abs=0.011)
    assert corr > 0.99
    off0, _ = _gq().clock_offset(_wiggle(cam_t), gt)
    assert off0 == pytest.approx(0.0, abs=0.011)


def test_gt_consistent_flags_a_heading_that_disagrees_with_the_motion():
    gt = _wiggle(np.arange(0.0, 10.0, 1 / 15))
    bad = gt.poses.copy()
    bad[60:70, 2] += 1.5                # a 10-sample heading transient
    t = gt.t[::3]
    ok = _gq().gt_consistent(Trajectory(gt.t, bad), t)
    assert _gq().gt_consistent(gt, t).all()
    flagged = t[~ok]
    assert len(flagged) >= 3 and flagged.min() >= gt.t[58] and flagged.max() <= gt.t[71]


def test_duckietown_gt_segment_starts_are_inconsistent_and_the_camera_lags():
    """Measured: 48 of 816 frames fail the check, all within 0.5 s after a watchtower segment start
    (about every 9.93 s); the camera clock is 0.09 s behind the GT (VO yaw rate vs GT, corr 0.80)."""
    from fgloc.config import load_config
    from fgloc.odometry import dead_reckon
    rec = read_recording(data_path("duckietown-autobot04"))
    gq = _gq()
    ok = gq.gt_consistent(rec.groundtruth, rec.timestamps)
    assert 20 <= (~ok).sum() <= 80
    gaps = rec.groundtruth.t[1:][np.diff(rec.groundtruth.t) > 0.3]  # segment boundaries
    t_bad = rec.timestamps[~ok]
    assert np.all(np.min(np.abs(t_bad[:, None] - np.r_[rec.groundtruth.t[0], gaps][None]), axis=1) < 0.7)
    cfg = load_config(REPO / "configs" / "duckietown.yaml")
    rec.camera = read_camera(REPO / "configs" / "cameras" / "duckietown-autobot04.yaml")
    vo, _ = dead_reckon(rec, cfg, max_frames=200, progress=False)
    off, corr = gq.clock_offset(vo, rec.groundtruth, keep_fn=lambda p: p[:, 1] >= 0.0)
    assert -0.15 <= off <= -0.04 and corr > 0.7


def test_estimate_heading_vs_motion_separates_an_estimate_bias_from_the_gt():
    gt = _wiggle(np.arange(0.0, 20.0, 1 / 15))
    t = np.arange(0.5, 19.5, 1 / 30)
    truth = _wiggle(t)
    biased = Trajectory(t, truth.poses + [0.0, 0.0, 0.05])  # heading 0.05 rad off, path exact
    r = _gq().estimate_heading_vs_motion(biased, gt, chord=1)
    exact = _gq().estimate_heading_vs_motion(truth, gt, chord=1)
    # an exact estimate scores what the GT scores against its own (curving) chords
    assert exact["estimate_mae_rad"] == pytest.approx(exact["gt_mae_rad"], abs=0.005)
    assert exact["estimate_mean_rad"] == pytest.approx(exact["gt_mean_rad"], abs=0.005)
    assert r["estimate_mean_rad"] - r["gt_mean_rad"] == pytest.approx(0.05, abs=0.005)
    assert r["estimate_mae_rad"] > exact["estimate_mae_rad"] + 0.01


def test_image_check_finds_the_true_heading_and_flags_a_wrong_gt(sim_clip):
    """Simulated frames (true GT): the lane mask's best heading at the GT position is the GT heading; a
    GT whose heading is 8 deg off over a stretch is flagged there, and an estimate equal to the true
    trajectory scores ~0 where the image agrees and ~8 deg where it does not."""
    from fgloc.config import load_config
    gq = _gq()
    rec = read_recording(sim_clip)
    true = rec.groundtruth
    cfg = load_config()
    c = gq.image_check(rec, cfg, every=5)
    judged = np.isfinite(c["best_offset"])  # this clip has 1.5 s without paint in view: not judged
    assert len(c["t"]) >= 25 and judged.sum() >= 15
    assert np.median(np.abs(c["best_offset"][judged])) <= np.radians(1.0) + 1e-9
    wrong = true.poses.copy()
    stretch = (true.t >= true.t[0] + 0.5) & (true.t <= true.t[0] + 2.0)
    wrong[stretch, 2] += np.radians(8.0)
    rec.groundtruth = Trajectory(true.t, wrong)
    c2 = gq.image_check(rec, cfg, every=5)
    inside = (c2["t"] > true.t[0] + 0.6) & (c2["t"] < true.t[0] + 1.9)
    assert inside.sum() >= 6
    assert np.all(np.abs(c2["best_offset"][inside] + np.radians(8.0)) <= np.radians(2.0))
    h = gq.heading_where_image_agrees(true, c2)
    assert h["disagree"]["n"] >= inside.sum() and h["agree"]["n"] + h["disagree"]["n"] == judged.sum()
    assert h["agree"]["heading_mae_rad"] < np.radians(1.0)
    assert h["disagree"]["heading_mae_rad"] > np.radians(5.0)


def test_duckietown_image_check_disagrees_with_the_gt_heading_at_the_end():
    """Measured (every 5th frame): the image's best heading at the GT position is within 3 deg of the
    GT's on 52 of 144 frames (y >= 0); over the last 1.5 s, where the GT leaves the lane across the
    centre line while the camera shows the robot in it, on none (the best offset 12-20 deg)."""
    from fgloc.config import load_config
    rec = read_recording(data_path("duckietown-autobot04"))
    rec.camera = read_camera(REPO / "configs" / "cameras" / "duckietown-autobot04.yaml")
    c = _gq().image_check(rec, load_config(REPO / "configs" / "duckietown.yaml"), offset=-0.09, every=5)
    keep = c["gt"][:, 1] >= 0.0
    keep &= np.isfinite(c["best_offset"])
    agree = np.abs(c["best_offset"]) <= np.radians(3.0)
    assert 0.2 <= agree[keep].mean() <= 0.6
    end = c["t"] > rec.timestamps[0] + 27.5
    assert end.sum() >= 5 and not agree[end].any()


def test_heading_by_window_splits_the_error_and_its_share():
    """A known heading error of 0.1 rad in the first 5 s and none after: per window MAE and share of the sum;
    GT poses with y < 0 are not scored."""
    t = np.arange(0.0, 10.0, 0.1)
    gt = Trajectory(t, np.column_stack([t, np.where(t < 8.0, 1.0, -1.0), np.zeros_like(t)]))
    est = Trajectory(t, gt.poses + np.column_stack([np.zeros((len(t), 2)), np.where(t < 5.0, 0.1, 0.0)]))
    w = _gq().heading_by_window(est, gt, [0.0, 5.0, 10.0])
    assert [x["n"] for x in w] == [50, 30]  # 8-10 s: GT y < 0
    assert w[0]["heading_mae_rad"] == pytest.approx(0.1) and w[1]["heading_mae_rad"] == pytest.approx(0.0)
    assert w[0]["share"] == pytest.approx(1.0) and w[1]["share"] == pytest.approx(0.0)


def test_worst_heading_frames_picks_one_frame_per_bad_stretch():
    """Two bad stretches (0.3 rad at 2-3 s, 0.2 rad at 6-6.5 s) and a worse one on GT y < 0 (not scored):
    the two worst scored frames lie one in each stretch, at least min_gap_s apart, in time order."""
    t = np.arange(0.0, 10.0, 0.05)
    gt = Trajectory(t, np.column_stack([t, np.where(t > 8.5, -1.0, 1.0), np.zeros_like(t)]))
    err = np.where((t >= 2) & (t < 3), 0.3 + 0.01 * (t - 2), 0.0) + np.where((t >= 6) & (t < 6.5), 0.2, 0.0)
    err += np.where(t > 8.5, 1.0, 0.0)
    est = Trajectory(t, gt.poses + np.column_stack([np.zeros((len(t), 2)), err]))
    idx = _gq().worst_heading_frames(est, gt, k=2, min_gap_s=1.0)
    assert len(idx) == 2 and idx[0] < idx[1]
    assert 2.9 <= t[idx[0]] < 3.0 and 6.0 <= t[idx[1]] < 6.5
    many = _gq().worst_heading_frames(est, gt, k=20, min_gap_s=1.0)
    assert len(many) <= 10 and np.all(np.diff(t[many]) >= 1.0 - 1e-9) and t[many].max() <= 8.5
    assert len(_gq().worst_heading_frames(est, gt, k=3, min_gap_s=0.1, exclude_y_below=None)) == 3


def test_camera_vs_gt_figure_draws_the_frames_asked_for(sim_clip, tmp_path):
    """The figure's tiles are the frames asked for, each with the GT and the estimate heading read at its time."""
    from fgloc.config import load_config
    rec = read_recording(sim_clip)
    gt = rec.groundtruth
    est = Trajectory(gt.t, gt.poses + [0.0, 0.0, np.radians(8.0)])
    frames = [3, 20]
    out = tmp_path / "fig.png"
    tiles = _gq().camera_vs_gt_figure(out, rec, load_config(), est, frames)
    assert out.is_file() and out.stat().st_size > 1000
    assert [f for f, *_ in tiles] == frames
    for f, ts, hg, he in tiles:
        assert ts == pytest.approx(rec.timestamps[f] - rec.timestamps[0])
        assert he - hg == pytest.approx(np.radians(8.0), abs=1e-6)


def test_progress_by_window_shows_a_gt_lag_and_an_estimate_stall():
    """Odometry at a steady 0.4 m/s; the GT lags 0.1 m behind it over 2-3 s and is back by 4 s (read 0.1 s
    later: ``offset``); the estimate stands still over 5-6 s. Per 1 s window: the chords and running leads."""
    t = np.arange(0.0, 8.0, 0.01)
    odo = Trajectory(t, np.column_stack([0.4 * t, np.zeros((len(t), 2))]))
    lag = np.interp(t, [0.0, 2.0, 3.0, 4.0, 8.0], [0.0, 0.0, -0.1, 0.0, 0.0])
    gt = Trajectory(t + 0.1, np.column_stack([0.4 * t + lag, np.zeros((len(t), 2))]))
    stall = np.clip(t - 5.0, 0.0, 1.0) * 0.4
    est = Trajectory(t, np.column_stack([0.4 * t - stall, np.zeros((len(t), 2))]))
    w = _gq().progress_by_window(est, gt, odo, np.arange(0.0, 8.0, 1.0), offset=0.1)
    assert [x["odometry_m"] for x in w] == pytest.approx([0.4] * 7)
    assert [x["gt_lead_m"] for x in w] == pytest.approx([0, 0, -0.1, 0, 0, 0, 0], abs=1e-9)
    assert [x["estimate_m"] for x in w] == pytest.approx([0.4] * 5 + [0.0, 0.4])
    assert w[-1]["estimate_lead_m"] == pytest.approx(-0.4)
