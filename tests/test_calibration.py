"""recsm-calibrate on a virtual rig with known intrinsics, distortion and pose; the calibration
file formats recsm-run reads; bad input."""

from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from recsm_export.camera.calibration_files import load_calibration, save_calibration
from recsm_export.camera.chessboard import calibrate_folder, find_corners
from recsm_export.camera.rig import CalibrationError
from recsm_export.camera.rectify import Rectifier
from recsm_export.cli.calibrate import app as calibrate_app

from .virtual_rig import BOARD, K_LEFT, K_RIGHT, SIZE, SQUARE, T_RIG, write_board_folder


@pytest.fixture(scope="module")
def board_folder(tmp_path_factory):
    return write_board_folder(tmp_path_factory.mktemp("rig"))


@pytest.mark.slow
def test_calibration_recovers_the_virtual_rig(board_folder):
    run = calibrate_folder(board_folder, BOARD, SQUARE)
    c = run.calibration
    assert len(run.used) >= 10 and "99.png" in [name for name, _ in run.skipped]  # a pose may leave one view
    assert c.rms < 0.5
    for found, true in ((c.k1, K_LEFT), (c.k2, K_RIGHT)):
        assert abs(found[0, 0] / true[0, 0] - 1) < 0.01 and abs(found[1, 1] / true[1, 1] - 1) < 0.01
    assert abs(np.linalg.norm(c.t) / np.linalg.norm(T_RIG) - 1) < 0.01
    assert abs(c.baseline / np.linalg.norm(T_RIG) - 1) < 0.01


