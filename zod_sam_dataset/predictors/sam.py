"""The SAM-family backends with batched prompts: ONE flow for ``sam``, ``hq_sam`` and ``sam2`` (docs/method.md section 4).

:class:`SamMaskPredictor` is the flow every model backend shares: the working frame, the image
embedding (several frames per encoder forward once announced with :meth:`SamMaskPredictor.set_frames`),
then all prompts of the frame in chunks of ``batch_size`` through the package's own prompt decoder with
``multimask_output=False``, masks = the upscaled logits thresholded at ``mask_threshold``, score = the
predicted IoU, the stability (docs/method.md section 11.1) from the same logits. Prompts are transformed exactly as the package's own per-prompt ``predict`` does, so the
masks equal those of its one-box-at-a-time loop whatever the batch size (tested per backend) but for
logits within float rounding of the threshold. Both forwards run on ``config.threads`` torch threads
(:func:`torch_threads`), so the bytes do not depend on the process's own thread count (issue 23).
:meth:`SamMaskPredictor.predict_points` does the same for single foreground-point prompts (the Iseauto
edge refinement, docs/method.md section 8).

What differs per package is a small adapter (:class:`PromptModel`): :class:`SamModel` here
(segment-anything), ``HqSamModel`` in :mod:`.hq_sam` (segment-anything-hq), ``Sam2Model`` in :mod:`.sam2`.
"""

from __future__ import annotations

import contextlib
import importlib
import logging
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch
from segment_anything import SamPredictor
from segment_anything.utils.amg import calculate_stability_score
from torch import nn

from ..config import SamFamilyConfig
from .base import STABILITY_OFFSET, MaskPrediction, empty_prediction, to_working_frame
from .checkpoints import CheckpointNotFoundError, load_model
from .fast_encoder import use_fast_attention

#: Boxes per ``predict_torch`` call that measured fastest on a CPU, against the per-box loop and one call
#: with all boxes (``benchmarks/bench_sam_decoding.py``; its recorded results: benchmarks/README.md).
CPU_BATCH_SIZE = 4
#: Boxes per call on accelerators (docs/method.md section 4; not yet measured here).
ACCELERATOR_BATCH_SIZE = 64
logger = logging.getLogger(__name__)
_AUTOCAST_DTYPES = {"fp16": torch.float16, "bf16": torch.bfloat16}


def recommended_batch_size(device: str | torch.device) -> int:
    """Boxes per ``predict_torch`` call for ``device``.

    On a CPU the mask decoder's cost grows with the chunk and batching only saves per-call
    overhead, so small chunks win (:data:`CPU_BATCH_SIZE`); on accelerators docs/method.md's 64
    (:data:`ACCELERATOR_BATCH_SIZE`). Used when ``PredictorConfig.batch_size`` is None (the default).
    """
    if torch.device(device).type == "cpu":
        return CPU_BATCH_SIZE
    return ACCELERATOR_BATCH_SIZE


@contextlib.contextmanager
def torch_threads(count: int) -> Iterator[None]:
    """torch's intra-op thread count is ``count`` inside; the caller's count is restored after.

    CPU kernels split their float sums by the thread count (SAM's image encoder and mask decoder on 1
    and 2 threads differ by ~1e-6), so a fixed count makes a forward's bytes those of any process.
    """
    before = torch.get_num_threads()
    if before != count:
        torch.set_num_threads(count)
    try:
        yield
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)


class PromptModel(Protocol):
    """What the flow needs from one package: embed frames, transform prompts, decode one chunk.

    Attributes:
        predictor: the package's own image predictor (its per-prompt ``predict`` is the reference).
    """

    predictor: Any

    def embed(self, images: Sequence[np.ndarray]) -> list[Any]:
        """One image-encoder forward over (h, w, 3) uint8 working images; one opaque embedding per image."""
        ...

    def activate(self, embedding: Any) -> None:
        """Make ``embedding`` the predictor's current image."""
        ...

    def box_prompts(self, boxes: np.ndarray, size: tuple[int, int]) -> torch.Tensor:
        """(N, 4) float64 working-pixel boxes on a (w, h) image, in the model's input frame (first dim N)."""
        ...

    def point_prompts(self, points: np.ndarray, size: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, 2) float64 working-pixel points as (N, 1, 2) float coordinates and (N, 1) int labels of 1."""
        ...

    def decode(
        self, boxes: torch.Tensor | None, points: torch.Tensor | None, labels: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One chunk of n prompts on the current image: (n, h, w) float logits at the working size, (n,) IoU."""
        ...


