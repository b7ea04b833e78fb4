"""The dataset folder: turn committed batches (:mod:`.work`) into the folder users load and the Hub serves.

Layout (``docs/format.md``): ``data/<config>/<split>-NNNNN-of-NNNNN.parquet`` (frames in sorted order,
fixed row-group size, no timestamps), ``README.md`` (the card, :mod:`.card`), ``figures/<frame>.png``,
``build_report.json`` and ``manifest.json``. Each Parquet shard is an independent task (:mod:`.parquet`)
that streams its rows batch by batch, so memory does not grow with the number of frames and a build's
worker processes can write the shards in parallel.

:func:`assemble` runs the steps in order, for any dataset (its :class:`.recipe.DatasetRecipe` gives the
parts that differ): collect the batch records, sort built from skipped frames, assign the splits (the
recipe's), write the shards, copy the figures, the recipe's sections (Table I or the refinement summary,
its figures, the card), write the build report, the card and last the manifest (so a folder with a
manifest is complete).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa

from ..atomic import write_atomic
from ..filetree import remove_tree
from ..splits import SPLITS
from ..version import DatasetVersion
from .manifest import MANIFEST_FORMAT, MANIFEST_NAME, dump_json, hash_outputs, software_versions, thread_counts
from .parquet import ShardTask, shard_tasks, write_shard
from .recipe import Assembled, DatasetRecipe
from .work import BuildError, BuildPlan, batch_stem, done_batches, figure_name, read_batch_records

REPORT_NAME = "build_report.json"
CARD_NAME = "README.md"
OUTPUT_NAMES = ("data", "figures", CARD_NAME, REPORT_NAME, MANIFEST_NAME)

#: (work dir, batch stem, the batch's frame records) of one committed batch.
Batch = tuple[Path, str, list[dict]]


def collect_records(plan: BuildPlan, work_dirs: Sequence[Path]) -> list[Batch]:
    """(work dir, batch stem, records) of every planned batch, in frame order.

    Raises BuildError when a batch is missing from all ``work_dirs`` (e.g. a shard not built yet).
    """
    found: dict[str, Path] = {}
    for work in work_dirs:
        for stem in done_batches(work):
            found.setdefault(stem, work)
    result, missing = [], []
    for batch in plan.batches():
        stem = batch_stem(batch)
        if stem not in found:
            missing.append(stem)
            continue
        result.append((found[stem], stem, read_batch_records(found[stem], stem)))
    if missing:
        raise BuildError(f"{len(missing)} frame batch(es) not built yet (first: frames {missing[0].replace('_', '..')}); build the missing shards or --resume")
    return result


def partition_records(out: Path, plan: BuildPlan, batches: Sequence[Batch]) -> tuple[dict[str, dict], list[dict]]:
    """The built frames (frame id -> record) and the skipped ones (frame id, reason, file).

    Raises BuildError, after writing a report that lists the reasons, when no frame was built.
    """
    records = [r for _, _, recs in batches for r in recs]
    built = {r["frame_id"]: r for r in records if r["status"] == "built"}
    skipped = [{k: r[k] for k in ("frame_id", "reason", "file")} for r in records if r["status"] == "skipped"]
    if not built:
        write_atomic(out / REPORT_NAME, dump_json({"planned": len(plan.frame_ids), "built": 0, "skipped": skipped}))
        raise BuildError(f"none of the {len(plan.frame_ids)} frames could be built; reasons in {out / REPORT_NAME}")
    return built, skipped


@dataclass(frozen=True)
class WrittenShards:
    """What the Parquet shards of a folder add up to.

    Attributes:
        split_bytes: config -> split -> uncompressed bytes of its rows.
        download_sizes: config -> bytes of its files on disk.
        digests: shard path relative to the folder (POSIX) -> sha256.
    """

    split_bytes: dict[str, dict[str, int]]
    download_sizes: dict[str, int]
    digests: dict[str, str]


def _shard_tasks(out: Path, geometry: str, batches: Sequence[Batch], splits: dict[str, str], schema: pa.Schema) -> list[tuple[str, ShardTask]]:
    """(split, task) for every Parquet shard of ``data/<geometry>/``, splits in SPLITS order."""
    folder = out / "data" / geometry
    folder.mkdir(parents=True, exist_ok=True)
    batch_file = {
        record["frame_id"]: str(work / "batches" / f"{stem}.{geometry}.arrow")
        for work, stem, records in batches
        for record in records
        if record["status"] == "built"
    }
    tasks = []
    for split in SPLITS:
        frame_ids = sorted(f for f, s in splits.items() if s == split)
        if frame_ids:
            tasks += [(split, task) for task in shard_tasks(folder, schema, split, frame_ids, batch_file)]
    return tasks


def write_shards(
    out: Path,
    plan: BuildPlan,
    batches: Sequence[Batch],
    splits: dict[str, str],
    map_tasks: Callable[[Callable, Iterable], Iterable],
    schema: pa.Schema,
) -> WrittenShards:
    """Write ``data/<config>/`` for every config of the plan (replacing old shards) through ``map_tasks``;
    ``schema``: of the rows (the recipe's)."""
    remove_tree(out / "data")
    tasks = [(geometry, split, task) for geometry in plan.geometries for split, task in _shard_tasks(out, geometry, batches, splits, schema)]
    split_bytes = {g: {s: 0 for s in SPLITS if s in splits.values()} for g in plan.geometries}
    sizes, digests = dict.fromkeys(plan.geometries, 0), {}
    for (geometry, split, _), shard in zip(tasks, map_tasks(write_shard, [task for _, _, task in tasks])):
        split_bytes[geometry][split] += shard.nbytes
        sizes[geometry] += shard.size
        digests[Path(shard.path).relative_to(out).as_posix()] = shard.sha256
    return WrittenShards(split_bytes, sizes, digests)


def copy_figures(out: Path, plan: BuildPlan, work_dirs: Sequence[Path], built: dict[str, dict]) -> list[str]:
    """Copy the pipeline figures of the plan's built figure frames into ``figures/``; their relative paths."""
    remove_tree(out / "figures")
    figures = []
    for frame_id in plan.figure_frames:
        if frame_id not in built:
            continue
        source = next((w / "figures" / figure_name(frame_id) for w in work_dirs if (w / "figures" / figure_name(frame_id)).is_file()), None)
        if source is not None:
            target = out / "figures" / source.name
            write_atomic(target, source.read_bytes())
            figures.append(target.relative_to(out).as_posix())
    return figures


def write_manifest(
    out: Path,
    plan: BuildPlan,
    version: DatasetVersion,
    built: dict[str, dict],
    skipped: list[dict],
    outputs: dict[str, str],
    input_digests_extra: dict[str, str],
    runtime: Sequence[dict] = (),
) -> None:
    """Write ``manifest.json``: the build's identity and version, software, inputs, weights and every output's sha256.

    ``runtime``: the run-time settings of the runs whose batches the folder holds (one per work folder).
    """
    inputs = dict(input_digests_extra)
    for record in built.values():
        inputs.update(record["inputs"])
    manifest = {
        "format": MANIFEST_FORMAT,
        "dataset": plan.dataset,
        "fingerprint": plan.fingerprint,
        "identity": plan.identity,
        "dataset_version": version.label,
        "config": json.loads(plan.config),
        "geometries": list(plan.geometries),
        "split_mode": plan.split_mode,
        "synthetic": plan.synthetic,
        "frames": {"planned": len(plan.frame_ids), "built": len(built), "skipped": len(skipped)},
        "versions": software_versions(),
        "threads": thread_counts(uses_torch=json.loads(plan.config)["predictor"]["backend"] == "sam"),
        "runtime": list(runtime),
        "inputs": dict(sorted(inputs.items())),
        "weights": dict(sorted(plan.weights.items())),
        "outputs": dict(sorted(outputs.items())),
    }
    write_atomic(out / MANIFEST_NAME, dump_json(manifest))


def assemble(
    recipe: DatasetRecipe,
    out: str | Path,
    plan: BuildPlan,
    work_dirs: Sequence[Path],
    input_digests_extra: dict[str, str] | None = None,
    *,
    map_tasks: Callable[[Callable, Iterable], Iterable] = map,
    runtime: Sequence[dict] = (),
) -> dict:
    """Write the dataset folder ``out`` of ``recipe``'s dataset from the committed batches in ``work_dirs``;
    returns the report.

    ``input_digests_extra`` adds inputs read outside the frames (the index json), path -> sha256;
    ``runtime`` the run-time records of the runs (manifest ``runtime``).
    ``map_tasks`` is an ordered map that writes the Parquet shards (the builtin, or a process pool's
    ``imap``: shards are independent files, so the folder does not depend on it).
    """
    out = Path(out)
    batches = collect_records(plan, work_dirs)
    built, skipped = partition_records(out, plan, batches)
    splits = recipe.split_frames(plan, built)
    counts = {s: sum(1 for v in splits.values() if v == s) for s in SPLITS}
    shards = write_shards(out, plan, batches, splits, map_tasks, recipe.rows_schema())
    figures = copy_figures(out, plan, work_dirs, built)
    version = DatasetVersion.of_build(plan.fingerprint)
    assembled = Assembled(built, skipped, counts, shards.split_bytes, shards.download_sizes, figures, version, REPORT_NAME)
    sections = recipe.sections(out, plan, assembled)
    report = {
        "planned": len(plan.frame_ids),
        "built": len(built),
        "skipped": skipped,
        "notes": {frame_id: r["notes"] for frame_id, r in sorted(built.items()) if r.get("notes")},  # built, with problems
        "splits": counts,
        **sections.report,
    }
    write_atomic(out / REPORT_NAME, dump_json(report))
    write_atomic(out / CARD_NAME, sections.card.encode("utf-8"))
    outputs = {**shards.digests, **hash_outputs(out, figures + [*sections.files, REPORT_NAME, CARD_NAME])}
    write_manifest(out, plan, version, built, skipped, outputs, input_digests_extra or {}, runtime)
    return report
