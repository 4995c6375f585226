"""Where the decorrelated PF pose factors lie: an iSAM2 localisation of one recording, and for every PF update
the back end decorrelates (``fgloc.backend.graph.equivalent_measurement``) how far the factor's mean lies
from the cloud's own (posterior) mean, in posterior sigmas (``fgloc.backend.graph.shift_sigmas``) and in
metres, and how many of them the back end skips as too far (``backend.decorrelate_max_shift``).

    OMP_NUM_THREADS=1 python eval/decorrelated_factors.py RECORDING [--config YAML] [--set section.key=value ...]

The prior and posterior cloud means carry Monte Carlo noise; ``Λ_z⁻¹ Λ_prior`` amplifies it where the mask
added little, so an honest cloud can give a factor metres away (the README's back-end section).
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

import fgloc.backend.graph as graph
from fgloc.config import load_config
from fgloc.formats.recording import read_recording
from fgloc.pipeline import localize_recording


def trace(recording: Path, config: Path | None = None, sets: list[str] | None = None) -> dict:
    """Localise ``recording`` (iSAM2) and return per decorrelated factor: ``shift`` (posterior sigmas, the
    norm over x, y, yaw), ``metres`` (xy distance of the factor's mean from the posterior mean) and
    ``max_shift`` (the config's limit)."""
    cfg = load_config(config, sets or [])
    real = graph.equivalent_measurement
    rows = []

    def traced(prior_pose, prior_cov, post_pose, post_cov, *args):
        out = real(prior_pose, prior_cov, post_pose, post_cov, *args)
        if out is not None:
            rows.append((graph.shift_sigmas(out[0], post_pose, post_cov),
                         np.hypot(*(out[0][:2] - np.asarray(post_pose)[:2]))))
        return out

    graph.equivalent_measurement = traced
    try:
        with tempfile.TemporaryDirectory() as tmp:
            localize_recording(read_recording(recording), cfg, Path(tmp), backend="isam2", progress=True)
    finally:
        graph.equivalent_measurement = real
    a = np.array(rows).reshape(-1, 2)
    return {"shift": a[:, 0], "metres": a[:, 1], "max_shift": cfg.backend.decorrelate_max_shift}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recording", type=Path)
    ap.add_argument("--config", type=Path)
    ap.add_argument("--set", action="append", default=[], help="config override section.key=value")
    a = ap.parse_args()
    r = trace(a.recording, a.config, a.set)
    s, m, limit = r["shift"], r["metres"], r["max_shift"]
    if not len(s):
        raise SystemExit("no decorrelated factors (did the PF ever fuse?)")
    pct = (50, 90, 99, 100)
    print(f"{len(s)} decorrelated PF factors on {a.recording.name}")
    print("shift from the cloud mean, posterior sigmas: p50/p90/p99/max",
          " / ".join(f"{v:.2f}" for v in np.percentile(s, pct)))
    print("shift from the cloud mean, m (xy):           p50/p90/p99/max",
          " / ".join(f"{v:.3f}" for v in np.percentile(m, pct)))
    print(f"share beyond 3 sigmas {np.mean(s > 3):.3f}, beyond 10 {np.mean(s > 10):.3f}")
    print(f"backend.decorrelate_max_shift {limit}: "
          + ("none skipped" if limit is None else f"{np.mean(s > limit):.3f} of them skipped as too far"))


if __name__ == "__main__":
    main()
