"""One stream's run, written once: what it writes (OutputOptions) and where, from what, how far, and resume.

Each field that is a recsm-run option carries its help and spelling (the command line is generated from them,
recsm_export/cli/config_options.py); the others (`cli=False`) are what the command computes (the rig loaded from
--calib, the inputs --overwrite must never replace, where to log). Checked where it is made: a bad value is an
`OptionError` naming its field; what only the source, the folder or the bundle can tell is the job's to refuse.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from recsm_export.camera.calibration_files import load_calibration
from recsm_export.camera.rig import StereoCalibration
from recsm_export.extras import MissingExtraError, require_extra
from recsm_export.runtime.runner_options import OptionError, option

from .foxglove_sink import FoxgloveOptions
from .output_options import OUTPUTS, OutputOptions
from .ros_bag_writer import BagOutput

INPUT, RESUME, ROS = "Input", "Resume", "ROS"


@dataclass(kw_only=True)
class RunOptions(OutputOptions):
    out: Path | None = option(None, "output folder (default: next to the input, <name>_recsm)", "--out", panel=OUTPUTS)
    overwrite: bool = option(False, "replace an earlier recsm-run result folder", "--overwrite", panel=OUTPUTS,
                             one_stream=True)
    max_frames: int | None = option(None, "stop after N frames", "--max-frames", min=1, panel=INPUT)
    gt_dir: Path | None = option(None, "folder of KITTI ground-truth PNGs: adds EPE, D1, bad-3, TEPE", "--gt", panel=INPUT,
                                 one_stream=True)
    queue_size: int = option(8, "frames decoded ahead of the runner (a newest-frame source: 1)", cli=False)
    calib: Path | None = option(None, "rig calibration: recsm-calibrate's YAML, KITTI calib_cam_to_cam.txt, or a minimal "
                                "fx/baseline file; raw frames are rectified first", "--calib", panel=INPUT, one_stream=True)
    # The rig (recsm_export/camera/rig.py): --calib's, loaded where the options are made. Raw frames are
    # rectified first, and depth can be written. None: the source's own (a bag's CameraInfo), if any.
    calibration: StereoCalibration | None = option(None, "the rig: --calib's", cli=False)
    write_depth: bool = option(False, "depth/: 16-bit PNG depth in millimetres, 0 = invalid (needs the rig)", "--depth",
                               panel=OUTPUTS, one_stream=True)
    write_depth_npy: bool = option(False, "depth_npy/: float32 depth in metres, 0 = invalid (needs the rig)", "--depth-npy",
                                   panel=OUTPUTS, one_stream=True)
    ply_every: int = option(0, "ply/: a coloured point cloud every N frames (needs the rig; 0: none)", "--ply-every", min=0,
                            panel=OUTPUTS, one_stream=True)
    depth_preview: bool = option(False, "depth_preview.mp4: left frame beside its colourised depth (needs the rig)",
                                 "--depth-preview", panel=OUTPUTS, one_stream=True)
    protected: tuple[Path, ...] = option((), "inputs (video, bundle, ground truth, ...): never inside what --overwrite "
                                         "replaces", cli=False)
    resume: bool = option(False, "continue an interrupted run in --out after its last complete frame, exactly as if it had "
                          "not stopped", "--resume", panel=RESUME, one_stream=True)
    # Each save copies the state to the host and writes ~2 MB at 384x1248 (fsynced): ~7 ms, 4-5 % of a frame's time on
    # two cores, so every 10 frames costs < 0.5 %. A resume after a kill rewrites the frames after the last one.
    resume_every: int = option(10, "save the resume point every N frames (and at the first and last frame and on "
                               "SIGINT/SIGTERM)", "--resume-every", min=1, panel=RESUME)
    out_bag: BagOutput | None = option(None, "the results as ROS messages in a new bag (a bag source only: its stamps)",
                                       panel=ROS, one_stream=True)
    foxglove: FoxgloveOptions | None = option(None, "a live view: a Foxglove WebSocket server (foxglove_sink.py)",
                                              panel=OUTPUTS, one_stream=True)
    log: Callable[[str], None] | None = option(None, "where the run says what a person should know while it runs (the "
                                               "view's URL)", cli=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.calib is not None and self.calibration is None:
            self.calibration = load_calibration(self.calib)  # a CalibrationError names the file and the problem
        if self.resume_every < 1:
            raise OptionError("resume_every", f"resume_every must be >= 1, got {self.resume_every}")
        if self.ply_every < 0:
            raise OptionError("ply_every", f"ply_every must be >= 0, got {self.ply_every}")
        if self.max_frames is not None and self.max_frames < 1:
            raise OptionError("max_frames", f"max_frames must be at least 1, got {self.max_frames}")
        if self.out_bag is not None and self.out is not None:
            bag, folder = Path(self.out_bag.path).resolve(), Path(self.out).resolve()
            if bag == folder or folder in bag.parents or bag in folder.parents:
                raise ValueError(f"--out-bag {self.out_bag.path} and --out {self.out} collide (the same path, or one inside the "
                                 "other): give the bag a path outside the output folder")
        if self.foxglove is not None:
            try:  # before the output folder is touched
                require_extra("foxglove", "--foxglove")
            except MissingExtraError as error:
                raise ValueError(str(error)) from None

    @property
    def wants_depth(self) -> bool:
        return bool(self.write_depth or self.write_depth_npy or self.ply_every or self.depth_preview)
