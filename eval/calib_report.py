"""Duckietown camera calibration report: the on-line calibration's correction and two independent checks.

1. Paint alignment: the map's tape (``map/lanes.png``) projected into undistorted frames at the ground-truth
   poses (GT y >= 0 only, see the data README); contrast = mean grey on predicted paint minus off paint, in
   the ground band 2z..12z ahead, and how often the prediction beats the same prediction shifted 5 cm
   sideways (as /work/shared/tools/check_recording.py does at car scale).
2. Lane width in the BEV: per BEV row, the gap between the yellow centre tape's inner edge and the white
   border tape's inner edge, on frames where the robot drives straight; the map says 0.21 m, and with a
   correct pitch it is the same near and far.

Run: ``python eval/calib_report.py [--recalibrate] [--search] [--sweep] [--sim N --conditions PRESET]`` (``--recalibrate`` reruns
the calibration instead of reading the shipped ``configs/cameras/duckietown-autobot04.yaml``; ``--search`` adds the pitch/yaw that fit
the map best at the GT poses, a third independent figure; ``--sweep`` the estimate's dependence on the
largest pair rotation admitted; ``--sim N``
instead simulates N frames of ``maps/rdw-practice`` and prints the errors left after starting 2 degrees off in
pitch, then in yaw).
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from fgloc.bev import BevGrid, BevWarper
from fgloc.camera import image_from_ground, undistort_image
from fgloc.formats.camera import CameraModel, read_camera
from fgloc.formats.maps import read_map
from fgloc.formats.recording import Recording, read_recording
from fgloc.geometry import inverse, to_matrix

DATA = Path(os.environ.get("FGLOC_DATA", REPO.parent / "shared" / "data")) / "duckietown-autobot04"
SHIPPED = REPO / "configs" / "cameras" / "duckietown-autobot04.yaml"
GRID = BevGrid(0.10, 0.40, 0.25, 0.002)  # Duckiebot BEV for the lane-width check, 2 mm/px
LANE_WIDTH = 0.21  # m between the tape inner edges (map.yaml)


def gt_at(rec: Recording, k: int, max_dt: float = 0.05) -> np.ndarray | None:
    """GT pose nearest frame k's time, or None when farther than ``max_dt`` s."""
    gt = rec.groundtruth
    j = int(np.argmin(np.abs(gt.t - rec.timestamps[k])))
    return gt.poses[j] if abs(gt.t[j] - rec.timestamps[k]) <= max_dt else None


def paint_scores(rec: Recording, cam: CameraModel, frames: list[int], shift: float = 0.05) -> tuple[float, float]:
    """(median paint contrast in grey levels, fraction of frames beating +-``shift`` m sideways)."""
    lanes = read_map(rec.map_path)
    img_map, res, (x0, y0) = lanes.image, lanes.resolution, lanes.origin[:2]
    # map raster pixel (col, row) -> map metres
    P = np.array([[res, 0, x0 + 0.5 * res], [0, -res, y0 + (img_map.shape[0] - 0.5) * res], [0, 0, 1]])
    H_ig = image_from_ground(cam)
    z = cam.extrinsics.z
    v, u = np.mgrid[0:cam.height, 0:cam.width]
    g = np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3) @ np.linalg.inv(H_ig).T
    near = ((g[:, 2] > 0) & (g[:, 0] / np.where(g[:, 2] > 0, g[:, 2], 1) > 2 * z)
            & (g[:, 0] / np.where(g[:, 2] > 0, g[:, 2], 1) < 12 * z)).reshape(cam.height, cam.width)
    contrasts, wins = [], 0
    for k in frames:
        pose = gt_at(rec, k)
        gray = undistort_image(cam, cv2.cvtColor(rec[k].image, cv2.COLOR_BGR2GRAY)).astype(np.float32)
        scores = []
        for dy in (0.0, shift, -shift):
            p = pose.copy()
            p[:2] += dy * np.array([-np.sin(p[2]), np.cos(p[2])])
            M = H_ig @ to_matrix(inverse(p)) @ P  # map raster -> image
            pred = cv2.warpPerspective(img_map, M, (cam.width, cam.height), flags=cv2.INTER_LINEAR)
            on, off = near & (pred > 127), near & (pred < 10)
            scores.append(gray[on].mean() - gray[off].mean() if on.sum() > 50 else -1e9)
        contrasts.append(scores[0])
        wins += scores[0] > max(scores[1:])
    return float(np.median(contrasts)), wins / len(frames)


