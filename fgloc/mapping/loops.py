"""Loop closure: keyframe submaps, rotation-invariant descriptors, candidates, and verification.

A keyframe every ``keyframe_spacing_m`` of travel gets a submap: the lane masks of the frames within
``submap_length_m / 2`` of path around it, accumulated in the keyframe's own frame with the odometry
poses (locally accurate), and turned into paint points (with 2-D normals from the structure tensor).
Candidates pair keyframes that the drifting poses put within a generous radius and heading gate and
whose descriptors (histogram of paint distance from the keyframe: invariant to rotation) agree.
Verification: a coarse exhaustive search (headings around the odometry guess x translations by one
FFT cross-correlation per heading) whose best peak must stand out against every peak farther than
``peak_exclusion_m`` away (a straight slides, a look-alike has rivals), then ICP (open3d point-to-point
or point-to-plane) on the paint points, refined on the paint near the two keyframes: accepted when fitness, inlier RMSE, the peak ratio and the
size of the correction against the odometry are all within bounds.
Two kinds of closure hold across the paint and in heading only (``slides``; their noise along the paint is
loose): a match ambiguous only along parallel lines (``mapping.slide_closures``), and two recording ends that
meet end to end without shared paint, verified by line continuation (``mapping.end_keyframes`` and
``mapping.continuation_radius_m``: :func:`continuation`).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..bev import BevGrid
from ..geometry import between, to_matrix, transform_points, wrap_angle
from .accumulate import LaneAccumulator, MapGrid

COARSE_BLUR_PX = 1.0       # Gaussian blur of the coarse target raster, px


@dataclass
class Submap:
    node: int                # graph node of the keyframe
    recording: int
    s: float                 # path length along its recording at the keyframe, m
    pose: np.ndarray         # (3,) odometry (drifting) pose of the keyframe
    points: np.ndarray       # (N, 2) paint points in the keyframe frame, m
    normals: np.ndarray      # (N, 2) unit normals of the paint at those points
    descriptor: np.ndarray   # (bins,) ring histogram, sums to 1
    end: bool = False        # at the recording's first or last node (mapping.end_keyframes): one-sided


@dataclass
class Candidate:
    a: int                   # index into the submap list (earlier keyframe)
    b: int                   # later keyframe
    guess: np.ndarray        # (3,) pose of b in a's frame as the odometry has it
    descriptor_distance: float
    path_between_m: float    # path length between the two (inf across recordings)
    planted: bool = False    # a deliberately false candidate (test of the verifier)


@dataclass
class Verification:
    accepted: bool
    relative: np.ndarray     # (3,) verified pose of b in a's frame (the guess where registration failed)
    fitness: float
    rmse: float
    peak_ratio: float
    correction_m: float      # |verified - guess| translation, m
    correction_deg: float
    reason: str              # "ok" or the first check that failed
    across: np.ndarray | None = None  # (2,) unit vector in a's frame across the matched paint (see paint_across)
    slides: bool = False     # accepted as a slide closure: holds across the paint and in heading only


def path_length(poses: np.ndarray) -> np.ndarray:
    """(N,) cumulative path length of (N, 3) poses, m."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1))])


