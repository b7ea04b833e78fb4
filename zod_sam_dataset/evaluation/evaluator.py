"""Segmentation evaluation over a confusion matrix (detectron2 ``SemSegEvaluator`` style).

One evaluator for every score the project reports (docs/method.md section 9): ``reset()``, then
``process(prediction, target, groups)`` per batch (one joint histogram per batch, on the tensors' device),
then ``evaluate()``. The metrics of a matrix come from :func:`~zod_sam_dataset.metrics.protocol_metrics`
under one of two protocols:

- ``clft`` (the authors' scoring, the paper's tables): target pixels equal to ``ignore_index`` are
  counted as background (class 0), as the authors' configs map dataset ids {0, 1} -> 0.
- ``standard`` (mmsegmentation / torchmetrics): target pixels equal to ``ignore_index`` are left out.

Example (training validation; targets mapped by the preset, ignore pixels = ``ignore_index``)::

    evaluator = SegmentationEvaluator(4, "clft", ignore_index=255, class_names=preset.class_names)
    for batch in loader:
        evaluator.process(predicted_classes(model(rgb, lidar)), targets, groups=batch["condition"])
    scores = evaluator.evaluate()          # scores["groups"]["all"]["miou"], scores["overall"]

:meth:`SegmentationEvaluator.from_preset` builds one that takes the dataset's label ids directly.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import torch

from ..metrics import Protocol, check_protocol, confusion_by_rows, protocol_metrics, truth_rows
from ..taxonomy import CONDITIONS, TrainingPreset, training_preset

#: Index that preset-mapped targets use for the dataset's ignore id (the loss' ``ignore_index``).
DEFAULT_IGNORE_INDEX = 255
#: Name of the group that pools every processed frame.
ALL = "all"


class BatchCounts(NamedTuple):
    """One batch's counts: its group names (None: ungrouped), (G, C, C) int64 matrices and frames per group."""

    groups: list[str | None]
    matrices: torch.Tensor
    frames: list[int]


