"""The back end's gate reset with and without its limit (``backend.gate_reset_max_sigmas``): cases where the
graph, not the PF, is the one lost must still be followed. A simulated clip of the shipped map, started from a
wrong pose the graph is sure of (start sigma 5 cm / 0.02 rad), each run with the limit (the config's) and
without (null); per run: gate resets (forced factors), refusals as too far (implausible), the error after a
quarter and at the end of the clip, and the last frame more than 0.5 m off.

    OMP_NUM_THREADS=1 python eval/gate_reset.py [--frames 450] [--offsets "0,1,0;0,3,0;4,0,0"] [--set k=v ...]

Offsets: vehicle frame (forward m, left m, yaw rad) of the given start from the true one.
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from fgloc.config import load_config
from fgloc.geometry import compose
from fgloc.localizer import Localizer
from fgloc.sim import simulate

REPO = Path(__file__).resolve().parents[1]
TIGHT = [0.05, 0.05, 0.02]  # start sigma: a wrong start the graph is sure of


def run(rec, offset, sets: list[str]) -> dict:
    """One localisation of ``rec`` from its start pose moved by ``offset``."""
    loc = Localizer(load_config(None, sets), rec.camera, rec.load_map(), compose(rec.start_pose, offset), TIGHT)
    err = []
    for f in rec.frames():
        est = loc.process(f.image, f.t)
        gt = rec.groundtruth.poses[np.argmin(np.abs(rec.groundtruth.t - f.t))]
        err.append(np.hypot(*(est.pose[:2] - gt[:2])))
    e = np.array(err)
    off = np.flatnonzero(e > 0.5)
    return {"forced": loc.backend.stats.gate_forced, "implausible": loc.backend.stats.implausible,
            "quarter": float(e[len(e) // 4]), "end": float(e[-1]), "last_off": int(off.max()) if len(off) else -1}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=450)
    ap.add_argument("--offsets", default="0,1,0;0,3,0;4,0,0")
    ap.add_argument("--set", action="append", default=[], help="config override section.key=value")
    args = ap.parse_args()
    from fgloc.formats.recording import read_recording
    with tempfile.TemporaryDirectory(prefix="fgloc-gate-reset-") as tmp:
        rec = read_recording(simulate(REPO / "maps" / "rdw-practice", Path(tmp) / "clip", route="lap-left",
                                      conditions="realistic", seed=0, max_frames=args.frames))
        limit = load_config(None, args.set).backend.gate_reset_max_sigmas
        print(f"{'start offset':16s} {'limit':>6s} {'forced':>6s} {'refused':>7s} {'err 1/4 m':>9s} {'end m':>6s} "
              f"{'last > 0.5 m':>12s}")
        for text in args.offsets.split(";"):
            offset = [float(x) for x in text.split(",")]
            for lim in (limit, None):
                r = run(rec, offset, args.set + [f"backend.gate_reset_max_sigmas={'null' if lim is None else lim}"])
                print(f"{text:16s} {str(lim):>6s} {r['forced']:6d} {r['implausible']:7d} {r['quarter']:9.2f} "
                      f"{r['end']:6.2f} {r['last_off']:12d}", flush=True)


if __name__ == "__main__":
    main()
