"""Online factor-graph back end: iSAM2 over a sliding window, current pose + marginal after every update.

Three solvers behind one interface (config ``backend.online_solver``), measured against each other in
``eval/bench_backend.py``:

- ``fixed_lag``: ``gtsam.IncrementalFixedLagSmoother`` - iSAM2 that marginalises keys older than the
  window on every update (constrained ordering keeps them at the leaves). Constant state count, flat
  latency. The default.
- ``isam2_window``: plain ``gtsam.ISAM2`` with our own windowing: when the window has grown to twice its
  length, a new ISAM2 is started from the newest window-length of factors plus a Gaussian prior on its
  oldest key. For a chain with unary pose factors, marginalising everything older than key ``a`` leaves
  exactly a unary factor on ``X(a)`` = its *filtered* marginal (given data up to ``a`` only), which we
  stored when ``a`` was the newest key; the smoothed marginal would count the newer factors twice.
  Bounded state count, but a latency spike at every re-base.
- ``isam2_full``: plain ISAM2 over the whole run, no window (unbounded; the accuracy reference).

Memory over long runs: ISAM2 reuses the slots of marginalised factors (``findUnusedFactorSlots``;
otherwise its factor list grows by an empty slot per marginalised factor, ~0.2 kB a frame), and the
bookkeeping of :class:`~fgloc.backend.graph.GraphBackend` (frame records, key times, update latencies)
keeps only its newest :data:`HISTORY` entries, so an hour at 30 fps holds what a minute does.
"""
from __future__ import annotations

import logging
from collections import deque

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from ..config import BackendConfig
from ..geometry import compose, inverse
from .graph import LOOSE_SIGMA, GraphBackend, local_to_map_cov, pose2, solver_error, to_array

log = logging.getLogger(__name__)
HISTORY = 10_000  # frames / keys / updates of bookkeeping an online back end keeps (a window is far shorter)


def isam2_params(cfg: BackendConfig) -> gtsam.ISAM2Params:
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(cfg.relinearize_threshold)
    params.relinearizeSkip = cfg.relinearize_skip
    params.findUnusedFactorSlots = True  # a sliding window removes factors: reuse their slots (steady memory)
    return params


class Tail:
    """An append-only sequence that keeps only its newest ``keep`` items. ``len()`` and indices count
    every item ever appended (so key indices stay valid); indexing an item no longer kept raises."""

    def __init__(self, keep: int = HISTORY):
        self._items: deque = deque(maxlen=keep)
        self._n = 0

    def append(self, item) -> None:
        self._items.append(item)
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, i: int):
        j = i if i < 0 else i - (self._n - len(self._items))
        if not -len(self._items) <= j < len(self._items):
            raise IndexError(f"item {i} of {self._n} is no longer kept (the newest {len(self._items)} are)")
        return self._items[j]

    def __iter__(self):
        return iter(self._items)


class FixedLagSolver:
    """gtsam.IncrementalFixedLagSmoother with the window as its lag (seconds or key indices)."""

    def __init__(self, cfg: BackendConfig):
        self.smoother = gtsam.IncrementalFixedLagSmoother(cfg.window, isam2_params(cfg))

    def update(self, graph, values, stamps: dict[int, float], latest: int) -> tuple[gtsam.Pose2, np.ndarray]:
        self.smoother.update(graph, values, {X(k): s for k, s in stamps.items()})
        return self.smoother.calculateEstimatePose2(X(latest)), self.smoother.marginalCovariance(X(latest))

    @property
    def n_states(self) -> int:
        return self.smoother.calculateEstimate().size()


