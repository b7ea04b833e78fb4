"""Whole rows of a built split as torch tensors, read straight from its Arrow data (map-style or streaming).

``datasets`` decodes ``Image`` columns with PIL and turns ``lidar_points`` into Python floats under a
``with_transform``; :func:`with_torch_images` instead reads each batch of rows as Arrow and converts
every column by its feature, with OpenCV for the PNG cells and zero-copy numpy views for the arrays:

- ``Image`` -> (C, H, W) uint8 tensor, C = 3 (RGB) or 1 (label maps): the tensors of
  ``with_format("torch", dtype=torch.uint8)``;
- ``Array2D`` (``lidar_points``) -> (K, 5) float32 tensor;
- a list of records (``prompts``) -> a dict of tensors with one row per record: ``box`` (N, 4)
  float32, ``label`` (N,) int64, ``score`` (N,) float32 and the other triage signals (N,) (a null
  signal is NaN; ``depth_points`` int32);
- ``ClassLabel`` / ``Value`` -> the Python int, float or str (``condition`` is its ClassLabel id);
- a missing value (null, e.g. ``lidar_image`` of a frame without LiDAR) -> None.

Every tensor owns its memory (no view into a batch), so a ``DataLoader`` worker sends only that row.
Batch rows with :func:`.collate.collate_rows`. Measured against a PNG + .npy folder in
``benchmarks/bench_reading.py``.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import datasets
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import torch

from .errors import ZodSamError
from .geometry_names import dataset_geometry
from .hashing import sha256_file
from .png import decode_png

#: Converts one column of a batch of rows (an Arrow array) to one Python value per row.
ColumnConverter = Callable[[pa.Array], list[Any]]


def png_to_tensor(data: bytes | memoryview | np.ndarray) -> torch.Tensor:
    """PNG bytes -> (C, H, W) uint8 tensor (RGB channel order); :class:`..png.PngError` (a ValueError)
    when they do not decode."""
    return torch.from_numpy(decode_png(data, channels_first=True))


def _storage(array: pa.Array) -> pa.Array:
    return array.storage if isinstance(array, pa.ExtensionArray) else array


def _row_slices(lists: pa.Array) -> tuple[np.ndarray, np.ndarray]:
    """(valid (B,) bool, bounds (B + 1,) int64) of a list array: row i's items are ``flatten()[bounds[i]:bounds[i + 1]]``."""
    lengths = pc.fill_null(pc.list_value_length(lists), 0).to_numpy()
    return lists.is_valid().to_numpy(zero_copy_only=False), np.concatenate([[0], np.cumsum(lengths)])


def _images(cells: pa.Array) -> list[torch.Tensor | None]:
    """``Image`` cells ``{"bytes", "path"}`` -> (C, H, W) uint8 tensors decoded by OpenCV (null -> None)."""
    data = pc.struct_field(cells, "bytes")
    valid = cells.is_valid().to_numpy(zero_copy_only=False)
    return [png_to_tensor(data[i].as_buffer()) if valid[i] else None for i in range(len(cells))]


def _arrays(width: int, cells: pa.Array) -> list[torch.Tensor | None]:
    """``Array2D(shape=(None, width))`` cells -> (K, width) tensors (null -> None), one copy each."""
    rows = _storage(cells)
    valid, bounds = _row_slices(rows)
    values = rows.flatten().flatten().to_numpy().reshape(-1, width)  # a zero-copy view of the batch
    return [torch.from_numpy(values[bounds[i] : bounds[i + 1]].copy()) if valid[i] else None for i in range(len(rows))]


def _field_values(records: pa.StructArray, name: str) -> np.ndarray:
    """One field of a batch of records as an (N, ...) numpy view (fixed-size lists give (N, size)); a field
    with nulls (a triage signal that does not apply) is copied, its nulls NaN."""
    field = pc.struct_field(records, name)
    if pa.types.is_fixed_size_list(field.type):
        return field.flatten().to_numpy().reshape(len(field), field.type.list_size)
    return field.to_numpy(zero_copy_only=False)


def _records(cells: pa.Array) -> list[dict[str, torch.Tensor] | None]:
    """List-of-records cells (``prompts``) -> per row a dict field -> (N, ...) tensor (null -> None)."""
    valid, bounds = _row_slices(cells)
    records = cells.flatten()
    fields = {f.name: _field_values(records, f.name) for f in records.type}
    return [
        {name: torch.from_numpy(values[bounds[i] : bounds[i + 1]].copy()) for name, values in fields.items()} if valid[i] else None
        for i in range(len(cells))
    ]


def _python_values(cells: pa.Array) -> list[Any]:
    return cells.to_pylist()


def _converter(feature: Any) -> ColumnConverter:
    """The column converter of a ``datasets`` feature (see the module docstring); picklable, so that
    ``DataLoader`` workers started by ``spawn`` get it too."""
    if isinstance(feature, datasets.Image):
        return _images
    if isinstance(feature, datasets.Array2D):
        return functools.partial(_arrays, feature.shape[1])
    if isinstance(feature, datasets.List) and isinstance(feature.feature, dict):
        return _records
    return _python_values


