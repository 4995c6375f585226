"""Fault suite: every fault of fgloc.faults on a simulated clip of the shipped map, run through the
localizer; prints per fault whether it was detected, whether localisation was lost, the error during
and after it, the recovery distance, and whether the covariance grew while blind.

    OMP_NUM_THREADS=1 python eval/fault_suite.py [--frames 330] [--fps 15] [--fault-at 20] [--only black,paint]
        [--seeds 3]

The frames are fed as a live stream (frames/ + timestamps.csv read without the SPEC checks, so
duplicated / out-of-order timestamps and unreadable files reach the localizer as a camera would give
them) straight into ``Localizer.process``, which does its own fault handling (its ``FrameMonitor``:
frames whose time does not advance are dropped, unusable images dead-reckoned, occluders masked out).

Definitions: detected = which detectors fired: ``monitor`` (the Localizer's events, within the
fault's window + 1 s), ``reader`` (read_recording refuses the folder, naming the row), ``pf`` (best
particle score within the window + 0.5 s below the no-fault run's 2nd percentile). Error = position
error to ground truth (m). No-fault bound B = max(0.05 m, 1.5 x the largest p95 error of the no-fault
runs with particle-filter seeds 0 .. ``--ref-seeds`` - 1: after a fault the particles draw other random
numbers than the no-fault run, so the bound covers that spread). Lost = error > max(1 m, 3 B) at any
time. Error during = max over the frames that see the fault (+ 0.5 s); after = max from the fault's
end to the end of the clip. Recovery = metres driven from the fault's end until the error is last
above B (0: never above it after the end). The pitch fault is a jump that lasts to the end of the clip: its end is the jump (during = the
0.5 s from it, after = from it on). The map-shift fault moves the whole map: its errors are against
the ground truth shifted with the map (what the localizer can at best know). With ``--seeds N`` every
fault runs with particle-filter seeds 0 .. N-1 (tiny differences change which particles survive, and
with them how fast a run recovers): a detector counts when it fired in every run; lost, errors and
recovery are the worst run's.
"""
from __future__ import annotations

import argparse
import csv
import tempfile
import time
import traceback
from collections import Counter
from pathlib import Path

import numpy as np

from fgloc.config import load_config
from fgloc.faults import Fault, apply_faults, read_faults
from fgloc.formats import FormatError
from fgloc.formats.recording import ImageFolder, read_recording
from fgloc.localizer import Localizer, event_kind
from fgloc.sim import simulate

REPO = Path(__file__).resolve().parents[1]
MAP = REPO / "maps" / "rdw-practice"
FAULTS = ["drop:s={a},length=10,every=2", "gap:s={a},seconds=1.0", "duplicate:s={a},count=3",
          "reorder:s={a},count=3", "black:s={a},seconds=1.0", "overexpose:s={a},seconds=1.0",
          "corrupt:s={a},count=5", "blur:s={a},seconds=1.0", "occluder:s={a},seconds=3.0",
          "paint:s={a},length=30", "map-shift:dx=0.3,dy=0.0", "map-wrong:s={a},length=20,shift=0.5",
          "pitch:s={a},deg=2.0"]


def stream(folder: Path):
    """(t, image or None) as a camera delivers them: no ordering or readability checks."""
    source = ImageFolder(folder / "frames")
    with (folder / "timestamps.csv").open(newline="") as f:
        ts = [float(r["t"]) for r in csv.DictReader(f)]
    for i, t in enumerate(ts):
        yield t, source.read(i)


def open_recording(folder: Path):
    """Camera, truth and map of a folder. One whose timestamps break SPEC (read_recording refuses it:
    duplicate / reorder, which leave the map alone) is opened through its source recording."""
    try:
        return read_recording(folder)
    except FormatError:
        return read_recording(read_faults(folder)["source"])


