"""End-to-end ZOD-SAM builds: output-folder checks, resume, shards, merge, the embedded synthetic default.

``build_zod`` plans the frames, runs (or resumes) the batches in ``num_proc`` processes and assembles the
Hub folder; with ``shard=(i, n)`` it builds only shard ``i`` of ``n`` into its own folder, and
``merge_shards`` assembles shard folders into a dataset identical to a single-process build.

Both hold the output folder's lock (:mod:`.lock`) throughout and only replace what zod-sam wrote
(:mod:`.output`). Resume, rerun and merge decide by the plan's identity (:class:`.work.BuildPlan`):
config without run-time fields, SAM checkpoint by sha256, frame list, the ZOD index, and on resume the
input files of the frames built so far. Everything a user can get wrong is checked before work starts:
frame ids against the tree, the device against the machine, the checkpoint's expected sha256.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path

from ..atomic import write_atomic
from ..config import MODEL_BACKENDS, ZodBuildConfig, runtime_dict, warn_if_costly
from ..devices import check_device
from ..hashing import sha256_file
from ..pipeline import GEOMETRIES
from ..sources.synthetic.marker import synthetic_inputs
from ..splits import check_frame_ids, curated_frame_ids
from .folder import REPORT_NAME, assemble, collect_records
from .lock import folder_lock
from .manifest import MANIFEST_NAME, cached_sha256, compare_files, dump_json
from .output import FolderState, claim_output, discard_build, publish
from .work import (
    DEFAULT_BATCH_FRAMES,
    PLAN_NAME,
    RUNTIME_NAME,
    WORK_DIR,
    BatchContext,
    BatchWorker,
    BuildError,
    BuildPlan,
    BuildWorkers,
    done_batches,
    list_frame_ids,
    make_plan,
    read_batch_records,
    run_batches,
)
from .zod_sam import rows_schema

EMBEDDED_FRAMES = 8
EMBEDDED_SEED = 0
CACHE_ENV = "ZOD_SAM_CACHE"


def cache_root() -> Path:
    """Cache folder: ``$ZOD_SAM_CACHE``, else ``$XDG_CACHE_HOME/zod-sam``, else ``~/.cache/zod-sam``."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "zod-sam"


def embedded_zod_root(frames: int = EMBEDDED_FRAMES, seed: int = EMBEDDED_SEED) -> Path:
    """The embedded default input: a full-size synthetic ZOD tree, written once into the cache.

    ``<cache>/synthetic-zod-v<generator version>-f<frames>-s<seed>``; written to a temporary folder and renamed, so an
    interrupted write is never reused.
    """
    from ..sources.synthetic_zod import tree_name, write_synthetic_zod

    return cached_tree(tree_name(frames, seed), lambda folder: write_synthetic_zod(folder, frames=frames, seed=seed))


def cached_tree(name: str, write: Callable[[Path], object]) -> Path:
    """``<cache>/<name>``, written once by ``write(folder)`` into a temporary folder that is then renamed
    into place, so an interrupted write is never reused (a synthetic input tree)."""
    target = cache_root() / name
    if target.is_dir():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}."))
    try:
        write(tmp)
        os.rename(tmp, target)  # a folder
    except OSError:
        if not target.is_dir():
            raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target


def _index_inputs(zod_root: Path, config: ZodBuildConfig) -> dict[str, str]:
    name = f"trainval-frames-{config.source.version}.json"
    path = zod_root / name
    return {name: sha256_file(path)} if path.is_file() else {}


#: The cache of weights-file digests (:func:`.manifest.cached_sha256`) under :func:`cache_root`.
SHA256_CACHE_NAME = "sha256-cache.json"


