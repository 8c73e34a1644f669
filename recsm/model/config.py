"""RecSM configuration: every architectural choice is data, and presets are named instances."""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any

from .analytic_confidence import AnalyticConfidenceConfig

# Paper, table 3: residual range R per SCS, as (small 1/16, medium 1/8, large 1/4) in pixels of
# each branch's own scale, so every branch of SCS_1 covers +-64 px at full resolution.
PAPER_RESIDUAL_RANGES: tuple[tuple[int, int, int], ...] = ((4, 8, 16), (2, 4, 8), (1, 2, 4))

BRANCH_NAMES = ("small", "medium", "large")
BRANCH_STRIDES = (16, 8, 4)

# ImageNet statistics; the graph takes RGB in 0..255 and normalises internally.
IMAGE_MEAN = (0.485, 0.456, 0.406)
IMAGE_STD = (0.229, 0.224, 0.225)


# Fields of experiments that did not ship (docs/experiments.md): a stored config may carry them, at the value
# every shipped model has; any other value needs the code of the commit that had it.
RETIRED_FIELDS = {"dom_photometric": True, "dom_image_detail": False, "keyframe_steps": 0}


@dataclass(frozen=True)
class BackboneConfig:
    """Feature pyramid: a trunk with outputs at 1/4, 1/8, 1/16 (and 1/32 for ResNet-50) + FPN.

    trunk "resnet": residual stages written here (block, stem, stage_channels, stage_blocks); "lite0": the blocks
    of EfficientNet-Lite0 (efficientnet_lite0.py, ImageNet weights) on the image downsampled by lite0_input_scale,
    the outputs of blocks lite0_taps feeding 1/4, 1/8 and 1/16."""

    trunk: str = "resnet"
    block: str = "basic"  # "basic" (two 3x3) or "bottleneck" (ResNet-50 style, expansion 4)
    stem: str = "conv3x2"  # "conv3x2": two stride-2 3x3 convs; "conv7_pool": ResNet's 7x7 s2 + max-pool
    stem_channels: int = 32
    stage_channels: tuple[int, ...] = (32, 48, 64)  # width per stage (before bottleneck expansion)
    stage_blocks: tuple[int, ...] = (1, 2, 2)
    fpn_channels: int = 32
    lite0_taps: tuple[int, ...] = (0, 2, 4)  # on a half-size input: 16 channels at 1/4, 24 at 1/8, 40 at 1/16
    lite0_input_scale: int = 2

    def __post_init__(self) -> None:
        if self.trunk not in ("resnet", "lite0"):
            raise ValueError(f"backbone trunk must be 'resnet' or 'lite0', got {self.trunk!r}")
        if self.trunk == "lite0":
            from .efficientnet_lite0 import block_strides

            strides = block_strides()
            if len(self.lite0_taps) != 3 or any(not 0 <= t < len(strides) for t in self.lite0_taps) or [
                    strides[t] * self.lite0_input_scale for t in self.lite0_taps] != [4, 8, 16]:
                raise ValueError(f"lite0_taps {self.lite0_taps} at input scale 1/{self.lite0_input_scale} must be three blocks "
                                 "whose outputs lie at 1/4, 1/8 and 1/16 of the image")

    @property
    def stride(self) -> int:
        """Coarsest stride of the pyramid's outputs: 16 for Lite0's taps, else 4 * 2 ** (number of stages - 1)."""
        return 16 if self.trunk == "lite0" else 4 * 2 ** (len(self.stage_channels) - 1)


