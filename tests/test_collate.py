"""collate_rows: whole rows batched for a DataLoader (stacked images, lists for variable-length columns)."""

from __future__ import annotations

import datasets
import pytest
import torch
from torch.utils.data import DataLoader

from helpers import SMALL_SQUARE
from zod_sam_dataset.collate import collate_column, collate_rows
from zod_sam_dataset.reading import with_torch_images


@pytest.fixture(scope="module")
def rows(built_zod_sam, tmp_path_factory):
    out, _ = built_zod_sam
    split = datasets.load_dataset(str(out), SMALL_SQUARE, split="train", cache_dir=str(tmp_path_factory.mktemp("hf")))
    return with_torch_images(split)


def test_whole_rows_through_a_data_loader(rows):
    size = min(3, len(rows))
    batch = next(iter(DataLoader(rows, batch_size=size, collate_fn=collate_rows)))
    expected = [rows[i] for i in range(size)]
    assert batch["image"].shape == (size, 3, 96, 96) and batch["image"].dtype == torch.uint8
    for column in ("sam_label", "camera_label", "lidar_label"):
        assert batch[column].shape == (size, 1, 96, 96)
        assert all(torch.equal(batch[column][i], expected[i][column]) for i in range(size))
    assert batch["condition"].dtype == torch.int64 and batch["condition"].tolist() == [r["condition"] for r in expected]
    assert batch["frame_id"] == [r["frame_id"] for r in expected]
    assert [p.shape for p in batch["lidar_points"]] == [r["lidar_points"].shape for r in expected]
    assert all(torch.equal(a, r["lidar_points"]) for a, r in zip(batch["lidar_points"], expected))
    assert [p["box"].shape for p in batch["prompts"]] == [r["prompts"]["box"].shape for r in expected]


def test_columns_that_cannot_stack_stay_lists():
    image = torch.zeros(3, 4, 4, dtype=torch.uint8)
    with_missing = collate_column([image, None])  # a frame without LiDAR image
    assert isinstance(with_missing, list) and with_missing[0] is image and with_missing[1] is None
    ragged = [torch.zeros(2, 5), torch.zeros(7, 5)]
    assert [id(t) for t in collate_column(ragged)] == [id(t) for t in ragged]
    assert collate_column([torch.zeros(2), torch.zeros(2, dtype=torch.int64)])[1].dtype == torch.int64  # dtypes differ: a list
    assert collate_column([1.5, 2.0]).dtype == torch.float32 and collate_column([True, False]).dtype == torch.bool
    assert collate_column([1, 2.5]) == [1, 2.5]  # mixed number types are not guessed


def test_bad_batches():
    with pytest.raises(ValueError, match="empty batch"):
        collate_rows([])
    with pytest.raises(ValueError, match="different columns"):
        collate_rows([{"a": 1}, {"b": 2}])
