"""A virtual stereo rig with known intrinsics, distortion and pose, and the chessboard pairs it sees:
recsm-calibrate's tests, the base-install check and the ROS bag round trip use the same rig."""

from pathlib import Path

import cv2
import numpy as np

BOARD = (9, 6)  # inner corners
SQUARE = 0.03  # metres
SIZE = (640, 480)
K_LEFT = np.array([[600.0, 0, 322.0], [0, 600.0, 241.0], [0, 0, 1]])
K_RIGHT = np.array([[606.0, 0, 317.0], [0, 606.0, 238.0], [0, 0, 1]])
D_LEFT = np.array([-0.12, 0.05, 0.001, -0.0008, 0.0])
D_RIGHT = np.array([-0.10, 0.03, -0.0005, 0.0006, 0.0])
R_RIG, _ = cv2.Rodrigues(np.array([0.008, -0.015, 0.004]))
T_RIG = np.array([-0.12, 0.0015, 0.001])  # the right camera 12 cm to the right
PX_PER_SQUARE = 40


def board_texture() -> np.ndarray:
    """The board's face, one square of white margin around its 10x7 squares."""
    cols, rows = BOARD[0] + 1, BOARD[1] + 1
    h, w = (rows + 2) * PX_PER_SQUARE, (cols + 2) * PX_PER_SQUARE
    ys, xs = np.mgrid[0:h, 0:w] // PX_PER_SQUARE - 1
    inside = (xs >= 0) & (xs < cols) & (ys >= 0) & (ys < rows)
    return np.where(inside & ((xs + ys) % 2 == 0), 20, 235).astype(np.uint8)


def render(texture, k, d, rotation, translation) -> np.ndarray:
    """The board seen by a distorted camera: each pixel's ray (cv2.undistortPoints) meets the board
    plane, whose point is looked up in the texture. Board corner (i, j) sits at (i, j) * SQUARE."""
    w, h = SIZE
    pixels = np.stack(np.meshgrid(np.arange(w), np.arange(h)), -1).reshape(-1, 1, 2).astype(np.float64)
    rays = np.concatenate([cv2.undistortPoints(pixels, k, d).reshape(-1, 2), np.ones((w * h, 1))], axis=1)
    normal = rotation[:, 2]
    scale = (normal @ translation) / (rays @ normal)
    on_board = (scale[:, None] * rays - translation) @ rotation  # R^T (X - t), row vectors
    # Texture pixel centres: corner (0, 0) is two squares in from the texture's corner.
    u = (on_board[:, 0] / SQUARE + 2) * PX_PER_SQUARE - 0.5
    v = (on_board[:, 1] / SQUARE + 2) * PX_PER_SQUARE - 0.5
    u, v = np.where(scale > 0, u, -1e4), np.where(scale > 0, v, -1e4)
    grey = cv2.remap(texture, u.reshape(h, w).astype(np.float32), v.reshape(h, w).astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=128)
    return cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)


def write_board_folder(root: Path) -> Path:
    """left/ and right/ PNGs of 12 board poses (and one pair without a board) under `root`."""
    (root / "left").mkdir(parents=True)
    (root / "right").mkdir()
    texture = board_texture()
    rng = np.random.default_rng(3)
    centre = np.array([BOARD[0] - 1, BOARD[1] - 1, 0]) * SQUARE / 2
    for index in range(12):
        rotation, _ = cv2.Rodrigues(np.array([rng.uniform(-0.45, 0.45), rng.uniform(-0.45, 0.45), rng.uniform(-0.3, 0.3)]))
        position = np.array([rng.uniform(-0.12, 0.06), rng.uniform(-0.08, 0.08), rng.uniform(0.55, 0.9)])
        translation = position - rotation @ centre  # the board's centre lands at `position`
        left = render(texture, K_LEFT, D_LEFT, rotation, translation)
        right = render(texture, K_RIGHT, D_RIGHT, R_RIG @ rotation, R_RIG @ translation + T_RIG)
        cv2.imwrite(str(root / "left" / f"{index:02d}.png"), left)
        cv2.imwrite(str(root / "right" / f"{index:02d}.png"), right)
    # A pair without a board is listed as skipped, not fatal.
    blank = np.full((SIZE[1], SIZE[0], 3), 128, np.uint8)
    cv2.imwrite(str(root / "left" / "99.png"), blank)
    cv2.imwrite(str(root / "right" / "99.png"), blank)
    return root
