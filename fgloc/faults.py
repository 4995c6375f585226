"""Fault injection for SPEC recordings, and the checks that detect such faults in a live stream.

:func:`apply_faults` reads any recording folder and writes a new one with faults injected: unchanged
frames are symlinked, changed frames rewritten as PNG, and ``faults.yaml`` says what was injected
where (source and output frame indices, times, ground-truth arc positions). A fault is written
``KIND[:param=value,...]`` (see :data:`KINDS`); where it applies is given by one of ``start`` (source
frame index), ``t`` (s after the first frame) or ``s`` (m of ground-truth path), and how long by one
of ``count`` (frames), ``seconds`` or ``length`` (m).

Design choices:
- Missing lane paint is in-painted into the frames (works on any recording with ground truth and a
  map): the map's paint inside the faulted stretch of road is projected into each frame through the
  ground-truth pose and the camera's ground homography, dilated for body vibration, and filled with
  the surrounding road colour (normalised box filter). The simulator's world is not re-rendered.
- A camera pitch jump is a warp of the frames by the rotation homography K R K^-1 (through the lens
  distortion), so it too works on any recording; ``camera.yaml`` keeps the old pitch.
- Map faults write a modified copy of the map folder into the output and point ``recording.yaml``
  at it; the frames keep showing the true world.
- Duplicated / out-of-order timestamps break SPEC on purpose (``read_recording`` then refuses the
  recording naming the row). ``timestamp_policy="repair"`` instead applies what a live pipeline
  should do, :func:`repair_timestamps`: drop every frame whose time is not after the last kept one
  and log it.

Detection (pure functions, for the Localizer): :func:`check_time_step`, :func:`frame_quality` and
:func:`occluder_region` (where an occluder is, for VO to keep out of), combined over a stream by
:class:`FrameMonitor` (``check(image, t) -> FrameCheck``).
"""
from __future__ import annotations

import copy
import csv
import logging
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml
from tqdm import tqdm

from .camera import image_from_ground, project_vehicle_points, rot_x
from .formats import FormatError, load_yaml
from .formats.camera import CameraModel, write_camera
from .formats.maps import LaneMap, read_map, write_map
from .formats.recording import ImageFolder, Recording, read_recording
from .formats.trajectory import write_tum
from .geometry import transform_points, wrap_angle

log = logging.getLogger(__name__)

# kind -> default parameters (a range default applies when no start/t/s or count/seconds/length is given)
KINDS: dict[str, dict] = {
    "drop": {"count": 30, "every": 2},           # sporadic drops: every `every`-th frame of the range
    "gap": {"seconds": 1.0},                     # all frames of the range lost: a time gap
    "duplicate": {"count": 1},                   # each frame of the range delivered twice, same time
    "reorder": {"count": 1},                     # frames k and k+1 delivered swapped
    "black": {"count": 15, "level": 0},          # grey level of the black frame
    "overexpose": {"count": 15, "gain": 4.0, "offset": 60.0},
    "corrupt": {"count": 3},                     # image files of garbage bytes
    "blur": {"count": 15, "px": 41},             # vertical motion blur, kernel length in image px
    "occluder": {"seconds": 3.0, "distance": 2.5, "width": 1.6, "height": 1.4, "level": 25},
    "paint": {"length": 30.0, "half_width": 3.0, "dilate_px": 4},  # paint erased over `length` m
    "map-shift": {"dx": 0.3, "dy": 0.0},         # whole map moved by (dx, dy) m
    "map-wrong": {"length": 20.0, "half_width": 3.0, "shift": 0.5},  # paint moved sideways over a stretch
    "pitch": {"deg": 2.0},                       # camera pitch + deg (down) from the start frame on
}
TIMELINE_KINDS = ("drop", "gap", "duplicate", "reorder")
MAP_KINDS = ("map-shift", "map-wrong")
RANGE_KEYS = ("start", "t", "s", "count", "seconds", "length")
LOOK_AHEAD_M = 7.5  # a map stretch is "in view" from this far before it (the default BEV's far edge)


