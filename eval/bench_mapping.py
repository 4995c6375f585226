"""Map-building benchmark on simulated laps of the shipped map (issue 8's "done when" figures).

    OMP_NUM_THREADS=1 python eval/bench_mapping.py [--laps 3] [--fps 30] [--seed 1] [--data /tmp/fgloc-mapping]
        [--keep /tmp/fgloc-mapping/built] [--compare-icp] [--localize 600 [--pf-seeds 5]] [--anchor-points 4] [--gt-closures]
        [--config eval/mapping_sim.yaml] [--set section.key=value ...]
    OMP_NUM_THREADS=1 python eval/bench_mapping.py --duckietown [--anchor-points 8] [--reference ISAM2.tum] [--set section.key=value ...]

Renders ``--laps`` laps of ``maps/rdw-practice`` (route lap-left, realistic preset) into ``--data`` once and
reuses them. Prints how the VO's relative-pose error grows with node distance (the evidence for the
pose-graph noise of ``--config``, default eval/mapping_sim.yaml). Builds the map anchored at the start
pose and prints: closures proposed / accepted / rejected, the planted false candidate, the closure
nearest each lap crossing, trajectory error vs GT before / after, and the chamfer distance between the
built and the true paint (both directions) in the start-pose frame - plus, to tell the error sources apart, the same distance for the map accumulated
on the GT poses (lane masks only) and on the optimised poses rigidly aligned to GT (map shape only).
``--compare-icp`` re-verifies every candidate with each registration and prints accepted counts and the
error of the verified relative poses against GT. ``--localize N`` localises N frames of a fresh lap
(seed + 1) on the built map, on the true map and on the masks accumulated on the GT poses (``<keep>-gt``;
the floor for any pose-graph or anchoring fix) with fgloc.pipeline.localize_recording and prints the
lateral errors, whole run and after the first SETTLE_S s (``--pf-seeds K``: K runs per map with particle
filter seeds 0..K-1 and their mean: one run varies by up to 0.6 cm after SETTLE_S s, 3 cm whole-run), and
for each built map its lateral offset from the true map along the lap (no particle filter). ``--anchor-points N`` simulates N hand-marked
points (N graph nodes spread evenly along the first lap: their optimised position paired with their GT
position, what a team gets by marking N surveyed spots), builds again with them (fgloc.mapping.build_map
anchor_points) and prints the fit and the same table for the anchored map; with ``--localize`` the fresh
lap is also localised on the start-pose-anchored
map (``<keep>-start``) for the before / after. ``--gt-closures`` adds the map whose accepted closures take
their relative poses from GT (``<keep>-gtclosures``): what perfect closures would give. Every run prints the
accepted closures' error against GT across and along the matched paint.
``--duckietown``: the real run with eval/mapping_duckietown.yaml: the runs of graph steps the VO bridged
(heading change of the odometry vs GT across each), the closures, trajectory error vs GT (y >= 0) before /
after, the built paint vs the town map's; ``--reference TUM`` also scores the nodes against a trajectory.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import pickle
import time
from pathlib import Path

import numpy as np

from fgloc.bev import BevGrid
from fgloc.config import load_config
from fgloc.formats.maps import LaneMap, read_map, write_map
from fgloc.formats.recording import read_recording
from fgloc.formats.trajectory import Trajectory, read_tum
from fgloc.geometry import between, compose
from fgloc.mapping import (
    accumulate,
    build_map,
    chamfer_summary,
    odometry_error_growth,
    paint_distances,
    track_recording,
    write_build,
)
from fgloc.mapping.accumulate import lane_map_from_probability, within_range
from fgloc.mapping.build import map_grid_for, solve_with_points
from fgloc.mapping.loops import verify
from fgloc.mapping.posegraph import Closure, optimise
from fgloc.metrics import align_se2, associate, interpolate_poses, vehicle_frame_errors

REPO = Path(__file__).resolve().parents[1]
MAP = REPO / "maps" / "rdw-practice"


def recording(folder: Path, laps: float, fps: float, seed: int, route: str):
    if not (folder / "recording.yaml").is_file():
        from fgloc.sim import simulate
        print(f"rendering {laps:g} laps of {route} at {fps:g} fps into {folder} (once)")
        simulate(MAP, folder, laps=laps, route=route, conditions="realistic", seed=seed, fps=fps, overwrite=True,
                 progress=False)
    return read_recording(folder)


def chamfer_line(label: str, built: LaneMap, observed, truth: LaneMap) -> dict:
    s = chamfer_summary(paint_distances(built, truth, observed))
    print(f"  {label:<34} median {100 * s['both_median_m']:5.1f} cm  p95 {100 * s['both_p95_m']:5.1f} cm   "
          f"(built->true {100 * s['built_to_truth_median_m']:.1f} / {100 * s['built_to_truth_p95_m']:.1f}, "
          f"true->built {100 * s['truth_to_built_median_m']:.1f} / {100 * s['truth_to_built_p95_m']:.1f} cm)")
    return s


def map_on(poses, tracks, cfg) -> tuple[LaneMap, np.ndarray]:
    bev, mc = BevGrid.from_config(cfg.bev), cfg.mapping
    grid = map_grid_for(poses, bev, mc.resolution, mc.margin_m)
    seen = [within_range(tr.seen, bev, mc.max_range_m) for tr in tracks for _ in range(len(tr.t))]
    masks = [m for tr in tracks for m in tr.masks]
    acc = accumulate(grid, bev, poses, masks, seen)
    prob = acc.probability(mc.min_observations)
    return lane_map_from_probability(prob, grid, mc.paint_threshold), acc.obs >= mc.min_observations


def lap_crossings(result, gt: Trajectory, laps: float) -> None:
    """For every pass over the start line after the first lap: the accepted closure nearest to it."""
    tr = result.tracks[0]
    g, _ = interpolate_poses(gt.t, gt.poses, tr.t)
    s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(g[:, :2], axis=0), axis=1))])
    lap = s[-1] / laps
    rows = [c for c in result.report["closures"] if not c["planted"]]
    for k in range(1, int(np.ceil(laps - 1e-6))):
        near = [c for c in rows if c["accepted"] and abs(s[c["b_node"]] - k * lap) < 0.15 * lap
                and s[c["a_node"]] < k * lap]
        best = min(near, key=lambda c: abs(s[c["b_node"]] - k * lap), default=None)
        if best is None:
            print(f"  lap crossing {k} (s = {k * lap:.0f} m): NO accepted closure within 15 % of a lap")
        else:
            err = between(between(g[best["a_node"]], g[best["b_node"]]), np.array(best["relative"]))
            print(f"  lap crossing {k} (s = {k * lap:.0f} m): {len(near)} accepted closures within 15 % of a lap; "
                  f"nearest at s = {s[best['b_node']]:.0f} m, error vs GT {100 * np.hypot(*err[:2]):.1f} cm "
                  f"{np.degrees(abs(err[2])):.2f} deg")


def vo_error_growth(track, gt: Trajectory) -> None:
    g, _ = interpolate_poses(gt.t, gt.poses, track.t)
    print("VO relative-pose error vs GT over k graph nodes (std; sets the odometry sigmas):")
    for r in odometry_error_growth(track.odometry, g):
        print(f"  k {r['steps']:4d} ({r['path_m']:5.1f} m): longitudinal {100 * r['long_std_m']:5.1f} cm, "
              f"lateral {100 * r['lat_std_m']:5.1f} cm, heading {np.degrees(r['yaw_std_rad']):.3f} deg")


def compare_icp(result, gt: Trajectory, cfg) -> None:
    tr = result.tracks[0]
    g, _ = interpolate_poses(gt.t, gt.poses, tr.t)
    for method in ("point-to-point", "point-to-plane"):
        mc = cfg.mapping.model_copy(update={"icp_method": method})
        t0 = time.perf_counter()
        vs = [verify(result.submaps, c, mc) for c in result.candidates]
        ms = 1000 * (time.perf_counter() - t0) / max(len(vs), 1)
        errs = []
        for c, v in zip(result.candidates, vs):
            if v.accepted and not c.planted:
                e = between(between(g[result.submaps[c.a].node], g[result.submaps[c.b].node]), v.relative)
                errs.append((np.hypot(*e[:2]), abs(e[2])))
        e = np.array(errs).reshape(-1, 2)
        planted = [v.accepted for c, v in zip(result.candidates, vs) if c.planted]
        print(f"  {method:<15} accepted {len(e):3d}/{len(vs) - len(planted)}, relative-pose error vs GT median "
              f"{100 * np.median(e[:, 0]):.1f} cm p95 {100 * np.percentile(e[:, 0], 95):.1f} cm, "
              f"{np.degrees(np.median(e[:, 1])):.2f} deg; planted accepted: {planted}; {ms:.0f} ms/candidate")


def closure_error_split(result, gt: Trajectory) -> None:
    """Accepted closures' relative-pose error vs GT, across and along the matched paint (``across``)."""
    g, _ = interpolate_poses(gt.t, gt.poses, result.tracks[0].t)
    rows = []
    for c, v in zip(result.candidates, result.verifications):
        if v.accepted and not c.planted and v.across is not None:
            e = v.relative[:2] - between(g[result.submaps[c.a].node], g[result.submaps[c.b].node])[:2]  # a's frame
            rows.append((abs(e @ v.across), abs(e @ [-v.across[1], v.across[0]])))
    if rows:
        r = np.array(rows)
        print(f"accepted closures vs GT, across the matched paint: median {100 * np.median(r[:, 0]):.1f} cm, p95 "
              f"{100 * np.percentile(r[:, 0], 95):.1f} cm; along it: median {100 * np.median(r[:, 1]):.1f} cm, p95 "
              f"{100 * np.percentile(r[:, 1], 95):.1f} cm")


