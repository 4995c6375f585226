"""A deliberately imprecise copy of a map, as hand-drawn track maps are: the painted world stays true,
the map handed to the localizer is displaced by a rigid offset plus a smooth warp of a few centimetres.

The displacement field ``D(p)`` (map metres -> metres) moves every map feature from ``p`` to
``p + D(p)``: vector features and routes point by point, rasters by resampling.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..formats.maps import LaneMap, Route, write_map


@dataclass(frozen=True)
class MapPerturbation:
    """D(p) = offset + warp * (sin(k1 . p + phase1), sin(k2 . p + phase2))."""

    offset: tuple[float, float]      # m, rigid shift
    warp: float                      # m, amplitude of the smooth warp, per axis
    wavelength: float                # m, of the warp
    directions: tuple[float, float]  # rad, directions of the two warp waves
    phases: tuple[float, float]      # rad

    @classmethod
    def random(cls, offset_sigma: float, warp: float, rng: np.random.Generator,
               wavelength: float = 60.0) -> MapPerturbation:
        return cls(tuple(rng.normal(0, offset_sigma, 2).tolist()), float(warp), float(wavelength),
                   tuple(rng.uniform(0, np.pi, 2).tolist()), tuple(rng.uniform(0, 2 * np.pi, 2).tolist()))

    def displacement(self, xy) -> np.ndarray:
        """D at map points (..., 2), metres."""
        xy = np.asarray(xy, float)
        out = np.empty_like(xy)
        for i in range(2):
            a = self.directions[i]
            k = 2 * np.pi / self.wavelength
            phase = k * (np.cos(a) * xy[..., 0] + np.sin(a) * xy[..., 1]) + self.phases[i]
            out[..., i] = self.offset[i] + self.warp * np.sin(phase)
        return out

    def apply(self, xy) -> np.ndarray:
        xy = np.asarray(xy, float)
        return xy + self.displacement(xy)

    def to_dict(self, lane_map: LaneMap) -> dict:
        """For recording.yaml: the parameters and the displacement statistics over the map."""
        x0, x1, y0, y1 = lane_map.extent
        gx, gy = np.meshgrid(np.linspace(x0, x1, 60), np.linspace(y0, y1, 40))
        d = np.linalg.norm(self.displacement(np.stack([gx, gy], -1)), axis=-1)
        return {"offset_m": [round(v, 5) for v in self.offset], "warp_m": self.warp,
                "warp_wavelength_m": self.wavelength, "warp_directions_rad": [round(v, 5) for v in self.directions],
                "warp_phases_rad": [round(v, 5) for v in self.phases],
                "displacement_rms_m": round(float(np.sqrt(np.mean(d ** 2))), 5),
                "displacement_max_m": round(float(d.max()), 5),
                "meaning": "map features moved from p to p + D(p); the frames show the true map"}


def _warp_raster(img: np.ndarray, lane_map: LaneMap, pert: MapPerturbation) -> np.ndarray:
    """Resample a map-grid raster so that what was at p is at p + D(p): out(q) = in(q - D(q - D(q)))."""
    h, w = img.shape[:2]
    step = 16  # D is smooth: evaluate on a coarse lattice of texels and interpolate
    cc, rr = np.meshgrid(np.arange(0, w + step, step, dtype=float), np.arange(0, h + step, step, dtype=float))
    q = lane_map.pixel_to_world(np.stack([cc, rr], -1))
    p = q - pert.displacement(q - pert.displacement(q))  # one fixed-point step of the inverse
    shift = (lane_map.world_to_pixel(p) - np.stack([cc, rr], -1)).astype(np.float32)  # texels, small
    # upsample the lattice exactly: output texel (c, r) reads lattice point (c / step, r / step)
    up = np.float32([[1.0 / step, 0, 0], [0, 1.0 / step, 0]])
    mx, my = (cv2.warpAffine(shift[..., i], up, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                             borderMode=cv2.BORDER_REPLICATE) for i in range(2))
    mx += np.arange(w, dtype=np.float32)[None, :]
    my += np.arange(h, dtype=np.float32)[:, None]
    return cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _move_coords(coords, pert: MapPerturbation):
    a = np.asarray(coords, float)
    if a.ndim >= 2 and a.shape[-1] >= 2 and np.issubdtype(a.dtype, np.number):
        b = a.copy()
        b[..., :2] = pert.apply(a[..., :2])
        return np.round(b, 4).tolist()
    return [_move_coords(c, pert) for c in coords]


def perturbed_map(lane_map: LaneMap, pert: MapPerturbation) -> LaneMap:
    """A copy of ``lane_map`` with every feature moved by ``pert``."""
    m = copy.copy(lane_map)
    m.image = _warp_raster(lane_map.image, lane_map, pert)
    if getattr(lane_map, "road", None) is not None:
        m.road = _warp_raster(lane_map.road, lane_map, pert)
    m.features = []
    for f in lane_map.features:
        g = dict(f)
        g["geometry"] = dict(f["geometry"], coordinates=_move_coords(f["geometry"]["coordinates"], pert))
        m.features.append(g)
    m.routes = {n: Route(r.name, pert.apply(r.points), r.closed, dict(r.properties)) for n, r in lane_map.routes.items()}
    return m


def write_perturbed_map(lane_map: LaneMap, folder: str | Path, pert: MapPerturbation) -> Path:
    """Write the perturbed copy as a SPEC map folder; returns the folder."""
    src = lane_map.path
    comment = (f"Imprecise copy of {src} written by fgloc simulate: features moved by a few cm "
               "(see map_perturbation in recording.yaml)")
    return write_map(perturbed_map(lane_map, pert), folder, comment=comment)
