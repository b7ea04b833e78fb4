"""Frames to encoded rows without ``datasets``: the per-frame loop, PNG encoding and a batch's Arrow table.

Build workers import this module, not ``datasets`` (whose import costs most of a worker's start-up);
the Arrow schema they write comes from :func:`.zod_sam.rows_schema` in the main process: the storage
types of the ``datasets`` features, no extension types, so that unpickling it needs no ``datasets``.
The table :func:`examples_table` makes, cast to the features, equals
``Dataset.from_list([features.encode_example(e) ...], features)`` (tested); it is built column-wise:
the LiDAR points go from numpy to Arrow without Python floats.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import pyarrow as pa

from ..config import ZodBuildConfig
from ..geometry_names import GEOMETRIES
from ..pipeline import FrameAnnotation, annotate_frame, render_examples
from ..predictors import FrameBatchingPredictor, MaskPredictor
from ..sources.frame import FrameError, RawFrame
from .schema import CLASS_LABEL_COLUMNS, POINT_FIELDS

_UNFILTERED = [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]
#: OpenCV ``imencode`` parameters of each image column. The camera image keeps libpng's adaptive row
#: filters (photos need them) at level 3 (faster to encode than 6 for a few % more bytes). The LiDAR
#: image (sparse) and the label maps (piecewise constant) are written unfiltered, which encodes faster;
#: label maps at level 6, small either way. Times and bytes of each choice: ``png`` in
#: ``benchmarks/bench_choices.py``.
PNG_PHOTO = [cv2.IMWRITE_PNG_COMPRESSION, 3]
PNG_PARAMS: dict[str, list[int]] = {
    "image": PNG_PHOTO,
    "lidar_image": [cv2.IMWRITE_PNG_COMPRESSION, 3, *_UNFILTERED],
    **dict.fromkeys(("sam_label", "camera_label", "lidar_label"), [cv2.IMWRITE_PNG_COMPRESSION, 6, *_UNFILTERED]),
}
IMAGE_COLUMNS: tuple[str, ...] = tuple(PNG_PARAMS)
POINTS_COLUMN = "lidar_points"


@dataclass(frozen=True)
class FrameOutcome:
    """What became of one frame.

    Attributes:
        frame_id: the 6-digit id.
        examples: geometry name -> example dict (the columns, arrays unencoded); None when skipped.
        error: the FrameError that skipped the frame, else None.
        frame: the raw frame (None when it could not be read).
        annotation: prompts and fused map (None when skipped).
    """

    frame_id: str
    examples: dict[str, dict[str, Any]] | None
    error: FrameError | None = None
    frame: RawFrame | None = None
    annotation: FrameAnnotation | None = None


def read_in_groups(read_frame: Callable[[str], Any], frame_ids: Iterable[str], predictor: MaskPredictor) -> Iterator[tuple[str, Any, FrameError | None]]:
    """Read ``frame_ids`` in order, ``encoder_batch`` frames at a time, announcing each group's images to
    the predictor (:class:`..predictors.FrameBatchingPredictor`), so that a model backend embeds them in
    one encoder forward; one frame at a time for the other predictors.

    Yields ``(frame_id, frame, None)``, or ``(frame_id, None, error)`` for a frame that cannot be read.
    """
    batching = isinstance(predictor, FrameBatchingPredictor)
    ids = list(frame_ids)
    size = predictor.encoder_batch if batching else 1
    for start in range(0, len(ids), size):
        group = []
        for frame_id in ids[start : start + size]:
            try:
                group.append((frame_id, read_frame(frame_id), None))
            except FrameError as error:
                group.append((frame_id, None, error))
        if batching:
            predictor.set_frames([frame.image for _, frame, _ in group if frame is not None])
        yield from group


def generate_frames(
    read_frame,
    frame_ids: Iterable[str],
    config: ZodBuildConfig,
    predictor: MaskPredictor,
    geometries: Sequence[str] = GEOMETRIES,
) -> Iterator[FrameOutcome]:
    """Run the pipeline over ``frame_ids`` in the given order, one :class:`FrameOutcome` per frame.

    Args:
        read_frame: ``frame_id -> RawFrame`` (e.g. ``ZodSource.read``); raises FrameError.
        frame_ids: ids to process (read in groups: :func:`read_in_groups`).
        config: the build config.
        predictor: the mask predictor (prompts and masks are computed once per frame, every geometry
            is rendered from them).
        geometries: which geometries to render (:func:`..geometry_names.geometry_kind`).

    A bad frame yields an outcome with ``error`` set instead of raising, so a build goes on.
    """
    for frame_id, frame, error in read_in_groups(read_frame, frame_ids, predictor):
        if error is None:
            try:
                annotation = annotate_frame(frame, config, predictor)
                examples = render_examples(frame, annotation, config, geometries)
            except FrameError as frame_error:
                error = frame_error
        if error is not None:
            yield FrameOutcome(frame_id, None, error, frame)
            continue
        yield FrameOutcome(frame_id, examples, None, frame, annotation)


def class_ids_present(example: Mapping[str, Any]) -> list[int]:
    """Sorted object label ids (2..5) among an example's prompts."""
    return sorted({int(p["label"]) for p in example["prompts"]})


