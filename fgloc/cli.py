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
def simulate(map: Path = typer.Argument(..., help="map folder (SPEC map.yaml)"),
             out: Path = typer.Option(..., "--out", "-o", help="recording folder to write"),
             laps: float = typer.Option(1.0, help="number of laps"),
             route: Optional[str] = typer.Option(None, help="route choices at junctions, e.g. 'left'"),
             conditions: str = typer.Option("realistic", help="conditions preset: ideal, realistic, hard"),
             seed: int = typer.Option(0, help="random seed"),
             overwrite: bool = OverwriteOpt) -> None:
    """Render a synthetic recording with exact ground truth from a map."""
    _not_built("simulate", 3)


@app.command()
def odometry(recording: Path = typer.Argument(..., help="recording folder"),
             out: Optional[Path] = OutOpt, config: Optional[Path] = ConfigOpt,
             set_: Optional[List[str]] = SetOpt, overwrite: bool = OverwriteOpt) -> None:
    """Dead-reckon a recording with visual odometry from its start pose."""
    _not_built("odometry", 5)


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
def eval_(estimate: Path = typer.Argument(..., help="estimated trajectory (TUM)"),
          groundtruth: Path = typer.Argument(..., help="ground-truth trajectory (TUM)"),
          map: Optional[Path] = typer.Option(None, "--map", help="map folder, for plots and straights"),
          out: Optional[Path] = typer.Option(None, "--out", "-o", help="folder for the table and plots")) -> None:
    """Score a trajectory against ground truth: lateral, longitudinal, heading errors, ATE, RPE."""
    _not_built("eval", 9)


@app.command()
def bench() -> None:
    """Per-stage speed (ms/frame) on a fixed simulated recording, on one core."""
    _not_built("bench", 9)


@calibrate_app.command("intrinsics")
def calibrate_intrinsics(images: List[Path] = typer.Argument(..., help="chessboard photos"),
                         out: Path = typer.Option(..., "--out", "-o", help="camera.yaml to write")) -> None:
    """Intrinsics and distortion from chessboard photos."""
    _not_built("calibrate intrinsics", 4)


@calibrate_app.command("bev")
def calibrate_bev(recording: Path = typer.Argument(..., help="recording folder"),
                  out: Path = typer.Option(..., "--out", "-o", help="refined camera.yaml to write")) -> None:
    """Refine the camera mounting (pitch, yaw) from the vanishing point of road motion."""
    _not_built("calibrate bev", 4)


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
