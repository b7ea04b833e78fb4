"""The Iseauto-SAM recipe (:data:`ISEAUTO_SAM`): the Iseauto recordings with SAM-refined manual labels.

docs/method.md section 8. Per frame: read the released layout (:mod:`..sources.iseauto`), refine the
manual map (:func:`..refine.refine_label`), render the two geometries (``frames-768``: short side 768,
aspect kept; ``frames-384``: squashed square) with the LiDAR image and points (the pickle's points on
camera-aligned axes, :class:`..config.IseautoLidarConfig`). Columns: ``frame_id``, ``condition``,
``image``, ``manual_label``, ``refined_label``, ``lidar_image``, ``lidar_points``, ``refine_changes``
(pixels ``added`` and ``removed`` at the image's own resolution).

Columns: :mod:`.iseauto_schema`. The build is the shared one (:func:`.run.run_build`, :mod:`.work`,
:func:`.folder.assemble`): a plan
whose identity is the config, frame list and weights; frame batches committed atomically by worker
processes (so ``--num-proc`` and ``--shard`` do not change a byte, a killed build resumes); Parquet
shards, card, build report and manifest; the folder lock and the replace-by-swap of a finished dataset.
A bad frame is skipped and recorded; a missing or refused LiDAR pickle leaves the LiDAR columns empty
and is recorded in the report's ``notes``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from ..config import IseautoBuildConfig
from ..geometry import output_size, resize_image, resize_label
from ..geometry_names import GEOMETRIES, SHORT_SIDE, dataset_geometry, geometry_kind
from ..hashing import sha256_file
from ..lidar import ProjectedPoints, rasterise
from ..predictors import MaskPredictor
from ..refine import Refinement, refine_label
from ..sources.frame import FrameError
from ..sources.iseauto import IseautoFrame, IseautoSource, published_splits, sequence_disjoint_split
from ..sources.synthetic.marker import synthetic_inputs
from ..taxonomy import ISEAUTO_CONDITIONS, ISEAUTO_LABEL_NAMES
from .cache import cached_tree
from .examples import PNG_PARAMS, png_bytes, read_in_groups
from .iseauto_card import refinement_summary, render_card
from .iseauto_schema import LABEL_COLUMNS, iseauto_sam_features, label_info, rows_schema
from .recipe import Assembled, DatasetRecipe, FramePlan, Sections, Stats
from .run import run_build
from .work import DEFAULT_BATCH_FRAMES, BuildError, BuildPlan, BuildWorkers
from .worker import BatchWorker

#: Overlay colours (RGB) of the Iseauto ids 0 background, 1 vehicle, 2 human.
ISEAUTO_COLOURS = np.array([(0, 0, 0), (255, 0, 0), (0, 255, 0)], dtype=np.uint8)
_LABEL_PNG = PNG_PARAMS["sam_label"]
_ALPHA = 0.5

# --- examples -------------------------------------------------------------------------------------


def camera_axes(xyz: np.ndarray) -> np.ndarray:
    """(K, 3) LiDAR xyz (x forward, y left, z up) -> (K, 3) float32 camera-aligned X right, Y down, Z forward."""
    return np.stack([-xyz[:, 1], -xyz[:, 2], xyz[:, 0]], axis=1).astype(np.float32)


def _label_cell(label: np.ndarray) -> dict[str, Any]:
    return {"bytes": png_bytes(label, _LABEL_PNG), "path": None}


def geometry_size(image_size: tuple[int, int], geometry: str, config: IseautoBuildConfig) -> tuple[int, int]:
    """(W, H) of ``geometry`` (:func:`..geometry_names.geometry_kind`): the short-side one (``frames-768``)
    short side ``output_short_side``, the square one (``frames-384``) a ``square_size`` square; GeometryError
    (a ValueError) for another name."""
    if geometry_kind(geometry, config.geometry) == SHORT_SIDE:
        return output_size(*image_size, config.geometry.output_short_side)
    return (config.geometry.square_size, config.geometry.square_size)


def render_examples(frame: IseautoFrame, refinement: Refinement, config: IseautoBuildConfig, geometries: Sequence[str]) -> dict[str, dict]:
    """The example of every geometry: resized image (linear; area when shrinking both sides), label maps
    (nearest), LiDAR image and (K, 5) points u, v (output pixels), X, Y, Z (camera-aligned); LiDAR None when absent."""
    examples = {}
    for geometry in geometries:
        size = geometry_size(frame.image_size, geometry, config)
        lidar_image = lidar_points = None
        if frame.lidar_xyz is not None:
            projected = ProjectedPoints(uv=frame.lidar_uv.astype(np.float64), xyz=camera_axes(frame.lidar_xyz), num_input=len(frame.lidar_xyz), num_nonfinite=0)
            lidar_image, lidar_points = rasterise(projected, frame.image_size, size, config.lidar)
        examples[geometry] = {
            "frame_id": frame.frame_id,
            "condition": frame.condition,
            "image": resize_image(frame.image, size, area_when_shrinking=True),
            "manual_label": _label_cell(resize_label(frame.annotation, size)),
            "refined_label": _label_cell(resize_label(refinement.label, size)),
            "lidar_image": lidar_image,
            "lidar_points": lidar_points,
            "refine_changes": {"added": refinement.added, "removed": refinement.removed},
        }
    return examples


@dataclass(frozen=True)
class IseautoOutcome:
    """What became of one frame: its examples per geometry, or the FrameError that skipped it."""

    frame_id: str
    examples: dict[str, dict] | None
    error: FrameError | None = None
    frame: IseautoFrame | None = None
    refinement: Refinement | None = None


def generate_frames(
    read_frame: Callable[[str], IseautoFrame], frame_ids: Iterable[str], config: IseautoBuildConfig, predictor: MaskPredictor, geometries: Sequence[str] = GEOMETRIES
) -> Iterator[IseautoOutcome]:
    """Read (in groups: :func:`.examples.read_in_groups`), refine and render ``frame_ids`` in order; a bad
    frame yields an outcome with ``error`` set."""
    for frame_id, frame, error in read_in_groups(read_frame, frame_ids, predictor):
        if error is not None:
            yield IseautoOutcome(frame_id, None, error)
            continue
        refinement = refine_label(frame.image, frame.annotation, predictor, config.refine)
        yield IseautoOutcome(frame_id, render_examples(frame, refinement, config, geometries), None, frame, refinement)


def before_after_figure(frame: IseautoFrame, refinement: Refinement, width: int = 640) -> np.ndarray:
    """Four panels: image, manual overlay, refined overlay, changes (added white, removed magenta).

    Returns (h, 4 * width, 3) uint8 RGB, h keeping the image's aspect.
    """
    size = (width, max(1, round(width * frame.image.shape[0] / frame.image.shape[1])))
    base = cv2.resize(frame.image, size, interpolation=cv2.INTER_AREA)
    manual, refined = (resize_label(label, size) for label in (frame.annotation, refinement.label))

    def overlay(label: np.ndarray) -> np.ndarray:
        blended = cv2.addWeighted(base, 1.0 - _ALPHA, ISEAUTO_COLOURS[label], _ALPHA, 0.0)
        return np.where((label > 0)[..., None], blended, base)

    changes = (base // 3).astype(np.uint8)
    changes[(manual == 0) & (refined != 0)] = (255, 255, 255)
    changes[(manual != 0) & (refined == 0)] = (255, 0, 255)
    return np.concatenate([base, overlay(manual), overlay(refined), changes], axis=1)


# --- batches -------------------------------------------------------------------------------------


def label_pixels(label: np.ndarray) -> list[int]:
    """Pixels of each Iseauto id 0, 1, 2 in ``label``."""
    return np.bincount(label.reshape(-1), minlength=len(ISEAUTO_LABEL_NAMES))[: len(ISEAUTO_LABEL_NAMES)].tolist()


class IseautoBatchWorker(BatchWorker):
    """Iseauto-SAM's batches: an :class:`IseautoSource`, the refinement of :func:`generate_frames`, the
    before/after figure."""

    def open_source(self) -> IseautoSource:
        return IseautoSource(self.root)

    def outcomes(self, batch: Sequence[str]) -> Iterator[IseautoOutcome]:
        return generate_frames(self.source.read, batch, self.config, self.predictor, self.plan.geometries)

    def built_record(self, outcome: IseautoOutcome) -> dict:
        frame, refinement = outcome.frame, outcome.refinement
        return {
            "condition": frame.condition,
            "classes": sorted(int(c) for c in np.unique(refinement.label) if c),
            "label_pixels": {"manual": label_pixels(frame.annotation), "refined": label_pixels(refinement.label)},
            "refine_changes": {"added": refinement.added, "removed": refinement.removed, "components": refinement.components},
            "inputs": {p: sha256_file(self.root / p) for p in sorted(set(frame.input_files))},
            "notes": [] if frame.lidar_error is None else [f"LiDAR columns empty: {frame.lidar_error}"],
        }

    def figure(self, outcome: IseautoOutcome) -> np.ndarray:
        return before_after_figure(outcome.frame, outcome.refinement)


# --- frames, splits, report ----------------------------------------------------------------------


def split_frames(config: IseautoBuildConfig, frame_ids: Iterable[str]) -> dict[str, str]:
    """Frame id -> split: the published lists, or :func:`..sources.iseauto.sequence_disjoint_split`."""
    if config.split == "published":
        published = published_splits()
        return {f: published[f] for f in frame_ids}
    return sequence_disjoint_split(list(frame_ids), config.split_fractions, config.split_seed)


def check_published(frame_ids: Sequence[str], tree_ids: Sequence[str], root: Path, *, split: str, synthetic_tree: bool = False) -> None:
    """Refuse, before any work, frames the tree ``root`` lacks and, with ``split: published``, frames the
    published split does not list (they would have no split).

    When the published list (the default with ``--iseauto-root``) is refused on a synthetic tree
    (``synthetic_tree``) or one of fewer frames, the message names the fix: ``--frames all``, with
    ``--split sequence-disjoint`` when the tree holds frames the published split does not list.
    """
    published = published_splits()
    missing = sorted(set(frame_ids) - set(tree_ids))
    if missing:
        origin = "the published list" if set(frame_ids) == set(published) else "the frame list"
        hint = ""
        if origin == "the published list" and (synthetic_tree or len(tree_ids) < len(published)):
            fix = "--frames all" + (" --split sequence-disjoint" if split == "published" and not set(tree_ids) <= set(published) else "")
            hint = f" ({'a synthetic' if synthetic_tree else 'a small'} tree of {len(tree_ids)} frames: build them all with {fix})"
        raise BuildError(f"{len(missing)} frame(s) of {origin} are not in {root} (first: {missing[0]}); nothing was built{hint}")
    unpublished = sorted(set(frame_ids) - set(published)) if split == "published" else []
    if unpublished:
        shown = ", ".join(unpublished[:5]) + (f" and {len(unpublished) - 5} more" if len(unpublished) > 5 else "")
        raise BuildError(f"{len(unpublished)} frame(s) are not in the published Iseauto split ({shown}); use --split sequence-disjoint")


def plan_splits(plan: BuildPlan, built: dict[str, dict]) -> dict[str, str]:
    """Frame id -> split of the built frames of ``plan`` (:func:`split_frames` of its config)."""
    return split_frames(plan.build_config, built)


def sections(out: Path, plan: BuildPlan, assembled: Assembled) -> Sections:
    """Iseauto-SAM's report keys (``refinement``) and its card."""
    summary = refinement_summary(assembled.built)
    card = render_card(
        plan, assembled.counts, assembled.split_bytes, assembled.download_sizes, summary, assembled.figures,
        len(assembled.built), len(assembled.skipped), assembled.report_name,
    )
    return Sections({"refinement": summary}, (), card)


