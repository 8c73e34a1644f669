"""RecSM: recursive video stereo matching (PyTorch).

Folders: `model/` the network (paper section 3), `data/` generated and real clips, `training/` recsm-train,
`evaluation/` metrics, closed-loop evaluation, stability and dev-set comparison; `cli/` the commands.
The model API needs torch; `recsm_export.metrics.stereo`, `recsm_export.files.disparity_io` and `recsm.data.synthetic`
do not, so the names below are imported on first use (PEP 562) rather than at package import.
"""

from importlib import import_module

_EXPORTS = {
    "BackboneConfig": "recsm.model.config",
    "RecSMConfig": "recsm.model.config",
    "RecSM": "recsm.model.network",
    "Intermediates": "recsm.model.network",
    "SCSOutput": "recsm.model.network",
    "StepResult": "recsm.model.network",
    "CheckpointError": "recsm.model.checkpoint",
    "load_checkpoint": "recsm.model.checkpoint",
    "save_checkpoint": "recsm.model.checkpoint",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'recsm' has no attribute {name!r}")
