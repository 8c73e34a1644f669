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
from dataclasses import dataclass, field
from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from recsm_export.cli.config_options import config_command
from recsm_export.camera.calibration import load_calibration
from recsm_export.errors import RunError
from recsm_export.extras import MissingExtraError, require_extra
from recsm_export.runtime import RunnerOptions
from recsm_export.stream.decoder_log import DecoderLog
from recsm_export.stream.job import RunOptions, run_one
from recsm_export.stream.output_options import OutputOptions
from recsm_export.stream.ros_bag import bag_format as input_bag_format, bag_topics, stereo_topics
from recsm_export.stream.ros_bag_writer import DEPTH_ENCODINGS, DEPTH_WITH_RIG, FORMATS as BAG_FORMATS, BagOutput
from recsm_export.stream.foxglove_sink import DEFAULT_PORT as FOXGLOVE_PORT, FoxgloveOptions
from recsm_export.stream.source_spec import SourceSpec

from .arguments import comma_list, optional_value

app = typer.Typer(add_completion=False, help=__doc__)
# soft_wrap: an error stays on one line, whatever the terminal width. The terminal is decided now:
# while a stream runs, stderr goes through DecoderLog's pipe and would no longer look like one.
console = Console(stderr=True, soft_wrap=True, force_terminal=sys.stderr.isatty() or None)


def default_out(video: Path) -> Path:
    video = Path(video)
    return video.parent / f"{video.stem if video.is_file() else video.name}_recsm"


def fail(message: str, code: int = 1):
    console.print(f"[red]error:[/red] {escape(message)}")
    raise typer.Exit(code)


def option(default, help: str, *flags: str, **settings):
    """A RunCommand field with its command-line spelling and help (recsm_export/cli/config_options.py)."""
    return field(default=default, metadata={"help": help, **({"flags": flags} if flags else {}), **settings})


