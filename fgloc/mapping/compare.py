"""Built map against a reference map: chamfer distance between their paint pixels, both directions."""
from __future__ import annotations

import cv2
import numpy as np

from ..formats.maps import LaneMap


def _distance_to_paint(m: LaneMap, threshold: int) -> np.ndarray:
    """(H, W) float32 distance of every pixel centre of ``m`` to its nearest paint pixel, m."""
    not_paint = np.where(m.image >= threshold, 0, 255).astype(np.uint8)
    return cv2.distanceTransform(not_paint, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * m.resolution


def _sample(m: LaneMap, field: np.ndarray, xy: np.ndarray, outside: float) -> np.ndarray:
    cr = np.rint(m.world_to_pixel(xy)).astype(int)
    inside = (cr[:, 0] >= 0) & (cr[:, 0] < m.width) & (cr[:, 1] >= 0) & (cr[:, 1] < m.height)
    out = np.full(len(xy), outside, np.float32)
    out[inside] = field[cr[inside, 1], cr[inside, 0]]
    return out


def paint_distances(built: LaneMap, truth: LaneMap, observed: np.ndarray | None = None,
                    threshold: int = 128) -> dict[str, np.ndarray]:
    """Chamfer distances (m) between paint pixels (>= ``threshold``) of two maps in one frame, any grids:
    ``built_to_truth`` for every built paint pixel, ``truth_to_built`` for every true paint pixel inside the
    built map's ``observed`` region ((H, W) bool on the built grid; default: the built map's extent)."""
    rows, cols = np.nonzero(built.image >= threshold)
    b_xy = built.pixel_to_world(np.stack([cols, rows], -1).astype(float))
    rows, cols = np.nonzero(truth.image >= threshold)
    t_xy = truth.pixel_to_world(np.stack([cols, rows], -1).astype(float))
    seen = np.ones(built.image.shape, np.float32) if observed is None else observed.astype(np.float32)
    t_xy = t_xy[_sample(built, seen, t_xy, 0.0) > 0]
    return {"built_to_truth": _sample(truth, _distance_to_paint(truth, threshold), b_xy, np.inf),
            "truth_to_built": _sample(built, _distance_to_paint(built, threshold), t_xy, np.inf)}


def chamfer_summary(d: dict[str, np.ndarray]) -> dict[str, float]:
    """Median and p95 (m) of each direction and of both pooled."""
    both = np.concatenate([d["built_to_truth"], d["truth_to_built"]])
    out = {}
    for k, v in (("built_to_truth", d["built_to_truth"]), ("truth_to_built", d["truth_to_built"]), ("both", both)):
        out[f"{k}_median_m"] = float(np.median(v)) if len(v) else float("nan")
        out[f"{k}_p95_m"] = float(np.percentile(v, 95)) if len(v) else float("nan")
        out[f"{k}_n"] = len(v)
    return out
