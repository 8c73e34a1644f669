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

from recsm_export.files.disparity_io import write_kitti_png
from recsm.data.synthetic import generate_clip
from recsm_export.cli.run import app
from recsm_export.runtime import StreamRunner
from recsm_export.stream.ros_images import ImageDecodeError, image_to_rgb

import rosbags  # noqa: E402,F401  (the ros extra: the README's test command installs it, so its absence is a failure)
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

    def write(self, path: Path, messages, storage: str = "sqlite3") -> Path:
        """messages: (topic, bag time ns, message) in time order; storage (ROS 2): sqlite3 or mcap."""
        from rosbags.rosbag2 import StoragePlugin

        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer = Writer1(path) if self.ros == 1 else Writer2(path, version=9, storage_plugin=plugin)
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
                 "--out-bag-format", "mcap", "--bag-depth", "16UC1", "--npy")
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
    depth = read_topic(out_bag, "/recsm/depth")
    assert depth[0][1].encoding == "16UC1"
    for index in (0, FRAMES - 1):  # the millimetres themselves, against the disparity they come from
        millimetres = np.frombuffer(depth[index][1].data.tobytes(), "<u2").reshape(H, W)
        disparity = np.load(tmp_path / "run" / "npy" / f"{index:06d}.npy")
        expected = np.where(disparity > 1e-3, np.rint(np.clip(FX * BASELINE / np.maximum(disparity, 1e-3) * 1000, 0, 65535)), 0)
        assert np.abs(millimetres.astype(np.int64) - expected.astype(np.int64)).max() <= 1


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

    import recsm_export.extras

    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(recsm_export.extras.importlib.util, "find_spec", lambda name, *a: None if name == "rosbags" else real_find_spec(name, *a))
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
                         RunOptions(out=out, write_npy=True), progress=interrupt_after_three)  # the bag's rig: the run takes it
    assert stopped.interrupted == signal.SIGINT and stopped.frames < FRAMES
    result = run(BUNDLE, "--bag", bags[2], "--out", out, "--npy", "--threads", "1", "--resume")
    assert result.exit_code == 0 and "resumed at frame" in result.output, result.output
    for folder in ("disp", "npy"):
        files = sorted((reference / folder).iterdir())
        assert [p.read_bytes() for p in files] == [(out / folder / p.name).read_bytes() for p in files]


def compressed_messages(builder: BagBuilder, clip, info: bool = True):
    """image_transport's layout: BASE/compressed images (PNG), CameraInfo beside BASE (/stereo/left/camera_info)."""
    for index in range(len(clip)):
        for side, name in enumerate(("left", "right")):
            ns = stamp_ns(index, side)
            bgr = cv2.cvtColor(raw_view(getattr(clip, name)[index], side), cv2.COLOR_RGB2BGR)
            data = np.frombuffer(cv2.imencode(".png", bgr)[1].tobytes(), np.uint8)
            yield f"/stereo/{name}/image_raw/compressed", ns, builder.types["sensor_msgs/msg/CompressedImage"](
                header=builder.header(ns, f"stereo_{name}"), format="png", data=data)
            if info:
                yield f"/stereo/{name}/camera_info", ns, builder.camera_info(ns, side)


