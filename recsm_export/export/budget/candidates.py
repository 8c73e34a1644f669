"""The candidates a frame budget chooses among: graph sizes from the frames' own down to about a quarter of their
pixels, each with every K asked for, exported as a bundle ships them (export -> simplify -> CPU layout).

The default sizes keep the frames' aspect ratio (each side scaled by 1, 5/6, 2/3, 1/2 and rounded to the preset's
multiple: 384x1248 -> 320x1040, 256x832, 192x624), so a frame scaled into the graph fills it instead of leaving
padded rows that cost time and give nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

SIZE_SCALES = (1.0, 5 / 6, 2 / 3, 1 / 2)


@dataclass(frozen=True, order=True)
class Candidate:
    """One bundle a budget may pick: graphs of height x width, the step at K."""
    height: int
    width: int
    k: int

    @property
    def name(self) -> str:
        return f"{self.height}x{self.width} K={self.k}"

    @property
    def size(self) -> tuple[int, int]:
        return self.height, self.width


def default_sizes(height: int, width: int, multiple: int, scales=SIZE_SCALES) -> list[tuple[int, int]]:
    """The frames' size and smaller ones of the same aspect, largest first, each side a positive multiple of `multiple`."""
    sizes = []
    for scale in scales:
        size = tuple(max(multiple, int(round(side * scale / multiple)) * multiple) for side in (height, width))
        if size not in sizes:
            sizes.append(size)
    return sizes


def parse_size(text: str) -> tuple[int, int]:
    """'256x832' -> (256, 832); ValueError naming the text otherwise."""
    parts = str(text).lower().split("x")
    try:
        height, width = (int(p) for p in parts)
    except ValueError:
        raise ValueError(f"a size is HEIGHTxWIDTH such as 256x832, got {text!r}") from None
    return height, width


def check_sizes(sizes: list[tuple[int, int]], height: int, width: int, multiple: int) -> None:
    """Every size a positive multiple of the preset's and no larger than the frames (the runner scales frames down
    into a smaller graph; a larger one would only pad)."""
    for h, w in sizes:
        if h <= 0 or w <= 0 or h % multiple or w % multiple:
            raise ValueError(f"--budget-sizes {h}x{w}: sides must be positive multiples of {multiple}")
        if h > height or w > width:
            raise ValueError(f"--budget-sizes {h}x{w} is larger than the frames ({height}x{width}, --height/--width)")


def candidates(sizes: list[tuple[int, int]], ks: list[int]) -> list[Candidate]:
    return [Candidate(h, w, k) for h, w in sizes for k in sorted(set(ks))]


@dataclass(frozen=True)
class CandidateGraphs:
    """A candidate's two ONNX files: the keyframe graph of its size and its step graph."""
    candidate: Candidate
    keyframe: Path
    step: Path


def build_graphs(model, chosen: list[Candidate], folder: Path, opset: int = 17, log=print) -> list[CandidateGraphs]:
    """Export every candidate's graphs into `folder` (one keyframe graph per size), unvalidated: what is timed and
    scored. The bundle written from the choice goes through the whole export chain, validation included."""
    from recsm_export.export.graphs import KEYFRAME_SPEC, step_spec
    from recsm_export.export.pipeline import export_unvalidated

    keyframes, built = {}, []
    for candidate in chosen:
        h, w = candidate.size
        if candidate.size not in keyframes:
            log(f"export keyframe graph {h}x{w}")
            keyframes[candidate.size] = export_unvalidated(model, KEYFRAME_SPEC.for_model(model), folder / f"init_{h}x{w}.onnx", h, w, opset)
        log(f"export step graph {candidate.name}")
        step = export_unvalidated(model, step_spec(candidate.k).for_model(model), folder / f"step_{h}x{w}_k{candidate.k}.onnx", h, w, opset)
        built.append(CandidateGraphs(candidate, keyframes[candidate.size], step))
    return built
