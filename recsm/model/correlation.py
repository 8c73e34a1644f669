"""Correlation of left and right features for rectified stereo: computed once per frame, looked up per SCS.

A rectified match lies on the same row, so every correlation any branch can ask for is an entry of
the row-wise volume V[b, y, x, j] = <left(x, y), right(j, y)> / C (the idea of RAFT-Stereo's
correlation pyramid). Each residual branch then needs only a gather of 2R+2 scalars per pixel,
not 2R+2 feature vectors: the per-SCS cost of the search does not depend on the feature width.

Only a band of that volume is ever read: the model's disparities lie in 0..max_disparity, so pixel
x looks at columns j in [x - d_max - R - 1, x - d_min + R + 1]. The volume is computed for tiles of
T pixels against the window of right columns their band covers (one batched matrix product), so
its cost grows with the pixels and not with the square of the width, and it is small enough to
stay in cache for the lookups. Right columns outside the image are zero, so a candidate beyond the
image edge reads zero. A disparity outside the band [lowest, highest] is looked up as the nearest
band edge; inside it the values are exactly those of correlating left features with right
features sampled at x - d - r with linear interpolation.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import torch
import torch.nn.functional as F

from .warp import match_positions


@dataclass(frozen=True)
class CorrelationBand:
    """Which part of the row volume a scale needs: disparities lowest..highest (pixels of that scale),
    searched with radii up to `radius`."""

    lowest: int
    highest: int
    radius: int

    @property
    def reach_left(self) -> int:
        """Columns left of x the band can read: x - highest - 1 - radius."""
        return self.highest + 1 + self.radius

    def window(self, tile: int) -> int:
        """Right columns a tile of `tile` pixels reads."""
        return tile + (self.highest - self.lowest) + 2 * self.radius + 2


@dataclass
class RowVolume:
    """values[b, y, x, m] = <left(x, y), right(t(x) - band.reach_left + m, y)> / C, t(x) = tile * (x // tile);
    zero where that right column is outside the image."""

    values: torch.Tensor  # [B, H, W, band.window(tile)]
    band: CorrelationBand
    tile: int


@lru_cache(maxsize=None)
def choose_tile(width: int, band: CorrelationBand) -> int:
    """A divisor of the width near the band's own width: smaller tiles compute less, more tiles cost more graph nodes."""
    target = band.window(0)
    divisors = [t for t in range(1, width + 1) if width % t == 0]
    return min(divisors, key=lambda t: (abs(t - target), -t))


def all_pairs_correlation(left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    """left [B, C, H, W], right [B, C, H, W'] -> [B, H, W, W'], entry [b, y, x, j] = mean_c left[b, c, y, x] * right[b, c, y, j]."""
    return torch.matmul(left.permute(0, 2, 3, 1), right.permute(0, 2, 1, 3)) / left.shape[1]


def row_correlation(left: torch.Tensor, right: torch.Tensor, band: CorrelationBand, tiled: bool = True) -> RowVolume:
    """left, right [B, C, H, W] features of one scale -> the banded row volume.

    tiled=False makes the whole row one tile (a volume as wide as the padded row): what a graph with
    a symbolic width needs, since the tiles are sliced at sizes fixed when the graph is traced."""
    b, c, h, w = left.shape
    tile = choose_tile(w, band) if tiled else w
    window = band.window(tile)
    tiles = w // tile
    # Zero columns: reach_left on the left, and on the right what the last tile's window needs
    # beyond the row (window - tile - reach_left, the same for every tile size).
    right = F.pad(right, (band.reach_left, band.radius + 1 - band.lowest))
    if tiles == 1:  # the padded row is the one window
        return RowVolume(all_pairs_correlation(left, right), band, tile)
    windows = torch.stack([right[..., t * tile : t * tile + window] for t in range(tiles)], dim=3)  # [B, C, H, n, window]
    left_tiles = left.reshape(b, c, h, tiles, tile).permute(0, 2, 3, 4, 1)  # [B, H, n, T, C]
    values = torch.matmul(left_tiles, windows.permute(0, 2, 3, 1, 4)) / c  # [B, H, n, T, window]
    return RowVolume(values.reshape(b, h, w, window), band, tile)


def residual_offsets(radius: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """Offsets r of the residual cost volume, in the channel order residual_cost_volume returns.

    The order is descending (R .. -R): that is the order in which the shared integer columns line
    up, so no flip is needed in the graph.
    """
    return torch.arange(radius, -radius - 1, -1, device=device, dtype=dtype)


def residual_cost_volume(volume: RowVolume, disparity: torch.Tensor, radius: int) -> torch.Tensor:
    """Correlation of each left pixel with the right image at x - (d + r), r in [-R, R].

    volume: row_correlation at this scale; disparity: [B, 1, H, W] at this scale.
    Returns [B, 2R+1, H, W], channel j holding the offset residual_offsets(R)[j].

    All candidates x - d - r share the fractional part of x - d, so 2R+2 integer columns are looked
    up once and each candidate is the blend of two neighbours (correlation is linear in the right
    feature).
    """
    band = volume.band
    if radius > band.radius:
        raise ValueError(f"radius {radius} is wider than the volume's band (radius {band.radius})")
    width = disparity.shape[-1]
    position = match_positions(disparity.detach().clamp(band.lowest, band.highest))
    base = torch.floor(position)
    weight = position - base  # [B, 1, H, W]
    tile_start = (torch.arange(width, device=disparity.device) // volume.tile) * volume.tile
    # Column base + s of the row sits at window entry base + s + reach_left - tile_start(x).
    first = base.to(torch.int64) + (band.reach_left - tile_start) - radius  # [B, 1, H, W]
    steps = torch.arange(2 * radius + 2, device=disparity.device)
    corr = torch.gather(volume.values, 3, first.permute(0, 2, 3, 1) + steps).permute(0, 3, 1, 2)  # [B, 2R+2, H, W]
    # Candidate r sits between columns base - r and base - r + 1, i.e. steps index R - r and R - r + 1.
    # Blended channels-first: the per-pixel weight then broadcasts over whole contiguous planes.
    return corr[:, : 2 * radius + 1] * (1 - weight) + corr[:, 1:] * weight
