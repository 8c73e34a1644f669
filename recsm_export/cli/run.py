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

import dataclasses
import signal
import sys
from dataclasses import dataclass, field
from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from recsm_export.cli.config_options import config_command, given_flags
from recsm_export.errors import RunError
from recsm_export.runtime.runner_options import RunnerOptions, option
from recsm_export.stream.decoder_log import DecoderLog
from recsm_export.stream.job import run_one
from recsm_export.stream.ros_bag import bag_topics, stereo_topics
from recsm_export.stream.foxglove_sink import DEFAULT_PORT as FOXGLOVE_PORT
from recsm_export.stream.output_options import CONFIDENCE, OUTPUTS
from recsm_export.stream.run_options import INPUT, RESUME, ROS, RunOptions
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


FLEET, RUNTIME = "Fleet (--videos)", "Runtime"


@dataclass(frozen=True)
class RunCommand:
    """recsm-run's options: its own (the bundle, --calib, the fleet's) and its groups', each written once in the
    dataclass it configures (SourceSpec, RunOptions with OutputOptions, BagOutput and FoxgloveOptions, RunnerOptions);
    the command is generated from these fields (config_options.py)."""

    bundle: Path = field(metadata={"argument": True, "help": "bundle directory written by recsm-export"})
    source: SourceSpec | None = option(None, "the one stream's input (None with --videos)")
    list_topics: bool = option(False, "with --bag: list its topics, types and message counts, and stop", "--list-topics",
                               panel=ROS, one_stream=True)
    videos: Path | None = option(None, "many streams: a folder of sources, or a list file of 'VIDEO [--right VIDEO] "
                                 "[--gt DIR]' lines (needs --out)", "--videos", panel=FLEET)
    workers: int = option(1, "with --videos: Ray workers, one stream at a time each (locally each gets cores/N threads)",
                          "--workers", min=1, panel=FLEET)
    ray_address: str | None = option(None, "with --videos: join this Ray cluster (default: a local Ray on 127.0.0.1)",
                                     "--ray-address", panel=FLEET)
    run: RunOptions = option(None, "what each stream writes, where, how far")
    runner: RunnerOptions = option(None, "how the runner runs", panel=RUNTIME)

    def given_for_one_stream(self) -> list[str]:
        """The options of one stream only that this command gives: what --videos refuses."""
        return given_flags(self, "one_stream")


def run(command: RunCommand) -> None:
    try:
        if command.list_topics:
            code = list_bag_topics(command)
        else:
            code = many_streams(command) if command.videos is not None else one_stream(command)
    except (RunError, OSError) as error:  # OSError: a full or read-only disk too
        fail(str(error))
    if code:
        raise typer.Exit(code)


config_command(app, RunCommand, run, refused=lambda error: fail(str(error)),
               panels=(INPUT, OUTPUTS, CONFIDENCE, RESUME, FLEET, ROS, RUNTIME))


def list_bag_topics(command: RunCommand) -> int:
    """--list-topics: the bag's topics, and the stereo pair recsm-run would take."""
    if command.source is None or not command.source.is_bag:
        raise RunError("--list-topics lists a bag's topics: give --bag PATH")
    topics = bag_topics(Path(command.source.bag or command.source.video))
    table = Table("topic", "type", "messages")
    for topic in topics:
        table.add_row(escape(topic.name), escape(topic.msgtype), str(topic.count))
    Console().print(table)
    pairs = stereo_topics(topics)
    Console().print(f"stereo pairs: {', '.join(f'{l} / {r}' for l, r in pairs) if pairs else 'none found by name'}", markup=False)
    return 0


class LiveBar:
    """A progress bar shown from the first progress on, so that what fails before (the bundle, the source, the resume
    point, Ray) is one line alone."""

    def __init__(self, *columns, total: int | None = None, **fields):
        self.columns, self.total, self.fields, self.bar, self.task = columns, total, fields, None, None

    def update(self, **values) -> None:
        if self.bar is None:
            self.bar = Progress(*self.columns, console=console)
            self.bar.start()
            self.task = self.bar.add_task("run", total=self.total, **self.fields)
        self.bar.update(self.task, **values)

    def print(self, message: str) -> None:
        console.print(message)  # above the bar while it shows

    def __enter__(self) -> "LiveBar":
        return self

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.stop()


def one_stream(command: RunCommand) -> int:
    """--video, --bag or --camera: one stream in this process. Returns the exit code."""
    spec = command.source or SourceSpec()  # none named: SourceSpec says how to name one
    options = command.run
    if spec.camera is not None and options.out is None:
        raise RunError("--camera needs --out DIR: a live stream has no file to put its results beside")
    if options.gt_dir is not None and not options.gt_dir.is_dir():
        raise RunError(f"{options.gt_dir}: --gt must be a folder of KITTI disparity PNGs")
    inputs = (*spec.inputs(), command.bundle, options.gt_dir, options.calib)
    try:
        options = dataclasses.replace(options, out=options.out or default_out(Path(spec.video or spec.bag)),
                                      protected=tuple(p for p in inputs if p is not None),
                                      log=lambda message: console.print(escape(message)))
    except ValueError as error:
        raise RunError(str(error)) from error
    try:
        with LiveBar(TextColumn("recsm-run"), BarColumn(), TextColumn("{task.completed} frames"),
                     TextColumn("{task.fields[fps]:.1f} fps"), TimeElapsedColumn(), total=options.max_frames, fps=0.0) as bar, \
                DecoderLog() as decoder_log:
            result = run_one(command.bundle, spec, options, command.runner,
                             progress=lambda frames, fps: bar.update(completed=frames, fps=fps), decoder_log=decoder_log)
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
    from recsm_export.fleet.driver import ManyStreamsRequest, run_many
    from recsm_export.fleet.source_list import read_sources

    given = command.given_for_one_stream()
    if command.source is not None and (command.source.video or command.source.right) or command.run.gt_dir is not None:
        raise RunError("--videos names every source (and its --right, --gt in a list file): drop --video, --right and --gt")
    if given:
        raise RunError(f"--videos does not take {', '.join(given)}: --calib and depth outputs are for one stream, and rerunning "
                       "the command resumes the job")
    if command.run.out is None:
        raise RunError("--videos needs --out DIR: the job's folder (one result folder per source, and job.json)")
    try:
        request = ManyStreamsRequest(command.bundle, read_sources(command.videos), command.run.out, workers=command.workers,
                                     ray_address=command.ray_address, runner=command.runner, threads=command.runner.threads,
                                     outputs=command.run.output_options(), max_frames=command.run.max_frames)
    except ValueError as error:
        raise RunError(str(error)) from error
    try:
        with LiveBar(TextColumn("recsm-run"), BarColumn(), TextColumn("{task.completed}/{task.total} streams"),
                     TextColumn("{task.fields[frames]} frames"), TimeElapsedColumn(), total=len(request.sources), frames=0) as bar:
            result = run_many(request, progress=lambda p: bar.update(completed=p.sources_finished, frames=p.frames),
                              log=bar.print)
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
