"""Loading SAM-family checkpoints safely, with errors that say what is wrong with the file.

One loader for the three model backends (``sam``: segment-anything, ``hq_sam``: segment-anything-hq,
``sam2``: sam2). The user's checkpoint is read with ``torch.load(..., weights_only=True)`` (no arbitrary
unpickling; a SAM 2 file's ``{"model": state_dict}`` wrapper is unwrapped). Before any model is built:

1. the backend the file was made for is read off its keys (:func:`checkpoint_backend`: HQ-SAM's
   ``hf_token``, SAM 2's Hiera ``trunk``), so an HQ-SAM file given to ``sam`` fails naming both;
2. its tensors are compared with the requested architecture, built with its parameters on the
   ``meta`` device (:func:`architecture_state`: nothing is allocated) by the model zoo's one
   state-dict check (:func:`~zod_sam_dataset.model_zoo.state_dicts.diff_state_dicts`: names, shapes,
   dtypes), so a vit_b file given as vit_h fails naming the size it looks like.

The optional packages are imported only when their backend is used; a missing one is a
:class:`BackendNotInstalledError` naming the ``pip install`` that brings it.
"""

from __future__ import annotations

import contextlib
import importlib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import torch
from segment_anything import sam_model_registry
from segment_anything.modeling import Sam
from torch import nn

from ..errors import CheckpointError, CheckpointNotFoundError, ZodSamError
from ..hashing import sha256_file
from ..model_zoo.state_dicts import diff_state_dicts, is_tensor_mapping

#: Builders of randomly initialised SAM models by type name (``builder() -> Sam``).
SAM_BUILDERS: Mapping[str, Callable[[], Sam]] = {
    name: sam_model_registry[name] for name in ("vit_h", "vit_l", "vit_b")
}


@dataclass(frozen=True)
class BackendPackage:
    """Where a model backend's code comes from.

    Attributes:
        title: the model family's name in messages (``SAM``, ``HQ-SAM``, ``SAM 2``).
        module: the package it imports (``segment_anything_hq``).
        install: the command that installs it (``pip install "zod-sam-dataset[hq]"``).
        builders: ``module:attribute`` of our mapping size name -> builder of a random model.
    """

    title: str
    module: str
    install: str
    builders: str


#: The model backends (``predictor.backend``) and their packages.
BACKEND_PACKAGES: Mapping[str, BackendPackage] = {
    "sam": BackendPackage("SAM", "segment_anything", 'pip install "zod-sam-dataset"', f"{__name__}:SAM_BUILDERS"),
    "hq_sam": BackendPackage(
        "HQ-SAM", "segment_anything_hq", 'pip install "zod-sam-dataset[hq]"', f"{__package__}.hq_sam:HQ_SAM_BUILDERS"
    ),
    "sam2": BackendPackage(
        "SAM 2", "sam2", 'SAM2_BUILD_CUDA=0 pip install "zod-sam-dataset[sam2]"', f"{__package__}.sam2:SAM2_BUILDERS"
    ),
}


class BackendNotInstalledError(ZodSamError, ImportError):
    """The package of a predictor backend is not installed; the message names the ``pip install``."""


def require_package(backend: str) -> None:
    """Import the package of ``backend``; raises :class:`BackendNotInstalledError` naming how to install it."""
    package = BACKEND_PACKAGES[backend]
    try:
        importlib.import_module(package.module)
    except ImportError as error:
        raise BackendNotInstalledError(
            f"predictor backend {backend} needs the {package.module} package ({type(error).__name__}: {error}); "
            f"install it with: {package.install}"
        ) from None


def backend_builders(backend: str) -> Mapping[str, Callable[[], nn.Module]]:
    """Size name -> builder of a randomly initialised model of ``backend`` (imports its package).

    Raises:
        BackendNotInstalledError: the backend's package is missing.
    """
    require_package(backend)
    module, _, attribute = BACKEND_PACKAGES[backend].builders.partition(":")
    return getattr(importlib.import_module(module), attribute)


#: Keys only a checkpoint of that backend has (checked in this order).
_BACKEND_MARKERS: tuple[tuple[str, str], ...] = (
    ("sam2", "image_encoder.trunk.patch_embed.proj.weight"),
    ("hq_sam", "mask_decoder.hf_token.weight"),
    ("sam", "mask_decoder.iou_token.weight"),
)


def checkpoint_backend(state: Mapping[str, torch.Tensor]) -> str | None:
    """The backend a state dict was made for, from keys only it has: ``sam2`` (a Hiera trunk), ``hq_sam``
    (the HQ output token), ``sam`` (a SAM mask decoder), or None (none of them)."""
    return next((backend for backend, key in _BACKEND_MARKERS if key in state), None)