def predictor_weights(config: ZodBuildConfig) -> dict[str, str]:
    """The weights the predictor reads, by role -> sha256 of their content (the checkpoint of a model
    backend: ``sam``, ``hq_sam``, ``sam2``).

    First checks that the backend's package is installed. Hashed once per build (and cached by path,
    size and mtime), so shards built with copies of one checkpoint at other paths share a fingerprint.
    Raises BackendNotInstalledError for a missing package, CheckpointNotFoundError for a missing file and
    CheckpointError when the config's ``sam_checkpoint_sha256`` is not the file's.
    """
    predictor = config.predictor
    if predictor.backend not in MODEL_BACKENDS:
        return {}
    from ..predictors.checkpoints import CheckpointError, CheckpointNotFoundError, require_package

    require_package(predictor.backend)
    if predictor.sam_checkpoint is None:
        return {}
    path = Path(predictor.sam_checkpoint)
    if not path.is_file():
        raise CheckpointNotFoundError(f"{predictor.backend} checkpoint {path} does not exist (predictor.sam_checkpoint / --sam-checkpoint)")
    digest = cached_sha256(path, cache_root() / SHA256_CACHE_NAME)
    expected = predictor.sam_checkpoint_sha256
    if expected is not None and expected.lower() != digest:
        raise CheckpointError(f"{predictor.backend} checkpoint {path} has sha256 {digest}, predictor.sam_checkpoint_sha256 expects {expected.lower()}")
    return {"sam_checkpoint": digest}


#: Frame ids not in the tree named in the refusal.
SHOWN_IDS = 5


def plan_frames(
    tree_ids: Sequence[str],
    frames: str | Sequence[str] | None,
    indexed: set[str] | None = None,
    index_name: str = "the index",
    *,
    synthetic_tree: bool = False,
) -> tuple[list[str], str]:
    """Frame ids and split mode: ``"curated"`` -> the shipped lists; a sequence -> those ids; None -> ``tree_ids``.

    Raises FrameListError for an id that is not six ASCII digits, and BuildError, before any work,
    naming the listed ids that are not in the tree's index ``indexed`` (default: ``tree_ids``; the
    devkit's index also holds blacklisted frames, which a list may name). When the curated list (the
    default with ``--zod-root``) is refused on a synthetic tree (``synthetic_tree``) or one of fewer frames
    than the list, the message names the fix: ``--frames all``.
    """
    if frames == "curated":
        ids, mode, origin = curated_frame_ids(), "curated", "the curated list"
    elif frames is None:
        return list(tree_ids), "stratified"
    else:
        ids, mode, origin = check_frame_ids(list(frames), "the frame list"), "stratified", "the frame list"
    missing = sorted(set(ids) - (set(tree_ids) if indexed is None else indexed))
    if missing:
        shown = ", ".join(missing[:SHOWN_IDS]) + (f" and {len(missing) - SHOWN_IDS} more" if len(missing) > SHOWN_IDS else "")
        hint = ""
        if frames == "curated" and (synthetic_tree or len(tree_ids) < len(ids)):
            hint = f" ({'a synthetic' if synthetic_tree else 'a small'} tree of {len(tree_ids)} frames: build them all with --frames all)"
        raise BuildError(f"{len(missing)} frame id(s) of {origin} are not in {index_name} of the tree: {shown}; nothing was built{hint}")
    return ids, mode


def _runtime_settings(config: ZodBuildConfig, num_proc: int, shard: tuple[int, int] | None) -> tuple[str, dict]:
    """(what the workers get, what the manifest records) of this run's settings outside the plan.

    Workers get the config's run-time fields (the checkpoint's path ...) without the expected sha256,
    which :func:`predictor_weights` has checked; the record names the checkpoint file without its folder.
    """
    runtime = runtime_dict(config)
    predictor = dict(runtime.get("predictor", {}))
    if "sam_checkpoint_sha256" in predictor:
        predictor["sam_checkpoint_sha256"] = None
    workers = json.dumps({**runtime, **({"predictor": predictor} if predictor else {})}, sort_keys=True)
    recorded = {k: v for k, v in predictor.items() if k != "sam_checkpoint_sha256"}
    if recorded.get("sam_checkpoint"):
        recorded["sam_checkpoint"] = Path(recorded["sam_checkpoint"]).name
    record = {"predictor": recorded, "num_proc": num_proc, "shard": None if shard is None else f"{shard[0]}/{shard[1]}"}
    return workers, record


