"""The Localizer API and the results folders of localize/smooth, on a short simulated recording."""
from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from fgloc.cli import app
from fgloc.config import load_config
from fgloc.formats.recording import read_recording
from fgloc.formats.trajectory import read_tum
from fgloc.geometry import between
from fgloc.localizer import Localizer
from fgloc.pipeline import input_source, localize_recording
from fgloc.results import ResultsExistError, results_folder


def test_localizer_frame_by_frame(sim_clip):
    """What a car's software does: build it, pass each frame, read the pose and covariance back."""
    rec = read_recording(sim_clip)
    loc = Localizer(load_config(), rec.camera, rec.load_map(), rec.start_pose, rec.start_sigma)
    errors = []
    for frame in rec.frames():
        est = loc.process(frame.image, frame.t)
        assert est.pose.shape == (3,) and est.cov.shape == (3, 3)
        assert np.all(np.isfinite(est.pose)) and np.all(np.linalg.eigvalsh(est.cov) > 0)
        gt = rec.groundtruth.poses[np.argmin(np.abs(rec.groundtruth.t - frame.t))]
        errors.append(between(gt, est.pose))
    e = np.abs(np.array(errors))
    # 5 s from a start sigma of 0.3 m: the localizer must stay on the lane
    assert np.max(np.hypot(e[:, 0], e[:, 1])) < 0.6
    assert np.mean(e[-60:, 1]) < 0.10          # lateral MAE over the last 2 s, m
    assert np.mean(e[-60:, 2]) < 0.03          # heading MAE over the last 2 s, rad


def test_reported_covariance_carries_the_map_error(sim_clip):
    """The map's own error (backend.map_sigma_*) is added to what is reported, never fused: with the
    same seed the pose is identical and the covariance differs by exactly the map covariance."""
    rec = read_recording(sim_clip)
    runs = {}
    for sx, syaw in ((0.0, 0.0), (0.05, 0.01)):
        cfg = load_config(None, [f"backend.map_sigma_xy={sx}", f"backend.map_sigma_yaw={syaw}"])
        loc = Localizer(cfg, rec.camera, rec.load_map(), rec.start_pose, rec.start_sigma, backend="kalman")
        runs[sx] = [loc.process(f.image, f.t) for f in rec.frames(0, 15)]
    for a, b in zip(runs[0.0], runs[0.05]):
        np.testing.assert_allclose(a.pose, b.pose)
        np.testing.assert_allclose(b.cov - a.cov, np.diag([0.05 ** 2, 0.05 ** 2, 0.01 ** 2]), atol=1e-12)
    assert set(loc.timer.samples) >= {"bev", "lanes", "vo", "pf", "backend"}


@pytest.mark.parametrize("backend", ["odometry", "kalman", "isam2"])
def test_localize_writes_results(sim_clip, tmp_path, backend):
    rec = read_recording(sim_clip)
    out = tmp_path / backend
    out.mkdir()
    summary = localize_recording(rec, load_config(), out, backend=backend, max_frames=60, progress=False)
    traj = read_tum(out / "trajectory.tum")
    assert len(traj) == 60 == summary["frames"]
    assert traj.cov is not None and np.all(np.isfinite(traj.cov))
    for name in ("config.yaml", "summary.json", "metrics.json", "metrics.md", "particles.npz"):
        assert (out / name).is_file(), name
    assert load_config(out / "config.yaml") == load_config()
    m = json.loads((out / "summary.json").read_text())["metrics"]
    assert m["ate"]["translation_m"]["max"] < 1.0
    spread = summary["pf_spread"]  # the particle cloud's own spread, beside the back end's sigmas
    assert 0 < spread["lateral_m"] < 0.5 and 0 < spread["heading_rad"] < 0.2


def test_results_folder_refuses_overwrite(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "trajectory.tum").write_text("# x\n")
    with pytest.raises(ResultsExistError, match="pass --overwrite"):
        results_folder(out)
    assert results_folder(out, overwrite=True) == out
    made = results_folder(None, parent=tmp_path / "results", name="x")
    assert made.parent == tmp_path / "results" and (tmp_path / "results" / "latest").resolve() == made.resolve()


