"""Pretrained-weights records, a registry grouped per model, and safe, checksummed loading.

torchvision-style: a :class:`Weights` record says where a file lives (a URL or a Hugging Face Hub
file pinned to a revision), its sha256 and what it was trained for (:class:`WeightsMeta`). The
registry groups records per model entry point (``"clft_hybrid"``, ...). No weights are published
yet, so every group starts empty; :func:`register_weights` adds records (tests register local
``file://`` ones).

Loading never executes pickled code: ``.safetensors`` files go through ``safetensors.torch``,
``.pth``/``.pt`` files through ``torch.load(weights_only=True)``. The sha256 is checked on every load
when it is known (always for registry weights, cached files included), before the file is parsed.
Nothing is downloaded unless a registered name is asked for. Sizes are checked before data is read:
a safetensors file's header (names, shapes, dtypes) against the model, and a torch file's zip records
must be stored uncompressed, as ``torch.save`` writes them (a deflated record expands up to ~1000x: a
262 KB file held a 256 MB tensor).

The records and the one input-transforms type (:class:`Weights`, :class:`WeightsMeta`, :class:`HubFile`,
:class:`Transforms`) are defined in the leaf :mod:`.weights_meta`, which the user registry builds on too,
and served from here. This module imports :mod:`.user_registry`, never the reverse.
"""

from __future__ import annotations

import os
import pickle
import re
import urllib.error
import zipfile
from collections.abc import Iterable, Mapping
from pathlib import Path

import torch
from torch import nn

from ..hashing import sha256_file

from .errors import (
    ChecksumError,
    CorruptWeightsError,
    ModelArgumentError,
    StateDictMismatchError,
    UnknownWeightsError,
    UnsafeCheckpointError,
    WeightsError,
)
from .state_dicts import TensorSpec, diff_state_dicts, is_tensor_mapping
from .user_registry import find_user_weights
from .weights_meta import HubFile, Transforms, Weights, WeightsMeta

SAFETENSORS_SUFFIXES = (".safetensors",)
TORCH_SUFFIXES = (".pth", ".pt", ".bin", ".ckpt")
#: how torch's weights-only unpickler names a refused global in its message
_REFUSED_GLOBAL = re.compile(r"(?:Unsupported global: GLOBAL |unsupported GLOBAL |but got <class ')([\w.]+)")
#: safetensors dtype names (its format's table) -> torch dtypes; any other name stays a string, which no
#: model dtype equals.
_SAFETENSORS_DTYPES = {
    "BOOL": torch.bool, "U8": torch.uint8, "I8": torch.int8, "I16": torch.int16, "I32": torch.int32, "I64": torch.int64,
    "F16": torch.float16, "BF16": torch.bfloat16, "F32": torch.float32, "F64": torch.float64,
}


#: model entry-point name -> weights name -> record. Every group is empty until weights are published.
WEIGHTS_REGISTRY: dict[str, dict[str, Weights]] = {}


def register_weights(model: str, weights: Weights) -> None:
    """Add ``weights`` to ``model``'s group; names are unique across all models."""
    for group, entries in WEIGHTS_REGISTRY.items():
        if weights.name in entries:
            raise ModelArgumentError(f"weights name {weights.name!r} is already registered for model {group!r}")
    WEIGHTS_REGISTRY.setdefault(model, {})[weights.name] = weights


def unregister_weights(name: str) -> None:
    """Remove the record called ``name`` (raises :class:`UnknownWeightsError` if absent)."""
    for entries in WEIGHTS_REGISTRY.values():
        if name in entries:
            del entries[name]
            return
    raise UnknownWeightsError(f"no registered weights called {name!r}")


def list_weights(model: str) -> tuple[Weights, ...]:
    """The records registered for ``model`` (empty while none are published)."""
    return tuple(WEIGHTS_REGISTRY.get(model, {}).values())


def find_weights(name: str) -> tuple[str, Weights] | None:
    """``(model, record)`` of the registered weights called ``name``, or None."""
    for model, entries in WEIGHTS_REGISTRY.items():
        if name in entries:
            return model, entries[name]
    return None


