"""Confusion matrices and the metrics of both scoring protocols (docs/method.md section 9).

This module holds the one definition of IoU and mIoU that everything reporting a score uses (the
evaluator of :mod:`zod_sam_dataset.evaluation`, training validation, the label-quality benchmark):

- ``clft`` (the authors' tables): the matrix's class 0 is background (the dataset's ignore id already
  mapped to it); IoU, precision and recall are reported for the non-background classes; mIoU is
  their mean, a class with an empty union counting 0; FW-IoU weights each non-background class by
  its share of the non-background truth pixels.
- ``standard`` (mmsegmentation / torchmetrics): ignore pixels are not in the matrix; IoU over all
  classes including background; mIoU over classes with a non-empty union; aAcc, mAcc and fwIoU.

Values are fractions in [0, 1]; an undefined value (empty union, no predicted or no true pixel) is
``None`` in the metric dicts and NaN in arrays.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Literal

import cv2
import numpy as np
import torch

Protocol = Literal["clft", "standard"]
PROTOCOLS: tuple[str, ...] = ("clft", "standard")


def check_protocol(protocol: str) -> None:
    """Raise ``ValueError`` for a protocol name other than ``clft`` or ``standard``."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"unknown protocol {protocol!r}; known: {', '.join(PROTOCOLS)}")


#: Truth values a joint histogram distinguishes: label maps are uint8.
TRUTH_LEVELS = 256


#: Largest pixel count one ``cv2.calcHist`` call takes: its float32 bins are exact up to 2**24.
_CALCHIST_PIXELS = 1 << 24


def truth_rows(num_classes: int, ignore_index: int | None = None, ignore_as: int | None = None) -> torch.Tensor:
    """(256,) int64 confusion row of each truth value when truth holds class indices.

    Value c < C -> row c; ``ignore_index`` -> ``ignore_as`` (None: left out, row C); any other value ->
    row C + 1 (invalid, refused by :func:`confusion_by_rows`).
    """
    rows = torch.full((TRUTH_LEVELS,), num_classes + 1, dtype=torch.int64)
    rows[:num_classes] = torch.arange(num_classes)
    if ignore_index is not None:
        if not 0 <= ignore_index < TRUTH_LEVELS:
            raise ValueError(f"ignore_index must be in [0, {TRUTH_LEVELS}), got {ignore_index}")
        rows[ignore_index] = num_classes if ignore_as is None else ignore_as
    return rows


def confusion_by_rows(
    prediction: torch.Tensor,
    truth: torch.Tensor,
    rows: torch.Tensor,
    num_classes: int,
    sample_group: torch.Tensor | None = None,
    num_groups: int = 1,
) -> torch.Tensor:
    """(G, C, C) int64 confusion matrices (rows truth, columns prediction), a truth value v counting in row ``rows[v]``.

    Truth values are mapped through the 256-entry table ``rows`` (dataset ids to preset classes, the
    ignore value to a class or away), never by per-pixel Python code:

    - uint8 maps on the CPU (C <= 15, so that the codes fit a byte): per sample, ``cv2.LUT`` and an add join truth row and
      prediction into one uint8 code, which a 1-D ``cv2.calcHist`` counts (:func:`_folded_opencv`);
    - other tensors, on their device: one ``torch.bincount`` over a joint (truth value, prediction)
      index in the narrowest integer type that holds it, folded onto the rows afterwards.

    Args:
        prediction: integer tensor, values in [0, C).
        truth: integer tensor of the same shape, values in [0, 256) (uint8 label maps, or class indices).
        rows: (256,) int64 row of each truth value: a class in [0, C), C (left out) or C + 1 (invalid).
        num_classes: C.
        sample_group: (B,) integer group of each sample (first dim), in [0, G); None: all in group 0.
        num_groups: G.

    Returns:
        The matrices on the inputs' device. Raises ``ValueError`` for a shape mismatch, a prediction
        outside [0, C) or truth values whose row is invalid (named).
    """
    if prediction.shape != truth.shape:
        raise ValueError(f"prediction and truth differ in shape: {tuple(prediction.shape)} vs {tuple(truth.shape)}")
    if sample_group is not None and sample_group.shape != truth.shape[:1]:
        raise ValueError(f"sample_group must have shape ({truth.shape[0]},), got {tuple(sample_group.shape)}")
    opencv = prediction.device.type == "cpu" and prediction.dtype == truth.dtype == torch.uint8 and prediction.dim() >= 2
    if opencv and prediction.numel() and num_classes * (num_classes + 2) < TRUTH_LEVELS:
        folded = _folded_opencv(prediction.numpy(), truth.numpy(), rows, num_classes, sample_group, num_groups)
    else:
        folded = torch.zeros(num_groups, num_classes + 2, num_classes, dtype=torch.int64, device=prediction.device)
        if prediction.numel():
            histogram = _truth_histogram(prediction, truth, num_classes, sample_group, num_groups)
            folded.index_add_(1, rows.to(histogram.device), histogram)
    if int(folded[:, num_classes + 1].sum()):
        values = torch.unique(truth).cpu()
        bad = values[rows.cpu()[values.long()] == num_classes + 1].tolist()
        raise ValueError(f"truth holds values outside the classes [0, {num_classes}) and the ignore value: {bad[:10]}")
    return folded[:, :num_classes]


