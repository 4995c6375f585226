"""The real-data results: one command converts what needs converting into a temporary folder, runs the
real-data suite and writes the results table (markdown) and figures into ``docs/results/realdata/``.

    OMP_NUM_THREADS=1 python eval/realdata.py [--workdir /tmp/fgloc-realdata] [--workers 2] [--skip-suite]

Steps:
1. Duckietown (``$FGLOC_DATA/duckietown-autobot04``): a copy that uses the localisation camera
   ``configs/cameras/duckietown-autobot04-rigid.yaml`` (mounting and intrinsics calibrated from the images;
   tools/with_camera.py), one with the vanishing-point-only camera ``configs/cameras/duckietown-autobot04.yaml``
   (fleet intrinsics; the map-building camera) and one with that camera's height scaled by 0.21/0.236 (the BEV
   lane width is 0.236 m where the map says 0.21 m).
2. KITTI 01 clip: tools/convert_kitti.py into the workdir.
3. Visual odometry drift against GT for both (``fgloc.odometry.dead_reckon`` + ``drift``; Duckietown
   scored without GT poses at y < 0), and for Duckietown the camera-to-GT clock offset where the VO's
   heading changes best match the GT's (``eval/gt_quality.py``).
4. ``eval/suites/realdata.yaml`` (every back end on Duckietown, GT y < 0 excluded; 3 x 3 VO and PF seed
   sweeps) via ``fgloc.suite``.
5. Duckietown map building with loop closure (``eval/bench_mapping.py`` ``duckietown``).
6. ``docs/results/realdata/README.md`` (tables, targets of issue 11 with pass/fail) and figures
   (tools/make_realdata_figures.py); a diagnostic table scores the same Duckietown trajectories on the GT
   clock and without the GT poses that fail the GT's own heading-vs-motion check, and the image check of the GT
   heading (``eval/gt_quality.py``).
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from fgloc.config import load_config
from fgloc.formats.recording import read_recording
from fgloc.odometry import dead_reckon, drift

DATA = Path(os.environ.get("FGLOC_DATA", REPO.parent / "shared" / "data"))
DOCS = REPO / "docs" / "results" / "realdata"
SUITE = REPO / "eval" / "suites" / "realdata.yaml"
CAMERA = REPO / "configs" / "cameras" / "duckietown-autobot04-rigid.yaml"  # localisation: intrinsics fitted too
CAMERA_VP = REPO / "configs" / "cameras" / "duckietown-autobot04.yaml"    # vanishing point only: map building
HEIGHT_SCALE = 0.21 / 0.236  # map lane width / BEV lane width (eval/calib_report.py)
TARGETS = {"lateral_mae_m": 0.05, "heading_mae_rad": 0.05, "longitudinal_rmse_m": 0.15, "max_error_m": 0.15}


def _tool(name: str, folder: str = "tools"):
    spec = importlib.util.spec_from_file_location(name, REPO / folder / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def prepare(workdir: Path) -> dict[str, Path]:
    """The recordings the suite and the drift figures read, written into ``workdir``."""
    with_camera = _tool("with_camera").with_camera
    duck = DATA / "duckietown-autobot04"
    recs = {"duckietown": with_camera(duck, CAMERA, workdir / "duckietown-autobot04-rigid"),
            "duckietown-vp": with_camera(duck, CAMERA_VP, workdir / "duckietown-autobot04-cal"),
            "duckietown-h089": with_camera(duck, CAMERA_VP, workdir / "duckietown-autobot04-h089", HEIGHT_SCALE)}
    kitti = workdir / "kitti01"
    if not (kitti / "recording.yaml").is_file():
        _tool("convert_kitti").convert(DATA / "kitti-odometry-01-clip", kitti)
    recs["kitti01"] = kitti
    return recs


def vp_settings() -> list[str]:
    """The vanishing-point camera's ``--set`` values: those of the suite's ``duckietown-vp`` job."""
    from fgloc.suite import load_suite
    return next(j["set"] for j in load_suite(SUITE)["jobs"] if j["name"] == "duckietown-vp")


def vo_drift(recs: dict[str, Path]) -> list[dict]:
    """Dead-reckoning drift rows: (name, config, lengths, translation %, heading deg/100 m, end error);
    Duckietown rows also carry ``clock_offset_s`` / ``clock_corr`` (:func:`gt_quality.clock_offset`)."""
    gq = _tool("gt_quality", "eval")
    rows, vp = [], vp_settings()
    for name, config, sets, lengths, keep in [
            ("duckietown", "configs/duckietown.yaml", [], (1.0, 2.0, 5.0), lambda g: g[:, 1] >= 0.0),
            ("duckietown-vp", "configs/duckietown.yaml", vp, (1.0, 2.0, 5.0), lambda g: g[:, 1] >= 0.0),
            ("duckietown-h089", "configs/duckietown.yaml", vp, (1.0, 2.0, 5.0), lambda g: g[:, 1] >= 0.0),
            ("kitti01", "configs/kitti.yaml", [], (10.0, 20.0, 40.0), None)]:
        rec = read_recording(recs[name])
        cfg = load_config(REPO / config, sets)
        traj, summary = dead_reckon(rec, cfg, progress=False)
        d = drift(traj, rec.groundtruth, lengths=lengths, keep_fn=keep)
        row = {"recording": name, "config": " ".join([config] + [f"--set {x}" for x in sets]), "frames": summary["frames"],
               "failed_steps": summary["failed_steps"], "path_m": summary["path_length_m"],
               "ms_per_frame": summary["vo_ms_per_frame"], **d}
        if keep is not None:
            row["clock_offset_s"], row["clock_corr"] = gq.clock_offset(traj, rec.groundtruth, keep_fn=keep)
        else:
            row["pitch_corr"], row["pct_per_deg"], row["pitch_range_deg"] = step_error_vs_pitch(traj, rec.groundtruth)
        rows.append(row)
    return rows


def step_error_vs_pitch(traj, gt) -> tuple[float, float, float]:
    """KITTI: how the VO's per-frame forward error follows the camera's pitch in the world (the road grade
    under the car; from the 3-D ground truth): (correlation, % of the step per degree, pitch range deg).
    A flat-road BEV reads a road that tilts away from the car's plane at a wrong scale."""
    from fgloc.geometry import between
    T = _tool("convert_kitti").read_poses(DATA / "kitti-odometry-01-clip" / "poses.txt")[:len(traj.t)]
    z = T[:, :3, 2]  # optical axis in the world (y down)
    pitch = np.degrees(np.arctan2(-z[:, 1], np.hypot(z[:, 0], z[:, 2])))
    e, g = traj.poses, gt.poses[:len(traj.t)]
    rel = np.array([between(e[k - 1], e[k])[0] / between(g[k - 1], g[k])[0] - 1.0 for k in range(1, len(e))])
    mid = 0.5 * (pitch[1:] + pitch[:-1])
    return (float(np.corrcoef(rel, mid)[0, 1]), float(100 * np.polyfit(mid, rel, 1)[0]),
            float(np.ptp(pitch)))


