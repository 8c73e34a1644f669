"""`recsm-export --budget-ms MS`: the bundle most accurate on generated dev clips among the candidates whose step,
measured here on frames of the user's size (--height x --width) scaled into it, fits the budget.

Timing first (every candidate, interleaved rounds, on every provider the export will validate; a candidate's time
is its fastest provider's, the one the runner will pick); then accuracy, only of the candidates within the budget:
closed-loop D1 at the frames' size on the dev clips (recsm/evaluation/dev_set.py: flying clips seen through a
camera rig where a texture bank is given, road clips otherwise). A budget no candidate meets is refused before
anything is written. The record of the choice (`BudgetChoice.to_dict`) is the manifest's `budget` table.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from recsm_export.errors import ExportError
from recsm_export.runtime.providers import CPU, SessionSettings, short_name
from recsm_export.runtime.sessions import create_session

from .candidates import Candidate, CandidateGraphs, build_graphs, candidates, default_sizes, parse_size
from .fit_accuracy import clip_d1, closed_loop
from .fit_timing import fit_step, median, timed_rounds

RUNS_PER_BLOCK = 3


class BudgetNotMetError(ExportError):
    """No candidate's step fits the budget on this machine: nothing is written."""


@dataclass
class CandidateFigures:
    candidate: Candidate
    step_ms: dict[str, float]  # provider -> median over rounds of the block medians
    dev_d1: float | None = None  # mean over the dev clips (fraction); None: not scored (over the budget)

    @property
    def fastest(self) -> tuple[str, float]:
        provider = min(self.step_ms, key=self.step_ms.get)
        return provider, self.step_ms[provider]

    def to_dict(self, budget_ms: float) -> dict:
        provider, ms = self.fastest
        return {"height": self.candidate.height, "width": self.candidate.width, "k": self.candidate.k,
                "step_ms": round(ms, 2), "provider": provider, "fps": round(1e3 / ms, 2),
                "step_ms_per_provider": {name: round(value, 2) for name, value in self.step_ms.items()},
                "within_budget": ms <= budget_ms,
                "dev_d1_percent": None if self.dev_d1 is None else round(100 * self.dev_d1, 3)}


@dataclass
class BudgetChoice:
    budget_ms: float
    frame_size: tuple[int, int]
    figures: list[CandidateFigures]
    chosen: CandidateFigures
    dev_clips: dict = field(default_factory=dict)
    timing: dict = field(default_factory=dict)
    relative_to_sgbm: dict | None = None  # --budget-sgbm: the factor and StereoSGBM's ms in the same rounds

    def to_dict(self) -> dict:
        """The manifest's `budget` table: the request, every candidate's figures, the choice."""
        return {"budget_ms": round(self.budget_ms, 2), "relative_to_sgbm": self.relative_to_sgbm, "frame_size": list(self.frame_size),
                "chosen": self.chosen.to_dict(self.budget_ms),
                "candidates": [f.to_dict(self.budget_ms) for f in self.figures],
                "dev_clips": self.dev_clips, "timing": self.timing,
                "rule": "the lowest dev-clip D1 among the candidates whose step (runner's fit, fastest provider) is within the budget"}


def choose(figures: list[CandidateFigures], budget_ms: float, frame_size: tuple[int, int], asked: str = "") -> CandidateFigures:
    """The most accurate candidate within the budget (the faster of equals); BudgetNotMetError when none is within.
    `asked`: how the user gave the budget, for the refusal (default --budget-ms)."""
    within = [f for f in figures if f.fastest[1] <= budget_ms]
    if not within:
        best = min(figures, key=lambda f: f.fastest[1])
        provider, ms = best.fastest
        raise BudgetNotMetError(f"{asked or f'--budget-ms {budget_ms:g}'}: no candidate's step fits it on this machine (the fastest, "
                                f"{best.candidate.name}, takes {ms:.1f} ms on {short_name(provider)} with {frame_size[0]}x"
                                f"{frame_size[1]} frames scaled into it); nothing written")
    scored = [f for f in within if f.dev_d1 is not None and math.isfinite(f.dev_d1)] or within

    def recorded(f: CandidateFigures) -> tuple[float, float]:
        # By the figures as the manifest records them (to_dict's rounding), so the choice can be read back from it.
        d1 = round(100 * f.dev_d1, 3) if f.dev_d1 is not None and math.isfinite(f.dev_d1) else math.inf
        return d1, round(f.fastest[1], 2)

    return min(scored, key=recorded)


def candidate_list(options, multiple: int) -> list[Candidate]:
    sizes = [parse_size(s) for s in options.budget_sizes] if options.budget_sizes else default_sizes(options.height, options.width, multiple)
    return candidates(sizes, options.k)


def load_dev_clips(height: int, width: int, count: int, frames: int, texture_bank=None) -> tuple[list, dict]:
    """`count` dev clips of `frames` frames at the frames' size (flying ones seen through a camera rig with a texture
    bank, road ones without), and what they are (for the record)."""
    from recsm.data.texture_bank import TextureBank
    from recsm.evaluation.dev_set import DevSetConfig, dev_clips

    bank = TextureBank.load(texture_bank) if texture_bank else None
    flying = count if bank is not None else 0
    cfg = DevSetConfig(flying_clips=flying, road_clips=count - flying, frames=frames, height=height, width=width, stability_clips=0)
    clips = [clip for _, clip in dev_clips(cfg, bank)]
    return clips, {"kind": "flying, seen through a camera rig" if flying else "road", "clips": len(clips),
                   "frames": frames, "size": [height, width], "scored_frames": f"1..{frames - 1} (frame 0 is the keyframe graph's)",
                   "seeds": [int(c.seed) for c in clips]}


