"""The weights records (:class:`Weights`, :class:`WeightsMeta`, :class:`HubFile`) and the one input-transforms
type (:class:`Transforms`): plain frozen dataclasses, no torch at import.

A leaf: :mod:`.weights` (the registry and loading) and :mod:`.user_registry` (the user's JSON file) both
build on it, and :mod:`.weights` re-exports its four classes, so ``model_zoo.weights.Transforms`` is this class.
"""

from __future__ import annotations

import re
import urllib.parse
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING

from .errors import ModelArgumentError

if TYPE_CHECKING:
    import torch

_SHA256 = re.compile(r"[0-9a-f]{64}")

#: The training defaults of the input statistics (``TrainConfig.rgb_mean`` ...): ZOD camera statistics of
#: the authors' released configs, and x/255 for the LiDAR image (mean 0, std 1).
DEFAULT_RGB_MEAN: tuple[float, float, float] = (0.325291, 0.325736, 0.331795)
DEFAULT_RGB_STD: tuple[float, float, float] = (0.168061, 0.179542, 0.204609)
DEFAULT_LIDAR_MEAN: tuple[float, float, float] = (0.0, 0.0, 0.0)
DEFAULT_LIDAR_STD: tuple[float, float, float] = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class HubFile:
    """A file on the Hugging Face Hub, pinned to a revision (a commit hash or tag)."""

    repo_id: str
    filename: str
    revision: str


@dataclass(frozen=True)
class Transforms:
    """How a model's inputs are made from uint8 images: square resize to ``size``, then
    ``(x / 255 - mean) / std`` per channel.

    The one input-transforms type of the library: a weights record's (:class:`WeightsMeta`), a training
    run's (``TrainConfig.input_transforms``, written to each checkpoint's sidecar as :meth:`to_json`) and
    the one evaluation applies (:meth:`prepare`). ``lidar_mean`` / ``lidar_std`` None (weights records
    of camera-only models) stand for :data:`DEFAULT_LIDAR_MEAN` / :data:`DEFAULT_LIDAR_STD`.
    """

    size: int
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    lidar_mean: tuple[float, float, float] | None = None
    lidar_std: tuple[float, float, float] | None = None

    @classmethod
    def defaults(cls, size: int) -> Transforms:
        """The training defaults (:data:`DEFAULT_RGB_MEAN` ...) at ``size``."""
        return cls(size, DEFAULT_RGB_MEAN, DEFAULT_RGB_STD, DEFAULT_LIDAR_MEAN, DEFAULT_LIDAR_STD)

    @classmethod
    def from_json(cls, record: Mapping) -> Transforms:
        """The transforms of a JSON record (:meth:`to_json`; lists become tuples). TypeError or
        ValueError for a record with other keys."""
        return cls(**{key: tuple(value) if isinstance(value, list) else value for key, value in record.items()})

    def to_json(self) -> dict:
        """``{"size", "mean", "std", "lidar_mean", "lidar_std"}`` (in this order) with lists for the tuples."""
        return {f.name: list(value) if isinstance(value := getattr(self, f.name), tuple) else value for f in fields(self)}

    def statistics(self, modality: str) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """``(mean, std)`` of ``modality`` ("rgb" or "lidar"; LiDAR's defaults when unset)."""
        if modality == "rgb":
            return self.mean, self.std
        return self.lidar_mean or DEFAULT_LIDAR_MEAN, self.lidar_std or DEFAULT_LIDAR_STD

    def prepare(self, modality: str, images: torch.Tensor) -> torch.Tensor:
        """uint8 (B, 3, H, W) -> float32 (B, 3, size, size), normalised (bilinear resize for the camera,
        nearest for the LiDAR image, whose pixels are point values). Resized before normalising: both
        are per-channel linear, so the order does not change the result, and fewer pixels are normalised."""
        import torch.nn.functional as F

        from ..reading import normalise

        batch = images.float()
        if batch.shape[-2:] != (self.size, self.size):
            mode = "bilinear" if modality == "rgb" else "nearest"
            batch = F.interpolate(batch, size=(self.size, self.size), mode=mode, **({"align_corners": False} if mode == "bilinear" else {}))
        return normalise(batch, *self.statistics(modality))


@dataclass(frozen=True)
class WeightsMeta:
    """What a weights file holds and how it was made.

    ``metrics`` maps a metric name (e.g. ``"test/day_fair/mIoU"``) to its measured value; it stays
    empty until a measured evaluation exists. ``options`` are the architecture's constructor arguments
    the weights were trained with beyond mode and classes (``img_size``, a CLFT ``encoder``...), JSON
    values: :func:`.variants.create_model` builds the architecture with them (a CLFT without an
    ``img_size`` option takes ``transforms.size``).
    """

    classes: tuple[str, ...]
    mode: str
    dataset: str
    dataset_revision: str
    license: str
    transforms: Transforms
    metrics: Mapping[str, float] = field(default_factory=dict)
    options: Mapping[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "metrics", MappingProxyType(dict(self.metrics)))
        if not isinstance(self.options, Mapping) or not all(isinstance(key, str) for key in self.options):
            raise ModelArgumentError(f"weights options must map argument names to values, got {self.options!r}")
        object.__setattr__(self, "options", MappingProxyType(dict(self.options)))


@dataclass(frozen=True)
class Weights:
    """One published weights file: exactly one of ``url`` or ``hf``, its sha256 and its meta."""

    name: str
    sha256: str
    meta: WeightsMeta
    url: str | None = None
    hf: HubFile | None = None

    def __post_init__(self) -> None:
        if (self.url is None) == (self.hf is None):
            raise ModelArgumentError(f"weights {self.name!r}: give exactly one of url or hf")
        if not _SHA256.fullmatch(self.sha256):
            raise ModelArgumentError(f"weights {self.name!r}: sha256 must be 64 lower-case hex digits, got {self.sha256!r}")

    @property
    def filename(self) -> str:
        """Base name of the file (its suffix selects the loader)."""
        if self.hf is not None:
            return Path(self.hf.filename).name
        return Path(urllib.parse.urlparse(self.url).path).name
