"""Evaluation (docs/method.md section 9): the confusion-matrix evaluator both protocols share, and the
routes that score a built split from a predictions folder or a model into a result record.

- :class:`SegmentationEvaluator` (:mod:`.evaluator`): reset / process / evaluate; used by training
  validation, the label-quality benchmark and ``zod-sam eval``.
- :mod:`.predictions`: the predictions-folder format (one single-channel PNG per frame).
- :mod:`.run`: ``zod-sam eval``: a split, a source, a protocol -> :class:`~zod_sam_dataset.records.EvaluationRecord`.
- :mod:`.commands`: the ``zod-sam eval`` / ``leaderboard`` commands.

The names below are imported on first use (PEP 562), so that importing this package (the CLI builds
its parser from :mod:`.commands`) imports no torch.
"""

from __future__ import annotations

import importlib

#: Public name -> the module that defines it.
_EXPORTS = {
    "ALL": ".evaluator", "DEFAULT_IGNORE_INDEX": ".evaluator", "SegmentationEvaluator": ".evaluator",
    "predicted_classes": ".evaluator", "PROTOCOLS": "..metrics", "protocol_metrics": "..metrics",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name], __name__), name)
