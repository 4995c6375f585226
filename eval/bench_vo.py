"""Visual-odometry benchmark: drift and speed of every front end, on one thread.

    python eval/bench_vo.py [--sim-laps 1] [--seed 0] [--conditions realistic] [--skip-sim] [--skip-real]
                            [--frontends orb,lk] [--set odometry.wheel_fusion=true]

Datasets: simulated laps of the shipped map (``realistic`` preset by default, via
``fgloc.sim.simulate``, cached under ``$TMPDIR/fgloc-bench-vo``), the KITTI odometry 01 clip (read directly: 51 frames, camera 1.65 m
above the road) and the Duckietown autobot04 run (GT y < 0 excluded, see data/README.md). Per front end
it prints translation drift (% of distance, KITTI-style RPE pooled over all segments of the listed
lengths), heading drift (deg/100 m), failed steps and VO ms/frame (``VisualOdometry.step`` only, blur
included, BEV warp excluded).
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from fgloc.config import PipelineConfig
from fgloc.formats.camera import CameraModel, Extrinsics, read_camera
from fgloc.formats.recording import ImageFolder, Recording, read_recording
from fgloc.formats.trajectory import Trajectory
from fgloc.odometry import dead_reckon, drift

DATA = Path(os.environ.get("FGLOC_DATA", REPO.parent / "shared" / "data"))
FRONTENDS = ("orb", "gftt", "fast", "lk")
# KITTI cam0 pitch that makes the LK step lengths match GT on this clip (median ratio 1.00; scanned
# -0.03..0.05 rad): a scale calibration fitted on the GT, reported beside the level-camera figure.
KITTI_PITCH = 0.019
DUCK_CAMERA = REPO / "configs" / "cameras" / "duckietown-autobot04.yaml"
# watchtower GT jitter (~3 deg, ~0.7 cm per pose) swamps shorter segments: 3 deg over 1 m is 300 deg/100 m
DUCK_LENGTHS = (5.0,)
SIM_LENGTHS = (10.0, 20.0, 50.0, 100.0)  # m: KITTI uses 100..800 m; a shipped-map lap is ~270 m


def kitti_recording(root: Path, pitch: float = 0.0) -> Recording:
    """The KITTI clip as an in-memory Recording: K from P0, camera 1.65 m up, pitched down by ``pitch``
    rad, reference point on the ground under the camera; GT camera poses (x right, y down, z forward)
    -> planar (z, -x)."""
    first = (root / "calib.txt").read_text().splitlines()[0].replace("P0:", " ").split()
    P0 = np.array([float(v) for v in first[-12:]]).reshape(3, 4)
    cam = CameraModel(1241, 376, P0[:, :3].copy(), extrinsics=Extrinsics(x=0.0, y=0.0, z=1.65, pitch=pitch))
    T = np.loadtxt(root / "poses.txt").reshape(-1, 3, 4)
    poses = np.column_stack([T[:, 2, 3], -T[:, 0, 3], np.arctan2(-T[:, 0, 2], T[:, 2, 2])])
    t = 0.1 * np.arange(len(T))
    return Recording(root, "kitti-01-clip", cam, ImageFolder(root / "image_l"), t, Trajectory(t, poses),
                     start_pose=poses[0], start_sigma=np.array([0.01, 0.01, 0.001]))


def sim_recording(laps: float, seed: int, conditions: str = "realistic") -> Recording | None:
    try:
        from fgloc.sim import simulate
    except ImportError as e:
        print(f"simulator not available ({e}); skipping the simulated laps")
        return None
    map_path = REPO / "maps" / "rdw-practice"
    if not (map_path / "map.yaml").is_file():
        print(f"{map_path} not there; skipping the simulated laps")
        return None
    out = Path(tempfile.gettempdir()) / "fgloc-bench-vo" / f"rdw-practice-{conditions}-{laps:g}laps-seed{seed}"
    if not (out / "recording.yaml").is_file():
        simulate(map_path, out, laps=laps, conditions=conditions, seed=seed, overwrite=True)
    return read_recording(out)


def run(name: str, rec: Recording, cfg: PipelineConfig, frontends, lengths, keep_fn=None) -> list[dict]:
    rows = []
    for fe in frontends:
        c = cfg.model_copy(deep=True)
        c.odometry.frontend = fe
        traj, summ = dead_reckon(rec, c, progress=False)
        d = drift(traj, rec.groundtruth, lengths, keep_fn)
        rows.append({"data": name, "frontend": fe, **d, "failed": summ["failed_steps"], "frames": summ["frames"],
                     "ms": summ["vo_ms_per_frame"], "cpu_ms": summ["vo_cpu_ms_per_frame"],
                     "inliers": summ["mean_inliers"]})
        r = rows[-1]
        print(f"{name:<22} {fe:<5} {r['translation_pct']:8.2f} % {r['heading_deg_per_100m']:9.2f} deg/100m "
              f"{r['failed']:4d}/{r['frames']:<5d} failed {r['ms']:6.2f} ms/frame ({r['cpu_ms']:.2f} CPU) "
              f"{r['inliers']:4.0f} inliers  "
              f"end {r['end_error_m']:.2f} m / {r['gt_path_m']:.0f} m", flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sim-laps", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--conditions", default="realistic", help="simulator preset: ideal, realistic, hard")
    ap.add_argument("--skip-sim", action="store_true")
    ap.add_argument("--skip-real", action="store_true")
    ap.add_argument("--frontends", default=",".join(FRONTENDS))
    ap.add_argument("--set", action="append", default=[], help="config override section.key=value")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    from fgloc.config import load_config
    frontends = args.frontends.split(",")
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (ms/frame is wall time of one thread; "
          "CPU = process time)")
    print(f"{'data':<22} {'fe':<5} {'transl.':>10} {'heading':>18}")
    if not args.skip_sim:
        rec = sim_recording(args.sim_laps, args.seed, args.conditions)
        if rec is not None:
            run(f"sim {args.conditions} {args.sim_laps:g} lap", rec, load_config(None, args.set), frontends, SIM_LENGTHS)
    if args.skip_real:
        return
    kitti = DATA / "kitti-odometry-01-clip"
    if kitti.is_dir():
        cfg = load_config(None, ["bev.x_min=7.0", "bev.x_max=20.0", "bev.y_max=8.0", "bev.resolution=0.05",
                                 "odometry.max_translation=3.0", "odometry.ransac_threshold_px=2.0", *args.set])
        for pitch, label in [(0.0, "level"), (KITTI_PITCH, "pitch fit")]:
            run(f"kitti 01 clip {label}", kitti_recording(kitti, pitch), cfg, frontends, (10.0, 20.0, 40.0))
    duck = DATA / "duckietown-autobot04"
    if duck.is_dir():
        cfg = load_config(None, ["bev.x_min=0.1", "bev.x_max=0.6", "bev.y_max=0.25", "bev.resolution=0.002",
                                 "odometry.max_translation=0.15", "odometry.keyframe_distance=0.1", *args.set])
        rec = read_recording(duck)
        cams = [("fleet cam", rec.camera)]
        if DUCK_CAMERA.is_file():  # pitch and yaw recalibrated from motion (fgloc calibrate bev)
            cams.append(("calib cam", read_camera(DUCK_CAMERA)))
        for label, cam in cams:
            run(f"duckietown {label}", dataclasses.replace(rec, camera=cam), cfg, frontends, DUCK_LENGTHS,
                keep_fn=lambda gt: gt[:, 1] >= 0)


if __name__ == "__main__":
    main()
