"""recsm-run's work on one stream, read as prepare -> loop -> finish.

`run_one` is the walk from what the user named to the result: the resume request checked (resume.py) and the resume
point read before any source is opened or session made, the runner opened, then `run_stream`. `run_stream` prepares
(the source opened, the rig, ground truth, the output folder fresh or the run restored, the outputs), loops (the
reader decodes and rectifies on its thread, the runner steps on this one, the writer writes on its own, so the
pipeline runs at the model's speed) and finishes (problems, stats.json). Frames are written as they come, each file
whole, so a problem mid-stream loses nothing already written and leaves no truncated file.
"""

from __future__ import annotations

import dataclasses
import queue
import signal
import time
from collections import deque
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from recsm_export.errors import RunError
from recsm_export.files.json_text import json_text
from recsm_export.files.staging import write_file_atomically
from recsm_export.runtime.manifest import BundleError
from recsm_export.runtime.runner import StreamRunner
from recsm_export.runtime.runner_options import RunnerOptions

from . import resume, sinks
from .ground_truth import GroundTruthScorer, ground_truth_files
from .output_folder import prepare_output
from .outputs import outputs_for
from .rate_watch import RateWatch
from .reader import END, FrameReader
from .run_options import RunOptions
from .signals import EXIT_CODES, StopOnSignal
from .source import StereoSource
from .source_spec import SourceSpec, open_source
from .writer import FrameWriter


@dataclass
class RunResult:
    out: Path
    frames: int
    seconds: float
    fps: float
    stats: dict
    problems: list[str] = field(default_factory=list)
    metrics: dict | None = None
    resumed_at: int | None = None  # the first frame this run computed, when it continued an earlier one
    interrupted: int | None = None  # the signal that stopped the run after its frame in flight
    live: dict | None = None  # a live source: frames read, stepped, dropped; latency (live_summary)
    notes: list[str] = field(default_factory=list)  # what the source said that is not a problem (a bag without a rig)
    rate_warning: str | None = None  # the live rate fell below the one the bundle's budget measured (rate_watch.py), said once
    cannot_resume: str | None = None  # why --resume could not continue this run (resume.why_not_resumable)

    @property
    def exit_code(self) -> int:
        return EXIT_CODES.get(self.interrupted, 1) if self.interrupted else (3 if self.problems else 0)


def bundle_refused(error: BundleError) -> RunError:
    """A bundle that fails its checks (checksums, graphs), in the words every command uses."""
    return RunError(f"bundle failed verification: {error}")


def open_runner(bundle: Path, options: RunnerOptions) -> StreamRunner:
    """The bundle's runner, or a RunError saying why it cannot be opened here (recsm-run's, the fleet's, the node's)."""
    try:
        return StreamRunner.open(bundle, options)
    except BundleError as error:
        raise bundle_refused(error) from error
    except (ValueError, RuntimeError, OSError) as error:
        raise RunError(str(error)) from error


def run_one(bundle: Path, spec: SourceSpec, options: RunOptions, runner_options: RunnerOptions,
            progress: Callable[[int, float], None] | None = None, decoder_log=None) -> RunResult:
    """One stream from what the user named: where it starts (every refusal of --resume, the resume point read: nothing
    decoded, no session made), then the runner, then the stream."""
    source = open_source(spec)
    start = resume.starting_point(bundle, source, options, runner_options)
    return _stream(open_runner(bundle, runner_options), source, options, start, progress, decoder_log)


def run_stream(runner: StreamRunner, source: StereoSource, options: RunOptions,
               progress: Callable[[int, float], None] | None = None, decoder_log=None) -> RunResult:
    """Stream `source` (opened here) through `runner` into `options.out`. `decoder_log` (a `decoder_log.DecoderLog`
    listening while this runs) makes the errors FFmpeg printed a problem of the run."""
    start = resume.starting_point(runner.bundle_dir, source, options, runner.options)
    return _stream(runner, source, options, start, progress, decoder_log)