def test_cli_localize_and_refusal(sim_clip, tmp_path):
    runner = CliRunner()
    out = tmp_path / "cli"
    res = runner.invoke(app, ["localize", str(sim_clip), "--backend", "kalman", "--out", str(out), "--max-frames", "20"])
    assert res.exit_code == 0, res.output
    assert len(read_tum(out / "trajectory.tum")) == 20
    res = runner.invoke(app, ["localize", str(sim_clip), "--out", str(out), "--max-frames", "5"])
    assert res.exit_code == 1 and "already exists" in res.output
    res = runner.invoke(app, ["localize", str(sim_clip), "--backend", "magic", "--out", str(tmp_path / "m")])
    assert res.exit_code == 1 and "unknown back end 'magic'" in res.output


def test_input_source_checks(sim_clip):
    with pytest.raises(ValueError, match="exactly one of"):
        input_source(None)
    with pytest.raises(ValueError, match="need --camera-file, --map and --start"):
        input_source(None, video=sim_clip / "v.mp4")
    rec = input_source(sim_clip, start="1,2,0.5")
    np.testing.assert_allclose(rec.start_pose, [1, 2, 0.5])
    with pytest.raises(ValueError, match="--start must be 'x,y,yaw'"):
        input_source(sim_clip, start="1,2")


def test_smooth_uses_the_same_factors_in_batch(sim_clip, tmp_path):
    from fgloc.pipeline import smooth_recording
    rec = read_recording(sim_clip)
    s = smooth_recording(rec, load_config(), tmp_path, max_frames=90, progress=False)
    smoothed, online = read_tum(tmp_path / "trajectory.tum"), read_tum(tmp_path / "online.tum")
    assert len(smoothed) == len(online) == 90 and s["backend"] == "smooth"
    assert smoothed.cov is not None and np.all(np.linalg.eigvalsh(smoothed.cov) > 0)
    batch, live = s["metrics"]["ate"]["translation_m"]["rmse"], s["online_metrics"]["ate"]["translation_m"]["rmse"]
    assert batch <= 1.1 * live + 0.01, (batch, live)  # smoothing sees the future: no worse than online


def test_stale_timestamp_is_dropped_not_fused(sim_clip):
    rec = read_recording(sim_clip)
    loc = Localizer(load_config(), rec.camera, rec.load_map(), rec.start_pose, rec.start_sigma)
    f0, f1 = rec[0], rec[1]
    first = loc.process(f0.image, f0.t)
    again = loc.process(f1.image, f0.t)  # a live stream repeating a stamp
    assert again.dropped and "does not advance" in again.events[0]
    np.testing.assert_array_equal(again.pose, first.pose)
    assert not loc.process(f1.image, f1.t).dropped


def test_localize_a_video_file(sim_clip, tmp_path):
    """`fgloc localize --video PATH --camera-file --map --start`: a plain video plus a camera.yaml."""
    import cv2
    rec = read_recording(sim_clip)
    video = tmp_path / "drive.avi"
    vw = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30, (rec.camera.width, rec.camera.height))
    for f in rec.frames(0, 40):
        vw.write(f.image)
    vw.release()
    start = ",".join(f"{v:.6f}" for v in rec.start_pose)
    out = tmp_path / "run"
    res = CliRunner().invoke(app, ["localize", "--video", str(video), "--camera-file", str(sim_clip / "camera.yaml"),
                                   "--map", str(rec.map_path), "--start", start, "--backend", "kalman", "--out", str(out)])
    assert res.exit_code == 0, res.output
    traj = read_tum(out / "trajectory.tum")
    assert len(traj) == 40
    np.testing.assert_allclose(np.diff(traj.t), 1 / 30, atol=1e-4)  # stamped from the video's frame rate
    end = rec.groundtruth.poses[39]
    assert np.hypot(*(traj.poses[-1, :2] - end[:2])) < 0.5  # same drive, same place (m)


def _events(folder, config_overrides=()):
    """(frame index, event) of every event a Localizer run over ``folder`` logs."""
    rec = read_recording(folder)
    loc = Localizer(load_config(None, list(config_overrides)), rec.camera, rec.load_map(), rec.start_pose,
                    rec.start_sigma)
    return [(i, e) for i, f in enumerate(rec.frames()) for e in loc.process(f.image, f.t).events]


