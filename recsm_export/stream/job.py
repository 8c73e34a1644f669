"""recsm-run's work on one stream: the job that wires a source, the runner, the outputs and resume.

Decoding and rectifying (`reader.FrameReader`) and writing the outputs (`writer.FrameWriter`, `sinks.py`) overlap
inference on the main thread, so the pipeline runs at the model's speed; ground truth is scored as frames come
(`ground_truth.py`). Results go to a fresh output folder; frames are written as they come, each file whole, so a
problem mid-stream loses nothing already written and leaves no truncated file.
"""

from __future__ import annotations

import json
import queue
import signal
import time
from collections import deque
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from recsm_export.camera.calibration import StereoCalibration
from recsm_export.errors import RunError
from recsm_export.extras import MissingExtraError, require_extra
from recsm_export.files.json_text import json_text
from recsm_export.files.staging import write_file_atomically
from recsm_export.runtime.runner import StreamRunner

from . import sinks
from .ground_truth import GroundTruthScorer, ground_truth_files
from .output_folder import RESUME_FILE, ResumeFileError, prepare_output
from .output_options import OutputOptions
from .rate_watch import RateWatch
from .reader import END, FrameReader
from .foxglove_sink import FoxgloveOptions, FoxgloveSink
from .ros_bag_writer import BagOutput, BagSink
from .run_identity import encode, run_identity
from .signals import EXIT_CODES, StopOnSignal
from .source import StereoSource
from .writer import FrameWriter, check_same_run, kept_densities, resume_point


@dataclass(kw_only=True)
class RunOptions(OutputOptions):
    """One stream's run: what it writes (OutputOptions) and where, from what, how far."""

    out: Path
    overwrite: bool = False
    max_frames: int | None = None
    gt_dir: Path | None = None
    queue_size: int = 8
    # A calibrated rig (recsm_export/camera/calibration.py): raw frames are rectified first, and depth can be written.
    calibration: StereoCalibration | None = None
    write_depth: bool = False  # depth/NNNNNN.png: 16-bit millimetres, 0 = invalid
    write_depth_npy: bool = False  # depth_npy/NNNNNN.npy: float32 metres, 0 = invalid
    ply_every: int = 0  # ply/NNNNNN.ply every Nth frame (coloured by the left image); 0: none
    depth_preview: bool = False  # depth_preview.mp4: left frame beside its colourised depth
    protected: tuple[Path, ...] = ()  # inputs (video, bundle, ground truth, ...): never inside what --overwrite replaces
    resume: bool = False  # continue an interrupted run in `out` after its last complete frame
    # The resume point is saved after the first frame, every resume_every frames, at SIGINT/SIGTERM and at the end; a
    # resume after a kill rewrites the frames after the last one. Each save copies the state to the host and writes
    # ~2 MB at 384x1248 (fsynced): ~7 ms, 4-5 % of a frame's time on two cores, so every 10 frames costs < 0.5 %.
    resume_every: int = 10
    out_bag: BagOutput | None = None  # the results as ROS messages in a new bag (a ROS bag source only: its stamps)
    foxglove: FoxgloveOptions | None = None  # a live view: a Foxglove WebSocket server (foxglove_sink.py)
    log: Callable[[str], None] | None = None  # where the run says what a person should know while it runs (the view's URL)

    def __post_init__(self) -> None:
        super().__post_init__()
        wants_depth = self.write_depth or self.write_depth_npy or self.ply_every or self.depth_preview
        if wants_depth and self.calibration is None:
            raise ValueError("depth, point clouds and the depth preview need the rig's calibration (--calib FILE)")
        if self.resume_every < 1:
            raise ValueError(f"resume_every must be >= 1, got {self.resume_every}")
        if self.ply_every < 0:
            raise ValueError(f"ply_every must be >= 0, got {self.ply_every}")
        if self.max_frames is not None and self.max_frames < 1:
            raise ValueError(f"max_frames must be at least 1, got {self.max_frames}")
        if self.resume and (self.preview or self.depth_preview):
            raise ValueError("a video cannot be continued: --resume works with the per-frame outputs only (no --preview, --depth-preview)")
        if self.resume and self.out_bag is not None:
            raise ValueError("a bag cannot be continued: --resume works with the per-frame outputs only (no --out-bag)")
        if self.out_bag is not None:
            bag, folder = Path(self.out_bag.path).resolve(), Path(self.out).resolve()
            if bag == folder or folder in bag.parents or bag in folder.parents:
                raise ValueError(f"--out-bag {self.out_bag.path} and --out {self.out} collide (the same path, or one inside the "
                                 "other): give the bag a path outside the output folder")
            self.out_bag.check(self.calibration)
        if self.resume and self.overwrite:
            raise ValueError("--resume continues the results in --out, --overwrite replaces them: choose one")
        if self.foxglove is not None:
            try:  # before the output folder is touched
                require_extra("foxglove", "--foxglove")
            except MissingExtraError as error:
                raise ValueError(str(error)) from None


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

    @property
    def exit_code(self) -> int:
        return EXIT_CODES.get(self.interrupted, 1) if self.interrupted else (3 if self.problems else 0)


