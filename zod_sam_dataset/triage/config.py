"""``TriageConfig``: the weights of the mask quality ``q`` and the frame quality (docs/method.md section 11).

Strict like the build configs (:class:`..config.StrictModel`: frozen, unknown keys and non-finite floats
refused). One :class:`MaskWeights` per predictor backend, since a signal means something else for each
(SAM's score is its predicted IoU, GrabCut's the fill of its box, the box predictor's a constant 1).

The frame pooling (:class:`FrameQualityConfig`) is also one per backend. The defaults for ``grabcut`` and
``box`` (mask weights and pooling) are the fit of ``zod-sam triage --calibrate`` on a synthetic tree (seed
11, 30 real-size frames; :data:`CALIBRATION`); the benchmark scores them on other seeds and sizes
(benchmarks/bench_triage.py). The ``sam`` defaults are **not fitted** (no SAM checkpoint can be run
here): they are hand-set from the meaning of SAM's signals (predicted IoU and stability high, the mask
fitting its box), with the default pooling; refit them with ``--calibrate`` on a SAM build of a tree with truth.
The other SAM-family backends (``hq_sam``, ``sam2``) start from the same hand-set entry: their score and
stability come from the same kind of decoder (predicted IoU, logits).
"""

from __future__ import annotations

from pydantic import Field, field_validator

from ..config import BACKENDS, MODEL_BACKENDS, StrictModel, check_object_class
from ..prompts import DROP_REASONS
from ..taxonomy import OBJECT_CLASSES

#: The inputs of ``q``'s linear part, besides the class (module ``scoring`` derives them from a record).
FEATURES: tuple[str, ...] = ("score", "stability", "box_fit", "fill", "visible", "depth_spread", "depth_missing", "log_area")
#: How the defaults were fitted (also written into every config ``--calibrate`` writes).
CALIBRATION = "zod-sam triage --calibrate on zod-sam synth zod --frames 30 --seed 11 (real size)"


class MaskWeights(StrictModel):
    """``q = sigmoid(bias + class_bias[label] + sum_f weight_f * feature_f)`` of one backend (features: :data:`FEATURES`)."""

    bias: float = 0.0
    class_bias: dict[str, float] = Field(default_factory=lambda: dict.fromkeys(OBJECT_CLASSES, 0.0))
    score: float = 0.0
    stability: float = 0.0
    box_fit: float = 0.0
    fill: float = 0.0
    visible: float = 0.0
    depth_spread: float = 0.0
    depth_missing: float = 0.0
    log_area: float = 0.0

    @field_validator("class_bias")
    @classmethod
    def _classes(cls, value: dict[str, float]) -> dict[str, float]:
        for name in value:
            check_object_class(name)
        return {name: value.get(name, 0.0) for name in OBJECT_CLASSES}


def _default_weights() -> dict[str, MaskWeights]:
    sam_family = MaskWeights(bias=-4.0, score=3.0, stability=3.0, box_fit=2.0, depth_spread=-0.5)
    return {
        **dict.fromkeys(MODEL_BACKENDS, sam_family),
        # zod-sam triage --calibrate on the CALIBRATION tree (rounded to 4 digits, as it writes them)
        "grabcut": MaskWeights(
            bias=0.278, class_bias={"vehicle": 0.5026, "sign": -0.8271, "cyclist": 0.1106, "pedestrian": 0.2115}, score=0.9682,
            box_fit=0.2964, fill=-0.3044, visible=0.1216, depth_spread=-0.5079, depth_missing=0.101, log_area=0.1171,
        ),
        # score, box_fit and fill are 1 for every box mask: only their sum with the bias matters
        "box": MaskWeights(
            bias=1.2955, class_bias={"vehicle": 0.5389, "sign": -0.8979, "cyclist": -0.0544, "pedestrian": 0.4133}, score=-0.0001,
            box_fit=-0.0001, fill=-0.0001, visible=0.1862, depth_spread=-0.3677, depth_missing=0.0238, log_area=-0.1211,
        ),
    }


def _default_missed_weight() -> dict[str, float]:
    return dict.fromkeys(DROP_REASONS, 1.0)


