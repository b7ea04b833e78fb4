"""``zod-sam weights add``: a trained checkpoint -> an entry of the user weights registry.

The entry (:mod:`zod_sam_dataset.model_zoo.user_registry`) takes the checkpoint's sha256, classes,
mode, constructor options (input size, encoder), dataset and input transforms from its sidecar and its metrics from an evaluation record (or,
without one, the sidecar's validation metrics). The file stays where it is (a ``file://`` URL) or is
named on the Hugging Face Hub at a pinned revision. A specialist (preset ``zod-vehicle``...) goes into
its specialist group (e.g. ``clft_hybrid_vehicle``), everything else into the architecture's group.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import CheckpointError
from ..model_zoo.specialists import SPECIALISTS, specialist_group
from ..model_zoo.user_registry import read_registry, registry_path, write_registry
from ..model_zoo.weights import HubFile, Transforms, Weights, WeightsMeta, find_weights
from ..records import read_record
from .checkpoints import load_checkpoint


def record_metrics(path: str | os.PathLike, weights_sha256: str) -> dict[str, float]:
    """``"<split>/<group>/miou"`` and ``"<split>/<group>/iou/<class>"`` of an evaluation record.

    Raises CheckpointError when the record scored other weights than ``weights_sha256``.
    """
    record = read_record(path)
    if record.source.weights_sha256 not in (None, weights_sha256):
        raise CheckpointError(f"{path} scored other weights (sha256 {record.source.weights_sha256}) than the checkpoint")
    split = record.dataset.split
    metrics = {}
    for group, scores in record.groups.items():
        if scores.miou is not None:
            metrics[f"{split}/{group}/miou"] = scores.miou
        metrics.update({f"{split}/{group}/iou/{name}": value for name, value in scores.iou.items() if value is not None})
    return metrics


def add_weights(
    checkpoint: str | os.PathLike,
    name: str,
    *,
    record: str | os.PathLike | None = None,
    hf_repo: str | None = None,
    hf_filename: str | None = None,
    revision: str | None = None,
    license: str = "unknown",
    registry: str | os.PathLike | None = None,
) -> tuple[str, Weights, Path]:
    """Register ``checkpoint`` as ``name``; returns (group, record, registry file).

    Raises CheckpointError for an unusable checkpoint or record, a name already registered, or a Hub
    location without a pinned ``revision``.
    """
    state, sidecar = load_checkpoint(checkpoint)  # also checks the file against the sidecar's sha256
    del state
    path = Path(registry) if registry else registry_path()
    entries = read_registry(path)
    if find_weights(name) is not None or any(w.name == name for _, w in entries):
        raise CheckpointError(f"weights name {name!r} is already registered; choose another --name")
    if hf_repo and not revision:
        raise CheckpointError("--hf-repo needs --revision (a commit hash): registry entries are pinned")
    preset = sidecar["preset"]
    group = specialist_group(preset, sidecar["model"]) if preset in SPECIALISTS else sidecar["model"]
    metrics = record_metrics(record, sidecar["weights_sha256"]) if record else {
        key: value for key, value in sidecar["metrics"].items() if value is not None
    }
    weights = Weights(
        name=name,
        sha256=sidecar["weights_sha256"],
        meta=WeightsMeta(
            classes=tuple(sidecar["classes"]),
            mode=sidecar["mode"],
            dataset=sidecar["dataset"]["path"],
            dataset_revision=sidecar["dataset"]["manifest_sha256"] or "unknown",
            license=license,
            transforms=Transforms.from_json(sidecar["transforms"]),
            metrics=metrics,
            options=sidecar["options"],  # img_size, encoder...: create_model rebuilds the trained architecture
        ),
        url=None if hf_repo else Path(checkpoint).resolve().as_uri(),
        hf=HubFile(hf_repo, hf_filename or Path(checkpoint).name, revision) if hf_repo else None,
    )
    return group, weights, write_registry([*entries, (group, weights)], path)
