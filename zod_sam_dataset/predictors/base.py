"""The mask-predictor interface shared by every backend (docs/method.md section 4).

A predictor takes one full-resolution RGB image and N box prompts in original pixels and returns N
boolean masks at the working resolution (long side ``PredictorConfig.working_long_side``) plus one
quality score per prompt. The helpers here do the part every backend shares: checking the inputs
and bringing image and boxes to the working resolution.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from .. import geometry

#: SAM stability: the mask thresholded at ``mask_threshold`` +- this many logits (SAM's own default, ``stability_score_offset``).
STABILITY_OFFSET = 1.0


@dataclass(frozen=True)
class MaskPrediction:
    """Masks and scores for the N prompts of one image.

    Attributes:
        masks: (N, h, w) bool, at the working resolution (h, w).
        scores: (N,) float32, one quality score per prompt (meaning depends on the backend).
        stability: (N,) float32 SAM stability score per prompt (IoU of the masks thresholded at
            ``mask_threshold`` +- :data:`STABILITY_OFFSET`, from the same logits; NaN for an empty mask), or None for
            backends without logits (docs/method.md section 11).
    """

    masks: np.ndarray
    scores: np.ndarray
    stability: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.masks.ndim != 3 or self.masks.dtype != np.bool_:
            raise ValueError(f"masks must be (N, h, w) bool, got {self.masks.shape} {self.masks.dtype}")
        if self.scores.shape != (self.masks.shape[0],) or self.scores.dtype != np.float32:
            raise ValueError(
                f"scores must be ({self.masks.shape[0]},) float32, got {self.scores.shape} {self.scores.dtype}"
            )
        if self.stability is not None and (self.stability.shape != self.scores.shape or self.stability.dtype != np.float32):
            raise ValueError(f"stability must be ({self.masks.shape[0]},) float32, got {self.stability.shape} {self.stability.dtype}")


@runtime_checkable
class MaskPredictor(Protocol):
    """Anything that turns an image and box prompts into masks."""

    def predict(self, image: np.ndarray, boxes: np.ndarray) -> MaskPrediction:
        """Masks for ``boxes`` on ``image``.

        Args:
            image: (H, W, 3) uint8 RGB at full resolution.
            boxes: (N, 4) float64 [x1, y1, x2, y2] in original pixels; N may be 0.

        Returns:
            A :class:`MaskPrediction` with (N, h, w) masks at the working resolution.
        """
        ...


@runtime_checkable
class FrameBatchingPredictor(Protocol):
    """A predictor that embeds several frames per model forward (the model backends).

    Attributes:
        encoder_batch: frames per image-encoder forward.
    """

    encoder_batch: int

    def set_frames(self, images: Sequence[np.ndarray]) -> None:
        """Announce the (H, W, 3) uint8 full-resolution images whose prompts come next."""
        ...


@dataclass(frozen=True)
class WorkingFrame:
    """An image and its prompts brought to the working resolution.

    Attributes:
        image: (h, w, 3) uint8 RGB, resized with cv2 INTER_LINEAR.
        boxes: (N, 4) float64 [x1, y1, x2, y2] in working pixels (original boxes times ``scale``).
        scale: working pixels per original pixel.
    """

    image: np.ndarray
    boxes: np.ndarray
    scale: float

    @property
    def size(self) -> tuple[int, int]:
        """(w, h) of the working image."""
        return (int(self.image.shape[1]), int(self.image.shape[0]))


def check_inputs(image: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Validate a predictor's inputs; returns ``boxes`` as an (N, 4) float64 array.

    Raises:
        ValueError: naming the argument when the image is not (H, W, 3) uint8 or the boxes are not
            a finite (N, 4) array.
    """
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        shape = getattr(image, "shape", None)
        dtype = getattr(image, "dtype", type(image).__name__)
        raise ValueError(f"image must be an (H, W, 3) uint8 RGB array, got shape {shape} dtype {dtype}")
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise ValueError(f"image is empty: shape {image.shape}")
    boxes = np.asarray(boxes, dtype=np.float64)
    if boxes.size == 0:
        boxes = boxes.reshape(0, 4)
    if boxes.ndim != 2 or boxes.shape[1] != 4:
        raise ValueError(f"boxes must be an (N, 4) array of [x1, y1, x2, y2], got shape {boxes.shape}")
    if not np.isfinite(boxes).all():
        raise ValueError("boxes must be finite (found NaN or inf)")
    return boxes


def to_working_frame(image: np.ndarray, boxes: np.ndarray, long_side: int) -> WorkingFrame:
    """Resize ``image`` so its long side is ``long_side`` and scale ``boxes`` by the same factor.

    Args:
        image: (H, W, 3) uint8 RGB at full resolution.
        boxes: (N, 4) float64 [x1, y1, x2, y2] in original pixels.
        long_side: long side of the working resolution (3848x2168 -> 1024x576 for 1024).
    """
    boxes = check_inputs(image, boxes)
    height, width = image.shape[:2]
    size = geometry.working_size(width, height, long_side)
    scale = geometry.working_scale(width, height, long_side)
    return WorkingFrame(image=geometry.resize_image(image, size), boxes=boxes * scale, scale=scale)


def box_pixel_bounds(boxes: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Integer pixel ranges covered by boxes under the pixel-centre rule of the ``box`` backend.

    Pixel (u, v) lies in a box iff x1 <= u + 0.5 < x2 and y1 <= v + 0.5 < y2, i.e. u in
    [ceil(x1 - 0.5), ceil(x2 - 0.5)), clipped to the image.

    Args:
        boxes: (N, 4) float64 [x1, y1, x2, y2] in working pixels.
        size: (w, h) of the working image.

    Returns:
        (N, 4) int64 [u0, v0, u1, v1] with exclusive ends, 0 <= u0 <= u1 <= w (likewise v);
        an empty box has u0 == u1 or v0 == v1.
    """
    bounds = np.ceil(boxes - 0.5).astype(np.int64)
    limits = np.array([size[0], size[1], size[0], size[1]], dtype=np.int64)
    bounds = np.clip(bounds, 0, limits)
    bounds[:, 2:] = np.maximum(bounds[:, 2:], bounds[:, :2])
    return bounds


def empty_prediction(size: tuple[int, int]) -> MaskPrediction:
    """The prediction for zero prompts on a working image of ``size`` = (w, h)."""
    return MaskPrediction(
        masks=np.zeros((0, size[1], size[0]), dtype=bool), scores=np.zeros(0, dtype=np.float32)
    )
