"""What a run writes: the sinks its options ask for, one each (sinks.py, ros_bag_writer.py, foxglove_sink.py).

An output is added by writing its Sink and one line here; the writer thread (writer.py) writes every frame to each.
"""

from __future__ import annotations

from pathlib import Path

from recsm_export.errors import RunError
from recsm_export.extras import MissingExtraError

from . import sinks
from .foxglove_sink import FoxgloveSink
from .ros_bag_writer import BagSink
from .source import StereoSource


def outputs_for(options, out: Path, source: StereoSource) -> list[sinks.Sink]:
    """The outputs the options (a RunOptions, its rig and output bag those of the run) ask for, one sink each."""
    chosen: list[sinks.Sink] = []
    fps = source.fps
    if options.write_png:
        chosen.append(sinks.KittiPngSink(out, options.png_compression))
    if options.write_npy:
        chosen.append(sinks.NpySink(out))
    if options.write_confidence:
        chosen.append(sinks.ConfidencePngSink(out, options.png_compression))
        if options.write_npy:
            chosen.append(sinks.ConfidenceNpySink(out))
    if options.preview:
        chosen.append(sinks.PreviewSink(out, fps))
    calibration = options.calibration
    if options.write_depth:
        chosen.append(sinks.DepthPngSink(out, calibration, options.png_compression))
    if options.write_depth_npy:
        chosen.append(sinks.DepthNpySink(out, calibration))
    if options.ply_every:
        chosen.append(sinks.PointCloudSink(out, calibration, options.ply_every))
    if options.depth_preview:
        chosen.append(sinks.DepthPreviewSink(out, fps, calibration))
    if options.out_bag is not None:
        chosen.append(BagSink(options.out_bag, calibration))
    if options.foxglove is not None:
        try:
            viewer = FoxgloveSink(options.foxglove, calibration)
        except MissingExtraError as error:
            raise RunError(str(error)) from None
        chosen.append(viewer)
        if options.log is not None:
            options.log(f"Foxglove live view on {viewer.url}")
    return chosen
