"""Publishing to the Hugging Face Hub (``zod-sam push``): a built dataset folder, or a model checkpoint and its card.

What is pushed follows from the path (docs/format.md, "Publishing"):

- a folder with a ``manifest.json`` is a **dataset**: it is verified against its manifest first (a
  missing or changed file refuses the push, naming the file), then ``manifest.json`` and exactly the
  files it lists (card, build report, figures, every Parquet shard) go to a ``dataset`` repository in
  one commit, tagged with the dataset version (``v`` + the manifest's ``dataset_version``);
- a ``.safetensors`` file is a **model checkpoint**: it goes with its card (as ``README.md``) and, for a
  ``zod-sam train`` checkpoint, its JSON sidecar (``<stem>.json``: architecture, options, transforms,
  sha256; checked to describe this file) to a ``model`` repository in one commit, tagged only when a
  tag is given.

:func:`plan_dataset_push` / :func:`plan_model_push` make a :class:`PushPlan` without any network call
(``--dry-run`` prints it); :func:`push` carries it out through ``huggingface_hub.HfApi``. The token is
the client's own (``HF_TOKEN`` or ``hf auth login``); this module never reads it except to scrub it from
error messages, and never prints or logs it.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .errors import ZodSamError
from .hashing import sha256_file
from .version import DatasetVersion

logger = logging.getLogger(__name__)

MANIFEST_NAME = "manifest.json"
CHECKPOINT_SUFFIX = ".safetensors"
DEFAULT_REVISION = "main"
#: ``ORG/NAME``: the Hub's namespace and repository name characters.
_REPO_ID = re.compile(r"[A-Za-z0-9][\w.-]*/[A-Za-z0-9][\w.-]*")


class PublishError(ZodSamError):
    """A push was refused or failed; the message names the file or the repository and says what happened."""


@dataclass(frozen=True)
class PlannedFile:
    """One file of a push.

    Attributes:
        path_in_repo: its path in the Hub repository (POSIX).
        local: the file on disk.
        size: its size in bytes.
        sha256: the sha256 of its content (64 hex digits).
    """

    path_in_repo: str
    local: Path
    size: int
    sha256: str


@dataclass(frozen=True)
class PushPlan:
    """Everything a push will do, decided before any network call.

    Attributes:
        repo_id: ``ORG/NAME``.
        repo_type: ``dataset`` or ``model``.
        revision: the branch committed to.
        tag: the tag created on the commit (None: no tag).
        private: create the repository private (an existing one must already be private).
        files: the files of the one commit, sorted by ``path_in_repo``.
        message: the commit message.
    """

    repo_id: str
    repo_type: str
    revision: str
    tag: str | None
    private: bool
    files: tuple[PlannedFile, ...]
    message: str

    def describe(self) -> str:
        """The plan as text: repository, type, visibility, revision, tag, then one line per file."""
        total = sum(f.size for f in self.files)
        lines = [
            f"repository: {self.repo_id} ({self.repo_type}, {'private' if self.private else 'public when created'})",
            f"revision:   {self.revision}",
            f"tag:        {self.tag or '(none)'}",
            f"commit:     {self.message}",
            f"files:      {len(self.files)}, {total:,} bytes",
        ]
        lines += [f"  {f.size:>14,}  {f.sha256}  {f.path_in_repo}" for f in self.files]
        return "\n".join(lines)


def _check_repo_id(repo_id: str) -> None:
    if not _REPO_ID.fullmatch(repo_id) or ".." in repo_id or repo_id.endswith((".git", ".")):
        raise PublishError(f"--repo-id must be ORG/NAME (letters, digits, '-', '_', '.'), got {repo_id!r}")


def _planned(local: Path, path_in_repo: str, sha256: str | None = None) -> PlannedFile:
    return PlannedFile(path_in_repo, local, local.stat().st_size, sha256 or sha256_file(local))


def plan_dataset_push(
    folder: str | Path, repo_id: str, *, revision: str | None = None, tag: str | None = None, private: bool = False
) -> PushPlan:
    """The push of a built dataset folder: its manifest and every file the manifest lists.

    Raises:
        PublishError: a bad repo id, no readable manifest, or a folder that does not match its manifest
            (the message names the first file that differs).
    """
    from .builders.manifest import verify  # the builders import pydantic configs; a model push needs none

    _check_repo_id(repo_id)
    folder = Path(folder)
    try:
        problems = verify(folder)
    except (ValueError, OSError) as error:  # no or unreadable manifest (ManifestError is a ValueError)
        raise PublishError(f"{folder} is not a verifiable dataset folder: {error}") from None
    if problems:
        more = f" (and {len(problems) - 1} more; run zod-sam verify)" if len(problems) > 1 else ""
        raise PublishError(f"{folder} does not match its manifest, nothing pushed: {problems[0]}{more}")
    manifest = json.loads((folder / MANIFEST_NAME).read_text(encoding="utf-8"))
    version = _dataset_version(manifest)
    files = [_planned(folder / relative, relative, digest) for relative, digest in manifest["outputs"].items()]
    files.append(_planned(folder / MANIFEST_NAME, MANIFEST_NAME))
    return PushPlan(
        repo_id=repo_id,
        repo_type="dataset",
        revision=revision or DEFAULT_REVISION,
        tag=tag or f"v{version}",
        private=private,
        files=tuple(sorted(files, key=lambda f: f.path_in_repo)),
        message=f"ZOD-SAM {version}",
    )


def _dataset_version(manifest: dict) -> str:
    """The manifest's ``dataset_version``; for a manifest written before it existed, made from its fingerprint."""
    if isinstance(manifest.get("dataset_version"), str):
        return manifest["dataset_version"]
    return DatasetVersion(manifest["versions"]["zod-sam-dataset"], manifest["fingerprint"]).label


