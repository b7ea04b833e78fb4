"""Fast torch reading of a built split: PNG cells decoded by OpenCV instead of PIL.

``datasets`` decodes ``Image`` columns with PIL and then copies them into tensors, which is slower
than a PNG folder read with a faster decoder (``benchmarks/bench_build.py``). :func:`with_torch_images`
keeps the Parquet/Arrow storage and decodes the same PNG bytes with ``cv2.imdecode``, giving the tensors
of ``with_format("torch", dtype=torch.uint8)``: (C, H, W) uint8, C = 3 (RGB) or 1 (label maps).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import datasets
import numpy as np
import torch


def png_to_tensor(data: bytes) -> torch.Tensor:
    """PNG bytes -> (C, H, W) uint8 tensor (RGB channel order); ValueError when they do not decode."""
    array = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if array is None:
        raise ValueError("bytes are not a decodable PNG image")
    if array.ndim == 2:
        return torch.from_numpy(array[None])
    return torch.from_numpy(cv2.cvtColor(array, cv2.COLOR_BGR2RGB).transpose(2, 0, 1).copy())


def with_torch_images(dataset: datasets.Dataset, columns: Sequence[str] | None = None) -> datasets.Dataset:
    """``dataset`` restricted to ``columns`` (default: all) with its ``Image`` columns as uint8 tensors.

    Image columns yield (C, H, W) uint8 tensors (a missing image stays None); other columns come as
    ``datasets`` gives them without a format (Python values). Indexing and ``DataLoader`` work as usual.
    Raises KeyError for a column the dataset lacks.
    """
    names = list(dataset.column_names if columns is None else columns)
    missing = [c for c in names if c not in dataset.features]
    if missing:
        raise KeyError(f"no column {missing[0]!r}; the dataset has {', '.join(dataset.column_names)}")
    images = [c for c in names if isinstance(dataset.features[c], datasets.Image)]
    raw = dataset.select_columns(names)
    for column in images:  # a features change only: the Arrow data are not rewritten
        raw = raw.cast_column(column, datasets.Image(decode=False))

    def decode(batch: dict) -> dict:
        return {c: [None if v is None else png_to_tensor(v["bytes"]) for v in batch[c]] if c in images else batch[c] for c in batch}

    return raw.with_transform(decode)
