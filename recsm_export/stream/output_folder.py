"""A run's output folder: what marks it as ours, and what --overwrite may replace (never an input, never
anything the tool did not make). The fleet's job folder holds one such folder per source."""

from __future__ import annotations

import shutil
from pathlib import Path

from recsm_export.errors import RunError

RUN_MARKER = ".recsm-run"  # written first into every output folder: what --overwrite may replace
# After each frame's files: the runner's snapshot and the next frame's index, what --resume continues from.
RESUME_FILE = ".recsm-resume.npz"


class OutputExistsError(RunError, FileExistsError):
    pass


class ResumeFileError(RunError):
    """A resume file (RESUME_FILE) that cannot be continued from: damaged, edited, or of another run."""


def is_run_output(folder: Path) -> bool:
    """An earlier recsm-run's results: its marker, and only its marker (a stats.json and a disp/ folder are what
    anyone's folder may hold)."""
    return (folder / RUN_MARKER).is_file()


def refuse_output_over_inputs(out: Path, inputs) -> None:
    """OutputExistsError if `out` is one of `inputs` or holds one: replacing it would lose an input."""
    resolved = Path(out).resolve()
    for path in inputs:
        inside = Path(path).resolve()
        if inside == resolved or resolved in inside.parents:
            raise OutputExistsError(f"--out {out} would replace the input {path}; choose another folder")


def prepare_output(out: Path, overwrite: bool, protected: tuple[Path, ...]) -> None:
    """A fresh, empty output folder. `overwrite` replaces an earlier recsm-run result only: never a
    folder that holds (or is) one of the inputs, never anything else."""
    out = Path(out)
    refuse_output_over_inputs(out, protected)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        if not overwrite:
            hint = " or --resume to continue them" if (out / RESUME_FILE).is_file() else ""
            raise OutputExistsError(f"{out} already holds results; pass --overwrite to replace them{hint}")
        if not out.is_dir() or not is_run_output(out):
            looks_old = out.is_dir() and (out / "stats.json").is_file() and (out / "disp").is_dir()
            hint = (f"; if it is one from before the marker existed, remove it yourself (rm -r {out}) or choose another --out"
                    if looks_old else "")
            raise OutputExistsError(f"{out} is not an earlier recsm-run result (no {RUN_MARKER}); --overwrite replaces only "
                                    f"those{hint}")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / RUN_MARKER).write_text("results of recsm-run; recsm-run --overwrite may replace this folder\n")
