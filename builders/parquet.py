"""The Parquet shards of a dataset folder, one file per task, from committed batch tables (no ``datasets``).

A split of a config is cut into shards of ``ROWS_PER_SHARD`` rows in frame order; each shard is a
:class:`ShardTask` that names the batch files holding its rows, so shards can be written in any order
by any process (:func:`write_shard`) and the folder is the same. Row groups hold exactly
``ROW_GROUP_ROWS`` rows (the last one of a shard may be short), pages carry statistics for ``frame_id``
only and no timestamps are written, so equal rows give equal bytes.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

ROWS_PER_SHARD = 128
ROW_GROUP_ROWS = 8


@dataclass(frozen=True)
class ShardTask:
    """One Parquet file to write.

    Attributes:
        path: the shard's final path (``data/<config>/<split>-NNNNN-of-NNNNN.parquet``).
        schema: the Arrow schema of the rows.
        sources: (Arrow IPC batch file, frame ids to take from it) pairs, in frame order.
    """

    path: str
    schema: pa.Schema
    sources: tuple[tuple[str, tuple[str, ...]], ...]


def shard_name(split: str, index: int, count: int) -> str:
    return f"{split}-{index:05d}-of-{count:05d}.parquet"


def shard_tasks(
    folder: Path,
    schema: pa.Schema,
    split: str,
    frame_ids: Sequence[str],
    batch_file: Mapping[str, str],
    rows_per_shard: int = ROWS_PER_SHARD,
) -> list[ShardTask]:
    """The shards of one split: ``frame_ids`` (sorted) cut into ``rows_per_shard`` rows each.

    ``batch_file`` maps every frame id to the batch file that holds its row.
    """
    count = max(1, math.ceil(len(frame_ids) / rows_per_shard))
    tasks = []
    for index in range(count):
        sources: list[tuple[str, list[str]]] = []
        for frame_id in frame_ids[index * rows_per_shard : (index + 1) * rows_per_shard]:
            if not sources or sources[-1][0] != batch_file[frame_id]:
                sources.append((batch_file[frame_id], []))
            sources[-1][1].append(frame_id)
        path = folder / shard_name(split, index, count)
        tasks.append(ShardTask(str(path), schema, tuple((file, tuple(ids)) for file, ids in sources)))
    return tasks


def _rows(task: ShardTask) -> Iterator[pa.Table]:
    """The shard's rows, one table per source batch (memory-mapped, so nothing is held for long)."""
    for file, frame_ids in task.sources:
        with pa.memory_map(file, "r") as source:
            table = pa.ipc.open_file(source).read_all()
        yield table.filter(pc.is_in(table.column("frame_id"), pa.array(frame_ids, pa.string())))


def write_shard(task: ShardTask) -> tuple[str, int]:
    """Write ``task``'s Parquet file (through a temporary name); returns (path, uncompressed bytes).

    The uncompressed bytes of the row groups are the dataset card's ``num_bytes``.
    """
    path = Path(task.path)
    tmp = path.with_name(f".{path.name}.tmp")
    rest = task.schema.empty_table()  # rows short of a full row group
    with pq.ParquetWriter(
        tmp, task.schema, compression="zstd", compression_level=1, use_dictionary=False, write_statistics=["frame_id"]
    ) as writer:
        for table in _rows(task):
            buffered = pa.concat_tables([rest, table])
            full = buffered.num_rows - buffered.num_rows % ROW_GROUP_ROWS
            for start in range(0, full, ROW_GROUP_ROWS):
                writer.write_table(buffered.slice(start, ROW_GROUP_ROWS))
            rest = buffered.slice(full)
        if rest.num_rows:
            writer.write_table(rest)
    metadata = pq.read_metadata(tmp)
    nbytes = sum(metadata.row_group(i).total_byte_size for i in range(metadata.num_row_groups))
    os.replace(tmp, path)
    return task.path, nbytes
