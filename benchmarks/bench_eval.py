"""Evaluation speed against its floors: predictions-folder scoring vs decoding the PNGs, model evaluation vs bare forwards.

Prints one JSON object. Usage:

    python benchmarks/bench_eval.py [--frames 96] [--image-size 1924x1084] [--repeats 9] [--model-size 128]
    python benchmarks/bench_eval.py --dataset OUT --split test   # an existing build

Without ``--dataset`` it writes a synthetic ZOD tree and builds ``frames-384`` (384x384 labels) with the
box predictor (not timed). Then, on the split's frames, ``repeats`` interleaved runs of four steps:

- ``decode_only_s``: reading and decoding every prediction PNG once, one after the other (the floor);
  ``score_predictions_s``: :func:`zod_sam_dataset.evaluation.run.score_predictions` (reads and checks
  the predictions, decodes the targets, scores). Goal: ``predictions_speed_ratio`` = decode / score >= 0.9.
- ``bare_forward_s``: ``clft_tiny`` (rgb, random weights) over the split's batches already decoded,
  normalised and on the device; ``score_model_s``: :func:`~zod_sam_dataset.evaluation.run.score_model`
  (its DataLoader, no workers on the CPU; transforms, logits resized to the labels, argmax, scoring). Goal:
  ``model_overhead_ratio`` = score / bare <= 1.1. The model runs at ``--model-size`` so that a CPU run
  stays short; the labels stay 384x384.

Each ratio is given as the median of the per-repeat ratios (the two steps of a pair ran back to back,
under the same load: on a shared machine the load changes more between repeats than within one), their
range, and the ratio of the two steps' best runs. Each time is also given in this process's CPU time
(``*_cpu_s``, ``*_ratio_cpu``); the CPU ratio of the predictions route shows the work (it decodes the
targets too), the wall-clock one how much of it the decoding threads hide.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from zod_sam_dataset.evaluation import SegmentationEvaluator
from zod_sam_dataset.evaluation.predictions import prediction_path, write_prediction
from zod_sam_dataset.evaluation.run import EvalFrames, open_eval_split, score_model, score_predictions
from zod_sam_dataset.model_zoo.weights import Transforms


def build(scratch: Path, frames: int, image_size: tuple[int, int]) -> Path:
    """A frames-384 build (box predictor) of a fresh synthetic tree; returns its folder."""
    from zod_sam_dataset.builders.build import build_zod
    from zod_sam_dataset.config import BoxPredictorConfig, ZodBuildConfig, ZodSourceConfig
    from zod_sam_dataset.sources.synthetic_zod import write_synthetic_zod

    tree = scratch / "zod"
    write_synthetic_zod(tree, frames=frames, seed=0, image_size=image_size, lidar_beams=8, lidar_azimuth_steps=128)
    config = ZodBuildConfig(source=ZodSourceConfig(version="mini"), predictor=BoxPredictorConfig())
    build_zod(scratch / "out", config, zod_root=tree, geometries=("frames-384",))
    return scratch / "out"


def build_in_child(scratch: Path, frames: int, image_size: tuple[int, int]) -> Path:
    """:func:`build` in a child process, so that the timed steps run in a fresh process like ``zod-sam eval``'s:
    one that still holds a build's objects pays for them in garbage collections (3 M extra live objects
    took the predictions ratio from 0.68x to 0.56x in one comparison)."""
    child = multiprocessing.get_context("spawn").Process(target=build, args=(scratch, frames, image_size))
    child.start()
    child.join()
    if child.exitcode:
        raise SystemExit(f"the build failed (exit code {child.exitcode})")
    return scratch / "out"


def write_noisy_predictions(data, folder: Path, num_classes: int, seed: int = 0) -> None:
    """Predictions = the preset-mapped truth with 20 % of the pixels replaced by random classes."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    evaluator = SegmentationEvaluator.from_preset("zod-baseline")
    table = evaluator.preset.lookup_table(0, "background")
    for row in EvalFrames(data, []):
        label = table[row["label"][0].numpy()]
        noise = rng.integers(0, num_classes, size=label.shape, dtype=np.uint8)
        write_prediction(folder, data.frame_ids[row["index"]], np.where(rng.random(label.shape) < 0.2, noise, label))


def timed(run, *args) -> tuple[float, float]:
    """(wall-clock s, this process's CPU s) of ``run(*args)``."""
    wall, cpu = time.perf_counter(), time.process_time()
    run(*args)
    return time.perf_counter() - wall, time.process_time() - cpu


