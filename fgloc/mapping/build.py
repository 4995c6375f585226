"""The whole map-building job: recordings -> odometry + masks -> submaps -> closures -> pose graph -> map.

Per recording: VO dead reckoning (:func:`fgloc.odometry.dead_reckon`, from the start pose when anchoring
at the start, else re-based to the identity), and the BEV lane mask of every ``frame_step``-th frame
(the graph's nodes). Keyframe submaps give loop-closure candidates inside and across recordings; the
verified ones become robust between factors; Levenberg-Marquardt corrects the poses; the masks are
accumulated again on the corrected poses into the map (``P(paint)``; only the BEV within
``mapping.max_range_m`` ahead when set), thresholded into ``lanes.png``. With hand-marked anchor points
(:mod:`fgloc.mapping.anchor`) the graph is solved again with them, so the map is written in their frame.
"""
from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..bev import BevGrid, BevWarper
from ..config import PipelineConfig, save_config
from ..formats.maps import LaneMap, write_map
from ..formats.recording import Recording
from ..formats.trajectory import Trajectory, write_tum
from ..geometry import compose, inverse, transform_points
from .accumulate import (
    MapGrid,
    PackedMasks,
    accumulate,
    bev_footprint,
    lane_map_from_probability,
    observed_region,
    within_range,
)
from .anchor import AnchorFit, fit_anchor, point_anchors, point_residuals
from .loops import Candidate, Submap, Verification, build_submaps, find_candidates, planted_candidate, verify
from .posegraph import Closure, closure_residuals, optimise

log = logging.getLogger(__name__)
ANCHORS = ("start", "none")


@dataclass
class Track:
    """One recording reduced to graph nodes: stamps, odometry poses, BEV masks, observed region."""

    name: str
    t: np.ndarray                  # (N,) s
    odometry: np.ndarray           # (N, 3) dead-reckoned poses (map frame, or the identity-anchored frame)
    masks: PackedMasks
    seen: np.ndarray               # (H, W) float32 observed BEV region
    prior: tuple[np.ndarray, np.ndarray]  # start pose and its covariance
    groundtruth: Trajectory | None
    vo_summary: dict
    bridged_s: np.ndarray | None = None  # (N,) s of the odometry step into each node the VO bridged (a guess)


@dataclass
class MapBuild:
    lane_map: LaneMap              # thresholded paint, 255 = paint
    probability: np.ndarray        # (H, W) float32 P(paint) on the same grid, 0 = unknown or none
    observed: np.ndarray           # (H, W) bool: seen at least min_observations times
    grid: MapGrid
    tracks: list[Track]
    recording: np.ndarray          # (N,) node -> track index
    odometry: np.ndarray           # (N, 3) poses before optimisation
    optimised: np.ndarray          # (N, 3) after
    submaps: list[Submap]
    candidates: list[Candidate]
    verifications: list[Verification]
    closures: list[Closure]
    graph: dict
    report: dict = field(default_factory=dict)
    anchor_fit: AnchorFit | None = None  # with anchor points: their rigid fit and residuals


