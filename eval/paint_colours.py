"""Which colour box a real recording's paint lands in, by the map's paint class under it.

For every k-th frame the BEV pixels of saturated colour (S and V at least the lane preset's lowest
coloured box: no white, no floor) are labelled with the map's paint class (``labels.png``) seen from a
pose (the ground truth, or an estimate with ``--poses``), each class region eroded by ``--erode-px`` so that
a few centimetres of pose error do not mix the classes; class 0 is what lies ``--clear-px`` or more from any
paint (the floor, grass, houses, duckies): what a wider box would take besides paint. Printed per map class
and per band of BEV rows (far to near): the hue percentiles, the S and V medians and the share of its pixels
each colour box of the config takes,
for the config as is and for every ``--variant`` (a ``--set`` string). Duckietown's far red stop lines
came out at hue 5-20 (median 8), 15 % of them yellow with the duckietown preset's boxes (red 0-8, yellow 15-40).

    OMP_NUM_THREADS=1 python eval/paint_colours.py ../shared/data/duckietown-autobot04 \\
        --camera-file configs/cameras/duckietown-autobot04-rigid.yaml [--poses ESTIMATE.tum] [--variant "k=v;k=v"]
"""
from __future__ import annotations

import argparse

import cv2
import numpy as np

from fgloc.bev import BevGrid, BevWarper
from fgloc.config import load_config
from fgloc.formats.camera import read_camera
from fgloc.formats.recording import read_recording
from fgloc.formats.trajectory import read_tum
from fgloc.geometry import transform_points
from fgloc.lanes import LaneDetector

BANDS = 4  # bands of BEV rows, far to near


def labels_seen(lane_map, grid: BevGrid, pose: np.ndarray) -> np.ndarray:
    """(H, W) uint8 map paint class at every BEV pixel seen from ``pose`` (0: none or off the map)."""
    return lane_map.sample(transform_points(pose, grid.vehicle_points()), lane_map.labels)


def collect(rec, cfg, poses, every: int = 3, erode_px: int = 2, camera=None, clear_px: int = 8
            ) -> dict[int, np.ndarray]:
    """Per map class: (n, 4) int hue, saturation, value, BEV row of the saturated pixels it covers; class 0:
    those at least ``clear_px`` from any map paint (floor, grass, houses, duckies). ``camera``: default the
    recording's."""
    grid = BevGrid.from_config(cfg.bev)
    warper = BevWarper(camera or rec.camera, grid)
    det = LaneDetector(cfg.lanes)
    lane_map = rec.load_map()
    if lane_map.labels is None:
        raise SystemExit(f"{lane_map.path}: no paint classes (labels.png) to label the pixels with")
    coloured = [b for boxes in det.boxes.values() for b in boxes if b[2] > 0]  # boxes that ask for saturation
    s_min, v_min = min(b[2] for b in coloured), min(b[4] for b in coloured)
    roi = det._roi(grid.shape, warper.valid) > 0
    kernel = np.ones((2 * erode_px + 1,) * 2, np.uint8)
    clear = np.ones((2 * clear_px + 1,) * 2, np.uint8)
    out: dict[int, list[np.ndarray]] = {}
    for i in range(0, len(rec), every):
        f = rec[i]
        k = int(np.argmin(np.abs(poses.t - f.t)))
        if abs(poses.t[k] - f.t) > 0.05:
            continue
        lab = labels_seen(lane_map, grid, poses.poses[k])
        hsv = det._hsv(warper.warp(f.image)).astype(int)
        sat = (hsv[..., 1] >= s_min) & (hsv[..., 2] >= v_min) & roi
        regions = {0: cv2.dilate((lab > 0).astype(np.uint8), clear) == 0}  # clear of any paint
        regions.update({int(c): cv2.erode((lab == c).astype(np.uint8), kernel) > 0 for c in np.unique(lab[lab > 0])})
        for c, region in regions.items():
            m = region & sat
            out.setdefault(c, []).append(np.c_[hsv[m], np.nonzero(m)[0]])
    return {c: np.vstack(v) for c, v in out.items()}


def shares(det: LaneDetector, hsv_rows: np.ndarray) -> dict[str, float]:
    """Share of the pixels each colour's boxes take (hue and saturation only: value is adapted per frame)."""
    h, s = hsv_rows[:, 0], hsv_rows[:, 1]
    out = {}
    for name, boxes in det.boxes.items():
        hit = np.zeros(len(h), bool)
        for b in boxes:
            hit |= (h >= b[0]) & (h <= b[1]) & (s >= b[2]) & (s <= b[3])
        out[name] = float(hit.mean()) if len(h) else float("nan")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("recording")
    ap.add_argument("--config", default="configs/duckietown.yaml")
    ap.add_argument("--camera-file", help="camera.yaml to use instead of the recording's")
    ap.add_argument("--poses", help="TUM trajectory to label from (default: the recording's ground truth)")
    ap.add_argument("--every", type=int, default=3)
    ap.add_argument("--erode-px", type=int, default=2, help="erode each paint class's region by this, BEV px")
    ap.add_argument("--clear-px", type=int, default=8, help="class 0 (no paint): at least this far from paint, BEV px")
    ap.add_argument("--variant", action="append", default=[], help="'key=value[;key=value]' over the config")
    a = ap.parse_args()
    rec = read_recording(a.recording)
    cfg = load_config(a.config)
    poses = read_tum(a.poses) if a.poses else rec.groundtruth
    if poses is None:
        raise SystemExit(f"{a.recording}: no ground truth; give --poses")
    data = collect(rec, cfg, poses, a.every, a.erode_px, read_camera(a.camera_file) if a.camera_file else None,
                   a.clear_px)
    names = {0: "no paint", 1: "white", 2: "yellow", 3: "red"}
    detectors = [LaneDetector(c.lanes) for c in [cfg] + [load_config(a.config, v.split(";")) for v in a.variant]]
    for k, v in enumerate(["as configured"] + a.variant):
        print(f"v{k}: {v}")
    edges = np.linspace(0, BevGrid.from_config(cfg.bev).shape[0], BANDS + 1).astype(int)
    for c, d in sorted(data.items()):
        print(f"map class {c} ({names.get(c, '?')}): {len(d)} saturated pixels; share per colour box (v0 | v1 ...)")
        for r0, r1 in zip(edges[:-1], edges[1:]):
            sel = d[(d[:, 3] >= r0) & (d[:, 3] < r1)]
            hue = np.where(sel[:, 0] >= 150, sel[:, 0] - 180, sel[:, 0])  # red wraps: 175 -> -5
            pct = np.percentile(hue, [5, 25, 50, 75, 95]) if len(hue) else [np.nan] * 5
            sv = np.median(sel[:, 1:3], axis=0) if len(sel) else [np.nan] * 2
            parts = [" ".join(f"{k} {v:.2f}" for k, v in shares(det, sel).items()) for det in detectors]
            print(f"  BEV rows {r0:3d}-{r1:3d} n {len(sel):6d} hue p5/25/50/75/95 {' '.join(f'{p:3.0f}' for p in pct)} "
                  f"S, V median {sv[0]:3.0f} {sv[1]:3.0f} | " + " | ".join(parts))


if __name__ == "__main__":
    main()
