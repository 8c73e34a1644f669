"""One driver per job folder: `OUT/.recsm-job.lock` holds the running driver's process id.

A second `recsm-run --videos` on the same `--out` is refused while that process lives; a lock left by a
driver that died (kill -9, a power cut) is taken over."""

from __future__ import annotations

import os
from pathlib import Path

from recsm_export.files.staging import process_alive
from recsm_export.stream.output_folder import OutputExistsError

LOCK_FILE = ".recsm-job.lock"


class JobLock:
    def __init__(self, out: Path):
        self.path = Path(out) / LOCK_FILE
        self.held = False

    def __enter__(self) -> "JobLock":
        for _ in range(2):  # a dead owner's lock is removed once, then taken like a free one
            try:
                descriptor = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                owner = self._owner()
                if owner is not None and owner != os.getpid() and process_alive(owner):
                    raise OutputExistsError(f"{self.path.parent} is in use by another recsm-run --videos (process {owner}); "
                                            "wait for it to finish or stop it, then rerun") from None
                self.path.unlink(missing_ok=True)
                continue
            with os.fdopen(descriptor, "w") as lock:
                lock.write(str(os.getpid()))
            self.held = True
            return self
        raise OutputExistsError(f"{self.path.parent}: another recsm-run --videos took the job at the same moment; rerun")

    def _owner(self) -> int | None:
        try:
            return int(self.path.read_text().strip())
        except (OSError, ValueError):  # being written this instant, or damaged: treated as dead
            return None

    def __exit__(self, *exc) -> None:
        if self.held and self._owner() == os.getpid():
            self.path.unlink(missing_ok=True)
        self.held = False
