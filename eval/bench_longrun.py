"""Long-run benchmark: an hour of driving in online mode (iSAM2 sliding window), at steady memory and
steady per-frame time. One lap of the shipped map is rendered once and its frames looped with
increasing timestamps; prints RSS (MB) and ms/frame of ``Localizer.process`` (wall time, and the
process CPU time, which other processes on a shared machine disturb less) over a window at the start
(after warm-up) and one in the last lap over the same frames of the loop (the same road, so the two
differ only by the time run), their ratios, and the position error to the looped ground truth.
OpenCV runs on one thread.

    OMP_NUM_THREADS=1 python eval/bench_longrun.py [--minutes 60] [--fps 30] [--window 300] [--backend isam2]

The seam between laps jumps by the simulated driver's lateral weave (< 0.2 m), as a real car would
not; the localizer sees it as a small odometry error.
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from fgloc.config import load_config
from fgloc.formats.recording import read_recording
from fgloc.localizer import Localizer
from fgloc.sim import simulate

REPO = Path(__file__).resolve().parents[1]


def rss_mb() -> float:
    """Resident set size of this process now, MB (Linux /proc)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="simulated driving time")
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--window", type=int, default=300, help="frames per measuring window")
    ap.add_argument("--warmup", type=int, default=150, help="frames skipped before the start window")
    ap.add_argument("--backend", default="isam2")
    ap.add_argument("--report-every", type=float, default=5.0,
                    help="simulated minutes between progress lines (RSS, ms/frame of the last window)")
    ap.add_argument("--route", default="lap-left")
    ap.add_argument("--set", action="append", default=[], help="config override section.key=value")
    ap.add_argument("--workdir", type=Path, default=None, help="keep / reuse the rendered lap here")
    args = ap.parse_args()
    cv2.setNumThreads(1)  # one core, as the other benchmarks: OpenCV's pool would time the other core's load
    cfg = load_config(None, args.set)
    work = args.workdir or Path(tempfile.mkdtemp(prefix="fgloc-longrun-"))
    lap = work / f"lap-{args.route}-{args.fps:g}fps"
    if not (lap / "recording.yaml").is_file():
        simulate(REPO / "maps" / "rdw-practice", lap, route=args.route, laps=1.0, fps=args.fps, overwrite=True)
    rec = read_recording(lap)
    # the lap in memory as encoded files (a decoded lap would dominate the RSS), decoded outside the timing
    encoded = [np.frombuffer(p.read_bytes(), np.uint8) for p in rec.source.files]
    n_lap, dt = len(encoded), 1.0 / args.fps
    n_total = int(args.minutes * 60 * args.fps)
    if n_total < args.warmup + 2 * args.window:
        raise SystemExit(f"--minutes {args.minutes} gives {n_total} frames: fewer than warm-up + two windows")
    gt = rec.groundtruth.poses[:n_lap]
    loc = Localizer(cfg, rec.camera, rec.load_map(), rec.start_pose, rec.start_sigma, backend=args.backend)
    # the end window drives the same stretch of the lap as the start window (same frames of the loop), so
    # that the two differ only by how long the localizer has been running
    end0 = args.warmup + (n_total - args.window - args.warmup) // n_lap * n_lap
    if end0 == args.warmup:
        raise SystemExit(f"--minutes {args.minutes} is less than one lap after the warm-up: nothing to compare")
    windows = {"start": range(args.warmup, args.warmup + args.window), "end": range(end0, end0 + args.window)}
    ms, cpu, err = np.zeros(n_total), np.zeros(n_total), np.zeros(n_total)
    rss = {}
    every = max(int(args.report_every * 60 * args.fps), args.window)
    for k in tqdm(range(n_total), unit="frame", desc=f"{args.minutes:g} min at {args.fps:g} fps", mininterval=30):
        image = cv2.imdecode(encoded[k % n_lap], cv2.IMREAD_UNCHANGED)
        t0, c0 = time.perf_counter(), time.process_time()
        est = loc.process(image, k * dt)
        ms[k], cpu[k] = 1e3 * (time.perf_counter() - t0), 1e3 * (time.process_time() - c0)
        err[k] = float(np.linalg.norm(est.pose[:2] - gt[k % n_lap, :2]))
        for name, w in windows.items():
            if k == w[-1]:
                rss[name] = rss_mb()
        if (k + 1) % every == 0:  # progress: a run stopped early still says how it was going
            sl = slice(k + 1 - args.window, k + 1)
            tqdm.write(f"{(k + 1) / args.fps / 60:5.1f} min: {ms[sl].mean():6.2f} ms/frame (CPU {cpu[sl].mean():.2f}) "
                       f"over the last {args.window} frames, RSS {rss_mb():7.1f} MB, error max {err[sl].max():.3f} m")
    print(f"{n_total} frames ({n_total / n_lap:.1f} laps of {n_lap} frames), backend {args.backend}")
    for name, w in windows.items():
        sl = slice(w[0], w[-1] + 1)
        print(f"{name:5s} frames {w[0]}..{w[-1]}: {ms[sl].mean():7.2f} ms/frame (median {np.median(ms[sl]):.2f}, "
              f"p95 {np.percentile(ms[sl], 95):.2f}; CPU {cpu[sl].mean():.2f}), RSS {rss[name]:7.1f} MB, error mean {err[sl].mean():.3f} m, "
              f"max {err[sl].max():.3f} m")
    s, e = (slice(w[0], w[-1] + 1) for w in windows.values())
    print(f"end / start: ms/frame {ms[e].mean() / ms[s].mean():.3f} (median {np.median(ms[e]) / np.median(ms[s]):.3f}; "
          f"CPU {cpu[e].mean() / cpu[s].mean():.3f}, median {np.median(cpu[e]) / np.median(cpu[s]):.3f}), "
          f"RSS {rss['end'] / rss['start']:.3f} "
          "(steady = within 10 %)")


if __name__ == "__main__":
    main()
