"""The ``zod-sam synth zod`` and ``synth iseauto`` commands (options and handlers).

Importing this module is light (argparse only); each handler imports the tree writers when it runs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ...argtypes import image_size, non_negative_int, positive_int


def add_commands(commands: argparse._SubParsersAction) -> None:
    """Add ``synth`` (kinds ``zod``, ``iseauto``) to the ``zod-sam`` subcommands ``commands``."""
    synth = commands.add_parser("synth", help="write a synthetic raw dataset tree")
    kinds = synth.add_subparsers(dest="kind", required=True, metavar="KIND")
    for kind, help_text, default_size, handler in (
        ("zod", "a devkit-readable ZOD tree plus exact truth labels", (3848, 2168), cmd_synth_zod),
        ("iseauto", "an Iseauto tree in the released layout plus exact truth labels", (480, 320), cmd_synth_iseauto),
    ):
        parser = kinds.add_parser(kind, help=help_text)
        parser.add_argument("out", help="output folder")
        parser.add_argument("--frames", type=positive_int, default=8, help="number of frames (default 8)")
        parser.add_argument("--seed", type=non_negative_int, default=0, help="random seed (default 0)")
        parser.add_argument("--image-size", type=image_size, default=default_size,
                            help=f"camera image WxH (default {default_size[0]}x{default_size[1]})")
        parser.add_argument("--overwrite", action="store_true", help="replace a tree zod-sam synth wrote in OUT")
        parser.set_defaults(handler=handler)


def _settings(args: argparse.Namespace) -> dict:
    """What made a ``synth`` tree, for its marker file."""
    return {"kind": args.kind, "frames": args.frames, "seed": args.seed, "image_size": list(args.image_size)}


def cmd_synth_zod(args: argparse.Namespace) -> int:
    from ..synthetic_zod import write_synthetic_zod
    from .folder import write_tree

    write = lambda folder: write_synthetic_zod(folder, frames=args.frames, seed=args.seed, image_size=args.image_size, progress=True)  # noqa: E731
    ids = write_tree(args.out, write, _settings(args), overwrite=args.overwrite)
    print(f"wrote a synthetic ZOD tree of {len(ids)} frames to {args.out} (exact labels in {Path(args.out) / 'truth'})")
    return 0


def cmd_synth_iseauto(args: argparse.Namespace) -> int:
    from ..synthetic_iseauto import TRUTH_DIR, write_synthetic_iseauto
    from .folder import write_tree

    write = lambda folder: write_synthetic_iseauto(folder, frames=args.frames, seed=args.seed, image_size=args.image_size)  # noqa: E731
    ids = write_tree(args.out, write, _settings(args), overwrite=args.overwrite)
    print(f"wrote a synthetic Iseauto tree of {len(ids)} frames to {args.out} (exact labels in {Path(args.out) / TRUTH_DIR})")
    return 0
