"""eval/paint_colours.py: colour-box shares on known hue values, and on the Duckietown run (map paint
classes seen from the watchtower GT) the red stop lines' hue rising with distance, where the floor beside the
paint has more of that orange than the tape (skipped without the data)."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import REPO, data_path, load_script

from fgloc.config import LaneConfig, load_config
from fgloc.formats.camera import read_camera
from fgloc.formats.recording import read_recording
from fgloc.lanes import LaneDetector


def _pc():
    return load_script(REPO / "eval" / "paint_colours.py")


def test_shares_count_each_colour_box_by_hue_and_saturation():
    det = LaneDetector(LaneConfig(preset="duckietown"))   # red 0-8 and 165-179, yellow 15-40 (S >= 100 / 90)
    rows = np.array([[4, 200, 150, 0], [175, 200, 150, 0], [25, 200, 150, 0], [12, 200, 150, 0], [25, 50, 150, 0]])
    sh = _pc().shares(det, rows)
    assert sh["red"] == pytest.approx(2 / 5) and sh["yellow"] == pytest.approx(1 / 5)
    assert sh["white"] == pytest.approx(1 / 5)    # the unsaturated one (white takes S <= 70 at any hue)


def test_duckietown_red_paint_turns_orange_with_distance():
    rec = read_recording(data_path("duckietown-autobot04"))
    cfg = load_config(REPO / "configs" / "duckietown.yaml")
    camera = read_camera(REPO / "configs" / "cameras" / "duckietown-autobot04-rigid.yaml")
    data = _pc().collect(rec, cfg, rec.groundtruth, every=10, camera=camera)
    assert set(data) >= {2, 3}                      # yellow and red paint seen
    rows = cfg.bev.x_max - cfg.bev.x_min            # BEV rows: far (0) to near
    n_rows = round(rows / cfg.bev.resolution)
    red, yellow = data[3], data[2]
    hue = np.where(red[:, 0] >= 150, red[:, 0] - 180, red[:, 0])
    far, near = hue[red[:, 3] < n_rows // 4], hue[red[:, 3] >= 3 * n_rows // 4]
    assert len(far) > 500 and len(near) > 500
    assert np.median(far) >= np.median(near) + 5    # measured 13 against 0 (GT poses, every 10th frame)
    det = LaneDetector(cfg.lanes)
    assert _pc().shares(det, yellow)["yellow"] > 0.9  # the centre tape stays in its box (measured 0.95)
    # why a wider red box does not serve: far ahead, the orange the red tape turns (hue 9-16) is mostly not paint
    orange = lambda d: int(np.sum((d[:, 3] < n_rows // 4) & (d[:, 0] >= 9) & (d[:, 0] <= 16) & (d[:, 1] >= 100)))  # noqa: E731
    assert orange(data[0]) > 3 * orange(red), (orange(data[0]), orange(red))  # measured 11810 against 439
