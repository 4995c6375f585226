"""Evaluation suites: many recordings x back ends, run in parallel, one results table.

A suite is YAML (see ``eval/suites/``)::

    name: sim-presets
    jobs:
      - name: sim-realistic-s0
        simulate: {map: maps/rdw-practice, conditions: realistic, seed: 0, laps: 1, route: lap-left}
        backends: [odometry, kalman, isam2, smooth]
      - name: duckietown
        recording: ${FGLOC_DATA}/duckietown-autobot04
        config: configs/duckietown.yaml
        eval: {exclude_y_below: 0.0}
        backends: [isam2]

A job with ``sweep`` (dotted config key -> list of values) stands for one job per combination of the
values, named ``<name>-<section><value>...`` (e.g. ``sweep: {odometry.seed: [0, 1], pf.seed: [0, 1]}`` gives
``duckietown-odometry0-pf0`` ... ``duckietown-odometry1-pf1``), each with its values added to ``set`` and
``group: <name>``: how far one run's figures stand for the method (:func:`group_summary`).

Paths are relative to the repository root; ``${VAR}`` is expanded from the environment (``FGLOC_DATA``
defaults to ``../shared/data``). Each (job, back end) pair is one *task*: :func:`run_task` takes and
returns plain JSON-able dicts and touches only its own output folder, so the same tasks can be handed
to a distributed engine unchanged (e.g. ``ray.get([ray.remote(run_task).remote(t) for t in tasks])``);
here they run on a local process pool.
"""
from __future__ import annotations

import csv
import itertools
import json
import os
import re
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEG = 3.141592653589793 / 180.0
COLUMNS = [  # (column title, dotted key in the task result, scale)
    ("recording", "job", None), ("backend", "backend", None), ("frames", "frames", None),
    ("lateral MAE m", "metrics.vehicle_frame.lateral_m.mae", 1.0),
    ("lateral MAE straights m", "metrics.straights.lateral_m.mae", 1.0),
    ("heading MAE rad", "metrics.vehicle_frame.heading_deg.mae", DEG),
    ("heading MAE straights rad", "metrics.straights.heading_deg.mae", DEG),
    ("longitudinal RMSE m", "metrics.vehicle_frame.longitudinal_m.rmse", 1.0),
    ("ATE RMSE m", "metrics.ate.translation_m.rmse", 1.0), ("max error m", "metrics.ate.translation_m.max", 1.0),
    ("RPE %", "metrics.rpe.translation_pct", 1.0), ("RPE deg/100m", "metrics.rpe.rotation_deg_per_100m", 1.0),
    ("mean lateral sigma m", "metrics.sigma.mean_lateral_m", 1.0),
    ("PF lateral spread m", "pf_spread.lateral_m", 1.0), ("PF heading spread rad", "pf_spread.heading_rad", 1.0),
    ("inside 2 sigma (NEES)", "metrics.consistency.inside_2sigma.nees_3dof", 1.0), ("fps", "fps", 1.0),
]


def _expand(value: str) -> str:
    env = dict(os.environ)
    env.setdefault("FGLOC_DATA", str(REPO.parent / "shared" / "data"))
    return re.sub(r"\$\{(\w+)\}", lambda m: env.get(m.group(1), m.group(0)), value)


def _path(value: str) -> Path:
    p = Path(_expand(value))
    return p if p.is_absolute() else REPO / p


def load_suite(path: str | Path) -> dict:
    from .formats import load_yaml
    suite = load_yaml(path)
    if not isinstance(suite.get("jobs"), list) or not suite["jobs"]:
        raise ValueError(f"{path}: a suite needs a non-empty 'jobs' list")
    for i, job in enumerate(suite["jobs"]):
        if "name" not in job or ("recording" in job) == ("simulate" in job):
            raise ValueError(f"{path}: job {i} needs a 'name' and exactly one of 'recording' or 'simulate'")
    suite["jobs"] = [j for job in suite["jobs"] for j in _swept(job, path)]
    return suite


def _swept(job: dict, path) -> list[dict]:
    """A job with ``sweep``: one job per combination of the swept values (see the module docstring)."""
    sweep = job.get("sweep")
    if sweep is None:
        return [job]
    if not isinstance(sweep, dict) or not sweep or not all(isinstance(v, list) and v for v in sweep.values()):
        raise ValueError(f"{path}: job {job['name']}: 'sweep' maps config keys to non-empty lists of values")
    base = {k: v for k, v in job.items() if k != "sweep"}
    jobs = []
    for values in itertools.product(*sweep.values()):
        pairs = list(zip(sweep, values))
        name = "-".join([job["name"]] + [f"{k.split('.')[0]}{v}" for k, v in pairs])
        jobs.append({**base, "name": name, "group": job["name"],
                     "set": list(job.get("set", [])) + [f"{k}={v}" for k, v in pairs]})
    return jobs


def group_summary(results: list[dict], group: str, keys: dict[str, tuple[str, float]], keep=None) -> dict:
    """Over the results of a swept job ``group``: ``runs``, ``errors`` (failed runs), ``kept`` (successful runs
    that pass ``keep(result)``, all when None) and, per name in ``keys`` (name -> (dotted result key, scale)),
    the ``mean``, ``min`` and ``max`` of the scaled value over the kept runs, and its ``values`` in run order."""
    rows = [r for r in results if r.get("group") == group]
    ok = [r for r in rows if "error" not in r and (keep is None or keep(r))]
    out = {"runs": len(rows), "errors": sum("error" in r for r in rows), "kept": len(ok)}
    for name, (key, scale) in keys.items():
        v = [float(_get(r, key)) * scale for r in ok if isinstance(_get(r, key), (int, float))]
        out[name] = {"values": v, "mean": sum(v) / len(v) if v else None, "min": min(v, default=None),
                     "max": max(v, default=None)}
    return out


