"""The ``zod-sam train``, ``bundle`` and ``weights add`` commands (options and handlers).

Importing this module is light (argparse only): the parser is built for ``--help`` without torch;
each handler imports the heavy modules when it runs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..argtypes import DeprecatedAlias, geometry_arg, non_negative_int, positive_int

#: Command-line flag -> TrainConfig field, for the flags that set a config field when given.
_FIELD_FLAGS = {
    "model": "model", "geometry": "geometry", "target": "target", "preset": "preset", "mode": "mode",
    "schedule": "schedule", "epochs": "epochs", "lr": "lr", "batch_size": "batch_size", "init": "init",
    "seed": "seed", "patience": "patience", "keep_best": "keep_best", "pretrained_backbone": "pretrained_backbone",
}


def add_commands(commands: argparse._SubParsersAction) -> None:
    """Add ``train``, ``bundle`` and ``weights`` to the ``zod-sam`` subcommands ``commands``."""
    train = commands.add_parser("train", help="train a model-zoo architecture on a built dataset folder (torchrun: DDP)")
    add_train_options(train)
    train.set_defaults(handler=cmd_train)
    bundle = commands.add_parser("bundle", help="pack vehicle, sign and human specialist checkpoints into an ensemble bundle")
    _add_bundle_options(bundle)
    bundle.set_defaults(handler=cmd_bundle)
    _add_weights_options(commands.add_parser("weights", help="the user weights registry"))


def add_train_options(parser: argparse.ArgumentParser) -> None:
    """The options of ``zod-sam train`` (flags override the fields of ``--recipe``)."""
    parser.add_argument("--model", help="architecture: clft_base, clft_hybrid (default), clft_large, clft_tiny, deeplabv3plus")
    parser.add_argument("--dataset", required=True, help="built dataset folder (zod-sam build ... OUT)")
    parser.add_argument("--geometry", type=geometry_arg, help="geometry to train on, frames-<size> (default frames-384; frames-384 / frames-768 read the folder's square / short-side config, whatever its size)")
    parser.add_argument("--config", dest="geometry", type=geometry_arg, default=argparse.SUPPRESS, help=argparse.SUPPRESS,
                        action=DeprecatedAlias)
    parser.add_argument("--target", choices=("camera_label", "sam_label", "lidar_label", "refined_label", "manual_label"),
                        help="label column (default camera_label; Iseauto-SAM: refined_label or manual_label)")
    parser.add_argument("--preset", help="training preset: zod-baseline (default), zod-vehicle, zod-sign, zod-human, ...")
    parser.add_argument("--mode", choices=("rgb", "lidar", "fusion"), help="input modalities (default fusion)")
    parser.add_argument("--schedule", choices=("step", "exponential"), help="lr schedule (default step: 2e-4, x0.1 every 50 epochs)")
    parser.add_argument("--epochs", type=positive_int, help="epochs (default 100; the reference recipes set the authors')")
    parser.add_argument("--lr", type=float, help="initial learning rate (default: the schedule's; 1e-5 with --init)")
    parser.add_argument("--batch-size", type=positive_int, help="global batch size (default 8)")
    parser.add_argument("--init", help="start from this checkpoint (.safetensors): transfer learning")
    parser.add_argument("--seed", type=non_negative_int, help="random seed (default 0)")
    parser.add_argument("--patience", type=positive_int, help="early stopping: epochs without a better validation mIoU (default 200)")
    parser.add_argument("--keep-best", type=positive_int, help="checkpoints kept, best validation mIoU first (default 3)")
    parser.add_argument("--pretrained-backbone", action=argparse.BooleanOptionalAction, default=None,
                        help="ImageNet-initialised encoder (timm / torchvision weights: downloaded, or from their cache); "
                        "default off, on in the reference recipes")
    parser.add_argument("--recipe", help="a built-in recipe (paper, reference:clft-zod, "
                        "reference:deeplab-zod, reference:clft-iseauto; docs/method.md section 9.5) or a YAML/JSON "
                        "TrainConfig file (any field, e.g. model_options, augment)")
    parser.add_argument("--device", help="cpu, cuda, cuda:1 ... (default: CUDA when available)")
    parser.add_argument("--num-workers", type=non_negative_int, default=2, help="data-loader processes (default 2)")
    parser.add_argument("--output", help="run folder (default runs/MODEL-PRESET-MODE-seedS)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --output after its last epoch")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def train_config_from_args(args: argparse.Namespace):
    """The :class:`TrainConfig` of ``--recipe`` (a built-in recipe's name, a file, or the defaults) with
    the given flags applied."""
    from ..config import load_config, parse_config
    from .config import TrainConfig

    from .recipes import is_recipe_name, recipe_fields

    if args.recipe and is_recipe_name(args.recipe):
        data = recipe_fields(args.recipe)
    else:
        data = load_config(args.recipe, TrainConfig).model_dump(mode="json") if args.recipe else {}
    data.update({field: getattr(args, flag) for flag, field in _FIELD_FLAGS.items() if getattr(args, flag) is not None})
    if data.get("init"):
        data["init"] = str(Path(data["init"]).resolve())
    return parse_config(TrainConfig, data, origin="command line")


def cmd_train(args: argparse.Namespace) -> int:
    config = train_config_from_args(args)
    from .loop import World, train

    output = args.output or f"runs/{config.model}-{config.preset}-{config.mode}-seed{config.seed}"
    summary = train(config, args.dataset, output, resume=args.resume, device=args.device,
                    num_workers=args.num_workers, progress=not args.no_progress)
    if not World.from_environment().writes:
        return 0  # under torchrun, rank 0 alone reports (as it alone writes the run folder)
    best = summary["best"]
    print(f"trained {summary['epochs']} epochs into {output} (stopped: {summary['stopped']}); "
          f"best validation mIoU {best['miou']:.4f} at epoch {best['epoch']}: {best['checkpoint']}")
    return 0


def _add_bundle_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("vehicle", help="zod-vehicle specialist checkpoint (.safetensors with its .json)")
    parser.add_argument("sign", help="zod-sign specialist checkpoint")
    parser.add_argument("human", help="zod-human specialist checkpoint")
    parser.add_argument("--output", required=True, help="bundle file to write (.safetensors)")


def cmd_bundle(args: argparse.Namespace) -> int:
    from .bundle import bundle_specialists

    path = bundle_specialists(args.vehicle, args.sign, args.human, args.output)
    print(f"wrote the specialist ensemble bundle {path} (load it with the hub 'ensemble' entry, weights={str(path)!r})")
    return 0


def _add_weights_options(parser: argparse.ArgumentParser) -> None:
    actions = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    add = actions.add_parser("add", help="register a trained checkpoint so that torch.hub.load(..., weights=NAME) loads it")
    add.add_argument("checkpoint", help="checkpoint .safetensors written by zod-sam train (its .json beside it)")
    add.add_argument("--name", required=True, help="weights name, unique across the registry")
    add.add_argument("--record", help="evaluation record JSON (zod-sam eval) whose metrics go into the entry's meta")
    add.add_argument("--hf-repo", help="the file lives on the Hugging Face Hub in this repo (else: the local file)")
    add.add_argument("--hf-filename", help="its path in the Hub repo (default: the checkpoint's file name)")
    add.add_argument("--revision", help="Hub revision (a commit hash) the entry is pinned to; required with --hf-repo")
    add.add_argument("--license", default="unknown", help="licence of the weights (default unknown)")
    add.add_argument("--registry", help="registry file to add to (default: the user registry)")
    add.set_defaults(handler=cmd_weights_add)


def cmd_weights_add(args: argparse.Namespace) -> int:
    from .registry import add_weights

    group, weights, registry = add_weights(
        args.checkpoint, args.name, record=args.record, hf_repo=args.hf_repo, hf_filename=args.hf_filename,
        revision=args.revision, license=args.license, registry=args.registry,
    )
    print(f"registered weights {weights.name!r} for {group} in {registry}: torch.hub.load(..., {group!r}, weights={weights.name!r})")
    return 0
