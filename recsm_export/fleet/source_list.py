"""The stereo sources of a many-stream job (`recsm-run BUNDLE --videos LIST_OR_DIR`).

A folder: each entry that recsm-run reads as one stream (a side-by-side video, or a folder with
left/ + right/ or KITTI's image_2/ + image_3/), in name order. A list file: one source per line,
written as the single-stream command's own options would be, `VIDEO [--right VIDEO] [--gt DIR]`
(shell quoting; `#` starts a comment; relative paths are relative to the list file).

Every source gets the output folder name of its stem; a name already taken gets -2, -3, ...
"""

from __future__ import annotations

import shlex
from pathlib import Path

from recsm_export.errors import RunError
from recsm_export.stream.source_spec import SourceSpec
from recsm_export.stream.sources import FOLDER_LAYOUTS, is_ros_bag

VIDEO_SUFFIXES = {".mp4", ".mkv", ".avi", ".mov", ".m4v", ".webm"}
RESERVED_NAMES = ("job.json", ".recsm-job.lock")  # what the job folder holds beside the sources' folders


class SourceListError(RunError, ValueError):
    """A --videos argument that does not name a usable list of sources; the message says why."""


def _is_stream_folder(path: Path) -> bool:
    return path.is_dir() and any((path / l).is_dir() and (path / r).is_dir() for l, r in FOLDER_LAYOUTS)


def _from_folder(folder: Path) -> list[tuple[Path, Path | None, Path | None]]:
    entries = []
    for entry in sorted(folder.iterdir()):
        if entry.name.startswith("."):
            continue
        if (entry.is_file() and entry.suffix.lower() in VIDEO_SUFFIXES) or _is_stream_folder(entry) or is_ros_bag(entry):
            entries.append((entry, None, None))
    if not entries:
        raise SourceListError(f"{folder}: no stereo sources in it (side-by-side videos {', '.join(sorted(VIDEO_SUFFIXES))}, "
                              f"ROS bags, or folders with {' or '.join('/ + '.join(pair) + '/' for pair in FOLDER_LAYOUTS)})")
    return entries


def _from_list_file(path: Path) -> list[tuple[Path, Path | None, Path | None]]:
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as error:
        raise SourceListError(f"{path}: cannot read the source list ({error})") from error
    entries = []
    for number, line in enumerate(text.splitlines(), 1):
        try:
            words = shlex.split(line, comments=True)
        except ValueError as error:
            raise SourceListError(f"{path}:{number}: {error}") from error
        if not words:
            continue
        video, options = words[0], {"--right": None, "--gt": None}
        rest = words[1:]
        while rest:
            if rest[0] not in options or len(rest) < 2:
                raise SourceListError(f"{path}:{number}: expected VIDEO [--right VIDEO] [--gt DIR], got {line.strip()!r}")
            options[rest[0]], rest = rest[1], rest[2:]
        resolve = lambda p: None if p is None else (Path(p) if Path(p).is_absolute() else path.parent / p)
        entries.append((resolve(video), resolve(options["--right"]), resolve(options["--gt"])))
    if not entries:
        raise SourceListError(f"{path}: the source list names no source")
    return entries


def read_sources(videos: Path) -> list[SourceSpec]:
    """The sources `--videos` names (a folder or a list file), each with its own output name."""
    videos = Path(videos)
    if videos.is_dir():
        entries = _from_folder(videos)
    elif videos.is_file():
        entries = _from_list_file(videos)
    else:
        raise SourceListError(f"{videos}: no such folder or list file")
    specs, taken = [], set(RESERVED_NAMES)  # a source named job.json.mkv gets job.json-2, not the job record's name
    for video, right, gt in entries:
        stem = video.stem if video.suffix.lower() in (*VIDEO_SUFFIXES, ".bag") else video.name
        name, n = stem, 1
        while name in taken:
            n += 1
            name = f"{stem}-{n}"
        taken.add(name)
        specs.append(SourceSpec(name, str(video.absolute()), str(right.absolute()) if right else None,
                                str(gt.absolute()) if gt else None))
    return specs