def decode_only(data, folder: Path) -> None:
    for frame_id in data.frame_ids:
        cv2.imdecode(np.frombuffer(prediction_path(folder, frame_id).read_bytes(), np.uint8), cv2.IMREAD_UNCHANGED)


def score_folder(data, folder: Path) -> None:
    score_predictions(data, folder, SegmentationEvaluator.from_preset("zod-baseline"))


def bare_forward(model, batches: list[torch.Tensor]) -> None:
    with torch.inference_mode():
        for batch in batches:
            model(rgb=batch)


def score_with_model(data, model, transforms: Transforms, batch_size: int) -> None:
    evaluator = SegmentationEvaluator.from_preset("zod-baseline")
    score_model(data, model, evaluator, modalities=("rgb",), transforms=transforms, batch_size=batch_size)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", help="an existing build folder (default: build one)")
    parser.add_argument("--split", default="train")
    parser.add_argument("--frames", type=int, default=96, help="synthetic frames to build (about half go to the train split)")
    parser.add_argument("--image-size", default="1924x1084", help="WxH of the synthetic camera images")
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--model-size", type=int, default=128, help="clft_tiny input side")
    parser.add_argument("--batch-size", type=int, default=8)
    args = parser.parse_args()

    from zod_sam_dataset.model_zoo.hub import ENTRY_POINTS

    with tempfile.TemporaryDirectory() as folder:
        scratch = Path(folder)
        size = tuple(int(v) for v in args.image_size.split("x"))
        out = Path(args.dataset) if args.dataset else build_in_child(scratch, args.frames, size)
        data = open_eval_split(out, "frames-384", args.split, cache_dir=str(scratch / "hf"))
        predictions = scratch / "predictions"
        write_noisy_predictions(data, predictions, 4)

        model = ENTRY_POINTS["clft_tiny"](mode="rgb", img_size=args.model_size).eval()
        transforms = Transforms.defaults(args.model_size)
        frames = EvalFrames(data, ["rgb"])
        indices = list(range(len(frames)))
        batches = [
            transforms.prepare("rgb", torch.stack([frames[i]["rgb"] for i in indices[s : s + args.batch_size]]))
            for s in range(0, len(indices), args.batch_size)
        ]
        bare_forward(model, batches[:1])  # warm-up

        steps = {
            "decode_only": (decode_only, data, predictions),
            "score_predictions": (score_folder, data, predictions),
            "bare_forward": (bare_forward, model, batches),
            "score_model": (score_with_model, data, model, transforms, args.batch_size),
        }
        runs: dict[str, list[float]] = {f"{name}_{clock}": [] for name in steps for clock in ("s", "cpu_s")}
        for _ in range(args.repeats):  # interleaved, so that load changes hit every step alike
            for name, (run, *run_args) in steps.items():
                wall, cpu = timed(run, *run_args)
                runs[f"{name}_s"].append(wall)
                runs[f"{name}_cpu_s"].append(cpu)
    medians = {name: statistics.median(values) for name, values in runs.items()}

    def ratio(numerator: str, denominator: str, clock: str) -> dict:
        """Median and spread of the per-repeat ratios (the two steps ran back to back, under the same
        load), and the ratio of the two best runs."""
        pairs = sorted(n / d for n, d in zip(runs[f"{numerator}_{clock}"], runs[f"{denominator}_{clock}"]))
        best = min(runs[f"{numerator}_{clock}"]) / min(runs[f"{denominator}_{clock}"])
        return {"median": round(statistics.median(pairs), 3), "range": [round(pairs[0], 3), round(pairs[-1], 3)], "best_runs": round(best, 3)}

    print(json.dumps({
        "frames": len(data.frame_ids),
        "label_size": list(data.size),
        "model": f"clft_tiny rgb at {args.model_size}x{args.model_size}, batch {args.batch_size}",
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "repeats": args.repeats,
        "medians": {name: round(value, 4) for name, value in medians.items()},
        "runs": {name: [round(v, 4) for v in values] for name, values in runs.items()},
        "predictions_speed_ratio": ratio("decode_only", "score_predictions", "s"),
        "predictions_speed_ratio_cpu": ratio("decode_only", "score_predictions", "cpu_s"),
        "predictions_goal": ">= 0.9 (wall clock)",
        "model_overhead_ratio": ratio("score_model", "bare_forward", "s"),
        "model_overhead_ratio_cpu": ratio("score_model", "bare_forward", "cpu_s"),
        "model_goal": "<= 1.1 (wall clock)",
    }, indent=1))


if __name__ == "__main__":
    main()
