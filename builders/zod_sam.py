"""The ZOD-SAM Hugging Face builder: features, the two geometry configs and the example generator.

``ZodSam`` is a ``datasets.GeneratorBasedBuilder`` instantiated directly (datasets 5 loads no
scripts). The Hub export (:mod:`.hub`) writes Parquet shards from the same generator,
:func:`generate_frames`, so the builder and the exported folder hold the same examples.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import datasets
import numpy as np

from .. import __version__
from ..config import ZodBuildConfig, canonical_json
from ..pipeline import GEOMETRIES, FrameAnnotation, annotate_frame, render_examples
from ..predictors import MaskPredictor
from ..sources.frame import FrameError, RawFrame
from ..taxonomy import LABEL_NAMES

DEFAULT_GEOMETRY = "frames-768"

DESCRIPTION = (
    "ZOD-SAM: dense segmentation labels for the Zenseact Open Dataset front camera, made from the 2D "
    "object boxes with Segment Anything (priority-fused vehicle / sign / cyclist / pedestrian masks), "
    "plus camera-only and LiDAR-only label maps, the LiDAR image and the projected LiDAR points."
)

CITATION = (
    "@article{tahves2025zodsam,\n"
    "  title={SAM-Enhanced Segmentation on Road Datasets: Balancing Critical Classes in Autonomous Driving},\n"
    "  author={Tahves, Mark and Bellone, Mauro and Gu, Junyi and Sell, Raivo},\n"
    "  year={2025}\n}"
)


def zod_sam_features() -> datasets.Features:
    """The columns of ARCHITECTURE.md (identical for both geometries)."""
    return datasets.Features(
        {
            "frame_id": datasets.Value("string"),
            "condition": datasets.Value("string"),
            "time_of_day": datasets.Value("string"),
            "scraped_weather": datasets.Value("string"),
            "image": datasets.Image(),
            "sam_label": datasets.Image(),
            "camera_label": datasets.Image(),
            "lidar_label": datasets.Image(),
            "lidar_image": datasets.Image(),
            "lidar_points": datasets.List(datasets.List(datasets.Value("float32"), length=5)),
            "prompts": datasets.List(
                {
                    "box": datasets.List(datasets.Value("float32"), length=4),
                    "label": datasets.ClassLabel(names=list(LABEL_NAMES)),
                    "score": datasets.Value("float32"),
                }
            ),
        }
    )


def build_fingerprint(config: ZodBuildConfig) -> str:
    """sha256 of the canonical config JSON and the package version: the builder's ``hash``."""
    return hashlib.sha256(f"{canonical_json(config)}\n{__version__}".encode("ascii")).hexdigest()


@dataclass(frozen=True)
class FrameOutcome:
    """What became of one frame.

    Attributes:
        frame_id: the 6-digit id.
        examples: geometry name -> example dict (the columns, arrays unencoded); None when skipped.
        error: the FrameError that skipped the frame, else None.
        frame: the raw frame (None when it could not be read).
        annotation: prompts and fused map (None when skipped).
    """

    frame_id: str
    examples: dict[str, dict[str, Any]] | None
    error: FrameError | None = None
    frame: RawFrame | None = None
    annotation: FrameAnnotation | None = None


def generate_frames(
    read_frame,
    frame_ids: Iterable[str],
    config: ZodBuildConfig,
    predictor: MaskPredictor,
    geometries: Sequence[str] = GEOMETRIES,
) -> Iterator[FrameOutcome]:
    """Run the pipeline over ``frame_ids`` in the given order, one :class:`FrameOutcome` per frame.

    Args:
        read_frame: ``frame_id -> RawFrame`` (e.g. ``ZodSource.read``); raises FrameError.
        frame_ids: ids to process.
        config: the build config.
        predictor: the mask predictor (prompts and masks are computed once per frame, every geometry
            is rendered from them).
        geometries: which of ``frames-768`` / ``frames-384`` to render.

    A bad frame yields an outcome with ``error`` set instead of raising, so a build goes on.
    """
    for frame_id in frame_ids:
        frame = None
        try:
            frame = read_frame(frame_id)
            annotation = annotate_frame(frame, config, predictor)
            examples = render_examples(frame, annotation, config, geometries)
        except FrameError as error:
            yield FrameOutcome(frame_id, None, error, frame)
            continue
        yield FrameOutcome(frame_id, examples, None, frame, annotation)


