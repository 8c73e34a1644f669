"""What recsm-run writes for each frame, and how it marks the pixels it does not trust: written once.

One stream's `RunOptions` is these plus where and from what; `--videos` carries these to every stream; the
resume file and job.json record their `identity()`, so a rerun that asks for other outputs is refused by name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields


@dataclass(kw_only=True)
class OutputOptions:
    write_png: bool = True  # disp/NNNNNN.png: KITTI 16-bit disparity (x256, 0 = invalid)
    write_npy: bool = False  # npy/NNNNNN.npy: float32 disparity, NaN = invalid (and confidence/NNNNNN.npy with write_confidence)
    preview: bool = False  # preview.mp4: the left frame beside its colourised disparity, invalid pixels dark
    write_confidence: bool = False  # confidence/NNNNNN.png: uint16, confidence x 65535
    # Pixels whose confidence is below this are invalid in every output, each in its format's convention; 0 keeps all.
    min_confidence: float = 0.0
    # zlib level of every 16-bit PNG (disparity, confidence, depth). 0 stores them: 1.5-2.3 ms to encode a frame at
    # 384x1248 against 18-27 ms deflated (OpenCV's default, level 1), for files 1.7x as large (docs/experiments.md,
    # png-settings). Every level gives the same pixels, so it is not part of a run's identity: a resume may change it.
    png_compression: int = 0

    def __post_init__(self) -> None:
        if not (isinstance(self.min_confidence, (int, float)) and math.isfinite(self.min_confidence)
                and 0.0 <= self.min_confidence <= 1.0):
            raise ValueError(f"--min-confidence must be a number in 0..1, got {self.min_confidence!r}")
        if isinstance(self.png_compression, bool) or not isinstance(self.png_compression, int) or not 0 <= self.png_compression <= 9:
            raise ValueError(f"--png-compression must be a zlib level 0..9, got {self.png_compression!r}")

    @property
    def needs_confidence(self) -> bool:
        return self.write_confidence or self.min_confidence > 0

    def output_options(self) -> "OutputOptions":
        """These options alone (a RunOptions is more)."""
        return OutputOptions(**{option.name: getattr(self, option.name) for option in fields(OutputOptions)})

    def identity(self) -> dict:
        """Plain values naming what is written (the resume file and job.json record them)."""
        return {"png": self.write_png, "npy": self.write_npy, "preview": self.preview, "confidence": self.write_confidence,
                "min_confidence": float(self.min_confidence)}
