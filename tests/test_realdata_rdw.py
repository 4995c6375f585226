"""RDW SDC 2024 kart stills (team HeadTriXz/SDC-2024): their stitching and top-down reproduced, the
metric stitched BEV, and our HSV mask against that team's own thresholding."""
from __future__ import annotations

import functools
import math

import cv2
import numpy as np
import pytest
from conftest import data_path

from fgloc.bev import (
    BevStitcher,
    StitchSource,
    horizon_correction,
    lines_intersection,
    rdw_stitcher,
    read_rdw_calibration,
)
from fgloc.lanes import LaneDetector, fit_line

pytestmark = pytest.mark.realdata
SCENES = ["straight", "corner", "crossing", "stopline"]
RAW = (1920, 1080)
# The team's preprocessing (configs/config.defaults.yaml): gamma 0.62 on the side cameras, threshold 180.
GAMMA_LUT = np.array([((i / 255.0) ** (1 / 0.62)) * 255 for i in range(256)]).astype(np.uint8)
WHITE_THRESHOLD = 180


@pytest.fixture(scope="module")
def rdw():
    root = data_path("rdw-sdc2024-kart")
    return root, read_rdw_calibration(root / "calibration" / "latest.npz")


def frames(root, scene, size=RAW, gray=False):
    out = []
    for cam in ("left", "center", "right"):
        img = cv2.imread(str(root / "images" / "unstitched" / scene / f"{cam}.jpg"),
                         cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_COLOR)
        out.append(img if img.shape[1::-1] == size else cv2.resize(img, size, interpolation=cv2.INTER_AREA))
    return out


def team_topdown(d, ims):
    """That team's CalibrationData.transform, re-typed: warp, paste non-zero pixels, warp to top-down."""
    W, H = (int(v) for v in d.stitched_shape)
    canvas = np.zeros((H, W), np.uint8)

    def paste(img, off):
        h, w = img.shape
        ox, oy = int(off[0]), int(off[1])
        top, bottom, left, right = max(oy, 0), min(oy + h, H), max(ox, 0), min(ox + w, W)
        crop = img[top - oy:bottom - oy, left - ox:right - ox]
        canvas[top:bottom, left:right][crop != 0] = crop[crop != 0]

    for i in (0, 2):
        paste(cv2.warpPerspective(ims[i], d.matrices[i], tuple(int(v) for v in d.shapes[i]), flags=cv2.INTER_NEAREST),
              d.offsets[i])
    paste(ims[1], d.offsets[1])
    return cv2.warpPerspective(canvas, d.topdown_matrix, d.output_shape, flags=cv2.INTER_NEAREST)


@pytest.mark.parametrize("scene", SCENES)
def test_one_remap_per_camera_reproduces_the_team_topdown(rdw, scene):
    root, calib = rdw
    ims = frames(root, scene, calib.input_shape, gray=True)
    ref = team_topdown(calib, ims)
    st = rdw_stitcher(calib, interpolation=cv2.INTER_NEAREST)
    mine = st.warp(ims)
    iou = ((ref > 0) & st.valid).sum() / ((ref > 0) | st.valid).sum()
    both = (ref > 0) & st.valid
    assert iou > 0.99  # measured 0.999
    assert np.abs(ref[both].astype(int) - mine[both]).mean() < 2.0  # grey levels; measured 0.54-0.77


@functools.lru_cache(maxsize=1)
def legacy_stitcher() -> BevStitcher:
    """The team's earlier fixed-ratio stitcher (src/lane_assist/preprocessing/stitching.py): 1280x720 frames,
    side cameras warped by corner ratios, every image pasted as a full rectangle (left, right, centre) into a
    3970x1971 canvas -- the one that made images/stitched/*.jpg. Built here at half scale."""
    mw, mh = 1280, 720
    corners = np.float32([[0, 0], [0, mh], [mw, mh], [mw, 0]])
    ratios = {"left": [[0, 1.0055555], [0.36197916, 2.6185186], [1.6765625, 0.7537037], [1.5010417, 0]],
              "right": [[0.18125, 0], [0, 0.74907407], [1.28125, 2.55833333], [1.66770833, 0.99722222]]}
    centres = {"left": (0.27027708, 0.5205), "right": (0.73115027, 0.5145), "center": (0.5049538, 0.1826793)}
    pts = {k: np.float32(np.array(v) * [mw, mh]) for k, v in ratios.items()}
    size = {k: (int(p[:, 0].max()), int(p[:, 1].max())) for k, p in pts.items()} | {"center": (mw, mh)}
    W, H = int(math.ceil(size["left"][0] / 2 / centres["left"][0])), int(math.ceil(mh / 2 / centres["center"][1]))
    s = 0.5
    v, u = np.mgrid[0:mh, 0:mw].astype(float)
    sources = []
    for prio, name in enumerate(["left", "right", "center"]):
        M = cv2.getPerspectiveTransform(corners, pts[name]) if name in pts else np.eye(3)
        w, h = size[name]
        x0, y0 = round(centres[name][0] * W - w / 2), round(centres[name][1] * H - h / 2)
        canvas_from_image = np.diag([s, s, 1.0]) @ np.array([[1.0, 0, x0], [0, 1, y0], [0, 0, 1]]) @ M
        q = np.stack([u, v, np.ones_like(u)], -1) @ M.T
        inside = (q[..., 0] / q[..., 2] >= 0) & (q[..., 0] / q[..., 2] < w) & (q[..., 1] / q[..., 2] >= 0) & (
            q[..., 1] / q[..., 2] < h)
        sources.append(StitchSource(name, np.linalg.inv(canvas_from_image), (mw, mh), None, inside, prio))
    return BevStitcher(sources, (int(H * s), int(W * s)))


