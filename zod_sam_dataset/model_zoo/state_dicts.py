"""The one check of a state dict read from a file against the model it is meant for.

Used by every loader of weights: :mod:`.weights` (zoo weights and ensemble bundles), :mod:`.convert`
(the authors' checkpoints) and ``zod_sam_dataset.predictors.checkpoints`` (SAM). A file is untrusted:
besides names and shapes, each tensor must have the model's dtype (no silent casts of int8 or float64
weights) and be a dense CPU tensor (no sparse, quantised or meta tensors).

The check also runs before anything is allocated: on the shapes a file's header declares
(:class:`TensorSpec`) against a model built on the meta device (:func:`build_skeleton`), so that
a file that does not fit is refused before its tensors are read or its model is built.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import torch
from torch import nn
from torch.overrides import TorchFunctionMode

#: how many offending keys a description names per kind of problem
EXAMPLES = 5


def is_tensor_mapping(obj: object) -> bool:
    """True when ``obj`` is a mapping of ``str`` names to tensors (what a state dict is)."""
    return isinstance(obj, Mapping) and all(isinstance(k, str) and torch.is_tensor(v) for k, v in obj.items())


@dataclass(frozen=True)
class StateDictDiff:
    """How a state dict from a file differs from a model's (each a list of human-readable items)."""

    missing: tuple[str, ...]
    unexpected: tuple[str, ...]
    reshaped: tuple[str, ...]
    retyped: tuple[str, ...]

    def __bool__(self) -> bool:
        return bool(self.missing or self.unexpected or self.reshaped or self.retyped)

    def describe(self) -> str:
        """e.g. ``2 missing keys (first a, b); 1 dtype/layout mismatches (first w: torch.int8 vs torch.float32);
        file vs model``: up to :data:`EXAMPLES` items per kind, shapes and dtypes as the file's vs the model's."""
        parts = []
        for label, items in (
            ("missing keys", self.missing),
            ("unexpected keys", self.unexpected),
            ("shape mismatches", self.reshaped),
            ("dtype/layout mismatches", self.retyped),
        ):
            if items:
                more = f" and {len(items) - EXAMPLES} more" if len(items) > EXAMPLES else ""
                parts.append(f"{len(items)} {label} (first {', '.join(items[:EXAMPLES])}{more})")
        if self.reshaped or self.retyped:
            parts.append("file vs model")
        return "; ".join(parts)


@dataclass(frozen=True)
class TensorSpec:
    """A tensor as a file's header declares it, before its data is read (e.g. a safetensors header)."""

    shape: tuple[int, ...]
    dtype: torch.dtype | str


#: In-place tensor operations that only set values (never a shape or dtype): weight initialisers are
#: made of them (``nn.init``, timm's ``trunc_normal_``). On meta tensors, which hold no values, they are
#: skipped; each otherwise runs torch's Python meta kernels (``meta_skeleton`` in ``benchmarks/bench_choices.py``).
_VALUE_ONLY_INPLACE = frozenset(
    {"uniform_", "normal_", "erfinv_", "mul_", "add_", "sub_", "div_", "clamp_", "clamp_min_", "clamp_max_",
     "fill_", "zero_", "copy_", "exponential_", "bernoulli_", "random_", "log_normal_", "cauchy_", "geometric_"}
)


class _SkipValuesOnMeta(TorchFunctionMode):
    """Skips the :data:`_VALUE_ONLY_INPLACE` operations on meta tensors (they return their input, unchanged)."""

    def __torch_function__(self, func, types, args=(), kwargs=None):
        if getattr(func, "__name__", None) in _VALUE_ONLY_INPLACE and args and isinstance(args[0], torch.Tensor) and args[0].is_meta:
            return args[0]
        return func(*args, **(kwargs or {}))


def build_skeleton(build: Callable[[], nn.Module]) -> nn.Module:
    """``build()`` on the meta device, its value initialisers skipped: the model's names, shapes and dtypes
    without its memory, in a time that hardly grows with the sizes the arguments ask for (``meta_skeleton``
    in ``benchmarks/bench_choices.py``)."""
    with torch.device("meta"), _SkipValuesOnMeta():
        return build()


def _kind(tensor: torch.Tensor | TensorSpec) -> str:
    if isinstance(tensor, TensorSpec):
        return str(tensor.dtype)
    if tensor.layout != torch.strided or tensor.is_quantized:
        return f"{tensor.layout} layout" + (" quantised" if tensor.is_quantized else "")
    if tensor.device.type == "meta":
        return "meta (no data)"
    return str(tensor.dtype)


def diff_state_dicts(expected: Mapping[str, torch.Tensor], found: Mapping[str, torch.Tensor | TensorSpec]) -> StateDictDiff:
    """Compare a file's state dict ``found`` (tensors, or the specs its header declares) with a model's
    ``expected`` (e.g. that of :func:`build_skeleton`).

    Keys, shapes and, for keys of equal shape, dtype and layout: ``found`` must hold dense tensors with data
    of exactly the model's dtype. Missing keys keep the model's order, unexpected ones are sorted.
    """
    missing = tuple(k for k in expected if k not in found)
    unexpected = tuple(sorted(k for k in found if k not in expected))
    common = [k for k in expected if k in found]
    reshaped = tuple(
        f"{k}: {tuple(found[k].shape)} vs {tuple(expected[k].shape)}"
        for k in common
        if tuple(found[k].shape) != tuple(expected[k].shape)
    )
    retyped = tuple(
        f"{k}: {_kind(found[k])} vs {expected[k].dtype}"
        for k in common
        if tuple(found[k].shape) == tuple(expected[k].shape) and _kind(found[k]) != str(expected[k].dtype)
    )
    return StateDictDiff(missing, unexpected, reshaped, retyped)
