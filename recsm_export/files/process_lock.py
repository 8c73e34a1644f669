"""One live writer per path: a lock file holding the writing process's id.

A second process asking for the same lock is refused while the owner lives; a lock left by a process that died
(kill -9, a power cut) is taken over. The fleet's job folder (`fleet/job_lock.py`) and an output bag
(`stream/ros_bag_writer.py`) are guarded this way."""

from __future__ import annotations

import os
from pathlib import Path

from recsm_export.errors import RunError

from .staging import process_alive


class LockHeldError(RunError, FileExistsError):
    """Another live process holds the lock."""


class ProcessLock:
    def __init__(self, path: Path, holder: str):
        """holder: what holds it, for the refusal ("another recsm-run --videos")."""
        self.path, self.holder = Path(path), holder
        self.held = False

    def in_use(self, owner: int) -> str:
        """The refusal's words for a lock `owner` holds."""
        return f"{self.path} is held by {self.holder} (process {owner}); wait for it to finish or stop it, then rerun"

    def __enter__(self) -> "ProcessLock":
        for _ in range(2):  # a dead owner's lock is removed once, then taken like a free one
            try:
                descriptor = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                owner = self._owner()
                if owner is not None and owner != os.getpid() and process_alive(owner):
                    raise LockHeldError(self.in_use(owner)) from None
                self.path.unlink(missing_ok=True)
                continue
            with os.fdopen(descriptor, "w") as lock:
                lock.write(str(os.getpid()))
            self.held = True
            return self
        raise LockHeldError(f"{self.path}: {self.holder} took it at the same moment; rerun")

    def _owner(self) -> int | None:
        try:
            return int(self.path.read_text().strip())
        except (OSError, ValueError):  # being written this instant, or damaged: treated as dead
            return None

    def __exit__(self, *exc) -> None:
        if self.held and self._owner() == os.getpid():
            self.path.unlink(missing_ok=True)
        self.held = False