def test_missing_paint_and_a_wrong_map_are_logged(sim_clip, tmp_path):
    """Faults only the measurement side sees: a stretch without paint, and a stretch of map whose
    lines are 0.5 m off (the PF's pose then disagrees with the odometry, so the gate refuses it)."""
    from fgloc.faults import apply_faults, read_faults
    clean = _events(sim_clip)
    assert not [e for _, e in clean if "paint" in e or "odometry" in e], clean
    # the clip has a natural 2 s stretch without paint in view (frames ~70-134): logged at 1 s ...
    short = ["monitor.no_paint_s=1.0"]
    natural = [i for i, e in _events(sim_clip, short) if e.startswith("no lane paint seen")]
    assert len(natural) == 1
    # ... and 0.5 s or more earlier when the paint before it is erased too
    paint = apply_faults(sim_clip, tmp_path / "paint", ["paint:s=2.0,length=20"], progress=False)
    first, last = read_faults(paint)["faults"][0]["frames"][0]
    lost = [i for i, e in _events(paint, short) if e.startswith("no lane paint seen")]
    assert len(lost) == 1 and first < lost[0] <= last and lost[0] <= natural[0] - 15, (lost, natural)
    wrong = apply_faults(sim_clip, tmp_path / "wrong", ["map-wrong:s=2.0,length=10,shift=0.5"], progress=False)
    first, last = read_faults(wrong)["faults"][0]["frames"][0]
    hits = [i for i, e in _events(wrong) if "odometry" in e or "matched the map badly" in e]
    assert hits and first <= hits[0] <= last, (hits, first, last)


def test_a_back_end_solver_failure_is_one_event_and_the_run_goes_on(sim_clip):
    """gtsam raising inside the iSAM2 update (an ill-posed window, as on the lost Duckietown run) is reported
    once as an event; the back end restarts at its prediction and the run ends where the vehicle is."""
    rec = read_recording(sim_clip)
    loc = Localizer(load_config(None), rec.camera, rec.load_map(), rec.start_pose, rec.start_sigma)
    solver, real_update, calls = loc.backend.solver, loc.backend.solver.update, []

    def failing_update(*args):
        calls.append(1)
        if len(calls) == 40:
            raise RuntimeError("Indeterminant linear system detected while working near variable 40")
        return real_update(*args)

    solver.update = failing_update
    frames = list(rec.frames())
    events = [(i, e) for i, f in enumerate(frames) for e in loc.process(f.image, f.t).events]
    failed = [i for i, e in events if e.startswith("back end: the solver failed")]
    assert loc.backend.n_restarts == 1 and len(failed) == 1 and loc.backend.solver is not solver
    end = rec.groundtruth.poses[np.argmin(np.abs(rec.groundtruth.t - frames[-1].t))]
    assert np.hypot(*(loc.backend.estimate()[0][:2] - end[:2])) < 0.3, "the restarted back end lost the track"


def test_pf_seed_comes_from_the_config_unless_given(sim_clip):
    """pf.seed seeds the particle filter (eval/bench_mapping.py --pf-seeds repeats runs with it); an explicit
    seed argument wins."""
    rec = read_recording(sim_clip)
    def cloud(cfg, **kw):
        return Localizer(cfg, rec.camera, rec.load_map(), rec.start_pose, rec.start_sigma, **kw).pf.poses.copy()
    a, b = cloud(load_config()), cloud(load_config(None, ["pf.seed=1"]))
    assert not np.allclose(a, b)
    assert np.allclose(cloud(load_config(None, ["pf.seed=1"]), seed=0), a)
    assert np.allclose(cloud(load_config(None, ["pf.seed=1"])), b)


