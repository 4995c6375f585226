"""Speed of BEV warp + lane mask, ms/frame, one thread: 640x480 input, default grid (300x300 px).

    OMP_NUM_THREADS=1 python eval/bench_bev_lanes.py [--frames 300]

Input: the simulated kart camera (configs/cameras/kart-sim.yaml when present, else the same numbers
inline) over a synthetic road frame; also the RDW three-camera stitch (1920x1080 frames) when the
shared data is there.
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import cv2
import numpy as np

from fgloc.bev import BevGrid, BevWarper
from fgloc.config import BevConfig, LaneConfig
from fgloc.formats.camera import CameraModel, Extrinsics, read_camera
from fgloc.lanes import LaneDetector

REPO = Path(__file__).resolve().parents[1]


def kart_camera() -> CameraModel:
    p = REPO / "configs" / "cameras" / "kart-sim.yaml"
    if p.is_file():
        return read_camera(p)
    K = np.array([[350.0, 0, 320], [0, 350.0, 240], [0, 0, 1]])
    return CameraModel(640, 480, K, np.array([-0.05, 0.01, 0, 0, 0]), Extrinsics(0.5, 0, 1.2, 0, 0.40, 0))


def timed(fn, n: int, repeats: int = 5) -> float:
    """CPU ms per call (one thread, so CPU time = compute time, without the waits of a shared machine):
    the best of ``repeats`` batches of n / repeats calls, as ``timeit`` does."""
    fn()
    per = max(n // repeats, 1)
    best = np.inf
    for _ in range(repeats):
        t0 = time.process_time()
        for _ in range(per):
            fn()
        best = min(best, (time.process_time() - t0) / per)
    return best * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    n = ap.parse_args().frames
    cv2.setNumThreads(1)
    cam = kart_camera()
    grid = BevGrid.from_config(BevConfig())
    warper = BevWarper(cam, grid)
    rng = np.random.default_rng(0)
    frame = np.clip(rng.normal(100, 15, (480, 640, 3)), 0, 255).astype(np.uint8)
    cv2.line(frame, (200, 479), (300, 250), (240, 240, 240), 8)
    cv2.line(frame, (440, 479), (340, 250), (240, 240, 240), 8)
    det = LaneDetector(LaneConfig())
    bev = warper.warp(frame)
    t_warp = timed(lambda: warper.warp(frame), n)
    t_mask = timed(lambda: det.mask(bev, warper.valid), n)
    t_both = timed(lambda: det.mask(warper.warp(frame), warper.valid), n)
    print(f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}, cv2 threads {cv2.getNumThreads()}, "
          f"{n} frames (CPU time, best of 5 batches), grid {grid.width}x{grid.height} px")
    print(f"BEV warp (640x480 -> BEV)      {t_warp:6.3f} ms/frame")
    det_shade = LaneDetector(LaneConfig(shading_window_px=60))  # as configs/sim-kart.yaml
    t_shade = timed(lambda: det_shade.mask(bev, warper.valid), n)
    print(f"lane mask (white, adaptive)    {t_mask:6.3f} ms/frame")
    print(f"  with shading removal (60 px) {t_shade:6.3f} ms/frame  (ratio {t_shade / t_mask:.2f})")
    print(f"BEV warp + lane mask           {t_both:6.3f} ms/frame  (target < 2 ms)")
    gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    det_g = LaneDetector(LaneConfig(preset="gray"))
    t_gray = timed(lambda: det_g.mask(warper.warp(gray), warper.valid), n)
    print(f"BEV warp + mask, grayscale     {t_gray:6.3f} ms/frame")
    data = Path(os.environ.get("FGLOC_DATA", REPO.parent / "shared" / "data")) / "rdw-sdc2024-kart"
    if data.is_dir():
        from fgloc.bev import rdw_stitcher, read_rdw_calibration

        calib = read_rdw_calibration(data / "calibration" / "latest.npz")
        st = rdw_stitcher(calib, calib.default_grid(resolution=0.02), image_size=(1920, 1080))
        scene = data / "images" / "unstitched" / "straight"
        ims = [cv2.imread(str(scene / f"{c}.jpg")) for c in ("left", "center", "right")]
        t = timed(lambda: det.mask(st.warp(ims), st.valid, regions=st.owner), max(n // 10, 5))
        print(f"RDW 3x1920x1080 -> 600x600 stitch + mask {t:6.3f} ms/frame")


if __name__ == "__main__":
    main()
