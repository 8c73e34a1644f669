"""recsm-run --bag / --out-bag: a generated clip written by the test as ROS 1 and ROS 2 bags (rosbags' own
writers) with the CameraInfo of a known rig and raw (distorted, unrectified) images; the run rectifies them
with that CameraInfo and matches the run on the rectified frames; the output bag reads back with rosbags and,
as MCAP, with the `mcap` library; bad bags are one-line errors or counted problems."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from recsm.data.disparity_io import write_kitti_png
from recsm.data.synthetic import generate_clip
from recsm_export.cli.run import app
from recsm_export.runtime import StreamRunner
from recsm_export.stream.ros_images import ImageDecodeError, image_to_rgb

rosbags = pytest.importorskip("rosbags")
from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

BUNDLE = Path(__file__).parent / "data" / "small-bundle"
H, W, FRAMES = 64, 128, 6
FX, CX, CY, BASELINE = 100.0, 63.5, 31.5, 0.1
# The raw cameras: their own intrinsics, mild barrel distortion, and a small rotation that rectification undoes.
# Their field of view is wider than the rectified one, so rectification finds every pixel in the raw image.
K_RAW = (np.array([[92.0, 0, 62.0], [0, 92.0, 33.0], [0, 0, 1]]), np.array([[90.0, 0, 65.0], [0, 90.0, 30.5], [0, 0, 1]]))
D_RAW = (np.array([-0.06, 0.01, 0.0005, -0.0003, 0.0]), np.array([-0.05, 0.008, -0.0004, 0.0002, 0.0]))
R_RECT = (cv2.Rodrigues(np.array([0.004, -0.01, 0.003]))[0], cv2.Rodrigues(np.array([0.004, -0.008, 0.002]))[0])
P_RECT = (np.array([[FX, 0, CX, 0], [0, FX, CY, 0], [0, 0, 1, 0]]), np.array([[FX, 0, CX, -FX * BASELINE], [0, FX, CY, 0], [0, 0, 1, 0]]))
STAMP0 = 1_700_000_000  # s

cli = CliRunner()


def run(*args):
    return cli.invoke(app, [str(a) for a in args])


def raw_view(rectified: np.ndarray, side: int) -> np.ndarray:
    """What the distorted, unrectified camera saw: each raw pixel's place in the rectified image, sampled there."""
    pixels = np.stack(np.meshgrid(np.arange(W), np.arange(H)), -1).reshape(-1, 1, 2).astype(np.float64)
    where = cv2.undistortPoints(pixels, K_RAW[side], D_RAW[side], R=R_RECT[side], P=P_RECT[side]).reshape(H, W, 2)
    return cv2.remap(rectified, where[..., 0].astype(np.float32), where[..., 1].astype(np.float32), cv2.INTER_CUBIC,
                     borderMode=cv2.BORDER_REFLECT)


def stamp_ns(index: int, side: int = 0) -> int:
    return STAMP0 * 10**9 + index * 100_000_000 + side * 1_000_000  # 10 fps; the right view 1 ms late


