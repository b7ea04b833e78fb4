"""ZOD-SAM's batch worker: the frames of one batch read, annotated and rendered, then committed.

Runs in the build's worker processes (:class:`.work.BuildWorkers`): imports neither ``datasets`` nor,
for box and GrabCut builds, torch.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import pyarrow as pa

from ..atomic import write_atomic
from ..config import ZodSourceConfig
from ..hashing import sha256_file
from ..predictors import make_predictor
from ..sources.zod import ZodSource
from ..stats import label_pixel_counts
from .examples import class_ids_present, generate_frames
from .figures import encode_png, pipeline_figure
from .work import BuildPlan, commit_batch, figure_name, relative_path


class ZodBatchWorker:
    """Processes batches of one ZOD-SAM plan: owns a :class:`ZodSource` and its own predictor (one per process).

    ``schema``: the Arrow schema of the rows, ``runtime`` the run-time settings (see :class:`.work.BatchContext`).
    """

    def __init__(self, plan: BuildPlan, root: str | Path, work: str | Path, schema: pa.Schema, runtime: dict):
        self.plan = plan
        self.config = plan.run_config(runtime)
        self.root = Path(root)
        self.work = Path(work)
        self.schema = schema
        self.source = ZodSource(self.root, self.config.source, self.config.lidar)
        self.predictor = make_predictor(self.config.predictor)

    def run(self, batch: Sequence[str]) -> int:
        """Process and commit one batch; returns its number of frames."""
        rows: dict[str, list[dict]] = {g: [] for g in self.plan.geometries}  # unencoded examples
        records = []
        outcomes = generate_frames(self.source.read, batch, self.config, self.predictor, self.plan.geometries)
        for outcome in outcomes:
            if outcome.error is not None:
                records.append(
                    {
                        "frame_id": outcome.frame_id,
                        "status": "skipped",
                        "reason": outcome.error.reason,
                        "file": relative_path(outcome.error.path, self.root),
                    }
                )
                continue
            first = outcome.examples[self.plan.geometries[0]]
            records.append(
                {
                    "frame_id": outcome.frame_id,
                    "status": "built",
                    "condition": first["condition"],
                    "classes": class_ids_present(first),
                    "camera_label_pixels": {
                        g: label_pixel_counts(ex["camera_label"]).tolist() for g, ex in outcome.examples.items()
                    },
                    "inputs": {p: sha256_file(self.root / p) for p in sorted(set(outcome.frame.input_files))},
                    "notes": list(outcome.frame.notes),
                }
            )
            for geometry, example in outcome.examples.items():
                rows[geometry].append(example)
            if outcome.frame_id in self.plan.figure_frames:
                figure = pipeline_figure(outcome.frame, outcome.annotation, first["sam_label"], self.config.prompts.class_map)
                write_atomic(self.work / "figures" / figure_name(outcome.frame_id), encode_png(figure))
        commit_batch(self.work, self.schema, batch, rows, records)
        return len(batch)


def list_frame_ids(zod_root: str, source: ZodSourceConfig) -> tuple[list[str], set[str]]:
    """The tree's sorted frame ids (blacklisted ones excluded) and every id its index holds, through the
    devkit; raises SourceError for a missing or bad index.

    A task, so that the main process of a multi-process build need not import the devkit itself.
    """
    zod = ZodSource(Path(zod_root), source)
    return zod.frame_ids(), zod.indexed_ids()
