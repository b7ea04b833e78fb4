"""Build throughput and peak memory at --num-proc 1 and 2, and DataLoader read speed vs a PNG folder.

Prints one JSON object. Usage:

    python benchmarks/bench_build.py [--frames 50] [--image-size 3848x2168] [--work DIR]

Each build runs ``zod-sam build zod`` with the box predictor in a subprocess; peak RSS is the
largest resident set of any one process of that build (``os.wait4``; workers count separately). Reading compares ``load_dataset(...,
"frames-384").with_format("torch")`` in a ``DataLoader`` against the same images, labels and LiDAR
images read from PNG files with OpenCV.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

COLUMNS = ("image", "camera_label", "lidar_image")


def timed_build(tree: Path, out: Path, num_proc: int) -> dict:
    """Run one build in a subprocess; returns seconds and the peak RSS (MiB) of its process tree."""
    argv = [sys.executable, "-m", "zod_sam_dataset.cli", "build", "zod", str(out), "--zod-root", str(tree)]
    argv += ["--frames", "all", "--predictor", "box", "--num-proc", str(num_proc)]
    start = time.perf_counter()
    process = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, usage = os.wait4(process.pid, 0)
    seconds = time.perf_counter() - start
    if status != 0:
        raise RuntimeError(f"build failed with status {status}: {' '.join(argv)}")
    return {"seconds": round(seconds, 2), "peak_rss_mib": round(usage.ru_maxrss / 1024, 1)}


class PngFolder(Dataset):
    """The same columns read back from PNG files (one file per column and frame)."""

    def __init__(self, folder: Path, frame_ids: list[str]):
        self.folder, self.frame_ids = folder, frame_ids

    def __len__(self) -> int:
        return len(self.frame_ids)

    def __getitem__(self, index: int) -> dict:
        item = {}
        for column in COLUMNS:
            array = cv2.imread(str(self.folder / f"{self.frame_ids[index]}_{column}.png"), cv2.IMREAD_UNCHANGED)
            if array.ndim == 3:
                array = cv2.cvtColor(array, cv2.COLOR_BGR2RGB)
            item[column] = torch.from_numpy(array)
        return item


def samples_per_second(dataset, epochs: int = 3) -> float:
    loader = DataLoader(dataset, batch_size=8, num_workers=0)
    start, count = time.perf_counter(), 0
    for _ in range(epochs):
        for batch in loader:
            count += len(batch["image"])
    return count / (time.perf_counter() - start)


def reading(out: Path, cache: Path) -> dict:
    import datasets

    split = datasets.load_dataset(str(out), "frames-384", split="train", cache_dir=str(cache))
    split = split.select_columns(list(COLUMNS))
    png = cache / "png"
    png.mkdir()
    ids = []
    for index, row in enumerate(split):
        frame_id = f"{index:06d}"
        ids.append(frame_id)
        for column in COLUMNS:
            array = np.asarray(row[column])
            if array.ndim == 3:
                array = cv2.cvtColor(array, cv2.COLOR_RGB2BGR)
            cv2.imwrite(str(png / f"{frame_id}_{column}.png"), array)
    parquet_rate = samples_per_second(split.with_format("torch"))
    png_rate = samples_per_second(PngFolder(png, ids))
    return {
        "rows": len(ids),
        "parquet_torch_samples_per_s": round(parquet_rate, 1),
        "png_folder_samples_per_s": round(png_rate, 1),
        "parquet_over_png": round(parquet_rate / png_rate, 2),
    }


def _png_encodes(count: int) -> float:
    """Seconds for ``count`` PNG encodes of a 1363x768 image on one OpenCV thread (the builds' commonest op)."""
    cv2.setNumThreads(1)
    image = np.random.default_rng(0).integers(0, 60, (768, 1363, 3), dtype=np.uint8)
    start = time.perf_counter()
    for _ in range(count):
        cv2.imencode(".png", image)
    return time.perf_counter() - start


def machine_ceiling(count: int = 40) -> dict:
    """How far this machine scales a build-like op (PNG encoding) and pure Python at 2 processes (best of 3).

    The reference for ``speedup_2_over_1``: what the build loses below these ratios is its own serial
    work (start-up, assembly) and imbalance, not the machine.
    """
    import multiprocessing

    def ratio(work, arguments):
        context = multiprocessing.get_context("spawn")  # fork after torch/datasets threads can deadlock
        with context.Pool(1) as pool:
            serial = min(sum(pool.map(work, arguments)) for _ in range(3))
        with context.Pool(2) as pool:
            parallel = min(max(pool.map(work, arguments)) for _ in range(3))
        return round(serial / parallel, 2)

    return {"png_encode_speedup_2_procs": ratio(_png_encodes, [count, count]), "python_loop_speedup_2_procs": ratio(_python_loop, [3_000_000] * 2)}


def _python_loop(count: int) -> float:
    """Seconds of a pure-Python arithmetic loop (scales with cores alone)."""
    start = time.perf_counter()
    total = 0
    for value in range(count):
        total += value * value
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=50)
    parser.add_argument("--image-size", default="3848x2168", help="WxH of the synthetic camera images")
    parser.add_argument("--work", help="scratch folder (default: a temporary one)")
    args = parser.parse_args()
    width, height = (int(v) for v in args.image_size.lower().split("x"))
    ceiling = machine_ceiling()
    from zod_sam_dataset.sources.synthetic_zod import write_synthetic_zod

    with tempfile.TemporaryDirectory(dir=args.work) as scratch:
        scratch = Path(scratch)
        tree = scratch / "zod"
        write_synthetic_zod(tree, frames=args.frames, seed=0, image_size=(width, height))
        builds = {n: timed_build(tree, scratch / f"out{n}", n) for n in (1, 2)}
        for n, result in builds.items():
            result["frames_per_s"] = round(args.frames / result["seconds"], 3)
        speedup = builds[1]["seconds"] / builds[2]["seconds"]
        differing = _differing_files(scratch / "out1", scratch / "out2")
        result = {
            "frames": args.frames,
            "image_size": [width, height],
            "predictor": "box",
            "cpu_count": os.cpu_count(),
            "build": {f"num_proc_{n}": r for n, r in builds.items()},
            "speedup_2_over_1": round(speedup, 2),
            "machine_ceiling": ceiling,
            "differing_files_1_vs_2": differing,
            "reading_frames_384_train": reading(scratch / "out1", scratch / "cache"),
        }
    print(json.dumps(result, indent=2))


def _differing_files(a: Path, b: Path) -> list[str]:
    """Relative paths whose bytes differ (or exist on one side only) between two build folders."""

    def listing(folder: Path) -> dict[str, bytes]:
        return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}

    left, right = listing(a), listing(b)
    return sorted(p for p in set(left) | set(right) if left.get(p) != right.get(p))


if __name__ == "__main__":
    main()