def gt_closure_poses(result, gt: Trajectory, cfg, laps: float, n_points: int) -> np.ndarray:
    """The graph solved with every accepted closure's relative pose replaced by the GT's, weighted as exact
    ones deserve (std 5 cm, 0.01 rad), and, with ``n_points``, the same simulated anchor points: what perfect
    closures would give."""
    cfg = cfg.model_copy(update={"mapping": cfg.mapping.model_copy(update={"closure_sigma": (0.05, 0.01)})})
    tr = result.tracks[0]
    g, _ = interpolate_poses(gt.t, gt.poses, tr.t)
    closures = [Closure(c.a, c.b, between(g[c.a], g[c.b])) for c in result.closures]
    priors = [(0, *tr.prior)]
    poses, _ = optimise(result.odometry, result.recording, priors, closures, cfg.mapping)
    if n_points:  # as build_map does with points
        pts = simulated_anchor_points(dataclasses.replace(result, optimised=poses), gt, laps, n_points)
        poses = solve_with_points(result.odometry, result.recording, priors, closures, cfg.mapping, pts, poses)[0]
    return poses


def simulated_anchor_points(result, gt: Trajectory, laps: float, n: int) -> np.ndarray:
    """(n, 4) ``x_built, y_built, x_map, y_map``: n nodes of the first recording spread evenly along its
    first lap, their optimised position paired with their GT position."""
    tr = result.tracks[0]
    g, _ = interpolate_poses(gt.t, gt.poses, tr.t)
    s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(g[:, :2], axis=0), axis=1))])
    nodes = np.minimum(np.searchsorted(s, np.arange(n) * s[-1] / laps / n), len(s) - 1)
    return np.column_stack([result.optimised[nodes, :2], g[nodes, :2]])