class ZodSamConfig(datasets.BuilderConfig):
    """One output geometry of ZOD-SAM (``frames-768`` or ``frames-384``)."""


class ZodSam(datasets.GeneratorBasedBuilder):
    """ZOD-SAM built from a ZOD tree.

    Args (keyword-only, besides the ``datasets.DatasetBuilder`` ones such as ``cache_dir``):
        read_frame: ``frame_id -> RawFrame``.
        build_config: the :class:`ZodBuildConfig`.
        predictor: the mask predictor.
        frame_splits: frame id -> ``train`` | ``validation`` | ``test``.
        config_name: ``frames-768`` (default) or ``frames-384``.
    Examples come in sorted frame order with the frame id as key; skipped frames are collected in
    ``self.skipped`` (FrameError objects).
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
        read_frame,
        build_config: ZodBuildConfig,
        predictor: MaskPredictor,
        frame_splits: Mapping[str, str],
        **kwargs,
    ):
        self._read_frame = read_frame
        self._build_config = build_config
        self._predictor = predictor
        self._frame_splits = dict(frame_splits)
        self.skipped: list[FrameError] = []
        kwargs.setdefault("hash", build_fingerprint(build_config))
        super().__init__(**kwargs)

    def _info(self) -> datasets.DatasetInfo:
        return datasets.DatasetInfo(description=DESCRIPTION, features=zod_sam_features(), citation=CITATION)

    def _split_generators(self, dl_manager):
        splits = sorted(set(self._frame_splits.values()))
        return [
            datasets.SplitGenerator(
                name=split, gen_kwargs={"frame_ids": sorted(f for f, s in self._frame_splits.items() if s == split)}
            )
            for split in splits
        ]

    def _generate_examples(self, frame_ids: list[str]):
        outcomes = generate_frames(self._read_frame, frame_ids, self._build_config, self._predictor, (self.config.name,))
        for outcome in outcomes:
            if outcome.error is not None:
                self.skipped.append(outcome.error)
                continue
            yield outcome.frame_id, outcome.examples[self.config.name]


def class_ids_present(example: Mapping[str, Any]) -> list[int]:
    """Sorted object label ids (2..5) among an example's prompts."""
    return sorted({int(p["label"]) for p in example["prompts"]})


#: Image-valued columns and the PNG compression level (OpenCV, 0-9) each kind is written with.
IMAGE_COLUMNS: tuple[str, ...] = ("image", "sam_label", "camera_label", "lidar_label", "lidar_image")
PNG_LEVEL_RGB = 3  # camera and LiDAR images: ~4x faster than level 6 for ~5 % more bytes
PNG_LEVEL_LABEL = 6  # label maps: tiny either way, level 6 makes them ~3x smaller


def png_bytes(array: np.ndarray, level: int) -> bytes:
    """PNG bytes of an (H, W) uint8 map or an (H, W, 3) uint8 RGB image (deterministic for equal pixels)."""
    pixels = cv2.cvtColor(array, cv2.COLOR_RGB2BGR) if array.ndim == 3 else array
    ok, data = cv2.imencode(".png", pixels, [cv2.IMWRITE_PNG_COMPRESSION, level])
    if not ok:
        raise ValueError(f"PNG encoding failed for an array of shape {array.shape}")
    return data.tobytes()


def encode_example(features: datasets.Features, example: Mapping[str, Any]) -> dict[str, Any]:
    """An example in the Arrow-ready form of ``features``: images as PNG bytes (OpenCV, see PNG_LEVEL_*)."""
    row = dict(example)
    for column in IMAGE_COLUMNS:
        if row[column] is not None:
            level = PNG_LEVEL_RGB if row[column].ndim == 3 else PNG_LEVEL_LABEL
            row[column] = {"bytes": png_bytes(row[column], level), "path": None}
    if row.get("lidar_points") is not None:
        row["lidar_points"] = np.ascontiguousarray(row["lidar_points"], dtype=np.float32)
    return features.encode_example(row)
