"""Confusion-matrix IoU against torchmetrics' independent implementation."""

import numpy as np
import pytest
import torch
from torchmetrics.classification import MulticlassConfusionMatrix, MulticlassJaccardIndex

from zod_sam_dataset.metrics import accumulate, confusion_matrix, iou_per_class, mean_iou


def test_confusion_matrix_and_iou_match_torchmetrics():
    rng = np.random.default_rng(3)
    truth = rng.integers(0, 6, size=(4, 40, 50))
    prediction = np.where(rng.random(truth.shape) < 0.7, truth, rng.integers(0, 6, size=truth.shape))
    ours = accumulate(zip(prediction, truth), 6, ignore_index=1)
    theirs = MulticlassConfusionMatrix(num_classes=6, ignore_index=1)(torch.from_numpy(prediction), torch.from_numpy(truth))
    assert np.array_equal(ours, theirs.numpy())
    jaccard = MulticlassJaccardIndex(num_classes=6, average="none", ignore_index=1)(torch.from_numpy(prediction), torch.from_numpy(truth))
    keep = np.arange(6) != 1
    assert np.allclose(iou_per_class(ours)[keep], jaccard.numpy()[keep])


def test_empty_union_is_nan_and_counts_zero_in_the_mean():
    matrix = confusion_matrix(np.array([0, 0, 2]), np.array([0, 0, 2]), 4)
    iou = iou_per_class(matrix)
    assert iou[0] == 1.0 and iou[2] == 1.0 and np.isnan(iou[1]) and np.isnan(iou[3])
    assert mean_iou(matrix, [1, 2, 3]) == pytest.approx(1 / 3)


def test_bad_inputs_are_rejected():
    with pytest.raises(ValueError, match="differ"):
        confusion_matrix(np.zeros(3), np.zeros(4), 2)
    with pytest.raises(ValueError, match="outside"):
        confusion_matrix(np.array([5]), np.array([0]), 2)
