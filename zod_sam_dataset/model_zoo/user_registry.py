"""Weights registered by the user (``zod-sam weights add``): one JSON file, read when a name is asked for.

:func:`~.weights.resolve_weights` looks a ``weights=`` name up in the built-in registry first and then
here, so ``torch.hub.load(..., weights=NAME)`` finds user entries in any process. The file is
``$ZOD_SAM_WEIGHTS_REGISTRY`` when set, else ``$XDG_CONFIG_HOME/zod-sam/weights.json`` (``~/.config``).

Format (:data:`REGISTRY_FORMAT`)::

    {"format": "zod-sam-weights-registry/1",
     "weights": [{"model": GROUP, "name": ..., "sha256": ..., "url": ... | "hf": {repo_id, filename, revision},
                  "meta": {classes, mode, dataset, dataset_revision, license, transforms: {...}, metrics: {...},
                           options: {img_size, encoder...}}}]}

``options`` (the architecture's constructor arguments, e.g. the input size) is missing in entries
written by 0.3.0; a CLFT entry without ``img_size`` is built at its ``transforms.size``.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, fields
from pathlib import Path

from ..atomic import write_atomic
from .errors import WeightsError
from .weights_meta import HubFile, Transforms, Weights, WeightsMeta

REGISTRY_FORMAT = "zod-sam-weights-registry/1"
REGISTRY_ENV = "ZOD_SAM_WEIGHTS_REGISTRY"


def registry_path() -> Path:
    """The user registry file (module docstring); it need not exist."""
    if os.environ.get(REGISTRY_ENV):
        return Path(os.environ[REGISTRY_ENV]).expanduser()
    config_home = os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config"
    return Path(config_home) / "zod-sam" / "weights.json"


def weights_to_json(model: str, weights: Weights) -> dict:
    """One registry entry: ``model`` (the weights group) and the record's fields."""
    meta = {f.name: getattr(weights.meta, f.name) for f in fields(weights.meta)}
    meta.update(classes=list(meta["classes"]), transforms=weights.meta.transforms.to_json(), metrics=dict(weights.meta.metrics),
                options=dict(weights.meta.options))
    entry = {"model": model, "name": weights.name, "sha256": weights.sha256, "url": weights.url,
             "hf": asdict(weights.hf) if weights.hf else None, "meta": meta}
    return {key: value for key, value in entry.items() if value is not None}


def weights_from_json(entry: dict, source: Path) -> tuple[str, Weights]:
    """(group, record) of one registry entry; WeightsError naming ``source`` when it is malformed."""
    try:
        meta = dict(entry["meta"])
        record = Weights(
            name=entry["name"],
            sha256=entry["sha256"],
            meta=WeightsMeta(**{**meta, "classes": tuple(meta["classes"]), "transforms": Transforms.from_json(meta["transforms"])}),
            url=entry.get("url"),
            hf=HubFile(**entry["hf"]) if entry.get("hf") else None,
        )
        return entry["model"], record
    except (KeyError, TypeError, ValueError) as error:
        raise WeightsError(f"{source}: malformed weights entry {entry.get('name', '?')!r}: {error}") from None


def read_registry(path: Path | None = None) -> list[tuple[str, Weights]]:
    """Every (group, record) of the registry file (empty when the file does not exist)."""
    path = path or registry_path()
    if not path.is_file():
        return []
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as error:
        raise WeightsError(f"cannot read the weights registry {path}: {error}") from None
    if not isinstance(data, dict) or data.get("format") != REGISTRY_FORMAT or not isinstance(data.get("weights"), list):
        raise WeightsError(f"{path} is not a zod-sam weights registry (format {REGISTRY_FORMAT})")
    return [weights_from_json(entry, path) for entry in data["weights"]]


def write_registry(entries: list[tuple[str, Weights]], path: Path | None = None) -> Path:
    """Write ``entries`` as the registry file (atomically, creating its folder); returns the path."""
    path = path or registry_path()
    text = json.dumps({"format": REGISTRY_FORMAT, "weights": [weights_to_json(m, w) for m, w in entries]}, indent=1)
    write_atomic(path, (text + "\n").encode("utf-8"))
    return path


def find_user_weights(name: str) -> tuple[str, Weights] | None:
    """(group, record) of the user entry called ``name``, or None."""
    return next(((model, record) for model, record in read_registry() if record.name == name), None)