@dataclass
class Fault:
    kind: str
    params: dict = field(default_factory=dict)

    @classmethod
    def parse(cls, spec: str) -> Fault:
        """``KIND[:param=value,...]`` -> Fault; numbers are parsed, unknown kinds/params refused."""
        kind, _, rest = spec.strip().partition(":")
        if kind not in KINDS:
            raise ValueError(f"fault {spec!r}: unknown kind {kind!r}; choose one of {', '.join(KINDS)}")
        params: dict = {}
        for item in filter(None, (p.strip() for p in rest.split(","))):
            key, eq, value = item.partition("=")
            if not eq:
                raise ValueError(f"fault {spec!r}: parameter {item!r} should be name=value")
            if key not in KINDS[kind] and key not in RANGE_KEYS:
                raise ValueError(f"fault {spec!r}: unknown parameter {key!r} for {kind} "
                                 f"(known: {', '.join(list(KINDS[kind]) + list(RANGE_KEYS))})")
            try:
                params[key] = float(value)
            except ValueError:
                raise ValueError(f"fault {spec!r}: parameter {key!r} should be a number, got {value!r}") from None
        return cls(kind, params)

    def get(self, key: str) -> float:
        return float(self.params[key] if key in self.params else KINDS[self.kind][key])


# --- detection: pure functions ------------------------------------------------------------------

@dataclass(frozen=True)
class TimeCheck:
    kind: str       # "first", "ok", "gap", "duplicate" or "backwards"
    dt: float       # s since the previous frame (nan for the first)

    @property
    def usable(self) -> bool:
        """False: drop this frame (its time does not advance)."""
        return self.kind not in ("duplicate", "backwards")


def check_time_step(t_prev: float | None, t: float, nominal_dt: float | None = None,
                    gap_factor: float = 2.5) -> TimeCheck:
    """Classify the time step to ``t`` (s): a repeated or backward time means the frame must be
    dropped; a step longer than ``gap_factor`` x ``nominal_dt`` is a gap (frames were lost)."""
    if not np.isfinite(t):
        return TimeCheck("backwards", float("nan"))
    if t_prev is None:
        return TimeCheck("first", float("nan"))
    dt = float(t - t_prev)
    if dt == 0:
        return TimeCheck("duplicate", dt)
    if dt < 0:
        return TimeCheck("backwards", dt)
    if nominal_dt is not None and dt > gap_factor * nominal_dt:
        return TimeCheck("gap", dt)
    return TimeCheck("ok", dt)


def repair_timestamps(t) -> tuple[np.ndarray, list[dict]]:
    """The live-stream policy for bad timestamps: keep a frame only when its time is after the last
    kept one. Returns the kept indices and one log entry per dropped frame."""
    keep, dropped, last = [], [], None
    for i, ti in enumerate(np.asarray(t, float)):
        c = check_time_step(last, float(ti))
        if c.usable:
            keep.append(i)
            last = float(ti)
        else:
            dropped.append({"frame": i, "t": float(ti), "reason": f"{c.kind} timestamp (previous kept {last})"})
    return np.array(keep, int), dropped


@dataclass(frozen=True)
class FrameQuality:
    mean: float                 # grey level of the whole frame
    saturated: float            # fraction of pixels >= 250
    dark: float                 # fraction of pixels <= 10
    sharpness: float            # variance of the Laplacian over the lower half (the road), grey^2
    flat: float                 # fraction of the lower-middle region without texture (an occluder)
    problems: tuple[str, ...] = ()
    flat_map: np.ndarray | None = field(default=None, repr=False, compare=False)  # half-res bool: no texture

    @property
    def ok(self) -> bool:
        return not self.problems

    @property
    def usable(self) -> bool:
        """Nothing wrong but occlusion (part of the view is still good)."""
        return all(p.startswith("occluded") for p in self.problems)

    @property
    def occluded(self) -> bool:
        return any(p.startswith("occluded") for p in self.problems)


