"""Per-mask quality signals, computed while a frame is built (docs/method.md section 11).

Everything here works on the masks at the working resolution, before they are dropped, and costs a
few numpy / OpenCV calls per mask (each on the mask's tight crop, not the whole frame):

- ``box_fit``: IoU of the mask's tight pixel box with the prompt's pixel box (a leaked or shrunk mask
  does not fit the tight ZOD box it was prompted with).
- ``fill``: mask area / prompt box area.
- ``visible``: the fraction of the mask that keeps its own label after priority fusion.
- ``depth_spread``: (q75 - q25) / median of the camera-frame depths (z) of the LiDAR points that fall on
  the mask, with ``depth_points`` the number of those points; null below :data:`MIN_DEPTH_POINTS`.
  An object's points lie at about one depth; a mask that leaked onto road or background does not.
- ``score`` and ``stability`` come from the predictor (:class:`..predictors.base.MaskPrediction`).

Undefined values are NaN in the arrays here and null (None) in the dataset's ``prompts`` records.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Fewer LiDAR points than this on a mask leave its ``depth_spread`` undefined (null).
MIN_DEPTH_POINTS = 8
#: The fields a ``prompts`` record carries besides ``box`` and ``label``, in record order.
SIGNAL_FIELDS: tuple[str, ...] = ("score", "stability", "box_fit", "fill", "visible", "depth_spread", "depth_points")
#: Fields a dataset built before the signals existed lets the triage recompute (from boxes, labels, label map, points).
RECOMPUTABLE_FIELDS: tuple[str, ...] = ("box_fit", "fill", "visible", "depth_spread", "depth_points")


@dataclass(frozen=True)
class MaskRegions:
    """Tight pixel boxes and crops of N masks on one working grid.

    Attributes:
        bounds: (N, 4) int64 [u0, v0, u1, v1], exclusive ends; an empty mask has u0 == u1 (all zero).
        areas: (N,) int64 mask pixels.
        crops: N (v1 - v0, u1 - u0) bool arrays, copies of ``mask[v0:v1, u0:u1]`` (so the full masks can go).
    """

    bounds: np.ndarray
    areas: np.ndarray
    crops: tuple[np.ndarray, ...]

    def __len__(self) -> int:
        return len(self.crops)


def mask_regions(masks: np.ndarray) -> MaskRegions:
    """The :class:`MaskRegions` of (N, h, w) bool ``masks`` (``cv2.boundingRect`` and ``countNonZero`` per mask)."""
    bounds = np.zeros((len(masks), 4), dtype=np.int64)
    areas = np.zeros(len(masks), dtype=np.int64)
    crops = []
    for index, mask in enumerate(masks):
        pixels = mask.view(np.uint8)
        areas[index] = cv2.countNonZero(pixels)
        if areas[index]:
            u, v, width, height = cv2.boundingRect(pixels)
            bounds[index] = (u, v, u + width, v + height)
        u0, v0, u1, v1 = bounds[index]
        crops.append(mask[v0:v1, u0:u1].copy())
    return MaskRegions(bounds, areas, tuple(crops))


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) float64 IoU of paired (N, 4) [x0, y0, x1, y1] boxes; NaN where both are empty."""
    inter_w = np.clip(np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0]), 0, None)
    inter_h = np.clip(np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1]), 0, None)
    inter = inter_w * inter_h
    union = np.prod(a[:, 2:] - a[:, :2], axis=1) + np.prod(b[:, 2:] - b[:, :2], axis=1) - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / np.where(union > 0, union, 1), np.nan)


def geometry_signals(
    regions: MaskRegions, prompt_bounds: np.ndarray, labels: np.ndarray, fused: np.ndarray
) -> dict[str, np.ndarray]:
    """``box_fit``, ``fill`` and ``visible`` of N masks, each (N,) float32 (NaN where undefined).

    Args:
        regions: the masks' :class:`MaskRegions`.
        prompt_bounds: (N, 4) int64 pixel boxes of the prompts on the same grid (exclusive ends,
            :func:`..predictors.base.box_pixel_bounds`).
        labels: (N,) label ids of the masks.
        fused: (h, w) uint8 priority-fused label map of the masks.
    """
    box_area = np.prod(prompt_bounds[:, 2:] - prompt_bounds[:, :2], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        fill = np.where(box_area > 0, regions.areas / np.where(box_area > 0, box_area, 1), np.nan)
    box_fit = np.where(regions.areas > 0, box_iou(regions.bounds, prompt_bounds), 0.0)
    kept = np.array(
        [
            np.count_nonzero(crop & (fused[v0:v1, u0:u1] == label))
            for crop, (u0, v0, u1, v1), label in zip(regions.crops, regions.bounds, labels)
        ],
        dtype=np.int64,
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        visible = np.where(regions.areas > 0, kept / np.maximum(regions.areas, 1), np.nan)
    return {"box_fit": box_fit.astype(np.float32), "fill": fill.astype(np.float32), "visible": visible.astype(np.float32)}


def depth_signals(regions: MaskRegions, fused: np.ndarray, uv: np.ndarray, depth: np.ndarray) -> dict[str, np.ndarray]:
    """``depth_spread`` (N,) float32 (NaN below :data:`MIN_DEPTH_POINTS`) and ``depth_points`` (N,) int32.

    Args:
        regions: the masks' :class:`MaskRegions` on the grid of ``fused``.
        fused: (h, w) uint8 fused label map: only points on a non-zero pixel can lie on a mask.
        uv: (P, 2) float pixel coordinates of the LiDAR points on that grid (floored to pixels).
        depth: (P,) float camera-frame depth z of the points, metres.
    """
    spread = np.full(len(regions), np.nan, dtype=np.float32)
    counts = np.zeros(len(regions), dtype=np.int32)
    height, width = fused.shape
    columns, rows = np.floor(uv[:, 0]).astype(np.int64), np.floor(uv[:, 1]).astype(np.int64)
    inside = (columns >= 0) & (columns < width) & (rows >= 0) & (rows < height)
    columns, rows, depth = columns[inside], rows[inside], np.asarray(depth)[inside]
    on_object = fused[rows, columns] != 0  # every mask pixel is non-zero in the fused map
    columns, rows, depth = columns[on_object], rows[on_object], depth[on_object]
    for index, (crop, (u0, v0, u1, v1)) in enumerate(zip(regions.crops, regions.bounds)):
        in_box = np.flatnonzero((columns >= u0) & (columns < u1) & (rows >= v0) & (rows < v1))
        hits = depth[in_box[crop[rows[in_box] - v0, columns[in_box] - u0]]]
        counts[index] = len(hits)
        if len(hits) >= MIN_DEPTH_POINTS:
            q25, median, q75 = np.percentile(hits, (25, 50, 75))
            spread[index] = (q75 - q25) / median if median > 0 else np.nan
    return {"depth_spread": spread, "depth_points": counts}


def prompt_records(boxes: np.ndarray, labels: np.ndarray, signals: dict[str, np.ndarray]) -> list[dict]:
    """The ``prompts`` records of one frame: ``box`` (4 floats), ``label``, then :data:`SIGNAL_FIELDS` (NaN -> None)."""
    columns = {name: np.asarray(signals[name]).tolist() for name in SIGNAL_FIELDS}
    records = []
    for index, (box, label) in enumerate(zip(boxes.tolist(), labels.tolist())):
        record: dict = {"box": [float(v) for v in box], "label": int(label)}
        for name in SIGNAL_FIELDS:
            value = columns[name][index]
            record[name] = None if isinstance(value, float) and value != value else value
        records.append(record)
    return records
