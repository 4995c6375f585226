"""Checks of a ground truth against itself and against the camera clock, for the real-data diagnosis.

* :func:`gt_consistent`: a planar robot drives where it points, so a GT heading far from the direction of
  the GT's own motion marks a GT error (on the Duckietown run: each watchtower segment starts with its
  heading sweeping through 100 deg in 0.7 s while the robot drives straight).
  :func:`heading_vs_motion_mae` is how far the two agree elsewhere.
* :func:`clock_offset`: the offset (s) to add to camera timestamps to put them on the GT clock, where the
  heading change of the visual odometry over short windows best correlates with the GT's (yaw is the VO's
  most accurate output and needs no map or scale).
* :func:`diagnostic_summary`: a trajectory scored on the GT clock, without the inconsistent GT poses.
* :func:`estimate_heading_vs_motion`: an estimate's heading against the direction of the GT's motion, on the
  same samples as :func:`heading_vs_motion_mae`: whether a heading error is the GT's or the estimate's.
* :func:`heading_by_window`: an estimate's heading error against the GT in time windows, with each window's
  share of the error sum (where the heading MAE comes from).
* :func:`progress_by_window`: how far the GT, the visual odometry and an estimate each get along the road
  per time window (chords), with the running lead of the GT and of the estimate over the odometry: where
  the GT's along-track position jitters against the VO's steady steps, and where an estimate stalls.
* :func:`image_check`: the camera's own word on each GT pose: the lane mask of the frame against the map
  rendered at the GT pose (the particle filter's distance), with the heading swept at the GT's position.
  Where the best heading is far from the GT's, the image says the GT heading is wrong there
  (:func:`heading_where_image_agrees` scores an estimate on both kinds of frame).
* :func:`camera_vs_gt_figure`: the same question for a few frames as a picture, the estimate's map view
  beside the GT's (:func:`worst_heading_frames` picks the frames of the largest heading errors).

    python eval/gt_quality.py ESTIMATE.tum RECORDING [--chord 5] [--offset 0.0] [--image CONFIG]
        [--windows 0,2.4,3.6,...] [--odometry ODOMETRY.tum (with --windows)] [--figure PNG (with --image)]

The checks only use the GT, the images, the map and the VO, never a localisation result, so scoring with
them cannot favour a back end (the image check does depend on the camera model and the map).
"""
from __future__ import annotations

import numpy as np

from fgloc.geometry import wrap_angle