def _num(r: dict, *keys, scale: float = 1.0):
    for k in keys:
        if not isinstance(r, dict) or k not in r:
            return None
        r = r[k]
    return r * scale if isinstance(r, (int, float)) else None


def _f(v, digits: int = 3) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


# the issue-11 figures of a suite result: name -> (dotted key, scale to the table's unit)
FIGURES = {"lateral": ("metrics.vehicle_frame.lateral_m.mae", 1.0),
           "heading": ("metrics.vehicle_frame.heading_deg.mae", math.pi / 180),
           "longitudinal": ("metrics.vehicle_frame.longitudinal_m.rmse", 1.0),
           "max": ("metrics.ate.translation_m.max", 1.0)}


def _figure(r: dict, name: str):
    key, scale = FIGURES[name]
    return _num(r, *key.split("."), scale=scale)


def _held(r: dict) -> bool:
    """A run that was not lost: lateral MAE and longitudinal RMSE within the issue-11 targets."""
    lat, lon = _figure(r, "lateral"), _figure(r, "longitudinal")
    return lat is not None and lon is not None and lat < TARGETS["lateral_mae_m"] and lon < TARGETS["longitudinal_rmse_m"]


def localisation_rows(results: list[dict]) -> list[list[str]]:
    rows = []
    for r in results:
        if "error" in r:
            rows.append([r["job"], r["backend"], "error: " + r["error"][:80]] + [""] * 8)
            continue
        m = r.get("metrics", {})
        fr = m.get("frames", {})
        lat, hdg, lon, mx = (_figure(r, k) for k in ("lateral", "heading", "longitudinal", "max"))
        ok = _held(r) and hdg is not None and mx is not None and hdg < TARGETS["heading_mae_rad"] and \
            mx < TARGETS["max_error_m"]
        rows.append([r["job"], r["backend"], (f"{fr.get('used', '-')}/{fr.get('associated', '-')} "
                     f"({fr.get('excluded', '-')} excl.)"), _f(lat), _f(hdg), _f(lon),
                     _f(_num(m, "ate", "translation_m", "rmse")), _f(mx),
                     _f(_num(m, "rpe", "translation_pct"), 1), _f(r.get("fps"), 1), "yes" if ok else "no"])
    return rows


