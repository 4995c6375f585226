"""Map building: accumulation, chamfer comparison, pose graph with robust closures, loop verification and
the whole build on a small synthetic loop (masks rendered from a drawn map at true poses, odometry with
injected drift). No camera rendering: the whole file runs in well under a minute."""
from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from fgloc.bev import BevGrid
from fgloc.cli import app
from fgloc.config import load_config
from fgloc.formats.maps import LaneMap, read_map
from fgloc.formats.trajectory import Trajectory, read_tum
from fgloc.geometry import between, compose, inverse, to_matrix, transform_points
from fgloc.mapping import (
    MapGrid,
    PackedMasks,
    Track,
    accumulate,
    build_map,
    chamfer_summary,
    odometry_error_growth,
    paint_distances,
    write_build,
)
from fgloc.mapping.accumulate import observed_region, within_range
from fgloc.mapping.loops import Candidate, path_length, verify
from fgloc.mapping.posegraph import Closure, odometry_sigmas, optimise

BEV = BevGrid()  # the default 300 x 300 kart BEV, 0.02 m/px


def loop_path(step: float = 0.5) -> np.ndarray:
    """(N, 3) poses every ``step`` m around a 40 x 24 m rounded rectangle, counter-clockwise."""
    a, b = 20.0, 12.0  # a squircle: straight-ish sides, rounded corners
    t = np.linspace(0, 2 * np.pi, 4000, endpoint=False)
    xy = np.stack([a * np.sign(np.cos(t)) * np.abs(np.cos(t)) ** 0.5, b * np.sign(np.sin(t)) * np.abs(np.sin(t)) ** 0.5], -1)
    s = path_length(np.column_stack([xy, np.zeros(len(xy))]))
    q = np.arange(0, s[-1], step)
    x, y = np.interp(q, s, xy[:, 0]), np.interp(q, s, xy[:, 1])
    yaw = np.arctan2(np.gradient(y), np.gradient(x))
    return np.column_stack([x, y, yaw])


def drawn_map(path: np.ndarray, res: float = 0.02) -> LaneMap:
    """Lane lines 1.5 m left and right of the path, a dashed centre line, and irregular cross bars so that
    every place looks different."""
    grid = MapGrid.around(path[:, :2], res, 6.0)
    img = np.zeros(grid.shape, np.uint8)
    A = grid.pixel_from_frame()
    def px(xy):
        return np.rint((xy @ A[:2, :2].T + A[:2, 2]) * 8).astype(np.int32)
    n = np.column_stack([-np.sin(path[:, 2]), np.cos(path[:, 2])])
    for off in (1.5, -1.5):
        cv2.polylines(img, [px(path[:, :2] + off * n)], True, 255, int(0.1 / res), cv2.LINE_AA, 3)
    rng = np.random.default_rng(3)
    k = 0
    while k < len(path) - 6:  # dashes 1-3 m long with 1-3 m gaps
        n_on = int(rng.integers(2, 7))
        cv2.line(img, *px(path[[k, k + n_on], :2]), 255, int(0.1 / res), cv2.LINE_AA, 3)
        k += n_on + int(rng.integers(2, 7))
    for k in rng.choice(len(path), 9, replace=False):
        off = rng.uniform(0.2, 1.4)
        cv2.line(img, *px(path[[k, k], :2] + np.outer([off, -1.5], n[k])), 255, int(0.3 / res), cv2.LINE_AA, 3)
    return LaneMap(np.where(img > 127, 255, 0).astype(np.uint8), res, grid.origin)


def render_mask(m: LaneMap, pose: np.ndarray, bev: BevGrid = BEV) -> np.ndarray:
    """The BEV lane mask a perfect detector sees at ``pose``: one inverse warp of the map."""
    M = m.world_to_pixel_matrix() @ to_matrix(pose) @ bev.vehicle_from_pixel()  # BEV px -> map px
    return cv2.warpAffine(m.image, M[:2], (bev.width, bev.height), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)


def drifted(poses: np.ndarray, yaw_per_m: float, scale: float) -> np.ndarray:
    """Dead reckoning of the true steps with a heading bias per metre and a scale error."""
    out = [poses[0]]
    for k in range(1, len(poses)):
        d = between(poses[k - 1], poses[k])
        dist = np.hypot(d[0], d[1])
        out.append(compose(out[-1], np.array([d[0] * scale, d[1] * scale, d[2] + yaw_per_m * dist])))
    return np.array(out)


def synthetic_track(laps: float, yaw_per_m: float = 0.001, scale: float = 1.005, noise: float = 0.01, seed: int = 0,
                    start: int = 0, name: str = "synthetic"):
    path = loop_path()
    n = int(laps * len(path))
    true = path[(start + np.arange(n)) % len(path)]
    m = drawn_map(path)
    rng = np.random.default_rng(seed)
    masks = PackedMasks(BEV.shape)
    for p in true:
        mk = render_mask(m, p)
        mk[rng.random(BEV.shape) < noise] = 255  # speckle false positives
        masks.append(mk)
    t = np.arange(n) * 0.1
    odo = drifted(true, yaw_per_m, scale)
    track = Track(name, t, odo, masks, observed_region(None, BEV.shape), (true[0], np.diag([1e-4, 1e-4, 1e-6])),
                  Trajectory(t, true), {})
    return track, true, m


