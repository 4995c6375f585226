"""The factor graph shared by the online (``isam.py``) and offline (``batch.py``) back ends.

The graph holds one Pose2 variable ``X(k)`` per key (every processed frame, or a keyframe, config
``backend.keyframes``) and these factors, all built here by :class:`Factors`:

- ``PriorFactorPose2(X(0))`` - the start prior (``add_prior``), Gaussian;
- ``BetweenFactorPose2(X(k-1), X(k))`` - the visual-odometry motion between consecutive keys, with
  the step covariances composed over the frames between two keys (Gaussian, sigma floors applied;
  by default each step's sideways motion is replaced by the no-side-slip arc's, ``nonholonomic_sigma``);
- ``BetweenFactorPose2(X(j), X(k))`` - optional wheel odometry (``add_wheel_odometry``), a second
  motion factor between keys, so VO and wheels are fused with their own covariances;
- ``PriorFactorPose2(X(k))`` - a particle-filter pose measurement with the cloud's covariance (so the
  along-track sigma is large where the cloud is elongated), floored and wrapped in a robust kernel
  (Cauchy or Huber on the whitened error). No factor when the cloud is multimodal, when the frame is
  not a key, or when the Mahalanobis gate against the prediction rejects it.

Double counting. The particle cloud at frame k is a posterior over everything the filter saw: the
odometry steps up to k (also in the between factors) and every lane mask up to k (also inside every
earlier pose factor). Fed as independent measurements, these posteriors make the graph over-confident
and let stale, correlated PF errors drown the odometry. Two remedies, chosen per call:

- decorrelate (``add_measurement(..., prior=(pose, cov))`` with the cloud's summary after predict and
  before the update): the factor is :func:`equivalent_measurement`, the information this frame's mask
  added (Λ_post - Λ_prior), exact for Gaussian clouds (a test with a Kalman "particle filter" recovers
  the optimal covariance). Clearly better on the synthetic stream of ``eval/bench_backend.py``; on the
  real particle filter a tie online (its inflated motion noise makes Λ_prior too small) and better in
  batch;
- inflate (the default when no prior is given): the posterior with its covariance times
  ``measurement_cov_scale`` (4; of 1/2/4/10, larger was better on both benchmarks) - a heuristic.

Feedback to the particle filter: ``estimate()`` gives the current pose with the marginal covariance of
the current key (composed with the odometry since it). Recentring the cloud on it every frame would
feed the PF's own information back into it (the same loop again), so use it only when the filter is
in trouble: multimodal, or its spread much larger than the graph's marginal.

Frames: gtsam's Pose2 noise and marginal covariances live in the tangent space at the pose (body
frame, x forward, y left, yaw); the interface uses map-frame covariances (and covariances of the
(x, y, yaw) parameters of an odometry delta, in the previous vehicle frame). For the first-order
retraction ``p ∘ Exp(ξ)`` the two differ by a rotation of the xy block by the pose's (delta's) yaw.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from ..config import BackendConfig
from ..geometry import compose_with_cov, rotate_cov, wrap_angle
from .odometry_only import floor_cov, kalman_fuse, mahalanobis2, pose_residual

LOOSE_SIGMA = np.array([10.0, 10.0, np.pi])  # the widest prior (m, m, rad): where a failed solve starts over from
POSE_COV_FLOOR = [1e-6, 1e-6, 1e-7]  # variances (m², m², rad²) under a PF cloud's covariance


def solver_error(err: Exception) -> str:
    """The first line of a gtsam exception's message (the rest is its advice text)."""
    return str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__


def pose2(p) -> gtsam.Pose2:
    return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))


def to_array(p: gtsam.Pose2) -> np.ndarray:
    return np.array([p.x(), p.y(), p.theta()])


def map_to_local_cov(cov_map, yaw) -> np.ndarray:
    """Map-frame pose covariance -> gtsam Pose2 tangent-space (body-frame) covariance."""
    return rotate_cov(cov_map, -yaw)


def local_to_map_cov(cov_local, yaw) -> np.ndarray:
    return rotate_cov(cov_local, yaw)


