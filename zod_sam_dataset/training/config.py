"""The training recipe as a pydantic config (docs/method.md section 9; presets of section 1).

Every number of the recipe is a field with the paper's (or, where the paper is silent, the authors'
released configuration's) default; :mod:`.recipes` names complete recipes, the authors' per-architecture
ones among them. A run folder records the canonical JSON of its :class:`TrainConfig`;
``--resume`` refuses a config that differs in anything but ``epochs``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from .. import taxonomy
from ..config import StrictModel
from ..geometry_names import GEOMETRY_NAME
from ..model_zoo.weights_meta import DEFAULT_LIDAR_MEAN, DEFAULT_LIDAR_STD, DEFAULT_RGB_MEAN, DEFAULT_RGB_STD, Transforms

#: Label columns trained on: ZOD-SAM's, then Iseauto-SAM's (its SAM-refined and its manual labels).
Target = Literal["camera_label", "sam_label", "lidar_label", "refined_label", "manual_label"]
Schedule = Literal["step", "exponential"]


class AugmentConfig(StrictModel):
    """Train-only augmentations, applied in this order (docs/method.md section 9.5).

    Labels (and the sparse LiDAR image) are resampled nearest; pixels a crop or rotation uncovers are
    filled with 0 (background in the labels, "no point" in the LiDAR image). The defaults are ours; the
    reference recipes (:mod:`.recipes`) switch to the authors' crop and rotation (``crop_mode:
    crop-then-resize``, ``image_rotate_interpolation: nearest``).
    """

    hflip_p: float = Field(0.5, ge=0.0, le=1.0, description="probability of a horizontal flip")
    crop_p: float = Field(0.3, ge=0.0, le=1.0, description="probability of a random resized crop")
    crop_scale: tuple[float, float] = Field((0.2, 1.0), description="crop area range, fraction of the image")
    crop_mode: Literal["resized", "crop-then-resize"] = Field(
        "resized",
        description="resized: the crop box resized straight to the example size (ours); crop-then-resize: first to a "
        "random smaller side, then to the example size (the reference's tools/dataset_png.py)",
    )
    crop_side_min: float = Field(
        1 / 3, gt=0.0, le=1.0,
        description="crop-then-resize: the intermediate height is drawn from [ceil(crop_side_min x H), H - 1] "
        "(the reference: randint(128, 383) at 384 px; an empty range, e.g. 1, keeps H)",
    )
    rotate_p: float = Field(0.4, ge=0.0, le=1.0, description="probability of a rotation")
    rotate_degrees: float = Field(20.0, ge=0.0, le=180.0, description="rotation angle ~ U(-d, d) degrees")
    image_rotate_interpolation: Literal["bilinear", "nearest"] = Field(
        "bilinear", description="camera image resampling of the rotation (the reference's TF.rotate default: nearest)"
    )

    @field_validator("crop_scale")
    @classmethod
    def _scale_range(cls, value: tuple[float, float]) -> tuple[float, float]:
        if not 0.0 < value[0] <= value[1] <= 1.0:
            raise ValueError(f"crop_scale must be (low, high) with 0 < low <= high <= 1, got {value}")
        return value


class TrainConfig(StrictModel):
    """One training run: model, data, loss, optimiser (Adam), schedule, augmentation, checkpoints.

    ``lr`` None takes the schedule's default (``step_lr`` / ``exponential_lr``), or ``transfer_lr`` when
    the run starts from another checkpoint (``init``).
    """

    model: str = Field("clft_hybrid", description="registered architecture, e.g. clft_hybrid, clft_tiny, deeplabv3plus")
    model_options: dict = Field(
        default_factory=dict,
        description="constructor overrides (CLFT: img_size, encoder); img_size defaults to the data's size",
    )
    mode: Literal["rgb", "lidar", "fusion"] = "fusion"
    preset: str = Field("zod-baseline", description="training preset (docs/method.md section 1)")
    ignore_policy: Literal["ignore", "background"] = Field(
        "ignore", description="dataset ignore pixels: excluded from the loss (ignore) or trained as background"
    )
    ignore_index: int = Field(255, ge=0, le=255, description="target value of excluded pixels")
    geometry: str = Field(
        "frames-384", pattern=f"^{GEOMETRY_NAME.pattern}$",
        description="config trained on (frames-<size>; frames-384 / frames-768 read the folder's square / short-side config)",
    )
    target: Target = Field("camera_label", description="label column trained on (the paper's tables: camera_label)")
    train_split: str = "train"
    val_split: str = "validation"
    epochs: int = Field(
        100, ge=1,
        description="ours; the authors' configs differ per model (docs/method.md section 9.5: CLFT-Hybrid fusion 400, "
        "DeepLabV3+ fusion 100, Iseauto 100): the reference recipes set theirs",
    )
    batch_size: int = Field(8, ge=1, description="global batch (split over the processes under torchrun)")
    schedule: Schedule = "step"
    lr: float | None = Field(None, gt=0.0, description="None: the schedule's (or the transfer) default")
    step_lr: float = Field(2e-4, gt=0.0, description="paper: 2e-4")
    step_epochs: int = Field(50, ge=1, description="step schedule: multiply by step_gamma every this many epochs")
    step_gamma: float = Field(0.1, gt=0.0, le=1.0)
    exponential_lr: float = Field(8e-5, gt=0.0, description="reference code: 8e-5")
    exponential_gamma: float = Field(0.99, gt=0.0, le=1.0, description="lr = exponential_lr * gamma ** epoch")
    transfer_lr: float = Field(
        1e-5, gt=0.0, description="default lr with init (docs/method.md section 9: 1e-6 to 3e-5; the geometric middle)"
    )
    init: str | None = Field(None, description="checkpoint (.safetensors) to start from (transfer learning)")
    pretrained_backbone: bool = Field(
        False,
        description="ImageNet-initialised encoder (timm / torchvision weights, downloaded); off by default so that "
        "training works offline, but every config of the authors' paper runs turns it on (the reference recipes do)",
    )
    augment: AugmentConfig = AugmentConfig()
    rgb_mean: tuple[float, float, float] = Field(
        DEFAULT_RGB_MEAN, description="ZOD camera statistics of the authors' released configs"
    )
    rgb_std: tuple[float, float, float] = Field(DEFAULT_RGB_STD)
    lidar_mean: tuple[float, float, float] = Field(
        DEFAULT_LIDAR_MEAN, description="LiDAR image (x/255) statistics; (0, 1): x/255 as the reference's loader feeds it (its "
        "configs list lidar_mean/std that tools/dataset_png.py never applies)"
    )
    lidar_std: tuple[float, float, float] = Field(DEFAULT_LIDAR_STD)
    amp: bool = Field(True, description="bf16 autocast on CUDA (never on CPU)")
    keep_best: int = Field(3, ge=1, description="checkpoints kept, best validation mIoU first")
    patience: int | None = Field(
        200, ge=1,
        description="stop after this many epochs without a better validation mIoU (the authors' configs: 200 or 400, "
        "counted on the validation loss by their CLFT trainer, on the mIoU by their DeepLabV3+ trainer)",
    )
    seed: int = Field(0, ge=0, lt=2**63, description="seeds torch, the sampler and the augmentation (numpy SeedSequence: >= 0)")
    recipe: str | None = Field(None, description="the built-in recipe this config started from (provenance; .recipes)")

    @field_validator("preset")
    @classmethod
    def _known_preset(cls, value: str) -> str:
        if value not in taxonomy.TRAINING_PRESETS:
            raise ValueError(f"unknown training preset {value!r}; known: {', '.join(taxonomy.TRAINING_PRESETS)}")
        return value

    @field_validator("rgb_std", "lidar_std")
    @classmethod
    def _positive_std(cls, value: tuple[float, float, float]) -> tuple[float, float, float]:
        if min(value) <= 0:
            raise ValueError(f"standard deviations must be positive, got {value}")
        return value

    @model_validator(mode="after")
    def _known_model(self) -> TrainConfig:
        from ..model_zoo.variants import list_models

        if self.model not in list_models():
            raise ValueError(f"unknown model {self.model!r}; known: {', '.join(list_models())}")
        return self

    @property
    def training_preset(self) -> taxonomy.TrainingPreset:
        return taxonomy.training_preset(self.preset)

    def input_transforms(self, size: int) -> Transforms:
        """The run's input transforms at ``size`` (its label side), as each checkpoint's sidecar records them."""
        return Transforms(size, self.rgb_mean, self.rgb_std, self.lidar_mean, self.lidar_std)

    @property
    def initial_lr(self) -> float:
        """The learning rate of epoch 0."""
        if self.lr is not None:
            return self.lr
        if self.init is not None:
            return self.transfer_lr
        return self.step_lr if self.schedule == "step" else self.exponential_lr
