"""A dataset recipe: everything that makes one dataset (ZOD-SAM, Iseauto-SAM) out of the shared build.

The shared machinery (:mod:`.run`: plan, batches, resume, shards, folder swap; :mod:`.assembly`: the
dataset folder) knows no dataset; it asks the :class:`DatasetRecipe` of the build's config (its
``dataset`` field, :data:`.recipes.RECIPES`) for the parts that differ: columns, the batch worker, the
frames and their split, the report's and the card's dataset sections, the embedded default tree and
``zod-sam stats``. A third dataset is one recipe module (these parts), its source reader and tests.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa

from ..version import DatasetVersion
from .work import BuildPlan, BuildWorkers


@dataclass(frozen=True)
class FramePlan:
    """The frames a build plans, as a recipe selects them (before any work).

    Attributes:
        frame_ids: the frame ids to build (any order; the plan sorts them).
        split_mode: how the splits are assigned (``curated``, ``stratified``, ``published``, ``sequence-disjoint``).
        synthetic: the tree is synthetic (the embedded default, or one written by ``zod-sam synth``).
        inputs: inputs read outside the frames (an index, the synthetic marker), path -> sha256.
    """

    frame_ids: Sequence[str]
    split_mode: str
    synthetic: bool
    inputs: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Assembled:
    """What the shared assembly (:func:`.assembly.assemble`) has written before the dataset's sections.

    Attributes:
        built: frame id -> batch record of the built frames.
        skipped: (frame id, reason, file) of the skipped frames.
        counts: split -> frames.
        split_bytes: geometry -> split -> uncompressed bytes of its rows.
        download_sizes: geometry -> bytes of its Parquet files on disk.
        figures: the copied per-frame figures, relative to the folder.
        version: the dataset version.
        report_name: the build report's file name.
    """

    built: dict[str, dict]
    skipped: list[dict]
    counts: dict[str, int]
    split_bytes: dict[str, dict[str, int]]
    download_sizes: dict[str, int]
    figures: list[str]
    version: DatasetVersion
    report_name: str


@dataclass(frozen=True)
class Sections:
    """The dataset's own parts of a folder (:attr:`DatasetRecipe.sections`).

    Attributes:
        report: keys added to ``build_report.json`` (Table I, the refinement summary ...).
        files: further files it wrote into the folder, relative paths (listed in the manifest).
        card: the text of ``README.md``.
    """

    report: dict
    files: tuple[str, ...]
    card: str


@dataclass(frozen=True)
class Stats:
    """What ``zod-sam stats`` measured in a folder (:attr:`DatasetRecipe.stats`).

    Attributes:
        rows: the table, group -> row (Table I, the label shares ...).
        label: the label column(s) it counts.
        text: the table (and notes) as Markdown, printed.
        extra: further keys of the JSON written (``quality``).
    """

    rows: dict[str, dict]
    label: str
    text: str
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class DatasetRecipe:
    """One dataset's parts of a build (see the module docstring).

    Attributes:
        name: the ``dataset`` of its configs and manifests (``zod-sam``).
        title: the name shown to users (``ZOD-SAM``).
        taxonomy: the label ids its rows use (:func:`..taxonomy.id2label` key: ``zod``, ``iseauto``).
        config_class: its build config class (:data:`..config.BUILD_CONFIGS`).
        features: () -> the ``datasets.Features`` of its rows.
        rows_schema: () -> the Arrow schema of its rows (batch files and Parquet shards).
        label_info: () -> the label ids and names (card and shard metadata).
        label_columns: the columns that hold label ids.
        worker: the batch worker class (:attr:`.work.BatchContext.worker`).
        select_frames: (root, config, frames, synthetic, workers) -> :class:`FramePlan`; refuses, before
            any work, frames the tree lacks (BuildError).
        split_frames: (plan, built records) -> frame id -> split.
        sections: (folder, plan, :class:`Assembled`) -> :class:`Sections`: writes the dataset's extra
            files and returns its report keys and card.
        embedded_root: () -> the embedded synthetic default tree (written once into the cache).
        stats: (folder, geometry) -> :class:`Stats`: ``zod-sam stats``, measured from the shards.
    """

    name: str
    title: str
    taxonomy: str
    config_class: type
    features: Callable[[], object]
    rows_schema: Callable[[], pa.Schema]
    label_info: Callable[[], dict]
    label_columns: tuple[str, ...]
    worker: type
    select_frames: Callable[[Path, object, object, bool, BuildWorkers], FramePlan]
    split_frames: Callable[[BuildPlan, dict[str, dict]], dict[str, str]]
    sections: Callable[[Path, BuildPlan, Assembled], Sections]
    embedded_root: Callable[[], Path]
    stats: Callable[[Path, str], Stats]
