"""Build manifests: software versions, thread counts and sha256 of every input read and output written.

A manifest holds no timestamps and no absolute paths, so two builds of the same inputs with the same
config are byte-identical but for its ``runtime`` record (device, processes, shards of the
runs that made it). The build fingerprint is made of content only: the config without its run-time
fields, the package version and the sha256 of the weights read (a SAM checkpoint is named by its
content, not its path). :func:`verify` checks a built folder against its manifest.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from pathlib import Path, PurePosixPath
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from .. import __version__
from ..atomic import write_atomic
from ..config import BUILD_CONFIGS, ConfigError, identity_dict, parse_config, unique_keys
from ..errors import ZodSamError
from ..filetree import entry_kind, walk
from ..geometry_names import GEOMETRY_NAME
from ..hashing import sha256_file
from ..version import installed_version

MANIFEST_NAME = "manifest.json"
MANIFEST_FORMAT = "zod-sam-manifest/1"


class ManifestError(ZodSamError, ValueError):
    """A folder's manifest.json is missing, unreadable or not a zod-sam manifest; the message names the file."""


_DISTRIBUTIONS = {
    "zod-sam-dataset": "zod-sam-dataset",
    "torch": "torch",
    "segment-anything": "segment-anything",
    "zod": "zod",
    "datasets": "datasets",
    "numpy": "numpy",
    "opencv": "opencv-python-headless",
    "pillow": "pillow",
    "pyarrow": "pyarrow",
}


def build_fingerprint(config: BaseModel, weights: Mapping[str, str] | None = None) -> str:
    """What decides a build's bytes, hashed: the builder's ``hash`` and the dataset version's build id.

    sha256 of the config without its run-time fields (:func:`..config.identity_dict`), the package
    version and ``weights`` (role, e.g. ``sam_checkpoint`` -> sha256 of the file read).
    """
    text = json.dumps([identity_dict(config), __version__, dict(sorted((weights or {}).items()))], sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("ascii")).hexdigest()


def cached_sha256(path: str | Path, cache_file: Path) -> str:
    """sha256 of the file at ``path``, remembered in ``cache_file`` by absolute path, size and mtime.

    A checkpoint of 2.4 GB takes seconds to hash; it is hashed again only when it changed (or moved).
    The cache is a small JSON file; an unreadable one is ignored and rewritten.
    """
    path = Path(path).resolve()
    stat = path.stat()
    key = {"size": stat.st_size, "mtime_ns": stat.st_mtime_ns}
    try:
        cache = json.loads(cache_file.read_text(encoding="utf-8"))
        entry = cache.get(str(path)) if isinstance(cache, dict) else None
    except (OSError, ValueError):
        cache, entry = {}, None
    if isinstance(entry, dict) and {k: entry.get(k) for k in key} == key and isinstance(entry.get("sha256"), str):
        return entry["sha256"]
    digest = sha256_file(path)
    cache = cache if isinstance(cache, dict) else {}
    cache[str(path)] = {**key, "sha256": digest}
    try:
        write_atomic(cache_file, dump_json(cache))
    except OSError:
        pass  # a read-only cache costs a re-hash next time, nothing else
    return digest


def software_versions() -> dict[str, str | None]:
    """Installed versions of the package and the libraries that shape the output (None if absent)."""
    versions = {name: installed_version(dist) for name, dist in _DISTRIBUTIONS.items()}
    if versions["opencv"] is None:
        import cv2

        versions["opencv"] = cv2.__version__
    return versions


def thread_counts(*, uses_torch: bool) -> dict[str, int]:
    """CPU count and the intra-op thread counts of OpenCV (and torch, when the build uses it) in this process.

    Outputs do not depend on these (tested); they are recorded to describe the build. torch is only
    imported, and counted, for builds that run it (the SAM predictor): importing it costs seconds.
    """
    import cv2

    counts = {"cpu_count": int(os.cpu_count() or 1), "opencv": int(cv2.getNumThreads())}
    if uses_torch:
        import torch

        counts["torch"] = int(torch.get_num_threads())
    return counts


