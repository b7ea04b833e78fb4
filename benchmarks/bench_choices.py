"""The small implementation choices the library's docstrings justify by speed, each timed against the
alternative it rejected; prints JSON (one record per choice). Recorded results: benchmarks/README.md.

- ``argmax``: ``logits.max(1).indices`` vs ``logits.argmax(1)`` over the channels of an NCHW batch
  (``evaluation.evaluator.predicted_classes``), (8, 4, 384, 384) float32 on the CPU.
- ``png``: the PNG parameters of each image column (``builders.examples.PNG_PARAMS``) vs the rejected
  ones: the camera image at level 3 vs 6 (adaptive filters), the LiDAR image and a label map unfiltered
  vs filtered; encode time and bytes, 1363x768 synthetic images.
- ``components``: small-component areas from ``connectedComponents`` + a bincount over the class
  pixels vs ``connectedComponentsWithStats`` (``labels``), a 1363x768 mostly-empty class map.
- ``histogram_lanes``: one ``calcHist`` of confusion codes with per-column lane offsets vs without
  (``metrics``), a batch of 8 piecewise-constant 384x384 label maps.
- ``meta_skeleton``: a 48-block ViT built on the meta device with its value initialisers skipped
  (``model_zoo.state_dicts.build_skeleton``) vs run.
- ``zod_import``: the time to import the ZOD devkit in a fresh interpreter (why build workers preload it,
  ``builders.work.WORKER_PRELOAD``).

Times are medians over ``--repeats`` (CPU time where a shared machine disturbs wall time; each record
says which), with the ratio rejected / chosen.

    python benchmarks/bench_choices.py [--repeats 9]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable

import cv2
import numpy as np
import torch

from zod_sam_dataset.builders.examples import PNG_PARAMS, PNG_PHOTO
from zod_sam_dataset.model_zoo.state_dicts import build_skeleton

WIDTH, HEIGHT = 1363, 768


def cpu_median(function: Callable[[], object], repeats: int) -> float:
    """Median CPU time (process time, all threads) of ``function()`` in seconds, after one warm-up call."""
    function()
    times = []
    for _ in range(repeats):
        start = time.process_time()
        function()
        times.append(time.process_time() - start)
    return statistics.median(times)


def compare(chosen: Callable[[], object], rejected: Callable[[], object], repeats: int, **facts) -> dict:
    """CPU medians of the chosen and the rejected way and their ratio, with ``facts`` about the input."""
    chosen_s, rejected_s = cpu_median(chosen, repeats), cpu_median(rejected, repeats)
    return {**facts, "clock": "cpu", "chosen_s": round(chosen_s, 5), "rejected_s": round(rejected_s, 5),
            "rejected_over_chosen": round(rejected_s / chosen_s, 2)}


def photo_like(rng: np.random.Generator) -> np.ndarray:
    """(768, 1363, 3) uint8: smooth gradients with texture noise, as a photo's rows vary."""
    y, x = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float32)
    base = np.stack([x / WIDTH * 180, y / HEIGHT * 160, (x + y) / (WIDTH + HEIGHT) * 200], axis=-1)
    return np.clip(base + rng.normal(0, 12, base.shape), 0, 255).astype(np.uint8)


