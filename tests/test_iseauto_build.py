"""Iseauto-SAM builds: columns, published and sequence-disjoint splits, determinism across processes and
shards, resume, the folder rules, and bad frames (skipped or recorded, never fatal)."""

from __future__ import annotations

import json
import pickle
import shutil

import cv2
import datasets
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from helpers import ISEAUTO_FRAMES as FRAMES, ISEAUTO_SHORT_SIDE, ISEAUTO_SQUARE, ISEAUTO_SIZE as SIZE, dataset_files, iseauto_config
from zod_sam_dataset.builders.iseauto_sam import build_iseauto, camera_axes, geometry_size
from zod_sam_dataset.builders.work import BuildError
from zod_sam_dataset.config import BoxPredictorConfig
from zod_sam_dataset.geometry import resize_label
from zod_sam_dataset.predictors import make_predictor
from zod_sam_dataset.refine import refine_label
from zod_sam_dataset.sources.iseauto import IseautoSource, frame_path, published_splits, sequence_of


def test_columns_equal_the_refinement_of_each_frame(built_iseauto, iseauto_tree, hf_cache):
    out, report = built_iseauto
    root, ids = iseauto_tree
    assert report["built"] == FRAMES and report["skipped"] == [] and report["notes"] == {}
    source, predictor = IseautoSource(root), make_predictor(iseauto_config().predictor)
    for geometry in (ISEAUTO_SHORT_SIDE, ISEAUTO_SQUARE):
        ds = datasets.load_dataset(str(out), geometry, cache_dir=hf_cache)
        assert sum(len(ds[s]) for s in ds) == FRAMES
        assert ds["train"].features["condition"].names == ["day_fair", "day_rain", "night_fair", "night_rain"]
        for split in ds:
            for row in ds[split]:
                frame = source.read(row["frame_id"])
                size = geometry_size(frame.image_size, geometry, iseauto_config())
                assert row["image"].size == size
                refinement = refine_label(frame.image, frame.annotation, predictor, iseauto_config().refine)
                np.testing.assert_array_equal(np.asarray(row["manual_label"]), resize_label(frame.annotation, size))
                np.testing.assert_array_equal(np.asarray(row["refined_label"]), resize_label(refinement.label, size))
                assert row["refine_changes"] == {"added": refinement.added, "removed": refinement.removed}
                points = np.asarray(row["lidar_points"], dtype=np.float32)
                assert points.shape == (len(frame.lidar_xyz), 5)
                np.testing.assert_allclose(points[:, 2:], camera_axes(frame.lidar_xyz))
                np.testing.assert_allclose(points[:, 0], frame.lidar_uv[:, 0] * size[0] / frame.image_size[0], rtol=1e-5)
                lidar_image = np.asarray(row["lidar_image"])
                assert lidar_image.shape == (size[1], size[0], 3) and (lidar_image[..., 2] > 0).sum() > 0
    changed = sum(r["added"] + r["removed"] for r in [report["refinement"]["all"]])
    assert changed > 0


def test_published_split_and_card(built_iseauto, iseauto_tree, hf_cache):
    out, report = built_iseauto
    _, ids = iseauto_tree
    published = published_splits()
    ds = datasets.load_dataset(str(out), ISEAUTO_SQUARE, cache_dir=hf_cache)
    assert {row["frame_id"]: split for split in ds for row in ds[split]} == {f: published[f] for f in ids}
    assert report["splits"] == {"train": 4, "validation": 4, "test": 4}
    card = (out / "README.md").read_text()
    assert "Iseauto-SAM" in card and "**This build is synthetic**" in card and "figures/" in card
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["dataset"] == "iseauto-sam" and manifest["split_mode"] == "published"
    assert set(manifest["inputs"]) == {frame_path(f, k) for f in ids for k in ("camera", "annotation", "pkl")}
    figure = cv2.imread(str(out / sorted(p for p in manifest["outputs"] if p.startswith("figures/"))[0]))
    assert figure.shape[1] == 4 * 640


