"""Pydantic configs for every stage, with the defaults of docs/method.md, YAML/JSON loading, canonical dump and hash.

Every number of the method (docs/method.md) is a field here. Configs are frozen and reject unknown
keys, non-finite floats and sizes outside sane bounds, so a typo in a YAML file fails loudly with the
field's name instead of being silently ignored; YAML and JSON files with a key given twice are refused.

Validation is strict (pydantic strict mode; files and dicts are validated as JSON data): an int field
takes only an integer (not ``"75"``, ``true`` or ``75.0``), a float field a number but not a bool or a
string, a string field only a string, a bool field only ``true``/``false``. YAML files are read with
YAML 1.2 core-schema scalars (:func:`_yaml_mapping`), so ``on``/``yes``/``no`` are strings and ``1:30``
is not the sexagesimal 90.

The predictor config is a union discriminated by ``backend`` (:data:`PredictorConfig`): each backend
has only its own fields, so a GrabCut setting cannot enter a SAM build's identity. Fields listed in a
config's ``RUNTIME_FIELDS`` steer how a build runs, not what it writes (the device, the
checkpoint's path): :func:`identity_dict` leaves them out of the build fingerprint.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import typing
from pathlib import Path
import re
from collections.abc import Callable
from typing import Annotated, Any, ClassVar, Literal, TypeVar, Union

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, TypeAdapter, ValidationError, field_validator, model_validator

from . import taxonomy
from .devices import DEVICE_CHOICES, DEVICE_PATTERN
from .errors import ZodSamError

T = TypeVar("T", bound="StrictModel")
logger = logging.getLogger(__name__)


class ConfigError(ZodSamError, ValueError):
    """A config file or value is invalid; the message names the file and the field."""


#: Upper bounds of the image sizes (pixels): above them a build would allocate tens of GB or hit
#: OpenCV's limits (``working_long_side: 1e11`` was a MemoryError, ``output_short_side: 1e9`` a cv2.error).
#: 8192 is twice the long side of a ZOD camera image (3848), 4096 above its short side (2168).
MAX_WORKING_LONG_SIDE = 8192
MAX_OUTPUT_SIDE = 4096


class StrictModel(BaseModel):
    """Base of all configs: frozen, no unknown keys, no type coercion, every float finite (NaN and +-inf refused).

    Strict mode: constructors take the field's own type (a tuple for a tuple field: lists are taken
    from files and dicts, which :func:`parse_config` validates as JSON data).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, strict=True)

    #: Fields that steer how a build runs, not the bytes it writes (see :func:`identity_dict`).
    RUNTIME_FIELDS: ClassVar[tuple[str, ...]] = ()


def check_object_class(name: str) -> str:
    if name not in taxonomy.OBJECT_CLASSES:
        raise ValueError(f"unknown class name {name!r}; known: {', '.join(taxonomy.OBJECT_CLASSES)}")
    return name


class PromptConfig(StrictModel):
    """Stage 1, prompt selection (docs/method.md section 3)."""

    class_map: dict[str, str] = Field(default_factory=lambda: dict(taxonomy.ZOD_CLASS_MAP))
    min_size: dict[str, float] = Field(default_factory=lambda: dict(taxonomy.DEFAULT_MIN_SIZE))
    max_size_fraction: float = Field(0.4, gt=0.0, le=1.0, description="drop if w > f*W or h > f*H")
    max_aspect: float = Field(8.0, ge=1.0, description="drop if max(w,h)/min(w,h) exceeds it")
    dedup_iou: float = Field(0.3, ge=0.0, le=1.0, description="merge a box into a kept one above this IoU")
    top_k: int = Field(75, ge=1, le=10_000, description="keep at most this many boxes, largest first")
    skip_unclear: bool = False
    skip_artificial: bool = False

    @field_validator("class_map")
    @classmethod
    def _class_map_targets(cls, value: dict[str, str]) -> dict[str, str]:
        for zod_class, target in value.items():
            if target not in taxonomy.OBJECT_CLASSES:
                raise ValueError(
                    f"class_map[{zod_class!r}] = {target!r} is not a class; known: {', '.join(taxonomy.OBJECT_CLASSES)}"
                )
        return value

    @field_validator("min_size")
    @classmethod
    def _min_sizes(cls, value: dict[str, float]) -> dict[str, float]:
        for name, size in value.items():
            check_object_class(name)
            if size < 0:
                raise ValueError(f"min_size[{name!r}] must be >= 0, got {size}")
        missing = set(taxonomy.OBJECT_CLASSES) - set(value)
        if missing:
            raise ValueError(f"min_size lacks classes {sorted(missing)}")
        return value



