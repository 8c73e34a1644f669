"""KITTI 2015 / 2012 training folders with previous-frame disparities, for users who have them.

Layout (KITTI's own, plus the `disp_pre/` folder the RecSM/TANet authors published: the previous
frame's disparity as a KITTI 16-bit PNG, named like the target frame):

    ROOT/image_2/000000_10.png   left       (KITTI 2012: colored_0/)
    ROOT/image_3/000000_10.png   right      (KITTI 2012: colored_1/)
    ROOT/disp_occ_0/000000_10.png  ground truth (KITTI 2012: disp_occ/)
    ROOT/disp_pre/000000_10.png  previous-frame disparity (temporal context)
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from recsm_export.files.disparity_io import read_kitti_png

_LAYOUTS = (
    ("image_2", "image_3", "disp_occ_0"),  # KITTI 2015
    ("colored_0", "colored_1", "disp_occ"),  # KITTI 2012
)


@dataclass
class KittiSample:
    name: str
    left: np.ndarray  # HxWx3 uint8 RGB
    right: np.ndarray
    disparity: np.ndarray  # HxW float32
    valid: np.ndarray  # HxW bool
    previous: np.ndarray  # HxW float32, the temporal context (0 where unknown)


class KittiFolder:
    """Index of one KITTI training folder; only frames with all four files are used."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.root}: no such KITTI folder")
        for left_dir, right_dir, gt_dir in _LAYOUTS:
            if (self.root / left_dir).is_dir():
                break
        else:
            raise ValueError(f"{self.root}: neither image_2/ (KITTI 2015) nor colored_0/ (KITTI 2012) found")
        self.dirs = {name: self.root / d for name, d in zip(("left", "right", "gt"), (left_dir, right_dir, gt_dir))}
        self.dirs["previous"] = self.root / "disp_pre"
        missing = [str(p) for p in self.dirs.values() if not p.is_dir()]
        if missing:
            raise ValueError(f"{self.root}: missing folder(s) {', '.join(missing)}")
        names = sorted(p.name for p in self.dirs["gt"].glob("*_10.png"))
        self.names = [n for n in names if all((d / n).is_file() for d in self.dirs.values())]
        if not self.names:
            raise ValueError(f"{self.root}: no frame has left, right, ground truth and disp_pre files")

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, index: int) -> KittiSample:
        name = self.names[index]
        left = _read_rgb(self.dirs["left"] / name)
        right = _read_rgb(self.dirs["right"] / name)
        disparity, valid = read_kitti_png(self.dirs["gt"] / name)
        previous, _ = read_kitti_png(self.dirs["previous"] / name)
        if not (left.shape == right.shape and left.shape[:2] == disparity.shape == previous.shape):
            raise ValueError(f"{name}: image, ground truth and disp_pre sizes differ")
        return KittiSample(name, left, right, disparity, valid, previous)


class KittiSource:
    """Training batches from a KITTI folder: random crops, context = disp_pre."""

    def __init__(self, root: str | os.PathLike):
        self.folder = KittiFolder(root)
        self.samples = [self.folder[i] for i in range(len(self.folder))]

    def sample(self, rng: np.random.Generator, batch: int, crop: tuple[int, int], length: int):
        import torch

        from recsm.training.synthetic_source import Sequence

        ch, cw = crop
        fields = {"left": [], "right": [], "disparity": [], "valid": [], "previous": []}
        for _ in range(batch):
            s = self.samples[rng.integers(len(self.samples))]
            h, w = s.disparity.shape
            if ch > h or cw > w:
                raise ValueError(f"crop {ch}x{cw} is larger than KITTI frame {s.name} ({h}x{w})")
            y0, x0 = rng.integers(0, h - ch + 1), rng.integers(0, w - cw + 1)
            window = (slice(y0, y0 + ch), slice(x0, x0 + cw))
            for key in fields:
                fields[key].append(getattr(s, key)[window])
        image = lambda key: torch.from_numpy(np.stack(fields[key]).astype(np.float32)).permute(0, 3, 1, 2)[None]
        plane = lambda key, dtype: torch.from_numpy(np.stack(fields[key]).astype(dtype))[None, :, None]
        return Sequence(image("left"), image("right"), plane("disparity", np.float32), plane("valid", bool),
                        context=plane("previous", np.float32)[0])


def _read_rgb(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"{path}: not a readable image")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
