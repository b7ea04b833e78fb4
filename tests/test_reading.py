"""with_torch_images: every column as datasets' torch format gives it (images decoded by OpenCV), on map-style
and streaming splits; the ClassLabel and Array2D features of the built dataset."""

from __future__ import annotations

from collections import Counter

import datasets
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from helpers import SMALL_SQUARE
from zod_sam_dataset.reading import TorchRows, TorchStream, with_torch_images
from zod_sam_dataset.taxonomy import CONDITIONS

IMAGES = ["image", "sam_label", "camera_label", "lidar_label", "lidar_image"]


@pytest.fixture(scope="module")
def built_384(built_zod_sam, tmp_path_factory) -> tuple[str, str]:
    """(folder, datasets cache) of the session build."""
    out, _ = built_zod_sam
    return str(out), str(tmp_path_factory.mktemp("hf"))


@pytest.fixture(scope="module")
def split(built_384) -> datasets.Dataset:
    out, cache = built_384
    return datasets.load_dataset(out, SMALL_SQUARE, split="train", cache_dir=cache)


def test_every_column_as_the_torch_format_gives_it(split):
    rows = with_torch_images(split)
    assert isinstance(rows, TorchRows) and len(rows) == len(split)
    images = split.select_columns(IMAGES).with_format("torch", dtype=torch.uint8)
    others = split.with_format("torch")
    for index in range(len(split)):
        ours, theirs, plain = rows[index], {**others[index], **images[index]}, split[index]
        assert list(ours) == list(split.column_names)
        for column in IMAGES:
            assert ours[column].dtype == torch.uint8 and torch.equal(ours[column], theirs[column]), (index, column)
        assert ours["lidar_points"].dtype == torch.float32 and ours["lidar_points"].shape[1] == 5
        assert torch.equal(ours["lidar_points"], theirs["lidar_points"])
        assert ours["condition"] == plain["condition"] and ours["frame_id"] == plain["frame_id"]
        assert ours["time_of_day"] == plain["time_of_day"] and ours["scraped_weather"] == plain["scraped_weather"]
        prompts = ours["prompts"]
        assert prompts["box"].shape == (len(plain["prompts"]), 4) and prompts["label"].dtype == torch.int64
        np.testing.assert_array_equal(prompts["box"].numpy(), np.array([p["box"] for p in plain["prompts"]], np.float32))
        assert prompts["label"].tolist() == [p["label"] for p in plain["prompts"]]
        np.testing.assert_array_equal(prompts["score"].numpy(), np.array([p["score"] for p in plain["prompts"]], np.float32))
    assert rows[0]["image"].shape == (3, 96, 96) and rows[0]["camera_label"].shape == (1, 96, 96)


def test_rows_pickle_for_spawned_workers(split):
    rows = with_torch_images(split, ["frame_id", "lidar_points", "prompts"])
    batch = next(iter(DataLoader(rows, batch_size=2, num_workers=1, multiprocessing_context="spawn", collate_fn=list)))
    assert [r["frame_id"] for r in batch] == split["frame_id"][:2]
    assert torch.equal(batch[0]["lidar_points"], rows[0]["lidar_points"])


def test_tensors_own_their_memory(split):
    row = with_torch_images(split, ["lidar_points", "prompts"])[0]
    tensors = [row["lidar_points"], *row["prompts"].values()]
    assert all(t.untyped_storage().nbytes() == t.numel() * t.element_size() for t in tensors)  # no view into a batch


def test_a_batch_read_at_once_equals_rows_read_one_by_one(split):
    rows = with_torch_images(split, ["frame_id", "image", "lidar_points"])
    indices = [2, 0, 1] if len(split) >= 3 else [0]
    for one, batched in zip([rows[i] for i in indices], rows.__getitems__(indices)):
        assert one["frame_id"] == batched["frame_id"] and torch.equal(one["image"], batched["image"])
        assert torch.equal(one["lidar_points"], batched["lidar_points"])


def test_streaming_split_gives_the_same_rows(split, built_384):
    out, cache = built_384
    stream = datasets.load_dataset(out, SMALL_SQUARE, split="train", streaming=True, cache_dir=cache)
    columns = ["frame_id", "image", "lidar_points", "prompts", "condition"]
    streamed = with_torch_images(stream, columns)
    assert isinstance(streamed, TorchStream)
    expected = with_torch_images(split, columns)
    got = list(streamed)
    assert [r["frame_id"] for r in got] == split["frame_id"]
    for ours, theirs in zip(got, expected):
        assert torch.equal(ours["image"], theirs["image"]) and torch.equal(ours["lidar_points"], theirs["lidar_points"])
        assert torch.equal(ours["prompts"]["box"], theirs["prompts"]["box"]) and ours["condition"] == theirs["condition"]
    loaded = [r["frame_id"] for r in DataLoader(streamed, batch_size=None, num_workers=2)]
    assert sorted(loaded) == sorted(split["frame_id"])  # each worker reads its own shards: no row twice


def test_condition_is_a_class_label_for_stratified_splits(built_384):
    out, cache = built_384
    ds = datasets.load_dataset(out, SMALL_SQUARE, cache_dir=cache)
    feature = ds["train"].features["condition"]
    assert isinstance(feature, datasets.ClassLabel) and feature.names == list(CONDITIONS)
    every = datasets.concatenate_datasets([ds[s].select_columns(["frame_id", "condition"]) for s in ds] * 4)
    parts = every.train_test_split(test_size=0.5, stratify_by_column="condition", seed=0)
    train, test = Counter(parts["train"]["condition"]), Counter(parts["test"]["condition"])
    assert set(train) == set(test) == set(every["condition"])
    assert all(abs(train[c] - test[c]) <= 1 for c in train)


def test_lidar_points_are_an_array2d(split):
    assert isinstance(split.features["lidar_points"], datasets.Array2D)
    points = split.with_format("numpy")[0]["lidar_points"]
    assert points.dtype == np.float32 and points.ndim == 2 and points.shape[1] == 5 and len(points) > 0


def test_unknown_column(split, built_384):
    with pytest.raises(KeyError, match="no column 'depth'"):
        with_torch_images(split, ["image", "depth"])