def small_cfg(*extra: str):
    return load_config(None, ["mapping.frame_step=1", "mapping.keyframe_spacing_m=3.0", "mapping.submap_length_m=14.0",
                              "mapping.min_separation_m=30.0", "mapping.gate_radius_m=10.0",
                              "mapping.max_correction_m=4.0", *extra])


def test_accumulation_recovers_paint_and_washes_out_speckles():
    path = loop_path()[:60]  # 30 m of the loop
    m = drawn_map(loop_path())
    rng = np.random.default_rng(1)
    masks = []
    for p in path:
        mk = render_mask(m, p)
        mk[rng.random(BEV.shape) < 0.03] = 255
        masks.append(mk)
    grid = MapGrid.around(path[:, :2], 0.02, 9.0)
    acc = accumulate(grid, BEV, path, masks, [observed_region(None, BEV.shape)] * len(path))
    prob = acc.probability(3.0)
    built = LaneMap(np.where(prob >= 0.4, 255, 0).astype(np.uint8), grid.resolution, grid.origin)
    s = chamfer_summary(paint_distances(built, m, acc.obs >= 3.0))
    assert s["built_to_truth_p95_m"] <= 0.02 + 1e-6   # no speckle survives (3 % noise per frame)
    assert s["truth_to_built_median_m"] <= 0.02 + 1e-6
    assert s["truth_to_built_p95_m"] <= 0.05


def test_within_range_keeps_only_the_near_bev():
    seen = observed_region(None, BEV.shape)
    assert within_range(seen, BEV, None) is seen
    near = within_range(seen, BEV, 4.0)
    x = BEV.x_max - (np.arange(BEV.shape[0]) + 0.5) * BEV.resolution  # vehicle x of each BEV row
    assert np.all(near[x <= 4.0] == 1) and np.all(near[x > 4.0] == 0)
    # accumulated from the origin, a cross bar 3 m ahead is mapped and one 6 m ahead is not even observed
    mask = np.zeros(BEV.shape, np.uint8)
    for ahead in (3.0, 6.0):
        mask[np.abs(x - ahead) < 0.1] = 255
    grid = MapGrid((0.0, -4.0), 0.02, (400, 500))
    acc = accumulate(grid, BEV, np.zeros((1, 3)), [mask], [near])
    def px(xy):
        return np.rint(grid.pixel_from_frame()[:2] @ [xy[0], xy[1], 1]).astype(int)
    (c3, r3), (c6, r6) = px((3.0, 0.0)), px((6.0, 0.0))
    assert acc.hits[r3, c3] > 0.5 and acc.obs[r3, c3] > 0.5
    assert acc.obs[r6, c6] == 0 and acc.hits[r6, c6] == 0


def test_paint_distance_of_a_shifted_map():
    m = drawn_map(loop_path())
    shifted = LaneMap(m.image, m.resolution, (m.origin[0] + 0.06, m.origin[1]))  # 3 px east
    s = chamfer_summary(paint_distances(shifted, m))
    assert s["both_p95_m"] == pytest.approx(0.06, abs=0.021)  # lines across x are off by 6 cm, along x by 0
    assert s["both_median_m"] <= 0.061


def test_packed_masks_round_trip():
    rng = np.random.default_rng(0)
    mk = np.where(rng.random((30, 40)) < 0.3, 255, 0).astype(np.uint8)
    pm = PackedMasks(mk.shape)
    pm.append(mk)
    assert np.array_equal(pm[0], mk)
    with pytest.raises(ValueError, match="cannot join"):
        pm.extend(PackedMasks((3, 3)))


def square_chain(n_side: int = 25, step: float = 1.0) -> np.ndarray:
    poses = [np.zeros(3)]
    for k in range(4 * n_side):
        turn = np.pi / 2 if (k + 1) % n_side == 0 else 0.0
        poses.append(compose(poses[-1], np.array([step, 0.0, turn])))
    return np.array(poses)