def test_sequence_disjoint_split_is_seeded_and_keeps_recordings_together(iseauto_tree, tmp_path):
    root, ids = iseauto_tree
    config = iseauto_config(predictor=BoxPredictorConfig(), split="sequence-disjoint", split_seed=3)
    build_iseauto(tmp_path / "a", config, iseauto_root=root, geometries=("frames-384",))
    ds = datasets.load_dataset(str(tmp_path / "a"), ISEAUTO_SQUARE, cache_dir=str(tmp_path / "hf"))
    splits: dict[str, set] = {}
    for split in ds:
        for row in ds[split]:
            splits.setdefault(sequence_of(row["frame_id"]), set()).add(split)
    assert all(len(s) == 1 for s in splits.values())
    assert len({frozenset(s) for s in splits.values()}) > 1  # more than one split used
    build_iseauto(tmp_path / "b", config, iseauto_root=root, geometries=("frames-384",))
    assert dataset_files(tmp_path / "a") == dataset_files(tmp_path / "b")


def test_identical_bytes_across_processes_shards_and_resume(built_iseauto, iseauto_tree, tmp_path):
    out, _ = built_iseauto
    root, _ = iseauto_tree
    expected = dataset_files(out)
    build_iseauto(tmp_path / "two", iseauto_config(), iseauto_root=root, synthetic=True, num_proc=2)
    assert dataset_files(tmp_path / "two") == expected
    # half the batches (a build stopped halfway), then resumed
    assert build_iseauto(tmp_path / "resumed", iseauto_config(), iseauto_root=root, synthetic=True, shard=(0, 2)) is None
    with pytest.raises(BuildError, match="--resume"):
        build_iseauto(tmp_path / "resumed", iseauto_config(), iseauto_root=root, synthetic=True)
    build_iseauto(tmp_path / "resumed", iseauto_config(), iseauto_root=root, synthetic=True, resume=True, batch_frames=3)
    assert dataset_files(tmp_path / "resumed") == expected


def test_folder_rules(built_iseauto, iseauto_tree, tmp_path):
    out, report = built_iseauto
    root, ids = iseauto_tree
    with pytest.raises(BuildError, match="already holds this build"):
        build_iseauto(out, iseauto_config(), iseauto_root=root, synthetic=True)
    assert build_iseauto(out, iseauto_config(), iseauto_root=root, synthetic=True, resume=True) == report
    with pytest.raises(BuildError, match="another config"):
        build_iseauto(out, iseauto_config(refine={"iterations": 2}), iseauto_root=root, synthetic=True)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(BuildError, match="did not write"):
        build_iseauto(foreign, iseauto_config(), iseauto_root=root, overwrite=True)
    assert (foreign / "notes.txt").read_text() == "mine"
    with pytest.raises(BuildError, match="not in"):
        build_iseauto(tmp_path / "x", iseauto_config(), iseauto_root=root, frames=["day_fair-sq99_000001"])


def test_frames_outside_the_published_split_need_sequence_disjoint(iseauto_tree, tmp_path):
    root, ids = iseauto_tree
    copy = tmp_path / "tree"
    shutil.copytree(root, copy)
    for kind in ("camera", "annotation", "pkl"):
        source = copy / frame_path(ids[0], kind)
        target = copy / frame_path("day_fair-sq99_000001", kind)
        target.write_bytes(source.read_bytes())
    with pytest.raises(BuildError, match="not in the published Iseauto split.*day_fair-sq99_000001.*--split sequence-disjoint"):
        build_iseauto(tmp_path / "out", iseauto_config(), iseauto_root=copy)
    report = build_iseauto(tmp_path / "out", iseauto_config(predictor=BoxPredictorConfig(), split="sequence-disjoint"), iseauto_root=copy)
    assert report["built"] == FRAMES + 1