def _heading_minus_motion(gt, chord: int, min_chord_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Per GT sample: (heading - direction of the chord ``chord`` samples either side, rad; chord long enough)."""
    p = gt.poses
    i = np.arange(len(p))
    a, b = np.clip(i - chord, 0, len(p) - 1), np.clip(i + chord, 0, len(p) - 1)
    d = p[b, :2] - p[a, :2]
    return wrap_angle(p[:, 2] - np.arctan2(d[:, 1], d[:, 0])), np.hypot(d[:, 0], d[:, 1]) >= min_chord_m


def _consistent_samples(gt, keep_fn, max_angle: float, chord: int, min_chord_m: float
                        ) -> tuple[np.ndarray, np.ndarray]:
    """(heading - motion direction per GT sample, the samples with a long enough chord, within ``max_angle``
    and kept by ``keep_fn(poses)``)."""
    e, long_enough = _heading_minus_motion(gt, chord, min_chord_m)
    use = long_enough & (np.abs(e) <= max_angle)
    if keep_fn is not None:
        use &= np.asarray(keep_fn(gt.poses), bool)
    return e, use


def heading_vs_motion_mae(gt, keep_fn=None, max_angle: float = np.radians(30.0), chord: int = 2,
                          min_chord_m: float = 0.01) -> float:
    """Mean |GT heading - GT motion direction| (rad) over the GT samples that pass :func:`gt_consistent`
    (and ``keep_fn(poses)``): how well the GT's rotation and its positions agree. For a differential drive
    tracked at its axle the two are the same, so this is the scale below which a heading error measured
    against this GT means little (a tracked point off the axle adds ``atan(omega d / v)``)."""
    e, use = _consistent_samples(gt, keep_fn, max_angle, chord, min_chord_m)
    return float(np.mean(np.abs(e[use])))


def gt_consistent(gt, t: np.ndarray, max_angle: float = np.radians(30.0), chord: int = 2,
                  min_chord_m: float = 0.01) -> np.ndarray:
    """(len(t),) bool: at each time the nearest GT pose's heading is within ``max_angle`` (rad) of the
    direction of the GT chord ``chord`` samples either side (True where the chord is under ``min_chord_m``,
    i.e. the robot stands or turns on the spot)."""
    e, long_enough = _heading_minus_motion(gt, chord, min_chord_m)
    ok = ~long_enough | (np.abs(e) <= max_angle)
    n = len(ok)
    j = np.clip(np.searchsorted(gt.t, t), 1, n - 1)
    j -= (t - gt.t[j - 1]) < (gt.t[j] - t)  # nearest sample
    return ok[j]


def clock_offset(vo, gt, keep_fn=None, window: float = 0.3, search: float = 0.5, step: float = 0.01
                 ) -> tuple[float, float]:
    """(offset s, correlation): camera time + offset = GT time, maximising the correlation of the heading
    change over ``window`` s of the trajectory ``vo`` (dead-reckoned VO) and of ``gt``, searched within
    +-``search`` s. ``keep_fn(gt_poses) -> bool`` drops windows starting at excluded GT poses."""
    yv, yg = np.unwrap(vo.poses[:, 2]), np.unwrap(gt.poses[:, 2])
    t = vo.t[(vo.t + window <= vo.t[-1])]
    dv = np.interp(t + window, vo.t, yv) - np.interp(t, vo.t, yv)
    best = (0.0, -np.inf)
    for off in np.arange(-search, search + step / 2, step):
        ta = t + off
        j = np.clip(np.searchsorted(gt.t, ta), 1, len(gt.t) - 1)
        use = (gt.t[j] - gt.t[j - 1] < 0.2) & (ta >= gt.t[0]) & (ta + window <= gt.t[-1])
        if keep_fn is not None:
            use &= np.asarray(keep_fn(gt.poses[j]), bool)
        dg = np.interp(ta + window, gt.t, yg) - np.interp(ta, gt.t, yg)
        if use.sum() > 10:
            c = float(np.corrcoef(dv[use], dg[use])[0, 1])
            if c > best[1]:
                best = (float(off), c)
    return best


def diagnostic_summary(est, gt, offset: float, exclude_y_below: float | None = 0.0,
                       consistent_only: bool = True) -> dict:
    """:func:`fgloc.metrics.summarize_association` of ``est`` (camera clock) scored on the GT clock
    (``est.t + offset``), without GT poses below ``exclude_y_below`` and, with ``consistent_only``, without
    GT poses that fail :func:`gt_consistent`."""
    from fgloc.formats.trajectory import Trajectory
    from fgloc.metrics import associate, summarize_association

    shifted = Trajectory(est.t + offset, est.poses, est.cov)
    a = associate(shifted, gt)
    keep = np.ones(len(a), bool) if exclude_y_below is None else a.gt[:, 1] >= exclude_y_below
    if consistent_only:
        keep &= gt_consistent(gt, a.t)
    return summarize_association(a, keep=keep)


def estimate_heading_vs_motion(est, gt, keep_fn=None, max_angle: float = np.radians(30.0), chord: int = 2,
                               min_chord_m: float = 0.01, offset: float = 0.0) -> dict:
    """Over the GT samples :func:`heading_vs_motion_mae` uses: mean and MAE (rad) of (estimate heading at
    that time - GT motion direction) and of (GT heading - GT motion direction). The motion direction is
    noisy too, so each MAE holds its noise; an estimate MAE well above the GT's is the estimate's own.
    ``offset``: added to the estimate's (camera clock) times."""
    e_gt, use = _consistent_samples(gt, keep_fn, max_angle, chord, min_chord_m)
    t = est.t + offset
    use &= (gt.t >= t[0]) & (gt.t <= t[-1])
    yaw = np.unwrap(est.poses[:, 2])
    est_yaw = np.interp(gt.t[use], t, yaw)
    motion = gt.poses[use, 2] - e_gt[use]
    e_est = wrap_angle(est_yaw - motion)
    return {"n": int(use.sum()), "estimate_mean_rad": float(np.mean(e_est)),
            "estimate_mae_rad": float(np.mean(np.abs(e_est))),
            "gt_mean_rad": float(np.mean(e_gt[use])), "gt_mae_rad": float(np.mean(np.abs(e_gt[use])))}


def best_heading_offsets(pf, masks, poses: np.ndarray, valid=None, span: float = np.radians(20.0),
                         step: float = np.radians(1.0)) -> tuple[np.ndarray, np.ndarray]:
    """For each (BEV lane mask, pose) pair: (the particle filter ``pf``'s distance at the pose, the heading
    offset in [-span, span] (rad, grid ``step``) that minimises the distance at the pose's position; NaN
    where the heading makes no difference: no paint in the mask or in any view)."""
    offs = np.round(np.arange(-span, span + step / 2, step) / step) * step
    d0, best = np.empty(len(poses)), np.empty(len(poses))
    for i, (mask, pose) in enumerate(zip(masks, poses)):
        cand = np.repeat(np.asarray(pose, float)[None], len(offs), 0)
        cand[:, 2] += offs
        d = pf.distances(mask, cand, valid)
        d0[i] = d[np.argmin(np.abs(offs))]
        best[i] = offs[int(np.argmin(d))] if np.ptp(d) > 1e-6 else np.nan
    return d0, best


def image_check(rec, cfg, offset: float = 0.0, every: int = 1, span: float = np.radians(20.0),
                step: float = np.radians(1.0), max_gt_gap: float = 0.2) -> dict:
    """:func:`best_heading_offsets` of every ``every``-th frame of recording ``rec`` (its camera and map;
    BEV, lane and PF settings of config ``cfg``) at the GT pose interpolated at camera time + ``offset``
    (frames outside the GT or in a GT gap over ``max_gt_gap`` s are left out). Arrays per checked frame:
    ``index``, ``t`` (camera clock), ``gt`` (N, 3), ``distance``, ``best_offset`` (rad)."""
    from fgloc.bev import BevGrid, BevWarper
    from fgloc.formats import FormatError
    from fgloc.lanes import LaneDetector
    from fgloc.metrics import interpolate_poses
    from fgloc.pf import ParticleFilter

    grid = BevGrid.from_config(cfg.bev)
    warper = BevWarper(rec.camera, grid)
    lanes = LaneDetector(cfg.lanes)
    pf = ParticleFilter(cfg.pf, rec.load_map(), grid, valid=warper.valid)
    gt_at, ok = interpolate_poses(rec.groundtruth.t, rec.groundtruth.poses, rec.timestamps + offset, max_gt_gap)
    ok[np.arange(len(ok)) % every > 0] = False
    frames = []
    for i in np.flatnonzero(ok):  # only the frames checked are read; unreadable ones are left out
        try:
            frames.append(rec[int(i)])
        except FormatError as e:
            print(f"skipping unreadable frame {i}: {e}")
            rec.skipped.append(int(i))
    index = np.array([f.index for f in frames], int)  # readable frames only
    masks = [lanes.mask(warper.warp(f.image), warper.valid) for f in frames]
    d, best = best_heading_offsets(pf, masks, gt_at[index], warper.valid, span, step)
    return {"index": index, "t": rec.timestamps[index], "gt": gt_at[index], "distance": d, "best_offset": best}


def image_agreement(check: dict, keep=None, max_offset: float = np.radians(3.0)) -> dict:
    """Of the frames of :func:`image_check` the image can judge (and ``keep`` marks): how many, on how many
    the image's best heading is within ``max_offset`` of the GT's, and the mean |offset| (deg)."""
    judged = np.isfinite(check["best_offset"]) & (True if keep is None else np.asarray(keep, bool))
    off = np.abs(check["best_offset"][judged])
    return {"judged": int(judged.sum()), "agree": int((off <= max_offset + 1e-9).sum()),
            "offset_mae_deg": float(np.degrees(off.mean())) if len(off) else float("nan")}


def heading_where_image_agrees(est, check: dict, keep=None, max_offset: float = np.radians(3.0)) -> dict:
    """An estimate's heading error against the GT on the frames of :func:`image_check` where the image's
    best heading at the GT position is within ``max_offset`` of the GT's ("agrees") and on the rest, the
    estimate read at the frames' camera times (frames the image cannot judge, NaN offset, in neither).
    ``keep``: optional bool per checked frame (e.g. GT y >= 0)."""
    keep = np.ones(len(check["t"]), bool) if keep is None else np.asarray(keep, bool)
    keep = keep & np.isfinite(check["best_offset"])
    inside = (check["t"] >= est.t[0]) & (check["t"] <= est.t[-1])
    e = wrap_angle(np.interp(check["t"], est.t, np.unwrap(est.poses[:, 2])) - check["gt"][:, 2])
    agree = np.abs(check["best_offset"]) <= max_offset + 1e-9
    out = {}
    for name, sel in (("agree", keep & inside & agree), ("disagree", keep & inside & ~agree)):
        out[name] = {"n": int(sel.sum()), "heading_mae_rad": float(np.mean(np.abs(e[sel]))) if sel.any() else np.nan}
    return out


def _heading_errors(est, gt, offset: float, exclude_y_below: float | None) -> tuple[np.ndarray, np.ndarray]:
    """(|heading error| per estimate sample against ``gt`` read at estimate time + ``offset`` (rad), the
    samples scored: GT there, and GT y not below ``exclude_y_below``)."""
    from fgloc.metrics import interpolate_poses

    g, ok = interpolate_poses(gt.t, gt.poses, est.t + offset)
    if exclude_y_below is not None:
        ok &= g[:, 1] >= exclude_y_below
    return np.abs(wrap_angle(est.poses[:, 2] - g[:, 2])), ok


def worst_heading_frames(est, gt, k: int = 6, min_gap_s: float = 1.0, offset: float = 0.0,
                         exclude_y_below: float | None = 0.0) -> np.ndarray:
    """Indices into ``est`` of up to ``k`` samples with the largest heading error against ``gt`` (read at
    estimate time + ``offset``; GT y below ``exclude_y_below`` not scored), at least ``min_gap_s`` apart
    (one per bad stretch), in time order."""
    e, ok = _heading_errors(est, gt, offset, exclude_y_below)
    e = np.where(ok, e, -1.0)
    picked: list[int] = []
    for i in np.argsort(-e, kind="stable"):
        if e[i] < 0 or len(picked) == k:
            break
        if all(abs(est.t[i] - est.t[j]) >= min_gap_s for j in picked):
            picked.append(int(i))
    return np.array(sorted(picked), int)


def camera_vs_gt_figure(path, rec, cfg, est, indices, offset: float = 0.0):
    """One tile per frame index (into ``rec``): its BEV with the lane mask (white), the map's paint
    rendered at the GT pose (camera time + ``offset``; green) and at the estimate (magenta): which pose
    the camera's own view of the paint fits. Forward is up, left is left; the title gives both headings.
    Returns per tile (frame index, s from the recording's start, GT heading, estimate heading in rad)."""
    import cv2
    from matplotlib.figure import Figure

    from fgloc.bev import BevGrid, BevWarper
    from fgloc.lanes import LaneDetector
    from fgloc.metrics import interpolate_poses
    from fgloc.pf.views import MapViews

    grid = BevGrid.from_config(cfg.bev)
    warper = BevWarper(rec.camera, grid)
    lanes, views = LaneDetector(cfg.lanes), MapViews(rec.load_map(), grid)
    t = rec.timestamps[np.asarray(indices, int)]
    g, _ = interpolate_poses(rec.groundtruth.t, rec.groundtruth.poses, t + offset)
    e, _ = interpolate_poses(est.t, est.poses, t)
    fig = Figure(figsize=(2.4 * len(t), 2.6))
    for n, i in enumerate(indices):
        bev = warper.warp(rec[int(i)].image)
        grey = bev if bev.ndim == 2 else cv2.cvtColor(bev, cv2.COLOR_BGR2GRAY)
        tile = np.repeat((0.5 * grey)[..., None], 3, axis=2) / 255.0
        tile[lanes.mask(bev, warper.valid) > 0] = 1.0
        at_gt, at_est = views.render(np.vstack([g[n], e[n]])) > 0.5
        tile[at_gt] = 0.5 * tile[at_gt] + [0.0, 0.45, 0.0]
        tile[at_est] = 0.5 * tile[at_est] + [0.45, 0.0, 0.45]
        ax = fig.add_subplot(1, len(t), n + 1)
        ax.imshow(tile.clip(0, 1), origin="upper")
        ax.set_title(f"frame {int(i)}, {t[n] - rec.timestamps[0]:.1f} s\nGT {np.degrees(g[n, 2]):.0f}\u00b0, "
                     f"estimate {np.degrees(e[n, 2]):.0f}\u00b0", fontsize=7)
        ax.set_axis_off()
    fig.suptitle("lane mask (white), map at the GT pose (green), at the estimate (magenta)", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return [(int(i), float(t[n] - rec.timestamps[0]), float(g[n, 2]), float(e[n, 2])) for n, i in enumerate(indices)]


def heading_by_window(est, gt, edges, offset: float = 0.0, exclude_y_below: float | None = 0.0) -> list[dict]:
    """Per window ``[edges[k], edges[k+1])`` (s from the estimate's first stamp): frames, heading MAE (rad)
    of ``est`` against ``gt`` read at estimate time + ``offset``, and the window's share of the absolute
    heading error summed over every scored frame (GT y below ``exclude_y_below`` not scored)."""
    e, ok = _heading_errors(est, gt, offset, exclude_y_below)
    e, t = e[ok], est.t[ok] - est.t[0]
    out = []
    for a, b in zip(edges[:-1], edges[1:]):
        sel = (t >= a) & (t < b)
        out.append({"from_s": float(a), "to_s": float(b), "n": int(sel.sum()),
                    "heading_mae_rad": float(e[sel].mean()) if sel.any() else float("nan"),
                    "share": float(e[sel].sum() / e.sum()) if e.sum() > 0 else float("nan")})
    return out


def progress_by_window(est, gt, odometry, edges, offset: float = 0.0) -> list[dict]:
    """Per window ``[edges[k], edges[k+1])`` (s from the estimate's first stamp): the chord (m, straight
    distance from the window's start to its end) of the GT (read at camera time + ``offset``), of the
    ``odometry`` trajectory (VO dead reckoning, camera clock) and of ``est``, and the running sums of
    GT - odometry and estimate - odometry from the first edge: a lead (m) along the road over the
    odometry's steps, which hold their scale over seconds (a GT whose lead swings by 0.1 m while the
    odometry drives steadily has along-track noise of that size; an estimate whose lead drops stalled)."""
    from fgloc.metrics import interpolate_poses

    t = est.t[0] + np.asarray(edges, float)
    chords = {name: np.linalg.norm(np.diff(interpolate_poses(traj.t, traj.poses, t + dt)[0][:, :2], axis=0), axis=1)
              for name, traj, dt in (("gt", gt, offset), ("odometry", odometry, 0.0), ("estimate", est, 0.0))}
    gt_lead = np.cumsum(chords["gt"] - chords["odometry"])
    est_lead = np.cumsum(chords["estimate"] - chords["odometry"])
    return [{"from_s": float(a), "to_s": float(b), "gt_m": float(chords["gt"][k]),
             "odometry_m": float(chords["odometry"][k]), "estimate_m": float(chords["estimate"][k]),
             "gt_lead_m": float(gt_lead[k]), "estimate_lead_m": float(est_lead[k])}
            for k, (a, b) in enumerate(zip(edges[:-1], edges[1:]))]


if __name__ == "__main__":
    import argparse

    from fgloc.formats.recording import read_recording
    from fgloc.formats.trajectory import read_tum

    ap = argparse.ArgumentParser(description="an estimate's heading vs the GT's motion direction (GT y >= 0)")
    ap.add_argument("estimate", help="TUM trajectory")
    ap.add_argument("recording", help="recording folder with groundtruth.tum")
    ap.add_argument("--chord", type=int, default=2, help="GT samples either side for the motion direction")
    ap.add_argument("--offset", type=float, default=0.0, help="s added to the estimate's times (camera -> GT clock)")
    ap.add_argument("--image", metavar="CONFIG", help="also the image check with this pipeline config "
                    "(the recording's camera and map), on the camera frames, GT read at camera time + offset")
    ap.add_argument("--every", type=int, default=1, help="image check on every n-th frame")
    ap.add_argument("--figure", metavar="PNG", help="with --image: the frames of the largest heading errors "
                    "(1 s apart), lane mask against the map at the GT pose and at the estimate")
    ap.add_argument("--windows", help="comma-separated window edges, s from the estimate's start: the heading "
                    "error per window and its share of the whole (camera clock + --offset, GT y >= 0)")
    ap.add_argument("--odometry", metavar="TUM", help="with --windows: also the distance the GT, this odometry "
                    "trajectory (fgloc odometry) and the estimate cover per window, and their leads over it")
    args = ap.parse_args()
    est, rec = read_tum(args.estimate), read_recording(args.recording)
    r = estimate_heading_vs_motion(est, rec.groundtruth, lambda p: p[:, 1] >= 0.0, chord=args.chord,
                                   offset=args.offset)
    print(f"{r['n']} GT samples (y >= 0, heading within 30 deg of the motion, chord {args.chord}): vs the GT motion "
          f"direction, estimate heading mean {r['estimate_mean_rad']:+.3f} rad, MAE {r['estimate_mae_rad']:.3f}; "
          f"GT heading mean {r['gt_mean_rad']:+.3f}, MAE {r['gt_mae_rad']:.3f}")
    if args.windows:
        for w in heading_by_window(est, rec.groundtruth, [float(x) for x in args.windows.split(",")], args.offset):
            print(f"  {w['from_s']:5.1f}-{w['to_s']:5.1f} s: {w['n']:4d} frames, heading MAE {w['heading_mae_rad']:.3f} "
                  f"rad, {100 * w['share']:.0f} % of the error sum")
    if args.odometry and not args.windows:
        ap.error("--odometry needs --windows")
    if args.odometry:
        print("  window s      GT m  odometry m  estimate m | lead over the odometry: GT m  estimate m")
        for w in progress_by_window(est, rec.groundtruth, read_tum(args.odometry),
                                    [float(x) for x in args.windows.split(",")], args.offset):
            print(f"  {w['from_s']:5.2f}-{w['to_s']:5.2f}  {w['gt_m']:6.3f}  {w['odometry_m']:10.3f}  "
                  f"{w['estimate_m']:10.3f} | {w['gt_lead_m']:+26.3f}  {w['estimate_lead_m']:+10.3f}")
    if args.figure and not args.image:
        ap.error("--figure needs --image CONFIG (the BEV and lane settings)")
    if args.image:
        from fgloc.config import load_config
        if args.figure:
            worst = worst_heading_frames(est, rec.groundtruth, offset=args.offset)
            frames = [int(np.argmin(np.abs(rec.timestamps - est.t[i]))) for i in worst]
            for i, ts, hg, he in camera_vs_gt_figure(args.figure, rec, load_config(args.image), est, frames,
                                                     args.offset):
                print(f"frame {i} ({ts:.1f} s): GT heading {np.degrees(hg):.0f} deg, estimate {np.degrees(he):.0f}")
            print(f"wrote {args.figure}")
        c = image_check(rec, load_config(args.image), args.offset, args.every)
        keep = c["gt"][:, 1] >= 0.0
        h, a = heading_where_image_agrees(est, c, keep), image_agreement(c, keep)
        print(f"image check, {a['judged']} frames with GT y >= 0 and paint: the best heading at the GT position is "
              f"within 3 deg of the GT's on {a['agree']} (MAE of the offset {a['offset_mae_deg']:.1f} deg); "
              f"estimate heading MAE there {h['agree']['heading_mae_rad']:.3f} rad, on the other "
              f"{h['disagree']['n']} {h['disagree']['heading_mae_rad']:.3f} rad")
