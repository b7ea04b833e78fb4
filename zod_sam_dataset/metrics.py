"""Confusion matrices and IoU over label maps (the base of label-quality checks and evaluation)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np


def confusion_matrix(prediction: np.ndarray, truth: np.ndarray, num_classes: int, ignore_index: int | None = None) -> np.ndarray:
    """(C, C) int64 confusion matrix, rows = truth class, columns = predicted class.

    Args:
        prediction, truth: integer label maps of equal shape (any dims), values in [0, num_classes).
        num_classes: C.
        ignore_index: truth value whose pixels are left out, if any.
    """
    prediction = np.asarray(prediction).reshape(-1).astype(np.int64)
    truth = np.asarray(truth).reshape(-1).astype(np.int64)
    if prediction.shape != truth.shape:
        raise ValueError(f"prediction and truth differ in size: {prediction.size} vs {truth.size}")
    keep = truth != ignore_index if ignore_index is not None else np.ones(truth.shape, dtype=bool)
    prediction, truth = prediction[keep], truth[keep]
    for name, values in (("prediction", prediction), ("truth", truth)):
        if values.size and (values.min() < 0 or values.max() >= num_classes):
            raise ValueError(f"{name} holds values outside [0, {num_classes})")
    return np.bincount(truth * num_classes + prediction, minlength=num_classes * num_classes).reshape(num_classes, num_classes)


def accumulate(pairs: Iterable[tuple[np.ndarray, np.ndarray]], num_classes: int, ignore_index: int | None = None) -> np.ndarray:
    """Sum of :func:`confusion_matrix` over ``(prediction, truth)`` pairs (pixels of all maps pooled)."""
    total = np.zeros((num_classes, num_classes), dtype=np.int64)
    for prediction, truth in pairs:
        total += confusion_matrix(prediction, truth, num_classes, ignore_index)
    return total


def iou_per_class(matrix: np.ndarray) -> np.ndarray:
    """(C,) float64 IoU_c = TP / (TP + FP + FN); NaN where the union is empty."""
    matrix = np.asarray(matrix, dtype=np.float64)
    true_positive = np.diag(matrix)
    union = matrix.sum(axis=0) + matrix.sum(axis=1) - true_positive
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, true_positive / union, np.nan)


def mean_iou(matrix: np.ndarray, classes: Sequence[int]) -> float:
    """Mean IoU over ``classes``, a class with an empty union counting 0 (the paper's protocol)."""
    iou = iou_per_class(matrix)[list(classes)]
    return float(np.nan_to_num(iou, nan=0.0).mean())