@pytest.mark.parametrize("scene", ["straight", "corner", "crossing"])
def test_legacy_stitcher_reproduces_the_stitched_jpgs(rdw, scene):
    root, _ = rdw
    st = legacy_stitcher()
    left, center, right = frames(root, scene, (1280, 720))
    mine = st.warp([cv2.LUT(left, GAMMA_LUT), cv2.LUT(right, GAMMA_LUT), center])
    ref = cv2.imread(str(root / "images" / "stitched" / f"{scene}.jpg"))
    ref = cv2.resize(ref, st.out_shape[::-1], interpolation=cv2.INTER_AREA)
    both = cv2.erode(((ref.max(axis=2) > 10) & st.valid).astype(np.uint8), np.ones((25, 25), np.uint8)) > 0
    blur = lambda a: cv2.GaussianBlur(cv2.cvtColor(a, cv2.COLOR_BGR2GRAY).astype(np.float32), (0, 0), 4)  # noqa: E731
    assert both.mean() > 0.3
    assert np.abs(blur(ref) - blur(mine))[both].mean() < 2.0  # grey levels; measured 0.64-0.72
    # (stopline.jpg was made from other frames than unstitched/stopline: its centre differs by 13 levels)


def _centre_lines(bev_mask, owner, ref_idx=1):
    """Left/right line fits col = a*row + b over the paint the centre camera sees: [(a, b, rms px)],
    within +-3 m of the axis (the lane lines, not the kerbs)."""
    w = bev_mask.shape[1]
    return [fit_line(bev_mask, cols, owner == ref_idx) for cols in [(w // 4, w // 2), (w // 2, 3 * w // 4)]]


def _angle_deg(lines) -> float:
    return math.degrees(math.atan(lines[0][0]) - math.atan(lines[1][0]))


def test_straight_scene_lines_in_the_metric_bev(rdw):
    root, calib = rdw
    grid = calib.default_grid(resolution=0.03)  # x 0-12 m, y +-6 m: 400 x 400 px
    st = rdw_stitcher(calib, grid, image_size=RAW)
    ims = frames(root, "straight")
    lines = _centre_lines(LaneDetector().mask(st.warp(ims), st.valid, regions=st.owner), st.owner)
    assert max(r for *_, r in lines) < 1.5  # straight: RMS about a line, BEV px of 3 cm; measured 0.78, 0.22
    # NOT parallel: through the team's latest.npz the lines converge towards the kart by 10.5 deg (lane
    # 4.9 m wide at 9 m ahead, 3.7 m at 3 m): that calibration's horizon does not fit these stills (all
    # four .npz of the team do the same; the stopline stills give 3.1 deg).
    assert 8.0 < _angle_deg(lines) < 13.0
    # Horizon correction from the two lines: parallel, straight, constant width; the reference row keeps
    # its scale. (Only the centre camera's part is corrected: the side cameras' lines stay offset.)
    ref = grid.vehicle_to_pixel(np.array([0.0, 0.0]))
    fix = horizon_correction(lines_intersection(lines[0][:2], lines[1][:2]), ref)
    st2 = rdw_stitcher(calib, grid, image_size=RAW, correction=fix)
    lines2 = _centre_lines(LaneDetector().mask(st2.warp(ims), st2.valid, regions=st2.owner), st2.owner)
    assert abs(_angle_deg(lines2)) < 1.0  # measured 0.04 deg
    assert max(r for *_, r in lines2) < 1.5
    (a_l, b_l, _), (a_r, b_r, _) = lines2
    width = [((a_r - a_l) * row + b_r - b_l) * grid.resolution for row in (100, 300)]
    assert abs(width[0] - width[1]) < 0.1 and 2.8 < width[0] < 3.6  # m; measured 3.2 at 9 m and 3 m ahead


@pytest.mark.parametrize("scene", SCENES)
def test_hsv_mask_agrees_with_the_team_threshold(rdw, scene):
    """Their masks (images/topdown) show other places of the track, so the comparable mask is their
    method re-run on these stills: gamma 0.62 on the side cameras, top-down, grey > 180."""
    root, calib = rdw
    small = frames(root, scene, calib.input_shape, gray=True)
    small = [cv2.LUT(small[0], GAMMA_LUT), small[1], cv2.LUT(small[2], GAMMA_LUT)]
    team_st = rdw_stitcher(calib, interpolation=cv2.INTER_NEAREST)
    team = team_st.warp(small) > WHITE_THRESHOLD
    ours_st = rdw_stitcher(calib, image_size=RAW)  # same top-down raster, from the full-size colour frames
    ours = LaneDetector().mask(ours_st.warp(frames(root, scene)), ours_st.valid, regions=ours_st.owner) > 0
    k = np.ones((3, 3), np.uint8)
    precision = (ours & cv2.dilate(team.astype(np.uint8), k).astype(bool)).sum() / ours.sum()
    recall = (team & cv2.dilate(ours.astype(np.uint8), k).astype(bool)).sum() / team.sum()
    iou = (ours & team).sum() / (ours | team).sum()
    # within 1 px (4.8 cm); measured precision 0.998-1.000, recall 0.886-0.983 (crossing lowest: the
    # zebra lifts the side cameras' road brightness), exact-pixel IoU 0.79-0.85
    assert precision > 0.97 and recall > 0.85
    assert iou > 0.7
