"""Mask predictors: image + box prompts -> boolean masks + scores (docs/method.md section 4).

Backends ``sam`` (Segment Anything), ``hq_sam`` (HQ-SAM), ``sam2`` (SAM 2), ``grabcut`` (OpenCV GrabCut)
and ``box`` (the box itself), all behind :class:`MaskPredictor`; :func:`make_predictor` builds the one a
config names. The three model backends share one batched flow (:class:`~.sam.SamMaskPredictor`).

The model names (``SamMaskPredictor``, ``load_sam``, ``BackendNotInstalledError`` ...) are imported on first use,
so that box and GrabCut builds (and their worker processes) never pay for importing torch and
segment-anything; HQ-SAM's and SAM 2's packages are imported only when their backend is built.
"""

from __future__ import annotations

import importlib

from ..config import MODEL_BACKENDS, PredictorConfig
from ..errors import CheckpointError, CheckpointNotFoundError
from .base import FrameBatchingPredictor, MaskPrediction, MaskPredictor, WorkingFrame, to_working_frame
from .box import BoxPredictor, box_masks
from .grabcut import GrabCutPredictor

#: Names served lazily from the torch-backed modules: name -> submodule.
_SAM_NAMES = {
    "SAM_BUILDERS": "checkpoints",
    "BackendNotInstalledError": "checkpoints",
    "load_model": "checkpoints",
    "load_sam": "checkpoints",
    "SamMaskPredictor": "sam",
    "recommended_batch_size": "sam",
}


def __getattr__(name: str):
    """Import a SAM name from its submodule on first access (PEP 562)."""
    if name in _SAM_NAMES:
        module = importlib.import_module(f".{_SAM_NAMES[name]}", __name__)
        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def make_predictor(config: PredictorConfig) -> MaskPredictor:
    """The predictor of ``config.backend``.

    Raises:
        BackendNotInstalledError: a model backend whose package is not installed.
        CheckpointNotFoundError, CheckpointError: for a model backend (``sam``, ``hq_sam``, ``sam2``),
            when its checkpoint is missing or unusable.
    """
    if config.backend in MODEL_BACKENDS:
        from .sam import SamMaskPredictor

        return SamMaskPredictor.from_checkpoint(config)
    if config.backend == "grabcut":
        return GrabCutPredictor(config)
    return BoxPredictor(config)


__all__ = [
    "SAM_BUILDERS",
    "BackendNotInstalledError",
    "BoxPredictor",
    "CheckpointError",
    "CheckpointNotFoundError",
    "FrameBatchingPredictor",
    "GrabCutPredictor",
    "MaskPrediction",
    "MaskPredictor",
    "SamMaskPredictor",
    "WorkingFrame",
    "box_masks",
    "load_model",
    "load_sam",
    "make_predictor",
    "recommended_batch_size",
    "to_working_frame",
]
