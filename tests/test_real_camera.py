"""recsm-run on raw frames of a calibrated rig: rectified first, then metric depth and point clouds."""

import dataclasses

import cv2
import numpy as np
import plyfile
import pytest
from typer.testing import CliRunner

from recsm.data.synthetic import generate_clip
from recsm_export.camera.calibration_files import save_calibration
from recsm_export.camera.rig import StereoCalibration
from recsm_export.cli.run import app as run_app
from recsm_export.export.pipeline import ExportOptions, export_bundle
from recsm_export.runtime.depth import depth_from_disparity, depth_png_millimetres, point_cloud, write_ply

H, W = 96, 192
FX, BASELINE = 185.0, 0.1  # rectified focal length (px; narrower than the raw cameras, as stereoRectify with alpha=0) and baseline (m)


def rig() -> StereoCalibration:
    """A distorted, slightly rotated pair whose rectification is known exactly."""
    k1 = np.array([[160.0, 0, 96.4], [0, 161.0, 47.7], [0, 0, 1]])
    k2 = np.array([[158.0, 0, 95.2], [0, 158.5, 48.6], [0, 0, 1]])
    d1, d2 = np.array([-0.06, 0.01, 0.0005, -0.0004, 0.0]), np.array([-0.04, 0.008, -0.0003, 0.0002, 0.0])
    r1, _ = cv2.Rodrigues(np.array([0.012, -0.02, 0.006]))
    r2, _ = cv2.Rodrigues(np.array([0.01, -0.026, 0.004]))
    p1 = np.array([[FX, 0, 95.5, 0], [0, FX, 47.5, 0], [0, 0, 1, 0]])
    p2 = p1.copy()
    p2[0, 3] = -FX * BASELINE
    q = np.array([[1, 0, 0, -95.5], [0, 1, 0, -47.5], [0, 0, 0, FX], [0, 0, 1 / BASELINE, 0]])
    r = r2.T @ r1  # the right camera's rotation relative to the left
    t = r2.T @ np.array([-BASELINE, 0.0, 0.0])
    return StereoCalibration((W, H), k1, d1, k2, d2, r, t, r1, r2, p1, p2, q, rms=0.0, source="test rig")


def unrectify(image: np.ndarray, k, d, r, p) -> np.ndarray:
    """What the raw camera saw: each raw pixel looks up its rectified position (cv2.undistortPoints)."""
    pixels = np.stack(np.meshgrid(np.arange(W), np.arange(H)), -1).reshape(-1, 1, 2).astype(np.float64)
    where = cv2.undistortPoints(pixels, k, d, R=r, P=p[:, :3]).reshape(H, W, 2).astype(np.float32)
    return cv2.remap(image, where[..., 0], where[..., 1], cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)


