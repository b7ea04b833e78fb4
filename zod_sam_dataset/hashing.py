"""File hashing shared by the manifest, the SAM checkpoint loader and the builders.

(``model_zoo.weights`` keeps its own helper: a torch.hub checkout imports ``model_zoo`` without this package.)
"""

from __future__ import annotations

import hashlib
from pathlib import Path

_CHUNK = 1 << 20


def sha256_file(path: str | Path) -> str:
    """sha256 hex digest of a file, read in 1 MiB chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(_CHUNK), b""):
            digest.update(block)
    return digest.hexdigest()
