"""The record a many-stream job keeps in its --out folder (`job.json`): what each source is and how
far it got, so that rerunning the same command resumes the job.

A source is pending, running (on the worker process named), done (its frame count and a checksum
of its output folder, verified before a rerun skips it) or failed (the reason). Only the job's
driver writes the file, always whole (temporary name, then rename).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

from recsm_export.files.json_text import json_text
from recsm_export.files.staging import write_file_atomically
from recsm_export.errors import RunError
from recsm_export.stream.run_identity import inputs_identity

from .source_list import SourceSpec

JOB_FILE = "job.json"
JOB_FORMAT = "recsm-run-job/1"
STATES = ("pending", "running", "done", "failed")


class JobError(RunError, ValueError):
    """A job folder that cannot be resumed as asked; the message says why."""


def folder_checksum(folder: Path) -> str:
    """sha256 over every file's relative path and bytes, in path order."""
    digest = hashlib.sha256()
    for path in sorted(p for p in Path(folder).rglob("*") if p.is_file()):
        digest.update(str(path.relative_to(folder)).encode() + b"\0")
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                digest.update(block)
        digest.update(b"\0")
    return digest.hexdigest()


def source_identity(spec: SourceSpec) -> str:
    """What a source's inputs are now (stream/run_identity.py): footage replaced under the same path changes it."""
    return inputs_identity((spec.video, spec.right))


@dataclass
class SourceRecord:
    name: str
    video: str
    right: str | None = None
    gt: str | None = None
    state: str = "pending"
    frames: int | None = None
    checksum: str | None = None
    reason: str | None = None  # why it failed
    notes: list[str] = field(default_factory=list)  # what happened on the way: a worker lost, a changed result redone
    problems: list[str] = field(default_factory=list)  # input problems met in a stream that finished
    attempts: int = 0  # times a worker started it
    worker_deaths: int = 0  # of those, how many ended with the worker lost (an interrupted job's stops do not count)
    worker_pid: int | None = None  # the process running it, while running
    metrics: dict | None = None  # the --gt means, when ground truth was given
    source_id: str | None = None  # source_identity() when it was last dispatched: a replaced video is redone

    @property
    def spec(self) -> SourceSpec:
        return SourceSpec(self.name, self.video, self.right, self.gt)


_FIELD_TYPES = {"name": str, "video": str, "right": (str, type(None)), "gt": (str, type(None)), "state": str,
                "frames": (int, type(None)), "checksum": (str, type(None)), "reason": (str, type(None)), "notes": list,
                "problems": list, "attempts": int, "worker_deaths": int, "worker_pid": (int, type(None)),
                "metrics": (dict, type(None)), "source_id": (str, type(None))}


def _check_types(record: SourceRecord) -> None:
    for name, kind in _FIELD_TYPES.items():
        if not isinstance(getattr(record, name), kind):
            raise ValueError(f"source {record.name!r}: {name} is {getattr(record, name)!r}")
    if record.state not in STATES:
        raise ValueError(f"source {record.name!r}: unknown state {record.state!r}")


@dataclass
class JobManifest:
    path: Path
    settings: dict  # the bundle and output options: a rerun with others is refused, not mixed in
    sources: list[SourceRecord]

    @classmethod
    def open(cls, out: Path, settings: dict, specs: list[SourceSpec]) -> "JobManifest":
        """The job in `out`: resumed if it has a job.json of the same settings and sources, new otherwise."""
        path = Path(out) / JOB_FILE
        if not path.is_file():
            return cls(path, settings, [SourceRecord(**spec.to_dict()) for spec in specs])
        try:
            data = json.loads(path.read_text())
            if not isinstance(data, dict) or data.get("format") != JOB_FORMAT or not isinstance(data.get("settings"), dict):
                raise JobError(f"{path}: not a recsm-run job record")
            records = [SourceRecord(**entry) for entry in data["sources"]]
            for record in records:
                _check_types(record)
        except JobError:
            raise
        except (OSError, ValueError, TypeError, KeyError) as error:
            raise JobError(f"{path}: unreadable job record ({error}); move it away to start afresh") from error
        if data["settings"] != settings:
            changed = sorted(k for k in set(settings) | set(data["settings"]) if settings.get(k) != data["settings"].get(k))
            raise JobError(f"{out} holds a job started with other settings ({', '.join(changed)}); rerun it as it was, "
                           "or choose another --out")
        recorded = [r.spec for r in records]
        if recorded != list(specs):
            raise JobError(f"{out} holds a job over other sources ({len(recorded)} recorded, {len(specs)} given); rerun it "
                           "with the same --videos, or choose another --out")
        return cls(path, settings, records)

    def save(self) -> None:
        data = {"format": JOB_FORMAT, "settings": self.settings, "sources": [asdict(r) for r in self.sources]}
        write_file_atomically(self.path, json_text(data, indent=1).encode())

    def count(self, state: str) -> int:
        return sum(r.state == state for r in self.sources)
