"""``zod-sam eval``: score a predictions folder or a model-zoo model on a built split -> a result record.

Both routes feed one :class:`~.evaluator.SegmentationEvaluator` built from the preset, with the split's
target column as dataset ids (docs/method.md section 9), and produce an
:class:`~zod_sam_dataset.records.EvaluationRecord`:

- :func:`score_predictions`: the folder's PNGs (:mod:`.predictions`) and the targets are decoded and
  counted (:meth:`~.evaluator.SegmentationEvaluator.count`) by a thread pool (OpenCV releases the GIL);
  the main thread only adds the chunks' matrices.
- :func:`score_model`: batch inference over a ``DataLoader`` on
  :func:`~zod_sam_dataset.reading.with_torch_images` with the weights' own input transforms, bf16
  autocast on CUDA; ``save_to`` writes every prediction in the predictions-folder format, so scoring
  those files gives the same record scores.

:func:`evaluate_split` scores every frame, or (``frames_scored="clft-reference"``, :mod:`.reference`)
only the frames the authors' CLFT test scores, and records which (:class:`~zod_sam_dataset.records.FrameSelection`).
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

import datasets
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.data import DataLoader, Dataset

from ..builders.recipes import dataset_of
from ..devices import check_device
from ..deprecation import renamed_keywords
from ..errors import ZodSamError
from ..geometry_names import dataset_geometry
from ..metrics import Protocol
from ..model_zoo.weights_meta import Transforms
from ..png import PngError, decode_png
from ..reading import condition_names, manifest_sha256, open_split, with_torch_images
from ..records import DatasetRef, EvaluationRecord, FrameSelection, Source, environment
from ..taxonomy import TrainingPreset
from .evaluator import BatchCounts, SegmentationEvaluator, predicted_classes
from .predictions import check_complete, prediction_path, predictions_digest, read_prediction, write_prediction
from .reference import FRAMES_SCORED, REFERENCE_BATCH_SIZE, published_test_lists, reference_frames

#: Label columns a split can be scored against: ZOD-SAM's, then Iseauto-SAM's.
TARGETS: tuple[str, ...] = ("camera_label", "sam_label", "lidar_label", "refined_label", "manual_label")
#: Image column of each model input.
INPUT_COLUMNS = {"rgb": "image", "lidar": "lidar_image"}
#: DataLoader workers of the model route on CUDA (default).
CUDA_WORKERS = 4
#: Frames decoded per task of the predictions route (small: the last tasks of a split keep every thread busy).
CHUNK = 4


class EvaluationError(ZodSamError, ValueError):
    """An evaluation that cannot run as asked (unknown target, model/preset mismatch, ...)."""


@dataclass(frozen=True)
class EvalSplit:
    """A built split opened for scoring.

    Attributes:
        path, geometry, split, target: what :func:`open_eval_split` was given.
        dataset: the ``datasets`` split.
        frame_ids, conditions: per example, in dataset order (condition names, whatever the column type).
        size: (H, W) of the target label maps.
        manifest_sha256: sha256 of the folder's manifest.json (None when it has none).
    """

    path: Path
    geometry: str
    split: str
    target: str
    dataset: datasets.Dataset
    frame_ids: list[str]
    conditions: list[str]
    size: tuple[int, int]
    manifest_sha256: str | None

    def subset(self, indices: Sequence[int]) -> EvalSplit:
        """The same split restricted to the rows ``indices`` (in that order)."""
        return replace(self, dataset=self.dataset.select(indices), frame_ids=[self.frame_ids[i] for i in indices],
                       conditions=[self.conditions[i] for i in indices])

    def reference(self) -> DatasetRef:
        """The record's ``dataset`` entry."""
        return DatasetRef(path=str(self.path.resolve()), geometry=self.geometry, split=self.split, target=self.target,
                          manifest_sha256=self.manifest_sha256)


@renamed_keywords(config="geometry")
def open_eval_split(
    path: str | os.PathLike, geometry: str = "frames-384", split: str = "test", target: str = "camera_label",
    cache_dir: str | None = None,
) -> EvalSplit:
    """Open ``split`` of the ``geometry`` of a built folder for scoring against ``target`` (the keyword
    ``config=`` is a deprecated spelling of ``geometry=``)."""
    if target not in TARGETS:
        raise EvaluationError(f"unknown target {target!r}; known: {', '.join(TARGETS)}")
    geometry = dataset_geometry(path, geometry)  # a default name: the folder's config of its kind (recorded by its name)
    dataset = open_split(path, geometry, split, cache_dir=cache_dir)
    if not len(dataset):
        raise EvaluationError(f"{path} ({geometry}): split {split!r} has no frames")
    if target not in dataset.column_names:
        present = [c for c in TARGETS if c in dataset.column_names]
        raise EvaluationError(f"{path} ({geometry}/{split}) has no {target!r} column; its label columns: {', '.join(present)}")
    first = with_torch_images(dataset.select(range(1)), [target])[0][target]
    return EvalSplit(
        path=Path(path), geometry=geometry, split=split, target=target, dataset=dataset,
        frame_ids=list(dataset["frame_id"]), conditions=condition_names(dataset),
        size=tuple(first.shape[-2:]), manifest_sha256=manifest_sha256(path),
    )


