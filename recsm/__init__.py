"""RecSM: recursive video stereo matching (PyTorch).

The model API needs torch; `recsm.metrics`, `recsm.disparity_io` and `recsm.data.synthetic` do
not, so the names below are imported on first use (PEP 562) rather than at package import.
"""

from importlib import import_module

_EXPORTS = {
    "BackboneConfig": "recsm.config",
    "RecSMConfig": "recsm.config",
    "RecSM": "recsm.model",
    "Intermediates": "recsm.model",
    "SCSOutput": "recsm.model",
    "StepResult": "recsm.model",
    "CheckpointError": "recsm.checkpoint",
    "load_checkpoint": "recsm.checkpoint",
    "save_checkpoint": "recsm.checkpoint",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'recsm' has no attribute {name!r}")
