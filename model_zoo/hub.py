"""torch.hub entry points of the model zoo (re-exported by the repository's ``hubconf.py``).

Every entry point has the same keyword-only signature::

    name(*, weights=None, weights_sha256=None, num_classes=None, mode=None, pretrained_backbone=False, **overrides)

- ``weights``: None (random initialisation), a registered weights name of that entry point (downloaded
  on first use, sha256-checked on every load), or the path of a ``.safetensors`` / ``.pth`` state dict.
- ``weights_sha256``: expected sha256 of a ``weights`` path (checked when given).
- ``num_classes`` / ``mode``: default 4 and ``"fusion"``; registered weights set them from their
  meta (a conflicting explicit value is an error).
- ``pretrained_backbone``: ImageNet-initialise the encoder (ignored when ``weights`` is given, which
  overwrites it anyway).
- ``overrides``: passed to the architecture constructor, e.g. ``img_size=64`` and
  ``encoder={"embed_dim": 32, "depth": 4, "num_heads": 2, "hooks": (0, 1, 2, 3)}`` for CLFT.

Example::

    model = torch.hub.load("<checkout>", "clft_hybrid", source="local", mode="fusion")
"""

from __future__ import annotations

import os
from collections.abc import Callable
from functools import partial

from torch import nn

from .clft import build_clft
from .deeplab import build_deeplabv3plus
from .weights import Weights, load_weights, resolve_weights

DEFAULT_MODE = "fusion"
DEFAULT_NUM_CLASSES = 4

#: architecture entry-point name -> constructor(*, mode, num_classes, pretrained_backbone, **overrides).
ARCHITECTURES: dict[str, Callable[..., nn.Module]] = {
    "clft_base": partial(build_clft, "base"),
    "clft_hybrid": partial(build_clft, "hybrid"),
    "clft_large": partial(build_clft, "large"),
    "deeplabv3plus": build_deeplabv3plus,
}


def _agree(field: str, requested, from_weights, weights_name: str):
    """The weights' value of ``field`` unless the caller asked for a different one (then an error)."""
    if requested is not None and requested != from_weights:
        raise ValueError(f"weights {weights_name!r} were trained with {field}={from_weights!r}, not {requested!r}")
    return from_weights


def build_model(
    architecture: str,
    *,
    weights: Weights | str | os.PathLike | None = None,
    weights_sha256: str | None = None,
    num_classes: int | None = None,
    mode: str | None = None,
    pretrained_backbone: bool = False,
    registry_name: str | None = None,
    **overrides,
) -> nn.Module:
    """Build ``architecture`` (a key of :data:`ARCHITECTURES`) and load ``weights`` into it.

    ``registry_name`` is the weights-registry group to look names up in (default: ``architecture``;
    the specialists use their own groups).
    """
    if architecture not in ARCHITECTURES:
        raise ValueError(f"unknown architecture {architecture!r}; known: {', '.join(ARCHITECTURES)}")
    group = registry_name or architecture
    resolved = resolve_weights(weights, model=group)
    if isinstance(resolved, Weights):
        num_classes = _agree("num_classes", num_classes, len(resolved.meta.classes), resolved.name)
        mode = _agree("mode", mode, resolved.meta.mode, resolved.name)
    model = ARCHITECTURES[architecture](
        mode=mode or DEFAULT_MODE,
        num_classes=num_classes or DEFAULT_NUM_CLASSES,
        pretrained_backbone=pretrained_backbone and resolved is None,
        **overrides,
    )
    load_weights(model, resolved, model_name=group, sha256=weights_sha256)
    return model


def _entry_point(architecture: str, summary: str) -> Callable[..., nn.Module]:
    """A documented entry point building ``architecture`` (see the module docstring for its arguments)."""

    def entry(
        *,
        weights: Weights | str | os.PathLike | None = None,
        weights_sha256: str | None = None,
        num_classes: int | None = None,
        mode: str | None = None,
        pretrained_backbone: bool = False,
        **overrides,
    ) -> nn.Module:
        return build_model(
            architecture,
            weights=weights,
            weights_sha256=weights_sha256,
            num_classes=num_classes,
            mode=mode,
            pretrained_backbone=pretrained_backbone,
            **overrides,
        )

    entry.__name__ = entry.__qualname__ = architecture
    entry.__doc__ = f"{summary}\n\n{__doc__}"
    return entry


clft_base = _entry_point("clft_base", "CLFT-Base: ViT-B/16 (timm vit_base_patch16_384) camera-LiDAR fusion transformer.")
clft_hybrid = _entry_point(
    "clft_hybrid", "CLFT-Hybrid: R50+ViT-B/16 (timm vit_base_r50_s16_384) camera-LiDAR fusion transformer."
)
clft_large = _entry_point("clft_large", "CLFT-Large: ViT-L/16 (timm vit_large_patch16_384) camera-LiDAR fusion transformer.")
deeplabv3plus = _entry_point(
    "deeplabv3plus", "DeepLabV3+ (ResNet-101, output stride 16); fusion = two branches, averaged decoder features."
)
