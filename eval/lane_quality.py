"""Lane-mask quality on a simulated recording: precision and recall of the mask against the TRUE map's
paint seen from the ground-truth pose (within 2 px), over every frame, for mask variants side by side.

    OMP_NUM_THREADS=1 python eval/lane_quality.py REC [--every 5] [--variant "" --variant "lanes.shading_window_px=60"]

REC is a simulated recording (its ground truth is exact; the true map is maps/rdw-practice unless --map).
Prints per variant: mean precision, mean recall, the 5th-percentile recall (the frames where paint goes
missing, e.g. in shadows) and the share of frames with recall < 0.8.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from fgloc.bev import BevGrid, BevWarper
from fgloc.config import load_config
from fgloc.formats.maps import read_map
from fgloc.formats.recording import read_recording
from fgloc.geometry import transform_points
from fgloc.lanes import LaneDetector

REPO = Path(__file__).resolve().parents[1]


def truth_mask(lane_map, grid: BevGrid, pose: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """The map's paint at the BEV pixels seen from ``pose``."""
    return (lane_map.sample(transform_points(pose, grid.vehicle_points())) > 127) & valid


def precision_recall(mask: np.ndarray, truth: np.ndarray, tol_px: int = 2) -> tuple[float, float]:
    k = np.ones((2 * tol_px + 1, 2 * tol_px + 1), np.uint8)
    p = (mask & cv2.dilate(truth.astype(np.uint8), k).astype(bool)).sum() / max(mask.sum(), 1)
    r = (truth & cv2.dilate(mask.astype(np.uint8), k).astype(bool)).sum() / max(truth.sum(), 1)
    return float(p), float(r)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("recording", type=Path)
    ap.add_argument("--map", type=Path, default=REPO / "maps" / "rdw-practice", help="the true map")
    ap.add_argument("--every", type=int, default=5, help="score every n-th frame")
    ap.add_argument("--variant", action="append", default=None,
                    help="comma-separated section.key=value overrides ('' = defaults); repeatable")
    a = ap.parse_args()
    rec, lane_map = read_recording(a.recording), read_map(a.map)
    variants = a.variant if a.variant is not None else ["lanes.shading_window_px=60", ""]
    cfgs = {v: load_config(None, [s for s in v.split(",") if s]) for v in variants}
    grid = BevGrid.from_config(next(iter(cfgs.values())).bev)
    warper = BevWarper(rec.camera, grid)
    dets = {v: LaneDetector(c.lanes) for v, c in cfgs.items()}
    scores = {v: [] for v in variants}
    gt = rec.groundtruth
    for frame in rec.frames():
        if frame.index % a.every:
            continue
        pose = gt.poses[np.argmin(np.abs(gt.t - frame.t))]
        truth = truth_mask(lane_map, grid, pose, warper.valid)
        if truth.sum() < 200:
            continue
        bev = warper.warp(frame.image)
        for v, det in dets.items():
            scores[v].append(precision_recall(det.mask(bev, warper.valid) > 0, truth))
    print(f"{rec.name}: {len(next(iter(scores.values())))} frames scored (every {a.every})")
    print("| variant | precision | recall | recall p5 | frames recall < 0.8 |")
    print("|---|---|---|---|---|")
    for v, s in scores.items():
        s = np.array(s)
        print(f"| {v or 'defaults'} | {s[:, 0].mean():.3f} | {s[:, 1].mean():.3f} | "
              f"{np.percentile(s[:, 1], 5):.3f} | {np.mean(s[:, 1] < 0.8):.3f} |")


if __name__ == "__main__":
    main()