def frame_quality(image: np.ndarray, reference_sharpness: float | None = None, blur_ratio: float = 0.3,
                  black_mean: float = 12.0, dark_fraction: float = 0.95, saturated_fraction: float = 0.4,
                  flat_fraction: float = 0.2, flat_std: float = 1.0) -> FrameQuality:
    """Image checks on one frame (BGR or grey uint8): black, overexposed, blurred (variance of the
    Laplacian below ``blur_ratio`` x ``reference_sharpness``, e.g. the median of recent good frames)
    and a flat occluder (local std < ``flat_std`` grey levels over ``flat_fraction`` of the lower
    three quarters, middle half of the image: a painted box; a textured truck is left to the PF's score)."""
    g = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    g = cv2.resize(g, (g.shape[1] // 2, g.shape[0] // 2), interpolation=cv2.INTER_AREA)  # checks need no detail
    h, w = g.shape
    mean = float(g.mean())
    saturated = float(np.count_nonzero(g >= 250)) / g.size
    dark = float(np.count_nonzero(g <= 10)) / g.size
    road = g[h // 2:]
    sharpness = float(cv2.meanStdDev(cv2.Laplacian(road, cv2.CV_32F))[1][0, 0] ** 2)
    mean5 = cv2.boxFilter(g, cv2.CV_32F, (5, 5))  # local variance = E[g^2] - E[g]^2 over 5x5 windows
    flat_map = cv2.sqrBoxFilter(g, cv2.CV_32F, (5, 5)) - mean5 * mean5 < flat_std ** 2
    flat = float(np.count_nonzero(flat_map[h // 4:, w // 4: 3 * w // 4])) / ((h - h // 4) * (3 * w // 4 - w // 4))
    problems = []
    if mean < black_mean or dark > dark_fraction:
        problems.append(f"black (mean grey {mean:.1f})")
    elif saturated > saturated_fraction:
        problems.append(f"overexposed ({100 * saturated:.0f} % saturated)")
    elif flat > flat_fraction:
        problems.append(f"occluded ({100 * flat:.0f} % of the road ahead without texture)")
    elif reference_sharpness is not None and sharpness < blur_ratio * reference_sharpness:
        problems.append(f"blurred (Laplacian variance {sharpness:.1f} < {blur_ratio} x {reference_sharpness:.1f})")
    return FrameQuality(mean, saturated, dark, sharpness, flat, tuple(problems), flat_map)


def occluder_region(quality: FrameQuality, shape: tuple[int, int], min_fraction: float = 0.05,
                    margin_px: int = 4) -> np.ndarray:
    """(H, W) bool image mask of the occluder found by :func:`frame_quality`: the textureless blobs
    covering at least ``min_fraction`` of the image's lower-middle region (so flat paint and sky
    specks stay out), at full resolution and grown by ``margin_px`` to take in the blob's edges - the
    edges stand still in the image and would read as "standing still" to VO."""
    flat = quality.flat_map.astype(np.uint8)
    h, w = flat.shape
    _, labels, stats, _ = cv2.connectedComponentsWithStats(flat, connectivity=4)
    min_area = min_fraction * (h - h // 4) * (3 * w // 4 - w // 4)
    big = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] >= min_area)
    big = big[big > 0]  # label 0: the textured rest
    region = np.isin(labels, big).astype(np.uint8) * 255
    region = cv2.resize(region, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
    k = 2 * (margin_px + 5) + 1  # + the 5x5 window's half-width at half resolution (2 -> 4 px) + rounding
    return cv2.dilate(region, cv2.getStructuringElement(cv2.MORPH_RECT, (k, k))) > 0


@dataclass(frozen=True)
class FrameCheck:
    events: tuple[str, ...]   # what is wrong with this frame (empty: nothing)
    use_frame: bool           # False: drop the frame (its time does not advance, or it has no image)
    use_image: bool           # False: the image is unusable (no VO step, no PF update; dead-reckon)
    occluded: np.ndarray | None = None  # (H, W) bool image mask of an occluder to keep VO and the PF out of


class FrameMonitor:
    """Per-frame fault checks over a stream: time steps against the median frame interval, image
    quality against the median sharpness of recent good frames. An occluded frame is usable (its
    occluder's region is returned, for the Localizer to mask out) unless ``occluded_usable=False``."""

    def __init__(self, history: int = 30, gap_factor: float = 1.5, blur_ratio: float = 0.3,
                 occluded_usable: bool = True, detect_occluders: bool = True):
        self.history, self.gap_factor, self.blur_ratio = history, gap_factor, blur_ratio
        self.occluded_usable = occluded_usable
        self.detect_occluders = detect_occluders  # False: a textureless view is no fault (a plain floor)
        self.t_prev: float | None = None
        self.dts: list[float] = []
        self.sharp: list[float] = []
        self.last_quality: FrameQuality | None = None

    def check(self, image: np.ndarray | None, t: float) -> FrameCheck:
        nominal = float(np.median(self.dts)) if len(self.dts) >= 3 else None
        c = check_time_step(self.t_prev, t, nominal, self.gap_factor)
        if not c.usable:
            return FrameCheck((f"{c.kind} timestamp {t:.6f} (previous {self.t_prev:.6f}): frame dropped",), False, False)
        if image is None or image.size == 0:
            return FrameCheck((f"unreadable frame at t={t:.6f}: dropped",), False, False)
        events = [f"time gap {c.dt:.3f} s ({c.dt / nominal:.1f} frame intervals)"] if c.kind == "gap" else []
        if c.kind == "ok":
            self.dts = (self.dts + [c.dt])[-self.history:]
        self.t_prev = t
        ref = float(np.median(self.sharp)) if len(self.sharp) >= 5 else None
        q = frame_quality(image, ref, self.blur_ratio)
        self.last_quality = q
        if q.ok:
            self.sharp = (self.sharp + [q.sharpness])[-self.history:]
        problems = q.problems
        if not self.detect_occluders:
            problems = tuple(p for p in problems if not p.startswith("occluded"))
            return FrameCheck(tuple(events) + problems, True, q.usable, None)
        usable = q.usable if self.occluded_usable else q.ok
        occluded = occluder_region(q, image.shape[:2]) if usable and q.occluded else None
        return FrameCheck(tuple(events) + problems, True, usable, occluded)


# --- injection ------------------------------------------------------------------------------------

ImageOp = Callable[[np.ndarray, int], np.ndarray]  # (image, source frame index) -> image


@dataclass
class _Item:
    src: int                    # source frame index
    t: float
    ops: list = field(default_factory=list)
    corrupt: bool = False


class _Context:
    """What the faults need to know about the source recording: times, ground truth, arc length."""

    def __init__(self, rec: Recording, raw: dict):
        self.rec, self.raw = rec, raw
        self.t = np.asarray(rec.timestamps, float)
        self.gt_pose = self.s = None
        gt = rec.groundtruth
        if gt is not None and len(gt) >= 2:
            x = np.interp(self.t, gt.t, gt.poses[:, 0])
            y = np.interp(self.t, gt.t, gt.poses[:, 1])
            yaw = np.interp(self.t, gt.t, np.unwrap(gt.poses[:, 2]))
            self.gt_pose = np.stack([x, y, wrap_angle(yaw)], axis=1)
            self.s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.gt_pose[:, :2], axis=0), axis=1))])

    def need_gt(self, kind: str) -> None:
        if self.gt_pose is None:
            raise ValueError(f"fault {kind}: needs the recording's ground truth ({self.rec.root})")

    def frame_range(self, f: Fault) -> tuple[int, int]:
        """[i0, i1) source frames of the fault."""
        n = len(self.t)
        p = f.params
        if "start" in p:
            i0 = int(p["start"])
        elif "t" in p:
            i0 = int(np.searchsorted(self.t, self.t[0] + p["t"]))
        elif "s" in p:
            self.need_gt(f.kind)
            i0 = int(np.searchsorted(self.s, p["s"]))
        else:
            i0 = n // 3
        if not 0 <= i0 < n:
            raise ValueError(f"fault {f.kind}: starts at frame {i0}, outside the recording's {n} frames")
        if f.kind == "pitch":
            return i0, n
        d = KINDS[f.kind]
        key = next((k for k in ("count", "seconds", "length") if k in p), None)
        key = key or next(k for k in ("count", "seconds", "length") if k in d)
        if key == "count":
            i1 = i0 + int(f.get("count"))
        elif key == "seconds":
            i1 = int(np.searchsorted(self.t, self.t[i0] + f.get("seconds")))
        else:
            self.need_gt(f.kind)
            i1 = int(np.searchsorted(self.s, self.s[i0] + f.get("length")))
        return i0, min(max(i1, i0 + 1), n)

    def true_map(self) -> LaneMap:
        """The map of the world the frames show: the simulator's true map where the recording says."""
        sim = self.raw.get("simulator") if isinstance(self.raw.get("simulator"), dict) else {}
        if sim.get("true_map") and Path(sim["true_map"]).is_dir():
            return read_map(sim["true_map"])
        return self.rec.load_map()


def _pixel_ground(cam: CameraModel, max_range: float = 40.0) -> tuple[np.ndarray, np.ndarray]:
    """Vehicle-frame ground point (H, W, 2) under every image pixel, and where it exists (H, W)."""
    u, v = np.meshgrid(np.arange(cam.width, dtype=np.float64), np.arange(cam.height, dtype=np.float64))
    uv = np.stack([u, v], -1).reshape(-1, 1, 2)
    if cam.has_distortion:
        uv = cv2.undistortPoints(uv, cam.K, cam.dist, P=cam.K)
    uv = uv.reshape(-1, 2)
    H = image_from_ground(cam)
    g = np.column_stack([uv, np.ones(len(uv))]) @ np.linalg.inv(H).T
    xy = g[:, :2] / g[:, 2:3]
    depth = (np.column_stack([xy, np.ones(len(xy))]) @ H.T)[:, 2]
    ok = (depth > 0) & (np.linalg.norm(xy, axis=1) < max_range)
    return xy.reshape(cam.height, cam.width, 2), ok.reshape(cam.height, cam.width)


def _stretch_mask(lane_map: LaneMap, path: np.ndarray, half_width: float) -> np.ndarray:
    """(H, W) bool on the map grid: within ``half_width`` m of the poses' path ``path`` (N, 3), cut
    square at both ends (perpendicular to the heading there), so a stretch is as long as its path."""
    m = np.zeros(lane_map.image.shape, bool)
    cr = lane_map.world_to_pixel(path[:, :2])
    r = half_width / lane_map.resolution
    c0, r0 = np.maximum(np.floor(cr.min(0) - r - 1), 0).astype(int)
    c1, r1 = np.minimum(np.ceil(cr.max(0) + r + 2), [lane_map.width, lane_map.height]).astype(int)
    if c1 <= c0 or r1 <= r0:
        return m
    crop = np.zeros((r1 - r0, c1 - c0), np.uint8)
    pts = np.round(cr - [c0, r0]).astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(crop, [pts], False, 255, thickness=max(1, round(2 * r)))
    cols, rows = np.meshgrid(np.arange(c0, c1), np.arange(r0, r1))
    xy = lane_map.pixel_to_world(np.stack([cols, rows], -1))
    for p, sign in ((path[0], 1.0), (path[-1], -1.0)):  # drop the round caps beyond the ends
        along = (xy[..., 0] - p[0]) * np.cos(p[2]) + (xy[..., 1] - p[1]) * np.sin(p[2])
        crop[sign * along < 0] = 0
    m[r0:r1, c0:c1] = crop > 0
    return m


def _fill_with_surroundings(img: np.ndarray, mask: np.ndarray, k: int = 41) -> np.ndarray:
    """Replace ``mask`` pixels by the mean colour of the unmasked pixels around them (normalised box
    filter; the few pixels with no unmasked neighbour get the image median)."""
    keep = (~mask).astype(np.float32)
    den = cv2.blur(keep, (k, k))
    out = img.copy()
    chans = [img] if img.ndim == 2 else [img[..., c] for c in range(img.shape[2])]
    for c, ch in enumerate(chans):
        num = cv2.blur(ch.astype(np.float32) * keep, (k, k))
        fill = np.where(den > 1e-3, num / np.maximum(den, 1e-3), float(np.median(ch[~mask]) if (~mask).any() else 0))
        if img.ndim == 2:
            out[mask] = np.clip(fill[mask], 0, 255).astype(np.uint8)
        else:
            out[..., c][mask] = np.clip(fill[mask], 0, 255).astype(np.uint8)
    return out


def paint_eraser(ctx: _Context, i0: int, i1: int, f: Fault) -> tuple[ImageOp, list[int]]:
    """The op erasing the true paint within ``half_width`` of the ground-truth path over frames
    [i0, i1), and the source frames that see that stretch (from LOOK_AHEAD_M before it)."""
    ctx.need_gt(f.kind)
    world = ctx.true_map()
    stretch = _stretch_mask(world, ctx.gt_pose[i0:i1], f.get("half_width"))
    erase = ((world.image > 30) & stretch).astype(np.uint8) * 255
    ground, ok = _pixel_ground(ctx.rec.camera)
    A = world.world_to_pixel_matrix()
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * int(f.get("dilate_px")) + 1,) * 2)

    def op(img: np.ndarray, i: int) -> np.ndarray:
        xy = transform_points(ctx.gt_pose[i], ground)
        mx = (A[0, 0] * xy[..., 0] + A[0, 2]).astype(np.float32)
        my = (A[1, 1] * xy[..., 1] + A[1, 2]).astype(np.float32)
        mx[~ok] = -10
        hit = cv2.remap(erase, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        hit = cv2.dilate(hit, kernel) > 0
        return _fill_with_surroundings(img, hit) if hit.any() else img

    s0 = ctx.s[i0] - LOOK_AHEAD_M
    frames = [i for i in range(len(ctx.t)) if s0 <= ctx.s[i] <= ctx.s[i1 - 1]]
    return op, frames


def pitch_lut(cam: CameraModel, deg: float) -> tuple[np.ndarray, np.ndarray]:
    """cv2.remap maps showing what the camera sees after pitching ``deg`` degrees further down: for
    each output pixel, the pixel of the original frame along the same ray (lens distortion kept)."""
    u, v = np.meshgrid(np.arange(cam.width, dtype=np.float64), np.arange(cam.height, dtype=np.float64))
    uv = np.stack([u, v], -1).reshape(-1, 1, 2)
    dist = cam.dist if cam.has_distortion else np.zeros(5)
    rays = cv2.undistortPoints(uv, cam.K, dist).reshape(-1, 2)
    rays = np.column_stack([rays, np.ones(len(rays))]) @ rot_x(-np.deg2rad(deg)).T  # new camera ray -> old
    front = rays[:, 2] > 1e-6
    src, _ = cv2.projectPoints(rays[front].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, dist)
    out = np.full((len(rays), 2), -10.0)
    out[front] = src.reshape(-1, 2)
    out = out.reshape(cam.height, cam.width, 2).astype(np.float32)
    return out[..., 0], out[..., 1]


def occluder_box(cam: CameraModel, distance: float, width: float, height: float) -> tuple[int, int, int, int]:
    """(u0, v0, u1, v1) image box of a vehicle's back (``width`` x ``height`` m) ``distance`` m ahead
    of the reference point; without extrinsics, the lower middle 40 % x 35 % of the image."""
    if cam.extrinsics is None:
        return int(0.3 * cam.width), int(0.65 * cam.height), int(0.7 * cam.width), cam.height
    pts = np.array([[distance, y, z] for y in (-width / 2, width / 2) for z in (0.0, height)])
    uv, depth = project_vehicle_points(cam, pts)
    if np.any(depth <= 0):
        raise ValueError(f"fault occluder: a vehicle {distance} m ahead is behind the camera")
    u0, v0 = np.clip(np.floor(uv.min(0)), 0, [cam.width, cam.height]).astype(int)
    u1, v1 = np.clip(np.ceil(uv.max(0)), 0, [cam.width, cam.height]).astype(int)
    return int(u0), int(v0), int(u1), cam.height if v1 >= cam.height - 1 else int(v1)


def _image_op(ctx: _Context, f: Fault, i0: int, i1: int) -> tuple[ImageOp, list[int]]:
    frames = list(range(i0, i1))
    k = f.kind
    if k == "black":
        level = int(f.get("level"))
        return (lambda img, i: np.full_like(img, level)), frames
    if k == "overexpose":
        gain, offset = f.get("gain"), f.get("offset")
        return (lambda img, i: cv2.convertScaleAbs(img, alpha=gain, beta=offset)), frames
    if k == "blur":
        px = max(3, int(f.get("px")) | 1)
        return (lambda img, i: cv2.blur(img, (1, px))), frames
    if k == "occluder":
        u0, v0, u1, v1 = occluder_box(ctx.rec.camera, f.get("distance"), f.get("width"), f.get("height"))
        f.params.setdefault("box", [u0, v0, u1, v1])
        level = int(f.get("level"))

        def occlude(img, i):
            out = img.copy()
            out[v0:v1, u0:u1] = level
            return out
        return occlude, frames
    if k == "pitch":
        mx, my = pitch_lut(ctx.rec.camera, f.get("deg"))
        return (lambda img, i: cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)), frames
    if k == "paint":
        return paint_eraser(ctx, i0, i1, f)
    raise AssertionError(k)