def seed_lines(results: list[dict]) -> list[str]:
    """The seed sweeps (suite jobs with ``sweep``): per job, its runs' mean and range of each figure, and how
    many runs held (lateral MAE and longitudinal RMSE within the issue-11 targets)."""
    from fgloc.suite import group_summary
    groups = list(dict.fromkeys(r["group"] for r in results if "group" in r))
    if not groups:
        return []
    lines = ["## How far one run stands for the method: VO and PF seed sweeps (iSAM2)", "",
             ("Each row: the job of the same name without `-seeds`, run with `odometry.seed` (the VO's RANSAC) and "
              "`pf.seed` each 0, 1, 2 (9 runs; 0 / 0 is the main table's run of that job where it has one); `-heldout-seeds`: "
              "VO seeds 3-4 x PF seeds 3-5 (6 runs), seeds no setting was chosen on. Held = lateral MAE and longitudinal RMSE "
              "within the issue-11 targets (a lost run sits in the oncoming lane or a road away). Cells: mean "
              "[min, max] over the runs that held; lost runs' lateral MAE in the last column."), "",
             "| job | runs held / run | lateral MAE m | heading MAE rad | longitudinal RMSE m | max error m | "
             "lost runs: lateral MAE m |", "|---|---|---|---|---|---|---|"]
    for g in groups:
        s = group_summary(results, g, FIGURES, keep=_held)
        cell = lambda k: "-" if not s[k]["values"] else (  # noqa: E731
            f"{s[k]['mean']:.3f} [{s[k]['min']:.3f}, {s[k]['max']:.3f}]")
        lost = [_f(_figure(r, "lateral")) for r in results
                if r.get("group") == g and "error" not in r and not _held(r)]
        lines.append(f"| {g} | {s['kept']} / {s['runs']} | {cell('lateral')} | {cell('heading')} | "
                     f"{cell('longitudinal')} | {cell('max')} | {', '.join(lost) or '-'} |")
    return lines + [""]


