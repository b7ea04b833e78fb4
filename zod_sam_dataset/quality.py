"""Label quality of a predictor against exact truth (synthetic trees), per condition.

The dataset's ``sam_label`` of each frame (``frames-768`` geometry) is compared with the truth map
resized to the same grid by nearest neighbour; confusion matrices are pooled over the frames of each
condition and over all frames.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np

from .config import ZodBuildConfig
from .fusion import output_sizes, to_output_geometry
from .metrics import confusion_matrix, iou_per_class
from .pipeline import annotate_frame
from .predictors import MaskPredictor
from .sources.zod import ZodSource
from .taxonomy import LABEL_NAMES, OBJECT_CLASSES, condition_of, label_id

OBJECT_IDS: tuple[int, ...] = tuple(label_id(name) for name in OBJECT_CLASSES)


def truth_confusion(
    source: ZodSource,
    frame_ids: Iterable[str],
    read_truth: Callable[[str], np.ndarray],
    config: ZodBuildConfig,
    predictor: MaskPredictor,
) -> dict[str, np.ndarray]:
    """Confusion matrices (6x6 int64, rows truth) per condition and under ``"all"``.

    Args:
        source: where frames are read (LiDAR is not needed).
        frame_ids: frames to score.
        read_truth: frame id -> (H, W) uint8 truth at full resolution.
        config: the build config (prompts, geometry, fusion).
        predictor: the mask predictor under test.
    """
    matrices: dict[str, np.ndarray] = {"all": np.zeros((len(LABEL_NAMES),) * 2, dtype=np.int64)}
    for frame_id in frame_ids:
        frame = source.read(frame_id, with_lidar=False)
        size = output_sizes(frame.image_size, config.geometry).full
        predicted = to_output_geometry(annotate_frame(frame, config, predictor).fused, size)
        truth = to_output_geometry(read_truth(frame_id), size)
        matrix = confusion_matrix(predicted, truth, len(LABEL_NAMES))
        condition = condition_of(frame.time_of_day, frame.scraped_weather)
        matrices.setdefault(condition, np.zeros_like(matrix))
        matrices[condition] += matrix
        matrices["all"] += matrix
    return matrices


def quality_summary(matrices: dict[str, np.ndarray]) -> dict[str, dict]:
    """Per group: object-class IoU (%) by name and their mean over classes with a non-empty union (mIoU %)."""
    summary = {}
    for group, matrix in sorted(matrices.items()):
        iou = iou_per_class(matrix)
        summary[group] = {
            "pixels": int(matrix.sum()),
            "iou": {LABEL_NAMES[c]: (None if np.isnan(iou[c]) else round(100 * float(iou[c]), 2)) for c in OBJECT_IDS},
            "miou": round(100 * float(np.nanmean(iou[list(OBJECT_IDS)])), 2),
        }
    return summary