@pytest.mark.parametrize("ros", [1, 2])
def test_compressed_topics_find_the_camera_info_where_image_transport_puts_it(clip, rectified_run, tmp_path, ros):
    builder = BagBuilder(ros)
    bag = builder.write(tmp_path / ("c.bag" if ros == 1 else "c_ros2"), compressed_messages(builder, clip))
    out_bag = tmp_path / ("out.bag" if ros == 1 else "out_ros2")
    result = run(BUNDLE, "--bag", bag, "--out", tmp_path / "run", "--npy", "--threads", "1", "--out-bag", out_bag)
    assert result.exit_code == 0, result.output
    disparities = np.stack([np.load(tmp_path / "run" / "npy" / f"{i:06d}.npy") for i in range(FRAMES)])
    assert np.abs(disparities - rectified_run).mean() < 0.5  # rectified by the CameraInfo it found
    message = read_topic(out_bag, "/recsm/disparity")[0][1]
    assert message.f == pytest.approx(FX) and getattr(message, "T", getattr(message, "t", None)) == pytest.approx(BASELINE)
    assert len(read_topic(out_bag, "/recsm/depth")) == FRAMES
    # Without CameraInfo the run says so, once, and the DisparityImage has no rig.
    bare = builder.write(tmp_path / ("n.bag" if ros == 1 else "n_ros2"), compressed_messages(builder, clip, info=False))
    result = run(BUNDLE, "--bag", bare, "--out", tmp_path / "bare", "--threads", "1")
    assert result.exit_code == 0 and result.output.count("has no CameraInfo in /stereo/left") == 1, result.output
    assert "no CameraInfo" in json.loads((tmp_path / "bare" / "stats.json").read_text())["notes"][0]


def test_images_recorded_twice_are_stepped_once_and_counted(clip, tmp_path):
    builder = BagBuilder(2)
    twice = [item for item in builder.stereo_messages(clip, info=False) for _ in range(2)]  # every message written twice
    bag = builder.write(tmp_path / "twice", twice)
    out_bag = tmp_path / "out_ros2"
    result = run(BUNDLE, "--bag", bag, "--out", tmp_path / "run", "--threads", "1", "--out-bag", out_bag)
    assert result.exit_code == 3, result.output
    assert len(list((tmp_path / "run" / "disp").iterdir())) == FRAMES
    assert [ns for ns, _, _ in read_topic(out_bag, "/recsm/disparity")] == [stamp_ns(i) for i in range(FRAMES)]
    problems = json.loads((tmp_path / "run" / "stats.json").read_text())["problems"]
    assert any(f"{FRAMES} left and {FRAMES} right image(s) repeated the stamp" in p for p in problems), problems


def test_an_uncalibrated_camera_info_runs_without_a_rig_and_calib_gives_it_one(clip, tmp_path):
    builder = BagBuilder(1)

    def zero_info(messages):
        for topic, ns, message in messages:
            if topic.endswith("camera_info"):  # what a driver publishes for an uncalibrated camera
                message = builder.types["sensor_msgs/msg/CameraInfo"](
                    header=message.header, height=H, width=W, distortion_model="", binning_x=0, binning_y=0, roi=message.roi,
                    D=np.zeros(0), K=np.zeros(9), R=np.zeros(9), P=np.zeros(12))
            yield topic, ns, message

    bag = builder.write(tmp_path / "zero.bag", zero_info(builder.stereo_messages(clip)))
    result = run(BUNDLE, "--bag", bag, "--out", tmp_path / "plain", "--threads", "1")
    assert result.exit_code == 0 and result.output.count("uncalibrated camera") == 1, result.output
    rig = tmp_path / "rig.json"
    rig.write_text(json.dumps({"fx": FX, "baseline": BASELINE}))
    result = run(BUNDLE, "--bag", bag, "--out", tmp_path / "calibrated", "--threads", "1", "--calib", rig, "--depth-npy")
    assert result.exit_code == 0, result.output
    assert len(list((tmp_path / "calibrated" / "depth_npy").iterdir())) == FRAMES


def test_outputs_that_collide_are_refused_before_the_first_frame(bags, tmp_path):
    for out, out_bag in ((tmp_path / "x", tmp_path / "x"), (tmp_path / "y", tmp_path / "y" / "inside.bag")):
        one_line_error(run(BUNDLE, "--bag", bags[1], "--out", out, "--out-bag", out_bag), "collide")
        assert not out.exists()