class SamFamilyConfig(StrictModel):
    """Stage 2 with a SAM-family model: the fields of ``sam``, ``hq_sam`` and ``sam2`` (docs/method.md section 4).

    ``encoder_batch`` frames go through the image encoder in one forward (prompts stay per frame),
    ``batch_size`` prompts through the decoder, and both forwards run on ``threads`` torch intra-op
    threads: all three are part of the build's identity, since float sums round by the shapes and the
    thread count of the forward (a mask logit at ``mask_threshold`` flips). So on one machine and device
    a SAM build's bytes do not depend on ``--num-proc``, the shard split or the machine's core count.
    """

    RUNTIME_FIELDS: ClassVar[tuple[str, ...]] = ("sam_checkpoint", "sam_checkpoint_sha256", "device")

    backend: str
    sam_model: str
    working_long_side: int = Field(1024, ge=16, le=MAX_WORKING_LONG_SIDE, description="long side of the working resolution")
    sam_checkpoint: str | None = Field(None, description="path to the checkpoint (.pth / .pt); identified by its sha256")
    sam_checkpoint_sha256: str | None = Field(
        None, pattern=r"^[0-9a-fA-F]{64}$", description="expected sha256 of the checkpoint, if known"
    )
    batch_size: int | None = Field(
        None, ge=1, le=4096, description="prompts per decoder call; None: 4 on CPU, 64 (docs/method.md section 4) on accelerators"
    )
    mask_threshold: float = 0.0
    device: str = Field("cpu", description="cpu, cuda, cuda:N or mps (checked against the machine when a build starts)")
    autocast: Literal["none", "fp16", "bf16"] = Field("none", description="mixed precision, CUDA only")
    encoder_batch: int = Field(1, ge=1, le=64, description="frames per image-encoder forward")
    threads: int = Field(
        1, ge=1, le=256, description="torch intra-op threads of the model's forwards (the caller's count is restored after)"
    )

    @field_validator("device")
    @classmethod
    def _device_syntax(cls, value: str) -> str:
        if not DEVICE_PATTERN.fullmatch(value):  # the machine is checked when a build starts (..devices.check_device)
            raise ValueError(f"{value!r} is not a device: use {DEVICE_CHOICES}")
        return value


#: The image encoders of the ViT backends: the package's own, or attention through
#: ``scaled_dot_product_attention`` (:mod:`.predictors.fast_encoder`; rounds differently, so it is
#: part of the build's identity).
Encoder = Literal["reference", "fast"]


class SamPredictorConfig(SamFamilyConfig):
    """Stage 2 with Segment Anything, the segment-anything package (docs/method.md section 4)."""

    backend: Literal["sam"] = "sam"
    sam_model: Literal["vit_h", "vit_l", "vit_b"] = "vit_h"
    encoder: Encoder = "reference"


class HqSamPredictorConfig(SamFamilyConfig):
    """Stage 2 with HQ-SAM, the segment-anything-hq package (docs/method.md section 4)."""

    backend: Literal["hq_sam"] = "hq_sam"
    sam_model: Literal["vit_h", "vit_l", "vit_b", "vit_tiny"] = "vit_h"
    encoder: Encoder = "reference"
    hq_token_only: bool = Field(False, description="the HQ token's mask alone (True) or SAM's mask corrected by it (False)")

    @model_validator(mode="after")
    def _fast_needs_a_vit(self) -> "HqSamPredictorConfig":
        if self.encoder == "fast" and self.sam_model == "vit_tiny":
            raise ValueError("encoder: fast needs a ViT encoder (vit_h, vit_l, vit_b); vit_tiny's TinyViT has its own attention")
        return self