def _apply_map_fault(ctx: _Context, f: Fault, m: LaneMap, i0: int, i1: int) -> tuple[LaneMap, list[int]]:
    """The map with the fault applied, and the source frames that see the changed part."""
    if f.kind == "map-shift":
        from .sim.imprecise import MapPerturbation, perturbed_map
        pert = MapPerturbation((f.get("dx"), f.get("dy")), 0.0, 60.0, (0.0, 0.0), (0.0, 0.0))
        return perturbed_map(m, pert), list(range(len(ctx.t)))
    ctx.need_gt(f.kind)
    path = ctx.gt_pose[i0:i1]
    region = _stretch_mask(m, path, f.get("half_width"))
    mid = path[len(path) // 2]
    d = f.get("shift") * np.array([-np.sin(mid[2]), np.cos(mid[2])]) / m.resolution  # left normal, px
    M = np.float32([[1, 0, d[0]], [0, 1, -d[1]]])  # map rows grow southward
    shifted = cv2.warpAffine(m.image, M, (m.width, m.height), flags=cv2.INTER_LINEAR, borderValue=0)
    out = copy.copy(m)
    out.image = np.where(region, shifted, m.image).astype(np.uint8)
    s0 = ctx.s[i0] - LOOK_AHEAD_M
    return out, [i for i in range(len(ctx.t)) if s0 <= ctx.s[i] <= ctx.s[i1 - 1]]


def _garbage(n: int, seed: int) -> bytes:
    return np.random.default_rng(seed).integers(0, 256, n, dtype=np.uint8).tobytes()


def apply_faults(recording: str | Path, out: str | Path, faults: list[Fault | str],
                 timestamp_policy: str = "keep", overwrite: bool = False, progress: bool = True) -> Path:
    """Write a copy of ``recording`` with ``faults`` injected into the folder ``out``; returns it.

    Ranges refer to the source recording's frames. ``timestamp_policy``: ``keep`` writes duplicated /
    out-of-order timestamps as they are (a SPEC violation that ``read_recording`` refuses);
    ``repair`` drops the offending frames (:func:`repair_timestamps`) and lists them in faults.yaml.
    """
    from .results import results_folder

    if timestamp_policy not in ("keep", "repair"):
        raise ValueError(f"timestamp_policy must be 'keep' or 'repair', got {timestamp_policy!r}")
    faults = [Fault.parse(f) if isinstance(f, str) else Fault(f.kind, dict(f.params)) for f in faults]
    src = Path(recording)
    rec = read_recording(src)
    raw = load_yaml(rec.root / "recording.yaml")
    ctx = _Context(rec, raw)
    folder = results_folder(out, overwrite=overwrite)
    if (folder / "frames").exists():
        for p in (folder / "frames").iterdir():
            p.unlink()
    items = [_Item(i, float(t)) for i, t in enumerate(ctx.t)]
    lane_map = rec.load_map() if rec.map_path is not None else None
    records: list[dict] = []

    for f in faults:  # image and map faults, on source indices
        if f.kind in TIMELINE_KINDS:
            continue
        i0, i1 = (0, len(ctx.t)) if f.kind == "map-shift" else ctx.frame_range(f)
        if f.kind in MAP_KINDS:
            if lane_map is None:
                raise ValueError(f"fault {f.kind}: the recording {rec.root} has no map")
            lane_map, affected = _apply_map_fault(ctx, f, lane_map, i0, i1)
        elif f.kind == "corrupt":
            affected = list(range(i0, i1))
            for i in affected:
                items[i].corrupt = True
        else:
            op, affected = _image_op(ctx, f, i0, i1)
            for i in affected:
                items[i].ops.append(op)
        records.append(_record(ctx, f, i0, i1, affected))

    for f in faults:  # timeline faults, in the order given
        if f.kind not in TIMELINE_KINDS:
            continue
        i0, i1 = ctx.frame_range(f)
        pos = {it.src: k for k, it in enumerate(items) if k == 0 or items[k - 1].src != it.src}
        if f.kind in ("drop", "gap"):
            every = max(1, int(f.get("every"))) if f.kind == "drop" else 1
            gone = set(range(i0, i1, every))
            items = [it for it in items if it.src not in gone]
            affected = sorted(gone)
        elif f.kind == "duplicate":
            affected = [i for i in range(i0, i1) if i in pos]
            for i in reversed(affected):
                items.insert(pos[i] + 1, copy.deepcopy(items[pos[i]]))
        else:  # reorder: pairs (k, k+1) from the start frame on, every other frame, delivered as (k+1, k)
            affected = []
            for i in range(i0, i1 + (i1 - i0), 2)[: i1 - i0]:
                if i in pos and pos[i] + 1 < len(items):
                    k = pos[i]
                    items[k], items[k + 1] = items[k + 1], items[k]
                    affected += [items[k].src, items[k + 1].src]
            if not affected:
                raise ValueError(f"fault reorder: frame {i0} has no successor to swap with")
        records.append(_record(ctx, f, i0, i1, affected))

    repaired: list[dict] = []
    if timestamp_policy == "repair":
        keep, repaired = repair_timestamps([it.t for it in items])
        for r in repaired:
            r["source_frame"] = items[r["frame"]].src
            log.warning("repair: dropped delivered frame %d (source %d): %s", r["frame"], r["source_frame"], r["reason"])
        items = [items[k] for k in keep]

    for r in records:  # output indices of the affected source frames
        aff = set(r.pop("_affected"))
        r["frames"] = _ranges([k for k, it in enumerate(items) if it.src in aff])

    _write_frames(rec, folder, items, progress)
    _write_recording(rec, raw, folder, items, lane_map if any(f.kind in MAP_KINDS for f in faults) else None)
    doc = {"source": str(rec.root.resolve()), "timestamp_policy": timestamp_policy,
           "frames_in": len(ctx.t), "frames_out": len(items), "faults": records}
    if repaired:
        doc["repaired"] = repaired
    (folder / "faults.yaml").write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=120),
                                        encoding="utf-8")
    return folder