def test_pose_graph_closure_removes_drift_and_ignores_a_false_closure():
    cfg = load_config().mapping
    true = square_chain()
    odo = drifted(true, 0.004, 1.02)
    rec = np.zeros(len(true), int)
    prior = [(0, true[0], np.diag([1e-6, 1e-6, 1e-8]))]
    good = [Closure(0, len(true) - 1, between(true[0], true[-1]))]
    end_before = np.hypot(*(odo[-1, :2] - true[-1, :2]))
    opt, stats = optimise(odo, rec, prior, good, cfg)
    end_after = np.hypot(*(opt[-1, :2] - true[-1, :2]))
    assert end_before > 1.0
    assert end_after < 0.05 * end_before
    assert stats["error_after"] < stats["error_before"]
    # two laps, a true closure every 10 m plus a wrong one (5 m off): GNC gives it weight 0
    true2 = np.concatenate([true, square_chain()[1:]])
    odo2, rec2 = drifted(true2, 0.004, 1.02), np.zeros(len(true2), int)
    n = len(true) - 1
    good2 = [Closure(k, k + n, between(true2[k], true2[k + n])) for k in range(0, n + 1, 10)]
    opt2, _ = optimise(odo2, rec2, prior, good2, cfg)
    bad = good2 + [Closure(10, 60, between(true2[10], true2[60]) + np.array([5.0, 0, 0]))]
    opt_bad, stats = optimise(odo2, rec2, prior, bad, cfg)
    w = stats["gnc_weights"]
    assert min(w[:-1]) > 0.5 and w[-1] < 0.1, w
    assert np.max(np.hypot(*(opt_bad[:, :2] - opt2[:, :2]).T)) < 0.2  # of the 5 m the bad closure claims
    # a fixed Cauchy kernel from the odometry start switches the lone true closure off (why gnc is the default)
    cauchy = cfg.model_copy(update={"robust_kernel": "cauchy"})
    opt_c, _ = optimise(odo, rec, prior, good, cauchy)
    assert np.hypot(*(opt_c[-1, :2] - true[-1, :2])) > 0.5 * end_before


def test_bridged_odometry_step_takes_the_closure_correction():
    """One step of a square loop is a VO bridge that got the turn 0.2 rad wrong (all else exact). Told which
    step was guessed (``bridged``, s), the graph puts the closure's correction there and the loop comes out
    true; treated as measured, the correction is spread over every step and the map stays bent."""
    cfg = load_config(None, ["mapping.odometry_bridge_sigma=[0.1,1.0]"]).mapping
    assert np.allclose(odometry_sigmas(np.array([0.3, 0.4, 0.0]), cfg, 0.5) ** 2,
                       odometry_sigmas(np.array([0.3, 0.4, 0.0]), cfg) ** 2 + np.array([0.05, 0.05, 0.5]) ** 2)
    true = square_chain()
    k = 30  # the step into node k+1 was guessed
    odo = [true[0]]
    for i in range(1, len(true)):
        d = between(true[i - 1], true[i]) + (np.array([0.0, 0.0, 0.2]) if i == k + 1 else 0.0)
        odo.append(compose(odo[-1], d))
    odo, rec = np.array(odo), np.zeros(len(true), int)
    prior = [(0, true[0], np.diag([1e-6, 1e-6, 1e-8]))]
    closure = [Closure(0, len(true) - 1, between(true[0], true[-1]))]
    bridged = np.zeros(len(true))
    bridged[k + 1] = 0.2
    err = {}
    for label, b in (("flagged", bridged), ("unflagged", None)):
        opt, _ = optimise(odo, rec, prior, closure, cfg, bridged=b)
        err[label] = float(np.max(np.hypot(*(opt[:, :2] - true[:, :2]).T)))
    assert err["flagged"] < 0.05, err                  # measured 1.3 cm
    assert err["unflagged"] > 10 * err["flagged"], err  # measured 0.86 m


def test_odometry_error_growth_tells_jitter_from_a_random_walk():
    rng = np.random.default_rng(5)
    true = np.concatenate([square_chain(), square_chain()[1:]])  # 200 steps of 1 m
    jitter = true + np.column_stack([np.zeros((len(true), 2)), rng.normal(0, 0.002, len(true))])  # does not add up
    walk = [true[0]]  # every step's heading error stays in all later poses
    for k in range(1, len(true)):
        d = between(true[k - 1], true[k]) + np.array([0.0, 0.0, rng.normal(0, 0.002)])
        walk.append(compose(walk[-1], d))
    j = {r["steps"]: r for r in odometry_error_growth(jitter, true, (1, 4, 16, 64))}
    w = {r["steps"]: r for r in odometry_error_growth(np.array(walk), true, (1, 4, 16, 64))}
    assert j[1]["path_m"] == pytest.approx(1.0) and j[64]["path_m"] == pytest.approx(64.0)
    assert j[1]["yaw_std_rad"] == pytest.approx(0.002 * np.sqrt(2), rel=0.2)
    assert j[64]["yaw_std_rad"] == pytest.approx(j[1]["yaw_std_rad"], rel=0.3)  # jitter: flat
    assert w[64]["yaw_std_rad"] > 4 * w[1]["yaw_std_rad"]  # random walk: ~ sqrt(64) = 8x
    assert w[64]["lat_std_m"] > 4 * j[64]["lat_std_m"]  # and the heading walk bends the path sideways
    assert [r["steps"] for r in odometry_error_growth(jitter, true, (1, 10 ** 6))] == [1]


@pytest.fixture(scope="module")
def built():
    track, true, m = synthetic_track(1.35)
    cfg = small_cfg()
    return build_map([track], cfg, progress=False), track, true, m, cfg