def test_a_guess_across_a_turn_begun_in_a_gap_is_covered_only_with_the_curvature_term():
    """MotionFallback over a 0.9 s gap after straight driving at 0.4 m/s, while the car turned on an arc
    of radius 0.5 m (as the Duckiebot did in its second stall): the constant-velocity guess goes straight.
    With ``curvature`` 0 its sigmas (relative to the guessed motion) put the true motion far outside
    (Mahalanobis > 10 sigma); with curvature 4 / m it is inside the 99.9 % bound (3 dof)."""
    from fgloc.localizer import MotionFallback
    from fgloc.odometry import OdometryStep

    dt, v, radius = 0.9, 0.4, 0.5
    yaw = v * dt / radius                                     # 0.72 rad turned in the gap
    truth = np.array([radius * np.sin(yaw), radius * (1 - np.cos(yaw)), yaw])
    d2 = {}
    for k in (0.0, 4.0):
        m = MotionFallback(0.01, 0.05, curvature=k)
        m.step(0.0, None)
        good = OdometryStep(t=0.033, dt=0.033, delta=np.array([v * 0.033, 0.0, 0.0]), cov=np.eye(3) * 1e-6,
                            n_inliers=100, ok=True)
        m.step(0.033, good)
        guess, cov = m.step(0.033 + dt, None)
        assert guess == pytest.approx([v * dt, 0.0, 0.0])     # straight on at the last speed
        r = truth - guess
        d2[k] = float(r @ np.linalg.solve(cov, r))
    assert d2[0.0] > 100.0
    assert d2[4.0] < 16.27


def test_the_guess_over_a_gap_takes_the_mean_velocity_of_the_window():
    """Ten good steps of 13 mm, yaw alternating +1.7 / -0.3 deg (a VO's per-step yaw noise around a gentle
    turn), then a 0.75 s gap: with ``window`` 0 the guess extrapolates the last step's yaw rate (+1.7 deg per
    33 ms: 39 deg over the gap); with ``window`` 0.3 s the mean of the steps in it (+0.7 deg per step: 16 deg),
    the same forward speed either way."""
    from fgloc.localizer import MotionFallback
    from fgloc.odometry import OdometryStep

    dt, gap = 0.033, 0.75
    yaws = np.radians([1.7 if k % 2 else -0.3 for k in range(10)])
    guesses = {}
    for window in (0.0, 0.3):
        m = MotionFallback(0.01, 0.05, window=window)
        m.step(0.0, None)
        for k, yaw in enumerate(yaws):
            t = (k + 1) * dt
            m.step(t, OdometryStep(t=t, dt=dt, delta=np.array([0.013, 0.0, yaw]), cov=np.eye(3) * 1e-6,
                                   n_inliers=100, ok=True))
        guesses[window], _ = m.step(10 * dt + gap, None)
    assert guesses[0.0] == pytest.approx([0.013 / dt * gap, 0.0, yaws[-1] / dt * gap])
    assert guesses[0.3] == pytest.approx([0.013 / dt * gap, 0.0, np.radians(0.7) / dt * gap], rel=1e-6)


