"""The ``fgloc`` command line (typer). Each command only wires library calls together."""
from __future__ import annotations

import logging
import math
import sys
from pathlib import Path
from typing import List, Optional

import typer

from .formats import FormatError

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="fgloc: camera-only localisation on a known track (BEV, lane masks, VO, PF, GTSAM).")
calibrate_app = typer.Typer(no_args_is_help=True, help="Camera calibration: intrinsics from a chessboard, BEV from motion.")
app.add_typer(calibrate_app, name="calibrate")

ConfigOpt = typer.Option(None, "--config", "-c", help="pipeline config YAML (default: built-in defaults)")
SetOpt = typer.Option(None, "--set", help="override a config value: section.key=value (repeatable)")
OutOpt = typer.Option(None, "--out", "-o", help="results folder (default: results/<timestamp>-<name>)")
OverwriteOpt = typer.Option(False, "--overwrite", help="allow writing into an existing non-empty folder")


def _num(x, digits: int) -> str:
    """A report number for a table: '-' where it was not measured (None, NaN) or is infinite."""
    return "-" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def _fail(msg: str, code: int = 1) -> None:
    typer.secho(f"error: {msg}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code)


@app.callback()
def main(verbose: bool = typer.Option(False, "--verbose", "-v", help="debug logging")) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")


@app.command()
def simulate(map: Path = typer.Argument(..., help="map folder (SPEC map.yaml, with routes.geojson)"),
             out: Path = typer.Option(..., "--out", "-o", help="recording folder to write"),
             laps: float = typer.Option(1.0, help="number of laps (an open route is driven to its end)"),
             route: Optional[str] = typer.Option(None, help="route name in the map's routes (default: the first)"),
             conditions: str = typer.Option("realistic", help="conditions preset: ideal, realistic, hard"),
             seed: int = typer.Option(0, help="random seed (the output is deterministic per seed)"),
             max_frames: Optional[int] = typer.Option(None, "--max-frames", help="stop after this many frames"),
             start_s: float = typer.Option(0.0, "--start-s", help="start at this arc length along the route, m"),
             fps: float = typer.Option(30.0, help="frames per second"),
             camera: Optional[Path] = typer.Option(None, help="camera.yaml (default configs/cameras/kart-sim.yaml)"),
             imprecise_map: Optional[bool] = typer.Option(
                 None, "--imprecise-map/--exact-map",
                 help="hand the localizer a perturbed copy of the map (default: as the preset says)"),
             stops: bool = typer.Option(False, "--stops", help="stand at the route's stop lines"),
             overwrite: bool = OverwriteOpt) -> None:
    """Render a synthetic recording with exact ground truth from a map."""
    from .results import ResultsExistError
    from .sim import simulate as run_simulation

    try:
        folder = run_simulation(map, out, laps=laps, route=route, conditions=conditions, seed=seed,
                                camera=camera, fps=fps, max_frames=max_frames, start_s=start_s,
                                imprecise_map=imprecise_map, overwrite=overwrite, stops=stops)
    except (ValueError, ResultsExistError) as e:
        _fail(str(e))
    typer.echo(f"wrote {folder}")


@app.command()
def odometry(recording: Path = typer.Argument(..., help="recording folder"),
             out: Optional[Path] = OutOpt, config: Optional[Path] = ConfigOpt,
             set_: Optional[List[str]] = SetOpt, overwrite: bool = OverwriteOpt,
             camera_file: Optional[Path] = typer.Option(None, "--camera-file", help="camera.yaml overriding the recording's"),
             max_frames: Optional[int] = typer.Option(None, "--max-frames", help="stop after this many frames")) -> None:
    """Dead-reckon a recording with visual odometry from its start pose."""
    from dataclasses import replace

    from .config import load_config
    from .formats.camera import read_camera
    from .formats.recording import read_recording
    from .formats.trajectory import write_tum
    from .odometry import dead_reckon, drift
    from .results import ResultsExistError, results_folder, write_run_files

    cfg = load_config(config, set_ or [])
    rec = read_recording(recording)
    if camera_file is not None:
        rec = replace(rec, camera=read_camera(camera_file))
    try:
        folder = results_folder(out, cfg.output.results_dir, name=f"odometry-{rec.name}", overwrite=overwrite)
    except ResultsExistError as e:
        _fail(str(e))
    traj, summary = dead_reckon(rec, cfg, max_frames=max_frames)
    write_tum(traj, folder / "odometry.tum", header=f"t x y z qx qy qz qw (VO dead reckoning, {rec.name})")
    summary["recording"] = str(rec.root)
    summary["camera"] = str(camera_file) if camera_file is not None else "recording"
    if rec.groundtruth is not None and len(traj) > 1:
        try:
            gt_len = rec.groundtruth.subset(rec.groundtruth.t <= traj.t[-1]).path_length()
            lengths = [v for v in (1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0) if v <= gt_len / 2][-3:] or [gt_len / 2]
            summary["drift"] = drift(traj, rec.groundtruth, lengths=lengths)
        except ValueError as e:  # no overlap with the ground truth
            typer.echo(f"no drift figure: {e}")
    write_run_files(folder, cfg, summary)
    typer.echo(f"{summary['frames']} frames, {summary['failed_steps']} failed steps, "
               f"{summary['path_length_m']:.1f} m, VO {summary['vo_ms_per_frame']:.2f} ms/frame "
               f"({summary['vo_cpu_ms_per_frame']:.2f} ms CPU)")
    if "drift" in summary:
        d = summary["drift"]
        typer.echo(f"drift vs ground truth: {d['translation_pct']:.2f} % of distance, "
                   f"{d['heading_deg_per_100m']:.2f} deg/100 m (segments {d['lengths_m']} m); "
                   f"end error {d['end_error_m']:.3f} m over {d['gt_path_m']:.1f} m")
    typer.echo(f"wrote {folder / 'odometry.tum'}")


def _pipeline_input(recording, video, camera_index, camera_file, map_, start):
    """The recording to localise: a recording folder, or a video file / live camera with a camera.yaml."""
    from .pipeline import input_source
    try:
        return input_source(recording, video=video, camera_index=camera_index, camera_file=camera_file,
                            map_path=map_, start=start)
    except ValueError as e:
        _fail(str(e))


@app.command()
def localize(recording: Optional[Path] = typer.Argument(None, help="recording folder"),
             backend: str = typer.Option("isam2", help="isam2, kalman or odometry"),
             out: Optional[Path] = OutOpt, config: Optional[Path] = ConfigOpt,
             set_: Optional[List[str]] = SetOpt, overwrite: bool = OverwriteOpt,
             video: Optional[Path] = typer.Option(None, "--video", help="a video file instead of a recording"),
             camera_index: Optional[int] = typer.Option(None, "--camera", help="a live camera (OpenCV index)"),
             camera_file: Optional[Path] = typer.Option(None, "--camera-file", help="camera.yaml (required for --video/--camera; overrides a recording's)"),
             map_: Optional[Path] = typer.Option(None, "--map", help="map folder (default: the recording's)"),
             start: Optional[str] = typer.Option(None, "--start", help="start pose x,y,yaw (default: the recording's)"),
             max_frames: Optional[int] = typer.Option(None, "--max-frames", help="stop after this many frames"),
             rerun: Optional[Path] = typer.Option(None, "--rerun", help="write a rerun .rrd recording"),
             spawn: bool = typer.Option(False, "--spawn", help="stream to a spawned rerun viewer")) -> None:
    """Localise a recording online, frame by frame (BEV, lanes, VO, PF, back end)."""
    from .config import load_config
    from .pipeline import localize_recording, print_summary
    from .results import ResultsExistError, results_folder

    if backend not in ("isam2", "kalman", "odometry"):
        _fail(f"unknown back end {backend!r}: choose isam2, kalman or odometry")
    cfg = load_config(config, set_ or [])
    rec = _pipeline_input(recording, video, camera_index, camera_file, map_, start)
    try:
        folder = results_folder(out, cfg.output.results_dir, name=f"localize-{backend}-{rec.name}", overwrite=overwrite)
    except ResultsExistError as e:
        _fail(str(e))
    logger = None
    if rerun is not None or spawn:
        from .viz import RerunLogger
        logger = RerunLogger(rerun, spawn=spawn, lane_map=rec.load_map(), recording_name=rec.name)
    try:
        summary = localize_recording(rec, cfg, folder, backend=backend, max_frames=max_frames, rerun=logger)
    finally:
        if logger is not None:
            logger.close()
    print_summary(summary, folder)
    if summary.get("interrupted"):
        raise typer.Exit(130)


@app.command()
def smooth(recording: Path = typer.Argument(..., help="recording folder"),
           out: Optional[Path] = OutOpt, config: Optional[Path] = ConfigOpt,
           set_: Optional[List[str]] = SetOpt, overwrite: bool = OverwriteOpt,
           max_frames: Optional[int] = typer.Option(None, "--max-frames", help="use only this many frames")) -> None:
    """Localise a recording offline: the same factors as online, optimised in one batch (Levenberg-Marquardt)."""
    from .config import load_config
    from .formats.recording import read_recording
    from .pipeline import print_summary, smooth_recording
    from .results import ResultsExistError, results_folder

    cfg = load_config(config, set_ or [])
    rec = read_recording(recording)
    try:
        folder = results_folder(out, cfg.output.results_dir, name=f"smooth-{rec.name}", overwrite=overwrite)
    except ResultsExistError as e:
        _fail(str(e))
    print_summary(smooth_recording(rec, cfg, folder, max_frames=max_frames), folder)


@app.command("build-map")
def build_map(recordings: List[Path] = typer.Argument(..., help="recording folders"),
              out: Path = typer.Option(..., "--out", "-o", help="map folder to write"),
              config: Optional[Path] = ConfigOpt, set_: Optional[List[str]] = SetOpt,
              anchor: str = typer.Option("start", help="start: the map frame is the recordings' start poses; "
                                         "none: the first recording starts at the identity"),
              anchor_points: Optional[Path] = typer.Option(
                  None, "--anchor-points", help="CSV of hand-marked points, one 'x_built,y_built,x_map,y_map' a line "
                  "(m; built = the frame of this build without them, e.g. read off its lanes.png; map = the chosen "
                  "frame; header line and # comments allowed; >= 2 points): the pose graph is solved again with "
                  "them as factors, so the map is written in the chosen frame; residuals in report.json"),
              resolution: Optional[float] = typer.Option(None, help="map m/px (default: mapping.resolution)"),
              camera: Optional[Path] = typer.Option(None, help="camera.yaml to use instead of the recordings' own"),
              max_frames: Optional[int] = typer.Option(None, "--max-frames", help="use only the first N frames"),
              exclude_y_below: Optional[float] = typer.Option(
                  None, "--exclude-y-below", help="score the trajectory against GT without GT poses whose y (m) is "
                  "below this, e.g. 0 for the Duckietown run (a watchtower error, see the data README)"),
              overwrite: bool = OverwriteOpt) -> None:
    """Build a lane map from recorded laps, with loop closure."""
    from dataclasses import replace

    from rich.console import Console
    from rich.table import Table

    from .config import load_config
    from .formats.camera import read_camera
    from .formats.recording import read_recording
    from .mapping import ANCHORS, track_recording, write_build
    from .mapping import build_map as run_build
    from .mapping.anchor import fit_anchor, read_anchor_points
    from .results import ResultsExistError, results_folder

    if anchor not in ANCHORS:
        _fail(f"--anchor must be one of {ANCHORS}, got {anchor!r}")
    points = None
    if anchor_points is not None:
        try:
            points = read_anchor_points(anchor_points)
            fit_anchor(points)  # bad points fail here, before the recordings are tracked
        except (OSError, ValueError) as e:
            _fail(f"--anchor-points {anchor_points}: {e}")
    cfg = load_config(config, set_ or [])
    if resolution is not None:
        cfg.mapping.resolution = resolution
    try:
        folder = results_folder(out, overwrite=overwrite)
    except ResultsExistError as e:
        _fail(str(e))
    cam = read_camera(camera) if camera is not None else None
    tracks = []
    for path in recordings:
        rec = read_recording(path)
        if cam is not None:
            rec = replace(rec, camera=cam)
        try:
            tracks.append(track_recording(rec, cfg, anchor=anchor, max_frames=max_frames))
        except ValueError as e:
            _fail(str(e))
    result = run_build(tracks, cfg, anchor=anchor, anchor_points=points, exclude_y_below=exclude_y_below)
    write_build(result, folder, cfg, [str(p) for p in recordings])

    r = result.report
    console = Console(width=max(Console().width, 120))
    table = Table(title=f"loop closures: {r['proposed']} proposed, {r['accepted']} accepted, {r['rejected']} rejected")
    for col in ("a", "b", "path m", "fitness", "rmse m", "peak ratio", "correction m", "residual m", "result"):
        table.add_column(col, justify="right")
    for c in r["closures"]:
        table.add_row(f"{c['a_recording']}@{c['a_s_m']:.1f}", f"{c['b_recording']}@{c['b_s_m']:.1f}",
                      f"{c['b_s_m'] - c['a_s_m']:.1f}" if c["a_recording"] == c["b_recording"] else "-",
                      _num(c["fitness"], 2), _num(c["rmse_m"], 3), f"{c['peak_ratio']:.2f}", f"{c['correction_m']:.2f}",
                      _num(c.get("residual_m"), 3),
                      ("PLANTED " if c["planted"] else "")
                      + (("accepted, across only" if c["slides"] else "accepted") if c["accepted"] else c["reason"]))
    console.print(table)
    for e in r["trajectory_error"]:
        if "translation_m" in e.get("before", {}) and "translation_m" in e.get("after", {}):
            b, a = e["before"]["translation_m"], e["after"]["translation_m"]
            console.print(f"{e['recording']}: trajectory error vs ground truth before / after closure: median "
                          f"{b['median']:.3f} / {a['median']:.3f} m, p95 {b['p95']:.3f} / {a['p95']:.3f} m, "
                          f"max {b['max']:.3f} / {a['max']:.3f} m"
                          + (f" ({e['excluded_gt_y_below']['poses']} GT poses at y < "
                             f"{e['excluded_gt_y_below']['y_m']:g} m excluded)" if "excluded_gt_y_below" in e else ""))
    p = r["planted_false_candidate"]
    if p is not None:
        console.print(f"planted false candidate: {'ACCEPTED (verifier too lax!)' if p['accepted'] else 'rejected'} "
                      f"({p['reason']})")
    if r["anchor_points"] is not None:
        f = r["anchor_points"]
        console.print(f"anchored by {len(f['points'])} points: rigid fit {f['transform']['x_m']:.3f}, "
                      f"{f['transform']['y_m']:.3f} m, {f['transform']['yaw_deg']:.3f} deg, residual rmse "
                      f"{f['rigid_rmse_m']:.3f} m; after the graph with them rmse {f['rmse_m']:.3f} m, max "
                      f"{max(p['residual_m'] for p in f['points']):.3f} m")
    console.print(f"wrote {folder} ({r['map']['shape'][1]}x{r['map']['shape'][0]} px at {r['map']['resolution']} m/px)")


@app.command("eval")
def eval_(estimate: Path = typer.Argument(..., help="estimated trajectory (TUM; its covariance CSV beside it is read)"),
          groundtruth: Path = typer.Argument(..., help="ground-truth trajectory (TUM), or a recording folder with one"),
          map: Optional[Path] = typer.Option(None, "--map", help="map folder, for plots and straights "
                                             "(default: the recording's map when GROUNDTRUTH is a recording)"),
          out: Optional[Path] = typer.Option(None, "--out", "-o", help="folder for the table and plots "
                                             "(default: eval/ beside ESTIMATE)"),
          exclude_y_below: Optional[float] = typer.Option(None, "--exclude-y-below", help="drop frames whose GT "
                                                          "y (m) is below this, e.g. 0 for Duckietown"),
          align: bool = typer.Option(False, "--align", help="SE(2)-align the estimate to GT first (odometry)"),
          max_gap: float = typer.Option(0.2, "--max-gap", help="largest GT spacing (s) to interpolate across"),
          rpe_length: Optional[List[float]] = typer.Option(None, "--rpe-length", help="RPE segment length in m "
                                                           "(repeatable; default 5 10 20 50)"),
          straight_curvature: float = typer.Option(0.03, help="straights: largest |curvature| (1/m)"),
          straight_window: float = typer.Option(2.0, help="straights: path length (m) curvature is measured over"),
          straight_min_length: float = typer.Option(3.0, help="straights: shortest straight run (m)"),
          particles: Optional[Path] = typer.Option(None, "--particles", help="particle snapshots (.npz; default: "
                                                   "particles.npz beside ESTIMATE if present)"),
          no_plots: bool = typer.Option(False, "--no-plots", help="write the tables only")) -> None:
    """Score a trajectory against ground truth: lateral, longitudinal, heading errors, ATE, RPE."""
    from rich.console import Console
    from rich.table import Table

    from . import metrics
    from .formats.maps import read_map
    from .formats.recording import read_recording
    from .formats.trajectory import read_tum

    est = read_tum(estimate)
    if groundtruth.is_dir():
        rec = read_recording(groundtruth)
        if rec.groundtruth is None:
            _fail(f"{groundtruth}: the recording has no groundtruth")
        gt = rec.groundtruth
        map = map if map is not None else rec.map_path
    else:
        gt = read_tum(groundtruth)
    lane_map = read_map(map) if map is not None else None
    try:
        ev = metrics.evaluate(est, gt, lane_map, exclude_y_below=exclude_y_below, align=align, max_gap=max_gap,
                              rpe_lengths=tuple(rpe_length) if rpe_length else metrics.DEFAULT_RPE_LENGTHS,
                              max_curvature=straight_curvature, straight_window=straight_window,
                              straight_min_length=straight_min_length)
    except ValueError as e:
        _fail(f"{estimate} vs {groundtruth}: {e}")
    folder = out if out is not None else estimate.parent / "eval"
    written = metrics.write_evaluation(folder, ev, title=estimate.stem)
    if not no_plots:
        from .plots import read_particles, write_plots
        if particles is None and (estimate.parent / "particles.npz").is_file():
            particles = estimate.parent / "particles.npz"
        snaps = read_particles(particles) if particles is not None else None
        a = ev.scored()
        cols = ev.errors()
        written += write_plots(folder, a.t, a.est, a.gt, cols, a.est_cov, lane_map, snaps, title=estimate.stem)

    s = ev.summary
    table = Table(title=f"{estimate.name}: {s['frames']['used']} frames, {s['path_length_m']:.1f} m")
    table.add_column("error")
    for c in metrics.STAT_COLS:
        table.add_column(c, justify="right")
    for label, st in metrics.summary_rows(s):
        table.add_row(label, *(f"{st[c]:.4g}" for c in metrics.STAT_COLS))
    console = Console()
    console = console if console.width >= 120 else Console(width=120)  # the table needs its 9 columns
    console.print(table)
    if "translation_pct" in s["rpe"]:
        console.print(f"RPE (KITTI, mean over segments): {s['rpe']['translation_pct']:.3g} %, "
                      f"{s['rpe']['rotation_deg_per_100m']:.3g} deg/100 m")
    if s["sigma"]:
        console.print(f"mean sigma: longitudinal {s['sigma']['mean_longitudinal_m']:.3g} m, lateral "
                      f"{s['sigma']['mean_lateral_m']:.3g} m, heading {s['sigma']['mean_heading_deg']:.3g} deg")
    c = s["consistency"]
    if c and c.get("frames"):
        i = c["inside_2sigma"]
        console.print(f"inside 2 sigma (expect {c['expected_inside']:.3f}): longitudinal {i['longitudinal']:.3f}, "
                      f"lateral {i['lateral']:.3f}, heading {i['heading']:.3f}, NEES {i['nees_3dof']:.3f}; "
                      f"mean NEES {c['nees_mean']:.3g} (95 % bounds {c['nees_mean_bounds_95'][0]:.3g}.."
                      f"{c['nees_mean_bounds_95'][1]:.3g})")
    console.print(f"wrote {', '.join(p.name for p in written)} to {folder}")


@app.command()
def bench(backend: str = typer.Option("isam2", help="isam2, kalman or odometry"),
          frames: int = typer.Option(300, help="frames of the fixed simulated recording"),
          recording: Optional[Path] = typer.Option(None, help="benchmark this recording instead"),
          config: Optional[Path] = ConfigOpt, set_: Optional[List[str]] = SetOpt,
          out: Optional[Path] = typer.Option(None, "--out", "-o", help="write bench.json here")) -> None:
    """Per-stage speed (ms/frame) of the online pipeline on a fixed simulated recording, on one core."""
    import json
    import os

    if os.environ.get("OMP_NUM_THREADS") != "1":  # thread pools read this at import: restart pinned to one core
        os.environ.update(OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
        os.execv(sys.executable, [sys.executable, "-m", "fgloc", *sys.argv[1:]])
    from .bench import bench_recording, print_bench, run_bench
    from .config import load_config

    cfg = load_config(config, set_ or [])
    repo = Path(__file__).resolve().parents[1]
    rec = recording or bench_recording(Path(cfg.output.results_dir) / f"bench-recording-{frames}", frames,
                                       repo / "maps" / "rdw-practice")
    result = run_bench(rec, cfg, backend=backend, frames=frames)
    print_bench(result)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "bench.json").write_text(json.dumps(result, indent=1))


@calibrate_app.command("intrinsics")
def calibrate_intrinsics(images: List[Path] = typer.Argument(..., help="chessboard photos"),
                         out: Path = typer.Option(..., "--out", "-o", help="camera.yaml to write"),
                         pattern: str = typer.Option("9x6", help="inner corners of the board, COLUMNSxROWS"),
                         square: float = typer.Option(1.0, help="board square size, m (scales board poses only)"),
                         height: Optional[float] = typer.Option(None, help="camera height above the ground, m"),
                         pitch: Optional[float] = typer.Option(None, help="camera pitch, degrees down from level"),
                         overwrite: bool = OverwriteOpt) -> None:
    """Intrinsics and distortion from chessboard photos.

    A chessboard does not tell the mounting; the file gets --height/--pitch where given, else the
    documented placeholder (x=0, y=0, z=1.0 m, pitch=0.3 rad) -- refine it with `fgloc calibrate bev`.
    """
    import math
    from dataclasses import replace

    from .formats.camera import write_camera
    from .intrinsics import DEFAULT_EXTRINSICS, parse_pattern
    from .intrinsics import calibrate_intrinsics as calibrate

    if out.exists() and not overwrite:
        _fail(f"{out} exists; pass --overwrite to replace it")
    try:
        result = calibrate(images, parse_pattern(pattern), square)
    except (ValueError, FileNotFoundError) as e:
        _fail(str(e))
    ext = DEFAULT_EXTRINSICS
    if height is not None:
        ext = replace(ext, z=height)
    if pitch is not None:
        ext = replace(ext, pitch=math.radians(pitch))
    placeholder = height is None or pitch is None
    cam = replace(result.camera, extrinsics=ext)
    K = cam.K
    note = (f"fgloc calibrate intrinsics: {len(result.used)} of {len(images)} images, RMS {result.rms:.3f} px\n"
            + ("extrinsics partly PLACEHOLDER (not calibrated): refine with `fgloc calibrate bev`"
               if placeholder else "extrinsics from --height/--pitch"))
    write_camera(cam, out, comment=note)
    typer.echo(f"RMS reprojection error {result.rms:.3f} px over {len(result.used)} images "
               f"({len(result.rejected)} rejected); fx={K[0, 0]:.1f} fy={K[1, 1]:.1f} cx={K[0, 2]:.1f} "
               f"cy={K[1, 2]:.1f}; wrote {out}")


@calibrate_app.command("bev")
def calibrate_bev(recording: Path = typer.Argument(..., help="recording folder"),
                  out: Path = typer.Option(..., "--out", "-o", help="refined camera.yaml to write"),
                  max_frames: Optional[int] = typer.Option(None, "--max-frames", help="use only the first N frames"),
                  gap: int = typer.Option(4, help="frames between the two images of a pair"),
                  motion: str = typer.Option("affine", help="BEV motion model: affine or similarity (the paper's)"),
                  no_horizon: bool = typer.Option(False, "--no-horizon",
                                                  help="start from the camera's own pitch/yaw, not the horizon estimate"),
                  config: Optional[Path] = typer.Option(None, "--config", "-c",
                                                        help="take the BEV region from this pipeline config "
                                                             "(default: scaled to the camera height)"),
                  intrinsics: bool = typer.Option(False, "--intrinsics",
                                                  help="also fit focal length, principal point, k1, k2 and roll "
                                                       "from the rigidity of the ground motion (fgloc.rigidity)"),
                  set_: Optional[List[str]] = SetOpt, overwrite: bool = OverwriteOpt) -> None:
    """Refine the camera mounting (pitch, yaw) from the vanishing point of road motion.

    With --intrinsics: vanishing point, then the rigidity fit, then the vanishing point again (the yaw
    and height are invisible to the rigidity fit; the height stays as given)."""
    import numpy as np

    from .autocalib import calibrate_from_motion
    from .bev import BevGrid
    from .config import load_config
    from .formats.camera import write_camera
    from .formats.recording import read_recording

    if motion not in ("affine", "similarity"):
        _fail(f"--motion must be 'affine' or 'similarity', got {motion!r}")
    if out.exists() and not overwrite:
        _fail(f"{out} already exists; pass --overwrite to replace it")
    rec = read_recording(recording)
    grid = BevGrid.from_config(load_config(config, set_ or []).bev) if config or set_ else None
    rigid = None
    try:
        if not intrinsics:
            result = calibrate_from_motion(rec, grid=grid, gap=gap, max_frames=max_frames, motion=motion,
                                           use_horizon=not no_horizon, progress=True)
        else:
            from .rigidity import raw_pairs, refine_from_rigidity, undistort_pairs
            n = len(rec) if max_frames is None else min(max_frames, len(rec))
            raw = raw_pairs(rec.frames(stop=max_frames), rec.camera, gap=gap, progress=True, total=n)
            first = calibrate_from_motion(rec, grid=grid, motion=motion, use_horizon=not no_horizon,
                                          pairs=undistort_pairs(rec.camera, raw))
            rigid = refine_from_rigidity(raw, first.camera)
            typer.echo(rigid.summary())
            result = calibrate_from_motion(rec, rigid.camera, grid=grid, motion=motion, use_horizon=False,
                                           pairs=undistort_pairs(rigid.camera, raw))
            e0, e1 = rec.camera.extrinsics, result.camera.extrinsics
            result.pitch_correction, result.yaw_correction = e1.pitch - e0.pitch, e1.yaw - e0.yaw
    except ValueError as e:
        _fail(str(e))
    for h in result.history:
        typer.echo(f"  {h.stage:8s} pitch {np.degrees(h.pitch):8.3f} deg  yaw {np.degrees(h.yaw):8.3f} deg  "
                   f"pairs {h.n_inliers}/{h.n_pairs}  spread {np.degrees(h.pitch_std):.2f}/{np.degrees(h.yaw_std):.2f} deg")
    typer.echo(result.summary())
    write_camera(result.camera, out, comment=(
        f"fgloc calibrate bev {recording}{' --intrinsics' if rigid else ''}: mounting pitch/yaw from the vanishing "
        "point of motion\n"
        + (f"{rigid.summary()}\n" if rigid else "") +
        f"correction pitch {np.degrees(result.pitch_correction):+.3f} deg, yaw {np.degrees(result.yaw_correction):+.3f} deg "
        f"({result.n_inliers}/{result.n_pairs} frame pairs)"))
    typer.echo(f"wrote {out}")


@app.command()
def faults(recording: Path = typer.Argument(..., help="recording folder to copy with faults"),
           out: Path = typer.Option(..., "--out", "-o", help="recording folder to write"),
           fault: List[str] = typer.Option(..., "--fault", "-f", help="KIND[:param=value,...] (repeatable); kinds: "
                                           "drop gap duplicate reorder black overexpose corrupt blur occluder "
                                           "paint map-shift map-wrong pitch; where: start=FRAME | t=S | s=M, how "
                                           "long: count=N | seconds=S | length=M"),
           repair: bool = typer.Option(False, "--repair", help="drop frames whose timestamp does not increase "
                                       "(what a live pipeline does) instead of writing them as they are"),
           overwrite: bool = OverwriteOpt) -> None:
    """Inject faults into a recording (frames symlinked where unchanged); faults.yaml says what and where."""
    from .faults import apply_faults
    from .results import ResultsExistError

    try:
        folder = apply_faults(recording, out, fault, timestamp_policy="repair" if repair else "keep",
                              overwrite=overwrite)
    except (ValueError, ResultsExistError) as e:
        _fail(str(e))
    typer.echo(f"wrote {folder} (see {folder / 'faults.yaml'})")


@app.command()
def demo(out: Optional[Path] = typer.Option(None, "--out", "-o", help="demo folder (default: results/<timestamp>-demo)"),
         frames: Optional[int] = typer.Option(None, "--frames", help="simulate only this many frames (default: a lap)"),
         backend: str = typer.Option("isam2", help="isam2, kalman or odometry"),
         conditions: str = typer.Option("realistic", help="simulator preset"),
         seed: int = typer.Option(0, help="simulator seed")) -> None:
    """Simulate a lap of the shipped map, localise it online, score it, write figures and a rerun .rrd."""
    from .config import load_config
    from .formats.recording import read_recording
    from .pipeline import localize_recording, print_summary
    from .results import results_folder
    from .sim import simulate
    from .viz import RerunLogger

    cfg = load_config()
    folder = results_folder(out, cfg.output.results_dir, name="demo", overwrite=True)
    map_path = Path(__file__).resolve().parents[1] / "maps" / "rdw-practice"
    typer.echo(f"1/3 simulating a lap of {map_path.name} ({conditions}, seed {seed}) into {folder / 'recording'}")
    simulate(map_path, folder / "recording", route="lap-left", conditions=conditions, seed=seed, max_frames=frames,
             overwrite=True)
    rec = read_recording(folder / "recording")
    typer.echo(f"2/3 localising {len(rec)} frames online with the {backend} back end")
    run = folder / f"localize-{backend}"
    run.mkdir(exist_ok=True)
    with RerunLogger(run / "demo.rrd", lane_map=rec.load_map(), recording_name="fgloc demo") as logger:
        summary = localize_recording(rec, cfg, run, backend=backend, rerun=logger, plots=True)
    typer.echo("3/3 scored against the simulator's ground truth")
    print_summary(summary, run)
    typer.echo(f"figures: {run}/trajectory.png, errors.png, error_cdf.png; rerun: rerun {run / 'demo.rrd'}")


def run() -> None:
    try:
        app()
    except FormatError as e:  # bad input files: one clear line, no traceback
        typer.secho(f"error: {e}", fg=typer.colors.RED, err=True)
        sys.exit(1)


if __name__ == "__main__":
    run()