def test_bad_frames_are_skipped_or_recorded(iseauto_tree, tmp_path):
    root, ids = iseauto_tree
    copy = tmp_path / "tree"
    shutil.copytree(root, copy)
    no_pickle, evil_pickle, wrong_size, bad_image, unknown_ids = ids[:5]
    (copy / frame_path(no_pickle, "pkl")).unlink()
    (copy / frame_path(evil_pickle, "pkl")).write_bytes(pickle.dumps({"3d_points": print}))
    cv2.imwrite(str(copy / frame_path(wrong_size, "annotation")), np.zeros((10, 10), np.uint8))
    (copy / frame_path(bad_image)).write_bytes(b"not a png")
    cv2.imwrite(str(copy / frame_path(unknown_ids, "annotation")), np.full(SIZE[::-1], 9, np.uint8))
    out = tmp_path / "out"
    report = build_iseauto(out, iseauto_config(predictor=BoxPredictorConfig()), iseauto_root=copy)
    skipped = {s["frame_id"]: s for s in report["skipped"]}
    assert set(skipped) == {wrong_size, bad_image, unknown_ids} and report["built"] == FRAMES - 3
    assert skipped[wrong_size]["file"] == frame_path(wrong_size, "annotation") and "10x10" in skipped[wrong_size]["reason"]
    assert skipped[bad_image]["file"] == frame_path(bad_image) and "does not decode" in skipped[bad_image]["reason"]
    assert "unknown ids [9]" in skipped[unknown_ids]["reason"]
    assert set(report["notes"]) == {no_pickle, evil_pickle}
    assert "missing LiDAR pickle" in report["notes"][no_pickle][0] and "refused global" in report["notes"][evil_pickle][0]
    table = pa.concat_tables(pq.read_table(p) for p in sorted((out / "data" / ISEAUTO_SQUARE).glob("*.parquet")))
    no_image, no_points = (table.column(c).is_null().to_pylist() for c in ("lidar_image", "lidar_points"))
    assert no_image == no_points
    assert {f for f, empty in zip(table.column("frame_id").to_pylist(), no_image) if empty} == {no_pickle, evil_pickle}
    assert table.column("refined_label").null_count == 0


def test_label_shares_from_the_shards(built_iseauto, hf_cache):
    from zod_sam_dataset.builders.iseauto_sam import format_label_shares, measure_label_shares

    out, _ = built_iseauto
    table = measure_label_shares(out, "frames-384")  # the default name: the square config, frames-32
    ds = datasets.load_dataset(str(out), ISEAUTO_SQUARE, cache_dir=hf_cache)
    refined = sum(np.bincount(np.asarray(row["refined_label"]).ravel(), minlength=3) for s in ds for row in ds[s])
    assert table["all"]["frames"] == FRAMES
    assert table["all"]["refined"]["human"] == pytest.approx(100 * refined[2] / refined.sum(), abs=1e-3)
    assert list(table) == ["day_fair", "day_rain", "night_fair", "night_rain", "all"]
    assert "| all | 12 |" in format_label_shares(table)
    with pytest.raises(FileNotFoundError, match="no built frames-768"):
        measure_label_shares(out.parent / "nothing", "frames-768")


