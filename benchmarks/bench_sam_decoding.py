"""Time SAM box decoding: the reference's per-box ``SamPredictor.predict`` loop vs batched ``predict_torch``.

On a synthetic 3848x2168 road-like picture (working resolution 1024x576) with N random ZOD-sized
boxes: ``set_image`` once, then the per-box loop, then ``SamMaskPredictor.decode_boxes`` with each
chunk size. Models have random weights (speed does not depend on them): ``tiny`` (the test fixture),
``decoder`` (the real SAM decoder behind a minimal encoder: real decoding times, cheap set_image)
and the real ``vit_b`` / ``vit_l`` / ``vit_h`` architectures. Prints one JSON object; every batched
run also reports how many mask pixels differ from the loop's and the largest |logit| among them
(random weights give logits near 0, so a few pixels within float32 rounding of the threshold flip).

    python benchmarks/bench_sam_decoding.py --models tiny,vit_b --chunks 1,4,8,16,75
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch
from segment_anything import sam_model_registry
from segment_anything.modeling import ImageEncoderViT

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from sam_fixtures import build_tiny_sam  # noqa: E402  (the tiny SAM lives with the tests)

from zod_sam_dataset import geometry  # noqa: E402
from zod_sam_dataset.config import SamPredictorConfig  # noqa: E402
from zod_sam_dataset.predictors import SamMaskPredictor, to_working_frame  # noqa: E402

ZOD_WIDTH, ZOD_HEIGHT = 3848, 2168


def synthetic_road(rng: np.random.Generator) -> np.ndarray:
    """(2168, 3848, 3) uint8: vertical sky-to-road gradient, noise and coloured rectangles."""
    rows = np.linspace(0.0, 1.0, ZOD_HEIGHT, dtype=np.float32)[:, None, None]
    image = 60 + 140 * rows * np.array([0.6, 0.6, 0.7], np.float32)
    image = image + rng.normal(0, 12, (ZOD_HEIGHT, ZOD_WIDTH, 3)).astype(np.float32)
    for _ in range(40):
        w, h = rng.integers(40, 600), rng.integers(40, 400)
        x, y = rng.integers(0, ZOD_WIDTH - w), rng.integers(ZOD_HEIGHT // 3, ZOD_HEIGHT - h)
        image[y : y + h, x : x + w] = rng.uniform(0, 255, 3)
    return np.clip(image, 0, 255).astype(np.uint8)


def zod_sized_boxes(rng: np.random.Generator, count: int) -> np.ndarray:
    """(count, 4) float64 boxes with sides in [15, 0.4 * image side] original pixels."""
    w = rng.uniform(15, 0.4 * ZOD_WIDTH, count)
    h = rng.uniform(15, 0.4 * ZOD_HEIGHT, count)
    x1 = rng.uniform(0, ZOD_WIDTH - w)
    y1 = rng.uniform(0, ZOD_HEIGHT - h)
    return np.stack([x1, y1, x1 + w, y1 + h], axis=1)


def build_decoder_sam() -> "torch.nn.Module":
    """SAM's real prompt encoder and mask decoder (as in vit_b/l/h) behind a 1-block, 64-wide encoder.

    Box decoding never touches the image encoder, so its decoding times are those of the real
    models, while ``set_image`` is cheap enough to repeat the measurement on a busy machine.
    """
    sam = sam_model_registry["vit_b"]()
    sam.image_encoder = ImageEncoderViT(
        img_size=1024, patch_size=16, embed_dim=64, depth=1, num_heads=2, out_chans=256,
        use_rel_pos=True, window_size=14,
    )
    return sam.eval()


MODEL_BUILDERS = {
    "tiny": build_tiny_sam,
    "decoder": build_decoder_sam,
    **{name: sam_model_registry[name] for name in ("vit_b", "vit_l", "vit_h")},
}


def timed(function, repeats: int = 1):
    """(result of the last call, best wall-clock seconds over ``repeats`` calls)."""
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        result = function()
        best = min(best, time.perf_counter() - start)
    return result, best


def max_abs_logit(reference, boxes: np.ndarray, differing: np.ndarray) -> float | None:
    """Largest |loop logit| over the pixels where batched and loop masks differ (None if none do).

    Batched matmuls round differently from single-prompt ones, so pixels whose logit is within
    float32 noise of the threshold may flip; this shows that they are exactly those.
    """
    boxes_with_differences = np.flatnonzero(differing.any(axis=(1, 2)))
    if len(boxes_with_differences) == 0:
        return None
    largest = 0.0
    for index in boxes_with_differences:
        logits = reference.predict(box=boxes[index], multimask_output=False, return_logits=True)[0][0]
        largest = max(largest, float(np.abs(logits[differing[index]]).max()))
    return largest


def bench_model(name: str, image: np.ndarray, boxes: np.ndarray, chunks: list[int], repeats: int) -> dict:
    sam = MODEL_BUILDERS[name]()
    predictor = SamMaskPredictor(sam, SamPredictorConfig(device="cpu", threads=torch.get_num_threads()))  # the loop's threads
    frame = to_working_frame(image, boxes, predictor.config.working_long_side)
    _, set_image_s = timed(lambda: predictor.set_image(frame.image))

    reference = predictor.sam_predictor  # the reference loop runs on the same SamPredictor and embedding
    reference.predict(box=frame.boxes[0], multimask_output=False)  # warm-up
    loop_masks, loop_s = timed(
        lambda: np.stack([reference.predict(box=box, multimask_output=False)[0][0] for box in frame.boxes]), repeats
    )
    result = {"set_image_s": round(set_image_s, 3), "per_box_loop_s": round(loop_s, 3), "batched": {}}
    for chunk in chunks:
        predictor.config = predictor.config.model_copy(update={"batch_size": chunk})
        prediction, seconds = timed(lambda: predictor.decode_boxes(frame.boxes, frame.size), repeats)
        differing = prediction.masks != loop_masks
        result["batched"][str(chunk)] = {
            "seconds": round(seconds, 3),
            "speedup_vs_loop": round(loop_s / seconds, 2),
            "mask_pixels_differing_from_loop": int(differing.sum()),
            "max_abs_logit_where_differing": max_abs_logit(reference, frame.boxes, differing),
        }
    best = min(result["batched"], key=lambda key: result["batched"][key]["seconds"])
    result["fastest_chunk"] = int(best)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default="tiny,vit_b", help=f"comma-separated, of {', '.join(MODEL_BUILDERS)}")
    parser.add_argument("--boxes", type=int, default=75)
    parser.add_argument("--chunks", default="1,4,8,16,75", help="comma-separated predict_torch chunk sizes")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    parser.add_argument("--repeats", type=int, default=1, help="decoding runs per variant; the best is kept")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    rng = np.random.default_rng(args.seed)
    image, boxes = synthetic_road(rng), zod_sized_boxes(rng, args.boxes)
    chunks = [int(chunk) for chunk in args.chunks.split(",")]
    report = {
        "benchmark": "sam_decoding",
        "device": "cpu",
        "cpu": platform.processor() or platform.machine(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "image": [ZOD_WIDTH, ZOD_HEIGHT],
        "working": list(geometry.working_size(ZOD_WIDTH, ZOD_HEIGHT, 1024)),
        "boxes": args.boxes,
        "repeats": args.repeats,
        "models": {},
    }
    with torch.inference_mode():
        for name in args.models.split(","):
            report["models"][name] = bench_model(name, image, boxes, chunks, args.repeats)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
