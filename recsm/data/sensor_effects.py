"""Sensor effects for training views: what makes the two cameras of a rig record a scene differently.

Each view of a sequence gets its own sensor (drawn once per sequence, so it is stable over time as
a real camera is): defocus blur, vignetting about an off-centre point, exposure and per-channel
colour balance, gamma; and per frame: shot and read noise, 8-bit quantisation and, for part of the
sequences, JPEG compression (the block artefacts of video and of JPEG stills). Geometry is never
touched, so the ground truth stays exact.

By default the two views draw their gamma, blur and vignetting apart: training sees rigs far more
mismatched than real ones, for robustness. `MATCHED_RIG` is a rig as stereo cameras are built: two
cameras of one model on one exposure control, so one response curve, one lens design and one focus
setting, the views differing by manufacturing tolerances (gain a few per cent) and by their own noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .synthetic import StereoClip


@dataclass(frozen=True)
class CameraSettings:
    exposure: tuple[float, float] = (0.65, 1.35)  # shared gain of the rig
    view_gain_spread: float = 0.12  # each view's gain differs from the rig's by up to this factor
    colour_balance: float = 0.08  # per-channel gain spread per view
    gamma: tuple[float, float] = (0.8, 1.25)
    blur_probability: float = 0.5
    blur_sigma: tuple[float, float] = (0.3, 1.2)
    vignetting: tuple[float, float] = (0.0, 0.35)  # brightness lost at the corners
    read_noise: tuple[float, float] = (0.5, 3.5)  # 8-bit levels
    shot_noise: tuple[float, float] = (0.0, 0.6)  # sigma = shot * sqrt(level)
    jpeg_probability: float = 0.5
    jpeg_quality: tuple[int, int] = (35, 95)
    # A matched rig draws gamma, blur and vignetting once for both views, each view departing from them by these
    # (relative to the rig's value; the vignetting's centre by a share of the image). False keeps every draw as it was.
    matched: bool = False
    gamma_tolerance: float = 0.02
    blur_tolerance: float = 0.1
    vignetting_tolerance: float = 0.1
    centre_tolerance: float = 0.02


# Gain within 3 % and colour balance within 2 % per view: sensor sensitivity and filter tolerances of one model.
MATCHED_RIG = CameraSettings(view_gain_spread=0.03, colour_balance=0.02, matched=True)


@dataclass(frozen=True)
class ViewSensor:
    gain: np.ndarray  # [3] per-channel gain
    gamma: float
    blur_sigma: float
    vignetting: float
    vignette_centre: tuple[float, float]  # as a fraction of width, height
    read_noise: float
    shot_noise: float
    jpeg_quality: int | None


def draw_rig(rng: np.random.Generator, settings: CameraSettings = CameraSettings()) -> tuple[ViewSensor, ViewSensor]:
    """Two sensors that share the rig's exposure and JPEG setting and differ in everything else (a matched rig: in
    gamma, blur and vignetting only by its tolerances)."""
    exposure = rng.uniform(*settings.exposure)
    quality = int(rng.integers(settings.jpeg_quality[0], settings.jpeg_quality[1] + 1)) if rng.random() < settings.jpeg_probability else None
    if settings.matched:
        return _draw_matched_views(rng, settings, exposure, quality)
    sensors = []
    for _ in range(2):
        gain = exposure * rng.uniform(1 - settings.view_gain_spread, 1 + settings.view_gain_spread)
        balance = rng.uniform(1 - settings.colour_balance, 1 + settings.colour_balance, 3)
        sensors.append(ViewSensor(
            gain=(gain * balance).astype(np.float32),
            gamma=float(rng.uniform(*settings.gamma)),
            blur_sigma=float(rng.uniform(*settings.blur_sigma)) if rng.random() < settings.blur_probability else 0.0,
            vignetting=float(rng.uniform(*settings.vignetting)),
            vignette_centre=(float(rng.uniform(0.3, 0.7)), float(rng.uniform(0.3, 0.7))),
            read_noise=float(rng.uniform(*settings.read_noise)),
            shot_noise=float(rng.uniform(*settings.shot_noise)),
            jpeg_quality=quality,
        ))
    return sensors[0], sensors[1]


def _draw_matched_views(rng: np.random.Generator, settings: CameraSettings, exposure: float,
                        quality: int | None) -> tuple[ViewSensor, ViewSensor]:
    gamma = rng.uniform(*settings.gamma)
    blur = float(rng.uniform(*settings.blur_sigma)) if rng.random() < settings.blur_probability else 0.0
    vignetting = rng.uniform(*settings.vignetting)
    centre = rng.uniform(0.45, 0.55, 2)  # one lens design: the optical centre near the image centre
    read_noise, shot_noise = rng.uniform(*settings.read_noise), rng.uniform(*settings.shot_noise)

    def near(value: float, tolerance: float) -> float:
        return float(value * rng.uniform(1 - tolerance, 1 + tolerance))

    sensors = []
    for _ in range(2):
        gain = exposure * rng.uniform(1 - settings.view_gain_spread, 1 + settings.view_gain_spread)
        balance = rng.uniform(1 - settings.colour_balance, 1 + settings.colour_balance, 3)
        sensors.append(ViewSensor(
            gain=(gain * balance).astype(np.float32), gamma=near(gamma, settings.gamma_tolerance),
            blur_sigma=near(blur, settings.blur_tolerance), vignetting=near(vignetting, settings.vignetting_tolerance),
            vignette_centre=tuple(float(c + rng.uniform(-settings.centre_tolerance, settings.centre_tolerance)) for c in centre),
            read_noise=float(read_noise), shot_noise=float(shot_noise), jpeg_quality=quality))
    return sensors[0], sensors[1]


def capture(image: np.ndarray, sensor: ViewSensor, rng: np.random.Generator) -> np.ndarray:
    """HxWx3 RGB (uint8 or float 0..255) as this sensor records it: uint8 RGB."""
    x = image.astype(np.float32)
    if sensor.blur_sigma > 0:
        x = cv2.GaussianBlur(x, (0, 0), sensor.blur_sigma)
    h, w = x.shape[:2]
    if sensor.vignetting > 0:
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        cx, cy = sensor.vignette_centre[0] * w, sensor.vignette_centre[1] * h
        r2 = ((xx - cx) ** 2 + (yy - cy) ** 2) / (0.25 * (w * w + h * h))
        x = x * (1.0 - sensor.vignetting * np.clip(r2, 0, 1))[..., None]
    x = np.clip(x * sensor.gain / 255.0, 0, 1) ** sensor.gamma * 255.0
    sigma = np.sqrt(sensor.read_noise**2 + sensor.shot_noise**2 * x)
    x = x + sigma * rng.standard_normal(x.shape, dtype=np.float32)
    out = np.clip(np.rint(x), 0, 255).astype(np.uint8)
    if sensor.jpeg_quality is not None:
        ok, encoded = cv2.imencode(".jpg", out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, sensor.jpeg_quality])
        if ok:
            out = cv2.imdecode(encoded, cv2.IMREAD_COLOR)[..., ::-1]
    return np.ascontiguousarray(out)


def seen_by_rig(clip: StereoClip, settings: CameraSettings = CameraSettings()) -> StereoClip:
    """The clip as a stereo rig drawn from its seed records it; the same seed gives the same rig and noise
    (`recsm-clip` and the dev clips share this, so `recsm-clip --seed S` shows dev clip S)."""
    rng = np.random.default_rng([clip.seed, 11])
    left_sensor, right_sensor = draw_rig(rng, settings)
    left = np.stack([capture(frame, left_sensor, rng) for frame in clip.left])
    right = np.stack([capture(frame, right_sensor, rng) for frame in clip.right])
    return StereoClip(left, right, clip.disparity, clip.valid, clip.seed, {**clip.meta, "camera": True})
