"""recsm-run's work: stream a stereo source through a bundle with a reader and a writer thread.

Decoding and rectifying (`_Reader`) and writing the outputs (`_Writer`, `sinks.py`) overlap inference on
the main thread, so the pipeline runs at the model's speed. Results go to a fresh output folder; frames
are written as they come, each file whole, so a problem mid-stream loses nothing already written and
leaves no truncated file.
"""

from __future__ import annotations

import io
import json
import queue
import signal
import threading
import time
import zipfile
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from recsm.data.disparity_io import read_kitti_png
from recsm.evaluation import metrics
from recsm.staging import write_file_atomically
from recsm_export.camera.calibration import StereoCalibration
from recsm_export.camera.rectify import Rectifier
from recsm_export.runtime.runner import StreamRunner

from . import sinks
from .output_folder import RESUME_FILE, OutputExistsError, ResumeFileError, is_run_output, prepare_output
from .ros_bag import RosBag
from .ros_bag_writer import BagOutput, BagSink
from .run_identity import encode, identity_differences, run_identity
from .signals import EXIT_CODES, StopOnSignal
from .sources import StereoSource

_END = object()


@dataclass
class RunOptions:
    out: Path
    write_png: bool = True
    write_npy: bool = False
    preview: bool = False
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
    out_bag: BagOutput | None = None  # the results as ROS messages in a new bag (a ROS bag source only: its stamps)

    def __post_init__(self) -> None:
        wants_depth = self.write_depth or self.write_depth_npy or self.ply_every or self.depth_preview
        if wants_depth and self.calibration is None:
            raise ValueError("depth, point clouds and the depth preview need the rig's calibration (--calib FILE)")
        if self.ply_every < 0:
            raise ValueError(f"ply_every must be >= 0, got {self.ply_every}")
        if self.max_frames is not None and self.max_frames < 1:
            raise ValueError(f"max_frames must be at least 1, got {self.max_frames}")
        if self.resume and (self.preview or self.depth_preview):
            raise ValueError("a video cannot be continued: --resume works with the per-frame outputs only (no --preview, --depth-preview)")
        if self.resume and self.out_bag is not None:
            raise ValueError("a bag cannot be continued: --resume works with the per-frame outputs only (no --out-bag)")
        if self.out_bag is not None:
            self.out_bag.check(self.calibration)
        if self.resume and self.overwrite:
            raise ValueError("--resume continues the results in --out, --overwrite replaces them: choose one")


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

    @property
    def exit_code(self) -> int:
        return EXIT_CODES.get(self.interrupted, 1) if self.interrupted else (3 if self.problems else 0)