def dump_json(data: object) -> bytes:
    """Canonical, human-readable JSON bytes: sorted keys, two-space indent, trailing newline."""
    return (json.dumps(data, sort_keys=True, indent=2, ensure_ascii=False) + "\n").encode("utf-8")


def hash_outputs(out: str | Path, relative_paths: list[str]) -> dict[str, str]:
    """sha256 of each output file (paths relative to ``out``, POSIX separators), sorted by path."""
    out = Path(out)
    return {p: sha256_file(out / p) for p in sorted(relative_paths)}


Sha256 = Annotated[str, Field(pattern=r"^[0-9a-f]{64}$")]


class FrameCounts(BaseModel):
    model_config = ConfigDict(extra="forbid")
    planned: int = Field(ge=0)
    built: int = Field(ge=0)
    skipped: int = Field(ge=0)


class ManifestModel(BaseModel):
    """The schema :func:`verify` holds a manifest to (fields added by later versions are allowed)."""

    model_config = ConfigDict(extra="allow")
    format: Literal["zod-sam-manifest/1"]
    dataset: Literal["zod-sam", "iseauto-sam"]
    fingerprint: Sha256
    identity: Sha256 | None = None  # since 0.3.0
    config: dict
    geometries: list[Annotated[str, Field(pattern=GEOMETRY_NAME.pattern)]] = Field(min_length=1)
    split_mode: Literal["curated", "stratified", "published", "sequence-disjoint"]
    synthetic: bool
    frames: FrameCounts
    versions: dict[str, str | None]
    threads: dict[str, int]
    runtime: list[dict] = []  # since 0.3.0
    inputs: dict[str, Sha256]
    weights: dict[str, Sha256]
    outputs: dict[str, Sha256] = Field(min_length=1)


def load_json(path: Path) -> object:
    """The JSON document in the file ``path``; raises ValueError for malformed JSON or an object key given twice
    (``json`` would keep the last one silently), OSError when it cannot be read."""
    return json.loads(path.read_text(encoding="utf-8"), object_pairs_hook=unique_keys)


def read_manifest(out: str | Path) -> ManifestModel:
    """The manifest of the folder ``out``, schema-checked.

    Raises :class:`ManifestError` (one line, naming the file and the first bad field) when it is
    missing, not a regular file, not JSON (or with a key given twice), not an object or not a zod-sam manifest.
    """
    path = Path(out) / MANIFEST_NAME
    kind = entry_kind(path)
    if kind is None:
        raise ManifestError(f"no {MANIFEST_NAME} in {out}")
    if kind != "file":
        raise ManifestError(f"{path} is a {kind}, not a regular file: not a zod-sam manifest (not read)")
    try:
        data = load_json(path)
    except (OSError, ValueError) as error:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise ManifestError(f"unreadable manifest {path}: {error}") from None
    if not isinstance(data, dict):
        raise ManifestError(f"{path} is not a zod-sam manifest: a JSON {type(data).__name__}, not an object")
    if data.get("format") != MANIFEST_FORMAT:
        raise ManifestError(f"{path} is not a zod-sam manifest (format {data.get('format')!r})")
    try:
        return ManifestModel.model_validate(data)
    except ValidationError as error:
        first = error.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "<root>"
        more = f" (and {error.error_count() - 1} more)" if error.error_count() > 1 else ""
        raise ManifestError(f"malformed manifest {path}: {where}: {first['msg']}{more}") from None


def _unsafe_path(relative: str) -> bool:
    """A manifest path that is absolute, climbs with ``..``, or is not plain POSIX."""
    pure = PurePosixPath(relative)
    return not relative or "\\" in relative or pure.is_absolute() or ".." in pure.parts or "\x00" in relative


#: Folders of a dataset whose every file the manifest must list.
LISTED_FOLDERS = ("data", "figures")


