"""Back-end benchmark: online solver / window / keyframe / measurement variants on one synthetic stream.

The stream stands in for the VO + particle-filter front end on a kart track (stadium loop, 3 m/s,
30 frames/s): VO steps with white noise and a slow bias (scale and yaw); per-frame lane-mask fixes with
errors correlated in time (AR(1), 1 s) and elongated along the track; a stand-in "particle filter" that
is an EKF over the same VO steps and fixes (so its posterior contains the odometry, as the real cloud
does), whose output is sometimes multimodal and sometimes grossly wrong (2-5 m). Prints, per variant,
the solver update latency (mean / p99 / worst, ms; median over --repeats runs), ms per frame, the state
count, lateral / longitudinal / heading errors, and the mean latency as a ratio to the default.

    OMP_NUM_THREADS=1 python eval/bench_backend.py [--laps 2] [--seed 0] [--repeats 3] [--seeds 5]

``--sim N`` instead runs the real front end (BEV, lanes, VO, particle filter without back-end feedback)
once over N simulated recordings of the shipped map and replays its output into every back end
(odometry only, Kalman, iSAM2 posterior / decorrelated, batch), so all see identical inputs:

    OMP_NUM_THREADS=1 python eval/bench_backend.py --sim 3 --frames 600
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from rich.console import Console
from rich.table import Table
from tqdm import tqdm

from fgloc.backend.batch import BatchGraph
from fgloc.backend.isam import OnlineGraph
from fgloc.backend.odometry_only import OdometryOnly, compose_with_cov, kalman_fuse
from fgloc.bev import BevGrid, BevWarper
from fgloc.config import BackendConfig, PipelineConfig
from fgloc.formats.recording import read_recording
from fgloc.formats.trajectory import Trajectory
from fgloc.geometry import between, compose, rotate_cov, wrap_angle
from fgloc.lanes import LaneDetector
from fgloc.metrics import associate
from fgloc.odometry import VisualOdometry
from fgloc.pf import ParticleFilter

REPO = Path(__file__).resolve().parents[1]

FPS, SPEED = 30.0, 3.0



def error_rows(table, res: dict, first: str, worst: str):
    """Fill ``table`` with one row per variant: mean lateral MAE, longitudinal RMSE, yaw MAE, worst lateral."""
    for col in (first, "lat MAE cm", "lon RMSE cm", "yaw MAE mrad", worst):
        table.add_column(col, justify="right" if col != first else "left")
    for name, rs in res.items():
        table.add_row(name, f"{100 * np.mean([r['lat_mae_m'] for r in rs]):.2f}",
                      f"{100 * np.mean([r['lon_rmse_m'] for r in rs]):.1f}",
                      f"{1e3 * np.mean([r['yaw_mae_rad'] for r in rs]):.2f}",
                      f"{100 * np.max([r['lat_mae_m'] for r in rs]):.2f}")
    return table

def stadium(laps: float, straight=20.0, radius=6.0) -> np.ndarray:
    """Ground-truth poses of a stadium loop driven counter-clockwise, one per frame."""
    step = SPEED / FPS
    lap = 2 * straight + 2 * np.pi * radius
    poses = [np.zeros(3)]
    for s in np.arange(step, laps * lap, step):
        on_straight = (s % lap) % (straight + np.pi * radius) < straight
        poses.append(compose(poses[-1], [step, 0.0, 0.0 if on_straight else step / radius]))
    return np.array(poses)


def stream(gt: np.ndarray, seed: int) -> dict:
    """Synthetic VO steps and stand-in particle-filter output (prior and posterior) for every frame."""
    rng = np.random.default_rng(seed)
    n = len(gt)
    odo_sigma = np.array([0.004, 0.002, 0.002])                     # m, m, rad per frame
    odo_cov = np.diag(odo_sigma ** 2)
    true_d = np.array([between(gt[i - 1], gt[i]) for i in range(1, n)])
    deltas = true_d * [1.01, 1.0, 1.0] + [0.0, 0.0, 0.0005] + rng.normal(0, odo_sigma, (n - 1, 3))
    fix_sigma = np.array([1.0, 0.05, 0.02])                          # one mask: along-track, lateral m; yaw rad
    a = np.exp(-1.0 / FPS)                                           # AR(1), 1 s correlation time
    err = np.zeros((n, 3))
    err[0] = rng.normal(0, fix_sigma)
    for i in range(1, n):
        err[i] = a * err[i - 1] + np.sqrt(1 - a * a) * rng.normal(0, fix_sigma)
    pf = {"prior": [], "post": []}
    pose, cov = gt[0].copy(), np.diag([0.1, 0.1, 0.02]) ** 2
    for i in range(n):
        if i:
            pose, cov = compose_with_cov(pose, cov, deltas[i - 1], 1.5 ** 2 * odo_cov)  # PF motion noise x1.5
        pf["prior"].append((pose.copy(), cov.copy()))
        fix_cov = rotate_cov(np.diag(fix_sigma ** 2), gt[i, 2])
        pose, cov = kalman_fuse(pose, cov, compose(gt[i], err[i]), fix_cov)
        pf["post"].append((pose.copy(), cov.copy()))
    outlier = rng.random(n) < 0.02
    shift = rng.uniform(2, 5, (n, 1)) * rng.choice([-1, 1], (n, 2))
    reported = [(p + np.r_[shift[i], 0.0], c) if outlier[i] else (p, c) for i, (p, c) in enumerate(pf["post"])]
    return {"deltas": deltas, "odo_cov": odo_cov, "prior": pf["prior"], "post": reported,
            "multimodal": rng.random(n) < 0.05}


def run(backend, gt, data, decorrelate=False, per_frame_estimate=True):
    t = np.arange(len(gt)) / FPS
    est = np.zeros_like(gt)
    backend.add_prior(0.0, gt[0], np.diag([0.1, 0.1, 0.02]) ** 2)
    start = time.perf_counter()
    for i in range(len(gt)):
        if i:
            backend.add_odometry(t[i], data["deltas"][i - 1], data["odo_cov"])
        pose, cov = data["post"][i]
        backend.add_measurement(t[i], pose, cov, multimodal=bool(data["multimodal"][i]),
                                **({"prior": data["prior"][i]} if decorrelate else {}))
        if per_frame_estimate:
            est[i] = backend.estimate()[0]
    ms_frame = 1e3 * (time.perf_counter() - start) / len(gt)
    return est, ms_frame


def errors(est, gt) -> dict[str, float]:
    """Lateral / longitudinal (in the true vehicle frame) and heading errors."""
    d = np.array([between(g, e) for g, e in zip(gt, est)])
    return {"lat_mae_m": float(np.mean(np.abs(d[:, 1]))), "lon_rmse_m": float(np.sqrt(np.mean(d[:, 0] ** 2))),
            "yaw_mae_rad": float(np.mean(np.abs(wrap_angle(d[:, 2]))))}


def latency_table(gt, data, repeats: int) -> Table:
    """Solver x window x keyframe policy; repeats interleaved so all variants see the same machine load."""
    variants = {"default": BackendConfig()}
    for solver in ("fixed_lag", "isam2_window", "isam2_full"):
        for window in (1.0, 3.0, 10.0) if solver != "isam2_full" else (3.0,):
            for kf in ("every", "motion"):
                name = f"{solver} {window:g}s {kf}" if solver != "isam2_full" else f"{solver} {kf}"
                variants[name] = BackendConfig(online_solver=solver, window=window, keyframes=kf)
    runs: dict[str, list] = {name: [] for name in variants}
    for _ in range(repeats):
        for name, cfg in variants.items():
            g = OnlineGraph(cfg)
            est, ms = run(g, gt, data)
            runs[name].append((g.latency_stats(), ms, g.n_states, est))
    table = Table(title=f"online solvers, {len(gt)} frames at {FPS:g} fps, median of {repeats} interleaved runs")
    for col in ("variant", "wall mean ms", "wall p99 ms", "wall max ms", "cpu mean ms", "cpu max ms", "ms/frame",
                "states", "lat MAE cm", "lon RMSE cm", "yaw MAE mrad", "cpu mean / default", "cpu max / default"):
        table.add_column(col, justify="right" if col != "variant" else "left")
    keys = ("mean_ms", "p99_ms", "max_ms", "cpu_mean_ms", "cpu_max_ms")
    med = {name: {k: float(np.median([r[0][k] for r in rs])) for k in keys} for name, rs in runs.items()}
    for name, rs in runs.items():
        lat, e = med[name], errors(rs[-1][3], gt)
        table.add_row(name, *(f"{lat[k]:.3f}" for k in keys),
                      f"{np.median([r[1] for r in rs]):.3f}", str(rs[-1][2]), f"{100 * e['lat_mae_m']:.2f}",
                      f"{100 * e['lon_rmse_m']:.1f}", f"{1e3 * e['yaw_mae_rad']:.2f}",
                      f"{lat['cpu_mean_ms'] / med['default']['cpu_mean_ms']:.2f}",
                      f"{lat['cpu_max_ms'] / med['default']['cpu_max_ms']:.2f}")
    return table


def accuracy_table(laps: float, seeds: list[int]) -> Table:
    """Pose-factor variants (double counting, kernel, gate) and the baselines, mean over seeds."""
    d = BackendConfig()
    variants: dict[str, tuple[BackendConfig, bool]] = {
        f"default (posterior x{d.measurement_cov_scale:g}, {d.robust_kernel} {d.robust_param:g})": (d, False)}
    for scale in (1.0, 2.0, 10.0):
        variants[f"posterior x{scale:g}"] = (BackendConfig(measurement_cov_scale=scale), False)
    variants["decorrelated (prior given)"] = (d, True)
    variants["decorrelated, no kernel"] = (BackendConfig(robust_kernel="none"), True)
    for kernel, param in (("cauchy", 2.5), ("huber", 1.345), ("huber", 3.0), ("none", 1.0)):
        variants[f"{kernel} {param:g}" if kernel != "none" else "no kernel"] = (
            BackendConfig(robust_kernel=kernel, robust_param=param), False)
    variants["gate chi2 25"] = (BackendConfig(gate_chi2=25.0), False)
    variants["no gate"] = (BackendConfig(gate_chi2=None), False)
    variants["no gate, no kernel"] = (BackendConfig(gate_chi2=None, robust_kernel="none"), False)
    variants["decorrelated, no gate"] = (BackendConfig(gate_chi2=None), True)
    gt = stadium(laps)
    res: dict[str, list[dict]] = {name: [] for name in [*variants, "odometry only", "stand-in PF", "batch LM",
                                                       "batch LM decorrelated"]}
    for seed in seeds:
        data = stream(gt, seed)
        for name, (cfg, decorrelate) in variants.items():
            res[name].append(errors(run(OnlineGraph(cfg), gt, data, decorrelate)[0], gt))
        res["odometry only"].append(errors(run(OdometryOnly(), gt, data)[0], gt))
        res["stand-in PF"].append(errors(np.array([p for p, _ in data["post"]]), gt))
        for name, decorrelate in (("batch LM", False), ("batch LM decorrelated", True)):
            batch = BatchGraph(BackendConfig())
            run(batch, gt, data, decorrelate, per_frame_estimate=False)
            res[name].append(errors(batch.smooth().poses, gt))
    table = Table(title=f"pose-factor variants, online ({d.online_solver} {d.window:g} {d.window_unit}, "
                        f"keyframes {d.keyframes}) unless batch; mean over "
                        f"seeds {seeds[0]}..{seeds[-1]}, {len(gt)} frames each")
    return error_rows(table, res, "variant", "worst-seed lat MAE cm")


def front_end_log(rec_dir: Path, cfg: PipelineConfig) -> tuple[dict, np.ndarray, np.ndarray]:
    """Run BEV, lanes, VO and the particle filter over a recording; the per-frame inputs of a back end."""
    rec = read_recording(rec_dir)
    grid = BevGrid.from_config(cfg.bev)
    warper, lanes, vo = BevWarper(rec.camera, grid), LaneDetector(cfg.lanes), VisualOdometry(cfg.odometry, grid)
    pf = ParticleFilter(cfg.pf, rec.load_map(), grid, seed=0)
    sigma = np.asarray(rec.start_sigma, float)
    pf.init(rec.start_pose, sigma)
    log = {"t": [], "delta": [], "odo_cov": [], "prior": [], "post": [], "use": [], "start": (rec.start_pose, sigma)}
    for frame in tqdm(rec.frames(), total=len(rec), desc=f"front end {rec.name}", unit="frame"):
        bev = warper.warp(frame.image)
        mask = lanes.mask(bev, warper.valid)
        step = vo.step(bev if bev.ndim == 2 else cv2.cvtColor(bev, cv2.COLOR_BGR2GRAY), frame.t, warper.valid)
        ok = step is not None and step.ok
        if step is not None:
            pf.predict(step.delta if ok else np.zeros(3), step.cov if ok else None)
        prior = pf.estimate()
        post = pf.update(mask, warper.valid)
        log["t"].append(frame.t)
        log["delta"].append(step.delta if ok else np.zeros(3))
        log["odo_cov"].append(step.cov if ok else None)
        log["prior"].append((prior.pose, prior.cov))
        log["post"].append((post.pose, post.cov, post.multimodal))
        log["use"].append(post.updated)
    gt = associate(Trajectory(np.array(log["t"]), np.zeros((len(log["t"]), 3))), rec.groundtruth)
    return log, gt.gt, gt.index


def replay(backend, log: dict, decorrelate: bool, measurements: bool = True) -> np.ndarray:
    """Feed a logged front-end run into a back end; per-frame estimates (N, 3)."""
    pose0, sigma0 = log["start"]
    est = np.zeros((len(log["t"]), 3))
    for i, t in enumerate(log["t"]):
        if i == 0:
            backend.add_prior(t, pose0, np.diag(sigma0 ** 2))
        else:
            backend.add_odometry(t, log["delta"][i], log["odo_cov"][i])
        pose, cov, multimodal = log["post"][i]
        if measurements and log["use"][i] and not multimodal:
            backend.add_measurement(t, pose, cov, **({"prior": log["prior"][i]} if decorrelate else {}))
        est[i] = backend.estimate()[0]
    return est


def sim_table(n: int, frames: int | None) -> Table:
    """Back ends on the real front end's output over ``n`` simulated recordings of the shipped map."""
    from fgloc.backend.kalman import KalmanBackend
    from fgloc.sim import simulate

    cfg = PipelineConfig()
    scales = (1.0, 2.0, 10.0)
    names = ["odometry only", "particle filter alone", "kalman", "isam2 (posterior)", "isam2 (decorrelated)",
             "isam2 (posterior, no gate)", *(f"isam2 (posterior x{k:g})" for k in scales),
             "isam2 (nonholonomic 0.01)", "isam2 (nonholonomic 0.05)", "batch (posterior)", "batch (decorrelated)"]
    res: dict[str, list[dict]] = {name: [] for name in names}
    lat: list[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(n):
            route = ("lap-left", "lap-right")[seed % 2]
            rec_dir = simulate(REPO / "maps/rdw-practice/map.yaml", Path(tmp) / f"sim{seed}", route=route, seed=seed,
                               max_frames=frames, progress=True)
            log, gt, idx = front_end_log(rec_dir, cfg)
            runs = {"odometry only": replay(OdometryOnly(cfg.backend), log, False, measurements=False),
                    "particle filter alone": np.array([p for p, _, _ in log["post"]]),
                    "kalman": replay(KalmanBackend(cfg.kalman), log, False)}
            for mode, decorrelate in (("posterior", False), ("decorrelated", True)):
                online = OnlineGraph(cfg.backend)
                runs[f"isam2 ({mode})"] = replay(online, log, decorrelate)
                lat.append(online.latency_stats())
                batch = BatchGraph(cfg.backend)
                replay(batch, log, decorrelate)
                runs[f"batch ({mode})"] = batch.smooth().poses
            ungated = cfg.backend.model_copy(update={"gate_chi2": None})
            runs["isam2 (posterior, no gate)"] = replay(OnlineGraph(ungated), log, False)
            for k in (0.01, 0.05):
                nh = cfg.backend.model_copy(update={"nonholonomic_sigma": k})
                runs[f"isam2 (nonholonomic {k:g})"] = replay(OnlineGraph(nh), log, False)
            for k in scales:
                scaled = cfg.backend.model_copy(update={"measurement_cov_scale": k})
                runs[f"isam2 (posterior x{k:g})"] = replay(OnlineGraph(scaled), log, False)
            for name, est in runs.items():
                res[name].append(errors(est[idx], gt))
    table = Table(title=f"back ends on the real front end, {n} simulated recordings of rdw-practice "
                        f"(posterior x{cfg.backend.measurement_cov_scale:g} unless named)"
                        f"{'' if frames is None else f', {frames} frames each'} (mean over recordings); iSAM2 update "
                        f"cpu mean {np.mean([x['cpu_mean_ms'] for x in lat]):.2f} ms, "
                        f"worst {np.max([x['cpu_max_ms'] for x in lat]):.2f} ms")
    return error_rows(table, res, "back end", "worst lat MAE cm")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--laps", type=float, default=2.0)
    ap.add_argument("--seed", type=int, default=0, help="stream seed of the latency table")
    ap.add_argument("--repeats", type=int, default=3, help="interleaved runs per latency variant (median)")
    ap.add_argument("--seeds", type=int, default=5, help="streams for the accuracy table (0 = skip it)")
    ap.add_argument("--sim", type=int, default=0, help="instead: replay the real front end on N simulated recordings")
    ap.add_argument("--frames", type=int, default=None, help="--sim: frames per recording (default: a whole lap)")
    args = ap.parse_args()
    if args.sim:
        Console(width=200).print(sim_table(args.sim, args.frames))
        return
    gt = stadium(args.laps)
    console = Console(width=200)
    console.print(latency_table(gt, stream(gt, args.seed), args.repeats))
    if args.seeds:
        console.print(accuracy_table(args.laps, list(range(args.seeds))))


if __name__ == "__main__":
    main()