def resume_point(out: Path) -> tuple[int, dict]:
    """(next frame, runner snapshot) of the interrupted run in `out`; leftovers of its last write removed."""
    path = out / RESUME_FILE
    if not out.is_dir() or not is_run_output(out):
        raise OutputExistsError(f"--resume: {out} is not a recsm-run result")
    if not path.is_file():
        raise OutputExistsError(f"--resume: {out} has no {RESUME_FILE} (it finished, or predates --resume); nothing to continue")
    try:
        with np.load(path, allow_pickle=False) as data:
            snapshot = {key: data[key] for key in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as error:  # truncated, empty, or not an npz at all
        raise ResumeFileError(f"--resume: {path} is damaged ({type(error).__name__}: {error}); rerun with --overwrite") from error
    next_frame = snapshot.pop("next_frame", None)
    if next_frame is None or next_frame.shape != () or next_frame.dtype.kind not in "iu" or int(next_frame) < 1:
        raise ResumeFileError(f"--resume: {path} has no valid next_frame (a frame count of at least 1, got "
                              f"{None if next_frame is None else next_frame.tolist()!r}); rerun with --overwrite")
    for partial in out.rglob(".*.partial*"):  # a write that a kill interrupted; its frame is redone
        partial.unlink()
    return int(next_frame), snapshot


def _check_same_run(out: Path, recorded, identity: dict) -> None:
    """ResumeFileError naming what differs when --resume is asked of another bundle, source or outputs."""
    try:
        before = json.loads(str(recorded)) if recorded is not None else None
    except ValueError:
        before = None
    if not isinstance(before, dict):
        raise ResumeFileError(f"--resume: {out / RESUME_FILE} does not say which run wrote it (damaged, or written by an "
                              "older recsm-run); rerun with --overwrite")
    changed = identity_differences(before, identity)
    if changed:
        raise ResumeFileError(f"--resume: {out} was written by another run: its {', '.join(changed)} differ(s) from this "
                              "command's; resume with the same bundle, input and outputs, or rerun with --overwrite")


def ground_truth_files(gt_dir: Path, source: StereoSource) -> dict[str, Path]:
    """Ground truth by frame name (file stem), never by position: an extra or missing file must not
    shift every frame's truth. A folder none of whose names is a frame's is an error."""
    files = {p.stem: p for p in sorted(Path(gt_dir).iterdir()) if p.suffix.lower() == ".png"}
    if not files:
        raise FileNotFoundError(f"{gt_dir}: no KITTI disparity PNGs for --gt")
    names = source.known_names()
    expected = names if names is not None else [source.frame_name(i) for i in range(len(files) + 1)]
    if not set(files) & set(expected):
        raise ValueError(f"{gt_dir}: no ground-truth file is named after a frame (frames are named like "
                         f"{expected[0]!r}, ground truth like {next(iter(files))!r}): --gt pairs them by file name")
    return files


def build_sinks(options: RunOptions, out: Path, source: StereoSource) -> list[sinks.Sink]:
    """The outputs the options ask for, one sink each."""
    chosen: list[sinks.Sink] = []
    fps = source.fps
    if options.write_png:
        chosen.append(sinks.KittiPngSink(out))
    if options.write_npy:
        chosen.append(sinks.NpySink(out))
    if options.preview:
        chosen.append(sinks.PreviewSink(out, fps))
    calibration = options.calibration
    if options.write_depth:
        chosen.append(sinks.DepthPngSink(out, calibration))
    if options.write_depth_npy:
        chosen.append(sinks.DepthNpySink(out, calibration))
    if options.ply_every:
        chosen.append(sinks.PointCloudSink(out, calibration, options.ply_every))
    if options.depth_preview:
        chosen.append(sinks.DepthPreviewSink(out, fps, calibration))
    if options.out_bag is not None:
        if not isinstance(source, RosBag):
            raise ValueError("--out-bag needs a ROS bag as the input (--bag): its messages carry the source frames' stamps")
        chosen.append(BagSink(options.out_bag, source.stamps, calibration))
    return chosen


class _Reader(threading.Thread):
    """Decodes (and rectifies) frames from `first_frame` on into a bounded queue; ends it with _END.

    From a live source the queue holds one frame, the newest: a frame the runner has not taken when the next
    one arrives is dropped (counted), so the runner never works through a backlog."""

    def __init__(self, source: StereoSource, options: RunOptions, first_frame: int):
        super().__init__(daemon=True)
        self.source, self.first_frame = source, first_frame
        self.max_frames = None if source.live else options.max_frames  # live: the main loop counts stepped frames
        self.rectify = Rectifier(options.calibration) if options.calibration is not None else None
        self.frames: queue.Queue = queue.Queue(maxsize=1 if source.live else options.queue_size)
        self.error: BaseException | None = None
        self.stopping = threading.Event()
        self.dropped = 0

    def run(self) -> None:
        frames = iter(self.source)
        try:
            for index, left, right in frames:
                if self.stopping.is_set():
                    break
                if self.max_frames is not None and index >= self.max_frames:
                    break
                if index < self.first_frame:  # decoded to reach the resume point, computed before
                    continue
                captured = self.source.last_captured
                if self.rectify is not None:  # here, so that remapping overlaps inference
                    left, right = self.rectify(left, right)
                if self.source.live:
                    self._replace_newest((index, left, right, captured))
                elif not self._hand_over((index, left, right, captured)):
                    return
        except BaseException as error:  # reported by the main thread
            self.error = error
        finally:
            if hasattr(frames, "close"):  # a generator: its source lets go of the file, bag or camera now
                frames.close()
            self._hand_over(_END)

    def _replace_newest(self, item) -> None:
        """This thread is the queue's only producer, so after taking out an untaken frame the put cannot block."""
        try:
            self.frames.get_nowait()
            self.dropped += 1
        except queue.Empty:
            pass
        self.frames.put_nowait(item)

    def _hand_over(self, item) -> bool:
        while not self.stopping.is_set():  # never blocks for ever on a consumer that has stopped
            try:
                self.frames.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False


class _Writer(threading.Thread):
    """Writes each frame's outputs, then the resume point after them, from a bounded queue."""

    def __init__(self, options: RunOptions, outputs: list[sinks.Sink], out: Path):
        super().__init__(daemon=True)
        self.outputs, self.out = outputs, out
        self.jobs: queue.Queue = queue.Queue(maxsize=options.queue_size)
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            while True:
                job = self.jobs.get()
                if job is _END:
                    break
                index, left, disparity, snapshot = job
                for output in self.outputs:
                    output.write(index, left, disparity)
                # Only once every file of the frame is complete: a resumed run starts after it.
                buffer = io.BytesIO()
                np.savez(buffer, next_frame=np.int64(index + 1), **snapshot)
                write_file_atomically(self.out / RESUME_FILE, buffer.getvalue())
        except BaseException as error:  # reported by the main thread
            self.error = error
            while self.jobs.get() is not _END:  # keep draining so the producer never blocks
                pass
        finally:
            for output in self.outputs:
                try:
                    output.close()
                except BaseException as error:
                    self.error = self.error or error


class GroundTruthScorer:
    """Scores each frame against its ground truth (paired by file name) and the frame before it (TEPE)."""

    def __init__(self, gt_files: dict[str, Path]):
        self.gt_files = gt_files
        self.rows: list[dict] = []
        self.previous = None  # (disparity, (gt, valid)) of the frame before, when it had ground truth

    def to_state(self) -> dict[str, np.ndarray]:
        """The rows so far and the disparity TEPE needs next, for the resume file: a resumed run's metrics are
        an uninterrupted run's."""
        previous = np.zeros((0, 0), np.float32) if self.previous is None else self.previous[0]
        return {"scorer_rows": np.array(json.dumps(self.rows, default=float)), "scorer_previous": previous}

    def load_state(self, state: dict) -> None:
        try:
            self.rows = json.loads(str(state["scorer_rows"]))
            previous = np.asarray(state["scorer_previous"], np.float32)
            if not isinstance(self.rows, list) or (previous.size and not self.rows):
                raise ValueError("rows and the previous disparity disagree")
            self.previous = None
            if previous.size and self.rows[-1].get("gt", True) is not None:
                self.previous = (previous, read_kitti_png(self.gt_files[self.rows[-1]["name"]]))
        except (KeyError, ValueError, TypeError, AttributeError) as error:
            raise ResumeFileError(f"--resume: the metrics so far are missing or damaged ({error}); rerun with --overwrite") from error

    def score(self, index: int, name: str, disparity: np.ndarray) -> None:
        if name not in self.gt_files:
            self.rows.append({"frame": index, "name": name, "gt": None})
            self.previous = None
            return
        gt, valid = read_kitti_png(self.gt_files[name])
        if gt.shape != disparity.shape:
            raise ValueError(f"{self.gt_files[name]}: ground truth is {gt.shape}, frames are {disparity.shape}")
        row = {"frame": index, "name": name, **metrics.frame_metrics(disparity, gt, valid)}
        if self.previous is not None:
            prev_disp, (prev_gt, prev_valid) = self.previous
            row["tepe"] = metrics.tepe(prev_disp, disparity, prev_gt, gt, prev_valid, valid)
        self.rows.append(row)
        self.previous = (disparity, (gt, valid))

    def summary(self) -> dict:
        scored = [r for r in self.rows if r.get("gt", True) is not None]
        keys = ("epe", "d1", "bad3", "tepe")
        mean = {k: float(np.nanmean([r[k] for r in scored if k in r])) if any(k in r for r in scored) else float("nan") for k in keys}
        return {"frames_scored": len(scored), "gt_files": len(self.gt_files), "mean": mean, "per_frame": scored}


def run_stream(runner: StreamRunner, source: StereoSource, options: RunOptions,
               progress: Callable[[int, float], None] | None = None, decoder_log=None) -> RunResult:
    """Stream `source` through `runner` into `options.out`. `decoder_log` (a `decoder_log.DecoderLog`
    listening while this runs) makes the errors FFmpeg printed a problem of the run."""
    # Bad input fails before any output changes.
    scorer = GroundTruthScorer(ground_truth_files(options.gt_dir, source)) if options.gt_dir else None
    out = Path(options.out)
    first_frame = 0
    if options.resume and source.live:
        raise ValueError("a live camera cannot be continued: --resume is for files and bags (rerun to start again)")
    identity = run_identity(runner.bundle_dir, source, options, runner.keyframe_every)
    if options.resume:
        first_frame, snapshot = resume_point(out)
        _check_same_run(out, snapshot.pop("run_identity", None), identity)
        scorer_state = {key: snapshot.pop(key) for key in ("scorer_rows", "scorer_previous") if key in snapshot}
        if scorer is not None:
            scorer.load_state(scorer_state)
        try:
            runner.restore(snapshot)
        except ValueError as error:  # a snapshot of another bundle's size, or edited: nothing is written
            raise ResumeFileError(f"--resume: {out / RESUME_FILE}: {error}") from error
    else:
        prepare_output(out, options.overwrite, (*options.protected, runner.bundle_dir))
    recorded_identity = np.array(encode(identity))  # written with every frame's resume point
    reader = _Reader(source, options, first_frame)
    writer = _Writer(options, build_sinks(options, out, source), out)
    stop = StopOnSignal()
    reader.start()
    writer.start()
    started = time.perf_counter()
    count, latencies = 0, deque(maxlen=LATENCY_WINDOW)
    try:
        with stop:
            while stop.signal is None:
                item = reader.frames.get()
                if item is _END:
                    break
                index, left, right, captured = item
                disparity = runner.step(left, right)
                if captured is not None:
                    latencies.append(time.perf_counter() - captured)
                if writer.error is not None:
                    raise writer.error
                resume_state = {**runner.snapshot(), "run_identity": recorded_identity}
                if scorer is not None:
                    scorer.score(index, source.frame_name(index), disparity)
                    resume_state.update(scorer.to_state())
                writer.jobs.put((index, left, disparity, resume_state))
                count += 1
                if progress:
                    progress(first_frame + count, count / max(time.perf_counter() - started, 1e-9))
                if source.live and options.max_frames is not None and count >= options.max_frames:
                    break
    finally:
        reader.stopping.set()
        writer.jobs.put(_END)
        writer.join()
        reader.join()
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
                       metrics=scorer.summary() if scorer is not None else None, live=live)
    write_file_atomically(out / "stats.json", json.dumps({
        "frames": result.frames, "seconds": seconds, "fps": result.fps, "source": source.kind,
        "frame_size": list(source.frame_size), "runner": result.stats, "problems": problems, "metrics": result.metrics,
        "resumed_at": result.resumed_at, "interrupted": signal.Signals(stop.signal).name if stop.signal else None,
        "live": live,
    }, indent=1, default=float).encode())
    if stop.signal is None and not problems:
        (out / RESUME_FILE).unlink(missing_ok=True)  # finished: nothing left to continue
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
