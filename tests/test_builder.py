"""The Hub export: layout, card, manifest, clean-environment loading, equality with the pipeline,
byte-determinism across --num-proc / shards / batch sizes, bad frames, and the datasets builder."""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from helpers import SMALL_SHORT_SIDE, SMALL_SQUARE, card_front_matter, dataset_files
from zod_sam_dataset.builders.build import build_zod, merge_shards
from zod_sam_dataset.builders.table_one import measure_table_one
from zod_sam_dataset.builders.parquet import ROW_GROUP_ROWS
from zod_sam_dataset.builders.manifest import verify
from zod_sam_dataset.builders.work import BuildError
from zod_sam_dataset.builders.zod_sam import ZodSam
from zod_sam_dataset.pipeline import process_frame
from zod_sam_dataset.predictors import make_predictor
from zod_sam_dataset.sources.zod import ZodSource
from zod_sam_dataset.taxonomy import LABEL_NAMES


def test_layout_card_and_manifest(built_zod_sam, small_zod_tree):
    out, report = built_zod_sam
    _, ids = small_zod_tree
    files = dataset_files(out)
    assert report["planned"] == len(ids) and report["built"] + len(report["skipped"]) == len(ids)
    for geometry in (SMALL_SHORT_SIDE, SMALL_SQUARE):  # named after the real sizes, 180 and 96
        for split, count in report["splits"].items():
            if count:
                assert f"data/{geometry}/{split}-00000-of-00001.parquet" in files
    card = card_front_matter(out / "README.md")
    # the tree is written by the synthetic writer, whose marker the build recognises (tests/test_new_user.py)
    assert card["license"] == "mit" and "image-segmentation" in card["task_categories"]
    assert {c["config_name"] for c in card["configs"]} == {SMALL_SHORT_SIDE, SMALL_SQUARE}
    assert json.loads(files["manifest.json"])["geometries"] == [SMALL_SHORT_SIDE, SMALL_SQUARE]
    assert "frames-384" not in files["README.md"].decode() and "frames-768" not in files["README.md"].decode()
    info = {i["config_name"]: i for i in card["dataset_info"]}
    assert {s["name"]: s["num_examples"] for s in info[SMALL_SQUARE]["splits"]} == {
        s: n for s, n in report["splits"].items() if n
    }
    manifest = json.loads(files["manifest.json"])
    assert set(manifest["outputs"]) == set(files) - {"manifest.json"}
    for path, digest in manifest["outputs"].items():
        assert hashlib.sha256(files[path]).hexdigest() == digest
    assert manifest["versions"]["datasets"] and manifest["versions"]["torch"] and manifest["versions"]["zod"]
    assert "trainval-frames-mini.json" in manifest["inputs"] or "trainval-frames-full.json" in manifest["inputs"]
    assert manifest["synthetic"] is True and "zod-sam-synthetic.json" in manifest["inputs"]
    assert any(p.endswith(".jpg") for p in manifest["inputs"]) and any(p.endswith(".npy") for p in manifest["inputs"])
    assert manifest["config"]["predictor"]["backend"] == "box"
    assert verify(out) == []
    parquet_mode = next((out / "data").rglob("*.parquet")).stat().st_mode
    assert {(out / name).stat().st_mode for name in ("README.md", "manifest.json", "build_report.json")} == {parquet_mode}


def test_parquet_row_groups_are_fixed_and_rows_sorted(built_zod_sam):
    out, _ = built_zod_sam
    for shard in (out / "data").rglob("*.parquet"):
        parquet = pq.ParquetFile(shard)
        sizes = [parquet.metadata.row_group(i).num_rows for i in range(parquet.num_row_groups)]
        assert all(s == ROW_GROUP_ROWS for s in sizes[:-1]) and 0 < sizes[-1] <= ROW_GROUP_ROWS
        ids = parquet.read(columns=["frame_id"]).column("frame_id").to_pylist()
        assert ids == sorted(ids)


def test_shards_carry_the_features_and_the_label_info(built_zod_sam):
    """Without the card, datasets still reads Array2D / ClassLabel from a shard; the label ids ride along."""
    import datasets

    from zod_sam_dataset.builders.zod_schema import LABEL_INFO_KEY, label_info, zod_sam_features

    out, _ = built_zod_sam
    for shard in (out / "data").rglob("*.parquet"):
        schema = pq.read_schema(shard)
        assert datasets.Features.from_arrow_schema(schema) == zod_sam_features()
        assert json.loads(schema.metadata[LABEL_INFO_KEY.encode()]) == json.loads(json.dumps(label_info()))