def track_recording(rec: Recording, cfg: PipelineConfig, anchor: str = "start", max_frames: int | None = None,
                    progress: bool = True) -> Track:
    """VO dead reckoning of ``rec`` and the lane masks of every ``mapping.frame_step``-th frame."""
    from tqdm import tqdm

    from ..lanes import LaneDetector
    from ..odometry import dead_reckon

    mc = cfg.mapping
    traj, summary = dead_reckon(rec, cfg, max_frames=max_frames, progress=progress)
    poses = traj.poses
    if anchor == "none":
        poses = compose(inverse(poses[0]), poses)
        prior = (np.zeros(3), np.diag(np.square(mc.start_sigma)))
    elif rec.start_pose is None:
        raise ValueError(f"{rec.root / 'recording.yaml'}: no 'start_pose' to anchor the map at; use --anchor none")
    else:
        sigma = rec.start_sigma if rec.start_sigma is not None else np.asarray(mc.start_sigma)
        prior = (np.asarray(rec.start_pose, float), np.diag(np.square(sigma)))
    grid = BevGrid.from_config(cfg.bev)
    warper = BevWarper(rec.camera, grid)
    lanes = LaneDetector(cfg.lanes)
    masks = PackedMasks(grid.shape)
    ts, keep = [], []
    n = len(rec) if max_frames is None else min(max_frames, len(rec))
    sample = {f: k for k, f in enumerate(summary["frame_index"])}  # frame index -> VO sample
    bridged = np.zeros(len(traj.t))  # per VO sample: the time its step was guessed (constant velocity)
    i = np.array([sample[f] for f in summary["bridged_frames"]], int)
    i = i[i > 0]
    bridged[i] = traj.t[i] - traj.t[i - 1]
    for frame in tqdm(rec.frames(0, n), total=n, desc=f"masks {rec.name}", unit="frame", disable=not progress):
        if frame.index % mc.frame_step or frame.index not in sample:
            continue
        masks.append(lanes.mask(warper.warp(frame.image), warper.valid))
        ts.append(traj.t[sample[frame.index]])  # its capture time (a stale frame's is earlier than its stamp)
        keep.append(sample[frame.index])
    cum = np.cumsum(bridged)[keep]  # bridged time between consecutive nodes
    return Track(rec.name, np.array(ts), poses[keep], masks, observed_region(warper.valid, grid.shape, mc.valid_erode_px),
                 prior, rec.groundtruth, summary, np.diff(cum, prepend=cum[:1]))


def map_grid_for(poses: np.ndarray, bev: BevGrid, resolution: float, margin: float) -> MapGrid:
    """A map grid holding every frame's BEV footprint at ``poses`` plus ``margin`` m."""
    corners = transform_points(poses[:, None, :], bev_footprint(bev)[None])
    return MapGrid.around(np.concatenate([corners.reshape(-1, 2), poses[:, :2]]), resolution, margin)


def build_map(tracks: list[Track], cfg: PipelineConfig, anchor: str = "start", progress: bool = True,
              resolution: float | None = None, anchor_points: np.ndarray | None = None,
              exclude_y_below: float | None = None) -> MapBuild:
    """Closures, pose graph and map from tracked recordings (:func:`track_recording`); with
    ``anchor_points`` ((N, 4) ``x_built, y_built, x_map, y_map``, see :mod:`fgloc.mapping.anchor`; built =
    the frame this build has without them) the graph is solved again with the points as factors.
    ``exclude_y_below``: the report's trajectory error leaves out GT poses with y below this (m)."""
    mc = cfg.mapping
    fit = None if anchor_points is None else fit_anchor(anchor_points)  # bad points fail before the work
    bev = BevGrid.from_config(cfg.bev)
    recording = np.concatenate([np.full(len(tr.t), i) for i, tr in enumerate(tracks)])
    odometry = np.concatenate([tr.odometry for tr in tracks])
    bridged = np.concatenate([np.zeros(len(tr.t)) if tr.bridged_s is None else tr.bridged_s for tr in tracks])
    masks = PackedMasks(bev.shape)
    for tr in tracks:
        masks.extend(tr.masks)
    seen = [tr.seen for tr in tracks]
    starts = np.concatenate([[0], np.cumsum([len(tr.t) for tr in tracks])[:-1]])

    submaps = build_submaps(odometry, recording, masks, seen, bev, mc, progress=progress)
    candidates = find_candidates(submaps, mc)
    planted = planted_candidate(submaps, 1.5 * mc.gate_radius_m)
    if planted is not None:
        candidates.append(planted)
    verifications = [verify(submaps, c, mc) for c in candidates]
    closures = [Closure(submaps[c.a].node, submaps[c.b].node, v.relative, v.across, v.slides)
                for c, v in zip(candidates, verifications) if v.accepted and not c.planted]
    if planted is not None and verifications[-1].accepted:
        log.error("the planted false loop-closure candidate was ACCEPTED: the verifier is too lax")

    priors = []
    for i, tr in enumerate(tracks):
        pose, cov = tr.prior
        if anchor == "none" and i > 0:  # placed by the closures, not by a shared origin
            cov = wide_prior(mc)
        priors.append((int(starts[i]), pose, cov))
    optimised, graph = optimise(odometry, recording, priors, closures, mc, bridged=bridged)
    if fit is not None:
        optimised, graph, fit = solve_with_points(odometry, recording, priors, closures, mc, anchor_points, optimised,
                                                  fit, bridged)
    graph["closure_residuals"] = closure_residuals(optimised, closures).tolist()
    gnc = iter(graph.pop("gnc_weights"))

    grid = map_grid_for(optimised, bev, resolution or mc.resolution, mc.margin_m)
    near = [within_range(v, bev, mc.max_range_m) for v in seen]  # the map; submaps match on all of it
    acc = accumulate(grid, bev, optimised, masks, [near[r] for r in recording])
    prob = acc.probability(mc.min_observations)
    lanes = lane_map_from_probability(prob, grid, mc.paint_threshold)
    graph["closure_gnc_weights"] = [next(gnc) if v.accepted and not c.planted else None
                                    for c, v in zip(candidates, verifications)]
    result = MapBuild(lanes, prob, acc.obs >= mc.min_observations, grid, tracks, recording, odometry, optimised,
                      submaps, candidates, verifications, closures, graph, anchor_fit=fit)
    result.report = make_report(result, anchor, exclude_y_below)
    return result


