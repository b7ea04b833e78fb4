"""The build entry points: ``build_zod`` and ``merge_shards`` (``build_iseauto`` is :mod:`.iseauto_sam`'s).

``build_zod`` runs the shared build (:func:`.run.run_build`) with the ZOD-SAM recipe; ``merge_shards``
assembles the shard folders of one plan, of either dataset (:data:`.recipes.RECIPES` by the plan's
``dataset``), into a dataset identical to a single-process build. The shared steps, checks and folder
rules are :mod:`.run`'s; this module also keeps the names the CLI imports from it (``embedded_zod_root``,
``prepare_run``, ``predictor_weights``, ``plan_frames``).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path

from ..config import ZodBuildConfig
from ..geometry_names import GEOMETRIES
from .folder import assemble
from .lock import folder_lock
from .output import claim_output, discard_build, publish
from .recipes import RECIPES
from .run import check_something_built, predictor_weights, prepare_run, run_build
from .work import DEFAULT_BATCH_FRAMES, PLAN_NAME, RUNTIME_NAME, WORK_DIR, BuildError, BuildPlan, BuildWorkers
from .zod_recipe import ZOD_SAM, embedded_zod_root, plan_frames

__all__ = ["build_zod", "embedded_zod_root", "merge_shards", "plan_frames", "predictor_weights", "prepare_run"]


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
    """Build ZOD-SAM from ``zod_root`` into ``out``: :func:`.run.run_build` of :data:`.zod_recipe.ZOD_SAM`;
    returns the build report (None for a shard build).

    Args:
        frames: ``"curated"``, a list of frame ids, or None for every frame of the tree.
        Others as :func:`.run.run_build`.

    Raises:
        BuildError: bad or locked output folder, incompatible plan, frames not in the tree, bad shard
            spec.
        DeviceError: a ``predictor.device`` the machine lacks.
        SourceError: unreadable ZOD index.
        FrameListError: a malformed frame id.
        CheckpointNotFoundError, CheckpointError: a missing SAM checkpoint or one of another sha256.
    """
    return run_build(
        ZOD_SAM, out, config, root=zod_root, frames=frames, geometries=geometries, synthetic=synthetic, num_proc=num_proc,
        shard=shard, resume=resume, overwrite=overwrite, batch_frames=batch_frames, progress=progress, workers=workers,
    )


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
        check_something_built(out, plans[0], works)
        if state.work:
            discard_build(out, keep_dataset=state.dataset is not None)  # an unfinished build of ours, replaced as asked
        runtime = [_runtime_record(work) for work in works]
        recipe = RECIPES[plans[0].dataset]
        return publish(out, lambda folder: assemble(recipe, folder, plans[0], works, plans[0].inputs, runtime=runtime))
