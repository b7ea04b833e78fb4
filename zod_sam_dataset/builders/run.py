"""The build flow every dataset shares: checks before work, the output folder, resume, batches, publish.

:func:`run_build` plans the frames (through the dataset's :class:`.recipe.DatasetRecipe`), runs (or
resumes) the batches in ``num_proc`` processes and assembles the Hub folder (:func:`.folder.assemble`);
with ``shard=(i, n)`` it builds only shard ``i`` of ``n`` into its own folder (``merge_shards`` of
:mod:`.build` assembles them into a dataset identical to a single-process build).

The output folder's lock (:mod:`.lock`) is held throughout and only what zod-sam wrote is replaced
(:mod:`.output`). Resume and rerun decide by the plan's identity (:class:`.work.BuildPlan`): config
without run-time fields, predictor weights by sha256, frame list, the inputs read outside the frames,
and on resume the input files of the frames built so far. Everything a user can get wrong is checked
before work starts: frame ids against the tree, the device against the machine, the checkpoint's
expected sha256. This module knows no dataset.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path

from ..atomic import write_atomic
from ..config import MODEL_BACKENDS, ConfigError, GeometryConfig, runtime_dict, warn_if_costly
from ..devices import check_device
from ..geometry_names import geometry_kind, geometry_names
from .cache import SHA256_CACHE_NAME, cache_root
from .folder import REPORT_NAME, assemble, collect_records
from .lock import folder_lock
from .manifest import MANIFEST_NAME, cached_sha256, compare_files, dump_json
from .output import FolderState, claim_output, discard_build, publish
from .recipe import DatasetRecipe
from .work import (
    DEFAULT_BATCH_FRAMES,
    PLAN_NAME,
    RUNTIME_NAME,
    WORK_DIR,
    BatchContext,
    BuildError,
    BuildPlan,
    BuildWorkers,
    done_batches,
    make_plan,
    read_batch_records,
    run_batches,
)


def predictor_weights(config) -> dict[str, str]:
    """The weights the predictor of the build ``config`` (any dataset's) reads, by role -> sha256 of
    their content (the checkpoint of a model backend: ``sam``, ``hq_sam``, ``sam2``).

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


def _runtime_settings(config, num_proc: int, shard: tuple[int, int] | None) -> tuple[str, dict]:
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


def read_plan(work: Path) -> BuildPlan | None:
    try:
        return BuildPlan.from_file(work / PLAN_NAME)
    except BuildError:
        return None


def _changed_inputs(root: Path, work: Path) -> list[str]:
    """Problems of the input files of the committed batches of ``work`` against ``root``."""
    expected: dict[str, str] = {}
    for stem in sorted(done_batches(work)):
        for record in read_batch_records(work, stem):
            expected.update(record.get("inputs", {}))
    return compare_files(root, expected, "input")


def prepare_output(out: Path, plan: BuildPlan, state: FolderState, root: Path, *, resume: bool, overwrite: bool) -> BuildPlan | None:
    """Check ``out`` (as :func:`.output.claim_output` left it) against ``plan``; returns the plan to run,
    or None when ``out`` already holds this build (with ``resume``).

    A finished dataset is replaced only with ``overwrite`` (at the end, by a swap: it stays intact until
    the new one is complete), whatever the work folder holds. An unfinished build is continued with
    ``resume`` when its identity and its inputs so far match (an unfinished overwrite of a dataset needs
    ``overwrite`` too), and replaced with ``overwrite``; otherwise refused.
    """
    work = out / WORK_DIR
    existing = read_plan(work) if state.work else None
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


def check_something_built(out: Path, plan: BuildPlan, work_dirs: Sequence[Path]) -> None:
    """Refuse to replace ``out``'s finished dataset by one of no frames (the reasons are in the batch records)."""
    if not (out / MANIFEST_NAME).is_file():
        return  # assemble writes the report of reasons in place and raises
    records = [r for _, _, batch in collect_records(plan, work_dirs) for r in batch]
    if not any(r["status"] == "built" for r in records):
        first = records[0]
        raise BuildError(
            f"none of the {len(plan.frame_ids)} frames could be built (first: {first['frame_id']}: {first['reason']}); {out} keeps its dataset"
        )


@dataclass(frozen=True)
class RunOptions:
    """How to run a planned build: ``resume``, ``overwrite``, ``shard`` and ``progress`` of :func:`run_build`."""

    resume: bool
    overwrite: bool
    shard: tuple[int, int] | None
    progress: Callable[[int], Callable[[int], None]]


def real_geometry_names(geometries: Sequence[str], geometry: GeometryConfig) -> tuple[str, ...]:
    """The requested geometry names as the configs they name are called: ``frames-<its size>``
    (:func:`..geometry_names.geometry_kind`: a default name stands for its kind), duplicates dropped.
    Raises ConfigError when both sizes are equal (both configs would get one name)."""
    if geometry.output_short_side == geometry.square_size:
        raise ConfigError(
            f"geometry.output_short_side and geometry.square_size are both {geometry.square_size}: the two configs would both be "
            f"called frames-{geometry.square_size}; choose different sizes"
        )
    names = geometry_names(geometry)
    return tuple(dict.fromkeys(names[geometry_kind(g, geometry)] for g in geometries))


def run_build(
    recipe: DatasetRecipe,
    out: str | Path,
    config,
    *,
    root: str | Path,
    frames: object = None,
    geometries: Sequence[str],
    synthetic: bool = False,
    num_proc: int = 1,
    shard: tuple[int, int] | None = None,
    resume: bool = False,
    overwrite: bool = False,
    batch_frames: int = DEFAULT_BATCH_FRAMES,
    progress: Callable[[int], Callable[[int], None]] = lambda total: (lambda frames: None),
    workers: BuildWorkers | None = None,
) -> dict | None:
    """Build ``recipe``'s dataset from the source tree ``root`` into ``out``; returns the build report
    (None for a shard build). The one build flow of every dataset.

    ``out`` is locked for the whole build (:mod:`.lock`) and must be empty or hold only what zod-sam
    writes (:mod:`.output`); a finished dataset there is replaced only at the end, by a folder swap.

    Args:
        config: the recipe's build config (:attr:`.recipe.DatasetRecipe.config_class`).
        frames: the frame selection the recipe's ``select_frames`` takes (ZOD: ``"curated"``, ids or
            None for every frame of the tree; Iseauto: ids or None).
        geometries: configs to write, by real or default name (:func:`real_geometry_names`).
        synthetic: the tree is the embedded synthetic default (recorded in the card and license); a tree
            written by ``zod-sam synth`` is recognised by its marker (:mod:`..sources.synthetic.marker`).
        num_proc: worker processes, each with its own predictor.
        shard: ``(index, count)``: build only that slice of the frame batches, for ``merge_shards``.
        resume: continue an interrupted build of the same plan.
        overwrite: replace the dataset or unfinished build ``out`` holds.
        batch_frames: frames per committed batch (:data:`.work.DEFAULT_BATCH_FRAMES`).
        progress: ``progress(total_frames)`` returns the per-batch callback ``update(frames_done)``.
        workers: :class:`.work.BuildWorkers` the caller has already entered (the CLI starts them before
            importing this module); None starts ``num_proc`` workers here.

    Raises:
        ConfigError: ``geometry.output_short_side`` equal to ``geometry.square_size`` (one name for both).
        GeometryError: a geometry name that is neither a real nor a default one.
        BuildError: a config of another dataset, bad or locked output folder, incompatible plan,
            frames not in the tree, bad shard spec.
        DeviceError: a ``predictor.device`` the machine lacks.
        the recipe's source errors (SourceError, IseautoSourceError), FrameListError for a malformed
        frame id, CheckpointNotFoundError, CheckpointError: a missing SAM checkpoint or one of another sha256.
    """
    out, root = Path(out), Path(root)
    if not isinstance(config, recipe.config_class):
        raise BuildError(f"{type(config).__name__} is not a {recipe.title} build config ({recipe.config_class.__name__}); nothing was built")
    geometries = real_geometry_names(geometries, config.geometry)
    weights, worker_runtime, runtime_record = prepare_run(config, num_proc, shard)
    started_here = BuildWorkers(num_proc, uses_torch=config.predictor.backend in MODEL_BACKENDS) if workers is None else None
    with started_here or nullcontext(workers) as workers:  # workers come up while we plan
        selected = recipe.select_frames(root, config, frames, synthetic, workers)  # refused frames: nothing written
        if not selected.frame_ids:
            raise BuildError("no frames to build (empty frame list or tree)")
        plan = make_plan(
            config, selected.frame_ids, geometries, split_mode=selected.split_mode, synthetic=selected.synthetic,
            batch_frames=batch_frames, inputs=selected.inputs, weights=weights,
        )
        options = RunOptions(resume, overwrite, shard, progress)
        with folder_lock(out, action="build"):
            return build_in_folder(recipe, out, plan, claim_output(out), root, workers, (worker_runtime, runtime_record), options)


def build_in_folder(
    recipe: DatasetRecipe, out: Path, plan: BuildPlan, state: FolderState, root: Path, workers: BuildWorkers, runtime: tuple[str, dict], options: RunOptions
) -> dict | None:
    """Run ``plan`` of ``recipe``'s dataset into ``out`` (locked, as :func:`.output.claim_output` found it
    ``state``). Returns the build report (None for a shard build).

    ``runtime``: (the workers' run-time JSON, the manifest's run-time record) of :func:`prepare_run`.
    """
    plan = prepare_output(out, plan, state, root, resume=options.resume, overwrite=options.overwrite)
    if plan is None:
        return json.loads((out / REPORT_NAME).read_text(encoding="utf-8"))
    worker_runtime, runtime_record = runtime
    work = out / WORK_DIR
    write_atomic(work / RUNTIME_NAME, dump_json(runtime_record))
    batches = plan.shard_batches(*options.shard) if options.shard else plan.batches()
    context = BatchContext(str(work / PLAN_NAME), str(root), str(work), recipe.rows_schema(), worker_runtime, recipe.worker)
    run_batches(workers, context, batches, on_progress=options.progress(sum(map(len, batches))))
    if options.shard is not None:
        return None
    check_something_built(out, plan, [work])
    return publish(out, lambda folder: assemble(recipe, folder, plan, [work], plan.inputs, map_tasks=workers.map, runtime=[runtime_record]), [work])
