"""The Localizer: the library's public entry point (what a car's own software embeds).

Build it from a config, a camera and a map; pass it each frame with its time; get the pose with its
covariance back. One step per line, each stage an object made once from the config::

    loc = Localizer(load_config("configs/default.yaml"), read_camera("camera.yaml"), read_map("maps/x"),
                    start_pose=[x, y, yaw], start_sigma=[0.5, 0.5, 0.1])
    est = loc.process(frame, t)      # est.pose (x, y, yaw), est.cov (3x3), map frame
"""
from __future__ import annotations

import re
import time
from collections import defaultdict, deque
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import cv2
import numpy as np

from .autocalib import PitchMonitor
from .bev import BevGrid, BevWarper
from .config import PipelineConfig
from .faults import FrameMonitor
from .formats.camera import CameraModel
from .formats.maps import LaneMap
from .geometry import between, compose_with_cov
from .lanes import LaneDetector
from .odometry import OdometryStep, VisualOdometry
from .pf import ParticleFilter, PfEstimate
from .stamps import CaptureClock

DEFAULT_START_SIGMA = (0.5, 0.5, 0.1)  # m, m, rad: where neither the recording nor the caller gives one


def make_backend(cfg: PipelineConfig, kind: str | None = None):
    """The fusion back end named by ``kind`` (default ``cfg.backend.kind``)."""
    kind = kind or cfg.backend.kind
    if kind == "isam2":
        from .backend.isam import OnlineGraph
        return OnlineGraph(cfg.backend)
    if kind == "kalman":
        from .backend.kalman import KalmanBackend
        return KalmanBackend(cfg.kalman)
    if kind == "odometry":
        from .backend.odometry_only import OdometryOnly
        return OdometryOnly(cfg.backend)
    raise ValueError(f"unknown back end {kind!r}: choose isam2, kalman or odometry")


def event_kind(event: str) -> str:
    """An event's kind: its leading words, up to the first figure or sign ("camera pitch off by", "blurred")."""
    return re.match(r"[A-Za-z ]*", event).group().strip()


@dataclass
class PoseEstimate:
    """What the localizer says about one frame (map frame)."""

    t: float
    pose: np.ndarray                 # (3,) x, y, yaw
    cov: np.ndarray                  # (3, 3)
    pf: PfEstimate | None = None     # the measurement front end's own estimate
    odometry: OdometryStep | None = None
    events: list[str] = field(default_factory=list)  # what happened this frame (faults, skips)
    dropped: bool = False            # the frame was not used (its time does not advance): nothing to write


class Health(NamedTuple):
    """Counters whose change from one frame to the next is a Localizer event."""
    challenges: int   # PF searches along the routes started (paint matched the map badly)
    recoveries: int   # those searches adopted (the PF relocalised)
    gated: int        # PF poses the back end's gate refused
    restarts: int     # back-end solver restarts (an ill-posed window)
    far: int          # decorrelated PF factors the back end skipped as too far from their cloud
    filter_lost: bool  # the back end takes the PF to be lost (consistently where the graph cannot be)


class StageTimer:
    """Per-stage wall time (s) of the last ``keep`` frames, for ``fgloc bench`` (bounded: a car runs for hours)."""

    def __init__(self, keep: int = 10_000):
        self.samples: dict[str, deque[float]] = defaultdict(lambda: deque(maxlen=keep))
        self._t = 0.0

    def start(self) -> None:
        self._t = time.perf_counter()

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.samples[stage].append(now - self._t)
        self._t = now

    def mean_ms(self) -> dict[str, float]:
        return {k: 1e3 * float(np.mean(v)) for k, v in self.samples.items()}