# --- the build -----------------------------------------------------------------------------------

EMBEDDED_FRAMES = 8
EMBEDDED_SEED = 0


def embedded_iseauto_root(frames: int = EMBEDDED_FRAMES, seed: int = EMBEDDED_SEED) -> Path:
    """The embedded default input: a small synthetic Iseauto tree, written once into the cache
    (``<cache>/synthetic-iseauto-f<frames>-s<seed>``, :func:`.cache.cached_tree`)."""
    from ..sources.synthetic_iseauto import write_synthetic_iseauto

    return cached_tree(f"synthetic-iseauto-f{frames}-s{seed}", lambda folder: write_synthetic_iseauto(folder, frames=frames, seed=seed))


def frames_of_argument(value: str | None, synthetic: bool) -> list[str] | None:
    """The frame ids of ``build iseauto --frames``: ``published`` (the 2,400 frames of the published
    split; the default with a tree), ``all`` (every frame of the tree: None; the default for the
    embedded tree), or a file of published-format lines (:func:`..sources.iseauto.read_frame_list`)."""
    from ..sources.iseauto import read_frame_list

    value = value or ("all" if synthetic else "published")
    if value == "published":
        return sorted(published_splits())
    return None if value == "all" else read_frame_list(value)


def select_frames(root: Path, config: IseautoBuildConfig, frames: Sequence[str] | None, synthetic: bool, workers: BuildWorkers) -> FramePlan:
    """The frames of an Iseauto-SAM build: ``frames`` (None: every frame of the tree), checked by
    :func:`check_published`; a tree of ``zod-sam synth`` is recognised by its marker (carded as synthetic)."""
    tree_ids = IseautoSource(root).frame_ids()
    frame_ids = list(tree_ids) if frames is None else list(frames)
    marker = {} if synthetic else synthetic_inputs(root, "iseauto")
    synthetic = synthetic or bool(marker)
    check_published(frame_ids, tree_ids, root, split=config.split, synthetic_tree=synthetic)
    return FramePlan(frame_ids, config.split, synthetic, marker)


