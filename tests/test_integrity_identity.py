"""Build identity by content (issues 10.3 and 11.3), with the real SAM predictor.

SAM runs as the tiny randomly initialised model of tests/sam_fixtures.py, registered for these tests
under ``vit_b`` (the config's model names are a closed list), through the real build: checkpoint
file -> ``load_sam`` -> ``SamMaskPredictor`` -> Parquet. Builds run in this process (``num_proc=1``)
so that the registration holds.
"""

from __future__ import annotations

import json
import os
import shutil

import pytest

from helpers import SMALL_BUILD_CONFIG, dataset_files
from sam_fixtures import build_tiny_sam, write_tiny_checkpoint
from zod_sam_dataset.builders.build import build_zod, merge_shards
from zod_sam_dataset.builders.manifest import build_fingerprint, cached_sha256
from zod_sam_dataset.builders.work import BuildError, make_plan
from zod_sam_dataset.config import SamPredictorConfig
from zod_sam_dataset.hashing import sha256_file
from zod_sam_dataset.predictors.checkpoints import SAM_BUILDERS

GEOMETRY = ("frames-384",)


@pytest.fixture
def tiny_as_vit_b(monkeypatch, tmp_path):
    """The tiny SAM answers for ``vit_b``; the sha256 cache lives in the test's folder."""
    monkeypatch.setitem(SAM_BUILDERS, "vit_b", build_tiny_sam)
    monkeypatch.setenv("ZOD_SAM_CACHE", str(tmp_path / "cache"))


def _checkpoint(path, seed=1234):
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_tiny_checkpoint(path, seed=seed)


def _sam_config(checkpoint, **fields):
    predictor = SamPredictorConfig(sam_model="vit_b", sam_checkpoint=str(checkpoint), working_long_side=320, **fields)
    return SMALL_BUILD_CONFIG.model_copy(update={"predictor": predictor})


@pytest.mark.slow  # about 20 s: three SAM builds of six frames
def test_shards_with_copies_of_one_checkpoint_merge_into_the_single_build(tiny_as_vit_b, small_zod_tree, tmp_path):
    root, _ = small_zod_tree
    original = _checkpoint(tmp_path / "node0" / "sam.pth")
    copy = tmp_path / "node1" / "weights" / "sam_copy.pth"
    copy.parent.mkdir(parents=True)
    shutil.copy(original, copy)
    single = tmp_path / "single"
    build_zod(single, _sam_config(original), zod_root=root, geometries=GEOMETRY)
    shards = [tmp_path / "shard0", tmp_path / "shard1"]
    build_zod(shards[0], _sam_config(original), zod_root=root, geometries=GEOMETRY, shard=(0, 2))
    build_zod(shards[1], _sam_config(copy), zod_root=root, geometries=GEOMETRY, shard=(1, 2))
    merge_shards(tmp_path / "merged", shards)
    assert dataset_files(tmp_path / "merged") == dataset_files(single)
    runtime = json.loads((tmp_path / "merged" / "manifest.json").read_text())["runtime"]
    assert [r["predictor"]["sam_checkpoint"] for r in runtime] == ["sam.pth", "sam_copy.pth"]  # file names, no folders


def test_a_shard_of_another_checkpoint_is_refused_naming_both_hashes(tiny_as_vit_b, small_zod_tree, tmp_path):
    root, _ = small_zod_tree
    first = _checkpoint(tmp_path / "a" / "sam.pth", seed=1)
    second = _checkpoint(tmp_path / "b" / "sam.pth", seed=2)
    shards = [tmp_path / "shard0", tmp_path / "shard1"]
    build_zod(shards[0], _sam_config(first), zod_root=root, geometries=GEOMETRY, shard=(0, 3))
    build_zod(shards[1], _sam_config(second), zod_root=root, geometries=GEOMETRY, shard=(1, 3))
    message = (
        f"shard folders {shards[0]} and {shards[1]} hold builds of different plans "
        f"(SAM checkpoint sha256 {sha256_file(first)} vs {sha256_file(second)}); they cannot merge"
    )
    with pytest.raises(BuildError) as error:
        merge_shards(tmp_path / "merged", shards)
    assert str(error.value) == message
    assert not (tmp_path / "merged" / "manifest.json").exists()


