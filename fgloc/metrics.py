"""Trajectory metrics: small pure functions on planar poses ``(x, y, yaw)`` in the map frame.

Units: metres, radians and seconds in every array; the summary dict reports headings in degrees.

- :func:`associate` pairs every estimate with the ground truth (GT) interpolated at its timestamp.
- :func:`ate` absolute trajectory error, unaligned (map-frame localisation must not hide a bias) or
  after a rigid SE(2) Umeyama alignment (:func:`align_se2`, for odometry).
- :func:`rpe` relative pose error over travelled distance, KITTI style (% and deg/100 m).
- :func:`vehicle_frame_errors` the split evo lacks: error in the GT's vehicle frame as longitudinal
  (+ = estimate ahead), lateral (+ = estimate to the left) and heading (+ = estimate turned left).
- :func:`straight_mask` / :func:`straight_mask_from_map` straight segments from GT or map curvature.
- :func:`consistency` fraction of frames inside the reported 2-sigma bounds, and NEES.
- :func:`summarize` / :func:`evaluate` everything above in one JSON-able dict; :func:`format_markdown`
  renders it as tables, :func:`flatten` as one row of a results table.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from statistics import NormalDist
from typing import Literal

import numpy as np

from .formats.maps import LaneMap
from .formats.trajectory import Trajectory
from .geometry import between, compose, rotate_cov, wrap_angle

DEFAULT_RPE_LENGTHS = (5.0, 10.0, 20.0, 50.0)  # metres; kart laps are ~50-150 m, KITTI uses 100..800
TWO_SIGMA_P = math.erf(2.0 / math.sqrt(2.0))    # 0.9545: probability mass inside +-2 sigma (1-D)
AXES = ("longitudinal", "lateral", "heading")


# --------------------------------------------------------------------------------------------------
# Association
# --------------------------------------------------------------------------------------------------
@dataclass
class Association:
    """Estimate and GT paired at the estimate's timestamps (map frame)."""

    t: np.ndarray                 # (N,) s
    est: np.ndarray               # (N, 3) estimated poses
    gt: np.ndarray                # (N, 3) GT interpolated at t
    est_cov: np.ndarray | None    # (N, 3, 3) map-frame covariance of est, NaN where unknown
    index: np.ndarray             # (N,) index of each row in the estimate trajectory

    def __len__(self) -> int:
        return len(self.t)

    def subset(self, mask) -> Association:
        mask = np.asarray(mask)
        return Association(self.t[mask], self.est[mask], self.gt[mask],
                           None if self.est_cov is None else self.est_cov[mask], self.index[mask])