def resolve_weights(weights: Weights | str | os.PathLike | None, *, model: str) -> Weights | Path | None:
    """Interpret a ``weights=`` argument of ``model``'s entry point.

    None -> None (random initialisation); a :class:`Weights` record or a registered name of this
    model -> the record; an existing file -> its path. Anything else raises
    :class:`UnknownWeightsError` listing the names registered for ``model``.
    """
    if weights is None or isinstance(weights, Weights):
        return weights
    if isinstance(weights, str):
        found = find_weights(weights) or find_user_weights(weights)
        if found is not None:
            owner, record = found
            if owner != model:
                raise UnknownWeightsError(f"weights {weights!r} belong to model {owner!r}, not {model!r}")
            return record
    path = Path(weights).expanduser()
    if path.is_file():
        return path
    known = ", ".join(w.name for w in list_weights(model)) or "none published yet"
    raise UnknownWeightsError(
        f"weights={str(weights)!r} for model {model!r} is neither a registered name (known: {known}) nor an existing file"
    )


def verify_sha256(path: str | os.PathLike, expected_sha256: str) -> None:
    """Raise :class:`ChecksumError` unless the file's sha256 equals ``expected_sha256``."""
    actual = sha256_file(path)
    if actual != expected_sha256.lower():
        raise ChecksumError(
            f"sha256 mismatch for {path}: expected {expected_sha256}, got {actual} "
            "(corrupt or wrong file; delete it if it is a cached download)"
        )


def torch_load_weights_only(path: str | os.PathLike, *, allowed_globals: Iterable = ()) -> object:
    """``torch.load(path, weights_only=True)`` on CPU with clear errors.

    ``allowed_globals`` extends torch's weights-only allowlist for this call only (objects or
    ``(object, "module.name")`` pairs, see ``torch.serialization.safe_globals``). A file that needs
    any other global raises :class:`UnsafeCheckpointError` naming them; an unreadable file
    (truncated, not a torch file) raises :class:`CorruptWeightsError`.
    """
    check_stored_records(path)
    try:
        with torch.serialization.safe_globals(list(allowed_globals)):
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        offending = _offending_globals(path, error)
        if offending:
            raise UnsafeCheckpointError(
                f"{path} references Python objects outside the weights-only allowlist ({offending}); "
                "refusing to unpickle it"
            ) from None
        raise CorruptWeightsError(f"{path} is not a readable torch file (truncated or corrupt?): {error}") from None
    except Exception as error:  # a damaged file makes torch raise anything (IndexError, KeyError, struct.error...)
        raise CorruptWeightsError(
            f"{path} is not a readable torch file (truncated or corrupt?): {type(error).__name__}: {error}"
        ) from None


def check_stored_records(path: str | os.PathLike) -> None:
    """Raise :class:`CorruptWeightsError` if the torch (zip) file at ``path`` has a compressed record or a
    central directory that Python's ``zipfile`` cannot read.

    ``torch.save`` stores every record uncompressed, so a record's size is bounded by the file's; torch's
    reader would inflate a deflated one into memory whatever its declared size (a zip bomb). Read from
    the zip's central directory only; a legacy (non-zip) torch file is left to ``torch.load``.
    """
    try:
        with open(path, "rb") as handle:
            if handle.read(4) != b"PK\x03\x04":  # the test torch.load itself makes (legacy format otherwise)
                return
    except OSError:  # missing or unreadable: torch.load's error says which
        return
    try:
        with zipfile.ZipFile(path) as archive:
            packed = [info.filename for info in archive.infolist() if info.compress_type != zipfile.ZIP_STORED]
    except Exception as error:  # zipfile raises BadZipFile, NotImplementedError, ValueError, EOFError... on damage
        raise CorruptWeightsError(f"{path} is not a readable torch file (truncated or corrupt?): {type(error).__name__}: {error}") from None
    if packed:
        raise CorruptWeightsError(
            f"{path} holds compressed records ({', '.join(packed[:3])}{' ...' if len(packed) > 3 else ''}); "
            "torch.save writes them uncompressed; refusing to inflate them"
        )