def _stream(runner, source, options: RunOptions, start: resume.StartingPoint, progress, decoder_log) -> RunResult:
    with ExitStack() as held:  # the source, and the output bag's lock: released however the run ends
        run = _Run.prepare(runner, held.enter_context(source), options, start, held)
        run.loop(progress)
        return run.finish(decoder_log)


@dataclass
class _Run:
    runner: StreamRunner
    source: StereoSource
    options: RunOptions  # its calibration the rig the run uses
    scorer: GroundTruthScorer | None
    state: resume.ResumeState
    outputs: list
    first_frame: int = 0
    count: int = 0
    interrupted: int | None = None
    seconds: float = 0.0
    dropped: int = 0
    latencies: deque = field(default_factory=lambda: deque(maxlen=LATENCY_WINDOW))

    @classmethod
    def prepare(cls, runner, source, options: RunOptions, start, held: ExitStack) -> "_Run":
        """Bad input fails here, before any output changes. `held`: what the run holds until it ends."""
        calibration = options.calibration or source.calibration  # --calib, or a bag's CameraInfo
        if options.wants_depth and calibration is None:
            raise ValueError("depth, point clouds and the depth preview need the rig's calibration (--calib FILE)")
        if calibration is not None:
            calibration.check_frame_size(source.frame_size[1], source.frame_size[0])
        out_bag = None
        if options.out_bag is not None:
            if not source.stamps:
                raise ValueError("--out-bag belong to a bag input (--bag PATH): its messages carry the source frames' stamps")
            out_bag = options.out_bag.for_run(source.recorded_as, calibration)
            held.enter_context(out_bag.lock())  # one live run per output bag
            out_bag.check(calibration)
        options = dataclasses.replace(options, calibration=calibration, out_bag=out_bag)
        scorer = GroundTruthScorer(ground_truth_files(options.gt_dir, source)) if options.gt_dir else None
        options.check_bundle(runner.manifest, runner.bundle_dir)
        out = Path(options.out)
        if not start.resumed:
            prepare_output(out, options.overwrite, (*options.protected, runner.bundle_dir))
        outputs = outputs_for(options, out, source)
        start.continue_run(runner, scorer, outputs)
        state = resume.ResumeState(start, runner, scorer)
        return cls(runner, source, options, scorer, state, outputs, start.next_frame)

    def loop(self, progress) -> None:
        """Step every frame the reader hands over, the writer writing it; a signal stops it after the frame in flight."""
        runner, options, state = self.runner, self.options, self.state
        newest_only = self.source.delivery.newest_only
        reader = FrameReader(self.source, options, self.first_frame)
        writer = FrameWriter(options.queue_size, self.outputs, options.out)
        pending, index = False, None  # whether the last frame stepped has no resume point yet
        stop = StopOnSignal()
        reader.start()
        writer.start()
        started = time.perf_counter()
        self.rate = RateWatch.for_bundle(runner.manifest, runner.provider)
        try:
            with stop:
                while stop.signal is None:
                    try:  # never waiting long: a stop request ends the run within a second whatever the source does
                        record = reader.frames.get(timeout=0.2)
                    except queue.Empty:
                        continue
                    if record is END:
                        break
                    index = record.index
                    disparity = runner.step(record.left, record.right)
                    confidence = runner.confidence
                    if record.captured is not None:
                        self.latencies.append(time.perf_counter() - record.captured)
                    if writer.error is not None:
                        raise writer.error
                    if self.rate is not None and self.rate.frame(time.perf_counter()) and options.log is not None:
                        options.log(f"warning: {self.rate.warning}")
                    shown, kept = disparity, None
                    if options.min_confidence > 0:
                        kept = confidence >= options.min_confidence
                        shown = np.where(kept, disparity, np.float32(np.nan))
                        state.kept_density.append(float(kept.mean()))
                    if self.scorer is not None:
                        self.scorer.score(index, self.source.frame_name(index), disparity, confidence, kept)
                    due = self.count == 0 or (index + 1) % options.resume_every == 0
                    frame = sinks.FrameResult(index, record.left, shown, confidence, record.stamp)
                    writer.jobs.put((frame, state.after(index) if due else None))
                    pending = not due
                    self.count += 1
                    if progress:
                        progress(self.first_frame + self.count, self.count / max(time.perf_counter() - started, 1e-9))
                    if newest_only and options.max_frames is not None and self.count >= options.max_frames:
                        break
                if pending:  # the end, a signal or --max-frames: the resume point after the last frame stepped
                    writer.jobs.put((None, state.after(index)))
        finally:
            reader.stopping.set()
            writer.jobs.put(END)
            writer.join()
            reader.join(0.3 if newest_only else None)  # a stalled camera's read may hold it: a daemon thread, left
        self.seconds, self.interrupted, self.dropped = time.perf_counter() - started, stop.signal, reader.dropped
        for error in (writer.error, reader.error):
            if error is not None:
                raise error

    def finish(self, decoder_log) -> RunResult:
        """The run's problems and result, stats.json; the resume point removed once the run ended whole."""
        runner, source, options, seconds = self.runner, self.source, self.options, self.seconds
        out, count, first_frame, kept_density = Path(options.out), self.count, self.first_frame, self.state.kept_density
        problems = _describe_problems(source, first_frame + count)
        if decoder_log is not None:
            decoder_log.sync()
            if decoder_log.count:
                problems.append(f"the video decoder reported {decoder_log.count} error(s), so some frames may be damaged "
                                f"(first: {decoder_log.errors[0]})")
        live = live_summary(source, count, self.dropped, self.latencies) if source.delivery.newest_only else None
        result = RunResult(out, first_frame + count, seconds, count / seconds if seconds else 0.0, runner.stats.to_dict(),
                           problems, resumed_at=first_frame if options.resume else None, interrupted=self.interrupted,
                           metrics=self.scorer.summary() if self.scorer is not None else None, live=live,
                           notes=list(source.notes), cannot_resume=resume.why_not_resumable(options, source.delivery),
                           rate_warning=self.rate.warning if self.rate is not None else None)
        write_file_atomically(out / "stats.json", json_text({
            "frames": result.frames, "seconds": seconds, "fps": result.fps, "source": source.kind,
            "frame_size": list(source.frame_size), "runner": result.stats, "problems": problems, "notes": result.notes,
            "metrics": result.metrics,
            "resumed_at": result.resumed_at, "interrupted": signal.Signals(self.interrupted).name if self.interrupted else None,
            "live": live,
            "rate": None if self.rate is None else {"measured_step_ms": self.rate.measured_ms, "budget_ms": self.rate.budget_ms,
                                                    "warning": self.rate.warning},
            "confidence": {
                "available": runner.has_confidence, "min_confidence": options.min_confidence,
                "kept_density_per_frame": kept_density if options.min_confidence > 0 else None,
                "mean_kept_density": float(np.mean(kept_density)) if kept_density else None},
        }, indent=1).encode())
        if self.interrupted is None and not problems:
            resume.finished(out)
        return result


LATENCY_WINDOW = 10_000  # a live run's latency percentiles are over its last this many stepped frames: memory stays flat


def live_summary(source: StereoSource, stepped: int, dropped: int, latencies) -> dict:
    """What a live run kept up with: frames read, stepped and dropped, and capture-to-disparity latency."""
    milliseconds = np.array(latencies) * 1000.0
    return {"frames_read": source.frames_read, "frames_stepped": stepped, "frames_dropped": dropped,
            "source_fps": source.fps,
            "latency_ms": {"p50": float(np.percentile(milliseconds, 50)) if stepped else None,
                           "p99": float(np.percentile(milliseconds, 99)) if stepped else None}}


def _describe_problems(source: StereoSource, count: int) -> list[str]:
    problems = []
    p = source.problems
    if p.length_mismatch:
        problems.append(f"left has {p.length_mismatch[0]} frames, right has {p.length_mismatch[1]}: processed the {count} common frames")
    if p.truncated_at is not None:
        problems.append(f"{p.truncated_detail}; stopped there after {count} good frames")
    return problems + p.others