def test_loop_is_closed_and_planted_candidate_rejected(built):
    result, _, true, _, _ = built
    r = result.report
    lap = path_length(true)[len(loop_path())]
    crossing = [c for c in r["closures"] if c["accepted"] and not c["planted"] and c["b_s_m"] > lap]
    assert len(crossing) >= 2, r["closures"]
    planted = r["planted_false_candidate"]
    assert planted is not None and not planted["accepted"], planted
    for c in crossing:  # every accepted closure agrees with the truth
        a, b = c["a_node"], c["b_node"]
        err = between(between(true[a], true[b]), np.array(c["relative"]))
        assert np.hypot(err[0], err[1]) < 0.15 and abs(err[2]) < np.radians(1.0)  # 0.5 % scale x ~20 m submaps


def test_closure_reduces_trajectory_error_and_map_matches_truth(built):
    result, _, _, m, _ = built
    err = result.report["trajectory_error"][0]
    before, after = err["before"]["translation_m"], err["after"]["translation_m"]
    assert before["max"] > 0.5
    assert after["max"] < 0.25 * before["max"]
    s = chamfer_summary(paint_distances(result.lane_map, m, result.observed))
    assert s["both_median_m"] < 0.10  # the 0.5 % odometry scale error is not observable by closures
    assert s["both_p95_m"] < 0.40


def test_verify_rejects_a_straight_slide_and_a_wrong_place(built):
    result, _, true, _, cfg = built
    subs = result.submaps
    # the same submap against itself, claimed 3 m off: coarse search finds the true place (correction 3 m)
    c = Candidate(0, 0, np.array([3.0, 0.0, 0.0]), 0.0, 100.0)
    v = verify(subs, c, cfg.mapping)
    assert v.accepted and v.correction_m == pytest.approx(3.0, abs=0.05)
    # two different places, proposed with the odometry's relative pose as the builder does: rejected
    far = max(range(len(subs)), key=lambda i: np.hypot(*(true[subs[i].node, :2] - true[subs[0].node, :2])))
    guess = between(subs[0].pose, subs[far].pose)
    v = verify(subs, Candidate(0, far, guess, 0.0, subs[far].s - subs[0].s, planted=True), cfg.mapping)
    assert not v.accepted and v.reason.startswith("fitness"), v.reason


def test_two_recordings_merge_through_cross_recording_closures():
    a, _, m = synthetic_track(0.6, name="first")
    b, _, _ = synthetic_track(0.6, yaw_per_m=-0.002, scale=0.995, seed=1, start=60, name="second")
    result = build_map([a, b], small_cfg(), progress=False)
    r = result.report
    cross = [c for c in r["closures"] if c["accepted"] and c["a_recording"] != c["b_recording"]]
    assert len(cross) >= 3, r["closures"]
    err = {e["recording"]: e for e in r["trajectory_error"]}
    assert err["second"]["after"]["translation_m"]["median"] < 0.5 * err["second"]["before"]["translation_m"]["median"]
    s = chamfer_summary(paint_distances(result.lane_map, m, result.observed))
    assert s["both_median_m"] < 0.06


def test_write_build_writes_a_readable_spec_map(built, tmp_path):
    result, _, _, _, cfg = built
    write_build(result, tmp_path / "map", cfg, ["synthetic"])
    m = read_map(tmp_path / "map")
    assert m.resolution == pytest.approx(0.02)
    assert np.array_equal(m.image, result.lane_map.image)
    assert (tmp_path / "map" / "probability.png").is_file() and (tmp_path / "map" / "report.json").is_file()


def test_cli_refuses_a_bad_anchor(tmp_path):
    r = CliRunner().invoke(app, ["build-map", str(tmp_path), "--out", str(tmp_path / "m"), "--anchor", "middle"])
    assert r.exit_code != 0
    assert "--anchor must be one of" in r.output


def test_duckietown_masks_accumulated_on_ground_truth_poses_match_the_town_map():
    """Real data: BEV lane masks of the first 300 frames (every 3rd) accumulated at the GT poses land on the
    town map's tape (the GT itself is good to 3-4 cm; y < 0 poses are a known watchtower error, not used)."""
    import dataclasses
    from pathlib import Path

    from conftest import data_path

    from fgloc.bev import BevWarper
    from fgloc.formats.camera import read_camera
    from fgloc.formats.recording import read_recording
    from fgloc.lanes import LaneDetector
    from fgloc.mapping.build import map_grid_for
    from fgloc.metrics import interpolate_poses

    root = data_path("duckietown-autobot04")
    cam = Path(__file__).resolve().parents[1] / "configs" / "cameras" / "duckietown-autobot04.yaml"
    rec = read_recording(root)
    if cam.is_file():
        rec = dataclasses.replace(rec, camera=read_camera(cam))
    cfg = load_config(Path(__file__).resolve().parents[1] / "eval" / "mapping_duckietown.yaml")
    bev = BevGrid.from_config(cfg.bev)
    warper, lanes = BevWarper(rec.camera, bev), LaneDetector(cfg.lanes)
    frames = [f for f in rec.frames(0, 300) if f.index % 3 == 0]
    poses, ok = interpolate_poses(rec.groundtruth.t, rec.groundtruth.poses, np.array([f.t for f in frames]))
    keep = ok & (poses[:, 1] >= 0)
    masks = [lanes.mask(warper.warp(f.image), warper.valid) for f, k in zip(frames, keep) if k]
    seen = observed_region(warper.valid, bev.shape, cfg.mapping.valid_erode_px)
    grid = map_grid_for(poses[keep], bev, 0.005, 0.2)
    acc = accumulate(grid, bev, poses[keep], masks, [seen] * len(masks))
    prob = acc.probability(cfg.mapping.min_observations)
    built = LaneMap(np.where(prob >= cfg.mapping.paint_threshold, 255, 0).astype(np.uint8), grid.resolution, grid.origin)
    s = chamfer_summary(paint_distances(built, read_map(root / "map"), acc.obs >= cfg.mapping.min_observations))
    assert s["built_to_truth_median_m"] < 0.04, s  # measured 2.5 cm (BEV calibration and GT limit it)
    assert s["both_median_m"] < 0.03, s            # measured 1.4 cm


