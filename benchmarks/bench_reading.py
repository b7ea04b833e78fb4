"""Reading whole ``frames-384`` rows as torch tensors: the built Parquet split vs the same data as PNG + .npy files.

Prints one JSON object. Usage:

    python benchmarks/bench_reading.py [--frames 16] [--image-size 3848x2168] [--epochs 2] [--repeats 21]
    python benchmarks/bench_reading.py --dataset OUT   # an existing build (its frames-384 train split)

Without ``--dataset`` it writes a synthetic ZOD tree and builds ``frames-384`` with the box predictor
(not timed). Every column of every row is read, in a ``DataLoader`` (batch 8, no workers,
``collate_fn=collate_rows``):

- ``parquet``: :func:`zod_sam_dataset.reading.with_torch_images` over the split;
- ``png_npy_folder``: the same rows exported to a folder, one PNG per image column (the very bytes of
  the shards), ``lidar_points`` as an (K, 5) float32 ``.npy``, the prompts as an (N, 6) float32 ``.npy``
  (box, label, score) and the scalar columns in memory; decoded with the same OpenCV decoder;
- ``datasets_torch_format``: ``with_format("torch")`` (``datasets``' own: PIL, int64 images), for reference.

The first two give identical rows (checked on every row). Each reader runs ``repeats`` times, interleaved,
``epochs`` epochs each; reported per clock (wall, this process's CPU time) are the best run (the least
disturbed by other load on a shared machine), the median run, and the median of the ratios of the
Parquet and folder runs made one after the other (``paired``: slow drifts of the machine's load cancel).
The goal is ``parquet_over_folder >= 0.9`` (a speed ratio: above 1 the Parquet split is faster).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch
from torch.utils.data import DataLoader, Dataset

from zod_sam_dataset.collate import collate_rows
from zod_sam_dataset.geometry_names import dataset_geometry
from zod_sam_dataset.reading import png_to_tensor, with_torch_images

IMAGES = ("image", "sam_label", "camera_label", "lidar_label", "lidar_image")
SCALARS = ("frame_id", "condition", "time_of_day", "scraped_weather")


def export_folder(out: Path, geometry: str, folder: Path) -> int:
    """Write the ``geometry`` train rows of ``out`` as PNG + .npy files and ``index.json`` (the scalars); returns bytes written."""
    folder.mkdir(parents=True)
    index = []
    for shard in sorted((out / "data" / geometry).glob("train-*.parquet")):
        for row in pq.read_table(shard).to_pylist():
            name = f"{len(index):06d}"
            index.append({c: row[c] for c in SCALARS})
            for column in IMAGES:
                (folder / f"{name}_{column}.png").write_bytes(row[column]["bytes"])
            np.save(folder / f"{name}_lidar_points.npy", np.asarray(row["lidar_points"], np.float32).reshape(-1, 5))
            prompts = [[*p["box"], p["label"], p["score"]] for p in row["prompts"]]
            np.save(folder / f"{name}_prompts.npy", np.asarray(prompts, np.float32).reshape(-1, 6))
    (folder / "index.json").write_text(json.dumps(index))
    return sum(p.stat().st_size for p in folder.iterdir())


class PngNpyFolder(Dataset):
    """Rows of :func:`export_folder`'s folder, as :func:`with_torch_images` gives them."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.index = json.loads((folder / "index.json").read_text())

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict:
        name = f"{i:06d}"
        row = dict(self.index[i])
        row.update({c: png_to_tensor((self.folder / f"{name}_{c}.png").read_bytes()) for c in IMAGES})
        row["lidar_points"] = torch.from_numpy(np.load(self.folder / f"{name}_lidar_points.npy"))
        prompts = np.load(self.folder / f"{name}_prompts.npy")
        row["prompts"] = {
            "box": torch.from_numpy(prompts[:, :4].copy()),
            "label": torch.from_numpy(prompts[:, 4].astype(np.int64)),
            "score": torch.from_numpy(prompts[:, 5].copy()),
        }
        return row


def _same(a, b) -> bool:
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return a == b


def rows_per_second(dataset, epochs: int) -> tuple[float, float]:
    """(rows per wall-clock second, rows per CPU second of this process) over ``epochs`` epochs.

    The CPU rate is the steadier one on a shared machine (other processes' load does not count).
    """
    loader = DataLoader(dataset, batch_size=8, num_workers=0, collate_fn=collate_rows)
    wall, cpu, count = time.perf_counter(), time.process_time(), 0
    for _ in range(epochs):
        for batch in loader:
            count += len(batch["frame_id"])
    return count / (time.perf_counter() - wall), count / (time.process_time() - cpu)


