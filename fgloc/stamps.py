"""Capture times from the stamps a camera stream arrives with: stale frames after a stall.

A frame's stamp is often the time it reached the computer, not the time it was taken. When the stream
stalls (a driver or transport hiccup), frames the camera took before the stall can arrive after it, in a
burst, stamped late. The Duckietown run shows it twice: after its 0.80 s and 0.97 s stalls the next three
frames look one frame interval apart from the frame before the stall (thumbnail change 11-14 and 6-8 grey
levels, as between any two frames there), and the jump (37-39 levels: the 0.3 m the robot drove) comes at
the fourth.
Stamped as they arrive, the three stale frames put the 0.8 s of motion in the wrong place: a step that
looks like 3 cm over 0.8 s, then a 0.3 m jump over 22 ms.

:class:`CaptureClock` is the rule, per frame, from the image and its stamp alone (no GT, usable live):
after a stall (a stamp step over ``stall_factor`` x the median frame interval) whose image changed no more
than usual (``change_factor`` x the median change), frames are stale: each is given the previous frame's
time + the median interval, until a frame whose image changes by more than that (the motion of the stall:
it gets its own stamp), or ``max_stale`` frames. A real capture gap (the next image shows the motion at
once) or a car standing still through a stall (no jump: the stale run ends at ``max_stale``, having moved
nothing) comes out as before.

The change measure (mean grey difference of 80x60 thumbnails) saturates: on the simulator's noisy frames
a frame's change is already 7 grey levels and 18 frames of motion give 14 (1.96x), under the default
``change_factor`` 2, so such a jump is missed and the run re-times fresh frames until ``max_stale``
(tests/test_odometry.py uses a 27-frame jump, 2.2x). Duckietown: 5.5x and 4.2x (`fgloc localize ... --set
monitor.stale_frames=true` logs each stale frame and each jump).

Off by default (``monitor.stale_frames``); on in configs/duckietown.yaml. With the Duckietown frames re-timed,
the Localizer meets real 0.76 / 0.92 s gaps that VO cannot match across: with the camera of fitted intrinsics
and ``backend.odometry_fallback_window`` every VO x PF seed run holds and is better for it, with the
vanishing-point-only camera 3 of 9 are lost (eval/realdata.py seed sweeps; README, real recordings).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

from .faults import check_time_step

EVENT = "capture clock: "  # every event of the clock starts so (the pipeline logs them)
THUMB = (80, 60)  # the image change is measured on this thumbnail (cheap, and blind to sensor noise)


@dataclass(frozen=True)
class Capture:
    t: float                 # when the frame was taken (s): its stamp unless it is stale
    stale: bool = False      # taken before a stall and delivered after it: re-timed
    event: str | None = None


def image_change(a: np.ndarray, b: np.ndarray) -> float:
    """Mean absolute grey-level difference of two thumbnails."""
    return float(np.mean(cv2.absdiff(a, b)))


def thumbnail(image: np.ndarray) -> np.ndarray:
    small = cv2.resize(image, THUMB, interpolation=cv2.INTER_AREA)
    return small if small.ndim == 2 else cv2.cvtColor(small, cv2.COLOR_BGR2GRAY)


class CaptureClock:
    """Streaming capture times: ``update(image, t) -> Capture`` for each frame in order (stamps increasing)."""

    def __init__(self, stall_factor: float = 3.0, change_factor: float = 2.0, max_stale: int = 5,
                 history: int = 30):
        if stall_factor <= 1 or change_factor <= 1 or max_stale < 1:
            raise ValueError("CaptureClock: stall_factor and change_factor must exceed 1, max_stale be >= 1")
        self.stall_factor, self.change_factor, self.max_stale = stall_factor, change_factor, max_stale
        self.dts: deque[float] = deque(maxlen=history)      # stamp steps of ordinary frames
        self.changes: deque[float] = deque(maxlen=history)  # image changes of ordinary frames
        self.prev: np.ndarray | None = None                 # the previous frame's thumbnail
        self.t_stamp: float | None = None                   # the previous frame's stamp
        self.t_capture: float | None = None                 # ... and its capture time
        self.stale_run = 0                                  # stale frames so far in this run (0: none)

    @classmethod
    def from_config(cls, monitor) -> CaptureClock | None:
        """The clock a :class:`~fgloc.config.MonitorConfig` asks for (None: stamps are capture times)."""
        if not monitor.stale_frames:
            return None
        return cls(monitor.stall_factor, monitor.stale_change_factor, monitor.stale_max_frames)

    def update(self, image: np.ndarray, t: float) -> Capture:
        thumb = thumbnail(image)
        nominal = float(np.median(self.dts)) if len(self.dts) >= 5 else None
        step = check_time_step(self.t_stamp, t, nominal, self.stall_factor)  # a stall is a time gap by its stamps
        if self.prev is None or not step.usable:
            self.prev, self.t_stamp, self.t_capture = thumb, t, t  # first frame, or a bad stamp (not ours to judge)
            return Capture(t)
        dt, change = step.dt, image_change(self.prev, thumb)
        usual = float(np.median(self.changes)) if len(self.changes) >= 5 else None
        self.prev, self.t_stamp = thumb, t
        capture, ordinary = Capture(t), step.kind != "gap"
        if nominal is not None and usual is not None:
            moved = change > self.change_factor * usual
            guess = self.t_capture + nominal
            if self.stale_run == 0 and not ordinary and not moved:
                self.stale_run = 1
                capture = Capture(guess, True, f"{EVENT}stale frame: a {dt:.3f} s stall but the image changed as over "
                                  f"one frame ({change:.1f} grey levels, usual {usual:.1f}): re-timed {t - guess:.3f} s earlier")
            elif 0 < self.stale_run < self.max_stale and not moved and guess < t:
                self.stale_run += 1
                capture = Capture(guess, True, f"{EVENT}stale frame {self.stale_run} after a stall: re-timed "
                                  f"{t - guess:.3f} s earlier")
            elif self.stale_run:
                self.stale_run, ordinary = 0, False  # the stall's motion arrives: this frame keeps its stamp
                if moved:
                    capture = Capture(t, False, f"{EVENT}after the stale frames the image jumps ({change:.1f} grey "
                                      f"levels, {change / usual:.1f}x the usual): the stall's motion, kept at its stamp")
        if ordinary and not capture.stale:  # the medians learn from ordinary frames only
            self.dts.append(dt)
            self.changes.append(change)
        self.t_capture = capture.t
        return capture
