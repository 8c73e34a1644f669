import math
import subprocess
import sys

import numpy as np
import pytest

from recsm_export.files.disparity_io import read_kitti_png, write_kitti_png
from recsm_export.metrics import stereo as metrics


def test_hand_computed_epe_d1_bad():
    gt = np.array([[10.0, 100.0, 0.0, 50.0]])
    pred = np.array([[12.0, 104.0, 7.0, 50.5]])
    # Valid: gt > 0 -> three pixels, errors 2, 4, 0.5 (the gt=0 pixel is ignored).
    assert metrics.epe(pred, gt) == pytest.approx((2 + 4 + 0.5) / 3)
    # D1: err > 3 and err > 5 % of gt -> only the 4 px error at gt=100 is not (4 < 5) -> 0.
    assert metrics.d1(pred, gt) == 0.0
    assert metrics.bad1(pred, gt) == pytest.approx(2 / 3)
    assert metrics.bad2(pred, gt) == pytest.approx(1 / 3)
    assert metrics.bad3(pred, gt) == pytest.approx(1 / 3)
    pred2 = np.array([[14.0, 106.0, 7.0, 50.5]])
    # errors 4 (> 3 and > 0.5), 6 (> 3 and > 5), 0.5
    assert metrics.d1(pred2, gt) == pytest.approx(2 / 3)


def test_mask_restricts_and_non_finite_prediction_is_an_error():
    gt = np.array([[10.0, 20.0]])
    pred = np.array([[10.0, np.nan]])
    assert metrics.epe(pred, gt, valid=np.array([[True, False]])) == 0.0
    assert metrics.epe(pred, gt) == math.inf
    assert metrics.bad3(pred, gt) == 0.5
    assert metrics.density(pred, gt) == 0.5


def test_all_invalid_ground_truth_gives_nan_not_division_by_zero():
    gt = np.zeros((4, 4))
    pred = np.ones((4, 4))
    with np.errstate(all="raise"):
        for fn in (metrics.epe, metrics.d1, metrics.bad1, metrics.bad3, metrics.density):
            assert math.isnan(fn(pred, gt))
        assert math.isnan(metrics.tepe(pred, pred, gt, gt))


def test_tepe_measures_error_of_the_change():
    gt0, gt1 = np.full((2, 2), 10.0), np.full((2, 2), 13.0)
    p0, p1 = np.full((2, 2), 11.0), np.full((2, 2), 12.0)  # predicted change 1, true change 3
    assert metrics.tepe(p0, p1, gt0, gt1) == pytest.approx(2.0)
    gt1[0, 0] = 0  # invalid in one frame -> excluded
    p1[0, 0] = 100
    assert metrics.tepe(p0, p1, gt0, gt1) == pytest.approx(2.0)


def test_shape_mismatch_is_refused():
    with pytest.raises(ValueError, match="shape"):
        metrics.epe(np.ones((2, 2)), np.ones((2, 3)))


def test_kitti_png_round_trip_and_invalid_zero(tmp_path):
    disp = np.array([[0.0, 1.5, 100.25], [np.nan, 3.0, 255.9]], np.float32)
    valid = np.array([[True, True, True], [True, False, True]])
    write_kitti_png(tmp_path / "d.png", disp, valid)
    back, back_valid = read_kitti_png(tmp_path / "d.png")
    assert back_valid.tolist() == [[False, True, True], [False, False, True]]
    np.testing.assert_allclose(back[back_valid], disp[back_valid], atol=1 / 256)
    (tmp_path / "rgb.png").write_bytes(b"")
    with pytest.raises(ValueError, match="not a readable image"):
        read_kitti_png(tmp_path / "rgb.png")


def test_kitti_png_encodes_float32_and_float64_alike(tmp_path):
    # recsm-run writes float32 in float32; other callers pass float64: the files must not differ.
    disp = np.random.default_rng(1).uniform(-5, 300, (4, 9)).astype(np.float32)
    disp[0, :4] = [np.inf, -np.inf, 1e-4, 0.0]
    write_kitti_png(tmp_path / "f32.png", disp)
    write_kitti_png(tmp_path / "f64.png", disp.astype(np.float64))
    f32, valid = read_kitti_png(tmp_path / "f32.png")
    np.testing.assert_array_equal(f32, read_kitti_png(tmp_path / "f64.png")[0])
    assert valid[0, :4].tolist() == [False, False, True, False]  # a tiny positive disparity stays valid
    np.testing.assert_allclose(f32[valid], np.clip(disp[valid], 1 / 256, 65535 / 256), atol=0.5 / 256)


def test_metrics_import_without_torch():
    code = "import sys; sys.modules['torch'] = None; import recsm_export.metrics.stereo, recsm_export.files.disparity_io; print('ok')"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
