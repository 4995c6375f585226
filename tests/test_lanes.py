"""Lane masks: synthetic BEVs with known paint, exposure changes, presets; real Duckietown frames."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import data_path

from fgloc.config import LaneConfig
from fgloc.lanes import LaneDetector, fit_line


def _asphalt(seed: int = 0, v: float = 105.0) -> np.ndarray:
    """300x300 BGR asphalt with grain, a 10 px white line at cols 140-149 and a 6 px line at cols 40-45."""
    rng = np.random.default_rng(seed)
    img = np.clip(rng.normal(v, 12, (300, 300)), 0, 255)
    img[:, 140:150] = 235
    img[:, 40:46] = 225
    return np.repeat(img[..., None], 3, axis=2).astype(np.uint8)


def _truth() -> np.ndarray:
    t = np.zeros((300, 300), bool)
    t[:, 140:150] = True
    t[:, 40:46] = True
    return t


def _iou(mask: np.ndarray, truth: np.ndarray) -> float:
    m = mask > 0
    return (m & truth).sum() / max((m | truth).sum(), 1)


def test_white_preset_finds_the_lines():
    mask = LaneDetector(LaneConfig()).mask(_asphalt())
    assert mask.dtype == np.uint8 and set(np.unique(mask)) <= {0, 255}
    assert _iou(mask, _truth()) > 0.9  # measured 1.00


@pytest.mark.parametrize("exposure", [0.5, 0.7, 1.3])
def test_adaptive_threshold_survives_exposure_changes(exposure):
    img = np.clip(_asphalt().astype(float) * exposure, 0, 255).astype(np.uint8)
    adaptive = LaneDetector(LaneConfig(adaptive=True)).mask(img)
    assert _iou(adaptive, _truth()) > 0.85
    if exposure == 0.5:  # a fixed threshold loses every line when the frame is half as bright
        fixed = LaneDetector(LaneConfig(adaptive=False)).mask(img)
        assert (fixed > 0).sum() == 0


def test_per_region_adaptation_for_cameras_exposed_differently():
    img = _asphalt().astype(float)
    img[:, :100] *= 0.5  # one camera of a rig half as bright (line at 40-45 and its road)
    img[:, 100:] *= 1.4
    img = np.clip(img, 0, 255).astype(np.uint8)
    regions = np.zeros((300, 300), np.int8)
    regions[:, 100:] = 1
    det = LaneDetector(LaneConfig(shading_window_px=0))  # per-region exposure alone, no shading removal
    one = det.mask(img)
    assert (one[:, :100] > 0).sum() == 0  # a single threshold for both loses the dark camera's line
    both = det.mask(img, regions=regions)
    assert _iou(both, _truth()) > 0.85
    assert det.last_gains[0] < 0.5 and det.last_gains[1] > 1.0


@pytest.mark.parametrize("shade", [0.45, 0.6])
def test_shadow_keeps_its_paint(shade):
    """A shadow across the lower half (a tree, a bridge): the global threshold loses the paint in it,
    dividing out the local illumination keeps it, without false paint at the shadow's edge."""
    img = _asphalt().astype(float)
    img[150:] *= shade
    img = img.astype(np.uint8)
    plain = LaneDetector(LaneConfig(shading_window_px=0)).mask(img)
    assert (plain[160:] > 0).mean() < 0.02  # the shadowed lines are (almost) gone
    mask = LaneDetector(LaneConfig(shading_window_px=60)).mask(img)
    assert _iou(mask, _truth()) > 0.85
    off_paint = (mask > 0) & ~_truth()  # grain specks, most at the hard shadow edge (measured 1.4-2.2 %)
    assert off_paint.sum() < 0.03 * _truth().sum()


def test_valid_region_and_roi_are_respected():
    valid = np.zeros((300, 300), bool)
    valid[:, 100:] = True
    det = LaneDetector(LaneConfig(roi=(0.5, 1.0, 0.0, 1.0), valid_erode_px=0))
    mask = det.mask(_asphalt(), valid)
    assert (mask[:, :100] > 0).sum() == 0  # the 40-45 line is outside the valid region
    assert (mask[:150] > 0).sum() == 0  # top half outside the ROI
    assert _iou(mask[150:, 100:], _truth()[150:, 100:]) > 0.9


