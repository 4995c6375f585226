"""KITTI odometry clip -> SPEC recording folder (written outside the repository).

    python tools/convert_kitti.py ../shared/data/kitti-odometry-01-clip --out /tmp/kitti01

Camera: K from ``P0`` of ``calib.txt`` (rectified images, no distortion), mounted 1.65 m above the road
(KITTI setup). The vehicle reference point is the ground point under the camera (x = y = 0). Pitch and
yaw of the camera relative to the direction of travel come from the ground truth: the median, over
frame pairs that move more than 0.5 m, of the motion direction seen in the camera frame (the car
drives along its own x axis; the chord between two frames is seen from both ends and averaged). Roll stays 0.

Ground truth: ``poses.txt`` (camera-to-world, world = first camera frame: x right, y down, z forward)
becomes the vehicle pose on the ground plane: the map frame is the first vehicle frame (camera-0
turned by the mounting pitch and yaw, so x = forward, y = left along the road plane, z up), and each
pose is the camera's position and the vehicle's heading in it (the vehicle frame is the camera frame
turned by the same mounting). Frames are symlinked (never
copied); timestamps at 10 Hz.
"""
from __future__ import annotations

import argparse
import csv
import os
import sys
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from fgloc.camera import vehicle_from_camera  # noqa: E402
from fgloc.formats.camera import CameraModel, Extrinsics, write_camera  # noqa: E402
from fgloc.formats.trajectory import Trajectory, write_tum  # noqa: E402

CAMERA_HEIGHT = 1.65  # m, KITTI camera above the road
FPS = 10.0


def read_calib_p0(path: Path) -> np.ndarray:
    """P0 (3x4): the line labelled ``P0:``, or the first line when the labels are absent."""
    lines = [ln.split() for ln in path.read_text().splitlines() if ln.strip()]
    for words in lines:
        if words[0] == "P0:":
            words = words[1:]
            break
    else:
        if not lines or lines[0][0].endswith(":"):
            raise ValueError(f"{path}: no 'P0:' line")
        words = lines[0]
    if len(words) != 12:
        raise ValueError(f"{path}: P0 must hold 12 numbers, got {len(words)}")
    return np.array([float(v) for v in words]).reshape(3, 4)


def read_poses(path: Path) -> np.ndarray:
    """(N, 4, 4) camera-to-world."""
    rows = np.loadtxt(path, ndmin=2)
    if rows.shape[1] != 12:
        raise ValueError(f"{path}: each line must hold 12 numbers (3x4 pose), got {rows.shape[1]}")
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, :] = rows.reshape(-1, 3, 4)
    return T


def mounting_from_motion(T: np.ndarray, min_step: float = 0.5) -> tuple[float, float]:
    """(pitch, yaw) of the camera relative to the direction of travel, rad (SPEC signs: pitch > 0 = down,
    yaw > 0 = camera turned left), from the motion direction expressed in the camera frame."""
    d = T[1:, :3, 3] - T[:-1, :3, 3]
    moving = np.linalg.norm(d, axis=1) > min_step
    if not moving.any():
        return 0.0, 0.0
    # direction in the camera frame, averaged over both ends of each pair (a chord of a curve lies
    # half-way between the headings at its ends)
    dc = (np.einsum("nji,nj->ni", T[:-1, :3, :3], d) + np.einsum("nji,nj->ni", T[1:, :3, :3], d))[moving]
    dc /= np.linalg.norm(dc, axis=1, keepdims=True)
    pitch = np.median(np.arctan2(-dc[:, 1], np.hypot(dc[:, 0], dc[:, 2])))  # motion appears up = camera down
    yaw = np.median(np.arctan2(dc[:, 0], dc[:, 2]))  # motion appears right = camera turned left
    return float(pitch), float(yaw)


def ground_poses(T: np.ndarray, pitch: float, yaw: float) -> np.ndarray:
    """(N, 3) vehicle x, y, yaw on the road plane; map frame = the first vehicle frame (x fwd, y left)."""
    R_vc, _ = vehicle_from_camera(Extrinsics(pitch=pitch, yaw=yaw))  # camera axes -> vehicle (road) axes
    p = T[:, :3, 3] @ R_vc.T  # camera positions in road coordinates
    R_vv = R_vc @ T[:, :3, :3] @ R_vc.T  # vehicle k -> vehicle 0 rotation
    return np.column_stack([p[:, 0], p[:, 1], np.arctan2(R_vv[:, 1, 0], R_vv[:, 0, 0])])


def convert(src: Path, out: Path, overwrite: bool = False) -> Path:
    src, out = Path(src), Path(out)
    images = sorted((src / "image_l").glob("*.png"))
    if not images:
        raise FileNotFoundError(f"{src / 'image_l'}: no PNG frames")
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"{out} exists and is not empty (pass --overwrite)")
    repo = Path(__file__).resolve().parents[1]
    if repo in out.resolve().parents or out.resolve() == repo:
        raise ValueError(f"{out} is inside the repository; write the recording elsewhere (e.g. /tmp/kitti01)")
    P0 = read_calib_p0(src / "calib.txt")
    T = read_poses(src / "poses.txt")
    if len(T) < len(images):
        raise ValueError(f"{src / 'poses.txt'}: {len(T)} poses for {len(images)} frames")
    T = T[:len(images)]
    pitch, yaw = mounting_from_motion(T)
    import cv2

    h, w = cv2.imread(str(images[0]), cv2.IMREAD_UNCHANGED).shape[:2]
    cam = CameraModel(w, h, P0[:, :3].copy(), extrinsics=Extrinsics(0.0, 0.0, CAMERA_HEIGHT, 0.0, pitch, yaw))
    (out / "frames").mkdir(parents=True, exist_ok=True)
    for i, img in enumerate(images):
        link = out / "frames" / f"{i:06d}.png"
        if link.is_symlink() or link.exists():
            link.unlink()
        os.symlink(img.resolve(), link)
    t = np.arange(len(images)) / FPS
    write_camera(cam, out / "camera.yaml", comment=(
        f"KITTI P0 intrinsics; camera {CAMERA_HEIGHT} m above the road, pitch/yaw from the ground-truth motion\n"
        f"(pitch {np.degrees(pitch):.2f} deg, yaw {np.degrees(yaw):.2f} deg); reference point under the camera"))
    with (out / "timestamps.csv").open("w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(["frame", "t"])
        wr.writerows([i, f"{ti:.6f}"] for i, ti in enumerate(t))
    poses = ground_poses(T, pitch, yaw)
    write_tum(Trajectory(t, poses), out / "groundtruth.tum", header="t x y z qx qy qz qw (KITTI GT on the road plane)")
    rec = {"name": out.name, "camera": "camera.yaml", "frames": "frames/", "timestamps": "timestamps.csv",
           "groundtruth": "groundtruth.tum", "start_pose": [float(v) for v in poses[0]],
           "start_sigma": [0.5, 0.5, 0.05]}
    (out / "recording.yaml").write_text(
        f"# converted from {src} by tools/convert_kitti.py (KITTI: CC BY-NC-SA 3.0)\n"
        + yaml.safe_dump(rec, sort_keys=False, default_flow_style=None), encoding="utf-8")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src", type=Path, help="KITTI clip folder (calib.txt, poses.txt, image_l/)")
    ap.add_argument("--out", type=Path, required=True, help="recording folder to write (outside the repo)")
    ap.add_argument("--overwrite", action="store_true")
    args = ap.parse_args()
    out = convert(args.src, args.out, args.overwrite)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