@pytest.mark.slow
def test_the_cli_writes_a_file_that_reads_back_and_a_preview(board_folder, tmp_path):
    out = tmp_path / "rig.yaml"
    result = CliRunner().invoke(calibrate_app, [str(board_folder), "--board", "9x6", "--square", str(SQUARE), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "RMS reprojection error" in result.output and "99.png" in result.output
    back = load_calibration(out)
    assert back.image_size == SIZE and not back.rectified and back.rms < 0.5
    assert abs(back.baseline / np.linalg.norm(T_RIG) - 1) < 0.01
    preview = cv2.imread(str(tmp_path / "rig_preview.png"))
    assert preview.shape == (SIZE[1], 2 * SIZE[0], 3)
    # Rectified, a board corner sits on the same row in both views.
    rectifier, checked = Rectifier(back), 0
    for name in sorted(p.name for p in (board_folder / "left").iterdir()):
        views = rectifier(cv2.imread(str(board_folder / "left" / name)), cv2.imread(str(board_folder / "right" / name)))
        corners = [find_corners(v, BOARD) for v in views]
        if all(c is not None for c in corners):
            rows = [c.reshape(-1, 2)[:, 1] for c in corners]
            gap = np.abs(rows[0] - rows[1])
            assert gap.max() < 1.0 and gap.mean() < 0.5  # rendered, resampled corners: sub-pixel, not exact
            checked += 1
    assert checked >= 5


def test_a_folder_without_boards_is_a_one_line_error_and_writes_nothing(tmp_path):
    folder = tmp_path / "noboard"
    folder.mkdir()
    for side in ("left", "right"):
        for i in range(6):
            cv2.imwrite(str(folder / f"{side}{i:02d}.png"), np.random.default_rng(i).integers(0, 255, (120, 160, 3), dtype=np.uint8))
    out = tmp_path / "rig.yaml"
    result = CliRunner().invoke(calibrate_app, [str(folder), "--out", str(out)])
    assert result.exit_code == 1
    assert "found in 0 of 6 pairs" in result.output
    assert not out.exists() and not (tmp_path / "rig_preview.png").exists()


def test_an_existing_calibration_is_not_replaced_without_overwrite(board_folder, tmp_path):
    out = tmp_path / "rig.yaml"
    out.write_text("mine\n")
    result = CliRunner().invoke(calibrate_app, [str(board_folder), "--out", str(out)])
    assert result.exit_code == 1 and "--overwrite" in result.output
    assert out.read_text() == "mine\n"


def test_a_missing_key_is_named(board_folder, tmp_path):
    path = tmp_path / "rig.yaml"
    save_calibration(path, calibrate_folder(board_folder, BOARD, SQUARE).calibration)
    text = path.read_text()
    start = text.index("\nT: ")
    end = text.index("\nR1: ")
    broken = tmp_path / "broken.yaml"
    broken.write_text(text[:start] + text[end:])
    with pytest.raises(CalibrationError, match="missing key 'T'"):
        load_calibration(broken)


def test_kitti_and_minimal_files(tmp_path):
    kitti = tmp_path / "calib_cam_to_cam.txt"
    kitti.write_text("calib_time: 09-Jan-2012 13:57:47\n"
                     "S_rect_02: 1.242000e+03 3.750000e+02\n"
                     "P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03\n"
                     "S_rect_03: 1.242000e+03 3.750000e+02\n"
                     "P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03\n")
    c = load_calibration(kitti)
    assert c.rectified and c.image_size == (1242, 375)
    assert c.fx == pytest.approx(721.5377) and c.baseline == pytest.approx(0.5327, abs=1e-3)  # KITTI's 0.54 m rig
    minimal = tmp_path / "rig.json"
    minimal.write_text('{"fx": 500, "baseline": 0.2}')
    m = load_calibration(minimal)
    assert m.rectified and m.image_size is None and m.fx == 500 and m.baseline == pytest.approx(0.2)
    (tmp_path / "bad.json").write_text('{"fx": 500}')
    with pytest.raises(CalibrationError, match="missing key 'baseline'"):
        load_calibration(tmp_path / "bad.json")


@pytest.mark.parametrize("arguments, code, message", [
    (["--board", "2x2"], 2, "at least 3x3 inner corners"),
    (["--square", "nan"], 2, "--square must be a positive length"),
    (["--square", "inf"], 2, "--square must be a positive length"),
    (["--out", "rig.txt"], 1, "must end in .yaml, .yml or .xml"),
    (["--out", "missing/rig.yaml"], 1, "does not exist"),
    (["--preview", "p.xyz"], 1, "no image writer for .xyz"),
    (["--out", "folder.yaml", "--overwrite"], 1, "folder.yaml is a folder"),
])
def test_calibrate_refuses_bad_options_and_outputs_before_calibrating_and_writes_nothing(board_folder, tmp_path, arguments,
                                                                                        code, message):
    (tmp_path / "folder.yaml").mkdir()
    arguments = [str(tmp_path / a) if a.endswith((".txt", ".yaml", ".xyz")) else a for a in arguments]
    if "--out" not in arguments:
        arguments += ["--out", str(tmp_path / "rig.yaml")]
    result = CliRunner().invoke(calibrate_app, [str(board_folder), "--square", str(SQUARE), *arguments])
    assert result.exit_code == code and message in " ".join(result.output.split()), result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["folder.yaml"]  # nothing written, not even a partial file
    assert not list((tmp_path / "folder.yaml").iterdir())


KITTI_P2 = "7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0 0 1 2.745884e-03"


@pytest.mark.parametrize("name, text, message", [
    ("zero.json", '{"fx": 100, "baseline": 0}', "must be positive"),
    ("infinite.json", '{"fx": Infinity, "baseline": 0.1}', "fx (inf) must be a focal length"),
    ("tiny.json", '{"fx": 100, "baseline": 1e-300}', "the baseline (1e-300 m) must be"),
    ("huge.json", '{"fx": 100, "baseline": Infinity}', "the baseline (inf m) must be"),
    ("string.json", '{"fx": "abc", "baseline": 0.1}', "fx must be a number, got 'abc'"),
    ("null.json", '{"fx": null, "baseline": 0.1}', "fx must be a number, got None"),
    ("wide.json", '{"fx": 100, "baseline": 0.1, "width": "wide", "height": 10}', "width must be a number, got 'wide'"),
    ("number.json", "42", "a JSON calibration is an object"),
    ("garbage.yaml", "%YAML:1.0\n---\nP1: !!opencv-matrix {rows: [\n", "not a readable calibration file"),
    ("calib_cam_to_cam.txt", f"S_rect_02: 1242 375\nP_rect_02: {KITTI_P2}\nS_rect_03: 1242 375\nP_rect_03: {KITTI_P2}\n",
     "the baseline (0 m) must be"),
])
def test_a_degenerate_or_malformed_calibration_is_refused_at_load_naming_the_file(tmp_path, name, text, message):
    (tmp_path / name).write_text(text)
    with pytest.raises(CalibrationError) as caught:
        load_calibration(tmp_path / name)
    assert str(caught.value).startswith(str(tmp_path / name)) and message in str(caught.value), str(caught.value)


def test_frames_of_another_size_are_refused(board_folder):
    rectifier = Rectifier(calibrate_folder(board_folder, BOARD, SQUARE).calibration)
    frame = np.zeros((240, 320, 3), np.uint8)
    with pytest.raises(CalibrationError, match="calibration is for 640x480 frames, these are 320x240"):
        rectifier(frame, frame)


def test_opencv_sample_chessboards_real_photographs():
    """OpenCV's own sample boards (real photographs of one rig, tests/data/chess): the figures the README states."""
    folder = Path(__file__).parent / "data" / "chess"
    run = calibrate_folder(folder, (9, 6), 0.025)
    assert len(run.used) == 13 and run.calibration.rms < 0.5  # 13 of 14 pairs, RMS 0.448 px (artifacts/calibration)
    assert run.calibration.baseline == pytest.approx(0.0836, abs=0.002)