def equivalent_measurement(prior_pose, prior_cov, post_pose, post_cov, max_sigma_ratio: float = 10.0
                           ) -> tuple[np.ndarray, np.ndarray] | None:
    """The Gaussian pose measurement that turns the cloud before an update into the cloud after it.

    Information form, linearised at ``post_pose`` (map frame): Λ_z = Λ_post - Λ_prior and
    z = post + Λ_z⁻¹ (0 - Λ_prior (prior - post)). This is the information of *this frame's mask only*:
    the odometry and earlier masks the prior cloud already held are divided out, so nothing is counted
    twice. Directions where the update added (almost) no information - Λ_z's eigenvalues, in units of
    the posterior sigmas, below ``max_sigma_ratio⁻²`` or negative from particle noise - get that largest
    sigma instead. None when the update added no information at all (skipped or degenerate update).
    """
    post_pose = np.asarray(post_pose, float)
    post_cov = floor_cov(post_cov, POSE_COV_FLOOR)  # a collapsed cloud is not infinitely certain
    scale = np.sqrt(np.diag(post_cov))
    norm = np.outer(scale, scale)
    try:
        info_post = np.linalg.inv(post_cov / norm)      # in units of the posterior sigmas
        info_prior = np.linalg.inv(floor_cov(prior_cov, POSE_COV_FLOOR) / norm)
    except np.linalg.LinAlgError:
        return None
    lam, vec = np.linalg.eigh(info_post - info_prior)
    floor = max_sigma_ratio ** -2
    if lam.max() <= floor:
        return None
    info_z = vec @ np.diag(np.maximum(lam, floor)) @ vec.T
    d_prior = pose_residual(prior_pose, post_pose) / scale
    z = post_pose + scale * np.linalg.solve(info_z, -info_prior @ d_prior)
    z[2] = wrap_angle(z[2])
    return z, np.linalg.inv(info_z) * norm


def shift_sigmas(z, post_pose, post_cov) -> float:
    """How far a decorrelated factor's mean ``z`` lies from its cloud's (posterior) mean, in posterior
    sigmas (norm over x, y, yaw). The two cloud means carry Monte Carlo noise and z amplifies it by
    Λ_z⁻¹Λ_prior where the mask added little, so a large shift marks a factor made of noise."""
    scale = np.sqrt(np.diag(floor_cov(post_cov, POSE_COV_FLOOR)))
    return float(np.linalg.norm(pose_residual(z, post_pose) / scale))


class Factors:
    """Noise models and factor constructors from a :class:`BackendConfig`, one place for every factor."""

    def __init__(self, cfg: BackendConfig):
        self.cfg = cfg
        self.odometry_floor = np.array([cfg.odometry_floor_xy, cfg.odometry_floor_xy, cfg.odometry_floor_yaw])
        self.measurement_floor = np.array(
            [cfg.measurement_floor_xy, cfg.measurement_floor_xy, cfg.measurement_floor_yaw])
        self.fallback_cov = np.diag(np.square(
            [cfg.odometry_fallback_xy, cfg.odometry_fallback_xy, cfg.odometry_fallback_yaw]))
        mest = gtsam.noiseModel.mEstimator
        self.kernel = {"cauchy": lambda: mest.Cauchy.Create(cfg.robust_param),
                       "huber": lambda: mest.Huber.Create(cfg.robust_param),
                       "none": lambda: None}[cfg.robust_kernel]()

    def odometry_step(self, delta, cov) -> tuple[np.ndarray, np.ndarray]:
        """One VO step as the graph uses it: sigma floors applied (``cov=None``, a failed step: fallback
        sigmas). With ``nonholonomic_sigma`` set, the step's sideways component is replaced by the one of
        a circular arc (x tan(yaw/2): a car does not move sideways) with sigma ``nonholonomic_sigma`` per
        metre travelled, uncorrelated - the constraint a unicycle motion model imposes."""
        delta = np.asarray(delta, float).copy()
        if cov is None:
            return delta, self.fallback_cov.copy()
        cov = np.asarray(cov, float).copy()
        k = self.cfg.nonholonomic_sigma
        if k is not None:
            delta[1] = delta[0] * np.tan(delta[2] / 2)
            cov[1, :] = cov[:, 1] = 0.0
            cov[1, 1] = (k * abs(delta[0])) ** 2
        return delta, floor_cov(cov, self.odometry_floor)

    def measurement_cov(self, cov_map) -> np.ndarray:
        """A particle-cloud covariance as used in the graph: inflated, then floored (map frame)."""
        return floor_cov(self.cfg.measurement_cov_scale * np.asarray(cov_map, float), self.measurement_floor)

    def prior(self, k: int, pose, cov_map) -> gtsam.PriorFactorPose2:
        """Gaussian prior on ``X(k)``: the start pose, or a relocalisation (``add_prior`` at a later time)."""
        noise = gtsam.noiseModel.Gaussian.Covariance(map_to_local_cov(cov_map, pose[2]))
        return gtsam.PriorFactorPose2(X(k), pose2(pose), noise)

    def odometry(self, k0: int, k1: int, delta, cov) -> gtsam.BetweenFactorPose2:
        """Motion ``X(k0) -> X(k1)`` in X(k0)'s frame; ``cov`` (of the (x, y, yaw) parameters of ``delta``, in
        X(k0)'s frame) is already floored/composed and is turned into the tangent space at ``delta``."""
        noise = gtsam.noiseModel.Gaussian.Covariance(map_to_local_cov(cov, delta[2]))
        return gtsam.BetweenFactorPose2(X(k0), X(k1), pose2(delta), noise)

    def measurement(self, k: int, pose, cov_map, robust: bool = True) -> gtsam.PriorFactorPose2:
        """Particle-filter pose on ``X(k)``: ``cov_map`` as returned by :meth:`measurement_cov`."""
        noise = gtsam.noiseModel.Gaussian.Covariance(map_to_local_cov(cov_map, pose[2]))
        if robust and self.kernel is not None:
            noise = gtsam.noiseModel.Robust.Create(self.kernel, noise)
        return gtsam.PriorFactorPose2(X(k), pose2(pose), noise)


