"""FlyingThings-style stereo video (Mayer et al., CVPR 2016) with real photographs as textures.

A scene is a background of one to three slanted planes (a concave room corner: each pixel shows
the nearest plane) and 8-18 objects flying in front of it: ellipses, star-shaped blobs, convex
polygons, rings (holes), rectangles and thin bars, each a slanted and curved surface

    d(x, y) = d0 + b (x - x0) + c (y - y0) + q ((x - x0)^2 + (y - y0)^2)      (left view, pixels)

textured with a crop of a photograph (`texture_bank.py`), a flat colour (textureless), a tiled
small crop (repetitive), a procedural texture or, when asked for, dead leaves (`dead_leaves.py`). Per frame every object translates, rotates in
the image plane, tilts and moves in depth (its size follows its disparity), and the camera pans
and moves forward (every disparity, position and size scales about the image centre). Clips
drawn as static (10 % by default) keep everything still: a parked car, a robot standing.

Exactness. A surface point has one texture coordinate, computed from its left-view position, so
both views show the same texel there. The left view evaluates each surface at its pixels; the
right view solves x_l - d(x_l, y) = x_r for x_l by Newton's method (slopes are bounded below 1, so
the root is unique) and keeps, per pixel, the surface of largest disparity. `disparity` is the
left view's nearest surface; `valid` marks pixels seen in both views (inside the right image at
x - d, and the same surface there). No sensor effect is applied here: `sensor_effects.py` adds them per
view at training time, so the ground truth stays exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .dead_leaves import dead_leaves_texture
from .synthetic import StereoClip, make_texture
from .texture_bank import TextureBank

SHAPES = ("ellipse", "blob", "polygon", "ring", "rectangle", "bar")


@dataclass(frozen=True)
class FlyingSettings:
    min_objects: int = 8
    max_objects: int = 18
    max_disparity_fraction: float = 0.30  # nearest object: at most this share of the width
    background_disparity_fraction: tuple[float, float] = (0.004, 0.10)
    bar_probability: float = 0.2  # thin structures
    textureless_probability: float = 0.08
    repetitive_probability: float = 0.08
    procedural_probability: float = 0.12
    # Textures from data/dead_leaves.py; drawn first, and 0 leaves every other draw (and so every clip) as it was.
    dead_leaves_probability: float = 0.0
    static_probability: float = 0.1
    object_speed_fraction: float = 0.008  # std of an object's image motion per frame, share of the width
    camera_pan_fraction: float = 0.008
    max_zoom_per_frame: float = 0.02


@dataclass
class Surface:
    d0: float
    b: float
    c: float
    q: float
    x0: float
    y0: float
    theta: float
    size: float  # shape radius in pixels (inf: background, everywhere)
    shape: str
    shape_params: dict
    texture: np.ndarray  # float32 HxWx3
    texel: float  # image pixels per texel
    tex_offset: tuple[float, float]

    def disparity(self, x, y):
        dx, dy = x - self.x0, y - self.y0
        return self.d0 + self.b * dx + self.c * dy + self.q * (dx * dx + dy * dy)

    def left_x(self, x_right, y):
        """x_l with x_l - d(x_l, y) = x_right (Newton; d's x-slope stays below 0.5 on the surface)."""
        x = x_right + self.disparity(x_right, y)
        for _ in range(6):
            slope = np.clip(self.b + 2.0 * self.q * (x - self.x0), -0.8, 0.8)
            x = x - (x - self.disparity(x, y) - x_right) / (1.0 - slope)
        # Far outside the surface Newton may wander; those pixels are masked out anyway.
        return np.clip(np.nan_to_num(x, nan=-1e4), -1e4, 1e4)

    def local(self, x, y):
        """Object coordinates (rotated with the object, in units of its size)."""
        dx, dy = x - self.x0, y - self.y0
        cos, sin = np.cos(self.theta), np.sin(self.theta)
        return (cos * dx + sin * dy) / self.size, (-sin * dx + cos * dy) / self.size

    def mask(self, x, y):
        if not np.isfinite(self.size):
            return np.ones(np.shape(x), bool)
        u, v = self.local(x, y)
        p = self.shape_params
        if self.shape == "ellipse":
            return (u / p["a"]) ** 2 + (v / p["b"]) ** 2 <= 1.0
        if self.shape in ("blob", "ring"):
            rho, phi = np.hypot(u, v), np.arctan2(v, u)
            radius = 0.75 + sum(a * np.cos(k * phi + s) for k, a, s in p["harmonics"])
            inside = rho <= radius
            return inside & (rho >= p["hole"] * radius) if self.shape == "ring" else inside
        if self.shape == "polygon":
            inside = np.ones(np.shape(u), bool)
            for nx, ny, offset in p["edges"]:
                inside &= nx * u + ny * v <= offset
            return inside
        if self.shape == "rectangle":
            return (np.abs(u) <= p["a"]) & (np.abs(v) <= p["b"])
        if self.shape == "bar":
            return (np.abs(u) <= 1.0) & (np.abs(v) * self.size <= p["half_width"])
        raise ValueError(f"unknown shape {self.shape!r}")

    def texcoords(self, x, y):
        dx, dy = x - self.x0, y - self.y0
        cos, sin = np.cos(self.theta), np.sin(self.theta)
        u = (cos * dx + sin * dy) / self.texel + self.tex_offset[0]
        v = (-sin * dx + cos * dy) / self.texel + self.tex_offset[1]
        return u.astype(np.float32), v.astype(np.float32)

    def bounds(self):
        """Bounding radius in pixels and (min, max) of the disparity over it."""
        if not np.isfinite(self.size):
            return np.inf, (-np.inf, np.inf)
        r = self.size * 1.5
        spread = (abs(self.b) + abs(self.c)) * r
        bulge = abs(self.q) * 2 * r * r
        return r, (self.d0 - spread - bulge, self.d0 + spread + bulge)


@dataclass
class _Motion:
    vx: float = 0.0
    vy: float = 0.0
    growth: float = 1.0  # disparity factor per frame
    spin: float = 0.0
    tilt_b: float = 0.0
    tilt_c: float = 0.0


def _texture(rng: np.random.Generator, bank: TextureBank | None, height: int, width: int, settings: FlyingSettings,
             allow_plain: bool = True) -> np.ndarray:
    pick = rng.random()
    if pick < settings.dead_leaves_probability:
        return dead_leaves_texture(rng, height, width)
    pick -= settings.dead_leaves_probability
    if allow_plain and pick < settings.textureless_probability:
        colour = rng.uniform(10, 245, 3).astype(np.float32)
        yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
        shade = 1.0 + rng.uniform(-0.1, 0.1) * (xx / width) + rng.uniform(-0.1, 0.1) * (yy / height)
        return np.clip(colour * shade[..., None], 0, 255).astype(np.float32)
    pick -= settings.textureless_probability if allow_plain else 0.0
    if bank is None or pick < settings.procedural_probability:
        size = int(max(height, width))
        return make_texture(rng, size)[:height, :width].astype(np.float32)
    pick -= settings.procedural_probability
    if pick < settings.repetitive_probability:
        period = int(rng.integers(6, 25))
        tile = bank.crop(rng, period, int(period * rng.uniform(1.0, 2.0)))
        reps = (height // tile.shape[0] + 1, width // tile.shape[1] + 1, 1)
        return np.ascontiguousarray(np.tile(tile, reps)[:height, :width])
    return bank.crop(rng, height, width)


def _shape_params(rng: np.random.Generator, shape: str) -> dict:
    if shape == "ellipse":
        return {"a": rng.uniform(0.35, 1.0), "b": rng.uniform(0.35, 1.0)}
    if shape in ("blob", "ring"):
        harmonics = [(k, rng.uniform(0.0, 0.25) / k, rng.uniform(0, 2 * np.pi)) for k in range(2, 6)]
        return {"harmonics": harmonics, "hole": rng.uniform(0.3, 0.7)}
    if shape == "polygon":
        corners = int(rng.integers(3, 8))
        angles = np.sort(rng.uniform(0, 2 * np.pi, corners))
        # Convex polygon given by its edges' outward normals and offsets.
        edges = [(float(np.cos(a)), float(np.sin(a)), float(rng.uniform(0.45, 0.9))) for a in angles]
        edges += [(float(np.cos(a)), float(np.sin(a)), 1.0) for a in np.linspace(0, 2 * np.pi, 4, endpoint=False)]
        return {"edges": edges}
    if shape == "rectangle":
        return {"a": rng.uniform(0.3, 1.0), "b": rng.uniform(0.2, 1.0)}
    if shape == "bar":
        return {"half_width": rng.uniform(0.8, 3.5)}
    raise ValueError(shape)


class _Scene:
    def __init__(self, rng: np.random.Generator, height: int, width: int, bank: TextureBank | None, settings: FlyingSettings):
        self.h, self.w = height, width
        self.cx, self.cy = width / 2.0, height / 2.0
        self.static = rng.random() < settings.static_probability
        lo, hi = settings.background_disparity_fraction
        self.surfaces: list[Surface] = []
        self.motions: list[_Motion] = []
        # Background: up to three planes; each pixel sees the nearest (a concave corner, like a room).
        for index in range(int(rng.choice([1, 2, 3], p=[0.4, 0.4, 0.2]))):
            d_mid = width * float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
            slope = 0.25 * d_mid / width
            tex = _texture(rng, bank, int(height * 1.6), int(width * 1.6), settings, allow_plain=index > 0)
            self.surfaces.append(Surface(
                d0=d_mid, b=float(rng.uniform(-slope, slope)) if index == 0 else float(rng.uniform(-3, 3) * slope),
                c=float(rng.uniform(-slope, 2 * slope)) if index == 0 else float(rng.uniform(-3, 3) * slope),
                q=0.0, x0=self.cx + rng.uniform(-0.3, 0.3) * width, y0=self.cy + rng.uniform(-0.3, 0.3) * height,
                theta=float(rng.uniform(-0.3, 0.3)), size=np.inf, shape="background", shape_params={}, texture=tex,
                texel=float(np.exp(rng.uniform(np.log(0.7), np.log(1.6)))), tex_offset=(tex.shape[1] / 2, tex.shape[0] / 2)))
            self.motions.append(_Motion())
        background_top = max(s.d0 for s in self.surfaces)
        top = settings.max_disparity_fraction * width
        for _ in range(int(rng.integers(settings.min_objects, settings.max_objects + 1))):
            shape = "bar" if rng.random() < settings.bar_probability else str(rng.choice(SHAPES[:-1]))
            d0 = background_top + 2.0 + (top - background_top - 2.0) * float(rng.random() ** 1.5)
            size = float(height * (rng.uniform(0.08, 0.5) if shape == "bar" else np.exp(rng.uniform(np.log(0.08), np.log(0.6)))))
            slope_limit = 0.35 if shape != "bar" else 0.1
            b, c = rng.uniform(-slope_limit, slope_limit, 2) * min(1.0, d0 / (0.1 * width))
            # Curvature: at most +-15 % of d0 at the rim, and an x-slope that stays below 0.3.
            kappa = float(rng.uniform(-0.15, 0.15)) if shape != "bar" else 0.0
            q = kappa * d0 / size**2
            q = float(np.clip(q, -0.15 / (1.5 * size), 0.15 / (1.5 * size)))
            texel = float(np.exp(rng.uniform(np.log(0.6), np.log(2.0))))
            tex_side = int(min(640, max(32, 3.2 * size / texel)))
            tex = _texture(rng, bank, tex_side, tex_side, settings)
            self.surfaces.append(Surface(
                d0=float(d0), b=float(b), c=float(c), q=q, x0=float(rng.uniform(-0.1, 1.1) * width),
                y0=float(rng.uniform(-0.1, 1.1) * height), theta=float(rng.uniform(0, 2 * np.pi)), size=size, shape=shape,
                shape_params=_shape_params(rng, shape), texture=tex, texel=texel, tex_offset=(tex_side / 2, tex_side / 2)))
            speed = settings.object_speed_fraction * width
            self.motions.append(_Motion(
                vx=float(rng.normal(0, speed)), vy=float(rng.normal(0, speed * 0.6)), growth=float(np.exp(rng.normal(0, 0.02))),
                spin=float(rng.normal(0, 0.03)), tilt_b=float(rng.normal(0, 0.004)), tilt_c=float(rng.normal(0, 0.004))))
        pan = settings.camera_pan_fraction * width
        self.pan = (float(rng.normal(0, pan)), float(rng.normal(0, pan * 0.5)))
        self.zoom = float(1.0 + rng.uniform(-0.3, 1.0) * settings.max_zoom_per_frame) if rng.random() < 0.5 else 1.0
        if self.static:
            self.pan, self.zoom = (0.0, 0.0), 1.0
            self.motions = [_Motion() for _ in self.motions]
        self.top = top

    def advance(self) -> None:
        """Move everything by one frame: objects by their own motion, then the camera."""
        for surface, motion in zip(self.surfaces, self.motions):
            if np.isfinite(surface.size):
                ratio = motion.growth
                if surface.d0 * ratio > self.top * 1.15 or surface.d0 * ratio < 1.0:
                    motion.growth = ratio = 1.0 / ratio  # turn back before leaving the disparity range
                surface.d0 *= ratio
                surface.size *= ratio
                surface.q /= ratio
                surface.texel *= ratio
                surface.x0 += motion.vx
                surface.y0 += motion.vy
                surface.theta += motion.spin
                surface.b = float(np.clip(surface.b + motion.tilt_b, -0.35, 0.35))
                surface.c = float(np.clip(surface.c + motion.tilt_c, -0.35, 0.35))
            surface.x0 += self.pan[0]
            surface.y0 += self.pan[1]
            # Camera forward motion as a scaling about the image centre (disparity, position, size).
            s = self.zoom
            surface.x0 = self.cx + (surface.x0 - self.cx) * s
            surface.y0 = self.cy + (surface.y0 - self.cy) * s
            surface.d0 *= s
            surface.q /= s
            surface.texel *= s
            if np.isfinite(surface.size):
                surface.size *= s


def _render(surfaces: list[Surface], h: int, w: int, view: str):
    zbuf = np.full((h, w), -np.inf, np.float32)
    ids = np.full((h, w), -1, np.int32)
    image = np.zeros((h, w, 3), np.float32)
    for index, surface in enumerate(surfaces):
        radius, (d_lo, d_hi) = surface.bounds()
        if np.isfinite(radius):
            shift = (0.0, 0.0) if view == "left" else (d_hi, d_lo)
            x_lo = int(max(0, np.floor(surface.x0 - radius - shift[0])))
            x_hi = int(min(w, np.ceil(surface.x0 + radius - shift[1]) + 1))
            y_lo = int(max(0, np.floor(surface.y0 - radius)))
            y_hi = int(min(h, np.ceil(surface.y0 + radius) + 1))
            if x_lo >= x_hi or y_lo >= y_hi:
                continue
        else:
            x_lo, x_hi, y_lo, y_hi = 0, w, 0, h
        yy, xx = np.mgrid[y_lo:y_hi, x_lo:x_hi].astype(np.float64)
        x_left = xx if view == "left" else surface.left_x(xx, yy)
        d = surface.disparity(x_left, yy)
        visible = surface.mask(x_left, yy) & (d > zbuf[y_lo:y_hi, x_lo:x_hi]) & (d > 0)
        if not visible.any():
            continue
        u, v = surface.texcoords(x_left, yy)
        colour = cv2.remap(surface.texture, u, v, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
        window = (slice(y_lo, y_hi), slice(x_lo, x_hi))
        zbuf[window] = np.where(visible, d, zbuf[window])
        ids[window] = np.where(visible, index, ids[window])
        image[window] = np.where(visible[..., None], colour, image[window])
    return image, zbuf, ids


def generate_flying_clip(seed: int, height: int = 256, width: int = 512, frames: int = 10, bank: TextureBank | None = None,
                         settings: FlyingSettings | None = None) -> StereoClip:
    """A reproducible flying-objects clip: the same (seed, size, frames, bank, settings) gives identical arrays.

    Without a bank every texture is procedural (tests; the shipped generator is always given one)."""
    if height < 16 or width < 16 or frames < 1:
        raise ValueError(f"clip size must be at least 16x16 with 1 frame, got {height}x{width}, {frames} frames")
    settings = settings or FlyingSettings()
    rng = np.random.default_rng([seed, 7])
    scene = _Scene(rng, height, width, bank, settings)
    lefts, rights, disps, valids = [], [], [], []
    xs = np.arange(width, dtype=np.float32)[None, :]
    rows = np.arange(height)[:, None].repeat(width, 1)
    for t in range(frames):
        if t:
            scene.advance()
        left, d_left, id_left = _render(scene.surfaces, height, width, "left")
        right, _, id_right = _render(scene.surfaces, height, width, "right")
        x_right = np.rint(xs - d_left).astype(np.int64)
        inside = (x_right >= 0) & (x_right < width)
        same_surface = id_right[rows, np.clip(x_right, 0, width - 1)] == id_left
        lefts.append(np.clip(np.rint(left), 0, 255).astype(np.uint8))
        rights.append(np.clip(np.rint(right), 0, 255).astype(np.uint8))
        disps.append(np.where(np.isfinite(d_left), d_left, 0).astype(np.float32))
        valids.append(inside & same_surface & (d_left > 0))
    return StereoClip(
        left=np.stack(lefts), right=np.stack(rights), disparity=np.stack(disps), valid=np.stack(valids), seed=int(seed),
        meta={"generator": "flying", "height": height, "width": width, "frames": frames, "static": scene.static,
              "objects": len(scene.surfaces)},
    )
