"""Weights as safetensors, with the config in the file's metadata. Nothing is ever unpickled."""

from __future__ import annotations

import dataclasses
import os
import tempfile
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file

from .config import RecSMConfig
from .network import RecSM

FORMAT = "recsm-weights/1"

# The weights every command defaults to (the model card: artifacts/README.md); the one place that names them.
SHIPPED_CHECKPOINT = Path(__file__).resolve().parents[2] / "artifacts" / "recsm-lite.safetensors"


class CheckpointError(ValueError):
    """A checkpoint that cannot be loaded; the message names the file and the first problem."""


def save_checkpoint(model: RecSM, path: str | os.PathLike, extra_metadata: dict[str, str] | None = None) -> Path:
    """Write model weights + config atomically (temporary file in the same folder, then rename)."""
    path = Path(path)
    tensors = {name: t.detach().cpu().contiguous() for name, t in model.state_dict().items()}
    metadata = {"format": FORMAT, "recsm_config": model.cfg.to_json(), **(extra_metadata or {})}
    path.parent.mkdir(parents=True, exist_ok=True)
    save_safetensors_atomically(tensors, metadata, path)
    return path


def save_safetensors_atomically(tensors: dict, metadata: dict[str, str], path: Path) -> None:
    """Write to a temporary file in the same folder, then rename: a killed writer never leaves a
    truncated file at `path`, only the previous complete one."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        save_file(tensors, tmp, metadata=metadata)
        os.chmod(tmp, 0o644)  # mkstemp creates 0600; a checkpoint is meant to be shared
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def read_checkpoint_metadata(path: str | os.PathLike) -> dict[str, str]:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        with safe_open(str(path), framework="pt") as f:
            return dict(f.metadata() or {})
    except (SafetensorError, OSError, ValueError) as error:
        raise CheckpointError(f"{path}: not a readable safetensors checkpoint ({error})") from error


def load_checkpoint(
    path: str | os.PathLike, config: RecSMConfig | None = None, map_location: str = "cpu"
) -> RecSM:
    """Build the model from the config stored in the file and load its weights (eval mode).

    With `config`, the stored config must equal it. Raises CheckpointError naming the first
    mismatching config field or tensor.
    """
    path = Path(path)
    metadata = _recsm_metadata(path)
    if "recsm_config" not in metadata:
        raise CheckpointError(f"{path}: not a RecSM checkpoint (no recsm_config in its metadata)")
    try:
        stored = RecSMConfig.from_json(metadata["recsm_config"])
    except (ValueError, TypeError) as error:
        raise CheckpointError(f"{path}: stored config is invalid ({error})") from error
    if config is not None and config != stored:
        field_name, want, have = first_config_difference(config, stored)
        raise CheckpointError(f"{path}: config mismatch at {field_name!r}: expected {want!r}, checkpoint has {have!r}")
    model = RecSM(stored)
    model.load_state_dict(_read_fitting_state(path, model.state_dict(), allow_missing=False, device=map_location))
    return model.eval()


def load_matching_weights(model: RecSM, path: str | os.PathLike, reinitialise: tuple[str, ...] = ()) -> list[str]:
    """Fine-tuning into a grown or partly replaced architecture: load the checkpoint's tensors into `model`.

    Tensors under a module named in `reinitialise` (e.g. "mrems.1") are not read: those modules keep
    their fresh initialisation, so they may differ in shape. Every other checkpoint tensor must exist
    in the model with the same shape (a CheckpointError names the first that does not); the model may
    have more. Returns the names of the model's tensors that were not loaded.
    """
    path = Path(path)
    _recsm_metadata(path)
    state_dict = model.state_dict()
    for prefix in reinitialise:
        if not any(in_module(name, prefix) for name in state_dict):
            raise CheckpointError(f"cannot reinitialise {prefix!r}: the model has no module of that name")
    expected = {name: t for name, t in state_dict.items() if not any(in_module(name, p) for p in reinitialise)}
    state = _read_fitting_state(path, expected, allow_missing=True, ignore=reinitialise)
    model.load_state_dict(state, strict=False)
    return sorted(set(state_dict) - set(state))


def in_module(name: str, module: str) -> bool:
    """Whether the tensor or parameter `name` belongs to `module` ("mrems.1" holds "mrems.1.x", not "mrems.10.x")."""
    return name == module or name.startswith(module + ".")


def _recsm_metadata(path: Path) -> dict[str, str]:
    metadata = read_checkpoint_metadata(path)
    if metadata.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a RecSM checkpoint (metadata format={metadata.get('format')!r}, expected {FORMAT!r})")
    return metadata


def _read_fitting_state(path: Path, expected: dict[str, torch.Tensor], allow_missing: bool, device: str = "cpu",
                        ignore: tuple[str, ...] = ()) -> dict:
    """The file's tensors, each checked against `expected` (the model's state_dict) before any is read:
    a model tensor missing from the file (unless allow_missing), a shape that differs, or a file
    tensor the model has no place for (other than those under a module in `ignore`) raises
    CheckpointError naming the first."""
    try:
        with safe_open(str(path), framework="pt", device=device) as f:
            names = set(f.keys())
            for name, tensor in expected.items():
                if name not in names:
                    if allow_missing:
                        continue
                    raise CheckpointError(f"{path}: tensor {name!r} is missing from the checkpoint")
                shape = tuple(f.get_slice(name).get_shape())
                if shape != tuple(tensor.shape):
                    raise CheckpointError(f"{path}: tensor {name!r} has shape {shape}, model expects {tuple(tensor.shape)}")
            unexpected = sorted(n for n in names - set(expected) if not any(in_module(n, p) for p in ignore))
            if unexpected:
                raise CheckpointError(f"{path}: unexpected tensor {unexpected[0]!r} has no place in this model")
            return {name: f.get_tensor(name) for name in expected if name in names}
    except (SafetensorError, OSError, RuntimeError) as error:
        raise CheckpointError(f"{path}: cannot read tensors ({error})") from error


def first_config_difference(a, b, prefix: str = ""):
    for f in dataclasses.fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if dataclasses.is_dataclass(va) and dataclasses.is_dataclass(vb):
            if va != vb:
                return first_config_difference(va, vb, f"{prefix}{f.name}.")
        elif va != vb:
            return f"{prefix}{f.name}", va, vb
    return prefix or "<config>", a, b
