"""Evaluation figures (matplotlib, Agg, PNG): the paper's Figure 10 (trajectory over the map with
covariance ellipses and particle clouds), Figure 9 (longitudinal / lateral / heading error over time
with +-2 sigma bands) and error CDFs. Positions in map metres, headings plotted in degrees.

Figures are drawn on :class:`matplotlib.figure.Figure` objects directly, so the global pyplot state
and backend are never touched. Particle snapshots come from ``particles.npz`` (see
:func:`write_particles`), an fgloc debug file the pipeline may write beside its trajectory.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Ellipse

from .formats import FormatError
from .formats.maps import LaneMap

GT_STYLE = {"color": "tab:green", "lw": 1.6, "label": "ground truth"}
EST_STYLE = {"color": "tab:red", "lw": 1.0, "label": "estimate"}
AXIS_LABELS = {"longitudinal": "longitudinal (m)", "lateral": "lateral (m)", "heading": "heading (deg)"}


@dataclass
class ParticleSnapshot:
    """The particle set at one instant (map frame)."""

    t: float                      # s
    particles: np.ndarray         # (M, 3) x, y, yaw
    weights: np.ndarray | None = None  # (M,), any positive scale


def write_particles(path: str | Path, snapshots: list[ParticleSnapshot]) -> Path:
    """``particles.npz``: ``t`` (K,), ``particles`` (K, M, 3), ``weights`` (K, M); equal M per snapshot."""
    path = Path(path)
    w = [np.ones(len(s.particles)) if s.weights is None else s.weights for s in snapshots]
    np.savez_compressed(path, t=np.array([s.t for s in snapshots], float),
                        particles=np.stack([np.asarray(s.particles, float) for s in snapshots]),
                        weights=np.stack(w).astype(float))
    return path


def read_particles(path: str | Path) -> list[ParticleSnapshot]:
    path = Path(path)
    if not path.is_file():
        raise FormatError(path, "particle snapshot file does not exist")
    try:
        with np.load(path) as z:
            t, p = z["t"], z["particles"]
            w = z["weights"] if "weights" in z.files else None
    except (OSError, ValueError, KeyError) as e:
        raise FormatError(path, f"not a particles.npz with arrays 't' and 'particles' ({e})") from None
    if p.ndim != 3 or p.shape[2] != 3 or len(t) != len(p):
        raise FormatError(path, f"'particles' must be (K, M, 3) with K = len(t), got {p.shape} and {len(t)} stamps")
    return [ParticleSnapshot(float(t[k]), p[k], None if w is None else w[k]) for k in range(len(t))]


# --------------------------------------------------------------------------------------------------
def _draw_map(ax, lane_map: LaneMap | None) -> None:
    if lane_map is None:
        return
    x0, x1, y0, y1 = lane_map.extent
    ax.imshow(lane_map.image, cmap="gray", vmin=0, vmax=255, extent=(x0, x1, y0, y1), origin="upper",
              interpolation="nearest", alpha=0.6, zorder=0)


def _limits(ax, xy: np.ndarray) -> None:
    """Axis limits around the points with a margin of 5 % of their span plus 0.3 m."""
    lo, hi = np.nanmin(xy, axis=0), np.nanmax(xy, axis=0)
    margin = 0.05 * float(np.max(hi - lo)) + 0.3
    lo, hi = lo - margin, hi + margin
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])


def _ellipse(xy, cov2: np.ndarray, n_sigma: float = 2.0, **kw) -> Ellipse | None:
    """The n-sigma ellipse of a 2x2 position covariance."""
    if not np.all(np.isfinite(cov2)):
        return None
    vals, vecs = np.linalg.eigh(cov2)
    vals = np.clip(vals, 0.0, None)
    angle = math.degrees(math.atan2(vecs[1, 1], vecs[0, 1]))
    return Ellipse(xy, 2 * n_sigma * math.sqrt(vals[1]), 2 * n_sigma * math.sqrt(vals[0]), angle=angle, **kw)


def _gaps_to_nan(t: np.ndarray, *cols: np.ndarray):
    """Insert NaN rows where time jumps (excluded frames), so lines break instead of bridging."""
    if len(t) < 3:
        return (t, *cols)
    dt = np.diff(t)
    cut = np.flatnonzero(dt > 5 * np.median(dt)) + 1
    return (np.insert(t.astype(float), cut, np.nan),
            *(np.insert(np.asarray(c, float), cut, np.nan, axis=0) for c in cols))


def plot_trajectory(path: str | Path, est: np.ndarray, gt: np.ndarray | None = None,
                    lane_map: LaneMap | None = None, cov: np.ndarray | None = None, n_ellipses: int = 8,
                    t: np.ndarray | None = None, particles: list[ParticleSnapshot] | None = None,
                    title: str | None = None) -> Path:
    """Estimate (and GT) over the map raster, 2-sigma ellipses of the position covariance at
    ``n_ellipses`` evenly spaced frames and, where given, particle clouds (Figure 10).

    ``est``, ``gt`` (N, 3) map-frame poses; ``cov`` (N, 3, 3) map-frame covariances of ``est``;
    ``t`` (N,) the estimate's times, needed to mark where each particle snapshot was taken.
    """
    fig = Figure(figsize=(8, 7), dpi=120)
    ax = fig.add_subplot()
    _draw_map(ax, lane_map)
    if t is not None:  # break the lines where frames are missing
        _, est_line, gt_line = _gaps_to_nan(t, est, est if gt is None else gt)
    else:
        est_line, gt_line = est, gt
    if gt is not None:
        ax.plot(gt_line[:, 0], gt_line[:, 1], **GT_STYLE)
    ax.plot(est_line[:, 0], est_line[:, 1], **EST_STYLE)
    if cov is not None and n_ellipses > 0:
        good = np.flatnonzero(np.all(np.isfinite(cov.reshape(len(cov), -1)), axis=1))
        for k in good[np.linspace(0, len(good) - 1, min(n_ellipses, len(good))).astype(int)] if len(good) else []:
            e = _ellipse(est[k, :2], cov[k, :2, :2], fill=False, ec="tab:blue", lw=1.0, zorder=4)
            if e is not None:
                ax.add_patch(e)
        ax.plot([], [], color="tab:blue", lw=1.0, label="2-sigma ellipse")
    for k, snap in enumerate(particles or []):
        p = snap.particles
        w = np.ones(len(p)) if snap.weights is None else np.asarray(snap.weights, float)
        ax.scatter(p[:, 0], p[:, 1], s=2, c=w, cmap="viridis", alpha=0.6, zorder=3,
                   label="particles" if k == 0 else None)
        if t is not None:
            j = int(np.argmin(np.abs(t - snap.t)))
            ax.annotate(f"{snap.t:.1f} s", est[j, :2], xytext=(6, 6), textcoords="offset points", fontsize=7)
    _limits(ax, np.vstack([est[:, :2]] + ([] if gt is None else [gt[:, :2]])))
    ax.set_aspect("equal")
    ax.set_xlabel("x (m, map frame)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or "trajectory")
    ax.legend(loc="best", fontsize=8)
    fig.savefig(path, bbox_inches="tight")
    return Path(path)


def plot_particles(path: str | Path, snapshots: list[ParticleSnapshot], est_t: np.ndarray, est: np.ndarray,
                   gt: np.ndarray | None = None, lane_map: LaneMap | None = None, half_width: float = 2.5,
                   max_panels: int = 4) -> Path:
    """Close-ups of the particle cloud at up to ``max_panels`` instants, with the estimate (red) and
    GT (green) poses as arrows, ``half_width`` metres around the estimate."""
    snaps = [snapshots[i] for i in np.linspace(0, len(snapshots) - 1, min(max_panels, len(snapshots))).astype(int)]
    fig = Figure(figsize=(3.2 * len(snaps), 3.4), dpi=120)
    for k, snap in enumerate(snaps):
        ax = fig.add_subplot(1, len(snaps), k + 1)
        _draw_map(ax, lane_map)
        if gt is not None:
            ax.plot(gt[:, 0], gt[:, 1], color="tab:green", lw=0.8)
        ax.plot(est[:, 0], est[:, 1], color="tab:red", lw=0.6)
        p = snap.particles
        w = np.ones(len(p)) if snap.weights is None else np.asarray(snap.weights, float)
        ax.scatter(p[:, 0], p[:, 1], s=3, c=w, cmap="viridis", alpha=0.7)
        j = int(np.argmin(np.abs(est_t - snap.t)))
        for pose, colour in [(est[j], "tab:red")] + ([] if gt is None else [(gt[j], "tab:green")]):
            ax.arrow(pose[0], pose[1], 0.6 * math.cos(pose[2]), 0.6 * math.sin(pose[2]), width=0.04,
                     color=colour, length_includes_head=True, zorder=5)
        c = est[j, :2]
        ax.set_xlim(c[0] - half_width, c[0] + half_width)
        ax.set_ylim(c[1] - half_width, c[1] + half_width)
        ax.set_aspect("equal")
        ax.set_title(f"t = {snap.t:.1f} s", fontsize=9)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    fig.savefig(path)
    return Path(path)


def plot_errors(path: str | Path, errors: dict[str, np.ndarray], title: str | None = None) -> Path:
    """Longitudinal, lateral and heading error over time with +-2 sigma bands where sigmas are known
    and straights shaded (Figure 9). ``errors`` is :func:`fgloc.metrics.frame_errors` output."""
    t0 = errors["t"][0]
    fig = Figure(figsize=(9, 7), dpi=120)
    axes = fig.subplots(3, 1, sharex=True)
    straight = np.asarray(errors["straight"], bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], straight.astype(int), [0]])))
    for ax, name in zip(axes, ("longitudinal", "lateral", "heading")):
        scale = 180 / math.pi if name == "heading" else 1.0
        t, e, s = _gaps_to_nan(errors["t"] - t0, errors[name] * scale, errors[f"sigma_{name}"] * scale)
        if np.isfinite(s).any():
            ax.fill_between(t, -2 * s, 2 * s, color="tab:blue", alpha=0.2, lw=0, label="+-2 sigma")
        ax.plot(t, e, color="tab:red", lw=0.9, label="error")
        ax.axhline(0.0, color="k", lw=0.5)
        for a, b in zip(edges[::2], edges[1::2]):
            ax.axvspan(errors["t"][a] - t0, errors["t"][b - 1] - t0, color="0.92", zorder=0, lw=0)
        ax.set_ylabel(AXIS_LABELS[name])
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time (s)" + ("; grey = straights" if straight.any() else ""))
    axes[0].set_title(title or "error in the ground-truth vehicle frame")
    fig.tight_layout()
    fig.savefig(path)
    return Path(path)


def plot_error_cdf(path: str | Path, errors: dict[str, np.ndarray], title: str | None = None) -> Path:
    """Cumulative distribution of |error|: position (longitudinal, lateral, ATE) and heading."""
    fig = Figure(figsize=(9, 3.8), dpi=120)
    ax_p, ax_h = fig.subplots(1, 2)

    def cdf(ax, values, label):
        v = np.sort(np.abs(values[np.isfinite(values)]))
        if len(v):
            ax.plot(v, np.arange(1, len(v) + 1) / len(v), label=label)

    cdf(ax_p, errors["longitudinal"], "longitudinal")
    cdf(ax_p, errors["lateral"], "lateral")
    cdf(ax_p, errors["ate"], "ATE (2-D)")
    cdf(ax_h, np.degrees(errors["heading"]), "heading")
    ax_p.set_xlabel("|error| (m)")
    ax_h.set_xlabel("|heading error| (deg)")
    for ax in (ax_p, ax_h):
        ax.set_ylabel("fraction of frames")
        ax.set_ylim(0, 1.01)
        ax.axhline(0.95, color="0.5", lw=0.6, ls="--")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
    fig.suptitle(title or "error CDF")
    fig.tight_layout()
    fig.savefig(path)
    return Path(path)


def write_plots(folder: str | Path, t: np.ndarray, est: np.ndarray, gt: np.ndarray, errors: dict[str, np.ndarray],
                cov: np.ndarray | None = None, lane_map: LaneMap | None = None,
                particles: list[ParticleSnapshot] | None = None, title: str | None = None) -> list[Path]:
    """All evaluation figures into ``folder``: trajectory.png, errors.png, error_cdf.png and, with
    particle snapshots, particles.png."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = [plot_trajectory(folder / "trajectory.png", est, gt, lane_map, cov, t=t, particles=particles, title=title),
           plot_errors(folder / "errors.png", errors, title=title),
           plot_error_cdf(folder / "error_cdf.png", errors, title=title)]
    if particles:
        out.append(plot_particles(folder / "particles.png", particles, t, est, gt, lane_map))
    return out
