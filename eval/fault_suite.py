"""Fault suite: every fault of fgloc.faults on a simulated clip of the shipped map, run through the
localizer; prints per fault whether it was detected, whether localisation was lost, the error during
and after it, the recovery distance, and whether the covariance grew while blind.

    OMP_NUM_THREADS=1 python eval/fault_suite.py [--frames 330] [--fps 15] [--fault-at 20] [--only black,paint]

The frames are fed as a live stream (frames/ + timestamps.csv read without the SPEC checks, so
duplicated / out-of-order timestamps and unreadable files reach the localizer as a camera would give
them), each frame first through :class:`fgloc.faults.FrameMonitor`. :class:`Guard` below is the
proposed hook for ``Localizer.process``: drop frames whose time does not advance or that have no
image; on an unusable image (black, overexposed, blurred, occluded) skip VO and the PF update and
dead-reckon in time (constant velocity, growing covariance); restart the VO chain after a blind
spell or a gap it cannot bridge. ``--unguarded`` runs ``Localizer.process`` alone on every frame
with an image, for comparison.

Definitions: detected = which detectors fired within the fault's window (+0.5 s): ``monitor``
(FrameMonitor events), ``reader`` (read_recording refuses the folder, naming the row), ``pf`` (best
particle score below the no-fault run's 2nd percentile). Error = position error to ground truth
(m). No-fault bound B = max(0.05 m, 1.5 x the p95 error of the no-fault run). Lost = error >
max(1 m, 3 B) at any time. Error during = max over
the frames that see the fault; after = max from the fault's end to the end of the clip. Recovery =
metres driven from the fault's end until the error is last above B (0: never above it after the
end). The map-shift fault moves the whole map: its errors are against the ground truth shifted with
the map (what the localizer can at best know).
"""
from __future__ import annotations

import argparse
import csv
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np

from fgloc.config import load_config
from fgloc.faults import Fault, FrameMonitor, apply_faults, read_faults
from fgloc.formats import FormatError
from fgloc.formats.recording import ImageFolder, read_recording
from fgloc.localizer import Localizer, PoseEstimate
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


class Guard:
    """The proposed Localizer hook (see the module docstring), written on the Localizer's public parts.

    Blind frames (unusable image) and time gaps the VO cannot bridge are dead-reckoned *in time*: the
    mean VO rate of the last ``rate_steps`` good steps (m/s, rad/s) times the elapsed time, with the
    back end's fallback sigmas grown as a random walk (variance x elapsed frame intervals), into the
    back end(s) and the particles.
    After a blind spell, or across such a gap, the VO chain restarts at the next good frame; that
    frame's failed step makes the back ends repeat their last step (their documented constant-velocity
    fallback), so the guard dead-reckons the first half of the interval and lets that repeat the second.
    """

    def __init__(self, loc: Localizer, rate_steps: int = 4, occluded_blind: bool = True):
        self.loc, self.rate_steps = loc, rate_steps
        self.monitor = FrameMonitor(occluded_usable=not occluded_blind)
        self.rate = np.zeros(3)          # mean VO motion per second over the last good steps, vehicle frame
        self.rates: list[np.ndarray] = []
        self.nominal_dt: float | None = None
        self.t_prev: float | None = None
        self.restart_vo = False
        self.last_check = None

    def _dead_reckon(self, t: float, dt: float, particles_dt: float) -> None:
        """Back ends: the motion of ``dt`` s ending at ``t``; particles: that of ``particles_dt`` s."""
        b = self.loc.config.backend
        n = max(1.0, dt / (self.nominal_dt or dt))
        cov = np.diag(np.square([b.odometry_fallback_xy, b.odometry_fallback_xy, b.odometry_fallback_yaw])) * n
        for backend in (self.loc.backend,) + ((self.loc.batch,) if self.loc.batch is not None else ()):
            backend.add_odometry(t, self.rate * dt, cov)            # covariance grows while blind
        self.loc.pf.predict(self.rate * particles_dt, cov * particles_dt / dt)

    def process(self, image, t: float) -> PoseEstimate | None:
        check = self.last_check = self.monitor.check(image, t)
        if not check.use_frame:                                      # time does not advance / no image
            return None
        if self.t_prev is None:                                      # the first frame: as it is
            est = self.loc.process(image, t)
            self.t_prev = t
            return est
        dt = t - self.t_prev
        if not check.use_image:                                      # blind: dead-reckon in time
            self._dead_reckon(t, dt, dt)
            self.t_prev, self.restart_vo = t, True
            pose, cov = self.loc.backend.estimate()
            return PoseEstimate(t, pose, cov, events=list(check.events))
        reach = float(np.linalg.norm(self.rate[:2])) * dt
        if self.restart_vo or reach > self.loc.config.odometry.max_translation:  # VO cannot bridge this
            self._dead_reckon(self.t_prev + dt / 2, dt / 2, dt)      # the failed step repeats the other half
            self.loc.vo.reset()                                      # its next step() returns None = failed
            self.restart_vo = False
        est = self.loc.process(image, t)
        o = est.odometry
        if o is not None and o.ok and o.dt > 0:                      # VO rate, averaged: one step is noisy
            self.rates = (self.rates + [o.delta / o.dt])[-self.rate_steps:]
            self.rate, self.nominal_dt = np.mean(self.rates, axis=0), o.dt
        self.t_prev = t
        est.events += list(check.events)
        return est