def wide_prior(mc) -> np.ndarray:
    """A start prior covariance that places nothing: the candidate gate (``mc``: MappingConfig)."""
    return np.diag(np.square([mc.gate_radius_m, mc.gate_radius_m, np.radians(mc.gate_yaw_deg)]))


def solve_with_points(odometry: np.ndarray, recording: np.ndarray, priors, closures: list[Closure], mc,
                      points: np.ndarray, optimised: np.ndarray, fit: AnchorFit | None = None,
                      bridged: np.ndarray | None = None) -> tuple[np.ndarray, dict, AnchorFit]:
    """The graph solved again with the anchor ``points`` ((N, 4), built frame = ``optimised``) as factors,
    every start prior wide (the points place the map; closures weighted across the paint by
    ``closure_sigma_across_points`` where set), from ``optimised`` moved by their rigid fit
    (``fit``: :func:`fit_anchor` of the points, computed when not given); ``bridged``: as for
    :func:`~fgloc.mapping.posegraph.optimise`. Returns (poses, graph stats, the
    fit with the points' residuals after the solve and their nodes)."""
    fit = fit if fit is not None else fit_anchor(points)
    if mc.closure_sigma_across_points is not None:
        mc = mc.model_copy(update={"closure_sigma_across": mc.closure_sigma_across_points})
    anchors = point_anchors(points, optimised)
    poses, graph = optimise(odometry, recording, [(k, pose, wide_prior(mc)) for k, pose, _ in priors], closures,
                            mc, anchors=anchors, start=fit.apply(optimised), bridged=bridged)
    fit.after, fit.nodes = point_residuals(anchors, poses), [a.node for a in anchors]
    return poses, graph, fit


def trajectory_errors(result: MapBuild, anchor: str, exclude_y_below: float | None = None) -> list[dict]:
    """Per recording with ground truth: ATE of the nodes before and after optimisation (SE(2)-aligned
    to GT when not anchored at the start), without the GT poses at y < ``exclude_y_below`` where given."""
    from ..metrics import associate, ate, error_stats

    out = []
    for i, tr in enumerate(result.tracks):
        if tr.groundtruth is None:
            continue
        row = {"recording": tr.name}
        for label, poses in (("before", result.odometry), ("after", result.optimised)):
            sel = result.recording == i
            try:
                a = associate(Trajectory(tr.t, poses[sel]), tr.groundtruth)
            except ValueError as e:
                row[label] = {"error": str(e)}
                continue
            keep = np.ones(len(a.gt), bool) if exclude_y_below is None else a.gt[:, 1] >= exclude_y_below
            if not keep.any():
                row[label] = {"error": f"no GT pose at y >= {exclude_y_below} m"}
                continue
            e = ate(a.est[keep], a.gt[keep], align=anchor == "none")
            row[label] = {"translation_m": error_stats(e["translation"]),
                          "heading_deg": error_stats(np.degrees(e["rotation"]))}
            if exclude_y_below is not None:
                row["excluded_gt_y_below"] = {"y_m": exclude_y_below, "poses": int((~keep).sum())}
        out.append(row)
    return out


