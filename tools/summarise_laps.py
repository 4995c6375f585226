"""The README's per-back-end summary of a multi-lap suite table (e.g. docs/results/sim-10seeds/results.csv):
laps lost (max error > 1 m), medians of the laps, max error mean / worst lap, NEES share median / worst lap.

    python tools/summarise_laps.py docs/results/sim-10seeds/results.csv
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

NAMES = {"kalman": "PF + Kalman (the paper's fusion, with an innovation gate)", "isam2": "PF + iSAM2 online",
         "smooth": "PF + batch smoothing", "odometry": "VO dead reckoning"}


def summarise(path: Path) -> list[str]:
    rows = list(csv.DictReader(path.open(encoding="utf-8")))
    if not rows:
        raise SystemExit(f"error: {path} has no rows")
    out = ["| back end | laps lost (max error > 1 m) | lateral MAE m (median of laps) | heading MAE rad (whole lap / "
           "straights) | longitudinal RMSE m | max error m (mean / worst lap) | inside 2σ, 3-DoF NEES (median / "
           "worst lap) |", "|---|---|---|---|---|---|---|"]
    for backend in dict.fromkeys(r["backend"] for r in rows):
        v = {c: np.array([float(r[c]) for r in rows if r["backend"] == backend]) for c in rows[0]
             if c not in ("recording", "backend")}
        med = {c: float(np.median(x)) for c, x in v.items()}
        nees = v["inside 2 sigma (NEES)"]
        out.append(f"| {NAMES.get(backend, backend)} | {int(np.sum(v['max error m'] > 1.0))} of {len(nees)} | "
                   f"{med['lateral MAE m']:.3f} | {med['heading MAE rad']:.4f} / {med['heading MAE straights rad']:.4f}"
                   f" | {med['longitudinal RMSE m']:.3f} | {v['max error m'].mean():.2f} / {v['max error m'].max():.2f}"
                   f" | {np.median(nees):.2f} / {nees.min():.2f} |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path, help="a suite's results.csv")
    print("\n".join(summarise(ap.parse_args().results)))


if __name__ == "__main__":
    main()