#: SAM 2 model names: the stems of the released checkpoint files.
SAM2_MODELS: tuple[str, ...] = tuple(
    f"{release}_hiera_{size}" for release in ("sam2.1", "sam2") for size in ("tiny", "small", "base_plus", "large")
)


class Sam2PredictorConfig(SamFamilyConfig):
    """Stage 2 with SAM 2's image predictor, the sam2 package (docs/method.md section 4)."""

    backend: Literal["sam2"] = "sam2"
    sam_model: Literal[SAM2_MODELS] = "sam2.1_hiera_large"  # type: ignore[valid-type]
    dynamic_multimask_via_stability: bool = Field(
        True, description="an unstable single mask falls back to the best multimask output (build_sam2's default)"
    )


class GrabCutPredictorConfig(StrictModel):
    """Stage 2 with OpenCV GrabCut (docs/method.md section 4)."""

    backend: Literal["grabcut"] = "grabcut"
    working_long_side: int = Field(1024, ge=16, le=MAX_WORKING_LONG_SIDE, description="long side of the working resolution")
    grabcut_iterations: int = Field(3, ge=1, le=100)
    grabcut_roi_margin: float = Field(
        0.5, ge=0.0, le=10.0, description="GrabCut runs on the box grown by this fraction of its longer side per edge"
    )
    grabcut_min_fill: float = Field(
        0.45,
        ge=0.0,
        le=1.0,
        description="a GrabCut mask covering less of its box than this is taken as failed: the box mask is used",
    )


class BoxPredictorConfig(StrictModel):
    """Stage 2 with the box itself as the mask (docs/method.md section 4)."""

    backend: Literal["box"] = "box"
    working_long_side: int = Field(1024, ge=16, le=MAX_WORKING_LONG_SIDE, description="long side of the working resolution")


BACKENDS: tuple[str, ...] = ("sam", "hq_sam", "sam2", "grabcut", "box")
#: The backends that run a SAM-family model (torch, a checkpoint): configs of :class:`SamFamilyConfig`.
MODEL_BACKENDS: tuple[str, ...] = ("sam", "hq_sam", "sam2")
#: The ``sam_model`` names each model backend accepts.
MODEL_SIZES: dict[str, tuple[str, ...]] = {
    config.model_fields["backend"].default: typing.get_args(config.model_fields["sam_model"].annotation)
    for config in (SamPredictorConfig, HqSamPredictorConfig, Sam2PredictorConfig)
}


def _backend_of(value: Any) -> str:
    """The union tag of a predictor config or its dict: its ``backend`` (``sam`` when not given)."""
    backend = value.get("backend", "sam") if isinstance(value, dict) else getattr(value, "backend", None)
    return backend if backend in BACKENDS else "unknown"


#: Stage 2's config: one model per backend, chosen by ``backend`` (default ``sam``).
PredictorConfig = Annotated[
    Union[
        Annotated[SamPredictorConfig, Tag("sam")],
        Annotated[HqSamPredictorConfig, Tag("hq_sam")],
        Annotated[Sam2PredictorConfig, Tag("sam2")],
        Annotated[GrabCutPredictorConfig, Tag("grabcut")],
        Annotated[BoxPredictorConfig, Tag("box")],
    ],
    Discriminator(
        _backend_of,
        custom_error_type="invalid_backend",
        custom_error_message="backend must be one of 'sam', 'hq_sam', 'sam2', 'grabcut', 'box'",
    ),
]

_PREDICTOR_ADAPTER = TypeAdapter(PredictorConfig)


def predictor_config(**fields: Any) -> SamFamilyConfig | GrabCutPredictorConfig | BoxPredictorConfig:
    """The predictor config of ``fields["backend"]`` (``sam`` when absent) holding ``fields``.

    Raises pydantic's ``ValidationError`` for a field the backend does not have or a bad value.
    """
    return _PREDICTOR_ADAPTER.validate_python(fields)


