"""ROS image messages <-> numpy: `sensor_msgs/Image` (raw, by encoding) and `CompressedImage` to RGB frames,
and the float and millimetre images recsm-run writes back (disparity, depth).

Only numpy and OpenCV: the bag reader and writer pass the messages' fields in."""

from __future__ import annotations

import cv2
import numpy as np

# encoding -> (channels, dtype, how to make RGB of it)
_BAYER = {"bayer_rggb8": cv2.COLOR_BayerRG2RGB, "bayer_bggr8": cv2.COLOR_BayerBG2RGB,
          "bayer_gbrg8": cv2.COLOR_BayerGB2RGB, "bayer_grbg8": cv2.COLOR_BayerGR2RGB}
ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "mono16", *_BAYER)


class ImageDecodeError(ValueError):
    """An image message this reader cannot turn into a frame; the message says why."""


def image_to_rgb(height: int, width: int, encoding: str, step: int, data, is_bigendian: bool = False) -> np.ndarray:
    """HxWx3 uint8 RGB of a sensor_msgs/Image."""
    encoding = encoding.lower()
    if encoding not in ENCODINGS:
        raise ImageDecodeError(f"image encoding {encoding!r} is not one recsm-run reads ({', '.join(ENCODINGS)})")
    channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4}.get(encoding, 1)
    item = 2 if encoding == "mono16" else 1
    raw = np.frombuffer(memoryview(data), np.uint8)
    if height < 1 or width < 1 or step < width * channels * item or raw.size < step * height:
        raise ImageDecodeError(f"a {width}x{height} {encoding} image needs {height} rows of at least "
                               f"{width * channels * item} bytes, the message has step {step} and {raw.size} bytes")
    rows = raw[: step * height].reshape(height, step)[:, : width * channels * item]
    if encoding == "mono16":
        grey16 = rows.view(">u2" if is_bigendian else "<u2").reshape(height, width)
        return cv2.cvtColor((grey16 >> 8).astype(np.uint8), cv2.COLOR_GRAY2RGB)
    pixels = np.ascontiguousarray(rows.reshape(height, width, channels))
    if encoding in _BAYER:
        return cv2.cvtColor(pixels[:, :, 0], _BAYER[encoding])
    conversion = {"bgr8": cv2.COLOR_BGR2RGB, "rgba8": cv2.COLOR_RGBA2RGB, "bgra8": cv2.COLOR_BGRA2RGB,
                  "mono8": cv2.COLOR_GRAY2RGB}.get(encoding)
    return pixels if conversion is None else cv2.cvtColor(pixels, conversion)


def compressed_to_rgb(data) -> np.ndarray:
    """HxWx3 uint8 RGB of a sensor_msgs/CompressedImage (JPEG or PNG; greyscale comes out as three equal channels)."""
    bgr = cv2.imdecode(np.frombuffer(memoryview(data), np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ImageDecodeError("a CompressedImage that OpenCV cannot decode (not JPEG or PNG, or damaged)")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def float_image_fields(values: np.ndarray) -> dict:
    """sensor_msgs/Image fields of a float32 map (32FC1, little-endian)."""
    values = np.ascontiguousarray(values, np.dtype("<f4"))
    return {"height": values.shape[0], "width": values.shape[1], "encoding": "32FC1", "is_bigendian": 0,
            "step": values.shape[1] * 4, "data": values.view(np.uint8).ravel()}


def millimetre_image_fields(depth_mm: np.ndarray) -> dict:
    """sensor_msgs/Image fields of a depth map in millimetres (16UC1, little-endian, 0 = invalid)."""
    values = np.ascontiguousarray(depth_mm, np.dtype("<u2"))
    return {"height": values.shape[0], "width": values.shape[1], "encoding": "16UC1", "is_bigendian": 0,
            "step": values.shape[1] * 2, "data": values.view(np.uint8).ravel()}
