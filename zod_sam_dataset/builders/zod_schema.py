"""The ZOD-SAM columns: ``datasets`` features, label ids and names, the Arrow schema of the rows (a leaf:
``datasets`` is imported only where the features are made, so build workers need not import it)."""

from __future__ import annotations

import json

import pyarrow as pa

from ..prompts import DROP_REASONS
from ..taxonomy import CONDITIONS, LABEL_NAMES, id2label, training_class_remaps
from ..triage.signals import SIGNAL_FIELDS
from .schema import CLASS_LABEL_COLUMNS, POINT_FIELDS, storage_schema

DEFAULT_GEOMETRY = "frames-768"

DESCRIPTION = (
    "ZOD-SAM: dense segmentation labels for the Zenseact Open Dataset front camera, made from the 2D "
    "object boxes with Segment Anything (priority-fused vehicle / sign / cyclist / pedestrian masks), "
    "plus camera-only and LiDAR-only label maps, the LiDAR image and the projected LiDAR points."
)


#: The columns that hold ZOD-SAM label ids (:func:`label_info`'s ``id2label``); ``prompts.label`` is a ClassLabel.
LABEL_COLUMNS: tuple[str, ...] = ("sam_label", "camera_label", "lidar_label", "prompts.label", "unprompted.label")
#: Schema metadata key of :func:`label_info` in every Parquet shard.
LABEL_INFO_KEY = "zod_sam"


def label_info() -> dict:
    """The label ids and names, machine-readable: what the dataset card and every shard's schema carry.

    ``{"id2label": {id: name}, "label_columns": [...], "conditions": [...], "training_presets":
    {preset: {"classes", "weights", "ignore_ids", "remap": {dataset id: training index}}}}``
    (:func:`..taxonomy.training_class_remaps`; ignored ids map to 255). ``Image`` features cannot
    carry class names, so the label maps' names live here; ``condition`` and ``prompts.label`` are
    also ``ClassLabel`` features with these names.
    """
    return {
        "id2label": id2label("zod"),
        "label_columns": list(LABEL_COLUMNS),
        "conditions": list(CONDITIONS),
        "training_presets": training_class_remaps("zod"),
    }


def description() -> str:
    """The builder's ``DatasetInfo.description``: :data:`DESCRIPTION` and the label ids (JSON)."""
    return f"{DESCRIPTION} Label ids of {', '.join(LABEL_COLUMNS)}: {json.dumps(id2label('zod'))}."


def zod_sam_features():
    """The columns of docs/format.md ("Columns"), identical for both geometries.

    ``condition`` is a ``ClassLabel`` (names :data:`..taxonomy.CONDITIONS`, so ``train_test_split(
    stratify_by_column="condition")`` works); ``lidar_points`` an ``Array2D`` of (K, 5) float32 rows
    u, v, x, y, z (K varies per frame); each ``prompts`` record holds the prompt's quality signals
    (:data:`..triage.signals.SIGNAL_FIELDS`, null where one does not apply; docs/format.md "Columns");
    ``unprompted`` lists the annotated boxes of prompted classes that founded no prompt, with why
    (``reason``: :data:`..prompts.DROP_REASONS`).
    """
    import datasets

    return datasets.Features(
        {
            "frame_id": datasets.Value("string"),
            "condition": datasets.ClassLabel(names=list(CLASS_LABEL_COLUMNS["condition"])),
            "time_of_day": datasets.Value("string"),
            "scraped_weather": datasets.Value("string"),
            "image": datasets.Image(),
            "sam_label": datasets.Image(),
            "camera_label": datasets.Image(),
            "lidar_label": datasets.Image(),
            "lidar_image": datasets.Image(),
            "lidar_points": datasets.Array2D(shape=(None, len(POINT_FIELDS)), dtype="float32"),
            "prompts": datasets.List(
                {
                    "box": datasets.List(datasets.Value("float32"), length=4),
                    "label": datasets.ClassLabel(names=list(LABEL_NAMES)),
                    "score": datasets.Value("float32"),
                    **{name: datasets.Value("float32") for name in SIGNAL_FIELDS if name not in ("score", "depth_points")},
                    "depth_points": datasets.Value("int32"),
                }
            ),
            "unprompted": datasets.List(
                {
                    "box": datasets.List(datasets.Value("float32"), length=4),
                    "label": datasets.ClassLabel(names=list(LABEL_NAMES)),
                    "reason": datasets.ClassLabel(names=list(DROP_REASONS)),
                }
            ),
        }
    )


def rows_schema() -> pa.Schema:
    """The Arrow schema of ZOD-SAM rows: :func:`storage_schema` of :func:`zod_sam_features` with
    :func:`label_info` under :data:`LABEL_INFO_KEY`."""
    return storage_schema(zod_sam_features(), LABEL_INFO_KEY, label_info())