def test_anchor_fit_recovers_a_known_transform_from_noisy_points(tmp_path):
    from fgloc.mapping.anchor import fit_anchor, read_anchor_points

    rng = np.random.default_rng(7)
    T = np.array([0.094, -0.031, np.radians(0.4)])  # built -> chosen frame, the size of a start-pose error
    built = rng.uniform(-20, 20, (5, 2))
    target = compose(np.broadcast_to(T, (5, 3)), np.column_stack([built, np.zeros(5)]))[:, :2]
    target += rng.normal(0, 0.005, target.shape)  # 5 mm marking noise
    csv = tmp_path / "points.csv"
    csv.write_text("x_built,y_built,x_map,y_map  # header\n" + "\n".join(
        ",".join(f"{v:.4f}" for v in row) for row in np.column_stack([built, target])) + "\n", encoding="utf-8")
    fit = fit_anchor(read_anchor_points(csv))
    assert np.hypot(*(fit.transform[:2] - T[:2])) < 0.01
    assert abs(fit.transform[2] - T[2]) < np.radians(0.05)
    assert 0.001 < fit.residuals.max() < 0.02  # the noise shows up as residual, nothing more
    moved = fit.apply(np.array([[built[0, 0], built[0, 1], 0.3]]))[0]
    assert np.hypot(*(moved[:2] - target[0])) < 0.02 and moved[2] == pytest.approx(0.3 + T[2], abs=1e-3)


def test_anchor_fit_refuses_too_few_or_degenerate_points():
    from fgloc.mapping.anchor import fit_anchor

    with pytest.raises(ValueError, match="at least 2 points"):
        fit_anchor(np.array([[1.0, 2.0, 1.1, 2.0]]))
    with pytest.raises(ValueError, match="degenerate"):
        fit_anchor(np.array([[1.0, 2.0, 1.1, 2.0], [1.0, 2.01, 1.1, 2.01]]))


def test_anchor_points_place_the_map_and_straighten_its_shape(built):
    """Points marked on a start-anchored build (8 nodes: their built position, their true position in a
    frame moved by T) place the rebuilt map in that frame and pull the drifted shape (scale 1.005) in."""
    result, track, true, _, cfg = built
    T = np.array([0.3, -0.2, np.radians(2.0)])
    nodes = np.linspace(0, len(true) - 1, 8).astype(int)
    target = compose(np.broadcast_to(T, (8, 3)), true[nodes])[:, :2]
    anchored = build_map([track], cfg, progress=False, anchor_points=np.column_stack([result.optimised[nodes, :2],
                                                                                     target]))
    f = anchored.report["anchor_points"]
    assert [p["node"] for p in f["points"]] == nodes.tolist()
    assert f["rmse_m"] < 0.5 * f["rigid_rmse_m"] and f["rmse_m"] < 0.03, f  # the graph bends to the points
    moved_true = compose(np.broadcast_to(T, true.shape), true)
    rigid = compose(np.broadcast_to(anchored.anchor_fit.transform, true.shape), result.optimised)
    err = [np.hypot(*(rigid - moved_true)[:, :2].T), np.hypot(*(anchored.optimised - moved_true)[:, :2].T)]
    assert np.median(err[1]) < 0.7 * np.median(err[0]), [np.median(e) for e in err]  # better than rigid alone