class _Rows:
    """Converts Arrow batches of a dataset's ``columns`` to row dicts (see the module docstring)."""

    def __init__(self, features: datasets.Features, columns: Sequence[str] | None):
        names = list(features if columns is None else columns)
        missing = [c for c in names if c not in features]
        if missing:
            raise KeyError(f"no column {missing[0]!r}; the dataset has {', '.join(features)}")
        self.columns = names
        self.converters = {c: _converter(features[c]) for c in names}

    def convert(self, table: pa.Table) -> list[dict[str, Any]]:
        """The rows of ``table`` (which holds at least ``self.columns``), in order."""
        values = {c: [v for chunk in table.column(c).chunks for v in convert(chunk)] for c, convert in self.converters.items()}
        return [dict(zip(values, row)) for row in zip(*values.values())]


class TorchRows(torch.utils.data.Dataset):
    """A map-style split read as torch rows (:func:`with_torch_images`): indexing, ``len``, ``DataLoader``.

    ``__getitems__`` reads a ``DataLoader`` batch with one Arrow ``take``.
    """

    def __init__(self, dataset: datasets.Dataset, columns: Sequence[str] | None = None):
        self.rows = _Rows(dataset.features, columns)
        self.table = dataset.select_columns(self.rows.columns).with_format("arrow")

    def __len__(self) -> int:
        return len(self.table)

    def __getitem__(self, index: int) -> dict[str, Any]:
        return self.rows.convert(self.table[int(index)])[0]

    def __getitems__(self, indices: Sequence[int]) -> list[dict[str, Any]]:
        return self.rows.convert(self.table[[int(i) for i in indices]])


class TorchStream(torch.utils.data.IterableDataset):
    """A streaming split (``load_dataset(..., streaming=True)``) read as torch rows (:func:`with_torch_images`).

    Iterates the wrapped ``IterableDataset`` itself, so in ``DataLoader`` workers each one reads its own
    shards of the stream, as ``datasets`` arranges it.
    """

    def __init__(self, dataset: datasets.IterableDataset, columns: Sequence[str] | None = None):
        if dataset.features is None:
            raise ValueError("the streaming dataset has no known features; load it with its card or pass features=")
        self.rows = _Rows(dataset.features, columns)
        self.stream = dataset.select_columns(self.rows.columns).with_format("arrow")

    def __iter__(self) -> Iterator[dict[str, Any]]:
        for table in self.stream:  # one row per table
            yield from self.rows.convert(table)


def with_torch_images(
    dataset: datasets.Dataset | datasets.IterableDataset, columns: Sequence[str] | None = None
) -> TorchRows | TorchStream:
    """``dataset``'s ``columns`` (default: all) as torch rows, converted as the module docstring says.

    A ``Dataset`` gives a map-style :class:`TorchRows`, an ``IterableDataset`` (streaming) a
    :class:`TorchStream`; both go into a ``torch.utils.data.DataLoader`` (``collate_fn=collate_rows``
    for whole rows). Shuffle, filter or split the ``datasets`` object first. Raises KeyError for a column
    the dataset lacks.
    """
    if isinstance(dataset, datasets.IterableDataset):
        return TorchStream(dataset, columns)
    return TorchRows(dataset, columns)


MANIFEST_NAME = "manifest.json"


class DatasetFolderError(ZodSamError, ValueError):
    """A folder or split that is not a readable built dataset; the message names the folder and split."""


def manifest_sha256(dataset_dir: str | os.PathLike) -> str | None:
    """sha256 of the folder's ``manifest.json`` (the build's identity), or None when it has none."""
    path = Path(dataset_dir) / MANIFEST_NAME
    return sha256_file(path) if path.is_file() else None


def open_split(dataset_dir: str | os.PathLike, geometry: str, split: str, cache_dir: str | None = None) -> datasets.Dataset:
    """The ``split`` of the ``geometry`` config of a built folder; DatasetFolderError if it has none.

    A default name (``frames-384``, ``frames-768``) reads the folder's config of that kind
    (:func:`.geometry_names.dataset_geometry`); GeometryError for a name the folder lacks."""
    root = Path(dataset_dir)
    geometry = dataset_geometry(root, geometry)
    if not (root / "data" / geometry).is_dir():
        raise DatasetFolderError(f"{root} holds no {geometry} data (expected {root / 'data' / geometry}); is it a built dataset folder?")
    try:
        return datasets.load_dataset(str(root), geometry, split=split, cache_dir=cache_dir)
    except ValueError as error:  # datasets: unknown split
        raise DatasetFolderError(f"{root} ({geometry}): cannot read split {split!r}: {error}") from None


def condition_names(split: datasets.Dataset) -> list[str]:
    """Condition of every example by name (the column may be a string or a ``ClassLabel``)."""
    feature = split.features["condition"]
    values = split["condition"]
    return [feature.int2str(v) for v in values] if isinstance(feature, datasets.ClassLabel) else list(values)


def normalise(batch: torch.Tensor, mean: tuple[float, ...], std: tuple[float, ...]) -> torch.Tensor:
    """uint8 (B, 3, H, W) -> float32 (B, 3, H, W): (x / 255 - mean) / std per channel."""
    mean_t = torch.tensor(mean, device=batch.device).view(1, -1, 1, 1)
    std_t = torch.tensor(std, device=batch.device).view(1, -1, 1, 1)
    return (batch.float() / 255.0 - mean_t) / std_t
