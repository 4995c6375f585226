"""Trajectories: TUM text (``t x y z qx qy qz qw``) and the covariance CSV beside it (SPEC.md)."""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np

from ..geometry import quat_to_yaw, wrap_angle, yaw_to_quat
from . import FormatError

COV_HEADER = ["t", "x", "y", "yaw", "cov_xx", "cov_xy", "cov_xyaw", "cov_yy", "cov_yyaw", "cov_yawyaw"]
_UPPER = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]


@dataclass
class Trajectory:
    """Planar poses in the map frame, with optional 3x3 covariances (x, y, yaw)."""

    t: np.ndarray                 # (N,) seconds, strictly increasing
    poses: np.ndarray             # (N, 3) x, y, yaw
    cov: np.ndarray | None = None  # (N, 3, 3)

    def __post_init__(self):
        self.t = np.asarray(self.t, float).reshape(-1)
        self.poses = np.asarray(self.poses, float).reshape(-1, 3)
        if len(self.t) != len(self.poses):
            raise ValueError(f"{len(self.t)} stamps but {len(self.poses)} poses")
        if self.cov is not None:
            self.cov = np.asarray(self.cov, float).reshape(-1, 3, 3)
            if len(self.cov) != len(self.t):
                raise ValueError(f"{len(self.t)} stamps but {len(self.cov)} covariances")

    def __len__(self) -> int:
        return len(self.t)

    @property
    def xy(self) -> np.ndarray:
        return self.poses[:, :2]

    @property
    def yaw(self) -> np.ndarray:
        return self.poses[:, 2]

    def path_length(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.xy, axis=0), axis=1)))

    def subset(self, mask) -> "Trajectory":
        return Trajectory(self.t[mask], self.poses[mask], None if self.cov is None else self.cov[mask])


def _tum_line(t: float, pose) -> str:
    q = yaw_to_quat(pose[2])
    return f"{t:.6f} {pose[0]:.6f} {pose[1]:.6f} 0 {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}\n"


def _cov_row(t: float, pose, cov) -> list[str]:
    return [f"{t:.6f}", f"{pose[0]:.6f}", f"{pose[1]:.6f}", f"{pose[2]:.9f}"] + [
        f"{cov[i, j]:.9g}" for i, j in _UPPER]


def cov_path_for(tum_path: str | Path) -> Path:
    """The covariance CSV that sits beside a TUM file: ``name.tum`` -> ``name.csv``."""
    return Path(tum_path).with_suffix(".csv")


def read_tum(path: str | Path) -> Trajectory:
    """Read a TUM file; yaw is taken from the quaternion. Loads a covariance CSV beside it if present."""
    path = Path(path)
    if not path.is_file():
        raise FormatError(path, "file does not exist")
    ts, poses = [], []
    for lineno, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != 8:
            raise FormatError(path, f"line {lineno}: expected 8 values 't x y z qx qy qz qw', got {len(parts)}")
        try:
            v = [float(p) for p in parts]
        except ValueError:
            raise FormatError(path, f"line {lineno}: not a number in {line!r}") from None
        if not np.all(np.isfinite(v)):
            raise FormatError(path, f"line {lineno}: non-finite value in {line!r}")
        q = np.array(v[4:8])
        if np.linalg.norm(q) < 1e-9:
            raise FormatError(path, f"line {lineno}: zero quaternion")
        if ts and v[0] <= ts[-1]:
            raise FormatError(path, f"line {lineno}: timestamp {v[0]} does not increase (previous {ts[-1]})")
        ts.append(v[0])
        poses.append((v[1], v[2], float(quat_to_yaw(q / np.linalg.norm(q)))))
    traj = Trajectory(np.array(ts), np.array(poses).reshape(-1, 3))
    cp = cov_path_for(path)
    if cp.is_file() and cp != path:
        cov_traj = read_cov_csv(cp)
        if len(cov_traj) == len(traj) and np.allclose(cov_traj.t, traj.t, atol=1e-5):
            traj.cov = cov_traj.cov
    return traj


def read_cov_csv(path: str | Path) -> Trajectory:
    path = Path(path)
    if not path.is_file():
        raise FormatError(path, "file does not exist")
    with path.open(newline="", encoding="utf-8", errors="replace") as f:
        rows = list(csv.reader(f))
    if not rows or [h.strip() for h in rows[0]] != COV_HEADER:
        raise FormatError(path, f"header must be {','.join(COV_HEADER)}")
    ts, poses, covs = [], [], []
    for rowno, row in enumerate(rows[1:], 2):
        if not row:
            continue
        if len(row) != len(COV_HEADER):
            raise FormatError(path, f"row {rowno}: expected {len(COV_HEADER)} values, got {len(row)}")
        try:
            v = [float(x) for x in row]
        except ValueError:
            raise FormatError(path, f"row {rowno}: not a number in {row!r}") from None
        if ts and v[0] <= ts[-1]:
            raise FormatError(path, f"row {rowno}: timestamp {v[0]} does not increase (previous {ts[-1]})")
        c = np.zeros((3, 3))
        for (i, j), val in zip(_UPPER, v[4:]):
            c[i, j] = c[j, i] = val
        ts.append(v[0])
        poses.append(v[1:4])
        covs.append(c)
    return Trajectory(np.array(ts), np.array(poses).reshape(-1, 3), np.array(covs).reshape(-1, 3, 3))


def write_tum(traj: Trajectory, path: str | Path, header: str | None = None) -> Path:
    """Write the TUM file, and the covariance CSV beside it when the trajectory has covariances."""
    with TrajectoryWriter(path, with_cov=traj.cov is not None, header=header) as w:
        for i in range(len(traj)):
            w.write(traj.t[i], traj.poses[i], None if traj.cov is None else traj.cov[i])
    return Path(path)


class TrajectoryWriter:
    """Writes poses one at a time, flushing every line, so a killed run leaves valid files."""

    def __init__(self, path: str | Path, with_cov: bool = True, header: str | None = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tum: TextIO = self.path.open("w", encoding="utf-8")
        self._tum.write("# t x y z qx qy qz qw\n" if header is None else f"# {header}\n")
        self._csv_file: TextIO | None = None
        if with_cov:
            self._csv_file = cov_path_for(self.path).open("w", newline="", encoding="utf-8")
            self._csv = csv.writer(self._csv_file)
            self._csv.writerow(COV_HEADER)
        self.count = 0

    def write(self, t: float, pose, cov=None) -> None:
        pose = np.array([pose[0], pose[1], wrap_angle(pose[2])], float)
        self._tum.write(_tum_line(float(t), pose))
        self._tum.flush()
        if self._csv_file is not None:
            c = np.full((3, 3), np.nan) if cov is None else np.asarray(cov, float)
            self._csv.writerow(_cov_row(float(t), pose, c))
            self._csv_file.flush()
        self.count += 1

    def close(self) -> None:
        for f in (self._tum, self._csv_file):
            if f is not None and not f.closed:
                f.close()

    def __enter__(self) -> "TrajectoryWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
