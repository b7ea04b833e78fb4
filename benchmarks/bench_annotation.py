"""Time stage 1 (prompt selection), priority fusion and camera labels per frame at real ZOD size.

Synthetic inputs, made with numpy/OpenCV only: ~150 raw boxes on a 3848x2168 image (about half
survive the filters), one filled ellipse per kept prompt at the 1024x576 working resolution, output
1363x768. Prints one JSON object: median milliseconds per stage and per frame over ``--frames`` frames.

    python benchmarks/bench_annotation.py [--frames 30] [--boxes 150] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import cv2
import numpy as np

from zod_sam_dataset import geometry, taxonomy
from zod_sam_dataset.config import CameraLabelConfig, FusionConfig, GeometryConfig, PromptConfig
from zod_sam_dataset.fusion import fuse_masks, output_sizes, to_output_geometry
from zod_sam_dataset.labels import camera_labels
from zod_sam_dataset.prompts import PromptSelection, prompt_candidates, select_prompts

IMAGE_SIZE = (3848, 2168)
ZOD_CLASSES = ("Vehicle", "Pedestrian", "TrafficSign", "PoleObject", "VulnerableVehicle", "Animal", "DynamicBarrier")
CLASS_WEIGHTS = (0.45, 0.2, 0.12, 0.1, 0.05, 0.04, 0.04)


def random_annotations(rng: np.random.Generator, count: int):
    """``count`` boxes (N, 4) float64 with ZOD class names and flags, sizes log-uniform in 8..1500 px."""
    width, height = IMAGE_SIZE
    centre = rng.uniform([0, 0.3 * height], [width, 0.8 * height], (count, 2))
    size = np.exp(rng.uniform(np.log(8), np.log(1500), (count, 1))) * rng.uniform([0.6, 0.6], [1.6, 2.5], (count, 2))
    boxes = np.round(np.concatenate([centre - size / 2, centre + size / 2], axis=1))
    classes = tuple(rng.choice(ZOD_CLASSES, count, p=CLASS_WEIGHTS))
    return boxes, classes, rng.random(count) < 0.05, rng.random(count) < 0.02


def elliptical_masks(boxes: np.ndarray, working_size: tuple[int, int], scale: float) -> np.ndarray:
    """(K, h, w) bool: the filled ellipse inscribed in each box, at working resolution."""
    masks = np.zeros((boxes.shape[0], working_size[1], working_size[0]), dtype=np.uint8)
    for mask, (x1, y1, x2, y2) in zip(masks, boxes * scale):
        centre = (int(round((x1 + x2) / 2)), int(round((y1 + y2) / 2)))
        axes = (max(int(round((x2 - x1) / 2)), 1), max(int(round((y2 - y1) / 2)), 1))
        cv2.ellipse(mask, centre, axes, 0, 0, 360, 1, thickness=-1)
    return masks.astype(bool)


def stage1(boxes, classes, unclear, artificial, config) -> PromptSelection:
    """Candidates, then prompt selection: the whole of stage 1 for one frame."""
    index, label_ids = prompt_candidates(classes, unclear, artificial, config)
    return select_prompts(boxes[index], label_ids, IMAGE_SIZE, config)


def timed(function, *args):
    start = time.perf_counter()
    result = function(*args)
    return result, (time.perf_counter() - start) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--boxes", type=int, default=150)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    prompt_config, fusion_config, geometry_config = PromptConfig(), FusionConfig(), GeometryConfig()
    label_configs = {action: CameraLabelConfig(small_component_action=action) for action in ("keep", "ignore")}
    working = geometry.working_size(*IMAGE_SIZE, 1024)
    scale = geometry.working_scale(*IMAGE_SIZE, 1024)
    out_size = output_sizes(IMAGE_SIZE, geometry_config).full
    rng = np.random.default_rng(args.seed)
    times: dict[str, list[float]] = {"prompts": [], "fusion": [], "output_geometry": [], "camera_labels_keep": [],
                                     "camera_labels_ignore": [], "frame": []}
    prompt_counts = []
    for _ in range(args.frames):
        boxes, classes, unclear, artificial = random_annotations(rng, args.boxes)
        selection, ms = timed(stage1, boxes, classes, unclear, artificial, prompt_config)
        times["prompts"].append(ms)
        masks = elliptical_masks(selection.boxes, working, scale)  # stands in for stage 2, not timed
        fused, ms = timed(fuse_masks, masks, selection.labels, fusion_config.priority)
        times["fusion"].append(ms)
        resized, ms = timed(to_output_geometry, fused, out_size)
        times["output_geometry"].append(ms)
        for action, config in label_configs.items():
            _, ms = timed(camera_labels, resized, config)
            times[f"camera_labels_{action}"].append(ms)
        times["frame"].append(sum(times[k][-1] for k in ("prompts", "fusion", "output_geometry", "camera_labels_keep")))
        prompt_counts.append(len(selection))

    print(json.dumps({
        "benchmark": "annotation_stages",
        "frames": args.frames,
        "raw_boxes_per_frame": args.boxes,
        "prompts_per_frame_mean": float(np.mean(prompt_counts)),
        "image_size": IMAGE_SIZE,
        "working_size": working,
        "output_size": out_size,
        "median_ms": {name: round(float(np.median(values)), 3) for name, values in times.items()},
        "frame_total_is": "prompts + fusion + output_geometry + camera_labels_keep",
        "priority": list(fusion_config.priority),
        "object_classes": list(taxonomy.OBJECT_CLASSES),
        "numpy": np.__version__,
        "opencv": cv2.__version__,
        "cpu": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
    }, indent=2))


if __name__ == "__main__":
    main()
