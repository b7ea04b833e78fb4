"""One raw ZOD frame -> one dataset example (the per-frame flow; columns in docs/format.md, "Columns").

``annotate_frame`` does the geometry-independent work (prompt selection, masks, priority fusion at working
resolution); ``render_examples`` turns it into the columns of the output geometries:

- ``frames-768``: short side 768, aspect kept (the released geometry). Labels nearest from the fused map,
  image INTER_LINEAR from the full-resolution original, camera labels and LiDAR products on this grid.
- ``frames-384``: the ``frames-768`` example squashed to 384x384, as the paper's training and statistics
  consumed the released data: label maps and the LiDAR image nearest, the image INTER_AREA from the
  ``frames-768`` image, LiDAR point coordinates rescaled.

The ``frames-768`` example is rendered once per frame, whichever geometries are asked for.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .config import ZodBuildConfig
from .fusion import fuse_masks, output_sizes, to_output_geometry
from .geometry import resize_image, resize_label, working_scale
from .geometry_names import GEOMETRIES, SHORT_SIDE, geometry_kind
from .labels import camera_labels
from .lidar import lidar_products
from .predictors import MaskPredictor
from .predictors.base import box_pixel_bounds
from .prompts import UnpromptedBoxes, prompt_candidates, select_prompts, unprompted_boxes
from .sources.frame import FrameError, RawFrame
from .taxonomy import condition_of
from .triage.signals import MaskRegions, depth_signals, geometry_signals, mask_regions, prompt_records

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class FrameAnnotation:
    """Geometry-independent result of stages 1-2 and fusion for one frame.

    Attributes:
        boxes: (K, 4) float64 kept prompt boxes [x1, y1, x2, y2] in original pixels.
        labels: (K,) int64 label ids (2..5) of the prompts.
        scores: (K,) float32 predictor quality scores (SAM's predicted IoU, GrabCut's fill).
        fused: (h, w) uint8 priority-fused label map at working resolution.
        rows: (K,) int64 row of ``RawFrame.boxes`` that founded each prompt (a merged prompt's founder).
        regions: the prompts' masks as tight boxes and crops on the working grid
            (:class:`.triage.signals.MaskRegions`).
        signals: the per-prompt signals known before the LiDAR: ``score``, ``stability``, ``box_fit``,
            ``fill``, ``visible``, each (K,) float32, NaN where undefined (docs/method.md section 11).
        working_scale: working pixels per original pixel.
        unprompted: the frame's boxes of prompted classes that founded no prompt, and why
            (:class:`.prompts.UnpromptedBoxes`; the ``unprompted`` column).
    """

    boxes: np.ndarray
    labels: np.ndarray
    scores: np.ndarray
    fused: np.ndarray
    rows: np.ndarray
    regions: MaskRegions
    signals: dict[str, np.ndarray]
    working_scale: float
    unprompted: UnpromptedBoxes


def annotate_frame(frame: RawFrame, config: ZodBuildConfig, predictor: MaskPredictor) -> FrameAnnotation:
    """Prompt selection, masks, priority fusion and mask signals for ``frame``; raises FrameError on bad boxes."""
    index, label_ids = prompt_candidates(frame.classes, frame.unclear, frame.artificial, config.prompts)
    try:
        selection = select_prompts(frame.boxes[index], label_ids, frame.image_size, config.prompts, object_ids=[str(i) for i in index])
    except ValueError as error:
        raise FrameError(frame.frame_id, f"bad object box: {error}") from None
    logger.debug("frame %s: %d prompts from %d annotated objects", frame.frame_id, len(selection.boxes), len(frame.classes))
    prediction = predictor.predict(frame.image, selection.boxes)
    fused = fuse_masks(prediction.masks, selection.labels, config.fusion.priority)
    scale = working_scale(*frame.image_size, config.predictor.working_long_side)
    regions = mask_regions(prediction.masks)
    prompt_bounds = box_pixel_bounds(selection.boxes * scale, (fused.shape[1], fused.shape[0]))
    scores = prediction.scores.astype(np.float32)
    stability = prediction.stability if prediction.stability is not None else np.full(len(scores), np.nan, np.float32)
    signals = {"score": scores, "stability": stability, **geometry_signals(regions, prompt_bounds, selection.labels, fused)}
    unprompted = unprompted_boxes(frame.boxes, frame.classes, frame.unclear, frame.artificial, frame.image_size, config.prompts, index, selection)
    return FrameAnnotation(selection.boxes, selection.labels, scores, fused, index[selection.index], regions, signals, scale, unprompted)


def _prompt_records(annotation: FrameAnnotation, points: np.ndarray | None, image_size: tuple[int, int], output_size: tuple[int, int]) -> list[dict[str, Any]]:
    """The ``prompts`` column of a frame: boxes, labels and every signal (``depth_*`` from ``points``, the
    frame's (P, 5) ``lidar_points`` at ``output_size``; no LiDAR: no depth points)."""
    if points is None:
        points = np.zeros((0, 5), np.float32)
    to_working = np.array([image_size[0] / output_size[0], image_size[1] / output_size[1]]) * annotation.working_scale
    depth = depth_signals(annotation.regions, annotation.fused, points[:, :2] * to_working, points[:, 4])
    return prompt_records(annotation.boxes, annotation.labels, {**annotation.signals, **depth})


def _render_768(frame: RawFrame, annotation: FrameAnnotation, config: ZodBuildConfig) -> dict[str, Any]:
    size = output_sizes(frame.image_size, config.geometry).full
    sam_label = to_output_geometry(annotation.fused, size)
    example: dict[str, Any] = {
        "frame_id": frame.frame_id,
        "condition": condition_of(frame.time_of_day, frame.scraped_weather),
        "time_of_day": frame.time_of_day,
        "scraped_weather": frame.scraped_weather,
        "image": resize_image(frame.image, size),
        "sam_label": sam_label,
        "camera_label": camera_labels(sam_label, config.camera_labels),
        "lidar_label": None,
        "lidar_image": None,
        "lidar_points": None,
        "prompts": None,
        "unprompted": annotation.unprompted.records(),
    }
    if frame.lidar_points is not None:
        try:
            products = lidar_products(frame.lidar_points, frame.calibration, sam_label, config.lidar)
        except ValueError as error:
            raise FrameError(frame.frame_id, str(error)) from None
        example.update(lidar_label=products.label, lidar_image=products.image, lidar_points=products.points)
    example["prompts"] = _prompt_records(annotation, example["lidar_points"], frame.image_size, size)
    return example


def _squash(example: dict[str, Any], frame: RawFrame, config: ZodBuildConfig) -> dict[str, Any]:
    """The ``frames-384`` form of a ``frames-768`` example (see the module docstring)."""
    size = output_sizes(frame.image_size, config.geometry).square
    squashed = dict(example)
    squashed["image"] = resize_image(example["image"], size, area_when_shrinking=True)
    for key in ("sam_label", "camera_label", "lidar_label", "lidar_image"):
        if example[key] is not None:
            squashed[key] = resize_label(example[key], size)
    points = example["lidar_points"]
    if points is not None:
        height, width = example["sam_label"].shape
        scaled = points.copy()
        scaled[:, 0] *= np.float32(size[0] / width)
        scaled[:, 1] *= np.float32(size[1] / height)
        squashed["lidar_points"] = scaled
    return squashed


def render_examples(
    frame: RawFrame, annotation: FrameAnnotation, config: ZodBuildConfig, geometries: Sequence[str] = GEOMETRIES
) -> dict[str, dict[str, Any]]:
    """The dataset columns (docs/format.md, "Columns") of ``frame`` in each of ``geometries``, geometry -> example.

    An example is a dict: ``frame_id``, ``condition``, ``time_of_day``, ``scraped_weather`` (str);
    ``image`` (H, W, 3) uint8 RGB; ``sam_label``, ``camera_label`` (H, W) uint8; ``lidar_label`` (H, W)
    uint8, ``lidar_image`` (H, W, 3) uint8 X,Y,Z and ``lidar_points`` (K, 5) float32 [u, v, x, y, z] or
    None when the frame has no LiDAR; ``prompts`` a list of {"box", "label", "score", "stability", "box_fit",
    "fill", "visible", "depth_spread", "depth_points"}; ``unprompted`` a list of {"box", "label", "reason"}
    (docs/format.md, "Columns").
    A geometry is named by its size or by its default name (:func:`.geometry_names.geometry_kind`).
    Raises GeometryError (a ValueError) for an unknown geometry, FrameError for LiDAR the config rejects.
    """
    kinds = {g: geometry_kind(g, config.geometry) for g in geometries}
    full = _render_768(frame, annotation, config)
    return {g: full if kinds[g] == SHORT_SIDE else _squash(full, frame, config) for g in geometries}


def process_frame(frame: RawFrame, config: ZodBuildConfig, predictor: MaskPredictor, geometry: str) -> dict[str, Any]:
    """One raw frame to its example in ``geometry`` (annotation and rendering, see :func:`render_examples`)."""
    return render_examples(frame, annotate_frame(frame, config, predictor), config, (geometry,))[geometry]
