"""The training data with real image statistics: texture bank hygiene, the flying-objects
generator's exact ground truth, camera effects, the Aloe clip protocol and the training mix."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from recsm.data import flying, texture_bank
from recsm.data.aloe import CLIP_FRAMES, CLIP_HEIGHT, CLIP_WIDTH, aloe_clip, find_aloe, video_from_pair
from recsm.data.dead_leaves import dead_leaves_texture
from recsm.data.sensor_effects import MATCHED_RIG, CameraSettings, ViewSensor, capture, draw_rig
from recsm.data.flying import FlyingSettings, generate_flying_clip
from recsm.data.texture_bank import EvaluationViewError, TextureBank, build_texture_bank, check_not_evaluation_view
from recsm.training.synthetic_source import DataMix, SyntheticSource

ALOE_FOLDERS = [Path(__file__).resolve().parents[2] / "shared" / "data" / "aloe", Path("/usr/share/doc/opencv-doc/examples/data")]


def _aloe_folder():
    for folder in ALOE_FOLDERS:
        if (folder / "aloeL.jpg").is_file():
            return folder
    return None


def _photo(rng, h, w):
    """A photograph-like image: smooth colour blobs plus fine grain (made here, not downloaded)."""
    coarse = cv2.resize(rng.uniform(0, 255, (h // 16, w // 16, 3)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    fine = rng.normal(0, 25, (h, w, 3)).astype(np.float32)
    return np.clip(coarse + fine, 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def small_bank(tmp_path_factory):
    folder = tmp_path_factory.mktemp("photos")
    rng = np.random.default_rng(0)
    for index in range(4):
        cv2.imwrite(str(folder / f"photo{index}.png"), _photo(rng, 200, 260))
    out = tmp_path_factory.mktemp("bank") / "bank"
    report = build_texture_bank(out, [folder])
    assert len(report.entries) == 4
    return TextureBank.load(out)


# --- texture bank ------------------------------------------------------------------------------

@pytest.mark.skipif(_aloe_folder() is None, reason="the Aloe files are not on this machine")
def test_bank_refuses_the_aloe_views_by_content_hash(tmp_path):
    folder = _aloe_folder()
    for name in ("aloeL.jpg", "aloeR.jpg", "aloeGT.png"):
        with pytest.raises(EvaluationViewError, match="Aloe"):
            check_not_evaluation_view(folder / name)
        # Renamed and re-encoded at another size: the file hash differs, the picture is still caught.
        image = cv2.imread(str(folder / name), cv2.IMREAD_UNCHANGED)
        copy = tmp_path / f"holiday_{name}.png"
        cv2.imwrite(str(copy), cv2.resize(image, (image.shape[1] // 3, image.shape[0] // 3), interpolation=cv2.INTER_AREA))
        with pytest.raises(EvaluationViewError, match="looks like"):
            check_not_evaluation_view(copy)
    with pytest.raises(ValueError, match="no usable photograph"):
        build_texture_bank(tmp_path / "bank", [tmp_path])  # only the copies: every one refused
    assert not (tmp_path / "bank").exists()


def test_bank_refuses_a_listed_evaluation_view_and_its_copies(tmp_path, monkeypatch):
    rng = np.random.default_rng(3)
    view, other = _photo(rng, 240, 320), _photo(rng, 240, 320)
    cv2.imwrite(str(tmp_path / "view.png"), view)
    listed = texture_bank.EvaluationView("a test pair's left view", texture_bank.file_sha256(tmp_path / "view.png"),
                                         texture_bank.difference_hash(view))
    monkeypatch.setattr(texture_bank, "EVALUATION_VIEWS", (listed,))
    sources = tmp_path / "sources"
    sources.mkdir()
    cv2.imwrite(str(sources / "same.png"), view)
    cv2.imwrite(str(sources / "smaller.jpg"), cv2.resize(view, (160, 120), interpolation=cv2.INTER_AREA), [cv2.IMWRITE_JPEG_QUALITY, 80])
    cv2.imwrite(str(sources / "other.png"), other)
    cv2.imwrite(str(sources / "left03.png"), other[::-1])  # named as one view of a pair
    report = build_texture_bank(tmp_path / "bank", [sources])
    assert [Path(e.source).name for e in report.entries] == ["other.png"]
    refused = {Path(s).name: why for s, why in report.refused}
    assert "same file" in refused["same.png"] or "looks like" in refused["same.png"]
    assert "looks like the evaluation view a test pair's left view" in refused["smaller.jpg"]
    assert "stereo pair" in refused["left03.png"]
    assert len(TextureBank.load(tmp_path / "bank")) == 1


def test_shipped_list_names_the_packaged_stereo_pairs():
    names = " ".join(v.name for v in texture_bank.EVALUATION_VIEWS)
    for expected in ("Aloe, left", "Aloe, right", "Motorcycle, left", "Motorcycle, right"):
        assert expected in names


def test_bank_never_deletes_a_folder_it_did_not_make(tmp_path, small_bank):
    target = tmp_path / "thesis"
    target.mkdir()
    (target / "thesis.tex").write_text("x")
    sources = tmp_path / "src"
    sources.mkdir()
    cv2.imwrite(str(sources / "p.png"), _photo(np.random.default_rng(1), 200, 200))
    with pytest.raises(FileExistsError, match="not a texture bank"):
        build_texture_bank(target, [sources])
    assert (target / "thesis.tex").read_text() == "x"


def test_a_bank_built_beside_another_holds_none_of_its_photographs(tmp_path):
    """The held-out-texture dev bank: a photograph of the training bank stays out, even re-encoded and resized."""
    rng = np.random.default_rng(5)
    photos = [_photo(rng, 220, 300) for _ in range(4)]
    training_sources, all_sources = tmp_path / "train-src", tmp_path / "all-src"
    training_sources.mkdir()
    all_sources.mkdir()
    for index, photo in enumerate(photos):
        cv2.imwrite(str(all_sources / f"p{index}.png"), photo)
    for index in (0, 1):
        cv2.imwrite(str(training_sources / f"p{index}.png"), photos[index])
    cv2.imwrite(str(all_sources / "p1-smaller.jpg"), cv2.resize(photos[1], (240, 176), interpolation=cv2.INTER_AREA))
    build_texture_bank(tmp_path / "train", [training_sources])

    report = build_texture_bank(tmp_path / "dev", [all_sources], exclude_banks=[tmp_path / "train"])

    assert sorted(Path(e.source).name for e in report.entries) == ["p2.png", "p3.png"]
    refused = {Path(source).name: why for source, why in report.refused}
    assert set(refused) == {"p0.png", "p1.png", "p1-smaller.jpg"}
    assert all("excluded bank" in why for why in refused.values())
    with pytest.raises(FileNotFoundError, match="not a texture bank"):
        build_texture_bank(tmp_path / "other", [all_sources], exclude_banks=[all_sources])
    with pytest.raises(ValueError, match=r"that the excluded banks do not hold \(2 are theirs\)"):
        build_texture_bank(tmp_path / "nothing-new", [training_sources], exclude_banks=[tmp_path / "train"])
    with pytest.raises(ValueError, match="its own photographs"):
        build_texture_bank(tmp_path / "train", [all_sources], exclude_banks=[tmp_path / "train"])
    assert len(TextureBank.load(tmp_path / "train")) == 2  # untouched


def test_textures_cli_builds_a_bank_and_names_bad_input(tmp_path):
    from typer.testing import CliRunner

    from recsm.cli.textures import app

    sources = tmp_path / "src"
    sources.mkdir()
    rng = np.random.default_rng(6)
    for index in range(3):
        cv2.imwrite(str(sources / f"p{index}.png"), _photo(rng, 200, 260))
    cv2.imwrite(str(sources / "flat.png"), np.full((200, 260, 3), 128, np.uint8))
    result = CliRunner().invoke(app, [str(tmp_path / "bank"), "--source", str(sources)])
    assert result.exit_code == 0, result.output
    assert "3 photographs" in result.output and "1 too smooth" in result.output
    assert len(TextureBank.load(tmp_path / "bank")) == 3

    missing = CliRunner().invoke(app, [str(tmp_path / "bank2"), "--source", str(tmp_path / "nowhere")])
    assert missing.exit_code == 1 and "texture source not found" in missing.output
    assert not (tmp_path / "bank2").exists()


# --- flying-objects generator ------------------------------------------------------------------

def _warp_error(left, right, disparity, valid):
    h, w = disparity.shape
    x = np.arange(w)[None, :] - disparity
    x0 = np.floor(x).astype(int)
    frac = (x - x0)[..., None]
    inner = valid & (x0 >= 0) & (x0 + 1 < w)
    rows = np.arange(h)[:, None].repeat(w, 1)
    sampled = right[rows, x0.clip(0, w - 1)] * (1 - frac) + right[rows, (x0 + 1).clip(0, w - 1)] * frac
    return np.abs(left.astype(float) - sampled).mean(-1), inner, rows, x0


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_flying_disparity_is_exact_where_visible(seed, small_bank):
    clip = generate_flying_clip(seed, 96, 192, 3, small_bank)
    for left, right, disparity, valid in zip(clip.left, clip.right, clip.disparity, clip.valid):
        error, inner, rows, x0 = _warp_error(left, right, disparity, valid)
        assert inner.mean() > 0.5
        # Only bilinear resampling of the right view remains (no camera effect is applied here).
        assert np.median(error[inner]) < 2.0
        wrong = right[rows, (x0 - 4).clip(0, right.shape[1] - 1)]
        assert np.abs(left.astype(float) - wrong).mean(-1)[inner].mean() > 2 * error[inner].mean()


def test_flying_clips_are_reproducible_move_and_have_occlusions(small_bank):
    a = generate_flying_clip(5, 64, 128, 4, small_bank)
    b = generate_flying_clip(5, 64, 128, 4, small_bank)
    for name in ("left", "right", "disparity", "valid"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    moving = generate_flying_clip(8, 96, 192, 4, small_bank, FlyingSettings(static_probability=0.0))
    assert np.abs(np.diff(moving.disparity, axis=0)).max() > 1.0
    assert np.abs(np.diff(moving.left.astype(int), axis=0)).mean() > 1.0
    assert 0.4 < moving.valid.mean() < 0.995  # occluded and out-of-view pixels are invalid
    # A wide disparity range, as real scenes have (FlyingThings-like, not a road's few pixels).
    assert moving.disparity.max() > 0.1 * 192


def test_static_clips_keep_every_frame(small_bank):
    still = generate_flying_clip(9, 64, 128, 3, small_bank, FlyingSettings(static_probability=1.0))
    assert still.meta["static"]
    for frame in range(1, 3):
        np.testing.assert_array_equal(still.left[frame], still.left[0])
        np.testing.assert_array_equal(still.disparity[frame], still.disparity[0])


def test_default_flying_clips_are_drawn_as_before_dead_leaves_existed():
    # Figures from the generator before data/dead_leaves.py (92d558d): the dev clips every earlier decision used.
    clip = generate_flying_clip(5, 48, 96, 3, None)
    assert clip.meta["objects"] == 17
    np.testing.assert_allclose(clip.disparity.astype(np.float64).sum(), 208742.8778128624, rtol=1e-6)
    np.testing.assert_allclose(clip.left.astype(np.float64).mean(), 141.4354263117284, rtol=1e-6)


def test_dead_leaves_paint_every_surface_with_edges_at_every_scale(monkeypatch):
    texture = dead_leaves_texture(np.random.default_rng(3), 240, 320)
    assert texture.shape == (240, 320, 3) and texture.dtype == np.float32 and 0 <= texture.min() and texture.max() <= 255
    np.testing.assert_array_equal(texture, dead_leaves_texture(np.random.default_rng(3), 240, 320))
    # Scale statistics of the model: edges remain at every scale, as a photograph's do.
    grey = texture.mean(axis=2)
    for factor in (1, 2, 4, 8):
        small = cv2.resize(grey, (320 // factor, 240 // factor), interpolation=cv2.INTER_AREA)
        assert np.abs(np.diff(small, axis=1)).mean() > 5.0, factor
    # With probability 1 every surface, the background planes included, is painted with them
    painted = []
    monkeypatch.setattr(flying, "dead_leaves_texture", lambda rng, h, w: painted.append((h, w)) or dead_leaves_texture(rng, h, w))
    clip = generate_flying_clip(5, 64, 128, 2, None, FlyingSettings(dead_leaves_probability=1.0))
    assert len(painted) == clip.meta["objects"] and clip.left.shape == (2, 64, 128, 3)
    with pytest.raises(ValueError, match="positive"):
        dead_leaves_texture(np.random.default_rng(0), 0, 10)


def test_flying_generator_refuses_tiny_sizes(small_bank):
    with pytest.raises(ValueError, match="at least 16x16"):
        generate_flying_clip(1, 8, 128, 2, small_bank)


# --- camera effects ----------------------------------------------------------------------------

def test_camera_effects_off_are_the_identity_and_on_differ_per_view():
    rng = np.random.default_rng(0)
    image = _photo(rng, 64, 96)
    plain = ViewSensor(gain=np.ones(3, np.float32), gamma=1.0, blur_sigma=0.0, vignetting=0.0, vignette_centre=(0.5, 0.5),
                       read_noise=0.0, shot_noise=0.0, jpeg_quality=None)
    np.testing.assert_array_equal(capture(image, plain, rng), image)
    left_sensor, right_sensor = draw_rig(np.random.default_rng(1), CameraSettings(jpeg_probability=1.0))
    assert left_sensor.jpeg_quality == right_sensor.jpeg_quality  # one rig, one codec setting
    assert not np.allclose(left_sensor.gain, right_sensor.gain)
    left, right = capture(image, left_sensor, rng), capture(image, right_sensor, rng)
    assert left.shape == image.shape and left.dtype == np.uint8
    assert np.abs(left.astype(int) - right.astype(int)).mean() > 1.0


def test_the_training_rig_is_drawn_as_before_the_matched_rig_existed():
    left, right = draw_rig(np.random.default_rng(1))  # figures from 92d558d, before CameraSettings.matched
    np.testing.assert_allclose(left.gain, [0.98836344, 0.8944031, 0.9108538], rtol=1e-6)
    np.testing.assert_allclose([left.gamma, right.gamma, right.blur_sigma, right.vignetting, right.read_noise],
                               [1.1724661672191987, 0.8915548583042674, 0.9753282053670473, 0.09814306529511396, 3.38497158099136])


def test_a_matched_rig_records_both_views_alike_but_for_its_tolerances_and_noise():
    image = _photo(np.random.default_rng(0), 64, 96)
    matched_gap, training_gap = [], []
    for seed in range(20):
        left, right = draw_rig(np.random.default_rng(seed), MATCHED_RIG)
        assert abs(left.gamma / right.gamma - 1) <= 0.041 and abs(left.vignetting - right.vignetting) <= 0.2 * max(left.vignetting, 1e-9)
        assert abs(left.blur_sigma - right.blur_sigma) <= 0.2 * max(left.blur_sigma, 1e-9)  # one focus setting
        assert max(abs(a - b) for a, b in zip(left.vignette_centre, right.vignette_centre)) <= 0.04
        assert np.all(np.abs(left.gain / right.gain - 1) < 0.11) and left.jpeg_quality == right.jpeg_quality
        rng = np.random.default_rng(seed)
        matched_gap.append(np.abs(capture(image, left, rng).astype(int) - capture(image, right, rng).astype(int)).mean())
        left, right = draw_rig(np.random.default_rng(seed))
        training_gap.append(np.abs(capture(image, left, rng).astype(int) - capture(image, right, rng).astype(int)).mean())
    assert np.median(matched_gap) < 0.5 * np.median(training_gap)


# --- Aloe clip protocol ------------------------------------------------------------------------

def test_aloe_protocol_sizes_and_disparity_scale():
    rng = np.random.default_rng(0)
    left = _photo(rng, 1110, 1282)
    gt = np.full((1110, 1282), 100.0, np.float32)
    gt[:40] = 0  # unknown at the top
    clip = video_from_pair(left, left.copy(), gt)
    assert clip.left.shape == (CLIP_FRAMES, CLIP_HEIGHT, CLIP_WIDTH, 3) == (30, 384, 512, 3)
    assert clip.disparity.shape == (30, 384, 512)
    np.testing.assert_array_equal(clip.valid, clip.disparity > 0)
    # Pan frames: halved ground truth; frame 0 is the top-left window of the halved pair.
    assert np.allclose(clip.disparity[0][clip.valid[0]], 50.0)
    assert not clip.valid[0][:20].any() and clip.valid[14].all()
    half = cv2.resize(left, (641, 555), interpolation=cv2.INTER_AREA)
    np.testing.assert_array_equal(clip.left[0], half[:384, :512])
    np.testing.assert_array_equal(clip.left[14], half[86 : 86 + 384, 129:])  # x0 = 14 * 129 / 14, y0 = round(14 * 171 / 28) = 86
    # Zoom frames: multiplied by 512 / cw, cw = round(512 / s).
    for frame in (15, 29):
        s = 1 + 0.15 * (frame - 14) / 15
        assert np.allclose(clip.disparity[frame], 50.0 * 512 / round(512 / s))


@pytest.mark.skipif(_aloe_folder() is None, reason="the Aloe files are not on this machine")
def test_aloe_clip_from_the_real_files():
    clip = aloe_clip(_aloe_folder())
    assert clip.left.shape == (30, 384, 512, 3)
    assert 0.8 < clip.valid.mean() < 1.0
    assert 20 < np.median(clip.disparity[0][clip.valid[0]]) < 60  # the pair's median 59 px at full size, halved


def test_missing_aloe_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="aloeL.jpg"):
        find_aloe(tmp_path)


# --- the training mix --------------------------------------------------------------------------

def test_training_pool_mixes_generators_with_camera_effects_and_still_sequences(tmp_path, small_bank):
    bank_folder = tmp_path / "bank"
    sources = tmp_path / "src"
    sources.mkdir()
    rng = np.random.default_rng(2)
    for index in range(2):
        cv2.imwrite(str(sources / f"p{index}.png"), _photo(rng, 200, 200))
    build_texture_bank(bank_folder, [sources])
    mix = DataMix(flying_fraction=0.5, texture_bank=str(bank_folder), camera_effects=True, static_probability=1.0)
    source = SyntheticSource(4, 64, 128, 4, tmp_path / "cache", workers=1, mix=mix)
    cached = sorted(p.name.split("_")[0] for p in (tmp_path / "cache").glob("*.npz"))
    assert cached.count("clip") == 2 and sum(name.startswith("flying") for name in cached) == 2
    batch = source.sample(np.random.default_rng(0), 2, (32, 64), 3)
    # Still sequences: one frame repeated, the ground truth identical, the sensor noise not.
    np.testing.assert_array_equal(batch.disparity[0], batch.disparity[2])
    assert not np.array_equal(batch.left[0].numpy(), batch.left[2].numpy())
    # A pixel whose match lies left of the crop is not supervised.
    x = np.arange(64)[None, None, None, :]
    assert not (batch.valid.numpy() & (x - batch.disparity.numpy() < 0)).any()
    with pytest.raises(ValueError, match="texture bank"):
        DataMix(flying_fraction=0.5)


def test_scikit_image_motorcycle_views_are_refused_by_hash():
    import skimage  # the textures extra, installed by the test command
    data = Path(skimage.__file__).parent / "data"
    for name in ("motorcycle_left.png", "motorcycle_right.png"):
        if not (data / name).is_file():
            pytest.skip(f"this scikit-image has no {name}")
        with pytest.raises(EvaluationViewError, match="Motorcycle.*same file"):
            check_not_evaluation_view(data / name)