def read_state_dict(path: str | Path, sha256: str | None = None) -> dict[str, torch.Tensor]:
    """Read a state dict from ``path`` on the CPU with ``weights_only=True``.

    A mapping whose only key is ``model`` (how SAM 2 checkpoints are saved) is unwrapped.

    Args:
        path: the ``.pth`` / ``.pt`` file.
        sha256: expected hex digest; checked before the file is unpickled when given.

    Raises:
        CheckpointNotFoundError: the file does not exist.
        CheckpointError: the digest differs, or the file is truncated, corrupt or not a mapping of
            parameter names to tensors.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointNotFoundError(f"SAM checkpoint {path} does not exist")
    if sha256 is not None:
        actual = sha256_file(path)
        if actual.lower() != sha256.strip().lower():
            raise CheckpointError(f"SAM checkpoint {path} has sha256 {actual}, expected {sha256}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises RuntimeError, UnpicklingError, EOFError, ... for bad files
        raise CheckpointError(
            f"SAM checkpoint {path} cannot be read (truncated or corrupt?): {type(error).__name__}: {error}"
        ) from error
    if isinstance(state, Mapping) and list(state) == ["model"]:
        state = state["model"]
    if not is_tensor_mapping(state):
        raise CheckpointError(f"SAM checkpoint {path} is not a state dict (a mapping of names to tensors)")
    return dict(state)


def state_dict_shapes(state: Mapping[str, torch.Tensor]) -> dict[str, tuple[int, ...]]:
    """Parameter name -> shape of a state dict."""
    return {key: tuple(value.shape) for key, value in state.items()}


@contextlib.contextmanager
def parameters_on_meta() -> Iterator[None]:
    """Within the block, every parameter and buffer a module registers is moved to the meta device.

    Unlike ``torch.device("meta")``, plain tensors stay real, so constructors that compute with them
    (Hiera's and TinyViT's drop-path schedules call ``.item()``) still run; parameters are allocated
    uninitialised on the CPU one at a time and dropped at once, and their initialisation runs on meta.
    """
    register_parameter, register_buffer = nn.Module.register_parameter, nn.Module.register_buffer

    def parameter_on_meta(module: nn.Module, name: str, parameter: nn.Parameter | None) -> None:
        if parameter is not None and parameter.device.type != "meta":
            parameter = nn.Parameter(parameter.to("meta"), requires_grad=parameter.requires_grad)
        register_parameter(module, name, parameter)

    def buffer_on_meta(module: nn.Module, name: str, tensor: torch.Tensor | None, persistent: bool = True) -> None:
        register_buffer(module, name, None if tensor is None else tensor.to("meta"), persistent)

    nn.Module.register_parameter, nn.Module.register_buffer = parameter_on_meta, buffer_on_meta
    try:
        yield
    finally:
        nn.Module.register_parameter, nn.Module.register_buffer = register_parameter, register_buffer


def architecture_state(builder: Callable[[], nn.Module]) -> dict[str, torch.Tensor]:
    """The state dict of the model ``builder`` makes, with every tensor on the meta device (no memory)."""
    with parameters_on_meta(), torch.random.fork_rng():
        model = builder()
    return model.state_dict()


def architecture_shapes(builder: Callable[[], nn.Module]) -> dict[str, tuple[int, ...]]:
    """State-dict shapes of the model ``builder`` makes (see :func:`architecture_state`)."""
    return state_dict_shapes(architecture_state(builder))


def identify_model_type(
    shapes: Mapping[str, tuple[int, ...]], builders: Mapping[str, Callable[[], nn.Module]] = SAM_BUILDERS
) -> str | None:
    """The name of the first architecture in ``builders`` whose state dict has exactly ``shapes``."""
    for name, builder in builders.items():
        if architecture_shapes(builder) == dict(shapes):
            return name
    return None


def load_model(
    path: str | Path,
    backend: str,
    model_type: str,
    *,
    sha256: str | None = None,
    builders: Mapping[str, Callable[[], nn.Module]] | None = None,
) -> nn.Module:
    """Build a ``backend`` model of ``model_type`` and load the checkpoint at ``path`` (CPU, eval mode).

    Args:
        path: the state dict file (``sam_vit_h_4b8939.pth``, ``sam_hq_vit_l.pth``, ``sam2.1_hiera_large.pt``).
        backend: ``sam``, ``hq_sam`` or ``sam2``.
        model_type: a key of ``builders`` (``vit_h`` ..., ``sam2.1_hiera_large`` ...).
        sha256: expected hex digest of the file, checked when given.
        builders: architectures by name (default: the backend's; tests add small ones).

    Raises:
        BackendNotInstalledError: the backend's package is missing.
        CheckpointNotFoundError: the file does not exist.
        CheckpointError: unknown type, bad digest, unreadable file, a checkpoint of another backend or
            architecture (the message names both; for another size of the same backend, the size it
            looks like when it is one of ``builders``), or
            tensors of another dtype than the model's (no silent casts).
    """
    title = BACKEND_PACKAGES[backend].title
    builders = backend_builders(backend) if builders is None else builders
    if model_type not in builders:
        raise CheckpointError(f"unknown {title} model type {model_type!r}; known: {', '.join(builders)}")
    state = read_state_dict(path, sha256)
    made_for = checkpoint_backend(state)
    if made_for is not None and made_for != backend:
        other = BACKEND_PACKAGES[made_for].title
        raise CheckpointError(
            f"SAM checkpoint {path} is a {other} checkpoint (backend {made_for}), "
            f"not {title} {model_type} (backend {backend}): pass --predictor {made_for} or another checkpoint"
        )
    diff = diff_state_dicts(architecture_state(builders[model_type]), state)
    if diff.missing or diff.unexpected or diff.reshaped:
        looks_like = identify_model_type(state_dict_shapes(state), builders)
        guess = f"it looks like a {looks_like} checkpoint" if looks_like else f"it matches no known {title} type"
        raise CheckpointError(f"SAM checkpoint {path} does not fit {title} model type {model_type}: {guess} ({diff.describe()})")
    if diff:
        raise CheckpointError(f"SAM checkpoint {path} has tensors of another dtype or layout than the model ({diff.describe()})")
    model = builders[model_type]()
    model.load_state_dict(state)
    return model.eval()


def load_sam(
    path: str | Path,
    model_type: str,
    *,
    sha256: str | None = None,
    builders: Mapping[str, Callable[[], Sam]] = SAM_BUILDERS,
) -> Sam:
    """:func:`load_model` for the ``sam`` backend (segment-anything's ``Sam``)."""
    return load_model(path, "sam", model_type, sha256=sha256, builders=builders)
