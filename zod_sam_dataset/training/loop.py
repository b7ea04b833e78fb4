"""The training loop (docs/method.md section 9): Adam, weighted cross-entropy, validation mIoU each epoch.

Run folder (``output``)::

    config.json            the TrainConfig (canonical), the dataset and the world size it ran with
    checkpoints/epoch-NNNN.safetensors + .json   the best ``keep_best`` epochs by validation mIoU
    resume.pt              model, optimiser, scheduler, RNG states and history after the last epoch
    log.jsonl              one JSON record per epoch; tensorboard/ event files when tensorboard is installed
    summary.json           the best checkpoint and why training ended

Under ``torchrun --nproc_per_node N`` the same call runs DistributedDataParallel (NCCL on CUDA, gloo
on CPU) with a DistributedSampler; ``batch_size`` stays the global batch. The loss of a step is the
weighted mean over the pixels of the whole global batch (each process divides its weighted sum by the
all-reduced weight total), so N processes compute the gradient of one process with the same batch.
Only rank 0 writes. Every process validates the whole validation split with the same weights, so
all take the same early-stopping decision without communicating.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.distributed as dist
from torch import nn
from torch.nn import functional as F
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader

from .. import __version__
from ..config import ConfigError, canonical_json
from ..devices import check_device
from ..errors import CheckpointError
from ..evaluation import SegmentationEvaluator, predicted_classes
from ..geometry_names import dataset_geometry
from ..reading import manifest_sha256, normalise, open_split
from .checkpoints import (
    build_run_model,
    initialise_from,
    load_resume_state,
    save_checkpoint,
    save_resume_state,
    write_json,
)
from .config import TrainConfig
from .data import EpochSampler, TrainingSplit

RESUME_NAME = "resume.pt"
CONFIG_NAME = "config.json"
LOG_NAME = "log.jsonl"
SUMMARY_NAME = "summary.json"
#: Metric that ranks checkpoints and drives early stopping: clft-protocol mIoU pooled over the split.
SELECTION_METRIC = "validation/miou"
#: Config fields a resumed run may change.
RESUMABLE_CHANGES = frozenset({"epochs"})


@dataclass(frozen=True)
class World:
    """This process's place in a (possibly single-process) run."""

    rank: int = 0
    size: int = 1
    local_rank: int = 0

    @property
    def writes(self) -> bool:
        return self.rank == 0

    @classmethod
    def from_environment(cls) -> World:
        """This process's place from torchrun's ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK`` (a plain run: rank 0 of 1)."""
        return cls(int(os.environ.get("RANK", "0")), int(os.environ.get("WORLD_SIZE", "1")), int(os.environ.get("LOCAL_RANK", "0")))


@contextmanager
def distributed(device: str | None) -> Iterator[tuple[World, torch.device]]:
    """The process group of a ``torchrun`` launch (none for a plain run) and this process's device.

    ``device`` None picks CUDA when available (``cuda:LOCAL_RANK`` under torchrun), else the CPU.
    """
    world = World.from_environment()
    chosen = torch.device(check_device(device) if device else "cuda" if torch.cuda.is_available() else "cpu")
    if chosen.type == "cuda" and chosen.index is None:
        chosen = torch.device("cuda", world.local_rank)
    if chosen.type == "cuda":
        torch.cuda.set_device(chosen)
    if world.size == 1:
        yield world, chosen
        return
    dist.init_process_group("nccl" if chosen.type == "cuda" else "gloo")
    try:
        yield world, chosen
    finally:
        dist.destroy_process_group()


def train(
    config: TrainConfig,
    dataset_dir: str | os.PathLike,
    output: str | os.PathLike,
    *,
    resume: bool = False,
    device: str | None = None,
    num_workers: int = 0,
    progress: bool = False,
    cache_dir: str | None = None,
    report: Callable[[str], None] = print,
) -> dict:
    """Train ``config`` on the built folder ``dataset_dir`` into the run folder ``output``.

    Args:
        config: the recipe.
        dataset_dir: a folder written by ``zod-sam build`` (its ``manifest.json`` hash is recorded).
        output: run folder (module docstring); must be new or empty unless ``resume``.
        resume: continue the run in ``output`` after its last finished epoch (same config except
            ``epochs``, same dataset).
        device: "cpu", "cuda", "cuda:1"...; None: CUDA when available.
        num_workers: DataLoader worker processes (results do not depend on it).
        progress: show a tqdm bar per epoch (rank 0).
        cache_dir: ``datasets`` cache for the Parquet split (None: the default cache).
        report: receives one-line messages (rank 0): the transfer report, early stopping.

    Returns:
        The summary (also in ``summary.json``): best checkpoint, its metrics, epochs run, stop reason.
    """
    with distributed(device) as (world, chosen):
        run = Trainer(config, Path(dataset_dir), Path(output), world, chosen, num_workers, progress, cache_dir, report)
        return run.run(resume)


