"""Atomic file replacement: every file zod-sam writes appears complete or not at all.

A file is written to a temporary name in its own folder, ``.<name>.<8 characters>.tmp`` (:data:`TEMP_NAME`,
created exclusively, so two writers of one path never share a temporary file), flushed to disk
(``fsync``), renamed onto its path (``os.replace``) and the folder itself flushed, so that the rename
survives a power loss too. A kill leaves at most the temporary file, which the builders recognise as
theirs (:func:`temp_of`) and remove on their next run.

:func:`write_atomic` writes bytes; :func:`replacing` hands a temporary path to writers that need one
(the Parquet writer, ``safetensors``, ``torch.save``). This module imports nothing of the package: any
layer may use it.
"""

from __future__ import annotations

import os
import re
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

#: The temporary name of a file being written: ``.<name>.<8 characters>.tmp`` (8 of ``[a-z0-9_]``: the
#: random hex part of ours and of the ``mkstemp`` names of zod-sam 0.3).
TEMP_NAME = re.compile(r"\.(?P<name>.+)\.[a-z0-9_]{8}\.tmp")


def temp_of(name: str) -> str | None:
    """The file name a temporary name ``name`` (:data:`TEMP_NAME`) stands for; None when it is not one."""
    match = TEMP_NAME.fullmatch(name)
    return match["name"] if match else None


def _create_temp(path: Path) -> tuple[Path, int]:
    """(a new, empty temporary file beside ``path``, its open write descriptor): created exclusively with
    the permissions of a new file under the umask."""
    while True:
        temp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
        try:
            return temp, os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o666)
        except FileExistsError:
            continue


def fsync_folder(folder: str | Path) -> None:
    """Flush ``folder``'s entries (a rename into it) to disk."""
    handle = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        os.fsync(handle)
    finally:
        os.close(handle)


def _fsync_file(path: Path) -> None:
    handle = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    try:
        os.fsync(handle)
    finally:
        os.close(handle)


@contextmanager
def replacing(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` (its folder created) for a writer to fill; when the block ends
    without an exception the file is flushed and renamed onto ``path`` and the folder flushed, else it
    is removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temp, handle = _create_temp(path)
    os.close(handle)
    try:
        yield temp
        _fsync_file(temp)
        os.replace(temp, path)
    except BaseException:
        temp.unlink(missing_ok=True)
        raise
    fsync_folder(path.parent)


def write_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary file, fsync, rename, fsync of the folder)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temp, handle = _create_temp(path)
    try:
        with os.fdopen(handle, "wb") as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temp, path)
    except BaseException:
        temp.unlink(missing_ok=True)
        raise
    fsync_folder(path.parent)