def paint_points(prob: np.ndarray, grid: MapGrid, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Paint points (pixel centres with P >= threshold) of a probability raster, and their unit normals
    (dominant gradient direction of the structure tensor), both (N, 2) in the grid's frame."""
    rows, cols = np.nonzero(prob >= threshold)
    p = cv2.GaussianBlur(prob, (0, 0), 1.5)
    gx, gy = cv2.Sobel(p, cv2.CV_32F, 1, 0), cv2.Sobel(p, cv2.CV_32F, 0, 1)
    jxx, jxy, jyy = (cv2.GaussianBlur(g, (0, 0), 2.0) for g in (gx * gx, gx * gy, gy * gy))
    a = 0.5 * np.arctan2(2 * jxy[rows, cols], jxx[rows, cols] - jyy[rows, cols])  # image axes (col, row)
    normals = np.stack([np.cos(a), -np.sin(a)], axis=-1)  # row axis points to -y
    return grid.frame_points(rows, cols), normals


def ring_descriptor(points: np.ndarray, radius: float, bins: int) -> np.ndarray:
    """Histogram of the points' distance from the origin over [0, radius) m, normalised: rotation-invariant."""
    h, _ = np.histogram(np.hypot(points[:, 0], points[:, 1]), bins=bins, range=(0.0, radius))
    return h / max(h.sum(), 1)


def build_submaps(poses: np.ndarray, recording: np.ndarray, masks, seen, bev: BevGrid, cfg,
                  progress: bool = False) -> list[Submap]:
    """Keyframe submaps over graph nodes ``poses (N, 3)`` (odometry, map frame) of recordings
    ``recording (N,)`` with BEV ``masks[k]`` and observed regions ``seen[recording]``
    (:func:`observed_region`); ``cfg``: :class:`MappingConfig`."""
    from tqdm import tqdm

    out: list[Submap] = []
    half = cfg.submap_length_m / 2
    radius = half + bev.x_max + 1.0
    grid = MapGrid((-radius, -radius), cfg.submap_resolution,
                   (round(2 * radius / cfg.submap_resolution),) * 2)
    keys = []
    for r in np.unique(recording):
        idx = np.flatnonzero(recording == r)
        s = path_length(poses[idx])
        ks = [int(np.searchsorted(s, t)) for t in np.arange(half, s[-1] - half + 1e-9, cfg.keyframe_spacing_m)]
        if cfg.end_keyframes:  # one-sided submaps at the recording's first and last node
            ks = [0] + ks + [len(s) - 1]
        keys += [(r, idx, s, k) for k in ks]
    for r, idx, s, k in tqdm(keys, desc="submaps", unit="keyframe", disable=not progress):
        near = np.flatnonzero(np.abs(s - s[k]) <= half)
        acc = LaneAccumulator(grid, bev)
        rel = between(poses[idx[k]], poses[idx[near]])
        for p, j in zip(rel, near):
            acc.add(p, masks[idx[j]], seen[r])
        pts, nrm = paint_points(acc.probability(min(cfg.min_observations, 2.0)), grid, cfg.paint_threshold)
        out.append(Submap(int(idx[k]), int(r), float(s[k]), poses[idx[k]].copy(), pts, nrm,
                          ring_descriptor(pts, radius, cfg.descriptor_bins), k in (0, len(idx) - 1)))
    return out


def find_candidates(submaps: list[Submap], cfg) -> list[Candidate]:
    """Pairs of submaps the drifting poses put close (radius and heading gates), far apart along the path
    (or in different recordings), with similar descriptors; the best ``max_candidates_per_keyframe`` per
    later keyframe."""
    if not submaps:
        return []
    P = np.array([m.pose for m in submaps])
    D = np.array([m.descriptor for m in submaps])
    rec = np.array([m.recording for m in submaps])
    s = np.array([m.s for m in submaps])
    ends = np.array([m.end for m in submaps])
    out = []
    for b in range(len(submaps)):
        earlier = np.arange(b)
        same = rec[earlier] == rec[b]
        sep = np.where(same, s[b] - s[earlier], np.inf)
        dist = np.hypot(*(P[earlier, :2] - P[b, :2]).T)
        dyaw = np.abs(wrap_angle(P[earlier, 2] - P[b, 2]))
        desc = 0.5 * np.abs(D[earlier] - D[b]).sum(axis=1)
        gates = (sep >= cfg.min_separation_m) & (dist <= cfg.gate_radius_m) & (dyaw <= np.radians(cfg.gate_yaw_deg))
        ok = gates & (desc <= cfg.descriptor_max_distance)
        picked = list(earlier[ok][np.argsort(desc[ok])][:cfg.max_candidates_per_keyframe])
        if ends[b]:  # a recording's ends meet only each other: proposed besides (one-sided rings do not compare)
            picked += [a for a in earlier[gates & ends[earlier]] if a not in picked]
        for a in picked:
            out.append(Candidate(int(a), b, between(P[a], P[b]), float(desc[a]), float(sep[a])))
    return out


def _search_range(cand: Candidate, cfg) -> float:
    """Largest plausible odometry error between the two keyframes, m."""
    frac = 0.0 if not np.isfinite(cand.path_between_m) else cfg.max_correction_fraction * cand.path_between_m
    return min(cfg.max_correction_m + frac, cfg.gate_radius_m)


@dataclass
class CoarseMatch:
    """The coarse search's best pose and score, with its score volume over (heading, row shift, column
    shift) to compare the best peak against its rivals."""

    pose: np.ndarray         # (3,) best pose of the source in the target's frame
    score: float
    scores: np.ndarray       # (headings, 2n+1, 2n+1)
    peak: tuple[int, int]    # (row, column) shift of the best peak, raster px
    resolution: float        # raster m/px

    def rival(self, exclusion_m: float, across: np.ndarray | None = None) -> float:
        """Best score of any pose farther than ``exclusion_m`` from the best one (with ``across``, a unit
        vector in the target's frame: farther than that in that direction only); 0 where there is none."""
        n = self.scores.shape[1] // 2
        rr, cc = np.meshgrid(np.arange(2 * n + 1) - n - self.peak[0], np.arange(2 * n + 1) - n - self.peak[1],
                             indexing="ij")
        if across is None:
            far = np.hypot(rr, cc) * self.resolution > exclusion_m
        else:  # shifts in metres: x = col, y = -row
            far = np.abs(cc * across[0] - rr * across[1]) * self.resolution > exclusion_m
        return float(self.scores[:, far].max()) if far.any() else 0.0


def coarse_search(target: np.ndarray, source: np.ndarray, guess: np.ndarray, search_m: float, cfg
                  ) -> CoarseMatch:
    """Best pose of ``source`` points in ``target``'s frame near ``guess``: headings guess +- search_yaw_deg,
    all translations within ``search_m`` by FFT cross-correlation of rasters at ``coarse_resolution``."""
    res = cfg.coarse_resolution
    lo = target.min(axis=0) - search_m - 1.0
    hi = target.max(axis=0) + search_m + 1.0
    w, h = (np.ceil((hi - lo) / res).astype(int) + 1)
    h, w = cv2.getOptimalDFTSize(int(h)), cv2.getOptimalDFTSize(int(w))

    def raster(pts):
        c = np.floor((pts[:, 0] - lo[0]) / res).astype(int)
        r = np.floor((hi[1] - pts[:, 1]) / res).astype(int)
        keep = (c >= 0) & (c < w) & (r >= 0) & (r < h)
        img = np.bincount(r[keep] * w + c[keep], minlength=h * w).reshape(h, w).astype(np.float32)
        return np.minimum(img, 1.0)

    A = cv2.GaussianBlur(raster(target), (0, 0), COARSE_BLUR_PX)
    FA = np.fft.rfft2(A)
    n_shift = int(np.ceil(search_m / res))
    yaws = guess[2] + np.radians(np.arange(-cfg.search_yaw_deg, cfg.search_yaw_deg + 1e-9, cfg.search_yaw_step_deg))
    best = []  # per heading: (score map over shifts within range)
    for yaw in yaws:
        B = raster(transform_points(np.array([guess[0], guess[1], yaw]), source))
        corr = np.fft.irfft2(FA * np.conj(np.fft.rfft2(B)), s=(h, w))
        corr = np.roll(corr, (n_shift, n_shift), axis=(0, 1))[:2 * n_shift + 1, :2 * n_shift + 1]  # shifts -n..n
        best.append(corr / max(B.sum(), 1.0))
    S = np.stack(best)  # (yaw, d_row, d_col)
    k, i, j = np.unravel_index(int(np.argmax(S)), S.shape)
    d_row, d_col = i - n_shift, j - n_shift
    pose = np.array([guess[0] + d_col * res, guess[1] - d_row * res, wrap_angle(yaws[k])])
    return CoarseMatch(pose, float(S[k, i, j]), S, (int(d_row), int(d_col)), res)


def _cloud(points: np.ndarray, normals: np.ndarray | None = None):
    import open3d as o3d

    c = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.c_[points, np.zeros(len(points))]))
    if normals is not None:
        c.normals = o3d.utility.Vector3dVector(np.c_[normals, np.zeros(len(normals))])
    return c


