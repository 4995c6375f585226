"""PF + Kalman over a recording's per-frame lane masks and VO steps (the paper's localizer, offline).

The lead's ``Localizer`` composes the same calls frame by frame; this loop exists so that the front end
and the Kalman baseline can be scored on their own (``eval/bench_pf.py``).
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from ..backend.kalman import KalmanBackend
from ..bev import BevGrid
from ..config import KalmanConfig, ParticleConfig
from ..formats.maps import LaneMap
from .filter import ParticleFilter, PfEstimate


@dataclass
class PfKalmanResult:
    t: np.ndarray            # (n,) s
    poses: np.ndarray        # (n, 3) fused (Kalman) poses, map frame
    covs: np.ndarray         # (n, 3, 3)
    pf_poses: np.ndarray     # (n, 3) particle-filter estimates
    pf: list[PfEstimate]
    n_recoveries: int        # times the particle filter relocalised along the track
    n_gaps: int = 0          # gaps (dropped frames) the particle filter bridged along the routes


def run_pf_kalman(times: Iterable[float], masks: Iterable[np.ndarray], steps: Iterable, lane_map: LaneMap,
                  grid: BevGrid, start_pose, start_sigma, valid: np.ndarray | None = None,
                  pf_cfg: ParticleConfig | None = None, kf_cfg: KalmanConfig | None = None, seed: int = 0,
                  progress: bool = True) -> PfKalmanResult:
    """Per frame k: ``steps[k]`` (an ``OdometryStep`` or None for the first frame) predicts the particles
    and feeds the Kalman filter; ``masks[k]`` (BEV uint8) updates the particles; the PF estimate, unless
    the update was skipped or the cloud is multimodal, is the Kalman measurement."""
    pf_cfg = pf_cfg or ParticleConfig()
    pf = ParticleFilter(pf_cfg, lane_map, grid, seed=seed, valid=valid)
    kf = KalmanBackend(kf_cfg)
    start_pose = np.asarray(start_pose, float)
    start_cov = np.diag(np.square(np.asarray(start_sigma, float)))
    pf.init(start_pose, start_sigma)
    ts, poses, covs, pfp, ests = [], [], [], [], []
    t_prev = None  # time of the previous frame
    for k, (t, mask, step) in enumerate(tqdm(zip(times, masks, steps), disable=not progress, desc="pf+kalman")):
        if k == 0:
            kf.add_prior(t, start_pose, start_cov)
        elif step is not None and step.ok:
            pf.predict(step.delta, step.cov, dt=step.dt)
            kf.add_odometry(t, step.delta, step.cov)
        else:
            pf.predict(np.zeros(3), None, dt=t - t_prev)  # dt: a long one (dropped frames) is a gap
            kf.add_odometry(t, np.zeros(3), None)
        est = pf.update(mask, valid)
        if est.updated and not est.multimodal:
            kf.add_measurement(t, est.pose, est.cov + np.diag([1e-4, 1e-4, 1e-5]))  # floor: the cloud's
            # spread underestimates a map error of a few cm
        p, c = kf.estimate()
        t_prev = t
        ts.append(t), poses.append(p), covs.append(c), pfp.append(est.pose), ests.append(est)
    return PfKalmanResult(np.array(ts), np.array(poses), np.array(covs), np.array(pfp), ests, pf.n_recoveries,
                          pf.n_gaps)
