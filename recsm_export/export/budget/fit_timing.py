"""The step time a user gets from a candidate: what `StreamRunner.step` does for a frame after the keyframe, on
frames of the user's full size: both views scaled into the candidate's graph (`FrameGeometry`), the step graph run
on them and the previous state, the photometric check the keyframe policy reads, and the disparity and confidence
scaled back to the frames' size.

Timers are timed in interleaved rounds: each round times every timer once, as a block of `runs` runs after one
warm-up run, in an order that rotates from round to round; a timer's figure is the median over rounds of its block
medians, and a ratio between two timers is taken within each round (a shared machine drifts by 10-30 % within
minutes; the drift cancels in the ratio).
"""

from __future__ import annotations

import statistics
import time
from typing import Callable

import numpy as np

from recsm_export.runtime.frame_geometry import FrameGeometry
from recsm_export.runtime.sessions import GraphOutputs
from recsm_export.runtime.photometric import photometric_error


def fit_step(keyframe, step, left: np.ndarray, right: np.ndarray, graph_size: tuple[int, int], multiple: int) -> Callable[[], np.ndarray]:
    """A callable doing one runner step of `step` (an ONNX Runtime or OpenVINO session) on the full-size frames
    `left`, `right` (HxWx3), from the state the keyframe session gives on them; it returns the full-size disparity."""
    geometry = FrameGeometry([1, 3, *graph_size], multiple, "pad")
    h, w = left.shape[:2]
    placement = geometry.place(h, w)
    key_inputs, key_outputs = [i.name for i in keyframe.get_inputs()], [o.name for o in keyframe.get_outputs()]
    step_inputs, step_outputs = [i.name for i in step.get_inputs()], [o.name for o in step.get_outputs()]
    seeded = GraphOutputs.of(key_outputs, keyframe.run(None, dict(zip(key_inputs, (
        geometry.image_to_graph(left, placement), geometry.image_to_graph(right, placement))))))
    state = np.ascontiguousarray(seeded.state)

    def run() -> np.ndarray:
        left_g, right_g = geometry.image_to_graph(left, placement), geometry.image_to_graph(right, placement)
        out = GraphOutputs.of(step_outputs, step.run(None, dict(zip(step_inputs, (left_g, right_g, state)))))
        photometric_error(left_g, right_g, out.shown)
        if out.confidence is not None:
            geometry.confidence_from_graph(out.confidence, placement, h, w)
        return geometry.disparity_from_graph(out.shown, placement, h, w)
    return run


def block_ms(run: Callable[[], object], runs: int) -> float:
    """One warm-up run, then the median of `runs` timed ones, in ms."""
    run()
    times = []
    for _ in range(runs):
        started = time.perf_counter()
        run()
        times.append((time.perf_counter() - started) * 1e3)
    return statistics.median(times)


def timed_rounds(timers: dict[str, Callable[[], object]], rounds: int, runs: int, log=None) -> dict[str, list[float]]:
    """name -> its block median (ms) in each round."""
    names = list(timers)
    times: dict[str, list[float]] = {name: [] for name in names}
    for index in range(rounds):
        shift = index % len(names)
        for name in names[shift:] + names[:shift]:
            times[name].append(block_ms(timers[name], runs))
        if log:
            log(f"timing round {index + 1}/{rounds}")
    return times


def median(values: list[float]) -> float:
    return float(statistics.median(values))


def ratio_per_round(numerator: list[float], denominator: list[float]) -> dict:
    """numerator / denominator within each round: the median and the range over rounds."""
    ratios = [a / b for a, b in zip(numerator, denominator)]
    return {"median": float(statistics.median(ratios)), "min": float(min(ratios)), "max": float(max(ratios)), "rounds": ratios}