def _matrix4(pose: np.ndarray) -> np.ndarray:
    """The 4x4 transform open3d takes for a planar pose (x, y, yaw)."""
    T = np.eye(4)
    m = to_matrix(pose)
    T[:2, :2], T[:2, 3] = m[:2, :2], m[:2, 2]
    return T


def icp(target: np.ndarray, normals: np.ndarray, source: np.ndarray, init: np.ndarray, method: str,
        distances: tuple[float, ...]):
    """open3d ICP of ``source`` points onto ``target`` points (with their ``normals``; all (N, 2) m) from
    ``init`` (pose of the source frame in the target frame), one run per correspondence distance in
    ``distances`` (coarse to fine). Returns (pose, fitness, inlier RMSE m) of the last run."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    est = (reg.TransformationEstimationPointToPlane() if method == "point-to-plane"
           else reg.TransformationEstimationPointToPoint())
    tgt, src = _cloud(target, normals), _cloud(source)
    T = _matrix4(init)
    for d in distances:
        r = reg.registration_icp(src, tgt, d, T, est, reg.ICPConvergenceCriteria(max_iteration=30))
        T = r.transformation
    pose = np.array([T[0, 3], T[1, 3], np.arctan2(T[1, 0], T[0, 0])])
    return pose, float(r.fitness), float(r.inlier_rmse)


def paint_across(A: Submap, B: Submap, pose: np.ndarray, max_distance: float) -> tuple[np.ndarray, float]:
    """(unit vector in A's frame, ratio): the direction across the paint the registration of B at ``pose``
    matched, i.e. the dominant eigenvector of the scatter of A's normals at the ICP correspondences, and the
    scatter's smaller over larger eigenvalue (0 = parallel lines only: the match slides along them). A
    point-to-plane fit is well determined across the paint and weak along it: the closure noise can follow."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    corr = np.asarray(reg.evaluate_registration(_cloud(B.points), _cloud(A.points), max_distance,
                                                _matrix4(pose)).correspondence_set)
    if len(corr) < 3:
        return np.array([0.0, 1.0]), 1.0
    n = A.normals[corr[:, 1]]
    w, V = np.linalg.eigh(n.T @ n)
    return V[:, 1], float(w[0] / max(w[1], 1e-12))


