"""``zod-sam bench``: efficiency of a model-zoo model (docs/method.md section 9, the paper's Table VII).

Parameters (every network the model runs; the ensemble holds its three specialists), FLOPs counted by
``torch.utils.flop_counter.FlopCounterMode`` (which counts **FLOPs: 2 per multiply-accumulate**, so
MACs = FLOPs / 2; elementwise operations are not counted), latency over ``runs`` timed forward passes
after ``warmup`` untimed ones with the device synchronised around each pass, FPS and peak memory.
Models have random weights: speed does not depend on the values.
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import torch

from .devices import check_device
from .errors import ZodSamError
from .model_zoo.loading import load_zoo_model
from .records import environment
from .taxonomy import training_preset

FLOPS_NOTE = "FlopCounterMode FLOPs (1 multiply-accumulate = 2 FLOPs; MACs = FLOPs / 2), per frame, forward pass"
DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}


class BenchmarkError(ZodSamError, ValueError):
    """A benchmark that cannot run as asked (no such device, bad counts)."""


def _device(name: str) -> torch.device:
    """The device ``name`` (:func:`..devices.check_device`: the machine has it), cpu or cuda only."""
    device = torch.device(check_device(name))
    if device.type not in ("cpu", "cuda"):
        raise BenchmarkError(f"--device is {name!r}: only cpu and cuda are benchmarked")
    return device


def _synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _peak_memory(device: torch.device) -> tuple[float, str]:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20, "torch.cuda.max_memory_allocated during the timed runs"
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "peak resident set size of the process (ru_maxrss)"


def benchmark_model(
    name: str,
    *,
    mode: str = "fusion",
    device: str = "cpu",
    dtype: str = "fp32",
    batch_size: int = 1,
    input_size: int = 384,
    warmup: int = 10,
    runs: int = 100,
    options: Mapping | None = None,
) -> dict:
    """Measure the model-zoo entry point ``name`` (see the module docstring).

    Args:
        name: entry point, e.g. "clft_hybrid", "deeplabv3plus", "ensemble", "clft_tiny".
        mode: "rgb", "lidar" or "fusion".
        device: "cpu", "cuda" or "cuda:N".
        dtype: "fp32", or "bf16" (autocast).
        batch_size: frames per forward pass (latency is per pass; FPS = frames per second).
        input_size: square input side in pixels.
        warmup, runs: untimed and timed forward passes.
        options: more keyword arguments of the entry point (e.g. ``architecture="clft_tiny"`` for the ensemble).

    Returns:
        A JSON-ready dict: model, networks, params, FLOPs/MACs per frame, latency statistics (ms),
        FPS, peak memory and the environment.
    """
    from .model_zoo.cards import count_flops
    from .model_zoo.hub import ENTRIES
    from .model_zoo.variants import count_parameters

    if dtype not in DTYPES:
        raise BenchmarkError(f"unknown dtype {dtype!r}; known: {', '.join(DTYPES)}")
    if warmup < 0 or runs < 1 or batch_size < 1:
        raise BenchmarkError(f"need warmup >= 0, runs >= 1 and batch_size >= 1, got {warmup}, {runs}, {batch_size}")
    where = _device(device)
    entry = ENTRIES.get(name)
    preset = training_preset(entry.preset if entry is not None and entry.preset else "zod-baseline")
    zoo = load_zoo_model(name, preset=preset, image_size=input_size, mode=mode, options=options)
    model = zoo.model.eval().to(where)
    networks = len(model.members()) if hasattr(model, "members") else 1
    params = count_parameters(model)
    inputs = {m: torch.randn(batch_size, 3, input_size, input_size, device=where) for m in zoo.modalities}
    flops = count_flops(model, {m: x[:1] for m, x in inputs.items()})  # fp32, one frame
    times = []
    with torch.inference_mode(), torch.autocast(where.type, dtype=DTYPES[dtype], enabled=dtype != "fp32"):
        for _ in range(warmup):
            model(**inputs)
        _synchronize(where)
        if where.type == "cuda":
            torch.cuda.reset_peak_memory_stats(where)
        for _ in range(runs):
            _synchronize(where)
            start = time.perf_counter()
            model(**inputs)
            _synchronize(where)
            times.append(time.perf_counter() - start)
    memory, memory_kind = _peak_memory(where)
    device_name = torch.cuda.get_device_name(where) if where.type == "cuda" else "cpu"
    latencies = sorted(1000 * t for t in times)
    return {
        "model": name,
        "mode": mode,
        "networks": networks,
        "device": str(where),
        "device_name": device_name,
        "dtype": dtype,
        "batch_size": batch_size,
        "input_size": input_size,
        "params": params,
        "flops_per_frame": flops,
        "macs_per_frame": flops // 2,
        "flops_note": FLOPS_NOTE,
        "warmup": warmup,
        "runs": runs,
        "latency_ms": {
            "median": statistics.median(latencies),
            "mean": statistics.fmean(latencies),
            "p90": latencies[min(len(latencies) - 1, int(0.9 * len(latencies)))],
            "min": latencies[0],
            "std": statistics.pstdev(latencies),
        },
        "fps": batch_size * runs / sum(times),
        "peak_memory_mib": round(memory, 1),
        "peak_memory_kind": memory_kind,
        "environment": environment(device_name if where.type == "cuda" else "cpu"),
    }


def format_efficiency_table(results: Sequence[dict]) -> str:
    """Markdown in the layout of the paper's Table VII: one row per measured model."""
    header = ["model", "mode", "networks", "params (M)", "GFLOPs", "GMACs", "latency ms (median)", "FPS",
              "peak memory (MiB)", "device", "dtype", "batch"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r in results:
        row = [r["model"], r["mode"], str(r["networks"]), f"{r['params'] / 1e6:.2f}", f"{r['flops_per_frame'] / 1e9:.2f}",
               f"{r['macs_per_frame'] / 1e9:.2f}", f"{r['latency_ms']['median']:.1f}", f"{r['fps']:.1f}",
               f"{r['peak_memory_mib']:.0f}", r["device_name"], r["dtype"], str(r["batch_size"])]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + f"\n\nFLOPs: {FLOPS_NOTE}; input {results[0]['input_size']}x{results[0]['input_size']}."


def write_benchmark(result: dict, path: str | os.PathLike) -> Path:
    """Write one benchmark result as JSON; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")
    return path