def test_cli_build_iseauto_and_stats(iseauto_tree, tmp_path, capsys):
    from zod_sam_dataset.cli import main

    root, ids = iseauto_tree
    config = tmp_path / "config.yaml"
    config.write_text("geometry: {output_short_side: 48, square_size: 32}\nrefine: {iterations: 2}\n")
    out = tmp_path / "out"
    argv = ["build", "iseauto", str(out), "--iseauto-root", str(root), "--frames", "all", "--predictor", "box", "--config", str(config)]
    assert main(argv) == 0
    assert f"built {FRAMES} of {FRAMES} frames" in capsys.readouterr().out
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["refine"]["iterations"] == 2 and manifest["config"]["predictor"]["backend"] == "box"
    assert main(["stats", str(out), "--geometry", "frames-384"]) == 0
    assert "| all | 12 |" in capsys.readouterr().out
    assert json.loads((out / f"table_one.{ISEAUTO_SQUARE}.json").read_text())["label"] == "manual_label/refined_label"
    frame_list = tmp_path / "frames.txt"
    frame_list.write_text("".join(f"{frame_path(f)}\n" for f in ids[:3]))
    assert main(["build", "iseauto", str(tmp_path / "three"), "--iseauto-root", str(root), "--frames", str(frame_list), "--predictor", "box",
                 "--split", "sequence-disjoint", "--geometry", "frames-384", "--config", str(config)]) == 0
    assert json.loads((tmp_path / "three" / "build_report.json").read_text())["built"] == 3
    for bad, message in [
        (["--iseauto-root", str(tmp_path / "missing")], "is not a folder"),
        (["--iseauto-root", str(root), "--predictor", "box", "--sam-checkpoint", "x.pth"], "applies to --predictor sam, hq_sam, sam2 only"),
        (["--iseauto-root", str(root), "--predictor", "sam"], "needs --sam-checkpoint"),
        (["--iseauto-root", str(root), "--predictor", "box", "--frames", str(tmp_path / "nope.txt")], "cannot read frame list"),
        (["--iseauto-root", str(root), "--predictor", "box", "--frames", str(config)], "not of the form labeled/"),
        (["--iseauto-root", str(root), "--config", str(tmp_path / "nope.yaml")], "nope.yaml"),
        (["--iseauto-root", str(root), "--predictor", "box"], "not in"),  # the published 2,400 frames are not in the tree
    ]:
        capsys.readouterr()
        assert main(["build", "iseauto", str(tmp_path / "bad"), *bad]) == 2
        assert message in capsys.readouterr().err


def test_embedded_tree_is_written_once(tmp_path, monkeypatch):
    from zod_sam_dataset.builders.iseauto_sam import embedded_iseauto_root

    monkeypatch.setenv("ZOD_SAM_CACHE", str(tmp_path))
    root = embedded_iseauto_root(frames=2, seed=1)
    assert root == tmp_path / "synthetic-iseauto-f2-s1" and len(IseautoSource(root).frame_ids()) == 2
    stamp = (root / "frames.txt").stat().st_mtime_ns
    assert embedded_iseauto_root(frames=2, seed=1) == root and (root / "frames.txt").stat().st_mtime_ns == stamp
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary folder left


def test_merge_and_verify(built_iseauto, iseauto_tree, tmp_path):
    from zod_sam_dataset.builders.build import merge_shards
    from zod_sam_dataset.builders.manifest import verify

    out, _ = built_iseauto
    root, _ = iseauto_tree
    shards = [tmp_path / f"shard{i}" for i in range(3)]
    for index, folder in enumerate(shards):
        assert build_iseauto(folder, iseauto_config(), iseauto_root=root, synthetic=True, shard=(index, 3)) is None
    merge_shards(tmp_path / "merged", shards)
    assert dataset_files(tmp_path / "merged") == dataset_files(out)
    assert verify(out, root) == []
    from zod_sam_dataset.cli import main

    assert main(["merge", str(tmp_path / "merged-cli"), *map(str, shards)]) == 0
    assert main(["verify", str(tmp_path / "merged-cli"), "--iseauto-root", str(root)]) == 0
    damaged = tmp_path / "damaged"
    shutil.copytree(out, damaged)
    shard = next((damaged / "data" / ISEAUTO_SQUARE).glob("*.parquet"))
    shard.write_bytes(shard.read_bytes()[:-10])
    assert [p for p in verify(damaged) if "changed output" in p] == [f"changed output {shard}: sha256 differs from the manifest"]
    manifest = json.loads((damaged / "manifest.json").read_text())
    manifest["config"]["refine"]["margin"] = 3
    (damaged / "manifest.json").write_text(json.dumps(manifest))
    assert any("fingerprint does not match" in p for p in verify(damaged))
