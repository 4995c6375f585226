"""Evaluation figures and the ``fgloc eval`` command on a synthetic stadium lap."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from test_metrics import PERIMETER, stadium
from typer.testing import CliRunner

from fgloc import metrics as M
from fgloc.cli import app
from fgloc.formats import FormatError
from fgloc.formats.maps import LaneMap, Route, write_map
from fgloc.formats.trajectory import Trajectory, write_tum
from fgloc.geometry import compose, rotate_cov
from fgloc.plots import ParticleSnapshot, read_particles, write_particles, write_plots


@pytest.fixture(scope="module")
def lap():
    t = np.arange(0, PERIMETER / 3.0, 0.1)
    gt = stadium(3.0 * t)
    est = compose(gt, np.array([0.0, 0.1, 0.0]))  # 0.1 m left of GT throughout
    cov = rotate_cov(np.broadcast_to(np.diag([0.2, 0.08, 0.02]) ** 2, (len(t), 3, 3)), gt[:, 2])
    return t, gt, est, cov


def stadium_map() -> LaneMap:
    """A 0.05 m/px raster with the centre line painted, and the centre line as route 'lap'."""
    res, origin = 0.05, (-10.0, -4.0)
    img = np.zeros((int(20 / res), int(40 / res)), np.uint8)
    pts = stadium(np.arange(0, PERIMETER, 0.05))[:, :2]
    m = LaneMap(img, res, origin, routes={"lap": Route("lap", pts[::10], True)})
    cr = np.round(m.world_to_pixel(pts)).astype(np.int32)
    cv2.polylines(img, [cr], True, 255, 2)
    return m


def red_pixels(png) -> int:
    im = cv2.imread(str(png))
    b, g, r = (im[..., k].astype(int) for k in range(3))
    return int(np.sum((r > 180) & (g < 110) & (b < 110)))


def test_write_plots_draws_each_figure(tmp_path, lap):
    t, gt, est, cov = lap
    a = M.associate(Trajectory(t, est, cov), Trajectory(t, gt))
    errors = M.frame_errors(a, M.straight_mask(a.gt))
    snaps = [ParticleSnapshot(float(t[k]), np.random.default_rng(k).normal(est[k], 0.2, (100, 3))) for k in (10, 100)]
    paths = write_plots(tmp_path, a.t, a.est, a.gt, errors, a.est_cov, stadium_map(), snaps, title="lap")
    assert [p.name for p in paths] == ["trajectory.png", "errors.png", "error_cdf.png", "particles.png"]
    for p in paths:
        im = cv2.imread(str(p))
        assert im is not None and min(im.shape[:2]) > 300, p
    assert red_pixels(tmp_path / "trajectory.png") > 500  # the estimate line is drawn
    assert red_pixels(tmp_path / "errors.png") > 500      # the error curves are drawn


def test_particles_npz_round_trip_and_errors(tmp_path):
    snaps = [ParticleSnapshot(1.5, np.ones((20, 3)), np.full(20, 0.05)), ParticleSnapshot(2.5, np.zeros((20, 3)))]
    back = read_particles(write_particles(tmp_path / "particles.npz", snaps))
    assert [s.t for s in back] == [1.5, 2.5]
    np.testing.assert_allclose(back[0].particles, 1.0, atol=0)
    np.testing.assert_allclose(back[1].weights, 1.0, atol=0)
    np.savez(tmp_path / "bad.npz", t=np.zeros(2), particles=np.zeros((2, 5, 2)))
    with pytest.raises(FormatError, match=r"'particles' must be \(K, M, 3\)"):
        read_particles(tmp_path / "bad.npz")


def test_eval_cli_writes_tables_and_figures(tmp_path, lap):
    t, gt, est, cov = lap
    write_tum(Trajectory(t, gt), tmp_path / "gt.tum")
    write_tum(Trajectory(t, est, cov), tmp_path / "run" / "poses.tum")
    write_map(stadium_map(), tmp_path / "map")
    out = tmp_path / "eval"
    r = CliRunner().invoke(app, ["eval", str(tmp_path / "run" / "poses.tum"), str(tmp_path / "gt.tum"),
                                 "--map", str(tmp_path / "map"), "--out", str(out), "--exclude-y-below", "1.0"])
    assert r.exit_code == 0, r.output
    assert "lateral (m)" in r.output
    s = json.loads((out / "metrics.json").read_text())
    assert s["vehicle_frame"]["lateral_m"]["rmse"] == pytest.approx(0.1, abs=1e-5)  # TUM keeps 6 decimals
    assert s["vehicle_frame"]["longitudinal_m"]["mae"] == pytest.approx(0.0, abs=1e-5)
    assert s["frames"]["excluded"] == int(np.sum(gt[:, 1] < 1.0))
    assert s["straights"]["source"] == "map"
    assert s["sigma"]["mean_lateral_m"] == pytest.approx(0.08, abs=1e-6)
    assert s["consistency"]["inside_2sigma"]["lateral"] == pytest.approx(1.0, abs=1e-12)  # 0.1 < 2 x 0.08
    assert "| lateral (m) |" in (out / "metrics.md").read_text()
    csv = np.loadtxt(out / "errors.csv", delimiter=",", skiprows=1)
    assert csv.shape == (s["frames"]["used"], len(M.ERRORS_CSV_COLUMNS))
    np.testing.assert_allclose(csv[:, 2], 0.1, atol=1e-5)
    for name in ("trajectory.png", "errors.png", "error_cdf.png"):
        assert (out / name).stat().st_size > 10_000


def test_eval_cli_align_and_bad_input(tmp_path, lap):
    t, gt, _, _ = lap
    T = np.array([1.0, -0.5, 0.2])
    write_tum(Trajectory(t, gt), tmp_path / "gt.tum")
    write_tum(Trajectory(t, compose(np.broadcast_to(T, gt.shape), gt)), tmp_path / "odo.tum")
    r = CliRunner().invoke(app, ["eval", str(tmp_path / "odo.tum"), str(tmp_path / "gt.tum"), "--align",
                                 "--no-plots", "--rpe-length", "10"])
    assert r.exit_code == 0, r.output
    s = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert s["ate"]["translation_m"]["mean"] > 0.5
    assert s["ate_aligned"]["translation_m"]["max"] < 1e-5
    assert s["vehicle_frame"]["lateral_m"]["max"] < 1e-5  # the split is computed after alignment
    assert list(s["rpe"]["lengths_m"]) == ["10"] and s["rpe"]["lengths_m"]["10"]["translation_m"]["max"] < 1e-5
    write_tum(Trajectory(t + 1000.0, gt), tmp_path / "late.tum")
    r = CliRunner().invoke(app, ["eval", str(tmp_path / "late.tum"), str(tmp_path / "gt.tum"), "--no-plots"])
    assert r.exit_code == 1
    assert "no estimate time lies within the ground truth" in r.output
