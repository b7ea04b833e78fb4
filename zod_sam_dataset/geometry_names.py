"""The names of the output geometries (the dataset configs): ``frames-<N>``, and which geometry a name is.

A build writes two geometries of every frame: the ``short-side`` one (short side
``geometry.output_short_side``, aspect kept) and the ``square`` one (squashed to
``geometry.square_size``). Each is named ``frames-<its size>`` (:func:`geometry_names`); the defaults
are :data:`GEOMETRIES`, ``frames-768`` and ``frames-384``, which also stand for their kind in any
config (:func:`geometry_kind`). A leaf: imports nothing heavy, so the CLI may use it at start.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

from .errors import ZodSamError

SHORT_SIDE = "short-side"
SQUARE = "square"
#: The geometry kinds, in the order a build writes them.
KINDS: tuple[str, ...] = (SHORT_SIDE, SQUARE)
#: The default size of each kind (:class:`..config.GeometryConfig`'s defaults).
DEFAULT_SIZES: dict[str, int] = {SHORT_SIDE: 768, SQUARE: 384}
#: The field of :class:`..config.GeometryConfig` that sizes each kind.
SIZE_FIELDS: dict[str, str] = {SHORT_SIDE: "output_short_side", SQUARE: "square_size"}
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
    return {kind: geometry_name(getattr(geometry, field)) for kind, field in SIZE_FIELDS.items()}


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


def folder_geometry(name: str, geometries: Sequence[str], sizes: Mapping[str, int] | None, where: str = "this dataset") -> str:
    """Which of a built folder's geometries ``name`` asks for: ``name`` itself when the folder has it, else a
    default name (:data:`GEOMETRIES`, the readers' defaults) stands for the folder's geometry of its kind.

    Args:
        geometries: the folder's geometry names (its manifest's ``geometries``).
        sizes: its build config's ``geometry`` (``{"output_short_side": int, "square_size": int, ...}``),
            None when unknown (then only the folder's own names resolve).
        where: the folder, for the message.

    Raises GeometryError (one line, listing the folder's names) for a name the folder lacks.
    """
    if name in geometries:
        return name
    if name in _DEFAULT_KINDS and sizes is not None:
        real = geometry_name(sizes[SIZE_FIELDS[_DEFAULT_KINDS[name]]])
        if real in geometries:
            return real
    raise GeometryError(f"no geometry {name!r} in {where}; it has: {', '.join(geometries) or 'none'}")


def dataset_geometry(root: str | Path, name: str) -> str:
    """:func:`folder_geometry` of the built folder ``root``, from its ``manifest.json``; ``name`` unchanged
    when the folder has no readable manifest (the caller's own "no such data" check then speaks).
    Raises GeometryError for a name the folder lacks."""
    try:
        manifest = json.loads((Path(root) / "manifest.json").read_text(encoding="utf-8"))
        geometries = [str(g) for g in manifest["geometries"]]
        sizes = manifest["config"]["geometry"]
        sizes = sizes if isinstance(sizes, Mapping) and all(isinstance(sizes.get(f), int) for f in SIZE_FIELDS.values()) else None
    except (OSError, ValueError, KeyError, TypeError):
        return name
    return folder_geometry(name, geometries, sizes, str(root))
