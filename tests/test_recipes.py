"""The dataset recipes (issue 19 item 1): one registry, found by the manifest's ``dataset``."""

from __future__ import annotations

import json
import shutil

import pytest

from zod_sam_dataset.builders.build import build_zod
from zod_sam_dataset.builders.recipes import RECIPES, dataset_of
from zod_sam_dataset.builders.work import BuildError
from zod_sam_dataset.config import BUILD_CONFIGS, IseautoBuildConfig, build_config_class


def test_each_recipe_is_keyed_by_its_configs_dataset_field():
    assert set(RECIPES) == set(BUILD_CONFIGS) == {"zod-sam", "iseauto-sam"}
    for name, recipe in RECIPES.items():
        assert recipe.name == name and recipe.config_class is BUILD_CONFIGS[name]
        assert recipe.config_class().dataset == name
        assert build_config_class({"dataset": name}) is recipe.config_class
        assert set(recipe.label_columns) <= set(recipe.features()) | {"prompts.label", "unprompted.label"}
    assert build_config_class({}).__name__ == "ZodBuildConfig"  # configs and plans before the field


def test_the_dataset_of_a_folder_is_its_manifests(built_zod_sam, built_iseauto, tmp_path):
    assert dataset_of(built_zod_sam[0]).name == "zod-sam"
    assert dataset_of(built_iseauto[0]).name == "iseauto-sam"
    copy = tmp_path / "copy"
    shutil.copytree(built_iseauto[0] / "data", copy / "data")  # no manifest: by the columns, else ZOD-SAM
    assert dataset_of(copy, ["frame_id", "manual_label", "refined_label"]).name == "iseauto-sam"
    assert dataset_of(copy, ["frame_id", "camera_label"]).name == "zod-sam"
    assert dataset_of(copy).name == "zod-sam"
    (copy / "manifest.json").write_text(json.dumps({"dataset": "iseauto-sam"}))
    assert dataset_of(copy, ["camera_label"]).name == "iseauto-sam"


def test_a_config_of_another_dataset_is_refused_before_any_work(small_zod_tree, tmp_path):
    root, _ = small_zod_tree
    with pytest.raises(BuildError, match=r"IseautoBuildConfig is not a ZOD-SAM build config \(ZodBuildConfig\); nothing was built"):
        build_zod(tmp_path / "out", IseautoBuildConfig(), zod_root=root)
    assert not (tmp_path / "out").exists()


def test_iseauto_stats_refuse_label_ids_outside_the_taxonomy_as_a_library_error(tmp_path):
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    from zod_sam_dataset.builders.examples import PNG_PARAMS, png_bytes
    from zod_sam_dataset.builders.iseauto_sam import measure_label_shares
    from zod_sam_dataset.stats import LabelMapError

    cell = {"bytes": png_bytes(np.full((4, 4), 3, np.uint8), PNG_PARAMS["sam_label"]), "path": None}
    folder = tmp_path / "data" / "frames-384"
    folder.mkdir(parents=True)
    pq.write_table(pa.Table.from_pylist([{"condition": 0, "manual_label": cell, "refined_label": cell}]), folder / "test-00000-of-00001.parquet")
    with pytest.raises(LabelMapError, match=r"test-00000-of-00001.parquet \(row group 0\): a label map holds ids outside 0, 1, 2"):
        measure_label_shares(tmp_path, "frames-384")