@dataclass(frozen=True)
class RecSMConfig:
    preset: str = "lite"
    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    num_scs: int = 3
    # Per SCS: (small, medium, large). SCS beyond the table repeat its last row.
    residual_ranges: tuple[tuple[int, int, int], ...] = PAPER_RESIDUAL_RANGES
    max_disparity: int = 192
    # 2-D cost aggregation width of each MREM's branches, per SCS; SCS beyond the tuple repeat its last.
    aggregation_channels: tuple[int, ...] = (32,)
    aggregation_layers: int = 3
    attention_channels: int = 16
    dom_channels: int = 16
    dom_dilations: tuple[int, ...] = (1, 2, 4, 8, 1, 1)
    # The first dom_image_blocks dilated blocks see only the left image: once per frame, not per SCS.
    dom_image_blocks: int = 0
    # Weight of a fixed joint-bilateral term in the convex upsampler's weight logits (colour_distances in
    # convex_upsample.py): a full-resolution pixel prefers the neighbour cells of its own colour. 0: off.
    upsample_guidance: float = 0.0
    # Weight of a fixed photometric term in the output's convex-upsampler logits (match_costs in
    # convex_upsample.py): a full-resolution pixel prefers the neighbour cells whose disparity the right view
    # confirms around it, scored at half resolution. It shapes only the disparity a user sees; the recursion's
    # state is the same estimate upsampled without it (model.step() returns both). Needs recursion_state="coarse"
    # and dom_stride=4 (the upsampler then sees whole disparities, not residuals). 0: off.
    upsample_photometric: float = 0.0
    # The DOM runs at full resolution / dom_stride; full-resolution convolutions dominate CPU time.
    dom_stride: int = 2
    # How the DOM's residual returns to full resolution: "bilinear" or "convex" (learned, RAFT).
    dom_upsample: str = "bilinear"
    # What an SCS's output is built from. "full": the full-resolution context plus upsampled residuals,
    # so the context's detail finer than the residual scale passes through unchanged, frame after frame.
    # "coarse": the upsampled coarse estimate (pooled context + residuals); detail below that scale is
    # drawn again from the image by the upsampler every step, so the recursion cannot accumulate it.
    recursion_state: str = "full"
    keyframe_channels: int = 32
    # Width of the confidence head (confidence.py) on the last SCS's DOM pass; 0: no head, no confidence output.
    confidence_channels: int = 0
    # What the graphs' confidence output is: "head" (the learned head above; none when it has 0 channels) or
    # "analytic" (analytic_confidence.py's photometric + gradient map with the constants of `analytic`).
    confidence_map: str = "head"
    analytic: AnalyticConfidenceConfig = field(default_factory=AnalyticConfidenceConfig)
    # Loss (paper section 4.2): per-branch weights, per-SCS weights, weight of each DOM output.
    branch_loss_weights: tuple[float, float, float] = (0.5, 0.7, 0.9)
    scs_loss_weights: tuple[float, ...] = (0.5, 0.7, 0.9)
    dom_loss_weight: float = 1.0

    def __post_init__(self) -> None:
        if self.num_scs < 1:
            raise ValueError(f"num_scs must be >= 1, got {self.num_scs}")
        if not self.residual_ranges or any(len(r) != 3 or min(r) < 1 for r in self.residual_ranges):
            raise ValueError(f"residual_ranges must be rows of 3 positive ints, got {self.residual_ranges}")
        if not self.aggregation_channels or any(not isinstance(c, int) or c < 1 for c in self.aggregation_channels):
            raise ValueError(f"aggregation_channels must be positive ints, one per SCS, got {self.aggregation_channels}")
        if not isinstance(self.confidence_channels, int) or self.confidence_channels < 0:
            raise ValueError(f"confidence_channels must be an int >= 0 (0: no head), got {self.confidence_channels!r}")
        if self.confidence_map not in ("head", "analytic"):
            raise ValueError(f"confidence_map must be 'head' or 'analytic', got {self.confidence_map!r}")
        if self.max_disparity % 16 or self.max_disparity <= 0:
            raise ValueError(f"max_disparity must be a positive multiple of 16, got {self.max_disparity}")
        if self.dom_stride not in (1, 2, 4):
            raise ValueError(f"dom_stride must be 1, 2 or 4, got {self.dom_stride}")
        if not 0 <= self.dom_image_blocks <= len(self.dom_dilations):
            raise ValueError(f"dom_image_blocks must be between 0 and len(dom_dilations)={len(self.dom_dilations)}, got {self.dom_image_blocks}")
        if self.recursion_state not in ("full", "coarse"):
            raise ValueError(f"recursion_state must be 'full' or 'coarse', got {self.recursion_state!r}")
        if self.dom_upsample not in ("bilinear", "convex"):
            raise ValueError(f"dom_upsample must be 'bilinear' or 'convex', got {self.dom_upsample!r}")
        for name in ("upsample_guidance", "upsample_photometric"):  # the upsampler's fixed terms' weights
            weight = getattr(self, name)
            if not (math.isfinite(weight) and weight >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {weight}")
        if self.upsample_guidance and (self.dom_upsample != "convex" or self.dom_stride == 1):
            raise ValueError("upsample_guidance needs dom_upsample='convex' and dom_stride > 1 (it weighs the convex upsampler's "
                             f"neighbours); got dom_upsample={self.dom_upsample!r}, dom_stride={self.dom_stride}: pass upsample_guidance=0 with them")
        # Only where the DOM upsamples the whole coarse estimate (the coarse state at the MREM's finest scale) does the
        # upsampler see disparities, which the term scores, rather than residuals.
        finest = BRANCH_STRIDES[-1]
        if self.upsample_photometric and (self.dom_upsample != "convex" or self.dom_stride != finest or self.recursion_state != "coarse"):
            raise ValueError(f"upsample_photometric needs dom_upsample='convex', dom_stride={finest} and recursion_state='coarse' (it "
                             f"scores the disparities of the convex upsampler's neighbours); got dom_upsample={self.dom_upsample!r}, "
                             f"dom_stride={self.dom_stride}, recursion_state={self.recursion_state!r}: pass upsample_photometric=0 with them")

    # --- derived facts -------------------------------------------------------------------------
    def range_for(self, scs_index: int) -> tuple[int, int, int]:
        """(small, medium, large) residual range of SCS number scs_index (0-based)."""
        rows = self.residual_ranges
        return tuple(rows[min(scs_index, len(rows) - 1)])  # type: ignore[return-value]

    def aggregation_width(self, scs_index: int) -> int:
        """Aggregation channels of SCS number scs_index (0-based)."""
        widths = self.aggregation_channels
        return widths[min(scs_index, len(widths) - 1)]

    def scs_weight(self, scs_index: int) -> float:
        weights = self.scs_loss_weights
        return weights[min(scs_index, len(weights) - 1)]

    @property
    def size_multiple(self) -> int:
        """H and W must be multiples of this (the coarsest feature stride)."""
        return max(16, self.backbone.stride)

    # --- presets and serialisation ------------------------------------------------------------
    @staticmethod
    def preset_names() -> tuple[str, ...]:
        return tuple(_PRESETS)

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> "RecSMConfig":
        if name not in _PRESETS:
            raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(_PRESETS)}")
        return dataclasses.replace(_PRESETS[name], **overrides)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "RecSMConfig":
        data = dict(data)
        for name, shipped in RETIRED_FIELDS.items():
            if name in data:
                value = data.pop(name)
                if value != shipped:
                    raise ValueError(f"{name}={value!r}: an experiment removed from the toolkit (docs/experiments.md names the "
                                     "commit that still has it)")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown RecSMConfig fields: {', '.join(sorted(unknown))}")
        backbone = BackboneConfig(**_tuplify(data.pop("backbone", {})))
        analytic = AnalyticConfidenceConfig(**data.pop("analytic", {}))
        if isinstance(data.get("aggregation_channels"), int):  # configs stored before widths were per SCS
            data["aggregation_channels"] = (data["aggregation_channels"],)
        return cls(backbone=backbone, analytic=analytic, **_tuplify(data))

    @classmethod
    def from_json(cls, text: str) -> "RecSMConfig":
        return cls.from_dict(json.loads(text))


