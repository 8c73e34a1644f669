"""recsm-run's work: stream a stereo source through a bundle with a reader and a writer thread.

Decoding (reader thread) and writing PNG/npy/preview (writer thread) overlap inference on the main
thread, so the pipeline runs at the model's speed. Results go to a fresh output folder; frames are
written as they come, so a problem mid-stream loses nothing already written.
"""

from __future__ import annotations

import json
import queue
import shutil
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from recsm import metrics
from recsm.disparity_io import read_kitti_png, write_kitti_png

from .calibration import StereoCalibration
from .depth import depth_from_disparity, depth_png_millimetres, point_cloud, write_ply
from .rectify import Rectifier
from .runtime import StreamRunner
from .streams import StereoSource

_END = object()


class OutputExistsError(FileExistsError):
    pass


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
    # A calibrated rig (recsm_export/calibration.py): raw frames are rectified first, and depth can be written.
    calibration: StereoCalibration | None = None
    write_depth: bool = False  # depth/NNNNNN.png: 16-bit millimetres, 0 = invalid
    write_depth_npy: bool = False  # depth_npy/NNNNNN.npy: float32 metres, 0 = invalid
    ply_every: int = 0  # ply/NNNNNN.ply every Nth frame (coloured by the left image); 0: none
    depth_preview: bool = False  # depth_preview.mp4: left frame beside its colourised depth

    def __post_init__(self) -> None:
        wants_depth = self.write_depth or self.write_depth_npy or self.ply_every or self.depth_preview
        if wants_depth and self.calibration is None:
            raise ValueError("depth, point clouds and the depth preview need the rig's calibration (--calib FILE)")
        if self.ply_every < 0:
            raise ValueError(f"ply_every must be >= 0, got {self.ply_every}")


@dataclass
class RunResult:
    out: Path
    frames: int
    seconds: float
    fps: float
    stats: dict
    problems: list[str] = field(default_factory=list)
    metrics: dict | None = None


def prepare_output(options: RunOptions) -> None:
    out = Path(options.out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        if not options.overwrite:
            raise OutputExistsError(f"{out} already holds results; pass --overwrite to replace them")
        if out.is_dir():
            shutil.rmtree(out)
        else:
            out.unlink()
    out.mkdir(parents=True, exist_ok=True)


def colorize(disparity: np.ndarray, scale_max: float) -> np.ndarray:
    """Perceptually uniform colour map (inferno) over a fixed 0..scale_max range -> BGR uint8."""
    normalized = np.clip(disparity / max(scale_max, 1e-6), 0, 1)
    return cv2.applyColorMap((normalized * 255).astype(np.uint8), cv2.COLORMAP_INFERNO)


def ground_truth_files(gt_dir: Path) -> list[Path]:
    files = sorted(p for p in Path(gt_dir).iterdir() if p.suffix.lower() == ".png")
    if not files:
        raise FileNotFoundError(f"{gt_dir}: no KITTI disparity PNGs for --gt")
    return files


class _Writer(threading.Thread):
    def __init__(self, options: RunOptions, fps: float):
        super().__init__(daemon=True)
        self.options, self.fps = options, fps
        self.jobs: queue.Queue = queue.Queue(maxsize=options.queue_size)
        self.error: BaseException | None = None
        self.preview = None
        self.scale_max = None
        self.depth_preview = None
        self.depth_max = None

    def run(self) -> None:
        try:
            out = Path(self.options.out)
            while True:
                job = self.jobs.get()
                if job is _END:
                    break
                index, left, disparity = job
                if self.options.write_png:
                    write_kitti_png(out / "disp" / f"{index:06d}.png", disparity)
                if self.options.write_npy:
                    np.save(out / "npy" / f"{index:06d}.npy", disparity)
                if self.options.preview:
                    self._preview(out, left, disparity)
                if self.options.calibration is not None:
                    self._depth(out, index, left, disparity)
        except BaseException as error:  # reported by the main thread
            self.error = error
            while self.jobs.get() is not _END:  # keep draining so the producer never blocks
                pass
        finally:
            for video in (self.preview, self.depth_preview):
                if video is not None:
                    video.release()

    def _depth(self, out: Path, index: int, left: np.ndarray, disparity: np.ndarray) -> None:
        calibration, options = self.options.calibration, self.options
        depth = depth_from_disparity(disparity, calibration.fx, calibration.baseline)
        if options.write_depth:
            _write_png(out / "depth" / f"{index:06d}.png", depth_png_millimetres(depth))
        if options.write_depth_npy:
            np.save(out / "depth_npy" / f"{index:06d}.npy", depth)
        if options.ply_every and index % options.ply_every == 0:
            points, colours = point_cloud(disparity, calibration.q, colours=left)
            write_ply(out / "ply" / f"{index:06d}.ply", points, colours)
        if options.depth_preview:
            if self.depth_max is None:
                valid = depth[depth > 0]
                self.depth_max = float(np.percentile(valid, 95)) if valid.size else 1.0
            # Near is bright: the inverse of the depth colourised, as for disparity.
            nearness = np.where(depth > 0, self.depth_max / np.maximum(depth, 1e-6), 0.0)
            frame = np.concatenate([cv2.cvtColor(left, cv2.COLOR_RGB2BGR), colorize(nearness, 4.0)], axis=1)
            if self.depth_preview is None:
                self.depth_preview = _video_writer(out / "depth_preview.mp4", self.fps, frame)
            self.depth_preview.write(frame)

    def _preview(self, out: Path, left: np.ndarray, disparity: np.ndarray) -> None:
        if self.scale_max is None:
            # Fixed across frames: the first frame's 99th percentile with headroom.
            finite = disparity[np.isfinite(disparity)]
            self.scale_max = float(np.percentile(finite, 99) * 1.25) if finite.size else 1.0
        frame = np.concatenate([cv2.cvtColor(left, cv2.COLOR_RGB2BGR), colorize(disparity, self.scale_max)], axis=1)
        if self.preview is None:
            self.preview = _video_writer(out / "preview.mp4", self.fps, frame)
        self.preview.write(frame)


def _video_writer(path: Path, fps: float, frame: np.ndarray):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (frame.shape[1], frame.shape[0]))
    if not writer.isOpened():
        raise OSError(f"{path}: cannot open an mp4v video writer")
    return writer


