"""The writer thread of recsm-run, and resume: each frame's outputs are written whole, then (every
resume_every frames) the resume point after them; `resume_point` reads it back for --resume, which
restarts there and rewrites the frames after it, so a resumed run's files are an uninterrupted run's.

The resume file carries a sha256 of its arrays (`sealed`): a hand edit of any field (the next frame, the state,
the counters, the densities, the metrics so far) is refused on load instead of continuing a stream that never was."""

from __future__ import annotations

import hashlib
import io
import json
import queue
import threading
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from recsm_export.files.staging import write_file_atomically

from . import side_threads
from .output_folder import RESUME_FILE, OutputExistsError, ResumeFileError, is_run_output
from .reader import END
from .run_identity import identity_differences
from .sinks import Sink


class FrameWriter(threading.Thread):
    """Writes each frame's outputs, and the resume points the job hands it after them, from a bounded queue: a job is
    (FrameResult or None, resume state or None), END ends it."""

    def __init__(self, queue_size: int, outputs: list[Sink], out: Path):
        super().__init__(daemon=True)
        self.outputs, self.out = outputs, out
        self.jobs: queue.Queue = queue.Queue(maxsize=queue_size)
        self.error: BaseException | None = None

    def run(self) -> None:
        side_threads.lower_this_threads_priority()
        try:
            while True:
                job = self.jobs.get()
                if job is END:
                    break
                frame, snapshot = job  # either may be None: a frame without a resume point, a resume point alone
                if frame is not None:
                    for output in self.outputs:
                        output.write(frame)
                if snapshot is not None:  # only once every file of the frames before it is complete
                    buffer = io.BytesIO()
                    np.savez(buffer, **sealed(snapshot))
                    write_file_atomically(self.out / RESUME_FILE, buffer.getvalue())
        except BaseException as error:  # reported by the main thread
            self.error = error
            while self.jobs.get() is not END:  # keep draining so the producer never blocks
                pass
        finally:
            for output in self.outputs:
                try:
                    output.close()
                except BaseException as error:
                    self.error = self.error or error


DIGEST = "digest"  # the resume file's sha256 of every other array in it


def digest_of(arrays: dict) -> str:
    """sha256 over every array but the digest: its name, dtype, shape and bytes."""
    digest = hashlib.sha256()
    for key in sorted(k for k in arrays if k != DIGEST):
        array = np.ascontiguousarray(arrays[key])
        digest.update(f"{key}\0{array.dtype.str}\0{array.shape}\0".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def sealed(snapshot: dict) -> dict:
    """The resume state with its digest beside it."""
    return {**snapshot, DIGEST: np.array(digest_of(snapshot))}


@dataclass
class ResumePoint:
    """What the resume file holds: the next frame to compute and the state (runner snapshot, run identity, metrics,
    densities) after the frame before it. `intact`: its digest matches, checked by `check_intact` once the fields that
    name their own problem (the state's size, a non-finite state) have had their say."""

    path: Path
    next_frame: int
    snapshot: dict
    intact: bool

    def check_intact(self) -> None:
        if not self.intact:
            raise ResumeFileError(f"--resume: {self.path} was edited or damaged (its contents do not match the digest written "
                                  "with them, or it has none: an older recsm-run's); rerun with --overwrite")


def resume_point(out: Path) -> ResumePoint:
    """The interrupted run's resume point in `out`; leftovers of its last write removed."""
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
    intact = str(snapshot.pop(DIGEST, "")) == digest_of(snapshot)
    next_frame = snapshot.pop("next_frame", None)
    if next_frame is None or next_frame.shape != () or next_frame.dtype.kind not in "iu" or int(next_frame) < 1:
        raise ResumeFileError(f"--resume: {path} has no valid next_frame (a frame count of at least 1, got "
                              f"{None if next_frame is None else next_frame.tolist()!r}); rerun with --overwrite")
    for partial in out.rglob(".*.partial*"):  # a write that a kill interrupted; its frame is redone
        partial.unlink()
    return ResumePoint(path, int(next_frame), snapshot, intact)


def check_same_run(out: Path, recorded, identity: dict) -> None:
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


def kept_densities(recorded, first_frame: int, min_confidence: float) -> list[float]:
    """The kept density of every frame before the resume point, from the resume file."""
    if min_confidence <= 0:
        return []
    try:
        values = json.loads(str(recorded))
        if not isinstance(values, list) or len(values) != first_frame:
            raise ValueError(f"{len(values) if isinstance(values, list) else 'no'} densities for {first_frame} frames")
        return [float(v) for v in values]
    except (TypeError, ValueError) as error:
        raise ResumeFileError(f"--resume: the kept densities so far are missing or damaged ({error}); rerun with --overwrite") from error
