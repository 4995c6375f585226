"""Lane-paint masks in BEV pixels: ROI, Gaussian blur, shading removal, HSV thresholds, optional morphology.

Each preset is a table of named colours, each colour a list of inclusive OpenCV-HSV boxes
``[h_lo, h_hi, s_lo, s_hi, v_lo, v_hi]`` (h 0-179). In adaptive mode (the default) every box's lower
value bound is scaled by ``road_v / reference_road_v``, where ``road_v`` is a robust percentile of the
frame's brightness over the ROI (the road, since paint covers a small share of it): a darker or
brighter exposure moves the threshold with it instead of emptying or flooding the mask. Two limits:
boxes defined by brightness alone (``s_lo = 0``) stay ``adaptive_noise_k`` road-noise deviations above
``road_v`` (sensor grain does not shrink with the exposure), and no bound asks for more than half the
contrast between ``road_v`` and 255 (bright frames: paint saturates). Shadows are uneven exposure
within one frame: before thresholding, the brightness is divided by the local bare-road brightness (the
grey opening over a window wider than any paint) relative to the sunlit road, so that paint in a shadow
keeps the contrast it has in sun.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .config import LaneConfig


@dataclass(frozen=True)
class Preset:
    ranges: dict[str, list[list[int]]]   # colour -> HSV boxes
    reference_road_v: float              # road brightness the v bounds were tuned for, 0-255


PRESETS: dict[str, Preset] = {
    # White paint on black asphalt (RDW track): bright and unsaturated.
    "white": Preset({"white": [[0, 179, 0, 60, 195, 255]]}, 140.0),  # tuned on the RDW stills
    # Duckietown: white border, yellow dashed centre, red stop lines on dark grey tiles.
    "duckietown": Preset({"white": [[0, 179, 0, 70, 150, 255]],
                          "yellow": [[15, 40, 90, 255, 110, 255]],
                          "red": [[0, 8, 100, 255, 70, 255], [165, 179, 100, 255, 70, 255]]}, 75.0),
    # Brightness only: grayscale cameras (saturation is ignored).
    "gray": Preset({"paint": [[0, 179, 0, 255, 170, 255]]}, 100.0),
}


def _boxes_checked(ranges: dict[str, list[list[int]]]) -> dict[str, list[np.ndarray]]:
    out = {}
    for name, boxes in ranges.items():
        arr = []
        for b in boxes:
            if len(b) != 6:
                raise ValueError(f"lanes.hsv_ranges.{name}: each box is [h_lo, h_hi, s_lo, s_hi, v_lo, v_hi], got {b}")
            arr.append(np.asarray(b, float))
        out[name] = arr
    return out


class LaneDetector:
    """``mask(bev, valid)`` -> uint8 0/255 paint mask; ``masks(bev, valid)`` -> one mask per colour."""

    def __init__(self, cfg: LaneConfig | None = None):
        self.cfg = cfg = cfg or LaneConfig()
        if cfg.preset == "custom" and cfg.hsv_ranges is None:
            raise ValueError("lanes.preset is 'custom' but lanes.hsv_ranges is not set")
        preset = PRESETS.get(cfg.preset)
        ranges = cfg.hsv_ranges if cfg.hsv_ranges is not None else preset.ranges
        top, bottom, left, right = cfg.roi
        if not (0 <= top < bottom <= 1 and 0 <= left < right <= 1):
            raise ValueError(f"lanes.roi must be fractions top < bottom, left < right in [0, 1], got {cfg.roi}")
        self.boxes = _boxes_checked(ranges)
        self.colours = list(cfg.colours) if cfg.colours is not None else list(self.boxes)
        unknown = set(self.colours) - set(self.boxes)
        if unknown:
            raise ValueError(f"lanes.colours: {sorted(unknown)} not in the HSV table {sorted(self.boxes)}")
        self.reference_v = cfg.reference_road_v or (preset.reference_road_v if preset else 100.0)
        self._roi_cache: tuple | None = None
        self.last_gains: dict[int, float] = {}
        def k(n):
            return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (n, n)) if n > 0 else None
        self._open, self._close = k(cfg.open_px), k(cfg.close_px)

    def _roi(self, shape: tuple[int, int], valid: np.ndarray | None) -> np.ndarray:
        """uint8 0/1 mask of BEV pixels examined: the configured ROI box inside the eroded valid region."""
        if self._roi_cache is not None and self._roi_cache[0] is valid and self._roi_cache[1].shape == shape:
            return self._roi_cache[1]  # the same valid array (e.g. BevWarper.valid) as last frame
        h, w = shape
        top, bottom, left, right = self.cfg.roi
        roi = np.zeros(shape, np.uint8)
        roi[round(top * h):round(bottom * h), round(left * w):round(right * w)] = 1
        if valid is not None:
            v = valid.astype(np.uint8)
            if self.cfg.valid_erode_px > 0:
                n = 2 * self.cfg.valid_erode_px + 1
                v = cv2.erode(v, np.ones((n, n), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0)
            roi &= v
        self._roi_cache = (valid, roi)
        return roi

    def road_value(self, v: np.ndarray, roi: np.ndarray) -> tuple[float, float] | None:
        """Robust road brightness over the ROI: (``adaptive_percentile`` of the value channel, its spread
        as a standard deviation from the inter-quartile range); None with fewer than 50 pixels."""
        hist = cv2.calcHist([v], [0], roi, [256], [0, 256]).ravel()
        n = hist.sum()
        if n < 50:
            return None
        cum = np.cumsum(hist)
        q1, level, q3 = np.searchsorted(cum, n * np.array([0.25, self.cfg.adaptive_percentile / 100.0, 0.75]))
        return float(level), float(q3 - q1) / 1.349

    def _hsv(self, bev: np.ndarray) -> np.ndarray:
        img = bev
        if self.cfg.blur_sigma_px > 0:
            k = 2 * int(1.5 * self.cfg.blur_sigma_px) + 1  # +-1.5 sigma: 3x3 at sigma 1 (OpenCV's default: 7x7)
            img = cv2.GaussianBlur(img, (k, k), self.cfg.blur_sigma_px)
        if img.ndim == 2 or img.shape[2] == 1:
            gray = img.reshape(img.shape[:2])
            z = np.zeros_like(gray)
            return cv2.merge([z, z, gray])  # grayscale: hue = saturation = 0, value = brightness
        return cv2.cvtColor(img, cv2.COLOR_BGR2HSV)

    def _deshade(self, v: np.ndarray, roi: np.ndarray) -> np.ndarray:
        """Brightness with the illumination divided out: v x reference / local background. The background
        is a grey opening of the block means (blocks of a fifth of ``shading_window_px``, a 5x5-block
        window): bright things narrower than the window (lines, zebra stripes with their gaps) vanish
        from it, while a shadow keeps its extent (no halo of false paint in the sun beside it); the reference is that background's 90th percentile over the ROI (the
        sunlit road, even when a shadow covers most of the view), to which a shadow is lifted. Saturation does not change with shading."""
        stats = self.road_value(v, roi)
        if stats is None or stats[0] < 8:  # a black road (synthetic, or no exposure): nothing to divide out
            return v
        h, w = v.shape
        f = max(1, round(self.cfg.shading_window_px / 5))
        filled = v.copy()
        filled[roi == 0] = int(stats[0])  # camera-unseen black must not count as a shadow
        blocks = cv2.resize(filled, (max(1, w // f), max(1, h // f)), interpolation=cv2.INTER_AREA)
        local = cv2.morphologyEx(blocks, cv2.MORPH_OPEN, np.ones((5, 5), np.uint8), borderType=cv2.BORDER_REPLICATE)
        small_roi = cv2.resize(roi, (local.shape[1], local.shape[0]), interpolation=cv2.INTER_NEAREST)
        vals = np.sort(local[small_roi > 0] if small_roi.any() else local.ravel())
        ref = float(vals[int(0.9 * (len(vals) - 1))])  # the sunlit road: 90th percentile
        gain = np.clip(ref / np.maximum(local, 1.0), 0.25, 4.0).astype(np.float32)  # not black holes
        return cv2.multiply(v, cv2.resize(gain, (w, h), interpolation=cv2.INTER_LINEAR), dtype=cv2.CV_8U)

    def _thresholds(self, v: np.ndarray, roi: np.ndarray) -> tuple[float, float, float]:
        """(gain, cap, floor) for the value bounds of one region: ``gain`` scales a lower bound, which then
        stays within [floor, cap] (the cap wins)."""
        if not self.cfg.adaptive:
            return 1.0, 254.0, 0.0
        stats = self.road_value(v, roi)
        if stats is None:
            return 1.0, 254.0, 0.0
        road, spread = stats
        lo, hi = self.cfg.adaptive_gain
        gain = float(np.clip(road / self.reference_v, lo, hi))
        # dark frames: sensor noise does not shrink with the exposure, keep the threshold above the grain
        floor = road + self.cfg.adaptive_noise_k * spread
        # bright frames: paint saturates at 255, so never ask for more than half its contrast over the road
        return gain, 0.5 * (road + 255.0), floor

    def masks(self, bev: np.ndarray, valid: np.ndarray | None = None, colours: list[str] | None = None,
              regions: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """uint8 0/255 mask per colour (default: every colour of the table) in BEV pixels, restricted to the
        ROI and the valid region.

        ``regions``: optional (H, W) int labels (e.g. ``BevStitcher.owner``; < 0 = none) whose brightness
        is adapted separately -- cameras of a rig expose differently. ``self.last_gains`` maps each label
        (-1 without ``regions``) to the threshold scale used.
        """
        if bev.dtype != np.uint8:
            raise ValueError(f"LaneDetector expects an 8-bit BEV image, got {bev.dtype}")
        for what, arr in (("valid mask", valid), ("regions", regions)):
            if arr is not None and arr.shape != bev.shape[:2]:
                raise ValueError(f"{what} shape {arr.shape} differs from the BEV's {bev.shape[:2]}")
        hsv = self._hsv(bev)
        roi = self._roi(bev.shape[:2], valid)
        if self.cfg.shading_window_px > 0:
            hsv[..., 2] = self._deshade(np.ascontiguousarray(hsv[..., 2]), roi)
        v = np.ascontiguousarray(hsv[..., 2])
        if regions is None:
            parts = [(-1, roi)]
        else:
            parts = [(int(k), roi & (regions == k).astype(np.uint8)) for k in np.unique(regions) if k >= 0]
        thresholds = [(k, part) + self._thresholds(v, part) for k, part in parts]
        self.last_gains = {k: g for k, _, g, _, _ in thresholds}
        out = {}
        for name in colours or self.boxes:
            m = np.zeros(bev.shape[:2], np.uint8)
            for _, part, gain, cap, floor in thresholds:
                for b in self.boxes[name]:
                    v_lo = b[4] * gain
                    if b[2] == 0:  # a brightness-only box (any saturation): keep it above the grain
                        v_lo = max(v_lo, floor)
                    v_lo = min(v_lo, cap) if b[4] > 0 else 0.0
                    r = cv2.inRange(hsv, np.array([b[0], b[2], v_lo]), np.array([b[1], b[3], b[5]]))
                    cv2.bitwise_or(m, r, dst=m, mask=part)
            if self._open is not None:
                m = cv2.morphologyEx(m, cv2.MORPH_OPEN, self._open)
            if self._close is not None:
                m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, self._close)
            out[name] = m
        return out

    def mask(self, bev: np.ndarray, valid: np.ndarray | None = None, regions: np.ndarray | None = None) -> np.ndarray:
        """uint8 (H, W) 0/255: paint of any of ``colours`` in the BEV, 0 outside the ROI / valid region
        (``regions``: see :meth:`masks`)."""
        return union(self.masks(bev, valid, self.colours, regions), self.colours)

    def class_masks(self, bev: np.ndarray, valid: np.ndarray | None, classes: list[list[str]]
                    ) -> tuple[np.ndarray, list[np.ndarray]]:
        """(:meth:`mask`, one mask per class of colours), from one pass over the colours."""
        unknown = sorted({c for cl in classes for c in cl} - set(self.colours))
        if unknown:
            raise ValueError(f"paint classes name colours {unknown} the lane preset does not have ({self.colours})")
        per = self.masks(bev, valid, self.colours)
        return union(per, self.colours), [union(per, cl) for cl in classes]


def union(masks: dict[str, np.ndarray], colours: list[str]) -> np.ndarray:
    """The 0/255 masks of ``colours`` OR-ed into one."""
    out = masks[colours[0]]
    for c in colours[1:]:
        out = cv2.bitwise_or(out, masks[c])
    return out


def fit_line(mask: np.ndarray, cols: tuple[int, int], where: np.ndarray | None = None,
             min_rows: int = 10) -> tuple[float, float, float]:
    """Fit ``col = a * row + b`` to one painted line: the paint centre of every row within columns
    ``cols`` = [lo, hi) (and ``where``, a bool mask, if given). Returns (a, b, RMS px of the centres about
    the line); ValueError when fewer than ``min_rows`` rows hold paint."""
    lo, hi = cols
    sub = mask[:, lo:hi] > 0
    if where is not None:
        sub &= where[:, lo:hi]
    counts = sub.sum(axis=1)
    rows = np.nonzero(counts)[0]
    if len(rows) < min_rows:
        raise ValueError(f"only {len(rows)} rows hold paint in columns {lo}-{hi} (need {min_rows})")
    centres = (sub[rows] * np.arange(lo, hi)).sum(axis=1) / counts[rows]
    a, b = np.polyfit(rows, centres, 1)
    return float(a), float(b), float(np.sqrt(np.mean((centres - (a * rows + b)) ** 2)))