@pytest.mark.slow  # about 20 s: three SAM builds of six frames
def test_resume_with_other_run_time_settings_continues(tiny_as_vit_b, small_zod_tree, tmp_path):
    """Stopped after its first third of batches (a shard), the build resumes with the checkpoint at
    another path and ends with the bytes of an uninterrupted build; a resume with another batch size
    is refused: the decoder's chunk rounds the logits, so it is part of the identity (issue 23)."""
    root, _ = small_zod_tree
    checkpoint = _checkpoint(tmp_path / "sam.pth")
    moved = tmp_path / "elsewhere" / "sam.pth"
    moved.parent.mkdir()
    shutil.copy(checkpoint, moved)
    out, single = tmp_path / "out", tmp_path / "single"
    build_zod(single, _sam_config(checkpoint), zod_root=root, geometries=GEOMETRY)
    build_zod(out, _sam_config(checkpoint), zod_root=root, geometries=GEOMETRY, shard=(0, 3))
    with pytest.raises(BuildError, match="holds an unfinished build; pass --resume"):
        build_zod(out, _sam_config(moved), zod_root=root, geometries=GEOMETRY)
    report = build_zod(out, _sam_config(moved), zod_root=root, geometries=GEOMETRY, resume=True)
    assert report["built"] == 6 and dataset_files(out) == dataset_files(single)

    other = tmp_path / "other"
    build_zod(other, _sam_config(checkpoint, batch_size=1), zod_root=root, geometries=GEOMETRY, shard=(0, 3))
    with pytest.raises(BuildError, match="holds an unfinished build of another config"):
        build_zod(other, _sam_config(moved, batch_size=5), zod_root=root, geometries=GEOMETRY, resume=True)


def test_the_device_and_other_run_time_fields_are_outside_the_identity(tmp_path):
    """Content-level (this machine has no GPU to run on): device and checkpoint path do not change the
    plan; the checkpoint's content and the fields that change the masks (the threshold, the decoder's
    batch size and the forwards' thread count, issue 23) do."""
    ids = ["000001", "000002"]

    def plan(**fields):
        return make_plan(_sam_config("/x/sam.pth", **fields), ids, GEOMETRY, split_mode="stratified", synthetic=False, weights={"sam_checkpoint": "a" * 64})

    base = plan()
    assert plan(device="cuda:1").identity == base.identity
    assert make_plan(_sam_config("/other/copy.pth"), ids, GEOMETRY, split_mode="stratified", synthetic=False, weights={"sam_checkpoint": "a" * 64}) == base
    assert base.fingerprint not in {plan(mask_threshold=0.5).fingerprint, plan(batch_size=64).fingerprint, plan(threads=2).fingerprint}
    other_weights = make_plan(_sam_config("/x/sam.pth"), ids, GEOMETRY, split_mode="stratified", synthetic=False, weights={"sam_checkpoint": "b" * 64})
    assert other_weights.fingerprint != base.fingerprint
    assert "/x/sam.pth" not in base.to_json().decode() and "cuda" not in base.to_json().decode()
    assert build_fingerprint(_sam_config("/x/sam.pth", device="cuda")) == build_fingerprint(_sam_config("/y/z.pth"))


def test_the_checkpoint_hash_is_cached_by_path_size_and_mtime(tmp_path):
    path = tmp_path / "sam.pth"
    cache = tmp_path / "cache.json"
    path.write_bytes(b"A" * 1000)
    first = cached_sha256(path, cache)
    assert first == sha256_file(path) and cache.is_file()
    stat = path.stat()
    path.write_bytes(b"B" * 1000)  # same size; mtime put back: the cache answers without reading the file
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    assert cached_sha256(path, cache) == first
    path.write_bytes(b"B" * 1001)  # the size changed: hashed again
    assert cached_sha256(path, cache) == sha256_file(path) != first
    cache.write_text("[not a cache")
    assert cached_sha256(path, cache) == sha256_file(path)
