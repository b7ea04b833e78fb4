"""The output folder of a build or merge: what it holds, and replacing it without losing anything.

zod-sam only ever replaces a folder that is empty or holds only what zod-sam writes: a dataset (its
``manifest.json`` is a zod-sam manifest and lists every file under ``data/`` and ``figures/``), an
unfinished build (its ``_work/`` folder), the folder lock, ``stats`` outputs and the temporary files
of interrupted writes (:data:`..atomic.TEMP_NAME`). Anything else is refused before any work starts,
with or without ``--overwrite``: nothing is deleted that we did not write.

A finished dataset is replaced by writing the new one beside it, in a staging folder
``.<OUT>.new-XXXXXXXX``, and swapping the two folders in one ``renameat2(RENAME_EXCHANGE)`` (Linux): an
interrupted overwrite leaves the old dataset intact or the new one complete, never a mix. Where the
swap is not supported, two renames are used (the old folder is moved aside first, into
``.<OUT>.old-XXXXXXXX``, so both stay complete on disk whatever happens between them).

What a kill leaves behind (temporary files, a staging folder, a work folder of no more use) is removed
by the next build or merge of the folder (:func:`claim_output`), which holds the folder's lock first:
a staging folder belongs to the process holding that lock until the swap, so no other process removes
a running build's staging folder.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import re
import stat
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fnmatch import fnmatch
from pathlib import Path

from ..atomic import temp_of
from ..filetree import entry_kind, remove_tree, walk
from .folder import OUTPUT_NAMES
from .lock import LOCK_NAME
from .manifest import MANIFEST_FORMAT, MANIFEST_NAME, load_json, unlisted_entries
from .work import PLAN_NAME, WORK_DIR, BuildError, BuildPlan, done_batches

#: Top-level names zod-sam writes into a dataset folder (``stats`` writes ``table_one.<config>.json``).
OUR_NAMES = (*OUTPUT_NAMES, WORK_DIR, LOCK_NAME)
OUR_PATTERNS = ("table_one.*.json",)
SHOWN_NAMES = 3
#: The random part of a staging or aside folder's name (``tempfile.mkdtemp``'s).
_RANDOM = "[a-z0-9_]{8}"


def _is_ours(name: str) -> bool:
    """A top-level name zod-sam writes, or the temporary name of one of its files."""
    name = temp_of(name) or name
    return name in OUR_NAMES or any(fnmatch(name, p) for p in OUR_PATTERNS)


@dataclass(frozen=True)
class FolderState:
    """What an output folder holds.

    Attributes:
        dataset: a finished zod-sam dataset (its manifest, parsed).
        work: an unfinished build's work folder is there (``_work/``).
    """

    dataset: dict | None
    work: bool

    @property
    def empty(self) -> bool:
        return self.dataset is None and not self.work


def _read_manifest(path: Path) -> dict | None:
    """The zod-sam manifest at ``path``, or None when it is not one (or not a regular file)."""
    if entry_kind(path) != "file":
        return None
    try:
        data = load_json(path)
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("format") == MANIFEST_FORMAT and isinstance(data.get("outputs"), dict) else None


def _foreign_names(out: Path, manifest: dict | None) -> list[str]:
    """Entries of ``out`` that zod-sam did not write (relative paths)."""
    foreign = sorted(entry.name for entry in os.scandir(out) if not _is_ours(entry.name))
    if manifest is not None:
        foreign += [relative for relative, _ in unlisted_entries(out, manifest["outputs"])]
    return foreign


def inspect_folder(out: Path) -> FolderState:
    """What ``out`` holds; raises :class:`BuildError` when it holds anything zod-sam did not write.

    A folder with a zod-sam manifest is ours when the manifest lists every file under ``data/`` and
    ``figures/``; one without a manifest only when it holds a work folder (an unfinished build, maybe
    stopped while writing those two folders in place, which happens only where no dataset was).
    """
    if not out.exists():
        return FolderState(None, False)
    if not out.is_dir():  # a symlink to a folder is followed: a cluster's scratch folder often is one
        raise BuildError(f"{out} is not a folder; nothing was changed")
    work = entry_kind(out / WORK_DIR) == "folder"
    manifest = _read_manifest(out / MANIFEST_NAME)
    foreign = _foreign_names(out, manifest)
    if manifest is None and not work:  # our names, but no build of ours: the user's files
        foreign = foreign or sorted(entry.name for entry in os.scandir(out) if entry.name != LOCK_NAME and temp_of(entry.name) is None)
    if foreign:
        shown = ", ".join(foreign[:SHOWN_NAMES]) + (f" and {len(foreign) - SHOWN_NAMES} more" if len(foreign) > SHOWN_NAMES else "")
        raise BuildError(
            f"{out} holds files zod-sam did not write ({shown}); nothing was changed: build into an empty or new folder"
        )
    return FolderState(manifest, work)


def _temporary_files(out: Path) -> list[Path]:
    """The temporary files of interrupted writes: ours at the top level of ``out``, and any in its work folder."""
    found = [out / entry.name for entry in os.scandir(out) if temp_of(entry.name) and _is_ours(entry.name) and entry.is_file(follow_symlinks=False)]
    found += [out / WORK_DIR / relative for relative, kind in walk(out / WORK_DIR) if kind == "file" and temp_of(relative.rsplit("/", 1)[-1])]
    return found


def _beside(out: Path, kind: str) -> list[Path]:
    """The staging (``kind`` ``new``) or aside (``old``) folders of ``out`` that a kill left beside it."""
    pattern = re.compile(re.escape(f".{out.name}.{kind}-") + _RANDOM)
    return sorted(out.parent / entry.name for entry in os.scandir(out.parent) if pattern.fullmatch(entry.name) and entry.is_dir(follow_symlinks=False))


def _stale_work(out: Path, state: FolderState) -> bool:
    """The work folder is of no use: it committed no batch (a build that failed to start), or it is the
    finished dataset's own (a kill while it was being removed) or unreadable beside a dataset."""
    work = out / WORK_DIR
    if not done_batches(work):
        return True
    if state.dataset is None:
        return False
    try:
        identity = BuildPlan.from_file(work / PLAN_NAME).identity
    except BuildError:
        return True
    return identity == state.dataset.get("identity")


