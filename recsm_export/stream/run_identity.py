"""What a source's inputs are now: footage replaced under the same path gets another identity.

A resume point records it within the run's identity (resume.py), so a `--resume` over other footage is refused;
`--videos` records each source's in job.json, so such a source is redone."""

from __future__ import annotations

import hashlib
from pathlib import Path

SAMPLE_BYTES = 1 << 20


def inputs_identity(paths) -> str:
    """For each file its resolved path, size, and its first and last MiB hashed; for a folder (images, a ROS 2
    bag) every file's relative path, size and modification time."""
    digest = hashlib.sha256()
    for value in paths:
        if value is None:
            continue
        path = Path(value).resolve()
        digest.update(str(path).encode() + b"\0")
        files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path] if path.is_file() else []
        for file in files:
            stat = file.stat()
            digest.update(f"{file.relative_to(path) if path.is_dir() else ''}:{stat.st_size}".encode())
            if path.is_dir():
                digest.update(str(stat.st_mtime_ns).encode())
                continue
            with open(file, "rb") as f:
                digest.update(f.read(SAMPLE_BYTES))
                f.seek(max(0, stat.st_size - SAMPLE_BYTES))
                digest.update(f.read(SAMPLE_BYTES))
    return digest.hexdigest()
