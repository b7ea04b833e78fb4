"""Evaluation result records: the versioned JSON other tools read, its tables, leaderboards and model-index.

A record (:class:`EvaluationRecord`, ``schema_version`` 2) holds the confusion matrices and metrics of one
scored source (a model or a predictions folder) on one built split, per condition group and pooled
(``all``), under one protocol (docs/method.md section 9). Values are fractions in [0, 1]; an undefined
value (a class with an empty union, no truth pixel, ...) is ``null``.

Schema 1 differs only in the name of the scored geometry: ``dataset.config`` (now ``dataset.geometry``).
A schema 1 record is read as its schema 2 equivalent (silently: it is a valid record of its time, and
nothing is lost), so old and new records share a leaderboard; writing it again writes schema 2.
"""

from __future__ import annotations

import json
import os
import platform
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Literal

import pydantic
from pydantic import BaseModel, ConfigDict, Field, model_validator

from .errors import ZodSamError
from .metrics import Protocol
from .version import installed_version

SCHEMA_VERSION = 2
#: Packages whose versions a record's ``environment`` lists.
ENVIRONMENT_PACKAGES = ("zod-sam-dataset", "torch", "torchvision", "timm", "datasets", "numpy", "opencv-python-headless")

Fraction = Annotated[float, Field(ge=0.0, le=1.0)]
ClassValues = dict[str, Fraction | None]


