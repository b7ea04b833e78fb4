"""Effect and speed of the Iseauto SAM edge refinement (docs/method.md section 8) on synthetic Iseauto.

Writes a synthetic Iseauto tree (noisy manual labels, exact truth), refines every frame with each
predictor and prints JSON:

- ``quality``: manual vs truth and refined vs truth, per condition and over all frames: IoU of
  vehicle and human and their mean (the ``clft`` protocol of :mod:`zod_sam_dataset.evaluation`), and
  boundary IoU (Cheng et al. 2021: the IoU of the bands within d = 2 % of the image diagonal of each
  class's contour), plus pixels added/removed and seconds per frame, per predictor.
- ``speed``: the SAM mask stage of one frame's components as one batched call (``predict_points``:
  one ``set_image``, prompts decoded ``batch_size`` at a time) against the per-component loop of
  ``SamPredictor.predict`` after one ``set_image`` (what an unbatched implementation does), median of
  ``--repeats``; masks checked identical. The tiny random SAM of the tests unless ``--sam-checkpoint``.

    python benchmarks/bench_refinement.py --frames 16 --seed 0
    python benchmarks/bench_refinement.py --device cuda --sam-checkpoint sam_vit_b_01ec64.pth --sam-model vit_b
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from segment_anything import SamPredictor

from zod_sam_dataset.config import BoxPredictorConfig, GrabCutPredictorConfig, RefineConfig, SamPredictorConfig
from zod_sam_dataset.evaluation import SegmentationEvaluator
from zod_sam_dataset.predictors import SamMaskPredictor, make_predictor
from zod_sam_dataset.refine import changeable, find_components, refine_label
from zod_sam_dataset.sources.iseauto import IseautoSource
from zod_sam_dataset.sources.synthetic_iseauto import read_truth, write_synthetic_iseauto
from zod_sam_dataset.taxonomy import ISEAUTO_LABEL_NAMES

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

OBJECT_IDS = (1, 2)
BOUNDARY_DILATION = 0.02


class BoundaryIoU:
    """Accumulated boundary IoU per class and group: sum of band intersections / sum of band unions."""

    def __init__(self) -> None:
        self.counts: dict[str, np.ndarray] = {}  # group -> (2 classes, [intersection, union])

    def process(self, prediction: np.ndarray, truth: np.ndarray, group: str) -> None:
        d = max(1, int(round(BOUNDARY_DILATION * float(np.hypot(*truth.shape)))))
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * d + 1, 2 * d + 1))
        counts = np.zeros((len(OBJECT_IDS), 2), np.int64)
        for row, c in enumerate(OBJECT_IDS):
            bands = []
            for label in (prediction, truth):
                mask = (label == c).astype(np.uint8)
                inner = cv2.erode(mask, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
                bands.append((mask > 0) & (inner == 0))
            counts[row] = [(bands[0] & bands[1]).sum(), (bands[0] | bands[1]).sum()]
        for name in (group, "all"):
            self.counts[name] = self.counts.get(name, 0) + counts

    def evaluate(self) -> dict[str, dict]:
        result = {}
        for group, counts in self.counts.items():
            iou = {ISEAUTO_LABEL_NAMES[c]: (float(i / u) if u else None) for c, (i, u) in zip(OBJECT_IDS, counts)}
            result[group] = {"mean": float(np.mean([v or 0.0 for v in iou.values()])), **iou}
        return result


def _scores(evaluator: SegmentationEvaluator, boundary: BoundaryIoU) -> dict[str, dict]:
    """Per group: mIoU and IoU per object class (%), boundary IoU mean and per class (%)."""
    groups = evaluator.evaluate()["groups"]
    bounds = boundary.evaluate()
    pct = lambda v: None if v is None else round(100 * v, 2)  # noqa: E731
    return {
        group: {
            "miou": pct(scores["miou"]),
            "iou": {k: pct(v) for k, v in scores["iou"].items()},
            "boundary_miou": pct(bounds[group]["mean"]),
            "boundary_iou": {ISEAUTO_LABEL_NAMES[c]: pct(bounds[group][ISEAUTO_LABEL_NAMES[c]]) for c in OBJECT_IDS},
        }
        for group, scores in groups.items()
    }


def _new_meters() -> tuple[SegmentationEvaluator, BoundaryIoU]:
    return SegmentationEvaluator(3, "clft", ignore_index=None, class_names=ISEAUTO_LABEL_NAMES), BoundaryIoU()


def measure_quality(source: IseautoSource, root: Path, frame_ids: list[str], predictors: dict, config: RefineConfig) -> dict:
    frames = [(source.read(f, with_lidar=False), read_truth(root, f)) for f in frame_ids]
    manual = _new_meters()
    for frame, truth in frames:
        manual[0].process(frame.annotation, truth, groups=[frame.condition])
        manual[1].process(frame.annotation, truth, frame.condition)
    result = {"manual": _scores(*manual), "refined": {}}
    for name, predictor in predictors.items():
        refined, added, removed = _new_meters(), 0, 0
        start = time.perf_counter()
        outputs = [refine_label(frame.image, frame.annotation, predictor, config) for frame, _ in frames]
        seconds = time.perf_counter() - start
        for (frame, truth), output in zip(frames, outputs):
            refined[0].process(output.label, truth, groups=[frame.condition])
            refined[1].process(output.label, truth, frame.condition)
            added, removed = added + output.added, removed + output.removed
        scores = _scores(*refined)
        gain = {
            group: {
                "miou": round(scores[group]["miou"] - result["manual"][group]["miou"], 2),
                "boundary_miou": round(scores[group]["boundary_miou"] - result["manual"][group]["boundary_miou"], 2),
            }
            for group in scores
        }
        result["refined"][name] = {
            "scores": scores,
            "gain": gain,
            "pixels_added": added,
            "pixels_removed": removed,
            "seconds_per_frame": round(seconds / len(frames), 4),
        }
    return result


def _median_seconds(function, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        if torch.cuda.is_available():
            torch.cuda.synchronize()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def measure_speed(source: IseautoSource, frame_ids: list[str], predictor: SamMaskPredictor, repeats: int) -> dict:
    """Batched SAM point prompts vs the per-component ``SamPredictor.predict`` loop, mask stage only
    (the components the refinement prompts: :func:`zod_sam_dataset.refine.changeable`)."""
    reference = SamPredictor(predictor.sam_predictor.model)
    batched_s, loop_s, prompts, identical = [], [], [], True
    for frame_id in frame_ids:
        frame = source.read(frame_id, with_lidar=False)
        components = find_components(frame.annotation)
        points = components.centres()[changeable(components, RefineConfig())]
        if len(points) == 0:
            continue
        prompts.append(len(points))
        batched = predictor.predict_points(frame.image, points)

        def loop():
            reference.set_image(frame.image)
            return [reference.predict(point_coords=p[None], point_labels=np.ones(1), multimask_output=False)[0][0] for p in points]

        identical &= bool((np.stack(loop()) == batched.masks).all())
        batched_s.append(_median_seconds(lambda: predictor.predict_points(frame.image, points), repeats))
        loop_s.append(_median_seconds(loop, repeats))
    return {
        "frames": len(prompts),
        "prompts_per_frame": round(float(np.mean(prompts)), 2),
        "batched_s_per_frame": round(float(np.mean(batched_s)), 4),
        "loop_s_per_frame": round(float(np.mean(loop_s)), 4),
        "speedup": round(float(np.mean(loop_s) / np.mean(batched_s)), 3),
        "masks_identical": identical,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=16)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--width", type=int, default=480)
    parser.add_argument("--height", type=int, default=320)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--batch-size", type=int, default=None, help="SAM prompts per decoder call (default: the predictor's)")
    parser.add_argument("--sam-checkpoint", default=None, help="a real SAM checkpoint instead of the tiny random SAM")
    parser.add_argument("--sam-model", default="vit_b")
    parser.add_argument("--speed-frames", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    long_side = max(args.width, args.height)  # masks at the image resolution
    sam_config = SamPredictorConfig(
        working_long_side=long_side, device=args.device, batch_size=args.batch_size, sam_model=args.sam_model, sam_checkpoint=args.sam_checkpoint,
        threads=torch.get_num_threads(),  # the threads of the per-component loop it is timed against
    )
    if args.sam_checkpoint:
        sam = make_predictor(sam_config)
    else:
        from sam_fixtures import build_tiny_sam

        sam = SamMaskPredictor(build_tiny_sam(), sam_config)
    predictors = {
        "box": make_predictor(BoxPredictorConfig(working_long_side=long_side)),
        "grabcut": make_predictor(GrabCutPredictorConfig(working_long_side=long_side)),
        "sam" if args.sam_checkpoint else "sam_tiny_random": sam,
    }
    config = RefineConfig()
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        frame_ids = write_synthetic_iseauto(root, frames=args.frames, seed=args.seed, image_size=(args.width, args.height))
        source = IseautoSource(root)
        quality = measure_quality(source, root, frame_ids, predictors, config)
        speed = measure_speed(source, frame_ids[: args.speed_frames], sam, args.repeats)
    report = {
        "frames": args.frames,
        "seed": args.seed,
        "image_size": [args.width, args.height],
        "refine": config.model_dump(),
        "device": args.device,
        "torch_threads": torch.get_num_threads(),
        "sam": args.sam_checkpoint and args.sam_model or "tiny random (tests/sam_fixtures.py)",
        "quality": quality,
        "speed": speed,
    }
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
