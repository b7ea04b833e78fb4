"""The paper's Table I of a build: from the per-frame counts recorded while building, or from the shards.

Both routes count the pixels of ``camera_label`` in one config (:func:`stats_geometry`) and give the
same table (tested); :func:`measure_table_one` is the check a user runs on a folder (``zod-sam stats``).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import pyarrow.parquet as pq

from ..geometry_names import SQUARE, dataset_geometry, geometry_of_kind
from ..stats import table_one
from ..taxonomy import CONDITIONS
from .work import BuildPlan


def stats_geometry(plan: BuildPlan) -> str:
    """The config Table I is measured on: the square one (``frames-384``) when built, else the first one."""
    return geometry_of_kind(plan.geometries, SQUARE, plan.build_config.geometry) or plan.geometries[0]


def table_one_of_records(built: Mapping[str, dict], geometry: str) -> dict[str, dict]:
    """Table I from the batch records of the built frames (frame id -> record), in frame order.

    Each record holds ``condition`` and ``camera_label_pixels[geometry]`` (pixels per label id).
    """
    return table_one((built[f]["condition"], built[f]["camera_label_pixels"][geometry]) for f in sorted(built))


def measure_table_one(out: str | Path, geometry: str = "frames-384") -> dict[str, dict]:
    """Table I measured from the built Parquet shards of ``geometry`` (decodes every ``camera_label``).

    Streams row groups, so memory stays flat. A default name reads the folder's config of its kind
    (:func:`..geometry_names.dataset_geometry`). Raises FileNotFoundError when the config was not built,
    GeometryError for a name the folder's manifest lacks.
    """
    from ..png import PngError, decode_png
    from ..stats import LabelMapError, label_pixel_counts

    geometry = dataset_geometry(out, geometry)
    shards = sorted((Path(out) / "data" / geometry).glob("*.parquet"))
    if not shards:
        raise FileNotFoundError(f"{out} holds no built {geometry} config (no data/{geometry}/*.parquet)")

    def frames():
        for shard in shards:
            parquet = pq.ParquetFile(shard)
            for group in range(parquet.num_row_groups):
                table = parquet.read_row_group(group, columns=["condition", "camera_label"])
                for condition, label in zip(table.column("condition").to_pylist(), table.column("camera_label").to_pylist()):
                    try:
                        counts = label_pixel_counts(decode_png(label and label["bytes"]))
                    except (PngError, LabelMapError) as error:
                        raise type(error)(f"{shard} (row group {group}): camera_label: {error}") from None
                    yield CONDITIONS[condition], counts  # condition: a ClassLabel id

    return table_one(frames())
