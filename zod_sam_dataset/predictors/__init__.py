"""Mask predictors: image + box prompts -> boolean masks + scores (SPEC section 4).

Backends ``sam`` (Segment Anything), ``grabcut`` (OpenCV GrabCut) and ``box`` (the box itself), all
behind :class:`MaskPredictor`; :func:`make_predictor` builds the one a config names.
"""

from __future__ import annotations

from ..config import PredictorConfig
from .base import MaskPrediction, MaskPredictor, WorkingFrame, to_working_frame
from .box import BoxPredictor, box_masks
from .checkpoints import SAM_BUILDERS, CheckpointError, CheckpointNotFoundError, load_sam
from .grabcut import GrabCutPredictor
from .sam import SamMaskPredictor, recommended_batch_size


def make_predictor(config: PredictorConfig) -> MaskPredictor:
    """The predictor of ``config.backend``.

    Raises:
        CheckpointNotFoundError, CheckpointError: for the ``sam`` backend, when its checkpoint is
            missing or unusable.
    """
    if config.backend == "sam":
        return SamMaskPredictor.from_checkpoint(config)
    if config.backend == "grabcut":
        return GrabCutPredictor(config)
    return BoxPredictor(config)


__all__ = [
    "SAM_BUILDERS",
    "BoxPredictor",
    "CheckpointError",
    "CheckpointNotFoundError",
    "GrabCutPredictor",
    "MaskPrediction",
    "MaskPredictor",
    "SamMaskPredictor",
    "WorkingFrame",
    "box_masks",
    "load_sam",
    "make_predictor",
    "recommended_batch_size",
    "to_working_frame",
]