def prepare_run(config, num_proc: int, shard: tuple[int, int] | None) -> tuple[dict[str, str], str, dict]:
    """Check a build's run arguments and machine before any work (any dataset's config with a ``predictor``).

    Returns (the predictor weights' sha256 by role, the workers' run-time JSON, the manifest's run-time
    record). Logs one warning for a predictor far costlier than its default (:func:`..config.warn_if_costly`).
    Raises BuildError for a bad shard spec or process count, DeviceError for a device the machine lacks
    (:func:`..devices.check_device`), and the checkpoint
    errors of :func:`predictor_weights`.
    """
    if shard is not None and not (0 <= shard[0] < shard[1]):
        raise BuildError(f"--shard must be I/N with 0 <= I < N, got {shard[0]}/{shard[1]}")
    if num_proc < 1:
        raise BuildError(f"--num-proc must be >= 1, got {num_proc}")
    check_device(getattr(config.predictor, "device", "cpu"), "predictor.device")
    warn_if_costly(config.predictor)
    return (predictor_weights(config), *_runtime_settings(config, num_proc, shard))


def _read_plan(work: Path) -> BuildPlan | None:
    try:
        return BuildPlan.from_file(work / PLAN_NAME)
    except BuildError:
        return None


def _changed_inputs(zod_root: Path, work: Path) -> list[str]:
    """Problems of the input files of the committed batches of ``work`` against ``zod_root``."""
    expected: dict[str, str] = {}
    for stem in sorted(done_batches(work)):
        for record in read_batch_records(work, stem):
            expected.update(record.get("inputs", {}))
    return compare_files(zod_root, expected, "input")


def _prepare_output(out: Path, plan: BuildPlan, state: FolderState, root: Path, *, resume: bool, overwrite: bool) -> BuildPlan | None:
    """Check ``out`` (as :func:`.output.claim_output` left it) against ``plan``; returns the plan to run,
    or None when ``out`` already holds this build (with ``resume``).

    A finished dataset is replaced only with ``overwrite`` (at the end, by a swap: it stays intact until
    the new one is complete), whatever the work folder holds. An unfinished build is continued with
    ``resume`` when its identity and its inputs so far match (an unfinished overwrite of a dataset needs
    ``overwrite`` too), and replaced with ``overwrite``; otherwise refused.
    """
    work = out / WORK_DIR
    existing = _read_plan(work) if state.work else None
    if resume and existing is not None and existing.identity == plan.identity:
        changed = _changed_inputs(root, work)
        if changed:
            raise BuildError(f"{out} holds an unfinished build of other input files ({changed[0]}); pass --overwrite to start over")
        if state.dataset is not None and not overwrite:
            raise BuildError(f"{out} holds a dataset and an unfinished build that would replace it; pass --resume --overwrite to finish replacing it")
        return existing
    if state.dataset is not None and not overwrite:
        if state.dataset.get("identity") != plan.identity:
            raise BuildError(f"{out} holds a dataset of another config, version, frame list or source tree; pass --overwrite to replace it")
        if not resume:
            raise BuildError(f"{out} already holds this build; pass --overwrite to rebuild it")
        changed = compare_files(root, state.dataset.get("inputs", {}), "input")
        if changed:
            raise BuildError(f"{out} holds this build of other input files ({changed[0]}); pass --overwrite to rebuild it")
        return None
    if state.work and not overwrite:
        if existing is None or existing.identity != plan.identity:
            raise BuildError(f"{out} holds an unfinished build of another config, frame list or source tree; pass --overwrite to replace it")
        raise BuildError(f"{out} holds an unfinished build; pass --resume to continue it or --overwrite to start over")
    if state.work:
        discard_build(out, keep_dataset=state.dataset is not None)  # an unfinished build of ours, replaced as asked
    write_atomic(work / PLAN_NAME, plan.to_json())
    return plan


def _check_something_built(out: Path, plan: BuildPlan, work_dirs: Sequence[Path]) -> None:
    """Refuse to replace ``out``'s finished dataset by one of no frames (the reasons are in the batch records)."""
    if not (out / MANIFEST_NAME).is_file():
        return  # folder.assemble writes the report of reasons in place and raises
    records = [r for _, _, batch in collect_records(plan, work_dirs) for r in batch]
    if not any(r["status"] == "built" for r in records):
        first = records[0]
        raise BuildError(
            f"none of the {len(plan.frame_ids)} frames could be built (first: {first['frame_id']}: {first['reason']}); {out} keeps its dataset"
        )


