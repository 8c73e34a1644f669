"""Write files and directories whole: build them under a temporary sibling name, then rename.

`write_file_atomically` does it for one file (flushed and fsynced before the rename), so a reader,
a crash or a full disk never leaves a truncated file under the real name.

Used by the export's bundles and by the texture bank. A failed build leaves no partial directory
behind and the old destination untouched; a successful one replaces the old destination as a
whole, and only when the caller recognises it as its own earlier output (`is_ours`): nothing the
tool did not make is ever deleted. Siblings left by a process that was killed (a staging directory,
or the old destination moved aside between commit's two renames) are recovered by the next run.
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Callable


def write_file_atomically(path: str | os.PathLike, data: bytes) -> Path:
    """`data` at `path`, or an OSError naming `path` and nothing under that name (no partial file)."""
    path = Path(path)
    temporary = path.with_name(f".{path.name}.partial")
    try:
        with open(temporary, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(temporary, path)
    except OSError as error:
        temporary.unlink(missing_ok=True)
        raise OSError(error.errno, f"cannot write {path}: {error.strerror or error}") from error
    return path


class NotOursError(FileExistsError):
    """The destination exists and is not an earlier output of this tool: it is never replaced."""


def check_replaceable(destination: Path, is_ours: Callable[[Path], bool], what: str) -> None:
    """Raise NotOursError unless `destination` is absent, an empty directory, or `is_ours`."""
    destination = Path(destination)
    if not destination.exists() and not destination.is_symlink():
        return
    if destination.is_symlink() or not destination.is_dir():
        raise NotOursError(f"{destination} exists and is not a directory; refusing to replace it")
    if any(destination.iterdir()) and not is_ours(destination):
        raise NotOursError(f"{destination} exists and is not {what}; refusing to replace it (choose another destination, "
                           "or empty it yourself)")


def process_alive(pid: int) -> bool:
    """Whether process `pid` exists on this machine (one we may not signal counts as alive)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def recover_leftovers(destination: Path, log=print) -> None:
    """Clean up after a killed run: staging directories of dead processes are removed; a destination
    moved aside by a commit that never finished is restored when the destination is missing."""
    destination = Path(destination)
    parent = destination.parent
    if not parent.is_dir():
        return
    pattern = re.compile(rf"^\.{re.escape(destination.name)}\.(partial|old)-(\d+)(-.*)?$")
    for entry in sorted(parent.iterdir()):
        match = pattern.match(entry.name)
        if not match or not entry.is_dir() or process_alive(int(match.group(2))):
            continue
        if match.group(1) == "old" and not destination.exists():
            os.rename(entry, destination)
            log(f"restored {destination} from {entry.name}, left aside by an interrupted run")
        else:
            shutil.rmtree(entry, ignore_errors=True)
            log(f"removed {entry.name}, left behind by an interrupted run")


@contextmanager
def staging_directory(destination: Path):
    """A temporary sibling of `destination`, removed unless `commit` moved it into place."""
    destination = Path(destination)
    destination.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{destination.name}.partial-{os.getpid()}-", dir=destination.parent))
    try:
        yield staging
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)


def commit(staging: Path, destination: Path, is_ours: Callable[[Path], bool], what: str) -> Path:
    """Move a complete staging directory to `destination`, replacing an older one there only if
    `is_ours` recognises it (else NotOursError, and `destination` is untouched)."""
    destination = Path(destination)
    check_replaceable(destination, is_ours, what)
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
