"""RecSM: recursive video stereo matching (PyTorch)."""

from .checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from .config import BackboneConfig, RecSMConfig
from .model import Intermediates, RecSM, SCSOutput

__all__ = [
    "BackboneConfig",
    "CheckpointError",
    "Intermediates",
    "RecSM",
    "RecSMConfig",
    "SCSOutput",
    "load_checkpoint",
    "save_checkpoint",
]
