"""Many stereo streams through one bundle, spread over Ray actors (`recsm-run BUNDLE --videos ...`).

Each stream is a sequence (every step needs the previous disparity), so it goes through one
worker (`worker.StreamWorker`, a Ray actor with its own sessions) from its first frame to
its last, never split. The driver (this module) is the only writer of the job folder:

- every source is computed into a staging folder of its own and moved to `OUT/NAME` only when
  complete, so a visible result is always whole;
- `job.json` (`job_manifest.py`) records each source's state; a rerun of the same command skips
  the done ones after verifying their checksum and redoes the rest from their first frame;
- a worker that dies (its process killed, its machine lost) has its stream rescheduled on a
  fresh worker and redone from the keyframe, up to `max_attempts` times; a source that is bad
  input fails alone, with its reason;
- SIGINT / SIGTERM stop the job: the workers are stopped, the unfinished sources go back to
  pending, and the manifest says so.

Locally, Ray is started in this process on this machine's cores, bound to 127.0.0.1; with
`ray_address` the job joins that cluster (every node must see the bundle, the sources and --out
under the same paths).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from recsm_export.files.staging import NotOursError, commit, process_alive, recover_leftovers
from recsm_export.errors import RunError
from recsm_export.runtime import BundleError, RunnerOptions, load_manifest, sha256_file
from recsm_export.runtime.graph_sessions import check_bundle_graphs
from recsm_export.stream.job import bundle_refused
from recsm_export.stream.output_folder import OutputExistsError, is_run_output, refuse_output_over_inputs
from recsm_export.stream.signals import EXIT_CODES, StopOnSignal

from .job_manifest import JOB_FILE, JobManifest, folder_checksum, source_identity
from .job_lock import LOCK_FILE, JobLock
from recsm_export.stream.output_options import OutputOptions

from .ray_workers import RayWorkers, check_ray
from .source_list import SourceSpec


@dataclass
class ManyStreamsRequest:
    bundle: Path
    sources: list[SourceSpec]
    out: Path
    workers: int = 1  # one worker with all the cores; more pay off with cores to spare or on a cluster (see the README)
    ray_address: str | None = None  # None: a local Ray on this machine, bound to 127.0.0.1
    runner: RunnerOptions = field(default_factory=RunnerOptions)  # how each worker's runner runs (its threads: below)
    threads: int = 0  # per worker; 0: this machine's cores shared evenly between the local workers
    outputs: OutputOptions = field(default_factory=OutputOptions)  # what each stream writes, as one stream's run does
    max_frames: int | None = None
    max_attempts: int = 3  # a source whose worker died this many times fails

    def __post_init__(self) -> None:
        if self.workers < 1:
            raise ValueError(f"--workers must be at least 1, got {self.workers}")
        if self.max_frames is not None and self.max_frames < 1:
            raise ValueError(f"max_frames must be at least 1, got {self.max_frames}")
        if not self.sources:
            raise ValueError("no sources to run")

    def settings(self) -> dict:
        """What the outputs depend on: a rerun must ask for the same to resume."""
        manifest = Path(self.bundle) / "manifest.json"
        return {"bundle": str(Path(self.bundle).absolute()),
                "bundle_manifest_sha256": sha256_file(manifest) if manifest.is_file() else None,
                **self.runner.identity(), **self.outputs.identity(), "max_frames": self.max_frames}


@dataclass
class Progress:
    sources_total: int
    sources_finished: int  # done or failed
    frames: int  # frames written, the streams in flight included


@dataclass
class ManyStreamsResult:
    out: Path
    manifest: JobManifest
    seconds: float
    frames_computed: int  # by this invocation (skipped sources not counted)
    skipped: list[str] = field(default_factory=list)  # done sources verified and left as they were
    redone: list[str] = field(default_factory=list)  # sources rescheduled after their worker died
    interrupted: int | None = None
    ray_address: str = ""
    startup_seconds: float = 0.0  # Ray started (or joined) and the first workers ready, their sessions created

    @property
    def failed(self) -> list[str]:
        return [r.name for r in self.manifest.sources if r.state == "failed"]

    @property
    def exit_code(self) -> int:
        """0 all done; 3 some source failed or had input problems (the others are done); 130/143 interrupted."""
        if self.interrupted:
            return EXIT_CODES.get(self.interrupted, 1)
        troubled = self.failed or any(r.problems for r in self.manifest.sources)
        return 3 if troubled else 0


def make_job_folder(request: ManyStreamsRequest) -> Path:
    """The job's folder, checked (not over or inside an input, empty or a job) and made."""
    out = Path(request.out)
    inputs = (request.bundle, *[p for s in request.sources for p in s.inputs()])
    refuse_output_over_inputs(out, inputs)
    for path in inputs:  # and, since every source's result lands in it, never inside an input either
        if Path(path).resolve() in out.resolve().parents:
            raise OutputExistsError(f"--out {out} is inside the input {path}; choose a folder outside the inputs")
    if out.exists() and not out.is_dir():
        raise OutputExistsError(f"--out {out} exists and is not a folder")
    if out.is_dir() and any(p.name != LOCK_FILE for p in out.iterdir()) and not (out / JOB_FILE).is_file():
        raise OutputExistsError(f"{out} is not empty and holds no {JOB_FILE}: not a recsm-run job; choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    return out


def open_job(request: ManyStreamsRequest, log) -> JobManifest:
    """The job's manifest (new, or the earlier run's with the same settings), leftovers of a killed run cleaned up."""
    out = Path(request.out)
    manifest = JobManifest.open(out, request.settings(), request.sources)
    for record in manifest.sources:
        recover_leftovers(out / record.name, log)
    return manifest


def verify_done(manifest: JobManifest, log) -> list[str]:
    """Done sources whose folder still has its checksum are skipped; every other source (running when
    the job stopped, failed, or done but changed since) goes back to pending and is tried again."""
    skipped = []
    for record in manifest.sources:
        folder = manifest.path.parent / record.name
        if record.state == "done":
            unchanged = folder.is_dir() and folder_checksum(folder) == record.checksum
            same_source = record.source_id in (None, source_identity(record.spec))  # None: recorded before identities
            if unchanged and same_source:
                skipped.append(record.name)
                continue
            if not folder.is_dir():
                record.notes.append(f"{folder} went missing after it was done; redone")
            elif not unchanged:  # edited, or holding the user's own files: set aside whole, never deleted
                aside = _free_name(folder, "changed")
                os.rename(folder, aside)
                record.notes.append(f"{folder} changed after it was done; set aside as {aside.name} (nothing deleted) and redone")
            if not same_source:
                record.notes.append("its source changed since it was done (another file under the same path); redone")
            log(f"{record.name}: {record.notes[-1]}")
        if record.state == "failed":
            record.notes.append(f"failed before ({record.reason}); tried again")
        # A fresh start: the notes keep the history, the rest describes the next try only.
        record.state, record.reason, record.worker_pid, record.worker_deaths = "pending", None, None, 0
        record.frames, record.checksum, record.metrics, record.problems = None, None, None, []
    return skipped


def check_bundle(request: ManyStreamsRequest) -> None:
    """RunError in one line for a bundle the workers would refuse (its checksums, its graphs' ports against the
    manifest, the K asked for) or one without the confidence the outputs need: before any worker starts or any folder
    changes, so a job that cannot start leaves nothing a rerun with the bundle fixed would refuse."""
    try:
        manifest = load_manifest(request.bundle)
        check_bundle_graphs(request.bundle, manifest, request.runner.k)
        request.outputs.check_bundle(manifest, request.bundle)
    except BundleError as error:
        raise bundle_refused(error) from error
    except ValueError as error:  # a K the bundle lacks, no confidence where the outputs need one
        raise RunError(str(error)) from error


def run_many(request: ManyStreamsRequest, progress: Callable[[Progress], None] | None = None, log=print) -> ManyStreamsResult:
    check_bundle(request)
    check_ray(request.ray_address)  # before the job folder or job.json exists: nothing a rerun would refuse is left
    with JobLock(make_job_folder(request)):  # one driver per job: before the manifest is read or anything cleaned up
        return _run_job(request, open_job(request, log), progress, log)


def _run_job(request: ManyStreamsRequest, manifest: JobManifest, progress, log) -> ManyStreamsResult:
    out = manifest.path.parent
    skipped = verify_done(manifest, log)
    manifest.save()
    started = time.perf_counter()
    result = ManyStreamsResult(out, manifest, 0.0, 0, skipped=skipped)
    pending = [r for r in manifest.sources if r.state == "pending"]
    if not pending:
        result.seconds = time.perf_counter() - started
        return result
    ray_started = time.perf_counter()
    workers = RayWorkers(request)
    result.ray_address, result.startup_seconds = workers.address, time.perf_counter() - ray_started
    stopped_early = False
    with StopOnSignal() as stop:  # after ray.init, which sets handlers of its own; Ray's shutdown inside it, so that
        try:                      # a signal during the shutdown is ours to answer (130/143), never Ray's handler's
            stopped_early = _schedule(request, manifest, pending, workers, stop, result, progress, log)
        finally:
            workers.shutdown()
    result.interrupted = stop.signal if stopped_early or stop.signal else None
    result.seconds = time.perf_counter() - started
    return result


def _schedule(request, manifest, pending, workers, stop, result, progress, log) -> bool:
    """Run the pending sources; True if a signal stopped it with work left (that work is pending again)."""
    ray = workers.ray
    out = manifest.path.parent
    idle, workers_started = [], time.perf_counter()
    for _ in range(min(request.workers, len(pending))):
        actor, pid = workers.start(stop)
        if actor is None:  # stopped while waiting; nothing was dispatched yet
            return True
        idle.append((actor, pid))
    result.startup_seconds += time.perf_counter() - workers_started
    in_flight = {}  # task ref -> (actor, pid, record, staging)

    def report() -> None:
        if progress is None:
            return
        live = 0
        for actor, _, _, _ in in_flight.values():
            try:
                live += ray.get(actor.progress.remote(), timeout=1)
            except Exception:  # a worker that died is handled by the scheduling loop
                pass
        finished = manifest.count("done") + manifest.count("failed")
        progress(Progress(len(manifest.sources), finished, result.frames_computed + live))

    while (pending or in_flight) and stop.signal is None:
        while pending and idle:
            (actor, pid), record = idle.pop(), pending.pop(0)
            staging = tempfile.mkdtemp(prefix=f".{record.name}.partial-{os.getpid()}-", dir=out)
            record.state, record.worker_pid, record.attempts = "running", pid, record.attempts + 1
            record.source_id = source_identity(record.spec)
            manifest.save()
            in_flight[actor.process.remote(record.spec, staging)] = (actor, pid, record, Path(staging))
        ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=0.2)
        for ref in ready:  # before a stop is looked at: a finished stream is kept, not redone
            actor, pid, record, staging = in_flight.pop(ref)
            try:
                outcome = ray.get(ref)
            except ray.exceptions.RayTaskError as error:  # the stream raised: this source fails, the worker is fine
                outcome = {"ok": False, "reason": f"{type(error.cause).__name__}: {error.cause}"}
            except ray.exceptions.RayError as error:  # the worker died or is unreachable: another one redoes the stream
                _lose_worker(ray, actor, pid, staging, local=request.ray_address is None)
                record.worker_pid, record.worker_deaths = None, record.worker_deaths + 1
                record.notes.append(f"worker {pid} died mid-stream")
                if record.worker_deaths < request.max_attempts:
                    record.state = "pending"
                    pending.insert(0, record)
                    result.redone.append(record.name)
                    log(f"{record.name}: worker {pid} died mid-stream; redone on another worker")
                else:
                    record.state, record.reason = "failed", f"its worker died {record.worker_deaths} times (last: {error})"
                    log(f"{record.name}: {record.reason}")
                manifest.save()
                if pending:
                    _replace_worker(workers, stop, idle, in_flight, log)
                continue
            idle.append((actor, pid))
            _finish(record, outcome, staging, out / record.name)
            if record.state == "done":  # frames put in place (a result that could not be is not counted)
                result.frames_computed += outcome["frames"]
            manifest.save()
        report()
    if stop.signal is None or not (pending or in_flight):
        return False
    for actor, _, _, _ in in_flight.values():
        ray.kill(actor)
    for actor, pid, record, staging in in_flight.values():
        _lose_worker(ray, actor, pid, staging, local=request.ray_address is None)
        record.state, record.worker_pid = "pending", None
    manifest.save()
    return True


