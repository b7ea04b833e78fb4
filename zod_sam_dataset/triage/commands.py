"""The ``zod-sam triage`` command (options and handler; docs/format.md, "Triage").

``zod-sam triage OUT --output REVIEW/`` scores a built ZOD-SAM folder; ``zod-sam triage --calibrate TREE
--output triage.yaml`` refits the weights on a tree with exact truth. Importing this module is light
(argparse only); the handler imports the rest when it runs.
"""

from __future__ import annotations

import argparse
import json

from ..argtypes import geometry_arg, image_size, positive_int, unit_interval
from ..config import BACKENDS
from ..errors import UsageError

SPLITS = ("train", "validation", "test")


def add_commands(commands: argparse._SubParsersAction) -> None:
    """Add ``triage`` to the ``zod-sam`` subcommands ``commands``."""
    triage = commands.add_parser("triage", help="score every mask and frame of a ZOD-SAM build for review (or --calibrate the weights)")
    _add_triage_options(triage)
    triage.set_defaults(handler=cmd_triage)


def _add_triage_options(parser: argparse.ArgumentParser) -> None:
    """The options of ``zod-sam triage``."""
    parser.add_argument("out", nargs="?", help="built ZOD-SAM dataset folder (zod-sam build zod OUT); not with --calibrate")
    parser.add_argument("--output", required=True, help="review folder to write (review.json, accept.txt, reject.txt, index.html); "
                        "with --calibrate: the triage config file to write (.yaml)")
    parser.add_argument("--geometry", type=geometry_arg, default="frames-768", help="geometry whose rows are read, frames-<size> (default frames-768; frames-384 / frames-768 read the folder's square / short-side config, whatever its size)")
    parser.add_argument("--split", action="append", choices=SPLITS, help="only this split (repeatable; default all)")
    parser.add_argument("--config", help="YAML/JSON TriageConfig file (weights, frame pooling, thresholds); default: the built-in one")
    decision = parser.add_mutually_exclusive_group()
    decision.add_argument("--threshold", type=unit_interval, help="accept frames with quality >= this (default: the config's, 0.5)")
    decision.add_argument("--keep", type=positive_int, help="accept the N best frames instead")
    parser.add_argument("--recompute-signals", action="store_true",
                        help="triage a dataset built before the signals with those recomputable from its rows (approximate)")
    parser.add_argument("--camera-size", type=image_size, default=None, help="WxH of the original camera image the boxes are in (default 3848x2168, ZOD)")
    parser.add_argument("--calibrate", metavar="TRUTH_TREE", help="refit the weights on this ZOD tree with exact truth (truth/) and write them to --output")
    parser.add_argument("--build-config", help="with --calibrate: the YAML/JSON ZodBuildConfig whose predictor is calibrated (default: the "
                        "embedded default's, GrabCut)")
    parser.add_argument("--predictor", choices=BACKENDS, help="with --calibrate: the predictor backend (overrides --build-config's; "
                        "a SAM-family backend takes its checkpoint from --build-config)")


def _triage_config(args: argparse.Namespace):
    from ..config import load_config
    from .config import TriageConfig

    return load_config(args.config, TriageConfig) if args.config else TriageConfig()


def cmd_triage(args: argparse.Namespace) -> int:
    if args.calibrate:
        if args.out:
            raise UsageError("--calibrate TRUTH_TREE takes no dataset folder: give one or the other")
        return _calibrate(args)
    if not args.out:
        raise UsageError("name the built dataset folder to triage (zod-sam triage OUT --output REVIEW), or --calibrate TRUTH_TREE")
    if args.build_config or args.predictor:
        raise UsageError("--build-config and --predictor apply to --calibrate only (a built folder names its predictor)")
    from .run import ZOD_CAMERA_SIZE, triage_folder

    config = _triage_config(args)
    document = triage_folder(args.out, args.output, config, geometry=args.geometry, splits=args.split, threshold=args.threshold,
                             keep=args.keep, recompute=args.recompute_signals, camera_size=args.camera_size or ZOD_CAMERA_SIZE)
    decision, frames = document["decision"], document["frames"]
    rule = f"the {decision['keep']} best" if decision["keep"] is not None else f"quality >= {decision['threshold']}"
    print(f"triaged {len(frames)} frames of {args.out} ({document['dataset']['predictor']} predictor): {decision['accepted']} accepted "
          f"({rule}), {decision['rejected']} rejected")
    missing = document["missing_signals"]
    fields = [name for name in missing if name != "unprompted"]
    if fields:
        print(f"  recomputed from the rows: {', '.join(fields)} (null where they cannot be)")
    if "unprompted" in missing:
        print("  no unprompted column (annotated boxes that founded no prompt; not recomputable): the frame quality sees the masks alone")
    for frame in frames[:5]:
        print(f"  worst: {frame['frame_id']} {frame['condition']} quality {frame['quality']:.3f}")
    print(f"wrote {args.output}/review.json, accept.txt, reject.txt and index.html (open it in a browser)")
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..config import ZodBuildConfig, load_config, parse_config

    tree = Path(args.calibrate)
    if not tree.is_dir():
        raise UsageError(f"--calibrate {tree} is not a folder")
    base = load_config(args.build_config) if args.build_config else ZodBuildConfig()
    data = base.model_dump(mode="json")
    if args.predictor:
        data["predictor"] = {"backend": args.predictor, "working_long_side": base.predictor.working_long_side}
    elif not args.build_config:
        data["predictor"] = {"backend": "grabcut"}
    build_config = parse_config(ZodBuildConfig, data, origin="command line")
    from ..predictors import make_predictor
    from .calibrate import calibrate, collect, ranking_metrics
    from .run import write_triage_config

    samples = collect(tree, build_config, make_predictor(build_config.predictor))
    backend = build_config.predictor.backend
    config = calibrate(samples, _triage_config(args), backend, f"zod-sam triage --calibrate {tree} ({len(samples)} frames, {backend})")
    write_triage_config(config, args.output)
    print(json.dumps({"backend": backend, "frames": len(samples), "weights": config.weights[backend].model_dump(mode="json"),
                      "frame": config.frame[backend].model_dump(mode="json"), "fit": ranking_metrics(samples, config, backend)["all"]}, indent=1))
    print(f"wrote {args.output} (use it with zod-sam triage OUT --config {args.output})")
    return 0
