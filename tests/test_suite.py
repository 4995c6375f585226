"""The evaluation suite runner: tasks, one table, failures kept as rows."""
from __future__ import annotations

import pytest
import yaml

from fgloc.suite import load_suite, run_task, tasks_of, write_table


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