SETTLE_S = 6.0  # the convergence from the start sigma, the same on every map


def lateral_offsets(built: LaneMap, truth: LaneMap, poses: np.ndarray, span: float = 0.06, step: float = 0.005
                    ) -> np.ndarray:
    """(N,) m: at each pose, the sideways shift of the view of ``built`` that best matches (correlation) the
    view of ``truth`` there (kart BEV, paint blurred by 1.5 cm): the built map's own lateral error where a
    car drives, with no particle filter in the way; +-``span`` is the search edge; NaN where the true view
    has no paint or the match does not change sideways."""
    from fgloc.pf.views import MapViews

    shifts = np.arange(-span, span + step / 2, step)
    true_views = MapViews(truth, BevGrid(), blur_m=0.015).render(poses)
    built_views = MapViews(built, BevGrid(), blur_m=0.015)
    out = np.empty(len(poses))
    for i, p in enumerate(poses):
        cand = compose(np.broadcast_to(p, (len(shifts), 3)), np.column_stack([0 * shifts, shifts, 0 * shifts]))
        score = (built_views.render(cand) * true_views[i]).sum(axis=(1, 2))
        out[i] = shifts[int(np.argmax(score))] if np.ptp(score) > 1e-6 * max(score.max(), 1e-12) else np.nan
    return out


