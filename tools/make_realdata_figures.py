"""Real-data figures from result folders: trajectory over the real map and errors over time per run, and
all back ends of one recording side by side (reuses fgloc/plots.py).

    python tools/make_realdata_figures.py RUN_DIR [RUN_DIR ...] --recording REC --out docs/results/realdata \
        [--exclude-y-below 0] [--prefix duckietown]

Each RUN_DIR holds ``trajectory.tum`` (+ ``trajectory.csv``, ``particles.npz``) as ``fgloc localize`` /
``fgloc smooth`` / the suite runner write them; its name (after the last '-') labels it. Writes
``<prefix>_<label>_trajectory.png``, ``<prefix>_<label>_errors.png`` and ``<prefix>_backends.png``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from fgloc import metrics  # noqa: E402
from fgloc.formats.recording import read_recording  # noqa: E402
from fgloc.formats.trajectory import read_tum  # noqa: E402
from fgloc.plots import plot_errors, plot_trajectory, read_particles  # noqa: E402


def run_figures(run: Path, rec, lane_map, out: Path, prefix: str, exclude_y_below: float | None) -> dict:
    """Trajectory and error figures of one run; returns its label, scored association and errors."""
    label = run.name.rsplit("-", 1)[-1]
    ev = metrics.evaluate(read_tum(run / "trajectory.tum"), rec.groundtruth, lane_map, exclude_y_below=exclude_y_below)
    a, err = ev.scored(), ev.errors()
    snaps = read_particles(run / "particles.npz") if (run / "particles.npz").is_file() else None
    note = "" if exclude_y_below is None else f", GT y < {exclude_y_below:g} m excluded"
    title = f"{rec.name}: {label}{note}"
    plot_trajectory(out / f"{prefix}_{label}_trajectory.png", a.est, a.gt, lane_map, a.est_cov, t=a.t,
                    particles=snaps, title=title)
    plot_errors(out / f"{prefix}_{label}_errors.png", err, title=title)
    return {"label": label, "assoc": a, "errors": err, "summary": ev.summary}


def plot_backends(path: Path, runs: list[dict], lane_map, title: str) -> Path:
    """One row per run: trajectory over the map (left), |lateral| and |heading| error over time (right)."""
    fig = Figure(figsize=(12, 3.6 * len(runs)), dpi=100)
    for k, r in enumerate(runs):
        a, e = r["assoc"], r["errors"]
        ax = fig.add_subplot(len(runs), 2, 2 * k + 1)
        if lane_map is not None:
            h, w = lane_map.image.shape[:2]
            x0, y0 = lane_map.origin[:2]
            ax.imshow(lane_map.image, cmap="gray", extent=(x0, x0 + w * lane_map.resolution,
                                                           y0, y0 + h * lane_map.resolution), vmin=0, vmax=400)
        ax.plot(a.gt[:, 0], a.gt[:, 1], ".", color="tab:green", ms=1.5, label="ground truth")
        ax.plot(a.est[:, 0], a.est[:, 1], ".", color="tab:red", ms=1.5, label="estimate")
        ax.set_aspect("equal")
        ax.set_title(r["label"], fontsize=10)
        ax.legend(loc="upper right", fontsize=7, markerscale=4)
        ax2 = fig.add_subplot(len(runs), 2, 2 * k + 2)
        t = e["t"] - e["t"][0]
        ax2.plot(t, np.abs(e["lateral"]), ".", ms=1.5, color="tab:blue", label="|lateral| m")
        ax2.plot(t, np.abs(e["ate"]), ".", ms=1.5, color="tab:red", label="position error m")
        ax2.plot(t, np.abs(e["heading"]), ".", ms=1.5, color="tab:orange", label="|heading| rad")
        ax2.axhline(0.15, color="k", lw=0.6, ls="--")
        ax2.set_ylim(0, max(0.3, min(1.0, float(np.nanmax(np.abs(e["ate"]))) * 1.05)))
        ax2.set_xlabel("time (s)")
        ax2.grid(alpha=0.3)
        ax2.legend(loc="upper right", fontsize=7, markerscale=4)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--recording", type=Path, required=True, help="recording folder with groundtruth and map")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--prefix", default="duckietown")
    ap.add_argument("--exclude-y-below", type=float, default=None)
    a = ap.parse_args()
    rec = read_recording(a.recording)
    lane_map = rec.load_map()
    a.out.mkdir(parents=True, exist_ok=True)
    runs = [run_figures(r, rec, lane_map, a.out, a.prefix, a.exclude_y_below) for r in a.runs
            if (r / "trajectory.tum").is_file()]
    if not runs:
        sys.exit("error: no RUN_DIR holds a trajectory.tum")
    note = "" if a.exclude_y_below is None else f" (GT y < {a.exclude_y_below:g} m excluded)"
    print(f"wrote {plot_backends(a.out / f'{a.prefix}_backends.png', runs, lane_map, rec.name + note)}")


if __name__ == "__main__":
    main()
