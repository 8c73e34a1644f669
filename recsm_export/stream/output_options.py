"""What recsm-run writes for each frame, and how it marks the pixels it does not trust: written once.

Each field is one recsm-run option (its help beside it; the command line is generated from these fields). One
stream's `RunOptions` (run_options.py) is these plus where and from what; `--videos` carries these to every
stream; the resume file and job.json record their `identity()`, so a rerun that asks for other outputs is refused
by name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from recsm_export.runtime.runner_options import OptionError, option

OUTPUTS, CONFIDENCE = "Outputs", "Confidence"


def threshold_problem(value) -> str:
    """Why `value` is no confidence threshold (a number in 0..1), "" when it is one: recsm-run's and the node's."""
    if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and 0.0 <= value <= 1.0:
        return ""
    return f"must be a number in 0..1, got {value!r}"


@dataclass(kw_only=True)
class OutputOptions:
    write_png: bool = option(True, "disp/: KITTI 16-bit disparity PNGs (x256, 0 = invalid)", "--png/--no-png", panel=OUTPUTS)
    write_npy: bool = option(False, "also npy/: float32 disparities, NaN = invalid (and confidence .npy with --confidence)",
                             "--npy", panel=OUTPUTS)
    preview: bool = option(False, "preview.mp4: the left frame beside its colourised disparity, invalid pixels dark",
                           "--preview", panel=OUTPUTS)
    write_confidence: bool = option(False, "confidence/: the per-pixel confidence (P(disparity within KITTI's rule)) as "
                                    "uint16 PNGs, value x 65535", "--confidence", panel=CONFIDENCE)
    # Pixels whose confidence is below this are invalid in every output, each in its format's convention; 0 keeps all.
    min_confidence: float = option(0.0, "mark pixels whose confidence is below this invalid in every output (PNG 0, npy "
                                   "NaN, no point, depth 0 / NaN, below the DisparityImage's min_disparity; 0: keep all)",
                                   "--min-confidence", min=0.0, max=1.0, panel=CONFIDENCE)
    # 0 stores them: 1.5-2.3 ms to encode a frame at 384x1248 against 18-27 ms deflated (OpenCV's default, level 1),
    # for files 1.7x as large (docs/experiments.md, png-settings). Every level gives the same pixels, so it is not part
    # of a run's identity: a resume may change it.
    png_compression: int = option(0, "zlib level of every 16-bit PNG, 0..9: 0 stores them (the fastest, files 1.7x as "
                                  "large as level 1's), higher levels compress more slowly; the pixels are the same",
                                  "--png-compression", min=0, max=9, panel=OUTPUTS)

    def __post_init__(self) -> None:
        problem = threshold_problem(self.min_confidence)
        if problem:
            raise OptionError("min_confidence", f"--min-confidence {problem}")
        if isinstance(self.png_compression, bool) or not isinstance(self.png_compression, int) or not 0 <= self.png_compression <= 9:
            raise OptionError("png_compression", f"--png-compression must be a zlib level 0..9, got {self.png_compression!r}")

    @property
    def needs_confidence(self) -> bool:
        return self.write_confidence or self.min_confidence > 0

    def check_bundle(self, manifest, bundle_dir) -> None:
        """ValueError unless the bundle (its runtime.manifest.Manifest) outputs the confidence these outputs need."""
        if self.needs_confidence and not manifest.has_confidence:
            raise ValueError(f"--confidence and --min-confidence need a bundle whose graphs output a confidence (schema 3); "
                             f"{bundle_dir} has none (schema {manifest.schema_version}): export it again")

    def output_options(self) -> "OutputOptions":
        """These options alone (a RunOptions is more)."""
        return OutputOptions(**{option.name: getattr(self, option.name) for option in fields(OutputOptions)})

    def identity(self) -> dict:
        """Plain values naming what is written (the resume file and job.json record them)."""
        return {"png": self.write_png, "npy": self.write_npy, "preview": self.preview, "confidence": self.write_confidence,
                "min_confidence": float(self.min_confidence)}
