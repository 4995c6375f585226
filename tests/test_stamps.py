"""fgloc.stamps.CaptureClock: stale frames after a stall are re-timed, a real capture gap or a car standing
still through a stall is not; on the Duckietown run it finds exactly the three stale frames after each stall."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import data_path

from fgloc.stamps import CaptureClock

DT = 1 / 30


def _texture(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.uniform(0, 255, (240, 640)).astype(np.float32), (0, 0), 6)


def _view(tex: np.ndarray, shift_px: int) -> np.ndarray:
    """The camera image after driving ``shift_px`` (the texture scrolls down)."""
    return np.clip(np.roll(tex, shift_px, axis=0)[:, :320] * 3 - 255, 0, 255).astype(np.uint8)


def _run(stream):
    clock = CaptureClock()
    return [clock.update(img, t) for img, t in stream]


def test_stale_frames_after_a_stall_are_retimed_until_the_image_jumps():
    tex = _texture()
    stream = [(_view(tex, 2 * k), k * DT) for k in range(20)]              # 2 px per frame
    t_stall = 19 * DT + 0.8
    stream += [(_view(tex, 2 * (20 + j)), t_stall + 0.01 * j) for j in range(3)]  # taken before the stall
    stream += [(_view(tex, 2 * 45), t_stall + 0.03)]                        # the stall's motion arrives
    stream += [(_view(tex, 2 * (46 + j)), t_stall + 0.03 + DT * (1 + j)) for j in range(5)]
    out = _run(stream)
    stale = [k for k, c in enumerate(out) if c.stale]
    assert stale == [20, 21, 22]
    assert np.allclose([out[k].t for k in stale], [20 * DT, 21 * DT, 22 * DT], atol=1e-6)
    assert all(out[k].t == stream[k][1] for k in range(len(out)) if k not in stale)
    assert "0.800 s stall" in out[20].event
    assert np.all(np.diff([c.t for c in out]) > 0)


def test_a_real_capture_gap_and_a_car_standing_still_are_not_retimed():
    tex = _texture(1)
    gap = [(_view(tex, 2 * k), k * DT) for k in range(20)]
    gap += [(_view(tex, 2 * (20 + 24 + j)), 19 * DT + 0.8 + DT * j) for j in range(5)]  # moved at once
    assert not any(c.stale for c in _run(gap))
    still = [(_view(tex, 2 * k), k * DT) for k in range(20)]
    still += [(_view(tex, 2 * 20), 19 * DT + 0.8 + DT * j) for j in range(12)]       # parked through it
    out = _run(still)
    assert [k for k, c in enumerate(out) if c.stale] == list(range(20, 25))         # max_stale, then stamps
    assert np.all(np.diff([c.t for c in out]) > 0)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="change_factor"):
        CaptureClock(change_factor=1.0)


def test_duckietown_stale_frames_are_the_three_after_each_stall():
    """Measured: after the 0.797 s stall at frame 42->43 and the 0.965 s one at 160->161 the next three
    frames change as much as one frame does, the fourth by 3-4x (the 0.3 m driven): frames 43-45 and
    161-163 are re-timed 0.73-0.93 s earlier."""
    from fgloc.formats.recording import read_recording

    root = data_path("duckietown-autobot04")
    rec = read_recording(root)
    clock = CaptureClock()
    out = [(f.index, clock.update(f.image, f.t)) for f in rec.frames(0, 200)]
    assert [i for i, c in out if c.stale] == [43, 44, 45, 161, 162, 163]
    shift = [rec.timestamps[i] - c.t for i, c in out if c.stale]
    assert 0.7 < min(shift) and max(shift) < 0.95