def build_sinks(options: RunOptions, out: Path, source: StereoSource) -> list[sinks.Sink]:
    """The outputs the options ask for, one sink each."""
    chosen: list[sinks.Sink] = []
    fps = source.fps
    if options.write_png:
        chosen.append(sinks.KittiPngSink(out, options.png_compression))
    if options.write_npy:
        chosen.append(sinks.NpySink(out))
    if options.write_confidence:
        chosen.append(sinks.ConfidencePngSink(out, options.png_compression))
        if options.write_npy:
            chosen.append(sinks.ConfidenceNpySink(out))
    if options.preview:
        chosen.append(sinks.PreviewSink(out, fps))
    calibration = options.calibration
    if options.write_depth:
        chosen.append(sinks.DepthPngSink(out, calibration, options.png_compression))
    if options.write_depth_npy:
        chosen.append(sinks.DepthNpySink(out, calibration))
    if options.ply_every:
        chosen.append(sinks.PointCloudSink(out, calibration, options.ply_every))
    if options.depth_preview:
        chosen.append(sinks.DepthPreviewSink(out, fps, calibration))
    if options.out_bag is not None:
        if not source.stamps:
            raise ValueError("--out-bag needs a ROS bag as the input (--bag): its messages carry the source frames' stamps")
        chosen.append(BagSink(options.out_bag, calibration))
    if options.foxglove is not None:
        try:
            viewer = FoxgloveSink(options.foxglove, calibration)
        except MissingExtraError as error:
            raise RunError(str(error)) from None
        chosen.append(viewer)
        if options.log is not None:
            options.log(f"Foxglove live view on {viewer.url}")
    return chosen


def run_stream(runner: StreamRunner, source: StereoSource, options: RunOptions,
               progress: Callable[[int, float], None] | None = None, decoder_log=None) -> RunResult:
    """Stream `source` through `runner` into `options.out`. `decoder_log` (a `decoder_log.DecoderLog`
    listening while this runs) makes the errors FFmpeg printed a problem of the run."""
    with options.out_bag.lock() if options.out_bag is not None else nullcontext():  # one live run per output bag
        return _run_stream(runner, source, options, progress, decoder_log)