def lane_widths(rec: Recording, cam: CameraModel, frames: list[int]) -> tuple[float, float, int]:
    """Median lane width (m) in the near and far halves of the BEV rows, and the number of rows measured."""
    warper = BevWarper(cam, GRID)
    near, far = [], []
    for k in frames:
        hsv = cv2.cvtColor(warper.warp(rec[k].image), cv2.COLOR_BGR2HSV)
        h, s, val = hsv[..., 0], hsv[..., 1], hsv[..., 2]
        yellow = (h >= 15) & (h <= 40) & (s > 90) & (val > 90) & warper.valid
        white = (s < 60) & (val > 150) & warper.valid
        for r in range(GRID.height):
            yc = np.flatnonzero(yellow[r])
            if len(yc) < 3:
                continue
            right = yc.max()  # inner (right) edge of the yellow tape; the robot drives right of it
            wc = np.flatnonzero(white[r, right + 1:])
            if len(wc) < 3:
                continue
            width = wc.min() * GRID.resolution
            if 0.1 < width < 0.35:
                (near if r >= GRID.height // 2 else far).append(width)
    return float(np.median(near)), float(np.median(far)), len(near) + len(far)


def sim_report(n: int, conditions: str) -> int:
    import tempfile

    from fgloc.autocalib import calibrate_from_motion
    from fgloc.sim import simulate
    with tempfile.TemporaryDirectory() as tmp:
        rec = read_recording(simulate(REPO / "maps" / "rdw-practice", Path(tmp) / "rec", conditions=conditions,
                                      seed=0, max_frames=n, progress=False))
        e0 = rec.camera.extrinsics
        for dp, dy in ((2.0, 0.0), (0.0, 2.0)):
            wrong = rec.camera.with_extrinsics(pitch=e0.pitch + np.radians(dp), yaw=e0.yaw + np.radians(dy))
            r = calibrate_from_motion(rec, wrong)
            e = r.camera.extrinsics
            print(f"sim {conditions} {n} frames, start pitch {dp:+.0f} yaw {dy:+.0f} deg: error after "
                  f"pitch {np.degrees(e.pitch - e0.pitch):+.3f} yaw {np.degrees(e.yaw - e0.yaw):+.3f} deg "
                  f"({r.n_inliers}/{r.n_pairs} pairs)")
    return 0


def rotation_sweep(rec: Recording, cam: CameraModel) -> None:
    """How the estimate depends on the largest pair rotation admitted (one BEV step at ``cam``)."""
    from fgloc.autocalib import BevPairEstimator, angles_from_direction, default_grid, robust_mean_angles, track_pairs
    pairs = track_pairs(rec.frames(), cam, total=len(rec), progress=True)
    for deg in (0.5, 1.0, 2.0, 3.0, 5.0, 8.0):
        est = BevPairEstimator(cam, default_grid(cam), max_rotation=np.radians(deg), motion="affine")
        ang = np.array([angles_from_direction(d, cam.extrinsics.roll) for p in pairs
                        if (d := est.direction(p)) is not None])
        mean, std, keep = robust_mean_angles(ang)
        se = np.degrees(std) / np.sqrt(keep.sum())
        print(f"max_rotation {deg:3.1f} deg: pitch {np.degrees(mean[0]):6.2f} +- {se[0]:.2f}  yaw "
              f"{np.degrees(mean[1]):6.2f} +- {se[1]:.2f} deg  ({keep.sum()}/{len(ang)} pairs)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recalibrate", action="store_true", help="rerun calibrate_from_motion on the recording")
    ap.add_argument("--camera", type=Path, default=SHIPPED, help="calibrated camera.yaml to check")
    ap.add_argument("--search", action="store_true",
                    help="also grid-search pitch/yaw (0.5 deg) for the best paint contrast at the GT poses")
    ap.add_argument("--sweep", action="store_true",
                    help="one BEV step at the calibrated camera for several max_rotation thresholds")
    ap.add_argument("--sim", type=int, default=0, help="simulate this many frames of maps/rdw-practice instead")
    ap.add_argument("--conditions", default="realistic", help="simulator conditions preset for --sim")
    args = ap.parse_args()
    if args.sim:
        return sim_report(args.sim, args.conditions)
    if not DATA.exists():
        print(f"real data {DATA} is absent (set FGLOC_DATA)")
        return 1
    rec = read_recording(DATA)
    before = rec.camera
    if args.recalibrate:
        from fgloc.autocalib import calibrate_from_motion
        result = calibrate_from_motion(rec, progress=True)
        after = result.camera
        print("calibration:", result.summary())
        for h in result.history:
            print(f"  {h.stage:8s} pitch {np.degrees(h.pitch):7.3f} yaw {np.degrees(h.yaw):7.3f} deg  "
                  f"pairs {h.n_inliers}/{h.n_pairs}  spread {np.degrees(h.pitch_std):.2f}/{np.degrees(h.yaw_std):.2f} deg")
    else:
        after = read_camera(args.camera)
    ok = [k for k in range(0, len(rec), 8) if (p := gt_at(rec, k)) is not None and p[1] >= 0]
    gt = rec.groundtruth
    yaw = np.unwrap(gt.poses[:, 2])
    rate = np.abs(np.gradient(yaw, gt.t))
    straight = [k for k in ok if rate[np.argmin(np.abs(gt.t - rec.timestamps[k]))] < np.radians(10)]
    print(f"frames: {len(ok)} with GT y >= 0 (every 8th), {len(straight)} of them driving straight")
    print(f"{'camera':>10s} {'pitch':>8s} {'yaw':>8s} {'contrast':>9s} {'beats 5cm':>10s} "
          f"{'lane near':>10s} {'lane far':>9s} (map {LANE_WIDTH:.3f} m)")
    for name, cam in (("before", before), ("after", after)):
        c, w = paint_scores(rec, cam, ok)
        wn, wf, n = lane_widths(rec, cam, straight)
        e = cam.extrinsics
        print(f"{name:>10s} {np.degrees(e.pitch):8.2f} {np.degrees(e.yaw):8.2f} {c:9.1f} {w:10.0%} "
              f"{wn:10.3f} {wf:9.3f}   ({n} rows)")
    if args.sweep:
        rotation_sweep(rec, after)
    if args.search:
        sub = ok[::2]
        best = max((paint_scores(rec, before.with_extrinsics(pitch=np.radians(p), yaw=np.radians(y)), sub)[0], p, y)
                   for p in np.arange(16.0, 21.01, 0.5) for y in np.arange(4.0, 11.01, 0.5))
        print(f"map-fit search ({len(sub)} frames, 0.5 deg grid): best contrast {best[0]:.1f} at pitch {best[1]:.1f} "
              f"yaw {best[2]:.1f} deg (GT headings carry their own error)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
