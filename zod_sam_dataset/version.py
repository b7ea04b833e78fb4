"""Versions: the package's (one helper for the whole repository) and a built dataset's.

A built dataset's version is the package version that built it plus its build fingerprint (the sha256
of what decides the output bytes, :func:`..builders.manifest.build_fingerprint`), written as a
semantic-version build label ``0.4.0+1a2b3c4d5e6f`` (the first 12 hex digits of the fingerprint). Two
folders with the same label hold the same bytes; the label is the default Hub tag of ``zod-sam push``
(``v0.4.0+1a2b3c4d5e6f``). See ``docs/format.md`` ("Versions").

This module imports nothing heavy, so the CLI can answer ``--version`` at once.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from importlib import metadata

DISTRIBUTION = "zod-sam-dataset"
#: Hex digits of the build fingerprint in a dataset version label.
FINGERPRINT_DIGITS = 12
_FINGERPRINT = re.compile(r"[0-9a-f]{%d,}" % FINGERPRINT_DIGITS)


def installed_version(distribution: str) -> str | None:
    """The installed version of ``distribution`` (importlib.metadata), None when it is not installed."""
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return None


def package_version() -> str:
    """This package's version: the installed distribution's, else ``zod_sam_dataset.__version__``.

    The fallback covers a source checkout that was never installed (e.g. a ``torch.hub`` checkout).
    """
    from . import __version__

    return installed_version(DISTRIBUTION) or __version__


@dataclass(frozen=True)
class DatasetVersion:
    """The version of one built dataset.

    Attributes:
        package: the package version that built it, ``MAJOR.MINOR.PATCH``.
        fingerprint: the build fingerprint (a sha256: 64 lower-case hex digits).
    """

    package: str
    fingerprint: str

    def __post_init__(self) -> None:
        if not _FINGERPRINT.fullmatch(self.fingerprint):
            raise ValueError(f"a build fingerprint is lower-case hex digits (at least {FINGERPRINT_DIGITS}), got {self.fingerprint!r}")

    @classmethod
    def of_build(cls, fingerprint: str) -> DatasetVersion:
        """The version of a build made by this package with ``fingerprint``."""
        return cls(package_version(), fingerprint)

    @property
    def label(self) -> str:
        """``<package>+<first 12 hex digits of the fingerprint>``, e.g. ``0.4.0+1a2b3c4d5e6f``."""
        return f"{self.package}+{self.fingerprint[:FINGERPRINT_DIGITS]}"

    @property
    def tag(self) -> str:
        """The default Hub tag of this version: ``v`` + :attr:`label`."""
        return f"v{self.label}"

    def to_dict(self) -> dict[str, str]:
        """``{"version": label, "package_version": ..., "fingerprint": ...}`` (card YAML and manifest)."""
        return {"version": self.label, "package_version": self.package, "fingerprint": self.fingerprint}
