"""Dead-leaves textures: surfaces painted by occluding discs whose radii follow a power law.

The dead-leaves model (Matheron; Lee, Mumford and Huang 2001) reproduces the scale statistics of natural images:
discs of density proportional to r^-3 make the picture look alike at every scale, with sharp occlusion edges
and flat patches of every size, as real surfaces have. No candidate confidence has trained on such textures
(the head learnt on photographs and value noise), so clips painted with them are held out by how they are made,
not only by their seeds (docs/experiments.md, confidence-families-unseen-parts).
"""

from __future__ import annotations

import cv2
import numpy as np


def dead_leaves_texture(rng: np.random.Generator, height: int, width: int, min_radius: float = 1.0,
                        max_radius_fraction: float = 0.3, leaves_per_pixel: float = 0.15) -> np.ndarray:
    """HxWx3 float32 in 0..255: flat-coloured discs painted in random order (the last painted is the nearest) on a
    flat first coat. At the default density a pixel is covered about four times over, so 1-2 % stays first coat."""
    if height < 1 or width < 1:
        raise ValueError(f"texture size must be positive, got {height}x{width}")
    max_radius = max(min_radius * 2.0, max_radius_fraction * max(height, width))
    count = max(8, int(leaves_per_pixel * height * width))
    # Inverse CDF of p(r) ~ r^-3 on [min_radius, max_radius].
    u = rng.random(count)
    a, b = min_radius ** -2, max_radius ** -2
    radii = (a - u * (a - b)) ** -0.5
    centres = rng.uniform([0, 0], [width, height], (count, 2))
    # Natural surfaces vary mostly in brightness: a grey level with a weak tint, not saturated random colours.
    colours = np.clip(rng.uniform(15, 240, (count + 1, 1)) * rng.normal(1.0, 0.15, (count + 1, 3)), 0, 255)
    canvas = np.empty((height, width, 3), np.float32)
    canvas[:] = colours[-1]
    centres = np.rint(centres).astype(int).tolist()
    radii = np.maximum(1, np.rint(radii)).astype(int).tolist()
    for (x, y), r, colour in zip(centres, radii, colours.tolist()):
        cv2.circle(canvas, (x, y), r, colour, -1, cv2.LINE_8)
    return canvas