def _folded_opencv(prediction: np.ndarray, truth: np.ndarray, rows: torch.Tensor, num_classes: int,
                   sample_group: torch.Tensor | None, num_groups: int) -> torch.Tensor:
    """(G, C + 2, C) counts of uint8 maps by OpenCV (see :func:`confusion_by_rows`), one ``calcHist``
    per sample and per 2**24 pixels.

    Each pixel's code is ``row * C + prediction`` (``cv2.LUT`` then an add), plus a lane offset
    ``(x mod L) * (C + 2) * C`` by column x: neighbouring pixels of one value then land in L different
    bins, so that long runs (a label map's large regions) do not serialise the histogram's increments
    (``histogram_lanes`` in ``benchmarks/bench_choices.py``); the L sub-histograms are summed.
    """
    samples = 1 if prediction.ndim == 2 else prediction.shape[0]
    width = prediction.shape[-1]
    prediction, truth = (np.ascontiguousarray(a).reshape(samples, -1, width) for a in (prediction, truth))
    groups = np.zeros(samples, np.int64) if sample_group is None else sample_group.cpu().numpy()
    codes = (num_classes + 2) * num_classes
    lanes = TRUTH_LEVELS // codes
    table = (rows.cpu().numpy() * num_classes).astype(np.uint8)
    step = min(prediction.shape[1], max(1, _CALCHIST_PIXELS // width))
    lane_offsets = _lane_offsets(step, width, lanes, codes)
    counts = np.zeros((num_groups, codes), np.int64)
    for sample, group in enumerate(groups):
        if cv2.minMaxLoc(prediction[sample])[1] >= num_classes:
            raise ValueError(f"prediction holds values outside [0, {num_classes})")
        for start in range(0, prediction.shape[1], step):
            code = cv2.LUT(truth[sample, start : start + step], table)
            np.add(code, prediction[sample, start : start + step], out=code)  # numpy: cv2.add would wake OpenCV's spinning pool
            np.add(code, lane_offsets[: code.shape[0]], out=code)
            histogram = cv2.calcHist([code], [0], None, [lanes * codes], [0, lanes * codes])
            counts[group] += histogram.reshape(lanes, codes).sum(axis=0).astype(np.int64)
    return torch.from_numpy(counts.reshape(num_groups, num_classes + 2, num_classes))


@functools.lru_cache(maxsize=8)
def _lane_offsets(rows: int, width: int, lanes: int, codes: int) -> np.ndarray:
    """(rows, width) uint8 ``(x mod lanes) * codes`` by column x (read-only, shared between calls)."""
    offsets = np.ascontiguousarray(np.broadcast_to((np.arange(width) % lanes * codes).astype(np.uint8), (rows, width)))
    offsets.flags.writeable = False
    return offsets


def _truth_histogram(prediction: torch.Tensor, truth: torch.Tensor, num_classes: int,
                     sample_group: torch.Tensor | None, num_groups: int) -> torch.Tensor:
    """(G, 256, C) int64 pixel counts per (group, truth value, predicted class), by ``torch.bincount``."""
    if int(prediction.max()) >= num_classes or (prediction.is_signed() and int(prediction.min()) < 0):
        raise ValueError(f"prediction holds values outside [0, {num_classes})")
    if truth.dtype != torch.uint8 and (int(truth.min()) < 0 or int(truth.max()) >= TRUTH_LEVELS):
        raise ValueError(f"truth holds values outside [0, {TRUTH_LEVELS})")
    total = num_groups * TRUTH_LEVELS * num_classes
    dtype = torch.int16 if total <= torch.iinfo(torch.int16).max else torch.int32 if total <= torch.iinfo(torch.int32).max else torch.int64
    index = truth.to(dtype) * num_classes + prediction.to(dtype)
    if sample_group is not None:
        offset = sample_group.to(device=truth.device, dtype=dtype) * (TRUTH_LEVELS * num_classes)
        index = index + offset.view(-1, *([1] * (truth.dim() - 1)))
    counts = torch.bincount(index.reshape(-1), minlength=total)
    return counts.reshape(num_groups, TRUTH_LEVELS, num_classes)


def grouped_confusion(
    prediction: torch.Tensor,
    truth: torch.Tensor,
    num_classes: int,
    ignore_index: int | None = None,
    sample_group: torch.Tensor | None = None,
    num_groups: int = 1,
) -> torch.Tensor:
    """(G, C, C) int64 confusion matrices (rows truth, columns prediction) of class-index maps.

    Args:
        prediction, truth: integer tensors of equal shape, values in [0, C) (truth may also hold
            ``ignore_index``, whose pixels are left out).
        num_classes: C.
        ignore_index: truth value in [0, 256) whose pixels are left out, if any.
        sample_group, num_groups: as :func:`confusion_by_rows`.

    Returns:
        The matrices on the inputs' device. Raises ``ValueError`` for a size mismatch or values out of range.
    """
    return confusion_by_rows(prediction, truth, truth_rows(num_classes, ignore_index), num_classes, sample_group, num_groups)


def confusion_matrix(prediction, truth, num_classes: int, ignore_index: int | None = None):
    """(C, C) int64 confusion matrix, rows = truth class, columns = predicted class.

    Args:
        prediction, truth: integer label maps of equal shape (any dims), numpy arrays or torch
            tensors, values in [0, num_classes).
        num_classes: C.
        ignore_index: truth value whose pixels are left out, if any.

    Returns:
        A numpy array for numpy inputs, else a tensor on the inputs' device.
    """
    as_numpy = not isinstance(prediction, torch.Tensor)
    matrix = grouped_confusion(torch.as_tensor(np.asarray(prediction)) if as_numpy else prediction,
                               torch.as_tensor(np.asarray(truth)) if as_numpy else truth, num_classes, ignore_index)[0]
    return matrix.numpy() if as_numpy else matrix


def _ratio(numerator: np.ndarray, denominator: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(denominator > 0, numerator / np.maximum(denominator, 1), np.nan)


def iou_per_class(matrix: np.ndarray) -> np.ndarray:
    """(C,) float64 IoU_c = TP / (TP + FP + FN); NaN where the union is empty."""
    matrix = np.asarray(matrix, dtype=np.float64)
    true_positive = np.diag(matrix)
    return _ratio(true_positive, matrix.sum(axis=0) + matrix.sum(axis=1) - true_positive)


def _value(x: float) -> float | None:
    return None if np.isnan(x) else float(x)


def _by_name(values: np.ndarray, names: Sequence[str], indices: Sequence[int]) -> dict[str, float | None]:
    return {names[c]: _value(values[c]) for c in indices}


def protocol_metrics(matrix: np.ndarray, protocol: Protocol, class_names: Sequence[str]) -> dict:
    """The metric dict of one confusion matrix under ``protocol`` (module docstring).

    Args:
        matrix: (C, C) integer confusion matrix, rows truth, columns prediction; for ``clft`` class 0
            is background and the ignore pixels are already counted in it.
        protocol: "clft" or "standard".
        class_names: C names in index order.

    Returns:
        ``{"miou", "iou", "precision", "recall", "fwiou"}`` plus ``"aacc", "macc"`` for ``standard``;
        ``iou`` / ``precision`` / ``recall`` map a class name to a fraction or None (undefined), over
        the non-background classes (``clft``) or all classes (``standard``). ``miou`` is None only
        when no class qualifies (``standard`` with an empty matrix).
    """
    check_protocol(protocol)
    matrix = np.asarray(matrix, dtype=np.int64)
    classes = matrix.shape[0]
    if matrix.shape != (classes, classes) or len(class_names) != classes:
        raise ValueError(f"need a square matrix with one name per class, got {matrix.shape} and {len(class_names)} names")
    true_positive = np.diag(matrix).astype(np.float64)
    truth_pixels = matrix.sum(axis=1).astype(np.float64)
    iou = iou_per_class(matrix)
    precision = _ratio(true_positive, matrix.sum(axis=0).astype(np.float64))
    recall = _ratio(true_positive, truth_pixels)
    scored = range(1, classes) if protocol == "clft" else range(classes)
    result = {
        "iou": _by_name(iou, class_names, scored),
        "precision": _by_name(precision, class_names, scored),
        "recall": _by_name(recall, class_names, scored),
    }
    if protocol == "clft":
        objects = np.nan_to_num(iou[1:], nan=0.0)  # an empty union counts 0
        result["miou"] = float(objects.mean()) if classes > 1 else None
        result["fwiou"] = _frequency_weighted(objects, truth_pixels[1:]) if classes > 1 else None
        return result
    total = truth_pixels.sum()
    present = ~np.isnan(iou)
    result["miou"] = float(iou[present].mean()) if present.any() else None
    result["aacc"] = float(true_positive.sum() / total) if total else None
    result["macc"] = float(np.nanmean(recall)) if total else None
    result["fwiou"] = _frequency_weighted(np.nan_to_num(iou, nan=0.0), truth_pixels)
    return result


def _frequency_weighted(values: np.ndarray, pixels: np.ndarray) -> float | None:
    """sum(pixels * values) / sum(pixels) of (K,) float64 ``values`` in [0, 1] and (K,) whole pixel counts
    (None when there are no pixels).

    Computed in this order it cannot leave [0, 1] (unlike a sum of ``pixels / total * values``, which
    reaches 1.0000000000000002 for exact predictions): each product rounds to at most its pixel count,
    float addition is monotonic, and the pixel total is an exact integer below 2**53.
    """
    total = pixels.sum()
    return float(np.sum(pixels * values) / total) if total else None
