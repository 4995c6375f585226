"""Live and recorded visualisation with rerun-sdk 0.41: camera image, BEV + lane mask, particles over
the map, estimated and GT trajectories, covariance ellipses, per-frame errors and sigmas as scalars.

Entity tree (timelines ``frame`` = frame index, ``time`` = recording seconds):

- ``camera`` camera image, ``bev/image`` + ``bev/mask`` (lane paint as a segmentation layer)
- ``map/raster`` (static), ``map/particles``, ``map/estimate`` + ``map/estimate/pose`` +
  ``map/estimate/ellipse``, ``map/groundtruth`` + ``map/groundtruth/pose``
- ``errors/{longitudinal,lateral,heading}``, ``sigma/{longitudinal,lateral,heading}`` (m, m, deg),
  ``scalars/<name>`` for anything else (``pf/n_eff``, ``pf/sigma_lateral``, ``vo/n_inliers``, ...)

The ``map`` view is in map pixels (col right, row down) when a map is given, so the raster, particles
and paths overlay; without a map it is map metres with y negated (north up in rerun's y-down 2-D view).
Images, BEV and the trajectory lines are logged every ``image_every``-th frame only (they dominate the
file size); poses, particles and scalars every frame.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Self

import cv2
import numpy as np
import rerun as rr

from .formats.maps import LaneMap
from .formats.trajectory import Trajectory
from .metrics import interpolate_poses, vehicle_frame_errors, vehicle_sigmas

EST_RGB, GT_RGB, ELLIPSE_RGB = (230, 60, 50), (40, 170, 60), (60, 120, 230)


def ellipse_outline(center, cov2: np.ndarray, n_sigma: float = 2.0, n: int = 48) -> np.ndarray:
    """(n+1, 2) closed outline of the n-sigma ellipse of a 2x2 covariance (rr.Ellipses2D cannot rotate)."""
    vals, vecs = np.linalg.eigh(np.asarray(cov2, float))
    a = np.linspace(0.0, 2 * math.pi, n + 1)
    unit = np.column_stack([np.cos(a), np.sin(a)]) * (n_sigma * np.sqrt(np.clip(vals, 0.0, None)))
    return np.asarray(center, float) + unit @ vecs.T


def _weight_colours(w: np.ndarray) -> np.ndarray:
    """Weights -> RGB from dark blue (low) to yellow (high), normalised by the maximum."""
    w = np.asarray(w, float)
    f = (w / w.max() if w.size and w.max() > 0 else np.zeros_like(w))[:, None]
    lo, hi = np.array([40, 30, 120]), np.array([250, 230, 40])
    return (lo + f * (hi - lo)).astype(np.uint8)


class RerunLogger:
    """Logs a localisation run to a ``.rrd`` file (``path``) or a spawned viewer (``spawn=True``).

    Call :meth:`log_frame` once per frame of a Localizer run, :meth:`log_data` with plain arrays, or
    the single-purpose methods after :meth:`set_frame`. Use it as a context manager (or call
    :meth:`close`) so the file is complete.
    """

    def __init__(self, path: str | Path | None = None, spawn: bool = False, lane_map: LaneMap | None = None,
                 image_every: int = 5, jpeg_quality: int | None = 85, map_max_pixels: int = 4_000_000,
                 app_id: str = "fgloc", recording_name: str | None = None):
        """``jpeg_quality``: camera and BEV images are JPEG-compressed (None = raw). ``map_max_pixels``:
        the map raster is shrunk by an integer factor to at most this many pixels for the viewer."""
        if path is None and not spawn:
            raise ValueError("RerunLogger needs an .rrd path or spawn=True")
        if image_every < 1:
            raise ValueError(f"image_every must be >= 1, got {image_every}")
        self.rec = rr.RecordingStream(app_id)
        if path is not None:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(path)
        else:
            self.rec.spawn()
        if recording_name:
            self.rec.send_recording_name(recording_name)
        self.image_every = image_every
        self.jpeg_quality = jpeg_quality
        self.lane_map = lane_map
        self.frame = 0
        self._est: list[np.ndarray] = []
        self._gt: list[np.ndarray] = []
        self.rec.log("bev/mask", rr.AnnotationContext([(1, "paint", (255, 0, 255))]), static=True)
        self.map_shrink = 1
        if lane_map is not None:
            self.map_shrink = max(1, math.ceil(math.sqrt(lane_map.image.size / map_max_pixels)))
            raster = lane_map.image
            if self.map_shrink > 1:
                f = self.map_shrink
                raster = cv2.resize(raster, (raster.shape[1] // f, raster.shape[0] // f), interpolation=cv2.INTER_AREA)
            self.rec.log("map/raster", rr.Image(raster, draw_order=-10.0), static=True)

    # ---------------------------------------------------------------------------------------- helpers
    def to_view(self, xy) -> np.ndarray:
        """Map metres (..., 2) -> coordinates of the ``map`` view."""
        xy = np.asarray(xy, float)
        if self.lane_map is not None:  # pixel centres of the shrunk raster
            return (self.lane_map.world_to_pixel(xy) + 0.5) / self.map_shrink - 0.5
        return xy * [1.0, -1.0]

    def _image(self, img: np.ndarray):
        """OpenCV BGR or gray -> rr.Image (RGB), JPEG-compressed when ``jpeg_quality`` is set."""
        im = rr.Image(np.ascontiguousarray(img[..., ::-1]) if img.ndim == 3 else img)
        return im if self.jpeg_quality is None else im.compress(jpeg_quality=self.jpeg_quality)

    def _throttled_at(self, i: int) -> bool:
        return i % self.image_every == 0

    def _throttled(self) -> bool:
        return self._throttled_at(self.frame)

    # ---------------------------------------------------------------------------------------- logging
    def set_frame(self, i: int, t: float) -> None:
        """Set both timelines for what follows: frame index ``i`` and time ``t`` (s)."""
        self.frame = int(i)
        self.rec.set_time("frame", sequence=int(i))
        self.rec.set_time("time", duration=float(t))

    def log_camera(self, image: np.ndarray) -> None:
        """Camera image (BGR or gray, OpenCV order), throttled."""
        if self._throttled():
            self.rec.log("camera", self._image(image))

    def log_bev(self, bev: np.ndarray, mask: np.ndarray | None = None) -> None:
        """BEV image (BGR or gray) and its lane mask (uint8 0/255), throttled."""
        if not self._throttled():
            return
        self.rec.log("bev/image", self._image(bev))
        if mask is not None:
            self.rec.log("bev/mask", rr.SegmentationImage((np.asarray(mask) > 0).astype(np.uint8), opacity=0.5))

    def log_particles(self, particles: np.ndarray, weights: np.ndarray | None = None) -> None:
        """Particle set (M, 3) map frame, coloured by weight."""
        p = np.asarray(particles, float)
        colours = _weight_colours(weights) if weights is not None else None
        self.rec.log("map/particles", rr.Points2D(self.to_view(p[:, :2]), radii=-1.5, colors=colours, draw_order=5.0))

    def _log_pose(self, entity: str, pose: np.ndarray, rgb, history: list[np.ndarray]) -> None:
        history.append(np.asarray(pose[:2], float))
        origin = self.to_view(pose[:2])
        tip = self.to_view(np.asarray(pose[:2]) + 0.8 * np.array([math.cos(pose[2]), math.sin(pose[2])]))
        self.rec.log(f"{entity}/pose", rr.Arrows2D(vectors=[tip - origin], origins=[origin], colors=[rgb],
                                                   radii=-2.0, draw_order=10.0))
        if self._throttled() and len(history) > 1:
            self.rec.log(entity, rr.LineStrips2D([self.to_view(np.array(history))], colors=[rgb], radii=-1.0,
                                                 draw_order=8.0))

    def log_estimate(self, pose: np.ndarray, cov: np.ndarray | None = None) -> None:
        """Estimated pose (x, y, yaw), its 2-sigma position ellipse, and the path so far (throttled)."""
        pose = np.asarray(pose, float)
        self._log_pose("map/estimate", pose, EST_RGB, self._est)
        if cov is not None and np.all(np.isfinite(cov)):
            self.rec.log("map/estimate/ellipse", rr.LineStrips2D(
                [self.to_view(ellipse_outline(pose[:2], np.asarray(cov)[:2, :2]))], colors=[ELLIPSE_RGB],
                radii=-1.0, draw_order=9.0))
            sig = vehicle_sigmas(np.asarray(cov, float)[None], pose[None, 2])[0]
            self.log_sigmas(sig)

    def log_groundtruth(self, pose: np.ndarray) -> None:
        self._log_pose("map/groundtruth", np.asarray(pose, float), GT_RGB, self._gt)

    def log_sigmas(self, sigma_vehicle) -> None:
        """(longitudinal m, lateral m, heading rad) standard deviations as scalars (heading in deg)."""
        for name, v in zip(("longitudinal", "lateral", "heading"), sigma_vehicle):
            self.rec.log(f"sigma/{name}", rr.Scalars([math.degrees(v) if name == "heading" else float(v)]))

    def log_errors(self, est: np.ndarray, gt: np.ndarray) -> np.ndarray:
        """Signed errors in the GT vehicle frame (see :func:`fgloc.metrics.vehicle_frame_errors`)."""
        e = vehicle_frame_errors(np.asarray(est, float)[None], np.asarray(gt, float)[None])[0]
        for name, v in zip(("longitudinal", "lateral", "heading"), e):
            self.rec.log(f"errors/{name}", rr.Scalars([math.degrees(v) if name == "heading" else float(v)]))
        return e

    def log_scalars(self, values: dict[str, float]) -> None:
        for name, v in values.items():
            self.rec.log(f"scalars/{name}", rr.Scalars([float(v)]))

    def log_frame(self, i: int, t: float, image: np.ndarray, loc, est, groundtruth: Trajectory | None = None) -> None:
        """One frame of a :class:`fgloc.localizer.Localizer` run (the call ``localize_recording`` makes).

        ``loc`` the Localizer (its particle filter's ``poses``/``weights`` are read; BEV and lane mask are
        recomputed with its warper and detector on throttled frames only), ``est`` its
        :class:`~fgloc.localizer.PoseEstimate`, ``groundtruth`` interpolated at ``t`` where it covers it.
        """
        bev = mask = None
        if self._throttled_at(i):
            bev = loc.warper.warp(image)
            mask = loc.lanes.mask(bev, loc.warper.valid)
        gt = None
        if groundtruth is not None:
            at, ok = interpolate_poses(groundtruth.t, groundtruth.poses, np.array([t]))
            gt = at[0] if ok[0] else None
        scalars = {}
        if est.pf is not None:
            scalars |= {"pf/n_eff": est.pf.n_eff, "pf/best_score": est.pf.best_score,
                        "pf/multimodal": float(est.pf.multimodal), "pf/updated": float(est.pf.updated),
                        "pf/sigma_longitudinal": est.pf.sigma_vehicle[0], "pf/sigma_lateral": est.pf.sigma_vehicle[1],
                        "pf/sigma_heading_deg": math.degrees(est.pf.sigma_vehicle[2])}
        if est.odometry is not None:
            scalars |= {"vo/n_inliers": est.odometry.n_inliers, "vo/ok": float(est.odometry.ok)}
        pf = getattr(loc, "pf", None)
        self.log_data(i, t, image=image, bev=bev, mask=mask, particles=getattr(pf, "poses", None),
                      weights=getattr(pf, "weights", None), est=est.pose, cov=est.cov, gt=gt, scalars=scalars)

    def log_data(self, i: int, t: float, image: np.ndarray | None = None, bev: np.ndarray | None = None,
                 mask: np.ndarray | None = None, particles: np.ndarray | None = None,
                 weights: np.ndarray | None = None, est: np.ndarray | None = None, cov: np.ndarray | None = None,
                 gt: np.ndarray | None = None, scalars: dict[str, float] | None = None) -> None:
        """Everything known about frame ``i`` at time ``t`` (s) as plain arrays; any may be None."""
        self.set_frame(i, t)
        if image is not None:
            self.log_camera(image)
        if bev is not None:
            self.log_bev(bev, mask)
        if particles is not None:
            self.log_particles(particles, weights)
        if est is not None:
            self.log_estimate(est, cov)
        if gt is not None:
            self.log_groundtruth(gt)
        if est is not None and gt is not None:
            self.log_errors(est, gt)
        if scalars:
            self.log_scalars(scalars)

    def close(self) -> None:
        """Flush and finish the file (or stream)."""
        self.rec.flush()
        self.rec.disconnect()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
