"""VO front ends on the (blurred, grayscale) BEV: keypoints in a reference frame and their positions in
the current frame, in BEV pixels (col, row).

``orb``: ORB keypoints and descriptors; ``gftt`` / ``fast``: GFTT or FAST corners described by ORB's
rBRIEF; all three matched by brute-force Hamming (cross-check or ratio test) against the keyframe.
``lk``: GFTT corners of the keyframe tracked frame by frame by pyramidal Lucas-Kanade (the paper's
suggested speed-up), each frame started from a prediction. The paper's STAR detector lives in opencv-contrib
(``cv2.xfeatures2d``), which is not installed, so it is not offered.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class Features:
    pts: np.ndarray                 # (N, 2) float32 BEV pixels (col, row)
    desc: np.ndarray | None = None  # (N, 32) uint8 for descriptor front ends


_EMPTY = np.zeros((0, 2), np.float32)


class DescriptorFrontend:
    """Keypoints + ORB descriptors, brute-force Hamming matching."""

    def __init__(self, cfg, detector: str):
        self.cfg = cfg
        self.detector = detector
        self.orb = cv2.ORB_create(nfeatures=cfg.max_features, scaleFactor=1.2, nlevels=cfg.orb_levels,
                                  edgeThreshold=cfg.patch_size, patchSize=cfg.patch_size,
                                  fastThreshold=cfg.fast_threshold)
        self.fast = cv2.FastFeatureDetector_create(cfg.fast_threshold, True)
        self.bf = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=cfg.match == "crosscheck")

    def detect(self, img: np.ndarray, mask: np.ndarray) -> Features:
        c = self.cfg
        if self.detector == "orb":
            kps, desc = self.orb.detectAndCompute(img, mask)
        else:
            if self.detector == "gftt":
                corners = cv2.goodFeaturesToTrack(img, c.max_features, c.gftt_quality, c.min_distance_px, mask=mask)
                corners = _EMPTY if corners is None else corners.reshape(-1, 2)
                kps = [cv2.KeyPoint(float(x), float(y), c.patch_size) for x, y in corners]
            else:
                kps = sorted(self.fast.detect(img, mask), key=lambda k: -k.response)[: c.max_features]
                kps = [cv2.KeyPoint(k.pt[0], k.pt[1], c.patch_size) for k in kps]
            kps, desc = self.orb.compute(img, kps) if kps else ((), None)
        if desc is None or len(kps) == 0:
            return Features(_EMPTY, None)
        return Features(np.array([k.pt for k in kps], np.float32), desc)

    def match(self, ref: Features, cur: Features) -> tuple[np.ndarray, np.ndarray]:
        """Indices (into ref, into cur) of matched keypoints."""
        none = np.zeros(0, int), np.zeros(0, int)
        if ref.desc is None or cur.desc is None or len(ref.pts) < 2 or len(cur.pts) < 2:
            return none
        if self.cfg.match == "crosscheck":
            matches = self.bf.match(ref.desc, cur.desc)
        else:
            matches = [m[0] for m in self.bf.knnMatch(ref.desc, cur.desc, k=2)
                       if len(m) == 2 and m[0].distance < self.cfg.ratio * m[1].distance]
        if not matches:
            return none
        return np.array([m.queryIdx for m in matches]), np.array([m.trainIdx for m in matches])


class LKFrontend:
    """GFTT corners of the reference frame tracked into the current frame by pyramidal LK."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03)

    def detect(self, img: np.ndarray, mask: np.ndarray) -> Features:
        c = self.cfg
        corners = cv2.goodFeaturesToTrack(img, c.max_features, c.gftt_quality, c.min_distance_px, mask=mask)
        return Features(_EMPTY if corners is None else corners.reshape(-1, 2).astype(np.float32))

    def track(self, prev_img, img, pts: np.ndarray, mask: np.ndarray, pred: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        """Positions (N, 2) in ``img`` of ``pts`` of ``prev_img`` and which were tracked into ``mask``;
        ``pred`` (N, 2) is the predicted position (the LK start)."""
        if len(pts) == 0:
            return pts, np.zeros(0, bool)
        c = self.cfg
        start = None if pred is None else np.ascontiguousarray(pred, np.float32)
        q, status, _ = cv2.calcOpticalFlowPyrLK(prev_img, img, np.ascontiguousarray(pts, np.float32), start,
                                                winSize=(c.lk_window, c.lk_window), maxLevel=c.lk_levels,
                                                criteria=self.criteria,
                                                flags=0 if start is None else cv2.OPTFLOW_USE_INITIAL_FLOW)
        q = q.reshape(-1, 2)
        ok = status.reshape(-1) == 1
        h, w = mask.shape
        col, row = np.round(q[:, 0]).astype(int), np.round(q[:, 1]).astype(int)
        ok &= (col >= 0) & (col < w) & (row >= 0) & (row < h)
        ok[ok] = mask[row[ok], col[ok]] > 0
        return q, ok


def make_frontend(cfg):
    """The front end named by ``cfg.frontend``."""
    if cfg.frontend == "lk":
        return LKFrontend(cfg)
    if cfg.frontend in ("orb", "gftt", "fast"):
        return DescriptorFrontend(cfg, cfg.frontend)
    if cfg.frontend == "star":
        raise ValueError("odometry.frontend 'star' needs opencv-contrib (cv2.xfeatures2d), which is not installed")
    raise ValueError(f"odometry.frontend: unknown front end {cfg.frontend!r} (orb, gftt, fast, lk)")