def reading(out: Path, scratch: Path, *, epochs: int, repeats: int) -> dict:
    """Rows/s of each reader (module docstring) over the square (frames-384) train split of ``out``."""
    import datasets

    geometry = dataset_geometry(out, "frames-384")  # the folder's square config, whatever its size
    split = datasets.load_dataset(str(out), geometry, split="train", cache_dir=str(scratch / "hf"))
    folder_bytes = export_folder(out, geometry, scratch / "folder")
    readers = {"parquet": with_torch_images(split), "png_npy_folder": PngNpyFolder(scratch / "folder")}
    for index in range(len(split)):
        ours, theirs = readers["parquet"][index], readers["png_npy_folder"][index]
        assert ours.keys() == {*theirs.keys()} and all(_same(ours[c], theirs[c]) for c in ours), f"row {index} differs"
    readers["datasets_torch_format"] = split.with_format("torch")
    wall: dict[str, list[float]] = {name: [] for name in readers}
    cpu: dict[str, list[float]] = {name: [] for name in readers}
    for repeat in range(repeats):  # interleaved, in alternating order, so drifting machine load hits every reader alike
        for name in list(readers)[:: 1 if repeat % 2 == 0 else -1]:
            rate, cpu_rate = rows_per_second(readers[name], 1 if name == "datasets_torch_format" else epochs)
            wall[name].append(rate)
            cpu[name].append(cpu_rate)
    points = [len(p) for p in split.with_format("numpy")["lidar_points"]]
    result = {
        "rows": len(split),
        "lidar_points_per_row_median": int(np.median(points)),
        "bytes_parquet": sum(p.stat().st_size for p in (out / "data" / geometry).glob("train-*.parquet")),
        "bytes_folder": folder_bytes,
    }
    for clock, rates in (("wall", wall), ("cpu", cpu)):
        for statistic, pick in (("best", max), ("median", statistics.median)):
            rate = {name: pick(values) for name, values in rates.items()}
            result[f"{clock}_{statistic}_ms_per_row"] = {name: round(1000 / r, 2) for name, r in rate.items()}
            result[f"{clock}_{statistic}_parquet_over_folder"] = round(rate["parquet"] / rate["png_npy_folder"], 3)
        paired = [a / b for a, b in zip(rates["parquet"], rates["png_npy_folder"])]  # runs next to each other
        result[f"{clock}_paired_parquet_over_folder"] = {"median": round(statistics.median(paired), 3), "runs": [round(r, 2) for r in paired]}
    return result


def build(scratch: Path, frames: int, image_size: tuple[int, int]) -> Path:
    """A frames-384 build (box predictor) of a fresh synthetic tree; returns its folder."""
    from zod_sam_dataset.builders.build import build_zod
    from zod_sam_dataset.config import BoxPredictorConfig, ZodBuildConfig, ZodSourceConfig
    from zod_sam_dataset.sources.synthetic_zod import write_synthetic_zod

    tree = scratch / "zod"
    write_synthetic_zod(tree, frames=frames, seed=0, image_size=image_size)
    config = ZodBuildConfig(source=ZodSourceConfig(version="mini"), predictor=BoxPredictorConfig())
    build_zod(scratch / "out", config, zod_root=tree, frames=None, geometries=("frames-384",))
    return scratch / "out"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", help="an existing build folder (default: build one)")
    parser.add_argument("--frames", type=int, default=16)
    parser.add_argument("--image-size", default="3848x2168", help="WxH of the synthetic camera images")
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=21)
    parser.add_argument("--work", help="scratch folder (default: a temporary one)")
    args = parser.parse_args()
    width, height = (int(v) for v in args.image_size.lower().split("x"))
    with tempfile.TemporaryDirectory(dir=args.work) as scratch:
        scratch = Path(scratch)
        out = Path(args.dataset) if args.dataset else build(scratch, args.frames, (width, height))
        result = {"dataset": args.dataset or f"synthetic, {args.frames} frames of {width}x{height}, box predictor"}
        result.update(reading(out, scratch, epochs=args.epochs, repeats=args.repeats))
    result["torch_threads"] = torch.get_num_threads()
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
