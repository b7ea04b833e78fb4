"""The cache folder: synthetic input trees written once, and the sha256 cache of weights files."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

CACHE_ENV = "ZOD_SAM_CACHE"
#: The cache of weights-file digests (:func:`.manifest.cached_sha256`) under :func:`cache_root`.
SHA256_CACHE_NAME = "sha256-cache.json"


def cache_root() -> Path:
    """Cache folder: ``$ZOD_SAM_CACHE``, else ``$XDG_CACHE_HOME/zod-sam``, else ``~/.cache/zod-sam``."""
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "zod-sam"


def cached_tree(name: str, write: Callable[[Path], object]) -> Path:
    """``<cache>/<name>``, written once by ``write(folder)`` into a temporary folder that is then renamed
    into place, so an interrupted write is never reused (a synthetic input tree)."""
    target = cache_root() / name
    if target.is_dir():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}."))
    try:
        write(tmp)
        os.rename(tmp, target)  # a folder
    except OSError:
        if not target.is_dir():
            raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target
