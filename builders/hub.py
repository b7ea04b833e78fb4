"""Turn committed batches (:mod:`.work`) into a Hub-ready dataset folder.

Output (ARCHITECTURE.md): ``data/<config>/<split>-NNNNN-of-NNNNN.parquet`` (frames in sorted order,
fixed row-group size, no timestamps), ``README.md`` (card with YAML ``configs:``, ``dataset_info:``,
``license:``), ``figures/<frame>.png``, ``build_report.json`` and ``manifest.json``. Each Parquet shard
is an independent task (:mod:`.parquet`) that streams its rows batch by batch, so memory does not grow
with the number of frames and a build's worker processes can write the shards in parallel.
"""

from __future__ import annotations

import json
import shutil
import string
from collections.abc import Callable, Iterable, Sequence
from importlib import resources
from pathlib import Path

import datasets
import pyarrow.parquet as pq
import yaml

from .. import __version__
from ..splits import SPLITS, assign_splits
from ..stats import format_table, table_one
from .manifest import MANIFEST_FORMAT, MANIFEST_NAME, dump_json, hash_outputs, software_versions, thread_counts, write_atomic
from .parquet import ShardTask, shard_tasks, write_shard
from .work import BuildError, BuildPlan, batch_stem, done_batches, read_batch_records
from .zod_sam import CITATION, zod_sam_features
REPORT_NAME = "build_report.json"
OUTPUT_NAMES = ("data", "figures", "README.md", REPORT_NAME, MANIFEST_NAME)
LICENSE_REAL = "cc-by-sa-4.0"
LICENSE_SYNTHETIC = "mit"


def collect_records(plan: BuildPlan, work_dirs: Sequence[Path]) -> list[tuple[Path, str, list[dict]]]:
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


def _shard_tasks(out: Path, geometry: str, batches, splits: dict[str, str]) -> list[tuple[str, ShardTask]]:
    """(split, task) for every Parquet shard of ``data/<geometry>/``, splits in SPLITS order.

    ``batches`` are :func:`collect_records`' triples, ``splits`` maps frame id -> split.
    """
    schema = zod_sam_features().arrow_schema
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


def _front_matter(plan: BuildPlan, counts: dict[str, int], nbytes: dict[str, dict[str, int]], sizes: dict[str, int]) -> str:
    features = zod_sam_features()
    configs, infos = [], []
    for geometry in plan.geometries:
        entry = {"config_name": geometry}
        if geometry == "frames-768" or len(plan.geometries) == 1:
            entry["default"] = True
        entry["data_files"] = [
            {"split": s, "path": f"data/{geometry}/{s}-*.parquet"} for s in SPLITS if counts[s]
        ]
        configs.append(entry)
        split_dict = datasets.SplitDict()
        for s in SPLITS:
            if counts[s]:
                split_dict.add(datasets.SplitInfo(name=s, num_bytes=nbytes[geometry][s], num_examples=counts[s]))
        info = datasets.DatasetInfo(
            features=features, splits=split_dict, download_size=sizes[geometry], dataset_size=sum(nbytes[geometry].values())
        )
        infos.append({"config_name": geometry, **info._to_yaml_dict()})
    total = sum(counts.values())
    size_category = "n<1K" if total < 1000 else "1K<n<10K" if total < 10000 else "10K<n<100K"
    data = {
        "license": LICENSE_SYNTHETIC if plan.synthetic else LICENSE_REAL,
        "pretty_name": "ZOD-SAM",
        "task_categories": ["image-segmentation"],
        "task_ids": ["semantic-segmentation"],
        "size_categories": [size_category],
        "tags": ["autonomous-driving", "lidar", "segment-anything", "zod"],
        "configs": configs,
        "dataset_info": infos,
    }
    return yaml.safe_dump(data, sort_keys=False, allow_unicode=True).rstrip("\n")


def stats_geometry(plan: BuildPlan) -> str:
    """The config Table I is measured on: ``frames-384`` when built, else the first one."""
    return "frames-384" if "frames-384" in plan.geometries else plan.geometries[0]


def _render_card(plan, counts, nbytes, sizes, table, figures: list[str], skipped: int, built: int) -> str:
    template = string.Template((resources.files("zod_sam_dataset.cards") / "dataset_card.md").read_text(encoding="utf-8"))
    config = plan.build_config
    geometry_rows = {
        "frames-768": f"| `frames-768` | short side {config.geometry.output_short_side}, aspect kept (the released geometry) |",
        "frames-384": f"| `frames-384` | {config.geometry.square_size}x{config.geometry.square_size} squashed "
        "(what training and the paper's statistics use) |",
    }
    split_rows = ["| split | frames |", "|---|---:|"] + [f"| {s} | {counts[s]:,} |" for s in SPLITS]
    source_note = (
        "**This build is synthetic** (the embedded default: a small generated ZOD tree, not real recordings); "
        "build from real ZOD with `zod-sam build zod OUT --zod-root DIR`."
        if plan.synthetic
        else "Source: ZOD Frames (CC BY-SA 4.0); these labels are a derivative under the same license."
    )
    split_note = (
        "the published ZOD-SAM lists (`train.txt`, `validation.txt`, `test_<condition>.txt`)."
        if plan.split_mode == "curated"
        else f"seeded ({config.split_seed}) split {config.split_fractions}, stratified by condition and rarest object class."
    )
    return template.substitute(
        front_matter=_front_matter(plan, counts, nbytes, sizes),
        predictor=config.predictor.backend,
        source_note=source_note,
        package_version=__version__,
        fingerprint=plan.fingerprint,
        geometry_table="\n".join(geometry_rows[g] for g in plan.geometries),
        split_table="\n".join(split_rows),
        split_note=split_note,
        stats_config=stats_geometry(plan),
        stats_table=format_table(table),
        figures="\n".join(f"![pipeline figure {Path(f).stem}]({f})" for f in figures) or "(no figure: the first frames were skipped)",
        report_note=f"{built} frames built, {skipped} skipped (reasons in `{REPORT_NAME}`).",
        citation=CITATION,
    ).rstrip("\n") + "\n"


