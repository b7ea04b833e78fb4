"""Triage a built ZOD-SAM folder: score every mask and frame from the stored rows and rank the frames.

:func:`open_dataset` checks the folder (a ZOD-SAM build with a manifest; Iseauto-SAM has no prompts) and
which signals its ``prompts`` hold; :func:`review_frames` streams the rows of one geometry and returns
one :class:`FrameReview` per frame, worst first. Frames are accepted when their quality reaches the
threshold, or by ``keep`` (the ``keep`` best frames).

A dataset built before the signals existed stores only ``box``, ``label`` and ``score`` and no
``unprompted`` column: it is refused with the rebuild command, or, with ``recompute=True``, triaged with
the signals :mod:`.recompute` derives from the rows (approximations: see there), the others null; the
unprompted boxes cannot be recovered from the rows, so its frame quality sees the masks alone.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow.parquet as pq

from ..errors import ZodSamError
from ..geometry_names import dataset_geometry
from ..splits import SPLITS
from ..taxonomy import CONDITIONS, LABEL_NAMES
from ..prompts import DROP_REASONS
from .config import TriageConfig
from .scoring import frame_quality, mask_quality
from .signals import RECOMPUTABLE_FIELDS, SIGNAL_FIELDS

#: A row's frame id names its thumbnail file: anything but 6 digits is refused.
_FRAME_ID = re.compile(r"[0-9]{6}")
#: The column of the annotated boxes that founded no prompt (docs/format.md, "Columns"): not recomputable.
UNPROMPTED = "unprompted"
#: Version of review.json's layout (docs/format.md, "Triage").
SCHEMA_VERSION = 1


class TriageError(ZodSamError, ValueError):
    """A folder cannot be triaged (not a ZOD-SAM build, no signals, a damaged row); the message says why."""


@dataclass(frozen=True)
class Dataset:
    """A built ZOD-SAM folder opened for triage.

    Attributes:
        root: the folder.
        geometry: the config read (``frames-768`` or ``frames-384``).
        shards: split -> its Parquet files of ``geometry``, in order.
        backend: the predictor that made the masks (manifest ``config.predictor.backend``).
        dataset_version: the build's version label.
        missing: the :data:`.signals.SIGNAL_FIELDS` its ``prompts`` lack, then :data:`UNPROMPTED` if it has
            no such column (a build before this release).
    """

    root: Path
    geometry: str
    shards: dict[str, list[Path]]
    backend: str
    dataset_version: str
    missing: tuple[str, ...]


def _manifest(root: Path) -> dict:
    path = root / "manifest.json"
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise TriageError(f"{root} is not a built dataset folder (no manifest.json): triage a zod-sam build zod OUT folder") from None
    except (OSError, ValueError) as error:
        raise TriageError(f"{path}: unreadable manifest ({error})") from None


def open_dataset(root: str | Path, geometry: str = "frames-768", splits: Sequence[str] | None = None) -> Dataset:
    """Open ``root`` for triage; raises :class:`TriageError` naming what is wrong, GeometryError for a
    ``geometry`` the folder lacks (a default name reads the folder's config of that kind:
    :func:`..geometry_names.dataset_geometry`)."""
    root = Path(root)
    manifest = _manifest(root)
    if not isinstance(manifest, dict):
        raise TriageError(f"{root / 'manifest.json'}: not a zod-sam manifest")
    if manifest.get("dataset") == "iseauto-sam":
        raise TriageError(f"{root} is an Iseauto-SAM build: triage scores the SAM masks of box prompts, which only ZOD-SAM builds keep (no prompts column)")
    if manifest.get("dataset") not in (None, "zod-sam"):
        raise TriageError(f"{root}: manifest names dataset {manifest.get('dataset')!r}, not zod-sam")
    try:
        backend = manifest["config"]["predictor"]["backend"]
    except (KeyError, TypeError):
        raise TriageError(f"{root / 'manifest.json'}: no config.predictor.backend: not a zod-sam build manifest") from None
    return shards_dataset(root, dataset_geometry(root, geometry), str(backend), str(manifest.get("dataset_version", "")), splits)


def shards_dataset(root: Path, geometry: str, backend: str, dataset_version: str = "", splits: Sequence[str] | None = None) -> Dataset:
    """The :class:`Dataset` of the Parquet shards under ``root/data/<geometry>/`` (no manifest needed: a build
    being assembled uses it for its card)."""
    root = Path(root)
    wanted = list(SPLITS) if not splits else list(splits)
    unknown = [s for s in wanted if s not in SPLITS]
    if unknown:
        raise TriageError(f"unknown split {unknown[0]!r}; known: {', '.join(SPLITS)}")
    folder = root / "data" / geometry
    shards = {s: sorted(folder.glob(f"{s}-*.parquet")) for s in wanted}
    if not any(shards.values()):
        raise TriageError(f"{root} holds no {geometry} rows of split(s) {', '.join(wanted)} (no data/{geometry}/<split>-*.parquet)")
    first = next(p for files in shards.values() for p in files)
    try:
        schema = pq.read_schema(first)
        prompts = schema.field("prompts").type.value_type
    except (KeyError, OSError, ValueError, AttributeError) as error:
        raise TriageError(f"{first}: no readable prompts column ({error})") from None
    present = {prompts.field(i).name for i in range(prompts.num_fields)}
    missing = tuple(name for name in SIGNAL_FIELDS if name not in present) + ((UNPROMPTED,) if UNPROMPTED not in schema.names else ())
    return Dataset(root, geometry, {s: f for s, f in shards.items() if f}, backend, dataset_version, missing)


def _missing_fields(dataset: Dataset) -> tuple[str, ...]:
    """The ``prompts`` fields ``dataset`` lacks."""
    return tuple(name for name in dataset.missing if name in SIGNAL_FIELDS)


def missing_signals_message(dataset: Dataset) -> str:
    """The one-line refusal of a folder built before the signals: what is missing and the two ways on."""
    fields = _missing_fields(dataset)
    lacks = ", ".join(([f"its prompts lack {', '.join(fields)}"] if fields else []) + ([f"it has no {UNPROMPTED} column"] if UNPROMPTED in dataset.missing else []))
    recomputed = [f for f in RECOMPUTABLE_FIELDS if f in fields]
    derives = f"derives {', '.join(recomputed)} from the label map and LiDAR points (approximately) and leaves the others null" if recomputed else "leaves the missing signals null"
    unprompted = f"; the {UNPROMPTED} boxes (annotated boxes that founded no prompt) cannot be recomputed from the rows, so the frame quality then sees the masks alone" if UNPROMPTED in dataset.missing else ""
    return (
        f"{dataset.root} was built before the triage signals ({lacks}): rebuild it with this release (zod-sam build zod "
        f"{dataset.root} --overwrite with the options of the first build), or triage it with --recompute-signals, which {derives}{unprompted}"
    )


@dataclass
class FrameReview:
    """One frame's triage: its quality, every mask's ``q`` and signals and the unprompted boxes (a review.json
    ``frames`` entry)."""

    frame_id: str
    condition: str
    split: str
    quality: float
    masks: list[dict] = field(default_factory=list)
    unprompted: list[dict] = field(default_factory=list)

    def as_json(self) -> dict:
        return {"frame_id": self.frame_id, "condition": self.condition, "split": self.split, "quality": round(self.quality, 6),
                "masks": self.masks, "unprompted": self.unprompted}


def _rounded(value):
    return round(value, 6) if isinstance(value, float) else value


def score_prompts(prompts: Sequence[dict], config: TriageConfig, backend: str, unprompted: Sequence[dict] = ()) -> tuple[float, list[dict], list[dict]]:
    """(frame quality, mask entries, unprompted entries) of one row's ``prompts`` and ``unprompted`` records:
    each mask entry ``index``, ``label`` (name), ``box``, ``q`` and every signal (null where not stored);
    each unprompted entry ``label`` and ``reason`` (names) and ``box``."""
    q = mask_quality(prompts, config.weights[backend])
    quality = frame_quality(prompts, q, config.frame[backend], unprompted)
    masks = [
        {"index": index, "label": LABEL_NAMES[int(p["label"])], "box": [_rounded(float(v)) for v in p["box"]], "q": round(float(q[index]), 6),
         **{name: _rounded(p.get(name)) for name in SIGNAL_FIELDS}}
        for index, p in enumerate(prompts)
    ]
    boxes = [{"label": LABEL_NAMES[int(u["label"])], "reason": DROP_REASONS[int(u["reason"])], "box": [_rounded(float(v)) for v in u["box"]]}
             for u in unprompted]
    return quality, masks, boxes


RowHook = Callable[[str, dict], None]


def _rows(dataset: Dataset, columns: Sequence[str]) -> Iterator[tuple[str, Path, int, dict]]:
    """(split, shard, row group, row dict of ``columns``) for every row, streamed by row group."""
    for split, files in dataset.shards.items():
        for shard in files:
            try:
                parquet = pq.ParquetFile(shard)
                for group in range(parquet.num_row_groups):
                    table = parquet.read_row_group(group, columns=list(columns))
                    for row in table.to_pylist():
                        yield split, shard, group, row
            except (OSError, ValueError) as error:
                raise TriageError(f"{shard}: unreadable Parquet shard ({error})") from None


def review_frames(
    dataset: Dataset, config: TriageConfig, *, recompute: bool = False, on_row: RowHook | None = None, camera_size: tuple[int, int] | None = None,
) -> list[FrameReview]:
    """Every frame of ``dataset`` scored, worst first (ties by frame id).

    Args:
        recompute: triage a folder without the signals (:func:`missing_signals_message`) with the
            recomputable ones; ``camera_size`` (W, H): the original camera size its boxes are in.
        on_row: called with (frame id, row) for each row, the row holding ``image`` and ``sam_label``
            cells too (the review page's thumbnails are drawn from them).
    Raises TriageError for a folder without signals (unless ``recompute``) or a damaged row.
    """
    if dataset.missing and not recompute:
        raise TriageError(missing_signals_message(dataset))
    if recompute and camera_size is None:
        raise TriageError("recomputing signals needs the original camera size (W, H) the prompt boxes are in")
    if dataset.backend not in config.weights:
        raise TriageError(f"{dataset.root} was built with predictor {dataset.backend!r}, which the triage config has no weights for")
    fields = _missing_fields(dataset)
    columns = ["frame_id", "condition", "prompts"] + ([UNPROMPTED] if UNPROMPTED not in dataset.missing else [])
    columns += (["image", "sam_label"] if on_row else []) + (["lidar_points"] if fields else [])
    if fields and "sam_label" not in columns:
        columns.append("sam_label")
    reviews = []
    for split, shard, group, row in _rows(dataset, columns):
        frame_id = row["frame_id"]
        prompts = row["prompts"] or []
        if not isinstance(frame_id, str) or not _FRAME_ID.fullmatch(frame_id):
            raise TriageError(f"{shard} (row group {group}): frame_id {frame_id!r} is not a 6-digit ZOD frame id")
        if not isinstance(row["condition"], int) or not 0 <= row["condition"] < len(CONDITIONS):
            raise TriageError(f"{shard} (row group {group}), frame {frame_id}: condition {row['condition']!r} is not a condition id")
        if fields:
            from .recompute import recompute_signals

            prompts = recompute_signals(prompts, row["sam_label"], row.get("lidar_points"), camera_size, fields)
        try:
            quality, masks, unprompted = score_prompts(prompts, config, dataset.backend, row.get(UNPROMPTED) or [])
        except (KeyError, TypeError, ValueError, IndexError) as error:
            raise TriageError(f"{shard} (row group {group}), frame {frame_id}: malformed prompts or unprompted boxes ({error})") from None
        reviews.append(FrameReview(frame_id, CONDITIONS[row["condition"]], split, quality, masks, unprompted))
        if on_row:
            on_row(frame_id, {**row, "prompts": prompts})
    reviews.sort(key=lambda r: (r.quality, r.frame_id))
    return reviews


def decide(reviews: Sequence[FrameReview], threshold: float, keep: int | None = None) -> tuple[list[str], list[str]]:
    """(accepted, rejected) frame ids, each sorted: the ``keep`` best frames when given, else those with
    quality >= ``threshold``."""
    if keep is not None:
        best_first = sorted(reviews, key=lambda r: (-r.quality, r.frame_id))
        accepted = {r.frame_id for r in best_first[:keep]}
    else:
        accepted = {r.frame_id for r in reviews if r.quality >= threshold}
    return sorted(accepted), sorted(r.frame_id for r in reviews if r.frame_id not in accepted)


def review_document(dataset: Dataset, config: TriageConfig, reviews: Sequence[FrameReview], decision: dict) -> dict:
    """review.json (docs/format.md, "Triage"): ``schema_version``, the dataset, the config, the decision and the frames, worst first."""
    return {
        "schema_version": SCHEMA_VERSION,
        "dataset": {"path": str(dataset.root), "dataset_version": dataset.dataset_version, "geometry": dataset.geometry,
                    "predictor": dataset.backend, "splits": list(dataset.shards)},
        "missing_signals": list(dataset.missing),
        "config": config.model_dump(mode="json"),
        "decision": decision,
        "frames": [r.as_json() for r in reviews],
    }