def test_cli_anchor_points_reach_the_build(tmp_path, monkeypatch):
    """``build-map --anchor-points``: the written map and poses are in the points' frame (a short synthetic
    track stands in for a tracked recording); one point only is refused before any tracking."""
    import json
    from types import SimpleNamespace

    import fgloc.formats.recording
    import fgloc.mapping

    track, true, _ = synthetic_track(0.3)
    monkeypatch.setattr(fgloc.formats.recording, "read_recording", lambda p: SimpleNamespace(name="synthetic"))
    monkeypatch.setattr(fgloc.mapping, "track_recording", lambda rec, cfg, **kw: track)
    T = np.array([0.5, -0.25, np.radians(3.0)])
    nodes = [0, len(true) // 3, 2 * len(true) // 3, len(true) - 1]
    target = compose(np.broadcast_to(T, (4, 3)), true[nodes])[:, :2]
    csv = tmp_path / "points.csv"
    csv.write_text("\n".join(",".join(map(str, r)) for r in np.column_stack([true[nodes, :2], target])),
                   encoding="utf-8")
    sets = [a for s in ("mapping.frame_step=1", "mapping.keyframe_spacing_m=3.0", "mapping.submap_length_m=14.0")
            for a in ("--set", s)]
    r = CliRunner().invoke(app, ["build-map", str(tmp_path), "--out", str(tmp_path / "m"), "--anchor-points",
                                 str(csv), *sets])
    assert r.exit_code == 0, r.output
    report = json.loads((tmp_path / "m" / "report.json").read_text())["anchor_points"]
    assert report["transform"]["yaw_deg"] == pytest.approx(3.0, abs=0.3)  # the odometry drifts a little
    assert len(report["points"]) == 4 and report["rmse_m"] < 0.1
    start = read_tum(tmp_path / "m" / "optimised-00-synthetic.tum").poses[0]
    assert np.hypot(*(start[:2] - target[0])) < 0.05  # the start node moved to its chosen-frame place

    csv.write_text("1,2,3,4\n", encoding="utf-8")
    r = CliRunner().invoke(app, ["build-map", str(tmp_path), "--out", str(tmp_path / "m2"), "--anchor-points", str(csv)])
    assert r.exit_code != 0 and "at least 2 points" in r.output


def test_paint_across_finds_the_direction_a_registration_cannot_slide():
    from fgloc.mapping.loops import Submap, paint_across
    A, B = straight_submaps(-0.3)  # B's paint 0.3 m along the road from A's
    across, ratio = paint_across(A, B, np.zeros(3), 0.1)
    assert abs(abs(across[1]) - 1.0) < 1e-6 and ratio < 1e-6  # straight: only across is measured
    x = np.linspace(-5.0, 5.0, 201)
    side = np.column_stack([np.full_like(x, 5.0), x])  # a crossing road: paint both ways
    C = Submap(0, 0, 0.0, np.zeros(3), np.concatenate([A.points, side]),
               np.concatenate([A.normals, np.tile([1.0, 0.0], (len(side), 1))]), np.ones(4) / 4)
    assert paint_across(C, C, np.zeros(3), 0.1)[1] > 0.3


def test_closures_weighted_across_the_paint_keep_their_exact_component():
    """Two laps of a square; a closure every 10 m whose relative pose slides 0.3 m along the road (as
    registrations on straight lines do) but is exact across it. Weighted across the paint (the closure's
    `across` = a's y axis, along a's road) the two laps agree sideways; isotropic, the slides leak in."""
    rng = np.random.default_rng(2)
    base = load_config().mapping.model_copy(update={"closure_sigma": (0.3, 0.01)})
    aniso = base.model_copy(update={"closure_sigma_across": 0.01})
    true = np.concatenate([square_chain(), square_chain()[1:]])
    odo, rec = drifted(true, 0.004, 1.02), np.zeros(len(true), int)
    n = 4 * 25
    prior = [(0, true[0], np.diag([1e-6, 1e-6, 1e-8]))]
    closures = [Closure(k, k + n, between(true[k], true[k + n]) + [rng.choice([-0.3, 0.3]), 0.0, 0.0],
                        np.array([0.0, 1.0])) for k in range(0, n + 1, 10) if k % 25]  # not at the corners
    k = np.arange(n + 1)
    lateral = {}
    for name, cfg in (("isotropic", base), ("across", aniso)):
        opt, _ = optimise(odo, rec, prior, closures, cfg)
        lap_to_lap = between(between(true[k], true[k + n]), between(opt[k], opt[k + n]))
        lateral[name] = np.abs(lap_to_lap[:, 1]).mean()  # lap 2's node seen from lap 1's, sideways error
    assert lateral["across"] < 0.5 * lateral["isotropic"], lateral


def test_closure_noise_turns_the_across_direction_into_b_frame():
    """BetweenFactorPose2 measures its error in b's frame: a closure turned 90 deg with the paint across a's
    y axis has that direction along b's x axis."""
    from fgloc.mapping.posegraph import closure_noise
    cfg = load_config().mapping.model_copy(update={"closure_sigma": (0.3, 0.01), "closure_sigma_across": 0.02})
    c = Closure(0, 1, np.array([1.0, 2.0, np.pi / 2]), np.array([0.0, 1.0]))
    cov = np.linalg.inv(closure_noise(c, cfg).information())
    assert np.allclose(np.diag(cov), [0.02 ** 2, 0.3 ** 2, 0.01 ** 2], atol=1e-9)
    iso = np.linalg.inv(closure_noise(Closure(0, 1, c.relative), cfg).information())
    assert np.allclose(np.diag(iso), [0.3 ** 2, 0.3 ** 2, 0.01 ** 2])


def straight_submaps(shift: float, lateral: float = 0.0):
    """Two submaps of the same straight road (lines at y = +-1.5 m, plain, x in -5..5 m), the second's
    keyframe ``shift`` m ahead and ``lateral`` m left of the first's: a registration can only slide."""
    from fgloc.mapping.loops import Submap
    x = np.arange(-5.0, 5.0, 0.05)
    lines = np.concatenate([np.column_stack([x, np.full_like(x, y)]) for y in (-1.5, 1.5)])
    up = np.tile([0.0, 1.0], (len(lines), 1))
    A = Submap(0, 0, 0.0, np.zeros(3), lines, up, np.ones(4) / 4)
    B = Submap(1, 0, 50.0, np.array([shift, lateral, 0.0]), lines - [shift, lateral], up, np.ones(4) / 4)
    return A, B


def test_slide_closure_holds_across_a_straight_and_in_heading_only():
    """On a plain straight the match is ambiguous along the road: rejected as a closure; with
    mapping.slide_closures accepted as a slide closure whose across component and heading are right."""
    A, B = straight_submaps(2.0, 0.2)
    base = load_config(None, ["mapping.search_yaw_deg=3", "mapping.icp_max_distance=0.1",
                              "mapping.peak_exclusion_m=0.5"]).mapping
    guess = np.array([2.6, 0.05, np.radians(1.0)])  # the odometry: 0.6 m along, 0.15 m across, 1 deg off
    cand = Candidate(0, 1, guess, 0.0, 50.0)
    v = verify([A, B], cand, base)
    assert not v.accepted and "ambiguous" in v.reason, v.reason
    v = verify([A, B], cand, base.model_copy(update={"slide_closures": True}))
    assert v.accepted and v.slides, v.reason
    assert abs(abs(v.across[1]) - 1.0) < 1e-3
    assert abs(v.relative[1] - 0.2) < 0.02 and abs(v.relative[2]) < np.radians(0.3)
    # a wrong lane (the match 3 m across: one line on the other) is no slide: the across rival is checked
    from fgloc.mapping.loops import coarse_search
    match = coarse_search(A.points, B.points, guess, 2.0, base)
    rival, rival_any = match.rival(base.peak_exclusion_m, np.array([0.0, 1.0])), match.rival(base.peak_exclusion_m)
    assert match.score / rival > base.min_peak_ratio > match.score / rival_any


def test_slide_closure_noise_and_residual_ignore_the_along_direction():
    from fgloc.mapping.posegraph import closure_noise, closure_residuals
    cfg = load_config().mapping.model_copy(update={"closure_sigma": (0.05, 0.01)})
    c = Closure(0, 1, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0]), slides=True)
    cov = np.linalg.inv(closure_noise(c, cfg).information())
    assert np.allclose(np.diag(cov), [cfg.slide_along_sigma_m ** 2, 0.05 ** 2, 0.01 ** 2])
    poses = np.array([[0.0, 0.0, 0.0], [1.7, 0.03, 0.02]])  # 0.7 m along (free), 3 cm across, 0.02 rad
    r = closure_residuals(poses, [c])[0]
    assert r[0] == pytest.approx(0.03) and r[1] == pytest.approx(0.02)
    assert closure_residuals(poses, [Closure(0, 1, c.relative)])[0, 0] == pytest.approx(np.hypot(0.7, 0.03))