def _lose_worker(ray, actor, pid: int, staging: Path, local: bool, timeout_s: float = 30.0) -> None:
    """Kill a worker (dead, unreachable or stopped) and remove its staging folder once nothing can
    write there any more: Ray reports the actor dead and, on this machine, its process is gone (Ray
    may report the death while the process still finishes a write). Unconfirmed, the folder stays
    for the next run's clean-up."""
    ray.kill(actor)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            ray.get(actor.pid.remote(), timeout=1)
        except ray.exceptions.GetTimeoutError:
            continue
        except ray.exceptions.RayError:  # Ray has it dead
            break
        time.sleep(0.1)  # still answering: the kill has not landed yet
    else:
        return
    while local and process_alive(pid):
        if time.monotonic() > deadline:
            return
        time.sleep(0.05)
    shutil.rmtree(staging, ignore_errors=True)


def _replace_worker(workers, stop, idle, in_flight, log) -> None:
    """A fresh worker in place of a lost one; if it cannot start, the job goes on with the others."""
    try:
        actor, pid = workers.start(stop)
    except RuntimeError as error:
        if not (idle or in_flight):
            raise
        log(f"no replacement worker ({error}); going on with the others")
        return
    if actor is not None:
        idle.append((actor, pid))


def _free_name(folder: Path, word: str) -> Path:
    """`folder`'s sibling NAME.WORD-N with the first N that is free."""
    n = 1
    while (candidate := folder.with_name(f"{folder.name}.{word}-{n}")).exists():
        n += 1
    return candidate


def _finish(record, outcome: dict, staging: Path, destination: Path) -> None:
    record.worker_pid = None
    if not outcome["ok"]:
        shutil.rmtree(staging, ignore_errors=True)
        record.state, record.reason = "failed", outcome["reason"]
        return
    try:
        commit(staging, destination, is_run_output, "a recsm-run result")
    except (NotOursError, OSError) as error:  # the user's own folder or file under the result's name: this source alone fails
        shutil.rmtree(staging, ignore_errors=True)
        record.state, record.reason = "failed", f"its result cannot be put in place: {error}"
        return
    record.state, record.reason = "done", None
    record.frames, record.problems, record.metrics = outcome["frames"], outcome["problems"], outcome["metrics"]
    record.checksum = folder_checksum(destination)
