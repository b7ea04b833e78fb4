"""The names of the output geometries (the dataset configs): ``frames-<N>``, and which geometry a name is.

A build writes two geometries of every frame: the ``short-side`` one (short side
``geometry.output_short_side``, aspect kept) and the ``square`` one (squashed to
``geometry.square_size``). Each is named ``frames-<its size>`` (:func:`geometry_names`); the defaults
are :data:`GEOMETRIES`, ``frames-768`` and ``frames-384``, which also stand for their kind in any
config (:func:`geometry_kind`). A leaf: imports nothing heavy, so the CLI may use it at start.
"""

from __future__ import annotations

import re

from .errors import ZodSamError

SHORT_SIDE = "short-side"
SQUARE = "square"
#: The geometry kinds, in the order a build writes them.
KINDS: tuple[str, ...] = (SHORT_SIDE, SQUARE)
#: The default size of each kind (:class:`..config.GeometryConfig`'s defaults).
DEFAULT_SIZES: dict[str, int] = {SHORT_SIDE: 768, SQUARE: 384}
#: What a geometry name looks like: ``frames-`` and a size in pixels.
GEOMETRY_NAME = re.compile(r"frames-(?P<size>[1-9][0-9]{0,5})")


class GeometryError(ZodSamError, ValueError):
    """A geometry name that is not ``frames-<N>`` or names no geometry of the config; one line."""


def geometry_name(size: int) -> str:
    """``frames-<size>``."""
    return f"frames-{size}"


#: The default geometry names, in :data:`KINDS` order: ``("frames-768", "frames-384")``.
GEOMETRIES: tuple[str, ...] = tuple(geometry_name(DEFAULT_SIZES[kind]) for kind in KINDS)
_DEFAULT_KINDS = dict(zip(GEOMETRIES, KINDS))


def size_of(name: str) -> int:
    """The size in a geometry name (``frames-96`` -> 96); GeometryError when it is not ``frames-<N>``."""
    match = GEOMETRY_NAME.fullmatch(name)
    if match is None:
        raise GeometryError(f"{name!r} is not a geometry name (frames-<size>, e.g. {GEOMETRIES[1]})")
    return int(match["size"])


def check_geometry_name(value: str) -> str:
    """``value`` when it is a geometry name (for a ``--geometry`` argument), else GeometryError."""
    size_of(value)
    return value


def geometry_names(geometry) -> dict[str, str]:
    """Kind -> name of the two geometries of a :class:`..config.GeometryConfig`:
    ``{"short-side": "frames-<output_short_side>", "square": "frames-<square_size>"}``."""
    return {SHORT_SIDE: geometry_name(geometry.output_short_side), SQUARE: geometry_name(geometry.square_size)}


def geometry_kind(name: str, geometry) -> str:
    """Which geometry of the :class:`..config.GeometryConfig` ``geometry`` the name ``name`` is
    (``short-side`` or ``square``): its real name, else a default name (:data:`GEOMETRIES`) standing for
    its kind. Raises GeometryError for any other name."""
    for kind, real in geometry_names(geometry).items():
        if name == real:
            return kind
    if name in _DEFAULT_KINDS:
        return _DEFAULT_KINDS[name]
    known = ", ".join(dict.fromkeys([*geometry_names(geometry).values(), *GEOMETRIES]))
    raise GeometryError(f"unknown geometry {name!r}; known: {known}")


def geometry_of_kind(geometries, kind: str, geometry) -> str | None:
    """The first of the names ``geometries`` that is of ``kind`` in ``geometry``; None when none is."""
    return next((g for g in geometries if geometry_kind(g, geometry) == kind), None)