def claim_output(out: Path) -> FolderState:
    """What ``out`` holds, once what interrupted runs left there is removed; call it holding the folder's lock.

    Removed: temporary files of interrupted writes (top level and work folder), staging folders of
    interrupted overwrites beside ``out`` (and empty aside folders), and a work folder of no use (see
    :func:`_stale_work`). Raises :class:`BuildError` (:func:`inspect_folder`), removing nothing, when
    ``out`` holds anything zod-sam did not write.
    """
    state = inspect_folder(out)
    for folder in _beside(out, "new"):
        _remove_quietly(folder)
    for folder in _beside(out, "old"):
        with contextlib.suppress(OSError):
            folder.rmdir()  # only when empty: a kill between the renames of the fallback swap leaves a dataset in it
    for file in _temporary_files(out):
        file.unlink(missing_ok=True)
    if state.work and _stale_work(out, state):
        discard_build(out, keep_dataset=state.dataset is not None)
        return FolderState(state.dataset, False)
    return state


def discard_build(out: Path, *, keep_dataset: bool) -> None:
    """Remove the unfinished build of ``out`` (:func:`discard_work`). Without ``keep_dataset`` (no finished
    dataset there) the outputs it may have written in place go first, so that an interruption leaves a
    folder still recognisably ours (a work folder beside our names)."""
    if not keep_dataset:
        for name in [*OUTPUT_NAMES, *(entry.name for entry in os.scandir(out) if temp_of(entry.name) and _is_ours(entry.name))]:
            remove_tree(out / name)
    discard_work(out / WORK_DIR)


def discard_work(work: Path) -> None:
    """Remove a work folder, its plan first: a half-removed work folder is never taken for a resumable build."""
    (work / PLAN_NAME).unlink(missing_ok=True)
    remove_tree(work)


def _remove_quietly(folder: Path) -> None:
    """Remove a folder of ours that nothing needs any more; one that resists is left for the next run."""
    try:
        remove_tree(folder)
    except OSError:
        pass


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def exchange(a: Path, b: Path) -> None:
    """Swap the folders ``a`` and ``b`` (same file system): atomically where the kernel can.

    Raises OSError when neither the atomic swap nor the rename fallback works (e.g. ``b`` is a mount point).
    """
    renameat2 = getattr(ctypes.CDLL(None, use_errno=True), "renameat2", None)
    if renameat2 is not None:
        if renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
            return
        code = ctypes.get_errno()
        if code not in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP):
            raise OSError(code, f"cannot swap {a} and {b}: {os.strerror(code)}", str(b))
    aside = Path(tempfile.mkdtemp(dir=b.parent, prefix=f".{b.name}.old-"))
    os.rename(b, aside / b.name)
    os.rename(a, b)
    os.rename(aside / b.name, a)
    aside.rmdir()


def publish(out: Path, write: Callable[[Path], dict], done_with: Sequence[Path] = ()) -> dict:
    """Write a dataset with ``write(folder)`` (returns the report) and put it at ``out``.

    When ``out`` holds an older finished dataset, the new one is written beside it (a staging folder)
    and swapped in (:func:`exchange`), and the old folder (our outputs and everything else of ours
    inside it) is removed. Otherwise ``out`` holds nothing finished and ``write(out)`` writes in place
    (the manifest, written last, marks the folder complete), and then the folders ``done_with`` (our
    work folders inside ``out``) are removed. Either way nothing of ``out`` is touched once the new
    dataset is in place, so a process that locks ``out`` after that moment finds only what is its own.
    """
    if _read_manifest(out / MANIFEST_NAME) is None:
        report = write(out)
        for folder in done_with:
            discard_work(folder)
        return report
    staging = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.new-"))
    try:
        report = write(staging)
        os.chmod(staging, stat.S_IMODE(out.stat().st_mode))
        exchange(staging, out)
    except BaseException:
        _remove_quietly(staging)
        raise
    _remove_quietly(staging)  # now the old folder, with the work folders; what resists goes on the next run
    return report
