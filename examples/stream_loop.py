"""An application loop around StreamRunner: frames in, disparity out, state kept by the runner.

    python examples/stream_loop.py bundle/ artifacts/sample/stereo.mkv

Needs numpy, onnxruntime and OpenCV (for reading the video) only.
"""

from __future__ import annotations

import sys

import cv2
import numpy as np

from recsm_export.runtime.runner import StreamRunner  # inside a bundle: from runner import StreamRunner


def main(bundle: str, video: str) -> None:
    runner = StreamRunner.open(bundle, keyframe_every=None)
    capture = cv2.VideoCapture(video)
    index = 0
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        rgb = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
        half = rgb.shape[1] // 2
        left, right = rgb[:, :half], rgb[:, half:]
        if index == 0:
            # Seeding externally: a slower, accurate method (here a constant, as a stand-in) may give
            # d_0; without reset(initial_disparity=...) the bundle's own keyframe graph is used.
            seed = external_disparity(left, right)
            if seed is not None:
                runner.reset(initial_disparity=seed)
        disparity = runner.step(left, right)
        print(f"frame {index}: median disparity {np.median(disparity):.2f} px, "
              f"{runner.stats.latency_ms[-1]:.1f} ms, keyframes so far {runner.stats.keyframes}")
        index += 1
    print(runner.stats.to_dict())


def external_disparity(left: np.ndarray, right: np.ndarray):
    """Plug a slower, accurate method here; return None to use the bundle's keyframe graph."""
    return None


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: python examples/stream_loop.py BUNDLE SIDE_BY_SIDE_VIDEO")
    main(sys.argv[1], sys.argv[2])