class RecordError(ZodSamError, ValueError):
    """A record file that cannot be read, or records that cannot be compared; names the file."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Source(_Strict):
    """What was scored: a model (with its weights' sha256) or a predictions folder (with a content hash)."""

    kind: Literal["model", "predictions"]
    name: str
    weights_sha256: str | None = None
    predictions_sha256: str | None = None


class DatasetRef(_Strict):
    """The built split scored: folder, geometry (the dataset config scored, ``frames-<size>``: ``frames-384``), split,
    target column and the folder's manifest sha256."""

    path: str
    geometry: str
    split: str
    target: str
    manifest_sha256: str | None


class FrameSelection(_Strict):
    """Which frames of the split were scored (docs/method.md section 9.6).

    ``all``: every frame. ``clft-reference``: the frames the authors' test_clft.py scores, per condition
    in batches of ``batch_size`` in ``order`` (``published``: the published test list's, ``dataset``: the
    split's), the last incomplete batch of each condition left out; ``dropped`` names those frames.
    """

    mode: Literal["all", "clft-reference"] = "all"
    batch_size: int | None = Field(None, ge=1)
    order: Literal["published", "dataset"] | None = None
    dropped: dict[str, list[str]] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _consistent(self) -> FrameSelection:
        reference = self.mode == "clft-reference"
        if reference != (self.batch_size is not None) or reference != (self.order is not None) or (self.dropped and not reference):
            raise ValueError("batch_size and order are set, and frames dropped, exactly when mode is clft-reference")
        return self

    def identity(self) -> str:
        """What must match for records to share a leaderboard: ``all`` or ``clft-reference, batch 8, published order``."""
        return self.mode if self.mode == "all" else f"{self.mode}, batch {self.batch_size}, {self.order} order"

    def describe(self) -> str:
        """One line: ``all frames`` or ``clft-reference, batch 8, published order: 11 frames dropped``."""
        if self.mode == "all":
            return "all frames"
        return f"{self.identity()}: {sum(len(ids) for ids in self.dropped.values())} frames dropped"


class ClftGroup(_Strict):
    """Scores of one group under the ``clft`` protocol (``iou`` etc. over the non-background classes)."""

    frames: int = Field(ge=0)
    confusion: list[list[Annotated[int, Field(ge=0)]]]
    miou: Fraction | None
    iou: ClassValues
    precision: ClassValues
    recall: ClassValues
    fwiou: Fraction | None


class StandardGroup(ClftGroup):
    """Scores of one group under the ``standard`` protocol (over all classes), with aAcc and mAcc."""

    aacc: Fraction | None
    macc: Fraction | None


class Overall(_Strict):
    """Unweighted means over the condition groups."""

    miou: Fraction | None
    iou: ClassValues


class EvaluationRecord(_Strict):
    """One evaluation: the JSON keys of the record format, schema version 2 (a schema 1 record is read
    as schema 2: :meth:`_from_schema_1`)."""

    schema_version: Literal[2] = SCHEMA_VERSION
    protocol: Protocol
    classes: list[str]
    preset: str
    source: Source
    dataset: DatasetRef
    frame_selection: FrameSelection = FrameSelection()
    groups: dict[str, StandardGroup | ClftGroup]
    overall: Overall | None
    environment: dict[str, str]

    @model_validator(mode="before")
    @classmethod
    def _from_schema_1(cls, data: object) -> object:
        """Schema 1 data as schema 2: ``dataset.config`` renamed ``dataset.geometry`` (a schema 1 record
        that already has ``geometry``, or schema 2 data with ``config``, stays as it is, for the
        validation to refuse)."""
        if not isinstance(data, dict) or data.get("schema_version") != 1 or not isinstance(data.get("dataset"), dict):
            return data
        dataset = data["dataset"]
        if "config" not in dataset or "geometry" in dataset:
            return data
        renamed = {("geometry" if key == "config" else key): value for key, value in dataset.items()}
        return {**data, "schema_version": SCHEMA_VERSION, "dataset": renamed}

    @model_validator(mode="after")
    def _consistent(self) -> EvaluationRecord:
        if "all" not in self.groups:
            raise ValueError("groups must hold 'all'")
        group_type = ClftGroup if self.protocol == "clft" else StandardGroup
        scored = self.classes[1:] if self.protocol == "clft" else self.classes
        for name, group in self.groups.items():
            if type(group) is not group_type:
                raise ValueError(f"group {name!r} does not have the {self.protocol} protocol's keys")
            if len(group.confusion) != len(self.classes) or any(len(row) != len(self.classes) for row in group.confusion):
                raise ValueError(f"group {name!r}: the confusion matrix is not {len(self.classes)}x{len(self.classes)}")
            if list(group.iou) != scored:
                raise ValueError(f"group {name!r}: iou classes {list(group.iou)} are not {scored}")
        return self

    @property
    def conditions(self) -> list[str]:
        """The condition groups (every group but ``all``), in record order."""
        return [g for g in self.groups if g != "all"]

    def headline_miou(self) -> float | None:
        """The mIoU a leaderboard ranks by: ``overall`` for ``clft`` (the paper's), else ``all``."""
        if self.protocol == "clft" and self.overall is not None:
            return self.overall.miou
        return self.groups["all"].miou

    def to_json(self) -> str:
        """The record as indented JSON (key order as defined here)."""
        return self.model_dump_json(indent=1) + "\n"


def environment(device: str) -> dict[str, str]:
    """Python, package versions (those installed of :data:`ENVIRONMENT_PACKAGES`) and the device."""
    versions = {"python": platform.python_version()}
    versions.update({p: v for p in ENVIRONMENT_PACKAGES if (v := installed_version(p)) is not None})
    versions["device"] = device
    return versions


def write_record(record: EvaluationRecord, path: str | os.PathLike) -> Path:
    """Write ``record`` as JSON to ``path`` (parent folders created); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(record.to_json(), encoding="utf-8")
    return path


def read_record(path: str | os.PathLike) -> EvaluationRecord:
    """Parse a record file; :class:`RecordError` naming the file when it is not a valid record."""
    try:
        return EvaluationRecord.model_validate_json(Path(path).read_bytes())
    except FileNotFoundError:
        raise RecordError(f"{path}: no such record file") from None
    except pydantic.ValidationError as error:
        first = error.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "record"
        raise RecordError(f"{path}: not an evaluation record (schema {SCHEMA_VERSION}): {where}: {first['msg']}") from None


def _percent(value: float | None) -> str:
    return "–" if value is None else f"{100 * value:.1f}"


def _markdown(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def format_table(record: EvaluationRecord) -> str:
    """Markdown in the layout of the paper's Table III: one row per condition (then ``overall`` for
    ``clft`` and ``all``), the scored classes' IoU and the mIoU as columns, in %."""
    classes = list(record.groups["all"].iou)
    rows = [[name, *(_percent(g.iou[c]) for c in classes), _percent(g.miou)] for name, g in record.groups.items() if name != "all"]
    if record.protocol == "clft" and record.overall is not None:
        rows.append(["overall", *(_percent(record.overall.iou[c]) for c in classes), _percent(record.overall.miou)])
    everything = record.groups["all"]
    rows.append(["all", *(_percent(everything.iou[c]) for c in classes), _percent(everything.miou)])
    title = (
        f"{record.source.name} ({record.source.kind}) on {record.dataset.geometry}/{record.dataset.split}, "
        f"target {record.dataset.target}, preset {record.preset}, protocol {record.protocol}, "
        f"{record.frame_selection.describe()}; IoU %"
    )
    return title + "\n\n" + _markdown(["condition", *classes, "mIoU"], rows)