def test_opening_removes_specks():
    img = _asphalt()
    rng = np.random.default_rng(3)
    r, c = rng.integers(0, 300, 200), rng.integers(60, 130, 200)
    img[r, c] = 255  # isolated bright pixels between the lines
    raw = LaneDetector(LaneConfig(blur_sigma_px=0)).mask(img)
    opened = LaneDetector(LaneConfig(blur_sigma_px=0, open_px=3)).mask(img)
    assert (raw[:, 60:130] > 0).sum() >= 150
    assert (opened[:, 60:130] > 0).sum() == 0
    assert _iou(opened, _truth()) > 0.9


def test_duckietown_preset_separates_the_colours():
    img = np.full((200, 200, 3), 70, np.uint8)  # dark grey tile
    img[:, 20:30] = (240, 240, 240)  # white tape (BGR)
    img[:, 100:106] = (20, 200, 230)  # yellow tape
    img[150:160, :] = (40, 30, 200)  # red stop line
    det = LaneDetector(LaneConfig(preset="duckietown", blur_sigma_px=0))
    masks = det.masks(img)
    assert set(masks) == {"white", "yellow", "red"}
    def cols(m):
        return np.unique(np.nonzero(m[:140])[1])
    assert cols(masks["white"]).tolist() == list(range(20, 30))
    assert cols(masks["yellow"]).tolist() == list(range(100, 106))
    assert np.unique(np.nonzero(masks["red"])[0]).tolist() == list(range(150, 160))
    union = det.mask(img)
    assert (union > 0).sum() == sum((m > 0).sum() for m in masks.values())  # the red line covers the crossings


def test_gray_preset_on_a_grayscale_bev():
    gray = _asphalt()[..., 0]
    mask = LaneDetector(LaneConfig(preset="gray")).mask(gray)
    assert mask.shape == gray.shape
    assert _iou(mask, _truth()) > 0.9


def test_custom_preset_needs_ranges_and_checks_them():
    with pytest.raises(ValueError, match="hsv_ranges is not set"):
        LaneDetector(LaneConfig(preset="custom"))
    with pytest.raises(ValueError, match=r"hsv_ranges.blue: each box"):
        LaneDetector(LaneConfig(preset="custom", hsv_ranges={"blue": [[100, 130, 80, 255]]}))
    with pytest.raises(ValueError, match="lanes.roi must be fractions"):
        LaneDetector(LaneConfig(roi=(0.6, 0.4, 0.0, 1.0)))
    with pytest.raises(ValueError, match="not in the HSV table"):
        LaneDetector(LaneConfig(preset="white", colours=["yellow"]))
    det = LaneDetector(LaneConfig(preset="custom", hsv_ranges={"blue": [[100, 130, 80, 255, 50, 255]]},
                                   adaptive=False, blur_sigma_px=0))
    img = np.zeros((50, 50, 3), np.uint8)
    img[:, 10:20] = (200, 50, 0)  # blue in BGR
    assert np.unique(np.nonzero(det.mask(img))[1]).tolist() == list(range(10, 20))


def test_bad_input_is_refused_with_a_message():
    det = LaneDetector()
    with pytest.raises(ValueError, match="8-bit"):
        det.mask(np.zeros((10, 10), np.float32))
    with pytest.raises(ValueError, match="valid mask shape"):
        det.mask(np.zeros((10, 10), np.uint8), np.ones((5, 5), bool))


def test_fit_line_finds_slope_offset_and_scatter():
    mask = np.zeros((200, 100), np.uint8)
    rows = np.arange(200)
    cols = np.round(20 + 0.1 * rows).astype(int)
    mask[rows, cols] = 255
    mask[rows, cols + 1] = 255  # 2 px wide: centre at col + 0.5
    a, b, rms = fit_line(mask, (0, 60))
    assert abs(a - 0.1) < 0.005 and abs(b - 20.5) < 0.3 and rms < 0.35  # rounding only
    where = np.zeros_like(mask, bool)
    where[:5] = True
    with pytest.raises(ValueError, match="only 5 rows hold paint in columns 0-60"):
        fit_line(mask, (0, 60), where)


# Real Duckietown frames through the recording's camera.yaml; BEV x 0.12-0.72 m, y +-0.3 m at 2 mm/px
# (col 0 = 0.3 m left). Expected columns were read off BEV and mask PNGs checked by eye: the yellow
# dashed centre line left of the robot, the white solid border on its right (rows 150-300 = near half).
DUCKIE_EXPECT = {  # frame: (yellow median col, white median col right of centre)
    0: (110, 229),
    200: (100, 222),
}


