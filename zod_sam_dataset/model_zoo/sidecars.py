"""The JSON sidecar of a ``zod-sam train`` checkpoint: where it lies and how it is read (no torch).

``<stem>.safetensors`` holds the weights and ``<stem>.json`` (:data:`CHECKPOINT_FORMAT`) what they are:
model, mode, preset, classes, constructor options, input transforms (``Transforms.to_json``), the
weights' sha256 ... Training writes it (:mod:`zod_sam_dataset.training.checkpoints`); the model zoo's
loading (:mod:`.loading`), the weights registry and publishing read it here.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from ..errors import CheckpointError

CHECKPOINT_FORMAT = "zod-sam-train-checkpoint/1"


def sidecar_path(weights: str | os.PathLike) -> Path:
    """The JSON sidecar beside a checkpoint's ``.safetensors`` file."""
    return Path(weights).with_suffix(".json")


def read_sidecar(weights: str | os.PathLike) -> dict:
    """The sidecar record of a checkpoint; CheckpointError naming the file when it is missing or foreign."""
    path = sidecar_path(weights)
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CheckpointError(f"{weights}: no sidecar {path.name} beside it (not a zod-sam train checkpoint?)") from None
    except (OSError, json.JSONDecodeError) as error:
        raise CheckpointError(f"{path}: unreadable checkpoint sidecar: {error}") from None
    if not isinstance(record, dict) or record.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not a zod-sam train checkpoint sidecar (format {CHECKPOINT_FORMAT})")
    return record
