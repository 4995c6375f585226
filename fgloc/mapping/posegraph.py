"""GTSAM pose graph over the mapping trajectory: odometry chains, start priors, robust loop closures.

Nodes ``X(k)`` are the frames used for the map (every ``frame_step``-th frame of every recording, in
one index space). Factors, all built in :func:`build_graph`:

- ``PriorFactorPose2(X(first of each recording))`` - its start prior (Gaussian);
- ``BetweenFactorPose2(X(k), X(k+1))`` - the odometry motion between consecutive nodes of one
  recording, std ``odometry_sigma_*_per_m`` x the distance moved (floored), plus
  ``odometry_bridge_sigma`` x the time of it the VO could not measure and guessed (a step bridged at
  constant velocity: where the odometry is a guess, a closure's correction goes there), Gaussian;
- ``BetweenFactorPose2(X(k), A(i))`` + ``PoseTranslationPrior2D(A(i))`` - each hand-marked anchor point
  (:class:`PointAnchor`): the point, fixed in node k's frame, must land on its chosen-frame position, std
  ``anchor_point_sigma_m``, Gaussian (:func:`add_point_anchors`);
- ``BetweenFactorPose2(X(a), X(b))`` - each accepted loop closure (the registered relative pose), std
  ``closure_sigma`` (with ``closure_sigma_across``: that std across the matched paint, :func:`closure_noise`;
  a slide closure: ``slide_along_sigma_m`` along the paint, it measures only across it and the heading),
  robust so that one wrong closure cannot bend the map (below).

Solver (``mapping.robust_kernel``): ``gnc`` (default) = graduated non-convexity (gtsam
``GncLMOptimizer``, Geman-McClure, the priors and odometry as known inliers): it starts from the
Gaussian solution and narrows the kernel step by step, so a true closure metres from the odometry is
kept while closures that disagree with the rest get weight 0. ``cauchy`` / ``huber`` = Levenberg-
Marquardt with that kernel on the closure factors from the odometry poses: a fixed kernel needs a start
near the answer, else a lone true closure metres away looks like an outlier and is switched off
(tests/test_mapping.py shows both).
"""
from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import A, X

from ..backend.graph import map_to_local_cov, pose2, to_array
from ..geometry import between


@dataclass
class Closure:
    a: int                   # node of the earlier keyframe
    b: int                   # node of the later keyframe
    relative: np.ndarray     # (3,) pose of X(b) in X(a)'s frame
    across: np.ndarray | None = None  # (2,) unit vector in a's frame across the matched paint (None: isotropic)
    slides: bool = False     # a slide closure: holds across the paint and in heading only (needs ``across``)


@dataclass
class PointAnchor:
    node: int                # the node that carries the point
    local: np.ndarray        # (2,) the point in that node's frame
    target: np.ndarray       # (2,) where it must be, map frame


def add_point_anchors(g: gtsam.NonlinearFactorGraph, init: gtsam.Values | None, anchors,
                      sigma: float) -> None:
    """Each anchor as a pose ``A(i)`` held at the point in its node's frame (a tight between factor) whose
    translation has the chosen-frame prior (``PoseTranslationPrior2D``, std ``sigma``): standard factors,
    so GNC can clone them (a Python ``CustomFactor`` cannot be cloned)."""
    held = gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-4, 1e-4, 1e-5]))
    noise = gtsam.noiseModel.Isotropic.Sigma(2, sigma)
    for i, a in enumerate(anchors):
        at = gtsam.Pose2(float(a.local[0]), float(a.local[1]), 0.0)
        g.add(gtsam.BetweenFactorPose2(X(a.node), A(i), at, held))
        g.add(gtsam.PoseTranslationPrior2D(A(i), gtsam.Point2(*np.asarray(a.target, float)), noise))
        if init is not None:
            init.insert(A(i), init.atPose2(X(a.node)).compose(at))


def odometry_sigmas(delta: np.ndarray, cfg, bridged_s: float = 0.0) -> np.ndarray:
    """(3,) std of one odometry edge moving ``delta`` (x m, y m, yaw rad) of which ``bridged_s`` seconds
    were guessed by the VO, not measured; ``cfg``: MappingConfig."""
    d = float(np.hypot(delta[0], delta[1]))
    fxy, fyaw = cfg.odometry_sigma_floor
    base = np.array([max(fxy, cfg.odometry_sigma_xy_per_m * d)] * 2 + [max(fyaw, cfg.odometry_sigma_yaw_per_m * d)])
    bxy, byaw = cfg.odometry_bridge_sigma
    return np.hypot(base, bridged_s * np.array([bxy, bxy, byaw]))