def refine(A: Submap, B: Submap, pose: np.ndarray, cfg) -> np.ndarray:
    """ICP again on the paint within ``refine_radius_m`` of the keyframes only: a submap bends with the
    odometry drift along its length, and the keyframes' relative pose is what the graph needs."""
    r = cfg.refine_radius_m
    if r <= 0:
        return pose
    a = np.hypot(A.points[:, 0], A.points[:, 1]) < r
    b = np.hypot(*transform_points(pose, B.points).T) < r
    if a.sum() < 50 or b.sum() < 50:
        return pose
    return icp(A.points[a], A.normals[a], B.points[b], pose, cfg.icp_method, (cfg.icp_max_distance,))[0]


def verify(submaps: list[Submap], cand: Candidate, cfg) -> Verification:
    """Coarse search + ICP of candidate ``cand``; every acceptance check in one place."""
    A, B = submaps[cand.a], submaps[cand.b]
    if len(A.points) < 50 or len(B.points) < 50:
        return Verification(False, cand.guess, 0.0, np.inf, 0.0, 0.0, 0.0, "too little paint")
    search = _search_range(cand, cfg)
    match = coarse_search(A.points, B.points, cand.guess, search, cfg)
    coarse = match.pose
    ratio = match.score / max(match.rival(cfg.peak_exclusion_m), 1e-9)
    d = cfg.icp_max_distance
    pose, fitness, rmse = icp(A.points, A.normals, B.points, coarse, cfg.icp_method, (4 * d, 2 * d, d))
    full = pose
    pose = refine(A, B, pose, cfg)
    corr = between(cand.guess, pose)
    moved = between(coarse, pose)
    unique = (ratio >= cfg.min_peak_ratio, f"peak ratio {ratio:.2f} < {cfg.min_peak_ratio} (ambiguous)")
    checks = [(fitness >= cfg.min_fitness, f"fitness {fitness:.2f} < {cfg.min_fitness}"),
              (rmse <= cfg.max_rmse, f"rmse {rmse:.3f} m > {cfg.max_rmse}"),
              unique,
              (np.hypot(*corr[:2]) <= search, f"correction {np.hypot(*corr[:2]):.2f} m > {search:.2f} m"),
              (np.hypot(*moved[:2]) <= 4 * cfg.coarse_resolution + cfg.icp_max_distance,
               f"ICP left the coarse peak by {np.hypot(*moved[:2]):.2f} m"),
              (np.hypot(*between(full, pose)[:2]) <= cfg.icp_max_distance,
               f"local refinement moved {np.hypot(*between(full, pose)[:2]):.2f} m")]
    failed = [msg for ok, msg in checks if not ok]
    reason, slides, across = (failed[0] if failed else "ok"), False, None
    if failed == [unique[1]] and cfg.slide_closures:  # ambiguous only: is it a slide along parallel lines?
        across, parallel = paint_across(A, B, pose, cfg.icp_max_distance)
        if parallel <= cfg.slide_max_ratio:  # then the rivals that count are those off across the lines
            ratio = match.score / max(match.rival(cfg.peak_exclusion_m, across), 1e-9)
            slides = ratio >= cfg.min_peak_ratio
            reason = "ok" if slides else f"slide: peak ratio across the paint {ratio:.2f} < {cfg.min_peak_ratio}"
    if reason != "ok" and A.end and B.end and cfg.continuation_radius_m > 0:
        cont = continuation(A, B, cand, search, cfg)
        if cont.accepted:
            return cont
        reason = f"{reason}; {cont.reason}"
    if reason == "ok" and across is None:
        across = paint_across(A, B, pose, cfg.icp_max_distance)[0]
    return Verification(reason == "ok", pose, fitness, rmse, ratio, float(np.hypot(*corr[:2])),
                        float(np.degrees(abs(corr[2]))), reason, across if reason == "ok" else None, slides)


