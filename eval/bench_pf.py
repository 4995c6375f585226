"""Particle-filter front end benchmark (one thread).

    OMP_NUM_THREADS=1 python eval/bench_pf.py timing              # ms/frame per stage, 200 particles
    OMP_NUM_THREADS=1 python eval/bench_pf.py similarity          # hog-l2 vs hog-chi2 vs chamfer, own-view masks
    OMP_NUM_THREADS=1 python eval/bench_pf.py sim --frames 300    # PF + Kalman on a simulated drive (lanes + VO)
    OMP_NUM_THREADS=1 python eval/bench_pf.py kidnap --frames 600 # 3 s dropped at 4/8/12 s, seeds 0-2: recovery
    OMP_NUM_THREADS=1 python eval/bench_pf.py kidnap --hide-gap   # ... with the gap's length hidden (fallback)
    OMP_NUM_THREADS=1 python eval/bench_pf.py sim --variant similarity=chamfer --variant "view_shape=[32,64];hog_cell=4"

``timing`` and ``similarity`` use the shipped map ``maps/rdw-practice`` and the simulated kart camera's
seen-region; observations in ``similarity`` are the map itself at the true pose (full BEV resolution,
10 % pixel dropout), so they measure the front end alone. ``sim`` runs the real chain: simulator ->
BEV -> lane masks -> VO -> PF -> Kalman, and scores it against the simulator's ground truth.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from fgloc.bev import BevGrid, BevWarper
from fgloc.config import ParticleConfig
from fgloc.formats.camera import read_camera
from fgloc.formats.maps import read_map
from fgloc.geometry import between
from fgloc.pf.filter import ParticleFilter, systematic_resample
from fgloc.pf.hog import hog
from fgloc.pf.similarity import weights_from_distances
from fgloc.pf.views import MapViews

cv2.setNumThreads(1)
MAP = REPO / "maps" / "rdw-practice"
CAMERA = REPO / "configs" / "cameras" / "kart-sim.yaml"


def route_poses(route: np.ndarray, n: int, s0: float, step: float) -> np.ndarray:
    seg = np.diff(np.vstack([route, route[:1]]), axis=0)
    L = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0], np.cumsum(L)])
    s = (s0 + np.arange(n) * step) % cum[-1]
    k = np.searchsorted(cum, s, side="right") - 1
    xy = route[k] + seg[k] * ((s - cum[k]) / L[k])[:, None]
    return np.column_stack([xy, np.arctan2(seg[k, 1], seg[k, 0])])


def ms(f, reps: int) -> float:
    """Median ms of ``reps`` calls (after one warm-up): robust to other jobs on a shared machine."""
    f()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) * 1e3


def timing(reps: int = 20) -> None:
    lane_map, grid = read_map(MAP), BevGrid()
    valid = BevWarper(read_camera(CAMERA), grid).valid
    route = next(iter(lane_map.routes.values())).points
    pose = route_poses(route, 1, 30.0, 0.1)[0]
    rng = np.random.default_rng(0)
    # a tracking cloud (the 10-seed suite's PF spread: 4 cm, 0.010 rad) and a wide one (after a gap)
    poses = pose + rng.standard_normal((200, 3)) * [0.04, 0.04, 0.01]
    wide = pose + rng.standard_normal((200, 3)) * [0.3, 0.3, 0.05]
    mask = ((MapViews(lane_map, grid).render(pose[None])[0] > 0.5) & valid).astype(np.uint8) * 255
    print(f"map {lane_map.image.shape[1]}x{lane_map.image.shape[0]} px, 200 particles, one thread; ms/frame")
    print(f"{'view':>8} {'similarity':>10} {'render':>7} {'hog':>6} {'weights':>8} {'resample':>9} {'update':>7} {'wide':>7}")
    for shape, cell, sim in [((64, 128), 8, "hog-l2"), ((64, 128), 8, "chamfer"), ((32, 64), 4, "hog-l2"),
                             ((32, 64), 4, "chamfer"), ((32, 64), 8, "hog-l2")]:
        cfg = ParticleConfig(view_shape=shape, hog_cell=cell, similarity=sim, n_init=200, recovery=False)
        pf = ParticleFilter(cfg, lane_map, grid, valid=valid)
        pf.init(pose, [0.3, 0.3, 0.05])
        views, s = pf.views, pf.similarity
        obs = s.prepare(views.observe(mask))
        stack = views.render(poses)
        t_render = ms(lambda: views.render(poses), reps)
        t_hog = ms(lambda: hog(stack, pf.hog_params), reps) if sim.startswith("hog") else 0.0
        # weights: the similarity's distance (includes HOG of the views for hog-*) minus HOG -> distances + exp
        t_w = ms(lambda: weights_from_distances(s.distance(obs, stack), cfg.temperature), reps) - t_hog
        w = rng.random(200)
        w /= w.sum()
        t_rs = ms(lambda: poses[systematic_resample(w, 200, rng)], reps)

        def full_update(cloud):
            pf.poses, pf.weights = cloud.copy(), np.full(200, 1 / 200)
            pf.update(mask, valid)
        t_up, t_wide = ms(lambda: full_update(poses), reps), ms(lambda: full_update(wide), reps)
        print(f"{shape[0]}x{shape[1]:<4} {sim + f'/c{cell}':>10} {t_render:7.2f} {t_hog:6.2f} {t_w:8.2f} {t_rs:9.3f} "
              f"{t_up:7.2f} {t_wide:7.2f}")


def similarity(frames: int = 300) -> None:
    lane_map, grid = read_map(MAP), BevGrid()
    valid = BevWarper(read_camera(CAMERA), grid).valid
    full = MapViews(lane_map, grid)
    print(f"own-view masks, 10 % dropout, noisy odometry (2 cm, 1 cm, 0.005 rad per step), {frames} frames at "
          "0.1 m, per route; errors from frame 20 on")
    print(f"{'route':>10} {'similarity':>10} {'view':>7} {'lat MAE':>8} {'lat max':>8} {'long MAE':>9} "
          f"{'yaw MAE':>8} {'ms/frame':>9}")
    for name, r in lane_map.routes.items():
        truth = route_poses(r.points, frames, 10.0, 0.1)
        for sim, shape, cell in [("hog-l2", (64, 128), 8), ("hog-chi2", (64, 128), 8), ("chamfer", (64, 128), 8),
                                 ("hog-l2", (32, 64), 4), ("chamfer", (32, 64), 4)]:
            rng = np.random.default_rng(0)
            cfg = ParticleConfig(similarity=sim, view_shape=shape, hog_cell=cell)
            pf = ParticleFilter(cfg, lane_map, grid, seed=0, valid=valid)
            pf.init(truth[0] + [0.2, -0.2, 0.03], [0.5, 0.5, 0.1])
            sig = np.array([0.02, 0.01, 0.005])
            err, t_pf = [], 0.0
            for k in range(frames):
                view = full.render(truth[k][None])[0]
                mask = ((view > 0.5) & (rng.random(view.shape) > 0.1) & valid).astype(np.uint8) * 255
                t0 = time.perf_counter()
                if k:
                    pf.predict(between(truth[k - 1], truth[k]) + rng.standard_normal(3) * sig, np.diag(sig ** 2))
                est = pf.update(mask, valid)
                t_pf += time.perf_counter() - t0
                err.append(between(truth[k], est.pose))
            e = np.abs(np.array(err)[20:])
            print(f"{name:>10} {sim:>10} {shape[0]}x{shape[1]:<4} {e[:, 1].mean():8.3f} {e[:, 1].max():8.3f} "
                  f"{e[:, 0].mean():9.3f} {e[:, 2].mean():8.4f} {t_pf / frames * 1e3:9.1f}")


def prepare_sim(out: Path, frames: int, seed: int, conditions: str, route: str | None):
    """Simulate (once: reused when ``out`` exists) and run BEV -> lane masks -> VO over the recording;
    the per-frame masks and steps are cached in ``out/pf_inputs_<hash of the lane/VO code>.npz``."""
    from fgloc.config import LaneConfig, OdometryConfig
    from fgloc.formats.recording import read_recording
    from fgloc.lanes import LaneDetector
    from fgloc.odometry import OdometryStep, VisualOdometry
    from fgloc.sim import simulate

    if not (out / "recording.yaml").is_file():
        simulate(MAP, out, laps=1.0, route=route, conditions=conditions, seed=seed, max_frames=frames,
                 progress=False, overwrite=True)
    rec = read_recording(out)
    grid = BevGrid()
    warper = BevWarper(rec.camera, grid)
    # keyed by the lane and VO code and configs: a stale cache would score an old VO
    import hashlib
    key = hashlib.sha1(b"".join((REPO / "fgloc" / f).read_bytes() for f in ("lanes.py", "odometry.py"))
                       + repr((LaneConfig(), OdometryConfig())).encode()).hexdigest()[:10]
    cache = out / f"pf_inputs_{key}.npz"
    if cache.is_file():
        z = np.load(cache)
        steps = [None] + [OdometryStep(float(t), float(dt), d, c if ok else None, int(n), bool(ok))
                          for t, dt, d, c, n, ok in zip(z["t"][1:], z["dt"], z["delta"], z["cov"], z["n"], z["ok"])]
        return rec, grid, warper, z["t"], list(z["masks"]), steps
    det, vo = LaneDetector(LaneConfig()), VisualOdometry(OdometryConfig(), grid, rec.camera)
    times, masks, steps = [], [], []
    for frame in rec.frames():
        bev = warper.warp(frame.image)
        gray = cv2.cvtColor(bev, cv2.COLOR_BGR2GRAY) if bev.ndim == 3 else bev
        times.append(frame.t)
        masks.append(det.mask(bev, warper.valid))
        steps.append(vo.step(gray, frame.t, warper.valid))
    st = steps[1:]
    np.savez_compressed(cache, t=np.array(times), masks=np.array(masks), dt=[s.dt for s in st],
                        delta=[s.delta for s in st], cov=[s.cov if s.ok else np.zeros((3, 3)) for s in st],
                        n=[s.n_inliers for s in st], ok=[s.ok for s in st])
    return rec, grid, warper, np.array(times), masks, steps


def sim(frames: int, seed: int, conditions: str, route: str | None, out: Path | None, variants: list[str],
        drop: tuple[float, float] | None = None) -> None:
    from fgloc.pf.run import run_pf_kalman

    out = out or Path(tempfile.gettempdir()) / f"bench_pf_sim_{conditions}_{route}_{seed}_{frames}"
    rec, grid, warper, times, masks, steps = prepare_sim(out, frames, seed, conditions, route)
    lane_map = read_map(rec.map_path or MAP)  # the (perhaps deliberately imprecise) map the recording names
    gt = rec.groundtruth
    g = gt.poses[np.clip(np.searchsorted(gt.t, times - 1e-6), 0, len(gt.t) - 1)]
    yaw = np.unwrap(g[:, 2])
    w = 15  # straights: heading changes by under 0.02 rad over +-15 frames (about +-1.5 m)
    straight = np.abs(yaw[np.minimum(np.arange(len(yaw)) + w, len(yaw) - 1)] - yaw[np.maximum(np.arange(len(yaw)) - w, 0)]) < 0.02
    gap_end = None
    if drop is not None:
        times, masks, steps, g, straight, gap_end = drop_frames(times, masks, steps, g, straight, drop)
    n_ok = sum(1 for s in steps[1:] if s is not None and s.ok)
    paint = np.mean([m.mean() > 0.5 for m in masks])
    print(f"{out}: {len(times)} frames, {straight.mean():.0%} on straights, VO ok {n_ok}/{len(times) - 1}, "
          f"masks with paint {paint:.0%}")
    print(f"{'variant':>22} {'lat MAE':>8} {'head MAE':>9} {'head MAE str':>12} {'long RMSE':>10} {'max err':>8} "
          f"{'sig lat':>8} {'ms/frame':>9}")
    for v in variants:
        kw = dict(item.split("=", 1) for item in v.split(";")) if v else {}
        cfg = ParticleConfig(**{k: _parse(x) for k, x in kw.items()})
        t0 = time.perf_counter()
        res = run_pf_kalman(times, masks, steps, lane_map, grid, rec.start_pose, rec.start_sigma, warper.valid,
                            pf_cfg=cfg, seed=seed, progress=False)
        ms_frame = (time.perf_counter() - t0) / len(times) * 1e3
        spread = np.array([s.sigma_vehicle for s in res.pf])
        for label, poses in [("pf", res.pf_poses), ("pf+kalman", res.poses)]:
            e = between(g, poses)
            st = straight
            if gap_end is not None:
                err0, travel = recovery_travel(g, poses, gap_end)
                print(f"{label}: error {err0:.1f} m after the gap; within 0.5 m for good after {travel:.1f} m "
                      f"of travel; {res.n_recoveries} recoveries")
                e = e[:gap_end]  # the accuracy figures below: before the kidnap
            st = straight[:len(e)]
            print(f"{(v or 'default') + ' ' + label:>22} {np.abs(e[:, 1]).mean():8.3f} {np.abs(e[:, 2]).mean():9.4f} "
                  f"{np.abs(e[st, 2]).mean():12.4f} {np.sqrt(np.mean(e[:, 0] ** 2)):10.3f} "
                  f"{np.linalg.norm(e[:, :2], axis=1).max():8.2f} {spread[:, 1].mean():8.3f} {ms_frame:9.1f}")


def drop_frames(times, masks, steps, g, straight, drop: tuple[float, float]):
    """Kidnap: frames in [drop[0], drop[0] + drop[1]) s after the start never arrive; the VO step of the
    first frame after the gap is a failed one (None). Returns the kept inputs and the index of that frame."""
    lost = (times >= times[0] + drop[0]) & (times < times[0] + drop[0] + drop[1])
    idx = np.flatnonzero(~lost)
    after_gap = np.flatnonzero(lost)[-1] + 1
    gap_end = int(np.searchsorted(idx, after_gap))
    steps = [None if i == after_gap else steps[i] for i in idx]
    return times[idx], [masks[i] for i in idx], steps, g[idx], straight[idx], gap_end


def recovery_travel(g: np.ndarray, poses: np.ndarray, gap_end: int) -> tuple[float, float]:
    """(position error right after the gap m, travel m from the gap until the error stays under 0.5 m;
    inf when it never does)."""
    d = np.linalg.norm(between(g, poses)[:, :2], axis=1)
    bad = np.flatnonzero(d[gap_end:] >= 0.5)
    back = gap_end + (bad[-1] + 1 if len(bad) else 0)
    if back >= len(d):
        return float(d[gap_end]), float("inf")
    return float(d[gap_end]), float(np.sum(np.linalg.norm(np.diff(g[gap_end:back + 1, :2], axis=0), axis=1)))


def kidnap(frames: int, seeds: list[int], starts: list[float], seconds: float, conditions: str,
           variants: list[str], gap_dt: bool) -> None:
    """Recovery after ``seconds`` of dropped frames, per seed and drop start: travel until the PF stays
    within 0.5 m. ``gap_dt`` False hides the gap's length from the filter (the whole-track fallback)."""
    from fgloc.pf.run import run_pf_kalman

    print(f"{seconds:g} s of frames dropped; PF position error after the gap, travel until within 0.5 m for good"
          f"{'' if gap_dt else ' (gap length hidden from the filter)'}")
    print(f"{'variant':>22} {'seed':>4} {'drop at':>7} {'moved':>6} {'err after':>9} {'travel':>7} "
          f"{'gaps':>4} {'recov':>5}")
    for v in variants:
        kw = dict(item.split("=", 1) for item in v.split(";")) if v else {}
        cfg = ParticleConfig(**{k: _parse(x) for k, x in kw.items()})
        travels = []
        for seed in seeds:
            out = Path(tempfile.gettempdir()) / f"bench_pf_sim_{conditions}_None_{seed}_{frames}"
            rec, grid, warper, times0, masks0, steps0 = prepare_sim(out, frames, seed, conditions, None)
            lane_map = read_map(rec.map_path or MAP)
            gt = rec.groundtruth
            g0 = gt.poses[np.clip(np.searchsorted(gt.t, times0 - 1e-6), 0, len(gt.t) - 1)]
            for start in starts:
                times, masks, steps, g, _, gap_end = drop_frames(times0, masks0, steps0, g0, np.zeros(len(g0), bool),
                                                                 (start, seconds))
                if not gap_dt:  # the filter sees a plain failed step: the times it is given hide the gap
                    times = times.copy()
                    times[gap_end:] -= times[gap_end] - times[gap_end - 1] - (times[1] - times[0])
                pf = run_pf_kalman(times, masks, steps, lane_map, grid, rec.start_pose, rec.start_sigma,
                                   warper.valid, pf_cfg=cfg, seed=seed, progress=False)
                err0, travel = recovery_travel(g, pf.pf_poses, gap_end)
                moved = np.linalg.norm(g[gap_end, :2] - g[gap_end - 1, :2])
                travels.append(travel)
                print(f"{v or 'default':>22} {seed:>4} {start:7.1f} {moved:6.1f} {err0:9.2f} {travel:7.1f} "
                      f"{pf.n_gaps:>4} {pf.n_recoveries:>5}")
        print(f"{v or 'default':>22} worst travel {max(travels):.1f} m, within 20 m in "
              f"{sum(t <= 20 for t in travels)}/{len(travels)}")