def interpolate_poses(t: np.ndarray, poses: np.ndarray, t_query: np.ndarray,
                      max_gap: float = 0.2, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Poses at ``t_query`` interpolated linearly in x, y and on the circle in yaw.

    Returns ``(poses (M, 3), ok (M,) bool)``: ``ok`` is False outside ``[t[0], t[-1]]`` and where the
    two bracketing samples are more than ``max_gap`` seconds apart (a hole in the data), unless the
    query hits a sample within ``eps`` seconds.
    """
    t = np.asarray(t, float)
    poses = np.asarray(poses, float)
    tq = np.asarray(t_query, float)
    if len(t) == 0:
        return np.full((len(tq), 3), np.nan), np.zeros(len(tq), bool)
    if len(t) == 1:
        ok = np.abs(tq - t[0]) <= eps
        return np.repeat(poses[:1], len(tq), axis=0), ok
    i0 = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, len(t) - 2)
    i1 = i0 + 1
    a = np.clip((tq - t[i0]) / (t[i1] - t[i0]), 0.0, 1.0)[:, None]
    xy = (1 - a) * poses[i0, :2] + a * poses[i1, :2]
    yaw = wrap_angle(poses[i0, 2] + a[:, 0] * wrap_angle(poses[i1, 2] - poses[i0, 2]))
    inside = (tq >= t[0] - eps) & (tq <= t[-1] + eps)
    exact = (np.abs(tq - t[i0]) <= eps) | (np.abs(tq - t[i1]) <= eps)
    ok = inside & ((t[i1] - t[i0] <= max_gap) | exact)
    return np.column_stack([xy, yaw]), ok


def associate(est: Trajectory, gt: Trajectory, max_gap: float = 0.2) -> Association:
    """Pair each estimate with the GT interpolated at its time; estimates without GT are dropped.

    ``max_gap`` (s): the largest spacing of the two GT samples around an estimate's time.
    """
    gt_at, ok = interpolate_poses(gt.t, gt.poses, est.t, max_gap=max_gap)
    if not ok.any():
        raise ValueError(f"no estimate time lies within the ground truth ({gt.t[0]:.3f}..{gt.t[-1]:.3f} s, "
                         f"max gap {max_gap} s); estimate covers {est.t[0]:.3f}..{est.t[-1]:.3f} s")
    idx = np.flatnonzero(ok)
    return Association(est.t[idx], est.poses[idx], gt_at[idx], None if est.cov is None else est.cov[idx], idx)


# --------------------------------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------------------------------
def error_stats(e) -> dict[str, float]:
    """Statistics of a signed (or unsigned) error: mean = bias, std around it; the rest on |e|.

    Keys: n, mean, mae, rmse, std, median, p95, max (median, p95 and max are of |e|). NaNs are ignored.
    """
    e = np.asarray(e, float)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return {k: float("nan") for k in ("mean", "mae", "rmse", "std", "median", "p95", "max")} | {"n": 0}
    a = np.abs(e)
    return {"n": int(e.size), "mean": float(np.mean(e)), "mae": float(np.mean(a)),
            "rmse": float(np.sqrt(np.mean(e * e))), "std": float(np.std(e)), "median": float(np.median(a)),
            "p95": float(np.percentile(a, 95)), "max": float(np.max(a))}


# --------------------------------------------------------------------------------------------------
# Alignment and ATE
# --------------------------------------------------------------------------------------------------
def align_se2(src_xy: np.ndarray, dst_xy: np.ndarray) -> np.ndarray:
    """Rigid SE(2) transform ``T = (x, y, yaw)`` minimising sum |T * src - dst|^2 (Umeyama, no scale)."""
    src = np.asarray(src_xy, float)
    dst = np.asarray(dst_xy, float)
    if len(src) < 2:
        raise ValueError("alignment needs at least 2 poses")
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    cov = (dst - md).T @ (src - ms) / len(src)
    u, d, vt = np.linalg.svd(cov)
    if d[0] <= np.finfo(float).eps:
        raise ValueError("alignment is degenerate: the trajectory does not move")
    s = np.diag([1.0, np.sign(np.linalg.det(u) * np.linalg.det(vt)) or 1.0])
    r = u @ s @ vt
    t = md - r @ ms
    return np.array([t[0], t[1], math.atan2(r[1, 0], r[0, 0])])


def apply_alignment(T: np.ndarray, poses: np.ndarray, cov: np.ndarray | None = None):
    """Poses (and their map-frame covariances) moved by the SE(2) transform ``T``."""
    moved = compose(np.broadcast_to(T, np.shape(poses)), poses)
    return moved, None if cov is None else rotate_cov(cov, np.full(len(cov), T[2]))


def ate(est: np.ndarray, gt: np.ndarray, align: bool = False) -> dict[str, np.ndarray]:
    """Absolute trajectory error per frame: ``translation`` (m) = |est_xy - gt_xy|, ``rotation`` (rad)
    = |wrap(est_yaw - gt_yaw)|; with ``align`` the estimate is first moved by :func:`align_se2`
    (returned as ``alignment``)."""
    est = np.asarray(est, float)
    gt = np.asarray(gt, float)
    out: dict[str, np.ndarray] = {}
    if align:
        out["alignment"] = align_se2(est[:, :2], gt[:, :2])
        est, _ = apply_alignment(out["alignment"], est)
    out["translation"] = np.linalg.norm(est[:, :2] - gt[:, :2], axis=1)
    out["rotation"] = np.abs(wrap_angle(est[:, 2] - gt[:, 2]))
    return out


# --------------------------------------------------------------------------------------------------
# RPE over distance
# --------------------------------------------------------------------------------------------------
def cumulative_distance(xy: np.ndarray) -> np.ndarray:
    """Path length (m) from the first point to each point."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(np.asarray(xy, float), axis=0), axis=1))])


def distance_pairs(xy: np.ndarray, delta: float, all_pairs: bool = False, rel_tol: float = 0.1) -> np.ndarray:
    """Index pairs (K, 2) about ``delta`` metres of path apart (the pairing of evo's RPE in metres).

    Consecutive (default): from pose 0, the next pair end is the first pose whose path distance from
    the current start reaches ``delta``; that end starts the next pair. ``all_pairs``: every start i with
    the pose j > i whose path distance is closest to ``delta``, kept when within ``rel_tol * delta``.
    """
    d = cumulative_distance(xy)
    if all_pairs:
        i = np.arange(len(d) - 1)
        target = d[i] + delta
        j = np.clip(np.searchsorted(d, target), 1, len(d) - 1)
        j = np.maximum(j, i + 1)
        jm = np.maximum(np.searchsorted(d, d[np.maximum(j - 1, i + 1)]), i + 1)  # first of equal d values
        j = np.where(np.abs(d[jm] - target) <= np.abs(d[j] - target), jm, j)
        keep = np.abs(d[j] - target) <= rel_tol * delta
        return np.column_stack([i[keep], j[keep]]).astype(int)
    steps = np.diff(d)
    ids, acc = [0], 0.0
    for k, s in enumerate(steps, start=1):  # a running sum reset at each pair, exactly as evo does
        acc += s
        if acc >= delta:
            ids.append(k)
            acc = 0.0
    return np.column_stack([ids[:-1], ids[1:]]).astype(int).reshape(-1, 2)


def relative_errors(est: np.ndarray, gt: np.ndarray, pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per pair (i, j): E = (gt_i^-1 gt_j)^-1 (est_i^-1 est_j); returns (|E_xy| in m, |E_yaw| in rad)."""
    i, j = pairs[:, 0], pairs[:, 1]
    e = between(between(gt[i], gt[j]), between(est[i], est[j]))
    return np.linalg.norm(e[:, :2], axis=1), np.abs(e[:, 2])


def rpe(est: np.ndarray, gt: np.ndarray, lengths=DEFAULT_RPE_LENGTHS,
        pairs_from: Literal["reference", "estimate"] = "reference", all_pairs: bool = False,
        rel_tol: float = 0.1, keep: np.ndarray | None = None) -> dict[float, dict[str, np.ndarray]]:
    """Relative pose error over each segment length in ``lengths`` (m).

    Pairs are chosen on the GT path (``pairs_from="reference"``, KITTI) or the estimate's (evo's
    default). Per length: ``pairs`` (K, 2), ``translation`` (m), ``rotation`` (rad), ``segment`` (GT path
    length of each pair, m), ``translation_pct`` = 100 * translation / segment, ``rotation_deg_per_100m``.
    ``keep`` (N,) bool drops pairs with an excluded end. Lengths longer than the path are left out.
    """
    est = np.asarray(est, float)
    gt = np.asarray(gt, float)
    d_gt = cumulative_distance(gt[:, :2])
    out: dict[float, dict[str, np.ndarray]] = {}
    for length in lengths:
        pairs = distance_pairs((gt if pairs_from == "reference" else est)[:, :2], float(length), all_pairs, rel_tol)
        if keep is not None and len(pairs):
            pairs = pairs[keep[pairs[:, 0]] & keep[pairs[:, 1]]]
        if len(pairs) == 0:
            continue
        trans, rot = relative_errors(est, gt, pairs)
        seg = d_gt[pairs[:, 1]] - d_gt[pairs[:, 0]]
        with np.errstate(divide="ignore", invalid="ignore"):
            pct = np.where(seg > 0, 100.0 * trans / seg, np.nan)
            rot100 = np.where(seg > 0, np.degrees(rot) / seg * 100.0, np.nan)
        out[float(length)] = {"pairs": pairs, "translation": trans, "rotation": rot, "segment": seg,
                              "translation_pct": pct, "rotation_deg_per_100m": rot100}
    return out


# --------------------------------------------------------------------------------------------------
# Vehicle-frame split, sigmas, straights
# --------------------------------------------------------------------------------------------------
def vehicle_frame_errors(est: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Signed errors (N, 3) in the GT's vehicle frame: longitudinal (m, + ahead), lateral (m, + left),
    heading (rad, + counter-clockwise), i.e. the estimate's position seen from the GT pose."""
    est = np.asarray(est, float)
    gt = np.asarray(gt, float)
    c, s = np.cos(gt[:, 2]), np.sin(gt[:, 2])
    dx, dy = est[:, 0] - gt[:, 0], est[:, 1] - gt[:, 1]
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(est[:, 2] - gt[:, 2])])