def _chunks(count: int, size: int) -> list[range]:
    return [range(start, min(start + size, count)) for start in range(0, count, size)]


def _prefetched(pool: ThreadPoolExecutor, load: Callable, items: Iterable, depth: int) -> Iterator:
    """``load(item)`` for each item in order, with up to ``depth`` items loading on ``pool`` ahead of the consumer."""
    pending: deque[Future] = deque()
    for item in items:
        pending.append(pool.submit(load, item))
        if len(pending) > depth:
            yield pending.popleft().result()
    while pending:
        yield pending.popleft().result()


def _progress(iterable: Iterable, total: int, enabled: bool, unit: str) -> Iterable:
    if not enabled:
        return iterable
    from tqdm import tqdm

    return tqdm(iterable, total=total, unit=unit, desc="evaluating", dynamic_ncols=True)


def score_predictions(
    data: EvalSplit, folder: str | os.PathLike, evaluator: SegmentationEvaluator, *, threads: int = 2, progress: bool = False
) -> str:
    """Add every frame of ``data`` as predicted in ``folder`` to ``evaluator``; returns the predictions sha256.

    Raises :class:`~.predictions.PredictionsError` naming the file for a missing frame, a wrong size or
    format, or a value outside the evaluator's classes, before anything is returned.
    """
    check_complete(folder, data.frame_ids)
    cells = data.dataset.select_columns([data.target]).cast_column(data.target, datasets.Image(decode=False))

    def target(index: int, cell: dict | None) -> np.ndarray:
        try:
            return decode_png(None if cell is None else cell["bytes"])
        except PngError as error:
            raise EvaluationError(f"{data.path} ({data.geometry}/{data.split}) frame {data.frame_ids[index]}: {data.target}: {error}") from None

    def load(indices: range) -> tuple[BatchCounts, list[str]]:
        """Decode and count one chunk (in a loader thread: decoding and counting release the GIL)."""
        targets = [target(i, cell) for i, cell in zip(indices, cells[indices.start : indices.stop][data.target])]
        read = [read_prediction(folder, data.frame_ids[i], data.size, evaluator.num_classes) for i in indices]
        counts = evaluator.count(np.stack([p for p, _ in read]), np.stack(targets), [data.conditions[i] for i in indices])
        return counts, [d for _, d in read]

    digests: list[tuple[str, str]] = []
    chunks = _chunks(len(data.frame_ids), CHUNK)
    with ThreadPoolExecutor(max_workers=threads) as pool:
        loaded = _progress(_prefetched(pool, load, chunks, depth=threads), len(chunks), progress, "chunk")
        for indices, (counts, file_digests) in zip(chunks, loaded):
            evaluator.add(counts)
            digests += zip((data.frame_ids[i] for i in indices), file_digests)
    return predictions_digest(digests)


class EvalFrames(Dataset):
    """Examples of a split as ``{"index", "label" (1, H, W) uint8, <modality>: (3, H, W) uint8}``;
    a ``DataLoader`` batch is read with one Arrow take (:class:`~zod_sam_dataset.reading.TorchRows`)
    per part when ``pool`` (a thread pool of ``parts`` threads) is given, else with one take in the
    calling thread. With a pool, a batch's PNGs decode on every core at once (OpenCV releases the GIL)
    instead of on one core while the others wait."""

    def __init__(self, data: EvalSplit, modalities: Sequence[str], pool: ThreadPoolExecutor | None = None, parts: int = 1) -> None:
        self.columns = {m: INPUT_COLUMNS[m] for m in modalities} | {"label": data.target}
        self.rows = with_torch_images(data.dataset, list(self.columns.values()))
        self.frame_ids = data.frame_ids
        self.pool, self.parts = pool, parts

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, index: int) -> dict:
        return self.__getitems__([index])[0]

    def __getitems__(self, indices: Sequence[int]) -> list[dict]:
        if self.pool is None:
            rows = self.rows.__getitems__(indices)
        else:
            parts = np.array_split(np.asarray(indices), min(len(indices), self.parts))
            rows = [row for part in self.pool.map(self.rows.__getitems__, parts) for row in part]
        for index, row in zip(indices, rows):
            missing = [column for column in self.columns.values() if row[column] is None]
            if missing:
                raise EvaluationError(f"frame {self.frame_ids[index]} has no {', '.join(missing)}: it cannot be evaluated")
        return [{"index": i} | {role: row[column] for role, column in self.columns.items()} for i, row in zip(indices, rows)]


