"""The resumable, parallel part of a build: a plan, frame batches and their atomically committed results.

Layout under ``<OUT>/_work/``:

- ``plan.json``: what is being built (config, frame ids, geometries, split mode, batch size): the
  build's identity, free of run-time settings and paths.
- ``runtime.json``: how the latest run of this folder ran (device, processes, shard),
  recorded in the manifest.
- ``batches/<first>_<last>.<geometry>.arrow``: the encoded examples of one batch (Arrow IPC file).
- ``batches/<first>_<last>.json``: the batch record (per frame: built or skipped and why, condition,
  classes, label pixel counts, sha256 of its input files). Written last: a batch is done iff its
  record exists, and every file is written to a temporary name and ``os.replace``-d, so a killed
  build never leaves a half-written file that a resume would take as done.
- ``figures/<frame>.png``: pipeline figures of the first few planned frames.

Batches are a function of the plan only, so results do not depend on ``--num-proc`` or ``--shard``;
:mod:`.folder` turns the batch files into the final dataset folder. :class:`BuildWorkers` runs the batch
tasks (and then the Parquet shard tasks) on forkserver processes that import neither ``datasets`` nor,
for box and GrabCut builds, torch.
"""

from __future__ import annotations

import hashlib
import io
import json
import multiprocessing
import os
import threading
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import pyarrow as pa

from ..atomic import write_atomic
from ..config import build_config_class, identity_dict, parse_config, with_runtime
from ..errors import ZodSamError
from ..paths import file_name
from .examples import examples_table
from .manifest import build_fingerprint, dump_json

WORK_DIR = "_work"
#: Frames per committed batch: the resume unit and a process's unit of work. Small, so that little work
#: is redone after a kill and the processes end together (the last batch runs alone); the per-batch
#: cost (two Arrow files and a record) is small next to a frame's.
DEFAULT_BATCH_FRAMES = 2
PLAN_NAME = "plan.json"
RUNTIME_NAME = "runtime.json"
FIGURE_FRAMES = 3


class BuildError(ZodSamError, RuntimeError):
    """A build cannot go on (bad output folder, incompatible plan, missing shard); one-line message."""


