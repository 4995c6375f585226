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
from dataclasses import dataclass, replace

import cv2
import numpy as np

from ..bev import BevGrid
from ..config import ParticleConfig
from ..formats.maps import LaneMap
from ..geometry import compose, wrap_angle
from .hog import HogParams
from .similarity import LikelihoodField, make_similarity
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
    settled: bool = True        # False while the cloud is dense (start, gap, recovery) or wider than
                                # pf.fuse_max_spread_m: its mean may sit between look-alike places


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
        self._views: dict[tuple[int, bytes | None], MapViews] = {}
        # paint classes (pf.paint_classes): one map per class, each class's paint matched to its own colours
        self.class_maps = [lane_map.paint_of(c.labels) for c in cfg.paint_classes or []]
        points = grid.vehicle_points()            # (H, W, 2) vehicle (x, y) of every BEV pixel
        x_rows = points[:, :1, 0]                 # (H, 1) vehicle x of each BEV row
        self._class_near = [None if c.max_ahead_m is None else x_rows <= c.max_ahead_m for c in cfg.paint_classes or []]
        if self.class_maps and cfg.similarity != "chamfer":
            raise ValueError("pf.paint_classes needs pf.similarity chamfer")
        self._valid = valid  # the camera-seen mask the views use when a call gives none
        self.views = self._views_for(valid)
        self.similarity = make_similarity(cfg.similarity, self.hog_params, min(self.views.pixel_size),
                                          cfg.chamfer_truncate_m)
        self.field = LikelihoodField(lane_map, cfg.chamfer_truncate_m) if cfg.observed_weight > 0 else None
        self._pixel_xy = points.reshape(-1, 2)  # row-major, for the observed-paint term
        self.poses = np.zeros((0, 3))
        self.weights = np.zeros(0)
        self._bad = 0          # consecutive updates with a bad best score
        self._dense_updates = 0  # updates since the last dense cloud (init or recovery)
        self._score_ref: float | None = None  # running mean of the best score over good updates
        self.n_recoveries = 0   # challenger clouds adopted
        self.n_challenges = 0   # challenger clouds started
        self._challenger: dict | None = None  # recovery cloud competing with the tracked one
        self.n_gaps = 0         # gaps bridged along the routes
        self._velocity: np.ndarray | None = None  # running vehicle-frame velocity (m/s, m/s, rad/s)
        self._gap_dt: float | None = None  # length of the last bridged gap until a good step follows, s
        routes = lane_map.routes
        if cfg.route is not None:  # the route the vehicle drives: bridges and recoveries stay on it
            if cfg.route not in routes:
                raise ValueError(f"pf.route {cfg.route!r} is not one of the map's routes ({', '.join(routes) or 'none'})")
            routes = {cfg.route: routes[cfg.route]}
        self._track = _TrackSampler(lane_map, routes)

    # -- set-up ------------------------------------------------------------------------------------
    def _views_for(self, valid: np.ndarray | None, paint_class: int = -1) -> MapViews:
        """Map views for this camera-seen mask (cached: the mask is the same every frame); ``paint_class`` k:
        of ``class_maps[k]`` only (-1: all paint)."""
        key = (paint_class, None if valid is None else np.packbits(np.asarray(valid, bool)).tobytes())
        if key not in self._views:
            lane_map = self.map if paint_class < 0 else self.class_maps[paint_class]
            self._views[key] = MapViews(lane_map, self.grid, tuple(self.cfg.view_shape), valid, self.cfg.blur_m)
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
        self._challenger = None

    # -- motion ------------------------------------------------------------------------------------
    def predict(self, delta, cov=None, dt: float | None = None) -> None:
        """Move every particle by the vehicle-frame step ``delta`` (3,) with noise from ``cov`` (3, 3).

        ``cov`` None (a failed VO step; ``delta`` then should be zeros) uses ``failed_step_sigma``.
        ``dt`` (s, optional): the time the step spans - a good step's own ``OdometryStep.dt``, a failed
        one's time since the previous predict. Good steps with it keep a running velocity; a failed step
        with ``dt >= gap_min_s`` (frames were dropped) is a gap: the cloud jumps along the routes by that
        velocity x ``dt`` and is re-drawn dense (:meth:`_bridge_gap`). A good step that reaches back over
        a bridged gap (VO matched across it) is not applied again: only the velocity x its time after it.
        """
        self._need_init()
        delta = np.asarray(delta, float).reshape(3)
        if cov is None and dt is not None and dt >= self.cfg.gap_min_s and self._velocity is not None:
            self._bridge_gap(float(dt))
            self._gap_dt = float(dt)
            return
        if self._gap_dt is not None and cov is not None and dt is not None:  # the first good step after a gap
            if dt >= self._gap_dt:  # measured from before the gap, whose motion is already applied
                delta, cov, dt = self._velocity * (dt - self._gap_dt), None, None
            self._gap_dt = None
        if cov is not None and dt is not None and dt > 0:
            v = delta / dt
            self._velocity = v if self._velocity is None else 0.8 * self._velocity + 0.2 * v
        floor = np.diag(np.square(self.cfg.motion_noise_min))
        if cov is None:
            Q = np.diag(np.square(self.cfg.failed_step_sigma)) + floor
        else:
            Q = np.asarray(cov, float).reshape(3, 3) * self.cfg.motion_noise_scale ** 2 + floor
        L = np.linalg.cholesky(0.5 * (Q + Q.T))
        noise = self.rng.standard_normal((len(self.poses), 3)) @ L.T
        self.poses = compose(self.poses, delta + noise)
        if self._challenger is not None:
            c = self._challenger["poses"]
            self._challenger["poses"] = compose(c, delta + self.rng.standard_normal((len(c), 3)) @ L.T)

    def gap_sigmas(self, dist: float) -> np.ndarray:
        """Std of a gap bridged over ``dist`` m: along the route (a share of the distance plus
        ``gap_sigma``'s), across it, of heading."""
        c = self.cfg
        return np.array([np.hypot(c.gap_speed_sigma * abs(dist), c.gap_sigma[0]), c.gap_sigma[1], c.gap_sigma[2]])

    def _bridge_gap(self, dt: float) -> None:
        """Frames were dropped for ``dt`` s: draw ``n_init`` particles from the cloud and move each along
        its route (constant speed over the gap, distance std ``gap_speed_sigma`` x distance plus
        ``gap_sigma``), keeping its lateral offset and heading relative to the route. The dense cloud then
        converges like the start cloud; the whole-track recovery stays the fallback."""
        dist = float(self._velocity[0]) * dt
        n = self.cfg.n_init
        src = self.poses[systematic_resample(self.weights / self.weights.sum(), n, self.rng)]
        sig = self.gap_sigmas(dist)
        ds = dist + self.rng.standard_normal(n) * sig[0]
        self.poses = np.concatenate([self._track.advance(src[i:i + _CHUNK], ds[i:i + _CHUNK], self.rng)
                                     for i in range(0, n, _CHUNK)])
        off = self.rng.standard_normal((n, 3)) * [0.0, sig[1], sig[2]]
        self.poses = compose(self.poses, off)
        self.weights = np.full(n, 1.0 / n)
        self._bad = 0
        self._dense_updates = 0
        self._challenger = None
        self.n_gaps += 1
        log.info("particle filter: %.2f s gap, cloud moved on %.1f m along the routes", dt, dist)

    # -- measurement -------------------------------------------------------------------------------
    def distances(self, mask: np.ndarray, poses: np.ndarray | None = None, valid: np.ndarray | None = None,
                  class_masks: list[np.ndarray] | None = None) -> np.ndarray:
        """Distance in [0, ~1] between the observed mask and each pose's map view (default: the particles).
        With paint classes and ``class_masks`` (one observed mask per class, in ``pf.paint_classes`` order)
        the chamfer of every class's map paint to the same class's observed paint, pooled over all paint.
        With ``pf.observed_weight`` > 0, plus that weight x the mean distance of the observed paint to the
        map's (:class:`~fgloc.pf.similarity.LikelihoodField`)."""
        poses = self.poses if poses is None else np.asarray(poses, float).reshape(-1, 3)
        if self.class_maps and class_masks is not None:
            d = self._class_distances(class_masks, poses, valid)
        else:
            views = self._views_for(valid) if valid is not None else self.views
            obs = self.similarity.prepare(views.observe(mask))
            d = np.concatenate([self.similarity.distance(obs, views.render(poses[i:i + _CHUNK]))
                                for i in range(0, len(poses), _CHUNK)])
        if self.field is not None:  # plus the observed paint against the map (pf.observed_weight)
            seen, valid = np.asarray(mask).ravel() > 0, self._valid if valid is None else valid
            on = np.flatnonzero(seen if valid is None else seen & np.asarray(valid, bool).ravel())
            if len(on):
                on = on[np.linspace(0, len(on) - 1, min(len(on), self.cfg.observed_points)).astype(int)]
                d = d + self.cfg.observed_weight * self.field.distance(self._pixel_xy[on], poses)
        return d

    def _class_distances(self, class_masks: list[np.ndarray], poses: np.ndarray, valid) -> np.ndarray:
        if len(class_masks) != len(self.class_maps):
            raise ValueError(f"{len(class_masks)} class masks for {len(self.class_maps)} paint classes")
        valid = self._valid if valid is None else valid
        views = [self._views_for(self._class_valid(valid, k), k) for k in range(len(class_masks))]
        dts = [self.similarity.prepare(v.observe(m)) for v, m in zip(views, class_masks)]  # an empty class: its paint costs 1
        cost, paint = np.zeros(len(poses)), np.zeros(len(poses))
        for i in range(0, len(poses), _CHUNK):
            grids = views[0].sample_maps(poses[i:i + _CHUNK])  # one for all: the class maps share the map's geometry
            for v, dt in zip(views, dts):
                c, p = self.similarity.cost(dt, v.render(poses[i:i + _CHUNK], grids))
                cost[i:i + _CHUNK] += c
                paint[i:i + _CHUNK] += p
        return self.similarity.pooled(cost, paint)

    def _class_valid(self, valid: np.ndarray | None, k: int) -> np.ndarray | None:
        """The seen mask for paint class ``k``: cut to the rows at most its ``max_ahead_m`` ahead."""
        near = self._class_near[k]
        if near is None:
            return valid
        return np.broadcast_to(near, self.grid.shape) if valid is None else near & np.asarray(valid, bool)

    def paint_fraction(self, mask: np.ndarray, valid: np.ndarray | None) -> float:
        """Share of seen BEV pixels that are paint, after a 3x3 opening so that speckle noise (a mask of
        a frame without lines in view) does not count."""
        m = np.asarray(mask) > 127 if np.asarray(mask).dtype == np.uint8 else np.asarray(mask) > 0.5
        m = cv2.morphologyEx(m.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).astype(bool)
        if valid is None:
            return float(m.mean())
        v = np.asarray(valid, bool)
        return float((m & v).sum() / max(v.sum(), 1))

    def update(self, mask: np.ndarray, valid: np.ndarray | None = None,
               class_masks: list[np.ndarray] | None = None) -> PfEstimate:
        """Weight the particles by how well their map views match ``mask`` (BEV, uint8 0/255).

        A mask with (almost) no paint skips the update: the cloud keeps spreading with the motion noise.
        When the match stays bad for ``recovery_patience`` updates a challenger cloud is spread along the
        routes (:meth:`_recover`); it replaces the tracked cloud only once it has matched well while the
        tracked one matched badly for ``recovery_confirm`` consecutive updates (a few bad masks at the
        right place must not throw a good track away for a look-alike elsewhere).
        """
        self._need_init()
        if np.shape(mask)[:2] != self.grid.shape:
            raise ValueError(f"mask shape {np.shape(mask)} != BEV grid shape {self.grid.shape}")
        if self.paint_fraction(mask, valid) < self.cfg.min_paint_fraction:
            return self.estimate(updated=False, best_score=float("nan"))
        d = self.distances(mask, valid=valid, class_masks=class_masks)
        best = float(1.0 - d.min())
        self.weights = _reweight(self.weights, d, self.cfg.temperature)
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
        self._dense_updates += 1
        self.poses, self.weights = self._settle(self.poses, self.weights, self._dense_updates, est.n_eff)
        if self._challenger is not None:
            est = self._challenge(mask, valid, best, bad, est, class_masks)
        elif self.cfg.recovery and self._bad >= self.cfg.recovery_patience:
            self._recover()
        lim = self.cfg.fuse_max_spread_m
        settled = lim is None or (len(self.poses) <= self.cfg.n_particles and np.trace(est.cov[:2, :2]) < lim ** 2)
        return replace(est, settled=bool(settled))

    def _settle(self, poses: np.ndarray, weights: np.ndarray, dense_updates: int, n_eff: float):
        """Resample a weighted cloud: a dense one is cut to ``n_particles`` once it has converged (or after
        ``dense_max_updates``), any one is resampled when its effective size drops."""
        n = len(poses)
        spread = np.sqrt(np.trace(weighted_pose_stats(poses, weights)[1][:2, :2]))
        if n > self.cfg.n_particles and (spread < self.cfg.converged_spread_m
                                         or dense_updates >= self.cfg.dense_max_updates):
            m = self.cfg.n_particles  # the dense cloud has settled: keep the best n_particles
        elif n_eff < self.cfg.resample_fraction * n:
            m = n
        else:
            return poses, weights
        idx = systematic_resample(weights, m, self.rng)
        return poses[idx], np.full(m, 1.0 / m)

    def _challenge(self, mask, valid, best: float, bad: bool, est: PfEstimate, class_masks=None) -> PfEstimate:
        """Update the challenger cloud; adopt it, drop it, or keep it for the next update."""
        c = self._challenger
        d = self.distances(mask, c["poses"], valid, class_masks)
        c_best = float(1.0 - d.min())
        c["weights"] = _reweight(c["weights"], d, self.cfg.temperature)
        c["updates"] += 1
        n_eff = float(1.0 / np.sum(c["weights"] ** 2))
        c["poses"], c["weights"] = self._settle(c["poses"], c["weights"], c["updates"], n_eff)
        good = c_best > best and c_best >= self.cfg.recovery_ratio * self._score_ref
        c["wins"] = c["wins"] + 1 if bad and good else 0
        c["losses"] = 0 if bad else c["losses"] + 1
        if c["wins"] >= self.cfg.recovery_confirm:
            self.poses, self.weights = c["poses"], c["weights"]
            self._dense_updates = c["updates"]
            self._bad = 0
            self._challenger = None
            self.n_recoveries += 1
            log.info("particle filter: recovered %d updates after spreading along the routes", c["updates"])
            return self.estimate(updated=True, best_score=c_best)
        if c["losses"] >= self.cfg.recovery_confirm or c["updates"] >= self.cfg.dense_max_updates:
            self._challenger = None  # the tracked cloud matches again, or the challenger found nothing better
            self._bad = 0
        return est

    @property
    def score_reference(self) -> float | None:
        """Running mean of the best score over good updates (what a bad update is measured against)."""
        return self._score_ref

    def estimate(self, updated: bool = False, best_score: float = float("nan")) -> PfEstimate:
        """The current cloud summarised (of its heavier mode when it has two)."""
        self._need_init()
        w = self.weights / self.weights.sum()
        n_eff = float(1.0 / np.sum(w ** 2))
        mean, cov = weighted_pose_stats(self.poses, w)
        multimodal = False
        # Two modes of weights >= m whose centres are d apart hold at least m (1 - m) d^2 of the cloud's
        # positional variance (law of total variance): a tighter cloud cannot have them, skip the 2-means.
        m_w, d_min = self.cfg.multimodal_min_weight, self.cfg.multimodal_separation_m
        possible = np.trace(cov[:2, :2]) >= m_w * (1.0 - m_w) * d_min ** 2
        lab, cw = two_modes(self.poses[:, :2], w) if possible else (None, np.zeros(2))
        if possible and cw.min() >= m_w:
            k = int(np.argmax(cw))
            stats = [weighted_pose_stats(self.poses[lab == j], w[lab == j]) for j in (0, 1)]
            sep = np.linalg.norm(stats[0][0][:2] - stats[1][0][:2])
            spread = max(np.sqrt(np.trace(s[1][:2, :2])) for s in stats)
            if sep > self.cfg.multimodal_separation_m and sep > 4.0 * spread:
                multimodal = True
                mean, cov = stats[k]
        return PfEstimate(mean, cov, vehicle_sigmas(mean, cov), multimodal, n_eff, updated, best_score)

    # -- resampling, recovery, feedback --------------------------------------------------------------
    def _recover(self) -> None:
        """Start a challenger: ``n_init`` particles along the routes, ``recovery_ahead_fraction`` of them
        within ``recovery_back_m`` behind to ``recovery_ahead_m`` ahead of the estimate (the vehicle drives
        forward; a junction splits them over its routes), the rest over the whole track."""
        n = self.cfg.n_init
        n_ahead = round(self.cfg.recovery_ahead_fraction * n) if self.cfg.recovery_ahead_m > 0 else 0
        sig = self.cfg.recovery_sigma
        parts = [self._track.sample(n - n_ahead, sig, self.rng)]
        if n_ahead:
            est = self.estimate().pose
            ds = self.rng.uniform(-self.cfg.recovery_back_m, self.cfg.recovery_ahead_m, n_ahead)
            ahead = np.concatenate([self._track.advance(np.repeat(est[None], len(c), 0), c, self.rng)
                                    for c in np.array_split(ds, max(1, n_ahead // _CHUNK))])
            parts.append(compose(ahead, self.rng.standard_normal((n_ahead, 3)) * [0.0, sig[0], sig[1]]))
        poses = np.concatenate(parts)
        self._challenger = {"poses": poses, "weights": np.full(n, 1.0 / n), "updates": 0, "wins": 0, "losses": 0}
        self.n_challenges += 1
        log.info("particle filter: match stayed bad, spreading a challenger cloud along the routes (%d ahead)",
                 n_ahead)

    def recenter(self, pose, cov) -> None:
        """Feedback from the back end: redraw ``recenter_fraction`` of the particles (the lightest) from
        N(pose, cov), map frame, each with the mean weight."""
        self._need_init()
        k = round(self.cfg.recenter_fraction * len(self.poses))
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


def _reweight(weights: np.ndarray, d: np.ndarray, temperature: float) -> np.ndarray:
    """Weights times exp(-d / temperature), normalised (in logs: no underflow)."""
    lw = np.log(np.maximum(weights, 1e-300)) - (d - d.min()) / temperature
    w = np.exp(lw - lw.max())
    return w / w.sum()


class _TrackSampler:
    """Poses spread along the map's driveable routes (or, without routes, on its paint, any heading), and
    poses moved along the routes (gap bridging)."""

    def __init__(self, lane_map: LaneMap, routes: dict | None = None):
        self.map = lane_map
        segs, route_of, s0, self.routes = [], [], [], []
        for i, r in enumerate((lane_map.routes if routes is None else routes).values()):
            p = np.asarray(r.points, float)
            if r.closed:
                p = np.vstack([p, p[:1]])
            seg = np.stack([p[:-1], p[1:]], axis=1)
            L = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
            segs.append(seg)
            route_of.append(np.full(len(seg), i))
            s0.append(np.concatenate([[0.0], np.cumsum(L)[:-1]]))
            self.routes.append((np.cumsum(L), bool(r.closed)))
        self.segs = np.concatenate(segs) if segs else np.zeros((0, 2, 2))
        self.route_of = np.concatenate(route_of) if segs else np.zeros(0, int)
        self.seg_s0 = np.concatenate(s0) if segs else np.zeros(0)
        self.first_seg = np.cumsum([0] + [len(x) for x in segs])[:-1]
        seg_len = np.linalg.norm(self.segs[:, 1] - self.segs[:, 0], axis=1)
        self.seg_len = np.maximum(seg_len, 1e-9)
        self.seg_yaw = np.arctan2(*(self.segs[:, 1] - self.segs[:, 0]).T[::-1])
        self.cum = np.cumsum(seg_len)

    def advance(self, poses: np.ndarray, ds: np.ndarray, rng: np.random.Generator,
                max_dist: float = 2.0, max_angle: float = 1.0, tie_m: float = 0.3) -> np.ndarray:
        """Move each pose (N, 3) by ``ds`` (N,) m along the route it is on, keeping its lateral offset and
        its heading relative to the route. The route segment is the nearest one heading within
        ``max_angle`` rad of the pose; where several routes run together (within ``tie_m``) one is drawn
        at random, so a cloud splits over a junction. Poses on no route move straight ahead."""
        out = compose(poses, np.column_stack([ds, np.zeros((len(ds), 2))]))
        if len(self.segs) == 0:
            return out
        a, v = self.segs[:, 0], self.segs[:, 1] - self.segs[:, 0]
        rel = poses[:, None, :2] - a[None]                                     # (N, M, 2)
        u = np.clip(np.einsum("nmk,mk->nm", rel, v) / self.seg_len ** 2, 0.0, 1.0)
        d = np.linalg.norm(rel - u[..., None] * v[None], axis=2)
        d[np.abs(wrap_angle(poses[:, 2:3] - self.seg_yaw[None])) > max_angle] = np.inf
        # the nearest segment of each route, then one of the routes within tie_m of the nearest
        bounds = np.append(self.first_seg, len(self.segs))
        best = np.stack([bounds[i] + d[:, bounds[i]:bounds[i + 1]].argmin(axis=1) for i in range(len(bounds) - 1)], 1)
        dr = np.take_along_axis(d, best, axis=1)                              # (N, routes)
        dmin = dr.min(axis=1)
        ok = dmin <= max_dist
        choice = np.where(dr <= dmin[:, None] + tie_m, rng.random(dr.shape), -1.0).argmax(axis=1)
        pick = best[np.arange(len(best)), choice][ok]
        n_idx = np.flatnonzero(ok)
        vp, rp = v[pick], rel[n_idx, pick]
        lat = (vp[:, 0] * rp[:, 1] - vp[:, 1] * rp[:, 0]) / self.seg_len[pick]  # left of the route, m
        dyaw = wrap_angle(poses[n_idx, 2] - self.seg_yaw[pick])
        route = self.route_of[pick]
        s = self.seg_s0[pick] + u[n_idx, pick] * self.seg_len[pick] + ds[n_idx]
        for i, (cum, closed) in enumerate(self.routes):
            sel = route == i
            si = np.mod(s[sel], cum[-1]) if closed else np.clip(s[sel], 0.0, cum[-1])
            k = np.minimum(np.searchsorted(cum, si), len(cum) - 1)
            g = self.first_seg[i] + k
            t = (si - (cum[k] - self.seg_len[g]))[:, None] / self.seg_len[g][:, None]
            yaw = self.seg_yaw[g]
            xy = self.segs[g, 0] + t * (self.segs[g, 1] - self.segs[g, 0])
            xy += lat[sel][:, None] * np.column_stack([-np.sin(yaw), np.cos(yaw)])
            out[n_idx[sel]] = np.column_stack([xy, wrap_angle(yaw + dyaw[sel])])
        return out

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
