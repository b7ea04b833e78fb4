"""The specialist ensemble (SPEC section 9) and its one-file bundle format.

Vehicle, sign and human specialists run side by side; with p_k the softmax probability of specialist
k's positive class, the ensemble outputs [1 - max_k p_k, p_vehicle, p_sign, p_human].

A bundle is ONE safetensors file: the three state dicts under the key prefixes ``vehicle.``,
``sign.`` and ``human.``, and a JSON metadata record (architecture, mode, classes, member presets,
constructor options, package version) in the safetensors header, enough to rebuild the ensemble.
"""

from __future__ import annotations

import json
import os
from importlib import metadata as importlib_metadata
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save_file
from torch import nn

from .clft import check_mode
from .specialists import build_specialist
from .variants import get_variant
from .weights import WeightsError, load_checked_state_dict, load_state_dict_file

#: Ensemble output channels.
ENSEMBLE_CLASSES: tuple[str, ...] = ("background", "vehicle", "sign", "human")
#: member (= key prefix) -> specialist preset it was trained with.
ENSEMBLE_MEMBERS: dict[str, str] = {"vehicle": "zod-vehicle", "sign": "zod-sign", "human": "zod-human"}
#: Value of the ``format`` entry of a bundle's safetensors metadata.
BUNDLE_FORMAT = "zod-sam-specialist-ensemble/1"
_METADATA_KEY = "zod_sam_ensemble"


class EnsembleBundleError(WeightsError):
    """A file that is not a valid specialist-ensemble bundle, or metadata that cannot describe one."""


def combine_specialist_probabilities(positive: torch.Tensor) -> torch.Tensor:
    """Ensemble probabilities from the specialists' positive-class probabilities.

    Args:
        positive: float (B, K, H, W), p_k of the K specialists in output order.

    Returns:
        float (B, K + 1, H, W): channel 0 = 1 - max_k p_k, channels 1.. = p_k.
    """
    background = 1.0 - positive.amax(dim=1, keepdim=True)
    return torch.cat([background, positive], dim=1)


class SpecialistEnsemble(nn.Module):
    """Three two-class specialists combined into [background, vehicle, sign, human] probabilities.

    Args:
        vehicle, sign, human: models mapping ``(rgb=..., lidar=...)`` to logits (B, 2, H, W), channel 1
            the positive class.
    """

    def __init__(self, vehicle: nn.Module, sign: nn.Module, human: nn.Module) -> None:
        super().__init__()
        self.vehicle = vehicle
        self.sign = sign
        self.human = human

    def members(self) -> dict[str, nn.Module]:
        """member name -> specialist, in output order."""
        return {name: getattr(self, name) for name in ENSEMBLE_MEMBERS}

    def forward(self, rgb: torch.Tensor | None = None, lidar: torch.Tensor | None = None) -> torch.Tensor:
        """rgb, lidar: float (B, 3, H, W) as the specialists need -> probabilities float (B, 4, H, W)."""
        positive = []
        for name, member in self.members().items():
            logits = member(rgb=rgb, lidar=lidar)
            if logits.ndim != 4 or logits.shape[1] != 2:
                raise ValueError(f"the {name} specialist must output logits (B, 2, H, W), got {tuple(logits.shape)}")
            positive.append(logits.softmax(dim=1)[:, 1])
        return combine_specialist_probabilities(torch.stack(positive, dim=1))


def _package_version() -> str:
    try:
        return importlib_metadata.version("zod-sam-dataset")
    except importlib_metadata.PackageNotFoundError:  # a torch.hub checkout without the package installed
        return "unknown"