def _ranges(idx: list[int]) -> list[list[int]]:
    """Sorted indices -> [[first, last], ...] runs (inclusive)."""
    runs: list[list[int]] = []
    for i in idx:
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return runs


def _record(ctx: _Context, f: Fault, i0: int, i1: int, affected: list[int]) -> dict:
    r = {"kind": f.kind, "params": {k: (v if isinstance(v, list) else float(v)) for k, v in f.params.items()},
         "source_frames": [int(i0), int(i1 - 1)], "t": [float(ctx.t[i0]), float(ctx.t[i1 - 1])]}
    if affected:
        a = sorted(affected)
        r["t_affected"] = [float(ctx.t[a[0]]), float(ctx.t[a[-1]])]
        if ctx.s is not None:
            r["s_m"] = [round(float(ctx.s[i0]), 3), round(float(ctx.s[i1 - 1]), 3)]
            r["s_affected_m"] = [round(float(ctx.s[a[0]]), 3), round(float(ctx.s[a[-1]]), 3)]
    r["_affected"] = affected
    return r


def _write_frames(rec: Recording, folder: Path, items: list[_Item], progress: bool) -> None:
    frames = folder / "frames"
    frames.mkdir(parents=True, exist_ok=True)
    files = rec.source.files if isinstance(rec.source, ImageFolder) else None
    for k, it in enumerate(tqdm(items, desc="faults: frames", unit="frame", disable=not progress)):
        name = f"{k:06d}"
        if it.corrupt:
            suffix = files[it.src].suffix if files else ".png"
            (frames / f"{name}{suffix}").write_bytes(_garbage(4096, it.src))
        elif not it.ops and files is not None:
            os.symlink(files[it.src].resolve(), frames / f"{name}{files[it.src].suffix}")
        else:
            img = rec.source.read(it.src)
            if img is None:  # unreadable in the source too: stays unreadable
                (frames / f"{name}.png").write_bytes(_garbage(4096, it.src))
                continue
            for op in it.ops:
                img = op(img, it.src)
            if not cv2.imwrite(str(frames / f"{name}.png"), img):
                raise OSError(f"could not write {frames / name}.png")