def localize(n: int, maps: dict[str, Path], data: Path, fps: float, seed: int, route: str, cfg, out_root: Path,
             pf_seeds: int = 1) -> None:
    """The fresh lap on the true map and on each of ``maps``; with ``pf_seeds`` K > 1 K times per map (particle
    filter seeds 0..K-1: one run's figures vary by up to 0.6 cm after SETTLE_S s, 3 cm whole-run) and the
    mean of the K runs' RMSEs."""
    from fgloc.pipeline import localize_recording

    rec = recording(data / f"fresh-{route}-{fps:g}fps-{seed}", 1.0, fps, seed, route)
    gt = rec.groundtruth
    every = max(1, round(fps / 2))
    at, late_gt = gt.poses[:n:every], (gt.t[:n:every] >= gt.t[0] + SETTLE_S)
    for label, m in {"true map": MAP, **maps}.items():
        if label != "true map":
            off = np.abs(lateral_offsets(read_map(m), read_map(MAP), at))
            print(f"  {label}: lateral offset from the true map along the lap ({np.isfinite(off).sum()} GT poses, "
                  f"every {every} frames) mean {100 * np.nanmean(off):.2f} cm, after the first {SETTLE_S:g} s "
                  f"{100 * np.nanmean(off[late_gt]):.2f} cm, max {100 * np.nanmax(off):.1f} cm")
        rmse = []
        for k in range(pf_seeds):
            out = out_root / (f"localize-{label.replace(' ', '-')}" + (f"-pf{k}" if pf_seeds > 1 else ""))
            run_cfg = cfg.model_copy(update={"pf": cfg.pf.model_copy(update={"seed": k})}) if pf_seeds > 1 else cfg
            s = localize_recording(dataclasses.replace(rec, map_path=m), run_cfg, out, max_frames=n, progress=False)
            lat = s["metrics"]["vehicle_frame"]["lateral_m"]
            e = np.genfromtxt(out / "errors.csv", delimiter=",", names=True)
            late = e["lateral"][e["t"] >= e["t"][0] + SETTLE_S]
            rmse.append((lat["rmse"], np.sqrt(np.mean(late ** 2))))
            print(f"  on the {label:<18}{f' (pf seed {k})' if pf_seeds > 1 else ''}: {s['frames']} frames, lateral "
                  f"error median {100 * lat['median']:.1f} cm, p95 {100 * lat['p95']:.1f} cm, rmse {100 * lat['rmse']:.1f} "
                  f"cm; after the first {SETTLE_S:g} s: mae {100 * np.mean(np.abs(late)):.1f} cm, rmse "
                  f"{100 * rmse[-1][1]:.1f} cm")
        if pf_seeds > 1:
            whole, after = 100 * np.mean(rmse, axis=0)
            print(f"  on the {label:<18}: mean of {pf_seeds} pf seeds: lateral rmse {whole:.1f} cm; after the first "
                  f"{SETTLE_S:g} s {after:.1f} cm")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--laps", type=float, default=3.0)
    ap.add_argument("--fps", type=float, default=30.0, help="render rate; graph nodes at about 10 Hz "
                    "(mapping.frame_step = fps / 10 unless --set)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--route", default="lap-left")
    ap.add_argument("--data", type=Path, default=Path("/tmp/fgloc-mapping"))
    ap.add_argument("--keep", type=Path, default=None, help="write the built map folder here")
    ap.add_argument("--compare-icp", action="store_true")
    ap.add_argument("--localize", type=int, default=0, help="frames of a fresh lap to localise on both maps")
    ap.add_argument("--pf-seeds", type=int, default=1, help="with --localize: localise each map this many times "
                    "(particle filter seeds 0..K-1) and print the mean")
    ap.add_argument("--gt-closures", action="store_true", help="with --keep: also the map whose accepted closures "
                    "take their relative poses from GT (and the same anchor points): what perfect closures give")
    ap.add_argument("--anchor-points", type=int, default=0, help="anchor the build by N simulated hand-marked "
                    "points (nodes spread along the first lap, optimised vs GT position)")
    ap.add_argument("--cache", type=Path, default=None, help="pickle of the VO + masks pass: reused when present "
                    "(to try mapping settings without re-running the front end)")
    ap.add_argument("--config", type=Path, default=REPO / "eval" / "mapping_sim.yaml",
                    help="mapping config (the pose-graph noise calibrated on these laps)")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--duckietown", action="store_true",
                    help="only the real Duckietown run (eval/mapping_duckietown.yaml + --set)")
    ap.add_argument("--reference", type=Path, default=None,
                    help="with --duckietown: also the graph nodes' error against this TUM trajectory (e.g. `fgloc "
                    "localize` with iSAM2 on the town map, which follows the lane where the watchtower GT does not)")
    args = ap.parse_args()
    if args.duckietown:
        duckietown(args.cache, args.set, args.anchor_points, args.reference)
        return
    cfg = load_config(args.config, [f"mapping.frame_step={max(1, round(args.fps / 10))}", *args.set])
    rec = recording(args.data / f"{args.route}-{args.laps:g}laps-{args.fps:g}fps-{args.seed}", args.laps, args.fps,
                    args.seed, args.route)
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    t0 = time.perf_counter()
    if args.cache is not None and args.cache.is_file():
        track = pickle.loads(args.cache.read_bytes())
    else:
        track = track_recording(rec, cfg, anchor="start", progress=False)
        if args.cache is not None:
            args.cache.write_bytes(pickle.dumps(track))
    t1 = time.perf_counter()
    vo_error_growth(track, rec.groundtruth)
    result = build_map([track], cfg, anchor="start", progress=False)
    start_anchored = result
    if args.anchor_points:
        points = simulated_anchor_points(result, rec.groundtruth, args.laps, args.anchor_points)
        result = build_map([track], cfg, anchor="start", progress=False, anchor_points=points)
    t2 = time.perf_counter()
    r = result.report
    print(f"{len(rec)} frames, {r['nodes']} nodes, {r['submaps']} submaps: VO + masks {t1 - t0:.0f} s "
          f"({1000 * (t1 - t0) / len(rec):.0f} ms/frame), closures + graph + map {t2 - t1:.0f} s")
    print(f"closures: {r['proposed']} proposed, {r['accepted']} accepted, {r['rejected']} rejected")
    p = r["planted_false_candidate"]
    print(f"planted false candidate (s {p['a_s_m']:.0f} m vs {p['b_s_m']:.0f} m, descriptor distance "
          f"{p['descriptor_distance']:.3f}): {'ACCEPTED' if p['accepted'] else 'rejected'} ({p['reason']})")
    lap_crossings(result, rec.groundtruth, args.laps)
    acc_rows = [c for c in r["closures"] if c.get("residual_m") is not None]
    if acc_rows:
        res = np.array([c["residual_m"] for c in acc_rows])
        w = np.array([c["gnc_weight"] for c in acc_rows])
        print(f"accepted closure residuals after optimisation: median {100 * np.median(res):.1f} cm, max "
              f"{100 * res.max():.1f} cm; GNC weight < 0.5 for {int((w < 0.5).sum())} of them")
    closure_error_split(result, rec.groundtruth)
    e = r["trajectory_error"][0]
    for k in ("before", "after"):
        t = e[k]["translation_m"]
        print(f"trajectory error vs GT {k:<6}: median {100 * t['median']:.1f} cm, p95 {100 * t['p95']:.1f} cm, "
              f"max {100 * t['max']:.1f} cm")
    if r["anchor_points"] is not None:
        f = r["anchor_points"]
        print(f"anchored by {len(f['points'])} simulated points: rigid fit {100 * f['transform']['x_m']:.1f}, "
              f"{100 * f['transform']['y_m']:.1f} cm, {f['transform']['yaw_deg']:.3f} deg, residual rmse "
              f"{100 * f['rigid_rmse_m']:.1f} cm ("
              + ", ".join(f"{100 * p['rigid_residual_m']:.1f}" for p in f["points"])
              + f"); after the graph with them {100 * f['rmse_m']:.1f} cm")
    truth = read_map(MAP)
    print("painted-line chamfer distance, both directions pooled:")
    if result is not start_anchored:
        chamfer_line("built map (start-pose frame)", start_anchored.lane_map, start_anchored.observed, truth)
    chamfer_line("built map (anchor-points frame)" if r["anchor_points"] else "built map (start-pose frame)",
                 result.lane_map, result.observed, truth)
    a = associate(Trajectory(track.t, result.optimised), rec.groundtruth)
    on_gt = map_on(a.gt, [track], cfg)
    chamfer_line("map on GT poses (masks only)", *on_gt, truth)
    T = align_se2(a.est[:, :2], a.gt[:, :2])
    chamfer_line("optimised poses SE(2)-aligned to GT",
                 *map_on(compose(np.broadcast_to(T, a.est.shape), a.est), [track], cfg), truth)
    print(f"  (alignment of the optimised trajectory to GT: {100 * np.hypot(*T[:2]):.1f} cm, "
          f"{np.degrees(T[2]):.3f} deg; VO path length {track_path(result):.2f} m vs GT {gt_path(a):.2f} m)")
    maps = {}
    if args.keep is not None:
        if result is not start_anchored:
            maps["start-anchored map"] = write_build(start_anchored, args.keep.with_name(args.keep.name + "-start"),
                                                     cfg, [str(rec.root)])
        maps["point-anchored map" if r["anchor_points"] else "built map"] = write_build(result, args.keep, cfg,
                                                                                          [str(rec.root)])
        if args.gt_closures:
            poses = gt_closure_poses(result, rec.groundtruth, cfg, args.laps, args.anchor_points)
            m = map_on(poses, [track], cfg)
            chamfer_line("built map, closures from GT", *m, truth)
            maps["map, GT closures"] = write_map(m[0], args.keep.with_name(args.keep.name + "-gtclosures"),
                                                 comment="the build with its closures' relative poses from GT")
        if args.localize:  # the floor: the same masks on the GT poses (no pose or placement error)
            maps["map on GT poses"] = write_map(on_gt[0], args.keep.with_name(args.keep.name + "-gt"),
                                                comment="lane masks of the build accumulated on the GT poses")
        print("wrote " + ", ".join(map(str, maps.values())))
    if args.compare_icp:
        print("registration variants on the same candidates:")
        compare_icp(result, rec.groundtruth, cfg)
    if args.localize and args.keep is not None:
        print(f"localising {args.localize} frames of a fresh lap:")
        localize(args.localize, maps, args.data, args.fps, args.seed + 1, args.route, load_config(),
                 args.keep.parent, args.pf_seeds)


