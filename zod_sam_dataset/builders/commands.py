"""The dataset-folder commands: ``zod-sam build zod`` / ``build iseauto``, ``merge``, ``verify``, ``stats``
and ``push`` (options and handlers; docs/format.md, "Command line").

Importing this module is light (argparse and the config models): the parser is built for ``--help``
without torch or ``datasets``; each handler imports the heavy modules when it runs, once its input is
checked.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

from ..argtypes import DeprecatedAlias, RenamedOption, geometry_arg, geometry_arg_or_all, positive_int, shard
from ..config import BACKENDS, MODEL_BACKENDS, MODEL_SIZES, IseautoBuildConfig, ZodBuildConfig, parse_config, read_config_file
from ..errors import UsageError
from ..geometry_names import GEOMETRIES
from ..splits import read_frame_list

#: Skipped frames listed by a build's summary (the rest: in build_report.json).
SHOWN_SKIPS = 10
#: The exit code of ``verify`` when the folder does not match its manifest.
EXIT_MISMATCH = 1


def add_commands(commands: argparse._SubParsersAction) -> None:
    """Add ``build`` (kinds ``zod``, ``iseauto``), ``merge``, ``verify``, ``stats`` and ``push`` to the
    ``zod-sam`` subcommands ``commands``."""
    build = commands.add_parser("build", help="build a dataset folder (Parquet + card + manifest)")
    kinds = build.add_subparsers(dest="kind", required=True, metavar="KIND")
    build_zod = kinds.add_parser("zod", help="ZOD-SAM from a ZOD tree")
    _add_zod_build_options(build_zod)
    build_zod.set_defaults(handler=cmd_build_zod)
    build_iseauto = kinds.add_parser("iseauto", help="Iseauto-SAM (manual labels refined by SAM) from an Iseauto tree")
    _add_iseauto_build_options(build_iseauto)
    build_iseauto.set_defaults(handler=cmd_build_iseauto)

    merge = commands.add_parser("merge", help="combine 'build --shard' folders into one dataset")
    merge.add_argument("out", help="output dataset folder")
    merge.add_argument("shards", nargs="+", help="shard build folders")
    merge.add_argument("--overwrite", action="store_true", help="replace an existing dataset in OUT")
    merge.set_defaults(handler=cmd_merge)

    verify = commands.add_parser("verify", help="re-hash a built folder (and its inputs) against manifest.json")
    verify.add_argument("out", help="built dataset folder")
    verify.add_argument("--zod-root", help="also re-hash the inputs under this ZOD root")
    verify.add_argument("--iseauto-root", dest="zod_root", help="also re-hash the inputs under this Iseauto root (Iseauto-SAM folders)")
    verify.set_defaults(handler=cmd_verify)

    stats = commands.add_parser("stats", help="the paper's Table I (ZOD-SAM) or the manual/refined label shares (Iseauto-SAM) of a built dataset")
    stats.add_argument("out", help="built dataset folder")
    stats.add_argument("--geometry", type=geometry_arg, default="frames-384", help="geometry to measure, frames-<size> (default frames-384; frames-384 / frames-768 read the folder's square / short-side config, whatever its size)")
    stats.add_argument("--config", dest="geometry", type=geometry_arg, default=argparse.SUPPRESS, help=argparse.SUPPRESS, action=DeprecatedAlias)
    stats.add_argument("--json", help="where to write the JSON (default OUT/table_one.<geometry>.json)")
    stats.set_defaults(handler=cmd_stats)

    push = commands.add_parser("push", help="publish a dataset folder or a .safetensors checkpoint to the Hugging Face Hub")
    push.add_argument("target", help="built dataset folder (verified against its manifest) or model checkpoint .safetensors")
    push.add_argument("--repo-id", required=True, help="ORG/NAME of the Hub repository (created if missing)")
    push.add_argument("--revision", help="branch to commit to (default main; created if missing)")
    push.add_argument("--tag", help="tag of the commit (default for a dataset: v + its dataset version)")
    push.add_argument("--private", action="store_true", help="create the repository private")
    push.add_argument("--card", help="model card of a checkpoint (default: <checkpoint stem>.md next to it)")
    push.add_argument("--dry-run", action="store_true", help="print the plan (files, sizes, sha256) and send nothing")
    push.set_defaults(handler=cmd_push)


def _add_zod_build_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", help="output dataset folder")
    parser.add_argument("--zod-root", help="ZOD Frames root; omitted: the embedded synthetic tree + grabcut")
    parser.add_argument("--zod-version", choices=("mini", "full"), help="ZOD index: trainval-frames-<mini|full>.json (default: config, full)")
    parser.add_argument(
        "--version",
        action=RenamedOption,
        message="--version of 'build' is now --zod-version (the ZOD index, mini or full); 'zod-sam --version' prints the package version",
    )
    parser.add_argument(
        "--frames", help="'curated' (the shipped lists and split; default with --zod-root), 'all' (every frame of the tree; "
        "default without), or a file of 6-digit ids, one a line"
    )
    _add_run_options(parser, "ZodBuildConfig", "--zod-root")


def _add_iseauto_build_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", help="output dataset folder")
    parser.add_argument("--iseauto-root", help="Iseauto root (holding labeled/); omitted: the embedded synthetic tree + grabcut")
    parser.add_argument(
        "--frames", help="'published' (the 2,400-frame published list; default with --iseauto-root), 'all' (every frame of "
        "the tree; default without), or a file of labeled/<condition>/camera/<seq>_<n>.png lines"
    )
    parser.add_argument(
        "--split", choices=("published", "sequence-disjoint"), help="published lists (default) or a seeded sequence-disjoint split"
    )
    _add_run_options(parser, "IseautoBuildConfig", "--iseauto-root")


def _add_run_options(parser: argparse.ArgumentParser, config_class: str, root_option: str) -> None:
    """The options every ``build`` kind shares: predictor, config file, geometry, processes, shards, resume."""
    parser.add_argument("--predictor", choices=BACKENDS, help=f"mask predictor (default sam; grabcut without {root_option})")
    parser.add_argument("--sam-checkpoint", help="checkpoint of the sam, hq_sam or sam2 predictor (.pth / .pt)")
    sizes = "; ".join(f"{backend}: {', '.join(names)}" for backend, names in MODEL_SIZES.items())
    parser.add_argument(
        "--sam-model", choices=sorted({n for names in MODEL_SIZES.values() for n in names}), metavar="MODEL",
        help=f"model size of the predictor ({sizes}; default vit_h, for sam2 sam2.1_hiera_large)",
    )
    parser.add_argument("--config", help=f"YAML/JSON {config_class} file")
    parser.add_argument(
        "--geometry", type=geometry_arg_or_all, default="all",
        help="geometries to write: all (default), frames-768 (the short-side one) or frames-384 (the square one); each is named frames-<its size>",
    )
    parser.add_argument("--num-proc", type=positive_int, default=1, help="worker processes, each with its own predictor")
    parser.add_argument("--shard", type=shard, help="I/N: build only shard I of N (combine with 'zod-sam merge')")
    parser.add_argument("--batch-frames", type=positive_int, help="frames per committed batch (resume unit; default 2)")
    parser.add_argument("--resume", action="store_true", help="continue an interrupted build")
    parser.add_argument("--overwrite", action="store_true", help="replace the output folder's build")


def _override(data: dict, section: str | None, field: str, value) -> dict:
    """A copy of config data ``data`` with ``section.field`` (``field`` when ``section`` is None) set to
    ``value``; a section that is not a mapping is kept as it is, for the validation to refuse."""
    if section is None:
        return {**data, field: value}
    part = data.get(section, {})
    return {**data, section: {**part, field: value}} if isinstance(part, dict) else data


def build_config(
    args: argparse.Namespace, default_backend: str, cls: type[ZodBuildConfig | IseautoBuildConfig] = ZodBuildConfig
) -> ZodBuildConfig | IseautoBuildConfig:
    """The config file's data (or the defaults) with the command-line flags applied, then validated once as ``cls``.

    The flags apply before validation, so the file's ``predictor`` section is validated as the backend
    that ``--predictor`` chooses (the flag overrides the file's ``backend``; a field that backend lacks
    is refused by name); without the flag, the file's ``backend``, else ``default_backend``. An error
    names the file and the flags applied to it.
    """
    data = read_config_file(args.config) if args.config else {}
    predictor = data.get("predictor", {})
    backend = args.predictor or (predictor.get("backend", default_backend) if isinstance(predictor, dict) else default_backend)
    data = _override(data, "predictor", "backend", backend)
    flags = []
    for option, section, field, value in (
        ("--predictor", "predictor", "backend", args.predictor),
        ("--sam-checkpoint", "predictor", "sam_checkpoint", args.sam_checkpoint),
        ("--sam-model", "predictor", "sam_model", args.sam_model),
        ("--zod-version", "source", "version", getattr(args, "zod_version", None)),
        ("--split", None, "split", getattr(args, "split", None)),
    ):
        if not value:
            continue
        if section == "predictor" and field != "backend" and backend not in MODEL_BACKENDS:
            raise UsageError(f"{option} applies to --predictor {', '.join(MODEL_BACKENDS)} only (the predictor is {backend})")
        data = _override(data, section, field, str(Path(value).resolve()) if field == "sam_checkpoint" else value)
        flags.append(f"{option} {value}")
    origin = (f"{args.config} with {' '.join(flags)}" if flags else str(args.config)) if args.config else "command line"
    config = parse_config(cls, data, origin=origin)
    if config.predictor.backend in MODEL_BACKENDS and not config.predictor.sam_checkpoint:
        raise UsageError(f"--predictor {config.predictor.backend} needs --sam-checkpoint PATH (or predictor.sam_checkpoint in --config)")
    return config


def _tqdm_progress(total: int) -> Callable[[int], None]:
    from tqdm import tqdm

    bar = tqdm(total=total, unit="frame", desc="building", dynamic_ncols=True)

    def update(frames: int) -> None:
        bar.update(frames)
        if bar.n >= bar.total:
            bar.close()

    return update


def cmd_build_zod(args: argparse.Namespace) -> int:
    synthetic = args.zod_root is None
    if not synthetic and not Path(args.zod_root).is_dir():
        raise UsageError(f"--zod-root {args.zod_root} is not a folder")
    config = build_config(args, default_backend="grabcut" if synthetic else "sam")
    if args.frames == "curated" or (args.frames is None and not synthetic):
        frames = "curated"
    elif args.frames in (None, "all"):
        frames = None
    else:
        frames = read_frame_list(args.frames)
    from .work import BuildWorkers  # light: the workers start while the heavy modules below import

    with BuildWorkers(args.num_proc, uses_torch=config.predictor.backend in MODEL_BACKENDS) as workers:
        from .build import build_zod  # heavy: only once the input is checked
        from .zod_recipe import ZOD_SAM

        zod_root = ZOD_SAM.embedded_root() if synthetic else Path(args.zod_root)
        report = build_zod(args.out, config, zod_root=zod_root, frames=frames, synthetic=synthetic, **_run_options(args, workers))
    return _finish_build(args, report)


def cmd_build_iseauto(args: argparse.Namespace) -> int:
    synthetic = args.iseauto_root is None
    if not synthetic and not Path(args.iseauto_root).is_dir():
        raise UsageError(f"--iseauto-root {args.iseauto_root} is not a folder")
    config = build_config(args, "grabcut" if synthetic else "sam", IseautoBuildConfig)
    from .work import BuildWorkers  # light: the workers start while the heavy modules below import

    with BuildWorkers(args.num_proc, uses_torch=config.predictor.backend in MODEL_BACKENDS) as workers:
        from .iseauto_sam import ISEAUTO_SAM, build_iseauto, frames_of_argument

        report = build_iseauto(
            args.out,
            config,
            iseauto_root=ISEAUTO_SAM.embedded_root() if synthetic else Path(args.iseauto_root),
            frames=frames_of_argument(args.frames, synthetic),
            synthetic=synthetic,
            **_run_options(args, workers),
        )
    return _finish_build(args, report)


def _run_options(args: argparse.Namespace, workers) -> dict:
    """The run options shared by ``build zod`` and ``build iseauto`` (geometries, processes, shard, resume...)."""
    return {
        "geometries": GEOMETRIES if args.geometry == "all" else (args.geometry,),
        "num_proc": args.num_proc,
        "shard": args.shard,
        "resume": args.resume,
        "overwrite": args.overwrite,
        "progress": _tqdm_progress,
        "workers": workers,
        **({"batch_frames": args.batch_frames} if args.batch_frames else {}),
    }


def _finish_build(args: argparse.Namespace, report: dict | None) -> int:
    if report is None:
        index, count = args.shard
        print(f"shard {index}/{count} built into {args.out}; combine all shards with: zod-sam merge OUT SHARD_DIR...")
    else:
        _print_build_summary(args.out, report)
    return 0


def _print_build_summary(out: str, report: dict) -> None:
    splits = ", ".join(f"{s} {n}" for s, n in report["splits"].items())
    print(f"built {report['built']} of {report['planned']} frames into {out} ({splits}); {len(report['skipped'])} skipped")
    for skip in report["skipped"][:SHOWN_SKIPS]:
        where = f" ({skip['file']})" if skip["file"] else ""
        print(f"  skipped {skip['frame_id']}{where}: {skip['reason']}")
    if len(report["skipped"]) > SHOWN_SKIPS:
        print(f"  ... {len(report['skipped']) - SHOWN_SKIPS} more in {Path(out) / 'build_report.json'}")
    if report.get("notes"):
        print(f"  {len(report['notes'])} built frame(s) with notes (dropped objects or LiDAR points, missing LiDAR, fewer LiDAR sweeps than asked) in {Path(out) / 'build_report.json'}")


def cmd_merge(args: argparse.Namespace) -> int:
    from .build import merge_shards

    report = merge_shards(args.out, args.shards, overwrite=args.overwrite)
    _print_build_summary(args.out, report)
    return 0


def cmd_verify(args: argparse.Namespace) -> int:
    from .manifest import verify

    problems = verify(args.out, args.zod_root)
    for line in problems:
        print(line)
    if problems:
        print(f"{args.out}: {len(problems)} problem(s) against the manifest", file=sys.stderr)
        return EXIT_MISMATCH
    checked = "outputs and inputs" if args.zod_root else "outputs"
    print(f"{args.out}: all {checked} match the manifest")
    return 0


def cmd_stats(args: argparse.Namespace) -> int:
    from ..atomic import write_atomic
    from ..geometry_names import dataset_geometry
    from .manifest import dump_json
    from .recipes import dataset_of

    geometry = dataset_geometry(args.out, args.geometry)  # a default name: the folder's config of its kind
    stats = dataset_of(Path(args.out)).stats(Path(args.out), geometry)  # the recipe of the manifest's dataset
    print(stats.text)
    target = Path(args.json) if args.json else Path(args.out) / f"table_one.{geometry}.json"
    write_atomic(target, dump_json({"geometry": geometry, "label": stats.label, "rows": stats.rows, **stats.extra}))
    print(f"wrote {target}")
    return 0


def cmd_push(args: argparse.Namespace) -> int:
    from ..publish import run_push

    options = {k: getattr(args, k) for k in ("revision", "tag", "private", "card", "dry_run")}
    run_push(args.target, args.repo_id, **options)
    return 0
