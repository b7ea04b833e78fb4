"""Training checkpoints: safetensors weights with a JSON sidecar, resume state, transfer initialisation.

A checkpoint is ``<stem>.safetensors`` (the model's state dict, the file every ``weights=`` of the
model zoo loads) and ``<stem>.json`` (the sidecar, read by :mod:`zod_sam_dataset.model_zoo.sidecars`;
:data:`~zod_sam_dataset.model_zoo.sidecars.CHECKPOINT_FORMAT`: model, mode, preset, classes,
constructor options, config, epoch, metrics, seed, dataset manifest hash, package version, the
weights' sha256, input transforms). The resume state (``resume.pt``) holds what the safetensors file
cannot: optimiser, scheduler and RNG states; it is read back with ``weights_only=True``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path

import torch
from safetensors.torch import save_file
from torch import nn

from .. import __version__
from ..atomic import replacing, write_atomic
from ..errors import CheckpointError
from ..hashing import sha256_file
from ..model_zoo.errors import StateDictMismatchError, WeightsError
from ..model_zoo.sidecars import CHECKPOINT_FORMAT, read_sidecar, sidecar_path
from ..model_zoo.variants import create_model
from ..model_zoo.weights import load_state_dict_file, torch_load_weights_only
from .config import TrainConfig

RESUME_FORMAT = "zod-sam-train-resume/1"


def write_json(path: Path, record: Mapping) -> None:
    """``record`` as indented, key-sorted JSON, atomically."""
    write_atomic(path, (json.dumps(record, indent=1, sort_keys=True) + "\n").encode("utf-8"))


def build_run_model(config: TrainConfig, options: Mapping, *, num_classes: int | None = None) -> nn.Module:
    """The registered architecture of ``config`` with the preset's class count and ``options``."""
    classes = num_classes if num_classes is not None else len(config.training_preset.classes)
    return create_model(
        config.model, mode=config.mode, num_classes=classes, pretrained_backbone=config.pretrained_backbone, **options
    )


def save_checkpoint(model: nn.Module, stem: Path, record: Mapping) -> dict:
    """Write ``<stem>.safetensors`` and its sidecar; returns the sidecar record (``record`` + hash, format).

    ``record`` holds the run's fields (see the module docstring); the weights' sha256, the format and the
    package version are added here.
    """
    weights = stem.with_suffix(".safetensors")
    tensors = {key: value.detach().cpu().contiguous() for key, value in model.state_dict().items()}
    with replacing(weights) as temporary:
        save_file(tensors, str(temporary), metadata={"format": CHECKPOINT_FORMAT})
    sidecar = {**record, "format": CHECKPOINT_FORMAT, "package_version": __version__, "weights_sha256": sha256_file(weights)}
    write_json(sidecar_path(weights), sidecar)
    return sidecar


def load_checkpoint(weights: str | os.PathLike) -> tuple[dict[str, torch.Tensor], dict]:
    """(state dict, sidecar) of a checkpoint, the file checked against the sidecar's sha256."""
    record = read_sidecar(weights)
    try:
        return load_state_dict_file(weights, record.get("weights_sha256")), record
    except WeightsError as error:
        raise CheckpointError(str(error)) from None


def class_dependent_keys(config: TrainConfig, options: Mapping) -> set[str]:
    """State-dict keys whose shape depends on the class count (the head), found by building the
    architecture twice on the meta device (no memory) with different class counts."""
    with torch.device("meta"):
        one = create_model(config.model, mode=config.mode, num_classes=2, **options).state_dict()
        other = create_model(config.model, mode=config.mode, num_classes=3, **options).state_dict()
    return {key for key, value in one.items() if value.shape != other[key].shape}


def initialise_from(model: nn.Module, source: str | os.PathLike, config: TrainConfig, options: Mapping) -> dict:
    """Transfer learning: load ``source``'s weights into ``model`` in place.

    Every tensor of matching name and shape is loaded; tensors of the class-dependent head whose shape
    differs (another class count) keep their fresh initialisation. Anything else (another architecture
    or mode: missing or unexpected keys, other shapes outside the head) raises
    :class:`StateDictMismatchError` naming the file.

    Returns:
        ``{"source", "sha256", "loaded": int, "reinitialised": [keys]}``.
    """
    path = Path(source)
    state, record = load_checkpoint(path) if sidecar_path(path).is_file() else (_plain_state(path), None)
    if record is not None and (record.get("model"), record.get("mode")) != (config.model, config.mode):
        raise StateDictMismatchError(
            f"{path} is a {record.get('model')} {record.get('mode')} checkpoint; this run trains {config.model} {config.mode}"
        )
    expected = model.state_dict()
    head = class_dependent_keys(config, options)
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    reinitialised = sorted(k for k in expected if k in state and state[k].shape != expected[k].shape)
    wrong = [k for k in reinitialised if k not in head]
    if missing or unexpected or wrong:
        shown = ", ".join((missing + unexpected + wrong)[:5])
        raise StateDictMismatchError(
            f"{path} does not fit {config.model} {config.mode} (another architecture?): {len(missing)} missing, "
            f"{len(unexpected)} unexpected, {len(wrong)} mis-shaped tensors outside the head ({shown})"
        )
    loadable = {k: v for k, v in state.items() if k not in reinitialised}
    model.load_state_dict(loadable, strict=False)
    return {"source": str(path), "sha256": sha256_file(path), "loaded": len(loadable), "reinitialised": reinitialised}


def _plain_state(path: Path) -> dict[str, torch.Tensor]:
    try:
        return load_state_dict_file(path, None)
    except WeightsError as error:
        raise CheckpointError(str(error)) from None


def save_resume_state(path: Path, state: Mapping) -> None:
    """Write the resume state (tensors, numbers, strings, lists, dicts) atomically with ``torch.save``."""
    with replacing(path) as temporary:
        torch.save({**state, "format": RESUME_FORMAT}, temporary)


def load_resume_state(path: Path) -> dict:
    """The resume state written by :func:`save_resume_state` (``weights_only=True``)."""
    if not path.is_file():
        raise CheckpointError(f"{path.parent} holds no resume state ({path.name}); nothing to resume")
    try:
        state = torch_load_weights_only(path)
    except WeightsError as error:
        raise CheckpointError(str(error)) from None
    if not isinstance(state, dict) or state.get("format") != RESUME_FORMAT:
        raise CheckpointError(f"{path} is not a zod-sam training resume state")
    return state
