"""Run the Localizer over a recording into a results folder: trajectory (TUM + covariance CSV, written
and flushed frame by frame), the Localizer's events (events.csv, likewise), the config used, and a
summary. A run stopped by Ctrl-C or SIGTERM keeps every frame processed so far and still writes its summary."""
from __future__ import annotations

import csv
import logging
import math
import signal
import time
from collections import Counter
from contextlib import contextmanager
from dataclasses import asdict, is_dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .config import PipelineConfig
from .formats.recording import Recording
from .formats.trajectory import TrajectoryWriter, read_tum
from .localizer import DEFAULT_START_SIGMA, Localizer, event_kind
from .results import write_run_files
from .stamps import EVENT as CLOCK_EVENT

log = logging.getLogger(__name__)


@contextmanager
def sigterm_as_interrupt():
    """Turn SIGTERM into KeyboardInterrupt for the duration, so both end a run the same clean way."""
    def handler(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")
    try:
        old = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not in the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def start_of(rec: Recording, cfg: PipelineConfig) -> tuple[np.ndarray, np.ndarray]:
    """Start pose and sigmas: the recording's, else the first ground-truth pose with the config sigmas."""
    sigma = rec.start_sigma if rec.start_sigma is not None else np.asarray(DEFAULT_START_SIGMA, float)
    if rec.start_pose is not None:
        return rec.start_pose, sigma
    if rec.groundtruth is not None and len(rec.groundtruth):
        log.warning("%s has no start_pose: using its first ground-truth pose", rec.root)
        return rec.groundtruth.poses[0], sigma
    raise ValueError(f"{rec.root / 'recording.yaml'}: no 'start_pose' (needed to start localisation)")


class EventWriter:
    """``events.csv``: one row per Localizer event (frame index, time, text), flushed as written, so
    a long or killed run keeps what the localizer said about each frame (gaps, bad frames, a rebuilt
    BEV, the PF relocalising, poses the back end refused)."""

    def __init__(self, path: Path):
        self.path = path

    def __enter__(self):
        self.f = self.path.open("w", newline="", encoding="utf-8")
        self.w = csv.writer(self.f)
        self.w.writerow(["frame", "t", "event"])
        return self

    def write(self, frame: int, t: float, event: str) -> None:
        self.w.writerow([frame, f"{t:.6f}", event])
        self.f.flush()

    def __exit__(self, *exc):
        self.f.close()


SNAPSHOT_EVERY_S = 5.0  # particle clouds kept for the paper-style figure, one per this many seconds


def _snapshot(loc: Localizer, t: float, n: int):
    from .plots import ParticleSnapshot
    poses, w = loc.pf.poses, loc.pf.weights
    idx = np.linspace(0, len(poses) - 1, min(n, len(poses))).astype(int) if len(poses) > n else slice(None)
    return ParticleSnapshot(t, poses[idx].copy(), w[idx].copy())


def evaluate_into(out: Path, rec: Recording, lane_map, eval_kw: dict | None = None, plots: bool = False,
                  name: str = "trajectory") -> dict:
    """Score ``out/<name>.tum`` against the recording's ground truth; writes metrics.json/md/csv (and,
    with ``plots``, the figures of ``fgloc eval``)."""
    from .metrics import evaluate, write_evaluation
    ev = evaluate(read_tum(out / f"{name}.tum"), rec.groundtruth, lane_map, **(eval_kw or {}))
    write_evaluation(out, ev, title=f"{rec.name}: {out.name}")
    if plots:
        from .plots import read_particles, write_plots
        snaps = read_particles(out / "particles.npz") if (out / "particles.npz").is_file() else None
        a = ev.scored()
        write_plots(out, a.t, a.est, a.gt, ev.errors(), a.est_cov, lane_map, snaps, title=f"{rec.name} ({name})")
    return ev.summary


def localize_recording(rec: Recording, cfg: PipelineConfig, out: Path, backend: str | None = None,
                       max_frames: int | None = None, rerun=None, progress: bool = True,
                       eval_kw: dict | None = None, plots: bool = False, smooth: bool = False) -> dict:
    """Localise ``rec`` frame by frame into ``out``; returns the summary (also written to summary.json).

    ``eval_kw`` go to :func:`fgloc.metrics.evaluate` (e.g. ``exclude_y_below``) when there is ground truth.
    """
    lane_map = rec.load_map()
    pose0, sigma0 = start_of(rec, cfg)
    loc = Localizer(cfg, rec.camera, lane_map, pose0, sigma0, backend=backend, record_batch=smooth)
    write_run_files(out, cfg)
    n_total = len(rec) if max_frames is None else min(max_frames, len(rec))
    stats = {"frames": 0, "skipped_frames": [], "vo_failed": 0, "pf_skipped": 0, "multimodal": 0,
             "non_finite": 0, "frame_errors": 0, "dropped": 0, "stale_frames": [],
             "interrupted": False}
    kinds: Counter[str] = Counter()  # the Localizer's events by kind; each one is a row of events.csv
    snapshots, next_snap = [], -math.inf
    pf_sum, pf_n = np.zeros(3), 0  # the particle cloud's spread (vehicle frame) after each update: a running sum
    t_start = time.perf_counter()
    online = "online" if smooth else "trajectory"
    with TrajectoryWriter(out / f"{online}.tum", header=f"fgloc localize {rec.name} backend={loc.backend_kind}") as w, \
            EventWriter(out / "events.csv") as events, sigterm_as_interrupt():
        try:
            for frame in tqdm(rec.frames(0, n_total), total=n_total, disable=not progress, unit="frame",
                              desc=f"localize {rec.name}"):
                try:
                    est = loc.process(frame.image, frame.t)
                except Exception:  # one bad frame must not lose the run: logged, counted, skipped
                    log.exception("frame %d (t=%.6f): the pipeline failed on it; skipped", frame.index, frame.t)
                    stats["frame_errors"] += 1
                    continue
                for e in est.events:
                    events.write(frame.index, est.t, e)
                    kinds[event_kind(e)] += 1
                if est.dropped:
                    log.warning("frame %d: %s", frame.index, "; ".join(est.events))
                    stats["dropped"] += 1
                    continue
                if not (np.all(np.isfinite(est.pose)) and np.all(np.isfinite(est.cov))):
                    stats["non_finite"] += 1
                    log.error("frame %d: non-finite estimate, not written", frame.index)
                    continue
                w.write(est.t, est.pose, est.cov)  # when the frame was taken (a stale frame: re-timed)
                if est.t != frame.t:
                    stats["stale_frames"].append(frame.index)
                clock = [e for e in est.events if e.startswith(CLOCK_EVENT)]
                if clock:
                    log.warning("frame %d: %s", frame.index, "; ".join(clock))
                stats["frames"] += 1
                stats["vo_failed"] += int(est.odometry is not None and not est.odometry.ok)
                stats["pf_skipped"] += int(est.pf is not None and not est.pf.updated)
                stats["multimodal"] += int(est.pf is not None and est.pf.multimodal)
                if est.pf is not None and est.pf.updated:
                    pf_sum, pf_n = pf_sum + est.pf.sigma_vehicle, pf_n + 1
                if frame.t >= next_snap:
                    snapshots.append(_snapshot(loc, frame.t, cfg.pf.n_particles))
                    next_snap = frame.t + SNAPSHOT_EVERY_S
                if rerun is not None:
                    rerun.log_frame(frame.index, frame.t, frame.image, loc, est, rec.groundtruth)
        except KeyboardInterrupt as e:
            stats["interrupted"] = True
            log.warning("interrupted (%s) after %d frames; results so far are in %s", e, stats["frames"], out)
    elapsed = time.perf_counter() - t_start
    stats["skipped_frames"] = list(rec.skipped)
    summary = {"recording": str(rec.root), "backend": loc.backend_kind, **stats,
               "seconds": elapsed, "fps": stats["frames"] / elapsed if elapsed > 0 else math.nan,
               "stage_ms": loc.timer.mean_ms(), "events": dict(kinds.most_common())}
    if pf_n:  # the particle spread (the paper's Figure 9 quantities), mean over the updated frames
        summary["pf_spread"] = dict(zip(("longitudinal_m", "lateral_m", "heading_rad"), map(float, pf_sum / pf_n)))
    if snapshots:
        from .plots import write_particles
        write_particles(out / "particles.npz", snapshots)
    if smooth and stats["frames"] > 1:
        from .formats.trajectory import write_tum
        t0 = time.perf_counter()
        smoothed = loc.batch.smooth(progress=progress)
        if smoothed.cov is not None:
            smoothed.cov = smoothed.cov + loc.map_cov  # as the online estimates: the map's own error
        write_tum(smoothed, out / "trajectory.tum",
                  header=f"fgloc smooth {rec.name} (batch Levenberg-Marquardt over {loc.batch.n_keys} keys)")
        summary.update(backend="smooth", smooth_seconds=time.perf_counter() - t0,
                       smooth_regularised=loc.batch.regularised)  # True: the graph was indeterminate (batch.py)
    if rec.groundtruth is not None and stats["frames"] > 1:
        if smooth:  # scored first, so that the metrics.* files left describe the smoothed trajectory
            summary["online_metrics"] = evaluate_into(out, rec, lane_map, eval_kw, name="online")
        summary["metrics"] = evaluate_into(out, rec, lane_map, eval_kw, plots=plots)
    if is_dataclass(getattr(loc.backend, "stats", None)):  # the graph's pose-factor bookkeeping (BackendStats)
        summary["backend_stats"] = asdict(loc.backend.stats)
    if hasattr(loc.backend, "latency_ms") and loc.backend.latency_ms:
        lat = np.array(loc.backend.latency_ms)
        summary["backend_latency_ms"] = {"mean": float(lat.mean()), "max": float(lat.max())}
    write_run_files(out, None, summary)
    return summary


def smooth_recording(rec: Recording, cfg: PipelineConfig, out: Path, max_frames: int | None = None,
                     progress: bool = True, eval_kw: dict | None = None, plots: bool = False) -> dict:
    """Offline: run the front end (with the online iSAM2 graph for its feedback) and hand the very same
    factors to one batch Levenberg-Marquardt graph; ``trajectory.tum`` is the smoothed result,
    ``online.tum`` the online one beside it."""
    return localize_recording(rec, cfg, out, backend="isam2", max_frames=max_frames, progress=progress,
                              eval_kw=eval_kw, plots=plots, smooth=True)


class CameraStream:
    """A live camera as a recording-like source: frames stamped with the wall clock as they arrive."""

    def __init__(self, index: int, camera, map_path: Path, start_pose, start_sigma=None):
        import cv2
        self.cap = cv2.VideoCapture(index)
        if not self.cap.isOpened():
            raise ValueError(f"camera {index} cannot be opened")
        self.name, self.root, self.camera, self.map_path = f"camera{index}", Path("."), camera, map_path
        self.start_pose, self.start_sigma, self.groundtruth = start_pose, start_sigma, None
        self.skipped: list[int] = []

    def __len__(self) -> int:
        return 10 ** 9  # until stopped

    def frames(self, start: int = 0, stop: int | None = None):
        from .formats.recording import Frame
        i = 0
        while stop is None or i < stop:
            ok, img = self.cap.read()
            if not ok:
                return
            yield Frame(i, time.time(), img)
            i += 1

    def load_map(self):
        from .formats.maps import read_map
        return read_map(self.map_path)


def _parse_pose(text: str) -> np.ndarray:
    try:
        v = np.array([float(x) for x in text.split(",")])
    except ValueError:
        v = np.zeros(0)
    if v.shape != (3,):
        raise ValueError(f"--start must be 'x,y,yaw' in metres and radians, got {text!r}")
    return v


def input_source(recording: Path | None, video: Path | None = None, camera_index: int | None = None,
                 camera_file: Path | None = None, map_path: Path | None = None, start: str | None = None):
    """What to localise: a recording folder, or a video file / live camera plus camera.yaml, map and start."""
    from .formats.camera import read_camera
    from .formats.recording import Recording, VideoFile, read_recording
    if sum(x is not None for x in (recording, video, camera_index)) != 1:
        raise ValueError("give exactly one of RECORDING, --video PATH or --camera INDEX")
    if recording is not None:
        rec = read_recording(recording)
        if camera_file is not None:
            rec.camera = read_camera(camera_file)
        if map_path is not None:
            rec.map_path = Path(map_path)
        if start is not None:
            rec.start_pose = _parse_pose(start)
        return rec
    if camera_file is None or map_path is None or start is None:
        raise ValueError("--video and --camera need --camera-file, --map and --start")
    camera, pose = read_camera(camera_file), _parse_pose(start)
    if camera_index is not None:
        return CameraStream(camera_index, camera, Path(map_path), pose)
    src = VideoFile(Path(video))
    return Recording(Path(video).parent, Path(video).stem, camera, src, np.arange(len(src)) / src.fps,
                     map_path=Path(map_path), start_pose=pose)


def print_summary(summary: dict, folder: Path) -> None:
    """A short table at the end of a run."""
    from rich.console import Console
    from rich.table import Table
    con = Console(stderr=False)
    tab = Table(title=f"{summary.get('backend', '')} on {Path(summary.get('recording', '')).name}")
    tab.add_column("quantity")
    tab.add_column("value", justify="right")
    rows = [("frames", summary.get("frames")), ("frames/s", summary.get("fps")),
            ("failed VO steps", summary.get("vo_failed")), ("PF updates skipped", summary.get("pf_skipped")),
            ("multimodal frames", summary.get("multimodal")), ("unreadable frames", len(summary.get("skipped_frames", [])))]
    m = summary.get("metrics")
    if m:
        v = m["vehicle_frame"]
        rows += [("lateral MAE (m)", v["lateral_m"]["mae"]), ("longitudinal RMSE (m)", v["longitudinal_m"]["rmse"]),
                 ("heading MAE (rad)", math.radians(v["heading_deg"]["mae"])),
                 ("ATE RMSE (m)", m["ate"]["translation_m"]["rmse"]), ("max error (m)", m["ate"]["translation_m"]["max"])]
    for k, val in rows:
        tab.add_row(k, f"{val:.4g}" if isinstance(val, float) else str(val))
    con.print(tab)
    if summary.get("interrupted"):
        con.print("[yellow]interrupted: the files hold every frame processed so far[/yellow]")
    con.print(f"results in {folder}")
