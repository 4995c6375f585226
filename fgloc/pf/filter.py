"""Monte Carlo localisation on the lane map: the particle-filter measurement front end.

State per particle: the vehicle pose (x, y, yaw) in the map frame. ``predict`` moves every particle by
the VO step (vehicle frame) plus noise drawn from the step's covariance; ``update`` renders every
particle's map view (:class:`~fgloc.pf.views.MapViews`, one remap), scores it against the observed lane
mask (:mod:`fgloc.pf.similarity`) and multiplies the weights by ``exp(-d / T)``; systematic resampling
runs when the effective sample size drops. Start and recovery use a dense cloud of ``n_init`` particles
that is cut down to ``n_particles`` as soon as its weighted spread is below ``converged_spread_m``
(the paper's "pick the best, continue with fewer"; from a known start that is the first update, after a
recovery along an ambiguous track it keeps several hypotheses until the track tells them apart).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from ..bev import BevGrid
from ..config import ParticleConfig
from ..formats.maps import LaneMap
from ..geometry import compose, wrap_angle
from .hog import HogParams
from .similarity import make_similarity
from .views import MapViews

log = logging.getLogger(__name__)
_CHUNK = 256  # particles rendered and scored at once (bounds memory for the dense clouds)


@dataclass
class PfEstimate:
    pose: np.ndarray            # (3,) map frame (x, y, yaw); of the heavier mode when multimodal
    cov: np.ndarray             # (3, 3) map-frame covariance of that pose
    sigma_vehicle: np.ndarray   # (3,) std along the vehicle's heading, across it (m) and of yaw (rad)
    multimodal: bool            # two well-separated weighted clusters: do not fuse as one Gaussian
    n_eff: float                # effective sample size before resampling
    updated: bool               # False when the mask had no paint and the update was skipped
    best_score: float           # 1 - smallest distance of any particle (1 = perfect match); nan if skipped


def systematic_resample(weights: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of ``n`` particles drawn by systematic (low-variance) resampling."""
    c = np.cumsum(weights)
    c[-1] = 1.0
    return np.minimum(np.searchsorted(c, (rng.random() + np.arange(n)) / n), len(weights) - 1)