class WindowedIsam2Solver:
    """Plain ISAM2, re-based onto the newest ``window`` when it spans twice that (``window=inf``: never)."""

    def __init__(self, cfg: BackendConfig, window: float, anchor: int = 0):
        self.params = isam2_params(cfg)
        self.window = window
        self.isam = gtsam.ISAM2(self.params)
        self.stamps: dict[int, float] = {}
        self.owned: dict[int, list] = {}      # factors by the newest key they touch
        self.filtered: dict[int, tuple[gtsam.Pose2, np.ndarray]] = {}  # key -> (pose, tangent cov) as newest
        self.anchor = anchor                  # oldest key held (a restarted solver starts at a later one)
        self.rebases = 0

    def update(self, graph, values, stamps: dict[int, float], latest: int) -> tuple[gtsam.Pose2, np.ndarray]:
        self.stamps.update(stamps)
        if np.isfinite(self.window):
            for i in range(graph.size()):
                factor = graph.at(i)
                newest = max(gtsam.Symbol(key).index() for key in factor.keys())  # noqa: SIM118 (gtsam, not a dict)
                self.owned.setdefault(newest, []).append(factor)
        self.isam.update(graph, values)
        if self.stamps[latest] - self.stamps[self.anchor] > 2 * self.window:
            self._rebase(latest)
        pose, cov = self.isam.calculateEstimatePose2(X(latest)), self.isam.marginalCovariance(X(latest))
        if np.isfinite(self.window):
            self.filtered[latest] = (pose, cov)
        return pose, cov

    def _rebase(self, latest: int) -> None:
        start = self.stamps[latest] - self.window
        candidates = [k for k in self.filtered if k > self.anchor and self.stamps[k] >= start]
        if not candidates:  # no filtered marginal stored inside the window yet (estimate() not called)
            return
        anchor = min(candidates)
        estimate = self.isam.calculateEstimate()
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        pose, cov = self.filtered[anchor]
        graph.add(gtsam.PriorFactorPose2(X(anchor), pose, gtsam.noiseModel.Gaussian.Covariance(cov)))
        for k in range(anchor, latest + 1):
            values.insert(X(k), estimate.atPose2(X(k)))
            for factor in self.owned.get(k, []) if k > anchor else []:
                graph.add(factor)
        for store in (self.owned, self.filtered, self.stamps):
            for k in [k for k in store if k < anchor]:
                del store[k]
        self.owned.pop(anchor, None)
        self.isam = gtsam.ISAM2(self.params)
        self.isam.update(graph, values)
        self.anchor = anchor
        self.rebases += 1

    @property
    def n_states(self) -> int:
        return self.isam.calculateEstimate().size()


class OnlineGraph(GraphBackend):
    """iSAM2 sliding-window back end (the ``isam2`` back end): see the module doc for the solvers.

    ``estimate()`` returns the current pose with the map-frame marginal covariance of the current key
    (composed with the odometry since, for non-key frames); ``latency_stats()`` the update latency
    (of the newest ``history`` updates). Frame records and key times are kept for the newest
    ``history`` only (the batch back end keeps them all, for its smoothed trajectory).
    """

    def __init__(self, cfg: BackendConfig | None = None, history: int = HISTORY):
        super().__init__(cfg)
        self.frames, self.key_times = Tail(history), Tail(history)
        self.latency_ms, self.cpu_ms = deque(maxlen=history), deque(maxlen=history)
        if self.cfg.window_unit == "keys" and self.cfg.window < 2:
            raise ValueError(f"backend.window={self.cfg.window} keys: needs at least 2 so odometry has both ends")
        self.solver = self._new_solver(0)
        self.n_restarts = 0  # solver failures survived by starting over (restart)

    def _new_solver(self, first_key: int):
        kind = self.cfg.online_solver
        if kind == "fixed_lag":
            return FixedLagSolver(self.cfg)
        return WindowedIsam2Solver(self.cfg, self.cfg.window if kind == "isam2_window" else np.inf, first_key)

    @property
    def n_states(self) -> int:
        """Pose variables the solver currently holds (bounded by the window)."""
        return self.solver.n_states

    def _stamp(self, k: int) -> float:
        return float(k) if self.cfg.window_unit == "keys" else self.key_times[k]

    def _solve(self, graph, values, new_keys):
        latest = self.n_keys - 1
        try:
            pose, cov_local = self.solver.update(graph, values, {k: self._stamp(k) for k in new_keys}, latest)
        except RuntimeError as err:  # gtsam's IndeterminateLinearSystemException: a lost run's ill-posed window
            pose, cov_local = self._restart(latest, err)
        yaw = pose.theta()
        return to_array(pose), local_to_map_cov(cov_local, yaw)

    def _restart(self, latest: int, err: Exception) -> tuple[gtsam.Pose2, np.ndarray]:
        """A failed solver update leaves iSAM2 unusable (every later update fails the same way): start a new
        solver holding only the latest key, with a prior at the back end's prediction for it (the window's
        factors are dropped; the prediction already holds them up to the last good solve)."""
        self.n_restarts += 1
        log.warning("back end: the solver failed at key %d (%s); restarted from the prediction",
                    latest, solver_error(err))
        key_pose = compose(self._pred, inverse(self._offset))  # the prediction is the frame's: back to its key
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        # variances between the measurement floor and LOOSE_SIGMA, correlations dropped: the prediction's
        # own covariance may be what made the window ill-posed
        var = np.clip(np.nan_to_num(np.diag(self._pred_cov), nan=np.inf), self.factors.measurement_floor ** 2,
                      np.square(LOOSE_SIGMA))
        graph.add(self.factors.prior(latest, key_pose, np.diag(var)))
        values.insert(X(latest), pose2(key_pose))
        self.solver = self._new_solver(latest)
        return self.solver.update(graph, values, {latest: self._stamp(latest)}, latest)
