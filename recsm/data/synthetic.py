"""Deterministic synthetic stereo video: road-like layered scenes with exact disparity.

Geometry. A rectified pair with focal length f (pixels), baseline B and camera height above the
road; every surface is a plane in disparity space, d(x, y) = a + b*x + c*y, which is exact for
planes in 3-D. Layers:

- far background: a nearly fronto-parallel plane at 80-150 m;
- road: the ground plane, d = (y - horizon) * B / camera_height below the horizon;
- optional side walls (a street canyon): d linear in x, bounded by the road and the wall top;
- 3-7 objects (boxes and discs standing on the road or floating), each a slanted plane, moving
  laterally and in depth, with forward ego-motion shifting them all.

Rendering. Textures are procedural (multi-octave value noise, stripes, blobs; nothing downloaded)
and live on the surfaces, so both views sample the same surface point: the left pixel (x, y) and
the right pixel (x - d, y) show the same texel. The right view is rendered by inverting each
layer's plane (x_left = (x_right + a + c*y) / (1 - b)), and each view keeps the nearest layer
(largest disparity) per pixel, so occlusions are exact in both views.

Ground truth. `disparity` is dense (the left view's nearest surface everywhere). `valid` marks
pixels visible in both views: inside the right image at x - d and not hidden there by a nearer
layer. Left-only (occluded) pixels are valid == False; the KITTI PNG writer stores them as 0.

Scale. Disparities are scaled by width / 1242 (KITTI's width), so per-frame disparity changes
follow the paper's statistics at KITTI scale (most within 3-30 px) at any resolution.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

# Seeds reserved for the final evaluation (recsm-eval's default) and for validation during training
# (the periodic check that picks nothing but is watched). Training never generates any held-out set.
EVAL_SEEDS: tuple[int, ...] = tuple(range(900_001, 900_009))
VALIDATION_SEEDS: tuple[int, ...] = tuple(range(800_001, 800_005))
SAMPLE_SEED = 700_001  # the clip shipped in artifacts/sample (recsm-clip's default); also never trained on
# Seeds of the dev clips training decisions are made on (`recsm-compare`, `evaluation/dev_set.py`): flying and road.
DEV_FLYING_SEEDS = range(650_001, 660_001)
DEV_ROAD_SEEDS = range(670_001, 680_001)
KITTI_WIDTH = 1242.0


def is_held_out_seed(seed: int) -> bool:
    seed = int(seed)
    return seed in EVAL_SEEDS or seed in VALIDATION_SEEDS or seed == SAMPLE_SEED or seed in DEV_FLYING_SEEDS or seed in DEV_ROAD_SEEDS


@dataclass
class StereoClip:
    left: np.ndarray  # [N, H, W, 3] uint8 RGB
    right: np.ndarray  # [N, H, W, 3] uint8 RGB
    disparity: np.ndarray  # [N, H, W] float32, left view, pixels, dense
    valid: np.ndarray  # [N, H, W] bool, visible in both views
    seed: int
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return self.left.shape[0]


@dataclass
class SceneSettings:
    """Knobs of the generator; defaults give KITTI-like road scenes."""

    min_objects: int = 4
    max_objects: int = 9
    walls_probability: float = 0.6
    max_ego_speed: float = 1.4  # metres per frame (14 m/s at 10 fps)
    noise_sigma: float = 1.5  # sensor noise per view, in 8-bit levels
    texture_size: int = 256


# --- textures -----------------------------------------------------------------------------------


def _value_noise(rng: np.random.Generator, size: int, octaves: int) -> np.ndarray:
    out = np.zeros((size, size), np.float32)
    amplitude, total = 1.0, 0.0
    for octave in range(octaves):
        cells = 4 * 2**octave
        grid = rng.random((cells, cells)).astype(np.float32)
        # Wrap-around so the texture tiles seamlessly.
        grid = np.concatenate([grid, grid[:1]], 0)
        grid = np.concatenate([grid, grid[:, :1]], 1)
        up = cv2.resize(grid, (size + size // cells, size + size // cells), interpolation=cv2.INTER_CUBIC)
        out += amplitude * up[:size, :size]
        total += amplitude
        amplitude *= 0.55
    return out / total


def make_texture(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """A tileable RGB float32 texture in 0..255 with structure at several scales."""
    base = _value_noise(rng, size, octaves=int(rng.integers(4, 7)))
    kind = rng.integers(0, 3)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    if kind == 1:  # stripes / bricks
        period = int(rng.integers(3, 12))
        angle = rng.uniform(0, np.pi)
        stripes = 0.5 + 0.5 * np.sin(2 * np.pi * period * (np.cos(angle) * xx + np.sin(angle) * yy))
        base = 0.6 * base + 0.4 * stripes
    elif kind == 2:  # blobs
        for _ in range(int(rng.integers(10, 40))):
            cx, cy, r = rng.random(), rng.random(), rng.uniform(0.01, 0.06)
            d2 = np.minimum(np.abs(xx - cx), 1 - np.abs(xx - cx)) ** 2 + np.minimum(np.abs(yy - cy), 1 - np.abs(yy - cy)) ** 2
            base = np.where(d2 < r * r, rng.random(), base)
    # Fine grain on every surface, as real surfaces have, so matching is possible everywhere.
    base = base + rng.uniform(0.05, 0.25) * (rng.random((size, size)).astype(np.float32) - 0.5)
    base = (base - base.min()) / max(float(base.max() - base.min()), 1e-6)
    colour_a = rng.uniform(20, 235, 3).astype(np.float32)
    colour_b = rng.uniform(20, 235, 3).astype(np.float32)
    return base[..., None] * colour_a + (1 - base[..., None]) * colour_b


# --- layers -------------------------------------------------------------------------------------


@dataclass
class Layer:
    """A planar surface d = a + b*x + c*y, visible where `mask(x, y)` holds (left-view coordinates)."""

    a: float
    b: float
    c: float
    texture: int
    mask: callable  # (x_left, y, d) -> bool array
    texcoords: callable  # (x_left, y, d) -> (u, v) texture pixels

    def left_x(self, x_view: np.ndarray, y: np.ndarray, view: str) -> np.ndarray:
        if view == "left":
            return x_view
        return (x_view + self.a + self.c * y) / (1.0 - self.b)

    def disparity(self, x_left: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self.a + self.b * x_left + self.c * y


class _Scene:
    """Scene state for one clip; `layers(t)` gives the layers of frame t."""

    def __init__(self, rng: np.random.Generator, height: int, width: int, settings: SceneSettings):
        self.h, self.w = height, width
        scale = width / KITTI_WIDTH
        self.f = 721.0 * scale
        self.baseline = 0.54
        self.fb = self.f * self.baseline  # disparity * depth
        self.cam_height = rng.uniform(1.4, 1.8)
        self.cx = width / 2 + rng.uniform(-0.05, 0.05) * width
        self.horizon = height * rng.uniform(0.35, 0.5)
        self.ego_speed = rng.uniform(0.0, settings.max_ego_speed)
        self.far_depth = rng.uniform(80, 150)
        self.far_slant = rng.uniform(-0.01, 0.01) * scale
        self.walls = []
        if rng.random() < settings.walls_probability:
            for side in (-1, 1):
                if rng.random() < 0.8:
                    self.walls.append((side, rng.uniform(4.0, 9.0), rng.uniform(4.0, 14.0)))  # side, distance, wall height
        street_half_width = min([dist for _, dist, _ in self.walls], default=9.0) - 0.8
        self.objects = []
        for _ in range(int(rng.integers(settings.min_objects, settings.max_objects + 1))):
            depth = 4.0 + 40.0 * rng.random() ** 2  # most objects near, where disparity changes most
            self.objects.append(
                dict(
                    x=rng.uniform(-street_half_width, street_half_width),
                    z=depth,
                    vx=rng.normal(0, 0.3),
                    vz=rng.normal(0, 0.6) + rng.choice([0.0, 1.0]) * self.ego_speed,  # some move with the traffic
                    width=rng.uniform(0.4, 4.5),
                    height=rng.uniform(0.6, 3.0),
                    lift=0.0 if rng.random() < 0.75 else rng.uniform(0.5, 3.0),
                    slant=rng.uniform(-0.04, 0.04),
                    disc=rng.random() < 0.3,
                )
            )
        self.textures_needed = 2 + len(self.walls) + len(self.objects)

    def layers(self, t: int) -> list[Layer]:
        layers: list[Layer] = []
        travelled = self.ego_speed * t
        px_per_m = 40.0
        fb, f, cx, hz = self.fb, self.f, self.cx, self.horizon
        # Far background.
        d_far = fb / self.far_depth
        layers.append(
            Layer(d_far - self.far_slant * cx, self.far_slant, 0.0, 0,
                  lambda x, y, d: np.ones_like(x, bool),
                  lambda x, y, d, s=travelled: (x + s * 0.2, y))
        )
        # Road.
        c = self.baseline / self.cam_height
        layers.append(
            Layer(-c * hz, 0.0, c, 1,
                  lambda x, y, d: d > 0.3,
                  lambda x, y, d, s=travelled: ((x - cx) * self.baseline / np.maximum(d, 0.3) * px_per_m,
                                                (fb / np.maximum(d, 0.3) + s) * px_per_m * 0.5))
        )
        # Side walls at lateral distance `dist`: d = baseline * |x - cx| / dist on that side.
        for index, (side, dist, wall_h) in enumerate(self.walls):
            slope = self.baseline / dist
            b = -slope if side < 0 else slope
            def wall_mask(x, y, d, side=side, wall_h=wall_h):
                on_side = (x - cx) * side > 0
                ground_y = hz + self.cam_height * d / self.baseline
                top_y = hz - (wall_h - self.cam_height) * d / self.baseline
                return on_side & (d > 0.8) & (y <= ground_y) & (y >= top_y)
            layers.append(
                Layer(-b * cx, b, 0.0, 2 + index, wall_mask,
                      lambda x, y, d, s=travelled: ((fb / np.maximum(d, 0.3) + s) * px_per_m,
                                                    (hz - y) * self.baseline / np.maximum(d, 0.3) * px_per_m))
            )
        # Objects, relative to the moving camera.
        for index, obj in enumerate(self.objects):
            z = obj["z"] + (obj["vz"] - self.ego_speed) * t
            x = obj["x"] + obj["vx"] * t
            if z < 2.5:  # passed the camera: wrap it far ahead, like traffic further down the road
                z = 40.0 + (z % 5.0)
            d0 = fb / z
            x0 = cx + f * x / z
            half_w = f * obj["width"] / z / 2
            y_bottom = hz + f * (self.cam_height - obj["lift"]) / z
            y_top = y_bottom - f * obj["height"] / z
            slant = obj["slant"] * d0 / max(half_w, 1.0)
            def obj_mask(xx, yy, d, x0=x0, half_w=half_w, y_top=y_top, y_bottom=y_bottom, disc=obj["disc"]):
                if disc:
                    cy, ry = (y_top + y_bottom) / 2, (y_bottom - y_top) / 2
                    return ((xx - x0) / max(half_w, 0.5)) ** 2 + ((yy - cy) / max(ry, 0.5)) ** 2 <= 1
                return (np.abs(xx - x0) <= half_w) & (yy >= y_top) & (yy <= y_bottom)
            layers.append(
                Layer(d0 - slant * x0, slant, 0.0, 2 + len(self.walls) + index, obj_mask,
                      lambda xx, yy, d, x0=x0, z=z, y_bottom=y_bottom: ((xx - x0) * z / f * px_per_m * 2,
                                                                       (y_bottom - yy) * z / f * px_per_m * 2))
            )
        return layers


def _render_view(layers: list[Layer], textures: list[np.ndarray], h: int, w: int, view: str):
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    zbuf = np.full((h, w), -np.inf, np.float32)
    layer_id = np.full((h, w), -1, np.int32)
    u_map = np.zeros((h, w), np.float32)
    v_map = np.zeros((h, w), np.float32)
    for index, layer in enumerate(layers):
        x_left = layer.left_x(xx, yy, view)
        d = layer.disparity(x_left, yy).astype(np.float32)
        visible = layer.mask(x_left, yy, d) & (d > zbuf)
        if not visible.any():
            continue
        u, v = layer.texcoords(x_left, yy, d)
        zbuf = np.where(visible, d, zbuf)
        layer_id = np.where(visible, index, layer_id)
        u_map = np.where(visible, u, u_map)
        v_map = np.where(visible, v, v_map)
    image = np.zeros((h, w, 3), np.float32)
    for index, layer in enumerate(layers):
        where = layer_id == index
        if not where.any():
            continue
        tex = textures[layer.texture]
        size = tex.shape[0]
        sampled = cv2.remap(tex, np.mod(u_map, size).astype(np.float32), np.mod(v_map, size).astype(np.float32),
                            interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        image[where] = sampled[where]
    return image, zbuf, layer_id


def generate_clip(
    seed: int, height: int = 256, width: int = 512, frames: int = 30, settings: SceneSettings | None = None,
    bank=None, photo_share: float = 0.5,
) -> StereoClip:
    """A reproducible stereo clip: the same (seed, size, frames, settings, bank) gives identical arrays.

    With a texture bank (`data/texture_bank.TextureBank`), each surface takes a crop of a photograph
    instead of a procedural texture with probability photo_share."""
    if height < 16 or width < 16 or frames < 1:
        raise ValueError(f"clip size must be at least 16x16 with 1 frame, got {height}x{width}, {frames} frames")
    settings = settings or SceneSettings()
    rng = np.random.default_rng(seed)
    scene = _Scene(rng, height, width, settings)
    textures = [make_texture(rng, settings.texture_size) for _ in range(scene.textures_needed)]
    if bank is not None:
        # Drawn from a generator of their own so that the scene of a seed is the same with or without a bank.
        photo_rng = np.random.default_rng([seed, 2])
        size = settings.texture_size
        textures = [bank.crop(photo_rng, size, size) if photo_rng.random() < photo_share else t for t in textures]
    noise_rng = np.random.default_rng([seed, 1])
    lefts, rights, disps, valids = [], [], [], []
    xs = np.arange(width, dtype=np.float32)[None, :]
    for t in range(frames):
        layers = scene.layers(t)
        left, d_left, id_left = _render_view(layers, textures, height, width, "left")
        right, _, id_right = _render_view(layers, textures, height, width, "right")
        x_right = np.rint(xs - d_left).astype(np.int64)
        inside = (x_right >= 0) & (x_right < width)
        rows = np.arange(height)[:, None].repeat(width, 1)
        same_surface = id_right[rows, np.clip(x_right, 0, width - 1)] == id_left
        lefts.append(_to_uint8(left, noise_rng, settings.noise_sigma))
        rights.append(_to_uint8(right, noise_rng, settings.noise_sigma))
        disps.append(d_left.astype(np.float32))
        valids.append(inside & same_surface & (d_left > 0))
    return StereoClip(
        left=np.stack(lefts), right=np.stack(rights), disparity=np.stack(disps), valid=np.stack(valids), seed=int(seed),
        meta={"height": height, "width": width, "frames": frames, "ego_speed": scene.ego_speed, "objects": len(scene.objects)},
    )


def _to_uint8(image: np.ndarray, rng: np.random.Generator, sigma: float) -> np.ndarray:
    if sigma > 0:
        image = image + rng.normal(0, sigma, image.shape).astype(np.float32)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)
