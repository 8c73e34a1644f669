"""Feature pyramid shared by the left and right views: residual CNN stages + FPN.

Outputs maps at 1/16 (small), 1/8 (medium) and 1/4 (large). The `paper` preset builds ResNet-50
(bottleneck stages [3, 4, 6, 3], written here because torchvision does not import beside our torch
wheel); `lite` and `tiny` build narrow basic-block networks with the same strides; `cpu` takes the
first blocks of EfficientNet-Lite0 on a half-size image (efficientnet_lite0.py), ImageNet-trained.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import BackboneConfig
from .efficientnet_lite0 import Lite0Trunk


def conv_bn_relu(cin: int, cout: int, kernel: int = 3, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    padding = dilation * (kernel // 2)
    return nn.Sequential(
        nn.Conv2d(cin, cout, kernel, stride, padding, dilation=dilation, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, cin: int, width: int, stride: int = 1):
        super().__init__()
        cout = width * self.expansion
        self.conv1 = conv_bn_relu(cin, width, 3, stride)
        self.conv2 = nn.Sequential(nn.Conv2d(width, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout))
        self.shortcut = _shortcut(cin, cout, stride)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.conv2(self.conv1(x)) + self.shortcut(x))


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, cin: int, width: int, stride: int = 1):
        super().__init__()
        cout = width * self.expansion
        self.reduce = conv_bn_relu(cin, width, 1)
        self.conv = conv_bn_relu(width, width, 3, stride)
        self.expand = nn.Sequential(nn.Conv2d(width, cout, 1, bias=False), nn.BatchNorm2d(cout))
        self.shortcut = _shortcut(cin, cout, stride)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.expand(self.conv(self.reduce(x))) + self.shortcut(x))


def _shortcut(cin: int, cout: int, stride: int) -> nn.Module:
    if stride == 1 and cin == cout:
        return nn.Identity()
    return nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))


class FeaturePyramid(nn.Module):
    """Images (already normalised) -> {"small": 1/16, "medium": 1/8, "large": 1/4} features."""

    def __init__(self, cfg: BackboneConfig):
        super().__init__()
        self.trunk, self.input_scale = None, 1
        if cfg.trunk == "lite0":
            self.trunk, self.input_scale = Lite0Trunk(max(cfg.lite0_taps), tuple(cfg.lite0_taps)), cfg.lite0_input_scale
            self._add_fpn(self.trunk.tap_channels, cfg.fpn_channels)
            return
        if len(cfg.stage_channels) not in (3, 4) or len(cfg.stage_blocks) != len(cfg.stage_channels):
            raise ValueError("backbone needs 3 or 4 stages (1/4, 1/8, 1/16[, 1/32]) with a block count each")
        block = {"basic": BasicBlock, "bottleneck": Bottleneck}[cfg.block]
        if cfg.stem == "conv7_pool":
            self.stem = nn.Sequential(
                nn.Conv2d(3, cfg.stem_channels, 7, 2, 3, bias=False),
                nn.BatchNorm2d(cfg.stem_channels),
                nn.ReLU(inplace=True),
                nn.MaxPool2d(3, 2, 1),
            )
        elif cfg.stem == "conv3x2":
            self.stem = nn.Sequential(
                conv_bn_relu(3, cfg.stem_channels // 2, 3, 2), conv_bn_relu(cfg.stem_channels // 2, cfg.stem_channels, 3, 2)
            )
        else:
            raise ValueError(f"unknown stem {cfg.stem!r}")

        stages, cin = [], cfg.stem_channels
        out_channels = []
        for index, (width, count) in enumerate(zip(cfg.stage_channels, cfg.stage_blocks)):
            layers = []
            for j in range(count):
                stride = 2 if (index > 0 and j == 0) else 1
                layers.append(block(cin, width, stride))
                cin = width * block.expansion
            stages.append(nn.Sequential(*layers))
            out_channels.append(cin)
        self.stages = nn.ModuleList(stages)
        self._add_fpn(out_channels, cfg.fpn_channels)

    def _add_fpn(self, out_channels: list[int], channels: int) -> None:
        # FPN: 1x1 laterals, top-down nearest upsampling, 3x3 smoothing on the three outputs.
        self.laterals = nn.ModuleList(nn.Conv2d(c, channels, 1) for c in out_channels)
        self.smooth = nn.ModuleList(conv_bn_relu(channels, channels) for _ in range(3))
        self.channels = channels

    def trunk_maps(self, images: torch.Tensor) -> list[torch.Tensor]:
        """The trunk's outputs, fine to coarse (1/4, 1/8, 1/16[, 1/32])."""
        if self.trunk is not None:
            return self.trunk(F.avg_pool2d(images, self.input_scale) if self.input_scale > 1 else images)
        x = self.stem(images)
        maps = []
        for stage in self.stages:
            x = stage(x)
            maps.append(x)
        return maps

    def forward(self, images: torch.Tensor) -> dict[str, torch.Tensor]:
        maps = self.trunk_maps(images)
        top = self.laterals[-1](maps[-1])
        fused = [top]
        for lateral, feature in zip(reversed(self.laterals[:-1]), reversed(maps[:-1])):
            top = lateral(feature) + F.interpolate(top, size=feature.shape[-2:], mode="nearest")
            fused.append(top)
        fused = fused[::-1]  # fine to coarse: 1/4, 1/8, 1/16[, 1/32]
        large, medium, small = (s(f) for s, f in zip(self.smooth, fused[:3]))
        return {"small": small, "medium": medium, "large": large}


def near_zero_(conv: nn.Conv2d, std: float = 1e-3) -> None:
    """Initialise an output layer so the module starts as (almost) the identity.

    Not exactly zero: a zero layer blocks the gradient of everything before it for the first
    step, and stacked zero layers (attention -> logits) block it for several.
    """
    nn.init.normal_(conv.weight, std=std)
    nn.init.zeros_(conv.bias)
