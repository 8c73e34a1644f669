"""Write a directory whole: build it in a temporary sibling, then rename it into place.

Used by the export's bundles and by the texture bank. A failed build leaves no partial directory
behind and the old destination untouched; a successful one replaces the old destination as a
whole. Whether the destination may be replaced at all is the caller's decision.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def staging_directory(destination: Path):
    """A temporary sibling of `destination`, removed unless `commit` moved it into place."""
    destination = Path(destination)
    destination.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{destination.name}.partial-", dir=destination.parent))
    try:
        yield staging
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)


def commit(staging: Path, destination: Path) -> Path:
    """Move a complete staging directory to `destination`, replacing an older one there."""
    destination = Path(destination)
    if destination.exists() and not destination.is_dir():
        raise FileExistsError(f"{destination} exists and is not a directory; refusing to replace it")
    os.chmod(staging, 0o755)  # mkdtemp makes it private; what we write is meant to be shared
    backup = None
    if destination.exists():
        backup = destination.with_name(f".{destination.name}.old-{os.getpid()}")
        os.rename(destination, backup)
    try:
        os.rename(staging, destination)
    except OSError:
        if backup is not None:
            os.rename(backup, destination)
        raise
    if backup is not None:
        shutil.rmtree(backup, ignore_errors=True)
    return destination