def make_report(result: MapBuild, anchor: str = "start", exclude_y_below: float | None = None) -> dict:
    rows = []
    res = iter(result.graph["closure_residuals"])
    for c, v, w in zip(result.candidates, result.verifications, result.graph["closure_gnc_weights"]):
        A, B = result.submaps[c.a], result.submaps[c.b]
        row = {"a_node": A.node, "b_node": B.node, "a_recording": result.tracks[A.recording].name,
               "b_recording": result.tracks[B.recording].name, "a_s_m": A.s, "b_s_m": B.s,
               "planted": c.planted, "accepted": v.accepted, "reason": v.reason,
               "descriptor_distance": c.descriptor_distance, "fitness": v.fitness, "rmse_m": v.rmse,
               "peak_ratio": v.peak_ratio, "correction_m": v.correction_m, "correction_deg": v.correction_deg,
               "relative": [float(x) for x in v.relative],
               "across": None if v.across is None else [float(x) for x in v.across], "slides": v.slides}
        if v.accepted and not c.planted:
            r = next(res)
            row["residual_m"], row["residual_deg"], row["gnc_weight"] = r[0], float(np.degrees(r[1])), w
        rows.append(row)
    real = [r for r in rows if not r["planted"]]
    planted = [r for r in rows if r["planted"]]
    return {"recordings": [tr.name for tr in result.tracks], "anchor": anchor,
            "vo_bridged_s": [None if tr.bridged_s is None else float(tr.bridged_s.sum()) for tr in result.tracks],
            "anchor_points": None if result.anchor_fit is None else result.anchor_fit.report(),
            "nodes": len(result.recording),
            "submaps": len(result.submaps), "proposed": len(real), "accepted": sum(r["accepted"] for r in real),
            "rejected": sum(not r["accepted"] for r in real),
            "planted_false_candidate": planted[0] if planted else None,
            "graph": {k: v for k, v in result.graph.items() if not k.startswith("closure_")},
            "map": {"resolution": result.grid.resolution, "origin": list(result.grid.origin),
                    "shape": list(result.grid.shape), "paint_px": int((result.lane_map.image > 0).sum()),
                    "observed_px": int(result.observed.sum())},
            "trajectory_error": trajectory_errors(result, anchor, exclude_y_below), "closures": rows}


def write_build(result: MapBuild, out: str | Path, cfg: PipelineConfig, sources: list[str]) -> Path:
    """The SPEC map folder: map.yaml + lanes.png, probability.png (P(paint) x 255), report.json,
    config.yaml, and per recording its odometry and optimised node poses (TUM)."""
    out = Path(out)
    write_map(result.lane_map, out, comment="built by fgloc build-map from " + ", ".join(sources)
              + f"\nlanes.png = P(paint) >= {cfg.mapping.paint_threshold}; probability.png = P(paint) x 255")
    cv2.imwrite(str(out / "probability.png"), np.clip(result.probability * 255 + 0.5, 0, 255).astype(np.uint8))
    for i, tr in enumerate(result.tracks):
        sel = result.recording == i
        write_tum(Trajectory(tr.t, result.odometry[sel]), out / f"odometry-{i:02d}-{tr.name}.tum",
                  header=f"VO dead reckoning of {tr.name} (graph nodes)")
        write_tum(Trajectory(tr.t, result.optimised[sel]), out / f"optimised-{i:02d}-{tr.name}.tum",
                  header=f"pose graph with loop closures, {tr.name}")
    save_config(cfg, out / "config.yaml")
    (out / "report.json").write_text(json.dumps(_finite(result.report), indent=1, default=float), encoding="utf-8")
    return out


def _finite(x):
    """The report with non-finite numbers (a check not measured, an infinite RMSE) as null: strict JSON."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, (float, np.floating)) and not np.isfinite(x):
        return None
    return x


__all__ = [
    "ANCHORS",
    "MapBuild",
    "Track",
    "build_map",
    "map_grid_for",
    "solve_with_points",
    "track_recording",
    "trajectory_errors",
    "write_build",
]