def _write_recording(rec: Recording, raw: dict, folder: Path, items: list[_Item], lane_map: LaneMap | None) -> None:
    with (folder / "timestamps.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "t"])
        w.writerows([k, f"{it.t:.6f}"] for k, it in enumerate(items))
    write_camera(rec.camera, folder / "camera.yaml")
    d = dict(raw)
    d.update(name=f"{rec.name}-faults", camera="camera.yaml", frames="frames/", timestamps="timestamps.csv",
             faults="faults.yaml")
    if rec.groundtruth is not None:
        write_tum(rec.groundtruth, folder / "groundtruth.tum", header="t x y z qx qy qz qw (ground truth)")
        d["groundtruth"] = "groundtruth.tum"
    if rec.odometry is not None:
        with (folder / "odometry.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["t", "v", "omega"])
            w.writerows([f"{a:.6f}", f"{b:.6f}", f"{c:.6f}"] for a, b, c in rec.odometry)
        d["odometry"] = "odometry.csv"
    if lane_map is not None:
        write_map(lane_map, folder / "map", comment=f"modified copy of {rec.map_path} written by fgloc faults "
                                                   "(see faults.yaml)")
        d["map"] = "map/map.yaml"
    elif rec.map_path is not None:
        d["map"] = os.path.relpath(Path(rec.map_path).resolve() / "map.yaml", folder.resolve())
    (folder / "recording.yaml").write_text(yaml.safe_dump(d, sort_keys=False, default_flow_style=None),
                                           encoding="utf-8")


def read_faults(recording: str | Path) -> dict:
    """The ``faults.yaml`` of a faulted recording folder."""
    path = Path(recording) / "faults.yaml"
    d = load_yaml(path)
    if not isinstance(d.get("faults"), list):
        raise FormatError(path, "field 'faults' should be a list")
    return d