def test_a_second_run_on_the_same_out_bag_never_removes_the_first_runs_bag(bags, tmp_path):
    import subprocess

    target = tmp_path / "shared.bag"
    owner = subprocess.Popen(["sleep", "60"])  # a live run's temporary bag
    try:
        in_flight = tmp_path / f".shared.bag.{owner.pid}.partial"
        in_flight.write_bytes(b"the first run's frames")
        dead = tmp_path / ".shared.bag.999999999.partial"  # a killed run's leftover (no such process)
        dead.write_bytes(b"left behind")
        result = run(BUNDLE, "--bag", bags[1], "--out", tmp_path / "run", "--threads", "1", "--out-bag", target)
        assert result.exit_code == 0, result.output
        assert in_flight.read_bytes() == b"the first run's frames" and not dead.exists()
        assert len(read_topic(target, "/recsm/disparity")) == FRAMES
    finally:
        owner.kill()
        owner.wait()


@pytest.mark.slow
def test_min_confidence_in_the_output_bag_marks_disparity_depth_and_points(clip, bags, tiny_bundle, tmp_path):
    """Against the runner's own confidence: the DisparityImage is below min_disparity exactly where confidence < C,
    depth is NaN there, the PointCloud2 holds exactly the kept points with a depth, at their metres."""
    out_bag = tmp_path / "out.bag"
    reference = tmp_path / "reference"
    assert run(tiny_bundle.bundle, "--bag", bags[1], "--out", reference, "--threads", "1", "--npy", "--confidence").exit_code == 0
    confidences = [np.load(reference / "confidence" / f"{i:06d}.npy") for i in range(FRAMES)]
    disparities = [np.load(reference / "npy" / f"{i:06d}.npy") for i in range(FRAMES)]
    threshold = float(np.median(np.concatenate([c.ravel() for c in confidences])))
    result = run(tiny_bundle.bundle, "--bag", bags[1], "--out", tmp_path / "run", "--threads", "1", "--out-bag", out_bag,
                 "--min-confidence", threshold, "--cloud-every", "1")
    assert result.exit_code == 0, result.output
    shown, depth, clouds, confidence_topic = (read_topic(out_bag, f"/recsm/{t}") for t in ("disparity", "depth", "points", "confidence"))
    assert len(shown) == len(depth) == len(clouds) == len(confidence_topic) == FRAMES
    for i in range(FRAMES):
        dropped = confidences[i] < threshold
        message = shown[i][1]
        values = np.frombuffer(message.image.data.tobytes(), "<f4").reshape(H, W)
        assert np.array_equal(values < message.min_disparity, dropped)
        np.testing.assert_array_equal(values[~dropped], disparities[i][~dropped])
        image = confidence_topic[i][1]
        assert image.encoding == "32FC1" and image.header.stamp == message.header.stamp
        np.testing.assert_array_equal(np.frombuffer(image.data.tobytes(), "<f4").reshape(H, W), confidences[i])
        metres = np.frombuffer(depth[i][1].data.tobytes(), "<f4").reshape(H, W)
        assert np.isnan(metres[dropped]).all()
        expected = np.where(disparities[i] > 1e-3, FX * BASELINE / np.maximum(disparities[i], 1e-6), np.nan)
        np.testing.assert_allclose(metres[~dropped], np.where(np.isfinite(expected), expected, np.nan)[~dropped], rtol=1e-5)
        cloud = clouds[i][1]
        points = np.frombuffer(cloud.data.tobytes(), [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")])
        kept_with_depth = ~dropped & np.isfinite(expected)
        assert cloud.width == len(points) == int(kept_with_depth.sum())
        np.testing.assert_allclose(np.sort(points["z"]), np.sort(expected[kept_with_depth]), rtol=1e-4)


def test_mcap_input_gives_the_same_disparities_as_sqlite3_and_ros1(clip, bags, tmp_path):
    """The README's promise: the storage a bag was recorded in changes nothing."""
    builder = BagBuilder(2)
    mcap = builder.write(tmp_path / "stereo_mcap", builder.stereo_messages(clip), storage="mcap")
    assert list(mcap.glob("*.mcap"))
    outputs = {}
    for name, bag in (("mcap", mcap), ("sqlite3", bags[2]), ("ros1", bags[1])):
        result = run(BUNDLE, "--bag", bag, "--out", tmp_path / name, "--npy", "--threads", "1")
        assert result.exit_code == 0, result.output
        outputs[name] = [np.load(tmp_path / name / "npy" / f"{i:06d}.npy").tobytes() for i in range(FRAMES)]
    assert outputs["mcap"] == outputs["sqlite3"] == outputs["ros1"]


@pytest.mark.parametrize("option, value", [("--preview", None), ("--out-bag", "out.bag")])
def test_resume_refuses_what_cannot_be_continued_before_anything_is_written(bags, tmp_path, option, value):
    extra = [option] if value is None else [option, tmp_path / value]
    result = run(BUNDLE, "--bag", bags[1], "--out", tmp_path / "run", "--resume", *extra)
    assert result.exit_code == 1 and "cannot be continued" in result.output, result.output
    assert not (tmp_path / "run").exists() and not (tmp_path / "out.bag").exists()


def test_kill_9_while_writing_an_output_bag_leaves_nothing_at_its_path_and_a_rerun_writes_it_whole(clip, tmp_path):
    import signal
    import subprocess
    import time

    from .processes import cli_process

    builder = BagBuilder(1)
    long_clip = generate_clip(78, H, W, 60)
    bag = builder.write(tmp_path / "long.bag", builder.stereo_messages(long_clip, info=False))
    target = tmp_path / "results.bag"
    child = cli_process([BUNDLE, "--bag", bag, "--out", tmp_path / "run", "--threads", "1", "--out-bag", target],
                        stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while not (tmp_path / "run" / "disp").is_dir() or len(list((tmp_path / "run" / "disp").glob("*.png"))) < 5:
        assert child.poll() is None and time.time() < deadline, "the run ended before the kill"
        time.sleep(0.01)
    child.send_signal(signal.SIGKILL)
    child.wait()
    assert not target.exists()
    result = run(BUNDLE, "--bag", bag, "--out", tmp_path / "again", "--threads", "1", "--out-bag", target)
    assert result.exit_code == 0, result.output
    assert len(read_topic(target, "/recsm/disparity")) == 60
    assert not list(tmp_path.glob(".results.bag.*.partial"))  # the killed run's leftover is gone


def test_a_second_run_onto_an_out_bag_a_live_run_holds_is_refused_before_its_first_frame(bags, tmp_path):
    """Issue 56.13 (45.x rerun): while a live run writes shared.bag (its lock file holds its process id), a second run
    with the same --out-bag is refused in one line, nothing of its own written; a dead run's lock is taken over."""
    import subprocess

    target = tmp_path / "shared.bag"
    lock = tmp_path / ".shared.bag.lock"
    owner = subprocess.Popen(["sleep", "60"])  # the first run, still writing
    try:
        lock.write_text(str(owner.pid))
        result = run(BUNDLE, "--bag", bags[1], "--out", tmp_path / "second", "--threads", "1", "--out-bag", target)
        errors = [line for line in result.output.splitlines() if line.startswith("error:")]
        assert result.exit_code == 1 and len(errors) == 1 and "Traceback" not in result.output, result.output
        assert "held by another recsm-run writing --out-bag" in errors[0] and f"process {owner.pid}" in errors[0]
        assert not (tmp_path / "second").exists() and not target.exists() and lock.read_text() == str(owner.pid)
    finally:
        owner.kill()
        owner.wait()
    result = run(BUNDLE, "--bag", bags[1], "--out", tmp_path / "after", "--threads", "1", "--out-bag", target)
    assert result.exit_code == 0, result.output
    assert len(read_topic(target, "/recsm/disparity")) == FRAMES and not lock.exists()
