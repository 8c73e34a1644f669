"""One driver per job folder: `OUT/.recsm-job.lock` holds the running driver's process id.

A second `recsm-run --videos` on the same `--out` is refused while that process lives; a lock left by a
driver that died (kill -9, a power cut) is taken over (files/process_lock.py)."""

from __future__ import annotations

from pathlib import Path

from recsm_export.files.process_lock import ProcessLock

LOCK_FILE = ".recsm-job.lock"


class JobLock(ProcessLock):
    def __init__(self, out: Path):
        super().__init__(Path(out) / LOCK_FILE, "another recsm-run --videos")

    def in_use(self, owner: int) -> str:
        return (f"{self.path.parent} is in use by another recsm-run --videos (process {owner}); wait for it to finish or "
                "stop it, then rerun")