def test_localize_keeps_every_event_in_events_csv(sim_clip, tmp_path):
    """A blind spell (black frames) is reported frame by frame: each of the Localizer's events is a row of
    events.csv (frame, time, text) and summary.json counts them by kind."""
    import csv

    from fgloc.faults import apply_faults
    from fgloc.localizer import event_kind
    faulty = apply_faults(sim_clip, tmp_path / "black", ["black:t=1.0,seconds=0.5"], progress=False)
    out = tmp_path / "run"
    out.mkdir()
    summary = localize_recording(read_recording(faulty), load_config(), out, backend="isam2", progress=False)
    with (out / "events.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    black = [r for r in rows if "black" in r["event"]]
    assert len(black) >= 5 and all(0.9 <= float(r["t"]) - read_recording(faulty).timestamps[0] <= 1.6 for r in black)
    counts = {}
    for r in rows:
        counts[event_kind(r["event"])] = counts.get(event_kind(r["event"]), 0) + 1
    assert summary["events"] == counts and json.loads((out / "summary.json").read_text())["events"] == counts


def test_after_unfused_updates_the_posterior_is_fused_not_decorrelated(sim_clip):
    """The PF cloud before an update holds every mask since the start; the graph got only the fused ones.
    After updates that were not fused (the dense cloud that bridges a 1 s black spell, not settled yet) the
    first fused update must be the posterior itself (no prior to divide out), every later one decorrelated."""
    rec = read_recording(sim_clip)
    loc = Localizer(load_config(None), rec.camera, rec.load_map(), rec.start_pose, rec.start_sigma)
    real_add, calls = loc.backend.add_measurement, []

    def add(t, pose, cov, **kw):
        calls.append((t, kw.get("prior") is not None))
        return real_add(t, pose, cov, **kw)

    loc.backend.add_measurement = add
    expect_prior, n_unfused = True, 0  # the start cloud is the back end's own prior
    for i, f in enumerate(rec.frames()):
        n = len(calls)
        est = loc.process(np.zeros_like(f.image) if 60 <= i < 90 else f.image, f.t)
        if len(calls) > n:
            assert calls[-1][1] == expect_prior, f"t={est.t}: decorrelated={calls[-1][1]}, expected {expect_prior}"
            expect_prior = True
        elif est.pf is not None and est.pf.updated:
            expect_prior, n_unfused = False, n_unfused + 1
    assert n_unfused and not all(p for _, p in calls), "the spell must be followed by unfused updates"
    assert sum(p for _, p in calls) > len(calls) // 2


def test_a_pf_gone_to_a_look_alike_is_pulled_back_not_followed(sim_clip):
    """The particle cloud moved 4 m along the straight at frame 20 (a relocalisation onto a look-alike: the
    same lines) while the graph is right. The gate refuses its poses; after ``backend.gate_reset_after`` of
    them in a row the reset ("the filter is consistently elsewhere") must not force them in from further than
    ``backend.gate_reset_max_sigmas``: the PF is taken to be lost, recentred on the graph, and comes back.
    Without the limit the graph follows it."""
    rec = read_recording(sim_clip)

    def run(limit):
        cfg = load_config(None, ["backend.gate_reset_after=5", f"backend.gate_reset_max_sigmas={limit}"])
        loc = Localizer(cfg, rec.camera, rec.load_map(), rec.start_pose, rec.start_sigma)
        graph, pf, events = [], [], []
        for i, f in enumerate(rec.frames()):
            if i == 20:
                loc.pf.poses[:, 1] += 4.0  # the clip drives north here
            est = loc.process(f.image, f.t)
            gt = rec.groundtruth.poses[np.argmin(np.abs(rec.groundtruth.t - f.t))]
            graph.append(np.hypot(*(est.pose[:2] - gt[:2])))
            pf.append(np.hypot(*(est.pf.pose[:2] - gt[:2])))
            events += [(i, e) for e in est.events if e.startswith("PF consistently")]
        return np.array(graph), np.array(pf), events, loc.backend.stats

    graph, pf, events, stats = run(30)
    assert pf[20] > 3.5 and graph.max() < 0.3 and stats.gate_forced == 0
    assert len(events) == 1 and 20 < events[0][0] < 40, events
    assert pf[events[0][0] + 5:].max() < 0.3, "the PF was not pulled back"
    graph, pf, events, stats = run("null")
    assert not events and stats.gate_forced > 0 and graph.max() > 1.0, "without the limit the graph follows"


def test_with_the_planned_route_a_gap_at_the_junction_follows_its_branch(sim_clip, tmp_path):
    """1 s of frames dropped 9 m into the clip, just before lap-left parts from lap-right: the back ends' constant-
    velocity guess drives straight on and the PF's bridge splits over both branches. With ``pf.route`` lap-left
    the bridge stays on the clip's branch and the back ends take its motion as their guess: the error after the
    gap halves (measured 1.90 -> 0.93 m max, heading at the first frame after it -0.19 -> 0.08 rad)."""
    from fgloc.faults import apply_faults
    rec = read_recording(apply_faults(sim_clip, tmp_path / "gap", ["gap:s=9.0,seconds=1.0"], progress=False))

    def run(sets):
        loc = Localizer(load_config(None, sets), rec.camera, rec.load_map(), rec.start_pose, rec.start_sigma)
        out = []
        for f in rec.frames():
            est = loc.process(f.image, f.t)
            gt = rec.groundtruth.poses[np.argmin(np.abs(rec.groundtruth.t - f.t))]
            out.append((f.t, np.hypot(*(est.pose[:2] - gt[:2])), est.pose[2] - gt[2]))
        e = np.array(out)
        after = np.flatnonzero(np.diff(e[:, 0]) > 0.5)[0] + 1  # the first frame after the gap
        return e[after:, 1].max(), abs(e[after, 2])

    straight_max, straight_yaw = run([])
    route_max, route_yaw = run(["pf.route=lap-left"])
    assert straight_max > 1.5 and straight_yaw > 0.15
    assert route_max < 1.2 and route_yaw < 0.12