@dataclass(frozen=True)
class SamEmbedding:
    """One frame's embedding for segment-anything's ``SamPredictor`` (and HQ-SAM's).

    Attributes:
        state: predictor attributes of the frame (``features`` (1, C, 64, 64); HQ-SAM adds ``interm_features``).
        input_size: (h, w) of the resized image inside the padded encoder input.
        original_size: (h, w) of the working image.
    """

    state: dict[str, Any]
    input_size: tuple[int, int]
    original_size: tuple[int, int]


class SamModel:
    """The adapter of segment-anything: its ``SamPredictor``, frames batched through its image encoder.

    ``encoder: fast`` swaps the encoder's attention for :mod:`.fast_encoder`'s (same weights).
    """

    predictor_class: Callable[[nn.Module], Any] = SamPredictor

    def __init__(self, model: nn.Module, config: SamFamilyConfig):
        if config.encoder == "fast":
            use_fast_attention(model.image_encoder)
        self.predictor = self.predictor_class(model)
        self.device = model.device

    def encode(self, batch: torch.Tensor) -> list[dict[str, Any]]:
        """The image encoder on (B, 3, S, S) preprocessed inputs: per frame, the predictor attributes it sets."""
        features = self.predictor.model.image_encoder(batch)
        return [{"features": features[i : i + 1]} for i in range(len(batch))]

    def embed(self, images: Sequence[np.ndarray]) -> list[SamEmbedding]:
        """``SamPredictor.set_image``'s steps for several images, with one encoder forward for all."""
        model, inputs, sizes = self.predictor.model, [], []
        for image in images:
            resized = torch.as_tensor(self.predictor.transform.apply_image(image), device=self.device)
            resized = resized.permute(2, 0, 1).contiguous()[None, :, :, :]
            inputs.append(model.preprocess(resized))
            sizes.append((tuple(resized.shape[-2:]), tuple(image.shape[:2])))
        states = self.encode(torch.cat(inputs))
        return [SamEmbedding(state, input_size, original_size) for state, (input_size, original_size) in zip(states, sizes)]

    def activate(self, embedding: SamEmbedding) -> None:
        self.predictor.reset_image()
        for name, value in embedding.state.items():
            setattr(self.predictor, name, value)
        self.predictor.input_size, self.predictor.original_size = embedding.input_size, embedding.original_size
        self.predictor.is_image_set = True

    def box_prompts(self, boxes: np.ndarray, size: tuple[int, int]) -> torch.Tensor:
        """Transformed as ``SamPredictor.predict`` does (numpy ``apply_boxes`` in float64, then float32)."""
        transformed = self.predictor.transform.apply_boxes(boxes, (size[1], size[0]))
        return torch.as_tensor(transformed, dtype=torch.float, device=self.device)

    def point_prompts(self, points: np.ndarray, size: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
        """Transformed as ``SamPredictor.predict`` transforms ``point_coords``."""
        transformed = self.predictor.transform.apply_coords(points, (size[1], size[0]))
        coords = torch.as_tensor(transformed, dtype=torch.float, device=self.device)[:, None, :]
        return coords, torch.ones((len(points), 1), dtype=torch.int, device=self.device)

    def decode_options(self) -> dict[str, Any]:
        """Extra keyword arguments of ``predict_torch`` (HQ-SAM's ``hq_token_only``)."""
        return {}

    def decode(self, boxes, points, labels) -> tuple[torch.Tensor, torch.Tensor]:
        logits, iou, _ = self.predictor.predict_torch(
            points, labels, boxes=boxes, multimask_output=False, return_logits=True, **self.decode_options()
        )
        return logits[:, 0], iou[:, 0]


#: The adapter of each model backend, ``module:class`` (imported on first use: the optional packages).
PROMPT_MODELS: Mapping[str, str] = {
    "sam": f"{__name__}:SamModel",
    "hq_sam": f"{__package__}.hq_sam:HqSamModel",
    "sam2": f"{__package__}.sam2:Sam2Model",
}


def prompt_model(model: nn.Module, config: SamFamilyConfig) -> PromptModel:
    """The adapter of ``config.backend`` around ``model`` (already on ``config.device``)."""
    module, _, name = PROMPT_MODELS[config.backend].partition(":")
    return getattr(importlib.import_module(module), name)(model, config)


class SamMaskPredictor:
    """Masks of a SAM-family model for box or point prompts, batched, identical to the package's
    per-prompt ``predict`` loop.

    Build it from a ready model of ``config.backend`` (moved to ``config.device``) or with
    :meth:`from_checkpoint` (the user's weights).
    """

    def __init__(self, model: nn.Module, config: SamFamilyConfig):
        self.config = config
        self.device = torch.device(config.device)
        self.model = prompt_model(model.to(self.device).eval(), config)
        self.encoder_batch = config.encoder_batch
        self._frames: list[np.ndarray] = []  # the full-resolution images of set_frames
        self._embeddings: list[Any] = []  # their embeddings, once computed

    @property
    def sam_predictor(self) -> Any:
        """The package's own image predictor (``SamPredictor``, HQ-SAM's, ``SAM2ImagePredictor``)."""
        return self.model.predictor

    @classmethod
    def from_checkpoint(
        cls,
        config: SamFamilyConfig,
        *,
        model_type: str | None = None,
        builders: Mapping[str, Callable[[], nn.Module]] | None = None,
    ) -> "SamMaskPredictor":
        """Load ``config.sam_checkpoint`` into a ``config.sam_model`` (or ``model_type``) model of ``config.backend``.

        Raises:
            BackendNotInstalledError: the backend's package is missing.
            CheckpointNotFoundError: no checkpoint configured, or the file is missing.
            CheckpointError: bad sha256, unreadable file, or a checkpoint of another backend or model type.
        """
        if config.sam_checkpoint is None:
            raise CheckpointNotFoundError(
                f"predictor.sam_checkpoint is not set: the {config.backend} backend needs a checkpoint file "
                "(e.g. sam_vit_h_4b8939.pth); the grabcut and box backends need none"
            )
        model_type = model_type or config.sam_model
        logger.info("loading %s %s from %s onto %s", config.backend, model_type, config.sam_checkpoint, config.device)
        model = load_model(config.sam_checkpoint, config.backend, model_type, sha256=config.sam_checkpoint_sha256, builders=builders)
        return cls(model, config)

    @contextlib.contextmanager
    def _forward(self) -> Iterator[None]:
        """Where the model runs: ``config.threads`` torch threads, and CUDA autocast when configured."""
        with torch_threads(self.config.threads):
            if self.device.type != "cuda" or self.config.autocast == "none":
                yield
                return
            with torch.autocast(device_type="cuda", dtype=_AUTOCAST_DTYPES[self.config.autocast]):
                yield

    def set_frames(self, images: Sequence[np.ndarray]) -> None:
        """Announce the full-resolution frames whose prompts come next.

        The first :meth:`predict` or :meth:`predict_points` on one of these image objects (the same
        arrays, by identity) embeds all of them, ``encoder_batch`` frames per encoder forward; the
        embeddings are kept until the next call. Other images are embedded alone, as before.

        Args:
            images: (H, W, 3) uint8 RGB images at full resolution.
        """
        self._frames, self._embeddings = list(images), []

    @torch.no_grad()
    def embed(self, images: Sequence[np.ndarray]) -> list[Any]:
        """Embeddings of (h, w, 3) uint8 working images, ``encoder_batch`` per forward."""
        embeddings: list[Any] = []
        with self._forward():
            for start in range(0, len(images), self.encoder_batch):
                embeddings.extend(self.model.embed(images[start : start + self.encoder_batch]))
        return embeddings

    def _use_frame(self, image: np.ndarray, working_image: np.ndarray) -> None:
        """Make the embedding of ``image`` (whose working image is ``working_image``) the current one."""
        index = next((i for i, frame in enumerate(self._frames) if frame is image), None)
        if index is None:
            self.set_image(working_image)
            return
        if not self._embeddings:
            long_side = self.config.working_long_side
            self._embeddings = self.embed([to_working_frame(f, np.zeros((0, 4)), long_side).image for f in self._frames])
        self.model.activate(self._embeddings[index])

    def set_image(self, image: np.ndarray) -> None:
        """Compute the embedding of a working-resolution image and make it the current one.

        Args:
            image: (h, w, 3) uint8 RGB at the working resolution.
        """
        self.model.activate(self.embed([image])[0])

    @torch.no_grad()
    def decode_boxes(self, boxes: np.ndarray, size: tuple[int, int]) -> MaskPrediction:
        """Masks for boxes on the current image, ``batch_size`` boxes per call.

        Args:
            boxes: (N, 4) float64 [x1, y1, x2, y2] in working pixels, N >= 1.
            size: (w, h) of the working image.

        Returns:
            (N, h, w) bool masks (logits > ``mask_threshold``) and (N,) float32 predicted IoU scores.
        """
        return self._decode(len(boxes), boxes=self.model.box_prompts(boxes, size))

    @torch.no_grad()
    def decode_points(self, points: np.ndarray, size: tuple[int, int]) -> MaskPrediction:
        """Masks for single foreground-point prompts on the current image.

        Each point is its own prompt (one point, label 1), transformed as the package's ``predict``
        transforms ``point_coords``; ``batch_size`` prompts per call, as for boxes.

        Args:
            points: (N, 2) float64 [u, v] in working pixels, N >= 1.
            size: (w, h) of the working image.

        Returns:
            (N, h, w) bool masks (logits > ``mask_threshold``) and (N,) float32 predicted IoU scores.
        """
        coords, labels = self.model.point_prompts(points, size)
        return self._decode(len(points), points=coords, labels=labels)

    def _decode(
        self,
        count: int,
        *,
        boxes: torch.Tensor | None = None,
        points: torch.Tensor | None = None,
        labels: torch.Tensor | None = None,
    ) -> MaskPrediction:
        """The adapter's ``decode`` over ``count`` prompts (boxes (N, ...), or points (N, 1, 2) with labels (N, 1)) in chunks."""
        batch_size = self.config.batch_size or recommended_batch_size(self.config.device)
        masks, scores, stability = [], [], []
        with self._forward():
            for start in range(0, count, batch_size):
                chunk = slice(start, start + batch_size)
                logits, iou = self.model.decode(
                    None if boxes is None else boxes[chunk],
                    None if points is None else points[chunk],
                    None if labels is None else labels[chunk],
                )
                masks.append((logits > self.config.mask_threshold).cpu().numpy())
                scores.append(iou.float().cpu().numpy())
                stability.append(calculate_stability_score(logits, self.config.mask_threshold, STABILITY_OFFSET).float().cpu().numpy())
        return MaskPrediction(masks=np.concatenate(masks), scores=np.concatenate(scores), stability=np.concatenate(stability))

    def predict(self, image: np.ndarray, boxes: np.ndarray) -> MaskPrediction:
        """Masks for ``boxes``: the frame's embedding, then :meth:`decode_boxes`.

        Args:
            image: (H, W, 3) uint8 RGB at full resolution.
            boxes: (N, 4) float64 [x1, y1, x2, y2] in original pixels.

        Returns:
            (N, h, w) bool masks at the working resolution (logits > ``mask_threshold``) and (N,)
            float32 predicted IoU scores.
        """
        frame = to_working_frame(image, boxes, self.config.working_long_side)
        if len(frame.boxes) == 0:
            return empty_prediction(frame.size)
        self._use_frame(image, frame.image)
        return self.decode_boxes(frame.boxes, frame.size)

    def predict_points(self, image: np.ndarray, points: np.ndarray) -> MaskPrediction:
        """Masks for single foreground-point prompts: the frame's embedding, then :meth:`decode_points`.

        Args:
            image: (H, W, 3) uint8 RGB at full resolution.
            points: (N, 2) float64 [u, v] in original pixels (SAM's pixel-index coordinates).

        Returns:
            (N, h, w) bool masks at the working resolution and (N,) float32 predicted IoU scores.
        """
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if not np.isfinite(points).all():
            raise ValueError("points must be finite (found NaN or inf)")
        frame = to_working_frame(image, np.zeros((0, 4)), self.config.working_long_side)
        if len(points) == 0:
            return empty_prediction(frame.size)
        self._use_frame(image, frame.image)
        return self.decode_points(points * frame.scale, frame.size)