def _parse(x: str):
    import yaml
    return yaml.safe_load(x)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=["timing", "similarity", "sim", "kidnap"])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--conditions", default="realistic")
    ap.add_argument("--route", default=None, help="sim: route name (default: the map's first)")
    ap.add_argument("--out", type=Path, default=None, help="sim: recording folder (reused when present)")
    ap.add_argument("--drop", type=float, nargs=2, default=None, metavar=("START_S", "SECONDS"),
                    help="sim: kidnap - frames from START_S for SECONDS never arrive")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="kidnap: simulated drives")
    ap.add_argument("--drop-at", type=float, nargs="+", default=[4.0, 8.0, 12.0], help="kidnap: gap starts, s")
    ap.add_argument("--drop-seconds", type=float, default=3.0, help="kidnap: gap length, s")
    ap.add_argument("--hide-gap", action="store_true", help="kidnap: do not tell the filter the gap's length")
    ap.add_argument("--variant", action="append", default=None,
                    help="sim: ParticleConfig overrides 'key=value;key=value' (repeatable; default: defaults)")
    a = ap.parse_args()
    if a.what == "timing":
        timing()
    elif a.what == "similarity":
        similarity(a.frames)
    elif a.what == "kidnap":
        kidnap(a.frames, a.seeds, a.drop_at, a.drop_seconds, a.conditions, a.variant or [""], not a.hide_gap)
    else:
        sim(a.frames, a.seed, a.conditions, a.route, a.out, a.variant or [""], a.drop)
