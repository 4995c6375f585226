"""Similarity between an observed lane mask and many map views -> particle likelihoods.

Every similarity is an object with ``prepare(observed (h, w)) -> state`` and
``distance(state, views (N, h, w)) -> (N,)`` distances in about [0, 1] (0 = identical), so the filter
is agnostic of which one it uses (config ``pf.similarity``):

- ``hog-l2``: 1 - cosine similarity of HOG descriptors (= half the squared L2 distance of the
  unit-normalised descriptors).
- ``hog-chi2``: chi-square distance of the unit-L1-normalised HOG descriptors, halved (in [0, 1]).
- ``chamfer``: mean distance from each view's paint to the nearest observed paint
  (exact Euclidean distance transform of the observation, truncated at ``truncate_m``), over ``truncate_m``.

:class:`LikelihoodField` is the other direction, optionally added to any of them (``pf.observed_weight``): the
mean distance from observed paint points to the nearest map paint, read per pose from the map's own distance
transform.

Distances become weights with a temperature: ``w_i ∝ exp(-(d_i - min d) / T)``.
"""
from __future__ import annotations

import cv2
import numpy as np
from scipy.ndimage import distance_transform_edt

from .hog import HogParams, hog


class HogSimilarity:
    def __init__(self, params: HogParams | None = None, metric: str = "l2"):
        if metric not in ("l2", "chi2"):
            raise ValueError(f"unknown HOG metric {metric!r} (l2 or chi2)")
        self.params = params or HogParams()
        self.metric = metric

    def _norm(self, d: np.ndarray) -> np.ndarray:
        if self.metric == "l2":
            return d / (np.linalg.norm(d, axis=-1, keepdims=True) + 1e-9)
        return d / (d.sum(axis=-1, keepdims=True) + 1e-9)

    def prepare(self, observed: np.ndarray) -> np.ndarray:
        return self._norm(hog(observed, self.params))[0]

    def distance(self, obs: np.ndarray, views: np.ndarray) -> np.ndarray:
        d = self._norm(hog(views, self.params))
        if self.metric == "l2":
            return 1.0 - d @ obs
        return 0.5 * np.sum((d - obs) ** 2 / (d + obs + 1e-9), axis=-1)


def truncated_distance(free: np.ndarray, pixel_m: float, truncate_m: float) -> np.ndarray:
    """float32 distance (m) from each pixel to the nearest pixel that is not ``free`` (paint), truncated at
    ``truncate_m`` and divided by it: in [0, 1], 0 on paint."""
    dt = distance_transform_edt(free).astype(np.float32) * pixel_m
    return (np.minimum(dt, truncate_m) / truncate_m).astype(np.float32)


class ChamferSimilarity:
    """``pixel_m`` = view pixel size (m), ``truncate_m`` = distance at which a miss stops costing more,
    ``paint_level`` = share of the brightest observed value that counts as paint."""

    def __init__(self, pixel_m: float, truncate_m: float = 0.5, paint_level: float = 0.5):
        self.pixel_m = pixel_m
        self.truncate_m = truncate_m
        self.paint_level = paint_level

    def prepare(self, observed: np.ndarray) -> np.ndarray:
        # paint = at least paint_level of the brightest observed pixel (thin lines fade when blurred)
        no_paint = observed < self.paint_level * max(float(observed.max()), 1e-6)
        # exact EDT from scipy, not cv2.distanceTransform: its precise mask returns values 1e-6 px apart from call
        # to call on the same image (OpenCV 5.1), which a long real run amplified into run-to-run differences
        if no_paint.all():  # no paint observed: every view's paint misses by the truncation distance
            return np.ones(observed.size, np.float32)
        return truncated_distance(no_paint, self.pixel_m, self.truncate_m).ravel()

    def distance(self, dt: np.ndarray, views: np.ndarray) -> np.ndarray:
        return self.pooled(*self.cost(dt, views))

    @staticmethod
    def cost(dt: np.ndarray, views: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(summed distance of each view's paint, its amount of paint): the parts that pool over paint classes."""
        v = views.reshape(len(views), -1)
        return v @ dt, v.sum(axis=1)

    @staticmethod
    def pooled(cost: np.ndarray, paint: np.ndarray) -> np.ndarray:
        """Mean distance per unit of view paint; 1 for a view with no paint (it matches nothing)."""
        return np.where(paint > 1e-3, cost / np.maximum(paint, 1e-6), 1.0)


class LikelihoodField:
    """Observed paint against the map: for each pose, the mean truncated distance (over ``truncate_m``, so in
    [0, 1]) from observed paint points to the nearest map paint of any class, read from the map's distance
    transform (the likelihood field model, Thrun, Burgard and Fox, Probabilistic Robotics, 6.4).

    The chamfer scores the view's map paint against the observation, so a pose whose view holds less map
    paint is not charged for observed paint it leaves unexplained: at the Duckietown junction a stop line read
    in the wrong colour holds the cloud where the line's map paint lies just beyond the view. This term
    charges that pose for the seen line; on that run's cluttered masks it did not pay (README, real recordings).
    """

    def __init__(self, lane_map, truncate_m: float):
        self.field = truncated_distance(lane_map.image < 128, lane_map.resolution, truncate_m)
        self.pixel_from_world = lane_map.world_to_pixel_matrix().astype(np.float32)  # axis-aligned

    def distance(self, points: np.ndarray, poses: np.ndarray) -> np.ndarray:
        """(N,) mean field value at ``points`` (K, 2, vehicle frame, m) seen from each of ``poses`` (N, 3);
        off the map counts as far from paint (1)."""
        # float32 throughout (what remap takes; half the time of float64 for a few mm of map pixel error at most)
        p, q = np.asarray(points, np.float32), np.asarray(poses, np.float32)
        c, s = np.cos(q[:, 2:3]), np.sin(q[:, 2:3])
        A = self.pixel_from_world  # col from x, row from y
        col = A[0, 0] * (q[:, :1] + c * p[:, 0] - s * p[:, 1]) + A[0, 2]
        row = A[1, 1] * (q[:, 1:2] + s * p[:, 0] + c * p[:, 1]) + A[1, 2]
        f = cv2.remap(self.field, col, row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=1.0)
        return f.mean(axis=1)


def make_similarity(kind: str, params: HogParams, pixel_m: float, truncate_m: float = 0.5):
    """The similarity named by config ``pf.similarity``: hog-l2, hog-chi2 or chamfer."""
    if kind == "hog-l2":
        return HogSimilarity(params, "l2")
    if kind == "hog-chi2":
        return HogSimilarity(params, "chi2")
    if kind == "chamfer":
        return ChamferSimilarity(pixel_m, truncate_m)
    raise ValueError(f"unknown similarity {kind!r} (hog-l2, hog-chi2 or chamfer)")


def weights_from_distances(d: np.ndarray, temperature: float) -> np.ndarray:
    """Normalised likelihood weights exp(-(d - min d) / T)."""
    w = np.exp(-(d - d.min()) / temperature)
    return w / w.sum()
