"""The model zoo's error types, all derived from the library's :class:`~zod_sam_dataset.errors.ZodSamError`."""

from __future__ import annotations

from ..errors import ZodSamError


class ModelZooError(ZodSamError):
    """Base of the model zoo's errors."""


class ModelArgumentError(ModelZooError, ValueError):
    """An argument of a model constructor is invalid (mode, class count, input size, options)."""


class ModelLoadError(ModelZooError, ValueError):
    """A model-zoo model that cannot be built as asked for scoring: an unknown entry point, weights trained
    for another model, preset or mode, or a class count other than the preset's."""


class UnknownModelError(ModelZooError, KeyError):
    """A name that is not a registered architecture, specialist preset or entry point."""

    def __str__(self) -> str:  # KeyError would show the message quoted
        return str(self.args[0]) if self.args else ""


class WeightsError(ModelZooError, RuntimeError):
    """A weights file or name cannot be used; the message names the file or name and the reason."""


class UnknownWeightsError(WeightsError):
    """A ``weights=`` value is neither a registered name of that model nor an existing file."""


class ChecksumError(WeightsError):
    """A file's sha256 differs from the expected one (corrupt download, edited or wrong file)."""


class CorruptWeightsError(WeightsError):
    """A file cannot be parsed as safetensors / a weights-only torch file (e.g. truncated)."""


class UnsafeCheckpointError(WeightsError):
    """A pickled file references Python objects outside the weights-only allowlist."""


class StateDictMismatchError(WeightsError):
    """A state dict does not fit the model: missing or unexpected keys, shapes, dtypes or layouts."""


class ConversionError(WeightsError):
    """A reference checkpoint cannot be converted; the message names the file and the offending keys."""


class EnsembleBundleError(WeightsError):
    """A file that is not a valid specialist-ensemble bundle, or metadata that cannot describe one."""