def predicted_classes(logits: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) class scores -> (B, H, W) int64 class indices, equal to ``logits.argmax(1)`` (the first
    maximum on ties) but computed as ``logits.max(1).indices``: on the CPU, torch's ``argmax`` over the
    channels of an NCHW tensor is slower (``argmax`` in ``benchmarks/bench_choices.py``)."""
    return logits.max(1).indices


def _as_tensor(values) -> torch.Tensor:
    return values if isinstance(values, torch.Tensor) else torch.from_numpy(np.ascontiguousarray(values))


class SegmentationEvaluator:
    """Confusion matrices per frame group (condition) and pooled over all frames, and their metrics.

    Args:
        num_classes: C, the prediction classes (index 0 is background).
        protocol: "clft" or "standard" (module docstring).
        ignore_index: target value of ignored pixels (None: every target pixel is a class).
        class_names: C names in index order (default ``class_0`` ...).
        preset: when given, targets are *dataset* label ids, mapped through it (its ignore ids are the
            ignored pixels; ``ignore_index`` is then unused).

    Targets are mapped to confusion rows by a 256-entry table (:func:`~zod_sam_dataset.metrics.confusion_by_rows`),
    never by per-pixel Python code.
    """

    def __init__(
        self,
        num_classes: int,
        protocol: Protocol = "clft",
        *,
        ignore_index: int | None = DEFAULT_IGNORE_INDEX,
        class_names: Sequence[str] | None = None,
        preset: TrainingPreset | None = None,
    ) -> None:
        check_protocol(protocol)
        if num_classes < 2:
            raise ValueError(f"need at least 2 classes (background and one more), got {num_classes}")
        self.num_classes = num_classes
        self.protocol = protocol
        self.ignore_index = ignore_index
        self.class_names = tuple(class_names) if class_names is not None else tuple(f"class_{i}" for i in range(num_classes))
        if len(self.class_names) != num_classes:
            raise ValueError(f"{len(self.class_names)} class names for {num_classes} classes")
        if preset is not None and len(preset.classes) != num_classes:
            raise ValueError(f"preset {preset.name!r} has {len(preset.classes)} classes, not {num_classes}")
        self.preset = preset
        self._rows = self._truth_rows()
        self.reset()

    def _truth_rows(self) -> torch.Tensor:
        """(256,) confusion row of each target value (C: left out, C + 1: invalid)."""
        ignore_as = 0 if self.protocol == "clft" else None  # clft: ignored pixels count as background
        if self.preset is None:
            return truth_rows(self.num_classes, self.ignore_index, ignore_as)
        rows = torch.from_numpy(self.preset.lookup_table(0, "background").astype(np.int64))
        rows[list(self.preset.ignore_ids)] = self.num_classes if ignore_as is None else ignore_as
        return rows

    @classmethod
    def from_preset(cls, preset: str | TrainingPreset, protocol: Protocol = "clft") -> SegmentationEvaluator:
        """An evaluator whose ``process`` takes dataset label ids (e.g. ``camera_label``) as targets."""
        preset = training_preset(preset) if isinstance(preset, str) else preset
        return cls(len(preset.classes), protocol, class_names=preset.class_names, preset=preset)

    def reset(self) -> None:
        """Forget every processed frame."""
        self._matrices: dict[str | None, torch.Tensor] = {}
        self._frames: dict[str | None, int] = {}

    def process(self, prediction, target, groups: Sequence[str] | None = None) -> None:
        """Add one batch (:meth:`count` then :meth:`add`).

        Args:
            prediction: (B, H, W) or (H, W) integer class indices in [0, C), torch or numpy.
            target: the same shape: class indices or ``ignore_index`` (dataset ids with ``preset``);
                a (B, 1, H, W) label batch is accepted too.
            groups: B group names (e.g. conditions), or None (the frames count only in ``all``).
        """
        self.add(self.count(prediction, target, groups))

    def count(self, prediction, target, groups: Sequence[str] | None = None) -> BatchCounts:
        """The confusion matrices of one batch (arguments as :meth:`process`), not yet added.

        It reads nothing of the evaluator's state, so loader threads can count batches while the
        main thread :meth:`add` s them.
        """
        prediction, target = _as_tensor(prediction), _as_tensor(target)
        if target.dim() == prediction.dim() + 1 and target.shape[1] == 1:
            target = target[:, 0]
        if prediction.dim() == 2:
            prediction, target = prediction[None], target[None]
        target = target.to(prediction.device)
        batch = prediction.shape[0]
        if groups is None:
            names: list[str | None] = [None]
            sample_group = None
        else:
            if len(groups) != batch:
                raise ValueError(f"{len(groups)} group names for a batch of {batch}")
            names = list(dict.fromkeys(groups))
            sample_group = torch.tensor([names.index(g) for g in groups], device=prediction.device)
        matrices = confusion_by_rows(prediction, target, self._rows, self.num_classes, sample_group, len(names))
        frames = [batch] if groups is None else [list(groups).count(n) for n in names]
        return BatchCounts(names, matrices, frames)

    def add(self, counts: BatchCounts) -> None:
        """Accumulate a batch counted by :meth:`count`."""
        for name, matrix, frames in zip(counts.groups, counts.matrices, counts.frames):
            if name in self._matrices:
                self._matrices[name] += matrix
            else:
                self._matrices[name] = matrix.clone()
            self._frames[name] = self._frames.get(name, 0) + frames

    def group_names(self) -> list[str]:
        """The condition groups seen so far, in table order (known conditions first, then sorted)."""
        seen = [name for name in self._matrices if name is not None]
        known = [c for c in CONDITIONS if c in seen]
        return known + sorted(set(seen) - set(known))

    def confusion(self) -> dict[str, np.ndarray]:
        """(C, C) int64 matrices by group: ``all`` (every frame) and one per condition group seen."""
        zero = np.zeros((self.num_classes, self.num_classes), dtype=np.int64)
        by_group = {name: matrix.cpu().numpy() for name, matrix in self._matrices.items()}
        result = {ALL: sum(by_group.values(), zero)}
        result.update((name, by_group[name]) for name in self.group_names())
        return result

    def evaluate(self) -> dict:
        """Scores: ``{"groups": {group: {"frames", "confusion", **protocol_metrics}}, "overall"}``.

        ``confusion`` is a list of int lists (rows truth). ``overall`` is the unweighted mean over the
        condition groups of their ``miou`` and per-class ``iou`` (``clft``: an undefined IoU counts 0;
        ``standard``: undefined values are skipped), or None without condition groups.
        """
        frames = {ALL: sum(self._frames.values())} | {g: self._frames[g] for g in self.group_names()}
        groups = {
            name: {"frames": frames[name], "confusion": matrix.tolist(), **protocol_metrics(matrix, self.protocol, self.class_names)}
            for name, matrix in self.confusion().items()
        }
        return {"groups": groups, "overall": self._overall([groups[g] for g in self.group_names()])}

    def _overall(self, conditions: list[dict]) -> dict | None:
        if not conditions:
            return None

        def mean(values: list[float | None]) -> float | None:
            if self.protocol == "clft":
                return float(np.mean([v or 0.0 for v in values]))
            defined = [v for v in values if v is not None]
            return float(np.mean(defined)) if defined else None

        names = list(conditions[0]["iou"])
        return {
            "miou": mean([g["miou"] for g in conditions]),
            "iou": {name: mean([g["iou"][name] for g in conditions]) for name in names},
        }
