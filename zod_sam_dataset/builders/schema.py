"""The Arrow schema of a dataset's rows, as build workers write them, and the column conventions every
dataset shares (the LiDAR point fields, the ``ClassLabel`` columns); no dataset of its own.

``datasets.Features`` become a plain Arrow schema whose extension types (``Array2D``) are stored as
their storage types, so that workers unpickle the schema without importing ``datasets``.
"""

from __future__ import annotations

import json

import pyarrow as pa

from ..taxonomy import CONDITIONS

#: The fields of a ``lidar_points`` row (a ``datasets.Array2D`` of shape (None, 5), float32).
POINT_FIELDS: tuple[str, ...] = ("u", "v", "x", "y", "z")
#: ``ClassLabel`` columns: name -> class names in id order (the string of an example is stored as its id).
CLASS_LABEL_COLUMNS: dict[str, tuple[str, ...]] = {"condition": CONDITIONS}


def _storage_field(field: pa.Field) -> pa.Field:
    """``field`` with an extension type replaced by its storage type plus the two field-metadata keys that
    Arrow itself writes for an extension type: files written with it read back as the extension type
    wherever ``datasets`` (which registers ``Array2D``) is imported."""
    if not isinstance(field.type, pa.ExtensionType):
        return field
    extension = {b"ARROW:extension:name": field.type.extension_name.encode(), b"ARROW:extension:metadata": field.type.__arrow_ext_serialize__()}
    return field.with_type(field.type.storage_type).with_metadata(extension)


def storage_schema(features, info_key: str, info: dict) -> pa.Schema:
    """The Arrow schema of the rows a build writes (batch files and Parquet shards) for ``features``.

    Each extension type (``Array2D``) becomes its storage type (:func:`_storage_field`), so that build
    workers unpickle the schema without importing ``datasets``; the metadata keeps the features
    (``huggingface``, from which ``datasets`` takes them, with or without the card) and adds ``info``
    (the label ids and names) as JSON under ``info_key``.
    """
    schema = features.arrow_schema
    return pa.schema([_storage_field(f) for f in schema], metadata={**schema.metadata, info_key: json.dumps(info)})