def _write_png(path: Path, image: np.ndarray) -> None:
    if not cv2.imwrite(str(path), image):
        raise OSError(f"{path}: cannot write the PNG")


def run_stream(runner: StreamRunner, source: StereoSource, options: RunOptions,
               progress: Callable[[int, float], None] | None = None) -> RunResult:
    prepare_output(options)
    out = Path(options.out)
    if options.write_png:
        (out / "disp").mkdir()
    if options.write_npy:
        (out / "npy").mkdir()
    for wanted, folder in ((options.write_depth, "depth"), (options.write_depth_npy, "depth_npy"), (options.ply_every, "ply")):
        if wanted:
            (out / folder).mkdir()
    gt_files = ground_truth_files(options.gt_dir) if options.gt_dir else None
    rectify = Rectifier(options.calibration) if options.calibration is not None else None

    frames_in: queue.Queue = queue.Queue(maxsize=options.queue_size)
    reader_error: list[BaseException] = []

    def read() -> None:
        try:
            for item in source:
                if options.max_frames is not None and item[0] >= options.max_frames:
                    break
                if rectify is not None:  # here, so that remapping overlaps inference
                    index, left, right = item
                    item = (index, *rectify(left, right))
                frames_in.put(item)
        except BaseException as error:
            reader_error.append(error)
        finally:
            frames_in.put(_END)

    reader = threading.Thread(target=read, daemon=True)
    writer = _Writer(options, source.fps)
    reader.start()
    writer.start()
    started = time.perf_counter()
    count, per_frame, previous = 0, [], None
    try:
        while True:
            item = frames_in.get()
            if item is _END:
                break
            index, left, right = item
            disparity = runner.step(left, right)
            if writer.error is not None:
                raise writer.error
            writer.jobs.put((index, left, disparity))
            if gt_files is not None:
                per_frame.append(_frame_metrics(index, disparity, gt_files, previous))
                previous = (disparity, per_frame[-1].pop("_gt", None))
            count += 1
            if progress:
                progress(count, count / max(time.perf_counter() - started, 1e-9))
    finally:
        writer.jobs.put(_END)
        writer.join()
        reader.join(timeout=5)
    seconds = time.perf_counter() - started
    if writer.error is not None:
        raise writer.error
    if reader_error:
        raise reader_error[0]
    problems = _describe_problems(source, count)
    result = RunResult(out, count, seconds, count / seconds if seconds else 0.0, runner.stats.to_dict(), problems)
    if gt_files is not None:
        result.metrics = _summarise(per_frame, len(gt_files))
    (out / "stats.json").write_text(json.dumps({
        "frames": count, "seconds": seconds, "fps": result.fps, "source": source.kind,
        "frame_size": list(source.frame_size), "runner": result.stats, "problems": problems, "metrics": result.metrics,
    }, indent=1, default=float))
    return result


def _frame_metrics(index: int, disparity: np.ndarray, gt_files: list[Path], previous) -> dict:
    if index >= len(gt_files):
        return {"frame": index, "gt": None}
    gt, valid = read_kitti_png(gt_files[index])
    if gt.shape != disparity.shape:
        raise ValueError(f"{gt_files[index]}: ground truth is {gt.shape}, frames are {disparity.shape}")
    row = {"frame": index, **metrics.frame_metrics(disparity, gt, valid)}
    if previous is not None and previous[1] is not None:
        prev_disp, (prev_gt, prev_valid) = previous
        row["tepe"] = metrics.tepe(prev_disp, disparity, prev_gt, gt, prev_valid, valid)
    row["_gt"] = (gt, valid)
    return row


def _summarise(rows: list[dict], gt_count: int) -> dict:
    scored = [r for r in rows if r.get("gt", True) is not None]
    keys = ("epe", "d1", "bad3", "tepe")
    mean = {k: float(np.nanmean([r[k] for r in scored if k in r])) if any(k in r for r in scored) else float("nan") for k in keys}
    return {"frames_scored": len(scored), "gt_files": gt_count, "mean": mean, "per_frame": scored}


def _describe_problems(source: StereoSource, count: int) -> list[str]:
    problems = []
    p = source.problems
    if p.length_mismatch:
        problems.append(f"left has {p.length_mismatch[0]} frames, right has {p.length_mismatch[1]}: processed the {count} common frames")
    if p.truncated_at is not None:
        problems.append(f"{p.truncated_detail}; stopped there after {count} good frames")
    return problems
