"""Makes docs/confidence.png, the README's quick-start picture: one frame of the sample clip, its disparity, its
confidence, and the disparity with the pixels below --min-confidence 0.5 marked invalid (black), as
`recsm-run --confidence --npy` wrote them. Needs a bundle (the README's main command writes one):

    python docs/make_confidence_figure.py bundle
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FRAME, THRESHOLD = 12, 0.5


def label(tile: np.ndarray, text: str) -> np.ndarray:
    tile = np.ascontiguousarray(tile)
    cv2.putText(tile, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 4, cv2.LINE_AA)
    cv2.putText(tile, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    return tile


def main(bundle: Path) -> None:
    video = ROOT / "artifacts" / "sample" / "stereo.mkv"
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        subprocess.run([sys.executable, "-c", "from recsm_export.cli.run import main; main()", str(bundle), "--video", str(video), "--out", str(out),
                        "--npy", "--confidence", "--max-frames", str(FRAME + 1)], check=True)
        disparity = np.load(out / "npy" / f"{FRAME:06d}.npy")
        confidence = np.load(out / "confidence" / f"{FRAME:06d}.npy")
    capture = cv2.VideoCapture(str(video))
    for _ in range(FRAME + 1):
        ok, frame = capture.read()
    left = frame[:, : frame.shape[1] // 2]
    top = float(np.percentile(disparity, 99) * 1.1)
    colour = cv2.applyColorMap(np.clip(disparity / top * 255, 0, 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    sure = cv2.applyColorMap(np.clip(confidence * 255, 0, 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    kept = np.where((confidence >= THRESHOLD)[..., None], colour, 0).astype(np.uint8)
    share = float((confidence >= THRESHOLD).mean())
    row = np.concatenate([label(left, "left"), label(colour, "disparity"), label(sure, "confidence (0 dark .. 1 bright)"),
                          label(kept, f"--min-confidence {THRESHOLD}: {100 * share:.0f} % kept")], axis=1)
    path = ROOT / "docs" / "confidence.png"
    cv2.imwrite(str(path), row)
    print(f"written {path}")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