class MotionFallback:
    """The motion handed on for each frame when VO fails or a frame gap appears.

    A failed step becomes a constant-velocity guess over the frame's own dt (last good VO velocity),
    with sigmas growing with the distance guessed. VO measures its next good step from the last good
    frame, across the failed ones; that step then replaces the guesses: the motion handed on is the
    difference between it and the guesses already handed on (so nothing is counted twice, and a gap is
    bridged by real measurement whenever VO can).
    """

    def __init__(self, floor_xy: float, floor_yaw: float, rel_sigma: tuple[float, float, float] = (0.3, 0.15, 0.3),
                 curvature: float = 0.0, window: float = 0.0):
        self.floor = np.array([floor_xy, floor_xy, floor_yaw])
        self.rel = np.asarray(rel_sigma, float)   # std per unit of guessed motion (forward, left, yaw)
        self.curvature = float(curvature)         # std of the path's curvature over a guess, 1/m
        self.window = float(window)               # s of good steps the velocity averages (0: the last one)
        self.velocity = np.zeros(3)               # recent good VO motion per second, vehicle frame
        self._good: list[tuple[float, np.ndarray, float]] = []  # (t, delta, dt) of the good steps in the window
        self.pending: list[tuple[float, np.ndarray, np.ndarray]] = []  # guesses since the last good step
        self.t: float | None = None               # time of the previous frame

    def step(self, t: float, step: OdometryStep | None, guess: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The motion since the previous frame and its covariance: the VO step (less the guesses it now
        spans), or for a failed step ``guess`` (delta, cov) when given, else the constant-velocity guess."""
        dt = 0.0 if self.t is None else t - self.t
        self.t = t
        if step is not None and step.ok:
            t_ref = t - step.dt                   # the frame VO measured from
            acc, acc_cov = np.zeros(3), np.zeros((3, 3))
            for tg, g, gcov in self.pending:
                if tg > t_ref + 1e-6:             # guesses inside the span VO has now measured
                    acc, acc_cov = compose_with_cov(acc, acc_cov, g, gcov)
            self.pending = []
            self._good = [g for g in self._good if g[0] > t - self.window] + [(t, step.delta, step.dt)]
            self.velocity = (sum(g[1] for g in self._good) / max(sum(g[2] for g in self._good), 1e-6))
            if not np.any(acc):
                return step.delta, step.cov
            return between(acc, step.delta), step.cov + acc_cov
        if guess is not None:
            guess, cov = np.asarray(guess[0], float), np.asarray(guess[1], float)
        else:
            guess = self.velocity * dt
            d = abs(guess[0])                     # a turn begun in the guess: heading k d, sideways k d^2 / 2
            sigma = self.floor + self.rel * np.abs([d, d, guess[2]]) + self.curvature * np.array([0.0, d * d / 2, d])
            cov = np.diag(sigma ** 2)
        self.pending.append((t, guess, cov))
        return guess, cov


class Localizer:
    """The online pipeline. ``record_batch=True`` also feeds every factor into an offline
    :class:`~fgloc.backend.batch.BatchGraph` (``self.batch``) for smoothing after the run."""

    def __init__(self, config: PipelineConfig, camera: CameraModel, lane_map: LaneMap, start_pose,
                 start_sigma=None, backend: str | None = None, seed: int | None = None, record_batch: bool = False):
        self.config = config
        self.grid = BevGrid.from_config(config.bev)
        self.warper = BevWarper(camera, self.grid)
        self.lanes = LaneDetector(config.lanes)
        self._paint_classes = [c.colours for c in config.pf.paint_classes or []]  # lane colours per PF paint class
        self.vo = VisualOdometry(config.odometry, self.grid, camera)
        self.pf = ParticleFilter(config.pf, lane_map, self.grid, seed=config.pf.seed if seed is None else seed,
                                 valid=self.warper.valid)
        self.backend_kind = backend or config.backend.kind
        self.backend = make_backend(config, self.backend_kind)
        self.batch = None
        if record_batch:
            from .backend.batch import BatchGraph
            self.batch = BatchGraph(config.backend)
        sigma = np.asarray(start_sigma if start_sigma is not None else DEFAULT_START_SIGMA, float)
        self.pf.init(np.asarray(start_pose, float), sigma)
        self._start = (np.asarray(start_pose, float), np.diag(sigma ** 2))
        self._started = False
        self._last: PoseEstimate | None = None
        self.monitor = FrameMonitor(detect_occluders=config.monitor.detect_occluders)  # gaps, bad/occluded frames
        self.clock = CaptureClock.from_config(config.monitor)  # stale frames after a stall: their capture time
        self._stamp: float | None = None  # the previous frame's stamp as given
        o = config.odometry  # a camera pitch that jumped (a bump): the BEV is rebuilt
        self.pitch = (PitchMonitor(o.pitch_monitor_window, o.pitch_monitor_deg, o.pitch_monitor_z,
                                   o.pitch_monitor_persist_s) if o.pitch_monitor else None)
        self._graph = self.backend_kind == "isam2"  # takes decorrelated PF factors (prior=...)
        self._pf_fused = True  # every PF update so far reached the back ends (the start cloud is their prior)
        b = config.backend
        self._motion = MotionFallback(b.odometry_fallback_xy, b.odometry_fallback_yaw,
                                      curvature=b.odometry_fallback_curvature, window=b.odometry_fallback_window)
        self._pf_t: float | None = None  # when the particles were last moved
        self._seen_t: float | None = None  # time of the last usable image
        # the map's own error: reported, never fused (it does not average out)
        self.map_cov = np.diag([b.map_sigma_xy ** 2, b.map_sigma_xy ** 2, b.map_sigma_yaw ** 2])
        self.timer = StageTimer()
        self._gated_run = 0  # consecutive PF poses the back end's gate refused
        self._no_paint_t, self._no_paint_logged = None, False  # first frame of a run without paint

    def _backends(self):
        return (self.backend,) if self.batch is None else (self.backend, self.batch)

    def process(self, frame: np.ndarray, t: float) -> PoseEstimate:
        """Localise one frame (BGR or grayscale, as the camera gives it) stamped ``t`` (s). The estimate's
        ``t`` is when the frame was taken: ``t`` itself unless the capture clock re-timed a stale frame."""
        if self._stamp is not None and t <= self._stamp:                        # a live stream's bad stamp
            events = [f"timestamp {t} does not advance: frame dropped"]
            if self._last is None:
                return PoseEstimate(t, *self._start, events=events, dropped=True)
            return replace(self._last, events=events, dropped=True)
        self.timer.start()
        self._stamp, clock_events = t, []
        if self.clock is not None and frame is not None and frame.size:
            capture = self.clock.update(frame, t)                               # stale after a stall?
            t, clock_events = capture.t, [capture.event] if capture.event else []
        check = self.monitor.check(frame, t)                                    # frame and time faults
        if not self._started and not check.use_image:                           # nothing to start from
            return PoseEstimate(t, *self._start, events=list(check.events), dropped=True)
        if not check.use_image:                                                 # blind: motion guess only
            return self._blind(t, clock_events + list(check.events))
        if (self.config.odometry.restart_after_gap and self._seen_t is not None
                and t - self._seen_t >= self.config.pf.gap_min_s):
            self.vo.reset()                                                     # after a gap: a new VO chain
        self._seen_t = t
        bev = self.warper.warp(frame)                                           # undistort + warp to BEV
        self.timer.lap("bev")
        if self._paint_classes:                                                 # lane paint, by class
            mask, class_masks = self.lanes.class_masks(bev, self.warper.valid, self._paint_classes)
        else:                                                                   # lane paint
            mask, class_masks = self.lanes.mask(bev, self.warper.valid), None
        self.timer.lap("lanes")
        gray = bev if bev.ndim == 2 else cv2.cvtColor(bev, cv2.COLOR_BGR2GRAY)
        occluder = None if check.occluded is None else self.vo.keep_out(self.warper.warp(check.occluded.view(np.uint8)))
        step = self.vo.step(gray, t, self.warper.valid, occluder)               # visual odometry step
        events = clock_events + list(check.events) + self._check_pitch(step)
        self.timer.lap("vo")
        if not self._started:                                                   # first frame: start prior
            for b in self._backends():
                b.add_prior(t, *self._start)
            self._started = True
            self._motion.t = self._pf_t = t
        else:
            self._move(t, step)                                                 # VO step, or a guess
        self.timer.lap("predict")
        prior = self.pf.estimate()                                              # cloud before this mask
        health = self._health()
        pf_est = (self.pf.update(mask, self.warper.valid, class_masks) if occluder is None  # weights, resampling
                  else prior)
        self.timer.lap("pf")
        if pf_est.updated and pf_est.settled and not pf_est.multimodal:         # PF cloud -> pose factor
            # After updates that were not fused (an unsettled or split cloud: a start, a blind spell) the
            # prior cloud holds masks the back ends never got; dividing them out would remove information
            # they do not have, so the first fused update after them is the (inflated) posterior itself.
            for b in self._backends():
                if (b is self.backend and not self._graph) or not self._pf_fused:
                    b.add_measurement(t, pf_est.pose, pf_est.cov)
                else:
                    b.add_measurement(t, pf_est.pose, pf_est.cov, prior=(prior.pose, prior.cov))
            self._pf_fused = True
        elif pf_est.updated:
            self._pf_fused = False
        pose, cov = self.backend.estimate()                                     # fused estimate
        if self._pf_in_trouble(pf_est, cov):
            self.pf.recenter(pose, cov)                                         # graph pulls the PF back
        no_paint = occluder is None and not pf_est.updated
        events += self._health_events(t, health, pf_est, no_paint)             # map / mask disagreements
        self.timer.lap("backend")
        self._last = PoseEstimate(t, pose, cov + self.map_cov, pf_est, step, events)
        return self._last

    def _health(self) -> Health:
        """Counters whose change this frame is an event."""
        return Health(self.pf.n_challenges, self.pf.n_recoveries, getattr(self.backend, "n_gated", 0),
                      getattr(self.backend, "n_restarts", 0), getattr(self.backend, "n_far", 0),
                      getattr(self.backend, "filter_lost", False))

    def _health_events(self, t: float, before: Health, pf_est: PfEstimate, no_paint: bool) -> list[str]:
        """What the measurement side says this frame about the map: no paint in view for a while, the
        paint has matched the map badly for a while (a wrong or missing stretch of map, or a wrong lane
        mask), the PF relocalised, the back end refused the PF's pose as inconsistent with the odometry, or its
        solver failed and started over."""
        now = self._health()
        events = []
        if not no_paint:                                         # paint seen (or an occluded frame)
            if self._no_paint_t is not None and self._no_paint_logged:
                events.append(f"lane paint back after {t - self._no_paint_t:.1f} s without")
            self._no_paint_t, self._no_paint_logged = None, False
        elif self._no_paint_t is None:
            self._no_paint_t = t
        elif not self._no_paint_logged and t - self._no_paint_t >= self.config.monitor.no_paint_s:
            events.append(f"no lane paint seen for {t - self._no_paint_t:.1f} s: the particles coast on odometry")
            self._no_paint_logged = True
        if now.challenges > before.challenges:
            events.append(f"lane paint matched the map badly for {self.config.pf.recovery_patience} updates "
                          f"(best score {pf_est.best_score:.2f}, usual {self.pf.score_reference:.2f}): map or lane "
                          "mask wrong here? searching along the routes")
        if now.restarts > before.restarts:
            events.append("back end: the solver failed on an ill-posed window; restarted from its prediction "
                          "(the window's factors dropped)")
        if now.recoveries > before.recoveries:
            events.append("particle filter relocalised: the search along the routes matched better")
        if now.filter_lost and not before.filter_lost:
            events.append(f"PF consistently {np.hypot(*(pf_est.pose[:2] - self.backend.estimate()[0][:2])):.1f} m "
                          "from the back end's estimate, further than its uncertainty allows "
                          "(backend.gate_reset_max_sigmas): the PF is taken to be lost and pulled back")
        if now.gated > before.gated:
            self._gated_run += 1
            if self._gated_run % self.config.monitor.gated_run == 0:
                events.append(f"PF pose disagreed with the odometry {self._gated_run} times in a row (outside the "
                              "back end's gate, not fused): map or lane mask wrong here?")
        elif pf_est.updated and pf_est.settled and not pf_est.multimodal and now.far == before.far:
            self._gated_run = 0  # a PF pose was fused again (one skipped as too far neither breaks nor adds)
        return events

    def _check_pitch(self, step: OdometryStep | None) -> list[str]:
        """Rebuild the BEV (and restart VO on it) when the camera's pitch has jumped; its event, if any."""
        dpitch = None if self.pitch is None else self.pitch.update(step)
        if dpitch is None:
            return []
        cam = self.warper.camera
        cam = cam.with_extrinsics(pitch=cam.extrinsics.pitch + dpitch)
        self.warper = BevWarper(cam, self.grid)
        self.vo = VisualOdometry(self.config.odometry, self.grid, cam)
        return [(f"camera pitch off by {np.degrees(dpitch):+.2f} deg: BEV rebuilt with pitch "
                 f"{np.degrees(cam.extrinsics.pitch):.2f} deg")]

    def _blind(self, t: float, events: list[str]) -> PoseEstimate:
        """An unusable image: no VO step and no PF update; the motion guess moves every back end (so the
        reported covariance grows while blind) and, for up to ``pf.gap_min_s``, the particles (as for a
        failed VO step). A longer blind spell is a gap, as dropped frames are: the particles wait, to
        bridge it along the map's routes at the next usable frame, and VO restarts there (a guess per
        frame would spread the cloud frame by frame, across lanes; VO cannot bridge that far)."""
        self._move(t, None, particles=t - self._seen_t < self.config.pf.gap_min_s)
        pose, cov = self.backend.estimate()
        self._last = PoseEstimate(t, pose, cov + self.map_cov, None, None, events)
        return self._last

    def _move(self, t: float, step: OdometryStep | None, particles: bool = True) -> None:
        """Move the back ends and (``particles``) the particles by the VO step, or by the motion guess
        when it failed. A gap since the particles last moved (at least ``pf.gap_min_s``: dropped frames,
        a blind spell) the particle filter bridges itself, along the map's routes."""
        t_prev = self._pf_t
        ok = step is not None and step.ok
        gap = particles and not ok and t - t_prev >= self.config.pf.gap_min_s
        route = self._bridge(t, t_prev) if gap else None                      # the PF bridges a gap first
        delta, delta_cov = self._motion.step(t, step, guess=route)
        for b in self._backends():
            b.add_odometry(t, delta, delta_cov)
        if not particles:
            return
        self._pf_t = t
        if not gap:
            self.pf.predict(delta, delta_cov, dt=step.dt if ok else t - t_prev)

    def _bridge(self, t: float, t_prev: float):
        """Bridge a gap in the particle filter (along the map's routes). With ``pf.route`` (the one route the
        vehicle drives) the cloud's motion over it is the back ends' guess too, with the bridge's sigmas: it
        follows the road's curve where the constant-velocity guess goes straight. Returns that (delta, cov),
        or None: no route given, no bridge (no speed yet), the back ends' last frame not the PF's (a blind
        spell they dead-reckoned frame by frame), or a split cloud."""
        before = self.pf.estimate() if self.config.pf.route is not None else None
        n_gaps = self.pf.n_gaps
        self.pf.predict(np.zeros(3), None, dt=t - t_prev)
        if before is None or self.pf.n_gaps == n_gaps or self._motion.t != t_prev or before.multimodal:
            return None
        after = self.pf.estimate()
        if after.multimodal:
            return None
        delta = between(before.pose, after.pose)
        return delta, np.diag(self.pf.gap_sigmas(delta[0]) ** 2)

    def _pf_in_trouble(self, pf_est: PfEstimate, cov: np.ndarray) -> bool:
        """Feed the back end's estimate back only when the cloud is multimodal, much wider than the
        back end's marginal, or taken by the back end to be lost: recentring every frame would feed the
        PF's own information back into it."""
        if self.config.pf.recenter_fraction <= 0:
            return False
        wide = np.trace(pf_est.cov[:2, :2]) > 4.0 * np.trace(cov[:2, :2]) + 0.01
        return bool(pf_est.multimodal or wide or getattr(self.backend, "filter_lost", False))
