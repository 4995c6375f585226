"""Anchoring a built map by a few hand-marked points (``fgloc build-map --anchor-points FILE``).

A start-pose-anchored build sits, as a whole, a few cm off the chosen frame (the start pose's error
carries over to the whole map), and bends a few cm between loop closures. Marking a few spots twice -
where they are in the built frame (e.g. read off the built ``lanes.png``) and where they are in the chosen
frame (surveyed, or read off a reference map) - fixes both: each point is tied to the graph node nearest
to it (fixed in that node's frame, :class:`~fgloc.mapping.posegraph.PointAnchor`) and the pose graph is
solved again with them as factors, from the optimised poses moved by the least-squares SE(2) between
the two sets. The start priors are then wide: the points place the map. The rigid fit's residuals (how
far the build's shape disagrees with the points) and the points' residuals after the solve are reported.

The points file is a CSV with one correspondence per line, in metres::

    x_built,y_built,x_map,y_map
    12.40,-3.05,12.47,-2.98
    ...

``built`` = the frame of the build without the points (``--anchor start`` or ``none``), ``map`` = the
chosen frame. A header line and ``#`` comments are allowed; at least 2 points, not all at one place.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geometry import compose, inverse, transform_points
from ..metrics import align_se2
from .posegraph import PointAnchor

MIN_SPREAD_M = 0.05  # points closer together than this fix no heading


@dataclass
class AnchorFit:
    """The SE(2) taking the built frame to the chosen frame, and how well each point agrees with it."""

    transform: np.ndarray      # (3,) x, y (m), yaw (rad): map = transform * built
    built: np.ndarray          # (N, 2) the points in the built frame
    target: np.ndarray         # (N, 2) the same points in the chosen frame
    residuals: np.ndarray      # (N,) m: |transform * built - target| (the build's shape vs the points)
    after: np.ndarray | None = None  # (N,) m: the points' residuals once the graph is solved with them
    nodes: list[int] | None = None   # the node each point is tied to

    def apply(self, poses: np.ndarray) -> np.ndarray:
        """``poses`` (N, 3) of the built frame moved into the chosen frame."""
        return compose(np.broadcast_to(self.transform, np.shape(poses)), poses)

    def report(self) -> dict:
        after = self.after if self.after is not None else np.full(len(self.built), np.nan)
        nodes = self.nodes if self.nodes is not None else [None] * len(self.built)
        return {"transform": {"x_m": float(self.transform[0]), "y_m": float(self.transform[1]),
                              "yaw_deg": float(np.degrees(self.transform[2]))},
                "rigid_rmse_m": float(np.sqrt(np.mean(self.residuals ** 2))),
                "rmse_m": float(np.sqrt(np.mean(after ** 2))),
                "points": [{"built": b.tolist(), "map": t.tolist(), "node": k, "rigid_residual_m": float(r),
                            "residual_m": float(a)}
                           for b, t, k, r, a in zip(self.built, self.target, nodes, self.residuals, after)]}


def read_anchor_points(path: str | Path) -> np.ndarray:
    """The (N, 4) rows ``x_built, y_built, x_map, y_map`` of a points CSV (see the module docstring)."""
    rows, first = [], True
    for k, line in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        header, first = first, False
        try:
            values = [float(c) for c in line.split(",")]
        except ValueError:
            if header:
                continue  # the first line may name the columns
            raise ValueError(f"{path}:{k}: not 4 numbers: {line!r}") from None
        if len(values) != 4:
            raise ValueError(f"{path}:{k}: expected x_built,y_built,x_map,y_map, got {len(values)} values")
        rows.append(values)
    return np.array(rows, float).reshape(-1, 4)


def fit_anchor(points: np.ndarray) -> AnchorFit:
    """Least-squares SE(2) from the (N, 4) correspondences ``x_built, y_built, x_map, y_map``.

    Raises ``ValueError`` for fewer than 2 points or points that all lie within :data:`MIN_SPREAD_M`
    of their centre (no heading to fit)."""
    points = np.atleast_2d(np.asarray(points, float))
    if points.ndim != 2 or points.shape[1] != 4:
        raise ValueError(f"anchor points must be rows of x_built, y_built, x_map, y_map, got shape {points.shape}")
    if len(points) < 2:
        raise ValueError(f"anchoring by points needs at least 2 points, got {len(points)}")
    if not np.isfinite(points).all():
        raise ValueError("anchor points must be finite numbers")
    built, target = points[:, :2], points[:, 2:]
    if np.linalg.norm(built - built.mean(axis=0), axis=1).max() < MIN_SPREAD_M:
        raise ValueError(f"anchor points are degenerate: all built points within {MIN_SPREAD_M} m of their centre")
    T = align_se2(built, target)
    residuals = np.linalg.norm(transform_points(T, built) - target, axis=1)
    return AnchorFit(T, built, target, residuals)


def point_anchors(points: np.ndarray, poses: np.ndarray) -> list[PointAnchor]:
    """Each point of ``points`` (N, 4) tied to its nearest node of ``poses`` (M, 3; the built frame)."""
    points = np.atleast_2d(np.asarray(points, float))
    poses = np.asarray(poses, float)
    out = []
    for xb, yb, xm, ym in points:
        k = int(np.argmin(np.hypot(poses[:, 0] - xb, poses[:, 1] - yb)))
        local = transform_points(inverse(poses[k]), np.array([[xb, yb]]))[0]
        out.append(PointAnchor(k, local, np.array([xm, ym])))
    return out


def point_residuals(anchors: list[PointAnchor], poses: np.ndarray) -> np.ndarray:
    """(N,) m: how far each anchor point lies from its target with the nodes at ``poses``."""
    return np.array([np.hypot(*(transform_points(poses[a.node], a.local[None])[0] - a.target)) for a in anchors])


__all__ = ["AnchorFit", "fit_anchor", "point_anchors", "point_residuals", "read_anchor_points"]
