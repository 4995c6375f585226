"""Offline factor-graph back end: the whole recording as one graph, Levenberg-Marquardt, marginals.

Fed with exactly the calls the online back end gets (``add_prior`` / ``add_odometry`` /
``add_measurement``), so it holds the same factors (``graph.Factors``); nothing is optimised until
:meth:`BatchGraph.smooth`. Initial values come from the gated, Kalman-fused prediction the shared
bookkeeping keeps anyway (dead reckoning alone would start LM metres away, where the robust kernel
would switch the pose factors off). That prediction also drives the gate, so a measurement near the gate
edge can be accepted here and rejected online (where the solver's estimate is the prediction) or the
other way round; every other factor is identical. A graph the factors leave indeterminate (a lost run: a
step with no information cuts the chain) is solved again with a loose prior (``LOOSE_SIGMA``) on every key at
its initial value, so the parts the factors do not fix stay where the online run put them.
"""
from __future__ import annotations

import logging

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X
from tqdm import tqdm

from ..formats.trajectory import Trajectory
from ..geometry import compose_with_cov
from .graph import LOOSE_SIGMA, GraphBackend, local_to_map_cov, solver_error, to_array

log = logging.getLogger(__name__)


class BatchGraph(GraphBackend):
    """All factors of a run in one graph; :meth:`smooth` gives every frame's pose with covariance."""

    def __init__(self, cfg=None):
        super().__init__(cfg)
        self.graph = gtsam.NonlinearFactorGraph()
        self.initial = gtsam.Values()
        self.result: gtsam.Values | None = None
        self.marginals: gtsam.Marginals | None = None
        self.regularised = False  # the last optimize needed the loose priors (indeterminate graph)

    def _queue(self, factor) -> None:
        self.graph.add(factor)
        self.result = None
        self._dirty = True

    def _new_key(self, t, guess) -> None:
        super()._new_key(t, guess)
        self.initial.insert(X(self.n_keys - 1), self._new_values.atPose2(X(self.n_keys - 1)))
        self.result = None

    def _solve(self, graph, values, new_keys):
        self.optimize()
        k = self.n_keys - 1
        pose = self.result.atPose2(X(k))
        return to_array(pose), local_to_map_cov(self.marginals.marginalCovariance(X(k)), pose.theta())

    def optimize(self) -> gtsam.Values:
        """Levenberg-Marquardt over the whole graph (cached until a factor is added)."""
        if self.result is None:
            try:
                self.result, self.marginals = self._optimize(self.graph)
                self.regularised = False
            except RuntimeError as err:  # gtsam's IndeterminateLinearSystemException
                log.warning("smoother: the graph is indeterminate (%s); solved again with a loose prior on "
                            "every key", solver_error(err))
                graph, loose = self.graph.clone(), np.diag(np.square(LOOSE_SIGMA))
                for k in range(self.n_keys):
                    graph.add(self.factors.prior(k, to_array(self.initial.atPose2(X(k))), loose))
                self.result, self.marginals = self._optimize(graph)
                self.regularised = True
        return self.result

    def _optimize(self, graph) -> tuple[gtsam.Values, gtsam.Marginals]:
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(self.cfg.batch_max_iterations)
        result = gtsam.LevenbergMarquardtOptimizer(graph, self.initial, params).optimize()
        return result, gtsam.Marginals(graph, result)

    def key_estimates(self, progress: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Optimised pose (K, 3) and map-frame marginal covariance (K, 3, 3) of every key."""
        self.optimize()
        poses, covs = np.zeros((self.n_keys, 3)), np.zeros((self.n_keys, 3, 3))
        for k in tqdm(range(self.n_keys), desc="marginals", disable=not progress, unit="key"):
            poses[k] = to_array(self.result.atPose2(X(k)))
            covs[k] = local_to_map_cov(self.marginals.marginalCovariance(X(k)), poses[k, 2])
        return poses, covs

    def smooth(self, progress: bool = False) -> Trajectory:
        """The smoothed trajectory at every processed frame (non-key frames: key ∘ odometry offset)."""
        if not self.frames:
            raise RuntimeError("nothing to smooth: no add_prior yet")
        key_poses, key_covs = self.key_estimates(progress)
        poses, covs = np.zeros((len(self.frames), 3)), np.zeros((len(self.frames), 3, 3))
        for i, f in enumerate(self.frames):
            poses[i], covs[i] = compose_with_cov(key_poses[f.key], key_covs[f.key], f.offset, f.offset_cov)
        return Trajectory(np.array([f.t for f in self.frames]), poses, covs)
