"""The resumable, parallel part of a build: a plan, frame batches and their atomically committed results.

Layout under ``<OUT>/_work/``:

- ``plan.json``: what is being built (config, frame ids, geometries, split mode, batch size).
- ``batches/<first>_<last>.<geometry>.arrow``: the encoded examples of one batch (Arrow IPC file).
- ``batches/<first>_<last>.json``: the batch record (per frame: built or skipped and why, condition,
  classes, label pixel counts, sha256 of its input files). Written last: a batch is done iff its
  record exists, and every file is written to a temporary name and ``os.replace``-d, so a killed
  build never leaves a half-written file that a resume would take as done.
- ``figures/<frame>.png``: pipeline figures of the first few planned frames.

Batches are a function of the plan only, so results do not depend on ``--num-proc`` or ``--shard``;
:mod:`.hub` turns the batch files into the final dataset folder.
"""

from __future__ import annotations

import io
import json
import multiprocessing
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import pyarrow as pa

from ..config import ZodBuildConfig, canonical_json, parse_config
from ..predictors import make_predictor
from ..sources.zod import ZodSource
from ..stats import label_pixel_counts
from .figures import encode_png, pipeline_figure
from ..hashing import sha256_file
from .manifest import dump_json, write_atomic
from .zod_sam import build_fingerprint, class_ids_present, encode_example, generate_frames, zod_sam_features

WORK_DIR = "_work"
PLAN_NAME = "plan.json"
FIGURE_FRAMES = 3


class BuildError(RuntimeError):
    """A build cannot go on (bad output folder, incompatible plan, missing shard); one-line message."""