def time_candidates(graphs: list[CandidateGraphs], providers: list[str], left, right, multiple: int, threads: int,
                    rounds: int, runs: int = RUNS_PER_BLOCK, extra: dict | None = None, log=None) -> tuple[dict, dict]:
    """-> ((provider, candidate) -> block medians per round, name -> block medians per round of `extra`'s timers)."""
    timers = dict(extra or {})
    keys = {}
    for provider in providers:
        settings = SessionSettings(provider, "fp32", threads)
        for g in graphs:
            name = f"{short_name(provider)} {g.candidate.name}"
            timers[name] = fit_step(create_session(g.keyframe, settings), create_session(g.step, settings), left, right,
                                    g.candidate.size, multiple)
            keys[name] = (provider, g.candidate)
    times = timed_rounds(timers, rounds, runs, log)
    return {keys[n]: t for n, t in times.items() if n in keys}, {n: t for n, t in times.items() if n not in keys}


def dev_d1(g: CandidateGraphs, clips: list, multiple: int, threads: int) -> float:
    settings = SessionSettings(CPU, "fp32", threads)
    keyframe, step = create_session(g.keyframe, settings), create_session(g.step, settings)
    return float(np.mean([clip_d1(closed_loop(keyframe, step, clip, g.candidate.size, multiple)[0], clip) for clip in clips]))


def choose_by_budget(model, options, providers: list[str], log=print) -> BudgetChoice:
    """Measure every candidate here and choose; BudgetNotMetError (nothing written) when no candidate fits."""
    multiple = model.cfg.size_multiple
    frame_size = (options.height, options.width)
    listed = candidate_list(options, multiple)
    relative = options.budget_sgbm is not None
    log(f"budget {f'{options.budget_sgbm:g} x StereoSGBM' if relative else f'{options.budget_ms:g} ms'}: {len(listed)} candidates ({', '.join(c.name for c in listed)}) on "
        f"{', '.join(short_name(p) for p in providers)}, frames {frame_size[0]}x{frame_size[1]}")
    clips, described = load_dev_clips(options.height, options.width, options.budget_clips, options.budget_frames, options.texture_bank)
    with tempfile.TemporaryDirectory(prefix="recsm-budget-") as tmp:
        graphs = build_graphs(model, listed, Path(tmp), options.opset, log)
        left, right = clips[0].left[min(1, len(clips[0]) - 1)], clips[0].right[min(1, len(clips[0]) - 1)]
        extra = {"sgbm": sgbm_timer(left, right)} if relative else {}
        times, others = time_candidates(graphs, providers, left, right, multiple, options.threads, options.budget_rounds, extra=extra, log=log)
        figures = [CandidateFigures(g.candidate, {p: median(times[(p, g.candidate)]) for p in providers}) for g in graphs]
        for figure in figures:
            provider, ms = figure.fastest
            log(f"  {figure.candidate.name}: {ms:.1f} ms ({short_name(provider)})")
        budget_ms, asked, against = options.budget_ms, "", None
        if relative:
            sgbm_ms = median(others["sgbm"])
            budget_ms, against = options.budget_sgbm * sgbm_ms, {"factor": options.budget_sgbm, "sgbm_ms": round(sgbm_ms, 2)}
            asked = f"--budget-sgbm {options.budget_sgbm:g} ({budget_ms:.1f} ms: StereoSGBM took {sgbm_ms:.1f} ms in the same rounds)"
            log(f"  StereoSGBM: {sgbm_ms:.1f} ms; budget {budget_ms:.1f} ms")
        choose(figures, budget_ms, frame_size, asked)  # refuses before the minutes of scoring when none fits
        for g, figure in zip(graphs, figures):
            if figure.fastest[1] <= budget_ms:
                figure.dev_d1 = dev_d1(g, clips, multiple, options.threads)
                log(f"  {figure.candidate.name}: dev D1 {100 * figure.dev_d1:.2f} %")
    chosen = choose(figures, budget_ms, frame_size, asked)
    log(f"chosen: {chosen.candidate.name}, {chosen.fastest[1]:.1f} ms, dev D1 {100 * chosen.dev_d1:.2f} %")
    timing = {"rounds": options.budget_rounds, "runs_per_block": RUNS_PER_BLOCK, "threads": options.threads,
              "providers": providers, "what": "StreamRunner.step's work on a step frame: both views scaled into the graph, "
                                              "the step graph, the photometric check, disparity and confidence scaled back"}
    return BudgetChoice(budget_ms, frame_size, figures, chosen, described, timing, against)


def sgbm_timer(left, right):
    """StereoSGBM with the Aloe protocol's settings (128 disparities where the width allows) on the frames' full size."""
    from recsm.evaluation.baselines import sgbm_disparity, sgbm_for_width

    matcher = sgbm_for_width(left.shape[1])
    return lambda: sgbm_disparity(matcher, left, right)


def budget_steps(figures: list[CandidateFigures]) -> list[CandidateFigures]:
    """What `choose` picks as the budget grows, every candidate scored: the candidates more accurate than every faster
    one, fastest first. The i-th is the choice for a budget from its step time up to the next one's."""
    steps = []
    for figure in sorted(figures, key=lambda f: f.fastest[1]):
        if figure.dev_d1 is not None and (not steps or figure.dev_d1 < steps[-1].dev_d1):
            steps.append(figure)
    return steps
