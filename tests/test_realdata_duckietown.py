"""The Duckietown pipeline on the real autobot04 run: the first 42 frames (1.5 s, about 0.5 m, up to the
recording's first timestamp stall at frame 42->43, see docs/results/realdata/README.md) through
``fgloc localize --camera-file`` with configs/duckietown.yaml, scored against the watchtower GT with GT
y < 0 excluded; and tools/with_camera.py. Skips without the data.

Measured (fgloc localize ... --max-frames 42, then fgloc eval --exclude-y-below 0): lateral MAE 0.0065 m,
heading MAE 1.88 deg (0.033 rad), longitudinal RMSE 0.032 m, max position error 0.068 m (the estimate runs
a few cm ahead of the watchtower GT). Further down: the first corner after the stall, the stop-line straight
of frames 300-420 and the closed dashes, the three places the full run went wrong (issue 11)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import REPO, data_path, load_script
from typer.testing import CliRunner

from fgloc.cli import app
from fgloc.formats.camera import read_camera
from fgloc.formats.recording import read_recording

CAMERA = REPO / "configs" / "cameras" / "duckietown-autobot04.yaml"  # vanishing point only (fleet intrinsics)
CAMERA_LOC = REPO / "configs" / "cameras" / "duckietown-autobot04-rigid.yaml"  # the localisation camera
CONFIG = REPO / "configs" / "duckietown.yaml"
VP_SETTINGS = ["monitor.stale_frames=false", "backend.odometry_fallback_window=0"]  # the suite's for that camera
NO_CLOCK = [arg for kv in VP_SETTINGS for arg in ("--set", kv)]
N_FRAMES = 42
LATERAL_MAE_BOUND = 0.02       # m (measured 0.0065; issue-11 target 0.05)
HEADING_MAE_BOUND = 0.05       # rad (measured 0.033; the issue-11 target)
LONGITUDINAL_RMSE_BOUND = 0.10  # m (measured 0.032; issue-11 target 0.15)
MAX_ERROR_BOUND = 0.15         # m (measured 0.068; the issue-11 "always within")
CORNER_FRAMES, AFTER_CORNER_FRAME = 130, 85
AFTER_CORNER_MAX_ERROR = 0.10  # m: frames 85-130 (measured 0.041-0.044 over odometry.seed 0-2; 0.39 with gate_reset_after
                               # 30 before the decorrelated PF factor's guards, since which no gate reset fires on this run)
STALL_FRAMES, AFTER_STALL_FRAME = 290, 200  # the second stall (0.92 s after frame 163), then the straight to 10.6 s
AFTER_STALL_MAX_ERROR = 0.30  # m: frames 200-290, GT y >= 0, VO seed 4 / PF seed 5 (measured 0.20; 0.99 with the kart's
                              # pf.gap_sigma [0.5, 0.2, 0.05], whose cloud settled 0.6 m back on the straight after the stall)
CLOCK_MAX_ERROR = 0.20        # m: localisation camera, clock, window guess, frames 0-129 (measured 0.131; 0.289 with
                               # backend.odometry_fallback_window 0: the guess over the gap turned the graph 35 deg)
STOP_LINE_FRAMES = (300, 420)
STOP_LINE_MAX_ERROR = 0.35     # m (measured 0.15 / 0.30 / 0.30 over odometry.seed 0-2; 0.76 before, lost)
DASH_FRAMES = (330, 345, 360, 470, 480)  # dashed centre tape in view


def _with_camera():
    return load_script(REPO / "tools" / "with_camera.py").with_camera


def test_with_camera_copy_uses_the_given_camera(tmp_path):
    src = data_path("duckietown-autobot04")
    out = _with_camera()(src, CAMERA, tmp_path / "rec", height_scale=0.89)
    rec, orig = read_recording(out), read_recording(src)
    assert len(rec) == len(orig) == 816
    assert rec.camera.extrinsics.z == pytest.approx(0.089, abs=1e-9)   # 0.10 m x 0.89
    shipped = read_camera(CAMERA)
    assert rec.camera.extrinsics.pitch == pytest.approx(shipped.extrinsics.pitch, abs=1e-9)  # the calibrated pitch
    assert np.allclose(rec.camera.K, shipped.K) and np.allclose(rec.camera.dist, shipped.dist)
    assert rec.map_path.resolve() == orig.map_path.resolve()
    assert np.array_equal(rec.timestamps, orig.timestamps)
    assert not any(p.is_file() and p.stat().st_size > 100_000 for p in out.iterdir())  # nothing copied


def test_with_camera_refuses_a_foreign_folder(tmp_path):
    src = data_path("duckietown-autobot04")
    (tmp_path / "other.txt").write_text("x")
    with pytest.raises(FileExistsError, match="holds no recording.yaml"):
        _with_camera()(src, CAMERA, tmp_path)


def test_localisation_setup_bridges_the_second_stall(tmp_path_factory):
    """configs/duckietown.yaml as it is with the localisation camera, frames 0-289, on a VO / PF seed pair no
    setting was chosen on: after the 0.92 s stall (frames 161-163 stale, the robot drives ~0.37 m unseen) the
    PF's bridge along the routes (``pf.gap_sigma``) keeps the cloud near the guessed distance, so the straight
    after it, whose dashes do not fix the position along the road, cannot hold it off (GT y < 0 unscored)."""
    sets = ["--set", "odometry.seed=4", "--set", "pf.seed=5"]
    src, out = _localize(tmp_path_factory, "stall", STALL_FRAMES, CAMERA_LOC, sets)
    rec = read_recording(src)
    a, err = _position_errors(out, rec)
    scored = (a.t >= rec.timestamps[AFTER_STALL_FRAME]) & (a.gt[:, 1] >= 0)
    assert scored.sum() >= 40
    assert err[scored].max() < AFTER_STALL_MAX_ERROR


def _position_errors(out, rec):
    """The run in ``out`` associated with the GT of ``rec`` (fgloc.metrics.associate), and its position error, m."""
    from fgloc.formats.trajectory import read_tum
    from fgloc.metrics import associate
    a = associate(read_tum(out / "trajectory.tum"), rec.groundtruth)
    return a, np.hypot(*(a.est[:, :2] - a.gt[:, :2]).T)


def _localize(tmp_path_factory, name: str, frames: int, camera=CAMERA, sets=NO_CLOCK):
    """``fgloc localize`` (iSAM2, configs/duckietown.yaml; by default the vanishing-point camera, capture clock
    off) on the first ``frames`` frames."""
    src = data_path("duckietown-autobot04")
    out = tmp_path_factory.mktemp("duck") / name
    res = CliRunner().invoke(app, ["localize", str(src), "--camera-file", str(camera), "--config", str(CONFIG),
                                   "--backend", "isam2", "--max-frames", str(frames), "--out", str(out), *sets])
    assert res.exit_code == 0, res.output
    return src, out


@pytest.fixture(scope="module")
def slice_run(tmp_path_factory):
    src, out = _localize(tmp_path_factory, "isam2", N_FRAMES)
    summary = json.loads((out / "summary.json").read_text())
    from fgloc.formats.trajectory import read_tum
    from fgloc.metrics import evaluate
    rec = read_recording(src)
    ev = evaluate(read_tum(out / "trajectory.tum"), rec.groundtruth, rec.load_map(), exclude_y_below=0.0)
    return out, summary, ev


def test_slice_runs_every_frame_with_the_calibrated_camera(slice_run):
    out, summary, ev = slice_run
    assert summary["frames"] == N_FRAMES
    assert summary["non_finite"] == 0
    cam = (out / "config.yaml").read_text()
    assert "resolution: 0.002" in cam                       # the Duckietown BEV, not the kart default
    assert ev.summary["frames"]["used"] >= 0.9 * N_FRAMES    # GT covers the slice (15 Hz, interpolated)


def test_slice_errors_within_bounds(slice_run):
    _, _, ev = slice_run
    v, ate = ev.summary["vehicle_frame"], ev.summary["ate"]["translation_m"]
    assert v["lateral_m"]["mae"] < LATERAL_MAE_BOUND
    assert math.radians(v["heading_deg"]["mae"]) < HEADING_MAE_BOUND
    assert v["longitudinal_m"]["rmse"] < LONGITUDINAL_RMSE_BOUND
    assert ate["max"] < MAX_ERROR_BOUND


@pytest.fixture(scope="module")
def corner_run(tmp_path_factory):
    """The first 130 frames (the 0.8 s stall at 42->43, then the first left corner, frames 60-110)."""
    return _localize(tmp_path_factory, "corner", CORNER_FRAMES)[1]


def test_after_the_first_corner_the_graph_follows_the_map(corner_run):
    """After the stall three stale frames show a frame's motion each and the 0.28 m the GT drove in it arrives
    in one 22 ms stamp step (fgloc/stamps.py; the clock is off here): the estimate comes out of
    it behind, and the first corner is where the map tells. The PF snaps there; the graph must follow it
    instead of gating it out while it coasts on the odometry (``backend.gate_reset_after`` 5 made it once;
    since the decorrelated PF factor's guards no gate reset fires here: summary.json backend_stats.gate_forced 0)."""
    rec = read_recording(data_path("duckietown-autobot04"))
    a, err = _position_errors(corner_run, rec)
    after = a.t >= rec.timestamps[AFTER_CORNER_FRAME]
    assert after.sum() >= 0.9 * (CORNER_FRAMES - AFTER_CORNER_FRAME)
    assert err[after].max() < AFTER_CORNER_MAX_ERROR


def test_stop_line_straight_is_not_lost():
    """From the GT pose at frame 300, frames 300-420: a straight along dashed centre tape into a stop line
    (x 2.75 m, y 0.5 -> 1.7 m). Matched dash by dash against the map's wrong dash pitch, and with a chamfer
    truncated short of the stop line's offset, the PF fell 0.75 m behind here on every VO seed."""
    from fgloc.config import load_config
    from fgloc.formats.camera import read_camera
    from fgloc.localizer import Localizer
    rec = read_recording(data_path("duckietown-autobot04"))
    gt = rec.groundtruth
    a, b = STOP_LINE_FRAMES
    start = gt.poses[np.argmin(np.abs(gt.t - rec.timestamps[a]))]
    loc = Localizer(load_config(CONFIG, VP_SETTINGS), read_camera(CAMERA), rec.load_map(), start, [0.03, 0.03, 0.05])
    err = []
    for frame in rec.frames(a, b):
        est = loc.process(frame.image, frame.t)
        err.append(np.hypot(*(est.pose[:2] - gt.poses[np.argmin(np.abs(gt.t - frame.t)), :2])))
    assert max(err) < STOP_LINE_MAX_ERROR


def test_dashed_centre_tape_reads_as_one_line():
    """configs/duckietown.yaml closes the lane mask: along the dashed yellow tape (the raw mask has a 1.2-2 cm
    gap every 6.5-7 cm, the map's dashes a 2 cm gap every 7.7 cm) the gaps shrink, so the dash pattern pulls
    the PF along the road much less. Measured on the five frames: 186 gap px raw, 113 closed (close_px 15: 20)."""
    from fgloc.bev import BevGrid, BevWarper
    from fgloc.config import load_config
    from fgloc.formats.camera import read_camera
    from fgloc.lanes import LaneDetector
    cfg = load_config(CONFIG)
    rec = read_recording(data_path("duckietown-autobot04"))
    grid = BevGrid.from_config(cfg.bev)
    warper = BevWarper(read_camera(CAMERA), grid)
    closed, raw = LaneDetector(cfg.lanes), LaneDetector(cfg.lanes.model_copy(update={"close_px": 0}))

    def gap_px(det, bev):  # BEV rows without yellow between the first and last yellow row of the tape's band
        m = det.masks(bev, warper.valid)["yellow"] > 0
        c = int(np.argmax(np.convolve(m.sum(0), np.ones(15), "same")))
        rows = m[:, max(0, c - 10):c + 10].any(1)
        on = np.flatnonzero(rows)
        return int((~rows[on[0]:on[-1] + 1]).sum())

    bevs = [warper.warp(rec[i].image) for i in DASH_FRAMES]
    n_raw, n_closed = sum(gap_px(raw, b) for b in bevs), sum(gap_px(closed, b) for b in bevs)
    assert n_raw >= 100                 # the dashes are there to close (5 frames x 4-6 gaps x 6-10 px)
    assert n_closed <= 0.7 * n_raw


def test_realdata_suite_and_configs_load():
    from fgloc.config import load_config
    from fgloc.suite import load_suite
    suite = load_suite(REPO / "eval" / "suites" / "realdata.yaml")
    jobs = {j["name"]: j for j in suite["jobs"]}
    main, vp = jobs["duckietown"], jobs["duckietown-vp"]
    assert main["recording"].endswith("-rigid") and main["backends"] == vp["backends"] == [
        "odometry", "kalman", "isam2", "smooth"]
    assert "set" not in main and vp["set"] == VP_SETTINGS and vp["recording"].endswith("-cal")
    for group, base in (("duckietown-seeds", []), ("duckietown-noclock-seeds", VP_SETTINGS),
                        ("duckietown-vp-seeds", VP_SETTINGS), ("duckietown-vp-clock-seeds", [])):
        runs = [j for j in suite["jobs"] if j.get("group") == group]
        assert len(runs) == 9 and all(j["backends"] == ["isam2"] for j in runs)
        assert {tuple(j["set"]) for j in runs} == {tuple(base + [f"odometry.seed={v}", f"pf.seed={p}"])
                                                   for v in range(3) for p in range(3)}
    held_out = [j for j in suite["jobs"] if j.get("group") == "duckietown-heldout-seeds"]
    assert {tuple(j["set"]) for j in held_out} == {(f"odometry.seed={v}", f"pf.seed={p}")  # seeds no setting saw
                                                   for v in (3, 4) for p in (3, 4, 5)}
    assert all(j["eval"] == {"exclude_y_below": 0.0} for j in suite["jobs"])
    duck, kitti = load_config(CONFIG), load_config(REPO / "configs" / "kitti.yaml")
    assert (duck.bev.x_max - duck.bev.x_min) / duck.bev.resolution == pytest.approx(240, abs=1e-6)
    assert duck.lanes.preset == "duckietown" and kitti.lanes.preset == "gray"


def test_kitti_clip_odometry_drift(tmp_path):
    """configs/kitti.yaml on the 51-frame KITTI 01 clip: measured 3.12 % translation drift over 10/20/40 m
    segments, 3.4 deg/100 m, 0 failed steps (eval/realdata.py; 3.54 % with the BEV out to 30 m)."""
    from fgloc.config import load_config
    from fgloc.odometry import dead_reckon, drift
    mod = load_script(REPO / "tools" / "convert_kitti.py")
    rec = read_recording(mod.convert(data_path("kitti-odometry-01-clip"), tmp_path / "kitti01"))
    traj, summary = dead_reckon(rec, load_config(REPO / "configs" / "kitti.yaml"), progress=False)
    d = drift(traj, rec.groundtruth, lengths=(10.0, 20.0, 40.0))
    assert summary["failed_steps"] == 0
    assert d["translation_pct"] < 3.5
    assert d["heading_deg_per_100m"] < 10.0


def test_localisation_camera_with_the_capture_clock_through_the_first_corner(tmp_path_factory):
    """configs/duckietown.yaml as it is (capture clock on) with the localisation camera, frames 0-129: the three
    frames after the 0.8 s stall (43-45) are listed in summary.json and written to trajectory.tum 0.73-0.77 s
    before their stamps, one frame interval apart after frame 42 (every other frame keeps its stamp); the
    estimate stays near the GT through the stall's gap and the first corner (measured: max error 0.131 m at
    frame 75, the last of the blurred frames 71-75 the monitor skips; 0.055 m after the corner)."""
    from fgloc.formats.trajectory import read_tum

    src, out = _localize(tmp_path_factory, "clock", CORNER_FRAMES, CAMERA_LOC, [])
    assert json.loads((out / "summary.json").read_text())["stale_frames"] == [43, 44, 45]
    rec = read_recording(src)
    t, stamps = read_tum(out / "trajectory.tum").t, rec.timestamps[:CORNER_FRAMES]
    assert np.array_equal(np.delete(t, [43, 44, 45]), np.delete(stamps, [43, 44, 45]))
    assert np.all((stamps[43:46] - t[43:46] > 0.7) & (stamps[43:46] - t[43:46] < 0.8))
    assert np.allclose(np.diff(t[42:46]), np.median(np.diff(stamps[:42])), atol=0.01)
    a, err = _position_errors(out, rec)
    after = a.t >= stamps[AFTER_CORNER_FRAME]
    assert len(a.t) >= 0.9 * CORNER_FRAMES
    assert err.max() < CLOCK_MAX_ERROR and err[after].max() < AFTER_CORNER_MAX_ERROR