@pytest.mark.realdata
@pytest.mark.parametrize("frame", sorted(DUCKIE_EXPECT))
def test_duckietown_tape_positions(frame):
    from fgloc.bev import BevGrid, BevWarper
    from fgloc.formats.recording import read_recording

    rec = read_recording(data_path("duckietown-autobot04"))
    grid = BevGrid(0.12, 0.72, 0.3, 0.002)
    warper = BevWarper(rec.camera, grid)
    masks = LaneDetector(LaneConfig(preset="duckietown")).masks(warper.warp(rec.source.read(frame)), warper.valid)
    near = slice(150, 300)
    _, ycols = np.nonzero(masks["yellow"][near])
    _, wcols = np.nonzero(masks["white"][near])
    wcols = wcols[wcols > 150]
    want_y, want_w = DUCKIE_EXPECT[frame]
    assert len(ycols) > 500 and len(wcols) > 2000
    assert abs(np.median(ycols) - want_y) <= 10  # 10 px = 2 cm
    assert abs(np.median(wcols) - want_w) <= 10
    # lane between the tape centres: 0.21 m lane + half tapes = 0.246 m nominal; approximate camera
    width_m = (np.median(wcols) - np.median(ycols)) * grid.resolution
    assert 0.2 < width_m < 0.32


@pytest.mark.realdata
def test_duckietown_stop_line():
    from fgloc.bev import BevGrid, BevWarper
    from fgloc.formats.recording import read_recording

    rec = read_recording(data_path("duckietown-autobot04"))
    warper = BevWarper(rec.camera, BevGrid(0.12, 0.72, 0.3, 0.002))
    red = LaneDetector(LaneConfig(preset="duckietown")).masks(warper.warp(rec.source.read(400)), warper.valid)["red"]
    rows, cols = np.nonzero(red)
    assert len(rows) > 500  # measured 970
    assert abs(np.median(rows) - 130) <= 10 and abs(np.median(cols) - 70) <= 15  # ahead-left, 0.44 m ahead


@pytest.fixture(scope="module")
def sim_recording(tmp_path_factory):
    sim = pytest.importorskip("fgloc.sim")
    from conftest import REPO

    out = tmp_path_factory.mktemp("sim") / "rec"
    return sim.simulate(REPO / "maps" / "rdw-practice", out, conditions="realistic", seed=0, fps=10.0,
                        max_frames=9, progress=False), REPO / "maps" / "rdw-practice"


@pytest.mark.parametrize("frame", [4, 8])
def test_simulated_frames_mask_matches_the_map_at_ground_truth(sim_recording, frame):
    """The default BEV + white preset on simulated kart frames ('realistic': grain, exposure, blur)
    against the map's paint seen from the ground-truth pose, within 2 px (4 cm)."""
    import cv2

    from fgloc.bev import BevGrid, BevWarper
    from fgloc.config import BevConfig
    from fgloc.formats.maps import read_map
    from fgloc.formats.recording import read_recording
    from fgloc.geometry import transform_points

    folder, map_dir = sim_recording
    rec, lane_map = read_recording(folder), read_map(map_dir)
    grid = BevGrid.from_config(BevConfig())
    warper = BevWarper(rec.camera, grid)
    mask = LaneDetector(LaneConfig()).mask(warper.warp(rec.source.read(frame)), warper.valid) > 0
    cr = np.rint(lane_map.world_to_pixel(transform_points(rec.groundtruth.poses[frame],
                                                          grid.vehicle_points().reshape(-1, 2)))).astype(int)
    h, w = lane_map.image.shape
    inside = (cr[:, 0] >= 0) & (cr[:, 0] < w) & (cr[:, 1] >= 0) & (cr[:, 1] < h)
    truth = np.zeros(len(cr), bool)
    truth[inside] = lane_map.image[cr[inside, 1], cr[inside, 0]] > 127
    truth = truth.reshape(grid.shape) & warper.valid
    k = np.ones((5, 5), np.uint8)
    precision = (mask & cv2.dilate(truth.astype(np.uint8), k).astype(bool)).sum() / mask.sum()
    recall = (truth & cv2.dilate(mask.astype(np.uint8), k).astype(bool)).sum() / truth.sum()
    assert truth.sum() > 1000
    assert precision > 0.95 and recall > 0.88  # measured 0.985 / 0.924 (frame 4), 0.999 / 0.995 (frame 8)