#: What must be equal for two records to sit on one leaderboard.
COMPARABLE_KEYS: tuple[str, ...] = ("manifest_sha256", "geometry", "split", "target", "protocol", "classes", "frames scored")


def _identity(record: EvaluationRecord) -> dict[str, object]:
    dataset = record.dataset
    return {
        "manifest_sha256": dataset.manifest_sha256,
        "geometry": dataset.geometry,
        "split": dataset.split,
        "target": dataset.target,
        "protocol": record.protocol,
        "classes": record.classes,
        "frames scored": record.frame_selection.identity(),
    }


def check_comparable(records: Mapping[str, EvaluationRecord]) -> None:
    """Raise :class:`RecordError` unless every record scores the same dataset build, geometry, split,
    target, protocol, classes and frame selection (:meth:`FrameSelection.identity`; the dropped frames
    follow from it and the build) (``records``: file name -> record)."""
    items = list(records.items())
    if not items:
        raise RecordError("no records given")
    first_name, first = items[0]
    reference = _identity(first)
    for name, record in items[1:]:
        identity = _identity(record)
        for key in COMPARABLE_KEYS:
            if identity[key] != reference[key]:
                what = "dataset build (manifest sha256)" if key == "manifest_sha256" else key
                raise RecordError(
                    f"{name} cannot share a leaderboard with {first_name}: different {what} "
                    f"({identity[key]!r} vs {reference[key]!r})"
                )


def leaderboard(records: Mapping[str, EvaluationRecord]) -> str:
    """One Markdown table of comparable records (:func:`check_comparable`), best mIoU first.

    Columns: rank, source, the ranking mIoU (:meth:`EvaluationRecord.headline_miou`), the mIoU of each
    condition, then the ``all`` group's per-class IoU, in %.
    """
    check_comparable(records)
    ordered = sorted(records.values(), key=lambda r: (-(r.headline_miou() or 0.0), r.source.name))
    first = ordered[0]
    conditions = list(dict.fromkeys(c for r in ordered for c in r.conditions))
    classes = list(first.groups["all"].iou)
    ranked_by = "overall mIoU" if first.protocol == "clft" and first.overall is not None else "mIoU (all)"
    rows = []
    for rank, record in enumerate(ordered, start=1):
        groups = record.groups
        rows.append([
            str(rank),
            f"{record.source.name} ({record.source.kind})",
            _percent(record.headline_miou()),
            *(_percent(groups[c].miou) if c in groups else "–" for c in conditions),
            *(_percent(groups["all"].iou[c]) for c in classes),
        ])
    dataset = first.dataset
    title = (
        f"Leaderboard: {dataset.geometry}/{dataset.split}, target {dataset.target}, protocol {first.protocol}, "
        f"frames {first.frame_selection.identity()}, ranked by {ranked_by}; IoU % (classes: the all group)"
    )
    return title + "\n\n" + _markdown(["rank", "source", ranked_by, *conditions, *classes], rows)


