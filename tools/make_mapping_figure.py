"""Figure of a built map beside the true map: true paint, built P(paint), and both overlaid with the
trajectories before (odometry) and after loop closure.

    python tools/make_mapping_figure.py BUILT_MAP_DIR TRUE_MAP_DIR [--out docs/figures/mapping_rdw.png]

BUILT_MAP_DIR is what ``fgloc build-map`` (or ``eval/bench_mapping.py --keep``) wrote: map.yaml,
probability.png and the odometry-*/optimised-* TUM files.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from fgloc.formats.maps import read_map
from fgloc.formats.trajectory import read_tum

REPO = Path(__file__).resolve().parents[1]


def resample(img: np.ndarray, src, extent, res: float) -> np.ndarray:
    """``img`` of map ``src`` on the raster covering ``extent`` (x0, x1, y0, y1) at ``res`` m/px."""
    x0, x1, y0, y1 = extent
    w, h = round((x1 - x0) / res), round((y1 - y0) / res)
    # output px (c, r) -> world -> src px
    M = src.world_to_pixel_matrix() @ np.array([[res, 0, x0 + 0.5 * res], [0, -res, y1 - 0.5 * res], [0, 0, 1]])
    return cv2.warpAffine(img, M[:2], (w, h), flags=cv2.INTER_AREA | cv2.WARP_INVERSE_MAP)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("built", type=Path)
    ap.add_argument("truth", type=Path)
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "figures" / "mapping_rdw.png")
    ap.add_argument("--res", type=float, default=None, help="figure raster m/px (default: 4x the built map's)")
    ap.add_argument("--title", default="fgloc build-map")
    args = ap.parse_args()

    built, truth = read_map(args.built), read_map(args.truth)
    prob = cv2.imread(str(args.built / "probability.png"), cv2.IMREAD_GRAYSCALE)
    extent = built.extent
    res = args.res or 4 * built.resolution
    t_img = resample(truth.image, truth, extent, res).astype(float) / 255
    b_img = resample(prob, built, extent, res).astype(float) / 255
    odo = [read_tum(p) for p in sorted(args.built.glob("odometry-*.tum"))]
    opt = [read_tum(p) for p in sorted(args.built.glob("optimised-*.tum"))]

    fig, axes = plt.subplots(1, 3, figsize=(18, 6.5), constrained_layout=True)
    ext = [extent[0], extent[1], extent[2], extent[3]]
    axes[0].imshow(t_img, cmap="gray_r", extent=ext, vmin=0, vmax=1)
    axes[0].set_title("true map (paint)")
    axes[1].imshow(b_img, cmap="gray_r", extent=ext, vmin=0, vmax=1)
    axes[1].set_title("built map: P(paint) after loop closure")
    rgb = np.ones(t_img.shape + (3,))
    rgb[..., 1] -= 0.8 * np.clip(t_img + b_img, 0, 1)
    rgb[..., 0] -= 0.8 * b_img   # built only: blue-ish, truth only: magenta-ish, both: dark
    rgb[..., 2] -= 0.8 * t_img
    axes[2].imshow(np.clip(rgb, 0, 1), extent=ext)
    for tr in odo:
        axes[2].plot(tr.xy[:, 0], tr.xy[:, 1], "-", color="orange", lw=0.8, label="odometry (before)")
    for tr in opt:
        axes[2].plot(tr.xy[:, 0], tr.xy[:, 1], "-", color="green", lw=0.8, label="after loop closure")
    axes[2].set_title("overlay: truth red, built blue, both black")
    handles, labels = axes[2].get_legend_handles_labels()
    uniq = dict(zip(labels, handles))
    axes[2].legend(uniq.values(), uniq.keys(), loc="lower right", fontsize=8)
    for ax in axes:
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    fig.suptitle(args.title)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