def _run_stream(runner: StreamRunner, source: StereoSource, options: RunOptions, progress, decoder_log) -> RunResult:
    # Bad input fails before any output changes.
    scorer = GroundTruthScorer(ground_truth_files(options.gt_dir, source)) if options.gt_dir else None
    out = Path(options.out)
    first_frame = 0
    if options.resume and source.live:
        raise ValueError("a live camera cannot be continued: --resume is for files and bags (rerun to start again)")
    if options.needs_confidence and not runner.has_confidence:
        raise ValueError(f"--confidence and --min-confidence need a bundle whose graphs output a confidence (schema 3); "
                         f"{runner.bundle_dir} has none (schema {runner.manifest.schema_version}): export it again")
    identity = run_identity(runner.bundle_dir, source, options, runner.keyframe_every)
    if options.resume:
        point = resume_point(out)
        first_frame, snapshot = point.next_frame, point.snapshot
        check_same_run(out, snapshot.pop("run_identity", None), identity)
        scorer_state = {key: snapshot.pop(key) for key in ("scorer_rows", "scorer_previous") if key in snapshot}
        kept_density = kept_densities(snapshot.pop("kept_density", None), first_frame, options.min_confidence)
        if scorer is not None:
            scorer.load_state(scorer_state)
        try:
            runner.restore(snapshot)
        except ValueError as error:  # a snapshot of another bundle's size, or edited: nothing is written
            raise ResumeFileError(f"--resume: {out / RESUME_FILE}: {error}") from error
        point.check_intact()
        if runner.stats.frames != first_frame:  # the runner counts every frame it stepped since the stream began
            raise ResumeFileError(f"--resume: {out / RESUME_FILE} continues at frame {first_frame}, its runner has stepped "
                                  f"{runner.stats.frames}; rerun with --overwrite")
    else:
        kept_density = []
        prepare_output(out, options.overwrite, (*options.protected, runner.bundle_dir))
    recorded_identity = np.array(encode(identity))  # written with every frame's resume point
    def resume_state(index: int) -> dict:
        """What --resume continues from after frame `index`: the runner's snapshot (its state to the host), the run's
        identity, the metrics and densities so far."""
        state = {**runner.snapshot(), "next_frame": np.int64(index + 1), "run_identity": recorded_identity,
                 "kept_density": np.array(json.dumps(kept_density))}
        if scorer is not None:
            state.update(scorer.to_state())
        return state

    outputs = build_sinks(options, out, source)
    if options.resume:
        _check_frames_on_disk(outputs, first_frame, out)
    reader = FrameReader(source, options, first_frame)
    writer = FrameWriter(options.queue_size, outputs, out)
    pending, index = False, None  # whether the last frame stepped has no resume point yet
    stop = StopOnSignal()
    reader.start()
    writer.start()
    started = time.perf_counter()
    count, latencies = 0, deque(maxlen=LATENCY_WINDOW)
    rate = RateWatch.for_bundle(runner.manifest, runner.provider)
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
                    latencies.append(time.perf_counter() - record.captured)
                if writer.error is not None:
                    raise writer.error
                if rate is not None and rate.frame(time.perf_counter()) and options.log is not None:
                    options.log(f"warning: {rate.warning}")
                shown, kept = disparity, None
                if options.min_confidence > 0:
                    kept = confidence >= options.min_confidence
                    shown = np.where(kept, disparity, np.float32(np.nan))
                    kept_density.append(float(kept.mean()))
                if scorer is not None:
                    scorer.score(index, source.frame_name(index), disparity, confidence, kept)
                due = count == 0 or (index + 1) % options.resume_every == 0
                frame = sinks.FrameResult(index, record.left, shown, confidence, record.stamp)
                writer.jobs.put((frame, resume_state(index) if due else None))
                pending = not due
                count += 1
                if progress:
                    progress(first_frame + count, count / max(time.perf_counter() - started, 1e-9))
                if source.live and options.max_frames is not None and count >= options.max_frames:
                    break
            if pending:  # the end, a signal or --max-frames: the resume point after the last frame stepped
                writer.jobs.put((None, resume_state(index)))
    finally:
        reader.stopping.set()
        writer.jobs.put(END)
        writer.join()
        reader.join(0.3 if source.live else None)  # a stalled camera's read may hold it: a daemon thread, left
    seconds = time.perf_counter() - started
    for error in (writer.error, reader.error):
        if error is not None:
            raise error
    problems = _describe_problems(source, first_frame + count)
    if decoder_log is not None:
        decoder_log.sync()
        if decoder_log.count:
            problems.append(f"the video decoder reported {decoder_log.count} error(s), so some frames may be damaged "
                            f"(first: {decoder_log.errors[0]})")
    live = live_summary(source, count, reader.dropped, latencies) if source.live else None
    result = RunResult(out, first_frame + count, seconds, count / seconds if seconds else 0.0, runner.stats.to_dict(), problems,
                       resumed_at=first_frame if options.resume else None, interrupted=stop.signal,
                       metrics=scorer.summary() if scorer is not None else None, live=live, notes=list(source.notes),
                       rate_warning=rate.warning if rate is not None else None)
    write_file_atomically(out / "stats.json", json_text({
        "frames": result.frames, "seconds": seconds, "fps": result.fps, "source": source.kind,
        "frame_size": list(source.frame_size), "runner": result.stats, "problems": problems, "notes": result.notes,
        "metrics": result.metrics,
        "resumed_at": result.resumed_at, "interrupted": signal.Signals(stop.signal).name if stop.signal else None,
        "live": live,
        "rate": None if rate is None else {"measured_step_ms": rate.measured_ms, "budget_ms": rate.budget_ms, "warning": rate.warning},
        "confidence": {
            "available": runner.has_confidence, "min_confidence": options.min_confidence,
            "kept_density_per_frame": kept_density if options.min_confidence > 0 else None,
            "mean_kept_density": float(np.mean(kept_density)) if kept_density else None},
    }, indent=1).encode())
    if stop.signal is None and not problems:
        (out / RESUME_FILE).unlink(missing_ok=True)  # finished: nothing left to continue
    return result


def _check_frames_on_disk(outputs: list[sinks.Sink], first_frame: int, out: Path) -> None:
    """Every file of the frames before the resume point is in the folder: a resume file that claims more (or another
    folder's) would otherwise leave a result with frames missing and call it finished."""
    for output in outputs:
        missing = output.missing_before(first_frame)
        if missing:
            raise ResumeFileError(f"--resume: {out / RESUME_FILE} continues at frame {first_frame}, but {missing[0]} and "
                                  f"{len(missing) - 1} other file(s) of the frames before it are missing; rerun with --overwrite")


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