def line_direction(points: np.ndarray, span: float, step: float, bin_m: float) -> float:
    """Heading (rad, within +-``span`` of the frame's x axis) of the paint lines among ``points`` (N, 2): the
    direction whose normal projects them onto the sharpest profile (sum of squared histogram counts)."""
    th = np.arange(-span, span + step / 2, step)
    proj = points @ np.stack([-np.sin(th), np.cos(th)])  # (N, angles): position across lines at each heading
    k = np.floor((proj - proj.min()) / bin_m).astype(int)
    sharp = [np.sum(np.bincount(k[:, j]).astype(float) ** 2) for j in range(len(th))]
    return float(th[int(np.argmax(sharp))])


def continuation(A: Submap, B: Submap, cand: Candidate, search_m: float, cfg) -> Verification:
    """Verify end keyframes ``A`` (earlier) and ``B`` whose submaps meet end to end: B's run stops short of
    A's keyframe, so their paint hardly overlaps and ICP has nothing to match. Within
    ``continuation_radius_m`` of A's keyframe, B's paint lines (placed by the odometry guess) must continue
    A's: the difference of the two sides' line headings (:func:`line_direction`) corrects the heading, the
    cross-correlation of their profiles across the lines the offset across. Along the lines nothing is
    measured: a slide closure (``slides``), accepted when the across match is unique."""
    r, res = cfg.continuation_radius_m, cfg.submap_resolution
    span, step = np.radians(cfg.search_yaw_deg), np.radians(0.25)
    pa = A.points[np.hypot(*A.points.T) < r]
    pb = transform_points(cand.guess, B.points)
    pb = pb[np.hypot(*pb.T) < r]
    if len(pa) < 50 or len(pb) < 50:
        return Verification(False, cand.guess, 0.0, np.inf, 0.0, 0.0, 0.0, "continuation: too little paint")
    ta, tb = line_direction(pa, span, step, res), line_direction(pb, span, step, res)
    pose = between(np.array([0.0, 0.0, tb - ta]), cand.guess)  # B turned about A's keyframe: lines as A's
    pb = transform_points(pose, B.points)
    pb = pb[np.hypot(*pb.T) < r]
    n = np.array([-np.sin(ta), np.cos(ta)])  # across A's lines
    edges = np.arange(-r, r + res, res)
    ha, hb = np.histogram(pa @ n, edges)[0].astype(float), np.histogram(pb @ n, edges)[0].astype(float)
    corr = np.correlate(ha, hb, "full")
    lags = (np.arange(len(corr)) - (len(hb) - 1)) * res
    i = int(np.argmax(corr))
    far = np.abs(lags - lags[i]) > cfg.peak_exclusion_m
    if not far.any():
        return Verification(False, cand.guess, 0.0, np.inf, 0.0, 0.0, 0.0,
                            "continuation: radius too small to check the peak against peak_exclusion_m")
    ratio = float(corr[i] / max(corr[far].max(), 1e-9))
    pose[:2] += lags[i] * n
    corr_pose = between(cand.guess, pose)
    moved = float(np.hypot(*corr_pose[:2]))
    checks = [(ratio >= cfg.min_peak_ratio, f"continuation: peak ratio across {ratio:.2f} < {cfg.min_peak_ratio}"),
              (moved <= search_m, f"continuation: correction {moved:.2f} m > {search_m:.2f} m")]
    reason = next((msg for ok, msg in checks if not ok), "ok")
    return Verification(reason == "ok", pose, float("nan"), float("nan"), ratio, moved,
                        float(np.degrees(abs(corr_pose[2]))), reason, n if reason == "ok" else None, reason == "ok")


