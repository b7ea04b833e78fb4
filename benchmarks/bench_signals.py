"""What the triage signals cost a build, per frame (the goal: under 5 % with the box and GrabCut predictors).

Times a build worker's per-frame work on real-size synthetic frames: read the frame (JPEG, LiDAR
sweeps), prompts, masks, fusion, both geometries, and the rows' Arrow table with its PNG encoding
(``builders.examples.examples_table``), once with the signals and once with the signal functions of
``zod_sam_dataset.pipeline`` replaced by stubs that return nulls. The two arms run back to back in
alternating order (ABBA), ``--repeats`` times; the machine is shared and noisy, so the result is the
median of the paired ratios (with signals / without), with their range, and the signal functions timed
alone inside the runs with signals (``signal_ms_per_frame``, ``signal_share_of_frame``). Prints one JSON object.

    python benchmarks/bench_signals.py [--frames 8] [--repeats 7] [--predictors box grabcut] [--work DIR]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from zod_sam_dataset import pipeline
from zod_sam_dataset.builders.examples import examples_table
from zod_sam_dataset.builders.zod_schema import rows_schema
from zod_sam_dataset.config import ZodBuildConfig, predictor_config
from zod_sam_dataset.predictors import make_predictor
from zod_sam_dataset.sources.synthetic_zod import tree_name, write_synthetic_zod
from zod_sam_dataset.sources.zod import ZodSource
from zod_sam_dataset.triage.signals import MaskRegions


def _no_regions(masks: np.ndarray) -> MaskRegions:
    count = len(masks)
    return MaskRegions(np.zeros((count, 4), np.int64), np.zeros(count, np.int64), tuple(np.zeros((0, 0), bool) for _ in range(count)))


def _no_geometry(regions, prompt_bounds, labels, fused) -> dict:
    nulls = np.full(len(regions), np.nan, np.float32)
    return {"box_fit": nulls, "fill": nulls, "visible": nulls}


def _no_depth(regions, fused, uv, depth) -> dict:
    return {"depth_spread": np.full(len(regions), np.nan, np.float32), "depth_points": np.zeros(len(regions), np.int32)}


@contextmanager
def signals_timed(spent: list[float]):
    """The pipeline with its signal functions timed: their seconds are appended to ``spent``."""
    saved = (pipeline.mask_regions, pipeline.geometry_signals, pipeline.depth_signals)

    def timed(function):
        def run(*args):
            start = time.perf_counter()
            result = function(*args)
            spent.append(time.perf_counter() - start)
            return result
        return run

    pipeline.mask_regions, pipeline.geometry_signals, pipeline.depth_signals = (timed(f) for f in saved)
    try:
        yield
    finally:
        pipeline.mask_regions, pipeline.geometry_signals, pipeline.depth_signals = saved


@contextmanager
def signals_off():
    """The pipeline with its signal functions stubbed out (benchmark only)."""
    saved = (pipeline.mask_regions, pipeline.geometry_signals, pipeline.depth_signals)
    pipeline.mask_regions, pipeline.geometry_signals, pipeline.depth_signals = _no_regions, _no_geometry, _no_depth
    try:
        yield
    finally:
        pipeline.mask_regions, pipeline.geometry_signals, pipeline.depth_signals = saved


def frame_seconds(source: ZodSource, frame_ids: list[str], config: ZodBuildConfig, predictor, schema) -> float:
    """Seconds per frame of a worker's work on ``frame_ids`` (module docstring)."""
    start = time.perf_counter()
    for frame_id in frame_ids:
        frame = source.read(frame_id)
        examples = pipeline.render_examples(frame, pipeline.annotate_frame(frame, config, predictor), config)
        for example in examples.values():
            examples_table([example], schema)
    return (time.perf_counter() - start) / len(frame_ids)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=7, help="paired runs per predictor (GrabCut: at most 3, it is slow)")
    parser.add_argument("--predictors", nargs="+", default=["box", "grabcut"], choices=["box", "grabcut"])
    parser.add_argument("--work", default="/tmp/zod-sam-bench")
    args = parser.parse_args()

    tree = Path(args.work) / tree_name(args.frames, args.seed)
    if not (tree / "trainval-frames-full.json").is_file():
        write_synthetic_zod(tree, frames=args.frames, seed=args.seed, progress=True)
    schema = rows_schema()
    results = {}
    for backend in args.predictors:
        config = ZodBuildConfig(predictor=predictor_config(backend=backend))
        source = ZodSource(tree, config.source, config.lidar)
        predictor = make_predictor(config.predictor)
        frame_ids = source.frame_ids()
        frame_seconds(source, frame_ids[:1], config, predictor, schema)  # warm-up: imports, caches
        repeats = args.repeats if backend == "box" else min(args.repeats, 3)
        pairs, spent = [], []
        for repeat in range(repeats):
            timings = {}
            for arm in (("on", "off") if repeat % 2 == 0 else ("off", "on")):
                with signals_off() if arm == "off" else signals_timed(spent):
                    timings[arm] = frame_seconds(source, frame_ids, config, predictor, schema)
            pairs.append(timings)
        ratios = [p["on"] / p["off"] for p in pairs]
        results[backend] = {
            "frames": len(frame_ids),
            "repeats": repeats,
            "ms_per_frame_with_signals": round(1e3 * statistics.median(p["on"] for p in pairs), 1),
            "ms_per_frame_without": round(1e3 * statistics.median(p["off"] for p in pairs), 1),
            "median_ratio": round(statistics.median(ratios), 4),
            "ratio_range": [round(min(ratios), 4), round(max(ratios), 4)],
            # the signal functions timed alone, inside the runs with signals: less noisy than the ratio
            "signal_ms_per_frame": round(1e3 * sum(spent) / (repeats * len(frame_ids)), 2),
            "signal_share_of_frame": round(sum(spent) / sum(p["on"] * len(frame_ids) for p in pairs), 4),
        }
    print(json.dumps({"image_size": [3848, 2168], "seed": args.seed, "predictors": results}, indent=1))


if __name__ == "__main__":
    main()