def _tuplify(data: dict[str, Any]) -> dict[str, Any]:
    """JSON turns tuples into lists; frozen configs compare equal only with tuples."""

    def convert(value: Any) -> Any:
        if isinstance(value, list):
            return tuple(convert(v) for v in value)
        return value

    return {k: convert(v) for k, v in data.items()}


_PRESETS: dict[str, RecSMConfig] = {
    # As in the paper: ResNet-50 bottleneck stages [3, 4, 6, 3] + FPN.
    "paper": RecSMConfig(
        preset="paper",
        backbone=BackboneConfig(
            block="bottleneck",
            stem="conv7_pool",
            stem_channels=64,
            stage_channels=(64, 128, 256, 512),
            stage_blocks=(3, 4, 6, 3),
            fpn_channels=128,
        ),
        aggregation_channels=(64,),
        aggregation_layers=4,
        attention_channels=32,
        dom_channels=32,
        dom_stride=1,
        keyframe_channels=64,
        confidence_channels=16,
    ),
    # Sized for a 2-core CPU: the DOM at 1/4 with convex upsampling, four of its six blocks on the image
    # alone, once per frame (see dom.py). SCS 2 and 3 search a half and a quarter of SCS 1's range and
    # aggregate it at half SCS 1's width.
    # The recursion's state is the 1/4 estimate (recursion_state="coarse"): a ±0.01 px seed perturbation
    # then dies out where the full-resolution state let it grow. The convex upsampler's weights carry a fixed
    # joint-bilateral term (upsample_guidance): it sharpens real edges without training. The photometric term
    # (upsample_photometric) settles each depth edge of the shown output by the right view; the state stays
    # without it, where it would amplify a seed difference (docs/design.md).
    "lite": RecSMConfig(preset="lite", aggregation_channels=(32, 16), dom_stride=4, dom_upsample="convex",
                        dom_dilations=(1, 2, 4, 8, 2, 1), dom_image_blocks=4, recursion_state="coarse",
                        upsample_guidance=2.0, upsample_photometric=32.0, confidence_channels=8),
    # lite with ImageNet-trained features (docs/design.md, issue 37): the first five blocks of EfficientNet-Lite0 on
    # the half-size image give 1/4, 1/8 and 1/16 for about 0.4x the lite pyramid's time; the rest is lite's, so
    # a run can start from the shipped lite weights (every module but the features) and the trunk's ImageNet weights.
    "cpu": RecSMConfig(preset="cpu", backbone=BackboneConfig(trunk="lite0"), aggregation_channels=(32, 16), dom_stride=4,
                       dom_upsample="convex", dom_dilations=(1, 2, 4, 8, 2, 1), dom_image_blocks=4, recursion_state="coarse",
                       upsample_guidance=2.0, upsample_photometric=32.0, confidence_channels=8),
    # The smallest network that still runs every module; for tests.
    "tiny": RecSMConfig(
        preset="tiny",
        backbone=BackboneConfig(
            stem_channels=8, stage_channels=(8, 12, 16), stage_blocks=(1, 1, 1), fpn_channels=8
        ),
        aggregation_channels=(8, 4),
        aggregation_layers=1,
        attention_channels=4,
        dom_channels=4,
        dom_dilations=(1, 2, 4, 8, 1, 1),
        keyframe_channels=8,
        dom_stride=4,
        dom_upsample="convex",
        dom_image_blocks=4,
        recursion_state="coarse",
        upsample_guidance=2.0,
        confidence_channels=4,
    ),
}