@dataclass(frozen=True)
class RunCommand:
    """Every option of recsm-run, written once: the command is generated from these fields, and `one_stream` and
    `many_streams` each take what their mode uses."""

    bundle: Path = field(metadata={"argument": True, "help": "bundle directory written by recsm-export"})
    video: Path | None = option(None, "side-by-side video, left video (with --right), or a folder of left/right images", "--video")
    videos: Path | None = option(None, "many streams: a folder of sources, or a list file of 'VIDEO [--right VIDEO] [--gt DIR]' lines "
                                       "(needs --out)", "--videos")
    workers: int = option(1, "with --videos: Ray workers, one stream at a time each (locally each gets cores/N threads)", "--workers", min=1)
    ray_address: str | None = option(None, "with --videos: join this Ray cluster (default: a local Ray on 127.0.0.1)", "--ray-address")
    right: Path | None = option(None, "right-view video when --video is the left view", "--right")
    camera: str | None = option(None, "a live side-by-side stereo camera: a V4L2 index or device (0, /dev/video2) or a stream URL "
                                      "(rtsp://, udp://, http:// MJPEG); the newest frame is stepped, the others dropped and "
                                      "counted; Ctrl-C or --max-frames ends it", "--camera")
    bag: Path | None = option(None, "a ROS 1 .bag or ROS 2 bag folder (.db3 or .mcap) with left and right image topics; their "
                                    "CameraInfo, when present, is the rig", "--bag")
    left_topic: str | None = option(None, "with --bag: the left image topic (default: the one left/right pair in the bag)",
                                    "--left-topic")
    right_topic: str | None = option(None, "with --bag: the right image topic", "--right-topic")
    list_topics: bool = option(False, "with --bag: list its topics, types and message counts, and stop", "--list-topics")
    stamp_tolerance_ms: float = option(10.0, "with --bag: left and right images pair when their header stamps are this close",
                                       "--stamp-tolerance-ms", min=0.0)
    out_bag: Path | None = option(None, "with --bag: also write the results as ROS messages to this new bag (DisparityImage, "
                                        "depth Image, PointCloud2; stamped like the source)", "--out-bag")
    out_bag_format: str | None = option(None, "ros1 (.bag), ros2 (sqlite3) or mcap (ROS 2) (default: the input bag's)",
                                        "--out-bag-format")
    bag_depth: str | None = option(None, "with --out-bag: a depth Image topic, 32FC1 metres or 16UC1 millimetres (needs the "
                                         "rig; default: 32FC1 when the rig is known)", "--bag-depth")
    cloud_every: int = option(0, "with --out-bag: a PointCloud2 every N frames (needs the rig; 0: none)", "--cloud-every", min=0)
    out: Path | None = option(None, "output folder (default: next to the input, <name>_recsm)", "--out")
    overwrite: bool = option(False, "replace an earlier recsm-run result folder", "--overwrite")
    resume: bool = option(False, "continue an interrupted run in --out after its last complete frame, exactly as if it had not "
                                 "stopped", "--resume")
    png: bool = option(True, "KITTI 16-bit disparity PNGs", "--png/--no-png")
    npy: bool = option(False, "also .npy float32 disparities", "--npy")
    preview: bool = option(False, "preview.mp4: left frame beside its colourised disparity", "--preview")
    confidence: bool = option(False, "confidence/: the per-pixel confidence (P(disparity within KITTI's rule)) as uint16 PNGs, "
                                     "value x 65535, and .npy with --npy", "--confidence")
    min_confidence: float = option(0.0, "mark pixels whose confidence is below this invalid in every output (PNG 0, npy NaN, "
                                        "no point, depth 0 / NaN, below the DisparityImage's min_disparity; 0: keep all)",
                                   "--min-confidence", min=0.0, max=1.0)
    png_compression: int = option(OutputOptions.png_compression, "zlib level of the 16-bit PNGs, 0..9: 0 stores them (the fastest, "
                                  "files 1.7x as large as level 1's), higher levels compress more slowly; the pixels are the same",
                                  "--png-compression", min=0, max=9)
    resume_every: int = option(10, "save the resume point every N frames (and at the first and last frame and on SIGINT/SIGTERM)",
                               "--resume-every", min=1)
    gt: Path | None = option(None, "folder of KITTI ground-truth PNGs: adds EPE, D1, bad-3, TEPE", "--gt")
    k: int | None = option(None, "SCS count (default: the largest in the bundle)", "--k", min=1)
    providers: str | None = option(None, "comma-separated providers to choose from, e.g. openvino,cpu (default: the fastest one the "
                                         "bundle was validated on that is usable here)", "--providers")
    precision: str | None = option(None, "the bundle's precision variant to run, e.g. int8 or bf16 (default: the fastest validated "
                                         "one usable here)", "--precision")
    keyframe_every: int | None = option(None, "re-seed through the keyframe graph every N frames", "--keyframe-every", min=1)
    max_frames: int | None = option(None, "stop after N frames", "--max-frames", min=1)
    threads: int = option(0, "ONNX Runtime intra-op threads (0: default)", "--threads", min=0)
    fit: str = option("pad", "frames smaller than the bundle: 'pad' them, or 'scale' them up to fill it (disparities scale too: "
                             "better for far scenes, worse for near ones)", "--fit")
    left_right: bool = option(False, "the confidence from a second, mirrored pass of the bundle per frame (left-right agreement): "
                                     "about twice the time per frame", "--left-right")
    calib: Path | None = option(None, "rig calibration: recsm-calibrate's YAML, KITTI calib_cam_to_cam.txt, or a minimal fx/baseline "
                                      "file; raw frames are rectified first", "--calib")
    depth: bool = option(False, "depth/: 16-bit PNG depth in millimetres, 0 = invalid (needs --calib)", "--depth")
    depth_npy: bool = option(False, "depth_npy/: float32 depth in metres, 0 = invalid (needs --calib)", "--depth-npy")
    ply_every: int = option(0, "ply/: a coloured point cloud every N frames (needs --calib; 0: none)", "--ply-every", min=0)
    depth_preview: bool = option(False, "depth_preview.mp4: left frame beside its colourised depth (needs --calib)", "--depth-preview")
    foxglove: int | None = option(None, f"also serve a Foxglove live view on this port (alone: {FOXGLOVE_PORT}; 0: any free port): "
                                        "left image, disparity, confidence, point cloud (with the rig)", "--foxglove",
                                  metavar="[PORT]")
    foxglove_host: str = option("127.0.0.1", "the address the Foxglove live view binds", "--foxglove-host")

    # The options of one stream only, by field: what --videos refuses.
    ONE_STREAM_ONLY = ("video", "right", "camera", "gt", "calib", "depth", "depth_npy", "ply_every", "depth_preview", "resume", "overwrite",
                       "bag", "out_bag", "list_topics", "foxglove")

    def given_for_one_stream(self) -> list[str]:
        return [f"--{name.replace('_', '-')}" for name in self.ONE_STREAM_ONLY if getattr(self, name)]

    def output_options(self) -> OutputOptions:
        """What each stream writes (one stream, or every stream of --videos)."""
        return OutputOptions(write_png=self.png, write_npy=self.npy, preview=self.preview, write_confidence=self.confidence,
                             min_confidence=self.min_confidence, png_compression=self.png_compression)

    def runner_options(self) -> RunnerOptions:
        """How the runner runs (one stream, or each worker of --videos, whose threads the fleet may set)."""
        try:
            return RunnerOptions(tuple(comma_list(self.providers)) or None, self.k, self.precision, self.keyframe_every,
                                 self.threads, self.fit, self.left_right)
        except ValueError as error:  # a bad value of an option: typer's usage error (exit 2); the message names the field
            raise typer.BadParameter(str(error), param_hint=f"--{str(error).split()[0].rstrip(':').replace('_', '-')}") from error


