"""The Iseauto-SAM columns: ``datasets`` features, label ids and names, the Arrow schema of the rows (a leaf)."""

from __future__ import annotations

import pyarrow as pa

from ..taxonomy import ISEAUTO_CONDITIONS, id2label, training_class_remaps
from .schema import POINT_FIELDS, storage_schema

DATASET = "iseauto-sam"
LABEL_COLUMNS: tuple[str, ...] = ("manual_label", "refined_label")

DESCRIPTION = (
    "Iseauto-SAM: the Iseauto camera-LiDAR recordings (day/night, fair/rain) with their manual vehicle/human "
    "labels refined at the object edges by Segment Anything (docs/method.md section 8); the manual map, the "
    "refined map, the per-frame change counts, the LiDAR image and the projected LiDAR points."
)



def iseauto_sam_features():
    """The ``datasets.Features`` of both geometries (``datasets`` imported here: workers never call it)."""
    import datasets

    return datasets.Features(
        {
            "frame_id": datasets.Value("string"),
            "condition": datasets.ClassLabel(names=list(ISEAUTO_CONDITIONS)),
            "image": datasets.Image(),
            "manual_label": datasets.Image(),
            "refined_label": datasets.Image(),
            "lidar_image": datasets.Image(),
            "lidar_points": datasets.Array2D(shape=(None, len(POINT_FIELDS)), dtype="float32"),
            "refine_changes": {"added": datasets.Value("int64"), "removed": datasets.Value("int64")},
        }
    )


def rows_schema() -> pa.Schema:
    """The Arrow schema of the rows (:func:`.schema.storage_schema`, with :func:`label_info` under ``iseauto-sam``)."""
    return storage_schema(iseauto_sam_features(), DATASET, label_info())


def label_info() -> dict:
    """The label ids and names of Iseauto-SAM, machine-readable (as :func:`.zod_schema.label_info`): the
    card and every shard's schema carry it."""
    return {
        "id2label": id2label("iseauto"),
        "label_columns": list(LABEL_COLUMNS),
        "conditions": list(ISEAUTO_CONDITIONS),
        "training_presets": training_class_remaps("iseauto"),
    }
