"""recsm-run: stream stereo video through a RecSM bundle.

One stream: --video (and --right). Many streams: --videos LIST_OR_DIR --out DIR, spread over
Ray workers (pip install 'recsm-deploy[ray]'); rerunning the same command resumes the job.

Exit codes: 0 done; 1 bad input or bundle (nothing processed, nothing existing lost);
3 finished with input problems (a frame failed to decode, or left/right lengths differ):
every good frame before the problem is written and reported; with --videos, 3 also when some
sources failed (the others are done, job.json names the reasons); 130 / 143 stopped by SIGINT /
SIGTERM after the frame in flight (--resume continues; with --videos, rerun the command).
"""

from __future__ import annotations

import signal
import sys
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from ..calibration import CalibrationError, load_calibration
from ..decoder_log import DecoderLog
from ..runtime import BundleError, StreamRunner
from ..stream_job import OutputExistsError, RunOptions, run_stream
from ..streams import StreamError, open_source
from .arguments import comma_list

app = typer.Typer(add_completion=False, help=__doc__)
# soft_wrap: an error stays on one line, whatever the terminal width. The terminal is decided now:
# while a stream runs, stderr goes through DecoderLog's pipe and would no longer look like one.
console = Console(stderr=True, soft_wrap=True, force_terminal=sys.stderr.isatty() or None)


def default_out(video: Path) -> Path:
    video = Path(video)
    return video.parent / f"{video.stem if video.is_file() else video.name}_recsm"


def fail(message: str, code: int = 1):
    console.print(f"[red]error:[/red] {message}")
    raise typer.Exit(code)