def run(command: RunCommand) -> None:
    if not 0.0 <= command.min_confidence <= 1.0:  # NaN passes typer's range
        raise typer.BadParameter(f"must be a number in 0..1, got {command.min_confidence}", param_hint="--min-confidence")
    command.runner_options()  # a bad value: typer's usage error, exit 2, as for the ranges above
    for value, choices, flag in ((command.out_bag_format, BAG_FORMATS, "--out-bag-format"),
                                 (command.bag_depth, DEPTH_ENCODINGS, "--bag-depth")):
        if value is not None and value not in choices:
            raise typer.BadParameter(f"must be one of {', '.join(choices)}, got {value!r}", param_hint=flag)
    try:
        if command.list_topics:
            code = list_bag_topics(command)
        else:
            code = many_streams(command) if command.videos is not None else one_stream(command)
    except (RunError, OSError) as error:  # OSError: a full or read-only disk too
        fail(str(error))
    if code:
        raise typer.Exit(code)


config_command(app, RunCommand, run)


def list_bag_topics(command: RunCommand) -> int:
    """--list-topics: the bag's topics, and the stereo pair recsm-run would take."""
    if command.bag is None:
        raise RunError("--list-topics lists a bag's topics: give --bag PATH")
    topics = bag_topics(command.bag)
    table = Table("topic", "type", "messages")
    for topic in topics:
        table.add_row(escape(topic.name), escape(topic.msgtype), str(topic.count))
    Console().print(table)
    pairs = stereo_topics(topics)
    Console().print(f"stereo pairs: {', '.join(f'{l} / {r}' for l, r in pairs) if pairs else 'none found by name'}", markup=False)
    return 0


class FramesBar:
    """The one stream's progress bar, shown from its first frame on: what fails before (the bundle, the source, the
    resume point) is one line alone."""

    COLUMNS = (TextColumn("recsm-run"), BarColumn(), TextColumn("{task.completed} frames"), TextColumn("{task.fields[fps]:.1f} fps"),
               TimeElapsedColumn())

    def __init__(self, total: int | None):
        self.total, self.bar, self.task = total, None, None

    def __call__(self, frames: int, fps: float) -> None:
        if self.bar is None:
            self.bar = Progress(*self.COLUMNS, console=console)
            self.bar.start()
            self.task = self.bar.add_task("run", total=self.total, fps=0.0)
        self.bar.update(self.task, completed=frames, fps=fps)

    def __enter__(self) -> "FramesBar":
        return self

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.stop()


