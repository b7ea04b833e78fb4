"""The ``zod-sam eval`` and ``leaderboard`` commands (options and handlers; docs/format.md, "Result records").

Importing this module is light (argparse only): the parser is built for ``--help`` without torch;
each handler imports the heavy modules when it runs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..argtypes import DeprecatedAlias, geometry_arg, non_negative_int, positive_int

#: The ``eval`` options passed on to :func:`~zod_sam_dataset.evaluation.run.evaluate_split` by name.
_EVAL_OPTIONS = ("geometry", "split", "target", "preset", "protocol", "predictions", "model", "weights", "mode", "device",
                 "batch_size", "num_workers", "save_predictions", "frames_scored", "reference_batch_size")


def add_commands(commands: argparse._SubParsersAction) -> None:
    """Add ``eval`` and ``leaderboard`` to the ``zod-sam`` subcommands ``commands``."""
    evaluate = commands.add_parser("eval", help="score a model or a predictions folder on a built split (a result record)")
    evaluate.add_argument("--dataset", required=True, help="built dataset folder")
    evaluate.add_argument("--geometry", type=geometry_arg, default="frames-384", help="geometry to score, frames-<size> (default frames-384; frames-384 / frames-768 read the folder's square / short-side config, whatever its size)")
    evaluate.add_argument("--config", dest="geometry", type=geometry_arg, default=argparse.SUPPRESS, help=argparse.SUPPRESS,
                          action=DeprecatedAlias)
    evaluate.add_argument("--split", default="test", help="split (default test)")
    evaluate.add_argument("--target", choices=("camera_label", "sam_label", "lidar_label", "refined_label", "manual_label"),
                          default="camera_label", help="label column scored against (default camera_label, the paper's "
                          "main tables; Iseauto-SAM: refined_label or manual_label)")
    evaluate.add_argument("--preset", default="zod-baseline", help="training preset mapping dataset ids to classes")
    evaluate.add_argument("--protocol", choices=("clft", "standard"), default="clft", help="scoring protocol (default clft)")
    source = evaluate.add_mutually_exclusive_group(required=True)
    source.add_argument("--predictions", help="folder of <frame_id>.png class-index maps")
    source.add_argument("--model", help="model-zoo entry point, e.g. clft_hybrid, deeplabv3plus, ensemble")
    evaluate.add_argument("--weights", help="registered weights name or weights file (default: random initialisation)")
    evaluate.add_argument("--mode", choices=("rgb", "lidar", "fusion"), help="model inputs (default: the weights', else fusion)")
    evaluate.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N (default cpu)")
    evaluate.add_argument("--batch-size", type=positive_int, default=8, help="frames per forward pass (default 8)")
    evaluate.add_argument("--num-workers", type=non_negative_int, help="DataLoader workers decoding ahead (default 0 on cpu, 4 on cuda)")
    evaluate.add_argument("--save-predictions", help="also write the model's predictions as a predictions folder")
    evaluate.add_argument("--frames-scored", choices=("all", "clft-reference"), default="all",
                          help="all (default): every frame; clft-reference: only the frames the authors' test_clft.py "
                          "scores (per condition, batches of --reference-batch-size, the last incomplete one dropped), "
                          "to compare with the paper's tables; the record names the frames left out")
    evaluate.add_argument("--reference-batch-size", type=positive_int, default=8,
                          help="clft-reference: the authors' config's batch size (default 8, CLFT-Hybrid; CLFT-Base 12, "
                          "CLFT-Large fusion 4)")
    evaluate.add_argument("--output", required=True, help="result record JSON to write")
    evaluate.set_defaults(handler=cmd_eval)

    board = commands.add_parser("leaderboard", help="one table of comparable result records, best mIoU first")
    board.add_argument("records", nargs="+", help="result record JSON files (zod-sam eval --output)")
    board.add_argument("--output", help="also write the Markdown table here")
    board.set_defaults(handler=cmd_leaderboard)


def cmd_eval(args: argparse.Namespace) -> int:
    from ..records import format_table, write_record
    from .run import evaluate_split

    record = evaluate_split(args.dataset, **{k: getattr(args, k) for k in _EVAL_OPTIONS}, progress=sys.stderr.isatty())
    print(format_table(record))
    print(f"wrote {write_record(record, args.output)}")
    return 0


def cmd_leaderboard(args: argparse.Namespace) -> int:
    from ..records import leaderboard, load_records

    table = leaderboard(load_records(args.records))
    print(table)
    if args.output:
        Path(args.output).write_text(table + "\n", encoding="utf-8")
        print(f"wrote {args.output}")
    return 0