@dataclass(frozen=True)
class BuildPlan:
    """Everything that fixes a build's output, and nothing else (no paths, no run-time settings).

    Attributes:
        config: canonical JSON of the build config (its ``dataset`` field names the recipe) without its run-time fields
            (:func:`..config.identity_dict`).
        fingerprint: :func:`.manifest.build_fingerprint` of the config and weights (includes the package version).
        frame_ids: planned frame ids, sorted.
        geometries: configs to write (``frames-768``, ``frames-384``).
        split_mode: ``curated`` (the shipped lists) or ``stratified`` (:func:`..splits.stratified_split`).
        synthetic: whether the frames come from the embedded synthetic tree.
        batch_frames: frames per committed batch.
        inputs: inputs read outside the frames (the ZOD index), path relative to the root -> sha256.
        weights: predictor weights read, by role (``sam_checkpoint``) -> sha256 of the file's content.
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

    def __post_init__(self) -> None:
        """Refuse ids that cannot name the files made from them (batch files, figures, predictions):
        whatever a plan holds, :func:`batch_stem` and :func:`figure_name` stay inside their folder."""
        for frame_id in self.frame_ids:
            file_name(frame_id)
        for batch in self.batches():
            batch_stem(batch)

    @property
    def build_config(self):
        """The config, of its dataset's class (:func:`..config.build_config_class`; run-time fields at
        their defaults: see :meth:`run_config`)."""
        data = json.loads(self.config)
        return parse_config(build_config_class(data), data, origin="plan")

    def run_config(self, runtime: dict):
        """The config with the run-time fields of ``runtime`` (:func:`..config.runtime_dict` data)."""
        data = with_runtime(json.loads(self.config), runtime)
        return parse_config(build_config_class(data), data, origin="plan + run-time settings")

    @property
    def dataset(self) -> str:
        """The dataset the plan builds: its config's ``dataset`` (``zod-sam`` in plans made before configs carried one)."""
        return json.loads(self.config).get("dataset", "zod-sam")

    @property
    def identity(self) -> str:
        """sha256 of everything but the batch size: equal identities build the same dataset."""
        data = {k: v for k, v in asdict(self).items() if k != "batch_frames"}
        return hashlib.sha256(dump_json(data)).hexdigest()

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
    config,
    frame_ids: Iterable[str],
    geometries: Sequence[str],
    *,
    split_mode: str,
    synthetic: bool,
    batch_frames: int = DEFAULT_BATCH_FRAMES,
    inputs: dict[str, str] | None = None,
    weights: dict[str, str] | None = None,
) -> BuildPlan:
    """A :class:`BuildPlan` of the build ``config`` (any dataset's) for ``frame_ids`` (sorted and
    de-duplicated); ``inputs``/``weights`` as in BuildPlan.

    ``batch_frames`` is rounded up to a multiple of the predictor's ``encoder_batch``, so that the frames
    sharing an encoder forward (:func:`.examples.read_in_groups`, within a batch) are the same chunks of
    the frame list however the batches fall.
    """
    if batch_frames < 1:
        raise ValueError(f"batch_frames must be >= 1, got {batch_frames}")
    group = getattr(config.predictor, "encoder_batch", 1)
    batch_frames = -(-batch_frames // group) * group
    weights = dict(sorted((weights or {}).items()))
    return BuildPlan(
        config=json.dumps(identity_dict(config), sort_keys=True, separators=(",", ":"), ensure_ascii=True),
        fingerprint=build_fingerprint(config, weights),
        frame_ids=tuple(sorted(set(frame_ids))),
        geometries=tuple(geometries),
        split_mode=split_mode,
        synthetic=synthetic,
        batch_frames=batch_frames,
        inputs=dict(sorted((inputs or {}).items())),
        weights=weights,
    )


def batch_stem(batch: Sequence[str]) -> str:
    """``<first id>_<last id>``: the stem of a batch's files; UnsafeNameError (:func:`..paths.file_name`)
    when it cannot name a file."""
    return file_name(f"{batch[0]}_{batch[-1]}", what="batch")


def figure_name(frame_id: str) -> str:
    """``<frame id>.png``: the file name of a frame's pipeline figure; UnsafeNameError when the id cannot name a file."""
    return file_name(frame_id, ".png")


def done_batches(work: Path) -> set[str]:
    """Stems of the batches of ``work`` whose record has been committed."""
    folder = work / "batches"
    return {p.name[: -len(".json")] for p in folder.glob("*.json")} if folder.is_dir() else set()


def read_batch_records(work: Path, stem: str) -> list[dict]:
    """The per-frame records of a committed batch."""
    return json.loads((work / "batches" / f"{stem}.json").read_text(encoding="utf-8"))


def relative_path(path: str | None, root: Path) -> str | None:
    """``path`` relative to ``root`` (POSIX) when it lies under it, else as given; None stays None."""
    if path is None:
        return None
    relative = os.path.relpath(os.path.abspath(path), os.path.abspath(root))
    return Path(path).as_posix() if relative.startswith("..") else Path(relative).as_posix()


def commit_batch(work: Path, schema: pa.Schema, batch: Sequence[str], rows: dict[str, list[dict]], records: list[dict]) -> None:
    """Commit one batch: the Arrow file of each geometry's (unencoded) rows, then the frame records,
    written last, so the batch counts as done only once everything is in place."""
    stem = batch_stem(batch)
    for geometry, examples in rows.items():
        buffer = io.BytesIO()
        with pa.ipc.new_file(buffer, schema) as writer:
            writer.write_table(examples_table(examples, schema))
        write_atomic(work / "batches" / f"{stem}.{geometry}.arrow", buffer.getvalue())
    write_atomic(work / "batches" / f"{stem}.json", dump_json(records))


@dataclass(frozen=True)
class BatchContext:
    """What a worker process needs to run batches of one build; sent along with every batch task.

    Attributes:
        plan_file: the build's ``plan.json`` (read once per worker).
        root: the source tree.
        work: the build's work folder.
        schema: the Arrow schema of the rows (the recipe's ``rows_schema()``, made by the caller
            so that workers need not import ``datasets``).
        runtime: canonical JSON of the config's run-time fields (:func:`..config.runtime_dict`: the
            checkpoint's path, the device ...), which the plan leaves out.
        worker: the dataset's batch worker class (:attr:`.recipe.DatasetRecipe.worker`, pickled by
            reference), made with (plan, root, work, schema, runtime dict); its ``run(batch)`` commits
            the batch (:func:`commit_batch`) and returns its number of frames.
    """

    plan_file: str
    root: str
    work: str
    schema: pa.Schema
    runtime: str
    worker: type


_WORKER: tuple[BatchContext, object] | None = None  # this process's worker and the context it serves


def _run_batch(task: tuple[BatchContext, tuple[str, ...]]) -> int:
    """Process one batch with this process's batch worker, made on first use of its context.

    Made here rather than in a pool initializer: an initializer that raises (say, an unreadable SAM
    checkpoint) makes ``multiprocessing.Pool`` restart the worker forever, an exception here reaches
    the caller.
    """
    global _WORKER
    context, batch = task
    if _WORKER is None or _WORKER[0] != context:
        plan = BuildPlan.from_file(Path(context.plan_file))
        _WORKER = None  # release the previous predictor before loading the next
        _WORKER = (context, context.worker(plan, context.root, context.work, context.schema, json.loads(context.runtime)))
    return _WORKER[1].run(batch)


def _limit_threads(threads: int, uses_torch: bool) -> None:
    """Pool initializer: split the CPUs between the workers (torch only imported when the build runs SAM)."""
    import cv2

    cv2.setNumThreads(threads)
    if uses_torch:
        import torch

        torch.set_num_threads(threads)


#: Modules the forkserver imports once for all workers: the batch and shard code, ZOD-SAM's batch worker
#: and the ZOD devkit (slow to import: ``zod_import`` in ``benchmarks/bench_choices.py``). Not ``datasets``:
#: workers do not need it.
WORKER_PRELOAD = (__name__, f"{__package__}.parquet", f"{__package__}.zod_worker", "zod")


class BuildWorkers:
    """Where a build's tasks run: ``num_proc`` forkserver processes, or this process when ``num_proc`` is 1.

    A context manager. Entering starts the worker processes in the background, so they start while
    the caller plans the build; :meth:`map` and :meth:`map_unordered` wait for them and run batch
    tasks (:func:`run_batches`) and Parquet shard tasks (:func:`.folder.assemble`) on the same processes.
    ``uses_torch``: the build runs the SAM predictor (its workers set torch's thread count).
    """

    def __init__(self, num_proc: int = 1, *, uses_torch: bool = False):
        self.num_proc = num_proc
        self.uses_torch = uses_torch
        self._pool = None
        self._starting: threading.Thread | None = None
        self._start_error: BaseException | None = None

    def __enter__(self) -> "BuildWorkers":
        if self.num_proc > 1:
            self._starting = threading.Thread(target=self._start, name="zod-sam-workers", daemon=True)
            self._starting.start()
        return self

    def _start(self) -> None:
        threads = max(1, (os.cpu_count() or 1) // self.num_proc)
        context = multiprocessing.get_context("forkserver")  # fork after pyarrow/torch/tqdm threads can deadlock
        context.set_forkserver_preload(list(WORKER_PRELOAD))
        try:
            self._pool = context.Pool(self.num_proc, initializer=_limit_threads, initargs=(threads, self.uses_torch))
        except BaseException as error:  # re-raised in the caller's thread by _ready
            self._start_error = error

    def _ready(self):
        if self._starting is not None:
            self._starting.join()
            self._starting = None
        if self._start_error is not None:
            raise self._start_error
        return self._pool

    def __exit__(self, *exc) -> None:
        global _WORKER
        if self.num_proc <= 1:
            _WORKER = None  # free this process's predictor
            return
        if self._starting is not None:
            self._starting.join()
        if self._pool is not None:  # every result is in: stop the idle workers, as Pool's own __exit__ does
            self._pool.terminate()
            self._pool.join()
            self._pool = None

    def call(self, function: Callable, *args):
        """``function(*args)`` in a worker process (in this one when ``num_proc`` is 1); its exception is raised here."""
        return function(*args) if self.num_proc <= 1 else self._ready().apply(function, args)

    def map(self, function: Callable, tasks: Iterable) -> Iterator:
        """``function`` over ``tasks``, results in task order."""
        return map(function, tasks) if self.num_proc <= 1 else self._ready().imap(function, tasks)

    def map_unordered(self, function: Callable, tasks: Iterable) -> Iterator:
        """``function`` over ``tasks``, results as they finish."""
        return map(function, tasks) if self.num_proc <= 1 else self._ready().imap_unordered(function, tasks)


def run_batches(
    workers: BuildWorkers,
    context: BatchContext,
    batches: Sequence[tuple[str, ...]],
    *,
    on_progress: Callable[[int], None] = lambda frames: None,
) -> None:
    """Process ``batches`` of ``context``'s build (skipping committed ones) on ``workers``.

    Each process has its own predictor. ``on_progress(frames)`` is called in this process after each
    committed batch.
    """
    finished = done_batches(Path(context.work))
    todo = [b for b in batches if batch_stem(b) not in finished]
    on_progress(sum(len(b) for b in batches) - sum(len(b) for b in todo))
    for frames in workers.map_unordered(_run_batch, [(context, b) for b in todo]):
        on_progress(frames)