def planted_candidate(submaps: list[Submap], min_distance_m: float) -> Candidate | None:
    """A deliberately false candidate, to check the verifier on every run: the pair of keyframes of the
    first recording at least ``min_distance_m`` apart on the odometry poses whose descriptors are the most
    alike (a look-alike place), proposed as if the spatial gate had let it through (guess: the odometry's
    relative pose, as for any candidate). It must fail verification."""
    idx = [i for i, m in enumerate(submaps) if m.recording == submaps[0].recording] if submaps else []
    best, pair = np.inf, None
    for i in idx:
        for j in idx:
            if j <= i or np.hypot(*(submaps[i].pose[:2] - submaps[j].pose[:2])) < min_distance_m:
                continue
            d = 0.5 * np.abs(submaps[i].descriptor - submaps[j].descriptor).sum()
            if d < best:
                best, pair = d, (i, j)
    if pair is None:
        return None
    a, b = submaps[pair[0]], submaps[pair[1]]
    return Candidate(pair[0], pair[1], between(a.pose, b.pose), float(best), b.s - a.s, planted=True)


__all__ = [
    "Candidate",
    "CoarseMatch",
    "Submap",
    "Verification",
    "build_submaps",
    "coarse_search",
    "continuation",
    "find_candidates",
    "icp",
    "line_direction",
    "paint_across",
    "paint_points",
    "path_length",
    "planted_candidate",
    "ring_descriptor",
    "verify",
]