class BagBuilder:
    """Writes stereo bags with rosbags' writers, ROS 1 or ROS 2, as a recorder would."""

    def __init__(self, ros: int):
        self.ros = ros
        self.store = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
        self.types = self.store.types

    def header(self, ns: int, frame_id: str):
        time = self.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        extra = {"seq": 0} if self.ros == 1 else {}
        return self.types["std_msgs/msg/Header"](stamp=time, frame_id=frame_id, **extra)

    def image(self, ns: int, frame_id: str, rgb: np.ndarray, encoding: str):
        pixels = {"rgb8": rgb, "bgr8": rgb[..., ::-1], "mono8": rgb[..., :1]}.get(encoding, rgb)
        pixels = np.ascontiguousarray(pixels)
        return self.types["sensor_msgs/msg/Image"](
            header=self.header(ns, frame_id), height=pixels.shape[0], width=pixels.shape[1], encoding=encoding,
            is_bigendian=0, step=pixels.shape[1] * pixels.shape[2], data=pixels.reshape(-1).view(np.uint8))

    def camera_info(self, ns: int, side: int):
        names = ("D", "K", "R", "P") if self.ros == 1 else ("d", "k", "r", "p")
        values = (D_RAW[side], K_RAW[side].ravel(), R_RECT[side].ravel(), P_RECT[side].ravel())
        roi = self.types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        return self.types["sensor_msgs/msg/CameraInfo"](
            header=self.header(ns, "cam"), height=H, width=W, distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi,
            **{name: np.asarray(v, np.float64) for name, v in zip(names, values)})

    def write(self, path: Path, messages) -> Path:
        """messages: (topic, bag time ns, message) in time order."""
        writer = Writer1(path) if self.ros == 1 else Writer2(path, version=9)
        writer.open()
        connections = {}
        for topic, ns, message in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, message.__msgtype__, typestore=self.store)
            serialize = self.store.serialize_ros1 if self.ros == 1 else self.store.serialize_cdr
            writer.write(connections[topic], ns, serialize(message, message.__msgtype__))
        writer.close()
        return path

    def stereo_messages(self, clip, *, info=True, encodings=("rgb8", "bgr8"), right_size=None, skip_right=()):
        for index in range(len(clip)):
            for side, name in enumerate(("left", "right")):
                if side == 1 and index in skip_right:
                    continue
                ns = stamp_ns(index, side)
                rgb = raw_view(getattr(clip, name)[index], side)
                if side == 1 and right_size is not None:
                    rgb = cv2.resize(rgb, right_size)
                yield f"/stereo/{name}/image_raw", ns, self.image(ns, f"stereo_{name}", rgb, encodings[side])
                if info:
                    yield f"/stereo/{name}/camera_info", ns, self.camera_info(ns, side)
            yield "/imu", stamp_ns(index) + 5, self.types["std_msgs/msg/String"](data="not an image")


@pytest.fixture(scope="module")
def clip():
    return generate_clip(77, H, W, FRAMES)


@pytest.fixture(scope="module")
def bags(clip, tmp_path_factory):
    root = tmp_path_factory.mktemp("bags")
    return {ros: BagBuilder(ros).write(root / ("stereo.bag" if ros == 1 else "stereo_ros2"), BagBuilder(ros).stereo_messages(clip))
            for ros in (1, 2)}


@pytest.fixture(scope="module")
def rectified_run(clip):
    """The bundle on the rectified frames themselves: what the bag run must reproduce."""
    runner = StreamRunner.open(BUNDLE, threads=1)
    return np.stack([runner.step(left, right) for left, right in zip(clip.left, clip.right)])


def read_topic(bag: Path, topic: str):
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        wanted = [c for c in reader.connections if c.topic == topic]
        return [(ns, reader.deserialize(raw, c.msgtype), c.msgtype) for c, ns, raw in reader.messages(connections=wanted)]


@pytest.mark.parametrize("ros", [1, 2])
def test_a_raw_bag_with_camera_info_gives_the_rectified_run_and_a_bag_of_disparity_images(clip, bags, rectified_run, tmp_path,
                                                                                           ros):
    out_bag = tmp_path / ("out.bag" if ros == 1 else "out_ros2")
    gt = tmp_path / "gt"
    gt.mkdir()
    for index, disparity in enumerate(clip.disparity):
        write_kitti_png(gt / f"{index:06d}.png", disparity)
    result = run(BUNDLE, "--bag", bags[ros], "--out", tmp_path / "run", "--npy", "--threads", "1", "--out-bag", out_bag,
                 "--cloud-every", "3", "--gt", gt, "--preview")
    assert result.exit_code == 0, result.output
    assert (tmp_path / "run" / "preview.mp4").is_file()
    disparities = np.stack([np.load(tmp_path / "run" / "npy" / f"{i:06d}.npy") for i in range(FRAMES)])
    assert np.abs(disparities - rectified_run).mean() < 0.5
    stats = json.loads((tmp_path / "run" / "stats.json").read_text())
    assert stats["frames"] == FRAMES and stats["problems"] == [] and stats["source"].startswith(f"ROS {ros} bag")
    assert stats["metrics"]["frames_scored"] == FRAMES  # --gt pairs ground truth with the bag's frames by number

    shown = read_topic(out_bag, "/recsm/disparity")
    assert len(shown) == FRAMES
    for index, (ns, message, msgtype) in enumerate(shown):
        assert msgtype == "stereo_msgs/msg/DisparityImage" and ns == stamp_ns(index)
        assert (message.header.stamp.sec, message.header.stamp.nanosec) == divmod(stamp_ns(index), 10**9)
        assert message.header.frame_id == "stereo_left"
        assert message.f == pytest.approx(FX) and getattr(message, "T", getattr(message, "t", None)) == pytest.approx(BASELINE)
        image = message.image
        assert (image.encoding, image.height, image.width, image.step) == ("32FC1", H, W, 4 * W)
        np.testing.assert_array_equal(np.frombuffer(image.data.tobytes(), "<f4").reshape(H, W), disparities[index])
    depth = read_topic(out_bag, "/recsm/depth")
    assert len(depth) == FRAMES and depth[0][1].encoding == "32FC1"
    metres = np.frombuffer(depth[0][1].data.tobytes(), "<f4").reshape(H, W)
    valid = disparities[0] > 0.01
    np.testing.assert_allclose(metres[valid], FX * BASELINE / disparities[0][valid], rtol=1e-5)
    clouds = read_topic(out_bag, "/recsm/points")
    assert [ns for ns, _, _ in clouds] == [stamp_ns(0), stamp_ns(3)]
    assert [f.name for f in clouds[0][1].fields] == ["x", "y", "z", "rgb"] and clouds[0][1].width > 0