def eval_results(record: EvaluationRecord, *, dataset_id: str = "zod-sam", dataset_name: str = "ZOD-SAM") -> list:
    """The record as ``huggingface_hub.EvalResult`` entries, one per defined value.

    Every group's mIoU, FW-IoU (and aAcc, mAcc), per-class IoU, precision and recall, and the
    overall means become one metric each: ``metric_config`` is the group, ``metric_name`` reads
    ``<split>/<group>/<metric>[/<class>]``; the dataset's geometry (``dataset_config``), split, target, protocol and preset (and a
    frame selection other than ``all``) are in the shared dataset fields. Undefined (null) values have no
    model-index form and are left out.
    """
    from huggingface_hub import EvalResult

    dataset = record.dataset
    common = {
        "task_type": "image-segmentation",
        "task_name": "Semantic Segmentation",
        "dataset_type": dataset_id,
        "dataset_name": dataset_name,
        "dataset_config": dataset.geometry,
        "dataset_split": dataset.split,
        "dataset_args": {"target": dataset.target, "protocol": record.protocol, "preset": record.preset},
    }
    if record.frame_selection.mode != "all":  # a number of the authors' frames, not of the whole split
        common["dataset_args"]["frames_scored"] = record.frame_selection.identity()

    def metric(group: str, metric_type: str, label: str, value: float | None, class_name: str | None = None):
        if value is None:
            return []
        name = f"{dataset.split}/{group}/{label}" + (f"/{class_name}" if class_name else "")
        args = {"class": class_name} if class_name else None
        return [EvalResult(**common, metric_type=metric_type, metric_name=name, metric_config=group, metric_value=value, metric_args=args)]

    results = []
    for group, scores in record.groups.items():
        results += metric(group, "mean_iou", "mIoU", scores.miou)
        results += metric(group, "fwiou", "FWIoU", scores.fwiou)
        if isinstance(scores, StandardGroup):
            results += metric(group, "accuracy", "aAcc", scores.aacc)
            results += metric(group, "mean_accuracy", "mAcc", scores.macc)
        for label, values in (("IoU", scores.iou), ("precision", scores.precision), ("recall", scores.recall)):
            for class_name, value in values.items():
                results += metric(group, label.lower(), label, value, class_name)
    if record.overall is not None:
        results += metric("overall", "mean_iou", "mIoU", record.overall.miou)
        for class_name, value in record.overall.iou.items():
            results += metric("overall", "iou", "IoU", value, class_name)
    return results


def _model_index(model_name: str, results: Sequence) -> list[dict]:
    """The ``model-index`` of ``results``: one results block per task, dataset config, split, revision
    AND dataset args (target, protocol, preset).

    ``huggingface_hub`` groups results by the first four alone, which would merge a ``clft`` and a
    ``standard`` record of one split into one block labelled with the first one's protocol (two
    ``test/all/mIoU`` values); here each block is made by ``eval_results_to_model_index`` from the
    results of one group.
    """
    from huggingface_hub.repocard_data import eval_results_to_model_index

    groups: dict[str, list] = {}
    for result in results:
        key = json.dumps([result.unique_identifier, result.dataset_args], sort_keys=True, default=str)
        groups.setdefault(key, []).append(result)
    blocks = [block for group in groups.values() for block in eval_results_to_model_index(model_name, group)[0]["results"]]
    return [{"name": model_name, "results": blocks}]


def model_index(record: EvaluationRecord, *, model_name: str | None = None, **dataset) -> list[dict]:
    """Hugging Face ``model-index`` metadata of ``record`` (blocks made by ``huggingface_hub``);
    ``dataset``: ``dataset_id`` / ``dataset_name`` of :func:`eval_results`."""
    return _model_index(model_name or record.source.name, eval_results(record, **dataset))


def model_index_yaml(records: Sequence[EvaluationRecord], *, model_name: str, **dataset) -> str:
    """The ``model-index:`` YAML block of a model card from one or more records of that model (records
    of other protocols, targets or presets in blocks of their own)."""
    from huggingface_hub.utils import yaml_dump

    results = [r for record in records for r in eval_results(record, **dataset)]
    return yaml_dump({"model-index": _model_index(model_name, results)}, sort_keys=False).strip()


def load_records(paths: Sequence[str | os.PathLike]) -> dict[str, EvaluationRecord]:
    """Read record files, keyed by the path as given (:class:`RecordError` for a bad one)."""
    return {str(path): read_record(path) for path in paths}