def closure_noise(c: Closure, cfg) -> gtsam.noiseModel.Base:
    """The closure's noise: std ``closure_sigma`` (m, rad); with ``closure_sigma_across`` set and the
    closure's ``across`` direction known, that std across the matched paint and ``closure_sigma[0]`` along
    it (the registration slides along the lines, it hardly errs across them). The translation covariance
    is expressed in b's frame, where BetweenFactorPose2 measures its error."""
    sxy, syaw = cfg.closure_sigma
    if c.slides:  # a slide closure (Verification.slides): across as a closure is, along it knows nothing
        across, sxy = sxy if cfg.closure_sigma_across is None else cfg.closure_sigma_across, cfg.slide_along_sigma_m
    elif cfg.closure_sigma_across is None or c.across is None:
        return gtsam.noiseModel.Diagonal.Sigmas(np.array([sxy, sxy, syaw]))
    else:
        across = cfg.closure_sigma_across
    ca, sa = np.cos(c.relative[2]), np.sin(c.relative[2])
    a = np.array([[ca, sa], [-sa, ca]]) @ np.asarray(c.across, float)  # a's frame -> b's frame
    cov = np.zeros((3, 3))
    cov[:2, :2] = sxy ** 2 * np.eye(2) + (across ** 2 - sxy ** 2) * np.outer(a, a)
    cov[2, 2] = syaw ** 2
    return gtsam.noiseModel.Gaussian.Covariance(cov)


def build_graph(poses: np.ndarray, recording: np.ndarray, priors: list[tuple[int, np.ndarray, np.ndarray]],
                closures: list[Closure], cfg, robust: bool = True, anchors: list[PointAnchor] = (),
                init: gtsam.Values | None = None, bridged: np.ndarray | None = None) -> gtsam.NonlinearFactorGraph:
    """The graph over nodes ``poses (N, 3)`` (odometry, map frame) of recordings ``recording (N,)``;
    ``priors``: (node, pose, map-frame covariance); ``anchors``: hand-marked points (their helper poses
    are added to ``init``); ``bridged (N,)``: seconds of the odometry step into each node the VO guessed
    (None: none). The closures come last, with the Cauchy / Huber kernel when configured and ``robust``."""
    g = gtsam.NonlinearFactorGraph()
    for k, pose, cov in priors:
        g.add(gtsam.PriorFactorPose2(X(k), pose2(pose),
                                     gtsam.noiseModel.Gaussian.Covariance(map_to_local_cov(cov, pose[2]))))
    for k in np.flatnonzero(recording[1:] == recording[:-1]):
        delta = between(poses[k], poses[k + 1])
        sigmas = odometry_sigmas(delta, cfg, 0.0 if bridged is None else float(bridged[k + 1]))
        g.add(gtsam.BetweenFactorPose2(X(int(k)), X(int(k) + 1), pose2(delta), gtsam.noiseModel.Diagonal.Sigmas(sigmas)))
    add_point_anchors(g, init, anchors, cfg.anchor_point_sigma_m)
    kernel = None
    if robust and cfg.robust_kernel in ("cauchy", "huber"):
        mest = gtsam.noiseModel.mEstimator
        kernel = (mest.Cauchy if cfg.robust_kernel == "cauchy" else mest.Huber).Create(cfg.robust_param)
    for c in closures:
        noise = closure_noise(c, cfg)
        if kernel is not None:
            noise = gtsam.noiseModel.Robust.Create(kernel, noise)
        g.add(gtsam.BetweenFactorPose2(X(c.a), X(c.b), pose2(c.relative), noise))
    return g


def optimise(poses: np.ndarray, recording: np.ndarray, priors, closures: list[Closure], cfg,
             max_iterations: int = 100, anchors: list[PointAnchor] = (), start: np.ndarray | None = None,
             bridged: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """Solve from ``start`` (default: the odometry poses); ``bridged``: see :func:`build_graph`. Returns
    (optimised poses (N, 3), stats with each closure's weight: the GNC inlier weight, or 1 with a fixed
    kernel)."""
    init = gtsam.Values()
    for k, p in enumerate(poses if start is None else start):
        init.insert(X(k), pose2(p))
    g = build_graph(poses, recording, priors, closures, cfg, anchors=anchors, init=init, bridged=bridged)
    weights = np.ones(len(closures))
    if cfg.robust_kernel == "gnc" and closures:
        n_fixed = int(g.size()) - len(closures)
        params = gtsam.GncLMParams()
        params.setLossType(gtsam.GncLossType.GM)
        params.setKnownInliers(list(range(n_fixed)))
        opt = gtsam.GncLMOptimizer(g, init, params)
        result = opt.optimize()
        weights = np.asarray(opt.getWeights())[n_fixed:]
        iterations = -1  # GncLMOptimizer does not report its iteration count
    else:
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(max_iterations)
        opt = gtsam.LevenbergMarquardtOptimizer(g, init, params)
        result = opt.optimize()
        iterations = int(opt.iterations())
    out = np.array([to_array(result.atPose2(X(k))) for k in range(len(poses))])
    return out, {"solver": cfg.robust_kernel, "factors": int(g.size()), "error_before": float(g.error(init)),
                 "error_after": float(g.error(result)), "iterations": iterations, "gnc_weights": weights.tolist()}


def closure_residuals(poses: np.ndarray, closures: list[Closure]) -> np.ndarray:
    """(M, 2) per closure: translation (m; of a slide closure across the paint only) and |yaw| (rad)
    disagreement of ``poses`` with it."""
    out = np.zeros((len(closures), 2))
    for i, c in enumerate(closures):
        est = between(poses[c.a], poses[c.b])  # b in a's frame, as c.relative
        d = est[:2] - c.relative[:2]
        out[i] = (abs(d @ np.asarray(c.across)) if c.slides else np.hypot(*d)), abs(between(est, c.relative)[2])
    return out
