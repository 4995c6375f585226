"""Vehicle motion along a route: speed profile, lateral weaving within the lane, and a kinematic
bicycle model steered by pure pursuit of the weaved path, so the heading always agrees with the motion.

The vehicle reference point is the rear-axle centre (SPEC vehicle frame): with a bicycle model it moves
exactly along its heading, at yaw rate ``v * tan(steer) / wheelbase``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..formats.maps import Route
from ..geometry import compose, wrap_angle


@dataclass(frozen=True)
class MotionConfig:
    """How the simulated driver drives."""

    v_straight: tuple[float, float] = (4.0, 6.0)  # m/s, range of cruise speeds on straights (varies slowly)
    lat_accel: float = 1.5        # m/s^2, lateral-acceleration limit setting the curve speed
    accel: float = 1.0            # m/s^2, longitudinal acceleration limit
    decel: float = 1.5            # m/s^2, braking limit
    weave_m: float = 0.2          # m, bound of the smooth lateral weaving about the lane centre
    weave_wavelengths: tuple[float, ...] = (17.0, 29.0, 47.0)  # m, weaving components along the route
    wheelbase: float = 1.0        # m
    max_steer: float = np.deg2rad(30.0)  # rad
    lookahead_s: float = 0.35     # s, pure-pursuit look-ahead time (distance = v * this)
    lookahead_min: float = 1.2    # m
    substeps: int = 4             # bicycle-model integration steps per frame
    stop_dwell_s: float = 2.0     # s standing at a stop line (when stops are on)
    stop_before_m: float = 1.6    # m, rear axle this far before the stop line when standing
    creep: float = 0.3            # m/s, minimum speed while approaching or leaving a stop


@dataclass
class Drive:
    """The simulated drive, one entry per frame."""

    t: np.ndarray       # (N,) s
    poses: np.ndarray   # (N, 3) rear-axle pose, map frame
    v: np.ndarray       # (N,) forward speed, m/s
    omega: np.ndarray   # (N,) yaw rate, rad/s
    s: np.ndarray       # (N,) route arc length travelled since the start position, m


class RoutePath:
    """A route resampled at ``ds`` by arc length, with heading and curvature; closed routes wrap."""

    def __init__(self, route: Route, ds: float = 0.1):
        pts = np.asarray(route.points, float)
        if route.closed and np.linalg.norm(pts[0] - pts[-1]) > 1e-6:
            pts = np.vstack([pts, pts[:1]])
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        keep = np.concatenate([[True], seg > 1e-9])
        pts = pts[keep]
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        self.closed, self.length = route.closed, float(s[-1])
        n = max(2, int(np.ceil(self.length / ds)))
        self.ds = self.length / n
        self.s = np.arange(n + (0 if self.closed else 1)) * self.ds
        self.xy = np.stack([np.interp(self.s, s, pts[:, 0]), np.interp(self.s, s, pts[:, 1])], axis=1)
        # heading from a centred difference over +-0.5 m (smooths the polyline's corners)
        k = max(1, round(0.5 / self.ds))
        fwd, back = self._index(np.arange(len(self.s)) + k), self._index(np.arange(len(self.s)) - k)
        dxy = self.xy[fwd] - self.xy[back]
        self.heading = np.arctan2(dxy[:, 1], dxy[:, 0])
        dh = wrap_angle(self.heading[fwd] - self.heading[back])
        self.curvature = dh / (2 * k * self.ds)

    def _index(self, i):
        i = np.asarray(i)
        return np.mod(i, len(self.s)) if self.closed else np.clip(i, 0, len(self.s) - 1)

    def at(self, s):
        """(xy (..., 2), heading, curvature) at arc length(s) ``s`` (wrapping on closed routes)."""
        s = np.asarray(s, float)
        f = s / self.ds
        i0 = np.floor(f).astype(int)
        a = f - i0
        j0, j1 = self._index(i0), self._index(i0 + 1)
        xy = self.xy[j0] * (1 - a)[..., None] + self.xy[j1] * a[..., None]
        h = self.heading[j0] + wrap_angle(self.heading[j1] - self.heading[j0]) * a
        return xy, wrap_angle(h), self.curvature[j0] * (1 - a) + self.curvature[j1] * a


def weave(s: np.ndarray, cfg: MotionConfig, phases: np.ndarray, amps: np.ndarray) -> np.ndarray:
    """Lateral offset (m, left positive) of the driven line at route arc length ``s``; ``|weave| <= weave_m``."""
    lam = np.asarray(cfg.weave_wavelengths, float)
    a = amps / amps.sum() * cfg.weave_m
    return (a * np.sin(2 * np.pi * np.asarray(s, float)[..., None] / lam + phases)).sum(-1)


def speed_profile(path: RoutePath, cfg: MotionConfig, rng: np.random.Generator, s_end: float,
                  stops: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """(s, v): speed limit along the travelled arc length 0..s_end (m, from the start position): cruise
    speed varying within ``v_straight``, the lateral-acceleration limit in curves, zero at stop points,
    then forward/backward passes for the acceleration and braking limits."""
    ds = 0.25
    s = np.arange(0.0, s_end + 10.0, ds)
    lo, hi = cfg.v_straight
    cruise = lo + (hi - lo) * 0.5 * (1 + np.sin(2 * np.pi * s / rng.uniform(150, 250) + rng.uniform(0, 2 * np.pi)))
    kappa = np.abs(path.at(s)[2])
    # curvature over the next/previous 3 m counts (the driver slows before the curve)
    w = int(3.0 / ds)
    kmax = np.max(np.stack([np.roll(kappa, -i) for i in range(-w, w + 1)]), axis=0)
    v = np.minimum(cruise, np.sqrt(cfg.lat_accel / np.maximum(kmax, 1e-6)))
    for sp in stops:
        v[np.abs(s - sp) < ds] = 0.0
    for i in range(1, len(s)):  # acceleration limit
        v[i] = min(v[i], np.sqrt(v[i - 1] ** 2 + 2 * cfg.accel * ds))
    for i in range(len(s) - 2, -1, -1):  # braking limit
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * cfg.decel * ds))
    return s, v


def drive(route: Route, fps: float, laps: float, rng: np.random.Generator, start_s: float = 0.0,
          max_frames: int | None = None, stops: bool = False, cfg: MotionConfig | None = None) -> Drive:
    """Drive ``laps`` laps of a closed route (an open route: to its end) from arc length ``start_s``
    at ``fps`` frames per second. With ``stops``, halt ``stop_dwell_s`` at the route's stop lines
    (``route.properties['stops']``, arc lengths in m)."""
    cfg = cfg or MotionConfig()
    path = RoutePath(route)
    total = laps * path.length if path.closed else max(0.0, path.length - start_s - 3.0)
    if total <= 0:
        raise ValueError(f"route {route.name!r}: nothing to drive (length {path.length:.1f} m, start_s {start_s})")
    stop_s: list[float] = []
    if stops:
        for sl in route.properties.get("stops", []) or []:
            rel = (float(sl) - cfg.stop_before_m - start_s)
            rel = rel % path.length if path.closed else rel
            stop_s += [rel + k * path.length for k in range(int(np.ceil(laps)) + 1) if 0 < rel + k * path.length < total]
    prof_s, prof_v = speed_profile(path, cfg, rng, total, stop_s)
    phases = rng.uniform(0, 2 * np.pi, len(cfg.weave_wavelengths))
    amps = rng.uniform(0.5, 1.0, len(cfg.weave_wavelengths))

    def target(s_rel):
        """Point of the weaved line at travelled arc length ``s_rel``."""
        xy, h, _ = path.at(start_s + s_rel)
        e = weave(s_rel, cfg, phases, amps)
        return xy + e[..., None] * np.stack([-np.sin(h), np.cos(h)], axis=-1)

    # start on the weaved line, heading along it
    p0, p1 = target(np.array(0.0)), target(np.array(0.2))
    pose = np.array([p0[0], p0[1], np.arctan2(p1[1] - p0[1], p1[0] - p0[0])])
    dt = 1.0 / fps
    h = dt / cfg.substeps
    s_rel, dwell, stop_i = 0.0, 0.0, 0
    ts, poses, vs, ws, ss = [], [], [], [], []
    kmax = np.tan(cfg.max_steer) / cfg.wheelbase
    k = 0
    while s_rel < total and (max_frames is None or k < max_frames):
        for j in range(cfg.substeps):
            # progress: project the rear axle on the route near the last progress
            cand = s_rel + np.linspace(-1.0, 2.0, 31)
            xy = path.at(start_s + cand)[0]
            s_rel = float(cand[np.argmin(((xy - pose[:2]) ** 2).sum(1))])
            v = float(np.interp(s_rel, prof_s, prof_v))
            if stop_i < len(stop_s) and s_rel >= stop_s[stop_i] - 0.05:
                v, dwell = 0.0, dwell + h
                if dwell >= cfg.stop_dwell_s:
                    stop_i, dwell = stop_i + 1, 0.0
            elif stop_s and v < cfg.creep:
                v = cfg.creep
            ld = max(cfg.lookahead_min, v * cfg.lookahead_s)
            goal = target(np.array(s_rel + ld))
            c, sn = np.cos(pose[2]), np.sin(pose[2])
            gx = c * (goal[0] - pose[0]) + sn * (goal[1] - pose[1])
            gy = -sn * (goal[0] - pose[0]) + c * (goal[1] - pose[1])
            kappa = float(np.clip(2.0 * gy / max(gx * gx + gy * gy, 1e-6), -kmax, kmax))  # pure pursuit
            if j == 0:
                ts.append(k * dt)
                poses.append(pose.copy())
                vs.append(v)
                ws.append(v * kappa)
                ss.append(s_rel)
            dth = v * kappa * h
            step = (np.array([v * h, 0.0, 0.0]) if abs(kappa) < 1e-9 else
                    np.array([np.sin(dth) / kappa, (1 - np.cos(dth)) / kappa, dth]))  # exact arc
            pose = compose(pose, step)
        k += 1
    return Drive(np.array(ts), np.array(poses), np.array(vs), np.array(ws), np.array(ss))
