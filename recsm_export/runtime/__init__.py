"""The runtime: what every bundle carries, numpy + onnxruntime + the standard library only.

`runner.py` (StreamRunner), `manifest.py` (the typed manifest and the bundle checks), `providers.py`
(execution providers and the one session factory) and `depth.py` (metres and point clouds) are copied
into each bundle as runner.py, recsm_manifest.py, recsm_providers.py and recsm_depth.py. Nothing here
may import torch or the rest of the toolkit (tests/test_layout.py holds it to that).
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
from .runner import FITS, FrameGeometry, KeyframePolicy, RunnerStats, StreamRunner, photometric_error, shown_and_state  # noqa: F401