def write_folders(root, lefts, rights):
    for side, frames in (("left", lefts), ("right", rights)):
        (root / side).mkdir(parents=True)
        for i, frame in enumerate(frames):
            cv2.imwrite(str(root / side / f"{i:06d}.png"), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    return root


@pytest.fixture(scope="module")
def shipped_bundle(tmp_path_factory):
    """The shipped checkpoint at this test's size: rectification errors show in a model that matches."""
    out = tmp_path_factory.mktemp("shipped") / "bundle"
    export_bundle(ExportOptions(k=[1], height=H, width=W, out=out, frames=2, gate_frames=2, profile=False, providers=["cpu"]),
                  log=lambda m: None)
    return out


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("camera")
    clip = generate_clip(900_004, H, W, 3)
    # A lens is band-limited: without it, the generator's pixel-level grain does not survive any resampling.
    clip.left[:] = [cv2.GaussianBlur(f, (0, 0), 0.8) for f in clip.left]
    clip.right[:] = [cv2.GaussianBlur(f, (0, 0), 0.8) for f in clip.right]
    c = rig()
    save_calibration(root / "rig.yaml", c)
    write_folders(root / "rectified", clip.left, clip.right)
    write_folders(root / "raw", [unrectify(f, c.k1, c.d1, c.r1, c.p1) for f in clip.left],
                  [unrectify(f, c.k2, c.d2, c.r2, c.p2) for f in clip.right])
    return root, clip, c


def invoke(*args):
    return CliRunner().invoke(run_app, [str(a) for a in args])


@pytest.mark.slow
def test_raw_frames_with_calib_give_the_rectified_run_and_metric_depth(shipped_bundle, scene, tmp_path):
    root, clip, c = scene
    plain = invoke(shipped_bundle, "--video", root / "rectified", "--npy", "--no-png", "--out", tmp_path / "plain")
    assert plain.exit_code == 0, plain.output
    raw = invoke(shipped_bundle, "--video", root / "raw", "--calib", root / "rig.yaml", "--npy", "--depth", "--depth-npy",
                 "--ply-every", 2, "--depth-preview", "--out", tmp_path / "raw")
    assert raw.exit_code == 0, raw.output
    # Where the rectified pixel was seen by the raw camera (not at its border), the two runs agree.
    mapped = cv2.initUndistortRectifyMap(c.k1, c.d1, c.r1, c.p1[:, :3], (W, H), cv2.CV_32FC1)
    seen = (mapped[0] > 2) & (mapped[0] < W - 3) & (mapped[1] > 2) & (mapped[1] < H - 3)
    for i in range(3):
        expected = np.load(tmp_path / "plain" / "npy" / f"{i:06d}.npy")
        got = np.load(tmp_path / "raw" / "npy" / f"{i:06d}.npy")
        area = seen & clip.valid[i]
        assert area.mean() > 0.6
        assert np.abs(got - expected)[area].mean() < 0.5  # measured: 0.04 px
        depth = np.load(tmp_path / "raw" / "depth_npy" / f"{i:06d}.npy")
        positive = got > 1e-3
        np.testing.assert_allclose(depth[positive], np.float32(FX * BASELINE) / got[positive], rtol=1e-6)
        assert np.all(depth[~positive] == 0) and np.all(np.isfinite(depth))
        png = cv2.imread(str(tmp_path / "raw" / "depth" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert png.dtype == np.uint16 and np.array_equal(png, depth_png_millimetres(depth))
    plys = sorted(p.name for p in (tmp_path / "raw" / "ply").iterdir())
    assert plys == ["000000.ply", "000002.ply"]
    cloud = plyfile.PlyData.read(str(tmp_path / "raw" / "ply" / "000000.ply"))
    first = np.load(tmp_path / "raw" / "npy" / "000000.npy")
    assert cloud["vertex"].count == int((first > 1e-3).sum())
    z = np.asarray(cloud["vertex"]["z"])
    assert np.allclose(np.sort(z), np.sort(FX * BASELINE / first[first > 1e-3]), rtol=1e-5)
    assert (tmp_path / "raw" / "depth_preview.mp4").stat().st_size > 0


def test_depth_without_a_calibration_is_refused_before_anything_is_written(shipped_bundle, scene, tmp_path):
    root, _, _ = scene
    result = invoke(shipped_bundle, "--video", root / "rectified", "--depth", "--out", tmp_path / "out")
    assert result.exit_code == 1 and "--calib" in result.output
    assert not (tmp_path / "out").exists()


def test_a_calibration_for_another_frame_size_is_refused_before_anything_is_written(shipped_bundle, scene, tmp_path):
    root, _, c = scene
    save_calibration(tmp_path / "other.yaml", dataclasses.replace(c, image_size=(2 * W, 2 * H)))
    result = invoke(shipped_bundle, "--video", root / "raw", "--calib", tmp_path / "other.yaml", "--out", tmp_path / "out")
    assert result.exit_code == 1 and "384x192 frames, these are 192x96" in result.output
    assert not (tmp_path / "out").exists()


def test_depth_and_point_cloud_helpers_never_give_infinity(tmp_path):
    disparity = np.array([[0.0, -1.0, np.nan, np.inf], [2.0, 4.0, 1e-4, 8.0]], np.float32)
    depth = depth_from_disparity(disparity, fx=100.0, baseline=0.5)
    np.testing.assert_array_equal(depth, np.array([[0, 0, 0, 0], [25, 12.5, 0, 6.25]], np.float32))
    colours = np.full((2, 4, 3), 200, np.uint8)
    points, rgb = point_cloud(disparity, fx=100.0, cx=1.5, cy=0.5, baseline=0.5, colours=colours)
    assert points.shape == (3, 3) and np.all(np.isfinite(points)) and rgb.shape == (3, 3)
    np.testing.assert_allclose(points[:, 2], [25, 12.5, 6.25])
    np.testing.assert_allclose(points[0, :2], [(0 - 1.5) * 25 / 100, (1 - 0.5) * 25 / 100])
    path = write_ply(tmp_path / "cloud.ply", points, rgb)
    read = plyfile.PlyData.read(str(path))["vertex"]
    assert read.count == 3 and list(read["red"]) == [200, 200, 200]
    assert [p.name for p in tmp_path.iterdir()] == ["cloud.ply"]  # no temporary left behind
