"""A bundle run on frames larger than its graphs: the frames are scaled into the graph, the disparity scaled back
(its values by the width ratio) and the confidence placed like it. The same as running the graph by hand on frames
resampled by OpenCV's bilinear resize, an independent implementation of the same resampling."""

import cv2
import numpy as np
import onnxruntime as ort

from recsm.data.synthetic import generate_clip
from recsm_export.runtime import StreamRunner


def test_a_smaller_bundle_on_full_size_frames_equals_the_graph_on_frames_resampled_by_opencv(tiny_bundle):
    bundle = tiny_bundle.bundle  # 64x128 graphs
    clip = generate_clip(900_008, 128, 256, 2)  # frames twice the graph's size on each side
    runner = StreamRunner.open(bundle, threads=1)
    disparity = runner.step(clip.left[0], clip.right[0])
    confidence = runner.confidence
    assert disparity.shape == confidence.shape == (128, 256)

    def to_graph(image):  # OpenCV's bilinear resize (half-pixel centres), on float frames: no fixed-point rounding
        small = cv2.resize(image.astype(np.float32), (128, 64), interpolation=cv2.INTER_LINEAR)
        return np.ascontiguousarray(small.transpose(2, 0, 1)[None])

    keyframe = ort.InferenceSession(str(bundle / "init.onnx"), providers=["CPUExecutionProvider"])
    names = [o.name for o in keyframe.get_outputs()]
    outputs = dict(zip(names, keyframe.run(None, {"left": to_graph(clip.left[0]), "right": to_graph(clip.right[0])})))
    back = lambda m: cv2.resize(m[0, 0], (256, 128), interpolation=cv2.INTER_LINEAR)  # noqa: E731
    np.testing.assert_allclose(disparity, back(outputs["disp"]) * 2.0, atol=2e-3)  # values scale with the width
    np.testing.assert_allclose(confidence, np.clip(back(outputs["confidence"]), 0, 1), atol=1e-4)