def png_bytes(array: np.ndarray, params: list[int]) -> bytes:
    """PNG bytes of an (H, W) uint8 map or an (H, W, 3) uint8 RGB image with OpenCV ``imencode`` ``params``.

    Deterministic: equal pixels and parameters give equal bytes.
    """
    pixels = cv2.cvtColor(array, cv2.COLOR_RGB2BGR) if array.ndim == 3 else array
    ok, data = cv2.imencode(".png", pixels, params)
    if not ok:
        raise ValueError(f"PNG encoding failed for an array of shape {array.shape}")
    return data.tobytes()


def _image_cells(column: str, arrays: Sequence[np.ndarray | None]) -> list[dict[str, Any] | None]:
    """Datasets ``Image`` cells ``{"bytes": PNG, "path": None}`` of one column (None stays None)."""
    return [None if a is None else {"bytes": png_bytes(a, PNG_PARAMS[column]), "path": None} for a in arrays]


def _points_array(points: Sequence[np.ndarray | None], type_: pa.DataType) -> pa.Array:
    """The ``Array2D(shape=(None, 5), dtype="float32")`` storage, ``list<list<float32>>``, of per-row
    (K, 5) float32 arrays (None -> null; every inner list holds the 5 ``POINT_FIELDS``)."""
    width = len(POINT_FIELDS)
    present = [np.asarray(p, dtype=np.float32).reshape(-1, width) for p in points if p is not None]
    lengths = np.array([0 if p is None else len(p) for p in points], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int32)
    flat = np.concatenate(present).reshape(-1) if present else np.zeros(0, np.float32)
    point_offsets = np.arange(0, len(flat) + 1, width, dtype=np.int32)
    rows = pa.ListArray.from_arrays(pa.array(point_offsets), pa.array(flat, type_.value_type.value_type), type=type_.value_type)
    nulls = pa.array([p is None for p in points], pa.bool_())
    return pa.ListArray.from_arrays(pa.array(offsets), rows, type=type_, mask=nulls)


def _class_ids(column: str, values: Sequence[str]) -> list[int]:
    """The ``ClassLabel`` ids of a column's names; ValueError naming an unknown one."""
    names = CLASS_LABEL_COLUMNS[column]
    unknown = sorted(set(values) - set(names))
    if unknown:
        raise ValueError(f"{column} {unknown[0]!r} is not one of {', '.join(names)}")
    return [names.index(v) for v in values]


def examples_table(examples: Sequence[Mapping[str, Any]], schema: pa.Schema) -> pa.Table:
    """The Arrow table of ``examples`` (dicts of :func:`..pipeline.render_examples`) in ``schema``.

    Image columns become PNG ``{"bytes", "path": None}`` cells (``PNG_PARAMS``), LiDAR points a
    list of float32 rows of 5, ``ClassLabel`` columns their ids, the rest is converted by pyarrow to the
    schema's types.
    """
    columns = []
    for field in schema:
        values = [example[field.name] for example in examples]
        if field.name in IMAGE_COLUMNS:
            columns.append(pa.array(_image_cells(field.name, values), field.type))
        elif field.name == POINTS_COLUMN:
            columns.append(_points_array(values, field.type))
        elif field.name in CLASS_LABEL_COLUMNS:
            columns.append(pa.array(_class_ids(field.name, values), field.type))
        else:
            columns.append(pa.array(values, field.type))
    return pa.Table.from_arrays(columns, schema=schema)
