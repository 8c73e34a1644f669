"""The frame size a video's own packets declare, read without decoding them.

OpenCV's FFmpeg reader hands every decoded frame back at the stream's first size: a video (or a camera stream read
from a file) that changes resolution mid-stream comes back scaled or garbled, and the decoder's reported width and
height never change. A second, demux-only capture of the same file (`CAP_PROP_FORMAT` -1: the packets as they are)
reads the size each packet's header declares: an MPEG-1/2 sequence header, a JPEG's start of frame. Packets of other
codecs (H.264, FFV1, ...) declare nothing readable here, and nothing is said about them.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

_MPEG_SEQUENCE_HEADER = b"\x00\x00\x01\xb3"
_JPEG_START_OF_FRAME = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def declared_size(packet: bytes) -> tuple[int, int] | None:
    """(width, height) a packet's header declares, or None where it has none this module reads."""
    at = packet.find(_MPEG_SEQUENCE_HEADER, 0, 4096)  # before the picture data of an I-frame
    if at >= 0 and len(packet) >= at + 7:
        b = packet[at + 4: at + 7]
        return (b[0] << 4) | (b[1] >> 4), ((b[1] & 0x0F) << 8) | b[2]
    if packet[:2] == b"\xff\xd8":  # JPEG: walk the segments to the start of frame
        at = 2
        while at + 9 <= len(packet) and packet[at] == 0xFF:
            marker, length = packet[at + 1], int.from_bytes(packet[at + 2: at + 4], "big")
            if marker in _JPEG_START_OF_FRAME:
                return int.from_bytes(packet[at + 7: at + 9], "big"), int.from_bytes(packet[at + 5: at + 7], "big")
            at += 2 + length
    return None


class CodedSizeWatch:
    """Reads a file's packets in step with its decoded frames (call `next_changed` once per frame, in order) and says
    when one declares another size than the first frame's. A file it cannot demux raw is watched by nobody (None)."""

    def __init__(self, path: Path, size: tuple[int, int]):
        """size: the first decoded frame's (width, height)."""
        self.size = size
        self.capture = cv2.VideoCapture(str(path), cv2.CAP_ANY)
        if not (self.capture.isOpened() and self.capture.set(cv2.CAP_PROP_FORMAT, -1)):
            self.close()

    def next_changed(self) -> tuple[int, int] | None:
        """The next packet's declared (width, height) when it differs from the first frame's, else None."""
        if self.capture is None:
            return None
        ok, packet = self.capture.read()
        if not ok or packet is None:
            self.close()
            return None
        size = declared_size(np.asarray(packet, np.uint8).reshape(-1).tobytes())
        return size if size is not None and size != self.size else None

    def close(self) -> None:
        if self.capture is not None:
            self.capture.release()
        self.capture = None
