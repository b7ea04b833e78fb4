"""The two flows of ``zod-sam triage``: review a built folder into ``REVIEW/``, or calibrate on a tree with truth.

``REVIEW/`` (docs/format.md, "Triage"): ``review.json``, ``accept.txt`` and ``reject.txt`` (frame ids, one
a line, sorted), ``index.html`` and ``thumbnails/<frame_id>.jpg``. Only these names are written; a
thumbnail of an earlier review that this one does not show is removed, nothing else is touched.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import yaml

from ..atomic import write_atomic
from ..builders.manifest import dump_json
from ..geometry import output_size
from ..config import GeometryConfig
from ..geometry_names import SHORT_SIDE, geometry_kind
from ..png import PngError, decode_png
from .config import TriageConfig
from .page import render_page, thumbnail
from .review import TriageError, decide, open_dataset, review_document, review_frames

#: ZOD's front camera (the frame of every real ZOD box): the default ``--camera-size``.
ZOD_CAMERA_SIZE = (3848, 2168)
THUMBNAILS = "thumbnails"
_THUMBNAIL_NAME = re.compile(r"[0-9]{6}\.jpg")


def _check_camera_size(image_cell: dict, camera_size: tuple[int, int], geometry: str, built: GeometryConfig | None, frame_id: str) -> None:
    """Refuse a ``camera_size`` whose output size is not the row's (the boxes would be drawn off), in the
    short-side config ``geometry`` of a build of geometry ``built`` (None when unknown: not checked)."""
    if built is None or geometry_kind(geometry, built) != SHORT_SIDE:
        return
    image = decode_png(image_cell and image_cell.get("bytes"))
    expected = output_size(*camera_size, built.output_short_side)
    if (image.shape[1], image.shape[0]) != expected:
        raise TriageError(
            f"frame {frame_id}: its image is {image.shape[1]}x{image.shape[0]}, but a {camera_size[0]}x{camera_size[1]} camera "
            f"gives {expected[0]}x{expected[1]}: pass --camera-size WxH of the camera the dataset was built from"
        )


def triage_folder(
    out: str | Path,
    review_dir: str | Path,
    config: TriageConfig,
    *,
    geometry: str = "frames-768",
    splits: Sequence[str] | None = None,
    threshold: float | None = None,
    keep: int | None = None,
    recompute: bool = False,
    camera_size: tuple[int, int] = ZOD_CAMERA_SIZE,
) -> dict:
    """Triage the built folder ``out`` into ``review_dir``; returns the review.json document.

    Raises TriageError (not a ZOD-SAM build, no signals without ``recompute``, a camera size that does not
    fit the rows, a damaged row).
    """
    dataset = open_dataset(out, geometry, splits)
    review_dir = Path(review_dir)
    if review_dir.resolve() == dataset.root.resolve() or dataset.root.resolve() in review_dir.resolve().parents:
        raise TriageError(f"--output {review_dir} lies inside the dataset folder {dataset.root}: choose a folder outside it")
    built_geometry = _built_geometry(dataset.root)
    thumbnails = review_dir / THUMBNAILS
    written: set[str] = set()

    def draw(frame_id: str, row: dict) -> None:
        if not written:
            _check_camera_size(row["image"], camera_size, dataset.geometry, built_geometry, frame_id)
        try:
            data = thumbnail(row["image"], row["sam_label"])
        except PngError as error:
            raise TriageError(f"frame {frame_id}: unreadable image or sam_label ({error})") from None
        write_atomic(thumbnails / f"{frame_id}.jpg", data)
        written.add(f"{frame_id}.jpg")

    reviews = review_frames(dataset, config, recompute=recompute, on_row=draw, camera_size=camera_size)
    threshold = config.threshold if threshold is None else threshold
    accepted, rejected = decide(reviews, threshold, keep)
    decision = {"threshold": None if keep is not None else threshold, "keep": keep, "accepted": len(accepted), "rejected": len(rejected)}
    document = review_document(dataset, config, reviews, decision)
    for stale in thumbnails.iterdir() if thumbnails.is_dir() else ():
        if _THUMBNAIL_NAME.fullmatch(stale.name) and stale.name not in written and stale.is_file():
            stale.unlink()
    write_atomic(review_dir / "review.json", dump_json(document))
    write_atomic(review_dir / "accept.txt", "".join(f"{f}\n" for f in accepted).encode("ascii"))
    write_atomic(review_dir / "reject.txt", "".join(f"{f}\n" for f in rejected).encode("ascii"))
    write_atomic(review_dir / "index.html", render_page(document, accepted, camera_size, config.low_q).encode("utf-8"))
    return document


def _built_geometry(root: Path) -> GeometryConfig | None:
    """The geometry config of the build in ``root`` (its manifest's), None when unreadable."""
    import json

    try:
        return GeometryConfig.model_validate(json.loads((root / "manifest.json").read_text(encoding="utf-8"))["config"]["geometry"])
    except (OSError, ValueError, KeyError, TypeError):  # pydantic's ValidationError is a ValueError
        return None


def write_triage_config(config: TriageConfig, path: str | Path) -> None:
    """Write ``config`` as YAML (``--config`` reads it back; :func:`..config.load_config`)."""
    write_atomic(Path(path), yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False).encode("utf-8"))