def build_iseauto(
    out: str | Path,
    config: IseautoBuildConfig,
    *,
    iseauto_root: str | Path,
    frames: Sequence[str] | None = None,
    geometries: Sequence[str] = GEOMETRIES,
    synthetic: bool = False,
    num_proc: int = 1,
    shard: tuple[int, int] | None = None,
    resume: bool = False,
    overwrite: bool = False,
    batch_frames: int | None = None,
    progress: Callable[[int], Callable[[int], None]] = lambda total: (lambda frames: None),
    workers: BuildWorkers | None = None,
) -> dict | None:
    """Build Iseauto-SAM from ``iseauto_root`` into ``out``: :func:`.run.run_build` of :data:`ISEAUTO_SAM`;
    returns the build report (None for a shard build).

    Args:
        frames: frame ids (:func:`..sources.iseauto.read_frame_list`), or None for every frame of the tree.
        Others as :func:`.run.run_build`.

    Raises:
        BuildError: bad or locked output folder, incompatible plan, frames not in the tree (or not in
            the published split with ``split: published``), bad shard spec.
        DeviceError: a ``predictor.device`` the machine lacks.
        IseautoSourceError: the root has no ``labeled/`` folder.
    """
    return run_build(
        ISEAUTO_SAM, out, config, root=iseauto_root, frames=frames, geometries=geometries, synthetic=synthetic, num_proc=num_proc,
        shard=shard, resume=resume, overwrite=overwrite, batch_frames=batch_frames or DEFAULT_BATCH_FRAMES, progress=progress, workers=workers,
    )


