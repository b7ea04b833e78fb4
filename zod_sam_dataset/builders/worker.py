"""The batch worker every recipe's worker derives from: one batch's frames read, labelled and rendered,
then committed to the work folder (:func:`.work.commit_batch`).

A recipe's worker (:attr:`.recipe.DatasetRecipe.worker`) says only what differs between datasets: how
to open its source, how to turn frame ids into outcomes, what a built frame's record holds and which
figure a figure frame gets. Runs in the build's worker processes (:class:`.work.BuildWorkers`).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa

from ..atomic import write_atomic
from ..predictors import make_predictor
from .figures import encode_png
from .work import BuildPlan, commit_batch, figure_name, relative_path


class BatchWorker:
    """Processes batches of one plan: owns the recipe's source and its own predictor (one per process).

    ``schema``: the Arrow schema of the rows, ``runtime`` the run-time settings (see :class:`.work.BatchContext`).
    Subclasses implement :meth:`open_source`, :meth:`outcomes`, :meth:`built_record` and :meth:`figure`;
    an outcome has ``frame_id``, ``error`` (a :class:`..sources.frame.FrameError` or None) and, when
    built, ``examples`` (geometry -> unencoded row).
    """

    def __init__(self, plan: BuildPlan, root: str | Path, work: str | Path, schema: pa.Schema, runtime: dict):
        self.plan = plan
        self.config = plan.run_config(runtime)
        self.root = Path(root)
        self.work = Path(work)
        self.schema = schema
        self.source = self.open_source()
        self.predictor = make_predictor(self.config.predictor)

    def open_source(self):
        """The reader of the tree ``self.root`` (its ``read(frame_id)`` raises FrameError for a bad frame)."""
        raise NotImplementedError

    def outcomes(self, batch: Sequence[str]) -> Iterator:
        """One outcome per frame id of ``batch``, in order."""
        raise NotImplementedError

    def built_record(self, outcome) -> dict:
        """The build-report fields of a built frame besides ``frame_id`` and ``status``."""
        raise NotImplementedError

    def figure(self, outcome) -> np.ndarray:
        """The (H, W, 3) uint8 RGB figure of a built frame the plan lists among its figure frames."""
        raise NotImplementedError

    def run(self, batch: Sequence[str]) -> int:
        """Process and commit one batch (an Arrow file per geometry, then the records); returns its number of frames."""
        rows: dict[str, list[dict]] = {g: [] for g in self.plan.geometries}  # unencoded examples
        records = []
        for outcome in self.outcomes(batch):
            if outcome.error is not None:
                file = relative_path(outcome.error.path, self.root)
                records.append({"frame_id": outcome.frame_id, "status": "skipped", "reason": outcome.error.reason, "file": file})
                continue
            records.append({"frame_id": outcome.frame_id, "status": "built", **self.built_record(outcome)})
            for geometry, example in outcome.examples.items():
                rows[geometry].append(example)
            if outcome.frame_id in self.plan.figure_frames:
                write_atomic(self.work / "figures" / figure_name(outcome.frame_id), encode_png(self.figure(outcome)))
        commit_batch(self.work, self.schema, batch, rows, records)
        return len(batch)