def vehicle_frame_cov(cov: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Map-frame pose covariances (N, 3, 3) re-expressed in the vehicle frame of heading ``yaw``."""
    return rotate_cov(cov, -np.asarray(yaw, float))


def vehicle_sigmas(cov: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(N, 3) standard deviations (longitudinal m, lateral m, heading rad) of map-frame covariances."""
    vc = vehicle_frame_cov(cov, yaw)
    return np.sqrt(np.clip(np.diagonal(vc, axis1=1, axis2=2), 0.0, None))


def _path_curvature(s: np.ndarray, xy: np.ndarray, window: float) -> np.ndarray:
    """Curvature (1/m) at arc lengths ``s`` of the path ``xy``: the turn between the chords to the
    points ``window/2`` behind and ahead, over ``window/2`` (exactly 1/R on a circle of radius R).

    Chords, not headings, so yaw noise in the GT does not matter; chords are clipped at the ends.
    """
    s_u, first = np.unique(s, return_index=True)  # np.interp needs strictly increasing abscissae
    if len(s_u) < 3:
        return np.zeros(len(s))
    p_u = xy[first]

    def at(q):
        return np.column_stack([np.interp(q, s_u, p_u[:, 0]), np.interp(q, s_u, p_u[:, 1])])

    here = at(s)
    ahead = at(np.clip(s + window / 2, s_u[0], s_u[-1])) - here
    behind = here - at(np.clip(s - window / 2, s_u[0], s_u[-1]))
    ok = (np.linalg.norm(ahead, axis=1) > 1e-9) & (np.linalg.norm(behind, axis=1) > 1e-9)
    turn = wrap_angle(np.arctan2(ahead[:, 1], ahead[:, 0]) - np.arctan2(behind[:, 1], behind[:, 0]))
    return np.where(ok, turn / (window / 2), 0.0)


def curvature(xy: np.ndarray, window: float = 2.0) -> np.ndarray:
    """Signed path curvature (1/m, + = turning left) of a sequence of positions (or poses), measured
    over ``window`` metres of path."""
    xy = np.asarray(xy, float)[:, :2]
    return _path_curvature(cumulative_distance(xy), xy, window)


def _long_runs(flag: np.ndarray, s: np.ndarray, min_length: float) -> np.ndarray:
    """``flag`` with runs of True shorter than ``min_length`` metres of arc length switched off."""
    out = np.zeros(len(flag), bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], flag.astype(int), [0]])))
    for a, b in zip(edges[::2], edges[1::2]):
        if s[b - 1] - s[a] >= min_length:
            out[a:b] = True
    return out