def _bundle_record(ensemble: SpecialistEnsemble, metadata: dict) -> dict:
    """The JSON record stored in a bundle: the user's metadata, checked and completed."""
    missing = [key for key in ("architecture", "mode") if key not in metadata]
    if missing:
        raise EnsembleBundleError(f"ensemble bundle metadata needs {', '.join(missing)} to rebuild the specialists")
    try:
        get_variant(metadata["architecture"])
        check_mode(metadata["mode"])
    except (KeyError, ValueError) as error:
        raise EnsembleBundleError(f"ensemble bundle metadata: {error}") from None
    for name, member in ensemble.members().items():
        member_mode = getattr(member, "mode", metadata["mode"])
        if member_mode != metadata["mode"]:
            raise EnsembleBundleError(f"metadata says mode {metadata['mode']!r} but the {name} specialist is {member_mode!r}")
    record = {
        **metadata,
        "classes": list(ENSEMBLE_CLASSES),
        "members": dict(ENSEMBLE_MEMBERS),
        "options": metadata.get("options", {}),
        "package_version": _package_version(),
    }
    try:
        json.dumps(record)
    except TypeError as error:
        raise EnsembleBundleError(f"ensemble bundle metadata must be JSON-serialisable: {error}") from None
    return record


def save_ensemble_bundle(ensemble: SpecialistEnsemble, path: str | os.PathLike, metadata: dict) -> Path:
    """Write ``ensemble`` as one safetensors file.

    Args:
        ensemble: the ensemble to store.
        path: output file (``.safetensors``).
        metadata: JSON-serialisable; must hold ``architecture`` (a registered name) and ``mode``, may hold
            ``options`` (constructor keyword arguments such as ``img_size``/``encoder``) and anything else
            (training run, metrics). ``classes``, ``members`` and ``package_version`` are filled in.

    Returns:
        The written path.
    """
    record = _bundle_record(ensemble, metadata)
    tensors = {key: value.detach().cpu().contiguous() for key, value in ensemble.state_dict().items()}
    path = Path(path)
    save_file(tensors, str(path), metadata={"format": BUNDLE_FORMAT, _METADATA_KEY: json.dumps(record, sort_keys=True)})
    return path


def read_bundle_metadata(path: str | os.PathLike) -> dict:
    """The metadata record of the bundle at ``path``; raises :class:`EnsembleBundleError` naming the file."""
    try:
        with safe_open(str(path), framework="pt") as handle:
            header = handle.metadata() or {}
    except Exception as error:  # safetensors raises its own SafetensorError / OSError
        raise EnsembleBundleError(f"{path} is not a readable safetensors file: {error}") from None
    if header.get("format") != BUNDLE_FORMAT or _METADATA_KEY not in header:
        raise EnsembleBundleError(f"{path} is not a specialist-ensemble bundle (format {header.get('format')!r})")
    try:
        return json.loads(header[_METADATA_KEY])
    except json.JSONDecodeError as error:
        raise EnsembleBundleError(f"{path}: bundle metadata is not valid JSON: {error}") from None


def load_ensemble_bundle(
    path: str | os.PathLike, *, sha256: str | None = None
) -> tuple[SpecialistEnsemble, dict]:
    """Rebuild a stored ensemble.

    Args:
        path: a file written by :func:`save_ensemble_bundle`.
        sha256: expected digest of the file, checked before it is parsed (None skips the check).

    Returns:
        (the ensemble in eval mode on CPU, the metadata record).

    Raises:
        EnsembleBundleError / WeightsError naming the file for a wrong hash, an unreadable file, a file that
        is not a bundle, or state dicts that do not fit the architecture the metadata names.
    """
    state_dict = load_state_dict_file(path, sha256)
    record = read_bundle_metadata(path)
    missing = [key for key in ("architecture", "mode", "options", "members") if key not in record]
    if missing or record["members"] != ENSEMBLE_MEMBERS:
        raise EnsembleBundleError(
            f"{path}: bundle metadata lacks {missing} or names other members than {ENSEMBLE_MEMBERS}"
        )
    members = {}
    for name, preset in ENSEMBLE_MEMBERS.items():
        prefix = f"{name}."
        member = build_specialist(preset, architecture=record["architecture"], mode=record["mode"], **record["options"])
        member_state = {key[len(prefix):]: value for key, value in state_dict.items() if key.startswith(prefix)}
        members[name] = load_checked_state_dict(member, member_state, source=f"{path} [{name}]")
    unknown = sorted({key.split(".", 1)[0] for key in state_dict} - set(members))
    if unknown:
        raise EnsembleBundleError(f"{path} holds tensors of unknown members: {', '.join(unknown)}")
    return SpecialistEnsemble(**members).eval(), record
