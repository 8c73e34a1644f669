import cv2
import numpy as np
import pytest

from recsm.data.clip_writer import write_clip_folders, write_side_by_side_video
from recsm_export.files.disparity_io import read_kitti_png
from recsm.data.synthetic import EVAL_SEEDS, VALIDATION_SEEDS, generate_clip
from recsm.training.synthetic_source import training_seeds


def test_same_seed_same_clip_other_seed_other_clip():
    a = generate_clip(5, 64, 128, 3)
    b = generate_clip(5, 64, 128, 3)
    c = generate_clip(6, 64, 128, 3)
    for name in ("left", "right", "disparity", "valid"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.left, c.left)
    assert a.left.shape == (3, 64, 128, 3) and a.left.dtype == np.uint8
    assert a.disparity.dtype == np.float32 and a.valid.dtype == bool


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_left_pixel_matches_right_pixel_at_x_minus_d_where_visible(seed):
    clip = generate_clip(seed, 96, 192, 2)
    for left, right, disp, valid in zip(clip.left, clip.right, clip.disparity, clip.valid):
        h, w = disp.shape
        x = np.arange(w)[None, :] - disp
        x0 = np.floor(x).astype(int)
        frac = (x - x0)[..., None]
        inner = valid & (x0 >= 0) & (x0 + 1 < w)
        rows = np.arange(h)[:, None].repeat(w, 1)
        sampled = right[rows, x0.clip(0, w - 1)] * (1 - frac) + right[rows, (x0 + 1).clip(0, w - 1)] * frac
        error = np.abs(left.astype(float) - sampled).mean(-1)[inner]
        assert inner.mean() > 0.8
        # Sensor noise (sigma 1.5 per view) and texture interpolation leave a few levels.
        assert np.median(error) < 4.0
        # The same comparison with a 5 px wrong disparity is clearly worse: the check has teeth.
        wrong = right[rows, (x0 - 5).clip(0, w - 1)]
        assert np.abs(left.astype(float) - wrong).mean(-1)[inner].mean() > 1.5 * error.mean()


def test_occluded_pixels_are_invalid_and_scene_moves():
    clip = generate_clip(7, 128, 256, 6)
    assert 0.6 < clip.valid.mean() < 0.999  # some pixels are occluded or leave the right image
    # Left border: x - d < 0 has no match in the right image.
    assert not clip.valid[:, :, 0][clip.disparity[:, :, 0] > 1].any()
    change = np.abs(np.diff(clip.disparity, axis=0))
    assert change.max() > 3  # objects move and the disparity changes between frames


def test_held_out_seeds_are_never_training_seeds():
    seeds = set(training_seeds(5000, 0)) | set(training_seeds(200, 9))
    assert not seeds & set(EVAL_SEEDS)
    assert not seeds & set(VALIDATION_SEEDS)


def test_clip_writer_folders_and_lossless_video(tmp_path):
    clip = generate_clip(4, 64, 128, 3)
    out = write_clip_folders(clip, tmp_path / "clip")
    disp, valid = read_kitti_png(out / "disp" / "000001.png")
    np.testing.assert_allclose(disp[valid], clip.disparity[1][valid], atol=1 / 256)
    np.testing.assert_array_equal(valid, clip.valid[1] & (clip.disparity[1] > 0))
    video = write_side_by_side_video(clip, tmp_path / "sbs.mkv")
    capture = cv2.VideoCapture(str(video))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(frame[..., ::-1])
    assert len(frames) == 3
    np.testing.assert_array_equal(frames[2][:, :128], clip.left[2])
    np.testing.assert_array_equal(frames[2][:, 128:], clip.right[2])