def test_end_keyframes_pair_a_run_that_ends_where_it_started():
    """A run one lap long: with mapping.end_keyframes its first and last node get (one-sided) submaps, and
    the two are proposed although their ring descriptors differ."""
    from fgloc.mapping.loops import build_submaps, find_candidates
    track, true, _ = synthetic_track(1.0)
    rec = np.zeros(len(true), int)
    for on in (False, True):
        cfg = small_cfg(f"mapping.end_keyframes={str(on).lower()}").mapping
        subs = build_submaps(track.odometry, rec, track.masks, [track.seen], BEV, cfg)
        ends = [m.node for m in subs if m.end]
        pairs = {(subs[c.a].node, subs[c.b].node) for c in find_candidates(subs, cfg)}
        if on:
            assert ends == [0, len(true) - 1] and (0, len(true) - 1) in pairs, pairs
        else:
            assert ends == [] and subs[0].node > 0


def test_continuation_closes_two_run_ends_that_only_meet():
    """A run that stops 0.4 m short of its start: the start's submap has paint ahead of it, the end's
    behind it (no overlap, ICP fails). With mapping.continuation_radius_m the end's lines, placed by an
    odometry guess 8 deg and 15 cm off, are turned and shifted onto the start's: a slide closure with the
    right heading and across offset."""
    from fgloc.mapping.loops import Submap
    def lines(x0, x1):
        x = np.arange(x0, x1, 0.05)
        dashes = x[(np.floor(x / 1.0) % 2) == 0]
        pts = np.concatenate([np.column_stack([x, np.full_like(x, -1.5)]), np.column_stack([dashes, np.zeros_like(dashes)])])
        return pts, np.tile([0.0, 1.0], (len(pts), 1))
    pa, na = lines(0.5, 12.0)                          # the start: paint from 0.5 m ahead on
    true = np.array([-0.4, 0.03, 0.0])                 # the end in the start's frame
    pw, nw = lines(-12.0, 0.2)                         # the end's paint, start frame: up to 0.2 m ahead of the start
    pb = transform_points(inverse(true), pw)           # in the end's own frame
    A = Submap(0, 0, 0.0, np.zeros(3), pa, na, np.ones(4) / 4, end=True)
    B = Submap(1, 0, 80.0, true, pb, nw, np.ones(4) / 4, end=True)
    guess = true + [0.1, -0.15, np.radians(8.0)]
    cfg = load_config(None, ["mapping.search_yaw_deg=15", "mapping.peak_exclusion_m=0.5",
                             "mapping.icp_max_distance=0.1"]).mapping
    cand = Candidate(0, 1, guess, 0.0, 80.0)
    v = verify([A, B], cand, cfg)
    assert not v.accepted
    v = verify([A, B], cand, cfg.model_copy(update={"continuation_radius_m": 3.0}))
    assert v.accepted and v.slides, v.reason
    res = cfg.submap_resolution  # 5 cm profile bins over 2 m of line: ~1.4 deg, 5 cm resolution
    assert abs(v.relative[2]) < np.radians(1.5)
    assert abs((v.relative[:2] - true[:2]) @ v.across) < res  # across the lines: right
    # not end keyframes: no continuation
    A2, B2 = dataclasses.replace(A, end=False), dataclasses.replace(B, end=False)
    assert not verify([A2, B2], cand, cfg.model_copy(update={"continuation_radius_m": 3.0})).accepted