def build_zod(
    out: str | Path,
    config: ZodBuildConfig,
    *,
    zod_root: str | Path,
    frames: str | Sequence[str] | None = None,
    geometries: Sequence[str] = GEOMETRIES,
    synthetic: bool = False,
    num_proc: int = 1,
    shard: tuple[int, int] | None = None,
    resume: bool = False,
    overwrite: bool = False,
    batch_frames: int = DEFAULT_BATCH_FRAMES,
    progress: Callable[[int], Callable[[int], None]] = lambda total: (lambda frames: None),
    workers: BuildWorkers | None = None,
) -> dict | None:
    """Build ZOD-SAM from ``zod_root`` into ``out``; returns the build report (None for a shard build).

    ``out`` is locked for the whole build (:mod:`.lock`) and must be empty or hold only what zod-sam
    writes (:mod:`.output`); a finished dataset there is replaced only at the end, by a folder swap.

    Args:
        frames: ``"curated"``, a list of frame ids, or None for every frame of the tree.
        geometries: configs to write.
        synthetic: the tree is the embedded synthetic default (recorded in the card and license); a tree
            written by ``zod-sam synth`` is recognised by its marker (:mod:`..sources.synthetic.marker`).
        num_proc: worker processes, each with its own predictor.
        shard: ``(index, count)``: build only that slice of the frame batches, for ``merge_shards``.
        resume: continue an interrupted build of the same plan.
        overwrite: replace the dataset or unfinished build ``out`` holds.
        progress: ``progress(total_frames)`` returns the per-batch callback ``update(frames_done)``.
        workers: :class:`.work.BuildWorkers` the caller has already entered (the CLI starts them before
            importing this module); None starts ``num_proc`` workers here.

    Raises:
        BuildError: bad or locked output folder, incompatible plan, frames not in the tree, bad shard
            spec.
        DeviceError: a ``predictor.device`` the machine lacks.
        SourceError: unreadable ZOD index.
        FrameListError: a malformed frame id.
        CheckpointNotFoundError, CheckpointError: a missing SAM checkpoint or one of another sha256.
    """
    out, zod_root = Path(out), Path(zod_root)
    weights, worker_runtime, runtime_record = prepare_run(config, num_proc, shard)
    started_here = BuildWorkers(num_proc, uses_torch=config.predictor.backend in MODEL_BACKENDS) if workers is None else None
    with folder_lock(out, action="build"), started_here or nullcontext(workers) as workers:  # workers come up while we plan
        state = claim_output(out)
        tree_ids, indexed = workers.call(list_frame_ids, str(zod_root), config.source)  # a worker has the devkit loaded
        index_inputs = _index_inputs(zod_root, config)
        marker = {} if synthetic else synthetic_inputs(zod_root, "zod")  # a tree of `zod-sam synth`: carded as synthetic
        synthetic = synthetic or bool(marker)
        frame_ids, split_mode = plan_frames(tree_ids, frames, indexed, next(iter(index_inputs), "the index"), synthetic_tree=synthetic)
        if not frame_ids:
            raise BuildError("no frames to build (empty frame list or tree)")
        plan = make_plan(
            config, frame_ids, geometries, split_mode=split_mode, synthetic=synthetic, batch_frames=batch_frames,
            inputs={**index_inputs, **marker}, weights=weights,
        )
        options = RunOptions(resume, overwrite, shard, progress)
        return build_in_folder(out, plan, state, zod_root, workers, (worker_runtime, runtime_record), BatchWorker, rows_schema(), options)


@dataclass(frozen=True)
class RunOptions:
    """How to run a planned build: ``resume``, ``overwrite``, ``shard`` and ``progress`` of :func:`build_zod`."""

    resume: bool
    overwrite: bool
    shard: tuple[int, int] | None
    progress: Callable[[int], Callable[[int], None]]


def build_in_folder(
    out: Path, plan: BuildPlan, state: FolderState, root: Path, workers: BuildWorkers, runtime: tuple[str, dict], worker: type, schema, options: RunOptions
) -> dict | None:
    """Run ``plan`` into ``out`` (locked, as :func:`.output.claim_output` found it ``state``); the flow of
    every dataset's build. Returns the build report (None for a shard build).

    ``runtime``: (the workers' run-time JSON, the manifest's run-time record) of :func:`prepare_run`;
    ``worker`` and ``schema``: the dataset's batch worker class and Arrow schema (:class:`.work.BatchContext`).
    """
    plan = _prepare_output(out, plan, state, root, resume=options.resume, overwrite=options.overwrite)
    if plan is None:
        return json.loads((out / REPORT_NAME).read_text(encoding="utf-8"))
    worker_runtime, runtime_record = runtime
    work = out / WORK_DIR
    write_atomic(work / RUNTIME_NAME, dump_json(runtime_record))
    batches = plan.shard_batches(*options.shard) if options.shard else plan.batches()
    context = BatchContext(str(work / PLAN_NAME), str(root), str(work), schema, worker_runtime, worker)
    run_batches(workers, context, batches, on_progress=options.progress(sum(map(len, batches))))
    if options.shard is not None:
        return None
    _check_something_built(out, plan, [work])
    write = assemble_of(plan)
    return publish(out, lambda folder: write(folder, plan, [work], plan.inputs, map_tasks=workers.map, runtime=[runtime_record]), [work])


