"""Run an evaluation suite (recordings x back ends) in parallel and write one results table.

    python eval/suite.py eval/suites/sim-presets.yaml --out results/suite-sim [--workers 2] [--publish docs/results/sim]

Writes results.md / results.csv / results.json into --out (and copies results.md/csv to --publish).
Every task is `fgloc.suite.run_task(dict) -> dict`: hand the same tasks to Ray or another engine for
hundreds of laps (see fgloc/suite.py).
"""
from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from fgloc.suite import run_suite  # noqa: E402

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("suite", type=Path)
    ap.add_argument("--out", type=Path, required=True, help="work folder: recordings, runs, results table")
    ap.add_argument("--workers", type=int, default=2, help="parallel processes (one core each)")
    ap.add_argument("--publish", type=Path, default=None, help="copy results.md and results.csv here")
    a = ap.parse_args()
    results = run_suite(a.suite, a.out, workers=a.workers)
    print((a.out / "results.md").read_text())
    if a.publish is not None:
        a.publish.mkdir(parents=True, exist_ok=True)
        for name in ("results.md", "results.csv"):
            shutil.copy(a.out / name, a.publish / name)
    failed = [r for r in results if "error" in r]
    sys.exit(1 if failed else 0)
