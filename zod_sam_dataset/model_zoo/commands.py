"""The ``zod-sam bench`` command (options and handler): efficiency of a model-zoo model.

Importing this module is light (argparse only); the handler imports torch and the model when it runs.
"""

from __future__ import annotations

import argparse

from ..argtypes import non_negative_int, positive_int


def add_commands(commands: argparse._SubParsersAction) -> None:
    """Add ``bench`` to the ``zod-sam`` subcommands ``commands``."""
    bench = commands.add_parser("bench", help="parameters, FLOPs, latency, FPS and peak memory of a model-zoo model")
    bench.add_argument("--model", required=True, help="model-zoo entry point, e.g. clft_hybrid, deeplabv3plus, ensemble")
    bench.add_argument("--mode", choices=("rgb", "lidar", "fusion"), default="fusion", help="model inputs (default fusion)")
    bench.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N (default cpu)")
    bench.add_argument("--dtype", choices=("fp32", "bf16"), default="fp32", help="fp32, or bf16 autocast (default fp32)")
    bench.add_argument("--batch-size", type=positive_int, default=1, help="batch size (default 1)")
    bench.add_argument("--input-size", type=positive_int, default=384, help="square input side (default 384)")
    bench.add_argument("--warmup", type=non_negative_int, default=10, help="untimed warm-up runs (default 10)")
    bench.add_argument("--runs", type=positive_int, default=100, help="timed runs (default 100)")
    bench.add_argument("--output", help="also write the result as JSON here")
    bench.set_defaults(handler=cmd_bench)


def cmd_bench(args: argparse.Namespace) -> int:
    from ..benchmark import benchmark_model, format_efficiency_table, write_benchmark

    result = benchmark_model(args.model, mode=args.mode, device=args.device, dtype=args.dtype, batch_size=args.batch_size,
                             input_size=args.input_size, warmup=args.warmup, runs=args.runs)
    print(format_efficiency_table([result]))
    if args.output:
        print(f"wrote {write_benchmark(result, args.output)}")
    return 0
