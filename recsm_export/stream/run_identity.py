"""What a run was: the bundle, the source's inputs and every option that shapes the outputs.

`recsm-run` records it in the resume file, so a `--resume` with another bundle, other footage or other outputs
is refused naming the difference instead of leaving a folder that mixes two runs; `--videos` records each
source's `inputs_identity` in job.json, so footage replaced under the same path is redone."""

from __future__ import annotations

import hashlib
import json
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


def run_identity(bundle_dir: Path, source, options, keyframe_every: int | None) -> dict:
    """Plain values (JSON) naming the run; `options` a RunOptions, `source` a StereoSource."""
    calibration = options.calibration
    return {
        "bundle": hashlib.sha256((Path(bundle_dir) / "manifest.json").read_bytes()).hexdigest(),
        "source": f"{source.kind} {inputs_identity(source.inputs)}",
        "keyframe_every": keyframe_every,
        **{key: value for key, value in options.identity().items() if key != "preview"},  # a preview is never resumed
        "depth": options.write_depth, "depth_npy": options.write_depth_npy,
        "ply_every": options.ply_every, "gt": str(Path(options.gt_dir).resolve()) if options.gt_dir else None,
        "calibration": calibration.source if calibration is not None else None,
    }


def identity_differences(recorded: dict, now: dict) -> list[str]:
    return sorted(key for key in set(recorded) | set(now) if recorded.get(key) != now.get(key))


def encode(identity: dict) -> str:
    return json.dumps(identity, sort_keys=True)
