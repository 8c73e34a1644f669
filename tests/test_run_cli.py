import json
import shutil

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from recsm.data.clip_writer import write_clip_folders, write_side_by_side_video
from recsm.data.synthetic import generate_clip
from recsm.disparity_io import read_kitti_png
from recsm_export.cli.run import app

cli = CliRunner()


@pytest.fixture(scope="module")
def clip():
    return generate_clip(900_003, 64, 128, 4)


@pytest.fixture(scope="module")
def inputs(clip, tmp_path_factory):
    root = tmp_path_factory.mktemp("inputs")
    write_clip_folders(clip, root / "folders")
    write_side_by_side_video(clip, root / "sbs.mkv")
    for view in ("left", "right"):
        writer = cv2.VideoWriter(str(root / f"{view}.mkv"), cv2.VideoWriter_fourcc(*"FFV1"), 10, (128, 64))
        for frame in getattr(clip, view):
            writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
        writer.release()
    kitti = root / "kitti"
    shutil.copytree(root / "folders" / "left", kitti / "image_2")
    shutil.copytree(root / "folders" / "right", kitti / "image_3")
    return root


def run(*args):
    return cli.invoke(app, [str(a) for a in args])


@pytest.mark.parametrize("layout", ["sbs", "pair", "folders", "kitti"])
def test_full_run_in_each_layout_with_ground_truth(tiny_bundle, inputs, tmp_path, layout, clip):
    source = {"sbs": ["--video", inputs / "sbs.mkv"], "pair": ["--video", inputs / "left.mkv", "--right", inputs / "right.mkv"],
              "folders": ["--video", inputs / "folders"], "kitti": ["--video", inputs / "kitti"]}[layout]
    out = tmp_path / "out"
    result = run(tiny_bundle.bundle, *source, "--out", out, "--gt", inputs / "folders" / "disp", "--npy", "--preview")
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (out / "disp").iterdir()) == [f"{i:06d}.png" for i in range(4)]
    disp, _ = read_kitti_png(out / "disp" / "000003.png")
    np.testing.assert_allclose(disp, np.load(out / "npy" / "000003.npy").clip(1 / 256), atol=1 / 256)
    stats = json.loads((out / "stats.json").read_text())
    assert stats["frames"] == 4 and stats["runner"]["keyframes"] == 1
    assert stats["metrics"]["frames_scored"] == 4 and set(stats["metrics"]["mean"]) == {"epe", "d1", "bad3", "tepe"}
    assert "EPE" in result.output and "D1" in result.output
    preview = cv2.VideoCapture(str(out / "preview.mp4"))
    ok, frame = preview.read()
    assert ok and frame.shape == (64, 256, 3)


def test_existing_results_are_never_silently_replaced(tiny_bundle, inputs, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("keep me")
    result = run(tiny_bundle.bundle, "--video", inputs / "sbs.mkv", "--out", out)
    assert result.exit_code == 1 and "--overwrite" in result.output
    assert (out / "mine.txt").read_text() == "keep me"
    result = run(tiny_bundle.bundle, "--video", inputs / "sbs.mkv", "--out", out, "--overwrite", "--max-frames", "2")
    assert result.exit_code == 0 and not (out / "mine.txt").exists() and len(list((out / "disp").iterdir())) == 2


def _video(path, frames, size=(128, 64), fourcc="FFV1"):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 10, size)
    for i in range(frames):
        writer.write(np.full((size[1], size[0], 3), 40 * i % 255, np.uint8))
    writer.release()
    return path


def test_bad_inputs_give_one_line_errors(tiny_bundle, inputs, tmp_path):
    not_video = tmp_path / "notes.mp4"
    not_video.write_text("hello")
    empty = tmp_path / "empty"
    (empty / "left").mkdir(parents=True)
    (empty / "right").mkdir()
    small = _video(tmp_path / "small.mkv", 2, size=(96, 64))
    cases = [
        (["--video", tmp_path / "absent.mkv"], "no such file"),
        (["--video", not_video], "not a readable video"),
        (["--video", inputs / "left.mkv", "--right", small], "sizes must match"),
        (["--video", empty], "no images"),
    ]
    for args, message in cases:
        result = run(tiny_bundle.bundle, *args, "--out", tmp_path / "never")
        assert result.exit_code == 1, (args, result.output)
        assert message in result.output, (args, result.output)
        assert "Traceback" not in result.output
    assert not (tmp_path / "never").exists()


def test_unequal_streams_process_the_common_frames(tiny_bundle, inputs, tmp_path):
    short = tmp_path / "right_short.mkv"
    writer = cv2.VideoWriter(str(short), cv2.VideoWriter_fourcc(*"FFV1"), 10, (128, 64))
    for frame in generate_clip(900_003, 64, 128, 3).right:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()
    result = run(tiny_bundle.bundle, "--video", inputs / "left.mkv", "--right", short, "--out", tmp_path / "o")
    assert result.exit_code == 3, result.output
    assert "left has 4 frames, right has 3" in result.output
    assert len(list((tmp_path / "o" / "disp").iterdir())) == 3


def test_frame_that_fails_to_decode_mid_video_is_reported(tiny_bundle, tmp_path):
    clip = generate_clip(5, 64, 128, 12)
    video = write_side_by_side_video(clip, tmp_path / "clip.avi")  # MJPG: frames are independent
    data = video.read_bytes()
    video.write_bytes(data[: int(len(data) * 0.6)])  # cut in the middle of the stream
    result = run(tiny_bundle.bundle, "--video", video, "--out", tmp_path / "o")
    assert result.exit_code == 3, result.output
    assert "failed to decode" in result.output
    written = len(list((tmp_path / "o" / "disp").iterdir()))
    assert 0 < written < 12
    assert json.loads((tmp_path / "o" / "stats.json").read_text())["frames"] == written


def test_bundle_that_fails_verification_is_refused(tiny_bundle, inputs, tmp_path):
    copy = tmp_path / "bundle"
    shutil.copytree(tiny_bundle.bundle, copy)
    (copy / "recsm_k1.onnx").unlink()
    result = run(copy, "--video", inputs / "sbs.mkv", "--out", tmp_path / "o")
    assert result.exit_code == 1
    assert "bundle failed verification" in result.output and "recsm_k1.onnx" in result.output


def test_odd_side_by_side_width_is_refused(tiny_bundle, tmp_path, monkeypatch):
    # OpenCV's writers round widths to even numbers, so the decoder is given an odd frame directly.
    import recsm_export.streams as streams

    class OddVideo:
        def __init__(self, path):
            self.first, self.fps, self.declared = np.zeros((64, 255, 3), np.uint8), 10.0, 2

    monkeypatch.setattr(streams, "_Video", OddVideo)
    result = run(tiny_bundle.bundle, "--video", tmp_path / "odd.mkv", "--out", tmp_path / "o")
    assert result.exit_code == 1 and "side-by-side width 255 is odd" in result.output