@app.command()
def run(
    bundle: Path = typer.Argument(..., help="bundle directory written by recsm-export"),
    video: Optional[Path] = typer.Option(None, "--video", help="side-by-side video, left video (with --right), or a folder of left/right images"),
    videos: Optional[Path] = typer.Option(None, "--videos", help="many streams: a folder of sources, or a list file of 'VIDEO [--right VIDEO] [--gt DIR]' lines (needs --out)"),
    workers: int = typer.Option(1, "--workers", help="with --videos: Ray workers, one stream at a time each (locally each gets cores/N threads)"),
    ray_address: Optional[str] = typer.Option(None, "--ray-address", help="with --videos: join this Ray cluster (default: a local Ray on 127.0.0.1)"),
    right: Optional[Path] = typer.Option(None, "--right", help="right-view video when --video is the left view"),
    out: Optional[Path] = typer.Option(None, help="output folder (default: next to the input, <name>_recsm)"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an earlier recsm-run result folder"),
    resume: bool = typer.Option(False, "--resume", help="continue an interrupted run in --out after its last complete frame, exactly as if it had not stopped"),
    png: bool = typer.Option(True, "--png/--no-png", help="KITTI 16-bit disparity PNGs"),
    npy: bool = typer.Option(False, "--npy", help="also .npy float32 disparities"),
    preview: bool = typer.Option(False, "--preview", help="preview.mp4: left frame beside its colourised disparity"),
    gt: Optional[Path] = typer.Option(None, "--gt", help="folder of KITTI ground-truth PNGs: adds EPE, D1, bad-3, TEPE"),
    k: Optional[int] = typer.Option(None, help="SCS count (default: the largest in the bundle)"),
    providers: Optional[str] = typer.Option(None, help="comma-separated providers to choose from, e.g. openvino,cpu (default: the fastest one the bundle was validated on that is usable here)"),
    precision: Optional[str] = typer.Option(None, help="the bundle's precision variant to run, e.g. int8 or bf16 (default: the fastest validated one usable here)"),
    keyframe_every: Optional[int] = typer.Option(None, help="re-seed through the keyframe graph every N frames"),
    max_frames: Optional[int] = typer.Option(None, help="stop after N frames"),
    threads: int = typer.Option(0, help="ONNX Runtime intra-op threads (0: default)"),
    fit: str = typer.Option("pad", help="frames smaller than the bundle: 'pad' them, or 'scale' them up to fill it (disparities scale too: better for far scenes, worse for near ones)"),
    calib: Optional[Path] = typer.Option(None, "--calib", help="rig calibration: recsm-calibrate's YAML, KITTI calib_cam_to_cam.txt, or a minimal fx/baseline file; raw frames are rectified first"),
    depth: bool = typer.Option(False, "--depth", help="depth/: 16-bit PNG depth in millimetres, 0 = invalid (needs --calib)"),
    depth_npy: bool = typer.Option(False, "--depth-npy", help="depth_npy/: float32 depth in metres, 0 = invalid (needs --calib)"),
    ply_every: int = typer.Option(0, help="ply/: a coloured point cloud every N frames (needs --calib; 0: none)"),
    depth_preview: bool = typer.Option(False, "--depth-preview", help="depth_preview.mp4: left frame beside its colourised depth (needs --calib)"),
) -> None:
    if videos is not None:
        if video is not None or right is not None or gt is not None:
            fail("--videos names every source (and its --right, --gt in a list file): drop --video, --right and --gt")
        if calib or depth or depth_npy or ply_every or depth_preview or resume or overwrite:
            fail("--videos does not take --calib, depth outputs, --resume or --overwrite: rerunning the command resumes the job")
        if out is None:
            fail("--videos needs --out DIR: the job's folder (one result folder per source, and job.json)")
        raise typer.Exit(_run_many(bundle, videos, out, workers, ray_address, k=k, providers=providers, precision=precision,
                                   keyframe_every=keyframe_every, threads=threads, png=png, npy=npy, preview=preview,
                                   max_frames=max_frames, fit=fit))
    if video is None:
        fail("name the input: --video PATH (one stream) or --videos LIST_OR_DIR (many)")
    try:
        source = open_source(video, right)
    except StreamError as error:
        fail(str(error))
    if gt is not None and not gt.is_dir():
        fail(f"{gt}: --gt must be a folder of KITTI disparity PNGs")
    calibration = None
    if calib is not None:
        try:
            calibration = load_calibration(calib)
            calibration.check_frame_size(source.frame_size[1], source.frame_size[0])
        except CalibrationError as error:
            fail(str(error))
    try:
        runner = StreamRunner.open(bundle, providers=comma_list(providers) or None,
                                   k=k, keyframe_every=keyframe_every, threads=threads, fit=fit, precision=precision)
    except BundleError as error:
        fail(f"bundle failed verification: {error}")
    except (ValueError, RuntimeError) as error:
        fail(str(error))
    try:
        options = RunOptions(out=out or default_out(video), write_png=png, write_npy=npy, preview=preview, overwrite=overwrite,
                             max_frames=max_frames, gt_dir=gt, calibration=calibration, write_depth=depth,
                             write_depth_npy=depth_npy, ply_every=ply_every, depth_preview=depth_preview,
                             protected=tuple(p for p in (video, right, bundle, gt, calib) if p is not None), resume=resume)
    except ValueError as error:
        fail(str(error))
    columns = (TextColumn("recsm-run"), BarColumn(), TextColumn("{task.completed} frames"), TextColumn("{task.fields[fps]:.1f} fps"),
               TimeElapsedColumn())
    try:
        with Progress(*columns, console=console) as bar:
            task = bar.add_task("run", total=max_frames, fps=0.0)
            with DecoderLog() as decoder_log:
                result = run_stream(runner, source, options, progress=lambda n, fps: bar.update(task, completed=n, fps=fps),
                                    decoder_log=decoder_log)
    except OutputExistsError as error:
        fail(str(error))
    except (OSError, ValueError) as error:
        fail(str(error))
    for warning in result.stats.get("warnings", []):
        console.print(f"[yellow]warning:[/yellow] {warning}")
    if result.stats.get("fallback"):
        console.print(f"[yellow]fallback:[/yellow] {result.stats['fallback']}")
    console.print(f"{result.frames} frames in {result.seconds:.1f} s ({result.fps:.2f} fps) on {result.stats['provider']} "
                  f"({result.stats.get('precision', 'fp32')}), "
                  f"K={result.stats['k']}, {result.stats['keyframes']} keyframe(s): {result.stats['keyframe_reasons']}")
    if result.metrics:
        m = result.metrics["mean"]
        console.print(f"vs ground truth ({result.metrics['frames_scored']} frames): EPE {m['epe']:.3f} px, D1 {100 * m['d1']:.2f} %, "
                      f"bad-3 {100 * m['bad3']:.2f} %, TEPE {m['tepe']:.3f} px")
    console.print(f"results in {result.out}")
    for problem in result.problems:
        console.print(f"[yellow]problem:[/yellow] {problem}")
    if result.resumed_at is not None:
        console.print(f"resumed at frame {result.resumed_at}")
    if result.interrupted:
        console.print(f"[yellow]stopped[/yellow] by {signal.Signals(result.interrupted).name} after {result.frames} frames; "
                      "rerun with --resume to continue")
    if result.exit_code:
        raise typer.Exit(result.exit_code)


def _run_many(bundle: Path, videos: Path, out: Path, workers: int, ray_address: str | None, *, k, providers, precision, keyframe_every,
              threads, png, npy, preview, max_frames, fit) -> int:
    from ..job_manifest import JobError
    from ..many_streams import ManyStreamsRequest, run_many
    from ..source_list import SourceListError, read_sources

    try:
        request = ManyStreamsRequest(bundle, read_sources(videos), out, workers=workers, ray_address=ray_address, k=k,
                                     providers=comma_list(providers) or None, precision=precision,
                                     keyframe_every=keyframe_every, threads=threads, write_png=png, write_npy=npy,
                                     preview=preview, max_frames=max_frames, fit=fit)
    except (SourceListError, ValueError) as error:
        fail(str(error))
    columns = (TextColumn("recsm-run"), BarColumn(), TextColumn("{task.completed}/{task.total} streams"),
               TextColumn("{task.fields[frames]} frames"), TimeElapsedColumn())
    try:
        with Progress(*columns, console=console) as bar:
            task = bar.add_task("streams", total=len(request.sources), frames=0)
            result = run_many(request, progress=lambda p: bar.update(task, completed=p.sources_finished, frames=p.frames),
                              log=lambda m: bar.console.print(m))
    except BundleError as error:
        fail(f"bundle failed verification: {error}")
    except (OutputExistsError, JobError, RuntimeError, OSError) as error:
        fail(str(error))
    job = result.manifest
    console.print(f"{job.count('done')} of {len(job.sources)} sources done ({len(result.skipped)} already done before), "
                  f"{result.frames_computed} frames in {result.seconds:.1f} s; job record {job.path}")
    for record in job.sources:
        if record.state == "failed":
            console.print(f"[red]failed:[/red] {record.name}: {record.reason}")
        for problem in record.problems:
            console.print(f"[yellow]problem:[/yellow] {record.name}: {problem}")
    if result.interrupted:
        console.print(f"[yellow]stopped[/yellow] by {signal.Signals(result.interrupted).name}; rerun the same command to resume")
    return result.exit_code


def main() -> None:
    app()