#: A predictor config whose estimated cost per frame (:func:`predictor_cost_factor`) is more than this
#: many times its backend's default is warned about when a build starts (docs/method.md section 4).
COST_WARNING_FACTOR = 10.0
#: The predictor fields :func:`predictor_cost_factor` reads.
_COST_FIELDS = {"working_long_side", "grabcut_iterations", "grabcut_roi_margin"}


def predictor_cost_factor(predictor: SamPredictorConfig | GrabCutPredictorConfig | BoxPredictorConfig) -> float:
    """Estimated time (and mask memory) per frame of ``predictor`` relative to its backend's default config.

    Every backend makes its masks at the working resolution: (working_long_side / 1024)^2. GrabCut
    also scales with its iterations (/ 3) and the area of its region of interest, the box grown by
    ``grabcut_roi_margin`` of its longer side per edge: ((1 + 2 margin) / 2)^2. A first-order estimate
    (GrabCut's cost is about linear in pixels x iterations), not a measurement.
    """
    default = type(predictor)()
    factor = (predictor.working_long_side / default.working_long_side) ** 2
    if isinstance(predictor, GrabCutPredictorConfig):
        factor *= predictor.grabcut_iterations / default.grabcut_iterations
        factor *= ((1 + 2 * predictor.grabcut_roi_margin) / (1 + 2 * default.grabcut_roi_margin)) ** 2
    return factor


def warn_if_costly(predictor: SamPredictorConfig | GrabCutPredictorConfig | BoxPredictorConfig) -> float:
    """Log one warning when :func:`predictor_cost_factor` exceeds :data:`COST_WARNING_FACTOR`; returns the factor."""
    factor = predictor_cost_factor(predictor)
    if factor > COST_WARNING_FACTOR:
        default = type(predictor)()
        changed = ", ".join(
            f"{name} {value}" for name, value in predictor.model_dump(include=_COST_FIELDS).items() if value != getattr(default, name)
        )
        logger.warning(
            "predictor %s with %s: about %.0fx the default's mask time and memory per frame (an estimate; "
            "warned above %gx, docs/method.md section 4)",
            predictor.backend, changed, factor, COST_WARNING_FACTOR,
        )
    return factor


class GeometryConfig(StrictModel):
    """Output geometry (docs/method.md section 5)."""

    output_short_side: int = Field(768, ge=8, le=MAX_OUTPUT_SIDE, description="short side of the short-side config (frames-<short side>), aspect kept")
    square_size: int = Field(384, ge=8, le=MAX_OUTPUT_SIDE, description="side of the squashed square config (frames-<square>)")


