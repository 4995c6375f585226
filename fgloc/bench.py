"""``fgloc bench``: per-stage speed of the online pipeline on a fixed simulated recording, one core.

Frames are read into memory first, so disk and PNG decoding are not counted; every stage is timed by
the Localizer's own :class:`~fgloc.localizer.StageTimer`. The first ``warmup`` frames (the dense
particle cloud of the start) are reported separately from the steady state.
"""
from __future__ import annotations

import os
import platform
import time
from pathlib import Path

import numpy as np

BENCH_RECORDING = dict(route="lap-left", conditions="realistic", seed=0)


def single_thread() -> None:
    """Pin OpenCV and the BLAS pools to one thread (the measurement is per core)."""
    import cv2
    cv2.setNumThreads(1)
    try:
        from threadpoolctl import threadpool_limits
        threadpool_limits(1)
    except ImportError:
        pass


def bench_recording(folder: Path, frames: int, map_path: Path) -> Path:
    """The fixed benchmark recording, rendered once and reused."""
    if not (folder / "recording.yaml").is_file():
        from .sim import simulate
        simulate(map_path, folder, max_frames=frames, overwrite=True, **BENCH_RECORDING)
    return folder


def run_bench(recording: Path, cfg, backend: str = "isam2", frames: int | None = None, warmup: int = 60,
              progress: bool = True) -> dict:
    from tqdm import tqdm

    from .formats.recording import read_recording
    from .localizer import Localizer
    from .pipeline import start_of

    single_thread()
    rec = read_recording(recording)
    images = [(f.t, f.image) for f in rec.frames(0, frames)]
    pose0, sigma0 = start_of(rec, cfg)
    loc = Localizer(cfg, rec.camera, rec.load_map(), pose0, sigma0, backend=backend)
    wall, cpu = [], []
    for t, img in tqdm(images, disable=not progress, desc=f"bench {backend}", unit="frame"):
        t0, c0 = time.perf_counter(), time.thread_time()
        loc.process(img, t)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)  # CPU time: steadier than wall time on a shared machine
    wall, cpu = np.array(wall), np.array(cpu)
    steady = slice(min(warmup, len(wall) - 1), None)
    stages = {k: np.array(v) for k, v in loc.timer.samples.items()}
    return {
        "recording": str(recording), "backend": backend, "frames": len(wall), "warmup_frames": steady.start,
        "image_size": [rec.camera.width, rec.camera.height], "bev_shape": list(loc.grid.shape),
        "particles": cfg.pf.n_particles, "machine": f"{platform.processor() or platform.machine()}, 1 thread",
        "stage_ms": {k: {"mean": 1e3 * float(v[steady].mean()), "p95": 1e3 * float(np.percentile(v[steady], 95)),
                         "max": 1e3 * float(v[steady].max())} for k, v in stages.items()},
        "total_ms": {"mean": 1e3 * float(wall[steady].mean()), "p95": 1e3 * float(np.percentile(wall[steady], 95)),
                     "max": 1e3 * float(wall[steady].max()), "warmup_mean": 1e3 * float(wall[:steady.start].mean())},
        "fps": float(1.0 / wall[steady].mean()),
        "cpu_ms": 1e3 * float(cpu[steady].mean()), "cpu_fps": float(1.0 / cpu[steady].mean()),
        "load_average": os.getloadavg()[0],
    }


def print_bench(result: dict) -> None:
    from rich.console import Console
    from rich.table import Table
    tab = Table(title=f"fgloc bench: {result['backend']}, {result['frames']} frames "
                      f"{result['image_size'][0]}x{result['image_size'][1]}, BEV {result['bev_shape'][1]}x"
                      f"{result['bev_shape'][0]}, {result['particles']} particles, {result['machine']}")
    for c in ("stage", "mean ms", "p95 ms", "max ms"):
        tab.add_column(c, justify="right" if c != "stage" else "left")
    for k, v in result["stage_ms"].items():
        tab.add_row(k, f"{v['mean']:.2f}", f"{v['p95']:.2f}", f"{v['max']:.2f}")
    tot = result["total_ms"]
    tab.add_row("[b]whole pipeline[/b]", f"{tot['mean']:.2f}", f"{tot['p95']:.2f}", f"{tot['max']:.2f}")
    Console().print(tab)
    Console().print(f"steady state: {result['fps']:.1f} frames/s on one core, wall clock; CPU time "
                    f"{result['cpu_ms']:.2f} ms/frame = {result['cpu_fps']:.1f} frames/s (load average "
                    f"{result['load_average']:.1f}); first {result['warmup_frames']} frames with the dense start "
                    f"cloud: {tot['warmup_mean']:.1f} ms/frame")


def ensure_single_thread_env() -> bool:
    """True when the BLAS/OpenMP pools were started single-threaded (they read this at import)."""
    return os.environ.get("OMP_NUM_THREADS") == "1"