def read_safetensors_header(path: str | os.PathLike) -> tuple[dict[str, TensorSpec], dict[str, str]]:
    """(name -> declared :class:`TensorSpec`, the string metadata) of the safetensors file at ``path``,
    from its header alone: no tensor data is read. safetensors checks that the header's offsets cover the
    file exactly, so the declared sizes are the file's.

    Raises:
        CorruptWeightsError: not a readable safetensors file.
    """
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="pt") as handle:
            specs = {}
            for name in handle.keys():
                tensor = handle.get_slice(name)
                specs[name] = TensorSpec(tuple(tensor.get_shape()), _SAFETENSORS_DTYPES.get(tensor.get_dtype(), tensor.get_dtype()))
            return specs, dict(handle.metadata() or {})
    except Exception as error:  # safetensors raises its own SafetensorError / OSError
        raise CorruptWeightsError(f"{path} is not a readable safetensors file (truncated or corrupt?): {error}") from None


def _offending_globals(path: str | os.PathLike, error: pickle.UnpicklingError) -> str:
    """The globals the weights-only unpickler refused, from the file (zip format) or torch's message."""
    try:
        names = list(torch.serialization.get_unsafe_globals_in_checkpoint(path))
    except Exception:  # legacy (non-zip) or unreadable file: fall back to torch's message
        names = []
    if not names:
        names = _REFUSED_GLOBAL.findall(str(error))
    return ", ".join(names)


def load_state_dict_file(path: str | os.PathLike, expected_sha256: str | None) -> dict[str, torch.Tensor]:
    """Read a state dict (name -> CPU tensor) from a ``.safetensors`` or ``.pth``/``.pt`` file.

    ``expected_sha256`` is checked first when given (always for registry weights); None skips the
    check for a user's own file. Raises :class:`WeightsError` subclasses: a missing file, a wrong
    hash (:class:`ChecksumError`), an unparsable/truncated file (:class:`CorruptWeightsError`), or a
    file that is not a flat mapping of tensors (e.g. a training checkpoint: use
    ``convert.convert_reference_checkpoint``).
    """
    path = Path(path)
    if not path.is_file():
        raise WeightsError(f"weights file {path} does not exist")
    if expected_sha256 is not None:
        verify_sha256(path, expected_sha256)
    suffix = path.suffix.lower()
    if suffix in SAFETENSORS_SUFFIXES:
        state_dict = _load_safetensors(path)
    elif suffix in TORCH_SUFFIXES:
        state_dict = torch_load_weights_only(path)
    else:
        raise WeightsError(
            f"weights file {path}: unknown suffix {path.suffix!r}; expected one of "
            f"{', '.join(SAFETENSORS_SUFFIXES + TORCH_SUFFIXES)}"
        )
    return _as_tensor_mapping(state_dict, path)


def _load_safetensors(path: Path) -> dict[str, torch.Tensor]:
    from safetensors.torch import load_file

    try:
        return load_file(str(path), device="cpu")
    except Exception as error:  # safetensors raises its own SafetensorError / OSError
        raise CorruptWeightsError(f"{path} is not a readable safetensors file (truncated or corrupt?): {error}") from None


def _as_tensor_mapping(obj: object, path: Path) -> dict[str, torch.Tensor]:
    if isinstance(obj, Mapping) and "model_state_dict" in obj:
        raise WeightsError(
            f"{path} is a training checkpoint (it holds 'model_state_dict'); convert it first with "
            "convert_reference_checkpoint(...) from the model zoo"
        )
    if not is_tensor_mapping(obj):
        raise WeightsError(f"{path} does not hold a state dict (a mapping of names to tensors)")
    return dict(obj)


