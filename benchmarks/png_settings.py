"""What each PNG encoder setting costs on recsm-run's own 16-bit PNGs: CPU time per frame and file size. Not a test:

    python benchmarks/png_settings.py OUT/disp [--passes 3] [--json artifacts/png-settings.json]

OUT/disp holds the KITTI PNGs a recsm-run wrote. Each is decoded once and re-encoded with every candidate on this
thread alone (the writer's thread encodes them one after another); a time is the least of `--passes` passes over
all files, in process CPU time. Every encoding is decoded again and must give the same pixels. The rule that picks
recsm-run's default from this table is in docs/experiments.md (png-settings).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np

from machine import cpu_name  # benchmarks/machine.py (the script's folder is on sys.path)
from recsm_export.files.json_text import json_text
from recsm_export.files.disparity_io import png_parameters

FILTERS = {"none": cv2.IMWRITE_PNG_FILTER_NONE, "sub": cv2.IMWRITE_PNG_FILTER_SUB, "up": cv2.IMWRITE_PNG_FILTER_UP,
           "avg": cv2.IMWRITE_PNG_FILTER_AVG, "paeth": cv2.IMWRITE_PNG_FILTER_PAETH}
STRATEGIES = {"rle": cv2.IMWRITE_PNG_STRATEGY_RLE, "huffman": cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY}


def candidates() -> dict[str, list[int]]:
    """Name -> cv2.imencode parameters: the levels recsm-run offers (png_parameters), and level 1 with each filter
    and strategy."""
    table = {"OpenCV's default": [], **{f"level {level}": png_parameters(level) for level in (0, 1, 3, 6, 9)}}
    for filter_name, png_filter in FILTERS.items():
        table[f"level 1, filter {filter_name}"] = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, png_filter]
        for strategy_name, strategy in STRATEGIES.items():
            table[f"level 1, filter {filter_name}, {strategy_name}"] = [
                cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, png_filter, cv2.IMWRITE_PNG_STRATEGY, strategy]
    return table


def measure(images: list[np.ndarray], parameters: list[int], passes: int) -> tuple[float, float]:
    """-> (CPU ms per image, the least over passes; mean bytes per image). Raises if an encoding is not lossless."""
    best, sizes = float("inf"), []
    for _ in range(passes):
        started, encoded = time.process_time(), []
        for image in images:
            ok, data = cv2.imencode(".png", image, parameters)
            if not ok:
                raise RuntimeError(f"OpenCV refused the parameters {parameters}")
            encoded.append(data)
        best = min(best, 1e3 * (time.process_time() - started) / len(images))
    for image, data in zip(images, encoded):
        if not np.array_equal(cv2.imdecode(data, cv2.IMREAD_UNCHANGED), image):
            raise RuntimeError(f"the parameters {parameters} did not give back the same pixels")
        sizes.append(data.size)
    return best, float(np.mean(sizes))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", type=Path, help="a recsm-run output's disp/ folder")
    parser.add_argument("--passes", type=int, default=3)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    images = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in sorted(args.folder.glob("*.png"))]
    if not images or any(i is None or i.dtype != np.uint16 for i in images):
        raise SystemExit(f"{args.folder}: expected 16-bit PNGs")
    raw_bytes = images[0].size * 2
    rows = []
    for name, parameters in candidates().items():
        ms, size = measure(images, parameters, args.passes)
        rows.append({"setting": name, "cpu_ms": ms, "bytes": size, "of_raw": size / raw_bytes})
    h, w = images[0].shape
    print(f"PNG encoder settings on {len(images)} of recsm-run's 16-bit disparity PNGs ({w}x{h}), one thread, "
          f"least of {args.passes} passes; {cpu_name()}, OpenCV {cv2.__version__}\n")
    print("| setting | CPU ms per frame | kB per frame | size / raw pixels |\n|---|---:|---:|---:|")
    for row in rows:
        print(f"| {row['setting']} | {row['cpu_ms']:.2f} | {row['bytes'] / 1e3:.1f} | {row['of_raw']:.3f} |")
    if args.json:
        args.json.write_text(json_text({"cpu": cpu_name(), "opencv": cv2.__version__, "frames": len(images),
                                         "size": [h, w], "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