def _write_predictions(folder: Path, frame_ids: Sequence[str], predictions: np.ndarray) -> None:
    for frame_id, prediction in zip(frame_ids, predictions):
        write_prediction(folder, frame_id, prediction)


def score_model(
    data: EvalSplit,
    model: nn.Module,
    evaluator: SegmentationEvaluator,
    *,
    modalities: Sequence[str],
    transforms: Transforms,
    device: torch.device | str = "cpu",
    batch_size: int = 8,
    num_workers: int | None = None,
    save_to: str | os.PathLike | None = None,
    progress: bool = False,
) -> None:
    """Run ``model`` over every frame of ``data`` and add its argmax predictions to ``evaluator``.

    Args:
        modalities: the model's inputs ("rgb", "lidar").
        transforms: its input transforms; logits of another size than the labels are resized
            (bilinear) to them before the argmax.
        device: where the model runs (bf16 autocast on CUDA); the matrices accumulate there too.
        num_workers: DataLoader worker processes decoding the next batches while the model runs
            (None: :data:`CUDA_WORKERS` on CUDA; 0 on the CPU, where the forward pass takes every core
            and a decoding worker beside it slows it down more than it saves: there each batch is
            decoded between forward passes by one thread per torch thread).
        save_to: folder to write each prediction to as ``<frame_id>.png`` (created).
    """
    device = torch.device(device)
    if num_workers is None:
        num_workers = CUDA_WORKERS if device.type == "cuda" else 0
    model = model.eval().to(device)
    if save_to is not None:
        for frame_id in data.frame_ids:  # before any work: an id that cannot name a file in save_to is refused
            prediction_path(save_to, frame_id)
        Path(save_to).mkdir(parents=True, exist_ok=True)
    threads = torch.get_num_threads()
    with ThreadPoolExecutor(max_workers=threads) as decoders, ThreadPoolExecutor(max_workers=1) as writer, torch.inference_mode():
        frames = EvalFrames(data, modalities, pool=None if num_workers else decoders, parts=threads)
        loader = DataLoader(frames, batch_size=batch_size, num_workers=num_workers, pin_memory=device.type == "cuda")
        pending: list[Future] = []
        for batch in _progress(loader, len(loader), progress, "batch"):
            inputs = {m: transforms.prepare(m, batch[m].to(device, non_blocking=True)) for m in modalities}
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=device.type == "cuda"):
                output = model(**inputs)
            if output.shape[-2:] != data.size:  # NCHW first: faster, and the same values whatever the model's output layout
                output = F.interpolate(output.float().contiguous(), size=data.size, mode="bilinear", align_corners=False)
            prediction = predicted_classes(output).to(torch.uint8)  # class indices < 256: the fast histogram path
            indices = batch["index"].tolist()
            evaluator.process(prediction, batch["label"], [data.conditions[i] for i in indices])
            if save_to is not None:
                frame_ids = [data.frame_ids[i] for i in indices]
                pending.append(writer.submit(_write_predictions, Path(save_to), frame_ids, prediction.cpu().numpy()))
        for future in pending:
            future.result()


def make_evaluator(preset: str | TrainingPreset, protocol: Protocol) -> SegmentationEvaluator:
    """An evaluator taking dataset ids; ``EvaluationError`` for an unknown preset or protocol."""
    try:
        return SegmentationEvaluator.from_preset(preset, protocol)
    except (KeyError, ValueError) as error:
        raise EvaluationError(str(error).strip("'\"")) from None