def plan_model_push(
    checkpoint: str | Path,
    repo_id: str,
    *,
    card: str | Path | None = None,
    revision: str | None = None,
    tag: str | None = None,
    private: bool = False,
) -> PushPlan:
    """The push of a model checkpoint (``.safetensors``), its sidecar when it has one, and its card, which
    becomes the repository's README.md.

    ``card`` defaults to the ``<checkpoint stem>.md`` next to the checkpoint. The sidecar
    (``<stem>.json``, written by ``zod-sam train``) goes as ``<stem>.json`` beside the weights, so that a
    download holds what ``zod-sam eval --weights`` and ``weights add`` read.

    Raises:
        PublishError: a bad repo id, a file that is not a readable safetensors checkpoint, no card, or a
            sidecar that is not a zod-sam checkpoint sidecar of this file (another sha256).
    """
    from safetensors import SafetensorError, safe_open

    _check_repo_id(repo_id)
    checkpoint = Path(checkpoint)
    if checkpoint.suffix != CHECKPOINT_SUFFIX or not checkpoint.is_file():
        raise PublishError(f"{checkpoint} is neither a dataset folder (with {MANIFEST_NAME}) nor a {CHECKPOINT_SUFFIX} checkpoint")
    try:
        with safe_open(str(checkpoint), framework="numpy") as handle:
            if not list(handle.keys()):
                raise PublishError(f"{checkpoint} holds no tensors: not a model checkpoint")
    except (SafetensorError, OSError, ValueError) as error:
        raise PublishError(f"{checkpoint} is not a readable safetensors checkpoint: {' '.join(str(error).split())}") from None
    card = Path(card) if card is not None else checkpoint.with_suffix(".md")
    if not card.is_file():
        raise PublishError(f"no model card {card}: a checkpoint is pushed with its card (--card FILE)")
    weights = _planned(checkpoint, checkpoint.name)
    sidecar = _sidecar_of(checkpoint, weights.sha256)
    files = [weights, _planned(card, "README.md"), *sidecar]
    return PushPlan(
        repo_id=repo_id,
        repo_type="model",
        revision=revision or DEFAULT_REVISION,
        tag=tag,
        private=private,
        files=tuple(sorted(files, key=lambda f: f.path_in_repo)),
        message=f"{checkpoint.name} and its card" + (" and sidecar" if sidecar else ""),
    )