def _runtime_record(work: Path) -> dict:
    try:
        return json.loads((work / RUNTIME_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


def _plan_difference(a: BuildPlan, b: BuildPlan) -> str:
    """What makes two shard plans differ, in words."""
    backends = [json.loads(plan.config).get("predictor", {}).get("backend") for plan in (a, b)]
    if backends[0] != backends[1]:
        return f"predictor backends {backends[0]} vs {backends[1]}"
    if a.weights != b.weights:
        return f"SAM checkpoint sha256 {a.weights.get('sam_checkpoint')} vs {b.weights.get('sam_checkpoint')}"
    if a.config != b.config:
        return f"other configs (fingerprints {a.fingerprint} vs {b.fingerprint})"
    if a.frame_ids != b.frame_ids:
        return f"other frame lists ({len(a.frame_ids)} vs {len(b.frame_ids)} frames)"
    if a.inputs != b.inputs:
        return f"other source trees (index sha256 {sorted(a.inputs.values())} vs {sorted(b.inputs.values())})"
    if a.fingerprint != b.fingerprint:
        return f"another package version (fingerprints {a.fingerprint} vs {b.fingerprint})"
    return "other geometries, split modes or batch sizes"


def merge_shards(out: str | Path, shard_dirs: Sequence[str | Path], *, overwrite: bool = False) -> dict:
    """Assemble the shard folders of one plan into the dataset folder ``out``; returns the report.

    ``out`` and the shard folders are locked while merging; ``out`` must be empty, or hold a zod-sam
    dataset or unfinished build and ``overwrite`` be given (it is replaced only once the merged dataset
    is complete).

    Raises BuildError when the shards belong to different plans (naming the difference: two SAM
    checkpoints' sha256, ...), some batches are missing, or ``out`` is locked, foreign or one of the shards.
    """
    out, shard_dirs = Path(out), [Path(d) for d in shard_dirs]
    for folder in shard_dirs:
        if not (folder / WORK_DIR / PLAN_NAME).is_file():
            raise BuildError(f"{folder} is not a shard build folder (no {WORK_DIR}/{PLAN_NAME})")
        if folder.resolve() == out.resolve():
            raise BuildError(f"{out} is one of the shard folders: merge into another folder")
    with folder_lock(out, *shard_dirs, action="merge"):
        plans = [BuildPlan.from_file(folder / WORK_DIR / PLAN_NAME) for folder in shard_dirs]
        for folder, plan in zip(shard_dirs[1:], plans[1:]):
            if plan != plans[0]:
                raise BuildError(f"shard folders {shard_dirs[0]} and {folder} hold builds of different plans ({_plan_difference(plans[0], plan)}); they cannot merge")
        state = claim_output(out)
        if not state.empty and not overwrite:
            held = "a dataset" if state.dataset is not None else "an unfinished build"
            raise BuildError(f"{out} already holds {held}; pass --overwrite to replace it")
        works = [folder / WORK_DIR for folder in shard_dirs]
        _check_something_built(out, plans[0], works)
        if state.work:
            discard_build(out, keep_dataset=state.dataset is not None)  # an unfinished build of ours, replaced as asked
        runtime = [_runtime_record(work) for work in works]
        write = assemble_of(plans[0])
        return publish(out, lambda folder: write(folder, plans[0], works, plans[0].inputs, runtime=runtime))


def assemble_of(plan: BuildPlan) -> Callable[..., dict]:
    """The folder writer of the plan's dataset: :func:`.folder.assemble`, or Iseauto-SAM's."""
    if plan.dataset == "iseauto-sam":
        from .iseauto_sam import assemble as assemble_iseauto

        return assemble_iseauto
    return assemble
