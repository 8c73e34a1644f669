"""The runtime: what every bundle carries, numpy + onnxruntime + the standard library only.

One concept per file: `runner.py` (StreamRunner), `runner_options.py` (how a runner runs: RunnerOptions, each field
with its help, and the `option` field helper and `OptionError` the toolkit's option dataclasses share),
`left_right.py` (the opt-in mirrored pass), `graph_sessions.py` (the sessions of one bundle and their ports),
`session_choice.py` (which provider and variant), `providers.py` (the execution providers' table and their status
here), `sessions.py` (the one session interface: `create_session`, `GraphOutputs`) with its backends `ort_backend.py`
(ONNX Runtime, I/O binding for state on a device) and `openvino_backend.py` (OpenVINO's own runtime), `frame_geometry.py` (frames in and
out of the graph's size), `keyframe_policy.py` (when to re-seed), `photometric.py` (the lost-track signal),
`stats.py` (what a runner did), `frames.py` (input checks), `manifest.py` (the typed manifest and the bundle checks)
and `depth.py` (metres and point clouds). Each is copied into every bundle, runner.py as it is and the others as
recsm_<name>.py (runner.BUNDLED_MODULES). `sparsification.py` (how a confidence is judged) is the toolkit's, not a
bundle's. Nothing here may import torch or the rest of the toolkit (tests/test_layout.py holds it to that).
"""

from .manifest import (  # noqa: F401
    MANIFEST,
    SCHEMA_VERSION,
    BundleChecksumError,
    BundleError,
    BundleMissingFileError,
    BundleSchemaError,
    BundleUnsafePathError,
    Manifest,
    load_manifest,
    sha256_file,
)
from .frame_geometry import FITS, FrameGeometry  # noqa: F401
from .keyframe_policy import KeyframePolicy  # noqa: F401
from .sessions import GraphOutputs  # noqa: F401
from .photometric import photometric_error  # noqa: F401
from .runner import StreamRunner  # noqa: F401
from .runner_options import RunnerOptions  # noqa: F401
from .stats import RunnerStats  # noqa: F401
