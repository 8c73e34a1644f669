"""Frames of any size in and out of a graph's fixed input: placed (padded or scaled), and the outputs taken back."""

from __future__ import annotations

import numpy as np


try:
    from .runner_options import FITS
except ImportError:  # inside a bundle, beside runner.py
    from recsm_runner_options import FITS


class FrameGeometry:
    """How frames of any size map into the graphs' input and back. Larger frames are scaled down to
    fit. Smaller ones are padded (replicated edges, like RAFT's InputPadder) with fit="pad", the
    default, or scaled up to fill the input with fit="scale": scaling up multiplies every disparity,
    which helps a far scene and pushes a near one past the model's range. A bundle of dynamic size
    takes every frame as it is (padded to its multiple), whatever the fit."""

    def __init__(self, graph_shape: list, multiple: int, fit: str = "pad"):
        if fit not in FITS:
            raise ValueError(f"fit must be one of {', '.join(FITS)}, got {fit!r}")
        self.dynamic = not all(isinstance(v, int) for v in graph_shape[2:])
        self.graph_size = None if self.dynamic else (int(graph_shape[2]), int(graph_shape[3]))
        self.multiple, self.fit = multiple, fit

    def place(self, h: int, w: int) -> tuple[int, int, int, int]:
        """(scaled h, scaled w, graph h, graph w) for a frame of h x w."""
        if self.dynamic:
            m = self.multiple
            return h, w, -(-h // m) * m, -(-w // m) * m
        gh, gw = self.graph_size
        if h <= gh and w <= gw and self.fit == "pad":
            return h, w, gh, gw
        scale = min(gh / h, gw / w)
        return max(1, int(round(h * scale))), max(1, int(round(w * scale))), gh, gw

    @staticmethod
    def image_to_graph(frame: np.ndarray, placement) -> np.ndarray:
        sh, sw, gh, gw = placement
        if frame.shape[:2] != (sh, sw):
            frame = resize_bilinear(frame.astype(np.float32), sh, sw)
        # One pass into the graph's layout (converting, transposing and padding in separate copies cost up to
        # several times as much per frame and view); the padding replicates the last column and row.
        image = np.empty((1, 3, gh, gw), np.float32)
        image[0, :, :sh, :sw] = frame.transpose(2, 0, 1)
        image[0, :, :sh, sw:] = image[0, :, :sh, sw - 1 : sw]
        image[0, :, sh:, :] = image[0, :, sh - 1 : sh, :]
        return image

    @staticmethod
    def disparity_to_graph(disparity: np.ndarray, placement) -> np.ndarray:
        sh, sw, gh, gw = placement
        d = disparity.astype(np.float32)
        if d.shape != (sh, sw):
            d = resize_bilinear(d[..., None], sh, sw)[..., 0] * (sw / d.shape[1])
        return np.ascontiguousarray(np.pad(d, ((0, gh - sh), (0, gw - sw)), mode="edge")[None, None])

    @staticmethod
    def disparity_from_graph(disparity: np.ndarray, placement, h: int, w: int) -> np.ndarray:
        sh, sw, _, _ = placement
        d = disparity[0, 0, :sh, :sw]
        if (sh, sw) != (h, w):  # the frame was scaled to fit: back to its size, disparity rescaled
            d = resize_bilinear(d[..., None], h, w)[..., 0] * (w / sw)
        # A copy: where the frame fills the graph this would be a view of the output, which a one-output
        # bundle also keeps as its state; a caller editing what it got must not edit the recursion.
        return np.array(d, dtype=np.float32, copy=True)

    @staticmethod
    def confidence_from_graph(confidence: np.ndarray, placement, h: int, w: int) -> np.ndarray:
        """A per-pixel map of the graph's ([1,1,gh,gw], no unit) at the frame's size: the disparity's placement undone,
        the values unscaled, kept in 0..1."""
        sh, sw, _, _ = placement
        c = confidence[0, 0, :sh, :sw]
        if (sh, sw) != (h, w):
            c = resize_bilinear(c[..., None], h, w)[..., 0]
        return np.clip(np.array(c, dtype=np.float32, copy=True), 0.0, 1.0)


def resize_bilinear(image: np.ndarray, h: int, w: int) -> np.ndarray:
    """Bilinear resize of HxWxC float32 with numpy only (the runtime does not depend on OpenCV)."""
    ih, iw = image.shape[:2]
    ys = np.clip((np.arange(h) + 0.5) * ih / h - 0.5, 0, ih - 1)
    xs = np.clip((np.arange(w) + 0.5) * iw / w - 0.5, 0, iw - 1)
    y0, x0 = np.floor(ys).astype(int), np.floor(xs).astype(int)
    y1, x1 = np.minimum(y0 + 1, ih - 1), np.minimum(x0 + 1, iw - 1)
    wy, wx = (ys - y0)[:, None, None], (xs - x0)[None, :, None]
    top = image[y0][:, x0] * (1 - wx) + image[y0][:, x1] * wx
    bottom = image[y1][:, x0] * (1 - wx) + image[y1][:, x1] * wx
    return (top * (1 - wy) + bottom * wy).astype(np.float32)