def check_state_dict(model: nn.Module, state_dict: Mapping[str, torch.Tensor | TensorSpec], *, source: str) -> None:
    """Raise :class:`StateDictMismatchError` unless ``state_dict`` (tensors, or the specs a header declares)
    has exactly ``model``'s keys, shapes and dtypes (:func:`.state_dicts.diff_state_dicts`; ``model`` may be
    a skeleton on the meta device: :func:`.state_dicts.build_skeleton`); the message names ``source``."""
    diff = diff_state_dicts(model.state_dict(), state_dict)
    if diff:
        raise StateDictMismatchError(
            f"state dict from {source} does not fit {type(model).__name__} (another architecture, mode, "
            f"class count or dtype?): {diff.describe()}"
        )


def load_checked_state_dict(model: nn.Module, state_dict: Mapping[str, torch.Tensor], *, source: str) -> nn.Module:
    """:func:`check_state_dict`, then ``model.load_state_dict(strict=True)``; returns ``model``."""
    check_state_dict(model, state_dict, source=source)
    try:
        model.load_state_dict(state_dict, strict=True)
    except RuntimeError as error:  # e.g. tensors whose storage a damaged file left too short
        raise StateDictMismatchError(f"state dict from {source} cannot be loaded: {error}") from None
    return model


def download_weights(weights: Weights, *, cache_dir: str | os.PathLike | None = None, progress: bool = True) -> Path:
    """Local path of ``weights``' file, downloading it once into the cache.

    URLs go through ``torch.hub.download_url_to_file`` into ``<torch.hub.get_dir()>/checkpoints`` (or
    ``cache_dir``), in a folder named after the sha256's first 16 digits: files of one name but other
    contents (every run's ``epoch-0001.safetensors``) never meet there. A download whose hash does not
    match is discarded. Hub files go through
    ``huggingface_hub.hf_hub_download`` at the pinned revision. The caller still verifies the
    sha256 of the returned file on every load.
    """
    if weights.hf is not None:
        from huggingface_hub import hf_hub_download

        try:
            return Path(
                hf_hub_download(
                    weights.hf.repo_id, weights.hf.filename, revision=weights.hf.revision, cache_dir=cache_dir
                )
            )
        except Exception as error:  # network, authentication, missing revision or file
            raise WeightsError(
                f"cannot download weights {weights.name!r} from the Hub ({weights.hf.repo_id}@{weights.hf.revision}, "
                f"{weights.hf.filename}): {error}"
            ) from None
    directory = Path(cache_dir) if cache_dir is not None else Path(torch.hub.get_dir()) / "checkpoints"
    destination = directory / weights.sha256[:16] / weights.filename
    if not destination.exists():
        destination.parent.mkdir(parents=True, exist_ok=True)
        try:
            torch.hub.download_url_to_file(weights.url, str(destination), hash_prefix=weights.sha256, progress=progress)
        except RuntimeError as error:  # raised by torch.hub for a hash mismatch
            raise ChecksumError(
                f"download of weights {weights.name!r} from {weights.url} failed its check: {error}"
            ) from None
        except (urllib.error.URLError, OSError) as error:
            raise WeightsError(f"cannot download weights {weights.name!r} from {weights.url}: {error}") from None
    return destination


def load_weights(
    model: nn.Module,
    weights: Weights | str | os.PathLike | None,
    *,
    model_name: str,
    sha256: str | None = None,
    progress: bool = True,
) -> Weights | None:
    """Load ``weights`` (a record, a registered name, a file path or None) into ``model`` in place.

    Registered weights are downloaded on first use and their sha256 is verified on every load; a
    file path is verified against ``sha256`` when given. Returns the record (None for a path or for
    None, which leaves the random initialisation).
    """
    resolved = resolve_weights(weights, model=model_name)
    if resolved is None:
        return None
    if isinstance(resolved, Weights):
        path, expected, source = download_weights(resolved, progress=progress), resolved.sha256, resolved.name
    else:
        path, expected, source = resolved, sha256, str(resolved)
    load_checked_state_dict(model, load_state_dict_file(path, expected), source=source)
    return resolved if isinstance(resolved, Weights) else None
