"""RecSM: the recursive video stereo network (paper section 3).

    d_n = SCS_K( ... SCS_1(I_l, I_r, d_{n-1}) ... ),   SCS_i = DOM(MREM_i(I_l, I_r, context_i))

Each SCS has its own MREM (its own residual ranges) and all share one DOM. Every SCS emits a
full-resolution disparity, so a model trained with K = 3 runs with k = 1 or 2 as well.

The keyframe path (no d_{n-1}) starts from the keyframe head's full-range estimate and runs the stack on it.

d_n is the recursion's state. With `upsample_photometric` the disparity a user sees differs from it: the
same step's estimate upsampled with the photometric term (dom.py); `step()` returns both. Without the term
they are one tensor.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from .analytic_confidence import analytic_confidence
from .config import BRANCH_NAMES, BRANCH_STRIDES, IMAGE_MEAN, IMAGE_STD, RecSMConfig
from .confidence import ConfidenceHead, ConfidenceInputs, at_dom_scale
from .correlation import CorrelationBand, row_correlation
from .dom import DOM
from .extractor import FeaturePyramid
from .keyframe import KeyframeHead
from .mrem import MREM


@dataclass
class SCSOutput:
    branches: dict[str, torch.Tensor]  # "small", "medium", "large": MREM estimates, full resolution
    mrem: torch.Tensor  # MREM output (= the large branch), full resolution
    dom: torch.Tensor  # the SCS output
    shown: torch.Tensor | None = None  # what a user sees of it when that differs from dom (the photometric term)


@dataclass
class Intermediates:
    scs: list[SCSOutput]  # one per SCS that ran
    keyframe: torch.Tensor | None = None  # the keyframe head's coarse full-range estimate


@dataclass
class StepResult:
    state: torch.Tensor  # [B,1,H,W] px: the disparity the next frame's step takes as prev_disp
    shown: torch.Tensor  # [B,1,H,W] px: the disparity a user sees (state itself unless the config sets the photometric term)
    confidence: torch.Tensor | None = None  # [B,1,H,W] in 0..1: P(shown within KITTI's rule); None without one
    confidence_inputs: ConfidenceInputs | None = None  # what the head read: kept for training it


class RecSM(nn.Module):
    def __init__(self, cfg: RecSMConfig):
        super().__init__()
        self.cfg = cfg
        self.features = FeaturePyramid(cfg.backbone)
        channels = self.features.channels
        self.mrems = nn.ModuleList(
            MREM(channels, cfg.range_for(i), cfg.aggregation_width(i), cfg.aggregation_layers, cfg.attention_channels,
                 coarse_state=cfg.recursion_state == "coarse")
            for i in range(cfg.num_scs)
        )
        self.dom = DOM(cfg.dom_channels, cfg.dom_dilations, cfg.dom_stride, cfg.max_disparity, cfg.dom_upsample,
                       cfg.dom_image_blocks, cfg.upsample_guidance, cfg.upsample_photometric)
        self.keyframe_head = KeyframeHead(channels, cfg.keyframe_channels, cfg.max_disparity)
        self.confidence_head = (ConfidenceHead(cfg.dom_channels, cfg.confidence_channels, cfg.dom_stride)
                                if cfg.confidence_channels else None)
        # The part of each scale's correlation volume any lookup reads: estimates in 0..max_disparity
        # with the widest radius used at that scale as slack each side (a branch's estimate carries the
        # coarser branches' residuals, which can push it below 0), searched with that radius.
        radii = {name: [cfg.range_for(i)[b] for i in range(cfg.num_scs)] for b, name in enumerate(BRANCH_NAMES)}
        radii["small"].append(self.keyframe_head.radius)
        self.correlation_bands = {}
        for name, stride in zip(BRANCH_NAMES, BRANCH_STRIDES):
            radius = max(radii[name])
            self.correlation_bands[name] = CorrelationBand(lowest=-radius, highest=cfg.max_disparity // stride + radius, radius=radius)
        self.register_buffer("mean", 255.0 * torch.tensor(IMAGE_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", 255.0 * torch.tensor(IMAGE_STD).view(1, 3, 1, 1), persistent=False)

    # --- public API ---------------------------------------------------------------------------
    def forward(self, left: torch.Tensor, right: torch.Tensor, prev_disp: torch.Tensor, k: int | None = None,
                tiled_correlation: bool = True):
        """left/right [B,3,H,W] RGB 0..255, prev_disp [B,1,H,W] px -> the next state [B,1,H,W] px
        (what a user sees too, unless the config sets the photometric term: step() gives both).

        In training mode returns (state, Intermediates) for the loss. tiled_correlation=False
        for a graph traced with symbolic H, W: the correlation's tiles are sliced at sizes fixed
        when a graph is traced.
        """
        self._check_inputs(left, right, prev_disp)
        result, stages = self._run(left, right, prev_disp, self._check_k(k), keep_branches=self.training, tiled=tiled_correlation)
        return (result.state, stages) if self.training else result.state

    def keyframe(self, left: torch.Tensor, right: torch.Tensor, k: int | None = None, tiled_correlation: bool = True):
        """Full-range path for the first frame: needs only the images. Same return convention."""
        self._check_inputs(left, right, None)
        result, stages = self._run(left, right, None, self._check_k(k), keep_branches=self.training, tiled=tiled_correlation)
        return (result.state, stages) if self.training else result.state

    def step(self, left: torch.Tensor, right: torch.Tensor, prev_disp: torch.Tensor | None = None, k: int | None = None,
             tiled_correlation: bool = True) -> StepResult:
        """The state to feed back and the disparity to show, from one run; prev_disp None runs the keyframe path."""
        self._check_inputs(left, right, prev_disp)
        return self._run(left, right, prev_disp, self._check_k(k), keep_branches=False, tiled=tiled_correlation)[0]

    @property
    def has_confidence(self) -> bool:
        """True when a step outputs a confidence: the analytic map, or the learned head."""
        return self.cfg.confidence_map == "analytic" or self.confidence_head is not None

    @property
    def shows_state(self) -> bool:
        """True when what a user sees is the state itself (no display-only term)."""
        return not self.dom.upsample_photometric

    def forward_with_intermediates(self, left, right, prev_disp=None, k: int | None = None):
        """(state, Intermediates) in any mode; prev_disp None runs the keyframe path."""
        self._check_inputs(left, right, prev_disp)
        result, stages = self._run(left, right, prev_disp, self._check_k(k), keep_branches=True)
        return result.state, stages

    # --- internals ----------------------------------------------------------------------------
    def _run(self, left, right, context, k: int, keep_branches: bool, tiled: bool = True):
        left_n = (left - self.mean) / self.std
        right_n = (right - self.mean) / self.std
        # One pass through the shared backbone for both views.
        both = self.features(torch.cat([left_n, right_n], dim=0))
        batch = left.shape[0]
        left_f = {name: f[:batch] for name, f in both.items()}
        # Every correlation any SCS looks up, computed once per frame.
        volumes = {name: row_correlation(f[:batch], f[batch:], self.correlation_bands[name], tiled)
                   for name, f in both.items()}
        stages = Intermediates(scs=[])
        if context is None:
            context = self.keyframe_head(left_f["small"], volumes["small"])
            stages.keyframe = context
        dom_frame = self.dom.prepare(left_n, right_n)
        split = not self.shows_state
        shown, first, kept = None, None, None
        for index, mrem in enumerate(self.mrems[:k]):
            out = mrem(left_f, volumes, context, keep_branches=keep_branches)
            first = out if first is None else first
            last = index == k - 1
            kept = {} if last and self.confidence_head is not None and self.cfg.confidence_map == "head" else None
            refined = self.dom.refine(out, dom_frame, keep=kept)
            if last and split:
                context, shown = self.dom.add_residual(out, refined, dom_frame, sharp=True, shown=True)
            else:
                context = self.dom.add_residual(out, refined, dom_frame, sharp=last)
            if keep_branches:
                # Every SCS is supervised as the graph of its K would emit it: sharp-upsampled, state and shown.
                if last:
                    emitted, emitted_shown = context, shown
                elif split:
                    emitted, emitted_shown = self.dom.add_residual(out, refined, dom_frame, sharp=True, shown=True)
                else:
                    emitted, emitted_shown = self.dom.add_residual(out, refined, dom_frame, sharp=True), None
                stages.scs.append(SCSOutput(branches=out.branches, mrem=out.disparity, dom=emitted, shown=emitted_shown))
        result = StepResult(context, context if shown is None else shown)
        if kept is not None:
            result.confidence_inputs = self._confidence_inputs(first, out, refined, kept["photometric"], context)
            result.confidence = self.confidence_head(result.confidence_inputs)
        elif self.cfg.confidence_map == "analytic":
            result.confidence = analytic_confidence(left, right, result.shown, self.cfg.analytic)
        return result, stages

    def _confidence_inputs(self, first, last, refined, photometric, state) -> ConfidenceInputs:
        """What the confidence head reads of this step (confidence.py), detached: the head never moves the disparity."""
        stride = self.dom.stride
        residual, features = refined
        coarse = last.coarse + residual if last.coarse_state and last.stride == stride else None
        return ConfidenceInputs(
            dom_features=features.detach(), dom_residual=residual.detach(), offset_logits=last.finest_logits.detach(),
            estimate=at_dom_scale(state, coarse, last.stride, stride).detach(),
            mrem_input=at_dom_scale(last.context, last.context_coarse, last.stride, stride).detach(),
            frame_input=at_dom_scale(first.context, first.context_coarse, first.stride, stride).detach(),
            photometric=photometric.detach(), max_disparity=self.cfg.max_disparity / stride)

    def _check_k(self, k: int | None) -> int:
        if k is None:
            return self.cfg.num_scs
        if not 1 <= int(k) <= self.cfg.num_scs:
            raise ValueError(f"k must be between 1 and num_scs={self.cfg.num_scs}, got {k}")
        return int(k)

    def _check_inputs(self, left, right, prev_disp) -> None:
        if torch.jit.is_tracing() or torch.onnx.is_in_onnx_export():
            return
        if left.dim() != 4 or left.shape[1] != 3:
            raise ValueError(f"left must be [B,3,H,W], got {tuple(left.shape)}")
        if right.shape != left.shape:
            raise ValueError(f"right {tuple(right.shape)} must match left {tuple(left.shape)}")
        h, w = left.shape[-2:]
        m = self.cfg.size_multiple
        if h % m or w % m:
            raise ValueError(f"image size {h}x{w} is not a multiple of {m} (preset {self.cfg.preset!r}); pad to {-(-h // m) * m}x{-(-w // m) * m}")
        if prev_disp is not None and tuple(prev_disp.shape) != (left.shape[0], 1, h, w):
            raise ValueError(f"prev_disp must be [{left.shape[0]},1,{h},{w}], got {tuple(prev_disp.shape)}")