class FrameQualityConfig(StrictModel):
    """Frame quality from its masks' ``q`` and its unprompted boxes (docs/method.md section 11.3).

    Per critical class, ``Q * P / (P + M)``: ``Q`` the area-weighted mean ``q`` of its masks (0 without
    masks), ``P`` their pixels left after fusion (``fill * visible * box area``), ``M`` the missed pixels:
    ``sum over reasons r of missed_weight[r] * (pixels of the class's unprompted boxes of reason r that no
    prompt box covers)``. The frame's quality is ``worst_weight * min + (1 - worst_weight) * mean`` over the
    classes with ``P + M > 0``, 1.0 for a frame without any.
    """

    classes: tuple[str, ...] = OBJECT_CLASSES
    worst_weight: float = Field(
        0.0, ge=0.0, le=1.0, description="1: the worst class alone; 0: the mean over the classes (the calibration's choice)"
    )
    missed_weight: dict[str, float] = Field(
        default_factory=_default_missed_weight,
        description="per drop reason (prompts.DROP_REASONS): the share of an unprompted box's uncovered pixels counted as missed",
    )

    @field_validator("classes")
    @classmethod
    def _known(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        if not value:
            raise ValueError("name at least one critical class")
        for name in value:
            check_object_class(name)
        return value

    @field_validator("missed_weight")
    @classmethod
    def _reasons(cls, value: dict[str, float]) -> dict[str, float]:
        unknown = sorted(set(value) - set(DROP_REASONS))
        if unknown:
            raise ValueError(f"unknown drop reason {unknown[0]!r}; known: {', '.join(DROP_REASONS)}")
        negative = sorted(name for name, weight in value.items() if weight < 0)
        if negative:
            raise ValueError(f"missed_weight[{negative[0]!r}] must be >= 0, got {value[negative[0]]}")
        return {**_default_missed_weight(), **value}


def _default_frames() -> dict[str, FrameQualityConfig]:
    return {
        # not fitted: the mean over the classes, every uncovered unprompted pixel missed
        **dict.fromkeys(MODEL_BACKENDS, FrameQualityConfig()),
        # zod-sam triage --calibrate on the CALIBRATION tree (rounded to 4 digits, as it writes them; no frame there
        # shows unclear, artificial or top_k, which keep 1; a merged box lies inside its prompt: nothing to fit)
        "grabcut": FrameQualityConfig(worst_weight=0.0, missed_weight={"too_small": 0.0, "too_large": 0.7026, "aspect": 0.1671}),
        "box": FrameQualityConfig(worst_weight=0.25, missed_weight={"too_small": 0.0112, "too_large": 0.463, "aspect": 0.0489}),
    }


def _check_backends(value: dict) -> None:
    unknown = sorted(set(value) - set(BACKENDS))
    if unknown:
        raise ValueError(f"unknown predictor backend {unknown[0]!r}; known: {', '.join(BACKENDS)}")


class TriageConfig(StrictModel):
    """The triage's weights and thresholds (``zod-sam triage --config FILE``).

    ``weights`` and ``frame`` hold one entry per predictor backend; a file naming some backends keeps the
    built-in entries of the others.
    """

    weights: dict[str, MaskWeights] = Field(default_factory=_default_weights)
    frame: dict[str, FrameQualityConfig] = Field(default_factory=_default_frames)
    low_q: float = Field(0.5, ge=0.0, le=1.0, description="masks with q below this are highlighted on the review page")
    threshold: float = Field(0.5, ge=0.0, le=1.0, description="frames with quality >= this are accepted (unless --keep N)")
    calibration: str = Field(CALIBRATION, description="how the weights were chosen (free text)")

    @field_validator("weights")
    @classmethod
    def _backends(cls, value: dict[str, MaskWeights]) -> dict[str, MaskWeights]:
        _check_backends(value)
        return {**_default_weights(), **value}

    @field_validator("frame")
    @classmethod
    def _frame_backends(cls, value: dict[str, FrameQualityConfig]) -> dict[str, FrameQualityConfig]:
        _check_backends(value)
        return {**_default_frames(), **value}
