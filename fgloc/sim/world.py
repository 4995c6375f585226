"""The simulated world: one BGR raster of the flat ground (asphalt, grass, worn paint, shadows) on the
map's grid, with a mip-map pyramid for anti-aliased rendering.

The asphalt is multi-scale noise (single texels up to metre-sized patches plus bright aggregate
speckles) drawn once over the whole world, so that corner features lock onto 1-2 cm structure and no
pattern repeats within a lap. Paint comes from the map raster; the road surface from ``LaneMap.road``
when the map has it (else the whole map is asphalt).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..formats.maps import LaneMap
from .conditions import Conditions

MAX_TEXELS = 60e6  # a larger world is rendered at a coarser resolution
ASPHALT_GREY = 62.0  # mean asphalt brightness (8-bit), before exposure
PAINT_GREY = 218.0   # mean paint brightness


@dataclass
class World:
    """Ground raster pyramid. ``levels[L]`` is ``levels[L-1]`` after ``cv2.pyrDown``: its texel ``i``
    is centred on base texel ``2**L * i`` (continuous coordinates, integers at texel centres)."""

    levels: list[np.ndarray]          # BGR uint8, levels[0] at `resolution`
    resolution: float                 # m per base texel
    origin: tuple[float, float]       # map-frame (x0, y0) of the lower-left corner of the raster
    road: np.ndarray                  # (H, W) bool, base level: asphalt

    @property
    def shape(self) -> tuple[int, int]:
        return self.levels[0].shape[:2]

    def texel_from_map(self, level: int = 0) -> np.ndarray:
        """3x3: homogeneous map metres -> continuous (col, row, 1) of ``levels[level]``."""
        r, (x0, y0), h = self.resolution, self.origin, self.shape[0]
        base = np.array([[1 / r, 0, -x0 / r - 0.5], [0, -1 / r, h + y0 / r - 0.5], [0, 0, 1]])
        return np.diag([0.5 ** level, 0.5 ** level, 1.0]) @ base

    def border_colour(self, level: int) -> tuple[float, float, float]:
        """Mean BGR of the raster's outer frame at ``level``: what lies beyond the world's edge."""
        a = self.levels[level]
        frame = np.concatenate([a[0], a[-1], a[:, 0], a[:, -1]]).reshape(-1, 3)
        return tuple(float(v) for v in frame.mean(axis=0))

    def map_to_texel(self, xy: np.ndarray) -> np.ndarray:
        """Map metres (..., 2) -> base-level (col, row)."""
        xy = np.asarray(xy, float)
        A = self.texel_from_map(0)
        return np.stack([A[0, 0] * xy[..., 0] + A[0, 2], A[1, 1] * xy[..., 1] + A[1, 2]], axis=-1)


def build_pyramid(base: np.ndarray, min_size: int = 16) -> list[np.ndarray]:
    levels = [base]
    while min(levels[-1].shape[:2]) >= 2 * min_size and len(levels) < 9:
        levels.append(cv2.pyrDown(levels[-1]))
    return levels


def octave_noise(shape: tuple[int, int], cell: float, rng: np.random.Generator) -> np.ndarray:
    """Zero-mean noise with features about ``cell`` texels across, float32 (std about 1 for white
    noise, about 0.6 for the smooth layers): white noise for ``cell <= 1``, else white noise on a
    coarse lattice upsampled (bicubic up to 20 texels, bilinear beyond, where it is only shading)."""
    h, w = shape
    if cell <= 1:  # uniform, not normal: a third of the cost, and no one can tell at one texel
        return cv2.subtract(rng.random((h, w), dtype=np.float32), 0.5) * np.float32(np.sqrt(12.0))
    coarse = rng.standard_normal((int(np.ceil(h / cell)) + 1, int(np.ceil(w / cell)) + 1), dtype=np.float32)
    interp = cv2.INTER_CUBIC if cell <= 20 else cv2.INTER_LINEAR
    return cv2.resize(coarse, (w, h), interpolation=interp)


def shadow_mask(shape, resolution: float, road: np.ndarray, n: int, darkness: float,
                rng: np.random.Generator) -> np.ndarray | None:
    """(H, W) float32 brightness factor: soft shadows of tree canopies and poles falling across the
    road, ``n`` casters placed at random road positions. Drawn at 0.05 m and upsampled (soft anyway)."""
    if n <= 0 or darkness >= 1.0:
        return None
    h, w = shape
    f = max(1, round(0.05 / resolution))
    sh, sw = int(np.ceil(h / f)), int(np.ceil(w / f))
    small_road = cv2.resize(road.astype(np.uint8), (sw, sh), interpolation=cv2.INTER_NEAREST)
    rows, cols = np.nonzero(small_road)
    if rows.size == 0:
        return None
    occ = np.zeros((sh, sw), np.uint8)
    px = resolution * f  # metres per small pixel
    for i in rng.integers(0, rows.size, n):
        c, r = float(cols[i]), float(rows[i])
        if rng.random() < 0.6:  # canopy: a cluster of ellipses, 2-6 m across
            for _ in range(rng.integers(3, 8)):
                cc = c + rng.normal(0, 1.2 / px)
                rr = r + rng.normal(0, 1.2 / px)
                ax = (int(rng.uniform(0.6, 2.0) / px), int(rng.uniform(0.6, 2.0) / px))
                cv2.ellipse(occ, (int(cc), int(rr)), ax, float(rng.uniform(0, 180)), 0, 360, 255, -1)
        else:  # pole or trunk: a long thin band across the road
            ang = rng.uniform(0, np.pi)
            half = rng.uniform(4.0, 9.0) / px
            d = np.array([np.cos(ang), np.sin(ang)]) * half
            cv2.line(occ, (int(c - d[0]), int(r - d[1])), (int(c + d[0]), int(r + d[1])), 255,
                     max(1, int(rng.uniform(0.15, 0.5) / px)))
    occ = cv2.GaussianBlur(occ.astype(np.float32) / 255.0, (0, 0), 0.25 / px)  # penumbra
    occ = cv2.resize(occ, (w, h), interpolation=cv2.INTER_LINEAR)
    return 1.0 - (1.0 - darkness) * np.clip(occ, 0, 1)


def world_grid(lane_map: LaneMap) -> tuple[float, int]:
    """(world resolution, factor from the map raster: > 0 upsampling, < 0 downsampling): the map's
    resolution halved while it stays >= 0.02 m per texel, or coarsened where the map is too big."""
    res, up = lane_map.resolution, 1
    while res / 2 >= 0.02 - 1e-9 and lane_map.width * lane_map.height * (up * 2) ** 2 <= MAX_TEXELS:
        res, up = res / 2, up * 2
    down = 1
    while lane_map.width * lane_map.height / down ** 2 > MAX_TEXELS:
        down *= 2
    return res * down, up if down == 1 else -down


def build_world(lane_map: LaneMap, cond: Conditions, rng: np.random.Generator,
                route_length_m: float = 0.0) -> World:
    """Texture the map: asphalt where ``lane_map.road`` (or everywhere), grass elsewhere, the map's paint
    worn by ``cond.paint_wear``, and ``cond.shadows_per_100m`` shadows along ``route_length_m``.

    Tens of megatexels: every full-size pass is one OpenCV call (numpy temporaries cost 5-10x more).
    """
    res, f = world_grid(lane_map)
    paint = lane_map.image
    road_src = getattr(lane_map, "road", None)
    road_src = np.full_like(paint, 255) if road_src is None else road_src
    if f > 1:
        size = (lane_map.width * f, lane_map.height * f)
        paint, road_src = (cv2.resize(a, size, interpolation=cv2.INTER_LINEAR) for a in (paint, road_src))
    elif f < 0:  # pad the top and right edges to a multiple of the factor: the origin corner stays put
        pad = ((-lane_map.height % -f, 0), (0, -lane_map.width % -f))
        paint, road_src = np.pad(paint, pad), np.pad(road_src, pad)
        size = (paint.shape[1] // -f, paint.shape[0] // -f)
        paint, road_src = (cv2.resize(a, size, interpolation=cv2.INTER_AREA) for a in (paint, road_src))
    shape = paint.shape
    cm = 0.01 / res  # texels per cm

    # Shared noise layers (cell size in texels): single texels (2 cm at the default resolution), then
    # 4 cm, 6 cm, 30 cm, 1 m, 5 m; each surface mixes them with its own weights (grey levels for
    # asphalt and grass, mask units for the road-edge fray and the paint wear).
    layers = [  # cell,           asphalt, grass, fray, wear
        (1,                      14.0, 20.0, 0.05, 0.3),
        (max(2.0, 4 * cm),        6.0, 10.0, 0.05, 0.0),
        (max(3.0, 6 * cm),        8.0, 13.0, 0.2, 1.0),
        (30 * cm,                 6.5, 10.0, 0.0, 1.0),
        (100 * cm,                6.5, 6.5, 0.0, 0.0),
        (500 * cm,                8.0, 0.0, 0.0, 0.0),
    ]
    lum = grass = fray = wear = None  # zero-mean sums; the mean levels are added when colouring
    for i, (cell, *wgts) in enumerate(layers):
        n = octave_noise(shape, cell, rng)
        if i == 0:
            lum, grass, fray, wear = (cv2.multiply(n, float(w)) for w in wgts)
            # bright aggregate stones: the brightest third of the texels, up to +32 grey levels
            cv2.scaleAdd(cv2.threshold(n - np.float32(0.6), 0.0, 0.0, cv2.THRESH_TOZERO)[1], 28.0, lum, dst=lum)
        else:
            for acc, w in zip((lum, grass, fray, wear), wgts):
                if w:
                    cv2.scaleAdd(n, w, acc, dst=acc)
        del n
    dry = octave_noise(shape, 400 * cm, rng)  # large dry patches of the grass

    # Road edge: the road mask frayed by a few cm of noise where it is not 0 or 1, then sharpened.
    road_a = cv2.GaussianBlur(road_src, (0, 0), 3.0 * cm).astype(np.float32)
    cv2.multiply(fray, cv2.multiply(road_a, cv2.subtract(255.0, road_a), scale=4.0 / 255 ** 2), dst=fray)
    road_a = cv2.addWeighted(road_a, 3.0 / 255, fray, 3.0, -1.0)
    np.clip(road_a, 0, 1, out=road_a)
    del fray

    asphalt = cv2.merge([cv2.convertScaleAbs(lum, alpha=k, beta=ASPHALT_GREY * k) for k in (1.03, 1.0, 0.97)])
    turf = cv2.merge([cv2.convertScaleAbs(cv2.addWeighted(grass, a, dry, b, c))
                      for a, b, c in ((0.45, 0.0, 38.0), (1.0, 6.0, 92.0), (0.6, 10.0, 62.0))])
    del grass, dry
    img = cv2.blendLinear(asphalt, turf, road_a, cv2.subtract(1.0, road_a))
    del asphalt, turf, road_a

    # Paint: the map's alpha times wear (patchy at 6-30 cm, pinholes); the asphalt grain shows through.
    if np.any(paint):
        # keep = 1 - paint_wear * clip(0.5 + 0.5 * wear, 0, 1): faded and patchy, never gone
        keep = cv2.addWeighted(wear, -0.5 * cond.paint_wear, wear, 0.0, 1.0 - 0.5 * cond.paint_wear)
        np.clip(keep, 1.0 - cond.paint_wear, 1.0, out=keep)
        pa = cv2.multiply(paint.astype(np.float32), keep, scale=1.0 / 255)
        np.clip(pa, 0.0, 1.0, out=pa)
        pl = cv2.convertScaleAbs(lum, alpha=0.35, beta=PAINT_GREY)
        img = cv2.blendLinear(img, cv2.merge([pl, pl, pl]), cv2.subtract(1.0, pa), pa)
        del keep, pa, pl
    del lum, wear

    n_shadows = round(cond.shadows_per_100m * route_length_m / 100.0)
    sh = shadow_mask(shape, res, road_src > 127, n_shadows, cond.shadow_darkness, rng)
    if sh is not None:  # blending with black multiplies by the shadow factor
        img = cv2.blendLinear(img, np.zeros_like(img), sh, cv2.subtract(1.0, sh))
    return World(build_pyramid(img), res, lane_map.origin, road_src > 127)