def bag_output(command: RunCommand, spec: SourceSpec) -> BagOutput | None:
    if command.out_bag is None:
        return None
    if not spec.is_bag:
        raise RunError("--out-bag belong to a bag input (--bag PATH)")
    bag_format = BAG_FORMATS[command.out_bag_format] if command.out_bag_format else input_bag_format(Path(spec.bag or spec.video))
    return BagOutput(command.out_bag, bag_format, command.bag_depth or DEPTH_WITH_RIG, command.cloud_every)


def one_stream(command: RunCommand) -> int:
    """--video, --bag or --camera: one stream in this process. Returns the exit code."""
    spec = SourceSpec(video=command.video and str(command.video), right=command.right and str(command.right),
                      camera=command.camera, bag=command.bag and str(command.bag), left_topic=command.left_topic,
                      right_topic=command.right_topic, stamp_tolerance_ms=command.stamp_tolerance_ms)
    if command.camera is not None and command.out is None:
        raise RunError("--camera needs --out DIR: a live stream has no file to put its results beside")
    if command.gt is not None and not command.gt.is_dir():
        raise RunError(f"{command.gt}: --gt must be a folder of KITTI disparity PNGs")
    inputs = (command.video, command.right, command.bag, command.bundle, command.gt, command.calib)
    try:
        options = RunOptions(out=command.out or default_out(command.video or command.bag), **vars(command.output_options()),
                             overwrite=command.overwrite, max_frames=command.max_frames, gt_dir=command.gt, resume_every=command.resume_every,
                             calibration=load_calibration(command.calib) if command.calib is not None else None,
                             write_depth=command.depth, write_depth_npy=command.depth_npy,
                             ply_every=command.ply_every, depth_preview=command.depth_preview,
                             protected=tuple(p for p in inputs if p is not None), resume=command.resume,
                             out_bag=bag_output(command, spec),
                             foxglove=None if command.foxglove is None else FoxgloveOptions(command.foxglove, command.foxglove_host),
                             log=lambda message: console.print(escape(message)))
    except ValueError as error:
        raise RunError(str(error)) from error
    try:
        with FramesBar(command.max_frames) as bar, DecoderLog() as decoder_log:
            result = run_one(command.bundle, spec, options, command.runner_options(), progress=bar, decoder_log=decoder_log)
    except ValueError as error:  # a frame or a ground-truth file the run could not take
        raise RunError(str(error)) from error
    report_stream(result)
    return result.exit_code


def report_stream(result) -> None:
    for warning in result.stats.get("warnings", []):
        console.print(f"[yellow]warning:[/yellow] {escape(warning)}")
    for note in result.notes:
        console.print(f"note: {escape(note)}")
    if result.stats.get("fallback"):
        console.print(f"[yellow]fallback:[/yellow] {escape(result.stats['fallback'])}")
    console.print(f"{result.frames} frames in {result.seconds:.1f} s ({result.fps:.2f} fps) on {result.stats['provider']} "
                  f"({result.stats.get('precision', 'fp32')}), "
                  f"K={result.stats['k']}, {result.stats['keyframes']} keyframe(s): {result.stats['keyframe_reasons']}")
    if result.live:
        live, latency = result.live, result.live["latency_ms"]
        console.print(f"live: {live['frames_read']} frames read, {live['frames_stepped']} stepped, {live['frames_dropped']} dropped; "
                      f"latency capture to disparity p50 {latency['p50'] or 0:.0f} ms, p99 {latency['p99'] or 0:.0f} ms")
    if result.metrics:
        m = result.metrics["mean"]
        console.print(f"vs ground truth ({result.metrics['frames_scored']} frames): EPE {m['epe']:.3f} px, D1 {100 * m['d1']:.2f} %, "
                      f"bad-3 {100 * m['bad3']:.2f} %, TEPE {m['tepe']:.3f} px")
        if "d1_kept" in m:
            console.print(f"on the pixels kept by --min-confidence ({100 * m['density_kept']:.1f} % of those with ground truth): "
                          f"D1 {100 * m['d1_kept']:.2f} %; area between the sparsification curve and the oracle's {m['ause']:.4f}")
    console.print(f"results in {escape(str(result.out))}")
    for problem in result.problems:
        console.print(f"[yellow]problem:[/yellow] {escape(problem)}")
    if result.resumed_at is not None:
        console.print(f"resumed at frame {result.resumed_at}")
    if result.interrupted:
        console.print(f"[yellow]stopped[/yellow] by {signal.Signals(result.interrupted).name} after {result.frames} frames; "
                      f"{result.cannot_resume + '; rerun with --overwrite to start again' if result.cannot_resume else 'rerun with --resume to continue'}")


