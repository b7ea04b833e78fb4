"""The ZOD-SAM recipe (:class:`.recipe.DatasetRecipe`): the ZOD tree's frames and their split, Table I,
the frame-quality figure and the card, the embedded synthetic default tree, ``zod-sam stats``.

Columns: :mod:`.zod_schema`; batch worker: :mod:`.zod_worker`; per frame: :mod:`..pipeline`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ..atomic import write_atomic
from ..config import ZodBuildConfig
from ..geometry_names import SHORT_SIDE, geometry_of_kind
from ..hashing import sha256_file
from ..sources.synthetic.marker import synthetic_inputs
from ..splits import assign_splits, check_frame_ids, curated_frame_ids
from ..stats import format_table, quality_report
from .cache import cached_tree
from .card import CardFacts, render_card
from .recipe import Assembled, DatasetRecipe, FramePlan, Sections, Stats
from .table_one import measure_table_one, stats_geometry, table_one_of_records
from .work import BuildError, BuildPlan, BuildWorkers
from .zod_schema import LABEL_COLUMNS, label_info, rows_schema, zod_sam_features
from .zod_worker import ZodBatchWorker, list_frame_ids

EMBEDDED_FRAMES = 8
EMBEDDED_SEED = 0
#: The card's plot of frame quality per condition (docs/method.md section 11).
QUALITY_FIGURE = "figures/quality.png"


def embedded_zod_root(frames: int = EMBEDDED_FRAMES, seed: int = EMBEDDED_SEED) -> Path:
    """The embedded default input: a full-size synthetic ZOD tree, written once into the cache.

    ``<cache>/synthetic-zod-v<generator version>-f<frames>-s<seed>``; written to a temporary folder and renamed, so an
    interrupted write is never reused.
    """
    from ..sources.synthetic_zod import tree_name, write_synthetic_zod

    return cached_tree(tree_name(frames, seed), lambda folder: write_synthetic_zod(folder, frames=frames, seed=seed))


def index_inputs(zod_root: Path, config: ZodBuildConfig) -> dict[str, str]:
    """The ZOD index the build reads, file name -> sha256 (empty when the tree has none)."""
    name = f"trainval-frames-{config.source.version}.json"
    path = zod_root / name
    return {name: sha256_file(path)} if path.is_file() else {}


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


def select_frames(root: Path, config: ZodBuildConfig, frames: str | Sequence[str] | None, synthetic: bool, workers: BuildWorkers) -> FramePlan:
    """The frames of a ZOD-SAM build (:func:`plan_frames`) and the inputs read outside them: the index
    and, for a tree of ``zod-sam synth``, its marker (the build is then carded as synthetic)."""
    tree_ids, indexed = workers.call(list_frame_ids, str(root), config.source)  # a worker has the devkit loaded
    index = index_inputs(root, config)
    marker = {} if synthetic else synthetic_inputs(root, "zod")
    synthetic = synthetic or bool(marker)
    frame_ids, split_mode = plan_frames(tree_ids, frames, indexed, next(iter(index), "the index"), synthetic_tree=synthetic)
    return FramePlan(frame_ids, split_mode, synthetic, {**index, **marker})


def split_frames(plan: BuildPlan, built: dict[str, dict]) -> dict[str, str]:
    """Frame id -> split: the curated lists, or the seeded stratified split of the config."""
    config = plan.build_config
    return assign_splits(
        {f: (r["condition"], r["classes"]) for f, r in built.items()},
        curated=plan.split_mode == "curated",
        fractions=config.split_fractions,
        seed=config.split_seed,
    )


def write_quality_figure(out: Path, plan: BuildPlan) -> dict:
    """The triage quality summary of the written shards (:func:`..triage.summary.quality_table`, built-in
    weights) for the card, with its plot written to :data:`QUALITY_FIGURE`."""
    from ..triage.summary import quality_plot, quality_table
    from .figures import encode_png

    geometry = geometry_of_kind(plan.geometries, SHORT_SIDE, plan.build_config.geometry) or plan.geometries[0]
    quality = quality_table(out, geometry, backend=plan.build_config.predictor.backend)
    write_atomic(out / QUALITY_FIGURE, encode_png(quality_plot(quality)))
    return quality


def sections(out: Path, plan: BuildPlan, assembled: Assembled) -> Sections:
    """ZOD-SAM's report keys (``table_one``), its quality figure and its card."""
    quality = write_quality_figure(out, plan)
    geometry = stats_geometry(plan)
    table = table_one_of_records(assembled.built, geometry)
    facts = CardFacts(
        assembled.counts, assembled.split_bytes, assembled.download_sizes, table, geometry, assembled.version, assembled.figures,
        len(assembled.built), len(assembled.skipped), assembled.report_name, quality,
    )
    report = {"table_one": {"config": geometry, "label": "camera_label", "rows": table}}
    return Sections(report, (QUALITY_FIGURE,), render_card(plan, facts))


def stats(out: Path, geometry: str) -> Stats:
    """Table I of ``camera_label`` measured from the shards of ``geometry``, and the frame-quality summary."""
    table = measure_table_one(out, geometry)
    quality, text = quality_report(out, geometry)
    return Stats(table, "camera_label", f"{format_table(table)}\n{text}", {"quality": quality} if quality else {})


ZOD_SAM = DatasetRecipe(
    name="zod-sam",
    title="ZOD-SAM",
    taxonomy="zod",
    config_class=ZodBuildConfig,
    features=zod_sam_features,
    rows_schema=rows_schema,
    label_info=label_info,
    label_columns=LABEL_COLUMNS,
    worker=ZodBatchWorker,
    select_frames=select_frames,
    split_frames=split_frames,
    sections=sections,
    embedded_root=embedded_zod_root,
    stats=stats,
)
