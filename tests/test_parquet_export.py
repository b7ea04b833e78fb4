"""Rows without ``datasets`` (examples_table) and Parquet shards as independent tasks (parquet.py)."""

from __future__ import annotations

import io
import json
import multiprocessing
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from zod_sam_dataset.builders.examples import examples_table
from zod_sam_dataset.builders.parquet import ROW_GROUP_ROWS, shard_tasks, write_shard
from zod_sam_dataset.builders.zod_schema import LABEL_INFO_KEY, label_info, rows_schema, zod_sam_features
from zod_sam_dataset.hashing import sha256_file
from zod_sam_dataset.pipeline import annotate_frame, render_examples
from zod_sam_dataset.predictors import make_predictor
from zod_sam_dataset.sources.zod import ZodSource
from zod_sam_dataset.taxonomy import CONDITIONS


@pytest.fixture(scope="module")
def examples(small_zod_tree, small_build_config) -> list[dict]:
    """frames-384 examples of the small tree, plus one without LiDAR and one with an empty sweep."""
    root, ids = small_zod_tree
    source = ZodSource(root, small_build_config.source, small_build_config.lidar)
    predictor = make_predictor(small_build_config.predictor)
    rows = []
    for frame_id in ids:
        frame = source.read(frame_id)
        rows.append(render_examples(frame, annotate_frame(frame, small_build_config, predictor), small_build_config, ("frames-384",))["frames-384"])
    no_lidar = dict(rows[0], frame_id="900000", lidar_label=None, lidar_image=None, lidar_points=None)
    empty_sweep = dict(rows[1], frame_id="900001", lidar_points=np.zeros((0, 5), np.float32))
    return rows + [no_lidar, empty_sweep]


def test_examples_table_equals_the_datasets_encoding(examples):
    """Our datasets-free table is what ``datasets`` makes of the same examples, once cast to the features
    (as ``load_dataset`` casts a shard); the shard schema carries the features and the label info."""
    import datasets
    from datasets.table import table_cast

    features = zod_sam_features()
    schema = rows_schema()
    ours = examples_table(examples, schema)
    assert not any(isinstance(field.type, pa.ExtensionType) for field in ours.schema)  # workers need no datasets
    written = io.BytesIO()
    pq.write_table(ours, written)
    assert datasets.Features.from_arrow_schema(pq.read_schema(io.BytesIO(written.getvalue()))) == features  # Array2D again
    assert json.loads(ours.schema.metadata[LABEL_INFO_KEY.encode()]) == json.loads(json.dumps(label_info()))
    rows = []
    for example in examples:
        row = dict(ours.slice(len(rows), 1).to_pylist()[0])  # our PNG bytes; the rest from the raw example
        raw = {k: v for k, v in example.items() if k not in ("image", "sam_label", "camera_label", "lidar_label", "lidar_image")}
        rows.append(features.encode_example({**row, **raw}))
    reference = datasets.Dataset.from_list(rows, features=features).data.table
    cast = table_cast(ours, features.arrow_schema)
    assert cast.schema.remove_metadata() == reference.schema.remove_metadata()
    for name in ours.column_names:
        assert cast.column(name).equals(reference.column(name)), name
    points = reference.column("lidar_points").combine_chunks()
    assert isinstance(points.type, datasets.features.features.Array2DExtensionType)
    assert ours.column("lidar_points").combine_chunks().equals(points.storage)
    assert ours.column("lidar_points")[len(examples) - 2].as_py() is None
    assert ours.column("lidar_points")[len(examples) - 1].as_py() == []
    assert ours.column("condition").to_pylist() == [CONDITIONS.index(e["condition"]) for e in examples]


def test_an_unknown_condition_is_refused(examples):
    with pytest.raises(ValueError, match="condition 'fog' is not one of day_fair"):
        examples_table([dict(examples[0], condition="fog")], rows_schema())


def _batches(examples, folder: Path, schema: pa.Schema, size: int) -> dict[str, str]:
    """Write ``examples`` as Arrow IPC batch files of ``size`` rows; returns frame id -> file."""
    batch_file = {}
    for start in range(0, len(examples), size):
        part = examples[start : start + size]
        path = folder / f"batch{start:03d}.arrow"
        with pa.OSFile(str(path), "wb") as sink, pa.ipc.new_file(sink, schema) as writer:
            writer.write_table(examples_table(part, schema))
        batch_file.update({e["frame_id"]: str(path) for e in part})
    return batch_file


def _folder_bytes(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.glob("*.parquet"))}


def test_shards_are_independent_tasks(examples, tmp_path):
    schema = rows_schema()
    many = [dict(examples[i % len(examples)], frame_id=f"{i:06d}") for i in range(23)]
    batch_file = _batches(many, tmp_path, schema, size=3)
    ids = [e["frame_id"] for e in many if int(e["frame_id"]) % 5 != 0]  # a split: rows spread over batches
    folders = {name: tmp_path / name for name in ("in_order", "reversed", "pool")}
    tasks = {name: shard_tasks(folder, schema, "train", ids, batch_file, rows_per_shard=10) for name, folder in folders.items()}
    for folder in folders.values():
        folder.mkdir()
    results = [write_shard(t) for t in tasks["in_order"]]
    reversed_results = [write_shard(t) for t in reversed(tasks["reversed"])]
    with multiprocessing.get_context("forkserver").Pool(2) as pool:
        pool_results = pool.map(write_shard, tasks["pool"])
    assert [Path(r.path).name for r in results] == ["train-00000-of-00002.parquet", "train-00001-of-00002.parquet"]
    assert _folder_bytes(folders["in_order"]) == _folder_bytes(folders["reversed"]) == _folder_bytes(folders["pool"])
    summary = [[(r.nbytes, r.size, r.sha256) for r in rs] for rs in (results, pool_results, reversed_results[::-1])]
    assert summary[0] == summary[1] == summary[2]
    read_ids = []
    for result in results:
        metadata = pq.read_metadata(result.path)
        assert [metadata.row_group(i).num_rows for i in range(metadata.num_row_groups)] in ([ROW_GROUP_ROWS, 2], [ROW_GROUP_ROWS])
        assert result.nbytes == sum(metadata.row_group(i).total_byte_size for i in range(metadata.num_row_groups))
        assert result.size == Path(result.path).stat().st_size and result.sha256 == sha256_file(result.path)
        codecs = {metadata.row_group(0).column(i).path_in_schema: metadata.row_group(0).column(i).compression for i in range(metadata.num_columns)}
        assert codecs["image.bytes"] == codecs["camera_label.bytes"] == "UNCOMPRESSED"  # PNG: already compressed
        assert codecs["lidar_points.list.element.list.element"] == codecs["frame_id"] == "ZSTD"
        read_ids += pq.read_table(result.path, columns=["frame_id"]).column("frame_id").to_pylist()
    assert read_ids == ids
    assert not list(tmp_path.rglob(".*.tmp"))