def straight_mask(gt: np.ndarray, max_curvature: float = 0.03, window: float = 2.0,
                  min_length: float = 3.0) -> np.ndarray:
    """(N,) bool: GT poses on straights, |curvature| < ``max_curvature`` (1/m, over ``window`` m)
    in runs at least ``min_length`` metres long."""
    xy = np.asarray(gt, float)[:, :2]
    s = cumulative_distance(xy)
    return _long_runs(np.abs(_path_curvature(s, xy, window)) < max_curvature, s, min_length)


def _map_polylines(lane_map: LaneMap) -> list[tuple[np.ndarray, bool]]:
    """(points, closed) of the map's routes, else of its vector LineStrings."""
    if lane_map.routes:
        return [(r.points, r.closed) for r in lane_map.routes.values()]
    lines = []
    for f in lane_map.features:
        g = f.get("geometry", {})
        if g.get("type") == "LineString":
            pts = np.asarray(g["coordinates"], float)[:, :2]
            lines.append((pts, len(pts) > 2 and np.allclose(pts[0], pts[-1])))
        elif g.get("type") == "MultiLineString":
            lines.extend((np.asarray(c, float)[:, :2], False) for c in g["coordinates"])
    return lines


def straight_mask_from_map(lane_map: LaneMap, xy: np.ndarray, max_curvature: float = 0.03,
                           window: float = 2.0, min_length: float = 3.0, max_distance: float = 1.5,
                           step: float = 0.05) -> np.ndarray:
    """(N,) bool: points ``xy`` whose nearest map line (routes, else vector LineStrings) is straight there.

    Each line is resampled every ``step`` m and its curvature found as in :func:`straight_mask`;
    points farther than ``max_distance`` m from every line are not straight.
    """
    samples, flags = [], []
    for line, closed in _map_polylines(lane_map):
        if closed:  # three laps end to end, so the curvature window wraps around the lap's start
            lap = line if np.allclose(line[0], line[-1]) else np.vstack([line, line[:1]])
            line = np.vstack([lap, lap[1:], lap[1:]])
        seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
        line, seg = line[np.r_[True, seg > 1e-9]], seg[seg > 1e-9]
        if len(line) < 2:
            continue
        s_v = np.concatenate([[0.0], np.cumsum(seg)])
        s = np.arange(0.0, s_v[-1] + 1e-9, step)
        pts = np.column_stack([np.interp(s, s_v, line[:, 0]), np.interp(s, s_v, line[:, 1])])
        flag = _long_runs(np.abs(_path_curvature(s, pts, window)) < max_curvature, s, min_length)
        if closed:
            middle = (s >= s_v[-1] / 3) & (s < 2 * s_v[-1] / 3)
            pts, flag = pts[middle], flag[middle]
        samples.append(pts)
        flags.append(flag)
    xy = np.asarray(xy, float)
    if not samples:
        raise ValueError(f"map {lane_map.path}: has no routes or LineString features to find straights on")
    pts, flag = np.vstack(samples), np.concatenate(flags)
    out = np.zeros(len(xy), bool)
    chunk = max(1, 1_000_000 // len(pts))  # nearest sample by brute force in chunks of ~8 MB (no KD-tree dep)
    for a in range(0, len(xy), chunk):
        d2 = ((xy[a:a + chunk, None, :] - pts[None]) ** 2).sum(-1)
        j = np.argmin(d2, axis=1)
        out[a:a + chunk] = flag[j] & (d2[np.arange(len(j)), j] <= max_distance ** 2)
    return out


# --------------------------------------------------------------------------------------------------
# Consistency
# --------------------------------------------------------------------------------------------------
def _chi2_cdf(x: float, dof: int) -> float:
    """Regularised lower incomplete gamma P(dof/2, x/2) by its power series (fine for dof <= 30)."""
    if x <= 0:
        return 0.0
    a, z = dof / 2.0, x / 2.0
    term = total = 1.0 / a
    n = 0
    while term > 1e-16 * total and n < 10000:
        n += 1
        term *= z / (a + n)
        total += term
    return min(1.0, math.exp(a * math.log(z) - z - math.lgamma(a)) * total)


def chi2_ppf(p: float, dof: int) -> float:
    """Chi-square quantile; written here to keep scipy out of the library's dependencies.

    Bisection on the series CDF for dof <= 30, Wilson-Hilferty above (relative error < 1e-3)."""
    if dof > 30:
        z = NormalDist().inv_cdf(p)
        return dof * (1 - 2 / (9 * dof) + z * math.sqrt(2 / (9 * dof))) ** 3
    lo, hi = 0.0, dof + 20.0 * math.sqrt(2 * dof) + 20.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _chi2_cdf(mid, dof) < p else (lo, mid)
    return 0.5 * (lo + hi)


def nees(est: np.ndarray, gt: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Normalised estimation error squared e^T P^-1 e per frame (3 DoF; NaN where P is unusable)."""
    e = np.column_stack([est[:, :2] - gt[:, :2], wrap_angle(est[:, 2] - gt[:, 2])])
    out = np.full(len(e), np.nan)
    good = np.all(np.isfinite(cov.reshape(len(cov), -1)), axis=1)
    if good.any():
        good &= np.linalg.det(np.where(good[:, None, None], cov, np.eye(3))) > 0
        sol = np.linalg.solve(cov[good], e[good][:, :, None])[:, :, 0]
        out[good] = np.einsum("ni,ni->n", e[good], sol)
    return out


def consistency(est: np.ndarray, gt: np.ndarray, cov: np.ndarray) -> dict:
    """Is the reported covariance trustworthy?

    Per axis (longitudinal, lateral, heading, in the GT vehicle frame): the fraction of frames with
    |error| <= 2 sigma (expected 0.9545). 3-DoF: the fraction with NEES <= chi2_3(0.9545) = 8.02 and
    the mean NEES (expected 3) with its two-sided 95 % bounds chi2_{3N}(0.025, 0.975) / N.
    Frames with a missing or singular covariance are left out (``frames`` says how many were used).
    """
    q = nees(est, gt, cov)
    good = np.isfinite(q)
    n = int(good.sum())
    if n == 0:
        return {"frames": 0}
    err = vehicle_frame_errors(est[good], gt[good])
    sig = vehicle_sigmas(cov[good], gt[good, 2])
    with np.errstate(invalid="ignore", divide="ignore"):
        inside = np.abs(err) <= 2.0 * sig
    thr = chi2_ppf(TWO_SIGMA_P, 3)
    return {"frames": n, "expected_inside": TWO_SIGMA_P,
            "inside_2sigma": {ax: float(inside[:, k].mean()) for k, ax in enumerate(AXES)}
            | {"nees_3dof": float(np.mean(q[good] <= thr))},
            "nees_threshold": thr, "nees_mean": float(np.mean(q[good])),
            "nees_mean_bounds_95": [chi2_ppf(0.025, 3 * n) / n, chi2_ppf(0.975, 3 * n) / n]}


# --------------------------------------------------------------------------------------------------
# Summary
# --------------------------------------------------------------------------------------------------
def _deg(stats: dict) -> dict:
    return {k: (v if k == "n" else math.degrees(v)) for k, v in stats.items()}


def frame_errors(assoc: Association, straight: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Per-frame columns for plots and CSV: t, longitudinal, lateral, heading (m, m, rad), their sigmas
    (NaN without covariance), ate (m) and straight (bool)."""
    e = vehicle_frame_errors(assoc.est, assoc.gt)
    sig = (np.full((len(assoc), 3), np.nan) if assoc.est_cov is None
           else vehicle_sigmas(assoc.est_cov, assoc.gt[:, 2]))
    return {"t": assoc.t, "longitudinal": e[:, 0], "lateral": e[:, 1], "heading": e[:, 2],
            "sigma_longitudinal": sig[:, 0], "sigma_lateral": sig[:, 1], "sigma_heading": sig[:, 2],
            "ate": np.linalg.norm(assoc.est[:, :2] - assoc.gt[:, :2], axis=1),
            "straight": np.zeros(len(assoc), bool) if straight is None else np.asarray(straight, bool)}


def _split_stats(err: np.ndarray) -> dict:
    return {"longitudinal_m": error_stats(err[:, 0]), "lateral_m": error_stats(err[:, 1]),
            "heading_deg": _deg(error_stats(err[:, 2]))}


def summarize_association(assoc: Association, keep: np.ndarray | None = None, straight: np.ndarray | None = None,
                          align: bool = False, rpe_lengths=DEFAULT_RPE_LENGTHS, straight_source: str = "groundtruth",
                          n_estimate: int | None = None) -> dict:
    """All metrics of an association in one JSON-able dict (headings in degrees).

    ``keep`` (N,) bool excludes frames (e.g. Duckietown GT y < 0) from every metric (RPE drops pairs
    with an excluded end). ``straight`` (N,) bool marks straights (default: :func:`straight_mask` on GT).
    ``align``: move the estimate (and its covariance) by the SE(2) Umeyama alignment before the
    vehicle-frame, straights and consistency metrics; ``ate`` is always reported both ways.
    """
    n = len(assoc)
    keep = np.ones(n, bool) if keep is None else np.asarray(keep, bool)
    if straight is None:
        straight = straight_mask(assoc.gt)
        straight_source = "groundtruth"
    straight = np.asarray(straight, bool)
    if keep.sum() < 2:
        raise ValueError(f"only {int(keep.sum())} frames left after exclusion; need at least 2")
    est, cov = assoc.est, assoc.est_cov
    a_un = ate(est[keep], assoc.gt[keep])
    try:
        a_al = ate(est[keep], assoc.gt[keep], align=True)
    except ValueError:  # a trajectory that does not move has no alignment
        if align:
            raise
        a_al = None
    if align:
        est, cov = apply_alignment(a_al["alignment"], est, cov)
    gt_k, est_k = assoc.gt[keep], est[keep]
    err = vehicle_frame_errors(est_k, gt_k)
    st = straight[keep]
    rp = rpe(est, assoc.gt, rpe_lengths, keep=keep)
    out = {
        "frames": {"estimate": int(n if n_estimate is None else n_estimate), "associated": n,
                   "used": int(keep.sum()), "excluded": int(n - keep.sum()),
                   "straight": int(st.sum())},
        "duration_s": float(assoc.t[keep][-1] - assoc.t[keep][0]),
        "path_length_m": float(cumulative_distance(gt_k[:, :2])[-1]),
        "aligned": bool(align),
        "ate": {"translation_m": error_stats(a_un["translation"]),
                "rotation_deg": _deg(error_stats(a_un["rotation"]))},
        "ate_aligned": None if a_al is None else {
            "translation_m": error_stats(a_al["translation"]), "rotation_deg": _deg(error_stats(a_al["rotation"])),
            "alignment": [float(a_al["alignment"][0]), float(a_al["alignment"][1]),
                          float(math.degrees(a_al["alignment"][2]))]},
        "rpe": {
            "lengths_m": {f"{L:g}": {"pairs": len(r["pairs"]),
                                     "translation_m": error_stats(r["translation"]),
                                     "rotation_deg": _deg(error_stats(r["rotation"])),
                                     "translation_pct": float(np.nanmean(r["translation_pct"])),
                                     "rotation_deg_per_100m": float(np.nanmean(r["rotation_deg_per_100m"]))}
                          for L, r in rp.items()},
        },
        "vehicle_frame": _split_stats(err),
        "straights": {"source": straight_source, "fraction": float(st.mean())}
        | (_split_stats(err[st]) if st.any() else {}),
        "sigma": None,
        "consistency": None,
    }
    if rp:  # KITTI's headline: the mean over all segments of all lengths
        out["rpe"]["translation_pct"] = float(np.nanmean(np.concatenate([r["translation_pct"] for r in rp.values()])))
        out["rpe"]["rotation_deg_per_100m"] = float(
            np.nanmean(np.concatenate([r["rotation_deg_per_100m"] for r in rp.values()])))
    if cov is not None:
        cov_k = cov[keep]
        finite = np.all(np.isfinite(cov_k.reshape(len(cov_k), -1)), axis=1)
        if finite.any():
            sig = vehicle_sigmas(cov_k[finite], est_k[finite, 2])
            out["sigma"] = {"frames": int(finite.sum()),
                            "mean_longitudinal_m": float(sig[:, 0].mean()),
                            "mean_lateral_m": float(sig[:, 1].mean()),
                            "mean_heading_deg": float(np.degrees(sig[:, 2].mean()))}
            sf = st[finite]
            if sf.any():
                out["sigma"]["straights"] = {"mean_longitudinal_m": float(sig[sf, 0].mean()),
                                             "mean_lateral_m": float(sig[sf, 1].mean()),
                                             "mean_heading_deg": float(np.degrees(sig[sf, 2].mean()))}
            out["consistency"] = consistency(est_k, gt_k, cov_k)
    return out


def flatten(summary: dict, prefix: str = "") -> dict[str, float]:
    """Nested summary -> flat ``{"vehicle_frame.lateral_m.rmse": value}`` (one row of a results table)."""
    flat: dict[str, float] = {}
    for k, v in summary.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            flat.update(flatten(v, key + "."))
        elif isinstance(v, (list, tuple)):
            flat.update({f"{key}.{i}": x for i, x in enumerate(v)})
        elif v is not None:
            flat[key] = v
    return flat


STAT_COLS = ("mean", "mae", "rmse", "std", "median", "p95", "max")


def summary_rows(summary: dict) -> list[tuple[str, dict]]:
    """(label, stats) rows of the error table, in reading order."""
    rows = [("ATE translation (m)", summary["ate"]["translation_m"]),
            ("ATE rotation (deg)", summary["ate"]["rotation_deg"])]
    if summary["ate_aligned"] is not None:
        rows += [("ATE aligned translation (m)", summary["ate_aligned"]["translation_m"]),
                 ("ATE aligned rotation (deg)", summary["ate_aligned"]["rotation_deg"])]
    names = {"longitudinal_m": "longitudinal (m)", "lateral_m": "lateral (m)", "heading_deg": "heading (deg)"}
    rows += [(names[k], summary["vehicle_frame"][k]) for k in names]
    rows += [(f"straights {names[k]}", summary["straights"][k]) for k in names if k in summary["straights"]]
    for L, r in summary["rpe"]["lengths_m"].items():
        rows.append((f"RPE {L} m translation (m)", r["translation_m"]))
        rows.append((f"RPE {L} m rotation (deg)", r["rotation_deg"]))
    return rows


def _fmt(v) -> str:
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return "nan" if v is None or not np.isfinite(v) else f"{v:.4g}"


def format_markdown(summary: dict, title: str | None = None) -> str:
    """Markdown tables of a :func:`summarize` result: errors, RPE (KITTI %), sigmas and consistency."""
    f = summary["frames"]
    lines = [f"## {title}", ""] if title else []
    lines += [f"{f['used']} frames scored of {f['estimate']} estimated ({f['associated']} with ground truth, "
              f"{f['excluded']} excluded, {f['straight']} on straights from {summary['straights']['source']}); "
              f"{summary['path_length_m']:.1f} m in {summary['duration_s']:.1f} s"
              + ("; estimate SE(2)-aligned" if summary["aligned"] else "") + ".", ""]
    lines += ["| error | n | " + " | ".join(STAT_COLS) + " |", "|---|" + "---:|" * (len(STAT_COLS) + 1)]
    for label, s in summary_rows(summary):
        lines.append(f"| {label} | {s['n']} | " + " | ".join(_fmt(s[c]) for c in STAT_COLS) + " |")
    rp = summary["rpe"]
    if rp["lengths_m"]:
        lines += ["", "| RPE segment (m) | pairs | translation (%) | rotation (deg/100 m) |", "|---:|---:|---:|---:|"]
        lines += [f"| {L} | {r['pairs']} | {_fmt(r['translation_pct'])} | {_fmt(r['rotation_deg_per_100m'])} |"
                  for L, r in rp["lengths_m"].items()]
        lines.append(f"| mean | | {_fmt(rp['translation_pct'])} | {_fmt(rp['rotation_deg_per_100m'])} |")
    sg = summary.get("sigma")
    if sg:
        lines += ["", "| mean sigma | longitudinal (m) | lateral (m) | heading (deg) |", "|---|---:|---:|---:|",
                  (f"| all frames | {_fmt(sg['mean_longitudinal_m'])} | {_fmt(sg['mean_lateral_m'])} | "
                   f"{_fmt(sg['mean_heading_deg'])} |")]
        if "straights" in sg:
            s2 = sg["straights"]
            lines.append(f"| straights | {_fmt(s2['mean_longitudinal_m'])} | {_fmt(s2['mean_lateral_m'])} | "
                         f"{_fmt(s2['mean_heading_deg'])} |")
    c = summary.get("consistency")
    if c and c.get("frames"):
        i = c["inside_2sigma"]
        lo, hi = c["nees_mean_bounds_95"]
        lines += ["", f"| consistency ({c['frames']} frames) | longitudinal | lateral | heading | NEES 3-DoF |",
                  "|---|---:|---:|---:|---:|",
                  (f"| inside 2 sigma (expect {c['expected_inside']:.3f}) | {i['longitudinal']:.3f} | "
                   f"{i['lateral']:.3f} | {i['heading']:.3f} | {i['nees_3dof']:.3f} |"),
                  "", f"Mean NEES {c['nees_mean']:.3g} (consistent: 3, 95 % bounds {lo:.3g}..{hi:.3g})."]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------------------------------
# One evaluation: what `fgloc eval` (and a suite runner) computes and writes
# --------------------------------------------------------------------------------------------------
@dataclass
class Evaluation:
    assoc: Association            # all associated frames
    keep: np.ndarray              # (N,) bool, frames scored
    straight: np.ndarray          # (N,) bool, frames on straights
    summary: dict                 # :func:`summarize` output
    alignment: np.ndarray | None = None  # SE(2) transform applied to the estimate (with ``align``)

    def scored(self) -> Association:
        """The scored frames, moved by the alignment when there is one."""
        a = self.assoc.subset(self.keep)
        if self.alignment is None:
            return a
        est, cov = apply_alignment(self.alignment, a.est, a.est_cov)
        return Association(a.t, est, a.gt, cov, a.index)

    def errors(self) -> dict[str, np.ndarray]:
        """Per-frame columns (:func:`frame_errors`) of the scored frames."""
        return frame_errors(self.scored(), self.straight[self.keep])


def evaluate(est: Trajectory, gt: Trajectory, lane_map: LaneMap | None = None,
             exclude_y_below: float | None = None, align: bool = False, max_gap: float = 0.2,
             rpe_lengths=DEFAULT_RPE_LENGTHS, max_curvature: float = 0.03, straight_window: float = 2.0,
             straight_min_length: float = 3.0) -> Evaluation:
    """Associate, exclude, find straights (from the map's routes/lines when it has any, else from GT
    curvature; ``max_curvature`` 1/m over ``straight_window`` m, runs of ``straight_min_length`` m) and
    summarise. ``exclude_y_below``: drop frames whose GT y is below it (m)."""
    assoc = associate(est, gt, max_gap=max_gap)
    keep = np.ones(len(assoc), bool) if exclude_y_below is None else assoc.gt[:, 1] >= exclude_y_below
    params = {"max_curvature": max_curvature, "window": straight_window, "min_length": straight_min_length}
    if lane_map is not None and _map_polylines(lane_map):
        straight, source = straight_mask_from_map(lane_map, assoc.gt[:, :2], **params), "map"
    else:
        straight, source = straight_mask(assoc.gt, **params), "groundtruth"
    summary = summarize_association(assoc, keep=keep, straight=straight, align=align, rpe_lengths=rpe_lengths,
                                    straight_source=source, n_estimate=len(est))
    T = align_se2(assoc.est[keep, :2], assoc.gt[keep, :2]) if align else None
    return Evaluation(assoc, keep, straight, summary, T)


def summarize(est: Trajectory, gt: Trajectory, lane_map: LaneMap | None = None, **kwargs) -> dict:
    """The metrics dict of an estimate against GT: ``evaluate(est, gt, lane_map, **kwargs).summary``."""
    return evaluate(est, gt, lane_map, **kwargs).summary


ERRORS_CSV_COLUMNS = ("t", "longitudinal", "lateral", "heading", "sigma_longitudinal", "sigma_lateral",
                      "sigma_heading", "ate", "straight")


def write_evaluation(folder: str | Path, ev: Evaluation, title: str | None = None) -> list[Path]:
    """``metrics.json``, ``metrics.md`` and ``errors.csv`` (per scored frame, m and rad) into ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "metrics.json").write_text(json.dumps(ev.summary, indent=2), encoding="utf-8")
    (folder / "metrics.md").write_text(format_markdown(ev.summary, title), encoding="utf-8")
    cols = ev.errors()
    table = np.column_stack([np.asarray(cols[c], float) for c in ERRORS_CSV_COLUMNS])
    np.savetxt(folder / "errors.csv", table, delimiter=",", header=",".join(ERRORS_CSV_COLUMNS), comments="",
               fmt=["%.6f"] + ["%.6g"] * 7 + ["%d"])
    return [folder / "metrics.json", folder / "metrics.md", folder / "errors.csv"]
