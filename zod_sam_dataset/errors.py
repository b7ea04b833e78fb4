"""The one base class of the library's user-facing errors.

Every error that bad input can cause (a config, a frame list, a dataset tree or frame, a checkpoint,
weights, a manifest, a build folder) derives from :class:`ZodSamError`. Its message is one line that
names what is wrong and where (the file, the frame, the field). Anything else that escapes the library
is a bug. The ``zod-sam`` CLI reports a :class:`ZodSamError` as ``zod-sam: error: <message>`` with exit
code 2 and any other exception with its traceback and a request to report it (exit code 70).

It also holds the error families that more than one subpackage raises (:class:`CheckpointError`: SAM
checkpoints of the predictors and training checkpoints alike). This module imports nothing, so that
every other module (and the CLI before any heavy import) can use it.
"""

from __future__ import annotations


class ZodSamError(Exception):
    """Base of every user-facing error of zod-sam-dataset: the message says what is wrong and where.

    Subclasses keep a second, builtin base where callers catch that (``ConfigError`` is a ``ValueError``,
    ``CheckpointNotFoundError`` a ``FileNotFoundError``, ...), so catching the builtin still works.
    """


class UsageError(ZodSamError, ValueError):
    """Bad command-line input (a combination of flags, a path that is not a folder); the CLI reports it
    as one line with exit code 2."""


class CheckpointError(ZodSamError, ValueError):
    """A checkpoint that cannot be used as asked; the message names the file or folder.

    Raised for a SAM-family checkpoint (corrupt, of another backend or model size, failing its sha256
    check) and for a ``zod-sam train`` checkpoint or run folder (no or a foreign sidecar, a resume that
    does not match the run, a name already registered).
    """


class CheckpointNotFoundError(CheckpointError, FileNotFoundError):
    """No checkpoint file was given, or the file does not exist."""
