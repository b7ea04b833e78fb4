"""A model-zoo model ready to score: entry point, weights, input transforms and identity in one call.

:func:`load_zoo_model` is how ``zod-sam eval --model`` and ``zod-sam bench`` get a model: it resolves
``weights=`` (a registered name, a file or None), takes a ``zod-sam train`` checkpoint's mode, options
and transforms from its sidecar (:mod:`.sidecars`), builds the entry point for the preset's classes and
returns a :class:`ZooModel`. It knows nothing of training or evaluation code.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from torch import nn

from ..hashing import sha256_file
from . import hub
from .errors import ModelLoadError
from .modes import modalities_of
from .sidecars import read_sidecar, sidecar_path
from .variants import get_variant
from .weights import Transforms, Weights, resolve_weights

if TYPE_CHECKING:
    from ..taxonomy import TrainingPreset


@dataclass(frozen=True)
class ZooModel:
    """A model-zoo model ready to score: the network, its inputs and transforms, its weights' identity."""

    model: nn.Module
    name: str
    modalities: tuple[str, ...]
    num_classes: int
    transforms: Transforms
    weights_sha256: str | None


def _checkpoint_settings(path: Path, name: str, preset: TrainingPreset, mode: str | None) -> dict | None:
    """What a ``zod-sam train`` checkpoint's sidecar fixes for scoring (None without a sidecar):
    ``mode``, constructor ``options``, :class:`Transforms` and the weights' sha256. Raises
    :class:`ModelLoadError` when the checkpoint is of another architecture, preset or mode."""
    if not sidecar_path(path).is_file():
        return None
    record = read_sidecar(path)
    conflicts = [(what, asked, trained) for what, asked, trained in (
        ("model", name, record["model"]), ("classes", list(preset.class_names), record["classes"]),
        ("mode", mode or record["mode"], record["mode"]),
    ) if asked != trained]
    if conflicts:
        what, asked, trained = conflicts[0]
        raise ModelLoadError(f"{path} was trained with {what} {trained!r}, not {asked!r}")
    return {
        "mode": record["mode"],
        "options": dict(record["options"]),
        "transforms": Transforms.from_json(record["transforms"]),
        "sha256": record["weights_sha256"],
    }


def load_zoo_model(
    name: str, *, preset: TrainingPreset, image_size: int, weights: str | None = None, mode: str | None = None,
    options: Mapping | None = None,
) -> ZooModel:
    """Build the model-zoo entry point ``name`` for ``preset``'s classes and load ``weights``.

    Args:
        name: an entry point of :data:`.hub.ENTRY_POINTS` (e.g. "clft_hybrid", "clft_tiny", "ensemble").
        preset: the evaluated preset; its class count must be the model's.
        image_size: the split's label size (the CLFT input size unless the weights fix theirs).
        weights: a registered weights name or a weights file (None: random initialisation). A
            ``zod-sam train`` checkpoint (a ``.safetensors`` with its ``.json`` sidecar) brings its mode,
            constructor options, input transforms and sha256 (checked on loading).
        mode: "rgb", "lidar" or "fusion" (default: the weights', else "fusion").
        options: more keyword arguments of the entry point (e.g. ``architecture="clft_tiny"`` for the ensemble).

    Raises:
        ModelLoadError: an unknown entry point, weights of another model, preset or mode, or a class
            count other than the preset's; the weights' own errors (:class:`.errors.WeightsError`, ...).
    """
    entries = {n: e for n, e in hub.ENTRIES.items() if e.kind != "generic"}
    if name not in entries:
        raise ModelLoadError(f"unknown model {name!r}; known: {', '.join(entries)}")
    entry = entries[name]
    resolved = resolve_weights(weights, model=hub.ENSEMBLE_GROUP if entry.kind == "ensemble" else name)
    checkpoint = _checkpoint_settings(resolved, name, preset, mode) if isinstance(resolved, Path) and entry.kind == "model" else None
    options = {"weights": weights, "mode": mode, **(options or {})}
    if checkpoint is not None:
        transforms = checkpoint["transforms"]
        options.update(checkpoint["options"], mode=checkpoint["mode"], weights_sha256=checkpoint["sha256"])
    elif isinstance(resolved, Weights):
        transforms = resolved.meta.transforms
    else:
        transforms = Transforms.defaults(image_size)
    if get_variant(entry.architecture).family == "clft" and not (entry.kind == "ensemble" and weights is not None):
        options.setdefault("img_size", transforms.size)
    if entry.kind == "model" and not isinstance(resolved, Weights):
        options["num_classes"] = len(preset.classes)
    try:
        model = hub.ENTRY_POINTS[name](**options)
    except (TypeError, ValueError, KeyError) as error:
        raise ModelLoadError(f"cannot build {name} with weights={weights!r}, mode={options['mode']!r}: {error}") from None
    first = model.vehicle if entry.kind == "ensemble" else model
    classes = 4 if entry.kind == "ensemble" else first.num_classes
    if classes != len(preset.classes):
        raise ModelLoadError(
            f"{name} predicts {classes} classes but preset {preset.name!r} has {len(preset.classes)}"
            + (f": evaluate it with --preset {entry.preset}" if entry.preset else "")
        )
    sha256 = resolved.sha256 if isinstance(resolved, Weights) else sha256_file(resolved) if resolved is not None else None
    return ZooModel(model, name, modalities_of(first.mode), classes, transforms, sha256)