_CLEAN_LOAD = textwrap.dedent(
    """
    import json, sys
    sys.modules["zod_sam_dataset"] = None  # our package must not be needed
    import datasets
    out = sys.argv[1]
    result = {}
    for name in ("frames-180", "frames-96"):
        ds = datasets.load_dataset(out, name)
        train = ds["train"]
        row = train[0]
        result[name] = {
            "splits": {s: ds[s].num_rows for s in ds},
            "ids": {s: list(ds[s]["frame_id"]) for s in ds},
            "image": list(row["image"].size), "mode": row["sam_label"].mode,
            "label_names": train.features["prompts"].feature["label"].names,
            "prompt_labels": [p["label"] for p in row["prompts"]],
            "points_cols": len(row["lidar_points"][0]) if row["lidar_points"] else 0,
        }
    print(json.dumps(result))
    """
)


def test_load_dataset_works_without_our_package(built_zod_sam, tmp_path):
    out, report = built_zod_sam
    env = {"HF_DATASETS_CACHE": str(tmp_path / "hf"), "HF_HUB_OFFLINE": "1", "PATH": "/usr/bin:/bin"}
    done = subprocess.run([sys.executable, "-c", _CLEAN_LOAD, str(out)], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    expected_splits = {s: n for s, n in report["splits"].items() if n}
    for name, size in ((SMALL_SHORT_SIDE, [320, 180]), (SMALL_SQUARE, [96, 96])):
        assert result[name]["splits"] == expected_splits
        assert result[name]["image"] == size and result[name]["mode"] == "L"
        assert all(ids == sorted(ids) for ids in result[name]["ids"].values())
        assert result[name]["points_cols"] == 5
        assert result[name]["label_names"] == list(LABEL_NAMES)
        assert result[name]["prompt_labels"] and set(result[name]["prompt_labels"]) <= {2, 3, 4, 5}


def test_examples_equal_the_pipeline_output(small_build_config, built_zod_sam, small_zod_tree):
    import datasets

    out, _ = built_zod_sam
    root, _ = small_zod_tree
    ds = datasets.load_dataset(str(out), SMALL_SQUARE, cache_dir=str(out.parent / "hf-cache"))
    source = ZodSource(root, small_build_config.source, small_build_config.lidar)
    predictor = make_predictor(small_build_config.predictor)
    row = ds["train"][0]
    expected = process_frame(source.read(row["frame_id"]), small_build_config, predictor, "frames-384")
    for key in ("image", "sam_label", "camera_label", "lidar_label", "lidar_image"):
        np.testing.assert_array_equal(np.asarray(row[key]), expected[key], err_msg=key)
    np.testing.assert_array_equal(np.asarray(row["lidar_points"], dtype=np.float32), expected["lidar_points"])
    assert [p["label"] for p in row["prompts"]] == [p["label"] for p in expected["prompts"]]
    np.testing.assert_allclose([p["box"] for p in row["prompts"]], [p["box"] for p in expected["prompts"]])
    assert ds["train"].features["condition"].int2str(row["condition"]) == expected["condition"]


def test_two_processes_and_other_batches_give_identical_bytes(small_build_config, built_zod_sam, small_zod_tree, tmp_path):
    out, _ = built_zod_sam
    root, _ = small_zod_tree
    again = tmp_path / "again"
    build_zod(again, small_build_config, zod_root=root, num_proc=2, batch_frames=1)
    assert dataset_files(again) == dataset_files(out)


def test_shards_merge_into_the_single_process_build(small_build_config, built_zod_sam, small_zod_tree, tmp_path):
    out, _ = built_zod_sam
    root, _ = small_zod_tree
    shards = [tmp_path / f"shard{i}" for i in range(3)]
    for index, folder in enumerate(shards[:2]):
        assert build_zod(folder, small_build_config, zod_root=root, shard=(index, 3), batch_frames=2) is None
    with pytest.raises(BuildError, match="not built yet"):
        merge_shards(tmp_path / "merged", shards[:2])
    build_zod(shards[2], small_build_config, zod_root=root, shard=(2, 3), batch_frames=2)
    merge_shards(tmp_path / "merged", shards)
    assert dataset_files(tmp_path / "merged") == dataset_files(out)


def _corrupt_tree(root: Path, tmp_path: Path, ids: list[str]) -> Path:
    tree = tmp_path / "zod"
    shutil.copytree(root, tree)
    frames = tree / "single_frames"
    jpeg = next((frames / ids[0] / "camera_front_blur").glob("*.jpg"))
    jpeg.write_bytes(jpeg.read_bytes()[:200])
    (frames / ids[1] / "metadata.json").unlink()
    (frames / ids[2] / "annotations" / "object_detection.json").write_text("{not json")
    return tree


def test_bad_frames_are_skipped_with_reasons(small_build_config, small_zod_tree, tmp_path):
    root, ids = small_zod_tree
    tree = _corrupt_tree(root, tmp_path, ids)
    report = build_zod(tmp_path / "out", small_build_config, zod_root=tree, frames=ids)  # ids not in the tree: tests/test_integrity.py
    skipped = {s["frame_id"]: s for s in report["skipped"]}
    assert set(skipped) == {ids[0], ids[1], ids[2]}
    assert skipped[ids[0]]["file"].endswith(".jpg") and "camera image" in skipped[ids[0]]["reason"]
    assert skipped[ids[1]]["file"].endswith("metadata.json")
    assert skipped[ids[2]]["file"].endswith("object_detection.json")
    assert report["built"] == len(ids) - 3
    on_disk = json.loads((tmp_path / "out" / "build_report.json").read_text())
    assert on_disk["skipped"] == report["skipped"]
    assert not any("/tmp" in json.dumps(s) for s in report["skipped"])  # paths are relative to the root


def test_refuses_another_config_unless_overwrite(small_build_config, built_zod_sam, small_zod_tree, tmp_path):
    out, _ = built_zod_sam
    root, _ = small_zod_tree
    target = tmp_path / "copy"
    shutil.copytree(out, target)
    other = small_build_config.model_copy(update={"split_seed": 5})
    with pytest.raises(BuildError, match="another config"):
        build_zod(target, other, zod_root=root)
    with pytest.raises(BuildError, match="already holds this build"):
        build_zod(target, small_build_config, zod_root=root)
    report = build_zod(target, other, zod_root=root, overwrite=True, geometries=("frames-384",))
    assert not (target / "data" / SMALL_SHORT_SIDE).exists() and (target / "data" / SMALL_SQUARE).is_dir()
    assert json.loads((target / "manifest.json").read_text())["config"]["split_seed"] == 5
    assert report["built"] > 0


def test_verify_names_a_changed_file(built_zod_sam, tmp_path, small_zod_tree):
    out, _ = built_zod_sam
    target = tmp_path / "copy"
    shutil.copytree(out, target)
    shard = next((target / "data" / SMALL_SQUARE).glob("train-*.parquet"))
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    problems = verify(target, small_zod_tree[0])
    assert len(problems) == 1 and shard.name in problems[0]


def test_stats_from_parquet_equal_build_time_counts(built_zod_sam):
    out, report = built_zod_sam
    measured = measure_table_one(out, "frames-384")  # the default name: the folder's square config, frames-96
    assert measured == report["table_one"]["rows"]
    assert measured["all"]["frames"] == report["built"]
    assert sum(measured["all"]["pixels"].values()) == report["built"] * 96 * 96
    readme = (out / "README.md").read_text()
    all_row = measured["all"]
    assert f"| all | {all_row['frames']:,} | {all_row['pixels']['background']:,} (" in readme


def test_pipeline_figures_exist(built_zod_sam):
    out, _ = built_zod_sam
    figures = sorted((out / "figures").glob("*.png"))
    assert figures
    image = cv2.imread(str(figures[0]), cv2.IMREAD_UNCHANGED)
    assert image.shape == (180, 3 * 320, 3)
    assert f"figures/{figures[0].name}" in (out / "README.md").read_text()


def test_builder_from_plain_arguments_gives_the_exported_rows(small_build_config, small_build_config_file, built_zod_sam, small_zod_tree, tmp_path):
    """ZodSam(zod_root=..., config=<file>) builds the folder build_zod builds and serves exactly its rows."""
    import datasets

    out, _ = built_zod_sam
    root, ids = small_zod_tree
    exported = datasets.load_dataset(str(out), SMALL_SQUARE, cache_dir=str(tmp_path / "exported"))
    builder = ZodSam(zod_root=root, config=small_build_config_file, frames=None, config_name="frames-384", cache_dir=str(tmp_path / "builder"))
    assert builder.fingerprint == json.loads((out / "manifest.json").read_text())["fingerprint"]

    def hash_of(config=small_build_config, frames=None, zod_root=root):
        return ZodSam(zod_root=zod_root, config=config, frames=frames, config_name="frames-384").hash

    assert builder.hash == hash_of()  # the file's config is the object's
    assert len({builder.hash, hash_of(frames=ids[:2]), hash_of(config=small_build_config.model_copy(update={"split_seed": 5})), hash_of(zod_root=tmp_path)}) == 4
    builder.download_and_prepare()
    built = builder.as_dataset()
    assert dataset_files(builder.build_dir) == dataset_files(out)  # the same dataset folder, byte for byte
    assert built.keys() == exported.keys() and built["train"].features == exported["train"].features
    for split in exported:
        assert built[split].data.table.equals(exported[split].data.table), split
    again = ZodSam(zod_root=root, config=small_build_config, frames=None, config_name="frames-768", cache_dir=str(tmp_path / "builder"))
    assert again.build_dir == builder.build_dir
    modified = (builder.build_dir / "manifest.json").stat().st_mtime_ns
    again.download_and_prepare()  # the other config comes from the finished folder: no rebuild
    assert (builder.build_dir / "manifest.json").stat().st_mtime_ns == modified
    assert again.as_dataset(split="train")["frame_id"] == exported["train"]["frame_id"]


@pytest.mark.timeout(180)
def test_a_worker_that_cannot_start_fails_the_build(small_build_config, small_zod_tree, tmp_path):
    """An unreadable SAM checkpoint in --num-proc 2 workers is an error, not workers restarted forever."""
    from zod_sam_dataset.config import SamPredictorConfig
    from zod_sam_dataset.errors import CheckpointError

    root, _ = small_zod_tree
    checkpoint = tmp_path / "sam_vit_b.pth"
    checkpoint.write_bytes(b"PK\x03\x04 not a whole checkpoint")
    predictor = SamPredictorConfig(sam_model="vit_b", sam_checkpoint=str(checkpoint), working_long_side=320)
    config = small_build_config.model_copy(update={"predictor": predictor})
    with pytest.raises(CheckpointError, match="sam_vit_b.pth"):
        build_zod(tmp_path / "out", config, zod_root=root, num_proc=2)
    assert (tmp_path / "out" / "_work" / "plan.json").is_file()  # nothing built: resumable once fixed


@pytest.mark.parametrize("num_proc", [1, 2])
def test_a_missing_index_is_a_source_error_whatever_the_process_count(small_build_config, tmp_path, num_proc):
    from zod_sam_dataset.sources.zod import SourceError

    (tmp_path / "empty").mkdir()
    with pytest.raises(SourceError, match="trainval-frames-mini.json"):
        build_zod(tmp_path / "out", small_build_config, zod_root=tmp_path / "empty", frames=None, num_proc=num_proc)


def test_equal_sizes_are_refused_before_anything_is_written(small_build_config, small_zod_tree, tmp_path):
    from zod_sam_dataset.config import ConfigError, GeometryConfig

    root, _ = small_zod_tree
    equal = small_build_config.model_copy(update={"geometry": GeometryConfig(output_short_side=96, square_size=96)})
    message = "geometry.output_short_side and geometry.square_size are both 96: the two configs would both be called frames-96; choose different sizes"
    with pytest.raises(ConfigError, match=f"^{message}$"):
        build_zod(tmp_path / "out", equal, zod_root=root, frames=None)
    assert not (tmp_path / "out").exists()


def test_a_geometry_is_requested_by_its_real_or_its_default_name(small_build_config):
    from zod_sam_dataset.builders.run import real_geometry_names
    from zod_sam_dataset.geometry_names import GeometryError

    geometry = small_build_config.geometry
    assert real_geometry_names(("frames-768", "frames-384"), geometry) == (SMALL_SHORT_SIDE, SMALL_SQUARE)
    assert real_geometry_names(("frames-96", "frames-384"), geometry) == (SMALL_SQUARE,)
    with pytest.raises(GeometryError, match="unknown geometry 'frames-500'"):
        real_geometry_names(("frames-500",), geometry)