class FusionConfig(StrictModel):
    """Priority fusion (docs/method.md section 5)."""

    priority: tuple[str, ...] = Field(taxonomy.DEFAULT_PRIORITY, description="highest priority first")

    @field_validator("priority")
    @classmethod
    def _priority_is_permutation(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        for name in value:
            check_object_class(name)
        if sorted(value) != sorted(taxonomy.OBJECT_CLASSES):
            raise ValueError(f"priority must list each of {list(taxonomy.OBJECT_CLASSES)} exactly once, got {list(value)}")
        return value


class CameraLabelConfig(StrictModel):
    """Camera-only labels (docs/method.md section 6)."""

    border_fraction: float = Field(0.01, ge=0.0, le=0.5)
    border_min_rows: int = Field(5, ge=0, le=MAX_OUTPUT_SIDE)
    small_component_pixels: int = Field(25, ge=0, description="components below this size are 'small'")
    small_component_action: Literal["keep", "ignore", "background"] = "keep"


class LidarConfig(StrictModel):
    """LiDAR projection, LiDAR image and LiDAR-only labels (docs/method.md section 7)."""

    num_before: int = Field(1, ge=0, le=50)
    num_after: int = Field(1, ge=0, le=50)
    compensate_to: Literal["camera", "lidar"] = Field(
        "camera",
        description="time the neighbour sweeps are motion-compensated to: the camera keyframe time (the image "
        "the labels live in, as the reference) or the key LiDAR sweep's core time (the devkit's default)",
    )
    margin_px: float = Field(10.0, ge=0.0, le=10_000.0, description="image margin in original pixels")
    x_range: tuple[float, float] = (-50.0, 50.0)
    y_range: tuple[float, float] = (-50.0, 50.0)
    z_range: tuple[float, float] = (0.0, 100.0)
    coverage_threshold: int = Field(3, ge=0, le=255, description="covered = any channel above this")
    max_depth: float = Field(100.0, gt=0.0)
    density_window: int = Field(7, ge=1, le=255)
    ignore_density_below: float = Field(0.25, ge=0.0, le=1.0)
    ignore_depth_above: float = Field(90.0, gt=0.0)
    border_fraction: float = Field(0.005, ge=0.0, le=0.5)
    border_min_rows: int = Field(3, ge=0, le=MAX_OUTPUT_SIDE)
    min_object_pixels: int = Field(5, ge=0)
    object_density_min: float = Field(0.12, ge=0.0, le=1.0)
    object_depth_max: float = Field(60.0, gt=0.0)
    on_missing: Literal["error", "empty"] = Field("error", description="missing/unreadable sweeps")

    @field_validator("x_range", "y_range", "z_range")
    @classmethod
    def _ordered(cls, value: tuple[float, float]) -> tuple[float, float]:
        if not value[0] < value[1]:
            raise ValueError(f"range must be (low, high) with low < high, got {value}")
        return value


class RefineConfig(StrictModel):
    """Iseauto SAM edge refinement (docs/method.md section 8)."""

    prompt: Literal["point", "box"] = Field("point", description="SAM prompt per component; grabcut and box always use the box")
    margin: int = Field(8, ge=0, le=MAX_OUTPUT_SIDE, description="changes stay in the component's box grown by this (px)")
    max_changes: float = Field(0.10, ge=0.0, le=1.0, description="a step changing more than this fraction of the component is skipped")
    iterations: int = Field(1, ge=0, le=100, description="expansion/contraction pairs")


class ZodSourceConfig(StrictModel):
    """How ZOD frames are read."""

    version: Literal["mini", "full"] = "full"
    anonymization: Literal["blur", "dnat"] = "blur"


class ZodBuildConfig(StrictModel):
    """Everything that determines a ZOD-SAM build's output (hashed into the dataset fingerprint)."""

    dataset: Literal["zod-sam"] = "zod-sam"
    source: ZodSourceConfig = ZodSourceConfig()
    prompts: PromptConfig = PromptConfig()
    predictor: PredictorConfig = SamPredictorConfig()
    fusion: FusionConfig = FusionConfig()
    geometry: GeometryConfig = GeometryConfig()
    camera_labels: CameraLabelConfig = CameraLabelConfig()
    lidar: LidarConfig = LidarConfig()
    split_seed: int = Field(0, ge=0, lt=2**63)
    split_fractions: tuple[float, float, float] = (0.5, 0.25, 0.25)

    @model_validator(mode="after")
    def _fractions(self) -> "ZodBuildConfig":
        if any(f < 0 for f in self.split_fractions) or abs(sum(self.split_fractions) - 1.0) > 1e-9:
            raise ValueError(f"split_fractions must be non-negative and sum to 1, got {self.split_fractions}")
        return self


def _ordered_range(value: tuple[float, float]) -> tuple[float, float]:
    if not value[0] < value[1]:
        raise ValueError(f"range must be (low, high) with low < high, got {value}")
    return value


class IseautoLidarConfig(StrictModel):
    """The Iseauto LiDAR image (docs/method.md sections 7.6 and 8) on camera-aligned axes.

    X right = -y, Y down = -z, Z forward = x of the LiDAR frame (x forward, y left, z up); each
    channel linear over its range, clipped, x255; nearest point wins per pixel.
    """

    x_range: tuple[float, float] = (-50.0, 50.0)
    y_range: tuple[float, float] = (-50.0, 50.0)
    z_range: tuple[float, float] = (0.0, 100.0)

    _ordered = field_validator("x_range", "y_range", "z_range")(_ordered_range)


class IseautoBuildConfig(StrictModel):
    """Everything that determines an Iseauto-SAM build's output (hashed into the dataset fingerprint).

    ``split``: ``published`` (the 2,400-frame lists shipped in ``data/iseauto_split/``; every frame
    must be in them) or ``sequence-disjoint`` (seeded; no recording in two splits).
    """

    dataset: Literal["iseauto-sam"] = "iseauto-sam"
    predictor: PredictorConfig = SamPredictorConfig()
    refine: RefineConfig = RefineConfig()
    geometry: GeometryConfig = GeometryConfig()
    lidar: IseautoLidarConfig = IseautoLidarConfig()
    split: Literal["published", "sequence-disjoint"] = "published"
    split_seed: int = Field(0, ge=0, lt=2**63)
    split_fractions: tuple[float, float, float] = (0.5, 0.25, 0.25)

    @field_validator("split_fractions")
    @classmethod
    def _fractions(cls, value: tuple[float, float, float]) -> tuple[float, float, float]:
        if any(f < 0 for f in value) or abs(sum(value) - 1.0) > 1e-9:
            raise ValueError(f"split_fractions must be non-negative and sum to 1, got {value}")
        return value


#: The build config class of each dataset, by the configs' ``dataset`` field (the recipes' keys,
#: :data:`.builders.recipes.RECIPES`).
BUILD_CONFIGS: dict[str, type[BaseModel]] = {"zod-sam": ZodBuildConfig, "iseauto-sam": IseautoBuildConfig}


def build_config_class(data: dict) -> type[BaseModel]:
    """The build config class of config data by its ``dataset`` field (``zod-sam`` when absent: the
    configs of zod-sam 0.3 and older ZOD-SAM plans carry none)."""
    dataset = data.get("dataset", "zod-sam")
    if dataset not in BUILD_CONFIGS:
        raise ConfigError(f"dataset: unknown dataset {dataset!r}; known: {', '.join(BUILD_CONFIGS)}")
    return BUILD_CONFIGS[dataset]


def canonical_json(config: BaseModel) -> str:
    """Canonical JSON of a config: sorted keys, no whitespace, every default written out."""
    return json.dumps(config.model_dump(mode="json"), sort_keys=True, separators=(",", ":"), ensure_ascii=True)


def config_hash(config: BaseModel) -> str:
    """sha256 hex digest of :func:`canonical_json` (stable across processes and machines)."""
    return hashlib.sha256(canonical_json(config).encode("ascii")).hexdigest()


def _runtime_fields(config: BaseModel) -> dict:
    """The ``RUNTIME_FIELDS`` of ``config`` and its sub-configs, as a pydantic include/exclude tree."""
    tree: dict[str, Any] = {name: True for name in getattr(config, "RUNTIME_FIELDS", ())}
    for name in type(config).model_fields:
        value = getattr(config, name)
        if isinstance(value, BaseModel) and (sub := _runtime_fields(value)):
            tree[name] = sub
    return tree


def identity_dict(config: BaseModel) -> dict:
    """``config`` as JSON data without its run-time fields: what decides the bytes a build writes."""
    return config.model_dump(mode="json", exclude=_runtime_fields(config))


def runtime_dict(config: BaseModel) -> dict:
    """Only the run-time fields of ``config`` (nested like the config): how a build runs."""
    return config.model_dump(mode="json", include=_runtime_fields(config))


def with_runtime(identity: dict, runtime: dict) -> dict:
    """Config data joining :func:`identity_dict` and :func:`runtime_dict` outputs (nested merge)."""
    merged = dict(identity)
    for key, value in runtime.items():
        merged[key] = with_runtime(merged.get(key, {}), value) if isinstance(value, dict) else value
    return merged


def short_repr(value: Any, limit: int = 40) -> str:
    """``repr(value)`` shortened to ``limit`` characters (a hostile value in a one-line message)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _format_validation_error(error: ValidationError, origin: str) -> str:
    """One line naming ``origin`` and every bad field; a type error also shows the value it got."""
    parts = []
    for item in error.errors():
        field = ".".join(str(p) for p in item["loc"]) or "<root>"
        got = item.get("input")
        typed = item["type"].endswith("_type") or item["type"] == "literal_error"
        shown = f" (got {short_repr(got)})" if typed and not isinstance(got, (dict, list)) else ""
        parts.append(f"{field}: {item['msg']}{shown}")
    return f"invalid config {origin}: " + "; ".join(parts)


def _not_json_data(data: Any) -> str | None:
    """Where ``data`` holds a key that is not a string or a value that is not JSON data, as ``field: why``; None if nowhere.

    JSON data: str, int, float, bool, None, and lists, tuples and str-keyed dicts of them (a YAML
    ``!!timestamp``, ``!!binary`` or ``!!set`` value, or a key like ``1:``, is not). Iterative: no
    recursion on nesting depth.
    """
    stack: list[tuple[str, Any]] = [("", data)]
    while stack:
        where, value = stack.pop()
        if isinstance(value, dict):
            for key, item in value.items():
                if not isinstance(key, str):
                    return f"{where or '<root>'}: key {short_repr(key)} is not a string"
                stack.append((f"{where}.{key}" if where else key, item))
        elif isinstance(value, (list, tuple)):
            stack.extend((f"{where}.{index}" if where else str(index), item) for index, item in enumerate(value))
        elif value is not None and not isinstance(value, (str, int, float)):
            return f"{where or '<root>'}: a {type(value).__name__} value ({short_repr(value)}) is not config data"
    return None


def parse_config(cls: type[T], data: dict, origin: str = "<dict>") -> T:
    """Validate ``data`` (JSON data: what :func:`read_config_file` or ``json.loads`` returns) as ``cls``.

    Validated as JSON, in strict mode: lists are taken for tuple fields and strings for literals, and
    nothing is coerced (``"75"``, ``true`` or ``75.0`` for an int field are refused, as is a number for
    a string field). Raises :class:`ConfigError` naming ``origin`` and every bad field.
    """
    problem = _not_json_data(data)
    if problem is not None:
        raise ConfigError(f"invalid config {origin}: {problem}")
    try:
        text = json.dumps(data, allow_nan=True)
    except (RecursionError, ValueError) as error:  # nesting too deep, an int of more than 4300 digits
        raise ConfigError(f"invalid config {origin}: {type(error).__name__}: {' '.join(str(error).split())}") from None
    try:
        return cls.model_validate_json(text)
    except ValidationError as error:
        raise ConfigError(_format_validation_error(error, origin)) from None


#: A config file is a few kB; anything above this is refused unread.
MAX_CONFIG_BYTES = 1 << 20


def unique_keys(pairs: list[tuple[str, Any]]) -> dict:
    """``json.loads`` object hook: a dict of ``pairs``, refusing a key given twice."""
    data: dict = {}
    for key, value in pairs:
        if key in data:
            raise ValueError(f"key {key!r} is given twice")
        data[key] = value
    return data


def _core_int(text: str) -> int:
    if text.startswith(("0o", "0x")):
        return int(text[2:], 8 if text[1] == "o" else 16)
    return int(text, 10)


def _core_float(text: str) -> float:
    special = text.lower().lstrip("+-")
    if special in (".inf", ".nan"):
        value = float(special[1:])
        return -value if text.startswith("-") else value
    return float(text)


#: The YAML 1.2 core schema's plain scalars (https://yaml.org/spec/1.2.2/#1032-tag-resolution): tag ->
#: (pattern, value). Anything else plain is a string: ``on``/``yes``/``off``/``no`` (YAML 1.1 booleans),
#: ``1:30`` (1.1 sexagesimal), ``1_000``, ``2024-01-01`` (1.1 timestamp), ``<<`` (1.1 merge key).
#: ``012`` is 12 (1.1: octal 10). Explicit tags (``!!int``) must match the same patterns.
_CORE_SCALARS: dict[str, tuple[str, Callable[[str], Any]]] = {
    "tag:yaml.org,2002:null": (r"~|null|Null|NULL|", lambda text: None),
    "tag:yaml.org,2002:bool": (r"true|True|TRUE|false|False|FALSE", lambda text: text.lower() == "true"),
    "tag:yaml.org,2002:int": (r"[-+]?[0-9]+|0o[0-7]+|0x[0-9a-fA-F]+", _core_int),
    "tag:yaml.org,2002:float": (
        r"[-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)([eE][-+]?[0-9]+)?|[-+]?\.(inf|Inf|INF)|\.(nan|NaN|NAN)",
        _core_float,
    ),
}


@functools.cache
def _core_schema_loader() -> type:
    """A ``yaml.SafeLoader`` with YAML 1.2 core-schema scalars (:data:`_CORE_SCALARS`) that refuses a
    mapping key given twice (PyYAML keeps the last)."""
    import yaml

    class UniqueKeyLoader(yaml.SafeLoader):
        yaml_implicit_resolvers = {}  # none of SafeLoader's YAML 1.1 resolvers: only those added below

        def construct_mapping(self, node, deep=False):
            seen = set()
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                if key in seen:
                    raise yaml.constructor.ConstructorError(None, None, f"key {key!r} is given twice", key_node.start_mark)
                seen.add(key)
            return super().construct_mapping(node, deep=deep)

    def constructor(tag: str, pattern: re.Pattern, convert: Callable[[str], Any]):
        def construct(loader, node):
            text = loader.construct_scalar(node)
            if not pattern.fullmatch(text):
                raise yaml.constructor.ConstructorError(None, None, f"{text!r} is not a YAML 1.2 {tag.rsplit(':', 1)[1]}", node.start_mark)
            return convert(text)

        return construct

    for tag, (regexp, convert) in _CORE_SCALARS.items():
        pattern = re.compile(regexp)
        UniqueKeyLoader.add_implicit_resolver(tag, re.compile(rf"\A(?:{regexp})\Z"), None)
        UniqueKeyLoader.add_constructor(tag, constructor(tag, pattern, convert))
    return UniqueKeyLoader


def _yaml_mapping(text: str) -> Any:
    """``text`` read as YAML 1.2 core-schema data (safe: plain data only), refusing a key given twice."""
    import yaml

    return yaml.load(text, Loader=_core_schema_loader())  # noqa: S506 - a SafeLoader subclass


def read_config_file(path: str | Path) -> dict:
    """The data of a YAML (``.yaml``/``.yml``) or JSON config file: a dict, not yet validated.

    Raises :class:`ConfigError` for a missing, oversized or non-UTF-8 file, malformed YAML/JSON, a key
    given twice, or a file that does not hold a mapping.
    """
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            raw = handle.read(MAX_CONFIG_BYTES + 1)
        text = raw.decode("utf-8")
    except OSError as error:
        raise ConfigError(f"cannot read config file {path}: {error.strerror or error}") from None
    except UnicodeDecodeError as error:
        raise ConfigError(f"config file {path} is not UTF-8 text: {error}") from None
    if len(raw) > MAX_CONFIG_BYTES:
        raise ConfigError(f"config file {path} is larger than {MAX_CONFIG_BYTES} bytes: not a config")
    try:
        if path.suffix.lower() in (".yaml", ".yml"):
            data = _yaml_mapping(text)
        else:
            data = json.loads(text, object_pairs_hook=unique_keys)
    except Exception as error:  # yaml.YAMLError / json.JSONDecodeError / a duplicate key / RecursionError
        raise ConfigError(f"malformed config file {path}: {' '.join(str(error).split())}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a mapping, got {type(data).__name__}")
    return data


def load_config(path: str | Path, cls: type[T] = ZodBuildConfig) -> T:  # type: ignore[assignment]
    """Load a YAML (``.yaml``/``.yml``) or JSON config file as ``cls`` (:func:`read_config_file`, :func:`parse_config`).

    Raises :class:`ConfigError` for a missing file, malformed YAML/JSON, or invalid fields.
    """
    return parse_config(cls, read_config_file(path), origin=str(path))