def tasks_of(suite: dict, workdir: Path, default_backends=("odometry", "kalman", "isam2")) -> list[dict]:
    """One task per (job, back end)."""
    tasks = []
    for job in suite["jobs"]:
        for backend in job.get("backends", default_backends):
            tasks.append({"job": job, "backend": backend, "workdir": str(workdir)})
    return tasks


def prepare_recording(job: dict, workdir: Path) -> Path:
    """The job's recording folder; a simulated one is rendered once into the workdir and reused."""
    if "recording" in job:
        rec = _path(job["recording"])
        if not (rec / "recording.yaml").is_file():
            raise FileNotFoundError(f"{rec}: no recording.yaml")
        return rec
    folder = workdir / "recordings" / job["name"]
    if not (folder / "recording.yaml").is_file():
        from .sim import simulate
        sim = dict(job["simulate"])
        simulate(_path(sim.pop("map")), folder, overwrite=True, **sim)
    return folder


def run_task(task: dict) -> dict:
    """Run one (job, back end) task; returns a JSON-able result row (never raises)."""
    from .config import load_config
    from .formats.recording import read_recording
    from .pipeline import localize_recording, smooth_recording

    job, backend, workdir = task["job"], task["backend"], Path(task["workdir"])
    out = workdir / "runs" / f"{job['name']}-{backend}"
    result = {"job": job["name"], "backend": backend, "out": str(out), **({"group": job["group"]} if "group" in job else {})}
    t0 = time.perf_counter()
    try:
        lock = workdir / "recordings" / f".{job['name']}.lock"
        lock.parent.mkdir(parents=True, exist_ok=True)
        with open(lock, "w") as f:  # one process renders a simulated recording, the others wait
            import fcntl
            fcntl.flock(f, fcntl.LOCK_EX)
            rec_path = prepare_recording(job, workdir)
        cfg = load_config(_path(job["config"]) if job.get("config") else None, job.get("set", []))
        rec = read_recording(rec_path)
        out.mkdir(parents=True, exist_ok=True)
        eval_kw = dict(job.get("eval", {}))
        if backend == "smooth":
            summary = smooth_recording(rec, cfg, out, progress=False, eval_kw=eval_kw)
        else:
            summary = localize_recording(rec, cfg, out, backend=backend, progress=False, eval_kw=eval_kw,
                                         max_frames=job.get("max_frames"))
        result.update(summary)
    except Exception as e:  # a failed task is a row in the table, not a lost suite
        result["error"] = f"{type(e).__name__}: {e}"
        result["traceback"] = traceback.format_exc()
    result["wall_s"] = time.perf_counter() - t0
    return result


def _get(d: dict, dotted: str):
    for k in dotted.split("."):
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3f}" if abs(v) < 1000 else f"{v:.0f}"
    return str(v)


def write_table(results: list[dict], folder: Path, title: str) -> tuple[Path, Path]:
    """``results.md`` and ``results.csv`` with one row per task."""
    folder.mkdir(parents=True, exist_ok=True)
    def cell(r: dict, key: str, scale) -> str:
        if "error" in r and scale is not None:
            return "error"
        v = _get(r, key)
        return _fmt(v * scale if isinstance(v, (int, float)) and scale not in (None, 1.0) else v)

    rows = [[cell(r, key, scale) for _, key, scale in COLUMNS] for r in results]
    heads = [h for h, _, _ in COLUMNS]
    md = [f"# {title}", "", "| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    md += ["| " + " | ".join(r) + " |" for r in rows]
    errors = [r for r in results if "error" in r]
    if errors:
        md += ["", "Failed tasks:"] + [f"- {r['job']} / {r['backend']}: {r['error']}" for r in errors]
    (folder / "results.md").write_text("\n".join(md) + "\n", encoding="utf-8")
    with (folder / "results.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(heads)
        w.writerows(rows)
    (folder / "results.json").write_text(json.dumps(results, indent=1, default=float), encoding="utf-8")
    return folder / "results.md", folder / "results.csv"


def run_suite(path: str | Path, workdir: str | Path, workers: int = 2, progress: bool = True) -> list[dict]:
    """Run every task of a suite on a process pool; write the table into ``workdir``."""
    from tqdm import tqdm
    suite = load_suite(path)
    workdir = Path(workdir)
    tasks = tasks_of(suite, workdir)
    results: list[dict] = []
    env_threads = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
    os.environ.update({"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"})  # one core per task
    try:
        with ProcessPoolExecutor(max_workers=max(1, workers)) as pool:
            futures = {pool.submit(run_task, t): t for t in tasks}
            for fut in tqdm(as_completed(futures), total=len(futures), disable=not progress, desc=suite.get("name", "suite")):
                results.append(fut.result())
    finally:
        for k, v in env_threads.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    order = {(t["job"]["name"], t["backend"]): i for i, t in enumerate(tasks)}
    results.sort(key=lambda r: order[(r["job"], r["backend"])])
    write_table(results, workdir, suite.get("name", Path(path).stem))
    return results
