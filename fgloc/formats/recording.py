"""Recording folder (``recording.yaml``, SPEC.md): camera, frames (image folder or video), timestamps,
optional ground truth, map, start pose and wheel odometry.

Frames are read lazily. A frame that cannot be read is reported (logged with its index and file) and
skipped by :meth:`Recording.frames`, counted in ``Recording.skipped``, never replaced by another frame.
"""
from __future__ import annotations

import csv
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Protocol

import cv2
import numpy as np
import yaml

from . import FormatError, load_yaml, number_list, require
from .camera import CameraModel, read_camera, write_camera
from .trajectory import Trajectory, read_tum, write_tum

log = logging.getLogger(__name__)
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


@dataclass
class Frame:
    index: int
    t: float
    image: np.ndarray  # BGR uint8 (or grayscale for grayscale cameras)


class FrameSource(Protocol):
    def __len__(self) -> int: ...
    def read(self, i: int) -> np.ndarray | None: ...
    def describe(self, i: int) -> str: ...


class ImageFolder:
    """Images of a folder, ordered by file name."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)

    def __len__(self) -> int:
        return len(self.files)

    def read(self, i: int) -> np.ndarray | None:
        return cv2.imread(str(self.files[i]), cv2.IMREAD_UNCHANGED)

    def describe(self, i: int) -> str:
        return str(self.files[i])


class VideoFile:
    """Frames of a video file; sequential reads are cheap, random access seeks."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            raise FormatError(self.path, "video file cannot be opened")
        self._n = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT))
        self.fps = float(self._cap.get(cv2.CAP_PROP_FPS)) or 30.0
        self._next = 0

    def __len__(self) -> int:
        return self._n

    def read(self, i: int) -> np.ndarray | None:
        if i != self._next:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, i)
        ok, img = self._cap.read()
        self._next = i + 1
        return img if ok else None

    def describe(self, i: int) -> str:
        return f"{self.path} frame {i}"


@dataclass
class Recording:
    root: Path
    name: str
    camera: CameraModel
    source: FrameSource
    timestamps: np.ndarray                       # (N,) seconds, strictly increasing
    groundtruth: Trajectory | None = None
    map_path: Path | None = None                 # the map folder
    start_pose: np.ndarray | None = None         # (3,) map frame
    start_sigma: np.ndarray | None = None        # (3,) std of x, y, yaw
    odometry: np.ndarray | None = None           # (M, 3) t, v, omega
    skipped: list[int] = field(default_factory=list)  # indices of frames that could not be read

    def __len__(self) -> int:
        return len(self.timestamps)

    def __getitem__(self, i: int) -> Frame:
        """Frame ``i``; raises FormatError where it cannot be read."""
        if not -len(self) <= i < len(self):
            raise IndexError(i)
        i %= len(self)
        img = self.source.read(i)
        if img is None or img.size == 0:
            raise FormatError(self.source.describe(i), f"frame {i} cannot be read")
        return Frame(i, float(self.timestamps[i]), img)

    def frames(self, start: int = 0, stop: int | None = None) -> Iterator[Frame]:
        """Readable frames in order; unreadable ones are logged, counted in ``skipped`` and left out."""
        for i in range(start, len(self) if stop is None else min(stop, len(self))):
            try:
                yield self[i]
            except FormatError as e:
                log.warning("skipping unreadable frame %d: %s", i, e)
                self.skipped.append(i)

    def load_map(self):
        from .maps import read_map
        if self.map_path is None:
            raise FormatError(self.root / "recording.yaml", "no 'map' given for this recording")
        return read_map(self.map_path)


def read_timestamps(path: Path) -> np.ndarray:
    if not path.is_file():
        raise FormatError(path, "timestamps file does not exist")
    with path.open(newline="", encoding="utf-8", errors="replace") as f:
        rows = list(csv.reader(f))
    if not rows or [h.strip() for h in rows[0]] != ["frame", "t"]:
        raise FormatError(path, "header must be 'frame,t'")
    ts = []
    for rowno, row in enumerate(rows[1:], 2):
        if not row:
            continue
        if len(row) != 2:
            raise FormatError(path, f"row {rowno}: expected 2 values 'frame,t', got {len(row)}")
        try:
            k, t = int(row[0]), float(row[1])
        except ValueError:
            raise FormatError(path, f"row {rowno}: not a number in {row!r}") from None
        if k != len(ts):
            raise FormatError(path, f"row {rowno}: frame index {k}, expected {len(ts)}")
        if not np.isfinite(t):
            raise FormatError(path, f"row {rowno}: timestamp is not finite")
        if ts and t <= ts[-1]:
            raise FormatError(path, f"row {rowno}: timestamp {t} is not after the previous one ({ts[-1]}); "
                                    "timestamps must be strictly increasing")
        ts.append(t)
    return np.array(ts, float)