def test_mcap_output_reads_with_the_mcap_library(bags, tmp_path):
    from mcap.reader import make_reader

    out_bag = tmp_path / "out_mcap"
    result = run(BUNDLE, "--bag", bags[2], "--out", tmp_path / "run", "--threads", "1", "--out-bag", out_bag,
                 "--out-bag-format", "mcap", "--bag-depth", "16UC1")
    assert result.exit_code == 0, result.output
    (mcap_file,) = out_bag.glob("*.mcap")
    with open(mcap_file, "rb") as stream:
        messages = list(make_reader(stream).iter_messages())
    by_topic = {}
    for schema, channel, message in messages:
        by_topic.setdefault(channel.topic, []).append((schema.name, message.log_time))
    assert [name for name, _ in by_topic["/recsm/disparity"]] == ["stereo_msgs/msg/DisparityImage"] * FRAMES
    assert [t for _, t in by_topic["/recsm/disparity"]] == [stamp_ns(i) for i in range(FRAMES)]
    assert len(by_topic["/recsm/depth"]) == FRAMES
    assert read_topic(out_bag, "/recsm/depth")[0][1].encoding == "16UC1"


def test_list_topics_names_the_stereo_pair(bags):
    result = run(BUNDLE, "--bag", bags[1], "--list-topics")
    assert result.exit_code == 0, result.output
    assert "/stereo/left/image_raw" in result.output and "sensor_msgs/msg/CameraInfo" in result.output
    assert "stereo pairs: /stereo/left/image_raw / /stereo/right/image_raw" in result.output


def one_line_error(result, *fragments):
    assert result.exit_code == 1, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), result.output
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def test_bad_bags_are_one_line_errors_that_write_nothing(clip, bags, tmp_path):
    builder = BagBuilder(1)
    out = tmp_path / "run"
    one_line_error(run(BUNDLE, "--bag", bags[1], "--left-topic", "/nope", "--out", out), "--left-topic /nope is not in the bag")
    one_line_error(run(BUNDLE, "--bag", bags[1], "--left-topic", "/imu", "--right-topic", "/stereo/right/image_raw", "--out", out),
                   "/imu is a std_msgs/msg/String, not an image")
    sizes = builder.write(tmp_path / "sizes.bag", builder.stereo_messages(clip, right_size=(64, 32)))
    one_line_error(run(BUNDLE, "--bag", sizes, "--out", out), "sizes must match")
    odd = builder.write(tmp_path / "odd.bag", builder.stereo_messages(clip, encodings=("yuv422", "rgb8")))
    one_line_error(run(BUNDLE, "--bag", odd, "--out", out), "encoding 'yuv422'")
    no_info = builder.write(tmp_path / "noinfo.bag", builder.stereo_messages(clip, info=False))
    one_line_error(run(BUNDLE, "--bag", no_info, "--out", out, "--out-bag", tmp_path / "o.bag", "--bag-depth", "16UC1"),
                   "no CameraInfo")
    one_line_error(run(BUNDLE, "--bag", no_info, "--out", out, "--depth"), "--calib")
    (tmp_path / "taken.bag").write_text("mine")
    one_line_error(run(BUNDLE, "--bag", bags[1], "--out", out, "--out-bag", tmp_path / "taken.bag"), "exists")
    assert (tmp_path / "taken.bag").read_text() == "mine"
    one_line_error(run(BUNDLE, "--bag", tmp_path / "missing.bag", "--out", out), "no such bag")
    assert not out.exists()