def run(folder: Path, cfg, seed: int = 0) -> dict:
    """Localise a (possibly faulty) recording folder frame by frame through ``Localizer.process``
    (particle filter seed ``seed``); never raises (a crash is reported in ``crash``)."""
    rec = open_recording(folder)
    loc = Localizer(cfg, rec.camera, rec.load_map(), rec.start_pose, rec.start_sigma, seed=seed)
    out = {"t": [], "pose": [], "cov": [], "events": {}, "pf_score": [], "non_finite": 0, "crash": None}
    try:
        for t, image in stream(folder):
            est = loc.process(image, t)
            if est.events:
                out["events"][t] = est.events
            if est.dropped:
                continue
            if not (np.all(np.isfinite(est.pose)) and np.all(np.isfinite(est.cov))):
                out["non_finite"] += 1
                continue
            out["t"].append(t)
            out["pose"].append(est.pose)
            out["cov"].append(est.cov)
            out["pf_score"].append(est.pf.best_score if est.pf is not None and est.pf.updated else np.nan)
    except Exception as e:  # noqa: BLE001 -- the suite reports crashes instead of dying
        out["crash"] = f"{type(e).__name__}: {e}"
        traceback.print_exc()
    out = {k: (np.array(v) if k in ("t", "pose", "cov", "pf_score") else v) for k, v in out.items()}
    out["rec"] = rec
    return out


def errors(res: dict, shift=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    gt = res["rec"].groundtruth
    t = res["t"]
    gxy = np.stack([np.interp(t, gt.t, gt.poses[:, i]) for i in (0, 1)], axis=1) + np.asarray(shift)
    s_gt = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(gt.poses[:, :2], axis=0), axis=1))])
    return np.linalg.norm(res["pose"][:, :2] - gxy, axis=1), np.interp(t, gt.t, s_gt)