def open_recording(folder: Path):
    """Camera, truth and map of a folder. One whose timestamps break SPEC (read_recording refuses it:
    duplicate / reorder, which leave the map alone) is opened through its source recording."""
    try:
        return read_recording(folder)
    except FormatError:
        return read_recording(read_faults(folder)["source"])


def run(folder: Path, cfg, guarded: bool, rate_steps: int = 4, occluded_blind: bool = True) -> dict:
    """Localise a (possibly faulty) recording folder frame by frame; never raises."""
    rec = open_recording(folder)
    loc = Localizer(cfg, rec.camera, rec.load_map(), rec.start_pose, rec.start_sigma)
    guard = Guard(loc, rate_steps, occluded_blind)
    out = {"t": [], "pose": [], "cov": [], "events": {}, "pf_score": [], "non_finite": 0, "crash": None}
    try:
        for t, image in stream(folder):
            if guarded:
                est = guard.process(image, t)
                events = list(guard.last_check.events)
            else:  # detection only; every frame with an image goes to the localizer
                events = list(guard.monitor.check(image, t).events)
                est = loc.process(image, t) if image is not None else None
            if events:
                out["events"][t] = events
            if est is None:
                continue
            if not (np.all(np.isfinite(est.pose)) and np.all(np.isfinite(est.cov))):
                out["non_finite"] += 1
                continue
            out["t"].append(t); out["pose"].append(est.pose); out["cov"].append(est.cov)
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=330, help="frames of the clip")
    ap.add_argument("--fps", type=float, default=15.0)
    ap.add_argument("--fault-at", type=float, default=20.0, help="m of driving before each fault")
    ap.add_argument("--start-s", type=float, default=0.0, help="arc length on lap-left where the clip starts, m")
    ap.add_argument("--only", default="", help="comma-separated fault kinds (default: all)")
    ap.add_argument("--unguarded", action="store_true", help="no FrameMonitor guard in front of Localizer.process")
    ap.add_argument("--rate-steps", type=int, default=4, help="guard: VO steps averaged for dead reckoning")
    ap.add_argument("--occluded-usable", action="store_true", help="guard: feed occluded frames to VO and PF")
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
    ref = run(base, cfg, not args.unguarded, args.rate_steps, not args.occluded_usable)
    if ref["crash"] or len(ref["t"]) < 2:
        raise SystemExit(f"the no-fault run failed: {ref['crash']}")
    e_ref, _ = errors(ref)
    bound = max(0.05, 1.5 * float(np.percentile(e_ref, 95)))
    print(f"no-fault run: {len(e_ref)} frames, error p95 {np.percentile(e_ref, 95):.3f} m, max {e_ref.max():.3f} m "
          f"-> bound B = {bound:.3f} m ({time.perf_counter() - t0:.0f} s)", flush=True)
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
        res = run(folder, cfg, not args.unguarded, args.rate_steps, not args.occluded_usable)
        if res["crash"] or len(res["t"]) < 2:
            rows.append((spec, f"CRASH {res['crash']}"))
            print(spec, rows[-1][1], flush=True)
            continue
        shift = (Fault.parse(spec).get("dx"), Fault.parse(spec).get("dy")) if kind == "map-shift" else (0.0, 0.0)
        e, s = errors(res, shift)
        ta, tb = fault.get("t_affected", fault["t"])
        during = (res["t"] >= ta) & (res["t"] <= tb + 0.5)
        after = res["t"] > tb
        ev_times = np.array(sorted(res["events"]))
        monitor_hit = bool(len(ev_times) and np.any((ev_times >= ta) & (ev_times <= tb + 0.5)))
        score = res["pf_score"][during]
        pf_hit = bool(np.isfinite(score_lo) and np.nanmin(score, initial=np.inf) < score_lo)
        detected = "+".join([n for n, hit in (("monitor", monitor_hit), ("reader", bool(refused)), ("pf", pf_hit)) if hit]) or "no"
        lost = bool(e.max() > max(1.0, 3 * bound))
        above = np.flatnonzero(after & (e > bound))
        s_end = float(np.interp(tb, res["t"], s))
        recovery = float(s[above[-1]] - s_end) if len(above) else 0.0
        sig = np.sqrt(res["cov"][:, 0, 0] + res["cov"][:, 1, 1])
        before = sig[res["t"] < ta]
        growth = float(sig[during].max() / np.median(before)) if len(before) and during.any() else np.nan
        rows.append((spec, detected, "yes" if lost else "no", float(e[during].max()) if during.any() else np.nan,
                     float(e[after].max()) if after.any() else np.nan, recovery, growth, res["non_finite"],
                     time.perf_counter() - t0, refused))
        print(spec, rows[-1][1:], flush=True)

    print(f"\nno-fault bound B = {bound:.3f} m; guard {'off' if args.unguarded else 'on'}; clip {args.frames} frames "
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
