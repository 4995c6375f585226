"""Built map against a reference map: chamfer distance between their paint pixels, both directions; and
how the odometry's relative-pose error grows with the distance between graph nodes (to set the pose
graph's odometry noise from a run with ground truth)."""
from __future__ import annotations

import cv2
import numpy as np

from ..formats.maps import LaneMap
from ..geometry import between


def _distance_to_paint(m: LaneMap, threshold: int) -> np.ndarray:
    """(H, W) float32 distance of every pixel centre of ``m`` to its nearest paint pixel, m."""
    not_paint = np.where(m.image >= threshold, 0, 255).astype(np.uint8)
    return cv2.distanceTransform(not_paint, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * m.resolution


def paint_distances(built: LaneMap, truth: LaneMap, observed: np.ndarray | None = None,
                    threshold: int = 128) -> dict[str, np.ndarray]:
    """Chamfer distances (m) between paint pixels (>= ``threshold``) of two maps in one frame, any grids:
    ``built_to_truth`` for every built paint pixel, ``truth_to_built`` for every true paint pixel inside the
    built map's ``observed`` region ((H, W) bool on the built grid; default: the built map's extent)."""
    rows, cols = np.nonzero(built.image >= threshold)
    b_xy = built.pixel_to_world(np.stack([cols, rows], -1).astype(float))
    rows, cols = np.nonzero(truth.image >= threshold)
    t_xy = truth.pixel_to_world(np.stack([cols, rows], -1).astype(float))
    seen = np.ones(built.image.shape, bool) if observed is None else np.asarray(observed, bool)
    t_xy = t_xy[built.sample(t_xy, seen, False)]  # inside the built map's seen region
    return {"built_to_truth": truth.sample(b_xy, _distance_to_paint(truth, threshold), np.inf),
            "truth_to_built": built.sample(t_xy, _distance_to_paint(built, threshold), np.inf)}


def chamfer_summary(d: dict[str, np.ndarray]) -> dict[str, float]:
    """Median and p95 (m) of each direction and of both pooled."""
    both = np.concatenate([d["built_to_truth"], d["truth_to_built"]])
    out = {}
    for k, v in (("built_to_truth", d["built_to_truth"]), ("truth_to_built", d["truth_to_built"]), ("both", both)):
        out[f"{k}_median_m"] = float(np.median(v)) if len(v) else float("nan")
        out[f"{k}_p95_m"] = float(np.percentile(v, 95)) if len(v) else float("nan")
        out[f"{k}_n"] = len(v)
    return out


def odometry_error_growth(odometry: np.ndarray, truth: np.ndarray, steps=(1, 4, 16, 64, 256)) -> list[dict]:
    """Per node gap k in ``steps``: the error of the odometry's relative pose from node i to node i + k
    against the truth's, over every i (both (N, 3), same nodes). Rows: k, mean path between (m), std of
    the longitudinal / lateral error (m, in node i + k's frame) and of the heading error (rad). A random
    walk grows as sqrt(k); a keyframe VO's heading error hardly grows at all (its per-frame jitter does
    not add up), which is what the graph's odometry sigmas have to say."""
    rows = []
    for k in steps:
        if k >= len(odometry):
            break
        i = np.arange(len(odometry) - k)
        e = between(between(truth[i], truth[i + k]), between(odometry[i], odometry[i + k]))
        d = np.linalg.norm(np.diff(truth[:, :2], axis=0), axis=1)
        path = np.concatenate([[0.0], np.cumsum(d)])
        rows.append({"steps": int(k), "path_m": float(np.mean(path[i + k] - path[i])),
                     "long_std_m": float(e[:, 0].std()), "lat_std_m": float(e[:, 1].std()),
                     "yaw_std_rad": float(e[:, 2].std())})
    return rows
