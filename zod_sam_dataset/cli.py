"""The ``zod-sam`` command line (docs/format.md, "Command line").

Every command has ``--help``; bad usage or bad input ends with exit code 2 and a one-line message on
stderr, never a traceback. ``verify`` exits 1 when the folder does not match its manifest.
"""

from __future__ import annotations

import argparse
import difflib
import sys
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path

from .argtypes import non_negative_int, positive_int
from .config import BACKENDS, MODEL_BACKENDS, MODEL_SIZES, IseautoBuildConfig, ZodBuildConfig, parse_config, read_config_file
from .errors import ZodSamError
from .geometry_names import GEOMETRIES
from .log import configure_logging
from .splits import read_frame_list
from .training import commands as training_commands
from .triage import commands as triage_commands
from .version import package_version


SHOWN_SKIPS = 10
EXIT_USAGE = 2
EXIT_MISMATCH = 1
#: A bug (an exception that is not a :class:`ZodSamError`): sysexits' EX_SOFTWARE.
EXIT_BUG = 70
BUG_REPORT = "zod-sam: internal error (a bug, not your input): please report it with the traceback above and the command line"


class UsageError(ZodSamError):
    """Bad command-line input; reported as one line with exit code 2."""


def _shard(text: str) -> tuple[int, int]:
    try:
        index, count = (int(v) for v in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected I/N (e.g. 0/4), got {text!r}") from None
    if not 0 <= index < count:
        raise argparse.ArgumentTypeError(f"need 0 <= I < N, got {text!r}")
    return index, count


def _size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH (e.g. 640x360), got {text!r}") from None
    if width < 16 or height < 16:
        raise argparse.ArgumentTypeError(f"image sides must be >= 16, got {text!r}")
    return width, height


class _DeprecatedAlias(argparse.Action):
    """An old spelling of an option (``stats --config`` for ``--geometry``): works, with a warning on stderr."""

    def __call__(self, parser, namespace, values, option_string=None):
        new = f"--{self.dest.replace('_', '-')}"
        print(f"zod-sam: warning: {parser.prog} {option_string} is deprecated, use {new}", file=sys.stderr)
        setattr(namespace, self.dest, values)


def _override(data: dict, section: str | None, field: str, value) -> dict:
    """A copy of config data ``data`` with ``section.field`` (``field`` when ``section`` is None) set to
    ``value``; a section that is not a mapping is kept as it is, for the validation to refuse."""
    if section is None:
        return {**data, field: value}
    part = data.get(section, {})
    return {**data, section: {**part, field: value}} if isinstance(part, dict) else data


def _build_config(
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


def _synth_settings(args: argparse.Namespace) -> dict:
    """What made a ``synth`` tree, for its marker file."""
    return {"kind": args.kind, "frames": args.frames, "seed": args.seed, "image_size": list(args.image_size)}


def cmd_synth_zod(args: argparse.Namespace) -> int:
    from .sources.synthetic.folder import write_tree
    from .sources.synthetic_zod import write_synthetic_zod

    write = lambda folder: write_synthetic_zod(folder, frames=args.frames, seed=args.seed, image_size=args.image_size, progress=True)  # noqa: E731
    ids = write_tree(args.out, write, _synth_settings(args), overwrite=args.overwrite)
    print(f"wrote a synthetic ZOD tree of {len(ids)} frames to {args.out} (exact labels in {Path(args.out) / 'truth'})")
    return 0


def cmd_synth_iseauto(args: argparse.Namespace) -> int:
    from .sources.synthetic.folder import write_tree
    from .sources.synthetic_iseauto import TRUTH_DIR, write_synthetic_iseauto

    write = lambda folder: write_synthetic_iseauto(folder, frames=args.frames, seed=args.seed, image_size=args.image_size)  # noqa: E731
    ids = write_tree(args.out, write, _synth_settings(args), overwrite=args.overwrite)
    print(f"wrote a synthetic Iseauto tree of {len(ids)} frames to {args.out} (exact labels in {Path(args.out) / TRUTH_DIR})")
    return 0


def cmd_build_zod(args: argparse.Namespace) -> int:
    synthetic = args.zod_root is None
    if not synthetic and not Path(args.zod_root).is_dir():
        raise UsageError(f"--zod-root {args.zod_root} is not a folder")
    config = _build_config(args, default_backend="grabcut" if synthetic else "sam")
    if args.frames == "curated" or (args.frames is None and not synthetic):
        frames = "curated"
    elif args.frames in (None, "all"):
        frames = None
    else:
        frames = read_frame_list(args.frames)
    from .builders.work import BuildWorkers  # light: the workers start while the heavy modules below import

    with BuildWorkers(args.num_proc, uses_torch=config.predictor.backend in MODEL_BACKENDS) as workers:
        from .builders.build import build_zod, embedded_zod_root  # heavy: only once the input is checked

        zod_root = embedded_zod_root() if synthetic else Path(args.zod_root)
        report = build_zod(args.out, config, zod_root=zod_root, frames=frames, synthetic=synthetic, **_run_options(args, workers))
    return _finish_build(args, report)


def cmd_build_iseauto(args: argparse.Namespace) -> int:
    synthetic = args.iseauto_root is None
    if not synthetic and not Path(args.iseauto_root).is_dir():
        raise UsageError(f"--iseauto-root {args.iseauto_root} is not a folder")
    config = _build_config(args, "grabcut" if synthetic else "sam", IseautoBuildConfig)
    from .builders.work import BuildWorkers  # light: the workers start while the heavy modules below import

    with BuildWorkers(args.num_proc, uses_torch=config.predictor.backend in MODEL_BACKENDS) as workers:
        from .builders.iseauto_sam import build_iseauto, embedded_iseauto_root, frames_of_argument

        report = build_iseauto(
            args.out,
            config,
            iseauto_root=embedded_iseauto_root() if synthetic else Path(args.iseauto_root),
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
    from .builders.build import merge_shards

    report = merge_shards(args.out, args.shards, overwrite=args.overwrite)
    _print_build_summary(args.out, report)
    return 0


def cmd_verify(args: argparse.Namespace) -> int:
    from .builders.manifest import verify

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
    from .atomic import write_atomic
    from .builders.manifest import dump_json
    from .builders.recipes import dataset_of

    stats = dataset_of(Path(args.out)).stats(Path(args.out), args.geometry)  # the recipe of the manifest's dataset
    print(stats.text)
    target = Path(args.json) if args.json else Path(args.out) / f"table_one.{args.geometry}.json"
    write_atomic(target, dump_json({"config": args.geometry, "label": stats.label, "rows": stats.rows, **stats.extra}))
    print(f"wrote {target}")
    return 0


def cmd_push(args: argparse.Namespace) -> int:
    from .publish import run_push

    options = {k: getattr(args, k) for k in ("revision", "tag", "private", "card", "dry_run")}
    run_push(args.target, args.repo_id, **options)
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from .evaluation.run import evaluate_split
    from .records import format_table, write_record

    options = {k: getattr(args, k) for k in ("config", "split", "target", "preset", "protocol", "predictions", "model",
                                             "weights", "mode", "device", "batch_size", "num_workers", "save_predictions",
                                             "frames_scored", "reference_batch_size")}
    record = evaluate_split(args.dataset, **options, progress=sys.stderr.isatty())
    print(format_table(record))
    print(f"wrote {write_record(record, args.output)}")
    return 0


def cmd_leaderboard(args: argparse.Namespace) -> int:
    from .records import leaderboard, load_records

    table = leaderboard(load_records(args.records))
    print(table)
    if args.output:
        Path(args.output).write_text(table + "\n", encoding="utf-8")
        print(f"wrote {args.output}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from .benchmark import benchmark_model, format_efficiency_table, write_benchmark

    result = benchmark_model(args.model, mode=args.mode, device=args.device, dtype=args.dtype, batch_size=args.batch_size,
                             input_size=args.input_size, warmup=args.warmup, runs=args.runs)
    print(format_efficiency_table([result]))
    if args.output:
        print(f"wrote {write_benchmark(result, args.output)}")
    return 0


class _SuggestingParser(argparse.ArgumentParser):
    """argparse with a "did you mean" (``difflib``) for a mistyped flag, subcommand or choice.

    The message stays argparse's one line and exit code 2. Unrecognized arguments are refused by the
    (sub)parser that met them, which knows their intended flags (argparse would leave them to the top
    parser, which does not): so :meth:`parse_known_args` here never returns extras. Subparsers are of
    this class too (``add_subparsers`` makes its parsers of the parent's class).
    """

    def parse_known_args(self, args=None, namespace=None):
        namespace, extras = super().parse_known_args(args, namespace)
        if extras:
            flags = [f for a in self._actions if a.help != argparse.SUPPRESS for f in a.option_strings]
            typed = [extra.split("=", 1)[0] for extra in extras if extra.startswith("-")]
            guesses = [match[0] for flag in typed if (match := difflib.get_close_matches(flag, flags, n=1))]
            hint = f" (did you mean {' '.join(guesses)}?)" if guesses else ""
            self.error(f"unrecognized arguments: {' '.join(extras)}{hint}")
        return namespace, extras

    def _check_value(self, action, value):  # argparse's choice check (subcommands included), with a guess added
        choices = action.choices
        if choices is None or value in choices:
            return super()._check_value(action, value)
        match = difflib.get_close_matches(str(value), [str(c) for c in choices], n=1)
        guess = f"; did you mean {match[0]!r}?" if match else ""
        raise argparse.ArgumentError(action, f"invalid choice: {value!r}{guess} (choose from {', '.join(map(repr, choices))})")


class _RenamedOption(argparse.Action):
    """An option that was renamed: using it is a usage error naming the new spelling (``help`` is hidden)."""

    def __init__(self, option_strings, dest, *, message: str, **kwargs):
        super().__init__(option_strings, dest, nargs="?", help=argparse.SUPPRESS, **kwargs)
        self.message = message

    def __call__(self, parser, namespace, values, option_string=None):
        parser.error(self.message)


def _add_build_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", help="output dataset folder")
    parser.add_argument("--zod-root", help="ZOD Frames root; omitted: the embedded synthetic tree + grabcut")
    parser.add_argument("--zod-version", choices=("mini", "full"), help="ZOD index: trainval-frames-<mini|full>.json (default: config, full)")
    parser.add_argument(
        "--version",
        action=_RenamedOption,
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
    parser.add_argument("--geometry", choices=(*GEOMETRIES, "all"), default="all", help="configs to write (default all)")
    parser.add_argument("--num-proc", type=positive_int, default=1, help="worker processes, each with its own predictor")
    parser.add_argument("--shard", type=_shard, help="I/N: build only shard I of N (combine with 'zod-sam merge')")
    parser.add_argument("--batch-frames", type=positive_int, help="frames per committed batch (resume unit; default 2)")
    parser.add_argument("--resume", action="store_true", help="continue an interrupted build")
    parser.add_argument("--overwrite", action="store_true", help="replace the output folder's build")


def make_parser() -> argparse.ArgumentParser:
    """The ``zod-sam`` argument parser."""
    parser = _SuggestingParser(prog="zod-sam", description="Build, check and describe the ZOD-SAM datasets.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="log progress to stderr: -v info, -vv debug (default: warnings only)"
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    synth = commands.add_parser("synth", help="write a synthetic raw dataset tree")
    synth_kinds = synth.add_subparsers(dest="kind", required=True, metavar="KIND")
    for kind, help_text, image_size, handler in (
        ("zod", "a devkit-readable ZOD tree plus exact truth labels", (3848, 2168), cmd_synth_zod),
        ("iseauto", "an Iseauto tree in the released layout plus exact truth labels", (480, 320), cmd_synth_iseauto),
    ):
        synth_kind = synth_kinds.add_parser(kind, help=help_text)
        synth_kind.add_argument("out", help="output folder")
        synth_kind.add_argument("--frames", type=positive_int, default=8, help="number of frames (default 8)")
        synth_kind.add_argument("--seed", type=non_negative_int, default=0, help="random seed (default 0)")
        synth_kind.add_argument("--image-size", type=_size, default=image_size, help=f"camera image WxH (default {image_size[0]}x{image_size[1]})")
        synth_kind.add_argument("--overwrite", action="store_true", help="replace a tree zod-sam synth wrote in OUT")
        synth_kind.set_defaults(handler=handler)

    build = commands.add_parser("build", help="build a dataset folder (Parquet + card + manifest)")
    build_kinds = build.add_subparsers(dest="kind", required=True, metavar="KIND")
    build_zod = build_kinds.add_parser("zod", help="ZOD-SAM from a ZOD tree")
    _add_build_options(build_zod)
    build_zod.set_defaults(handler=cmd_build_zod)
    build_iseauto = build_kinds.add_parser("iseauto", help="Iseauto-SAM (manual labels refined by SAM) from an Iseauto tree")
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
    stats.add_argument("--geometry", choices=GEOMETRIES, default="frames-384", help="geometry to measure (default frames-384)")
    stats.add_argument("--config", dest="geometry", choices=GEOMETRIES, default=argparse.SUPPRESS, help=argparse.SUPPRESS, action=_DeprecatedAlias)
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

    evaluate = commands.add_parser("eval", help="score a model or a predictions folder on a built split (a result record)")
    evaluate.add_argument("--dataset", required=True, help="built dataset folder")
    evaluate.add_argument("--geometry", "--config", dest="config", choices=GEOMETRIES, default="frames-384",
                          help="dataset config (geometry) to score (default frames-384)")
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

    train = commands.add_parser("train", help="train a model-zoo architecture on a built dataset folder (torchrun: DDP)")
    training_commands.add_train_options(train)
    train.set_defaults(handler=training_commands.cmd_train)
    bundle = commands.add_parser("bundle", help="pack vehicle, sign and human specialist checkpoints into an ensemble bundle")
    training_commands.add_bundle_options(bundle)
    bundle.set_defaults(handler=training_commands.cmd_bundle)
    training_commands.add_weights_options(commands.add_parser("weights", help="the user weights registry"))
    triage = commands.add_parser("triage", help="score every mask and frame of a ZOD-SAM build for review (or --calibrate the weights)")
    triage_commands.add_triage_options(triage)
    triage.set_defaults(handler=triage_commands.cmd_triage)
    return parser


def _one_line(error: BaseException) -> str:
    """The first line of an error's message (its type name when it has none)."""
    text = str(error)
    return text.splitlines()[0] if text.strip() else type(error).__name__


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``zod-sam``; returns the exit code.

    Exit codes: 0 success; 1 ``verify`` found mismatches; 2 bad usage or bad input (argparse errors and
    every :class:`ZodSamError`, one line on stderr); 70 a bug (any other exception: its traceback and a
    request to report it); 130 interrupted. An ``OSError`` that no library code wrapped (a path the
    user gave that cannot be read or written, a full disk) is reported as one line too, naming the file.
    """
    args = make_parser().parse_args(argv)
    configure_logging(args.verbose)
    try:
        return args.handler(args)
    except ZodSamError as error:
        print(f"zod-sam: error: {_one_line(error)}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as error:
        where = f"{error.filename}: " if error.filename and str(error.filename) not in str(error) else ""
        print(f"zod-sam: error: {where}{_one_line(error)}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        hint = " (continue with --resume)" if args.command in ("build", "train") else ""
        print(f"zod-sam: interrupted{hint}", file=sys.stderr)
        return 130
    except Exception:  # noqa: BLE001 - anything else is a bug: show it in full
        traceback.print_exc()
        print(BUG_REPORT, file=sys.stderr)
        return EXIT_BUG


if __name__ == "__main__":
    sys.exit(main())
