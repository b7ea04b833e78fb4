"""with_torch_images: the tensors of with_format("torch"), decoded by torchvision."""

from __future__ import annotations

import datasets
import pytest
import torch
from torch.utils.data import DataLoader

from zod_sam_dataset.reading import with_torch_images


@pytest.fixture(scope="module")
def split(built_zod_sam, tmp_path_factory) -> datasets.Dataset:
    out, _ = built_zod_sam
    return datasets.load_dataset(str(out), "frames-384", split="train", cache_dir=str(tmp_path_factory.mktemp("hf")))


def test_same_tensors_as_the_torch_format(split):
    columns = ["image", "camera_label", "lidar_image", "lidar_label", "sam_label"]
    fast = with_torch_images(split, columns)
    reference = split.select_columns(columns).with_format("torch", dtype=torch.uint8)
    for index in range(len(split)):
        ours, theirs = fast[index], reference[index]
        for column in columns:
            assert ours[column].dtype == torch.uint8 and torch.equal(ours[column], theirs[column]), (index, column)
    assert fast[0]["image"].shape[0] == 3 and fast[0]["camera_label"].shape[0] == 1


def test_other_columns_pass_through_and_batches_collate(split):
    fast = with_torch_images(split, ["frame_id", "image", "lidar_points"])
    row = fast[0]
    assert row["frame_id"] == split[0]["frame_id"]
    assert torch.equal(torch.tensor(row["lidar_points"]), torch.tensor(split[0]["lidar_points"]))
    batch = next(iter(DataLoader(with_torch_images(split, ["image"]), batch_size=2)))
    assert batch["image"].shape == (2, 3, 96, 96)


def test_unknown_column(split):
    with pytest.raises(KeyError, match="no column 'depth'"):
        with_torch_images(split, ["image", "depth"])
