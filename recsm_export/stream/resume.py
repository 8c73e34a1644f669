"""Resume, as one concept: what a resume point holds, how it is saved and loaded, and every refusal of `--resume`.

A resume point is written after a frame's files are whole (first frame, every resume_every frames, the last, and
at SIGINT/SIGTERM) into the output folder's RESUME_FILE. It holds:

- the runner's snapshot (`StreamRunner.snapshot()`: its state copied to the host, its counters), so the next
  frame is computed exactly as an uninterrupted run would;
- `next_frame`, the first frame to compute;
- the run's identity (`run_identity`: bundle, source, runner and output options), so a `--resume` with another
  bundle, footage or outputs is refused naming the difference instead of leaving a folder that mixes two runs;
- the ground-truth scorer's rows so far and the disparity TEPE needs next;
- the kept density of every frame so far (with --min-confidence);
- a sha256 of all of the above (`digest`): a hand edit of any field is refused on load.

A resume is refused, in order, by what the command alone says (`check_request`: with --overwrite, from a source
whose frames do not come back, with an output written whole at the end) before any source is opened or session
made; then by the file (`load`: missing, damaged, of another run) before a session is made; then by what only the
runner and the folder can tell (`StartingPoint.continue_run`: the state's size, the digest, the frame count, the
files of the frames before it). `starting_point` is where a run learns whether it starts at frame 0 or continues.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from recsm_export.files.staging import write_file_atomically
from recsm_export.runtime.runner_options import RunnerOptions

from .output_folder import RESUME_FILE, OutputExistsError, ResumeFileError, is_run_output
from .run_identity import inputs_identity
from .source import Delivery

DIGEST = "digest"  # the resume file's sha256 of every other array in it
IDENTITY, KEPT_DENSITY, NEXT_FRAME = "run_identity", "kept_density", "next_frame"
SCORER_FIELDS = ("scorer_rows", "scorer_previous")


class ResumeRefused(ResumeFileError):
    """--resume asked of a run that cannot be continued, whatever the folder holds."""


# --- the run's identity ------------------------------------------------------------------------
def run_identity(bundle_dir: Path, source, options, runner: RunnerOptions) -> dict:
    """Plain values (JSON) naming the run: `options` a RunOptions (its output options' identity and the stream's own
    outputs), `runner` the runner's options (less what its snapshot checks itself), `source` a StereoSource (its kind
    and inputs are known before it opens). `calibration`: the rig the run rectifies with (--calib's, or the source's)."""
    calibration = options.calibration
    return {
        "bundle": hashlib.sha256((Path(bundle_dir) / "manifest.json").read_bytes()).hexdigest(),
        "source": f"{source.kind} {inputs_identity(source.inputs)}",
        **{key: value for key, value in runner.identity().items() if key not in RunnerOptions.RESTORE_CHECKS},
        **{key: value for key, value in options.identity().items() if key != "preview"},  # a preview is never resumed
        "depth": options.write_depth, "depth_npy": options.write_depth_npy,
        "ply_every": options.ply_every, "gt": str(Path(options.gt_dir).resolve()) if options.gt_dir else None,
        "calibration": calibration.source if calibration is not None else None,
    }


def identity_differences(recorded: dict, now: dict) -> list[str]:
    return sorted(key for key in set(recorded) | set(now) if recorded.get(key) != now.get(key))


# --- refusals the command alone decides ---------------------------------------------------------
def why_not_resumable(options, delivery: Delivery) -> str | None:
    """Why a run of these options from a source of this delivery could not be continued (None when it can): what
    --resume is refused with, and what a stopped run says instead of advising --resume."""
    if not delivery.resumable:
        return "a live camera cannot be continued (its frames do not come back)"
    written_whole = [flag for flag, given in (("--preview", options.preview), ("--depth-preview", options.depth_preview),
                                              ("--out-bag", options.out_bag is not None)) if given]
    if written_whole:
        return f"a run with {', '.join(written_whole)} cannot be continued (a video or a bag is written once, whole)"
    return None


def check_request(options, delivery: Delivery) -> None:
    """ResumeRefused when the command asks --resume of what cannot be continued: before a source is opened or a
    session made, so nothing is decoded and nothing written."""
    if not options.resume:
        return
    if options.overwrite:
        raise ResumeRefused("--resume continues the results in --out, --overwrite replaces them: choose one")
    why = why_not_resumable(options, delivery)
    if why is not None:
        raise ResumeRefused(f"{why}: --resume continues the per-frame outputs of files and bags (rerun to start again)")


# --- saving and loading ----------------------------------------------------------------------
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


def save(out: Path, state: dict) -> None:
    """Write a resume point (the writer's thread calls this once every file of the frames before it is whole)."""
    buffer = io.BytesIO()
    np.savez(buffer, **sealed(state))
    write_file_atomically(Path(out) / RESUME_FILE, buffer.getvalue())


def _kept_densities(recorded, first_frame: int, min_confidence: float) -> list[float]:
    if min_confidence <= 0:
        return []
    try:
        values = json.loads(str(recorded))
        if not isinstance(values, list) or len(values) != first_frame:
            raise ValueError(f"{len(values) if isinstance(values, list) else 'no'} densities for {first_frame} frames")
        return [float(v) for v in values]
    except (TypeError, ValueError) as error:
        raise ResumeFileError(f"--resume: the kept densities so far are missing or damaged ({error}); rerun with --overwrite") from error


@dataclass
class StartingPoint:
    """Where a run starts: frame 0 with nothing to restore, or a resume point read back (`resumed`): the next frame,
    the runner's snapshot, the scorer's state and the kept densities. `identity`: the run's, recorded with every resume
    point it writes. `intact`: the digest matches (checked once the fields that name their own problem have had their
    say)."""

    identity: dict
    resumed: bool = False
    path: Path | None = None
    next_frame: int = 0
    snapshot: dict | None = None  # the runner's
    scorer_state: dict | None = None
    kept_density: list[float] = field(default_factory=list)
    intact: bool = True

    def continue_run(self, runner, scorer, outputs) -> None:
        """Restore the scorer and the runner to this point (a fresh start: nothing); ResumeFileError (nothing written)
        when the runner, the digest or the files of the frames before it disagree."""
        if not self.resumed:
            return
        if scorer is not None:
            scorer.load_state(self.scorer_state)
        try:
            runner.restore(self.snapshot)
        except ValueError as error:  # a snapshot of another bundle's size, or edited: nothing is written
            raise ResumeFileError(f"--resume: {self.path}: {error}") from error
        if not self.intact:
            raise ResumeFileError(f"--resume: {self.path} was edited or damaged (its contents do not match the digest written "
                                  "with them, or it has none: an older recsm-run's); rerun with --overwrite")
        if runner.stats.frames != self.next_frame:  # the runner counts every frame it stepped since the stream began
            raise ResumeFileError(f"--resume: {self.path} continues at frame {self.next_frame}, its runner has stepped "
                                  f"{runner.stats.frames}; rerun with --overwrite")
        for output in outputs:  # a resume file that claims more (or another folder's) would leave frames missing
            missing = output.missing_before(self.next_frame)
            if missing:
                raise ResumeFileError(f"--resume: {self.path} continues at frame {self.next_frame}, but {missing[0]} and "
                                      f"{len(missing) - 1} other file(s) of the frames before it are missing; rerun with "
                                      "--overwrite")


def starting_point(bundle_dir: Path, source, options, runner: RunnerOptions) -> StartingPoint:
    """Where this run starts: every refusal the command alone decides (`check_request`), then, with --resume, the
    resume point in --out read and checked against this run's identity. Reads files only: nothing is decoded, no
    session made."""
    check_request(options, source.delivery)
    identity = run_identity(bundle_dir, source, options, runner)
    return load(options.out, identity, options.min_confidence) if options.resume else StartingPoint(identity)


def load(out: Path, identity: dict, min_confidence: float) -> StartingPoint:
    """The interrupted run's resume point in `out`, refused unless it is whole and of this run (`identity`); the
    leftovers of its last write removed."""
    out = Path(out)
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
    next_frame = snapshot.pop(NEXT_FRAME, None)
    if next_frame is None or next_frame.shape != () or next_frame.dtype.kind not in "iu" or int(next_frame) < 1:
        raise ResumeFileError(f"--resume: {path} has no valid next_frame (a frame count of at least 1, got "
                              f"{None if next_frame is None else next_frame.tolist()!r}); rerun with --overwrite")
    for partial in out.rglob(".*.partial*"):  # a write that a kill interrupted; its frame is redone
        partial.unlink()
    _check_same_run(out, snapshot.pop(IDENTITY, None), identity)
    scorer_state = {key: snapshot.pop(key) for key in SCORER_FIELDS if key in snapshot}
    kept = _kept_densities(snapshot.pop(KEPT_DENSITY, None), int(next_frame), min_confidence)
    return StartingPoint(identity, True, path, int(next_frame), snapshot, scorer_state, kept, intact)


def _check_same_run(out: Path, recorded, identity: dict) -> None:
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


class ResumeState:
    """What the job saves after a frame: the runner's snapshot, the identity, the scorer's state and the densities
    (`kept_density`: the starting point's, appended to by the job as frames come)."""

    def __init__(self, start: StartingPoint, runner, scorer):
        self.recorded_identity = np.array(json.dumps(start.identity, sort_keys=True))
        self.runner, self.scorer, self.kept_density = runner, scorer, start.kept_density

    def after(self, index: int) -> dict:
        """The resume point after frame `index` (the runner's state copied to the host)."""
        state = {**self.runner.snapshot(), NEXT_FRAME: np.int64(index + 1), IDENTITY: self.recorded_identity,
                 KEPT_DENSITY: np.array(json.dumps(self.kept_density))}
        if self.scorer is not None:
            state.update(self.scorer.to_state())
        return state


def finished(out: Path) -> None:
    """A run that ended whole leaves nothing to continue."""
    (Path(out) / RESUME_FILE).unlink(missing_ok=True)
