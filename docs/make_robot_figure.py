"""Makes docs/on-a-robot.png, the README's "On a robot" picture: one frame of a ROS 2 bag, the DisparityImage and
the PointCloud2 that `recsm-run --bag ... --out-bag ...` wrote for it, as read back from the output bag.

The bag is the sample clip (artifacts/sample/stereo.mkv) recorded as `sensor_msgs/Image` topics with the
CameraInfo of a rectified KITTI-like rig (fx 300 px, baseline 0.54 m: the clip is generated, so the rig is
assumed). Needs the `ros` extra and a bundle (the README's main command writes one):

    python docs/make_robot_figure.py bundle
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

ROOT = Path(__file__).resolve().parents[1]
FX, BASELINE, FRAMES, SHOWN = 300.0, 0.54, 12, 11


def write_bag(video: Path, path: Path) -> None:
    store = get_typestore(Stores.ROS2_HUMBLE)
    types = store.types
    capture = cv2.VideoCapture(str(video))
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    connections = {}
    for index in range(FRAMES):
        ok, frame = capture.read()
        if not ok:
            break
        half = frame.shape[1] // 2
        ns = 1_700_000_000 * 10**9 + index * 100_000_000
        header = types["std_msgs/msg/Header"](stamp=types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                                              frame_id="camera")
        for side, view in (("left", frame[:, :half]), ("right", frame[:, half:])):
            rgb = np.ascontiguousarray(cv2.cvtColor(view, cv2.COLOR_BGR2RGB))
            h, w = rgb.shape[:2]
            p = np.array([[FX, 0, (w - 1) / 2, -FX * BASELINE if side == "right" else 0], [0, FX, (h - 1) / 2, 0], [0, 0, 1, 0]])
            messages = {
                f"/camera/{side}/image_rect": types["sensor_msgs/msg/Image"](
                    header=header, height=h, width=w, encoding="rgb8", is_bigendian=0, step=3 * w, data=rgb.reshape(-1)),
                f"/camera/{side}/camera_info": types["sensor_msgs/msg/CameraInfo"](
                    header=header, height=h, width=w, distortion_model="plumb_bob", d=np.zeros(5), k=p[:, :3].ravel(),
                    r=np.eye(3).ravel(), p=p.ravel(), binning_x=0, binning_y=0,
                    roi=types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)),
            }
            for topic, message in messages.items():
                if topic not in connections:
                    connections[topic] = writer.add_connection(topic, message.__msgtype__, typestore=store)
                writer.write(connections[topic], ns, store.serialize_cdr(message, message.__msgtype__))
    writer.close()


def read_messages(bag: Path) -> dict[str, list]:
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        found: dict[str, list] = {}
        for connection, _, raw in reader.messages():
            found.setdefault(connection.topic, []).append(reader.deserialize(raw, connection.msgtype))
        return found


def render_cloud(cloud, size: tuple[int, int]) -> np.ndarray:
    """The PointCloud2 seen from a virtual camera 1.5 m above and 2 m behind the rig, looking down 25 degrees."""
    fields = np.frombuffer(cloud.data.tobytes(), [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")])
    points = np.stack([fields["x"], fields["y"], fields["z"]], 1).astype(np.float64)
    rgb = np.stack([(fields["rgb"] >> 16) & 255, (fields["rgb"] >> 8) & 255, fields["rgb"] & 255], 1).astype(np.uint8)
    keep = points[:, 2] < 60
    points, rgb = points[keep], rgb[keep]
    angle = np.radians(25)
    rotation = np.array([[1, 0, 0], [0, np.cos(angle), -np.sin(angle)], [0, np.sin(angle), np.cos(angle)]])
    view = (points - np.array([0.0, -1.5, -2.0])) @ rotation.T
    h, w = size
    front = view[:, 2] > 0.5
    view, rgb = view[front], rgb[front]
    u = np.round(FX * view[:, 0] / view[:, 2] + w / 2).astype(int)
    v = np.round(FX * view[:, 1] / view[:, 2] + h / 2).astype(int)
    inside = (u >= 0) & (u < w - 1) & (v >= 0) & (v < h - 1)
    order = np.argsort(-view[inside, 2])  # far first, so the near points are painted over them
    u, v, rgb = u[inside][order], v[inside][order], rgb[inside][order]
    picture = np.full((h, w, 3), 24, np.uint8)
    for du, dv in ((0, 0), (1, 0), (0, 1), (1, 1)):  # 2x2 splats close the gaps between points
        picture[v + dv, u + du] = rgb[:, ::-1]
    return picture


def main(bundle: Path) -> None:
    with tempfile.TemporaryDirectory() as work:
        work = Path(work)
        source, output = work / "sample_bag", work / "recsm_bag"
        write_bag(ROOT / "artifacts" / "sample" / "stereo.mkv", source)
        subprocess.run([Path(sys.executable).parent / "recsm-run", bundle, "--bag", source, "--out", work / "run",
                        "--out-bag", output, "--cloud-every", "1"], check=True)
        inputs, results = read_messages(source), read_messages(output)
    image = inputs["/camera/left/image_rect"][SHOWN]
    left = cv2.cvtColor(np.frombuffer(image.data.tobytes(), np.uint8).reshape(image.height, image.width, 3), cv2.COLOR_RGB2BGR)
    shown = results["/recsm/disparity"][SHOWN].image
    disparity = np.frombuffer(shown.data.tobytes(), "<f4").reshape(shown.height, shown.width)
    colour = cv2.applyColorMap(np.clip(disparity / np.percentile(disparity, 99) * 255, 0, 255).astype(np.uint8),
                               cv2.COLORMAP_INFERNO)
    cloud = render_cloud(results["/recsm/points"][SHOWN], left.shape[:2])
    panels = [left, colour, cloud]
    labels = ["/camera/left/image_rect", "/recsm/disparity (DisparityImage)", "/recsm/points (PointCloud2)"]
    for panel, label in zip(panels, labels):
        cv2.putText(panel, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    cv2.imwrite(str(ROOT / "docs" / "on-a-robot.png"), np.concatenate(panels, axis=1))


if __name__ == "__main__":
    main(Path(sys.argv[1]))