@renamed_keywords(config="geometry")
def evaluate_split(
    dataset: str | os.PathLike,
    *,
    geometry: str = "frames-384",
    split: str = "test",
    target: str = "camera_label",
    preset: str = "zod-baseline",
    protocol: Protocol = "clft",
    predictions: str | os.PathLike | None = None,
    model: str | None = None,
    weights: str | None = None,
    mode: str | None = None,
    device: str = "cpu",
    batch_size: int = 8,
    num_workers: int | None = None,
    save_predictions: str | os.PathLike | None = None,
    frames_scored: str = "all",
    reference_batch_size: int = REFERENCE_BATCH_SIZE,
    progress: bool = False,
    cache_dir: str | None = None,
) -> EvaluationRecord:
    """The whole of ``zod-sam eval``: exactly one of ``predictions`` (a folder) or ``model`` (an entry point).

    ``frames_scored``: ``all`` (every frame of the split) or ``clft-reference`` (:mod:`.reference`: the
    frames the authors' test_clft.py scores with batches of ``reference_batch_size``; only those are
    read, run through the model and saved, and the record names the others). ``geometry``: the dataset
    config scored (``frames-384``, ``frames-768``); the keyword ``config=`` is a deprecated spelling of it.
    """
    if frames_scored not in FRAMES_SCORED:
        raise EvaluationError(f"unknown --frames-scored {frames_scored!r}; known: {', '.join(FRAMES_SCORED)}")
    if (predictions is None) == (model is None):
        raise EvaluationError("give exactly one of a predictions folder or a model")
    if save_predictions is not None and model is None:
        raise EvaluationError("--save-predictions needs --model")
    if model is not None:
        check_device(device)  # before the split is opened: a device the machine lacks is one line, not a traceback
    evaluator = make_evaluator(preset, protocol)
    data = open_eval_split(dataset, geometry, split, target, cache_dir=cache_dir)
    kind = dataset_of(dataset, data.dataset.column_names).taxonomy
    if evaluator.preset.dataset != kind:
        raise EvaluationError(f"preset {preset!r} maps {evaluator.preset.dataset} label ids, but {dataset} is a {kind} build: "
                              f"use a {kind}-* preset (e.g. {kind}-baseline)")
    data, selection = select_frames(data, kind, frames_scored, reference_batch_size)
    if predictions is not None:
        digest = score_predictions(data, predictions, evaluator, progress=progress)
        source = Source(kind="predictions", name=Path(predictions).resolve().name, predictions_sha256=digest)
    else:
        from ..model_zoo.loading import load_zoo_model

        zoo = load_zoo_model(model, preset=evaluator.preset, image_size=data.size[0], weights=weights, mode=mode)
        score_model(data, zoo.model, evaluator, modalities=zoo.modalities, transforms=zoo.transforms, device=device,
                    batch_size=batch_size, num_workers=num_workers, save_to=save_predictions, progress=progress)
        source = Source(kind="model", name=model, weights_sha256=zoo.weights_sha256)
    return build_record(data, evaluator, source, device=device if model is not None else "cpu", frame_selection=selection)


def select_frames(data: EvalSplit, kind: str, frames_scored: str, batch_size: int) -> tuple[EvalSplit, FrameSelection]:
    """``data`` restricted to the frames ``frames_scored`` scores, and the record's account of them.

    ``kind`` ("zod" or "iseauto") picks the published test lists whose order ``clft-reference`` follows.
    Raises :class:`EvaluationError` when no condition has a complete batch.
    """
    if frames_scored == "all":
        return data, FrameSelection()
    if batch_size < 1:
        raise EvaluationError(f"the reference batch size must be positive, got {batch_size}")
    chosen = reference_frames(data.frame_ids, data.conditions, batch_size, published_test_lists(kind))
    if not chosen.kept:
        raise EvaluationError(f"{data.path} ({data.geometry}/{data.split}): no condition has {batch_size} frames, so "
                              f"--frames-scored clft-reference (batch {batch_size}) would score nothing")
    selection = FrameSelection(mode="clft-reference", batch_size=batch_size, order=chosen.order, dropped=chosen.dropped)
    return data.subset(chosen.kept), selection


def build_record(
    data: EvalSplit, evaluator: SegmentationEvaluator, source: Source, *, device: str,
    frame_selection: FrameSelection | None = None,
) -> EvaluationRecord:
    """The result record of a filled evaluator (``device``: where the scoring ran, for ``environment``;
    ``frame_selection``: which frames of the split ``data`` holds, default every one)."""
    scores = evaluator.evaluate()
    where = str(device)
    if torch.device(device).type == "cuda":
        where += f" ({torch.cuda.get_device_name(torch.device(device))})"
    return EvaluationRecord(
        protocol=evaluator.protocol, classes=list(evaluator.class_names), preset=evaluator.preset.name,
        source=source, dataset=data.reference(), frame_selection=frame_selection or FrameSelection(),
        groups=scores["groups"], overall=scores["overall"],
        environment=environment(where),
    )