def verify(out: str | Path, root: str | Path | None = None) -> list[str]:
    """Check a built folder against its manifest; returns one line per problem (empty when it matches).

    Checks: every path stays inside the folder; every listed output is a regular file (not a symlink,
    FIFO, socket or device: none is read) and has its sha256; the card, the build report and a Parquet
    shard of every config are listed; nothing unlisted under ``data/`` or ``figures/`` but folders;
    the config is valid and, with the weights, gives the recorded fingerprint (for a folder built by
    this package version: the fingerprint covers it). With the source tree ``root``, every input is re-hashed too.
    Raises :class:`ManifestError` when the manifest is missing or malformed (see :func:`read_manifest`).
    """
    out = Path(out)
    manifest = read_manifest(out)
    problems = compare_files(out, manifest.outputs, "output", follow_symlinks=False)
    for name in ("README.md", "build_report.json"):
        if name not in manifest.outputs:
            problems.append(f"the manifest does not list {name}")
    for geometry in manifest.geometries:
        if not any(p.startswith(f"data/{geometry}/") and p.endswith(".parquet") for p in manifest.outputs):
            problems.append(f"the manifest lists no Parquet shard of {geometry}")
    for relative, kind in unlisted_entries(out, manifest.outputs):
        if kind == "file":
            problems.append(f"unlisted file {relative}: not in the manifest (not written by this build)")
        else:
            problems.append(f"unlisted {kind} {relative}: not a regular file or folder (not read)")
    problems += _config_problems(manifest)
    if root is not None:
        problems += compare_files(Path(root), manifest.inputs, "input")
    return problems


def unlisted_entries(out: Path, listed: Mapping[str, str]) -> list[tuple[str, str]]:
    """(path relative to ``out``, :func:`..filetree.entry_kind`) of every entry under ``data/`` and
    ``figures/`` that is neither a folder nor in ``listed`` (``data`` or ``figures`` itself when it is
    not a folder), in walk order; symlinks are not followed."""
    found = []
    for folder in LISTED_FOLDERS:
        kind = entry_kind(out / folder)
        if kind not in (None, "folder"):
            found.append((folder, kind))
            continue
        found += [(f"{folder}/{rel}", k) for rel, k in walk(out / folder) if k != "folder" and f"{folder}/{rel}" not in listed]
    return found


def _config_problems(manifest: ManifestModel) -> list[str]:
    """The manifest's config is valid, holds no run-time field and gives its fingerprint (this version's folders)."""
    if manifest.versions.get("zod-sam-dataset") != __version__:
        return []  # another version's config fields and fingerprint cannot be recomputed here
    try:
        config = parse_config(BUILD_CONFIGS[manifest.dataset], manifest.config, origin="manifest.json config")
    except ConfigError as error:
        return [str(error)]
    if identity_dict(config) != manifest.config:
        return ["the manifest's config holds run-time fields or misses fields (it is not a build's config)"]
    if build_fingerprint(config, manifest.weights) != manifest.fingerprint:
        return ["the fingerprint does not match the manifest's config and weights (one of them was edited)"]
    return []


def compare_files(root: Path, expected: Mapping[str, str], kind: str, *, follow_symlinks: bool = True) -> list[str]:
    """Problems of the files ``expected`` (path relative to ``root`` -> sha256): unsafe, missing, not a
    regular file (a FIFO, device ... is never opened; nor, with ``follow_symlinks`` False, a symlink), changed."""
    problems = []
    resolved_root = root.resolve()
    for relative, digest in sorted(expected.items()):
        file = root / relative
        if _unsafe_path(relative) or not file.resolve().is_relative_to(resolved_root):
            problems.append(f"unsafe {kind} path {relative!r}: leaves {root} (not followed)")
            continue
        found = entry_kind(file.resolve() if follow_symlinks else file)
        if found is None:
            problems.append(f"missing {kind} {file}")
        elif found != "file":
            problems.append(f"{kind} {file} is a {found}, not a regular file (not read)")
        elif sha256_file(file) != digest:
            problems.append(f"changed {kind} {file}: sha256 differs from the manifest")
    return problems