def weighted_pose_stats(poses: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean (circular mean for yaw) and covariance (yaw residuals wrapped) of poses (N, 3)."""
    w = w / w.sum()
    yaw = np.arctan2(w @ np.sin(poses[:, 2]), w @ np.cos(poses[:, 2]))
    mean = np.array([w @ poses[:, 0], w @ poses[:, 1], yaw])
    r = poses - mean
    r[:, 2] = wrap_angle(r[:, 2])
    return mean, (r * w[:, None]).T @ r


def vehicle_sigmas(pose: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """(longitudinal, lateral, heading) std of a map-frame covariance seen from the pose's heading."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    R = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # map -> vehicle axes
    return np.sqrt(np.maximum(np.diag(R @ cov @ R.T), 0.0))


def two_modes(xy: np.ndarray, w: np.ndarray, iters: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """Weighted 2-means on positions: (labels (N,) in {0, 1}, cluster weights (2,)).

    Seeded on the cloud's principal axis; a handful of Lloyd iterations suffice for two blobs.
    """
    w = w / w.sum()
    m = w @ xy
    d = xy - m
    evals, evecs = np.linalg.eigh((d * w[:, None]).T @ d)
    axis = evecs[:, -1] * np.sqrt(max(evals[-1], 1e-12))
    centres = np.stack([m - axis, m + axis])
    for _ in range(iters):
        lab = (np.sum((xy - centres[1]) ** 2, 1) < np.sum((xy - centres[0]) ** 2, 1)).astype(int)
        for k in (0, 1):
            wk = w * (lab == k)
            if wk.sum() > 0:
                centres[k] = wk @ xy / wk.sum()
    return lab, np.array([w[lab == 0].sum(), w[lab == 1].sum()])


class ParticleFilter:
    """MCL of the vehicle pose against ``lane_map`` as seen through the BEV ``grid``."""

    def __init__(self, cfg: ParticleConfig, lane_map: LaneMap, grid: BevGrid, seed: int = 0,
                 valid: np.ndarray | None = None):
        self.cfg = cfg
        self.map = lane_map
        self.grid = grid
        self.rng = np.random.default_rng(seed)
        self.hog_params = HogParams(cfg.hog_cell, cfg.hog_block, cfg.hog_bins)
        self._views: dict[bytes | None, MapViews] = {}
        self.views = self._views_for(valid)
        self.similarity = make_similarity(cfg.similarity, self.hog_params, min(self.views.pixel_size),
                                          cfg.chamfer_truncate_m)
        self.poses = np.zeros((0, 3))
        self.weights = np.zeros(0)
        self._bad = 0          # consecutive updates with a bad best score
        self._dense_updates = 0  # updates since the last dense cloud (init or recovery)
        self._score_ref: float | None = None  # running mean of the best score over good updates
        self.n_recoveries = 0
        self._track = _TrackSampler(lane_map)

    # -- set-up ------------------------------------------------------------------------------------
    def _views_for(self, valid: np.ndarray | None) -> MapViews:
        """Map views for this camera-seen mask (cached: the mask is the same every frame)."""
        key = None if valid is None else np.packbits(np.asarray(valid, bool)).tobytes()
        if key not in self._views:
            self._views[key] = MapViews(self.map, self.grid, tuple(self.cfg.view_shape), valid, self.cfg.blur_m)
        return self._views[key]

    def init(self, pose, sigma) -> None:
        """A dense cloud of ``n_init`` particles around ``pose`` with std ``sigma`` (x m, y m, yaw rad)."""
        pose = np.asarray(pose, float).reshape(3)
        sigma = np.asarray(sigma, float).reshape(3)
        p = pose + self.rng.standard_normal((self.cfg.n_init, 3)) * sigma
        p[:, 2] = wrap_angle(p[:, 2])
        self.poses = p
        self.weights = np.full(len(p), 1.0 / len(p))
        self._bad = 0
        self._dense_updates = 0

    # -- motion ------------------------------------------------------------------------------------
    def predict(self, delta, cov=None) -> None:
        """Move every particle by the vehicle-frame step ``delta`` (3,) with noise from ``cov`` (3, 3).

        ``cov`` None (a failed VO step; ``delta`` then should be zeros) uses ``failed_step_sigma``.
        """
        self._need_init()
        delta = np.asarray(delta, float).reshape(3)
        floor = np.diag(np.square(self.cfg.motion_noise_min))
        if cov is None:
            Q = np.diag(np.square(self.cfg.failed_step_sigma)) + floor
        else:
            Q = np.asarray(cov, float).reshape(3, 3) * self.cfg.motion_noise_scale ** 2 + floor
        L = np.linalg.cholesky(0.5 * (Q + Q.T))
        noise = self.rng.standard_normal((len(self.poses), 3)) @ L.T
        self.poses = compose(self.poses, delta + noise)

    # -- measurement -------------------------------------------------------------------------------
    def distances(self, mask: np.ndarray, poses: np.ndarray | None = None, valid: np.ndarray | None = None) -> np.ndarray:
        """Distance in [0, ~1] between the observed mask and each pose's map view (default: the particles)."""
        views = self._views_for(valid) if valid is not None else self.views
        obs = self.similarity.prepare(views.observe(mask))
        poses = self.poses if poses is None else np.asarray(poses, float).reshape(-1, 3)
        return np.concatenate([self.similarity.distance(obs, views.render(poses[i:i + _CHUNK]))
                               for i in range(0, len(poses), _CHUNK)])

    def paint_fraction(self, mask: np.ndarray, valid: np.ndarray | None) -> float:
        """Share of seen BEV pixels that are paint, after a 3x3 opening so that speckle noise (a mask of
        a frame without lines in view) does not count."""
        m = np.asarray(mask) > 127 if np.asarray(mask).dtype == np.uint8 else np.asarray(mask) > 0.5
        m = cv2.morphologyEx(m.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).astype(bool)
        if valid is None:
            return float(m.mean())
        v = np.asarray(valid, bool)
        return float((m & v).sum() / max(v.sum(), 1))

    def update(self, mask: np.ndarray, valid: np.ndarray | None = None) -> PfEstimate:
        """Weight the particles by how well their map views match ``mask`` (BEV, uint8 0/255).

        A mask with (almost) no paint skips the update: the cloud keeps spreading with the motion noise.
        """
        self._need_init()
        if np.shape(mask)[:2] != self.grid.shape:
            raise ValueError(f"mask shape {np.shape(mask)} != BEV grid shape {self.grid.shape}")
        if self.paint_fraction(mask, valid) < self.cfg.min_paint_fraction:
            return self.estimate(updated=False, best_score=float("nan"))
        d = self.distances(mask, valid=valid)
        best = float(1.0 - d.min())
        lw = np.log(np.maximum(self.weights, 1e-300)) - (d - d.min()) / self.cfg.temperature
        w = np.exp(lw - lw.max())
        self.weights = w / w.sum()
        est = self.estimate(updated=True, best_score=best)
        # bad: far below the running mean of good updates' best scores (a relative test: each
        # similarity and each kind of mask has its own score scale); only clearly good updates move the
        # reference, so a filter that slowly gets lost does not drag it down with it
        bad = self._score_ref is not None and best < self.cfg.recovery_ratio * self._score_ref
        self._bad = self._bad + 1 if bad else 0
        if self._score_ref is None:
            self._score_ref = best
        elif best >= 0.9 * self._score_ref:
            self._score_ref = 0.95 * self._score_ref + 0.05 * best
        n = len(self.poses)
        self._dense_updates += 1
        spread = np.sqrt(np.trace(weighted_pose_stats(self.poses, self.weights)[1][:2, :2]))
        if n > self.cfg.n_particles and (spread < self.cfg.converged_spread_m
                                         or self._dense_updates >= self.cfg.dense_max_updates):
            self._resample(self.cfg.n_particles)  # the dense cloud has settled: keep the best n_particles
        elif est.n_eff < self.cfg.resample_fraction * n:
            self._resample(n)
        if self.cfg.recovery and self._bad >= self.cfg.recovery_patience:
            self._recover()
        return est

    def estimate(self, updated: bool = False, best_score: float = float("nan")) -> PfEstimate:
        """The current cloud summarised (of its heavier mode when it has two)."""
        self._need_init()
        w = self.weights / self.weights.sum()
        n_eff = float(1.0 / np.sum(w ** 2))
        mean, cov = weighted_pose_stats(self.poses, w)
        multimodal = False
        lab, cw = two_modes(self.poses[:, :2], w)
        if cw.min() >= self.cfg.multimodal_min_weight:
            k = int(np.argmax(cw))
            stats = [weighted_pose_stats(self.poses[lab == j], w[lab == j]) for j in (0, 1)]
            sep = np.linalg.norm(stats[0][0][:2] - stats[1][0][:2])
            spread = max(np.sqrt(np.trace(s[1][:2, :2])) for s in stats)
            if sep > self.cfg.multimodal_separation_m and sep > 4.0 * spread:
                multimodal = True
                mean, cov = stats[k]
        return PfEstimate(mean, cov, vehicle_sigmas(mean, cov), multimodal, n_eff, updated, best_score)

    # -- resampling, recovery, feedback --------------------------------------------------------------
    def _resample(self, n: int) -> None:
        idx = systematic_resample(self.weights, n, self.rng)
        self.poses = self.poses[idx]
        self.weights = np.full(n, 1.0 / n)

    def _recover(self) -> None:
        """Relocalise: a dense cloud, mostly spread along the whole track, the rest from the current one."""
        n_track = int(round(self.cfg.recovery_fraction * self.cfg.n_init))
        track = self._track.sample(n_track, self.cfg.recovery_sigma, self.rng)
        keep = self.poses[systematic_resample(self.weights, self.cfg.n_init - len(track), self.rng)]
        self.poses = np.concatenate([track, keep])
        self.weights = np.full(len(self.poses), 1.0 / len(self.poses))
        self._bad = 0
        self._dense_updates = 0
        self.n_recoveries += 1
        log.info("particle filter: match stayed bad, recovering with %d particles along the track", len(track))

    def recenter(self, pose, cov) -> None:
        """Feedback from the back end: redraw ``recenter_fraction`` of the particles (the lightest) from
        N(pose, cov), map frame, each with the mean weight."""
        self._need_init()
        k = int(round(self.cfg.recenter_fraction * len(self.poses)))
        if k == 0:
            return
        cov = np.asarray(cov, float).reshape(3, 3)
        L = np.linalg.cholesky(0.5 * (cov + cov.T) + 1e-12 * np.eye(3))
        new = np.asarray(pose, float).reshape(3) + self.rng.standard_normal((k, 3)) @ L.T
        new[:, 2] = wrap_angle(new[:, 2])
        idx = np.argsort(self.weights)[:k]
        self.poses[idx] = new
        self.weights[idx] = self.weights.mean()
        self.weights /= self.weights.sum()

    def _need_init(self) -> None:
        if len(self.poses) == 0:
            raise RuntimeError("ParticleFilter: call init(pose, sigma) first")


class _TrackSampler:
    """Poses spread along the map's driveable routes (or, without routes, on its paint, any heading)."""

    def __init__(self, lane_map: LaneMap):
        self.map = lane_map
        segs = []
        for r in lane_map.routes.values():
            p = np.asarray(r.points, float)
            if r.closed:
                p = np.vstack([p, p[:1]])
            segs.append(np.stack([p[:-1], p[1:]], axis=1))
        self.segs = np.concatenate(segs) if segs else np.zeros((0, 2, 2))
        seg_len = np.linalg.norm(self.segs[:, 1] - self.segs[:, 0], axis=1)
        self.cum = np.cumsum(seg_len)

    def sample(self, n: int, sigma: tuple[float, float], rng: np.random.Generator) -> np.ndarray:
        if len(self.segs) == 0 or self.cum[-1] <= 0:
            rows, cols = np.nonzero(self.map.image > 127)
            if len(rows) == 0:
                raise ValueError("cannot recover: the map has neither routes nor paint")
            i = rng.integers(0, len(rows), n)
            xy = self.map.pixel_to_world(np.stack([cols[i], rows[i]], axis=-1).astype(float))
            return np.column_stack([xy, rng.uniform(-np.pi, np.pi, n)])
        s = rng.random(n) * self.cum[-1]
        k = np.searchsorted(self.cum, s)
        a, b = self.segs[k, 0], self.segs[k, 1]
        seg = b - a
        length = np.maximum(np.linalg.norm(seg, axis=1), 1e-9)
        start = self.cum[k] - length
        t = ((s - start) / length)[:, None]
        yaw = np.arctan2(seg[:, 1], seg[:, 0])
        normal = np.column_stack([-np.sin(yaw), np.cos(yaw)])
        xy = a + t * seg + normal * (rng.standard_normal(n) * sigma[0])[:, None]
        return np.column_stack([xy, wrap_angle(yaw + rng.standard_normal(n) * sigma[1])])
