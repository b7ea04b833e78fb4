"""Specialists: the zoo's architectures trained on one class against background (SPEC sections 1, 9).

Specialists are presets, not code: each names the training preset it is trained with, its two output
classes and the default architecture and mode; :func:`build_specialist` calls the registered
constructor with ``num_classes=2``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

from torch import nn

from .variants import build_model


@dataclass(frozen=True)
class Specialist:
    """A one-class specialist preset.

    Attributes:
        name: the training preset it is trained with (SPEC section 1), e.g. "zod-vehicle".
        classes: output classes by channel, ("background", <positive class>).
        architecture: default registered architecture (see :mod:`.variants`).
        mode: default input mode.
    """

    name: str
    classes: tuple[str, str]
    architecture: str = "clft_hybrid"
    mode: str = "fusion"

    @property
    def positive_class(self) -> str:
        """The class of output channel 1."""
        return self.classes[1]


#: preset name -> specialist, for the single-class presets of SPEC section 1.
SPECIALISTS: Mapping[str, Specialist] = MappingProxyType(
    {
        s.name: s
        for s in (
            Specialist("zod-vehicle", ("background", "vehicle")),
            Specialist("zod-sign", ("background", "sign")),
            Specialist("zod-human", ("background", "human")),
            Specialist("iseauto-vehicle", ("background", "vehicle")),
            Specialist("iseauto-human", ("background", "human")),
        )
    }
)


def get_specialist(name: str) -> Specialist:
    """The specialist preset ``name``; raises ``KeyError`` listing the known names."""
    try:
        return SPECIALISTS[name]
    except KeyError:
        raise KeyError(f"unknown specialist {name!r}; known: {', '.join(SPECIALISTS)}") from None


def build_specialist(
    name: str,
    *,
    architecture: str | None = None,
    mode: str | None = None,
    pretrained_backbone: bool = False,
    **options,
) -> nn.Module:
    """Build the specialist ``name`` (a two-class model: background, positive class).

    ``architecture`` and ``mode`` default to the preset's ("clft_hybrid", "fusion"); ``options`` go to
    the architecture's constructor (CLFT: ``img_size``, ``encoder``).
    """
    specialist = get_specialist(name)
    return build_model(
        architecture or specialist.architecture,
        mode=mode or specialist.mode,
        num_classes=len(specialist.classes),
        pretrained_backbone=pretrained_backbone,
        **options,
    )
