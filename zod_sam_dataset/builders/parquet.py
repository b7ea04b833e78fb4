"""The Parquet shards of a dataset folder, one file per task, from committed batch tables (no ``datasets``).

A split of a config is cut into shards of ``ROWS_PER_SHARD`` rows in frame order; each shard is a
:class:`ShardTask` that names the batch files holding its rows, so shards can be written in any order
by any process (:func:`write_shard`) and the folder is the same. Row groups hold exactly
``ROW_GROUP_ROWS`` rows (the last one of a shard may be short), pages carry statistics for ``frame_id``
only and no timestamps are written, so equal rows give equal bytes. Columns are zstd-compressed (level 1)
except the PNG bytes.
"""

from __future__ import annotations

import io
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from ..atomic import replacing
from ..hashing import sha256_file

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
    """The shard's rows, one table per source batch: zero-copy slices of the memory-mapped batch file.

    Cast to the task's schema: where ``datasets`` is imported, ``lidar_points`` reads back as its
    ``Array2D`` extension type, the schema holds its storage type (:func:`.schema.storage_schema`).
    """
    for file, frame_ids in task.sources:
        with pa.memory_map(file, "r") as source:
            table = pa.ipc.open_file(source).read_all().cast(task.schema)
        rows = np.flatnonzero(pc.is_in(table.column("frame_id"), pa.array(frame_ids, pa.string())).to_numpy(zero_copy_only=False))
        runs = np.split(rows, np.flatnonzero(np.diff(rows) != 1) + 1)  # consecutive row indices
        yield pa.concat_tables([table.slice(int(run[0]), len(run)) for run in runs if len(run)])


def _codecs(schema: pa.Schema) -> dict[str, str]:
    """Parquet leaf column path -> codec: zstd, except raw binary leaves (the PNG bytes).

    PNG bytes do not compress further: zstd on them took a third of a shard's write time for 0.2 % of
    its size, while the LiDAR points shrink by 14 %.
    """
    buffer = io.BytesIO()
    pq.write_table(schema.empty_table(), buffer)
    parquet_schema = pq.read_metadata(io.BytesIO(buffer.getvalue())).schema
    leaves = [parquet_schema.column(i) for i in range(len(parquet_schema))]
    return {c.path: "none" if c.physical_type == "BYTE_ARRAY" and c.logical_type.type == "NONE" else "zstd" for c in leaves}


@dataclass(frozen=True)
class WrittenShard:
    """A written shard: its path, the uncompressed bytes of its row groups (the card's ``num_bytes``),
    its size on disk and its sha256 (for the manifest, computed by the process that wrote it)."""

    path: str
    nbytes: int
    size: int
    sha256: str


def write_shard(task: ShardTask) -> WrittenShard:
    """Write ``task``'s Parquet file (through a temporary name, replaced into place when complete)."""
    path = Path(task.path)
    with replacing(path) as tmp:
        rest = task.schema.empty_table()  # rows short of a full row group
        codecs = _codecs(task.schema)
        levels = {path: 1 for path, codec in codecs.items() if codec == "zstd"}
        with pq.ParquetWriter(
            tmp, task.schema, compression=codecs, compression_level=levels, use_dictionary=False, write_statistics=["frame_id"]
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
        digest = sha256_file(tmp)
    return WrittenShard(task.path, nbytes, path.stat().st_size, digest)
