"""Evaluation (docs/method.md section 9): the confusion-matrix evaluator both protocols share, and the
routes that score a built split from a predictions folder or a model into a result record.

- :class:`SegmentationEvaluator` (:mod:`.evaluator`): reset / process / evaluate; used by training
  validation, the label-quality benchmark and ``zod-sam eval``.
- :mod:`.predictions`: the predictions-folder format (one single-channel PNG per frame).
- :mod:`.run`: ``zod-sam eval``: a split, a source, a protocol -> :class:`~zod_sam_dataset.records.EvaluationRecord`.
"""

from ..metrics import PROTOCOLS, protocol_metrics
from .evaluator import ALL, DEFAULT_IGNORE_INDEX, SegmentationEvaluator, predicted_classes

__all__ = ["ALL", "DEFAULT_IGNORE_INDEX", "PROTOCOLS", "SegmentationEvaluator", "predicted_classes", "protocol_metrics"]