def duckietown(cache: Path | None, overrides: list[str] = (), anchor_points: int = 0,
               reference: Path | None = None, camera: Path | None = None) -> dict | None:
    """The real Duckietown run: build with eval/mapping_duckietown.yaml and the calibrated camera; trajectory
    error vs GT before / after closure (GT with y < 0 excluded: watchtower error, see the data README) and
    the built paint's distance to the town map's paint. ``anchor_points`` N: also the build anchored by N
    nodes spread along the run (GT y >= 0), their built position paired with their GT position. Returns the
    figures (eval/realdata.py tabulates them), None without the data. ``reference``: a TUM trajectory the
    nodes before / after closure are also scored against (vehicle frame; no y exclusion). ``camera``: another
    camera.yaml than configs/cameras/duckietown-autobot04.yaml."""
    data = Path(os.environ.get("FGLOC_DATA", REPO.parent / "shared" / "data")) / "duckietown-autobot04"
    if not data.is_dir():
        print(f"{data} is absent: no Duckietown figures")
        return None
    from fgloc.formats.camera import read_camera

    cfg = load_config(REPO / "eval" / "mapping_duckietown.yaml", overrides)
    rec = dataclasses.replace(read_recording(data),
                              camera=read_camera(camera or REPO / "configs" / "cameras" / "duckietown-autobot04.yaml"))
    if cache is not None and cache.is_file():
        track = pickle.loads(cache.read_bytes())
    else:
        track = track_recording(rec, cfg, anchor="start", progress=False)
        if cache is not None:
            cache.write_bytes(pickle.dumps(track))
    result = build_map([track], cfg, anchor="start", progress=False)
    r = result.report
    bridged_runs(track, rec.groundtruth)
    print(f"duckietown-autobot04: {r['nodes']} nodes, {r['submaps']} submaps; closures {r['proposed']} proposed, "
          f"{r['accepted']} accepted, {r['rejected']} rejected; planted: "
          f"{'ACCEPTED' if r['planted_false_candidate']['accepted'] else 'rejected'} "
          f"({r['planted_false_candidate']['reason']})" if r["planted_false_candidate"] else "no planted candidate")
    for c in r["closures"]:
        if not c["planted"]:
            print(f"  closure s {c['a_s_m']:.2f} m <-> {c['b_s_m']:.2f} m: {'accepted' if c['accepted'] else c['reason']}, "
                  f"fitness {c['fitness']:.2f}, rmse {100 * c['rmse_m']:.1f} cm, correction {100 * c['correction_m']:.0f} cm, "
                  f"residual {100 * c.get('residual_m', np.nan):.1f} cm, GNC weight {c.get('gnc_weight')}")

    def trajectory_line(label: str, poses: np.ndarray) -> dict:
        a = associate(Trajectory(track.t, poses), rec.groundtruth)
        keep = a.gt[:, 1] >= 0
        e = np.linalg.norm(a.est[keep, :2] - a.gt[keep, :2], axis=1)
        T = align_se2(a.est[keep, :2], a.gt[keep, :2])
        ea = np.linalg.norm(compose(np.broadcast_to(T, a.est[keep].shape), a.est[keep])[:, :2] - a.gt[keep, :2], axis=1)
        print(f"  trajectory error vs GT (y >= 0) {label:<6}: median {100 * np.median(e):.1f} cm, "
              f"p95 {100 * np.percentile(e, 95):.1f} cm, max {100 * e.max():.1f} cm; SE(2)-aligned median "
              f"{100 * np.median(ea):.1f} cm, max {100 * ea.max():.1f} cm")
        return {"median_m": float(np.median(e)), "p95_m": float(np.percentile(e, 95)), "max_m": float(e.max()),
                "aligned_median_m": float(np.median(ea))}

    out = {"proposed": r["proposed"], "accepted": r["accepted"],
           "before": trajectory_line("before", result.odometry), "after": trajectory_line("after", result.optimised)}
    if reference is not None:
        ref = read_tum(reference)
        for label, poses in (("before", result.odometry), ("after", result.optimised)):
            g, ok = interpolate_poses(ref.t, ref.poses, track.t)
            v = vehicle_frame_errors(poses[ok], g[ok])
            d = np.hypot(v[:, 0], v[:, 1])
            print(f"  node error vs {reference.name} {label:<6}: median {100 * np.median(d):.1f} cm, p95 "
                  f"{100 * np.percentile(d, 95):.1f} cm, lateral MAE {100 * np.abs(v[:, 1]).mean():.1f} cm, heading "
                  f"MAE {np.degrees(np.abs(v[:, 2]).mean()):.1f} deg ({ok.sum()} nodes)")
            out[f"reference_{label}"] = {"median_m": float(np.median(d)), "lateral_mae_m": float(np.abs(v[:, 1]).mean())}
    truth = read_map(data / "map")
    out["paint"] = chamfer_line("built map (start-pose frame)", result.lane_map, result.observed, truth)
    if anchor_points:
        g, _ = interpolate_poses(rec.groundtruth.t, rec.groundtruth.poses, track.t)
        ok = np.flatnonzero(g[:, 1] >= 0)
        nodes = ok[np.linspace(0, len(ok) - 1, anchor_points).astype(int)]
        pts = np.column_stack([result.optimised[nodes, :2], g[nodes, :2]])
        anchored = build_map([track], cfg, anchor="start", progress=False, anchor_points=pts)
        f = anchored.report["anchor_points"]
        print(f"  anchored by {anchor_points} GT points: rigid fit residual rmse {100 * f['rigid_rmse_m']:.1f} cm, "
              f"after the graph with them {100 * f['rmse_m']:.1f} cm")
        trajectory_line(f"{anchor_points} points", anchored.optimised)
        out["paint_points"] = chamfer_line(f"built map ({anchor_points} points)", anchored.lane_map,
                                           anchored.observed, truth)
    a = associate(Trajectory(track.t, result.optimised), rec.groundtruth)
    out["paint_gt_poses"] = chamfer_line("map on GT poses (masks + BEV only)", *map_on(a.gt, [track], cfg), truth)
    return out


