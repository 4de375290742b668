"""The simulated camera: the truth terrain rendered at the true pose, then a sensor's look.

Geometry: ``R_enu_cam = R_ENU_NED R_ned_gimbal R_gimbal_cam`` with the gimbal
frame FRD-like (x the boresight, y right, z down, as the ST 0601 sensor frame)
and ``R_gimbal_cam = R_SENSOR_CV`` (OpenCV axes); the camera sits at the
vehicle's position (no lever arm). The image is ``TerrainRenderer.render`` of
the world's *truth* terrain, so a frame shows metre-scale relief the reference
DEM does not have.

The sensor look differs from the map on purpose, so that registration has the
photometric problem a real camera gives it (the seed thesis's point):

- a non-linear tone curve ``y = x^gamma`` blended with a smooth S-curve, and a
  slight colour cast;
- exposure that drifts over the flight (slow sinusoid and a seeded random walk);
- aerial perspective: blend towards the haze colour by ``1 - exp(-depth / L)``;
  sky where no terrain is hit;
- vignetting ``1 - k r^2`` (r the normalised distance to the image centre);
- sensor noise (Gaussian read noise plus signal-dependent shot noise);
- optional motion blur along the image motion of the exposure time;
- JPEG compression at the chosen quality when written.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from navfuse.terrain.render import Rendering, intrinsics_from_fov


@dataclass
class CameraModel:
    width: int = 640
    height: int = 480
    hfov_deg: float = 60.0
    fps: float = 2.0
    jpeg_quality: int = 88

    @property
    def K(self) -> np.ndarray:
        return intrinsics_from_fov(self.width, self.height, self.hfov_deg)


@dataclass
class SensorLook:
    gamma: float = 0.8
    s_curve: float = 0.35  # blend weight of the S-curve
    colour_gain: tuple = (1.04, 1.0, 0.93)
    exposure_amplitude: float = 0.18
    exposure_period_s: float = 97.0
    exposure_walk: float = 0.01  # per frame
    haze_length_m: float = 9000.0
    haze_rgb: tuple = (0.72, 0.76, 0.82)
    sky_rgb: tuple = (0.62, 0.72, 0.86)
    vignetting: float = 0.35
    read_noise: float = 0.008
    shot_noise: float = 0.012
    motion_blur: bool = False
    exposure_time_s: float = 0.01
    enabled: bool = True


class SensorLookState:
    """The time-varying part of the look (exposure), seeded, advanced frame by frame."""

    def __init__(self, look: SensorLook, seed: int):
        self.look = look
        self.rng = np.random.default_rng(seed + 3000)
        self._walk = 0.0
        self._vignette = None

    def exposure(self, t: float) -> float:
        lk = self.look
        self._walk = float(np.clip(self._walk + self.rng.normal(0.0, lk.exposure_walk), -0.2, 0.2))
        return (1.0 + lk.exposure_amplitude * math.sin(2.0 * math.pi * t / lk.exposure_period_s)) * (1.0 + self._walk)

    def _vignetting(self, h: int, w: int) -> np.ndarray:
        if self._vignette is None or self._vignette.shape[:2] != (h, w):
            yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
            rr2 = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
            self._vignette = (1.0 - self.look.vignetting * rr2)[..., None]
        return self._vignette

    def apply(self, r: Rendering, t: float, blur_px: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
        """The frame as the sensor delivers it (uint8 RGB) from a rendering of the map."""
        lk = self.look
        x = r.rgb.astype(np.float32) / 255.0
        h, w = r.depth_m.shape
        if not lk.enabled:
            return r.rgb.copy()
        depth = np.nan_to_num(r.depth_m, nan=1e9)
        fog = (1.0 - np.exp(-depth / lk.haze_length_m))[..., None]
        x = x * (1.0 - fog) + np.asarray(lk.haze_rgb, np.float32) * fog
        x[~r.valid] = np.asarray(lk.sky_rgb, np.float32)
        x = x * np.asarray(lk.colour_gain, np.float32) * self.exposure(t)
        x = np.clip(x, 0.0, 1.0)
        s = 0.5 - 0.5 * np.cos(np.pi * x)  # smooth S-curve on [0, 1]
        x = (1.0 - lk.s_curve) * x ** lk.gamma + lk.s_curve * s
        x = x * self._vignetting(h, w)
        if lk.motion_blur and math.hypot(*blur_px) >= 1.0:
            x = _motion_blur(x, blur_px)
        noise_sd = np.sqrt(lk.read_noise ** 2 + lk.shot_noise ** 2 * np.clip(x, 0, 1))
        x = x + self.rng.standard_normal(x.shape).astype(np.float32) * noise_sd
        return (np.clip(x, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def _motion_blur(x: np.ndarray, blur_px: tuple[float, float]) -> np.ndarray:
    import cv2

    length = int(math.ceil(math.hypot(*blur_px)))
    k = np.zeros((2 * length + 1, 2 * length + 1), np.float32)
    c = length
    for s in np.linspace(-0.5, 0.5, 4 * length + 1):
        k[int(round(c + s * blur_px[1])), int(round(c + s * blur_px[0]))] = 1.0
    return cv2.filter2D(x, -1, k / k.sum())