def score(res: dict, fault: dict, spec: str, kind: str, bound: float, score_lo: float) -> dict:
    """One faulted run against the no-fault bound: detectors that fired, lost, errors, recovery, growth."""
    shift = (Fault.parse(spec).get("dx"), Fault.parse(spec).get("dy")) if kind == "map-shift" else (0.0, 0.0)
    e, s = errors(res, shift)
    ta, tb = fault.get("t_affected", fault["t"])
    if kind == "pitch":  # the jump is the event (its frames are all after it): measure from the jump
        tb = ta
    during = (res["t"] >= ta) & (res["t"] <= tb + 0.5)
    after = res["t"] > tb
    ev_times = np.array(sorted(res["events"]))
    detected = []
    if len(ev_times) and np.any((ev_times >= ta) & (ev_times <= tb + 1.0)):
        detected.append("monitor")
    sc = res["pf_score"][during]
    if np.isfinite(score_lo) and np.nanmin(sc, initial=np.inf) < score_lo:
        detected.append("pf")
    above = np.flatnonzero(after & (e > bound))
    s_end = float(np.interp(tb, res["t"], s))
    sig = np.sqrt(res["cov"][:, 0, 0] + res["cov"][:, 1, 1])
    before = sig[res["t"] < ta]
    seen = Counter(event_kind(x) for ev in res["events"].values() for x in ev)
    return {"detected": detected, "lost": bool(e.max() > max(1.0, 3 * bound)),
            "during": float(e[during].max()) if during.any() else np.nan,
            "after": float(e[after].max()) if after.any() else np.nan,
            "recovery": float(s[above[-1]] - s_end) if len(above) else 0.0,
            "growth": float(sig[during].max() / np.median(before)) if len(before) and during.any() else np.nan,
            "non_finite": res["non_finite"], "events": dict(seen)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=330, help="frames of the clip")
    ap.add_argument("--fps", type=float, default=15.0)
    ap.add_argument("--fault-at", type=float, default=20.0, help="m of driving before each fault")
    ap.add_argument("--start-s", type=float, default=0.0, help="arc length on lap-left where the clip starts, m")
    ap.add_argument("--only", default="", help="comma-separated fault kinds (default: all)")
    ap.add_argument("--ref-seeds", type=int, default=3, help="no-fault runs (particle filter seeds) for the bound")
    ap.add_argument("--seeds", type=int, default=1, help="runs per fault (particle filter seeds 0 .. N-1); the "
                    "table shows the worst: any lost, largest errors and recovery")
    ap.add_argument("--set", action="append", default=[], help="config override section.key=value")
    ap.add_argument("--workdir", type=Path, default=None)
    args = ap.parse_args()
    cfg = load_config(None, args.set)
    work = args.workdir or Path(tempfile.mkdtemp(prefix="fgloc-faults-"))
    base = work / "base"
    if not (base / "recording.yaml").is_file():
        simulate(MAP, base, route="lap-left", conditions="realistic", fps=args.fps, max_frames=args.frames,
                 start_s=args.start_s, laps=1.0, overwrite=True)
    t0 = time.perf_counter()
    p95, refs = [], []
    for seed in range(max(args.ref_seeds, 1)):  # a fault run's particles draw other random numbers after the fault
        res = run(base, cfg, seed)
        if res["crash"] or len(res["t"]) < 2:
            raise SystemExit(f"the no-fault run (seed {seed}) failed: {res['crash']}")
        e_ref, _ = errors(res)
        p95.append(float(np.percentile(e_ref, 95)))
        false_alarms = sorted({e.split(" (")[0] for ev in res["events"].values() for e in ev})
        print(f"no-fault run, seed {seed}: {len(e_ref)} frames, error p95 {p95[-1]:.3f} m, max {e_ref.max():.3f} m; "
              f"{len(res['events'])} frames with events (false alarms: {', '.join(false_alarms) or 'none'})", flush=True)
        refs.append(res)
    bound, ref = max(0.05, 1.5 * max(p95)), refs[0]
    print(f"bound B = {bound:.3f} m ({time.perf_counter() - t0:.0f} s)", flush=True)
    score_lo = float(np.nanpercentile(ref["pf_score"], 2)) if np.isfinite(ref["pf_score"]).any() else np.nan
    rows = []
    kinds = set(filter(None, args.only.split(",")))
    for spec in FAULTS:
        spec = spec.format(a=args.fault_at)
        kind = Fault.parse(spec).kind
        if kinds and kind not in kinds:
            continue
        t0 = time.perf_counter()
        folder = work / kind
        try:
            apply_faults(base, folder, [spec], overwrite=True, progress=False)
        except Exception as e:  # noqa: BLE001
            rows.append((spec, f"INJECTION FAILED: {e}"))
            continue
        fault = read_faults(folder)["faults"][0]
        refused = ""
        try:
            read_recording(folder)
        except Exception as e:  # noqa: BLE001
            refused = str(e).split(": ", 1)[-1][:60]
        per_seed = []
        for seed in range(max(args.seeds, 1)):  # other particle draws: recovery varies from run to run
            res = run(folder, cfg, seed)
            if res["crash"] or len(res["t"]) < 2:
                per_seed.append({"crash": res["crash"]})
                break
            per_seed.append(score(res, fault, spec, kind, bound, score_lo))
        if any("crash" in r for r in per_seed):
            rows.append((spec, f"CRASH {per_seed[-1]['crash']}"))
            print(spec, rows[-1][1], flush=True)
            continue
        hits = [set(r["detected"]) for r in per_seed]  # a detector counts when it fired in every run
        detected = "+".join(n for n in ("monitor", "reader", "pf") if all(n in h or (n == "reader" and refused)
                                                                          for h in hits)) or "no"
        rec_all = [r["recovery"] for r in per_seed]
        rows.append((spec, detected, "yes" if any(r["lost"] for r in per_seed) else "no",
                     max(r["during"] for r in per_seed), max(r["after"] for r in per_seed), max(rec_all),
                     float(np.median([r["growth"] for r in per_seed])), sum(r["non_finite"] for r in per_seed),
                     time.perf_counter() - t0, refused))
        print(spec, rows[-1][1:], "recovery per seed:", [round(x, 1) for x in rec_all], "events (seed 0):",
              per_seed[0]["events"], flush=True)

    print(f"\nno-fault bound B = {bound:.3f} m; clip {args.frames} frames "
          f"at {args.fps} fps, faults at {args.fault_at} m; work folder {work}")
    head = f"{'fault':40s} {'detected':9s} {'lost':4s} {'err dur':>8s} {'err aft':>8s} {'recov m':>8s} " \
           f"{'sig x':>6s} {'NaN':>4s} {'pass':>4s}"
    print(head)
    for r in rows:
        if len(r) == 2:
            print(f"{r[0]:40s} {r[1]}")
            continue
        spec, det, lost, ed, ea, rec_m, growth, nan, _, refused = r
        ok = lost == "no" and rec_m <= 20.0 and nan == 0
        print(f"{spec:40s} {det:9s} {lost:4s} {ed:8.3f} {ea:8.3f} {rec_m:8.1f} {growth:6.2f} {nan:4d} {'yes' if ok else 'NO':>4s}"
              + (f"  (reader: {refused})" if refused else ""))


if __name__ == "__main__":
    main()