def test_points_solve_weights_closures_across_by_its_own_sigma(monkeypatch):
    """mapping.closure_sigma_across_points replaces closure_sigma_across in the solve with anchor points only."""
    import fgloc.mapping.build as B
    seen = []
    monkeypatch.setattr(B, "optimise", lambda *a, **k: (seen.append(a[4].closure_sigma_across), (a[0], {}))[1])
    poses = np.column_stack([np.arange(5.0), np.zeros(5), np.zeros(5)])
    points = np.array([[0.0, 0.0, 0.0, 0.0], [4.0, 0.0, 4.0, 0.0], [2.0, 1.0, 2.0, 1.0]])
    for across, points_sigma, want in ((None, 0.05, 0.05), (0.02, None, 0.02), (0.02, 0.05, 0.05)):
        mc = load_config().mapping.model_copy(update={"closure_sigma_across": across,
                                                      "closure_sigma_across_points": points_sigma})
        B.solve_with_points(poses, np.zeros(5, int), [(0, poses[0], np.eye(3))], [], mc, points, poses)
        assert seen[-1] == want


def test_duckietown_build_closes_its_loop_by_line_continuation():
    """Real data: the whole Duckietown run built with eval/mapping_duckietown.yaml (start-pose anchored). Its
    end stops 0.4-0.5 m short of its start; the end pair is accepted as a slide closure by line continuation,
    the trajectory error against GT (y >= 0) drops (measured median 29.7 -> 20.3 cm), and the built paint lies
    a median 2.9 cm from the town map's (issue 11: under 3 cm), the closure fully weighted: the steps the VO
    bridged take its correction (with them weighted as measured: 4.7 cm, GNC weight 0.44)."""
    import dataclasses
    from pathlib import Path

    from conftest import data_path

    from fgloc.formats.camera import read_camera
    from fgloc.formats.recording import read_recording
    from fgloc.mapping import track_recording
    from fgloc.mapping.build import make_report

    root = data_path("duckietown-autobot04")
    repo = Path(__file__).resolve().parents[1]
    rec = dataclasses.replace(read_recording(root),
                              camera=read_camera(repo / "configs" / "cameras" / "duckietown-autobot04.yaml"))
    cfg = load_config(repo / "eval" / "mapping_duckietown.yaml")
    track = track_recording(rec, cfg, anchor="start", progress=False)
    result = build_map([track], cfg, anchor="start", progress=False)
    ends = [(c, v) for c, v in zip(result.candidates, result.verifications)
            if result.submaps[c.a].end and result.submaps[c.b].end and not c.planted]
    assert any(v.accepted and v.slides for _, v in ends), [v.reason for _, v in ends]

    e = make_report(result, exclude_y_below=0.0)["trajectory_error"][0]
    before, after = e["before"]["translation_m"]["median"], e["after"]["translation_m"]["median"]
    assert after < before - 0.05, (before, after)  # measured 0.297 -> 0.203 m
    assert min(w for w in result.graph["closure_gnc_weights"] if w is not None) > 0.9  # measured 1.0
    paint = chamfer_summary(paint_distances(result.lane_map, read_map(root / "map"), result.observed))
    assert paint["both_median_m"] < 0.035, paint  # measured 0.029


def test_report_scores_the_trajectory_without_gt_below_a_y(built):
    """build-map --exclude-y-below: the report's trajectory error leaves those GT poses out and says how many."""
    from fgloc.mapping.build import make_report
    result, track, true, _, _ = built
    full = make_report(result)["trajectory_error"][0]
    cut = make_report(result, exclude_y_below=0.0)["trajectory_error"][0]
    n_below = int((true[:, 1] < 0).sum())
    assert 0 < n_below < len(true) and cut["excluded_gt_y_below"]["poses"] == n_below
    assert cut["after"]["translation_m"]["n"] == full["after"]["translation_m"]["n"] - n_below
    assert "excluded_gt_y_below" not in full
