"""RDW SDC 2024 kart stills -> metric stitched BEVs and lane masks (fixtures and figures).

    python tools/convert_rdw.py ../shared/data/rdw-sdc2024-kart --out /tmp/rdw [--figures docs/figures]

For each scene of ``images/unstitched/`` (left, center, right frames; resized to 1920x1080 where they
differ) the team's ``calibration/latest.npz`` chain is folded into one remap per camera onto a metric
BEV (x 0-12 m ahead of the centre camera's nearest ground point, y +-6 m, 0.02 m/px): writes
``<scene>_bev.png``, ``<scene>_mask.png`` (white preset), ``<scene>_valid.png`` and ``bev_grid.yaml``
(the BEV geometry) into ``--out`` (outside the repository). With ``--figures`` it also writes
``rdw_bev_masks.png`` there (BEV above, mask below, one column per scene, half size).

``--level-horizon SCENE``: the team's calibration does not fit every still (on ``straight`` the lane
lines converge by 10.5 deg); fit the two lane lines the centre camera sees in SCENE (a straight road)
and apply :func:`fgloc.bev.horizon_correction` to every scene, so that they come out parallel.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from fgloc.bev import RDW_CAMERAS, horizon_correction, lines_intersection, rdw_stitcher, read_rdw_calibration  # noqa: E402,E501
from fgloc.lanes import LaneDetector, fit_line  # noqa: E402

RAW = (1920, 1080)


def read_scene(src: Path, scene: str) -> list[np.ndarray]:
    """The (left, center, right) frames of a scene at 1920x1080."""
    ims = []
    for cam in RDW_CAMERAS:
        path = src / "images" / "unstitched" / scene / f"{cam}.jpg"
        img = cv2.imread(str(path))
        if img is None:
            raise FileNotFoundError(f"{path}: cannot be read")
        ims.append(img if img.shape[1::-1] == RAW else cv2.resize(img, RAW, interpolation=cv2.INTER_AREA))
    return ims


def level_horizon(src: Path, calib, grid, scene: str) -> np.ndarray:
    """Horizon correction (3x3, BEV px -> corrected BEV px) from the lane lines of a straight scene."""
    st = rdw_stitcher(calib, grid, image_size=RAW)
    mask = LaneDetector().mask(st.warp(read_scene(src, scene)), st.valid, regions=st.owner)
    w = grid.width
    centre = st.owner == calib.ref_idx
    left, right = (fit_line(mask, cols, centre)[:2] for cols in [(w // 4, w // 2), (w // 2, 3 * w // 4)])
    return horizon_correction(lines_intersection(left, right), grid.vehicle_to_pixel(np.zeros(2)))


def convert(src: Path, out: Path, figures: Path | None = None, resolution: float = 0.02,
            level_scene: str | None = None) -> list[str]:
    src, out = Path(src), Path(out)
    calib = read_rdw_calibration(src / "calibration" / "latest.npz")
    grid = calib.default_grid(resolution=resolution)
    fix = level_horizon(src, calib, grid, level_scene) if level_scene else None
    st = rdw_stitcher(calib, grid, image_size=RAW, correction=fix)
    det = LaneDetector()
    out.mkdir(parents=True, exist_ok=True)
    scenes = sorted(p.name for p in (src / "images" / "unstitched").iterdir() if p.is_dir())
    tiles = []
    for scene in scenes:
        bev = st.warp(read_scene(src, scene))
        mask = det.mask(bev, st.valid, regions=st.owner)  # each camera adapts to its own exposure
        cv2.imwrite(str(out / f"{scene}_bev.png"), bev)
        cv2.imwrite(str(out / f"{scene}_mask.png"), mask)
        cv2.imwrite(str(out / f"{scene}_valid.png"), st.valid.astype(np.uint8) * 255)
        tiles.append(np.vstack([bev, cv2.cvtColor(mask, cv2.COLOR_GRAY2BGR)]))
    geometry = {"x_min": float(grid.x_min), "x_max": float(grid.x_max), "y_max": float(grid.y_max),
                "resolution": float(grid.resolution),
                "note": "vehicle origin = ground point at the bottom centre of the centre camera's frame; "
                        "row 0 = x_max, col 0 = +y_max (fgloc.bev.BevGrid)",
                "horizon_correction": None if fix is None else [float(v) for v in fix.ravel()],
                "horizon_levelled_on": level_scene}
    (out / "bev_grid.yaml").write_text(yaml.safe_dump(geometry, sort_keys=False), encoding="utf-8")
    if figures is not None:
        figures.mkdir(parents=True, exist_ok=True)
        fig = cv2.resize(np.hstack(tiles), None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
        for i, scene in enumerate(scenes):
            cv2.putText(fig, scene, (10 + i * grid.width // 2, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 255, 255), 2)
        cv2.imwrite(str(figures / "rdw_bev_masks.png"), fig)
    return scenes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src", type=Path, help="rdw-sdc2024-kart folder")
    ap.add_argument("--out", type=Path, required=True, help="folder for BEVs and masks (outside the repo)")
    ap.add_argument("--figures", type=Path, default=None, help="also write the overview figure here")
    ap.add_argument("--resolution", type=float, default=0.02, help="BEV metres per pixel")
    ap.add_argument("--level-horizon", metavar="SCENE", default=None,
                    help="make the lane lines of this straight scene parallel (e.g. straight)")
    args = ap.parse_args()
    scenes = convert(args.src, args.out, args.figures, args.resolution, args.level_horizon)
    print(f"wrote {len(scenes)} scenes ({', '.join(scenes)}) to {args.out}")


if __name__ == "__main__":
    main()