def piecewise_map(rng: np.random.Generator, height: int, width: int, classes: int, boxes: int) -> np.ndarray:
    """(height, width) uint8 map of ``boxes`` random rectangles of classes 1..classes-1 on 0."""
    labels = np.zeros((height, width), np.uint8)
    for _ in range(boxes):
        x0, y0 = rng.integers(0, width - 8), rng.integers(0, height - 8)
        w, h = rng.integers(4, width // 6), rng.integers(4, height // 6)
        labels[y0 : y0 + h, x0 : x0 + w] = rng.integers(1, classes)
    return labels


def bench_argmax(repeats: int) -> dict:
    logits = torch.randn(8, 4, 384, 384, generator=torch.Generator().manual_seed(0))
    return compare(lambda: logits.max(1).indices, lambda: logits.argmax(1), repeats, shape=list(logits.shape),
                   threads=torch.get_num_threads())


def bench_png(repeats: int, rng: np.random.Generator) -> dict:
    photo = photo_like(rng)
    lidar = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    hits = rng.random((HEIGHT, WIDTH)) < 0.05
    lidar[hits] = rng.integers(1, 256, (int(hits.sum()), 3), dtype=np.uint8)
    label = piecewise_map(rng, HEIGHT, WIDTH, 4, 40)
    cases = {
        "camera": (photo, PNG_PHOTO, [cv2.IMWRITE_PNG_COMPRESSION, 6]),
        "lidar": (lidar, PNG_PARAMS["lidar_image"], [cv2.IMWRITE_PNG_COMPRESSION, PNG_PARAMS["lidar_image"][1]]),
        "label": (label, PNG_PARAMS["camera_label"], [cv2.IMWRITE_PNG_COMPRESSION, PNG_PARAMS["camera_label"][1]]),
    }
    records = {}
    for name, (image, chosen, rejected) in cases.items():
        record = compare(lambda: cv2.imencode(".png", image, chosen), lambda: cv2.imencode(".png", image, rejected), repeats,
                         chosen_params=chosen, rejected_params=rejected)
        record["chosen_bytes"] = len(cv2.imencode(".png", image, chosen)[1])
        record["rejected_bytes"] = len(cv2.imencode(".png", image, rejected)[1])
        records[name] = record
    return records


def bench_components(repeats: int, rng: np.random.Generator) -> dict:
    member = piecewise_map(rng, HEIGHT, WIDTH, 2, 30).astype(bool)

    def areas_from_members():
        count, components = cv2.connectedComponents(member.view(np.uint8), connectivity=8)
        return np.bincount(components[member], minlength=count)

    def areas_from_stats():
        return cv2.connectedComponentsWithStats(member.view(np.uint8), connectivity=8)[2][:, cv2.CC_STAT_AREA]

    return compare(areas_from_members, areas_from_stats, repeats, member_fraction=round(float(member.mean()), 3))


def bench_histogram_lanes(repeats: int, rng: np.random.Generator) -> dict:
    classes, rows = 4, 6  # C classes, C + 2 truth rows: codes = rows * classes
    codes = rows * classes
    lanes = 256 // codes
    truth = piecewise_map(rng, 8 * 384, 384, rows, 96)
    prediction = piecewise_map(rng, 8 * 384, 384, classes, 96)
    code = truth * classes + prediction
    offsets = (np.arange(384) % lanes * codes).astype(np.uint8)[None, :].repeat(8 * 384, axis=0)
    laned = code + offsets

    def with_lanes():
        return cv2.calcHist([laned], [0], None, [lanes * codes], [0, lanes * codes]).reshape(lanes, codes).sum(axis=0)

    def without_lanes():
        return cv2.calcHist([code], [0], None, [codes], [0, codes])

    return compare(with_lanes, without_lanes, repeats * 5, lanes=lanes, codes=codes, maps=8)


def bench_meta_skeleton(repeats: int) -> dict:
    from timm.models.vision_transformer import VisionTransformer

    def build():
        return VisionTransformer(img_size=384, depth=48)

    def run_initialisers():
        with torch.device("meta"):
            return build()

    return compare(lambda: build_skeleton(build), run_initialisers, max(1, repeats // 3), blocks=48)


def bench_zod_import(repeats: int) -> dict:
    code = "import time; start = time.perf_counter(); import zod; print(time.perf_counter() - start)"
    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
    times = [float(subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, env=env).stdout)
             for _ in range(max(1, repeats // 3))]
    return {"clock": "wall", "median_s": round(statistics.median(times), 3), "runs": len(times)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=9)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    print(json.dumps({
        "argmax": bench_argmax(args.repeats),
        "png": bench_png(args.repeats, rng),
        "components": bench_components(args.repeats, rng),
        "histogram_lanes": bench_histogram_lanes(args.repeats, rng),
        "meta_skeleton": bench_meta_skeleton(args.repeats),
        "zod_import": bench_zod_import(args.repeats),
        "load_average": [round(value, 1) for value in os.getloadavg()],
    }, indent=1))


if __name__ == "__main__":
    main()
