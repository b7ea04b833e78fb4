"""Our builder side by side with the authors' SAM call pattern: speed ratio and ``sam_label`` agreement.

The reference is the call pattern of ``generate_sam.py`` (taltech-av/paper-aim2026-zod-sam-generator),
re-implemented here, not copied: per frame ``cv2.imread`` + RGB, a cv2 INTER_LINEAR resize to a long
side of 1024 (the short side truncated by ``int``), ``SamPredictor.set_image``, then one
``SamPredictor.predict(box=..., multimask_output=False)`` per box (boxes times the resize scale),
each mask painted where the map is background or the box's class id (vehicle 2 < sign 3 < cyclist 4
< pedestrian 5) is at least the id there, and the map resized with INTER_NEAREST to a short side of
768 and PNG-encoded (their annotation file; their camera and visualisation PNGs are not made). It is
given the boxes our stage 1 kept (the rows' ``prompts``, in their order), so both sides prompt the same
boxes; the selection itself is tested against a plain reading of its rules (docs/method.md section 3)
in tests/test_prompts.py.

Ours is a whole ``build_zod`` of the same frames (frames-768 only: reading, prompts, SAM, fusion,
camera and LiDAR labels, Parquet, card), once per ``--threads`` value (``predictor.threads``, issue 23).
Both sides include loading the model; the reference runs once, after the first build (whose boxes it
takes), on this process's torch thread count.

Frames are real-size (3848x2168) synthetic ZOD frames with a light LiDAR (16 x 256 rays). The model is
``--checkpoint`` (a ``--sam-model`` SAM file) or, by default, the tiny random SAM of the tests made on
the fly (registered as ``vit_b`` in this process and, through :data:`TINY_ENV`, in the build's workers,
which import this file as ``__mp_main__``). Prints one JSON object::

    python benchmarks/bench_reference_generator.py --frames 4 --threads 1,2 [--num-proc 2]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import torch
from segment_anything import SamPredictor, sam_model_registry

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from sam_fixtures import build_tiny_sam, write_tiny_checkpoint  # noqa: E402  (the tiny SAM lives with the tests)

from zod_sam_dataset.builders.build import build_zod  # noqa: E402
from zod_sam_dataset.config import GeometryConfig, SamPredictorConfig, ZodBuildConfig, ZodSourceConfig  # noqa: E402
from zod_sam_dataset.png import decode_png  # noqa: E402
from zod_sam_dataset.predictors.checkpoints import SAM_BUILDERS  # noqa: E402
from zod_sam_dataset.sources.synthetic_zod import write_synthetic_zod  # noqa: E402

#: Set (to anything) when the tiny SAM answers for ``vit_b``: in this process and in the build's workers.
TINY_ENV = "ZOD_SAM_BENCH_TINY_SAM"
if os.environ.get(TINY_ENV):
    SAM_BUILDERS["vit_b"] = build_tiny_sam  # type: ignore[index]  (a dict)

IMAGE_SIZE = (3848, 2168)
#: The reference's long side for SAM and short side of its annotation map.
SAM_RESOLUTION, TARGET_RESOLUTION = 1024, 768
GEOMETRY = "frames-768"


def frame_image(tree: Path, frame_id: str) -> Path:
    """The front camera JPEG of ``frame_id`` in the synthetic tree."""
    return next((tree / "single_frames" / frame_id / "camera_front_blur").glob("*.jpg"))


def reference_label(predictor: SamPredictor, path: Path, boxes: np.ndarray, class_ids: np.ndarray) -> tuple[np.ndarray, bytes]:
    """The reference's annotation of one frame: (768-short-side, uint8) label map and its PNG bytes.

    Args:
        boxes: (N, 4) float [x1, y1, x2, y2] in original pixels, painted in this order.
        class_ids: (N,) int label ids (2..5).
    """
    image = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
    height, width = image.shape[:2]
    scale = SAM_RESOLUTION / max(height, width)
    if scale < 1:
        image = cv2.resize(image, (int(width * scale), int(height * scale)), interpolation=cv2.INTER_LINEAR)
    else:
        scale = 1.0
    predictor.set_image(image)
    label = np.zeros(image.shape[:2], dtype=np.uint8)
    with torch.no_grad():
        for box, class_id in zip(boxes.astype(np.float64), class_ids):
            masks, _, _ = predictor.predict(box=box * scale, multimask_output=False)
            label[masks[0] & ((label == 0) | (class_id >= label))] = class_id
    out_scale = TARGET_RESOLUTION / min(height, width)
    label = cv2.resize(label, (int(width * out_scale), int(height * out_scale)), interpolation=cv2.INTER_NEAREST)
    return label, cv2.imencode(".png", label)[1].tobytes()


def built_rows(folder: Path) -> dict[str, dict]:
    """frame id -> {"label": (H, W) uint8 sam_label, "boxes": (N, 4) float32, "classes": (N,) label ids}."""
    rows = {}
    for shard in sorted((folder / "data" / GEOMETRY).glob("*.parquet")):
        for row in pq.read_table(shard, columns=["frame_id", "sam_label", "prompts"]).to_pylist():
            prompts = row["prompts"]
            rows[row["frame_id"]] = {
                "label": decode_png(row["sam_label"]["bytes"]),
                "boxes": np.array([p["box"] for p in prompts], dtype=np.float32).reshape(-1, 4),
                "classes": np.array([p["label"] for p in prompts], dtype=np.int64),  # a ClassLabel of LABEL_NAMES: the id
            }
    return rows


def load_reference(checkpoint: Path, model_type: str) -> SamPredictor:
    """The reference's model: the registry's architecture with ``checkpoint`` loaded, as a ``SamPredictor``."""
    if os.environ.get(TINY_ENV):
        model = build_tiny_sam()
        model.load_state_dict(torch.load(checkpoint, weights_only=True))
    else:
        model = sam_model_registry[model_type](checkpoint=str(checkpoint))
    return SamPredictor(model.eval())


def our_build(tree: Path, out: Path, checkpoint: Path, model_type: str, threads: int, num_proc: int) -> float:
    """Seconds of one ``build_zod`` of ``tree`` into ``out`` (frames-768 only) with ``predictor.threads`` = ``threads``."""
    predictor = SamPredictorConfig(sam_model=model_type, sam_checkpoint=str(checkpoint), threads=threads)
    config = ZodBuildConfig(source=ZodSourceConfig(version="mini"), predictor=predictor, geometry=GeometryConfig())
    start = time.perf_counter()
    build_zod(out, config, zod_root=tree, geometries=(GEOMETRY,), num_proc=num_proc)
    return time.perf_counter() - start


def compare(ours: dict[str, dict], reference: dict[str, np.ndarray]) -> dict:
    """Pixel agreement of our ``sam_label`` maps with the reference's, overall and per frame."""
    differing = {frame: int((ours[frame]["label"] != label).sum()) for frame, label in reference.items()}
    pixels = sum(label.size for label in reference.values())
    return {"pixel_agreement": 1.0 - sum(differing.values()) / pixels, "differing_pixels": differing}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=4, help="real-size synthetic frames (default 4)")
    parser.add_argument("--checkpoint", type=Path, help="a SAM checkpoint file (default: the tests' tiny random SAM)")
    parser.add_argument("--sam-model", choices=("vit_b", "vit_l", "vit_h"), default="vit_b", help="its model type (default vit_b)")
    parser.add_argument("--threads", default="1", help="comma-separated predictor.threads values of our builds (default 1)")
    parser.add_argument("--num-proc", type=int, default=1, help="processes of our builds (default 1)")
    parser.add_argument("--seed", type=int, default=0, help="world seed of the synthetic frames")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-reference-") as work:
        work = Path(work)
        checkpoint = args.checkpoint
        if checkpoint is None:
            os.environ[TINY_ENV] = "1"
            os.environ.setdefault("ZOD_SAM_CACHE", str(work / "cache"))
            SAM_BUILDERS["vit_b"] = build_tiny_sam  # type: ignore[index]
            checkpoint = write_tiny_checkpoint(work / "tiny_sam.pth")
        tree = work / "zod"
        ids = write_synthetic_zod(tree, frames=args.frames, seed=args.seed, image_size=IMAGE_SIZE, lidar_beams=16, lidar_azimuth_steps=256)
        runs, prompts = [], None
        reference_threads = torch.get_num_threads()
        for index, threads in enumerate(int(t) for t in args.threads.split(",")):
            seconds = our_build(tree, work / f"ours-{index}", checkpoint, args.sam_model, threads, args.num_proc)
            rows = built_rows(work / f"ours-{index}")
            if prompts is None:  # the reference, once, on the boxes of the first build
                start = time.perf_counter()
                predictor = load_reference(checkpoint, args.sam_model)
                reference = {frame: reference_label(predictor, frame_image(tree, frame), rows[frame]["boxes"], rows[frame]["classes"])[0] for frame in ids}
                reference_s = time.perf_counter() - start
                prompts = {frame: len(rows[frame]["boxes"]) for frame in ids}
            runs.append({"threads": threads, "num_proc": args.num_proc, "seconds": seconds, "speed_ratio": reference_s / seconds, **compare(rows, reference)})
    result = {
        "frames": args.frames,
        "image_size": list(IMAGE_SIZE),
        "model": "tiny random SAM (tests/sam_fixtures.py)" if args.checkpoint is None else f"{args.sam_model} {args.checkpoint.name}",
        "prompts_per_frame": prompts,
        "reference": {"seconds": reference_s, "torch_threads": reference_threads},
        "ours": runs,
        "speed_ratio": "reference seconds / our build's seconds (above 1: our build is faster)",
        "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "torch": torch.__version__,
    }
    print(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