def assemble(
    out: str | Path,
    plan: BuildPlan,
    work_dirs: Sequence[Path],
    input_digests_extra: dict[str, str] | None = None,
    *,
    map_tasks: Callable[[Callable, Iterable], Iterable] = map,
) -> dict:
    """Write the dataset folder ``out`` from the committed batches in ``work_dirs``; returns the report.

    ``input_digests_extra`` adds inputs read outside the frames (the index json), path -> sha256.
    ``map_tasks`` is an ordered map that writes the Parquet shards (the builtin, or a process pool's
    ``imap``: shards are independent files, so the folder does not depend on it).
    """
    out = Path(out)
    batches = collect_records(plan, work_dirs)
    records = [r for _, _, recs in batches for r in recs]
    built = {r["frame_id"]: r for r in records if r["status"] == "built"}
    skipped = [{k: r[k] for k in ("frame_id", "reason", "file")} for r in records if r["status"] == "skipped"]
    if not built:
        write_atomic(out / REPORT_NAME, dump_json({"planned": len(plan.frame_ids), "built": 0, "skipped": skipped}))
        raise BuildError(f"none of the {len(plan.frame_ids)} frames could be built; reasons in {out / REPORT_NAME}")
    config = plan.build_config
    splits = assign_splits(
        {f: (r["condition"], r["classes"]) for f, r in built.items()},
        curated=plan.split_mode == "curated",
        fractions=config.split_fractions,
        seed=config.split_seed,
    )
    counts = {s: sum(1 for v in splits.values() if v == s) for s in SPLITS}
    for name in ("data", "figures"):
        shutil.rmtree(out / name, ignore_errors=True)
    tasks = [(geometry, split, task) for geometry in plan.geometries for split, task in _shard_tasks(out, geometry, batches, splits)]
    nbytes = {g: {s: 0 for s in SPLITS if counts[s]} for g in plan.geometries}
    sizes, shard_digests = dict.fromkeys(plan.geometries, 0), {}
    for (geometry, split, _), shard in zip(tasks, map_tasks(write_shard, [task for _, _, task in tasks])):
        nbytes[geometry][split] += shard.nbytes
        sizes[geometry] += shard.size
        shard_digests[Path(shard.path).relative_to(out).as_posix()] = shard.sha256
    figures = []
    for frame_id in plan.figure_frames:
        for work in work_dirs:
            source = work / "figures" / f"{frame_id}.png"
            if source.is_file() and frame_id in built:
                target = out / "figures" / source.name
                write_atomic(target, source.read_bytes())
                figures.append(target.relative_to(out).as_posix())
                break
    geometry = stats_geometry(plan)
    table = table_one((built[f]["condition"], built[f]["camera_label_pixels"][geometry]) for f in sorted(built))
    report = {
        "planned": len(plan.frame_ids),
        "built": len(built),
        "skipped": skipped,
        "splits": counts,
        "table_one": {"config": geometry, "label": "camera_label", "rows": table},
    }
    write_atomic(out / REPORT_NAME, dump_json(report))
    write_atomic(out / "README.md", _render_card(plan, counts, nbytes, sizes, table, figures, len(skipped), len(built)).encode("utf-8"))
    outputs = {**shard_digests, **hash_outputs(out, figures + [REPORT_NAME, "README.md"])}
    inputs = dict(input_digests_extra or {})
    for record in built.values():
        inputs.update(record["inputs"])
    manifest = {
        "format": MANIFEST_FORMAT,
        "dataset": "zod-sam",
        "fingerprint": plan.fingerprint,
        "config": json.loads(plan.config),
        "geometries": list(plan.geometries),
        "split_mode": plan.split_mode,
        "synthetic": plan.synthetic,
        "frames": {"planned": len(plan.frame_ids), "built": len(built), "skipped": len(skipped)},
        "versions": software_versions(),
        "threads": thread_counts(uses_torch=config.predictor.backend == "sam"),
        "inputs": dict(sorted(inputs.items())),
        "weights": dict(sorted(plan.weights.items())),
        "outputs": dict(sorted(outputs.items())),
    }
    write_atomic(out / MANIFEST_NAME, dump_json(manifest))
    return report


def measure_table_one(out: str | Path, geometry: str = "frames-384") -> dict[str, dict]:
    """Table I measured from the built Parquet shards of ``geometry`` (decodes every ``camera_label``).

    Streams row groups, so memory stays flat. Raises FileNotFoundError when the config was not built.
    """
    import cv2
    import numpy as np

    from ..stats import label_pixel_counts

    shards = sorted((Path(out) / "data" / geometry).glob("*.parquet"))
    if not shards:
        raise FileNotFoundError(f"{out} holds no built {geometry} config (no data/{geometry}/*.parquet)")

    def frames():
        for shard in shards:
            parquet = pq.ParquetFile(shard)
            for group in range(parquet.num_row_groups):
                table = parquet.read_row_group(group, columns=["condition", "camera_label"])
                for condition, label in zip(table.column("condition").to_pylist(), table.column("camera_label").to_pylist()):
                    decoded = cv2.imdecode(np.frombuffer(label["bytes"], np.uint8), cv2.IMREAD_UNCHANGED)
                    yield condition, label_pixel_counts(decoded)

    return table_one(frames())