def diagnostic_rows(results: list[dict], gt, offset: float, check: dict | None = None
                    ) -> tuple[list[list[str]], dict[str, tuple[float, float]]]:
    """Each Duckietown trajectory scored three ways: as in the main table (GT y < 0 excluded), on the GT
    clock (``offset`` s added to the camera stamps), and on the GT clock without the GT poses that fail
    :func:`gt_quality.gt_consistent`: lateral MAE, heading MAE (rad), longitudinal RMSE, max error (m); the
    heading against the GT's direction of motion (:func:`gt_quality.estimate_heading_vs_motion`); and, with
    the image ``check`` (:func:`gt_quality.image_check`), the heading MAE where the image agrees with the GT
    heading and where it does not (:func:`gt_quality.heading_where_image_agrees`), also returned per back end
    as (agree, disagree) heading MAE in rad."""
    from fgloc.formats.trajectory import read_tum
    gq = _tool("gt_quality", "eval")
    rows, agreement = [], {}
    for r in results:
        tum = Path(r.get("out", "")) / "trajectory.tum"
        if "error" in r or not tum.is_file():
            continue
        cells, est = [r["job"], r["backend"]], read_tum(tum)
        for off, cons in ((0.0, False), (offset, False), (offset, True)):
            m = gq.diagnostic_summary(est, gt, off, 0.0, cons)
            v = m["vehicle_frame"]
            cells.append(f"{m['frames']['used']}: {_f(v['lateral_m']['mae'])} / "
                         f"{_f(math.radians(v['heading_deg']['mae']))} / {_f(v['longitudinal_m']['rmse'])} / "
                         f"{_f(m['ate']['translation_m']['max'])}")
        h = gq.estimate_heading_vs_motion(est, gt, lambda p: p[:, 1] >= 0.0, offset=offset)
        cells.append(f"{h['n']}: {h['estimate_mean_rad']:+.3f} / {h['estimate_mae_rad']:.3f} ({h['gt_mae_rad']:.3f})")
        if check is not None:
            a = gq.heading_where_image_agrees(est, check, check["gt"][:, 1] >= 0.0)
            cells.append(f"{a['agree']['n']}: {_f(a['agree']['heading_mae_rad'])} / "
                         f"{a['disagree']['n']}: {_f(a['disagree']['heading_mae_rad'])}")
            agreement[r["backend"]] = (a["agree"]["heading_mae_rad"], a["disagree"]["heading_mae_rad"])
        rows.append(cells)
    return rows, agreement


# (label, overrides, shares the first run's VO + masks pass: its overrides change only the pose graph, camera)
MAPPING_RUNS = [("as configured", [], True, None), ("VO seed 1", ["odometry.seed=1"], False, None),
                ("VO seed 2", ["odometry.seed=2"], False, None),
                ("bridged steps as measured", ["mapping.odometry_bridge_sigma=[0,0]"], True, None),
                ("the localisation camera (intrinsics fitted too)", [], False, CAMERA)]


def mapping_lines(runs: list[tuple[str, dict]]) -> list[str]:
    """The Duckietown map-building section: (label, figures of ``bench_mapping.duckietown``) per run."""
    cm = lambda x: f"{100 * x:.1f}"  # noqa: E731
    rows = []
    for label, m in runs:
        b, a, p = m["before"], m["after"], m["paint"]
        rows.append(f"| {label} | {m['accepted']} / {m['proposed']} | {cm(b['median_m'])} / {cm(b['p95_m'])} / "
                    f"{cm(b['max_m'])} | {cm(a['median_m'])} / {cm(a['p95_m'])} / {cm(a['max_m'])} | "
                    f"{cm(p['both_median_m'])} / {cm(p['both_p95_m'])} | {cm(m['paint_gt_poses']['both_median_m'])} / "
                    f"{cm(m['paint_gt_poses']['both_p95_m'])} | "
                    f"{'yes' if m['accepted'] > 0 and p['both_median_m'] < 0.03 else 'no'} |")
    return ["## Duckietown autobot04: map building with loop closure", "",
            ("`fgloc build-map` (`eval/mapping_duckietown.yaml`, the vanishing-point camera "
             "`configs/cameras/duckietown-autobot04.yaml` unless the row says otherwise, anchored at the start pose; "
             "`eval/bench_mapping.py --duckietown` prints the same). The run stops 0.4-0.5 m short of its start: "
             "its ends are closed by line continuation (README, map building). Trajectory error of the graph nodes "
             "against GT (y >= 0), paint: chamfer distance between the built and the town map's paint. Target "
             "(issue 11): paint median < 3 cm with the loop closed. Runs: as configured (VO RANSAC seed 0), VO seeds "
             "1 and 2 (`--set odometry.seed=N`: how far one run stands for the method), and the configured run with "
             "the steps the VO bridged at constant velocity weighted as if measured (`mapping.odometry_bridge_sigma` "
             "0: the closure's correction is then spread over the whole loop instead of the guessed steps)."), "",
            "| run | closures accepted / proposed | trajectory error before closure: median / p95 / max cm | after | "
            "paint median / p95 cm | paint on GT poses (masks + BEV only) | target met |", "|---|---|---|---|---|---|---|",
            *rows, ""]


