"""ZOD-SAM's batch worker: the frames of one batch read, annotated and rendered, then committed.

Runs in the build's worker processes (:class:`.work.BuildWorkers`): imports neither ``datasets`` nor,
for box and GrabCut builds, torch.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from ..config import ZodSourceConfig
from ..hashing import sha256_file
from ..sources.zod import ZodSource
from ..stats import label_pixel_counts
from .examples import FrameOutcome, class_ids_present, generate_frames
from .figures import pipeline_figure
from .worker import BatchWorker


class ZodBatchWorker(BatchWorker):
    """ZOD-SAM's batches: a :class:`ZodSource`, the pipeline of :func:`.examples.generate_frames`, the
    pipeline figure."""

    def open_source(self) -> ZodSource:
        return ZodSource(self.root, self.config.source, self.config.lidar)

    def outcomes(self, batch: Sequence[str]) -> Iterator[FrameOutcome]:
        return generate_frames(self.source.read, batch, self.config, self.predictor, self.plan.geometries)

    def built_record(self, outcome: FrameOutcome) -> dict:
        first = outcome.examples[self.plan.geometries[0]]
        return {
            "condition": first["condition"],
            "classes": class_ids_present(first),
            "camera_label_pixels": {g: label_pixel_counts(ex["camera_label"]).tolist() for g, ex in outcome.examples.items()},
            "inputs": {p: sha256_file(self.root / p) for p in sorted(set(outcome.frame.input_files))},
            "notes": list(outcome.frame.notes),
        }

    def figure(self, outcome: FrameOutcome) -> np.ndarray:
        first = outcome.examples[self.plan.geometries[0]]
        return pipeline_figure(outcome.frame, outcome.annotation, first["sam_label"], self.config.prompts.class_map)


def list_frame_ids(zod_root: str, source: ZodSourceConfig) -> tuple[list[str], set[str]]:
    """The tree's sorted frame ids (blacklisted ones excluded) and every id its index holds, through the
    devkit; raises SourceError for a missing or bad index.

    A task, so that the main process of a multi-process build need not import the devkit itself.
    """
    zod = ZodSource(Path(zod_root), source)
    return zod.frame_ids(), zod.indexed_ids()
