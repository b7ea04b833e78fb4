"""``zod-sam bundle``: three specialist checkpoints -> the ensemble bundle the hub ``ensemble`` entry loads.

The bundle format is :mod:`zod_sam_dataset.model_zoo.ensemble`'s; this module only checks that the
checkpoints are the right specialists (presets ``zod-vehicle``, ``zod-sign``, ``zod-human``, one
architecture, mode and constructor options) and rebuilds them from their files.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import CheckpointError
from ..model_zoo.ensemble import ENSEMBLE_MEMBERS, SpecialistEnsemble, save_ensemble_bundle
from ..model_zoo.variants import create_model
from ..model_zoo.weights import load_checked_state_dict
from .checkpoints import load_checkpoint


def bundle_specialists(vehicle: str | os.PathLike, sign: str | os.PathLike, human: str | os.PathLike, output: str | os.PathLike) -> Path:
    """Pack the three specialist checkpoints (``.safetensors`` with sidecars) into one bundle file.

    Raises:
        CheckpointError naming the file: a checkpoint of another preset than its slot's, or checkpoints
        of different architectures, modes or options.

    Returns:
        The written bundle path; its metadata records each member's source file, sha256, epoch and metrics.
    """
    members, records = {}, {}
    for member, path in (("vehicle", vehicle), ("sign", sign), ("human", human)):
        state, record = load_checkpoint(path)
        expected = ENSEMBLE_MEMBERS[member]
        if record.get("preset") != expected:
            raise CheckpointError(f"{path} was trained with preset {record.get('preset')!r}; the {member} slot needs {expected!r}")
        members[member] = load_checked_state_dict(
            create_model(record["model"], preset=expected, mode=record["mode"], **record["options"]), state, source=str(path)
        )
        records[member] = {"path": str(path), **record}
    first = records["vehicle"]
    for member, record in records.items():
        for field in ("model", "mode", "options"):
            if record[field] != first[field]:
                raise CheckpointError(
                    f"{record['path']}: {field} {record[field]!r} differs from the vehicle specialist's {first[field]!r}; "
                    "an ensemble needs one architecture, mode and option set"
                )
    metadata = {
        "architecture": first["model"],
        "mode": first["mode"],
        "options": first["options"],
        "sources": {
            member: {key: record[key] for key in ("path", "weights_sha256", "epoch", "metrics", "seed", "dataset")}
            for member, record in records.items()
        },
    }
    return save_ensemble_bundle(SpecialistEnsemble(**members), output, metadata)