def many_streams(command: RunCommand) -> int:
    """--videos: every source on Ray workers, one stream per worker at a time. Returns the exit code."""
    from recsm_export.fleet.driver import ManyStreamsRequest, check_bundle, run_many
    from recsm_export.fleet.ray_workers import check_ray_address
    from recsm_export.fleet.source_list import read_sources

    given = command.given_for_one_stream()
    if command.video is not None or command.right is not None or command.gt is not None:
        raise RunError("--videos names every source (and its --right, --gt in a list file): drop --video, --right and --gt")
    if given:
        raise RunError(f"--videos does not take {', '.join(given)}: --calib and depth outputs are for one stream, and rerunning "
                       "the command resumes the job")
    if command.out is None:
        raise RunError("--videos needs --out DIR: the job's folder (one result folder per source, and job.json)")
    try:  # here too, so that its one line comes before the progress bar
        require_extra("ray", "many streams (--videos)")
    except MissingExtraError as error:
        raise RunError(str(error)) from error
    if command.ray_address is not None:
        check_ray_address(command.ray_address)
    try:
        runner = command.runner_options()
        request = ManyStreamsRequest(command.bundle, read_sources(command.videos), command.out, workers=command.workers,
                                     ray_address=command.ray_address, runner=runner, threads=runner.threads,
                                     outputs=command.output_options(), max_frames=command.max_frames)
    except ValueError as error:
        raise RunError(str(error)) from error
    check_bundle(request)  # here too (run_many checks it for any caller), so that its one line comes before the progress bar
    columns = (TextColumn("recsm-run"), BarColumn(), TextColumn("{task.completed}/{task.total} streams"),
               TextColumn("{task.fields[frames]} frames"), TimeElapsedColumn())
    try:
        with Progress(*columns, console=console) as bar:
            task = bar.add_task("streams", total=len(request.sources), frames=0)
            result = run_many(request, progress=lambda p: bar.update(task, completed=p.sources_finished, frames=p.frames),
                              log=lambda m: bar.console.print(m))
    except RuntimeError as error:  # Ray could not start or lost the job
        raise RunError(str(error)) from error
    job = result.manifest
    console.print(f"{job.count('done')} of {len(job.sources)} sources done ({len(result.skipped)} already done before), "
                  f"{result.frames_computed} frames in {result.seconds:.1f} s; job record {job.path}")
    for record in job.sources:
        if record.state == "failed":
            console.print(f"[red]failed:[/red] {escape(record.name)}: {escape(record.reason)}")
        for problem in record.problems:
            console.print(f"[yellow]problem:[/yellow] {escape(record.name)}: {escape(problem)}")
    if result.interrupted:
        console.print(f"[yellow]stopped[/yellow] by {signal.Signals(result.interrupted).name}; rerun the same command to resume")
    return result.exit_code


def main() -> None:
    app(optional_value(sys.argv[1:], "--foxglove", str(FOXGLOVE_PORT)), prog_name="recsm-run")
