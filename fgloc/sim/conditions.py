"""Simulation conditions: the presets ``ideal``, ``realistic`` and ``hard`` as data, and what they do
to the camera (body vibration) and to each rendered frame (exposure / white-balance drift, motion blur,
sensor noise; JPEG compression happens when the frame is written).

Every random process takes its own ``numpy.random.Generator``, so a run is deterministic per seed.
"""
from __future__ import annotations

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field


class Conditions(BaseModel):
    """What the world and the camera are like; every field is documented with its unit."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field("custom", description="preset name, written into recording.yaml")
    # camera body motion (not in the ground truth: the localizer has to tolerate it)
    vibration_pitch_deg: float = Field(0.0, ge=0, description="RMS body pitch vibration, degrees")
    vibration_roll_deg: float = Field(0.0, ge=0, description="RMS body roll vibration, degrees")
    vibration_heave_m: float = Field(0.0, ge=0, description="RMS body heave (camera height change), metres")
    # photometry
    exposure_drift: float = Field(0.0, ge=0, description="amplitude of the slow overall gain drift (0.1 = +-10 %)")
    white_balance_drift: float = Field(0.0, ge=0, description="amplitude of the slow per-channel gain drift")
    noise_sigma: float = Field(0.0, ge=0, description="sensor noise standard deviation, 8-bit grey levels")
    exposure_ms: float = Field(0.0, ge=0, description="exposure time for motion blur, ms (0 = no blur)")
    jpeg_quality: int | None = Field(None, ge=10, le=100, description="write JPEG frames at this quality; None = PNG")
    # world
    paint_wear: float = Field(0.0, ge=0, le=1, description="fraction of paint worn away in the worst patches")
    shadows_per_100m: float = Field(0.0, ge=0, description="shadow casters (trees, poles) per 100 m of route")
    shadow_darkness: float = Field(1.0, gt=0, le=1, description="brightness factor inside a full shadow")
    # the map handed to the localizer
    imprecise_map: bool = Field(False, description="give the localizer a perturbed copy of the map")
    map_offset_m: float = Field(0.0, ge=0, description="std of the rigid offset of the imprecise map, per axis, m")
    map_warp_m: float = Field(0.0, ge=0, description="amplitude of the smooth warp of the imprecise map, m")
    # wheel odometry written to odometry.csv
    odo_speed_sigma: float = Field(0.0, ge=0, description="wheel-speed noise std, m/s")
    odo_speed_scale: float = Field(0.0, ge=0, description="std of the wheel-speed scale error (tyre radius)")
    odo_yaw_rate_sigma: float = Field(0.0, ge=0, description="gyro noise std, rad/s")
    odo_yaw_rate_bias: float = Field(0.0, ge=0, description="std of the constant gyro bias, rad/s")


PRESETS: dict[str, Conditions] = {
    "ideal": Conditions(name="ideal", paint_wear=0.1),
    "realistic": Conditions(
        name="realistic", vibration_pitch_deg=0.3, vibration_roll_deg=0.2, vibration_heave_m=0.003,
        exposure_drift=0.08, white_balance_drift=0.03, noise_sigma=2.5, exposure_ms=4.0, jpeg_quality=92,
        paint_wear=0.35, shadows_per_100m=3.0, shadow_darkness=0.65,
        odo_speed_sigma=0.03, odo_speed_scale=0.01, odo_yaw_rate_sigma=0.01, odo_yaw_rate_bias=0.003),
    "hard": Conditions(
        name="hard", vibration_pitch_deg=0.8, vibration_roll_deg=0.5, vibration_heave_m=0.008,
        exposure_drift=0.25, white_balance_drift=0.08, noise_sigma=6.0, exposure_ms=10.0, jpeg_quality=70,
        paint_wear=0.6, shadows_per_100m=8.0, shadow_darkness=0.45,
        imprecise_map=True, map_offset_m=0.03, map_warp_m=0.03,
        odo_speed_sigma=0.08, odo_speed_scale=0.03, odo_yaw_rate_sigma=0.03, odo_yaw_rate_bias=0.01),
}


def get_conditions(conditions: str | Conditions) -> Conditions:
    """A preset by name, or the given Conditions unchanged."""
    if isinstance(conditions, Conditions):
        return conditions
    if conditions not in PRESETS:
        raise ValueError(f"unknown conditions preset {conditions!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[conditions]


def smooth_process(t: np.ndarray, rms: float, freqs_hz, rng: np.random.Generator) -> np.ndarray:
    """A smooth random signal over times ``t`` (s): a sum of sinusoids at jittered frequencies with
    random phases, scaled to the given RMS."""
    freqs = np.asarray(freqs_hz, float) * rng.uniform(0.8, 1.25, len(freqs_hz))
    amps = rng.uniform(0.5, 1.0, len(freqs))
    phases = rng.uniform(0, 2 * np.pi, len(freqs))
    x = (amps[None] * np.sin(2 * np.pi * freqs[None] * np.asarray(t, float)[:, None] + phases[None])).sum(1)
    return x * (rms / np.sqrt(0.5 * np.sum(amps ** 2))) if rms > 0 else np.zeros_like(x)


def body_vibration(t: np.ndarray, speed: np.ndarray, cond: Conditions, rng: np.random.Generator) -> np.ndarray:
    """(N, 3) body pitch (rad), roll (rad), heave (m) per frame: slow suspension sway plus road
    vibration, growing with speed (none at standstill)."""
    scale = np.clip(np.asarray(speed, float) / 5.0, 0.0, 1.5)
    freqs = (1.1, 2.3, 6.7, 11.3)  # suspension modes and road roughness, Hz
    pitch = smooth_process(t, np.deg2rad(cond.vibration_pitch_deg), freqs, rng) * scale
    roll = smooth_process(t, np.deg2rad(cond.vibration_roll_deg), freqs, rng) * scale
    heave = smooth_process(t, cond.vibration_heave_m, freqs, rng) * scale
    return np.stack([pitch, roll, heave], axis=1)


class FrameDegrader:
    """Per-frame photometric effects on a rendered BGR frame, in the order a camera applies them:
    motion blur (during exposure), gain and white balance, sensor noise.

    ``blur_px_per_m`` is the image motion (px) of each row per metre of forward travel (from the
    renderer's nominal geometry), which sets the vertical blur length row by row.
    """

    KERNELS = (1, 3, 5, 7, 11, 15, 21, 31)

    def __init__(self, cond: Conditions, shape: tuple[int, int], blur_px_per_m: np.ndarray, t: np.ndarray,
                 rng: np.random.Generator):
        self.cond = cond
        self.height, self.width = shape
        self.blur_px_per_m = np.asarray(blur_px_per_m, float)
        slow = (0.03, 0.07, 0.13)  # exposure control and clouds: periods of 8-30 s
        self.gain = 1.0 + smooth_process(t, cond.exposure_drift / np.sqrt(2), slow, rng)
        self.wb = 1.0 + np.stack([smooth_process(t, cond.white_balance_drift / np.sqrt(2), slow, rng)
                                  for _ in range(3)], axis=1)
        self.rng = rng
        self.noise_bank = None
        if cond.noise_sigma > 0:
            # A bank of noise, cropped at a random offset per frame: drawing 1 M normals per frame costs
            # more than the whole render.
            n = rng.normal(128.0, cond.noise_sigma, (self.height + 64, self.width + 64, 3))
            self.noise_bank = np.clip(np.round(n), 0, 255).astype(np.uint8)

    def motion_blur(self, img: np.ndarray, speed: float) -> np.ndarray:
        """Vertical box blur whose length follows each row's image motion during the exposure
        (forward motion moves ground points mostly vertically; the sideways part is neglected)."""
        if self.cond.exposure_ms <= 0 or speed <= 0:
            return img
        length = self.blur_px_per_m * speed * self.cond.exposure_ms * 1e-3
        ks = np.asarray(self.KERNELS)
        choice = np.abs(ks[None, :] - length[:, None]).argmin(1)
        out = img.copy()
        for ki in np.unique(choice):
            k = int(ks[ki])
            if k == 1:
                continue
            rows = np.flatnonzero(choice == ki)
            r0, r1 = rows[0], rows[-1] + 1
            a, b = max(0, r0 - k), min(self.height, r1 + k)  # margin so the slice edges do not matter
            out[r0:r1] = cv2.blur(img[a:b], (1, k))[r0 - a:r1 - a]
        return out

    def __call__(self, img: np.ndarray, k: int, speed: float) -> np.ndarray:
        """Frame ``k`` (index into the drift signals) seen while driving at ``speed`` m/s."""
        img = self.motion_blur(img, speed)
        g = self.gain[k] * self.wb[k]
        if np.any(np.abs(g - 1.0) > 1e-6):
            img = cv2.transform(img, np.diag(g).astype(np.float32))
        if self.noise_bank is not None:
            dy, dx = self.rng.integers(0, 64, 2)
            noise = self.noise_bank[dy:dy + self.height, dx:dx + self.width]
            img = cv2.addWeighted(img, 1.0, noise, 1.0, -128.0)
        return img
