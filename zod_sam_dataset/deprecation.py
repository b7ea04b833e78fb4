"""Old spellings of keyword arguments, kept working with a :class:`DeprecationWarning` (light: no imports
of the library).

``@renamed_keywords(config="geometry")`` lets ``f(config=...)`` call ``f(geometry=...)``; giving both is
a ``TypeError``, as Python's own for a keyword given twice.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable
from typing import TypeVar

F = TypeVar("F", bound=Callable)


def renamed_keywords(**renames: str) -> Callable[[F], F]:
    """A decorator mapping the old keyword names (``renames``: old -> new) to the new ones, with a
    :class:`DeprecationWarning` naming both at the caller's line."""

    def wrap(function: F) -> F:
        @functools.wraps(function)
        def call(*args, **kwargs):
            for old, new in renames.items():
                if old not in kwargs:
                    continue
                if new in kwargs:
                    raise TypeError(f"{function.__qualname__}() got both {old}= and {new}= (the same argument; {old}= is deprecated)")
                warnings.warn(f"{function.__qualname__}({old}=...) is deprecated, use {new}=...", DeprecationWarning, stacklevel=2)
                kwargs[new] = kwargs.pop(old)
            return function(*args, **kwargs)

        return call  # type: ignore[return-value]

    return wrap