def _sidecar_of(checkpoint: Path, sha256: str) -> list[PlannedFile]:
    """The checkpoint's sidecar as a planned file (none without one); PublishError when it describes other weights."""
    from .errors import CheckpointError
    from .model_zoo.sidecars import read_sidecar, sidecar_path

    sidecar = sidecar_path(checkpoint)
    if not sidecar.exists():
        return []
    if not sidecar.is_file():
        raise PublishError(f"{sidecar} is not a regular file; nothing pushed")
    try:
        recorded = read_sidecar(checkpoint).get("weights_sha256")
    except CheckpointError as error:
        raise PublishError(f"{error}; nothing pushed") from None
    if recorded != sha256:
        raise PublishError(f"{sidecar} describes other weights (sha256 {recorded}) than {checkpoint.name} ({sha256}); nothing pushed")
    return [_planned(sidecar, sidecar.name)]


def plan_push(target: str | Path, repo_id: str, *, card: str | Path | None = None, **options) -> PushPlan:
    """The plan for ``target``: a dataset folder (it holds ``manifest.json``) or a ``.safetensors`` checkpoint."""
    target = Path(target)
    if target.is_dir():
        if card is not None:
            raise PublishError("--card is for model checkpoints; a dataset folder pushes its own README.md")
        return plan_dataset_push(target, repo_id, **options)
    return plan_model_push(target, repo_id, card=card, **options)


def _scrubbed(text: str) -> str:
    """``text`` with the Hub token (if one is configured) replaced by ``***``, on one line."""
    from huggingface_hub import get_token

    token = get_token()
    text = " ".join(str(text).split())
    return text.replace(token, "***") if token else text


def _failure(error: BaseException) -> str:
    return f"{type(error).__name__}: {_scrubbed(str(error)) or 'no message'}"


def push(plan: PushPlan, api=None) -> str:
    """Carry out ``plan`` on the Hub; returns the commit's URL.

    Creates the repository when missing, the branch when it is not ``main``, then makes ONE commit of
    all files and, only once it succeeded, the tag on that commit. ``api`` is a
    ``huggingface_hub.HfApi`` (default: a new one, with the client's own token).

    Raises:
        PublishError: the repository exists public while ``private`` was asked, the upload failed (no
            tag is created), or the tag could not be created (the commit stays; the message names it).
    """
    from huggingface_hub import CommitOperationAdd, HfApi

    api = api if api is not None else HfApi()
    where = f"{plan.repo_type} repository {plan.repo_id}"
    try:
        api.create_repo(plan.repo_id, repo_type=plan.repo_type, private=plan.private, exist_ok=True)
        if plan.private and not api.repo_info(plan.repo_id, repo_type=plan.repo_type).private:
            raise PublishError(f"the {where} exists and is public; --private cannot change that, nothing pushed")
        if plan.revision != DEFAULT_REVISION:
            api.create_branch(plan.repo_id, branch=plan.revision, repo_type=plan.repo_type, exist_ok=True)
        operations = [CommitOperationAdd(path_in_repo=f.path_in_repo, path_or_fileobj=str(f.local)) for f in plan.files]
        logger.info("pushing %d files to %s at %s", len(operations), where, plan.revision)
        commit = api.create_commit(
            plan.repo_id, operations, commit_message=plan.message, repo_type=plan.repo_type, revision=plan.revision
        )
    except PublishError:
        raise
    except Exception as error:  # the Hub client's HTTP, connection and timeout errors (classes differ by version)
        raise PublishError(f"push to the {where} failed, nothing was tagged: {_failure(error)}") from error
    if plan.tag:
        try:
            api.create_tag(plan.repo_id, tag=plan.tag, revision=commit.oid, repo_type=plan.repo_type, tag_message=plan.message)
        except Exception as error:  # as above
            raise PublishError(
                f"committed {commit.oid} to the {where} but could not create tag {plan.tag}: {_failure(error)}"
            ) from error
    return commit.commit_url


def run_push(
    target: str | Path,
    repo_id: str,
    *,
    revision: str | None = None,
    tag: str | None = None,
    private: bool = False,
    card: str | Path | None = None,
    dry_run: bool = False,
    echo: Callable[[str], None] = print,
) -> PushPlan:
    """``zod-sam push``: plan, then print the plan (``dry_run``: and stop, no network call) or push it."""
    plan = plan_push(target, repo_id, card=card, revision=revision, tag=tag, private=private)
    if dry_run:
        echo("push plan (dry run: nothing is sent)\n" + plan.describe())
        return plan
    echo(plan.describe())
    url = push(plan)
    echo(f"pushed {len(plan.files)} files: {url}" + (f" (tag {plan.tag})" if plan.tag else ""))
    return plan