@dataclass
class FrameRecord:
    """Where a processed frame sits in the graph: its pose is ``X(key) ∘ offset``."""

    t: float
    key: int
    offset: np.ndarray      # (3,) relative to the key's pose, key frame
    offset_cov: np.ndarray  # (3, 3) covariance of the offset


@dataclass
class BackendStats:
    measurements: int = 0      # add_measurement calls
    factors: int = 0           # pose factors added
    multimodal: int = 0        # skipped: cloud multimodal
    not_key: int = 0           # skipped: frame not a key
    no_info: int = 0           # skipped: decorrelated update without information
    far: int = 0               # skipped: decorrelated factor more than decorrelate_max_shift from its cloud
    gated: int = 0             # skipped: Mahalanobis gate
    gate_forced: int = 0       # outside the gate, accepted without kernel after gate_reset_after rejections
    implausible: int = 0       # gated (counted in gated too) after gate_reset_after, but too far to force in
    failed_odometry: int = 0   # steps replaced by the constant-velocity fallback


class GraphBackend:
    """Graph bookkeeping shared by online and offline back ends; subclasses provide ``_solve``.

    Call order per frame: ``add_prior`` (first frame) or ``add_odometry`` (every later frame), then
    optionally ``add_measurement`` for the same ``t``, then ``estimate()``. New factors are queued and
    handed to the solver in one update when ``estimate()`` is called.
    """

    def __init__(self, cfg: BackendConfig | None = None):
        self.cfg = cfg or BackendConfig()
        self.factors = Factors(self.cfg)
        self.frames: list[FrameRecord] = []
        self.key_times: list[float] = []
        self.stats = BackendStats()
        self.latency_ms: list[float] = []  # wall time of each solver update
        self.cpu_ms: list[float] = []      # its thread CPU time (steadier on a shared machine)
        self._new_graph = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._new_keys: list[int] = []
        self._dirty = False  # factors or keys added since the last solve
        self._offset, self._offset_cov = np.zeros(3), np.zeros((3, 3))
        self._pred, self._pred_cov = None, None  # current frame, map frame
        self._last_delta = np.zeros(3)
        self._gated_in_row = 0   # consecutive gated measurements that agree with each other ...
        self._alt = None         # ... fused into this alternative (pose, cov), moved along by the odometry
        self.filter_lost = False  # the last measurement: consistently elsewhere, beyond gate_reset_max_sigmas
        self._wheel, self._wheel_cov, self._wheel_key = np.zeros(3), np.zeros((3, 3)), 0

    # ------------------------------------------------------------------ interface
    @property
    def n_keys(self) -> int:
        return len(self.key_times)

    @property
    def t(self) -> float | None:
        return self.frames[-1].t if self.frames else None

    @property
    def n_gated(self) -> int:
        """Measurements rejected by the Mahalanobis gate so far (as :class:`KalmanBackend` counts them)."""
        return self.stats.gated

    @property
    def n_far(self) -> int:
        """Decorrelated PF factors skipped so far as too far from their own cloud (``decorrelate_max_shift``)."""
        return self.stats.far

    def add_prior(self, t: float, pose, cov) -> None:
        """Prior on the pose at ``t`` (map frame). The first call starts the graph; a later call at a new
        time starts a new key linked to nothing but this prior (relocalisation)."""
        t, pose, cov = float(t), np.asarray(pose, float), np.asarray(cov, float)
        if self.t is None or t > self.t:
            self._new_key(t, pose)
            self._pred, self._pred_cov = pose.copy(), cov.copy()
        elif t < self.t:
            raise ValueError(f"prior at t={t} is older than the latest frame t={self.t}")
        elif not self._at_key:
            raise ValueError(f"prior at t={t} on a frame that is not a key")
        else:
            self._pred, self._pred_cov = kalman_fuse(self._pred, self._pred_cov, pose, cov)
        self._queue(self.factors.prior(self.n_keys - 1, pose, cov))

    def add_odometry(self, t: float, delta, cov) -> None:
        """Motion from the previous frame to the frame at ``t``, in the previous vehicle frame.

        ``cov=None`` marks a failed VO step: the last good step is repeated (constant velocity) with the
        fallback sigmas, so the chain stays connected.
        """
        t = float(t)
        if self.t is None:
            raise RuntimeError("add_prior must come before add_odometry")
        if t <= self.t:
            raise ValueError(f"odometry at t={t} does not follow the latest frame t={self.t}")
        if cov is None:
            self.stats.failed_odometry += 1
            delta = self._last_delta
        else:
            delta = np.asarray(delta, float)
            self._last_delta = delta.copy()
        delta, step_cov = self.factors.odometry_step(delta, cov)
        self._offset, self._offset_cov = compose_with_cov(self._offset, self._offset_cov, delta, step_cov)
        self._pred, self._pred_cov = compose_with_cov(self._pred, self._pred_cov, delta, step_cov)
        if self._alt is not None:
            self._alt = compose_with_cov(*self._alt, delta, step_cov)
        if self._is_key_due(t):
            k = self.n_keys - 1
            self._queue(self.factors.odometry(k, k + 1, self._offset, self._offset_cov))
            self._new_key(t, self._pred)
        else:
            self.frames.append(FrameRecord(t, self.n_keys - 1, self._offset.copy(), self._offset_cov.copy()))

    def add_measurement(self, t: float, pose, cov, multimodal: bool = False, robust: bool = True,
                        prior: tuple | None = None) -> bool:
        """Particle-filter pose at ``t`` (must be the latest frame) with its map-frame cloud covariance.

        ``prior=(pose, cov)``: the cloud's summary after predict and before this update; the factor is
        then the :func:`equivalent_measurement` of this frame's mask alone (decorrelated, so it is not
        inflated by ``measurement_cov_scale``). Without it the posterior itself is used, inflated. With
        ``keyframes: motion`` pass no prior: the masks of the skipped non-key frames would be lost.

        Returns True when a factor was added. Skipped (False): ``multimodal`` clouds, frames that are not
        keys (the next key's cloud contains this frame's mask anyway), updates without information,
        decorrelated factors more than ``decorrelate_max_shift`` posterior sigmas from their cloud, and
        measurements outside the Mahalanobis gate. When more than ``gate_reset_after`` gated measurements
        in a row also agree with each other (moved along by the odometry, same gate), the filter is
        consistently somewhere else and the graph is taken to be the one lost: measurements are then added
        without the robust kernel until one passes the gate again. A filter that jumps around never
        forces its way in, nor one further than ``gate_reset_max_sigmas`` from the prediction (a graph may be
        overconfident, not by a factor of hundreds: the PF relocalised onto a look-alike), which sets
        ``filter_lost`` until a measurement is added or comes from elsewhere.
        """
        t = float(t)
        self.stats.measurements += 1
        if self.t is None or abs(t - self.t) > 1e-9:
            raise ValueError(f"measurement at t={t} but the latest frame is t={self.t}")
        if multimodal:
            self.stats.multimodal += 1
            return False
        if not self._at_key:
            self.stats.not_key += 1
            return False
        if prior is not None:
            z = equivalent_measurement(prior[0], prior[1], pose, cov, self.cfg.decorrelate_max_sigma_ratio)
            if z is None:
                self.stats.no_info += 1
                return False
            far = self.cfg.decorrelate_max_shift
            if far is not None and shift_sigmas(z[0], pose, cov) > far:  # Monte Carlo noise, not a measurement
                self.stats.far += 1
                return False
            pose, meas_cov = z[0], floor_cov(z[1], self.factors.measurement_floor)
        else:
            pose, meas_cov = np.asarray(pose, float), self.factors.measurement_cov(cov)
        gate, self.filter_lost = self.cfg.gate_chi2, False
        m2 = mahalanobis2(pose, meas_cov, self._pred, self._pred_cov) if gate is not None else 0.0
        if gate is not None and m2 > gate:
            if self._alt is not None and mahalanobis2(pose, meas_cov, *self._alt) <= gate:
                self._gated_in_row += 1
                self._alt = kalman_fuse(*self._alt, pose, meas_cov)
            else:  # a new alternative: the filter is not (yet) consistently elsewhere
                self._gated_in_row, self._alt = 1, (pose.copy(), meas_cov.copy())
            if self._gated_in_row <= self.cfg.gate_reset_after:
                self.stats.gated += 1
                return False
            limit = self.cfg.gate_reset_max_sigmas
            if limit is not None and m2 > limit ** 2:  # further than the graph can be off: the PF is lost
                self.stats.gated += 1
                self.stats.implausible += 1
                self.filter_lost = True
                return False
            self.stats.gate_forced += 1  # until one passes the gate again: the graph is the one lost
            robust = False
        else:
            self._gated_in_row, self._alt = 0, None
        self._queue(self.factors.measurement(self.n_keys - 1, pose, meas_cov, robust))
        self._pred, self._pred_cov = kalman_fuse(self._pred, self._pred_cov, pose, meas_cov)
        self.stats.factors += 1
        return True

    def add_wheel_odometry(self, t: float, delta, cov) -> bool:
        """Wheel-odometry motion since the previous call (or the start), ending at the latest frame ``t``
        (call it after ``add_odometry`` for that frame), vehicle frame, e.g. from :func:`wheel_delta`.

        Accumulated and added as a second ``BetweenFactorPose2`` from the last key that got one to the
        current key, whenever the current frame is a key. Returns True when a factor was added.
        """
        t = float(t)
        if self.t is None or abs(t - self.t) > 1e-9:
            raise ValueError(f"wheel odometry at t={t} but the latest frame is t={self.t}")
        step_cov = floor_cov(cov, self.factors.odometry_floor)
        self._wheel, self._wheel_cov = compose_with_cov(self._wheel, self._wheel_cov, delta, step_cov)
        k = self.n_keys - 1
        if not self._at_key or k == self._wheel_key:
            return False
        self._queue(self.factors.odometry(self._wheel_key, k, self._wheel, self._wheel_cov))
        self._wheel, self._wheel_cov, self._wheel_key = np.zeros(3), np.zeros((3, 3)), k
        return True

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """Pose at the latest frame and its map-frame covariance (marginal of the latest key, composed
        with the odometry since that key). Runs the solver on the factors queued since the last call."""
        if self.t is None:
            raise RuntimeError("no estimate before add_prior")
        if self._dirty:
            start, cpu = time.perf_counter(), time.thread_time()
            key_pose, key_cov = self._solve(self._new_graph, self._new_values, self._new_keys)
            self.latency_ms.append(1e3 * (time.perf_counter() - start))
            self.cpu_ms.append(1e3 * (time.thread_time() - cpu))
            self._new_graph, self._new_values, self._new_keys = gtsam.NonlinearFactorGraph(), gtsam.Values(), []
            self._dirty = False
            self._pred, self._pred_cov = compose_with_cov(key_pose, key_cov, self._offset, self._offset_cov)
        return self._pred.copy(), self._pred_cov.copy()

    def latency_stats(self) -> dict[str, float]:
        """Solver update latency over the run: mean, p99 and worst wall time, and mean / worst CPU time, ms."""
        lat = np.asarray(self.latency_ms) if self.latency_ms else np.zeros(1)
        cpu = np.asarray(self.cpu_ms) if self.cpu_ms else np.zeros(1)
        return {"updates": len(self.latency_ms), "mean_ms": float(lat.mean()),
                "p99_ms": float(np.percentile(lat, 99)), "max_ms": float(lat.max()),
                "cpu_mean_ms": float(cpu.mean()), "cpu_max_ms": float(cpu.max())}

    # ------------------------------------------------------------------ internals
    def _solve(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
               new_keys: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """Take the new factors/values; return the latest key's pose and map-frame marginal covariance."""
        raise NotImplementedError

    def _queue(self, factor) -> None:
        self._new_graph.add(factor)
        self._dirty = True

    @property
    def _at_key(self) -> bool:
        return self.key_times[-1] == self.frames[-1].t

    def _new_key(self, t: float, guess) -> None:
        k = self.n_keys
        self.key_times.append(t)
        self._new_values.insert(X(k), pose2(guess))
        self._new_keys.append(k)
        self._dirty = True
        self._offset, self._offset_cov = np.zeros(3), np.zeros((3, 3))
        self.frames.append(FrameRecord(t, k, np.zeros(3), np.zeros((3, 3))))

    def _is_key_due(self, t: float) -> bool:
        if self.cfg.keyframes == "every":
            return True
        cfg = self.cfg
        return bool(np.hypot(*self._offset[:2]) >= cfg.keyframe_distance or abs(self._offset[2]) >= cfg.keyframe_yaw
                    or t - self.key_times[-1] >= cfg.keyframe_max_dt)
