"""``argparse`` type functions and option actions shared by the ``zod-sam`` commands (light: no heavy imports).

argparse reports a refusal as one ``zod-sam CMD: error: argument --FLAG: ...`` line (after the
usage) with exit code 2, so the message here need not name the flag.
"""

from __future__ import annotations

import argparse
import re
import sys

from .geometry_names import GeometryError, check_geometry_name


def _integer_at_least(text: str, low: int, what: str) -> int:
    """``text`` as a decimal integer >= ``low`` (ASCII digits only: ``int()`` also reads Arabic-Indic or full-width ones)."""
    if not re.fullmatch(r"\s*[-+]?[0-9]+\s*", text, re.ASCII) or int(text) < low:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return int(text)


def positive_int(text: str) -> int:
    """A count that must be at least 1 (processes, frames, batch size, epochs, runs)."""
    return _integer_at_least(text, 1, "a positive integer")


def non_negative_int(text: str) -> int:
    """A count or seed that may be 0 but not negative (data-loader workers, warm-up runs, seeds)."""
    return _integer_at_least(text, 0, "an integer >= 0")


def shard(text: str) -> tuple[int, int]:
    """``I/N`` (``0/4``): shard I of N, 0 <= I < N."""
    try:
        index, count = (int(v) for v in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected I/N (e.g. 0/4), got {text!r}") from None
    if not 0 <= index < count:
        raise argparse.ArgumentTypeError(f"need 0 <= I < N, got {text!r}")
    return index, count


def image_size(text: str) -> tuple[int, int]:
    """``WxH`` (``640x360``): an image's (width, height), each side >= 16."""
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH (e.g. 640x360), got {text!r}") from None
    if width < 16 or height < 16:
        raise argparse.ArgumentTypeError(f"image sides must be >= 16, got {text!r}")
    return width, height


def unit_interval(text: str) -> float:
    """A number in [0, 1] (a threshold)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}")
    return value


def geometry_arg(text: str) -> str:
    """A geometry name ``frames-<size>`` (:func:`.geometry_names.check_geometry_name`)."""
    try:
        return check_geometry_name(text)
    except GeometryError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def geometry_arg_or_all(text: str) -> str:
    """A geometry name (:func:`geometry_arg`) or ``all``."""
    return text if text == "all" else geometry_arg(text)


class DeprecatedAlias(argparse.Action):
    """An old spelling of an option (``stats --config`` for ``--geometry``): works, with a warning on stderr.

    Add it with ``dest`` of the new option, ``default=argparse.SUPPRESS`` (the new option's default
    stands) and ``help=argparse.SUPPRESS``.
    """

    def __call__(self, parser, namespace, values, option_string=None):
        new = f"--{self.dest.replace('_', '-')}"
        print(f"zod-sam: warning: {parser.prog} {option_string} is deprecated, use {new}", file=sys.stderr)
        setattr(namespace, self.dest, values)


class RenamedOption(argparse.Action):
    """An option that was renamed: using it is a usage error naming the new spelling (``help`` is hidden)."""

    def __init__(self, option_strings, dest, *, message: str, **kwargs):
        super().__init__(option_strings, dest, nargs="?", help=argparse.SUPPRESS, **kwargs)
        self.message = message

    def __call__(self, parser, namespace, values, option_string=None):
        parser.error(self.message)