# --- stats ---------------------------------------------------------------------------------------


def measure_label_shares(out: str | Path, geometry: str = "frames-384") -> dict[str, dict]:
    """Pixel shares (%) of background, vehicle and human in ``manual_label`` and ``refined_label`` per
    condition and ``all``, decoded from the built Parquet shards of ``geometry`` (row group by row group).

    A default name reads the folder's config of its kind (:func:`..geometry_names.dataset_geometry`).
    Raises FileNotFoundError when the geometry was not built, GeometryError for a name the folder's
    manifest lacks, PngError / LabelMapError naming the shard for an undecodable map or one with ids outside 0-2.
    """
    import pyarrow.parquet as pq

    from ..png import PngError, decode_png
    from ..stats import LabelMapError

    geometry = dataset_geometry(out, geometry)
    shards = sorted((Path(out) / "data" / geometry).glob("*.parquet"))
    if not shards:
        raise FileNotFoundError(f"{out} holds no built {geometry} config (no data/{geometry}/*.parquet)")
    pixels: dict[str, np.ndarray] = {}
    frames: dict[str, int] = {}
    for shard in shards:
        parquet = pq.ParquetFile(shard)
        for group in range(parquet.num_row_groups):
            table = parquet.read_row_group(group, columns=["condition", *LABEL_COLUMNS])
            for condition, *labels in zip(*(table.column(c).to_pylist() for c in ("condition", *LABEL_COLUMNS))):
                try:
                    counts = np.stack([np.bincount(decode_png(label["bytes"]).ravel(), minlength=3) for label in labels])
                except PngError as error:
                    raise PngError(f"{shard} (row group {group}): {error}") from None
                if counts.shape[1] > 3:
                    raise LabelMapError(f"{shard} (row group {group}): a label map holds ids outside 0, 1, 2")
                for name in (ISEAUTO_CONDITIONS[condition], "all"):
                    pixels[name] = pixels.get(name, 0) + counts
                    frames[name] = frames.get(name, 0) + 1
    order = [c for c in ISEAUTO_CONDITIONS if c in pixels] + ["all"]
    return {
        name: {
            "frames": frames[name],
            **{kind: {label: round(100 * float(n) / max(int(row.sum()), 1), 3) for label, n in zip(ISEAUTO_LABEL_NAMES, row)} for kind, row in zip(("manual", "refined"), pixels[name])},
        }
        for name in order
    }


