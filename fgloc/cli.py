"""The ``fgloc`` command line (typer). Each command only wires library calls together."""
from __future__ import annotations

import logging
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


def _fail(msg: str, code: int = 1) -> None:
    typer.secho(f"error: {msg}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code)


def _not_built(what: str, issue: int) -> None:
    _fail(f"'{what}' is not built yet (issue {issue})", code=2)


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
             set_: Optional[List[str]] = SetOpt, overwrite: bool = OverwriteOpt) -> None:
    """Dead-reckon a recording with visual odometry from its start pose."""
    from .config import load_config
    from .formats.recording import read_recording
    from .formats.trajectory import write_tum
    from .odometry import dead_reckon, drift
    from .results import ResultsExistError, results_folder, write_run_files

    cfg = load_config(config, set_ or [])
    rec = read_recording(recording)
    try:
        folder = results_folder(out, cfg.output.results_dir, name=f"odometry-{rec.name}", overwrite=overwrite)
    except ResultsExistError as e:
        _fail(str(e))
    traj, summary = dead_reckon(rec, cfg)
    write_tum(traj, folder / "odometry.tum", header=f"t x y z qx qy qz qw (VO dead reckoning, {rec.name})")
    summary["recording"] = str(rec.root)
    if rec.groundtruth is not None and len(traj) > 1:
        try:
            summary["drift"] = drift(traj, rec.groundtruth, lengths=(1.0, 2.0, 5.0, 10.0, 20.0))
        except ValueError as e:  # no overlap with the ground truth
            typer.echo(f"no drift figure: {e}")
    write_run_files(folder, cfg, summary)
    typer.echo(f"{summary['frames']} frames, {summary['failed_steps']} failed steps, "
               f"{summary['path_length_m']:.1f} m, {summary['vo_ms_per_frame']:.2f} ms/frame VO")
    if "drift" in summary:
        d = summary["drift"]
        typer.echo(f"drift vs ground truth: {d['translation_pct']:.2f} % of distance, "
                   f"{d['heading_deg_per_100m']:.2f} deg/100 m (segments {d['lengths_m']} m); "
                   f"end error {d['end_error_m']:.3f} m over {d['gt_path_m']:.1f} m")
    typer.echo(f"wrote {folder / 'odometry.tum'}")


@app.command()
def localize(recording: Optional[Path] = typer.Argument(None, help="recording folder"),
             backend: str = typer.Option("isam2", help="isam2, kalman or odometry"),
             out: Optional[Path] = OutOpt, config: Optional[Path] = ConfigOpt,
             set_: Optional[List[str]] = SetOpt, overwrite: bool = OverwriteOpt) -> None:
    """Localise a recording online, frame by frame."""
    _not_built("localize", 7)


@app.command()
def smooth(recording: Path = typer.Argument(..., help="recording folder"),
           out: Optional[Path] = OutOpt, config: Optional[Path] = ConfigOpt,
           set_: Optional[List[str]] = SetOpt, overwrite: bool = OverwriteOpt) -> None:
    """Localise a recording offline with batch factor-graph smoothing."""
    _not_built("smooth", 7)


@app.command("build-map")
def build_map(recordings: List[Path] = typer.Argument(..., help="recording folders"),
              out: Path = typer.Option(..., "--out", "-o", help="map folder to write"),
              config: Optional[Path] = ConfigOpt, set_: Optional[List[str]] = SetOpt,
              overwrite: bool = OverwriteOpt) -> None:
    """Build a lane map from recorded laps, with loop closure."""
    _not_built("build-map", 8)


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
def bench() -> None:
    """Per-stage speed (ms/frame) on a fixed simulated recording, on one core."""
    _not_built("bench", 9)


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
    from .intrinsics import DEFAULT_EXTRINSICS, calibrate_intrinsics as calibrate, parse_pattern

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
                  set_: Optional[List[str]] = SetOpt, overwrite: bool = OverwriteOpt) -> None:
    """Refine the camera mounting (pitch, yaw) from the vanishing point of road motion."""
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
    try:
        result = calibrate_from_motion(rec, grid=grid, gap=gap, max_frames=max_frames, motion=motion,
                                       use_horizon=not no_horizon, progress=True)
    except ValueError as e:
        _fail(str(e))
    for h in result.history:
        typer.echo(f"  {h.stage:8s} pitch {np.degrees(h.pitch):8.3f} deg  yaw {np.degrees(h.yaw):8.3f} deg  "
                   f"pairs {h.n_inliers}/{h.n_pairs}  spread {np.degrees(h.pitch_std):.2f}/{np.degrees(h.yaw_std):.2f} deg")
    typer.echo(result.summary())
    write_camera(result.camera, out, comment=(
        f"fgloc calibrate bev {recording}: mounting pitch/yaw from the vanishing point of motion\n"
        f"correction pitch {np.degrees(result.pitch_correction):+.3f} deg, yaw {np.degrees(result.yaw_correction):+.3f} deg "
        f"({result.n_inliers}/{result.n_pairs} frame pairs)"))
    typer.echo(f"wrote {out}")


@app.command()
def demo(out: Optional[Path] = OutOpt) -> None:
    """Simulate a lap of the shipped map and run what the pipeline has on it."""
    _not_built("demo", 3)


def run() -> None:
    try:
        app()
    except FormatError as e:  # bad input files: one clear line, no traceback
        typer.secho(f"error: {e}", fg=typer.colors.RED, err=True)
        sys.exit(1)


if __name__ == "__main__":
    run()
