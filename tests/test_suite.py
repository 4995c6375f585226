"""The evaluation suite runner: tasks, one table, failures kept as rows."""
from __future__ import annotations

import pytest
import yaml

from fgloc.suite import group_summary, load_suite, run_task, tasks_of, write_table


def _suite(tmp_path, jobs):
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump({"name": "t", "jobs": jobs}))
    return p


def test_suite_validation(tmp_path):
    with pytest.raises(ValueError, match="exactly one of 'recording' or 'simulate'"):
        load_suite(_suite(tmp_path, [{"name": "a"}]))
    suite = load_suite(_suite(tmp_path, [{"name": "a", "recording": "x", "backends": ["kalman", "isam2"]},
                                         {"name": "b", "recording": "y"}]))
    tasks = tasks_of(suite, tmp_path)
    assert [(t["job"]["name"], t["backend"]) for t in tasks] == [
        ("a", "kalman"), ("a", "isam2"), ("b", "odometry"), ("b", "kalman"), ("b", "isam2")]


def test_run_task_and_table(sim_clip, tmp_path):
    ok = run_task({"job": {"name": "clip", "recording": str(sim_clip), "max_frames": 30}, "backend": "kalman",
                   "workdir": str(tmp_path)})
    assert "error" not in ok, ok.get("traceback")
    assert ok["frames"] == 30 and ok["metrics"]["vehicle_frame"]["lateral_m"]["mae"] < 0.5
    bad = run_task({"job": {"name": "nothing", "recording": str(tmp_path / "absent")}, "backend": "kalman",
                    "workdir": str(tmp_path)})
    assert "no recording.yaml" in bad["error"]
    md, csv_path = write_table([ok, bad], tmp_path / "table", "unit")
    text = md.read_text()
    assert "| clip | kalman | 30 |" in text and "| nothing | kalman | - | error |" in text
    assert "Failed tasks:" in text and len(csv_path.read_text().splitlines()) == 3


def test_sweep_expands_into_one_job_per_combination(tmp_path):
    suite = load_suite(_suite(tmp_path, [{"name": "d", "recording": "x", "set": ["pf.n_particles=50"],
                                          "sweep": {"odometry.seed": [0, 1], "pf.seed": [0, 2]},
                                          "backends": ["isam2"]}]))
    jobs = suite["jobs"]
    assert [j["name"] for j in jobs] == ["d-odometry0-pf0", "d-odometry0-pf2", "d-odometry1-pf0", "d-odometry1-pf2"]
    assert all(j["group"] == "d" and "sweep" not in j for j in jobs)
    assert jobs[2]["set"] == ["pf.n_particles=50", "odometry.seed=1", "pf.seed=0"]
    assert len(tasks_of(suite, tmp_path)) == 4
    with pytest.raises(ValueError, match="'sweep' maps config keys"):
        load_suite(_suite(tmp_path, [{"name": "d", "recording": "x", "sweep": {"pf.seed": []}}]))


def test_group_summary_over_a_swept_job():
    rows = [{"job": "d-pf0", "group": "d", "metrics": {"m": 0.02}}, {"job": "d-pf1", "group": "d", "metrics": {"m": 0.04}},
            {"job": "d-pf2", "group": "d", "error": "boom"}, {"job": "other", "metrics": {"m": 9.0}}]
    s = group_summary(rows, "d", {"lat": ("metrics.m", 100.0)})
    assert s["runs"] == 3 and s["errors"] == 1 and s["kept"] == 2
    assert s["lat"]["values"] == [2.0, 4.0] and s["lat"]["mean"] == pytest.approx(3.0)
    assert (s["lat"]["min"], s["lat"]["max"]) == (2.0, 4.0)
    small = group_summary(rows, "d", {"lat": ("metrics.m", 1.0)}, keep=lambda r: r["metrics"]["m"] < 0.03)
    assert small["kept"] == 1 and small["lat"]["values"] == [0.02]


def test_summarise_laps_counts_lost_laps_and_takes_medians(tmp_path):
    """tools/summarise_laps.py, the README's 10-lap summary: a lap over 1 m max error is lost; medians of laps."""
    from conftest import REPO, load_script
    mod = load_script(REPO / "tools" / "summarise_laps.py")
    cols = ["recording", "backend", "lateral MAE m", "heading MAE rad", "heading MAE straights rad",
            "longitudinal RMSE m", "max error m", "inside 2 sigma (NEES)"]
    laps = [("a", "isam2", 0.01, 0.002, 0.001, 0.03, 0.2, 0.99), ("b", "isam2", 0.03, 0.004, 0.003, 0.05, 1.5, 0.5),
            ("c", "isam2", 0.02, 0.003, 0.002, 0.04, 0.3, 0.9)]
    path = tmp_path / "results.csv"
    path.write_text("\n".join([",".join(cols)] + [",".join(map(str, r)) for r in laps]) + "\n")
    row = mod.summarise(path)[-1]
    assert row == ("| PF + iSAM2 online | 1 of 3 | 0.020 | 0.0030 / 0.0020 | 0.040 | 0.67 / 1.50 | 0.90 / 0.50 |")