def format_label_shares(table: dict[str, dict]) -> str:
    """Markdown table of :func:`measure_label_shares`."""
    lines = ["| condition | frames | vehicle % manual | vehicle % refined | human % manual | human % refined |", "|---|---:|---:|---:|---:|---:|"]
    for name, row in table.items():
        lines.append(f"| {name} | {row['frames']:,} | {row['manual']['vehicle']:.3f} | {row['refined']['vehicle']:.3f} | {row['manual']['human']:.3f} | {row['refined']['human']:.3f} |")
    return "\n".join(lines)


def stats(out: Path, geometry: str) -> Stats:
    """The label shares of ``manual_label`` and ``refined_label`` (:func:`measure_label_shares`)."""
    table = measure_label_shares(out, geometry)
    return Stats(table, "/".join(LABEL_COLUMNS), format_label_shares(table))


ISEAUTO_SAM = DatasetRecipe(
    name="iseauto-sam",
    title="Iseauto-SAM",
    taxonomy="iseauto",
    config_class=IseautoBuildConfig,
    features=iseauto_sam_features,
    rows_schema=rows_schema,
    label_info=label_info,
    label_columns=LABEL_COLUMNS,
    worker=IseautoBatchWorker,
    select_frames=select_frames,
    split_frames=plan_splits,
    sections=sections,
    embedded_root=embedded_iseauto_root,
    stats=stats,
)