def write_readme(results: list[dict], drift_rows: list[dict], figures: list[str], diag: dict | None = None,
                 mapping: list[tuple[str, dict]] | None = None) -> Path:
    heads = ["recording", "back end", "frames scored / with GT", "lateral MAE m", "heading MAE rad",
             "longitudinal RMSE m", "ATE RMSE m", "max error m", "RPE %", "frames/s", "issue-11 targets met"]
    md = ["# Real data results", "",
          ("Made by `OMP_NUM_THREADS=1 python eval/realdata.py` (suite `eval/suites/realdata.yaml`, configs "
          "`configs/duckietown.yaml`, `configs/kitti.yaml`, camera `configs/cameras/duckietown-autobot04-rigid.yaml`)."), "",
          "## Duckietown autobot04: localisation on the real map", "",
          ("Scored against the watchtower ground truth, **excluding GT poses with y < 0** (about 6 % of the GT sits "
          "0.25-0.45 m south of the bottom road: a watchtower error, see ../shared/data/README.md). Targets "
          f"(issue 11): lateral MAE < {TARGETS['lateral_mae_m']} m, heading MAE < {TARGETS['heading_mae_rad']} rad, "
          f"longitudinal RMSE < {TARGETS['longitudinal_rmse_m']} m, every scored frame within "
          f"{TARGETS['max_error_m']} m. `duckietown` = the localisation camera, mounting and intrinsics (focal "
          "length, principal point, k1, k2, roll) calibrated from the images (`configs/cameras/duckietown-autobot04-rigid.yaml`, "
          "`fgloc calibrate bev --intrinsics`, fgloc/rigidity.py), with `configs/duckietown.yaml` as it is (capture "
          "clock on). `duckietown-vp` = the vanishing-point-only camera (`configs/cameras/duckietown-autobot04.yaml`, "
          "fleet intrinsics; the map-building camera), capture clock off and the last-step motion guess (`"
          + " ".join(f"--set {x}" for x in vp_settings()) + "`). "
          "`duckietown-h089` = that camera with its height x 0.21/0.236 (tools/with_camera.py --height-scale)."), "",
          "| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    md += ["| " + " | ".join(r) + " |" for r in localisation_rows([r for r in results if "group" not in r])]
    md += ["", *seed_lines(results)]
    md += ["", "## Visual odometry drift against ground truth (dead reckoning from the start pose)", "",
           ("| recording | config | frames | failed steps | VO path m | segments m | translation drift % | "
           "heading drift deg/100 m | end error m | GT path m | VO ms/frame |"), "|" + "---|" * 11]
    for d in drift_rows:
        md.append(f"| {d['recording']} | `{d['config']}` | {d['frames']} | {d['failed_steps']} | {d['path_m']:.2f} | "
                  f"{', '.join(f'{x:g}' for x in d['lengths_m'])} | {d['translation_pct']:.2f} | "
                  f"{d['heading_deg_per_100m']:.1f} | {d['end_error_m']:.3f} | {d['gt_path_m']:.2f} | "
                  f"{d['ms_per_frame']:.1f} |")
    kit = next((d for d in drift_rows if "pitch_corr" in d), None)
    md += ["", "KITTI target (issue 11): drift under 3 % over the clip."]
    if kit:
        md += ["", (f"KITTI's ramp: its grade changes by {kit['pitch_range_deg']:.1f} deg over the clip, and the "
               "flat-road BEV scales a road that tilts away from the car's plane wrongly (3.12 % drift without the "
               "fit). `odometry.road_pitch` (configs/kitti.yaml) fits the road's pitch with each step and tracks it; "
               f"the per-frame forward error left now correlates {kit['pitch_corr']:.2f} with the camera's world "
               f"pitch ({kit['pct_per_deg']:.1f} % of the step per degree, `step_error_vs_pitch`).")]
    md += [""]
    if diag:
        md += ["## Diagnosis: the Duckietown ground truth and clock", "",
               (f"* Camera clock vs GT clock: the VO's heading changes over 0.3 s match the GT's best with the camera "
               f"stamps shifted by {diag['offset']:+.2f} s (camera time + offset = GT time; correlation "
               f"{diag['corr']:.2f}; eval/gt_quality.py `clock_offset`), the same in the three parts the two "
               "timestamp stalls (0.80 s at frames 42->43, 0.97 s at 160->161) cut the run into."),
               (f"* GT self-consistency: {diag['n_inconsistent']} of {diag['n_frames']} frames have a GT heading more "
               "than 30 deg from the direction of the GT's own motion (`gt_consistent`), all within 0.5 s after a "
               "watchtower segment start, where the GT heading sweeps through ~100 deg while the robot drives "
               f"straight. Elsewhere (scored frames) the GT heading and the GT motion direction differ by "
               f"{diag['gt_heading_vs_motion_rad']:.3f} rad MAE, the same order as the heading target (0.05 rad)."),
               ("* The estimate against the same motion direction (GT clock, GT samples that pass the self-check, "
               "`estimate_heading_vs_motion`): above the GT's own heading there. The GT's heading and positions "
               "agree with each other; the next check asks whether they agree with the camera."),
               (f"* Image check (`image_check`, GT clock): at each frame's GT position the heading is swept "
               "+-20 deg and the frame's lane mask scored against the map as the particle filter scores it. On "
               f"{diag['image_agree']} of {diag['image_judged']} frames (GT y >= 0, paint in view) the best heading "
               f"is within 3 deg of the GT's; the mean offset is {diag['image_offset_deg']:.1f} deg, the size of "
               "the estimate's heading error. The last column scores each estimate's heading on the two kinds of "
               f"frame: where the camera agrees with the GT heading the localised estimates' heading MAE is "
               f"{diag['agree_range']} rad, where it prefers another heading at the GT's own position "
               f"{diag['disagree_range']} rad (e.g. the last 1.5 s, where the GT crosses the centre line while the "
               "camera shows the robot in its lane). The check uses the calibrated camera and the map, no "
               "localisation result."),
               "", "Each cell: frames scored: lateral MAE m / heading MAE rad / longitudinal RMSE m / max error m.", "",
               ("| recording | back end | as above (camera clock, GT y < 0 excluded) | on the GT clock | "
               "GT clock, inconsistent GT also excluded | heading vs GT motion direction: GT samples: estimate mean / "
               "MAE rad (GT heading MAE) | heading MAE rad where the image agrees with the GT heading (frames: MAE) / "
               "where it does not |"), "|---|---|---|---|---|---|---|"]
        md += ["| " + " | ".join(r) + " |" for r in diag["rows"]]
        md += [""]
        if diag.get("figure"):
            md += [("The frames of the iSAM2 run's largest heading errors, at least 1 s apart (GT clock; "
                    f"`camera_vs_gt_figure`; GT minus estimate heading): {diag['figure_frames']}. Each tile is "
                    "the frame's lane mask (white) with the map's paint drawn at the GT pose (green) and at the "
                    "estimate (magenta): whichever the white lies under is the pose the camera's view of the paint "
                    "fits (with the calibrated camera)."), "", f"![{diag['figure']}]({diag['figure']})", ""]
    if mapping:
        md += mapping_lines(mapping)
    md += [
           "## RDW kart stills", "", ("Stitched BEV of the three cameras and HSV lane masks: "
           "[`docs/figures/rdw_bev_masks.png`](../../figures/rdw_bev_masks.png) (tools/convert_rdw.py)."), "",
           "## Figures", ""] + [f"![{f}]({f})" for f in figures]
    path = DOCS / "README.md"
    path.write_text("\n".join(md) + "\n", encoding="utf-8")
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", type=Path, default=Path(os.environ.get("FGLOC_REALDATA_TMP", "/tmp/fgloc-realdata")))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--skip-suite", action="store_true", help="reuse the suite results already in the workdir")
    a = ap.parse_args()
    if not (DATA / "duckietown-autobot04" / "recording.yaml").is_file():
        sys.exit(f"error: no real data at {DATA} (set FGLOC_DATA)")
    a.workdir.mkdir(parents=True, exist_ok=True)
    os.environ["FGLOC_REALDATA_TMP"] = str(a.workdir)
    recs = prepare(a.workdir)
    drift_rows = vo_drift(recs)
    print(json.dumps(drift_rows, indent=1, default=float))
    suite_dir = a.workdir / "suite"
    if a.skip_suite:
        results = json.loads((suite_dir / "results.json").read_text())
    else:
        from fgloc.suite import run_suite
        results = run_suite(SUITE, suite_dir, workers=a.workers)
    DOCS.mkdir(parents=True, exist_ok=True)
    figs = _tool("make_realdata_figures")
    rec = read_recording(recs["duckietown"])
    lane_map = rec.load_map()
    runs = [figs.run_figures(Path(r["out"]), rec, lane_map, DOCS, "duckietown", 0.0) for r in results
            if r["job"] == "duckietown" and "error" not in r and (Path(r["out"]) / "trajectory.tum").is_file()]
    names = []
    if runs:
        figs.plot_backends(DOCS / "duckietown_backends.png", runs, lane_map,
                           f"{rec.name}, every back end (GT y < 0 m excluded)")
        names = ["duckietown_backends.png"] + [f"duckietown_{r['label']}_{k}.png" for r in runs
                                               for k in ("trajectory", "errors")]
    gq = _tool("gt_quality", "eval")
    duck = next(d for d in drift_rows if d["recording"] == "duckietown")
    ok = gq.gt_consistent(rec.groundtruth, rec.timestamps)
    check = gq.image_check(rec, load_config(REPO / "configs" / "duckietown.yaml"), duck["clock_offset_s"])
    agreement = gq.image_agreement(check, check["gt"][:, 1] >= 0.0)
    isam2 = next((r for r in results if r["job"] == "duckietown" and r["backend"] == "isam2" and "error" not in r),
                 None)
    figure = {}
    if isam2 is not None:
        from fgloc.formats.trajectory import read_tum
        est = read_tum(Path(isam2["out"]) / "trajectory.tum")
        worst = gq.worst_heading_frames(est, rec.groundtruth, offset=duck["clock_offset_s"])
        frames = [int(np.argmin(np.abs(rec.timestamps - est.t[i]))) for i in worst]
        tiles = gq.camera_vs_gt_figure(DOCS / "duckietown_camera_vs_gt.png", rec,
                                       load_config(REPO / "configs" / "duckietown.yaml"), est, frames,
                                       duck["clock_offset_s"])
        figure = {"figure": "duckietown_camera_vs_gt.png", "figure_frames": ", ".join(
            f"{ts:.1f} s ({math.degrees(math.remainder(hg - he, math.tau)):+.0f} deg)" for _, ts, hg, he in tiles)}
    rows, by_backend = diagnostic_rows([r for r in results if r["job"] == "duckietown"], rec.groundtruth,
                                       duck["clock_offset_s"], check)
    span = lambda v: f"{min(v):.3f}-{max(v):.3f}" if v else "-"  # noqa: E731  (localised back ends' range)
    diag = {**figure, "offset": duck["clock_offset_s"], "corr": duck["clock_corr"], "n_frames": len(ok),
            "image_judged": agreement["judged"], "image_agree": agreement["agree"],
            "image_offset_deg": agreement["offset_mae_deg"],
            "n_inconsistent": int((~ok).sum()),
            "gt_heading_vs_motion_rad": gq.heading_vs_motion_mae(rec.groundtruth, lambda p: p[:, 1] >= 0.0),
            "rows": rows, "agree_range": span([a for b, (a, _) in by_backend.items() if b != "odometry"]),
            "disagree_range": span([d for b, (_, d) in by_backend.items() if b != "odometry"])}
    print(json.dumps({k: v for k, v in diag.items() if k != "rows"}, indent=1))
    bench = _tool("bench_mapping", "eval")
    with tempfile.TemporaryDirectory() as tmp:  # the shared pass: tracked by the first run, read by the others
        shared = Path(tmp) / "duckietown-track.pkl"
        mapping = [(label, bench.duckietown(shared if same else None, overrides, camera=camera))
                   for label, overrides, same, camera in MAPPING_RUNS]
    print(f"wrote {write_readme(results, drift_rows, names, diag, mapping)}")


if __name__ == "__main__":
    main()