def read_odometry(path: Path) -> np.ndarray:
    if not path.is_file():
        raise FormatError(path, "odometry file does not exist")
    with path.open(newline="", encoding="utf-8", errors="replace") as f:
        rows = list(csv.reader(f))
    if not rows or [h.strip() for h in rows[0]] != ["t", "v", "omega"]:
        raise FormatError(path, "header must be 't,v,omega'")
    out = []
    for rowno, row in enumerate(rows[1:], 2):
        if not row:
            continue
        try:
            v = [float(x) for x in row]
        except ValueError:
            raise FormatError(path, f"row {rowno}: not a number in {row!r}") from None
        if len(v) != 3:
            raise FormatError(path, f"row {rowno}: expected 3 values 't,v,omega', got {len(v)}")
        if out and v[0] <= out[-1][0]:
            raise FormatError(path, f"row {rowno}: timestamp {v[0]} does not increase")
        out.append(v)
    return np.array(out, float).reshape(-1, 3)


def read_recording(path: str | Path) -> Recording:
    """Open a recording folder (or its ``recording.yaml``); frames stay on disk until read."""
    path = Path(path)
    yml = path / "recording.yaml" if path.is_dir() else path
    root = yml.parent
    d = load_yaml(yml)
    name = str(d.get("name") or root.name)
    camera = read_camera(root / require(d, "camera", yml, str))
    frames_path = root / require(d, "frames", yml, str)
    if frames_path.is_dir():
        source: FrameSource = ImageFolder(frames_path)
    elif frames_path.is_file():
        source = VideoFile(frames_path)
    else:
        raise FormatError(yml, f"field 'frames': {frames_path} is neither a folder nor a video file")
    ts = read_timestamps(root / require(d, "timestamps", yml, str))
    if len(source) != len(ts):
        raise FormatError(yml, f"field 'frames': {len(source)} frames but {len(ts)} timestamps")
    gt = read_tum(root / require(d, "groundtruth", yml, str)) if d.get("groundtruth") else None
    map_path = None
    if d.get("map"):
        mp = (root / require(d, "map", yml, str)).resolve()
        map_path = mp.parent if mp.suffix in (".yaml", ".yml") else mp
        if not (map_path / "map.yaml").is_file():
            raise FormatError(yml, f"field 'map': {mp} does not exist")
    start_pose = number_list(d, "start_pose", yml, length=3, required=False)
    start_sigma = number_list(d, "start_sigma", yml, length=3, required=False)
    if start_sigma is not None and min(start_sigma) <= 0:
        raise FormatError(yml, f"field 'start_sigma' must be positive, got {start_sigma}")
    odo = read_odometry(root / require(d, "odometry", yml, str)) if d.get("odometry") else None
    return Recording(root, name, camera, source, ts, gt, map_path,
                     None if start_pose is None else np.array(start_pose),
                     None if start_sigma is None else np.array(start_sigma), odo)


class RecordingWriter:
    """Writes a recording folder frame by frame (images as PNG or JPEG), then its YAML and CSVs."""

    def __init__(self, folder: str | Path, camera: CameraModel, name: str | None = None,
                 image_format: str = "png", jpeg_quality: int = 90):
        self.folder = Path(folder)
        (self.folder / "frames").mkdir(parents=True, exist_ok=True)
        self.camera = camera
        self.name = name or self.folder.name
        self.ext = "." + image_format.lower().lstrip(".")
        self.params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if self.ext in (".jpg", ".jpeg") else []
        self.timestamps: list[float] = []

    def add(self, image: np.ndarray, t: float) -> None:
        if self.timestamps and t <= self.timestamps[-1]:
            raise ValueError(f"timestamp {t} does not increase")
        path = self.folder / "frames" / f"{len(self.timestamps):06d}{self.ext}"
        if not cv2.imwrite(str(path), image, self.params):
            raise OSError(f"could not write {path}")
        self.timestamps.append(float(t))

    def close(self, groundtruth: Trajectory | None = None, map_path: str | Path | None = None,
              start_pose=None, start_sigma=None, odometry: np.ndarray | None = None,
              extra: dict | None = None) -> Path:
        write_camera(self.camera, self.folder / "camera.yaml")
        with (self.folder / "timestamps.csv").open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["frame", "t"])
            w.writerows([i, f"{t:.6f}"] for i, t in enumerate(self.timestamps))
        d: dict = {"name": self.name, "camera": "camera.yaml", "frames": "frames/",
                   "timestamps": "timestamps.csv"}
        if groundtruth is not None:
            write_tum(groundtruth, self.folder / "groundtruth.tum", header="t x y z qx qy qz qw (ground truth)")
            d["groundtruth"] = "groundtruth.tum"
        if map_path is not None:
            mp = Path(map_path).resolve()
            mp = mp / "map.yaml" if mp.is_dir() else mp
            d["map"] = _relpath(mp, self.folder.resolve())
        if start_pose is not None:
            d["start_pose"] = [float(v) for v in start_pose]
        if start_sigma is not None:
            d["start_sigma"] = [float(v) for v in start_sigma]
        if odometry is not None:
            with (self.folder / "odometry.csv").open("w", newline="") as f:
                w = csv.writer(f)
                w.writerow(["t", "v", "omega"])
                w.writerows([f"{a:.6f}", f"{b:.6f}", f"{c:.6f}"] for a, b, c in odometry)
            d["odometry"] = "odometry.csv"
        if extra:
            d.update(extra)
        (self.folder / "recording.yaml").write_text(
            yaml.safe_dump(d, sort_keys=False, default_flow_style=None), encoding="utf-8")
        return self.folder


def _relpath(target: Path, start: Path) -> str:
    import os
    return os.path.relpath(target, start)
