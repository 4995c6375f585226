#!/usr/bin/env python3
"""README figures of the simulator, written to docs/figures/:

- ``sim_frame_realistic.jpg``, ``sim_frame_hard.jpg``: one simulated camera frame each (the
  ``realistic`` preset on a straight towards a zebra crossing, ``hard`` in a curve);
- ``sim_route.png``: the simulated drive of a lap over the map, coloured by speed, with the places the
  two frames were taken.

    python tools/make_sim_figures.py [--map maps/rdw-practice] [--route lap-left] [--out docs/figures]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from fgloc.formats.maps import read_map
from fgloc.formats.recording import read_recording
from fgloc.sim import simulate
from fgloc.sim.motion import RoutePath, drive


def frame_at(map_path: Path, route: str, s: float, conditions: str, tmp: Path) -> tuple[np.ndarray, np.ndarray]:
    """The 20th frame of a clip starting at arc length ``s`` (so blur and vibration are under way),
    and its ground-truth pose."""
    rec = read_recording(simulate(map_path, tmp / conditions, route=route, conditions=conditions,
                                  start_s=s, max_frames=20, seed=1, progress=False))
    return rec[19].image, rec.groundtruth.poses[19]


def paint_ahead(lane_map, xy, heading) -> float:
    """Paint (map raster sum) in the 4-12 m x 8 m box ahead of a pose: frames that show lane lines."""
    ahead = np.stack(np.meshgrid(np.linspace(4, 12, 17), np.linspace(-4, 4, 17)), -1).reshape(-1, 2)
    c, s = np.cos(heading), np.sin(heading)
    pts = xy + ahead @ np.array([[c, s], [-s, c]])
    cr = np.round(lane_map.world_to_pixel(pts)).astype(int)
    ok = (cr[:, 0] >= 0) & (cr[:, 0] < lane_map.width) & (cr[:, 1] >= 0) & (cr[:, 1] < lane_map.height)
    win = [lane_map.image[max(0, r - 5):r + 6, max(0, q - 5):q + 6].sum() for q, r in cr[ok]]
    return float(np.sum(win))


def pick_places(lane_map, path: RoutePath, crossings: list[float]) -> tuple[float, float]:
    """Start arc lengths of the two clips: 14 m before a crossing (or on the longest straight), and
    in the curve with the most paint in view."""
    curve = np.convolve(np.abs(path.curvature), np.ones(41) / 41, mode="same")
    s_straight = crossings[0] - 14.0 if crossings else float(path.s[np.argmin(curve)]) - 6.0
    cand = np.flatnonzero(curve > 0.6 * curve.max())[::10]
    xy, h, _ = path.at(path.s[cand] - 4.0)
    s_curve = float(path.s[cand[np.argmax([paint_ahead(lane_map, p, a) for p, a in zip(xy, h)])]]) - 6.0
    return s_straight % path.length, s_curve % path.length


def route_figure(lane_map, d, route_name: str, places, out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = 4  # downsample the map for the figure
    paint = cv2.resize(lane_map.image, None, fx=1 / f, fy=1 / f, interpolation=cv2.INTER_AREA) / 255.0
    road = (cv2.resize(lane_map.road, None, fx=1 / f, fy=1 / f, interpolation=cv2.INTER_AREA) / 255.0
            if lane_map.road is not None else np.ones_like(paint))
    grass, asphalt, white = np.array([0.33, 0.55, 0.25]), np.array([0.17, 0.17, 0.18]), np.ones(3)
    rgb = grass * (1 - road[..., None]) + asphalt * road[..., None]
    rgb = rgb * (1 - paint[..., None]) + white * paint[..., None]
    x0, x1, y0, y1 = lane_map.extent
    fig, ax = plt.subplots(figsize=(10, 10 * (y1 - y0) / (x1 - x0) + 0.6), dpi=130)
    ax.imshow(rgb, extent=(x0, x1, y0, y1), interpolation="bilinear")
    sc = ax.scatter(d.poses[:, 0], d.poses[:, 1], c=d.v, s=2, cmap="plasma", vmin=0, vmax=6)
    for (x, y, yaw), label in places:
        ax.annotate(label, (x, y), xytext=(x + 6 * np.cos(yaw + 1.2), y + 6 * np.sin(yaw + 1.2)),
                    color="yellow", fontsize=9, arrowprops={"arrowstyle": "->", "color": "yellow"})
    ax.plot(*d.poses[0, :2], "o", color="cyan", ms=6, label="start")
    fig.colorbar(sc, ax=ax, fraction=0.025, pad=0.01, label="speed (m/s)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"simulated lap: route {route_name}, {len(d.t)} frames at 30 fps, "
                 f"{d.s[-1]:.0f} m in {d.t[-1]:.0f} s", fontsize=10)
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--map", type=Path, default=REPO / "maps" / "rdw-practice")
    ap.add_argument("--route", default="lap-left")
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "figures")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    lane_map = read_map(args.map)
    route = lane_map.routes[args.route]
    path = RoutePath(route)
    s_straight, s_curve = pick_places(lane_map, path, list(route.properties.get("crossings", [])))
    with tempfile.TemporaryDirectory() as tmp:
        img_r, pose_r = frame_at(args.map, args.route, s_straight, "realistic", Path(tmp))
        img_h, pose_h = frame_at(args.map, args.route, s_curve, "hard", Path(tmp))
    cv2.imwrite(str(args.out / "sim_frame_realistic.jpg"), img_r, [cv2.IMWRITE_JPEG_QUALITY, 90])
    cv2.imwrite(str(args.out / "sim_frame_hard.jpg"), img_h, [cv2.IMWRITE_JPEG_QUALITY, 90])
    d = drive(route, 30.0, 1.0, np.random.default_rng(np.random.SeedSequence(1).spawn(5)[0]))
    route_figure(lane_map, d, args.route, [(pose_r, "realistic frame"), (pose_h, "hard frame")], args.out / "sim_route.png")
    for name in ("sim_frame_realistic.jpg", "sim_frame_hard.jpg", "sim_route.png"):
        print(f"wrote {args.out / name}")


if __name__ == "__main__":
    main()