@dataclass(frozen=True)
class BuildPlan:
    """Everything that fixes a build's output.

    Attributes:
        config: canonical JSON of the :class:`ZodBuildConfig`.
        fingerprint: :func:`.zod_sam.build_fingerprint` of the config (includes the package version).
        frame_ids: planned frame ids, sorted.
        geometries: configs to write (``frames-768``, ``frames-384``).
        split_mode: ``curated`` (the shipped lists) or ``stratified`` (:func:`..splits.stratified_split`).
        synthetic: whether the frames come from the embedded synthetic tree.
        batch_frames: frames per committed batch.
        inputs: inputs read outside the frames (the ZOD index), path relative to the root -> sha256.
        weights: predictor weights read (the SAM checkpoint), absolute path -> sha256.
    """

    config: str
    fingerprint: str
    frame_ids: tuple[str, ...]
    geometries: tuple[str, ...]
    split_mode: str
    synthetic: bool
    batch_frames: int
    inputs: dict[str, str] = field(default_factory=dict)
    weights: dict[str, str] = field(default_factory=dict)

    @property
    def build_config(self) -> ZodBuildConfig:
        return parse_config(ZodBuildConfig, json.loads(self.config), origin="plan")

    @property
    def figure_frames(self) -> tuple[str, ...]:
        return self.frame_ids[:FIGURE_FRAMES]

    def batches(self) -> list[tuple[str, ...]]:
        """The planned frame batches, in frame order."""
        ids, size = self.frame_ids, self.batch_frames
        return [ids[i : i + size] for i in range(0, len(ids), size)]

    def shard_batches(self, index: int, count: int) -> list[tuple[str, ...]]:
        """Shard ``index`` of ``count``: a contiguous, disjoint slice of the batches (all shards cover all)."""
        batches = self.batches()
        return batches[index * len(batches) // count : (index + 1) * len(batches) // count]

    def to_json(self) -> bytes:
        return dump_json(asdict(self))

    @classmethod
    def from_file(cls, path: Path) -> "BuildPlan":
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            data["frame_ids"] = tuple(data["frame_ids"])
            data["geometries"] = tuple(data["geometries"])
            return cls(**data)
        except (OSError, ValueError, TypeError, KeyError) as error:
            raise BuildError(f"unreadable build plan {path}: {error}") from None


def make_plan(
    config: ZodBuildConfig, frame_ids: Iterable[str], geometries: Sequence[str], *, split_mode: str, synthetic: bool, batch_frames: int = 4
) -> BuildPlan:
    """A :class:`BuildPlan` for ``frame_ids`` (sorted and de-duplicated)."""
    if batch_frames < 1:
        raise ValueError(f"batch_frames must be >= 1, got {batch_frames}")
    return BuildPlan(
        config=canonical_json(config),
        fingerprint=build_fingerprint(config),
        frame_ids=tuple(sorted(set(frame_ids))),
        geometries=tuple(geometries),
        split_mode=split_mode,
        synthetic=synthetic,
        batch_frames=batch_frames,
    )


def batch_stem(batch: Sequence[str]) -> str:
    return f"{batch[0]}_{batch[-1]}"


def done_batches(work: Path) -> set[str]:
    """Stems of the batches of ``work`` whose record has been committed."""
    folder = work / "batches"
    return {p.name[: -len(".json")] for p in folder.glob("*.json")} if folder.is_dir() else set()


def read_batch_table(work: Path, stem: str, geometry: str) -> pa.Table:
    """The encoded examples of a committed batch for ``geometry``."""
    with pa.OSFile(str(work / "batches" / f"{stem}.{geometry}.arrow"), "rb") as source:
        return pa.ipc.open_file(source).read_all()


def read_batch_records(work: Path, stem: str) -> list[dict]:
    """The per-frame records of a committed batch."""
    return json.loads((work / "batches" / f"{stem}.json").read_text(encoding="utf-8"))


def _relative_to(path: str | None, root: Path) -> str | None:
    """``path`` relative to ``root`` (POSIX) when it lies under it, else as given; None stays None."""
    if path is None:
        return None
    relative = os.path.relpath(os.path.abspath(path), os.path.abspath(root))
    return Path(path).as_posix() if relative.startswith("..") else Path(relative).as_posix()


class BatchWorker:
    """Processes batches of one plan: owns a :class:`ZodSource` and its own predictor (one per process)."""

    def __init__(self, plan: BuildPlan, zod_root: str | Path, work: str | Path):
        self.plan = plan
        self.config = plan.build_config
        self.root = Path(zod_root)
        self.work = Path(work)
        self.source = ZodSource(self.root, self.config.source, self.config.lidar)
        self.predictor = make_predictor(self.config.predictor)
        self.features = zod_sam_features()

    def run(self, batch: Sequence[str]) -> int:
        """Process and commit one batch; returns its number of frames."""
        rows: dict[str, list[dict]] = {g: [] for g in self.plan.geometries}
        records = []
        outcomes = generate_frames(self.source.read, batch, self.config, self.predictor, self.plan.geometries)
        for outcome in outcomes:
            if outcome.error is not None:
                records.append(
                    {
                        "frame_id": outcome.frame_id,
                        "status": "skipped",
                        "reason": outcome.error.reason,
                        "file": _relative_to(outcome.error.path, self.root),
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
                }
            )
            for geometry, example in outcome.examples.items():
                rows[geometry].append(encode_example(self.features, example))
            if outcome.frame_id in self.plan.figure_frames:
                figure = pipeline_figure(outcome.frame, outcome.annotation, first["sam_label"], self.config.prompts.class_map)
                write_atomic(self.work / "figures" / f"{outcome.frame_id}.png", encode_png(figure))
        stem = batch_stem(batch)
        schema = self.features.arrow_schema
        for geometry, geometry_rows in rows.items():
            buffer = io.BytesIO()
            with pa.ipc.new_file(buffer, schema) as writer:
                writer.write_table(pa.Table.from_pylist(geometry_rows, schema=schema))
            write_atomic(self.work / "batches" / f"{stem}.{geometry}.arrow", buffer.getvalue())
        write_atomic(self.work / "batches" / f"{stem}.json", dump_json(records))
        return len(batch)


_WORKER: BatchWorker | None = None


def _init_worker(plan: BuildPlan, zod_root: str, work: str, threads: int) -> None:
    global _WORKER
    import cv2

    cv2.setNumThreads(threads)
    if plan.build_config.predictor.backend == "sam":  # only SAM needs torch: box/GrabCut workers never import it
        import torch

        torch.set_num_threads(threads)
    _WORKER = BatchWorker(plan, zod_root, work)


def _run_in_worker(batch: tuple[str, ...]) -> int:
    assert _WORKER is not None, "worker not initialised"
    return _WORKER.run(batch)


def run_batches(
    plan: BuildPlan,
    zod_root: str | Path,
    work: str | Path,
    batches: Sequence[tuple[str, ...]],
    *,
    num_proc: int = 1,
    on_progress: Callable[[int], None] = lambda frames: None,
) -> None:
    """Process ``batches`` (skipping committed ones) in ``num_proc`` processes, each with its own predictor.

    ``on_progress(frames)`` is called in this process after each committed batch.
    """
    work = Path(work)
    finished = done_batches(work)
    todo = [b for b in batches if batch_stem(b) not in finished]
    on_progress(sum(len(b) for b in batches) - sum(len(b) for b in todo))
    if not todo:
        return
    if num_proc <= 1:
        worker = BatchWorker(plan, zod_root, work)
        for batch in todo:
            on_progress(worker.run(batch))
        return
    threads = max(1, (os.cpu_count() or 1) // num_proc)
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload([__name__])
    with context.Pool(num_proc, initializer=_init_worker, initargs=(plan, str(zod_root), str(work), threads)) as pool:
        for frames in pool.imap_unordered(_run_in_worker, todo):
            on_progress(frames)