def bridged_runs(track, gt: Trajectory, min_nodes: int = 3) -> None:
    """Each run of at least ``min_nodes`` graph nodes whose odometry step the VO bridged (constant velocity):
    its heading change in the odometry against the GT's across it (both ends with GT at y >= 0)."""
    if track.bridged_s is None:
        return
    g, ok = interpolate_poses(gt.t, gt.poses, track.t)
    on = np.concatenate([[False], track.bridged_s[1:] > 0, [False]])
    starts, ends = np.flatnonzero(~on[:-1] & on[1:]), np.flatnonzero(on[:-1] & ~on[1:])  # nodes a..b-1 bridged
    print(f"  VO bridged {track.bridged_s.sum():.1f} s of {track.t[-1] - track.t[0]:.1f} s; runs of >= {min_nodes} nodes:")
    for a, b in zip(starts, ends):
        i, j = a - 1, b - 1  # the node before the run and its last node
        if b - a < min_nodes or not (ok[i] and ok[j] and g[i, 1] >= 0 and g[j, 1] >= 0):
            continue
        dv = between(track.odometry[i], track.odometry[j])[2]
        dg = between(g[i], g[j])[2]
        print(f"    t {track.t[i] - track.t[0]:5.2f}-{track.t[j] - track.t[0]:5.2f} s ({b - a} nodes): heading change "
              f"odometry {dv:+.2f} rad, GT {dg:+.2f} rad")


def track_path(result) -> float:
    return float(np.linalg.norm(np.diff(result.odometry[:, :2], axis=0), axis=1).sum())


def gt_path(a) -> float:
    return float(np.linalg.norm(np.diff(a.gt[:, :2], axis=0), axis=1).sum())


if __name__ == "__main__":
    main()