class Trainer:
    """One process of a training run: data, model, optimiser, scheduler and history.

    :func:`train` is the entry point; benchmarks and tests drive :meth:`train_epoch`, :meth:`step` and
    :meth:`validate` directly. Arguments are those of :func:`train` (``world`` and ``device`` resolved).
    """

    def __init__(
        self,
        config: TrainConfig,
        dataset_dir: Path,
        output: Path,
        world: World,
        device: torch.device,
        num_workers: int,
        progress: bool,
        cache_dir: str | None,
        report: Callable[[str], None],
    ) -> None:
        if config.batch_size % world.size:
            raise ConfigError(f"batch size {config.batch_size} does not split over {world.size} processes")
        self.config, self.output, self.world, self.device = config, output, world, device
        self.progress = progress and world.writes
        self.report = report if world.writes else (lambda message: None)
        geometry = dataset_geometry(dataset_dir, config.geometry)  # a default name: the folder's config of its kind
        self.dataset = {"path": str(dataset_dir), "manifest_sha256": manifest_sha256(dataset_dir),
                        "geometry": geometry, "target": config.target}
        self.train_split = TrainingSplit(open_split(dataset_dir, geometry, config.train_split, cache_dir), config, augment=True)
        self.val_split = TrainingSplit(open_split(dataset_dir, geometry, config.val_split, cache_dir), config, augment=False)
        self.transforms = config.input_transforms(self.train_split.size[0])
        self.sampler = EpochSampler(self.train_split, num_replicas=world.size, rank=world.rank, shuffle=True, seed=config.seed)
        per_process = config.batch_size // world.size
        workers = {"num_workers": num_workers, "persistent_workers": num_workers > 0}
        self.train_loader = DataLoader(self.train_split, per_process, sampler=self.sampler, **workers)
        self.val_loader = DataLoader(self.val_split, per_process, **workers)
        self.options = dict(config.model_options)
        if config.model.startswith("clft"):
            self.options.setdefault("img_size", self.train_split.size[0])
        preset = config.training_preset
        self.class_weights = torch.tensor(preset.weights, dtype=torch.float32, device=device)
        torch.manual_seed(config.seed)
        self.model = build_run_model(config, self.options)
        self.init_report: dict | None = None
        if world.size > 1 and device.type == "cuda":  # batch statistics over the global batch (DeepLabV3+); CUDA only
            self.model = nn.SyncBatchNorm.convert_sync_batchnorm(self.model)
        self.model.to(device)
        self.net: nn.Module = self.model
        if world.size > 1:
            self.net = DistributedDataParallel(self.model, device_ids=[device.index] if device.type == "cuda" else None)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=config.initial_lr)
        if config.schedule == "step":
            self.scheduler = torch.optim.lr_scheduler.StepLR(self.optimizer, config.step_epochs, config.step_gamma)
        else:
            self.scheduler = torch.optim.lr_scheduler.ExponentialLR(self.optimizer, config.exponential_gamma)
        self.epoch = 0  # epochs finished
        self.best: list[dict] = []  # kept checkpoints: {"epoch", "miou"}, best first
        self.bad_epochs = 0
        self.tensorboard = None

    # -- run folder -------------------------------------------------------------------------------

    def _identity(self) -> dict:
        return {"config": json.loads(canonical_json(self.config)), "dataset": self.dataset, "world_size": self.world.size,
                "options": self.options, "package_version": __version__}

    def _prepare_folder(self, resume: bool) -> None:
        config_file = self.output / CONFIG_NAME
        if resume:
            self._check_resumable(config_file)
            self._restore(load_resume_state(self.output / RESUME_NAME))
            return
        if config_file.exists() or (self.output / RESUME_NAME).exists():
            raise CheckpointError(f"{self.output} already holds a training run; pass --resume to continue it or choose another --output")
        if self.output.exists() and any(self.output.iterdir()):
            raise CheckpointError(f"{self.output} is not empty; training writes into a new or empty folder")
        self._barrier()  # every process has checked the folder before rank 0 writes into it
        if self.config.init:
            self.init_report = initialise_from(self.model, self.config.init, self.config, self.options)
            self.report(f"initialised from {self.init_report['source']}: {self.init_report['loaded']} tensors loaded, "
                        f"{len(self.init_report['reinitialised'])} re-initialised (head of another class count)"
                        + (f": {', '.join(self.init_report['reinitialised'])}" if self.init_report["reinitialised"] else ""))
        if self.world.writes:
            (self.output / "checkpoints").mkdir(parents=True, exist_ok=True)
            write_json(config_file, self._identity())

    def _barrier(self) -> None:
        if self.world.size > 1:
            dist.barrier()

    def _check_resumable(self, config_file: Path) -> None:
        if not config_file.is_file():
            raise CheckpointError(f"{self.output} holds no training run to resume (no {CONFIG_NAME}); drop --resume to start one")
        try:
            saved = json.loads(config_file.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as error:
            raise CheckpointError(f"cannot resume from {self.output}: {config_file.name}: {error}") from None
        ours = self._identity()
        changed = sorted(k for k in set(saved["config"]) | set(ours["config"])
                         if saved["config"].get(k) != ours["config"].get(k) and k not in RESUMABLE_CHANGES)
        if changed:
            raise CheckpointError(f"cannot resume {self.output}: the config differs in {', '.join(changed)}")
        if saved["dataset"]["manifest_sha256"] != self.dataset["manifest_sha256"]:
            raise CheckpointError(f"cannot resume {self.output}: it was trained on another dataset build (manifest hash differs)")
        if saved["world_size"] != self.world.size:
            raise CheckpointError(f"cannot resume {self.output}: it ran on {saved['world_size']} process(es), not {self.world.size}")
        if self.world.writes:
            write_json(config_file, ours)  # records a changed epoch count

    def _restore(self, state: dict) -> None:
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["rng"][self.world.rank])
        self.epoch, self.best, self.bad_epochs = state["epoch"], state["best"], state["bad_epochs"]
        self.init_report = state["init_report"]
        log = self.output / LOG_NAME
        if self.world.writes and log.exists():  # drop lines of an epoch that finished after the state was saved
            kept = [line for line in log.read_text(encoding="utf-8").splitlines() if json.loads(line)["epoch"] <= self.epoch]
            log.write_text("".join(f"{line}\n" for line in kept), encoding="utf-8")

    def _save_state(self) -> None:
        rng = torch.get_rng_state()
        states = [rng] * self.world.size
        if self.world.size > 1:
            dist.all_gather_object(states, rng)
        if self.world.writes:
            save_resume_state(self.output / RESUME_NAME, {
                "epoch": self.epoch, "model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
                "scheduler": self.scheduler.state_dict(), "rng": states, "best": self.best,
                "bad_epochs": self.bad_epochs, "init_report": self.init_report,
            })

    # -- epochs -----------------------------------------------------------------------------------

    def _inputs(self, batch: dict) -> dict[str, torch.Tensor]:
        transforms = self.transforms
        return {name: normalise(batch[name].to(self.device, non_blocking=True), *transforms.statistics(name))
                for name in ("rgb", "lidar") if name in batch}

    def _autocast(self):
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.device.type == "cuda" and self.config.amp)

    def train_epoch(self) -> float:
        """One pass over the train split; returns the epoch's weighted mean loss (all processes)."""
        self.net.train()
        self.sampler.set_epoch(self.epoch)
        totals = torch.zeros(2, dtype=torch.float64, device=self.device)  # weighted loss sum, weight sum
        for batch in self._bar(self.train_loader, f"epoch {self.epoch + 1}/{self.config.epochs}"):
            loss_sum, weight_sum = self.step(batch)
            totals += torch.stack([loss_sum.detach().double(), weight_sum.double()])
        if self.world.size > 1:
            dist.all_reduce(totals)
        return float(totals[0] / totals[1].clamp_min(1e-12))

    def step(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """One optimiser step on a (per-process) batch; returns (weighted loss sum, weight sum) of it."""
        target = batch["target"].to(self.device, non_blocking=True)
        with self._autocast():
            logits = self.net(**self._inputs(batch))
        loss_sum = F.cross_entropy(logits.float(), target, weight=self.class_weights,
                                   ignore_index=self.config.ignore_index, reduction="sum")
        valid = target != self.config.ignore_index
        weight_sum = self.class_weights[target[valid]].sum()
        normaliser = weight_sum.detach().clone()
        if self.world.size > 1:
            dist.all_reduce(normaliser)  # DDP averages gradients: scale back to the global weighted mean
        loss = loss_sum / normaliser.clamp_min(1e-12) * self.world.size
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return loss_sum, weight_sum

    @torch.no_grad()
    def validate(self) -> dict:
        """clft-protocol scores of the validation split (evaluation.SegmentationEvaluator)."""
        self.model.eval()
        preset = self.config.training_preset
        evaluator = SegmentationEvaluator(len(preset.classes), "clft", ignore_index=self.config.ignore_index,
                                          class_names=preset.class_names)
        for batch in self.val_loader:
            with self._autocast():
                logits = self.model(**self._inputs(batch))
            groups = [self.val_split.conditions[i] for i in batch["index"].tolist()]
            evaluator.process(predicted_classes(logits), batch["target"].to(self.device), groups=groups)
        return evaluator.evaluate()

    def _bar(self, iterable, description: str):
        if not self.progress:
            return iterable
        from tqdm import tqdm

        return tqdm(iterable, desc=description, unit="batch", leave=False, dynamic_ncols=True)

    # -- bookkeeping ------------------------------------------------------------------------------

    def _record(self, metrics: dict) -> dict:
        return {"model": self.config.model, "mode": self.config.mode, "preset": self.config.preset,
                "classes": list(self.config.training_preset.class_names), "options": self.options,
                "config": json.loads(canonical_json(self.config)), "epoch": self.epoch, "metrics": metrics,
                "seed": self.config.seed, "dataset": self.dataset, "init": self.init_report,
                "transforms": self.transforms.to_json()}

    def _keep_if_best(self, metrics: dict) -> None:
        """Save this epoch's checkpoint when it ranks among the best ``keep_best``; delete the one it displaces."""
        score = metrics[SELECTION_METRIC]
        ranked = sorted([*self.best, {"epoch": self.epoch, "miou": score}], key=lambda e: (-e["miou"], e["epoch"]))
        kept, dropped = ranked[: self.config.keep_best], ranked[self.config.keep_best:]
        if any(entry["epoch"] == self.epoch for entry in kept) and self.world.writes:
            stem = self.output / "checkpoints" / f"epoch-{self.epoch:04d}"
            save_checkpoint(self.model, stem, self._record(metrics))
        for entry in dropped:
            if entry["epoch"] != self.epoch and self.world.writes:
                stem = self.output / "checkpoints" / f"epoch-{entry['epoch']:04d}"
                for suffix in (".safetensors", ".json"):
                    stem.with_suffix(suffix).unlink(missing_ok=True)
        self.best = [{"epoch": e["epoch"], "miou": e["miou"]} for e in kept]

    def _log(self, record: dict) -> None:
        if not self.world.writes:
            return
        with open(self.output / LOG_NAME, "a", encoding="utf-8") as handle:
            handle.write(json.dumps(record, sort_keys=True) + "\n")
        if self.tensorboard is not None:
            for key, value in record.items():
                if isinstance(value, float):
                    self.tensorboard.add_scalar(key, value, record["epoch"])
            self.tensorboard.flush()

    def _open_tensorboard(self) -> None:
        if not self.world.writes:
            return
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # tensorboard is optional: the JSON-lines log is always written
            return
        self.tensorboard = SummaryWriter(str(self.output / "tensorboard"), purge_step=self.epoch + 1)

    def run(self, resume: bool) -> dict:
        self._prepare_folder(resume)
        self._open_tensorboard()
        stopped = "epochs"
        while self.epoch < self.config.epochs:
            started = time.perf_counter()
            lr = self.optimizer.param_groups[0]["lr"]
            loss = self.train_epoch()
            self.scheduler.step()
            scores = self.validate()
            self.epoch += 1
            metrics = {"train/loss": loss, SELECTION_METRIC: scores["groups"]["all"]["miou"],
                       **{f"validation/iou/{name}": value for name, value in scores["groups"]["all"]["iou"].items()}}
            previous_best = self.best[0]["miou"] if self.best else None
            self._keep_if_best(metrics)
            self.bad_epochs = 0 if previous_best is None or metrics[SELECTION_METRIC] > previous_best else self.bad_epochs + 1
            self._save_state()
            self._log({"epoch": self.epoch, "lr": lr, "seconds": time.perf_counter() - started, **metrics})
            if self.config.patience is not None and self.bad_epochs >= self.config.patience:
                stopped = "early stopping"
                self.report(f"early stopping after epoch {self.epoch}: no better {SELECTION_METRIC} for {self.bad_epochs} epochs")
                break
        return self._summarise(stopped)

    def _summarise(self, stopped: str) -> dict:
        best = self.best[0] if self.best else None
        summary = {"epochs": self.epoch, "stopped": stopped, "best": None if best is None else {
            **best, "checkpoint": str(self.output / "checkpoints" / f"epoch-{best['epoch']:04d}.safetensors")}}
        if self.world.writes:
            write_json(self.output / SUMMARY_NAME, summary)
        if self.tensorboard is not None:
            self.tensorboard.close()
        return summary
