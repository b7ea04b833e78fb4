"""Camera-only labels from the fused SAM map at output resolution (docs/method.md section 6).

Two rules, in this order:

1. Small connected components (8-connectivity) of each object class with fewer than
   ``small_component_pixels`` pixels: ``keep`` (reference parity, no change), ``ignore`` (-> 1) or
   ``background`` (-> 0).
2. Border rows ``[0, b)`` and ``[H - b, H)``, ``b = max(int(border_fraction * H), border_min_rows)``,
   become ignore where they are background. Applied last, so border rows never hold background, also
   where rule 1 just made a small component background.
"""

from __future__ import annotations

import cv2
import numpy as np

from . import taxonomy
from .config import CameraLabelConfig

_ACTION_LABEL = {"ignore": int(taxonomy.Label.IGNORE), "background": int(taxonomy.Label.BACKGROUND)}


def border_rows(height: int, fraction: float, min_rows: int) -> int:
    """Rows ``b = max(int(fraction * height), min_rows)`` at the top and at the bottom of a label map.

    The one formula of the camera labels' border (docs/method.md section 6: 7 rows at H = 768) and of
    the LiDAR labels' ignore rows (section 7.7, with the LiDAR config's fraction and minimum).
    """
    return max(int(fraction * height), min_rows)


def small_components(label: np.ndarray, min_pixels: int) -> np.ndarray:
    """Pixels of object-class connected components (8-connectivity) smaller than ``min_pixels``.

    Args:
        label: (H, W) uint8 label map (ids of docs/method.md section 1).
        min_pixels: a component with fewer pixels than this is small.

    Returns:
        (H, W) bool mask of the small components' pixels.
    """
    small = np.zeros(label.shape, dtype=bool)
    for class_id in taxonomy.OBJECT_LABEL_IDS:
        member = label == class_id
        if not member.any():
            continue
        count, components = cv2.connectedComponents(member.view(np.uint8), connectivity=8)
        # Areas from the class pixels only: faster than connectedComponentsWithStats, whose per-pixel
        # counting over the mostly-zero map dominates at 1363x768 ("components", benchmarks/bench_choices.py).
        member_components = components[member]
        is_small = np.bincount(member_components, minlength=count) < min_pixels
        is_small[0] = False  # component 0 is everything that is not this class
        if is_small.any():
            small[member] = is_small[member_components]
    return small


def camera_labels(fused: np.ndarray, config: CameraLabelConfig) -> np.ndarray:
    """Camera-only label map from the fused SAM map (docs/method.md section 6).

    Args:
        fused: (H, W) uint8 fused label map at output resolution.
        config: the stage's config.

    Returns:
        (H, W) uint8 camera label map (a new array).
    """
    if fused.ndim != 2 or fused.dtype != np.uint8:
        raise ValueError(f"fused label map must be a 2-D uint8 array, got shape {fused.shape} dtype {fused.dtype}")
    labels = fused.copy()
    if config.small_component_action != "keep":
        labels[small_components(fused, config.small_component_pixels)] = _ACTION_LABEL[config.small_component_action]
    height = labels.shape[0]
    rows = border_rows(height, config.border_fraction, config.border_min_rows)
    border = np.zeros(height, dtype=bool)
    border[:rows] = True
    border[max(height - rows, 0) :] = True
    band = labels[border]
    band[band == taxonomy.Label.BACKGROUND] = taxonomy.Label.IGNORE
    labels[border] = band
    return labels
