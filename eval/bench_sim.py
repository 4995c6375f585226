#!/usr/bin/env python3
"""Simulator speed on one core: a lap of the shipped map, split into stages, in frames/s and ms/frame.

    python eval/bench_sim.py [--map maps/rdw-practice] [--route lap-left] [--conditions realistic]
                             [--frames N]

Times are CPU time of this (single-threaded) process. Prints the one-off set-up (drive, world texture, renderer) and the per-frame stages (render, photometric
degradation, encode + write), then the whole run as frames/s including set-up, the way ``simulate``
spends it. Also prints the cost of the anti-aliasing as a ratio to single-sample rendering.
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
from fgloc.formats.maps import read_map
from fgloc.formats.recording import RecordingWriter
from fgloc.sim.conditions import FrameDegrader, body_vibration, get_conditions
from fgloc.sim.motion import drive
from fgloc.sim.render import Renderer
from fgloc.sim.simulate import load_camera, pick_route
from fgloc.sim.world import build_world


def clock() -> float:
    """CPU seconds of this process: on a shared machine, wall time measures the neighbours."""
    return time.process_time()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--map", default=str(REPO / "maps" / "rdw-practice"))
    ap.add_argument("--route", default=None)
    ap.add_argument("--conditions", default="realistic")
    ap.add_argument("--frames", type=int, default=None, help="at most this many frames (default: the lap)")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    cond = get_conditions(args.conditions)
    cam = load_camera(None)
    rng = [np.random.default_rng(s) for s in np.random.SeedSequence(0).spawn(4)]

    t0 = clock()
    lane_map = read_map(args.map)
    route = pick_route(lane_map, args.route)
    t1 = clock()
    d = drive(route, 30.0, 1.0, rng[0], max_frames=args.frames)
    t2 = clock()
    world = build_world(lane_map, cond, rng[1], route_length_m=float(d.s[-1]))
    t3 = clock()
    vib = body_vibration(d.t, d.v, cond, rng[2])
    renderer = Renderer(cam, world, max_tilt=float(np.abs(vib[:, :2]).max(0).sum()) + np.deg2rad(0.5))
    degrade = FrameDegrader(cond, (cam.height, cam.width), renderer.blur_px_per_m, d.t, rng[3])
    t4 = clock()
    n = len(d.t)
    stage = {"render": 0.0, "degrade": 0.0, "encode+write": 0.0}
    with tempfile.TemporaryDirectory() as tmp:
        writer = RecordingWriter(tmp, cam, image_format="png" if cond.jpeg_quality is None else "jpg",
                                 jpeg_quality=cond.jpeg_quality or 95)
        for k in range(n):
            a = clock()
            img = renderer.render(d.poses[k], *vib[k])
            b = clock()
            img = degrade(img, k, float(d.v[k]))
            c = clock()
            writer.add(img, float(d.t[k]))
            stage["render"] += b - a
            stage["degrade"] += c - b
            stage["encode+write"] += clock() - c
    t5 = clock()
    plain = Renderer(cam, world, antialias=False)
    idx = np.linspace(0, n - 1, min(n, 100)).astype(int)
    a = clock()
    for k in idx:
        plain.render(d.poses[k])
    t_plain = (clock() - a) / len(idx)
    a = clock()
    for k in idx:
        renderer.render(d.poses[k])
    t_aa = (clock() - a) / len(idx)

    print(f"map {args.map} route {route.name}, conditions {cond.name}: {n} frames ({d.s[-1]:.0f} m), "
          f"world {world.shape[1]}x{world.shape[0]} texels at {world.resolution} m")
    print(f"set-up: read map {t1 - t0:.2f} s, drive {t2 - t1:.2f} s, world texture {t3 - t2:.2f} s, "
          f"renderer {t4 - t3:.2f} s")
    for name, s in stage.items():
        print(f"  {name:13s} {1e3 * s / n:6.1f} ms/frame")
    per_frame = sum(stage.values()) / n
    print(f"frames only: {1 / per_frame:.1f} frames/s; whole run incl. set-up: {n / (t5 - t0):.1f} frames/s")
    print(f"anti-aliased render / single-sample render: {t_aa / t_plain:.2f} "
          f"({1e3 * t_aa:.1f} vs {1e3 * t_plain:.1f} ms/frame)")


if __name__ == "__main__":
    main()