def test_a_frame_without_a_partner_is_a_counted_problem(clip, tmp_path):
    builder = BagBuilder(2)
    bag = builder.write(tmp_path / "gap", builder.stereo_messages(clip, info=False, skip_right=(2,)))
    result = run(BUNDLE, "--bag", bag, "--out", tmp_path / "run", "--threads", "1")
    assert result.exit_code == 3, result.output
    assert "1 left and 0 right image(s) had no partner" in result.output
    assert len(list((tmp_path / "run" / "disp").iterdir())) == FRAMES - 1


def test_image_encodings_decode_to_rgb():
    rgb = np.random.default_rng(0).integers(0, 256, (4, 6, 3), np.uint8)
    padded = np.zeros((4, 20), np.uint8)  # rows padded beyond width * 3: `step` is honoured
    padded[:, :18] = rgb[..., ::-1].reshape(4, 18)
    np.testing.assert_array_equal(image_to_rgb(4, 6, "bgr8", 20, padded.tobytes()), rgb)
    grey = rgb[..., 0]
    np.testing.assert_array_equal(image_to_rgb(4, 6, "mono8", 6, grey.tobytes()), np.repeat(grey[..., None], 3, 2))
    big = (grey.astype(np.uint16) << 8).astype(">u2").tobytes()
    np.testing.assert_array_equal(image_to_rgb(4, 6, "mono16", 12, big, is_bigendian=True)[..., 0], grey)
    bayer = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    assert image_to_rgb(4, 6, "bayer_rggb8", 6, bayer.tobytes()).shape == (4, 6, 3)
    with pytest.raises(ImageDecodeError, match="needs 4 rows"):
        image_to_rgb(4, 6, "rgb8", 18, rgb.tobytes()[:-1])


def test_without_rosbags_a_bag_names_the_ros_extra(bags, tmp_path, monkeypatch):
    import importlib.util

    import recsm.extras

    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(recsm.extras.importlib.util, "find_spec", lambda name, *a: None if name == "rosbags" else real_find_spec(name, *a))
    one_line_error(run(BUNDLE, "--bag", bags[1], "--out", tmp_path / "out"),
                   "needs the 'ros' extra (rosbags not installed): pip install 'recsm-deploy[ros]'")
    assert not (tmp_path / "out").exists()


def test_an_interrupted_bag_run_resumes_to_the_same_files(bags, tmp_path):
    import os
    import signal

    from recsm_export.stream.job import RunOptions, run_stream
    from recsm_export.stream.ros_bag import RosBag

    reference = tmp_path / "reference"
    assert run(BUNDLE, "--bag", bags[2], "--out", reference, "--npy", "--threads", "1").exit_code == 0
    out = tmp_path / "out"

    def interrupt_after_three(frames, fps):
        if frames == 3:
            os.kill(os.getpid(), signal.SIGINT)  # what Ctrl-C does: the run stops after the frame in flight

    source = RosBag(bags[2])
    stopped = run_stream(StreamRunner.open(BUNDLE, threads=1), source,
                         RunOptions(out=out, write_npy=True, calibration=source.calibration), progress=interrupt_after_three)
    assert stopped.interrupted == signal.SIGINT and stopped.frames < FRAMES
    result = run(BUNDLE, "--bag", bags[2], "--out", out, "--npy", "--threads", "1", "--resume")
    assert result.exit_code == 0 and "resumed at frame" in result.output, result.output
    for folder in ("disp", "npy"):
        files = sorted((reference / folder).iterdir())
        assert [p.read_bytes() for p in files] == [(out / folder / p.name).read_bytes() for p in files]
