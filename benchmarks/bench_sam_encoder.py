"""The ``fast`` SAM image encoder against the ``reference`` one on the CPU: speed ratio and equality.

A SAM of a real size (``vit_b`` by default) with random weights, the zero-initialised ones (relative
position tables, absolute position embedding) drawn from N(0, 0.02) so that the relative-position bias is
exercised, embeds one synthetic road picture at the working resolution (1024x576, padded to 1024x1024 by
SAM) with each encoder, in ``--repeats`` interleaved pairs (the order alternates). Prints one JSON
object:

- ``speed``: seconds per ``set_image`` of each encoder, and the median of the paired ratios
  reference / fast (the goal is >= 1.3x for ViT-B at 1024 px);
- ``attention``: the same for the attention module alone of one global block (64x64 tokens) and one
  windowed block (the 25 padded 14x14 windows), the part the fast encoder changes;
- ``equality``: for ``--boxes`` ZOD-sized box prompts decoded on both embeddings, the max |logit|
  difference, the share of identical mask pixels (logit > 0), and the largest |reference logit| among the
  pixels that differ (differences sit at the threshold: float rounding, not another mask);
- ``frame_batch``: the largest |embedding| difference between two frames embedded in one forward and
  each embedded alone (0.0 would make ``encoder_batch`` byte-neutral).

    python benchmarks/bench_sam_encoder.py --model vit_b --repeats 3
"""

from __future__ import annotations

import argparse
import copy
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch
from segment_anything import sam_model_registry

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_sam_decoding import synthetic_road, zod_sized_boxes  # noqa: E402

from zod_sam_dataset.config import SamPredictorConfig  # noqa: E402
from zod_sam_dataset.predictors import SamMaskPredictor, to_working_frame  # noqa: E402


def random_sam(name: str, seed: int) -> torch.nn.Module:
    """A SAM ``name`` with random weights, its zero-initialised parameters drawn from N(0, 0.02)."""
    torch.manual_seed(seed)
    sam = sam_model_registry[name]()
    with torch.no_grad():
        for parameter in sam.parameters():
            if not parameter.any():
                parameter.normal_(0.0, 0.02)
    return sam.eval()


def seconds(function) -> float:
    start = time.perf_counter()
    function()
    return time.perf_counter() - start


@torch.no_grad()
def logits_of(predictor: SamMaskPredictor, working_image: np.ndarray, boxes: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(N, h, w) float32 upscaled logits of ``boxes`` (working pixels) on ``working_image``."""
    predictor.set_image(working_image)
    logits, _ = predictor.model.decode(predictor.model.box_prompts(boxes, size), None, None)
    return logits.numpy()


@torch.no_grad()
def attention_speed(predictors: dict[str, SamMaskPredictor], repeats: int) -> dict:
    """Paired seconds of one global and one windowed block's attention module, reference vs fast."""
    blocks = {name: p.sam_predictor.model.image_encoder.blocks for name, p in predictors.items()}
    width = blocks["reference"][0].attn.qkv.in_features
    report = {}
    for kind, index, shape in (
        ("global", next(i for i, b in enumerate(blocks["reference"]) if b.window_size == 0), (1, 64, 64, width)),
        ("windowed", next(i for i, b in enumerate(blocks["reference"]) if b.window_size > 0), (25, 14, 14, width)),
    ):
        x = torch.randn(shape)
        times: dict[str, list[float]] = {"reference": [], "fast": []}
        for repeat in range(repeats):
            for name in ("reference", "fast") if repeat % 2 == 0 else ("fast", "reference"):
                times[name].append(seconds(lambda: blocks[name][index].attn(x)))
        ratios = [r / f for r, f in zip(times["reference"], times["fast"])]
        report[kind] = {**{f"{n}_s": [round(t, 3) for t in ts] for n, ts in times.items()}, "median_ratio": round(statistics.median(ratios), 3)}
    return report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="vit_b", choices=("vit_b", "vit_l", "vit_h"))
    parser.add_argument("--repeats", type=int, default=3, help="interleaved reference/fast pairs")
    parser.add_argument("--boxes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-frame-batch", action="store_true", help="skip the two-frame forward")
    args = parser.parse_args()

    rng = np.random.default_rng(args.seed)
    image, boxes = synthetic_road(rng), zod_sized_boxes(rng, args.boxes)
    reference_sam = random_sam(args.model, args.seed)
    predictors = {
        "reference": SamMaskPredictor(reference_sam, SamPredictorConfig(sam_model=args.model, threads=torch.get_num_threads())),
        "fast": SamMaskPredictor(copy.deepcopy(reference_sam), SamPredictorConfig(sam_model=args.model, encoder="fast", threads=torch.get_num_threads())),
    }
    frame = to_working_frame(image, boxes, 1024)
    times: dict[str, list[float]] = {"reference": [], "fast": []}
    for repeat in range(args.repeats):
        order = ("reference", "fast") if repeat % 2 == 0 else ("fast", "reference")
        for name in order:
            times[name].append(seconds(lambda: predictors[name].set_image(frame.image)))
    ratios = [r / f for r, f in zip(times["reference"], times["fast"])]
    attention = attention_speed(predictors, args.repeats)

    logits = {name: logits_of(p, frame.image, frame.boxes, frame.size) for name, p in predictors.items()}
    reference_masks, fast_masks = logits["reference"] > 0, logits["fast"] > 0
    differing = reference_masks != fast_masks
    report = {
        "benchmark": "sam_encoder",
        "model": args.model,
        "input": [int(frame.size[0]), int(frame.size[1])],
        "threads": torch.get_num_threads(),
        "machine": platform.machine(),
        "speed": {
            "reference_s": [round(t, 3) for t in times["reference"]],
            "fast_s": [round(t, 3) for t in times["fast"]],
            "ratios": [round(r, 3) for r in ratios],
            "median_ratio": round(statistics.median(ratios), 3),
        },
        "attention": attention,
        "equality": {
            "boxes": args.boxes,
            "max_abs_logit_difference": float(np.abs(logits["reference"] - logits["fast"]).max()),
            "identical_mask_pixels": float(1.0 - differing.mean()),
            "differing_pixels": int(differing.sum()),
            "max_abs_reference_logit_where_differing": float(np.abs(logits["reference"][differing]).max()) if differing.any() else None,
        },
    }
    if not args.no_frame_batch:
        other = to_working_frame(synthetic_road(rng), np.zeros((0, 4)), 1024).image
        report["frame_batch"] = {}
        for name, predictor in predictors.items():
            with torch.no_grad():
                pair = predictor.model.embed([frame.image, other])
                alone = predictor.model.embed([frame.image])
            difference = (pair[0].state["features"] - alone[0].state["features"]).abs().max().item()
            report["frame_batch"][f"{name}_max_abs_embedding_difference"] = difference
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
