"""The ZOD-SAM Hugging Face builder: the two geometry configs over the dataset folder a build writes.

``ZodSam`` is a ``datasets.ArrowBasedBuilder`` made from plain arguments (the ZOD tree and a build
config; datasets 5 loads no scripts): ``download_and_prepare`` builds the dataset folder with
:func:`.build.build_zod` and serves its Parquet tables, so the builder and the folder hold the same rows.
The columns are :mod:`.zod_schema`'s.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator, Sequence
from pathlib import Path

import datasets
import pyarrow as pa
import pyarrow.parquet as pq

from .. import __version__
from ..config import ZodBuildConfig, load_config
from ..geometry_names import dataset_geometry
from ..hashing import sha256_file
from ..sources.synthetic.marker import synthetic_inputs
from ..splits import SPLITS
from ..version import DatasetVersion
from .build import build_zod, predictor_weights
from .dataset_info import zod_sam_info
from .manifest import build_fingerprint
from .zod_schema import DEFAULT_GEOMETRY, LABEL_COLUMNS, LABEL_INFO_KEY, description, label_info, rows_schema, zod_sam_features

#: The builder, and the columns it serves under the names this module had before they moved to
#: :mod:`.zod_schema` (``from zod_sam_dataset.builders.zod_sam import label_info`` keeps working).
__all__ = ["LABEL_COLUMNS", "LABEL_INFO_KEY", "ZodSam", "ZodSamConfig", "builder_hash", "label_info", "rows_schema", "zod_sam_features"]


class ZodSamConfig(datasets.BuilderConfig):
    """One output geometry of ZOD-SAM (``frames-768`` or ``frames-384``)."""


FrameSelection = str | Sequence[str] | None  # "curated", frame ids, or None for every frame of the tree


def builder_hash(fingerprint: str, index_file: Path, frames: FrameSelection) -> str:
    """The ``hash`` of a :class:`ZodSam` builder (names its ``datasets`` cache folder and build folder).

    sha256 of the build ``fingerprint`` (:func:`.manifest.build_fingerprint`: the canonical config
    without run-time fields, the package version and the SAM checkpoint's sha256), the frame selection
    and the sha256 of the tree's ``index_file``, so that another config, version, checkpoint, frame list
    or tree never reuses a stale cache.
    """
    selection = frames if frames is None or isinstance(frames, str) else sorted(set(frames))
    parts = [fingerprint, selection, sha256_file(index_file) if index_file.is_file() else None]
    return hashlib.sha256(json.dumps(parts, separators=(",", ":")).encode("ascii")).hexdigest()


class ZodSam(datasets.ArrowBasedBuilder):
    """ZOD-SAM built from a ZOD tree, as a ``datasets`` builder.

    Args (keyword-only, besides the ``datasets.DatasetBuilder`` ones: ``config_name`` ``frames-768``
    (default) or ``frames-384``, i.e. the built short-side or square config, whatever its size is
    called (``frames-<size>``); ``cache_dir``, ...):
        zod_root: the ZOD tree (the folder with ``trainval-frames-<version>.json``).
        config: a :class:`ZodBuildConfig`, a YAML/JSON file of one (:func:`..config.load_config`), or
            None for the defaults.
        frames: ``"curated"`` (default: the paper's frames and split), a list of frame ids, or None for
            every frame of the tree (seeded stratified split), as ``zod-sam build zod --frames``.
        num_proc: build worker processes (each with its own predictor).

    ``fingerprint`` is the build fingerprint (the folder's, in the dataset version), ``hash``
    :func:`builder_hash`; a missing or mismatching SAM checkpoint raises here (CheckpointNotFoundError,
    CheckpointError). ``download_and_prepare()`` builds both geometries into the dataset
    folder :attr:`build_dir` (``<cache_dir>/zod_sam_builds/<hash>``: an interrupted call resumes there,
    a finished one is reused, e.g. by the other config) and writes this config's splits from its Parquet
    shards into the ``datasets`` cache; skipped frames are listed in ``build_dir/build_report.json``.
    """

    BUILDER_CONFIG_CLASS = ZodSamConfig
    BUILDER_CONFIGS = [
        ZodSamConfig(name="frames-768", version=datasets.Version(__version__), description="short side 768, aspect kept"),
        ZodSamConfig(name="frames-384", version=datasets.Version(__version__), description="384x384 squashed"),
    ]
    DEFAULT_CONFIG_NAME = DEFAULT_GEOMETRY

    def __init__(
        self,
        *,
        zod_root: str | Path,
        config: ZodBuildConfig | str | Path | None = None,
        frames: FrameSelection = "curated",
        num_proc: int = 1,
        **kwargs,
    ):
        self.zod_root = Path(zod_root)
        self.synthetic = bool(synthetic_inputs(self.zod_root, "zod"))  # a tree of `zod-sam synth`, by its marker
        self.build_config = config if isinstance(config, ZodBuildConfig) else ZodBuildConfig() if config is None else load_config(config)
        self.frames = frames
        self.num_proc = num_proc
        self.fingerprint = build_fingerprint(self.build_config, predictor_weights(self.build_config))
        index_file = self.zod_root / f"trainval-frames-{self.build_config.source.version}.json"
        kwargs.setdefault("hash", builder_hash(self.fingerprint, index_file, frames))
        super().__init__(**kwargs)

    @property
    def build_dir(self) -> Path:
        """The dataset folder this builder builds (and ``zod-sam push`` could publish)."""
        return Path(self._cache_dir_root) / "zod_sam_builds" / self.hash

    def _info(self) -> datasets.DatasetInfo:
        return zod_sam_info(description(), zod_sam_features(), DatasetVersion.of_build(self.fingerprint), synthetic=self.synthetic)

    def _split_generators(self, dl_manager):
        build_zod(self.build_dir, self.build_config, zod_root=self.zod_root, frames=self.frames, num_proc=self.num_proc, resume=True)
        folder = self.build_dir / "data" / dataset_geometry(self.build_dir, self.config.name)  # the built config of this kind
        shards = {split: sorted(str(p) for p in folder.glob(f"{split}-*.parquet")) for split in SPLITS}
        return [datasets.SplitGenerator(name=split, gen_kwargs={"files": files}) for split, files in shards.items() if files]

    def _generate_tables(self, files: list[str]) -> Iterator[tuple[tuple[int, int], pa.Table]]:
        """The shards' row groups in order, as stored (``datasets`` casts them to the features)."""
        for index, file in enumerate(files):
            parquet = pq.ParquetFile(file)
            for group in range(parquet.num_row_groups):
                yield (index, group), parquet.read_row_group(group)
